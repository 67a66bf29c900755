"""The weights canary: drive new weights on a probe frame before anyone may use them.

The wire checks (``protocol.weights.unpack_weights``) prove that weights are well-formed and finite,
not that they drive: finite weights of +-3e38 overflow inside the networks, the policy then
returns a NaN action, the pilot stops the car, and the car crash-looped at every restart on
the retained message or the saved ``models/`` file (issue #12, finding 4). So the car (on
every weights message and on a ``--model`` file) and the trainer (before it publishes) run
the policy on a fixed synthetic frame first and refuse weights whose actions are not finite
numbers in [-1, 1], the range every policy promises (``agents.base.Policy``) after its own
squashing. It runs on throwaway policies, never the live one, whose random generators a
probe would disturb; a few steps, so that a recurrent policy (Dreamer) feeds its own state
back at least once. Both modes run: the one the car collects data with
(exploration noise, or random actions while the trainer says so) and the deterministic one,
so broken networks hidden behind random actions are caught before they are driven.

Car side: small, CPU, no training imports (tests/test_car_imports.py).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace

import numpy as np

from ..channels import FRAME_SHAPE
from .base import Policy, PolicyContext, TrainablePolicy

PROBE_SPEED = 0.5  #: m/s, Task 1's speed
PROBE_STEPS = 4  #: a recurrent policy's state goes round three times


class WeightsCanaryError(ValueError):
    """The weights fail the canary; ``reason`` fits one log line. The trainer publishes
    nothing and the car keeps driving its current policy."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


def probe_frame() -> np.ndarray:
    """(120, 160, 3) uint8: a grey floor with a dark band across it, like a tape line ahead."""
    frame = np.full(FRAME_SHAPE, 150, np.uint8)
    frame[70:85] = 30
    return frame


def check_policy(policy: Policy, frames: Sequence[tuple[np.ndarray, float]] = ()) -> None:
    """Act on the probe frame from the policy's initial state, feeding its state back, then
    on ``frames`` ((image, speed): the car's own recent ones, on which weights can overflow
    where the probe's grey floor does not); WeightsCanaryError if an action is not a finite
    number in [-1, 1] or the policy raises."""
    probe = [(probe_frame(), PROBE_SPEED, "the probe frame")] * PROBE_STEPS
    own = [(image, speed, "one of the car's own frames") for image, speed in frames]
    state = policy.initial_state()
    for step, (frame, speed, what) in enumerate(probe + own, start=1):
        try:
            with np.errstate(all="ignore"):  # the overflow is the finding, not a warning
                raw, state = policy.act(frame.copy(), speed, state)
                action = tuple(float(a) for a in raw)
        except Exception as e:  # anything a broken policy raises must not reach the caller
            raise WeightsCanaryError(f"the policy raised {type(e).__name__} on {what}: "
                                     f"{e}") from None
        if not all(math.isfinite(a) and -1.0 <= a <= 1.0 for a in action):
            raise WeightsCanaryError(f"the policy's action on {what} at step {step} is "
                                     f"{action}, not finite in [-1, 1]")


def check_weights(agent: str, context: PolicyContext, tensors: dict[str, np.ndarray],
                  version: int, frames: Sequence[tuple[np.ndarray, float]]
                  | Callable[[], Sequence[tuple[np.ndarray, float]]] = ()) -> None:
    """Load ``tensors`` into fresh policies of ``agent`` built from ``context`` (a
    ``PolicyContext``: task and preset as the car drives them), exploring and deterministic,
    and probe each (on ``frames`` too, or what calling it gives: the pilot's latest);
    WeightsCanaryError if one fails."""
    from . import make_policy

    own = list(frames() if callable(frames) else frames)
    for deterministic in (False, True):
        policy = make_policy(agent, replace(context, deterministic=deterministic))
        if not isinstance(policy, TrainablePolicy):
            raise WeightsCanaryError(f"agent {agent!r} takes no weights")
        try:
            policy.load_weights(tensors, version)
        except ValueError as e:
            raise WeightsCanaryError(f"the weights do not load: {e}") from None
        check_policy(policy, own)
