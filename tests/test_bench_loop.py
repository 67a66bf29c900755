"""trainer/loop.py: broker + trainer + several sim cars, one replay, timed episodes."""

import json

import pytest

from donkey_l2d.trainer.loop import LoopConfig, run_loop


def test_two_cars_one_trainer(tmp_path):
    cfg = LoopConfig(tracks=("1", "3"), episodes=2, episode_steps=150, warmup_steps=2)
    result = run_loop(cfg, tmp_path)
    assert len(result.episodes) == 4
    assert {e["car_id"] for e in result.episodes} == {"car1", "car2"}
    for e in result.episodes:
        assert e["train_s"] is not None and e["upload_s"] is not None
        assert e["driving_s"] > 0 and e["policy_version"] is not None
    state = json.loads((tmp_path / "trainer" / "checkpoint" / "state.json").read_text())
    assert len(state["index"]) == len(set(state["index"])) == 4
    assert sorted(state["index"]) == sorted(e["episode_id"] for e in result.episodes)
    # each car waited for weights newer than those it last drove with
    for car in ("car1", "car2"):
        versions = [e["policy_version"] for e in result.episodes if e["car_id"] == car]
        assert versions == sorted(versions) and len(set(versions)) == 2
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["config"]["tracks"] == ["1", "3"] and len(summary["episodes"]) == 4


def test_stops_at_a_step_budget(tmp_path):
    cfg = LoopConfig(tracks=("2",), episodes=50, max_steps=120, episode_steps=150,
                     warmup_steps=2, train_while_driving=True)
    result = run_loop(cfg, tmp_path)
    steps = sum(e["steps"] for e in result.episodes)
    assert 120 <= steps < 120 + 2 * 150 and len(result.episodes) < 50


def test_reset_pauses_are_not_counted_as_waiting_for_weights(tmp_path):
    """--reset-s: the sim car stands still after each disengagement; car_idle_share counts
    only the rest of its standing still (weights, uploads) over the wall clock."""
    cfg = LoopConfig(episodes=3, episode_steps=150, warmup_steps=2, reset_s=0.4,
                     stop_at_full=False)
    result = run_loop(cfg, tmp_path)
    after_crash = [e for prev, e in zip(result.episodes, result.episodes[1:]) if prev["terminal"]]
    assert after_crash and all(e["reset_s"] == 0.4 and e["waiting_s"] >= 0.4
                               for e in after_crash)
    assert result.episodes[0]["reset_s"] == 0.0
    idle = sum(max(0.0, e["waiting_s"] - e["reset_s"]) for e in result.episodes)
    # wall_s and each waiting_s are rounded when stored; the reset pauses (0.4 s each) are far
    # larger than that rounding, so counting them would still fail this
    assert 0 <= result.car_idle_share < 1
    assert result.car_idle_share == pytest.approx(idle / result.wall_s, abs=2e-3)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["car_idle_share"] == result.car_idle_share and summary["cpu"]["isa"]


def test_both_loops_side_by_side(tmp_path):
    """--modes: each loop on the same seeds, their idle shares and first-full counts in one
    JSON, medians per loop; an unknown loop is one clear error."""
    import pytest

    from donkey_l2d.bench.modes import compare_modes

    cfg = LoopConfig(episodes=1_000_000, max_steps=120, episode_steps=150, warmup_steps=2)
    with pytest.raises(ValueError, match="--modes: sideways"):
        compare_modes(cfg, ["sideways"], 1, tmp_path)
    summary = compare_modes(cfg, ["alternating", "train-while-driving"], 2, tmp_path,
                            log=lambda *a: None)
    assert set(summary["runs"]) == {"alternating", "train-while-driving"}
    for rows in summary["runs"].values():
        assert [r["seed"] for r in rows] == [0, 1]
        assert all(0 <= r["car_idle_share"] < 1 and r["episodes"] >= 1 for r in rows)
    assert json.loads((tmp_path / "modes.json").read_text())["median"] == summary["median"]
    assert summary["meta"]["cpu"]["isa"]


def test_train_while_driving_trains_the_same_schedule_continuously(tmp_path):
    """The loop's trainer runs the continuous schedule with such cars: every episode acked
    once its share of updates (the example agent's 10) is trained, never fewer in all."""
    cfg = LoopConfig(episodes=4, episode_steps=150, warmup_steps=2, train_while_driving=True,
                     stop_at_full=False)
    result = run_loop(cfg, tmp_path)
    state = json.loads((tmp_path / "trainer" / "checkpoint" / "state.json").read_text())
    assert sorted(state["index"]) == sorted(e["episode_id"] for e in result.episodes)
    assert state["updates_due"] == 10 * 4 <= state["updates_done"] <= 10 * 4 * 1.25
    assert all(e["train_s"] is not None for e in result.episodes)
    versions = [e["policy_version"] for e in result.episodes]
    assert versions == sorted(versions)


def test_the_cars_control_period_is_measured_from_their_tubs(tmp_path):
    """Paced at 20 Hz, a step is 50 ms apart from the next unless the loop ran late."""
    cfg = LoopConfig(episodes=1, episode_steps=60, warmup_steps=2, realtime=True,
                     stop_at_full=False)
    period = run_loop(cfg, tmp_path).control_period
    steps = sum(e["steps"] for e in json.loads((tmp_path / "summary.json").read_text())
                ["episodes"])
    assert period["steps"] == steps - 1  # the gaps between one episode's records
    assert 45 <= period["p50_ms"] <= 60 and period["max_ms"] >= period["p99_ms"] >= 45
    assert 0 <= period["late_share"] <= 1


def test_control_period_figures():
    from donkey_l2d.trainer.loop import control_period

    assert control_period([]) is None
    p = control_period([50.0] * 98 + [80.0, 200.0])
    assert (p["steps"], p["p50_ms"], p["max_ms"], p["late_share"]) == (100, 50.0, 200.0, 0.02)
    assert 80 <= p["p99_ms"] <= 200


def test_a_run_that_missed_counts_as_the_slowest_in_the_modes_median():
    from donkey_l2d.bench.modes import _medians

    def row(steps):
        return {"car_idle_share": 0.1, "steps_to_first_full": steps,
                "wall_to_first_full_s": None if steps is None else steps / 20}

    got = _medians([row(300), row(None), row(500)])
    assert got["steps_to_first_full"] == 500 and got["wall_to_first_full_s"] == 25.0
    assert got["reached_full"] == 2 and got["car_idle_share"] == 0.1
    assert _medians([row(300), row(None), row(None)])["steps_to_first_full"] is None
