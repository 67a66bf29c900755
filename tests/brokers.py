"""Test helpers for real MQTT brokers and real paho clients.

- `Mosquitto`: one private `mosquitto` process per instance, on a free loopback port, with
  on-disk persistence (a `restart()` keeps persistent sessions, queued QoS 1 and retained
  messages), optional password auth and optional TLS.
- `Peer`: a paho client from `donkey_l2d.mqtt_client.make_client` that subscribes in `on_connect`
  (so it re-subscribes after every reconnect) and records what it receives, with waits that
  all take a timeout.
- `connack`: the broker's answer to one CONNECT, without a loop thread or reconnect backoff.
- `mosquitto_with_config`: mosquitto run on a config file of its own (e.g. one that
  `donkey-l2d broker-config` wrote).
"""

from __future__ import annotations

import contextlib
import os
import pwd
import queue
import shutil
import signal
import socket
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import paho.mqtt.client as mqtt

from donkey_l2d.mqtt_client import make_client, parse_broker_url

#: where Debian puts the broker; /usr/sbin is not on every user's PATH
_SBIN_DIRS = ("/usr/sbin", "/usr/local/sbin", "/sbin")


def find_binary(name: str) -> str | None:
    """Path of `name` on PATH or in the sbin folders, or None."""
    found = shutil.which(name)
    if found:
        return found
    for folder in _SBIN_DIRS:
        path = Path(folder) / name
        if path.is_file() and os.access(path, os.X_OK):
            return str(path)
    return None


