"""Car tubs as the arrays a fit needs, and tubs written in the car's own schema.

Why one place: the fit must read exactly what a car records (``parts/recorder.py``), and the
L2D importer and the tests' sim-made tubs must write the same keys, so a twin fitted from
imported logs and one fitted from a user's car go through the same reader.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import channels as ch
from .._donkeycar import close_tub, import_donkeycar
from ..episode_checks import BadEpisode
from ..parts.recorder import TUB_SCHEMA
from ..tubs import find_tubs, read_tub

#: the car's tub schema without the camera frame: the L2D logs hold no images, and donkeycar's
#: Tub writes a record without an ``image_array`` input as any other (an empty images/)
POSE_SCHEMA: list[tuple[str, str]] = [kt for kt in TUB_SCHEMA if kt[0] != ch.CAM_IMAGE]
#: the real car's control period (L2D_FACTS): what a tub without timestamps is read at
NOMINAL_DT_S = 0.05
#: the tub metadata key that says what a drive was for (``twin fit`` picks its data by it)
KIND_KEY = "drive_kind"
DRIVE_KINDS = ("laps", "step_test", "steering_sweep", "random")
#: kinds whose steering commands do not answer the car's path: what the steering map is fitted
#: from where there are any
OPEN_LOOP_STEERING = ("steering_sweep", "random")


@dataclass(frozen=True)
class Drive:
    """One episode tub: per record the pose and speed measured before its action, and the
    action (actuated steering and throttle, the speed set-point); NaN where a value is absent."""

    name: str
    t: np.ndarray  #: s since the first record
    xy: np.ndarray  #: (n, 2) m, the episode's odometry frame (start at the origin, facing +y)
    speed: np.ndarray  #: m/s
    steering: np.ndarray  #: actuated, [-1, 1], + = right
    throttle: np.ndarray  #: as sent to the ESC
    setpoint: np.ndarray  #: m/s (NaN: driven by hand, no set-point)
    kind: str | None = None  #: one of DRIVE_KINDS, from the tub's metadata (None: untagged)

    def __len__(self) -> int:
        return len(self.t)


def _column(records: list[dict], *keys: str) -> np.ndarray:
    """The first of ``keys`` a record holds, per record (None -> NaN)."""
    def value(r: dict) -> float:
        for k in keys:
            v = r.get(k)
            if v is not None:
                return float(v)
        return math.nan
    return np.array([value(r) for r in records], dtype=np.float64)


def _times(records: list[dict]) -> np.ndarray:
    ms = _column(records, ch.OBS_TIME_MS)
    if len(ms) > 1 and np.all(np.isfinite(ms)) and np.all(np.diff(ms) > 0):
        return (ms - ms[0]) / 1000.0
    return np.arange(len(records)) * NOMINAL_DT_S


def read_drive(tub_dir: str | os.PathLike) -> Drive:
    """A tub as a :class:`Drive`; a ValueError naming the tub when it has no poses."""
    try:
        records, meta = read_tub(tub_dir)
    except BadEpisode as e:
        raise ValueError(f"{tub_dir}: {e}") from None
    kind = meta.get(KIND_KEY)
    if kind is not None and kind not in DRIVE_KINDS:
        raise ValueError(f"{tub_dir}: metadata {KIND_KEY}={kind!r}: expected one of "
                         f"{', '.join(DRIVE_KINDS)}")
    xy = np.column_stack([_column(records, ch.POSE_X), _column(records, ch.POSE_Y)])
    if len(records) < 2 or not np.isfinite(xy).all(axis=1).any():
        raise ValueError(f"{tub_dir}: no poses ({ch.POSE_X}, {ch.POSE_Y}) in its records: "
                         "record with odometry (T265 or wheel encoders)")
    return Drive(name=Path(tub_dir).name, t=_times(records), xy=xy,
                 speed=_column(records, ch.SPEED),
                 steering=np.clip(_column(records, ch.USER_ANGLE, ch.PILOT_ANGLE), -1.0, 1.0),
                 throttle=_column(records, ch.USER_THROTTLE, ch.PILOT_THROTTLE),
                 setpoint=_column(records, ch.PILOT_SPEED), kind=kind)


def read_drives(paths: Sequence[str | os.PathLike]) -> list[Drive]:
    """Every tub under ``paths`` (tubs or folders of tubs), in name order."""
    return [read_drive(p) for p in find_tubs(paths)]


def write_tub(folder: str | os.PathLike, records: Iterable[dict], metadata: dict[str, str]
              ) -> int:
    """Write ``records`` (keys of :data:`POSE_SCHEMA`) as a donkeycar tub with donkeycar's own
    Tub class; the number written. A folder that exists is an error: tubs are never merged."""
    folder = Path(folder)
    if folder.exists():
        raise ValueError(f"{folder} already exists: choose an empty --out folder")
    import_donkeycar()
    from donkeycar.parts.tub_v2 import Tub

    keys, types = zip(*POSE_SCHEMA)
    tub = Tub(str(folder), inputs=list(keys), types=list(types),
              metadata=[f"{k}:{v}" for k, v in metadata.items()], max_catalog_len=2000)
    n = 0
    try:
        for record in records:
            tub.write_record(record)
            n += 1
    finally:
        close_tub(tub)
    return n
