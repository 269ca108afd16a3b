"""Parse policy SPEC strings (DESIGN.md contract) into trigger policies."""

from __future__ import annotations

import math
from pathlib import Path

from baselines.triggers import (
    Always,
    PaperETC,
    Periodic,
    RandomSkip,
    RelativeThreshold,
    TriggerPolicy,
)

__all__ = ["parse_policy", "POLICY_SPEC_HELP"]

POLICY_SPEC_HELP = ("etc | etc:c0=..,c1=..[,rate=..] | periodic:PERIOD_S | always | "
                    "relative:SIGMA | random:P | PATH.zip (a saved SB3 model)")


def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise ValueError(f"{what} must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{what} must be finite, got {text!r}")
    return value


def parse_policy(spec: str) -> TriggerPolicy:
    """Build a trigger policy from its SPEC string.

    Args:
        spec: ``etc``, ``etc:c0=..,c1=..[,rate=..]``, ``periodic:PERIOD_S``, ``always``,
            ``relative:SIGMA``, ``random:P``, or a path to a saved SB3 model (``.zip``).

    Raises:
        ValueError: the spec is malformed; the message says which part and why.
    """
    if not isinstance(spec, str) or not spec.strip():
        raise ValueError(f"empty policy spec; expected {POLICY_SPEC_HELP}")
    spec = spec.strip()
    if spec.endswith(".zip") or Path(spec).suffix == ".zip":
        from baselines.learned import LearnedTrigger

        return LearnedTrigger(spec)
    kind, _, arg = spec.partition(":")
    if kind == "etc":
        params: dict[str, float] = {}
        for item in filter(None, (s.strip() for s in arg.split(","))):
            key, eq, value = item.partition("=")
            if not eq or key not in ("c0", "c1", "rate"):
                raise ValueError(f"bad etc parameter {item!r}; expected c0=.., c1=.. or rate=..")
            if key in params:
                raise ValueError(f"etc parameter {key!r} given twice")
            params[key] = _number(value, f"etc parameter {key}")
        return PaperETC(**params)
    if kind == "always":
        if arg:
            raise ValueError(f"'always' takes no argument, got {spec!r}")
        return Always()
    table = {"periodic": (Periodic, "period (s)"), "relative": (RelativeThreshold, "sigma"),
             "random": (RandomSkip, "skip probability")}
    if kind in table:
        cls, what = table[kind]
        if not arg:
            raise ValueError(f"{kind!r} needs an argument: {kind}:<{what}>")
        return cls(_number(arg, f"{kind} {what}"))
    raise ValueError(f"unknown policy {spec!r}; expected {POLICY_SPEC_HELP}")
