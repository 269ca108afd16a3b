"""Robot dynamics that turn a commanded point velocity into motion, batched ``(B, n, 2)``.

The paper's team model is a single integrator ``ẋ_i = u_i`` (eq. dynamic). Real robots are
unicycles; each drives a point at look-ahead distance ``a`` in front of its wheel axle with
``[v, ω]ᵀ = (1/a)·[[a cosθ, a sinθ], [−sinθ, cosθ]]·u`` (eq. roboteq3), which makes that point
an exact single integrator until ``v`` or ``ω`` saturate.
"""

from __future__ import annotations

import numpy as np

from etc_envs.checks import UsageError

__all__ = ["Dynamics", "SingleIntegrator", "Unicycle", "DifferentialDrive", "make_dynamics"]


def _drive(points: np.ndarray, theta: np.ndarray, v: np.ndarray, omega: np.ndarray,
           lookahead: float, h: float) -> None:
    """One sub-step of unicycles at speeds ``(v, ω)``: look-ahead points and headings, in place.

    The point moves with ``ṗ = v[cosθ, sinθ] + aω[−sinθ, cosθ]``, which equals the commanded
    ``u`` when eq. roboteq3 is not saturated; the heading is integrated with explicit Euler.
    """
    c, s = np.cos(theta), np.sin(theta)
    points[..., 0] += h * (v * c - lookahead * omega * s)
    points[..., 1] += h * (v * s + lookahead * omega * c)
    theta += h * omega


def _wrap(theta: np.ndarray) -> None:
    """Wrap headings into ``[−π, π)`` in place."""
    np.remainder(theta + np.pi, 2 * np.pi, out=theta)
    theta -= np.pi


class Dynamics:
    """Base class: advances points under a piecewise-constant commanded velocity."""

    #: Headings ``θ`` of the robots, ``(B, n)`` (``None`` for point robots).
    headings: np.ndarray | None = None
    #: Names of the per-robot state arrays (leading axis ``B``) that :meth:`copy_state`
    #: copies; a subclass with state of its own lists it here.
    state_attributes: tuple[str, ...] = ()

    def copy_state(self, other: Dynamics, indices: np.ndarray) -> None:
        """Copy ``other``'s state of environments ``indices`` into this object.

        The ideal-communication twin of :class:`~etc_envs.sim.core.Simulator` keeps its own
        dynamics object and starts each episode from the main run's state this way.
        """
        for name in self.state_attributes:
            src, dst = getattr(other, name), getattr(self, name)
            if dst is None or dst.shape != src.shape:
                setattr(self, name, np.array(src))
            else:
                dst[indices] = src[indices]

    def reset(self, num_envs: int, n: int, rng: np.random.Generator,
              indices: np.ndarray | None = None) -> None:
        """Initialise internal state (for all environments when ``indices`` is ``None``)."""

    def advance(self, points: np.ndarray, velocity: np.ndarray, dt: float) -> None:
        """Move ``points`` (``(B, n, 2)``, updated in place) for ``dt`` seconds."""
        raise NotImplementedError


class SingleIntegrator(Dynamics):
    """``ẋ_i = u_i``: exact for a velocity held constant over the step."""

    def advance(self, points: np.ndarray, velocity: np.ndarray, dt: float) -> None:  # noqa: D102
        points += dt * velocity


