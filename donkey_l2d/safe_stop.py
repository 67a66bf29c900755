"""A donkeycar Vehicle that stops the motor first.

donkeycar's ``Vehicle.stop()`` shuts parts down in the order they were added, and the
actuators come last in every drive loop, so after Ctrl-C, SIGTERM or a part failure the
PCA9685 keeps sending the last throttle pulse while the camera (0.5 s), the T265 (up to
1.2 s), the joystick and the link's flush (seconds) shut down: the car drives on. Here
``stop()`` first sends the ESC its neutral pulse, then shuts the motor parts down, then the
rest in reverse order (a part may use what was added before it), and the ``last`` parts (the
link, whose flush may take seconds) at the very end.

A PCA9685 keeps generating its last pulse on its own: a process killed with SIGKILL, or a Pi
that loses power, cannot send neutral. Only the ESC's own failsafe or a hand on the car
covers that; the README's real-car section says so.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable
from typing import Any

from ._donkeycar import bounded_profiler, import_donkeycar

logger = logging.getLogger(__name__)


def neutral(part: Any) -> None:
    """Motor command 0, now: donkeycar's PWMThrottle (``run(0)`` writes the zero pulse
    synchronously) or any part with ``run(throttle)`` semantics of its own (``neutral()``)."""
    if hasattr(part, "neutral"):
        part.neutral()
    elif hasattr(part, "zero_pulse") and hasattr(part, "controller"):
        part.pulse = part.zero_pulse
        part.controller.set_pulse(part.zero_pulse)


def new_safe_vehicle() -> Any:
    """A :class:`SafeVehicle` (donkeycar imported quietly)."""
    import_donkeycar()
    from donkeycar.vehicle import Vehicle

    class SafeVehicle(Vehicle):
        """Vehicle whose ``stop()`` reaches the motor first (module docstring)."""

        def __init__(self) -> None:
            super().__init__()
            self.profiler = bounded_profiler()  # before any part is added
            self.motors: list = []  #: parts that move the car; neutral first at stop
            self.last: list = []  #: parts shut down after all others
            self.stop_started: float | None = None  #: monotonic time stop() began

        def add_motor(self, part: object, inputs: list[str], threaded: bool = False) -> None:
            self.motors.append(part)
            self.add(part, inputs=inputs, threaded=threaded)

        def add_last(self, part: object, **kwargs: Any) -> None:
            self.last.append(part)
            self.add(part, **kwargs)

        def stop(self) -> None:
            self.stop_started = time.monotonic()
            for part in self.motors:
                _safely(neutral, part)
            logger.info("motor at neutral %.1f ms after the stop began",
                        (time.monotonic() - self.stop_started) * 1000)
            parts = [e["part"] for e in self.parts]
            rest = [p for p in reversed(parts) if p not in self.motors and p not in self.last]
            shutdown_all([*self.motors, *rest, *self.last])

    return SafeVehicle()


def shutdown_all(parts: Iterable[object]) -> None:
    """Shut each part down in the order given, whatever one of them raises (a builder that
    failed half-way passes the parts it started, newest first)."""
    for part in parts:
        _safely(_shutdown, part)


class StopOnEvent:
    """Part: ends the loop when another thread sets the event (benchmarks, tests)."""

    def __init__(self, event: threading.Event, vehicle: Any) -> None:
        self.event = event
        self.vehicle = vehicle

    def run(self) -> None:
        if self.event.is_set():
            self.vehicle.on = False


def _shutdown(part: object) -> None:
    if hasattr(part, "shutdown"):
        part.shutdown()


def _safely(action: Callable[[object], None], part: object) -> None:
    try:
        action(part)
    except Exception as e:  # stopping must go on for the other parts
        logger.error("stopping %s: %s: %s", type(part).__name__, type(e).__name__, e)
