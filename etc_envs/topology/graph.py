"""The :class:`Topology` value class: a weighted leader-follower digraph and its matrices.

A :class:`Topology` holds the follower weight matrix ``W`` (``W[i, j] = w_ij > 0``
means follower ``i`` listens to follower ``j``, i.e. the edge ``j -> i``), the
leader-access vector ``m`` and the leader gain ``alpha`` (paper sec. III). Indices are
0-based internally; everything user-facing (edges, leader links, JSON, error messages)
numbers robots ``1..n`` and the leader ``0``. Reading and writing (dict, JSON, files,
networkx) is :mod:`etc_envs.topology.io`; the paper's graphs and the seeded generators are
:mod:`etc_envs.topology.presets`.
"""

from __future__ import annotations

import math
import numbers
import os
import reprlib
from collections import deque
from collections.abc import Iterable, Mapping
from typing import Any

import networkx as nx
import numpy as np

from etc_envs.checks import is_integer, is_real

__all__ = ["Topology", "reachable_from_leader", "MAX_ROBOTS", "MAX_GAIN"]

#: Largest follower count a topology may have (its dense (n, n) weight matrix takes 128 MiB).
MAX_ROBOTS = 4096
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
        raise ValueError(f"alpha must be a positive finite number, got {shown}")
    if float(alpha) > MAX_GAIN:
        raise ValueError(f"alpha must be at most {MAX_GAIN:g}, got {_fmt(float(alpha))}")
    return float(alpha)


def _robot_id(x: Any, what: str) -> int:
    """Return ``x`` as an int robot id, or raise naming ``what`` if it is not an integer."""
    if not _is_int(x):
        raise ValueError(f"{what}: robot ids must be integers, got {_short(x)}")
    return int(x)


def _links_to_access(links: Iterable[Any], n: int) -> np.ndarray:
    """Convert 1-based leader links to a 0/1 access vector of length ``n``.

    Raises:
        ValueError: On non-integer, out-of-range or duplicate robot ids.

    """
    if isinstance(links, (str, bytes)) or not isinstance(links, Iterable):
        raise ValueError(f"leader links must be a list of robot ids, got {_short(links)}")
    access = np.zeros(n, dtype=float)
    for raw in links:
        i = _robot_id(raw, f"leader link {_short(raw)}")
        if not 1 <= i <= n:
            raise ValueError(f"leader link {_fmt(i)} names robot {_fmt(i)}, but robots are "
                             f"numbered 1..{n}")
        if access[i - 1]:
            raise ValueError(f"duplicate leader link {i}")
        access[i - 1] = 1.0
    return access


def _acyclic(weights: np.ndarray) -> bool:
    """True if the digraph of ``weights`` (``w_ij > 0``: edge j -> i) has no directed cycle."""
    g = nx.DiGraph()
    g.add_nodes_from(range(len(weights)))
    rows, cols = np.nonzero(weights)
    g.add_edges_from((int(j), int(i)) for i, j in zip(rows, cols, strict=True))
    return nx.is_directed_acyclic_graph(g)



def reachable_from_leader(weights: Any, leader_access: Any) -> np.ndarray:
    """Return which followers the leader reaches through directed paths (BFS).

    The leader reaches follower ``i`` directly when ``leader_access[i]`` is nonzero,
    and information flows from follower ``j`` to follower ``i`` when ``weights[i, j] > 0``.

    Args:
        weights: (n, n) weight matrix, ``weights[i, j] > 0`` meaning ``i`` listens to ``j``.
        leader_access: (n,) vector, nonzero where the robot hears the leader.

    Returns:
        Boolean array of shape (n,), True where the robot is reachable from the leader.

    """
    w = np.asarray(weights, dtype=float)
    m = np.asarray(leader_access, dtype=float).reshape(-1)
    n = m.shape[0]
    reached = m != 0
    # listeners of each robot j, from one scan of the matrix (not one column scan per robot)
    listeners, speakers = np.nonzero(w > 0)
    order = np.argsort(speakers, kind="stable")
    listeners = listeners[order].tolist()
    starts = np.searchsorted(speakers[order], np.arange(n + 1)).tolist()
    queue = deque(int(i) for i in np.flatnonzero(reached))
    while queue:
        j = queue.popleft()
        if j >= n:  # a column beyond the access vector (a malformed call): nothing listens
            continue
        for i in listeners[starts[j]:starts[j + 1]]:
            if i < n and not reached[i]:
                reached[i] = True
                queue.append(i)
    return reached[:n]


