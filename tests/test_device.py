"""Where the learners train: ``--device auto|cpu|cuda``. The CUDA tests run where torch sees a
GPU and skip elsewhere; without one, asking for CUDA is one clear error."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from donkey_l2d.agents import make_learner
from donkey_l2d.agents.torch_utils import pick_device
from donkey_l2d.bench.agent_speed import synthetic_episode
from donkey_l2d.cli import main
from donkey_l2d.trainer import service

cuda = pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA device here")
no_cuda = pytest.mark.skipif(torch.cuda.is_available(), reason="a CUDA device is here")


def test_cpu_and_auto_pick_a_device():
    assert pick_device("cpu").type == "cpu"
    assert pick_device("auto").type == ("cuda" if torch.cuda.is_available() else "cpu")
    with pytest.raises(ValueError, match="device must be one of auto, cpu, cuda"):
        pick_device("tpu")


@no_cuda
def test_cuda_without_a_gpu_is_one_clear_error(tmp_path, capsys):
    with pytest.raises(ValueError, match="device 'cuda': torch .* use --device cpu"):
        make_learner("dreamer", "steer", device="cuda")
    code = service.main(["--agent", "dreamer", "--broker", "mqtt://127.0.0.1:1",
                         "--data-dir", str(tmp_path / "d"), "--device", "cuda"])
    err = capsys.readouterr().err
    assert code != 0 and "device 'cuda'" in err and "Traceback" not in err
    assert main(["bench", "updates", "--agent", "sac", "--device", "cuda"]) == 2
    assert "device 'cuda'" in capsys.readouterr().err
    assert main(["bench", "gpu"]) == 2
    assert "nothing to check" in capsys.readouterr().err


def test_example_agent_refuses_cuda():
    with pytest.raises(ValueError, match="CPU only"):
        make_learner("example", "steer", device="cuda")


@pytest.mark.parametrize("agent", ["dreamer", "sac"])
def test_explicit_cpu_trains_on_the_cpu(agent):
    learner = make_learner(agent, "steer", device="cpu")
    assert learner.device.type == "cpu"  # type: ignore[attr-defined]


@cuda
@pytest.mark.parametrize("agent, preset", [("dreamer", "cpu"), ("dreamer", "paper"),
                                           ("sac", None), ("sac-pixels", None)])
def test_learners_train_on_cuda(agent, preset, tmp_path):
    learner = make_learner(agent, "steer", preset=preset, device="cuda")
    assert learner.device.type == "cuda"  # type: ignore[attr-defined]
    learner.add_episode(synthetic_episode(120, seed=2))
    metrics = learner.train(updates=2)
    assert metrics["train/updates"] == 2 and all(np.isfinite(v) for v in metrics.values())
    weights = learner.policy_weights()
    assert all(w.dtype == np.float32 and np.isfinite(w).all() for w in weights.values())
    learner.save(tmp_path / "ckpt")  # type: ignore[attr-defined]
    again = make_learner(agent, "steer", preset=preset, device="cuda")
    again.load(tmp_path / "ckpt")  # type: ignore[attr-defined]
    for k, w in again.policy_weights().items():
        np.testing.assert_array_equal(w, weights[k])
