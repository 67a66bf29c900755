"""``donkey-l2d bench SUB``: the benchmarks. This module makes the group and lists its
subcommands in the order ``donkey-l2d bench --help`` shows them; it holds the speed
benchmarks (sim, transfer, latency, updates, gpu, startup) and ``bench detector``;
bench_learn.py, bench_suites.py and bench_checks.py hold the others."""

from __future__ import annotations

import argparse
import json
from collections.abc import Callable
from typing import TYPE_CHECKING

from ..agents.base import DEVICES
from . import bench_checks, bench_learn, bench_suites
from .common import comma_list, print_result, threads_arg

if TYPE_CHECKING:
    from .common import Subparsers


def add_parser(sub: Subparsers) -> None:
    p = sub.add_parser("bench", allow_abbrev=False, help="benchmarks (speed and learning targets)")
    bsub = p.add_subparsers(dest="bench", required=True)
    adders: tuple[Callable[[Subparsers], None], ...] = (
        _add_sim, _add_transfer, _add_latency, _add_updates,
        bench_learn.add_learn, bench_learn.add_loop,
        bench_suites.add_task1, bench_suites.add_task2, bench_suites.add_task3,
        bench_suites.add_report, _add_gpu, bench_learn.add_actor_probe, _add_startup,
        _add_detector, bench_checks.add_fidelity, bench_checks.add_fuzz, bench_checks.add_soak,
        bench_suites.add_compare)
    for add in adders:
        add(bsub)


# --- bench sim -----------------------------------------------------------------------------------
def _add_sim(bsub: Subparsers) -> None:
    s = bsub.add_parser("sim", allow_abbrev=False,
                        help="simulator steps/s on one thread, physics + render")
    s.add_argument("--steps", type=int, default=5000, help="steps to time (default 5000)")
    s.add_argument("--track", default="1", help="the track driven (default 1)")
    s.add_argument("--look", default="room", help="the camera's look: room (the default: "
                   "every effect on) or clean")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    s.set_defaults(func=run_sim)


def run_sim(args: argparse.Namespace) -> int:
    from ..bench.sim_speed import bench_sim

    if args.steps < 10:
        raise SystemExit("donkey-l2d bench sim: --steps must be >= 10")
    result = bench_sim(steps=args.steps, track=args.track, look=args.look)
    return print_result(result, args.json)


# --- bench transfer ------------------------------------------------------------------------------
def _add_transfer(bsub: Subparsers) -> None:
    t = bsub.add_parser("transfer", allow_abbrev=False,
                        help="trainer -> car weights round trip (~5 MB, loopback)")
    t.add_argument("--rounds", type=int, default=30, help="round trips to time (default 30)")
    t.add_argument("--broker", default=None, help="use this broker instead of a private one")
    t.add_argument("--json", action="store_true", help="print one JSON object")
    t.set_defaults(func=run_transfer)


def run_transfer(args: argparse.Namespace) -> int:
    from ..bench.transfer import bench_transfer

    return print_result(bench_transfer(rounds=args.rounds, broker=args.broker), args.json)


# --- bench latency, bench updates ----------------------------------------------------------------
def _add_latency(bsub: Subparsers) -> None:
    la = bsub.add_parser("latency", allow_abbrev=False,
                         help="car-side step (preprocess + policy), one thread")
    la.add_argument("--agent", required=True, help="the agent whose car-side policy is timed")
    la.add_argument("--steps", type=int, default=1000, help="steps to time (default 1000)")
    la.add_argument("--preset", default=None, help="the agent's preset (default: its own)")
    la.add_argument("--json", action="store_true", help="print one JSON object")
    la.set_defaults(func=run_latency)


def run_latency(args: argparse.Namespace) -> int:
    from ..bench.agent_speed import bench_latency

    return print_result(bench_latency(args.agent, args.steps, args.preset), args.json)


