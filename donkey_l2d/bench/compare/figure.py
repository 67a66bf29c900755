"""The comparison's figure: every Task 1 run's episode lengths against the driving steps before
each, one panel per agent and track, beside the real car's steps to the first full episode.
matplotlib is imported only when there is something to draw."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import paper
from ..suite import L2D_TRACKS
from .common import AGENTS
from .shape import GROWN_STEPS, all_lengths
from .sources import task1_runs


def curves_figure(folders: dict[str, Path], path: Path) -> Path | None:
    """Every Task 1 run's episode lengths against the driving steps before each (so a first
    full episode sits at its run's steps to the first full episode), one panel per
    agent and track, one colour per look, the real car's median (and range) of steps to the
    first full episode as a dashed line (and band). None: no Task 1 runs to draw."""
    runs = {label: task1_runs(f) for label, f in folders.items()}
    agents = [a for a in AGENTS if any(r["agent"] == a for rs in runs.values() for r in rs)]
    if not agents:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(agents), len(L2D_TRACKS), dpi=100, squeeze=False,
                             figsize=(4.2 * len(L2D_TRACKS), 3.0 * len(agents)), sharey=True)
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, agent in enumerate(agents):
        for j, track in enumerate(L2D_TRACKS):
            ax = axes[i][j]
            real = paper.TASK1_STEPS.get(agent, {}).get(track)
            if real:
                ax.axvspan(real[1] / 1000, real[2] / 1000, color="0.9")
                ax.axvline(real[0] / 1000, color="k", ls="--", lw=1)
            for c, (label, rs) in enumerate(runs.items()):
                for k, run in enumerate(r for r in rs if (r["agent"], r["track"]) == (agent,
                                                                                     track)):
                    lengths = all_lengths(run)
                    ax.plot(np.cumsum([0, *lengths])[:-1] / 1000, lengths, ".-",
                            color=colours[c % len(colours)], lw=0.8, ms=3, alpha=0.8,
                            label=label if k == 0 else None)
            ax.axhline(GROWN_STEPS, color="0.6", lw=0.6, ls=":")
            ax.set_title(f"{agent}, Track {track}", fontsize=9)
            if i == len(agents) - 1:
                ax.set_xlabel("driving steps before the episode (k)")
            if j == 0:
                ax.set_ylabel("episode length (steps)")
    axes[0][0].legend(fontsize=8, title="sim look (dashed: real car median)",
                      title_fontsize=7)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
