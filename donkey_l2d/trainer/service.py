"""``donkey-l2d-trainer``: the workstation service that trains the car's policy over MQTT.

Network thread (paho's loop) -> bounded queue -> the thread that called ``run()`` (the main
thread of ``donkey-l2d-trainer``) verifies, stores and trains (``TrainerCore``) -> acks and
retained weights back on the car's topics. Training never runs inside a paho callback, so the
connection stays alive during long updates. With ``--continuous`` the worker trains in chunks
between messages, publishing weights after each (``TrainerCore``'s continuous schedule).
"""

from __future__ import annotations

import argparse
import contextlib
import logging
import os
import queue
import signal
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import paho.mqtt.client as mqtt

from ..agents.base import DEVICES, SET_HELP, AgentConfig, parse_set
from ..broker_users import read_users_file
from ..embedded_broker import EmbeddedBroker
from ..episode_state import EPISODE_STATES, IDLE_STATES
from ..mqtt_client import login_refusal, make_client, parse_broker_url, read_password_file
from ..protocol.episode_archive import read_episode_header
from ..protocol.framing import ProtocolError, message_limits
from ..protocol.messages import Status
from ..protocol.topics import (
    EPISODES_WILDCARD,
    QOS,
    STATUS_WILDCARD,
    ack_topic,
    car_id_from_topic,
    episodes_topic,
    status_topic,
    trainer_topic,
    weights_topic,
)
from ..torch_threads import describe_default
from .core import Outcome, TrainerCore, TrainProgress

logger = logging.getLogger("donkey_l2d.trainer")

#: bytes of messages waiting for the worker: a few of the largest episodes, so that a burst
#: of re-sends cannot grow the trainer's memory (an empty inbox takes any one message)
INBOX_BYTES = 256 * 2**20


