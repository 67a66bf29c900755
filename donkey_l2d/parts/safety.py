"""The last part before the actuators: nothing unsafe reaches the motor.

Throttle is zero unless the episode manager says DRIVING, within +-max_throttle, and zero for
any non-finite value in the control path (steering, throttle, or the measured speed the PD
used). Part exceptions and SIGINT/SIGTERM are handled by the vehicle (``donkey_l2d.safe_stop``),
whose stop sends the ESC neutral before any other part shuts down.
"""

from __future__ import annotations

import logging
import math

logger = logging.getLogger(__name__)


class SafetyGate:
    """Part: ``run(angle, throttle, driving, speed) -> (angle, throttle)``."""

    def __init__(self, max_throttle: float = 1.0) -> None:
        if not 0.0 <= max_throttle <= 1.0:
            raise ValueError(f"SafetyGate: max_throttle must be in [0, 1], got {max_throttle}")
        self.max_throttle = max_throttle
        self.blocked = 0  #: loops on which a non-finite value was caught

    def run(self, angle: float | None, throttle: float | None, driving: bool | None,
            speed: float | None = 0.0) -> tuple[float, float]:
        values = (angle, throttle, speed)
        if any(v is not None and not math.isfinite(v) for v in values):
            self.blocked += 1
            if self.blocked == 1 or self.blocked % 100 == 0:
                logger.warning("safety: non-finite control value %r: throttle 0", values)
            return 0.0, 0.0
        a = 0.0 if angle is None else min(max(float(angle), -1.0), 1.0)
        if not driving or throttle is None:
            return a, 0.0
        # reverse gets the same cap: a person's manual drive may brake or back up
        return a, min(max(float(throttle), -self.max_throttle), self.max_throttle)

    def shutdown(self) -> None:
        pass
