"""The trainer's work, without the network: episodes in, weights out, checkpoints on disk.

Kept apart from the MQTT service (``trainer/service.py``) so that tests and benchmarks can run
it in-process, and so that the one rule that matters is in one place: an episode is either
fully stored, trained on and checkpointed, or it changed nothing.

Data dir layout::

    <data>/episodes/<tub>/        every accepted episode, as the car recorded it
    <data>/checkpoint/            the learner's checkpoint + state.json (replay index, counters)
    <data>/runs/<agent>-<time>/   TensorBoard logs
"""

from __future__ import annotations

import json
import logging
import os
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path

from .. import protocol
from ..agents import make_learner
from ..episodes import load_episode
from ..tasks import Task, get_task

logger = logging.getLogger(__name__)


@dataclass
class Outcome:
    """What handling one episode message produced."""

    ack: protocol.Ack
    weights: bytes | None = None  #: new weights to publish (None: nothing changed)
    episode_return: float | None = None
    steps: int = 0
    train_s: float = 0.0
    metrics: dict = field(default_factory=dict)


class TrainerCore:
    """Owns the learner, the stored episodes and the checkpoint of one training run."""

    def __init__(self, agent: str, data_dir: str | os.PathLike, task: Task | str = "steer",
                 preset: str | None = None, updates: int | None = None, seed: int = 0,
                 limits: protocol.Limits | None = None) -> None:
        self.agent = agent
        self.task = get_task(task) if isinstance(task, str) else task
        self.data_dir = Path(data_dir)
        self.episodes_dir = self.data_dir / "episodes"
        self.checkpoint_dir = self.data_dir / "checkpoint"
        self.episodes_dir.mkdir(parents=True, exist_ok=True)
        self.updates = updates
        self.limits = limits or protocol.Limits()
        self.learner = make_learner(agent, self.task, preset=preset, seed=seed)
        self.index: list[str] = []  #: accepted episode ids, in arrival order (the replay index)
        self.tubs: dict[str, str] = {}  #: episode id -> tub folder name
        self.total_steps = 0
        self.history: list[dict] = []  #: one row per episode trained on in this process
        self._resume()

    # --- state -------------------------------------------------------------------------------
    @property
    def policy_version(self) -> int:
        return self.learner.policy_version

    def _resume(self) -> None:
        state_file = self.checkpoint_dir / "state.json"
        for stale in self.data_dir.glob("checkpoint.*"):  # an interrupted checkpoint write
            shutil.rmtree(stale, ignore_errors=True)
        protocol.remove_stale_incoming(self.episodes_dir)
        state = json.loads(state_file.read_text()) if state_file.exists() else {"tubs": {}}
        known = set(state["tubs"].values())
        for orphan in self.episodes_dir.iterdir():  # stored but never checkpointed (a crash):
            if orphan.name not in known:  # the car did not get its ack and will send it again
                shutil.rmtree(orphan, ignore_errors=True)
        if not state_file.exists():
            return
        if state.get("agent") != self.agent:
            raise ValueError(f"{self.data_dir} holds a run of agent {state.get('agent')!r}, not "
                             f"{self.agent!r}: use another --data-dir")
        self.learner.load(self.checkpoint_dir / "learner")
        for eid in state["index"]:
            tub = self.episodes_dir / state["tubs"][eid]
            self._add(eid, tub)
        logger.info("resumed %s: policy v%d, %d episodes, %d steps", self.agent,
                    self.policy_version, len(self.index), self.total_steps)

    def _add(self, episode_id: str, tub: Path) -> float:
        episode = load_episode(tub, self.task)
        self.learner.add_episode(episode)
        self.index.append(episode_id)
        self.tubs[episode_id] = tub.name
        self.total_steps += len(episode)
        return episode.ret

    def checkpoint(self) -> None:
        """Write the checkpoint beside the old one, then swap: a kill -9 at any moment leaves
        either the old or the new checkpoint, never half of one."""
        tmp = self.data_dir / f"checkpoint.tmp-{os.getpid()}"
        shutil.rmtree(tmp, ignore_errors=True)
        self.learner.save(tmp / "learner")
        state = {"agent": self.agent, "task": self.task.name, "index": self.index,
                 "tubs": self.tubs, "policy_version": self.policy_version,
                 "total_steps": self.total_steps, "saved_at": time.time()}
        (tmp / "state.json").write_text(json.dumps(state))
        old = self.data_dir / f"checkpoint.old-{os.getpid()}"
        if self.checkpoint_dir.exists():
            os.rename(self.checkpoint_dir, old)
        os.rename(tmp, self.checkpoint_dir)
        shutil.rmtree(old, ignore_errors=True)

    # --- messages ----------------------------------------------------------------------------
    def weights_message(self) -> bytes:
        return protocol.pack_weights(self.learner.policy_weights(), agent=self.agent,
                                     policy_version=self.policy_version,
                                     config_hash=self.learner.config_hash())

    def handle_episode(self, message: bytes, car_id: str | None = None) -> Outcome:
        """Verify, store, train, checkpoint; or reject/ignore with a reason, changing nothing.
        ``car_id``: the car of the topic it came on; the header must name the same car."""
        try:
            header = protocol.read_episode_header(message, self.limits, expected_car_id=car_id)
        except protocol.ProtocolError as e:
            logger.warning("episode rejected: %s", e.reason)
            return Outcome(protocol.Ack(episode_id="", status="rejected", reason=e.reason))
        if header.episode_id in self.tubs:
            return Outcome(protocol.Ack(header.episode_id, "duplicate"))
        if header.agent != self.agent:
            reason = f"driven by agent {header.agent!r}, this trainer trains {self.agent!r}"
            logger.warning("episode %s rejected: %s", header.episode_id[:8], reason)
            return Outcome(protocol.Ack(header.episode_id, "rejected", reason))
        try:
            header, tub = protocol.unpack_episode(message, self.episodes_dir, self.limits,
                                                  expected_car_id=car_id)
        except protocol.DuplicateEpisode:
            return Outcome(protocol.Ack(header.episode_id, "duplicate"))
        except protocol.ProtocolError as e:
            logger.warning("episode %s rejected: %s", header.episode_id[:8], e.reason)
            return Outcome(protocol.Ack(header.episode_id, "rejected", e.reason))
        try:
            ret = self._add(header.episode_id, tub)
        except Exception as e:  # an unreadable tub must not stay half-added
            shutil.rmtree(tub, ignore_errors=True)
            logger.warning("episode %s rejected: unreadable tub (%s)", header.episode_id[:8], e)
            return Outcome(protocol.Ack(header.episode_id, "rejected", f"unreadable tub: {e}"))
        t0 = time.perf_counter()
        metrics = self.learner.train(self.updates)
        train_s = time.perf_counter() - t0
        self.checkpoint()
        self.history.append({"episode_id": header.episode_id, "car_id": header.car_id,
                             "return": ret, "steps": header.steps, "train_s": train_s,
                             "drove_with": header.policy_version,
                             "policy_version": self.policy_version})
        return Outcome(protocol.Ack(header.episode_id, "stored"), weights=self.weights_message(),
                       episode_return=ret, steps=header.steps, train_s=train_s, metrics=metrics)
