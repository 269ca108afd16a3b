"""Analytic trigger policies with one batched interface.

A trigger policy maps the simulator's current state to a send mask ``(B, n+1)`` (column 0:
the leader). Every rule below uses only what each agent knows locally (its own sampling
error, its own broadcast clock, the broadcasts it receives), so they run decentralised.
"""

from __future__ import annotations

import numpy as np

from etc_envs.analysis import ExponentialThreshold
from etc_envs.core import Simulator

__all__ = ["TriggerPolicy", "PaperETC", "Periodic", "Always", "RelativeThreshold", "RandomSkip"]


def _error_norm(sim: Simulator) -> np.ndarray:
    """``‖e_i‖`` per agent ``(B, n+1)``, from the simulator's per-step cache if it has one.

    The same numbers as ``np.linalg.norm(sim.sampling_error(), axis=-1)``.
    """
    cached = getattr(sim, "sampling_error_norm", None)
    if cached is not None:
        return cached()
    return np.linalg.norm(sim.sampling_error(), axis=-1)


def _num(value: float) -> str:
    """Shortest text that parses back to the same float (so a spec rebuilds its policy)."""
    return repr(float(value))


class TriggerPolicy:
    """Base class of batched trigger policies: ``policy(sim) -> (B, n+1) bool``."""

    #: A short spec string that rebuilds the policy (see :func:`baselines.parse_policy`).
    spec: str = ""

    def reset(self, sim: Simulator, indices: np.ndarray | None = None) -> None:
        """Called after the simulator resets ``indices`` (all when ``None``)."""

    def __call__(self, sim: Simulator) -> np.ndarray:
        """The send mask for the simulator's current step."""
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.spec!r})"


class PaperETC(TriggerPolicy):
    """The paper's event trigger: agent i broadcasts when ``‖e_i(t)‖ ≥ g(t)``, leader included.

    ``g(t) = c0 + c1·exp(−rate·t)``; each parameter left ``None`` takes the scenario's value
    (``sim.threshold``, whose rate is ``−μ(A)`` of the scenario's graph).

    Args:
        c0: constant part of ``g``.
        c1: decaying part of ``g``.
        rate: decay rate of ``g`` (1/s).
    """

    def __init__(self, c0: float | None = None, c1: float | None = None,
                 rate: float | None = None) -> None:
        self.params = {"c0": c0, "c1": c1, "rate": rate}
        for key, value in self.params.items():
            if value is not None and not (np.isfinite(value) and value >= 0):
                raise ValueError(f"etc parameter {key} must be a non-negative number, got {value}")
        given = ",".join(f"{k}={_num(v)}" for k, v in self.params.items() if v is not None)
        self.spec = f"etc:{given}" if given else "etc"
        self._cache: tuple[ExponentialThreshold, ExponentialThreshold] | None = None
        # validate now; a parameter left to the scenario is probed with 1 (scenario rates are
        # always > 0, so c0 = 0 with the scenario's rate is rejected here as it would be later)
        probe = {k: 1.0 if v is None else v for k, v in self.params.items()}
        ExponentialThreshold(**probe)

    def threshold_for(self, sim: Simulator) -> ExponentialThreshold:
        """The threshold this trigger uses on ``sim``'s scenario."""
        base = sim.threshold
        if self._cache is None or self._cache[0] is not base:
            fields = {k: (getattr(base, k) if v is None else v) for k, v in self.params.items()}
            self._cache = (base, ExponentialThreshold(**fields))
        return self._cache[1]

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        g = self.threshold_for(sim)(sim.t)
        return _error_norm(sim) >= np.asarray(g)[:, None]


class Periodic(TriggerPolicy):
    """Every agent broadcasts once every ``period`` seconds (rounded to whole steps)."""

    def __init__(self, period: float) -> None:
        if not (np.isfinite(period) and period > 0):
            raise ValueError(f"period must be a positive number of seconds, got {period}")
        self.period = float(period)
        self.spec = f"periodic:{_num(period)}"

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        steps = self.period / sim.dt  # may be inf for a huge period: then never due
        every = max(1, int(round(steps))) if steps < 2.0**62 else 2**62
        since = np.rint((sim.t[:, None] - sim.last_event) / sim.dt)
        return since >= every


class Always(TriggerPolicy):
    """Every agent broadcasts at every step (time-triggered at the check period ``dt``)."""

    spec = "always"

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        return np.ones((sim.num_envs, sim.n + 1), dtype=bool)


class RelativeThreshold(TriggerPolicy):
    """Relative trigger: follower i broadcasts when ``‖e_i‖ > σ‖z_i‖``.

    ``z_i = Σ_j w_ij (x̂_i − x̂_j) + α m_i (x̂_i − x̂_L)`` is the robot's local disagreement of
    broadcast values (``= −u_i``). The leader has no neighbours to compare with, so it uses the
    scenario's paper threshold ``‖e_L‖ ≥ g(t)``.
    """

    def __init__(self, sigma: float) -> None:
        if not (np.isfinite(sigma) and sigma > 0):
            raise ValueError(f"sigma must be a positive number, got {sigma}")
        self.sigma = float(sigma)
        self.spec = f"relative:{_num(sigma)}"

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        err = _error_norm(sim)
        z = np.linalg.norm(sim.local_disagreement(), axis=-1)
        send = np.empty_like(err, dtype=bool)
        send[:, 0] = err[:, 0] >= sim.threshold_value()
        with np.errstate(over="ignore"):  # a huge σ: σ‖z‖ = inf, never sends
            send[:, 1:] = err[:, 1:] > self.sigma * z
        return send


class RandomSkip(TriggerPolicy):
    """Broadcast every step but skip each broadcast with probability ``p``.

    The draws come from the simulator's one generator (``sim.rng``), so a rollout stays
    reproducible from its seed; the same generator also draws packet loss, random delays,
    position noise and reset states, so with those enabled, ``random:P`` sees other draws of
    them than a deterministic trigger does on the same seed.
    """

    def __init__(self, p: float) -> None:
        if not (np.isfinite(p) and 0 <= p < 1):
            raise ValueError(f"skip probability must lie in [0, 1), got {p}")
        self.p = float(p)
        self.spec = f"random:{_num(p)}"

    def __call__(self, sim: Simulator) -> np.ndarray:  # noqa: D102
        return sim.rng.uniform(size=(sim.num_envs, sim.n + 1)) >= self.p
