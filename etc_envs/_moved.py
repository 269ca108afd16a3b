"""Aliases of modules that moved: the old import path keeps working for one release."""

from __future__ import annotations

import importlib
import warnings
from collections.abc import Callable


def moved(old: str, new: str) -> tuple[Callable[[str], object], Callable[[], list[str]]]:
    """Warn that module ``old`` is now ``new``; return ``old``'s ``__getattr__``, ``__dir__``.

    A deprecated module is two lines: its docstring and
    ``__getattr__, __dir__ = moved(__name__, "etc_envs.experiments.NAME")`` (PEP 562).
    """
    module = importlib.import_module(new)
    warnings.warn(f"{old} moved to {new}; the old name goes in the next release",
                  DeprecationWarning, stacklevel=3)

    def __getattr__(name: str) -> object:  # noqa: N807 - the module's own hook
        return getattr(module, name)

    def __dir__() -> list[str]:  # noqa: N807
        return dir(module)

    return __getattr__, __dir__
