"""Everything that crosses the car-trainer link: topics, framing, episodes, weights, acks.

The original L2D code sent pickles over an unauthenticated public broker with QoS 0 (remote
code execution for anyone on the broker, silent losses; see L2D_FACTS.md, "Known
weaknesses"). Here nothing from the wire is ever unpickled (no ``pickle``, no ``torch.load``,
no ``numpy.load(allow_pickle=True)``), every message is versioned, size-limited and checked,
and a bad message raises :class:`ProtocolError` with one short ``.reason`` and changes
nothing: no file left behind, no partial state.

Topics (publish with ``QOS``; ``<car>`` is a car id, see :func:`check_car_id`)::

    l2d/<car>/episodes       car -> trainer   episode frame (b"L2DE")
    l2d/<car>/episodes/ack   trainer -> car   Ack JSON
    l2d/<car>/weights        trainer -> car   weights frame (b"L2DW"), retained
    l2d/<car>/status         both             Status JSON, retained; the car's last will
                                              is ``Status("car", "offline", car).encode()``

Binary frame (episodes, weights)::

    magic (4 bytes) | header length (big-endian u32) | header (UTF-8 JSON object) | payload

The header always has ``protocol``, ``kind``, ``sha256`` (hex digest of the payload) and
``payload_bytes``. An episode payload is an uncompressed tar of the tub folder (JPEGs do not
compress); a weights payload is a safetensors file.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import re
import shutil
import struct
import sys
import tarfile
import tempfile
from collections.abc import Mapping
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any, ClassVar, Self

import numpy as np

from .channels import POLICY_VERSION as POLICY_VERSION_KEY

PROTOCOL_VERSION = 1
#: MQTT QoS for every topic: at-least-once (the original used QoS 0 and lost uploads);
#: duplicates are expected and handled (Ack status "duplicate")
QOS = 1

EPISODE_MAGIC = b"L2DE"
WEIGHTS_MAGIC = b"L2DW"
EPISODE_KIND = "episode"
WEIGHTS_KIND = "weights"
_MAGICS = {EPISODE_MAGIC: EPISODE_KIND, WEIGHTS_MAGIC: WEIGHTS_KIND}
_PREFIX = struct.Struct(">4sI")

#: prefix of the temporary folder an incoming episode is extracted into, inside ``dest_root``;
#: hidden, so tub readers skip it; :func:`remove_stale_incoming` deletes leftovers of a crash
INCOMING_PREFIX = ".incoming-"

KiB = 1024
MiB = 1024 * KiB


class ProtocolError(ValueError):
    """A message (or a value meant for one) broke the protocol; ``reason`` fits one log line."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


class DuplicateEpisode(ProtocolError):
    """The episode is valid but already stored at ``path``: ack it as "duplicate"."""

    def __init__(self, header: EpisodeHeader, path: Path) -> None:
        super().__init__("duplicate")
        self.header = header
        self.path = path


@dataclass(frozen=True)
class Limits:
    """Size limits, checked before anything is parsed or written (MQTT caps a message at
    256 MB; mosquitto's ``message_size_limit`` can lower that: keep these below it)."""

    #: whole episode message; a 1000-step episode of 160x120 JPEGs is about 5-8 MB (we
    #: measured 3.5 MB for smooth frames, 13 MB for pure noise; tar adds ~0.8 KB per file)
    max_episode_bytes: int = 64 * MiB
    #: whole weights message; Dreamer's policy weights are about 5 MB
    max_weights_bytes: int = 64 * MiB
    #: JSON header of a frame (a weights spec of a few hundred tensors is ~30 KB)
    max_header_bytes: int = 64 * KiB
    #: tar members (files and folders) of one episode; 1000 steps make about 1005
    max_episode_files: int = 4096
    #: one file of a tub; the largest is a catalog (~400 B/record, 2000 records per catalog)
    max_file_bytes: int = 16 * MiB
    #: an Ack or Status JSON message
    max_json_bytes: int = 4 * KiB

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if type(value) is not int or value < 1:
                raise ValueError(f"Limits.{f.name} must be a positive int, got {value!r}")


DEFAULT_LIMITS = Limits()

# --- names and topics -------------------------------------------------------------------------
#: car ids and agent names also name folders and topic levels: no ".", "..", "/", "+", "#"
_CAR_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
_AGENT = _CAR_ID
_HEX32 = re.compile(r"[0-9a-f]{32}")
_HEX64 = re.compile(r"[0-9a-f]{64}")
_TOKEN = re.compile(r"[A-Za-z0-9_.:+-]{1,128}")
_TENSOR_NAME = re.compile(r"[A-Za-z0-9_.:/-]{1,256}")
#: one component of a path inside a tub: no hidden files, no "." or "..", no separators
_PATH_PART = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,127}")
_MAX_DEPTH = 8

TOPIC_ROOT = "l2d"
_SUFFIXES = ("episodes", "episodes/ack", "weights", "status")
EPISODES_WILDCARD = f"{TOPIC_ROOT}/+/episodes"  #: a trainer serving all cars subscribes here
ACK_WILDCARD = f"{TOPIC_ROOT}/+/episodes/ack"
WEIGHTS_WILDCARD = f"{TOPIC_ROOT}/+/weights"
STATUS_WILDCARD = f"{TOPIC_ROOT}/+/status"


