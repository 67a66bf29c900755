"""The car side of SAC+VAE: preprocess -> VAE encoder mean -> tanh-Gaussian actor.

Imports torch, numpy, this agent's networks and the shared preprocessing (``preprocess.Preprocess``,
so the car and the learner see the very same 40x40 view); no optimiser, replay or loss code.

State fed to the actor (L2D_FACTS, original code): encoder mean (20) + measured speed (m/s)
+ the last 5 controls, oldest first, each [steering, speed action, measured speed]; zeros
before the episode's first step. That history is the policy's recurrent state: ``act`` takes
it and returns the next one (:func:`next_history`), and the learner's replay builds each
record's history by the very same steps from the episode (``replay.control_history``). For
Task 1 the speed action is always 0 (``Task.speed_action`` records 0 for a task that does not
set speed), so the history the car saw is the one the learner rebuilds.

Exploration: the car collects training data by sampling the tanh-Gaussian. For the first
``random_episodes`` (learner config) it samples uniformly in [-1, 1] instead: the learner says
so with the one-element tensor ``explore.random`` (1.0: random) in the weights it sends, and
a policy that never got weights (version 0) is random as well. A random step still runs the
networks and throws the answer away, so the control period is the same in every episode.
``deterministic=True`` (evaluation) always drives the actor's mean, tanh(mu).

Latency: call ``torch.set_num_threads(1)`` in the car process (a 1-image forward gains
nothing from more threads, and the other cores serve the camera and the loop); this module
does not set it, since the trainer may share the process. Buffers are allocated once.
"""

from __future__ import annotations

import numpy as np
import torch

from ...preprocess import Preprocess
from ...tasks import Task
from ...tensor_spec import TensorSpec, spec_of
from ..base import Action, action_dim_of
from ..torch_utils import load_module_arrays, module_arrays
from .config import SACConfig
from .networks import CONTROL, HISTORY, VIEW, Actor, Encoder, Sizes

RANDOM_FLAG = "explore.random"  #: weights tensor: (1,) float32, 1.0 = act uniformly at random


def policy_modules(sizes: Sizes, seed: int = 0) -> tuple[Encoder, Actor]:
    """Encoder and actor with deterministic initial weights (torch's global RNG untouched)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return Encoder(sizes.latent), Actor(sizes)


def export_weights(encoder: Encoder, actor: Actor, random_actions: bool) -> dict[str, np.ndarray]:
    """The wire tensors: encoder.* and actor.* (float32 copies) + the exploration flag."""
    out = module_arrays({"encoder": encoder, "actor": actor})
    out[RANDOM_FLAG] = np.array([1.0 if random_actions else 0.0], np.float32)
    return out


def initial_history() -> np.ndarray:
    """(5, 3) float32 zeros: the controls "before" an episode's first step."""
    return np.zeros((HISTORY, CONTROL), np.float32)


def next_history(history: np.ndarray, steering: float, speed_action: float,
                 speed: float) -> np.ndarray:
    """The history after a step: the oldest control out, this step's appended (a new array:
    a state a caller holds never changes under it)."""
    step = np.array([[steering, speed_action, speed]], np.float32)
    return np.concatenate([history[1:], step])


class SACPolicy:
    """``act(image, speed, history) -> ((steering, speed_action), history)``, both actions
    in [-1, 1]; the state is the control history (``initial_history()`` at an episode start).
    """

    def __init__(self, task: Task | None = None, seed: int = 0, deterministic: bool = False,
                 name: str = "sac", sizes: Sizes | None = None) -> None:
        self.name = name
        self.version = 0
        self.deterministic = deterministic
        self.sizes = sizes or SACConfig().sizes(action_dim_of(task))
        self.encoder, self.actor = policy_modules(self.sizes, seed)
        self.encoder.eval()
        self.actor.eval()
        self.random_actions = True  #: no weights yet
        self.rng = np.random.default_rng(seed)
        self.pre = Preprocess()
        self._view = np.zeros((1, 1, VIEW, VIEW), np.float32)
        self._view_t = torch.from_numpy(self._view)
        #: the actor's input after the image: speed + the history it is given
        self._tail = np.zeros((1, 1 + HISTORY * CONTROL), np.float32)
        self._tail_t = torch.from_numpy(self._tail)

    # --- weights -----------------------------------------------------------------------------
    def spec(self) -> TensorSpec:
        return spec_of(export_weights(self.encoder, self.actor, True))

    def load_weights(self, tensors: dict[str, np.ndarray], version: int) -> None:
        """Copy validated wire tensors in (raises ValueError naming the first mismatch)."""
        load_module_arrays({"encoder": self.encoder, "actor": self.actor}, tensors,
                           self.spec(), "SAC")
        self.random_actions = bool(np.asarray(tensors[RANDOM_FLAG]).reshape(-1)[0] > 0.5)
        self.version = int(version)

    # --- driving -----------------------------------------------------------------------------
    def initial_state(self) -> np.ndarray:
        return initial_history()

    def _actor_input(self, image: np.ndarray, speed: float, history: np.ndarray
                     ) -> torch.Tensor:
        """(1, state_dim) SAC input: encoder mean of this frame, speed, history."""
        np.multiply(self.pre(image), np.float32(1.0 / 255.0), out=self._view[0, 0])
        self._tail[0, 0] = speed
        self._tail[0, 1:] = history.reshape(-1)
        return torch.cat([self.encoder.mean(self._view_t), self._tail_t], dim=1)

    def act(self, image: np.ndarray, speed: float, state: np.ndarray
            ) -> tuple[Action, np.ndarray]:
        with torch.inference_mode():
            mean, log_std = self.actor(self._actor_input(image, speed, state))
        mu = mean.numpy()[0].astype(np.float64)
        if self.deterministic:
            a = np.tanh(mu)
        elif self.random_actions:
            a = self.rng.uniform(-1.0, 1.0, size=mu.shape)
        else:
            a = np.tanh(mu + np.exp(log_std.numpy()[0]) * self.rng.standard_normal(mu.shape))
        steering = float(a[0])
        speed_action = float(a[1]) if self.sizes.action_dim > 1 else 0.0
        return (steering, speed_action), next_history(state, steering, speed_action, speed)
