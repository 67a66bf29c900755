"""What the torch learners (SAC, Dreamer) keep alike: their task and action size, the policy
version and counters, the random-exploration phase, checkpoints and the start from another
task's checkpoint. An agent's learner adds its networks, replay and update; this base never
reaches into them except through :meth:`TorchLearner.modules` and
:meth:`TorchLearner.optimizers`, the two things a checkpoint is made of.

Trainer side only (torch; the car never imports it).
"""

from __future__ import annotations

import abc
import math
from pathlib import Path
from typing import Any, ClassVar, Generic, Protocol, TypeVar

import numpy as np
import torch
from torch import nn

from ..tasks import Task, get_task
from .base import Episode, Learner, action_dim_of
from .torch_utils import (
    read_checkpoint_meta,
    restore_checkpoint,
    save_checkpoint,
    set_head_action,
    widen_from_checkpoint,
)


class LearnerConfig(Protocol):
    """What the base reads from an agent's config (an ``AgentConfig``)."""

    @property
    def random_episodes(self) -> int: ...

    def updates_for(self, episode_steps: int) -> int: ...

    def to_dict(self) -> dict[str, Any]: ...

    def hash(self) -> str: ...


C = TypeVar("C", bound=LearnerConfig)


class TorchLearner(Learner, Generic[C]):
    """A learner with torch networks, one numpy and one torch random generator (seeded by
    ``seed``) and a replay the trainer refills after ``load``."""

    CHECKPOINT: ClassVar[str]  #: <CHECKPOINT>.safetensors + <CHECKPOINT>.json in a folder

    def __init__(self, config: C, task: Task | str | None, seed: int, name: str,
                 device: torch.device | None = None) -> None:
        self.config = config
        self.name = name
        self.task = get_task(task) if isinstance(task, str) else (task or get_task("steer"))
        self.action_dim = action_dim_of(self.task)
        self.device = device or torch.device("cpu")
        self.gen = torch.Generator(self.device).manual_seed(seed)
        self.rng = np.random.default_rng(seed)
        self._version = 0
        self.updates_done = 0
        self.episodes_added = 0
        self.last_episode_steps = 0
        self.pretrained = False  #: started from another run's weights (init_from)

    # --- what an agent's learner provides --------------------------------------------------------
    @abc.abstractmethod
    def modules(self) -> dict[str, nn.Module]:
        """Every network a checkpoint holds, by the name its tensors are stored under."""

    @abc.abstractmethod
    def optimizers(self) -> dict[str, torch.optim.Optimizer]: ...

    @abc.abstractmethod
    def _add_to_replay(self, episode: Episode) -> None:
        """Store a non-empty episode."""

    @abc.abstractmethod
    def _new_replay(self) -> Any:
        """An empty replay (``load`` starts one: the trainer re-adds the run's episodes)."""

    @abc.abstractmethod
    def _check_resumable(self, folder: Path, meta: dict[str, Any]) -> None:
        """ValueError, saying how to resume, if the checkpoint does not fit this learner."""

    def _extra_tensors(self) -> dict[str, torch.Tensor] | None:
        """Tensors of a checkpoint outside :meth:`modules` (SAC's temperature)."""
        return None

    def _restore_extra(self, tensors: dict[str, torch.Tensor]) -> None:
        """Copy :meth:`_extra_tensors` back in from a checkpoint's tensors."""

    # --- Learner interface ---------------------------------------------------------------------
    @property
    def policy_version(self) -> int:
        return self._version

    def config_hash(self) -> str:
        return f"{self.name}-{self.config.hash()}"

    def updates_for(self, episode_steps: int) -> int:
        return self.config.updates_for(episode_steps)

    @property
    def random_actions(self) -> bool:
        """The car drives uniformly at random until ``random_episodes`` episodes are in
        (never after a start from another run: that policy already drives)."""
        return not self.pretrained and self.episodes_added < self.config.random_episodes

    def add_episode(self, episode: Episode) -> None:
        if len(episode):
            self._add_to_replay(episode)
        self.episodes_added += 1
        self.last_episode_steps = len(episode)

    def _updates_wanted(self, updates: int | None) -> int:
        """``train``'s update count: ``updates``, or the config's for the last episode."""
        return self.updates_for(self.last_episode_steps) if updates is None else int(updates)

    def _count_train_call(self, done: int) -> None:
        """After a ``train`` call of ``done`` updates: the car waits for a newer version."""
        self.updates_done += done
        self._version += 1

    # --- checkpoints -----------------------------------------------------------------------------
    def save(self, folder: Path) -> None:
        save_checkpoint(folder, self.CHECKPOINT, self.modules(), self.optimizers(), self.gen,
                        self.rng, {"agent": self.name, "version": self._version,
                                   "updates_done": self.updates_done,
                                   "action_dim": self.action_dim,
                                   "pretrained": self.pretrained,
                                   "config": self.config.to_dict()},
                        extra=self._extra_tensors())

    def load(self, folder: Path) -> None:
        """Restore a checkpoint; the replay starts EMPTY: re-add the run's episodes after."""
        meta = read_checkpoint_meta(folder, self.CHECKPOINT)
        self._check_resumable(folder, meta)
        tensors = restore_checkpoint(folder, self.CHECKPOINT, meta, self.modules(),
                                     self.optimizers(), self.gen, self.rng,
                                     device=str(self.device))
        self._restore_extra(tensors)
        self._version = int(meta["version"])
        self.updates_done = int(meta["updates_done"])
        self.pretrained = bool(meta.get("pretrained", False))
        self.replay = self._new_replay()
        self.episodes_added = 0
        self.last_episode_steps = 0

    def _start_from(self, folder: Path, head: nn.Linear) -> tuple[dict[str, torch.Tensor], bool]:
        """Start from a checkpoint of the same agent on a task with the same or a narrower
        action (Task 3 from Task 1): weights widened (``torch_utils.widen_from_checkpoint``),
        the new speed action of the actor's ``[means | stds]`` ``head`` starting at the old
        task's fixed speed, fresh optimisers, an empty replay and no random seed episodes
        (the policy already drives). Returns the checkpoint's tensors and whether the action
        was widened."""
        if not (Path(folder) / f"{self.CHECKPOINT}.json").is_file():
            raise ValueError(f"{folder}: not a {self.name} checkpoint (no {self.CHECKPOINT}.json)")
        meta = read_checkpoint_meta(folder, self.CHECKPOINT)
        if meta.get("agent") != self.name:
            raise ValueError(f"{folder}: a checkpoint of {meta.get('agent')!r}, not {self.name!r}")
        if meta["action_dim"] > self.action_dim:
            raise ValueError(f"{folder}: its action has {meta['action_dim']} dimensions, this "
                             f"task's {self.action_dim}")
        tensors = widen_from_checkpoint(folder, self.CHECKPOINT, self.modules())
        widened = meta["action_dim"] < self.action_dim
        if widened:
            set_head_action(head, 1, math.atanh(self.task.speed_action(self.task.fixed_speed)))
        self.pretrained = True
        return tensors, widened