def check_car_id(car_id: Any) -> str:
    """Return ``car_id`` if it is 1-64 of ``[A-Za-z0-9_.-]`` starting with a letter or digit
    (so no ``/``, ``+``, ``#``, ``..``)."""
    if not isinstance(car_id, str) or not _CAR_ID.fullmatch(car_id):
        raise ProtocolError(f"invalid car id {_show(car_id)}: use 1-64 of A-Z a-z 0-9 _ . - "
                            "starting with a letter or digit")
    return car_id


def episodes_topic(car_id: str) -> str:
    return f"{TOPIC_ROOT}/{check_car_id(car_id)}/episodes"


def ack_topic(car_id: str) -> str:
    return f"{TOPIC_ROOT}/{check_car_id(car_id)}/episodes/ack"


def weights_topic(car_id: str) -> str:
    """Published retained, so a car that connects gets the latest policy at once."""
    return f"{TOPIC_ROOT}/{check_car_id(car_id)}/weights"


def status_topic(car_id: str) -> str:
    """Retained; the car's last will here is its "offline" Status."""
    return f"{TOPIC_ROOT}/{check_car_id(car_id)}/status"


def car_id_from_topic(topic: str) -> str:
    """The car id of any topic above (``l2d/car7/episodes`` -> ``car7``)."""
    parts = topic.split("/") if isinstance(topic, str) else []
    if len(parts) < 3 or parts[0] != TOPIC_ROOT or "/".join(parts[2:]) not in _SUFFIXES:
        raise ProtocolError(f"not an l2d topic: {_show(topic)}")
    return check_car_id(parts[1])


