"""Real-car parts from the car's config: camera, odometry, buttons, joystick, actuators.

Only the vehicle builder and ``check-hardware`` call these. Settings are checked before any
driver is touched (:class:`~donkey_l2d.config.ConfigError`, naming the setting), and each
driver failure becomes one :class:`HardwareError` that says what is missing and how to fix
it, so ``manage.py drive`` on a car without its hardware exits with one clear line instead of
a traceback from deep inside a driver. Each factory builds donkeycar 5.3.0's own part class
with the arguments that class takes (tests build them on fake vendor libraries).
"""

from __future__ import annotations

import socket
from typing import Any

import numpy as np

from . import channels as ch
from ._donkeycar import import_donkeycar
from .config import ConfigError, L2DSettings

#: the frame every L2D part expects (donkeycar's default camera settings)
IMAGE_H, IMAGE_W, IMAGE_DEPTH = ch.FRAME_SHAPE
CAMERA_TYPES = ("PICAM", "CSIC", "WEBCAM", "CVCAM", "MOCK")
JOYSTICK_TYPES = ("ps3", "ps3sixad", "ps4", "nimbus", "xbox", "xboxswapped", "wiiu", "F710",
                  "rc3")
PWM_KEYS = ("PWM_STEERING_PIN", "PWM_STEERING_SCALE", "PWM_STEERING_INVERTED",
            "PWM_THROTTLE_PIN", "PWM_THROTTLE_SCALE", "PWM_THROTTLE_INVERTED",
            "STEERING_LEFT_PWM", "STEERING_RIGHT_PWM", "THROTTLE_FORWARD_PWM",
            "THROTTLE_STOPPED_PWM", "THROTTLE_REVERSE_PWM")
ENCODER_TYPES = ("GPIO", "arduino", "MOCK")
PICAMERA_HINT = ("on Raspberry Pi OS picamera2 and libcamera come from apt (sudo apt install "
                 "python3-picamera2), and a venv sees them only if it was made with "
                 "--system-site-packages (README, 'Real car': install)")


class HardwareError(RuntimeError):
    pass


def _setting(cfg: Any, name: str, default: Any) -> Any:
    value = getattr(cfg, name, default)
    return default if value is None else value


# --- camera ---------------------------------------------------------------------------------
def check_camera_settings(cfg: Any) -> str:
    """The camera type, after checking the frame settings every L2D part relies on."""
    kind = str(_setting(cfg, "CAMERA_TYPE", "PICAM"))
    if kind not in CAMERA_TYPES:
        raise ConfigError(f"config: CAMERA_TYPE = {kind!r}: the l2d template supports "
                          f"{', '.join(CAMERA_TYPES)}")
    depth = _setting(cfg, "IMAGE_DEPTH", IMAGE_DEPTH)
    if depth != IMAGE_DEPTH:
        raise ConfigError(f"config: IMAGE_DEPTH = {depth!r}: the disengagement detector and the "
                          "policies read colour frames; set IMAGE_DEPTH = 3")
    size = (_setting(cfg, "IMAGE_W", IMAGE_W), _setting(cfg, "IMAGE_H", IMAGE_H))
    if size != (IMAGE_W, IMAGE_H):
        raise ConfigError(f"config: IMAGE_W x IMAGE_H = {size[0]} x {size[1]}: L2D's detector "
                          f"strip and policies are defined on {IMAGE_W} x {IMAGE_H} frames")
    return kind


def make_camera(cfg: Any) -> list[tuple[Any, list, list, bool]]:
    """donkeycar's camera part for ``CAMERA_TYPE`` (+ a BGR->RGB step where frames are BGR),
    as (part, inputs, outputs, threaded) entries; the first frame is checked here."""
    kind = check_camera_settings(cfg)
    import_donkeycar()
    try:
        camera = _open_camera(kind, cfg)
    except (ImportError, OSError) as e:
        hint = PICAMERA_HINT if kind == "PICAM" else "install the camera's driver"
        raise HardwareError(f"camera {kind}: cannot load its driver ({e}): {hint}") from e
    except TypeError as e:  # a signature mismatch is our bug or a wrong donkeycar
        raise HardwareError(f"camera {kind}: {e}: donkey-l2d needs donkeycar 5.3.0 "
                            "(pip install donkeycar==5.3.0)") from e
    except Exception as e:
        raise HardwareError(f"camera {kind} did not start ({type(e).__name__}: {e}): check "
                            f"the camera cable and that the camera is enabled; "
                            f"{_camera_check_hint(kind)}") from e
    # CvCam hands over OpenCV's BGR frames; donkeycar converts them only when BGR2RGB is set
    bgr = kind == "CVCAM" or bool(_setting(cfg, "BGR2RGB", False))
    _check_first_frame(camera, kind)
    parts: list[tuple[Any, list, list, bool]] = [(camera, [], [ch.CAM_IMAGE], True)]
    if bgr:
        from donkeycar.parts.cv import ImgBGR2RGB

        parts.append((ImgBGR2RGB(), [ch.CAM_IMAGE], [ch.CAM_IMAGE], False))
    return parts


