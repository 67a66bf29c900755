"""`donkey-l2d broker-config` (mosquitto's files, as mosquitto reads them) and the command
lines' refusal of abbreviated options. What the ACL lets through: tests/test_brokers.py."""

import argparse
import base64
import stat
import subprocess

import pytest
from brokers import connack, find_binary, free_port, mosquitto_with_config

from donkey_l2d import broker_config, cli
from donkey_l2d.trainer import service


def _config(tmp_path, *extra):
    return cli.main(["broker-config", "--cars", "car1,car2", "--out", str(tmp_path / "b"),
                     *extra])


def test_writes_private_files_and_says_how_to_run_them(tmp_path, capsys):
    assert _config(tmp_path, "--port", "18830") == 0
    out = capsys.readouterr().out
    folder = tmp_path / "b"
    assert f"mosquitto -c {folder / 'mosquitto.conf'}" in out
    assert f"--username trainer --password-file {folder / 'trainer.password'}" in out
    assert 'L2D_BROKER_USERNAME = "car2"' in out and "must be L2D_CAR_ID" in out
    names = {p.name for p in folder.iterdir()}
    assert names == {"mosquitto.conf", "passwd", "acl", "car1.password", "car2.password",
                     "trainer.password"}
    assert all(stat.S_IMODE(p.stat().st_mode) == 0o600 for p in folder.iterdir())
    passwords = {u: (folder / f"{u}.password").read_text() for u in ("car1", "car2", "trainer")}
    assert len(set(passwords.values())) == 3 and all(len(p) > 30 for p in passwords.values())
    passwd = (folder / "passwd").read_text()
    assert not any(p.strip() in passwd or p.strip() in out for p in passwords.values())
    conf = (folder / "mosquitto.conf").read_text().splitlines()
    assert {"listener 18830", "allow_anonymous false", f"acl_file {folder / 'acl'}",
            f"password_file {folder / 'passwd'}", f"persistence_location {folder}/"} <= set(conf)
    acl = (folder / "acl").read_text().splitlines()
    assert {"pattern write l2d/%u/episodes", "pattern write l2d/%u/status",
            "pattern read l2d/%u/episodes/ack", "pattern read l2d/%u/weights",
            "pattern read l2d/%u/trainer",
            "user trainer", "topic readwrite l2d/#"} <= set(acl)


def test_refuses_to_overwrite_without_force(tmp_path, capsys):
    assert _config(tmp_path) == 0
    before = (tmp_path / "b" / "car1.password").read_text()
    assert _config(tmp_path) == 2
    err = capsys.readouterr().err
    assert "--force" in err and "mosquitto.conf" in err and len(err.splitlines()) == 1
    assert (tmp_path / "b" / "car1.password").read_text() == before
    assert _config(tmp_path, "--force") == 0
    assert (tmp_path / "b" / "car1.password").read_text() != before


@pytest.mark.parametrize("cars, extra, match", [
    ("car1,car/2", [], "invalid car id"),
    ("car1,car1", [], "each user once"),
    ("car1,trainer", [], "each user once"),
    (",", [], "give the car ids"),
    ("car1", ["--trainer-user", "the trainer"], "--trainer-user"),
    ("car1", ["--port", "0"], "--port"),
])
def test_bad_input_is_one_line(tmp_path, capsys, cars, extra, match):
    assert cli.main(["broker-config", "--cars", cars, "--out", str(tmp_path / "b"),
                     *extra]) == 2
    err = capsys.readouterr().err
    assert match in err and len(err.splitlines()) == 1 and "Traceback" not in err
    assert not (tmp_path / "b").exists()


def test_password_hash_is_mosquitto_passwds(tmp_path):
    tool = find_binary("mosquitto_passwd")
    if tool is None:
        pytest.skip("mosquitto_passwd not found: apt-get install -y mosquitto")
    path = tmp_path / "passwd"
    subprocess.run([tool, "-c", "-b", str(path), "car1", "s3cret"], check=True,
                   capture_output=True, timeout=10)
    theirs = path.read_text().strip().split(":", 1)[1]
    _, kind, iterations, salt, _ = theirs.split("$")
    assert (kind, int(iterations)) == ("7", broker_config.HASH_ITERATIONS)
    assert broker_config.mosquitto_password_hash("s3cret", base64.b64decode(salt)) == theirs


def test_mosquitto_accepts_the_logins_and_nothing_else(tmp_path):
    if find_binary("mosquitto") is None:
        pytest.skip("mosquitto binary not found: apt-get install -y mosquitto")
    port = free_port()
    files = broker_config.write_broker_config(tmp_path, ["car1"], port=port, bind="127.0.0.1")
    url = f"mqtt://127.0.0.1:{port}"
    with mosquitto_with_config(tmp_path / "mosquitto.conf", "127.0.0.1", port):
        for user, path in files.items():
            assert not connack(url, user, user, path.read_text().strip()).is_failure, user
        assert connack(url, "x", "car1", files["trainer"].read_text().strip()).is_failure
        assert connack(url, "anon").is_failure


def _parsers(parser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for child in action.choices.values():
                yield from _parsers(child)


@pytest.mark.parametrize("build, least", [(cli._parser, 20), (service._parser, 1)],
                         ids=["donkey-l2d", "trainer"])
def test_no_parser_takes_abbreviated_options(build, least):
    parsers = list(_parsers(build()))
    assert len(parsers) >= least
    assert [p.prog for p in parsers if p.allow_abbrev] == []


def test_an_abbreviation_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_:
        cli.main(["broker-config", "--cars", "car1", "--out", str(tmp_path / "b"), "--forc"])
    assert exit_.value.code == 2
    assert "unrecognized arguments: --forc" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_trainer_password_on_the_command_line_is_refused_unseen(capsys):
    with pytest.raises(SystemExit) as exit_:
        service.main(["--agent", "example", "--broker", "mqtt://127.0.0.1:1",
                      "--password", "s3cret"])
    err = capsys.readouterr().err
    assert exit_.value.code == 2 and "s3cret" not in err
    assert "unrecognized arguments: --password (the password goes in a file: " \
        "--password-file FILE)" in err
