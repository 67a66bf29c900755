"""The wire protocol: round trips, and every malformed message refused with one reason and
nothing left on disk. Tubs are written by the project's own recorder."""

import hashlib
import io
import json
import os
import pickle
import shutil
import struct
import tarfile

import numpy as np
import pytest
import safetensors.numpy
import torch

from donkey_l2d._donkeycar import import_donkeycar
from donkey_l2d.episode_state import State
from donkey_l2d.parts.episode import EpisodeManager
from donkey_l2d.parts.recorder import EpisodeRecorder
from donkey_l2d.protocol.episode_archive import (
    INCOMING_PREFIX,
    DuplicateEpisode,
    pack_episode,
    read_episode_header,
    remove_stale_incoming,
    unpack_episode,
)
from donkey_l2d.protocol.framing import Limits, ProtocolError
from donkey_l2d.protocol.messages import STATUS_STATES, Ack, Status
from donkey_l2d.protocol.topics import (
    EPISODES_WILDCARD,
    STATUS_WILDCARD,
    ack_topic,
    car_id_from_topic,
    check_car_id,
    episodes_topic,
    status_topic,
    weights_topic,
)
from donkey_l2d.protocol.weights import pack_weights, read_weights_header, unpack_weights
from donkey_l2d.tensor_spec import spec_of
from donkey_l2d.tubs import episode_id_of, policy_version_of

import_donkeycar()
from donkeycar.parts.tub_v2 import Tub  # noqa: E402

STEPS = 5
DELETE = object()


# --- helpers ----------------------------------------------------------------------------------
def _record(data_dir, steps=STEPS, car_id="car7"):
    """One finished tub of ``steps`` records, written by EpisodeManager + EpisodeRecorder."""
    manager = EpisodeManager(warmup_steps=0, auto_start=True, max_steps=steps)
    recorder = EpisodeRecorder(data_dir, metadata={"car_id": car_id, "agent": "sac"})
    rng = np.random.default_rng(0)
    for k in range(steps + 2):  # the start loop, the actions, the end
        state, _, step, reward, terminal, truncated, eid = manager.run(speed=0.5)
        image = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
        recorder.run(state, step, reward, terminal, truncated, eid, image, 0.5, 0.1 * k, 0.0,
                     1.57, 0.2, 0.5, 0.19, 3)
    assert len(recorder.finished) == 1
    return recorder.finished[0]


@pytest.fixture(scope="module")
def tub(tmp_path_factory):
    return _record(tmp_path_factory.mktemp("car") / "data")


@pytest.fixture(scope="module")
def msg(tub):
    return pack_episode(tub, "car7", "sac", policy_version=3)


@pytest.fixture
def dest(tmp_path):
    d = tmp_path / "episodes"
    d.mkdir()
    return d


def _files(root):
    return {p.relative_to(root).as_posix(): p.read_bytes()
            for p in sorted(root.rglob("*")) if p.is_file()}


def _split(message):
    magic, n = struct.unpack(">4sI", message[:8])
    return magic, json.loads(message[8:8 + n]), message[8 + n:]


def _join(magic, header, payload, raw_header=None):
    head = json.dumps(header).encode() if raw_header is None else raw_header
    return struct.pack(">4sI", magic, len(head)) + head + payload


def _edit(message, payload=None, fix=True, **changes):
    """The message with header fields changed (DELETE removes one) and/or another payload;
    ``fix``: sha256 and payload_bytes made to match the payload."""
    magic, header, old = _split(message)
    payload = old if payload is None else payload
    if fix:
        header.update(sha256=hashlib.sha256(payload).hexdigest(), payload_bytes=len(payload))
    for key, value in changes.items():
        if value is DELETE:
            header.pop(key, None)
        else:
            header[key] = value
    return _join(magic, header, payload)


