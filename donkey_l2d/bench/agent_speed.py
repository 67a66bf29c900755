"""``donkey-l2d bench latency`` and ``bench updates``: an agent's speed on this machine.

latency: the car-side step (preprocess + policy) on one thread over 1000 frames of the sim's
camera, with trained-size weights loaded. updates: seconds per learner update at the agent's
configured batch, and what the updates after one full 1000-step episode cost.
"""

from __future__ import annotations

import contextlib
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path
from typing import cast

import numpy as np

from ..agents import PolicyContext, make_learner, make_policy
from ..agents.base import Episode, Learner, TrainablePolicy
from ..cpu import cpu_info
from ..sim.world import SimConfig, SimWorld
from ..tasks import MAX_EPISODE_STEPS, get_task


def _one_thread() -> None:
    import cv2
    import torch

    cv2.setNumThreads(1)
    torch.set_num_threads(1)


def _frames(n: int, seed: int = 0) -> list[np.ndarray]:
    world = SimWorld(SimConfig(track="1", seed=seed))
    frames = []
    for i in range(n):
        world.step(0.114 + 0.3 * np.sin(i / 15), 0.2)
        frames.append(world.observe().image)
    return frames


def bench_latency(agent: str, steps: int = 1000, preset: str | None = None) -> dict:
    _one_thread()
    task = get_task("steer")
    # an agent with a learner has a trainable policy
    policy = cast(TrainablePolicy, make_policy(agent, PolicyContext(task=task, preset=preset)))
    learner = make_learner(agent, task, preset=preset)
    policy.load_weights(learner.policy_weights(), 1)  # trained-size weights, not "untrained"
    state = policy.initial_state()
    frames = _frames(min(steps, 200))
    times = np.empty(steps)
    for i in range(steps):
        img = frames[i % len(frames)]
        t0 = time.perf_counter()
        _, state = policy.act(img, 0.5, state)
        times[i] = time.perf_counter() - t0
    ms = times[10:] * 1000  # the first calls warm caches
    return {"bench": "latency", "agent": agent, "steps": steps, "threads": 1,
            "cpu": cpu_info(threads=1),
            "p50_ms": round(float(np.median(ms)), 4),
            "p99_ms": round(float(np.percentile(ms, 99)), 4), "max_ms": round(float(ms.max()), 4)}


def synthetic_episode(steps: int, seed: int = 0) -> Episode:
    """Sim frames with random actions: the right shapes and pixel statistics for timing."""
    rng = np.random.default_rng(seed)
    frames = _frames(min(steps, 100), seed)
    images = np.stack([frames[i % len(frames)] for i in range(steps)])
    rewards = np.ones(steps, np.float32)
    terminal = np.zeros(steps, bool)
    truncated = np.zeros(steps, bool)
    truncated[-1] = True
    return Episode(episode_id=f"{seed:032x}", images=images,
                   speeds=rng.uniform(0.3, 0.6, steps).astype(np.float32),
                   actions=rng.uniform(-1, 1, (steps, 2)).astype(np.float32), rewards=rewards,
                   terminal=terminal, truncated=truncated)


