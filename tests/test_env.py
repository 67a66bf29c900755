"""The gymnasium env: API conformance, seeding, the car's MDP (rewards, termination by the
image detector, truncation) and loud errors. That its step is the car's step, transition for
tub record, is tests/test_car_step_equivalence.py."""

import logging
import math
import os
import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import donkey_l2d.envs as l2d_envs
from donkey_l2d.bench.detector import CATCH_STEPS, LEAD_WINDOW
from donkey_l2d.envs import L2DEnv
from donkey_l2d.preprocess import Preprocess
from donkey_l2d.sim.expert import ExpertDriver
from donkey_l2d.tasks import get_task

RIGHT_LOCK = np.array([1.0, 0.0], dtype=np.float32)


def _expert(env):
    world = env.unwrapped.world
    return ExpertDriver(world.track, world.car.p)


def _expert_action(env, expert, obs, speed_action=0.0):
    t = env.unwrapped.world.truth
    steering, _ = expert.act(t.x, t.y, t.heading, float(obs["speed"][0]))
    return np.array([steering, speed_action], dtype=np.float32)


def _run(env, actions):
    """(observations, rewards, terminated, truncated, infos) until the episode ends."""
    out = []
    for a in actions:
        step = env.step(a)
        out.append(step)
        if step[2] or step[3]:
            break
    return out


# --- API ------------------------------------------------------------------------------------
@pytest.mark.parametrize("env_id,kwargs", [
    ("L2D-Track1-v0", {"task": "steer"}),
    ("L2D-Track1-v0", {"task": "speed"}),
    ("L2D-Track1-v0", {"task": "steer", "include_view": True}),
    ("L2D-Track1-v0", {"task": "speed", "include_view": True, "render_mode": "rgb_array"}),
    ("L2D-Random-v0", {}),
    ("L2D-Random-v0", {"track_seed": 4, "warmup_steps": 3}),
])
def test_check_env_passes(env_id, kwargs):
    env = gymnasium.make(env_id, **kwargs)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env.unwrapped)
    assert not [str(w.message) for w in caught]


def test_all_ids_registered_and_make_adds_no_time_limit():
    assert set(l2d_envs.ENV_TRACKS) <= set(gymnasium.registry)
    env = gymnasium.make("L2D-Track2-v0")
    assert env.unwrapped.world.track.name == "Track 2"
    wrapper = env
    while wrapper is not env.unwrapped:
        assert not isinstance(wrapper, gymnasium.wrappers.TimeLimit)
        wrapper = wrapper.env
    obs, info = env.reset(seed=0)
    assert obs in env.observation_space and info["l2d/step"] == -1
    obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
    assert obs in env.observation_space and reward == 1.0 and info["l2d/step"] == 0
    assert env.unwrapped.max_episode_steps == 1000


def test_envs_make_hands_the_time_limit_to_the_env():
    env = l2d_envs.make("L2D-Track3-v0", max_episode_steps=5, task="speed")
    assert env.unwrapped.max_episode_steps == 5 and env.unwrapped.task.name == "speed"
    env.reset(seed=1)
    steps = _run(env, [np.zeros(2, np.float32)] * 10)
    assert len(steps) == 5 and steps[-1][3] and not steps[-1][2]


# --- seeding --------------------------------------------------------------------------------
def _trajectory(env, seed, actions):
    obs, _ = env.reset(seed=seed)
    return [(obs, None, None, None, None)] + _run(env, actions)


def _assert_same(traj_a, traj_b):
    assert len(traj_a) == len(traj_b)
    for (oa, ra, ta, ua, ia), (ob, rb, tb, ub, ib) in zip(traj_a, traj_b):
        assert set(oa) == set(ob)
        for key in oa:
            np.testing.assert_array_equal(oa[key], ob[key])
        assert (ra, ta, ua, ia) == (rb, tb, ub, ib)


def test_seeded_resets_are_reproducible():
    actions = np.random.default_rng(0).uniform(-0.3, 0.3, (40, 2)).astype(np.float32)
    env = L2DEnv(track="1", task="speed", include_view=True)
    first = _trajectory(env, 7, actions)
    env.reset()
    _run(env, actions)  # whatever happens in between (battery, streams) ...
    again = _trajectory(env, 7, actions)  # ... a seeded reset starts the same run again
    other = _trajectory(L2DEnv(track="1", task="speed", include_view=True), 7, actions)
    _assert_same(first, again)
    _assert_same(first, other)
    assert len(first) > 10
    diff, _ = env.reset(seed=8)
    assert not np.array_equal(diff["image"], first[0][0]["image"])


