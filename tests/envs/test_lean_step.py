"""The lean single-team path gives the same results as the plain formulas, bit for bit.

Issue 18 (item 4) made the PettingZoo env at one team fast: fewer numpy calls in
:func:`etc_envs.observation.observe`, :meth:`etc_envs.reward.Reward.compute`, the env's
infos and the core's step. The functions below are the code as it was before (kept here as
the reference); the env and the reference are run side by side over whole episodes (twin
on, threshold actions, randomized weights, a safety cap, divergence) and every observation,
reward, info and the simulator's state must be bit-identical.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from etc_envs.baselines.triggers import Predictive
from etc_envs.envs import parallel_env
from etc_envs.observation import OBS_CLIP, OBS_DIM, graph_features, observe
from etc_envs.reward import _capped
from etc_envs.scenarios import make_scenario
from etc_envs.sim.core import MESSAGE_KEYS


# ----------------------------------------------------------------- the reference formulas
def reference_observe(sim, base=None):
    """``observe`` as it was before issue 18's lean path (one numpy call per column)."""
    b, n1 = sim.num_envs, sim.n + 1
    g = sim.threshold_value()[:, None]
    obs = np.empty((b, n1, OBS_DIM))
    e = sim.sampling_error(copy=False) / g[..., None]
    obs[..., 1:3] = e
    obs[..., 0] = np.sqrt(np.einsum("bij,bij->bi", e, e))
    obs[..., 3] = g / sim.threshold.sup
    obs[..., 4] = (sim.t[:, None] - sim.last_event) / (100.0 * sim.dt)
    vel = np.empty((b, n1, 2))
    vel[:, 0] = sim.leader_velocity(copy=False)
    vel[:, 1:] = sim.u
    vel *= sim.dt / g[..., None]
    obs[..., 5:7] = vel
    obs[..., 7] = np.sqrt(np.einsum("bij,bij->bi", vel, vel))
    topo = sim.topology
    obs[..., 8] = np.concatenate([[1.0], topo.leader_access])
    obs[..., 9] = 0.0
    obs[:, 0, 9] = 1.0
    obs[..., 10] = (sim.t / sim.horizon)[:, None]
    obs[:, 0, 11] = 0.0
    obs[:, 1:, 11] = sim.in_weights / 10.0
    if base is None:
        obs[..., 12] = obs[..., 0]
    else:
        with np.errstate(divide="ignore", invalid="ignore"):
            obs[..., 12] = obs[..., 0] * g / base.thresholds(sim)
    listens, out_weight, hops = graph_features(topo)
    obs[..., 13] = out_weight / 10.0
    obs[..., 14] = np.minimum(hops, 100.0) / 10.0
    age = obs[..., 4]
    has = listens.any(axis=1)
    oldest = np.where(listens[None], age[:, None, :], -np.inf).max(axis=2)
    newest = np.where(listens[None], age[:, None, :], np.inf).min(axis=2)
    obs[..., 15] = np.where(has, oldest, 0.0)
    obs[..., 16] = np.where(has, newest, 0.0)
    rate = sim.events / np.maximum(sim.steps, 1)[:, None]
    count = np.maximum(listens.sum(axis=1), 1)
    obs[..., 17] = (rate @ listens.T) / count
    if sim.any_diverged:
        np.nan_to_num(obs, copy=False, nan=0.0, posinf=OBS_CLIP, neginf=-OBS_CLIP)
    out = np.empty(obs.shape, dtype=np.float32)
    np.clip(obs, -OBS_CLIP, OBS_CLIP, out=out, casting="same_kind")
    return out


def reference_reward(reward, sim, result):
    """``Reward.compute`` as it was before the lean path."""
    sent = result.sent.astype(float)
    scale = sim.dt / sim.length_scale
    price = reward.price
    if reward.mode == "team":
        if reward.objective == "tracking":
            err = result.disagreement
        elif reward.objective == "excess":
            err = result.disagreement - result.ideal_disagreement
        else:
            err = result.comm_error
        if sim.any_diverged:
            err = _capped(err, sim.length_scale)
        r = -(err * scale + price * (np.add.reduce(sent, axis=1) / (sim.n + 1)))
        return np.repeat(r[:, None], sim.n + 1, axis=1)
    if reward.objective == "tracking":
        per = sim.follower_disagreement()
    else:
        ideal = sim.x_ideal
        if reward.objective == "excess":
            lead = sim.leader_position()[:, None, :]
            per = sim.follower_disagreement() - np.linalg.norm(ideal - lead, axis=-1)
        else:
            per = np.linalg.norm(sim.x - ideal, axis=-1)
    if sim.any_diverged:
        per = _capped(per, sim.length_scale)
    per = per * scale
    access = sim.topology.leader_access
    leader = (per * access).sum(axis=1) / access.sum()
    return -(np.concatenate([leader[:, None], per], axis=1) + price * sent)


