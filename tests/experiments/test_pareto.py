"""The benchmark's comparisons: fronts, beyond-the-sweep, hypervolume, paired intervals, J_λ."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from etc_envs.experiments.benchmark import run_benchmark
from etc_envs.experiments.pareto import (
    BEYOND,
    EVENTS,
    PAYLOAD,
    Front,
    compare_policy,
    family_table,
    hypervolume,
    j_table,
    winners,
)
from etc_envs.experiments.report import write_report
from etc_envs.experiments.tuning import (
    FAMILIES,
    TUNE_SEED,
    family_grid,
    family_space,
    front_shift,
    search_family,
    tune_families,
)
from etc_envs.scenarios import make_scenario

EPISODES = 6


def _pt(family, rate, err, label=None, noise=0.0, seed=0, tuned_for=(), scenario="s"):
    """A point whose per-episode values scatter around (rate, err) by ``noise`` (relative)."""
    rng = np.random.default_rng(seed)
    r = rate * (1 + noise * rng.standard_normal(EPISODES))
    e = err * (1 + noise * rng.standard_normal(EPISODES))
    r = r * rate / r.mean()   # exact means
    e = e * err / e.mean() if err else np.zeros(EPISODES)
    return {"scenario": scenario, "family": family, "spec": label or f"{family}@{rate}",
            "label": label or f"{family}@{rate}", "events_per_agent_per_s": rate,
            "comm_error": err, "mean_disagreement": 1.0, "diverged_episodes": 0,
            "episodes": EPISODES, "seed": 0, "tuned_for": list(tuned_for),
            "per_episode": {"events_per_agent_per_s": list(r), "comm_error": list(e),
                            "mean_disagreement": [1.0] * EPISODES}}


# etc: e = 0.1/r (slope -1); periodic: e = 0.2/r; each with two points tuned for prices
POINTS = [
    _pt("always", 200.0, 0.0, label="always", tuned_for=[1.0]),
    _pt("etc", 40.0, 0.0025, seed=1, tuned_for=[1e-5]), _pt("etc", 10.0, 0.01, seed=2),
    _pt("etc", 2.5, 0.04, seed=3, tuned_for=[1e-3]),
    _pt("periodic", 40.0, 0.005, seed=4), _pt("periodic", 10.0, 0.02, seed=5,
                                              tuned_for=[1e-3]),
    _pt("periodic", 2.5, 0.08, seed=6),
]


def test_front_interpolates_log_log_and_flags_beyond_the_sweep():
    front = Front([40, 10, 2.5, 12], [0.0025, 0.01, 0.04, 0.05])   # (12, 0.05) is dominated
    assert len(front) == 3
    assert front.rate_at(0.005) == pytest.approx(20.0)
    assert front.error_at(20.0) == pytest.approx(0.005)
    assert math.isnan(front.rate_at(0.001)) and math.isnan(front.rate_at(0.1))
    assert front.where(error=0.001).startswith(BEYOND) and "> 40" in front.where(error=0.001)
    assert "< 2.5" in front.where(error=0.1)
    assert front.where(error=0.005) == ""
    assert math.isnan(front.error_at(100.0)) and front.where(rate=100.0).startswith(BEYOND)
    assert len(Front([1.0, 2.0], [0.0, math.nan])) == 0   # zero or undefined errors skipped


def test_hypervolume_of_a_staircase():
    box = (1.0, 100.0, 1e-3, 1.0)   # 2 decades x 3 decades
    one = Front([10.0], [1e-2])
    # dominated: rate in [10, 100] (1 decade) x error in [1e-2, 1] (2 decades) = 2 of 6
    assert hypervolume(one, box) == pytest.approx(2 / 6)
    two = Front([10.0, 1.0], [1e-2, 1e-1])
    assert hypervolume(two, box) == pytest.approx((1 * 1 + 1 * 2) / 6)
    assert hypervolume(Front([], []), box) == 0.0
    assert hypervolume(Front([1000.0], [1e-5]), box) == 0.0   # outside the box
    assert hypervolume(Front([1e-3], [1e-9]), box) == pytest.approx(1.0)


def test_compare_policy_ratios_with_paired_intervals():
    policy = _pt("learned", 10.0, 0.005, label="p", noise=0.05, seed=9)
    rows = {r["family"]: r for r in compare_policy(policy, POINTS + [
        _pt("etc", 5.0, 0.02, seed=7)])}
    # etc needs 20 events for 0.005; the policy has 10 -> ratio 0.5; at 10 events etc has 0.01
    assert rows["etc"]["family_rate"] == pytest.approx(20.0)
    assert rows["etc"]["events_ratio"] == pytest.approx(0.5)
    assert rows["etc"]["error_ratio"] == pytest.approx(0.5)
    lo, hi = rows["etc"]["events_ratio_ci"]
    assert lo < 0.5 < hi and hi < 1.0
    # periodic (0.2/r) needs 40 events for 0.005
    assert rows["periodic"]["events_ratio"] == pytest.approx(0.25)
    # the pooled best front is etc's here
    assert rows["best"]["events_ratio"] == pytest.approx(0.5)
    assert "always" not in rows and "learned" not in rows
    # a policy below every family's densest point is beyond the sweep, never a number
    far = _pt("learned", 30.0, 0.0001, label="far")
    rows = {r["family"]: r for r in compare_policy(far, POINTS)}
    assert rows["etc"]["events_where"].startswith(BEYOND)
    assert math.isnan(rows["etc"]["family_rate"]) and rows["etc"]["events_ratio_ci"] is None


def test_best_is_the_best_family_on_its_own_front():
    from etc_envs.experiments.pareto import _best

    fronts = {"etc": Front([40, 10, 2.5], [0.0025, 0.01, 0.04]),      # e = 0.1 / r
              "periodic": Front([40, 10, 2.5], [0.005, 0.02, 0.08]),  # e = 0.2 / r
              "predictive": Front([6.0, 6.5], [0.004, 0.001])}
    # at 0.005 etc needs 20, periodic 40; predictive reaches it with at most 6 events but its
    # value there is beyond its sweep (fewer than its sparsest 6): the best is not a number
    value, where = _best(fronts, error=0.005)
    assert math.isnan(value) and where.startswith("predictive") and "< 6" in where
    # at 0.002 predictive interpolates between its two points
    value, where = _best(fronts, error=0.002)
    assert where == "" and 6.0 < value < 6.5
    # without predictive: the better family, never a mix of two families' points
    two = {k: fronts[k] for k in ("etc", "periodic")}
    assert _best(two, error=0.005) == (pytest.approx(20.0), "")
    assert _best(two, rate=20.0) == (pytest.approx(0.005), "")
    # a family that is beyond its sweep on the side where it can only be worse is ignored
    dense = {**two, "mixed": Front([100, 80], [0.0004, 0.0006])}
    assert _best(dense, error=0.005) == (pytest.approx(20.0), "")
    assert math.isnan(_best(two, error=1e-5)[0])


def test_family_table_and_winners():
    box = (0.5, 200.0, 1e-4, 1.0)
    table = {r["family"]: r for r in family_table(POINTS, box, rates=(5.0, 20.0))}
    assert table["etc"]["hypervolume"] > table["periodic"]["hypervolume"] > 0
    assert table["etc"]["error_at_20"] == pytest.approx(0.005)
    assert table["periodic"]["error_at_5"] == pytest.approx(0.04)
    lo, hi = table["etc"]["hypervolume_ci"]
    assert lo <= table["etc"]["hypervolume"] <= hi
    assert winners(list(table.values()), (5.0, 20.0)) == {"5": "etc", "20": "etc"}
    assert table["best"]["hypervolume"] == pytest.approx(table["etc"]["hypervolume"])
    # a family whose densest point is sparser than the rate, with less error than all others
    sparse = POINTS + [_pt("predictive", 6.0, 1e-4, seed=8), _pt("predictive", 5.5, 1e-3,
                                                                    seed=9)]
    table = family_table(sparse, box, rates=(5.0, 20.0))
    win = winners(table, (5.0, 20.0))
    assert win["20"].startswith("predictive (error < 0.0001")
    assert win["5"] == "etc"


def test_j_table_ranks_the_policy_against_each_family_tuned_for_lambda():
    policy = _pt("learned", 5.0, 0.01, label="p", noise=0.02, seed=3)
    rows = j_table(policy, POINTS, 1e-3, length_scale=1.0, dt=0.005)
    by = {r["who"]: r for r in rows}
    # etc's point tuned for 1e-3: J = 0.04 + 1e-3*2.5; periodic's: 0.02 + 0.01; policy: 0.015
    assert by["etc"]["J"] == pytest.approx(0.0425)
    assert by["periodic"]["J"] == pytest.approx(0.03)
    assert by["policy"]["J"] == pytest.approx(0.015) and by["policy"]["rank"] == 1
    assert by["etc"]["minus_policy"] == pytest.approx(0.0275)
    assert by["etc"]["minus_policy_ci"][0] > 0
    # a price no family point was tuned for: the family is represented by always
    rows = {r["who"]: r for r in j_table(policy, POINTS, 0.5, 1.0, 0.005)}
    assert rows["etc"]["spec"] == "always"


def test_write_report_files(tmp_path):
    sc = make_scenario("paper-sim-all")
    points = [dict(p, scenario=sc.name) for p in POINTS]
    points.append(dict(_pt("learned", 10.0, 0.005, label="mine", noise=0.05), scenario=sc.name,
                       price=1e-3))
    path = write_report(points, tmp_path, {sc.name: sc}, notes=["note line"])
    text = path.read_text()
    assert "note line" in text and "### mine" in text and "λ = 0.001" in text
    assert "| etc |" in text and "hypervolume" in text.lower()
    assert (tmp_path / "pareto.png").read_bytes()[:4] == b"\x89PNG"
    assert (tmp_path / "pareto.csv").read_text().count("\n") == len(points) + 1
    summary = json.loads((tmp_path / "comparison.json").read_text())
    assert summary[sc.name]["winners"]["5"] in FAMILIES
    # the report opens with its verdict: the first table, one row per scenario
    head = text.split("\n## ")[0]
    assert head.index("**Verdict.**") < head.index("note line")
    first_table = [ln for ln in head.splitlines() if ln.startswith("|")]
    assert first_table[0].startswith("| scenario | best at 5 /s | best at 10 /s")
    row = first_table[2]
    assert row.startswith(f"| {sc.name} | etc ")          # etc is the best family here
    compare = {c["family"]: c for c in summary[sc.name]["policies"]["mine"]["compare"]}
    assert f"mine: {compare['best']['events_ratio']:.3g} [" in row


def test_a_report_over_training_seeds_keeps_per_policy_tables_in_json(tmp_path):
    sc = make_scenario("paper-sim-all")
    points = [dict(p, scenario=sc.name) for p in POINTS]
    for lam in (1e-4, 1e-3):
        for seed in range(1, 6):
            points.append(dict(_pt("learned", 10.0 + seed, 0.005, label=f"l{lam}s{seed}",
                                   noise=0.05, seed=seed), scenario=sc.name, price=lam,
                               **{"lambda": lam, "train_seed": seed}))
    path = write_report(points, tmp_path, {sc.name: sc})
    text = path.read_text()
    assert "### l" not in text and "comparison.json" in text
    assert "learned λ=0.0001 (IQM of 5)" in text and "learned λ=0.001 (IQM of 5)" in text
    summary = json.loads((tmp_path / "comparison.json").read_text())
    assert len(summary[sc.name]["policies"]) == 10


def test_every_family_grid_parses_and_tuning_selects_held_out_points():
    from etc_envs.baselines.spec import parse_policy

    sc = make_scenario("paper-sim-all", horizon=2.0)
    for fam in FAMILIES:
        for spec in family_grid(sc, fam):
            parse_policy(spec)
    with pytest.raises(ValueError, match="unknown family"):
        family_grid(sc, "nope")
    rows = tune_families(sc, ("etc", "predictive"), tune_episodes=2, eval_episodes=3,
                         quick=True)
    fams = {r["family"] for r in rows}
    assert fams == {"always", "etc", "predictive"}
    for r in rows:
        assert r["episodes"] == 3 and r["seed"] == 1_000_000
        assert len(r["per_episode"]["comm_error"]) == 3
    etc = [r for r in rows if r["family"] == "etc"]
    assert all(r["on_tuning_front"] or r["tuned_for"] for r in etc)
    search = search_family(sc, "etc", episodes=2, seed=TUNE_SEED, quick=True)
    assert set(family_grid(sc, "etc", quick=True)) <= set(search.specs)   # grid, then more
    assert len(search.specs) > len(family_grid(sc, "etc", quick=True))
    assert {r["spec"] for r in etc} <= set(search.specs)
    assert all(r["search"]["evaluations"] == len(search.specs) for r in etc)
    # the tuner's pick on the tuning seeds is its best there: no evaluated point dominates it
    figures = [(st["events_per_agent_per_s"].mean(), st["comm_error"].mean())
               for st in search.stats]
    for r in etc:
        if r["on_tuning_front"]:
            assert not any(a < r["tune_rate"] and b < r["tune_error"] for a, b in figures)


def test_every_family_but_random_searches_the_leader_threshold():
    from etc_envs.baselines.spec import parse_policy

    sc = make_scenario("paper-sim-all")
    for fam in FAMILIES:
        space = family_space(sc, fam)
        names = [p.name for p in space.params]
        assert ("leader" in names) == (fam != "random"), fam
        for spec in family_grid(sc, fam):
            pol = parse_policy(spec)
            if fam != "random":
                assert "leader=" in spec and pol.leader is not None, spec
    # the leader's threshold is its own: the same followers' level, leaders 16× apart
    levels = {spec.split(",leader=")[0] for spec in family_grid(sc, "predictive")}
    assert len(levels) * 3 == len(family_grid(sc, "predictive"))


def test_front_shift_reads_each_front_in_its_well_conditioned_direction():
    def curve(rate, err):
        return np.log(np.array(rate, float)), np.log(np.array(err, float))

    old = curve([2, 20], [0.1, 0.001])
    assert front_shift(old, old) == 0.0
    # 10 % less error everywhere (a parallel front of log-log slope -2): the rate at the
    # same error falls by 1 - 0.9**0.5 = 5.1 %, the smaller move
    assert front_shift(old, curve([2, 20], [0.09, 0.0009])) == pytest.approx(
        1 - 0.9 ** 0.5, rel=1e-9)
    # slope -1/2: the rate falls by 1 - 0.9**2 = 19 %, the error by 10 %: 10 %
    flat = curve([2, 200], [0.1, 0.01])
    assert front_shift(flat, curve([2, 200], [0.09, 0.009]), window=(1, 1000)) == (
        pytest.approx(0.1, rel=1e-9))
    # a nearly vertical front: rate moves 5 % at once; error at the same rate moves a lot,
    # the rate at the same error only 5 %: the move is 5 %
    steep = curve([2.0, 2.2], [1.0, 0.001])
    moved = front_shift(steep, curve([1.9, 2.09], [1.0, 0.001]))
    assert moved == pytest.approx(0.05, rel=1e-6)
    # outside the rate window nothing counts
    assert front_shift(curve([100, 200], [0.1, 0.01]), curve([100, 200], [0.01, 0.001])) == 0.0


def test_search_converges_only_when_a_finer_round_stops_moving_the_front():
    sc = make_scenario("paper-sim-all", horizon=1.0)
    loose = search_family(sc, "predictive", episodes=1, seed=0, tolerance=10.0, max_rounds=5)
    assert loose.converged and loose.rounds == 2 and len(loose.shifts) == 2
    strict = search_family(sc, "predictive", episodes=1, seed=0, tolerance=-1.0, max_rounds=3)
    assert not strict.converged and strict.rounds == 3
    assert strict.summary(-1.0)["converged"] is False
    assert len(strict.shifts) == 3 and len(set(strict.specs)) == len(strict.specs)


def test_run_benchmark_end_to_end(tmp_path):
    sc = make_scenario("paper-sim-all", horizon=2.0)
    points, report = run_benchmark([sc], tmp_path, policies={"paper": "etc"},
                                   families=("etc", "periodic"), tune_episodes=2,
                                   eval_episodes=3, quick=True)
    text = report.read_text()
    assert "### paper" in text and "| best |" in text
    paper = next(p for p in points if p["label"] == "paper")
    assert paper["bound_violations"] == 0 and paper["threshold_respected"]
    saved = json.loads((tmp_path / "points.json").read_text())
    assert len(saved) == len(points)
    limit = json.loads((tmp_path / "limit.json").read_text())[sc.name]
    assert limit["episodes"] == 2 and limit["horizon"] == 1.0 and limit["lookahead"] == 0.05
    assert [(p["limit"], p["price"]) for p in limit["points"]] == [
        ("clairvoyant", 1e-4), ("clairvoyant", 1e-3), ("causal", 1e-4), ("causal", 1e-3)]
    for p in limit["points"]:
        assert p["family"] == "limit" and p["spec"].startswith("lookahead:0.05")
        assert p["base"]["spec"] in {r["spec"] for r in limit["reference"]}
        assert p["base_events_ratio"] >= 1 - 1e-9   # the base is one of the reference points
        assert p["events_ratio"] > 0
    # paper-sim-all draws nothing after its reset: the causal rows are the clairvoyant ones
    clair, causal = limit["points"][:2], limit["points"][2:]
    for c, k in zip(clair, causal, strict=True):
        assert k["same_as_clairvoyant"] and not c["same_as_clairvoyant"]
        base = ":" + c["base"]["spec"]
        assert k["spec"] == c["spec"].removesuffix(base) + ",futures=1" + base
        assert k["events_ratio"] == c["events_ratio"]
    assert "limits: events ratio to best" in text and "| limit | λ | base |" in text
    assert "causal: = clairvoyant" in text


def test_limit_rows_run_the_causal_limit_where_the_future_is_random():
    from etc_envs.experiments.limit import limit_rows

    sc = make_scenario("noisy-team", horizon=0.25)
    rows = [{"scenario": sc.name, "family": "predictive", "spec": f"predictive:{d}",
             "tuned_for": [1e-3] if d == 0.003 else [], "tune_error": 0.01, "tune_rate": 20.0,
             "diverged_episodes": 0} for d in (0.001, 0.003, 0.01)]
    lim = limit_rows(sc, rows, prices=(1e-3,), episodes=2, lookahead=0.02, futures=2)
    clair, causal = lim["points"]
    assert (clair["limit"], causal["limit"], lim["futures"]) == ("clairvoyant", "causal", 2)
    assert causal["spec"] == "lookahead:0.02,futures=2:predictive:0.003"
    assert not causal["same_as_clairvoyant"] and causal["label"].startswith("limit (causal)")
    # the two decide differently here (one foresees the disturbances, one samples them)
    assert causal["per_episode"]["events_per_agent_per_s"] != clair["per_episode"][
        "events_per_agent_per_s"]
    assert [p["limit"] for p in limit_rows(sc, rows, prices=(1e-3,), episodes=1,
                                           lookahead=0.02, futures=0)["points"]] == [
        "clairvoyant"]


def test_limit_rows_add_the_acks_limit_on_bursty_links():
    from etc_envs.experiments.limit import limit_kinds, limit_rows

    bursty = make_scenario("bursty-team", horizon=0.25)
    assert limit_kinds(bursty, 2) == [("clairvoyant", 0, "true"), ("causal", 2, "true"),
                                      ("acks", 2, "acks")]
    assert limit_kinds(bursty, 0) == [("clairvoyant", 0, "true")]
    # a binding shared channel: lost turns would read as fades, so no acks limit
    assert [k for k, _, _ in limit_kinds(bursty.with_links(capacity=2), 2)] == [
        "clairvoyant", "causal"]
    assert [k for k, _, _ in limit_kinds(bursty.with_links(capacity=11), 2)][-1] == "acks"
    assert [k for k, _, _ in limit_kinds(make_scenario("noisy-team"), 2)] == [
        "clairvoyant", "causal"]
    rows = [{"scenario": bursty.name, "family": "predictive", "spec": f"predictive:{d}",
             "tuned_for": [1e-3] if d == 0.003 else [], "tune_error": 0.01, "tune_rate": 20.0,
             "diverged_episodes": 0} for d in (0.001, 0.003, 0.01)]
    lim = limit_rows(bursty, rows, prices=(1e-3,), episodes=2, lookahead=0.02, futures=1)
    assert [p["limit"] for p in lim["points"]] == ["clairvoyant", "causal", "acks"]
    acks = lim["points"][2]
    assert acks["spec"] == "lookahead:0.02,futures=1,links=acks:predictive:0.003"
    assert acks["label"].startswith("limit (acks)") and not acks["same_as_clairvoyant"]
    assert "events_ratio" in acks and acks["events_per_agent_per_s"] > 0
    # both readings of every limit point: at equal comm_error and at equal rate
    for p in lim["points"]:
        assert {"error_ratio", "error_ratio_ci", "error_where"} <= set(p)
        if p["error_ratio"] is not None and math.isfinite(p["error_ratio"]):
            assert p["error_ratio"] > 0


def test_interpolate_rate_reads_the_front_in_log_log():
    from etc_envs.experiments.fronts import interpolate_rate

    rate = np.array([1.0, 10.0, 100.0, 20.0, 0.0])
    error = np.array([0.1, 0.01, 0.001, 0.05, 0.5])   # (20, 0.05) is dominated; rate 0 dropped
    # halfway in log error between the first two points is halfway in log rate
    assert interpolate_rate(rate, error, 10 ** -1.5) == pytest.approx(10 ** 0.5, rel=1e-12)
    assert interpolate_rate(rate, error, 10 ** -2.25) == pytest.approx(10 ** 1.25, rel=1e-12)
    assert interpolate_rate(rate, error, 0.01) == pytest.approx(10.0, rel=1e-12)
    assert interpolate_rate(rate, error, 0.1 * (1 + 1e-13)) == pytest.approx(1.0, rel=1e-12)
    # the front's own end points are on it
    assert interpolate_rate(rate, error, 0.001) == pytest.approx(100.0, rel=1e-12)
    assert interpolate_rate(rate, error, 0.1) == pytest.approx(1.0, rel=1e-12)
    for outside in (0.2, 0.0005):   # beyond the front: not a number, never an extrapolation
        assert np.isnan(interpolate_rate(rate, error, outside))
    assert np.isnan(interpolate_rate(np.zeros(2), np.array([0.1, 0.2]), 0.1))


def test_a_policy_that_stops_communicating_or_drifts_is_failed(tmp_path):
    """Issue 16 item 5: such a policy is marked FAILED, never reported as 'diverged 0'."""
    from etc_envs.experiments.benchmark import evaluate_policy_row
    from etc_envs.experiments.pareto import failure

    sc = make_scenario("paper-sim-all", horizon=1.0)

    class Never:
        spec = "never"

        def __call__(self, sim):
            return np.zeros((sim.num_envs, sim.n + 1), bool)

    never = evaluate_policy_row(sc, Never(), label="never", episodes=2, seed=0)
    assert never["diverged_episodes"] == 0 and "stops communicating on 2" in never["failed"]
    assert evaluate_policy_row(sc, "etc", label="etc", episodes=2, seed=0)["failed"] == ""
    ell = sc.length_scale
    assert "comm_error" in failure(_pt("learned", 5.0, 2 * ell), sc)
    assert failure(_pt("learned", 5.0, 0.5 * ell), sc) == ""
    # in a report over training seeds: the failed seed is named, and so is the count
    points = [dict(p, scenario=sc.name) for p in POINTS]
    for seed in range(1, 4):
        p = dict(_pt("learned", 10.0 + seed, 0.005 if seed != 2 else 3 * ell,
                     label=f"s{seed}", noise=0.05, seed=seed), scenario=sc.name, price=1e-3,
                 **{"lambda": 1e-3, "train_seed": seed})
        p["failed"] = failure(p, sc)
        points.append(p)
    text = write_report(points, tmp_path, {sc.name: sc}).read_text()
    assert "FAILED: 1 of 3 seeds" in text and "**seed 2: comm_error" in text


def test_a_policy_is_compared_on_the_payload_axis_too():
    """A policy sending 4 numbers per message against families sending 2: at the same events
    ratio its payload ratio is twice as large (issue 16: the comparison per axis)."""
    from etc_envs.experiments.pareto import compare_policy

    def with_payload(p, per_message):
        q = json.loads(json.dumps(p))
        q["payload_per_agent_per_s"] = per_message * q["events_per_agent_per_s"]
        q["per_episode"]["payload_per_agent_per_s"] = [
            per_message * r for r in q["per_episode"]["events_per_agent_per_s"]]
        return q

    fams = [with_payload(p, 2) for p in POINTS]
    policy = with_payload(_pt("learned", 10.0, 0.005, label="mine", noise=0.05), 4)
    events = {c["family"]: c for c in compare_policy(policy, fams)}
    payload = {c["family"]: c for c in compare_policy(policy, fams,
                                                     x="payload_per_agent_per_s")}
    for fam in ("etc", "best"):
        assert payload[fam]["events_ratio"] == pytest.approx(2 * events[fam]["events_ratio"])


# ------------------------------------------------------------------ intervals, written out
def _front_oracle(rates, errors):
    """Non-dominated points with positive finite rate and error, rate ascending (brute force)."""
    pts = [(r, e) for r, e in zip(rates, errors, strict=True)
           if math.isfinite(r) and math.isfinite(e) and r > 0 and e > 0]
    keep = [(r, e) for r, e in pts
            if not any(r2 <= r and e2 <= e and (r2 < r or e2 < e) for r2, e2 in pts)]
    return sorted(keep)


def _interp_oracle(x, xs, ys):
    """Piecewise-linear interpolation of ``ys`` over ascending ``xs`` at ``x`` (NaN outside)."""
    if not xs or x < xs[0] - 1e-12 or x > xs[-1] + 1e-12:
        return math.nan
    for i in range(len(xs) - 1):
        (x0, y0), (x1, y1) = (xs[i], ys[i]), (xs[i + 1], ys[i + 1])
        if x0 <= x <= x1:
            return y0 if x1 == x0 else y0 + (x - x0) / (x1 - x0) * (y1 - y0)
    return ys[0] if x <= xs[0] else ys[-1]


def _rate_at_oracle(front, error):
    by_error = sorted((math.log(e), math.log(r)) for r, e in front)
    return math.exp(_interp_oracle(math.log(error), [a for a, _ in by_error],
                                   [b for _, b in by_error]))


def _error_at_oracle(front, rate):
    return math.exp(_interp_oracle(math.log(rate), [math.log(r) for r, _ in front],
                                   [math.log(e) for _, e in front]))


def _best_oracle(fronts, *, error=None, rate=None):
    """The least reading over ``fronts`` (lists of (rate, error)); NaN where a front beyond
    its sweep, on the side that needs less, has a bound below that least (or none reads)."""
    values, bounds = [], []
    for front in fronts:
        if not front:
            continue
        if error is not None:
            v = _rate_at_oracle(front, error)
            below, bound = error > max(e for _, e in front), min(r for r, _ in front)
        else:
            v = _error_at_oracle(front, rate)
            below, bound = rate > max(r for r, _ in front), min(e for _, e in front)
        if math.isfinite(v):
            values.append(v)
        elif below:
            bounds.append(bound)
    best = min(values) if values else math.nan
    return math.nan if (not values or any(b < best for b in bounds)) else best


def _central_95(samples):
    s = sorted(v for v in samples if math.isfinite(v))
    if not s or len(s) < 0.5 * len(samples):
        return None

    def q(p):
        pos = p * (len(s) - 1)
        lo = math.floor(pos)
        return s[lo] + (pos - lo) * (s[min(lo + 1, len(s) - 1)] - s[lo])

    return q(0.025), q(0.975)


@pytest.mark.parametrize("axis", [EVENTS, PAYLOAD])
def test_compare_policy_intervals_equal_a_paired_bootstrap_written_out(axis):
    # every resample k draws the same episodes (paired_resamples(n, seed)) for the policy
    # and every family point; each family's front is rebuilt from its resampled means and
    # read in log-log at the policy's resampled error (events) or rate (error). On the
    # payload axis the family sends 2 numbers per message with a per-episode scatter of its
    # own, the policy 4, so reading events instead of payload anywhere shows; a cache shared
    # by two families of equal size must give each its own fronts
    from etc_envs.experiments.stats import paired_resamples

    rng = np.random.default_rng(40)

    def with_payload(p, per_message):
        p["per_episode"][PAYLOAD] = list(np.asarray(p["per_episode"][EVENTS]) * per_message
                                         * rng.uniform(0.8, 1.2, EPISODES))
        p[PAYLOAD] = float(np.mean(p["per_episode"][PAYLOAD]))
        return p

    fam = [with_payload(_pt("etc", r, 0.1 / r, noise=0.3, seed=20 + k), 2)
           for k, r in enumerate((2.5, 5.0, 10.0, 20.0, 40.0))]
    other = [with_payload(_pt("periodic", r, 0.3 / r, noise=0.3, seed=50 + k), 2)
             for k, r in enumerate((2.5, 5.0, 10.0, 20.0, 40.0))]
    bare = _pt("mixed", 10.0, 0.004, seed=70)   # no payload: dropped on that axis only
    policy = with_payload(_pt("learned", 9.0, 0.008, label="p", noise=0.3, seed=31), 4)
    idx = paired_resamples(EPISODES, seed=4)

    def means(p, key):
        return np.asarray(p["per_episode"][key])[idx].mean(axis=1)

    cache: dict = {}
    for _ in range(2):   # the second call reads the cache
        rows = {r["family"]: r for r in compare_policy(policy, fam + other + [bare], seed=4,
                                                       samples=True, x=axis, cache=cache)}
        assert ("mixed" in rows) == (axis == EVENTS)
        r_p, e_p = means(policy, axis), means(policy, "comm_error")
        for members, name in ((fam, "etc"), (other, "periodic")):
            fr = np.array([means(p, axis) for p in members])
            fe = np.array([means(p, "comm_error") for p in members])
            ev, er = [], []
            for k in range(idx.shape[0]):
                front = _front_oracle(fr[:, k], fe[:, k])
                ev.append(r_p[k] / _rate_at_oracle(front, e_p[k]))
                er.append(e_p[k] / _error_at_oracle(front, r_p[k]))
            row = rows[name]
            assert np.allclose(row["events_ratio_samples"], ev, rtol=1e-9, equal_nan=True)
            assert row["events_ratio_ci"] == pytest.approx(_central_95(ev), rel=1e-9)
            assert row["error_ratio_ci"] == pytest.approx(_central_95(er), rel=1e-9)
            whole = _front_oracle([p[axis] for p in members], [p["comm_error"] for p in members])
            assert row["events_ratio"] == pytest.approx(
                policy[axis] / _rate_at_oracle(whole, 0.008))
            assert row["error_ratio"] == pytest.approx(
                0.008 / _error_at_oracle(whole, policy[axis]))
        # the best row: per resample, the least of the tuned families' own readings, not a
        # number where a family beyond its sweep could undercut it (its sparsest rate below
        # the least, or, on the error axis, its least error below it)
        tuned = [(m, name) for m, name in ((fam, "etc"), (other, "periodic"), ([bare], "mixed"))
                 if name in rows]
        ev, er = [], []
        for k in range(idx.shape[0]):
            fronts = [_front_oracle([means(p, axis)[k] for p in m],
                                    [means(p, "comm_error")[k] for p in m]) for m, _ in tuned]
            ev.append(r_p[k] / _best_oracle(fronts, error=e_p[k]))
            er.append(e_p[k] / _best_oracle(fronts, rate=r_p[k]))
        assert np.allclose(rows["best"]["events_ratio_samples"], ev, rtol=1e-9, equal_nan=True)
        for key, samples in (("events_ratio_ci", ev), ("error_ratio_ci", er)):
            want = _central_95(samples)
            got = rows["best"][key]
            assert got == (None if want is None else pytest.approx(want, rel=1e-9)), key
        # the case must bite: on each axis most of the best row's samples are numbers
        assert np.isfinite(er).mean() > 0.5


def test_front_and_hypervolume_equal_brute_force_on_random_clouds():
    """Front: the non-dominated points with positive finite figures, by brute force.
    hypervolume: the share of the log-log box's cells (a 400 × 400 raster) under the
    front's staircase, each cell counted where some front point is no worse in both."""
    rng = np.random.default_rng(8)
    box = (0.5, 100.0, 1e-4, 1.0)
    lx = np.linspace(math.log(box[0]), math.log(box[1]), 401)
    ly = np.linspace(math.log(box[2]), math.log(box[3]), 401)
    cx, cy = (lx[1:] + lx[:-1]) / 2, (ly[1:] + ly[:-1]) / 2   # cell centres
    for trial in range(6):
        rates = np.exp(rng.uniform(math.log(0.2), math.log(300.0), 25))
        errors = np.exp(rng.uniform(math.log(3e-5), math.log(3.0), 25))
        if trial % 2:   # points outside the clean domain are dropped, never kept
            rates[:3], errors[3:5] = [0.0, -1.0, math.nan], [math.inf, 0.0]
        front = Front(rates, errors)
        want = _front_oracle(rates, errors)
        assert list(zip(front.rates, front.errors, strict=True)) == want
        fx, fy = np.log([r for r, _ in want]), np.log([e for _, e in want])
        covered = ((fx[:, None, None] <= cx[None, :, None])
                   & (fy[:, None, None] <= cy[None, None, :])).any(axis=0)
        assert hypervolume(front, box) == pytest.approx(covered.mean(), abs=2 * 2 / 400)
        # reading the front: log-log interpolation between neighbours, NaN beyond
        for error in np.exp(rng.uniform(math.log(1e-5), math.log(5.0), 8)):
            got, ref = front.rate_at(error), _rate_at_oracle(want, error) if want else math.nan
            assert (math.isnan(got) and math.isnan(ref)) or got == pytest.approx(ref, rel=1e-9)
        for rate in np.exp(rng.uniform(math.log(0.1), math.log(400.0), 8)):
            got, ref = front.error_at(rate), _error_at_oracle(want, rate) if want else math.nan
            assert (math.isnan(got) and math.isnan(ref)) or got == pytest.approx(ref, rel=1e-9)


