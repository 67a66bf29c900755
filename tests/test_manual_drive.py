"""`manage.py drive --manual`: a person drives from the web page (or a joystick), the tub it
records, and `donkey-l2d calibrate-detector --car` on that tub with the car's strip."""

import json
import math
import signal
import subprocess
import sys
import threading
import time

import pytest
from fakejs import JS_AXIS, JS_BUTTON, js_event
from webclient import connect, free_port, send

from donkey_l2d import channels as ch
from donkey_l2d._donkeycar import import_donkeycar, load_car_config
from donkey_l2d.carfolder import create_car
from donkey_l2d.cli import main
from donkey_l2d.manual_drive import TakeOver, ThrottleCap, drive_manual, main_manual
from donkey_l2d.parts.safety import SafetyGate

import_donkeycar()
from donkeycar.parts.tub_v2 import Tub  # noqa: E402

CAP = 0.35  # the template's PD_MAX_THROTTLE


def _car(tmp_path, **settings):
    car = create_car(tmp_path / "car", quiet=True)
    (car / "myconfig.py").write_text("".join(f"{k} = {v!r}\n" for k, v in settings.items()))
    return car, load_car_config(str(car))


def _records(tub):
    t = Tub(str(tub), read_only=True)
    try:
        return list(t)
    finally:
        t.close()


class _Browser(threading.Thread):
    """The web page: sends ``commands`` to /wsDrive, each once the car has recorded
    ``after`` records (the page's record counter), then stops the drive."""

    def __init__(self, port, commands, stop: threading.Event, until=30, wait=None):
        super().__init__(daemon=True)
        self.port, self.commands, self.stop, self.until = port, commands, stop, until
        self.wait = wait or (lambda: None)  #: called after each command
        self.error = None

    def run(self):
        try:
            with connect(self.port, "/wsDrive") as ws:
                for command in self.commands:
                    send(ws, **command)
                    self.wait()
                self._records_reach(ws, self.until)
                send(ws, recording=False)
        except Exception as e:  # reported by the test
            self.error = e
        finally:
            self.stop.set()

    @staticmethod
    def _records_reach(ws, n):
        while True:
            msg = json.loads(ws.recv(timeout=20))
            if msg.get("num_records", 0) >= n:
                return


# --- the parts -------------------------------------------------------------------------------
def test_whichever_controller_moved_last_drives():
    take = TakeOver()
    assert take.run(0.1, 0.2, None, None) == (0.1, 0.2, "user")  # no joystick
    take = TakeOver()
    assert take.run(0.0, 0.0, 0.0, 0.0)[:2] == (0.0, 0.0)
    assert take.run(0.3, 0.2, 0.0, 0.0)[:2] == (0.3, 0.2)  # the web page moved
    assert take.run(0.3, 0.2, -0.5, 0.1)[:2] == (-0.5, 0.1)  # the pad moved: it drives
    assert take.run(0.3, 0.2, -0.5, 0.1)[:2] == (-0.5, 0.1)  # and holds while nothing moves
    assert take.run(0.0, 0.0, -0.5, 0.1)[:2] == (0.0, 0.0)  # the web page again


@pytest.mark.parametrize("throttle, out", [(0.9, (0.5, CAP)), (0.2, (0.5, 0.2)),
                                           (-0.2, (0.5, -0.2)), (-0.9, (0.5, -CAP)),
                                           (None, (0.5, 0.0)), (math.nan, (0.0, 0.0)),
                                           (math.inf, (0.0, 0.0)), ("fast", (0.0, 0.0))])
def test_a_person_gets_the_rl_cars_throttle_cap(throttle, out):
    assert ThrottleCap(SafetyGate(CAP)).run(0.5, throttle) == (*out, *out)


