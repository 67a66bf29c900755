"""The agent interface: a small inference *policy* for the car and a *learner* for the trainer.

An agent is one module under ``donkey_l2d/agents/`` that registers an :class:`AgentSpec`.
The car imports only the policy half (CPU, no replay, no optimiser); the trainer builds the
learner, feeds it episodes, trains it and exports the policy's weights in the wire format
(safetensors tensors + their spec, ``tensor_spec.py``), which the car validates before
swapping them in. ``agents/example.py`` is the documented template.

A policy holds no episode in itself: its recurrent state (SAC's control history, Dreamer's
RSSM state) goes in and out of ``act``, and whoever drives it (the pilot part, the
evaluator, the canary) keeps it, as DreamerV3 passes its carry and Stable-Baselines3's
``predict(obs, state)`` returns it. So a new episode is a fresh ``initial_state()``, and
nothing that drives a policy can leave the last episode's state behind by forgetting a reset.
"""

from __future__ import annotations

import abc
import hashlib
import json
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass, fields, replace
from pathlib import Path
from typing import (
    TYPE_CHECKING,
    Any,
    ClassVar,
    Protocol,
    Self,
    get_args,
    get_type_hints,
    runtime_checkable,
)

import numpy as np

from ..tensor_spec import TensorSpec, spec_of

if TYPE_CHECKING:
    from ..sim.world import SimWorld
    from ..tasks import Task

#: (steering, speed action), both in [-1, 1]
Action = tuple[float, float]
#: a policy's recurrent state between two steps of an episode; only the policy reads it
#: (None for a policy without one)
PolicyState = Any


def action_dim_of(task: Task | None) -> int:
    """Policies act on steering (Task 1) or steering + speed (a task that controls speed)."""
    return 2 if task is not None and task.controls_speed else 1


@dataclass(frozen=True)
class PolicyContext:
    """What a policy factory may use: the task, a seed, the agent's preset (its network sizes
    must be the trainer's), whether to act without exploration, and (sim only) the world."""

    task: Task
    seed: int = 0
    world: SimWorld | None = None
    preset: str | None = None
    deterministic: bool = False  #: no exploration: evaluation (benchmark Tasks 2 and 3)


class Policy(Protocol):
    """Car side. ``act`` gets the raw camera frame, the measured speed and the state the
    previous step returned (``initial_state()`` at an episode's first step), and returns the
    action with the state for the next step. Random generators (exploration) live in the
    policy: they run on across episodes, as they did on the car."""

    name: str
    version: int  #: weights version it drives with (0: untrained)

    def initial_state(self) -> PolicyState: ...

    def act(self, image: np.ndarray, speed: float, state: PolicyState
            ) -> tuple[Action, PolicyState]: ...


@runtime_checkable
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


#: where a learner may train (``--device``; auto: CUDA when torch sees a GPU)
DEVICES = ("auto", "cpu", "cuda")

#: ``progress(done, due)``: updates done so far of the ``due`` this ``train`` call runs
Progress = Callable[[int, int], None]


