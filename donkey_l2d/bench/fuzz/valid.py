"""The valid messages the fuzzer mutates (its corpus), made once per process: a real tub
from the project's recorder, that tub packed as an episode, a weights message, acks and
statuses."""

from __future__ import annotations

import functools
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...hardware import IMAGE_H, IMAGE_W
from ...protocol.episode_archive import pack_episode, read_episode_header
from ...protocol.messages import Ack, Status
from ...protocol.weights import pack_weights
from ...tensor_spec import TensorSpec, spec_of

CAR_ID = "car1"
AGENT = "example"


@dataclass(frozen=True)
class Corpus:
    tub_name: str
    tub_files: dict[str, bytes]  #: path inside the tub -> content
    episode: bytes
    weights: bytes
    spec: TensorSpec
    acks: tuple[bytes, ...]
    statuses: tuple[bytes, ...]


def _record_tub(data_dir: Path, steps: int = 2) -> Path:
    """A real tub from the project's recorder (flat frames: the fuzzer wants small inputs)."""
    from ...parts.episode import EpisodeManager
    from ...parts.recorder import EpisodeRecorder

    manager = EpisodeManager(warmup_steps=0, auto_start=True, max_steps=steps)
    recorder = EpisodeRecorder(data_dir, metadata={"car_id": CAR_ID, "task": "steer",
                                                   "model": AGENT, "world": "sim 1"})
    rng = np.random.default_rng(0)
    for k in range(steps + 2):  # the start loop, the actions, the end
        state, _, step, reward, terminal, truncated, eid = manager.run(speed=0.5)
        image = np.full((IMAGE_H, IMAGE_W, 3), rng.integers(0, 255), np.uint8)  # ~700 B JPEGs
        recorder.run(state, step, reward, terminal, truncated, eid, image, 0.5, 0.1 * k, 0.0,
                     1.57, 0.2, 0.5, 0.19, 3)
    return recorder.finished[0]


@functools.cache
def corpus() -> Corpus:
    with tempfile.TemporaryDirectory(prefix="l2d-fuzz-corpus-") as tmp:
        tub = _record_tub(Path(tmp))
        files = {p.relative_to(tub).as_posix(): p.read_bytes()
                 for p in sorted(tub.rglob("*")) if p.is_file()}
        episode = pack_episode(tub, CAR_ID, AGENT, policy_version=3)
    arrays = {"W": np.linspace(-1, 1, 10, dtype=np.float32).reshape(2, 5),
              "steps": np.arange(3, dtype=np.int64), "mask": np.array([True, False])}
    weights = pack_weights(arrays, agent=AGENT, policy_version=1, config_hash="h1")
    eid = read_episode_header(episode).episode_id
    acks = (Ack(eid, "stored").encode(), Ack("", "rejected", "bad magic").encode())
    statuses = (Status("car", "online", CAR_ID).encode(),
                Status("trainer", "training", CAR_ID, 7, "busy").encode())
    return Corpus(tub.name, files, episode, weights, spec_of(arrays), acks, statuses)
