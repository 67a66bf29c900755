"""Real-car parts from the car's config: camera, odometry, web-controller buttons, actuators.

Only the vehicle builder calls these; each failure becomes one :class:`HardwareError` that
says what is missing and how to fix it, so ``manage.py drive`` on a car without its hardware
exits with one clear line instead of a traceback from deep inside a driver.
"""

from __future__ import annotations

from typing import Any

from . import channels as ch
from ._donkeycar import import_donkeycar
from .config import L2DSettings


class HardwareError(RuntimeError):
    pass


def make_camera(cfg: Any):
    """donkeycar's own camera parts, picked by ``CAMERA_TYPE`` (PICAM, WEBCAM, CVCAM, MOCK)."""
    import_donkeycar()
    kind = getattr(cfg, "CAMERA_TYPE", "PICAM")
    w, h, d = (getattr(cfg, "IMAGE_W", 160), getattr(cfg, "IMAGE_H", 120),
               getattr(cfg, "IMAGE_DEPTH", 3))
    fps = getattr(cfg, "CAMERA_FRAMERATE", 20)
    try:
        if kind == "PICAM":
            from donkeycar.parts.camera import PiCamera

            return PiCamera(image_w=w, image_h=h, image_d=d, framerate=fps,
                            vflip=getattr(cfg, "CAMERA_VFLIP", False),
                            hflip=getattr(cfg, "CAMERA_HFLIP", False))
        if kind == "WEBCAM":
            from donkeycar.parts.camera import Webcam

            return Webcam(image_w=w, image_h=h, image_d=d, framerate=fps,
                          camera_index=getattr(cfg, "CAMERA_INDEX", 0))
        if kind == "CVCAM":
            from donkeycar.parts.cv import CvCam

            return CvCam(image_w=w, image_h=h, image_d=d, iCam=getattr(cfg, "CAMERA_INDEX", 0))
        if kind == "MOCK":
            from donkeycar.parts.camera import MockCamera

            return MockCamera(image_w=w, image_h=h, image_d=d)
    except Exception as e:
        raise HardwareError(f"camera {kind}: {type(e).__name__}: {e}. Check the camera cable "
                            "and CAMERA_TYPE in myconfig.py, or drive the sim with --sim") from e
    raise HardwareError(f"CAMERA_TYPE = {kind!r} is not supported by the l2d template; "
                        "use PICAM, WEBCAM, CVCAM or MOCK")


def make_real_odometry(cfg: Any, settings: L2DSettings) -> list[tuple[Any, list, list, bool]]:
    """Odometry parts as (part, inputs, outputs, threaded); the last one outputs ours.

    ``t265``: one threaded part. ``wheel``: donkeycar's own encoder pose estimator
    (``BicyclePose``, configured by its ENCODER_* settings) feeding ``WheelOdometry``.
    """
    from .parts.odometry import OdometryError, WheelOdometry, make_odometry

    try:
        if settings.L2D_ODOMETRY == "t265":
            return [(make_odometry("t265"), [], ch.ODOMETRY, True)]
        import_donkeycar()
        from donkeycar.parts.pose import BicyclePose

        encoder = BicyclePose(cfg, 0.01)
        wheel = WheelOdometry(wheelbase=settings.WHEELBASE_M)
    except OdometryError as e:
        raise HardwareError(f"odometry: {e}") from e
    except Exception as e:
        raise HardwareError(f"wheel odometry: {type(e).__name__}: {e}; check the ENCODER_* "
                            "settings (donkeycar docs: odometry) or use L2D_ODOMETRY = 't265'"
                            ) from e
    return [(encoder, [ch.THROTTLE, ch.ANGLE, None],
             ["enc/distance", "enc/speed", "pos/x", "pos/y", "pos/angle", "vel/x", "vel/y",
              "vel/angle", "nul/timestamp"], True),
            (wheel, ["enc/distance", "enc/speed", ch.ANGLE], ch.ODOMETRY, False)]


class ButtonMap:
    """Part: web-controller / joystick buttons -> (start, stop) episode requests."""

    def __init__(self) -> None:
        self.start = False
        self.stop = False

    def press_start(self) -> None:
        self.start = True

    def press_stop(self) -> None:
        self.stop = True

    def run(self, web_start=None, web_stop=None) -> tuple[bool, bool]:
        out = (bool(web_start) or self.start, bool(web_stop) or self.stop)
        self.start = self.stop = False
        return out

    def shutdown(self) -> None:
        pass


