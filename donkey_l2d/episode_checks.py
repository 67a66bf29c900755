"""What an episode tub must hold before a learner sees it: the trainer's content checks.

The wire protocol (``protocol/``) proves a message is a well-formed tub; it says nothing
about what the records hold. One NaN reward trained into the networks made every later
weights message unpublishable, a record naming ``/dev/stdin`` as its image hung the trainer's
only worker, and 20 records pointing at one 3000x3000 PNG took it from 338 MB to 1.4 GB. So
every tub is checked here, record by record, before anything is added to a replay: numbers
finite and within the task's ranges, steps consecutive, one episode's worth of records, and
frames that are the car's own camera frames, read only from the tub's ``images/`` folder.
"""

from __future__ import annotations

import math
import os
import re
import stat
from pathlib import Path
from typing import cast

from PIL import Image

from . import channels as ch
from .tasks import MAX_EPISODE_STEPS, Task

#: records in one tub: the warm-up is not recorded (parts/episode.py), so an episode of the
#: longest allowed length holds this many
MAX_RECORDS = MAX_EPISODE_STEPS
IMAGE_H, IMAGE_W, _ = ch.FRAME_SHAPE
#: bytes of one frame file: twice a raw 160x120x3 frame (pure noise at JPEG quality 100,
#: no chroma subsampling, takes 80 KB)
MAX_IMAGE_BYTES = 2 * IMAGE_W * IMAGE_H * 3
#: fastest measured speed a tub may hold, m/s: six times Task 3's full speed
MAX_SPEED = 10.0
#: slack for set-points computed in floating point (Task.speed_setpoint)
_TOLERANCE = 1e-6
#: a frame's file name: no folder, no "..", no hidden file
_FRAME_NAME = re.compile(r"[A-Za-z0-9_-][A-Za-z0-9_.-]{0,127}")


class BadEpisode(ValueError):
    """A tub a learner must not see; the message is one log line (it goes back in the ack)."""


def _show(value: object, n: int = 40) -> str:
    text = repr(value)
    return text if len(text) <= n else text[:n] + "..."


def reward_range(task: Task) -> tuple[float, float]:
    """The range of ``task.reward``: Task 1 pays +1 or -penalty; Task 3 pays speed / full speed
    (-penalty times that on leaving the track), bounded by the fastest speed a tub may hold."""
    top = MAX_SPEED / task.max_speed if task.controls_speed else 1.0
    return -task.off_track_penalty * top, top


def setpoint_range(task: Task) -> tuple[float, float]:
    """The set-points ``task.speed_setpoint`` can produce."""
    if task.controls_speed:
        return task.min_speed, task.max_speed
    return task.fixed_speed, task.fixed_speed


def check_episode(tub_dir: str | os.PathLike, records: list[dict], metadata: dict, task: Task,
                  agent: str | None = None) -> None:
    """Raise :class:`BadEpisode` with the first problem of a tub read by ``tubs.read_tub``.
    ``agent``: the agent the trainer trains; the manifest's ``model`` must name it."""
    if agent is not None and metadata.get("model") != agent:
        raise BadEpisode(f"the tub was recorded by model {_show(metadata.get('model'))}, this "
                         f"trainer trains {agent!r}")
    if not records:
        raise BadEpisode("the tub holds no records")
    if len(records) > MAX_RECORDS:
        raise BadEpisode(f"the tub holds {len(records)} records, more than an episode's "
                         f"{MAX_RECORDS} steps")
    for i, record in enumerate(records):
        _check_record(i, record, task, last=i == len(records) - 1)
        _check_step(i, record, records[0])
        _check_frame(tub_dir, record.get(ch.CAM_IMAGE))


