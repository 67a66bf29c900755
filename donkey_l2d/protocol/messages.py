"""The small JSON messages of the link: an :class:`Ack` per episode message and the retained
:class:`Status` of each side, checked as strictly as a frame header."""

from __future__ import annotations

from dataclasses import Field, asdict, dataclass
from typing import Any, ClassVar, Protocol, Self

from ..episode_state import State
from .framing import (
    DEFAULT_LIMITS,
    HEX32,
    PROTOCOL_VERSION,
    Limits,
    ProtocolError,
    build,
    check_int,
    check_str,
    check_text,
    check_version_kind,
    json_dumps,
    json_loads,
    show,
)
from .topics import CAR_ID


class _DataclassMessage(Protocol):
    """What :meth:`_JsonMessage.encode` needs of ``self``: every message is a dataclass."""

    KIND: ClassVar[str]
    __dataclass_fields__: ClassVar[dict[str, Field[Any]]]


class _JsonMessage:
    """``encode()`` / ``decode(data)`` for a frozen dataclass: one JSON object carrying
    ``protocol`` and ``kind`` besides the fields, checked as strictly as a frame header."""

    KIND: ClassVar[str]

    def encode(self: _DataclassMessage) -> bytes:
        return json_dumps({"protocol": PROTOCOL_VERSION, "kind": self.KIND, **asdict(self)})

    @classmethod
    def decode(cls, data: bytes, limits: Limits = DEFAULT_LIMITS) -> Self:
        if not isinstance(data, bytes | bytearray | memoryview):
            raise ProtocolError(f"message must be bytes, got {type(data).__name__}")
        if len(data) == 0:
            raise ProtocolError("empty message")
        if len(data) > limits.max_json_bytes:
            raise ProtocolError(f"message too large ({len(data)} > {limits.max_json_bytes} "
                                f"bytes)")
        obj = json_loads(data, f"{cls.KIND} message")
        if not isinstance(obj, dict):
            raise ProtocolError(f"{cls.KIND} message is not a JSON object")
        check_version_kind(obj, cls.KIND)
        return build(cls, {k: v for k, v in obj.items() if k not in ("protocol", "kind")})


ACK_STATUSES = ("stored", "duplicate", "rejected")
_MAX_TEXT = 500


@dataclass(frozen=True)
class Ack(_JsonMessage):
    """Trainer -> car, one per episode message. ``episode_id`` may be "" only for "rejected"
    (a message too broken to name its episode)."""

    KIND: ClassVar[str] = "ack"
    episode_id: str
    status: str  #: one of ACK_STATUSES
    reason: str = ""  #: why it was rejected (a ProtocolError's reason)

    def __post_init__(self) -> None:
        if not (self.episode_id == "" and self.status == "rejected"):
            check_str("episode_id", self.episode_id, HEX32)
        if not isinstance(self.status, str) or self.status not in ACK_STATUSES:
            raise ProtocolError(f"field 'status' must be one of {ACK_STATUSES}, got "
                                f"{show(self.status)}")
        check_text("reason", self.reason, _MAX_TEXT)


STATUS_ROLES = ("car", "trainer")
#: connection states, the car's episode states and the trainer's
STATUS_STATES = frozenset({"online", "offline", "error", *(s.value for s in State),
                           "idle", "training"})


@dataclass(frozen=True)
class Status(_JsonMessage):
    """Who is on the link and what it is doing (retained on ``status_topic``)."""

    KIND: ClassVar[str] = "status"
    role: str  #: one of STATUS_ROLES
    state: str  #: one of STATUS_STATES
    car_id: str
    policy_version: int | None = None  #: the policy the car drives / the trainer last sent
    detail: str = ""

    def __post_init__(self) -> None:
        if not isinstance(self.role, str) or self.role not in STATUS_ROLES:
            raise ProtocolError(f"field 'role' must be one of {STATUS_ROLES}, got "
                                f"{show(self.role)}")
        if not isinstance(self.state, str) or self.state not in STATUS_STATES:
            raise ProtocolError(f"field 'state': unknown state {show(self.state)}")
        check_str("car_id", self.car_id, CAR_ID)
        if self.policy_version is not None:
            check_int("policy_version", self.policy_version, 0)
        check_text("detail", self.detail, _MAX_TEXT)
