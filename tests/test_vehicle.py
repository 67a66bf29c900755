"""The L2D car as a user runs it: createcar, then `python manage.py drive ...` in the car folder."""

import os
import signal
import subprocess
import sys
import time
from importlib import resources
from pathlib import Path

import pytest

from donkey_l2d import channels as ch
from donkey_l2d._donkeycar import import_donkeycar
from donkey_l2d.agents import register_policy
from donkey_l2d.carfolder import create_car
from donkey_l2d.parts.recorder import PARTIAL_PREFIX
from donkey_l2d.safe_stop import stop_on_signals
from donkey_l2d.tubs import read_tub
from donkey_l2d.vehicle import VehicleError, drive

import_donkeycar()
from donkeycar.parts.tub_v2 import Tub  # noqa: E402

BIN = Path(sys.executable).parent


@pytest.fixture(scope="module")
def car(tmp_path_factory):
    return create_car(tmp_path_factory.mktemp("cars") / "mycar", quiet=True)


def _manage(car, *args, timeout=120):
    return subprocess.run([sys.executable, "manage.py", "drive", *args], cwd=car,
                          capture_output=True, text=True, timeout=timeout)


def _tubs(car):
    return sorted((car / "data").glob("episode-*"))


def _records(path):
    tub = Tub(str(path), read_only=True)
    records = list(tub)
    tub.close()
    return records


def _clear(car):
    for p in (car / "data").iterdir():
        subprocess.run(["rm", "-rf", str(p)], check=True)


def test_expert_drives_one_full_episode_into_one_tub(car):
    _clear(car)
    res = _manage(car, "--model=expert", "--sim", "--episodes=1")
    assert res.returncode == 0, res.stderr
    (tub,) = _tubs(car)
    records = _records(tub)
    assert len(records) == 1000
    assert sum(r[ch.REWARD] for r in records) == 1000.0
    assert records[-1][ch.TRUNCATED] and not any(r[ch.TERMINAL] for r in records)
    assert "episode 1: 1000 steps, return 1000.0 (time limit)" in res.stdout
    _donkeycar_reads_it(tub, records)


def _donkeycar_reads_it(tub, records):
    """donkeycar's own training pipeline sees a tub of its kind: its keys, the commands
    that reached the motors, mode "local" (the pilot drove)."""
    from donkeycar.pipeline.types import TubDataset

    from donkey_l2d._donkeycar import load_car_config

    dataset = TubDataset(load_car_config(str(tub.parent.parent)), [str(tub)])
    got = dataset.get_records()
    assert len(got) == len(records)
    for rec in got[::100]:
        u = rec.underlying
        assert u[ch.USER_MODE] == ch.MODE_LOCAL
        assert u[ch.USER_ANGLE] == pytest.approx(max(-1.0, min(1.0, u[ch.PILOT_ANGLE])))
        assert -1.0 <= u[ch.USER_THROTTLE] <= 1.0
        assert rec.image().shape == ch.FRAME_SHAPE
    assert sum(abs(r[ch.USER_ANGLE]) for r in records) > 0  # it steered, not zeros
    assert sum(r[ch.USER_THROTTLE] for r in records) > 0
    dataset.close()


def test_random_policy_ends_three_episodes_by_disengagement(car):
    _clear(car)
    res = _manage(car, "--model=random", "--sim", "--episodes=3")
    assert res.returncode == 0, res.stderr
    tubs = _tubs(car)
    assert len(tubs) == 3
    for tub in tubs:
        records = _records(tub)
        assert records[-1][ch.TERMINAL] and records[-1][ch.REWARD] == -10.0
        assert len(records) < 1000


def test_unknown_model_is_one_clear_error(car):
    _clear(car)
    res = _manage(car, "--model=nosuchmodel", "--sim")
    assert res.returncode != 0
    from donkey_l2d.agents import policy_names

    assert res.stderr.strip().splitlines() == [
        f"drive: error: unknown model 'nosuchmodel'; choose one of: {', '.join(policy_names())}"]
    assert not _tubs(car)


def test_real_car_without_t265_is_one_clear_error(car):
    res = _manage(car, "--model=random")
    assert res.returncode != 0
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and "pyrealsense2" in lines[0] and "2.53.1" in lines[0], lines


