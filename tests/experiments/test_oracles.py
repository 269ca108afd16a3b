"""Independent oracles for the numbers `evaluate` reports.

Each reported figure is recomputed here from plain trajectories of *separate* simulators,
with its own arithmetic (no call to the metrics layer, the twin or the episode statistics):

* ``comm_error``, ``ideal_disagreement``, ``excess_disagreement`` and ``mean_disagreement``
  per episode from a run of the policy and a separate ``always`` run on ideal links from the
  same seed, on every kind of scenario (ideal, lossy, delayed, feed-forward, motion noise,
  position noise with a robot model, randomized weights);
* the violation counters through ``evaluate`` on cases where the bound must fail;
* the stacked evaluation (``evaluate_many``) against separate ``evaluate`` runs, episode by
  episode, for every analytic family, the paper trigger exactly at its threshold included;
* the noisy-team disturbances against the Wiener variance ``σ_w²·t``;
* partial resets against fresh one-environment episodes, the rewards against their formulas,
  the payload against the event counts, and the leader's own rule of every family.
"""

from __future__ import annotations

import numpy as np
import pytest
from oracles import ORACLE_KEYS, oracle

from etc_envs.baselines.spec import parse_policy
from etc_envs.experiments import fronts, metrics
from etc_envs.scenarios import NOISY_TEAM_SIGMA, make_scenario
from etc_envs.sim.rng import episode_seeds

HORIZON = 1.5


def _variants():
    """One scenario of each kind that changes what the twin has to mirror."""
    sim_all = make_scenario("paper-sim-all", horizon=HORIZON)
    return {
        "ideal": sim_all,
        "lossy": sim_all.with_links(loss=0.3),
        "delayed": sim_all.with_links(delay=3),
        "random-delay": sim_all.with_links(delay=4, delay_mode="random"),
        "first-order-lossy": sim_all.with_links(loss=0.2, hold="first_order"),
        "feedforward": make_scenario("paper-sim-all-ff", horizon=HORIZON),
        "feedforward-lossy": make_scenario("paper-sim-all-ff", horizon=HORIZON).with_links(
            loss=0.3, delay=2),
        "motion-noise": make_scenario("noisy-team", horizon=HORIZON),
        "robot-position-noise": make_scenario("paper-experiment", horizon=3.0).with_robot(
            lag=0.1, position_noise=0.5),
        "randomized": make_scenario("random-dag", n=6, topology_seed=2, horizon=HORIZON,
                                    randomize={"weights": (0.5, 5.0), "noise": (0.0, 0.01)}),
    }


@pytest.mark.parametrize("name", list(_variants()))
@pytest.mark.parametrize("spec", ["etc", "predictive:0.02"])
def test_reported_errors_equal_two_separate_simulators(name, spec):
    scenario = _variants()[name]
    res = metrics.evaluate(scenario, parse_policy(spec), episodes=3, seed=7)
    want = oracle(scenario, spec, episodes=3, seed=7)
    assert want["comm_error"].min() > 0   # a case where the figure can be wrong
    for key in ORACLE_KEYS:
        np.testing.assert_allclose(res["per_episode"][key], want[key], rtol=1e-9, atol=1e-13,
                                   err_msg=f"{key} on {name}")
        assert res[key] == pytest.approx(float(want[key].mean()), rel=1e-9, abs=1e-13)


def test_always_on_lossy_links_is_measured_against_the_ideal_links():
    scenario = _variants()["lossy"]
    res = metrics.evaluate(scenario, parse_policy("always"), episodes=2, seed=3)
    want = oracle(scenario, "always", episodes=2, seed=3)
    assert want["comm_error"].min() > 1e-4
    np.testing.assert_allclose(res["per_episode"]["comm_error"], want["comm_error"],
                               rtol=1e-9)


# ------------------------------------------------------------------ violation counters
def _violations_by_hand(scenario, policy, episodes, seed, threshold=None):
    """Samples of ‖δ‖ above each episode's valid bound (``threshold``: the theorem's g,
    default the scenario's), from a plain run: the overshoot from the largest speed held."""
    sim = scenario.make_simulator(num_envs=episodes, seed=episode_seeds(seed, episodes))
    dis, speed = [sim.disagreement().copy()], np.zeros(episodes)
    for _ in range(sim.num_steps):
        sim.step(policy(sim))   # sim.u: the control held over that step
        speed = np.maximum(speed, np.linalg.norm(sim.u, axis=-1).max(axis=1))
        dis.append(sim.disagreement().copy())
    dis = np.stack(dis, axis=1)
    t = np.arange(sim.num_steps + 1) * sim.dt
    count = 0
    for e in range(episodes):
        overshoot = max(float(speed[e]), scenario.c_r) * sim.dt
        _, valid = scenario.bounds(t, float(dis[e, 0]), overshoot=overshoot,
                                   threshold=threshold)
        count += int((dis[e] > valid * (1 + 1e-9)).sum())
    return count


