"""Episode tubs -> arrays for learners (trainer side), through donkeycar's own Tub reader."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from PIL import Image

from . import channels as ch
from ._donkeycar import close_tub, import_donkeycar
from .agents.base import Episode
from .episode_checks import BadEpisode, check_episode, frame_path
from .tasks import Task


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


def load_episode(tub_dir: str | os.PathLike, task: Task, agent: str | None = None) -> Episode:
    """Read a finished episode tub (see parts/recorder.py for its schema); raises
    :class:`~donkey_l2d.episode_checks.BadEpisode` for one a learner must not see. ``agent``:
    the agent the tub must have been driven by (its manifest's ``model``)."""
    tub_dir = Path(tub_dir)
    records, meta = read_tub(tub_dir)
    check_episode(tub_dir, records, meta, task, agent)
    images = np.stack([read_image(tub_dir, r) for r in records])

    def col(key, dtype):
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
