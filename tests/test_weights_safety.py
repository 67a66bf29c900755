"""Weights that would stop the car are refused on both ends, a trainer's new run is taken
whatever its versions, the car sends a trainer only its own agent's tubs, and a car waiting for
weights stops with one line saying why (issue #12, findings 4, 5 and the car half of 7)."""

import json
import logging
import re
import socket
import struct
import threading
import time
from functools import partial
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from donkey_l2d.agents import PolicyContext, make_learner, make_policy
from donkey_l2d.agents.canary import WeightsCanaryError, check_weights
from donkey_l2d.agents.trust import WeightsId, is_newer
from donkey_l2d.parts.link import ACKED, REJECTED, CarLink, LinkStatus
from donkey_l2d.parts.link_gate import LinkGate, LinkInfo
from donkey_l2d.parts.pilot import PilotPart
from donkey_l2d.protocol.episode_archive import read_episode_header
from donkey_l2d.protocol.framing import ProtocolError
from donkey_l2d.protocol.topics import episodes_topic, weights_topic
from donkey_l2d.protocol.weights import pack_weights, read_weights_header, unpack_weights
from donkey_l2d.tasks import get_task
from donkey_l2d.trainer.core import TrainerCore
from donkey_l2d.tubs import episode_id_of, model_of
from donkey_l2d.vehicle import VehicleError, drive, main_drive

STEER = get_task("steer")
CONTEXT = PolicyContext(task=STEER)
FRAME = np.full((120, 160, 3), 120, np.uint8)
EXAMPLE_SPEC = {"W": ("float32", (2, 102)), "log_std": ("float32", (2,))}
LINK_LOG = "donkey_l2d.parts.link"


def _overflowing(agent: str) -> dict[str, np.ndarray]:
    """The agent's untrained policy weights with one tensor at +-3e38 (finite: the wire
    checks pass) and random actions off, as a trainer that diverged would send them."""
    weights = make_learner(agent, STEER).policy_weights()
    shape = weights["encoder.head.weight"].shape
    signs = np.where(np.arange(np.prod(shape)).reshape(shape) % 2 == 0, 1.0, -1.0)
    weights["encoder.head.weight"] = (3e38 * signs).astype(np.float32)
    weights["explore.random"] = np.zeros(1, np.float32)
    return weights


def _example(version: int, run_id: str) -> bytes:
    return pack_weights({"W": np.zeros((2, 102), np.float32),
                         "log_std": np.zeros(2, np.float32)}, agent="example",
                                 policy_version=version, config_hash="x", run_id=run_id)


def _wait(condition, timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not condition():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.02)


# --- finding 4: the canary --------------------------------------------------------------------
def test_the_car_refuses_weights_that_overflow_into_nan_actions(mosquitto, tmp_path):
    from brokers import Peer

    bad = _overflowing("dreamer")
    pilot = PilotPart(make_policy("dreamer", CONTEXT), STEER)
    pilot.offer_weights(bad, 1, "a")
    *_, failure = pilot.run(FRAME, 0.5, True)  # once this stopped the car (now: dropped)
    assert "non-finite action" in failure
    got = []
    link = CarLink(mosquitto.url, "car1", tmp_path / "data", agent="dreamer",
                   spec=make_policy("dreamer", CONTEXT).spec(),
                   on_weights=lambda t, v, run, msg: got.append(v), models_dir=tmp_path / "models",
                   canary=partial(check_weights, "dreamer", CONTEXT))
    try:
        assert link.connected.wait(10)
        with Peer(mosquitto.url, "trainer") as trainer:
            trainer.publish(weights_topic("car1"),
                            pack_weights(bad, "dreamer", 1, "x", run_id="a"))
            _wait(lambda: link.rejected_weights == 1)
            assert got == [] and not (tmp_path / "models").exists()
            good = make_learner("dreamer", STEER).policy_weights()
            trainer.publish(weights_topic("car1"),
                            pack_weights(good, "dreamer", 2, "x", run_id="a"))
            _wait(lambda: got)
    finally:
        link.shutdown()
    assert got == [2] and link.rejected_weights == 1 and link.weights_version == 2
    assert not (tmp_path / "models").exists()  # kept only once they drove (the pilot says)


