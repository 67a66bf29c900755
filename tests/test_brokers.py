"""Real brokers (mosquitto, the embedded amqtt of donkey_l2d.embedded_broker) and real paho clients.

Every wait has a timeout; each test gets fresh brokers on free loopback ports.
"""

import secrets
import shutil
import socket
import subprocess
import threading
import time

import pytest
from brokers import Mosquitto, Peer, connack, find_binary, free_port, mosquitto_with_config

from donkey_l2d.broker_config import write_broker_config
from donkey_l2d.embedded_broker import EmbeddedBroker
from donkey_l2d.mqtt_client import (
    CREDENTIALS_ERROR,
    BrokerURL,
    make_client,
    parse_broker_url,
)
from donkey_l2d.protocol.messages import Ack
from donkey_l2d.protocol.topics import (
    EPISODES_WILDCARD,
    STATUS_WILDCARD,
    WEIGHTS_WILDCARD,
    ack_topic,
    episodes_topic,
    status_topic,
    weights_topic,
)

WEIGHTS = "l2d/car1/weights"
OBS = "l2d/car1/obs"
STATUS = "l2d/car1/status"  #: a topic car1 may publish to under the embedded broker's ACL
USERS = {"car1": "pw-car1", "trainer": "pw-trainer"}


@pytest.fixture(params=["mosquitto", "embedded_broker"])
def broker(request):
    """Each test using it runs once per broker."""
    return request.getfixturevalue(request.param)


@pytest.fixture(params=["mosquitto_auth", "embedded_broker_auth"])
def auth_broker(request):
    return request.getfixturevalue(request.param)


@pytest.fixture
def peers():
    """`peers(url, client_id, ...)` -> a started Peer; all are stopped at teardown."""
    made: list[Peer] = []

    def make(*args, start: bool = True, **kwargs) -> Peer:
        peer = Peer(*args, **kwargs)
        made.append(peer)
        return peer.start() if start else peer

    yield make
    for peer in made:
        peer.stop()


# -- URLs ---------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "url, expected",
    [
        ("mqtt://localhost:1883", BrokerURL("localhost", 1883, tls=False)),
        ("mqtt://192.168.1.20", BrokerURL("192.168.1.20", 1883)),
        ("mqtt://trainer.lan:11883/", BrokerURL("trainer.lan", 11883)),
        ("MQTT://Trainer.LAN:1884", BrokerURL("trainer.lan", 1884)),
        ("mqtts://trainer.lan", BrokerURL("trainer.lan", 8883, tls=True)),
        ("mqtts://trainer.lan:9883", BrokerURL("trainer.lan", 9883, tls=True)),
        ("mqtt://[::1]:1883", BrokerURL("::1", 1883)),
        ("  mqtt://127.0.0.1:1  ", BrokerURL("127.0.0.1", 1)),
    ],
)
def test_parse_broker_url(url, expected):
    parsed = parse_broker_url(url)
    assert parsed == expected
    assert parse_broker_url(str(parsed)) == parsed


@pytest.mark.parametrize(
    "url, match",
    [
        ("http://host:1883", "scheme"),
        ("ws://host:1883", "scheme"),
        ("host:1883", "scheme"),
        ("localhost", "scheme"),
        ("", "scheme"),
        ("mqtt://", "no host"),
        ("mqtt://:1883", "no host"),
        ("mqtt://host:0", "port"),
        ("mqtt://host:65536", "port"),
        ("mqtt://host:-1", "port"),
        ("mqtt://host:abc", "port"),
        ("mqtt://host:", "port"),
        ("mqtt://host:1883/l2d/car1", "path"),
        ("mqtt://host:1883?x=1", "path"),
    ],
)
def test_parse_broker_url_rejects(url, match):
    with pytest.raises(ValueError, match=match):
        parse_broker_url(url)


