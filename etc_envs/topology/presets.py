"""The paper's graphs and seeded random generators of leader-follower digraphs.

:func:`paper_simulation` and :func:`paper_experiment` are the graphs of the paper's sec. IV.
The generators (:func:`chain`, :func:`star`, :func:`tree`, :func:`random_dag`,
:func:`random_digraph`) share one builder, :class:`_Builder`, that validates their common
arguments and draws edge weights uniformly from ``weight_range``; every generated graph is
reached by the leader.

Sparse: the generators build the sparse weight matrix directly (nothing of size (n, n)).
:func:`random_dag` and :func:`random_digraph` replay their original per-pair loops with
:func:`_bernoulli_row`, which draws the same random numbers in blocks, so fixed seeds give
bit-identical graphs; the Python work is per edge, while the generator still produces one
double per candidate pair (O(n^2) doubles in numpy, about 0.3 s at n = 10,000).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np
import scipy.sparse as sp

from etc_envs.checks import UsageError
from etc_envs.topology._base import MAX_ROBOTS, _is_int, _is_real, _links_to_access, _short
from etc_envs.topology._codec import _edges_to_weights
from etc_envs.topology.graph import Topology, _acyclic

__all__ = ["paper_simulation", "paper_experiment", "chain", "star", "tree", "random_dag",
           "random_digraph", "PAPER_SIMULATION_EDGES", "PAPER_SIMULATION_PARTIAL_LINKS",
           "PAPER_EXPERIMENT_EDGES", "PAPER_EXPERIMENT_LINKS"]

PAPER_SIMULATION_EDGES: tuple[tuple[int, int, float], ...] = (
    (1, 2, 4.95),
    (2, 3, 2.10),
    (2, 10, 3.0),
    (1, 8, 2.25),
    (8, 6, 1.5),
    (8, 7, 1.5),
    (7, 4, 3.15),
    (4, 9, 4.5),
    (9, 5, 3.0),
)
"""Follower edges ``(from, to, w)`` of the paper's "Graph for simulations" (10 robots)."""

PAPER_SIMULATION_PARTIAL_LINKS: tuple[int, ...] = (1, 2, 5, 9)
"""Robots that hear the leader in the paper's second simulation case."""

PAPER_EXPERIMENT_EDGES: tuple[tuple[int, int, float], ...] = (
    (1, 2, 3.0),
    (2, 3, 3.0),
    (2, 4, 3.0),
)
"""Follower edges ``(from, to, w)`` of the paper's "Graph for experiments" (4 robots)."""

PAPER_EXPERIMENT_LINKS: tuple[int, ...] = (1, 3)
"""Robots that hear the leader ``r0`` in the paper's experiment."""



def _from_edges(
    n: int,
    edges: Iterable[tuple[int, int, float]],
    links: Iterable[int],
    alpha: float,
    name: str,
) -> Topology:
    """Build a Topology from 1-based edges and leader links."""
    return Topology(_edges_to_weights(edges, n), _links_to_access(links, n), alpha, name)


def paper_simulation(
    leader_links: str | Sequence[int] = "all", alpha: float | None = None
) -> Topology:
    """Return the paper's 10-robot "Graph for simulations".

    Args:
        leader_links: ``"all"`` (every robot hears the leader; default alpha 2.5,
            name "paper-sim-all"), ``"partial"`` (robots 1, 2, 5, 9; default alpha 5.0,
            name "paper-sim-partial"), or a sequence of 1-based robot ids (default
            alpha 5.0, name "paper-sim-custom").
        alpha: Leader gain; None picks the default above.

    Returns:
        The Topology.

    Raises:
        ValueError: On an unknown ``leader_links`` string or an invalid link set.

    """
    n = 10
    if isinstance(leader_links, str):
        if leader_links == "all":
            links: Sequence[int] = range(1, n + 1)
            default_alpha, name = 2.5, "paper-sim-all"
        elif leader_links == "partial":
            links = PAPER_SIMULATION_PARTIAL_LINKS
            default_alpha, name = 5.0, "paper-sim-partial"
        else:
            raise UsageError(
                f"leader_links must be 'all', 'partial' or a list of robot ids, "
                f"got {_short(leader_links)}"
            )
    else:
        links = leader_links
        default_alpha, name = 5.0, "paper-sim-custom"
    a = default_alpha if alpha is None else alpha
    return _from_edges(n, PAPER_SIMULATION_EDGES, links, a, name)


