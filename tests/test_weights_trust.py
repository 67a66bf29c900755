"""Weights earn trust by driving (issue 26): weights that pass the wire checks and the probe
canary but overflow on the car's own frames never brick a car, online or offline."""

import json
import queue
import threading
from types import SimpleNamespace

import numpy as np
import pytest

from donkey_l2d import channels as ch
from donkey_l2d.agents import PolicyContext, make_learner, make_policy
from donkey_l2d.agents.canary import PROBE_STEPS, WeightsCanaryError, check_weights
from donkey_l2d.agents.trust import DROPPED_FILE, DroppedWeights, WeightsId
from donkey_l2d.parts.pilot import PilotPart
from donkey_l2d.protocol.weights import pack_weights
from donkey_l2d.sim.world import SimConfig, SimWorld
from donkey_l2d.tasks import get_task
from donkey_l2d.tubs import policy_version_of, read_tub
from donkey_l2d.vehicle import main_drive

STEER = get_task("steer")
CONTEXT = PolicyContext(task=STEER)


def _sim_frame() -> np.ndarray:
    world = SimWorld(SimConfig(track="1", seed=0))
    world.reset()
    return world.render()


def _overflowing_example() -> dict[str, np.ndarray]:
    """Finite +-3e38: the probe's grey floor sums to nothing, a real frame to inf - inf."""
    signs = np.where(np.arange(2 * 102).reshape(2, 102) % 2 == 0, 1.0, -1.0)
    return {"W": (3e38 * signs).astype(np.float32), "log_std": np.full(2, -3, np.float32)}


def _overflowing_sac() -> dict[str, np.ndarray]:
    """SAC's untrained weights with one actor unit at -3e38 x speed + 1.5e38 (finite): 0 at
    the probe's 0.5 m/s, 1.5e38 for a car standing at its start, inf one layer on, inf - inf
    in the output."""
    weights = make_learner("sac", STEER).policy_weights()
    w0, b0 = weights["actor.net.0.weight"].copy(), weights["actor.net.0.bias"].copy()
    speed = 20  # the actor's input: the encoder's 20 means, then the measured speed
    w0[0, :], w0[0, speed], b0[0] = 0.0, -3e38, 1.5e38
    w2 = weights["actor.net.2.weight"].copy()
    w2[:, 0] = 3.0
    return weights | {"actor.net.0.weight": w0, "actor.net.0.bias": b0,
                      "actor.net.2.weight": w2, "explore.random": np.zeros(1, np.float32)}


def test_crafted_weights_pass_the_probe_and_fail_on_the_cars_own_frames():
    frames = [(_sim_frame(), 0.0)]  # the car at its start pose, standing
    for agent, weights in (("example", _overflowing_example()), ("sac", _overflowing_sac())):
        check_weights(agent, CONTEXT, weights, 1)  # the probe alone lets them through
        with pytest.raises(WeightsCanaryError, match="one of the car's own frames"):
            check_weights(agent, CONTEXT, weights, 1, frames=frames)
        with pytest.raises(WeightsCanaryError, match="one of the car's own frames"):
            check_weights(agent, CONTEXT, weights, 1, frames=lambda: frames)  # the pilot's


def _good(version=1):
    return make_policy("example", CONTEXT).weights | {"log_std": np.full(2, -3, np.float32)}


def test_the_pilot_drops_failing_weights_and_goes_back_to_the_trusted_ones(tmp_path):
    frame, kept = _sim_frame(), []
    dropped = DroppedWeights(tmp_path / DROPPED_FILE)
    pilot = PilotPart(make_policy("example", CONTEXT), STEER, probation_steps=3,
                      dropped=dropped)
    pilot.keep = kept.append
    good = pack_weights(_good(), "example", 1, "x", run_id="A")
    pilot.offer_weights(_good(), 1, "A", good)
    for _ in range(3):
        assert pilot.run(frame, 0.5, True)[3] is None
    assert kept == [good] and pilot.trusted is not None  # 3 clean steps: trusted, kept
    assert len(pilot.recent_frames()) == 1  # the canary's own frames: one every 10 steps
    pilot.run(frame, 0.5, False)
    bad = pack_weights(_overflowing_example(), "example", 2, "x", run_id="A")
    pilot.offer_weights(_overflowing_example(), 2, "A", bad)
    angle, setpoint, version, failure = pilot.run(frame, 0.5, True)
    assert (angle, setpoint, version) == (0.0, 0.0, 2)  # straight, throttle 0, by v2
    assert failure.startswith("policy example v2 returned a non-finite action")
    assert pilot.episode_weights_id == ("A", 2) and pilot.weights_id == ("A", 1)  # back to v1
    assert pilot.can_drive and kept == [good]
    # on disk: neither a retained copy nor a restart brings them back
    again = DroppedWeights(tmp_path / DROPPED_FILE)
    assert again.why(WeightsId("A", 2)) is not None and again.why(WeightsId("A", 1)) is None
    row = json.loads((tmp_path / DROPPED_FILE).read_text())[0]
    assert (row["run_id"], row["version"], row["reason"]) == ("A", 2, failure)
    pilot.run(frame, 0.5, False)
    assert pilot.run(frame, 0.5, True)[2:] == (1, None)  # the next episode drives v1


