"""RGB frames of one environment of a :class:`~etc_envs.sim.core.Simulator` (matplotlib, no screen).

The frame shows the leader's reference path (dashed) and the leader (star), the followers at
:meth:`~etc_envs.sim.core.Simulator.positions` (with a heading tick for unicycles), the digraph
edges as arrows ``j → i`` for ``w_ij > 0`` (robot *i* listens to robot *j*), the leader links
(dotted arrows to the robots with ``m_i = 1``), a red ring on every agent that broadcast this
step, and the time and disagreement ``‖δ‖_F`` as text.

Frames are drawn with :class:`matplotlib.figure.Figure` on a :class:`FigureCanvasAgg` directly,
so no global backend is selected and nothing needs a display. :class:`Renderer` keeps one figure
and its artists and only updates their data per frame; :func:`render_frame` is the one-shot form.
"""

from __future__ import annotations

import warnings

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection, PolyCollection
from matplotlib.figure import Figure

from etc_envs.checks import UsageError
from etc_envs.sim.core import Simulator

__all__ = ["Renderer", "render_frame"]

_TRAIL_SAMPLES = 200      # points on the drawn reference path
_MARGIN = 0.15            # view margin, fraction of the team's extent
_ROBOT_SIZE = 0.025       # robot radius as a fraction of the view span (arrow end gap)
_HEAD_SIZE = 0.025        # arrowhead length as a fraction of the view span
_TICK_SIZE = 0.05         # heading tick length as a fraction of the view span
_FOLLOWER_COLOR = "tab:blue"
_LEADER_COLOR = "tab:orange"
_FLASH_COLOR = "tab:red"


def _arrows(tails: np.ndarray, heads: np.ndarray, gap: float, head: float
            ) -> tuple[np.ndarray, np.ndarray]:
    """Shaft segments ``(k, 2, 2)`` and arrowhead triangles ``(k, 3, 2)`` from tails to heads."""
    d = heads - tails
    length = np.maximum(np.linalg.norm(d, axis=-1, keepdims=True), 1e-12)
    u = d / length
    perp = np.stack([-u[:, 1], u[:, 0]], axis=-1)
    # stop short of both robots' markers so the arrowhead stays visible
    gap = np.minimum(gap, 0.3 * length)
    start, tip = tails + gap * u, heads - gap * u
    base = tip - head * u
    shafts = np.stack([start, base], axis=1)
    triangles = np.stack([tip, base + 0.5 * head * perp, base - 0.5 * head * perp], axis=1)
    return shafts, triangles


