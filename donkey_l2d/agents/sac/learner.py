"""The trainer side of SAC+VAE: replay, the networks, their losses and optimisers.

One update (``SACLearner._update``), following L2D_FACTS ("SAC+VAE") and SAC-AE (Yarats et
al. 2019) where the paper is silent:

1. One encoder pass over the batch's observations gives the mean and log-variance; the mean
   is the SAC state (with speed and control history). It is shared by the critic loss, the VAE
   loss and (detached) the actor and temperature losses.
2. Targets: the EMA target encoder's mean of the next observations serves both the next action
   (sampled by the actor) and the EMA target critics; one encoder pass, no gradient.
   SAC-AE runs the online encoder for the next action too; the target encoder lags it by
   ~1/tau = 200 updates, a small difference for half the cost of the pass.
3. Critic loss (+ VAE loss: sum of squared pixel errors + beta x KL) in ONE backward through
   the encoder; one Adam step for encoder, decoder and critics (all at the paper's lr).
4. Actor and temperature losses on the detached state: no actor gradient reaches the
   encoder (paper). Then both target networks move by their Polyak rate.

``sac-pixels`` (``encoder_loss="critic"``) drops the decoder: the encoder learns from the
critic loss alone, the paper's SAC-from-pixels baseline.

Checkpoints (``save``/``load``): all networks, the target networks, log(alpha), the three
Adam states and both RNG states, in safetensors + JSON; no pickle. The replay is not saved:
``load`` empties it and the trainer re-adds every stored episode (trainer/core.py), which
rebuilds it exactly, episode counter (and so the random-exploration phase) included.
"""

from __future__ import annotations

import copy
import math
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import torch
from torch import nn

from ...preprocess import Preprocess
from ...tasks import Task
from ..base import Episode, Progress, no_progress
from ..torch_learner import TorchLearner
from ..torch_utils import linear_at, pick_device, run_convs, use_bf16
from .config import SACConfig
from .networks import CONTROL, HISTORY, Decoder, Encoder, TwinCritic
from .policy import export_weights, policy_modules
from .replay import Replay

M = TypeVar("M", bound=nn.Module)
_METRICS = ("losses/critic", "losses/actor", "losses/alpha", "losses/vae_recon",
            "losses/vae_kl", "train/q", "train/entropy")


def _adam(params: Iterable[torch.Tensor], lr: float) -> torch.optim.Adam:
    # fused: one kernel for all parameters instead of a Python loop over them (~2x faster step)
    return torch.optim.Adam(params, lr=lr, fused=True)


def _frozen_copy(module: M) -> M:
    target = copy.deepcopy(module)
    target.requires_grad_(False)
    return target


def _tensors(module: nn.Module) -> list[torch.Tensor]:
    """Its parameters, as the list ``torch._foreach_lerp_`` moves in place."""
    return list(module.parameters())