def _car(tmp_path):
    return SimpleNamespace(SIM=True, L2D_WARMUP_STEPS=0, CAR_PATH=str(tmp_path))


@pytest.mark.parametrize("agent", ["example", "sac"])
def test_an_offline_weights_file_that_fails_on_live_frames_stops_in_one_line(tmp_path, capsys,
                                                                             agent):
    crafted = _overflowing_example() if agent == "example" else _overflowing_sac()
    path = tmp_path / "mine.l2dw"
    path.write_bytes(pack_weights(crafted, agent, 7, "x", run_id="R"))
    assert main_drive(_car(tmp_path), {"--model": str(path), "--episodes": "1"}) == 1
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"drive: error: policy {agent} v7 returned a non-finite action ")
    assert "on a live frame (step 1): these weights cannot drive" in line
    # the motors never moved: the episode's one record is straight at throttle 0
    (tub,) = (tmp_path / "data").glob("episode-*")
    records, meta = read_tub(tub)
    assert [(r[ch.USER_ANGLE], r[ch.USER_THROTTLE]) for r in records] == [(0.0, 0.0)]
    assert meta["end_reason"] == "policy_failed" and "non-finite" in meta["policy_failure"]
    assert not (tmp_path / "models" / f"{agent}-latest.l2dw").exists()
    # restarted on the same file: refused before anything runs
    assert main_drive(_car(tmp_path), {"--model": str(path), "--episodes": "1"}) == 2
    (line,) = capsys.readouterr().err.strip().splitlines()
    assert line.startswith(f"drive: error: weights file {path}: weights v7 of run R were "
                           "dropped at ") and line.endswith("the car does not load them again")
    assert len(list((tmp_path / "data").glob("episode-*"))) == 1


def test_an_offline_weights_file_that_drives_drives_as_before(tmp_path, capsys):
    path = tmp_path / "mine.l2dw"
    path.write_bytes(pack_weights(_good(), "example", 3, "x", run_id="R"))
    assert main_drive(_car(tmp_path), {"--model": str(path), "--episodes": "1"}) == 0
    assert "drove 1 episode(s)" in capsys.readouterr().out
    (tub,) = (tmp_path / "data").glob("episode-*")
    records, meta = read_tub(tub)
    assert meta["end_reason"] != "policy_failed" and "policy_failure" not in meta
    assert max(r[ch.USER_THROTTLE] for r in records) > 0
    assert not (tmp_path / "models" / DROPPED_FILE).exists()


def _acking_trainer(url: str):
    """A trainer that stores nothing and acks every episode at once: the car's link flushes
    on shutdown without waiting out its timeout."""
    from brokers import Peer

    from donkey_l2d.protocol.episode_archive import read_episode_header
    from donkey_l2d.protocol.messages import Ack
    from donkey_l2d.protocol.topics import ack_topic, episodes_topic

    peer = Peer(url, "trainer", [episodes_topic("car1")])
    stop = threading.Event()

    def ack():
        while not stop.is_set():
            try:
                msg = peer.messages.get(timeout=0.1)
            except queue.Empty:
                continue
            header = read_episode_header(msg.payload)
            peer.client.publish(ack_topic("car1"), Ack(header.episode_id, "stored").encode(), 1)

    thread = threading.Thread(target=ack, daemon=True)
    return peer, stop, thread


