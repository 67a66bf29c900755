"""``donkey-l2d bench fuzz``: every decoder of the wire fed hostile bytes, for minutes.

A decoder that raises anything but :class:`~donkey_l2d.protocol.framing.ProtocolError` kills
the thread that called it (the trainer's worker, the car's network thread) instead of rejecting
one message: one bad message bricks the trainer or the car. The properties here say "only the
protocol's own error, and a rejected episode leaves nothing on disk"; the test suite runs them
bounded and derandomized (tests/test_fuzz.py), this bench runs them at random for as long as
asked, so a failure found by one is a failure of the other.

Random bytes stop at the magic and test nothing else, so most inputs are structure-aware
mutations of VALID messages: JSON fields set to values of random types (deep nesting and
over-long integers included), tar members renamed out of the tub, linked, oversized or
duplicated behind a correct sha256, tub files mangled, safetensors headers rewritten.

Hypothesis is a test dependency, not a runtime one: only :func:`hypothesis_api` imports it.
"""

from __future__ import annotations

import base64
import contextlib
import functools
import hashlib
import json
import logging
import struct
import tarfile
import tempfile
import time
import traceback
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from types import ModuleType
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from ..hardware import IMAGE_H, IMAGE_W
from ..protocol.episode_archive import (
    INCOMING_PREFIX,
    pack_episode,
    read_episode_header,
    unpack_episode,
)
from ..protocol.framing import MiB, ProtocolError
from ..protocol.messages import Ack, Status
from ..protocol.weights import pack_weights, read_weights_header, unpack_weights
from ..tensor_spec import DTYPES, TensorSpec, spec_of
from ..tubs import episode_id_of, parse_manifest, policy_version_of

if TYPE_CHECKING:
    from hypothesis.strategies import SearchStrategy

CAR_ID = "car1"
AGENT = "example"
#: examples per hypothesis run of the bench: small, so the time limit is kept within seconds
CHUNK = 100
_FRAME_PREFIX = struct.Struct(">4sI")
_DELETE = "<delete>"  #: a field edit that removes the field
_NASTY = "__l2d_fuzz_nasty__"  #: placeholder replaced by raw nasty JSON after json.dumps


def hypothesis_api() -> ModuleType:
    """The hypothesis package, or a one-line error saying how to get it."""
    try:
        import hypothesis
        import hypothesis.strategies  # noqa: F401
    except ImportError:
        raise RuntimeError("bench fuzz needs hypothesis: pip install hypothesis (or the test "
                           "extra: pip install -e '.[test]')") from None
    return hypothesis


# --- valid messages to mutate -----------------------------------------------------------------
@dataclass(frozen=True)
class Corpus:
    tub_name: str
    tub_files: dict[str, bytes]  #: path inside the tub -> content
    episode: bytes
    weights: bytes
    spec: TensorSpec
    acks: tuple[bytes, ...]
    statuses: tuple[bytes, ...]


def _record_tub(data_dir: Path, steps: int = 2) -> Path:
    """A real tub from the project's recorder (flat frames: the fuzzer wants small inputs)."""
    from ..parts.episode import EpisodeManager
    from ..parts.recorder import EpisodeRecorder

    manager = EpisodeManager(warmup_steps=0, auto_start=True, max_steps=steps)
    recorder = EpisodeRecorder(data_dir, metadata={"car_id": CAR_ID, "task": "steer",
                                                   "model": AGENT, "world": "sim 1"})
    rng = np.random.default_rng(0)
    for k in range(steps + 2):  # the start loop, the actions, the end
        state, _, step, reward, terminal, truncated, eid = manager.run(speed=0.5)
        image = np.full((IMAGE_H, IMAGE_W, 3), rng.integers(0, 255), np.uint8)  # ~700 B JPEGs
        recorder.run(state, step, reward, terminal, truncated, eid, image, 0.5, 0.1 * k, 0.0,
                     1.57, 0.2, 0.5, 0.19, 3)
    return recorder.finished[0]


