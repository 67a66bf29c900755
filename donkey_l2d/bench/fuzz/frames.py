"""Frames and tars built by hand: split a message into prefix, header and payload, join one
whose length field lies, reseal a header over a new payload, and write tars ``tarfile`` would
refuse (sizes that lie, names out of the tub, links)."""

from __future__ import annotations

import hashlib
import json
import struct
import tarfile
from dataclasses import dataclass, field
from typing import Literal

_FRAME_PREFIX = struct.Struct(">4sI")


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
