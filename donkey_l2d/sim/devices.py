"""The simulator as donkeycar parts: drop-in stand-ins for the camera, the motors and the T265,
and the ground truth a real car lacks (``SimTruth``, for recording only).

Order in the Vehicle loop, as on a real car: sensors first (``SimCamera``, ``SimOdometry``),
then the pilot (the sim's expert is a policy like any other, ``agents.simple.ExpertPolicy``
in a ``PilotPart``) and the PD controller, then ``SimActuator``, which applies the commands and
advances the world one control period. The sim therefore runs as fast as the CPU allows;
pace the loop with ``Vehicle.start(rate_hz=20)`` for real time.
"""

from __future__ import annotations

import numpy as np

from .world import SimWorld


class SimCamera:
    """Part: ``run() -> cam/image_array`` (120x160x3 RGB uint8)."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world

    def run(self) -> np.ndarray:
        return self.world.render()

    def shutdown(self) -> None:
        pass


class SimOdometry:
    """Part: ``run() -> (speed, x, y, yaw, confidence)``, T265-like (confidence 3 = high)."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world

    def run(self) -> tuple[float, float, float, float, int]:
        return (*self.world.odometry(), 3)

    def shutdown(self) -> None:
        pass


class SimActuator:
    """Part: ``run(angle, throttle)`` steps the world one control period.

    ``None`` inputs (the first loops, before a pilot has spoken) mean straight and stopped,
    as donkeycar's own actuators treat them; non-finite numbers are a bug upstream and raise.
    """

    def __init__(self, world: SimWorld) -> None:
        self.world = world

    def run(self, angle: float | None, throttle: float | None) -> None:
        self.world.step(0.0 if angle is None else angle, 0.0 if throttle is None else throttle)

    def shutdown(self) -> None:
        """Nothing to stop: the sim car only moves when the loop steps it."""


class SimTruth:
    """Part: ``run() -> (progress m, laps, off_track, lateral m)`` for recording (sim only)."""

    def __init__(self, world: SimWorld) -> None:
        self.world = world

    def run(self) -> tuple[float, int, bool, float]:
        t = self.world.truth
        return t.progress, t.laps, t.off_track, t.lateral
