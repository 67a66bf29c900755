"""SAC+VAE (agents ``sac`` / ``sac-pixels``): networks, policy, replay, learner, checkpoints."""

import math

import numpy as np
import pytest
import torch

from donkey_l2d.agents import PolicyContext, make_learner, make_policy
from donkey_l2d.agents.base import Episode
from donkey_l2d.agents.sac import SACConfig, SACPolicy
from donkey_l2d.agents.sac.learner import SACLearner
from donkey_l2d.agents.sac.networks import Actor, Decoder, Encoder, TwinCritic
from donkey_l2d.agents.sac.policy import RANDOM_FLAG
from donkey_l2d.agents.sac.replay import Replay, control_history
from donkey_l2d.preprocess import to_unit
from donkey_l2d.protocol.weights import pack_weights, unpack_weights
from donkey_l2d.tasks import get_task

STEER, SPEED = get_task("steer"), get_task("speed")
SMALL = {"batch_size": 8, "replay_capacity": 2000}


def _episode(n: int = 40, seed: int = 0, end: str = "terminal") -> Episode:
    rng = np.random.default_rng(seed)
    rewards = np.ones(n, np.float32)
    terminal, truncated = np.zeros(n, bool), np.zeros(n, bool)
    if end == "terminal":
        terminal[-1], rewards[-1] = True, -10.0
    else:
        truncated[-1] = True
    actions = np.stack([rng.uniform(-1, 1, n), np.zeros(n)], 1).astype(np.float32)
    return Episode(episode_id=f"{seed:032x}",
                   images=rng.integers(0, 256, (n, 120, 160, 3), dtype=np.uint8),
                   speeds=rng.uniform(0.3, 0.6, n).astype(np.float32), actions=actions,
                   rewards=rewards, terminal=terminal, truncated=truncated)


def _learner(seed: int = 0, task=STEER, **overrides) -> SACLearner:
    return SACLearner(SACConfig.preset("paper", **{**SMALL, **overrides}), task=task, seed=seed)


def _params(module) -> list[torch.Tensor]:
    return [p.detach().clone() for p in module.parameters()]


def _drive(policy, images, speeds, state=None) -> tuple[list, list]:
    """Actions and the state each step was given, from ``state`` (None: an episode start)."""
    state = policy.initial_state() if state is None else state
    actions, states = [], []
    for img, v in zip(images, speeds):
        states.append(state)
        action, state = policy.act(img, float(v), state)
        actions.append(action)
    return actions, states


# --- networks ------------------------------------------------------------------------------------
def test_shapes():
    sizes = SACConfig().sizes(action_dim=2)
    assert sizes.state_dim == 20 + 1 + 15
    x = torch.rand(3, 1, 40, 40)
    mean, log_var = Encoder(sizes.latent)(x)
    assert mean.shape == log_var.shape == (3, 20)
    assert Decoder(sizes.latent)(mean).shape == (3, 1, 40, 40)
    action, logp = Actor(sizes).sample(torch.rand(3, sizes.state_dim))
    assert action.shape == (3, 2) and logp.shape == (3,) and action.abs().max() < 1
    q1, q2 = TwinCritic(sizes)(torch.rand(3, sizes.state_dim), action)
    assert q1.shape == q2.shape == (3,)
    encoder = Encoder(sizes.latent)
    assert torch.equal(encoder.mean(x), encoder(x)[0])


def test_tanh_gaussian_log_prob_matches_change_of_variables():
    sizes = SACConfig().sizes(action_dim=1)
    actor = Actor(sizes)
    state = torch.rand(5, sizes.state_dim)
    torch.manual_seed(3)
    a, logp = actor.sample(state)
    mean, log_std = actor(state)
    u = torch.atanh(a.clamp(-1 + 1e-6, 1 - 1e-6))
    normal = torch.distributions.Normal(mean, log_std.exp())
    expected = (normal.log_prob(u) - torch.log(1 - a.pow(2) + 1e-12)).sum(1)
    assert torch.allclose(logp, expected, atol=1e-3), (logp, expected)


