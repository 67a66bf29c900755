"""``make demo`` / ``donkey-l2d demo``: the main job, Dreamer learning to drive, on a laptop.

Everything a user would run by hand, started for them on embedded defaults:

1. a car folder made from the l2d template (``donkey createcar --template l2d``);
2. the embedded MQTT broker and the trainer (``donkey-l2d-trainer --agent dreamer
   --embedded-broker``), here as threads of this process;
3. the car as its own process, ``python manage.py drive --model dreamer --sim``, driving
   episodes on the sim track, sending each one over MQTT and swapping in the new weights.

One line per episode shows the return, the driving and the training time. The run stops at
the first full (3-lap, 1000-return) episode, at the step budget or at the wall-clock budget,
and writes its report into the run folder: the learning curve, a top-down plot of every
episode's path with the disengagement points (the paper's Fig. 3), a clip of the last episode
from the car's camera, and ``summary.json``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from . import channels as ch
from .agents import get_agent
from .bench.loop import LoopConfig, ProcessCar, serve, stop_reason, trainer_core
from .bench.task1 import CONTROL_HZ, first_full, plot_learning_curves
from .carfolder import create_car
from .embedded_broker import EmbeddedBroker
from .sim.report import plot_trajectories, write_clip
from .sim.tracks import load_track
from .trainer.core import TrainerCore
from .tubs import read_tub


def run_demo(agent: str = "dreamer", track: str = "1", out: str | Path = "runs",
             preset: str | None = None, seed: int = 0, budget_min: float = 30.0,
             max_steps: int = 20_000, echo=print, threads: int | None = None) -> dict:
    """Run the loop (``bench.loop``, with the car as its own process) until the first full
    episode or a budget; returns the summary."""
    load_track(track)  # a bad track or agent fails here, before anything starts
    if get_agent(agent).make_learner is None:
        raise ValueError(f"agent {agent!r} does not learn; the demo needs one that does "
                         "(dreamer, sac, sac-pixels, example)")
    run_dir = Path(out) / f"demo-{agent}-track{track.replace(':', '')}-" \
                          f"{time.strftime('%Y%m%d-%H%M%S')}"
    run_dir.mkdir(parents=True, exist_ok=True)
    car = create_car(run_dir / "mycar", quiet=True)
    _write_myconfig(car, track, seed, preset)
    cfg = LoopConfig(agent=agent, tracks=(track,), max_steps=max_steps,
                     max_wall_s=budget_min * 60.0, seed=seed, preset=preset, threads=threads)
    broker = EmbeddedBroker().start()
    core = trainer_core(cfg, run_dir)
    echo(f"run folder: {run_dir}\ntrainer: {agent} (preset {preset or 'default'}), "
         f"{broker.url}\ncar: {car}/manage.py drive --model {agent} --sim --track {track}")
    process = ProcessCar(car, ["--model", agent, "--sim", "--track", track,
                               "--broker", broker.url], run_dir / "car.log")
    t0 = time.monotonic()
    try:
        reason = serve(core, broker.url, [process], lambda: stop_reason(cfg, core, t0),
                       _episode_lines(core, t0, echo))
    except KeyboardInterrupt:  # Ctrl-C: the car was stopped cleanly; still write the report
        reason = "interrupted (Ctrl-C)"
    finally:
        broker.stop()
    return write_report(run_dir, car, core, track, agent, reason, time.monotonic() - t0, echo)


def _write_myconfig(car: Path, track: str, seed: int, preset: str | None) -> None:
    with open(car / "myconfig.py", "a") as f:
        f.write(f"\n# written by donkey-l2d demo\nSIM = True\nSIM_TRACK = {track!r}\n"
                f"SIM_SEED = {seed}\nL2D_MODEL_PRESET = {preset!r}\n")


def _episode_lines(core: TrainerCore, t0: float, echo):
    """The loop's tick: one line per episode the trainer has trained on."""
    shown = 0

    def tick() -> None:
        nonlocal shown
        for h in core.history[shown:]:
            shown += 1
            mins = core.total_steps / CONTROL_HZ / 60.0
            echo(f"episode {shown:3d}: return {h['return']:7.1f}  steps {h['steps']:4d} "
                 f"({h['steps'] / CONTROL_HZ:4.1f} s at 20 Hz)  training {h['train_s']:5.1f} s"
                 f"  | driven {mins:.1f} min, wall {(time.monotonic() - t0) / 60:.1f} min")

    return tick


