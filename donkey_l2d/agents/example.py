"""The ``example`` agent: the template for adding an agent, small enough to read in one go.

Policy (car side): a linear-Gaussian policy on the preprocessed view. Features are the 40x40
grayscale view (preprocess.Preprocess) pooled to 10x10, the measured speed and a bias; the mean
action is ``tanh(W @ features)``; exploration adds Gaussian noise of std ``exp(log_std)``.

Learner (trainer side): reward-weighted regression (Peters & Schaal, 2007): refit ``W`` by
weighted ridge regression of the taken actions (in tanh-inverse space) on the features, each
step weighted by ``exp(advantage / temperature)`` with the discounted return-to-go as the
return. It learns slowly and is here to exercise the whole car-trainer loop; SAC+VAE and
Dreamer are the agents that learn to drive.

To add an agent: copy this file, keep the two halves apart (the policy must not import
training code), and register an AgentSpec at the bottom. A learner that needs more than numpy
(replay, optimisers, losses) goes in a module of its own that the learner factory imports
when called, as ``dreamer/`` and ``sac/`` do: the car imports this module to register it.
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..preprocess import Preprocess
from ..tasks import Task
from ..tensor_spec import TensorSpec, spec_of
from . import register_agent
from .base import (
    Action,
    AgentConfig,
    AgentSpec,
    Episode,
    Learner,
    PolicyContext,
    Progress,
    no_progress,
)

POOL = 4  #: 40x40 view -> 10x10 features
N_FEATURES = (40 // POOL) ** 2 + 2  #: pooled pixels + speed + bias


def features(view: np.ndarray, speed: float) -> np.ndarray:
    """(N_FEATURES,) float32 from a (40, 40) uint8 view."""
    pooled = view.reshape(40 // POOL, POOL, 40 // POOL, POOL).mean(axis=(1, 3))
    return np.concatenate([pooled.ravel() / 255.0 - 0.5, [speed, 1.0]]).astype(np.float32)


def initial_weights() -> dict[str, np.ndarray]:
    return {"W": np.zeros((2, N_FEATURES), np.float32),
            "log_std": np.full(2, math.log(0.6), np.float32)}


class ExamplePolicy:
    """Inference only: numpy, no replay, no optimiser. It looks at the current frame only,
    so it has no recurrent state: ``initial_state()`` is None and ``act`` passes it on (a
    recurrent policy returns the state its next step needs, see ``sac/policy.py``)."""

    name = "example"

    def __init__(self, seed: int = 0, explore: bool = True) -> None:
        self.rng = np.random.default_rng(seed)
        self.explore = explore
        self.pre = Preprocess()
        self.weights = initial_weights()
        self.version = 0

    def spec(self) -> TensorSpec:
        return spec_of(self.weights)

    def load_weights(self, tensors: dict[str, np.ndarray], version: int) -> None:
        self.weights = {k: np.asarray(v, np.float32) for k, v in tensors.items()}
        self.version = version

    def initial_state(self) -> None:
        return None

    def act(self, image: np.ndarray, speed: float, state: None) -> tuple[Action, None]:
        mean = np.tanh(self.weights["W"] @ features(self.pre(image), speed))
        if self.explore:
            mean = mean + np.exp(self.weights["log_std"]) * self.rng.standard_normal(2)
        a = np.clip(mean, -1.0, 1.0)
        return (float(a[0]), float(a[1])), None


@dataclass(frozen=True)
class ExampleConfig(AgentConfig):
    """One preset, ``default``: ``AgentConfig`` gives it ``preset``, ``to_dict`` and ``hash``."""

    LABEL = "example"

    gamma: float = 0.95  #: return-to-go discount: ~20 steps (1 s) of looking ahead
    temperature: float = 1.0  #: RWR temperature, in units of the advantage's std
    ridge: float = 1.0  #: L2 penalty of the regression
    batch: int = 2048  #: steps per update
    step_size: float = 0.5  #: W <- (1 - a) W + a W_fit
    updates: int = 10  #: updates per episode
    min_std: float = 0.1
    std_decay: float = 0.97  #: exploration shrinks a little with every trained episode


class ExampleLearner(Learner):
    name = "example"

    def __init__(self, config: ExampleConfig | None = None, seed: int = 0) -> None:
        self.config = config or ExampleConfig()
        self.rng = np.random.default_rng(seed)
        self.pre = Preprocess()
        self.weights = initial_weights()
        self._version = 0
        self.X = np.zeros((0, N_FEATURES), np.float32)
        self.Y = np.zeros((0, 2), np.float32)
        self.G = np.zeros(0, np.float32)

    @property
    def policy_version(self) -> int:
        return self._version

    def config_hash(self) -> str:
        return self.config.hash()

    def add_episode(self, episode: Episode) -> None:
        X = np.stack([features(self.pre(img), float(v))
                      for img, v in zip(episode.images, episode.speeds)])
        Y = np.arctanh(np.clip(episode.actions, -0.995, 0.995)).astype(np.float32)
        G = np.zeros(len(episode), np.float32)
        acc = 0.0
        for t in range(len(episode) - 1, -1, -1):
            acc = float(episode.rewards[t]) + self.config.gamma * acc
            G[t] = acc
        self.X, self.Y, self.G = (np.concatenate([self.X, X]), np.concatenate([self.Y, Y]),
                                  np.concatenate([self.G, G]))

    def train(self, updates: int | None = None, stop: Callable[[], bool] | None = None,
              progress: Progress | None = None) -> dict[str, float]:
        c = self.config
        if len(self.G) == 0:
            return {}
        due = c.updates if updates is None else updates
        tell = progress or no_progress
        tell(0, due)
        for done in range(1, due + 1):
            if stop is not None and stop():
                break
            idx = self.rng.integers(0, len(self.G), size=min(c.batch, len(self.G)))
            X, Y, G = self.X[idx], self.Y[idx], self.G[idx]
            adv = (G - G.mean()) / (G.std() + 1e-6)
            w = np.exp(np.clip(adv / c.temperature, -10, 10))
            Xw = X * w[:, None]
            A = X.T @ Xw + c.ridge * np.eye(N_FEATURES, dtype=np.float32)
            fit = np.linalg.solve(A, Xw.T @ Y).T
            self.weights["W"] = ((1 - c.step_size) * self.weights["W"]
                                 + c.step_size * fit).astype(np.float32)
            tell(done, due)
        std = np.maximum(np.exp(self.weights["log_std"]) * c.std_decay, c.min_std)
        self.weights["log_std"] = np.log(std).astype(np.float32)
        self._version += 1
        return {"train/replay_steps": float(len(self.G)), "train/std": float(std[0]),
                "losses/weight_norm": float(np.linalg.norm(self.weights["W"]))}

    def updates_for(self, episode_steps: int) -> int:
        return self.config.updates

    def policy_weights(self) -> dict[str, np.ndarray]:
        return {k: v.copy() for k, v in self.weights.items()}

    def save(self, folder: Path) -> None:
        from safetensors.numpy import save_file

        folder.mkdir(parents=True, exist_ok=True)
        save_file(self.weights, str(folder / "example.safetensors"))
        (folder / "example.json").write_text(json.dumps(
            {"version": self._version, "config": self.config.to_dict()}))

    def load(self, folder: Path) -> None:
        from safetensors.numpy import load_file

        self.weights = load_file(str(folder / "example.safetensors"))
        meta = json.loads((folder / "example.json").read_text())
        self._version = int(meta["version"])


def _policy(ctx: PolicyContext) -> ExamplePolicy:
    return ExamplePolicy(seed=ctx.seed)


def _learner(task: Task | str | None = None, preset: str | None = None, seed: int = 0,
             device: str | None = None,
             overrides: Mapping[str, str] | None = None) -> ExampleLearner:
    if device == "cuda":
        raise ValueError("the example agent trains with numpy, on the CPU only: use --device "
                         "cpu or auto")
    return ExampleLearner(ExampleConfig.preset(preset,
                                                **ExampleConfig.parse_overrides(overrides or {})),
                          seed=seed)


register_agent(AgentSpec("example", make_policy=_policy, make_learner=_learner,
                         description="linear-Gaussian policy + reward-weighted regression"))
