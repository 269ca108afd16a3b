"""Optional ``numba`` kernels for the dense single-integrator step (``pip install etc-envs[fast]``).

The numpy code of :class:`~etc_envs.sim.core.Simulator` is the reference; these kernels fuse
its elementwise work (broadcasts, episode statistics, the leader term of the control law,
the advance, the twin, the observation features) into a few compiled loops that do the same
floating-point operations in the same order, so they give the same bits. The operations
whose summation order numpy does not define (the ``H x̂`` products, the ``einsum`` norms,
the in-neighbours' rate product) stay numpy calls between the kernels. Every random draw
stays in the simulator's numpy generators.

The kernels are used when ``numba`` is importable, ``ETC_ENVS_NUMBA`` is not ``0`` and the
simulator's configuration is one they cover (:func:`covers`); otherwise nothing here is
imported. They are compiled on first use and cached on disk (``cache=True``).
"""

from __future__ import annotations

import importlib.util
import os
from types import SimpleNamespace
from typing import Any

import numpy as np

__all__ = ["enabled", "kernels", "covers", "ENV_VAR"]

#: Set to ``0`` to keep the numpy path even where numba is installed.
ENV_VAR = "ETC_ENVS_NUMBA"

_KERNELS: SimpleNamespace | None = None

#: The kernels' array arguments (numba ignores the annotations: it types each call's arguments).
Array = np.ndarray


def enabled() -> bool:
    """Whether the kernels may be used: numba is importable and ``ETC_ENVS_NUMBA != 0``."""
    if os.environ.get(ENV_VAR, "1").strip() in ("0", "false", "False", "no", "off"):
        return False
    return importlib.util.find_spec("numba") is not None


def covers(sim: Any) -> bool:
    """Whether the kernels cover ``sim``'s configuration (checked once, at construction).

    Dense path, single integrators, ideal links with a zero-order hold (no loss, no delay and
    no shared channel that binds: ``links.copies`` is False), no feed-forward and one ``H``
    for the batch (no randomized weights). Position noise is checked per step.
    """
    return (not sim.sparse and not sim.links.copies and not sim.first_order
            and sim._ff is None and getattr(sim.law, "_neg_H", None) is not None
            and sim.single_integrator and enabled())


def kernels() -> SimpleNamespace:
    """The compiled kernels (numba is imported, and they are compiled, on the first call)."""
    global _KERNELS
    if _KERNELS is None:
        _KERNELS = _build()
    return _KERNELS


def _build() -> SimpleNamespace:
    """Compile (or load from numba's cache) every kernel; the helpers first."""
    from numba import njit

    jit = njit(cache=True)
    module = globals()
    for name in ("_npmax", "_npmin", "_lead_into"):   # the kernels call the compiled ones
        module[name] = jit(module[name])
    return SimpleNamespace(**{name: jit(module["_" + name]) for name in (
        "error_norm", "broadcast", "advance", "settle", "observe")})


# ---------------------------------------------------------------- the kernels (plain Python)
# numba compiles them in _build; they read as the numpy formulas they replace.


def _npmax(a: float, b: float) -> float:   # np.maximum: NaN wins
    return a if (a > b or a != a) else b


def _npmin(a: float, b: float) -> float:   # np.minimum: NaN wins
    return a if (a < b or a != a) else b


def _error_norm(xh: Array, meas: Array, e: Array,
                err: Array) -> None:  # pragma: no cover (compiled)
    """``e = x̂ − x̃`` (agent-major) and ``‖e_i‖`` ``(B, n+1)``."""
    n1, b = xh.shape[0], xh.shape[1]
    for j in range(n1):
        for k in range(b):
            e0 = xh[j, k, 0] - meas[j, k, 0]
            e1 = xh[j, k, 1] - meas[j, k, 1]
            e[j, k, 0] = e0
            e[j, k, 1] = e1
            err[k, j] = np.sqrt(e0 * e0 + e1 * e1)