def _open_camera(kind: str, cfg: Any) -> Any:
    w, h, d = IMAGE_W, IMAGE_H, IMAGE_DEPTH
    fps = _setting(cfg, "CAMERA_FRAMERATE", 20)
    if kind == "PICAM":
        from donkeycar.parts.camera import PiCamera

        return PiCamera(image_w=w, image_h=h, image_d=d,
                        vflip=bool(_setting(cfg, "CAMERA_VFLIP", False)),
                        hflip=bool(_setting(cfg, "CAMERA_HFLIP", False)))
    if kind == "CSIC":
        from donkeycar.parts.camera import CSICamera

        return CSICamera(image_w=w, image_h=h, image_d=d, capture_width=w, capture_height=h,
                         framerate=fps,
                         gstreamer_flip=_setting(cfg, "CSIC_CAM_GSTREAMER_FLIP_PARM", 0))
    if kind == "WEBCAM":
        from donkeycar.parts.camera import Webcam

        return Webcam(image_w=w, image_h=h, image_d=d, framerate=fps,
                      camera_index=_setting(cfg, "CAMERA_INDEX", 0))
    if kind == "CVCAM":
        from donkeycar.parts.cv import CvCam

        return CvCam(image_w=w, image_h=h, image_d=d, iCam=_setting(cfg, "CAMERA_INDEX", 0))
    from donkeycar.parts.camera import MockCamera

    return MockCamera(image_w=w, image_h=h, image_d=d)


def _camera_check_hint(kind: str) -> str:
    return {"PICAM": "`rpicam-hello --list-cameras` lists it",
            "CSIC": "`nvgstcapture-1.0` shows it",
            "CVCAM": "CAMERA_INDEX names it (`v4l2-ctl --list-devices`)",
            "WEBCAM": "CAMERA_INDEX names it (`v4l2-ctl --list-devices`)"}.get(kind, "")


def _check_first_frame(camera: Any, kind: str) -> None:
    frame = getattr(camera, "frame", None)
    shape = np.shape(frame) if frame is not None else None
    if shape != (IMAGE_H, IMAGE_W, IMAGE_DEPTH):
        raise HardwareError(f"camera {kind}: its first frame is {shape}, not "
                            f"{(IMAGE_H, IMAGE_W, IMAGE_DEPTH)}: check the camera driver")


# --- odometry -------------------------------------------------------------------------------
def make_real_odometry(cfg: Any, settings: L2DSettings) -> list[tuple[Any, list, list, bool]]:
    """Odometry parts as (part, inputs, outputs, threaded); the last one outputs ours.

    ``t265``: one threaded part. ``wheel``: donkeycar's own encoder pose estimator
    (``BicyclePose``, configured by the encoder settings in config.py) feeding
    ``WheelOdometry``, which also watches for an encoder that stays silent under throttle.
    """
    from .parts.odometry import OdometryError, WheelOdometry, make_odometry

    if settings.L2D_ODOMETRY == "t265":
        try:
            return [(make_odometry("t265", discover_timeout_s=settings.T265_DISCOVER_S),
                     [], ch.ODOMETRY, True)]
        except OdometryError as e:
            raise HardwareError(f"odometry: {e}") from e
    encoder = _encoder_type(cfg)
    import_donkeycar()
    try:
        from donkeycar.parts.pose import BicyclePose

        pose = BicyclePose(_EncoderCfg(cfg, encoder, settings), 0.01)
    except Exception as e:
        raise HardwareError(f"wheel odometry ({encoder} encoder) did not start: "
                            f"{type(e).__name__}: {e}; check ODOM_PIN / ODOM_SERIAL and the "
                            "wiring, or use L2D_ODOMETRY = 't265'") from e
    wheel = WheelOdometry(wheelbase=settings.WHEELBASE_M,
                          stall_throttle=settings.PD_START_THROTTLE,
                          stall_after_s=settings.ENCODER_STALL_S)
    return [(pose, [ch.THROTTLE, ch.ANGLE, None],
             ["enc/distance", "enc/speed", "pos/x", "pos/y", "pos/angle", "vel/x", "vel/y",
              "vel/angle", "nul/timestamp"], True),
            (wheel, ["enc/distance", "enc/speed", ch.ANGLE, ch.THROTTLE], ch.ODOMETRY, False)]


