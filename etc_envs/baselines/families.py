"""The trigger-family registry: one entry per analytic family, read by the grammar and the tuner.

Each :class:`Family` declares what the rest of the package needs to know about a rule:

* its class (a :class:`~etc_envs.baselines.triggers.TriggerPolicy`) and its spec grammar:
  the positional parameters, whether ``leader=C`` is allowed, keyword options such as
  ``hyst=H`` (:func:`etc_envs.baselines.parse_policy` parses every family from here, and
  :data:`etc_envs.baselines.spec.POLICY_SPEC_HELP` is written from here);
* the link hold it needs (:class:`etc_envs.sim.links.Hold`, ``None``: any);
* the lists it belongs to: ``swept`` (the default benchmark sweep,
  :data:`etc_envs.experiments.tuning.FAMILIES`), ``tuned`` (the rules a learned trigger is
  held to, ``TUNED_FAMILIES``), ``engineered`` (opt-in, tuned only when asked,
  ``ENGINEERED_FAMILIES``), ``teacher`` (a binary policy's ``--warm-start best`` teacher),
  ``base`` (a threshold action's base rule: a class with ``rule()``);
* its search space (:class:`SearchSpace`): the tuned axes as plain data (name, bounds,
  initial grid, integer or not; every axis is searched in log2 coordinates) and a small
  function that writes the spec of a point from the scenario's scales (:class:`Scales`).
  :func:`etc_envs.experiments.tuning.family_space` turns it into the tuner's ``Space``
  (the baselines layer does not import the experiments).

Adding a family is one class in :mod:`etc_envs.baselines.triggers` and one entry in
:data:`REGISTRY` (ARCHITECTURE.md, "Adding a trigger family", shows a worked example).
The order of :data:`REGISTRY` is the order of the grammar's help; the default sweep lists
the tuned families first, then the other swept ones (:func:`sweep`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

from etc_envs.baselines.channel_rules import (
    HeardPredictive,
    PredictiveBackoff,
    PredictiveResend,
    SlottedPredictive,
)
from etc_envs.baselines.triggers import (
    Always,
    DynamicTrigger,
    FilteredPredictive,
    MixedThreshold,
    PaperETC,
    Periodic,
    Predictive,
    RandomSkip,
    RelativeThreshold,
    TriggerPolicy,
)
from etc_envs.checks import UsageError
from etc_envs.sim.links import Hold

__all__ = ["Axis", "Scales", "SearchSpace", "Family", "REGISTRY", "get", "names", "sweep"]


@dataclass(frozen=True)
class Scales:
    """The scenario quantities a search space is scaled by (plain numbers, no scenario).

    Attributes:
        c0: the paper threshold's constant part (scenario units).
        c1: its decaying part.
        rate: its decay rate (1/s).
        dt: the check period (s).
    """

    c0: float
    c1: float
    rate: float
    dt: float

    @property
    def a(self) -> float:
        """``c0 + c1``, the threshold at ``t = 0`` (0.02 m on the simulation scenarios)."""
        return self.c0 + self.c1


@dataclass(frozen=True)
class Axis:
    """One tuned parameter of a family, searched in log2 coordinates.

    Attributes:
        name: its name (a key of the values :attr:`SearchSpace.build` reads).
        lo: its lower bound (positive; in the scale ``build`` multiplies).
        hi: its upper bound.
        start: the values of the initial grid.
        integer: round to whole numbers (periods in checks ``dt``).
    """

    name: str
    lo: float
    hi: float
    start: tuple[float, ...]
    integer: bool = False


@dataclass(frozen=True)
class SearchSpace:
    """A family's search space as data: its axes and the spec of a point.

    Attributes:
        axes: the tuned parameters (the leader's own threshold among them).
        build: ``build(scales, values) -> spec`` for a ``{axis name: value}`` point.
        refine: whether the tuner refines the initial grid (``random``: a reference only).
    """

    axes: tuple[Axis, ...]
    build: Callable[[Scales, Mapping[str, float]], str]
    refine: bool = True


@dataclass(frozen=True)
class Family:
    """One trigger family: its class, spec grammar, hold, lists and search space.

    The default grammar is ``NAME:P1,P2,...[,OPT=V]...[,leader=C]``: the positional
    parameters in order, then keyword options and ``leader=`` in any order, each at most once
    (:func:`etc_envs.baselines.spec.parse_policy`); the class is called as
    ``cls(*positional, **keywords)``, so each name is the constructor's argument (and the
    policy's attribute of that name).

    Attributes:
        name: the spec's family name (``NAME:``).
        cls: the policy class.
        params: the positional parameters, in order (constructor argument names).
        labels: how error messages name them (default: ``params``).
        metavars: how the help writes them (default: ``params`` in capitals).
        leader: the help's metavar of ``leader=`` (``"C"``), ``None``: no ``leader=``.
        options: keyword options after the positional ones, ``(name, metavar)`` pairs.
        syntax: the help's text, where spec.py parses the family with its own grammar
            (``etc``, ``always``); empty: written from the fields above.
        hold: the link hold the rule needs (it must be ``cls.hold``); ``None``: any.
        swept: in the default sweep (``tuning.FAMILIES``).
        tuned: in ``tuning.TUNED_FAMILIES`` (implies ``swept``).
        engineered: opt-in (``tuning.ENGINEERED_FAMILIES``): tuned only when asked for.
        teacher: may be a binary policy's warm-start teacher (a zero-order-hold rule).
        base: may be a threshold action's base rule (the class has ``rule()``).
        space: the search space (``None``: the tuner has none).
    """

    name: str
    cls: type[TriggerPolicy]
    params: tuple[str, ...] = ()
    labels: tuple[str, ...] = ()
    metavars: tuple[str, ...] = ()
    leader: str | None = "C"
    options: tuple[tuple[str, str], ...] = ()
    syntax: str = ""
    hold: Hold | None = None
    swept: bool = False
    tuned: bool = False
    engineered: bool = False
    teacher: bool = False
    base: bool = False
    space: SearchSpace | None = None

    @property
    def stackable(self) -> bool:
        """Whether :func:`~etc_envs.baselines.triggers.stack_policies` batches the class."""
        return bool(self.cls.stackable)

    @property
    def keywords(self) -> tuple[str, ...]:
        """The keyword names the grammar accepts (options, then ``leader``)."""
        return tuple(k for k, _ in self.options) + (("leader",) if self.leader else ())

    @property
    def usage(self) -> str:
        """The grammar as error messages write it, e.g. ``mixed:<sigma>,<c0>[,leader=C]``."""
        labels = self.labels or self.params
        return (f"{self.name}:" + ",".join(f"<{n}>" for n in labels)
                + "".join(f"[,{k}={m}]" for k, m in self.options)
                + (f"[,leader={self.leader}]" if self.leader else ""))

    @property
    def help(self) -> str:
        """The grammar as the help writes it, e.g. ``mixed:SIGMA,C0[,leader=C]``."""
        if self.syntax:
            return self.syntax
        metavars = self.metavars or tuple(p.upper() for p in self.params)
        return (f"{self.name}:" + ",".join(metavars)
                + "".join(f"[,{k}={m}]" for k, m in self.options)
                + (f"[,leader={self.leader}]" if self.leader else ""))


def _g(value: float) -> str:
    """A search point's number in a spec (6 significant digits: the tables' specs)."""
    return f"{value:.6g}"


#: The leader's own threshold, a multiple of the followers' level (most families).
_LEADER = Axis("leader", 2.0 ** -8, 4.0, (1 / 16, 1 / 4, 1.0))
#: The leader's own threshold where it is a multiple of ``a`` (the relative-type rules).
_LEADER_OF_A = Axis("leader", 2.0 ** -6, 2.0 ** 5, (1 / 2, 2, 8))
#: Predictive's level Δ, a multiple of ``a``.
_DELTA = Axis("level", 2.0 ** -14, 2.0 ** 6, tuple(2.0 ** k for k in range(-12, 5, 2)))


def _etc(s: Scales, v: Mapping[str, float]) -> str:
    return (f"etc:c0={_g(v['level'] * s.c0)},"
            f"c1={_g(v['level'] * v['mix'] * s.c1)},"
            f"rate={_g(v['rate'] * s.rate)},"
            f"leader={_g(v['leader'] * v['level'] * s.c0)}")


def _periodic(s: Scales, v: Mapping[str, float]) -> str:
    return (f"periodic:{_g(v['steps'] * s.dt)},"
            f"leader={_g(max(1, round(v['leader'] * v['steps'])) * s.dt)}")


def _mixed(s: Scales, v: Mapping[str, float]) -> str:
    return (f"mixed:{_g(v['sigma'])},{_g(v['level'] * s.a)},"
            f"leader={_g(v['leader'] * v['level'] * s.a)}")


def _dynamic(s: Scales, v: Mapping[str, float]) -> str:
    return (f"dynamic:{_g(v['sigma'])},{_g(v['beta'])},{_g(v['theta'])},"
            f"leader={_g(v['leader'] * s.a)}")


def _predictive(s: Scales, v: Mapping[str, float]) -> str:
    return f"predictive:{_g(v['level'] * s.a)},leader={_g(v['leader'] * v['level'] * s.a)}"


def _filtered(s: Scales, v: Mapping[str, float]) -> str:
    return (f"filtered:{_g(v['level'] * s.a)},{_g(v['tau'] * s.dt)},"
            f"hyst={_g(v['hyst'])},"
            f"leader={_g(v['leader'] * v['level'] * s.a)}")


def _slotted(s: Scales, v: Mapping[str, float]) -> str:
    return (f"slotted:{_g(v['level'] * s.a)},{int(round(v['period']))},"
            f"leader={_g(v['leader'] * v['level'] * s.a)}")


def _backoff(s: Scales, v: Mapping[str, float]) -> str:
    return (f"backoff:{_g(v['level'] * s.a)},{int(round(v['window']))},"
            f"leader={_g(v['leader'] * v['level'] * s.a)}")


def _resend(s: Scales, v: Mapping[str, float]) -> str:
    return (f"resend:{_g(v['level'] * s.a)},{int(round(v['wait']))},share={_g(v['share'])},"
            f"leader={_g(v['leader'] * v['level'] * s.a)}")


def _heard(s: Scales, v: Mapping[str, float]) -> str:
    return (f"heard:{_g(v['level'] * s.a)},{int(round(v['wait']))},retry={_g(v['retry'])},"
            f"leader={_g(v['leader'] * v['level'] * s.a)}")


def _relative(s: Scales, v: Mapping[str, float]) -> str:
    return f"relative:{_g(v['sigma'])},leader={_g(v['leader'] * s.a)}"


def _random(s: Scales, v: Mapping[str, float]) -> str:
    return f"random:{_g(v['p'])}"


def _always(s: Scales, v: Mapping[str, float]) -> str:
    return "always"


#: Every analytic family, in the order of the grammar's help. Levels are multiples of ``c0``
#: (``etc``) or ``a = c0 + c1``; periods and ``filtered``'s τ are multiples of ``dt``; the
#: leader's own threshold (``leader=C``) is a multiple of the followers' level (``periodic``:
#: of their period; ``dynamic``, ``relative``: of ``a``), searched jointly with the rest.
REGISTRY: tuple[Family, ...] = (
    Family("etc", PaperETC, syntax="etc | etc:c0=..,c1=..[,rate=..][,leader=C]",
           swept=True, tuned=True, teacher=True,
           space=SearchSpace((Axis("level", 2.0 ** -6, 2.0 ** 6, (1 / 8, 1 / 2, 2, 8)),
                              Axis("mix", 2.0 ** -6, 2.0 ** 4, (2.0 ** -6, 1 / 4, 1, 4)),
                              Axis("rate", 1 / 16, 16.0, (1 / 4, 1, 4)), _LEADER), _etc)),
    Family("periodic", Periodic, ("period",), labels=("period (s)",), metavars=("PERIOD_S",),
           leader="P", swept=True, tuned=True, teacher=True,
           space=SearchSpace((Axis("steps", 1, 512, (2, 4, 8, 16, 32, 64), integer=True),
                              Axis("leader", 2.0 ** -6, 1.0, (1 / 8, 1 / 2, 1.0))),
                             _periodic)),
    Family("always", Always, syntax="always", leader=None,
           space=SearchSpace((), _always, refine=False)),
    Family("relative", RelativeThreshold, ("sigma",), swept=True,
           space=SearchSpace((Axis("sigma", 1e-4, 1.0, (0.001, 0.01, 0.1)), _LEADER_OF_A),
                             _relative)),
    Family("random", RandomSkip, ("p",), labels=("skip probability",), leader=None,
           swept=True,
           space=SearchSpace((Axis("p", 0.5, 0.98, (0.5, 0.8, 0.9, 0.95, 0.98)),), _random,
                             refine=False)),
    Family("mixed", MixedThreshold, ("sigma", "c0"), swept=True, tuned=True, teacher=True,
           base=True,
           space=SearchSpace((Axis("sigma", 1e-4, 1.0, (1e-3, 0.01, 0.1)),
                              Axis("level", 2.0 ** -8, 2.0 ** 4, (1 / 16, 1 / 4, 1, 4)),
                              _LEADER), _mixed)),
    Family("dynamic", DynamicTrigger, ("sigma", "beta", "theta"), swept=True, tuned=True,
           teacher=True,
           space=SearchSpace((Axis("sigma", 1e-6, 0.1, (1e-4, 1e-2)),
                              Axis("beta", 0.1, 100.0, (1.0, 10.0)),
                              Axis("theta", 0.1, 100.0, (1.0, 10.0)),
                              _LEADER_OF_A), _dynamic)),
    Family("predictive", Predictive, ("delta",), hold=Hold.FIRST_ORDER, swept=True,
           tuned=True, base=True, space=SearchSpace((_DELTA, _LEADER), _predictive)),
    # predictive's axes, plus the filter's τ in checks (1: no filter, so the grid holds
    # predictive's own points) and the hysteresis H (log scale: 2^-6 is next to none)
    Family("filtered", FilteredPredictive, ("delta", "tau"), options=(("hyst", "H"),),
           hold=Hold.FIRST_ORDER, engineered=True,
           space=SearchSpace((_DELTA, Axis("tau", 1.0, 256.0, (1.0, 4.0, 16.0, 64.0)),
                              Axis("hyst", 2.0 ** -6, 0.75, (2.0 ** -6, 0.25)), _LEADER),
                             _filtered)),
    # the shared channel's rules (etc_envs.sim.channel): predictive in the agent's own TDMA
    # slot of period P checks (P >= ceil((n+1)/C) never collides; 1 is predictive), and
    # predictive that retransmits a lost broadcast after a backoff of 1..W checks
    Family("slotted", SlottedPredictive, ("delta", "period"), metavars=("DELTA", "P"),
           hold=Hold.FIRST_ORDER, engineered=True,
           space=SearchSpace((_DELTA, Axis("period", 1, 64, (1, 6, 11, 22), integer=True),
                              _LEADER), _slotted)),
    Family("backoff", PredictiveBackoff, ("delta", "window"), metavars=("DELTA", "W"),
           hold=Hold.FIRST_ORDER, engineered=True,
           space=SearchSpace((_DELTA, Axis("window", 1, 64, (4, 11, 32), integer=True),
                              _LEADER), _backoff)),
    # predictive with the link layer's repeat request: a broadcast fewer than a share Q of
    # its listeners acknowledged is sent again R checks later (lossy and bursty links)
    Family("resend", PredictiveResend, ("delta", "wait"), options=(("share", "Q"),),
           metavars=("DELTA", "R"), hold=Hold.FIRST_ORDER, engineered=True, base=True,
           space=SearchSpace((_DELTA, Axis("wait", 1, 256, (1, 8, 64), integer=True),
                              Axis("share", 2.0 ** -4, 1.0, (0.5, 1.0)), _LEADER), _resend)),
    # the repeat request gated on the stale copy: retry R checks after a lost broadcast once
    # the worst listener's error is rho times delta (rho -> 0 is resend with share 1)
    Family("heard", HeardPredictive, ("delta", "wait"), options=(("retry", "RHO"),),
           metavars=("DELTA", "R"), hold=Hold.FIRST_ORDER, engineered=True,
           space=SearchSpace((_DELTA, Axis("wait", 1, 256, (2, 8), integer=True),
                              Axis("retry", 2.0 ** -4, 16.0, (0.5, 1.0, 2.0)), _LEADER),
                             _heard)),
)

_BY_NAME: dict[str, Family] = {f.name: f for f in REGISTRY}
if len(_BY_NAME) != len(REGISTRY):   # pragma: no cover - a registry edit's mistake
    raise RuntimeError("two trigger families of one name in the registry")


def get(name: str) -> Family:
    """The family called ``name``.

    Raises:
        UsageError: no family of that name (the message lists them).
    """
    try:
        return _BY_NAME[name]
    except (KeyError, TypeError):
        raise UsageError(f"unknown trigger family {name!r}; choose from "
                         f"{', '.join(_BY_NAME)}") from None


def names(**flags: bool) -> tuple[str, ...]:
    """The names of the families whose flags have the given values, in registry order.

    ``names(tuned=True)`` is ``TUNED_FAMILIES``, ``names(engineered=True)``
    ``ENGINEERED_FAMILIES``, ``names(teacher=True)`` the warm-start teachers,
    ``names(base=True)`` the threshold action's base rules.

    Raises:
        UsageError: a keyword that is not a flag of :class:`Family`.
    """
    known = ("swept", "tuned", "engineered", "teacher", "base")
    for key in flags:
        if key not in known:
            raise UsageError(f"names() takes the flags {', '.join(known)}, got {key!r}")
    return tuple(f.name for f in REGISTRY
                 if all(getattr(f, k) == bool(v) for k, v in flags.items()))


def sweep() -> tuple[str, ...]:
    """The default sweep in report order: the tuned families, then the other swept ones."""
    return names(tuned=True) + names(swept=True, tuned=False)
