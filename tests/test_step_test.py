"""`donkey-l2d step-test` on the fake vendor libraries (tests/fakehw): donkeycar's own PCA9685
parts and our T265 part, the fake car's speed following the ESC pulse; and its analysis on
made-up steps."""

import io
import re

import pytest
from test_check_hardware import make_car

from donkey_l2d import step_test
from donkey_l2d.cli import main
from donkey_l2d.config import L2DSettings
from donkey_l2d.step_test import Step

NEUTRAL, CENTRE = 370, 375  # the template's THROTTLE_STOPPED_PWM and the steering centre
ROW = re.compile(r"^\s+(\d\.\d\d)\s+(\d+\.\d\d)\s")


def step_cmd(car, *args):
    return main(["step-test", "--car", str(car), "--seconds", "0.5", *args])


def throttle_pulses(fake_hw) -> list[int]:
    return [e["pulse"] for e in fake_hw.events if e["kind"] == "pulse" and e["channel"] == 0]


def our_lines(err: str) -> list[str]:
    """The command's own lines (a piped "n" echoes no newline after the question)."""
    return re.findall(r"donkey-l2d step-test: .*", err)


def test_steps_find_the_deadband_and_end_at_neutral(fake_hw, tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("FAKEHW_ESC_DEADBAND", "0.12")  # the fake car rolls above 0.12
    car, _ = make_car(tmp_path)
    plot = tmp_path / "steps.png"
    assert step_cmd(car, "--throttles", "0.10,0.20,0.30", "--yes", "--plot", str(plot)) == 0
    captured = capsys.readouterr()
    out = captured.out.splitlines()
    assert "about 2.5 m of clear straight floor" in captured.err
    rows = [(float(m[1]), float(m[2])) for m in map(ROW.match, out) if m]
    assert [t for t, _ in rows] == [0.10, 0.20, 0.30]
    speeds = [v for _, v in rows]
    assert speeds[0] < step_test.MOVING_SPEED < speeds[1] < speeds[2]
    assert "PD_START_THROTTLE = 0.20" in out  # the first tested throttle above the deadband
    assert any(line.startswith("PD_START_THROTTLE: 0.20 suggested") for line in out)
    # 0.43 m/s at 0.30 (0.5 s steps catch ~70 % of the fake's speed): 0.5 m/s is out of range
    task1 = next(line for line in out if line.startswith("Task 1 (steer) set-point 0.5 m/s"))
    nxt = float(re.search(r"test (\d\.\d\d) next", task1)[1])
    assert "not reached in the tested range" in task1 and 0.30 < nxt <= 0.40
    assert any(line.startswith("Task 3 (speed) top set-point 1.6 m/s: not reached")
               for line in out)
    assert plot.stat().st_size > 10_000 and out[-1] == f"plot: {plot}"
    # after donkeycar's arming pulses: each step, then neutral, and neutral last
    assert throttle_pulses(fake_hw)[-6:] == [383, NEUTRAL, 396, NEUTRAL, 409, NEUTRAL]
    assert fake_hw.pulses[0] == NEUTRAL and fake_hw.pulses[1] == CENTRE


def test_without_a_yes_nothing_moves(fake_hw, tmp_path, monkeypatch, capsys):
    car, _ = make_car(tmp_path)
    monkeypatch.setattr("sys.stdin", io.StringIO("n\n"))
    assert step_cmd(car, "--throttles", "0.2") == 1
    err = capsys.readouterr().err
    assert "wheels ON the floor" in err and "m of clear straight floor ahead" in err
    assert "Start? [y/N]" in err
    assert our_lines(err) == ["donkey-l2d step-test: not confirmed (answer y, or pass --yes): "
                              "nothing moved"]
    assert not throttle_pulses(fake_hw)  # the ESC is not even armed before the answer


def test_throttles_above_the_cap_are_allowed_with_one_warning(fake_hw, tmp_path, monkeypatch,
                                                              capsys):
    car, _ = make_car(tmp_path, PD_MAX_THROTTLE=0.35)
    monkeypatch.setattr("sys.stdin", io.StringIO(""))
    assert step_cmd(car, "--throttles", "0.30,0.40,0.50") == 1
    warnings = [line for line in capsys.readouterr().err.splitlines()
                if line.startswith("warning:")]
    assert warnings == ["warning: throttle 0.40, 0.50 above PD_MAX_THROTTLE 0.35: faster than "
                        "the PD will ever drive; testing above the cap is how to size it"]


def test_no_t265_fails_in_one_line_before_the_esc_is_touched(fake_hw, tmp_path, monkeypatch,
                                                              capsys):
    monkeypatch.setenv("FAKEHW_NO_T265", "1")
    car, _ = make_car(tmp_path, T265_DISCOVER_S=0)
    assert step_cmd(car, "--yes") == 1
    [line] = our_lines(capsys.readouterr().err)
    assert line.startswith("donkey-l2d step-test: odometry: no T265 found after 0 s")
    assert all(p == NEUTRAL for p in throttle_pulses(fake_hw))  # odometry first: none at all


def test_tracking_lost_mid_test_stops_at_neutral(fake_hw, tmp_path, monkeypatch, capsys):
    # arming takes 1 s, the first step starts at ~1.4 s: the pose stream stops during it
    monkeypatch.setenv("FAKEHW_T265_STALL_AFTER_S", "2.2")
    car, _ = make_car(tmp_path)
    assert step_cmd(car, "--throttles", "0.30,0.40,0.50", "--yes") == 1
    captured = capsys.readouterr()
    [line] = our_lines(captured.err)
    assert "no speed from the T265 for 3 readings in a row" in line and "lost tracking" in line
    assert line.endswith("the throttle is at neutral")
    assert captured.out == ""  # no table from a broken test
    pulses = throttle_pulses(fake_hw)
    assert max(pulses[3:]) > NEUTRAL and pulses[-1] == NEUTRAL == fake_hw.pulses[0]


def test_ctrl_c_mid_step_ends_at_neutral(fake_hw, tmp_path, monkeypatch, capsys):
    read = step_test.OdometryLoop.read
    calls = []

    def interrupted(self, throttle):
        calls.append(throttle)
        if sum(1 for t in calls if t > 0) == 4:
            raise KeyboardInterrupt
        return read(self, throttle)

    monkeypatch.setattr(step_test.OdometryLoop, "read", interrupted)
    car, _ = make_car(tmp_path)
    assert step_cmd(car, "--throttles", "0.30", "--yes") == 1
    assert our_lines(capsys.readouterr().err) == [
        "donkey-l2d step-test: interrupted (Ctrl-C); the throttle is at neutral"]
    pulses = throttle_pulses(fake_hw)
    assert pulses[-2:] == [409, NEUTRAL] and fake_hw.pulses[0] == NEUTRAL


@pytest.mark.parametrize("args, match", [
    (["--throttles", "0,0.2"], "--throttles '0,0.2': 0 is outside (0, 1]"),
    (["--throttles", "0.2,1.5"], "--throttles '0.2,1.5': 1.5 is outside (0, 1]"),
    (["--throttles", "fast"], "--throttles 'fast': expected comma-separated numbers"),
    (["--throttles", "0.2,nan"], "--throttles '0.2,nan': expected comma-separated numbers"),
    (["--throttles", ","], "--throttles ',': expected comma-separated numbers"),
    (["--seconds", "0"], "--seconds 0: must be in [0.2, 10]"),
    (["--plot", "/nonexistent/steps.png"], "--plot /nonexistent/steps.png: no folder"),
])
def test_bad_options_exit_2_in_one_line(fake_hw, tmp_path, capsys, args, match):
    car, _ = make_car(tmp_path)
    assert main(["step-test", "--car", str(car), "--yes", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("donkey-l2d step-test: ") and match in err
    assert len(err.splitlines()) == 1
    assert not throttle_pulses(fake_hw)


def test_a_folder_that_is_not_a_car_exits_2(tmp_path, capsys):
    assert main(["step-test", "--car", str(tmp_path), "--yes"]) == 2
    assert capsys.readouterr().err.strip().endswith("`donkey createcar --template l2d`?")


# --- the analysis, on made-up steps ---------------------------------------------------------
def flat(throttle: float, speed: float, seconds: float = 1.0) -> Step:
    return Step(throttle, seconds, [(k / 20, speed) for k in range(int(seconds * 20))])


def test_a_first_order_step_reads_its_steady_speed_and_time_constant():
    import math

    s = Step(0.3, 1.5)
    for k in range(30):
        s.add(k / 20, 1.0 - math.exp(-(k / 20) / 0.3))
    s.add(1.5, float("nan"))  # a lost reading is not a sample
    assert 0.95 < s.steady < 0.97 and s.t63 == pytest.approx(0.30)
    assert s.moved and not s.accelerating and len(s.samples) == 30
    short = Step(0.3, 0.5, [(t, v) for t, v in s.samples if t < 0.5])
    assert short.accelerating and short.steady < 0.8
    assert flat(0.1, 0.01).t63 is None and not flat(0.1, 0.01).moved


def test_the_start_throttle_rule():
    steps = [flat(0.10, 0.0), flat(0.15, 0.08), flat(0.20, 0.3)]
    assert step_test.suggest_start(steps, 0.15)[0] == 0.15
    start, why = step_test.suggest_start([flat(0.10, 0.0), flat(0.15, 0.4)], 0.15)
    assert start == 0.15 and "--throttles 0.11,0.12,0.13,0.14 finds the roll point" in why
    start, why = step_test.suggest_start([flat(0.10, 0.2)], 0.15)
    assert start == 0.10 and "test lower throttles" in why
    assert step_test.suggest_start([flat(0.10, 0.0)], 0.15)[0] is None


def test_the_cap_verdicts_and_what_to_test_next():
    steps = [flat(0.15, 0.1), flat(0.20, 0.5), flat(0.30, 1.0), flat(0.40, 1.8)]
    assert step_test.throttle_for(steps, 0.5) == pytest.approx(0.20)
    assert step_test.throttle_for(steps, 1.6) == pytest.approx(0.375)
    assert step_test.throttle_for(steps, 0.05) == 0.15  # the lowest tested: an upper bound
    assert step_test.throttle_for(steps, 2.0) is None
    verdict = step_test.cap_verdict
    assert verdict(steps, "T1", 0.5, 0.35).endswith("reaches it (0.15 to spare)")
    assert verdict(steps, "T3", 1.6, 0.35).endswith("does NOT reach it: raise it to 0.43")
    assert "only 0.03 to spare" in verdict(steps, "T3", 1.6, 0.40)
    slow = [flat(0.10, 0.0), flat(0.20, 0.2), flat(0.30, 0.4)]
    assert step_test.extrapolate(slow, 1.6) == pytest.approx(0.90)
    assert step_test.next_throttle(slow, 1.6) == pytest.approx(0.40)  # in steps of <= 0.10
    assert step_test.next_throttle(slow, 0.5) == pytest.approx(0.35)
    assert step_test.next_throttle([flat(0.1, 0.0), flat(0.2, 0.0)], 0.5) == pytest.approx(0.25)
    flat_top = [flat(0.1, 0.18), flat(0.3, 0.185)]  # barely rising: no leap to full throttle
    assert step_test.next_throttle(flat_top, 1.6) == pytest.approx(0.40)
    assert verdict(slow, "T3", 1.6, 0.35).endswith(
        "(top 0.40 m/s at 0.30; a line through the last two steps reaches it at about 0.90): "
        "test 0.40 next")
    assert "even at full throttle" in verdict([flat(1.0, 1.2)], "T3", 1.6, 0.35)


def test_the_myconfig_lines_size_the_cap_for_the_car_s_task():
    steps = [flat(0.15, 0.1), flat(0.20, 0.5), flat(0.30, 1.0), flat(0.40, 1.8)]
    lines = step_test.myconfig_lines(steps, L2DSettings(), 0.15)
    assert lines == ["PD_START_THROTTLE = 0.15", "PD_MAX_THROTTLE = 0.25  # L2D_TASK 'steer': "
                     "0.5 m/s needs about 0.20, + 0.05 headroom"]
    lines = step_test.myconfig_lines(steps[:2], L2DSettings(L2D_TASK="speed"), 0.15)
    assert lines[1].startswith("# PD_MAX_THROTTLE: keep 0.35 until a step test reaches 1.6")


def test_the_distance_asked_for_grows_with_the_steps():
    assert step_test.estimated_metres([0.10, 0.20, 0.30], 0.5) == 2.5
    assert step_test.estimated_metres([0.10, 0.15, 0.20, 0.25, 0.30], 1.5) == 7.0
    assert step_test.estimated_metres([1.0], 1.5) > 5
