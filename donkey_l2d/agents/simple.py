"""Policies that need no training: ``random`` (exploration, Dreamer's seed episodes) and
``expert`` (the sim's scripted driver; sim only), so the whole loop runs before any agent."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from . import register_policy
from .base import Action, PolicyContext

if TYPE_CHECKING:
    from ..sim.world import SimWorld
    from ..tasks import Task


class RandomPolicy:
    """Uniform random steering (and speed action) every step, as the L2D seed episodes."""

    name = "random"
    version = 0

    def __init__(self, seed: int = 0) -> None:
        self.rng = np.random.default_rng(seed)

    def initial_state(self) -> None:
        return None

    def act(self, image: np.ndarray, speed: float, state: None) -> tuple[Action, None]:
        a = self.rng.uniform(-1.0, 1.0, size=2)
        return (float(a[0]), float(a[1])), None


class ExpertPolicy:
    """The sim's expert (pure pursuit on ground truth). It ignores the image: it is a
    demonstrator and a test driver, not a learned policy."""

    name = "expert"
    version = 0

    def __init__(self, world: SimWorld, task: Task) -> None:
        from ..sim.expert import ExpertDriver

        self.world = world
        self.task = task
        speed = task.max_speed if task.controls_speed else task.fixed_speed
        self.driver = ExpertDriver(world.track, world.car.p, speed=speed,
                                   lateral_accel=2.5 if task.controls_speed else None)

    def initial_state(self) -> None:
        return None

    def act(self, image: np.ndarray, speed: float, state: None) -> tuple[Action, None]:
        t = self.world.truth
        steering, setpoint = self.driver.act(t.x, t.y, t.heading, speed)
        return (steering, self.task.speed_action(setpoint)), None


def _expert(ctx: PolicyContext) -> ExpertPolicy:
    if ctx.world is None:
        raise ValueError("the expert model drives from the simulator's ground truth: "
                         "use it with --sim (or SIM = True in myconfig.py)")
    return ExpertPolicy(ctx.world, ctx.task)


register_policy("random", lambda ctx: RandomPolicy(ctx.seed))
register_policy("expert", _expert)