def free_port(host: str = "127.0.0.1") -> int:
    """A TCP port that was free a moment ago (the OS picks it)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


def wait_for_port(host: str, port: int, timeout: float) -> bool:
    """True once `host:port` accepts a TCP connection, False after `timeout` seconds.
    (Not for amqtt: it logs an ERROR, and leaks the socket, for a connection without CONNECT.)"""
    deadline = time.monotonic() + timeout
    while True:
        try:
            with socket.create_connection((host, port), timeout=0.5):
                return True
        except OSError:
            if time.monotonic() >= deadline:
                return False
            time.sleep(0.02)


class Mosquitto:
    """A private mosquitto broker for one test.

    Args:
        users: {username: password}; with it `allow_anonymous false` and a password file made
            with `mosquitto_passwd -b`. Without it anyone may connect.
        workdir: folder for the config, password file, persistence db and log (a new temp
            folder, removed by `close()`, when None; pytest's tmp_path is kept for debugging).
        certfile, keyfile: PEM server certificate and key: the listener speaks TLS (mqtts).
        autosave_interval: seconds between persistence saves. mosquitto always saves on
            SIGTERM (`stop`); after SIGKILL (`kill`) whatever changed since the last save is lost.

    Listens on 127.0.0.1 only, on a port picked at construction and kept by `restart()`.
    """

    def __init__(
        self,
        users: dict[str, str] | None = None,
        workdir: str | Path | None = None,
        certfile: str | Path | None = None,
        keyfile: str | Path | None = None,
        autosave_interval: int | None = None,
    ) -> None:
        binary = find_binary("mosquitto")
        if binary is None:
            raise FileNotFoundError("mosquitto not found: apt-get install -y mosquitto")
        if (certfile is None) != (keyfile is None):
            raise ValueError("TLS needs both certfile and keyfile")
        self.binary = binary
        self.users = dict(users) if users else None
        self._own_dir = workdir is None
        if workdir is None:
            workdir = tempfile.mkdtemp(prefix="l2d-mosquitto-")
        self.workdir = Path(workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.tls = certfile is not None
        self.host = "127.0.0.1"
        self.port = free_port(self.host)
        self.conf_path = self.workdir / "mosquitto.conf"
        self.log_path = self.workdir / "mosquitto.log"
        self.data_dir = self.workdir / "data"
        self.data_dir.mkdir(exist_ok=True)
        self._proc: subprocess.Popen[bytes] | None = None
        self._write_config(certfile, keyfile, autosave_interval)

    # -- lifecycle -------------------------------------------------------------------------
    @property
    def url(self) -> str:
        return f"{'mqtts' if self.tls else 'mqtt'}://{self.host}:{self.port}"

    @property
    def running(self) -> bool:
        return self._proc is not None and self._proc.poll() is None

    def start(self, timeout: float = 10.0) -> Mosquitto:
        """Start mosquitto; return once its port accepts TCP connections."""
        if self.running:
            return self
        with self.log_path.open("ab") as log:
            log.write(f"--- start {time.strftime('%H:%M:%S')} port {self.port}\n".encode())
            log.flush()
            self._proc = subprocess.Popen(
                [self.binary, "-c", str(self.conf_path)],
                stdin=subprocess.DEVNULL,
                stdout=log,
                stderr=subprocess.STDOUT,
            )
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self._proc.poll() is not None:
                code = self._proc.returncode
                raise RuntimeError(f"mosquitto exited ({code}) on start:\n{self.log_text()}")
            if wait_for_port(self.host, self.port, timeout=0.05):
                return self
        self.kill()
        raise RuntimeError(
            f"mosquitto did not accept connections on {self.host}:{self.port} within {timeout} s:"
            f"\n{self.log_text()}"
        )

    def stop(self, timeout: float = 10.0) -> None:
        """SIGTERM (mosquitto saves its persistence db) and wait. Idempotent."""
        self._signal(signal.SIGTERM, timeout)

    def kill(self, timeout: float = 10.0) -> None:
        """SIGKILL, as a crash or power loss, and wait. Idempotent."""
        self._signal(signal.SIGKILL, timeout)

    def restart(self, timeout: float = 10.0) -> Mosquitto:
        """`stop()` then `start()`: same port, config and persistence."""
        self.stop(timeout)
        return self.start(timeout)

    def close(self) -> None:
        """Stop, and remove the work folder if this instance made it."""
        self.stop()
        if self._own_dir:
            shutil.rmtree(self.workdir, ignore_errors=True)

    def log_text(self) -> str:
        try:
            return self.log_path.read_text(errors="replace")
        except FileNotFoundError:
            return "(no log)"

    def __enter__(self) -> Mosquitto:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"Mosquitto({self.url}, auth={self.users is not None}, running={self.running})"

    # -- internals -------------------------------------------------------------------------
    def _signal(self, sig: signal.Signals, timeout: float) -> None:
        proc, self._proc = self._proc, None
        if proc is None or proc.poll() is not None:
            return
        proc.send_signal(sig)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout)
            raise RuntimeError(
                f"mosquitto ignored {sig.name} for {timeout} s (killed):\n{self.log_text()}"
            ) from None

    def _write_config(
        self,
        certfile: str | Path | None,
        keyfile: str | Path | None,
        autosave_interval: int | None,
    ) -> None:
        lines = [
            # run as root, mosquitto would switch to user "mosquitto", which cannot write here
            f"user {pwd.getpwuid(os.getuid()).pw_name}",
            "persistence true",
            f"persistence_location {self.data_dir}/",
            "log_dest stderr",
            "log_type error",
            "log_type warning",
            "log_type notice",
            "log_type information",
            "log_timestamp_format %H:%M:%S",
        ]
        if autosave_interval is not None:
            lines.append(f"autosave_interval {int(autosave_interval)}")
        if self.users is None:
            lines.append("allow_anonymous true")
        else:
            lines += ["allow_anonymous false", f"password_file {self._write_passwords()}"]
        lines.append(f"listener {self.port} {self.host}")
        if certfile is not None:
            lines += [f"certfile {certfile}", f"keyfile {keyfile}"]
        self.conf_path.write_text("\n".join(lines) + "\n")

    def _write_passwords(self) -> Path:
        tool = find_binary("mosquitto_passwd")
        if tool is None:
            raise FileNotFoundError("mosquitto_passwd not found: apt-get install -y mosquitto")
        path = self.workdir / "passwd"
        path.write_text("")
        path.chmod(0o600)
        for name, password in (self.users or {}).items():
            subprocess.run(
                [tool, "-b", str(path), name, password],
                check=True, capture_output=True, timeout=10,
            )
        return path


@contextlib.contextmanager
def mosquitto_with_config(conf: Path, host: str, port: int, timeout: float = 10.0):
    """mosquitto on `conf` (which must listen on `host:port`) until the block ends; its output
    goes to mosquitto.log beside `conf` and is in the error if it does not start."""
    binary = find_binary("mosquitto")
    if binary is None:
        raise FileNotFoundError("mosquitto not found: apt-get install -y mosquitto")
    log_path = Path(conf).parent / "mosquitto.log"
    with log_path.open("ab") as log:
        proc = subprocess.Popen([binary, "-c", str(conf)], stdin=subprocess.DEVNULL,
                                stdout=log, stderr=subprocess.STDOUT)
    try:
        deadline = time.monotonic() + timeout
        while not wait_for_port(host, port, timeout=0.05):
            if proc.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"mosquitto -c {conf} did not start:\n{log_path.read_text()}")
        yield log_path
    finally:
        proc.terminate()
        proc.wait(timeout)


@dataclass(frozen=True)
class Received:
    topic: str
    payload: bytes
    qos: int
    retain: bool


class Peer:
    """A real paho client for tests: subscribes (QoS 1) in `on_connect`, records messages.

    `ready` is set once connected and every subscription is acknowledged, cleared on
    disconnect. Messages on the subscribed filters go to `messages`; anything else the broker
    sends lands in `unexpected` (amqtt sends retained messages of others' subscriptions).
    """

    def __init__(
        self,
        url: str,
        client_id: str,
        subscriptions: tuple[str, ...] | list[str] = (),
        username: str | None = None,
        password: str | None = None,
        clean_session: bool = False,
        tls_ca: str | None = None,
        keepalive: int = 10,
    ) -> None:
        self.url = parse_broker_url(url)
        self.client_id = client_id
        self.subscriptions = list(subscriptions)
        self.keepalive = keepalive
        self.client = make_client(
            self.url, client_id, username, password, tls_ca=tls_ca, clean_session=clean_session
        )
        self.ready = threading.Event()
        self._changed = threading.Condition()
        self.connects: list[mqtt.ConnectFlags] = []
        self.messages: queue.Queue[Received] = queue.Queue()
        self.unexpected: queue.Queue[Received] = queue.Queue()
        self._pending_mids: set[int] = set()
        self._lock = threading.Lock()
        self.client.on_connect = self._on_connect
        self.client.on_subscribe = self._on_subscribe
        self.client.on_disconnect = self._on_disconnect
        self.client.on_message = self._on_unexpected
        for topic in self.subscriptions:
            self.client.message_callback_add(topic, self._on_message)

    # -- use -------------------------------------------------------------------------------
    def start(self, timeout: float = 5.0) -> Peer:
        self.client.connect_async(self.url.host, self.url.port, keepalive=self.keepalive)
        self.client.loop_start()
        return self.wait_ready(timeout)

    def wait_ready(self, timeout: float = 5.0, connects: int = 1) -> Peer:
        """Wait until connected and subscribed, for at least the `connects`-th time."""
        with self._changed:
            ok = self._changed.wait_for(
                lambda: self.ready.is_set() and len(self.connects) >= connects, timeout
            )
        assert ok, (
            f"{self.client_id}: not connected and subscribed (connect #{connects}) within "
            f"{timeout} s; connects so far: {self.connects}"
        )
        return self

    def stop(self) -> None:
        """Clean DISCONNECT (the broker keeps a persistent session) and stop the loop thread."""
        self.client.disconnect()
        self.client.loop_stop()
        self.ready.clear()

    def publish(self, topic: str, payload: bytes, qos: int = 1, retain: bool = False,
                timeout: float = 5.0) -> None:
        """Publish and wait until the broker acknowledged it (PUBACK for QoS 1)."""
        info = self.client.publish(topic, payload, qos=qos, retain=retain)
        info.wait_for_publish(timeout)
        assert info.is_published(), f"{self.client_id}: {topic} not acknowledged in {timeout} s"

    def get(self, timeout: float = 5.0) -> Received:
        try:
            return self.messages.get(timeout=timeout)
        except queue.Empty:
            raise AssertionError(f"{self.client_id}: no message within {timeout} s") from None

    def get_n(self, n: int, timeout: float = 5.0) -> list[Received]:
        deadline = time.monotonic() + timeout
        got: list[Received] = []
        while len(got) < n:
            left = deadline - time.monotonic()
            try:
                got.append(self.messages.get(timeout=max(left, 0.0)))
            except queue.Empty:
                raise AssertionError(
                    f"{self.client_id}: {len(got)}/{n} messages within {timeout} s: {got}"
                ) from None
        return got

    def assert_quiet(self, wait: float = 0.2) -> None:
        """No further message on the subscribed filters within `wait` seconds."""
        try:
            extra = self.messages.get(timeout=wait)
        except queue.Empty:
            return
        raise AssertionError(f"{self.client_id}: unexpected extra message {extra}")

    def __enter__(self) -> Peer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    # -- paho callbacks (loop thread) ------------------------------------------------------
    def _on_connect(self, client, userdata, flags, reason_code, properties) -> None:
        if reason_code.is_failure:
            return
        self.connects.append(flags)
        if not self.subscriptions:
            self._set_ready()
            return
        result, mid = client.subscribe([(topic, 1) for topic in self.subscriptions])
        if result == mqtt.MQTT_ERR_SUCCESS:
            with self._lock:
                self._pending_mids.add(mid)

    def _on_subscribe(self, client, userdata, mid, reason_codes, properties) -> None:
        with self._lock:
            self._pending_mids.discard(mid)
            done = not self._pending_mids
        if all(not rc.is_failure for rc in reason_codes) and done:
            self._set_ready()

    def _set_ready(self) -> None:
        with self._changed:
            self.ready.set()
            self._changed.notify_all()

    def _on_disconnect(self, client, userdata, flags, reason_code, properties) -> None:
        self.ready.clear()

    def _on_message(self, client, userdata, msg: mqtt.MQTTMessage) -> None:
        self.messages.put(Received(msg.topic, msg.payload, msg.qos, bool(msg.retain)))

    def _on_unexpected(self, client, userdata, msg: mqtt.MQTTMessage) -> None:
        self.unexpected.put(Received(msg.topic, msg.payload, msg.qos, bool(msg.retain)))


def connack(
    url: str,
    client_id: str,
    username: str | None = None,
    password: str | None = None,
    timeout: float = 5.0,
) -> mqtt.ReasonCode:
    """The broker's CONNACK reason code for one CONNECT (no loop thread, no retry)."""
    parsed = parse_broker_url(url)
    client = make_client(parsed, client_id, username, password, clean_session=True)
    result: list[mqtt.ReasonCode] = []
    client.on_connect = lambda c, u, flags, rc, props: result.append(rc)
    client.connect(parsed.host, parsed.port, keepalive=10)
    deadline = time.monotonic() + timeout
    try:
        while not result and time.monotonic() < deadline:
            client.loop(timeout=0.05)
    finally:
        # accepted: send DISCONNECT and let the loop close the socket; refused: paho has
        # closed it already and loop() just reports "no connection"
        client.disconnect()
        client.loop(timeout=0.05)
    assert result, f"no CONNACK from {url} within {timeout} s"
    return result[0]
