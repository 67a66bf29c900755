import os

# the sim and tests are single-threaded by design: no BLAS/OpenCV oversubscription on 2 cores
os.environ.setdefault("OMP_NUM_THREADS", "1")


# -- MQTT brokers (tests/brokers.py): each test gets its own, on a free loopback port ----------
import pytest

MQTT_USERS = {"car1": "pw-car1", "trainer": "pw-trainer"}


def _mosquitto(tmp_path, users=None):
    from brokers import Mosquitto, find_binary

    if find_binary("mosquitto") is None:
        pytest.skip("mosquitto binary not found: apt-get install -y mosquitto (.ci/run does it)")
    broker = Mosquitto(users=users, workdir=tmp_path / "mosquitto")
    broker.start()
    return broker


@pytest.fixture
def mosquitto(tmp_path):
    """A mosquitto broker, anonymous access, persistence in tmp_path (log: `.log_path`)."""
    broker = _mosquitto(tmp_path)
    yield broker
    broker.close()


@pytest.fixture
def mosquitto_auth(tmp_path):
    """A mosquitto broker accepting only car1/pw-car1 and trainer/pw-trainer."""
    broker = _mosquitto(tmp_path, users=MQTT_USERS)
    yield broker
    broker.close()


@pytest.fixture
def embedded_broker():
    """The in-process amqtt broker (donkey_l2d.brokers.EmbeddedBroker), anonymous access."""
    from donkey_l2d.brokers import EmbeddedBroker

    with EmbeddedBroker() as broker:
        yield broker


@pytest.fixture
def embedded_broker_auth():
    """The in-process amqtt broker accepting only car1/pw-car1 and trainer/pw-trainer."""
    from donkey_l2d.brokers import EmbeddedBroker

    with EmbeddedBroker(users=MQTT_USERS) as broker:
        yield broker
