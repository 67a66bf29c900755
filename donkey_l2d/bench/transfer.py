"""``donkey-l2d bench transfer``: how long new weights take from the trainer to the car.

Round trip = the trainer packs and publishes a Dreamer-sized tensor set (about 5 MB) ->
the broker -> the car's link receives it, checks sha256, spec and finiteness, and holds it.
Runs against a private mosquitto on loopback when the binary is installed (the broker for real
use), else the embedded broker; ``--broker`` points it at any other.
"""

from __future__ import annotations

import shutil
import socket
import subprocess
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from ..embedded_broker import EmbeddedBroker
from ..mqtt_client import make_client, parse_broker_url
from ..parts.link import CarLink
from ..protocol.topics import QOS, weights_topic
from ..protocol.weights import pack_weights
from ..tensor_spec import spec_of

#: the car-side half of a paper-size Dreamer (L2D_FACTS): conv encoder 32-64-128-256 to 1024,
#: GRU 200 with hidden 300 and a 30-d state, actor 4 x 300: ~1.67 M float32 parameters,
#: ~6.7 MB, a little above the issue's "about 5 MB", so the target is met with margin
DREAMER_LIKE = {
    "enc.conv1.w": (32, 1, 4, 4), "enc.conv2.w": (64, 32, 4, 4), "enc.conv3.w": (128, 64, 4, 4),
    "enc.conv4.w": (256, 128, 4, 4), "rssm.gru.w_ih": (600, 230),
    "rssm.gru.w_hh": (600, 200), "rssm.prior.w": (300, 200), "rssm.post.w": (300, 1024),
    "rssm.stats.w": (60, 300), "actor.l1.w": (300, 230), "actor.l2.w": (300, 300),
    "actor.l3.w": (300, 300), "actor.l4.w": (300, 300), "actor.out.w": (4, 300),
}


def _wait_for_port(port: int, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            socket.create_connection(("127.0.0.1", port), timeout=0.5).close()
            return True
        except OSError:
            time.sleep(0.05)
    return False


class _LocalMosquitto:
    def __init__(self) -> None:
        self.dir = Path(tempfile.mkdtemp(prefix="l2d-bench-mosquitto-"))
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        conf = self.dir / "mosquitto.conf"
        conf.write_text(f"listener {self.port} 127.0.0.1\nallow_anonymous true\n"
                        "persistence false\nmessage_size_limit 0\n")
        exe = shutil.which("mosquitto")
        assert exe is not None  # bench_transfer starts one only where there is one
        self.proc = subprocess.Popen([exe, "-c", str(conf)],
                                     stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        if not _wait_for_port(self.port, 10.0):
            self.stop()
            raise RuntimeError("mosquitto did not start")
        self.url = f"mqtt://127.0.0.1:{self.port}"

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(timeout=10)
        shutil.rmtree(self.dir, ignore_errors=True)


def _tensors(rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {k: (0.05 * rng.standard_normal(shape)).astype(np.float32)
            for k, shape in DREAMER_LIKE.items()}


def bench_transfer(rounds: int = 30, broker: str | None = None) -> dict:
    rng = np.random.default_rng(0)
    tensors = _tensors(rng)
    spec = spec_of(tensors)
    server: _LocalMosquitto | EmbeddedBroker | None
    if broker:
        server, url, kind = None, broker, "given"
    elif shutil.which("mosquitto"):
        server = _LocalMosquitto()
        url, kind = server.url, "mosquitto"
    else:
        server = EmbeddedBroker().start()
        url, kind = server.url, "embedded (amqtt)"
    got = threading.Event()
    arrived: dict[int, float] = {}

    def on_weights(_: dict[str, np.ndarray], version: int, _run_id: str, _message: bytes) -> None:
        arrived[version] = time.perf_counter()
        got.set()

    with tempfile.TemporaryDirectory() as data:
        link = CarLink(url, "bench", data, agent="bench", spec=spec, on_weights=on_weights)
        trainer = make_client(parse_broker_url(url), "l2d-bench-trainer", clean_session=True)
        try:
            target = parse_broker_url(url)
            try:
                trainer.connect(target.host, target.port)
            except OSError as e:
                raise RuntimeError(f"cannot reach the broker {url}: {e}") from e
            trainer.loop_start()
            if not link.connected.wait(10):
                raise RuntimeError(f"the car side cannot reach {url}")
            times, pack = [], []
            for version in range(1, rounds + 1):
                got.clear()
                t0 = time.perf_counter()
                msg = pack_weights(tensors, agent="bench", policy_version=version,
                                   config_hash="bench")
                pack.append(time.perf_counter() - t0)
                trainer.publish(weights_topic("bench"), msg, qos=QOS, retain=True)
                if not got.wait(10):
                    raise RuntimeError(f"weights v{version} did not arrive within 10 s")
                times.append(arrived[version] - t0)
        finally:
            link.shutdown()
            trainer.loop_stop()
            trainer.disconnect()
            if server is not None:
                server.stop()
    ms = np.array(times) * 1000
    return {"bench": "transfer", "broker": kind, "rounds": rounds,
            "weights_mb": round(len(msg) / 1e6, 2), "tensors": len(tensors),
            "weights_roundtrip_ms_p50": round(float(np.median(ms)), 2),
            "weights_roundtrip_ms_p90": round(float(np.percentile(ms, 90)), 2),
            "weights_roundtrip_ms_max": round(float(ms.max()), 2),
            "pack_ms_p50": round(float(np.median(pack)) * 1000, 2)}
