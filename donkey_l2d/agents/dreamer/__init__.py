"""Dreamer, the L2D paper's model-based agent, as agent ``dreamer``.

- ``config.py``: :class:`DreamerConfig` and its presets (``cpu``, the default; ``paper``).
- ``networks.py``: encoder/decoder, RSSM, actor (torch).
- ``policy.py``: :class:`DreamerPolicy`, the car side (encoder + RSSM filter + actor).
- ``replay.py``, ``learner.py``: the trainer side, imported only when the trainer asks for a
  learner: the car loads this package to register the agent and must not pay for training code.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

from .. import lazy_attributes, register_agent
from ..base import AgentSpec, Learner, PolicyContext, TrainablePolicy, action_dim_of

if TYPE_CHECKING:
    from ...tasks import Task

__all__ = ["DreamerConfig", "DreamerPolicy"]


__getattr__ = lazy_attributes(__name__, {"DreamerConfig": "config", "DreamerPolicy": "policy"})


def _policy(ctx: PolicyContext) -> TrainablePolicy:
    from .config import DreamerConfig
    from .policy import DreamerPolicy

    sizes = DreamerConfig.preset(ctx.preset).sizes(action_dim_of(ctx.task))
    return DreamerPolicy(task=ctx.task, seed=ctx.seed, sizes=sizes,
                         deterministic=ctx.deterministic)


def _learner(task: Task | str | None = None, preset: str | None = None, seed: int = 0,
             device: str | None = None, overrides: Mapping[str, str] | None = None) -> Learner:
    from .config import DreamerConfig
    from .learner import DreamerLearner

    config = DreamerConfig.preset(preset, **DreamerConfig.parse_overrides(overrides or {}),
                                  **({} if device is None else {"device": device}))
    return DreamerLearner(config, task=task, seed=seed)


register_agent(AgentSpec("dreamer", make_policy=_policy, make_learner=_learner,
                         description="Dreamer (L2D paper's model-based agent)"))