@functools.cache
def corpus() -> Corpus:
    with tempfile.TemporaryDirectory(prefix="l2d-fuzz-corpus-") as tmp:
        tub = _record_tub(Path(tmp))
        files = {p.relative_to(tub).as_posix(): p.read_bytes()
                 for p in sorted(tub.rglob("*")) if p.is_file()}
        episode = pack_episode(tub, CAR_ID, AGENT, policy_version=3)
    arrays = {"W": np.linspace(-1, 1, 10, dtype=np.float32).reshape(2, 5),
              "steps": np.arange(3, dtype=np.int64), "mask": np.array([True, False])}
    weights = pack_weights(arrays, agent=AGENT, policy_version=1, config_hash="h1")
    eid = read_episode_header(episode).episode_id
    acks = (Ack(eid, "stored").encode(), Ack("", "rejected", "bad magic").encode())
    statuses = (Status("car", "online", CAR_ID).encode(),
                Status("trainer", "training", CAR_ID, 7, "busy").encode())
    return Corpus(tub.name, files, episode, weights, spec_of(arrays), acks, statuses)


# --- frames -------------------------------------------------------------------------------------
def split_frame(msg: bytes) -> tuple[bytes, dict, bytes]:
    magic, n = _FRAME_PREFIX.unpack_from(msg)
    end = _FRAME_PREFIX.size + n
    return magic, json.loads(msg[_FRAME_PREFIX.size:end]), msg[end:]


def join_frame(magic: bytes, head: bytes, payload: bytes, declared: int | None = None) -> bytes:
    """A frame whose header length field says ``declared`` (default: the truth)."""
    return _FRAME_PREFIX.pack(magic, len(head) if declared is None else declared) + head + payload


def sealed(valid: bytes, payload: bytes) -> bytes:
    """``valid``'s header with sha256 and payload_bytes made to match ``payload``, so the
    decoder gets past the hash to the payload's own parser."""
    magic, header, _ = split_frame(valid)
    header.update(sha256=hashlib.sha256(payload).hexdigest(), payload_bytes=len(payload))
    return join_frame(magic, json.dumps(header).encode(), payload)


@dataclass
class Member:
    """A tar member as the fuzzer builds it: anything tarfile can write, sizes that lie."""

    name: str
    type: bytes = tarfile.REGTYPE
    data: bytes = b""
    size: int | None = None  #: the size the header claims (default: len(data))
    linkname: str = ""
    pax: dict[str, str] = field(default_factory=dict)


def tub_members(name: str, files: dict[str, bytes]) -> list[Member]:
    dirs = sorted({name} | {f"{name}/{p.rsplit('/', 1)[0]}" for p in files if "/" in p})
    return ([Member(d, tarfile.DIRTYPE) for d in dirs]
            + [Member(f"{name}/{p}", data=data) for p, data in sorted(files.items())])


#: a tarfile format: USTAR_FORMAT, GNU_FORMAT or PAX_FORMAT
TarFormat = Literal[0, 1, 2]


def tar_bytes(members: list[Member], fmt: TarFormat = tarfile.USTAR_FORMAT,
              end: bool = True) -> bytes:
    """The members as a tar, written block by block (``tarfile.addfile`` would refuse the lies);
    a member no tar format can encode is left out."""
    out = bytearray()
    for m in members:
        info = tarfile.TarInfo(m.name)
        info.type, info.linkname, info.mode, info.mtime = m.type, m.linkname, 0o644, 0
        info.size = len(m.data) if m.size is None else m.size
        info.pax_headers = dict(m.pax)
        block = _tar_header(info, fmt)
        if block is not None:
            out += block + m.data + bytes(-len(m.data) % tarfile.BLOCKSIZE)
    if end:
        out += bytes(2 * tarfile.BLOCKSIZE)
    return bytes(out)


def _tar_header(info: tarfile.TarInfo, fmt: TarFormat) -> bytes | None:
    for f in (fmt, tarfile.GNU_FORMAT, tarfile.PAX_FORMAT):
        try:
            return info.tobuf(f, "utf-8", "surrogateescape")
        except (ValueError, OverflowError):  # a number or name this format cannot hold
            continue
    return None


# --- strategies ---------------------------------------------------------------------------------
_BYTE_OPS = ("flip", "set", "insert", "delete", "truncate")
_EPISODE_FIELDS = ("protocol", "kind", "car_id", "episode_id", "agent", "policy_version",
                   "steps", "sha256", "payload_bytes")
_WEIGHTS_FIELDS = ("protocol", "kind", "agent", "policy_version", "config_hash", "tensors",
                   "sha256", "payload_bytes", "run_id")
