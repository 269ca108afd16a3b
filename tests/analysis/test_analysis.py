"""Tests for etc_envs.analysis (pure math; independent of etc_envs.topology)."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.integrate import quad
from scipy.linalg import expm

from etc_envs import analysis
from etc_envs.analysis import (
    Certificate,
    ExponentialThreshold,
    analyze,
    certificate,
    convergence_radius,
    euler_stability,
    gain_K,
    is_nonsingular_m_matrix,
    log_norm,
    norm_A,
    paper_bound,
    reference_speed_bound,
    settling_constant,
    spectrum,
    system_matrix,
    valid_bound,
    weighted_log_norm,
)

# --------------------------------------------------------------------------- helpers

# The paper's graphs, written out here: [from, to, w] means robot `to` listens to `from`.
SIM_EDGES = [
    [1, 2, 4.95],
    [2, 3, 2.10],
    [2, 10, 3],
    [1, 8, 2.25],
    [8, 6, 1.5],
    [8, 7, 1.5],
    [7, 4, 3.15],
    [4, 9, 4.5],
    [9, 5, 3],
]
EXP_EDGES = [[1, 2, 3], [2, 3, 3], [2, 4, 3]]


def pinned(n: int, edges, links, alpha: float) -> tuple[np.ndarray, np.ndarray]:
    """H = L + alpha*M from 1-based edges and leader links, and m."""
    L = np.zeros((n, n))
    for f, t, w in edges:
        L[t - 1, f - 1] -= w
        L[t - 1, t - 1] += w
    m = np.zeros(n)
    m[[i - 1 for i in links]] = 1.0
    return L + alpha * np.diag(m), m


def random_rooted_dag(seed: int) -> np.ndarray:
    """Random DAG (edges only from earlier to later robots), every robot reached by the leader."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 9))
    alpha = float(rng.uniform(0.1, 5.0))
    edges = []
    links = {1}  # robot 1 is a root: it hears the leader
    for i in range(2, n + 1):
        parents = [j for j in range(1, i) if rng.random() < 0.4]
        if not parents or rng.random() < 0.2:
            if rng.random() < 0.5 or not parents:
                parents = parents or [int(rng.integers(1, i))]
            if rng.random() < 0.3:
                links.add(i)
        edges += [[j, i, float(rng.uniform(0.1, 5.0))] for j in parents]
    return pinned(n, edges, sorted(links), alpha)[0]


def random_rooted_digraph(seed: int) -> np.ndarray:
    """Random digraph (cycles allowed) containing a spanning tree rooted at the leader."""
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 9))
    alpha = float(rng.uniform(0.1, 5.0))
    order = rng.permutation(n) + 1
    links = {int(order[0])}
    edges = []
    for k in range(1, n):  # tree: each robot's parent is the leader or an earlier robot
        if rng.random() < 0.25:
            links.add(int(order[k]))
        else:
            edges.append([int(order[rng.integers(0, k)]), int(order[k]), rng.uniform(0.1, 5.0)])
    for _ in range(int(rng.integers(0, 2 * n + 1))):  # extra edges, any direction
        f, t = (int(v) for v in rng.integers(1, n + 1, size=2))
        if f != t:
            edges.append([f, t, rng.uniform(0.1, 5.0)])
    return pinned(n, edges, sorted(links), alpha)[0]


def check_certificate(H: np.ndarray) -> Certificate:
    cert = certificate(H)
    assert cert.mu < 0
    assert cert.factor >= 1.0
    assert cert.weights.shape == (H.shape[0],)
    assert np.min(cert.weights) == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    for t in (0.0, 0.1, 0.5, 1.0, 3.0):
        E = expm(-H * t)
        for _ in range(3):
            x = rng.standard_normal(H.shape[0])
            lhs = np.linalg.norm(E @ x)
            assert lhs <= cert.factor * math.exp(cert.mu * t) * np.linalg.norm(x) * (1 + 1e-9)
        # also the induced norm (worst x)
        assert np.linalg.norm(E, 2) <= cert.factor * math.exp(cert.mu * t) * (1 + 1e-9)
    return cert


# --------------------------------------------------------------------------- paper numbers