# --- field checks -----------------------------------------------------------------------------
def _show(value: Any, n: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= n else text[:n] + "..."


def _check_str(name: str, value: Any, pattern: re.Pattern) -> None:
    if not isinstance(value, str) or not pattern.fullmatch(value):
        raise ProtocolError(f"field {name!r}: invalid value {_show(value)}")


def _check_int(name: str, value: Any, minimum: int) -> None:
    if type(value) is not int or value < minimum:  # bool is an int subclass: refused
        raise ProtocolError(f"field {name!r} must be an int >= {minimum}, got {_show(value)}")


def _check_text(name: str, value: Any, max_len: int) -> None:
    if not isinstance(value, str) or len(value) > max_len:
        raise ProtocolError(f"field {name!r} must be a string of at most {max_len} chars")


def _check_version_kind(obj: dict, kind: str) -> None:
    """Checked first: a newer peer's message gets this reason, not one about its fields."""
    for name in ("protocol", "kind"):
        if name not in obj:
            raise ProtocolError(f"missing field {name!r}")
    if obj["protocol"] != PROTOCOL_VERSION or type(obj["protocol"]) is not int:
        raise ProtocolError(f"unsupported protocol version {_show(obj.get('protocol'))} "
                            f"(this side speaks {PROTOCOL_VERSION})")
    if obj.get("kind") != kind:
        raise ProtocolError(f"wrong kind {_show(obj.get('kind'))}, expected {kind!r}")


def _build(cls, obj: dict):
    """``cls(**obj)`` with exactly its fields: a missing or unknown one is refused."""
    names = {f.name for f in fields(cls)}
    missing, unknown = sorted(names - set(obj)), sorted(set(obj) - names)
    if missing:
        raise ProtocolError(f"missing field {missing[0]!r}")
    if unknown:
        raise ProtocolError(f"unknown field {_show(unknown[0])}")
    return cls(**obj)


#: deepest nesting of JSON arrays and objects accepted anywhere: headers, Acks, Statuses and the
#: files of a tub (ours nest 3 deep at most)
MAX_JSON_DEPTH = 32
#: the files of a tub that donkeycar's Tub reader parses as JSON (manifest.json, the catalogs,
#: their .catalog_manifest)
_JSON_SUFFIXES = (".json", ".catalog", ".catalog_manifest")


def _check_depth(data: bytes | memoryview, what: str) -> None:
    """Count the nesting before any parser sees it. json's C parser recurses once per level,
    and importing donkeycar raises the recursion limit to 100000 (donkeycar/__init__.py), more
    than the C stack holds: 200000 ``[`` in a tub's manifest killed the trainer with a
    segfault, not a RecursionError. Brackets inside strings do not count: escaped backslashes,
    then escaped quotes are dropped, and every quote left opens or closes a string until the
    end of its line (donkeycar reads catalogs line by line and skips a broken one, so a quote
    left open must not hide the next line's brackets). Never fewer levels than a parser meets."""
    codes = np.frombuffer(bytes(data).replace(b"\\\\", b"").replace(b'\\"', b""), np.uint8)
    quoted = np.logical_xor.accumulate(codes == ord('"'))
    ends = np.flatnonzero(codes == ord("\n"))
    lines = np.diff(np.concatenate([[0], ends, [len(codes)]]))  # from each newline on
    quoted ^= np.repeat(np.concatenate([[False], quoted[ends]]), lines)  # each line afresh
    outside = codes[~quoted]
    opens = (outside == ord("[")) | (outside == ord("{"))
    brackets = opens | (outside == ord("]")) | (outside == ord("}"))
    if np.where(opens[brackets], 1, -1).cumsum().max(initial=0) > MAX_JSON_DEPTH:
        raise ProtocolError(f"{what} nests deeper than {MAX_JSON_DEPTH} levels")


def _json_loads(data: bytes | memoryview, what: str) -> Any:
    _check_depth(data, what)

    def no_duplicates(pairs):
        keys = [k for k, _ in pairs]
        if len(keys) != len(set(keys)):
            raise ProtocolError(f"{what} has a duplicate key")
        return dict(pairs)

    def no_constants(name):
        raise ProtocolError(f"{what} holds {name}, which is not JSON")

    try:
        return json.loads(bytes(data).decode("utf-8"), object_pairs_hook=no_duplicates,
                          parse_constant=no_constants)
    except ProtocolError:  # a duplicate key or a constant: a ValueError with its own reason
        raise
    except UnicodeDecodeError:
        raise ProtocolError(f"{what} is not UTF-8") from None
    except (ValueError, RecursionError):  # also an integer past Python's 4300-digit limit
        raise ProtocolError(f"{what} is not JSON") from None


def _json_dumps(obj: dict) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


# --- frames -----------------------------------------------------------------------------------
def _frame(magic: bytes, header: Any, payload: bytes, limits: Limits) -> bytes:
    head = _json_dumps(asdict(header))
    if len(head) > limits.max_header_bytes:
        raise ProtocolError(f"header too large ({len(head)} > {limits.max_header_bytes} bytes)")
    return _PREFIX.pack(magic, len(head)) + head + payload


def _unframe(msg: Any, magic: bytes, max_bytes: int, limits: Limits) -> tuple[dict, memoryview]:
    """Check size, magic, header length, JSON, version and kind; return (header, payload)."""
    if not isinstance(msg, bytes | bytearray | memoryview):
        raise ProtocolError(f"message must be bytes, got {type(msg).__name__}")
    view = memoryview(msg).cast("B")
    if len(view) == 0:
        raise ProtocolError("empty message")
    if len(view) > max_bytes:
        raise ProtocolError(f"message too large ({len(view)} > {max_bytes} bytes)")
    if len(view) < _PREFIX.size:
        raise ProtocolError("truncated frame")
    got, head_len = _PREFIX.unpack(view[:_PREFIX.size])
    if got != magic:
        other = _MAGICS.get(got)
        raise ProtocolError(f"wrong frame: {other}, expected {_MAGICS[magic]}" if other else
                            f"bad magic {_show(bytes(got))} (not an L2D {_MAGICS[magic]} frame)")
    if head_len > limits.max_header_bytes:
        raise ProtocolError(f"header too large ({head_len} > {limits.max_header_bytes} bytes)")
    end = _PREFIX.size + head_len
    if end > len(view):
        raise ProtocolError("truncated header")
    header = _json_loads(view[_PREFIX.size:end], "header")
    if not isinstance(header, dict):
        raise ProtocolError("header is not a JSON object")
    _check_version_kind(header, _MAGICS[magic])
    return header, view[end:]


def _read_header(msg: Any, cls: type, limits: Limits, expected_car_id: str | None = None):
    """(header, payload) of an episode or weights frame; the payload is not hashed here."""
    if cls is EpisodeHeader:
        obj, payload = _unframe(msg, EPISODE_MAGIC, limits.max_episode_bytes, limits)
    else:
        obj, payload = _unframe(msg, WEIGHTS_MAGIC, limits.max_weights_bytes, limits)
        obj.setdefault("run_id", "")  # weights from before run ids (WeightsHeader.run_id)
    header = _build(cls, obj)
    if len(payload) != header.payload_bytes:
        raise ProtocolError(f"payload length mismatch: header says {header.payload_bytes}, "
                            f"got {len(payload)} bytes")
    if expected_car_id is not None and header.car_id != expected_car_id:
        raise ProtocolError(f"car id {header.car_id!r} != {expected_car_id!r} of the topic")
    return header, payload


# --- episodes ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class EpisodeHeader:
    """What an episode message says about itself (checked against the tub on unpacking)."""

    car_id: str
    episode_id: str  #: 32 lowercase hex chars (uuid4().hex, parts/episode.py)
    agent: str
    policy_version: int  #: the policy that drove the episode
    steps: int  #: records in the tub
    sha256: str
    payload_bytes: int
    protocol: int = PROTOCOL_VERSION
    kind: str = EPISODE_KIND

    def __post_init__(self) -> None:
        _check_version_kind({"protocol": self.protocol, "kind": self.kind}, EPISODE_KIND)
        _check_str("car_id", self.car_id, _CAR_ID)
        _check_str("episode_id", self.episode_id, _HEX32)
        _check_str("agent", self.agent, _AGENT)
        _check_int("policy_version", self.policy_version, 0)
        _check_int("steps", self.steps, 1)
        _check_str("sha256", self.sha256, _HEX64)
        _check_int("payload_bytes", self.payload_bytes, 0)


@dataclass(frozen=True)
class _Tub:
    """A tub in memory: ``files`` maps ``<name>/<relative path>`` to its bytes."""

    name: str
    dirs: tuple[str, ...]
    files: dict[str, bytes]


def pack_episode(tub_dir: str | os.PathLike, car_id: str, agent: str, policy_version: int,
                 limits: Limits = DEFAULT_LIMITS) -> bytes:
    """An episode message of a finished tub (parts/recorder.py). The episode id and the step
    count are read from the tub itself; what the receiver would reject is refused here.
    Hidden files in the tub (``.name``: local markers) are not part of the episode: skipped."""
    _check_str("car_id", car_id, _CAR_ID)  # the arguments first: a typo costs no tub read
    _check_str("agent", agent, _AGENT)
    _check_int("policy_version", policy_version, 0)
    tub = _read_tub(Path(tub_dir), limits)
    episode_id, steps, car = _tub_facts(tub)
    if car is not None and car != car_id:
        raise ProtocolError(f"the tub was recorded by car {_show(car)}, not {car_id!r}")
    payload = _tar(tub)
    header = EpisodeHeader(car_id=car_id, episode_id=episode_id, agent=agent,
                           policy_version=policy_version, steps=steps,
                           sha256=hashlib.sha256(payload).hexdigest(),
                           payload_bytes=len(payload))
    msg = _frame(EPISODE_MAGIC, header, payload, limits)
    if len(msg) > limits.max_episode_bytes:
        raise ProtocolError(f"message too large ({len(msg)} > {limits.max_episode_bytes} bytes)")
    return msg


def read_episode_header(msg: bytes, limits: Limits = DEFAULT_LIMITS,
                        expected_car_id: str | None = None) -> EpisodeHeader:
    """The checked header, without hashing or extracting the payload (to dedupe cheaply).
    ``expected_car_id``: the car id of the topic it came on, which the header must repeat."""
    return _read_header(msg, EpisodeHeader, limits, expected_car_id)[0]


def unpack_episode(msg: bytes, dest_root: str | os.PathLike, limits: Limits = DEFAULT_LIMITS,
                   expected_car_id: str | None = None) -> tuple[EpisodeHeader, Path]:
    """Verify an episode message and store its tub as ``dest_root/<tub folder name>``.

    Checks, in order: frame and header, length and sha256, every tar member (regular files
    and folders only, safe relative paths under one folder, counts and sizes) and the tub
    (its manifest's ``episode_id`` and record count must match the header), all in memory;
    then writes into a hidden temporary folder in ``dest_root`` and renames it into place.
    Raises :class:`DuplicateEpisode` (reason "duplicate") when that folder exists already,
    :class:`ProtocolError` for anything malformed; either way nothing is left on disk.
    An ``OSError`` (disk full) propagates, also after cleaning up: do not ack it.
    """
    header, payload = _read_header(msg, EpisodeHeader, limits, expected_car_id)
    if hashlib.sha256(payload).hexdigest() != header.sha256:
        raise ProtocolError("sha256 mismatch: the payload is corrupt")
    tub = _untar(payload, limits)
    episode_id, steps, car = _tub_facts(tub)
    if episode_id != header.episode_id:
        raise ProtocolError(f"tub episode_id {episode_id} != header {header.episode_id}")
    if steps != header.steps:
        raise ProtocolError(f"tub has {steps} records, header says {header.steps} steps")
    if car is not None and car != header.car_id:
        raise ProtocolError(f"tub car_id {_show(car)} != header {header.car_id!r}")
    return header, _store(tub, Path(dest_root), header)


def remove_stale_incoming(dest_root: str | os.PathLike) -> list[str]:
    """Delete temporary folders left in ``dest_root`` by a crash mid-unpack; their names."""
    stale = sorted(Path(dest_root).glob(INCOMING_PREFIX + "*"))
    for path in stale:
        shutil.rmtree(path, ignore_errors=True)
    return [p.name for p in stale]


def _check_path(name: str) -> list[str]:
    """The components of a tar member name, refused unless it is a plain relative path."""
    if name.startswith("/"):
        raise ProtocolError(f"absolute path in the tar: {_show(name)}")
    parts = name.split("/")
    if ".." in parts:
        raise ProtocolError(f"path leaves the tub folder: {_show(name)}")
    if len(parts) > _MAX_DEPTH or not all(_PATH_PART.fullmatch(p) for p in parts):
        raise ProtocolError(f"disallowed path in the tar: {_show(name)}")
    return parts


def _read_tub(tub_dir: Path, limits: Limits) -> _Tub:
    tub_dir = tub_dir.resolve()
    name = tub_dir.name
    if not tub_dir.is_dir():
        raise ProtocolError(f"no tub folder at {tub_dir}")
    _check_path(name)
    dirs, files = [name], {}
    pending = [(tub_dir, name)]
    while pending:
        folder, rel = pending.pop()
        with os.scandir(folder) as it:
            entries = sorted(it, key=lambda e: e.name)
        for entry in entries:
            if entry.name.startswith("."):  # local bookkeeping (the link's ack markers)
                continue
            path = f"{rel}/{entry.name}"
            _check_path(path)
            if entry.is_dir(follow_symlinks=False):
                dirs.append(path)
                pending.append((Path(entry.path), path))
            elif entry.is_file(follow_symlinks=False):
                if entry.stat(follow_symlinks=False).st_size > limits.max_file_bytes:
                    raise ProtocolError(f"file too large: {_show(path)}")
                files[path] = Path(entry.path).read_bytes()
            else:
                raise ProtocolError(f"not a regular file or folder: {_show(path)}")
            if len(dirs) + len(files) > limits.max_episode_files:
                raise ProtocolError(f"too many files (> {limits.max_episode_files})")
    return _Tub(name, tuple(sorted(dirs)), dict(sorted(files.items())))


def _tar(tub: _Tub) -> bytes:
    """Deterministic tar: sorted members, fixed owner/time/modes (same tub, same bytes)."""
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.USTAR_FORMAT) as tar:
        for path in tub.dirs:
            info = tarfile.TarInfo(path)
            info.type, info.mode = tarfile.DIRTYPE, 0o755
            tar.addfile(info)
        for path, data in tub.files.items():
            info = tarfile.TarInfo(path)
            info.size, info.mode = len(data), 0o644
            tar.addfile(info, io.BytesIO(data))
    return buf.getvalue()


