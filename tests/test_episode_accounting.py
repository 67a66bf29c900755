"""Episodes only count what happened (issue #11, finding 3): lost odometry and a car that does
not move end an episode as truncated without pay, and an episode starts only with the odometry
tracking and the detector on-track at the start pose."""

import math

import numpy as np
import pytest

from donkey_l2d import channels as ch
from donkey_l2d.config import ConfigError, L2DSettings
from donkey_l2d.envs import L2DEnv
from donkey_l2d.episode_state import State
from donkey_l2d.parts.episode import START_DRAWS, EpisodeManager, MotionGuard
from donkey_l2d.parts.recorder import EpisodeRecorder
from donkey_l2d.sim.world import SimConfig
from donkey_l2d.tasks import get_task
from donkey_l2d.tubs import load_episode, read_tub

NAN = math.nan
IMG = np.full((120, 160, 3), 40, np.uint8)
ON_TRACK = 0.9  #: a dark fraction the detector reads as on track


def _driving(**kw):
    """A sim-like manager past its start loop (no warm-up), about to take step 0."""
    m = EpisodeManager(warmup_steps=0, auto_start=True, **kw)
    assert m.run(speed=0.0, confidence=3, dark_fraction=ON_TRACK)[0] == "warmup"
    return m


def _until_end(m, n, **kw):
    outs = []
    for _ in range(n):
        outs.append(m.run(**kw))
        if outs[-1][4] or outs[-1][5]:
            break
    return outs


# --- while driving ---------------------------------------------------------------------------
@pytest.mark.parametrize("lost", [{"speed": NAN, "confidence": 0}, {"speed": 0.5, "confidence": 0},
                                  {"speed": NAN, "confidence": None}])
def test_lost_odometry_ends_the_episode_truncated_and_the_lost_steps_pay_nothing(lost):
    m = _driving()
    drove = _until_end(m, 11, speed=0.5, confidence=3)  # step 0 and 10 paid steps
    assert [o[3] for o in drove] == [None] + [1.0] * 10
    outs = _until_end(m, 10, **lost)
    assert [o[3] for o in outs] == [0.0, 0.0, 0.0]  # the default grace: 3 steps
    state, driving, _, _, terminal, truncated, _ = outs[-1]
    assert (state, driving, terminal, truncated) == ("ended", False, False, True)
    h = m.history[-1]
    assert (h["end_reason"], h["steps"], h["return"], h["terminal"]) == \
        ("odometry_lost", 13, 10.0, False)


def test_one_dropped_sample_is_ridden_out():
    m = _driving(odometry_lost_steps=3)
    _until_end(m, 5, speed=0.5, confidence=3)
    for _ in range(2):
        assert m.run(speed=NAN, confidence=0)[1:4:2] == (True, 0.0)
    assert m.run(speed=0.5, confidence=3)[1:4:2] == (True, 1.0)  # back: the streak restarts
    outs = _until_end(m, 5, speed=NAN, confidence=0)
    assert len(outs) == 3 and outs[-1][5] and m.history[-1]["end_reason"] == "odometry_lost"


def test_a_disengagement_while_the_odometry_is_lost_is_still_terminal():
    m = _driving()
    _until_end(m, 3, speed=0.5, confidence=3)
    m.run(speed=NAN, confidence=0)
    out = m.run(disengaged=True, speed=NAN, confidence=0)
    assert out[3:6] == (-10.0, True, False) and m.history[-1]["end_reason"] == "disengaged"


def test_a_car_standing_still_cannot_earn_a_full_episode():
    """Tracking odometry, speed 0.0, no disengagement: Task 1 would pay +1 for 1000 steps."""
    m = _driving()
    outs = _until_end(m, 1001, speed=0.0, confidence=3)
    assert len(outs) == 61  # step 0, then 60 steps below 0.05 m/s (3 s)
    assert outs[-1][3:6] == (0.0, False, True)
    h = m.history[-1]
    assert h["end_reason"] == "not_moving" and h["return"] == 59.0 and h["return"] < 100


