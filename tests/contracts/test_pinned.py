"""Fixed-seed ``evaluate`` results pinned across scenarios, links, noise and policies.

The numbers in ``tests/data/pinned_evaluate.json`` were produced by this module's
``generate()``: first on main at 227a3d2, before the benchmark and refactoring work; re-pinned
once for issue 15, whose two intended changes move them: ``evaluate`` seeds every episode
from its own ``SeedSequence`` child (nested held-out sets), and a first-order-hold message
carries the velocity applied from the broadcast on. Every later change must leave them
unchanged (to 1e-9 relative: the same machine gives them bit for bit,
another CPU may round the last bits differently). Regenerate them only for a change that is
*meant* to change behaviour, and say so in the commit:
``python -m tests.contracts.test_pinned --regenerate``.
"""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest

from etc_envs.baselines.spec import parse_policy
from etc_envs.experiments.metrics import evaluate
from etc_envs.scenarios import make_scenario

# qualified, not `from paths import`: `python -m tests.contracts.test_pinned --regenerate` runs
# this file without the conftest that puts tests/ on sys.path
from tests.paths import DATA as DATA_DIR

DATA = DATA_DIR / "pinned_evaluate.json"
#: keys of the evaluate JSON compared (every one that existed at 227a3d2 and is numeric)
KEYS = ("mean_disagreement", "final_disagreement", "events_total", "events_per_agent_per_s",
        "events_per_agent", "forced_events", "min_inter_event_time", "bound_violations",
        "return", "threshold_respected", "finite", "messages_sent", "messages_dropped",
        "messages_delivered")


def _cases():
    """(name, scenario, policy spec, evaluate kwargs) of every pinned case."""
    psa = make_scenario("paper-sim-all", horizon=3.0)
    psp = make_scenario("paper-sim-partial", horizon=3.0)
    exp = make_scenario("paper-experiment", horizon=5.0)
    dag = make_scenario("random-dag", n=8, topology_seed=3, horizon=4.0)
    cases = []
    for spec in ("etc", "always", "periodic:0.05", "relative:0.1", "random:0.5",
                 "etc:c0=0.04,c1=0.02,rate=0.5"):
        cases.append((f"paper-sim-all/{spec}", psa, spec, {}))
    cases += [
        ("paper-sim-partial/etc", psp, "etc", {}),
        ("paper-sim-partial/etc/safety", psp, "etc:c0=0.08,c1=0.08", {"safety_threshold": 0.05}),
        ("paper-sim-partial/etc/loss0.3-delay3-random", psp.with_links(
            loss=0.3, delay=3, delay_mode="random"), "etc", {}),
        ("paper-sim-partial/periodic/first_order", psp.with_links(hold="first_order"),
         "periodic:0.05", {}),
        ("paper-experiment/etc", exp, "etc", {}),
        ("paper-experiment/robot", exp.with_robot(lag=0.1, position_noise=0.5), "etc", {}),
        ("random-dag/etc", dag, "etc", {}),
        ("random-dag/relative/randomized", make_scenario(
            "random-dag", n=8, topology_seed=3, horizon=4.0,
            randomize={"weights": (0.5, 5.0), "loss": (0.0, 0.3), "noise": (0.0, 0.01)}),
         "relative:0.1", {}),
        ("random-dag/random/noise", dag.with_robot(control_period=0.05, position_noise=0.01),
         "random:0.3", {}),
    ]
    return cases


def _result(scenario, spec, kwargs) -> dict:
    res = evaluate(scenario, parse_policy(spec), episodes=3, seed=7, price=0.01, **kwargs)
    return {key: res[key] for key in KEYS}


def generate() -> dict:
    """The pinned results, computed afresh."""
    return {name: _result(sc, spec, kw) for name, sc, spec, kw in _cases()}


_PINNED = json.loads(DATA.read_text()) if DATA.is_file() else {}


@pytest.mark.parametrize("name,scenario,spec,kwargs", _cases(), ids=[c[0] for c in _cases()])
def test_pinned_evaluate(name, scenario, spec, kwargs):
    expected = _PINNED[name]
    got = _result(scenario, spec, kwargs)
    for key in KEYS:
        want, have = expected[key], got[key]
        if isinstance(want, float):
            assert have == pytest.approx(want, rel=1e-9, abs=1e-12), (name, key)
        elif isinstance(want, list):
            np.testing.assert_array_equal(have, want, err_msg=f"{name} {key}")
        else:
            assert have == want, (name, key)


if __name__ == "__main__":
    if "--regenerate" in sys.argv:
        DATA.write_text(json.dumps(generate(), indent=1) + "\n")
        print(f"wrote {DATA}")