def test_bound_violations_count_through_evaluate_when_the_bound_is_broken():
    """A lazy trigger breaks the theorem's hypothesis: its samples over the bound are counted."""
    sc = make_scenario("paper-sim-all", horizon=3.0)
    lazy = metrics.evaluate(sc, parse_policy("random:0.999"), episodes=4, seed=3)
    assert not lazy["threshold_respected"]
    count = _violations_by_hand(sc, parse_policy("random:0.999"), episodes=4, seed=3)
    assert count > 0
    assert lazy["bound_violations"] == count
    # the paper trigger keeps its own bound
    assert metrics.evaluate(sc, parse_policy("etc"), episodes=4, seed=3)["bound_violations"] == 0


def test_safety_bound_violations_count_through_evaluate_without_the_cap(monkeypatch):
    """With the cap removed from the simulator, the g ≡ cap bound must fail and be counted."""
    from etc_envs.analysis import ExponentialThreshold
    from etc_envs.scenarios import Scenario

    sc = make_scenario("paper-sim-all", horizon=3.0)
    lazy = parse_policy("random:0.999")
    capped = metrics.evaluate(sc, lazy, episodes=4, seed=3, safety_threshold=0.02)
    assert capped["forced_events"] > 0 and capped["safety_bound_violations"] == 0
    real = Scenario.make_simulator

    def uncapped(self, *args, safety_threshold=None, **kwargs):
        return real(self, *args, safety_threshold=None, **kwargs)

    monkeypatch.setattr(Scenario, "make_simulator", uncapped)
    broken = metrics.evaluate(sc, lazy, episodes=4, seed=3, safety_threshold=0.02)
    assert broken["forced_events"] == 0 and broken["safety_threshold"] == 0.02
    # the count, by hand: the theorem's bound with g ≡ 0.02 on the same (uncapped) episodes
    count = _violations_by_hand(sc, lazy, episodes=4, seed=3,
                                threshold=ExponentialThreshold(0.02, 0.0, 0.0))
    assert count > 100 and broken["safety_bound_violations"] == count
    # a cap far below anything the lazy rule lets the errors reach: still violated
    assert metrics.evaluate(sc, lazy, episodes=4, seed=3, safety_threshold=1e-4)[
        "safety_bound_violations"] > 0


# ------------------------------------------------------------------ stacked evaluation
STACK_FAMILIES = {
    "etc": ["etc", "etc:c0=0.05,c1=0.01", "etc:c0=0.002,c1=0.04,rate=3"],
    "etc-leader": ["etc:leader=0.002", "etc:c0=0.05,c1=0.01", "etc:c0=0.01,leader=0.05"],
    "periodic": ["periodic:0.05", "periodic:0.2", "periodic:0.03"],
    "periodic-leader": ["periodic:0.05,leader=0.01", "periodic:0.2", "periodic:0.1,leader=0.5"],
    "mixed": ["mixed:0.1,0.01", "mixed:0.5,0.05", "mixed:0,0.02"],
    "mixed-leader": ["mixed:0.1,0.01,leader=0.001", "mixed:0.5,0.05", "mixed:0,0.02,leader=0.1"],
    "predictive-leader": ["predictive:0.01,leader=0.001", "predictive:0.08",
                          "predictive:0.003,leader=0.03"],
    "relative": ["relative:0.2,leader=0.01", "relative:0.9,leader=0.05",
                 "relative:0.05,leader=0.002"],
    "dynamic": ["dynamic:0.01,1,1,leader=0.02", "dynamic:0.05,2,0.5,leader=0.01",
                "dynamic:0.001,0.5,5,leader=0.05"],
    "predictive": ["predictive:0.01", "predictive:0.08", "predictive:0.003"],
    "random": ["random:0.5", "random:0.9", "random:0.1"],
}
STACK_KEYS = ("mean_disagreement", "comm_error", "ideal_disagreement", "excess_disagreement",
              "events_per_agent_per_s", "payload_per_agent_per_s", "forced_events", "diverged")