def test_simulation_graph_all_access():
    H, m = pinned(10, SIM_EDGES, range(1, 11), 2.5)
    A = system_matrix(H)
    assert A.shape == (20, 20)
    assert log_norm(A) == pytest.approx(-1.0245, abs=1e-3)
    assert norm_A(H) == pytest.approx(9.851, abs=1e-3)
    assert np.linalg.norm(A, 2) == pytest.approx(norm_A(H), abs=1e-9)
    assert gain_K(H, m, 2.5) == pytest.approx(39.058, abs=1e-3)


def test_simulation_graph_partial_access():
    H, m = pinned(10, SIM_EDGES, [1, 2, 5, 9], 5.0)
    assert log_norm(system_matrix(H), "2") == pytest.approx(-0.1092, abs=1e-3)
    assert gain_K(H, m, 5.0) == pytest.approx(47.58, abs=1e-2)


def test_experiment_graph():
    H, _ = pinned(4, EXP_EDGES, [1, 3], 3.5)
    assert log_norm(system_matrix(H)) == pytest.approx(-0.7723, abs=1e-3)


def _independent_K(H, m, alpha):
    # K = sqrt(n)·‖A‖₂ + α‖M·1‖ with ‖A‖₂ = ‖kron(H, I2)‖₂ taken from the singular values
    n = len(m)
    big = np.kron(H, np.eye(2))
    return np.sqrt(n) * np.linalg.svd(big, compute_uv=False).max() + alpha * np.sqrt(np.sum(m))


def test_paper_epsilon_from_printed_mu():
    H1, m1 = pinned(10, SIM_EDGES, range(1, 11), 2.5)
    H2, m2 = pinned(10, SIM_EDGES, [1, 2, 5, 9], 5.0)
    g = ExponentialThreshold(0.01, 0.01, 1.97).sup
    assert g == pytest.approx(0.02)
    K1, K2 = _independent_K(H1, m1, 2.5), _independent_K(H2, m2, 5.0)
    assert gain_K(H1, m1, 2.5) == pytest.approx(K1, rel=1e-12)
    assert gain_K(H2, m2, 5.0) == pytest.approx(K2, rel=1e-12)
    eps1 = convergence_radius(-1.97, gain_K(H1, m1, 2.5), g, 10, 0.43)
    eps2 = convergence_radius(-0.25, gain_K(H2, m2, 5.0), g, 10, 0.43)
    # eq. convergenceRadius written out: (K·g + sqrt(n)·c_r) / |μ|
    assert eps1 == pytest.approx((K1 * 0.02 + np.sqrt(10) * 0.43) / 1.97, rel=1e-12)
    assert eps2 == pytest.approx((K2 * 0.02 + np.sqrt(10) * 0.43) / 0.25, rel=1e-12)
    # and the paper's printed values 1.1 and 9.2
    assert round(eps1, 1) == 1.1 and round(eps2, 1) == 9.2


def test_analyze_duck_typed_topology():
    H, m = pinned(10, SIM_EDGES, [1, 2, 5, 9], 5.0)
    topo = SimpleNamespace(n=10, alpha=5.0, leader_access=m, pinned_laplacian=H)
    thr = ExponentialThreshold(0.01, 0.01, 0.1092)
    rep = analyze(topo, thr, 0.43)
    assert rep.mu == pytest.approx(-0.1092, abs=1e-3)
    assert rep.K == pytest.approx(47.58, abs=1e-2)
    assert rep.epsilon == pytest.approx(convergence_radius(rep.mu, rep.K, 0.02, 10, 0.43))
    assert rep.epsilon_limit == pytest.approx(convergence_radius(rep.mu, rep.K, 0.01, 10, 0.43))
    assert rep.tau == pytest.approx(1 / 0.1092, abs=1e-1)
    assert rep.certificate.norm == "2"
    assert rep.epsilon_certified == pytest.approx(rep.epsilon)
    assert rep.mu_1 >= rep.mu - 1e-12 or rep.mu_inf >= rep.mu - 1e-12
    d = json.loads(json.dumps(rep.to_dict()))
    for key in (
        "n_followers alpha mu mu_1 mu_inf norm_A K c_r epsilon epsilon_limit "
        "epsilon_certified tau tau_certified certificate"
    ).split():
        assert key in d
    assert set(d["certificate"]) >= {"norm", "mu", "factor", "weights"}


