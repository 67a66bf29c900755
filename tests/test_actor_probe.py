"""``bench actor-probe``: a Dreamer run's last episodes through its own actor and world model."""

import json

import numpy as np
import pytest

from donkey_l2d import cli
from donkey_l2d.bench.actor_probe import FIRST_STEERING, probe_run, trainer_dir
from donkey_l2d.trainer.loop import LoopConfig, run_loop


@pytest.fixture(scope="module")
def dreamer_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("run")
    result = run_loop(LoopConfig(agent="dreamer", episodes=2, episode_steps=60, warmup_steps=2,
                                 updates=1, stop_at_full=False, threads=1,
                                 overrides={"actor_entropy": "1e-3"}), out)
    return out, result


def test_it_reads_the_runs_last_episodes_as_the_car_drove_them(dreamer_run):
    out, loop = dreamer_run
    result = probe_run(out, episodes=1)
    assert result["episodes_in_replay"] == 2 and result["policy_version"] == 2
    # the learner rebuilt as the run trained it: its preset and --set fields, from the checkpoint
    assert (result["preset"], result["set"]) == ("cpu", {"actor_entropy": "0.001"})
    (p,) = result["probed"]
    last = loop.episodes[-1]
    assert p["steps"] == last["steps"] and p["terminal"] == last["terminal"]
    n = p["steps"]
    for key in ("steering_taken", "steering_mean_pre_tanh", "tanh_slope", "continue_predicted",
                "value"):
        assert len(p[key]) == n and all(np.isfinite(p[key]))
    # the same steering the car's tub holds, counted the same way as the stuck detector
    assert p["saturated_taken"] == last["saturated_steering"]
    assert all(0 < c < 1 for c in p["continue_predicted"])
    np.testing.assert_allclose(p["tanh_slope"], 1 - np.tanh(p["steering_mean_pre_tanh"]) ** 2,
                               atol=2e-3)
    for by in p["imagined_return_by_first_steering"].values():
        assert list(by) == [str(a) for a in FIRST_STEERING] and all(map(np.isfinite, by.values()))


def test_cli_writes_the_json_beside_the_run(dreamer_run, capsys):
    out, _ = dreamer_run
    assert cli.main(["bench", "actor-probe", "--run", str(out), "--episodes", "2"]) == 0
    text = capsys.readouterr().out
    assert "episode -2:" in text and "episode -1:" in text and "imagined return" in text
    saved = json.loads((out / "actor_probe.json").read_text())
    assert len(saved["probed"]) == 2


def test_a_folder_without_a_run_is_one_clear_error(tmp_path):
    with pytest.raises(ValueError, match="no trainer checkpoint there"):
        trainer_dir(tmp_path)


def test_a_run_of_another_agent_is_refused(tmp_path):
    run_loop(LoopConfig(episodes=1, episode_steps=40, warmup_steps=2, stop_at_full=False),
             tmp_path)
    with pytest.raises(ValueError, match="agent 'example'; the probe reads Dreamer runs"):
        probe_run(tmp_path)


def test_task3s_speed_output_is_probed_as_the_steering_is():
    """A speed mode near, not at, its minimum (tanh(-1.6) = -0.92) with exploration noise
    clipped at the bound: the steps taken at the bound are counted, the mode's are not."""
    import torch

    from donkey_l2d.bench.actor_probe import _speed_of

    taken = torch.tensor([-1.0, -1.0, -0.8, -0.95])
    got = _speed_of(taken, torch.full((4,), -1.6), torch.full((4,), 0.5))
    assert got["speed_saturated_taken"] == 0.5 and got["speed_saturated_mode"] == 0.0
    assert got["speed_mean_pre_tanh"] == [-1.6] * 4 and got["speed_taken"][2] == -0.8
