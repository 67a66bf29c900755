"""The camera-only disengagement detector: synthetic frames, a donkeycar Vehicle with the sim,
the sim's ground truth, and the calibration tool on a real donkeycar Tub."""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from donkey_l2d import channels as ch
from donkey_l2d._donkeycar import import_donkeycar, new_vehicle
from donkey_l2d.agents.simple import ExpertPolicy
from donkey_l2d.bench.calibrate_detector import calibrate_detector, suggest_min_dark_fraction
from donkey_l2d.bench.detector import bench_detector
from donkey_l2d.parts.disengagement import DisengagementDetector, dark_fraction
from donkey_l2d.parts.pilot import PilotPart
from donkey_l2d.parts.speed_controller import PDSpeedController
from donkey_l2d.sim.devices import SimActuator, SimCamera, SimOdometry, SimTruth
from donkey_l2d.sim.expert import ExpertDriver
from donkey_l2d.sim.world import SimConfig, SimWorld
from donkey_l2d.tasks import get_task

DARK, LIGHT = 30, 180


def frame(roi_value: int, rest: int = LIGHT) -> np.ndarray:
    """A 120x160 RGB frame whose default ROI (rows 100-119, columns 20-139) is ``roi_value``."""
    img = np.full((120, 160, 3), rest, np.uint8)
    img[100:, 20:140] = roi_value
    return img


# --- dark_fraction ---------------------------------------------------------------------------
def test_dark_fraction_counts_pixels_dark_in_all_three_channels():
    img = frame(DARK)
    assert dark_fraction(img) == 1.0
    assert dark_fraction(frame(LIGHT, rest=DARK)) == 0.0  # dark outside the ROI is ignored
    img[100:110, 20:140, 1] = 70  # green at the level: not dark (strictly below 70 is)
    assert dark_fraction(img) == pytest.approx(0.5)
    img[100:110, 20:140, 1] = 69
    assert dark_fraction(img) == 1.0
    assert dark_fraction(img, dark_level=30) == 0.0  # 30 is not < 30
    assert dark_fraction(img, dark_level=31) == pytest.approx(0.5)


def test_dark_fraction_roi_is_bottom_rows_minus_side_margins():
    img = frame(LIGHT)
    img[-20:, :20] = DARK  # the left margin: outside the default ROI
    assert dark_fraction(img) == 0.0
    assert dark_fraction(img, roi=(20, 0)) == pytest.approx(20 / 160)
    img[-1, 20:140] = DARK  # the bottom row inside the ROI
    assert dark_fraction(img) == pytest.approx(1 / 20)
    assert dark_fraction(img, roi=(1, 20)) == 1.0
    assert dark_fraction(np.zeros((60, 80, 3), np.uint8), roi=(10, 10)) == 1.0  # any size


@pytest.mark.parametrize("bad, match", [
    (np.zeros((120, 160, 3), np.float32), "uint8"),
    (np.zeros((120, 160), np.uint8), r"\(H, W, 3\)"),
    (np.zeros((120, 160, 4), np.uint8), r"\(H, W, 3\)"),
    ([[0, 0, 0]], "numpy array"),
    (np.zeros((10, 30, 3), np.uint8), "10x30 frame"),
])
def test_bad_image_is_a_clear_error(bad, match):
    with pytest.raises(ValueError, match=match):
        dark_fraction(bad)
    with pytest.raises(ValueError, match=match):
        DisengagementDetector().run(bad)


# --- the part on synthetic frames ------------------------------------------------------------
def test_defaults_are_the_l2d_numbers():
    det = DisengagementDetector()
    assert det.roi == (20, 20) and det.dark_level == 70
    assert det.min_dark_fraction == 0.10 and det.debounce == 2


def test_dark_roi_is_on_track_light_roi_is_a_candidate():
    det = DisengagementDetector()
    for _ in range(10):
        assert det.run(frame(DARK)) == (False, 1.0)
    assert det.run(frame(LIGHT)) == (False, 0.0)  # one candidate frame: not yet
    assert det.streak == 1


def test_threshold_is_strictly_below_min_dark_fraction():
    img = frame(LIGHT)
    img[100:102, 20:140] = DARK  # exactly 10 % dark: not a candidate
    det = DisengagementDetector(debounce=1)
    assert det.run(img) == (False, pytest.approx(0.10))
    img[101, 20:21] = LIGHT  # one pixel less
    assert det.run(img)[0]


