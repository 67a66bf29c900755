"""``donkey-l2d``: the project's command line (subcommands grow with the project)."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from . import broker_config
from .agents.base import DEVICES
from .agents.imitation import cli as imitation_cli
from .sim.tracks import TRACK_NAMES, TrackError

if TYPE_CHECKING:
    from .config import L2DSettings

DESCRIPTION = ("donkey-l2d: learning to drive (L2D) on donkeycar cars: the demo, the benchmarks, "
               "car folders, detector calibration, hardware checks and the imitation baseline. "
               "Run donkey-l2d COMMAND --help for one command's options.")


def _add_demo(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("demo", allow_abbrev=False,
                       help="the main job: Dreamer learns to drive the sim car "
                       "(embedded broker + trainer + a car from the l2d template); writes a report")
    p.add_argument("--track", default="1", help=f"one of {', '.join(TRACK_NAMES)} or random:<seed>")
    p.add_argument("--agent", default="dreamer", help="the learning agent (dreamer, sac, ...)")
    p.add_argument("--preset", default=None, help="the agent's preset (default: its own)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--budget-min", type=float, default=30.0,
                   help="stop after this many minutes of wall clock without a full episode")
    p.add_argument("--max-steps", type=int, default=20_000, help="driving-step budget")
    p.add_argument("--out", default="runs", help="folder for run folders")
    _threads_arg(p)
    e = p.add_argument_group("expert demo (no learning)")
    e.add_argument("--expert", action="store_true",
                   help="instead: the sim expert drives --laps laps (a one-minute look)")
    e.add_argument("--laps", type=int, default=3, help="laps the expert drives (default 3)")
    e.add_argument("--speed", type=float, default=0.5, help="speed set-point, m/s")
    e.add_argument("--realtime", action="store_true", help="pace the loop at 20 Hz")


def _add_bench(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("bench", allow_abbrev=False, help="benchmarks (speed and learning targets)")
    bsub = p.add_subparsers(dest="bench", required=True)
    s = bsub.add_parser("sim", allow_abbrev=False,
                        help="simulator steps/s on one thread, physics + render")
    s.add_argument("--steps", type=int, default=5000, help="steps to time (default 5000)")
    s.add_argument("--track", default="1", help="the track driven (default 1)")
    s.add_argument("--look", default="room", help="the camera's look: room (the default: "
                   "every effect on) or clean")
    s.add_argument("--json", action="store_true", help="print one JSON object")
    t = bsub.add_parser("transfer", allow_abbrev=False,
                        help="trainer -> car weights round trip (~5 MB, loopback)")
    t.add_argument("--rounds", type=int, default=30, help="round trips to time (default 30)")
    t.add_argument("--broker", default=None, help="use this broker instead of a private one")
    t.add_argument("--json", action="store_true", help="print one JSON object")
    la = bsub.add_parser("latency", allow_abbrev=False,
                         help="car-side step (preprocess + policy), one thread")
    la.add_argument("--agent", required=True, help="the agent whose car-side policy is timed")
    la.add_argument("--steps", type=int, default=1000, help="steps to time (default 1000)")
    la.add_argument("--preset", default=None, help="the agent's preset (default: its own)")
    la.add_argument("--json", action="store_true", help="print one JSON object")
    up = bsub.add_parser("updates", allow_abbrev=False,
                         help="seconds per learner update and per full episode")
    up.add_argument("--agent", required=True, help="the learning agent to time")
    up.add_argument("--preset", default=None,
                    help="preset, or several to compare in one run: cpu,paper")
    up.add_argument("--updates", type=int, default=50, help="updates to time (per preset)")
    _threads_arg(up)
    up.add_argument("--device", choices=DEVICES, default=None,
                    help="where the learner trains (default: the preset's, auto: CUDA when "
                    "torch sees a GPU)")
    up.add_argument("--beside-car", action="store_true",
                    help="time the updates while a sim car drives beside them (its own process, "
                    "unpaced: one busy core)")
    up.add_argument("--json", action="store_true", help="print one JSON object")
    ln = bsub.add_parser("learn", allow_abbrev=False,
                         help="driving steps to the first full episode, per seed")
    ln.add_argument("--agent", required=True, help="the learning agent")
    ln.add_argument("--track", default="1", help="the track driven (default 1)")
    ln.add_argument("--seeds", type=int, default=3, help="how many seeds to run (default 3)")
    ln.add_argument("--first-seed", type=int, default=0,
                    help="seeds are first-seed .. first-seed + seeds - 1")
    ln.add_argument("--max-steps", type=int, default=10_000, help="driving-step budget per seed")
    ln.add_argument("--updates", type=int, default=None, help="updates per episode")
    ln.add_argument("--preset", default=None, help="the agent's preset (default: its own)")
    ln.add_argument("--out", default=None, help="run folder (default: runs/learn-...)")
    ln.add_argument("--json", action="store_true", help="print the summary JSON")
    _stop_stuck_arg(ln)
    _set_arg(ln)
    _threads_arg(ln)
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
    _set_arg(lp)
    _threads_arg(lp)
    _add_suites(bsub)
    r = bsub.add_parser("report", allow_abbrev=False,
                        help="a results folder -> REPORT.md with the L2D tables "
                        "and figures (and the README's results block with --readme)")
    r.add_argument("--out", default="results", help="the results folder")
    r.add_argument("--readme", default=None, help="also fill this README's results block")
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
    ap = bsub.add_parser("actor-probe", allow_abbrev=False,
                         help="why a Dreamer run ends episode after episode at one spot: "
                         "its actor, world model and imagined returns along its last episodes")
    ap.add_argument("--run", required=True, metavar="DIR",
                    help="a trainer --data-dir, or a bench learn/task1 run folder (seed<N>); "
                    "not one a trainer is using")
    ap.add_argument("--episodes", type=int, default=5, help="the last N episodes (default 5)")
    ap.add_argument("--out", default=None,
                    help="the JSON to write (default: actor_probe.json in the run folder)")
    st = bsub.add_parser("startup", allow_abbrev=False,
                         help="the car's start-up: seconds to built, peak memory, modules")
    st.add_argument("--agent", default="dreamer", help="the agent the car drives")
    st.add_argument("--runs", type=int, default=3, help="fresh car processes (median)")
    st.add_argument("--json", action="store_true", help="print one JSON object")
    d = bsub.add_parser("detector", allow_abbrev=False,
                        help="disengagement detector vs the sim's ground truth")
    d.add_argument("--tracks", default="1,2,3", help="comma-separated tracks")
    d.add_argument("--episodes", type=int, default=40, help="departure episodes per track")
    d.add_argument("--clean-episodes", type=int, default=5, help="clean expert episodes per track")
    d.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    d.add_argument("--look", default="room", help="the sim camera's look: room or clean")
    d.add_argument("--json", action="store_true", help="print one JSON object")
    _add_fidelity(bsub)
    _add_fuzz_soak(bsub)
    _add_compare(bsub)


def _add_compare(bsub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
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


def _cmd_compare(args: argparse.Namespace) -> int:
    from .bench.compare import parse_looks, write_compare

    result = write_compare(parse_looks(args.looks), args.out)  # a bad --looks: exit 2
    print(json.dumps(result) if args.json else f"compare: {result['out']}")
    return 0


def _add_fidelity(bsub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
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


def _cmd_fidelity(args: argparse.Namespace) -> int:
    from .bench.fidelity import bench_fidelity, check_looks, describe

    asked = None if args.looks is None else [s.strip() for s in args.looks.split(",")
                                              if s.strip()]
    looks = check_looks(asked)  # an unknown look fails before any driving
    result = bench_fidelity(looks=looks, episodes=args.episodes, seed=args.seed, out=args.out)
    print(json.dumps(result) if args.json else describe(result))
    return 0


def _add_fuzz_soak(bsub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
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
    so = bsub.add_parser("soak", allow_abbrev=False,
                         help="trainer and sim car as two processes for many episodes: memory "
                         "growth of each, episodes lost; exit 1 on growth >= 10%% or a loss")
    so.add_argument("--episodes", type=int, default=200, help="episodes the car drives")
    so.add_argument("--steps", type=int, default=50, help="steps per episode")
    so.add_argument("--out", default=None,
                    help="work folder: car, trainer data, logs (default: runs/soak-<time>)")
    so.add_argument("--json", action="store_true", help="print one JSON object")


def _cmd_fuzz(args: argparse.Namespace) -> int:
    from .bench.fuzz import bench_fuzz, describe

    only = [n.strip() for n in args.only.split(",") if n.strip()] if args.only else None
    result = bench_fuzz(args.minutes, out=args.out, only=only)
    print(json.dumps(result) if args.json else describe(result))
    return 1 if result["failures"] else 0


def _cmd_soak(args: argparse.Namespace) -> int:
    from .bench.soak import bench_soak, describe

    result = bench_soak(episodes=args.episodes, steps=args.steps, out=args.out)
    print(json.dumps(result) if args.json else describe(result))
    return 0 if result["ok"] else 1


def _suite_args(p: argparse.ArgumentParser, agents: str) -> None:
    p.add_argument("--agents", default=agents, help="comma-separated agents")
    p.add_argument("--seeds", type=int, default=3, help="seeds per agent and track")
    p.add_argument("--first-seed", type=int, default=0,
                   help="seeds are first-seed .. first-seed + seeds - 1")
    p.add_argument("--out", default="results", help="results folder (JSON + PNG)")
    p.add_argument("--work", default="runs/bench",
                   help="folder for the bulky run folders (tubs, checkpoints, final weights)")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    _threads_arg(p)


def _stop_stuck_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stop-stuck", type=int, default=None, metavar="N",
                   help="stop a run once N of its episodes in a row ended at one spot (within "
                   "10 steps and 0.25 m: bench/stuck.py); it counts as reaching no full "
                   "episode (default: drive on to the budget)")


def _set_arg(p: argparse.ArgumentParser) -> None:
    from .agents.base import SET_HELP

    p.add_argument("--set", action="append", default=None, metavar="FIELD=VALUE", help=SET_HELP)


def _threads_arg(p: argparse.ArgumentParser) -> None:
    from .torch_threads import describe_default

    p.add_argument("--threads", type=int, default=None, metavar="N", help=describe_default())


def _add_suites(bsub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    t1 = bsub.add_parser("task1", allow_abbrev=False,
                         help="L2D Task 1: steps to the first full episode and return "
                         "vs driving time, agents x tracks x seeds (resumable)")
    _suite_args(t1, "dreamer,sac,sac-pixels")
    t1.add_argument("--tracks", default="1,2,3", help="comma-separated tracks to train on")
    t1.add_argument("--max-steps", type=int, default=10_000, help="driving-step budget per run")
    t1.add_argument("--budget-min", type=float, default=None,
                    help="wall-clock budget per run, minutes (default: none)")
    t1.add_argument("--preset", default=None, help="the agents' preset (default: their own)")
    _stop_stuck_arg(t1)
    _set_arg(t1)
    t1.add_argument("--look", default="room",
                    help="the sim camera's look: room (fitted to the real camera) or clean (flat "
                    "colours); Tasks 2 and 3 follow the look Task 1 trained on")
    t2 = bsub.add_parser("task2", allow_abbrev=False,
                         help="L2D Task 2: each Task 1 policy, fixed, on all three "
                         "tracks; %% of the max return (Table I)")
    _suite_args(t2, "dreamer,sac,sac-pixels")
    t2.add_argument("--tracks", default="1,2,3", help="the Task 1 tracks trained on")
    t2.add_argument("--episodes", type=int, default=5, help="episodes per track driven")
    t2.add_argument("--max-extra", type=int, default=10,
                    help="most extra training episodes until the fixed policy drives a full "
                    "episode on its training track")
    t3 = bsub.add_parser("task3", allow_abbrev=False,
                         help="L2D Task 3: speed + steering from the Task 1 Track 1 "
                         "weights; mean flying lap time (Table II)")
    _suite_args(t3, "sac,dreamer")
    t3.set_defaults(seeds=1)
    t3.add_argument("--max-steps", type=int, default=10_000, help="driving-step budget per run")
    t3.add_argument("--budget-min", type=float, default=None, help="wall-clock budget per run")
    t3.add_argument("--converge", type=int, default=3,
                    help="converged: this many full-length episodes in a row within 5%% return")
    t3.add_argument("--laps", type=int, default=5, help="flying laps timed")
    t3.add_argument("--imitation-steps", type=int, default=10_000,
                    help="expert driving steps the imitation CNN learns from")


def _cmd_suite(args: argparse.Namespace) -> int:
    from .agents.base import parse_set
    from .bench.suite import parse_list

    agents = parse_list(args.agents, "agents")
    if args.bench == "task1":
        from .bench.task1 import run_task1

        summary = run_task1(agents, parse_list(args.tracks, "tracks"), seeds=args.seeds,
                            first_seed=args.first_seed, max_steps=args.max_steps,
                            budget_min=args.budget_min, out=args.out, work=args.work,
                            preset=args.preset, progress=not args.quiet,
                            threads=args.threads, look=args.look,
                            overrides=parse_set(args.set), stop_stuck=args.stop_stuck)
        print(f"{summary['runs']} runs; table: {args.out}/task1/task1.json")
    elif args.bench == "task2":
        from .bench.task2 import run_task2

        summary = run_task2(agents, parse_list(args.tracks, "tracks"), seeds=args.seeds,
                            first_seed=args.first_seed, episodes=args.episodes,
                            max_extra=args.max_extra, out=args.out,
                            work=args.work, progress=not args.quiet, threads=args.threads)
        print(f"{summary['runs']} policies evaluated; table: {args.out}/task2/task2.json")
    else:
        from .bench.task3 import run_task3

        summary = run_task3(agents, seeds=args.seeds, first_seed=args.first_seed,
                            max_steps=args.max_steps, budget_min=args.budget_min,
                            converge=args.converge, laps=args.laps,
                            imitation_steps=args.imitation_steps, out=args.out, work=args.work,
                            progress=not args.quiet, threads=args.threads)
        for row in summary["table"]:
            print(f"{row['driver']:>10}: mean flying lap {row['mean_lap_s']} s "
                  f"({row['completed']} runs completed the laps; paper {row['paper_s']} s)")
    return 0


def _add_detector(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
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


def _add_car(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    sub.add_parser("install-template", allow_abbrev=False,
                   help="make `donkey createcar --template l2d` work (idempotent)")
    sub.add_parser("uninstall-template", allow_abbrev=False,
                   help="remove the files install-template put in donkeycar's templates "
                   "folder (pip uninstall leaves them); a file changed since is kept")
    p = sub.add_parser("createcar", allow_abbrev=False,
                       help="make an L2D car folder (no install-template needed)")
    p.add_argument("--path", required=True, help="the car folder to create, e.g. ~/mycar")
    p.add_argument("--overwrite", action="store_true", help="replace manage.py and config.py")


def _add_movie(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    p = sub.add_parser("movie", allow_abbrev=False,
                       help="a tub as an MP4 with the commanded and the policy's steering, "
                       "throttle, speed and return drawn on (donkey makemovie without "
                       "TensorFlow)")
    p.add_argument("--tub", required=True, help="the tub folder, e.g. data/episode-<time>-<id>")
    p.add_argument("--out", default=None,
                   help="the MP4 to write (default: <tub name>.mp4 in this folder)")
    p.add_argument("--scale", type=int, default=4, help="frame enlargement (default 4)")
    p.add_argument("--start", type=int, default=0, help="first record (default 0)")
    p.add_argument("--end", type=int, default=None, help="record to stop before (default: all)")
    p.add_argument("--fps", type=float, default=20.0, help="frames per second (the car's 20 Hz)")


def _cmd_movie(args: argparse.Namespace) -> int:
    from .movie import make_movie

    r = make_movie(args.tub, args.out, scale=args.scale, start=args.start, end=args.end,
                   fps=args.fps)
    print(f"movie: {r['out']} ({r['frames']} frames, {r['seconds']} s)")
    return 0


def _add_check_hardware(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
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


def _cmd_check_hardware(args: argparse.Namespace) -> int:
    from .check_hardware import run

    return run(args)


def _add_step_test(sub: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    from .step_test import DEFAULT_SECONDS, DEFAULT_THROTTLES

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


def _cmd_step_test(args: argparse.Namespace) -> int:
    from .step_test import run

    return run(args)


def _cmd_install_template(args: argparse.Namespace) -> int:
    from .carfolder import donkeycar_templates_dir, install_template

    written = install_template()
    where = donkeycar_templates_dir()
    print(f"l2d template {'installed in' if written else 'already up to date in'} {where}")
    print("now: donkey createcar --path ~/mycar --template l2d")
    return 0


def _cmd_uninstall_template(args: argparse.Namespace) -> int:
    from .carfolder import CHANGED, REMOVED, uninstall_template

    for path, what in uninstall_template():
        if what == REMOVED:
            print(f"removed {path}")
        elif what == CHANGED:
            print(f"left {path}: its content is not the l2d template's (changed since "
                  "install-template); remove it by hand if it is not yours")
        else:
            print(f"not installed: {path}")
    return 0


def _cmd_createcar(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .carfolder import create_car

    where = Path(args.path).expanduser().absolute()
    if not where.parent.is_dir():
        raise ValueError(f"--path {args.path}: the folder {where.parent} does not exist (create "
                         "it first, or give a path in an existing folder)")
    try:
        path = create_car(args.path, overwrite=args.overwrite)
    except OSError as e:
        raise ValueError(f"--path {args.path}: cannot create the car folder there "
                         f"({e.strerror or e}); give a folder you can write to") from e
    print(f"L2D car ready: cd {path} && python manage.py drive --sim --model expert --episodes 1")
    return 0


def _cmd_demo(args: argparse.Namespace) -> int:
    if not args.expert:
        return _learning_demo(args)
    from .sim.expert_laps import run_expert_demo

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
    from .bench.loop import LoopError
    from .demo import run_demo

    if args.budget_min <= 0 or args.max_steps < 1:
        raise SystemExit("donkey-l2d demo: --budget-min and --max-steps must be positive")
    try:
        summary = run_demo(agent=args.agent, track=args.track, out=args.out, preset=args.preset,
                           seed=args.seed, budget_min=args.budget_min, max_steps=args.max_steps,
                           threads=args.threads)
    except LoopError as e:
        print(f"donkey-l2d demo: {e}", file=sys.stderr)
        return 1
    return 0 if summary["steps_to_first_full"] is not None else 1


def _cmd_calibrate_detector(args: argparse.Namespace) -> int:
    from pathlib import Path

    from .bench.calibrate_detector import MIN_USEFUL_THRESHOLD, calibrate_detector
    from .tubs import require_tub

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
    from pathlib import Path

    from ._donkeycar import load_car_config
    from .config import L2DSettings

    if car is None:
        if not Path("config.py").is_file():
            return L2DSettings(), None
        car = "."
    if not (Path(car) / "config.py").is_file():
        raise ValueError(f"--car {car}: no config.py there (a car folder holds one)")
    return L2DSettings.from_cfg(load_car_config(car)), Path(car).resolve()


def _cmd_loop(args: argparse.Namespace) -> int:
    import time
    from dataclasses import replace
    from pathlib import Path

    from .agents.base import parse_set
    from .bench.loop import LoopConfig, control_period_text, run_loop

    tracks = tuple(t.strip() for t in args.tracks.split(",") if t.strip())
    out = Path(args.out or f"runs/loop-{args.agent}-{time.strftime('%Y%m%d-%H%M%S')}")
    if args.reset_s < 0 or args.drive_ahead < 1:
        raise ValueError("--reset-s must be >= 0 and --drive-ahead >= 1")
    cfg = LoopConfig(agent=args.agent, tracks=tracks, episodes=args.episodes,
                     max_steps=args.max_steps, updates=args.updates, seed=args.seed,
                     train_while_driving=args.train_while_driving, realtime=args.realtime,
                     threads=args.threads, reset_s=args.reset_s, drive_ahead=args.drive_ahead,
                     overrides=parse_set(args.set))
    if args.modes:
        from .bench.modes import compare_modes

        modes = [m.strip() for m in args.modes.split(",") if m.strip()]
        cfg = replace(cfg, episodes=1_000_000, max_steps=args.max_steps or 4000)
        summary = compare_modes(cfg, modes, args.seeds, out,
                                log=(lambda *a: None) if args.json else print)
        print(json.dumps(summary) if args.json else f"summary: {out}/modes.json")
        return 0
    result = run_loop(cfg, out)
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


def _cmd_learn(args: argparse.Namespace) -> int:
    from .agents.base import parse_set
    from .bench.learn import bench_learn
    from .bench.task1 import stuck_text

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


def _cmd_gpu(args: argparse.Namespace) -> int:
    from .bench.gpu_check import bench_gpu, print_gpu

    result = bench_gpu(args.task1_steps, args.budget_min, cpu_too=not args.no_cpu,
                       progress=not args.json)
    if args.json:
        print(json.dumps(result))
    else:
        print_gpu(result)
    return 0


def _cmd_actor_probe(args: argparse.Namespace) -> int:
    from .bench.actor_probe import print_probe, probe_run, trainer_dir

    if args.episodes < 1:
        raise ValueError("--episodes must be >= 1")
    result = probe_run(args.run, args.episodes)
    out = Path(args.out) if args.out else trainer_dir(args.run).parent / "actor_probe.json"
    out.write_text(json.dumps(result, indent=1))
    print_probe(result)
    print(f"probe: {out}")
    return 0


def _cmd_bench(args: argparse.Namespace) -> int:
    if args.bench in ("latency", "updates"):
        from .bench.agent_speed import bench_latency, bench_updates

        if args.bench == "latency":
            return _print_result(bench_latency(args.agent, args.steps, args.preset), args.json)
        presets = args.preset.split(",") if args.preset else [None]
        results = [bench_updates(args.agent, p, args.updates, args.threads, args.beside_car,
                                 args.device) for p in presets]
        return _print_result(results[0] if len(results) == 1 else
                             {"bench": "updates", "agent": args.agent, "presets": results},
                             args.json)
    if args.bench == "learn":
        return _cmd_learn(args)
    if args.bench in ("task1", "task2", "task3"):
        return _cmd_suite(args)
    if args.bench == "report":
        from .bench.report import write_report

        print(f"report: {write_report(args.out, args.readme)}")
        return 0
    if args.bench == "loop":
        return _cmd_loop(args)
    if args.bench == "transfer":
        from .bench.transfer import bench_transfer

        return _print_result(bench_transfer(rounds=args.rounds, broker=args.broker), args.json)
    if args.bench == "startup":
        from .bench.startup import bench_startup

        return _print_result(bench_startup(args.agent, args.runs), args.json)
    if args.bench in ("fuzz", "soak", "fidelity", "compare", "gpu", "actor-probe"):
        return {"fuzz": _cmd_fuzz, "soak": _cmd_soak, "fidelity": _cmd_fidelity,
                "compare": _cmd_compare, "gpu": _cmd_gpu,
                "actor-probe": _cmd_actor_probe}[args.bench](args)
    if args.bench == "detector":
        from .bench.detector import bench_detector

        tracks = tuple(t.strip() for t in args.tracks.split(",") if t.strip())
        result = bench_detector(tracks=tracks, episodes=args.episodes,
                                clean_episodes=args.clean_episodes, seed=args.seed,
                                look=args.look)
        return _print_result(result, args.json)
    from .bench.sim_speed import bench_sim

    if args.steps < 10:
        raise SystemExit("donkey-l2d bench sim: --steps must be >= 10")
    result = bench_sim(steps=args.steps, track=args.track, look=args.look)
    return _print_result(result, args.json)


def _print_result(result: dict, as_json: bool) -> int:
    if as_json:
        print(json.dumps(result))
    else:
        for k, v in result.items():
            print(f"{k:>16}: {v}")
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="donkey-l2d", description=DESCRIPTION,
                                     allow_abbrev=False)
    sub = parser.add_subparsers(dest="command", required=True)
    _add_demo(sub)
    _add_bench(sub)
    _add_car(sub)
    _add_detector(sub)
    _add_check_hardware(sub)
    _add_step_test(sub)
    _add_movie(sub)
    imitation_cli.add_parser(sub)
    broker_config.add_parser(sub)
    _describe(parser)
    return parser


def _describe(parser: argparse.ArgumentParser) -> None:
    """Each subcommand without a description gets its one-line help as one, so that
    ``donkey-l2d COMMAND --help`` says what COMMAND does."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            for name, sub in action.choices.items():
                if not sub.description and (text := helps.get(name)):
                    sub.description = text.replace("%%", "%")
                _describe(sub)


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    try:
        commands = {"demo": _cmd_demo, "bench": _cmd_bench, "createcar": _cmd_createcar,
                    "install-template": _cmd_install_template,
                    "uninstall-template": _cmd_uninstall_template,
                    "calibrate-detector": _cmd_calibrate_detector,
                    "check-hardware": _cmd_check_hardware,
                    "step-test": _cmd_step_test, "movie": _cmd_movie,
                    "train-imitation": imitation_cli.run,
                    "broker-config": broker_config.run}
        return commands[args.command](args)
    except (TrackError, ValueError, PermissionError, RuntimeError) as e:
        print(f"donkey-l2d: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