_ACK_FIELDS = ("protocol", "kind", "episode_id", "status", "reason")
_STATUS_FIELDS = ("protocol", "kind", "role", "state", "car_id", "policy_version", "detail")
_TAR_TYPES = (tarfile.REGTYPE, tarfile.AREGTYPE, tarfile.LNKTYPE, tarfile.SYMTYPE,
              tarfile.CHRTYPE, tarfile.BLKTYPE, tarfile.DIRTYPE, tarfile.FIFOTYPE,
              tarfile.CONTTYPE, tarfile.GNUTYPE_SPARSE, tarfile.GNUTYPE_LONGNAME,
              tarfile.GNUTYPE_LONGLINK, tarfile.XHDTYPE, tarfile.XGLTYPE, b"Z")
_PAX_KEYS = ("path", "linkpath", "size", "mtime", "uid", "hdrcharset", "GNU.sparse.major",
             "GNU.sparse.minor", "GNU.sparse.map", "GNU.sparse.size", "GNU.sparse.realsize",
             "GNU.sparse.name", "GNU.sparse.offset", "GNU.sparse.numbytes")
_PAX_VALUES = ("0", "1", "-1", "-512", "1.5", "BINARY", "0,1,2", "99999999999999", "x", "")
_EXTRA_FILES = ("catalog_1.catalog", "catalog_1.catalog_manifest", "images/x.jpg", "extra")


def _apply_byte_ops(data: bytes, hot: int, ops: list[tuple]) -> bytes:
    """``data`` edited; an op flagged hot lands in the first ``hot`` bytes (prefix + header)."""
    buf = bytearray(data)
    for op, where, blob, in_hot in ops:
        n = len(buf)
        pos = where % max(min(hot, n) if in_hot else n, 1)
        if op == "flip" and n:
            buf[pos] ^= 1 << (where % 8)
        elif op == "set" and n:
            buf[pos] = blob[0]
        elif op == "insert":
            buf[pos:pos] = blob
        elif op == "delete":
            del buf[pos:pos + len(blob)]
        elif op == "truncate":
            del buf[pos:]
    return bytes(buf)


def _set_fields(doc: dict, edits: list[tuple[str, Any]]) -> dict:
    doc = dict(doc)
    for key, value in edits:
        if value == _DELETE:
            doc.pop(key, None)
        else:
            doc[key] = value
    return doc


def _dumps(doc: Any, ascii_only: bool, nasty: bytes | None = None) -> bytes:
    """JSON of ``doc`` (NaN and lone surrogates allowed: they are inputs here); ``nasty``
    replaces the placeholder value in it, so nesting and digits past any sane parser's limit
    land inside an otherwise valid object."""
    text = json.dumps(doc, ensure_ascii=ascii_only).encode("utf-8", "surrogatepass")
    return text if nasty is None else text.replace(json.dumps(_NASTY).encode(), nasty)


