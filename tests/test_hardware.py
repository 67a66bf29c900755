"""The real-car path on donkeycar 5.3.0's own part classes, with only the vendor libraries
faked (tests/fakehw: picamera2, the I2C bus, pyrealsense2; cv2.VideoCapture and the joystick
device here), so a changed donkeycar signature breaks a test here and not on a user's car."""

import types

import cv2
import numpy as np
import pytest

from donkey_l2d import hardware
from donkey_l2d.config import ConfigError, L2DSettings
from donkey_l2d.hardware import HardwareError


def car_cfg(**overrides):
    """The l2d template's config.py as a car has it, with ``overrides``."""
    import runpy
    from pathlib import Path

    template = Path(__file__).resolve().parents[1] / "templates" / "cfg_l2d.py"
    values = {k: v for k, v in runpy.run_path(str(template)).items() if k.isupper()}
    values.update(overrides)
    return types.SimpleNamespace(**values)


RED = (200, 20, 10)


def red_png(tmp_path):
    from PIL import Image

    path = tmp_path / "red.png"
    Image.new("RGB", (640, 480), RED).save(path)
    return str(path)


# --- camera ---------------------------------------------------------------------------------
def test_picam_builds_donkeycars_picamera_with_rgb_frames(fake_hw, tmp_path, monkeypatch):
    monkeypatch.setenv("FAKEHW_IMAGE", red_png(tmp_path))
    parts = hardware.make_camera(car_cfg(CAMERA_TYPE="PICAM"))
    from donkeycar.parts.camera import PiCamera

    assert len(parts) == 1 and isinstance(parts[0][0], PiCamera) and parts[0][3] is True
    frame = parts[0][0].run()
    assert frame.shape == (120, 160, 3) and tuple(frame[60, 80]) == RED
    parts[0][0].shutdown()


class FakeCapture:
    """cv2.VideoCapture of a camera showing a red scene: frames come BGR, as OpenCV's do."""

    opened: list = []

    def __init__(self, source, api=None):
        import re

        self.source = source
        FakeCapture.opened.append(source)
        out = re.search(r"width=\(int\)(\d+), height=\(int\)(\d+)", str(source))
        self.size = (int(out[1]), int(out[2])) if out else (640, 480)  # gstreamer scales

    def isOpened(self):  # noqa: N802 (OpenCV's name)
        return True

    def set(self, prop, value):
        if prop == cv2.CAP_PROP_FRAME_WIDTH:
            self.size = (int(value), self.size[1])
        elif prop == cv2.CAP_PROP_FRAME_HEIGHT:
            self.size = (self.size[0], int(value))
        return True

    def read(self):
        img = np.zeros((self.size[1], self.size[0], 3), np.uint8)
        img[:] = RED[::-1]  # BGR
        return True, img

    def release(self):
        pass


def test_cvcam_frames_reach_the_parts_as_rgb(monkeypatch):
    monkeypatch.setattr(cv2, "VideoCapture", FakeCapture)
    parts = hardware.make_camera(car_cfg(CAMERA_TYPE="CVCAM"))
    camera, convert = parts[0][0], parts[1][0]
    assert parts[1][1] == parts[1][2] == ["cam/image_array"]
    rgb = convert.run(camera.run_threaded())
    assert rgb.shape == (120, 160, 3) and tuple(rgb[0, 0]) == RED


def test_csic_builds_its_gstreamer_pipeline_and_converts_itself(monkeypatch):
    FakeCapture.opened.clear()
    monkeypatch.setattr(cv2, "VideoCapture", FakeCapture)
    parts = hardware.make_camera(car_cfg(CAMERA_TYPE="CSIC", CAMERA_FRAMERATE=20))
    assert len(parts) == 1 and "nvarguscamerasrc" in FakeCapture.opened[-1]
    assert "framerate=(fraction)20/1" in FakeCapture.opened[-1]
    assert tuple(parts[0][0].run()[0, 0]) == RED


def test_a_missing_camera_is_one_line_about_the_cable(fake_hw, monkeypatch):
    monkeypatch.setenv("FAKEHW_NO_CAMERA", "1")
    with pytest.raises(HardwareError, match=r"camera PICAM did not start \(IndexError.*cable"):
        hardware.make_camera(car_cfg())


def test_picamera2_not_importable_says_how_to_make_the_venv(monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "picamera2", None)  # what a plain venv on Pi OS sees
    with pytest.raises(HardwareError, match="system-site-packages"):
        hardware.make_camera(car_cfg())


@pytest.mark.parametrize("setting, match", [
    ({"IMAGE_DEPTH": 1}, "IMAGE_DEPTH = 1.*colour"),
    ({"IMAGE_W": 320}, "IMAGE_W x IMAGE_H = 320 x 120"),
    ({"CAMERA_TYPE": "LEOPARD"}, "CAMERA_TYPE = 'LEOPARD'"),
])
def test_camera_settings_that_cannot_work_are_config_errors(setting, match):
    with pytest.raises(ConfigError, match=match):
        hardware.make_camera(car_cfg(**setting))


# --- actuators ------------------------------------------------------------------------------
def test_actuators_are_donkeycars_pwm_parts_on_the_pca9685(fake_hw):
    (throttle, t_in, _), (steering, s_in, _) = hardware.make_actuators(car_cfg())
    from donkeycar.parts.actuator import PWMSteering, PWMThrottle

    assert isinstance(throttle, PWMThrottle) and isinstance(steering, PWMSteering)
    assert (t_in, s_in) == (["throttle"], ["angle"])
    assert fake_hw.pulses[0] == 370  # PWMThrottle's ESC calibration ends at neutral
    throttle.run(1.0)
    steering.run(-1.0)
    assert fake_hw.pulses == {0: 500, 1: 460}


