"""The link hold (:class:`etc_envs.sim.links.Hold`): one type, one parser, one binding.

Issue 28 item 1: ``zero`` / ``first_order`` (and the command line's ``zero-order`` /
``first-order``) were validated in six places; :meth:`Hold.parse` is now the only one, and
:func:`etc_envs.experiments.metrics.bind` the only place a policy's hold re-binds a scenario.
"""

from __future__ import annotations

import json

import pytest

from etc_envs.actions import ThresholdRule
from etc_envs.baselines import PaperETC, Predictive
from etc_envs.baselines.learned import LearnedTrigger
from etc_envs.checks import UsageError
from etc_envs.experiments.metrics import bind
from etc_envs.scenarios import SCENARIO_NAMES, make_scenario
from etc_envs.sim.links import Hold, HoldMode, LinkConfig
from etc_envs.task import TaskSpec
from etc_envs.training import Config

PRETRAINED = "etc_envs/baselines/pretrained/ppo_trigger.zip"

#: Every registered scenario's fingerprint (as it is, and on each hold), computed with the
#: code before ``Hold`` existed: the hold reaches the definition as the same plain str
#: (``bursty-team``'s, registered later, with the code that added it).
FINGERPRINTS = {
    'bursty-team':
        'a5c66afe5331ca0eace85f3363a854f733c08876bf81ecae61868b11e3738d53',
    'bursty-team|first_order':
        'a6935a7659f5078cf47936bd8ca68487d416c804e4a731f1f17283872339e265',
    'bursty-team|zero':
        'a5c66afe5331ca0eace85f3363a854f733c08876bf81ecae61868b11e3738d53',
    'large-dag':
        '0e1af37f433e56f8243f1566b8d6814bd79f2338b51e373d3d358b4228d221fa',
    'large-dag|first_order':
        'f7dfc3a89c570a766f90ef85ee8456078e3f758981f4fb06b85d55d0da0210f9',
    'large-dag|zero':
        '0e1af37f433e56f8243f1566b8d6814bd79f2338b51e373d3d358b4228d221fa',
    'lossy-team':
        '9d345d176b45c976472270d2361c8618e04e0815cfa4763b983391195c105c6a',
    'lossy-team|first_order':
        'cd16b854b0df728b15c68dc6fa578bf76159409341153b74f88a0f7012bb81c4',
    'lossy-team|zero':
        '9d345d176b45c976472270d2361c8618e04e0815cfa4763b983391195c105c6a',
    'noisy-sensing':
        '1d798ce442e431f1f293fde5420565d0efa8b5362ec9f95e62a83344f882821a',
    'noisy-sensing|first_order':
        '7426bf87789586c352cdff80144f66b98bb87df4c7009acc6cd051f3890b9ace',
    'noisy-sensing|zero':
        '1d798ce442e431f1f293fde5420565d0efa8b5362ec9f95e62a83344f882821a',
    'noisy-team':
        '693930ada5ea46a11c7bfe6dec5ea94dfab60b775db610e522b0f690a637d8c0',
    'noisy-team|first_order':
        'b7ff9838ba04f3b62577b08d13e7b635f3f9485d2b17ccb517d95ea5b95aa30d',
    'noisy-team|zero':
        '693930ada5ea46a11c7bfe6dec5ea94dfab60b775db610e522b0f690a637d8c0',
    'paper-experiment':
        'fc2b255182180cb951d821ad5f60754e458244a29d721572b560c52f54a88b94',
    'paper-experiment|first_order':
        '1986b39afced9450722708f47f4889a7b0a703a398e4b49d9ddb21e4fd91f1f5',
    'paper-experiment|zero':
        'fc2b255182180cb951d821ad5f60754e458244a29d721572b560c52f54a88b94',
    'paper-sim-all':
        '4e670cb75e6c69a1f240b2eb243b0c4891774f4fe1a4dbad7b26a61f35f6b2ad',
    'paper-sim-all-ff':
        '20fdd63221fe4591f1f50589f4c0f8baf3f11e77824291f96c1af244467ded1c',
    'paper-sim-all-ff|first_order':
        '354626c79a6282ca67872cb58c5f06a226e6b9d224d33d62deb3fae745340fe9',
    'paper-sim-all-ff|zero':
        '20fdd63221fe4591f1f50589f4c0f8baf3f11e77824291f96c1af244467ded1c',
    'paper-sim-all|first_order':
        'ddc456c2eff8e0816390a83908583c4af64ff2efc4ab39a2a1254663cac20691',
    'paper-sim-all|zero':
        '4e670cb75e6c69a1f240b2eb243b0c4891774f4fe1a4dbad7b26a61f35f6b2ad',
    'paper-sim-partial':
        '53e034c8b141e4ece2608220b5f99eeffcee77528e967754470a7101fadc9a39',
    'paper-sim-partial|first_order':
        'f562d020287e72210ff8ac21e161653c627c7c08640040766843fd4d9baf3798',
    'paper-sim-partial|zero':
        '53e034c8b141e4ece2608220b5f99eeffcee77528e967754470a7101fadc9a39',
    'random-dag':
        '273e7a75d604dc5f0faaa1402ebe9f00eb591f11d32e93ac2cd79a23bbe17d3e',
    'random-dag|first_order':
        '2d7e101dd67ad9f6777e59d15467c7f4b3cf582bc9554ad09acdf69e9b505385',
    'random-dag|zero':
        '273e7a75d604dc5f0faaa1402ebe9f00eb591f11d32e93ac2cd79a23bbe17d3e',
    'stop-and-go':
        '96ca21102efc91dc7cbeb29bdb92d163105d55736033f1149726d19581b72b27',
    'stop-and-go|first_order':
        '2ee359b2447c89aec92eb4e3def3fbb62b949c68115549e4315ffe40bfb903e3',
    'stop-and-go|zero':
        '96ca21102efc91dc7cbeb29bdb92d163105d55736033f1149726d19581b72b27',
}