def reference_infos(env, result):
    """The parallel env's infos as they were before the lean path."""
    sim = env.sim
    n1 = sim.n + 1
    if result is None:
        sent = forced = [False] * n1
        dis = float(sim.disagreement()[0])
        messages = dict.fromkeys(MESSAGE_KEYS, 0)
    else:
        sent, forced = result.sent[0].tolist(), result.forced[0].tolist()
        dis = float(result.disagreement[0])
        messages = {key: int(getattr(result, key)[0]) for key in MESSAGE_KEYS}
    common = {"disagreement": dis, "t": int(sim.steps[0]) * sim.dt,
              "diverged": bool(sim.diverged[0]), **messages}
    if sim.twin:
        common["comm_error"] = float(sim.comm_error()[0])
        common["ideal_disagreement"] = float(sim.ideal_disagreement()[0])
    per = zip(sent, forced, sim.events[0].tolist(), strict=True)
    return {a: {"sent": s, "forced": f, "events": e, **common}
            for a, (s, f, e) in zip(env.possible_agents, per, strict=True)}


def reference_step(env, actions):
    """The parallel env's step as it was (binary or threshold actions), on a copy's core."""
    sim, task = env.sim, env.task
    values = [actions[a] for a in env.possible_agents]
    if task.action.continuous:
        a = np.concatenate([np.asarray(v).reshape(-1) for v in values])[None]
        send = task.action.send_mask(sim, a)
    else:
        send = np.array([values], dtype=bool)
    result = sim.step(send)
    rewards = reference_reward(task.reward, sim, result)[0]
    diverged = bool(result.diverged[0])
    done = bool(result.truncated[0]) or (
        env.max_cycles is not None and int(sim.steps[0]) >= env.max_cycles)
    agents = env.agents
    obs = dict(zip(env.possible_agents, reference_observe(sim, task.base)[0], strict=True))
    infos = reference_infos(env, result)
    out = (obs, dict(zip(agents, rewards.tolist(), strict=True)),
           dict.fromkeys(agents, diverged), dict.fromkeys(agents, done and not diverged), infos)
    if done or diverged:
        env.agents = []
    return out