@pytest.mark.parametrize(
    "url",
    [
        "mqtt://car1:s3cret@host:1883",
        "mqtt://car1@host",
        "mqtts://:s3cret@host",
        "http://car1:s3cret@host",
        "car1:s3cret@host:1883",
    ],
)
def test_parse_broker_url_rejects_credentials(url):
    with pytest.raises(ValueError) as err:
        parse_broker_url(url)
    assert CREDENTIALS_ERROR in str(err.value)
    assert "s3cret" not in str(err.value), "the error must not repeat the password"


def test_make_client_checks_arguments():
    url = parse_broker_url("mqtt://127.0.0.1")
    with pytest.raises(TypeError, match="parse_broker_url"):
        make_client("mqtt://127.0.0.1", "car1")
    with pytest.raises(ValueError, match="client_id"):
        make_client(url, "")
    with pytest.raises(ValueError, match="without a username"):
        make_client(url, "car1", password="pw")
    make_client(url, "", clean_session=True)  # a throwaway client may let the broker pick an id


# -- QoS 1, retained, persistent sessions: both brokers ------------------------------------------
def test_pubsub_qos1(broker, peers):
    sub = peers(broker.url, "trainer", [OBS])
    pub = peers(broker.url, "car1")
    for i in range(5):
        pub.publish(OBS, f"obs{i}".encode(), qos=1)
    got = sub.get_n(5)
    assert [m.payload for m in got] == [f"obs{i}".encode() for i in range(5)]
    assert all(m.qos == 1 and not m.retain for m in got), got
    sub.assert_quiet()


def test_retained_reaches_late_subscriber(broker, peers):
    pub = peers(broker.url, "trainer")
    pub.publish(WEIGHTS, b"weights-v1", qos=1, retain=True)
    pub.publish(WEIGHTS, b"weights-v2", qos=1, retain=True)  # replaces v1
    late = peers(broker.url, "car1", [WEIGHTS])
    msg = late.get()
    assert (msg.payload, msg.retain, msg.qos) == (b"weights-v2", True, 1)
    late.assert_quiet()


def test_persistent_session_gets_messages_sent_while_offline(broker, peers):
    car = peers(broker.url, "car1", [WEIGHTS])
    assert not car.connects[0].session_present
    car.stop()  # clean DISCONNECT; the broker keeps the session (clean_session=False)
    trainer = peers(broker.url, "trainer")
    for i in range(3):
        trainer.publish(WEIGHTS, f"w{i}".encode(), qos=1)
    back = peers(broker.url, "car1", [WEIGHTS])
    assert back.connects[0].session_present
    got = back.get_n(3)
    assert [m.payload for m in got] == [b"w0", b"w1", b"w2"]
    assert all(m.qos == 1 for m in got), got
    back.assert_quiet()


def test_clean_session_gets_nothing_sent_while_offline(broker, peers):
    car = peers(broker.url, "car1", [WEIGHTS], clean_session=True)
    car.stop()
    peers(broker.url, "trainer").publish(WEIGHTS, b"lost", qos=1)
    back = peers(broker.url, "car1", [WEIGHTS], clean_session=True)
    assert not back.connects[0].session_present
    back.assert_quiet()


# -- auth: both brokers ---------------------------------------------------------------------------
def test_auth(auth_broker, peers):
    url = auth_broker.url
    assert connack(url, "anon").is_failure, "anonymous must be refused"
    assert connack(url, "c1", "car1", "wrong").is_failure, "wrong password must be refused"
    assert connack(url, "c2", "ghost", "pw-car1").is_failure, "unknown user must be refused"
    assert connack(url, "c3", "car1", None).is_failure, "missing password must be refused"
    assert not connack(url, "c4", "car1", "pw-car1").is_failure
    sub = peers(url, "trainer", [STATUS], username="trainer", password="pw-trainer")
    pub = peers(url, "car1", username="car1", password="pw-car1")
    pub.publish(STATUS, b"hello")
    assert sub.get().payload == b"hello"


