"""The whole L2D loop in one call: broker + trainer + sim cars, until a stop rule.

The trainer is a real ``TrainerService`` on this process's main thread; each car is a real
donkeycar Vehicle built by ``vehicle.drive`` on the l2d template's config, talking MQTT to it.
The benchmarks run their cars as threads of this process (:class:`ThreadCar`, no process
management); the demo runs its car as the user would, ``manage.py drive`` in a car folder
(:class:`ProcessCar`). Both stop on the same rules (:func:`stop_reason`), and the benchmark
summary says, per episode, what the car and the trainer spent their time on.

It lives beside the trainer, not among the benchmarks: ``make demo`` (the main job) runs on
it as much as the benchmarks do, and the trainer's side is where a reader looks for what
joins a trainer and its cars.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np

from .. import channels as ch
from ..carfolder import template_config
from ..config import L2DSettings
from ..cpu import cpu_info
from ..embedded_broker import EmbeddedBroker
from ..episode_checks import BadEpisode
from ..tasks import FULL_RETURN, MAX_EPISODE_STEPS, Task
from ..tubs import read_tub
from ..vehicle import DriveResult, drive
from .core import TrainerCore
from .service import TrainerService
from .stuck import longest_streak, tub_end

#: the run's final policy, in the weights wire format (``manage.py drive --model <file>``)
POLICY_FILE = "policy.l2dw"
#: a trainer that has not reached the broker by then never will
CONNECT_TIMEOUT_S = 15.0


class LoopError(RuntimeError):
    """The loop cannot go on (the trainer cannot reach the broker, a car process died)."""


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
    episode_steps: int = MAX_EPISODE_STEPS
    warmup_steps: int = L2DSettings.L2D_WARMUP_STEPS
    broker: str | None = None  #: default: an embedded broker on a free port
    realtime: bool = False  #: pace the sim cars at 20 Hz, as a real car drives
    max_wall_s: float | None = None  #: also stop after this much wall clock
    init_from: str | None = None  #: a learner checkpoint folder to start from (Task 3)
    #: also stop once this many episodes in a row drove their full length with returns within
    #: CONVERGED_SPREAD of each other ("trained to convergence", Task 3)
    converge_episodes: int | None = None
    threads: int | None = None  #: the trainer's torch threads (default: torch_threads' rule)
    device: str | None = None  #: the trainer's: auto, cpu or cuda (None: the preset's, auto)
    look: str = "room"  #: the sim cars' camera look (SimConfig.look)
    reset_s: float = 0.0  #: the cars stand still this long after each disengagement (a person)
    drive_ahead: int = 1  #: train-while-driving: episodes a car may have awaiting training
    #: ``--set FIELD=VALUE`` texts on the learner's preset (``AgentConfig.parse_overrides``)
    overrides: dict[str, str] | None = None
    #: also stop once this many episodes of one car in a row ended at one spot (trainer.stuck):
    #: a sweep's stuck run would otherwise drive its whole budget 40 steps at a time
    stop_stuck: int | None = None

    def __post_init__(self) -> None:
        if self.stop_stuck is not None and self.stop_stuck < 2:
            raise ValueError(f"--stop-stuck must be >= 2 (one episode is no streak), got "
                             f"{self.stop_stuck}")


@dataclass
class LoopResult:
    config: dict
    episodes: list[dict] = field(default_factory=list)
    wall_s: float = 0.0
    first_full: dict | None = None
    cpu: dict = field(default_factory=dict)  #: where the trainer ran (``donkey_l2d.cpu``)
    #: the time the cars could drive but waited for weights (not the reset pauses), over the
    #: wall clock and the cars: what a person beside a car waits for the trainer
    car_idle_share: float | None = None
    wall_to_first_full_s: float | None = None  #: run start to the trainer storing it
    stopped: str | None = None  #: why the run stopped (:func:`stop_reason`'s words)
    #: the cars' control period while driving (:func:`control_period`), ms
    control_period: dict | None = None

    def to_json(self) -> str:
        return json.dumps(asdict(self), indent=2)


def first_full(episodes: list[dict]) -> dict:
    """The L2D counts before the first episode whose return reaches 1000 (None if none)."""
    steps = disengagements = 0
    for i, e in enumerate(episodes):
        if e["return"] >= FULL_RETURN:
            return {"steps": steps, "episodes": i, "disengagements": disengagements}
        steps += e["steps"]
        disengagements += bool(e["terminal"])
    return {"steps": None, "episodes": None, "disengagements": None}


def car_config(cfg: LoopConfig, index: int, track: str, url: str, car: str | Path) -> Any:
    """The config of sim car ``index`` of a run: the l2d template's, with what the run sets
    put in its myconfig.py."""
    return template_config(
        car, SIM=True, SIM_TRACK=track, SIM_SEED=cfg.seed + index, L2D_CAR_ID=f"car{index + 1}",
        L2D_BROKER_URL=url, L2D_TASK=cfg.task, TRAIN_WHILE_DRIVING=cfg.train_while_driving,
        L2D_MAX_EPISODE_STEPS=cfg.episode_steps, L2D_WARMUP_STEPS=cfg.warmup_steps,
        SIM_REALTIME=cfg.realtime, L2D_MODEL_PRESET=cfg.preset, SIM_LOOK=cfg.look,
        SIM_RESET_S=cfg.reset_s, L2D_DRIVE_AHEAD=cfg.drive_ahead)


def trainer_core(cfg: LoopConfig, workdir: Path) -> TrainerCore:
    # the cars are on this machine: they drive during training only with train-while-driving
    core = TrainerCore(cfg.agent, workdir / "trainer", task=cfg.task, preset=cfg.preset,
                       updates=cfg.updates, seed=cfg.seed, threads=cfg.threads,
                       car_beside=cfg.train_while_driving, device=cfg.device,
                       continuous=cfg.train_while_driving, overrides=cfg.overrides)
    if cfg.init_from is not None and not core.index:
        core.learner.init_from(Path(cfg.init_from))
    return core


def run_loop(cfg: LoopConfig, workdir: str | Path,
             on_progress: Callable[[int, dict | None], object] | None = None) -> LoopResult:
    """Run the benchmark's thread cars to the stop condition; writes ``workdir/summary.json``
    and returns the result. ``on_progress(total_steps, last_trained_episode_or_None)`` is
    called a few times a second (progress bars)."""
    workdir = Path(workdir)
    workdir.mkdir(parents=True, exist_ok=True)
    broker = None if cfg.broker else EmbeddedBroker().start()
    try:
        url = cfg.broker or cast(EmbeddedBroker, broker).url  # the embedded one: none given
        core = trainer_core(cfg, workdir)
        cars = [ThreadCar(cfg, i, track, url, workdir) for i, track in enumerate(cfg.tracks)]
        t0, t0_epoch = time.monotonic(), time.time()
        tick = None if on_progress is None else \
            lambda: on_progress(core.total_steps, core.history[-1] if core.history else None)
        watch = StuckWatch(core) if cfg.stop_stuck else None
        stopped = serve(core, url, cars, lambda: stop_reason(cfg, core, t0, watch), tick)
    finally:
        if broker is not None:
            broker.stop()
    failed = {car.car_id: car.result for car in cars if isinstance(car.result, Exception)}
    if failed:
        raise RuntimeError(f"cars failed: {failed}")
    results = {car.car_id: car.result for car in cars if car.result is not None}
    # the ignore: a car's exception was raised above, so only DriveResults are left
    result = _summarise(cfg, core, results, time.monotonic() - t0, t0_epoch)  # type: ignore[arg-type]
    result.stopped = stopped
    (workdir / "summary.json").write_text(result.to_json())
    # the policy after training on every episode of the run (the car may not have fetched it)
    (workdir / POLICY_FILE).write_bytes(core.weights_message())
    return result


def serve(core: TrainerCore, url: str, cars: list, stop_rule: Callable[[], str | None],
          on_tick: Callable[[], object] | None = None) -> str:
    """Train on this thread while ``cars`` drive; the reason the run stopped.

    A watcher thread starts the cars once the trainer is online and stops them all when
    ``stop_rule()`` names a reason, when the trainer stops, or when the cars are done.
    ``on_tick()`` is called a few times a second (progress)."""
    service = TrainerService(core, url, car_id=None, quiet=True)
    outcome: dict = {}
    watcher = threading.Thread(target=_watch, args=(service, cars, stop_rule, on_tick, outcome),
                               name="l2d-watch", daemon=True)
    watcher.start()
    try:
        service.run()  # the trainer trains on this (main) thread: torch runs slower elsewhere
    finally:
        service.stopped.set()
        watcher.join(timeout=120)
    if "error" in outcome:
        raise outcome["error"]
    return outcome.get("reason", "interrupted")


def _watch(service: TrainerService, cars: list, stop_rule: Callable[[], str | None],
           on_tick: Callable[[], object] | None, outcome: dict) -> None:
    try:
        if not service.connected.wait(CONNECT_TIMEOUT_S):
            raise LoopError("the trainer cannot reach the broker")
        for car in cars:
            car.start()
        while any(car.alive() for car in cars) and not service.stopped.is_set():
            if on_tick is not None:
                on_tick()
            reason = stop_rule()
            if reason is not None:
                outcome["reason"] = reason
                return
            time.sleep(0.1)
        if service.stopped.is_set():
            outcome["reason"] = "interrupted"
            return
        for car in cars:  # every car ended on its own
            car.check()
    except Exception as e:  # re-raised by serve on the main thread
        outcome["error"] = e
    finally:
        for car in cars:
            car.stop()
        if on_tick is not None:
            on_tick()
        service.stopped.set()


class StuckWatch:
    """The longest stuck streak (:mod:`.stuck`) of each car's episodes the trainer has
    stored so far, each episode's end read once from its stored tub (the stop rule runs on
    the watcher thread a few times a second)."""

    def __init__(self, core: TrainerCore) -> None:
        self.core = core
        self.ends: dict[str, list[dict]] = {}  #: car id -> its episodes' ends, in order
        self.seen = 0  #: history rows read

    def longest(self) -> int:
        for h in self.core.history[self.seen:]:
            self.ends.setdefault(h["car_id"], []).append(self._end(h["episode_id"]))
            self.seen += 1
        return max((longest_streak(e) for e in self.ends.values()), default=0)

    def _end(self, episode_id: str) -> dict:
        name = self.core.tubs.get(episode_id)
        try:
            if name is not None:
                return tub_end(read_tub(self.core.episodes_dir / name)[0], self.core.task)
        except BadEpisode:
            pass
        return {"steps": 0, "terminal": False, "end_xy": [0.0, 0.0]}  # gone (rolled back)


def stop_reason(cfg: LoopConfig, core: TrainerCore, t0: float,
                stuck: StuckWatch | None = None) -> str | None:
    """Why the run should stop now (None: drive on)."""
    if cfg.stop_at_full and any(h["return"] >= FULL_RETURN for h in core.history):
        return "first full episode"
    if cfg.max_steps is not None and core.total_steps >= cfg.max_steps:
        return f"step budget ({cfg.max_steps} driving steps)"
    if cfg.max_wall_s is not None and time.monotonic() - t0 >= cfg.max_wall_s:
        return f"wall-clock budget ({cfg.max_wall_s / 60:.0f} min)"
    if cfg.converge_episodes and converged(core.history, cfg.converge_episodes,
                                           cfg.episode_steps):
        return f"converged ({cfg.converge_episodes} episodes)"
    if stuck is not None and cfg.stop_stuck and stuck.longest() >= cfg.stop_stuck:
        return f"stuck ({cfg.stop_stuck} episodes in a row ending at one spot)"
    return None


CONVERGED_SPREAD = 0.05


def converged(history: list[dict], k: int, episode_steps: int) -> bool:
    last = history[-k:]
    if len(last) < k or any(h["steps"] < episode_steps for h in last):
        return False
    returns = [h["return"] for h in last]
    return max(returns) > 0 and (max(returns) - min(returns)) <= CONVERGED_SPREAD * max(returns)


class ThreadCar:
    """A sim car as a thread of this process; ``result`` is its DriveResult (or the
    exception it stopped on)."""

    def __init__(self, cfg: LoopConfig, index: int, track: str, url: str, workdir: Path) -> None:
        self.car_id = f"car{index + 1}"
        self.path = workdir / self.car_id
        self.config = car_config(cfg, index, track, url, self.path)
        self.agent, self.episodes = cfg.agent, cfg.episodes
        self.result: DriveResult | Exception | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._drive, name=f"l2d-{self.car_id}",
                                        daemon=True)

    def _drive(self) -> None:
        try:
            self.result = drive(self.config, model=self.agent, episodes=self.episodes,
                                car_path=self.path, quiet=True, stop_event=self._stop)
        except Exception as e:  # reported by run_loop
            self.result = e

    def start(self) -> None:
        self._thread.start()

    def alive(self) -> bool:
        return self._thread.is_alive()

    def check(self) -> None:
        """Done driving its episodes: nothing to report here (run_loop reports failures)."""

    def stop(self) -> None:
        self._stop.set()
        if self._thread.ident is not None:  # started
            self._thread.join(timeout=60)


class ProcessCar:
    """A car as its own process, ``python manage.py drive ...`` in a car folder, as a user
    runs it; its output goes to ``log``."""

    def __init__(self, car: Path, args: list[str], log: Path) -> None:
        self.car, self.args, self.log = car, args, log
        self.proc: subprocess.Popen | None = None

    def start(self) -> None:
        with open(self.log, "w") as log:
            self.proc = subprocess.Popen(
                [sys.executable, "manage.py", "drive", *self.args], cwd=self.car, stdout=log,
                stderr=subprocess.STDOUT, start_new_session=True,  # Ctrl-C reaches us only
                env={**os.environ, "PYTHONUNBUFFERED": "1"})

    def alive(self) -> bool:
        return self.proc is not None and self.proc.poll() is None

    def check(self) -> None:
        """A car process that ended before the run did is an error: its log says why."""
        assert self.proc is not None  # run_loop checks a car only after starting it
        tail = self.log.read_text()[-2000:]
        raise LoopError(f"the car process exited with code {self.proc.returncode}:\n{tail}")

    def stop(self) -> None:
        if self.proc is not None:
            stop_process(self.proc)


def stop_process(proc: subprocess.Popen) -> int:
    """SIGTERM (a car finishes its loop cleanly and publishes no half-driven episode; a
    trainer checkpoints), then SIGKILL after 60 s; the exit code."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    return proc.returncode


