"""Deprecated alias of :mod:`etc_envs.experiments.robustness` (removed in the next release)."""

import warnings

from etc_envs.experiments import robustness as _moved

warnings.warn(f"{__name__} moved to {_moved.__name__}; the old name goes in the next "
              "release", DeprecationWarning, stacklevel=2)


def __getattr__(name: str) -> object:
    return getattr(_moved, name)


def __dir__() -> list[str]:
    return dir(_moved)
