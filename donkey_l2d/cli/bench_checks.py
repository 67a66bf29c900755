"""The checks among the benchmarks: ``donkey-l2d bench fidelity`` (the sim against the real
evidence), ``bench fuzz`` (the wire decoders on hostile input) and ``bench soak`` (trainer and
car for many episodes)."""

from __future__ import annotations

import argparse
import json
from typing import TYPE_CHECKING

from .common import comma_list

if TYPE_CHECKING:
    from .common import Subparsers


# --- bench fidelity ------------------------------------------------------------------------------
def add_fidelity(bsub: Subparsers) -> None:
    fi = bsub.add_parser("fidelity", allow_abbrev=False,
                         help="the sim against policy-free real-car evidence: the camera view vs "
                         "the real onboard frame, random-policy episode lengths per track, "
                         "speed and steering responses")
    fi.add_argument("--looks", default=None,
                    help="comma-separated sim looks to measure (default: all of them)")
    fi.add_argument("--episodes", type=int, default=30,
                    help="random-policy episodes per track and look (default 30)")
    fi.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    fi.add_argument("--out", default=None,
                    help="folder for fidelity.json and fidelity.png "
                    "(default: runs/fidelity-<time>)")
    fi.add_argument("--json", action="store_true", help="print one JSON object")
    fi.set_defaults(func=run_fidelity)


def run_fidelity(args: argparse.Namespace) -> int:
    from ..bench.fidelity import bench_fidelity, check_looks, describe

    asked = None if args.looks is None else comma_list(args.looks)
    looks = check_looks(asked)  # an unknown look fails before any driving
    result = bench_fidelity(looks=looks, episodes=args.episodes, seed=args.seed, out=args.out)
    print(json.dumps(result) if args.json else describe(result))
    return 0


# --- bench fuzz ----------------------------------------------------------------------------------
def add_fuzz(bsub: Subparsers) -> None:
    fz = bsub.add_parser("fuzz", allow_abbrev=False,
                         help="every wire decoder fed hostile input (hypothesis) for N minutes: "
                         "only ProtocolError may come out; exit 1 on a failure")
    fz.add_argument("--minutes", type=float, default=1.0,
                    help="how long to fuzz, all decoders in turn")
    fz.add_argument("--only", default=None,
                    help="comma-separated decoders (default: all; an unknown name lists them)")
    fz.add_argument("--out", default=None,
                    help="folder for failing examples (default: runs/fuzz-<time>)")
    fz.add_argument("--json", action="store_true", help="print one JSON object")
    fz.set_defaults(func=run_fuzz)


def run_fuzz(args: argparse.Namespace) -> int:
    from ..bench.fuzz import bench_fuzz, describe

    only = comma_list(args.only) if args.only else None
    result = bench_fuzz(args.minutes, out=args.out, only=only)
    print(json.dumps(result) if args.json else describe(result))
    return 1 if result["failures"] else 0


# --- bench soak ----------------------------------------------------------------------------------
def add_soak(bsub: Subparsers) -> None:
    so = bsub.add_parser("soak", allow_abbrev=False,
                         help="trainer and sim car as two processes for many episodes: memory "
                         "growth of each, episodes lost; exit 1 on growth >= 10%% or a loss")
    so.add_argument("--episodes", type=int, default=200, help="episodes the car drives")
    so.add_argument("--steps", type=int, default=50, help="steps per episode")
    so.add_argument("--out", default=None,
                    help="work folder: car, trainer data, logs (default: runs/soak-<time>)")
    so.add_argument("--json", action="store_true", help="print one JSON object")
    so.set_defaults(func=run_soak)


def run_soak(args: argparse.Namespace) -> int:
    from ..bench.soak import bench_soak, describe

    result = bench_soak(episodes=args.episodes, steps=args.steps, out=args.out)
    print(json.dumps(result) if args.json else describe(result))
    return 0 if result["ok"] else 1
