"""Every command line says what each option and subcommand is for, and its errors name the
option at fault and what to do, in one line without a traceback (issue #15, findings 6, 7)."""

import argparse
import importlib.util
from pathlib import Path

import pytest

from donkey_l2d import cli
from donkey_l2d.trainer import service
from donkey_l2d.vehicle import main_drive

ROOT = Path(__file__).resolve().parent.parent


def _sb3_parser() -> argparse.ArgumentParser:
    spec = importlib.util.spec_from_file_location("sb3_benchmark",
                                                  ROOT / "examples" / "sb3_benchmark.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module._parser()


def _missing_help(parser: argparse.ArgumentParser, where: str) -> list[str]:
    """'<command path> <option>' for each option, positional or subcommand without help."""
    missing = []
    for action in parser._actions:
        if isinstance(action, argparse._HelpAction):
            continue
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help for a in action._choices_actions}
            for name, sub in action.choices.items():
                if not helps.get(name):
                    missing.append(f"{where} {name} (no help)")
                if not sub.description:
                    missing.append(f"{where} {name} (no description)")
                missing += _missing_help(sub, f"{where} {name}")
        elif not action.help or action.help == argparse.SUPPRESS:
            missing.append(f"{where} {'/'.join(action.option_strings) or action.dest}")
    return missing


@pytest.mark.parametrize("name, make", [("donkey-l2d", cli._parser),
                                        ("donkey-l2d-trainer", service._parser),
                                        ("sb3_benchmark", _sb3_parser)])
def test_every_option_and_subcommand_has_help(name, make):
    assert _missing_help(make(), name) == []


def test_the_subcommand_walk_reaches_the_nested_ones():
    """The walk above would pass vacuously if it never went below the top level."""
    parser = cli._parser()
    (sub,) = parser._subparsers._group_actions
    assert {"demo", "bench", "createcar", "train-imitation", "broker-config"} <= set(sub.choices)
    (bench,) = sub.choices["bench"]._subparsers._group_actions
    assert {"sim", "latency", "learn", "task1", "fuzz"} <= set(bench.choices)


def test_top_level_description_is_plain_text(capsys):
    parser = cli._parser()
    assert parser.description and "`" not in parser.description
    with pytest.raises(SystemExit) as e:
        cli.main(["--help"])
    assert e.value.code == 0
    assert "``" not in capsys.readouterr().out


def test_subcommand_help_describes_it(capsys):
    with pytest.raises(SystemExit):
        cli.main(["bench", "latency", "--help"])
    out = capsys.readouterr().out
    assert "car-side step" in out and "the agent whose car-side policy is timed" in out


def _one_line_error(capsys) -> str:
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


def test_createcar_in_a_missing_folder(tmp_path, capsys):
    target = tmp_path / "nonexistent" / "dir" / "car"
    assert cli.main(["createcar", "--path", str(target)]) == 2
    line = _one_line_error(capsys)
    assert line.startswith(f"donkey-l2d: error: --path {target}:") and "does not exist" in line
    assert not (tmp_path / "nonexistent").exists()


def test_createcar_under_a_file(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    assert cli.main(["createcar", "--path", str(tmp_path / "file" / "car")]) == 2
    assert "--path" in _one_line_error(capsys)


def test_createcar_where_writing_is_refused(tmp_path, capsys, monkeypatch):
    from donkey_l2d import carfolder

    def refuse(path, overwrite=False, quiet=False):
        raise PermissionError(13, "Permission denied", str(path))

    monkeypatch.setattr(carfolder, "create_car", refuse)
    assert cli.main(["createcar", "--path", str(tmp_path / "car")]) == 2
    line = _one_line_error(capsys)
    assert f"--path {tmp_path / 'car'}: cannot create the car folder there" in line
    assert "Permission denied" in line


def test_argparse_int_options_name_themselves(capsys):
    with pytest.raises(SystemExit) as e:
        cli.main(["bench", "sim", "--steps", "zero"])
    assert e.value.code == 2
    assert "argument --steps: invalid int value: 'zero'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        service.main(["--agent", "example", "--embedded-broker", "--max-episodes", "zero"])
    assert "argument --max-episodes: invalid int value: 'zero'" in capsys.readouterr().err


@pytest.mark.parametrize("value", ["zero", "0", "-1", "1.5"])
def test_manage_drive_episodes_must_be_a_whole_number(value, capsys):
    assert main_drive(object(), {"--episodes": value, "--sim": True}) == 2
    line = _one_line_error(capsys)
    assert line == f"drive: error: --episodes must be a whole number >= 1, got '{value}'"


def _trainable() -> list[str]:
    from donkey_l2d.agents import get_agent, policy_names

    return [n for n in policy_names() if get_agent(n).make_learner is not None]


@pytest.mark.parametrize("agent", ["random", "nosuch"])
def test_trainer_unknown_agent_lists_only_trainable_ones(agent, tmp_path, capsys):
    from donkey_l2d.agents import policy_names

    rc = service.main(["--agent", agent, "--embedded-broker", "--data-dir", str(tmp_path / "d")])
    assert rc == 2
    line = _one_line_error(capsys)
    assert line.startswith(f"donkey-l2d-trainer: error: --agent {agent}:")
    listed = line.rpartition(": ")[2].split(", ")
    assert listed == _trainable() and "random" not in listed
    assert set(policy_names()) - set(listed)  # some agents drive but cannot be trained
    assert not (tmp_path / "d").exists()  # refused before anything was made


def test_trainer_unwritable_data_dir(tmp_path, capsys):
    (tmp_path / "file").write_text("")
    data = tmp_path / "file" / "data"
    rc = service.main(["--agent", "example", "--embedded-broker", "--data-dir", str(data)])
    assert rc == 2
    line = _one_line_error(capsys)
    assert line.startswith(f"donkey-l2d-trainer: error: --data-dir {data}: cannot write there (")
