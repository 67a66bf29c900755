"""Gymnasium environments of the L2D benchmark on the embedded simulator.

Importing ``donkey_l2d.envs`` registers (each takes :class:`L2DEnv`'s keyword arguments:
``task``, ``max_episode_steps``, ``include_view``, ``warmup_steps``, ``render_mode``, ...):

* ``L2D-Track1-v0``, ``L2D-Track2-v0``, ``L2D-Track3-v0``: the paper's three tracks;
* ``L2D-Random-v0``: a new seeded random track at every reset (``track_seed=<int>`` fixes one).

No TimeLimit wrapper is registered: the env itself ends an episode after
``max_episode_steps`` (default 1000) actions, with the car's truncation rule. Because
``gymnasium.make`` keeps a ``max_episode_steps`` argument for its own TimeLimit wrapper, use
:func:`make` here to change the limit::

    import donkey_l2d.envs as l2d_envs
    env = l2d_envs.make("L2D-Track2-v0", task="speed", max_episode_steps=500)
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import gymnasium

from .l2d_env import L2DEnv

#: registered id -> the ``track`` argument of :class:`L2DEnv`
ENV_TRACKS = {
    "L2D-Track1-v0": "1",
    "L2D-Track2-v0": "2",
    "L2D-Track3-v0": "3",
    "L2D-Random-v0": "random",
}
ENTRY_POINT = "donkey_l2d.envs.l2d_env:L2DEnv"


def register_envs() -> None:
    """Register the L2D ids with gymnasium (idempotent)."""
    for env_id, track in ENV_TRACKS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=ENTRY_POINT, kwargs={"track": track})


def make(env_id: str, **kwargs: Any) -> gymnasium.Env:
    """``gymnasium.make`` that hands ``max_episode_steps`` to the env (the car's truncation
    rule) instead of wrapping the env in gymnasium's TimeLimit."""
    spec = gymnasium.spec(env_id)
    if "max_episode_steps" in kwargs:
        spec = replace(spec, kwargs={**spec.kwargs,
                                     "max_episode_steps": kwargs.pop("max_episode_steps")})
    return gymnasium.make(spec, **kwargs)


register_envs()

__all__ = ["ENV_TRACKS", "L2DEnv", "make", "register_envs"]