def test_a_car_that_stops_mid_episode_is_ended_but_a_slow_launch_is_not():
    m = _driving(not_moving_steps=40)
    _until_end(m, 30, speed=0.01, confidence=3)  # launching from rest: 1.5 s below 0.05 m/s
    _until_end(m, 100, speed=0.5, confidence=3)
    assert m.state == State.DRIVING
    outs = _until_end(m, 100, speed=0.02, confidence=3)  # stuck against a chair leg
    assert len(outs) == 40 and m.history[-1]["end_reason"] == "not_moving"


def test_end_reasons_of_the_other_ends():
    m = _driving(max_steps=5)
    _until_end(m, 10, speed=0.5, confidence=3)
    m2 = _driving()
    m2.run(speed=0.5, confidence=3)
    m2.run(stop=True, disengaged=True, speed=0.5, confidence=3)  # the detector latches too
    assert m.history[-1]["end_reason"] == "time_limit"
    assert m2.history[-1]["end_reason"] == "manual_stop" and m2.history[-1]["terminal"]


def test_guard_and_settings_refuse_nonsense():
    with pytest.raises(ValueError, match="lost_steps"):
        MotionGuard(lost_steps=0)
    with pytest.raises(ConfigError, match="L2D_NOT_MOVING_STEPS"):
        L2DSettings(L2D_NOT_MOVING_STEPS=0).check()
    with pytest.raises(ConfigError, match="L2D_ODOMETRY_LOST_STEPS"):
        L2DSettings(L2D_ODOMETRY_LOST_STEPS=0).check()


# --- the start check (real car: refuse with one line) ----------------------------------------
def _real(**kw):
    lines = []
    m = EpisodeManager(warmup_steps=3, on_refuse=lines.append, **kw)
    return m, lines


def _press_start(m, **sensors):
    """Start request, then the warm-up; the state of the loop that ends the warm-up."""
    m.run(start=True, **sensors)
    return [m.run(**sensors)[0] for _ in range(3)][-1]


def test_no_start_before_the_odometry_tracks():
    m, lines = _real()
    assert _press_start(m, speed=NAN, confidence=0, dark_fraction=ON_TRACK) == "ready"
    assert lines == ["not starting: the odometry is not tracking (confidence 0, speed nan): "
                     "check the T265's USB cable and give it a lit, textured view (wheel "
                     "odometry: check the encoder), wait a few seconds, then press start again"]
    assert all(m.run(speed=0.0, confidence=3, dark_fraction=ON_TRACK)[0] == "ready"
               for _ in range(5))  # no new start request: stays put
    assert _press_start(m, speed=0.0, confidence=3, dark_fraction=ON_TRACK) == "driving"
    assert len(lines) == 1 and m.history == []


def test_no_start_when_the_camera_does_not_see_the_track():
    m, lines = _real()
    assert _press_start(m, speed=0.0, confidence=3, dark_fraction=0.03) == "ready"
    assert lines == ["not starting: the camera does not see the track at the start pose (dark "
                     "fraction 0.03 < 0.10): place the car on the track, or tune the detector "
                     "to the room with donkey-l2d calibrate-detector <tub>"]
    # the detector latched during the warm-up, though this frame is on track
    assert _press_start(m, disengaged=True, speed=0.0, confidence=3,
                        dark_fraction=ON_TRACK) == "ready"
    assert "fell below 0.10 during the warm-up" in lines[-1]
    assert _press_start(m, speed=0.0, confidence=3, dark_fraction=float("nan")) == "ready"
    assert lines[-1].startswith("not starting: the camera sends no frames")


def test_the_stop_button_during_the_warm_up_cancels_the_start():
    m, lines = _real()
    m.run(start=True, speed=0.0, confidence=3, dark_fraction=ON_TRACK)
    out = m.run(stop=True, disengaged=True, speed=0.0, confidence=3, dark_fraction=ON_TRACK)
    assert out[0] == "ready" and out[6] == "" and m.history == []
    assert lines == ["not starting: the stop button was pressed during the warm-up"]