def _broadcast(send: Array, forced: Array, use_cap: bool, cap: float, err: Array, xh: Array,
               meas: Array, t: Array, last_event: Array, has_event: Array, min_gap: Array,
               events: Array, forced_events: Array, g: Array, max_hold: Array,
               listeners: Array, sent: Array, cum_sent: Array,
               cum_delivered: Array) -> None:  # pragma: no cover (compiled)
    """Safety cap, ``x̂ ← x̃`` for the senders, events, gaps, hold ratio, messages."""
    b, n1 = send.shape
    for k in range(b):
        tk = t[k]
        ratio = 0.0
        count = 0
        for j in range(n1):
            if use_cap and err[k, j] >= cap and not send[k, j]:
                forced[k, j] = True
                send[k, j] = True
                forced_events[k, j] += 1
            if send[k, j]:
                xh[j, k, 0] = meas[j, k, 0]
                xh[j, k, 1] = meas[j, k, 1]
                if has_event[k, j]:
                    min_gap[k, j] = _npmin(min_gap[k, j], tk - last_event[k, j])
                has_event[k, j] = True
                last_event[k, j] = tk
                events[k, j] += 1
                count += listeners[j]
                w = 0.0
            else:
                w = err[k, j]
            ratio = w if j == 0 else _npmax(ratio, w)
        max_hold[k] = _npmax(max_hold[k], ratio / g[k])
        sent[k] = count
        cum_sent[k] += count
        cum_delivered[k] += count


def _lead_into(u: Array, alpha_m: Array, all_rows: bool,
               x0: Array) -> None:  # pragma: no cover (compiled)
    """``u_i += α m_i x̂_L`` (every row, or the rows that hear the leader)."""
    n, b = u.shape[0], u.shape[1]
    for i in range(n):
        a = alpha_m[i]
        if all_rows or a != 0.0:
            for k in range(b):
                u[i, k, 0] = u[i, k, 0] + a * x0[k, 0]
                u[i, k, 1] = u[i, k, 1] + a * x0[k, 1]


def _advance(u: Array, alpha_m: Array, all_rows: bool, xh: Array, pos: Array,
             max_speed: Array, twin: bool, twin_u: Array, twin_pos: Array, dt: float,
             has_kick: bool, kick: Array, t: Array, steps: Array, use_table: bool,
             times: Array, table: Array, xl_next: Array, d_main: Array, d_twin: Array,
             d_comm: Array) -> bool:  # pragma: no cover (compiled)
    """Leader terms, top speed, the twin's and the team's moves, ``t``, ``δ`` buffers.

    With ``use_table`` ``x_L(t + dt)`` comes from the reference table (``times``, ``table``)
    as :meth:`~etc_envs.sim.references.LeaderSignal.at` reads it, else from ``xl_next``;
    returns ``False``, having changed nothing, when some ``t + dt`` is off the table's grid.
    """
    n, b = u.shape[0], u.shape[1]
    if use_table:
        last = times.shape[0] - 1
        for k in range(b):
            row = steps[k] + 1
            if row > last or times[row] != t[k] + dt:
                return False
        for k in range(b):
            xl_next[k, 0] = table[steps[k] + 1, k, 0]
            xl_next[k, 1] = table[steps[k] + 1, k, 1]
    _lead_into(u, alpha_m, all_rows, xh[0])
    for k in range(b):
        top = 0.0
        for i in range(n):
            sq = u[i, k, 0] * u[i, k, 0] + u[i, k, 1] * u[i, k, 1]
            top = sq if i == 0 else _npmax(top, sq)
        max_speed[k] = _npmax(max_speed[k], np.sqrt(top))
    if twin:
        _lead_into(twin_u, alpha_m, all_rows, twin_pos[0])
    for i in range(n):
        for k in range(b):
            for c in range(2):
                if twin:
                    twin_pos[i + 1, k, c] = twin_pos[i + 1, k, c] + twin_u[i, k, c] * dt
                pos[i + 1, k, c] = pos[i + 1, k, c] + u[i, k, c] * dt
                if has_kick:
                    pos[i + 1, k, c] = pos[i + 1, k, c] + kick[i, k, c]
                    if twin:
                        twin_pos[i + 1, k, c] = twin_pos[i + 1, k, c] + kick[i, k, c]
    for k in range(b):
        t[k] = t[k] + dt
        steps[k] += 1
        pos[0, k, 0] = xl_next[k, 0]
        pos[0, k, 1] = xl_next[k, 1]
        for i in range(n):
            for c in range(2):
                d_main[k, i, c] = pos[i + 1, k, c] - xl_next[k, c]
                if twin:
                    d_twin[k, i, c] = twin_pos[i + 1, k, c] - xl_next[k, c]
                    d_comm[i, k, c] = pos[i + 1, k, c] - twin_pos[i + 1, k, c]
    return True


