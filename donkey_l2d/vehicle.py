"""The L2D vehicle: the one builder that reads the car's config and wires the parts.

``manage.py drive`` (from ``templates/l2d.py``) calls :func:`drive`; keeping the wiring here
rather than in the car folder means a plugin upgrade reaches existing cars. The car step itself
(:func:`add_car_step`) is also what the sim demos, the benchmarks and the gymnasium env run.

Loop order, the same for the real car and the sim:
camera -> odometry -> buttons -> disengagement detector -> episode manager -> pilot ->
PD speed controller -> safety gate -> actuators -> episode recorder.
"""

from __future__ import annotations

import logging
import signal
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

from . import channels as ch
from .agents import PolicyContext, load_car_policy
from .agents.base import Policy, TrainablePolicy
from .agents.trust import DROPPED_FILE, DroppedWeights
from .car_io import add_actuators, add_sources, sim_world
from .config import ConfigError, L2DSettings
from .episode_state import State
from .hardware import HardwareError
from .parts.episode import EpisodeManager
from .parts.pilot import PilotPart
from .parts.recorder import RECORDER_INPUTS, EpisodeRecorder
from .protocol.framing import message_limits
from .safe_stop import StopOnEvent, new_safe_vehicle, shutdown_all, stop_on_signals
from .tasks import Task, get_task

if TYPE_CHECKING:
    from .parts.disengagement import DisengagementDetector
    from .parts.link import CarLink
    from .parts.link_gate import LinkGate
    from .parts.speed_controller import PDSpeedController
    from .sim.world import SimWorld

logger = logging.getLogger(__name__)


class VehicleError(RuntimeError):
    """The vehicle cannot start or failed while driving; the message says why."""

    exit_code = 1


class Interrupted(VehicleError):
    """Ctrl-C or SIGTERM: the car was stopped on request."""

    def __init__(self, message: str, exit_code: int) -> None:
        super().__init__(message)
        self.exit_code = exit_code


@dataclass
class DriveResult:
    episodes: list[dict] = field(default_factory=list)
    tubs: list[Path] = field(default_factory=list)
    loops: int = 0
    wall_s: float = 0.0
    upload_s: dict[str, float] = field(default_factory=dict)  #: episode id -> submit to ack


@dataclass
class _Built:
    vehicle: Any
    manager: EpisodeManager
    recorder: EpisodeRecorder
    pilot: PilotPart
    parts: list = field(default_factory=list)
    world: Any = None
    link: CarLink | None = None
    gate: LinkGate | None = None  #: whose ``gave_up`` says why it stopped the car


def drive(cfg: Any, model: str | None = None, sim: bool | None = None, track: str | None = None,
          episodes: int | None = None, car_path: str | Path = ".", quiet: bool = False,
          broker: str | None = None, stop_event: threading.Event | None = None) -> DriveResult:
    """Build the vehicle from ``cfg`` and drive until ``episodes`` have ended (or Ctrl-C).

    Raises :class:`VehicleError` or :class:`ConfigError` with one clear message for anything
    that stops the car from starting; nothing is left running then.
    """
    settings = L2DSettings.from_cfg(cfg, SIM=sim, SIM_TRACK=track, L2D_MODEL=model,
                                    L2D_BROKER_URL=broker)
    if episodes is not None and episodes < 1:
        raise ConfigError(f"--episodes must be >= 1, got {episodes}")
    built = _build(settings, cfg, episodes, Path(car_path), quiet, stop_event)
    rate = settings.DRIVE_LOOP_HZ if (not settings.SIM or settings.SIM_REALTIME) else 100_000
    return _run(built, rate)


# --- building ----------------------------------------------------------------------------
def _build(s: L2DSettings, cfg: Any, episodes: int | None, car_path: Path, quiet: bool,
           stop_event: threading.Event | None = None) -> _Built:
    started: list = []
    try:
        return _assemble(s, cfg, episodes, car_path, quiet, started, stop_event)
    except Exception:
        shutdown_all(reversed(started))
        raise


def _one_torch_thread() -> None:
    """The policy runs one frame at a time: one intra-op thread is fastest, leaves the other
    cores to the camera and the loop, and (OpenMP's setting is per thread) keeps a car that
    runs as a thread of a trainer process (benchmarks) from slowing the trainer's training
    1.5x, as an idle OpenMP team of a second thread did in our measurements. A policy without
    torch (random, expert) leaves torch unimported: a second of start-up and ~30 MB on a Pi."""
    torch = sys.modules.get("torch")
    if torch is not None:
        torch.set_num_threads(1)