def paper_experiment(alpha: float = 3.5) -> Topology:
    """Return the paper's 4-follower "Graph for experiments" (leader r0 -> r1, r3).

    Args:
        alpha: Leader gain (the paper draws 3.5).

    Returns:
        The Topology, named "paper-experiment".

    """
    return _from_edges(4, PAPER_EXPERIMENT_EDGES, PAPER_EXPERIMENT_LINKS, alpha, "paper-experiment")


def _rng(seed: int | np.random.Generator | None) -> np.random.Generator:
    """Return a numpy Generator from an int seed, a Generator, or None."""
    if isinstance(seed, np.random.Generator):
        return seed
    if seed is not None and not _is_int(seed):
        raise UsageError(f"seed must be an int, a numpy Generator or None, got {_short(seed)}")
    return np.random.default_rng(seed)


def _check_n(n: Any) -> int:
    """Validate a robot count."""
    if not _is_int(n) or int(n) < 1:
        raise UsageError(f"n must be an integer >= 1, got {_short(n)}")
    if int(n) > MAX_ROBOTS:
        raise UsageError(f"n must be at most {MAX_ROBOTS}, got {_short(n)}")
    return int(n)


def _check_prob(p: Any, what: str) -> float:
    """Validate a probability in [0, 1]."""
    if not _is_real(p) or not 0.0 <= float(p) <= 1.0:
        raise UsageError(f"{what} must be a probability in [0, 1], got {_short(p)}")
    return float(p)


def _check_weight_range(weight_range: Any) -> tuple[float, float]:
    """Validate a ``(low, high)`` weight range with ``0 < low <= high < inf``."""
    try:
        lo, hi = weight_range
    except (TypeError, ValueError):
        raise UsageError(
            f"weight_range must be a (low, high) pair, got {_short(weight_range)}") from None
    if not (_is_real(lo) and _is_real(hi)):
        raise UsageError(f"weight_range must hold two numbers, got {_short(weight_range)}")
    lo, hi = float(lo), float(hi)
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 < lo <= hi):
        raise UsageError(
            f"weight_range must satisfy 0 < low <= high < inf, got {_short(weight_range)}")
    return lo, hi

def _bernoulli_row(rng: np.random.Generator, k: int, prob: float,
                   forced: int = -1) -> tuple[np.ndarray, np.ndarray]:
    """Replay, vectorized, the loop that picks edges among ``k`` candidate positions.

    The loop it replays (the generators' original code, whose draws fixed seeds pin)::

        for p in range(k):
            if p == forced or rng.random() < prob:
                w = rng.uniform(low, high)  # edge at position p

    A position takes one double (its test) or two (a passed test, then the weight); the
    forced one takes only its weight. The doubles are drawn in blocks of the fewest the
    remaining positions can still take, so the generator ends exactly where the loop would;
    the Python work is per edge, not per position.

    Returns:
        ``(positions, raw)``: the edge positions in order and the doubles of their weights.

    """
    hits: list[int] = []
    raw: list[float] = []
    p, pending = 0, False  # next position; a passed test still waiting for its weight double
    while p < k or pending:
        u = rng.random(k - p + pending)
        i = 0
        if pending:
            raw.append(float(u[0]))
            i, pending = 1, False
        cands = np.flatnonzero(u < prob).tolist()
        ci = 0
        size = len(u)
        while i < size:
            while ci < len(cands) and cands[ci] < i:
                ci += 1
            c = cands[ci] if ci < len(cands) else size
            f = i + (forced - p) if forced >= p else size
            if f < size and f <= c:  # the forced position comes first: its weight double
                hits.append(forced)
                raw.append(float(u[f]))
                i, p = f + 1, forced + 1
            elif c < size:  # a passed test at position p + (c - i); its weight is next
                hits.append(p + (c - i))
                p += c - i + 1
                i = c + 1
                if i < size:
                    raw.append(float(u[i]))
                    i += 1
                else:
                    pending = True
            else:  # only failed tests left in this block
                p += size - i
                i = size
    return np.array(hits, dtype=np.int64), np.array(raw, dtype=np.float64)


