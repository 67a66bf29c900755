"""The benchmark suites (Tasks 1-3), their evaluation protocol and the results report."""

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from donkey_l2d.agents import make_learner
from donkey_l2d.bench import report, task1, task2, task3
from donkey_l2d.bench.evaluate import expert, lap_times
from donkey_l2d.bench.suite import Claim, RunKey
from donkey_l2d.tasks import get_task
from donkey_l2d.trainer.loop import converged

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def suite(tmp_path_factory):
    """One tiny Task 1 run of the example agent, and Task 2 on it."""
    root = tmp_path_factory.mktemp("suite")
    out, work = root / "results", root / "work"
    logs: list[str] = []
    t1 = task1.run_task1(["example"], ["1"], seeds=1, max_steps=150, out=out, work=work,
                         progress=False, log=logs.append)
    t2 = task2.run_task2(["example"], ["1"], seeds=1, episodes=1, max_extra=1, out=out,
                         work=work, progress=False, log=logs.append)
    return {"out": out, "work": work, "t1": t1, "t2": t2, "logs": logs}


def test_task1_writes_a_run_file_with_provenance_and_the_policy(suite):
    run = json.loads(task1.run_path(suite["out"], RunKey("example", "1", 0)).read_text())
    assert run["agent"] == "example" and run["seed"] == 0 and run["max_steps"] == 150
    assert run["result"]["driving_steps"] >= 150  # stopped at the budget (no full episode)
    assert run["result"]["steps_to_first_full"] is None
    assert run["meta"]["versions"]["torch"] == torch.__version__.split("+")[0] or \
        run["meta"]["versions"]["torch"].startswith(torch.__version__.split("+")[0])
    assert "commit" in run["meta"]["git"]
    assert (task1.work_path(suite["work"], RunKey("example", "1", 0)) / "policy.l2dw").stat(
    ).st_size > 0
    cell = suite["t1"]["table"][0]
    assert cell["agent"] == "example" and cell["steps_to_first_full"]["reached"] == 0
    assert (suite["out"] / "task1" / "task1_returns.png").stat().st_size > 0


def test_task1_resumes_finished_runs_without_rerunning(suite):
    logs: list[str] = []
    path = task1.run_path(suite["out"], RunKey("example", "1", 0))
    before = path.stat().st_mtime_ns
    task1.run_task1(["example"], ["1"], seeds=1, max_steps=150, out=suite["out"],
                    work=suite["work"], progress=False, log=logs.append)
    assert "done earlier" in logs[0] and path.stat().st_mtime_ns == before


def test_task2_evaluates_each_policy_on_all_three_tracks(suite):
    table = suite["t2"]["tables"]["example"]["1"]
    assert sorted(table) == ["1", "2", "3", "extra_episodes"]
    for cell in (table[t] for t in ("1", "2", "3")):
        assert len(cell["pct"]) == 1 and -1.0 <= cell["mean_pct"] <= 100.0
    assert (suite["out"] / "task2" / "task2_generalisation.png").stat().st_size > 0


def test_task2_trains_a_copy_on_until_the_fixed_policy_drives_its_track(suite):
    key = RunKey("example", "1", 0)
    run = json.loads((suite["out"] / "task2" / "runs" / f"{key.name}.json").read_text())
    assert run["extra_episodes"] is None and not run["trained"]  # the example never gets there
    t1_state = task1.work_path(suite["work"], key) / "trainer" / "checkpoint" / "state.json"
    t2_state = suite["work"] / "task2" / key.name / "trainer" / "checkpoint" / "state.json"
    t1_eps = len(json.loads(t1_state.read_text())["index"])
    assert len(json.loads(t2_state.read_text())["index"]) == t1_eps + 1  # one extra episode
    assert run["weights"].startswith(str(suite["work"] / "task2"))
    assert any("extra episode 1 of at most 1" in line for line in suite["logs"])


def test_task2_and_task3_need_task1_first(tmp_path):
    with pytest.raises(ValueError, match="bench task1"):
        task2.run_task2(["example"], ["2"], seeds=1, out=tmp_path, work=tmp_path)
    with pytest.raises(ValueError, match="bench task1"):
        task3.run_task3(["sac"], seeds=1, out=tmp_path, work=tmp_path)
    with pytest.raises(ValueError, match="unknown track"):
        task1.run_task1(["example"], ["4"], seeds=1, out=tmp_path, work=tmp_path)


def test_a_live_claim_blocks_and_a_dead_one_is_taken_over(tmp_path):
    result = tmp_path / "run.json"
    first = Claim(result)
    assert first.acquire()
    assert not Claim(result).acquire()  # this very process holds it
    first.release()
    done = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"],
                          capture_output=True, text=True)
    Path(str(result) + ".lock").write_text(done.stdout.strip())  # a pid that has exited
    assert Claim(result).acquire()