def test_analyze_when_mu2_nonnegative_gives_nan_and_certified_radius():
    H = np.array([[1.0, 0.0], [-10.0, 10.0]])
    topo = SimpleNamespace(n=2, alpha=1.0, leader_access=np.array([1.0, 0.0]), pinned_laplacian=H)
    rep = analyze(topo, ExponentialThreshold(0.05, 0.0, 0.0), 0.1)
    assert rep.mu >= 0
    assert math.isnan(rep.epsilon) and math.isnan(rep.epsilon_limit) and math.isnan(rep.tau)
    assert math.isfinite(rep.epsilon_certified) and rep.epsilon_certified > 0
    assert math.isfinite(rep.tau_certified)
    d = rep.to_dict()
    assert d["epsilon"] is None and d["tau"] is None and d["epsilon_limit"] is None
    assert d["certificate"]["norm"] == "diagonal"
    json.dumps(d, allow_nan=False)


# --------------------------------------------------------------------------- log norms


def test_log_norms_by_hand():
    A = np.array([[-3.0, 1.0, -2.0], [0.5, -1.0, 0.0], [1.0, -4.0, -6.0]])
    # columns: -3+0.5+1 = -1.5, -1+1+4 = 4, -6+2+0 = -4
    assert log_norm(A, "1") == pytest.approx(4.0)
    assert log_norm(A, 1) == pytest.approx(4.0)
    # rows: -3+1+2 = 0, -1+0.5 = -0.5, -6+1+4 = -1
    assert log_norm(A, "inf") == pytest.approx(0.0)
    assert log_norm(A, np.inf) == pytest.approx(0.0)
    S = 0.5 * (A + A.T)
    assert log_norm(A, 2) == pytest.approx(np.max(np.linalg.eigvalsh(S)))
    B = np.array([[-1.0, 2.0], [0.0, -1.0]])
    assert log_norm(B, "2") == pytest.approx(0.0)  # sym = [[-1, 1], [1, -1]]
    assert log_norm(B, "1") == pytest.approx(1.0)
    assert log_norm(B, "inf") == pytest.approx(1.0)


@pytest.mark.parametrize("bad", ["fro", 3, 0, True, None, "Inf"])
def test_log_norm_rejects_unknown_norm(bad):
    with pytest.raises(ValueError):
        log_norm(np.eye(2), bad)


def test_log_norm_rejects_nonsquare():
    with pytest.raises(ValueError):
        log_norm(np.ones((2, 3)))


@pytest.mark.parametrize("which", [1, 2, np.inf])
def test_expm_bounded_by_log_norm(which):
    rng = np.random.default_rng(42)
    for _ in range(20):
        n = int(rng.integers(1, 7))
        A = rng.standard_normal((n, n)) * rng.uniform(0.2, 3.0)
        mu = log_norm(A, which)
        for t in (0.0, 0.05, 0.3, 1.0, 2.5):
            assert np.linalg.norm(expm(A * t), which) <= math.exp(mu * t) * (1 + 1e-9) + 1e-12


def test_weighted_log_norm():
    rng = np.random.default_rng(1)
    A = rng.standard_normal((6, 6))
    assert weighted_log_norm(A, np.ones(6)) == pytest.approx(log_norm(A, "2"))
    H = rng.uniform(0, 1, (3, 3))
    d = np.array([1.0, 2.0, 5.0])
    lifted = weighted_log_norm(system_matrix(H), d)
    assert lifted == pytest.approx(weighted_log_norm(system_matrix(H), np.kron(d, np.ones(2))))
    assert lifted == pytest.approx(weighted_log_norm(-H, d))
    # ||exp(At)||_D <= exp(mu_D t)
    s = np.sqrt(d)
    mu = weighted_log_norm(-H, d)
    for t in (0.1, 1.0, 2.0):
        Et = expm(-H * t)
        assert np.linalg.norm(s[:, None] * Et / s[None, :], 2) <= math.exp(mu * t) * (1 + 1e-9)
    with pytest.raises(ValueError):
        weighted_log_norm(A, [1.0, -1.0, 1.0])
    with pytest.raises(ValueError):
        weighted_log_norm(A, np.ones(4))


# --------------------------------------------------------------------------- certificates