def test_compare_policy_defaults_seed_zero_and_no_samples():
    policy = _pt("learned", 10.0, 0.005, label="p", noise=0.2, seed=9)
    points = POINTS + [_pt("etc", 5.0, 0.02, noise=0.2, seed=7)]
    rows = compare_policy(policy, points)
    assert all("events_ratio_samples" not in r for r in rows)
    assert rows == compare_policy(policy, points, seed=0)
    assert rows != compare_policy(policy, points, seed=1)   # the seed reaches the intervals


def test_compare_policy_rows_name_their_point_and_mark_every_value_beyond_the_sweep():
    # each row carries the policy's scenario and label; a value beyond a family's sweep (on
    # either axis) is NaN with the reason and no interval, even where most resamples fall
    # inside the sweep; without a tuned family there is no "best" row
    from etc_envs.experiments.tuning import TUNED_FAMILIES

    etc = [_pt("etc", r, 0.1 / r, scenario="sc") for r in (2.5, 10.0, 40.0)]
    # the policy's mean error is just below the densest point's (0.0025 at 40 events), its
    # mean rate just above: beyond on both axes. Its per-episode scatter is left-skewed, so
    # most paired resamples have a larger error and a smaller rate: inside the sweep
    d = np.array([0.72, -4.06, 1.2, -0.44, 1.26, 1.3])
    d = d - d.mean() - 0.01
    policy = _pt("learned", 40.0 + 0.02, 0.0025 - 2e-6, label="edge", scenario="sc")
    policy["per_episode"].update(events_per_agent_per_s=list(40.0 - 2.0 * d),
                                 comm_error=list(0.0025 + 2e-4 * d))
    rows = compare_policy(policy, etc, seed=2, samples=True)
    assert [r["family"] for r in rows] == ["etc", "best"]
    assert all(r["scenario"] == "sc" and r["label"] == "edge" for r in rows)
    for row in rows:
        assert math.isnan(row["family_rate"]) and math.isnan(row["events_ratio"])
        assert BEYOND in row["events_where"] and row["events_ratio_ci"] is None
        assert math.isnan(row["family_error"]) and math.isnan(row["error_ratio"])
        assert BEYOND in row["error_where"] and row["error_ratio_ci"] is None
    # the precondition that makes the interval checks bite: most resamples are inside
    from etc_envs.experiments.stats import paired_resamples

    idx = paired_resamples(EPISODES, seed=2)
    assert (d[idx].mean(axis=1) > 0).mean() > 0.5
    assert np.isfinite(rows[0]["events_ratio_samples"]).mean() > 0.5
    untuned = [dict(p, family="relative") for p in etc]
    assert "relative" not in TUNED_FAMILIES
    assert [r["family"] for r in compare_policy(policy, untuned)] == ["relative"]


