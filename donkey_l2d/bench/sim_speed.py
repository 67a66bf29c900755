"""``donkey-l2d bench sim``: simulator throughput on one thread (physics + render at 160x120)."""

from __future__ import annotations

import time

import numpy as np

from ..cpu import cpu_info
from ..parts.speed_controller import PDSpeedController
from ..sim.expert import ExpertDriver
from ..sim.world import SimConfig, SimWorld
from ..tasks import MAX_EPISODE_STEPS


def _single_thread() -> None:
    import cv2

    cv2.setNumThreads(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:  # pragma: no cover - torch is a dependency, but the sim needs none
        pass


def bench_sim(steps: int = 5000, track: str = "1", seed: int = 0,
              episode_steps: int = MAX_EPISODE_STEPS, look: str = "room") -> dict:
    """Time ``world.step`` (physics + ground truth) and ``world.observe`` (render + odometry)
    while the expert drives; the expert's own time is not counted."""
    _single_thread()
    world = SimWorld(SimConfig(track=track, seed=seed, look=look))
    expert = ExpertDriver(world.track, world.car.p)
    pd = PDSpeedController()
    obs = world.reset()
    step_s = np.empty(steps)
    render_s = np.empty(steps)
    for i in range(steps):
        if i and i % episode_steps == 0:
            obs = world.reset()
            pd.reset()
        t = world.truth
        angle, setpoint = expert.act(t.x, t.y, t.heading, obs.speed)
        throttle = pd.run(setpoint, obs.speed)
        t0 = time.perf_counter()
        world.step(angle, throttle)
        t1 = time.perf_counter()
        obs = world.observe()
        t2 = time.perf_counter()
        step_s[i], render_s[i] = t1 - t0, t2 - t1
    total = step_s + render_s
    return {
        "bench": "sim", "track": world.track.name, "look": look, "steps": steps, "threads": 1,
        "cpu": cpu_info(threads=1),
        "steps_per_s": round(steps / float(total.sum()), 1),
        "step_ms_p50": round(float(np.median(total)) * 1e3, 4),
        "step_ms_p99": round(float(np.percentile(total, 99)) * 1e3, 4),
        "physics_ms_p50": round(float(np.median(step_s)) * 1e3, 4),
        "render_ms_p50": round(float(np.median(render_s)) * 1e3, 4),
        "render_ms_p99": round(float(np.percentile(render_s, 99)) * 1e3, 4),
        "image_shape": list(obs.image.shape),
    }
