"""The whole L2D loop in one call, for benchmarks: broker + trainer + N sim cars.

Each car is a real donkeycar Vehicle built by ``vehicle.drive`` from the l2d template's
settings, talking MQTT to a real ``TrainerService``; only the processes are threads of this one
(so a benchmark needs no process management). The summary says, per episode, what the car
and the trainer spent their time on.
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

from .brokers import EmbeddedBroker
from .tasks import FULL_RETURN
from .trainer.core import TrainerCore
from .trainer.service import TrainerService
from .vehicle import DriveResult, drive

#: the run's final policy, in the weights wire format (``manage.py drive --model <file>``)
POLICY_FILE = "policy.l2dw"


@dataclass(frozen=True)
class LoopConfig:
    agent: str = "example"
    tracks: tuple[str, ...] = ("1",)  #: one sim car per entry (car1, car2, ...)
    episodes: int = 5  #: per car; the run also stops at max_steps or the first full episode
    max_steps: int | None = None  #: driving steps over all cars
    stop_at_full: bool = True
    task: str = "steer"
    train_while_driving: bool = False
    updates: int | None = None
    preset: str | None = None
    seed: int = 0
    episode_steps: int = 1000
    warmup_steps: int = 20
    broker: str | None = None  #: default: an embedded broker on a free port
    realtime: bool = False  #: pace the sim cars at 20 Hz, as a real car drives
    max_wall_s: float | None = None  #: also stop after this much wall clock
    init_from: str | None = None  #: a learner checkpoint folder to start from (Task 3)
    #: also stop once this many episodes in a row drove their full length with returns within
    #: CONVERGED_SPREAD of each other ("trained to convergence", Task 3)
    converge_episodes: int | None = None
    threads: int | None = None  #: the trainer's torch threads (default: torch_threads' rule)
    look: str = "room"  #: the sim cars' camera look (SimConfig.look)


@dataclass
class LoopResult:
    config: dict
    episodes: list[dict] = field(default_factory=list)
    wall_s: float = 0.0
    first_full: dict | None = None

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2)


class _CarSettings:
    """A car's config.py, as the l2d template would hold it."""

    def __init__(self, cfg: LoopConfig, index: int, track: str, url: str) -> None:
        self.SIM = True
        self.SIM_TRACK = track
        self.SIM_SEED = cfg.seed + index
        self.L2D_CAR_ID = f"car{index + 1}"
        self.L2D_BROKER_URL = url
        self.L2D_TASK = cfg.task
        self.TRAIN_WHILE_DRIVING = cfg.train_while_driving
        self.L2D_MAX_EPISODE_STEPS = cfg.episode_steps
        self.L2D_WARMUP_STEPS = cfg.warmup_steps
        self.SIM_REALTIME = cfg.realtime
        self.L2D_MODEL_PRESET = cfg.preset
        self.SIM_LOOK = cfg.look


