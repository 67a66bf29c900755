"""`donkey-l2d check-hardware` on the fake vendor libraries (tests/fakehw): donkeycar's own
camera, PCA9685, web controller and joystick parts and our T265 part, as on a real car."""

import io
import json
import socket
import threading

import numpy as np
import pytest
from test_hardware import car_cfg

from donkey_l2d import check_hardware
from donkey_l2d.carfolder import create_car
from donkey_l2d.cli import main
from donkey_l2d.config import L2DSettings


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def make_car(tmp_path, **settings):
    """A car folder from the l2d template, on the real-car path, with ``settings``."""
    car = create_car(tmp_path / "car", quiet=True)
    settings = {"SIM": False, "CAMERA_TYPE": "PICAM", "WEB_CONTROL_PORT": free_port(),
                **settings}
    with open(car / "myconfig.py", "a") as f:
        f.writelines(f"\n{k} = {v!r}" for k, v in settings.items())
    return car, settings["WEB_CONTROL_PORT"]


def check(car, *args):
    return main(["check-hardware", "--car", str(car), "--yes", "--seconds", "1", *args])


class WebPress:
    """Presses a web-controller button through donkeycar's /wsDrive websocket, as its page
    does, as soon as the check's server listens."""

    def __init__(self, port: int, button: str = "w1") -> None:
        self.port, self.button, self.sent = port, button, threading.Event()
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._press, daemon=True)

    def _press(self) -> None:
        from websockets.sync.client import connect

        while not self.stop.is_set():
            try:
                with connect(f"ws://127.0.0.1:{self.port}/wsDrive", open_timeout=1) as ws:
                    ws.send(json.dumps({"buttons": {self.button: True}}))
                self.sent.set()
                return
            except OSError:
                self.stop.wait(0.02)

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(2)


def png(tmp_path, image: np.ndarray) -> str:
    from PIL import Image

    path = tmp_path / "frame.png"
    Image.fromarray(image).save(path)
    return str(path)


def floor(rgb=(150, 120, 90)) -> np.ndarray:
    return np.full((120, 160, 3), rgb, np.uint8)


def lines(capsys) -> list[str]:
    return capsys.readouterr().out.splitlines()


