"""Tests of training: etc_envs/training.py, sweep.py, runs.py."""
