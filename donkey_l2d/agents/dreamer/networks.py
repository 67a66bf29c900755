"""Dreamer's networks (torch): conv encoder/decoder, the RSSM, the actor and the value/reward
heads. The car imports this module for its policy, so it holds no optimiser or loss code.

Shapes (L2D_FACTS "Dreamer"; depth d = 32 in the paper):

- Encoder: (B, 1, 40, 40) in [-0.5, 0.5] -> four 4x4 stride-2 convs, padding 1 (d, 2d, 4d, 8d
  channels; 40 -> 20 -> 10 -> 5 -> 2, so 8d x 2 x 2 = 1024 for d = 32), ReLU, then a linear
  layer to ``embed``. The measured speed (m/s) joins the embedding: the posterior sees it.
- Decoder (mirror): linear from the model state to 32d, then transposed convs 5x5 (1 -> 5),
  4x4 stride 2 (5 -> 10 -> 20 -> 40), ReLU; the mean of a unit-variance Gaussian per pixel.
- RSSM: h_t = GRU(h_{t-1}, MLP([z_{t-1}, a_{t-1}])); prior p(z_t | h_t); posterior
  q(z_t | h_t, embed_t, speed_t); diagonal Gaussians, std = softplus + 0.1 (v1), ELU MLPs.
- Heads on the model state s = [z, h] only (v1): value(s); reward(s') and continue(s') of
  the state s' an action leads to (learner.py), so an action acts on them only through the
  dynamics. (A first version fed the action to the reward and continue heads too; its actor
  found their extrapolation and steered hard into the edge, episode after episode.)
- Actor: tanh-Gaussian, mean 5 tanh(mu / 5), std softplus(x + c) + 1e-4 with c chosen so
  the initial std is ``init_std`` (v1: 5; the car drives the mode and ignores the std).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..torch_utils import mlp as shared_mlp

VIEW = 40  #: side of the preprocessed grayscale view (full frame, orig Dreamer)
MIN_STD = 0.1  #: of the RSSM's Gaussians (v1)
ACTOR_MEAN_SCALE = 5.0
ACTOR_MIN_STD = 1e-4


@dataclass(frozen=True)
class Sizes:
    """Network sizes shared by the car's policy and the learner (they fix the weights spec);
    ``DreamerConfig.sizes`` makes them, the one place their values are set."""

    stoch: int
    deter: int
    hidden: int
    depth: int
    embed: int
    actor_layers: int
    action_dim: int  #: 1: steering (Task 1); 2: steering + speed (Task 3)

    @property
    def feat(self) -> int:
        return self.stoch + self.deter


def mlp(n_in: int, n_out: int, hidden: int, layers: int) -> nn.Sequential:
    """ELU MLPs (v1)."""
    return shared_mlp(n_in, n_out, hidden, layers, nn.ELU)


class Encoder(nn.Module):
    def __init__(self, depth: int, embed: int) -> None:
        super().__init__()
        d = depth
        self.convs = nn.Sequential(
            nn.Conv2d(1, d, 4, 2, 1), nn.ReLU(), nn.Conv2d(d, 2 * d, 4, 2, 1), nn.ReLU(),
            nn.Conv2d(2 * d, 4 * d, 4, 2, 1), nn.ReLU(), nn.Conv2d(4 * d, 8 * d, 4, 2, 1),
            nn.ReLU(), nn.Flatten())
        self.head = nn.Linear(8 * d * 4, embed)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.convs(x))


class Decoder(nn.Module):
    def __init__(self, feat: int, depth: int) -> None:
        super().__init__()
        d = depth
        self.fc = nn.Linear(feat, 32 * d)
        self.deconvs = nn.Sequential(
            nn.ConvTranspose2d(32 * d, 4 * d, 5, 2), nn.ReLU(),
            nn.ConvTranspose2d(4 * d, 2 * d, 4, 2, 1), nn.ReLU(),
            nn.ConvTranspose2d(2 * d, d, 4, 2, 1), nn.ReLU(),
            nn.ConvTranspose2d(d, 1, 4, 2, 1))

    def first_map(self, feat: torch.Tensor) -> torch.Tensor:
        """fc and the first transposed conv, (B, 4d, 5, 5). That conv sees a 1 x 1 input, so
        it is one matrix product with its own weights (B x 32d by 32d x 4d*25): the same
        numbers, 4x faster forward + backward than the conv kernel on a CPU."""
        first = self.deconvs[0]
        assert isinstance(first, nn.ConvTranspose2d) and first.bias is not None
        k = first.kernel_size
        bias = first.bias.repeat_interleave(k[0] * k[1])
        out = torch.addmm(bias, self.fc(feat), first.weight.flatten(1))
        return out.view(feat.shape[0], first.out_channels, *k)

    def forward(self, feat: torch.Tensor) -> torch.Tensor:
        return self.deconvs[1:](self.first_map(feat))


def gaussian(stats: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    mean, raw = stats.chunk(2, dim=-1)
    return mean, F.softplus(raw) + MIN_STD


class RSSM(nn.Module):
    """The recurrent state-space model; the car uses ``img_in``, ``cell`` and ``obs_out``."""

    def __init__(self, s: Sizes) -> None:
        super().__init__()
        self.s = s
        self.img_in = nn.Sequential(nn.Linear(s.stoch + s.action_dim, s.hidden), nn.ELU())
        self.cell = nn.GRUCell(s.hidden, s.deter)
        self.img_out = nn.Sequential(nn.Linear(s.deter, s.hidden), nn.ELU(),
                                     nn.Linear(s.hidden, 2 * s.stoch))
        self.obs_out = nn.Sequential(nn.Linear(s.deter + s.embed + 1, s.hidden), nn.ELU(),
                                     nn.Linear(s.hidden, 2 * s.stoch))

    def deter_step(self, z: torch.Tensor, a: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
        return self.cell(self.img_in(torch.cat([z, a], -1)), h)

    def prior(self, h: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return gaussian(self.img_out(h))

    def posterior(self, h: torch.Tensor, obs_embed: torch.Tensor
                  ) -> tuple[torch.Tensor, torch.Tensor]:
        """``obs_embed``: the image embedding with the speed appended, (B, embed + 1)."""
        return gaussian(self.obs_out(torch.cat([h, obs_embed], -1)))

    def posterior_inputs(self, obs_embed: torch.Tensor) -> torch.Tensor:
        """The observation's half of the posterior's first layer, for every step of a batch
        of sequences at once: filtering them in training, only the ``h`` half has to wait
        for the recurrence (one large matrix product instead of one small one a step)."""
        first = self.obs_out[0]
        assert isinstance(first, nn.Linear)
        return F.linear(obs_embed, first.weight[:, self.s.deter :], first.bias)

    def posterior_from(self, h: torch.Tensor, pre: torch.Tensor
                       ) -> tuple[torch.Tensor, torch.Tensor]:
        """``posterior(h, obs_embed)`` given ``pre = posterior_inputs(obs_embed)``."""
        first = self.obs_out[0]
        assert isinstance(first, nn.Linear)
        return gaussian(self.obs_out[1:](pre + F.linear(h, first.weight[:, : self.s.deter])))


class Actor(nn.Module):
    def __init__(self, s: Sizes, init_std: float = 5.0) -> None:
        super().__init__()
        self.net = mlp(s.feat, 2 * s.action_dim, s.hidden, s.actor_layers)
        self.set_init_std(init_std)

    def set_init_std(self, init_std: float) -> None:
        """The std offset is a constant, not a weight: the learner sets it from its config."""
        self._raw_init_std = math.log(math.expm1(init_std))

    def forward(self, feat: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, raw = self.net(feat).chunk(2, dim=-1)
        mean = ACTOR_MEAN_SCALE * torch.tanh(mu / ACTOR_MEAN_SCALE)
        return mean, F.softplus(raw + self._raw_init_std) + ACTOR_MIN_STD

    def mode(self, feat: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self(feat)[0])

    def rsample(self, feat: torch.Tensor) -> torch.Tensor:
        mean, std = self(feat)
        return torch.tanh(mean + std * torch.randn_like(mean))
