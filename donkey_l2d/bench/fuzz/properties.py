"""The properties every decoder must hold: it raises only its documented error (the
protocol's own :class:`~donkey_l2d.protocol.framing.ProtocolError`; ``ValueError`` for the
trainer's tub reader), a rejected episode leaves nothing on disk and an accepted one nothing
beside its folder; and :data:`DECODERS`, each decoder with its strategy and its property.
"""

from __future__ import annotations

import functools
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from ...protocol.episode_archive import read_episode_header, unpack_episode
from ...protocol.framing import ProtocolError
from ...protocol.messages import Ack, Status
from ...protocol.weights import read_weights_header, unpack_weights
from ...tensor_spec import spec_of
from ...tubs import episode_id_of, parse_manifest, policy_version_of
from .frames import sealed, tar_bytes, tub_members
from .strategies import Strategies
from .valid import AGENT, corpus

#: the header fields the strategies edit, per message (the table below hands them in)
_EPISODE_FIELDS = ("protocol", "kind", "car_id", "episode_id", "agent", "policy_version",
                   "steps", "sha256", "payload_bytes")
_ACK_FIELDS = ("protocol", "kind", "episode_id", "status", "reason")
_STATUS_FIELDS = ("protocol", "kind", "role", "state", "car_id", "policy_version", "detail")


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
    from ...tasks import get_task
    from ...tubs import load_episode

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