class _Builder:
    """Accumulates random edges (0-based ``src -> dst``) with uniform weights.

    Args:
        n: robot count (checked).
        seed: int seed, Generator or None.
        weight_range: ``(low, high)`` of the weights (checked).
        probs: named probabilities to check, returned by :meth:`probs` in order.
    """

    def __init__(self, n: Any, seed: int | np.random.Generator | None, weight_range: Any,
                 **probs: Any) -> None:
        self.n = n = _check_n(n)
        self.checked = [_check_prob(p, what) for what, p in probs.items()]
        self.rng = _rng(seed)
        self.lo, self.hi = _check_weight_range(weight_range)
        self.edges: dict[tuple[int, int], float] = {}  # (dst, src) -> weight
        self.access = np.zeros(n, dtype=float)

    def draw(self) -> float:
        """Draw one weight uniformly from the range."""
        return float(self.rng.uniform(self.lo, self.hi))

    def add(self, src: int, dst: int) -> None:
        """Add edge ``src -> dst`` (dst listens to src) with a random weight."""
        self.edges[dst, src] = self.draw()

    def hear_leader(self, first: int, others: Sequence[int] | np.ndarray, prob: float) -> None:
        """``first`` hears the leader; each of ``others`` with probability ``prob``."""
        self.access[first] = 1.0
        rest = np.asarray(others, dtype=np.int64)
        # one double per robot, in order: the stream of one ``rng.random()`` call per robot
        self.access[rest[self.rng.random(len(rest)) < prob]] = 1.0

    def add_rows(self, dst: int, srcs: np.ndarray, raw: np.ndarray) -> None:
        """Add edges ``srcs -> dst`` with weights ``low + (high - low) * raw``.

        ``raw`` are doubles of ``rng.random()``: the same numbers ``rng.uniform(low, high)``
        draws from them (it computes ``low + (high - low) * u``).
        """
        for src, w in zip(srcs.tolist(), (self.lo + (self.hi - self.lo) * raw).tolist(),
                          strict=True):
            self.edges[dst, src] = w

    def matrix(self) -> sp.csr_array:
        """The sparse (n, n) weight matrix of the edges so far."""
        keys = list(self.edges)
        rows = np.array([k[0] for k in keys], dtype=np.int64)
        cols = np.array([k[1] for k in keys], dtype=np.int64)
        values = np.array(list(self.edges.values()), dtype=np.float64)
        return sp.csr_array((values, (rows, cols)), shape=(self.n, self.n))

    def build(self, alpha: float, name: str) -> Topology:
        """Return the Topology."""
        return Topology(self.matrix(), self.access, alpha, name)


def chain(
    n: int,
    *,
    seed: int | np.random.Generator | None = None,
    weight_range: tuple[float, float] = (0.5, 5.0),
    alpha: float = 1.0,
) -> Topology:
    """Return a chain 1 -> 2 -> ... -> n where only robot 1 hears the leader.

    Args:
        n: Number of followers (>= 1).
        seed: Int seed, numpy Generator, or None.
        weight_range: ``(low, high)`` of the uniform edge weights.
        alpha: Leader gain.

    Returns:
        The Topology, named ``"chain-{n}"``.

    Raises:
        ValueError: On bad arguments.

    """
    b = _Builder(n, seed, weight_range)
    for k in range(1, b.n):
        b.add(k - 1, k)
    b.access[0] = 1.0
    return b.build(alpha, f"chain-{n}")


def star(
    n: int,
    *,
    seed: int | np.random.Generator | None = None,
    weight_range: tuple[float, float] = (0.5, 5.0),
    alpha: float = 1.0,
) -> Topology:
    """Return a star: robots 2..n listen to robot 1, and robot 1 hears the leader.

    Args:
        n: Number of followers (>= 1).
        seed: Int seed, numpy Generator, or None.
        weight_range: ``(low, high)`` of the uniform edge weights.
        alpha: Leader gain.

    Returns:
        The Topology, named ``"star-{n}"``.

    Raises:
        ValueError: On bad arguments.

    """
    b = _Builder(n, seed, weight_range)
    for k in range(1, b.n):
        b.add(0, k)
    b.access[0] = 1.0
    return b.build(alpha, f"star-{n}")


def tree(
    n: int,
    *,
    seed: int | np.random.Generator | None = None,
    weight_range: tuple[float, float] = (0.5, 5.0),
    alpha: float = 1.0,
    leader_prob: float = 0.0,
) -> Topology:
    """Return a random recursive tree rooted at robot 1.

    Each robot ``k > 1`` listens to one uniformly random earlier robot; robot 1
    hears the leader, and every other robot also hears it with probability
    ``leader_prob``.

    Args:
        n: Number of followers (>= 1).
        seed: Int seed, numpy Generator, or None.
        weight_range: ``(low, high)`` of the uniform edge weights.
        alpha: Leader gain.
        leader_prob: Probability that a robot other than 1 hears the leader.

    Returns:
        The Topology, named ``"tree-{n}"``.

    Raises:
        ValueError: On bad arguments.

    """
    b = _Builder(n, seed, weight_range, leader_prob=leader_prob)
    n, (leader_prob,) = b.n, b.checked
    for k in range(1, n):
        b.add(int(b.rng.integers(k)), k)
    b.hear_leader(0, range(1, n), leader_prob)
    return b.build(alpha, f"tree-{n}")


