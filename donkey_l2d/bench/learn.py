"""``donkey-l2d bench learn``: how many driving steps an agent needs for its first full episode.

Per seed it runs the real loop (embedded broker, trainer, one sim car through the donkeycar
Vehicle, tubs over MQTT) until the first 1000-return episode or the step budget, and reports
the L2D metrics as L2D_FACTS defines them: the driving steps, episodes and disengagements of
all episodes BEFORE the first full one (warm-up steps not counted; random seed episodes
counted), the return curve, and where the wall-clock time went.
"""

from __future__ import annotations

import functools
import json
import time
import warnings
from pathlib import Path

import numpy as np

from ..runner import LoopConfig, LoopResult, run_loop
from ..tasks import FULL_RETURN

CONTROL_HZ = 20.0  #: driving minutes = driving steps / 20 (L2D_FACTS), whatever the sim's clock


def first_full(episodes: list[dict]) -> dict:
    """The L2D counts before the first episode whose return reaches 1000 (None if none)."""
    steps = disengagements = 0
    for i, e in enumerate(episodes):
        if e["return"] >= FULL_RETURN:
            return {"steps": steps, "episodes": i, "disengagements": disengagements}
        steps += e["steps"]
        disengagements += bool(e["terminal"])
    return {"steps": None, "episodes": None, "disengagements": None}


def _seed_summary(seed: int, result: LoopResult) -> dict:
    eps = result.episodes
    ff = first_full(eps)
    cum = np.cumsum([e["steps"] for e in eps]).tolist()
    split = {k: round(sum(e[k] or 0.0 for e in eps), 2)
             for k in ("driving_s", "upload_s", "train_s", "waiting_s")}
    return {"seed": seed, "episodes": len(eps), "driving_steps": int(cum[-1]) if cum else 0,
            "steps_to_first_full": ff["steps"], "episodes_to_first_full": ff["episodes"],
            "disengagements_to_first_full": ff["disengagements"],
            "returns": [e["return"] for e in eps], "cumulative_steps": cum,
            "wall_s": result.wall_s, "wall_split_s": split}


def seed_curve(seed_summary: dict, grid: np.ndarray) -> np.ndarray:
    """The latest finished episode's return at each driving step of ``grid`` (NaN before the
    first episode ends; the last return after the run stopped)."""
    idx = np.searchsorted(np.array(seed_summary["cumulative_steps"]), grid, side="right")
    return np.array([np.nan] + seed_summary["returns"], float)[idx]


def mean_curve(per_seed: list[dict], points: int = 200):
    """(driving minutes, mean, std) over seeds of the latest finished episode's return. A seed
    that stopped (at its first full episode) holds its last return from then on: the run ends
    because it succeeded, and its policy drives on as well as it last did."""
    end = max(max(s["cumulative_steps"] or [1]) for s in per_seed)
    grid = np.linspace(0, end, points)
    curves = np.array([seed_curve(s, grid) for s in per_seed])
    with warnings.catch_warnings():  # grid points before every seed's first episode
        warnings.simplefilter("ignore", RuntimeWarning)
        mean, std = np.nanmean(curves, axis=0), np.nanstd(curves, axis=0)
    return grid / CONTROL_HZ / 60.0, mean, std


def plot_learning_curves(per_seed: list[dict], path: Path, title: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5), dpi=110)
    for s in per_seed:
        if not s["returns"]:
            continue
        x = np.array(s["cumulative_steps"]) / CONTROL_HZ / 60.0
        ax.plot(x, s["returns"], lw=0.8, alpha=0.45, marker=".", ms=3, drawstyle="steps-post",
                label=f"seed {s['seed']}")
    if any(s["returns"] for s in per_seed):
        minutes, m, sd = mean_curve(per_seed)
        ax.plot(minutes, m, color="k", lw=2, label="mean over seeds")
        ax.fill_between(minutes, m - sd, m + sd, color="k", alpha=0.12, label="±1 std")
    ax.axhline(FULL_RETURN, color="green", ls="--", lw=1, label="full episode (3 laps)")
    ax.set_xlabel("driving minutes (steps / 20 Hz)")
    ax.set_ylabel("episode return")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def bench_learn(agent: str, track: str = "1", seeds: int = 3, max_steps: int = 10_000,
                out: str | Path | None = None, updates: int | None = None,
                preset: str | None = None, progress: bool = True, first_seed: int = 0,
                threads: int | None = None) -> dict:
    from tqdm import tqdm

    out = Path(out or f"runs/learn-{agent}-track{track}-{time.strftime('%Y%m%d-%H%M%S')}")
    out.mkdir(parents=True, exist_ok=True)
    per_seed = []
    for seed in range(first_seed, first_seed + seeds):
        bar = tqdm(total=max_steps, desc=f"{agent} seed {seed}", unit="step",
                   disable=not progress, leave=True)
        cfg = LoopConfig(agent=agent, tracks=(track,), episodes=1_000_000, max_steps=max_steps,
                         stop_at_full=True, seed=seed, updates=updates, preset=preset,
                         threads=threads)
        result = run_loop(cfg, out / f"seed{seed}", on_progress=functools.partial(_tick, bar))
        bar.close()
        per_seed.append(_seed_summary(seed, result))
    steps = [s["steps_to_first_full"] for s in per_seed]
    reached = [x for x in steps if x is not None]
    summary = {
        "bench": "learn", "agent": agent, "track": track, "seeds": seeds, "first_seed": first_seed,
        "max_steps": max_steps, "preset": preset, "updates": updates,
        "steps_to_first_full": steps,
        "episodes_to_first_full": [s["episodes_to_first_full"] for s in per_seed],
        "disengagements_to_first_full": [s["disengagements_to_first_full"] for s in per_seed],
        "median_steps_to_first_full": float(np.median(reached)) if len(reached) == seeds
        else None,
        "per_seed": per_seed, "out": str(out),
    }
    (out / "learn.json").write_text(json.dumps(summary, indent=2))
    plot_learning_curves(per_seed, out / "learning_curve.png",
                         f"{agent} on Track {track}: return vs driving time")
    return summary


def _tick(bar, steps: int, last: dict | None) -> None:
    if steps > bar.n:
        bar.update(min(steps, bar.total) - bar.n)
    if last is not None and getattr(bar, "_l2d_last", None) != last["episode_id"]:
        bar._l2d_last = last["episode_id"]
        bar.set_postfix(ret=f"{last['return']:.0f}", v=last["policy_version"])
