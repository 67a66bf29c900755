"""Agents, found by name through one registry (``manage.py drive --model``, the trainer and the
benchmarks all use it).

A *policy* is the inference half that runs on the car: ``reset()`` at each episode start and
``act(image, speed) -> (steering, speed_action)``, both in [-1, 1]. It must stay small and
CPU-only; the training half (learner) lives with the trainer and is never imported here.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np


class Policy(Protocol):
    name: str
    version: int  #: the weights version it drives with (0: no weights, e.g. random)

    def reset(self) -> None: ...

    def act(self, image: np.ndarray, speed: float) -> tuple[float, float]: ...


@dataclass(frozen=True)
class PolicyContext:
    """What a factory may use to build a policy: the task, a seed, and (sim only) the world."""

    task: Any
    seed: int = 0
    world: Any = None


_REGISTRY: dict[str, Callable[[PolicyContext], Policy]] = {}


def register_policy(name: str, factory: Callable[[PolicyContext], Policy]) -> None:
    if name in _REGISTRY:
        raise ValueError(f"policy {name!r} is already registered")
    _REGISTRY[name] = factory


def policy_names() -> list[str]:
    _load_builtins()
    return sorted(_REGISTRY)


def make_policy(name: str, context: PolicyContext) -> Policy:
    """Build a registered policy; an unknown name is one clear error listing the known ones."""
    _load_builtins()
    if name not in _REGISTRY:
        raise ValueError(f"unknown model {name!r}; choose one of: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name](context)


def _load_builtins() -> None:
    from . import simple  # noqa: F401  (importing registers random and expert, once)
