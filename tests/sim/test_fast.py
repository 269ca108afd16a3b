"""The numba kernels (etc_envs.sim.fast) against the numpy reference path, bit for bit.

The kernels do the numpy path's floating-point operations in its order and leave the
operations whose summation order numpy does not define (``H x̂``, the ``einsum`` norms, the
rate product) to numpy, so every output is compared byte for byte.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from etc_envs.baselines.triggers import PaperETC
from etc_envs.envs.leader_follower_v0 import parallel_env
from etc_envs.observation import observe
from etc_envs.scenarios import make_scenario
from etc_envs.sim import fast
from etc_envs.sim.links import LinkConfig

pytest.importorskip("numba", reason="numba is not installed (pip install etc-envs[fast])")


@pytest.fixture(autouse=True)
def _kernels_on(monkeypatch):
    """The suite runs the numpy reference (tests/conftest.py); these tests run the kernels."""
    monkeypatch.setenv(fast.ENV_VAR, "1")


def _same(a, b, what):
    """Bit-identical nested dicts / arrays / scalars (NaN equal to NaN)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), what
        for k in a:
            _same(a[k], b[k], f"{what}[{k!r}]")
    elif isinstance(a, (tuple, list)):
        assert type(a) is type(b) and len(a) == len(b), what
        for k, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{what}[{k}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, what
        assert a.tobytes() == b.tobytes(), f"{what}: {a} != {b}"
    elif a is None or b is None:
        assert a is None and b is None, what
    else:
        assert type(a) is type(b), f"{what}: {type(a)} != {type(b)}"
        assert np.array(a).tobytes() == np.array(b).tobytes(), f"{what}: {a!r} != {b!r}"


def _state(sim):
    """Everything a step changes."""
    out = {k: np.array(getattr(sim, k)) for k in (
        "t", "steps", "x", "x_hat", "leader_hat", "u", "last_event", "has_broadcast")}
    out.update({k: np.array(v) for k, v in vars(sim.stats).items()})
    out["x_ideal"] = None if sim.x_ideal is None else np.array(sim.x_ideal)
    out["any_diverged"] = sim.any_diverged
    return out


def _numpy_copy(obj):
    """A deep copy of an env or simulator that runs on the numpy path."""
    ref = copy.deepcopy(obj)
    sim = getattr(ref, "sim", ref)
    sim.fast = False
    return ref


def _result(res):
    return {k: getattr(res, k) for k in (
        "sent", "forced", "disagreement", "truncated", "messages_sent", "messages_dropped",
        "messages_delivered", "diverged", "ideal_disagreement", "comm_error")}


def test_switch_and_coverage(monkeypatch):
    """On where numba is; ETC_ENVS_NUMBA=0 and uncovered configurations keep numpy."""
    sc = make_scenario("random-dag", n=10, topology_seed=0)
    assert sc.make_simulator(num_envs=1, seed=0).fast
    assert not sc.with_params(links=LinkConfig(hold="first_order")).make_simulator(
        num_envs=1, seed=0).fast
    assert not sc.with_params(links=LinkConfig(loss=0.2)).make_simulator(num_envs=1).fast
    assert not sc.with_params(matrix="sparse").make_simulator(num_envs=1, seed=0).fast
    monkeypatch.setenv(fast.ENV_VAR, "0")
    assert not fast.enabled()
    assert not sc.make_simulator(num_envs=1, seed=0).fast


@pytest.mark.parametrize("objective", ["tracking", "excess"])
def test_parallel_env_equals_the_numpy_path(objective):
    """Observations, rewards, terminations, truncations, infos and state over episodes."""
    env = parallel_env(scenario="random-dag", scenario_kwargs={"n": 10, "topology_seed": 0},
                       objective=objective, horizon=0.6)
    assert env.sim.fast
    ref = _numpy_copy(env)
    rng = np.random.default_rng(3)
    for episode in range(3):
        _same(env.reset(seed=episode), ref.reset(seed=episode), "reset")
        steps = 0
        while env.agents:
            acts = {a: int(v) for a, v in zip(env.agents, rng.random(len(env.agents)) < 0.3,
                                              strict=True)}
            _same(env.step(acts), ref.step(acts), f"episode {episode} step {steps}")
            _same(_state(env.sim), _state(ref.sim), f"episode {episode} step {steps} state")
            steps += 1
        assert steps > 10


@pytest.mark.parametrize("case", ["paper-twin", "safety-motion", "batch-resets"])
def test_core_equals_the_numpy_path(case):
    """The paper trigger, a safety cap with motion noise, a batch with resets mid-batch."""
    b = 3 if case == "batch-resets" else 1
    sc = make_scenario("random-dag", n=10, topology_seed=1)
    if case == "safety-motion":   # past its 1 s horizon: x_L off the reference table
        sc = sc.with_params(motion_noise=0.05, horizon=1.0)
    sim = sc.make_simulator(num_envs=b, seed=5, twin=case != "safety-motion",
                            safety_threshold=0.01 if case == "safety-motion" else None)
    assert sim.fast
    ref = _numpy_copy(sim)
    trigger, rng = PaperETC(), np.random.default_rng(1)
    for k in range(250):
        if case == "paper-twin":
            send, ref_send = trigger(sim), trigger(ref)
        else:
            send = ref_send = rng.random((b, sim.n + 1)) < 0.25
        _same(send, ref_send, f"step {k} trigger")
        _same(_result(sim.step(send)), _result(ref.step(ref_send)), f"step {k} result")
        _same(_state(sim), _state(ref), f"step {k} state")
        _same(observe(sim), observe(ref), f"step {k} observe")
        if case == "batch-resets" and k % 40 == 17:
            sim.reset(k % b)
            ref.reset(k % b)
    assert sim.events.sum() > 0
    if case == "safety-motion":
        assert sim.forced_events.sum() > 0


def test_divergence_equals_the_numpy_path():
    """A diverging team: the same flags, NaN / inf state and clipped observations."""
    sim = make_scenario("random-dag", n=10, topology_seed=2).make_simulator(
        num_envs=2, seed=0, twin=True)
    ref = _numpy_copy(sim)
    for s in (sim, ref):
        s.step(np.ones((2, s.n + 1), dtype=bool))
        s.x[0, 0] = np.inf
        s.x[1, 1] = np.nan
        s.invalidate_cache()
    for k in range(3):
        mask = np.zeros((2, sim.n + 1), dtype=bool)
        mask[:, k] = True
        _same(_result(sim.step(mask)), _result(ref.step(mask)), f"step {k}")
        _same(_state(sim), _state(ref), f"step {k} state")
        _same(observe(sim), observe(ref), f"step {k} observe")
    assert sim.any_diverged and sim.diverged.all()
