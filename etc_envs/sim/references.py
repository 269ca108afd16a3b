"""Leader (reference robot) trajectories with analytic derivatives.

Every reference maps times to planar positions and velocities, vectorised: ``position(t)``
and ``velocity(t)`` accept an array of any shape and return that shape plus a trailing
axis of length 2. Batched references (one trajectory per environment, such as
:class:`RandomSmoothReference`) take times whose *leading* axis is the batch axis.

Units are those of the scenario: metres and seconds for the simulation scenarios,
centimetres and seconds for the paper's experiment (as printed in the paper).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from etc_envs.checks import UsageError

__all__ = [
    "Reference",
    "PaperSimulationReference",
    "ExperimentSinusoid",
    "Circle",
    "Lemniscate",
    "Line",
    "RandomSmoothReference",
    "StopAndGo",
    "ReferenceTable",
    "LeaderSignal",
    "REFERENCE_TABLE_LIMIT",
    "make_reference",
]


class Reference:
    """Base class: a leader trajectory ``x_L(t)`` with its analytic derivative."""

    #: Number of independent trajectories (``None`` for a single shared trajectory).
    batch_size: int | None = None

    def position(self, t: ArrayLike) -> np.ndarray:
        """Leader position ``x_L(t)``, shape ``t.shape + (2,)``."""
        raise NotImplementedError

    def velocity(self, t: ArrayLike) -> np.ndarray:
        """Analytic leader velocity ``dx_L/dt``, shape ``t.shape + (2,)``."""
        raise NotImplementedError

    def resample(self, rng: np.random.Generator, indices: np.ndarray | None = None) -> None:
        """Draw new random parameters for the given batch rows (no-op for fixed references)."""


@dataclass
class PaperSimulationReference(Reference):
    """The paper's simulation reference (section IV), metres and seconds.

    ``x = (sin(0.2t)e^{0.007t} + 5e^{-0.001t} + 0.7 sin(0.04t) + 0.07t)·e^{0.005t}``,
    ``y = (sin(0.2t)e^{0.007t} + 10e^{-0.001t} + 0.7 sin(0.04t))·e^{-0.005t}``.
    The paper states ``‖ẋ_L‖ ≤ 0.43``; that holds on ``t ∈ [0, ≈29.9 s]`` and the speed grows
    past it later (the exponentials), so scenarios estimate ``c_r`` over their own horizon.
    """

    def _parts(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        s = np.sin(0.2 * t) * np.exp(0.007 * t)
        ds = (0.2 * np.cos(0.2 * t) + 0.007 * np.sin(0.2 * t)) * np.exp(0.007 * t)
        w = 0.7 * np.sin(0.04 * t)
        dw = 0.028 * np.cos(0.04 * t)
        ex = np.exp(-0.001 * t)
        return s, ds, w, dw, ex

    def position(self, t: ArrayLike) -> np.ndarray:  # noqa: D102
        t = np.asarray(t, dtype=float)
        s, _, w, _, ex = self._parts(t)
        x = (s + 5 * ex + w + 0.07 * t) * np.exp(0.005 * t)
        y = (s + 10 * ex + w) * np.exp(-0.005 * t)
        return np.stack([x, y], axis=-1)

    def velocity(self, t: ArrayLike) -> np.ndarray:  # noqa: D102
        t = np.asarray(t, dtype=float)
        s, ds, w, dw, ex = self._parts(t)
        fx = s + 5 * ex + w + 0.07 * t
        dfx = ds - 0.005 * ex + dw + 0.07
        fy = s + 10 * ex + w
        dfy = ds - 0.01 * ex + dw
        vx = (dfx + 0.005 * fx) * np.exp(0.005 * t)
        vy = (dfy - 0.005 * fy) * np.exp(-0.005 * t)
        return np.stack([vx, vy], axis=-1)


@dataclass
class ExperimentSinusoid(Reference):
    """The paper's experiment reference, centimetres and seconds, as printed.

    ``x = 20 cos(0.018 t) + 10``, ``y = 0.14 t`` for ``0 ≤ t ≤ 49 s``. The paper says the
    top speed was ``c_r = 20 cm/s``; the printed formula gives about 0.31 cm/s on that
    interval (reached at ``t = 49 s``). We keep the formula as printed (``time_scale = 1``) and
    compute ``c_r`` from it; ``time_scale`` lets a user speed the trajectory up
    (``x(t) = f(time_scale·t)``) to explore what the authors may have meant.
    """

    amplitude: float = 20.0  # cm
    frequency: float = 0.018  # rad/s
    offset: float = 10.0  # cm
    climb: float = 0.14  # cm/s
    time_scale: float = 1.0

    def position(self, t: ArrayLike) -> np.ndarray:  # noqa: D102
        s = self.time_scale * np.asarray(t, dtype=float)
        x = self.amplitude * np.cos(self.frequency * s) + self.offset
        return np.stack([x, self.climb * s], axis=-1)

    def velocity(self, t: ArrayLike) -> np.ndarray:  # noqa: D102
        s = self.time_scale * np.asarray(t, dtype=float)
        vx = -self.amplitude * self.frequency * np.sin(self.frequency * s) * self.time_scale
        vy = np.full_like(s, self.climb * self.time_scale)
        return np.stack([vx, vy], axis=-1)


@dataclass
class Circle(Reference):
    """Uniform circular motion: speed ``radius·|angular_speed|``."""

    radius: float = 2.0
    angular_speed: float = 0.2  # rad/s
    center: tuple[float, float] = (0.0, 0.0)

    def position(self, t: ArrayLike) -> np.ndarray:  # noqa: D102
        phase = self.angular_speed * np.asarray(t, dtype=float)
        return np.stack(
            [self.center[0] + self.radius * np.cos(phase),
             self.center[1] + self.radius * np.sin(phase)], axis=-1)

    def velocity(self, t: ArrayLike) -> np.ndarray:  # noqa: D102
        phase = self.angular_speed * np.asarray(t, dtype=float)
        k = self.radius * self.angular_speed
        return np.stack([-k * np.sin(phase), k * np.cos(phase)], axis=-1)


@dataclass
class Lemniscate(Reference):
    """Lemniscate of Gerono ``(scale·sin(ωt), scale·sin(ωt)cos(ωt))``."""

    scale: float = 2.0
    angular_speed: float = 0.15  # rad/s

    def position(self, t: ArrayLike) -> np.ndarray:  # noqa: D102
        phase = self.angular_speed * np.asarray(t, dtype=float)
        return np.stack([self.scale * np.sin(phase),
                         self.scale * np.sin(phase) * np.cos(phase)], axis=-1)

    def velocity(self, t: ArrayLike) -> np.ndarray:  # noqa: D102
        phase = self.angular_speed * np.asarray(t, dtype=float)
        k = self.scale * self.angular_speed
        return np.stack([k * np.cos(phase), k * np.cos(2 * phase)], axis=-1)


@dataclass
class Line(Reference):
    """Straight line at constant velocity."""

    start: tuple[float, float] = (0.0, 0.0)
    direction: tuple[float, float] = (0.3, 0.1)  # velocity, units/s

    def position(self, t: ArrayLike) -> np.ndarray:  # noqa: D102
        t = np.asarray(t, dtype=float)[..., None]
        return np.asarray(self.start) + t * np.asarray(self.direction)

    def velocity(self, t: ArrayLike) -> np.ndarray:  # noqa: D102
        t = np.asarray(t, dtype=float)
        return np.broadcast_to(np.asarray(self.direction, float), t.shape + (2,)).copy()


def _check_batch_and_speed(batch_size: int, max_speed: float) -> None:
    """The checks every seeded batched reference shares."""
    if int(batch_size) < 1:
        raise UsageError(f"batch_size must be >= 1, got {batch_size}")
    if not (np.isfinite(max_speed) and max_speed > 0):
        raise UsageError(f"max_speed must be positive and finite, got {max_speed}")


@dataclass
class RandomSmoothReference(Reference):
    """Seeded random smooth trajectories, one per batch row, with a guaranteed speed bound.

    Each axis is a sum of ``num_components`` sinusoids ``A_k sin(ω_k t + φ_k)`` plus a drift.
    The amplitudes are rescaled so that ``Σ_k |A_k ω_k| + |drift|`` per axis is at most
    ``max_speed / sqrt(2)``, hence ``‖ẋ_L(t)‖ ≤ max_speed`` for all ``t`` (analytically).

    Args:
        batch_size: number of independent trajectories.
        max_speed: speed bound ``c_r`` (units/s).
        num_components: sinusoids per axis.
        max_frequency: largest angular frequency (rad/s).
        seed: seed for the first draw (``resample`` takes the caller's generator).
    """

    batch_size: int = 1
    max_speed: float = 0.4
    num_components: int = 3
    max_frequency: float = 0.5
    seed: int | None = None
    _amp: np.ndarray = field(init=False, repr=False)
    _freq: np.ndarray = field(init=False, repr=False)
    _phase: np.ndarray = field(init=False, repr=False)
    _drift: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        _check_batch_and_speed(self.batch_size, self.max_speed)
        if int(self.num_components) < 1:
            raise UsageError(f"num_components must be >= 1, got {self.num_components}")
        if not (np.isfinite(self.max_frequency) and self.max_frequency > 0):
            raise UsageError(f"max_frequency must be positive and finite, got {self.max_frequency}")
        b, k = int(self.batch_size), int(self.num_components)
        self._amp = np.zeros((b, 2, k))
        self._freq = np.ones((b, 2, k))
        self._phase = np.zeros((b, 2, k))
        self._drift = np.zeros((b, 2))
        self.resample(np.random.default_rng(self.seed))

    def resample(self, rng: np.random.Generator, indices: np.ndarray | None = None) -> None:
        """Draw new trajectories for ``indices`` (all rows when ``None``)."""
        idx = np.arange(self.batch_size) if indices is None else np.asarray(indices)
        m, k = len(idx), int(self.num_components)
        freq = rng.uniform(0.05, self.max_frequency, size=(m, 2, k))
        amp = rng.uniform(0.2, 1.0, size=(m, 2, k)) * rng.choice([-1.0, 1.0], size=(m, 2, k))
        drift = rng.uniform(-0.3, 0.3, size=(m, 2))
        budget = self.max_speed / np.sqrt(2.0)
        used = np.abs(amp * freq).sum(axis=-1) + np.abs(drift)  # (m, 2)
        scale = budget / used
        self._amp[idx] = amp * scale[..., None]
        self._drift[idx] = drift * scale
        self._freq[idx] = freq
        self._phase[idx] = rng.uniform(0.0, 2 * np.pi, size=(m, 2, k))

    def _params(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        if t.ndim == 0 or t.shape[0] != self.batch_size:
            raise UsageError(
                f"batched reference expects times with leading axis {self.batch_size}, "
                f"got shape {t.shape}")
        extra = (1,) * (t.ndim - 1)
        shape = (self.batch_size,) + extra + (2, int(self.num_components))
        return (self._amp.reshape(shape), self._freq.reshape(shape),
                self._phase.reshape(shape), self._drift.reshape(shape[:-1]))

    def _flat_phase(self, t: np.ndarray, k: int) -> np.ndarray:
        """``freq·t + phase`` of every (row, axis, component), flat, for one time per row."""
        work = np.multiply(self._freq.reshape(-1), np.repeat(t, 2 * k))
        return np.add(work, self._phase.reshape(-1), out=work)

    def position(self, t: ArrayLike) -> np.ndarray:  # noqa: D102
        t = np.asarray(t, dtype=float)
        amp, freq, phase, drift = self._params(t)
        tt = t[..., None, None]
        k = int(self.num_components)
        if t.ndim == 1 and k < 8:
            # the simulator's call, one time per row: flat 1-d loops (the broadcasts above
            # run as many length-k inner loops), and the sum over components added left to
            # right as numpy's reduction does for fewer than 8 terms: the same numbers
            b = t.shape[0]
            work = self._flat_phase(t, k)
            np.sin(work, out=work)
            np.multiply(self._amp.reshape(-1), work, out=work)
            out = _sum_components(work, b, k)
            out += self._drift.reshape(-1) * np.repeat(t, 2)
            return out.reshape(b, 2)
        return (amp * np.sin(freq * tt + phase)).sum(-1) + drift * t[..., None]

    def velocity(self, t: ArrayLike) -> np.ndarray:  # noqa: D102
        t = np.asarray(t, dtype=float)
        amp, freq, phase, drift = self._params(t)
        k = int(self.num_components)
        if t.ndim == 1 and k < 8:
            # the simulator's call, as in position(): flat loops, the same numbers
            b = t.shape[0]
            work = self._flat_phase(t, k)
            np.cos(work, out=work)
            gain = np.multiply(self._amp.reshape(-1), self._freq.reshape(-1))
            np.multiply(gain, work, out=work)
            out = _sum_components(work, b, k)
            out += self._drift.reshape(-1)
            return out.reshape(b, 2)
        tt = t[..., None, None]
        return (amp * freq * np.cos(freq * tt + phase)).sum(-1) + drift


def _sum_components(work: np.ndarray, b: int, k: int) -> np.ndarray:
    """The ``k`` components of each of ``2b`` rows summed left to right.

    That is numpy's order for fewer than 8 terms, so the flat path gives the same numbers as
    ``.sum(-1)``.
    """
    work = work.reshape(2 * b, k)
    out = work[:, 0].copy()
    for j in range(1, k):
        out += work[:, j]
    return out


@dataclass
class StopAndGo(Reference):
    """Seeded stop-and-go leaders, one per batch row: piecewise-constant velocity.

    Each trajectory is a cycle of ``num_segments`` segments, each lasting a uniform
    ``[min_duration, max_duration]`` seconds; a segment is a stop with probability
    ``stop_prob``, else a straight run at a uniform speed in ``[0.25, 1]·max_speed`` in a
    uniform direction. After the last segment the cycle repeats from where the leader is, so
    the trajectory is defined for every ``t ≥ 0``. ``‖ẋ_L‖ ≤ max_speed`` everywhere; the
    velocity jumps at segment ends, so a follower that knows only the leader's last broadcast
    position cannot anticipate it. Starts at the origin.

    Args:
        batch_size: number of independent trajectories.
        max_speed: speed bound ``c_r`` (units/s).
        num_segments: segments per cycle.
        min_duration: shortest segment (s).
        max_duration: longest segment (s).
        stop_prob: probability that a segment is a stop.
        seed: seed for the first draw (``resample`` takes the caller's generator).
    """

    batch_size: int = 1
    max_speed: float = 0.4
    num_segments: int = 32
    min_duration: float = 1.0
    max_duration: float = 3.0
    stop_prob: float = 0.4
    seed: int | None = None
    _start: np.ndarray = field(init=False, repr=False)
    _vel: np.ndarray = field(init=False, repr=False)
    _pos: np.ndarray = field(init=False, repr=False)
    _period: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        _check_batch_and_speed(self.batch_size, self.max_speed)
        if int(self.num_segments) < 1:
            raise UsageError(f"num_segments must be >= 1, got {self.num_segments}")
        if not (np.isfinite(self.min_duration) and np.isfinite(self.max_duration)
                and 0 < self.min_duration <= self.max_duration):
            raise UsageError("durations must satisfy 0 < min_duration <= max_duration, got "
                             f"{self.min_duration}, {self.max_duration}")
        if not 0 <= self.stop_prob <= 1:
            raise UsageError(f"stop_prob must lie in [0, 1], got {self.stop_prob}")
        b, k = int(self.batch_size), int(self.num_segments)
        self._start = np.zeros((b, k + 1))   # segment start times; last: the period
        self._vel = np.zeros((b, k, 2))
        self._pos = np.zeros((b, k + 1, 2))  # positions at segment starts; last: one cycle
        self._period = np.ones(b)
        self.resample(np.random.default_rng(self.seed))

    def resample(self, rng: np.random.Generator, indices: np.ndarray | None = None) -> None:
        """Draw new trajectories for ``indices`` (all rows when ``None``)."""
        idx = np.arange(self.batch_size) if indices is None else np.asarray(indices)
        m, k = len(idx), int(self.num_segments)
        dur = rng.uniform(self.min_duration, self.max_duration, size=(m, k))
        moving = rng.uniform(size=(m, k)) >= self.stop_prob
        speed = rng.uniform(0.25, 1.0, size=(m, k)) * self.max_speed * moving
        heading = rng.uniform(0.0, 2 * np.pi, size=(m, k))
        vel = np.stack([speed * np.cos(heading), speed * np.sin(heading)], axis=-1)
        start = np.concatenate([np.zeros((m, 1)), np.cumsum(dur, axis=1)], axis=1)
        pos = np.concatenate([np.zeros((m, 1, 2)),
                              np.cumsum(vel * dur[..., None], axis=1)], axis=1)
        self._start[idx], self._vel[idx], self._pos[idx] = start, vel, pos
        self._period[idx] = start[:, -1]

    def _locate(self, t: np.ndarray) -> tuple[np.ndarray, ...]:
        """Row index, cycle count, segment index and time into it for every ``t``."""
        if t.ndim == 0 or t.shape[0] != self.batch_size:
            raise UsageError(
                f"batched reference expects times with leading axis {self.batch_size}, "
                f"got shape {t.shape}")
        rows = np.broadcast_to(
            np.arange(self.batch_size).reshape((-1,) + (1,) * (t.ndim - 1)), t.shape)
        period = self._period[rows]
        cycles = np.floor(t / period)
        local = t - cycles * period
        start = self._start[rows]            # t.shape + (k+1,)
        seg = (local[..., None] >= start[..., 1:]).sum(-1)
        seg = np.minimum(seg, int(self.num_segments) - 1)
        into = local - np.take_along_axis(start, seg[..., None], -1)[..., 0]
        return rows, cycles, seg, into

    def position(self, t: ArrayLike) -> np.ndarray:  # noqa: D102
        t = np.asarray(t, dtype=float)
        rows, cycles, seg, into = self._locate(t)
        lap = self._pos[rows, -1] * cycles[..., None]
        return lap + self._pos[rows, seg] + self._vel[rows, seg] * into[..., None]

    def velocity(self, t: ArrayLike) -> np.ndarray:  # noqa: D102
        t = np.asarray(t, dtype=float)
        rows, _, seg, _ = self._locate(t)
        return self._vel[rows, seg].copy()


_REFERENCES: dict[str, type[Reference]] = {
    "paper-sim": PaperSimulationReference,
    "experiment": ExperimentSinusoid,
    "circle": Circle,
    "lemniscate": Lemniscate,
    "line": Line,
    "random": RandomSmoothReference,
    "stop-and-go": StopAndGo,
}


def make_reference(name: str, **kwargs: object) -> Reference:
    """Build a reference by name with its keyword arguments.

    Names: ``paper-sim``, ``experiment``, ``circle``, ``lemniscate``, ``line``, ``random``,
    ``stop-and-go``.

    Raises:
        ValueError: unknown name or keyword.
    """
    if name not in _REFERENCES:
        raise UsageError(f"unknown reference {name!r}; choose one of {sorted(_REFERENCES)}")
    try:
        return _REFERENCES[name](**kwargs)
    except TypeError as exc:
        raise UsageError(f"bad arguments for reference {name!r}: {exc}") from None


class ReferenceTable:
    """``x_L`` and ``ẋ_L`` of a batch tabulated on an episode's time grid.

    The grid is the times a simulator reaches, ``0, dt, dt + dt, ...`` accumulated as
    ``t += dt`` does, so an entry is exactly what the reference returns at that ``t``
    (references are elementwise in time). Looking a value up costs ~1 µs where evaluating a
    reference costs ~10 µs, which dominates a small batch's step. The arrays are read-only:
    a refill after a reset builds new ones (in chunks of time), so a copy of the table
    (:meth:`etc_envs.sim.core.Simulator.snapshot`, once per rollout) shares them instead of
    copying ``2·B·(steps + 1)`` vectors.

    Args:
        dt: the time step.
        steps: steps per episode (the grid has ``steps + 1`` times).
        num_envs: batch size ``B``.
    """

    CHUNK = 512

    def __init__(self, dt: float, steps: int, num_envs: int) -> None:
        grid = np.full(steps + 1, float(dt))
        grid[0] = 0.0
        self.times = np.add.accumulate(grid)   # sequential sums, as t += dt
        self.times.flags.writeable = False
        self.position = np.zeros((steps + 1, num_envs, 2))
        self.velocity = np.zeros((steps + 1, num_envs, 2))
        self.position.flags.writeable = self.velocity.flags.writeable = False
        self.steps = int(steps)

    def fill(self, reference: Reference) -> None:
        """Tabulate ``reference`` (all rows; a batched one has ``batch_size == B``) afresh."""
        b = self.position.shape[1]
        position, velocity = np.empty_like(self.position), np.empty_like(self.velocity)
        for lo in range(0, self.steps + 1, self.CHUNK):
            times = self.times[lo:lo + self.CHUNK]
            if reference.batch_size is None:
                position[lo:lo + self.CHUNK] = reference.position(times)[:, None]
                velocity[lo:lo + self.CHUNK] = reference.velocity(times)[:, None]
            else:
                grid = np.broadcast_to(times, (b, times.size))
                position[lo:lo + self.CHUNK] = reference.position(grid).transpose(1, 0, 2)
                velocity[lo:lo + self.CHUNK] = reference.velocity(grid).transpose(1, 0, 2)
        position.flags.writeable = velocity.flags.writeable = False
        self.position, self.velocity = position, velocity

    def __deepcopy__(self, memo: dict[int, Any]) -> ReferenceTable:
        out = ReferenceTable.__new__(ReferenceTable)   # the read-only arrays are shared
        out.__dict__.update(self.__dict__)
        memo[id(self)] = out
        return out

    def rows(self, t: np.ndarray, steps: np.ndarray) -> np.ndarray | None:
        """The table row of every environment, or ``None`` when some ``t`` is off the grid."""
        if steps.max() > self.steps or self.times[steps].tobytes() != t.tobytes():
            return None
        return steps



#: Largest ``B·(steps + 1)`` for which :class:`LeaderSignal` tabulates the reference.
REFERENCE_TABLE_LIMIT = 2**16


class LeaderSignal:
    """A batch's ``x_L(t)`` and ``ẋ_L(t)``, tabulated where that pays.

    From a :class:`ReferenceTable` where the batch is on the time grid and small enough
    (``B·(steps + 1) ≤`` :data:`REFERENCE_TABLE_LIMIT`), else from the reference itself.

    Args:
        reference: the leader trajectory.
        dt: the time step.
        steps: steps per episode.
        num_envs: batch size ``B``.
    """

    def __init__(self, reference: Reference, dt: float, steps: int, num_envs: int) -> None:
        self.reference = reference
        self.table = (ReferenceTable(dt, steps, num_envs)
                      if num_envs * (steps + 1) <= REFERENCE_TABLE_LIMIT else None)
        self.table_ok = False
        self._env_range = np.arange(num_envs)

    def refill(self) -> None:
        """Tabulate the reference again (after a reset resampled it)."""
        if self.table is not None:
            self.table.fill(self.reference)
            self.table_ok = True

    def at(self, kind: int, t: np.ndarray, steps: np.ndarray) -> np.ndarray:
        """``x_L(t)`` (``kind`` 0) or ``ẋ_L(t)`` (1), ``(B, 2)``, at step ``steps``, time ``t``."""
        if self.table_ok and self.table is not None:   # (table_ok: there is a table)
            rows = self.table.rows(t, steps)
            if rows is not None:
                table = self.table.position if kind == 0 else self.table.velocity
                return table[rows, self._env_range]
        fn = self.reference.position if kind == 0 else self.reference.velocity
        if self.reference.batch_size is None and t.size > 1 and t[0] == t.min() == t.max():
            return fn(t[:1])   # a shared reference at one time: evaluated once (elementwise)
        return fn(t)
