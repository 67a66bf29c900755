"""The real car's stuck numbers, beside the sim's (``bench compare``): each episode's end of
the L2D authors' Dreamer runs, derived from their logs (``real_dreamer_ends.json``). The rule
that counts a streak is the loop's own (:mod:`donkey_l2d.trainer.stuck`), applied to them.
"""

from __future__ import annotations

import csv
import gzip
import json
from pathlib import Path

import numpy as np

from ..trainer.stuck import (
    SATURATED,
    end_of,
    run_stuck,
)

#: the real car's Dreamer runs (the L2D authors' logs): each episode's end, as ``end_of`` gives
REAL_ENDS = Path(__file__).resolve().parent.parent / "sim" / "data" / "real_dreamer_ends.json"
#: the real logs' folders per track (L2D_FACTS: Track 1 = figure_8, 2 = track, 3 = square)
REAL_FOLDERS = {"1": "figure_8", "2": "track", "3": "square"}
REAL_WARMUP_STEPS = 20  #: the real logs' first 20 steps of an episode stand still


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