# ------------------------------------------------------------------------------ helpers
def _same(a, b, what):
    """Bit-identical nested dicts / arrays / floats (NaN equal to NaN)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), what
        for k in a:
            _same(a[k], b[k], f"{what}[{k!r}]")
    elif isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and a.dtype == b.dtype and a.shape == b.shape, what
        assert a.tobytes() == b.tobytes(), f"{what}: {a} != {b}"
    else:
        assert type(a) is type(b), f"{what}: {type(a)} != {type(b)}"
        if isinstance(a, float):
            assert np.array(a).tobytes() == np.array(b).tobytes(), f"{what}: {a!r} != {b!r}"
        else:
            assert a == b, f"{what}: {a!r} != {b!r}"


def _state(sim):
    """Everything a step changes, as arrays."""
    out = {k: np.array(getattr(sim, k)) for k in (
        "t", "steps", "x", "x_hat", "leader_hat", "u", "last_event", "x_measured")}
    out.update({k: np.array(v) for k, v in vars(sim.stats).items()})
    if sim.x_ideal is not None:
        out["x_ideal"] = np.array(sim.x_ideal)
    return out


CASES = {
    "twin-excess": dict(scenario="random-dag", scenario_kwargs={"n": 10, "topology_seed": 0},
                        objective="excess", horizon=1.5),
    "twin-fidelity-local": dict(scenario="paper-sim-partial", objective="fidelity",
                                reward="local", horizon=0.5),
    "tracking": dict(scenario="random-dag", scenario_kwargs={"n": 10, "topology_seed": 3},
                     horizon=1.0),
    "safety-cap": dict(scenario="paper-experiment", safety_threshold=0.02,
                       objective="excess", horizon=1.0),
    "noise-first-order": dict(scenario="noisy-team", hold="first_order",
                              objective="excess", horizon=0.5),
    "threshold-action": dict(scenario="paper-sim-partial", action="threshold",
                             base=Predictive(0.05, leader=0.01).rule(), objective="excess",
                             horizon=0.5),
    "random-weights": dict(scenario=make_scenario("random-dag", n=10, topology_seed=1,
                                                  randomize={"weights": (0.5, 5.0)}),
                           objective="excess", horizon=0.5),
}


@pytest.mark.parametrize("name", sorted(CASES))
def test_parallel_env_matches_the_reference_formulas(name):
    """Every output and the core's state equal the plain formulas' over several episodes."""
    env = parallel_env(**CASES[name])
    ref = copy.deepcopy(env)
    rng = np.random.default_rng(7)
    continuous = env.task.action.continuous
    for episode in range(3):
        obs, infos = env.reset(seed=episode)
        ref_obs, ref_infos = ref.reset(seed=episode)
        _same(obs, ref_obs, "reset obs")
        _same(infos, ref_infos, "reset infos")
        steps = 0
        while env.agents:
            if continuous:
                acts = {a: rng.uniform(-1, 1, 1).astype(np.float32) for a in env.agents}
            else:
                acts = {a: int(v) for a, v in zip(env.agents, rng.random(len(env.agents))
                                                  < 0.3, strict=True)}
            out = env.step(acts)
            ref_out = reference_step(ref, acts)
            for k, what in enumerate(("obs", "rewards", "terminations", "truncations",
                                      "infos")):
                _same(out[k], ref_out[k], f"{name} episode {episode} step {steps} {what}")
            _same(_state(env.sim), _state(ref.sim), f"{name} step {steps} state")
            assert env.agents == ref.agents
            steps += 1
        assert steps > 10


@pytest.mark.parametrize("b", [1, 3])
def test_observe_matches_the_reference_on_batches_and_after_divergence(b):
    """Batched observations and a diverging team's (NaN, inf) equal the reference's."""
    sc = make_scenario("random-dag", n=10, topology_seed=2)
    sim = sc.make_simulator(num_envs=b, seed=0, twin=True)
    rng = np.random.default_rng(0)
    base = Predictive(0.05, leader=0.01).rule()
    for _ in range(150):
        for rule in (None, base):
            _same(observe(sim, rule), reference_observe(sim, rule), "observe")
        sim.step(rng.random((b, sim.n + 1)) < 0.2)
    sim.x[0, 0] = np.inf        # diverge environment 0
    sim.x[-1, 1] = np.nan
    sim.invalidate_cache()
    sim.step(np.zeros((b, sim.n + 1), dtype=bool))
    assert sim.any_diverged
    for rule in (None, base):
        _same(observe(sim, rule), reference_observe(sim, rule), "diverged observe")


# ----------------------------------------------------------------------- the core at B = 1
def reference_disagreement(sim, pos):
    """``Simulator._disagreement_of`` as it was: transposed to (B, n, 2), then summed."""
    work = np.subtract(pos[1:], sim.leader_position())
    d = np.empty((sim.num_envs, sim.n, 2))
    d.view(np.complex128)[..., 0] = work.view(np.complex128)[..., 0].T
    return np.sqrt(np.einsum("bij,bij->b", d, d))


@pytest.mark.parametrize("safety", [None, 0.012])
def test_one_team_core_matches_the_plain_formulas(safety):
    """At B = 1 the core's shortcuts (no transposition, no divmod) change no bit."""
    from tests.sim.test_speed_equivalence import PlainCore

    sc = make_scenario("random-dag", n=10, topology_seed=0)
    sim = sc.make_simulator(num_envs=1, seed=3, safety_threshold=safety, twin=True)
    plain = PlainCore(sim)
    masks = np.random.default_rng(11)
    for k in range(300):
        send = masks.uniform(size=(1, sim.n + 1)) >= 0.6
        res = sim.step(send)
        sent, forced, dis, msgs = plain.step(send)
        _same(res.sent, sent, "sent")
        _same(res.forced, forced, "forced")
        _same(res.disagreement, reference_disagreement(sim, sim.agent_major_positions),
              f"step {k} disagreement")
        _same(res.ideal_disagreement,
              reference_disagreement(sim, sim._twin.pos), f"step {k} ideal")
        np.testing.assert_array_equal(res.messages_sent, msgs[0])
        for key in ("x", "x_hat", "leader_hat", "u", "events", "forced_events", "t",
                    "min_inter_event", "max_hold_ratio", "max_follower_speed",
                    "disagreement_integral", "last_event"):
            # PlainCore's own formulas agree to 1e-12 (in practice bit for bit)
            np.testing.assert_allclose(getattr(sim, key), getattr(plain, key), rtol=1e-12,
                                       atol=0.0, err_msg=f"step {k}: {key}")
    assert sim.events.sum() > 0
