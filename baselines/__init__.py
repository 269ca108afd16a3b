"""Trigger policies for etc-envs: the paper's ETC and simple baselines, one batched interface.

Build one from a SPEC string with :func:`parse_policy`: ``etc``, ``etc:c0=..,c1=..[,rate=..]``,
``periodic:PERIOD_S``, ``always``, ``relative:SIGMA``, ``random:P``, or a path to a saved SB3
model (``.zip``).
"""

from baselines.spec import parse_policy
from baselines.triggers import (
    Always,
    PaperETC,
    Periodic,
    RandomSkip,
    RelativeThreshold,
    TriggerPolicy,
)

__all__ = ["parse_policy", "TriggerPolicy", "PaperETC", "Periodic", "Always",
           "RelativeThreshold", "RandomSkip"]