def _encoder_type(cfg: Any) -> str:
    kind = str(_setting(cfg, "ENCODER_TYPE", "GPIO"))
    if kind not in ENCODER_TYPES:
        raise ConfigError(f"config: ENCODER_TYPE = {kind!r}: choose one of "
                          f"{', '.join(ENCODER_TYPES)}")
    for name in ("WHEEL_RADIUS", "ENCODER_PPR"):
        value = _setting(cfg, name, 0)
        if not (isinstance(value, (int, float)) and value > 0):
            raise ConfigError(f"config: {name} = {value!r}: must be > 0 (measure your car: "
                              "see the odometry section of config.py)")
    return kind


class _EncoderCfg:
    """The settings donkeycar's BicyclePose reads, from the car's config with the l2d
    defaults (config.py documents each), so a car with an older config.py still builds."""

    DEFAULTS = {"ODOM_PIN": 13, "ENCODER_DEBOUNCE_NS": 0, "ODOM_DEBUG": False,
                "ODOM_SERIAL": "/dev/ttyACM0", "ODOM_SERIAL_BAUDRATE": 115200,
                "MOCK_TICKS_PER_SECOND": 100, "TACHOMETER_MODE": 2, "ODOM_SMOOTHING": 1,
                "MAX_STEERING_ANGLE": 0.4}

    def __init__(self, cfg: Any, encoder: str, settings: L2DSettings) -> None:
        for name, default in self.DEFAULTS.items():
            setattr(self, name, _setting(cfg, name, default))
        self.ENCODER_TYPE = encoder
        self.WHEEL_RADIUS = float(_setting(cfg, "WHEEL_RADIUS", 0))
        self.ENCODER_PPR = _setting(cfg, "ENCODER_PPR", 0)
        self.DRIVE_LOOP_HZ = settings.DRIVE_LOOP_HZ
        self.WHEEL_BASE = settings.WHEELBASE_M


# --- buttons and joystick -------------------------------------------------------------------
class ButtonMap:
    """Part: web-controller / joystick buttons -> (start, stop) episode requests."""

    def __init__(self) -> None:
        self.start = False
        self.stop = False

    def press_start(self) -> None:
        self.start = True

    def press_stop(self) -> None:
        self.stop = True

    def run(self, web_start: bool | None = None,
            web_stop: bool | None = None) -> tuple[bool, bool]:
        out = (bool(web_start) or self.start, bool(web_stop) or self.stop)
        self.start = self.stop = False
        return out

    def shutdown(self) -> None:
        pass


def check_web_port(port: int) -> None:
    """donkeycar's web controller binds its port in its own thread, where a taken port only
    kills that thread: the car would start with no way to start, stop or drive it."""
    with socket.socket() as sock:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind(("", port))
        except OSError as e:
            raise HardwareError(f"web controller: port {port} is taken ({e.strerror}): is "
                                "another manage.py drive running? Stop it, or set "
                                "WEB_CONTROL_PORT in myconfig.py") from e


