"""The policies' view of a camera frame, shared by the car's policies, the trainer's learners
and the gymnasium env, so that a policy is trained on exactly the view it drives on.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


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
