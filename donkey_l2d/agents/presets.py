"""What every agent config dataclass does alike: a stable hash and named presets with checked
field overrides. Numpy/torch-free, so a config can be read anywhere."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, fields, replace
from typing import Any, TypeVar

C = TypeVar("C")


def config_hash(config: Any) -> str:
    """16 hex digits of the sorted JSON of a config dataclass (the trainer records it)."""
    return hashlib.sha256(json.dumps(asdict(config), sort_keys=True).encode()).hexdigest()[:16]


def from_preset(cls: type[C], presets: dict[str, dict], default: str, label: str,
                name: str | None, overrides: dict[str, Any]) -> C:
    """``cls`` with preset ``name`` (None: ``default``), then ``overrides``; one clear error
    for an unknown preset or field (``label`` names the agent in it)."""
    key = name or default
    if key not in presets:
        raise ValueError(f"unknown {label} preset {name!r}; choose one of: "
                         f"{', '.join(sorted(presets))}")
    bad = sorted(set(overrides) - {f.name for f in fields(cls)})
    if bad:
        raise ValueError(f"{cls.__name__} has no field(s) {', '.join(bad)}")
    return replace(cls(**presets[key]), **overrides)
