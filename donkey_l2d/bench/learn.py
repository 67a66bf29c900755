"""``donkey-l2d bench learn``: how many driving steps an agent needs for its first full episode.

One Task 1 cell (``bench task1``'s :func:`~donkey_l2d.bench.task1.run_cell`, seed by seed)
into a folder of its own: per seed the real loop (embedded broker, trainer, one sim car through
the donkeycar Vehicle, tubs over MQTT) until the first 1000-return episode or the step budget,
with the L2D metrics as L2D_FACTS defines them: the driving steps, episodes and
disengagements of all episodes BEFORE the first full one (warm-up steps not counted; random
seed episodes counted), the return curve, where the wall-clock time went, and whether the run
got stuck (``trainer/stuck.py``: the longest streak of episodes ending at the same spot, the
share of actions at their bound per episode).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from ..sim.report import plot_learning_curves
from .meta import run_meta
from .suite import RunKey, track_label
from .task1 import run_cell, stuck_streak


def bench_learn(agent: str, track: str = "1", seeds: int = 3, max_steps: int = 10_000,
                out: str | Path | None = None, updates: int | None = None,
                preset: str | None = None, progress: bool = True, first_seed: int = 0,
                threads: int | None = None, overrides: dict[str, str] | None = None,
                stop_stuck: int | None = None) -> dict:
    stamp = time.strftime("%Y%m%d-%H%M%S")
    out = Path(out or f"runs/learn-{agent}-track{track_label(track)}-{stamp}")
    out.mkdir(parents=True, exist_ok=True)
    per_seed = [run_cell(RunKey(agent, track, seed), out / f"seed{seed}", max_steps,
                         preset=preset, threads=threads, updates=updates, progress=progress,
                         label=f"{agent} seed {seed}", overrides=overrides,
                         stop_stuck=stop_stuck)[1]
                for seed in range(first_seed, first_seed + seeds)]
    steps = [s["steps_to_first_full"] for s in per_seed]
    reached = [x for x in steps if x is not None]
    summary = {
        "bench": "learn", "agent": agent, "track": track, "seeds": seeds, "first_seed": first_seed,
        "max_steps": max_steps, "preset": preset, "set": overrides or {},
        "stop_stuck": stop_stuck, "updates": updates,
        "steps_to_first_full": steps,
        "episodes_to_first_full": [s["episodes_to_first_full"] for s in per_seed],
        "disengagements_to_first_full": [s["disengagements_to_first_full"] for s in per_seed],
        "longest_stuck_streak": [stuck_streak(s) for s in per_seed],
        "median_steps_to_first_full": float(np.median(reached)) if len(reached) == seeds
        else None,
        "per_seed": per_seed, "out": str(out), "meta": run_meta(),
    }
    (out / "learn.json").write_text(json.dumps(summary, indent=2))
    plot_learning_curves(per_seed, out / "learning_curve.png",
                         f"{agent} on Track {track_label(track)}: return vs driving time")
    return summary
