"""Episodes become donkeycar tubs, published atomically; donkeycar's own Tub reads them."""

import numpy as np
import pytest

from donkey_l2d import channels as ch
from donkey_l2d._donkeycar import import_donkeycar
from donkey_l2d.parts.episode import EpisodeManager
from donkey_l2d.parts.recorder import PARTIAL_PREFIX, EpisodeRecorder

import_donkeycar()
from donkeycar.parts.tub_v2 import Tub  # noqa: E402

IMG = np.full((120, 160, 3), 40, np.uint8)


def _drive(manager, recorder, steps, disengage_at=None):
    for k in range(steps):
        out = manager.run(disengaged=(k == disengage_at), speed=0.5)
        state, driving, step, reward, terminal, truncated, eid = out
        recorder.run(state, step, reward, terminal, truncated, eid, IMG, 0.5, 0.1 * k, 0.0,
                     1.57, 0.2, 0.5, 0.19, 3)


def _read(path):
    tub = Tub(str(path), read_only=True)
    records = list(tub)
    tub.close()
    return tub, records


def test_one_tub_per_episode_with_aligned_rewards(tmp_path):
    m = EpisodeManager(warmup_steps=2, auto_start=True, max_episodes=2)
    rec = EpisodeRecorder(tmp_path, metadata={"car_id": "car7"})
    _drive(m, rec, 2 + 8, disengage_at=9)  # warm-up, then 7 actions and a disengagement
    _drive(m, rec, 1 + 2 + 5, disengage_at=None)  # next episode, unfinished
    assert len(rec.finished) == 1
    tub, records = _read(rec.finished[0])
    assert len(records) == 7
    assert [r[ch.EPISODE_STEP] for r in records] == list(range(7))
    assert [r[ch.REWARD] for r in records] == [1.0] * 6 + [-10.0]
    assert [r[ch.TERMINAL] for r in records] == [False] * 6 + [True]
    assert not any(r[ch.TRUNCATED] for r in records)
    assert records[0][ch.POLICY_VERSION] == 3 and records[0][ch.PILOT_SPEED] == 0.5
    assert tub.manifest.metadata["car_id"] == "car7"
    assert tub.manifest.metadata["episode_id"] == m.history[0]["episode_id"]
    # the unfinished episode exists only as a hidden partial folder
    partial = list(tmp_path.glob(PARTIAL_PREFIX + "*"))
    assert len(partial) == 1
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith("episode-")] == \
        [rec.finished[0].name]
    rec.shutdown()


def test_shutdown_drops_the_unfinished_episode_and_restart_cleans_up(tmp_path):
    m = EpisodeManager(warmup_steps=0, auto_start=True)
    rec = EpisodeRecorder(tmp_path)
    _drive(m, rec, 5)
    assert list(tmp_path.glob(PARTIAL_PREFIX + "*"))
    rec.shutdown()
    assert not list(tmp_path.glob(PARTIAL_PREFIX + "*"))
    (tmp_path / f"{PARTIAL_PREFIX}crashed").mkdir()  # as if the car lost power
    EpisodeRecorder(tmp_path)
    assert not list(tmp_path.glob(PARTIAL_PREFIX + "*"))


def test_truncated_episode_and_image_round_trip(tmp_path):
    m = EpisodeManager(warmup_steps=0, auto_start=True, max_steps=4)
    rec = EpisodeRecorder(tmp_path)
    _drive(m, rec, 6)  # the start loop, 4 actions, the end
    _, records = _read(rec.finished[0])
    assert len(records) == 4 and records[-1][ch.TRUNCATED] and not records[-1][ch.TERMINAL]
    from PIL import Image

    img = np.asarray(Image.open(rec.finished[0] / "images" / records[0][ch.CAM_IMAGE]))
    assert img.shape == (120, 160, 3) and abs(int(img.mean()) - 40) <= 2


@pytest.mark.parametrize("n", [1])
def test_reward_for_last_action_comes_with_the_end(tmp_path, n):
    m = EpisodeManager(warmup_steps=0, auto_start=True)
    rec = EpisodeRecorder(tmp_path)
    _drive(m, rec, n + 2, disengage_at=n + 1)
    _, records = _read(rec.finished[0])
    assert [r[ch.REWARD] for r in records] == [-10.0]


def test_a_finished_episode_tub_is_not_kept_in_memory(tmp_path):
    """donkeycar's Manifest registers an atexit hook per Tub that keeps it alive: a car that
    records (or a trainer that reads) thousands of episodes grew ~40 KB per episode."""
    import gc
    import weakref

    from donkey_l2d.tubs import read_tub

    rec = EpisodeRecorder(tmp_path)
    img = np.zeros((120, 160, 3), np.uint8)
    rec.run("driving", 0, None, False, False, "a" * 32, img, 0.5, 0, 0, 0, 0.0, 0.5, 0.2, 1)
    manifest = weakref.ref(rec.tub.manifest)
    rec.run("ended", -1, 1.0, False, True, "a" * 32, img, 0.5, 0, 0, 0, 0.0, 0.5, 0.2, 1)
    (tub,) = rec.finished
    read_tub(tub)
    gc.collect()
    assert manifest() is None
