"""Steering and ESC calibration as the README tells it: donkeycar's own calibrate.py, which
`donkey createcar` copies into every car, run in an l2d car on the fake PCA9685, driven
through the calibration page's websocket."""

import json
import subprocess
import sys
import time

from webclient import connect, free_port, send

from donkey_l2d.carfolder import create_car


def _pulses(log):
    """(channel, pulse) in the order the fake PCA9685 got them."""
    if not log.exists():
        return []
    events = (json.loads(line) for line in log.read_text().splitlines())
    return [(e["channel"], e["pulse"]) for e in events if e["kind"] == "pulse"]


def _wait_for(log, wanted, timeout=5.0):
    deadline = time.monotonic() + timeout
    while wanted not in _pulses(log) and time.monotonic() < deadline:
        time.sleep(0.02)
    return wanted in _pulses(log)


def test_donkeycars_calibrate_py_moves_servo_and_esc_of_an_l2d_car(fake_hw, tmp_path):
    car = create_car(tmp_path / "car", quiet=True)
    port = free_port()
    (car / "myconfig.py").write_text(f"MAX_LOOPS = 60\nWEB_CONTROL_PORT = {port}\n")
    log = tmp_path / "fakehw.jsonl"
    proc = subprocess.Popen([sys.executable, "calibrate.py", "drive"], cwd=car,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        with connect(port, "/wsCalibrate", proc=proc) as ws:
            # the page's pulse fields: donkeycar applies them to the drive train it was given
            send(ws, config={"THROTTLE_FORWARD_PWM": 450, "STEERING_LEFT_PWM": 480})
            send(ws, throttle=1.0, angle=-1.0)
            assert _wait_for(log, (0, 450)), _pulses(log)
            assert _wait_for(log, (1, 480)), _pulses(log)
            send(ws, throttle=0.0, angle=0.0)
        out, err = proc.communicate(timeout=30)  # MAX_LOOPS ends it: 3 s at DRIVE_LOOP_HZ
    finally:
        proc.kill()
    assert proc.returncode == 0, err
    assert "/calibrate to calibrate" in out
    assert "Traceback" not in err
    throttle = [p for c, p in _pulses(log) if c == 0]
    assert throttle[-1] == 370  # the ESC is left at neutral