def _check_stacked(scenario, specs, episodes, seed, max_batch, safety_threshold=None):
    policies = [parse_policy(s) for s in specs]
    stacked = metrics.evaluate_many(scenario, policies, episodes=episodes, seed=seed,
                                    max_batch=max_batch, safety_threshold=safety_threshold)
    for spec, got in zip(specs, stacked, strict=True):
        alone = metrics.evaluate(scenario, parse_policy(spec), episodes=episodes, seed=seed,
                                 safety_threshold=safety_threshold)
        per = alone["per_episode"]
        for key in STACK_KEYS:
            # excess = mean − ideal cancels: its rounding is that of its terms (~1e-16 of ‖δ‖),
            # not of itself (seen: 1.2e-15 absolute on a −8e-5 excess, 1.5e-11 relative)
            atol = (1e-12 * float(np.max(per["mean_disagreement"]))
                    if key == "excess_disagreement" else 1e-15)
            np.testing.assert_allclose(got[key], per[key], rtol=1e-12, atol=atol,
                                       err_msg=f"{key} of {spec}")
    return stacked


@pytest.mark.parametrize("family", list(STACK_FAMILIES))
def test_stacked_evaluation_equals_separate_evaluate_runs(family):
    scenario = make_scenario("paper-sim-all", horizon=2.0)
    # max_batch 8 with 4 episodes: chunks of two policies, then one
    stacked = _check_stacked(scenario, STACK_FAMILIES[family], episodes=4, seed=11,
                             max_batch=8)
    rates = [float(s["events_per_agent_per_s"].mean()) for s in stacked]
    assert len(set(rates)) == len(rates), rates   # the policies differ: a swap shows


def test_stacked_evaluation_on_lossy_noisy_links_with_a_cap():
    scenario = make_scenario("noisy-team", horizon=2.0).with_links(loss=0.2, delay=2)
    _check_stacked(scenario, ["etc:c0=0.05,c1=0.0", "etc:c0=0.2,c1=0.0"], episodes=3, seed=5,
                   max_batch=64, safety_threshold=0.1)


def test_stacked_paper_trigger_fires_exactly_at_its_threshold():
    """A constant threshold equal to an error the team reaches: ``≥`` fires, ``>`` would not."""
    scenario = make_scenario("paper-sim-all", horizon=1.0)
    sim = scenario.make_simulator(num_envs=2, seed=4)
    quiet = np.zeros((2, sim.n + 1), dtype=bool)
    errors = []
    for _ in range(30):   # nobody broadcasts: the errors grow
        sim.step(quiet)
        errors.append(np.linalg.norm(sim.sampling_error(), axis=-1))
    errors = np.asarray(errors)   # errors[k]: what the trigger checks before step k + 1
    k = 20
    level = float(errors[k].max())   # reached exactly then, never before
    assert np.all(errors[:k] < level)
    spec = f"etc:c0={level!r},c1=0.0"
    # alone, the rule first fires at that check (‖e‖ = g exactly), by one agent
    sim = scenario.make_simulator(num_envs=2, seed=4, twin=True)
    ro = metrics.rollout(sim, parse_policy(spec))
    fired = np.flatnonzero(ro.sent.any(axis=(0, 2)))
    assert fired[0] == k + 1 and ro.sent[:, k + 1].sum() == 1
    _check_stacked(scenario, [spec, "etc:c0=0.5,c1=0.0"], episodes=2, seed=4, max_batch=64)


# ------------------------------------------------------------------ motion disturbances
def test_noisy_team_disturbances_move_the_team_by_sigma_sqrt_t():
    """A silent team: the control is the same with and without the disturbances, so the gap
    between the two runs is ``σ_w·W(t)``: ``E‖ΔX(t)‖²_F = 2 n σ_w² t``."""
    episodes, horizon = 200, 1.0
    noisy = make_scenario("noisy-team", horizon=horizon)
    calm = noisy.with_params(motion_noise=0.0)
    a = noisy.make_simulator(num_envs=episodes, seed=1)
    b = calm.make_simulator(num_envs=episodes, seed=1)
    quiet = np.zeros((episodes, a.n + 1), dtype=bool)
    gaps = {}
    for k in range(1, a.num_steps + 1):
        a.step(quiet)
        b.step(quiet)
        if k in (25, a.num_steps):
            gaps[k * a.dt] = ((a.x - b.x) ** 2).sum(axis=(1, 2))
    for t, sq in gaps.items():
        estimate = sq.mean() / (2 * a.n * t)   # σ_w², chi-square with 2·n·episodes dof
        assert estimate == pytest.approx(NOISY_TEAM_SIGMA**2, rel=0.1), (t, estimate)


def _sim_with_threshold(c0, c1, rate, num_envs=4):
    from etc_envs.analysis import ExponentialThreshold
    from etc_envs.sim.core import Simulator
    from etc_envs.sim.params import SimParams
    from etc_envs.sim.references import Circle
    from etc_envs.topology import random_digraph

    topo = random_digraph(5, seed=4, alpha=1.7, edge_prob=0.4)
    return Simulator(topo, Circle(radius=1.0, angular_speed=0.5),
                     ExponentialThreshold(c0=c0, c1=c1, rate=rate),
                     SimParams(dt=0.01, horizon=0.5), num_envs=num_envs, seed=0)