def test_the_trainer_publishes_no_weights_that_fail_the_canary(tmp_path, monkeypatch):
    core = TrainerCore("sac", tmp_path)
    assert read_weights_header(core.weights_message()).policy_version == 0
    monkeypatch.setattr(core.learner, "policy_weights", lambda: _overflowing("sac"))
    with pytest.raises(WeightsCanaryError, match="not finite in"):
        core.weights_message()


def test_a_weights_file_failing_the_canary_is_one_clear_error_at_start(tmp_path, capsys):
    path = tmp_path / "models" / "dreamer-latest.l2dw"
    path.parent.mkdir()
    path.write_bytes(pack_weights(_overflowing("dreamer"), "dreamer", 7, "x"))
    cfg = SimpleNamespace(SIM=True, L2D_WARMUP_STEPS=0, CAR_PATH=str(tmp_path))
    assert main_drive(cfg, {"--model": str(path), "--episodes": "1"}) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"drive: error: weights file {path}: the policy's action on the "
                           "probe frame") and "not finite in [-1, 1]" in line
    assert not list((tmp_path / "data").glob("episode-*"))


# --- finding 5: trainer runs ------------------------------------------------------------------
def _run_of(core: TrainerCore) -> str:
    return read_weights_header(core.weights_message()).run_id


def test_a_trainer_run_keeps_its_id_and_a_new_data_dir_gets_another(tmp_path):
    first = _run_of(TrainerCore("example", tmp_path / "a"))
    assert first and (tmp_path / "a" / "run_id").read_text().strip() == first
    assert _run_of(TrainerCore("example", tmp_path / "a")) == first  # restarted: resumed
    assert _run_of(TrainerCore("example", tmp_path / "b")) not in ("", first)


def test_weights_from_before_run_ids_read_as_run_empty():
    msg = _example(3, "abc")
    (head_len,) = struct.unpack(">I", msg[4:8])
    header = json.loads(msg[8:8 + head_len])
    del header["run_id"]
    head = json.dumps(header).encode()
    old = msg[:4] + struct.pack(">I", len(head)) + head + msg[8 + head_len:]
    assert unpack_weights(old)[0].run_id == ""
    with pytest.raises(ProtocolError, match="run_id"):
        _example(1, "no spaces")


def test_weights_are_newer_by_version_within_a_run_and_of_another_run_at_any_version():
    held = WeightsId("A", 5, "aa")
    assert is_newer(WeightsId("A", 0), None)  # the car holds none yet
    assert is_newer(WeightsId("A", 6), held) and is_newer(WeightsId("B", 0), held)
    assert not is_newer(WeightsId("A", 4), held)
    assert not is_newer(WeightsId("A", 5, "bb"), held)  # the same run and version: no news


def test_the_car_takes_a_new_run_at_any_version_and_orders_versions_within_a_run(
        mosquitto, tmp_path, caplog):
    from brokers import Peer

    got = []
    link = CarLink(mosquitto.url, "car1", tmp_path, agent="example", spec=EXAMPLE_SPEC,
                   on_weights=lambda t, v, run, msg: got.append((run, v)))
    try:
        assert link.connected.wait(10)
        with caplog.at_level(logging.WARNING, logger=LINK_LOG), \
                Peer(mosquitto.url, "trainer") as trainer:
            for run, version in [("A", 5), ("A", 3), ("A", 5), ("B", 1), ("B", 2**62),
                                 ("C", 0)]:
                trainer.publish(weights_topic("car1"), _example(version, run))
            _wait(lambda: len(got) == 4)
    finally:
        link.shutdown()
    assert got == [("A", 5), ("B", 1), ("B", 2**62), ("C", 0)]
    assert "ignored weights v3 of run A: the car holds v5 of that run" in caplog.text
    assert caplog.text.count("ignored weights") == 1  # the same A v5 again: nothing to say
    assert (link.weights_run, link.weights_version) == ("C", 0)