def test_random_track_per_seed_unless_fixed():
    env = L2DEnv(track="random")
    assert env.world is None  # built at reset
    env.reset(seed=1)
    track_1 = env.world.track.centerline.copy()
    env.reset()
    assert not np.array_equal(env.world.track.centerline, track_1)  # a new track per reset
    env.reset(seed=2)
    assert not np.array_equal(env.world.track.centerline, track_1)
    env.reset(seed=1)
    np.testing.assert_array_equal(env.world.track.centerline, track_1)
    fixed = L2DEnv(track="random", track_seed=5)
    fixed.reset(seed=1)
    track_5 = fixed.world.track.centerline.copy()
    fixed.reset(seed=2)
    np.testing.assert_array_equal(fixed.world.track.centerline, track_5)


def test_unseeded_envs_differ_and_battery_drains_across_a_run():
    a, b = L2DEnv(track="1"), L2DEnv(track="1")
    assert not np.array_equal(a.reset()[0]["image"], b.reset()[0]["image"])
    expert = _expert(a)
    obs, _ = a.reset(seed=3)
    for _ in range(30):
        obs, *_ = a.step(_expert_action(a, expert, obs))
    used = a.world.car.battery_used_s
    assert used > 0
    a.reset()
    assert a.world.car.battery_used_s == used
    a.reset(seed=3)
    assert a.world.car.battery_used_s == 0.0


# --- the MDP --------------------------------------------------------------------------------
def _departure_step(env, last_info, terminal_step, horizon=LEAD_WINDOW + CATCH_STEPS):
    """Keep applying the last controls to the world: the step truth.off_track turns True."""
    world = env.unwrapped.world
    for k in range(terminal_step, terminal_step + horizon):
        if world.truth.off_track:
            return k
        world.step(last_info["angle"], last_info["throttle"])
    return None


def test_full_right_lock_is_ended_by_the_camera_detector_task1():
    env = L2DEnv(track="1", task="steer")
    env.reset(seed=0)
    steps = _run(env, [RIGHT_LOCK] * 200)
    rewards = [s[1] for s in steps]
    obs, _, terminated, truncated, info = steps[-1]
    assert terminated and not truncated
    assert rewards[-1] == -10.0 and set(rewards[:-1]) == {1.0}
    assert 20 < len(steps) < 100, len(steps)
    # the image-based detector fired (debounced over 2 dark-less frames), not the ground truth
    assert env.detector.reason == "camera"
    assert info["l2d/dark_fraction"] < env.detector.min_dark_fraction
    truth = [s[4]["truth"] for s in steps]
    assert not any(t["off_track"] for t in truth[:-1])
    assert abs(truth[-1]["lateral"]) > env.world.track.width / 2  # the camera point is off
    # ... and it was a real departure: the footprint leaves the band (truth.off_track) soon
    # after; the camera strip lies ahead of the bumper, so its alarm comes a few steps early
    # (bench_detector: "anticipated" within LEAD_WINDOW, caught within CATCH_STEPS)
    departure = _departure_step(env, info, len(steps))
    assert departure is not None
    assert departure - LEAD_WINDOW <= len(steps) <= departure + CATCH_STEPS, departure
    with pytest.raises(RuntimeError, match="reset"):
        env.step(RIGHT_LOCK)


def test_task3_reward_is_speed_over_max_speed_and_penalty_scales_with_it():
    task = get_task("speed")
    env = L2DEnv(track="1", task="speed")
    obs, _ = env.reset(seed=2)
    expert = _expert(env)
    slow, fast = [], []
    for k in range(60):
        obs, reward, terminated, truncated, info = env.step(
            _expert_action(env, expert, obs, -1.0 if k < 30 else 1.0))
        assert not (terminated or truncated)
        assert reward == pytest.approx(float(obs["speed"][0]) / task.max_speed, rel=1e-6)
        assert info["pilot/speed"] == (task.min_speed if k < 30 else task.max_speed)
        (slow if k < 30 else fast).append(reward)
    assert np.mean(fast[-10:]) > 1.5 * np.mean(slow[-10:]) > 0
    steps = _run(env, [np.array([1.0, 1.0], np.float32)] * 200)
    obs, reward, terminated, _, _ = steps[-1]
    assert terminated
    v = float(obs["speed"][0])
    assert v > 0.3 and reward == pytest.approx(-10.0 * v / task.max_speed, rel=1e-6)


def test_time_limit_truncates_at_exactly_max_episode_steps():
    env = L2DEnv(track="1", max_episode_steps=50)
    obs, _ = env.reset(seed=0)
    expert = _expert(env)
    flags = []
    for _ in range(50):
        obs, reward, terminated, truncated, info = env.step(_expert_action(env, expert, obs))
        flags.append((terminated, truncated))
        assert reward == 1.0
    assert flags[-1] == (False, True) and not any(any(f) for f in flags[:-1])
    assert info["l2d/step"] == 49 and env.steps == 50
    assert info["truth"]["progress"] > 0.5 and not info["truth"]["off_track"]
    with pytest.raises(RuntimeError, match="reset"):
        env.step(np.zeros(2, np.float32))
    env.reset()
    assert env.steps == 0


