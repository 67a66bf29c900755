"""The stuck-run detector (``trainer/stuck.py``; the real car's ends in ``bench/stuck.py``):
streaks of episodes ending at the same spot and actions at their bound, for the sim's runs
and the real car's logs alike."""

import json
from pathlib import Path

import numpy as np
import pytest
from example_episodes import drive_tubs

from donkey_l2d.bench import stuck as real_car
from donkey_l2d.bench.compare import compare, render_compare
from donkey_l2d.tasks import get_task
from donkey_l2d.trainer import stuck
from donkey_l2d.tubs import read_tub

REAL_LOGS = Path(__file__).resolve().parents[2] / "shared" / "data" / "real_logs" / "dreamer"


def _end(steps, x, y, terminal=True, sat=0.0):
    return stuck.end_of(steps, terminal, x, y, np.full(steps, 1.0 if sat else 0.0))


def test_a_streak_is_consecutive_disengagements_at_the_same_spot():
    here = [_end(36, 0.18, 0.32), _end(40, 0.25, 0.30), _end(33, 0.10, 0.35)]
    assert stuck.longest_streak(here) == 3
    assert stuck.longest_streak([]) == 0
    assert stuck.longest_streak([_end(1000, 0, 0, terminal=False)] * 3) == 0  # full: not stuck
    moved = here + [_end(38, 0.18 + stuck.METRES_APART + 0.01, 0.32)] + here
    assert stuck.longest_streak(moved) == 3
    longer = [_end(36, 0.2, 0.3), _end(36 + stuck.STEPS_APART + 1, 0.2, 0.3)]
    assert stuck.longest_streak(longer) == 1
    full_between = here[:2] + [_end(1000, 0.2, 0.3, terminal=False)] + here
    assert stuck.longest_streak(full_between) == 3


def test_saturation_is_the_share_of_steps_at_the_bound():
    e = stuck.end_of(4, True, 0, 0, np.array([1.0, -0.995, 0.98, 2.4]), np.array([-1, 0, 0, 0]))
    assert (e["saturated_steering"], e["saturated_speed"]) == (0.75, 0.25)
    assert stuck.end_of(0, True, 0, 0, np.array([]))["saturated_steering"] == 0.0


def test_a_tubs_end_is_its_last_pose_and_its_pilots_actions(tmp_path):
    (tub,) = drive_tubs(tmp_path / "car", episodes=1)
    records, _ = read_tub(tub)
    end = stuck.tub_end(records, get_task("steer"))
    assert end["steps"] == len(records) and end["saturated_speed"] is None
    assert end["end_xy"] == [round(records[-1]["l2d/pos_x"], 3), round(records[-1]["l2d/pos_y"], 3)]
    assert np.hypot(*end["end_xy"]) > 0.1  # it drove somewhere from its start
    steering = np.array([r["pilot/angle"] for r in records])
    assert end["saturated_steering"] == round(float(np.mean(np.abs(steering) > 0.99)), 3)
    speed = stuck.tub_end(records, get_task("speed"))["saturated_speed"]
    assert speed is not None and 0.0 <= speed <= 1.0


def test_the_real_cars_track1_run1_was_stuck_11_episodes_before_it_learnt():
    """What the module's docstring and tolerances rest on."""
    real = real_car.real_stuck()
    assert sorted(real) == ["1", "2", "3"] and all(len(runs) == 5 for runs in real.values())
    assert real["1"][0]["longest_streak"] == 11
    assert max(r["longest_streak"] for runs in real.values() for r in runs) == 11
    medians = [r["median_saturated_steering"] for runs in real.values() for r in runs]
    assert 0.35 < min(medians) and max(medians) < 0.55


@pytest.mark.skipif(not REAL_LOGS.is_dir(), reason="the real logs are not beside this clone")
def test_the_stored_real_ends_are_what_the_logs_give(tmp_path):
    path = real_car.write_real_ends(REAL_LOGS, tmp_path / "ends.json")
    assert json.loads(path.read_text()) == json.loads(real_car.REAL_ENDS.read_text())


def test_the_loop_and_a_run_report_them(tmp_path):
    from donkey_l2d.bench.task1 import seed_summary, stuck_text
    from donkey_l2d.trainer.loop import LoopConfig, run_loop

    result = run_loop(LoopConfig(episodes=3, episode_steps=150, warmup_steps=2,
                                 stop_at_full=False), tmp_path)
    assert all(len(e["end_xy"]) == 2 and 0 <= e["saturated_steering"] <= 1
               for e in result.episodes)
    summary = seed_summary(0, result)
    assert summary["stuck"]["longest_streak"] == stuck.longest_streak(
        [{k: e[k] for k in ("steps", "terminal", "end_xy")} for e in result.episodes])
    assert len(summary["stuck"]["saturated_steering"]) == 3
    assert "longest stuck streak" in stuck_text(summary)


def test_compare_shows_them_beside_the_real_cars_runs(tmp_path):
    ends = [_end(36, 0.2, 0.3, sat=1)] * 9 + [_end(1000, 0.0, 0.0, terminal=False)]
    result = {"seed": 0, "stuck": stuck.run_stuck(ends), "returns": [], "cumulative_steps": [],
              "steps_to_first_full": None}
    path = tmp_path / "room" / "task1" / "runs" / "dreamer-track1-seed0.json"
    path.parent.mkdir(parents=True)
    path.write_text(json.dumps({"bench": "task1", "agent": "dreamer", "track": "1", "seed": 0,
                                "max_steps": 4000, "result": result}))
    cmp = compare({"room": tmp_path / "room"})
    (row,) = [r for r in cmp["stuck"] if (r["agent"], r["track"]) == ("dreamer", "1")]
    assert row["looks"]["room"] == "max 9 (9); steering at its bound 100%"
    assert row["real"].startswith("max 11 (11, 3, 6, 6, 2)")
    (t2,) = [r for r in cmp["stuck"] if (r["agent"], r["track"]) == ("dreamer", "2")]
    assert t2["looks"]["room"] == "-" and t2["real"].startswith("max 4")
    assert "| dreamer | T1 | max 11 (11, 3, 6, 6, 2)" in render_compare(cmp)


def test_a_run_stops_once_it_is_stuck_for_stop_stuck_episodes(tmp_path):
    """--stop-stuck: a policy that cannot change (step size 0, no exploration left) ends at
    the same spot every time; the run stops at the episode that makes the streak."""
    from donkey_l2d.trainer.loop import LoopConfig, run_loop

    frozen = {"step_size": "0", "min_std": "0.001", "std_decay": "0.01", "updates": "1"}
    result = run_loop(LoopConfig(agent="example", episodes=12, episode_steps=300, warmup_steps=2,
                                 stop_at_full=False, overrides=frozen, stop_stuck=4), tmp_path)
    ends = [{k: e[k] for k in ("steps", "terminal", "end_xy")} for e in result.episodes]
    assert result.stopped == "stuck (4 episodes in a row ending at one spot)"
    made = next(i for i in range(len(ends)) if stuck.longest_streak(ends[:i + 1]) >= 4)
    # the car may have finished one more episode while the streak's last one was trained
    assert made >= 3 and len(ends) <= made + 2
    with pytest.raises(ValueError, match="--stop-stuck must be >= 2"):
        LoopConfig(stop_stuck=1)