def _assemble(s: L2DSettings, cfg: Any, episodes: int | None, car_path: Path, quiet: bool,
              started: list, stop_event: threading.Event | None = None) -> _Built:
    task = get_task(s.L2D_TASK)
    world = sim_world(s) if s.SIM else None
    models = Path(car_path) / s.MODELS_PATH
    dropped = DroppedWeights(models / DROPPED_FILE)
    policy, agent, initial = load_car_policy(s.L2D_MODEL, PolicyContext(
        task=task, seed=s.SIM_SEED, world=world, preset=s.L2D_MODEL_PRESET),
        models_dir=models, dropped=dropped)
    _one_torch_thread()
    pilot = PilotPart(policy, task, probation_steps=s.L2D_PROBATION_STEPS, dropped=dropped,
                      initial=initial)
    veh = new_safe_vehicle()
    # first: a link the settings rule out fails before any hardware has started
    linked = _add_link(veh, s, agent, policy, pilot, car_path, started, quiet)
    recorder = EpisodeRecorder(
        s.data_path(car_path),
        metadata={"car_id": s.L2D_CAR_ID, "task": task.name, "model": agent,
                  "world": f"sim {world.track.name}" if world else "real"})
    step = add_car_step(veh, s, cfg, pilot, task, world=world, recorder=recorder,
                        episodes=episodes, ready_check=linked[1].ready if linked else None,
                        quiet=quiet, started=started)
    _report_episodes(step.manager, recorder, veh, quiet, linked, pilot)
    if s.SIM and not s.SIM_REALTIME:
        veh.add(_IdleWhileWaiting(), inputs=[ch.EPISODE_STATE])
    for stop in (stop_event, linked[1].stop if linked else None):
        if stop is not None:  # last: the loop under way ends whole
            veh.add(StopOnEvent(stop, veh))
    if linked is None:  # offline: nothing else to drive, so the car stops with the line
        pilot.on_unusable = _Stopper()
    link, gate = linked or (None, None)
    return _Built(veh, step.manager, recorder, pilot, started, world, link, gate)


class _Stopper:
    """The pilot's line when it has no weights left to drive (offline: nothing else will
    come); the loop stops once the recorder has closed that episode's tub."""

    def __init__(self) -> None:
        self.line = ""

    def __call__(self, line: str) -> None:
        self.line = line


@dataclass
class CarStep:
    """The parts of one car step in a vehicle. The drive loop reports from them and the
    gymnasium env reads its transitions from them: one wiring, so the two cannot drift."""

    vehicle: Any
    manager: EpisodeManager
    detector: Any
    driver: Any  #: what acts where the pilot does (the pilot part, or the env's action)
    pd: Any
    gate: Any
    world: Any = None  #: the sim's world; None on the real car
    recorder: EpisodeRecorder | None = None


def add_car_step(veh: Any, s: L2DSettings, cfg: Any, driver: object, task: Task, *,
                 world: SimWorld | None = None,
                 recorder: EpisodeRecorder | None = None, episodes: int | None = None,
                 ready_check: Callable[[], bool] | None = None, quiet: bool = True,
                 started: list | None = None) -> CarStep:
    """Add the car step to ``veh`` in the loop order of the module docstring.

    The one wiring of the car step: the car, the sim demos, the benchmarks and the gymnasium
    env all add it here, so every one of them detects, pays, gates and actuates the same way.
    With ``world`` the sim stands in for the camera, odometry and motors (and episodes start
    on their own); else ``cfg`` names the hardware. ``driver`` acts where the pilot does
    (``run(image, speed, driving) -> (angle, speed set-point, policy version, failure)``:
    a failure line ends the episode, not counted);
    ``recorder`` (None: no tubs) closes the loop. ``started`` collects the parts to shut
    down should a later one fail to start.
    """
    started = [] if started is None else started
    odometry = add_sources(veh, s, cfg, world, started)
    pd, gate, detector = s.control_parts()
    manager = EpisodeManager(task, max_steps=s.L2D_MAX_EPISODE_STEPS,
                             warmup_steps=s.L2D_WARMUP_STEPS, auto_start=world is not None,
                             max_episodes=episodes, on_reset=_on_reset(world, odometry,
                                                                        detector, pd),
                             ready_check=ready_check,
                             min_dark_fraction=detector.min_dark_fraction,
                             odometry_lost_steps=s.L2D_ODOMETRY_LOST_STEPS,
                             not_moving_steps=s.L2D_NOT_MOVING_STEPS,
                             on_refuse=None if quiet else lambda line: print(line, flush=True),
                             reset_s=s.SIM_RESET_S if world is not None else 0.0)
    veh.add(detector, inputs=[ch.CAM_IMAGE, ch.USER_STOP],
            outputs=[ch.DISENGAGED, ch.DARK_FRACTION])
    veh.add(manager, inputs=[ch.DISENGAGED, ch.SPEED, ch.USER_START, ch.USER_STOP,
                             ch.CONFIDENCE, ch.DARK_FRACTION, ch.PILOT_FAILURE],
            outputs=ch.EPISODE)
    veh.add(driver, inputs=[ch.CAM_IMAGE, ch.SPEED, ch.EPISODE_DRIVING],
            outputs=[ch.PILOT_ANGLE, ch.PILOT_SPEED, ch.POLICY_VERSION, ch.PILOT_FAILURE])
    veh.add(pd, inputs=[ch.PILOT_SPEED, ch.SPEED], outputs=[ch.PILOT_THROTTLE])
    veh.add(gate, inputs=[ch.PILOT_ANGLE, ch.PILOT_THROTTLE, ch.EPISODE_DRIVING, ch.SPEED],
            outputs=[ch.ANGLE, ch.THROTTLE])
    add_actuators(veh, cfg, world, started)
    if recorder is not None:
        manager.on_end = recorder.episode_ended  # the tub says why its episode ended
        veh.add(recorder, inputs=RECORDER_INPUTS)
    return CarStep(veh, manager, detector, driver, pd, gate, world, recorder)