def test_a_healthy_car_passes_every_check(fake_hw, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("FAKEHW_T265_PUSH_SPEED", "0.5")
    monkeypatch.setattr(check_hardware, "PWM_HOLD_S", 0.05)
    monkeypatch.setattr(check_hardware, "CAMERA_GRAB_S", 0.5)
    car, port = make_car(tmp_path)
    with WebPress(port) as press:
        assert check(car) == 0
    out = lines(capsys)
    assert press.sent.is_set()
    assert [line.split(":")[0] for line in out] == [
        "PASS camera", "PASS detector", "PASS odometry", "PASS pwm", "PASS buttons"]
    fps = float(out[0].split(" at ")[1].split()[0])
    assert out[0].startswith("PASS camera: 160x120 RGB at") and fps >= 16
    assert "80% of the strip dark" in out[1]
    top = float(out[2].split("top speed ")[1].split()[0])  # the fake follows a push in 0.3 s
    assert out[2].startswith("PASS odometry: T265: top speed") and 0.4 < top <= 0.5
    assert "confidence >= 3 throughout 1.0 s" in out[2]
    assert "left 460, centre 375, right 290; throttle 389" in out[3] and "neutral 370" in out[3]
    assert "web w1 pressed" in out[4]
    steering = [e["pulse"] for e in fake_hw.events if e.get("channel") == 1]
    throttle = [e["pulse"] for e in fake_hw.events if e.get("channel") == 0]
    assert steering[-4:] == [460, 375, 290, 375]
    assert 389 in throttle and throttle[-1] == 370 == fake_hw.pulses[0]


def test_a_missing_camera_fails_camera_and_detector(fake_hw, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("FAKEHW_NO_CAMERA", "1")
    car, _ = make_car(tmp_path)
    assert check(car, "--only", "camera,detector") == 1
    out = lines(capsys)
    assert [line.split(":")[0] for line in out] == ["FAIL camera", "FAIL detector"]
    assert all("camera PICAM did not start" in line and "cable" in line for line in out)


def test_a_blue_dominated_frame_fails_the_colour_heuristic(fake_hw, tmp_path, monkeypatch,
                                                           capsys):
    monkeypatch.setenv("FAKEHW_IMAGE", png(tmp_path, floor((90, 120, 150))))  # oak as BGR
    car, _ = make_car(tmp_path)
    assert check(car, "--only", "camera") == 1
    [line] = lines(capsys)
    assert line.startswith("FAIL camera: colours look BGR (heuristic: mean blue 150 > red 90")
    assert "BGR2RGB = True" in line


def test_a_start_pose_without_the_dark_strip_fails_the_detector(fake_hw, tmp_path, monkeypatch,
                                                                 capsys):
    monkeypatch.setenv("FAKEHW_IMAGE", png(tmp_path, floor()))
    car, _ = make_car(tmp_path)
    assert check(car, "--only", "detector") == 1
    [line] = lines(capsys)
    assert line.startswith("FAIL detector: 0% of the strip dark at the start pose")
    assert "reads off the track: place the car at the start pose" in line
    assert "donkey-l2d calibrate-detector" in line


def test_a_strip_barely_above_the_threshold_is_not_a_pass():
    image = floor()
    image[-3:, 20:140] = 20  # 3 of the strip's 20 rows dark: 15 %, threshold 10 %
    result = check_hardware.check_detector(image, L2DSettings())
    assert not result.ok and "15% of the strip dark" in result.text
    assert "too close to the threshold" in result.text


def test_no_t265_fails_odometry_in_one_line(fake_hw, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("FAKEHW_NO_T265", "1")
    car, _ = make_car(tmp_path, T265_DISCOVER_S=0)
    assert check(car, "--only", "odometry") == 1
    [line] = lines(capsys)
    assert line.startswith("FAIL odometry: no T265 found after 0 s") and "USB 3" in line


def test_a_car_nobody_pushes_fails_odometry_for_no_speed(fake_hw, tmp_path, capsys):
    car, _ = make_car(tmp_path)
    assert check(car, "--only", "odometry") == 1
    [line] = lines(capsys)
    assert line.startswith("FAIL odometry: no speed above 0.2 m/s seen in 1.0 s (top 0.00")
    assert "confidence 0" not in line


def test_lost_tracking_is_named_with_how_long():
    fine, lost = (0.5, 0.0, 0.0, 1.57, 3), (float("nan"), 0.0, 0.0, 1.57, 0)
    result = check_hardware.judge_odometry([fine] * 15 + [lost] * 5, 5.0, "T265")
    assert not result.ok
    assert result.text.startswith("T265 confidence 0 for 1.2 s of 5.0 s (lost tracking")
    assert check_hardware.judge_odometry([fine] * 20, 5.0, "T265").ok


def test_no_i2c_fails_pwm_in_one_line(fake_hw, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("FAKEHW_NO_I2C", "1")
    car, _ = make_car(tmp_path)
    assert check(car, "--only", "pwm") == 1
    [line] = lines(capsys)
    assert line.startswith("FAIL pwm: actuators: cannot reach the PCA9685") and "i2cdetect" in line


def test_pwm_asks_first_and_a_no_moves_nothing(fake_hw, tmp_path, monkeypatch, capsys):
    car, _ = make_car(tmp_path)
    monkeypatch.setattr("sys.stdin", io.StringIO("n\n"))
    assert main(["check-hardware", "--car", str(car), "--only", "pwm"]) == 1
    captured = capsys.readouterr()
    assert "pwm: are the wheels off the ground? [y/N]" in captured.err
    assert captured.out.startswith("FAIL pwm: skipped: not confirmed")
    assert fake_hw.pulses == {} and not [e for e in fake_hw.events if e["kind"] == "pulse"]


def test_no_button_press_fails_buttons(fake_hw, tmp_path, capsys):
    car, port = make_car(tmp_path)
    assert main(["check-hardware", "--car", str(car), "--only", "buttons", "--seconds",
                 "0.3"]) == 1
    [line] = lines(capsys)
    assert line.startswith("FAIL buttons: no press of web w1 in 0.3 s")
    assert f":{port}/drive" in line


def test_a_busy_web_port_is_named(fake_hw, tmp_path, capsys):
    car, port = make_car(tmp_path)
    with socket.socket() as busy:
        busy.bind(("", port))
        busy.listen()
        assert check(car, "--only", "buttons") == 1
    [line] = lines(capsys)
    assert f"cannot listen on port {port}" in line and "manage.py drive" in line


def test_the_joystick_start_button_is_waited_for_too(joystick_device):
    from donkeycar.parts.web_controller.web import LocalWebController

    from donkey_l2d.hardware import make_joystick

    js = make_joystick(car_cfg(JOYSTICK_DEVICE_FILE=str(joystick_device)), max_throttle=0.0)
    port = free_port()
    with WebPress(port):
        result = check_hardware.check_buttons(LocalWebController(port=port), "w1", 3.0, js,
                                              "cross")
    assert result.ok and "web w1 pressed" in result.text and "joystick cross pressed" in result.text
    js = make_joystick(car_cfg(JOYSTICK_DEVICE_FILE=str(joystick_device)), max_throttle=0.0)
    with WebPress(port):
        result = check_hardware.check_buttons(LocalWebController(port=port), "w1", 0.5, js,
                                              "circle")
    assert not result.ok and "no press of joystick circle in 0.5 s" in result.text


def test_a_folder_that_is_not_a_car_exits_2(tmp_path, capsys):
    assert main(["check-hardware", "--car", str(tmp_path)]) == 2
    assert capsys.readouterr().err.strip().endswith("`donkey createcar --template l2d`?")


@pytest.mark.parametrize("args, setting, match", [
    (["--only", "camera,motor"], {}, "--only 'camera,motor': choose from camera,detector"),
    (["--seconds", "0"], {}, "--seconds 0: must be > 0"),
    ([], {"L2D_ODOMETRY": "gps"}, "L2D_ODOMETRY = 'gps'"),
])
def test_bad_options_and_settings_exit_2_in_one_line(tmp_path, capsys, args, setting, match):
    car, _ = make_car(tmp_path, **setting)
    assert main(["check-hardware", "--car", str(car), *args]) == 2
    err = capsys.readouterr().err.strip()
    assert match in err and len(err.splitlines()) == 1


def test_a_setting_one_check_cannot_use_fails_that_check_and_exits_2(fake_hw, tmp_path, capsys):
    car, _ = make_car(tmp_path, CAMERA_TYPE="LEOPARD")
    assert check(car, "--only", "camera") == 2
    assert lines(capsys) == ["FAIL camera: config: CAMERA_TYPE = 'LEOPARD': the l2d template "
                             "supports PICAM, CSIC, WEBCAM, CVCAM, MOCK"]


class _SilentCamera:
    """A camera part whose thread runs but hands over no frame (a reset frame, a failed
    colour conversion): the lowest layer, below donkeycar's own part classes."""

    def update(self):
        pass

    def run_threaded(self):
        return None

    def shutdown(self):
        pass


def test_a_camera_that_hands_over_no_frame_is_blamed_not_the_detector_settings(monkeypatch):
    monkeypatch.setattr(check_hardware, "DETECTOR_GRAB_S", 0.05)
    [result] = check_hardware.camera_results(object(), L2DSettings(), ["detector"],
                                             lambda cfg: [(_SilentCamera(),)])
    assert not result.ok and not result.config_error
    assert result.text == "the camera handed over no frame to check"
