"""The real car's hardware: ``donkey-l2d check-hardware`` and ``step-test``."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from .common import Subparsers


def add_parser(sub: Subparsers) -> None:
    _add_check_hardware(sub)
    _add_step_test(sub)


def _add_check_hardware(sub: Subparsers) -> None:
    p = sub.add_parser("check-hardware", allow_abbrev=False,
                       help="try the real car's camera, detector strip, odometry, servo/ESC "
                       "and buttons: one PASS/FAIL line each, exit 1 on any failure")
    p.add_argument("--car", default=".", help="the car folder (config.py + myconfig.py)")
    p.add_argument("--only", default=None,
                   help="comma-separated checks: camera,detector,odometry,pwm,buttons (all)")
    p.add_argument("--yes", action="store_true",
                   help="answer yes to the questions (wheels off the ground, ready to push)")
    p.add_argument("--seconds", type=float, default=5.0,
                   help="how long to push the car and to wait for the button presses")
    p.set_defaults(func=run_check_hardware)


def run_check_hardware(args: argparse.Namespace) -> int:
    from ..check_hardware import run

    return run(args)


def _add_step_test(sub: Subparsers) -> None:
    from ..step_test import DEFAULT_SECONDS, DEFAULT_THROTTLES

    p = sub.add_parser("step-test", allow_abbrev=False,
                       help="drive the real car (wheels on the floor) through throttle steps: "
                       "steady speed per throttle, suggested PD_START_THROTTLE, and whether "
                       "PD_MAX_THROTTLE reaches Task 1's and Task 3's speeds")
    p.add_argument("--car", default=".", metavar="DIR",
                   help="the car folder (config.py + myconfig.py)")
    p.add_argument("--throttles", default=DEFAULT_THROTTLES, metavar="LIST",
                   help="comma-separated throttles in (0, 1], driven in increasing order "
                   f"(default {DEFAULT_THROTTLES}); above PD_MAX_THROTTLE is allowed, with a "
                   "warning")
    p.add_argument("--seconds", type=float, default=DEFAULT_SECONDS, metavar="S",
                   help=f"how long each throttle is held (default {DEFAULT_SECONDS:g})")
    p.add_argument("--yes", action="store_true",
                   help="answer yes to the question (wheels on the floor, clear run ahead)")
    p.add_argument("--plot", default=None, metavar="PNG",
                   help="PNG of speed vs time per step (default: step_test.png in the car "
                   "folder)")
    p.set_defaults(func=run_step_test)


def run_step_test(args: argparse.Namespace) -> int:
    from ..step_test import run

    return run(args)
