"""The trainer's continuous schedule (``--continuous``, for TRAIN_WHILE_DRIVING cars): episodes
in at once, the same updates as the alternating schedule worked off in chunks, weights after
each chunk, an ack once an episode's share is trained, at most ``train_ahead`` more."""

import json
import math

import numpy as np
import pytest
from example_episodes import drive_tubs, episode_message

from donkey_l2d.protocol.weights import unpack_weights
from donkey_l2d.trainer.core import TrainerCore

UPDATES = 10  # the example agent's schedule: 10 updates after each episode


@pytest.fixture(scope="module")
def tubs(tmp_path_factory):
    return drive_tubs(tmp_path_factory.mktemp("car"))


def _core(path, **kw):
    return TrainerCore("example", path, continuous=True, **kw)


def _work_off(core, max_s=None):
    """Chunks until nothing is owed; every chunk's (updates, weights version, acks)."""
    chunks = []
    while core.owed:
        chunk = core.train_chunk(max_s)
        version = None if chunk.weights is None else \
            unpack_weights(chunk.weights, expected_agent="example")[0].policy_version
        chunks.append((chunk.updates, version, [o.ack.status for o in chunk.outcomes]))
    return chunks


def test_an_episode_is_stored_at_once_and_acked_once_its_updates_are_trained(tubs, tmp_path):
    core = _core(tmp_path)
    out = core.handle_episode(episode_message(tubs[0]), car_id="car1")
    assert out.ack is None and out.weights is None and core.policy_version == 0
    assert core.index == [core.owed[0].episode_id] and core.updates_due == UPDATES
    assert core.wants_training()
    # a re-send while it is owed is not acked (the car would drive ahead of its trainer)
    assert core.handle_episode(episode_message(tubs[0]), car_id="car1").ack is None
    chunk = core.train_chunk()
    assert chunk.updates == UPDATES and core.updates_done == UPDATES and not core.owed
    [out] = chunk.outcomes
    assert (out.ack.status, out.car_id, out.steps) == ("stored", "car1", core.total_steps)
    assert unpack_weights(chunk.weights, expected_agent="example")[0].policy_version == 1
    assert [h["episode_id"] for h in core.history] == [out.ack.episode_id]
    assert core.handle_episode(episode_message(tubs[0]), car_id="car1").ack.status == \
        "duplicate"


def test_chunks_publish_weights_at_a_steady_cadence(tubs, tmp_path):
    """A chunk ends after ``max_s`` (after one update at least): with 0 s every update is a
    chunk, a new version each, and the ack comes with the episode's last update."""
    core = _core(tmp_path)
    core.handle_episode(episode_message(tubs[0]), car_id="car1")
    chunks = _work_off(core, max_s=0.0)
    assert [c[0] for c in chunks] == [1] * UPDATES
    assert [c[1] for c in chunks] == list(range(1, UPDATES + 1))
    assert [c[2] for c in chunks] == [[]] * (UPDATES - 1) + [["stored"]]


def test_it_trains_ahead_of_the_schedule_by_at_most_its_share(tubs, tmp_path):
    """Nothing owed: train on, up to train_ahead of the schedule's total; an episode that
    comes after is acked for the updates already done (never fewer than its schedule)."""
    core = _core(tmp_path, train_ahead=0.5)
    for tub in tubs[:2]:
        core.handle_episode(episode_message(tub), car_id="car1")
    _work_off(core)
    assert core.updates_done == 2 * UPDATES and core.wants_training()
    ahead = core.train_chunk()
    assert ahead.updates == UPDATES and ahead.weights is not None and not ahead.outcomes
    assert core.updates_done == math.floor(2 * UPDATES * 1.5) and not core.wants_training()
    assert core.train_chunk().updates == 0  # at the cap: nothing
    core.handle_episode(episode_message(tubs[2]), car_id="car1")
    paid = core.train_chunk()
    assert paid.updates == 0 and paid.weights is None
    assert [o.ack.status for o in paid.outcomes] == ["stored"]
    assert core.updates_done >= core.updates_due == 3 * UPDATES


def test_without_train_ahead_it_trains_exactly_the_schedule(tubs, tmp_path):
    core = _core(tmp_path, train_ahead=0.0)
    for tub in tubs:
        core.handle_episode(episode_message(tub), car_id="car1")
    _work_off(core)
    assert core.updates_done == core.updates_due == 3 * UPDATES and not core.wants_training()


def test_a_restart_keeps_acked_episodes_and_the_count_not_owed_ones(tubs, tmp_path):
    """The checkpoint holds only acked episodes: an owed one's car gets no ack and sends it
    again after the restart, which owes its updates again."""
    core = _core(tmp_path, train_ahead=0.0)
    core.handle_episode(episode_message(tubs[0]), car_id="car1")
    _work_off(core)
    core.handle_episode(episode_message(tubs[1]), car_id="car1")
    core.train_chunk(max_s=0.0)  # one update into its share, no ack
    state = json.loads((tmp_path / "checkpoint" / "state.json").read_text())
    assert len(state["index"]) == 1 and state["updates_due"] == UPDATES
    again = _core(tmp_path, train_ahead=0.0)
    assert again.index == core.index[:1] and again.updates_done == UPDATES
    assert not (tmp_path / "episodes" / tubs[1].name).exists()  # never acked: gone
    assert again.handle_episode(episode_message(tubs[1]), car_id="car1").ack is None
    [(updates, _, acks)] = _work_off(again)
    assert updates == UPDATES and acks == ["stored"]


def test_training_that_breaks_rejects_every_owed_episode_and_rolls_back(tubs, tmp_path):
    core = _core(tmp_path)
    core.handle_episode(episode_message(tubs[0]), car_id="car1")
    _work_off(core)
    good = core.weights_message()
    for tub in tubs[1:]:
        core.handle_episode(episode_message(tub), car_id="car1")
    train = core.learner.train

    def poisoned(updates=None, stop=None, progress=None):
        metrics = train(updates, stop, progress)
        core.learner.weights["W"][0, 0] = np.nan
        return metrics
    core.learner.train = poisoned
    chunk = core.train_chunk()
    assert chunk.weights is None and not core.owed
    assert [(o.ack.status, o.car_id) for o in chunk.outcomes] == [("rejected", "car1")] * 2
    assert all("policy tensor W holds NaN" in o.ack.reason for o in chunk.outcomes)
    assert sorted(p.name for p in (tmp_path / "quarantine").iterdir()) == \
        sorted(t.name for t in tubs[1:])
    assert len(core.index) == 1 and core.weights_message() == good
    assert (core.updates_due, core.updates_done) == (UPDATES, UPDATES)  # the checkpoint's


def test_the_trainer_option_is_checked(capsys, tmp_path):
    from donkey_l2d.trainer.service import main

    assert main(["--agent", "example", "--embedded-broker", "--continuous",
                 "--train-ahead", "-1", "--data-dir", str(tmp_path)]) == 2
    assert "--train-ahead -1.0: must be >= 0" in capsys.readouterr().err