def test_stacked_paper_trigger_fires_on_a_tie_as_the_rule_says():
    """``‖e_i‖ ≥ g(t)`` (the paper's rule, not ``>``): at an exact tie the robot broadcasts,
    stacked or not."""
    from etc_envs.baselines.triggers import PaperETC, stack_policies

    sim = make_scenario("random-dag", n=4, topology_seed=0).make_simulator(num_envs=2, seed=1)
    hold = np.zeros((2, 5), dtype=bool)
    for _ in range(5):
        sim.step(hold)
    err = sim.sampling_error_norm()
    level = float(err[0, 2])   # g(t) = level + 0·e^{-t}: exactly robot 2's error in env 0
    assert level > 0 and np.count_nonzero(err == level) == 1
    one = PaperETC(c0=level, c1=0.0, rate=1.0)
    stacked = stack_policies([PaperETC(c0=level, c1=0.0, rate=1.0)] * 2, 1)
    for send in (one(sim), stacked(sim)):
        np.testing.assert_array_equal(send, err >= level)
        assert send[0, 2]


def test_stack_policies_contract():
    from etc_envs.baselines.triggers import TriggerPolicy, stack_policies

    specs = ["etc", "etc:c0=0.05,c1=0.01"]
    stacked = stack_policies([parse_policy(s) for s in specs], 2)
    assert stacked.spec == "stack[etc; etc:c0=0.05,c1=0.01]"
    assert stack_policies([parse_policy("periodic:0.1"), parse_policy("periodic:0.2")],
                          3).spec == "stack[periodic:0.1; periodic:0.2]"
    with pytest.raises(ValueError, match="^nothing to stack$"):
        stack_policies([], 2)
    with pytest.raises(ValueError, match="^stack_policies needs policies of one class$"):
        stack_policies([parse_policy("etc"), parse_policy("periodic:0.1")], 2)

    class Learned(TriggerPolicy):
        stackable = False

    with pytest.raises(ValueError, match="^Learned policies cannot be stacked$"):
        stack_policies([Learned(), Learned()], 2)
    with pytest.raises(ValueError, match="^cannot stack RelativeThreshold policies where only "
                       "some leave leader to the scenario$"):
        stack_policies([parse_policy("relative:0.1"), parse_policy("relative:0.1,leader=0.1")],
                       2)


def test_stacked_paper_trigger_follows_the_simulator_it_is_given():
    """Parameters left to the scenario are read from each simulator's threshold, not cached."""
    from etc_envs.baselines.triggers import stack_policies

    specs = ["etc", "etc:c1=0.0"]
    stacked = stack_policies([parse_policy(s) for s in specs], 2)
    for thr in ((0.02, 0.05, 0.8), (0.3, 0.1, 2.0)):
        sim = _sim_with_threshold(*thr)
        for _ in range(20):
            send = stacked(sim)
            alone = np.concatenate([parse_policy(s)(sim)[2 * k:2 * k + 2]
                                    for k, s in enumerate(specs)])
            np.testing.assert_array_equal(send, alone)
            sim.step(send)
        assert send.shape == (4, sim.n + 1)
    # a scenario with c0 = 0: "etc:c1=0" has no threshold left there, stacked or alone
    sim = _sim_with_threshold(0.0, 0.05, 0.0)
    with pytest.raises(ValueError, match="c0 \\+ c1"):
        parse_policy("etc:c1=0.0")(sim)
    with pytest.raises(ValueError, match="c0 \\+ c1"):
        stack_policies([parse_policy(s) for s in specs], 2)(sim)
    # a user's own c0 makes it valid again, in both
    ok = stack_policies([parse_policy("etc"), parse_policy("etc:c0=0.01,c1=0.0")], 2)(sim)
    assert ok.shape == (4, sim.n + 1)


