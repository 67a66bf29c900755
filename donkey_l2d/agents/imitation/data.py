"""Demonstrations from donkeycar tubs: each camera frame and the control that was driven on it.

Two kinds of tub, told apart per record by its keys:

- **the l2d template's** (``parts/recorder.py``: an episode driven by a policy, such as the
  sim expert): ``pilot/angle`` is the steering the car drove and ``pilot/speed`` the speed
  set-point in m/s, turned back into the task's speed action by ``Task.speed_action`` (the
  inverse of what the car does with a policy's output). In these episodes the web controller
  and joystick only start and stop episodes. A disengagement's record (``l2d/terminal``) is
  dropped: its action is the one that took the car off the track.
- **a person's** (the l2d car's ``manage.py drive --manual``, or donkeycar's own templates'
  ``complete.py``: a person drives with the web controller or a joystick): ``user/angle`` and
  ``user/throttle``, where ``user/mode`` is "user"; records
  in "local_angle" or "local" mode were steered by an autopilot and are dropped. A person's
  throttle is motor effort in [-1, 1], not a speed; it is read as the fraction of the task's
  set-point range: 0 (and braking or reverse, which an L2D policy never does) is the slowest
  set-point, full throttle the fastest, linearly between (speed action = 2 t - 1). A joystick
  capped by JOYSTICK_MAX_THROTTLE records at most that cap, so the clone drives no faster
  than the person could.

For Task 1 (``steer``) the speed action is 0 whatever was recorded.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ... import channels as ch
from ...tasks import Task
from ...tubs import read_image, read_tub
from .network import check_image, crop


@dataclass
class Demonstrations:
    frames: np.ndarray  #: (N, 80, 160, 3) uint8, camera frames without their top rows
    steering: np.ndarray  #: (N,) float32 in [-1, 1]
    speed: np.ndarray  #: (N,) float32: the task's speed action in [-1, 1]
    tubs: list[str] = field(default_factory=list)
    sources: dict[str, int] = field(default_factory=dict)  #: "pilot" / "user" -> records
    skipped: dict[str, int] = field(default_factory=dict)  #: reason -> records dropped
    tub_tasks: dict[str, int] = field(default_factory=dict)  #: manifest "task" -> tubs
    #: manifest "model" -> tubs: the l2d car records the clone's own episodes in data/ too
    tub_models: dict[str, int] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.steering)


def record_label(record: dict, task: Task) -> tuple[str, tuple[float, float] | None]:
    """("pilot" | "user", (steering, speed action)) or (why it is dropped, None)."""
    if ch.CAM_IMAGE not in record:
        return "no camera image", None
    if ch.PILOT_SPEED in record and ch.PILOT_ANGLE in record:
        if record.get(ch.TERMINAL):
            return "disengagement", None
        return "pilot", (float(record[ch.PILOT_ANGLE]), task.speed_action(record[ch.PILOT_SPEED]))
    if ch.USER_ANGLE in record and ch.USER_THROTTLE in record:
        if record.get(ch.USER_MODE, ch.MODE_USER) != ch.MODE_USER:
            return "driven by an autopilot", None
        return "user", (float(record[ch.USER_ANGLE]),
                        person_speed_action(record[ch.USER_THROTTLE], task))
    return "neither pilot/angle + pilot/speed nor user/angle + user/throttle", None


def person_speed_action(throttle: float, task: Task) -> float:
    """A person's throttle in [-1, 1] -> the task's speed action (see the module doc)."""
    if not task.controls_speed:
        return 0.0
    return 2.0 * min(max(float(throttle), 0.0), 1.0) - 1.0


def load_demonstrations(tubs: Sequence[Path], task: Task, progress: bool = False
                        ) -> Demonstrations:
    """Every usable record of ``tubs``; a frame of the wrong shape is a ValueError naming it."""
    from tqdm import tqdm

    frames, labels = [], []
    sources: Counter[str] = Counter()
    skipped: Counter[str] = Counter()
    tasks: Counter[str] = Counter()
    models: Counter[str] = Counter()
    for tub in tqdm(tubs, desc="reading tubs", unit="tub", disable=not progress):
        records, meta = read_tub(tub)
        tasks[meta.get("task", "unknown")] += 1
        models[meta.get("model", "unknown")] += 1
        for record in records:
            source, label = record_label(record, task)
            if label is None:
                skipped[source] += 1
                continue
            image = read_image(tub, record)
            check_image(image, f"{tub}: image {record[ch.CAM_IMAGE]}")
            frames.append(crop(image[None])[0])
            labels.append(label)
            sources[source] += 1
    arr = np.asarray(labels, np.float32).reshape(-1, 2)
    return Demonstrations(np.stack(frames) if frames else np.zeros((0, 80, 160, 3), np.uint8),
                          np.clip(arr[:, 0], -1, 1), np.clip(arr[:, 1], -1, 1),
                          [str(t) for t in tubs], dict(sources), dict(skipped), dict(tasks),
                          dict(models))
