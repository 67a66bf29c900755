"""SAC+VAE networks (torch, float32, CPU): VAE encoder/decoder, tanh-Gaussian actor, twin critic.

Architecture from L2D_FACTS ("SAC+VAE"): encoder conv 3x3 16 ch stride 2, two conv 3x3 32 ch
stride 1, a linear layer to the mean and log-variance of a ``latent``-d state; a mirrored
decoder (linear + three transposed convs); ReLU everywhere; actor and twin critic MLPs of
``hidden`` x ``layers`` with ReLU. The paper gives no padding: we use none ("valid" convs:
40 -> 19 -> 17 -> 15), the cheapest choice, and the decoder mirrors it exactly (15 -> 17 ->
19 -> 40).

The car's policy imports this module, so it holds no optimiser, replay or loss code.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
from torch import nn

from ..torch_utils import mlp as shared_mlp

VIEW = 40  #: side of the preprocessed grayscale view (preprocess.Preprocess)
HISTORY = 5  #: past control steps in the SAC input (original code)
CONTROL = 3  #: values per past step: steering, speed command, measured speed (original code)
LOG_STD_MIN, LOG_STD_MAX = -5.0, 2.0  #: actor log-std bounds (CleanRL / SB3 convention)

_CONV_OUT = 15  #: spatial side after the three valid convs
_CONV_CH = 32


@dataclass(frozen=True)
class Sizes:
    """Network sizes shared by the car's policy and the learner (they fix the weights spec);
    ``SACConfig.sizes`` makes them, the one place their values are set."""

    latent: int  #: VAE state size
    hidden: int  #: MLP width
    layers: int  #: MLP hidden layers
    action_dim: int  #: 1: steering only (Task 1); 2: steering + speed (Task 3)

    @property
    def state_dim(self) -> int:
        """SAC input: encoder mean + measured speed + control history (20 + 1 + 15)."""
        return self.latent + 1 + HISTORY * CONTROL


def mlp(n_in: int, n_out: int, hidden: int, layers: int) -> nn.Sequential:
    """ReLU MLPs (paper)."""
    return shared_mlp(n_in, n_out, hidden, layers, nn.ReLU)


class Encoder(nn.Module):
    """(B, 1, 40, 40) float in [0, 1] -> mean and log-variance, each (B, latent)."""

    def __init__(self, latent: int) -> None:
        super().__init__()
        self.latent = latent
        self.convs = nn.Sequential(
            nn.Conv2d(1, 16, 3, stride=2), nn.ReLU(),
            nn.Conv2d(16, _CONV_CH, 3, stride=1), nn.ReLU(),
            nn.Conv2d(_CONV_CH, _CONV_CH, 3, stride=1), nn.ReLU(),
            nn.Flatten())
        self.head = nn.Linear(_CONV_CH * _CONV_OUT * _CONV_OUT, 2 * latent)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_var = self.head(self.convs(x)).chunk(2, dim=1)
        return mean, log_var

    def mean(self, x: torch.Tensor) -> torch.Tensor:
        """The mean only (the SAC input), without computing the log-variance rows."""
        w, b = self.head.weight[: self.latent], self.head.bias[: self.latent]
        return nn.functional.linear(self.convs(x), w, b)


class Decoder(nn.Module):
    """(B, latent) -> (B, 1, 40, 40) reconstruction (unbounded; compared to [0, 1] pixels)."""

    def __init__(self, latent: int) -> None:
        super().__init__()
        self.grid = (_CONV_CH, _CONV_OUT, _CONV_OUT)  #: fc output, as a feature map
        self.fc = nn.Linear(latent, _CONV_CH * _CONV_OUT * _CONV_OUT)
        self.deconvs = nn.Sequential(
            nn.ReLU(),
            nn.ConvTranspose2d(_CONV_CH, _CONV_CH, 3, stride=1), nn.ReLU(),
            nn.ConvTranspose2d(_CONV_CH, 16, 3, stride=1), nn.ReLU(),
            nn.ConvTranspose2d(16, 1, 3, stride=2, output_padding=1))

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.deconvs(self.fc(z).view(-1, *self.grid))


class Actor(nn.Module):
    """state (B, state_dim) -> mean and log-std (B, action_dim) of the pre-tanh Gaussian."""

    def __init__(self, sizes: Sizes) -> None:
        super().__init__()
        self.net = mlp(sizes.state_dim, 2 * sizes.action_dim, sizes.hidden, sizes.layers)

    def forward(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, log_std = self.net(state).chunk(2, dim=1)
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def sample(self, state: torch.Tensor, generator: torch.Generator | None = None
               ) -> tuple[torch.Tensor, torch.Tensor]:
        """Reparameterised tanh-Gaussian sample and its log-probability (B,) (SAC paper,
        appendix C: the tanh change of variables, in the numerically stable softplus form)."""
        mean, log_std = self(state)
        eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
        u = mean + log_std.exp() * eps
        log_prob = (-0.5 * eps.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(1)
        # log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))
        log_prob = log_prob - (2.0 * (math.log(2.0) - u - nn.functional.softplus(-2.0 * u))
                               ).sum(1)
        return torch.tanh(u), log_prob


class TwinCritic(nn.Module):
    """(state, action) -> Q1, Q2, each (B,)."""

    def __init__(self, sizes: Sizes) -> None:
        super().__init__()
        n_in = sizes.state_dim + sizes.action_dim
        self.q1 = mlp(n_in, 1, sizes.hidden, sizes.layers)
        self.q2 = mlp(n_in, 1, sizes.hidden, sizes.layers)

    def forward(self, state: torch.Tensor, action: torch.Tensor
                ) -> tuple[torch.Tensor, torch.Tensor]:
        x = torch.cat([state, action], dim=1)
        return self.q1(x).squeeze(1), self.q2(x).squeeze(1)
