"""`donkey-l2d calibrate-detector` and `bench detector` as a user runs them."""

import argparse
import json

import pytest

from donkey_l2d import cli
from donkey_l2d.cli import main
from donkey_l2d.vehicle import drive


class _Cfg:
    SIM = True
    L2D_WARMUP_STEPS = 0
    L2D_MAX_EPISODE_STEPS = 120


def test_calibrate_detector_on_a_recorded_tub(tmp_path, capsys):
    result = drive(_Cfg(), model="expert", episodes=1, car_path=tmp_path, quiet=True)
    (tub,) = result.tubs
    assert main(["calibrate-detector", str(tub)]) == 0
    out = capsys.readouterr().out
    assert "120 frames" in out and "suggested min_dark_fraction" in out
    assert (tub / "dark_fraction.png").stat().st_size > 5000
    assert main(["calibrate-detector", str(tmp_path / "nothing")]) == 2


def test_bench_detector_small(capsys):
    rc = main(["bench", "detector", "--tracks", "2", "--episodes", "2", "--clean-episodes", "0",
               "--json"])
    assert rc == 0
    result = json.loads(capsys.readouterr().out)
    dep = result["per_track"]["2"]["departures"]
    assert dep["departures"] == 2 and dep["caught_within_2"] + dep["late"] + dep["missed"] == 2
    assert 0.0 <= dep["catch_rate_within_2"] <= 1.0


def test_bench_transfer_small(capsys):
    assert main(["bench", "transfer", "--rounds", "3", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["rounds"] == 3 and result["weights_mb"] > 5
    assert 0 < result["weights_roundtrip_ms_p50"] <= result["weights_roundtrip_ms_max"]


def test_bench_transfer_without_a_broker_is_one_clear_error(capsys):
    assert main(["bench", "transfer", "--rounds", "1", "--broker", "mqtt://127.0.0.1:1"]) == 2
    assert "cannot reach the broker" in capsys.readouterr().err


def test_bench_learn_counts_before_the_first_full_episode(tmp_path, capsys):
    from donkey_l2d.trainer.loop import first_full

    eps = [{"steps": 50, "return": 39.0, "terminal": True},
           {"steps": 300, "return": 289.0, "terminal": True},
           {"steps": 1000, "return": 1000.0, "terminal": False},
           {"steps": 10, "return": -1.0, "terminal": True}]
    assert first_full(eps) == {"steps": 350, "episodes": 2, "disengagements": 2}
    assert first_full(eps[:2]) == {"steps": None, "episodes": None, "disengagements": None}
    rc = main(["bench", "learn", "--agent", "example", "--seeds", "1", "--max-steps", "120",
               "--out", str(tmp_path), "--json"])
    assert rc == 0
    result = json.loads(capsys.readouterr().out)
    assert result["steps_to_first_full"] == [None]  # 120 steps are not enough for anyone
    assert (tmp_path / "learning_curve.png").stat().st_size > 10_000
    saved = json.loads((tmp_path / "learn.json").read_text())
    assert saved["per_seed"][0]["driving_steps"] >= 120


def test_bench_latency_and_updates(capsys):
    assert main(["bench", "latency", "--agent", "example", "--steps", "50", "--json"]) == 0
    lat = json.loads(capsys.readouterr().out)
    assert 0 < lat["p50_ms"] <= lat["p99_ms"] <= lat["max_ms"]
    assert main(["bench", "updates", "--agent", "example", "--updates", "3", "--json"]) == 0
    up = json.loads(capsys.readouterr().out)
    assert up["updates_per_full_episode"] == 10
    # both figures are rounded for display, so compare within the rounding
    assert abs(up["train_s_per_full_episode"] - up["s_per_update"] * 10) <= 1e-3
    assert main(["bench", "updates", "--agent", "random"]) == 2  # random does not learn
    assert main(["bench", "updates", "--agent", "sac", "--preset", "paper,fast", "--updates",
                 "2", "--json"]) == 0
    both = json.loads(capsys.readouterr().out)["presets"]
    assert [r["preset"] for r in both] == ["paper", "fast"]
    assert all(r["s_per_update"] > 0 for r in both)


def test_uninstall_template_removes_only_our_files(tmp_path):
    from donkey_l2d import carfolder

    written = carfolder.install_template(target=tmp_path)
    assert sorted(p.name for p in written) == sorted(carfolder.TEMPLATE_FILES)
    (tmp_path / "basic.py").write_text("donkeycar's own template\n")
    changed = tmp_path / carfolder.TEMPLATE_FILES[1]
    changed.write_text(changed.read_text() + "# edited by the user\n")
    done = dict(carfolder.uninstall_template(target=tmp_path))
    assert done == {tmp_path / carfolder.TEMPLATE_FILES[0]: carfolder.REMOVED,
                    changed: carfolder.CHANGED}
    assert not (tmp_path / carfolder.TEMPLATE_FILES[0]).exists() and changed.exists()
    assert (tmp_path / "basic.py").exists()
    again = dict(carfolder.uninstall_template(target=tmp_path))  # idempotent
    assert again == {tmp_path / carfolder.TEMPLATE_FILES[0]: carfolder.ABSENT,
                     changed: carfolder.CHANGED}


def test_uninstall_template_command_prints_one_line_per_file(tmp_path, monkeypatch, capsys):
    from donkey_l2d import carfolder

    monkeypatch.setattr(carfolder, "donkeycar_templates_dir", lambda: tmp_path)
    carfolder.install_template(target=tmp_path)
    assert main(["uninstall-template"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines == [f"removed {tmp_path / n}" for n in carfolder.TEMPLATE_FILES]
    assert not list(tmp_path.iterdir())
    assert main(["uninstall-template"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines == [f"not installed: {tmp_path / n}" for n in carfolder.TEMPLATE_FILES]


# --- the command table (issue 27): each command's parser names the function that runs it -------
def _leaf_parsers(parser, path="donkey-l2d"):
    """(command path, parser) for each parser without subcommands of its own."""
    groups = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not groups:
        yield path, parser
    for group in groups:
        assert group.required, f"{path}: a command group without a subcommand must be an error"
        for name, child in group.choices.items():
            yield from _leaf_parsers(child, f"{path} {name}")


def test_every_subcommand_names_its_function():
    leaves = dict(_leaf_parsers(cli._parser()))
    assert {"donkey-l2d demo", "donkey-l2d bench sim", "donkey-l2d bench task3",
            "donkey-l2d train-imitation", "donkey-l2d broker-config"} <= set(leaves)
    assert len(leaves) >= 28
    missing = [path for path, p in leaves.items() if not callable(p._defaults.get("func"))]
    assert missing == []


@pytest.mark.parametrize("argv", [["bench", "nosuch"], ["bench"]])
def test_bench_without_a_known_subcommand_is_a_usage_error(argv, capsys):
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert err.startswith("usage: donkey-l2d bench")
    if argv[1:]:
        line = err.strip().splitlines()[-1]
        assert line.startswith("donkey-l2d bench: error: argument bench: invalid choice: ")
        assert "nosuch" in line and "(choose from " in line
        named = line.partition("(choose from ")[2].rstrip(")").replace("'", "").split(", ")
        assert named == ["sim", "transfer", "latency", "updates", "learn", "loop", "task1",
                         "task2", "task3", "report", "gpu", "actor-probe", "startup",
                         "detector", "fidelity", "fuzz", "soak", "compare"]
    else:
        assert "donkey-l2d bench: error: the following arguments are required: bench" in err