class TrainerService:
    """Serves one car id, or every car with ``car_id=None`` (one replay for all)."""

    def __init__(self, core: TrainerCore, broker_url: str, car_id: str | None = "car1",
                 username: str | None = None, password: str | None = None,
                 tls_ca: str | None = None, max_episodes: int | None = None,
                 quiet: bool = False) -> None:
        self.core = core
        self.car_id = car_id
        self.max_episodes = max_episodes
        self.quiet = quiet
        self.inbox: queue.Queue = queue.Queue(maxsize=32)
        self.inbox_bytes_limit = INBOX_BYTES
        self._inbox_lock = threading.Lock()
        self._inbox_bytes = 0  #: payload bytes in the inbox
        self._inbox_ids: set[str] = set()  #: episode ids in the inbox
        self.stopped = threading.Event()
        core.should_stop = self.stopped.is_set  # SIGTERM ends training within one update
        self.connected = threading.Event()
        self.username = username
        self.refused: str | None = None  #: the broker's refusal of our login, one line
        self._answered = threading.Event()  #: connected, or the login refused
        self.episodes_trained = 0
        self.cars: set[str] = {car_id} if car_id else set()  #: cars heard from: they get weights
        #: each car's last episode state, from its status (online/offline: none known)
        self.car_states: dict[str, str] = {}
        core.car_driving = self.a_car_may_drive
        self.tb = None
        url = parse_broker_url(broker_url)
        self.client = make_client(url, client_id=f"l2d-trainer-{car_id or 'all'}",
                                  username=username, password=password, tls_ca=tls_ca)
        self.url = url
        self.client.on_connect = self._on_connect
        self.client.on_message = self._on_message
        self.client.on_disconnect = lambda *a, **k: self.connected.clear()

    # --- network thread ----------------------------------------------------------------------
    def _episodes_filter(self) -> str:
        return episodes_topic(self.car_id) if self.car_id else EPISODES_WILDCARD

    def _on_connect(self, client: mqtt.Client, userdata: Any, flags: mqtt.ConnectFlags,
                    reason_code: mqtt.ReasonCode,
                    properties: mqtt.Properties | None = None) -> None:
        if reason_code.is_failure:
            self._on_refused(reason_code)
            return
        client.subscribe(self._episodes_filter(), qos=QOS)
        client.subscribe(self._status_filter(), qos=QOS)
        self.connected.set()
        self._answered.set()
        if self.car_id:
            self.inbox.put(("hello", self.car_id, b""))

    def _on_refused(self, reason_code: mqtt.ReasonCode) -> None:
        """A refused login at start ends ``run`` at once: retrying the same credentials
        cannot change the answer. Anything else (or later) is logged, and paho retries."""
        refusal = login_refusal(reason_code)
        if refusal is None or self._answered.is_set():
            logger.error("broker refused the trainer: %s", reason_code)
            return
        self.refused = (f"the broker refused the login of user {self.username or '(none)'}: "
                        f"{refusal}: check --username/--password-file")
        self._answered.set()

    def _status_filter(self) -> str:
        return status_topic(self.car_id) if self.car_id else STATUS_WILDCARD

    def _on_message(self, client: mqtt.Client, userdata: Any, msg: mqtt.MQTTMessage) -> None:
        try:
            car_id = car_id_from_topic(msg.topic)
        except ProtocolError as e:
            logger.warning("ignored a message on %s: %s", msg.topic, e.reason)
            return
        if msg.topic == episodes_topic(car_id):
            kind = "episode"
        elif msg.topic == status_topic(car_id):
            kind = "status"
            self._note_driving(car_id, bytes(msg.payload))
        else:  # e.g. amqtt hands every client the retained weights of others' subscriptions
            return
        self._enqueue(kind, car_id, bytes(msg.payload))

    def _note_driving(self, car_id: str, payload: bytes) -> None:
        """Whether each car is driving now (its status says so when it starts and stops):
        read here, on the network thread, because the worker is busy training when it
        matters."""
        try:
            status = Status.decode(payload)
        except ProtocolError:
            return
        if status.role == "car":
            if status.state in EPISODE_STATES:
                self.car_states[car_id] = status.state
            else:  # online, offline: an older car says no more; assume it may drive
                self.car_states.pop(car_id, None)

    def a_car_may_drive(self) -> bool:
        """False only when every car served is known to stand still (the thread rule of
        ``TrainerCore``: a car that never said so may be driving)."""
        served = self.cars | set(self.car_states)
        return not served or any(self.car_states.get(c) not in IDLE_STATES for c in served)

    def _enqueue(self, kind: str, car_id: str, payload: bytes) -> None:
        """Hand a message to the worker, within ``inbox_bytes_limit``. No episode is lost: a
        re-send of one already waiting is not queued twice, and one that does not fit gets no
        ack, so its car keeps it on disk and sends it again (``L2D_RESEND_AFTER_S``)."""
        eid = self._episode_id(kind, payload)
        with self._inbox_lock:
            if eid is not None and eid in self._inbox_ids:
                logger.info("episode %s from %s is waiting already: re-send not queued",
                            eid[:8], car_id)
                return
            room = (self._inbox_bytes == 0
                    or self._inbox_bytes + len(payload) <= self.inbox_bytes_limit)
            if room and not self.inbox.full():  # only this (paho's) thread puts
                self.inbox.put_nowait((kind, car_id, payload))
                self._inbox_bytes += len(payload)
                if eid is not None:
                    self._inbox_ids.add(eid)
                return
            waiting = self._inbox_bytes
        logger.warning("inbox full (%d messages, %.0f MiB): %s %s from %s left unacked; the car "
                       "sends it again", self.inbox.qsize(), waiting / 2**20, kind,
                       (eid or "")[:8], car_id)

    def _dequeued(self, kind: str, payload: bytes) -> None:
        eid = self._episode_id(kind, payload)
        with self._inbox_lock:
            self._inbox_bytes -= len(payload)
            self._inbox_ids.discard(eid)

    def _episode_id(self, kind: str, payload: bytes) -> str | None:
        """The id an episode message's header names (None: not an episode, or no readable
        header; the worker rejects it with the reason)."""
        if kind != "episode":
            return None
        try:
            return read_episode_header(payload, self.core.limits).episode_id
        except ProtocolError:
            return None

    def _publish_weights(self, car_id: str, message: bytes) -> None:
        self.client.publish(weights_topic(car_id), message, qos=QOS, retain=True)

    # --- worker ------------------------------------------------------------------------------
    def _work(self) -> None:
        while not self.stopped.is_set():
            train = self.core.wants_training()
            try:  # owed updates: take what waits, else train a chunk; nothing owed: wait
                item = self.inbox.get_nowait() if train else self.inbox.get(timeout=0.2)
            except queue.Empty:
                if train:
                    self._train_chunk()
                continue
            self._dequeued(item[0], item[2])
            self._handle(*item)

    def _handle(self, kind: str, car_id: str, payload: bytes) -> None:
        self.cars.add(car_id)
        if kind != "episode":  # a car came online (or we did): it needs weights to drive
            if kind == "hello" or self._car_online(payload):
                self._publish_weights(car_id, self.core.weights_message())
            return
        with self._showing_progress([car_id]):
            out = self.core.handle_episode(payload, car_id)
        self._answer(car_id, out)
        if out.weights is not None:
            self._publish_weights(car_id, out.weights)

    def _answer(self, car_id: str, out: Outcome) -> None:
        """Ack an episode (none yet for one the continuous schedule owes) and report it."""
        if out.ack is None:
            return
        self.client.publish(ack_topic(car_id), out.ack.encode(), qos=QOS)
        if out.ack.status == "stored" and (out.weights is not None or self.core.continuous):
            self.episodes_trained += 1
            self._report(car_id, out)
            if self.max_episodes and self.episodes_trained >= self.max_episodes:
                self.stopped.set()

    def _train_chunk(self) -> None:
        """Continuous: one chunk of updates; its weights go to every car heard from, and the
        episodes it paid for are acked to their cars."""
        with self._showing_progress(sorted(self.cars)):
            chunk = self.core.train_chunk()
        if chunk.weights is not None:
            for car_id in sorted(self.cars):
                self._publish_weights(car_id, chunk.weights)
        for out in chunk.outcomes:
            self._answer(out.car_id, out)

    #: the car hears of a burst's progress at most this often
    PROGRESS_EVERY_S = 2.0

    @contextlib.contextmanager
    def _showing_progress(self, cars: list[str]) -> Iterator[None]:
        """While an episode (a chunk: continuous) trains: the ``cars`` waiting for it hear how
        far (updates done of due, seconds left) every couple of seconds, and (without
        ``quiet``) a bar on stderr shows it, gone once the episode's one-line report is
        printed."""
        from tqdm import tqdm

        bar = None
        told = 0.0

        def show(p: TrainProgress) -> None:
            nonlocal bar, told
            if not self.quiet:
                if bar is None:
                    bar = tqdm(total=p.due, desc=f"[{','.join(cars)}] training", unit="update",
                               leave=False, file=sys.stderr, dynamic_ncols=True,
                               disable=None)  # no bar frames in a log file
                bar.update(p.done - bar.n)
            now = time.monotonic()
            if now - told >= self.PROGRESS_EVERY_S or p.done == p.due:
                told = now
                for car_id in cars:
                    status = Status(role="trainer", state="training", car_id=car_id,
                                    policy_version=self.core.policy_version,
                                    detail=p.describe())
                    self.client.publish(trainer_topic(car_id), status.encode(), qos=0)

        self.core.on_progress = show
        try:
            yield
        finally:
            self.core.on_progress = None
            if bar is not None:
                bar.close()

    @staticmethod
    def _car_online(payload: bytes) -> bool:
        try:
            status = Status.decode(payload)
        except ProtocolError:
            return False
        return status.role == "car" and status.state == "online"

    def _report(self, car_id: str, out: Outcome) -> None:
        if self.tb is not None:
            step = self.core.total_steps
            # by who measured it: the car drove the episode, the trainer trained on it
            self.tb.add_scalar(f"car/return/{car_id}", out.episode_return, step)
            self.tb.add_scalar("car/return", out.episode_return, step)
            self.tb.add_scalar("car/steps", out.steps, step)
            self.tb.add_scalar("train/seconds", out.train_s, step)
            for key, value in out.metrics.items():
                self.tb.add_scalar(key, value, step)
            self.tb.flush()
        if self.quiet:
            return
        losses = " ".join(f"{k.split('/')[-1]}={v:.3g}" for k, v in out.metrics.items())
        print(f"[{car_id}] episode {len(self.core.index)}: return {out.episode_return:.1f}, "
              f"{out.steps} steps (total {self.core.total_steps}); trained "
              f"{out.train_s:.2f} s -> policy v{self.core.policy_version}  {losses}", flush=True)

    # --- lifecycle -----------------------------------------------------------------------------
    def run(self, connect_timeout: float = 15.0) -> int:
        """Serve until ``max_episodes`` are trained or SIGTERM/SIGINT; checkpoint; return 0."""
        self.client.connect_async(self.url.host, self.url.port, keepalive=30)
        self.client.loop_start()
        if not self._answered.wait(connect_timeout) or self.refused:
            self.client.loop_stop()
            raise RuntimeError(self.refused or f"cannot reach the broker at {self.url.host}:"
                               f"{self.url.port} within {connect_timeout:.0f} s (is it running?)")
        if not self.quiet:
            print(f"trainer: agent {self.core.agent}, policy v{self.core.policy_version}, "
                  f"{len(self.core.index)} episodes so far, {self.core.threads_free} torch "
                  f"thread(s)" + (f" ({self.core.threads_beside} while a car beside drives)"
                                  if self.core.threads_beside != self.core.threads_free
                                  else "") + f"; waiting for {self._episodes_filter()} on "
                  f"{self.url.host}:{self.url.port}", flush=True)
        self.tb = _tensorboard(self.core)
        try:
            # training runs on the calling thread: torch's intra-op parallelism measured 1.5-2.5x
            # slower from a secondary Python thread on our 2-core machines (bench: README)
            self._work()
        finally:
            self.stopped.set()
            self.client.loop_stop()
            self.client.disconnect()
            if self.tb is not None:
                self.tb.close()
        return 0


