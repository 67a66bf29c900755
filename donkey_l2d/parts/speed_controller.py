"""PD speed controller: the policy's speed set-point and the measured speed -> throttle.

The L2D paper drives throttle with ``throttle += Kp*e + Kd*(e - e_prev)`` from a start of 0.15
(Kp 0.005, Kd 0.05, per 20 Hz step, no clamp). Summed up, that is a PI controller:
``throttle = 0.15 + Kp*sum(e) + Kd*e``. We run exactly that through simple-pid (a donkeycar
dependency) with P = Kd and I = Kp per step, so the gains mean what the paper's mean, and gain
what the original lacked: output limits with integral anti-windup, a reset per episode, and a
safe zero for a zero set-point or non-finite input.
"""

from __future__ import annotations

import math

from simple_pid import PID

#: Paper gains (L2D_FACTS, "PD speed controller"), per control step.
PAPER_KP = 0.005
PAPER_KD = 0.05
PAPER_START_THROTTLE = 0.15


class PDSpeedController:
    """Part: ``run(speed_setpoint [m/s], measured_speed [m/s]) -> throttle`` in [min, max].

    ``period_s`` is the nominal control period the per-step gains were tuned for; the
    controller advances one step per call whatever the wall clock says (sim or real car).
    """

    def __init__(self, kp: float = PAPER_KP, kd: float = PAPER_KD,
                 start_throttle: float = PAPER_START_THROTTLE, min_throttle: float = 0.0,
                 max_throttle: float = 0.5, period_s: float = 0.05) -> None:
        for name, v in (("kp", kp), ("kd", kd), ("start_throttle", start_throttle),
                        ("min_throttle", min_throttle), ("max_throttle", max_throttle),
                        ("period_s", period_s)):
            if not math.isfinite(v):
                raise ValueError(f"PDSpeedController: {name} must be finite, got {v!r}")
        if kp < 0 or kd < 0:
            raise ValueError(f"PDSpeedController: gains must be >= 0, got kp={kp}, kd={kd}")
        if not -1.0 <= min_throttle < max_throttle <= 1.0:
            raise ValueError("PDSpeedController: need -1 <= min_throttle < max_throttle <= 1, "
                             f"got {min_throttle}, {max_throttle}")
        if not min_throttle <= start_throttle <= max_throttle:
            raise ValueError(f"PDSpeedController: start_throttle {start_throttle} outside "
                             f"[{min_throttle}, {max_throttle}]")
        if period_s <= 0:
            raise ValueError(f"PDSpeedController: period_s must be > 0, got {period_s}")
        self.start_throttle = start_throttle
        self.period_s = period_s
        self._pid = PID(Kp=kd, Ki=kp / period_s, Kd=0.0, sample_time=None,
                        output_limits=(min_throttle, max_throttle))
        self.throttle = 0.0
        self.reset()

    def reset(self) -> None:
        """Forget the integral; the next non-zero set-point starts from ``start_throttle``."""
        self._pid.auto_mode = False  # re-enabling is simple-pid's way to seed the integral
        self._pid.set_auto_mode(True, last_output=self.start_throttle)
        self._engaged = False
        self.throttle = 0.0

    def run(self, speed_setpoint: float | None, measured_speed: float | None) -> float:
        if (speed_setpoint is None or measured_speed is None
                or not math.isfinite(speed_setpoint) or not math.isfinite(measured_speed)
                or speed_setpoint <= 0.0):
            if self._engaged:
                self.reset()
            return 0.0
        self._engaged = True
        self._pid.setpoint = speed_setpoint
        output = self._pid(measured_speed, dt=self.period_s)
        assert output is not None, "simple-pid gives None only in manual mode; reset() sets auto"
        self.throttle = float(output)
        return self.throttle

    def shutdown(self) -> None:
        self.reset()