def _untar(payload: bytes | memoryview, limits: Limits) -> _Tub:
    """Read a tar in memory, checking each member before its data is read."""
    name, dirs, files = None, {}, {}
    for member, parts, data in _tar_members(payload, limits):
        name = name or parts[0]
        if parts[0] != name or (len(parts) == 1 and data is not None):
            raise ProtocolError(f"tar member outside the tub folder: {_show(member.name)}")
        if member.name in files or member.name in dirs:
            raise ProtocolError(f"duplicate tar member {_show(member.name)}")
        (dirs if data is None else files)[member.name] = data
    if name is None:
        raise ProtocolError("the tar is empty")
    for path in [*dirs, *files]:  # "a/b" as a file and "a/b/c" would collide on disk
        parent = path.rsplit("/", 1)[0]
        while "/" in parent:
            if parent in files:
                raise ProtocolError(f"tar member under a file: {_show(path)}")
            parent = parent.rsplit("/", 1)[0]
    return _Tub(name, tuple(dirs), files)


def _tar_members(payload: bytes | memoryview, limits: Limits):
    """Yield (member, path parts, data or None for a folder); data is read only after the
    member's type, path and size passed :func:`_check_member`."""
    try:
        with tarfile.open(fileobj=io.BytesIO(payload), mode="r:") as tar:
            for count, member in enumerate(tar, start=1):
                if count > limits.max_episode_files:
                    raise ProtocolError(f"too many files (> {limits.max_episode_files})")
                parts = _check_member(member, limits)
                if member.isdir():
                    yield member, parts, None
                    continue
                data = tar.extractfile(member).read()
                if len(data) != member.size:
                    raise ProtocolError(f"truncated tar member {_show(member.name)}")
                yield member, parts, data
    except ProtocolError:
        raise
    # UnicodeError is a ValueError; OverflowError: a GNU long-name member claiming 2**63 bytes
    except (tarfile.TarError, EOFError, OSError, ValueError, OverflowError):
        raise ProtocolError("payload is not a valid tar") from None


