"""Hostile or unlucky episodes never brick the trainer (issue #12): what a well-formed message
holds is checked before anything is stored, a training step that makes NaN/inf is undone,
and re-sends cannot fill the trainer's memory."""

import json
import logging
import math
import os
import shutil
import tracemalloc
from types import SimpleNamespace

import numpy as np
import pytest
from example_episodes import drive_tubs, episode_message
from PIL import Image, ImageFile
from safetensors.numpy import load_file, save_file

from donkey_l2d import channels as ch
from donkey_l2d._donkeycar import import_donkeycar
from donkey_l2d.episode_checks import BadEpisode
from donkey_l2d.parts.recorder import TUB_SCHEMA
from donkey_l2d.protocol.episode_archive import read_episode_header
from donkey_l2d.protocol.weights import read_weights_header, unpack_weights
from donkey_l2d.trainer.core import TrainerCore
from donkey_l2d.trainer.service import TrainerService
from donkey_l2d.tubs import episode_id_of, read_image, read_tub

_msg = episode_message


@pytest.fixture(scope="module")
def tubs(tmp_path_factory):
    return drive_tubs(tmp_path_factory.mktemp("car"))


def _forge(src, root, edit=None, n=None, **metadata):
    """A copy of tub ``src`` under ``root``: ``n`` records (cycling through the source's),
    each changed by ``edit(i, record)``, its manifest metadata updated by ``metadata``. Values
    are written as they are (donkeycar's "str" type), so a record may name any file or hold
    any JSON, and NaN/inf go into the catalog as a hand-made one holds them (donkeycar's
    writer refuses them, its reader takes them)."""
    import_donkeycar()
    from donkeycar.parts.tub_v2 import Tub

    records, meta = read_tub(src)
    keys = [key for key, _ in TUB_SCHEMA]
    dest = root / src.name
    tub = Tub(str(dest), inputs=keys, types=["str"] * len(keys),
              metadata=[f"{k}:{v}" for k, v in {**meta, **metadata}.items()])
    n = n or len(records)
    for i in range(n):
        record = {key: records[i % len(records)][key] for key in keys}
        last = i == n - 1
        record.update({ch.EPISODE_STEP: i, ch.TERMINAL: last and records[-1][ch.TERMINAL],
                       ch.TRUNCATED: last and not records[-1][ch.TERMINAL]})
        if edit is not None:
            edit(i, record)
        tub.write_record({k: _placeholder(v) for k, v in record.items()})
    tub.close()
    for catalog in dest.glob("*.catalog"):
        text = catalog.read_text()
        for token in ("NaN", "Infinity", "-Infinity"):
            text = text.replace(json.dumps(_placeholder(json.loads(token))), token)
        catalog.write_text(text)
    shutil.copytree(src / "images", dest / "images", dirs_exist_ok=True)
    return dest


def _placeholder(value):
    """A string as long in JSON as the non-finite ``value`` (the catalog indexes lines by
    their length), else ``value``."""
    if isinstance(value, float) and not math.isfinite(value):
        return "~" * (len(json.dumps(value)) - 2)
    return value


def _setter(key, value, at=5):
    def edit(i, record):
        if i == at:
            record[key] = value
    return edit


def _stored(tmp_path):
    return sorted(p.name for p in (tmp_path / "data" / "episodes").iterdir())


# --- content checks at ingest (findings 1, 2, 3, 7) -------------------------------------------
def test_nan_rewards_are_refused_before_anything_is_stored(tubs, tmp_path):
    core = TrainerCore("example", tmp_path / "data")
    bad = _forge(tubs[0], tmp_path, _setter(ch.REWARD, math.nan))
    out = core.handle_episode(_msg(bad), car_id="car1")
    assert out.ack.status == "rejected" and out.weights is None
    assert out.ack.reason == "record 5: l2d/reward is nan, not a finite number"
    assert _stored(tmp_path) == [] and core.index == [] and core.policy_version == 0
    assert not (tmp_path / "data" / "checkpoint").exists()
    out = core.handle_episode(_msg(tubs[1]), car_id="car1")  # the trainer goes on
    assert out.ack.status == "stored" and core.policy_version == 1


def _big_png(tub):
    Image.new("RGB", (3000, 3000)).save(tub / "images" / "big.png")  # ~30 KiB on the wire
    return "big.png"


def _padded_jpeg(tub):
    frame = sorted((tub / "images").iterdir())[0]
    (tub / "images" / "padded.jpg").write_bytes(frame.read_bytes() + b"\0" * 200_000)
    return "padded.jpg"


