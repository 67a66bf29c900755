"""The kit camera's wide-angle lens as a fisheye: every pixel's viewing ray, fixed once.

The Donkey kit's Raspberry Pi camera carries a ~160 degree lens (L2D_FACTS, "The real camera
view": vertical wall corners bend near the frame edges). A pinhole cannot show that, so the
"room" look uses the equidistant fisheye model, OpenCV's fisheye model with k1..k4 = 0
(distorted angle = angle off the axis, r = f * theta), with the 160 degrees across the
diagonal. Height and tilt are fitted to the real frame (``real_onboard_frame.png``): its
wall-floor line (the baseboard of a wall ~1.75 m ahead) lies at rows 46-50, so the optical
axis tilts down ~15 degrees and the horizon is near row 41 (``tests/test_lens.py``).

Because the lens is fixed to the car, a pixel's ray in the car frame never changes: the
renderer intersects these rays with the room each frame (``sim/room.py``) and needs no
remap of a pinhole image.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np


@dataclass(frozen=True)
class FisheyeLens:
    width: int = 160
    height: int = 120
    fov_diag_deg: float = 160.0  #: the kit lens (facts file)
    height_m: float = 0.17  #: lens above the floor on the Donkey roll cage
    tilt_deg: float = 15.0  #: fitted: the real frame's wall-floor line at rows 46-50

    def __post_init__(self) -> None:
        if not (8 <= self.width <= 4096 and 8 <= self.height <= 4096):
            raise ValueError(f"lens image size must be in [8, 4096], got {self.width}x"
                             f"{self.height}")
        if not 60.0 <= self.fov_diag_deg <= 200.0:
            raise ValueError(f"fov_diag_deg must be in [60, 200], got {self.fov_diag_deg}")
        if not 0.02 <= self.height_m <= 2.0 or not -30.0 <= self.tilt_deg <= 60.0:
            raise ValueError(f"height_m in [0.02, 2] and tilt_deg in [-30, 60], got "
                             f"{self.height_m}, {self.tilt_deg}")

    @property
    def cx(self) -> float:
        return 0.5 * (self.width - 1)

    @property
    def cy(self) -> float:
        return 0.5 * (self.height - 1)

    @property
    def f(self) -> float:
        """Pixels per radian off the optical axis (the half-diagonal spans half the FOV)."""
        return math.hypot(0.5 * self.width, 0.5 * self.height) / math.radians(
            0.5 * self.fov_diag_deg)

    @property
    def horizon_row(self) -> float:
        """Row of the horizon at the centre column (floor points infinitely far ahead)."""
        return self.cy - self.f * math.radians(self.tilt_deg)

    @cached_property
    def rays(self) -> np.ndarray:
        """(H, W, 3) unit rays in the car frame (forward, left, up), one per pixel centre."""
        v, u = np.mgrid[0:self.height, 0:self.width].astype(np.float64)
        return self._rays(u, v)

    def _rays(self, u: np.ndarray, v: np.ndarray) -> np.ndarray:
        dx, dy = (u - self.cx) / self.f, (v - self.cy) / self.f
        theta = np.hypot(dx, dy)
        scale = np.where(theta > 1e-12, np.sin(theta) / np.maximum(theta, 1e-12), 1.0)
        xc, yc, zc = dx * scale, dy * scale, np.cos(theta)  # camera: right, down, forward
        t = math.radians(self.tilt_deg)
        forward = zc * math.cos(t) - yc * math.sin(t)
        up = -zc * math.sin(t) - yc * math.cos(t)
        return np.stack([forward, -xc, up], axis=-1)

    def project(self, points: np.ndarray) -> np.ndarray:
        """Pixels (N, 2) of points (N, 3) in the car frame (forward, left, up) relative to the
        lens; NaN for points more than half the FOV off the axis (outside the image circle)."""
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        t = math.radians(self.tilt_deg)
        f_, l_, z_ = p[:, 0], p[:, 1], p[:, 2]
        zc = f_ * math.cos(t) - z_ * math.sin(t)
        yc = -f_ * math.sin(t) - z_ * math.cos(t)
        xc = -l_
        theta = np.arctan2(np.hypot(xc, yc), zc)
        r = np.hypot(xc, yc)
        k = np.where(r > 1e-12, self.f * theta / np.maximum(r, 1e-12), 0.0)
        out = np.stack([self.cx + k * xc, self.cy + k * yc], axis=-1)
        out[theta > math.radians(0.5 * self.fov_diag_deg)] = np.nan
        return out

    def floor_row(self, distance_m: float) -> float:
        """Row at the centre column that sees the floor ``distance_m`` ahead of the lens."""
        return float(self.project(np.array([[distance_m, 0.0, -self.height_m]]))[0, 1])
