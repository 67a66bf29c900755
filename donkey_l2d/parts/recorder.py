"""One donkeycar Tub per episode, published atomically.

Readers (the uploader, the trainer, ``donkey tubclean``) must only ever see whole episodes: a
half-written tub from a crash would poison a replay buffer. The tub is written under
``<data>/.partial-<id>`` and renamed to ``<data>/episode-<time>-<id>`` once its last record is
in; ``os.rename`` within one folder is atomic on POSIX. Leftover partial folders are deleted
at start-up.
"""

from __future__ import annotations

import logging
import math
import os
import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .. import channels as ch
from .._donkeycar import close_tub, import_donkeycar

logger = logging.getLogger(__name__)

#: Tub schema: (record key, donkeycar type). Record t holds observation t, the action taken
#: on it, and the reward/terminal/truncated that action earned (see parts/episode.py). The
#: speed is the one the policy saw: a lost reading (NaN, see parts/odometry.py) is 0.0, as the
#: pilot part feeds it (and donkeycar's catalog cannot hold a NaN). ``user/*`` are donkeycar's
#: own keys, so its tools read an episode like any tub: the command that reached the motors
#: (after the safety gate) and mode "local" (the pilot drove); ``pilot/*`` are the policy's
#: action (and the PD controller's throttle), which the trainer learns from.
TUB_SCHEMA: list[tuple[str, str]] = [
    (ch.CAM_IMAGE, "image_array"),
    (ch.USER_ANGLE, "float"),
    (ch.USER_THROTTLE, "float"),
    (ch.USER_MODE, "str"),
    (ch.SPEED, "float"),
    (ch.POSE_X, "float"),
    (ch.POSE_Y, "float"),
    (ch.YAW, "float"),
    (ch.PILOT_ANGLE, "float"),
    (ch.PILOT_SPEED, "float"),
    (ch.PILOT_THROTTLE, "float"),
    (ch.REWARD, "float"),
    (ch.TERMINAL, "boolean"),
    (ch.TRUNCATED, "boolean"),
    (ch.EPISODE_STEP, "int"),
    (ch.POLICY_VERSION, "int"),
    (ch.OBS_TIME_MS, "int"),
]
#: the recorder's part inputs: the manager's outputs, then the step's data
RECORDER_INPUTS = [ch.EPISODE_STATE, ch.EPISODE_STEP, ch.REWARD, ch.TERMINAL, ch.TRUNCATED,
                   ch.EPISODE_ID, ch.CAM_IMAGE, ch.SPEED, ch.POSE_X, ch.POSE_Y, ch.YAW,
                   ch.PILOT_ANGLE, ch.PILOT_SPEED, ch.PILOT_THROTTLE, ch.POLICY_VERSION,
                   ch.ANGLE, ch.THROTTLE]
PARTIAL_PREFIX = ".partial-"


def _or(value: float | None, default: float | None) -> float | None:
    return default if value is None else float(value)


def _seen_speed(speed: float | None) -> float:
    return speed if speed is not None and math.isfinite(speed) else 0.0


