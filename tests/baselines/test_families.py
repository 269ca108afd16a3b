"""The trigger-family registry: every entry consistent with its class, grammar and tuner."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from etc_envs.baselines import families, spec
from etc_envs.baselines.families import REGISTRY, Axis, Family, SearchSpace
from etc_envs.baselines.spec import POLICY_SPEC_HELP, parse_policy
from etc_envs.baselines.triggers import Predictive, TriggerPolicy, stack_policies
from etc_envs.experiments import tuning
from etc_envs.scenarios import make_scenario
from etc_envs.sim.links import Hold

NAMES = [f.name for f in REGISTRY]


@pytest.fixture(scope="module")
def scenario():
    return make_scenario("paper-sim-all")


def _grid_policies(scenario, family: Family) -> list[TriggerPolicy]:
    return [parse_policy(s) for s in tuning.family_grid(scenario, family.name)]


def _written(family: Family, policy: TriggerPolicy) -> str:
    """``policy`` written in its family's grammar from its attributes (not from its spec)."""
    items = [repr(float(getattr(policy, p))) for p in family.params]
    items += [f"{k}={float(getattr(policy, k))!r}" for k in family.keywords
              if getattr(policy, k, None) is not None]
    return family.name + (":" + ",".join(items) if items else "")


def _values(family: Family, policy: TriggerPolicy) -> dict[str, float | None]:
    names = family.params + family.keywords
    if family.name == "etc":
        return {**policy.params, "leader": policy.leader}   # type: ignore[attr-defined]
    return {n: getattr(policy, n) for n in names}


def test_the_help_is_the_public_contract_byte_for_byte():
    assert POLICY_SPEC_HELP == (
        "etc | etc:c0=..,c1=..[,rate=..][,leader=C] | periodic:PERIOD_S[,leader=P] | always | "
        "relative:SIGMA[,leader=C] | random:P | mixed:SIGMA,C0[,leader=C] | "
        "dynamic:SIGMA,BETA,THETA[,leader=C] | predictive:DELTA[,leader=C] | "
        "filtered:DELTA,TAU[,hyst=H][,leader=C] | slotted:DELTA,P[,leader=C] | "
        "backoff:DELTA,W[,leader=C] | resend:DELTA,R[,share=Q][,leader=C] | "
        "heard:DELTA,R[,retry=RHO][,leader=C] | "
        "lookahead:H[,price=L][,futures=K][,links=acks]:BASE | "
        "PATH.zip (a saved SB3 model) | pretrained[:NAME] (a shipped model)")
    for family in REGISTRY:
        assert family.help in POLICY_SPEC_HELP


def test_the_tuner_lists_are_the_registry_flags_and_keep_their_order():
    # the order is what every report and shipped table was written in
    assert tuning.FAMILIES == ("etc", "periodic", "mixed", "dynamic", "predictive",
                               "relative", "random")
    assert tuning.TUNED_FAMILIES == ("etc", "periodic", "mixed", "dynamic", "predictive")
    assert tuning.ENGINEERED_FAMILIES == ("filtered", "slotted", "backoff", "resend",
                                           "heard")
    assert tuning.BEST_FAMILIES == tuning.TUNED_FAMILIES + tuning.ENGINEERED_FAMILIES
    assert families.names(teacher=True) == ("etc", "periodic", "mixed", "dynamic")
    assert set(families.names(base=True)) == {"predictive", "mixed", "resend"}
    assert families.sweep() == tuning.FAMILIES
    with pytest.raises(ValueError, match="flags"):
        families.names(bogus=True)
    with pytest.raises(ValueError, match="unknown trigger family 'nope'"):
        families.get("nope")


@pytest.mark.parametrize("name", NAMES)
def test_each_entry_agrees_with_its_class(name):
    family = families.get(name)
    assert issubclass(family.cls, TriggerPolicy)
    assert family.hold == family.cls.hold          # None, or the hold the rule needs
    assert family.hold is None or isinstance(family.hold, Hold)
    assert family.stackable == family.cls.stackable
    assert family.base == callable(getattr(family.cls, "rule", None))
    if family.tuned:
        assert family.swept
    if family.engineered:
        assert not family.swept
    if family.teacher:   # a binary policy broadcasts positions only: the zero-order hold
        assert family.tuned and family.hold is None
    # a family with a help of its own is one spec.py parses with a grammar of its own
    assert bool(family.syntax) == (name in spec._OWN_GRAMMAR)
    assert len(family.labels) in (0, len(family.params))
    assert len(family.metavars) in (0, len(family.params))