def test_m_matrix_detection():
    H, _ = pinned(4, EXP_EDGES, [1, 3], 3.5)
    assert is_nonsingular_m_matrix(H)
    L, _ = pinned(4, EXP_EDGES, [], 3.5)  # no leader: singular Laplacian
    assert not is_nonsingular_m_matrix(L)
    assert not is_nonsingular_m_matrix(np.array([[1.0, 0.5], [0.0, 1.0]]))  # not a Z-matrix
    assert not is_nonsingular_m_matrix(np.ones((2, 3)))


def test_certificate_two_norm_for_paper_graph():
    H, _ = pinned(10, SIM_EDGES, range(1, 11), 2.5)
    cert = check_certificate(H)
    assert cert.norm == "2" and cert.factor == 1.0
    assert cert.mu == pytest.approx(-1.0245, abs=1e-3)
    assert np.all(cert.weights == 1.0)
    d = cert.to_dict()
    assert d["norm"] == "2" and isinstance(d["mu"], float) and d["weights"] == [1.0] * 10


def test_handmade_rooted_dag_with_nonnegative_mu2():
    # robot 1 hears the leader (alpha = 1), robot 2 listens to robot 1 with weight 10
    H, _ = pinned(2, [[1, 2, 10.0]], [1], 1.0)
    assert np.allclose(H, [[1.0, 0.0], [-10.0, 10.0]])
    assert is_nonsingular_m_matrix(H)
    assert log_norm(system_matrix(H), "2") >= 0  # the paper's 2-norm theorem says nothing
    cert = check_certificate(H)
    assert cert.norm == "diagonal"
    assert cert.factor == pytest.approx(math.sqrt(np.max(cert.weights)))


def test_random_rooted_dags_with_nonnegative_mu2_exist():
    found = [s for s in range(200) if log_norm(system_matrix(random_rooted_dag(s)), "2") >= 0]
    assert found, "expected some rooted DAGs with mu_2(A) >= 0"
    for s in found[:10]:
        assert check_certificate(random_rooted_dag(s)).norm == "diagonal"


def test_certificate_rejects_unreachable_robot():
    H, _ = pinned(3, [[1, 2, 1.0]], [1], 2.0)  # robot 3 is isolated from the leader
    with pytest.raises(ValueError, match="not a nonsingular M-matrix"):
        certificate(H)
    L, _ = pinned(4, EXP_EDGES, [], 3.5)
    with pytest.raises(ValueError, match="not a nonsingular M-matrix"):
        certificate(L)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_certificate_random_rooted_dag(seed):
    check_certificate(random_rooted_dag(seed))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_certificate_random_rooted_digraph(seed):
    check_certificate(random_rooted_digraph(seed))


# --------------------------------------------------------------------------- thresholds


def test_threshold_eval_and_properties():
    g = ExponentialThreshold(0.01, 0.01, 1.97)
    assert isinstance(g(0.0), float) and g(0.0) == pytest.approx(0.02)
    t = np.linspace(0, 5, 11)
    assert np.allclose(g(t), 0.01 + 0.01 * np.exp(-1.97 * t))
    assert g.sup == pytest.approx(0.02) and g.limit == pytest.approx(0.01)
    const = ExponentialThreshold(0.0, 0.05, 0.0)
    assert const.limit == pytest.approx(0.05) and const(3.0) == pytest.approx(0.05)


@pytest.mark.parametrize(
    "kwargs, field",
    [
        ({"c0": -0.1, "c1": 0.1, "rate": 1.0}, "c0"),
        ({"c0": 0.1, "c1": -0.1, "rate": 1.0}, "c1"),
        ({"c0": 0.1, "c1": 0.1, "rate": -1.0}, "rate"),
        ({"c0": float("nan"), "c1": 0.1, "rate": 1.0}, "c0"),
        ({"c0": 0.1, "c1": float("inf"), "rate": 1.0}, "c1"),
        ({"c0": 0.0, "c1": 0.0, "rate": 0.0}, "c0 \\+ c1"),
        ({"c0": 0.0, "c1": 0.1, "rate": 1.0}, "c0"),
    ],
)
def test_threshold_validation(kwargs, field):
    with pytest.raises(ValueError, match=field):
        ExponentialThreshold(**kwargs)


