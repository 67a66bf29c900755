"""The trainer's work, without the network: episodes in, weights out, checkpoints on disk.

Kept apart from the MQTT service (``trainer/service.py``) so that tests and benchmarks can run
it in-process, and so that the one rule that matters is in one place: an episode is either
fully stored, trained on and checkpointed, or it changed nothing.

Two schedules. Alternating (the default, the paper's): each episode is trained on as it
arrives, its updates in one burst, then checkpointed, acked and published; the car waits.
Continuous (``continuous=True``, for cars with ``TRAIN_WHILE_DRIVING``): an episode goes into
the replay as it arrives and adds its share of the same schedule to the updates owed; the
trainer works the debt off in chunks of at most ``PUBLISH_EVERY_S`` seconds, publishing weights
after each (a steady cadence: the car takes the newest at its next episode start), and
checkpoints and acks an episode once its share is trained. With nothing owed it may train
ahead, up to ``train_ahead`` of the schedule's total: the updates per driving step never fall
below the alternating schedule's once the debt is paid, and never exceed it by more than that.

Data dir layout::

    <data>/episodes/<tub>/        every accepted episode, as the car recorded it
    <data>/quarantine/<tub>/      kept out of training, with quarantine-reason.txt: its training
                                  made NaN/inf, or it fails the content checks on resume
    <data>/checkpoint/            the learner's checkpoint + state.json (replay index, counters)
    <data>/runs/<agent>-<time>/   TensorBoard logs
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..agents import Learner, make_learner
from ..agents.canary import WeightsCanaryError
from ..episode_checks import BadEpisode
from ..protocol.episode_archive import (
    DuplicateEpisode,
    EpisodeHeader,
    read_episode_header,
    remove_stale_incoming,
    unpack_episode,
)
from ..protocol.framing import Limits, ProtocolError
from ..protocol.messages import Ack
from ..protocol.weights import pack_weights
from ..tasks import Task, get_task
from ..torch_threads import trainer_threads, use_trainer_threads
from ..tubs import load_episode, read_manifest

logger = logging.getLogger(__name__)

#: frames of the newest stored episode the weights canary drives new weights on
CANARY_FRAMES = 8


@dataclass
class TrainProgress:
    """The update burst under way: what the demo, the trainer's bar and the car show instead
    of a silent minute."""

    done: int = 0
    due: int = 0
    started: float = field(default_factory=time.monotonic)

    @property
    def elapsed_s(self) -> float:
        return time.monotonic() - self.started

    @property
    def seconds_left(self) -> float | None:
        """From the pace so far (None before the first update is done)."""
        if self.done == 0:
            return None
        return max(0.0, (self.due - self.done) * self.elapsed_s / self.done)

    def describe(self) -> str:
        left = self.seconds_left
        return (f"training {self.done}/{self.due} updates, "
                + ("timing the first" if left is None else f"{left:.0f} s left"))


@dataclass
class Outcome:
    """What handling one episode message produced."""

    ack: Ack | None  #: None: stored, acked once its share of the schedule is trained
    weights: bytes | None = None  #: new weights to publish (None: nothing changed)
    episode_return: float | None = None
    steps: int = 0
    train_s: float = 0.0
    metrics: dict = field(default_factory=dict)
    car_id: str = ""  #: the episode's car (continuous: the chunk's acks go to several cars)


@dataclass
class Owed:
    """Continuous schedule: an episode in the replay whose share of the updates is not yet
    trained; acked (and checkpointed) once ``updates_done`` reaches ``due_at``."""

    episode_id: str
    car_id: str
    tub: Path
    ret: float
    steps: int
    drove_with: int
    updates: int  #: its share: the alternating schedule's updates after it
    due_at: int  #: the run's ``updates_done`` at which that share is trained
    stored: float = field(default_factory=time.time)  #: epoch s, as the tubs' obs times
    train_s: float = 0.0  #: seconds of the chunks that trained its share


@dataclass
class Chunk:
    """What one chunk of continuous training produced."""

    updates: int = 0
    train_s: float = 0.0
    weights: bytes | None = None  #: to publish to every car (None: nothing changed)
    metrics: dict = field(default_factory=dict)
    outcomes: list[Outcome] = field(default_factory=list)  #: episodes acked (or rejected)


class TrainerCore:
    """Owns the learner, the stored episodes and the checkpoint of one training run."""

    #: continuous schedule: the longest chunk of updates between two weight publications
    PUBLISH_EVERY_S = 10.0

    def __init__(self, agent: str, data_dir: str | os.PathLike, task: Task | str = "steer",
                 preset: str | None = None, updates: int | None = None, seed: int = 0,
                 limits: Limits | None = None, threads: int | None = None,
                 car_beside: bool = False, device: str | None = None,
                 continuous: bool = False, train_ahead: float = 0.25,
                 overrides: Mapping[str, str] | None = None) -> None:
        #: torch threads for training (:mod:`donkey_l2d.torch_threads`), set on the thread
        #: that builds the core, which is the thread that trains: every core, but with
        #: ``car_beside`` (a car on this machine) one fewer while ``car_driving()`` (the
        #: service tells it from the cars' status; None: assume it drives). ``threads`` is
        #: the count in use, refitted between updates
        self.threads_free = trainer_threads(threads)
        self.threads = self.threads_beside = use_trainer_threads(threads, car_beside=car_beside)
        self.car_driving: Callable[[], bool] | None = None
        self.agent = agent
        self.task = get_task(task) if isinstance(task, str) else task
        self.data_dir = Path(data_dir)
        self.episodes_dir = self.data_dir / "episodes"
        self.checkpoint_dir = self.data_dir / "checkpoint"
        self.quarantine_dir = self.data_dir / "quarantine"
        self.episodes_dir.mkdir(parents=True, exist_ok=True)
        self.updates = updates
        #: asked between updates: True ends training on the current episode early (SIGTERM)
        self.should_stop: Callable[[], bool] | None = None
        #: the burst under way (None between bursts); ``on_progress`` is told of each update
        self.progress: TrainProgress | None = None
        self.on_progress: Callable[[TrainProgress], None] | None = None
        self.limits = limits or Limits()
        self.preset, self.seed = preset, seed
        self.overrides = dict(overrides or {})  #: ``--set`` fields on the preset (learner side)
        self.device = device  #: auto, cpu or cuda (None: the agent preset's, auto)
        if train_ahead < 0:
            raise ValueError(f"train_ahead must be >= 0 (a share of the schedule), got "
                             f"{train_ahead}")
        self.continuous, self.train_ahead = continuous, train_ahead
        #: the continuous schedule's debt: episodes stored whose updates are not all trained
        self.owed: list[Owed] = []
        self.history: list[dict] = []  #: one row per episode trained on in this process
        #: one row per episode accepted, before its training: what the cars have driven
        self.received: list[dict] = []
        #: the cars' word that a policy failed on a live frame: one row per episode that
        #: ended so ({"episode_id", "car_id", "policy_version", "failure"})
        self.policy_failures: list[dict] = []
        #: (image, speed) of the newest stored episode: the canary drives new weights on
        #: them too, since weights can overflow on real frames where the probe's do not
        self.canary_frames: list[tuple[np.ndarray, float]] = []
        self._new_learner()
        if self.overrides:
            self._check_overrides()
        self._resume()

    def _check_overrides(self) -> None:
        """A ``--set`` field that changes the networks would only fail at the first weights
        published, after an episode's training: refuse it before anything runs."""
        from ..agents import PolicyContext
        from ..agents.canary import WeightsCanaryError, check_weights

        try:
            check_weights(self.agent, PolicyContext(task=self.task, preset=self.preset),
                          self.learner.policy_weights(), self.policy_version)
        except WeightsCanaryError as e:
            raise ValueError(f"--set {', '.join(sorted(self.overrides))}: a car builds its "
                             f"policy from the preset alone, and these weights do not fit "
                             f"it ({e.reason}); choose the preset instead") from None

    # --- state -------------------------------------------------------------------------------
    @property
    def policy_version(self) -> int:
        return self.learner.policy_version

    def _new_learner(self) -> None:
        """An untrained learner, nothing in its replay and nothing indexed."""
        if hasattr(self, "learner"):  # freed first: two learners may not fit in the GPU's memory
            del self.learner
        self.learner: Learner = make_learner(self.agent, self.task, preset=self.preset,
                                             seed=self.seed, device=self.device,
                                             overrides=self.overrides)
        self.index: list[str] = []  #: accepted episode ids, in arrival order (the replay index)
        self.tubs: dict[str, str] = {}  #: episode id -> tub folder name
        self.total_steps = 0
        #: the run's updates: due by the alternating schedule (per episode stored), and done
        self.updates_due = self.updates_done = 0

    def _resume(self) -> None:
        """Load the checkpoint and re-add its episodes (into a fresh :meth:`_new_learner`).
        A data dir left unusable (a crash mid-write, a hand-copied folder, checks that grew
        stricter) still starts: a checkpoint whose policy holds NaN or inf gives way to an
        untrained learner (the episodes kept), and a stored episode that fails the content
        checks is quarantined; either is checkpointed at once, so the warning comes once."""
        state = self._read_state()
        if state is None:
            return
        self.learner.load(self.checkpoint_dir / "learner")
        _, broken = self._publishable({})
        if broken is not None:
            logger.warning("%s: checkpoint of policy v%d is unusable (%s): starting from an "
                           "untrained learner on its %d episodes", self.data_dir,
                           self.policy_version, broken, len(state["index"]))
            self._new_learner()
            # a new run for the cars (weights_message): they would wait for a version above
            # the broken one, and the untrained learner counts from v0 again
            (self.data_dir / "run_id").unlink(missing_ok=True)
        self.updates_due = int(state.get("updates_due", 0))
        self.updates_done = int(state.get("updates_done", 0))
        dropped = [eid for eid in state["index"] if not self._readd(eid, state["tubs"][eid])]
        if broken is not None or dropped:
            self.checkpoint()
        logger.info("resumed %s: policy v%d, %d episodes, %d steps", self.agent,
                    self.policy_version, len(self.index), self.total_steps)

    def _read_state(self) -> dict | None:
        """The checkpoint's state (None: no checkpoint yet), once what a crash left is gone:
        a half-written checkpoint, half-extracted tubs, and tubs stored but never
        checkpointed (their car got no ack and sends them again)."""
        state_file = self.checkpoint_dir / "state.json"
        for stale in self.data_dir.glob("checkpoint.*"):
            shutil.rmtree(stale, ignore_errors=True)
        remove_stale_incoming(self.episodes_dir)
        state = json.loads(state_file.read_text()) if state_file.exists() else None
        known = set(state["tubs"].values()) if state else set()
        for orphan in self.episodes_dir.iterdir():
            if orphan.name not in known:
                shutil.rmtree(orphan, ignore_errors=True)
        if state is not None and state.get("agent") != self.agent:
            raise ValueError(f"{self.data_dir} holds a run of agent {state.get('agent')!r}, not "
                             f"{self.agent!r}: use another --data-dir")
        return state

    def _readd(self, episode_id: str, tub_name: str) -> bool:
        """Put a stored episode back in the replay; False when it fails the content checks
        (a tub changed on disk, or checks stricter than when it was stored) and went to
        quarantine instead."""
        tub = self.episodes_dir / tub_name
        try:
            self._add(episode_id, tub)
        except BadEpisode as e:
            self._quarantine(tub, str(e))
            return False
        return True

    def _quarantine(self, tub: Path, reason: str) -> None:
        """Move a tub out of the replay's reach, with the reason beside it, for a person to
        look at (a tub name already there gets a suffix: nothing is overwritten)."""
        self.quarantine_dir.mkdir(parents=True, exist_ok=True)
        dest, n = self.quarantine_dir / tub.name, 1
        while dest.exists():
            n += 1
            dest = self.quarantine_dir / f"{tub.name}-{n}"
        os.rename(tub, dest)
        (dest / "quarantine-reason.txt").write_text(reason + "\n")
        logger.warning("episode tub %s quarantined in %s: %s", tub.name, dest, reason)

    def _train(self, updates: int | None, stop: Callable[[], bool] | None
               ) -> tuple[dict, bytes | None, str | None]:
        """(metrics, weights message, None), or (metrics, None, what broke the learner): an
        update that raised, or what :meth:`_publishable` finds. Counts the updates done."""
        self.progress = progress = TrainProgress()
        try:
            metrics = self.learner.train(updates, stop=stop, progress=self._tell_progress)
        except Exception as e:  # a learner bug must not kill the trainer at every resend
            logger.exception("training failed")
            return {}, None, f"training raised {type(e).__name__}: {e}"
        finally:
            self.progress = None
            self.updates_done += progress.done
        return (metrics, *self._publishable(metrics))

    def _due_for(self, steps: int) -> int:
        """The alternating schedule's updates after an episode of ``steps`` steps."""
        return self.updates if self.updates is not None else self.learner.updates_for(steps)

    def _fit_threads(self) -> None:
        """Between updates: leave the car beside its core only while it drives (a car that
        stands still, waiting or being put back, needs none)."""
        driving = self.car_driving is None or self.car_driving()
        want = self.threads_beside if driving else self.threads_free
        if want != self.threads:
            import torch

            torch.set_num_threads(want)
            self.threads = want

    def _tell_progress(self, done: int, due: int) -> None:
        self._fit_threads()
        p = self.progress
        if p is None:
            return
        p.done, p.due = done, due
        if self.on_progress is not None:
            self.on_progress(p)

    def _publishable(self, metrics: dict) -> tuple[bytes | None, str | None]:
        """(weights message, None), or (None, what makes the learner unusable): NaN or inf in
        a training metric (a loss) or in the policy's weights (which no car would take), or
        weights whose policy drives NaN actions (the canary of :meth:`weights_message`)."""
        for key in sorted(metrics):
            if not math.isfinite(metrics[key]):
                return None, f"{key} is {metrics[key]}"
        for name, tensor in sorted(self.learner.policy_weights().items()):
            if not np.isfinite(tensor).all():
                return None, f"policy tensor {name} holds NaN or inf"
        try:
            return self.weights_message(), None
        except WeightsCanaryError as e:
            return None, e.reason

    def _add(self, episode_id: str, tub: Path) -> float:
        episode = load_episode(tub, self.task, self.agent)
        self.learner.add_episode(episode)
        picks = np.linspace(0, len(episode) - 1, min(CANARY_FRAMES, len(episode))).astype(int)
        # copies: a view would keep the whole episode's frames (57 MB at 1000 steps) alive
        self.canary_frames = [(episode.images[i].copy(), float(episode.speeds[i]))
                              for i in picks]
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
        owed = {o.episode_id for o in self.owed}  # not acked: their cars send them again
        index = [eid for eid in self.index if eid not in owed]
        state = {"agent": self.agent, "task": self.task.name, "index": index,
                 "tubs": {eid: self.tubs[eid] for eid in index},
                 "policy_version": self.policy_version,
                 "total_steps": self.total_steps - sum(o.steps for o in self.owed),
                 "updates_due": self.updates_due - sum(o.updates for o in self.owed),
                 "updates_done": self.updates_done, "saved_at": time.time()}
        (tmp / "state.json").write_text(json.dumps(state))
        old = self.data_dir / f"checkpoint.old-{os.getpid()}"
        if self.checkpoint_dir.exists():
            os.rename(self.checkpoint_dir, old)
        os.rename(tmp, self.checkpoint_dir)
        shutil.rmtree(old, ignore_errors=True)

    # --- messages ----------------------------------------------------------------------------
    def weights_message(self) -> bytes:
        """The learner's policy weights as a message, once a car policy of this agent and
        preset drove them on the probe frame and the newest episode's frames (finite weights
        can still overflow into NaN actions, on real frames only, too); raises
        ``agents.canary.WeightsCanaryError`` instead, publishing nothing."""
        from ..agents import PolicyContext
        from ..agents.canary import check_weights

        weights = self.learner.policy_weights()
        check_weights(self.agent, PolicyContext(task=self.task, preset=self.preset), weights,
                      self.policy_version, frames=self.canary_frames)
        return pack_weights(weights, agent=self.agent,
                            policy_version=self.policy_version,
                            config_hash=self.learner.config_hash(),
                            run_id=self.run_id())

    def run_id(self) -> str:
        """This data dir's run id, made at its first weights: a car orders versions within a
        run and takes a new run's weights whatever their version (a trainer restarted on a new
        data dir starts at v0 again); a resumed run keeps its id."""
        import secrets

        path = self.data_dir / "run_id"
        if not path.exists():
            tmp = self.data_dir / f"run_id.tmp-{os.getpid()}"
            tmp.write_text(secrets.token_hex(8) + "\n")
            os.replace(tmp, path)
        return path.read_text().strip()

    def handle_episode(self, message: bytes, car_id: str | None = None) -> Outcome:
        """Verify, store, train, checkpoint; or reject/ignore with a reason, changing nothing.
        ``car_id``: the car of the topic it came on; the header must name the same car.
        Continuous: stored and owed, not trained here (the ack comes from :meth:`train_chunk`)."""
        accepted = self._accept(message, car_id)
        if isinstance(accepted, Outcome):
            return accepted
        header, tub, ret = accepted
        self.received.append({"episode_id": header.episode_id, "return": ret,
                              "steps": header.steps})
        due = self._due_for(header.steps)
        self.updates_due += due
        if self.continuous:
            self.owed.append(Owed(header.episode_id, header.car_id, tub, ret, header.steps,
                                  header.policy_version, due, due_at=self.updates_due))
            return Outcome(None, episode_return=ret, steps=header.steps)
        t0, started = time.perf_counter(), time.time()
        metrics, weights, broken = self._train(self.updates, self.should_stop)
        train_s = time.perf_counter() - t0
        if broken is not None:
            return self._roll_back(header.episode_id, tub, f"training diverged: {broken}")
        self.checkpoint()
        self._record(header.episode_id, header.car_id, ret, header.steps, train_s, started,
                     header.policy_version)
        return Outcome(Ack(header.episode_id, "stored"), weights=weights,
                       episode_return=ret, steps=header.steps, train_s=train_s, metrics=metrics)

    def _accept(self, message: bytes,
                car_id: str | None) -> tuple[EpisodeHeader, Path, float] | Outcome:
        """(header, tub, return) of an episode now stored and in the replay, or the Outcome
        of one refused (a reason) or already here (duplicate; an owed one gets its ack later)."""
        try:
            header = read_episode_header(message, self.limits, expected_car_id=car_id)
        except ProtocolError as e:
            return _rejected("", e.reason)
        if header.episode_id in self.tubs:
            owed = any(o.episode_id == header.episode_id for o in self.owed)
            return Outcome(None if owed else Ack(header.episode_id, "duplicate"))
        if header.agent != self.agent:
            return _rejected(header.episode_id, f"driven by agent {header.agent!r}, this "
                             f"trainer trains {self.agent!r}")
        try:
            header, tub = unpack_episode(message, self.episodes_dir, self.limits,
                                         expected_car_id=car_id)
        except DuplicateEpisode:
            return Outcome(Ack(header.episode_id, "duplicate"))
        except ProtocolError as e:
            return _rejected(header.episode_id, e.reason)
        self._hear_failure(header.episode_id, header.car_id, header.policy_version, tub)
        try:  # the content checks (episode_checks) run before the learner sees anything
            ret = self._add(header.episode_id, tub)
        except Exception as e:  # a refused or unreadable tub must not stay stored
            shutil.rmtree(tub, ignore_errors=True)
            return _rejected(header.episode_id,
                             str(e) if isinstance(e, BadEpisode) else f"unreadable tub: {e}")
        return header, tub, ret

    def _hear_failure(self, episode_id: str, car_id: str, version: int, tub: Path) -> None:
        """A car that dropped a policy on a live frame says why in the episode's tub
        (``policy_failure``): logged and kept, so a person at the trainer sees it, and the
        episode is stored as any other (its steps up to the failure are real driving)."""
        failure = read_manifest(tub)[1].get("policy_failure")
        if not isinstance(failure, str) or not failure:
            return
        self.policy_failures.append({"episode_id": episode_id, "car_id": car_id,
                                     "policy_version": version, "failure": failure[:500]})
        logger.warning("car %s dropped policy v%d: %s", car_id, version, failure[:500])

    def _record(self, episode_id: str, car_id: str, ret: float, steps: int, train_s: float,
                started: float, drove_with: int) -> None:
        self.history.append({"episode_id": episode_id, "car_id": car_id, "return": ret,
                             "steps": steps, "train_s": train_s,
                             "train_started": started,  # epoch s, as the tubs' obs times
                             "drove_with": drove_with, "policy_version": self.policy_version})

    # --- the continuous schedule ---------------------------------------------------------------
    def wants_training(self) -> bool:
        """Continuous: updates are owed, or it may train ahead of the schedule."""
        return self.continuous and bool(self.index) and (
            bool(self.owed) or self.updates_done < self._ahead_cap())

    def _ahead_cap(self) -> int:
        return math.floor(self.updates_due * (1 + self.train_ahead))

    def train_chunk(self, max_s: float | None = None) -> Chunk:
        """Train towards the oldest owed episode's share (or ahead, up to the cap) for at most
        ``max_s`` seconds (``PUBLISH_EVERY_S``); then ack and checkpoint what is paid, and
        return the weights to publish. Training that breaks the learner rolls back to the last
        checkpoint and rejects every owed episode (each was in the replay it broke on)."""
        target = (self.owed[0].due_at if self.owed else self._ahead_cap()) - self.updates_done
        chunk = Chunk()
        if target > 0:
            limit = self.PUBLISH_EVERY_S if max_s is None else max_s
            t0, before = time.perf_counter(), self.updates_done

            def stop() -> bool:  # after one update at least: no version without a change
                if self.should_stop is not None and self.should_stop():
                    return True
                p = self.progress
                return p is not None and p.done > 0 and time.perf_counter() - t0 >= limit

            chunk.metrics, weights, broken = self._train(target, stop)
            chunk.updates, chunk.train_s = self.updates_done - before, time.perf_counter() - t0
            if broken is not None:
                chunk.outcomes = self._roll_back_owed(f"training diverged: {broken}")
                return chunk
            chunk.weights = weights if chunk.updates else None
            self._share_time(before, chunk)
        self._ack_paid(chunk)
        return chunk

    def _ack_paid(self, chunk: Chunk) -> None:
        """Checkpoint and ack the owed episodes whose share is trained (a run trained ahead
        may have paid a new one before it came)."""
        paid = [o for o in self.owed if o.due_at <= self.updates_done]
        if not paid:
            return
        self.owed = self.owed[len(paid):]
        self.checkpoint()
        for o in paid:
            self._record(o.episode_id, o.car_id, o.ret, o.steps, o.train_s, o.stored,
                         o.drove_with)
            chunk.outcomes.append(Outcome(Ack(o.episode_id, "stored"), episode_return=o.ret,
                                          steps=o.steps, train_s=o.train_s,
                                          metrics=chunk.metrics, car_id=o.car_id))

    def _share_time(self, before: int, chunk: Chunk) -> None:
        """Each owed episode's ``train_s``: the chunk's seconds pro rata its updates that fell
        in that episode's share."""
        if not chunk.updates:
            return
        for o in self.owed:
            start = o.due_at - o.updates
            paid = max(0, min(o.due_at, self.updates_done) - max(start, before))
            o.train_s += chunk.train_s * paid / chunk.updates

    def _roll_back_owed(self, reason: str) -> list[Outcome]:
        """Continuous: the owed episodes were all in the replay the learner broke on; each is
        quarantined and rejected, and the learner goes back to the last checkpoint (which
        holds none of them)."""
        owed, self.owed = self.owed, []
        for o in owed:
            self._quarantine(o.tub, f"{reason} (with {len(owed)} episode(s) not yet trained)")
        self._new_learner()
        self._resume()
        return [_rejected(o.episode_id, reason, car_id=o.car_id) for o in owed]

    def _roll_back(self, episode_id: str, tub: Path, reason: str) -> Outcome:
        """Training on this episode broke the learner: quarantine the episode and go back to
        the last checkpoint, as a restart would; the published weights stay the last good
        ones, and the next episode trains as if this one never came."""
        self._quarantine(tub, reason)
        self._new_learner()
        self._resume()
        return _rejected(episode_id, reason)


def _rejected(episode_id: str, reason: str, car_id: str = "") -> Outcome:
    """One log line and a "rejected" ack (an Ack's reason has a length limit)."""
    reason = reason if len(reason) <= 300 else reason[:297] + "..."
    logger.warning("episode %s rejected: %s", episode_id[:8] or "(unnamed)", reason)
    return Outcome(Ack(episode_id, "rejected", reason), car_id=car_id)