def _gate(train_while_driving=False, drive_ahead=1):
    """A link gate and its pilot, told about the link only through ``gate.run(status)``, as
    the car's loop tells it."""
    pilot = PilotPart(make_policy("example", CONTEXT), STEER)
    info = LinkInfo("trainer.local", 1883, "car1", "example", lambda: "Connection refused")
    gate = LinkGate(info, pilot, train_while_driving, True, threading.Event(), wait_s=600,
                    drive_ahead=drive_ahead)
    return gate, pilot


def _tub(path: Path, episode_id: str) -> Path:
    from donkeycar.parts.tub_v2 import Tub

    Tub(str(path), inputs=["l2d/speed"], types=["float"],
        metadata=[f"episode_id:{episode_id}"]).close()
    return path


def _driven(tmp_path, version=5, run="A"):
    """A gate whose car just drove an episode with (run, version) and handed it over."""
    weights = {"W": np.zeros((2, 102), np.float32), "log_std": np.zeros(2, np.float32)}
    gate, pilot = _gate()
    pilot.offer_weights(weights, version, run)
    gate.run(LinkStatus(connected=True, weights_version=version))
    assert gate.ready()
    pilot.run(FRAME, 0.5, True)
    gate.episode_done(episode_id_of(_tub(tmp_path / "tub", "ab" * 16)))
    return gate, pilot, weights


def test_the_gate_takes_a_new_run_after_a_higher_version_of_the_old_one(tmp_path):
    gate, pilot, weights = _driven(tmp_path)
    assert gate.driven == ("A", 5) and not gate.ready()  # A v5 driven: wait for newer
    pilot.offer_weights(weights, 1, "B")  # a trainer restarted on a new data dir
    assert gate.ready()


def test_a_rejected_episode_does_not_leave_the_car_waiting(tmp_path):
    """A trainer that refuses an episode (a content check, a rolled-back update) sends no
    weights for it: the car drives the next one with what it has."""
    gate, _, _ = _driven(tmp_path)
    assert not gate.ready()
    rejected = {"cd" * 16: "another car's episode"}
    gate.run(LinkStatus(connected=True, weights_version=5, rejected=rejected))
    assert not gate.ready()
    rejected["ab" * 16] = "training diverged: loss is nan"
    gate.run(LinkStatus(connected=True, weights_version=5, rejected=rejected))
    assert gate.ready()


def test_a_refused_login_stops_the_loop_with_the_links_line():
    gate, _ = _gate()
    gate.run(LinkStatus(refused="the broker at trainer.local:1883 refused the login"))
    assert not gate.ready() and gate.stop.is_set()
    assert gate.gave_up == "the broker at trainer.local:1883 refused the login"


# --- the car never waits forever --------------------------------------------------------------
def test_a_car_waiting_too_long_for_weights_stops_with_one_line(mosquitto, tmp_path):
    cfg = SimpleNamespace(SIM=True, L2D_WARMUP_STEPS=0, L2D_BROKER_URL=mosquitto.url,
                          L2D_WEIGHTS_WAIT_S=0.3)
    stop = threading.Event()
    timer = threading.Timer(30, stop.set)  # a car that waits forever returns, and fails
    timer.start()
    try:
        with pytest.raises(VehicleError) as stopped:
            drive(cfg, model="example", episodes=1, car_path=tmp_path, quiet=True,
                  stop_event=stop)
    finally:
        timer.cancel()
    line = str(stopped.value)
    assert "\n" not in line
    assert line.startswith("waited 0.3 s for the first weights from the trainer (")
    assert f"connected to 127.0.0.1:{mosquitto.port}): " in line
    assert "L2D_WEIGHTS_WAIT_S" in line and line.endswith("(the car stopped, throttle 0)")


