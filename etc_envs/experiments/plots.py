"""Figures of recorded episodes and Pareto fronts (matplotlib, headless).

Everything draws on :class:`matplotlib.figure.Figure` objects with a
:class:`~matplotlib.backends.backend_agg.FigureCanvasAgg` canvas; pyplot's global state is never
touched, so the functions work without a display and from several threads.

The ``plot_*`` functions draw on an ``Axes`` the caller owns and return it, so other commands
can compose them; :func:`simulation_figure` is the figure of ``simulate --plot``;
:func:`save_figure` writes any figure.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import NullFormatter

from etc_envs.checks import UsageError
from etc_envs.experiments.fronts import pareto_mask
from etc_envs.experiments.metrics import inter_event_times, valid_bound_curves

if TYPE_CHECKING:  # pragma: no cover - typing only
    from etc_envs.experiments.metrics import Rollout
    from etc_envs.scenarios import Scenario

__all__ = [
    "plot_disagreement",
    "plot_trajectories",
    "plot_event_raster",
    "plot_inter_event_histogram",
    "plot_pareto",
    "simulation_figure",
    "new_figure",
    "check_figure_path",
    "check_output_dir",
    "check_parent_dir",
    "save_figure",
]

_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "<", ">", "h")


def new_figure(figsize: tuple[float, float] = (8.0, 5.0), **kwargs: Any) -> Figure:
    """A figure attached to an Agg canvas (no pyplot, no display needed)."""
    fig = Figure(figsize=figsize, **kwargs)
    FigureCanvasAgg(fig)
    return fig


def _positive(y: np.ndarray) -> np.ndarray:
    """Values for a log axis: non-positive entries become NaN (not drawn)."""
    y = np.asarray(y, dtype=float)
    return np.where(y > 0, y, np.nan)


def plot_disagreement(ax: Axes, t: np.ndarray, disagreement: np.ndarray,
                      paper_bound: np.ndarray | None = None,
                      valid_bound: np.ndarray | None = None, units: str = "m") -> Axes:
    """Draw ``‖δ(t)‖`` with the paper's printed bound and the valid bound on a log axis.

    Args:
        ax: axes to draw on.
        t: times ``(T+1,)`` in s.
        disagreement: ``‖δ(t)‖_F`` ``(T+1,)``.
        paper_bound: the paper's bound ``(T+1,)`` (NaN where it does not exist) or ``None``.
        valid_bound: the bound valid for the simulated trigger ``(T+1,)`` or ``None``.
        units: length unit for the y label.

    Returns:
        ``ax``.
    """
    t = np.asarray(t, dtype=float)
    ax.plot(t, _positive(disagreement), color="C0", lw=1.5, label=r"$\|\delta(t)\|$")
    if paper_bound is not None and np.isfinite(paper_bound).any():
        ax.plot(t, _positive(paper_bound), color="C3", ls="--", lw=1.2,
                label="paper bound (eq. disagreementNorm)")
    if valid_bound is not None and np.isfinite(valid_bound).any():
        ax.plot(t, _positive(valid_bound), color="C2", ls="-.", lw=1.2, label="valid bound")
    ax.set_yscale("log")
    ax.set_xlabel("time t (s)")
    ax.set_ylabel(rf"disagreement $\|\delta(t)\|$ ({units})")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(loc="best", fontsize="small")
    return ax


def plot_trajectories(ax: Axes, positions: np.ndarray, leader: np.ndarray | None = None,
                      units: str = "m", offsets: np.ndarray | None = None) -> Axes:
    """Draw follower paths (solid) and the leader's reference path (dashed).

    With formation ``offsets``, robot ``i``'s own reference ``x_L(t) + o_i`` is drawn dashed
    in its colour too, as in the paper's experiment figure.

    Args:
        ax: axes to draw on.
        positions: physical follower points ``(T+1, n, 2)`` (formation offsets applied).
        leader: leader positions ``(T+1, 2)`` or ``None``.
        units: length unit for the axis labels.
        offsets: formation offsets ``(n, 2)`` (needs ``leader``), or ``None``.

    Returns:
        ``ax``.

    Raises:
        ValueError: the shapes do not match.
    """
    pos = np.asarray(positions, dtype=float)
    if pos.ndim != 3 or pos.shape[-1] != 2:
        raise UsageError(f"positions must have shape (T+1, n, 2), got {pos.shape}")
    n = pos.shape[1]
    lead = None if leader is None else np.asarray(leader, dtype=float)
    if lead is not None:
        if lead.shape != (pos.shape[0], 2):
            raise UsageError(f"leader must have shape ({pos.shape[0]}, 2), got {lead.shape}")
        ax.plot(lead[:, 0], lead[:, 1], "k--", lw=1.5, label="reference (leader)")
        ax.plot(lead[0, 0], lead[0, 1], "ko", ms=5)
    if offsets is not None:
        off = np.asarray(offsets, dtype=float)
        if lead is None or off.shape != (n, 2):
            raise UsageError(f"offsets need a leader path and shape ({n}, 2), got {off.shape}")
    for i in range(n):
        color = f"C{i % 10}"
        if offsets is not None:
            ref = lead + off[i]
            ax.plot(ref[:, 0], ref[:, 1], "--", color=color, lw=1.0, alpha=0.6)
        ax.plot(pos[:, i, 0], pos[:, i, 1], "-", color=color, lw=1.0,
                label=f"robot {i + 1}" if n <= 10 else None)
        ax.plot(pos[0, i, 0], pos[0, i, 1], "o", color=color, ms=3, mfc="none")
        ax.plot(pos[-1, i, 0], pos[-1, i, 1], "o", color=color, ms=4)
    ax.set_xlabel(f"x ({units})")
    ax.set_ylabel(f"y ({units})")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize="x-small", ncol=2)
    return ax


def plot_event_raster(ax: Axes, sent: np.ndarray, dt: float) -> Axes:
    """Draw one row of tick marks per agent at its broadcast times (row ``L``: the leader).

    Args:
        ax: axes to draw on.
        sent: one episode's send masks ``(T, n+1)``, column 0 the leader.
        dt: step (s); step ``k`` is drawn at ``k·dt``.

    Returns:
        ``ax``.
    """
    mask = np.asarray(sent, dtype=bool)
    if mask.ndim != 2:
        raise UsageError(f"sent must have shape (T, n+1), got {mask.shape}")
    times = [np.flatnonzero(col) * float(dt) for col in mask.T]
    ax.eventplot(times, lineoffsets=np.arange(mask.shape[1]), linelengths=0.8, linewidths=0.6,
                 colors=["k"] + [f"C{i % 10}" for i in range(mask.shape[1] - 1)])
    labels = ["L"] + [str(i) for i in range(1, mask.shape[1])]
    step = max(1, mask.shape[1] // 12)
    ax.set_yticks(np.arange(mask.shape[1])[::step], labels[::step])
    ax.set_ylim(-0.6, mask.shape[1] - 0.4)
    ax.invert_yaxis()
    ax.set_xlim(0.0, mask.shape[0] * float(dt))
    ax.set_xlabel("time t (s)")
    ax.set_ylabel("agent")
    ax.set_title(f"broadcasts ({int(mask.sum())} in all)", fontsize="small")
    return ax


def plot_inter_event_histogram(ax: Axes, sent: np.ndarray, dt: float, bins: int = 40) -> Axes:
    """Histogram of inter-event times over all agents of one episode (log-spaced bins).

    Args:
        ax: axes to draw on.
        sent: one episode's send masks ``(T, n+1)``.
        dt: step (s).
        bins: number of bins.

    Returns:
        ``ax``.
    """
    gaps = [g for g in inter_event_times(sent, dt) if g.size]
    values = np.concatenate(gaps) if gaps else np.empty(0)
    values = values[values > 0]
    if values.size == 0:
        ax.text(0.5, 0.5, "no inter-event times", ha="center", va="center",
                transform=ax.transAxes)
    else:
        lo, hi = values.min(), values.max()
        if hi > lo:
            edges = np.geomspace(lo, hi, bins + 1)
            ax.set_xscale("log")
        else:
            edges = np.linspace(lo - 0.5 * dt, hi + 0.5 * dt, 2)
        ax.hist(values, bins=edges, color="C0", alpha=0.8)
        ax.axvline(float(dt), color="C3", ls="--", lw=1, label=f"dt = {dt:g} s")
        ax.legend(loc="best", fontsize="small")
    ax.set_xlabel("inter-event time (s)")
    ax.set_ylabel("count")
    return ax


def plot_pareto(ax: Axes, points: Sequence[Mapping[str, Any]], *,
                x_key: str = "events_per_agent_per_s", y_key: str = "mean_disagreement",
                family_key: str = "family", units: str | None = None,
                connect: bool = True) -> Axes:
    """Scatter event rate against an error, one marker per family, fronts connected.

    Points with 95 % intervals (``ci95[x_key]`` / ``ci95[y_key]``, as the ``evaluate`` JSON
    and the benchmark rows carry them) get error bars. ``learned`` points are drawn as large
    stars, labelled by their ``label``.

    Args:
        ax: axes to draw on.
        points: dicts with at least ``family``, ``x_key`` and ``y_key``.
        x_key: key of the x value (event rate).
        y_key: key of the y value (``mean_disagreement`` or ``comm_error``).
        family_key: key of the family name.
        units: length unit for the y label.
        connect: join each family's Pareto-optimal points with a line.

    Returns:
        ``ax``.
    """
    families: dict[str, list[Mapping[str, Any]]] = {}
    for p in points:
        try:
            x, y = float(p[x_key]), float(p[y_key])
        except (KeyError, TypeError, ValueError) as exc:
            raise UsageError(f"Pareto point {dict(p)!r} lacks a numeric {exc}") from None
        if np.isfinite(x) and np.isfinite(y) and x > 0 and y > 0:
            families.setdefault(str(p.get(family_key, "?")), []).append(p)
    for k, (family, members) in enumerate(families.items()):
        arr = np.array([(float(p[x_key]), float(p[y_key])) for p in members])
        color, marker = f"C{k % 10}", _MARKERS[k % len(_MARKERS)]
        learned = family == "learned"
        xerr, yerr = _interval_bars(members, x_key, arr[:, 0]), _interval_bars(
            members, y_key, arr[:, 1])
        if xerr is not None or yerr is not None:
            ax.errorbar(arr[:, 0], arr[:, 1], xerr=xerr, yerr=yerr, fmt="none",
                        ecolor=color, elinewidth=0.8, alpha=0.7, zorder=2)
        ax.scatter(arr[:, 0], arr[:, 1], color=color, marker="*" if learned else marker,
                   s=120 if learned else 28, label=family, zorder=3,
                   edgecolors="k" if learned else "none", linewidths=0.5)
        if learned:
            for p, (x, y) in zip(members, arr, strict=True):
                ax.annotate(str(p.get("label", "")), (x, y), fontsize="x-small",
                            xytext=(4, 4), textcoords="offset points")
        elif connect and len(arr) > 1:
            front = arr[pareto_mask(arr[:, 0], arr[:, 1])]
            front = front[np.argsort(front[:, 0])]
            ax.plot(front[:, 0], front[:, 1], "-", color=color, lw=1.0, alpha=0.8)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.xaxis.set_minor_formatter(NullFormatter())   # no crowded minor labels on short spans
    ax.set_xlabel("events per agent per second (1/s)")
    label = y_key.replace("_", " ")
    ax.set_ylabel(label + (f" ({units})" if units else ""))
    ax.grid(True, which="both", alpha=0.3)
    if families:
        ax.legend(loc="best", fontsize="small")
    return ax


def _interval_bars(points: Sequence[Mapping[str, Any]], key: str, values: np.ndarray
                   ) -> np.ndarray | None:
    """``(2, k)`` error-bar lengths from each point's ``ci95[key]`` (None if none has one)."""
    bars = np.zeros((2, len(points)))
    found = False
    for j, p in enumerate(points):
        ci = (p.get("ci95") or {}).get(key)
        if ci is not None:
            bars[:, j] = (max(values[j] - ci[0], 0.0), max(ci[1] - values[j], 0.0))
            found = True
    return bars if found else None