def _readonly(a: np.ndarray) -> np.ndarray:
    """Return a read-only float64 copy of ``a``."""
    out = np.array(a, dtype=np.float64, copy=True)
    out.setflags(write=False)
    return out


# --------------------------------------------------------------------------- Topology


class Topology:
    """Weighted digraph of n follower robots plus leader links (paper sec. III).

    Attributes:
        weights: Read-only (n, n) float64 array; ``weights[i, j] = w_ij > 0`` means
            follower ``i`` listens to follower ``j`` (edge ``j -> i``), 0-based.
        leader_access: Read-only (n,) float64 0/1 array ``m``; ``m_i = 1`` when
            follower ``i`` hears the leader.
        alpha: Leader gain ``alpha > 0``.
        name: Free-form label.

    Args:
        weights: (n, n) array of nonnegative finite weights with zero diagonal.
        leader_access: (n,) array of 0/1 or bool.
        alpha: Leader gain, positive and finite.
        name: Label kept through serialization.

    Raises:
        ValueError: If the data is malformed, or if some robot cannot be reached
            from the leader (the message names the problem).

    """

    __slots__ = ("_weights", "_leader_access", "_alpha", "_name")

    def __init__(
        self, weights: Any, leader_access: Any, alpha: float, name: str = "custom"
    ) -> None:
        try:
            w = np.array(weights, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"weights must be a numeric (n, n) array: {exc}") from None
        if w.ndim != 2:
            raise ValueError(f"weights must be a 2-D (n, n) array, got shape {w.shape}")
        if w.shape[0] != w.shape[1]:
            raise ValueError(f"weights must be square (n, n), got shape {w.shape}")
        n = w.shape[0]
        if n == 0:
            raise ValueError("topology has no robots (empty graph)")
        bad = ~np.isfinite(w)
        if bad.any():
            i, j = np.argwhere(bad)[0]
            raise ValueError(f"edge {j + 1}->{i + 1} has non-finite weight {w[i, j]}")
        neg = w < 0
        if neg.any():
            i, j = np.argwhere(neg)[0]
            raise ValueError(f"edge {j + 1}->{i + 1} has negative weight {_fmt(float(w[i, j]))}")
        diag = np.flatnonzero(np.diag(w) != 0)
        if diag.size:
            raise ValueError(f"self-loop on robot {diag[0] + 1}")
        big = w > MAX_GAIN
        if big.any():
            i, j = np.argwhere(big)[0]
            raise ValueError(f"edge {j + 1}->{i + 1} has weight {_fmt(float(w[i, j]))} above "
                             f"the largest allowed {MAX_GAIN:g}")

        try:
            m = np.array(leader_access, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise ValueError(f"leader_access must be a 0/1 array: {exc}") from None
        if m.shape != (n,):
            raise ValueError(
                f"leader_access must have length n={n} (one entry per robot), got shape {m.shape}"
            )
        if not np.all((m == 0) | (m == 1)):
            raise ValueError(f"leader_access must contain only 0/1 values, got {m.tolist()}")

        a = _check_alpha(alpha)
        if not isinstance(name, str):
            raise ValueError(f"name must be a string, got {_short(name)}")

        if not m.any():
            raise ValueError("no robot hears the leader; at least one leader link is required")
        reached = reachable_from_leader(w, m)
        if not reached.all():
            missing = ", ".join(str(i + 1) for i in np.flatnonzero(~reached))
            noun = "robot" if (~reached).sum() == 1 else "robots"
            raise ValueError(f"{noun} {missing} cannot be reached from the leader")

        w.setflags(write=False)  # ``w`` is this object's own copy (np.array copies)
        self._weights = w
        self._leader_access = _readonly(m)
        self._alpha = a
        self._name = name

    # ----------------------------------------------------------------- basic data

    @property
    def weights(self) -> np.ndarray:
        """Read-only (n, n) follower weight matrix ``W`` (``W[i, j]``: i listens to j)."""
        return self._weights

    @property
    def leader_access(self) -> np.ndarray:
        """Read-only (n,) 0/1 leader-access vector ``m``."""
        return self._leader_access

    @property
    def alpha(self) -> float:
        """Leader gain ``alpha``."""
        return self._alpha

    @property
    def name(self) -> str:
        """Label of the topology."""
        return self._name

    @property
    def n(self) -> int:
        """Number of follower robots."""
        return int(self._weights.shape[0])

    # ----------------------------------------------------------------- matrices

    @property
    def laplacian(self) -> np.ndarray:
        """In-degree Laplacian ``L = Delta - W`` with ``Delta_ii = sum_j w_ij``."""
        return np.diag(self._weights.sum(axis=1)) - self._weights

    @property
    def leader_matrix(self) -> np.ndarray:
        """Leader matrix ``M = diag(m)``."""
        return np.diag(self._leader_access)

    @property
    def pinned_laplacian(self) -> np.ndarray:
        """Pinned Laplacian ``H = L + alpha M`` (the paper's ``L_1(D)``)."""
        # one (n, n) allocation; bit-identical to ``laplacian + alpha * leader_matrix``
        # (off-diagonal 0.0 - w_ij, +0.0 where there is no edge; diagonal sum_j w_ij + alpha m_i)
        h = np.subtract(0.0, self._weights)
        np.fill_diagonal(h, self._weights.sum(axis=1) + self._alpha * self._leader_access)
        return h

    # ----------------------------------------------------------------- structure

    @property
    def edges(self) -> list[tuple[int, int, float]]:
        """Follower edges ``(from, to, w)``, 1-based, sorted; ``to`` listens to ``from``."""
        rows, cols = np.nonzero(self._weights)
        out = [
            (int(j) + 1, int(i) + 1, float(self._weights[i, j]))
            for i, j in zip(rows, cols, strict=True)
        ]
        return sorted(out)

    @property
    def leader_links(self) -> list[int]:
        """Sorted 1-based ids of the robots that hear the leader."""
        return [int(i) + 1 for i in np.flatnonzero(self._leader_access)]

    def is_acyclic(self) -> bool:
        """Return True if the follower digraph has no directed cycle."""
        return _acyclic(self._weights)

    # ----------------------------------------------------------------- variants

    def with_alpha(self, alpha: float) -> Topology:
        """Return a copy with leader gain ``alpha``.

        Args:
            alpha: New positive finite leader gain.

        Returns:
            A new Topology with the same edges, leader links and name.

        """
        return Topology(self._weights, self._leader_access, alpha, self._name)

    def with_leader_links(self, links: Iterable[int]) -> Topology:
        """Return a copy where exactly the robots ``links`` (1-based) hear the leader.

        Args:
            links: 1-based robot ids.

        Returns:
            A new Topology with the same edges, alpha and name.

        Raises:
            ValueError: On bad ids, or if some robot becomes unreachable from the leader.

        """
        return Topology(self._weights, _links_to_access(links, self.n), self._alpha, self._name)

    # ----------------------------------------------------------------- I/O (etc_envs.topology.io)

    def to_dict(self) -> dict[str, Any]:
        """The public JSON-contract dictionary (:func:`etc_envs.topology.io.to_dict`)."""
        return _io().to_dict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Topology:
        """Build a Topology from a JSON-contract dict (:func:`etc_envs.topology.io.from_dict`)."""
        return _io().from_dict(d, cls)

    def to_json(self, indent: int | None = 2) -> str:
        """JSON text of :meth:`to_dict` (``indent=None``: one line)."""
        return _io().to_json(self, indent)

    @classmethod
    def from_json(cls, text: str) -> Topology:
        """Parse topology JSON text (:func:`etc_envs.topology.io.from_json`)."""
        return _io().from_json(text, cls)

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the topology as JSON to ``path``."""
        _io().save(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Topology:
        """Read a topology JSON file of at most 64 MiB (:func:`etc_envs.topology.io.load`)."""
        return _io().load(path, cls)

    def to_networkx(self) -> nx.DiGraph:
        """A ``nx.DiGraph``, leader node 0 (:func:`etc_envs.topology.io.to_networkx`)."""
        return _io().to_networkx(self)

    @classmethod
    def from_networkx(cls, G: nx.DiGraph, alpha: float | None = None,  # noqa: N803
                      leader_links: Iterable[int] | None = None) -> Topology:
        """A Topology from a ``nx.DiGraph`` (:func:`etc_envs.topology.io.from_networkx`)."""
        return _io().from_networkx(G, alpha, leader_links, cls)

    # ----------------------------------------------------------------- dunder

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Topology):
            return NotImplemented
        return (
            self._name == other._name
            and self._alpha == other._alpha
            and np.array_equal(self._weights, other._weights)
            and np.array_equal(self._leader_access, other._leader_access)
        )

    def __hash__(self) -> int:
        return hash(
            (self._name, self._alpha, self._weights.tobytes(), self._leader_access.tobytes())
        )

    def __repr__(self) -> str:
        return (
            f"Topology(name={self._name!r}, n={self.n}, edges={len(self.edges)}, "
            f"alpha={self._alpha:g}, leader_links={self.leader_links})"
        )



def _io():  # noqa: ANN202 - the I/O module, imported when first used (it imports this one)
    from etc_envs.topology import io

    return io
