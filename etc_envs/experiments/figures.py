"""The paper's figures and episode animations, written headless (Figure + Agg, no pyplot).

:func:`paper_figures` runs the paper trigger (:class:`etc_envs.baselines.PaperETC`) for one
episode on each paper scenario and writes PNGs reproducing the paper's figures ("Disagreement matrix
norm" a) and b), the experiment's trajectories and disagreement) plus a broadcast raster and
inter-event-time histogram per scenario; it is ``python -m etc_envs plot paper``.

:func:`save_episode_animation` runs one episode and writes frames of
:class:`etc_envs.render.Renderer` as a GIF (Pillow) or, when ``imageio-ffmpeg`` is installed,
an MP4.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from etc_envs.baselines import PaperETC
from etc_envs.checks import UsageError
from etc_envs.experiments.metrics import Rollout, rollout, valid_bound_curves
from etc_envs.experiments.plots import (
    check_parent_dir,
    new_figure,
    plot_disagreement,
    plot_event_raster,
    plot_inter_event_histogram,
    plot_trajectories,
    save_figure,
)
from etc_envs.render import Renderer
from etc_envs.scenarios import Scenario, make_scenario
from etc_envs.sim.core import Simulator, StepResult

__all__ = ["PAPER_SCENARIOS", "PAPER_FIGURES", "ANIMATION_FORMATS", "paper_figures",
           "save_episode_animation", "check_animation_path", "FrameRecorder"]

#: The scenarios of the paper's figures.
PAPER_SCENARIOS: tuple[str, ...] = ("paper-sim-all", "paper-sim-partial", "paper-experiment")

#: File names :func:`paper_figures` writes, in order.
PAPER_FIGURES: tuple[str, ...] = (
    "disagreement_sim_all.png",
    "disagreement_sim_partial.png",
    "disagreement_sim.png",
    "experiment_trajectories.png",
    "experiment_disagreement.png",
    *(f"inter_event_times_{name}.png" for name in PAPER_SCENARIOS),
)

#: Suffixes :func:`save_episode_animation` writes.
ANIMATION_FORMATS: tuple[str, ...] = ("gif", "mp4")

_PANEL_TITLES = {
    "paper-sim-all": "a) all robots have access to the reference",
    "paper-sim-partial": "b) only robots 1, 2, 5, 9 have access to the reference",
}

Policy = Callable[[Any], np.ndarray]


#: The fewest steps a paper figure's episode may have (a shorter one shows nothing).
MIN_FIGURE_STEPS = 10


def _scaled(name: str, horizon_scale: float) -> Scenario:
    """The paper scenario ``name`` with its horizon multiplied by ``horizon_scale``."""
    scenario = make_scenario(name)
    if horizon_scale != 1.0:
        horizon = scenario.horizon * horizon_scale
        if horizon < MIN_FIGURE_STEPS * scenario.dt:
            least = MIN_FIGURE_STEPS * scenario.dt / scenario.horizon
            raise UsageError(f"horizon scale {horizon_scale:g} gives {name} {horizon:.3g} s, "
                             f"fewer than {MIN_FIGURE_STEPS} steps of dt = {scenario.dt:g} s; "
                             f"take at least {least:.3g}")
        scenario = scenario.with_horizon(horizon)
    return scenario


def _check_out_dir(out_dir: str | os.PathLike[str]) -> Path:
    """Create ``out_dir`` if needed and check it is a writable folder.

    Raises:
        ValueError: it is not a folder, cannot be created or is not writable.
    """
    p = Path(out_dir)
    if p.exists() and not p.is_dir():
        raise UsageError(f"cannot write figures to {os.fspath(out_dir)}: not a directory")
    try:
        p.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"cannot write figures to {os.fspath(out_dir)}: "
                         f"{exc.strerror or exc}") from None
    if not os.access(p, os.W_OK):
        raise UsageError(f"cannot write figures to {os.fspath(out_dir)}: not writable")
    return p


def _disagreement_panel(ax: Any, scenario: Scenario, ro: Rollout, title: str) -> None:
    paper, valid = valid_bound_curves(scenario, ro)
    plot_disagreement(ax, ro.t, ro.disagreement[0], paper[0], valid[0], scenario.units)
    ax.set_title(title, fontsize="small")


def _single_disagreement(scenario: Scenario, ro: Rollout, title: str) -> Any:
    fig = new_figure(figsize=(6.4, 4.4), layout="constrained")
    _disagreement_panel(fig.add_subplot(1, 1, 1), scenario, ro, title)
    return fig


def _inter_event_figure(scenario: Scenario, ro: Rollout) -> Any:
    fig = new_figure(figsize=(9.0, 6.0), layout="constrained")
    grid = fig.add_gridspec(2, 1, height_ratios=[1.4, 1.0])
    plot_event_raster(fig.add_subplot(grid[0]), ro.sent[0], ro.dt)
    ax_h = fig.add_subplot(grid[1])
    plot_inter_event_histogram(ax_h, ro.sent[0], ro.dt)
    ax_h.set_title("inter-event times, all agents", fontsize="small")
    fig.suptitle(f"{scenario.name}: paper trigger, inter-event times")
    return fig


def paper_figures(out_dir: str | os.PathLike[str], seed: int = 0,
                  horizon_scale: float = 1.0) -> list[Path]:
    """Write the PNGs reproducing the paper's figures into ``out_dir``.

    Runs one episode of the paper trigger (``PaperETC()``) per paper scenario and writes
    :data:`PAPER_FIGURES`: ``‖δ(t)‖`` with the paper's printed bound and the valid bound for
    both simulation cases (one file each and both side by side), the experiment's
    trajectories (solid) with each robot's reference (dashed: the leader's path shifted by the
    robot's 60 cm formation offset) and its ``‖δ(t)‖``, and a broadcast raster plus
    inter-event-time histogram per scenario.

    Args:
        out_dir: folder for the PNGs (created if missing).
        seed: seed of every simulator.
        horizon_scale: multiplies every scenario's horizon (e.g. 0.1 for a quick look).

    Returns:
        The paths written, in the order of :data:`PAPER_FIGURES`.

    Raises:
        ValueError: bad ``seed`` or ``horizon_scale``, or ``out_dir`` cannot take figures.
    """
    if isinstance(seed, bool) or int(seed) != seed or seed < 0:
        raise UsageError(f"seed must be a non-negative integer, got {seed!r}")
    scale = float(horizon_scale)
    if not (math.isfinite(scale) and scale > 0):
        raise UsageError(f"horizon scale must be a positive finite number, got {horizon_scale!r}")
    scenarios = {name: _scaled(name, scale) for name in PAPER_SCENARIOS}   # checks the horizon
    out = _check_out_dir(out_dir)   # the folder only once every input is known to be good
    rollouts: dict[str, Rollout] = {}
    for name, scenario in scenarios.items():
        sim = scenario.make_simulator(num_envs=1, seed=int(seed))
        rollouts[name] = rollout(sim, PaperETC(), record_positions=True)

    written: list[Path] = []

    def save(fig: Any, name: str) -> None:
        written.append(save_figure(fig, out / name))

    sim_names = ("paper-sim-all", "paper-sim-partial")
    for name in sim_names:
        title = f"Disagreement matrix norm, {_PANEL_TITLES[name]}"
        save(_single_disagreement(scenarios[name], rollouts[name], title),
             f"disagreement_sim_{name.rsplit('-', 1)[1]}.png")
    fig = new_figure(figsize=(12.0, 4.6), layout="constrained")
    for k, name in enumerate(sim_names):
        _disagreement_panel(fig.add_subplot(1, 2, k + 1), scenarios[name], rollouts[name],
                            _PANEL_TITLES[name])
    fig.suptitle("Disagreement matrix norm (paper trigger)")
    save(fig, "disagreement_sim.png")

    exp, ro = scenarios["paper-experiment"], rollouts["paper-experiment"]
    assert ro.positions is not None and ro.leader is not None  # record_positions=True
    fig = new_figure(figsize=(7.5, 6.5), layout="constrained")
    ax = fig.add_subplot(1, 1, 1)
    plot_trajectories(ax, ro.positions[0], ro.leader[0], exp.units, offsets=exp.offsets)
    ax.set_title("Trajectories on the sinusoidal reference (60 cm formation; dashed: "
                 "references)", fontsize="small")
    save(fig, "experiment_trajectories.png")
    save(_single_disagreement(exp, ro, "Norm of the disagreement matrix (experiment)"),
         "experiment_disagreement.png")

    for name in PAPER_SCENARIOS:
        save(_inter_event_figure(scenarios[name], rollouts[name]),
             f"inter_event_times_{name}.png")
    return written


def _frame_steps(num_steps: int, max_frames: int) -> np.ndarray:
    """At most ``max_frames`` step indices in ``0..num_steps``, first and last included."""
    if num_steps + 1 <= max_frames:
        return np.arange(num_steps + 1)
    return np.unique(np.round(np.linspace(0, num_steps, max_frames)).astype(int))


def check_animation_path(path: str | os.PathLike[str]) -> tuple[Path, str]:
    """Fail early when ``path`` cannot take an animation; returns ``(path, format)``.

    Raises:
        ValueError: unknown suffix, MP4 without ``imageio-ffmpeg``, a directory, or a folder
            that is not writable or cannot be created (below a file).
    """
    p = Path(path)
    fmt = p.suffix.lstrip(".").lower()
    if fmt not in ANIMATION_FORMATS:
        raise UsageError(f"cannot write animation {os.fspath(path)}: unsupported format "
                         f"{fmt or '(none)'!r}; use .gif or .mp4")
    if fmt == "mp4":
        try:
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise UsageError(f"cannot write animation {os.fspath(path)}: MP4 needs "
                             "imageio-ffmpeg; install it (pip install imageio-ffmpeg) "
                             "or write a .gif") from None
    if p.is_dir():
        raise UsageError(f"cannot write animation {os.fspath(path)}: it is a directory")
    check_parent_dir(p, f"cannot write animation {os.fspath(path)}")
    return p, fmt


class FrameRecorder:
    """Collects the frames of an episode as it runs (a ``rollout(..., on_step=...)`` hook).

    Called with ``(sim, k, result)`` after reset (``k = 0``, ``result = None``) and after
    every step ``k``; it renders environment 0 at no more than ``max_frames`` evenly spaced
    steps (broadcasting agents ringed red, :class:`etc_envs.render.Renderer`).

    Args:
        num_steps: the episode's steps.
        fps: frames per second of the animation.
        max_frames: largest number of frames.
        width: frame width in pixels.
        height: frame height in pixels.
    """

    def __init__(self, num_steps: int, fps: int = 20, max_frames: int = 200, *,
                 width: int = 400, height: int = 400) -> None:
        if int(fps) < 1 or int(max_frames) < 1:
            raise UsageError(f"fps and max_frames must be >= 1, got {fps} and {max_frames}")
        self.fps = int(fps)
        self.renderer = Renderer(width, height, fps=self.fps)
        self.keep = set(_frame_steps(int(num_steps), int(max_frames)).tolist())
        self.frames: list[np.ndarray] = []

    def __call__(self, sim: Simulator, k: int, result: StepResult | None) -> None:
        """Render step ``k`` of ``sim`` if it is one of the kept steps."""
        if k in self.keep:
            flash = None if result is None else result.sent
            self.frames.append(self.renderer.render(sim, flash=flash))

    def save(self, path: str | os.PathLike[str]) -> Path:
        """Write the frames as a GIF (Pillow) or MP4 (``imageio-ffmpeg``); returns the path.

        Raises:
            ValueError: bad format or path; MP4 without ``imageio-ffmpeg``; nothing recorded.
        """
        p, fmt = check_animation_path(path)
        if not self.frames:
            raise UsageError("no frames recorded: run an episode with this recorder first")
        try:
            p.parent.mkdir(parents=True, exist_ok=True)
            if fmt == "gif":
                from PIL import Image

                images = [Image.fromarray(f) for f in self.frames]
                images[0].save(p, save_all=True, append_images=images[1:],
                               duration=max(1, round(1000 / self.fps)), loop=0)
            else:
                import imageio_ffmpeg

                size = (self.renderer.width, self.renderer.height)
                writer = imageio_ffmpeg.write_frames(os.fspath(p), size, fps=self.fps,
                                                     macro_block_size=1)
                writer.send(None)
                for f in self.frames:
                    writer.send(np.ascontiguousarray(f).tobytes())
                writer.close()
        except OSError as exc:
            raise UsageError(f"cannot write animation {os.fspath(path)}: {exc}") from None
        return p


def save_episode_animation(scenario: Scenario, policy: Policy, path: str | os.PathLike[str],
                           seed: int = 0, fps: int = 20, max_frames: int = 200, *,
                           width: int = 400, height: int = 400,
                           safety_threshold: float | None = None) -> Path:
    """Run one episode of ``policy`` on ``scenario`` and save it as a GIF or MP4.

    The episode runs once, through :func:`etc_envs.experiments.metrics.rollout` with a
    :class:`FrameRecorder` (``simulate --animation`` records the frames of the episode it
    reports the same way).

    Args:
        scenario: the scenario.
        policy: ``policy(sim) -> (1, n+1)`` send mask (``reset(sim)`` called if present).
        path: output file, ``.gif`` (Pillow) or ``.mp4`` (needs ``imageio-ffmpeg``).
        seed: seed of the simulator.
        fps: frames per second of the animation.
        max_frames: largest number of frames.
        width: frame width in pixels.
        height: frame height in pixels.
        safety_threshold: broadcast cap forced by the core.

    Returns:
        The path written.

    Raises:
        ValueError: bad format, numbers or path; MP4 without ``imageio-ffmpeg``.
    """
    check_animation_path(path)
    sim = scenario.make_simulator(num_envs=1, seed=seed, safety_threshold=safety_threshold)
    recorder = FrameRecorder(sim.num_steps, fps, max_frames, width=width, height=height)
    rollout(sim, policy, on_step=recorder)
    return recorder.save(path)
