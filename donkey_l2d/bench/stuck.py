"""Stuck runs: episode after episode ending at the same spot, and actions pinned at a bound.

A policy whose action saturates (tanh at +-1) can end episode after episode off the same bend
while its trainer goes on publishing versions: a run that looks busy and learns nothing. The
harness counts it per run as the longest streak of consecutive disengagements that end within
``STEPS_APART`` steps and ``METRES_APART`` of each other (the end pose relative to the
episode's start, as the car's odometry reports it), and per episode the share of steps whose
action was at its bound (``|a| > SATURATED``).

Neither number alone is a failure, as the real car shows (its logs, ``real_dreamer_ends.json``):
its Dreamer steered at full lock on about half the steps of every episode, the full ones too
(a figure-8 needs lock turns), and one real run (Track 1, run 1) ended 11 episodes in a row
35-40 steps in, within 0.15 m of each other, before it learnt to drive. The tolerances are
the smallest that count that streak as one: 10 steps (0.5 s at 20 Hz) and 0.25 m (the car's
length is 0.26 m).
"""

from __future__ import annotations

import csv
import gzip
import json
import math
from pathlib import Path

import numpy as np

from .. import channels as ch
from ..tasks import Task

STEPS_APART = 10  #: driving steps (0.5 s at 20 Hz)
METRES_APART = 0.25  #: between two episodes' end poses
SATURATED = 0.99  #: |action| above this is at its bound (tanh's +-1, or clipped noise)
#: the real car's Dreamer runs (the L2D authors' logs): each episode's end, as ``end_of`` gives
REAL_ENDS = Path(__file__).resolve().parent.parent / "sim" / "data" / "real_dreamer_ends.json"
#: the real logs' folders per track (L2D_FACTS: Track 1 = figure_8, 2 = track, 3 = square)
REAL_FOLDERS = {"1": "figure_8", "2": "track", "3": "square"}
REAL_WARMUP_STEPS = 20  #: the real logs' first 20 steps of an episode stand still


def end_of(steps: int, terminal: bool, x: float, y: float, steering: np.ndarray,
           speed_action: np.ndarray | None = None) -> dict:
    """One episode's end, JSON-able: what :func:`longest_streak` and the tables read."""
    def share(a: np.ndarray) -> float:
        return round(float(np.mean(np.abs(a) > SATURATED)), 3) if len(a) else 0.0
    return {"steps": int(steps), "terminal": bool(terminal),
            "end_xy": [round(float(x), 3), round(float(y), 3)],
            "saturated_steering": share(np.asarray(steering, float)),
            "saturated_speed": None if speed_action is None
            else share(np.asarray(speed_action, float))}


def tub_end(records: list[dict], task: Task) -> dict:
    """The end of an episode tub's records (``tubs.read_tub``): the pilot's actions, the
    odometry's last pose."""
    last = records[-1] if records else {}
    steering = np.array([r[ch.PILOT_ANGLE] for r in records], float)
    speed = (np.array([task.speed_action(r[ch.PILOT_SPEED]) for r in records], float)
             if task.controls_speed else None)
    return end_of(len(records), bool(last.get(ch.TERMINAL, False)),
                  float(last.get(ch.POSE_X, 0.0)), float(last.get(ch.POSE_Y, 0.0)),
                  steering, speed)


def same_end(a: dict, b: dict) -> bool:
    """Two disengagements at the same spot: within ``STEPS_APART`` and ``METRES_APART``."""
    (ax, ay), (bx, by) = a["end_xy"], b["end_xy"]
    return (a["terminal"] and b["terminal"] and abs(a["steps"] - b["steps"]) <= STEPS_APART
            and math.hypot(ax - bx, ay - by) <= METRES_APART)


def longest_streak(ends: list[dict]) -> int:
    """The most consecutive episodes each ending where the one before did (1: none did; 0: no
    disengagement at all)."""
    best = cur = 0
    prev = None
    for e in ends:
        cur = (cur + 1 if prev is not None and same_end(prev, e) else 1) if e["terminal"] else 0
        best, prev = max(best, cur), e
    return best


def run_stuck(ends: list[dict]) -> dict:
    """A run's stuck numbers for its JSON (``bench learn``/``task1``)."""
    sat = [e["saturated_steering"] for e in ends]
    speed = [e["saturated_speed"] for e in ends if e["saturated_speed"] is not None]
    return {"longest_streak": longest_streak(ends),
            "saturated_steering": sat, "saturated_speed": speed or None,
            "median_saturated_steering": round(float(np.median(sat)), 3) if sat else None}


# --- the real car ------------------------------------------------------------------------------
def real_log_ends(path: Path) -> list[dict]:
    """Each driving episode's end in one real log (``record_*.csv.gz``: ``;``-separated,
    T265 plan view x = PosX, y = -PosZ, origin reset near each start; steering as commanded,
    pre-clip)."""
    episodes: dict[str, list[dict]] = {}
    with gzip.open(path, "rt") as f:
        for row in csv.DictReader(f, delimiter=";"):
            if int(row["Step"]) > REAL_WARMUP_STEPS:
                episodes.setdefault(row["Episode"], []).append(row)
    ends = []
    for rows in episodes.values():
        last = rows[-1]
        steps = len(rows)
        ends.append(end_of(steps, steps < 1000, float(last["PosX"]), -float(last["PosZ"]),
                           np.array([float(r["Steering"]) for r in rows])))
    return ends


def derive_real_ends(logs: Path) -> dict:
    """``real_dreamer_ends.json`` from the logs' folder (``real_logs/dreamer``)."""
    tracks = {t: [{"log": p.name, "ends": real_log_ends(p)}
                  for p in sorted((Path(logs) / folder).glob("record_*.csv.gz"))]
              for t, folder in REAL_FOLDERS.items()}
    return {"about": "Each episode's end of every real-car Dreamer run (Task 1): driving "
            "steps, disengaged or not (1000 steps: full), the T265 end pose relative to the "
            "episode start (x = PosX, y = -PosZ) and the share of steps with |steering| > "
            f"{SATURATED} (as commanded, pre-clip). Derived by donkey_l2d.bench.stuck."
            "derive_real_ends from the L2D authors' public logs (ari-viitala/RLDonkeyCar, MIT "
            "licence, analysis/results/real_dreamer).", "tracks": tracks}


def write_real_ends(logs: Path, path: Path = REAL_ENDS) -> Path:
    """Write :func:`derive_real_ends` with one episode per line (a readable diff)."""
    data = derive_real_ends(logs)
    tracks = ",\n".join(
        f"  {json.dumps(t)}: [\n" + ",\n".join(
            f"  {{\"log\": {json.dumps(run['log'])}, \"ends\": [\n    "
            + ",\n    ".join(json.dumps(e, separators=(",", ":")) for e in run["ends"]) + "]}"
            for run in runs) + "]"
        for t, runs in data["tracks"].items())
    text = f'{{"about": {json.dumps(data["about"])},\n "tracks": {{\n{tracks}\n }}}}\n'
    path.write_text(text)
    return path


def real_stuck() -> dict[str, list[dict]]:
    """Per track, each real Dreamer run's ``run_stuck`` numbers, with its log's name."""
    data = json.loads(REAL_ENDS.read_text())
    return {t: [{"log": run["log"], **run_stuck(run["ends"])} for run in runs]
            for t, runs in data["tracks"].items()}