def test_front_reads_its_own_end_points_and_refuses_what_is_not_a_figure():
    front = Front([10.0, 40.0, 2.5], [0.01, 0.0025, 0.04])
    # the front's own end points are inside the sweep, on both axes
    for rate, error in ((2.5, 0.04), (40.0, 0.0025)):
        assert front.rate_at(error) == pytest.approx(rate, rel=1e-12)
        assert front.error_at(rate) == pytest.approx(error, rel=1e-12)
        assert front.where(error=error) == "" and front.where(rate=rate) == ""
    # a one-point front is a point, not nothing
    one = Front([10.0], [0.01])
    assert one.rate_at(0.01) == pytest.approx(10.0) and one.error_at(10.0) == pytest.approx(0.01)
    assert one.where(error=0.01) == "" and one.where(rate=10.0) == ""
    assert Front([], []).where(error=0.01) == "no points"
    # a figure that is not positive is no reading (not a log of zero)
    for bad in (0.0, -1.0, math.nan):
        assert math.isnan(front.rate_at(bad)) and math.isnan(front.error_at(bad))
    # a null (a non-finite figure read back from JSON) is dropped like NaN
    assert len(Front([10.0, 20.0], [None, 0.01])) == 1
    assert len(Front([None, 20.0], [0.02, 0.01])) == 1