# -- ACLs: mosquitto on the files of `donkey-l2d broker-config`, the embedded broker with users --
class AclBroker:
    def __init__(self, url: str, passwords: dict[str, str]) -> None:
        self.url = url
        self.passwords = passwords

    def peer(self, peers, user: str, subscriptions=(), client_id: str | None = None) -> Peer:
        return peers(self.url, client_id or f"l2d-{user}", list(subscriptions), username=user,
                     password=self.passwords[user])


@pytest.fixture(params=["mosquitto", "embedded"])
def acl_broker(request, tmp_path):
    """car1, car2 and trainer, each with the ACL of `donkey-l2d broker-config`."""
    if request.param == "embedded":
        users = {u: secrets.token_urlsafe(8) for u in ("car1", "car2", "trainer")}
        with EmbeddedBroker(users=users, trainer_user="trainer") as broker:
            yield AclBroker(broker.url, users)
        return
    if find_binary("mosquitto") is None:
        pytest.skip("mosquitto binary not found: apt-get install -y mosquitto")
    port = free_port()
    files = write_broker_config(tmp_path / "broker", ["car1", "car2"], port=port,
                                bind="127.0.0.1")
    passwords = {user: path.read_text().splitlines()[0] for user, path in files.items()}
    with mosquitto_with_config(tmp_path / "broker" / "mosquitto.conf", "127.0.0.1", port):
        yield AclBroker(f"mqtt://127.0.0.1:{port}", passwords)


def _subscribe(peer: Peer, topics: list[str], timeout: float = 5.0) -> list:
    """Subscribe a started peer to more topics; the SUBACK's reason codes."""
    answers: list = []
    done = threading.Event()
    peer.client.on_subscribe = lambda c, u, mid, codes, props: (answers.extend(codes),
                                                                done.set())
    peer.client.subscribe([(topic, 1) for topic in topics])
    assert done.wait(timeout), f"{peer.client_id}: no SUBACK within {timeout} s"
    return answers


def test_acl_logins_and_each_cars_own_topics(acl_broker, peers):
    url, pw = acl_broker.url, acl_broker.passwords
    assert not connack(url, "ok", "car1", pw["car1"]).is_failure
    assert str(connack(url, "anon")) == "Not authorized"
    assert connack(url, "wrong", "car1", pw["car2"]).is_failure
    car1 = acl_broker.peer(peers, "car1", [weights_topic("car1"),
                                           ack_topic("car1")])
    car2 = acl_broker.peer(peers, "car2", [weights_topic("car2")])
    trainer = acl_broker.peer(peers, "trainer", [EPISODES_WILDCARD,
                                                 STATUS_WILDCARD])
    trainer.publish(weights_topic("car1"), b"w-car1", retain=True)
    trainer.publish(ack_topic("car1"), b"ack-car1")
    trainer.publish(weights_topic("car2"), b"w-car2", retain=True)
    assert {(m.topic, m.payload) for m in car1.get_n(2)} == {
        (weights_topic("car1"), b"w-car1"), (ack_topic("car1"), b"ack-car1")}
    assert car2.get().payload == b"w-car2"
    car1.publish(episodes_topic("car1"), b"episode-car1")
    car1.publish(status_topic("car1"), b"online", retain=True)
    assert {(m.topic, m.payload) for m in trainer.get_n(2)} == {
        (episodes_topic("car1"), b"episode-car1"),
        (status_topic("car1"), b"online")}
    car1.assert_quiet()
    car2.assert_quiet()