def test_debounce_needs_consecutive_candidate_frames():
    det = DisengagementDetector()
    assert not det.run(frame(LIGHT))[0]
    assert det.run(frame(LIGHT))[0]
    assert det.reason == "camera"
    det3 = DisengagementDetector(debounce=3)
    assert [det3.run(frame(LIGHT))[0] for _ in range(3)] == [False, False, True]
    single = DisengagementDetector(debounce=1)  # the original single-frame rule
    assert single.run(frame(LIGHT))[0]


def test_one_light_frame_between_dark_ones_does_not_trigger():
    det = DisengagementDetector()
    seq = [DARK, LIGHT, DARK, LIGHT, DARK, DARK, LIGHT, DARK]
    assert not any(det.run(frame(v))[0] for v in seq)
    assert det.run(frame(LIGHT))[0] is False and det.run(frame(LIGHT))[0] is True


def test_manual_ends_the_episode_at_once():
    det = DisengagementDetector()
    assert det.run(frame(DARK), manual=True) == (True, 1.0)
    assert det.reason == "manual"
    det.reset()
    assert det.run(None, manual=True)[0]  # even before the first frame
    det.reset()
    assert not det.run(frame(DARK), manual=None)[0]  # no controller wired: None


def test_latched_until_reset():
    det = DisengagementDetector()
    det.run(frame(LIGHT))
    assert det.run(frame(LIGHT))[0]
    for _ in range(5):  # back over the tape, with and without frames
        assert det.run(frame(DARK))[0]
        assert det.run(None)[0]
    det.reset()
    assert det.run(frame(DARK)) == (False, 1.0)
    assert det.reason is None and det.streak == 0
    assert not det.run(frame(LIGHT))[0]  # the streak starts over after reset


def test_no_frame_yet_is_not_disengaged():
    det = DisengagementDetector()
    disengaged, frac = det.run(None)
    assert disengaged is False and math.isnan(frac)
    det.run(frame(LIGHT))
    det.run(None)  # a missing frame neither extends nor breaks the streak
    assert det.run(frame(LIGHT))[0]


@pytest.mark.parametrize("kwargs, match", [
    ({"roi": (0, 20)}, "rows_from_bottom"),
    ({"roi": (121, 20)}, "rows_from_bottom"),
    ({"roi": (20, 80)}, "side_margin"),
    ({"roi": (20, -1)}, "side_margin"),
    ({"roi": (20.5, 20)}, "integer"),
    ({"roi": 20}, "rows_from_bottom, side_margin"),
    ({"roi": (1, 2, 3)}, "rows_from_bottom, side_margin"),
    ({"dark_level": 0}, "dark_level"),
    ({"dark_level": 300}, "dark_level"),
    ({"dark_level": 70.5}, "dark_level"),
    ({"min_dark_fraction": -0.1}, r"\[0, 1\]"),
    ({"min_dark_fraction": 1.5}, r"\[0, 1\]"),
    ({"min_dark_fraction": float("nan")}, r"\[0, 1\]"),
    ({"min_dark_fraction": "low"}, "number"),
    ({"debounce": 0}, "debounce"),
    ({"debounce": 1.5}, "debounce"),
    ({"debounce": True}, "debounce"),
])
def test_constructor_arguments_are_checked(kwargs, match):
    with pytest.raises(ValueError, match=match):
        DisengagementDetector(**kwargs)


def test_custom_roi_and_level():
    det = DisengagementDetector(roi=(5, 0), dark_level=200, min_dark_fraction=0.5, debounce=1)
    img = frame(LIGHT, rest=LIGHT)  # 180 < 200: dark at this level
    assert det.run(img) == (False, 1.0)
    img[-5:, :] = 220
    assert det.run(img) == (True, 0.0)


def test_fast_enough_for_the_20hz_loop():
    det = DisengagementDetector()
    img = np.random.default_rng(0).integers(0, 256, (120, 160, 3), dtype=np.uint8)
    det.run(img)
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        det.run(img)
    per_call = (time.perf_counter() - t0) / n
    assert per_call < 200e-6, f"{per_call * 1e6:.1f} us per frame"  # ~10 us here; CI slack


# --- in a donkeycar Vehicle with the sim --------------------------------------------------------
class _Button:
    """Part: a disengage button pressed from loop ``at`` on."""

    def __init__(self, at: int) -> None:
        self.at, self.loops = at, 0

    def run(self) -> bool:
        self.loops += 1
        return self.loops >= self.at


class _Swerve:
    """Part: the expert's steering, then full right lock from loop ``at``."""

    def __init__(self, at: int) -> None:
        self.at, self.loops = at, 0

    def run(self, angle):
        self.loops += 1
        return 1.0 if self.loops >= self.at else angle