def no_progress(done: int, due: int) -> None:
    """The ``progress`` of a caller that shows none."""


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
    def train(self, updates: int | None = None, stop: Callable[[], bool] | None = None,
              progress: Progress | None = None) -> dict[str, float]:
        """Run ``updates`` gradient/fit steps (the agent's default when None); returns
        namespaced metrics (``losses/...``, ``train/...``). ``stop`` is asked before each
        step: True ends the call after the steps done so far (a trainer told to stop must
        not finish an episode's minutes of updates first), with the learner as consistent
        as after a full call. ``progress(done, due)`` is called before the first step and
        after each (progress bars: a minute of updates must not look like a hang)."""

    @abc.abstractmethod
    def policy_weights(self) -> dict[str, np.ndarray]:
        """The tensors the car's policy loads (float32, finite)."""

    def updates_for(self, episode_steps: int) -> int:
        """How many updates ``train(None)`` runs after an episode of ``episode_steps`` steps
        (a fixed count, or a train ratio); benchmarks use it to price a full episode."""
        raise NotImplementedError

    def policy_spec(self) -> TensorSpec:
        """What the car's policy of the same task and preset must expect (tests hold the
        two equal for every agent, preset and task)."""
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
class AgentConfig:
    """Base of every agent's frozen config dataclass: the trainer records ``to_dict()`` and
    ``hash()`` (a car can refuse weights of another config), and ``preset(name)`` builds a
    named preset with checked overrides. Numpy/torch-free, so a config reads anywhere.
    A subclass names its presets (field overrides on the defaults) and the default one."""

    PRESETS: ClassVar[dict[str, dict[str, Any]]] = {"default": {}}
    DEFAULT_PRESET: ClassVar[str] = "default"
    LABEL: ClassVar[str] = "agent"  #: the agent, as errors name it

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    def hash(self) -> str:
        """16 hex digits of the sorted JSON of the fields."""
        text = json.dumps(self.to_dict(), sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:16]

    @classmethod
    def preset(cls, name: str | None = None, **overrides: Any) -> Self:
        """Preset ``name`` (None: ``DEFAULT_PRESET``), then ``overrides``; one clear error
        for an unknown preset or field."""
        key = name or cls.DEFAULT_PRESET
        if key not in cls.PRESETS:
            raise ValueError(f"unknown {cls.LABEL} preset {name!r}; choose one of: "
                             f"{', '.join(cls.preset_names())}")
        bad = sorted(set(overrides) - {f.name for f in fields(cls)})
        if bad:
            raise ValueError(f"{cls.__name__} has no field(s) {', '.join(bad)}")
        return replace(cls(**cls.PRESETS[key]), **overrides)

    @classmethod
    def parse_overrides(cls, items: Mapping[str, str]) -> dict[str, Any]:
        """Command-line ``--set FIELD=VALUE`` texts as the fields' own types (int, float,
        bool, str, or none for an optional field), one clear error naming a field that does
        not exist or a value that does not parse."""
        hints = get_type_hints(cls)
        names = {f.name for f in fields(cls)}
        out: dict[str, Any] = {}
        for name, text in items.items():
            if name not in names:
                raise ValueError(f"--set {name}: {cls.__name__} has no such field; its fields: "
                                 f"{', '.join(sorted(names))}")
            out[name] = _parse_field(name, text, hints[name])
        return out

    @classmethod
    def preset_names(cls) -> list[str]:
        return sorted(cls.PRESETS)


def _parse_field(name: str, text: str, hint: Any) -> Any:
    args = [a for a in get_args(hint) if a is not type(None)] or [hint]
    if text.lower() == "none" and type(None) in get_args(hint):
        return None
    for kind in args:
        if kind is bool:
            if text.lower() in ("true", "1", "yes", "false", "0", "no"):
                return text.lower() in ("true", "1", "yes")
            continue
        if kind not in (int, float, str):
            continue
        try:
            return kind(text)
        except ValueError:
            continue
    wanted = " or ".join("none" if a is type(None) else getattr(a, "__name__", str(a))
                         for a in get_args(hint) or [hint])
    raise ValueError(f"--set {name}={text}: not a {wanted}")


SET_HELP = ("a field of the agent's config on top of its preset, e.g. actor_entropy=0 "
            "(repeatable; the car builds its networks from the preset, so a field that "
            "changes their sizes is refused)")


def parse_set(items: list[str] | None) -> dict[str, str]:
    """``["actor_entropy=3e-4", ...]`` (argparse's repeated ``--set``) -> {field: text}."""
    out: dict[str, str] = {}
    for item in items or []:
        name, sep, text = item.partition("=")
        if not sep or not name.strip():
            raise ValueError(f"--set {item!r}: write FIELD=VALUE, e.g. --set actor_entropy=3e-4")
        out[name.strip()] = text.strip()
    return out


class LearnerFactory(Protocol):
    def __call__(self, task: Any = None, preset: str | None = None, seed: int = 0,
                 device: str | None = None,
                 overrides: Mapping[str, str] | None = None) -> Learner: ...


@dataclass(frozen=True)
class AgentSpec:
    name: str
    make_policy: Callable[[PolicyContext], Policy]
    make_learner: LearnerFactory | None = None
    description: str = ""
    #: a policy trained offline (no learner; ``imitation``): ``--model <name>`` drives this
    #: weights file of the car's models folder, and refuses to drive untrained without it
    weights_file: str | None = None
    weights_hint: str = ""  #: how to make ``weights_file``, for the error when it is missing