def test_warmup_stands_still_before_the_first_action():
    env = L2DEnv(track="2", warmup_steps=20)
    obs, info = env.reset(seed=0)
    assert env.world.truth.step == 20 and env.world.truth.speed == 0.0
    assert info["l2d/step"] == -1 and info["throttle"] == 0.0
    assert not env.detector.disengaged
    _, _, _, _, info = env.step(np.zeros(2, np.float32))
    assert info["l2d/step"] == 0 and env.world.truth.step == 21


# --- observations, rendering, errors ---------------------------------------------------------
def test_view_observation_is_the_preprocessed_frame():
    env = L2DEnv(track="1", include_view=True)
    obs, _ = env.reset(seed=0)
    assert obs["view"].shape == (1, 40, 40) and obs["view"].dtype == np.uint8
    assert env.observation_space["view"].shape == (1, 40, 40)
    np.testing.assert_array_equal(obs["view"][0], Preprocess()(obs["image"]))
    obs, *_ = env.step(np.zeros(2, np.float32))
    np.testing.assert_array_equal(obs["view"][0], Preprocess()(obs["image"]))
    assert obs["image"].shape == (120, 160, 3) and obs["speed"].dtype == np.float32
    assert "view" not in L2DEnv(track="1").reset(seed=0)[0]


def test_view_is_an_image_space_for_sb3():
    """SB3 treats ``view`` as a channel-first image (CnnPolicy, normalize_images), not a flat
    vector, and the env still passes gymnasium's checker."""
    preprocessing = pytest.importorskip("stable_baselines3.common.preprocessing")
    env = gymnasium.make("L2D-Track1-v0", include_view=True).unwrapped
    space = env.observation_space["view"]
    assert preprocessing.is_image_space(space, check_channels=True)
    assert preprocessing.is_image_space_channels_first(space)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        check_env(env)
        pytest.importorskip("stable_baselines3.common.env_checker").check_env(env, warn=True)
    assert not [str(w.message) for w in caught]
    obs, _ = env.reset(seed=0)
    assert space.contains(obs["view"])


def test_render_returns_a_copy_of_the_latest_frame():
    env = L2DEnv(track="1", render_mode="rgb_array")
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(np.zeros(2, np.float32))
    frame = env.render()
    np.testing.assert_array_equal(frame, obs["image"])
    assert not np.shares_memory(frame, obs["image"])
    env_none = L2DEnv(track="1")
    env_none.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        assert env_none.render() is None


@pytest.mark.parametrize("action", [
    [math.nan, 0.0], [0.0, math.inf], np.array([-math.inf, 0.0], np.float32)])
def test_non_finite_action_raises(action):
    env = L2DEnv(track="1")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="non-finite action"):
        env.step(action)


@pytest.mark.parametrize("action", [[0.0], [0.0, 0.0, 0.0], [[0.0, 0.0]], "left", None])
def test_malformed_action_raises(action):
    env = L2DEnv(track="1")
    env.reset(seed=0)
    with pytest.raises(ValueError, match="action"):
        env.step(action)


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        L2DEnv(track="1").step(np.zeros(2, np.float32))


@pytest.mark.parametrize("kwargs,match", [
    ({"task": "fly"}, "unknown task 'fly'"),
    ({"max_episode_steps": 0}, "max_episode_steps must be an integer >= 1"),
    ({"max_episode_steps": 10.5}, "max_episode_steps"),
    ({"max_episode_steps": True}, "max_episode_steps"),
    ({"warmup_steps": -1}, "warmup_steps must be an integer >= 0"),
    ({"render_mode": "human"}, "render_mode"),
    ({"track": "4"}, "unknown track '4'"),
    ({"track": "1", "track_seed": 3}, "track_seed only applies"),
    ({"track": "random", "track_seed": -2}, "track_seed"),
])
def test_bad_kwargs_raise_value_error(kwargs, match):
    with pytest.raises(ValueError, match=match):
        L2DEnv(**kwargs)
    # gymnasium.make keeps max_episode_steps for TimeLimit and maps "human" to a wrapper
    if set(kwargs) <= {"task", "warmup_steps", "track_seed"}:
        with pytest.raises(ValueError, match=match):
            gymnasium.make("L2D-Random-v0", **kwargs)


def test_reset_options_are_refused():
    env = L2DEnv(track="1")
    env.reset(options={})
    with pytest.raises(ValueError, match="options"):
        env.reset(options={"start": 0})


def test_the_env_leaves_the_users_root_logger_alone():
    """donkeycar's import calls logging.basicConfig(INFO); a gymnasium user's program keeps
    the root logger it had (a fresh process: donkeycar is imported only once)."""
    code = ("import logging, gymnasium as gym, donkey_l2d.envs\n"
            "env = gym.make('L2D-Track1-v0'); env.reset(seed=0)\n"
            "root = logging.getLogger(); print(root.level, len(root.handlers))")
    env = {k: v for k, v in os.environ.items() if k != "LOGLEVEL"}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         env=env, check=True, timeout=120).stdout.split()
    assert out == [str(logging.WARNING), "0"]
