"""Deprecated alias of :mod:`etc_envs.experiments.benchmark` (removed in the next release)."""

from etc_envs._moved import moved

__getattr__, __dir__ = moved(__name__, "etc_envs.experiments.benchmark")