def test_reference_speed_bound():
    def vel(t):
        return np.stack([-0.36 * np.sin(0.018 * t), np.full_like(t, 0.14)], axis=-1)

    c_r = reference_speed_bound(vel, 49.0, num_samples=10_001)
    assert c_r == pytest.approx(math.hypot(0.36 * math.sin(0.018 * 49.0), 0.14), rel=1e-9)


def test_radius_and_settling_require_negative_mu():
    for bad in (0.0, 0.3):
        with pytest.raises(ValueError):
            convergence_radius(bad, 1.0, 0.1, 3, 0.2)
        with pytest.raises(ValueError):
            settling_constant(bad)
        with pytest.raises(ValueError):
            valid_bound(1.0, 1.0, bad, 1.0, ExponentialThreshold(0.1, 0.0, 0.0), 3, 0.2)
    assert settling_constant(-0.5) == pytest.approx(2.0)
    assert convergence_radius(-2.0, 3.0, 0.1, 4, 0.5, factor=2.0) == pytest.approx(
        2.0 * (0.3 + 1.0) / 2.0
    )


# --------------------------------------------------------------------------- bounds


def _conv_quad(lam, a, t):
    return quad(lambda s: math.exp(-lam * (t - s)) * math.exp(-a * s), 0.0, t)[0]


def test_valid_bound_at_rate_zero_matches_closed_form():
    thr = ExponentialThreshold(0.01, 0.01, 0.0)
    t = np.linspace(0, 20, 101)
    mu, K, n, c_r, d0 = -0.8, 12.0, 4, 0.3, 2.0
    vb = valid_bound(t, d0, mu, K, thr, n, c_r)
    pb = paper_bound(t, d0, mu, K, thr, n, c_r)
    closed = d0 * np.exp(mu * t) + (K * 0.02 + 2 * c_r) * (1 - np.exp(mu * t)) / 0.8
    assert np.allclose(vb, closed, rtol=1e-12)
    assert np.allclose(pb, closed, rtol=1e-12)
    assert np.allclose(valid_bound(t, d0, mu, K, thr, n, c_r, factor=3.0), 3.0 * closed)


@pytest.mark.parametrize(
    "lam, a, t",
    [
        (1.0, 0.3, 2.0),
        (0.5, 2.0, 4.0),
        (1.97, 1.97, 1.5),
        (0.1092, 0.1092, 30.0),
        (3.0, 1e-3, 0.7),
        (1.0, 1.0 + 1e-7, 5.0),
    ],
)
def test_convolution_matches_quadrature(lam, a, t):
    thr = ExponentialThreshold(1.0, 1.0, a)
    # with delta0 = 0, c_r = 0, K = 1: bound = c0 (1 - e^{-lam t})/lam + conv(t)
    vb = float(valid_bound(t, 0.0, -lam, 1.0, thr, 1, 0.0))
    expected = -math.expm1(-lam * t) / lam + _conv_quad(lam, a, t)
    assert vb == pytest.approx(expected, rel=1e-9)


def test_valid_bound_continuous_across_lambda_equals_rate():
    lam = 0.7
    t = np.array([0.0, 0.01, 0.5, 2.0, 10.0, 100.0, 1e4])
    ref = valid_bound(t, 1.0, -lam, 5.0, ExponentialThreshold(0.01, 0.5, lam), 3, 0.2)
    assert np.all(np.isfinite(ref))
    for a in (lam * (1 - 1e-9), lam * (1 + 1e-9)):
        near = valid_bound(t, 1.0, -lam, 5.0, ExponentialThreshold(0.01, 0.5, a), 3, 0.2)
        assert np.allclose(near, ref, rtol=1e-6, atol=0)
    # far from lam and at large t: no overflow
    big = valid_bound(1e5, 1.0, -50.0, 5.0, ExponentialThreshold(0.01, 0.5, 0.0), 3, 0.2)
    assert np.isfinite(big)


def test_valid_bound_dominates_paper_bound_for_decreasing_threshold():
    t = np.linspace(0, 30, 301)
    for lam, a in [(1.0245, 1.0245), (0.1092, 0.1092), (1.0, 3.0), (2.0, 0.5)]:
        thr = ExponentialThreshold(0.01, 0.5, a)
        vb = valid_bound(t, 1.5, -lam, 39.0, thr, 10, 0.43)
        pb = paper_bound(t, 1.5, -lam, 39.0, thr, 10, 0.43)
        assert np.all(vb >= pb - 1e-12)
        assert np.any(vb > pb + 1e-6)  # strictly larger somewhere: the paper's gap 2
        more = valid_bound(t, 1.5, -lam, 39.0, thr, 10, 0.43, overshoot=0.01, dt=0.05)
        assert np.all(more >= vb)


