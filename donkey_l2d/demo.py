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
from collections.abc import Callable
from pathlib import Path

import numpy as np

from . import channels as ch
from .agents import get_agent
from .carfolder import create_car
from .cpu import cpu_info
from .embedded_broker import EmbeddedBroker
from .sim.report import CONTROL_HZ, plot_learning_curves, plot_trajectories, pyplot, write_clip
from .sim.tracks import Track, load_track
from .tasks import FULL_RETURN
from .trainer.core import TrainerCore
from .trainer.loop import LoopConfig, ProcessCar, first_full, serve, stop_reason, trainer_core
from .tubs import read_tub


def run_demo(agent: str = "dreamer", track: str = "1", out: str | Path = "runs",
             preset: str | None = None, seed: int = 0, budget_min: float = 30.0,
             max_steps: int = 20_000, echo: Callable[[str], object] = print,
             threads: int | None = None) -> dict:
    """Run the loop (``trainer.loop``, with the car as its own process) until the first full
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
    t0, t0_epoch = time.monotonic(), time.time()
    tick = _episode_lines(core, t0, echo)
    try:
        reason = serve(core, broker.url, [process],
                       lambda: full_driven(core) or stop_reason(cfg, core, t0), tick)
        tick()  # the episode the run stopped on was trained on after the last tick
    except KeyboardInterrupt:  # Ctrl-C: the car was stopped cleanly; still write the report
        reason = "interrupted (Ctrl-C)"
    finally:
        broker.stop()
    return write_report(run_dir, car, core, track, agent, reason, time.monotonic() - t0, echo,
                        started=t0_epoch)


def full_driven(core: TrainerCore) -> str | None:
    """The demo ends once the car has driven a full episode: the minute of training on it
    (ended within one update) would only make the person wait."""
    if any(r["return"] >= FULL_RETURN for r in core.received):
        return "first full episode"
    return None


def _write_myconfig(car: Path, track: str, seed: int, preset: str | None) -> None:
    with open(car / "myconfig.py", "a") as f:
        f.write(f"\n# written by donkey-l2d demo\nSIM = True\nSIM_TRACK = {track!r}\n"
                f"SIM_SEED = {seed}\nL2D_MODEL_PRESET = {preset!r}\n")


def _episode_lines(core: TrainerCore, t0: float,
                   echo: Callable[[str], object]) -> Callable[[], None]:
    """The loop's tick: a bar while the trainer trains (updates done of due, seconds left),
    then one line per episode it has trained on."""
    from tqdm import tqdm

    shown = 0
    bar, burst = None, None

    def tick() -> None:
        nonlocal shown, bar, burst
        p = core.progress
        if bar is not None and p is not burst:  # that burst is over
            bar.close()
            bar = None
        if p is not None and p.due:
            if bar is None:
                burst = p
                bar = tqdm(total=p.due, desc=f"training on episode {shown + 1}", unit="update",
                           leave=False, dynamic_ncols=True,
                           disable=None)  # no bar frames in a log file
            bar.update(p.done - bar.n)
        for h in core.history[shown:]:
            shown += 1
            mins = core.total_steps / CONTROL_HZ / 60.0
            echo(f"episode {shown:3d}: return {h['return']:7.1f}  steps {h['steps']:4d} "
                 f"({h['steps'] / CONTROL_HZ:4.1f} s at 20 Hz)  training {h['train_s']:5.1f} s"
                 f"  | driven {mins:.1f} min, wall {(time.monotonic() - t0) / 60:.1f} min")

    return tick


def _episode_paths(tub_dirs: list[Path], track: Track) -> dict[str, dict]:
    """Per episode id: its (N, 2) path in track coordinates and, for the last, its frames.
    Odometry poses start at the episode's start point, which is the track's start pose."""
    out = {}
    for d in tub_dirs:
        records, meta = read_tub(d)
        eid = meta.get("episode_id", d.name)
        xy = np.array([[r[ch.POSE_X], r[ch.POSE_Y]] for r in records], float)
        out[eid] = {"xy": xy + [track.start.x, track.start.y], "dir": d, "records": records}
    return out


def _time_spans(history: list[dict], ordered: list[dict], started: float) -> list[dict]:
    """Per episode, in seconds since the run started: when the car drove it (its first to
    last record) and when the trainer trained on it."""
    spans = []
    for h, p in zip(history, ordered):
        times = [r[ch.OBS_TIME_MS] / 1000.0 for r in p["records"] if ch.OBS_TIME_MS in r]
        if not times or "train_started" not in h:
            continue
        spans.append({"return": h["return"], "drive": (min(times) - started, max(times) - started),
                      "train": (h["train_started"] - started,
                                h["train_started"] - started + h["train_s"])})
    return spans


def _wall_split(spans: list[dict], wall_s: float) -> dict:
    """The wall clock as driving, training and the rest (the car waiting for weights, its
    start, uploads): the three add up to the run's wall clock."""
    driving = sum(b - a for a, b in (s["drive"] for s in spans))
    training = sum(b - a for a, b in (s["train"] for s in spans))
    return {"driving": round(driving, 1), "training": round(training, 1),
            "waiting": round(max(0.0, wall_s - driving - training), 1)}