def _check_member(member: tarfile.TarInfo, limits: Limits) -> list[str]:
    if member.issym():
        raise ProtocolError(f"symlink in the tar: {_show(member.name)}")
    if member.islnk():
        raise ProtocolError(f"hard link in the tar: {_show(member.name)}")
    if member.type not in (tarfile.REGTYPE, tarfile.AREGTYPE, tarfile.DIRTYPE):
        raise ProtocolError(f"not a regular file or folder in the tar: {_show(member.name)}")
    parts = _check_path(member.name)
    if member.size > limits.max_file_bytes:
        raise ProtocolError(f"tar member too large: {_show(member.name)} ({member.size} > "
                            f"{limits.max_file_bytes} bytes)")
    return parts


def _manifest(data: bytes | None) -> tuple[str, dict, list, int]:
    """(episode_id, metadata, catalog paths, record index) of a donkeycar tub's manifest.json,
    whose lines are: inputs, types, metadata, manifest metadata, catalog metadata."""
    if data is None:
        raise ProtocolError("the tub has no manifest.json")
    _check_depth(data, "the tub's manifest.json")
    try:
        lines = [json.loads(line) for line in data.decode().splitlines() if line.strip()]
        metadata, catalogs = lines[2], lines[4]
        paths, index = catalogs["paths"], catalogs["current_index"]
    except (ValueError, IndexError, KeyError, TypeError):
        raise ProtocolError("the tub's manifest.json is malformed") from None
    if not isinstance(metadata, dict) or not isinstance(paths, list) or type(index) is not int:
        raise ProtocolError("the tub's manifest.json is malformed")
    episode_id = metadata.get("episode_id")
    if not isinstance(episode_id, str) or not _HEX32.fullmatch(episode_id):
        raise ProtocolError("the tub's manifest has no valid episode_id")
    return episode_id, metadata, paths, index