# ------------------------------------------------------------------ rewards
def test_local_rewards_equal_their_formulas_written_out():
    from etc_envs.reward import Reward

    scenario = make_scenario("paper-sim-partial", horizon=1.0)
    sim = scenario.make_simulator(3, seed=2, twin=True)
    policy = parse_policy("etc:c0=0.05,c1=0.05")
    access = np.asarray(sim.topology.leader_access, dtype=bool)
    scale = sim.dt / sim.length_scale
    for _ in range(40):
        result = sim.step(policy(sim))
        lead = sim.leader_position()[:, None, :]
        own = np.sqrt(((sim.x - lead) ** 2).sum(axis=-1))
        ideal = np.sqrt(((sim.x_ideal - lead) ** 2).sum(axis=-1))
        gap = np.sqrt(((sim.x - sim.x_ideal) ** 2).sum(axis=-1))
        for objective, per in (("tracking", own), ("excess", own - ideal), ("fidelity", gap)):
            got = Reward(0.3, objective, "local").compute(sim, result)
            want_f = -(per * scale + 0.3 * result.sent[:, 1:])
            want_l = -(per[:, access].mean(axis=1) * scale + 0.3 * result.sent[:, 0])
            np.testing.assert_allclose(got[:, 1:], want_f, rtol=1e-12, atol=1e-15,
                                       err_msg=objective)
            np.testing.assert_allclose(got[:, 0], want_l, rtol=1e-12, atol=1e-15,
                                       err_msg=objective)
    assert np.abs(own - ideal).max() > 1e-4   # excess and tracking differ here


def test_diverged_error_terms_are_capped_at_the_limit():
    from etc_envs.reward import Reward, _capped
    from etc_envs.sim.core import DIVERGENCE_LIMIT

    cap = DIVERGENCE_LIMIT * 2.0
    err = np.array([np.nan, np.inf, -np.inf, 3 * cap, -3 * cap, 1.5, -0.5])
    np.testing.assert_array_equal(_capped(err, 2.0), [cap, cap, -cap, cap, -cap, 1.5, -0.5])
    # through compute: a team pushed past the limit gets the capped, finite reward
    sim = make_scenario("paper-sim-all", horizon=1.0).make_simulator(2, seed=0, twin=True)
    sim.x[0] = DIVERGENCE_LIMIT * 10
    sim.invalidate_cache()
    result = sim.step(np.zeros((2, sim.n + 1), dtype=bool))
    assert result.diverged[0] and not result.diverged[1]
    scale = sim.dt / sim.length_scale
    limit = DIVERGENCE_LIMIT * sim.length_scale
    for objective in ("tracking", "fidelity"):
        team = Reward(0.0, objective, "team").compute(sim, result)
        np.testing.assert_allclose(team[0], -limit * scale)
        local = Reward(0.0, objective, "local").compute(sim, result)
        np.testing.assert_allclose(local[0, 1:], -limit * scale)
        assert np.all(np.isfinite(team)) and np.all(np.isfinite(local))
        assert np.all(np.abs(team[1]) < 1.0)   # the other team is untouched


def test_objective_without_the_twin_names_the_fix():
    from etc_envs.reward import Reward

    plain = make_scenario("paper-sim-all", horizon=1.0).make_simulator(1, seed=0)
    result = plain.step(np.ones((1, plain.n + 1), dtype=bool))
    for objective in ("excess", "fidelity"):
        with pytest.raises(RuntimeError, match=f"^objective '{objective}' needs the "
                           "ideal-communication twin: build the simulator with twin=True$"):
            Reward(0.0, objective, "team").compute(plain, result)


# ------------------------------------------------------------------ partial resets
PARTIAL_RESET_VARIANTS = {
    "robot-position-noise": lambda: make_scenario("paper-experiment", horizon=3.0).with_robot(
        lag=0.1, position_noise=0.5),
    "feedforward-lossy": lambda: make_scenario("paper-sim-all-ff", horizon=1.0).with_links(
        loss=0.3, delay=2),
    # robots without leader access: their estimates come from their neighbours'
    "feedforward-partial-access": lambda: make_scenario(
        "paper-sim-partial", horizon=1.0).with_params(feedforward=True),
    "motion-noise": lambda: make_scenario("noisy-team", horizon=1.0),
    "randomized": lambda: make_scenario("random-dag", n=6, topology_seed=2, horizon=1.0,
                                        randomize={"weights": (0.5, 5.0),
                                                   "noise": (0.0, 0.01)}),
}


def _run_rows(sim, policy, steps):
    """Step ``steps`` times; per step: comm_error, ideal disagreement, x, x_ideal (copies)."""
    out = []
    for _ in range(steps):
        r = sim.step(policy(sim))
        out.append((r.comm_error.copy(), r.ideal_disagreement.copy(), sim.x.copy(),
                    sim.x_ideal.copy()))
    return out


