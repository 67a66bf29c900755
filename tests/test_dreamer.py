"""Dreamer: shapes, losses, gradients, the car's policy and checkpoints (small networks)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from donkey_l2d.agents import PolicyContext, make_learner, make_policy
from donkey_l2d.agents.dreamer import DreamerConfig, DreamerPolicy
from donkey_l2d.agents.dreamer.learner import DreamerLearner, gaussian_kl, lambda_returns
from donkey_l2d.agents.dreamer.replay import SequenceReplay
from donkey_l2d.bench.agent_speed import synthetic_episode
from donkey_l2d.tasks import get_task

TINY = dict(depth=4, embed=32, hidden=32, deter=24, stoch=6, batch_size=4, seq_len=8,
            horizon=3, imag_starts=None, random_episodes=1, replay_capacity=2000)


def tiny(preset: str = "cpu", **kw) -> DreamerLearner:
    return DreamerLearner(DreamerConfig.preset(preset, **{**TINY, **kw}), task="steer", seed=3)


def drive(policy, images, speed: float = 0.5) -> list:
    """The actions of one episode from the policy's initial state, its state fed back."""
    state, actions = policy.initial_state(), []
    for img in images:
        action, state = policy.act(img, speed, state)
        actions.append(action)
    return actions


@pytest.fixture(scope="module")
def episode():
    ep = synthetic_episode(60, seed=1)
    ep.terminal[-1], ep.truncated[-1] = True, False
    ep.rewards[-1] = -10.0
    return ep


def test_rssm_and_imagination_shapes(episode):
    lr = tiny()
    lr.add_episode(episode)
    b = lr._batch(8)
    post = lr.observe(b)
    assert post["h"].shape == (4, 8, 24) and post["z"].shape == (4, 8, 6)
    assert post["qs"].min() > 0.1 - 1e-6 and post["ps"].min() > 0.1 - 1e-6
    feats, rewards, conts, ent = lr.imagine(torch.zeros(5, 30))
    assert feats.shape == (4, 5, 30) and rewards.shape == (3, 5) and conts.shape == (3, 5)
    assert ((conts >= 0) & (conts <= 1)).all()


def test_gaussian_kl_matches_torch():
    g = torch.Generator().manual_seed(0)
    m1, m2 = torch.randn(7, 3, generator=g), torch.randn(7, 3, generator=g)
    s1, s2 = torch.rand(7, 3, generator=g) + 0.1, torch.rand(7, 3, generator=g) + 0.1
    want = torch.distributions.kl_divergence(torch.distributions.Normal(m1, s1),
                                             torch.distributions.Normal(m2, s2))
    assert torch.allclose(gaussian_kl(m1, s1, m2, s2), want, atol=1e-5)
    assert gaussian_kl(m1, s1, m1, s1).abs().max() < 1e-6


@pytest.mark.parametrize("free_nats, prior_learns", [(1e6, False), (0.0, True)])
def test_free_nats_stop_the_kl_gradient(episode, free_nats, prior_learns):
    """The KL term of the model loss gives the prior (img_out) nothing below free nats."""
    lr = tiny(free_nats=free_nats)
    lr.add_episode(episode)
    _, parts, _ = lr._model_loss(lr._batch(8))
    assert float(parts["kl"].detach()) < 1e6
    torch.clamp(parts["kl"], min=lr.config.free_nats).backward()  # the loss's KL term
    grads = [p.grad for p in lr.rssm.img_out.parameters()]
    got = any(g is not None and g.abs().sum() > 0 for g in grads)
    assert got == prior_learns


def test_lambda_returns_hand_computed():
    rewards = torch.tensor([[1.0], [2.0]])
    values = torch.tensor([[0.5], [1.0], [2.0]])
    disc = torch.tensor([[0.9], [0.8]])
    # R1 = 2 + 0.8 (0.5 * 2.0 + 0.5 * 2.0) = 3.6 ; R0 = 1 + 0.9 (0.5 * 1.0 + 0.5 * 3.6) = 3.07
    got = lambda_returns(rewards, values, disc, lam=0.5)
    assert torch.allclose(got, torch.tensor([[3.07], [3.6]]))
    # lam = 0: one-step targets; lam = 1: discounted reward sums bootstrapped at the end
    assert torch.allclose(lambda_returns(rewards, values, disc, 0.0),
                          torch.tensor([[1 + 0.9 * 1.0], [2 + 0.8 * 2.0]]))
    assert torch.allclose(lambda_returns(rewards, values, disc, 1.0),
                          torch.tensor([[1 + 0.9 * (2 + 0.8 * 2.0)], [2 + 0.8 * 2.0]]))


