"""The evaluation protocol of the benchmark, for any policy: ours from a weights file, the sim
expert, or a user's own (a Stable-Baselines3 model, see ``examples/``).

A policy here is anything with ``initial_state()`` and ``act(image, speed, state) ->
((steering, speed), state)`` (the car's interface, ``agents.base.Policy``); the evaluator
holds the state, fresh at each episode's start. Episodes run on
:class:`~donkey_l2d.envs.L2DEnv`, the same parts the car runs, with the car's 20 warm-up
steps standing still; episode ``e`` of an evaluation is seeded ``seed + e`` (lighting,
trim, friction, noise), so two methods meet the same conditions.

- Task 2 (``evaluate_returns``): return per episode, as % of the maximum 1000.
- Task 3 (``lap_times``): lap times from a flying start (the first lap, from standstill, is
  not counted), from the sim's ground-truth lap marks.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..config import L2DSettings
from ..sim.world import SimConfig
from ..tasks import FULL_RETURN, MAX_EPISODE_STEPS, get_task

if TYPE_CHECKING:
    from ..agents.base import Policy
    from ..agents.simple import ExpertPolicy
    from ..envs import L2DEnv

    #: a policy, or ``make(env) -> policy`` for one made per env (the expert)
    PolicyOrMaker = Policy | Callable[[L2DEnv], Policy]

WARMUP_STEPS = L2DSettings.L2D_WARMUP_STEPS  #: the car's warm-up standing still (L2D_FACTS)


def load_policy_file(path: str | Path, task: str = "steer", deterministic: bool = True) -> Policy:
    """A trained policy from a ``.l2dw`` weights file (checked; no pickle), acting without
    exploration by default."""
    from ..agents import PolicyContext, load_policy

    if not Path(path).is_file():
        raise ValueError(f"no weights file {path}")
    policy, _ = load_policy(str(path), PolicyContext(task=get_task(task),
                                                     deterministic=deterministic))
    return policy


def run_episode(policy: PolicyOrMaker, env: L2DEnv, seed: int, max_steps: int | None = None,
                stop_after_laps: int | None = None) -> dict:
    """One episode; ``policy`` may be a callable ``make(env) -> policy`` (the expert needs the
    env's world, which exists after reset)."""
    obs, restarts = _clean_start(env, seed)
    if callable(policy) and not hasattr(policy, "act"):
        policy = policy(env)
    # the ignore: a callable with an ``act`` is a policy; mypy's hasattr narrowing vouches for
    # its .act only
    state = policy.initial_state()  # type: ignore[union-attr]
    truth: dict[str, Any]
    ret, steps, terminated, truth = 0.0, 0, False, {"laps": 0, "lap_times": ()}
    limit = max_steps or env.max_episode_steps
    while steps < limit:
        (steering, speed), state = policy.act(obs["image"], float(obs["speed"][0]), state)
        obs, reward, terminated, truncated, info = env.step((steering, speed))
        ret += reward
        steps += 1
        truth = info["truth"]
        if terminated or truncated:
            break
        if stop_after_laps is not None and truth["laps"] >= stop_after_laps:
            break
    return {"seed": seed, "restarts": restarts, "return": round(ret, 3), "steps": steps,
            "terminated": terminated, "laps": int(truth["laps"]),
            "lap_times": [round(t, 3) for t in truth["lap_times"]]}


def _clean_start(env: L2DEnv, seed: int) -> tuple[dict[str, np.ndarray], int]:
    """Reset; the env redraws a start the detector reads as "off track" (the sim's glare
    lighting, 3 % of draws, can fool the fixed threshold), as the car's sim does and an
    operator would. (observation, redraws)."""
    from ..envs.l2d_env import INFO_START_REDRAWS

    obs, info = env.reset(seed=seed)
    return obs, info[INFO_START_REDRAWS]


def evaluate_returns(policy: PolicyOrMaker, track: str, episodes: int = 5, seed: int = 1000,
                     task: str = "steer", look: str = "room") -> dict:
    """Task 2: ``episodes`` episodes of 1000 steps on ``track``; mean and std of the return
    as % of 1000."""
    from ..envs import L2DEnv

    env = L2DEnv(track=track, task=task, warmup_steps=WARMUP_STEPS,
                 max_episode_steps=MAX_EPISODE_STEPS, sim_config=SimConfig(look=look))
    rows = [run_episode(policy, env, seed + e) for e in range(episodes)]
    pct = [100.0 * r["return"] / FULL_RETURN for r in rows]
    return {"track": track, "episodes": rows, "return_pct": [round(p, 2) for p in pct],
            "mean_pct": round(float(np.mean(pct)), 2), "std_pct": round(float(np.std(pct)), 2)}


def lap_times(policy: PolicyOrMaker, track: str = "1", laps: int = 5, seed: int = 2000,
              task: str = "speed", max_steps: int = 4000, look: str = "room") -> dict:
    """Task 3: drive until ``laps`` flying laps are done (plus the first, from standstill), or
    the car leaves the track; mean over the flying laps. One long episode: the 1000-step limit
    of training does not apply to the lap-time test."""
    from ..envs import L2DEnv

    env = L2DEnv(track=track, task=task, warmup_steps=WARMUP_STEPS, max_episode_steps=max_steps,
                 sim_config=SimConfig(look=look))
    ep = run_episode(policy, env, seed, max_steps=max_steps, stop_after_laps=laps + 1)
    flying = ep["lap_times"][1:laps + 1]
    return {"track": track, "laps_wanted": laps, "flying_laps": len(flying),
            "lap_times_s": flying, "first_lap_s": ep["lap_times"][0] if ep["lap_times"] else None,
            "mean_lap_s": round(float(np.mean(flying)), 3) if len(flying) == laps else None,
            "left_track": ep["terminated"], "steps": ep["steps"], "seed": ep["seed"],
            "restarts": ep["restarts"]}


def expert(task: str = "speed") -> Callable[[L2DEnv], ExpertPolicy]:
    """The sim expert (the "human" row): it drives from ground truth, so it is made per env."""
    from ..agents.simple import ExpertPolicy

    # the ignore: the env's world exists once it is reset, and run_episode resets it first
    return lambda env: ExpertPolicy(env.world, get_task(task))  # type: ignore[arg-type]
