"""A twin file (``donkey-l2d twin fit``) as a sim track: ``--track file:mytrack.json``.

Why here: every place that takes a track (``SIM_TRACK``, the gymnasium env, ``demo``) reads it
with :func:`~donkey_l2d.sim.tracks.load_track`, so one ``file:`` spec there serves them all;
and the sim car takes the file's fitted dynamics (its ``car`` block) from the track it is
placed on, so the twin's car drives the twin's track without a second option.

What the car block changes, and why only that: the steering map, its FIR (the leading
positive lobe, renormalised, as ``CarParams.from_calibration`` reads the shipped one) and the
speed response. The fitted speed model ``dv/dt = gain (throttle - deadband) - v / lag`` has no
rolling, quadratic or turning drag of its own: its deadband and lag hold their share at the
speeds it was fitted at, so the sim car drops those terms rather than counting them twice.
Everything else (geometry, noise, battery) stays the calibrated car's.
"""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import Any

from .car import CarParams
from .tracks import Track, TrackError, _track_from_entry, load_track_file

PREFIX = "file:"
#: sane ranges of the fitted values the sim car takes, by field of the twin file's car block
BOUNDS: dict[str, tuple[float, float]] = {
    "steering.c": (-2.0, 2.0), "steering.A": (0.1, 10.0), "steering.u0": (-1.0, 1.0),
    "steering.w": (0.05, 5.0), "speed.gain": (0.1, 1000.0), "speed.deadband": (0.0, 0.9),
    "speed.lag_s": (0.01, 10.0),
}
#: the longest FIR the sim car applies (the fit's STEER_LAGS is 6)
MAX_FIR = 12


def is_file_spec(spec: str) -> bool:
    return str(spec).strip().startswith(PREFIX)


def _value(block: dict[str, Any], field: str) -> float:
    """A fitted value ({"value": x, "se": ...} or a bare number), checked against BOUNDS."""
    part, key = field.split(".")
    raw = block.get(key)
    value = raw.get("value") if isinstance(raw, dict) else raw
    lo, hi = BOUNDS[field]
    if isinstance(value, bool) or not isinstance(value, (int, float)) \
            or not math.isfinite(value) or not lo <= value <= hi:
        raise TrackError(f"twin car block: car.{field} = {value!r} is outside {lo}..{hi}")
    return float(value)


def _fir(steering: dict[str, Any]) -> tuple[float, ...]:
    """The leading positive lobe of the fitted FIR, renormalised (see the module's docstring)."""
    fir = steering.get("fir")
    if not isinstance(fir, list) or not 1 <= len(fir) <= MAX_FIR or not all(
            isinstance(h, (int, float)) and math.isfinite(h) for h in fir):
        raise TrackError(f"twin car block: car.steering.fir must be 1-{MAX_FIR} finite numbers, "
                         f"got {fir!r}")
    peak = max(range(len(fir)), key=lambda i: fir[i])
    end = next((i for i in range(peak, len(fir)) if fir[i] <= 0.0), len(fir))
    lobe = [max(float(h), 0.0) for h in fir[:end]]
    if sum(lobe) <= 0.0:
        raise TrackError(f"twin car block: car.steering.fir has no positive lobe: {fir!r}")
    return tuple(h / sum(lobe) for h in lobe)


def twin_car_params(car: Any, base: CarParams | None = None) -> CarParams:
    """The sim car with the twin's fitted steering and speed response (a TrackError naming
    the field when one is missing or outside BOUNDS)."""
    if not isinstance(car, dict) or not isinstance(car.get("steering"), dict):
        raise TrackError("twin car block: expected an object with a 'steering' block")
    base = base or CarParams.from_calibration()
    steer = car["steering"]
    params = replace(base, steer_c=_value(steer, "steering.c"),
                     steer_A=_value(steer, "steering.A"), steer_u0=_value(steer, "steering.u0"),
                     steer_w=_value(steer, "steering.w"), steer_fir=_fir(steer))
    speed = car.get("speed")
    if speed is None:
        return params
    if not isinstance(speed, dict):
        raise TrackError("twin car block: car.speed must be an object or null")
    return replace(params, accel_gain=_value(speed, "speed.gain"),
                   throttle_deadband=_value(speed, "speed.deadband"),
                   linear_drag=1.0 / _value(speed, "speed.lag_s"),
                   rolling_decel=0.0, quad_drag=0.0, turn_drag=0.0)


def track_car_params(track: Track) -> CarParams | None:
    """The sim car a track brings (a twin's), or None: the calibrated car."""
    car = track.meta.get("car")
    return None if car is None else twin_car_params(car)


def load_twin_track(spec: str) -> Track:
    """``file:PATH``: the one track of a twin file, at the file's own width."""
    path = Path(str(spec).strip()[len(PREFIX):]).expanduser()
    if not path.is_file():
        raise TrackError(f"track {spec!r}: no such file {path}")
    tracks = load_track_file(path)["tracks"]
    if len(tracks) != 1:
        raise TrackError(f"track {spec!r}: {path} holds {len(tracks)} tracks "
                         f"({', '.join(map(str, tracks))}); a file: track holds one")
    (key, entry), = tracks.items()
    width = entry.get("width_m") if isinstance(entry, dict) else None
    if isinstance(width, bool) or not isinstance(width, (int, float)) \
            or not 0.05 <= width <= 5.0:
        raise TrackError(f"track {spec!r}: width_m = {width!r}: expected metres, 0.05-5")
    track = _track_from_entry(str(key), entry, float(width))
    track_car_params(track)  # a bad car block fails here, before anything drives
    return track