def _settle(dis: Array, twin: bool, ideal: Array, dt: float, limit: float, integral: Array,
            diverged: Array) -> bool:  # pragma: no cover (compiled)
    """``∫‖δ‖ dt`` and the divergence flags (of the twin too); whether any was flagged now."""
    flagged = False
    for k in range(dis.shape[0]):
        integral[k] = integral[k] + dis[k] * dt
        if not dis[k] <= limit:
            diverged[k] = True
            flagged = True
    if twin:
        for k in range(dis.shape[0]):
            if not ideal[k] <= limit:
                diverged[k] = True
                flagged = True
    return flagged


def _observe(e: Array, g: Array, sup: float, t: Array, last_event: Array, dt100: float,
             dt: float, vl: Array, u: Array, horizon: float, in_w: Array, rate: Array,
             template: Array, oldest_fill: Array, newest_fill: Array, newest_cap: Array,
             diverged: bool, clip: float, out: Array) -> None:  # pragma: no cover (compiled)
    """:func:`etc_envs.observation.observe` without a base rule, into float32 ``out``."""
    n1, b = e.shape[0], e.shape[1]
    dim = template.shape[1]
    row = np.empty(dim)
    age = np.empty(n1)
    for k in range(b):
        gk = g[k]
        scale = dt / gk
        for j in range(n1):
            age[j] = (t[k] - last_event[k, j]) / dt100
        for j in range(n1):
            for f in range(dim):
                row[f] = template[j, f]
            row[1] = e[j, k, 0] / gk
            row[2] = e[j, k, 1] / gk
            row[3] = gk / sup
            row[4] = age[j]
            if j == 0:
                row[5] = vl[k, 0] * scale
                row[6] = vl[k, 1] * scale
            else:
                row[5] = u[j - 1, k, 0] * scale
                row[6] = u[j - 1, k, 1] * scale
                row[11] = in_w[j - 1] / 10.0
            row[0] = np.sqrt(row[1] * row[1] + row[2] * row[2])
            row[7] = np.sqrt(row[5] * row[5] + row[6] * row[6])
            row[10] = t[k] / horizon
            row[12] = row[0]
            old = age[0] + oldest_fill[j, 0]
            new = age[0] + newest_fill[j, 0]
            for i in range(1, n1):
                old = _npmax(old, age[i] + oldest_fill[j, i])
                new = _npmin(new, age[i] + newest_fill[j, i])
            row[15] = _npmax(old, 0.0)
            row[16] = _npmin(new, newest_cap[j])
            row[17] = rate[k, j]
            for f in range(dim):
                v = row[f]
                if diverged:
                    if v != v:
                        v = 0.0
                    elif v == np.inf:
                        v = clip
                    elif v == -np.inf:
                        v = -clip
                v = _npmin(_npmax(v, -clip), clip)
                out[k, j, f] = np.float32(v)
