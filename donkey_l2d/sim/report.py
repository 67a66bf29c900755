"""Pictures of a run: top-down trajectories on the track (like the paper's Fig. 3), camera
clips and learning curves (return vs driving minutes, as the paper's Figs. 4/5).

People judge a driving run by looking at it; these are the plots every run report reuses
(``make demo``, ``bench learn``, the Task 1-3 suites).
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType

import numpy as np

from ..config import L2DSettings
from ..tasks import FULL_RETURN
from .tracks import Track


def pyplot() -> ModuleType:
    """matplotlib's pyplot on the Agg backend: reports are files, and a car or CI has no screen."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_trajectories(track: Track, trajectories: Sequence[np.ndarray], path: str | Path,
                      title: str = "", speeds: Sequence[np.ndarray] | None = None,
                      disengagements: Sequence[tuple[float, float]] = ()) -> Path:
    """Draw the track band, each (N, 2) trajectory, and disengagement points (red crosses).

    With ``speeds`` the last trajectory is coloured by speed (m/s).
    """
    plt = pyplot()
    from matplotlib.patches import Patch

    fig, ax = plt.subplots(figsize=(6, 6), dpi=110)
    loop = np.vstack([track.centerline, track.centerline[:1]])
    # the band, drawn at its true width in data units via a thick line in points
    x0, y0, x1, y1 = track.bounds(margin=0.5)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal")
    fig.canvas.draw()
    px_per_m = ax.transData.transform((1, 0))[0] - ax.transData.transform((0, 0))[0]
    ax.plot(loop[:, 0], loop[:, 1], color="0.25", lw=track.width * px_per_m * 72 / fig.dpi,
            solid_capstyle="round", zorder=1)
    ax.plot(loop[:, 0], loop[:, 1], color="0.6", lw=0.6, ls="--", zorder=2)
    n = len(trajectories)
    for i, traj in enumerate(trajectories):
        traj = np.asarray(traj)
        if len(traj) < 2:
            continue
        if speeds is not None and i == n - 1:
            sc = ax.scatter(traj[:, 0], traj[:, 1], c=np.asarray(speeds[i]), s=3, cmap="viridis",
                            zorder=4)
            fig.colorbar(sc, ax=ax, shrink=0.7, label="speed (m/s)")
        else:
            color = plt.cm.plasma(0.15 + 0.7 * i / max(n - 1, 1))
            ax.plot(traj[:, 0], traj[:, 1], color=color, lw=0.8, alpha=0.8, zorder=3)
    if disengagements:
        d = np.asarray(disengagements)
        ax.scatter(d[:, 0], d[:, 1], marker="x", color="red", s=40, zorder=5,
                   label="disengagement")
    s = track.start
    ax.annotate("", xy=(s.x + 0.25 * np.cos(s.heading), s.y + 0.25 * np.sin(s.heading)),
                xytext=(s.x, s.y), arrowprops=dict(arrowstyle="->", color="limegreen", lw=2),
                zorder=6)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(title or track.name)
    ax.legend(handles=[Patch(color="0.25", label=f"track ({track.width:.2f} m wide)")]
              + ax.get_legend_handles_labels()[0], loc="upper right", fontsize=7)
    fig.tight_layout()
    path = Path(path)
    fig.savefig(path)
    plt.close(fig)
    return path


def write_clip(frames: Sequence[np.ndarray], path: str | Path, fps: float = 10.0,
               scale: int = 2) -> Path:
    """Animated GIF of RGB frames (GIF plays everywhere, needs no codec)."""
    from PIL import Image

    if not frames:
        raise ValueError("write_clip: no frames to write")
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    if scale != 1:
        w, h = images[0].size
        images = [im.resize((w * scale, h * scale), Image.Resampling.NEAREST) for im in images]
    path = Path(path)
    images[0].save(path, save_all=True, append_images=images[1:],
                   duration=int(round(1000 / fps)), loop=0, optimize=False)
    return path


# --- learning curves ---------------------------------------------------------------------------
#: driving minutes = driving steps / the car's 20 Hz (L2D_FACTS), whatever the sim's clock
CONTROL_HZ = L2DSettings.DRIVE_LOOP_HZ



def seed_curve(summary: dict, at_steps: np.ndarray) -> np.ndarray:
    """The latest finished episode's return at each driving step of ``at_steps`` (NaN before
    the first episode ends; the last return after the run stopped)."""
    idx = np.searchsorted(np.array(summary["cumulative_steps"]), at_steps, side="right")
    return np.array([np.nan] + summary["returns"], float)[idx]


def mean_curve(per_seed: list[dict], points: int = 200
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(driving minutes, mean, std) over seeds of the latest finished episode's return. A seed
    that stopped (at its first full episode) holds its last return from then on: the run ends
    because it succeeded, and its policy drives on as well as it last did."""
    end = max(max(s["cumulative_steps"] or [1]) for s in per_seed)
    at = np.linspace(0, end, points)
    curves = np.array([seed_curve(s, at) for s in per_seed])
    with warnings.catch_warnings():  # points before every seed's first episode
        warnings.simplefilter("ignore", RuntimeWarning)
        mean, std = np.nanmean(curves, axis=0), np.nanstd(curves, axis=0)
    return at / CONTROL_HZ / 60.0, mean, std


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
    ax.set_xlabel(f"driving minutes (steps / {CONTROL_HZ:g} Hz)")
    ax.set_ylabel("episode return")
    ax.set_title(title)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
