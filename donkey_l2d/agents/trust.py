"""Weights earn trust by driving: what a car keeps apart, and what it never loads again.

Weights that pass every wire check and the canary can still fail on the car's own frames
(finite +-3e38 weights overflow to NaN only on some inputs). The pilot drives new weights on
probation; the ones that fail on a live frame are dropped and written here, by run id,
version and the sha256 of the message, so neither the broker's retained copy nor a restart
nor ``--model FILE`` brings them back. Car side: no training imports.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..protocol.weights import WeightsHeader

logger = logging.getLogger(__name__)

DROPPED_FILE = "dropped-weights.json"  #: in the car's models folder
MAX_DROPPED = 1000  #: the oldest are forgotten beyond this (a hostile trainer could flood it)


def sha256_of(message: bytes) -> str:
    return hashlib.sha256(message).hexdigest()


@dataclass(frozen=True)
class WeightsId:
    """Which weights: the trainer run, its version, and the message's sha256 ("" unknown)."""

    run_id: str
    version: int
    sha256: str = ""

    @classmethod
    def of(cls, header: WeightsHeader, message: bytes | None = None) -> WeightsId:
        """The weights a message brought (``message`` None: known by run and version only)."""
        return cls(header.run_id, header.policy_version,
                   sha256_of(message) if message is not None else "")

    def __str__(self) -> str:
        return f"v{self.version}" + (f" of run {self.run_id}" if self.run_id else "")

    @property
    def key(self) -> tuple[str, int]:
        """(run id, version): which weights these are whichever message brought them, so
        weights known by their message (sha256 set) and the same ones known only by the
        policy driving them compare equal."""
        return self.run_id, self.version


def is_newer(candidate: WeightsId, held: WeightsId | None) -> bool:
    """Whether ``candidate`` supersedes ``held`` (None: the car holds none yet): the car's
    one ordering of weights, so the link and whatever else asks cannot drift apart.

    Versions count within a trainer run only: a trainer restarted on a new data dir counts
    from v0 again, so another run's weights are newer whatever their version, and one message
    with a huge version pins the car only until weights of another run come. The sha256 has
    no part in it: the same run and version sent again (a retained message at every connect)
    is no news.
    """
    return held is None or candidate.run_id != held.run_id or candidate.version > held.version


@dataclass(frozen=True)
class Dropped:
    run_id: str
    version: int
    sha256: str
    reason: str
    at: str  #: local time, as a person reads it


class DroppedWeights:
    """The weights this car dropped, in ``path`` (None: memory only, e.g. a test)."""

    def __init__(self, path: str | os.PathLike | None) -> None:
        self.path = Path(path) if path is not None else None
        self.entries: list[Dropped] = self._read()

    def _read(self) -> list[Dropped]:
        if self.path is None or not self.path.exists():
            return []
        try:
            rows = json.loads(self.path.read_text())
            return [Dropped(str(r["run_id"]), int(r["version"]), str(r["sha256"]),
                            str(r["reason"]), str(r["at"])) for r in rows]
        except (OSError, ValueError, KeyError, TypeError) as e:
            # refusing to start would brick the car the other way: say so, keep the file
            logger.error("cannot read %s (%s): no weights are refused as dropped until it is "
                         "fixed or removed", self.path, e)
            return []

    def why(self, wid: WeightsId) -> Dropped | None:
        """The record that drops ``wid`` (its sha256, or its run and version), or None."""
        for d in self.entries:
            if (wid.sha256 and d.sha256 == wid.sha256) or (
                    d.run_id == wid.run_id and d.version == wid.version and d.run_id):
                return d
        return None

    def add(self, wid: WeightsId, reason: str) -> Dropped:
        d = Dropped(wid.run_id, wid.version, wid.sha256, reason,
                    time.strftime("%Y-%m-%d %H:%M:%S"))
        self.entries = [*self.entries, d][-MAX_DROPPED:]
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            tmp = self.path.with_suffix(".tmp")
            tmp.write_text(json.dumps([asdict(e) for e in self.entries], indent=1))
            tmp.replace(self.path)
        return d


def dropped_line(d: Dropped) -> str:
    """One line saying which weights were dropped, when and why."""
    what = f"v{d.version}" + (f" of run {d.run_id}" if d.run_id else "")
    return f"weights {what} were dropped at {d.at}: {d.reason}"