def test_best_reads_a_single_point_and_undercuts_on_the_rate_axis():
    from etc_envs.experiments.pareto import _best

    assert _best({"etc": Front([10.0], [0.01])}, error=0.01)[0] == pytest.approx(10.0)
    # at 20 events etc has 0.005; predictive's densest point (5 events, 0.001) already has
    # less error, so at 20 it would have less still: the best is not a number
    fronts = {"etc": Front([10.0, 40.0], [0.01, 0.0025]),
              "predictive": Front([2.0, 5.0], [0.002, 0.001]),
              "dynamic": Front([3.0, 6.0], [0.003, 0.002])}
    value, where = _best(fronts, rate=20.0)
    assert math.isnan(value)
    assert where.count("; ") == 1 and where.startswith("dynamic") and "; predictive" in where
    assert _best({"etc": fronts["etc"]}, rate=20.0) == (pytest.approx(0.005), "")


def test_paired_points_must_share_their_episodes_and_may_hold_nulls():
    from etc_envs.experiments.pareto import _Paired

    a, b = _pt("etc", 10.0, 0.01), _pt("etc", 20.0, 0.005)
    b["per_episode"]["comm_error"][2] = None   # a diverged episode, read back from JSON
    paired = _Paired([a, b], seed=0)
    assert np.isnan(paired.means(b, "comm_error")).any()
    short = dict(a, per_episode={k: v[:3] for k, v in a["per_episode"].items()})
    with pytest.raises(ValueError, match="must share their episodes"):
        _Paired([a, short], seed=0)