# --- in the sim ------------------------------------------------------------------------------
def test_manual_drive_in_the_sim_records_a_tub_for_calibrate_detector(tmp_path, monkeypatch,
                                                                      capsys):
    from donkey_l2d.bench import calibrate_detector as calibration
    from donkey_l2d.sim.devices import SimActuator

    port = free_port()
    car, cfg = _car(tmp_path, SIM=True, WEB_CONTROL_PORT=port, DRIVE_LOOP_HZ=100,
                    DETECTOR_ROWS=10, DETECTOR_DARK_LEVEL=60)
    throttles = []
    step = SimActuator.run
    monkeypatch.setattr(SimActuator, "run",
                        lambda self, a, t: (throttles.append(t), step(self, a, t))[1])
    stop = threading.Event()
    browser = _Browser(port, [{"angle": 0.2, "throttle": 0.9, "recording": True}], stop)
    browser.start()
    result = drive_manual(cfg, car_path=car, max_loops=3000, stop_event=stop)
    browser.join(5)
    assert browser.error is None, browser.error
    assert "manual drive (sim Track 1)" in capsys.readouterr().out

    assert result.tub.parent == car / "data" and result.tub.name.startswith("manual-")
    records = _records(result.tub)
    assert len(records) == result.records >= 30
    assert all(r["user/throttle"] == CAP and r["user/angle"] == 0.2 and r["user/mode"] == "user"
               for r in records)
    assert all(0.0 <= r[ch.DARK_FRACTION] <= 1.0 for r in records)
    assert records[-1][ch.SPEED] > 0.2  # the sim car drove
    assert (result.tub / "images" / records[0][ch.CAM_IMAGE]).is_file()
    assert max(throttles) == CAP  # what reached the actuator

    strips = []
    real = calibration.calibrate_detector
    monkeypatch.setattr(calibration, "calibrate_detector",
                        lambda *a, **kw: (strips.append(kw), real(*a, **kw))[1])
    # this drive leaves the track (full cap, no steering): calibration sees the off-track
    # frames and suggests no threshold (test_disengagement has the on-track case)
    monkeypatch.chdir(tmp_path)  # not a car folder: the detector's defaults
    assert main(["calibrate-detector", str(result.tub)]) == 1
    assert "the detector's defaults" in capsys.readouterr().out
    assert main(["calibrate-detector", str(result.tub), "--car", str(car)]) == 1
    out = capsys.readouterr().out
    assert f"{len(records)} frames" in out and "the bottom 10 rows" in out
    assert "no threshold to suggest" in out
    monkeypatch.chdir(car)  # a car folder: its settings without --car
    assert main(["calibrate-detector", str(result.tub), "--dark-level", "80"]) == 1
    assert [(s["roi"], s["dark_level"]) for s in strips] == [((20, 20), 70), ((10, 20), 60),
                                                              ((10, 20), 80)]


def test_the_joystick_drives_and_toggles_recording(tmp_path, joystick_device):
    joystick_device.write_bytes(js_event(16384, JS_AXIS, 0)  # left stick half right
                                + js_event(-32767, JS_AXIS, 4)  # right stick full forward
                                + js_event(1, JS_BUTTON, 1))  # circle: start recording
    car, cfg = _car(tmp_path, SIM=True, WEB_CONTROL_PORT=free_port(), DRIVE_LOOP_HZ=100,
                    L2D_USE_JOYSTICK=True, JOYSTICK_DEVICE_FILE=str(joystick_device))
    result = drive_manual(cfg, car_path=car, max_loops=40, quiet=True)
    records = _records(result.tub)
    assert len(records) >= 20
    # JOYSTICK_MAX_THROTTLE (0.3) scales the stick, under the cap
    assert all(r["user/angle"] == pytest.approx(0.5, abs=1e-3)
               and r["user/throttle"] == pytest.approx(0.3) for r in records)


def test_a_session_without_recording_leaves_no_tub(tmp_path):
    car, cfg = _car(tmp_path, SIM=True, WEB_CONTROL_PORT=free_port(), DRIVE_LOOP_HZ=200)
    result = drive_manual(cfg, car_path=car, max_loops=5, quiet=True)
    assert result.tub is None and result.loops == 5
    assert not list((car / "data").glob("manual-*"))


