"""The trainer side of Dreamer: sequence replay, world model, imagination, actor and value.

One update (``DreamerLearner._update``; L2D_FACTS "Dreamer", Dreamer v1 where it is silent):

1. World model on ``batch_size`` sequences of ``seq_len`` records: encode every frame (one
   batched conv pass), filter them through the RSSM (the state restarts from zero at each
   episode's first record), then one loss: the image reconstruction (unit Gaussian, summed
   over pixels), the reward and continue of each record's action predicted from the prior
   state that action leads to (the car never sees the frame after it drove off, so there is
   no posterior there), and the KL of posterior to prior, which costs nothing below
   ``free_nats``. One Adam step, gradient norm clipped.
2. Behaviour: from every posterior state of the batch (detached), imagine ``horizon`` steps
   with the actor's sampled actions through the prior. The world model's parameters are
   frozen for this (``requires_grad_(False)``): gradients flow through its activations back
   to the actor (dynamics backpropagation), but no world-model weight gets a gradient.
   lambda-returns bootstrap on the target value net, which copies the value net once per
   episode (at the end of ``train``); the predicted continue probability discounts them.
3. Actor loss: minus the discount-weighted mean lambda-return; value loss: the weighted
   squared error to the (detached) returns on detached states.

Checkpoints: every network, the target value net, the three Adam states and both RNG states,
in safetensors + JSON (no pickle). ``load`` empties the replay; the trainer re-adds the run's
stored episodes (trainer/core.py), which rebuilds it and the random-exploration phase exactly.
"""

from __future__ import annotations

import contextlib
import copy
import math
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from ...tasks import Task
from ..base import Episode, Progress, no_progress
from ..torch_learner import TorchLearner
from ..torch_utils import linear_at, pick_device, run_convs, use_bf16
from .config import DreamerConfig
from .networks import VIEW, Decoder, mlp
from .policy import PREPROCESS, export_weights, policy_modules, zero_state
from .replay import SequenceReplay

_METRICS = ("losses/image", "losses/reward", "losses/cont", "losses/kl", "losses/model",
            "losses/actor", "losses/value", "train/imag_return", "train/value")


