"""Dreamer hyperparameters: one frozen dataclass, every field with its unit and source.

Sources: "paper" = the L2D paper (L2D_FACTS, "Dreamer"); "orig" = the original L2D code as
the facts file reports it; "v1" = Dreamer (Hafner et al. 2020), which L2D's code followed
where the paper is silent; "ours" = our choice, with the reason.

Presets (``DreamerConfig.preset(name)``):

- ``cpu`` (the default): trains on a 2-core laptop in about the time the car drives. It keeps
  the paper's state sizes and heads but narrows the convolutions, samples fewer, shorter
  sequences and scales the updates to the data collected; numbers in ``_PRESETS``.
- ``paper``: the paper's spec (batch 50 x 50, conv depth 32, 100 updates per episode), for a
  GPU workstation (``device="auto"`` uses CUDA when torch sees it) or for reference timings.

Network sizes differ between presets, so the car must build its policy with the trainer's
preset (``L2D_MODEL_PRESET`` in ``myconfig.py``); a mismatch is refused by the car with the
tensor that does not fit.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..base import DEVICES, AgentConfig
from .networks import Sizes

_PRESETS: dict[str, dict] = {
    "paper": {},
    # cpu (bench updates, 2 cores): the paper preset's update is ~5-6 s; depth 16 + embed 256
    # + 16 x 32 sequences + hidden 200 + 256 imagination starts bring it to 0.46 s (an avx2
    # EPYC, fp32, 2 threads; an avx512_bf16 one with bf16 convs: about the same). 0.08 updates
    # per driving step (50..80 per episode) prices a full 1000-step episode at 80 updates,
    # ~37 s, under its 50 s of driving.
    "cpu": {"depth": 16, "embed": 256, "batch_size": 16, "seq_len": 32, "hidden": 200,
            "imag_starts": 256, "train_ratio": 0.08, "min_updates": 50, "max_updates": 80,
            "random_episodes": 3, "actor_init_std": 1.0, "actor_entropy": 3e-3},
}


@dataclass(frozen=True)
class DreamerConfig(AgentConfig):
    PRESETS = _PRESETS
    DEFAULT_PRESET = "cpu"
    LABEL = "Dreamer"

    # --- networks (paper)
    stoch: int = 30
    """Stochastic state, units (paper)."""
    deter: int = 200
    """GRU deterministic state, units (paper)."""
    hidden: int = 300
    """MLP width of the world model, reward, value and actor, units (paper)."""
    depth: int = 32
    """Conv width multiplier: encoder channels depth x (1, 2, 4, 8) (orig: 32-64-128-256)."""
    embed: int = 1024
    """Image embedding, units (paper: "conv encoder to 1024")."""
    reward_layers: int = 3
    value_layers: int = 3
    actor_layers: int = 4
    """Hidden layers of the reward (3), value (3) and actor (4) MLPs (paper)."""

    # --- world model training (paper + v1)
    batch_size: int = 50
    """Sequences per update (orig)."""
    seq_len: int = 50
    """Steps per sequence (orig)."""
    free_nats: float = 3.0
    """KL below this many nats costs nothing (orig)."""
    kl_scale: float = 1.0
    """KL weight (v1)."""
    cont_scale: float = 10.0
    """Weight of the continue (not-disengaged) loss (v1's pcont_scale)."""
    model_lr: float = 6e-4
    actor_lr: float = 8e-5
    value_lr: float = 8e-5
    """Adam learning rates (paper)."""
    adam_eps: float = 1e-5
    """Adam epsilon (ours: the paper gives none; v1's code used 1e-4 in places, 1e-5 is
    torch/Keras practice for these learning rates)."""
    grad_clip: float = 100.0
    """Gradient-norm clip of every optimiser (paper)."""

    # --- behaviour learning (paper)
    horizon: int = 15
    """Imagination steps (orig)."""
    imag_starts: int | None = None
    """Posterior states imagination starts from, drawn from the batch's (None: all of them,
    as v1). Ours for ``cpu``: imagination's MLP passes over every start state cost more than
    the whole world-model update; a random subset of them halves that."""
    gamma: float = 0.99
    lam: float = 0.95
    """Discount and lambda of the lambda-returns (orig)."""
    actor_init_std: float = 5.0
    """Std of the actor's Gaussian (before tanh) at initialisation (v1: 5). Ours for ``cpu``:
    1, so the actions imagination samples follow the mean the car drives; with 5 they are
    near-random +-1 steering whatever the mean."""
    actor_entropy: float = 0.0
    """Scale of the actor's entropy bonus (0: none, Dreamer v1 and the paper). The entropy is
    the tanh-squashed Gaussian's, estimated by each imagined sample's -log pi (its Jacobian
    term grows without bound as the mean sinks into tanh's flat tails, so the bonus pulls a
    saturating actor back), and the returns it is weighed against are divided by
    max(1, their 5-95 percentile range), tracked with ``return_range_decay`` (DreamerV3's
    normalisation). Ours for ``cpu``: 3e-3, issue 25's fix. Without a bonus the steering
    mean sinks into tanh's flat tails (slope 2e-4) and a run can end 20-38 episodes in a row
    off one bend; DreamerV3's 3e-4 (its entropy is an action-space Gaussian's) still let
    two of nine Track 1 runs end 11 and 14 episodes in a row at one spot with the mean at
    -4.9 of its +-5 bound, where the bound's own tanh passes 1/25 of the pull on; 3e-3 pulls
    it out (README, "When Dreamer's actor saturates")."""
    return_range_decay: float = 0.99
    """EMA decay of the lambda-returns' 5-95 percentile range (DreamerV3: 0.99)."""
    expl_noise: float = 0.3
    """Std of the Gaussian noise the car adds to the actor's mode while collecting (orig)."""
    random_episodes: int = 5
    """Episodes driven with uniform random actions first (orig: 5-6 seed episodes)."""

    # --- how much to train
    updates_per_episode: int = 100
    """Updates after each episode, whatever its length (paper). Ignored with ``train_ratio``."""
    train_ratio: float | None = None
    """Updates per driving step of the episode just added (ours, for ``cpu``): the data
    decides the work, so a 60-step crash costs seconds and a full lap pays for itself."""
    min_updates: int = 0
    max_updates: int | None = None
    """Bounds on the updates of one episode under ``train_ratio`` (ours)."""
    replay_capacity: int = 200_000
    """Replay size, steps (ours: every paper run fits; 1.6 kB a step, 320 MB)."""

    # --- compute
    conv_precision: str = "auto"
    """"fp32", "bf16" (autocast of encoder and decoder convs, channels-last) or "auto" (bf16
    where the CPU has AVX512-BF16/AMX; fp32 on CUDA). The RSSM and heads stay float32."""
    imag_precision: str = "auto"
    """Imagination's matrix products (actor, dynamics, reward, continue and target value over
    ``horizon`` steps): "fp32", "bf16" (autocast; the recurrent state and the returns are
    kept float32 between steps) or "auto" (bf16 on a CPU with AVX512-BF16/AMX). Ours: on the
    2-core EPYC we measured, 256 starts x 15 steps took 208 ms in fp32 and 146 ms in bf16."""
    device: str = "auto"
    """"cpu", "cuda" or "auto" (CUDA when torch sees it). The car always runs on the CPU."""

    def __post_init__(self) -> None:
        for name in ("stoch", "deter", "hidden", "depth", "embed", "batch_size", "seq_len",
                     "horizon", "replay_capacity", "actor_layers"):
            if getattr(self, name) < 1:
                raise ValueError(f"DreamerConfig.{name} must be >= 1, got {getattr(self, name)}")
        for name in ("conv_precision", "imag_precision"):
            if getattr(self, name) not in ("auto", "fp32", "bf16"):
                raise ValueError(f"DreamerConfig.{name} must be 'auto', 'fp32' or 'bf16', "
                                 f"got {getattr(self, name)!r}")
        if self.device not in DEVICES:
            raise ValueError(f"DreamerConfig.device must be 'auto', 'cpu' or 'cuda', got "
                             f"{self.device!r}")
        if self.train_ratio is not None and self.train_ratio <= 0:
            raise ValueError(f"DreamerConfig.train_ratio must be > 0 or None, got "
                             f"{self.train_ratio}")
        if self.actor_entropy < 0 or not 0 <= self.return_range_decay < 1:
            raise ValueError("DreamerConfig: actor_entropy must be >= 0 and "
                             "return_range_decay in [0, 1)")
        if self.actor_init_std <= 0:
            raise ValueError(f"DreamerConfig.actor_init_std must be > 0, got "
                             f"{self.actor_init_std}")
        if not (0 < self.gamma <= 1 and 0 <= self.lam <= 1):
            raise ValueError("DreamerConfig: gamma must be in (0, 1] and lam in [0, 1]")

    def sizes(self, action_dim: int) -> Sizes:
        return Sizes(stoch=self.stoch, deter=self.deter, hidden=self.hidden, depth=self.depth,
                     embed=self.embed, actor_layers=self.actor_layers, action_dim=action_dim)

    def updates_for(self, episode_steps: int) -> int:
        if self.train_ratio is None:
            return self.updates_per_episode
        n = max(self.min_updates, round(self.train_ratio * episode_steps))
        return n if self.max_updates is None else min(n, self.max_updates)
