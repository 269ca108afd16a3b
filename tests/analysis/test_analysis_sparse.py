"""The analyses on sparse ``H`` (issue 18): the same numbers as the dense ones."""

from __future__ import annotations

import math

import numpy as np
import pytest

from etc_envs import analysis
from etc_envs.scenarios import make_scenario
from etc_envs.topology import random_dag, random_digraph

REL = 1e-9


def _close(a: float, b: float) -> bool:
    return math.isclose(a, b, rel_tol=REL, abs_tol=1e-12)


def _report(topology, monkeypatch, dense_max: int):
    monkeypatch.setattr(analysis, "DENSE_MAX", dense_max)
    h = analysis.pinned_matrix(topology)
    cert = analysis.certificate(h, reachable=True)
    rep = analysis.analyze(topology, analysis.ExponentialThreshold(0.01, 0.01, -cert.mu), 0.4,
                           cert=cert)
    euler = analysis.euler_stability(h, 0.01)
    return h, rep, euler


@pytest.mark.parametrize("make", [
    lambda: random_dag(200, edge_prob=0.02, leader_prob=0.05, seed=1, alpha=2.0),
    lambda: random_dag(150, edge_prob=0.3, seed=2),
    lambda: random_digraph(120, edge_prob=0.03, seed=3),  # cycles: 2-norm or diagonal
])
def test_sparse_paths_equal_dense(make, monkeypatch: pytest.MonkeyPatch) -> None:
    topo = make()
    h_dense, dense, e_dense = _report(topo, monkeypatch, 10_000)
    h_sparse, sparse, e_sparse = _report(topo, monkeypatch, 16)  # every sparse path runs
    assert isinstance(h_dense, np.ndarray) and not isinstance(h_sparse, np.ndarray)
    a, b = dense.to_dict(), sparse.to_dict()
    for key in ("mu", "mu_1", "mu_inf", "norm_A", "K", "epsilon_certified", "tau_certified"):
        assert _close(a[key], b[key]), key
    assert a["certificate"]["norm"] == b["certificate"]["norm"]
    assert _close(a["certificate"]["mu"], b["certificate"]["mu"])
    np.testing.assert_allclose(b["certificate"]["weights"], a["certificate"]["weights"],
                               rtol=REL)
    assert e_dense.stable == e_sparse.stable
    assert _close(e_dense.dt_max, e_sparse.dt_max) and _close(e_dense.radius, e_sparse.radius)
    np.testing.assert_allclose(np.sort_complex(analysis.spectrum(h_sparse)),
                               np.sort_complex(analysis.spectrum(h_dense)), rtol=REL)
    assert analysis.is_nonsingular_m_matrix(h_sparse)
    np.testing.assert_allclose(analysis.system_matrix(h_sparse).toarray(),
                               analysis.system_matrix(topo.pinned_laplacian), rtol=1e-15)


def test_large_scenario_uses_sparse_and_matches_dense_algorithms() -> None:
    sc = make_scenario("large-dag", n=1000)
    assert not isinstance(analysis.pinned_matrix(sc.topology), np.ndarray)
    sparse = sc.analysis().to_dict()
    dense_h = sc.topology.pinned_laplacian  # above DENSE_MAX the dense input goes sparse too
    cert = analysis.certificate(dense_h, reachable=True)
    assert _close(cert.mu, sparse["certificate"]["mu"])
    assert _close(analysis.log_norm(-dense_h, "2"), sparse["mu"])
    assert _close(analysis.log_norm(-dense_h, "1"), sparse["mu_1"])
    assert _close(analysis.norm_A(dense_h), sparse["norm_A"])
    e = analysis.euler_stability(dense_h, sc.dt)
    assert e == sc.euler_stability() or _close(e.radius, sc.euler_stability().radius)


def test_sparse_input_errors() -> None:
    import scipy.sparse as sp

    with pytest.raises(ValueError, match="square"):
        analysis.certificate(sp.csr_array((600, 601)))
    bad = sp.csr_array(([np.nan, 1.0], ([0, 1], [0, 1])), shape=(600, 600))
    with pytest.raises(ValueError, match="finite"):
        analysis.log_norm(bad)
    assert not analysis.is_nonsingular_m_matrix(bad)
    singular = sp.eye_array(600, format="csr") - sp.eye_array(600, k=-1, format="csr")
    singular = sp.csr_array(singular.multiply(np.r_[0.0, np.ones(599)][:, None]))
    with pytest.raises(ValueError, match="not a nonsingular M-matrix"):
        analysis.certificate(singular)