class Strategies:
    """The hypothesis strategies of every decoder, from valid messages of the corpus."""

    def __init__(self, st: ModuleType, c: Corpus) -> None:
        self.st, self.c = st, c

    # generic -----------------------------------------------------------------------------------
    def json_values(self) -> SearchStrategy[object]:
        st = self.st
        leaves = (st.none() | st.booleans() | st.integers() | st.floats()
                  | st.text(max_size=24) | st.sampled_from(["", "0" * 32, "a" * 64, "car1"]))
        return st.recursive(leaves, lambda kids: st.lists(kids, max_size=3)
                            | st.dictionaries(st.text(max_size=8), kids, max_size=3),
                            max_leaves=8)

    def nasty_json(self) -> SearchStrategy[bytes]:
        """JSON (or nearly JSON) that breaks parsers: deep nesting, digits, NaN, bad UTF-8."""
        st = self.st
        n = st.sampled_from([1, 999, 1000, 1001, 4300, 4301, 6000]) | st.integers(1, 6000)
        return st.one_of(
            n.map(lambda k: b"[" * k + b"]" * k),
            n.map(lambda k: b'{"a":' * k + b"1" + b"}" * k),
            n.map(lambda k: b"[" * k), n.map(lambda k: b"9" * k),
            n.map(lambda k: b"-0." + b"1" * k),
            st.sampled_from([b"NaN", b"-Infinity", b"1e999", b'"\\ud800"', b"\xff\xfe", b"",
                             b'{"a":1,"a":2}', b"null", b"[]", b"{}", b'"\x00"', b"tru"]))

    def byte_mutations(self, data: bytes, hot: int | None = None) -> SearchStrategy[bytes]:
        st = self.st
        op = st.tuples(st.sampled_from(_BYTE_OPS), st.integers(0, 2**32),
                       st.binary(min_size=1, max_size=16), st.booleans())
        return st.lists(op, min_size=1, max_size=8).map(
            functools.partial(_apply_byte_ops, data, hot or len(data)))

    def json_doc(self, doc: dict, fields: tuple[str, ...]) -> SearchStrategy[bytes]:
        """``doc`` as JSON with fields set to random values, deleted, or one made nasty."""
        st = self.st
        key = st.sampled_from(fields) | st.text(max_size=8)
        edits = st.lists(st.tuples(key, st.just(_DELETE) | self.json_values()), max_size=4)
        nasty = st.none() | st.tuples(st.sampled_from(fields), self.nasty_json())
        return st.builds(self._doc_bytes, st.just(doc), edits, nasty, st.booleans())

    @staticmethod
    def _doc_bytes(doc: dict, edits: list, nasty: tuple | None, ascii_only: bool) -> bytes:
        doc = _set_fields(doc, edits)
        if nasty is None:
            return _dumps(doc, ascii_only)
        return _dumps({**doc, nasty[0]: _NASTY}, ascii_only, nasty[1])

    def frames(self, valid: bytes, fields: tuple[str, ...]) -> SearchStrategy[bytes]:
        """Raw bytes, byte edits of the whole frame, and header edits over the real payload
        (or a mutated one, resealed or not)."""
        st = self.st
        magic, header, payload = split_frame(valid)
        hot = len(valid) - len(payload)
        resealed = st.booleans().flatmap(lambda reseal: st.builds(
            lambda p: (split_frame(sealed(valid, p))[1] if reseal else header, p),
            st.just(payload) | self.byte_mutations(payload)))
        edited = resealed.flatmap(lambda hp: st.builds(
            join_frame, st.just(magic), self.json_doc(hp[0], fields), st.just(hp[1]),
            st.none() | st.integers(0, 2**32 - 1)))
        return st.one_of(st.binary(max_size=256), st.binary(max_size=256).map(magic.__add__),
                         self.byte_mutations(valid, hot), edited)

    def small_json(self, valids: tuple[bytes, ...],
                   fields: tuple[str, ...]) -> SearchStrategy[bytes]:
        st = self.st
        valid = st.sampled_from(valids)
        return st.one_of(st.binary(max_size=256),
                         valid.flatmap(lambda v: self.byte_mutations(v)),
                         valid.flatmap(lambda v: self.json_doc(json.loads(v), fields)),
                         self.nasty_json(), self.json_values().map(lambda v: _dumps(v, True)))

    # episodes --------------------------------------------------------------------------------
    def member_names(self) -> SearchStrategy[str]:
        st, t = self.st, self.c.tub_name
        known = [t, f"{t}/images", *(f"{t}/{p}" for p in self.c.tub_files)]
        nasty = [f"{t}/../escape", "../escape", f"/{t}/manifest.json", "/etc/passwd",
                 f"{t}/images/../../escape", f"{t}//manifest.json", f"./{t}/manifest.json",
                 f"{t}/.hidden", "other/manifest.json", f"{t}/" + "d/" * 12 + "f",
                 f"{t}/" + "a" * 200, f"{t}/manifest.json/x", "", ".", "..", f"{t}/x\x00y",
                 f"{t}/sp ace", f"{t}/\u00e9", INCOMING_PREFIX + "x/y", f"{t}\\..\\escape",
                 f"{t}/images/"]
        return (st.sampled_from(known + nasty) | st.text(max_size=40)
                | st.builds("{}/{}".format, st.sampled_from(known), st.text(max_size=16)))

    def member_edits(self) -> SearchStrategy[tuple[object, ...]]:
        st = self.st
        i = st.integers(0, 64)
        size = st.integers() | st.sampled_from([-1, 0, 1, 511, 512, 16 * MiB + 1, 8**11, 2**63])
        link = st.sampled_from(["../../etc/passwd", "/etc/passwd",
                                f"{self.c.tub_name}/manifest.json"]) | st.text(max_size=16)
        pax = st.dictionaries(st.sampled_from(_PAX_KEYS) | st.text(max_size=8),
                              st.sampled_from(_PAX_VALUES) | st.text(max_size=12), max_size=3)
        return st.one_of(
            st.tuples(st.just("name"), i, self.member_names()),
            st.tuples(st.just("type"), i, st.sampled_from(_TAR_TYPES), link),
            st.tuples(st.just("size"), i, size), st.tuples(st.just("pax"), i, pax),
            st.tuples(st.just("data"), i, st.binary(max_size=64)),
            st.tuples(st.just("copy"), i, self.member_names()), st.tuples(st.just("drop"), i))

    def tar_payloads(self) -> SearchStrategy[bytes]:
        st = self.st
        return st.builds(self._edited_tar, st.lists(self.member_edits(), min_size=1, max_size=4),
                         st.sampled_from([tarfile.USTAR_FORMAT, tarfile.GNU_FORMAT,
                                          tarfile.PAX_FORMAT]), st.booleans())

    def _edited_tar(self, edits: list[tuple], fmt: TarFormat, end: bool) -> bytes:
        members = tub_members(self.c.tub_name, self.c.tub_files)
        for kind, i, *args in edits:
            m = members[i % len(members)] if members else Member("x")
            if kind == "name":
                m.name = args[0]
            elif kind == "type":
                m.type, m.linkname = args
            elif kind == "size":
                m.size = args[0]
            elif kind == "pax":
                m.pax = args[0]
            elif kind == "data":
                m.data = args[0]
            elif kind == "copy":  # a duplicate (same name) or a second copy under another name
                members.append(Member(args[0] if i % 2 else m.name, m.type, m.data))
            elif members:
                members.remove(m)
        return tar_bytes(members, fmt, end)

    def episode_payloads(self) -> SearchStrategy[bytes]:
        """Frames with a correct sha256 over a hostile tar: the tar parser's turn."""
        payload = split_frame(self.c.episode)[2]
        return (self.tar_payloads() | self.byte_mutations(payload)).map(
            functools.partial(sealed, self.c.episode))

    def manifests(self) -> SearchStrategy[bytes]:
        """manifest.json with a line replaced, a catalog or metadata field set, bytes edited."""
        st = self.st
        lines = self.c.tub_files["manifest.json"].decode().splitlines()
        line = st.integers(0, 6)
        return st.one_of(
            st.builds(self._manifest_line, st.just(lines), line,
                      self.json_values().map(lambda v: _dumps(v, True)) | self.nasty_json()),
            st.builds(self._manifest_field, st.just(lines), st.sampled_from([2, 4]),
                      st.sampled_from(["paths", "current_index", "episode_id", "car_id",
                                       "deleted_indexes", "max_len"]) | st.text(max_size=6),
                      self.json_values() | st.just(_DELETE) | st.sampled_from(
                          [["../manifest.json"], ["/etc/passwd"], ["images"], ["manifest.json"],
                           ["catalog_0.catalog"] * 2, -1, 2**63, True, 2.0])),
            self.byte_mutations(self.c.tub_files["manifest.json"]))

    @staticmethod
    def _manifest_line(lines: list[str], k: int, value: bytes) -> bytes:
        raw = [line.encode() for line in lines]
        raw[k:k + 1] = [value]
        return b"\n".join(raw) + b"\n"

    @staticmethod
    def _manifest_field(lines: list[str], k: int, key: str, value: Any) -> bytes:
        lines = list(lines)
        lines[k] = json.dumps(_set_fields(json.loads(lines[k]), [(key, value)]))
        return ("\n".join(lines) + "\n").encode()

    def tub_files(self) -> SearchStrategy[dict[str, bytes]]:
        """A tub's files (names from a fixed safe set) with contents mangled or missing."""
        st = self.st
        files = self.c.tub_files
        catalog = files["catalog_0.catalog"]
        records = st.builds(self._record_edit, st.just(catalog), st.integers(0, 3),
                            st.sampled_from(sorted(json.loads(catalog.splitlines()[0])))
                            | st.text(max_size=6), self.json_values() | st.just(_DELETE))
        edit = st.one_of(
            st.tuples(st.just("manifest.json"), self.manifests()),
            st.tuples(st.just("catalog_0.catalog"),
                      records | self.byte_mutations(catalog) | self.nasty_json()),
            st.sampled_from(sorted(files)).flatmap(
                lambda p: st.tuples(st.just(p), self.byte_mutations(files[p])
                                    | st.binary(max_size=64) | st.just(None))),
            st.tuples(st.sampled_from(_EXTRA_FILES), st.binary(max_size=64) | self.nasty_json()))
        return st.lists(edit, min_size=1, max_size=3).map(self._edited_files)

    def _edited_files(self, edits: list[tuple[str, bytes | None]]) -> dict[str, bytes]:
        files = dict(self.c.tub_files)
        for path, content in edits:
            if content is None:
                files.pop(path, None)
            else:
                files[path] = content
        return files

    @staticmethod
    def _record_edit(catalog: bytes, k: int, key: str, value: Any) -> bytes:
        lines = catalog.splitlines()
        k %= len(lines)
        lines[k] = _dumps(_set_fields(json.loads(lines[k]), [(key, value)]), True)
        return b"\n".join(lines) + b"\n"

    # weights ---------------------------------------------------------------------------------
    def tensor_specs(self) -> SearchStrategy[object]:
        st = self.st
        name = st.sampled_from(sorted(self.c.spec)) | st.text(max_size=12)
        dtype = (st.sampled_from(sorted(DTYPES) + ["bfloat16", "object", "<f4"])
                 | self.json_values())
        shape = st.lists(st.integers() | st.sampled_from([0, 2, 3, 5, -1, 2**40]), max_size=9)
        entry = st.tuples(dtype, shape | self.json_values()).map(list) | self.json_values()
        return st.dictionaries(name, entry, max_size=4) | self.json_values()

    def safetensors_payloads(self) -> SearchStrategy[bytes]:
        """Payloads whose safetensors header lies: dtypes, shapes, offsets, its own length."""
        st = self.st
        payload = split_frame(self.c.weights)[2]
        (n,) = struct.unpack_from("<Q", payload)
        head, data = json.loads(payload[8:8 + n]), payload[8 + n:]
        key = st.sampled_from(sorted(head)) | st.text(max_size=6)
        value = st.fixed_dictionaries({}, optional={
            "dtype": st.sampled_from(["F32", "F16", "BF16", "F64", "I64", "U8", "BOOL",
                                      "F8_E4M3", "X"]) | self.json_values(),
            "shape": st.lists(st.integers(-2, 2**40), max_size=4) | self.json_values(),
            "data_offsets": st.lists(st.integers(-1, 2**64), max_size=3) | self.json_values()})
        return st.builds(self._safetensors, st.just(head),
                         st.lists(st.tuples(key, value | self.json_values()), max_size=3),
                         st.just(data) | self.byte_mutations(data) | st.binary(max_size=64),
                         st.none() | st.integers(0, 2**64 - 1))

    @staticmethod
    def _safetensors(head: dict, edits: list, data: bytes, declared: int | None) -> bytes:
        text = json.dumps(_set_fields(head, edits)).encode()
        return struct.pack("<Q", len(text) if declared is None else declared) + text + data

    def weights_messages(self) -> SearchStrategy[bytes]:
        st = self.st
        valid = self.c.weights
        magic, header, payload = split_frame(valid)
        respec = st.builds(lambda spec: join_frame(magic, json.dumps(
            {**header, "tensors": spec}).encode(), payload), self.tensor_specs())
        return st.one_of(self.frames(valid, _WEIGHTS_FIELDS), respec,
                         (self.safetensors_payloads() | self.byte_mutations(payload)).map(
                             functools.partial(sealed, valid)))