BAD_RECORDS = [  # (edit of record 5, what the reason says)
    (_setter(ch.REWARD, 5.0), "l2d/reward = 5 is outside [-10, 1]"),
    (_setter(ch.REWARD, math.inf), "l2d/reward is inf, not a finite number"),
    (_setter(ch.REWARD, "1.0"), "l2d/reward is '1.0', not a number"),
    (_setter(ch.SPEED, math.nan), "l2d/speed is nan"),
    (_setter(ch.SPEED, 1e30), "l2d/speed = 1e+30 is outside [-10, 10]"),
    (_setter(ch.POSE_X, -math.inf), "l2d/pos_x is -inf"),
    (_setter(ch.YAW, None), "l2d/yaw is None, not a number"),
    (_setter(ch.PILOT_ANGLE, 1.5), "pilot/angle = 1.5 is outside [-1, 1]"),
    (_setter(ch.PILOT_THROTTLE, math.nan), "pilot/throttle is nan"),
    (_setter(ch.PILOT_SPEED, 1.2), "pilot/speed = 1.2 is outside [0.5, 0.5]"),  # Task 1
    (_setter(ch.EPISODE_STEP, 7), "record 5 is step 7, expected 5"),
    (_setter(ch.POLICY_VERSION, -1), "l2d/policy_version is -1, not an int >= 0"),
    (_setter(ch.TERMINAL, True), "record 5 ends the episode before its last record"),
    (_setter(ch.TERMINAL, 1), "l2d/terminal is 1, not true or false"),
    (_setter(ch.CAM_IMAGE, "../manifest.json"), "image '../manifest.json' is not a plain file"),
    (_setter(ch.CAM_IMAGE, "/dev/stdin"), "image '/dev/stdin' is not a plain file name"),
    (_setter(ch.CAM_IMAGE, "/etc/passwd"), "image '/etc/passwd' is not a plain file name"),
    (_setter(ch.CAM_IMAGE, "missing.jpg"), "image missing.jpg: No such file or directory"),
    (_setter(ch.CAM_IMAGE, "big.png"), "image big.png is a PNG 3000x3000, not a 160x120 camera"),
    (_setter(ch.CAM_IMAGE, "padded.jpg"), "image padded.jpg has 2"),
]


@pytest.mark.parametrize("edit, reason", BAD_RECORDS, ids=[r for _, r in BAD_RECORDS])
def test_bad_record_content_is_refused_and_leaves_nothing(tubs, tmp_path, caplog, edit, reason):
    core = TrainerCore("example", tmp_path / "data")
    bad = _forge(tubs[0], tmp_path, edit)
    _big_png(bad)
    _padded_jpeg(bad)
    with caplog.at_level(logging.WARNING, logger="donkey_l2d"):
        out = core.handle_episode(_msg(bad), car_id="car1")
    assert out.ack.status == "rejected" and reason in out.ack.reason
    assert [r.getMessage() for r in caplog.records] == [
        f"episode {out.ack.episode_id[:8]} rejected: {out.ack.reason}"]
    assert _stored(tmp_path) == [] and core.index == [] and core.policy_version == 0
    assert not (tmp_path / "data" / "quarantine").exists()


def test_oversized_images_are_refused_from_their_header(tubs, tmp_path, monkeypatch):
    """Finding 3: 20 records of one 3000x3000 PNG took the trainer to 1.4 GB; the header's
    size refuses them before any pixel is decoded."""
    def no_decoding(self):
        raise AssertionError("decoded an image")

    core = TrainerCore("example", tmp_path / "data")
    bad = _forge(tubs[0], tmp_path, lambda i, r: r.update({ch.CAM_IMAGE: "big.png"}), n=20)
    shutil.rmtree(bad / "images")
    (bad / "images").mkdir()
    _big_png(bad)
    message = _msg(bad)
    assert len(message) < 64 * 1024
    monkeypatch.setattr(ImageFile.ImageFile, "load", no_decoding)
    out = core.handle_episode(message, car_id="car1")
    assert out.ack.reason == ("image big.png is a PNG 3000x3000, not a 160x120 camera JPEG")


def test_more_records_than_an_episode_are_refused(tubs, tmp_path):
    core = TrainerCore("example", tmp_path / "data")
    out = core.handle_episode(_msg(_forge(tubs[0], tmp_path, n=1001)), car_id="car1")
    assert out.ack.reason == "the tub holds 1001 records, more than an episode's 1000 steps"
    assert _stored(tmp_path) == []


def test_a_tub_of_another_model_is_refused(tubs, tmp_path):
    """Finding 7: a tub whose manifest says ``model: expert`` was trained on."""
    core = TrainerCore("example", tmp_path / "data")
    out = core.handle_episode(_msg(_forge(tubs[0], tmp_path, model="expert")), car_id="car1")
    assert out.ack.reason == "the tub was recorded by model 'expert', this trainer trains " \
                             "'example'"
    assert _stored(tmp_path) == [] and core.index == []


