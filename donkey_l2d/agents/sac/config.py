"""SAC+VAE hyperparameters: one frozen dataclass, every field with its unit and source.

Sources: "paper" = the L2D paper (L2D_FACTS, "SAC+VAE"); "orig" = the
original L2D code, as the facts file reports it; "ours" = our choice, with the reason.

Presets (``SACConfig.preset(name)``):

- ``paper`` (the default): the paper's spec; what the paper leaves open is filled in below.
- ``fast``: the same networks and update count (so the same weights spec on the car and the
  same training time), aimed at fewer driving steps: one random episode instead of two, Adam
  at 3e-4 and target networks at tau 0.01, so values propagate faster from the few
  transitions of the first episodes, and SAC-AE's initial temperature 0.1 instead of the
  original code's 1; see ``_PRESETS`` for the evidence.

Network sizes are fields so the config records them, but every preset keeps the paper's
sizes: the car builds its policy without a preset and validates weights against that spec.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..base import DEVICES, AgentConfig
from .networks import Sizes

_PRESETS: dict[str, dict] = {
    "paper": {},
    # fast: fewer driving steps in the sim. 3e-4 is the SAC paper's (Haarnoja et al. 2018)
    # and SB3's lr; tau 0.01 and the starting temperature 0.1 are SAC-AE's; the first
    # episode is random anyway (no weights yet), a second random one costs ~60 driving steps.
    # Driving steps before the first 1000-return episode (sim, Track 1, Task 1; runner = the
    # MQTT loop, env = the same MDP through L2DEnv):
    #   paper: runner seed 0: 387; env seeds 1-4: 2239, 363, 488, 298       (median 387)
    #   fast:  runner seed 0: 1379; env seeds 0-4: 342, 58, 765, 172, 208    (median 275)
    # a small sample with a wide spread: a hint, not a proven win.
    "fast": {"lr": 3e-4, "alpha_lr": 3e-4, "tau": 0.01, "encoder_tau": 0.01,
             "random_episodes": 1, "init_alpha": 0.1},
}


@dataclass(frozen=True)
class SACConfig(AgentConfig):
    PRESETS = _PRESETS
    DEFAULT_PRESET = "paper"
    LABEL = "SAC"

    # --- networks (fixed by the car's weights spec; paper) ---------------------------------
    latent: int = 20
    """VAE state size, units (paper)."""
    hidden: int = 64
    """MLP width of actor and critics, units (paper; the original code also used 64)."""
    layers: int = 2
    """MLP hidden layers of actor and critics (paper; the original code used 3)."""

    # --- SAC (paper) -------------------------------------------------------------------------
    gamma: float = 0.99
    """Discount per control step (paper)."""
    tau: float = 0.005
    """Polyak rate of the target critics, per update (paper)."""
    encoder_tau: float = 0.005
    """Polyak rate of the target encoder, per update (orig kept an EMA target encoder; rate
    not reported: ours = ``tau``, so target encoder and target critics age together)."""
    target_entropy: float | None = None
    """Entropy target, nats. None = -action_dim (paper: -2 for its 2-d action; Task 1 here
    has a 1-d action (steering) and gets -1, Task 3 gets -2)."""
    init_alpha: float = 1.0
    """Initial temperature (not in the paper; orig: log(alpha) starts at 0, so alpha = 1, and
    moves at the networks' 1e-4; ari-viitala/RLDonkeyCar, models/ae_sac.py). Adam moves
    log(alpha) by at most ~1e-4 an update, 0.06 an episode of 600, so alpha is still >= 0.5
    after 10 episodes: the paper's SAC explores for longer than one started at SAC-AE's 0.1
    (the ``fast`` preset's). Measured in the sim (room
    look, Track 1, Task 1): driving steps to the first full episode, seeds 0 / 1 / 2: 650 / 120
    / 695 at 0.1, 1339 / 1593 / 2992 at 1; real car 4.4k (1.9k-7.7k)."""
    lr: float = 1e-4
    """Adam learning rate of encoder, decoder, actor and critics (paper: all networks)."""
    alpha_lr: float = 1e-4
    """Adam learning rate of log(alpha) (ours: the paper's "all networks" rate)."""
    batch_size: int = 128
    """Transitions per update (paper)."""
    reward_scale: float = 1.0
    """Multiplies the task reward before it enters the critic target (not in the paper;
    ours: 1, the raw +1/-10 of Task 1, Q up to 1/(1-gamma) = 100)."""

    # --- how much to train (paper + ours) ------------------------------------------------------
    updates_per_episode: int = 600
    """Updates after each episode, whatever its length (paper). Ignored when ``utd_ratio``
    is set."""
    utd_ratio: float | None = None
    """Updates per driving step of the episode just added, the alternative to the fixed
    count (ours; default None = the paper's fixed 600: its high replay ratio on the short
    early episodes (600 updates for ~60-100 steps) is what learned within ~400 driving steps
    in most of our sim runs, and its cost is bounded: 600 x 0.06 s = 36 s per episode)."""
    min_updates: int = 0
    """With ``utd_ratio``: at least this many updates after any episode (ours)."""
    random_episodes: int = 2
    """Episodes driven with uniform random actions before the policy drives (not in the paper;
    ours: 2; Dreamer's original used 5-6 seed episodes. Random steering leaves the sim's
    Track 1 after 50-110 steps, so 2 episodes cost ~150 driving steps and show the VAE the
    track at many angles; 0 lets the untrained actor, a wide tanh-Gaussian, drive first)."""
    replay_capacity: int = 100_000
    """Replay size, steps (ours: more than any paper run drove, ~1.6 kB a step: 160 MB)."""

    # --- VAE (ours; the paper gives no weights) ----------------------------------------------
    vae_beta: float = 1.0
    """KL weight of the VAE loss (ours: 1, the plain VAE evidence lower bound)."""
    vae_weight: float = 1.0
    """Weight of the VAE loss against the critic loss on the shared encoder (ours)."""
    encoder_loss: str = "vae"
    """"vae": the encoder learns from the VAE loss and the critic loss (paper + ours);
    "critic": from the critic loss only, no decoder (SAC from pixels, the baseline that failed
    in the paper's simulator)."""
    critic_grad_to_encoder: bool = True
    """Does the critic loss train the encoder? (paper: unspecified; ours: yes, as SAC-AE, the
    design this follows: the critic shapes the state toward what predicts return, and it costs
    nothing extra since the VAE loss backpropagates through the encoder anyway). The actor's
    gradient never reaches the encoder (paper)."""

    # --- compute -----------------------------------------------------------------------------
    conv_precision: str = "auto"
    """Learner convolutions: "fp32", "bf16" (autocast, channels-last activations) or "auto"
    (bf16 where the CPU has AVX512-BF16 or AMX, else fp32). Ours: bf16 convs cut an update by
    about a third on a 2-core avx512_bf16 AMD EPYC; the encoder's linear head, the SAC
    networks, the losses and the optimiser states stay float32. The car always runs fp32."""
    device: str = "auto"
    """"cpu", "cuda" or "auto" (CUDA when torch sees it). The car always runs on the CPU."""

    def __post_init__(self) -> None:
        if self.device not in DEVICES:
            raise ValueError(f"SACConfig.device must be 'auto', 'cpu' or 'cuda', got "
                             f"{self.device!r}")
        if self.encoder_loss not in ("vae", "critic"):
            raise ValueError(f"SACConfig.encoder_loss must be 'vae' or 'critic', got "
                             f"{self.encoder_loss!r}")
        if self.conv_precision not in ("auto", "fp32", "bf16"):
            raise ValueError(f"SACConfig.conv_precision must be 'auto', 'fp32' or 'bf16', got "
                             f"{self.conv_precision!r}")
        if self.encoder_loss == "critic" and not self.critic_grad_to_encoder:
            raise ValueError("SACConfig: encoder_loss='critic' trains the encoder through the "
                             "critic only; it needs critic_grad_to_encoder=True")
        for name in ("batch_size", "replay_capacity", "latent", "hidden"):
            if getattr(self, name) < 1:
                raise ValueError(f"SACConfig.{name} must be >= 1, got {getattr(self, name)}")
        if not (0.0 < self.tau <= 1.0 and 0.0 < self.encoder_tau <= 1.0):
            raise ValueError(f"SACConfig: tau and encoder_tau must be in (0, 1], got "
                             f"{self.tau}, {self.encoder_tau}")
        if self.utd_ratio is not None and self.utd_ratio <= 0:
            raise ValueError(f"SACConfig.utd_ratio must be > 0 or None, got {self.utd_ratio}")

    def sizes(self, action_dim: int) -> Sizes:
        return Sizes(latent=self.latent, hidden=self.hidden, layers=self.layers,
                     action_dim=action_dim)

    def updates_for(self, episode_steps: int) -> int:
        """Updates ``train(None)`` runs after an episode of ``episode_steps`` steps."""
        if self.utd_ratio is None:
            return self.updates_per_episode
        return max(self.min_updates, round(self.utd_ratio * episode_steps))