def simulation_figure(scenario: Scenario, rollout: Rollout, policy_name: str,
                      episode: int = 0) -> Figure:
    """The ``simulate --plot`` figure of one recorded episode.

    Panels: ``‖δ(t)‖`` with the paper's and the valid bound (log axis), the trajectories
    (reference dashed, robots solid) and a broadcast raster per agent.

    Args:
        scenario: the scenario the rollout ran on (for bounds and units).
        rollout: a rollout recorded with ``record_positions=True``.
        policy_name: shown in the title.
        episode: which episode of the batch to draw.

    Raises:
        ValueError: the rollout has no positions or ``episode`` is out of range.
    """
    if rollout.positions is None:
        raise UsageError("the rollout has no positions; record it with record_positions=True")
    if not 0 <= episode < rollout.disagreement.shape[0]:
        raise UsageError(f"episode {episode} out of range 0..{rollout.disagreement.shape[0] - 1}")
    paper, valid = valid_bound_curves(scenario, rollout)
    fig = new_figure(figsize=(12.0, 7.5), layout="constrained")
    grid = fig.add_gridspec(2, 2, height_ratios=[3.0, 1.2])
    ax_d = fig.add_subplot(grid[0, 0])
    ax_x = fig.add_subplot(grid[0, 1])
    ax_e = fig.add_subplot(grid[1, :])
    plot_disagreement(ax_d, rollout.t, rollout.disagreement[episode], paper[episode],
                      valid[episode], scenario.units)
    ax_d.set_title("disagreement and bounds", fontsize="small")
    leader = None if rollout.leader is None else rollout.leader[episode]
    plot_trajectories(ax_x, rollout.positions[episode], leader, scenario.units)
    ax_x.set_title("trajectories", fontsize="small")
    plot_event_raster(ax_e, rollout.sent[episode], rollout.dt)
    fig.suptitle(f"{scenario.name}, policy {policy_name}")
    return fig