# --- replay --------------------------------------------------------------------------------------
def test_control_history_is_the_last_five_controls():
    actions = np.arange(14, dtype=np.float32).reshape(7, 2)
    speeds = np.arange(7, dtype=np.float32) + 100
    h = control_history(actions, speeds)
    assert h.shape == (7, 15) and not h[0].any()
    assert h[1].tolist() == [0] * 12 + [0, 1, 100]
    assert h[6].tolist() == [2, 3, 101, 4, 5, 102, 6, 7, 103, 8, 9, 104, 10, 11, 105]


def test_replay_drops_the_truncated_last_transition_and_keeps_terminals():
    r = Replay(capacity=10, action_dim=1)
    views = np.zeros((4, 40, 40), np.uint8)
    ones, no = np.ones(4, np.float32), np.zeros(4, bool)
    r.add(views, ones, np.zeros((4, 2)), ones, no, np.array([0, 0, 0, 1], bool))
    assert r.transitions == 3 and not r.valid[3]
    r.add(views, ones, np.zeros((4, 2)), ones, np.array([0, 0, 0, 1], bool), no)
    assert r.transitions == 7 and r.valid[7] and r.done[7] == 1 and r.next_idx[7] == 7
    assert r.next_idx[4] == 5 and r.done[4] == 0
    r.add(views, ones, np.zeros((4, 2)), ones, no, np.array([0, 0, 0, 1], bool))  # wraps
    assert r.steps == 10 and r.ptr == 2 and r.next_idx[9] == 0 and r.valid[9]
    assert not r.valid[1]  # the wrapped episode's truncated end
    idx, nxt = r.sample(np.random.default_rng(0), 50)
    assert r.valid[idx].all() and np.array_equal(nxt, r.next_idx[idx])


# --- the car's policy ----------------------------------------------------------------------------
def test_policy_acts_randomly_until_told_otherwise():
    policy = SACPolicy(task=STEER, seed=1)
    assert policy.version == 0 and policy.random_actions
    ep = _episode(5)
    steer, _ = _drive(policy, ep.images, [0.5] * 5)
    assert all(-1 <= s <= 1 and v == 0.0 for s, v in steer)
    learner = _learner(random_episodes=1)
    assert learner.policy_weights()[RANDOM_FLAG][0] == 1.0
    learner.add_episode(ep)
    assert learner.policy_weights()[RANDOM_FLAG][0] == 0.0
    policy.load_weights(learner.policy_weights(), 1)
    assert not policy.random_actions and policy.version == 1
    start = policy.initial_state()
    sampled = {policy.act(ep.images[0], 0.5, start)[0][0] for _ in range(5)}
    assert len(sampled) == 5  # stochastic tanh-Gaussian
    det = SACPolicy(task=STEER, deterministic=True)
    det.load_weights(learner.policy_weights(), 1)
    first, after = det.act(ep.images[0], 0.5, det.initial_state())
    assert det.act(ep.images[0], 0.5, det.initial_state())[0] == first
    assert det.act(ep.images[0], 0.5, after)[0] != first  # the history is an input


def test_policy_history_is_the_one_the_learner_rebuilds():
    """The car's state at every step equals what the learner builds from the episode."""
    policy = SACPolicy(task=SPEED, seed=2)
    ep = _episode(12, seed=2)
    actions, states = _drive(policy, ep.images, ep.speeds)
    ep.actions[:] = actions
    hist = control_history(ep.actions, ep.speeds)
    assert np.array_equal(np.stack(states).reshape(12, -1), hist)
    assert not hist[0].any() and hist[-1, -3:].tolist() == [*ep.actions[-2], ep.speeds[-2]]


def test_policy_weights_round_trip_gives_the_learners_actions():
    learner = _learner(task=SPEED)
    learner.add_episode(_episode(20))
    learner.train(2)
    policy = SACPolicy(task=SPEED, deterministic=True)
    policy.load_weights(learner.policy_weights(), learner.policy_version)
    ep = _episode(4, seed=9)
    for img, v in zip(ep.images, ep.speeds):
        got, _ = policy.act(img, float(v), policy.initial_state())
        x = torch.from_numpy(to_unit(learner.pre(img)))[None, None]
        tail = torch.zeros(1, 16)
        tail[0, 0] = float(v)
        with torch.no_grad():
            state = torch.cat([learner.encoder.mean(x), tail], 1)
            want = torch.tanh(learner.actor(state)[0])[0].tolist()
        assert np.allclose(got, want, atol=1e-6), (got, want)


