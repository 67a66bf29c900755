"""``donkey-l2d calibrate-detector``: the dark fraction over a donkeycar Tub recorded on the
track, a ``min_dark_fraction`` suggestion for the room's lighting, and a plot of it.

An offline tool, apart from the detector part (``parts/disengagement.py``): the car never
imports it, nor the Tub reader and matplotlib it needs.
"""

from __future__ import annotations

import os
from typing import TypedDict

import numpy as np

from ..parts.disengagement import (
    DEFAULT_DARK_LEVEL,
    DEFAULT_MIN_DARK_FRACTION,
    DEFAULT_ROI,
    check_dark_level,
    check_roi,
    dark_fraction,
)


def _load_frame(tub_path: str | os.PathLike, record: dict, key: str) -> np.ndarray | None:
    """A record's image as RGB uint8. donkeycar's Tub stores ``image_array`` inputs as JPEG
    files under ``<tub>/images`` and its iterator yields the file name; accept an array too."""
    value = record.get(key)
    if value is None:
        return None
    if isinstance(value, np.ndarray):
        return value
    from PIL import Image

    with Image.open(os.path.join(tub_path, "images", value)) as img:
        return np.asarray(img.convert("RGB"))


def suggest_min_dark_fraction(fractions: np.ndarray, low_percentile: float = 1.0,
                              cap: float = DEFAULT_MIN_DARK_FRACTION) -> float:
    """``min(cap, 0.5 * percentile(on-track fractions, low_percentile))``.

    On track the strip is mostly tape (dark fraction near 1); fully off it sees bare floor
    (near 0). Half the on-track low tail leaves equal margins to both sides: an on-track frame
    must lose half of the usual worst darkness to trigger, and a frame off the track must show
    that much dark floor to be missed. The cap (the paper's 0.10 by default) keeps the
    suggestion from moving the decision point itself: a higher threshold would end episodes
    while the strip still half sees the tape, i.e. with the whole car still on the band (in
    the sim the 0.10 detector already fires a median 6 steps before the car's last corner
    leaves the band). So calibration only ever *lowers* the threshold, for lighting in which
    the tape looks lighter than ``dark_level``.
    """
    f = np.asarray(fractions, dtype=np.float64)
    f = f[np.isfinite(f)]
    if f.size == 0:
        raise ValueError("no frames to calibrate on")
    if not 0.0 <= low_percentile <= 100.0:
        raise ValueError(f"low_percentile must be in [0, 100], got {low_percentile!r}")
    return round(min(float(cap), 0.5 * float(np.percentile(f, low_percentile))), 4)


#: A suggestion below this means the tape itself is not "dark" in this lighting.
MIN_USEFUL_THRESHOLD = 0.02


class Calibration(TypedDict):
    """What :func:`calibrate_detector` found; a plain dict, so it prints and saves as JSON."""

    tub: str
    records: int  #: frames read (records with an image)
    roi: list[int]
    dark_level: int
    percentiles: dict[str, float]  #: "p0" ... "p100" of the dark fraction
    mean: float
    current_threshold: float
    below_current: int  #: frames the current threshold would call off-track
    low_percentile: float
    suggested_min_dark_fraction: float
    warnings: list[str]
    plot: str | None  #: the plot's path, when one was asked for


def calibrate_detector(tub_path: str | os.PathLike, out_png: str | os.PathLike | None = None,
                       roi: tuple[int, int] = DEFAULT_ROI,
                       dark_level: int = DEFAULT_DARK_LEVEL,
                       min_dark_fraction: float = DEFAULT_MIN_DARK_FRACTION,
                       image_key: str = "cam/image_array", low_percentile: float = 1.0,
                       verbose: bool = True) -> Calibration:
    """Dark fraction of every frame of a Tub recorded ON the track (drive a few clean laps).

    Returns a :class:`Calibration` and, with ``out_png``, writes a plot of the dark
    fraction over the record index with the current and suggested thresholds. A tub that
    also holds off-track frames still plots usefully, but then set ``low_percentile`` low
    enough (or trim the tub) that the suggestion reflects on-track frames.
    """
    from ..tubs import read_tub, require_tub

    roi = check_roi(roi)
    dark_level = check_dark_level(dark_level)
    if not 0.0 <= low_percentile <= 100.0:
        raise ValueError(f"low_percentile must be in [0, 100], got {low_percentile!r}")
    require_tub(tub_path)
    records, _ = read_tub(tub_path)
    idx: list[int] = []
    fracs: list[float] = []
    for rec in records:
        img = _load_frame(tub_path, rec, image_key)
        if img is None:
            continue
        idx.append(int(rec.get("_index", len(idx))))
        fracs.append(dark_fraction(img, roi, dark_level))
    if not fracs:
        raise ValueError(f"tub {os.fspath(tub_path)!r} has no records with {image_key!r}")
    f = np.asarray(fracs)
    pct = {f"p{p:g}": round(float(np.percentile(f, p)), 4) for p in (0, 1, 5, 50, 95, 100)}
    result: Calibration = {
        "tub": os.fspath(tub_path), "records": int(f.size), "roi": list(roi),
        "dark_level": dark_level, "percentiles": pct, "mean": round(float(f.mean()), 4),
        "current_threshold": float(min_dark_fraction),
        "below_current": int(np.count_nonzero(f < min_dark_fraction)),
        "low_percentile": low_percentile,
        "suggested_min_dark_fraction": suggest_min_dark_fraction(f, low_percentile),
        "warnings": [],
        "plot": None,
    }
    if result["below_current"]:
        result["warnings"].append(
            f"{result['below_current']} frames are below the current threshold "
            f"{min_dark_fraction}: if the car was on the track for them, the detector would "
            "have ended those episodes; use the suggested threshold")
    if result["suggested_min_dark_fraction"] < MIN_USEFUL_THRESHOLD:
        result["warnings"].append(
            f"the on-track strip is rarely darker than {dark_level} DN in this lighting (p"
            f"{low_percentile:g} dark fraction {np.percentile(f, low_percentile):.3f}): raise "
            "dark_level (check the tape's RGB values in a frame) rather than the threshold, "
            "or make sure the tub holds on-track frames only")
    if out_png is not None:
        result["plot"] = _plot_calibration(np.asarray(idx), f, result, out_png)
    if verbose:
        print(f"{result['records']} frames, dark fraction percentiles {pct}; "
              f"{result['below_current']} below the current threshold {min_dark_fraction}; "
              f"suggested min_dark_fraction {result['suggested_min_dark_fraction']}")
        for w in result["warnings"]:
            print(f"warning: {w}")
    return result


def _plot_calibration(idx: np.ndarray, f: np.ndarray, result: Calibration,
                      out_png: str | os.PathLike) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3.2), dpi=100)
    try:
        ax.plot(idx, f, lw=0.8, color="tab:blue", label="dark fraction")
        ax.axhline(result["current_threshold"], color="tab:red", ls="--",
                   label=f"current threshold {result['current_threshold']:.3f}")
        ax.axhline(result["suggested_min_dark_fraction"], color="tab:green", ls=":",
                   label=f"suggested {result['suggested_min_dark_fraction']:.3f}")
        ax.set_ylim(-0.02, 1.02)
        ax.set_xlabel("record index")
        ax.set_ylabel("dark fraction of ROI")
        ax.set_title(f"{os.path.basename(result['tub'])}: ROI {result['roi']}, "
                     f"dark < {result['dark_level']}")
        ax.legend(loc="lower left", fontsize=8)
        fig.tight_layout()
        fig.savefig(out_png)
    finally:
        plt.close(fig)
    return os.fspath(out_png)