def test_expert_needs_the_sim(car):
    res = _manage(car, "--model=expert")
    assert res.returncode != 0 and "--sim" in res.stderr


def test_donkey_createcar_with_the_installed_template(tmp_path):
    subprocess.run([BIN / "donkey-l2d", "install-template"], check=True, capture_output=True)
    again = subprocess.run([BIN / "donkey-l2d", "install-template"], check=True,
                           capture_output=True, text=True)
    assert "already up to date" in again.stdout  # idempotent
    res = subprocess.run([BIN / "donkey", "createcar", "--path", str(tmp_path / "c"),
                          "--template", "l2d"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "from donkey_l2d.vehicle import main_drive" in (tmp_path / "c" / "manage.py").read_text()
    assert "L2D_MODEL" in (tmp_path / "c" / "config.py").read_text()
    assert "# SIM = False" in (tmp_path / "c" / "myconfig.py").read_text()
    _train_py_is_ours_after_the_first_manage_py(tmp_path / "c")


def _train_py_is_ours_after_the_first_manage_py(car):
    """donkey createcar copies donkeycar's TensorFlow train.py; manage.py swaps in ours."""
    from donkey_l2d.carfolder import donkeycar_templates_dir

    donkeys = (donkeycar_templates_dir() / "train.py").read_bytes()
    assert (car / "train.py").read_bytes() == donkeys
    res = subprocess.run([sys.executable, "manage.py", "drive", "--sim", "--model", "random",
                          "--episodes", "1"], cwd=car, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert "donkey-l2d's train.py" in res.stdout
    ours = resources.files("donkey_l2d.templates").joinpath("car_train.py").read_bytes()
    assert (car / "train.py").read_bytes() == ours
    res = subprocess.run([sys.executable, "train.py", "--help"], cwd=car, capture_output=True,
                         text=True, timeout=60)
    assert res.returncode == 0 and "imitation" in res.stdout, res.stderr


def test_manage_py_train_learns_from_the_cars_tubs(car):
    """The plumbing: the car's data/ and task reach the imitation trainer (whose training
    itself tests/test_imitation.py checks); one short episode is too few records."""
    _clear(car)
    assert _manage(car, "--model=random", "--sim", "--episodes=1").returncode == 0
    for cmd in (["manage.py", "train"], ["train.py", "--tubs", "data"]):
        res = subprocess.run([sys.executable, *cmd], cwd=car, capture_output=True, text=True,
                             timeout=120)
        assert res.returncode == 2, res.stderr
        assert "usable records in 1 tub(s)" in res.stderr and "at least 100" in res.stderr
    (car / "train.py").write_text("# my own\n")  # an edited train.py is the user's: kept
    assert _manage(car, "--model=random", "--sim", "--episodes=1").returncode == 0
    assert (car / "train.py").read_text() == "# my own\n"


def test_sigterm_stops_the_car_and_leaves_only_whole_episodes(car):
    _clear(car)
    (car / "rt.py").write_text("SIM_REALTIME = True\n")
    proc = subprocess.Popen([sys.executable, "manage.py", "drive", "--model=expert", "--sim",
                             "--myconfig=rt.py"], cwd=car, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    # signal once an episode is being recorded: the handler is in place by then however
    # slowly the process started (a fixed sleep raced the imports on a loaded machine)
    deadline = time.monotonic() + 90
    while not list((car / "data").glob(PARTIAL_PREFIX + "*")) and time.monotonic() < deadline:
        assert proc.poll() is None, proc.communicate()[1]
        time.sleep(0.1)
    time.sleep(0.5)
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 128 + signal.SIGTERM, err
    assert "stopped by SIGTERM" in err and "Traceback" not in err
    assert not list((car / "data").glob(PARTIAL_PREFIX + "*"))
    assert not _tubs(car)  # the episode in progress was not published half-done


def test_the_one_signal_rule_acts_on_the_first_ignores_the_second_takes_the_third():
    """drive and drive --manual: GNU timeout signals twice, and a hung shutdown needs a third."""
    before = signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)
    with stop_on_signals() as received:
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGTERM)
        signal.raise_signal(signal.SIGTERM)  # the second: the shutdown goes on
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
    assert received.signals == [signal.SIGTERM, signal.SIGTERM, signal.SIGINT]
    assert received.stopped_by == signal.SIGINT
    assert (signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT)) == before


class _Cfg:
    SIM = True
    L2D_WARMUP_STEPS = 0


class _Exploding:
    name, version = "exploding", 0

    def __init__(self):
        self.calls = 0

    def initial_state(self):
        return None

    def act(self, image, speed, state):
        self.calls += 1
        if self.calls > 30:
            raise RuntimeError("boom")
        return (0.0, 0.0), None


def test_a_policy_that_raises_while_driving_stops_the_car_in_one_line(tmp_path):
    """Nothing trusted to go back to: the car stops; the episode up to the failure is a
    whole tub that says why (the trainer learns from its steps), none is left half-written."""
    register_policy("exploding-test", lambda ctx: _Exploding())
    with pytest.raises(VehicleError) as stopped:
        drive(_Cfg(), model="exploding-test", episodes=1, car_path=tmp_path, quiet=True)
    assert str(stopped.value).startswith("policy exploding v0 raised RuntimeError: boom on a "
                                         "live frame (step 31): these weights cannot drive")
    assert not list((tmp_path / "data").glob(PARTIAL_PREFIX + "*"))
    (tub,) = (tmp_path / "data").glob("episode-*")
    records, meta = read_tub(tub)
    assert len(records) == 31 and meta["end_reason"] == "policy_failed"
    assert records[-1][ch.USER_THROTTLE] == 0.0


def test_drive_in_process_returns_the_episodes(tmp_path):
    result = drive(_Cfg(), model="random", episodes=2, car_path=tmp_path, quiet=True)
    assert len(result.episodes) == 2 and len(result.tubs) == 2
    assert all(os.path.isdir(t) for t in result.tubs)


def test_drive_a_weights_file_without_a_trainer(car, tmp_path):
    import numpy as np

    from donkey_l2d.protocol.weights import pack_weights

    tensors = {"W": np.zeros((2, 102), np.float32), "log_std": np.full(2, -2.0, np.float32)}
    good = tmp_path / "example-v7.l2dw"
    good.write_bytes(pack_weights(tensors, agent="example", policy_version=7,
                                  config_hash="t"))
    _clear(car)
    res = _manage(car, f"--model={good}", "--sim", "--episodes=1")
    assert res.returncode == 0, res.stderr
    (tub,) = _tubs(car)
    assert {r[ch.POLICY_VERSION] for r in _records(tub)} == {7}
    bad = tmp_path / "broken.l2dw"
    bad.write_bytes(good.read_bytes()[:-3])
    res = _manage(car, f"--model={bad}", "--sim", "--episodes=1")
    assert res.returncode != 0 and len(res.stderr.strip().splitlines()) == 1
    assert "weights file" in res.stderr
    res = _manage(car, f"--model={tmp_path / 'missing.l2dw'}", "--sim")
    assert res.returncode != 0 and "cannot read the weights file" in res.stderr


def test_a_setting_of_none_means_its_default_not_the_text_none():
    from types import SimpleNamespace

    from donkey_l2d.config import L2DSettings

    s = L2DSettings.from_cfg(SimpleNamespace(L2D_BROKER_URL=None, L2D_CAR_ID=None))
    assert s.L2D_BROKER_URL == "" and s.L2D_CAR_ID == L2DSettings().L2D_CAR_ID


@pytest.mark.parametrize("car_id", ["car 1", "../car", ".hidden", "x" * 65])
def test_a_car_id_the_topics_would_refuse_is_refused_by_the_config(car_id):
    """One rule (protocol.topics.CAR_ID): once "car 1" passed the config and failed later,
    inside the link."""
    from types import SimpleNamespace

    from donkey_l2d.config import ConfigError, L2DSettings
    from donkey_l2d.protocol.topics import check_car_id

    with pytest.raises(ConfigError, match="L2D_CAR_ID = .*: must be 1-64 of A-Z a-z 0-9 _ . -"):
        L2DSettings.from_cfg(SimpleNamespace(L2D_CAR_ID=car_id))
    with pytest.raises(ValueError):
        check_car_id(car_id)
    assert L2DSettings.from_cfg(SimpleNamespace(L2D_CAR_ID="car-2.b")).L2D_CAR_ID == "car-2.b"
