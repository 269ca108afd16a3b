"""The :class:`Topology` value class: a weighted leader-follower digraph and its matrices.

A :class:`Topology` holds the follower weight matrix ``W`` (``W[i, j] = w_ij > 0``
means follower ``i`` listens to follower ``j``, i.e. the edge ``j -> i``), the
leader-access vector ``m`` and the leader gain ``alpha`` (paper sec. III). Indices are
0-based internally; everything user-facing (edges, leader links, JSON, error messages)
numbers robots ``1..n`` and the leader ``0``. Reading and writing (dict, JSON, files,
networkx) is :mod:`etc_envs.topology.io`; the paper's graphs and the seeded generators are
:mod:`etc_envs.topology.presets`.

Sparse: a topology stores its follower weights as a canonical ``scipy.sparse`` CSR matrix
(:attr:`Topology.weights_csr`) and can be built from one without ever forming the dense
``(n, n)`` matrix; validation, equality, hashing, edges, the variants, pickling and I/O are all
O(n + nnz). The dense :attr:`Topology.weights` (and :attr:`~Topology.laplacian`,
:attr:`~Topology.pinned_laplacian`) are built only when asked for; the sparse
:attr:`Topology.pinned_laplacian_csr` never needs them.
"""

from __future__ import annotations

import os
from collections import deque
from collections.abc import Iterable, Mapping
from typing import Any

import networkx as nx
import numpy as np
import scipy.sparse as sp

from etc_envs.checks import UsageError
from etc_envs.topology import _codec
from etc_envs.topology._base import (
    MAX_GAIN,
    MAX_ROBOTS,
    _check_alpha,
    _fmt,
    _links_to_access,
    _short,
)

__all__ = ["Topology", "reachable_from_leader", "MAX_ROBOTS", "MAX_GAIN"]

def _acyclic(weights: Any) -> bool:
    """True if the digraph of ``weights`` (``w_ij > 0``: edge j -> i) has no directed cycle.

    ``weights`` is a dense (n, n) array or a ``scipy.sparse`` matrix (read in O(n + nnz)).
    """
    if sp.issparse(weights):
        coo = sp.coo_array(weights)
        keep = coo.data > 0
        rows, cols, n = coo.row[keep], coo.col[keep], coo.shape[0]
    else:
        rows, cols = np.nonzero(weights)
        n = len(weights)
    g = nx.DiGraph()
    g.add_nodes_from(range(n))
    g.add_edges_from(zip(cols.tolist(), rows.tolist(), strict=True))
    return nx.is_directed_acyclic_graph(g)


def reachable_from_leader(weights: Any, leader_access: Any) -> np.ndarray:
    """Return which followers the leader reaches through directed paths (BFS).

    The leader reaches follower ``i`` directly when ``leader_access[i]`` is nonzero,
    and information flows from follower ``j`` to follower ``i`` when ``weights[i, j] > 0``.

    Args:
        weights: (n, n) weight matrix, ``weights[i, j] > 0`` meaning ``i`` listens to ``j``:
            a dense array or a ``scipy.sparse`` matrix (sparse: O(n + nnz), nothing dense).
        leader_access: (n,) vector, nonzero where the robot hears the leader.

    Returns:
        Boolean array of shape (n,), True where the robot is reachable from the leader.

    """
    m = np.asarray(leader_access, dtype=float).reshape(-1)
    n = m.shape[0]
    reached = m != 0
    if sp.issparse(weights):
        coo = sp.coo_array(weights)
        keep = coo.data > 0
        listeners, speakers = coo.row[keep], coo.col[keep]
    else:
        listeners, speakers = np.nonzero(np.asarray(weights, dtype=float) > 0)
    # listeners of each robot j, from one scan of the matrix (not one column scan per robot)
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


def _frozen(a: np.ndarray, dtype: Any) -> np.ndarray:
    """``a`` as a read-only contiguous array of ``dtype`` (a copy unless it already is one)."""
    out = np.array(a, dtype=dtype, copy=True, order="C")
    out.setflags(write=False)
    return out