def _read_manifest(tub_dir: Path) -> tuple[str, dict, list, int]:
    try:
        return _manifest((tub_dir / "manifest.json").read_bytes())
    except OSError as e:
        raise ProtocolError(f"cannot read the tub manifest in {tub_dir}: {e.strerror}") from None


def episode_id_of(tub_dir: str | os.PathLike) -> str:
    """The episode id in a local tub's manifest (car side: key of the upload queue)."""
    return _read_manifest(Path(tub_dir))[0]


def model_of(tub_dir: str | os.PathLike) -> str | None:
    """The model (agent) a local tub's manifest says drove it (parts/recorder.py metadata;
    None: it says none): the car sends a trainer only its own agent's episodes."""
    model = _read_manifest(Path(tub_dir))[1].get("model")
    return model if model is None else str(model)


def policy_version_of(tub_dir: str | os.PathLike) -> int:
    """The policy version of a local tub's first record: the policy that drove it."""
    tub_dir = Path(tub_dir)
    _, _, paths, _ = _read_manifest(tub_dir)
    try:
        with open(tub_dir / str(paths[0]), "rb") as f:
            line = f.readline()
        _check_depth(line, "the first record")  # a ProtocolError: a ValueError, caught below
        version = json.loads(line)[POLICY_VERSION_KEY]
    except (OSError, ValueError, IndexError, KeyError, TypeError):
        raise ProtocolError(f"no policy version in the first record of {tub_dir}") from None
    _check_int(POLICY_VERSION_KEY, version, 0)
    return version


def _tub_facts(tub: _Tub) -> tuple[str, int, str | None]:
    """(episode_id, records, car_id or None) of a tub in memory."""
    for path, data in tub.files.items():  # before donkeycar's reader parses them (trainer)
        if path.endswith(_JSON_SUFFIXES):
            _check_depth(data, f"tub file {_show(path)}")
    episode_id, metadata, paths, index = _manifest(tub.files.get(f"{tub.name}/manifest.json"))
    records = 0
    for path in paths:
        ok = isinstance(path, str) and _PATH_PART.fullmatch(path)
        data = tub.files.get(f"{tub.name}/{path}") if ok else None
        if data is None:
            raise ProtocolError(f"the tub's manifest names a missing catalog {_show(path)}")
        records += sum(1 for line in data.split(b"\n") if line.strip())
    if records != index:
        raise ProtocolError(f"the tub's catalogs hold {records} records, its manifest {index}")
    if records < 1:
        raise ProtocolError("the tub holds no records")
    car = metadata.get("car_id")
    return episode_id, records, car if car is None else str(car)


def _store(tub: _Tub, dest_root: Path, header: EpisodeHeader) -> Path:
    dest_root.mkdir(parents=True, exist_ok=True)
    dest = dest_root / tub.name
    if dest.exists():
        raise _taken(dest, header)
    tmp = Path(tempfile.mkdtemp(prefix=INCOMING_PREFIX, dir=dest_root))
    try:
        skip = len(tub.name) + 1
        for path in tub.dirs:
            (tmp / path[skip:]).mkdir(parents=True, exist_ok=True)
        for path, data in tub.files.items():
            target = tmp / path[skip:]
            target.parent.mkdir(parents=True, exist_ok=True)
            with open(target, "xb") as f:  # never through an existing file or link
                f.write(data)
        tmp.chmod(0o755)
        try:
            os.rename(tmp, dest)  # atomic; fails on a non-empty dest (a concurrent duplicate)
        except OSError:
            if dest.exists():
                raise _taken(dest, header) from None
            raise
        return dest
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _taken(dest: Path, header: EpisodeHeader) -> ProtocolError:
    """DuplicateEpisode if ``dest`` holds this very episode, else a name clash."""
    try:
        stored = _read_manifest(dest)[0]
    except (OSError, ProtocolError):
        stored = None
    if stored == header.episode_id:
        return DuplicateEpisode(header, dest)
    return ProtocolError(f"tub folder {dest.name} already holds another episode")


# --- weights ----------------------------------------------------------------------------------
#: name -> (numpy dtype name, shape)
TensorSpec = dict[str, tuple[str, tuple[int, ...]]]
#: dtypes that numpy and safetensors share (bfloat16 is not one: convert it to float32)
DTYPES = frozenset({"bool", "uint8", "int8", "uint16", "int16", "uint32", "int32", "uint64",
                    "int64", "float16", "float32", "float64"})
_MAX_NDIM = 8