@pytest.mark.parametrize("name", list(PARTIAL_RESET_VARIANTS))
def test_a_partially_reset_environment_and_its_twin_restart_as_a_fresh_episode(name):
    """Reset one environment mid-episode (as a vector env's autoreset does): it and its twin
    then run exactly as a fresh one-environment simulator with the same seed, while the other
    environment runs on untouched; the restarted row's time averages (the figures
    ``evaluate`` reports, over the samples from the reset on) are the fresh run's."""
    scenario = PARTIAL_RESET_VARIANTS[name]()
    policy = parse_policy("etc")
    steps = scenario.params.num_steps // 2
    sim = scenario.make_simulator(num_envs=2, twin=True)
    sim.reset(seed=[10, 11])
    before = _run_rows(sim, policy, 7)
    sim.reseed(1, 99)
    sim.reset(indices=np.array([1]))
    comm0, ideal0, dis0 = sim.comm_error(), sim.ideal_disagreement(), sim.disagreement()
    assert comm0[1] == 0.0 and ideal0[1] == dis0[1]   # the twin restarted with the row
    assert comm0[0] > 0                               # ... and only with that row
    after = _run_rows(sim, policy, steps)
    fresh = scenario.make_simulator(num_envs=1, twin=True)
    fresh.reset(seed=[99])
    fresh_comm0, fresh_ideal0 = fresh.comm_error()[0], fresh.ideal_disagreement()[0]
    alone = _run_rows(fresh, policy, steps)
    untouched = scenario.make_simulator(num_envs=1, twin=True)
    untouched.reset(seed=[10])
    whole = _run_rows(untouched, policy, 7 + steps)
    for k, (got, want) in enumerate(zip(after, alone, strict=True)):
        for a, b in zip(got, want, strict=True):
            np.testing.assert_allclose(a[1], b[0], rtol=1e-12, atol=1e-14, err_msg=f"step {k}")
    for k, (got, want) in enumerate(zip(before + after, whole, strict=True)):
        for a, b in zip(got, want, strict=True):
            np.testing.assert_allclose(a[0], b[0], rtol=1e-12, atol=1e-14, err_msg=f"step {k}")
    t = scenario.dt * np.arange(steps + 1)

    def averages(rows, row, comm_start, ideal_start):
        comm = np.r_[comm_start, [c[row] for c, *_ in rows]]
        ideal = np.r_[ideal_start, [d[row] for _, d, *_ in rows]]
        return (metrics.time_average(comm[None], t, t[-1])[0],
                metrics.time_average(ideal[None], t, t[-1])[0])

    got = averages(after, 1, comm0[1], ideal0[1])
    want = averages(alone, 0, fresh_comm0, fresh_ideal0)
    assert got[0] > 0
    np.testing.assert_allclose(got, want, rtol=1e-12)


def test_evaluate_many_mixes_families_and_runs_other_policies_alone():
    """Several families and a plain callable (no ``stackable``: it must run alone) in one call,
    each equal to its own ``evaluate`` run."""
    from etc_envs.baselines.triggers import PaperETC

    etc = PaperETC(c0=0.03, c1=0.0)

    def plain(sim):   # a policy that is just a function, as a user might pass
        return etc(sim)

    scenario = make_scenario("paper-sim-all", horizon=1.0)
    policies = [parse_policy("etc"), parse_policy("periodic:0.1"), plain,
                parse_policy("predictive:0.02"), parse_policy("etc:c0=0.05,c1=0.0"),
                parse_policy("periodic:0.3")]
    got = metrics.evaluate_many(scenario, policies, episodes=3, seed=2)
    for policy, stats in zip(policies, got, strict=True):
        per = metrics.evaluate(scenario, policy, episodes=3, seed=2)["per_episode"]
        for key in STACK_KEYS:
            np.testing.assert_allclose(stats[key], per[key], rtol=1e-12, atol=1e-15,
                                       err_msg=f"{key} of {policy!r}")


def test_pareto_mask_keeps_only_non_dominated_points():
    rate = np.array([1.0, 2.0, 2.0, 3.0, 0.5])
    error = np.array([0.1, 0.1, 0.05, 0.05, 0.2])
    # (2, 0.1) is dominated by (1, 0.1): equal error, lower rate; (3, 0.05) by (2, 0.05)
    np.testing.assert_array_equal(fronts.pareto_mask(rate, error),
                                  [True, False, True, False, True])
    np.testing.assert_array_equal(fronts.pareto_mask(np.ones(2), np.ones(2)), [True, True])


