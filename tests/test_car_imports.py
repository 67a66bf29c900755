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


#: what runs on the car: its parts and loops, the sim that stands in for its hardware, the
#: wire, and each agent's inference half (its registry's lazy learner imports are covered by
#: the fresh-process test above, which builds the car as manage.py does)
CAR_MODULES = re.compile(
    r"donkey_l2d\.(parts|sim|protocol|vehicle|car_io|manual_drive|safe_stop|hardware|config"
    r"|channels|episode_state|tubs|preprocess|tasks|mqtt_client|carfolder|_donkeycar"
    r"|agents\.(base|trust|canary|simple|example)|agents\.\w+\.(policy|networks|network))"
    r"(\.|$)")
#: pictures of finished runs (the workstation's reports and the demo's)
NOT_CAR = ("donkey_l2d.sim.report", "donkey_l2d.sim.expert_laps")
#: the trainer, the benchmarks, the commands, the demo and the learners
OFF_CAR = re.compile(r"donkey_l2d\.(trainer|bench|cli|demo|agents\.torch_learner"
                     r"|agents\.\w+\.(learner|replay|train|data|cli))(\.|$)")


def _module_name(path, root):
    parts = list(path.relative_to(root.parent).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path, name):
    """Every module ``path`` imports, at the top or inside a function (the lazy imports a
    fresh car process never runs are still on the car's path the day something calls them)."""
    import ast

    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            yield from (alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package.split(".")[: len(package.split(".")) - node.level + 1]
            module = ".".join(base + [node.module or ""]).strip(".") if node.level else node.module
            yield module
            yield from (f"{module}.{alias.name}" for alias in node.names)


def test_no_car_module_imports_the_trainer_benchmarks_or_tools_even_lazily():
    from pathlib import Path

    import donkey_l2d

    root = Path(donkey_l2d.__file__).parent
    car = {}
    for path in sorted(root.rglob("*.py")):
        name = _module_name(path, root)
        if CAR_MODULES.match(name) and not name.startswith(NOT_CAR):
            car[name] = path
    assert {"donkey_l2d.parts.link", "donkey_l2d.vehicle", "donkey_l2d.sim.world",
            "donkey_l2d.agents.dreamer.policy"} <= set(car)
    offending = {name: sorted({m for m in _imports(path, name) if OFF_CAR.match(m)
                               or m.split(".")[0] in THIRD_PARTY})
                 for name, path in car.items()}
    assert {name: found for name, found in offending.items() if found} == {}
