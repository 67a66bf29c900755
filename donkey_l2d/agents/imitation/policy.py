"""The car side of the imitation baseline: camera frame -> categorical CNN -> bin centres.

Imports torch, numpy and this agent's network only: no optimiser, tub reader or loss. It
learns nothing on the car and keeps no state between frames (donkeycar's pilots do the same):
its recurrent state is None.

``act`` drives the centre of the most likely bin of each head (argmax, donkeycar's
convention for KerasCategorical): the expected value would average the two sides of a fork
in the road into straight ahead, the argmax picks one. The measured speed is not an input,
as in donkeycar's default model; for Task 1 (``steer``) the speed head is ignored and the
speed action is 0 (the PD controller holds the task's fixed speed).

Latency: 28 M multiply-adds a frame, p50 1.3 ms / p99 1.7 ms on one thread of our 2-core
machine (sharing it with two benchmark runs); call ``torch.set_num_threads(1)`` in the car
process (``vehicle.py`` does), as for the other agents.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch

from ...tensor_spec import TensorSpec, spec_of
from ..base import Action
from ..torch_utils import load_module_arrays, module_arrays
from . import AGENT
from .network import (
    STEERING_BINS,
    THROTTLE_BINS,
    CategoricalCNN,
    bin_centres,
    check_image,
    crop,
    new_network,
    to_input,
)

if TYPE_CHECKING:
    from ...tasks import Task


def export_weights(net: CategoricalCNN) -> dict[str, np.ndarray]:
    """The wire tensors: ``net.*`` as float32 copies."""
    return module_arrays({"net": net})


class ImitationPolicy:
    """``act(image, speed, None) -> ((steering, speed_action), None)``, both bin centres in
    [-1, 1]."""

    name = AGENT

    def __init__(self, task: Task | None = None, seed: int = 0) -> None:
        self.version = 0  #: untrained until load_weights
        self.controls_speed = task is not None and task.controls_speed
        self.net = new_network(seed).eval()
        self._spec = spec_of(export_weights(self.net))
        self._steering = bin_centres(STEERING_BINS)
        self._speed = bin_centres(THROTTLE_BINS)

    def spec(self) -> TensorSpec:
        return dict(self._spec)

    def load_weights(self, tensors: dict[str, np.ndarray], version: int) -> None:
        """Copy validated wire tensors in (raises ValueError naming the first mismatch)."""
        load_module_arrays({"net": self.net}, tensors, self._spec, "imitation",
                           hint=" (weights of another version of the imitation CNN?)")
        self.version = int(version)

    def initial_state(self) -> None:
        return None

    def act(self, image: np.ndarray, speed: float, state: None) -> tuple[Action, None]:
        check_image(image, "imitation policy")
        with torch.inference_mode():
            steering_logits, speed_logits = self.net(to_input(crop(image[None])))
        steering = float(self._steering[int(steering_logits[0].argmax())])
        if not self.controls_speed:
            return (steering, 0.0), None
        return (steering, float(self._speed[int(speed_logits[0].argmax())])), None