#: a control period longer than this is a step late (the real car's p99: 68.6 ms)
LATE_MS = 75.0


def control_period(periods_ms: list[float]) -> dict | None:
    """p50, p99 and max of the time between a car's recorded steps, and the share over
    ``LATE_MS``: the steps of one episode, its recorder's clock (the loop's, once per step),
    so the waits between episodes are not in it. A real car's is median 50.1 ms, p99 68.6 ms
    (L2D's logs); a sim car's includes its own rendering, which a real car does not do."""
    if not periods_ms:
        return None
    p = np.asarray(periods_ms, float)
    return {"steps": int(p.size), "p50_ms": round(float(np.percentile(p, 50)), 1),
            "p99_ms": round(float(np.percentile(p, 99)), 1), "max_ms": round(float(p.max()), 1),
            "late_share": round(float((p > LATE_MS).mean()), 4)}


def control_period_text(period: dict, realtime: bool) -> str:
    """One line for a person, beside the real car's figures."""
    line = (f"control period over {period['steps']} steps: p50 {period['p50_ms']} ms, p99 "
            f"{period['p99_ms']} ms, max {period['max_ms']} ms, {period['late_share']:.1%} over "
            f"{LATE_MS:g} ms (the real car: p50 50.1 ms, p99 68.6 ms)")
    return line if realtime else line + "; not paced at 20 Hz (--realtime paces it)"