# --- properties ---------------------------------------------------------------------------------
class Finding(AssertionError):
    """A decoder broke its contract in a way other than raising: files left, files escaped."""


def _only(allowed: tuple[type[BaseException], ...], fn: Callable[..., Any], *args: Any,
          **kwargs: Any) -> Any:
    """``fn``'s result, or None when it raised one of ``allowed``; anything else propagates."""
    try:
        return fn(*args, **kwargs)
    except allowed:
        return None


def _tree(root: Path) -> list[str]:
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*"))


def check_unpack(msg: bytes) -> None:
    """unpack_episode raises only ProtocolError; a rejection leaves the destination empty; an
    acceptance writes one folder of plain files and folders; nothing lands beside it."""
    with tempfile.TemporaryDirectory(prefix="l2d-fuzz-") as tmp:
        sandbox = Path(tmp)
        dest = sandbox / "episodes"
        dest.mkdir()
        stored = _only((ProtocolError,), unpack_episode, msg, dest)
        if _tree(sandbox) != ["episodes", *(f"episodes/{p}" for p in _tree(dest))]:
            raise Finding(f"unpack_episode wrote outside its destination: {_tree(sandbox)}")
        if stored is None and _tree(dest):
            raise Finding(f"a rejected episode left files: {_tree(dest)}")
        if stored is not None:
            _check_stored(dest, stored[1])