def test_best_ranges_over_an_engineered_family_where_it_was_tuned():
    """A better rule is the best rule (issue 27): the opt-in 'filtered' family, when tuned,
    counts in `best` and in the limit's base; absent, the best is the tuned families'."""
    from etc_envs.experiments import limit, pareto
    from etc_envs.experiments.tuning import BEST_FAMILIES, ENGINEERED_FAMILIES, TUNED_FAMILIES

    assert set(TUNED_FAMILIES) | set(ENGINEERED_FAMILIES) <= set(BEST_FAMILIES)
    assert pareto.BEST_FAMILIES is BEST_FAMILIES and limit.BEST_FAMILIES is BEST_FAMILIES
    fronts = {"predictive": Front([2.0, 8.0, 32.0], [4e-3, 2e-3, 1e-3]),
              "filtered": Front([2.0, 8.0, 32.0], [2e-3, 1e-3, 5e-4])}
    assert pareto._best(fronts, rate=8.0)[0] == pytest.approx(1e-3)
    assert pareto._best({"predictive": fronts["predictive"]}, rate=8.0)[0] == \
        pytest.approx(2e-3)
    rows = [{"family": fam, "spec": f"{fam}:x", "tuned_for": [1e-3], "tune_error": e,
             "tune_rate": r} for fam, front in fronts.items()
            for r, e in zip(front.rates, front.errors, strict=True)]
    assert limit._base_for(rows, 1e-3, 1.0)["family"] == "filtered"


