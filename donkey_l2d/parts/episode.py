"""Episode state machine: when the car may drive, and what each step earns.

The original L2D code blocked the whole vehicle loop on ``input("Press Enter")`` between
episodes. Here the episode is a non-blocking state machine stepped once per loop: the loop
keeps running (camera, odometry, web controller) in every state, and throttle is allowed only
while DRIVING.

Step bookkeeping (one record per action): at driving step k the policy acts on observation
o_k; at step k+1 the reward of that action is computed from o_{k+1} (did the car leave the
track? how fast is it?). An episode of N actions therefore has N records; the last one is
``terminal`` (disengaged) or ``truncated`` (time limit), never both.
"""

from __future__ import annotations

import enum
import logging
import math
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass

from ..tasks import MAX_EPISODE_STEPS, Task, get_task

logger = logging.getLogger(__name__)


class State(enum.StrEnum):
    WAITING_WEIGHTS = "waiting_weights"  #: the policy has no weights yet
    READY = "ready"  #: car at the start, waiting for the start signal (auto in the sim)
    WARMUP = "warmup"  #: standing still while sensors settle; not recorded
    DRIVING = "driving"
    ENDED = "ended"  #: one loop: the recorder closes the episode
    UPLOADING = "uploading"  #: the episode is handed to the link (non-blocking)


@dataclass(frozen=True)
class StepOutput:
    """What the manager tells the other parts each loop (see :meth:`EpisodeManager.run`)."""

    state: str
    driving: bool  #: the pilot acts and throttle may be non-zero
    step: int  #: driving step index k of this loop (-1 outside DRIVING)
    reward: float | None  #: reward of the previous action, None when there was none
    terminal: bool
    truncated: bool
    episode_id: str


class EpisodeManager:
    """Part: ``run(disengaged, speed, start, stop) -> (state, driving, step, reward, terminal,
    truncated, episode_id)``.

    ``start``: a start request (web-controller or joystick button on a real car; the sim sets
    ``auto_start``). ``stop``: a manual disengagement, ends a driving episode at once (same
    as a detector disengagement: terminal). ``upload_check``: returns True while the finished
    episode is still being handed over (the state is UPLOADING meanwhile; the loop keeps
    running). ``ready_check``: returns False while the policy waits for weights.
    Each ``history`` entry also says how long the car stood waiting before the episode
    (``policy_wait_s``: weights, uploads, the start button) and how long it drove
    (``driving_s``), in wall-clock seconds.
    ``on_reset``: called when a new episode begins (sim: reset the world; car: re-zero
    odometry) and ``on_end(summary)`` when it ends. ``max_episodes`` stops starting new
    episodes (``done`` turns True once the last one has ended).
    """

    def __init__(self, task: Task | str = "steer", max_steps: int = MAX_EPISODE_STEPS,
                 warmup_steps: int = 20, auto_start: bool = False, max_episodes: int | None = None,
                 ready_check: Callable[[], bool] | None = None,
                 upload_check: Callable[[], bool] | None = None,
                 on_reset: Callable[[], None] | None = None,
                 on_end: Callable[[dict], None] | None = None) -> None:
        if max_steps < 1 or warmup_steps < 0:
            raise ValueError(f"EpisodeManager: need max_steps >= 1 and warmup_steps >= 0, got "
                             f"{max_steps}, {warmup_steps}")
        if max_episodes is not None and max_episodes < 1:
            raise ValueError(f"EpisodeManager: max_episodes must be >= 1, got {max_episodes}")
        self.task = get_task(task) if isinstance(task, str) else task
        self.max_steps = max_steps
        self.warmup_steps = warmup_steps
        self.auto_start = auto_start
        self.max_episodes = max_episodes
        self.ready_check = ready_check or (lambda: True)
        self.upload_check = upload_check
        self.on_reset = on_reset
        self.on_end = on_end
        self.clock = time.monotonic
        self._t_idle = self._t_start = self._t_drive = self.clock()
        self.episodes_done = 0
        self.history: list[dict] = []
        self.state = State.READY
        self._new_episode_fields()

    def _new_episode_fields(self) -> None:
        self.episode_id = ""
        self.step = -1
        self.warmup_left = self.warmup_steps
        self.ret = 0.0

    @property
    def done(self) -> bool:
        return self.max_episodes is not None and self.episodes_done >= self.max_episodes

    # --- the loop ------------------------------------------------------------------------
    def run(self, disengaged: bool | None = False, speed: float | None = 0.0,
            start: bool | None = False, stop: bool | None = False) -> tuple:
        out = self._advance(bool(disengaged), speed, bool(start), bool(stop))
        return (out.state, out.driving, out.step, out.reward, out.terminal, out.truncated,
                out.episode_id)

    def _advance(self, disengaged: bool, speed: float | None, start: bool, stop: bool
                 ) -> StepOutput:
        if self.state in (State.ENDED, State.UPLOADING):
            uploading = self.upload_check is not None and self.upload_check()
            self.state = State.UPLOADING if uploading else State.READY
        just_started = False
        if self.state in (State.READY, State.WAITING_WEIGHTS):
            just_started = self._maybe_start(start)
        if self.state == State.WARMUP:
            # the start loop never drives: this loop's sensors were read before on_reset
            if self.warmup_left > 0 or just_started:
                self.warmup_left = max(self.warmup_left - 1, 0)
                return self._out(driving=False)
            self.state = State.DRIVING
        if self.state == State.DRIVING:
            return self._drive(disengaged or stop, speed)
        return self._out(driving=False)

    def _maybe_start(self, start: bool) -> bool:
        """True when an episode began in this loop."""
        if self.done:
            return False
        if not self.ready_check():
            self.state = State.WAITING_WEIGHTS
            return False
        self.state = State.READY
        if start or self.auto_start:
            self._new_episode_fields()
            self._t_start = self.clock()
            self.episode_id = uuid.uuid4().hex
            if self.on_reset is not None:
                self.on_reset()
            self.state = State.WARMUP
            logger.info("episode %s: warm-up", self.episode_id[:8])
            return True
        return False

    def _drive(self, disengaged: bool, speed: float | None) -> StepOutput:
        self.step += 1
        if self.step == 0:  # first driving step: nothing to pay yet
            self._t_drive = self.clock()
            return self._out(driving=True)
        v = speed if speed is not None and math.isfinite(speed) else 0.0
        reward = self.task.reward(v, disengaged)
        self.ret += reward
        if disengaged or self.step >= self.max_steps:
            return self._end(reward, terminal=disengaged)
        return self._out(driving=True, reward=reward)

    def _end(self, reward: float, terminal: bool) -> StepOutput:
        now = self.clock()
        summary = {"episode_id": self.episode_id, "steps": self.step, "return": self.ret,
                   "terminal": terminal, "policy_wait_s": self._t_start - self._t_idle,
                   "driving_s": now - self._t_drive}
        self._t_idle = now
        self.history.append(summary)
        self.episodes_done += 1
        self.state = State.ENDED
        logger.info("episode %s: %d steps, return %.1f (%s)", self.episode_id[:8], self.step,
                    self.ret, "disengaged" if terminal else "time limit")
        if self.on_end is not None:
            self.on_end(summary)
        return self._out(driving=False, reward=reward, terminal=terminal, truncated=not terminal)

    def _out(self, driving: bool, reward: float | None = None, terminal: bool = False,
             truncated: bool = False) -> StepOutput:
        return StepOutput(self.state.value, driving, self.step if driving else -1, reward,
                          terminal, truncated, self.episode_id)

    def shutdown(self) -> None:
        self.state = State.READY
