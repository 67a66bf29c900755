"""The agent interface: a small inference *policy* for the car and a *learner* for the trainer.

An agent is one module under ``donkey_l2d/agents/`` that registers an :class:`AgentSpec`.
The car imports only the policy half (CPU, no replay, no optimiser); the trainer builds the
learner, feeds it episodes, trains it and exports the policy's weights in the wire format
(safetensors tensors + their spec), which the car validates before swapping them in.
``agents/example.py`` is the documented template.
"""

from __future__ import annotations

import abc
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

#: tensor name -> (dtype name as numpy spells it, shape)
TensorSpec = dict[str, tuple[str, tuple[int, ...]]]


def action_dim_of(task) -> int:
    """Policies act on steering (Task 1) or steering + speed (a task that controls speed)."""
    return 2 if task is not None and task.controls_speed else 1


def spec_of(tensors: dict[str, np.ndarray]) -> TensorSpec:
    return {k: (str(np.asarray(v).dtype), tuple(np.asarray(v).shape)) for k, v in tensors.items()}


class Policy(Protocol):
    """Car side. ``act`` gets the raw camera frame and the measured speed and returns
    ``(steering, speed_action)`` in [-1, 1]; the policy keeps its own recurrent state and
    action history, cleared by ``reset()`` at each episode start."""

    name: str
    version: int  #: weights version it drives with (0: untrained)

    def reset(self) -> None: ...

    def act(self, image: np.ndarray, speed: float) -> tuple[float, float]: ...


class TrainablePolicy(Policy, Protocol):
    """A policy whose weights come from a learner."""

    def spec(self) -> TensorSpec: ...

    def load_weights(self, tensors: dict[str, np.ndarray], version: int) -> None: ...


@dataclass
class Episode:
    """One episode as arrays (record t: observation t, the action taken on it, and what that
    action earned; see ``parts/episode.py``)."""

    episode_id: str
    images: np.ndarray  #: (N, 120, 160, 3) uint8 RGB
    speeds: np.ndarray  #: (N,) float32, m/s
    actions: np.ndarray  #: (N, 2) float32: steering, speed action in [-1, 1]
    rewards: np.ndarray  #: (N,) float32
    terminal: np.ndarray  #: (N,) bool
    truncated: np.ndarray  #: (N,) bool
    policy_version: int = 0
    car_id: str = ""

    def __len__(self) -> int:
        return len(self.rewards)

    @property
    def ret(self) -> float:
        return float(self.rewards.sum())


class Learner(abc.ABC):
    """Trainer side: owns the replay, the networks and their optimisers."""

    name: str

    @property
    @abc.abstractmethod
    def policy_version(self) -> int:
        """Increases by one each time ``train`` changes the policy."""

    @abc.abstractmethod
    def add_episode(self, episode: Episode) -> None: ...

    @abc.abstractmethod
    def train(self, updates: int | None = None,
              stop: Callable[[], bool] | None = None) -> dict[str, float]:
        """Run ``updates`` gradient/fit steps (the agent's default when None); returns
        namespaced metrics (``losses/...``, ``train/...``). ``stop`` is asked before each
        step: True ends the call after the steps done so far (a trainer told to stop must
        not finish an episode's minutes of updates first), with the learner as consistent
        as after a full call."""

    @abc.abstractmethod
    def policy_weights(self) -> dict[str, np.ndarray]:
        """The tensors the car's policy loads (float32, finite)."""

    def updates_for(self, episode_steps: int) -> int:
        """How many updates ``train(None)`` runs after an episode of ``episode_steps`` steps
        (a fixed count, or a train ratio); benchmarks use it to price a full episode."""
        raise NotImplementedError

    def policy_spec(self) -> TensorSpec:
        return spec_of(self.policy_weights())

    def config_hash(self) -> str:
        return ""

    @abc.abstractmethod
    def save(self, folder: Path) -> None:
        """Write a full checkpoint (no pickle) into ``folder``."""

    @abc.abstractmethod
    def load(self, folder: Path) -> None: ...

    def init_from(self, folder: Path) -> None:
        """Start from another run's checkpoint (Task 3 starts from Task 1's weights)."""
        raise ValueError(f"{type(self).__name__} cannot start from another run's weights")


@dataclass(frozen=True)
class AgentSpec:
    name: str
    make_policy: Callable[[Any], Policy]  #: PolicyContext -> policy
    make_learner: Callable[..., Learner] | None = None  #: (task, preset, seed) -> learner
    description: str = ""
    #: a policy trained offline (no learner; ``imitation``): ``--model <name>`` drives this
    #: weights file of the car's models folder, and refuses to drive untrained without it
    weights_file: str | None = None
    weights_hint: str = ""  #: how to make ``weights_file``, for the error when it is missing
