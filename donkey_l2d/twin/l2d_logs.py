"""The original L2D code's CSV logs as car tubs, one tub per episode.

Why: the original code's users (and the public L2D logs, ``../shared/data/real_logs``) have
their driving in this form, and the fit reads tubs only. A row per control step,
``Episode;Step;Time;Steering;Throttle;TargetSpeed;SpeedX;SpeedY;SpeedZ;PosX;PosY;PosZ``.

What a tub gets, and why:
- Only the driving steps: from the first row with a set-point above zero (the 20 warm-up
  steps standing still are not an episode's, as on our car), and never a row before Step 12,
  which may still hold the previous episode's pose before the T265 re-zeroed.
- The pose in the car's frame (``parts/odometry.py``): x = PosX, y = -PosZ, speed the
  horizontal norm of the T265 velocity. The logs hold no orientation: ``l2d/yaw`` is the
  direction of travel (held while the car stands), which the fit never reads.
- No camera frames exist in the logs, so the tubs have no image key at all (donkeycar's Tub
  writes such records as any other): they are for fitting, never for a learner.
- Steering as commanded (``pilot/angle``, may exceed 1) and as actuated (``user/angle``,
  clipped), Throttle as the PD sent it, reward +1 a step and -10 where the detector ended it.
- ``drive_kind`` in the metadata: ``random`` for a run's first ``RANDOM_EPISODES`` episodes
  (the seed episodes, the open-loop steering the fit prefers), ``laps`` for the rest.
"""

from __future__ import annotations

import csv
import gzip
import hashlib
import io
import math
import os
from collections.abc import Iterator, Sequence
from datetime import datetime
from pathlib import Path

import numpy as np

from .. import channels as ch
from .drives import KIND_KEY, write_tub

COLUMNS = ("Episode", "Step", "Time", "Steering", "Throttle", "TargetSpeed", "SpeedX",
           "SpeedY", "SpeedZ", "PosX", "PosY", "PosZ")
#: the first row whose pose the T265 has re-zeroed (car_calibration.json, "warmup")
FIRST_FRESH_STEP = 12
#: driving steps of a full episode; one that ended earlier was ended by the detector
FULL_EPISODE_STEPS = 1000
#: m/s below which the direction of travel is noise
MOVING_MPS = 0.1
#: the L2D runs' first episodes are the random policy's seed episodes (Dreamer's 5); the
#: rest are the learner's laps
RANDOM_EPISODES = 5


def _open_text(path: Path) -> io.TextIOBase:
    if path.suffix == ".gz":
        return io.TextIOWrapper(gzip.open(path, "rb"), encoding="utf-8")
    return open(path, encoding="utf-8", newline="")


def read_l2d_csv(path: str | os.PathLike) -> dict[int, list[dict[str, str]]]:
    """Rows of an L2D log by episode number, in file order."""
    path = Path(path)
    episodes: dict[int, list[dict[str, str]]] = {}
    try:
        with _open_text(path) as f:
            reader = csv.DictReader(f, delimiter=";")
            missing = [c for c in COLUMNS if c not in (reader.fieldnames or [])]
            if missing:
                raise ValueError(f"{path}: not an L2D log (no column {', '.join(missing)})")
            for row in reader:
                episodes.setdefault(int(row["Episode"]), []).append(row)
    except (OSError, EOFError, UnicodeDecodeError, csv.Error) as e:
        raise ValueError(f"cannot read L2D log {path}: {e}") from None
    except (TypeError, ValueError) as e:
        raise ValueError(f"{path}: malformed L2D log row ({e})") from None
    return episodes


def _driving_rows(rows: list[dict[str, str]]) -> list[dict[str, str]]:
    for i, row in enumerate(rows):
        if int(row["Step"]) >= FIRST_FRESH_STEP and float(row["TargetSpeed"]) > 0.0:
            return rows[i:]
    return []


def _records(rows: list[dict[str, str]]) -> Iterator[dict]:
    """The car tub's records of an episode's driving rows."""
    terminal_end = len(rows) < FULL_EPISODE_STEPS
    t0 = datetime.fromisoformat(rows[0]["Time"])
    yaw = math.pi / 2  # the car faces +y at the start (parts/odometry.py)
    for i, row in enumerate(rows):
        f = {k: float(row[k]) for k in COLUMNS[3:]}
        vx, vy = f["SpeedX"], -f["SpeedZ"]
        speed = math.hypot(vx, vy)
        if speed > MOVING_MPS:
            yaw = math.atan2(vy, vx)
        last = i == len(rows) - 1
        ms = (datetime.fromisoformat(row["Time"]) - t0).total_seconds() * 1000.0
        yield {ch.SPEED: speed, ch.POSE_X: f["PosX"], ch.POSE_Y: -f["PosZ"], ch.YAW: yaw,
               ch.USER_ANGLE: float(np.clip(f["Steering"], -1.0, 1.0)),
               ch.USER_THROTTLE: f["Throttle"], ch.USER_MODE: ch.MODE_LOCAL,
               ch.PILOT_ANGLE: f["Steering"], ch.PILOT_SPEED: f["TargetSpeed"],
               ch.PILOT_THROTTLE: f["Throttle"],
               ch.REWARD: -10.0 if last and terminal_end else 1.0,
               ch.TERMINAL: last and terminal_end,
               ch.TRUNCATED: last and not terminal_end,
               ch.EPISODE_STEP: i, ch.POLICY_VERSION: 0, ch.OBS_TIME_MS: int(round(ms))}


def _stem(path: Path) -> str:
    name = path.name
    for suffix in (".gz", ".csv"):
        name = name.removesuffix(suffix)
    return "".join(c if c.isalnum() or c in "_-" else "-" for c in name)


def import_l2d(csv_files: Sequence[str | os.PathLike], out: str | os.PathLike
               ) -> list[tuple[Path, int]]:
    """One tub per episode of each log under ``out`` (``<log>-ep<NNN>``): (tub, records)."""
    if not csv_files:
        raise ValueError("no L2D logs given: --csv FILE [FILE ...]")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    written = []
    for path in map(Path, csv_files):
        if not path.is_file():
            raise ValueError(f"{path}: no such file")
        for number, rows in sorted(read_l2d_csv(path).items()):
            driving = _driving_rows(rows)
            if len(driving) < 2:
                continue
            episode_id = hashlib.md5(f"{path.name}:{number}".encode()).hexdigest()
            meta = {"episode_id": episode_id, "source": f"L2D log {path.name} episode {number}",
                    "images": "none (the L2D logs hold no camera frames)",
                    KIND_KEY: "random" if number <= RANDOM_EPISODES else "laps"}
            tub = out / f"{_stem(path)}-ep{number:03d}"
            written.append((tub, write_tub(tub, _records(driving), meta)))
    if not written:
        raise ValueError("the L2D logs given hold no driving steps")
    return written
