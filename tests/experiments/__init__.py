"""Tests of etc_envs/experiments/: evaluation, stats, fronts, tuning, report, benchmark, plots."""
