"""The one description of a set of named tensors: name -> (numpy dtype name, shape).

A learner publishes weights under a spec and the car's policy says which spec it can load;
the weights message carries the spec in its header. All three must agree exactly, so they
share this module: the strict checks here are the wire protocol's (a spec that passes them
is one a weights message may carry), and a spec that fails them is a ``ProtocolError``.
Numpy only: the car imports it without torch.
"""

from __future__ import annotations

import re
import sys
from collections.abc import Mapping
from typing import Any

import numpy as np

from .protocol.framing import ProtocolError, show

#: name -> (numpy dtype name, shape)
TensorSpec = dict[str, tuple[str, tuple[int, ...]]]
#: dtypes that numpy and safetensors share (bfloat16 is not one: convert it to float32)
DTYPES = frozenset({"bool", "uint8", "int8", "uint16", "int16", "uint32", "int32", "uint64",
                    "int64", "float16", "float32", "float64"})
TENSOR_NAME = re.compile(r"[A-Za-z0-9_.:/-]{1,256}")
MAX_NDIM = 8


def normalize_spec(spec: Any) -> TensorSpec:
    """A checked TensorSpec from a mapping of name -> (dtype, shape) (lists accepted, as JSON
    gives them), in name order."""
    if not isinstance(spec, Mapping) or not spec:
        raise ProtocolError("field 'tensors' must be a non-empty mapping")
    out = {}
    for name in sorted(spec):
        entry = spec[name]
        if not isinstance(name, str) or not TENSOR_NAME.fullmatch(name):
            raise ProtocolError(f"invalid tensor name {show(name)}")
        if not isinstance(entry, list | tuple) or len(entry) != 2:
            raise ProtocolError(f"tensor {show(name)}: spec must be [dtype, shape]")
        dtype, shape = entry
        if not isinstance(dtype, str) or dtype not in DTYPES:
            raise ProtocolError(f"tensor {show(name)}: unsupported dtype {show(dtype)}")
        if (not isinstance(shape, list | tuple) or len(shape) > MAX_NDIM
                or not all(type(n) is int and n >= 0 for n in shape)):
            raise ProtocolError(f"tensor {show(name)}: invalid shape {show(shape)}")
        out[name] = (dtype, tuple(shape))
    return out


def wire_array(name: str, value: Any) -> np.ndarray:
    """``value`` (a torch tensor or numpy array) as the native-order, C-contiguous numpy
    array a weights message stores; refuses dtypes the wire cannot carry."""
    torch = sys.modules.get("torch")  # never imported here: a torch tensor implies torch
    if torch is not None and isinstance(value, torch.Tensor):
        if value.dtype == torch.bfloat16:
            raise ProtocolError(f"tensor {show(name)}: bfloat16 has no numpy dtype; send float32")
        value = value.detach().cpu().numpy()
    if not isinstance(value, np.ndarray):
        raise ProtocolError(f"tensor {show(name)}: need a torch.Tensor or numpy array, got "
                            f"{type(value).__name__}")
    if value.dtype.name not in DTYPES:
        raise ProtocolError(f"tensor {show(name)}: unsupported dtype {value.dtype}")
    if not value.dtype.isnative:
        value = value.astype(value.dtype.newbyteorder("="))
    return value if value.flags.c_contiguous else value.copy(order="C")


def spec_of(tensors: Mapping[str, Any]) -> TensorSpec:
    """The TensorSpec of torch tensors or numpy arrays (what a receiver would expect)."""
    return normalize_spec({name: (wire_array(name, t).dtype.name, tuple(t.shape))
                           for name, t in tensors.items()})


def compare_spec(actual: TensorSpec, wanted: TensorSpec, label: str) -> None:
    """Refuse the first tensor (by name) whose presence, dtype or shape differs; ``label``
    names the side ``wanted`` came from, for the error."""
    for name in sorted(set(actual) | set(wanted)):
        if name not in actual:
            raise ProtocolError(f"tensor {show(name)} is missing ({label} spec has it)")
        if name not in wanted:
            raise ProtocolError(f"unexpected tensor {show(name)} (not in the {label} spec)")
        (dtype, shape), (want_dtype, want_shape) = actual[name], wanted[name]
        if dtype != want_dtype:
            raise ProtocolError(f"tensor {show(name)}: dtype {dtype} != {label} {want_dtype}")
        if shape != want_shape:
            raise ProtocolError(f"tensor {show(name)}: shape {shape} != {label} {want_shape}")