class SACLearner(TorchLearner[SACConfig]):
    """SAC+VAE (``encoder_loss="vae"``) or SAC from pixels (``"critic"``)."""

    CHECKPOINT = "sac"

    def __init__(self, config: SACConfig | None = None, task: Task | str | None = None,
                 seed: int = 0, name: str = "sac") -> None:
        c = config or SACConfig()
        super().__init__(c, task, seed, name, device=pick_device(c.device))
        c = self.config
        self.sizes = c.sizes(self.action_dim)
        self.target_entropy = (-float(self.action_dim) if c.target_entropy is None
                               else float(c.target_entropy))
        self.encoder, self.actor = policy_modules(self.sizes, seed)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed + 1)
            self.critic = TwinCritic(self.sizes)
            self.decoder = Decoder(c.latent) if c.encoder_loss == "vae" else None
        for m in (self.encoder, self.actor, self.critic, self.decoder):
            if m is not None:
                m.to(self.device)
        self.critic_target = _frozen_copy(self.critic)
        self.encoder_target = _frozen_copy(self.encoder)
        self.log_alpha = torch.tensor([math.log(c.init_alpha)], requires_grad=True,
                                      device=self.device)
        shared = [*self.encoder.parameters(), *self.critic.parameters()]
        if self.decoder is not None:
            shared += list(self.decoder.parameters())
        self.opt_critic = _adam(shared, c.lr)  #: encoder + decoder + critics: one loss, one step
        self.opt_actor = _adam(self.actor.parameters(), c.lr)
        self.opt_alpha = _adam([self.log_alpha], c.alpha_lr)
        self._targets = (_tensors(self.critic_target), _tensors(self.critic),
                         _tensors(self.encoder_target), _tensors(self.encoder))
        self.bf16 = use_bf16(c.conv_precision, self.device)
        self.pre = Preprocess()
        self.replay = self._new_replay()

    # --- Learner interface ---------------------------------------------------------------------
    def _new_replay(self) -> Replay:
        return Replay(self.config.replay_capacity, self.action_dim)

    def _add_to_replay(self, episode: Episode) -> None:
        views = np.stack([self.pre(img) for img in episode.images])
        self.replay.add(views, episode.speeds, episode.actions, episode.rewards,
                        episode.terminal, episode.truncated)

    def policy_weights(self) -> dict[str, np.ndarray]:
        return export_weights(self.encoder, self.actor, self.random_actions)

    def train(self, updates: int | None = None, stop: Callable[[], bool] | None = None,
              progress: Progress | None = None) -> dict[str, float]:
        """Run ``updates`` updates (default: ``config.updates_for(last episode's steps)``).
        The policy version goes up by one per call once an episode is in, even with no
        transition to learn from yet: the car waits for a newer version to drive again."""
        if self.episodes_added == 0:
            return {}
        n = self._updates_wanted(updates)
        sums = torch.zeros(len(_METRICS), device=self.device)  # one sync per call, at the end
        done = 0
        if self.replay.transitions > 0:
            tell = progress or no_progress
            tell(0, n)
            while done < n and not (stop is not None and stop()):
                sums += self._update(self._batch())
                done += 1
                tell(done, n)
        self._count_train_call(done)
        out = {k: float(v) / done for k, v in zip(_METRICS, sums.tolist())} if done else {}
        if self.decoder is None:
            out.pop("losses/vae_recon", None)
            out.pop("losses/vae_kl", None)
        out.update({"train/alpha": float(self.log_alpha.detach().exp()),
                    "train/updates": float(done),
                    "train/total_updates": float(self.updates_done),
                    "train/replay_steps": float(self.replay.steps),
                    "train/replay_transitions": float(self.replay.transitions),
                    "train/episodes": float(self.episodes_added),
                    "train/random_actions": float(self.random_actions)})
        return out

    # --- one update ------------------------------------------------------------------------------
    def _batch(self) -> dict[str, torch.Tensor]:
        r = self.replay
        idx, nxt = r.sample(self.rng, self.config.batch_size)
        views = torch.from_numpy(r.views[np.concatenate([idx, nxt])]).to(self.device)
        views = views.unsqueeze(1).float().mul_(1.0 / 255.0)  # uint8 crosses to a GPU
        obs, next_obs = views.chunk(2, dim=0)
        b = {"tail": r.tails[idx], "next_tail": r.tails[nxt], "action": r.actions[idx],
             "reward": r.rewards[idx], "done": r.done[idx]}
        return {"obs": obs, "next_obs": next_obs,
                **{k: torch.from_numpy(v).to(self.device) for k, v in b.items()}}

    def _encode(self, encoder: Encoder, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Encoder.forward through :func:`run_convs` (channels-last, bf16 when enabled)."""
        return encoder.head(run_convs(encoder.convs, x, self.bf16)).chunk(2, dim=1)

    def _decode(self, decoder: Decoder, z: torch.Tensor) -> torch.Tensor:
        return run_convs(decoder.deconvs, decoder.fc(z).view(-1, *decoder.grid), self.bf16)

    def _target(self, b: dict[str, torch.Tensor], alpha: torch.Tensor) -> torch.Tensor:
        c = self.config
        with torch.no_grad():
            next_mean = self._encode(self.encoder_target, b["next_obs"])[0]
            s_next = torch.cat([next_mean, b["next_tail"]], 1)
            a_next, logp_next = self.actor.sample(s_next, self.gen)
            q1, q2 = self.critic_target(s_next, a_next)
            soft_v = torch.min(q1, q2) - alpha * logp_next
            return c.reward_scale * b["reward"] + c.gamma * (1.0 - b["done"]) * soft_v

    def _vae_loss(self, decoder: Decoder, obs: torch.Tensor, mean: torch.Tensor,
                  log_var: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        eps = torch.randn(mean.shape, generator=self.gen, device=self.device)
        recon = self._decode(decoder, mean + (0.5 * log_var).exp() * eps)
        recon_loss = (recon - obs).pow(2).sum(dim=(1, 2, 3)).mean()
        kl = (-0.5 * (1.0 + log_var - mean.pow(2) - log_var.exp())).sum(1).mean()
        return recon_loss, kl

    def _update(self, b: dict[str, torch.Tensor]) -> torch.Tensor:
        c = self.config
        alpha = self.log_alpha.detach().exp()
        y = self._target(b, alpha)
        mean, log_var = self._encode(self.encoder, b["obs"])
        feat = mean if c.critic_grad_to_encoder else mean.detach()
        q1, q2 = self.critic(torch.cat([feat, b["tail"]], 1), b["action"])
        critic_loss = 0.5 * ((q1 - y).pow(2).mean() + (q2 - y).pow(2).mean())
        loss = critic_loss
        zero = torch.zeros((), device=self.device)
        recon_loss = kl = zero
        if self.decoder is not None:
            recon_loss, kl = self._vae_loss(self.decoder, b["obs"], mean, log_var)
            loss = loss + c.vae_weight * (recon_loss + c.vae_beta * kl)
        self.opt_critic.zero_grad(set_to_none=True)
        loss.backward()
        self.opt_critic.step()

        actor_loss, alpha_loss, entropy, q_pi = self._actor_step(
            torch.cat([mean.detach(), b["tail"]], 1), alpha)
        torch._foreach_lerp_(self._targets[0], self._targets[1], c.tau)
        torch._foreach_lerp_(self._targets[2], self._targets[3], c.encoder_tau)
        return torch.stack([critic_loss.detach(), actor_loss, alpha_loss, recon_loss.detach(),
                            kl.detach(), q_pi, entropy])

    def _actor_step(self, state: torch.Tensor, alpha: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """Actor and temperature losses on a detached state (the encoder gets no gradient)."""
        self.critic.requires_grad_(False)  # the actor's loss trains the actor only
        a_pi, logp = self.actor.sample(state, self.gen)
        q1, q2 = self.critic(state, a_pi)
        q_pi = torch.min(q1, q2)
        actor_loss = (alpha * logp - q_pi).mean()
        self.opt_actor.zero_grad(set_to_none=True)
        actor_loss.backward()
        self.opt_actor.step()
        self.critic.requires_grad_(True)
        logp = logp.detach()
        alpha_loss = -(self.log_alpha * (logp + self.target_entropy)).mean()
        self.opt_alpha.zero_grad(set_to_none=True)
        alpha_loss.backward()
        self.opt_alpha.step()
        return actor_loss.detach(), alpha_loss.detach(), -logp.mean(), q_pi.detach().mean()

    # --- checkpoints -----------------------------------------------------------------------------
    def modules(self) -> dict[str, nn.Module]:
        mods = {"encoder": self.encoder, "actor": self.actor, "critic": self.critic,
                "critic_target": self.critic_target, "encoder_target": self.encoder_target}
        if self.decoder is not None:
            mods["decoder"] = self.decoder
        return mods

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"critic": self.opt_critic, "actor": self.opt_actor, "alpha": self.opt_alpha}

    def _extra_tensors(self) -> dict[str, torch.Tensor]:
        return {"log_alpha": self.log_alpha}

    def _restore_extra(self, tensors: dict[str, torch.Tensor]) -> None:
        with torch.no_grad():
            self.log_alpha.copy_(tensors["log_alpha"])

    def init_from(self, folder: Path) -> None:
        """Start from a Task 1 checkpoint of this agent (``TorchLearner._start_from``)."""
        tensors, widened = self._start_from(folder, linear_at(self.actor.net, -1))
        with torch.no_grad():
            self.log_alpha.copy_(tensors["log_alpha"])
            if widened:
                self._recentre_speed_history()
        self.critic_target.load_state_dict(self.critic.state_dict())  # new action columns

    def _recentre_speed_history(self) -> None:
        """Task 1 recorded speed action 0 in the control history; Task 3 starts at the fixed
        speed's action a0. Shift the first layers' biases by -a0 x those columns' weights so
        the started policy and critic compute exactly what they did on Task 1."""
        a0 = self.task.speed_action(self.task.fixed_speed)
        cols = [self.sizes.latent + 1 + CONTROL * i + 1 for i in range(HISTORY)]
        for net in (self.actor.net, self.critic.q1, self.critic.q2):
            first = linear_at(net, 0)
            first.bias.sub_(a0 * first.weight[:, cols].sum(1))

    def _check_resumable(self, folder: Path, meta: dict[str, Any]) -> None:
        if meta["action_dim"] != self.action_dim or meta["config"]["encoder_loss"] != (
                self.config.encoder_loss):
            raise ValueError(f"{folder}: checkpoint of action_dim {meta['action_dim']}, encoder "
                             f"loss {meta['config']['encoder_loss']!r}; this learner has "
                             f"{self.action_dim}, {self.config.encoder_loss!r}: resume it "
                             "with the same task and agent")
