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
import signal
import threading
import time
import types
from collections.abc import Callable, Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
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


@dataclass
class Received:
    """The SIGTERMs and SIGINTs a :func:`stop_on_signals` block got, in order."""

    signals: list[int] = field(default_factory=list)

    @property
    def stopped_by(self) -> int | None:
        """The latest signal acted on (the second one is not), None when none came: a
        person's Ctrl-C after a timeout's SIGTERM is what stopped the car."""
        acted = [sig for i, sig in enumerate(self.signals) if i != 1]
        return acted[-1] if acted else None


@contextmanager
def stop_on_signals() -> Iterator[Received]:
    """The one signal rule of every drive loop (``drive`` and ``drive --manual``): SIGTERM
    stops the car as Ctrl-C does, by KeyboardInterrupt, which donkeycar's ``Vehicle.start``
    catches before it stops the vehicle (motor neutral first). The second signal is ignored:
    GNU timeout sends its signal twice (to the car, then to its process group), and a second
    KeyboardInterrupt would break off the very shutdown that sends neutral, closes the tub and
    flushes the link. The third and later go through: a part hung in its shutdown must not
    make the car unstoppable but by SIGKILL, which cannot send neutral. Signals reach the
    main thread only, so elsewhere (a car run as a thread of a benchmark) nothing is
    installed; the previous handlers come back on exit."""
    received = Received()

    def on_signal(signum: int, frame: types.FrameType | None) -> None:
        received.signals.append(signum)
        if len(received.signals) != 2:
            raise KeyboardInterrupt

    previous: dict[signal.Signals, Any] = {}
    if threading.current_thread() is threading.main_thread():
        previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGTERM, signal.SIGINT)}
    try:
        yield received
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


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
