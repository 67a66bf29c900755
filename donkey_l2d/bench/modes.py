"""``donkey-l2d bench loop --modes alternating,train-while-driving``: the two loops side by
side, seed for seed, in wall clock as a person beside the car lives it.

Give it sim cars paced as the real one (``realtime``: 20 Hz) that stand still ``reset_s``
after every disengagement, as while a person puts the car back. Per run: steps and wall clock to
the first full episode and ``car_idle_share`` (the time the car could drive but waits for
weights, over the wall clock); per mode, their medians over the seeds.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Callable
from dataclasses import replace
from pathlib import Path

from ..trainer.loop import LoopConfig, first_full, run_loop
from .meta import run_meta, write_json

MODES = ("alternating", "train-while-driving")


def compare_modes(cfg: LoopConfig, modes: list[str], seeds: int, out: Path,
                  log: Callable[[str], object] = print) -> dict:
    bad = sorted(set(modes) - set(MODES))
    if bad or not modes:
        raise ValueError(f"--modes: {', '.join(bad) or '(none)'}: choose from {', '.join(MODES)}")
    if seeds < 1:
        raise ValueError("--seeds must be >= 1")
    per_mode: dict[str, list[dict]] = {mode: [] for mode in modes}
    for seed in range(cfg.seed, cfg.seed + seeds):  # seed for seed: a stopped run stays paired
        for mode in modes:
            rows = per_mode[mode]
            run = replace(cfg, seed=seed, train_while_driving=mode == MODES[1])
            r = run_loop(run, out / f"{mode}-seed{seed}")
            ff = r.first_full
            rows.append({"seed": seed, "car_idle_share": r.car_idle_share,
                         "wall_to_first_full_s": r.wall_to_first_full_s,
                         "steps_to_first_full": first_full(r.episodes)["steps"],
                         "episodes": len(r.episodes), "wall_s": r.wall_s})
            log(f"{mode} seed {seed}: idle share {r.car_idle_share}, first full "
                + (f"after {rows[-1]['steps_to_first_full']} steps, "
                   f"{r.wall_to_first_full_s} s" if ff else "not reached")
                + f" ({r.wall_s} s run)")
    summary = {"bench": "loop-modes", "config": {k: v for k, v in vars(cfg).items()
                                                 if k not in ("seed", "train_while_driving")},
               "seeds": list(range(cfg.seed, cfg.seed + seeds)), "runs": per_mode,
               "median": {m: _medians(rows) for m, rows in per_mode.items()},
               "meta": run_meta()}
    write_json(out / "modes.json", summary)
    return summary


def _medians(rows: list[dict]) -> dict:
    """A run that never reached a full episode counts as slower than every run that did
    (its steps and wall clock are censored, not unknown): the median stays defined while
    fewer than half the seeds miss, and is None once the middle run is one that missed."""
    def med(key: str) -> float | None:
        m = statistics.median([math.inf if r[key] is None else r[key] for r in rows])
        return None if math.isinf(m) else round(m, 3)
    out: dict = {k: med(k) for k in ("car_idle_share", "wall_to_first_full_s",
                                     "steps_to_first_full")}
    out["reached_full"] = sum(r["steps_to_first_full"] is not None for r in rows)
    return out
