"""Trigger policies for etc-envs: the paper's ETC and simple baselines, one batched interface.

Build one from a SPEC string with :func:`parse_policy`: ``etc``,
``etc:c0=..,c1=..[,rate=..][,leader=C]``, ``periodic:PERIOD_S[,leader=P]``, ``always``,
``relative:SIGMA[,leader=C]``, ``random:P``, ``mixed:SIGMA,C0[,leader=C]``,
``dynamic:SIGMA,BETA,THETA[,leader=C]``, ``predictive:DELTA[,leader=C]``, the centralised
limit ``lookahead:H[,price=L]:BASE`` (:mod:`etc_envs.baselines.lookahead`), or a path to a saved
SB3 model (``.zip``). The rules' sources are cited in :mod:`etc_envs.baselines.triggers`;
every analytic family (its class, grammar, hold, lists and search space) has one entry in
:mod:`etc_envs.baselines.families`.

Import it as ``etc_envs.baselines``: there is no top-level ``baselines`` (that name is OpenAI's
package). The repository's top-level ``baselines`` is a symbolic link to this folder, for a
reader; ``import baselines`` run from the repository's root is refused with one line.
"""

if __name__ == "baselines":   # the link at the repository's root, imported as a package
    raise ImportError("there is no top-level `baselines` package (the repository's baselines/ is "
                      "a link to etc_envs/baselines/): use `import etc_envs.baselines`")

from etc_envs.baselines.lookahead import Lookahead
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
