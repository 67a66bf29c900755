"""The pilot part: runs a policy (inference only), swaps weights only between episodes, and
gives weights its trust only once they have driven (``agents/trust.py``)."""

from __future__ import annotations

import logging
import math
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..agents.base import Policy, PolicyState, TrainablePolicy
from ..agents.trust import DroppedWeights, WeightsId, sha256_of
from ..tasks import Task

logger = logging.getLogger(__name__)

#: new weights are on probation until they have driven this many steps without failing (1 s)
PROBATION_STEPS = 20
#: the car's own frames the canary also drives new weights on: one every RECENT_EVERY steps
RECENT_FRAMES, RECENT_EVERY = 8, 10


@dataclass(frozen=True)
class Held:
    """Weights as the pilot holds them: the tensors, which they are, the message they came in
    (kept to ``models/`` once trusted; None: not from a message)."""

    tensors: dict
    wid: WeightsId
    message: bytes | None = None


class PilotPart:
    """Part: ``run(image, speed, driving) -> (angle, speed_setpoint, policy_version, failure)``.

    Outside DRIVING it outputs straight and zero speed. It holds the policy's recurrent
    state: a fresh ``initial_state()`` when an episode begins, then what each ``act``
    returns. ``offer_weights`` (from any thread, e.g. the network link) queues new weights;
    they take over at the next episode start, never mid-episode.

    New weights drive on probation: after ``probation_steps`` clean steps they are trusted
    (``keep(message)`` writes them to ``models/``). A policy that raises or returns a
    non-finite action on a live frame is dropped at once: that step outputs straight and zero
    speed (the PD's throttle 0), ``failure`` says why until the episode ends (the episode
    manager ends it, not counting), the weights go into ``dropped`` and the pilot goes back
    to the trusted weights, or with none calls ``on_unusable(line)`` and drives no more until
    new weights come.
    """

    def __init__(self, policy: Policy, task: Task, probation_steps: int = PROBATION_STEPS,
                 dropped: DroppedWeights | None = None, initial: WeightsId | None = None
                 ) -> None:
        if probation_steps < 1:
            raise ValueError(f"L2D_PROBATION_STEPS must be >= 1, got {probation_steps}")
        self.policy = policy
        self.task = task
        self.probation_steps = probation_steps
        self.dropped = dropped if dropped is not None else DroppedWeights(None)
        self.keep: Callable[[bytes], None] | None = None
        self.on_unusable: Callable[[str], None] | None = None
        self.run_id = "" if initial is None else initial.run_id  #: of the weights driving now
        self.held = Held({}, initial) if initial is not None else None
        self.trusted: Held | None = None  #: the last weights that drove cleanly
        self.usable = True  #: False: the weights at hand failed and none are trusted
        self.failure: str | None = None  #: why the policy failed in this episode
        self.last_drop: str | None = None  #: the line of the last weights dropped
        #: (run id, version) the episode under way (or the last one) began with
        self.episode_weights_id: tuple[str, int] = self.weights_id
        self._next_weights: Held | None = None
        self._lock = threading.Lock()
        self._was_driving = False
        self._clean = 0  #: steps driven without failing since the weights were swapped in
        self._step = 0
        self._recent: deque[tuple[np.ndarray, float]] = deque(maxlen=RECENT_FRAMES)
        self._state: PolicyState = None  #: the policy's, within the episode being driven

    def offer_weights(self, tensors: dict, version: int, run_id: str = "",
                      message: bytes | None = None) -> None:
        """Queue validated weights for the current policy (from the link's thread); versions
        count within their trainer run, ``run_id``; ``message``: as received."""
        wid = WeightsId(run_id, version, sha256_of(message) if message is not None else "")
        with self._lock:
            self._next_weights = Held(tensors, wid, message)

    def trust(self, held: Held) -> None:
        """Hold ``held`` as the weights to go back to (the car's last trusted ones, from disk)."""
        self.trusted = held

    def back_to_trusted(self) -> bool:
        """Queue the trusted weights for the next episode (a restarted car whose trainer's
        retained weights are dropped ones); False when there are none."""
        with self._lock:
            if self.trusted is None:
                return False
            self._next_weights = self.trusted
            return True

    @property
    def can_drive(self) -> bool:
        """Weights fit to drive are at hand, or queued."""
        with self._lock:
            return self.usable or self._next_weights is not None

    @property
    def weights_id(self) -> tuple[str, int]:
        """(run id, version) of the weights driving now (``WeightsId.key``): a version alone
        says nothing once a trainer restarted on a new data dir counts from v0 again."""
        return self.run_id, self.policy.version

    @property
    def newest_weights_id(self) -> tuple[str, int]:
        """(run id, version) of the weights the next episode will drive with: whatever was
        queued last, newer or not (the link orders what it offers; going back to the trusted
        weights is going back)."""
        with self._lock:
            if self._next_weights is not None:
                return self._next_weights.wid.key
            return self.weights_id

    def recent_frames(self) -> list[tuple[np.ndarray, float]]:
        """Some of the car's own latest frames and speeds (the canary drives new weights on
        them: weights can overflow on real frames only)."""
        with self._lock:
            return list(self._recent)

    # --- episodes ------------------------------------------------------------------------------
    def _begin_episode(self) -> None:
        with self._lock:
            queued, self._next_weights = self._next_weights, None
        if queued is not None:
            self._load(queued)
            self._clean = 0
        self.failure, self._step = None, 0
        self.episode_weights_id = self.weights_id
        logger.info("pilot: driving %s v%d", self.policy.name, self.policy.version)
        self._state = self.policy.initial_state()

    def _load(self, held: Held) -> None:
        if not isinstance(self.policy, TrainablePolicy):
            raise ValueError(f"policy {self.policy.name} takes no weights")
        self.policy.load_weights(held.tensors, held.wid.version)
        self.held, self.run_id, self.usable = held, held.wid.run_id, True

    def run(self, image: np.ndarray | None, speed: float | None, driving: bool | None
            ) -> tuple[float, float, int, str | None]:
        if not driving or image is None:
            self._was_driving = False
            return 0.0, 0.0, self.policy.version, self.failure
        if not self._was_driving:
            self._begin_episode()
            self._was_driving = True
        if self.failure is not None or not self.usable:
            return 0.0, 0.0, self.policy.version, self.failure
        v = speed if speed is not None and math.isfinite(speed) else 0.0
        self._step += 1
        try:
            with np.errstate(all="ignore"):  # an overflow shows as the non-finite action
                (steering, speed_action), self._state = self.policy.act(image, v, self._state)
            if not (math.isfinite(steering) and math.isfinite(speed_action)):
                raise FloatingPointError(f"returned a non-finite action ({steering!r}, "
                                         f"{speed_action!r})")
        except Exception as e:  # whatever the weights do, the car stops safely and recovers
            what = str(e) if isinstance(e, FloatingPointError) else \
                f"raised {type(e).__name__}: {e}"
            version = self.policy.version
            self._fail(f"policy {self.policy.name} v{version} {what} on a live frame "
                       f"(step {self._step})")
            return 0.0, 0.0, version, self.failure
        self._passed(image, v)
        steering = min(max(float(steering), -1.0), 1.0)
        return steering, self.task.speed_setpoint(speed_action), self.policy.version, None

    def _passed(self, image: np.ndarray, speed: float) -> None:
        self._clean += 1
        if self._step % RECENT_EVERY == 1:
            with self._lock:
                self._recent.append((image.copy(), speed))
        held = self.held
        if (self._clean == self.probation_steps and held is not None and held.tensors
                and held is not self.trusted):
            self.trusted = held
            logger.info("pilot: %s v%d drove %d steps cleanly: trusted", self.policy.name,
                        held.wid.version, self._clean)
            if self.keep is not None and held.message is not None:
                self.keep(held.message)

    def _fail(self, line: str) -> None:
        """Drop the weights that failed, go back to the trusted ones (or to none)."""
        held, self.failure, self.last_drop = self.held, line, line
        if held is not None:
            self.dropped.add(held.wid, line)
        if self.trusted is not None and held is not self.trusted:
            self._load(self.trusted)
            logger.error("%s: dropped; back to the trusted v%d", line, self.policy.version)
            return
        self.trusted, self.usable = None, False
        logger.error("%s: dropped; no trusted weights to go back to", line)
        if self.on_unusable is not None:
            self.on_unusable(line)

    def shutdown(self) -> None:
        pass
