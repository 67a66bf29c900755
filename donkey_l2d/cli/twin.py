"""``donkey-l2d twin``: a calibrated twin of your own car and track (issue 29).

``import-l2d`` turns the original L2D code's CSV logs into car tubs; ``fit`` fits the twin
file (a track entry of ``sim/data/l2d_tracks.json``'s schema plus the car's dynamics) from
tubs, so the fit reads tubs only.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .common import Subparsers


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser("twin", allow_abbrev=False,
                       help="a calibrated twin of your own car and track from a few minutes "
                       "of real driving: import L2D logs, fit the twin file")
    twin = p.add_subparsers(dest="twin_command", required=True)
    imp = twin.add_parser("import-l2d", allow_abbrev=False,
                          help="original L2D CSV logs (.csv or .csv.gz) as donkeycar tubs, "
                          "one tub per episode (no camera frames: the logs hold none)")
    imp.add_argument("--csv", nargs="+", required=True, metavar="FILE",
                     help="L2D logs (Episode;Step;Time;Steering;Throttle;TargetSpeed;...)")
    imp.add_argument("--out", required=True, metavar="DIR", help="folder for the tubs")
    imp.set_defaults(func=run_import)
    fit = twin.add_parser("fit", allow_abbrev=False,
                          help="fit the twin file from tubs: the centerline from the laps, the "
                          "start pose, the steering map and delay, the speed response")
    fit.add_argument("--tubs", nargs="+", required=True, metavar="DIR",
                     help="tubs, or folders of tubs (a car's data folder)")
    fit.add_argument("--out", required=True, metavar="FILE", help="the twin file to write")
    fit.add_argument("--width", type=float, default=None, metavar="M",
                     help="the track's width in metres, measured with a tape (default 0.4, "
                     "the L2D tracks')")
    fit.add_argument("--name", default=None,
                     help="the track's key in the file (default: the file's name)")
    fit.set_defaults(func=run_fit)


def run_import(args: argparse.Namespace) -> int:
    from ..twin.l2d_logs import import_l2d

    written = import_l2d(args.csv, args.out)
    steps = sum(n for _, n in written)
    print(f"import-l2d: {len(written)} tubs, {steps} records in {args.out}")
    return 0


def _summary(entry: dict[str, Any]) -> list[str]:
    res, pose, steer = entry["residuals"], entry["start_pose"], entry["car"]["steering"]
    lines = [f"laps: {entry['laps']['n_laps_used']} used of {entry['laps']['n_laps_found']}",
             f"length: {entry['length_m']:.3f} m (se {entry['length_se_m']:.3f})",
             f"residuals: lap median distance {res['lap_median_dist_m']['median']:.3f} m, "
             f"lap p90 {res['lap_p90_dist_m']['median']:.3f} m",
             f"centerline se: median {entry['centerline_se_m']['median']:.3f} m",
             f"start heading: {pose['heading_deg']:.1f} deg, "
             f"{pose['signed_offset_from_centerline_m']:+.3f} m off the centerline",
             f"width: {entry['width_m']} m (laps' band {entry['width_check']['laps_band_m']} m)",
             "steering: A {A[value]:.3f} u0 {u0[value]:+.3f} w {w[value]:.3f} delay "
             "{delay_steps[value]:.2f} steps, lever arm {lever_arm_m[value]:.3f} m".format(**steer)]
    speed = entry["car"]["speed"]
    if speed is not None:
        lines.append("speed: gain {gain[value]:.3g} deadband {deadband[value]:.3f} lag "
                     "{lag_s[value]:.3f} s".format(**speed))
    return lines


def run_fit(args: argparse.Namespace) -> int:
    from ..sim.tracks import DEFAULT_WIDTH_M
    from ..twin.fit import fit_twin, write_twin

    name = args.name or Path(args.out).stem
    doc = fit_twin(args.tubs, DEFAULT_WIDTH_M if args.width is None else args.width, name)
    entry = doc["tracks"][name]
    out = write_twin(doc, args.out)
    print(f"twin fit: {out} (track {name!r})")
    for line in _summary(entry):
        print(f"  {line}")
    for warning in entry["warnings"]:
        print(f"donkey-l2d: warning: {warning}", file=sys.stderr)
    return 0
