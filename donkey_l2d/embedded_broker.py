"""An in-process MQTT broker (amqtt) for the car-trainer link, so the main job needs nothing
installed: `EmbeddedBroker(port=0, users=None)`, amqtt on its own asyncio loop in a daemon
thread. Clients (URL parsing, the paho client factory) are in `mqtt_client.py`, which the car
imports without this module's amqtt.

For production links use mosquitto (persistence across broker restarts, TLS; its config,
logins and per-car ACL from `donkey-l2d broker-config`); the embedded broker is for the demo,
single-machine runs and tests. What amqtt 0.12 does and does
not do for our use is listed in `EmbeddedBroker`'s docstring.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import shutil
import tempfile
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from amqtt.broker import Broker
from amqtt.contexts import Action
from amqtt.plugins.base import BaseAuthPlugin, BaseTopicPlugin

from .broker_config import allowed
from .broker_users import check_users

#: loggers amqtt (and its state machine library) write to; INFO/DEBUG is one line per packet
_AMQTT_LOGGERS = ("amqtt", "transitions")

_log = logging.getLogger(__name__)


class _AcceptAllAuthPlugin(BaseAuthPlugin):
    """amqtt auth plugin for an open broker that still keeps persistent sessions.

    amqtt's own AnonymousAuthPlugin (allow_anonymous=True) marks every session anonymous, and
    amqtt then neither queues QoS 1 messages for such a session while it is offline nor keeps
    the session (amqtt/broker.py `_run_broadcast`, `_session_monitor`). Accepting without that
    mark gives anonymous clients the MQTT 3.1.1 persistent-session behaviour.
    """

    @dataclass
    class Config:
        """No options."""

    async def authenticate(self, *, session: Any) -> bool:
        return True


class _CarTopicsPlugin(BaseTopicPlugin):
    """amqtt topic plugin for `broker_config.allowed`: mosquitto's pattern ACL from
    `donkey-l2d broker-config`, checked on publish, subscribe and delivery."""

    @dataclass
    class Config:
        trainer_user: str = "trainer"

    async def topic_filtering(self, *, session: Any = None, topic: str | None = None,
                              action: Action | None = None) -> bool:
        user = session.username if session else None
        if not topic:
            return False
        return allowed(user, topic, action == Action.PUBLISH, self.config.trainer_user)


class _Broker(Broker):
    """amqtt's Broker, but a connecting client gets only the retained messages it may read.

    amqtt 0.12 sends every connecting client the retained messages of every filter any
    client subscribed to, unchecked by the topic plugins (`_handle_client_session`): car2
    would get car1's weights. Here a filter the client may not subscribe to sends nothing.
    """

    async def _publish_retained_messages_for_subscription(self, subscription: tuple[str, int],
                                                          session: Any) -> None:
        if await self._topic_filtering(session, subscription[0], Action.SUBSCRIBE):
            await super()._publish_retained_messages_for_subscription(subscription, session)


def _write_password_file(path: Path, users: dict[str, str]) -> None:
    """`user:argon2-hash` lines, the format amqtt's FileAuthPlugin reads (it verifies Argon2,
    and legacy sha512-crypt only on Python < 3.13)."""
    from pwdlib import PasswordHash  # amqtt's own dependency
    from pwdlib.hashers.argon2 import Argon2Hasher

    hasher = PasswordHash((Argon2Hasher(),))
    path.touch(mode=0o600)
    path.write_text("".join(f"{name}:{hasher.hash(pw)}\n" for name, pw in users.items()))


class EmbeddedBroker:
    """An amqtt 0.12 MQTT 3.1.1 broker on its own asyncio loop in a daemon thread.

    Args:
        host: address to bind; 127.0.0.1 (default) keeps it off the network.
        port: TCP port; 0 picks a free one (read it from `port` / `url` after `start`).
        users: {username: password}. With it, only those credentials are accepted (anonymous
            and wrong passwords get CONNACK 5 "not authorized"); a temporary Argon2 password
            file is written for amqtt and removed on `stop`. Without it, anyone may connect
            anywhere. With it, the ACL of `donkey-l2d broker-config` holds too: every user
            but `trainer_user` is a car whose name is its car id and which may publish only
            to l2d/<name>/episodes and l2d/<name>/status and subscribe only to
            l2d/<name>/episodes/ack and l2d/<name>/weights; `trainer_user` may publish and
            subscribe anywhere under l2d/. A publish that is not allowed is acknowledged and
            dropped; a subscription that is not allowed gets SUBACK 0x80.
        trainer_user: the user name that reads and writes all of l2d/# (with `users`).
            Every name, this one too, is held to the car-id characters
            (`broker_users.check_users`), as `donkey-l2d broker-config` holds mosquitto's.
        log_level: level for amqtt's loggers (they log every packet at INFO/DEBUG).

    Checked against amqtt 0.12.1 (tests/test_brokers.py):
    - QoS 1 publish/subscribe, retained messages to later subscribers, and QoS 1 messages
      queued for an offline persistent-session client (clean_session=False, same client id)
      all work, with or without `users`. Without `users` this class installs an accept-all
      auth plugin: amqtt's own AnonymousAuthPlugin marks sessions anonymous, and for those
      amqtt answers session_present=1 yet queues nothing while the client is offline, and
      drops the session about 1 s after it disconnects.
    - Everything is in memory: `stop` loses sessions, queued and retained messages. A restart
      is a new, empty broker; clients must re-subscribe in `on_connect` (as make_client says).
    - Messages queued for an offline client are delivered with the retain flag set, and are
      delivered at the subscription's QoS rather than min(publish QoS, subscription QoS).
    - On every CONNECT amqtt also sends the client (at QoS 0, retain flag set) the retained
      messages of every topic filter that *any* client has subscribed to, whether or not this
      client subscribed to it; so a client may also get one retained message twice (on
      CONNECT and on its SUBSCRIBE). Check the topic in `on_message` (or route with
      `message_callback_add`) and tolerate duplicates, as QoS 1 requires anyway. With
      `users`, only of the filters this client may subscribe to (`_Broker`).
    - Occasionally (a client disconnecting while the broker still drains bytes to it) amqtt
      leaves the server-side socket unclosed until garbage collection.
    - A TCP connection that closes without sending CONNECT (a port probe) is logged at ERROR
      and amqtt never closes its transport (it leaks until garbage collection); probe with an
      MQTT CONNECT instead.
    - No TLS here (amqtt can, but we do not configure certificates), no MQTT 5.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        port: int = 0,
        users: dict[str, str] | None = None,
        log_level: int = logging.WARNING,
        trainer_user: str = "trainer",
    ) -> None:
        if not isinstance(port, int) or not 0 <= port <= 65535:
            raise ValueError(f"port must be 0 (pick a free one) or 1..65535, got {port!r}")
        if users is not None:
            check_users(users, trainer_user)
        self.trainer_user = trainer_user
        self.host = host
        self._requested_port = port
        self._port: int | None = None
        self._users = dict(users) if users else None
        self._log_level = log_level
        self._loop: asyncio.AbstractEventLoop | None = None
        self._thread: threading.Thread | None = None
        self._broker: Any = None
        self._tmpdir: Path | None = None
        self._lock = threading.Lock()

    # -- public API ------------------------------------------------------------------------
    @property
    def port(self) -> int:
        if self._port is None:
            raise RuntimeError("EmbeddedBroker.port is known only after start()")
        return self._port

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"mqtt://{host}:{self.port}"

    @property
    def running(self) -> bool:
        return self._broker is not None

    def start(self, timeout: float = 10.0) -> EmbeddedBroker:
        """Start the broker; return once its port accepts TCP connections.

        Raises RuntimeError if it is not serving within `timeout` seconds or fails to bind.
        Calling it on a running broker does nothing.
        """
        with self._lock:
            if self._broker is not None:
                return self
            for name in _AMQTT_LOGGERS:
                logging.getLogger(name).setLevel(self._log_level)
            try:
                config = self._config()
                self._loop = asyncio.new_event_loop()
                self._thread = threading.Thread(
                    target=self._run_loop, args=(self._loop,), name="l2d-mqtt-broker", daemon=True
                )
                self._thread.start()
                self._broker, self._port = self._wait_started(self._loop, config, timeout)
            except BaseException:
                self._stop_locked(timeout)
                raise
            return self

    def _wait_started(self, loop: asyncio.AbstractEventLoop, config: dict[str, Any],
                      timeout: float) -> tuple[Any, int]:
        where = f"{self.host}:{self._requested_port}"
        future = asyncio.run_coroutine_threadsafe(self._astart(config), loop)
        try:
            return future.result(timeout)
        except TimeoutError:
            future.cancel()
            raise RuntimeError(
                f"embedded MQTT broker did not start on {where} within {timeout} s"
            ) from None
        except Exception as exc:
            raise RuntimeError(
                f"embedded MQTT broker failed to start on {where}: {exc!r} "
                "(port already in use? pass port=0 to pick a free one)"
            ) from exc

    def stop(self, timeout: float = 10.0) -> None:
        """Shut the broker down, stop its thread, remove its temp files. Idempotent."""
        with self._lock:
            self._stop_locked(timeout)

    def __enter__(self) -> EmbeddedBroker:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def __repr__(self) -> str:
        where = self.url if self._port is not None else f"{self.host}:{self._requested_port}"
        return f"EmbeddedBroker({where}, auth={self._users is not None}, running={self.running})"

    # -- internals -------------------------------------------------------------------------
    def _config(self) -> dict[str, Any]:
        if self._users is None:
            auth: dict[str, dict[str, str]] = {f"{__name__}._AcceptAllAuthPlugin": {}}
        else:
            self._tmpdir = Path(tempfile.mkdtemp(prefix="l2d-amqtt-"))
            pwfile = self._tmpdir / "passwd"
            _write_password_file(pwfile, self._users)
            auth = {"amqtt.plugins.authentication.FileAuthPlugin": {"password_file": str(pwfile)},
                    f"{__name__}._CarTopicsPlugin": {"trainer_user": self.trainer_user}}
        host = f"[{self.host}]" if ":" in self.host else self.host
        return {
            "listeners": {"default": {"type": "tcp", "bind": f"{host}:{self._requested_port}"}},
            # only auth (and ACL) plugins: no $SYS plugin (needs psutil), no per-packet loggers
            "plugins": auth,
        }

    @staticmethod
    def _run_loop(loop: asyncio.AbstractEventLoop) -> None:
        asyncio.set_event_loop(loop)
        try:
            loop.run_forever()
        finally:
            pending = [t for t in asyncio.all_tasks(loop) if not t.done()]
            for task in pending:
                task.cancel()
            if pending:
                loop.run_until_complete(asyncio.gather(*pending, return_exceptions=True))
            loop.run_until_complete(loop.shutdown_asyncgens())
            loop.close()

    async def _astart(self, config: dict[str, Any]) -> tuple[Any, int]:
        broker = _Broker(config, loop=asyncio.get_running_loop())
        await broker.start()
        # amqtt has no public accessor for the bound address; its listeners are asyncio.Server
        # objects in Broker._servers (amqtt 0.12). A serving server's socket is listening, so
        # TCP connections are accepted from here on. (No TCP probe: amqtt logs an ERROR for
        # every connection that closes without sending CONNECT.)
        server = broker._servers["default"].instance
        if not server.is_serving():
            await broker.shutdown()
            raise RuntimeError("amqtt started but its listener is not serving")
        return broker, server.sockets[0].getsockname()[1]

    def _stop_locked(self, timeout: float) -> None:
        loop, thread, broker = self._loop, self._thread, self._broker
        self._broker = None
        if loop is not None and broker is not None and not loop.is_closed():
            future = asyncio.run_coroutine_threadsafe(broker.shutdown(), loop)
            try:
                future.result(timeout)
            except Exception as exc:  # still stop the loop and thread below
                _log.warning("embedded MQTT broker did not shut down cleanly: %r", exc)
        if loop is not None and not loop.is_closed():
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(loop.stop)
        if thread is not None:
            thread.join(timeout)
            if thread.is_alive():
                _log.warning("embedded MQTT broker thread still running after %s s", timeout)
        self._loop, self._thread = None, None
        if self._tmpdir is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)
            self._tmpdir = None