def _check_stored(dest: Path, tub: Path) -> None:
    if tub.parent != dest or [p.name for p in dest.iterdir()] != [tub.name]:
        raise Finding(f"the episode was stored as {tub}, not one folder in {dest}")
    for p in tub.rglob("*"):
        if p.is_symlink() or not (p.is_file() or p.is_dir()):
            raise Finding(f"unpack_episode wrote a link or special file: {p}")


def check_episode_frame(msg: bytes) -> None:
    _only((ProtocolError,), read_episode_header, msg)
    check_unpack(msg)


def check_manifest(data: bytes) -> None:
    _only((ProtocolError,), parse_manifest, data)


def _written_tub(root: Path, files: dict[str, bytes]) -> Path:
    tub = root / corpus().tub_name
    for path, content in files.items():
        (tub / path).parent.mkdir(parents=True, exist_ok=True)
        (tub / path).write_bytes(content)
    tub.mkdir(exist_ok=True)
    return tub


def check_tub(files: dict[str, bytes]) -> None:
    """The strict tub readers (protocol, tubs.py): on the wire (unpack) and on the car's disk."""
    c = corpus()
    check_unpack(sealed(c.episode, tar_bytes(tub_members(c.tub_name, files))))
    with tempfile.TemporaryDirectory(prefix="l2d-fuzz-") as tmp:
        tub = _written_tub(Path(tmp), files)
        _only((ProtocolError,), episode_id_of, tub)
        _only((ProtocolError,), policy_version_of, tub)


