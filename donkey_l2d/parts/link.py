"""The car's end of the car-trainer link: episodes out, weights in, never blocking the loop.

Fixes what the original L2D link got wrong: QoS 1 and a persistent session instead of QoS 0;
subscriptions made in ``on_connect`` so a reconnect re-subscribes; episodes stay on the car's
disk until the trainer acks them (a ``.l2d_acked`` marker), so after a crash or a broker outage
they are sent again, and the trainer drops duplicates by episode id; weights are validated
against the policy's own tensor spec and driven on a probe frame (``agents/canary.py``) before
the pilot may use them; nothing is pickled.
"""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from types import MappingProxyType
from typing import Any

import paho.mqtt.client as mqtt

from ..agents.canary import WeightsCanaryError
from ..agents.trust import DroppedWeights, WeightsId, dropped_line, is_newer
from ..episode_state import BUSY_STATES
from ..mqtt_client import login_refusal, make_client, parse_broker_url
from ..protocol.episode_archive import pack_episode
from ..protocol.framing import Limits, ProtocolError
from ..protocol.messages import Ack, Status
from ..protocol.topics import (
    QOS,
    ack_topic,
    episodes_topic,
    status_topic,
    trainer_topic,
    weights_topic,
)
from ..protocol.weights import WeightsHeader, unpack_weights
from ..tubs import episode_id_of, model_of, policy_version_of

logger = logging.getLogger(__name__)

ACKED = ".l2d_acked"
REJECTED = ".l2d_rejected"


def latest_weights_path(models_dir: Path, agent: str) -> Path:
    """The car's last trusted weights of ``agent``."""
    return Path(models_dir) / f"{agent}-latest.l2dw"


@dataclass(frozen=True)
class LinkStatus:
    """What the link says on ``link/status`` each loop, for the parts that wait on the
    trainer (:class:`~donkey_l2d.parts.link_gate.LinkGate`): whether the broker is
    connected, the version of the weights held (-1: none yet), episodes awaiting the
    trainer's ack, the broker's refusal of the car's login (one line, None otherwise), the
    trainer's reasons for episodes it rejected (by episode id), weights messages refused
    for being dropped ones or invalid, and what the trainer last said it does."""

    connected: bool = False
    weights_version: int = -1
    pending: int = 0
    refused: str | None = None
    rejected: Mapping[str, str] = field(default_factory=dict)
    dropped_refused: int = 0
    rejected_weights: int = 0
    trainer_says: str | None = None


