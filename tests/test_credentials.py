"""Bad credentials are one clear line, at once: a password file that is missing or empty, a
login the broker refuses (the trainer exits 2, the car stops), never a traceback, a secret
echoed, or a wait for a broker that has already said no."""

import threading
import time

import pytest

from donkey_l2d.config import ConfigError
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
