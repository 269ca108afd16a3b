"""--select tuning: a snapshot replaces the start only on a significant
paired J_λ gain on the tuning episodes; the decision is the pure ``choose_snapshot``."""

from __future__ import annotations

import math

import numpy as np
import pytest

from etc_envs import training
from etc_envs.checks import UsageError

EPISODES = 8   # the default --tune-episodes


def _rows(start: np.ndarray, *others: np.ndarray, failed: tuple[bool, ...] = ()) -> list:
    """Table rows as select_candidate builds them: the start first (the reference)."""
    rows = []
    for k, j in enumerate((start, *others)):
        mean, interval = training.paired_gain(j, start)
        rows.append({"steps": 1000 * k, "J": float(np.mean(j)), "dJ": mean,
                     "dJ_low": None if interval is None else interval[0],
                     "dJ_high": None if interval is None else interval[1],
                     "failed": failed[k] if k < len(failed) else False,
                     "reference": k == 0})
    return rows


def _episodes(seed: int = 0) -> np.ndarray:
    """J_λ of the start on 8 tuning episodes: they differ by ±20 % between episodes."""
    return 0.01 * (1 + 0.2 * np.random.default_rng(seed).standard_normal(EPISODES))


def test_a_real_consistent_3_percent_gain_is_kept():
    start = _episodes()
    # 3 % better on every paired episode, with a little episode-to-episode jitter (±0.5 %)
    jitter = 1 + 0.005 * np.random.default_rng(1).standard_normal(EPISODES)
    better = start * 0.97 * jitter
    rows = _rows(start, better)
    assert rows[1]["dJ_high"] < 0   # the paired interval sees it, unpaired noise is ±20 %
    index, reason = training.choose_snapshot(rows)
    assert index == 1 and "significant" in reason


def test_a_noise_only_gain_is_not_kept():
    start = _episodes()
    # a lower mean J that is noise: the paired differences straddle 0 (±10 % per episode)
    noise = 0.1 * np.random.default_rng(2).standard_normal(EPISODES)
    noisy = start * (1 + noise - noise.mean() - 0.01)   # mean 1 % better
    rows = _rows(start, noisy)
    assert rows[1]["J"] < rows[0]["J"]
    assert rows[1]["dJ_low"] < 0 < rows[1]["dJ_high"]
    index, reason = training.choose_snapshot(rows)
    assert index == 0 and "no snapshot" in reason


def test_among_significant_gains_the_least_mean_j_is_kept_and_failures_never():
    start = _episodes()
    small, large = start * 0.97, start * 0.90
    assert training.choose_snapshot(_rows(start, small, large))[0] == 2
    # the larger gain failed (no broadcast on an episode): the smaller one is kept
    assert training.choose_snapshot(_rows(start, small, large,
                                          failed=(False, False, True)))[0] == 1
    # a failed reference gives way to the least J that did not fail, significant or not
    index, reason = training.choose_snapshot(_rows(start, start * 1.01, start * 1.02,
                                                   failed=(True, False, False)))
    assert index == 1 and "reference failed" in reason
    # every snapshot failed: the least J of all, and the reason says so
    index, reason = training.choose_snapshot(_rows(start, large, failed=(True, True)))
    assert index == 1 and "every snapshot failed" in reason


def test_a_snapshot_without_an_interval_is_never_a_significant_gain():
    start = _episodes()
    worse_nan = start * 0.5
    worse_nan[3] = math.nan   # a diverged episode: no interval, no mean
    rows = _rows(start, worse_nan)
    assert rows[1]["dJ_high"] is None and math.isnan(rows[1]["dJ"])
    assert training.choose_snapshot(rows)[0] == 0
    with pytest.raises(UsageError):
        training.choose_snapshot([])
    with pytest.raises(UsageError):
        training.choose_snapshot(rows, reference=2)


def test_too_few_paired_episodes_give_no_interval_and_keep_the_start():
    """Below MIN_PAIRED_EPISODES the percentile bootstrap is too narrow (on 2 episodes it
    calls pure noise a gain a quarter of the time): no interval, the start is kept."""
    few = training.MIN_PAIRED_EPISODES - 1
    start = _episodes()[:few]
    rows = _rows(start, start * 0.9)
    assert rows[1]["dJ"] < 0 and rows[1]["dJ_high"] is None
    assert training.choose_snapshot(rows)[0] == 0
    assert training.paired_gain(start * 0.9, start, minimum=2)[1][1] < 0


def test_paired_gain_is_the_bootstrap_of_the_differences():
    from etc_envs.experiments.stats import bootstrap_ci

    a, b = _episodes(3), _episodes(4)
    mean, interval = training.paired_gain(a, b)
    assert mean == pytest.approx(float(np.mean(a - b)))
    assert interval == bootstrap_ci(a - b)
    assert training.paired_gain(a, a) == (0.0, (0.0, 0.0))


def test_snapshot_line_shows_steps_j_and_the_interval():
    start = _episodes()
    rows = _rows(start, start * 0.97)
    assert training.snapshot_line("lambda0.001", rows[0]).endswith("(the reference)")
    line = training.snapshot_line("lambda0.001", rows[1])
    assert line.startswith("lambda0.001: snapshot at 1000 agent-steps: J_λ ")
    assert f"dJ {rows[1]['dJ']:+.3g} [{rows[1]['dJ_low']:+.3g}, {rows[1]['dJ_high']:+.3g}]" \
        in line


def test_select_candidate_reports_paired_differences_against_the_start(tmp_path,
                                                                        monkeypatch):
    """Through select_candidate: the start (0 steps, the base rule) is the reference (dJ 0),
    a moved snapshot gets dJ, its interval and the reason of the choice."""
    import torch
    from stable_baselines3.common.vec_env import VecMonitor

    from etc_envs.envs.sb3_vec_env import TriggerVecEnv
    from etc_envs.runs import save_model_atomic

    cfg = training.Config(scenarios=("paper-sim-all",), horizon=0.5, tune_episodes=8,
                          base="predictive:0.002,leader=0.002", teams=1, out=str(tmp_path))
    price, paths = 1e-3, []
    tasks = training.task_specs(cfg, price, training.training_scenarios(cfg))
    for steps in (0, 10):
        model = training.build_model(cfg, VecMonitor(TriggerVecEnv(tasks, teams=1, seed=1)),
                                     tmp_path)
        if steps:   # a trained snapshot: its mean head moved (it sends less: a > 0)
            with torch.no_grad():
                model.policy.action_net.bias.fill_(0.5)
        path = tmp_path / f"lambda_{steps}_steps.zip"
        save_model_atomic(model, path, meta=training.policy_meta(cfg, price, tasks))
        paths.append(path)
    monkeypatch.setattr(training, "_STARTS", {})
    chosen, table = training.select_candidate(cfg, price, paths[::-1])   # any order
    assert [r["steps"] for r in table] == [0, 10]
    assert table[0]["reference"] and not table[1]["reference"]
    assert table[0]["dJ"] == 0.0 and (table[0]["dJ_low"], table[0]["dJ_high"]) == (0.0, 0.0)
    assert table[1]["dJ"] == pytest.approx(table[1]["J"] - table[0]["J"])
    assert table[1]["dJ_low"] <= table[1]["dJ"] <= table[1]["dJ_high"]
    index, reason = training.choose_snapshot(table)
    assert chosen["steps"] == table[index]["steps"] and chosen["reason"] == reason
    assert chosen["path"] == str(paths[index])
