"""What every message on the link shares: the version, the binary frame, size limits, strict
JSON and the field checks, so that each kind of message refuses bad input the same way.

Binary frame (episodes, weights)::

    magic (4 bytes) | header length (big-endian u32) | header (UTF-8 JSON object) | payload

The header always has ``protocol``, ``kind``, ``sha256`` (hex digest of the payload) and
``payload_bytes``.
"""

from __future__ import annotations

import json
import re
import struct
from dataclasses import asdict, dataclass, fields
from typing import Any, NoReturn

import numpy as np

PROTOCOL_VERSION = 1

EPISODE_MAGIC = b"L2DE"
WEIGHTS_MAGIC = b"L2DW"
EPISODE_KIND = "episode"
WEIGHTS_KIND = "weights"
_MAGICS = {EPISODE_MAGIC: EPISODE_KIND, WEIGHTS_MAGIC: WEIGHTS_KIND}
_PREFIX = struct.Struct(">4sI")

KiB = 1024
MiB = 1024 * KiB

HEX32 = re.compile(r"[0-9a-f]{32}")
HEX64 = re.compile(r"[0-9a-f]{64}")
TOKEN = re.compile(r"[A-Za-z0-9_.:+-]{1,128}")


class ProtocolError(ValueError):
    """A message (or a value meant for one) broke the protocol; ``reason`` fits one log line."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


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


def message_limits(mib: int) -> Limits:
    """The limits of a car's ``L2D_MAX_MESSAGE_MB`` / a trainer's ``--max-message-mb``: one
    cap for episode and weights messages alike, the rest as default."""
    return Limits(max_episode_bytes=mib * MiB, max_weights_bytes=mib * MiB)


# --- field checks -----------------------------------------------------------------------------
def show(value: Any, n: int = 60) -> str:
    """``repr(value)`` cut to ``n`` characters: a reason quotes what it refused, briefly."""
    text = repr(value)
    return text if len(text) <= n else text[:n] + "..."


def check_str(name: str, value: Any, pattern: re.Pattern) -> None:
    if not isinstance(value, str) or not pattern.fullmatch(value):
        raise ProtocolError(f"field {name!r}: invalid value {show(value)}")


def check_int(name: str, value: Any, minimum: int) -> None:
    if type(value) is not int or value < minimum:  # bool is an int subclass: refused
        raise ProtocolError(f"field {name!r} must be an int >= {minimum}, got {show(value)}")


def check_text(name: str, value: Any, max_len: int) -> None:
    if not isinstance(value, str) or len(value) > max_len:
        raise ProtocolError(f"field {name!r} must be a string of at most {max_len} chars")


def check_version_kind(obj: dict, kind: str) -> None:
    """Checked first: a newer peer's message gets this reason, not one about its fields."""
    for name in ("protocol", "kind"):
        if name not in obj:
            raise ProtocolError(f"missing field {name!r}")
    if obj["protocol"] != PROTOCOL_VERSION or type(obj["protocol"]) is not int:
        raise ProtocolError(f"unsupported protocol version {show(obj.get('protocol'))} "
                            f"(this side speaks {PROTOCOL_VERSION})")
    if obj.get("kind") != kind:
        raise ProtocolError(f"wrong kind {show(obj.get('kind'))}, expected {kind!r}")


def build(cls: type, obj: dict) -> Any:
    """``cls(**obj)`` with exactly its fields: a missing or unknown one is refused."""
    names = {f.name for f in fields(cls)}
    missing, unknown = sorted(names - set(obj)), sorted(set(obj) - names)
    if missing:
        raise ProtocolError(f"missing field {missing[0]!r}")
    if unknown:
        raise ProtocolError(f"unknown field {show(unknown[0])}")
    return cls(**obj)


# --- strict JSON ------------------------------------------------------------------------------
#: deepest nesting of JSON arrays and objects accepted anywhere: headers, Acks, Statuses and the
#: files of a tub (ours nest 3 deep at most)
MAX_JSON_DEPTH = 32


def check_depth(data: bytes | memoryview, what: str) -> None:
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


def json_loads(data: bytes | memoryview, what: str) -> Any:
    check_depth(data, what)

    def no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
        keys = [k for k, _ in pairs]
        if len(keys) != len(set(keys)):
            raise ProtocolError(f"{what} has a duplicate key")
        return dict(pairs)

    def no_constants(name: str) -> NoReturn:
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


def json_dumps(obj: dict) -> bytes:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False).encode()


# --- frames -----------------------------------------------------------------------------------
def frame(magic: bytes, header: Any, payload: bytes, limits: Limits) -> bytes:
    head = json_dumps(asdict(header))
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
                            f"bad magic {show(bytes(got))} (not an L2D {_MAGICS[magic]} frame)")
    if head_len > limits.max_header_bytes:
        raise ProtocolError(f"header too large ({head_len} > {limits.max_header_bytes} bytes)")
    end = _PREFIX.size + head_len
    if end > len(view):
        raise ProtocolError("truncated header")
    header = json_loads(view[_PREFIX.size:end], "header")
    if not isinstance(header, dict):
        raise ProtocolError("header is not a JSON object")
    check_version_kind(header, _MAGICS[magic])
    return header, view[end:]


def read_frame(msg: Any, cls: type, magic: bytes, max_bytes: int, limits: Limits,
               defaults: dict | None = None) -> tuple[Any, memoryview]:
    """(header as ``cls``, payload) of a binary frame; the payload is not hashed here.
    ``defaults``: header fields a frame may leave out."""
    obj, payload = _unframe(msg, magic, max_bytes, limits)
    header = build(cls, {**(defaults or {}), **obj})
    if len(payload) != header.payload_bytes:
        raise ProtocolError(f"payload length mismatch: header says {header.payload_bytes}, "
                            f"got {len(payload)} bytes")
    return header, payload