def test_a_legacy_i2c_servo_config_is_converted():
    cfg = car_cfg(DRIVE_TRAIN_TYPE="I2C_SERVO", STEERING_CHANNEL=3, THROTTLE_CHANNEL=2,
                  PCA9685_I2C_ADDR=0x41, PCA9685_I2C_BUSNUM=0, STEERING_LEFT_PWM=480,
                  STEERING_RIGHT_PWM=300, THROTTLE_FORWARD_PWM=450, THROTTLE_STOPPED_PWM=380,
                  THROTTLE_REVERSE_PWM=300)
    dt = hardware.pwm_settings(cfg)
    assert dt["PWM_STEERING_PIN"] == "PCA9685.0:41.3" and dt["PWM_THROTTLE_PIN"] == "PCA9685.0:41.2"
    assert dt["STEERING_LEFT_PWM"] == 480 and dt["THROTTLE_STOPPED_PWM"] == 380


def test_a_partial_pwm_dict_names_the_missing_keys():
    cfg = car_cfg(PWM_STEERING_THROTTLE={"PWM_STEERING_PIN": "PCA9685.1:40.1"})
    with pytest.raises(ConfigError, match="lacks PWM_STEERING_SCALE.*copy all of it"):
        hardware.make_actuators(cfg)


def test_no_i2c_bus_is_one_line_about_the_pca9685(fake_hw, monkeypatch):
    monkeypatch.setenv("FAKEHW_NO_I2C", "1")
    with pytest.raises(HardwareError, match="cannot reach the PCA9685.*i2cdetect"):
        hardware.make_actuators(car_cfg())


# --- odometry -------------------------------------------------------------------------------
def test_a_t265_still_booting_is_waited_for(fake_hw, monkeypatch):
    monkeypatch.setenv("FAKEHW_T265_BOOT_S", "1.0")
    with pytest.raises(HardwareError, match="no T265 found after 0 s.*Movidius"):
        hardware.make_real_odometry(car_cfg(), L2DSettings(T265_DISCOVER_S=0))
    [(t265, _, outputs, threaded)] = hardware.make_real_odometry(car_cfg(), L2DSettings())
    assert threaded and outputs[0] == "l2d/speed" and t265.serial == "905312110"
    t265.shutdown()


def test_wheel_odometry_builds_from_the_template_settings():
    s = L2DSettings(L2D_ODOMETRY="wheel")
    (pose, _, _, _), (wheel, inputs, _, _) = hardware.make_real_odometry(
        car_cfg(ENCODER_TYPE="MOCK"), s)
    assert type(pose).__name__ == "BicyclePose" and pose.tachometer is not None
    assert inputs[-1] == "throttle" and wheel.stall_throttle == s.PD_START_THROTTLE


def test_wheel_odometry_settings_are_checked():
    with pytest.raises(ConfigError, match="ENCODER_TYPE = 'optical'"):
        hardware.make_real_odometry(car_cfg(ENCODER_TYPE="optical"),
                                    L2DSettings(L2D_ODOMETRY="wheel"))
    with pytest.raises(ConfigError, match="WHEEL_RADIUS = 0"):
        hardware.make_real_odometry(car_cfg(WHEEL_RADIUS=0), L2DSettings(L2D_ODOMETRY="wheel"))


def test_a_dead_encoder_under_throttle_reads_nan_not_zero():
    from donkey_l2d.parts.odometry import WheelOdometry

    clock = types.SimpleNamespace(t=0.0)
    wheel = WheelOdometry(stall_throttle=0.15, stall_after_s=0.5, clock=lambda: clock.t)
    for _ in range(20):  # 1 s standing with the throttle off: fine, speed 0
        clock.t += 0.05
        assert wheel.run(0.0, 0.0, 0.0, 0.0)[0] == 0.0
    speeds = []
    for _ in range(20):  # 1 s at throttle 0.3, no tick
        clock.t += 0.05
        speeds.append(wheel.run(0.0, 0.0, 0.0, 0.3))
    assert speeds[5][0] == 0.0 and np.isnan(speeds[-1][0]) and speeds[-1][4] == 0
    clock.t += 0.05
    assert np.isnan(wheel.run(0.0, 0.0, 0.0, 0.0)[0])  # latched while the PD backs off
    clock.t += 0.05
    assert wheel.run(0.01, 0.2, 0.0, 0.3)[0] > 0  # ticks again
    wheel.reset_origin()
    assert not wheel.stalled


# --- joystick (the joystick_device fixture: tests/conftest.py) -------------------------------
def test_the_joystick_follows_controller_type(joystick_device):
    js = hardware.make_joystick(car_cfg(CONTROLLER_TYPE="ps4",
                                        JOYSTICK_DEVICE_FILE=str(joystick_device)))
    from donkeycar.parts.controller import PS4JoystickController

    assert isinstance(js, PS4JoystickController) and js.throttle_scale == 0.3
    assert js.js.js_name.startswith("Wireless Controller")
    pressed = []
    js.set_button_down_trigger("cross", lambda: pressed.append("cross"))
    button, state, _, _ = js.js.poll()
    assert (button, state) == ("cross", 1)
    js.button_down_trigger_map[button]()
    assert pressed == ["cross"]


def test_a_missing_joystick_is_an_error_not_a_silent_wait(tmp_path):
    with pytest.raises(HardwareError, match="no joystick at .*js9.*L2D_USE_JOYSTICK"):
        hardware.make_joystick(car_cfg(JOYSTICK_DEVICE_FILE=str(tmp_path / "js9")))
    with pytest.raises(ConfigError, match="CONTROLLER_TYPE = 'gamecube'"):
        hardware.make_joystick(car_cfg(CONTROLLER_TYPE="gamecube"))
