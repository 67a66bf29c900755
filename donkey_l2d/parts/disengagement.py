"""Disengagement detector: ends an episode when the camera stops seeing the dark track.

The L2D car has no ground truth: the original code decided "off track" from the camera frame
alone (L2D_FACTS, "MDP"): in the bottom 20 rows of the 160x120 frame minus 20 px each side
(a 20x120 px strip just ahead of the bumper), a pixel is *dark* when R, G and B are all below
70; the car is off track when under 10 % of the strip is dark. That was a single-frame
decision, and humans ended the episode by hand when it failed.

We keep those numbers as defaults and add what the original lacked:

* a debounce: ``debounce`` consecutive candidate frames (default 2, one extra 50 ms step)
  before declaring a disengagement, so one glitched frame does not end a good episode;
* a latch: once disengaged, the part stays disengaged until :meth:`reset` (episode start), so
  a car that rolls back over the tape does not "re-engage" mid-episode;
* a ``manual`` input (a web-controller or joystick button, wired by the vehicle builder) that
  ends the episode at once;
* :func:`calibrate_detector`, which reads a donkeycar Tub recorded on the track and suggests a
  ``min_dark_fraction`` for the room's lighting (and plots the dark fraction per record).
"""

from __future__ import annotations

import math
import os
from typing import Any, TypedDict

import cv2
import numpy as np

from .. import channels as ch

#: Original L2D detector (L2D_FACTS, "MDP"): bottom 20 rows, 20 px side margins, dark < 70,
#: off track under 10 % dark.
DEFAULT_ROI = (20, 20)  #: (rows_from_bottom, side_margin) in pixels
DEFAULT_DARK_LEVEL = 70  #: DN; a pixel is dark when R, G and B are all below this
DEFAULT_MIN_DARK_FRACTION = 0.10  #: off-track candidate when the dark fraction is below this
#: Our addition: consecutive candidate frames before disengaging (1 = the original behaviour).
DEFAULT_DEBOUNCE = 2

#: donkeycar's camera frame: (120, 160, 3) uint8 RGB
FRAME_SHAPE = ch.FRAME_SHAPE


def _check_roi(roi: Any, height: int = FRAME_SHAPE[0], width: int = FRAME_SHAPE[1]
               ) -> tuple[int, int]:
    try:
        rows, margin = roi
    except (TypeError, ValueError) as e:
        raise ValueError(f"roi must be (rows_from_bottom, side_margin), got {roi!r}") from e
    for name, v in (("rows_from_bottom", rows), ("side_margin", margin)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
            raise ValueError(f"roi {name} must be an integer number of pixels, got {v!r}")
    rows, margin = int(rows), int(margin)
    if not 1 <= rows <= height:
        raise ValueError(f"roi rows_from_bottom must be in [1, {height}] for a {height}x{width} "
                         f"frame, got {rows}")
    if not 0 <= margin < width / 2:
        raise ValueError(f"roi side_margin must be in [0, {(width - 1) // 2}] for a "
                         f"{height}x{width} frame (some columns must remain), got {margin}")
    return rows, margin


def _check_dark_level(dark_level: Any) -> int:
    if isinstance(dark_level, bool) or not isinstance(dark_level, (int, np.integer)) \
            or not 1 <= dark_level <= 256:
        raise ValueError(f"dark_level must be an integer DN in [1, 256] (a pixel is dark when "
                         f"R, G and B are all below it), got {dark_level!r}")
    return int(dark_level)


def _check_image(image: Any) -> np.ndarray:
    if not isinstance(image, np.ndarray):
        raise ValueError(f"image must be a numpy array (H, W, 3) uint8 RGB, got "
                         f"{type(image).__name__}")
    if image.dtype != np.uint8:
        raise ValueError(f"image must be uint8 RGB (0-255), got dtype {image.dtype}; "
                         "convert float frames with (img * 255).astype(np.uint8)")
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"image must be (H, W, 3) RGB, got shape {image.shape}")
    return image


def dark_fraction(image: np.ndarray, roi: tuple[int, int] = DEFAULT_ROI,
                  dark_level: int = DEFAULT_DARK_LEVEL) -> float:
    """Fraction of the ROI's pixels whose R, G and B are all below ``dark_level``.

    ``image``: (H, W, 3) uint8 RGB; ``roi``: (rows_from_bottom, side_margin) in pixels, the
    bottom rows of the frame minus ``side_margin`` columns on each side. Raises ValueError for
    a non-uint8 or wrongly shaped image, or an ROI that does not fit it.
    """
    image = _check_image(image)
    roi = _check_roi(roi, image.shape[0], image.shape[1])
    return _dark_fraction(image, roi, _check_dark_level(dark_level))