def random_dag(
    n: int,
    edge_prob: float = 0.3,
    leader_prob: float = 0.3,
    *,
    seed: int | np.random.Generator | None = None,
    weight_range: tuple[float, float] = (0.5, 5.0),
    alpha: float = 1.0,
) -> Topology:
    """Return a random acyclic follower digraph that the leader reaches.

    Robots are put in a random order; each robot except the first listens to one
    random earlier robot, plus every other earlier robot with probability
    ``edge_prob``. The first robot in the order hears the leader, the others with
    probability ``leader_prob``.

    Args:
        n: Number of followers (>= 1).
        edge_prob: Probability of each extra forward edge.
        leader_prob: Probability that a robot other than the first hears the leader.
        seed: Int seed, numpy Generator, or None.
        weight_range: ``(low, high)`` of the uniform edge weights.
        alpha: Leader gain.

    Returns:
        The Topology, named ``"random-dag-{n}"``.

    Raises:
        ValueError: On bad arguments.

    """
    b = _Builder(n, seed, weight_range, edge_prob=edge_prob, leader_prob=leader_prob)
    n, (edge_prob, leader_prob) = b.n, b.checked
    order = b.rng.permutation(n)
    for k in range(1, n):
        parent = int(b.rng.integers(k))
        hits, raw = _bernoulli_row(b.rng, k, edge_prob, parent)
        b.add_rows(int(order[k]), order[hits], raw)
    b.hear_leader(int(order[0]), order[1:], leader_prob)
    return b.build(alpha, f"random-dag-{n}")


def random_digraph(
    n: int,
    edge_prob: float = 0.3,
    leader_prob: float = 0.3,
    *,
    seed: int | np.random.Generator | None = None,
    weight_range: tuple[float, float] = (0.5, 5.0),
    alpha: float = 1.0,
) -> Topology:
    """Return a random follower digraph with cycles that the leader reaches.

    A random spanning tree rooted at the leader is drawn (random order; the first
    robot hears the leader, each later robot listens to one random earlier robot),
    then every other ordered pair ``(j, i)``, ``i != j``, gets an edge with
    probability ``edge_prob`` and robots other than the root hear the leader with
    probability ``leader_prob``. If no directed cycle resulted and ``n >= 2``, a
    reversed copy of one random tree edge is added, so the graph always has a cycle.

    Args:
        n: Number of followers (>= 1).
        edge_prob: Probability of each extra edge (any direction).
        leader_prob: Probability that a robot other than the root hears the leader.
        seed: Int seed, numpy Generator, or None.
        weight_range: ``(low, high)`` of the uniform edge weights.
        alpha: Leader gain.

    Returns:
        The Topology, named ``"random-digraph-{n}"``.

    Raises:
        ValueError: On bad arguments.

    """
    b = _Builder(n, seed, weight_range, edge_prob=edge_prob, leader_prob=leader_prob)
    n, (edge_prob, leader_prob) = b.n, b.checked
    order = [int(v) for v in b.rng.permutation(n)]
    tree_edges: list[tuple[int, int]] = []
    for k in range(1, n):
        src = order[int(b.rng.integers(k))]
        b.add(src, order[k])
        tree_edges.append((src, order[k]))
    tree_srcs: list[list[int]] = [[] for _ in range(n)]
    for src, dst in tree_edges:
        tree_srcs[dst].append(src)
    for dst in range(n):
        skip = np.zeros(n, dtype=bool)
        skip[dst] = True
        skip[tree_srcs[dst]] = True
        srcs = np.flatnonzero(~skip)  # the pairs that draw a test, in the original order
        hits, raw = _bernoulli_row(b.rng, len(srcs), edge_prob)
        b.add_rows(dst, srcs[hits], raw)
    b.hear_leader(order[0], order[1:], leader_prob)
    if n >= 2:
        if _acyclic(b.matrix()):
            src, dst = tree_edges[int(b.rng.integers(len(tree_edges)))]
            b.add(dst, src)
    return b.build(alpha, f"random-digraph-{n}")

