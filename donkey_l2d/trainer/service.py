"""``donkey-l2d-trainer``: the workstation service that trains the car's policy over MQTT.

Network thread (paho's loop) -> bounded queue -> the thread that called ``run()`` (the main
thread of ``donkey-l2d-trainer``) verifies, stores and trains (``TrainerCore``) -> acks and
retained weights back on the car's topics. Training never runs inside a paho callback, so the
connection stays alive during long updates.
"""

from __future__ import annotations

import argparse
import logging
import queue
import signal
import sys
import threading
import time
from pathlib import Path

from .. import protocol
from ..brokers import EmbeddedBroker
from ..mqtt_client import make_client, parse_broker_url
from .core import TrainerCore

logger = logging.getLogger("donkey_l2d.trainer")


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
        self.stopped = threading.Event()
        self.connected = threading.Event()
        self.episodes_trained = 0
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
        return protocol.episodes_topic(self.car_id) if self.car_id else "l2d/+/episodes"

    def _on_connect(self, client, userdata, flags, reason_code, properties=None) -> None:
        if reason_code.is_failure:
            logger.error("broker refused the trainer: %s", reason_code)
            return
        client.subscribe(self._episodes_filter(), qos=1)
        client.subscribe(self._status_filter(), qos=1)
        self.connected.set()
        if self.car_id:
            self.inbox.put(("hello", self.car_id, b""))

    def _status_filter(self) -> str:
        return protocol.status_topic(self.car_id) if self.car_id else "l2d/+/status"

    def _on_message(self, client, userdata, msg) -> None:
        try:
            car_id = protocol.car_id_from_topic(msg.topic)
        except protocol.ProtocolError as e:
            logger.warning("ignored a message on %s: %s", msg.topic, e.reason)
            return
        if msg.topic == protocol.episodes_topic(car_id):
            kind = "episode"
        elif msg.topic == protocol.status_topic(car_id):
            kind = "status"
        else:  # e.g. amqtt hands every client the retained weights of others' subscriptions
            return
        try:
            self.inbox.put_nowait((kind, car_id, bytes(msg.payload)))
        except queue.Full:  # the car keeps it on disk and sends it again without an ack
            logger.warning("inbox full: dropped an episode from %s (it will be re-sent)", car_id)

    def _publish_weights(self, car_id: str, message: bytes) -> None:
        self.client.publish(protocol.weights_topic(car_id), message, qos=1, retain=True)

    # --- worker ------------------------------------------------------------------------------
    def _work(self) -> None:
        while not self.stopped.is_set():
            try:
                kind, car_id, payload = self.inbox.get(timeout=0.2)
            except queue.Empty:
                continue
            if kind != "episode":  # a car came online (or we did): it needs weights to drive
                if kind == "hello" or self._car_online(payload):
                    self._publish_weights(car_id, self.core.weights_message())
                continue
            out = self.core.handle_episode(payload, car_id)
            self.client.publish(protocol.ack_topic(car_id), out.ack.encode(), qos=1)
            if out.weights is not None:
                self._publish_weights(car_id, out.weights)
                self.episodes_trained += 1
                self._report(car_id, out)
                if self.max_episodes and self.episodes_trained >= self.max_episodes:
                    self.stopped.set()

    @staticmethod
    def _car_online(payload: bytes) -> bool:
        try:
            status = protocol.Status.decode(payload)
        except protocol.ProtocolError:
            return False
        return status.role == "car" and status.state == "online"

    def _report(self, car_id: str, out) -> None:
        if self.tb is not None:
            step = self.core.total_steps
            self.tb.add_scalar(f"episode/return/{car_id}", out.episode_return, step)
            self.tb.add_scalar("episode/return", out.episode_return, step)
            self.tb.add_scalar("episode/steps", out.steps, step)
            self.tb.add_scalar("time/train_s", out.train_s, step)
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
        if not self.connected.wait(connect_timeout):
            self.client.loop_stop()
            raise RuntimeError(f"cannot reach the broker at {self.url.host}:{self.url.port} "
                               f"within {connect_timeout:.0f} s (is it running? credentials?)")
        if not self.quiet:
            print(f"trainer: agent {self.core.agent}, policy v{self.core.policy_version}, "
                  f"{len(self.core.index)} episodes so far; waiting for "
                  f"{self._episodes_filter()} on {self.url.host}:{self.url.port}", flush=True)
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


def _tensorboard(core: TrainerCore):
    """A TensorBoard writer in ``<data>/runs/<agent>-<time>`` (None without tensorboard)."""
    try:
        from torch.utils.tensorboard import SummaryWriter
    except ImportError:  # pragma: no cover - tensorboard is a dependency
        logger.warning("tensorboard is not installed: no TensorBoard logs")
        return None
    folder = core.data_dir / "runs" / f"{core.agent}-{time.strftime('%Y%m%d-%H%M%S')}"
    return SummaryWriter(str(folder))


def _parse(argv: list[str] | None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="donkey-l2d-trainer", description=__doc__.splitlines()[0])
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
    group.add_argument("--car-id", default="car1")
    group.add_argument("--all-cars", action="store_true", help="serve every car id")
    p.add_argument("--data-dir", default="trainer-data")
    p.add_argument("--task", default="steer", choices=["steer", "speed"])
    p.add_argument("--preset", default=None,
                   help="the agent's preset (dreamer: cpu (default), paper; sac: paper "
                   "(default), fast); the car's L2D_MODEL_PRESET must match")
    p.add_argument("--updates", type=int, default=None,
                   help="updates per episode (default: the preset's)")
    p.add_argument("--max-episodes", type=int, default=None)
    p.add_argument("--username", default=None)
    p.add_argument("--password-file", default=None, help="file whose first line is the password")
    p.add_argument("--tls-ca", default=None)
    p.add_argument("--max-message-mb", type=int, default=64,
                   help="largest episode or weights message accepted (MiB)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--quiet", action="store_true")
    return p.parse_args(argv)


def _read_users(path: str | None) -> dict[str, str] | None:
    if not path:
        return None
    users = {}
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        if line.strip() and not line.startswith("#"):
            name, sep, password = line.partition(":")
            if not sep or not name or not password:
                raise ValueError(f"{path}:{n}: expected name:password")
            users[name.strip()] = password.strip()
    return users


def main(argv: list[str] | None = None) -> int:
    args = _parse(argv)
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    if bool(args.broker) == bool(args.embedded_broker):
        print("donkey-l2d-trainer: give exactly one of --broker URL or --embedded-broker",
              file=sys.stderr)
        return 2
    broker = None
    try:
        password = None
        if args.password_file:
            password = Path(args.password_file).read_text().splitlines()[0]
        if args.embedded_broker:
            broker = EmbeddedBroker(host=args.bind, port=args.port,
                                    users=_read_users(args.broker_users))
            broker.start()
        mib = args.max_message_mb * 2**20
        limits = protocol.Limits(max_episode_bytes=mib, max_weights_bytes=mib)
        core = TrainerCore(args.agent, args.data_dir, task=args.task, preset=args.preset,
                           updates=args.updates, seed=args.seed, limits=limits)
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
