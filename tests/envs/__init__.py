"""Tests of the environments: etc_envs/envs/, render.py and the RL libraries' vector APIs."""