def _ends(res: DriveResult, task: Task, periods: list[float]) -> dict[str, dict]:
    """episode id -> its end (``trainer.stuck``) from the car's tubs; each tub's step periods
    go into ``periods``."""
    ends = {}
    for tub in res.tubs:
        records, meta = read_tub(tub)
        ends[meta.get("episode_id", Path(tub).name)] = tub_end(records, task)
        times = [r[ch.OBS_TIME_MS] for r in records if isinstance(r.get(ch.OBS_TIME_MS), int)]
        periods.extend(float(b - a) for a, b in zip(times, times[1:]))
    return ends


def _summarise(cfg: LoopConfig, core: TrainerCore, results: dict[str, DriveResult], wall_s: float,
               t0_epoch: float) -> LoopResult:
    trained = {h["episode_id"]: h for h in core.history}
    rows: list[dict] = []
    periods: list[float] = []
    for car_id, res in sorted(results.items()):
        ends = _ends(res, core.task, periods)
        for ep in res.episodes:
            t = trained.get(ep["episode_id"], {})
            end = ends.get(ep["episode_id"], {})
            rows.append({"car_id": car_id, "episode_id": ep["episode_id"], "steps": ep["steps"],
                         "return": ep["return"], "terminal": ep["terminal"],
                         "policy_version": t.get("drove_with"),
                         "driving_s": round(ep["driving_s"], 3),
                         "waiting_s": round(ep["policy_wait_s"], 3),
                         "reset_s": round(ep.get("reset_s", 0.0), 3),
                         "upload_s": _upload_s(res.upload_s.get(ep["episode_id"]),
                                               t.get("train_s")),
                         "train_s": _round(t.get("train_s")),
                         "end_xy": end.get("end_xy"),
                         "saturated_steering": end.get("saturated_steering"),
                         "saturated_speed": end.get("saturated_speed")})
    first = next((r for r in rows if r["return"] >= FULL_RETURN), None)
    stored = trained.get(first["episode_id"], {}) if first else {}
    idle = sum(max(0.0, r["waiting_s"] - r["reset_s"]) for r in rows)
    return LoopResult(config=asdict(cfg), episodes=rows, wall_s=round(wall_s, 2),
                      first_full=first, cpu=cpu_info(threads=core.threads),
                      car_idle_share=round(idle / (wall_s * max(1, len(results))), 4)
                      if wall_s > 0 else None,
                      wall_to_first_full_s=round(stored["train_started"] - t0_epoch, 2)
                      if "train_started" in stored else None,
                      control_period=control_period(periods))


def _upload_s(ack_s: float | None, train_s: float | None) -> float | None:
    """The car times send -> ack; the trainer acks once the episode is stored, trained on and
    checkpointed, so the transfer and storing alone are that minus the training."""
    if ack_s is None:
        return None
    return round(max(ack_s - (train_s or 0.0), 0.0), 3)


def _round(x: float | None) -> float | None:
    return None if x is None else round(x, 3)
