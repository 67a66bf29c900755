"""The L2D settings of a car, read once from donkeycar's ``cfg`` (config.py + myconfig.py).

Parts never read ``cfg``; the vehicle builder turns it into this checked, typed object and
hands plain values to each part. Every field is documented in ``templates/cfg_l2d.py``; the
defaults here are the same (tests/test_config_defaults.py), so an older config.py that lacks
a new setting keeps working. The defaults a part also has (its keyword defaults) are the
part's constants, taken here, so a part built by hand behaves as on a car.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, fields
from typing import TYPE_CHECKING, Any

from .parts.disengagement import (
    DEFAULT_DARK_LEVEL,
    DEFAULT_DEBOUNCE,
    DEFAULT_MIN_DARK_FRACTION,
    DEFAULT_ROI,
)
from .parts.episode import NOT_MOVING_STEPS, ODOMETRY_LOST_STEPS, RESET_S, WARMUP_STEPS
from .parts.pilot import PROBATION_STEPS
from .protocol.topics import CAR_ID, CAR_ID_RULE
from .tasks import MAX_EPISODE_STEPS, TASKS

if TYPE_CHECKING:
    from .parts.disengagement import DisengagementDetector
    from .parts.safety import SafetyGate
    from .parts.speed_controller import PDSpeedController


class ConfigError(ValueError):
    """A setting in config.py/myconfig.py that cannot work; the message names it."""


@dataclass(frozen=True)
class L2DSettings:
    # simulator
    SIM: bool = False
    SIM_TRACK: str = "1"
    SIM_SEED: int = 0
    SIM_REALTIME: bool = False
    SIM_LOOK: str = "room"
    SIM_RESET_S: float = RESET_S
    # episodes and task
    L2D_TASK: str = "steer"
    L2D_MAX_EPISODE_STEPS: int = MAX_EPISODE_STEPS
    L2D_WARMUP_STEPS: int = WARMUP_STEPS
    L2D_ODOMETRY_LOST_STEPS: int = ODOMETRY_LOST_STEPS
    L2D_NOT_MOVING_STEPS: int = NOT_MOVING_STEPS
    L2D_MODEL: str = "random"
    L2D_MODEL_PRESET: str | None = None
    L2D_CAR_ID: str = "car1"
    DRIVE_LOOP_HZ: float = 20.0
    DATA_PATH: str = "data"
    MODELS_PATH: str = "models"
    # speed controller (paper gains, per control step)
    PD_KP: float = 0.005
    PD_KD: float = 0.05
    PD_START_THROTTLE: float = 0.15
    PD_MIN_THROTTLE: float = 0.0
    PD_MAX_THROTTLE: float = 0.35
    # disengagement detector
    DETECTOR_ROWS: int = DEFAULT_ROI[0]
    DETECTOR_SIDE_MARGIN: int = DEFAULT_ROI[1]
    DETECTOR_DARK_LEVEL: int = DEFAULT_DARK_LEVEL
    DETECTOR_MIN_DARK_FRACTION: float = DEFAULT_MIN_DARK_FRACTION
    DETECTOR_DEBOUNCE: int = DEFAULT_DEBOUNCE
    # odometry on the real car: "t265" or "wheel"
    L2D_ODOMETRY: str = "t265"
    WHEELBASE_M: float = 0.175
    T265_DISCOVER_S: float = 10.0
    ENCODER_STALL_S: float = 0.5
    # buttons (web controller button names, joystick button names)
    L2D_START_BUTTON: str = "w1"
    L2D_STOP_BUTTON: str = "w2"
    L2D_USE_JOYSTICK: bool = False
    L2D_JOYSTICK_START_BUTTON: str = "cross"
    L2D_JOYSTICK_STOP_BUTTON: str = "circle"
    WEB_CONTROL_PORT: int = 8887
    # link to the trainer
    L2D_BROKER_URL: str = ""
    L2D_BROKER_USERNAME: str = ""
    L2D_BROKER_PASSWORD_FILE: str = ""
    L2D_BROKER_TLS_CA: str = ""
    TRAIN_WHILE_DRIVING: bool = False
    L2D_DRIVE_AHEAD: int = 1
    L2D_RESEND_AFTER_S: float = 30.0
    L2D_MAX_MESSAGE_MB: int = 64
    L2D_WEIGHTS_WAIT_S: float = 600.0
    L2D_PROBATION_STEPS: int = PROBATION_STEPS

    @classmethod
    def from_cfg(cls, cfg: Any, **overrides: Any) -> L2DSettings:
        values: dict[str, Any] = {}
        for f in fields(cls):
            value = overrides.get(f.name)
            if value is None:
                value = getattr(cfg, f.name, f.default)
            if value is None:  # `X = None` in myconfig.py: the default, not the text "None"
                value = f.default
            if f.default is None:  # optional strings (L2D_MODEL_PRESET)
                values[f.name] = None if value is None else str(value)
            else:
                values[f.name] = _coerce(f.name, value, type(f.default))
        settings = cls(**values)
        settings.check()
        return settings

    def check(self) -> None:
        def need(ok: bool, name: str, why: str) -> None:
            if not ok:
                raise ConfigError(f"config: {name} = {getattr(self, name)!r}: {why}")

        need(self.L2D_TASK in TASKS, "L2D_TASK", f"must be one of {', '.join(TASKS)}")
        need(self.SIM_LOOK in ("clean", "room"), "SIM_LOOK", "must be 'clean' or 'room'")
        need(1 <= self.L2D_MAX_EPISODE_STEPS <= MAX_EPISODE_STEPS, "L2D_MAX_EPISODE_STEPS",
             f"must be in [1, {MAX_EPISODE_STEPS}] (L2D's limit; the trainer refuses longer "
             "episodes)")
        need(self.L2D_WARMUP_STEPS >= 0, "L2D_WARMUP_STEPS", "must be >= 0")
        need(self.L2D_ODOMETRY_LOST_STEPS >= 1, "L2D_ODOMETRY_LOST_STEPS", "must be >= 1")
        need(self.L2D_NOT_MOVING_STEPS >= 1, "L2D_NOT_MOVING_STEPS", "must be >= 1")
        need(0 < self.DRIVE_LOOP_HZ <= 200, "DRIVE_LOOP_HZ", "must be in (0, 200]")
        need(0 <= self.PD_MAX_THROTTLE <= 1, "PD_MAX_THROTTLE", "must be in [0, 1]")
        need(self.PD_MIN_THROTTLE < self.PD_MAX_THROTTLE, "PD_MIN_THROTTLE",
             "must be below PD_MAX_THROTTLE")
        need(self.DETECTOR_DEBOUNCE >= 1, "DETECTOR_DEBOUNCE", "must be >= 1")
        need(1 <= self.DETECTOR_ROWS <= 120, "DETECTOR_ROWS", "must be in [1, 120] (frame rows)")
        need(0 <= self.DETECTOR_SIDE_MARGIN < 80, "DETECTOR_SIDE_MARGIN",
             "must be in [0, 79] px (some of the 160 columns must remain)")
        need(1 <= self.DETECTOR_DARK_LEVEL <= 256, "DETECTOR_DARK_LEVEL", "must be in [1, 256]")
        need(0 < self.DETECTOR_MIN_DARK_FRACTION < 1, "DETECTOR_MIN_DARK_FRACTION",
             "must be in (0, 1)")
        need(self.L2D_MAX_MESSAGE_MB >= 1, "L2D_MAX_MESSAGE_MB", "must be >= 1")
        need(self.L2D_WEIGHTS_WAIT_S > 0, "L2D_WEIGHTS_WAIT_S", "must be > 0 (seconds)")
        need(self.L2D_DRIVE_AHEAD >= 1, "L2D_DRIVE_AHEAD", "must be >= 1 (episodes)")
        need(self.L2D_PROBATION_STEPS >= 1, "L2D_PROBATION_STEPS", "must be >= 1 (steps)")
        need(self.SIM_RESET_S >= 0, "SIM_RESET_S", "must be >= 0 (seconds)")
        need(self.L2D_ODOMETRY in ("t265", "wheel"), "L2D_ODOMETRY", "must be 't265' or 'wheel'")
        need(self.T265_DISCOVER_S >= 0, "T265_DISCOVER_S", "must be >= 0")
        need(self.ENCODER_STALL_S > 0, "ENCODER_STALL_S", "must be > 0")
        need(isinstance(self.L2D_CAR_ID, str) and CAR_ID.fullmatch(self.L2D_CAR_ID) is not None,
             "L2D_CAR_ID", f"must be {CAR_ID_RULE} (it names the car's MQTT topics and folders)")

    def control_parts(self) -> tuple[PDSpeedController, SafetyGate, DisengagementDetector]:
        """(PD controller, safety gate, disengagement detector) from these settings: the one
        place the car (vehicle.py) and the gymnasium env build them, so they cannot drift."""
        from .parts.disengagement import DisengagementDetector
        from .parts.safety import SafetyGate
        from .parts.speed_controller import PDSpeedController

        pd = PDSpeedController(kp=self.PD_KP, kd=self.PD_KD, start_throttle=self.PD_START_THROTTLE,
                               min_throttle=self.PD_MIN_THROTTLE,
                               max_throttle=self.PD_MAX_THROTTLE,
                               period_s=1.0 / self.DRIVE_LOOP_HZ)
        gate = SafetyGate(max_throttle=self.PD_MAX_THROTTLE)
        detector = DisengagementDetector(
            roi=(self.DETECTOR_ROWS, self.DETECTOR_SIDE_MARGIN),
            dark_level=self.DETECTOR_DARK_LEVEL,
            min_dark_fraction=self.DETECTOR_MIN_DARK_FRACTION, debounce=self.DETECTOR_DEBOUNCE)
        return pd, gate, detector

    def data_path(self, car_path: str | os.PathLike = ".") -> str:
        return os.path.join(car_path, self.DATA_PATH)


def _coerce(name: str, value: Any, kind: type) -> Any:
    try:
        if kind is bool:
            if isinstance(value, str):
                if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
                    raise ValueError(value)
                return value.lower() in ("true", "1", "yes")
            return bool(value)
        if kind is float:
            out = float(value)
            if not math.isfinite(out):
                raise ValueError(value)
            return out
        return kind(value)
    except (TypeError, ValueError) as e:
        raise ConfigError(f"config: {name} = {value!r}: expected a {kind.__name__}") from e