class EpisodeRecorder:
    """Part: ``run(*RECORDER_INPUTS)``; finished tubs go to ``finished`` and ``on_episode``.

    ``metadata``: extra ``key: value`` strings stored in each tub's manifest (car id, task,
    track, agent). ``on_episode(path)`` is called with every finished tub.
    :meth:`episode_ended` (the episode manager's ``on_end``) adds the manifest's ``end_reason``
    (``parts/episode.py`` ``EndReason``: a truncation is a time limit, lost odometry or a car
    that stopped moving; the last record's flags cannot tell them apart). Tubs without it
    (older ones, or a recorder not told) read the same; readers use ``metadata.get``.
    """

    def __init__(self, data_dir: str | os.PathLike, metadata: dict[str, str] | None = None,
                 on_episode: Callable[[Path], object] | None = None) -> None:
        import_donkeycar()
        from donkeycar.parts.tub_v2 import Tub

        self._Tub = Tub
        self.data_dir = Path(data_dir)
        self.data_dir.mkdir(parents=True, exist_ok=True)
        self.metadata = dict(metadata or {})
        self.on_episode = on_episode
        self.tub: Any | None = None  # a donkeycar Tub (untyped) while an episode is open
        self._partial: Path | None = None
        self._pending: dict | None = None
        self._records = 0
        self._end_reason: str | None = None
        self._failure: str | None = None  #: the pilot's line, for an episode it ended
        self.finished: list[Path] = []
        for stale in self.data_dir.glob(PARTIAL_PREFIX + "*"):
            logger.warning("removing partial episode %s left by an earlier run", stale.name)
            shutil.rmtree(stale, ignore_errors=True)

    def run(self, state: str | None, step: int | None, reward: float | None,
            terminal: bool | None, truncated: bool | None, episode_id: str,
            image: np.ndarray | None, speed: float | None, x: float | None, y: float | None,
            yaw: float | None, angle: float | None, speed_setpoint: float | None,
            throttle: float | None, policy_version: int | None,
            actuated_angle: float | None = None,
            actuated_throttle: float | None = None) -> None:
        """``actuated_*``: what the safety gate passed to the motors (None: the pilot's)."""
        if self._pending is not None and reward is not None:
            self._write(self._pending, reward, bool(terminal), bool(truncated))
        if terminal or truncated:
            self._finish(episode_id)
            return
        if step is not None and step >= 0 and image is not None:
            if self.tub is None:
                self._open(episode_id)
            self._pending = {
                ch.CAM_IMAGE: image, ch.SPEED: _seen_speed(speed), ch.POSE_X: x, ch.POSE_Y: y,
                ch.YAW: yaw,
                ch.USER_ANGLE: _or(actuated_angle, angle),
                ch.USER_THROTTLE: _or(actuated_throttle, throttle), ch.USER_MODE: ch.MODE_LOCAL,
                ch.PILOT_ANGLE: angle, ch.PILOT_SPEED: speed_setpoint, ch.PILOT_THROTTLE: throttle,
                ch.EPISODE_STEP: step, ch.POLICY_VERSION: int(policy_version or 0),
                ch.OBS_TIME_MS: int(time.time() * 1000),
            }

    def _open(self, episode_id: str) -> None:
        self._partial = self.data_dir / f"{PARTIAL_PREFIX}{episode_id}"
        meta = [f"{k}:{v}" for k, v in {**self.metadata, "episode_id": episode_id}.items()]
        keys, types = zip(*TUB_SCHEMA)
        self.tub = self._Tub(str(self._partial), inputs=list(keys), types=list(types),
                             metadata=meta, max_catalog_len=2000)
        self._records = 0

    def episode_ended(self, summary: dict) -> None:
        """The manager's ``on_end``: it runs before this part in the loop that ends the
        episode, so the reason is at hand when the tub closes."""
        self._end_reason = summary.get("end_reason")
        self._failure = summary.get("policy_failure")

    def _write(self, pending: dict, reward: float, terminal: bool, truncated: bool) -> None:
        assert self.tub is not None, "a pending record implies an open tub (run() opens it)"
        record = dict(pending, **{ch.REWARD: float(reward), ch.TERMINAL: terminal,
                                  ch.TRUNCATED: truncated})
        self.tub.write_record(record)
        self._records += 1
        self._pending = None

    def _finish(self, episode_id: str) -> None:
        self._pending = None
        reason, self._end_reason = self._end_reason, None
        if self.tub is None:
            return
        if reason is not None:  # donkeycar writes the manifest metadata when the tub closes
            self.tub.manifest.metadata["end_reason"] = reason
        if self._failure is not None:  # the trainer hears why the car dropped its weights
            self.tub.manifest.metadata["policy_failure"], self._failure = self._failure, None
        partial = self._close()
        final = self.data_dir / f"episode-{time.strftime('%Y%m%d-%H%M%S')}-{episode_id[:12]}"
        os.rename(partial, final)
        self.finished.append(final)
        logger.info("episode tub %s: %d records", final.name, self._records)
        if self.on_episode is not None:
            self.on_episode(final)

    def shutdown(self) -> None:
        """An unfinished episode is not an episode: drop it rather than publish half of it."""
        if self.tub is not None:
            shutil.rmtree(self._close(), ignore_errors=True)
            logger.info("dropped the unfinished episode at shutdown")

    def _close(self) -> Path:
        """Close the open tub; the partial folder it was written to."""
        assert self.tub is not None and self._partial is not None, "_open() sets both"
        close_tub(self.tub)
        self.tub = None
        return self._partial