def test_an_unreachable_broker_is_said_with_a_countdown_while_paho_retries(tmp_path, capsys):
    with socket.socket() as s:  # a port nothing listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg = SimpleNamespace(SIM=True, L2D_WARMUP_STEPS=0, L2D_BROKER_URL=f"mqtt://127.0.0.1:{port}",
                          L2D_WEIGHTS_WAIT_S=4.5)
    with pytest.raises(VehicleError, match="is the broker up, and L2D_BROKER_URL right"):
        drive(cfg, model="example", episodes=1, car_path=tmp_path)
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("broker ")]
    assert len(lines) == 1, lines  # after 3 s, then every 10 s
    said = re.fullmatch(rf"broker 127\.0\.0\.1:{port} unreachable \(Connection refused\), 3 s so "
                        r"far: retrying; the car stops in (\d) s \(L2D_WEIGHTS_WAIT_S\) unless it "
                        r"answers", lines[0])
    assert said and int(said[1]) in (1, 2), lines[0]


# --- finding 7, car half: only the agent's own tubs -------------------------------------------
@pytest.fixture(scope="module")
def car_data(tmp_path_factory):
    """A car folder as the README's order leaves it: expert and random drives, then Dreamer."""
    car = tmp_path_factory.mktemp("car")
    cfg = SimpleNamespace(SIM=True, L2D_WARMUP_STEPS=0, L2D_MAX_EPISODE_STEPS=30)
    for model in ("expert", "random", "dreamer"):
        drive(cfg, model=model, episodes=1 if model == "dreamer" else 2, car_path=car,
              quiet=True)
    return car / "data"


def test_the_car_sends_a_trainer_only_the_tubs_its_agent_drove(mosquitto, car_data, caplog):
    from brokers import Peer

    tubs = {episode_id_of(t): t for t in car_data.glob("episode-*")}
    (dreamer_id,) = [e for e, t in tubs.items() if model_of(t) == "dreamer"]
    with Peer(mosquitto.url, "trainer", [episodes_topic("car1")]) as trainer:
        with caplog.at_level(logging.WARNING, logger=LINK_LOG):
            link = CarLink(mosquitto.url, "car1", car_data, agent="dreamer",
                           spec=make_policy("dreamer", CONTEXT).spec(), flush_timeout_s=0.1)
        try:
            sent = read_episode_header(trainer.get(timeout=10).payload)
            trainer.assert_quiet(0.5)
        finally:
            link.shutdown()
    assert (sent.episode_id, sent.agent) == (dreamer_id, "dreamer")
    assert "not sending 4 tub(s)" in caplog.text and "(2 by expert, 2 by random)" in caplog.text
    for eid, tub in tubs.items():  # the others stay on disk, unmarked, for their own trainer
        assert eid == dreamer_id or not ((tub / ACKED).exists() or (tub / REJECTED).exists())


def test_train_while_driving_drives_at_most_drive_ahead_episodes_before_the_trainer(tmp_path):
    """With TRAIN_WHILE_DRIVING the car drives on with the weights at hand, but only while
    at most L2D_DRIVE_AHEAD of its episodes await training (unacked)."""
    weights = {"W": np.zeros((2, 102), np.float32), "log_std": np.zeros(2, np.float32)}
    gate, pilot = _gate(train_while_driving=True, drive_ahead=1)
    assert not gate.ready()  # no weights at all yet
    pilot.offer_weights(weights, 5, "A")
    gate.run(LinkStatus(connected=True, weights_version=5))
    assert gate.ready()
    pilot.run(FRAME, 0.5, True)  # the episode drives v5
    gate.episode_done(episode_id_of(_tub(tmp_path / "tub", "ab" * 16)))
    gate.run(LinkStatus(connected=True, weights_version=5, pending=1))
    assert gate.ready()  # the episode just driven awaits training: drive the next one
    gate.run(LinkStatus(connected=True, weights_version=5, pending=2))
    assert not gate.ready()  # two untrained: wait for the trainer
    # a --continuous trainer publishes weights every few seconds: new ones are no reason
    pilot.offer_weights(weights, 6, "A")
    gate.run(LinkStatus(connected=True, weights_version=6, pending=2))
    assert not gate.ready()
    assert "the trainer to catch up (2 episodes await training" in gate._awaited()
    gate.run(LinkStatus(connected=True, weights_version=6, pending=1))
    assert gate.ready()