def test_acl_car2_cannot_write_car1s_weights_acks_or_episodes(acl_broker, peers):
    car1 = acl_broker.peer(peers, "car1", [weights_topic("car1"),
                                           ack_topic("car1")])
    trainer = acl_broker.peer(peers, "trainer", [EPISODES_WILDCARD])
    car2 = acl_broker.peer(peers, "car2")
    stored = Ack(episode_id="0" * 32, status="stored").encode()
    for topic, payload in [(weights_topic("car1"), b"forged weights"),
                           (ack_topic("car1"), stored),
                           (episodes_topic("car1"), b"forged episode")]:
        car2.publish(topic, payload)  # acknowledged, and dropped by the broker
    car2.publish(episodes_topic("car2"), b"own episode")
    got = trainer.get()  # in order after the forged one: had that passed, it would come first
    assert (got.topic, got.payload) == (episodes_topic("car2"), b"own episode")
    trainer.assert_quiet()
    car1.assert_quiet(wait=0.5)


def test_acl_car2_cannot_read_car1s_weights(acl_broker, peers):
    car1 = acl_broker.peer(peers, "car1", [weights_topic("car1")])
    trainer = acl_broker.peer(peers, "trainer")
    trainer.publish(weights_topic("car1"), b"w1", retain=True)
    assert car1.get().payload == b"w1"
    car2 = acl_broker.peer(peers, "car2")  # amqtt alone would hand it car1's retained weights
    _subscribe(car2, [weights_topic("car1"), WEIGHTS_WILDCARD, "#"])
    trainer.publish(weights_topic("car1"), b"w2", retain=True)
    assert car1.get().payload == b"w2"
    time.sleep(0.3)
    assert car2.messages.empty() and car2.unexpected.empty(), list(car2.unexpected.queue)


# -- mosquitto restarts --------------------------------------------------------------------------
def test_mosquitto_restart_keeps_sessions_queued_and_retained(mosquitto, peers):
    car = peers(mosquitto.url, "car1", [OBS])
    car.stop()
    trainer = peers(mosquitto.url, "trainer")
    trainer.publish(WEIGHTS, b"weights-v7", retain=True)
    for i in range(3):
        trainer.publish(OBS, f"q{i}".encode())
    trainer.stop()

    mosquitto.restart()  # SIGTERM: mosquitto writes its persistence db

    back = peers(mosquitto.url, "car1", [OBS])
    assert back.connects[0].session_present, mosquitto.log_text()
    assert [m.payload for m in back.get_n(3)] == [b"q0", b"q1", b"q2"]
    late = peers(mosquitto.url, "late", [WEIGHTS])
    assert late.get().payload == b"weights-v7"


@pytest.mark.parametrize("clean_session", [False, True], ids=["persistent", "clean"])
def test_client_resubscribes_after_mosquitto_kill(mosquitto, peers, clean_session):
    """kill -9 + restart: the loop thread reconnects by itself and on_connect re-subscribes
    (with clean_session=True only the re-subscribe brings the subscription back)."""
    car = peers(mosquitto.url, "car1", [WEIGHTS], clean_session=clean_session)
    trainer = peers(mosquitto.url, "trainer")
    trainer.publish(WEIGHTS, b"before")
    assert car.get().payload == b"before"

    mosquitto.kill()
    mosquitto.start()

    car.wait_ready(timeout=10, connects=2)
    trainer.wait_ready(timeout=10, connects=2)
    # nothing was saved before the kill: the broker forgot the session, on_connect restored it
    assert not car.connects[1].session_present, mosquitto.log_text()
    trainer.publish(WEIGHTS, b"after")
    assert car.get().payload == b"after"
    car.assert_quiet()


# -- the embedded broker ------------------------------------------------------------------------
def test_embedded_broker_lifecycle():
    broker = EmbeddedBroker()
    with pytest.raises(RuntimeError, match="after start"):
        broker.url  # noqa: B018
    with broker:
        assert broker.running and broker.port > 0
        assert broker.url == f"mqtt://127.0.0.1:{broker.port}"
        assert broker.start() is broker  # already running: no-op
        # an MQTT CONNECT, not a bare TCP probe: amqtt leaks connections that send nothing
        assert not connack(broker.url, "probe", timeout=2).is_failure
        with pytest.raises(RuntimeError, match="failed to start"):
            EmbeddedBroker(port=broker.port).start(timeout=5)  # port taken
    assert not broker.running
    broker.stop()  # idempotent
    assert not any(t.name == "l2d-mqtt-broker" for t in threading.enumerate())
    with pytest.raises(ConnectionRefusedError):
        socket.create_connection(("127.0.0.1", broker.port), timeout=2).close()