def _episode_paths(tub_dirs: list[Path], track) -> dict[str, dict]:
    """Per episode id: its (N, 2) path in track coordinates and, for the last, its frames.
    Odometry poses start at the episode's start point, which is the track's start pose."""
    out = {}
    for d in tub_dirs:
        records, meta = read_tub(d)
        eid = meta.get("episode_id", d.name)
        xy = np.array([[r[ch.POSE_X], r[ch.POSE_Y]] for r in records], float)
        out[eid] = {"xy": xy + [track.start.x, track.start.y], "dir": d, "records": records}
    return out


def write_report(run_dir: Path, car: Path, core: TrainerCore, track_name: str, agent: str,
                 reason: str, wall_s: float, echo=print) -> dict:
    from PIL import Image

    track = load_track(track_name)
    paths = _episode_paths(sorted(p for p in (run_dir / "trainer" / "episodes").glob("episode-*")
                                  if p.is_dir()), track)
    history = [h for h in core.history if h["episode_id"] in paths]
    ordered = [paths[h["episode_id"]] for h in history]
    episodes = [{"steps": h["steps"], "return": h["return"], "train_s": h["train_s"],
                 "terminal": bool(p["records"][-1][ch.TERMINAL]), "episode_id": h["episode_id"]}
                for h, p in zip(history, ordered)]
    ff = first_full(episodes)
    cum = np.cumsum([e["steps"] for e in episodes]).tolist()
    files = {}
    if episodes:
        plot_learning_curves([{"seed": 0, "returns": [e["return"] for e in episodes],
                               "cumulative_steps": cum}], run_dir / "learning_curve.png",
                             f"{agent} on Track {track_name}: return vs driving time")
        files["learning_curve"] = "learning_curve.png"
    if ordered:
        offs = [tuple(p["xy"][-1]) for p, e in zip(ordered, episodes) if e["terminal"]]
        plot_trajectories(track, [p["xy"] for p in ordered], run_dir / "trajectories.png",
                          title=f"{agent}, Track {track_name}: {len(ordered)} episodes, "
                                f"{len(offs)} disengagements", disengagements=offs)
        files["trajectories"] = "trajectories.png"
        last = ordered[-1]
        frames = [np.asarray(Image.open(last["dir"] / "images" / r[ch.CAM_IMAGE]).convert("RGB"))
                  for r in last["records"][-200::2]]
        write_clip(frames, run_dir / "last_episode.gif", fps=CONTROL_HZ / 2)
        files["clip"] = "last_episode.gif"
    split = {"training_s": round(sum(e["train_s"] or 0 for e in episodes), 1),
             "driving_min_at_20hz": round(sum(e["steps"] for e in episodes) / CONTROL_HZ / 60, 2)}
    summary = {"agent": agent, "track": track_name, "stop_reason": reason,
               "episodes": len(episodes), "driving_steps": int(cum[-1]) if cum else 0,
               "steps_to_first_full": ff["steps"], "episodes_to_first_full": ff["episodes"],
               "disengagements_to_first_full": ff["disengagements"],
               "returns": [e["return"] for e in episodes], "wall_s": round(wall_s, 1), **split,
               "car": str(car), "files": files}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    files["summary"] = "summary.json"
    summary["run_dir"] = str(run_dir)
    if ff["steps"] is not None:
        echo(f"first full episode after {ff['steps']} driving steps, {ff['episodes']} episodes "
             f"and {ff['disengagements']} disengagements; {wall_s / 60:.1f} min wall clock")
    else:
        echo(f"stopped ({reason}) without a full episode after {wall_s / 60:.1f} min")
    echo(f"report in {run_dir}:")
    for name in files.values():
        echo(f"  {run_dir / name}")
    return summary
