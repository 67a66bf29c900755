"""Bad credentials are one clear line, at once: a password or users file that is missing,
empty or has a bad line, a login the broker refuses (the trainer exits 2, the car stops),
never a traceback, a secret echoed, or a wait for a broker that has already said no."""

import threading
import time

import pytest

from donkey_l2d.broker_config import write_broker_config
from donkey_l2d.broker_users import read_users_file
from donkey_l2d.config import ConfigError
from donkey_l2d.embedded_broker import EmbeddedBroker
from donkey_l2d.trainer import service
from donkey_l2d.trainer.core import TrainerCore
from donkey_l2d.vehicle import VehicleError, drive


@pytest.fixture(params=["mosquitto_auth", "embedded_broker_auth"])
def auth_broker(request):
    """car1/pw-car1 and trainer/pw-trainer (tests/conftest.py)."""
    return request.getfixturevalue(request.param)


class _SimCar:
    SIM = True
    L2D_WARMUP_STEPS = 2
    L2D_MAX_EPISODE_STEPS = 60
    L2D_CAR_ID = "car1"
    L2D_BROKER_USERNAME = "car1"


def _car_cfg(password_file, url="mqtt://127.0.0.1:1"):
    return type("Cfg", (_SimCar,), {"L2D_BROKER_URL": url,
                                    "L2D_BROKER_PASSWORD_FILE": str(password_file)})()


def _drive(cfg, car_path):
    """drive(), ended after 10 s at most: a car that waits for weights instead of failing
    returns then, and the test fails."""
    give_up = threading.Event()
    timer = threading.Timer(10, give_up.set)
    timer.start()
    try:
        return drive(cfg, model="example", episodes=1, car_path=car_path, quiet=True,
                     stop_event=give_up)
    finally:
        timer.cancel()


@pytest.mark.parametrize("content", [None, "", "\n"], ids=["missing", "empty", "blank"])
def test_trainer_password_file_missing_or_empty_is_one_line(tmp_path, capsys, content):
    pw = tmp_path / "pw"
    if content is not None:
        pw.write_text(content)
    code = service.main(["--agent", "example", "--broker", "mqtt://127.0.0.1:1", "--username",
                         "trainer", "--password-file", str(pw), "--data-dir", str(tmp_path)])
    err = capsys.readouterr().err
    assert code == 2 and err.startswith(f"donkey-l2d-trainer: error: --password-file {pw}: ")
    assert len(err.splitlines()) == 1


@pytest.mark.parametrize("content, line, why", [
    (None, None, "cannot read it"),
    ("# nobody yet\n\n", None, "no name:password line"),
    ("car1:s3cret\ntrainer\n", 2, "expected name:password"),
    ("car1:s3cret\n:s3cret\n", 2, "expected name:password"),
    ("car1:\n", 1, "expected name:password"),
    ("  # a note\ncar/2:s3cret\n", 2, "user name 'car/2': use 1-64 of"),
    ("the trainer:s3cret\n", 1, "user name 'the trainer': use 1-64 of"),
    ("car1:s3cret\ntrainer:t\ncar1:s3cret2\n", 3, "user car1 is also on line 1"),
], ids=["missing", "nobody", "no-colon", "no-name", "no-password", "car-id", "space",
        "twice"])
def test_trainer_users_file_bad_line_is_one_line(tmp_path, capsys, content, line, why):
    users = tmp_path / "users"
    if content is not None:
        users.write_text(content)
    code = service.main(["--agent", "example", "--embedded-broker", "--port", "0",
                         "--broker-users", str(users), "--data-dir", str(tmp_path)])
    err = capsys.readouterr().err
    where = f"--broker-users {users}" + (f":{line}:" if line else ":")
    assert code == 2 and err.startswith(f"donkey-l2d-trainer: error: {where} {why}"), err
    assert len(err.splitlines()) == 1 and "s3cret" not in err


def test_users_file_reads_names_and_passwords(tmp_path):
    (tmp_path / "users").write_text("# logins\n car1 : pw:with:colons \n\ntrainer:pw-t\n")
    assert read_users_file(tmp_path / "users", "--broker-users") == {
        "car1": "pw:with:colons", "trainer": "pw-t"}


@pytest.mark.parametrize("name", ["car/2", "the trainer", "car:1", "", "-car", "c" * 65])
def test_every_tool_refuses_the_same_user_names(tmp_path, name):
    """broker-config, the embedded broker and the users file: one rule, one kind of error."""
    with pytest.raises(ValueError, match="use 1-64 of"):
        write_broker_config(tmp_path / "b", ["car1"], trainer_user=name)
    with pytest.raises(ValueError, match="use 1-64 of"):
        write_broker_config(tmp_path / "b", [name])
    with pytest.raises(ValueError, match="use 1-64 of"):
        EmbeddedBroker(users={name: "pw", "trainer": "pw-t"})
    with pytest.raises(ValueError, match="use 1-64 of"):
        EmbeddedBroker(users={"car1": "pw"}, trainer_user=name)
    if name.strip() and ":" not in name:  # else the line is no name:password
        (tmp_path / "users").write_text(f"{name}:pw\n")
        with pytest.raises(ValueError, match="use 1-64 of"):
            read_users_file(tmp_path / "users", "--broker-users")
    assert not (tmp_path / "b").exists()


@pytest.mark.parametrize("content", [None, "", "\n"], ids=["missing", "empty", "blank"])
def test_car_password_file_missing_or_empty_is_one_config_error(tmp_path, content):
    pw = tmp_path / "pw"
    if content is not None:
        pw.write_text(content)
    with pytest.raises(ConfigError) as err:
        _drive(_car_cfg(pw), tmp_path)
    assert str(err.value).startswith(f"L2D_BROKER_PASSWORD_FILE {pw}: ")
    assert "\n" not in str(err.value)


def test_trainer_login_refused_is_said_at_once(auth_broker, tmp_path):
    core = TrainerCore("example", tmp_path / "trainer")
    trainer = service.TrainerService(core, auth_broker.url, username="trainer",
                                     password="wrong", quiet=True)
    t0 = time.monotonic()
    with pytest.raises(RuntimeError) as err:
        trainer.run(connect_timeout=15)
    assert time.monotonic() - t0 < 3, "it waited for the connect timeout"
    assert str(err.value) == ("the broker refused the login of user trainer: not authorized: "
                              "check --username/--password-file")


def test_car_login_refused_stops_the_car_with_one_line(auth_broker, tmp_path):
    (tmp_path / "pw").write_text("pw-trainer\n")  # car1's login with another's password
    t0 = time.monotonic()
    with pytest.raises(VehicleError) as err:
        _drive(_car_cfg(tmp_path / "pw", auth_broker.url), tmp_path)
    assert time.monotonic() - t0 < 5
    port = auth_broker.url.rsplit(":", 1)[1]
    assert str(err.value) == (f"the broker at 127.0.0.1:{port} refused the login of user car1: "
                              "not authorized: check L2D_BROKER_USERNAME and "
                              "L2D_BROKER_PASSWORD_FILE (the car stopped, throttle 0)")
    assert not list(tmp_path.rglob("episode-*"))