def _tar(*members):
    """A tar of (TarInfo, data or None) members."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.GNU_FORMAT) as tar:
        for info, data in members:
            if data is not None:
                info.size = len(data)
            tar.addfile(info, io.BytesIO(data) if data is not None else None)
    return buf.getvalue()


def _member(name, kind=tarfile.REGTYPE, data=b"x", linkname=""):
    info = tarfile.TarInfo(name)
    info.type, info.linkname = kind, linkname
    return info, (data if kind == tarfile.REGTYPE else None)


def _rejected(fn, reason_part):
    with pytest.raises(ProtocolError) as e:
        fn()
    assert reason_part in e.value.reason, e.value.reason
    assert "\n" not in e.value.reason and len(e.value.reason) < 200
    return e.value


def _assert_empty(dest):
    assert list(dest.iterdir()) == [], list(dest.iterdir())


class Evil:
    """Unpickling this would create ``path``: it must never happen."""

    def __init__(self, path):
        self.path = str(path)

    def __reduce__(self):
        return (os.mkdir, (self.path,))


# --- topics and names -------------------------------------------------------------------------
def test_topics_and_car_ids():
    assert episodes_topic("car7") == "l2d/car7/episodes"
    assert ack_topic("car7") == "l2d/car7/episodes/ack"
    assert weights_topic("car7") == "l2d/car7/weights"
    assert status_topic("car7") == "l2d/car7/status"
    assert EPISODES_WILDCARD == "l2d/+/episodes" and STATUS_WILDCARD == "l2d/+/status"
    for make in (episodes_topic, ack_topic, weights_topic, status_topic):
        assert car_id_from_topic(make("Car_7.a-b")) == "Car_7.a-b"
    for bad in ("", ".", "..", "-x", "a/b", "car+", "car#", "x" * 65, "caf\u00e9", " car",
                "car\n", None, 7):
        _rejected(lambda bad=bad: check_car_id(bad), "invalid car id")
        _rejected(lambda bad=bad: episodes_topic(bad), "invalid car id")
    assert check_car_id("x" * 64) == "x" * 64
    for topic in ("l2d/car7/other", "foo/car7/episodes", "l2d/car7", "l2d/car7/episodes/x",
                  "l2d//episodes/ack/x", None):
        _rejected(lambda topic=topic: car_id_from_topic(topic), "not an l2d topic")
    _rejected(lambda: car_id_from_topic(EPISODES_WILDCARD), "invalid car id")
    _rejected(lambda: car_id_from_topic("l2d//status"), "invalid car id")


def test_limits_are_checked():
    assert Limits().max_episode_bytes == 64 * 1024 * 1024
    with pytest.raises(ValueError, match="max_file_bytes"):
        Limits(max_file_bytes=0)


# --- episodes: round trip ---------------------------------------------------------------------
def test_episode_round_trip_is_byte_identical(tub, msg, dest):
    header = read_episode_header(msg, expected_car_id="car7")
    meta = json.loads((tub / "manifest.json").read_text().splitlines()[2])
    assert header.episode_id == meta["episode_id"] and header.steps == STEPS
    assert (header.car_id, header.agent, header.policy_version) == ("car7", "sac", 3)
    assert msg[:4] == b"L2DE" and pack_episode(tub, "car7", "sac", 3) == msg  # deterministic
    got, path = unpack_episode(msg, dest, expected_car_id="car7")
    assert got == header and path == dest / tub.name
    assert _files(path) == _files(tub)
    assert [p.name for p in dest.iterdir()] == [tub.name]  # no temporary folder left
    stored = Tub(str(path), read_only=True)
    assert len(list(stored)) == STEPS and stored.manifest.metadata["car_id"] == "car7"
    stored.close()


def test_a_tar_made_by_tarfile_add_is_accepted(tub, msg, dest):
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:  # PAX format, real owners and times
        tar.add(tub, arcname=tub.name)
    _, path = unpack_episode(_edit(msg, payload=buf.getvalue()), dest)
    assert _files(path) == _files(tub)


def test_duplicate_is_signalled_and_changes_nothing(msg, dest):
    _, path = unpack_episode(msg, dest)
    before = _files(path)
    e = _rejected(lambda: unpack_episode(msg, dest), "duplicate")
    assert isinstance(e, DuplicateEpisode) and e.reason == "duplicate" and e.path == path
    assert _files(path) == before and [p.name for p in dest.iterdir()] == [path.name]


def test_a_folder_name_taken_by_another_episode_is_not_a_duplicate(msg, dest):
    (dest / _tub_name(msg)).mkdir()
    e = _rejected(lambda: unpack_episode(msg, dest), "already holds another episode")
    assert not isinstance(e, DuplicateEpisode)
    assert [p.name for p in dest.iterdir()] == [_tub_name(msg)]


def test_duplicate_arriving_during_the_write_is_caught(msg, dest, monkeypatch):
    rename = os.rename

    def racing_rename(src, dst):  # another worker stored the same tub meanwhile
        shutil.copytree(src, dst)
        rename(src, dst)

    monkeypatch.setattr(os, "rename", racing_rename)
    _rejected(lambda: unpack_episode(msg, dest), "duplicate")
    assert [p.name for p in dest.iterdir()] == [_tub_name(msg)]


def _tub_name(message):
    with tarfile.open(fileobj=io.BytesIO(_split(message)[2])) as tar:
        return tar.getnames()[0]


def test_a_failed_write_leaves_nothing(msg, dest, monkeypatch):
    def full_disk(src, dst):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "rename", full_disk)
    with pytest.raises(OSError, match="No space"):
        unpack_episode(msg, dest)
    _assert_empty(dest)


def test_local_tub_helpers_and_hidden_markers(tub, msg, tmp_path):
    header = read_episode_header(msg)
    assert episode_id_of(tub) == header.episode_id and policy_version_of(tub) == 3
    _rejected(lambda: episode_id_of(tmp_path), "cannot read the tub manifest")
    copy = tmp_path / tub.name
    shutil.copytree(tub, copy)
    (copy / ".l2d_acked").touch()  # the link's markers are local, not part of the episode
    assert pack_episode(copy, "car7", "sac", 3) == msg


def test_remove_stale_incoming(dest):
    (dest / f"{INCOMING_PREFIX}abc").mkdir()
    (dest / "episode-x").mkdir()
    assert remove_stale_incoming(dest) == [f"{INCOMING_PREFIX}abc"]
    assert [p.name for p in dest.iterdir()] == ["episode-x"]


# --- episodes: rejections ---------------------------------------------------------------------
def _frame_cases(msg):
    magic, header, payload = _split(msg)
    head = json.dumps(header).encode()
    return {
        "empty": (b"", "empty message"),
        "garbage": (b"\x89PNG garbage bytes" * 10, "bad magic"),
        "wrong magic": (b"XXXX" + msg[4:], "bad magic"),
        "weights magic": (b"L2DW" + msg[4:], "wrong frame: weights, expected episode"),
        "truncated frame": (msg[:6], "truncated frame"),
        "truncated header": (msg[:8 + len(head) // 2], "truncated header"),
        "header not JSON": (_join(magic, None, payload, b"{not json"), "header is not JSON"),
        "header not UTF-8": (_join(magic, None, payload, b'{"a":"\xff"}'), "not UTF-8"),
        "header a list": (_join(magic, None, payload, b"[1, 2]"), "not a JSON object"),
        "duplicate key": (_join(magic, None, payload, head[:-1] + b', "steps": 5}'),
                          "duplicate key"),
        "NaN": (_join(magic, None, payload, head[:-1] + b', "x": NaN}'), "NaN"),
        "header too large": (struct.pack(">4sI", magic, 1 << 20) + b"{}", "header too large"),
        "protocol 2": (_edit(msg, protocol=2), "unsupported protocol version 2"),
        "protocol '1'": (_edit(msg, protocol="1"), "unsupported protocol version"),
        "protocol true": (_edit(msg, protocol=True), "unsupported protocol version"),
        "no protocol": (_edit(msg, protocol=DELETE), "missing field 'protocol'"),
        "wrong kind": (_edit(msg, kind="weights"), "wrong kind 'weights'"),
        "missing steps": (_edit(msg, steps=DELETE), "missing field 'steps'"),
        "missing sha256": (_edit(msg, sha256=DELETE), "missing field 'sha256'"),
        "extra field": (_edit(msg, extra=1), "unknown field 'extra'"),
        "steps a string": (_edit(msg, steps="5"), "field 'steps' must be an int >= 1"),
        "steps a bool": (_edit(msg, steps=True), "field 'steps' must be an int >= 1"),
        "steps zero": (_edit(msg, steps=0), "field 'steps' must be an int >= 1"),
        "negative version": (_edit(msg, policy_version=-1), "field 'policy_version'"),
        "float version": (_edit(msg, policy_version=1.0), "field 'policy_version'"),
        "bad episode id": (_edit(msg, episode_id="../x"), "field 'episode_id'"),
        "car id with slash": (_edit(msg, car_id="a/b"), "field 'car_id'"),
        "agent a list": (_edit(msg, agent=["sac"]), "field 'agent'"),
        "sha256 not hex": (_edit(msg, sha256="z" * 64), "field 'sha256'"),
        "payload too short": (msg[:-1], "payload length mismatch"),
        "payload too long": (msg + b"\0", "payload length mismatch"),
        "pickle": (pickle.dumps({"episode": [1, 2, 3]}), "bad magic"),
    }


@pytest.mark.parametrize("case", list(_frame_cases(_join(b"L2DE", {}, b""))))
def test_malformed_episode_frames_are_rejected(case, msg, dest):
    bad, reason = _frame_cases(msg)[case]
    _rejected(lambda: read_episode_header(bad), reason)
    _rejected(lambda: unpack_episode(bad, dest), reason)
    _assert_empty(dest)


def test_checks_that_need_the_payload(msg, dest, tmp_path):
    magic, header, payload = _split(msg)
    corrupt = _join(magic, header, payload[:-1] + bytes([payload[-1] ^ 1]))
    _rejected(lambda: unpack_episode(corrupt, dest), "sha256 mismatch")
    pickled = pickle.dumps(Evil(tmp_path / "pwned"))
    _rejected(lambda: unpack_episode(_edit(msg, payload=pickled), dest), "not a valid tar")
    _rejected(lambda: unpack_episode(pickled, dest), "bad magic")
    assert not (tmp_path / "pwned").exists()
    _rejected(lambda: unpack_episode(_edit(msg, payload=b""), dest), "not a valid tar")
    _rejected(lambda: read_episode_header(msg, expected_car_id="car8"), "of the topic")
    _assert_empty(dest)


def test_size_limits(msg, dest):
    _rejected(lambda: read_episode_header(msg, Limits(max_episode_bytes=1000)),
              "message too large")
    _rejected(lambda: unpack_episode(msg, dest, Limits(max_file_bytes=100)),
              "tar member too large")
    _rejected(lambda: unpack_episode(msg, dest, Limits(max_episode_files=5)),
              "too many files")
    _rejected(lambda: unpack_episode(msg, dest, Limits(max_header_bytes=100)),
              "header too large")
    _assert_empty(dest)


_TOP = "episode-1"
_TAR_CASES = {
    "dot-dot": ([_member("../evil")], "path leaves the tub folder"),
    "dot-dot inside": ([_member(f"{_TOP}", tarfile.DIRTYPE), _member(f"{_TOP}/../../evil")],
                       "path leaves the tub folder"),
    "absolute": ([_member("/tmp/evil")], "absolute path"),
    "symlink": ([_member(f"{_TOP}/images", tarfile.SYMTYPE, linkname="/etc")], "symlink"),
    "hard link": ([_member(f"{_TOP}/x", tarfile.LNKTYPE, linkname="/etc/passwd")],
                  "hard link"),
    "device": ([_member(f"{_TOP}/dev", tarfile.CHRTYPE)], "not a regular file or folder"),
    "fifo": ([_member(f"{_TOP}/fifo", tarfile.FIFOTYPE)], "not a regular file or folder"),
    "hidden file": ([_member(f"{_TOP}/.bashrc")], "disallowed path"),
    "backslash": ([_member(f"{_TOP}/..\\evil")], "disallowed path"),
    "empty component": ([_member(f"{_TOP}//x")], "disallowed path"),
    "file at the top": ([_member("manifest.json")], "outside the tub folder"),
    "two folders": ([_member(f"{_TOP}/a"), _member("other/b")], "outside the tub folder"),
    "duplicate member": ([_member(f"{_TOP}/a"), _member(f"{_TOP}/a")], "duplicate tar member"),
    "under a file": ([_member(f"{_TOP}/a"), _member(f"{_TOP}/a/b")], "under a file"),
    "empty tar": ([], "the tar is empty"),
    "no manifest": ([_member(f"{_TOP}/catalog_0.catalog")], "no manifest.json"),
    "bad manifest": ([_member(f"{_TOP}/manifest.json", data=b"[]\n{}\n")], "malformed"),
}


@pytest.mark.parametrize("case", list(_TAR_CASES))
def test_unsafe_or_broken_tars_are_rejected(case, msg, dest):
    members, reason = _TAR_CASES[case]
    bad = _edit(msg, payload=_tar(*members))
    _rejected(lambda: unpack_episode(bad, dest), reason)
    _assert_empty(dest)
    assert not (dest.parent / "evil").exists()


def test_the_tub_must_match_the_header(msg, dest):
    _rejected(lambda: unpack_episode(_edit(msg, episode_id="0" * 32), dest),
              "tub episode_id")
    _rejected(lambda: unpack_episode(_edit(msg, steps=STEPS + 1), dest),
              f"tub has {STEPS} records, header says {STEPS + 1} steps")
    _rejected(lambda: unpack_episode(_edit(msg, car_id="car8"), dest), "tub car_id")
    _assert_empty(dest)


def test_pack_refuses_what_the_trainer_would_reject(tub, tmp_path):
    _rejected(lambda: pack_episode(tub, "car8", "sac", 0), "recorded by car 'car7', not 'car8'")
    _rejected(lambda: pack_episode(tub, "a/b", "sac", 0), "field 'car_id'")
    _rejected(lambda: pack_episode(tub, "car7", "sac", -1), "field 'policy_version'")
    _rejected(lambda: pack_episode(tub, "car7", "sac", 0, Limits(max_episode_files=5)),
              "too many files")
    _rejected(lambda: pack_episode(tmp_path / "nope", "car7", "sac", 0), "no tub folder")
    copy = tmp_path / tub.name
    shutil.copytree(tub, copy)
    (copy / "images" / "link.jpg").symlink_to("/etc/passwd")
    _rejected(lambda: pack_episode(copy, "car7", "sac", 0), "not a regular file")
    (copy / "images" / "link.jpg").unlink()
    with open(copy / "catalog_0.catalog", "a") as f:
        f.write('{"extra": 1}\n')
    _rejected(lambda: pack_episode(copy, "car7", "sac", 0),
              f"catalogs hold {STEPS + 1} records, its manifest {STEPS}")


def test_a_step_count_tampered_tub_is_rejected(tub, msg, dest, tmp_path):
    """A tub whose catalogs disagree with the header, sent with a consistent frame."""
    copy = tmp_path / "src" / tub.name
    shutil.copytree(tub, copy)
    lines = (copy / "catalog_0.catalog").read_text().splitlines(keepends=True)
    (copy / "catalog_0.catalog").write_text("".join(lines[:-1]))
    manifest = (copy / "manifest.json").read_text().splitlines()
    catalogs = json.loads(manifest[4])
    catalogs["current_index"] = STEPS - 1
    manifest[4] = json.dumps(catalogs)
    (copy / "manifest.json").write_text("\n".join(manifest) + "\n")
    short = pack_episode(copy, "car7", "sac", 3)
    assert read_episode_header(short).steps == STEPS - 1
    _rejected(lambda: unpack_episode(_edit(short, steps=STEPS), dest), "header says")
    _assert_empty(dest)


# --- weights ----------------------------------------------------------------------------------
def _weights():
    return {"actor.0.weight": torch.randn(64, 20), "actor.0.bias": torch.zeros(64),
            "log_alpha": torch.tensor(0.5), "steps": np.arange(3, dtype=np.int64),
            "mask": np.array([True, False]), "half": np.ones((2, 2), np.float16),
            "t": np.arange(6, dtype=np.float64).reshape(2, 3).T}  # not contiguous


def test_weights_round_trip():
    tensors = _weights()
    msg = pack_weights(tensors, agent="sac", policy_version=4, config_hash="ab12")
    header, arrays = unpack_weights(msg, expected_agent="sac", expected_spec=spec_of(tensors))
    assert (header.agent, header.policy_version, header.config_hash) == ("sac", 4, "ab12")
    assert header.tensors == spec_of(tensors) and header.tensors["log_alpha"] == ("float32", ())
    assert read_weights_header(msg) == header
    assert set(arrays) == set(tensors)
    for name, value in tensors.items():
        want = value.numpy() if isinstance(value, torch.Tensor) else value
        assert arrays[name].dtype == want.dtype and np.array_equal(arrays[name], want), name
    torch.nn.Linear(20, 64).load_state_dict(
        {"weight": torch.from_numpy(arrays["actor.0.weight"]),
         "bias": torch.from_numpy(arrays["actor.0.bias"])})


def test_nothing_is_ever_unpickled(monkeypatch, msg, dest):
    def forbidden(*args, **kwargs):
        raise AssertionError("unpickling on the wire path")

    for module, name in ((pickle, "loads"), (pickle, "load"), (torch, "load"), (np, "load")):
        monkeypatch.setattr(module, name, forbidden)
    unpack_weights(pack_weights(_weights(), "sac", 1, "h"))
    unpack_episode(msg, dest)


def _weights_msg(**kwargs):
    return pack_weights({"w": np.ones((2, 3), np.float32), "b": np.zeros(3, np.float32)},
                        agent="sac", policy_version=1, config_hash="h", **kwargs)


@pytest.mark.parametrize("expected, reason", [
    ({"w": ("float32", (2, 3))}, "unexpected tensor 'b' (not in the expected spec)"),
    ({"w": ("float32", (2, 3)), "b": ("float32", (3,)), "c": ("float32", (1,))},
     "tensor 'c' is missing"),
    ({"w": ("float32", (3, 2)), "b": ("float32", (3,))}, "tensor 'w': shape (2, 3) != expected"),
    ({"w": ("float32", [2, 3]), "b": ("float64", [3])}, "tensor 'b': dtype float32 != expected"),
])
def test_weights_must_match_the_expected_spec(expected, reason):
    _rejected(lambda: unpack_weights(_weights_msg(), expected_spec=expected), reason)


def _crafted_weights(arrays, **header_changes):
    """A weights message built by hand (pack_weights would refuse its content)."""
    payload = safetensors.numpy.save(arrays)
    spec = {k: [a.dtype.name, list(a.shape)] for k, a in arrays.items()}
    header = {"protocol": 1, "kind": "weights", "agent": "sac", "policy_version": 1,
              "config_hash": "h", "tensors": spec, "payload_bytes": len(payload),
              "sha256": hashlib.sha256(payload).hexdigest(), **header_changes}
    return _join(b"L2DW", header, payload)


def test_malformed_weights_are_rejected(tmp_path):
    good = _weights_msg()
    cases = {
        "empty": (b"", "empty message"),
        "pickle": (pickle.dumps(Evil(tmp_path / "pwned")), "bad magic"),
        "pickled payload": (_edit(good, payload=pickle.dumps(Evil(tmp_path / "pwned"))),
                            "not a valid safetensors file"),
        "episode magic": (b"L2DE" + good[4:], "wrong frame: episode, expected weights"),
        "wrong kind": (_edit(good, kind="episode"), "wrong kind 'episode'"),
        "protocol 2": (_edit(good, protocol=2), "unsupported protocol version 2"),
        "missing spec": (_edit(good, tensors=DELETE), "missing field 'tensors'"),
        "spec not a map": (_edit(good, tensors=[1]), "field 'tensors' must be"),
        "bad dtype": (_edit(good, tensors={"w": ["object", [1]]}), "unsupported dtype"),
        "dtype a list": (_edit(good, tensors={"w": [["f4"], [1]]}), "unsupported dtype"),
        "bad name": (_edit(good, tensors={"w\n": ["float32", [1]]}), "invalid tensor name"),
        "bad shape": (_edit(good, tensors={"w": ["float32", [-1]]}), "invalid shape"),
        "bad sha": (_edit(good, fix=False, sha256="0" * 64), "sha256 mismatch"),
        "short": (good[:-3], "payload length mismatch"),
        "header spec lies": (_edit(good, tensors={"w": ["float32", [2, 3]]}),
                             "unexpected tensor 'b' (not in the header spec)"),
        "header shape lies": (_edit(good, tensors={"w": ["float32", [6]],
                                                    "b": ["float32", [3]]}),
                              "tensor 'w': shape (2, 3) != header (6,)"),
        "NaN": (_crafted_weights({"w": np.array([1.0, np.nan], np.float32)}),
                "tensor 'w' holds NaN or inf"),
        "inf": (_crafted_weights({"a": np.ones(2), "z": np.array([np.inf], np.float16)}),
                "tensor 'z' holds NaN or inf"),
    }
    for case, (bad, reason) in cases.items():
        with pytest.raises(ProtocolError) as e:
            unpack_weights(bad)
        assert reason in e.value.reason, (case, e.value.reason)
    assert not (tmp_path / "pwned").exists()
    _rejected(lambda: unpack_weights(good, expected_agent="dreamer"),
              "weights of agent 'sac', expected 'dreamer'")
    _rejected(lambda: unpack_weights(good, limits=Limits(max_weights_bytes=100)),
              "message too large")


def test_pack_weights_refuses_bad_tensors():
    _rejected(lambda: pack_weights({"w": torch.tensor([float("nan")])}, "sac", 0, "h"),
              "tensor 'w' holds NaN or inf")
    _rejected(lambda: pack_weights({"w": torch.ones(2, dtype=torch.bfloat16)}, "sac", 0, "h"),
              "bfloat16")
    _rejected(lambda: pack_weights({"w": [1.0]}, "sac", 0, "h"), "need a torch.Tensor")
    _rejected(lambda: pack_weights({"w": np.ones(2, np.complex64)}, "sac", 0, "h"),
              "unsupported dtype")
    _rejected(lambda: pack_weights({"a b": np.ones(2)}, "sac", 0, "h"), "invalid tensor name")
    _rejected(lambda: pack_weights({}, "sac", 0, "h"), "non-empty")
    _rejected(lambda: pack_weights({"w": np.ones(2)}, "sac/x", 0, "h"), "field 'agent'")
    _rejected(lambda: pack_weights({"w": np.ones(2)}, "sac", 0, ""), "field 'config_hash'")
    big_endian = np.arange(3, dtype=">f4")
    _, arrays = unpack_weights(pack_weights({"w": big_endian}, "sac", 0, "h"))
    assert np.array_equal(arrays["w"], big_endian)


# --- Ack and Status ---------------------------------------------------------------------------
def test_ack_and_status_round_trip():
    eid = "ab" * 16
    for message in (Ack(eid, "stored"), Ack(eid, "duplicate"),
                    Ack(eid, "rejected", "sha256 mismatch"), Ack("", "rejected", "bad magic"),
                    Status("car", "online", "car7", policy_version=3),
                    Status("car", "offline", "car7"),
                    Status("trainer", "training", "car7", 0, "episode 4")):
        assert type(message).decode(message.encode()) == message
    assert json.loads(Status("car", "offline", "car7").encode())["protocol"] == 1
    assert {s.value for s in State} <= STATUS_STATES


def test_malformed_small_messages_are_rejected():
    eid = "ab" * 16
    ack = json.loads(Ack(eid, "stored").encode())
    status = json.loads(Status("car", "online", "car7").encode())

    def enc(obj, **changes):
        return json.dumps({**obj, **changes}).encode()

    cases = [
        (Ack, b"", "empty message"),
        (Ack, b"\x80\x04garbage", "not UTF-8"),
        (Ack, b"{nope", "not JSON"),
        (Ack, b"[]", "not a JSON object"),
        (Ack, pickle.dumps({"status": "stored"}), "not UTF-8"),
        (Ack, b" " * 5000, "message too large"),
        (Ack, enc(ack, protocol=2), "unsupported protocol version 2"),
        (Ack, enc(status), "wrong kind 'status', expected 'ack'"),
        (Ack, enc(ack, status="ok"), "field 'status' must be one of"),
        (Ack, enc(ack, episode_id="123"), "field 'episode_id'"),
        (Ack, enc(ack, episode_id=""), "field 'episode_id'"),  # "" only for "rejected"
        (Ack, enc(ack, reason=5), "field 'reason'"),
        (Ack, enc(ack, reason="x" * 501), "field 'reason'"),
        (Ack, enc(ack, extra=1), "unknown field 'extra'"),
        (Ack, enc({k: v for k, v in ack.items() if k != "status"}), "missing field 'status'"),
        (Status, enc(status, role="robot"), "field 'role'"),
        (Status, enc(status, state="dancing"), "unknown state"),
        (Status, enc(status, state=["online"]), "unknown state"),
        (Status, enc(status, role=["car"]), "field 'role'"),
        (Ack, enc(ack, status=["stored"]), "field 'status'"),
        (Status, enc(status, car_id="a/+"), "field 'car_id'"),
        (Status, enc(status, policy_version=True), "field 'policy_version'"),
        (Status, enc(status, detail=None), "field 'detail'"),
    ]
    for cls, data, reason in cases:
        with pytest.raises(ProtocolError) as e:
            cls.decode(data)
        assert reason in e.value.reason, (data[:60], e.value.reason)


def test_one_message_cap_for_the_car_and_the_trainer():
    """L2D_MAX_MESSAGE_MB (car) and --max-message-mb (trainer) read one rule."""
    from donkey_l2d.protocol.framing import DEFAULT_LIMITS, message_limits

    limits = message_limits(3)
    assert limits.max_episode_bytes == limits.max_weights_bytes == 3 * 2**20
    assert limits.max_header_bytes == DEFAULT_LIMITS.max_header_bytes
    with pytest.raises(ValueError, match="must be a positive int"):
        message_limits(0)