def add_buttons(veh, s: L2DSettings, started: list) -> ButtonMap:
    """The web controller (donkeycar's own, with its w1..w5 buttons) and optionally a joystick."""
    import_donkeycar()
    from donkeycar.parts.explode import ExplodeDict
    from donkeycar.parts.web_controller.web import LocalWebController

    web = LocalWebController(port=s.WEB_CONTROL_PORT, mode="user")
    started.append(web)
    veh.add(web, inputs=[ch.CAM_IMAGE, "tub/num_records", "user/mode", "recording"],
            outputs=["user/steering", "user/throttle", "user/mode", "recording", "web/buttons"],
            threaded=True)
    veh.add(ExplodeDict(veh.mem, "web/"), inputs=["web/buttons"])
    buttons = ButtonMap()
    if s.L2D_USE_JOYSTICK:
        buttons_js = _joystick(s)
        started.append(buttons_js)
        buttons_js.set_button_down_trigger(s.L2D_JOYSTICK_START_BUTTON, buttons.press_start)
        buttons_js.set_button_down_trigger(s.L2D_JOYSTICK_STOP_BUTTON, buttons.press_stop)
        veh.add(buttons_js, inputs=[ch.CAM_IMAGE],
                outputs=["js/steering", "js/throttle", "js/mode", "js/recording"], threaded=True)
    veh.add(buttons, inputs=[f"web/{s.L2D_START_BUTTON}", f"web/{s.L2D_STOP_BUTTON}"],
            outputs=[ch.USER_START, ch.USER_STOP])
    return buttons


def _joystick(s: L2DSettings):
    from donkeycar.parts.controller import get_js_controller

    class _Cfg:  # get_js_controller reads a handful of donkeycar settings
        CONTROLLER_TYPE = "ps4"
        JOYSTICK_DEVICE_FILE = "/dev/input/js0"
        JOYSTICK_MAX_THROTTLE = 0.0  # the joystick never drives the motor in L2D
        JOYSTICK_STEERING_SCALE = 1.0
        AUTO_RECORD_ON_THROTTLE = False
        JOYSTICK_DEADZONE = 0.01
        JOYSTICK_THROTTLE_DIR = -1.0
        NETWORK_JS_SERVER_IP = None

    try:
        return get_js_controller(_Cfg)
    except Exception as e:
        raise HardwareError(f"joystick: {e}; set L2D_USE_JOYSTICK = False or plug it in") from e


def make_actuators(cfg: Any) -> list[tuple[Any, list[str], bool]]:
    """Servo and ESC through a PCA9685 (donkeycar's PWM_STEERING_THROTTLE drive train)."""
    import_donkeycar()
    kind = getattr(cfg, "DRIVE_TRAIN_TYPE", "PWM_STEERING_THROTTLE")
    if kind != "PWM_STEERING_THROTTLE":
        raise HardwareError(f"DRIVE_TRAIN_TYPE = {kind!r}: the l2d template drives a servo + "
                            "ESC car (PWM_STEERING_THROTTLE)")
    try:
        from donkeycar.parts import pins
        from donkeycar.parts.actuator import PulseController, PWMSteering, PWMThrottle

        dt = cfg.PWM_STEERING_THROTTLE
        steering = PWMSteering(
            controller=PulseController(pwm_pin=pins.pwm_pin_by_id(dt["PWM_STEERING_PIN"]),
                                       pwm_scale=dt["PWM_STEERING_SCALE"],
                                       pwm_inverted=dt["PWM_STEERING_INVERTED"]),
            left_pulse=dt["STEERING_LEFT_PWM"], right_pulse=dt["STEERING_RIGHT_PWM"])
        throttle = PWMThrottle(
            controller=PulseController(pwm_pin=pins.pwm_pin_by_id(dt["PWM_THROTTLE_PIN"]),
                                       pwm_scale=dt["PWM_THROTTLE_SCALE"],
                                       pwm_inverted=dt["PWM_THROTTLE_INVERTED"]),
            max_pulse=dt["THROTTLE_FORWARD_PWM"], zero_pulse=dt["THROTTLE_STOPPED_PWM"],
            min_pulse=dt["THROTTLE_REVERSE_PWM"])
    except Exception as e:
        raise HardwareError(f"actuators: cannot reach the PCA9685 servo driver ({type(e).__name__}:"
                            f" {e}); enable I2C, check the wiring and PWM_STEERING_THROTTLE in "
                            "myconfig.py, or drive the sim with --sim") from e
    return [(steering, [ch.ANGLE], True), (throttle, [ch.THROTTLE], True)]
