"""The L2D results: ``donkey-l2d bench task1``, ``task2`` and ``task3`` (the paper's three
tasks, resumable, here or on a Ray cluster with ``--ray``), ``bench report`` (a results folder
-> REPORT.md) and ``bench compare`` (the real car's numbers beside one results folder per sim
look)."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

from .common import set_arg, stop_stuck_arg, threads_arg

if TYPE_CHECKING:
    from ..bench.suite import RayOptions
    from .common import Subparsers


def _suite_args(p: argparse.ArgumentParser, agents: str) -> None:
    p.add_argument("--agents", default=agents, help="comma-separated agents")
    p.add_argument("--seeds", type=int, default=3, help="seeds per agent and track")
    p.add_argument("--first-seed", type=int, default=0,
                   help="seeds are first-seed .. first-seed + seeds - 1")
    p.add_argument("--out", default="results", help="results folder (JSON + PNG)")
    p.add_argument("--work", default="runs/bench",
                   help="folder for the bulky run folders (tubs, checkpoints, final weights)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    threads_arg(p)
    _ray_args(p)


def _ray_args(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("on a Ray cluster (pip install 'donkey-l2d[ray]')")
    g.add_argument("--ray", nargs="?", const="local", default=None, metavar="ADDRESS",
                   help="run the runs as Ray tasks: alone, on a local Ray started for the suite; "
                   "with auto or ray://HOST:PORT, on that cluster (the results folder stays "
                   "here)")
    g.add_argument("--cpus-per-run", type=float, default=2, metavar="N",
                   help="CPUs each run asks Ray for (default 2)")
    g.add_argument("--gpus-per-run", type=float, default=0, metavar="N",
                   help="GPUs each run asks Ray for (default 0; the trainer uses one it gets)")
    g.add_argument("--keep-artifacts", default=None, metavar="DIR",
                   help="a folder every worker can write at the same path (shared storage): "
                   "the workers' whole run folders go there, laid out as --work (default: only "
                   "what later tasks start from comes back to --work)")


def _ray(args: argparse.Namespace) -> RayOptions | None:
    """The Ray options of a suite command (None: without --ray); no Ray installed is said
    before anything runs."""
    from importlib.util import find_spec
    from pathlib import Path

    from ..bench.suite import RAY_MISSING, RayOptions

    if args.ray is None:
        if args.keep_artifacts is not None:
            raise ValueError("--keep-artifacts is for --ray: without it the run folders stay "
                             "in --work")
        return None
    if find_spec("ray") is None:
        raise RuntimeError(RAY_MISSING)
    if args.cpus_per_run <= 0 or args.gpus_per_run < 0:
        raise ValueError("--cpus-per-run must be > 0 and --gpus-per-run >= 0")
    return RayOptions(address=None if args.ray == "local" else args.ray,
                      cpus_per_run=args.cpus_per_run, gpus_per_run=args.gpus_per_run,
                      keep_artifacts=None if args.keep_artifacts is None  # the workers' too
                      else Path(args.keep_artifacts).resolve())


# --- bench task1 ---------------------------------------------------------------------------------
def add_task1(bsub: Subparsers) -> None:
    t1 = bsub.add_parser("task1", allow_abbrev=False,
                         help="L2D Task 1: steps to the first full episode and return "
                         "vs driving time, agents x tracks x seeds (resumable)")
    _suite_args(t1, "dreamer,sac,sac-pixels")
    t1.add_argument("--tracks", default="1,2,3",
                    help="comma-separated tracks to train on: 1, 2, 3, or a twin of your own "
                    "track, file:<twin.json> (donkey-l2d twin fit)")
    t1.add_argument("--max-steps", type=int, default=10_000, help="driving-step budget per run")
    t1.add_argument("--budget-min", type=float, default=None,
                    help="wall-clock budget per run, minutes (default: none)")
    t1.add_argument("--preset", default=None, help="the agents' preset (default: their own)")
    stop_stuck_arg(t1)
    set_arg(t1)
    t1.add_argument("--look", default="room",
                    help="the sim camera's look: room (fitted to the real camera) or clean (flat "
                    "colours); Tasks 2 and 3 follow the look Task 1 trained on")
    t1.set_defaults(func=run_task1)


def run_task1(args: argparse.Namespace) -> int:
    from ..agents.base import parse_set
    from ..bench.suite import parse_list
    from ..bench.task1 import run_task1 as run_the_task

    agents = parse_list(args.agents, "agents")
    summary = run_the_task(agents, parse_list(args.tracks, "tracks"), seeds=args.seeds,
                           first_seed=args.first_seed, max_steps=args.max_steps,
                           budget_min=args.budget_min, out=args.out, work=args.work,
                           preset=args.preset, progress=not args.quiet,
                           threads=args.threads, look=args.look,
                           overrides=parse_set(args.set), stop_stuck=args.stop_stuck,
                           ray=_ray(args))
    print(f"{summary['runs']} runs; table: {args.out}/task1/task1.json")
    return 0


# --- bench task2 ---------------------------------------------------------------------------------
def add_task2(bsub: Subparsers) -> None:
    t2 = bsub.add_parser("task2", allow_abbrev=False,
                         help="L2D Task 2: each Task 1 policy, fixed, on all three "
                         "tracks; %% of the max return (Table I)")
    _suite_args(t2, "dreamer,sac,sac-pixels")
    t2.add_argument("--tracks", default="1,2,3", help="the Task 1 tracks trained on")
    t2.add_argument("--episodes", type=int, default=5, help="episodes per track driven")
    t2.add_argument("--max-extra", type=int, default=10,
                    help="most extra training episodes until the fixed policy drives a full "
                    "episode on its training track")
    t2.set_defaults(func=run_task2)


def run_task2(args: argparse.Namespace) -> int:
    from ..bench.suite import parse_list
    from ..bench.task2 import run_task2 as run_the_task

    agents = parse_list(args.agents, "agents")
    summary = run_the_task(agents, parse_list(args.tracks, "tracks"), seeds=args.seeds,
                           first_seed=args.first_seed, episodes=args.episodes,
                           max_extra=args.max_extra, out=args.out,
                           work=args.work, progress=not args.quiet, threads=args.threads,
                           ray=_ray(args))
    print(f"{summary['runs']} policies evaluated; table: {args.out}/task2/task2.json")
    return 0


# --- bench task3 ---------------------------------------------------------------------------------
def add_task3(bsub: Subparsers) -> None:
    t3 = bsub.add_parser("task3", allow_abbrev=False,
                         help="L2D Task 3: speed + steering from the Task 1 Track 1 "
                         "weights; mean flying lap time (Table II)")
    _suite_args(t3, "sac,dreamer")
    t3.add_argument("--max-steps", type=int, default=10_000, help="driving-step budget per run")
    t3.add_argument("--budget-min", type=float, default=None, help="wall-clock budget per run")
    t3.add_argument("--converge", type=int, default=3,
                    help="converged: this many full-length episodes in a row within 5%% return")
    t3.add_argument("--laps", type=int, default=5, help="flying laps timed")
    t3.add_argument("--imitation-steps", type=int, default=10_000,
                    help="expert driving steps the imitation CNN learns from")
    t3.set_defaults(func=run_task3, seeds=1)


def run_task3(args: argparse.Namespace) -> int:
    from ..bench.suite import parse_list
    from ..bench.task3 import run_task3 as run_the_task

    agents = parse_list(args.agents, "agents")
    summary = run_the_task(agents, seeds=args.seeds, first_seed=args.first_seed,
                           max_steps=args.max_steps, budget_min=args.budget_min,
                           converge=args.converge, laps=args.laps,
                           imitation_steps=args.imitation_steps, out=args.out, work=args.work,
                           progress=not args.quiet, threads=args.threads, ray=_ray(args))
    for row in summary["table"]:
        print(f"{row['driver']:>10}: mean flying lap {row['mean_lap_s']} s "
              f"({row['completed']} runs completed the laps; paper {row['paper_s']} s)")
    return 0


# --- bench report --------------------------------------------------------------------------------
def add_report(bsub: Subparsers) -> None:
    r = bsub.add_parser("report", allow_abbrev=False,
                        help="a results folder -> REPORT.md with the L2D tables "
                        "and figures (and the README's results block with --readme)")
    r.add_argument("--out", default="results", help="the results folder")
    r.add_argument("--readme", default=None, help="also fill this README's results block")
    r.set_defaults(func=run_report)


def run_report(args: argparse.Namespace) -> int:
    from ..bench.report import write_report

    print(f"report: {write_report(args.out, args.readme)}")
    return 0


# --- bench compare -------------------------------------------------------------------------------
def add_compare(bsub: Subparsers) -> None:
    c = bsub.add_parser("compare", allow_abbrev=False,
                        help="the real car's L2D numbers and orderings beside one results "
                        "folder per sim look (Tasks 1-3; partly run folders show what they have)")
    c.add_argument("--looks", default="room=results/room,clean=results",
                   help="label=results-folder pairs, comma-separated, one per sim look "
                   "(default room=results/room,clean=results)")
    c.add_argument("--out", default="results/COMPARE.md",
                   help="the Markdown page to write (default results/COMPARE.md)")
    c.add_argument("--json", action="store_true", help="also print the comparison as one JSON "
                   "object")
    c.set_defaults(func=run_compare)


def run_compare(args: argparse.Namespace) -> int:
    from ..bench.compare import parse_looks, write_compare

    result = write_compare(parse_looks(args.looks), args.out)  # a bad --looks: exit 2
    print(json.dumps(result) if args.json else f"compare: {result['out']}")
    return 0
