"""SAC+VAE, the L2D paper's model-free baseline, as agents ``sac`` and ``sac-pixels``.

- ``config.py``: :class:`SACConfig`, every hyperparameter with its unit and source; presets.
- ``networks.py``: VAE encoder/decoder, tanh-Gaussian actor, twin critic (torch, CPU).
- ``policy.py``: :class:`SACPolicy`, the car side (inference only).
- ``replay.py``, ``learner.py``: the trainer side (checkpoint helpers: ``agents/torch_utils.py``),
  imported only when the trainer asks for a learner: the car loads this package to register
  the agents and must not pay for training code.

``sac-pixels`` is the same SAC with the encoder trained by the critic loss only (no decoder),
the baseline the paper reports as failing to learn. Both drive the same networks, so they
share one weights spec.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import replace
from typing import TYPE_CHECKING

from .. import lazy_attributes, register_agent
from ..base import AgentSpec, Learner, LearnerFactory, PolicyContext, TrainablePolicy

if TYPE_CHECKING:
    from ...tasks import Task

__all__ = ["SACConfig", "SACPolicy"]


__getattr__ = lazy_attributes(__name__, {"SACConfig": "config", "SACPolicy": "policy"})


def _policy(name: str) -> Callable[[PolicyContext], TrainablePolicy]:
    def make(ctx: PolicyContext) -> TrainablePolicy:
        from .policy import SACPolicy

        return SACPolicy(task=ctx.task, seed=ctx.seed, name=name, deterministic=ctx.deterministic)
    return make


def _learner(name: str, encoder_loss: str) -> LearnerFactory:
    def make(task: Task | str | None = None, preset: str | None = None, seed: int = 0,
             device: str | None = None, overrides: Mapping[str, str] | None = None) -> Learner:
        from .config import SACConfig
        from .learner import SACLearner

        config = replace(SACConfig.preset(preset, **SACConfig.parse_overrides(overrides or {})),
                         encoder_loss=encoder_loss)
        if device is not None:
            config = replace(config, device=device)
        return SACLearner(config, task=task, seed=seed, name=name)
    return make


register_agent(AgentSpec("sac", make_policy=_policy("sac"),
                         make_learner=_learner("sac", "vae"),
                         description="SAC+VAE (L2D paper's model-free baseline)"))
register_agent(AgentSpec("sac-pixels", make_policy=_policy("sac-pixels"),
                         make_learner=_learner("sac-pixels", "critic"),
                         description="SAC from pixels: encoder trained by the critic only"))