def test_imagination_trains_the_actor_not_the_world_model(episode):
    lr = tiny()
    lr.add_episode(episode)
    _, _, feat = lr._model_loss(lr._batch(8))
    before = [p.detach().clone() for p in lr.world.parameters()]
    actor_loss, value_loss, _, _ = lr._behaviour_losses(feat.reshape(-1, feat.shape[-1]))
    lr.opt_model.zero_grad(set_to_none=True)
    lr._step(lr.opt_actor, actor_loss, lr.actor.parameters())
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in lr.actor.parameters()
               if p.dim() == 2)
    assert all(p.grad is None for p in lr.world.parameters())
    assert all(torch.equal(a, b) for a, b in zip(before, lr.world.parameters()))
    assert all(p.requires_grad for p in lr.world.parameters())  # unfrozen again
    assert all(p.grad is None for p in lr.value.parameters())  # the value has its own loss
    assert value_loss.requires_grad


def test_world_model_loss_falls_on_a_fixed_batch(episode):
    lr = tiny()
    lr.add_episode(episode)
    b = lr._batch(8)
    first = None
    for _ in range(40):
        torch.manual_seed(0)
        loss, _, _ = lr._model_loss(b)
        first = float(loss.detach()) if first is None else first
        lr._step(lr.opt_model, loss, lr.world.parameters())
    assert float(loss.detach()) < 0.7 * first


def test_target_value_copies_once_per_train_call(episode):
    lr = tiny()
    lr.add_episode(episode)
    lr.train(updates=3)
    assert all(torch.equal(a, b) for a, b in zip(lr.value.parameters(),
                                                 lr.value_target.parameters()))
    b = lr._batch(8)
    lr._update(b)  # an update outside train() moves the value net, not its target
    assert not all(torch.equal(a, b) for a, b in zip(lr.value.parameters(),
                                                     lr.value_target.parameters()))


def test_policy_round_trip_matches_the_learner(episode):
    lr = tiny()
    lr.add_episode(episode)
    lr.train(updates=2)
    sizes = lr.sizes
    weights = lr.policy_weights()
    a = DreamerPolicy(task=get_task("steer"), sizes=sizes, deterministic=True, seed=5)
    b = DreamerPolicy(task=get_task("steer"), sizes=sizes, deterministic=True, seed=9)
    for p in (a, b):
        p.load_weights({k: v.copy() for k, v in weights.items()}, lr.policy_version)
        assert not p.random_actions and p.noise == pytest.approx(0.3)
    acts_a = drive(a, episode.images[:10])
    assert acts_a == drive(b, episode.images[:10])
    assert drive(a, episode.images[:10]) == acts_a  # a new episode starts afresh
    # the car's filter is the learner's: same first action from the same frame
    from donkey_l2d.agents.dreamer.policy import PREPROCESS
    view = torch.from_numpy(PREPROCESS(episode.images[0]).astype(np.float32) / 255 - 0.5)
    with torch.no_grad():
        obs = torch.cat([lr.encoder(view.view(1, 1, 40, 40)), torch.tensor([[0.5]])], 1)
        h = lr.rssm.deter_step(torch.zeros(1, 6), torch.zeros(1, 1), torch.zeros(1, 24))
        z = lr.rssm.posterior(h, obs)[0]
        want = float(torch.tanh(lr.actor(torch.cat([z, h], 1))[0]))
    assert acts_a[0][0] == pytest.approx(want, abs=1e-5)


def test_random_exploration_then_noisy_actor(episode):
    lr = tiny(random_episodes=2)
    pol = DreamerPolicy(task=get_task("steer"), sizes=lr.sizes, seed=1)
    lr.add_episode(episode)
    pol.load_weights(lr.policy_weights(), 1)
    assert pol.random_actions
    lr.add_episode(episode)
    pol.load_weights(lr.policy_weights(), 2)
    assert not pol.random_actions
    steer = np.array([s for s, _ in drive(pol, episode.images[:30])])
    assert np.all(np.abs(steer) <= 1.0) and steer.std() > 0.05  # noise 0.3 on the mode


def test_car_refuses_weights_of_another_preset():
    paper = make_learner("dreamer", get_task("steer"), preset="paper")
    car = make_policy("dreamer", PolicyContext(task=get_task("steer")))  # cpu preset
    with pytest.raises(ValueError, match="L2D_MODEL_PRESET"):
        car.load_weights(paper.policy_weights(), 1)
    car_paper = make_policy("dreamer", PolicyContext(task=get_task("steer"), preset="paper"))
    car_paper.load_weights(paper.policy_weights(), 1)