@pytest.mark.parametrize("kind", ["fifo", "symlink"])
def test_read_image_reads_only_regular_files_of_the_tub(tubs, tmp_path, kind):
    """Finding 2: a FIFO hung the trainer's only worker; resume reads stored tubs, so
    read_image itself refuses what is not a regular file in the tub's images/."""
    tub = tmp_path / "tub"
    shutil.copytree(tubs[0], tub)
    records, _ = read_tub(tub)
    frame = tub / "images" / records[0][ch.CAM_IMAGE]
    frame.unlink()
    if kind == "fifo":
        os.mkfifo(frame)  # opening it would block until a writer comes
    else:
        frame.symlink_to(tub / "images" / records[1][ch.CAM_IMAGE])
    with pytest.raises(BadEpisode, match="is not a regular file"):
        read_image(tub, records[0])
    with pytest.raises(BadEpisode, match="not a plain file name"):
        read_image(tub, {ch.CAM_IMAGE: "/dev/stdin"})
    assert read_image(tub, records[1]).shape == (120, 160, 3)


# --- training that diverges is undone ---------------------------------------------------------
def _poison_next_train(core, where):
    """The learner's next ``train`` leaves NaN in a policy tensor or in a loss, once."""
    train = core.learner.train

    def poisoned(updates=None, stop=None, progress=None):
        metrics = train(updates, stop, progress)
        if where == "weights":
            core.learner.weights["W"][0, 0] = np.nan
        else:
            metrics["losses/weight_norm"] = math.inf
        return metrics

    core.learner.train = poisoned


@pytest.mark.parametrize("where, reason", [
    ("weights", "training diverged: policy tensor W holds NaN or inf"),
    ("loss", "training diverged: losses/weight_norm is inf")])
def test_diverged_training_is_quarantined_and_rolled_back(tubs, tmp_path, where, reason):
    data = tmp_path / "data"
    core = TrainerCore("example", data)
    assert core.handle_episode(_msg(tubs[0]), car_id="car1").ack.status == "stored"
    good = core.weights_message()
    _poison_next_train(core, where)
    out = core.handle_episode(_msg(tubs[1]), car_id="car1")
    assert out.ack.status == "rejected" and out.ack.reason == reason and out.weights is None
    assert (data / "quarantine" / tubs[1].name / "quarantine-reason.txt").read_text() == \
        reason + "\n"
    assert (data / "quarantine" / tubs[1].name / "manifest.json").exists()
    assert _stored(tmp_path) == [tubs[0].name] and len(core.index) == 1
    assert core.weights_message() == good  # what the cars get is still the last good policy
    header, tensors = unpack_weights(core.weights_message(), expected_agent="example")
    assert header.policy_version == 1 and all(np.isfinite(t).all() for t in tensors.values())
    out = core.handle_episode(_msg(tubs[2]), car_id="car1")  # the next one trains normally
    assert out.ack.status == "stored" and core.policy_version == 2
    assert unpack_weights(out.weights)[0].policy_version == 2
    again = TrainerCore("example", data)
    assert again.policy_version == 2 and again.index == core.index
    assert again.total_steps == core.total_steps


def test_weights_that_fail_the_canary_are_rolled_back_too(tubs, tmp_path, monkeypatch):
    """Finite weights can still drive NaN actions: the canary of weights_message refuses
    them, and that is a diverged episode too, not a worker that dies after its checkpoint."""
    from donkey_l2d.agents import canary

    core = TrainerCore("example", tmp_path / "data")
    core.handle_episode(_msg(tubs[0]), car_id="car1")
    good = core.weights_message()
    real = canary.check_weights

    def fails_at_v2(agent, context, weights, version, frames=()):
        if version == 2:
            raise canary.WeightsCanaryError("probe action nan")
        real(agent, context, weights, version, frames)

    monkeypatch.setattr(canary, "check_weights", fails_at_v2)
    out = core.handle_episode(_msg(tubs[1]), car_id="car1")
    assert out.ack.reason == "training diverged: probe action nan" and out.weights is None
    assert (tmp_path / "data" / "quarantine" / tubs[1].name).is_dir()
    assert core.weights_message() == good and core.policy_version == 1