class Renderer:
    """Draws frames of one environment of a simulator, reusing one matplotlib figure.

    Args:
        width: frame width in pixels.
        height: frame height in pixels.
        fps: frames per second of the ``human`` window.
    """

    _warned_headless = False  # warn once per process that ``human`` mode has no window

    def __init__(self, width: int = 400, height: int = 400, fps: float = 30.0) -> None:
        if int(width) < 16 or int(height) < 16:
            raise UsageError(f"frame must be at least 16x16 pixels, got {width}x{height}")
        self.width, self.height, self.fps = int(width), int(height), float(fps)
        dpi = 100.0
        self.figure = Figure(figsize=(self.width / dpi, self.height / dpi), dpi=dpi)
        self.canvas = FigureCanvasAgg(self.figure)
        ax = self.figure.add_axes((0.0, 0.0, 1.0, 1.0))
        ax.set_axis_off()
        self.axes = ax
        (self._trail,) = ax.plot([], [], ls="--", lw=1.0, color="0.6", zorder=1)
        self._edges = LineCollection([], colors="0.45", linewidths=0.8, zorder=2)
        self._edge_heads = PolyCollection([], facecolors="0.45", edgecolors="none", zorder=2)
        self._links = LineCollection([], colors=_LEADER_COLOR, linewidths=0.8,
                                     linestyles=":", zorder=2)
        self._link_heads = PolyCollection([], facecolors=_LEADER_COLOR, edgecolors="none",
                                          zorder=2)
        self._ticks = LineCollection([], colors="k", linewidths=1.5, zorder=4)
        for artist in (self._edges, self._edge_heads, self._links, self._link_heads,
                       self._ticks):
            ax.add_collection(artist)
        (self._robots,) = ax.plot([], [], "o", ms=7, color=_FOLLOWER_COLOR, zorder=3)
        (self._leader,) = ax.plot([], [], "*", ms=13, color=_LEADER_COLOR, zorder=3)
        (self._flash,) = ax.plot([], [], "o", ms=15, mfc="none", mec=_FLASH_COLOR, mew=2.0,
                                 zorder=5)
        self._text = ax.text(0.02, 0.98, "", transform=ax.transAxes, va="top", ha="left",
                             family="monospace", fontsize=8, zorder=6)
        self._window = None

    # ---------------------------------------------------------------- frames
    def render(self, sim: Simulator, env_index: int = 0, flash: np.ndarray | None = None
               ) -> np.ndarray:
        """Draw environment ``env_index`` of ``sim``.

        Args:
            sim: the simulator.
            env_index: which environment of the batch.
            flash: agents that broadcast this step, ``(n+1,)`` or ``(B, n+1)`` bool (column 0:
                the leader); ``None`` draws no flash.

        Returns:
            The frame, ``(height, width, 3)`` uint8.
        """
        b, n = sim.num_envs, sim.n
        k = int(env_index)
        if not 0 <= k < b:
            raise UsageError(f"env_index must lie in 0..{b - 1}, got {env_index}")
        robots = sim.positions()[k]
        leader = sim.leader_position()[k]
        view = self._set_view(np.vstack([robots, leader[None]]), sim.init_spread)
        gap, head = _ROBOT_SIZE * view, _HEAD_SIZE * view

        times = np.broadcast_to(np.linspace(0.0, sim.horizon, _TRAIL_SAMPLES), (b, _TRAIL_SAMPLES))
        trail = sim.reference.position(times)[k]
        self._trail.set_data(trail[:, 0], trail[:, 1])
        self._robots.set_data(robots[:, 0], robots[:, 1])
        self._leader.set_data([leader[0]], [leader[1]])

        # w_ij > 0: robot i listens to robot j, an arrow j → i
        listener, speaker = np.nonzero(sim.topology.weights)
        shafts, tips = _arrows(robots[speaker], robots[listener], gap, head)
        self._edges.set_segments(shafts)
        self._edge_heads.set_verts(tips)
        hears = np.flatnonzero(sim.topology.leader_access)
        shafts, tips = _arrows(np.repeat(leader[None], hears.size, axis=0), robots[hears],
                               gap, head)
        self._links.set_segments(shafts)
        self._link_heads.set_verts(tips)

        headings = getattr(sim.dynamics, "headings", None)
        if headings is not None and np.shape(headings) == (b, n):
            theta = headings[k]
            tip = robots + _TICK_SIZE * view * np.stack([np.cos(theta), np.sin(theta)], axis=-1)
            self._ticks.set_segments(np.stack([robots, tip], axis=1))
        else:
            self._ticks.set_segments([])

        if flash is None:
            self._flash.set_data([], [])
        else:
            mask = np.asarray(flash, dtype=bool)
            mask = mask[k] if mask.ndim == 2 else mask
            if mask.shape != (n + 1,):
                raise UsageError(f"flash has shape {np.shape(flash)}, expected ({n + 1},) "
                                 f"or ({b}, {n + 1})")
            points = np.vstack([leader[None], robots])[mask]
            self._flash.set_data(points[:, 0], points[:, 1])

        self._text.set_text(f"t = {sim.t[k]:7.3f} s\n‖δ‖ = {sim.disagreement()[k]:.4g}\n"
                            f"events = {int(sim.events[k].sum())}")
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()

    def _set_view(self, points: np.ndarray, min_span: float) -> float:
        """Fit the view to ``points`` with equal aspect; returns the larger view span."""
        lo, hi = points.min(axis=0), points.max(axis=0)
        centre = 0.5 * (lo + hi)
        span = max(float((hi - lo).max()) * (1.0 + 2 * _MARGIN), 2.0 * min_span, 1e-6)
        aspect = self.width / self.height
        half_x, half_y = 0.5 * span * max(aspect, 1.0), 0.5 * span * max(1.0 / aspect, 1.0)
        self.axes.set_xlim(centre[0] - half_x, centre[0] + half_x)
        self.axes.set_ylim(centre[1] - half_y, centre[1] + half_y)
        return 2.0 * max(half_x, half_y)

    # ---------------------------------------------------------------- window
    def show(self, frame: np.ndarray) -> None:
        """Show ``frame`` in a matplotlib window; without a GUI backend warn once, do nothing."""
        import matplotlib.pyplot as plt  # only ``human`` mode touches pyplot's backend
        from matplotlib.backends import BackendFilter, backend_registry

        interactive = backend_registry.list_builtin(BackendFilter.INTERACTIVE)
        if plt.get_backend().lower() not in interactive:
            if not Renderer._warned_headless:
                warnings.warn(f"render_mode='human' needs an interactive matplotlib backend, "
                              f"got {plt.get_backend()!r}; frames are not shown",
                              RuntimeWarning, stacklevel=4)
                Renderer._warned_headless = True
            return
        if self._window is None or not plt.fignum_exists(self._window[0].number):
            fig = plt.figure(figsize=(self.width / 100.0, self.height / 100.0))
            ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
            ax.set_axis_off()
            self._window = (fig, ax.imshow(frame))
        else:
            self._window[1].set_data(frame)
        plt.pause(1.0 / self.fps)

    def close(self) -> None:
        """Close the ``human`` window, if one is open."""
        if self._window is not None:
            import matplotlib.pyplot as plt

            plt.close(self._window[0])
            self._window = None


def render_frame(sim: Simulator, env_index: int = 0, width: int = 400, height: int = 400,
                 flash: np.ndarray | None = None) -> np.ndarray:
    """One frame of environment ``env_index`` of ``sim`` (see :meth:`Renderer.render`).

    Builds a fresh figure per call; keep a :class:`Renderer` to draw many frames.

    Args:
        sim: the simulator.
        env_index: which environment of the batch.
        width: frame width in pixels.
        height: frame height in pixels.
        flash: agents that broadcast this step, ``(n+1,)`` or ``(B, n+1)`` bool, or ``None``.

    Returns:
        ``(height, width, 3)`` uint8.
    """
    return Renderer(width, height).render(sim, env_index=env_index, flash=flash)