def _tensorboard(core: TrainerCore) -> Any:
    """A TensorBoard writer in ``<data>/runs/<agent>-<time>`` (None without tensorboard)."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # pragma: no cover - tensorboard is a dependency
        logger.warning("tensorboard is not installed: no TensorBoard logs")
        return None
    folder = core.data_dir / "runs" / f"{core.agent}-{time.strftime('%Y%m%d-%H%M%S')}"
    writer = SummaryWriter(str(folder))
    writer.add_text("config", config_table(core))  # the curves' run, in TensorBoard's text tab
    return writer


def config_table(core: TrainerCore) -> str:
    """The run's settings and the learner's resolved config as a markdown table."""
    run = {"agent": core.agent, "task": core.task.name, "preset": core.preset or "(default)",
           "seed": core.seed, "device": core.device or "(preset)", "threads": core.threads_free,
           "continuous": core.continuous, "set": core.overrides or "-",
           "run_id": core.run_id()}
    config = getattr(core.learner, "config", None)
    fields = {**run, **(config.to_dict() if isinstance(config, AgentConfig) else {})}
    rows = "\n".join(f"|{key}|{value}|" for key, value in fields.items())
    return f"|setting|value|\n|-|-|\n{rows}"


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="donkey-l2d-trainer", description=__doc__.splitlines()[0],
                                allow_abbrev=False)
    p.add_argument("--agent", required=True,
                   help="the agent to train: dreamer, sac, sac-pixels or example")
    p.add_argument("--broker", default=None, help="mqtt://host:port or mqtts://host:port")
    p.add_argument("--embedded-broker", action="store_true",
                   help="start an in-process broker on 127.0.0.1 (no install needed)")
    p.add_argument("--port", type=int, default=1883, help="embedded broker port")
    p.add_argument("--bind", default="127.0.0.1",
                   help="embedded broker address (default loopback only; 0.0.0.0 for a car)")
    p.add_argument("--broker-users", default=None,
                   help="embedded broker: a file of name:password lines; anonymous refused")
    group = p.add_mutually_exclusive_group()
    group.add_argument("--car-id", default="car1",
                       help="the one car id served (default car1); its episodes train the policy")
    group.add_argument("--all-cars", action="store_true", help="serve every car id")
    p.add_argument("--data-dir", default="trainer-data", metavar="DIR",
                   help="folder for episodes, checkpoints and TensorBoard logs; a run resumes "
                   "from it (default trainer-data)")
    p.add_argument("--task", default="steer", choices=["steer", "speed"],
                   help="steer: steering only (Task 1/2); speed: steering + speed (Task 3); "
                   "the car's task must match (default steer)")
    p.add_argument("--preset", default=None,
                   help="the agent's preset (dreamer: cpu (default), paper; sac: paper "
                   "(default), fast); the car's L2D_MODEL_PRESET must match")
    p.add_argument("--set", action="append", default=None, metavar="FIELD=VALUE",
                   help=SET_HELP)
    p.add_argument("--updates", type=int, default=None,
                   help="updates per episode (default: the preset's)")
    p.add_argument("--max-episodes", type=int, default=None,
                   help="stop after training on this many episodes (default: run until stopped)")
    p.add_argument("--username", default=None,
                   help="broker user name (embedded broker: the trainer's user, default trainer)")
    p.add_argument("--password-file", default=None, help="file whose first line is the password")
    p.add_argument("--tls-ca", default=None, metavar="FILE",
                   help="CA certificate to verify an mqtts:// broker with (default: the system's)")
    p.add_argument("--max-message-mb", type=int, default=64,
                   help="largest episode or weights message accepted (MiB)")
    p.add_argument("--seed", type=int, default=0, help="the learner's random seed (default 0)")
    p.add_argument("--threads", type=int, default=None, metavar="N", help=describe_default())
    p.add_argument("--device", choices=DEVICES, default="auto",
                   help="where the learner trains (default auto: CUDA when torch sees a GPU)")
    p.add_argument("--continuous", action="store_true",
                   help="train continuously, publishing weights every "
                   f"{TrainerCore.PUBLISH_EVERY_S:.0f} s, and ack each episode once its share "
                   "of the schedule is trained: for cars with TRAIN_WHILE_DRIVING = True "
                   "(default: train after each episode, the car waiting)")
    p.add_argument("--train-ahead", type=float, default=0.25, metavar="SHARE",
                   help="--continuous: with no updates owed, train up to this share more "
                   "than the schedule's updates (default 0.25)")
    p.add_argument("--car-beside", action="store_true",
                   help="a car on this machine drives while the trainer trains (the sim car "
                   "with TRAIN_WHILE_DRIVING = True): leave it a core")
    p.add_argument("--quiet", action="store_true", help="no line per trained episode")
    return p


def _parse(argv: list[str] | None) -> argparse.Namespace:
    """argparse's own error repeats unknown arguments, and after a mistyped option such as
    ``--password pw`` that is the secret: name the unknown options only."""
    p = _parser()
    args, unknown = p.parse_known_args(argv)
    if unknown:
        options = [a.partition("=")[0] for a in unknown if a.startswith("-")]
        hint = " (the password goes in a file: --password-file FILE)" \
            if "--password" in options else ""
        p.error(f"unrecognized arguments: {' '.join(options) or '(values only)'}{hint}; "
                "values not shown")
    return args


def _check_agent(name: str) -> None:
    """Any agent but one that learns, named or not, gets the list of those that do."""
    from ..agents import get_agent, policy_names

    trainable = [n for n in policy_names() if get_agent(n).make_learner is not None]
    if name not in trainable:
        what = "does not learn" if name in policy_names() else "is not an agent"
        raise ValueError(f"--agent {name}: {what}; agents the trainer can train: "
                         f"{', '.join(trainable)}")


def _check_data_dir(data_dir: str) -> None:
    """Fail at start, naming the option, where the trainer could not store a first episode."""
    path = Path(data_dir)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = path / f".write-test-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
    except OSError as e:
        raise ValueError(f"--data-dir {data_dir}: cannot write there ({e.strerror or e}); give "
                         "a folder you can write to") from e


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if bool(args.broker) == bool(args.embedded_broker):
        print("donkey-l2d-trainer: give exactly one of --broker URL or --embedded-broker",
              file=sys.stderr)
        return 2
    broker = None
    try:
        _check_agent(args.agent)
        _check_data_dir(args.data_dir)
        if args.train_ahead < 0:
            raise ValueError(f"--train-ahead {args.train_ahead}: must be >= 0 (a share of the "
                             "schedule's updates, e.g. 0.25)")
        password = None
        if args.password_file:
            password = read_password_file(args.password_file, "--password-file")
        if args.embedded_broker:
            users = (read_users_file(args.broker_users, "--broker-users")
                     if args.broker_users else None)
            broker = EmbeddedBroker(host=args.bind, port=args.port, users=users,
                                    trainer_user=args.username or "trainer")
            broker.start()
        limits = message_limits(args.max_message_mb)
        core = TrainerCore(args.agent, args.data_dir, task=args.task, preset=args.preset,
                           updates=args.updates, seed=args.seed, limits=limits,
                           threads=args.threads, car_beside=args.car_beside,
                           device=args.device, continuous=args.continuous,
                           train_ahead=args.train_ahead, overrides=parse_set(args.set))
        service = TrainerService(core, broker.url if broker else args.broker,
                                 car_id=None if args.all_cars else args.car_id,
                                 username=args.username, password=password,
                                 tls_ca=args.tls_ca, max_episodes=args.max_episodes,
                                 quiet=args.quiet)
        signal.signal(signal.SIGTERM, lambda *a: service.stopped.set())
        signal.signal(signal.SIGINT, lambda *a: service.stopped.set())
        return service.run()
    except (ValueError, RuntimeError, OSError) as e:
        print(f"donkey-l2d-trainer: error: {e}", file=sys.stderr)
        return 2
    finally:
        if broker is not None:
            broker.stop()


if __name__ == "__main__":
    sys.exit(main())
