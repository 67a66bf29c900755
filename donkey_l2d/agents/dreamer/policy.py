"""The car side of Dreamer: preprocess -> encoder -> one RSSM filter step -> actor.

Only the encoder, the RSSM's filter half (``img_in``, ``cell``, ``obs_out``) and the actor
travel to the car; no decoder, prior, value, reward head, replay or optimiser.

Per frame: h_t = GRU(h_{t-1}, [z_{t-1}, a_{t-1}]); z_t ~ q(z_t | h_t, embed(o_t), speed_t);
a_t = tanh(actor mean). That state (h, z, a) is the policy's recurrent state: zero at an
episode's start (:func:`zero_state`, which the learner's filter starts each sequence from
too), passed to ``act`` and returned by it for the next step. Collecting data, the car
adds Gaussian noise of std ``explore.noise`` to the action and clips it (orig: 0.3); for the
first episodes the learner sets ``explore.random`` and the car acts uniformly at random,
still running the networks so the control period does not change. ``deterministic=True``
(evaluation) uses the posterior mean and the actor's mode, no noise.

Call ``torch.set_num_threads(1)`` in the car process (a one-frame step gains nothing from
more threads); the buffers are allocated once.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
import torch

from ...preprocess import Preprocess
from ...tasks import Task
from ...tensor_spec import TensorSpec, spec_of
from ..base import Action, action_dim_of
from ..torch_utils import load_module_arrays, module_arrays
from .config import DreamerConfig
from .networks import RSSM, VIEW, Actor, Encoder, Sizes

RANDOM_FLAG = "explore.random"  #: (1,) float32, 1.0 = act uniformly at random
NOISE = "explore.noise"  #: (1,) float32, std of the exploration noise
CAR_RSSM = ("img_in", "cell", "obs_out")  #: the RSSM modules the car needs
PREPROCESS = Preprocess(crop_top=0, size=VIEW)  #: full frame, 40x40 grayscale (orig Dreamer)


def policy_modules(sizes: Sizes, seed: int = 0) -> tuple[Encoder, RSSM, Actor]:
    """Encoder, RSSM and actor with deterministic initial weights (global RNG untouched)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        return Encoder(sizes.depth, sizes.embed), RSSM(sizes), Actor(sizes)


def car_modules(encoder: Encoder, rssm: RSSM, actor: Actor) -> dict[str, torch.nn.Module]:
    """What the car drives with, by wire prefix."""
    return {"encoder": encoder, **{f"rssm.{n}": getattr(rssm, n) for n in CAR_RSSM},
            "actor": actor}


def export_weights(encoder: Encoder, rssm: RSSM, actor: Actor, random_actions: bool,
                   noise: float) -> dict[str, np.ndarray]:
    out = module_arrays(car_modules(encoder, rssm, actor))
    out[RANDOM_FLAG] = np.array([1.0 if random_actions else 0.0], np.float32)
    out[NOISE] = np.array([noise], np.float32)
    return out


class DreamerState(NamedTuple):
    """The RSSM state after a step and the action taken on it (what the next step needs)."""

    h: torch.Tensor  #: (B, deter) GRU state
    z: torch.Tensor  #: (B, stoch) stochastic state
    a: torch.Tensor  #: (B, action_dim) the previous action


def zero_state(sizes: Sizes, batch: int = 1, device: torch.device | str = "cpu"
               ) -> DreamerState:
    """Every episode (and every sequence the learner filters) starts from zeros."""
    return DreamerState(torch.zeros(batch, sizes.deter, device=device),
                        torch.zeros(batch, sizes.stoch, device=device),
                        torch.zeros(batch, sizes.action_dim, device=device))


def clean_speed(speed: float) -> float:
    """Measured speed as the networks see it: NaN (no odometry) reads as 0."""
    return float(speed) if math.isfinite(speed) else 0.0


class DreamerPolicy:
    """``act(image, speed, state) -> ((steering, speed_action), state)``, both actions in
    [-1, 1]; the state is a :class:`DreamerState`."""

    def __init__(self, task: Task | None = None, seed: int = 0, deterministic: bool = False,
                 name: str = "dreamer", sizes: Sizes | None = None) -> None:
        self.name = name
        self.version = 0
        self.deterministic = deterministic
        self.sizes = s = sizes or DreamerConfig().sizes(action_dim_of(task))
        self.encoder, self.rssm, self.actor = policy_modules(s, seed)
        for m in (self.encoder, self.rssm, self.actor):
            m.eval()
        self.random_actions = True
        self.noise = 0.3
        self.rng = np.random.default_rng(seed)
        self.gen = torch.Generator().manual_seed(seed)
        self._view = np.zeros((1, 1, VIEW, VIEW), np.float32)
        self._view_t = torch.from_numpy(self._view)
        self._speed = torch.zeros(1, 1)

    # --- weights -----------------------------------------------------------------------------
    def spec(self) -> TensorSpec:
        return spec_of(export_weights(self.encoder, self.rssm, self.actor, True, 0.0))

    def load_weights(self, tensors: dict[str, np.ndarray], version: int) -> None:
        """Copy validated wire tensors in (raises ValueError naming the first mismatch)."""
        load_module_arrays(car_modules(self.encoder, self.rssm, self.actor), tensors,
                           self.spec(), "Dreamer", hint=" (is the car's L2D_MODEL_PRESET the "
                           "trainer's preset?)")
        self.random_actions = bool(np.asarray(tensors[RANDOM_FLAG]).reshape(-1)[0] > 0.5)
        self.noise = float(np.asarray(tensors[NOISE]).reshape(-1)[0])
        self.version = int(version)

    # --- driving -----------------------------------------------------------------------------
    def initial_state(self) -> DreamerState:
        return zero_state(self.sizes)

    def act(self, image: np.ndarray, speed: float, state: DreamerState
            ) -> tuple[Action, DreamerState]:
        np.multiply(PREPROCESS(image), np.float32(1.0 / 255.0), out=self._view[0, 0])
        self._view -= np.float32(0.5)
        self._speed[0, 0] = clean_speed(speed)
        with torch.inference_mode():
            obs = torch.cat([self.encoder(self._view_t), self._speed], 1)
            h = self.rssm.deter_step(state.z, state.a, state.h)
            mean, std = self.rssm.posterior(h, obs)
            z = mean if self.deterministic else (
                mean + std * torch.randn(mean.shape, generator=self.gen))
            a = self.actor.mode(torch.cat([z, h], 1)).numpy()[0].astype(np.float64)
        if self.random_actions and not self.deterministic:
            a = self.rng.uniform(-1.0, 1.0, size=a.shape)
        elif not self.deterministic and self.noise > 0:
            a = np.clip(a + self.noise * self.rng.standard_normal(a.shape), -1.0, 1.0)
        taken = torch.from_numpy(a.astype(np.float32)).view(1, -1)
        steering = float(a[0])
        action = (steering, float(a[1]) if self.sizes.action_dim > 1 else 0.0)
        return action, DreamerState(h, z, taken)