def bench_updates(agent: str, preset: str | None = None, updates: int = 50,
                  threads: int | None = None, beside_car: bool = False,
                  device: str | None = None) -> dict:
    """``beside_car``: a sim car (``manage.py drive --sim`` in a fresh l2d car folder, the
    agent's untrained policy, unpaced: one busy core, the worst a car beside a trainer does)
    drives for the whole timing, as in the README's one-machine setup."""
    from ..torch_threads import use_trainer_threads

    n = use_trainer_threads(threads, car_beside=beside_car)
    learner = make_learner(agent, get_task("steer"), preset=preset, device=device)
    learner.add_episode(synthetic_episode(MAX_EPISODE_STEPS))
    on = str(getattr(learner, "device", "cpu"))
    with sim_car_beside(agent) if beside_car else contextlib.nullcontext() as car:
        learner.train(updates=min(5, updates))  # warm-up: allocations, first-call overheads
        _sync(on)
        t0 = time.perf_counter()
        learner.train(updates=updates)  # its metrics are read back: the GPU has finished
        s_per_update = (time.perf_counter() - t0) / updates
        car_steps = car.steps() if car else None
    flops = _flops_per_update(learner)
    per_episode = learner.updates_for(MAX_EPISODE_STEPS)
    return {"bench": "updates", "agent": agent, "preset": preset or "default",
            "updates_timed": updates, "threads": n, "beside_car": beside_car,
            "cpu": cpu_info(threads=n), "device": on, "gpu": gpu_info(on),
            "car_steps_while_timed": car_steps,
            "s_per_update": round(s_per_update, 5), "updates_per_full_episode": per_episode,
            "gflop_per_update": None if flops is None else round(flops / 1e9, 2),
            "gflop_per_s": None if flops is None else round(flops / 1e9 / s_per_update, 1),
            "train_s_per_full_episode": round(s_per_update * per_episode, 3)}


def _flops_per_update(learner: Learner) -> float | None:
    """The floating-point operations of one update, counted by torch (matrix products and
    convolutions: what bounds the update; None for a learner without torch)."""
    if not hasattr(learner, "device"):
        return None
    from torch.utils.flop_counter import FlopCounterMode

    counter = FlopCounterMode(display=False)
    with counter:
        learner.train(updates=1)
    return float(counter.get_total_flops())


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        import torch

        torch.cuda.synchronize()


def gpu_info(device: str) -> dict | None:
    """The GPU a CUDA timing ran on (None on the CPU)."""
    if not device.startswith("cuda"):
        return None
    import torch

    p = torch.cuda.get_device_properties(0)
    return {"name": p.name, "memory_gib": round(p.total_memory / 2**30, 1),
            "capability": f"{p.major}.{p.minor}", "torch_cuda": torch.version.cuda}


class _CarBeside:
    def __init__(self, proc: subprocess.Popen, data: Path) -> None:
        self.proc, self.data = proc, data

    def steps(self) -> int:
        """Records the car has written so far (tub catalogs: one line a step). The car removes
        the tub of an episode that did not count while this reads, so a catalog may vanish
        between the listing and the open."""
        n = 0
        for catalog in self.data.glob("*/*.catalog"):
            try:
                with open(catalog) as f:
                    n += sum(1 for _ in f)
            except FileNotFoundError:
                pass
        return n


def _die_with_parent() -> None:
    """Linux: the car gets SIGTERM when the benchmark dies (killed by ``timeout`` it runs no
    ``finally``): an orphaned car would spin a core until someone notices."""
    import ctypes
    import signal

    try:
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except OSError:
        pass


@contextlib.contextmanager
def sim_car_beside(agent: str, start_timeout_s: float = 120.0) -> Iterator[_CarBeside]:
    """A sim car driving in its own process until the block ends; yields once it drives."""
    from ..carfolder import create_car
    from ..trainer.loop import stop_process

    with tempfile.TemporaryDirectory(prefix="l2d-car-beside-") as tmp:
        car = create_car(Path(tmp) / "car", quiet=True)
        with open(car / "myconfig.py", "a") as f:
            f.write("\nSIM = True\n")
        log = open(Path(tmp) / "car.log", "w")
        proc = subprocess.Popen([sys.executable, "manage.py", "drive", "--model", agent, "--sim"],
                                cwd=car, stdout=log, stderr=subprocess.STDOUT,
                                start_new_session=True, preexec_fn=_die_with_parent)
        try:
            beside = _CarBeside(proc, car / "data")
            deadline = time.monotonic() + start_timeout_s
            while beside.steps() == 0:
                if proc.poll() is not None or time.monotonic() > deadline:
                    log.flush()
                    raise RuntimeError("the sim car beside the trainer did not start driving: "
                                       + (Path(tmp) / "car.log").read_text()[-1500:])
                time.sleep(0.2)
            yield beside
        finally:
            stop_process(proc)
            log.close()