@pytest.mark.parametrize("name", NAMES)
def test_every_family_parses_from_its_grammar_and_round_trips(name, scenario):
    family = families.get(name)
    policies = _grid_policies(scenario, family)
    assert policies
    for policy in policies[:: max(1, len(policies) // 7)]:
        assert type(policy) is family.cls
        again = parse_policy(policy.spec)
        assert again.spec == policy.spec and _values(family, again) == _values(family, policy)
        if family.name != "etc":   # etc's keywords have spec.py's own grammar
            written = parse_policy(_written(family, policy))
            assert _values(family, written) == _values(family, policy), _written(family, policy)


@pytest.mark.parametrize("name", NAMES)
def test_the_search_space_names_the_tuned_parameters(name, scenario):
    family = families.get(name)
    space = tuning.family_space(scenario, name)
    assert [p.name for p in space.params] == [a.name for a in family.space.axes]
    assert len(set(p.name for p in space.params)) == len(space.params)
    assert ("leader" in [p.name for p in space.params]) == (family.leader is not None)
    for p in space.params:
        assert 0 < p.lo <= min(p.start) and max(p.start) <= p.hi
    assert space.refine == (len(space.params) > 0 and name != "random")
    # every point of the grid is the family's, and a family's grid stacks as one batch
    policies = _grid_policies(scenario, family)
    if family.stackable:
        stacked = stack_policies(policies[:2], repeats=1)
        assert stacked.spec.startswith(f"stack[{name}")


def test_the_search_space_is_scaled_by_the_scenario(scenario):
    other = dataclasses.replace(scenario, c0=2 * scenario.c0, c1=2 * scenario.c1)
    one, two = (parse_policy(tuning.family_grid(sc, "predictive")[0])
                for sc in (scenario, other))
    np.testing.assert_allclose(two.delta, 2 * one.delta, rtol=1e-5)
    coarse = scenario.with_params(dt=2 * scenario.dt)
    one, two = (parse_policy(tuning.family_grid(sc, "periodic")[0])
                for sc in (scenario, coarse))
    np.testing.assert_allclose(two.period, 2 * one.period, rtol=1e-5)


@pytest.mark.parametrize("spec_, words", [
    ("relative:0.1,leader=1,leader=2", ["given twice", "takes 1 parameter"]),
    ("random:0.1,leader=1", ["bad random parameter 'leader'", "takes 1 parameter"]),
    ("dynamic:1,1,1,lead=1", ["bad dynamic parameter 'lead'", "takes 3 parameters"]),
    ("mixed:leader=1,0.1", ["takes 2 parameters"]),
    ("predictive", ["needs an argument", "takes 1 parameter"]),
    ("periodic:0.1,hyst=0.2", ["bad periodic parameter 'hyst'"]),
])
def test_the_default_grammar_says_what_is_wrong(spec_, words):
    with pytest.raises(ValueError) as info:
        parse_policy(spec_)
    assert all(w in str(info.value) for w in words), str(info.value)


def test_keywords_take_any_order_and_spaces():
    a = parse_policy("relative: 0.1 , leader = 2")
    assert a.spec == "relative:0.1,leader=2.0"
    assert parse_policy("filtered:0.01,0.05,leader=0.002,hyst=0.3").spec == \
        parse_policy("filtered:0.01,0.05,hyst=0.3,leader=0.002").spec


def test_a_new_entry_is_all_the_grammar_and_the_tuner_need(monkeypatch, scenario):
    """A toy family registered at run time parses, and the tuner searches its space."""
    toy = Family("toy", Predictive, ("delta",), hold=Hold.FIRST_ORDER, engineered=True,
                 space=SearchSpace((Axis("level", 2.0 ** -4, 4.0, (1 / 4, 1.0)),),
                                   lambda s, v: f"toy:{v['level'] * s.a:.6g}"))
    monkeypatch.setitem(families._BY_NAME, "toy", toy)
    monkeypatch.setattr(families, "REGISTRY", (*REGISTRY, toy))
    policy = parse_policy("toy:0.01,leader=0.002")
    assert type(policy) is Predictive and policy.delta == 0.01 and policy.leader == 0.002
    a = scenario.c0 + scenario.c1
    assert tuning.family_grid(scenario, "toy") == [f"toy:{0.25 * a:.6g}", f"toy:{a:.6g}"]