def test_checkpoint_resume_is_identical(episode, tmp_path):
    a = tiny()
    a.add_episode(episode)
    a.train(updates=2)
    a.save(tmp_path / "ck")
    b = tiny()
    b.load(tmp_path / "ck")
    b.add_episode(episode)  # the trainer re-adds the stored episodes
    assert b.policy_version == a.policy_version and b.updates_done == a.updates_done
    ma, mb = a.train(updates=2), b.train(updates=2)
    assert ma == mb
    for (k, va), vb in zip(a.policy_weights().items(), b.policy_weights().values()):
        assert np.array_equal(va, vb), k


def test_resume_refuses_another_preset(episode, tmp_path):
    a = tiny()
    a.add_episode(episode)
    a.save(tmp_path / "ck")
    with pytest.raises(ValueError, match="same task and preset"):
        tiny(depth=8).load(tmp_path / "ck")


def test_sequence_replay_flags_and_wrap():
    r = SequenceReplay(capacity=10, action_dim=1)
    for n, start in ((4, 0.0), (4, 10.0), (4, 20.0)):  # the third wraps the ring
        acts = (start + np.arange(n, dtype=np.float32))[:, None]
        r.add(np.zeros((n, 40, 40), np.uint8), np.full(n, np.nan), acts, np.ones(n),
              np.array([False] * (n - 1) + [True]))
    assert r.steps == 10
    idx = r.sample(np.random.default_rng(0), 200, 10)
    # oldest..newest order: the ring's write point is never crossed
    assert np.all(r.actions[idx[:, 0], 0] == 2.0) and np.all(r.actions[idx[:, -1], 0] == 23.0)
    seq = idx[0]
    assert r.first[seq].tolist() == [0, 0, 1, 0, 0, 0, 1, 0, 0, 0]
    assert r.prev_actions[seq, 0].tolist() == [1, 2, 0, 10, 11, 12, 0, 20, 21, 22]
    assert r.cont[seq].tolist() == [1, 0, 1, 1, 1, 0, 1, 1, 1, 0]
    assert np.all(r.speeds == 0.0)  # NaN speed (no odometry) is stored as 0
    with pytest.raises(ValueError, match="cannot sample"):
        r.sample(np.random.default_rng(0), 1, 11)


def test_presets_and_config_errors():
    cpu, paper = DreamerConfig.preset("cpu"), DreamerConfig.preset("paper")
    assert paper.batch_size == 50 and paper.seq_len == 50 and paper.depth == 32
    assert paper.updates_for(1000) == 100 and paper.updates_for(60) == 100
    assert cpu.updates_for(1000) == 80 and cpu.updates_for(60) == 50
    for preset, want in (("cpu", 1.0), ("paper", 5.0)):  # the actor's initial std (pre-tanh)
        lr = tiny(preset, actor_init_std=DreamerConfig.preset(preset).actor_init_std)
        std = lr.actor(torch.zeros(2, lr.sizes.feat))[1]
        assert std.detach().mean().item() == pytest.approx(want, rel=0.05)
    with pytest.raises(ValueError, match="unknown Dreamer preset"):
        DreamerConfig.preset("gpu-max")
    with pytest.raises(ValueError, match="no field"):
        DreamerConfig.preset("cpu", hiden=3)
    with pytest.raises(ValueError, match="imag_precision"):
        DreamerConfig(imag_precision="fp16")


def _grads(module: torch.nn.Module, loss: torch.Tensor) -> list[torch.Tensor]:
    return list(torch.autograd.grad(loss, list(module.parameters())))


def test_fast_decoder_and_channels_last_convs_compute_the_conv_stack():
    """The decoder's first transposed conv as a matrix product, and every learner conv run
    channels-last, are the same function and gradients as the plain NCHW modules."""
    from donkey_l2d.agents.dreamer.networks import Decoder, Encoder
    from donkey_l2d.agents.torch_utils import run_convs

    torch.manual_seed(0)
    dec, enc = Decoder(feat=40, depth=4), Encoder(depth=4, embed=32)
    feat, img = torch.randn(7, 40), torch.rand(7, 1, 40, 40) - 0.5
    plain = dec.deconvs(dec.fc(feat).view(7, -1, 1, 1))
    fast = run_convs(dec.deconvs[1:], dec.first_map(feat), bf16=False)
    assert fast.shape == plain.shape == (7, 1, 40, 40)
    torch.testing.assert_close(fast, plain, rtol=1e-5, atol=1e-6)
    target = torch.randn_like(plain)
    for a, b in zip(_grads(dec, (fast * target).sum()), _grads(dec, (plain * target).sum())):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(enc.head(run_convs(enc.convs, img, bf16=False)), enc(img),
                               rtol=1e-5, atol=1e-6)