def check_figure_path(path: str | os.PathLike[str]) -> None:
    """Fail early when ``path`` cannot take a figure (unknown format, parent not a folder).

    Raises:
        ValueError: naming the path and the reason.
    """
    p = Path(path)
    fmt = p.suffix.lstrip(".").lower()
    supported = FigureCanvasAgg.get_supported_filetypes()
    if fmt not in supported:
        raise UsageError(f"cannot write figure {os.fspath(path)}: unsupported format "
                         f"{fmt or '(none)'!r}; use one of {', '.join(sorted(supported))}")
    if p.is_dir():
        raise UsageError(f"cannot write figure {os.fspath(path)}: it is a directory")
    check_parent_dir(p, f"cannot write figure {os.fspath(path)}")


def check_parent_dir(path: str | os.PathLike[str], prefix: str) -> None:
    """Fail early unless the folder of ``path`` exists writable or can be created.

    The nearest existing ancestor of ``path`` (its folder, or the folder above a missing one)
    must be a writable directory; nothing is created.

    Args:
        path: a file or folder to be written.
        prefix: the start of the error message (``"cannot write figure X"``).

    Raises:
        ValueError: ``"{prefix}: {ancestor} is not a directory"`` or ``"... is not writable"``.
    """
    for parent in Path(path).absolute().parents:
        if parent.exists():
            if not parent.is_dir():
                raise UsageError(f"{prefix}: {parent} is not a directory")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise UsageError(f"{prefix}: {parent} is not writable")
            return