def _normalize_spec(spec: Any) -> TensorSpec:
    """A checked TensorSpec from a mapping of name -> (dtype, shape) (lists accepted)."""
    if not isinstance(spec, Mapping) or not spec:
        raise ProtocolError("field 'tensors' must be a non-empty mapping")
    out = {}
    for name in sorted(spec):
        entry = spec[name]
        if not isinstance(name, str) or not _TENSOR_NAME.fullmatch(name):
            raise ProtocolError(f"invalid tensor name {_show(name)}")
        if not isinstance(entry, list | tuple) or len(entry) != 2:
            raise ProtocolError(f"tensor {_show(name)}: spec must be [dtype, shape]")
        dtype, shape = entry
        if not isinstance(dtype, str) or dtype not in DTYPES:
            raise ProtocolError(f"tensor {_show(name)}: unsupported dtype {_show(dtype)}")
        if (not isinstance(shape, list | tuple) or len(shape) > _MAX_NDIM
                or not all(type(n) is int and n >= 0 for n in shape)):
            raise ProtocolError(f"tensor {_show(name)}: invalid shape {_show(shape)}")
        out[name] = (dtype, tuple(shape))
    return out


@dataclass(frozen=True)
class WeightsHeader:
    """What a weights message says about itself (checked against its safetensors payload)."""

    agent: str
    policy_version: int
    config_hash: str  #: the learner's config: a car can refuse weights of another architecture
    tensors: TensorSpec
    sha256: str
    payload_bytes: int
    #: the trainer run (a random token per trainer data dir): versions count within a run, and
    #: a car takes a new run's weights whatever their version. Optional on the wire: weights
    #: from before run ids (a kept ``models/*.l2dw``) read as run "", same protocol version
    run_id: str = ""
    protocol: int = PROTOCOL_VERSION
    kind: str = WEIGHTS_KIND

    def __post_init__(self) -> None:
        _check_version_kind({"protocol": self.protocol, "kind": self.kind}, WEIGHTS_KIND)
        _check_str("agent", self.agent, _AGENT)
        _check_int("policy_version", self.policy_version, 0)
        _check_str("config_hash", self.config_hash, _TOKEN)
        object.__setattr__(self, "tensors", _normalize_spec(self.tensors))
        _check_str("sha256", self.sha256, _HEX64)
        _check_int("payload_bytes", self.payload_bytes, 0)
        if self.run_id != "":
            _check_str("run_id", self.run_id, _TOKEN)


def _to_numpy(name: str, value: Any) -> np.ndarray:
    torch = sys.modules.get("torch")  # never imported here: a torch tensor implies torch
    if torch is not None and isinstance(value, torch.Tensor):
        if value.dtype == torch.bfloat16:
            raise ProtocolError(f"tensor {_show(name)}: bfloat16 has no numpy dtype; send float32")
        value = value.detach().cpu().numpy()
    if not isinstance(value, np.ndarray):
        raise ProtocolError(f"tensor {_show(name)}: need a torch.Tensor or numpy array, got "
                            f"{type(value).__name__}")
    if value.dtype.name not in DTYPES:
        raise ProtocolError(f"tensor {_show(name)}: unsupported dtype {value.dtype}")
    if not value.dtype.isnative:
        value = value.astype(value.dtype.newbyteorder("="))
    return value if value.flags.c_contiguous else value.copy(order="C")


def spec_of(tensors: Mapping[str, Any]) -> TensorSpec:
    """The TensorSpec of torch tensors or numpy arrays (what a receiver would expect)."""
    return _normalize_spec({name: (_to_numpy(name, t).dtype.name, tuple(t.shape))
                            for name, t in tensors.items()})


def _check_finite(arrays: Mapping[str, np.ndarray]) -> None:
    for name in sorted(arrays):
        a = arrays[name]
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise ProtocolError(f"tensor {_show(name)} holds NaN or inf")


def _compare_spec(actual: TensorSpec, wanted: TensorSpec, label: str) -> None:
    """Refuse the first tensor (by name) whose presence, dtype or shape differs."""
    for name in sorted(set(actual) | set(wanted)):
        if name not in actual:
            raise ProtocolError(f"tensor {_show(name)} is missing ({label} spec has it)")
        if name not in wanted:
            raise ProtocolError(f"unexpected tensor {_show(name)} (not in the {label} spec)")
        (dtype, shape), (want_dtype, want_shape) = actual[name], wanted[name]
        if dtype != want_dtype:
            raise ProtocolError(f"tensor {_show(name)}: dtype {dtype} != {label} {want_dtype}")
        if shape != want_shape:
            raise ProtocolError(f"tensor {_show(name)}: shape {shape} != {label} {want_shape}")


def pack_weights(tensors: Mapping[str, Any], agent: str, policy_version: int, config_hash: str,
                 limits: Limits = DEFAULT_LIMITS, run_id: str = "") -> bytes:
    """A weights message of named torch tensors / numpy arrays (a policy's state dict);
    ``run_id``: the trainer run they belong to ("" for weights of no run: trained offline)."""
    import safetensors.numpy

    arrays = {name: _to_numpy(name, t) for name, t in tensors.items()}
    spec = spec_of(arrays)  # checks the names
    _check_finite(arrays)
    payload = safetensors.numpy.save(arrays)
    header = WeightsHeader(agent=agent, policy_version=policy_version, config_hash=config_hash,
                           tensors=spec, sha256=hashlib.sha256(payload).hexdigest(),
                           payload_bytes=len(payload), run_id=run_id)
    msg = _frame(WEIGHTS_MAGIC, header, payload, limits)
    if len(msg) > limits.max_weights_bytes:
        raise ProtocolError(f"message too large ({len(msg)} > {limits.max_weights_bytes} bytes)")
    return msg


