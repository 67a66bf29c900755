"""Where each message goes: the MQTT topics of one car, the wildcards a trainer serving every
car subscribes to, and the car id check (a car id names a topic level and a folder).

Topics (publish with ``QOS``; ``<car>`` is a car id, see :func:`check_car_id`)::

    l2d/<car>/episodes       car -> trainer   episode frame (b"L2DE")
    l2d/<car>/episodes/ack   trainer -> car   Ack JSON
    l2d/<car>/weights        trainer -> car   weights frame (b"L2DW"), retained
    l2d/<car>/status         both             Status JSON, retained; the car's last will
                                              is ``Status("car", "offline", car).encode()``
    l2d/<car>/trainer        trainer -> car   Status JSON "training", its detail the update
                                              burst's progress (not retained: news only)
"""

from __future__ import annotations

import re
from typing import Any

from .framing import ProtocolError, show

#: MQTT QoS for every topic: at-least-once (the original used QoS 0 and lost uploads);
#: duplicates are expected and handled (Ack status "duplicate")
QOS = 1

#: car ids and agent names also name folders and topic levels: no ".", "..", "/", "+", "#"
CAR_ID = re.compile(r"[A-Za-z0-9][A-Za-z0-9_.-]{0,63}")
#: ``CAR_ID`` in words, for the errors that refuse a name
CAR_ID_RULE = "1-64 of A-Z a-z 0-9 _ . - starting with a letter or digit"
AGENT = CAR_ID

TOPIC_ROOT = "l2d"
#: topic levels under ``l2d/<car id>/`` that a car publishes to and subscribes to (what a
#: broker's ACL lets a car do: broker_config.py)
CAR_WRITES = ("episodes", "status")
CAR_READS = ("episodes/ack", "weights", "trainer")
_SUFFIXES = (*CAR_WRITES, *CAR_READS)
EPISODES_WILDCARD = f"{TOPIC_ROOT}/+/episodes"  #: a trainer serving all cars subscribes here
WEIGHTS_WILDCARD = f"{TOPIC_ROOT}/+/weights"
STATUS_WILDCARD = f"{TOPIC_ROOT}/+/status"


def check_car_id(car_id: Any) -> str:
    """Return ``car_id`` if it is 1-64 of ``[A-Za-z0-9_.-]`` starting with a letter or digit
    (so no ``/``, ``+``, ``#``, ``..``)."""
    if not isinstance(car_id, str) or not CAR_ID.fullmatch(car_id):
        raise ProtocolError(f"invalid car id {show(car_id)}: use {CAR_ID_RULE}")
    return car_id


def episodes_topic(car_id: str) -> str:
    return f"{TOPIC_ROOT}/{check_car_id(car_id)}/episodes"


def ack_topic(car_id: str) -> str:
    return f"{TOPIC_ROOT}/{check_car_id(car_id)}/episodes/ack"


def weights_topic(car_id: str) -> str:
    """Published retained, so a car that connects gets the latest policy at once."""
    return f"{TOPIC_ROOT}/{check_car_id(car_id)}/weights"


def trainer_topic(car_id: str) -> str:
    """What the trainer is doing for this car (QoS 0, not retained: stale progress misleads)."""
    return f"{TOPIC_ROOT}/{check_car_id(car_id)}/trainer"


def status_topic(car_id: str) -> str:
    """Retained; the car's last will here is its "offline" Status."""
    return f"{TOPIC_ROOT}/{check_car_id(car_id)}/status"


def car_id_from_topic(topic: str) -> str:
    """The car id of any topic above (``l2d/car7/episodes`` -> ``car7``)."""
    parts = topic.split("/") if isinstance(topic, str) else []
    if len(parts) < 3 or parts[0] != TOPIC_ROOT or "/".join(parts[2:]) not in _SUFFIXES:
        raise ProtocolError(f"not an l2d topic: {show(topic)}")
    return check_car_id(parts[1])