def test_an_update_that_raises_is_quarantined_not_a_dead_trainer(tubs, tmp_path):
    """A learner bug that raises on one episode would kill the trainer, and the car's resend
    would kill it again at every restart."""
    core = TrainerCore("example", tmp_path / "data")
    core.handle_episode(_msg(tubs[0]), car_id="car1")
    good = core.weights_message()

    def raises(updates=None, stop=None, progress=None):
        raise FloatingPointError("overflow in update")

    core.learner.train = raises
    out = core.handle_episode(_msg(tubs[1]), car_id="car1")
    assert out.ack.status == "rejected" and out.weights is None
    assert out.ack.reason == "training diverged: training raised FloatingPointError: " \
        "overflow in update"
    assert (tmp_path / "data" / "quarantine" / tubs[1].name).is_dir()
    assert core.weights_message() == good
    out = core.handle_episode(_msg(tubs[2]), car_id="car1")  # a fresh learner after rollback
    assert out.ack.status == "stored" and core.policy_version == 2


def test_restart_on_a_checkpoint_with_nan_weights_starts(tubs, tmp_path, caplog):
    """A data dir an older trainer bricked (NaN weights checkpointed): one warning, an
    untrained learner on the same episodes, and training goes on."""
    data = tmp_path / "data"
    core = TrainerCore("example", data)
    for tub in tubs[:2]:
        core.handle_episode(_msg(tub), car_id="car1")
    run = read_weights_header(core.weights_message()).run_id
    weights_file = data / "checkpoint" / "learner" / "example.safetensors"
    weights = load_file(str(weights_file))
    weights["W"][0, 0] = np.nan
    save_file(weights, str(weights_file))
    with caplog.at_level(logging.WARNING, logger="donkey_l2d"):
        again = TrainerCore("example", data)
    assert [r.getMessage() for r in caplog.records] == [
        f"{data}: checkpoint of policy v2 is unusable (policy tensor W holds NaN or inf): "
        "starting from an untrained learner on its 2 episodes"]
    assert again.index == core.index and again.policy_version == 0
    header, _ = unpack_weights(again.weights_message())  # finite: a car takes it
    assert header.run_id != run  # a new run: cars holding v2 take its v0
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="donkey_l2d"):
        third = TrainerCore("example", data)  # the repair was checkpointed: no warning again
    assert caplog.records == [] and third.index == core.index
    assert third.handle_episode(_msg(tubs[2]), car_id="car1").ack.status == "stored"


def test_restart_quarantines_a_stored_tub_that_fails_the_checks(tubs, tmp_path):
    """An older trainer stored (and indexed) a tub with NaN rewards: the restart moves it to
    quarantine instead of training on it again, and keeps the rest."""
    data = tmp_path / "data"
    core = TrainerCore("example", data)
    core.handle_episode(_msg(tubs[0]), car_id="car1")
    bad = _forge(tubs[1], data / "episodes", _setter(ch.REWARD, math.nan))
    state_file = data / "checkpoint" / "state.json"
    state = json.loads(state_file.read_text())
    bad_id = episode_id_of(bad)
    state["index"].append(bad_id)
    state["tubs"][bad_id] = bad.name
    state_file.write_text(json.dumps(state))
    again = TrainerCore("example", data)
    assert again.index == core.index and again.policy_version == 1
    assert "l2d/reward is nan" in (data / "quarantine" / bad.name /
                                   "quarantine-reason.txt").read_text()
    assert TrainerCore("example", data).index == core.index  # the state no longer names it


# --- the inbox (trainer/service.py) -------------------------------------------------------------
def _service(tmp_path):
    return TrainerService(TrainerCore("example", tmp_path / "data"), "mqtt://127.0.0.1:1883",
                          car_id="car1", quiet=True)


def _arrive(service, message):
    """As paho hands it over: a new payload object per message."""
    service._on_message(None, None, SimpleNamespace(topic="l2d/car1/episodes",
                                                    payload=bytearray(message)))


def test_a_burst_of_resends_takes_the_memory_of_one_episode(tubs, tmp_path):
    service = _service(tmp_path)
    message = _msg(tubs[0])
    tracemalloc.start()
    try:
        for _ in range(200):
            _arrive(service, message)
        held, _ = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert service.inbox.qsize() == 1
    assert held < 2 * len(message)


def test_a_full_inbox_leaves_episodes_unacked_and_says_so(tubs, tmp_path, caplog):
    service = _service(tmp_path)
    first, second = _msg(tubs[0]), _msg(tubs[1])
    service.inbox_bytes_limit = len(first) + 1
    _arrive(service, first)
    with caplog.at_level(logging.WARNING, logger="donkey_l2d"):
        _arrive(service, second)
    assert service.inbox.qsize() == 1
    eid = read_episode_header(second).episode_id
    assert [r.getMessage() for r in caplog.records] == [
        f"inbox full (1 messages, 0 MiB): episode {eid[:8]} from car1 left unacked; the car "
        "sends it again"]
    kind, car_id, payload = service.inbox.get_nowait()  # the worker takes the first one
    service._dequeued(kind, payload)
    _arrive(service, second)  # and the car's re-send fits
    assert service.inbox.get_nowait()[2] == second
