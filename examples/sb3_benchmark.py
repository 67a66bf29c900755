"""Benchmark your own algorithm on L2D: a Stable-Baselines3 SAC agent on the gymnasium env,
measured with the same protocol as our agents.

    pip install '.[sb3]'    # from a clone of the repository
    python examples/sb3_benchmark.py --track 1 --steps 20000

Task 1: the env is the car's MDP (``donkey_l2d.envs.L2DEnv``: the car's parts, 20 Hz, +1 per
step, -10 for driving off, 1000-step episodes, 20 warm-up steps standing still); the agent sees
the 40x40 grayscale view and the measured speed and steers (Task 1 holds 0.5 m/s). Every
training episode is logged, so the L2D count "driving steps before the first full episode"
comes out as for ``donkey-l2d bench task1`` (``bench.task1.first_full``).

Task 2: the trained model, deterministic, drives 5 episodes on each track through
``bench.evaluate.evaluate_returns``, the function ``bench task2`` uses, with the same seeds.

Swap ``SAC`` for your algorithm: only ``train`` knows about SB3. Note the difference from the
L2D loop: SB3 trains between env steps (the car would stop for that); the step counts compare,
the wall clock does not.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

from donkey_l2d.bench.evaluate import WARMUP_STEPS, evaluate_returns
from donkey_l2d.bench.meta import run_meta, write_json
from donkey_l2d.envs import L2DEnv
from donkey_l2d.preprocess import Preprocess
from donkey_l2d.trainer.loop import first_full


class SteerOnly(gym.Wrapper):
    """Task 1 for an off-the-shelf agent: observe ``{view (1, 40, 40), speed}``, act with the
    steering alone; logs every episode's return and length (the L2D counts need them)."""

    def __init__(self, env: L2DEnv) -> None:
        super().__init__(env)
        self.observation_space = gym.spaces.Dict({
            "view": env.observation_space["view"],  # (1, 40, 40) uint8, channel first
            "speed": env.observation_space["speed"]})
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.episodes: list[dict] = []
        self._ret = 0.0
        self._steps = 0

    def _obs(self, obs: dict) -> dict:
        return {"view": obs["view"], "speed": obs["speed"]}

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        self._ret, self._steps = 0.0, 0
        return self._obs(obs), info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step((float(action[0]), 0.0))
        self._ret += reward
        self._steps += 1
        if terminated or truncated:
            self.episodes.append({"return": self._ret, "steps": self._steps,
                                  "terminal": terminated})
        return self._obs(obs), reward, terminated, truncated, info


class SB3Driver:
    """The car's policy interface (``initial_state``, ``act(image, speed, state)``) around an
    SB3 model, so the benchmark's evaluation drives it like any of our policies. SB3's SAC
    is not recurrent: its state is None."""

    def __init__(self, model) -> None:
        self.model = model
        self.pre = Preprocess()

    def initial_state(self) -> None:
        return None

    def act(self, image: np.ndarray, speed: float, state: None
            ) -> tuple[tuple[float, float], None]:
        obs = {"view": self.pre(image)[None], "speed": np.array([speed], np.float32)}
        action, _ = self.model.predict(obs, deterministic=True)
        return (float(action[0]), 0.0), None


def train(env: SteerOnly, steps: int, seed: int, learning_starts: int):
    from stable_baselines3 import SAC

    model = SAC("MultiInputPolicy", env, buffer_size=min(steps, 100_000),
                learning_starts=learning_starts, batch_size=128, seed=seed, verbose=0,
                policy_kwargs={"net_arch": [64, 64]})
    model.learn(total_timesteps=steps, progress_bar=False)
    return model


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], allow_abbrev=False)
    p.add_argument("--track", default="1", help="the track to train on (1, 2, 3)")
    p.add_argument("--steps", type=int, default=20_000, help="training env steps")
    p.add_argument("--learning-starts", type=int, default=1000,
                   help="random-action steps before SAC starts learning (default 1000)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default 0)")
    p.add_argument("--eval-episodes", type=int, default=5, help="Task 2 episodes per track")
    p.add_argument("--out", default=None, help="results JSON (default: runs/sb3-<time>.json)")
    return p


def main(argv: list[str] | None = None) -> dict:
    args = _parser().parse_args(argv)
    env = SteerOnly(L2DEnv(track=args.track, task="steer", include_view=True,
                           warmup_steps=WARMUP_STEPS))
    env.reset(seed=args.seed)
    t0 = time.monotonic()
    model = train(env, args.steps, args.seed, args.learning_starts)
    train_s = time.monotonic() - t0
    task1 = first_full(env.episodes)
    driver = SB3Driver(model)
    task2 = {t: evaluate_returns(driver, t, episodes=args.eval_episodes) for t in ("1", "2", "3")}
    result = {"bench": "sb3-example", "algorithm": "stable-baselines3 SAC", "track": args.track,
              "seed": args.seed, "steps": args.steps, "train_s": round(train_s, 1),
              "episodes": len(env.episodes), "task1": task1,
              "returns": [e["return"] for e in env.episodes],
              "task2_pct": {t: {"mean": r["mean_pct"], "std": r["std_pct"]}
                            for t, r in task2.items()}, "meta": run_meta()}
    out = Path(args.out or f"runs/sb3-{time.strftime('%Y%m%d-%H%M%S')}.json")
    write_json(out, result)
    got = task1["steps"]
    print(f"Task 1 (Track {args.track}): " + (f"first full episode after {got} steps"
          if got is not None else f"no full episode in {args.steps} steps")
          + f" ({len(env.episodes)} episodes, {train_s:.0f} s)")
    print("Task 2, % of max return: " + ", ".join(
        f"T{t} {r['mean_pct']:.0f} ± {r['std_pct']:.0f}" for t, r in task2.items()))
    print(f"results: {out}")
    return result


if __name__ == "__main__":
    main()
