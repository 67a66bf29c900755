"""Reading donkeycar tubs (manifest.json, catalogs, records, frames), for both sides.

Two readers, for two kinds of tub: the manifest and catalog parsers here are strict and
raise :class:`~donkey_l2d.protocol.framing.ProtocolError`, because they also judge tubs that
came from the network (:mod:`~donkey_l2d.protocol.episode_archive`) and the car's own tubs
before it sends them; :func:`read_tub` and what builds on it go through donkeycar's own Tub
reader and raise :class:`~donkey_l2d.episode_checks.BadEpisode`, for tubs the strict checks
passed or that a person recorded; :func:`require_tub` and :func:`find_tubs` judge the paths a
person names and raise ValueError. The writer is ``parts/recorder.py``.
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np
from PIL import Image

from . import channels as ch
from ._donkeycar import close_tub, import_donkeycar
from .agents.base import Episode
from .episode_checks import BadEpisode, check_episode, frame_path
from .episode_state import POLICY_FAILED
from .protocol.framing import HEX32, ProtocolError, check_depth, check_int, show
from .tasks import Task

#: one component of a path inside a tub: no hidden files, no "." or "..", no separators
PATH_PART = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,127}")
#: the files of a tub that donkeycar's Tub reader parses as JSON (manifest.json, the catalogs,
#: their .catalog_manifest)
_JSON_SUFFIXES = (".json", ".catalog", ".catalog_manifest")


# --- strict: the manifest and the catalogs ----------------------------------------------------
def parse_manifest(data: bytes | None) -> tuple[str, dict, list, int]:
    """(episode_id, metadata, catalog paths, record index) of a donkeycar tub's manifest.json,
    whose lines are: inputs, types, metadata, manifest metadata, catalog metadata."""
    if data is None:
        raise ProtocolError("the tub has no manifest.json")
    check_depth(data, "the tub's manifest.json")
    try:
        lines = [json.loads(line) for line in data.decode().splitlines() if line.strip()]
        metadata, catalogs = lines[2], lines[4]
        paths, index = catalogs["paths"], catalogs["current_index"]
    except (ValueError, IndexError, KeyError, TypeError):
        raise ProtocolError("the tub's manifest.json is malformed") from None
    if not isinstance(metadata, dict) or not isinstance(paths, list) or type(index) is not int:
        raise ProtocolError("the tub's manifest.json is malformed")
    episode_id = metadata.get("episode_id")
    if not isinstance(episode_id, str) or not HEX32.fullmatch(episode_id):
        raise ProtocolError("the tub's manifest has no valid episode_id")
    return episode_id, metadata, paths, index


def read_manifest(tub_dir: Path) -> tuple[str, dict, list, int]:
    """:func:`parse_manifest` of the tub folder ``tub_dir``."""
    try:
        return parse_manifest((tub_dir / "manifest.json").read_bytes())
    except OSError as e:
        raise ProtocolError(f"cannot read the tub manifest in {tub_dir}: {e.strerror}") from None


def episode_id_of(tub_dir: str | os.PathLike) -> str:
    """The episode id in a local tub's manifest (car side: key of the upload queue)."""
    return read_manifest(Path(tub_dir))[0]


def model_of(tub_dir: str | os.PathLike) -> str | None:
    """The model (agent) a local tub's manifest says drove it (parts/recorder.py metadata;
    None: it says none): the car sends a trainer only its own agent's episodes."""
    model = read_manifest(Path(tub_dir))[1].get("model")
    return model if model is None else str(model)


def policy_version_of(tub_dir: str | os.PathLike) -> int:
    """The policy version of a local tub's first record: the policy that drove it."""
    tub_dir = Path(tub_dir)
    _, _, paths, _ = read_manifest(tub_dir)
    try:
        with open(tub_dir / str(paths[0]), "rb") as f:
            line = f.readline()
        check_depth(line, "the first record")  # a ProtocolError: a ValueError, caught below
        version = json.loads(line)[ch.POLICY_VERSION]
    except (OSError, ValueError, IndexError, KeyError, TypeError):
        raise ProtocolError(f"no policy version in the first record of {tub_dir}") from None
    check_int(ch.POLICY_VERSION, version, 0)
    return version


def tub_facts(name: str, files: Mapping[str, bytes]) -> tuple[str, int, str | None]:
    """(episode_id, records, car_id or None) of the tub folder ``name`` in memory: ``files``
    maps ``<name>/<relative path>`` to its bytes."""
    for path, data in files.items():  # before donkeycar's reader parses them (trainer)
        if path.endswith(_JSON_SUFFIXES):
            check_depth(data, f"tub file {show(path)}")
    episode_id, metadata, paths, index = parse_manifest(files.get(f"{name}/manifest.json"))
    records = 0
    for path in paths:
        ok = isinstance(path, str) and PATH_PART.fullmatch(path)
        catalog = files.get(f"{name}/{path}") if ok else None
        if catalog is None:
            raise ProtocolError(f"the tub's manifest names a missing catalog {show(path)}")
        records += sum(1 for line in catalog.split(b"\n") if line.strip())
    if records != index:
        raise ProtocolError(f"the tub's catalogs hold {records} records, its manifest {index}")
    if records < 1:
        raise ProtocolError("the tub holds no records")
    car = metadata.get("car_id")
    return episode_id, records, car if car is None else str(car)