def check_records(files: dict[str, bytes]) -> None:
    """The trainer's tub reader (tubs.load_episode): a broken tub is a ValueError, its
    documented error, never a crash of another kind."""
    from ..tasks import get_task
    from ..tubs import load_episode

    with tempfile.TemporaryDirectory(prefix="l2d-fuzz-") as tmp:
        _only((ValueError,), load_episode, _written_tub(Path(tmp), files), get_task("steer"))


def check_weights(msg: bytes) -> None:
    c = corpus()
    _only((ProtocolError,), read_weights_header, msg)
    _only((ProtocolError,), unpack_weights, msg)
    got = _only((ProtocolError,), unpack_weights, msg, expected_agent=AGENT,
                expected_spec=c.spec)
    if got is not None and spec_of(got[1]) != c.spec:
        raise Finding(f"weights accepted against the expected spec with {spec_of(got[1])}")


def _check_json(cls: type[Ack | Status], data: bytes) -> None:
    decoded = _only((ProtocolError,), cls.decode, data)
    if decoded is not None and cls.decode(decoded.encode()) != decoded:
        raise Finding(f"{cls.__name__} does not survive its own round trip: {decoded}")


@dataclass(frozen=True)
class Decoder:
    name: str
    what: str
    strategy: Callable[[Strategies], Any]
    check: Callable[[Any], None]


DECODERS = {d.name: d for d in (
    Decoder("episode_frame", "read_episode_header + unpack_episode, hostile frames",
            lambda s: s.frames(s.c.episode, _EPISODE_FIELDS), check_episode_frame),
    Decoder("episode_tar", "unpack_episode, hostile tars behind a correct sha256",
            Strategies.episode_payloads, check_unpack),
    Decoder("manifest", "tubs.py's manifest.json reader", Strategies.manifests, check_manifest),
    Decoder("tub", "the strict tub readers (unpack, episode_id_of, policy_version_of)",
            Strategies.tub_files, check_tub),
    Decoder("records", "tubs.load_episode (the trainer's tub reader; ValueError allowed)",
            Strategies.tub_files, check_records),
    Decoder("weights", "read_weights_header + unpack_weights, with and without a spec",
            Strategies.weights_messages, check_weights),
    Decoder("ack", "Ack.decode", lambda s: s.small_json(s.c.acks, _ACK_FIELDS),
            functools.partial(_check_json, Ack)),
    Decoder("status", "Status.decode", lambda s: s.small_json(s.c.statuses, _STATUS_FIELDS),
            functools.partial(_check_json, Status)),
)}


# --- running ------------------------------------------------------------------------------------
@dataclass
class Probe:
    """Counts the examples a run tried and keeps the last one that failed: hypothesis replays
    the shrunk example last, so that is the falsifying one."""

    examples: int = 0
    failing: Any = None