class Unicycle(Dynamics):
    """Differential-drive robots steering their look-ahead point (eq. roboteq3).

    Args:
        lookahead: distance ``a`` from the axle centre to the controlled point (scenario units).
        v_max: linear speed limit (units/s), ``None`` for no limit.
        omega_max: angular speed limit (rad/s), ``None`` for no limit.
        substeps: integration sub-steps per control step. Without saturation the point
            update is exact; with saturation the heading is integrated with explicit Euler.
    """

    state_attributes: tuple[str, ...] = ("headings",)
    headings: np.ndarray   # (an array from the constructor on)

    def __init__(self, lookahead: float = 0.1, v_max: float | None = None,
                 omega_max: float | None = None, substeps: int = 4) -> None:
        if not (np.isfinite(lookahead) and lookahead > 0):
            raise UsageError(f"lookahead must be positive and finite, got {lookahead}")
        for name, lim in (("v_max", v_max), ("omega_max", omega_max)):
            if lim is not None and not (np.isfinite(lim) and lim > 0):
                raise UsageError(f"{name} must be positive and finite or None, got {lim}")
        if int(substeps) < 1:
            raise UsageError(f"substeps must be >= 1, got {substeps}")
        self.lookahead = float(lookahead)
        self.v_max = v_max
        self.omega_max = omega_max
        self.substeps = int(substeps)
        self.headings = np.zeros((0, 0))

    def reset(self, num_envs: int, n: int, rng: np.random.Generator,
              indices: np.ndarray | None = None) -> None:
        """Draw uniform random headings."""
        if self.headings is None or self.headings.shape != (num_envs, n):
            self.headings = np.zeros((num_envs, n))
            indices = None
        idx = slice(None) if indices is None else indices
        shape = self.headings[idx].shape
        self.headings[idx] = rng.uniform(-np.pi, np.pi, size=shape)

    def wheel_commands(self, velocity: np.ndarray, headings: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
        """Linear and angular speed ``(v, ω)`` for a desired point velocity (eq. roboteq3)."""
        c, s = np.cos(headings), np.sin(headings)
        v = c * velocity[..., 0] + s * velocity[..., 1]
        omega = (-s * velocity[..., 0] + c * velocity[..., 1]) / self.lookahead
        if self.v_max is not None:
            np.clip(v, -self.v_max, self.v_max, out=v)
        if self.omega_max is not None:
            np.clip(omega, -self.omega_max, self.omega_max, out=omega)
        return v, omega

    def advance(self, points: np.ndarray, velocity: np.ndarray, dt: float) -> None:  # noqa: D102
        h = dt / self.substeps
        theta = self.headings
        a = self.lookahead
        for _ in range(self.substeps):
            v, omega = self.wheel_commands(velocity, theta)
            _drive(points, theta, v, omega, a, h)
        _wrap(theta)


class DifferentialDrive(Unicycle):
    """A differential-drive robot run by a digital controller (the "realistic robot").

    Unlike :class:`Unicycle`, which re-solves eq. roboteq3 continuously, the wheel commands
    ``(v, ω)`` are computed **once per control step** from the commanded point velocity and
    the heading at that instant and held over the step (zero-order hold, as a robot's
    periodic control loop does); ``v`` and ``ω`` are saturated, and an optional first-order
    actuator lag ``τ·d/dt [v, ω] = [v, ω]_cmd − [v, ω]`` (motor and wheel inertia) delays
    them. The unicycle is integrated with ``substeps`` explicit Euler sub-steps per control
    step (the lag exactly).

    Args:
        lookahead: look-ahead distance ``a`` (scenario units).
        v_max: linear speed limit (units/s), ``None`` for no limit.
        omega_max: angular speed limit (rad/s), ``None`` for no limit.
        lag: actuator time constant ``τ`` (s); 0 applies commands at once.
        substeps: integration sub-steps per control step.

    Attributes:
        speeds: the actual ``(v, ω)`` of every robot, ``(B, n, 2)``.
    """

    state_attributes = ("headings", "speeds")

    def __init__(self, lookahead: float = 0.05, v_max: float | None = 0.2,
                 omega_max: float | None = 2.0, lag: float = 0.0, substeps: int = 10) -> None:
        super().__init__(lookahead=lookahead, v_max=v_max, omega_max=omega_max,
                         substeps=substeps)
        if not (np.isfinite(lag) and lag >= 0):
            raise UsageError(f"lag must be non-negative and finite, got {lag}")
        self.lag = float(lag)
        self.speeds = np.zeros((0, 0, 2))

    def reset(self, num_envs: int, n: int, rng: np.random.Generator,
              indices: np.ndarray | None = None) -> None:
        """Draw uniform random headings; robots start at rest."""
        super().reset(num_envs, n, rng, indices)
        if self.speeds.shape != (num_envs, n, 2):
            self.speeds = np.zeros((num_envs, n, 2))
        self.speeds[slice(None) if indices is None else indices] = 0.0

    def advance(self, points: np.ndarray, velocity: np.ndarray, dt: float) -> None:  # noqa: D102
        h = dt / self.substeps
        theta = self.headings
        a = self.lookahead
        # zero-order hold: the wheel commands of this control step, from the heading now
        command = np.stack(self.wheel_commands(velocity, theta), axis=-1)
        blend = -np.expm1(-h / self.lag) if self.lag > 0 else 1.0
        for _ in range(self.substeps):
            if self.lag == 0:
                self.speeds[...] = command
            else:
                self.speeds += blend * (command - self.speeds)
            v, omega = self.speeds[..., 0], self.speeds[..., 1]
            _drive(points, theta, v, omega, a, h)
        _wrap(theta)


def make_dynamics(name: str, **kwargs: object) -> Dynamics:
    """Build dynamics by name: ``single_integrator``, ``unicycle`` or ``differential_drive``.

    Raises:
        ValueError: unknown name or keyword.
    """
    table: dict[str, type[Dynamics]] = {"single_integrator": SingleIntegrator,
                                        "unicycle": Unicycle,
                                        "differential_drive": DifferentialDrive}
    if name not in table:
        raise UsageError(f"unknown dynamics {name!r}; choose one of {sorted(table)}")
    try:
        return table[name](**kwargs)
    except TypeError as exc:
        raise UsageError(f"bad arguments for dynamics {name!r}: {exc}") from None
