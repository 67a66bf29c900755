"""Episode state machine: when the car may drive, and what each step earns.

The original L2D code blocked the whole vehicle loop on ``input("Press Enter")`` between
episodes. Here the episode is a non-blocking state machine stepped once per loop: the loop
keeps running (camera, odometry, web controller) in every state, and throttle is allowed only
while DRIVING.

Step bookkeeping (one record per action): at driving step k the policy acts on observation
o_k; at step k+1 the reward of that action is computed from o_{k+1} (did the car leave the
track? how fast is it?). An episode of N actions therefore has N records; the last one is
``terminal`` (disengaged, manual stop) or ``truncated`` (time limit, odometry lost, not
moving), never both; ``history`` says which (``end_reason``).

Episodes only count what happened: an episode starts only when the odometry tracks and the
detector reads on-track at the start pose (:func:`odometry_problem`, :func:`camera_problem`,
checked at the end of the warm-up), and ends truncated once the car can no longer be measured
or has stopped moving (:class:`MotionGuard`), so standing still never earns a return.
"""

from __future__ import annotations

import enum
import logging
import math
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass

from ..episode_state import POLICY_FAILED, State
from ..tasks import MAX_EPISODE_STEPS, Task, get_task
from .disengagement import DEFAULT_MIN_DARK_FRACTION

logger = logging.getLogger(__name__)

#: below this measured speed (m/s) the car stands: a sixth of Task 3's slowest set-point
#: (0.3 m/s) and over 3 sigma of the sensor noise at rest (sim 0.015 m/s)
NOT_MOVING_SPEED = 0.05
#: lighting draws the sim tries for one start: glare (3 % of draws) only sometimes fools the
#: detector at the start pose, so this many failures in a row mean its settings are wrong
START_DRAWS = 5

# The car's defaults: ``L2DSettings`` takes its L2D_* and SIM_RESET_S defaults from here, so
# a part built without them behaves as a car whose config.py leaves them out.
#: standing still before an episode: 1 s at 20 Hz for the odometry and detector to settle
WARMUP_STEPS = 20
#: odometry lost this many steps in a row ends an episode (the grace: ``MotionGuard``)
ODOMETRY_LOST_STEPS = 3
#: standing this many steps in a row ends an episode (3 s, the launch included: ``MotionGuard``)
NOT_MOVING_STEPS = 60
#: the pause after a terminal end: none in the sim unless asked for (benchmarks: 10 s)
RESET_S = 0.0


class EndReason(enum.StrEnum):
    DISENGAGED = "disengaged"  #: the detector saw the car leave the track (terminal)
    MANUAL_STOP = "manual_stop"  #: the stop button (terminal)
    TIME_LIMIT = "time_limit"  #: truncated
    ODOMETRY_LOST = "odometry_lost"  #: truncated: the speed can no longer be measured
    NOT_MOVING = "not_moving"  #: truncated: the car stands while it should drive
    #: truncated, and not counted: the policy failed on a live frame (the pilot dropped its
    #: weights); the steps before it are real driving, the trainer learns from them
    POLICY_FAILED = POLICY_FAILED

    @property
    def terminal(self) -> bool:
        return self in (EndReason.DISENGAGED, EndReason.MANUAL_STOP)


def odometry_lost(speed: float | None, confidence: float | None) -> bool:
    """The odometry parts' "stale or lost" signal: speed NaN or confidence 0. A ``None``
    confidence is a source that reports none: its speed alone decides."""
    return speed is None or not math.isfinite(speed) or confidence == 0


def odometry_problem(speed: float | None, confidence: float | None) -> str | None:
    """What to fix before an episode may start, or None: without a measured speed the PD holds
    throttle 0 and the episode would be one of standing still."""
    if not odometry_lost(speed, confidence):
        return None
    return (f"the odometry is not tracking (confidence {confidence}, speed {speed}): check the "
            "T265's USB cable and give it a lit, textured view (wheel odometry: check the "
            "encoder), wait a few seconds, then press start again")