def test_benchmark_accepts_the_opt_in_family_and_names_it(tmp_path, capsys):
    from etc_envs.cli import _families, main

    assert _families(["predictive", "filtered"]) == ["predictive", "filtered"]
    assert main(["benchmark", "--out", str(tmp_path / "b"), "--family", "nope"]) == 2
    assert "filtered" in capsys.readouterr().err


def test_the_verdict_reads_a_limit_beyond_the_sweep_at_equal_rate():
    # a limit below the best front's floor has no events ratio; the verdict then gives its
    # comm_error ratio at its rate, the well-conditioned reading there
    from etc_envs.experiments.report import _limit_cell

    beyond = {"limit": "acks", "price": 1e-4, "events_ratio": math.nan,
              "events_where": "beyond the sweep", "error_ratio": 0.9,
              "error_ratio_ci": [0.85, 0.95], "error_where": ""}
    inside = {"limit": "causal", "price": 1e-3, "events_ratio": 0.57,
              "events_ratio_ci": [0.2, 0.7], "events_where": "", "error_ratio": 0.8,
              "error_ratio_ci": [0.7, 0.9], "error_where": ""}
    cell = _limit_cell([inside, beyond])
    assert "acks: λ=0.0001: beyond the sweep (comm_error 0.9 [0.85, 0.95]× at its rate)" in cell
    assert "causal: λ=0.001: 0.57 [0.2, 0.7] /" in cell and "0.8 [" not in cell
    assert "comm_error" not in _limit_cell([dict(beyond, error_ratio=None)])
