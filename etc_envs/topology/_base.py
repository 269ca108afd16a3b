"""The topology package's lowest layer: its limits and the checks and formatting helpers.

Shared by :mod:`~etc_envs.topology.graph`, :mod:`~etc_envs.topology._codec`,
:mod:`~etc_envs.topology.io` and :mod:`~etc_envs.topology.presets`; it imports no other
module of the package.
"""

from __future__ import annotations

import math
import numbers
import reprlib
from collections.abc import Iterable
from typing import Any

import numpy as np

from etc_envs.checks import UsageError, is_integer, is_real

#: Largest follower count the readers and generators accept. A topology is stored sparse, so
#: no dense (n, n) matrix is needed (at this size one would take 2 GiB); the limit keeps the
#: JSON files, the generators and the sparse analyses (:mod:`etc_envs.analysis`) in seconds.
MAX_ROBOTS = 16_384
#: Largest edge weight and leader gain alpha. Gains beyond this are numerically meaningless
#: (the control law is integrated with a step dt >= 1e-6 s) and keep every derived quantity
#: (L + alpha M, its symmetric part, norms, K, epsilon) far from floating-point overflow.
MAX_GAIN = 1e12


# --------------------------------------------------------------------------- helpers

_is_int = is_integer   # (the shared checks of etc_envs.checks)
_is_real = is_real


_REPR = reprlib.Repr()
_REPR.maxstring = _REPR.maxother = 60
_REPR.maxlong = 40
_REPR.maxlist = _REPR.maxtuple = _REPR.maxdict = _REPR.maxset = 8
_REPR.maxlevel = 3


def _short(x: Any) -> str:
    """``repr(x)`` shortened for an error message (long strings, numbers, lists cut with ...).

    Never builds the full repr of a large value, so a 5 MB field costs nothing to report.
    """
    return _REPR.repr(x)


def _cut(text: str, limit: int = 120) -> str:
    """``text`` itself when short, else its start and end around ``...``."""
    if len(text) <= limit:
        return text
    return f"{text[:limit - 40]}...{text[-30:]}"


def _fmt(x: float) -> str:
    """Format a number for an error message (``-1`` stays ``-1``, ``nan`` stays ``nan``)."""
    if isinstance(x, float) and x.is_integer():
        return repr(x)
    if isinstance(x, numbers.Integral) and not -(10**40) < x < 10**40:
        return _short(x)
    return str(x)


def _to_float(x: Any) -> float:
    """``float(x)`` for a real number, with integers too large for a float giving ``inf``."""
    try:
        return float(x)
    except OverflowError:
        return math.inf if x > 0 else -math.inf


def _check_alpha(alpha: Any) -> float:
    """Validate the leader gain and return it as a float.

    Raises:
        ValueError: If ``alpha`` is not a positive finite real number at most ``MAX_GAIN``.

    """
    if not _is_real(alpha) or not math.isfinite(_to_float(alpha)) or _to_float(alpha) <= 0.0:
        shown = _fmt(alpha) if _is_real(alpha) else repr(alpha)
        if len(shown) > 40:
            shown = f"{shown[:37]}..."
        raise UsageError(f"alpha must be a positive finite number, got {shown}")
    if float(alpha) > MAX_GAIN:
        raise UsageError(f"alpha must be at most {MAX_GAIN:g}, got {_fmt(float(alpha))}")
    return float(alpha)


def _robot_id(x: Any, what: str) -> int:
    """Return ``x`` as an int robot id, or raise naming ``what`` if it is not an integer."""
    if not _is_int(x):
        raise UsageError(f"{what}: robot ids must be integers, got {_short(x)}")
    return int(x)


def _links_to_access(links: Iterable[Any], n: int) -> np.ndarray:
    """Convert 1-based leader links to a 0/1 access vector of length ``n``.

    Raises:
        ValueError: On non-integer, out-of-range or duplicate robot ids.

    """
    if isinstance(links, (str, bytes)) or not isinstance(links, Iterable):
        raise UsageError(f"leader links must be a list of robot ids, got {_short(links)}")
    access = np.zeros(n, dtype=float)
    for raw in links:
        i = _robot_id(raw, f"leader link {_short(raw)}")
        if not 1 <= i <= n:
            raise UsageError(f"leader link {_fmt(i)} names robot {_fmt(i)}, but robots are "
                             f"numbered 1..{n}")
        if access[i - 1]:
            raise UsageError(f"duplicate leader link {i}")
        access[i - 1] = 1.0
    return access
