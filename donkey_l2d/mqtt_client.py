"""The MQTT client side of the car-trainer link: broker URLs and a paho client factory.

- `parse_broker_url("mqtt://host:1883")` -> `BrokerURL`; credentials are never part of a URL.
- `make_client(url, client_id, ...)` -> an unconnected paho-mqtt 2 client (MQTT 3.1.1,
  persistent session, reconnect backoff). The caller sets callbacks, subscribes in
  `on_connect` (so a reconnect re-subscribes), then calls `connect_async` + `loop_start`.

Apart from the embedded broker (`embedded_broker.py`, amqtt): the car connects to a broker and
never runs one, so it must not import a broker server.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from urllib.parse import urlsplit

import paho.mqtt.client as mqtt

CREDENTIALS_ERROR = (
    "credentials come from config (L2D_BROKER_USERNAME / password file), "
    "never from the command line or URL"
)
_DEFAULT_PORTS = {"mqtt": 1883, "mqtts": 8883}

#: CONNACK answers (paho's names) that retrying with the same credentials cannot change
LOGIN_REFUSALS = ("Bad user name or password", "Not authorized")

#: paho reconnect backoff, seconds: first retry after MIN, doubling up to MAX
RECONNECT_MIN_DELAY_S = 0.5
RECONNECT_MAX_DELAY_S = 10.0


@dataclass(frozen=True)
class BrokerURL:
    """Where the broker listens. `tls` is True for `mqtts://`."""

    host: str
    port: int
    tls: bool = False

    @property
    def scheme(self) -> str:
        return "mqtts" if self.tls else "mqtt"

    def __str__(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"{self.scheme}://{host}:{self.port}"


def parse_broker_url(url: str) -> BrokerURL:
    """Parse `mqtt://host[:port]` (default 1883) or `mqtts://host[:port]` (TLS, default 8883).

    Raises ValueError for another scheme, a missing host, a bad port, a path/query, or any
    user name or password in the URL. Error messages never repeat the URL (it may hold a
    password).
    """
    if not isinstance(url, str):
        raise ValueError(f"broker URL must be a string like mqtt://host:1883, got {type(url)}")
    parts = urlsplit(url.strip())
    # any "@" (also in "user:pw@host" without a scheme): a broker URL never needs one
    if "@" in url or parts.username is not None or parts.password is not None:
        raise ValueError(f"broker URL must not hold a user name or password: {CREDENTIALS_ERROR}")
    scheme = parts.scheme.lower()
    if scheme not in _DEFAULT_PORTS:
        raise ValueError(
            f"broker URL scheme must be mqtt:// or mqtts:// (TLS), got {parts.scheme!r}: "
            "write it as mqtt://host:1883"
        )
    if not parts.hostname:
        raise ValueError("broker URL has no host: write it as mqtt://host:1883")
    try:
        port = parts.port
    except ValueError as exc:  # non-numeric or out of 0..65535
        raise ValueError(f"broker URL port must be 1..65535 ({exc})") from None
    if port is None:
        if parts.netloc.endswith(":"):
            raise ValueError("broker URL has an empty port: write mqtt://host:1883 or mqtt://host")
        port = _DEFAULT_PORTS[scheme]
    if not 1 <= port <= 65535:
        raise ValueError(f"broker URL port must be 1..65535, got {port}")
    if parts.path not in ("", "/") or parts.query or parts.fragment:
        raise ValueError("broker URL must be only scheme://host:port, without path or query")
    return BrokerURL(host=parts.hostname, port=port, tls=scheme == "mqtts")


def make_client(
    url: BrokerURL,
    client_id: str,
    username: str | None = None,
    password: str | None = None,
    tls_ca: str | None = None,
    clean_session: bool = False,
) -> mqtt.Client:
    """A paho-mqtt 2 client for `url`, configured but not connected.

    Args:
        url: from `parse_broker_url`; `url.tls` turns on TLS.
        client_id: stable id (e.g. `l2d-car1`): with `clean_session=False` the broker keeps
            this id's subscriptions and queues its QoS 1 messages while it is offline.
        username, password: broker credentials, from config (never from a URL).
        tls_ca: CA bundle (PEM) to verify the broker's certificate; None uses the system CAs.
        clean_session: False (default) for a persistent session.

    Protocol MQTT 3.1.1 (amqtt speaks nothing newer), callback API VERSION2, reconnect backoff
    0.5 s doubling to 10 s. Set callbacks, subscribe inside `on_connect` (a persistent session
    may be lost, e.g. a broker restart without persistence), then `connect_async(url.host,
    url.port, keepalive)` and `loop_start()`; the loop thread reconnects by itself.
    """
    if not isinstance(url, BrokerURL):
        raise TypeError(f"url must be a BrokerURL (use parse_broker_url), got {type(url)}")
    if not client_id and not clean_session:
        raise ValueError("a persistent session (clean_session=False) needs a non-empty client_id")
    if password is not None and username is None:
        raise ValueError("a password was given without a username")
    client = mqtt.Client(
        callback_api_version=mqtt.CallbackAPIVersion.VERSION2,
        client_id=client_id,
        clean_session=clean_session,
        protocol=mqtt.MQTTv311,
    )
    # paho annotates the delays int; it only doubles, caps and adds them to a time: floats work
    client.reconnect_delay_set(min_delay=RECONNECT_MIN_DELAY_S,  # type: ignore[arg-type]
                               max_delay=RECONNECT_MAX_DELAY_S)  # type: ignore[arg-type]
    if url.tls:
        client.tls_set(ca_certs=tls_ca)
    if username is not None:
        client.username_pw_set(username, password)
    return client


def login_refusal(reason_code: mqtt.ReasonCode) -> str | None:
    """Why the broker refused these credentials ("not authorized", "bad user name or
    password"), or None: accepted, or refused for a reason a retry may get past. paho 2 maps
    MQTT 3.1.1 CONNACK codes to MQTT 5 reason codes: compare names, not numbers."""
    name = str(reason_code)
    return name.lower() if name in LOGIN_REFUSALS else None


def read_password_file(path: str | Path, setting: str) -> str:
    """The password: the first line of ``path``. A missing, unreadable or empty file is a
    ValueError that names ``setting`` and the file, never what is in it."""
    where = f"{setting} {path}"
    try:
        lines = Path(path).expanduser().read_text().splitlines()
    except OSError as e:
        raise ValueError(f"{where}: cannot read it ({e.strerror or type(e).__name__})") from None
    except UnicodeDecodeError:
        raise ValueError(f"{where}: not a text file") from None
    if not lines or not lines[0].strip():
        raise ValueError(f"{where}: its first line is empty; it must be the broker password")
    return lines[0]