# ------------------------------------------------------------------ payload axis
@pytest.mark.parametrize(("name", "spec", "floats"), [
    ("paper-sim-all", "etc", 2),              # a position
    ("paper-sim-all", "predictive:0.02", 4),  # and the velocity receivers extrapolate with
    ("paper-sim-all-ff", "etc", 4),           # and the leader-velocity estimate
    ("paper-sim-all-ff", "predictive:0.02", 6),
])
def test_payload_counts_the_numbers_each_broadcast_carries(name, spec, floats):
    scenario = make_scenario(name, horizon=1.0)
    res = metrics.evaluate(scenario, parse_policy(spec), episodes=2, seed=0)
    n1, horizon = res["n_followers"] + 1, res["horizon"]
    assert res["events_total"] > 0 and res["floats_per_broadcast"] == floats
    assert res["payload_per_agent_per_s"] == pytest.approx(
        res["events_total"] * floats / (n1 * horizon * 2), rel=1e-12)
    np.testing.assert_allclose(res["per_episode"]["payload_per_agent_per_s"],
                               np.asarray(res["per_episode"]["events_per_agent_per_s"]) * floats,
                               rtol=1e-12)


# ------------------------------------------------------------------ the leader's own rule
@pytest.mark.parametrize(("base", "leader_rule"), [
    ("etc:c0=0.03,c1=0.0", "error"), ("mixed:0.2,0.03", "error"),
    ("predictive:0.03", "error"), ("periodic:0.1", "period"),
])
def test_leader_parameter_sets_the_leaders_rule_only(base, leader_rule):
    """With ``leader=C`` the leader column follows its own rule; the followers' do not change."""
    scenario = make_scenario("paper-sim-all", horizon=1.0)
    policy = parse_policy(base)
    scenario = scenario.with_links(hold=policy.hold) if policy.hold else scenario
    sim = scenario.make_simulator(3, seed=1)
    # small enough for the leader to fire (its first-order extrapolation error stays tiny)
    c = {"error": 0.005, "period": 0.03}[leader_rule] / (50 if policy.hold else 1)
    led = parse_policy(f"{base},leader={c}")
    fired = 0
    for _ in range(sim.num_steps):
        plain, own = policy(sim), led(sim)
        np.testing.assert_array_equal(own[:, 1:], plain[:, 1:])
        if leader_rule == "error":
            err = np.linalg.norm(sim.sampling_error(), axis=-1)[:, 0]
            np.testing.assert_array_equal(own[:, 0], err >= c)
        else:   # due when a whole period (in steps) has passed since its last broadcast
            since = np.rint((sim.t - sim.last_event[:, 0]) / sim.dt)
            np.testing.assert_array_equal(own[:, 0], since >= round(c / sim.dt))
        fired += int(own[:, 0].sum())
        sim.step(own)
    assert fired > 3   # the leader's rule was exercised


def test_reward_settings_are_checked_with_messages_that_name_them():
    from etc_envs.reward import MAX_PRICE, Reward

    assert type(Reward(price=1).price) is float and Reward(price=1).price == 1.0
    assert Reward(price=MAX_PRICE).price == MAX_PRICE
    for bad in (-1e-9, np.nextafter(MAX_PRICE, np.inf), float("nan")):
        with pytest.raises(ValueError, match="^price must be"):
            Reward(price=bad)
    with pytest.raises(ValueError, match="^objective must be one of 'tracking', 'excess', "
                                         "'fidelity', got 'x'$"):
        Reward(objective="x")
    with pytest.raises(ValueError, match="^reward must be 'team' or 'local', got 'x'$"):
        Reward(mode="x")


# ------------------------------------------------------------------ evaluate's other keys
def test_evaluate_defaults_and_what_it_says_it_ran():
    scenario = make_scenario("paper-experiment", horizon=0.2)
    res = metrics.evaluate(scenario, parse_policy("etc:c0=0.3,c1=0.0"))
    assert (res["episodes"], res["seed"], res["price"]) == (10, 0, 0.01)
    assert res["policy"] == "etc:c0=0.3,c1=0.0"
    again = metrics.evaluate(scenario, parse_policy("etc:c0=0.3,c1=0.0"), episodes=10, seed=0)
    assert res["per_episode"] == again["per_episode"]
    assert metrics.evaluate(scenario, parse_policy("always"), episodes=2, seed=7)["seed"] == 7

    def plain(sim):
        return np.ones((sim.num_envs, sim.n + 1), dtype=bool)

    assert metrics.evaluate(scenario, plain, episodes=1)["policy"] == repr(plain)
    with pytest.raises(ValueError, match="^episodes must be an integer >= 1, got 0$"):
        metrics.evaluate(scenario, plain, episodes=0)
    for not_a_count in (2.5, True, "2", None):   # int(2.5) would run 2, True 1
        with pytest.raises(TypeError, match="episodes must be an integer"):
            metrics.evaluate(scenario, plain, episodes=not_a_count)


