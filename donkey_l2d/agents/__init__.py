"""Agents, found by name through one registry (``manage.py drive --model``,
``donkey-l2d-trainer --agent`` and the benchmarks all use it).

An agent registers an :class:`~donkey_l2d.agents.base.AgentSpec`: a policy factory for the car
(small, CPU-only, no training code) and, for agents that learn, a learner factory for the
trainer, which imports its training code only when called: the car registers every agent
(tests/test_car_imports.py checks what it imports). See ``agents/example.py`` for the
template of a new agent.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping
from typing import TYPE_CHECKING, Any

from .base import AgentSpec, Learner, Policy, PolicyContext, TrainablePolicy
from .trust import DroppedWeights, WeightsId

if TYPE_CHECKING:
    from pathlib import Path

__all__ = ["AgentSpec", "DroppedWeights", "Learner", "Policy", "PolicyContext",
           "TrainablePolicy", "WeightsId", "get_agent", "load_car_policy", "load_policy",
           "make_learner", "make_policy", "policy_names", "register_agent", "register_policy"]

_REGISTRY: dict[str, AgentSpec] = {}


def register_agent(spec: AgentSpec) -> None:
    if spec.name in _REGISTRY:
        raise ValueError(f"agent {spec.name!r} is already registered")
    _REGISTRY[spec.name] = spec


def lazy_attributes(package: str, where: dict[str, str]) -> Callable[[str], Any]:
    """A package's module ``__getattr__`` importing each of ``where``'s names from its
    submodule on first use: an agent registers without importing torch, which loads only
    when one of its policies is made (a random or expert car starts without it)."""
    import importlib

    def __getattr__(name: str) -> Any:
        if name not in where:
            raise AttributeError(f"module {package!r} has no attribute {name!r}")
        return getattr(importlib.import_module(f"{package}.{where[name]}"), name)

    return __getattr__


def register_policy(name: str, factory: Callable[[PolicyContext], Policy]) -> None:
    """A policy that does not learn (random, expert, test doubles)."""
    register_agent(AgentSpec(name=name, make_policy=factory))


def policy_names() -> list[str]:
    _load_builtins()
    return sorted(_REGISTRY)


def get_agent(name: str) -> AgentSpec:
    _load_builtins()
    if name not in _REGISTRY:
        raise ValueError(f"unknown model {name!r}; choose one of: {', '.join(sorted(_REGISTRY))}")
    return _REGISTRY[name]


def make_policy(name: str, context: PolicyContext) -> Policy:
    """Build a registered policy; an unknown name is one clear error listing the known ones."""
    return get_agent(name).make_policy(context)


WEIGHTS_SUFFIX = ".l2dw"


def load_policy(model: str, context: PolicyContext,
                models_dir: str | os.PathLike = "models") -> tuple[Policy, str]:
    """``model`` is an agent name, or a weights file (``*.l2dw``, the wire format the trainer
    publishes and the car keeps in ``models_dir``); returns the policy and its agent's name.
    The name of an agent trained offline (``AgentSpec.weights_file``) means its file in
    ``models_dir``. A file that is malformed or fails the canary (``agents/canary.py``) is a
    ValueError naming it: a car refuses to start on it, rather than stopping on the first
    NaN action at every restart."""
    policy, agent, _ = load_car_policy(model, context, models_dir)
    return policy, agent


def load_car_policy(model: str, context: PolicyContext, models_dir: str | os.PathLike = "models",
                    dropped: DroppedWeights | None = None
                    ) -> tuple[Policy, str, WeightsId | None]:
    """:func:`load_policy`, and which weights a file held (None: an agent's own start). A
    file whose weights the car dropped (``dropped``, ``agents/trust.py``) is refused too."""
    from pathlib import Path

    model = _offline_weights(model, Path(models_dir))
    if not model.endswith(WEIGHTS_SUFFIX) and not Path(model).is_file():
        return make_policy(model, context), model, None
    from ..protocol.framing import ProtocolError
    from ..protocol.weights import read_weights_header, unpack_weights
    from .canary import WeightsCanaryError, check_weights
    from .trust import dropped_line

    path = Path(model).expanduser()
    try:
        message = path.read_bytes()
    except OSError as e:
        raise ValueError(f"cannot read the weights file {path}: {e.strerror}") from e
    try:
        agent = read_weights_header(message).agent
        policy = make_policy(agent, context)
        if not isinstance(policy, TrainablePolicy):
            raise ValueError(f"weights file {path}: agent {agent!r} takes no weights")
        header, tensors = unpack_weights(message, expected_agent=agent,
                                         expected_spec=policy.spec())
        wid = WeightsId.of(header, message)
        was = dropped.why(wid) if dropped is not None else None
        if was is not None:
            raise ValueError(f"weights file {path}: {dropped_line(was)}; the car does not "
                             "load them again")
        check_weights(agent, context, tensors, header.policy_version)
    except (ProtocolError, WeightsCanaryError) as e:
        raise ValueError(f"weights file {path}: {e.reason}") from e
    policy.load_weights(tensors, header.policy_version)
    return policy, agent, wid


def _offline_weights(model: str, models_dir: Path) -> str:
    """``--model imitation`` -> ``<models_dir>/imitation.l2dw``: a policy with no learner
    has no trainer to send it weights, and untrained it would only drive off the track."""
    _load_builtins()
    spec = _REGISTRY.get(model)
    if spec is None or spec.weights_file is None:
        return model
    path = models_dir / spec.weights_file
    if not path.is_file():
        raise ValueError(f"--model {model}: no trained weights at {path}; {spec.weights_hint}")
    return str(path)


def make_learner(name: str, task: Any, preset: str | None = None, seed: int = 0,
                 device: str | None = None, overrides: Mapping[str, str] | None = None
                 ) -> Learner:
    """``device``: auto, cpu or cuda (None: the preset's, which is auto for the torch agents:
    CUDA when torch sees a GPU). ``overrides``: ``--set FIELD=VALUE`` texts on the preset
    (learner-side fields: one that changes the networks' sizes is refused at the first
    weights check, since the car builds its policy from the preset alone)."""
    spec = get_agent(name)
    if spec.make_learner is None:
        learners = sorted(n for n, s in _REGISTRY.items() if s.make_learner is not None)
        raise ValueError(f"agent {name!r} does not learn; trainable agents: {', '.join(learners)}")
    return spec.make_learner(task=task, preset=preset, seed=seed, device=device,
                             overrides=overrides)


def _load_builtins() -> None:
    # importing registers them, once; none of them imports torch before a policy is made
    from . import dreamer, example, imitation, sac, simple  # noqa: F401
