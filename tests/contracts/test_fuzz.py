"""Hypothesis fuzzing of every user input: topology JSON, policy specs, CLI arguments, env kwargs.

The contract (issue 4, "Reliability"): bad input gives a clean ``ValueError`` (envs: also
``TypeError`` naming the argument) or, on the command line, exit status 2 with one line
``etc-envs: error: ...`` -- never a crash inside numpy, a ``KeyError``/``IndexError``, a
traceback or a ``RuntimeWarning``.
"""

from __future__ import annotations

import contextlib
import io
import json
import math
import warnings

import gymnasium as gym
import numpy as np
import pytest
from hypothesis import HealthCheck, given, note, settings
from hypothesis import strategies as st

import etc_envs  # noqa: F401 - registers the Gymnasium ids
from etc_envs import analysis
from etc_envs.baselines.spec import parse_policy
from etc_envs.baselines.triggers import PaperETC, TriggerPolicy
from etc_envs.cli import main
from etc_envs.envs import LeaderFollowerVectorEnv, env, parallel_env, raw_env
from etc_envs.observation import observe
from etc_envs.scenarios import SCENARIO_NAMES, make_scenario
from etc_envs.sim.core import Simulator
from etc_envs.sim.dynamics import make_dynamics
from etc_envs.sim.references import make_reference
from etc_envs.topology import Topology, paper_experiment

FAST = settings(deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                      HealthCheck.function_scoped_fixture])


