"""The suites on Ray (``bench task1|task2 --ray``, bench/ray_suite.py) against a real local Ray
of 2 CPUs, one session for the module: the same results as the sequential suite, Task 2
started from the Task 1 state the driver holds, a killed worker's run retried, an interrupted
suite resumed; and without Ray, one line saying how to install it."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from donkey_l2d.bench import task1, task2
from donkey_l2d.bench.suite import RAY_MISSING, RayOptions, RunKey
from donkey_l2d.cli import main

try:
    import ray
except ImportError:  # make test installs it (the test extra): these run in CI
    ray = None

needs_ray = pytest.mark.skipif(ray is None, reason="Ray is not installed: pip install '.[ray]'")

TINY = {"agents": ["example"], "tracks": ["1", "2"], "seeds": 2, "max_steps": 100}
ON_RAY = RayOptions(cpus_per_run=1)  #: two runs at a time on the 2-CPU session


@pytest.fixture(scope="module")
def marker(tmp_path_factory):
    """The file whose presence makes the next Ray task kill its own worker (DIE_ONCE)."""
    return tmp_path_factory.mktemp("die") / "die-once"


@pytest.fixture(scope="module")
def session(marker):
    from donkey_l2d.bench.ray_suite import DIE_ONCE

    ray.init(num_cpus=2, include_dashboard=False,
             runtime_env={"env_vars": {DIE_ONCE: str(marker)}})
    yield
    ray.shutdown()


@pytest.fixture(scope="module")
def suites(session, tmp_path_factory):
    """The tiny Task 1 suite run here and on Ray (2 tracks x 2 seeds, 100-step budgets)."""
    root = tmp_path_factory.mktemp("suites")
    logs: dict[str, list[str]] = {"seq": [], "ray": []}
    for name, on in (("seq", None), ("ray", ON_RAY)):
        task1.run_task1(**TINY, out=root / name / "out", work=root / name / "work",
                        progress=False, log=logs[name].append, ray=on)
    return root, logs


def _runs(out: Path, task: str = "task1") -> dict[str, dict]:
    return {p.stem: json.loads(p.read_text()) for p in (out / task / "runs").glob("*.json")}


@needs_ray
def test_the_suite_on_ray_gives_the_sequential_results(suites):
    root, logs = suites
    seq, on_ray = _runs(root / "seq" / "out"), _runs(root / "ray" / "out")
    assert sorted(on_ray) == sorted(seq) and len(seq) == 4
    for name, run in seq.items():
        here, there = run["result"], on_ray[name]["result"]
        for k in ("driving_steps", "episodes", "returns", "cumulative_steps",
                  "steps_to_first_full", "stopped"):
            assert here[k] == there[k], (name, k)
        key = RunKey(run["agent"], run["track"], run["seed"])
        folder = task1.work_path(root / "ray" / "work", key)  # the driver's --work
        assert on_ray[name]["policy"] == str(folder / "policy.l2dw")
        assert (folder / "policy.l2dw").read_bytes()[:4] == b"L2DW"
        assert (folder / "trainer" / "checkpoint" / "state.json").is_file()
        assert not (folder / "car1").exists()  # the car's copy of the tubs stayed on the worker
    assert sum(line.endswith("s (median episode)") for line in logs["ray"]) == 4
    t1 = [json.loads((root / d / "out" / "task1" / "task1.json").read_text())["table"]
          for d in ("seq", "ray")]
    assert t1[0] == t1[1]


@needs_ray
def test_task2_on_ray_starts_from_the_task1_state_the_driver_holds(suites):
    root, _ = suites
    args = {"agents": ["example"], "tracks": ["1"], "seeds": 1, "episodes": 1, "max_extra": 1,
            "progress": False, "log": lambda line: None}
    for name, on in (("seq", None), ("ray", ON_RAY)):
        task2.run_task2(**args, out=root / name / "out", work=root / name / "work", ray=on)
    seq, on_ray = (_runs(root / d / "out", "task2")["example-track1-seed0"]
                   for d in ("seq", "ray"))
    assert seq["tracks"] == on_ray["tracks"] and seq["extra_episodes"] == on_ray["extra_episodes"]
    assert seq["policy_version"] == on_ray["policy_version"]
    assert Path(on_ray["weights"]).is_file()  # the extra-trained policy came back


@needs_ray
def test_an_interrupted_ray_suite_resumes_without_redoing_finished_runs(suites, tmp_path):
    root, _ = suites
    out = tmp_path / "out"
    shutil.copytree(root / "ray" / "out", out)
    redo = out / "task1" / "runs" / "example-track2-seed1.json"
    before = json.loads(redo.read_text())
    redo.unlink()
    done = {p: p.stat().st_mtime_ns for p in (out / "task1" / "runs").glob("*.json")}
    logs: list[str] = []
    task1.run_task1(**TINY, out=out, work=tmp_path / "work", progress=False, log=logs.append,
                    ray=ON_RAY)
    assert sum("done earlier" in line for line in logs) == 3
    assert {p: p.stat().st_mtime_ns for p in done} == done
    assert json.loads(redo.read_text())["result"]["returns"] == before["result"]["returns"]
    assert [p.parent.name for p in (tmp_path / "work" / "task1").glob("*/policy.l2dw")] == [
        "example-track2-seed1"]  # only the missing run ran


@needs_ray
def test_a_run_whose_worker_is_killed_is_retried(suites, marker, tmp_path):
    """...and the work root a dead worker left (it runs no ``finally``) is swept by the next
    task on that machine."""
    import tempfile

    from donkey_l2d.bench.ray_suite import ROOT_PREFIX

    root, _ = suites
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    left = Path(tempfile.gettempdir()) / f"{ROOT_PREFIX}{gone.pid}-test"
    left.mkdir()
    marker.write_text("")
    logs: list[str] = []
    task1.run_task1(["example"], ["1"], seeds=1, max_steps=100, out=tmp_path, work=tmp_path,
                    progress=False, log=logs.append, ray=ON_RAY)
    assert not marker.exists()  # the first try took it and died
    got = _runs(tmp_path)["example-track1-seed0"]["result"]
    assert got["returns"] == _runs(root / "seq" / "out")["example-track1-seed0"]["result"][
        "returns"]
    assert not any("failed" in line for line in logs)
    assert not left.exists()


def test_without_ray_the_flag_says_how_to_install_it(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if not installed
    code = main(["bench", "task1", "--agents", "example", "--tracks", "1", "--seeds", "1",
                 "--out", str(tmp_path), "--work", str(tmp_path), "--ray"])
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1 and RAY_MISSING in err
    assert "pip install 'donkey-l2d[ray]'" in RAY_MISSING and not (tmp_path / "task1").exists()


def test_the_package_and_its_cli_import_no_ray():
    code = ("import sys, donkey_l2d, donkey_l2d.cli, donkey_l2d.bench.task2, "
            "donkey_l2d.bench.task3; print('ray' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, timeout=120).stdout
    assert out.strip() == "False"