def plot_wall_clock(spans: list[dict], path: Path, title: str) -> Path:
    """Return against wall-clock minutes, driving and training shaded (white: waiting)."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(8, 4))
    for i, s in enumerate(spans):
        for (a, b), colour, label in ((s["drive"], "tab:green", "driving"),
                                      (s["train"], "tab:orange", "training")):
            ax.axvspan(a / 60, b / 60, color=colour, alpha=0.25, lw=0,
                       label=label if i == 0 else None)
    ends = [s["drive"][1] / 60 for s in spans]
    ax.plot(ends, [s["return"] for s in spans], "o-", color="tab:blue",
            label="episode return")
    ax.set_xlabel("wall clock (min); white: the car waits for weights")
    ax.set_ylabel("return")
    ax.set_title(title)
    ax.legend(loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def write_report(run_dir: Path, car: Path, core: TrainerCore, track_name: str, agent: str,
                 reason: str, wall_s: float, echo: Callable[[str], object] = print,
                 started: float | None = None) -> dict:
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
    spans = _time_spans(history, ordered, started if started is not None else
                        time.time() - wall_s)
    split = {"training_s": round(sum(e["train_s"] or 0 for e in episodes), 1),
             "driving_min_at_20hz": round(sum(e["steps"] for e in episodes) / CONTROL_HZ / 60, 2),
             "wall_split_s": _wall_split(spans, wall_s)}
    full = next((s for s in spans if s["return"] >= FULL_RETURN), None)
    #: when the car finished driving its first full episode (the run goes on to train on it)
    when: float | None = None if full is None else round(full["drive"][1], 1)
    split["wall_to_first_full_s"] = when
    if spans:
        plot_wall_clock(spans, run_dir / "wall_clock.png",
                        f"{agent} on Track {track_name}: return vs wall clock")
        files["wall_clock"] = "wall_clock.png"
    summary = {"agent": agent, "track": track_name, "stop_reason": reason,
               "episodes": len(episodes), "driving_steps": int(cum[-1]) if cum else 0,
               "steps_to_first_full": ff["steps"], "episodes_to_first_full": ff["episodes"],
               "disengagements_to_first_full": ff["disengagements"],
               "returns": [e["return"] for e in episodes], "wall_s": round(wall_s, 1), **split,
               "car": str(car), "cpu": cpu_info(threads=core.threads), "files": files}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    files["summary"] = "summary.json"
    summary["run_dir"] = str(run_dir)
    if ff["steps"] is not None:
        echo(f"first full episode after {ff['steps']} driving steps, {ff['episodes']} episodes "
             f"and {ff['disengagements']} disengagements" + (
                 f", driven by {when / 60:.1f} min of wall clock" if when is not None else "")
             + f"; {wall_s / 60:.1f} min with the training on it")
    else:
        echo(f"stopped ({reason}) without a full episode after {wall_s / 60:.1f} min")
    echo(f"report in {run_dir}:")
    for name in files.values():
        echo(f"  {run_dir / name}")
    return summary
