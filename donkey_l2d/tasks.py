"""L2D task definitions and image preprocessing, shared by the car, the sim, the env and the
trainer, so that every one of them computes the same reward from the same view.

Numbers from L2D_FACTS ("MDP"): Task 1 holds 0.5 m/s, +1 per step and -10 for driving off;
Task 3 lets the agent pick the speed, pays speed (1 at full speed) and charges -10 x speed for
driving off. Episodes end on a disengagement (terminal) or after 1000 steps (a truncation,
never a terminal state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

MAX_EPISODE_STEPS = 1000
#: a Task 1 return of 1000 (every step +1, no disengagement) is a full episode
FULL_RETURN = 1000.0


@dataclass(frozen=True)
class Task:
    """What the agent controls and how it is paid.

    Policies act in [-1, 1]^2: ``(steering, speed)``; ``speed_setpoint`` maps the second
    component onto [min_speed, max_speed] (Task 1 ignores it and holds ``fixed_speed``).
    """

    name: str
    controls_speed: bool
    fixed_speed: float = 0.5  #: m/s, Task 1 (L2D_FACTS)
    min_speed: float = 0.3  #: m/s, Task 3: slowest set-point the policy may ask for
    max_speed: float = 1.6  #: m/s, Task 3: "full speed" (real Task 3 logs peaked 1.3-1.6 m/s)
    off_track_penalty: float = 10.0

    def speed_setpoint(self, action_speed: float) -> float:
        if not self.controls_speed:
            return self.fixed_speed
        a = min(max(float(action_speed), -1.0), 1.0)
        return self.min_speed + 0.5 * (a + 1.0) * (self.max_speed - self.min_speed)

    def speed_action(self, setpoint: float) -> float:
        """Inverse of :meth:`speed_setpoint` (0 for Task 1, whose policies do not set speed)."""
        if not self.controls_speed:
            return 0.0
        span = self.max_speed - self.min_speed
        return min(max(2.0 * (float(setpoint) - self.min_speed) / span - 1.0, -1.0), 1.0)

    def reward(self, measured_speed: float, disengaged: bool) -> float:
        """Reward of one step. Task 1: +1, or -10 on disengagement. Task 3: speed / max,
        or -10 x speed / max on disengagement."""
        if not self.controls_speed:
            return -self.off_track_penalty if disengaged else 1.0
        v = measured_speed if math.isfinite(measured_speed) else 0.0
        r = max(v, 0.0) / self.max_speed
        return -self.off_track_penalty * r if disengaged else r


TASKS = {
    "steer": Task("steer", controls_speed=False),
    "speed": Task("speed", controls_speed=True),
}


def get_task(name: str) -> Task:
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown task {name!r}; choose one of: {', '.join(TASKS)}") from None


# --- preprocessing --------------------------------------------------------------------------
@dataclass(frozen=True)
class Preprocess:
    """RGB 120x160 -> grayscale -> drop the top ``crop_top`` rows -> ``size`` x ``size``.

    Defaults are SAC+VAE's (L2D_FACTS): crop 40 rows of irrelevant surroundings, 40x40.
    The original Dreamer used the full frame (``crop_top=0``).
    """

    crop_top: int = 40
    size: int = 40

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """(size, size) uint8. Raises ValueError for anything but an HxWx3 uint8 image."""
        if not (isinstance(image, np.ndarray) and image.ndim == 3 and image.shape[2] == 3
                and image.dtype == np.uint8):
            shape = getattr(image, "shape", None)
            raise ValueError(f"expected an HxWx3 uint8 RGB image, got {type(image).__name__} "
                             f"{shape} {getattr(image, 'dtype', '')}")
        if image.shape[0] <= self.crop_top:
            raise ValueError(f"image of {image.shape[0]} rows cannot lose {self.crop_top}")
        gray = cv2.cvtColor(image[self.crop_top:], cv2.COLOR_RGB2GRAY)
        return cv2.resize(gray, (self.size, self.size), interpolation=cv2.INTER_AREA)


def to_unit(view: np.ndarray) -> np.ndarray:
    """uint8 view -> float32 in [0, 1] (SAC+VAE)."""
    return view.astype(np.float32) * (1.0 / 255.0)


def to_centered(view: np.ndarray) -> np.ndarray:
    """uint8 view -> float32 in [-0.5, 0.5] (Dreamer's convention)."""
    return view.astype(np.float32) * (1.0 / 255.0) - 0.5
