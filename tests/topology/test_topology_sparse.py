"""Sparse-built topologies (issue 18): the same graph given dense or as ``scipy.sparse``."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest
import scipy.sparse as sp

from etc_envs.topology import MAX_ROBOTS, Topology, paper_simulation, random_dag, random_digraph
from etc_envs.topology import io as topo_io

FORMATS = ["csr_array", "csc_array", "coo_array", "lil_array", "dok_array", "csr_matrix",
           "coo_matrix", "bsr_array"]


def _as(fmt: str, w: np.ndarray):
    return getattr(sp, fmt)(w)


def _graphs() -> list[Topology]:
    return [paper_simulation("partial"), random_dag(30, seed=1), random_digraph(12, seed=2),
            random_dag(200, edge_prob=0.02, leader_prob=0.05, seed=3)]


@pytest.mark.parametrize("fmt", FORMATS)
@pytest.mark.parametrize("k", range(4))
def test_sparse_and_dense_built_are_the_same(fmt: str, k: int) -> None:
    dense = _graphs()[k]
    w = np.array(dense.weights)
    sparse = Topology(_as(fmt, w), dense.leader_access, dense.alpha, dense.name)
    assert sparse == dense and hash(sparse) == hash(dense)
    assert sparse.edges == dense.edges and sparse.leader_links == dense.leader_links
    assert sparse.to_json() == dense.to_json()
    assert sparse.nnz == dense.nnz == len(dense.edges) == np.count_nonzero(w)
    assert sparse.density == dense.density == np.count_nonzero(w) / w.size
    assert sparse.is_acyclic() == dense.is_acyclic()
    assert repr(sparse) == repr(dense)
    np.testing.assert_array_equal(sparse.weights, w)
    assert not sparse.weights.flags.writeable and sparse.weights is sparse.weights
    np.testing.assert_array_equal(sparse.pinned_laplacian, dense.pinned_laplacian)
    np.testing.assert_array_equal(sparse.laplacian, dense.laplacian)
    for topo in (sparse, dense):
        csr = topo.weights_csr
        assert isinstance(csr, sp.csr_array) and csr.dtype == np.float64
        assert csr.has_canonical_format and np.all(csr.data != 0)
        assert not np.any(csr.diagonal())
        np.testing.assert_array_equal(csr.toarray(), w)
        h = topo.pinned_laplacian_csr
        assert isinstance(h, sp.csr_array) and h.has_canonical_format
        np.testing.assert_allclose(h.toarray(), dense.pinned_laplacian, rtol=1e-15, atol=0)
        # off-diagonal entries exactly -w; the diagonal L 1 + alpha m
        off = h.toarray() - np.diag(h.diagonal())
        np.testing.assert_array_equal(off, np.subtract(0.0, w) + 0.0)
        np.testing.assert_array_equal(h.indices, np.sort(h.indices[h.indptr[0]:h.indptr[1]])
                                      if topo.n == 1 else h.indices)
        assert (h @ np.ones(topo.n) == pytest.approx(topo.alpha * topo.leader_access))


def test_sparse_never_densifies_and_scales() -> None:
    n = min(10_000, MAX_ROBOTS)
    rng = np.random.default_rng(0)
    # a chain plus random forward edges, built directly as COO with duplicates to be summed
    rows = np.r_[np.arange(1, n), rng.integers(1, n, 20_000)]
    cols = np.r_[np.arange(n - 1), np.zeros(20_000, dtype=int)]
    w = sp.coo_array((np.ones(len(rows)), (rows, cols)), shape=(n, n))
    access = np.zeros(n)
    access[0] = 1
    topo = Topology(w, access, 2.0, "big")
    assert topo._dense is None  # noqa: SLF001 - nothing dense built so far
    csr = w.tocsr()
    csr.sum_duplicates()
    assert topo.nnz == csr.nnz
    np.testing.assert_array_equal(topo.weights_csr.data, csr.data)
    edges = topo.edges
    assert len(edges) == topo.nnz and edges == sorted(edges)
    d = topo.to_dict()
    assert Topology.from_dict(d) == topo
    h = topo.pinned_laplacian_csr
    assert h.nnz == topo.nnz + n
    np.testing.assert_allclose(h @ np.ones(n), 2.0 * access, atol=1e-9)
    assert topo.with_alpha(3.0).alpha == 3.0
    assert topo.with_leader_links([1, 5]).leader_links == [1, 5]
    assert topo.is_acyclic()
    assert copy.deepcopy(topo) is topo
    assert pickle.loads(pickle.dumps(topo)) == topo
    assert topo_io.from_networkx(topo.to_networkx()) == topo
    assert topo._dense is None  # noqa: SLF001 - and still none


def test_pickle_and_copy_keep_equality() -> None:
    topo = random_dag(40, seed=5)
    back = pickle.loads(pickle.dumps(topo))
    assert back == topo and hash(back) == hash(topo) and type(back) is Topology
    assert copy.copy(topo) is topo and copy.deepcopy({"t": topo})["t"] is topo
    with pytest.raises(ValueError):
        np.asarray(topo.weights_csr.data)[0] = 1.0  # read-only


def _bad_cases() -> dict[str, tuple[np.ndarray, np.ndarray]]:
    one = np.array([1.0, 0.0, 0.0])
    w = np.zeros((3, 3))
    w[1, 0] = w[2, 1] = 1.0
    cases = {}
    for key, (i, j, v) in {"negative": (2, 0, -1.5), "nan": (1, 2, np.nan),
                           "inf": (2, 1, np.inf), "selfloop": (1, 1, 2.0),
                           "selfloop-negative": (0, 0, -1.0), "big": (2, 0, 1e13)}.items():
        bad = w.copy()
        bad[i, j] = v
        cases[key] = (bad, one)
    unreachable = w.copy()
    unreachable[2, 1] = 0.0
    cases["unreachable"] = (unreachable, one)
    cases["wrong-shape"] = (np.zeros((3, 4)), one)
    cases["no-leader"] = (w, np.zeros(3))
    cases["short-access"] = (w, np.ones(2))
    two = w.copy()
    two[0, 2], two[2, 0] = -2.0, np.nan  # the first bad entry in row-major order is named
    cases["first-of-two"] = (two, one)
    return cases


@pytest.mark.parametrize("case", list(_bad_cases()))
@pytest.mark.parametrize("fmt", ["csr_array", "coo_array", "csc_matrix"])
def test_sparse_errors_match_dense(case: str, fmt: str) -> None:
    w, access = _bad_cases()[case]
    with pytest.raises(ValueError) as dense_err:
        Topology(w, access, 1.0)
    with pytest.raises(ValueError) as sparse_err:
        Topology(_as(fmt, w), access, 1.0)
    assert str(sparse_err.value) == str(dense_err.value)


def test_sparse_duplicates_and_explicit_zeros() -> None:
    # duplicates summed (what .toarray() gives), explicit zeros dropped
    w = sp.coo_array((np.array([1.0, 2.0, 0.0, 0.0]), (np.array([1, 1, 2, 2]),
                                                       np.array([0, 0, 1, 0]))), shape=(3, 3))
    with pytest.raises(ValueError, match="robot 3 cannot be reached"):
        Topology(w, [1, 0, 0], 1.0)
    w = sp.coo_array((np.array([1.0, 2.0, 1.0, 0.0]), (np.array([1, 1, 2, 2]),
                                                       np.array([0, 0, 1, 0]))), shape=(3, 3))
    topo = Topology(w, [1, 0, 0], 1.0)
    assert topo.edges == [(1, 2, 3.0), (2, 3, 1.0)] and topo.nnz == 2
    # a negative and a positive duplicate that sum to a positive weight: what dense gives
    w = sp.coo_array((np.array([-1.0, 2.0, 1.0]), (np.array([1, 1, 2]), np.array([0, 0, 1]))),
                     shape=(3, 3))
    assert Topology(w, [1, 0, 0], 1.0) == Topology(w.toarray(), [1, 0, 0], 1.0)


def test_sparse_shape_errors() -> None:
    with pytest.raises(ValueError, match=r"weights must be square \(n, n\), got shape \(2, 3\)"):
        Topology(sp.csr_array((2, 3)), [1, 1], 1.0)
    with pytest.raises(ValueError, match="no robots"):
        Topology(sp.csr_array((0, 0)), [], 1.0)
    with pytest.raises(ValueError, match="2-D"):
        Topology(sp.coo_array(np.ones(3)), [1, 1, 1], 1.0)


def _loop_dag(n, edge_prob, leader_prob, seed, lo=0.5, hi=5.0):
    """The original O(n^2) random_dag loop, written out (the draws fixed seeds pin)."""
    rng = np.random.default_rng(seed)
    w = np.zeros((n, n))
    access = np.zeros(n)
    order = [int(v) for v in rng.permutation(n)]
    for k in range(1, n):
        parent = int(rng.integers(k))
        for p in range(k):
            if p == parent or rng.random() < edge_prob:
                w[order[k], order[p]] = float(rng.uniform(lo, hi))
    access[order[0]] = 1.0
    for k in order[1:]:
        if rng.random() < leader_prob:
            access[k] = 1.0
    return w, access, rng.random()


@pytest.mark.parametrize("n", [1, 2, 7, 40, 150])
@pytest.mark.parametrize("edge_prob", [0.0, 0.02, 0.3, 0.97, 1.0])
def test_random_dag_replays_the_loop_bit_for_bit(n: int, edge_prob: float) -> None:
    for seed in range(3):
        w, access, after = _loop_dag(n, edge_prob, 0.3, seed)
        rng = np.random.default_rng(seed)
        topo = random_dag(n, edge_prob, 0.3, seed=rng)
        assert topo.weights.tobytes() == w.tobytes()
        assert topo.leader_access.tobytes() == access.tobytes()
        assert rng.random() == after  # the generator left where the loop leaves it