def _index_dtype(n: int, nnz: int) -> type[np.integer]:
    """int32 indices where they fit (scipy's own choice), else int64."""
    return np.int32 if max(n + 1, nnz) < 2**31 else np.int64


def _csr(n: int, indptr: np.ndarray, indices: np.ndarray, data: np.ndarray) -> sp.csr_array:
    """A canonical (sorted, duplicate-free, no explicit zeros) read-only ``csr_array``."""
    idx = _index_dtype(n, len(data))
    out = sp.csr_array((_frozen(data, np.float64), _frozen(indices, idx), _frozen(indptr, idx)),
                       shape=(n, n), copy=False)
    out.has_sorted_indices = True
    out.has_canonical_format = True
    return out


def _first_bad(bad: np.ndarray, rows: np.ndarray, cols: np.ndarray,
               values: np.ndarray) -> tuple[int, int, float]:
    """The first (row-major) entry where ``bad`` holds: ``(row, col, value)``."""
    k = int(np.flatnonzero(bad)[0])
    return int(rows[k]), int(cols[k]), float(values[k])


def _sparse_weights(weights: Any) -> sp.csr_array:
    """Validate a ``scipy.sparse`` weight matrix and return its canonical CSR form.

    Duplicate entries are summed and explicit zeros dropped (what converting it to a dense
    array would give); the checks and messages are the dense constructor's, in its order,
    and nothing of size (n, n) is built.

    Raises:
        ValueError: On a wrong shape, non-numeric, non-finite, negative or too large weights,
            or a self-loop.

    """
    shape = tuple(int(s) for s in weights.shape)
    if len(shape) != 2:
        raise UsageError(f"weights must be a 2-D (n, n) array, got shape {shape}")
    if shape[0] != shape[1]:
        raise UsageError(f"weights must be square (n, n), got shape {shape}")
    n = shape[0]
    if n == 0:
        raise UsageError("topology has no robots (empty graph)")
    try:
        coo = sp.coo_array(weights)
        data = np.asarray(coo.data, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise UsageError(f"weights must be a numeric (n, n) array: {exc}") from None
    csr = sp.csr_array((data, (coo.row, coo.col)), shape=(n, n))  # sums duplicates
    csr.sum_duplicates()
    csr.sort_indices()
    csr.eliminate_zeros()
    data = csr.data + 0.0  # (-0.0 -> 0.0; eliminated already, but keep the dense rule)
    cols = csr.indices
    rows = np.repeat(np.arange(n), np.diff(csr.indptr))
    bad = ~np.isfinite(data)
    if bad.any():
        i, j, v = _first_bad(bad, rows, cols, data)
        raise UsageError(f"edge {j + 1}->{i + 1} has non-finite weight {v}")
    neg = data < 0
    if neg.any():
        i, j, v = _first_bad(neg, rows, cols, data)
        raise UsageError(f"edge {j + 1}->{i + 1} has negative weight {_fmt(v)}")
    diag = rows == cols
    if diag.any():
        raise UsageError(f"self-loop on robot {int(rows[np.flatnonzero(diag)[0]]) + 1}")
    big = data > MAX_GAIN
    if big.any():
        i, j, v = _first_bad(big, rows, cols, data)
        raise UsageError(f"edge {j + 1}->{i + 1} has weight {_fmt(v)} above "
                         f"the largest allowed {MAX_GAIN:g}")
    return _csr(n, csr.indptr, cols, data)


def _dense_weights(weights: Any) -> np.ndarray:
    """Validate a dense weight matrix and return it as a read-only float64 copy.

    Raises:
        ValueError: On a wrong shape, non-numeric, non-finite, negative or too large weights,
            or a self-loop.

    """
    try:
        w = np.array(weights, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise UsageError(f"weights must be a numeric (n, n) array: {exc}") from None
    if w.ndim != 2:
        raise UsageError(f"weights must be a 2-D (n, n) array, got shape {w.shape}")
    if w.shape[0] != w.shape[1]:
        raise UsageError(f"weights must be square (n, n), got shape {w.shape}")
    n = w.shape[0]
    if n == 0:
        raise UsageError("topology has no robots (empty graph)")
    bad = ~np.isfinite(w)
    if bad.any():
        i, j = np.argwhere(bad)[0]
        raise UsageError(f"edge {j + 1}->{i + 1} has non-finite weight {w[i, j]}")
    neg = w < 0
    if neg.any():
        i, j = np.argwhere(neg)[0]
        raise UsageError(f"edge {j + 1}->{i + 1} has negative weight {_fmt(float(w[i, j]))}")
    diag = np.flatnonzero(np.diag(w) != 0)
    if diag.size:
        raise UsageError(f"self-loop on robot {diag[0] + 1}")
    big = w > MAX_GAIN
    if big.any():
        i, j = np.argwhere(big)[0]
        raise UsageError(f"edge {j + 1}->{i + 1} has weight {_fmt(float(w[i, j]))} above "
                         f"the largest allowed {MAX_GAIN:g}")
    w += 0.0  # -0.0 -> +0.0: equal matrices have equal bytes
    w.setflags(write=False)  # ``w`` is this object's own copy (np.array copies)
    return w


def _dense_to_csr(w: np.ndarray) -> sp.csr_array:
    """The canonical CSR form of a validated dense weight matrix."""
    rows, cols = np.nonzero(w)  # row-major: sorted, unique
    n = w.shape[0]
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(np.bincount(rows, minlength=n), out=indptr[1:])
    return _csr(n, indptr, cols, w[rows, cols])


# --------------------------------------------------------------------------- Topology


class Topology:
    """Weighted digraph of n follower robots plus leader links (paper sec. III).

    The follower weights are stored sparse (:attr:`weights_csr`, canonical CSR); the dense
    :attr:`weights` is built on first access for a topology given sparse weights. A
    topology is immutable: ``copy.copy`` and ``copy.deepcopy`` return it unchanged, and
    pickling sends only the sparse data.

    Attributes:
        weights: Read-only (n, n) float64 array; ``weights[i, j] = w_ij > 0`` means
            follower ``i`` listens to follower ``j`` (edge ``j -> i``), 0-based.
        weights_csr: The same matrix as a canonical ``scipy.sparse.csr_array``.
        leader_access: Read-only (n,) float64 0/1 array ``m``; ``m_i = 1`` when
            follower ``i`` hears the leader.
        alpha: Leader gain ``alpha > 0``.
        name: Free-form label.

    Args:
        weights: (n, n) array of nonnegative finite weights with zero diagonal, dense
            (array-like) or any ``scipy.sparse`` matrix/array (duplicates summed, explicit
            zeros dropped, validated without building the dense matrix).
        leader_access: (n,) array of 0/1 or bool.
        alpha: Leader gain, positive and finite.
        name: Label kept through serialization.

    Raises:
        ValueError: If the data is malformed, or if some robot cannot be reached
            from the leader (the message names the problem).

    """

    __slots__ = ("_csr", "_dense", "_leader_access", "_alpha", "_name", "_pinned_csr")

    def __init__(
        self, weights: Any, leader_access: Any, alpha: float, name: str = "custom"
    ) -> None:
        dense: np.ndarray | None
        if sp.issparse(weights):
            csr, dense = _sparse_weights(weights), None
        else:
            dense = _dense_weights(weights)
            csr = None
        n = int(dense.shape[0]) if dense is not None else int(csr.shape[0])

        try:
            m = np.array(leader_access, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise UsageError(f"leader_access must be a 0/1 array: {exc}") from None
        if m.shape != (n,):
            raise UsageError(
                f"leader_access must have length n={n} (one entry per robot), got shape {m.shape}"
            )
        if not np.all((m == 0) | (m == 1)):
            raise UsageError(f"leader_access must contain only 0/1 values, got {m.tolist()}")

        a = _check_alpha(alpha)
        if not isinstance(name, str):
            raise UsageError(f"name must be a string, got {_short(name)}")

        if not m.any():
            raise UsageError("no robot hears the leader; at least one leader link is required")
        if csr is None and dense is not None:   # (one of the two is set)
            csr = _dense_to_csr(dense)
        _check_reached(csr, m)
        self._set(csr, dense, _readonly(m + 0.0), a, name)

    def _set(self, csr: sp.csr_array, dense: np.ndarray | None, access: np.ndarray,
             alpha: float, name: str) -> None:
        """Fill the slots (from validated data)."""
        self._csr = csr
        self._dense = dense
        self._leader_access = access
        self._alpha = alpha
        self._name = name
        self._pinned_csr = None

    @classmethod
    def _trusted(cls, csr: sp.csr_array, dense: np.ndarray | None, access: np.ndarray,
                 alpha: float, name: str) -> Topology:
        """A topology from data already validated (by another topology), without checks."""
        out = cls.__new__(cls)
        out._set(csr, dense, access, alpha, name)
        return out

    # ----------------------------------------------------------------- basic data

    @property
    def weights(self) -> np.ndarray:
        """Read-only dense (n, n) follower weight matrix ``W`` (``W[i, j]``: i listens to j).

        Built from :attr:`weights_csr` on first access (and kept) for a topology given
        sparse weights; prefer :attr:`weights_csr` for large teams.
        """
        if self._dense is None:
            w = self._csr.toarray()
            w.setflags(write=False)
            self._dense = w
        return self._dense

    @property
    def weights_csr(self) -> sp.csr_array:
        """The follower weights as a canonical ``scipy.sparse.csr_array`` (n, n), float64.

        Sorted indices, no duplicates, no explicit zeros, no diagonal entries. The same
        object on every call, with read-only ``data``/``indices``/``indptr``: do not modify
        it (``.copy()`` gives a writable one).
        """
        return self._csr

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
        return int(self._csr.shape[0])

    @property
    def nnz(self) -> int:
        """Number of follower edges (nonzero weights)."""
        return int(self._csr.nnz)

    @property
    def density(self) -> float:
        """Fraction of the (n, n) weight matrix that is nonzero, ``nnz / n**2``."""
        return self.nnz / float(self.n) ** 2

    # ----------------------------------------------------------------- matrices

    @property
    def laplacian(self) -> np.ndarray:
        """Dense in-degree Laplacian ``L = Delta - W``, ``Delta_ii = sum_j w_ij`` (new array)."""
        w = self.weights
        return np.diag(w.sum(axis=1)) - w

    @property
    def leader_matrix(self) -> np.ndarray:
        """Dense leader matrix ``M = diag(m)`` (new array)."""
        return np.diag(self._leader_access)

    @property
    def pinned_laplacian(self) -> np.ndarray:
        """Dense pinned Laplacian ``H = L + alpha M`` (the paper's ``L_1(D)``; new array).

        For large teams use :attr:`pinned_laplacian_csr`.
        """
        # one (n, n) allocation; bit-identical to ``laplacian + alpha * leader_matrix``
        # (off-diagonal 0.0 - w_ij, +0.0 where there is no edge; diagonal sum_j w_ij + alpha m_i)
        w = self.weights
        h = np.subtract(0.0, w)
        np.fill_diagonal(h, w.sum(axis=1) + self._alpha * self._leader_access)
        return h

    @property
    def pinned_laplacian_csr(self) -> sp.csr_array:
        """Sparse pinned Laplacian ``H = L + alpha M`` as a canonical ``csr_array``.

        Built in O(n + nnz) without dense arrays, once, and kept (read-only arrays; do not
        modify it). Every diagonal entry is stored (it is positive). Its off-diagonal
        entries equal :attr:`pinned_laplacian`'s exactly; a diagonal entry is the row sum in
        another summation order, so it can differ from the dense one in the last bits
        (only for robots with three or more in-edges).
        """
        if self._pinned_csr is None:
            self._pinned_csr = _pinned_csr(self._csr, self._alpha * self._leader_access)
        return self._pinned_csr

    # ----------------------------------------------------------------- structure

    def _coo(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(rows, cols, weights)`` of the follower edges, row-major, 0-based."""
        csr = self._csr
        rows = np.repeat(np.arange(self.n), np.diff(csr.indptr))
        return rows, csr.indices, csr.data

    @property
    def edges(self) -> list[tuple[int, int, float]]:
        """Follower edges ``(from, to, w)``, 1-based, sorted; ``to`` listens to ``from``."""
        rows, cols, data = self._coo()
        order = np.lexsort((rows, cols))  # by from (col), then to (row); pairs are unique
        return list(zip((cols[order] + 1).tolist(), (rows[order] + 1).tolist(),
                        data[order].tolist(), strict=True))

    @property
    def leader_links(self) -> list[int]:
        """Sorted 1-based ids of the robots that hear the leader."""
        return (np.flatnonzero(self._leader_access) + 1).tolist()

    def is_acyclic(self) -> bool:
        """Return True if the follower digraph has no directed cycle."""
        return _acyclic(self._csr)

    # ----------------------------------------------------------------- variants

    def with_alpha(self, alpha: float) -> Topology:
        """Return a copy with leader gain ``alpha``.

        Args:
            alpha: New positive finite leader gain.

        Returns:
            A new Topology with the same edges, leader links and name.

        """
        return Topology._trusted(self._csr, self._dense, self._leader_access,
                                 _check_alpha(alpha), self._name)

    def with_leader_links(self, links: Iterable[int]) -> Topology:
        """Return a copy where exactly the robots ``links`` (1-based) hear the leader.

        Args:
            links: 1-based robot ids.

        Returns:
            A new Topology with the same edges, alpha and name.

        Raises:
            ValueError: On bad ids, or if some robot becomes unreachable from the leader.

        """
        access = _links_to_access(links, self.n)
        if not access.any():
            raise UsageError("no robot hears the leader; at least one leader link is required")
        _check_reached(self._csr, access)
        return Topology._trusted(self._csr, self._dense, _readonly(access), self._alpha,
                                 self._name)

    # ----------------------------------------------------------------- I/O (etc_envs.topology.io)
    # (implemented in etc_envs.topology._codec, below this module, which io wraps too: no
    # import cycle between graph and io)

    def to_dict(self) -> dict[str, Any]:
        """The public JSON-contract dictionary (:func:`etc_envs.topology.io.to_dict`)."""
        return _codec.to_dict(self)

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Topology:
        """Build a Topology from a JSON-contract dict (:func:`etc_envs.topology.io.from_dict`)."""
        return cls(*_codec.parse_dict(d))

    def to_json(self, indent: int | None = 2) -> str:
        """JSON text of :meth:`to_dict` (``indent=None``: one line)."""
        return _codec.to_json(self, indent)

    @classmethod
    def from_json(cls, text: str) -> Topology:
        """Parse topology JSON text (:func:`etc_envs.topology.io.from_json`)."""
        return cls(*_codec.parse_json(text))

    def save(self, path: str | os.PathLike[str]) -> None:
        """Write the topology as JSON to ``path``."""
        _codec.save(self, path)

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Topology:
        """Read a topology JSON file of at most 64 MiB (:func:`etc_envs.topology.io.load`)."""
        return _codec.load(path, cls)

    def to_networkx(self) -> nx.DiGraph:
        """A ``nx.DiGraph``, leader node 0 (:func:`etc_envs.topology.io.to_networkx`)."""
        return _codec.to_networkx(self)

    @classmethod
    def from_networkx(cls, G: nx.DiGraph, alpha: float | None = None,  # noqa: N803
                      leader_links: Iterable[int] | None = None) -> Topology:
        """A Topology from a ``nx.DiGraph`` (:func:`etc_envs.topology.io.from_networkx`)."""
        return cls(*_codec.parse_networkx(G, alpha, leader_links))

    # ----------------------------------------------------------------- dunder

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Topology):
            return NotImplemented
        a, b = self._csr, other._csr
        return (
            self._name == other._name
            and self._alpha == other._alpha
            and a.shape == b.shape
            and np.array_equal(a.indptr, b.indptr)
            and np.array_equal(a.indices, b.indices)
            and np.array_equal(a.data, b.data)
            and np.array_equal(self._leader_access, other._leader_access)
        )

    def __hash__(self) -> int:
        csr = self._csr
        return hash((self._name, self._alpha, self.n, csr.indptr.astype(np.int64).tobytes(),
                     csr.indices.astype(np.int64).tobytes(), csr.data.tobytes(),
                     self._leader_access.tobytes()))

    def __repr__(self) -> str:
        return (
            f"Topology(name={self._name!r}, n={self.n}, edges={self.nnz}, "
            f"alpha={self._alpha:g}, leader_links={self.leader_links})"
        )

    def __copy__(self) -> Topology:
        return self  # immutable

    def __deepcopy__(self, memo: dict[int, Any]) -> Topology:
        return self  # immutable: a snapshot may share it

    def __reduce__(self) -> tuple[Any, ...]:
        csr = self._csr
        return (_unpickle, (type(self), self.n, np.asarray(csr.indptr), np.asarray(csr.indices),
                            np.asarray(csr.data), np.asarray(self._leader_access), self._alpha,
                            self._name))


def _unpickle(cls: type[Topology], n: int, indptr: np.ndarray, indices: np.ndarray,
              data: np.ndarray, access: np.ndarray, alpha: float, name: str) -> Topology:
    """Rebuild a pickled topology (validated again: a pickle is data from outside)."""
    weights = sp.csr_array((np.asarray(data, dtype=np.float64), indices, indptr), shape=(n, n))
    return cls(weights, access, alpha, name)


def _check_reached(csr: sp.csr_array, access: np.ndarray) -> None:
    """Raise naming the robots the leader does not reach (BFS on the sparse graph)."""
    reached = reachable_from_leader(csr, access)
    if not reached.all():
        missing = ", ".join(str(i + 1) for i in np.flatnonzero(~reached))
        noun = "robot" if (~reached).sum() == 1 else "robots"
        raise UsageError(f"{noun} {missing} cannot be reached from the leader")


def _pinned_csr(w: sp.csr_array, pin: np.ndarray) -> sp.csr_array:
    """``H = diag(W 1 + pin) - W`` as a canonical CSR matrix, in O(n + nnz).

    ``w`` is canonical with no diagonal entries, so each row gets exactly one diagonal entry
    inserted at its sorted place.
    """
    n = w.shape[0]
    counts = np.diff(w.indptr)
    rows = np.repeat(np.arange(n), counts)
    cols = w.indices
    indptr = w.indptr.astype(np.int64) + np.arange(n + 1)
    before = np.bincount(rows[cols < rows], minlength=n)  # entries left of the diagonal
    diag_pos = indptr[:-1] + before
    off_pos = np.arange(len(cols)) + rows + (cols > rows)
    indices = np.empty(len(cols) + n, dtype=np.int64)
    data = np.empty(len(cols) + n, dtype=np.float64)
    indices[off_pos] = cols
    data[off_pos] = np.subtract(0.0, w.data)
    indices[diag_pos] = np.arange(n)
    data[diag_pos] = np.bincount(rows, weights=w.data, minlength=n) + pin
    return _csr(n, indptr, indices, data)
