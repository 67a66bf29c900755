"""`python manage.py drive` with SIM = False, end to end on the fake vendor libraries
(tests/fakehw): donkeycar's PiCamera, PCA9685 pins, PWMThrottle/PWMSteering and web
controller, our T265 part; the episode started with the web controller's w1 button.

The safe-stop tests read the fake PCA9685's pulse log: on Ctrl-C, SIGTERM or a policy error
the ESC must get its neutral pulse within one control period (50 ms) of the stop, before any
other part (camera, T265) shuts down."""

import json
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from donkey_l2d._donkeycar import import_donkeycar, load_car_config
from donkey_l2d.agents import register_policy
from donkey_l2d.carfolder import create_car

import_donkeycar()
from donkeycar.parts.tub_v2 import Tub  # noqa: E402

NEUTRAL, THROTTLE_CHANNEL = 370, 0
CONTROL_PERIOD_S = 0.05


def free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def real_car(tmp_path, fake_hw):
    car = create_car(tmp_path / "car", quiet=True)
    port = free_port()
    (car / "myconfig.py").write_text(
        f"SIM = False\nCAMERA_TYPE = 'PICAM'\nL2D_ODOMETRY = 't265'\nWEB_CONTROL_PORT = {port}\n"
        "L2D_MAX_EPISODE_STEPS = 40\nL2D_WARMUP_STEPS = 5\n")
    return car, port


def press(port, button="w1", within_s=60.0):
    """Press a web-controller button as the browser page does (websocket /wsDrive)."""
    from websockets.sync.client import connect

    deadline = time.monotonic() + within_s
    while True:
        try:
            with connect(f"ws://127.0.0.1:{port}/wsDrive", open_timeout=2) as ws:
                ws.send(json.dumps({"buttons": {button: True}}))
                return
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def hw_log(path):
    return [json.loads(line) for line in path.read_text().splitlines()] if path.exists() else []


def throttle_pulses(events):
    return [e for e in events if e["kind"] == "pulse" and e["channel"] == THROTTLE_CHANNEL]


def wait_for_throttle(log_path, proc=None, within_s=60.0):
    """Wait until the car drives (a throttle pulse above neutral after the ESC calibration)."""
    deadline = time.monotonic() + within_s
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise AssertionError(proc.communicate()[1])
        pulses = throttle_pulses(hw_log(log_path))
        started = [e for e in pulses if e["kind"] == "pulse"]
        if len(started) > 3 and started[-1]["pulse"] > NEUTRAL:  # 3: the ESC calibration
            return
        time.sleep(0.02)
    raise AssertionError("the car never drove")


def check_neutral_first(events, t_stop):
    """The first throttle pulse after the stop is neutral, within one control period, and
    comes before the camera and the T265 shut down."""
    after = [e for e in throttle_pulses(events) if e["t"] >= t_stop]
    assert after, "no throttle pulse after the stop"
    assert after[0]["pulse"] == NEUTRAL and after[-1]["pulse"] == NEUTRAL
    assert after[0]["t"] - t_stop <= CONTROL_PERIOD_S, after[0]["t"] - t_stop
    closed = {e["kind"]: e["t"] for e in events if e["kind"] in ("camera_close", "t265_stop")}
    assert set(closed) == {"camera_close", "t265_stop"}
    assert all(after[0]["t"] < t for t in closed.values())


def manage(car, *args):
    return subprocess.Popen([sys.executable, "manage.py", "drive", *args], cwd=car,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def test_manage_py_drive_on_the_real_car_path_records_an_episode(real_car, tmp_path):
    car, port = real_car
    proc = manage(car, "--episodes=1")
    press(port)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 0, err
    assert "episode 1: 40 steps" in out and "Traceback" not in err
    (tub_path,) = sorted((car / "data").glob("episode-*"))
    tub = Tub(str(tub_path), read_only=True)
    records = list(tub)
    tub.close()
    assert len(records) == 40 and records[-1]["l2d/truncated"]
    assert max(r["l2d/speed"] for r in records) > 0.2  # the fake T265 felt the ESC pulses
    events = hw_log(tmp_path / "fakehw.jsonl")
    assert throttle_pulses(events)[-1]["pulse"] == NEUTRAL
    assert {"camera_start", "t265_start", "camera_close", "t265_stop"} <= {
        e["kind"] for e in events}


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_a_signal_stops_the_motor_first(real_car, tmp_path, sig):
    car, port = real_car
    (car / "myconfig.py").write_text((car / "myconfig.py").read_text()
                                     + "L2D_MAX_EPISODE_STEPS = 1000\n")
    proc = manage(car)
    press(port)
    wait_for_throttle(tmp_path / "fakehw.jsonl", proc)
    t_stop = time.monotonic()
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 128 + sig and "Traceback" not in err, err
    check_neutral_first(hw_log(tmp_path / "fakehw.jsonl"), t_stop)


class _FailsWhileDriving:
    """A policy that raises after a second of driving, noting when: a bug in a policy."""

    name, version, failed_at = "fails-while-driving", 0, []

    def __init__(self, context):
        self.steps = 0

    def spec(self):
        return {}

    def initial_state(self):
        return 0

    def act(self, image, speed, steps):
        if steps + 1 > 20:
            _FailsWhileDriving.failed_at.append(time.monotonic())
            raise RuntimeError("policy bug")
        return (0.0, 0.0), steps + 1


@pytest.fixture
def failing_policy():
    """Registered for one test only: other tests compare the registry with a car process's."""
    from donkey_l2d import agents

    register_policy("fails-while-driving", _FailsWhileDriving)
    yield
    agents._REGISTRY.pop("fails-while-driving")


def test_a_policy_error_stops_the_motor_first(real_car, tmp_path, failing_policy):
    from donkey_l2d.vehicle import VehicleError, drive

    car, port = real_car
    cfg = load_car_config(str(car))
    threading.Thread(target=press, args=(port,), daemon=True).start()
    with pytest.raises(VehicleError, match="raised RuntimeError: policy bug on a live frame"):
        drive(cfg, model="fails-while-driving", car_path=car, quiet=True)
    check_neutral_first(hw_log(tmp_path / "fakehw.jsonl"), _FailsWhileDriving.failed_at[-1])


def test_the_car_without_i2c_stops_before_driving(real_car, monkeypatch):
    car, _ = real_car
    monkeypatch.setenv("FAKEHW_NO_I2C", "1")
    proc = manage(car, "--episodes=1")
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and "cannot reach the PCA9685" in err
    ours = [line for line in err.splitlines() if not line.startswith("WARNING:donkeycar")]
    assert "Traceback" not in err and len(ours) == 1, err  # donkeycar warns of no RPi.GPIO
    assert os.path.isdir(car / "data")


def test_a_taken_web_port_stops_the_car_before_driving(real_car):
    car, port = real_car
    with socket.socket() as taken:
        taken.bind(("", port))
        taken.listen()
        proc = manage(car, "--episodes=1")
        _, err = proc.communicate(timeout=60)
    assert proc.returncode == 2 and f"web controller: port {port} is taken" in err, err
    assert "Traceback" not in err