class CarLink:
    """Threaded part: ``run_threaded() -> (connected, weights_version, pending_episodes)``.

    ``on_weights(tensors, version, run_id, message)`` is called (from the network thread)
    with every valid new weights message: newer within the trainer run the car holds, or of
    another run (a trainer restarted on a new data dir counts from v0 again) whatever its
    version (``is_newer``), not among the car's ``dropped`` weights (``agents/trust.py``),
    and passing ``canary(tensors, version)`` (``agents.canary``: raises WeightsCanaryError).
    Invalid ones are logged and counted in ``rejected_weights`` (``dropped_refused`` counts
    the dropped ones: weights the car stopped trusting, which a retained message brings back
    at every connect). :meth:`keep` writes weights the pilot came to trust to ``models/``.
    Only tubs the link's ``agent`` drove are sent (their manifest's ``model``): a car folder
    also holds expert and random drives, which would train the wrong agent.
    ``refused`` is one line saying the broker refused the car's login (None otherwise): the
    car would wait for weights forever, so the vehicle stops with it.
    """

    def __init__(self, broker_url: str, car_id: str, data_dir: str | Path, agent: str,
                 spec: dict, on_weights: Callable[[dict, int, str, bytes], None] | None = None,
                 username: str | None = None, password: str | None = None,
                 tls_ca: str | None = None, limits: Limits | None = None,
                 resend_after_s: float = 30.0, flush_timeout_s: float = 10.0,
                 models_dir: str | Path | None = None,
                 canary: Callable[[dict, int], None] | None = None,
                 dropped: DroppedWeights | None = None) -> None:
        self.url = parse_broker_url(broker_url)
        self.car_id = car_id
        self.data_dir = Path(data_dir)
        self.agent = agent
        self.spec = spec
        self.on_weights = on_weights
        self.limits = limits or Limits()
        self.resend_after_s = resend_after_s
        self.flush_timeout_s = flush_timeout_s
        self.models_dir = Path(models_dir) if models_dir else None
        self.canary = canary
        self.dropped = dropped if dropped is not None else DroppedWeights(None)
        self.dropped_refused = 0
        self.connected = threading.Event()
        self.username = username
        self.refused: str | None = None
        self.weights_version = -1
        self.weights_run: str | None = None  #: run id of the weights held (None: none yet)
        self.rejected_weights = 0
        self._trainer_said: tuple[str, float] | None = None  #: (detail, when), paho's thread
        self.rejected_episodes: dict[str, str] = {}  #: episode id -> the trainer's reason
        self._rejected = MappingProxyType(self.rejected_episodes)  #: read-only, for the gate
        self._lock = threading.Lock()
        self._pending: dict[str, tuple[Path, int]] = {}  #: episode id -> (tub, policy version)
        self._sent_at: dict[str, float] = {}
        self._submitted: dict[str, float] = {}
        self.upload_s: dict[str, float] = {}  #: episode id -> seconds from submit to ack
        self._stop = threading.Event()
        self._busy: bool | None = None  #: whether the car drove when it last said so
        self.client = make_client(self.url, client_id=f"l2d-car-{car_id}", username=username,
                                  password=password, tls_ca=tls_ca)
        offline = Status(role="car", state="offline", car_id=car_id).encode()
        self.client.will_set(status_topic(car_id), offline, qos=QOS, retain=True)
        self.client.on_connect = self._on_connect
        self.client.on_disconnect = lambda *a, **k: self.connected.clear()
        self.client.on_message = self._on_message
        self._recover()
        self.client.connect_async(self.url.host, self.url.port, keepalive=20)
        self.client.loop_start()
        self._sender = threading.Thread(target=self._send_loop, name="l2d-link", daemon=True)
        self._sender.start()

    # --- episodes ------------------------------------------------------------------------------
    def _recover(self) -> None:
        """Episodes on disk without an ack (a crash, an outage) are sent again, if this
        link's agent drove them; others stay on disk, named in one line."""
        foreign: dict[str, int] = {}
        for tub in sorted(self.data_dir.glob("episode-*")):
            if not (tub / ACKED).exists() and not (tub / REJECTED).exists():
                try:
                    model = model_of(tub)
                    if model != self.agent:
                        foreign[str(model)] = foreign.get(str(model), 0) + 1
                        continue
                    self.submit(tub)
                except ProtocolError as e:
                    logger.warning("cannot send %s: %s", tub.name, e.reason)
        if foreign:
            counts = ", ".join(f"{n} by {model}" for model, n in sorted(foreign.items()))
            logger.warning("not sending %d tub(s) in %s that %s did not drive (%s): they "
                           "stay on disk", sum(foreign.values()), self.data_dir, self.agent,
                           counts)

    def submit(self, tub: Path, policy_version: int | None = None) -> str:
        """Queue a finished episode tub for upload (returns at once); its episode id."""
        eid = episode_id_of(tub)
        version = policy_version if policy_version is not None else policy_version_of(tub)
        with self._lock:
            self._pending[eid] = (Path(tub), version)
            self._submitted.setdefault(eid, time.monotonic())
        return eid

    @property
    def pending(self) -> int:
        with self._lock:
            return len(self._pending)

    def _send_loop(self) -> None:
        while not self._stop.wait(0.05):
            if not self.connected.is_set():
                continue
            now = time.monotonic()
            with self._lock:
                due = [(eid, tub, v) for eid, (tub, v) in self._pending.items()
                       if now - self._sent_at.get(eid, -1e9) > self.resend_after_s]
            for eid, tub, version in due:
                try:
                    msg = pack_episode(tub, car_id=self.car_id, agent=self.agent,
                                       policy_version=version, limits=self.limits)
                except ProtocolError as e:
                    logger.error("episode %s cannot be sent: %s", tub.name, e.reason)
                    self._mark(eid, REJECTED)
                    continue
                self.client.publish(episodes_topic(self.car_id), msg, qos=QOS)
                self._sent_at[eid] = now

    def _mark(self, eid: str, marker: str) -> None:
        with self._lock:
            entry = self._pending.pop(eid, None)
            self._sent_at.pop(eid, None)
        if entry is not None:
            (entry[0] / marker).touch()
            if marker == ACKED and eid in self._submitted:
                self.upload_s[eid] = time.monotonic() - self._submitted.pop(eid)

    # --- network thread ------------------------------------------------------------------------
    def _on_connect(self, client: mqtt.Client, userdata: Any, flags: mqtt.ConnectFlags,
                    reason_code: mqtt.ReasonCode,
                    properties: mqtt.Properties | None = None) -> None:
        if reason_code.is_failure:
            self._on_refused(reason_code)
            return
        self.refused = None
        client.subscribe([(weights_topic(self.car_id), QOS),
                          (ack_topic(self.car_id), QOS), (trainer_topic(self.car_id), 0)])
        online = Status(role="car", state="online", car_id=self.car_id).encode()
        client.publish(status_topic(self.car_id), online, qos=QOS, retain=True)
        with self._lock:  # whatever was in flight may be lost with the old connection
            self._sent_at.clear()
        self._busy = None  # say whether it drives again, on this connection
        self.connected.set()

    def _on_refused(self, reason_code: mqtt.ReasonCode) -> None:
        """paho retries every few seconds; a login refusal is kept for the vehicle to say and
        stop on (once), anything else is logged."""
        refusal = login_refusal(reason_code)
        if refusal is None:
            logger.error("broker refused the car: %s", reason_code)
        elif self.refused is None:
            user = self.username or "(none: L2D_BROKER_USERNAME is empty)"
            self.refused = (f"the broker at {self.url.host}:{self.url.port} refused the login "
                            f"of user {user}: {refusal}: check L2D_BROKER_USERNAME and "
                            "L2D_BROKER_PASSWORD_FILE")

    def _on_message(self, client: mqtt.Client, userdata: Any, msg: mqtt.MQTTMessage) -> None:
        if msg.topic == ack_topic(self.car_id):
            self._on_ack(bytes(msg.payload))
        elif msg.topic == weights_topic(self.car_id):
            self._on_weights(bytes(msg.payload))
        elif msg.topic == trainer_topic(self.car_id):
            self._on_trainer(bytes(msg.payload))

    #: the trainer's word is news for this long (it says how far a burst is every 2 s)
    TRAINER_NEWS_S = 10.0

    def _on_trainer(self, payload: bytes) -> None:
        try:
            status = Status.decode(payload)
        except ProtocolError as e:
            logger.warning("ignored a bad trainer status: %s", e.reason)
            return
        if status.role == "trainer":
            self._trainer_said = (status.detail, time.monotonic())

    @property
    def trainer_says(self) -> str | None:
        """What the trainer last said it is doing for this car, if it said so lately."""
        said = self._trainer_said
        if said is None or time.monotonic() - said[1] > self.TRAINER_NEWS_S:
            return None
        return said[0]

    def _on_ack(self, payload: bytes) -> None:
        try:
            ack = Ack.decode(payload)
        except ProtocolError as e:
            logger.warning("ignored a bad ack: %s", e.reason)
            return
        if ack.status in ("stored", "duplicate"):
            self._mark(ack.episode_id, ACKED)
        elif ack.episode_id:
            logger.error("trainer rejected episode %s: %s", ack.episode_id[:8], ack.reason)
            self._mark(ack.episode_id, REJECTED)
            with self._lock:  # no weights will answer it: the car must not wait for them
                self.rejected_episodes[ack.episode_id] = ack.reason

    def _on_weights(self, payload: bytes) -> None:
        try:
            header, tensors = unpack_weights(payload, expected_agent=self.agent,
                                             expected_spec=self.spec,
                                             limits=self.limits)
        except ProtocolError as e:
            self._reject_weights(e.reason)
            return
        if not self._is_news(header):
            return
        was = self.dropped.why(WeightsId.of(header, payload))
        if was is not None:
            self.dropped_refused += 1
            self._reject_weights(f"{dropped_line(was)}; the car does not load them again")
            return
        if self.canary is not None:
            try:
                self.canary(tensors, header.policy_version)
            except WeightsCanaryError as e:
                self._reject_weights(f"v{header.policy_version} failed the canary: "
                                     f"{e.reason}")
                return
        if self.on_weights is not None:
            self.on_weights(tensors, header.policy_version, header.run_id, payload)
        # last: the gate (vehicle.py) reads these, and the pilot has the weights by now
        self.weights_run, self.weights_version = header.run_id, header.policy_version

    def _reject_weights(self, reason: str) -> None:
        self.rejected_weights += 1
        logger.error("refused weights: %s (the current policy keeps driving)", reason)

    def _is_news(self, header: WeightsHeader) -> bool:
        """Newer than the weights held, as :func:`~donkey_l2d.agents.trust.is_newer` orders
        them (a trainer restarted on a new data dir is taken at its v0); an older version of
        the run held is worth a line, the same one again (retained, at every connect) not."""
        held = None if self.weights_run is None else WeightsId(self.weights_run,
                                                               self.weights_version)
        if is_newer(WeightsId.of(header), held):
            return True
        if header.policy_version < self.weights_version:
            logger.warning("ignored weights v%d of run %s: the car holds v%d of that run",
                           header.policy_version, header.run_id or "-", self.weights_version)
        return False

    def keep(self, payload: bytes) -> None:
        """Weights that drove cleanly (the pilot trusts them), as received, in
        ``models/<agent>-latest.l2dw``: drive them later without a trainer (``--model
        models/<agent>-latest.l2dw``), or go back to them after a restart."""
        if self.models_dir is None:
            return
        self.models_dir.mkdir(parents=True, exist_ok=True)
        final = latest_weights_path(self.models_dir, self.agent)
        tmp = final.with_suffix(".tmp")
        tmp.write_bytes(payload)
        tmp.replace(final)

    # --- part --------------------------------------------------------------------------------
    def probe(self, timeout_s: float = 0.5) -> str:
        """Why the broker does not answer, in the socket's words ("Connection refused",
        "timed out", a name that does not resolve): paho's reconnect loop keeps that to
        itself. A TCP connect only; the MQTT session is paho's."""
        try:
            with socket.create_connection((self.url.host, self.url.port), timeout=timeout_s):
                return "it accepts TCP connections but no MQTT session is up yet"
        except OSError as e:
            return e.strerror or str(e) or type(e).__name__

    def update(self) -> None:
        """donkeycar's thread hook: the work happens in paho's and the sender's threads."""
        self._stop.wait()

    def run_threaded(self, episode_state: str | None = None
                     ) -> tuple[bool, int, int, LinkStatus]:
        self._tell_state(episode_state)
        status = LinkStatus(self.connected.is_set(), self.weights_version, self.pending,
                            self.refused, self._rejected, self.dropped_refused,
                            self.rejected_weights, self.trainer_says)
        return status.connected, status.weights_version, status.pending, status

    def run(self, episode_state: str | None = None) -> tuple[bool, int, int, LinkStatus]:
        return self.run_threaded(episode_state)

    def _tell_state(self, state: str | None) -> None:
        """Say on the status topic when the car starts and stops driving (not retained: the
        retained status stays online/offline)."""
        busy = state in BUSY_STATES
        if state is None or busy == self._busy or not self.connected.is_set():
            return
        self._busy = busy
        status = Status(role="car", state=str(state), car_id=self.car_id)
        self.client.publish(status_topic(self.car_id), status.encode(), qos=0)

    def shutdown(self) -> None:
        """Give the last episode a moment to reach the trainer (it stays on disk and is sent
        again next time if not), then say offline and disconnect."""
        if self._stop.is_set():
            return
        deadline = time.monotonic() + self.flush_timeout_s
        while self.pending and self.connected.is_set() and time.monotonic() < deadline:
            time.sleep(0.05)
        self._stop.set()
        offline = Status(role="car", state="offline", car_id=self.car_id).encode()
        if self.connected.is_set():
            self.client.publish(status_topic(self.car_id), offline, qos=QOS,
                                retain=True).wait_for_publish(timeout=2.0)
        self.client.disconnect()
        self.client.loop_stop()
