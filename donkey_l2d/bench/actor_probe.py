"""``donkey-l2d bench actor-probe``: why a Dreamer run ends episode after episode at one spot.

It loads a run's trainer checkpoint and replay as the trainer resumes them, filters the last
few episodes through the world model as the car drove them, and reports along each: the
actor's pre-tanh mean and spread for the steering (where ``tanh`` is flat, ``1 - tanh^2``
near 0, the mean gets almost no gradient back, whatever the returns say), the share of steps
the car's action (mode + exploration noise, clipped) was at the bound, the world model's
continue probability and reward for each step's action (does it see the crash coming?), and
the value. At a few steps before each crash it imagines ``horizon`` steps from the filtered
state with the first steering fixed at -1 .. +1 and the actor after: the returns the actor is
trained on, per first action. A model that prefers another steering there while the actor
stays at the bound points at the actor's optimisation; flat returns point at the model or
the value.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch

from ..agents.dreamer.learner import DreamerLearner, lambda_returns
from ..agents.dreamer.networks import VIEW
from ..agents.dreamer.replay import SequenceReplay
from ..trainer.stuck import SATURATED

#: the first steering of the imagined rollouts at the probe points
FIRST_STEERING = (-1.0, -0.5, 0.0, 0.5, 1.0)
#: probe points: this many steps before an episode's last record
BEFORE_END = (15, 8, 3)
SAMPLES = 16  #: imagined rollouts per first action (their returns are averaged)


def trainer_dir(run: str | Path) -> Path:
    """A trainer data dir, or a run folder holding one (``bench learn``'s ``seed<N>``)."""
    run = Path(run)
    for d in (run, run / "trainer"):
        if (d / "checkpoint" / "state.json").is_file():
            return d
    raise ValueError(f"{run}: no trainer checkpoint there (give a trainer --data-dir, or a "
                     "bench learn/task1 run folder with trainer/checkpoint/)")


def _episodes(replay: SequenceReplay) -> list[np.ndarray]:
    """Slot indices of each episode in the replay, oldest first."""
    oldest = (replay.ptr - replay.steps) % replay.capacity
    idx = (oldest + np.arange(replay.steps)) % replay.capacity
    starts = [i for i, slot in enumerate(idx) if replay.first[slot] > 0.5] + [len(idx)]
    return [idx[a:b] for a, b in zip(starts, starts[1:])]


def _batch(learner: DreamerLearner, slots: np.ndarray) -> dict[str, torch.Tensor]:
    r = learner.replay
    views = torch.from_numpy(r.views[slots]).float().div_(255.0).sub_(0.5)
    first = torch.from_numpy(r.first[slots]).clone()
    first[0] = 1.0
    b = {"obs": views.view(1, -1, 1, VIEW, VIEW), "first": first.view(1, -1),
         "speed": torch.from_numpy(r.speeds[slots]).view(1, -1),
         "action": torch.from_numpy(r.actions[slots]).unsqueeze(0),
         "prev_action": torch.from_numpy(r.prev_actions[slots]).unsqueeze(0),
         "reward": torch.from_numpy(r.rewards[slots]).view(1, -1),
         "cont": torch.from_numpy(r.cont[slots]).view(1, -1)}
    return {k: v.to(learner.device) for k, v in b.items()}


def _imagined_return(learner: DreamerLearner, feat: torch.Tensor, steering: float) -> float:
    """Mean lambda-return of ``SAMPLES`` rollouts from ``feat`` whose first steering is
    fixed (the speed action, if any, the actor's)."""
    c, s = learner.config, learner.sizes
    start = feat.expand(SAMPLES, -1)
    z, h = start[:, : s.stoch], start[:, s.stoch :]
    feats = [start]
    for k in range(c.horizon):
        mean, std = learner.actor(feats[-1])
        a = torch.tanh(mean + std * learner._randn(mean))
        if k == 0:
            a = a.clone()
            a[:, 0] = steering
        h = learner.rssm.deter_step(z, a, h)
        pm, ps = learner.rssm.prior(h)
        z = pm + ps * learner._randn(pm)
        feats.append(torch.cat([z, h], -1))
    states = torch.stack(feats)
    rewards = learner.reward(states[1:]).squeeze(-1)
    disc = c.gamma * torch.sigmoid(learner.cont(states[1:]).squeeze(-1))
    values = learner.value_target(states).squeeze(-1)
    return float(lambda_returns(rewards, values, disc, c.lam)[0].mean())


def probe_episode(learner: DreamerLearner, slots: np.ndarray) -> dict:
    b = _batch(learner, slots)
    post = learner.observe(b)
    feat = torch.cat([post["z"], post["h"]], -1)[0]
    mean, std = learner.actor(feat)
    nxt = learner._next_state(feat, b["action"][0])
    cont = torch.sigmoid(learner.cont(nxt).squeeze(-1))
    reward = learner.reward(nxt).squeeze(-1)
    value = learner.value(feat).squeeze(-1)
    taken = b["action"][0, :, 0]
    mu = mean[:, 0]
    n = len(slots)
    points = {}
    for k in BEFORE_END:
        if k < n:
            t = n - 1 - k
            points[str(k)] = {str(a): round(_imagined_return(learner, feat[t : t + 1], a), 3)
                              for a in FIRST_STEERING}
    return {
        "steps": n, "terminal": bool(b["cont"][0, -1] < 0.5),
        "steering_taken": [round(float(x), 3) for x in taken],
        "steering_mean_pre_tanh": [round(float(x), 3) for x in mu],
        "steering_std_pre_tanh": [round(float(x), 4) for x in std[:, 0]],
        "tanh_slope": [round(float(x), 4) for x in 1 - torch.tanh(mu) ** 2],
        "saturated_taken": round(float((taken.abs() > SATURATED).float().mean()), 3),
        "saturated_mode": round(float((torch.tanh(mu).abs() > SATURATED).float().mean()), 3),
        "continue_predicted": [round(float(x), 3) for x in cont],
        "reward_predicted": [round(float(x), 3) for x in reward],
        "reward": [round(float(x), 3) for x in b["reward"][0]],
        "value": [round(float(x), 3) for x in value],
        "imagined_return_by_first_steering": points,
        **(_speed_of(b["action"][0, :, 1], mean[:, 1], std[:, 1]) if mean.shape[-1] > 1 else {}),
    }


def _speed_of(taken: torch.Tensor, mu: torch.Tensor, std: torch.Tensor) -> dict:
    """Task 3's speed output along the episode, as the steering's above: a speed pinned at a
    bound (the set-point's minimum or maximum) is the same saturation in the other action."""
    return {"speed_taken": [round(float(x), 3) for x in taken],
            "speed_mean_pre_tanh": [round(float(x), 3) for x in mu],
            "speed_std_pre_tanh": [round(float(x), 4) for x in std],
            "speed_saturated_taken": round(float((taken.abs() > SATURATED).float().mean()), 3),
            "speed_saturated_mode": round(float((torch.tanh(mu).abs() > SATURATED).float()
                                                .mean()), 3)}


def probe_run(run: str | Path, episodes: int = 5) -> dict:
    """The last ``episodes`` episodes of a Dreamer run, probed (see the module docstring)."""
    from ..trainer.core import TrainerCore

    data = trainer_dir(run)
    state = json.loads((data / "checkpoint" / "state.json").read_text())
    if state.get("agent") != "dreamer":
        raise ValueError(f"{data}: a run of agent {state.get('agent')!r}; the probe reads "
                         "Dreamer runs")
    preset, overrides = _config_of(data)
    core = TrainerCore("dreamer", data, task=state.get("task", "steer"), preset=preset,
                       overrides=overrides)
    learner = core.learner
    assert isinstance(learner, DreamerLearner)
    eps = _episodes(learner.replay)[-episodes:]
    with torch.no_grad():
        probed = [probe_episode(learner, slots) for slots in eps]
    return {"bench": "actor-probe", "run": str(data), "preset": preset, "set": overrides,
            "policy_version": core.policy_version,
            "episodes_in_replay": len(core.index), "probed": probed,
            "summary": [_summary_line(p) for p in probed]}


def _config_of(data: Path) -> tuple[str, dict[str, str]]:
    """The preset the run trained with and its ``--set`` fields, from the learner's
    checkpoint config: the preset it differs from least (the device left as it is here)."""
    from ..agents.dreamer.config import DreamerConfig

    meta = json.loads((data / "checkpoint" / "learner" / "dreamer.json").read_text())
    config = {k: v for k, v in meta.get("config", {}).items() if k != "device"}

    def differing(name: str) -> dict[str, str]:
        preset = DreamerConfig.preset(name).to_dict()
        return {k: str(v) for k, v in config.items() if preset.get(k) != v}

    name = min(DreamerConfig.preset_names(), key=lambda n: len(differing(n)))
    return name, differing(name)


def _summary_line(p: dict) -> dict:
    mu = np.abs(p["steering_mean_pre_tanh"])
    last = p["continue_predicted"][-3:]
    return {"steps": p["steps"], "terminal": p["terminal"],
            "saturated_taken": p["saturated_taken"], "saturated_mode": p["saturated_mode"],
            "median_abs_mean_pre_tanh": round(float(np.median(mu)), 3),
            "median_tanh_slope": round(float(np.median(p["tanh_slope"])), 4),
            "median_std_pre_tanh": round(float(np.median(p["steering_std_pre_tanh"])), 4),
            "continue_predicted_last3": last,
            "imagined_return_by_first_steering": p["imagined_return_by_first_steering"],
            **({"speed_median_mean_pre_tanh":
                round(float(np.median(p["speed_mean_pre_tanh"])), 3),
                "speed_saturated_taken": p["speed_saturated_taken"],
                "speed_saturated_mode": p["speed_saturated_mode"]}
               if "speed_mean_pre_tanh" in p else {})}


def print_probe(result: dict) -> None:
    """One paragraph per probed episode, oldest first."""
    print(f"{result['run']}: policy v{result['policy_version']}, "
          f"{result['episodes_in_replay']} episodes; the last {len(result['summary'])}:")
    for i, p in enumerate(result["summary"], -len(result["summary"])):
        end = "crash" if p["terminal"] else "no crash"
        cont = " ".join(f"{c:.2f}" for c in p["continue_predicted_last3"])
        print(f"episode {i:+d}: {p['steps']} steps, {end}; steering at its bound on "
              f"{100 * p['saturated_taken']:.0f}% of steps (the mode on "
              f"{100 * p['saturated_mode']:.0f}%); pre-tanh mean |{p['median_abs_mean_pre_tanh']}|"
              f" (tanh slope {p['median_tanh_slope']}), std {p['median_std_pre_tanh']}; "
              f"predicted continue on the last 3 steps: {cont}")
        if "speed_median_mean_pre_tanh" in p:
            print(f"    speed: pre-tanh mean {p['speed_median_mean_pre_tanh']} (median; -: the "
                  f"set-point's minimum side), at its bound on "
                  f"{100 * p['speed_saturated_taken']:.0f}% of steps (the mode on "
                  f"{100 * p['speed_saturated_mode']:.0f}%)")
        for k, by in p["imagined_return_by_first_steering"].items():
            row = "  ".join(f"{a}: {r:.2f}" for a, r in by.items())
            print(f"    {k} steps before the end, imagined return by first steering: {row}")