@pytest.mark.parametrize(("value", "hold"), [
    ("zero", Hold.ZERO), ("first_order", Hold.FIRST_ORDER),
    ("zero-order", Hold.ZERO), ("first-order", Hold.FIRST_ORDER),
    (Hold.ZERO, Hold.ZERO), (Hold.FIRST_ORDER, Hold.FIRST_ORDER)])
def test_parse_accepts_each_spelling_and_the_enum(value, hold):
    assert Hold.parse(value) is hold


@pytest.mark.parametrize("bad", ["", "first", "First_Order", "zero order", "FIRST-ORDER",
                                 None, 0, 1, True, b"zero", ["zero"]])
def test_parse_refuses_anything_else_naming_the_accepted_values(bad):
    with pytest.raises(UsageError) as info:
        Hold.parse(bad, what="--hold")
    text = str(info.value)
    assert text.startswith("--hold must be one of ")
    for accepted in ("'zero'", "'first_order'", "'zero-order'", "'first-order'"):
        assert accepted in text
    assert isinstance(info.value, ValueError)


def test_the_enum_equals_its_strings_and_writes_them():
    assert Hold.ZERO == "zero" and Hold.FIRST_ORDER == "first_order"
    assert [h.value for h in Hold] == ["zero", "first_order"]
    assert json.dumps({"hold": Hold.FIRST_ORDER}) == '{"hold": "first_order"}'
    assert {Hold.ZERO: 1}["zero"] == 1   # hashes as its str
    assert HoldMode.__args__ == ("zero", "first_order")   # the alias stays


@pytest.mark.parametrize("hold", ["zero", "first_order", "zero-order", "first-order",
                                  Hold.ZERO, Hold.FIRST_ORDER])
def test_the_settings_store_the_plain_str(hold):
    value = Hold.parse(hold).value
    links = LinkConfig(hold=hold)
    assert type(links.hold) is str and links.hold == value
    assert repr(links) == repr(LinkConfig(hold=value))   # the snapshot identity reads it
    rule = ThresholdRule(0.01, 0.01, hold=hold)
    assert type(rule.hold) is str and rule.hold == value
    task = TaskSpec(make_scenario("paper-sim-all"), hold=hold)
    assert type(task.hold) is str and task.hold == value
    assert task.scenario.hold == value


def test_every_validation_says_what_it_checked():
    with pytest.raises(UsageError, match="^hold must be one of 'zero'"):
        LinkConfig(hold="second_order")
    with pytest.raises(UsageError, match="^hold must be one of 'zero'"):
        TaskSpec(make_scenario("paper-sim-all"), hold="second_order")
    with pytest.raises(UsageError, match=r"^hold \(or None\) must be one of 'zero'"):
        ThresholdRule(0.01, 0.01, hold="second_order")
    with pytest.raises(UsageError, match="^--hold must be one of 'zero'"):
        Config(hold="second-order")
    assert Config(hold="first-order").hold == "first-order"   # config.json keeps the spelling


def test_every_registered_scenario_keeps_its_fingerprint():
    got = {}
    for name in SCENARIO_NAMES:
        scenario = make_scenario(name)
        got[name] = scenario.fingerprint
        for hold in ("zero", "first_order"):
            got[f"{name}|{hold}"] = scenario.with_links(hold=hold).fingerprint
            assert scenario.with_links(hold=Hold(hold)).fingerprint == got[f"{name}|{hold}"]
    assert got == FINGERPRINTS


def test_bind_switches_a_first_order_policy_and_leaves_a_zero_hold_one():
    zero = make_scenario("paper-sim-all")
    assert zero.hold == "zero"
    learned = LearnedTrigger(PRETRAINED)   # a threshold policy trained on the first-order hold
    policy, scenario = bind(learned, zero)
    assert policy is not learned and policy.base is not None   # its base rule is bound
    assert policy.hold == "first_order" and scenario.hold == "first_order"
    assert scenario.with_links(hold="zero").fingerprint == zero.fingerprint

    held = ThresholdRule(0.01, 0.01, hold="zero")
    policy, scenario = bind(learned, zero, base=held)   # --base: a zero-hold rule
    assert policy.base is held and policy.hold == "zero" and scenario is zero
    _, scenario = bind(learned, zero.with_links(hold="first_order"), base=held)
    assert scenario.hold == "zero" and scenario.fingerprint == zero.fingerprint

    predictive = Predictive(0.01)   # an analytic first-order rule: no base to bind
    policy, scenario = bind(predictive, zero)
    assert policy is predictive and scenario.hold == "first_order"
    etc = PaperETC()   # no hold of its own: the scenario as it is
    assert bind(etc, zero) == (etc, zero)
    first = zero.with_links(hold="first_order")
    assert bind(etc, first)[1] is first


def test_the_cli_binds_through_bind_and_leaves_an_analytic_rule_where_it_is_put():
    import argparse

    from etc_envs.cli import _bound

    zero = make_scenario("paper-sim-all")
    policy, scenario = _bound(LearnedTrigger(PRETRAINED), zero, argparse.Namespace(base=None))
    assert policy.base is not None and scenario.hold == "first_order"
    held = ThresholdRule(0.01, 0.01, hold="zero")
    policy, scenario = _bound(LearnedTrigger(PRETRAINED), zero, argparse.Namespace(base=held))
    assert policy.base is held and scenario is zero
    predictive = Predictive(0.01)   # the CLI runs it on the hold asked for (and it says so)
    assert _bound(predictive, zero, argparse.Namespace(base=None)) == (predictive, zero)
