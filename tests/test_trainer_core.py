"""The trainer's work without the network: store, train, checkpoint, resume, reject."""

import shutil

import pytest
from example_episodes import drive_tubs, episode_message

from donkey_l2d.agents import PolicyContext, make_policy
from donkey_l2d.protocol.episode_archive import pack_episode
from donkey_l2d.protocol.weights import unpack_weights
from donkey_l2d.tasks import get_task
from donkey_l2d.trainer.core import TrainerCore

_msg = episode_message


@pytest.fixture(scope="module")
def tubs(tmp_path_factory):
    return drive_tubs(tmp_path_factory.mktemp("car"))


def test_episode_in_weights_out(tubs, tmp_path):
    core = TrainerCore("example", tmp_path)
    first = unpack_weights(core.weights_message(), expected_agent="example")[0]
    assert first.policy_version == 0
    out = core.handle_episode(_msg(tubs[0]), car_id="car1")
    assert out.ack.status == "stored" and out.weights is not None
    header, tensors = unpack_weights(out.weights, expected_agent="example")
    assert header.policy_version == 1
    policy = make_policy("example", PolicyContext(task=get_task("steer")))
    unpack_weights(out.weights, expected_spec=policy.spec())  # the car accepts them
    assert (tmp_path / "episodes" / tubs[0].name / "manifest.json").exists()
    assert core.handle_episode(_msg(tubs[0]), car_id="car1").ack.status == "duplicate"
    assert core.policy_version == 1  # a duplicate trains nothing


def test_bad_messages_change_nothing(tubs, tmp_path):
    core = TrainerCore("example", tmp_path)
    before = sorted(p.name for p in (tmp_path / "episodes").iterdir())
    for bad in (b"garbage", b"", _msg(tubs[0])[:-10]):
        out = core.handle_episode(bad)
        assert out.ack.status == "rejected" and out.weights is None and out.ack.reason
    wrong_agent = pack_episode(tubs[0], car_id="car1", agent="sac", policy_version=0)
    assert "agent" in core.handle_episode(wrong_agent).ack.reason
    assert core.handle_episode(_msg(tubs[0]), car_id="car2").ack.status == "rejected"
    assert sorted(p.name for p in (tmp_path / "episodes").iterdir()) == before
    assert core.policy_version == 0 and core.index == []


def test_restart_resumes_from_checkpoint_and_replay(tubs, tmp_path):
    core = TrainerCore("example", tmp_path)
    for tub in tubs[:2]:
        core.handle_episode(_msg(tub))
    weights = core.learner.policy_weights()
    again = TrainerCore("example", tmp_path)
    assert again.policy_version == 2 and again.index == core.index
    assert again.total_steps == core.total_steps
    assert all((again.learner.policy_weights()[k] == v).all() for k, v in weights.items())
    assert again.handle_episode(_msg(tubs[0])).ack.status == "duplicate"
    assert again.handle_episode(_msg(tubs[2])).ack.status == "stored"
    assert again.policy_version == 3


def test_crash_between_store_and_checkpoint_is_undone(tubs, tmp_path):
    core = TrainerCore("example", tmp_path)
    core.handle_episode(_msg(tubs[0]))
    # as if killed after unpacking the next episode but before its checkpoint
    shutil.copytree(tubs[1], tmp_path / "episodes" / tubs[1].name)
    (tmp_path / "checkpoint.tmp-999").mkdir()
    again = TrainerCore("example", tmp_path)
    assert not (tmp_path / "episodes" / tubs[1].name).exists()
    assert not (tmp_path / "checkpoint.tmp-999").exists()
    assert again.handle_episode(_msg(tubs[1])).ack.status == "stored"  # the re-send is accepted


def test_data_dir_of_another_agent_is_refused(tubs, tmp_path):
    core = TrainerCore("example", tmp_path)
    core.handle_episode(_msg(tubs[0]))
    state = (tmp_path / "checkpoint" / "state.json")
    state.write_text(state.read_text().replace('"agent": "example"', '"agent": "sac"'))
    with pytest.raises(ValueError, match="agent 'sac'"):
        TrainerCore("example", tmp_path)


def test_a_stop_request_ends_training_within_one_update(tubs, tmp_path):
    """SIGTERM sets the service's stop flag: the episode's remaining updates are skipped, and
    what was trained is stored and checkpointed whole (the service then exits)."""
    core = TrainerCore("example", tmp_path / "data", updates=50)
    asked = []
    core.should_stop = lambda: len(asked) >= 3 or asked.append(1) is not None
    out = core.handle_episode(_msg(tubs[0]), car_id="car1")
    assert out.ack.status == "stored" and out.weights is not None and len(asked) == 3
    again = TrainerCore("example", tmp_path / "data")
    assert again.index == core.index and again.policy_version == core.policy_version == 1


@pytest.mark.parametrize("agent", ["sac", "dreamer"])
def test_the_learners_stop_between_updates(tubs, agent):
    from donkey_l2d.agents import make_learner
    from donkey_l2d.tubs import load_episode

    learner = make_learner(agent, get_task("steer"))
    learner.add_episode(load_episode(tubs[0], get_task("steer")))
    asked = []
    out = learner.train(updates=40, stop=lambda: len(asked) >= 2 or asked.append(1) is not None)
    assert out["train/updates"] == 2.0 and learner.policy_version == 1


def test_the_service_stops_training_when_it_is_told_to_stop(tmp_path):
    from donkey_l2d.trainer.service import TrainerService

    core = TrainerCore("example", tmp_path / "data")
    service = TrainerService(core, "mqtt://127.0.0.1:1")
    assert not core.should_stop()
    service.stopped.set()  # what SIGTERM/SIGINT do
    assert core.should_stop()


def test_an_episode_counts_as_driven_before_it_is_trained_on(tubs, tmp_path):
    """The demo ends once the car has driven a full episode, not a minute of training later:
    the core lists an accepted episode before its updates start."""
    from donkey_l2d.demo import full_driven

    core = TrainerCore("example", tmp_path / "data")
    seen = []
    train = core.learner.train

    def watching(*args, **kwargs):
        seen.append((list(core.received), len(core.history)))
        return train(*args, **kwargs)
    core.learner.train = watching  # type: ignore[method-assign]
    out = core.handle_episode(episode_message(tubs[0]), car_id="car1")
    assert out.ack.status == "stored"
    [(received, trained)] = seen
    assert [r["episode_id"] for r in received] == [out.ack.episode_id] and trained == 0
    assert len(core.history) == 1
    assert full_driven(core) is None  # a 60-step episode is no full one
    core.received[-1]["return"] = 1000.0
    assert full_driven(core) == "first full episode"
    bad = core.handle_episode(b"garbage", car_id="car1")
    assert bad.ack.status == "rejected" and len(core.received) == 1  # refused: not driven
