"""The shape of learning: how long the episodes before the first full one lasted (did they
grow, over many episodes, as the real car's did?), and stuck runs: streaks of episodes ending
at the same spot, beside the real car's Dreamer runs."""

from __future__ import annotations

import numpy as np

from ...tasks import FULL_RETURN
from .. import stuck
from .common import REAL, num

#: an episode "grew" when it lasted this long: 10 s of driving, 2-4x a random policy's episode
#: (the real car's random seed episodes: medians 52-87 steps, real_early_episodes.json)
GROWN_STEPS = 200
#: a run learnt "gradually" when at least this many episodes grew before its first full one:
#: the real car's episodes grow longer over many episodes (L2D_FACTS); a sim run that jumps
#: from short failures to three laps has none or one
GRADUAL_EPISODES = 2


def all_lengths(run: dict) -> list[int]:
    """Every episode's length (driving steps), from the run's cumulative steps."""
    cum = [0, *run["result"]["cumulative_steps"]]
    return [b - a for a, b in zip(cum, cum[1:])]


def episode_lengths(run: dict) -> tuple[list[int], bool]:
    """A run's episode lengths (driving steps) before its first full episode, and whether it
    got there (if not: every episode it drove)."""
    lengths = all_lengths(run)
    for i, ret in enumerate(run["result"]["returns"]):
        if ret >= FULL_RETURN:
            return lengths[:i], True
    return lengths, False


def shape_of(runs: list[dict]) -> dict:
    """Per (agent, track): per seed, the longest episode before the first full one and how
    many grew (>= GROWN_STEPS); and whether that seed learnt gradually."""
    cells: dict = {}
    for run in runs:
        lengths, reached = episode_lengths(run)
        grown = sum(n >= GROWN_STEPS for n in lengths)
        cells.setdefault((run["agent"], run["track"]), []).append({
            "seed": run["seed"], "reached": reached, "longest": max(lengths, default=0),
            "grown": grown, "gradual": reached and grown >= GRADUAL_EPISODES})
    return {key: sorted(seeds, key=lambda c: c["seed"]) for key, seeds in cells.items()}


def shape_rows(shapes: dict[str, dict]) -> list[dict]:
    """Per agent and track, per look (label -> ``shape_of``): the longest earlier episode
    (median over the seeds that got there) and each seed's "longest / grown" pair."""
    keys = sorted({k for s in shapes.values() for k in s})
    rows = []
    for agent, track in keys:
        looks = {}
        for label, shape in shapes.items():
            seeds = shape.get((agent, track))
            if not seeds:
                looks[label] = "-"
                continue
            got = [c["longest"] for c in seeds if c["reached"]]
            med = "never" if not got else num(float(np.median(got)))
            each = ", ".join(f"{c['longest']}/{c['grown']}" + ("" if c["reached"] else " never")
                             for c in seeds)
            looks[label] = f"{med} ({each})"
        rows.append({"agent": agent, "track": track, "looks": looks})
    return rows


def stuck_of(runs: list[dict]) -> dict:
    """Per (agent, track): per seed, (longest stuck streak, median share of steps with the
    steering at its bound); runs from before ends were recorded are left out."""
    cells: dict = {}
    for run in runs:
        st = run["result"].get("stuck")
        if st:
            cells.setdefault((run["agent"], run["track"]), []).append(
                (run["seed"], st["longest_streak"], st["median_saturated_steering"]))
    return {key: sorted(seeds) for key, seeds in cells.items()}


def _stuck_text(streaks: list[int], saturated: list[float | None]) -> str:
    sat = [x for x in saturated if x is not None]
    bound = f"; steering at its bound {100 * float(np.median(sat)):.0f}%" if sat else ""
    return f"max {max(streaks)} ({', '.join(map(str, streaks))}){bound}"


def stuck_rows(stucks: dict[str, dict]) -> list[dict]:
    """Per agent and track: the real car's Dreamer runs (its logs) and each look's seeds, as
    the longest streak of episodes ending at the same spot (max, then each run) and the
    median episode's share of steps with the steering at its bound."""
    real = stuck.real_stuck()
    keys = sorted({k for s in stucks.values() for k in s} | {("dreamer", t) for t in real})
    rows = []
    for agent, track in keys:
        runs = real.get(track, []) if agent == "dreamer" else []
        looks: dict[str, str] = {}
        for label, cells in stucks.items():
            seeds = cells.get((agent, track))
            looks[label] = "-" if not seeds else _stuck_text(
                [s[1] for s in seeds], [s[2] for s in seeds])
        rows.append({"agent": agent, "track": track, "looks": looks,
                     REAL: _stuck_text([r["longest_streak"] for r in runs],
                                       [r["median_saturated_steering"] for r in runs])
                     if runs else "-"})
    return rows
