"""The pilot part: runs a policy (inference only) and swaps weights only between episodes."""

from __future__ import annotations

import logging
import math
import threading

import numpy as np

from ..agents.base import Policy, PolicyState, TrainablePolicy
from ..tasks import Task

logger = logging.getLogger(__name__)


class PilotPart:
    """Part: ``run(image, speed, driving) -> (angle, speed_setpoint, policy_version)``.

    Outside DRIVING it outputs straight and zero speed. It holds the policy's recurrent
    state: a fresh ``initial_state()`` when an episode begins, then what each ``act``
    returns. ``offer(policy)`` (from any thread, e.g. the network link) queues a new policy;
    it takes over at the next episode start, never mid-episode.
    """

    def __init__(self, policy: Policy, task: Task) -> None:
        self.policy = policy
        self.task = task
        self.run_id = ""  #: the trainer run of the weights it drives ("": none known)
        self._next: Policy | None = None
        self._next_weights: tuple[dict, int, str] | None = None
        self._lock = threading.Lock()
        self._was_driving = False
        self._state: PolicyState = None  #: the policy's, within the episode being driven

    def offer(self, policy: Policy) -> None:
        """Queue a whole new policy object for the next episode."""
        with self._lock:
            self._next = policy

    def offer_weights(self, tensors: dict, version: int, run_id: str = "") -> None:
        """Queue validated weights for the current policy (from the link's thread); versions
        count within their trainer run, ``run_id``."""
        with self._lock:
            self._next_weights = (tensors, version, run_id)

    @property
    def weights_id(self) -> tuple[str, int]:
        """(run id, version) of the weights driving now: a version alone says nothing once a
        trainer restarted on a new data dir counts from v0 again."""
        return self.run_id, self.policy.version

    @property
    def newest_weights_id(self) -> tuple[str, int]:
        """(run id, version) of the weights the next episode will drive with."""
        with self._lock:
            if self._next_weights is not None:
                return self._next_weights[2], self._next_weights[1]
            if self._next is not None:
                return "", self._next.version
            return self.weights_id

    def _begin_episode(self) -> None:
        with self._lock:
            if self._next is not None:
                self.policy, self._next, self.run_id = self._next, None, ""
            if self._next_weights is not None:
                tensors, version, self.run_id = self._next_weights
                if not isinstance(self.policy, TrainablePolicy):
                    raise ValueError(f"policy {self.policy.name} takes no weights")
                self.policy.load_weights(tensors, version)
                self._next_weights = None
        logger.info("pilot: driving %s v%d", self.policy.name, self.policy.version)
        self._state = self.policy.initial_state()

    def run(self, image: np.ndarray | None, speed: float | None, driving: bool | None
            ) -> tuple[float, float, int]:
        if not driving or image is None:
            self._was_driving = False
            return 0.0, 0.0, self.policy.version
        if not self._was_driving:
            self._begin_episode()
            self._was_driving = True
        v = speed if speed is not None and math.isfinite(speed) else 0.0
        (steering, speed_action), self._state = self.policy.act(image, v, self._state)
        if not (math.isfinite(steering) and math.isfinite(speed_action)):
            raise ValueError(f"policy {self.policy.name} returned a non-finite action "
                             f"({steering!r}, {speed_action!r})")
        steering = min(max(float(steering), -1.0), 1.0)
        return steering, self.task.speed_setpoint(speed_action), self.policy.version

    def shutdown(self) -> None:
        pass