def test_retained_weights_that_fail_on_live_frames_never_brick_a_car_across_restarts(
        mosquitto, tmp_path):
    from donkey_l2d.protocol.topics import weights_topic
    from donkey_l2d.vehicle import drive

    cfg = SimpleNamespace(SIM=True, L2D_WARMUP_STEPS=0, L2D_BROKER_URL=mosquitto.url,
                          L2D_MAX_EPISODE_STEPS=30, L2D_WEIGHTS_WAIT_S=30)
    latest = tmp_path / "models" / "example-latest.l2dw"
    good = pack_weights(_good(), "example", 1, "x", run_id="A")
    bad = pack_weights(_overflowing_example(), "example", 2, "x", run_id="A")
    peer, stop, thread = _acking_trainer(mosquitto.url)
    with peer:
        thread.start()
        try:
            peer.publish(weights_topic("car1"), good, retain=True)
            first = drive(cfg, model="example", episodes=1, car_path=tmp_path, quiet=True)
            assert [policy_version_of(t) for t in first.tubs] == [1]
            assert latest.read_bytes() == good  # it drove 20 steps cleanly: kept
            # the trainer's update blew up: retained, as a restarted car gets them
            peer.publish(weights_topic("car1"), bad, retain=True)
            second = drive(cfg, model="example", episodes=1, car_path=tmp_path, quiet=True)
            failed, then = second.episodes
            assert failed["end_reason"] == "policy_failed" and not failed["counts"]
            assert "non-finite action" in failed["policy_failure"] and then["counts"]
            # the next episode drives v1 at once: the car goes back to its trusted weights
            assert [policy_version_of(t) for t in second.tubs] == [2, 1]
            assert latest.read_bytes() == good  # models/ holds only weights that drove
            # restarted again: the retained v2 is refused, the car drives v1 from disk
            third = drive(cfg, model="example", episodes=1, car_path=tmp_path, quiet=True)
            assert [e["counts"] for e in third.episodes] == [True]
            assert [policy_version_of(t) for t in third.tubs] == [1]
        finally:
            stop.set()
            thread.join()
    rows = json.loads((tmp_path / "models" / DROPPED_FILE).read_text())
    assert [(r["run_id"], r["version"]) for r in rows] == [("A", 2)]


def test_the_trainer_hears_why_a_car_dropped_its_weights(tmp_path, caplog):
    from donkey_l2d.protocol.episode_archive import pack_episode
    from donkey_l2d.trainer.core import TrainerCore

    path = tmp_path / "mine.l2dw"
    path.write_bytes(pack_weights(_overflowing_example(), "example", 7, "x", run_id="R"))
    assert main_drive(_car(tmp_path), {"--model": str(path), "--episodes": "1"}) == 1
    (tub,) = (tmp_path / "data").glob("episode-*")
    core = TrainerCore("example", tmp_path / "trainer")
    with caplog.at_level("WARNING", logger="donkey_l2d.trainer.core"):
        out = core.handle_episode(pack_episode(tub, car_id="car1", agent="example",
                                               policy_version=7), "car1")
    (heard,) = core.policy_failures
    assert (heard["car_id"], heard["policy_version"]) == ("car1", 7)
    assert heard["failure"].startswith("policy example v7 returned a non-finite action")
    assert "car car1 dropped policy v7: policy example v7 returned" in caplog.text
    # it failed on its first step: nothing of the policy's to learn from, and the car hears so
    assert out.ack.status == "rejected" and core.total_steps == 0
    assert out.ack.reason.startswith("the policy failed on its first step (policy example v7")


def test_the_steps_before_a_failure_are_trained_on_and_its_frames_canary_new_weights(
        tmp_path, monkeypatch):
    from donkey_l2d.agents.example import ExamplePolicy
    from donkey_l2d.protocol.episode_archive import pack_episode
    from donkey_l2d.trainer.core import TrainerCore

    act, calls = ExamplePolicy.act, []
    canary = 2 * PROBE_STEPS  # the canary's steps on the probe frame, both modes, go first

    def raises_at_step_12(self, image, speed, state):  # a bug that shows mid-episode
        calls.append(1)
        if len(calls) == canary + 12:
            raise RuntimeError("a bug")
        return act(self, image, speed, state)

    monkeypatch.setattr(ExamplePolicy, "act", raises_at_step_12)
    path = tmp_path / "mine.l2dw"
    path.write_bytes(pack_weights(_good(), "example", 3, "x", run_id="R"))
    assert main_drive(_car(tmp_path), {"--model": str(path), "--episodes": "1"}) == 1
    (tub,) = (tmp_path / "data").glob("episode-*")
    records, meta = read_tub(tub)
    assert len(records) == 12 and "raised RuntimeError: a bug" in meta["policy_failure"]
    core = TrainerCore("example", tmp_path / "trainer")
    out = core.handle_episode(pack_episode(tub, car_id="car1", agent="example",
                                           policy_version=3), "car1")
    assert out.ack.status == "stored" and out.steps == 12
    assert core.total_steps == 11  # the failure's step (the car stopped) is not the policy's
    assert core.policy_failures[0]["failure"].endswith("on a live frame (step 12)")
    # the trainer's own canary drives new weights on that episode's frames before it
    # publishes: the probe alone lets these through
    monkeypatch.setattr(core.learner, "policy_weights", _overflowing_example)
    with pytest.raises(WeightsCanaryError, match="one of the car's own frames"):
        core.weights_message()