def _add_updates(bsub: Subparsers) -> None:
    up = bsub.add_parser("updates", allow_abbrev=False,
                         help="seconds per learner update and per full episode")
    up.add_argument("--agent", required=True, help="the learning agent to time")
    up.add_argument("--preset", default=None,
                    help="preset, or several to compare in one run: cpu,paper")
    up.add_argument("--updates", type=int, default=50, help="updates to time (per preset)")
    threads_arg(up)
    up.add_argument("--device", choices=DEVICES, default=None,
                    help="where the learner trains (default: the preset's, auto: CUDA when "
                    "torch sees a GPU)")
    up.add_argument("--beside-car", action="store_true",
                    help="time the updates while a sim car drives beside them (its own process, "
                    "unpaced: one busy core)")
    up.add_argument("--json", action="store_true", help="print one JSON object")
    up.set_defaults(func=run_updates)


def run_updates(args: argparse.Namespace) -> int:
    from ..bench.agent_speed import bench_updates

    presets = args.preset.split(",") if args.preset else [None]
    results = [bench_updates(args.agent, p, args.updates, args.threads, args.beside_car,
                             args.device) for p in presets]
    return print_result(results[0] if len(results) == 1 else
                        {"bench": "updates", "agent": args.agent, "presets": results},
                        args.json)


# --- bench gpu -----------------------------------------------------------------------------------
def _add_gpu(bsub: Subparsers) -> None:
    gp = bsub.add_parser("gpu", allow_abbrev=False,
                         help="check a GPU machine end to end: Dreamer's two presets' and SAC's "
                         "s per update on CUDA (and on this CPU), then a short Task 1 cell "
                         "trained on CUDA")
    gp.add_argument("--task1-steps", type=int, default=3000,
                    help="driving-step budget of the Task 1 cell (default 3000)")
    gp.add_argument("--budget-min", type=float, default=10.0,
                    help="wall-clock budget of the Task 1 cell (default 10)")
    gp.add_argument("--no-cpu", action="store_true", help="skip the CPU column")
    gp.add_argument("--json", action="store_true", help="print one JSON object")
    gp.set_defaults(func=run_gpu)


def run_gpu(args: argparse.Namespace) -> int:
    from ..bench.gpu_check import bench_gpu, print_gpu

    result = bench_gpu(args.task1_steps, args.budget_min, cpu_too=not args.no_cpu,
                       progress=not args.json)
    if args.json:
        print(json.dumps(result))
    else:
        print_gpu(result)
    return 0


# --- bench startup -------------------------------------------------------------------------------
def _add_startup(bsub: Subparsers) -> None:
    st = bsub.add_parser("startup", allow_abbrev=False,
                         help="the car's start-up: seconds to built, peak memory, modules")
    st.add_argument("--agent", default="dreamer", help="the agent the car drives")
    st.add_argument("--runs", type=int, default=3, help="fresh car processes (median)")
    st.add_argument("--json", action="store_true", help="print one JSON object")
    st.set_defaults(func=run_startup)


def run_startup(args: argparse.Namespace) -> int:
    from ..bench.startup import bench_startup

    return print_result(bench_startup(args.agent, args.runs), args.json)


# --- bench detector ------------------------------------------------------------------------------
def _add_detector(bsub: Subparsers) -> None:
    d = bsub.add_parser("detector", allow_abbrev=False,
                        help="disengagement detector vs the sim's ground truth")
    d.add_argument("--tracks", default="1,2,3", help="comma-separated tracks")
    d.add_argument("--episodes", type=int, default=40, help="departure episodes per track")
    d.add_argument("--clean-episodes", type=int, default=5, help="clean expert episodes per track")
    d.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    d.add_argument("--look", default="room", help="the sim camera's look: room or clean")
    d.add_argument("--json", action="store_true", help="print one JSON object")
    d.set_defaults(func=run_detector)


def run_detector(args: argparse.Namespace) -> int:
    from ..bench.detector import bench_detector

    result = bench_detector(tracks=tuple(comma_list(args.tracks)), episodes=args.episodes,
                            clean_episodes=args.clean_episodes, seed=args.seed, look=args.look)
    return print_result(result, args.json)