def test_rl_options_are_refused_in_manual_mode(tmp_path, capsys):
    car, cfg = _car(tmp_path, SIM=True)
    assert main_manual(cfg, {"--manual": True, "--model": "expert", "--episodes": "2"}) == 2
    assert capsys.readouterr().err == ("drive: error: --manual drives by hand: --episodes and "
                                       "--model have no meaning there; drop them\n")
    res = subprocess.run([sys.executable, "manage.py", "drive", "--manual", "--episodes=1"],
                         cwd=car, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2
    assert res.stderr.strip().splitlines() == [
        "drive: error: --manual drives by hand: --episodes has no meaning there; drop it"]


def test_a_taken_web_port_is_one_line(tmp_path):
    import socket

    from donkey_l2d.hardware import HardwareError

    with socket.socket() as taken:
        taken.bind(("", 0))
        taken.listen()
        car, cfg = _car(tmp_path, SIM=True, WEB_CONTROL_PORT=taken.getsockname()[1])
        with pytest.raises(HardwareError, match="port .* is taken.*WEB_CONTROL_PORT"):
            drive_manual(cfg, car_path=car, max_loops=5, quiet=True)


# --- on the real-car parts (fake vendor libraries) ---------------------------------------------
def test_the_esc_follows_the_web_throttle_capped(fake_hw, tmp_path):
    port = free_port()
    car, cfg = _car(tmp_path, WEB_CONTROL_PORT=port)  # PICAM, T265, PCA9685: the template's

    def esc(pulse):
        """Wait until the ESC channel (0) holds ``pulse``."""
        def wait():
            deadline = time.monotonic() + 10
            while fake_hw.pulses.get(0) != pulse and time.monotonic() < deadline:
                time.sleep(0.01)
        return wait

    stop = threading.Event()
    pulses = iter([396, 415])  # 370 + 0.2 * (500 - 370); the cap: 370 + 0.35 * 130
    browser = _Browser(port, [{"throttle": 0.2, "angle": 0.0, "recording": True},
                              {"throttle": 1.0}], stop, until=10,
                       wait=lambda: esc(next(pulses))())
    browser.start()
    result = drive_manual(cfg, car_path=car, max_loops=1200, quiet=True, stop_event=stop)
    browser.join(5)
    assert browser.error is None, browser.error

    esc_pulses = [e["pulse"] for e in fake_hw.events if e["kind"] == "pulse" and
                  e["channel"] == 0]
    driving = esc_pulses[esc_pulses.index(396):]  # after donkeycar's ESC start-up sequence
    assert 415 in driving and max(driving) == 415
    assert esc_pulses[-1] == 370  # neutral at the stop
    records = _records(result.tub)
    assert {r["user/throttle"] for r in records} <= {0.2, CAP} and records[-1]["user/throttle"] \
        == CAP
    assert records[-1][ch.SPEED] > 0  # the fake T265 moves with the ESC pulse


def test_sigterm_twice_as_gnu_timeout_sends_it_ends_manual_drive_with_a_whole_tub(tmp_path):
    """The one signal rule of every drive loop (safe_stop.stop_on_signals) in manual drive:
    the first SIGTERM stops the car, the second (timeout's, to the process group) does not
    break off the shutdown that closes the tub."""
    port = free_port()
    car, _cfg = _car(tmp_path, SIM=True, WEB_CONTROL_PORT=port, DRIVE_LOOP_HZ=100)
    proc = subprocess.Popen([sys.executable, "manage.py", "drive", "--manual"], cwd=car,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ws = connect(port, "/wsDrive", timeout=90, proc=proc)
        with ws:
            send(ws, angle=0.1, throttle=0.2, recording=True)
            _Browser._records_reach(ws, 20)
        proc.send_signal(signal.SIGTERM)
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert proc.returncode == 0 and "Traceback" not in err, err
    (tub,) = (car / "data").glob("manual-*")
    records = _records(tub)
    assert len(records) >= 20 and f"manual drive: {len(records)} records in" in out
    assert all((tub / "images" / r[ch.CAM_IMAGE]).is_file() for r in records)
