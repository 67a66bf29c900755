"""L2D task definitions, shared by the car, the sim, the env and the trainer, so that every
one of them computes the same reward (the view they compute it from: ``preprocess.py``).

Numbers from L2D_FACTS ("MDP"): Task 1 holds 0.5 m/s, +1 per step and -10 for driving off;
Task 3 lets the agent pick the speed, pays speed (1 at full speed) and charges -10 x speed for
driving off. Episodes end on a disengagement (terminal) or after 1000 steps (a truncation,
never a terminal state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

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