# --- a person's paths: which folders are tubs -------------------------------------------------
def is_tub(path: Path) -> bool:
    return (path / "manifest.json").is_file()


def require_tub(path: str | os.PathLike, label: str | None = None) -> None:
    """A ValueError naming ``path`` (or ``label``, e.g. the option that gave it) unless it is
    a tub: one line for a person, before donkeycar's reader fails on it with a traceback."""
    if not is_tub(Path(path)):
        raise ValueError(f"{label or os.fspath(path)} is not a donkeycar tub (no manifest.json)")


def find_tubs(paths: Sequence[str | os.PathLike]) -> list[Path]:
    """Each path is a tub, or a folder of tubs (a car's ``data``); hidden folders (partial
    episodes) are skipped. A path that is neither is a ValueError naming it."""
    if not paths:
        raise ValueError("no tubs given: name tub folders or a car's data folder, e.g. "
                         "donkey-l2d train-imitation ~/mycar/data")
    found: list[Path] = []
    for path in (Path(p).expanduser() for p in paths):
        found.extend([path] if is_tub(path) else _tubs_in(path))
    return list(dict.fromkeys(p.resolve() for p in found))


def _tubs_in(folder: Path) -> list[Path]:
    if not folder.exists():
        raise ValueError(f"{folder} does not exist")
    tubs = sorted(c for c in folder.iterdir() if not c.name.startswith(".") and is_tub(c)) \
        if folder.is_dir() else []
    if not tubs:
        raise ValueError(f"{folder} is not a donkeycar tub (no manifest.json) and holds no tubs")
    return tubs


# --- through donkeycar's reader: records and frames -------------------------------------------
def read_tub(tub_dir: str | os.PathLike) -> tuple[list[dict], dict]:
    """(records, manifest metadata) of any donkeycar tub; images stay file names (see
    :func:`read_image`)."""
    import_donkeycar()
    from donkeycar.parts.tub_v2 import Tub

    try:
        tub = Tub(str(tub_dir), read_only=True)
    except Exception as e:  # donkeycar's reader: TypeError, KeyError, OSError, ... on bad files
        raise BadEpisode(f"unreadable tub: {type(e).__name__}: {e}") from e
    try:
        return list(tub), dict(tub.manifest.metadata)
    except Exception as e:
        raise BadEpisode(f"unreadable tub: {type(e).__name__}: {e}") from e
    finally:
        close_tub(tub)


def read_image(tub_dir: str | os.PathLike, record: dict) -> np.ndarray:
    """The record's camera frame as an HxWx3 uint8 RGB array. Only a regular file of the
    tub's own ``images/`` is read (:func:`~donkey_l2d.episode_checks.frame_path`): a tub may
    come from the network, and its records name the files."""
    path = frame_path(tub_dir, record.get(ch.CAM_IMAGE))
    try:
        with Image.open(path) as image:
            return np.asarray(image.convert("RGB"))
    except (OSError, ValueError, SyntaxError) as e:  # PIL's errors for a broken file
        raise BadEpisode(f"image {path.name} cannot be decoded: {e}") from e


def _policy_steps(records: list[dict], meta: dict) -> list[dict]:
    """The records of the policy's own actions: an episode whose policy failed ends with the
    failure's step, the car stopped by the pilot (set-point 0, outside a fixed-speed task's
    range), so that step goes and the one before it ends the episode, truncated."""
    if meta.get("end_reason") != POLICY_FAILED or not records:
        return records
    if len(records) == 1:
        raise BadEpisode(f"the policy failed on its first step ({meta.get('policy_failure')}): "
                         "no step of it to learn from")
    return [*records[:-2], {**records[-2], ch.TERMINAL: False, ch.TRUNCATED: True}]


def load_episode(tub_dir: str | os.PathLike, task: Task, agent: str | None = None) -> Episode:
    """Read a finished episode tub (see parts/recorder.py for its schema) into a learner's
    arrays; raises :class:`~donkey_l2d.episode_checks.BadEpisode` for one a learner must not
    see. ``agent``: the agent the tub must have been driven by (its manifest's ``model``)."""
    tub_dir = Path(tub_dir)
    records, meta = read_tub(tub_dir)
    records = _policy_steps(records, meta)
    check_episode(tub_dir, records, meta, task, agent)
    images = np.stack([read_image(tub_dir, r) for r in records])

    def col(key: str, dtype: type) -> np.ndarray:
        return np.array([r[key] for r in records], dtype=dtype)

    actions = np.stack([col(ch.PILOT_ANGLE, np.float32),
                        np.array([task.speed_action(r[ch.PILOT_SPEED]) for r in records],
                                 np.float32)], axis=1)
    return Episode(episode_id=meta.get("episode_id", tub_dir.name), images=images,
                   speeds=col(ch.SPEED, np.float32), actions=actions,
                   rewards=col(ch.REWARD, np.float32), terminal=col(ch.TERMINAL, bool),
                   truncated=col(ch.TRUNCATED, bool),
                   policy_version=int(records[0].get(ch.POLICY_VERSION, 0)),
                   car_id=meta.get("car_id", ""))