def _on_reset(world: SimWorld | None, odometry: object, detector: DisengagementDetector,
              pd: PDSpeedController) -> Callable[[], None]:
    """What a new episode (or a redrawn start) begins from: the sim's world reset (the real
    car's odometry re-zeroed), the detector's latch and the PD's memory cleared."""
    def on_reset() -> None:
        if world is not None:
            world.reset()
        elif hasattr(odometry, "reset_origin"):
            odometry.reset_origin()
        detector.reset()
        pd.reset()

    return on_reset


class _IdleWhileWaiting:
    """Part (fast sim only): a sim car waiting for weights need not spin at full speed, rendering
    frames nobody uses and taking the trainer's CPU; it idles 20 ms per loop instead."""

    WAITING = (State.WAITING_WEIGHTS,)

    def run(self, state: str | None) -> None:
        if state in self.WAITING:
            time.sleep(0.02)


def _add_link(veh: Any, s: L2DSettings, agent: str, policy: Policy, pilot: PilotPart,
              car_path: Path, started: list, quiet: bool) -> tuple[CarLink, LinkGate] | None:
    if not s.L2D_BROKER_URL:
        return None
    from .agents import get_agent

    if get_agent(agent).make_learner is None:  # random, expert, imitation (trained offline)
        raise ConfigError(f"model {agent!r} does not learn, so it needs no trainer: "
                          "drop --broker / L2D_BROKER_URL, or drive a trainable model")
    from .parts.link import CarLink, latest_weights_path
    from .parts.link_gate import LinkGate, LinkInfo

    password = None
    if s.L2D_BROKER_PASSWORD_FILE:
        from .mqtt_client import read_password_file

        try:
            password = read_password_file(s.L2D_BROKER_PASSWORD_FILE, "L2D_BROKER_PASSWORD_FILE")
        except ValueError as e:
            raise ConfigError(str(e)) from None
    from functools import partial

    from .agents import PolicyContext
    from .agents.canary import check_weights

    context = PolicyContext(task=pilot.task, seed=s.SIM_SEED, preset=s.L2D_MODEL_PRESET)
    models = Path(car_path) / s.MODELS_PATH
    link = CarLink(s.L2D_BROKER_URL, s.L2D_CAR_ID, s.data_path(car_path), agent=agent,
                   spec=cast(TrainablePolicy, policy).spec(), on_weights=pilot.offer_weights,
                   canary=partial(check_weights, agent, context,
                                  frames=pilot.recent_frames),
                   models_dir=models, dropped=pilot.dropped,
                   username=s.L2D_BROKER_USERNAME or None, password=password,
                   tls_ca=s.L2D_BROKER_TLS_CA or None, resend_after_s=s.L2D_RESEND_AFTER_S,
                   limits=message_limits(s.L2D_MAX_MESSAGE_MB))
    pilot.keep = link.keep
    _trust_from_disk(pilot, latest_weights_path(models, agent), agent, context)
    started.append(link)
    veh.add_last(link, inputs=[ch.EPISODE_STATE],
                 outputs=[ch.LINK_CONNECTED, ch.LINK_WEIGHTS_VERSION, ch.LINK_PENDING,
                          ch.LINK_STATUS],
                 threaded=True)  # shut down last: its flush may take seconds
    info = LinkInfo(link.url.host, link.url.port, s.L2D_CAR_ID, agent, link.probe)
    gate = LinkGate(info, pilot, s.TRAIN_WHILE_DRIVING, quiet, threading.Event(),
                    s.L2D_WEIGHTS_WAIT_S, s.L2D_DRIVE_AHEAD)
    veh.add(gate, inputs=[ch.LINK_STATUS])  # after the link, before the episode manager
    return link, gate