def test_valid_bound_holds_for_linear_system_with_worst_errors():
    """Simulate delta' = A delta + A e + ... with |e_i| = g(t - dt) + overshoot exactly."""
    H, m = pinned(4, EXP_EDGES, [1, 3], 3.5)
    cert = certificate(H)
    K = gain_K(H, m, 3.5)
    thr = ExponentialThreshold(0.01, 0.2, -cert.mu)
    A = -H  # one coordinate suffices for this check
    dt = 1e-3
    x = np.array([1.0, -0.5, 0.3, 0.8])
    d0 = float(np.linalg.norm(x))
    ok = True
    for t in np.arange(0, 4, dt):
        bound = float(valid_bound(t, d0, cert.mu, K, thr, 4, 0.0, factor=cert.factor))
        ok &= np.linalg.norm(x) <= bound + 1e-9
        e = np.full(4, thr(t) / 2.0)  # |e_i| <= g(t)
        x = x + dt * (A @ x + A @ e + 3.5 * m * thr(t) / 2.0)
    assert ok


# --------------------------------------------------------------------------- forward Euler


def _euler_brute(H: np.ndarray, dt: float) -> float:
    return float(np.max(np.abs(np.linalg.eigvals(np.eye(len(H)) - dt * H))))


def test_euler_triangular_limit_is_two_over_the_largest_diagonal():
    # weights of 1000 on a chain: H is lower triangular with diagonal 1000
    H, _ = pinned(3, [[1, 2, 1000.0], [2, 3, 1000.0]], [1], 1000.0)
    e = euler_stability(H, 0.005)
    assert e.dt_max == 2.0 / 1000.0 and not e.stable
    assert e.radius == pytest.approx(4.0, rel=1e-12)
    assert euler_stability(H, 0.0019).stable and not euler_stability(H, 0.002).stable
    assert e.to_dict() == {"dt": 0.005, "dt_max": 0.002, "radius": e.radius, "stable": False}


def test_euler_complex_eigenvalues():
    a, b = 1.0, 3.0  # eigenvalues 1 ± 3i: stable iff dt < 2a / (a^2 + b^2) = 0.2
    H = np.array([[a, -b], [b, a]])
    assert euler_stability(H, 0.1).dt_max == pytest.approx(0.2)
    for dt in (0.05, 0.19, 0.21, 0.5):
        e = euler_stability(H, dt)
        assert e.radius == pytest.approx(_euler_brute(H, dt), rel=1e-12)
        assert e.stable == (dt < 0.2)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.floats(1e-3, 2.0))
def test_euler_matches_brute_force(seed, dt):
    H = random_rooted_digraph(seed)
    e = euler_stability(H, dt)
    brute = _euler_brute(H, dt)
    assert e.radius == pytest.approx(brute, rel=1e-9, abs=1e-12)
    if abs(brute - 1.0) > 1e-9:
        assert e.stable == (brute < 1.0)
        assert e.stable == (dt < e.dt_max)
    assert np.sort_complex(spectrum(H)) == pytest.approx(
        np.sort_complex(np.linalg.eigvals(H)), abs=1e-8)


def test_euler_rejects_bad_dt_and_flags_nonpositive_spectrum():
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="dt must be positive"):
            euler_stability(np.eye(2), bad)
    L, _ = pinned(3, [[1, 2, 1.0], [2, 3, 1.0]], [], 1.0)  # no leader: eigenvalue 0
    e = euler_stability(L, 0.01)
    assert e.dt_max == 0.0 and not e.stable


def test_spectrum_of_a_dag_is_its_diagonal_exactly():
    H = random_rooted_dag(7)
    assert sorted(spectrum(H).real) == sorted(np.diag(H))
    assert np.all(spectrum(H).imag == 0.0)


# --------------------------------------------------------------------------- large graphs