@contextlib.contextmanager
def strict_warnings():
    """Every warning is an error (numpy overflow / invalid value included)."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


# ------------------------------------------------------------------ (a) topology JSON
json_scalars = (st.none() | st.booleans() | st.integers() | st.integers(-10**400, 10**400)
                | st.floats(allow_nan=True, allow_infinity=True) | st.text(max_size=8))
json_values = st.recursive(
    json_scalars,
    lambda kids: st.lists(kids, max_size=5) | st.dictionaries(st.text(max_size=6), kids,
                                                              max_size=5),
    max_leaves=25)

weird = st.sampled_from([None, True, False, "1", "", [], {}, [1], 1.5, -1, 0, 10**400,
                         -(10**400), math.nan, math.inf, -math.inf, 2**63, 1e308])
robot_id = st.integers(-1, 7) | weird
weight = (st.floats(allow_nan=True, allow_infinity=True) | st.integers(-5, 10**30)
          | st.sampled_from([1e-320, 1e12, 1e13, 1e300, 10**400, 0, -0.0]) | weird)
edge = (st.tuples(robot_id, robot_id, weight).map(list)
        | st.lists(robot_id | weight, max_size=5) | weird)
near_valid = st.fixed_dictionaries(
    {"robots": st.integers(-2, 7) | weird,
     "edges": st.lists(edge, max_size=8) | weird,
     "alpha": st.floats(allow_nan=True, allow_infinity=True) | weight,
     "leader_links": st.lists(robot_id, max_size=5) | weird},
    optional={"name": st.text(max_size=5) | weird, "extra": json_scalars})


def _check_topology(make) -> None:
    with strict_warnings():
        try:
            topo = make()
        except ValueError as exc:
            assert str(exc)
            return
        assert isinstance(topo, Topology)
        h = topo.pinned_laplacian
        assert np.isfinite(h).all()
        cert = analysis.certificate(h)  # derived math stays finite
        assert np.isfinite(cert.mu) and np.isfinite(cert.factor)
        assert Topology.from_json(topo.to_json()) == topo


@settings(FAST, max_examples=250)
@given(json_values)
def test_topology_from_arbitrary_json(value):
    _check_topology(lambda: Topology.from_dict(value))
    _check_topology(lambda: Topology.from_json(json.dumps(value)))  # NaN/Infinity tokens too


@settings(FAST, max_examples=300)
@given(near_valid, st.sets(st.sampled_from(["robots", "edges", "alpha", "leader_links"]),
                           max_size=1))
def test_topology_from_near_valid_dicts(d, drop):
    d = {k: v for k, v in d.items() if k not in drop}
    note(repr(d))
    _check_topology(lambda: Topology.from_dict(d))
    try:
        text = json.dumps(d)
    except (TypeError, ValueError):  # tuples only; everything here is JSON-able
        return
    _check_topology(lambda: Topology.from_json(text))


@settings(FAST, max_examples=150)
@given(st.text(max_size=40) | st.binary(max_size=20)
       | st.sampled_from(["[" * 5000 + "]" * 5000, '{"robots": 1e999}', "NaN", "{}", "1" * 5000,
                          '{"robots": 99999999, "edges": [], "alpha": 1, "leader_links": [1]}',
                          '{"robots": 2, "edges": [[1, 2, 1e308]], "alpha": 1e308, '
                          '"leader_links": [1]}']))
def test_topology_from_json_text(text):
    _check_topology(lambda: Topology.from_json(text))


# ------------------------------------------------------------------ (b) policy specs
def _num_text():
    return (st.floats(allow_nan=True, allow_infinity=True).map(repr)
            | st.integers(-10**30, 10**30).map(str)
            | st.sampled_from(["1e-320", "1e308", "1.7e308", "-0", "nan", "inf", "-inf", "",
                               "0", "1e400", "0x10", "1_0", " 2 ", "0.5", "0.999999", "1"]))


etc_items = st.lists(
    st.tuples(st.sampled_from(["c0", "c1", "rate", "bogus", "", "C0"]), st.sampled_from(["=", ""]),
              _num_text()).map("".join), max_size=4).map(",".join)
policy_specs = (
    st.text(max_size=20)
    | st.builds(lambda kind, arg: f"{kind}:{arg}",
                st.sampled_from(["periodic", "relative", "random", "always", "etc", "ETC"]),
                _num_text())
    | etc_items.map(lambda s: f"etc:{s}")
    | st.sampled_from(["etc", "always", " etc ", "etc:", "always:", "periodic:", "random:1",
                       "missing.zip", "periodic:0.05:1"]))

_POLICY_SCENARIO = make_scenario("paper-experiment", horizon=0.05)


@settings(FAST, max_examples=300)
@given(policy_specs)
def test_policy_specs_parse_or_value_error(spec):
    with strict_warnings():
        try:
            policy = parse_policy(spec)
        except ValueError as exc:
            assert str(exc)
            return
        assert isinstance(policy, TriggerPolicy)
        assert parse_policy(policy.spec).spec == policy.spec  # the spec rebuilds it
        sim = _POLICY_SCENARIO.make_simulator(seed=0)
        for _ in range(3):
            send = np.asarray(policy(sim))
            assert send.shape == (1, sim.n + 1) and send.dtype == bool
            result = sim.step(send)
            assert np.isfinite(result.disagreement).all()
            assert np.isfinite(observe(sim)).all()
            assert np.isfinite(sim.x).all()


# ------------------------------------------------------------------ (c) CLI arguments
GOOD_TOPOLOGY = paper_experiment().to_json()
TOPOLOGY_FILES = {"good.json": GOOD_TOPOLOGY, "bad.json": '{"robots": 2, "edges": [[1, 9, 1]]}',
                  "junk.json": "\x00\xffnot json",
                  "dup.json": '{"robots": 2, "edges": [[1, 2, 1]], "alpha": 1, "alpha": 2, '
                              '"leader_links": [1]}',
                  "digits.json": '{"robots": 1' + "0" * 5000 + ', "edges": [], "alpha": 1, '
                                 '"leader_links": [1]}'}


# flag: (valid values, invalid values); None as a value means a flag without a value
SCENARIO_FLAGS = {
    "--scenario": (list(SCENARIO_NAMES), ["nope", "", "PAPER-SIM-ALL"]),
    # a valid run always has a tiny horizon (the default one is drawn first, below)
    # (no huge finite horizon: that is a valid, endless run; see test_reliability.py)
    # 1e9 s and 1e300 s: beyond the one horizon limit of every scenario (1e7 steps)
    "--horizon": (["0.02", "0.05"], ["0", "-1", "nan", "inf", "1e-9", "x", "1e999", "",
                                     "1e9", "1e300"]),
    "--topology": (["good.json"], ["bad.json", "junk.json", "missing.json", "", ".",
                                   "dup.json", "digits.json", "good.json/x.json"]),
    "--scenario-arg": (["n=3", "n=2", "alpha=1.5", "max_speed=0.2", "edge_prob=0.5"],
                ["n=0", "n=x", "alpha=1e308", "alpha=-1", "bogus=1", "=", "topology_seed=-1",
                 "max_speed=1e308", "edge_prob=2", "n=1e999", "n=99999999999999999999",
                 "alpha=1e-300"]),
    "--json": ([None], []),
}
RUN_FLAGS = {
    "--policy": (["etc", "periodic:0.01", "always", "random:0.5", "relative:0.5",
                  "etc:c0=0.5,c1=0", "periodic:1e308", "relative:1e308", "random:0"],
                 ["etc:c0=1e308,c1=1e308", "bogus", "x.zip", "etc:c0=0", "random:1", ""]),
    "--seed": (["0", "7", "99999999999999999999"], ["-1", "x", "1.5"]),
    "--price": (["0", "0.1", "1e308"], ["-1", "nan", "x"]),
    "--safety-threshold": (["0.5", "1e-300"], ["0", "x", "-1"]),
    "--loss": (["0", "0.3"], ["1", "-0.1", "nan"]),
    "--delay": (["0", "1", "3"], ["-1", "x", "100000000"]),
    "--delay-mode": (["fixed", "random"], ["bogus"]),
    "--hold": (["zero", "first_order"], ["x"]),
}
COMMANDS = {
    "info": SCENARIO_FLAGS,
    "evaluate": {**SCENARIO_FLAGS, **RUN_FLAGS,
                 "--episodes": (["1", "2"], ["0", "-3", "x"])},
    "simulate": {**SCENARIO_FLAGS, **RUN_FLAGS,
                 "--plot": (["out.png"], ["out.txt", "missing_dir/sub/x.png", ".",
                                          "good.json/x.png"]),
                 "--animation": ([], ["out.txt", ".", "good.json/x.gif"])},
    "plot episode": {**SCENARIO_FLAGS, "--out": (["ep.gif"], ["ep.txt", ".", "good.json/x.gif"]),
                     "--fps": (["5"], ["0", "x"]),
                     "--max-frames": (["2"], ["0", "-1"])},
    # plot paper runs the paper scenarios in full: only its errors are fuzzed here
    "plot paper": {"--horizon-scale": ([], ["0", "-1", "nan", "x"]),
                   "--out": ([], [None, "/dev/null/x"]), "--bogus": ([], [None])},
}


@st.composite
def cli_argv(draw):
    """A subcommand with valid flags, and, half the time, garbage in one or more of them."""
    if draw(st.integers(0, 9)) == 0:  # free-form garbage
        words = st.text(max_size=10) | st.sampled_from(
            ["info", "evaluate", "simulate", "plot", "--scenario", "paper-experiment", "x",
             "", "-", "--json", "nan", "-h", "--he"])
        return draw(st.lists(words, max_size=6))
    command = draw(st.sampled_from(sorted(COMMANDS)))
    flags = COMMANDS[command]
    argv = command.split()
    if "--horizon" in flags:
        argv += ["--horizon", draw(st.sampled_from(flags["--horizon"][0]))]
    if "--max-frames" in flags:
        argv += ["--max-frames", "2"]
    chosen = draw(st.lists(st.sampled_from(sorted(flags)), unique=True, max_size=len(flags)))
    if "--scenario" in flags and "--scenario" not in chosen and draw(st.integers(0, 9)):
        chosen.insert(0, "--scenario")
    bad = draw(st.sets(st.sampled_from(sorted(flags)), max_size=2)) if draw(st.booleans()) \
        else set()
    for flag in chosen + sorted(bad):
        valid, invalid = flags[flag]
        pool = invalid if flag in bad and invalid else valid
        if not pool:
            continue
        value = draw(st.sampled_from(pool))
        argv += [flag] if value is None else [flag, value]
    return argv


def _run_cli(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            rc = main(argv)
        except SystemExit as exc:  # only --help and its abbreviations exit from argparse
            assert exc.code == 0 and any(a.startswith("-h") or a.startswith("--h")
                                         for a in argv), argv
            rc = None
    return rc, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def cli_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli_fuzz")
    for name, text in TOPOLOGY_FILES.items():
        (d / name).write_text(text, encoding="utf-8", errors="surrogateescape")
    return d


@settings(FAST, max_examples=150)
@given(cli_argv())
def test_cli_exits_cleanly(cli_dir, argv):
    note(repr(argv))
    with contextlib.chdir(cli_dir), warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        rc, out, err = _run_cli(argv)
    if rc is None:
        return
    assert rc in (0, 2), (argv, rc, err)
    assert "Traceback" not in err
    if rc == 2:
        lines = err.splitlines()
        assert len(lines) == 1 and lines[0].startswith("etc-envs: error: "), (argv, err)
        assert len(lines[0]) > len("etc-envs: error: ")
    elif "--json" in argv:
        assert isinstance(json.loads(out), dict)


# ------------------------------------------------------------------ (d) env kwargs
ENV_VALUES = {
    "scenario": ["paper-sim-partial", "paper-experiment", "random-dag", "nope", 3, None],
    "price": [0.0, 0.01, 1e308, -1.0, math.nan, math.inf, "abc", None, True, 10**400,
              np.float32(0.5)],
    "horizon": [0.02, 0.05, np.float64(0.03), 0.0, -1.0, math.nan, "abc", True, [1], 10**400],
    "safety_threshold": [None, 0.5, 0.0, -1.0, math.inf, "x", True],
    "render_mode": [None, "rgb_array", "bogus", 3, []],
    "reward": ["team", "local", "bogus", None, []],
    "topology": [None, paper_experiment(), "x", 3],
    "scenario_kwargs": [None, {}, {"n": 3}, {"n": "x"}, {"n": 2.5}, {"alpha": -1.0},
                        {"max_speed": math.nan}, {"topology_seed": "x"}, {"bogus": 1},
                        {1: 2}, "abc"],
    "bogus": [1],
    "num_envs": [2],
}
env_kwargs = st.fixed_dictionaries(
    {"horizon": st.sampled_from(ENV_VALUES["horizon"])},  # keep every valid episode tiny
    optional={k: st.sampled_from(v) for k, v in ENV_VALUES.items() if k != "horizon"})


def _check_env_error(exc: Exception, kw: dict) -> None:
    assert isinstance(exc, ValueError | TypeError), repr(exc)
    msg = str(exc)
    assert any(key in msg for key in kw), (kw, msg)


@settings(FAST, max_examples=120)
@given(env_kwargs, st.booleans())
def test_env_kwargs(kw, use_gym):
    note(repr(kw))
    if use_gym:
        kw.pop("reward", None)  # the Gym env has one (team) reward
        if not isinstance(kw.get("render_mode"), str | None):
            kw.pop("render_mode")  # gym.make itself calls render_mode.endswith
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        warnings.filterwarnings("ignore", message=".*render_mode.*")  # gym.make's own warning
        try:
            if use_gym:
                e = gym.make("etc_envs/LeaderFollower-v0", **kw)
            else:
                e = parallel_env(**kw)
        except Exception as exc:  # noqa: BLE001 - the type is the assertion
            _check_env_error(exc, kw)
            return
        assert "bogus" not in kw and "num_envs" not in kw, "unknown kwarg accepted"
        if use_gym:
            obs, _ = e.reset(seed=0)
            obs, reward, term, trunc, _ = e.step(e.action_space.sample())
            assert np.isfinite(obs).all() and np.isfinite(reward)
        else:
            obs, _ = e.reset(seed=0)
            obs, rewards, *_ = e.step({a: 1 for a in e.agents})
            assert all(np.isfinite(o).all() for o in obs.values())
            assert all(np.isfinite(r) for r in rewards.values())
        if kw.get("render_mode") == "rgb_array":
            assert e.render().ndim == 3
        e.close()


# ------------------------------------------------------------------ unknown kwargs
def _sim_args():
    sc = make_scenario("paper-experiment", horizon=0.05)
    return (sc.topology, sc.reference_factory(1), sc.threshold), {"params": sc.params}


@pytest.mark.parametrize("build", [
    lambda: parallel_env(bogus=1),
    lambda: raw_env(bogus=1),
    lambda: env(bogus=1),
    lambda: gym.make("etc_envs/LeaderFollower-v0", bogus=1),
    lambda: gym.make("etc_envs:etc_envs/LeaderFollower-v0", bogus=1),
    lambda: gym.make_vec("etc_envs/LeaderFollower-v0", num_envs=2,
                         vectorization_mode="vector_entry_point", bogus=1),
    lambda: LeaderFollowerVectorEnv(2, bogus=1),
    lambda: make_scenario("paper-sim-all", bogus=1),
    lambda: make_scenario("random-dag", bogus=1),
    lambda: make_scenario("paper-experiment").make_simulator(bogus=1),
    lambda: Simulator(*_sim_args()[0], **_sim_args()[1], bogus=1),
    lambda: make_reference("circle", bogus=1),
    lambda: make_reference("random", bogus=1),
    lambda: make_dynamics("unicycle", bogus=1),
    lambda: make_dynamics("single_integrator", bogus=1),
    lambda: make_scenario("paper-sim-all").with_robot(bogus=1),
    lambda: make_scenario("paper-sim-all").with_links(bogus=1),
    lambda: PaperETC(bogus=1),
], ids=["parallel_env", "raw_env", "aec_env", "gym.make", "gym.make-ns", "gym.make_vec",
        "VectorEnv", "make_scenario", "make_scenario-random-dag", "make_simulator", "Simulator",
        "make_reference", "make_reference-random", "make_dynamics", "make_dynamics-si",
        "with_robot", "with_links", "PaperETC"])
def test_unknown_keyword_arguments_are_errors(build):
    # (SingleIntegrator() takes no arguments at all, so its message cannot name the keyword)
    with pytest.raises((TypeError, ValueError), match="bogus|takes no arguments"):
        build()
