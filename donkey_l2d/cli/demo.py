"""``donkey-l2d demo``: Dreamer learns to drive the sim car, or (``--expert``) the sim expert
drives a few laps."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING

from ..sim.tracks import TRACK_NAMES
from .common import threads_arg

if TYPE_CHECKING:
    from .common import Subparsers


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser("demo", allow_abbrev=False,
                       help="the main job: Dreamer learns to drive the sim car "
                       "(embedded broker + trainer + a car from the l2d template); writes a report")
    p.add_argument("--track", default="1", help=f"one of {', '.join(TRACK_NAMES)}, "
                   "random:<seed> or file:<twin.json> (donkey-l2d twin fit)")
    p.add_argument("--agent", default="dreamer", help="the learning agent (dreamer, sac, ...)")
    p.add_argument("--preset", default=None, help="the agent's preset (default: its own)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--budget-min", type=float, default=30.0,
                   help="stop after this many minutes of wall clock without a full episode")
    p.add_argument("--max-steps", type=int, default=20_000, help="driving-step budget")
    p.add_argument("--out", default="runs", help="folder for run folders")
    threads_arg(p)
    e = p.add_argument_group("expert demo (no learning)")
    e.add_argument("--expert", action="store_true",
                   help="instead: the sim expert drives --laps laps (a one-minute look)")
    e.add_argument("--laps", type=int, default=3, help="laps the expert drives (default 3)")
    e.add_argument("--speed", type=float, default=0.5, help="speed set-point, m/s")
    e.add_argument("--realtime", action="store_true", help="pace the loop at 20 Hz")
    p.set_defaults(func=run_demo)


def run_demo(args: argparse.Namespace) -> int:
    if not args.expert:
        return _learning_demo(args)
    from ..sim.expert_laps import run_expert_demo

    if args.laps < 1:
        raise SystemExit("donkey-l2d demo: --laps must be >= 1")
    summary = run_expert_demo(out=args.out, track=args.track, laps=args.laps, seed=args.seed,
                              speed=args.speed, realtime=args.realtime)
    times = ", ".join(f"{t:.2f}" for t in summary["lap_times_s"])
    print(f"{summary['track']}: {summary['laps']} laps in {summary['sim_time_s']} s of driving "
          f"({summary['steps']} steps, {summary['wall_time_s']} s wall); lap times [{times}] s; "
          f"left the track: {summary['left_track']}")
    print(f"run folder: {summary['run_dir']}")
    for name in summary["files"].values():
        print(f"  {summary['run_dir']}/{name}")
    return 0 if summary["laps"] >= args.laps and not summary["left_track"] else 1


def _learning_demo(args: argparse.Namespace) -> int:
    from ..demo import run_demo as run_learning_demo
    from ..trainer.loop import LoopError

    if args.budget_min <= 0 or args.max_steps < 1:
        raise SystemExit("donkey-l2d demo: --budget-min and --max-steps must be positive")
    try:
        summary = run_learning_demo(agent=args.agent, track=args.track, out=args.out,
                                    preset=args.preset, seed=args.seed,
                                    budget_min=args.budget_min, max_steps=args.max_steps,
                                    threads=args.threads)
    except LoopError as e:
        print(f"donkey-l2d demo: {e}", file=sys.stderr)
        return 1
    return 0 if summary["steps_to_first_full"] is not None else 1
