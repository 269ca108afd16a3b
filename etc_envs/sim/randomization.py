"""Per-episode randomization: what the simulator may draw at each reset, and the draws.

``randomize = {"weights" | "loss" | "noise": (low, high)}`` draws, per environment and at
each of its resets, from uniform ranges: ``"weights"`` (every edge weight of the same graph,
so ``H = L + αM`` becomes per environment; the threshold ``g`` stays the scenario's),
``"loss"`` (packet loss probability) and ``"noise"`` (the position-measurement σ). Batched
random references are redrawn at every reset anyway. :func:`check_randomize` validates the
ranges; :func:`draw` makes one reset's draws in a fixed order (weights, loss, noise) from the
simulator's generator and :func:`apply_draws` applies them.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from etc_envs.checks import UsageError, short

if TYPE_CHECKING:   # for the annotations only (no import at run time)
    from etc_envs.sim.control import ControlLaw
    from etc_envs.sim.links import Links

__all__ = ["initial_states", "RANDOMIZE_KEYS", "check_randomize", "Draws", "draw", "apply_draws"]

#: Parameters that can be drawn per episode, with their allowed ranges.
RANDOMIZE_KEYS: dict[str, tuple[float, float]] = {
    "weights": (0.0, np.inf),   # edge weights w_ij > 0 (same graph)
    "loss": (0.0, 1.0),         # packet loss probability, in [0, 1)
    "noise": (0.0, np.inf),     # position noise σ >= 0 (scenario units)
}


def check_randomize(randomize: Mapping[str, tuple[float, float]] | None
                    ) -> dict[str, tuple[float, float]]:
    """Validated ``{key: (low, high)}`` ranges of per-episode randomization.

    Raises:
        ValueError: unknown key, or a range that is not ``low <= high`` inside the allowed one.
    """
    out: dict[str, tuple[float, float]] = {}
    for key, bounds in dict(randomize or {}).items():
        if key not in RANDOMIZE_KEYS:
            raise UsageError(f"unknown randomize key {short(key)}; choose from "
                             f"{sorted(RANDOMIZE_KEYS)}")
        try:
            lo, hi = (float(v) for v in bounds)
        except (TypeError, ValueError):
            raise UsageError(f"randomize[{key!r}] must be (low, high), got {short(bounds)}"
                             ) from None
        floor, ceil = RANDOMIZE_KEYS[key]
        ok = np.isfinite(lo) and np.isfinite(hi) and floor <= lo <= hi
        ok = ok and (hi < ceil) and not (key == "weights" and lo <= 0)
        if not ok:
            raise UsageError(f"randomize[{key!r}] must satisfy {floor} <= low <= high < {ceil}"
                             f"{' and low > 0' if key == 'weights' else ''}, got {short(bounds)}")
        out[key] = (lo, hi)
    return out


@dataclass
class Draws:
    """One reset's draws for ``m`` environments (``None``: not randomized).

    Attributes:
        weights: edge weights ``(m, n, n)`` (0 where the graph has no edge), or
            ``(m, nnz)`` per edge on the sparse path.
        loss: packet loss probabilities ``(m,)``.
        noise: position-noise σ ``(m,)``.
    """

    weights: np.ndarray | None = None
    loss: np.ndarray | None = None
    noise: np.ndarray | None = None


def draw(randomize: Mapping[str, tuple[float, float]], edges: np.ndarray, m: int,
         rng: Any) -> Draws:  # rng: a Generator or one of etc_envs.sim.rng's
    """Draw the randomized parameters of ``m`` environments.

    ``edges``: where the weights live, ``(n, n)`` bool on the dense path (weights ``(m, n,
    n)``), ``(nnz,)`` on the sparse one (weights per edge, ``(m, nnz)``).
    """
    out = Draws()
    if "weights" in randomize:
        lo, hi = randomize["weights"]
        out.weights = rng.uniform(lo, hi, size=(m,) + edges.shape) * edges
    if "loss" in randomize:
        out.loss = rng.uniform(*randomize["loss"], size=m)
    if "noise" in randomize:
        out.noise = rng.uniform(*randomize["noise"], size=m)
    return out


def initial_states(centers: np.ndarray, n: int, spread: float, rng: Any) -> np.ndarray:
    """``n`` points uniform in the disc of radius ``spread`` around each of ``centers`` ``(m, 2)``.

    Returns:
        ``(m, n, 2)``; the radius is drawn before the angle (one ``(m, n)`` draw each).
    """
    m = centers.shape[0]
    radius = spread * np.sqrt(rng.uniform(size=(m, n)))
    angle = rng.uniform(0.0, 2 * np.pi, size=(m, n))
    return centers[:, None, :] + np.stack([radius * np.cos(angle), radius * np.sin(angle)],
                                          axis=-1)


def apply_draws(randomize: Mapping[str, tuple[float, float]], idx: np.ndarray, rng: Any,
                law: ControlLaw, links: Links, position_noise: np.ndarray) -> None:
    """Draw the parameters of environments ``idx`` from ``rng`` and apply them.

    Args:
        randomize: the validated ranges (:func:`check_randomize`).
        idx: the environments being reset.
        rng: their generator.
        law: the simulator's :class:`~etc_envs.sim.control.ControlLaw` (gets the weights).
        links: the simulator's :class:`~etc_envs.sim.links.Links` (gets the loss).
        position_noise: the per-environment σ, ``(B,)``, written in place.
    """
    drawn = draw(randomize, law.weight_edges, len(idx), rng)
    if drawn.weights is not None:
        law.set_weights(idx, drawn.weights)
    if drawn.loss is not None:
        links.set_loss(idx, drawn.loss)
    if drawn.noise is not None:
        position_noise[idx] = drawn.noise
