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
* ``donkey-l2d calibrate-detector`` (``bench/calibrate_detector.py``, offline: the car never
  imports it), which reads a donkeycar Tub recorded on the track and suggests a
  ``min_dark_fraction`` for the room's lighting (and plots the dark fraction per record).
"""

from __future__ import annotations

import math
from typing import Any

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


def check_roi(roi: Any, height: int = FRAME_SHAPE[0], width: int = FRAME_SHAPE[1]
              ) -> tuple[int, int]:
    """``roi`` as (rows, margin) ints, or one ValueError that says what fits the frame;
    public so the calibration tool refuses a bad strip before it reads a tub."""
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


def check_dark_level(dark_level: Any) -> int:
    """``dark_level`` as an int DN, or one ValueError (see :func:`check_roi`)."""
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
    roi = check_roi(roi, image.shape[0], image.shape[1])
    return _dark_fraction(image, roi, check_dark_level(dark_level))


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
        self.roi = check_roi(roi)
        self.dark_level = check_dark_level(dark_level)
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

