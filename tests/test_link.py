"""Car and trainer over a real mosquitto, as real processes: the L2D loop end to end, and what
happens when the broker or the trainer dies, when messages are malformed, and with auth on."""

import filecmp
import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from donkey_l2d.carfolder import create_car
from donkey_l2d.parts.link import ACKED, CarLink
from donkey_l2d.protocol.messages import Ack
from donkey_l2d.protocol.topics import ack_topic, episodes_topic, weights_topic
from donkey_l2d.protocol.weights import pack_weights, read_weights_header
from donkey_l2d.tubs import episode_id_of, policy_version_of

BIN = Path(sys.executable).parent
FAST = "L2D_WARMUP_STEPS = 2\nL2D_MAX_EPISODE_STEPS = 60\nL2D_RESEND_AFTER_S = 3.0\n"


def _trainer(url, data_dir, *extra):
    return subprocess.Popen([BIN / "donkey-l2d-trainer", "--agent", "example", "--broker", url,
                             "--data-dir", str(data_dir), *extra],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _car(tmp_path, myconfig=FAST):
    car = create_car(tmp_path / "car", quiet=True)
    (car / "fast.py").write_text(myconfig)
    return car


def _drive(car, url, episodes, timeout=120, **popen):
    return subprocess.Popen([sys.executable, "manage.py", "drive", "--model=example", "--sim",
                             f"--episodes={episodes}", f"--broker={url}", "--myconfig=fast.py"],
                            cwd=car, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            **popen)


def _state(data_dir):
    return json.loads((Path(data_dir) / "checkpoint" / "state.json").read_text())


def _files(tub):
    return sorted(p.relative_to(tub) for p in tub.rglob("*") if p.is_file()
                  and not p.name.startswith("."))


def test_five_episodes_and_five_weight_versions(mosquitto, tmp_path):
    trainer = _trainer(mosquitto.url, tmp_path / "trainer", "--max-episodes", "5")
    car = _car(tmp_path)
    run = _drive(car, mosquitto.url, 5)
    out, err = run.communicate(timeout=120)
    assert run.returncode == 0, err
    t_out, t_err = trainer.communicate(timeout=60)
    assert trainer.returncode == 0, t_err
    car_tubs = sorted((car / "data").glob("episode-*"))
    trainer_tubs = sorted((tmp_path / "trainer" / "episodes").glob("episode-*"))
    assert [t.name for t in car_tubs] == [t.name for t in trainer_tubs] and len(car_tubs) == 5
    for mine, theirs in zip(car_tubs, trainer_tubs):
        assert (mine / ACKED).exists()
        assert _files(mine) == _files(theirs)
        match, mismatch, errors = filecmp.cmpfiles(mine, theirs, _files(mine), shallow=False)
        assert not mismatch and not errors
    versions = sorted(policy_version_of(t) for t in car_tubs)
    assert versions == [0, 1, 2, 3, 4]  # each episode drove with the weights of the one before
    assert _state(tmp_path / "trainer")["policy_version"] == 5
    assert t_out.count("-> policy v") == 5
    # the newest weights that drove (v5 came after the last episode), to drive offline
    kept = car / "models" / "example-latest.l2dw"
    assert read_weights_header(kept.read_bytes()).policy_version == 4


def test_broker_outage_loses_and_duplicates_nothing(mosquitto, tmp_path):
    trainer = _trainer(mosquitto.url, tmp_path / "trainer", "--max-episodes", "4")
    car = _car(tmp_path)
    run = _drive(car, mosquitto.url, 4)
    deadline = time.monotonic() + 60
    while not list((car / "data").glob("episode-*")) and time.monotonic() < deadline:
        time.sleep(0.02)
    mosquitto.kill()  # mid-run: the first upload or the next weights are in flight
    time.sleep(1.5)
    mosquitto.restart()
    _, err = run.communicate(timeout=120)
    assert run.returncode == 0, err
    trainer.communicate(timeout=60)
    index = _state(tmp_path / "trainer")["index"]
    car_ids = [episode_id_of(t) for t in sorted((car / "data").glob("episode-*"))]
    assert len(index) == len(set(index)) == 4
    assert sorted(index) == sorted(car_ids)


def test_trainer_killed_and_restarted_resumes(mosquitto, tmp_path):
    data = tmp_path / "trainer"
    trainer = _trainer(mosquitto.url, data)
    car = _car(tmp_path)
    run = _drive(car, mosquitto.url, 4)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if (data / "checkpoint" / "state.json").exists() and len(_state(data)["index"]) >= 2:
            break
        time.sleep(0.05)
    trainer.send_signal(signal.SIGKILL)
    trainer.wait(timeout=10)
    killed_at = len(_state(data)["index"])
    trainer = _trainer(mosquitto.url, data, "--max-episodes", str(4 - killed_at))
    _, err = run.communicate(timeout=120)
    assert run.returncode == 0, err
    t_out, _ = trainer.communicate(timeout=60)
    state = _state(data)
    assert f"policy v{killed_at}, {killed_at} episodes so far" in t_out  # it resumed
    assert len(state["index"]) == len(set(state["index"])) == 4
    assert state["policy_version"] == 4


def _weights(version, W=None):
    W = np.zeros((2, 102), np.float32) if W is None else W
    return pack_weights({"W": W, "log_std": np.zeros(2, np.float32)}, agent="example",
                        policy_version=version, config_hash="x")


def test_malformed_weights_are_refused_and_the_old_policy_keeps_driving(mosquitto, tmp_path):
    from brokers import Peer

    got = []
    spec = {"W": ("float32", (2, 102)), "log_std": ("float32", (2,))}
    link = CarLink(mosquitto.url, "car1", tmp_path, agent="example", spec=spec,
                   on_weights=lambda t, v, run, msg: got.append(v))
    assert link.connected.wait(10)
    bad_nan = np.zeros((2, 102), np.float32)
    bad_nan[0, 3] = np.nan
    bad = [b"garbage", b"", __import__("pickle").dumps({"W": 1}),
           pack_weights({"W": np.zeros((3, 102), np.float32),
                         "log_std": np.zeros(2, np.float32)}, "example", 1, "x"),
           pack_weights({"W": np.zeros((2, 102), np.float64),
                         "log_std": np.zeros(2, np.float32)}, "example", 1, "x"),
           pack_weights({"V": np.zeros((2, 102), np.float32),
                         "log_std": np.zeros(2, np.float32)}, "example", 1, "x"),
           _weights(1)[:-5], pack_weights({"W": np.zeros((2, 102), np.float32),
                                                   "log_std": np.zeros(2, np.float32)},
                                                  "sac", 1, "x")]
    with Peer(mosquitto.url, "evil", ()) as peer:
        for msg in bad:
            peer.publish(weights_topic("car1"), msg)
        deadline = time.monotonic() + 10
        while link.rejected_weights < len(bad) - 1 and time.monotonic() < deadline:
            time.sleep(0.02)
        peer.publish(weights_topic("car1"), _weights(3))
        deadline = time.monotonic() + 10
        while not got and time.monotonic() < deadline:
            time.sleep(0.02)
    link.shutdown()
    assert link.rejected_weights >= len(bad) - 1  # a NaN-free float64 W also fails the spec
    assert got == [3] and link.weights_version == 3


def test_malformed_episodes_are_rejected_and_the_trainer_keeps_serving(mosquitto, tmp_path):
    from brokers import Peer

    trainer = _trainer(mosquitto.url, tmp_path / "trainer", "--max-episodes", "1")
    with Peer(mosquitto.url, "evil", [weights_topic("car1")]) as watcher:
        watcher.get(timeout=60)  # the trainer's first weights: it is subscribed by now
    with Peer(mosquitto.url, "evil", [ack_topic("car1")]) as peer:
        for msg in (b"garbage", __import__("pickle").dumps([1, 2]), b"L2DE\x00\x00\x00\x02{}"):
            peer.publish(episodes_topic("car1"), msg)
        acks = [Ack.decode(r.payload) for r in peer.get_n(3, timeout=15)]
    assert [a.status for a in acks] == ["rejected"] * 3 and all(a.reason for a in acks)
    car = _car(tmp_path)
    run = _drive(car, mosquitto.url, 1)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 0, err
    trainer.communicate(timeout=60)
    assert len(_state(tmp_path / "trainer")["index"]) == 1


def test_auth_keeps_strangers_out(mosquitto_auth, tmp_path):
    url = mosquitto_auth.url
    (tmp_path / "pw").write_text("pw-trainer\n")
    wrong = subprocess.run([BIN / "donkey-l2d-trainer", "--agent", "example", "--broker", url,
                            "--data-dir", str(tmp_path / "t0"), "--username", "trainer",
                            "--password-file", str(tmp_path / "nope")], capture_output=True,
                           text=True, timeout=60)
    assert wrong.returncode == 2
    (tmp_path / "bad").write_text("wrong\n")
    wrong = subprocess.run([BIN / "donkey-l2d-trainer", "--agent", "example", "--broker", url,
                            "--data-dir", str(tmp_path / "t1"), "--username", "trainer",
                            "--password-file", str(tmp_path / "bad")], capture_output=True,
                           text=True, timeout=60)
    assert wrong.returncode == 2 and "refused the login of user trainer: not authorized" \
        in wrong.stderr
    trainer = _trainer(url, tmp_path / "trainer", "--max-episodes", "1", "--username",
                       "trainer", "--password-file", str(tmp_path / "pw"))
    (tmp_path / "carpw").write_text("pw-car1\n")
    car = _car(tmp_path, FAST + f"L2D_BROKER_USERNAME = 'car1'\n"
                              f"L2D_BROKER_PASSWORD_FILE = '{tmp_path / 'carpw'}'\n")
    from brokers import Peer

    with pytest.raises(AssertionError):  # anonymous: cannot even connect
        Peer(url, "anon", [weights_topic("car1")]).start(timeout=2)
    run = _drive(car, url, 1)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 0, err
    trainer.communicate(timeout=60)
    assert len(_state(tmp_path / "trainer")["index"]) == 1


def test_embedded_broker_needs_no_install(tmp_path):
    from brokers import free_port

    port = free_port()
    trainer = subprocess.Popen([BIN / "donkey-l2d-trainer", "--agent", "example",
                                "--embedded-broker", "--port", str(port), "--data-dir",
                                str(tmp_path / "trainer"), "--max-episodes", "2"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    car = _car(tmp_path)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and "waiting for" not in (trainer.stdout.readline() or ""):
        pass
    run = _drive(car, f"mqtt://127.0.0.1:{port}", 2)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 0, err
    trainer.communicate(timeout=60)
    assert trainer.returncode == 0
    assert len(_state(tmp_path / "trainer")["index"]) == 2


def test_sigterm_checkpoints_and_exits_zero_and_tensorboard_logs(mosquitto, tmp_path):
    data = tmp_path / "trainer"
    trainer = _trainer(mosquitto.url, data)
    car = _car(tmp_path)
    run = _drive(car, mosquitto.url, 2)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 0, err
    trainer.send_signal(signal.SIGTERM)
    out, err = trainer.communicate(timeout=60)
    assert trainer.returncode == 0, err
    assert _state(data)["policy_version"] == 2
    (events,) = (data / "runs").glob("example-*")
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    logged = EventAccumulator(str(events), size_guidance={"tensors": 0}).Reload()
    scalars = set(logged.Tags()["scalars"])
    assert {"car/return", "car/return/car1", "car/steps", "train/seconds"} <= scalars
    assert all(tag.split("/")[0] in ("car", "train", "losses") for tag in scalars), scalars
    (config,) = logged.Tensors("config/text_summary")
    table = config.tensor_proto.string_val[0].decode()
    assert "|agent|example|" in table and "|step_size|0.5|" in table  # the run and its config


def test_embedded_broker_with_users(tmp_path):
    from brokers import free_port

    port = free_port()
    (tmp_path / "users").write_text("car1:pw-car1\ntrainer:pw-trainer\n")
    (tmp_path / "pw").write_text("pw-trainer\n")
    trainer = subprocess.Popen([BIN / "donkey-l2d-trainer", "--agent", "example",
                                "--embedded-broker", "--port", str(port), "--broker-users",
                                str(tmp_path / "users"), "--username", "trainer",
                                "--password-file", str(tmp_path / "pw"), "--data-dir",
                                str(tmp_path / "trainer"), "--max-episodes", "1"],
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 20
    while time.monotonic() < deadline and "waiting for" not in (trainer.stdout.readline() or ""):
        pass
    anonymous = _car(tmp_path / "a")
    run = _drive(anonymous, f"mqtt://127.0.0.1:{port}", 1)
    _, err = run.communicate(timeout=60)  # refused by the broker: it stops, drives nothing
    assert run.returncode == 1 and err.strip().splitlines()[-1].startswith(
        "drive: error: the broker at 127.0.0.1:"), err
    assert "refused the login of user (none: L2D_BROKER_USERNAME is empty): not authorized" \
        in err and "Traceback" not in err
    assert not list((anonymous / "data").glob("episode-*"))
    (tmp_path / "carpw").write_text("pw-car1\n")
    car = _car(tmp_path / "b", FAST + "L2D_BROKER_USERNAME = 'car1'\n"
                                      f"L2D_BROKER_PASSWORD_FILE = '{tmp_path / 'carpw'}'\n")
    run = _drive(car, f"mqtt://127.0.0.1:{port}", 1)
    _, err = run.communicate(timeout=120)
    assert run.returncode == 0, err
    trainer.communicate(timeout=60)
    assert trainer.returncode == 0


def test_the_car_hears_how_far_the_trainer_is(mosquitto, tmp_path):
    """While an episode trains, the trainer tells the car every couple of seconds how many of
    its updates are done and how long the rest will take; the car's waiting line says so."""
    import threading

    from brokers import Peer
    from example_episodes import drive_tubs, episode_message

    from donkey_l2d.protocol.messages import Status
    from donkey_l2d.protocol.topics import trainer_topic
    from donkey_l2d.trainer.core import TrainerCore
    from donkey_l2d.trainer.service import TrainerService

    [tub] = drive_tubs(tmp_path / "car", episodes=1)
    core = TrainerCore("example", tmp_path / "trainer", updates=400)
    service = TrainerService(core, mosquitto.url, car_id="car1", quiet=True, max_episodes=1)
    service.PROGRESS_EVERY_S = 0.0  # every update: a fast agent's burst takes milliseconds
    spec = {"W": ("float32", (2, 102)), "log_std": ("float32", (2,))}
    link = CarLink(mosquitto.url, "car1", tmp_path / "data", agent="example", spec=spec)
    assert link.connected.wait(10)
    worker = threading.Thread(target=service.run, daemon=True)
    with Peer(mosquitto.url, "watch", [trainer_topic("car1")]) as peer:
        worker.start()
        assert service.connected.wait(10)
        peer.publish(episodes_topic("car1"), episode_message(tub))
        said = [Status.decode(r.payload) for r in peer.get_n(3, timeout=30)]
    worker.join(timeout=60)
    assert all(s.role == "trainer" and s.state == "training" for s in said)
    assert said[0].detail.startswith("training ") and "/400 updates" in said[0].detail
    deadline = time.monotonic() + 5
    while link.trainer_says is None and time.monotonic() < deadline:
        time.sleep(0.02)
    link.shutdown()
    assert link.trainer_says is not None and "/400 updates" in link.trainer_says