class _Log:
    """Part: records (disengaged, dark_fraction, off_track) every loop."""

    def __init__(self) -> None:
        self.rows = []

    def run(self, disengaged, frac, off_track):
        self.rows.append((disengaged, frac, off_track))


class _SlowStartCamera(SimCamera):
    """The sim camera with no frame on the first 2 loops, as a threaded camera starts."""

    loops = 0

    def run(self):
        self.loops += 1
        return super().run() if self.loops > 2 else None


def _vehicle(world, button_at=10_000, swerve_at=10_000):
    veh, log = new_vehicle(), _Log()
    det = DisengagementDetector()
    veh.add(_Button(button_at), outputs=[ch.USER_STOP])
    veh.add(_SlowStartCamera(world), outputs=[ch.CAM_IMAGE])
    veh.add(det, inputs=[ch.CAM_IMAGE, ch.USER_STOP],
            outputs=[ch.DISENGAGED, ch.DARK_FRACTION])
    veh.add(SimOdometry(world), outputs=ch.ODOMETRY)
    task = get_task("steer")
    veh.mem[ch.EPISODE_DRIVING] = True  # no episode manager here: the pilot always drives
    veh.add(PilotPart(ExpertPolicy(world, task), task),
            inputs=[ch.CAM_IMAGE, ch.SPEED, ch.EPISODE_DRIVING],
            outputs=[ch.PILOT_ANGLE, ch.PILOT_SPEED, ch.POLICY_VERSION])
    veh.add(_Swerve(swerve_at), inputs=[ch.PILOT_ANGLE], outputs=[ch.PILOT_ANGLE])
    veh.add(PDSpeedController(), inputs=[ch.PILOT_SPEED, ch.SPEED], outputs=[ch.PILOT_THROTTLE])
    veh.add(SimActuator(world), inputs=[ch.PILOT_ANGLE, ch.PILOT_THROTTLE])
    veh.add(SimTruth(world), outputs=ch.SIM_TRUTH)
    veh.add(log, inputs=[ch.DISENGAGED, ch.DARK_FRACTION, ch.SIM_OFF_TRACK])
    return veh, det, log


def test_detector_in_a_vehicle_stays_engaged_on_track_and_takes_the_button():
    world = SimWorld(SimConfig(track="2", seed=3))
    veh, det, log = _vehicle(world, button_at=150)
    loops, _ = veh.start(rate_hz=100_000, max_loop_count=160)
    assert loops == 160 and len(log.rows) == 160
    assert all(r[0] is False and math.isnan(r[1]) for r in log.rows[:2])  # no frame yet
    assert not any(r[0] for r in log.rows[:149]) and all(r[0] for r in log.rows[149:])
    assert min(r[1] for r in log.rows[2:]) > 0.5  # on the tape all along
    assert not any(r[2] for r in log.rows) and det.reason == "manual"


def test_detector_in_a_vehicle_catches_the_car_leaving():
    world = SimWorld(SimConfig(track="2", seed=3))
    veh, det, log = _vehicle(world, swerve_at=60)
    veh.start(rate_hz=100_000, max_loop_count=200)
    # loop i's frame shows the car after loop i-1's step; the truth logged is after step i
    off = [i for i, r in enumerate(log.rows) if r[2]]
    fired = [i for i, r in enumerate(log.rows) if r[0]]
    assert off and fired, (off[:1], fired[:1])
    assert det.reason == "camera" and fired[0] > 60
    assert fired[0] <= off[0] + 1 + 2, (fired[0], off[0])


# --- against the sim's ground truth ---------------------------------------------------------
def test_catches_departures_within_two_steps():
    r = bench_detector(episodes=6, clean_episodes=0)
    dep = r["overall"]["departures"]
    assert dep["departures"] == 18, dep
    assert dep["catch_rate_within_2"] >= 0.9, r["per_track"]
    assert dep["spurious_false_alarms"] <= 1, r["per_track"]
    json.dumps(r)


def _nominal_episode(world, first_seed):
    """Reset with episode seeds from ``first_seed`` until the lighting is nominal (6 % of
    draws are the glare/dim stress regimes, which the bench measures apart)."""
    for seed in range(first_seed, first_seed + 20):
        world.reset(seed=seed)
        if world.renderer.lighting.regime == "nominal":
            return
    raise AssertionError("no nominal lighting in 20 draws")


