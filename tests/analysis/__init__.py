"""Tests of etc_envs/analysis.py (log norms, certificates, bounds)."""
