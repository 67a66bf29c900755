"""The car imports no training code and no broker server (issue #11, finding 9): on a Pi 4
every module is start-up time and memory. The car of each learning agent is built in a fresh
process, as ``manage.py drive --sim --broker ...`` builds it, and its modules are checked."""

import json
import re
import subprocess
import sys

import pytest

from donkey_l2d.agents import get_agent, make_learner, policy_names
from donkey_l2d.agents.base import Learner
from donkey_l2d.bench.startup import car_process
from donkey_l2d.cli import main
from donkey_l2d.tasks import get_task

#: the trainer, the benchmarks, the learners (their base too) and their replays, imitation's
#: offline trainer
TRAINING = re.compile(r"donkey_l2d\.(trainer|bench|agents\.torch_learner"
                      r"|agents\.\w+\.(learner|replay)"
                      r"|agents\.imitation\.(train|data|config|cli))(\.|$)")
#: a broker server, training logs and plots, progress bars, the benchmarks' cluster engine
THIRD_PARTY = ("amqtt", "tensorboard", "matplotlib", "tqdm", "ray")

LEARNING = [name for name in policy_names() if get_agent(name).make_learner is not None]


def _torch_modules() -> set[str]:
    """What ``import torch`` alone loads: torch.hub imports tqdm whenever it is installed, so
    the car cannot help having it."""
    code = "import json, sys, torch; print(json.dumps(sorted(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout
    return set(json.loads(out))


def _training_modules(modules: list[str]) -> list[str]:
    torch_own = _torch_modules()
    return [m for m in modules if TRAINING.match(m)
            or (m.split(".")[0] in THIRD_PARTY and m not in torch_own)]


def test_the_learning_cars_import_no_training_code_and_no_broker(embedded_broker):
    assert {"dreamer", "sac", "sac-pixels"} <= set(LEARNING)
    car = car_process(LEARNING, embedded_broker.url)
    assert "donkey_l2d.parts.link" in car["modules"]  # the link was built...
    assert _training_modules(car["modules"]) == []  # ...without what the car never runs


def test_a_learning_agent_still_makes_its_learner_by_name():
    for agent in ("dreamer", "sac-pixels"):
        assert isinstance(make_learner(agent, get_task("steer")), Learner)


def test_bench_startup_prints_one_json_line(capsys):
    assert main(["bench", "startup", "--runs", "1", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["bench"] == "startup" and result["agent"] == "dreamer" and result["runs"] == 1
    assert result["built_s"] > 0 and result["peak_rss_mib"] > 0 and result["modules"] > 100


def test_bench_startup_refuses_zero_runs(capsys):
    assert main(["bench", "startup", "--runs", "0"]) == 2
    assert "--runs must be >= 1" in capsys.readouterr().err


def test_a_car_driving_a_policy_without_torch_never_imports_torch():
    """Registering every agent must not load torch: a random or expert car on a Pi then
    starts a second faster and ~30 MB smaller."""
    car = car_process(["random", "expert"])
    assert not [m for m in car["modules"] if m.split(".")[0] == "torch"]


@pytest.mark.parametrize("package", ["donkey_l2d.agents", "donkey_l2d.envs",
                                     "donkey_l2d.parts", "donkey_l2d.sim"])
def test_each_public_name_imports(package):
    """What ``__all__`` promises is there, typed (py.typed ships beside the package)."""
    import importlib
    from pathlib import Path

    module = importlib.import_module(package)
    assert module.__all__ and all(getattr(module, name) is not None for name in module.__all__)
    assert (Path(importlib.import_module("donkey_l2d").__file__).parent / "py.typed").is_file()