@pytest.mark.parametrize("track", ["1", "2", "3"])
def test_no_false_alarm_in_three_clean_expert_laps(track):
    world = SimWorld(SimConfig(track=track, seed=21))
    _nominal_episode(world, 100)
    expert, pd, det = ExpertDriver(world.track, world.car.p), PDSpeedController(), \
        DisengagementDetector()
    fracs = []
    for _ in range(1000):
        t = world.truth
        obs = world.observe()
        disengaged, f = det.run(obs.image)
        assert not disengaged, (t, f)
        fracs.append(f)
        angle, setpoint = expert.act(t.x, t.y, t.heading, obs.speed)
        assert not world.step(angle, pd.run(setpoint, obs.speed)).off_track
    assert world.truth.laps >= 3
    assert min(fracs) > 0.3, min(fracs)


# --- calibration on a real donkeycar Tub -----------------------------------------------------
def _write_tub(path, frames):
    import_donkeycar()
    from donkeycar.parts.tub_v2 import Tub

    tub = Tub(str(path), inputs=[ch.CAM_IMAGE], types=["image_array"])
    for img in frames:
        tub.write_record({ch.CAM_IMAGE: img})
    tub.close()


def _sim_frames(n, track="1", seed=5):
    world = SimWorld(SimConfig(track=track, seed=seed))
    _nominal_episode(world, 0)
    expert, pd = ExpertDriver(world.track, world.car.p), PDSpeedController()
    frames = []
    for _ in range(n):
        t, obs = world.truth, world.observe()
        frames.append(obs.image)
        angle, setpoint = expert.act(t.x, t.y, t.heading, obs.speed)
        world.step(angle, pd.run(setpoint, obs.speed))
    return frames


def test_calibration_reads_a_tub_and_plots(tmp_path, capsys):
    frames = _sim_frames(120)[::3]
    _write_tub(tmp_path / "tub", frames)
    out = tmp_path / "dark.png"
    res = calibrate_detector(tmp_path / "tub", out_png=out)
    assert res["records"] == len(frames)
    direct = np.array([dark_fraction(f) for f in frames])
    # frames go through JPEG in the tub: the fractions move a little, not much
    assert res["percentiles"]["p50"] == pytest.approx(np.median(direct), abs=0.05)
    assert res["below_current"] == 0 and res["warnings"] == []
    assert 0.02 <= res["suggested_min_dark_fraction"] <= 0.10
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and res["plot"] == str(out)
    assert "suggested min_dark_fraction" in capsys.readouterr().out


def test_calibration_warns_when_the_tape_is_not_dark(tmp_path):
    frames = [frame(90) for _ in range(5)] + [frame(DARK) for _ in range(5)]  # "glare"
    _write_tub(tmp_path / "tub", frames)
    res = calibrate_detector(tmp_path / "tub", verbose=False)
    assert res["below_current"] == 5 and res["suggested_min_dark_fraction"] == 0.0
    assert any("raise dark_level" in w for w in res["warnings"])
    res = calibrate_detector(tmp_path / "tub", dark_level=100, verbose=False)
    assert res["below_current"] == 0 and res["suggested_min_dark_fraction"] == 0.10


def test_calibration_errors(tmp_path):
    with pytest.raises(ValueError, match="not a donkeycar tub"):
        calibrate_detector(tmp_path)
    with pytest.raises(ValueError, match="no frames"):
        suggest_min_dark_fraction(np.array([np.nan]))


def test_calibrate_detector_on_a_tub_off_the_track_suggests_nothing(tmp_path, capsys):
    """A threshold of 0 cannot be configured (and would never disengage): say what to record."""
    from donkey_l2d.cli import main

    floor = np.full((120, 160, 3), 150, np.uint8)
    _write_tub(tmp_path / "tub", [floor] * 5)
    assert main(["calibrate-detector", str(tmp_path / "tub")]) == 1
    out = capsys.readouterr().out
    assert "no threshold to suggest: record a tub of clean laps" in out
    assert "to use the suggestion" not in out


def test_calibrate_detector_in_a_car_folder_prints_the_line_for_myconfig(tmp_path, capsys,
                                                                         monkeypatch):
    from donkey_l2d.carfolder import create_car
    from donkey_l2d.cli import main

    car = create_car(tmp_path / "car", quiet=True)
    _write_tub(car / "data" / "manual-1", _sim_frames(60)[::3])  # expert laps: on the track
    monkeypatch.chdir(car)
    assert main(["calibrate-detector", "data/manual-1"]) == 0
    out = capsys.readouterr().out
    assert f"detector from {car}/config.py + myconfig.py" in out
    assert f"to use the suggestion: DETECTOR_MIN_DARK_FRACTION = 0.1 in {car}/myconfig.py" in out
