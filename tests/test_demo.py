"""The main job end to end: a car from the l2d template, as its own manage.py process, learns
against the trainer over the embedded broker; the run report is written."""

from __future__ import annotations

import json

from donkey_l2d.cli import main


def test_learning_demo_runs_the_whole_loop_and_writes_the_report(tmp_path, capsys):
    # the example agent learns in milliseconds; the step budget ends the run after a few episodes
    rc = main(["demo", "--agent", "example", "--max-steps", "150", "--out", str(tmp_path),
               "--budget-min", "5"])
    out = capsys.readouterr().out
    run_dir = next(tmp_path.iterdir())
    summary = json.loads((run_dir / "summary.json").read_text())
    assert rc == (0 if summary["steps_to_first_full"] is not None else 1), out
    assert summary["stop_reason"].startswith(("step budget", "first full"))
    assert summary["episodes"] >= 1 and summary["driving_steps"] >= min(150, 1000)
    assert len(summary["returns"]) == summary["episodes"]
    # the car really was a template car folder driven by manage.py
    assert (run_dir / "mycar" / "manage.py").is_file()
    assert "SIM = True" in (run_dir / "mycar" / "myconfig.py").read_text()
    assert list((run_dir / "mycar" / "data").glob("episode-*"))
    # the wall clock split three ways adds up to the run's, and says what it ran on
    split = summary["wall_split_s"]
    if summary["steps_to_first_full"] is not None:  # driven before the run trained on it
        assert 0 < summary["wall_to_first_full_s"] <= summary["wall_s"]
    assert set(split) == {"driving", "training", "waiting"} and min(split.values()) >= 0
    assert abs(sum(split.values()) - summary["wall_s"]) <= 0.2 + 1e-6 * summary["wall_s"]
    assert split["driving"] > 0 and summary["cpu"]["threads"] >= 1
    for name in ("learning_curve.png", "trajectories.png", "wall_clock.png"):
        assert (run_dir / name).stat().st_size > 10_000, name
    assert (run_dir / "last_episode.gif").read_bytes()[:6] == b"GIF89a"
    assert "episode   1: return" in out and str(run_dir) in out


def test_demo_bad_agent_is_one_clear_error(tmp_path, capsys):
    assert main(["demo", "--agent", "random", "--out", str(tmp_path)]) == 2
    assert "does not learn" in capsys.readouterr().err
