"""Dreamer, the L2D paper's model-based agent, as agent ``dreamer``.

- ``config.py``: :class:`DreamerConfig` and its presets (``cpu``, the default; ``paper``).
- ``networks.py``: encoder/decoder, RSSM, actor (torch).
- ``policy.py``: :class:`DreamerPolicy`, the car side (encoder + RSSM filter + actor).
- ``replay.py``, ``learner.py``: the trainer side, imported only when the trainer asks for a
  learner: the car loads this package to register the agent and must not pay for training code.
"""

from __future__ import annotations

from .. import PolicyContext, register_agent
from ..base import AgentSpec, Learner, action_dim_of

__all__ = ["DreamerConfig", "DreamerPolicy", "preset_names"]


def __getattr__(name: str):
    """Registering the agent imports nothing: torch loads when a Dreamer policy is made, so a
    car driving another policy (random, expert) starts without it."""
    if name in ("DreamerConfig", "preset_names"):
        from . import config

        return getattr(config, name)
    if name == "DreamerPolicy":
        from .policy import DreamerPolicy

        return DreamerPolicy
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def _policy(ctx: PolicyContext):
    from .config import DreamerConfig
    from .policy import DreamerPolicy

    sizes = DreamerConfig.preset(ctx.preset).sizes(action_dim_of(ctx.task))
    return DreamerPolicy(task=ctx.task, seed=ctx.seed, sizes=sizes,
                         deterministic=ctx.deterministic)


def _learner(task=None, preset: str | None = None, seed: int = 0) -> Learner:
    from .config import DreamerConfig
    from .learner import DreamerLearner

    return DreamerLearner(DreamerConfig.preset(preset), task=task, seed=seed)


register_agent(AgentSpec("dreamer", make_policy=_policy, make_learner=_learner,
                         description="Dreamer (L2D paper's model-based agent)"))