def _dark_fraction(image: np.ndarray, roi: tuple[int, int], dark_level: int) -> float:
    """:func:`dark_fraction` on checked arguments. ``cv2.inRange`` does the all-channels test
    in one pass (~4 us for 20x120 px; numpy's ``(strip < level).all(-1)`` takes ~45 us)."""
    rows, margin = roi
    h, w = image.shape[:2]
    if rows > h or 2 * margin >= w:
        raise ValueError(f"roi (rows_from_bottom={rows}, side_margin={margin}) does not fit a "
                         f"{h}x{w} frame")
    strip = image[h - rows:, margin:w - margin]
    top = dark_level - 1  # inRange bounds are inclusive: dark = 0 <= value <= level - 1
    # cv2's stubs type the bounds as arrays only; OpenCV also takes a Scalar (a tuple)
    mask = cv2.inRange(strip, (0, 0, 0), (top, top, top))  # type: ignore[call-overload]
    dark = cv2.countNonZero(mask)
    return dark / (strip.shape[0] * strip.shape[1])


class DisengagementDetector:
    """Part: ``run(image, manual=False) -> (disengaged, dark_fraction)``.

    ``image``: ``cam/image_array``, (120, 160, 3) uint8 RGB (any H x W x 3 uint8 frame the
    ROI fits is accepted). ``manual``: a human's disengage button; True ends the episode at
    once. ``disengaged`` is latched until :meth:`reset`. ``dark_fraction`` is the ROI's dark
    fraction of this frame (NaN when there is no frame yet).

    Args:
        roi: (rows_from_bottom, side_margin) in pixels.
        dark_level: DN; a pixel is dark when its R, G and B are all below it.
        min_dark_fraction: off-track candidate when the dark fraction is below it, in [0, 1].
        debounce: consecutive candidate frames needed to disengage (>= 1; 1 = the original
            single-frame decision).
    """

    def __init__(self, roi: tuple[int, int] = DEFAULT_ROI,
                 dark_level: int = DEFAULT_DARK_LEVEL,
                 min_dark_fraction: float = DEFAULT_MIN_DARK_FRACTION,
                 debounce: int = DEFAULT_DEBOUNCE) -> None:
        self.roi = _check_roi(roi)
        self.dark_level = _check_dark_level(dark_level)
        try:
            min_dark_fraction = float(min_dark_fraction)
        except (TypeError, ValueError) as e:
            raise ValueError(f"min_dark_fraction must be a number in [0, 1], got "
                             f"{min_dark_fraction!r}") from e
        if not (math.isfinite(min_dark_fraction) and 0.0 <= min_dark_fraction <= 1.0):
            raise ValueError(f"min_dark_fraction must be in [0, 1], got {min_dark_fraction!r}")
        self.min_dark_fraction = min_dark_fraction
        if isinstance(debounce, bool) or not isinstance(debounce, (int, np.integer)) \
                or debounce < 1:
            raise ValueError(f"debounce must be an integer >= 1 (consecutive frames), got "
                             f"{debounce!r}")
        self.debounce = int(debounce)
        self.reset()

    def reset(self) -> None:
        """Start of an episode: forget the latch and the candidate streak."""
        self.disengaged = False
        self.streak = 0  #: consecutive off-track candidate frames so far
        self.reason: str | None = None  #: "camera" or "manual" once disengaged

    def run(self, image: np.ndarray | None, manual: bool | None = False
            ) -> tuple[bool, float]:
        if manual and not self.disengaged:
            self.disengaged, self.reason = True, "manual"
        if image is None:  # the first loops, before the camera has a frame
            return self.disengaged, math.nan
        frac = _dark_fraction(_check_image(image), self.roi, self.dark_level)
        if frac < self.min_dark_fraction:
            self.streak += 1
        else:
            self.streak = 0
        if self.streak >= self.debounce and not self.disengaged:
            self.disengaged, self.reason = True, "camera"
        return self.disengaged, frac

    def shutdown(self) -> None:
        """Nothing to stop: the detector drives no actuator."""


# --- calibration ---------------------------------------------------------------------------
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

    roi = _check_roi(roi)
    dark_level = _check_dark_level(dark_level)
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
