"""The categorical CNN of donkeycar's KerasCategorical ("default" model), in torch, and the
bins its two heads classify into. Shared by the car (``policy.py``) and the trainer
(``train.py``); no training code here.

Layers (donkeycar's default categorical model): 5 convolutions, 24 5x5 /2, 32 5x5 /2,
64 5x5 /2, 64 3x3 /1, 64 3x3 /1, each with ReLU, no padding; flatten; 100 and 50 units with
ReLU and dropout 0.1; a steering head of 15 bins and a throttle head of 20 bins. The heads
return logits: the softmax is in the cross-entropy when training and, being monotonic, is
not needed for the car's argmax.

Input: the 120x160 RGB camera frame without its top ``CROP_TOP`` = 40 rows (the crop of
``preprocess.Preprocess``, L2D_FACTS: rows of surroundings above the track, which the policy must
not learn from), scaled to [0, 1] as donkeycar does. The crop costs nothing in what the car
sees of the track and makes the network 40 % cheaper, 28 M instead of 48 M multiply-adds a
frame: the flattened features shrink from 64x8x13 to 64x3x13 (the first dense layer from 666k
to 250k weights, of 403k in all).

Bins: as donkeycar's ``linear_bin``, ``n`` centres evenly from -1 to 1 *inclusive*, so full
lock and (with 15, an odd count) straight ahead are exact bin centres. The second head
classifies the task's speed action in [-1, 1] (``Task.speed_action``: min to max set-point),
where donkeycar's classifies a raw throttle in [0, 0.5].
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ...channels import FRAME_SHAPE

IMAGE_SHAPE = FRAME_SHAPE  #: the camera frame (donkeycar's IMAGE_H, IMAGE_W, IMAGE_DEPTH)
CROP_TOP = 40  #: rows dropped at the top (preprocess.Preprocess)
STEERING_BINS = 15  #: donkeycar's KerasCategorical
THROTTLE_BINS = 20  #: donkeycar's KerasCategorical
DROPOUT = 0.1  #: after each dense layer
#: (in channels, out channels, kernel, stride) of the 5 convolutions
CONVS = ((3, 24, 5, 2), (24, 32, 5, 2), (32, 64, 5, 2), (64, 64, 3, 1), (64, 64, 3, 1))


def bin_centres(n: int) -> np.ndarray:
    """(n,) float32 centres from -1 to 1 inclusive."""
    return np.linspace(-1.0, 1.0, n, dtype=np.float32)


def to_bins(values: np.ndarray, n: int) -> np.ndarray:
    """Index of the nearest of ``n`` bin centres for each value (clipped to [-1, 1])."""
    scaled = (np.clip(np.asarray(values, np.float64), -1.0, 1.0) + 1.0) * 0.5 * (n - 1)
    return np.rint(scaled).astype(np.int64)


def check_image(image: np.ndarray, where: str = "image") -> None:
    """The CNN's input shape is fixed by its first dense layer: anything else is an error."""
    if not isinstance(image, np.ndarray) or image.shape != IMAGE_SHAPE or image.dtype != np.uint8:
        shape = getattr(image, "shape", None)
        raise ValueError(f"{where}: the imitation CNN takes {IMAGE_SHAPE[0]}x{IMAGE_SHAPE[1]} "
                         f"RGB uint8 camera frames, got {type(image).__name__} {shape} "
                         f"{getattr(image, 'dtype', '')}")


def crop(frames: np.ndarray) -> np.ndarray:
    """(N, 120, 160, 3) -> (N, 80, 160, 3), a view; training keeps only this part in memory."""
    return frames[:, CROP_TOP:]


def to_input(cropped: np.ndarray) -> torch.Tensor:
    """(N, 80, 160, 3) uint8 cropped frames -> (N, 3, 80, 160) float32 in [0, 1]."""
    x = torch.from_numpy(np.ascontiguousarray(cropped))
    return x.permute(0, 3, 1, 2).float().mul_(1.0 / 255.0)


class CategoricalCNN(nn.Module):
    """``forward(x) -> (steering logits (N, 15), throttle logits (N, 20))``."""

    def __init__(self) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        for c_in, c_out, k, s in CONVS:
            layers += [nn.Conv2d(c_in, c_out, k, stride=s), nn.ReLU()]
        self.convs = nn.Sequential(*layers)
        flat = self.convs(torch.zeros(1, 3, IMAGE_SHAPE[0] - CROP_TOP, IMAGE_SHAPE[1])).numel()
        self.dense = nn.Sequential(nn.Flatten(), nn.Linear(flat, 100), nn.ReLU(),
                                   nn.Dropout(DROPOUT), nn.Linear(100, 50), nn.ReLU(),
                                   nn.Dropout(DROPOUT))
        self.steering = nn.Linear(50, STEERING_BINS)
        self.throttle = nn.Linear(50, THROTTLE_BINS)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.dense(self.convs(x))
        return self.steering(h), self.throttle(h)


def new_network(seed: int = 0) -> CategoricalCNN:
    """Deterministic initial weights, torch's global RNG untouched."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return CategoricalCNN()
