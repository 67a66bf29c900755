"""``donkey-l2d bench task1``: L2D Task 1 (learn to steer) for agents x tracks x seeds.

Each run is the real loop (``trainer.loop.run_loop``: embedded broker, trainer, a sim car
through the donkeycar Vehicle, tubs over MQTT) until the first full episode or the budget;
:func:`run_cell` runs one (``bench learn`` is one cell, seed by seed). Per run it
writes ``<out>/task1/runs/<agent>-track<T>-seed<S>.json`` (config, seed, versions, commit, the
L2D counts, the return curve) and keeps the bulky run folder with the final policy
(``policy.l2dw``, Task 2 evaluates it) under ``<work>/task1/``. A run whose JSON exists is
done: an interrupted suite resumes at the runs it has not finished, and a second process
started on the same suite takes the runs the first has not claimed. With ``--ray`` the runs
are Ray tasks (:mod:`.ray_suite`), and of each run folder the driver gets back what Tasks 2
and 3 start from (:func:`carried`).

The aggregate (``<out>/task1/task1.json``) has, per agent and track, the steps, episodes and
disengagements to the first full episode over seeds; the figure has return vs driving minutes
(mean and std over seeds), one panel per track, as the paper's Figs. 4/5.
"""

from __future__ import annotations

import functools
import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from ..sim.report import CONTROL_HZ, mean_curve, plot_learning_curves
from ..sim.world import LOOKS
from ..tasks import FULL_RETURN
from ..trainer.loop import POLICY_FILE, LoopConfig, LoopResult, first_full, run_loop
from ..trainer.stuck import run_stuck
from .meta import run_meta, write_json
from .suite import (
    Log,
    RayOptions,
    Run,
    RunKey,
    check_tracks,
    finished,
    grid,
    run_suite,
    track_label,
)

if TYPE_CHECKING:
    from tqdm import tqdm

TASK = "task1"


def seed_summary(seed: int, result: LoopResult) -> dict:
    eps = result.episodes
    ff = first_full(eps)
    cum = np.cumsum([e["steps"] for e in eps]).tolist()
    split = {k: round(sum(e[k] or 0.0 for e in eps), 2)
             for k in ("driving_s", "upload_s", "train_s", "waiting_s")}
    return {"seed": seed, "episodes": len(eps), "driving_steps": int(cum[-1]) if cum else 0,
            "steps_to_first_full": ff["steps"], "episodes_to_first_full": ff["episodes"],
            "disengagements_to_first_full": ff["disengagements"],
            "returns": [e["return"] for e in eps], "cumulative_steps": cum,
            "wall_s": result.wall_s, "wall_split_s": split, "stopped": result.stopped,
            "stuck": run_stuck(eps) if all(e.get("end_xy") for e in eps) else None}


def stuck_streak(summary: dict) -> int | None:
    """A run summary's longest stuck streak (None: a run from before ends were recorded)."""
    return None if not summary.get("stuck") else summary["stuck"]["longest_streak"]


def stuck_text(summary: dict) -> str:
    """The stuck numbers for a run's one-line report ("" for a run without them)."""
    st = summary.get("stuck")
    if not st:
        return ""
    sat = st["median_saturated_steering"]
    return (f"; longest stuck streak {st['longest_streak']} episodes, steering at its bound "
            f"on {100 * (sat or 0):.0f}% of steps (median episode)")


def run_path(out: Path, key: RunKey) -> Path:
    return Path(out) / TASK / "runs" / f"{key.name}.json"


def work_path(work: Path, key: RunKey) -> Path:
    return Path(work) / TASK / key.name


def carried(key: RunKey) -> tuple[str, ...]:
    """What Tasks 2 and 3 start from in a run folder, relative to the work root: the final
    policy, the trainer's checkpoint and the episodes its replay is rebuilt from (Task 2 trains
    on from them). A Ray worker ships these back; the car's copy of the tubs and the
    training logs stay with it."""
    folder = work_path(Path(), key)
    return tuple(str(folder / rel) for rel in (POLICY_FILE, "summary.json", "trainer/checkpoint",
                                                 "trainer/episodes"))