def test_filtering_a_batch_is_the_step_by_step_filter(episode):
    """observe() batches the posterior's observation half and the prior off the recurrence:
    the same states and statistics as the car's filter taken one step at a time."""
    lr = tiny()
    lr.add_episode(episode)
    b = lr._batch(8)
    lr.gen.manual_seed(11)
    with torch.no_grad():
        post = lr.observe(b)
    lr.gen.manual_seed(11)
    B, L = b["reward"].shape
    with torch.no_grad():
        embed = lr._encode(b["obs"].reshape(B * L, 1, 40, 40)).view(B, L, -1)
        obs = torch.cat([embed, b["speed"].unsqueeze(-1)], -1)
        h, z = torch.zeros(B, lr.sizes.deter), torch.zeros(B, lr.sizes.stoch)
        for t in range(L):
            keep = 1.0 - b["first"][:, t : t + 1]
            h = lr.rssm.deter_step(z * keep, b["prev_action"][:, t], h * keep)
            pm, ps = lr.rssm.prior(h)
            qm, qs = lr.rssm.posterior(h, obs[:, t])
            z = qm + qs * lr._randn(qm)
            for key, want in (("h", h), ("z", z), ("pm", pm), ("ps", ps), ("qm", qm),
                              ("qs", qs)):
                torch.testing.assert_close(post[key][:, t], want, rtol=1e-5, atol=1e-6)


# --- the actor's entropy bonus (issue 25's candidate; off by default) ----------------------------
def test_the_entropy_estimate_is_minus_the_tanh_gaussians_log_prob():
    from torch.distributions import Independent, Normal, TanhTransform, TransformedDistribution

    from donkey_l2d.agents.dreamer.learner import tanh_normal_entropy

    g = torch.Generator().manual_seed(1)
    mean, std = 3 * torch.randn(64, 2, generator=g), torch.rand(64, 2, generator=g) + 0.05
    noise = torch.randn(64, 2, generator=g)
    u = mean + std * noise
    dist = TransformedDistribution(Independent(Normal(mean, std), 1), [TanhTransform()])
    want = -dist.log_prob(torch.tanh(u).clamp(-1 + 1e-6, 1 - 1e-6))
    got = tanh_normal_entropy(u, std, noise)
    ok = torch.tanh(u).abs().max(-1).values < 0.999  # where torch's own form still resolves it
    assert torch.allclose(got[ok], want[ok], rtol=1e-3, atol=1e-3)
    # deep in the tail the Jacobian term keeps its slope: -2 tanh(u) per unit of u
    deep = torch.tensor([[12.0]], requires_grad=True)
    tanh_normal_entropy(deep, torch.ones(1, 1), torch.zeros(1, 1)).sum().backward()
    assert deep.grad.item() == pytest.approx(-2.0, abs=1e-4)


def test_the_cpu_preset_has_the_bonus_and_the_paper_preset_has_none(episode):
    """actor_entropy: 3e-3 in the cpu preset (issue 25), 0 in the paper's, and 0 tracks no
    return range; the bonus changes the actor's update, nothing before it."""
    assert DreamerConfig.preset("cpu").actor_entropy == 3e-3
    assert DreamerConfig.preset("paper").actor_entropy == 0.0
    on, off = tiny(), tiny(actor_entropy=0.0)
    for lr in (on, off):
        lr.add_episode(episode)
    m_on, m_off = on.train(updates=1), off.train(updates=1)
    assert float(off.return_range) == 0.0 and float(on.return_range) > 0.0
    world = [k for k in m_on if k.startswith("losses/") and "actor" not in k
             and "value" not in k and "imag" not in k]
    assert world and all(m_on[k] == m_off[k] for k in world), world
    assert m_on["losses/actor"] != m_off["losses/actor"]


def test_the_bonus_pulls_a_saturated_actor_back_and_its_range_is_kept(episode, tmp_path):
    """An actor whose steering mean sits deep in tanh's tail: with the bonus its updates move
    the mean back towards the range where tanh has a slope; without it they hardly move it."""
    def pre_tanh_after(entropy: float) -> tuple[float, DreamerLearner]:
        lr = tiny(actor_entropy=entropy, actor_lr=1e-2)
        lr.add_episode(episode)
        with torch.no_grad():
            lr.actor.net[-1].bias[0] += 6.0  # mean = 5 tanh((mu + 6) / 5): about +4
        lr.train(updates=15)
        with torch.no_grad():
            post = lr.observe(lr._batch(8))
            mean = lr.actor(torch.cat([post["z"], post["h"]], -1))[0]
        return float(mean[..., 0].mean()), lr
    with_bonus, lr = pre_tanh_after(3.0)
    without, _ = pre_tanh_after(0.0)
    assert with_bonus < without - 2.0  # measured: 0.53 against 3.89
    assert float(lr.return_range) > 0
    lr.save(tmp_path / "ckpt")
    again = tiny(actor_entropy=3.0, actor_lr=1e-2)
    again.load(tmp_path / "ckpt")
    assert float(again.return_range) == pytest.approx(float(lr.return_range))