def test_return_is_the_team_reward_summed_over_the_episode():
    """``return``: −Σ_k (‖δ(t_k)‖/ℓ·dt + λ·broadcasts_k/(n+1)), right-endpoint sums."""
    scenario = make_scenario("paper-sim-partial", horizon=1.0)
    res = metrics.evaluate(scenario, parse_policy("etc"), episodes=3, seed=4, price=0.5)
    sim = scenario.make_simulator(num_envs=3, seed=episode_seeds(4, 3))
    policy = parse_policy("etc")
    total = np.zeros(3)
    for _ in range(sim.num_steps):
        send = policy(sim)
        sim.step(send)
        lead = sim.leader_position()[:, None, :]
        dis = np.sqrt(((sim.x - lead) ** 2).sum(axis=(1, 2)))
        total -= dis / sim.length_scale * sim.dt + 0.5 * send.sum(axis=1) / (sim.n + 1)
    assert res["price"] == 0.5
    assert res["return"] == pytest.approx(float(total.mean()), rel=1e-12)


def test_valid_bounds_of_a_rollout_without_divergence_flags_cover_every_episode():
    """A Rollout built without ``diverged`` (it is optional): one bound per episode, even when
    there are more episodes than time samples."""
    from dataclasses import replace

    scenario = make_scenario("paper-sim-all", horizon=0.02)   # a few steps
    sim = scenario.make_simulator(num_envs=12, seed=0)
    ro = metrics.rollout(sim, parse_policy("etc"))
    assert len(ro.t) < 12
    paper, valid = metrics.valid_bound_curves(scenario, replace(ro, diverged=None))
    want_paper, want_valid = metrics.valid_bound_curves(scenario, ro)
    assert valid.shape == (12, len(ro.t))
    np.testing.assert_array_equal(valid, want_valid)
    np.testing.assert_array_equal(paper, want_paper)


# ------------------------------------------------------------------ learned policies, stacked
def test_evaluate_each_equals_separate_evaluate_runs_for_learned_policies():
    """Learned policies on three base rules and an analytic rule, as `evaluate_each` stacks
    them (one batch for the learned ones, their shared observation features computed once),
    against each one's own `evaluate` run on the same episodes."""
    from etc_envs.baselines.learned import PRETRAINED, LearnedTrigger

    scenario = make_scenario("paper-sim-all", horizon=2.0)
    bases = ["predictive:0.0008,leader=0.0008", "predictive:0.003,leader=0.003", None]
    learned = [LearnedTrigger(PRETRAINED).for_scenario(scenario, base=b) for b in bases]
    # the shipped policy is its base rule (action 0 everywhere); a random mean head makes
    # each network's action depend on its observation, so a wrong row or base shows
    import torch

    gen = torch.Generator().manual_seed(5)
    for k, policy in enumerate(learned):
        head = policy.model.policy.action_net
        with torch.no_grad():
            head.weight.copy_(0.3 * torch.randn(head.weight.shape, generator=gen))
            head.bias.fill_(0.1 * k)
    policies = [*learned, parse_policy("predictive:0.002,leader=0.002")]
    both = metrics.evaluate_each(scenario, policies, episodes=3, seed=21,
                                 prices=[1e-3, 3e-3, 1e-4, 1e-2])
    rates = []
    for policy, price, got in zip(policies, [1e-3, 3e-3, 1e-4, 1e-2], both, strict=True):
        alone = metrics.evaluate(scenario, policy, episodes=3, seed=21, price=price)
        for key in STACK_KEYS:
            np.testing.assert_allclose(got["per_episode"][key], alone["per_episode"][key],
                                       rtol=1e-12, atol=1e-15, err_msg=f"{key} of {policy}")
        assert got["return"] == pytest.approx(alone["return"], rel=1e-12)
        for key in ("events_total", "messages_sent", "messages_delivered", "forced_events"):
            assert got[key] == alone[key], key
        rates.append(got["events_per_agent_per_s"])
    assert len(set(rates)) == len(rates), rates   # four different policies: a swap shows


def test_observe_bases_is_each_observe_bit_for_bit():
    from etc_envs.actions import ThresholdRule
    from etc_envs.observation import observe, observe_bases

    scenario = make_scenario("paper-sim-partial", horizon=1.0)
    sim = scenario.make_simulator(num_envs=3, seed=2)
    rng = np.random.default_rng(0)
    for _ in range(40):
        sim.step(rng.random((3, sim.n + 1)) < 0.3)
    bases = [ThresholdRule(level=0.001, leader=0.002), None,
             ThresholdRule(level=0.02, leader=0.05, sigma=0.3)]
    for got, base in zip(observe_bases(sim, bases), bases, strict=True):
        want = observe(sim, base)
        assert got.dtype == want.dtype and np.array_equal(got, want, equal_nan=True)
    assert not np.array_equal(observe(sim, bases[0]), observe(sim, bases[2]))