@pytest.mark.parametrize("agent", ["sac", "sac-pixels"])
@pytest.mark.parametrize("task", [STEER, SPEED])
def test_weights_spec_equals_policy_spec(agent, task):
    learner = make_learner(agent, task)
    policy = make_policy(agent, PolicyContext(task=task))
    assert learner.policy_spec() == policy.spec()
    msg = pack_weights(learner.policy_weights(), agent=agent, policy_version=0,
                       config_hash=learner.config_hash())
    _, tensors = unpack_weights(msg, expected_agent=agent, expected_spec=policy.spec())
    policy.load_weights(tensors, 0)
    assert all(v.dtype == np.float32 for v in learner.policy_weights().values())
    with pytest.raises(ValueError, match="do not fit"):
        policy.load_weights({k: v for k, v in tensors.items() if k != RANDOM_FLAG}, 1)


# --- the learner ---------------------------------------------------------------------------------
def test_encoder_gets_no_actor_gradient():
    """Encoder and critic grads after the critic/VAE backward are untouched by the actor's."""
    learner = _learner()
    learner.add_episode(_episode())
    seen = {}
    inner = learner._actor_step

    def spy(state, alpha):
        assert not state.requires_grad
        before = [p.grad.clone() for p in learner.encoder.parameters()]
        critic = [p.grad.clone() for p in learner.critic.parameters()]
        out = inner(state, alpha)
        seen["encoder"] = all(torch.equal(a, p.grad)
                              for a, p in zip(before, learner.encoder.parameters()))
        seen["critic"] = all(torch.equal(a, p.grad)
                             for a, p in zip(critic, learner.critic.parameters()))
        seen["actor"] = all(p.grad is not None and p.grad.abs().sum() > 0
                            for p in learner.actor.parameters())
        return out

    learner._actor_step = spy
    learner.train(1)
    assert seen == {"encoder": True, "critic": True, "actor": True}
    # the encoder did learn from the critic + VAE losses
    assert all(p.grad.abs().sum() > 0 for p in learner.encoder.parameters())


def test_target_networks_move_by_exactly_tau():
    learner = _learner(tau=0.1, encoder_tau=0.25)
    learner.add_episode(_episode())
    learner.train(1)
    pairs = ((learner.critic_target, learner.critic, 0.1),
             (learner.encoder_target, learner.encoder, 0.25))
    before = [_params(t) for t, _, _ in pairs]
    learner.train(1)
    for (target, online, tau), old in zip(pairs, before):
        for t, o, p in zip(target.parameters(), old, online.parameters()):
            assert torch.allclose(t, o + tau * (p - o), atol=1e-7)
            assert not torch.equal(t, o)


def test_losses_fall_on_a_fixed_batch():
    learner = _learner(lr=1e-3, batch_size=16)
    learner.add_episode(_episode(32))
    batch = learner._batch()
    learner._batch = lambda: batch
    first = learner.train(10)
    learner.train(80)
    last = learner.train(10)
    assert last["losses/critic"] < 0.5 * first["losses/critic"], (first, last)
    assert last["losses/vae_recon"] < 0.9 * first["losses/vae_recon"], (first, last)
    assert all(math.isfinite(v) for v in last.values())


def test_metrics_and_versions():
    learner = _learner()
    assert learner.train() == {} and learner.policy_version == 0  # nothing to learn from
    learner.add_episode(_episode(10, end="truncated"))
    m = learner.train(3)
    assert learner.policy_version == 1
    for key in ("losses/critic", "losses/actor", "losses/alpha", "losses/vae_recon",
                "losses/vae_kl", "train/alpha", "train/replay_steps", "train/entropy"):
        assert math.isfinite(m[key]), key
    assert m["train/replay_steps"] == 10 and m["train/replay_transitions"] == 9
    assert m["train/updates"] == 3 and m["train/random_actions"] == 1.0
    assert learner.updates_for(1000) == 600


def test_sac_pixels_trains_the_encoder_through_the_critic_only():
    assert make_learner("sac-pixels", STEER).decoder is None
    learner = _learner(encoder_loss="critic")
    learner.add_episode(_episode())
    before = _params(learner.encoder)
    m = learner.train(2)
    assert "losses/vae_recon" not in m and math.isfinite(m["losses/critic"])
    assert any(not torch.equal(a, b) for a, b in zip(before, learner.encoder.parameters()))