def run_loop(cfg: LoopConfig, workdir: str | Path, on_progress=None) -> LoopResult:
    """Run to the stop condition; writes ``workdir/summary.json`` and returns the result.
    ``on_progress(total_steps, last_trained_episode_or_None)`` is called a few times a second
    (progress bars)."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    broker = None if cfg.broker else EmbeddedBroker().start()
    url = cfg.broker or broker.url
    core = TrainerCore(cfg.agent, workdir / "trainer", task=cfg.task, preset=cfg.preset,
                       updates=cfg.updates, seed=cfg.seed, threads=cfg.threads)
    if cfg.init_from is not None and not core.index:
        core.learner.init_from(Path(cfg.init_from))
    service = TrainerService(core, url, car_id=None, quiet=True)
    stop = threading.Event()
    results: dict[str, DriveResult | Exception] = {}
    t0 = time.monotonic()
    cars = [threading.Thread(target=_drive_car, args=(cfg, i, t, url, workdir, stop, results),
                             name=f"l2d-car{i + 1}", daemon=True)
            for i, t in enumerate(cfg.tracks)]
    watcher = threading.Thread(target=_watch, args=(cfg, core, service, cars, stop, on_progress),
                               name="l2d-watch", daemon=True)
    watcher.start()
    try:
        # the trainer trains on this (main) thread: torch runs slower from other threads
        service.run()
    finally:
        stop.set()
        service.stopped.set()
        watcher.join(timeout=120)
        if broker is not None:
            broker.stop()
    failed = {k: v for k, v in results.items() if isinstance(v, Exception)}
    if failed:
        raise RuntimeError(f"cars failed: {failed}")
    result = _summarise(cfg, core, results, time.monotonic() - t0)
    (workdir / "summary.json").write_text(result.to_json())
    # the policy after training on every episode of the run (the car may not have fetched it)
    (workdir / POLICY_FILE).write_bytes(core.weights_message())
    return result


def _watch(cfg, core, service, cars, stop, on_progress) -> None:
    """Start the cars once the trainer is online; stop everything at the stop condition."""
    t0 = time.monotonic()
    try:
        if not service.connected.wait(15):
            return  # service.run raises the error
        for car in cars:
            car.start()
        while any(c.is_alive() for c in cars):
            if _should_stop(cfg, core, t0):
                stop.set()
            if on_progress is not None:
                on_progress(core.total_steps, core.history[-1] if core.history else None)
            time.sleep(0.1)
    finally:
        stop.set()
        for car in cars:
            if car.ident is not None:  # started
                car.join(timeout=60)
        service.stopped.set()


def _drive_car(cfg, index, track, url, workdir, stop, results) -> None:
    settings = _CarSettings(cfg, index, track, url)
    try:
        results[settings.L2D_CAR_ID] = drive(settings, model=cfg.agent, episodes=cfg.episodes,
                                             car_path=workdir / settings.L2D_CAR_ID, quiet=True,
                                             stop_event=stop)
    except Exception as e:  # reported by run_loop
        results[settings.L2D_CAR_ID] = e


def _should_stop(cfg: LoopConfig, core: TrainerCore, t0: float) -> bool:
    if cfg.max_wall_s is not None and time.monotonic() - t0 >= cfg.max_wall_s:
        return True
    if cfg.max_steps is not None and core.total_steps >= cfg.max_steps:
        return True
    if cfg.converge_episodes and converged(core.history, cfg.converge_episodes,
                                            cfg.episode_steps):
        return True
    return cfg.stop_at_full and any(h["return"] >= FULL_RETURN for h in core.history)


CONVERGED_SPREAD = 0.05


def converged(history: list[dict], k: int, episode_steps: int) -> bool:
    last = history[-k:]
    if len(last) < k or any(h["steps"] < episode_steps for h in last):
        return False
    returns = [h["return"] for h in last]
    return max(returns) > 0 and (max(returns) - min(returns)) <= CONVERGED_SPREAD * max(returns)


def _summarise(cfg, core, results, wall_s) -> LoopResult:
    trained = {h["episode_id"]: h for h in core.history}
    rows = []
    for car_id, res in sorted(results.items()):
        for ep in res.episodes:
            t = trained.get(ep["episode_id"], {})
            rows.append({"car_id": car_id, "episode_id": ep["episode_id"], "steps": ep["steps"],
                         "return": ep["return"], "terminal": ep["terminal"],
                         "policy_version": t.get("drove_with"),
                         "driving_s": round(ep["driving_s"], 3),
                         "waiting_s": round(ep["policy_wait_s"], 3),
                         "upload_s": _upload_s(res.upload_s.get(ep["episode_id"]),
                                               t.get("train_s")),
                         "train_s": _round(t.get("train_s"))})
    first = next((r for r in rows if r["return"] >= FULL_RETURN), None)
    return LoopResult(config=asdict(cfg), episodes=rows, wall_s=round(wall_s, 2),
                      first_full=first)


def _upload_s(ack_s: float | None, train_s: float | None) -> float | None:
    """The car times send -> ack; the trainer acks once the episode is stored, trained on and
    checkpointed, so the transfer and storing alone are that minus the training."""
    if ack_s is None:
        return None
    return round(max(ack_s - (train_s or 0.0), 0.0), 3)


def _round(x: float | None) -> float | None:
    return None if x is None else round(x, 3)