def test_embedded_broker_removes_password_file():
    broker = EmbeddedBroker(users={"car1": "pw-car1"}).start()
    pwfile = broker._tmpdir / "passwd"
    assert pwfile.read_text().startswith("car1:$argon2")
    assert "pw-car1" not in pwfile.read_text()
    broker.stop()
    assert not pwfile.parent.exists()
    with pytest.raises(ValueError, match="password"):
        EmbeddedBroker(users={"car1": ""})
    with pytest.raises(ValueError, match="user name"):
        EmbeddedBroker(users={"car:1": "pw"})
    with pytest.raises(ValueError, match="non-empty"):
        EmbeddedBroker(users={})


def test_client_resubscribes_after_embedded_broker_restart(peers):
    """amqtt keeps nothing across a restart: only on_connect's re-subscribe restores delivery."""
    first = EmbeddedBroker().start()
    try:
        car = peers(first.url, "car1", [WEIGHTS])
        trainer = peers(first.url, "trainer")
    finally:
        first.stop()
    with EmbeddedBroker(port=first.port):
        car.wait_ready(timeout=10, connects=2)
        trainer.wait_ready(timeout=10, connects=2)
        assert not car.connects[1].session_present
        trainer.publish(WEIGHTS, b"after")
        assert car.get().payload == b"after"
        car.stop()
        trainer.stop()


def test_amqtt_quirks(embedded_broker, peers):
    """What the EmbeddedBroker docstring says amqtt 0.12 does differently from mosquitto.
    If this fails after an amqtt upgrade, update that docstring."""
    url = embedded_broker.url
    watcher = peers(url, "watcher", [WEIGHTS])
    trainer = peers(url, "trainer")
    trainer.publish(WEIGHTS, b"v1", retain=True)
    assert watcher.get().payload == b"v1"
    # 1. a client that subscribed to nothing is sent the retained message on CONNECT
    bystander = peers(url, "bystander", [])
    stray = bystander.unexpected.get(timeout=5)
    assert (stray.topic, stray.payload, stray.retain) == (WEIGHTS, b"v1", True)
    # 2. messages queued for an offline session come with the retain flag set
    watcher.stop()
    trainer.publish(WEIGHTS, b"queued")
    back = peers(url, "watcher", [WEIGHTS])
    queued = [m for m in back.get_n(2) if m.payload == b"queued"]
    assert queued and queued[0].retain, "amqtt now clears the retain flag on queued messages"


# -- TLS (mosquitto) -----------------------------------------------------------------------------
def test_tls_with_mosquitto(tmp_path, peers):
    openssl = shutil.which("openssl")
    if openssl is None:
        pytest.skip("openssl not found: needed to make a test certificate")
    cert, key = tmp_path / "cert.pem", tmp_path / "key.pem"
    subprocess.run(
        [openssl, "req", "-x509", "-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1",
         "-nodes", "-keyout", str(key), "-out", str(cert), "-days", "1",
         "-subj", "/CN=127.0.0.1", "-addext", "subjectAltName=IP:127.0.0.1"],
        check=True, capture_output=True, timeout=30,
    )
    try:
        broker = Mosquitto(workdir=tmp_path / "mosquitto", certfile=cert, keyfile=key)
    except FileNotFoundError as exc:
        pytest.skip(str(exc))
    with broker:
        assert broker.url.startswith("mqtts://")
        sub = peers(broker.url, "trainer", [OBS], tls_ca=str(cert))
        pub = peers(broker.url, "car1", tls_ca=str(cert))
        pub.publish(OBS, b"over tls")
        assert sub.get().payload == b"over tls"
        sub.stop()
        pub.stop()
