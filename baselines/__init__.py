"""Trigger policies for etc-envs: the paper's ETC and simple baselines, one batched interface.

Build one from a SPEC string with :func:`parse_policy`: ``etc``,
``etc:c0=..,c1=..[,rate=..][,leader=C]``, ``periodic:PERIOD_S[,leader=P]``, ``always``,
``relative:SIGMA[,leader=C]``, ``random:P``, ``mixed:SIGMA,C0[,leader=C]``,
``dynamic:SIGMA,BETA,THETA[,leader=C]``, ``predictive:DELTA[,leader=C]``, the centralised
limit ``lookahead:H[,price=L]:BASE`` (:mod:`baselines.limit`), or a path to a saved SB3 model
(``.zip``). The rules' sources are cited in :mod:`baselines.triggers`.
"""

from baselines.limit import Lookahead
from baselines.spec import parse_policy
from baselines.triggers import (
    Always,
    DynamicTrigger,
    MixedThreshold,
    PaperETC,
    Periodic,
    Predictive,
    RandomSkip,
    RelativeThreshold,
    TriggerPolicy,
)

__all__ = ["parse_policy", "TriggerPolicy", "PaperETC", "Periodic", "Always",
           "RelativeThreshold", "RandomSkip", "MixedThreshold", "DynamicTrigger", "Predictive",
           "Lookahead"]
