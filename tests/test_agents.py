"""The agent contracts (agents/base.py), checked for every registered agent: the weights a
learner publishes are exactly what the car's policy of the same preset and task expects,
and every policy drives from its initial state with the state it hands back."""

import pytest

from donkey_l2d.agents import PolicyContext, get_agent, make_learner, make_policy, policy_names
from donkey_l2d.agents.base import AgentConfig, TrainablePolicy
from donkey_l2d.agents.canary import check_policy
from donkey_l2d.tasks import TASKS, get_task

LEARNING = [name for name in policy_names() if get_agent(name).make_learner is not None]


@pytest.mark.parametrize("agent", LEARNING)
def test_every_preset_and_task_publishes_the_spec_its_car_policy_expects(agent):
    """Network sizes are set in the config alone: a car built with the trainer's preset
    takes the trainer's weights, for every preset of every agent and every task (networks
    built at their presets' sizes, nothing trained)."""
    config = make_learner(agent, get_task("steer")).config
    assert isinstance(config, AgentConfig)
    checked = []
    for preset in type(config).preset_names():
        for task in map(get_task, TASKS):
            learner = make_learner(agent, task, preset=preset)
            policy = make_policy(agent, PolicyContext(task=task, preset=preset))
            assert isinstance(policy, TrainablePolicy)
            assert learner.policy_spec() == policy.spec(), (preset, task.name)
            checked.append((preset, task.name))
    assert len(checked) == len(config.preset_names()) * len(TASKS) >= 2


@pytest.mark.parametrize("agent", sorted(set(policy_names()) - {"expert"}))  # expert: sim only
def test_every_policy_drives_from_its_initial_state(agent):
    for task in map(get_task, TASKS):
        for deterministic in (False, True):
            check_policy(make_policy(agent, PolicyContext(task=task, deterministic=deterministic)))


def test_configs_share_one_preset_and_hash_vocabulary():
    from donkey_l2d.agents.example import ExampleConfig

    config = ExampleConfig.preset(None, batch=16)
    assert config.batch == 16 and ExampleConfig.preset_names() == ["default"]
    assert config.hash() != ExampleConfig().hash() == ExampleConfig.preset("default").hash()
    assert config.to_dict()["batch"] == 16
    with pytest.raises(ValueError, match="unknown example preset 'nope'; choose one of: default"):
        ExampleConfig.preset("nope")
    with pytest.raises(ValueError, match="ExampleConfig has no field"):
        ExampleConfig.preset(None, nope=1)


def test_set_fields_parse_as_their_own_types_with_one_clear_error_each():
    from donkey_l2d.agents.base import parse_set
    from donkey_l2d.agents.dreamer.config import DreamerConfig

    texts = parse_set(["actor_entropy=3e-4", "imag_starts = none", "max_updates=70",
                       "device=cpu"])
    got = DreamerConfig.parse_overrides(texts)
    assert got == {"actor_entropy": 3e-4, "imag_starts": None, "max_updates": 70,
                   "device": "cpu"}
    assert type(got["max_updates"]) is int and type(got["actor_entropy"]) is float
    assert DreamerConfig.preset("cpu", **got).actor_entropy == 3e-4
    with pytest.raises(ValueError, match="write FIELD=VALUE"):
        parse_set(["actor_entropy"])
    with pytest.raises(ValueError, match="--set nope: DreamerConfig has no such field"):
        DreamerConfig.parse_overrides({"nope": "1"})
    with pytest.raises(ValueError, match=r"--set max_updates=1.5: not a int or none"):
        DreamerConfig.parse_overrides({"max_updates": "1.5"})
    with pytest.raises(ValueError, match=r"--set actor_entropy=x: not a float"):
        DreamerConfig.parse_overrides({"actor_entropy": "x"})


def test_a_set_field_reaches_the_learner_and_one_that_resizes_the_networks_is_refused(tmp_path):
    from donkey_l2d.trainer.core import TrainerCore

    core = TrainerCore("dreamer", tmp_path / "a", overrides={"actor_entropy": "1e-3"})
    assert core.learner.config.actor_entropy == 1e-3
    with pytest.raises(ValueError, match="--set hidden: a car builds its policy from the "
                       "preset alone.*actor.net.0.bias has shape"):
        TrainerCore("dreamer", tmp_path / "b", overrides={"hidden": "100"})
