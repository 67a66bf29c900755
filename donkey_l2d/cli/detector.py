"""``donkey-l2d calibrate-detector``: the dark fraction over a tub recorded on the track, and a
threshold for the car's disengagement detector."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..config import L2DSettings
    from .common import Subparsers


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser("calibrate-detector", allow_abbrev=False,
                       help="dark fraction over a tub recorded on the track: pick a threshold")
    p.add_argument("tub", help="a tub recorded on the track, e.g. data/manual-<time> from "
                   "`python manage.py drive --manual` (drive a few clean laps)")
    p.add_argument("--car", default=None,
                   help="the car folder whose config.py + myconfig.py give the detector strip "
                   "(DETECTOR_ROWS, DETECTOR_SIDE_MARGIN) and thresholds (default: the current "
                   "folder if it holds a config.py, else the detector's defaults)")
    p.add_argument("--plot", default=None, help="PNG to write (default: <tub>/dark_fraction.png)")
    p.add_argument("--dark-level", type=int, default=None,
                   help="a pixel is dark when R, G and B are all below this (default: the "
                   "car's DETECTOR_DARK_LEVEL)")
    p.add_argument("--min-dark-fraction", type=float, default=None,
                   help="the threshold to compare with (default: the car's "
                   "DETECTOR_MIN_DARK_FRACTION)")
    p.set_defaults(func=run_calibrate_detector)


def run_calibrate_detector(args: argparse.Namespace) -> int:
    from ..bench.calibrate_detector import MIN_USEFUL_THRESHOLD, calibrate_detector
    from ..tubs import require_tub

    tub = Path(args.tub)
    require_tub(tub)
    s, car = _detector_settings(args.car)
    source = f"{car}/config.py + myconfig.py" if car else \
        "the detector's defaults (no --car, no config.py here)"
    level = s.DETECTOR_DARK_LEVEL if args.dark_level is None else args.dark_level
    threshold = s.DETECTOR_MIN_DARK_FRACTION if args.min_dark_fraction is None \
        else args.min_dark_fraction
    print(f"detector from {source}: the bottom {s.DETECTOR_ROWS} rows minus "
          f"{s.DETECTOR_SIDE_MARGIN} px each side, dark below {level}, threshold {threshold}")
    plot = args.plot or str(tub / "dark_fraction.png")
    result = calibrate_detector(tub, out_png=plot, roi=(s.DETECTOR_ROWS, s.DETECTOR_SIDE_MARGIN),
                                dark_level=level, min_dark_fraction=threshold)
    print(f"plot: {plot}")
    suggestion = result["suggested_min_dark_fraction"]
    if suggestion < MIN_USEFUL_THRESHOLD:  # the warnings above say why; 0 cannot be configured
        print("no threshold to suggest: record a tub of clean laps on the track (the plot shows "
              "where the car was off it), or fix DETECTOR_DARK_LEVEL first")
        return 1
    if car:
        print(f"to use the suggestion: DETECTOR_MIN_DARK_FRACTION = {suggestion} in "
              f"{car}/myconfig.py")
    return 0


def _detector_settings(car: str | None) -> tuple[L2DSettings, Path | None]:
    """(the car's L2DSettings, its folder), so the strip calibrated is the strip the car's
    detector watches; (the defaults, None) outside a car folder."""
    from .._donkeycar import load_car_config
    from ..config import L2DSettings

    if car is None:
        if not Path("config.py").is_file():
            return L2DSettings(), None
        car = "."
    if not (Path(car) / "config.py").is_file():
        raise ValueError(f"--car {car}: no config.py there (a car folder holds one)")
    return L2DSettings.from_cfg(load_car_config(car)), Path(car).resolve()
