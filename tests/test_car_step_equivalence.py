"""The car and the gymnasium env run one car step (``vehicle.add_car_step``): the same seed and
the same actions give the car's tub records and the env's transitions, frame for frame.

The car is a folder made from the l2d template, driven by ``manage.py drive --sim`` with the
random policy seeded by SIM_SEED; the env replays that policy (``RandomPolicy(SIM_SEED)``)
from ``reset(seed=SIM_SEED)`` with the template's defaults (track 1, the room look, 20
warm-up steps), then ``reset()`` for the car's next episode. Record k holds observation o_k
and the action taken on it, and the env's step k returns what that action earned, so they
line up one to one.
"""

import io
import subprocess
import sys

import numpy as np
from PIL import Image

from donkey_l2d import channels as ch
from donkey_l2d._donkeycar import import_donkeycar
from donkey_l2d.agents.simple import RandomPolicy
from donkey_l2d.carfolder import create_car
from donkey_l2d.envs import L2DEnv

import_donkeycar()
from donkeycar.parts.tub_v2 import Tub  # noqa: E402

SEED = 3
EPISODES = 2
WARMUP_STEPS = 20  #: the template's L2D_WARMUP_STEPS


def _car_episodes(tmp_path):
    """[(tub folder, records)] of the episodes of ``manage.py drive --sim --model random``."""
    car = create_car(tmp_path / "mycar", quiet=True)
    (car / "myconfig.py").write_text(f"SIM_SEED = {SEED}\n")
    res = subprocess.run([sys.executable, "manage.py", "drive", "--sim", "--model=random",
                          f"--episodes={EPISODES}"], cwd=car, capture_output=True, text=True,
                         timeout=120)
    assert res.returncode == 0, res.stderr
    episodes = []
    for tub_dir in (car / "data").glob("episode-*"):
        tub = Tub(str(tub_dir), read_only=True)
        episodes.append((tub_dir, list(tub)))
        tub.close()
    return sorted(episodes, key=lambda e: e[1][0]["_timestamp_ms"])


def _env_episodes():
    """[(observations o_0..o_N, actions, transitions)] of the env's episodes, one policy."""
    env = L2DEnv(track="1", warmup_steps=WARMUP_STEPS)
    policy = RandomPolicy(SEED)
    episodes = []
    for e in range(EPISODES):
        obs, _ = env.reset(seed=SEED if e == 0 else None)
        state = policy.initial_state()
        seen, actions, steps = [obs], [], []
        while not steps or not (steps[-1][1] or steps[-1][2]):
            action, state = policy.act(obs["image"], float(obs["speed"][0]), state)
            obs, reward, terminated, truncated, info = env.step(action)
            seen.append(obs)
            actions.append(action)
            steps.append((reward, terminated, truncated, info))
        episodes.append((seen, actions, steps))
    return episodes


def _jpeg(image: np.ndarray) -> bytes:
    """The frame as donkeycar's tub writes it (PIL's JPEG defaults)."""
    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="JPEG")
    return buf.getvalue()


def _assert_same_episode(tub_dir, records, seen, actions, steps):
    assert len(records) == len(steps) > 5
    assert records[-1][ch.TERMINAL] and steps[-1][1]  # a whole episode, ended by the detector
    for k, (record, obs, action, (reward, terminated, truncated, info)) in enumerate(
            zip(records, seen[:-1], actions, steps, strict=True)):
        where = f"{tub_dir.name} record {k}"
        assert (tub_dir / "images" / record[ch.CAM_IMAGE]).read_bytes() == \
            _jpeg(obs["image"]), where
        assert np.float32(record[ch.SPEED]) == obs["speed"][0], where
        assert record[ch.PILOT_ANGLE] == min(max(action[0], -1.0), 1.0), where
        assert (record[ch.USER_ANGLE], record[ch.USER_THROTTLE], record[ch.PILOT_SPEED]) == \
            (info["angle"], info["throttle"], info["pilot/speed"]), where
        assert (record[ch.REWARD], record[ch.TERMINAL], record[ch.TRUNCATED]) == \
            (reward, terminated, truncated), where
        assert record[ch.EPISODE_STEP] == info["l2d/step"] == k
    assert sum(abs(r[ch.USER_THROTTLE]) for r in records) > 0  # it drove, not stood


def test_manage_py_drive_and_the_env_give_the_same_episodes(tmp_path):
    car, env = _car_episodes(tmp_path), _env_episodes()
    assert len(car) == len(env) == EPISODES
    for (tub_dir, records), (seen, actions, steps) in zip(car, env, strict=True):
        _assert_same_episode(tub_dir, records, seen, actions, steps)
