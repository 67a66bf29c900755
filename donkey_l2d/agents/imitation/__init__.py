"""Imitation learning, the L2D paper's behavioural-cloning baseline, as the donkeycar
community does it: a categorical CNN (donkeycar's KerasCategorical) trained offline on tubs
of someone else's driving, agent ``imitation``.

- ``network.py``: the CNN and its steering / speed bins (shared by both halves).
- ``policy.py``: :class:`ImitationPolicy`, the car side (inference only).
- ``data.py``, ``train.py``, ``config.py``, ``cli.py``: the workstation side
  (``donkey-l2d train-imitation TUB... --out models/imitation.l2dw``); never imported by the
  car or by this module.

It is a policy-only agent: there is no learner for ``donkey-l2d-trainer``, since it does not
learn from its own episodes. ``manage.py drive --model imitation`` drives the car's
``models/imitation.l2dw`` (``AgentSpec.weights_file``); ``--model <file>.l2dw`` any other.
"""

from __future__ import annotations

from .. import register_agent
from ..base import AgentSpec, PolicyContext, TrainablePolicy

AGENT = "imitation"
WEIGHTS_FILE = f"{AGENT}.l2dw"  #: in the car's models folder (MODELS_PATH)


def _policy(ctx: PolicyContext) -> TrainablePolicy:
    # imported here, so that the CLI's parser (cli.py) and the registry load without torch
    from .policy import ImitationPolicy

    return ImitationPolicy(task=ctx.task, seed=ctx.seed)


register_agent(AgentSpec(
    AGENT, make_policy=_policy,
    description="imitation: donkeycar's categorical CNN cloned from driving tubs",
    weights_file=WEIGHTS_FILE,
    weights_hint=(f"train it on tubs of expert driving first: donkey-l2d train-imitation "
                  f"<car>/data --out <car>/models/{WEIGHTS_FILE} (record them with "
                  "python manage.py drive --sim --model expert --episodes 10)")))