def camera_problem(disengaged: bool, dark_fraction: float | None,
                   min_dark_fraction: float) -> str | None:
    """What to fix before an episode may start, or None: a detector that reads "off track" at
    the start pose (or did during the warm-up: it latches) would end the episode at its first
    step with the off-track penalty, whatever the policy did. ``dark_fraction`` None: no
    detector frame to judge (only the latch counts)."""
    if dark_fraction is not None and not math.isfinite(dark_fraction):
        return "the camera sends no frames: check its cable and CAMERA_TYPE in myconfig.py"
    low = dark_fraction is not None and dark_fraction < min_dark_fraction
    if not (low or disengaged):
        return None
    seen = (f"dark fraction {dark_fraction:.2f} < {min_dark_fraction:.2f}" if low else
            f"the dark fraction fell below {min_dark_fraction:.2f} during the warm-up")
    return (f"the camera does not see the track at the start pose ({seen}): place the car on "
            "the track, or tune the detector to the room with donkey-l2d calibrate-detector "
            "<tub>")


class MotionGuard:
    """Ends an episode whose steps no longer show a car driving; both ends are truncations
    (no terminal penalty: nothing says the policy failed) that pay 0 on the ending step.

    * Odometry lost (:func:`odometry_lost`) for ``lost_steps`` steps in a row. The PD answers a
      lost speed with throttle 0, so the car stands while Task 1 would go on paying +1 per
      step. The grace (default 3 steps, 0.15 s at 20 Hz) rides out one dropped sample (a USB
      hiccup, an encoder reading that missed a loop) while the car still rolls; the lost
      steps pay 0 meanwhile, since nothing measured that the car drove them. Longer outages
      are already filtered by the odometry part (the T265 calls a pose stale after 0.25 s).
    * Measured speed below :data:`NOT_MOVING_SPEED` for ``still_steps`` steps in a row (default
      60, 3 s): stuck against something, ESC off, battery flat. The count starts with the
      first action: the launch from rest takes about a second (sim: 0.05 m/s after 5 steps;
      real car: 90 % of 0.5 m/s after 1.5 s), so a car standing 3 s in is not going anywhere,
      and an episode of standing still earns at most ``still_steps - 1``, never 1000. Lost
      steps neither count nor break this streak.
    """

    def __init__(self, lost_steps: int = ODOMETRY_LOST_STEPS,
                 still_steps: int = NOT_MOVING_STEPS) -> None:
        if lost_steps < 1 or still_steps < 1:
            raise ValueError(f"MotionGuard: need lost_steps >= 1 and still_steps >= 1, got "
                             f"{lost_steps}, {still_steps}")
        self.lost_steps = lost_steps
        self.still_steps = still_steps
        self.reset()

    def reset(self) -> None:
        self.lost = 0  #: consecutive steps with the odometry lost, up to this one
        self.still = 0  #: consecutive measured steps below NOT_MOVING_SPEED

    def update(self, speed: float | None, confidence: float | None) -> EndReason | None:
        """One driving step's odometry; the reason to end the episode here, or None."""
        if odometry_lost(speed, confidence):
            self.lost += 1
            return EndReason.ODOMETRY_LOST if self.lost >= self.lost_steps else None
        self.lost = 0
        assert speed is not None, "odometry_lost() holds for a None speed"
        self.still = self.still + 1 if speed < NOT_MOVING_SPEED else 0
        return EndReason.NOT_MOVING if self.still >= self.still_steps else None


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
    """Part: ``run(disengaged, speed, start, stop, confidence, dark_fraction) -> (state,
    driving, step, reward, terminal, truncated, episode_id)``.

    ``start``: a start request (web-controller or joystick button on a real car; the sim sets
    ``auto_start``). ``stop``: a manual disengagement, ends a driving episode at once (same
    as a detector disengagement: terminal); during the warm-up it cancels the start.
    ``confidence`` (odometry, None: the source reports none) and ``dark_fraction`` (the
    detector's, of this loop's frame; None: not wired) feed the start check at the end of the
    warm-up, whose frames show the start pose: an episode starts only with the odometry
    tracking and the detector on-track (:func:`odometry_problem`, :func:`camera_problem`).
    A failed check on a real car goes back to READY and hands ``on_refuse`` one line saying
    what to fix (default: a logged warning); with ``auto_start`` (the sim) it calls
    ``on_reset`` again, which redraws the lighting, and warms up anew (``start_redraws`` in
    the summary; :data:`START_DRAWS` draws at most). While driving, :class:`MotionGuard`
    (``odometry_lost_steps``, ``not_moving_steps``) ends an episode the car no longer
    drives. ``ready_check``: returns False while the policy waits for weights.
    ``reset_s`` (the sim): after a terminal end the car stands still this long before the next
    start, as while a person puts a real car back on the track.
    Each ``history`` entry also says how long the car stood waiting before the episode
    (``policy_wait_s``: weights, uploads, the start button, the reset pause, of which
    ``reset_s`` was the pause) and how long it drove
    (``driving_s``), in wall-clock seconds, and why it ended (``end_reason``, an
    :class:`EndReason` value).
    ``on_reset``: called when a new episode begins (sim: reset the world; car: re-zero
    odometry) and ``on_end(summary)`` when it ends. ``max_episodes`` stops starting new
    episodes (``done`` turns True once the last one has ended).
    """

    def __init__(self, task: Task | str = "steer", max_steps: int = MAX_EPISODE_STEPS,
                 warmup_steps: int = WARMUP_STEPS, auto_start: bool = False,
                 max_episodes: int | None = None,
                 ready_check: Callable[[], bool] | None = None,
                 on_reset: Callable[[], None] | None = None,
                 on_end: Callable[[dict], None] | None = None,
                 min_dark_fraction: float = DEFAULT_MIN_DARK_FRACTION,
                 odometry_lost_steps: int = ODOMETRY_LOST_STEPS,
                 not_moving_steps: int = NOT_MOVING_STEPS,
                 on_refuse: Callable[[str], None] | None = None, reset_s: float = RESET_S
                 ) -> None:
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
        self.on_reset = on_reset
        self.on_end = on_end
        self.min_dark_fraction = min_dark_fraction
        self.guard = MotionGuard(odometry_lost_steps, not_moving_steps)
        self.on_refuse = on_refuse or logger.warning
        self.reset_s = reset_s
        self.clock = time.monotonic
        self._reset_until = 0.0
        self._reset_before = 0.0  #: the pause before the episode under way
        self._t_idle = self._t_start = self._t_drive = self.clock()
        self.episodes_done = 0
        self.history: list[dict] = []
        self.state = State.READY
        self._failure: str | None = None
        self._new_episode_fields()

    def _new_episode_fields(self) -> None:
        self.episode_id = ""
        self.step = -1
        self.warmup_left = self.warmup_steps
        self.ret = 0.0
        self.start_redraws = 0
        self.guard.reset()

    @property
    def done(self) -> bool:
        return self.max_episodes is not None and self.episodes_done >= self.max_episodes

    # --- the loop ------------------------------------------------------------------------
    def run(self, disengaged: bool | None = False, speed: float | None = 0.0,
            start: bool | None = False, stop: bool | None = False,
            confidence: float | None = None, dark_fraction: float | None = None,
            policy_failure: str | None = None) -> tuple:
        self._failure = policy_failure  # the pilot's, of the loop before (it runs after this)
        out = self._advance(bool(disengaged), speed, bool(start), bool(stop), confidence,
                            dark_fraction)
        return (out.state, out.driving, out.step, out.reward, out.terminal, out.truncated,
                out.episode_id)

    def _advance(self, disengaged: bool, speed: float | None, start: bool, stop: bool,
                 confidence: float | None, dark_fraction: float | None) -> StepOutput:
        if self.state == State.ENDED:  # the recorder closed the episode on the last loop
            self.state = State.READY
        just_started = False
        if self.state in (State.READY, State.WAITING_WEIGHTS):
            just_started = self._maybe_start(start)
        if self.state == State.WARMUP and stop:
            self._cancel_start("not starting: the stop button was pressed during the warm-up")
        # the start loop never drives: this loop's sensors were read before on_reset
        if self.state == State.WARMUP and self.warmup_left == 0 and not just_started:
            problem = (odometry_problem(speed, confidence)
                       or camera_problem(disengaged, dark_fraction, self.min_dark_fraction))
            if problem is None:
                self.state = State.DRIVING
            else:
                self._refuse_start(problem)
        if self.state == State.WARMUP:
            self.warmup_left = max(self.warmup_left - 1, 0)
            return self._out(driving=False)
        if self.state == State.DRIVING:
            return self._drive(disengaged, stop, speed, confidence)
        return self._out(driving=False)

    def _maybe_start(self, start: bool) -> bool:
        """True when an episode began in this loop."""
        if self.done:
            return False
        if self.clock() < self._reset_until:  # being put back on the track
            self.state = State.READY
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

    def _cancel_start(self, line: str) -> None:
        """Back to READY before anything was recorded: the next start is a fresh episode."""
        self.on_refuse(line)
        self._new_episode_fields()
        self.state = State.READY

    def _refuse_start(self, problem: str) -> None:
        """A real car waits for the operator; the sim redraws the lighting (``on_reset``) as
        an operator would look and restart, and warms up again."""
        if not self.auto_start:
            self._cancel_start(f"not starting: {problem}")
            return
        if self.start_redraws + 1 >= START_DRAWS:
            raise RuntimeError(f"not starting after {START_DRAWS} lighting draws: {problem}")
        self.start_redraws += 1
        logger.info("episode %s: %s: redrawing the lighting", self.episode_id[:8], problem)
        if self.on_reset is not None:
            self.on_reset()
        self.warmup_left = self.warmup_steps

    def _drive(self, disengaged: bool, stop: bool, speed: float | None,
               confidence: float | None) -> StepOutput:
        self.step += 1
        if self.step == 0:  # first driving step: nothing to pay yet
            self._t_drive = self.clock()
            return self._out(driving=True)
        reason = self.guard.update(speed, confidence)
        if self._failure is not None:  # the failed step's record: straight, throttle 0
            return self._end(0.0, EndReason.POLICY_FAILED)
        if disengaged or stop:
            reason = EndReason.MANUAL_STOP if stop else EndReason.DISENGAGED
            v = speed if speed is not None and math.isfinite(speed) else 0.0
            reward = self.task.reward(v, True)
        elif reason is not None or self.guard.lost:
            reward = 0.0  # nothing measured that the car drove this step
        else:
            assert speed is not None, "the guard counts a None speed as lost"
            reward = self.task.reward(speed, False)
        if reason is None and self.step >= self.max_steps:
            reason = EndReason.TIME_LIMIT
        self.ret += reward
        if reason is not None:
            return self._end(reward, reason)
        return self._out(driving=True, reward=reward)

    def _end(self, reward: float, reason: EndReason) -> StepOutput:
        now = self.clock()
        summary = {"episode_id": self.episode_id, "steps": self.step, "return": self.ret,
                   "terminal": reason.terminal, "end_reason": reason.value,
                   "start_redraws": self.start_redraws,
                   "policy_wait_s": self._t_start - self._t_idle,
                   "reset_s": self._reset_before, "driving_s": now - self._t_drive,
                   "counts": reason != EndReason.POLICY_FAILED}
        if reason == EndReason.POLICY_FAILED:
            summary["policy_failure"] = self._failure
        self._t_idle = now
        self._reset_before = self.reset_s if reason.terminal else 0.0
        self._reset_until = now + self._reset_before
        self.history.append(summary)
        self.episodes_done += reason != EndReason.POLICY_FAILED
        self.state = State.ENDED
        logger.info("episode %s: %d steps, return %.1f (%s)", self.episode_id[:8], self.step,
                    self.ret, reason.value)
        if self.on_end is not None:
            self.on_end(summary)
        return self._out(driving=False, reward=reward, terminal=reason.terminal,
                         truncated=not reason.terminal)

    def _out(self, driving: bool, reward: float | None = None, terminal: bool = False,
             truncated: bool = False) -> StepOutput:
        return StepOutput(self.state.value, driving, self.step if driving else -1, reward,
                          terminal, truncated, self.episode_id)

    def shutdown(self) -> None:
        self.state = State.READY