def run_decoder(name: str, max_examples: int, derandomize: bool = False,
                probe: Probe | None = None, quiet: bool = False) -> None:
    """One hypothesis run of a decoder's property; raises its (shrunk) failure. ``quiet``:
    hypothesis prints nothing (the bench reports the failure itself, maybe as JSON)."""
    hypothesis = hypothesis_api()
    decoder = DECODERS[name]
    probe = probe if probe is not None else Probe()

    def prop(data: bytes | dict[str, bytes]) -> None:
        probe.examples += 1
        try:
            decoder.check(data)
        except BaseException:
            probe.failing = data
            raise

    settings = hypothesis.settings(max_examples=max_examples, deadline=None, database=None,
                                   derandomize=derandomize, report_multiple_bugs=False,
                                   verbosity=hypothesis.Verbosity.quiet if quiet else
                                   hypothesis.Verbosity.normal,
                                   suppress_health_check=list(hypothesis.HealthCheck))
    strategy = decoder.strategy(Strategies(hypothesis.strategies, corpus()))
    with warnings.catch_warnings():  # a tub's files make a long repr, and that is fine
        warnings.filterwarnings("ignore", "Generating overly large repr")
        settings(hypothesis.given(strategy)(prop))()


def bench_fuzz(minutes: float, out: str | Path | None = None, only: list[str] | None = None
               ) -> dict:
    """Every decoder (or ``only`` these) in turn, CHUNK examples a run, in rounds until
    ``minutes`` are up (each gets one round at least: the last may overrun by seconds); a
    decoder that fails is reported once, its example written to ``out``, and dropped."""
    hypothesis_api()
    names = only or list(DECODERS)
    unknown = sorted(set(names) - set(DECODERS))
    if unknown:
        raise ValueError(f"unknown decoder {unknown[0]!r}: choose from {', '.join(DECODERS)}")
    if not minutes > 0:
        raise ValueError(f"--minutes must be > 0, got {minutes}")
    out = Path(out or f"runs/fuzz-{time.strftime('%Y%m%d-%H%M%S')}")
    stats: dict[str, dict[str, Any]] = {n: {"examples": 0, "failure": None} for n in names}
    t0 = time.monotonic()
    deadline = t0 + minutes * 60
    live = list(names)
    with _quiet_logs():
        while live and time.monotonic() < deadline:
            for name in list(live):
                probe = Probe()
                try:
                    run_decoder(name, CHUNK, probe=probe, quiet=True)
                except Exception as e:  # the finding: any exception, a Finding or the decoder's
                    stats[name]["failure"] = _write_failure(out, name, probe.failing, e)
                    live.remove(name)
                stats[name]["examples"] += probe.examples
    failures = sum(s["failure"] is not None for s in stats.values())
    return {"bench": "fuzz", "minutes": minutes, "wall_s": round(time.monotonic() - t0, 1),
            "examples": sum(s["examples"] for s in stats.values()), "failures": failures,
            "decoders": stats, "out": str(out) if failures else None}


@contextlib.contextmanager
def _quiet_logs() -> Iterator[None]:
    """donkeycar's tub reader logs an ERROR line for each broken record, and the fuzzer feeds
    it broken records by the thousand (a level set on its logger does not hold: every
    import_donkeycar resets it): logging is off up to ERROR for the run."""
    previous = logging.root.manager.disable
    logging.disable(logging.ERROR)
    try:
        yield
    finally:
        logging.disable(previous)


def _write_failure(out: Path, name: str, example: Any, error: BaseException) -> dict:
    """``<out>/<decoder>.json`` (error, traceback, the example in base64) and, for a bytes
    example, ``<out>/<decoder>.bin`` to feed the decoder as is."""
    out.mkdir(parents=True, exist_ok=True)
    if isinstance(example, bytes):
        (out / f"{name}.bin").write_bytes(example)
        encoded: Any = base64.b64encode(example).decode()
    else:  # a tub's files
        encoded = {k: base64.b64encode(v).decode() for k, v in (example or {}).items()}
    summary = {"decoder": name, "error": f"{type(error).__name__}: {error}"[:500],
               "example_file": str(out / f"{name}.json")}
    (out / f"{name}.json").write_text(json.dumps(
        {**summary, "traceback": "".join(traceback.format_exception(error))[-5000:],
         "example_b64": encoded}, indent=2))
    return summary


def describe(result: dict) -> str:
    """The human-readable report of :func:`bench_fuzz`."""
    lines = []
    for name, s in result["decoders"].items():
        verdict = "ok" if s["failure"] is None else f"FAIL {s['failure']['error']}"
        lines.append(f"{name:>14}: {s['examples']:>7} examples  {verdict}")
    lines.append(f"{result['examples']} examples in {result['wall_s']} s, {result['failures']} "
                 "failing decoder(s)" + (f"; examples in {result['out']}" if result["out"] else ""))
    return "\n".join(lines)