def test_report_renders_the_tables_and_fills_the_readme_block(suite, tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{report.BEGIN}\nSTALE TABLE\n{report.END}\nafter\n")
    page = report.write_report(suite["out"], readme)
    text = page.read_text()
    assert "Task 1" in text and "| example |" in text and "Task 2" in text
    block = report.readme_block(readme)
    assert "STALE TABLE" not in block and "| example |" in block
    assert readme.read_text().startswith("intro\n") and readme.read_text().endswith("after\n")
    bare = tmp_path / "bare.md"
    bare.write_text("no markers")
    with pytest.raises(ValueError, match="block"):
        report.write_report(suite["out"], bare)


def test_the_readme_shows_the_committed_results():
    """The README's numbers are rendered from results/, not typed: regenerate with
    `donkey-l2d bench report --readme README.md` after a suite run."""
    assert report.readme_block(ROOT / "README.md") == report.render(ROOT / "results",
                                                                      link="results/")


def test_expert_tubs_for_imitation_come_from_the_car_loop(tmp_path):
    from donkey_l2d.tubs import load_episode

    tubs = task3.record_expert_tubs(tmp_path / "car", episodes=1)
    episode = load_episode(tubs[0], get_task("speed"))
    assert len(tubs) == 1 and len(episode) == 1000 and not episode.terminal.any()
    assert np.mean(episode.actions[:, 1]) > 0  # Task 3: the expert asks for more than mid speed


def test_converged_wants_k_full_length_episodes_with_close_returns():
    full = [{"steps": 1000, "return": r} for r in (400.0, 410.0, 405.0)]
    assert converged(full, 3, 1000)
    assert not converged(full[:2], 3, 1000)
    assert not converged(full[:2] + [{"steps": 600, "return": 405.0}], 3, 1000)
    assert not converged([{"steps": 1000, "return": r} for r in (300.0, 410.0, 405.0)], 3, 1000)


@pytest.mark.parametrize("agent", ["sac", "dreamer"])
def test_task3_learner_starts_from_task1_weights_with_the_speed_action_added(agent, tmp_path):
    steer = make_learner(agent, get_task("steer"), seed=1)
    steer.save(tmp_path / "t1")
    speed = make_learner(agent, get_task("speed"), seed=2)
    speed.init_from(tmp_path / "t1")
    old, new = steer.actor.net[-1], speed.actor.net[-1]  # rows: [means | stds]
    assert torch.equal(new.weight[0], old.weight[0]) and torch.equal(new.weight[2], old.weight[1])
    task = get_task("speed")
    assert not new.weight[1].any()
    held = math.atanh(task.speed_action(task.fixed_speed))
    assert float(new.bias[1].detach()) == pytest.approx(held)
    assert not speed.random_actions  # no random seed episodes: the policy already drives
    speed.save(tmp_path / "t3")
    again = make_learner(agent, get_task("speed"), seed=3)
    again.load(tmp_path / "t3")
    assert not again.random_actions
    with pytest.raises(ValueError, match="checkpoint"):
        make_learner("sac-pixels" if agent == "sac" else "sac", get_task("speed")).init_from(
            tmp_path / "t1")


def test_lap_times_from_a_flying_start_and_a_glare_start_redrawn():
    # the clean look's glare (3 % of its episodes) fools the detector at seed 64's start
    got = lap_times(expert("speed"), "1", laps=2, seed=64, look="clean")
    assert got["restarts"] == 1 and got["seed"] == 64
    assert got["flying_laps"] == 2 and not got["left_track"]
    assert 4.5 < got["mean_lap_s"] < 7.0 and got["first_lap_s"] > got["mean_lap_s"]
    assert np.isclose(np.mean(got["lap_times_s"]), got["mean_lap_s"], atol=1e-3)


@pytest.mark.skipif(os.environ.get("L2D_SKIP_SB3") == "1", reason="L2D_SKIP_SB3=1")
def test_the_sb3_example_trains_and_evaluates_with_the_benchmark_protocol(tmp_path):
    pytest.importorskip("stable_baselines3")
    sys.path.insert(0, str(ROOT / "examples"))
    try:
        import sb3_benchmark
    finally:
        sys.path.pop(0)
    result = sb3_benchmark.main(["--steps", "120", "--learning-starts", "60",
                                 "--eval-episodes", "1", "--out", str(tmp_path / "r.json")])
    assert sum(result["returns"]) != 0 and result["episodes"] >= 1
    assert sorted(result["task2_pct"]) == ["1", "2", "3"]
    assert json.loads((tmp_path / "r.json").read_text())["algorithm"].startswith("stable")


def test_task3_trains_on_with_the_set_fields_task1_trained_with(tmp_path):
    """An A/B of a config field (``bench task1 --set``) holds through Task 3: its learner
    goes on with the same fields, as Task 2's extra episodes do."""
    key = RunKey("dreamer", "1", 300)
    for sets, want in (({"actor_entropy": "0"}, {"actor_entropy": "0"}), ({}, None)):
        path = task1.run_path(tmp_path, key)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"agent": "dreamer", "seed": 300, "set": sets}))
        assert task3._task1_set(tmp_path, key) == want