# --- the start check (sim: redraw the lighting) -----------------------------------------------
def test_the_sim_redraws_a_start_the_detector_reads_off_track_and_counts_it():
    resets = []
    m = EpisodeManager(warmup_steps=2, auto_start=True, on_reset=lambda: resets.append(1))
    # the start loop, one warm-up loop, and the check under glare: redrawn
    states = [m.run(speed=0.0, confidence=3, dark_fraction=0.03)[0] for _ in range(3)]
    assert states == ["warmup"] * 3 and len(resets) == 2  # the start and one redraw
    # the redraw loop was a new start loop: one more warm-up loop, then the check passes
    states = [m.run(speed=0.0, confidence=3, dark_fraction=ON_TRACK)[0] for _ in range(2)]
    assert states == ["warmup", "driving"]
    m.run(disengaged=True, speed=0.5, confidence=3)
    assert m.history[-1]["start_redraws"] == 1


def test_the_sim_gives_up_on_a_detector_that_never_sees_the_track():
    m = EpisodeManager(warmup_steps=0, auto_start=True)
    with pytest.raises(RuntimeError, match=f"{START_DRAWS} lighting draws.*calibrate-detector"):
        for _ in range(3 * START_DRAWS):
            m.run(speed=0.0, confidence=3, dark_fraction=0.0)


# --- the tub ---------------------------------------------------------------------------------
def test_the_tub_says_why_the_episode_ended_and_reads_like_any_other(tmp_path):
    m = EpisodeManager(warmup_steps=0, auto_start=True)
    rec = EpisodeRecorder(tmp_path)
    m.on_end = rec.episode_ended
    sensors = [(0.5, 3)] * 6 + [(NAN, 0)] * 3
    for speed, conf in [(0.0, 3)] + sensors:  # the start loop, then the episode
        state, _, step, reward, terminal, truncated, eid = m.run(
            speed=speed, confidence=conf, dark_fraction=ON_TRACK)
        rec.run(state, step, reward, terminal, truncated, eid, IMG, speed, 0.0, 0.0, 1.57,
                0.0, 0.5, 0.19, 1)
    records, meta = read_tub(rec.finished[0])
    assert meta["end_reason"] == "odometry_lost"
    assert [r[ch.REWARD] for r in records] == [1.0] * 5 + [0.0] * 3
    assert records[-1][ch.TRUNCATED] and not records[-1][ch.TERMINAL]
    ep = load_episode(rec.finished[0], get_task("steer"))
    assert ep.truncated[-1] and ep.rewards.sum() == 5.0


# --- the env -----------------------------------------------------------------------------------
def test_env_truncates_a_car_that_does_not_move():
    env = L2DEnv(track="1")
    env.reset(seed=0)
    env.car.gate.max_throttle = 0.0  # the ESC is off
    rewards, truncated = [], False
    for _ in range(1000):
        _, reward, terminated, truncated, _ = env.step(np.zeros(2, np.float32))
        rewards.append(reward)
        if terminated or truncated:
            break
    assert truncated and not terminated and len(rewards) == 60
    assert sum(rewards) == 59.0 and rewards[-1] == 0.0


def test_env_redraws_a_glare_start_like_the_car():
    env = L2DEnv(track="1", task="speed", warmup_steps=20, sim_config=SimConfig(look="clean"))
    obs, info = env.reset(seed=64)  # the clean look's glare: the start pose reads off track
    assert info["start_redraws"] == 1 and env.world.renderer.lighting.regime != "glare"
    assert info["l2d/dark_fraction"] >= env.detector.min_dark_fraction
    assert not env.detector.disengaged
    _, info = env.reset(seed=0)
    assert info["start_redraws"] == 0


def test_episodes_longer_than_l2ds_limit_are_a_config_error():
    """The trainer refuses episodes over 1000 steps: a car configured for more would drive
    episodes nobody can learn from."""
    import types

    from donkey_l2d.config import ConfigError, L2DSettings

    with pytest.raises(ConfigError, match="L2D_MAX_EPISODE_STEPS = 2000: must be in"):
        L2DSettings.from_cfg(types.SimpleNamespace(L2D_MAX_EPISODE_STEPS=2000))
