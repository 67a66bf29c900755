"""The twin file: a track entry in the schema of ``sim/data/l2d_tracks.json`` (centerline,
width, start pose, provenance) plus a ``car`` block of the fitted dynamics.

Why a track file: ``sim/tracks.py`` already loads any file of that schema by key, so a twin
is read like the three L2D tracks; every fitted value carries its uncertainty and the data
it came from, so a user (and whoever recalibrates the sim from many twins) can weigh it.
"""

from __future__ import annotations

import json
import math
import os
from pathlib import Path
from typing import Any

import numpy as np

from ..sim.tracks import DEFAULT_WIDTH_M, Pose, Track
from .drives import KIND_KEY, Drive, read_drives
from .dynamics import MIN_OPEN_LOOP_STEPS, fit_speed, fit_steering
from .geometry import closed_length
from .laps import FOURIER_ORDER, Centerline, find_laps, fit_centerline, residuals, start_pose

#: the laps' band (twice their p99 lateral offset) may differ from the width by this factor
#: before a warning (the L2D laps: 0.47 m on a 0.4-0.5 m track)
WIDTH_RATIO_OK = (0.5, 1.3)


def width_check(width: float, spread: dict[str, float]) -> tuple[dict[str, Any], str | None]:
    """The laps' band against the measured width, and a warning when they disagree."""
    band = 2.0 * spread["p99_abs"]
    ratio = band / width
    check = {"width_m": width, "laps_band_m": round(band, 3), "ratio": round(ratio, 3),
             "definition": "laps_band = 2 x p99 |lateral offset| of the aligned laps about the "
                           f"centerline; a warning outside {WIDTH_RATIO_OK[0]}-"
                           f"{WIDTH_RATIO_OK[1]} x the width"}
    if ratio > WIDTH_RATIO_OK[1]:
        return check, (f"the laps spread over a {band:.2f} m band, wider than the {width:.2f} m "
                       "track: measure the width again, or drive steadier laps")
    if ratio < WIDTH_RATIO_OK[0]:
        return check, (f"the laps hold to a {band:.2f} m band, far inside the {width:.2f} m "
                       "track: the width rests on your tape measure alone")
    return check, None


def _direction(points: np.ndarray) -> str:
    x, y = points[:, 0], points[:, 1]
    area = 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))
    return "counter-clockwise seen from above" if area > 0 else "clockwise seen from above"


def _track_entry(name: str, line: Centerline, drives: list[Drive], laps_info: dict[str, Any],
                 width: float) -> tuple[dict[str, Any], list[str]]:
    res = residuals(line)
    check, warning = width_check(width, res["lateral_spread_m"])
    pose = start_pose(drives, line.points)  # the drives that gave laps (fit_twin)
    Track(name, line.points, Pose(0.0, 0.0, pose["heading_rad"]), width)  # drivable, or raise
    se = line.jackknife_m
    entry = {
        "description": f"twin of a user's track, fitted from {laps_info['n_laps_used']} laps",
        "source": f"donkey-l2d twin fit of {len(drives)} tubs with laps: laps split at the "
                  "start line, each rigidly ICP-aligned (frame anchored so first laps need no "
                  "correction), median lateral offset per normalized arclength, closed "
                  f"Fourier series of order {FOURIER_ORDER}",
        "frame": "the car's odometry frame: x right at start, y forward at start, metres, "
                 "origin = the car's position at episode start",
        "n_points": len(line.points), "closed": True,
        "centerline": [[round(float(x), 5), round(float(y), 5)] for x, y in line.points],
        "centerline_order": "starts at the projection of the start pose onto the centerline, "
                            "in driving direction",
        "driving_direction": _direction(line.points),
        "length_m": round(closed_length(line.points), 4),
        "length_se_m": round(line.length_se_m, 4),
        "centerline_se_m": {"median": round(float(np.median(se)), 4),
                            "p90": round(float(np.percentile(se, 90)), 4),
                            "max": round(float(se.max()), 4),
                            "method": "delete-a-group jackknife over episodes (or laps)"},
        "width_m": width, "width_check": check, "start_pose": pose,
        "residuals": {k: v for k, v in res.items() if k != "lateral_spread_m"},
        "lateral_spread_m": res["lateral_spread_m"],
        "drift": {"rigid_correction": line.corrections}, "laps": laps_info,
        "fourier": {"order": FOURIER_ORDER},
    }
    return entry, [warning] if warning else []


def fit_twin(tubs: list[str | os.PathLike], width: float = DEFAULT_WIDTH_M,
             name: str = "twin") -> dict[str, Any]:
    """The twin document of the tubs under ``tubs``; its warnings in ``tracks[name]``."""
    if not (math.isfinite(width) and 0.05 <= width <= 5.0):
        raise ValueError(f"--width {width!r} m: give the track's width measured with a tape, "
                         "0.05-5 m")
    drives = read_drives(tubs)
    # the tests on open floor and the random policy's episodes are no laps of the track
    on_track = [d for d in drives if d.kind in (None, "laps")]
    laps, laps_info = find_laps(on_track)
    line = fit_centerline(laps)
    lap_drives = [on_track[i] for i in sorted({lap.episode for lap in laps})]
    entry, warnings = _track_entry(name, line, lap_drives, laps_info, width)
    entry["car"] = {"steering": fit_steering(drives), "speed": fit_speed(drives)}
    if entry["car"]["speed"] is None:
        warnings.append("no drive starts at rest with its throttle logged: no speed response")
    if not entry["car"]["steering"]["open_loop"]:
        warnings.append(f"under {MIN_OPEN_LOOP_STEPS} moving steps of drives tagged "
                        f"{KIND_KEY}:steering_sweep or random: the steering is fitted from "
                        "every drive, whose closed-loop laps bias its delay")
    entry["warnings"] = warnings
    return {"about": "A calibrated twin of a user's own car and track (donkey-l2d twin fit), "
                     "in the schema of donkey_l2d/sim/data/l2d_tracks.json plus a 'car' block "
                     "of the fitted dynamics; each fitted value with its uncertainty ('se') and "
                     "the data it came from.",
            "tracks": {name: entry}}


def write_twin(doc: dict[str, Any], out: str | os.PathLike) -> Path:
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1) + "\n")
    return out