def run_task1(agents: list[str], tracks: list[str], seeds: int = 3, first_seed: int = 0,
              max_steps: int = 10_000, budget_min: float | None = None,
              out: str | Path = "results", work: str | Path = "runs/bench",
              preset: str | None = None, progress: bool = True,
              log: Callable[[str], object] = print,
              threads: int | None = None, look: str = "room",
              overrides: dict[str, str] | None = None, stop_stuck: int | None = None,
              ray: RayOptions | None = None) -> dict:
    tracks = check_tracks(tracks, files=True)
    if look not in LOOKS:
        raise ValueError(f"--look must be one of {', '.join(LOOKS)}, got {look!r}")
    if max_steps < 1:
        raise ValueError("--max-steps must be >= 1")
    out, work = Path(out), Path(work)
    job = functools.partial(_run_job, max_steps=max_steps, budget_min=budget_min, preset=preset,
                            threads=threads, look=look, overrides=overrides,
                            stop_stuck=stop_stuck)
    runs = [Run(k.name, run_path(out, k), functools.partial(job, k), _run_line,
                keeps=carried(k)) for k in grid(agents, tracks, seeds, first_seed)]
    failed = run_suite(runs, work, progress, log, ray)
    return finished(aggregate(out), failed)


def _run_job(key: RunKey, work: Path, label: str, progress: bool, log: Log, *, max_steps: int,
             budget_min: float | None, preset: str | None, threads: int | None, look: str,
             overrides: dict[str, str] | None, stop_stuck: int | None) -> dict:
    """One run of the suite, from scratch (an interrupted one starts over): its result JSON."""
    wd = work_path(work, key)
    shutil.rmtree(wd, ignore_errors=True)
    result, summary = run_cell(key, wd, max_steps, budget_min=budget_min, preset=preset,
                               threads=threads, look=look, progress=progress, label=label,
                               overrides=overrides, stop_stuck=stop_stuck)
    return {"bench": TASK, "agent": key.agent, "track": key.track,
            "seed": key.seed, "max_steps": max_steps, "budget_min": budget_min,
            "stop_stuck": stop_stuck,
            "preset": preset, "set": overrides or {}, "look": look,
            "config": result.config,
            "meta": run_meta(),
            "result": summary, "policy": str(wd / POLICY_FILE)}


def _run_line(run: dict) -> str:
    s = run["result"]
    got = s["steps_to_first_full"]
    head = (f"no full episode in {s['driving_steps']} steps (stopped: {s['stopped']})"
            if got is None else f"first full episode after {got} steps "
            f"({s['episodes_to_first_full']} episodes, {s['disengagements_to_first_full']} "
            "disengagements)")
    return f"{head}; {s['wall_s']:.0f} s{stuck_text(s)}"


def run_cell(key: RunKey, workdir: Path, max_steps: int, budget_min: float | None = None,
             preset: str | None = None, threads: int | None = None, look: str = "room",
             updates: int | None = None, progress: bool = True, label: str | None = None,
             device: str | None = None, overrides: dict[str, str] | None = None,
             stop_stuck: int | None = None) -> tuple[LoopResult, dict]:
    """One run of the grid: the real loop for one agent, track and seed until its first full
    episode or the budget; (the loop's result, its L2D counts as :func:`seed_summary`)."""
    from tqdm import tqdm

    cfg = LoopConfig(agent=key.agent, tracks=(key.track,), episodes=1_000_000,
                     max_steps=max_steps, stop_at_full=True, seed=key.seed, preset=preset,
                     updates=updates, max_wall_s=None if budget_min is None else budget_min * 60,
                     threads=threads, look=look, device=device, overrides=overrides,
                     stop_stuck=stop_stuck)
    bar = tqdm(total=max_steps, desc=label or key.name, unit="step", disable=not progress,
               leave=True)
    result = run_loop(cfg, workdir, on_progress=functools.partial(progress_tick, bar))
    bar.close()
    return result, seed_summary(key.seed, result)


def require(out: Path, keys: list[RunKey], needed_by: str, hint: str) -> None:
    """A clear error naming the Task 1 runs a later task needs and that are not finished."""
    missing = [k.name for k in keys if not run_path(out, k).exists()]
    if missing:
        raise ValueError(f"{needed_by}; not finished yet: {', '.join(missing)} ({hint})")


def load_runs(out: Path) -> list[dict]:
    folder = Path(out) / TASK / "runs"
    runs = [json.loads(p.read_text()) for p in sorted(folder.glob("*.json"))]
    return sorted(runs, key=lambda r: (r["agent"], r["track"], r["seed"]))


