"""Weights messages (trainer -> car): a policy's named tensors as a safetensors payload behind
a header that names the agent, the policy version and the tensor spec, so a car can refuse
weights it cannot load before it parses them. Never unpickled."""

from __future__ import annotations

import hashlib
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..tensor_spec import TensorSpec, compare_spec, normalize_spec, spec_of, wire_array
from .framing import (
    DEFAULT_LIMITS,
    HEX64,
    PROTOCOL_VERSION,
    TOKEN,
    WEIGHTS_KIND,
    WEIGHTS_MAGIC,
    Limits,
    ProtocolError,
    check_int,
    check_str,
    check_version_kind,
    frame,
    read_frame,
    show,
)
from .topics import AGENT


@dataclass(frozen=True)
class WeightsHeader:
    """What a weights message says about itself (checked against its safetensors payload)."""

    agent: str
    policy_version: int
    config_hash: str  #: the learner's config: a car can refuse weights of another architecture
    tensors: TensorSpec
    sha256: str
    payload_bytes: int
    #: the trainer run (a random token per trainer data dir): versions count within a run, and
    #: a car takes a new run's weights whatever their version. Optional on the wire: weights
    #: from before run ids (a kept ``models/*.l2dw``) read as run "", same protocol version
    run_id: str = ""
    protocol: int = PROTOCOL_VERSION
    kind: str = WEIGHTS_KIND

    def __post_init__(self) -> None:
        check_version_kind({"protocol": self.protocol, "kind": self.kind}, WEIGHTS_KIND)
        check_str("agent", self.agent, AGENT)
        check_int("policy_version", self.policy_version, 0)
        check_str("config_hash", self.config_hash, TOKEN)
        object.__setattr__(self, "tensors", normalize_spec(self.tensors))
        check_str("sha256", self.sha256, HEX64)
        check_int("payload_bytes", self.payload_bytes, 0)
        if self.run_id != "":
            check_str("run_id", self.run_id, TOKEN)


def _check_finite(arrays: Mapping[str, np.ndarray]) -> None:
    for name in sorted(arrays):
        a = arrays[name]
        if a.dtype.kind == "f" and not np.isfinite(a).all():
            raise ProtocolError(f"tensor {show(name)} holds NaN or inf")


def pack_weights(tensors: Mapping[str, Any], agent: str, policy_version: int, config_hash: str,
                 limits: Limits = DEFAULT_LIMITS, run_id: str = "") -> bytes:
    """A weights message of named torch tensors / numpy arrays (a policy's state dict);
    ``run_id``: the trainer run they belong to ("" for weights of no run: trained offline)."""
    import safetensors.numpy

    arrays = {name: wire_array(name, t) for name, t in tensors.items()}
    spec = spec_of(arrays)  # checks the names
    _check_finite(arrays)
    payload = safetensors.numpy.save(arrays)
    header = WeightsHeader(agent=agent, policy_version=policy_version, config_hash=config_hash,
                           tensors=spec, sha256=hashlib.sha256(payload).hexdigest(),
                           payload_bytes=len(payload), run_id=run_id)
    msg = frame(WEIGHTS_MAGIC, header, payload, limits)
    if len(msg) > limits.max_weights_bytes:
        raise ProtocolError(f"message too large ({len(msg)} > {limits.max_weights_bytes} bytes)")
    return msg


def _read_header(msg: Any, limits: Limits) -> tuple[WeightsHeader, memoryview]:
    # weights from before run ids carry none (WeightsHeader.run_id)
    return read_frame(msg, WeightsHeader, WEIGHTS_MAGIC, limits.max_weights_bytes, limits,
                      defaults={"run_id": ""})


def read_weights_header(msg: bytes, limits: Limits = DEFAULT_LIMITS) -> WeightsHeader:
    """The checked header (version, spec) without hashing or parsing the payload."""
    return _read_header(msg, limits)[0]


def unpack_weights(msg: bytes, expected_agent: str | None = None,
                   expected_spec: Mapping | None = None,
                   limits: Limits = DEFAULT_LIMITS) -> tuple[WeightsHeader, dict[str, np.ndarray]]:
    """Verify a weights message; return its header and arrays (parsed by safetensors, never
    unpickled). ``expected_agent`` / ``expected_spec``: what the receiving policy needs."""
    import safetensors.numpy

    header, payload = _read_header(msg, limits)
    if hashlib.sha256(payload).hexdigest() != header.sha256:
        raise ProtocolError("sha256 mismatch: the payload is corrupt")
    if expected_agent is not None and header.agent != expected_agent:
        raise ProtocolError(f"weights of agent {header.agent!r}, expected {expected_agent!r}")
    if expected_spec is not None:
        compare_spec(header.tensors, normalize_spec(expected_spec), "expected")
    try:
        arrays = safetensors.numpy.load(bytes(payload))
    except Exception as e:  # safetensors raises its own SafetensorError (an Exception)
        raise ProtocolError(f"payload is not a valid safetensors file ({show(str(e), 50)})") \
            from None
    compare_spec(spec_of(arrays), header.tensors, "header")
    _check_finite(arrays)
    return header, arrays