def _chain(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    edges = [[k, k + 1, float(w)] for k, w in zip(range(1, n), rng.uniform(0.5, 5.0, n - 1),
                                                  strict=True)]
    return pinned(n, edges, [1], 1.0)[0]


def _sparse_digraph(n: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    edges = {(int(rng.integers(1, k)), k) for k in range(2, n + 1)}  # a tree rooted at 1
    while len(edges) < 3 * n:  # plus cycles
        f, t = (int(v) for v in rng.integers(1, n + 1, size=2))
        if f != t:
            edges.add((f, t))
    return pinned(n, [[f, t, float(rng.uniform(0.5, 5))] for f, t in sorted(edges)],
                  [1, 2], 2.0)[0]


@pytest.mark.parametrize("make", [lambda: _chain(40), lambda: _sparse_digraph(40, 1),
                                  lambda: random_rooted_digraph(3), lambda: _chain(40) * 1e3])
def test_large_graph_path_agrees_with_dense(monkeypatch, make):
    H = make()
    dense = (log_norm(-H), norm_A(H), is_nonsingular_m_matrix(H), certificate(H),
             log_norm(-H, "1"), log_norm(-H, "inf"))
    monkeypatch.setattr(analysis, "DENSE_MAX", 2)  # every matrix takes the large-graph path
    large = (log_norm(-H), norm_A(H), is_nonsingular_m_matrix(H), certificate(H),
             log_norm(-H, "1"), log_norm(-H, "inf"))
    scale = max(1.0, float(np.max(np.abs(H))))
    for a, b in zip(dense[:2] + dense[4:], large[:2] + large[4:], strict=True):
        assert b == pytest.approx(a, abs=1e-12 * scale)
    assert dense[2] == large[2]
    cd, cl = dense[3], large[3]
    assert cl.norm == cd.norm and cl.mu == pytest.approx(cd.mu, rel=1e-9, abs=1e-12 * scale)
    assert cl.factor == pytest.approx(cd.factor, rel=1e-9)
    np.testing.assert_allclose(cl.weights, cd.weights, rtol=1e-9)


def test_large_chain_analysis_matches_dense():
    # its time is measured by studies/large_graphs.py (a script, not an assertion)
    H = _chain(1200, seed=3)  # above DENSE_MAX; dense is still affordable for the check
    cert = certificate(H)
    mu2, nA = log_norm(-H), norm_A(H)
    assert mu2 == pytest.approx(float(np.linalg.eigvalsh(-(H + H.T) / 2)[-1]), abs=1e-12)
    assert nA == pytest.approx(float(np.linalg.norm(H, 2)), rel=1e-12)
    s = np.sqrt(cert.weights)
    dense_mu = float(np.linalg.eigvalsh(-(s[:, None] * H / s[None, :] + (s[:, None] * H
                                                                          / s[None, :]).T) / 2)[-1])
    assert cert.norm == "diagonal" and cert.mu == pytest.approx(dense_mu, rel=1e-9)


def test_certificate_names_a_numerical_failure_when_every_robot_is_reachable():
    H, m = pinned(3, [[1, 2, 1.0], [2, 3, 2.0]], [1], 1e-300)
    with pytest.raises(ValueError, match="reachable from the leader\\?"):
        certificate(H)  # from H alone it cannot tell
    with pytest.raises(ValueError, match="although the leader reaches every robot") as info:
        certificate(H, reachable=True)
    assert "reachable?" not in str(info.value)
    W = np.array([[0, 0, 0], [1.0, 0, 0], [0, 2.0, 0]])
    topo = SimpleNamespace(n=3, alpha=1e-300, leader_access=m, pinned_laplacian=H, weights=W)
    with pytest.raises(ValueError, match="although the leader reaches every robot"):
        analyze(topo, ExponentialThreshold(0.01, 0.01, 0.1), 0.4)


def test_reference_overflow_time_does_not_depend_on_the_horizon():
    from etc_envs.sim.references import PaperSimulationReference

    messages = set()
    for horizon in (29_800.0, 40_000.0, 1e5, 1e300):
        with pytest.raises(ValueError, match="overflows") as info:
            reference_speed_bound(PaperSimulationReference().velocity, horizon)
        messages.add(str(info.value).split("(got")[0])
    assert messages == {"the reference speed overflows (is not finite) from t = 29717.5 s on; "
                        "use a horizon shorter than that "}
