"""Episode messages (car -> trainer): a finished tub folder as an uncompressed tar (JPEGs do
not compress) behind a header that names the car, the episode and its step count.

Unpacking checks everything in memory first (frame, sha256, every tar member, the tub's own
manifest and catalogs, :mod:`donkey_l2d.tubs`) and only then writes, into a hidden folder it
renames into place: a bad message leaves nothing on disk.
"""

from __future__ import annotations

import hashlib
import io
import os
import shutil
import tarfile
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

from ..tubs import PATH_PART, read_manifest, tub_facts
from .framing import (
    DEFAULT_LIMITS,
    EPISODE_KIND,
    EPISODE_MAGIC,
    HEX32,
    HEX64,
    PROTOCOL_VERSION,
    Limits,
    ProtocolError,
    check_int,
    check_str,
    check_version_kind,
    frame,
    read_frame,
    show,
)
from .topics import AGENT, CAR_ID

#: prefix of the temporary folder an incoming episode is extracted into, inside ``dest_root``;
#: hidden, so tub readers skip it; :func:`remove_stale_incoming` deletes leftovers of a crash
INCOMING_PREFIX = ".incoming-"
#: path components of one tar member, the tub folder's name included
_MAX_DEPTH = 8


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
        check_version_kind({"protocol": self.protocol, "kind": self.kind}, EPISODE_KIND)
        check_str("car_id", self.car_id, CAR_ID)
        check_str("episode_id", self.episode_id, HEX32)
        check_str("agent", self.agent, AGENT)
        check_int("policy_version", self.policy_version, 0)
        check_int("steps", self.steps, 1)
        check_str("sha256", self.sha256, HEX64)
        check_int("payload_bytes", self.payload_bytes, 0)


class DuplicateEpisode(ProtocolError):
    """The episode is valid but already stored at ``path``: ack it as "duplicate"."""

    def __init__(self, header: EpisodeHeader, path: Path) -> None:
        super().__init__("duplicate")
        self.header = header
        self.path = path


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
    check_str("car_id", car_id, CAR_ID)  # the arguments first: a typo costs no tub read
    check_str("agent", agent, AGENT)
    check_int("policy_version", policy_version, 0)
    tub = _read_folder(Path(tub_dir), limits)
    episode_id, steps, car = tub_facts(tub.name, tub.files)
    if car is not None and car != car_id:
        raise ProtocolError(f"the tub was recorded by car {show(car)}, not {car_id!r}")
    payload = _tar(tub)
    header = EpisodeHeader(car_id=car_id, episode_id=episode_id, agent=agent,
                           policy_version=policy_version, steps=steps,
                           sha256=hashlib.sha256(payload).hexdigest(),
                           payload_bytes=len(payload))
    msg = frame(EPISODE_MAGIC, header, payload, limits)
    if len(msg) > limits.max_episode_bytes:
        raise ProtocolError(f"message too large ({len(msg)} > {limits.max_episode_bytes} bytes)")
    return msg


def _read_header(msg: bytes, limits: Limits,
                 expected_car_id: str | None) -> tuple[EpisodeHeader, memoryview]:
    header, payload = read_frame(msg, EpisodeHeader, EPISODE_MAGIC, limits.max_episode_bytes,
                                 limits)
    if expected_car_id is not None and header.car_id != expected_car_id:
        raise ProtocolError(f"car id {header.car_id!r} != {expected_car_id!r} of the topic")
    return header, payload