def add_buttons(veh: Any, cfg: Any, s: L2DSettings, started: list) -> ButtonMap:
    """The web controller (donkeycar's own, with its w1..w5 buttons) and optionally a joystick."""
    check_web_port(s.WEB_CONTROL_PORT)
    import_donkeycar()
    from donkeycar.parts.explode import ExplodeDict
    from donkeycar.parts.web_controller.web import LocalWebController

    web = LocalWebController(port=s.WEB_CONTROL_PORT, mode="user")
    started.append(web)
    veh.add(web, inputs=[ch.CAM_IMAGE, "tub/num_records", "user/mode", "recording"],
            outputs=["user/angle", "user/throttle", "user/mode", "recording", "web/buttons"],
            threaded=True)
    veh.add(ExplodeDict(veh.mem, "web/"), inputs=["web/buttons"])
    buttons = ButtonMap()
    if s.L2D_USE_JOYSTICK:
        js = make_joystick(cfg, max_throttle=0.0)  # in RL mode the pad never drives the motor
        started.append(js)
        js.set_button_down_trigger(s.L2D_JOYSTICK_START_BUTTON, buttons.press_start)
        js.set_button_down_trigger(s.L2D_JOYSTICK_STOP_BUTTON, buttons.press_stop)
        veh.add(js, inputs=[ch.CAM_IMAGE],
                outputs=["js/angle", "js/throttle", "js/mode", "js/recording"], threaded=True)
    veh.add(buttons, inputs=[f"web/{s.L2D_START_BUTTON}", f"web/{s.L2D_STOP_BUTTON}"],
            outputs=[ch.USER_START, ch.USER_STOP])
    return buttons


class _JoystickCfg:
    """The settings donkeycar's get_js_controller reads (donkeycar's names and defaults)."""

    def __init__(self, cfg: Any, max_throttle: float | None) -> None:
        self.CONTROLLER_TYPE = str(_setting(cfg, "CONTROLLER_TYPE", "ps4"))
        self.JOYSTICK_DEVICE_FILE = str(_setting(cfg, "JOYSTICK_DEVICE_FILE", "/dev/input/js0"))
        self.JOYSTICK_MAX_THROTTLE = float(
            _setting(cfg, "JOYSTICK_MAX_THROTTLE", 0.3) if max_throttle is None else max_throttle)
        self.JOYSTICK_STEERING_SCALE = float(_setting(cfg, "JOYSTICK_STEERING_SCALE", 1.0))
        self.JOYSTICK_THROTTLE_DIR = float(_setting(cfg, "JOYSTICK_THROTTLE_DIR", -1.0))
        self.JOYSTICK_DEADZONE = float(_setting(cfg, "JOYSTICK_DEADZONE", 0.01))
        self.AUTO_RECORD_ON_THROTTLE = False


def make_joystick(cfg: Any, max_throttle: float | None = None) -> Any:
    """donkeycar's controller for ``CONTROLLER_TYPE``, opened now: donkeycar's own would
    wait for a missing pad forever in its thread, without a word."""
    jcfg = _JoystickCfg(cfg, max_throttle)
    if jcfg.CONTROLLER_TYPE not in JOYSTICK_TYPES:
        raise ConfigError(f"config: CONTROLLER_TYPE = {jcfg.CONTROLLER_TYPE!r}: choose one of "
                          f"{', '.join(JOYSTICK_TYPES)}")
    import_donkeycar()
    from donkeycar.parts.controller import get_js_controller

    try:
        js = get_js_controller(jcfg)
        opened = js.init_js()
    except Exception as e:
        raise HardwareError(f"joystick {jcfg.CONTROLLER_TYPE} at {jcfg.JOYSTICK_DEVICE_FILE}: "
                            f"{type(e).__name__}: {e}") from e
    if not opened:
        raise HardwareError(f"no joystick at {jcfg.JOYSTICK_DEVICE_FILE}: pair or plug in the "
                            f"{jcfg.CONTROLLER_TYPE} pad (`ls /dev/input/js*`), or set "
                            "L2D_USE_JOYSTICK = False")
    return js


# --- actuators ------------------------------------------------------------------------------
def pwm_settings(cfg: Any) -> dict:
    """``PWM_STEERING_THROTTLE``, complete; also from a legacy ``I2C_SERVO`` config
    (``STEERING_CHANNEL``, ``THROTTLE_CHANNEL``, ``PCA9685_I2C_*``), converted as donkeycar 5
    documents, so an older car's myconfig.py keeps working."""
    kind = _setting(cfg, "DRIVE_TRAIN_TYPE", "PWM_STEERING_THROTTLE")
    if kind == "I2C_SERVO":
        return _from_legacy(cfg)
    if kind != "PWM_STEERING_THROTTLE":
        raise ConfigError(f"config: DRIVE_TRAIN_TYPE = {kind!r}: the l2d template drives a servo "
                          "+ ESC car (PWM_STEERING_THROTTLE, or the legacy I2C_SERVO)")
    dt = getattr(cfg, "PWM_STEERING_THROTTLE", None)
    if not isinstance(dt, dict):
        raise ConfigError("config: PWM_STEERING_THROTTLE must be a dict (see config.py)")
    missing = [k for k in PWM_KEYS if k not in dt]
    if missing:
        raise ConfigError(f"config: PWM_STEERING_THROTTLE lacks {', '.join(missing)}: a dict in "
                          "myconfig.py replaces config.py's whole dict, so copy all of it")
    return dict(dt)