def check_output_dir(path: str | os.PathLike[str], what: str = "output") -> Path:
    """Fail early unless ``path`` is, or can be created as, a writable folder (nothing created).

    Args:
        path: the folder.
        what: what goes there, for the message (``"cannot write {what} to PATH: ..."``).

    Returns:
        ``path`` as a :class:`~pathlib.Path`.

    Raises:
        ValueError: ``path`` exists and is not a folder, is not writable, or sits below a file
            or an unwritable folder.
    """
    p = Path(path)
    prefix = f"cannot write {what} to {os.fspath(path)}"
    if p.exists():
        if not p.is_dir():
            raise UsageError(f"{prefix}: it exists and is not a folder")
        if not os.access(p, os.W_OK | os.X_OK):
            raise UsageError(f"{prefix}: not writable")
        return p
    check_parent_dir(p, prefix)
    return p


def save_figure(fig: Figure, path: str | os.PathLike[str], dpi: int = 120) -> Path:
    """Write ``fig`` to ``path`` (format from the suffix), creating parent folders.

    Returns:
        The path written.

    Raises:
        ValueError: the figure cannot be written; the message names the path.
    """
    p = Path(path)
    check_figure_path(p)
    try:
        p.parent.mkdir(parents=True, exist_ok=True)
        if fig.canvas is None or not isinstance(fig.canvas, FigureCanvasAgg):
            FigureCanvasAgg(fig)
        fig.savefig(p, dpi=dpi)
    except (OSError, ValueError) as exc:
        raise UsageError(f"cannot write figure {os.fspath(path)}: {exc}") from None
    return p
