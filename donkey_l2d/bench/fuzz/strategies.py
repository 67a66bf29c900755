"""The hypothesis strategies of every decoder, built from the valid messages of the corpus.

Random bytes stop at the magic and test nothing else, so most inputs are structure-aware
mutations of VALID messages: JSON fields set to values of random types (deep nesting and
over-long integers included), tar members renamed out of the tub, linked, oversized or
duplicated behind a correct sha256, tub files mangled, safetensors headers rewritten.

Hypothesis is imported for its types only: the runner hands the strategies module in.
"""

from __future__ import annotations

import functools
import json
import struct
import tarfile
from types import ModuleType
from typing import TYPE_CHECKING, Any

from ...protocol.episode_archive import INCOMING_PREFIX
from ...protocol.framing import MiB
from ...tensor_spec import DTYPES
from .frames import Member, TarFormat, join_frame, sealed, split_frame, tar_bytes, tub_members
from .valid import Corpus

if TYPE_CHECKING:
    from hypothesis.strategies import SearchStrategy

_DELETE = "<delete>"  #: a field edit that removes the field
_NASTY = "__l2d_fuzz_nasty__"  #: placeholder replaced by raw nasty JSON after json.dumps
_BYTE_OPS = ("flip", "set", "insert", "delete", "truncate")
_WEIGHTS_FIELDS = ("protocol", "kind", "agent", "policy_version", "config_hash", "tensors",
                   "sha256", "payload_bytes", "run_id")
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
