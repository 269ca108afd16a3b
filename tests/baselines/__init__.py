"""Tests of etc_envs/baselines/ (trigger rules, the family registry, specs, the lookahead)."""
