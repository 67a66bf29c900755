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
    """The in-process amqtt broker (donkey_l2d.embedded_broker.EmbeddedBroker), anonymous access."""
    from donkey_l2d.embedded_broker import EmbeddedBroker

    with EmbeddedBroker() as broker:
        yield broker


@pytest.fixture
def embedded_broker_auth():
    """The in-process amqtt broker accepting only car1/pw-car1 and trainer/pw-trainer."""
    from donkey_l2d.embedded_broker import EmbeddedBroker

    with EmbeddedBroker(users=MQTT_USERS) as broker:
        yield broker


# -- fake hardware (tests/fakehw): vendor libraries faked, donkeycar's parts real -----------------
FAKEHW = os.path.join(os.path.dirname(__file__), "fakehw")
_FAKED = ("picamera2", "libcamera", "pyrealsense2", "Adafruit_PureIO", "fakehw_state")


@pytest.fixture
def fake_hw(tmp_path, monkeypatch):
    """The fake camera, I2C bus and T265 first on sys.path (and on PYTHONPATH for car
    subprocesses); yields the shared state module, its event log in ``tmp_path``."""
    import sys

    monkeypatch.syspath_prepend(FAKEHW)
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join(
        [FAKEHW, *filter(None, [os.environ.get("PYTHONPATH")])]))
    monkeypatch.setenv("FAKEHW_LOG", str(tmp_path / "fakehw.jsonl"))
    for name in list(sys.modules):
        if name.split(".")[0] in _FAKED:
            monkeypatch.delitem(sys.modules, name)
    import fakehw_state

    yield fakehw_state
    for name in list(sys.modules):
        if name.split(".")[0] in _FAKED:
            del sys.modules[name]


@pytest.fixture
def joystick_device(tmp_path, monkeypatch):
    """A PS4 pad's js0 device file (tests/fakejs.py) with button 0 (cross) down queued in it;
    write other events to it before the joystick opens."""
    from fakejs import JS_BUTTON, fake_ps4, js_event

    dev = tmp_path / "js0"
    dev.write_bytes(js_event(1, JS_BUTTON, 0))
    return fake_ps4(dev, monkeypatch)