def read_weights_header(msg: bytes, limits: Limits = DEFAULT_LIMITS) -> WeightsHeader:
    """The checked header (version, spec) without hashing or parsing the payload."""
    return _read_header(msg, WeightsHeader, limits)[0]


def unpack_weights(msg: bytes, expected_agent: str | None = None,
                   expected_spec: Mapping | None = None,
                   limits: Limits = DEFAULT_LIMITS) -> tuple[WeightsHeader, dict[str, np.ndarray]]:
    """Verify a weights message; return its header and arrays (parsed by safetensors, never
    unpickled). ``expected_agent`` / ``expected_spec``: what the receiving policy needs."""
    import safetensors.numpy

    header, payload = _read_header(msg, WeightsHeader, limits)
    if hashlib.sha256(payload).hexdigest() != header.sha256:
        raise ProtocolError("sha256 mismatch: the payload is corrupt")
    if expected_agent is not None and header.agent != expected_agent:
        raise ProtocolError(f"weights of agent {header.agent!r}, expected {expected_agent!r}")
    if expected_spec is not None:
        _compare_spec(header.tensors, _normalize_spec(expected_spec), "expected")
    try:
        arrays = safetensors.numpy.load(bytes(payload))
    except Exception as e:  # safetensors raises its own SafetensorError (an Exception)
        raise ProtocolError(f"payload is not a valid safetensors file ({_show(str(e), 50)})") \
            from None
    _compare_spec(spec_of(arrays), header.tensors, "header")
    _check_finite(arrays)
    return header, arrays


# --- small JSON messages ----------------------------------------------------------------------
class _JsonMessage:
    """``encode()`` / ``decode(data)`` for a frozen dataclass: one JSON object carrying
    ``protocol`` and ``kind`` besides the fields, checked as strictly as a frame header."""

    KIND: ClassVar[str]

    def encode(self) -> bytes:
        return _json_dumps({"protocol": PROTOCOL_VERSION, "kind": self.KIND, **asdict(self)})

    @classmethod
    def decode(cls, data: bytes, limits: Limits = DEFAULT_LIMITS) -> Self:
        if not isinstance(data, bytes | bytearray | memoryview):
            raise ProtocolError(f"message must be bytes, got {type(data).__name__}")
        if len(data) == 0:
            raise ProtocolError("empty message")
        if len(data) > limits.max_json_bytes:
            raise ProtocolError(f"message too large ({len(data)} > {limits.max_json_bytes} "
                                f"bytes)")
        obj = _json_loads(data, f"{cls.KIND} message")
        if not isinstance(obj, dict):
            raise ProtocolError(f"{cls.KIND} message is not a JSON object")
        _check_version_kind(obj, cls.KIND)
        return _build(cls, {k: v for k, v in obj.items() if k not in ("protocol", "kind")})


ACK_STATUSES = ("stored", "duplicate", "rejected")
_MAX_TEXT = 500


@dataclass(frozen=True)
class Ack(_JsonMessage):
    """Trainer -> car, one per episode message. ``episode_id`` may be "" only for "rejected"
    (a message too broken to name its episode)."""

    KIND: ClassVar[str] = "ack"
    episode_id: str
    status: str  #: one of ACK_STATUSES
    reason: str = ""  #: why it was rejected (a ProtocolError's reason)

    def __post_init__(self) -> None:
        if not (self.episode_id == "" and self.status == "rejected"):
            _check_str("episode_id", self.episode_id, _HEX32)
        if not isinstance(self.status, str) or self.status not in ACK_STATUSES:
            raise ProtocolError(f"field 'status' must be one of {ACK_STATUSES}, got "
                                f"{_show(self.status)}")
        _check_text("reason", self.reason, _MAX_TEXT)


STATUS_ROLES = ("car", "trainer")
#: connection states, the car's episode states (parts/episode.py State) and the trainer's
STATUS_STATES = frozenset({"online", "offline", "error",
                           "waiting_weights", "ready", "warmup", "driving", "ended", "uploading",
                           "idle", "training"})


@dataclass(frozen=True)
class Status(_JsonMessage):
    """Who is on the link and what it is doing (retained on ``status_topic``)."""

    KIND: ClassVar[str] = "status"
    role: str  #: one of STATUS_ROLES
    state: str  #: one of STATUS_STATES
    car_id: str
    policy_version: int | None = None  #: the policy the car drives / the trainer last sent
    detail: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.role, str) or self.role not in STATUS_ROLES:
            raise ProtocolError(f"field 'role' must be one of {STATUS_ROLES}, got "
                                f"{_show(self.role)}")
        if not isinstance(self.state, str) or self.state not in STATUS_STATES:
            raise ProtocolError(f"field 'state': unknown state {_show(self.state)}")
        _check_str("car_id", self.car_id, _CAR_ID)
        if self.policy_version is not None:
            _check_int("policy_version", self.policy_version, 0)
        _check_text("detail", self.detail, _MAX_TEXT)