def _trust_from_disk(pilot: PilotPart, path: Path, agent: str,
                     context: PolicyContext) -> None:
    """The car's last trusted weights (``models/<agent>-latest.l2dw``) to go back to should
    the trainer's fail: after a restart, the retained ones it dropped come again."""
    if not path.is_file():
        return
    from .agents.trust import WeightsId
    from .parts.pilot import Held
    from .protocol.framing import ProtocolError
    from .protocol.weights import unpack_weights

    message = path.read_bytes()
    try:
        header, tensors = unpack_weights(message, expected_agent=agent,
                                         expected_spec=cast(TrainablePolicy,
                                                            pilot.policy).spec())
    except ProtocolError as e:  # another preset's, or damaged: nothing to go back to
        logger.warning("not going back to %s should new weights fail: %s", path, e.reason)
        return
    wid = WeightsId.of(header, message)
    if pilot.dropped.why(wid) is None:
        pilot.trust(Held(tensors, wid, message))


def _report_episodes(manager: EpisodeManager, recorder: EpisodeRecorder, veh: Any, quiet: bool,
                     linked: tuple[CarLink, LinkGate] | None, pilot: PilotPart) -> None:
    """Print one line per episode, hand it to the link, and stop after the last one."""
    def on_episode(path: Path) -> None:
        if linked is not None:
            link, gate = linked
            gate.episode_done(link.submit(path, pilot.episode_weights_id[1]))
        summary = manager.history[-1]
        if not quiet:
            how = summary["end_reason"].replace("_", " ")
            print(f"episode {len(manager.history)}: {summary['steps']} steps, return "
                  f"{summary['return']:.1f} ({how}) -> {path}", flush=True)
        if manager.done or isinstance(pilot.on_unusable, _Stopper) and pilot.on_unusable.line:
            veh.on = False

    recorder.on_episode = on_episode


# --- running -----------------------------------------------------------------------------
def _run(built: _Built, rate_hz: float) -> DriveResult:
    t0 = time.perf_counter()
    with stop_on_signals() as received:
        result = built.vehicle.start(rate_hz=rate_hz)
    if built.gate is not None and built.gate.gave_up:
        raise VehicleError(f"{built.gate.gave_up} (the car stopped, throttle 0)")
    stopper = built.pilot.on_unusable
    if isinstance(stopper, _Stopper) and stopper.line:
        raise VehicleError(f"{stopper.line}: these weights cannot drive this car; they were "
                           "dropped (the car stopped, throttle 0)")
    out = DriveResult(list(built.manager.history), list(built.recorder.finished),
                      wall_s=time.perf_counter() - t0)
    if result is None:
        # Vehicle.start() returns None after swallowing an exception or a Ctrl-C
        sig = received.stopped_by
        if sig is not None:
            name = signal.Signals(sig).name
            raise Interrupted(f"stopped by {name} after {len(out.episodes)} episode(s); "
                              "throttle 0", exit_code=128 + sig)
        raise VehicleError("the vehicle loop stopped on an error (traceback above); all parts "
                           "were shut down and the throttle set to 0")
    out.loops = result[0] if result else 0
    if built.link is not None:
        out.upload_s = dict(built.link.upload_s)
    return out


def _episodes_option(text: str | None) -> int | None:
    """``--episodes`` as docopt hands it (a string, or None when not given)."""
    if not text:
        return None
    try:
        episodes = int(text)
    except ValueError:
        episodes = 0
    if episodes < 1:
        raise ValueError(f"--episodes must be a whole number >= 1, got {text!r}")
    return episodes


def main_drive(cfg: Any, args: dict) -> int:
    """Entry for ``manage.py drive`` (docopt ``args``): one clear line and non-zero on error."""
    try:
        episodes = _episodes_option(args.get("--episodes"))
        result = drive(cfg, model=args.get("--model"), sim=True if args.get("--sim") else None,
                       track=args.get("--track"), episodes=episodes,
                       broker=args.get("--broker"),
                       car_path=Path(getattr(cfg, "CAR_PATH", ".")))
    except VehicleError as e:
        print(f"drive: {'' if isinstance(e, Interrupted) else 'error: '}{e}", file=sys.stderr)
        return e.exit_code
    except (ConfigError, HardwareError, ValueError) as e:
        print(f"drive: error: {e}", file=sys.stderr)
        return 2
    print(f"drove {len(result.episodes)} episode(s) in {result.wall_s:.1f} s; tubs in "
          f"{result.tubs[0].parent if result.tubs else '-'}")
    return 0