class DreamerLearner(TorchLearner[DreamerConfig]):
    CHECKPOINT = "dreamer"

    def __init__(self, config: DreamerConfig | None = None, task: Task | str | None = None,
                 seed: int = 0, name: str = "dreamer") -> None:
        c = config or DreamerConfig.preset()
        super().__init__(c, task, seed, name, device=pick_device(c.device))
        self.sizes = s = c.sizes(self.action_dim)
        self.encoder, self.rssm, self.actor = policy_modules(s, seed)
        self.actor.set_init_std(c.actor_init_std)
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed + 1)
            self.decoder = Decoder(s.feat, s.depth)
            self.reward = mlp(s.feat, 1, s.hidden, c.reward_layers)
            self.cont = mlp(s.feat, 1, s.hidden, 2)
            self.value = mlp(s.feat, 1, s.hidden, c.value_layers)
        self.value_target = copy.deepcopy(self.value).requires_grad_(False)
        for m in self.modules().values():
            m.to(self.device)
        self.world = nn.ModuleList([self.encoder, self.rssm, self.decoder, self.reward,
                                    self.cont])
        self.opt_model = self._adam(self.world.parameters(), c.model_lr)
        self.opt_actor = self._adam(self.actor.parameters(), c.actor_lr)
        self.opt_value = self._adam(self.value.parameters(), c.value_lr)
        self.bf16 = use_bf16(c.conv_precision, self.device)
        self.imag_bf16 = use_bf16(c.imag_precision, self.device)
        self.replay = self._new_replay()
        #: EMA of the lambda-returns' 5-95 percentile range (``actor_entropy`` > 0 only)
        self.return_range = torch.zeros((), device=self.device)

    def _adam(self, params: Iterable[torch.Tensor], lr: float) -> torch.optim.Adam:
        return torch.optim.Adam(params, lr=lr, eps=self.config.adam_eps, fused=True)

    # --- Learner interface ---------------------------------------------------------------------
    def _new_replay(self) -> SequenceReplay:
        return SequenceReplay(self.config.replay_capacity, self.action_dim)

    def _add_to_replay(self, episode: Episode) -> None:
        views = np.stack([PREPROCESS(img) for img in episode.images])
        self.replay.add(views, episode.speeds, episode.actions, episode.rewards,
                        episode.terminal)

    def policy_weights(self) -> dict[str, np.ndarray]:
        return export_weights(self.encoder, self.rssm, self.actor, self.random_actions,
                              self.config.expl_noise)

    def train(self, updates: int | None = None, stop: Callable[[], bool] | None = None,
              progress: Progress | None = None) -> dict[str, float]:
        """Run ``updates`` updates (default: ``config.updates_for(last episode's steps)``),
        then refresh the target value net. The policy version goes up by one per call once
        an episode is in: the car waits for a newer version to drive again."""
        if self.episodes_added == 0:
            return {}
        n = self._updates_wanted(updates)
        length = min(self.config.seq_len, self.replay.steps)
        sums = torch.zeros(len(_METRICS), device=self.device)  # one sync per call, at the end
        done = 0
        if length >= 2:
            tell = progress or no_progress
            tell(0, n)
            while done < n and not (stop is not None and stop()):
                sums += self._update(self._batch(length))
                done += 1
                tell(done, n)
            self.value_target.load_state_dict(self.value.state_dict())
        self._count_train_call(done)
        out = {k: float(v) / done for k, v in zip(_METRICS, sums.tolist())} if done else {}
        out.update({"train/updates": float(done), "train/total_updates": float(self.updates_done),
                    "train/replay_steps": float(self.replay.steps),
                    "train/episodes": float(self.episodes_added),
                    "train/random_actions": float(self.random_actions)})
        return out

    # --- one update ------------------------------------------------------------------------------
    def _batch(self, length: int) -> dict[str, torch.Tensor]:
        r = self.replay
        idx = r.sample(self.rng, self.config.batch_size, length)
        views = torch.from_numpy(r.views[idx]).to(self.device).unsqueeze(2).float()
        first = torch.from_numpy(r.first[idx])
        first[:, 0] = 1.0  # every sequence starts its model state from zero
        b = {"obs": views.mul_(1.0 / 255.0).sub_(0.5), "first": first,
             "speed": torch.from_numpy(r.speeds[idx]), "action": torch.from_numpy(r.actions[idx]),
             "prev_action": torch.from_numpy(r.prev_actions[idx]),
             "reward": torch.from_numpy(r.rewards[idx]), "cont": torch.from_numpy(r.cont[idx])}
        return {k: v.to(self.device) for k, v in b.items()}

    def _randn(self, like: torch.Tensor) -> torch.Tensor:
        return torch.randn(like.shape, generator=self.gen, device=self.device)

    def _imag_ctx(self) -> contextlib.AbstractContextManager[None]:
        return (torch.autocast("cpu", dtype=torch.bfloat16) if self.imag_bf16
                else contextlib.nullcontext())

    def _encode(self, x: torch.Tensor) -> torch.Tensor:
        return self.encoder.head(run_convs(self.encoder.convs, x, self.bf16))

    def _decode(self, feat: torch.Tensor) -> torch.Tensor:
        d = self.decoder
        return run_convs(d.deconvs[1:], d.first_map(feat), self.bf16)

    def observe(self, b: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Filter a batch of sequences: posterior samples, prior and posterior statistics."""
        B, L = b["reward"].shape
        embed = self._encode(b["obs"].reshape(B * L, 1, VIEW, VIEW)).view(B, L, -1)
        pre = self.rssm.posterior_inputs(torch.cat([embed, b["speed"].unsqueeze(-1)], -1))
        h, z, _ = zero_state(self.sizes, B, self.device)  # the car's episode start
        out: dict[str, list] = {k: [] for k in ("h", "z", "qm", "qs")}
        for t in range(L):
            keep = 1.0 - b["first"][:, t : t + 1]
            h, z = h * keep, z * keep
            h = self.rssm.deter_step(z, b["prev_action"][:, t], h)
            qm, qs = self.rssm.posterior_from(h, pre[:, t])
            z = qm + qs * self._randn(qm)
            for k, v in zip(out, (h, z, qm, qs)):
                out[k].append(v)
        post = {k: torch.stack(v, 1) for k, v in out.items()}
        post["pm"], post["ps"] = self.rssm.prior(post["h"])  # off the recurrence: all at once
        return post

    def _model_loss(self, b: dict[str, torch.Tensor]) -> tuple[torch.Tensor, dict, torch.Tensor]:
        c = self.config
        post = self.observe(b)
        feat = torch.cat([post["z"], post["h"]], -1)
        B, L, _ = feat.shape
        recon = self._decode(feat.reshape(B * L, -1))
        image = 0.5 * (recon - b["obs"].reshape(B * L, 1, VIEW, VIEW)).pow(2).sum((1, 2, 3))
        nxt = self._next_state(feat.reshape(B * L, -1), b["action"].reshape(B * L, -1))
        reward = 0.5 * (self.reward(nxt).view(B, L) - b["reward"]).pow(2)
        cont = F.binary_cross_entropy_with_logits(self.cont(nxt).view(B, L), b["cont"])
        kl = gaussian_kl(post["qm"], post["qs"], post["pm"], post["ps"]).sum(-1).mean()
        loss = (image.mean() + reward.mean() + c.cont_scale * cont
                + c.kl_scale * torch.clamp(kl, min=c.free_nats))
        parts = {"image": image.mean(), "reward": reward.mean(), "cont": cont, "kl": kl}
        return loss, parts, feat.detach()

    def _next_state(self, feat: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        """The prior model state after ``action`` from ``feat``: where a record's reward and
        continue are predicted, since the car never sees the frame after it drove off."""
        s = self.sizes
        h = self.rssm.deter_step(feat[:, : s.stoch], action, feat[:, s.stoch :])
        pm, ps = self.rssm.prior(h)
        return torch.cat([pm + ps * self._randn(pm), h], -1)

    def imagine(self, start: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """From (N, feat) start states: feats (H+1, N, F), rewards, continue probabilities
        and the sampled actions' entropy estimates -log pi (H, N; zeros without
        ``actor_entropy``) of ``horizon`` actor steps through the prior."""
        s = self.sizes
        z, h = start[:, : s.stoch], start[:, s.stoch :]
        feats, ents = [start], []
        for _ in range(self.config.horizon):
            with self._imag_ctx():
                mean, std = self.actor(feats[-1])
                noise = self._randn(mean)
                u = mean.float() + std.float() * noise
                a = torch.tanh(u)
                h = self.rssm.deter_step(z, a, h).float()
                pm, ps = self.rssm.prior(h)
            if self.config.actor_entropy > 0:
                ents.append(tanh_normal_entropy(u, std.float(), noise))
            z = pm.float() + ps.float() * self._randn(pm)
            feats.append(torch.cat([z, h], -1))
        states = torch.stack(feats)
        with self._imag_ctx():  # the heads are off the recurrence: every step at once
            rewards = self.reward(states[1:]).squeeze(-1).float()
            conts = torch.sigmoid(self.cont(states[1:]).squeeze(-1).float())
        ent = torch.stack(ents) if ents else torch.zeros_like(rewards)
        return states, rewards, conts, ent

    def _behaviour_losses(self, start: torch.Tensor) -> tuple[torch.Tensor, ...]:
        c = self.config
        self.world.requires_grad_(False)
        try:
            feats, rewards, conts, ent = self.imagine(start)
            with self._imag_ctx():
                values = self.value_target(feats).squeeze(-1).float()
        finally:
            self.world.requires_grad_(True)
        disc = c.gamma * conts
        returns = lambda_returns(rewards, values, disc, c.lam)
        weights = torch.cumprod(torch.cat([torch.ones_like(disc[:1]), disc[:-1]]), 0).detach()
        if c.actor_entropy > 0:
            actor_loss = -(weights * (returns / self._return_scale(returns)
                                      + c.actor_entropy * ent)).mean()
        else:
            actor_loss = -(weights * returns).mean()
        pred = self.value(feats[:-1].detach()).squeeze(-1)
        value_loss = 0.5 * (weights * (pred - returns.detach()).pow(2)).mean()
        return actor_loss, value_loss, returns.detach().mean(), pred.detach().mean()

    def _return_scale(self, returns: torch.Tensor) -> torch.Tensor:
        """max(1, EMA of the returns' 5-95 percentile range): large returns are scaled down
        to about [0, 1], small ones left as they are, so that the entropy scale means the
        same on any task (DreamerV3)."""
        lo, hi = torch.quantile(returns.detach().flatten(),
                                torch.tensor([0.05, 0.95], device=returns.device))
        d = self.config.return_range_decay
        self.return_range = d * self.return_range + (1 - d) * (hi - lo)
        return torch.clamp(self.return_range, min=1.0)

    def _extra_tensors(self) -> dict[str, torch.Tensor]:
        return {"return_range": self.return_range}

    def _restore_extra(self, tensors: dict[str, torch.Tensor]) -> None:
        if "return_range" in tensors:  # checkpoints from before it have none: start at 0
            self.return_range = tensors["return_range"].to(self.device).reshape(())

    def _step(self, opt: torch.optim.Optimizer, loss: torch.Tensor,
              params: Iterable[torch.Tensor]) -> None:
        opt.zero_grad(set_to_none=True)
        loss.backward()
        nn.utils.clip_grad_norm_(params, self.config.grad_clip)
        opt.step()

    def _update(self, b: dict[str, torch.Tensor]) -> torch.Tensor:
        model_loss, parts, feat = self._model_loss(b)
        self._step(self.opt_model, model_loss, self.world.parameters())
        start = feat.reshape(-1, feat.shape[-1])
        n = self.config.imag_starts
        if n is not None and n < len(start):
            start = start[torch.randperm(len(start), generator=self.gen, device=self.device)[:n]]
        actor_loss, value_loss, ret, val = self._behaviour_losses(start)
        self._step(self.opt_actor, actor_loss, self.actor.parameters())
        self._step(self.opt_value, value_loss, self.value.parameters())
        return torch.stack([parts["image"].detach(), parts["reward"].detach(),
                            parts["cont"].detach(), parts["kl"].detach(), model_loss.detach(),
                            actor_loss.detach(), value_loss.detach(), ret, val])

    # --- checkpoints -----------------------------------------------------------------------------
    def modules(self) -> dict[str, nn.Module]:
        return {"encoder": self.encoder, "rssm": self.rssm, "actor": self.actor,
                "decoder": self.decoder, "reward": self.reward, "cont": self.cont,
                "value": self.value, "value_target": self.value_target}

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"model": self.opt_model, "actor": self.opt_actor, "value": self.opt_value}

    def init_from(self, folder: Path) -> None:
        """Start from a Task 1 checkpoint of this agent (``TorchLearner._start_from``)."""
        self._start_from(folder, linear_at(self.actor.net, -1))
        # the RSSM sees the previous action: its new speed column starts at the fixed speed,
        # a constant the widened weights have never seen; it is learnt from the first update

    def _check_resumable(self, folder: Path, meta: dict[str, Any]) -> None:
        if meta["action_dim"] != self.action_dim or meta["config"]["depth"] != self.config.depth:
            raise ValueError(f"{folder}: checkpoint of action_dim {meta['action_dim']}, conv "
                             f"depth {meta['config']['depth']}; this learner has "
                             f"{self.action_dim}, {self.config.depth}: resume it with the same "
                             "task and preset")


def gaussian_kl(m1: torch.Tensor, s1: torch.Tensor, m2: torch.Tensor, s2: torch.Tensor
                ) -> torch.Tensor:
    """Elementwise KL(N(m1, s1) || N(m2, s2))."""
    return torch.log(s2 / s1) + (s1.pow(2) + (m1 - m2).pow(2)) / (2 * s2.pow(2)) - 0.5


def tanh_normal_entropy(u: torch.Tensor, std: torch.Tensor, noise: torch.Tensor
                        ) -> torch.Tensor:
    """-log pi(a), summed over action dims, of a sample a = tanh(u), u = mean + std * noise:
    the Gaussian's log-density at its own sample is -noise^2/2 - log(std) - log(2 pi)/2,
    and tanh's Jacobian adds -log(1 - tanh(u)^2), which grows without bound as the mean
    sinks into tanh's flat tails. That term in its stable form, 2 (log 2 - u - softplus(-2u)),
    keeps its gradient -2 tanh(u) where tanh(u) rounds to 1 (|u| > 9 in float32)."""
    log_gauss = -0.5 * noise.pow(2) - torch.log(std) - 0.5 * math.log(2 * math.pi)
    log_jac = 2 * (math.log(2) - u - F.softplus(-2 * u))
    return -(log_gauss - log_jac).sum(-1)


def lambda_returns(rewards: torch.Tensor, values: torch.Tensor, disc: torch.Tensor,
                   lam: float) -> torch.Tensor:
    """(H, N) lambda-returns: R_k = r_k + d_k ((1 - lam) V_{k+1} + lam R_{k+1}), R_H = V_H.
    ``values`` has H+1 rows (the last bootstraps), ``disc`` = gamma x continue."""
    out = []
    last = values[-1]
    for k in reversed(range(len(rewards))):
        last = rewards[k] + disc[k] * ((1.0 - lam) * values[k + 1] + lam * last)
        out.append(last)
    return torch.stack(out[::-1])
