"""Trigger policies for etc-envs: the paper's ETC and simple baselines, one batched interface.

Build one from a SPEC string with :func:`parse_policy`: ``etc``,
``etc:c0=..,c1=..[,rate=..][,leader=C]``, ``periodic:PERIOD_S[,leader=P]``, ``always``,
``relative:SIGMA[,leader=C]``, ``random:P``, ``mixed:SIGMA,C0[,leader=C]``,
``dynamic:SIGMA,BETA,THETA[,leader=C]``, ``predictive:DELTA[,leader=C]``, the centralised
limit ``lookahead:H[,price=L]:BASE`` (:mod:`etc_envs.baselines.limit`), or a path to a saved
SB3 model (``.zip``). The rules' sources are cited in :mod:`etc_envs.baselines.triggers`;
every analytic family (its class, grammar, hold, lists and search space) has one entry in
:mod:`etc_envs.baselines.families`.

Import it as ``etc_envs.baselines``: a wheel installs no top-level ``baselines`` (that name is
OpenAI's package). ``import baselines`` from a checkout still works for this release, with a
``DeprecationWarning``, and gives the same module objects.
"""

import importlib
import sys
import warnings

from etc_envs.baselines.limit import Lookahead
from etc_envs.baselines.spec import parse_policy
from etc_envs.baselines.triggers import (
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

if __name__ == "baselines":   # the old top-level name, imported from a checkout
    warnings.warn("`import baselines` is deprecated and will stop working in the next release; "
                  "use `import etc_envs.baselines`", DeprecationWarning, stacklevel=2)
    # one set of module objects under both names (isinstance keeps working across them)
    for _name in ("limit", "spec", "triggers", "learned", "families"):
        sys.modules[f"baselines.{_name}"] = importlib.import_module(f"etc_envs.baselines.{_name}")
    sys.modules["baselines"] = importlib.import_module("etc_envs.baselines")