def _check_record(i: int, record: dict, task: Task, last: bool) -> None:
    if not isinstance(record, dict):
        raise BadEpisode(f"record {i} is not a JSON object")
    for key in (ch.POSE_X, ch.POSE_Y, ch.YAW):
        _number(i, record, key)
    _number(i, record, ch.SPEED, -MAX_SPEED, MAX_SPEED)
    _number(i, record, ch.PILOT_ANGLE, -1.0, 1.0)
    _number(i, record, ch.PILOT_THROTTLE, -1.0, 1.0)
    _number(i, record, ch.PILOT_SPEED, *setpoint_range(task))
    _number(i, record, ch.REWARD, *reward_range(task))
    terminal, truncated = _flag(i, record, ch.TERMINAL), _flag(i, record, ch.TRUNCATED)
    if not last and (terminal or truncated):
        raise BadEpisode(f"record {i} ends the episode before its last record")
    if last and terminal == truncated:
        raise BadEpisode(f"the last record must be terminal or truncated, not "
                         f"{'both' if terminal else 'neither'}")


def _check_step(i: int, record: dict, first: dict) -> None:
    for key in (ch.EPISODE_STEP, ch.POLICY_VERSION):
        value = record.get(key)
        if type(value) is not int or value < 0:
            raise BadEpisode(f"record {i}: {key} is {_show(value)}, not an int >= 0")
    if record[ch.EPISODE_STEP] != first[ch.EPISODE_STEP] + i:
        raise BadEpisode(f"record {i} is step {record[ch.EPISODE_STEP]}, expected "
                         f"{first[ch.EPISODE_STEP] + i}: steps must be consecutive")


def _number(i: int, record: dict, key: str, lo: float = -math.inf, hi: float = math.inf) -> None:
    value = record.get(key)
    if type(value) not in (int, float):  # bool is an int subclass: refused
        raise BadEpisode(f"record {i}: {key} is {_show(value)}, not a number")
    value = cast(float, value)  # the exact type test above does not narrow
    if not math.isfinite(value):
        raise BadEpisode(f"record {i}: {key} is {value}, not a finite number")
    if not lo - _TOLERANCE <= value <= hi + _TOLERANCE:
        raise BadEpisode(f"record {i}: {key} = {value:.6g} is outside [{lo:g}, {hi:g}]")


def _flag(i: int, record: dict, key: str) -> bool:
    value = record.get(key)
    if type(value) is not bool:
        raise BadEpisode(f"record {i}: {key} is {_show(value)}, not true or false")
    return value


def frame_path(tub_dir: str | os.PathLike, name: object) -> Path:
    """The file of a record's frame, refused unless it is a plain name in ``images/`` of a
    regular file within :data:`MAX_IMAGE_BYTES`: never a path out of the tub, a FIFO that
    blocks the reader forever, a device or a symlink."""
    if not isinstance(name, str) or not _FRAME_NAME.fullmatch(name):
        raise BadEpisode(f"image {_show(name)} is not a plain file name in the tub's images/")
    path = Path(tub_dir) / "images" / name
    try:
        info = os.lstat(path)
    except OSError as e:
        raise BadEpisode(f"image {name}: {e.strerror}") from None
    if not stat.S_ISREG(info.st_mode):
        raise BadEpisode(f"image {name} is not a regular file")
    if info.st_size > MAX_IMAGE_BYTES:
        raise BadEpisode(f"image {name} has {info.st_size} bytes, more than a camera frame's "
                         f"{MAX_IMAGE_BYTES}")
    return path


def _check_frame(tub_dir: str | os.PathLike, name: object) -> None:
    """The frame's header, read without decoding a pixel, must say a JPEG of the car's camera
    size: decoding it later (``tubs.load_episode``) then costs one camera frame."""
    path = frame_path(tub_dir, name)
    try:
        with Image.open(path) as image:
            found = image.format, image.size
    except (OSError, Image.DecompressionBombError):  # PIL's UnidentifiedImageError: an OSError
        raise BadEpisode(f"image {name} is not an image file") from None
    if found != ("JPEG", (IMAGE_W, IMAGE_H)):
        raise BadEpisode(f"image {name} is a {found[0]} {found[1][0]}x{found[1][1]}, not a "
                         f"{IMAGE_W}x{IMAGE_H} camera JPEG")