def read_episode_header(msg: bytes, limits: Limits = DEFAULT_LIMITS,
                        expected_car_id: str | None = None) -> EpisodeHeader:
    """The checked header, without hashing or extracting the payload (to dedupe cheaply).
    ``expected_car_id``: the car id of the topic it came on, which the header must repeat."""
    return _read_header(msg, limits, expected_car_id)[0]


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
    header, payload = _read_header(msg, limits, expected_car_id)
    if hashlib.sha256(payload).hexdigest() != header.sha256:
        raise ProtocolError("sha256 mismatch: the payload is corrupt")
    tub = _untar(payload, limits)
    episode_id, steps, car = tub_facts(tub.name, tub.files)
    if episode_id != header.episode_id:
        raise ProtocolError(f"tub episode_id {episode_id} != header {header.episode_id}")
    if steps != header.steps:
        raise ProtocolError(f"tub has {steps} records, header says {header.steps} steps")
    if car is not None and car != header.car_id:
        raise ProtocolError(f"tub car_id {show(car)} != header {header.car_id!r}")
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
        raise ProtocolError(f"absolute path in the tar: {show(name)}")
    parts = name.split("/")
    if ".." in parts:
        raise ProtocolError(f"path leaves the tub folder: {show(name)}")
    if len(parts) > _MAX_DEPTH or not all(PATH_PART.fullmatch(p) for p in parts):
        raise ProtocolError(f"disallowed path in the tar: {show(name)}")
    return parts


def _read_folder(tub_dir: Path, limits: Limits) -> _Tub:
    """A local tub folder in memory, with the checks a receiver's :func:`_untar` makes."""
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
                    raise ProtocolError(f"file too large: {show(path)}")
                files[path] = Path(entry.path).read_bytes()
            else:
                raise ProtocolError(f"not a regular file or folder: {show(path)}")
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
    name: str | None = None
    dirs: dict[str, None] = {}  # an ordered set: tar order
    files: dict[str, bytes] = {}
    for member, parts, data in _tar_members(payload, limits):
        name = name or parts[0]
        if parts[0] != name or (len(parts) == 1 and data is not None):
            raise ProtocolError(f"tar member outside the tub folder: {show(member.name)}")
        if member.name in files or member.name in dirs:
            raise ProtocolError(f"duplicate tar member {show(member.name)}")
        if data is None:
            dirs[member.name] = None
        else:
            files[member.name] = data
    if name is None:
        raise ProtocolError("the tar is empty")
    for path in [*dirs, *files]:  # "a/b" as a file and "a/b/c" would collide on disk
        parent = path.rsplit("/", 1)[0]
        while "/" in parent:
            if parent in files:
                raise ProtocolError(f"tar member under a file: {show(path)}")
            parent = parent.rsplit("/", 1)[0]
    return _Tub(name, tuple(dirs), files)


def _tar_members(payload: bytes | memoryview, limits: Limits
                 ) -> Iterator[tuple[tarfile.TarInfo, list[str], bytes | None]]:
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
                file = tar.extractfile(member)
                assert file is not None, "_check_member passed only regular files and folders"
                data = file.read()
                if len(data) != member.size:
                    raise ProtocolError(f"truncated tar member {show(member.name)}")
                yield member, parts, data
    except ProtocolError:
        raise
    # UnicodeError is a ValueError; OverflowError: a GNU long-name member claiming 2**63 bytes
    except (tarfile.TarError, EOFError, OSError, ValueError, OverflowError):
        raise ProtocolError("payload is not a valid tar") from None


def _check_member(member: tarfile.TarInfo, limits: Limits) -> list[str]:
    if member.issym():
        raise ProtocolError(f"symlink in the tar: {show(member.name)}")
    if member.islnk():
        raise ProtocolError(f"hard link in the tar: {show(member.name)}")
    if member.type not in (tarfile.REGTYPE, tarfile.AREGTYPE, tarfile.DIRTYPE):
        raise ProtocolError(f"not a regular file or folder in the tar: {show(member.name)}")
    parts = _check_path(member.name)
    if member.size > limits.max_file_bytes:
        raise ProtocolError(f"tar member too large: {show(member.name)} ({member.size} > "
                            f"{limits.max_file_bytes} bytes)")
    return parts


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
        stored = read_manifest(dest)[0]
    except (OSError, ProtocolError):
        stored = None
    if stored == header.episode_id:
        return DuplicateEpisode(header, dest)
    return ProtocolError(f"tub folder {dest.name} already holds another episode")