def _from_legacy(cfg: Any) -> dict:
    need = ("STEERING_CHANNEL", "THROTTLE_CHANNEL", "STEERING_LEFT_PWM", "STEERING_RIGHT_PWM",
            "THROTTLE_FORWARD_PWM", "THROTTLE_STOPPED_PWM", "THROTTLE_REVERSE_PWM")
    missing = [k for k in need if getattr(cfg, k, None) is None]
    if missing:
        raise ConfigError(f"config: DRIVE_TRAIN_TYPE = 'I2C_SERVO' needs {', '.join(missing)}")
    bus = _setting(cfg, "PCA9685_I2C_BUSNUM", 1)
    addr = int(_setting(cfg, "PCA9685_I2C_ADDR", 0x40))
    pin = f"PCA9685.{bus}:{addr:02x}."
    return {"PWM_STEERING_PIN": pin + str(cfg.STEERING_CHANNEL), "PWM_STEERING_SCALE": 1.0,
            "PWM_STEERING_INVERTED": False,
            "PWM_THROTTLE_PIN": pin + str(cfg.THROTTLE_CHANNEL), "PWM_THROTTLE_SCALE": 1.0,
            "PWM_THROTTLE_INVERTED": False,
            **{k: getattr(cfg, k) for k in need[2:]}}


def make_actuators(cfg: Any) -> list[tuple[Any, list[str], bool]]:
    """Servo and ESC through a PCA9685: donkeycar's PWMSteering / PWMThrottle. The throttle
    comes first, so a stop reaches the motor before anything else (``vehicle.SafeVehicle``)."""
    dt = pwm_settings(cfg)
    import_donkeycar()
    from donkeycar.parts import pins
    from donkeycar.parts.actuator import PulseController, PWMSteering, PWMThrottle

    try:
        throttle_pin = pins.pwm_pin_by_id(dt["PWM_THROTTLE_PIN"])
        steering_pin = pins.pwm_pin_by_id(dt["PWM_STEERING_PIN"])
    except ValueError as e:
        raise ConfigError(f"config: PWM_STEERING_THROTTLE pins: {e} (expected e.g. "
                          "'PCA9685.1:40.0': bus 1, address 0x40, channel 0)") from e
    except Exception as e:
        raise HardwareError(f"actuators: cannot reach the PCA9685 servo driver ({type(e).__name__}"
                            f": {e}): enable I2C (sudo raspi-config), check the wiring and "
                            "`i2cdetect -y 1` shows 40, or drive the sim with --sim") from e
    try:
        throttle = PWMThrottle(
            controller=PulseController(pwm_pin=throttle_pin, pwm_scale=dt["PWM_THROTTLE_SCALE"],
                                       pwm_inverted=dt["PWM_THROTTLE_INVERTED"]),
            max_pulse=dt["THROTTLE_FORWARD_PWM"], zero_pulse=dt["THROTTLE_STOPPED_PWM"],
            min_pulse=dt["THROTTLE_REVERSE_PWM"])
        steering = PWMSteering(
            controller=PulseController(pwm_pin=steering_pin, pwm_scale=dt["PWM_STEERING_SCALE"],
                                       pwm_inverted=dt["PWM_STEERING_INVERTED"]),
            left_pulse=dt["STEERING_LEFT_PWM"], right_pulse=dt["STEERING_RIGHT_PWM"])
    except Exception as e:
        raise HardwareError(f"actuators: the PCA9685 did not answer ({type(e).__name__}: {e}): "
                            "check its power and I2C wiring") from e
    return [(throttle, [ch.THROTTLE], True), (steering, [ch.ANGLE], True)]
