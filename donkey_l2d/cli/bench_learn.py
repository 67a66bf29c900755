"""The learning benchmarks: ``donkey-l2d bench learn`` (one Task 1 cell), ``bench loop``
(broker + trainer + sim cars to a stop) and ``bench actor-probe`` (why a run stays stuck)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import TYPE_CHECKING

from .common import comma_list, set_arg, stop_stuck_arg, threads_arg

if TYPE_CHECKING:
    from .common import Subparsers


# --- bench learn ---------------------------------------------------------------------------------
def add_learn(bsub: Subparsers) -> None:
    ln = bsub.add_parser("learn", allow_abbrev=False,
                         help="driving steps to the first full episode, per seed")
    ln.add_argument("--agent", required=True, help="the learning agent")
    ln.add_argument("--track", default="1",
                    help="the track driven: 1, 2, 3, random:<seed> or file:<twin.json> (default 1)")
    ln.add_argument("--seeds", type=int, default=3, help="how many seeds to run (default 3)")
    ln.add_argument("--first-seed", type=int, default=0,
                    help="seeds are first-seed .. first-seed + seeds - 1")
    ln.add_argument("--max-steps", type=int, default=10_000, help="driving-step budget per seed")
    ln.add_argument("--updates", type=int, default=None, help="updates per episode")
    ln.add_argument("--preset", default=None, help="the agent's preset (default: its own)")
    ln.add_argument("--out", default=None, help="run folder (default: runs/learn-...)")
    ln.add_argument("--json", action="store_true", help="print the summary JSON")
    stop_stuck_arg(ln)
    set_arg(ln)
    threads_arg(ln)
    ln.set_defaults(func=run_learn)


def run_learn(args: argparse.Namespace) -> int:
    from ..agents.base import parse_set
    from ..bench.learn import bench_learn
    from ..bench.task1 import stuck_text

    if args.seeds < 1 or args.max_steps < 1:
        raise ValueError("--seeds and --max-steps must be >= 1")
    result = bench_learn(args.agent, track=args.track, seeds=args.seeds,
                         first_seed=args.first_seed,
                         max_steps=args.max_steps, out=args.out, updates=args.updates,
                         preset=args.preset, progress=not args.json, threads=args.threads,
                         overrides=parse_set(args.set), stop_stuck=args.stop_stuck)
    if args.json:
        print(json.dumps({k: v for k, v in result.items() if k != "per_seed"}))
        return 0
    for s in result["per_seed"]:
        got = s["steps_to_first_full"]
        print(f"seed {s['seed']}: " + (f"first full episode after {got} driving steps, "
              f"{s['episodes_to_first_full']} episodes, {s['disengagements_to_first_full']} "
              "disengagements" if got is not None else
              f"no full episode in {s['driving_steps']} driving steps (stopped: "
              f"{s['stopped']})") +
              f"; wall {s['wall_s']} s {s['wall_split_s']}" + stuck_text(s))
    print(f"results: {result['out']}/learn.json, {result['out']}/learning_curve.png")
    return 0


# --- bench loop ----------------------------------------------------------------------------------
def add_loop(bsub: Subparsers) -> None:
    lp = bsub.add_parser("loop", allow_abbrev=False,
                         help="broker + trainer + sim cars to a stop; per-episode timing")
    lp.add_argument("--agent", default="example", help="the learning agent (default example)")
    lp.add_argument("--tracks", default="1", help="one sim car per track, e.g. 1,2,3")
    lp.add_argument("--episodes", type=int, default=5, help="per car")
    lp.add_argument("--max-steps", type=int, default=None, help="driving steps over all cars")
    lp.add_argument("--updates", type=int, default=None, help="updates per episode")
    lp.add_argument("--train-while-driving", action="store_true",
                    help="the trainer updates while the cars drive (default: between episodes)")
    lp.add_argument("--realtime", action="store_true", help="sim cars at 20 Hz, like real ones")
    lp.add_argument("--reset-s", type=float, default=0.0, metavar="S",
                    help="after each disengagement the car stands still S s, as while a person "
                    "puts it back (default 0)")
    lp.add_argument("--drive-ahead", type=int, default=1, metavar="N",
                    help="train-while-driving: episodes a car may have awaiting training "
                    "(default 1)")
    lp.add_argument("--modes", default=None, metavar="LIST",
                    help="instead: run each of these loops, alternating,train-while-driving, on "
                    "--seeds seeds side by side (each stops at the first full episode or "
                    "--max-steps, default there 4000)")
    lp.add_argument("--seeds", type=int, default=1, help="with --modes: seeds per mode")
    lp.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    lp.add_argument("--out", default=None, help="run folder (default: runs/loop-<time>)")
    lp.add_argument("--json", action="store_true", help="print the summary JSON")
    set_arg(lp)
    threads_arg(lp)
    lp.set_defaults(func=run_loop)


def run_loop(args: argparse.Namespace) -> int:
    import time
    from dataclasses import replace

    from ..agents.base import parse_set
    from ..trainer.loop import LoopConfig, control_period_text
    from ..trainer.loop import run_loop as run_the_loop

    tracks = tuple(comma_list(args.tracks))
    out = Path(args.out or f"runs/loop-{args.agent}-{time.strftime('%Y%m%d-%H%M%S')}")
    if args.reset_s < 0 or args.drive_ahead < 1:
        raise ValueError("--reset-s must be >= 0 and --drive-ahead >= 1")
    cfg = LoopConfig(agent=args.agent, tracks=tracks, episodes=args.episodes,
                     max_steps=args.max_steps, updates=args.updates, seed=args.seed,
                     train_while_driving=args.train_while_driving, realtime=args.realtime,
                     threads=args.threads, reset_s=args.reset_s, drive_ahead=args.drive_ahead,
                     overrides=parse_set(args.set))
    if args.modes:
        from ..bench.modes import compare_modes

        cfg = replace(cfg, episodes=1_000_000, max_steps=args.max_steps or 4000)
        summary = compare_modes(cfg, comma_list(args.modes), args.seeds, out,
                                log=(lambda *a: None) if args.json else print)
        print(json.dumps(summary) if args.json else f"summary: {out}/modes.json")
        return 0
    result = run_the_loop(cfg, out)
    if args.json:
        print(result.to_json())
        return 0
    for e in result.episodes:
        print(f"{e['car_id']} v{e['policy_version']}: return {e['return']:.0f} in {e['steps']} "
              f"steps; drive {e['driving_s']:.1f} s, wait {e['waiting_s']:.1f} s, upload "
              f"{e['upload_s']} s, train {e['train_s']} s")
    print(f"{len(result.episodes)} episodes in {result.wall_s} s, car idle "
          f"{result.car_idle_share:.0%} of it; summary: {out}/summary.json")
    if result.control_period:
        print(control_period_text(result.control_period, args.realtime))
    return 0


# --- bench actor-probe ---------------------------------------------------------------------------
def add_actor_probe(bsub: Subparsers) -> None:
    ap = bsub.add_parser("actor-probe", allow_abbrev=False,
                         help="why a Dreamer run ends episode after episode at one spot: "
                         "its actor, world model and imagined returns along its last episodes")
    ap.add_argument("--run", required=True, metavar="DIR",
                    help="a trainer --data-dir, or a bench learn/task1 run folder (seed<N>); "
                    "not one a trainer is using")
    ap.add_argument("--episodes", type=int, default=5, help="the last N episodes (default 5)")
    ap.add_argument("--out", default=None,
                    help="the JSON to write (default: actor_probe.json in the run folder)")
    ap.set_defaults(func=run_actor_probe)


def run_actor_probe(args: argparse.Namespace) -> int:
    from ..bench.actor_probe import print_probe, probe_run, trainer_dir

    if args.episodes < 1:
        raise ValueError("--episodes must be >= 1")
    result = probe_run(args.run, args.episodes)
    out = Path(args.out) if args.out else trainer_dir(args.run).parent / "actor_probe.json"
    out.write_text(json.dumps(result, indent=1))
    print_probe(result)
    print(f"probe: {out}")
    return 0