def test_checkpoint_round_trip_resumes_identically(tmp_path):
    episodes = [_episode(30, seed=1), _episode(25, seed=2, end="truncated")]
    a = _learner(seed=3)
    for ep in episodes:
        a.add_episode(ep)
    a.train(3)
    a.save(tmp_path / "ckpt")
    assert not list(tmp_path.glob("**/*.pt")) and not list(tmp_path.glob("**/*.pkl"))
    b = _learner(seed=99)  # another seed: everything must come from the checkpoint
    b.load(tmp_path / "ckpt")
    assert b.policy_version == a.policy_version and b.replay.steps == 0
    for ep in episodes:  # as trainer/core.py does on resume
        b.add_episode(ep)
    assert b.episodes_added == a.episodes_added and b.replay.steps == a.replay.steps
    ma, mb = a.train(2), b.train(2)
    assert ma == mb
    for k, v in a.policy_weights().items():
        assert np.array_equal(v, b.policy_weights()[k]), k
    for (k, v), w in zip(a.critic_target.state_dict().items(),
                         b.critic_target.state_dict().values()):
        assert torch.equal(v, w), k


def test_load_refuses_another_task(tmp_path):
    a = _learner(task=STEER)
    a.save(tmp_path)
    with pytest.raises(ValueError, match="same task"):
        _learner(task=SPEED).load(tmp_path)


# --- config and registry -------------------------------------------------------------------------
def test_presets():
    assert SACConfig.preset() == SACConfig.preset("paper") == SACConfig()
    paper = SACConfig()
    assert (paper.lr, paper.batch_size, paper.updates_per_episode, paper.gamma, paper.tau) == (
        1e-4, 128, 600, 0.99, 0.005)
    assert {"paper", "fast"} <= set(SACConfig.preset_names())
    fast = SACConfig.preset("fast")
    assert (fast.latent, fast.hidden, fast.layers) == (paper.latent, paper.hidden, paper.layers)
    assert SACConfig.preset("paper", batch_size=4).batch_size == 4
    ratio = SACConfig(utd_ratio=0.5, min_updates=100)
    assert (ratio.updates_for(1000), ratio.updates_for(50), paper.updates_for(50)) == (
        500, 100, 600)
    with pytest.raises(ValueError, match="unknown SAC preset 'nope'.*fast.*paper"):
        SACConfig.preset("nope")
    with pytest.raises(ValueError, match="no field"):
        SACConfig.preset("paper", bogus=1)
    with pytest.raises(ValueError, match="encoder_loss"):
        SACConfig(encoder_loss="pixels")


def test_registry_builds_sac():
    policy = make_policy("sac", PolicyContext(task=STEER, seed=4))
    assert isinstance(policy, SACPolicy) and policy.name == "sac"
    learner = make_learner("sac", STEER, preset="fast", seed=4)
    assert isinstance(learner, SACLearner) and learner.config == SACConfig.preset("fast")
    assert make_learner("sac", STEER).config_hash() != learner.config_hash()
    with pytest.raises(ValueError, match="unknown SAC preset"):
        make_learner("sac", STEER, preset="nope")
    assert make_policy("sac-pixels", PolicyContext(task=SPEED)).sizes.action_dim == 2


# --- one real sim episode ------------------------------------------------------------------------
class _Cfg:
    SIM = True
    L2D_WARMUP_STEPS = 0
    L2D_MAX_EPISODE_STEPS = 30


def test_learns_from_a_real_sim_episode(tmp_path):
    from donkey_l2d.tubs import load_episode
    from donkey_l2d.vehicle import drive

    result = drive(_Cfg(), model="sac", episodes=1, car_path=tmp_path, quiet=True)
    episode = load_episode(result.tubs[0], STEER)
    assert episode.images.shape[1:] == (120, 160, 3) and 1 < len(episode) <= 30
    learner = _learner()
    learner.add_episode(episode)
    m = learner.train(2)
    assert m["train/replay_steps"] == len(episode) and math.isfinite(m["losses/critic"])
    assert np.allclose(learner.replay.tails[1, -3:],
                       [episode.actions[0, 0], 0.0, episode.speeds[0]])
