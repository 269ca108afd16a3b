"""Parse policy SPEC strings (a public contract, :data:`POLICY_SPEC_HELP`) into trigger policies."""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path

from etc_envs.baselines import families
from etc_envs.baselines.families import Family
from etc_envs.baselines.triggers import Always, PaperETC, TriggerPolicy
from etc_envs.checks import UsageError

__all__ = ["parse_policy", "POLICY_SPEC_HELP"]

#: The grammar of a policy SPEC: every registered family's
#: (:data:`etc_envs.baselines.families.REGISTRY`, in its order), then the lookahead, model
#: zips and the shipped models.
POLICY_SPEC_HELP = " | ".join([*(f.help for f in families.REGISTRY),
                               "lookahead:H[,price=L][,futures=K][,links=acks]:BASE",
                               "PATH.zip (a saved SB3 model)",
                               "pretrained[:NAME] (a shipped model)"])


def _number(text: str, what: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise UsageError(f"{what} must be a number, got {text!r}") from None
    if not math.isfinite(value):
        raise UsageError(f"{what} must be finite, got {text!r}")
    return value


def parse_policy(spec: str | os.PathLike[str], *, trust: bool = False) -> TriggerPolicy:
    """Build a trigger policy from its SPEC string, or a model zip from its path.

    Args:
        spec: ``etc``, ``etc:c0=..,c1=..[,rate=..][,leader=C]``,
            ``periodic:PERIOD_S[,leader=P]``, ``always``, ``relative:SIGMA[,leader=C]``,
            ``random:P``, ``mixed:SIGMA,C0[,leader=C]``,
            ``dynamic:SIGMA,BETA,THETA[,leader=C]``, ``predictive:DELTA[,leader=C]``,
            ``filtered:DELTA,TAU[,hyst=H][,leader=C]`` (predictive on a low-pass filtered
            measurement of time constant TAU seconds, with hysteresis H,
            :class:`~etc_envs.baselines.triggers.FilteredPredictive`)
            (``leader``: the leader's own threshold, or period),
            ``lookahead:H[,price=L][,futures=K][,links=acks]:BASE`` (the centralised limit,
            :class:`etc_envs.baselines.lookahead.Lookahead`, over an analytic BASE; clairvoyant,
            or causal on ``K`` sampled futures; ``links=acks``: knowing bursty links' state
            only from acknowledgements), a path to a saved SB3 model (``.zip``), or
            ``pretrained`` / ``pretrained:NAME``, a model shipped with the package
            (:func:`etc_envs.baselines.learned.pretrained_policies`). A path object
            (:class:`pathlib.Path`, any ``os.PathLike``) is always a model zip's path,
            whatever its suffix.
        trust: load a model zip with SB3's pickle loader, which runs any code stored in the
            file (see :func:`etc_envs.baselines.learned.load_model`); without it nothing is
            unpickled.

    Raises:
        ValueError: the spec is malformed or not a string or path, the model zip does not
            exist (``no such policy file: PATH``) or cannot be loaded (without ``trust``:
            cannot be loaded without unpickling; the message names the opt-in); the message
            says which part and why.
    """
    if isinstance(spec, os.PathLike):
        path = os.fspath(spec)
        if not isinstance(path, str):
            raise UsageError(f"a policy file's path must be a str path, got {path!r:.80}")
        from etc_envs.baselines.learned import LearnedTrigger

        return LearnedTrigger(path, trust=trust)
    if not isinstance(spec, str):
        raise UsageError(f"a policy spec must be a string or a path, got "
                         f"{type(spec).__name__} {spec!r:.60}; expected {POLICY_SPEC_HELP}")
    if not spec.strip():
        raise UsageError(f"empty policy spec; expected {POLICY_SPEC_HELP}")
    spec = spec.strip()
    if spec == "lookahead" or spec.startswith("lookahead:"):
        return _lookahead(spec.partition(":")[2], spec)
    if spec == "pretrained" or spec.startswith("pretrained:"):
        from etc_envs.baselines.learned import LearnedTrigger, pretrained_path

        name = spec.partition(":")[2].strip() or "ppo_trigger"
        policy = LearnedTrigger(pretrained_path(name), trust=trust)
        policy.spec = spec   # rebuilds it from any directory
        return policy
    if spec.endswith(".zip") or Path(spec).suffix == ".zip":
        from etc_envs.baselines.learned import LearnedTrigger

        return LearnedTrigger(spec, trust=trust)
    kind, _, arg = spec.partition(":")
    try:
        family = families.get(kind)
    except UsageError:
        raise UsageError(f"unknown policy {spec!r}; expected {POLICY_SPEC_HELP}") from None
    return _OWN_GRAMMAR.get(kind, _registered)(family, arg, spec)


def _etc(family: Family, arg: str, spec: str) -> TriggerPolicy:
    """``etc[:c0=..,c1=..][,rate=..][,leader=C]`` (``arg`` is what follows ``etc:``)."""
    params: dict[str, float] = {}
    for item in filter(None, (s.strip() for s in arg.split(","))):
        key, eq, value = item.partition("=")
        if not eq or key not in ("c0", "c1", "rate", "leader"):
            raise UsageError(f"bad etc parameter {item!r}; expected c0=.., c1=.., rate=.. "
                             "or leader=..")
        if key in params:
            raise UsageError(f"etc parameter {key!r} given twice")
        params[key] = _number(value, f"etc parameter {key}")
    return PaperETC(**params)


def _always(family: Family, arg: str, spec: str) -> TriggerPolicy:
    """``always``, which takes no argument."""
    if arg:
        raise UsageError(f"'always' takes no argument, got {spec!r}")
    return Always()


def _registered(family: Family, arg: str, spec: str) -> TriggerPolicy:
    """A family of the default grammar, ``NAME:P1,...[,OPT=V]...[,leader=C]``.

    The positional parameters come first, in order; then keyword options and ``leader=``,
    in any order, each at most once (:class:`etc_envs.baselines.families.Family`).
    """
    kind, names, usage = family.name, family.labels or family.params, family.usage
    takes = f"takes {len(names)} parameter{'s' if len(names) != 1 else ''}: {usage}"
    if not arg and names:
        raise UsageError(f"{kind!r} needs an argument: it {takes}")
    count = f"{kind!r} {takes}, got {spec!r}"
    items = [a.strip() for a in arg.split(",")] if arg else []
    keyword: dict[str, float] = {}
    while items and "=" in items[-1]:
        key, _, value = (a.strip() for a in items.pop().partition("="))
        if key not in family.keywords:
            raise UsageError(f"bad {kind} parameter {key!r}: {count}")
        if key in keyword:
            raise UsageError(f"{kind} parameter {key!r} given twice: {count}")
        keyword[key] = _number(value, f"{kind} {key}")
    if len(items) != len(names) or not all(items) or any("=" in item for item in items):
        raise UsageError(count)
    values = [_number(v, f"{kind} {n}") for v, n in zip(items, names, strict=True)]
    return family.cls(*values, **keyword)


#: The families spec.py parses with a grammar of their own (the rest: :func:`_registered`).
_OWN_GRAMMAR: dict[str, Callable[[Family, str, str], TriggerPolicy]] = {
    "etc": _etc, "always": _always}


def _lookahead(arg: str, spec: str) -> TriggerPolicy:
    """``lookahead:H[,price=L]:BASE`` (``arg`` is what follows ``lookahead:``)."""
    from etc_envs.baselines.lookahead import DEFAULT_LIMIT_PRICE, Lookahead

    usage = ("lookahead:H[,price=L][,futures=K][,links=acks]:BASE, e.g. "
             "lookahead:0.3:predictive:0.0025 (futures=K: the causal limit on K sampled "
             "futures; 0 or 'clairvoyant': the episode's own; links=acks: bursty links' "
             "present state known only from the senders' acknowledgements)")
    head, colon, base = arg.partition(":")
    if not colon or not head.strip() or not base.strip():
        raise UsageError(f"{usage}; got {spec!r}")
    items = [a.strip() for a in head.split(",")]
    horizon = _number(items[0], "lookahead horizon H")
    price, futures, links, seen = DEFAULT_LIMIT_PRICE, 0, "true", set()
    for item in items[1:]:
        if item == "clairvoyant":
            item = "futures=0"
        key, eq, value = (a.strip() for a in item.partition("="))
        if not eq or key not in ("price", "futures", "links"):
            raise UsageError(f"bad lookahead parameter {item!r}; {usage}")
        if key in seen:
            raise UsageError(f"lookahead parameter {key!r} given twice; {usage}")
        seen.add(key)
        if key == "price":
            price = _number(value, "lookahead price")
        elif key == "links":
            links = value
        else:
            futures = _count(value, "lookahead futures", usage)
    if base.strip().endswith(".zip") or base.strip().startswith("lookahead"):
        raise UsageError(f"lookahead's BASE must be an analytic rule, got {base!r}")
    return Lookahead(horizon, parse_policy(base), price=price,  # type: ignore[return-value]
                     futures=futures, links=links)


def _count(value: str, what: str, usage: str) -> int:
    """A non-negative integer written as digits (``3``, not ``3.0`` or ``1e1``)."""
    if not value.isdigit() or not value.isascii():
        raise UsageError(f"{what} must be a whole number (0, 1, 2, ...), got {value!r}; "
                         f"{usage}")
    return int(value)