def _stats(values: list) -> dict:
    reached = [v for v in values if v is not None]
    return {"values": values, "reached": len(reached), "runs": len(values),
            "median": float(np.median(reached)) if reached else None,
            "mean": float(np.mean(reached)) if reached else None,
            "std": float(np.std(reached)) if reached else None}


def aggregate(out: str | Path) -> dict:
    """Table + figure of every finished run under ``out`` (whatever command produced them)."""
    out = Path(out)
    runs = load_runs(out)
    cells: dict[str, dict] = {}
    for r in runs:
        cell = cells.setdefault(f"{r['agent']}/track{r['track']}",
                                {"agent": r["agent"], "track": r["track"], "seeds": [],
                                 "steps": [], "episodes": [], "disengagements": [],
                                 "max_steps": [], "minutes": [], "driven": [],
                                 "stuck": []})
        res = r["result"]
        cell["seeds"].append(r["seed"])
        cell["steps"].append(res["steps_to_first_full"])
        cell["episodes"].append(res["episodes_to_first_full"])
        cell["disengagements"].append(res["disengagements_to_first_full"])
        cell["max_steps"].append(r["max_steps"])
        cell["driven"].append(res["driving_steps"])
        cell["stuck"].append(stuck_streak(res))
        cell["minutes"].append(None if res["steps_to_first_full"] is None
                               else round(res["steps_to_first_full"] / CONTROL_HZ / 60, 2))
    table = []
    for cell in cells.values():
        table.append({"agent": cell["agent"], "track": cell["track"], "seeds": cell["seeds"],
                      "max_steps": max(cell["max_steps"]), "driving_steps": cell["driven"],
                      "steps_to_first_full": _stats(cell["steps"]),
                      "episodes_to_first_full": _stats(cell["episodes"]),
                      "disengagements_to_first_full": _stats(cell["disengagements"]),
                      "driving_minutes_to_first_full": _stats(cell["minutes"]),
                      "longest_stuck_streak": cell["stuck"]})
    summary = {"bench": TASK, "runs": len(runs), "table": table, "figures": []}
    if runs:
        summary["figures"] = [str(p.relative_to(out)) for p in _figures(out, runs)]
    write_json(out / TASK / "task1.json", summary)
    return summary


def _figures(out: Path, runs: list[dict]) -> list[Path]:
    """The paper's view (one panel per track, agents overlaid) plus one figure per cell with
    every seed, for a closer look."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = out / TASK
    paths = []
    tracks = sorted({r["track"] for r in runs})
    agents = sorted({r["agent"] for r in runs})
    fig, axes = plt.subplots(1, len(tracks), figsize=(5 * len(tracks), 4), dpi=110,
                             squeeze=False, sharey=True)
    for ax, track in zip(axes[0], tracks, strict=True):
        for agent in agents:
            cell = [r["result"] for r in runs if r["agent"] == agent and r["track"] == track]
            if not cell:
                continue
            minutes, mean, std = mean_curve(cell)
            line, = ax.plot(minutes, mean, lw=1.8, label=f"{agent} ({len(cell)} seeds)")
            ax.fill_between(minutes, mean - std, mean + std, color=line.get_color(), alpha=0.15)
        ax.axhline(FULL_RETURN, color="green", ls="--", lw=1)
        ax.set_title(f"Task 1, Track {track_label(track)}")
        ax.set_xlabel(f"driving minutes (steps / {CONTROL_HZ:g} Hz)")
        ax.legend(fontsize=7, loc="lower right")
    axes[0][0].set_ylabel("episode return (mean ± std over seeds)")
    fig.tight_layout()
    paths.append(folder / "task1_returns.png")
    fig.savefig(paths[-1])
    plt.close(fig)
    for agent in agents:
        for track in tracks:
            cell = [r["result"] for r in runs if r["agent"] == agent and r["track"] == track]
            if cell:
                paths.append(plot_learning_curves(
                    cell, folder / f"{agent}-track{track_label(track)}.png",
                    f"{agent} on Track {track_label(track)}: return vs driving time"))
    return paths


def progress_tick(bar: tqdm, steps: int, last: dict | None) -> None:
    if steps > bar.n:
        bar.update(min(steps, bar.total) - bar.n)
    if last is not None and getattr(bar, "_l2d_last", None) != last["episode_id"]:
        bar._l2d_last = last["episode_id"]
        bar.set_postfix(ret=f"{last['return']:.0f}", v=last["policy_version"])
