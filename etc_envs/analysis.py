"""Stability analysis of the event-triggered leader-follower law (pure math).

Everything here is a function of matrices and numbers; nothing holds simulation state.

Notation (paper, section III): ``H = L + alpha*M`` is the pinned Laplacian of the followers
(``L`` the in-degree Laplacian, ``M = diag(m)`` the leader access), and the closed loop of the
disagreement ``delta`` is ``delta' = A delta + forcing`` with ``A = -(H kron I_2)``.

The paper bounds ``||exp(A t)||_2 <= exp(mu_2(A) t)`` and needs ``mu_2(A) < 0``. Two gaps
(README, "Reproducing the paper") are handled here:

1. ``mu_2(A) < 0`` does not follow from "rooted DAG"; :func:`certificate` falls back to a
   diagonally weighted norm in which the log norm is negative for every nonsingular M-matrix
   ``H`` and converts back to the 2-norm with ``sqrt(cond(D))``.
2. The printed bound (eq. ``disagreementNorm``) keeps ``g(t)`` outside the convolution
   integral; :func:`paper_bound` reproduces it, :func:`valid_bound` gives the bound that holds
   for a decreasing exponential threshold checked every ``dt`` seconds.

Every certificate is about the continuous-time loop. The simulator integrates it with forward
Euler steps of ``dt``; :func:`euler_stability` says whether the always-broadcasting discrete
loop ``x+ = (I - dt H) x`` is stable at that ``dt`` (for large weights it is not).

**Cost on large graphs.** Matrices of up to :data:`DENSE_MAX` robots use dense LAPACK. Larger
ones use the structure: the extreme eigenvalues of symmetric matrices and the largest singular
value come from ARPACK (Lanczos, to machine precision, with a deterministic start vector and
a dense fallback), linear solves from a sparse LU, and the spectrum of ``H`` from its
strongly connected components (``H`` is block triangular in their order, so a DAG's
eigenvalues are its diagonal). A 4096-robot chain is analysed in well under a second; a
single strongly connected component of thousands of robots still needs a dense
eigen-decomposition of that block.

**Sparse input.** Every function taking ``H`` (or ``A``) also takes a ``scipy.sparse`` matrix.
Up to :data:`DENSE_MAX` robots it is made dense and analysed exactly as a dense one; above, it
stays sparse throughout (``splu`` solves, Lanczos or banded eigenvalues, the spectrum by
components), so nothing of size (n, n) is built: :func:`analyze` and the scenarios take a
:class:`~etc_envs.topology.Topology`'s ``pinned_laplacian_csr`` above ``DENSE_MAX``, and a
10,000-robot DAG is analysed in seconds.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
from numpy.typing import ArrayLike

from etc_envs.checks import UsageError

if TYPE_CHECKING:  # pragma: no cover - typing only, avoids a runtime dependency
    from etc_envs.topology import Topology

__all__ = [
    "NormName",
    "Certificate",
    "ExponentialThreshold",
    "StabilityReport",
    "analyze",
    "certificate",
    "convergence_radius",
    "DENSE_MAX",
    "EulerStability",
    "euler_stability",
    "spectrum",
    "gain_K",
    "is_nonsingular_m_matrix",
    "log_norm",
    "norm_A",
    "paper_bound",
    "pinned_matrix",
    "reference_speed_bound",
    "settling_constant",
    "system_matrix",
    "valid_bound",
    "weighted_log_norm",
]

NormName = Literal["1", "2", "inf"]


def _square(M: ArrayLike, name: str = "matrix") -> Any:
    """Return ``M`` as a finite square float array or raise ``ValueError``.

    A ``scipy.sparse`` ``M`` is made dense up to :data:`DENSE_MAX` rows and kept sparse (a
    canonical ``csr_matrix``) above.
    """
    import scipy.sparse as sp

    if sp.issparse(M):
        sparse: Any = M  # a scipy.sparse matrix (scipy ships no types: Any to mypy)
        shape = tuple(sparse.shape)
        if len(shape) != 2 or shape[0] != shape[1]:
            raise UsageError(f"{name} must be a square 2-D matrix, got shape {shape}")
        if shape[0] <= DENSE_MAX:
            M = sparse.toarray()
        else:
            csr = sp.csr_matrix(M, dtype=float, copy=True)
            csr.sum_duplicates()
            if not np.all(np.isfinite(csr.data)):
                raise UsageError(f"{name} must have finite entries")
            csr.eliminate_zeros()
            return csr
    arr = np.asarray(M, dtype=float)
    if arr.ndim != 2 or arr.shape[0] != arr.shape[1]:
        raise UsageError(f"{name} must be a square 2-D matrix, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise UsageError(f"{name} must have finite entries")
    return arr


def _negative_mu(mu: float) -> float:
    """Return ``|mu|`` after checking that ``mu`` is a finite negative number."""
    mu = float(mu)
    if not math.isfinite(mu) or mu >= 0.0:
        raise UsageError(
            f"mu must be a finite negative log norm (got {mu}); mu >= 0 gives no bound"
        )
    return -mu


#: Largest matrix size handled with dense LAPACK (larger ones use sparse / iterative methods).
DENSE_MAX = 512
#: Sparse storage is used above this size when at most this fraction of entries is nonzero.
_SPARSE_DENSITY = 0.25


def _operator(a: np.ndarray) -> Any:
    """``a`` as a CSR matrix when it is sparse enough to gain from it, else ``a`` itself."""
    import scipy.sparse as sp

    if sp.issparse(a):
        return sp.csr_matrix(a)
    nnz = int(np.count_nonzero(a))
    return sp.csr_matrix(a) if nnz <= _SPARSE_DENSITY * a.size else a


def _start_vector(n: int) -> np.ndarray:
    """A fixed, generic ARPACK start vector (results do not depend on a random start)."""
    return np.random.default_rng(0).uniform(0.5, 1.5, n)


#: Symmetric matrices whose bandwidth (after reverse Cuthill-McKee) is at most this use
#: LAPACK's banded eigen-solver (exact, ``O(n b^2)``-ish; a chain's matrices have ``b <= 2``).
_BAND_MAX = 32


def _banded_extreme(op: Any, largest: bool) -> float | None:
    """The extreme eigenvalue of the sparse symmetric ``op`` if its bandwidth is small."""
    import scipy.linalg as sl
    from scipy.sparse.csgraph import reverse_cuthill_mckee

    csr = op.tocsr()
    perm = reverse_cuthill_mckee(csr, symmetric_mode=True)
    band = csr[perm][:, perm].tocoo()
    width = int(np.max(np.abs(band.row - band.col))) if band.nnz else 0
    if width > _BAND_MAX:
        return None
    n = csr.shape[0]
    upper = band.row <= band.col
    ab = np.zeros((width + 1, n))  # LAPACK upper band storage: ab[w + i - j, j] = a[i, j]
    ab[width + band.row[upper] - band.col[upper], band.col[upper]] = band.data[upper]
    k = n - 1 if largest else 0
    return float(sl.eigvals_banded(ab, lower=False, select="i", select_range=(k, k))[0])


def _sym_extreme(s: Any, largest: bool = True) -> float:
    """The largest (or smallest) eigenvalue of the symmetric matrix ``s`` (dense or sparse).

    Dense ``eigvalsh`` up to :data:`DENSE_MAX`. Above: LAPACK's banded solver when the
    matrix has a small bandwidth after reordering, else ARPACK's Lanczos iteration to machine
    precision (a deterministic start vector), with the dense routine as a fallback.
    """
    import scipy.sparse as sp

    n = s.shape[0]
    if n > DENSE_MAX:
        from scipy.sparse.linalg import ArpackError, ArpackNoConvergence, eigsh

        op = _operator(s) if isinstance(s, np.ndarray) else s
        if sp.issparse(op):
            value = _banded_extreme(op, largest)
            if value is not None:
                return value
        try:
            found = eigsh(op, k=1, which="LA" if largest else "SA", tol=0.0,
                          v0=_start_vector(n), ncv=min(n - 1, 64), maxiter=50 * n,
                          return_eigenvectors=False)
            return float(found[0])
        except (ArpackNoConvergence, ArpackError):  # pragma: no cover - dense fallback
            pass
    dense = s.toarray() if sp.issparse(s) else np.asarray(s)
    w = np.linalg.eigvalsh(dense)
    return float(w[-1] if largest else w[0])


def _largest_singular_value(a: np.ndarray) -> float:
    """``||a||_2``: dense SVD up to :data:`DENSE_MAX`; above, ``sqrt(lambda_max(a^T a))``."""
    import scipy.sparse as sp

    n = a.shape[0]
    if n > DENSE_MAX:
        op = _operator(a)
        if sp.issparse(op):
            gram = (op.T @ op).tocsr()
        else:
            gram = op.T @ op
        return math.sqrt(max(_sym_extreme(gram, largest=True), 0.0))
    return float(np.linalg.norm(a, 2))


def _solve(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a^{-1} b``: dense LAPACK up to :data:`DENSE_MAX`, a sparse LU above when sparse."""
    op = _operator(a) if a.shape[0] > DENSE_MAX else a
    if isinstance(op, np.ndarray):
        return np.linalg.solve(a, b)
    from scipy.sparse.linalg import splu

    return np.asarray(splu(op.tocsc()).solve(np.asarray(b, dtype=float)), dtype=float)


def spectrum(H: ArrayLike) -> np.ndarray:
    """All eigenvalues of ``H`` (complex), from its strongly connected components.

    Ordered by a topological order of the components of its digraph (an edge ``j -> i``
    wherever ``H[i, j] != 0``), ``H`` is block triangular, so its eigenvalues are those of
    the diagonal blocks: a one-robot component contributes its diagonal entry (exactly,
    without the rounding a dense eigen-solver has on a non-normal triangular matrix), a
    larger one the eigenvalues of its block.

    Args:
        H: Square matrix (any entries; typically the pinned Laplacian ``L + alpha*M``).

    Returns:
        The ``n`` eigenvalues as a complex array (in no particular order).

    """
    import scipy.sparse as sp
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import connected_components

    h = _square(H, "H")
    if sp.issparse(h):
        coo = h.tocoo()
        keep = (coo.row != coo.col) & (coo.data != 0.0)
        off = csr_matrix((np.ones(int(keep.sum()), dtype=bool), (coo.row[keep], coo.col[keep])),
                         shape=h.shape)
        diagonal = h.diagonal()
    else:
        off = h != 0.0
        np.fill_diagonal(off, False)
        diagonal = np.diag(h)
    count, labels = connected_components(csr_matrix(off), directed=True, connection="strong")
    sizes = np.bincount(labels, minlength=count)
    single = sizes[labels] == 1
    parts = [diagonal[single].astype(complex)]
    order = np.argsort(labels, kind="stable")
    bounds = np.cumsum(sizes)
    start = 0
    for comp, stop in enumerate(bounds):
        if sizes[comp] > 1:
            idx = order[start:stop]
            block = h[idx][:, idx].toarray() if sp.issparse(h) else h[np.ix_(idx, idx)]
            parts.append(np.linalg.eigvals(block).astype(complex))
        start = stop
    return np.concatenate(parts)


@dataclass(frozen=True)
class EulerStability:
    """Forward-Euler stability of the always-broadcasting loop ``x+ = (I - dt H) x``.

    Attributes:
        dt: The step (s).
        dt_max: The largest stable step: ``min_i 2 Re(l_i) / |l_i|^2`` over the eigenvalues
            ``l_i`` of ``H`` (``0.0`` if some ``Re(l_i) <= 0``); steps ``dt >= dt_max`` are
            unstable.
        radius: ``max_i |1 - dt l_i|``, the spectral radius of ``I - dt H``.
        stable: ``radius < 1``: the discrete loop converges; otherwise it diverges (or, at
            ``radius == 1``, does not converge) even when every robot broadcasts at every step.

    """

    dt: float
    dt_max: float
    radius: float
    stable: bool

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with keys ``dt``, ``dt_max``, ``radius``, ``stable``."""
        return {"dt": float(self.dt), "dt_max": float(self.dt_max),
                "radius": float(self.radius), "stable": bool(self.stable)}


def euler_stability(H: ArrayLike, dt: float) -> EulerStability:
    """Whether forward Euler with step ``dt`` keeps the loop ``x' = -H x`` stable.

    The simulator updates ``x+ = x + dt u`` with ``u = -H x`` (plus the leader's forcing)
    when every robot broadcasts at every step, i.e. ``x+ = (I - dt H) x``: stable iff every
    eigenvalue ``l`` of ``H`` has ``|1 - dt l| < 1`` (``H`` may have complex eigenvalues on a
    general digraph). For ``Re(l) > 0`` that is ``dt < 2 Re(l) / |l|^2``; for a real
    spectrum, ``dt * lambda_max < 2``. The stability certificate is a statement about the
    continuous-time loop; beyond ``dt_max`` it says nothing about what is simulated.

    Args:
        H: Pinned Laplacian ``L + alpha*M`` (square).
        dt: Step in seconds, positive and finite.

    Returns:
        The :class:`EulerStability`.

    Raises:
        ValueError: If ``dt`` is not positive and finite, or ``H`` is not square and finite.

    """
    dt = float(dt)
    if not (math.isfinite(dt) and dt > 0.0):
        raise UsageError(f"dt must be positive and finite, got {dt}")
    lam = spectrum(H)
    re = lam.real
    mod2 = re * re + lam.imag * lam.imag
    if lam.size == 0 or np.any(re <= 0.0):
        dt_max = 0.0
    else:
        dt_max = float(np.min(2.0 * re / mod2))
    radius = float(np.max(np.abs(1.0 - dt * lam))) if lam.size else 0.0
    return EulerStability(dt=dt, dt_max=dt_max, radius=radius, stable=bool(radius < 1.0))


def system_matrix(H: ArrayLike, dim: int = 2) -> np.ndarray:
    """Closed-loop matrix ``A = -(H kron I_dim)``.

    Args:
        H: Pinned Laplacian ``L + alpha*M``, shape ``(n, n)``.
        dim: Dimension of each robot's state (2 for planar robots).

    Returns:
        The ``(n*dim, n*dim)`` matrix ``A``.

    """
    if int(dim) != dim or dim < 1:
        raise UsageError(f"dim must be a positive integer, got {dim}")
    h = _square(H, "H")
    if not isinstance(h, np.ndarray):
        import scipy.sparse as sp

        return -sp.kron(h, sp.eye(int(dim)), format="csr")
    return -np.kron(h, np.eye(int(dim)))


def _norm_kind(norm: NormName | int | float) -> str:
    """Normalise a norm specifier to ``"1"``, ``"2"`` or ``"inf"``."""
    if isinstance(norm, str):
        if norm in ("1", "2", "inf"):
            return norm
    elif not isinstance(norm, bool) and isinstance(norm, (int, float, np.integer, np.floating)):
        if norm == 1:
            return "1"
        if norm == 2:
            return "2"
        if norm == np.inf:
            return "inf"
    raise UsageError(f"norm must be one of '1', '2', 'inf', 1, 2, np.inf; got {norm!r}")


def log_norm(A: ArrayLike, norm: NormName | int | float = "2") -> float:
    """Logarithmic norm (matrix measure) ``mu(A)`` induced by a vector norm.

    ``mu_1(A) = max_j (a_jj + sum_{i != j} |a_ij|)`` (columns),
    ``mu_2(A) = lambda_max((A + A^T)/2)``,
    ``mu_inf(A) = max_i (a_ii + sum_{j != i} |a_ij|)`` (rows).
    In each norm ``||exp(A t)|| <= exp(mu(A) t)`` for ``t >= 0``.

    Args:
        A: Square matrix.
        norm: ``"1"``, ``"2"``, ``"inf"`` or the numbers ``1``, ``2``, ``np.inf``.

    Returns:
        The log norm as a float.

    Raises:
        ValueError: On an unknown norm or a non-square matrix.

    """
    kind = _norm_kind(norm)
    a = _square(A, "A")
    if kind == "2":
        if a.shape[0] > DENSE_MAX:
            op = _operator(a)
            if not isinstance(op, np.ndarray):  # sparse: the symmetric part stays sparse
                return _sym_extreme(((op + op.T) * 0.5).tocsr(), largest=True)
        return _sym_extreme(0.5 * (a + a.T), largest=True)
    if not isinstance(a, np.ndarray):  # sparse (above DENSE_MAX): sums over the nonzeros
        coo = a.tocoo()
        keep = coo.row != coo.col
        size = a.shape[0]
        axis_of = coo.col if kind == "1" else coo.row
        sums = np.bincount(axis_of[keep], weights=np.abs(coo.data[keep]), minlength=size)
        return float(np.max(a.diagonal() + sums))
    diag = np.diag(a)
    off = np.abs(a) - np.diag(np.abs(diag))
    if kind == "1":
        return float(np.max(diag + off.sum(axis=0)))
    return float(np.max(diag + off.sum(axis=1)))


def _lift_weights(d: ArrayLike, size: int) -> np.ndarray:
    """Return positive weights of length ``size``, lifting per-robot weights if needed."""
    w = np.asarray(d, dtype=float).ravel()
    if w.size == 0 or not np.all(np.isfinite(w)) or np.any(w <= 0):
        raise UsageError("weights d must be finite and strictly positive")
    if w.size == size:
        return w
    if size % w.size == 0:
        return np.kron(w, np.ones(size // w.size))
    raise UsageError(f"weights of length {w.size} do not fit a matrix of size {size}")


def weighted_log_norm(A: ArrayLike, d: ArrayLike) -> float:
    """Log norm of ``A`` for the weighted norm ``||x||_D = sqrt(x^T D x)``, ``D = diag(d)``.

    Equal to ``lambda_max(sym(D^{1/2} A D^{-1/2}))``.

    Args:
        A: Square matrix of size ``N``.
        d: Positive weights of length ``N``, or of length ``N/dim`` (per robot), in which case
            they are lifted with ``kron(d, ones(dim))``.

    Returns:
        The weighted log norm.

    """
    a = _square(A, "A")
    w = _lift_weights(d, a.shape[0])
    s = np.sqrt(w)
    if a.shape[0] > DENSE_MAX:
        import scipy.sparse as sp

        op = _operator(a)
        if sp.issparse(op):  # scale the nonzeros only, keep it sparse
            coo = op.tocoo()
            scaled = sp.csr_matrix((coo.data * s[coo.row] / s[coo.col], (coo.row, coo.col)),
                                   shape=a.shape)
            return _sym_extreme(((scaled + scaled.T) * 0.5).tocsr(), largest=True)
    return log_norm(s[:, None] * a / s[None, :], "2")


def is_nonsingular_m_matrix(H: ArrayLike, tol: float = 1e-12) -> bool:
    """Whether ``H`` is a nonsingular M-matrix.

    That is, a Z-matrix (off-diagonal entries ``<= 0``) whose eigenvalues all have positive
    real part. ``L + alpha*M`` is one exactly when the leader reaches every robot.

    Args:
        H: Square matrix.
        tol: Relative tolerance (scaled by ``max(1, max|H|)``).

    Returns:
        ``True`` if ``H`` is a nonsingular M-matrix, ``False`` otherwise (including non-square
        or non-finite input).

    """
    import scipy.sparse as sp

    sparse: Any = H if sp.issparse(H) else None  # scipy ships no types: Any to mypy
    if (sparse is not None and sparse.ndim == 2 and sparse.shape[0] == sparse.shape[1]
            and sparse.shape[0] > DENSE_MAX):
        try:
            hs = _square(H, "H")
        except ValueError:
            return False
        vals = hs.data
        scale = max(1.0, float(np.max(vals, initial=0.0)), float(-np.min(vals, initial=0.0)))
        coo = hs.tocoo()
        if np.any((coo.row != coo.col) & (coo.data > tol * scale)):
            return False
        return bool(np.min(spectrum(hs).real) > tol * scale)
    h = sparse.toarray() if sparse is not None else np.asarray(H, dtype=float)
    if h.ndim != 2 or h.shape[0] != h.shape[1] or h.size == 0 or not np.all(np.isfinite(h)):
        return False
    scale = max(1.0, float(np.max(h)), float(-np.min(h)))  # max(1, max|H|), no temporaries
    positive = h > tol * scale
    np.fill_diagonal(positive, False)
    if positive.any():  # a positive off-diagonal entry: not a Z-matrix
        return False
    eigenvalues = spectrum(h) if h.shape[0] > DENSE_MAX else np.linalg.eigvals(h)
    return bool(np.min(eigenvalues.real) > tol * scale)


@dataclass(frozen=True)
class Certificate:
    """A norm in which ``mu(A) < 0``, hence ``||exp(A t)||_2 <= factor * exp(mu t)``.

    Attributes:
        norm: ``"2"`` when ``mu_2(A) < 0``, else ``"diagonal"`` (``||x||_D``, ``D = diag(d)``).
        mu: The (negative) log norm of ``A`` in that norm.
        factor: Conversion to the 2-norm: ``1.0`` for ``"2"``, ``sqrt(max d / min d)`` else.
        weights: The per-robot diagonal ``d`` (ones for ``"2"``), length ``n``, ``min d = 1``.

    """

    norm: str
    mu: float
    factor: float
    weights: np.ndarray = field(compare=False)

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict with keys ``norm``, ``mu``, ``factor``, ``weights``."""
        return {
            "norm": str(self.norm),
            "mu": float(self.mu),
            "factor": float(self.factor),
            "weights": [float(v) for v in np.asarray(self.weights).ravel()],
        }


def certificate(H: ArrayLike, *, reachable: bool | None = None) -> Certificate:
    """Certify exponential stability of ``A = -(H kron I)`` in the 2-norm or a diagonal norm.

    If ``mu_2(-H) < 0`` the 2-norm is used. Otherwise, for a nonsingular M-matrix ``H``, solve
    ``H x = 1`` and ``H^T y = 1`` (both positive) and take ``d = y / x`` scaled to
    ``min d = 1``: then ``D H + H^T D`` is a symmetric nonsingular M-matrix (it maps ``x`` to
    ``y/x + 1 > 0``), so positive definite, and ``mu_D(-H) < 0`` (gap 1 above). The
    log norm of ``-(H kron I)`` with lifted weights equals that of ``-H``.

    Args:
        H: Pinned Laplacian ``L + alpha*M``.
        reachable: ``True`` when the caller knows that the leader reaches every robot (a
            :class:`~etc_envs.topology.Topology` guarantees it): a failure is then reported
            as numerical (``alpha`` or some weights negligible next to the others), not as a
            question about reachability.

    Returns:
        The certificate.

    Raises:
        ValueError: If ``mu_2(-H) >= 0`` and ``H`` is not a nonsingular M-matrix (e.g. a robot
            the leader cannot reach, or to working precision).

    """
    h = _square(H, "H")
    n = h.shape[0]
    mu2 = log_norm(-h, "2")
    if mu2 < 0.0:
        return Certificate("2", mu2, 1.0, _readonly(np.ones(n)))
    if not is_nonsingular_m_matrix(h):
        if reachable:
            raise UsageError(
                "H = L + alpha*M is not a nonsingular M-matrix to working precision although "
                "the leader reaches every robot: alpha or some edge weights are negligible next "
                "to the others (relative size below about 1e-12); no stability certificate "
                "exists at this precision"
            )
        raise UsageError(
            "H is not a nonsingular M-matrix (is every robot reachable from the leader?); "
            "no stability certificate exists"
        )
    ones = np.ones(n)
    x = _solve(h, ones)
    y = _solve(h.T, ones)
    if np.any(x <= 0) or np.any(y <= 0):  # pragma: no cover - numerically ill-conditioned H
        raise UsageError("H is not a nonsingular M-matrix to working precision")
    d = y / x
    d = d / np.min(d)
    mu = weighted_log_norm(-h, d)
    if not mu < 0.0:  # pragma: no cover - guaranteed by the theory up to rounding
        raise UsageError(f"diagonal certificate failed numerically (mu = {mu})")
    factor = math.sqrt(float(np.max(d) / np.min(d)))
    return Certificate("diagonal", mu, factor, _readonly(d))


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def norm_A(H: ArrayLike) -> float:
    """Spectral norm ``||A||_2 = ||H||_2`` (the Kronecker factor ``I`` does not change it)."""
    return _largest_singular_value(_square(H, "H"))


def gain_K(H: ArrayLike, leader_access: ArrayLike, alpha: float) -> float:
    """Gain ``K = sqrt(n) ||A||_2 + alpha ||M 1||_2`` multiplying ``g`` in the bound.

    Args:
        H: Pinned Laplacian, shape ``(n, n)``.
        leader_access: 0/1 vector ``m`` of length ``n``.
        alpha: Leader gain.

    Returns:
        ``K``; ``||M 1||_2`` is ``sqrt(#robots hearing the leader)``.

    """
    h = _square(H, "H")
    n = h.shape[0]
    m = np.asarray(leader_access, dtype=float).ravel()
    if m.size != n:
        raise UsageError(f"leader_access must have length {n}, got {m.size}")
    return _gain(n, norm_A(h), m, alpha)


def _gain(n: int, norm: float, m: np.ndarray, alpha: float) -> float:
    """``K = sqrt(n) ||A||_2 + alpha ||M 1||_2`` from ``||A||_2`` (see :func:`gain_K`)."""
    return float(math.sqrt(n) * norm + float(alpha) * np.linalg.norm(m))


@dataclass(frozen=True)
class ExponentialThreshold:
    """Trigger threshold ``g(t) = c0 + c1 * exp(-rate * t)`` (the paper uses rate = -mu(A)).

    Attributes:
        c0: Asymptotic level, ``>= 0``.
        c1: Transient amplitude, ``>= 0``.
        rate: Decay rate, ``>= 0``.

    ``g`` must be bounded below by a positive number: ``c0 + c1 > 0`` and ``c0 > 0`` unless
    ``rate == 0`` (or ``c1 == 0``).

    """

    c0: float
    c1: float
    rate: float

    def __post_init__(self) -> None:
        for name in ("c0", "c1", "rate"):
            value = getattr(self, name)
            try:
                value = float(value)
            except (TypeError, ValueError):
                raise UsageError(f"{name} must be a real number, got {value!r}") from None
            if not math.isfinite(value):
                raise UsageError(f"{name} must be finite, got {value}")
            if value < 0.0:
                raise UsageError(f"{name} must be >= 0, got {value}")
            object.__setattr__(self, name, value)
        if self.c0 + self.c1 <= 0.0:
            raise UsageError("c0 + c1 must be > 0 (the threshold g must be positive)")
        if not math.isfinite(self.c0 + self.c1):
            raise UsageError(f"c0 + c1 must be finite, got {self.c0} + {self.c1}")
        if self.c0 <= 0.0 and self.rate > 0.0:
            raise UsageError(
                "c0 must be > 0 when rate > 0 (g must stay bounded below by a positive number)"
            )

    def __call__(self, t: ArrayLike) -> np.ndarray | float:
        """Evaluate ``g`` (vectorised; a scalar in gives a float out)."""
        tt = np.asarray(t, dtype=float)
        with np.errstate(over="ignore"):  # rate·t beyond the float range: exp(-inf) = 0
            g = self.c0 + self.c1 * np.exp(-self.rate * tt)
        if g.ndim == 0:
            return float(g)
        return g

    @property
    def sup(self) -> float:
        """``sup_{t >= 0} g(t) = c0 + c1``."""
        return self.c0 + self.c1

    @property
    def limit(self) -> float:
        """``lim_{t -> inf} g(t)``: ``c0`` if ``rate > 0``, else ``c0 + c1``."""
        return self.c0 if self.rate > 0.0 else self.c0 + self.c1


def reference_speed_bound(
    velocity: Callable[[np.ndarray], np.ndarray],
    horizon: float,
    num_samples: int = 200_001,
) -> float:
    """Estimate ``c_r = sup_{[0, horizon]} ||x_L'(t)||`` on a dense grid.

    Args:
        velocity: Analytic derivative of the reference, mapping times ``(T,)`` to ``(T, p)``.
        horizon: End of the time interval, ``>= 0``.
        num_samples: Number of grid points (``>= 2``).

    Returns:
        The maximum speed over the grid.

    """
    horizon = float(horizon)
    if not math.isfinite(horizon) or horizon < 0.0:
        raise UsageError(f"horizon must be finite and >= 0, got {horizon}")
    if int(num_samples) < 2:
        raise UsageError(f"num_samples must be >= 2, got {num_samples}")
    t = np.linspace(0.0, horizon, int(num_samples))
    with np.errstate(over="ignore", invalid="ignore"):
        v = np.asarray(velocity(t), dtype=float)
        if v.ndim == 1:
            v = v[:, None]
        if v.shape[0] != t.size:
            raise UsageError(
                f"velocity(t) must have shape (T, p) with T = {t.size}, got {v.shape}")
        speed = np.linalg.norm(v, axis=-1)
    if not np.isfinite(speed).all():
        first = _first_overflow(velocity, horizon, int(num_samples))
        raise UsageError(f"the reference speed overflows (is not finite) from t = {first:.6g} s "
                         f"on; use a horizon shorter than that (got {horizon:g} s)")
    return float(np.max(speed))


def _speed_finite(velocity: Callable[[np.ndarray], np.ndarray], t: np.ndarray) -> np.ndarray:
    """Whether ``||velocity(t)||`` is finite at each of the times ``t``."""
    with np.errstate(over="ignore", invalid="ignore"):
        v = np.asarray(velocity(t), dtype=float).reshape(t.size, -1)
        return np.isfinite(np.linalg.norm(v, axis=-1))


def _first_overflow(velocity: Callable[[np.ndarray], np.ndarray], horizon: float,
                    num_samples: int) -> float:
    """The time from which ``||velocity||`` stops being finite, whatever the horizon asked.

    Grids of ``num_samples`` points on ``[0, 1], [0, 2], [0, 4], ...`` (up to ``horizon``)
    find the first interval with a non-finite speed, and bisection (to 0.01 s) refines it;
    so the time reported depends on the reference only, not on the horizon's own grid.
    """
    end = 1.0
    while True:
        end = min(end, horizon)
        t = np.linspace(0.0, end, num_samples)
        finite = _speed_finite(velocity, t)
        if not finite.all() or end >= horizon:
            break
        end *= 2.0
    k = int(np.argmax(~finite))
    lo, hi = (float(t[k - 1]), float(t[k])) if k else (0.0, 0.0)
    while hi - lo > 0.01:
        mid = 0.5 * (lo + hi)
        if _speed_finite(velocity, np.array([mid]))[0]:
            lo = mid
        else:
            hi = mid
    return hi


def convergence_radius(
    mu: float, K: float, g: float, n: int, c_r: float, factor: float = 1.0
) -> float:
    """Convergence radius ``eps = factor * (K g + sqrt(n) c_r) / |mu|`` (eq. convergenceRadius).

    Raises:
        ValueError: If ``mu >= 0``.

    """
    lam = _negative_mu(mu)
    return float(factor) * (float(K) * float(g) + math.sqrt(n) * float(c_r)) / lam


def settling_constant(mu: float) -> float:
    """Settling time constant ``tau = 1 / |mu|`` (Remark 1).

    Raises:
        ValueError: If ``mu >= 0``.

    """
    return 1.0 / _negative_mu(mu)


def paper_bound(
    t: ArrayLike,
    delta0: float,
    mu: float,
    K: float,
    threshold: Callable[[np.ndarray], Any],
    n: int,
    c_r: float,
) -> np.ndarray:
    """Evaluate the printed bound eq. (disagreementNorm), with ``g(t)`` outside the integral.

    ``||delta0|| e^{-|mu| t} + (K g(t) + sqrt(n) c_r) (1 - e^{-|mu| t}) / |mu|``.
    For a decreasing ``g`` this is *not* a valid bound in general (gap 2 above); see
    :func:`valid_bound`.

    Args:
        t: Times (array or scalar).
        delta0: ``||delta(0)||``.
        mu: Log norm (negative).
        K: Gain from :func:`gain_K`.
        threshold: ``g``, vectorised over ``t``.
        n: Number of followers.
        c_r: Reference speed bound.

    Returns:
        The bound at ``t`` (array of ``t``'s shape).

    """
    lam = _negative_mu(mu)
    tt = np.asarray(t, dtype=float)
    g = np.asarray(threshold(tt), dtype=float)
    decay = np.exp(-lam * tt)
    return float(delta0) * decay + (float(K) * g + math.sqrt(n) * float(c_r)) * (
        -np.expm1(-lam * tt) / lam
    )


def _exp_conv(lam: float, a: float, t: np.ndarray) -> np.ndarray:
    """``int_0^t e^{-lam (t-s)} e^{-a s} ds``, stable for ``lam ~ a`` and large ``t``.

    With ``m = min(lam, a)`` and ``x = |lam - a| t`` this is ``t e^{-m t} (1 - e^{-x}) / x``,
    and ``(1 - e^{-x}) / x -> 1`` as ``x -> 0`` (the paper's choice ``a = lam`` gives
    ``t e^{-lam t}``).
    """
    m = min(lam, a)
    x = abs(lam - a) * t
    safe = np.where(x > 0.0, x, 1.0)
    phi = np.where(x > 0.0, -np.expm1(-safe) / safe, 1.0)
    return t * np.exp(-m * t) * phi


def valid_bound(
    t: ArrayLike,
    delta0: float,
    mu: float,
    K: float,
    threshold: ExponentialThreshold,
    n: int,
    c_r: float,
    *,
    factor: float = 1.0,
    overshoot: float = 0.0,
    dt: float = 0.0,
) -> np.ndarray:
    """Bound ``||delta(t)||_2`` validly for the simulated (sampled) trigger.

    The trigger is checked every ``dt``, so ``||e_i(t)|| <= g(t_k) + overshoot`` with
    ``t_k >= t - dt``; for ``g = c0 + c1 e^{-a t}``, ``g(t - dt) <= c0 + c1 e^{a dt} e^{-a t}``.
    With ``c0' = c0 + overshoot``, ``c1' = c1 e^{a dt}``, ``lam = |mu|`` the convolution is
    solved exactly (gap 2 above)::

        factor * ( ||delta0|| e^{mu t} + (K c0' + sqrt(n) c_r)(1 - e^{mu t}) / lam
                   + K c1' (e^{-a t} - e^{-lam t}) / (lam - a) )

    where the last fraction is ``t e^{-lam t}`` at ``a = lam``.

    Args:
        t: Times (array or scalar, ``>= 0``).
        delta0: ``||delta(0)||_2``.
        mu: Certificate log norm (2-norm or diagonal), negative.
        K: Gain from :func:`gain_K`.
        threshold: The exponential threshold.
        n: Number of followers.
        c_r: Reference speed bound.
        factor: Certificate factor converting the weighted norm to the 2-norm.
        overshoot: Maximal overshoot of ``||e_i||`` past ``g`` between checks (``v_max dt``).
        dt: Trigger check period.

    Returns:
        The bound at ``t``.

    Raises:
        ValueError: If ``mu >= 0`` or ``overshoot``/``dt``/``factor`` are invalid.

    """
    lam = _negative_mu(mu)
    if not (math.isfinite(overshoot) and overshoot >= 0.0):
        raise UsageError(f"overshoot must be finite and >= 0, got {overshoot}")
    if not (math.isfinite(dt) and dt >= 0.0):
        raise UsageError(f"dt must be finite and >= 0, got {dt}")
    if not (math.isfinite(factor) and factor > 0.0):
        raise UsageError(f"factor must be finite and > 0, got {factor}")
    tt = np.asarray(t, dtype=float)
    a = threshold.rate
    c0 = threshold.c0 + float(overshoot)
    c1 = threshold.c1 * math.exp(a * float(dt))
    k = float(K)
    decay = np.exp(-lam * tt)
    value = (
        float(delta0) * decay
        + (k * c0 + math.sqrt(n) * float(c_r)) * (-np.expm1(-lam * tt) / lam)
        + k * c1 * _exp_conv(lam, a, tt)
    )
    return float(factor) * value


@dataclass(frozen=True)
class StabilityReport:
    """Everything :func:`analyze` computes for one topology, threshold and reference.

    Attributes:
        n_followers: Number of follower robots ``n``.
        alpha: Leader gain.
        mu: ``mu_2(A)`` (the paper's log norm; may be ``>= 0``).
        mu_1: ``mu_1(A)``.
        mu_inf: ``mu_inf(A)``.
        norm_A: ``||A||_2``.
        K: ``sqrt(n) ||A||_2 + alpha ||M 1||``.
        c_r: Reference speed bound.
        epsilon: Paper's radius with ``sup g`` and ``mu_2`` (NaN if ``mu_2 >= 0``).
        epsilon_limit: Radius with ``lim g`` and ``mu_2`` (NaN if ``mu_2 >= 0``).
        epsilon_certified: Radius from the certificate (its ``mu`` and ``factor``), ``sup g``.
        tau: ``1 / |mu_2|`` (NaN if ``mu_2 >= 0``).
        tau_certified: ``1 / |certificate.mu|``.
        certificate: The stability certificate.

    """

    n_followers: int
    alpha: float
    mu: float
    mu_1: float
    mu_inf: float
    norm_A: float
    K: float
    c_r: float
    epsilon: float
    epsilon_limit: float
    epsilon_certified: float
    tau: float
    tau_certified: float
    certificate: Certificate

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (plain Python numbers; NaN becomes ``None``)."""

        def clean(v: float) -> float | None:
            v = float(v)
            return v if math.isfinite(v) else None

        return {
            "n_followers": int(self.n_followers),
            "alpha": clean(self.alpha),
            "mu": clean(self.mu),
            "mu_1": clean(self.mu_1),
            "mu_inf": clean(self.mu_inf),
            "norm_A": clean(self.norm_A),
            "K": clean(self.K),
            "c_r": clean(self.c_r),
            "epsilon": clean(self.epsilon),
            "epsilon_limit": clean(self.epsilon_limit),
            "epsilon_certified": clean(self.epsilon_certified),
            "tau": clean(self.tau),
            "tau_certified": clean(self.tau_certified),
            "certificate": self.certificate.to_dict(),
        }


def analyze(
    topology: Topology | Any,
    threshold: ExponentialThreshold,
    c_r: float,
    *,
    cert: Certificate | None = None,
) -> StabilityReport:
    """Compute log norms, gains, radii and settling constants for a topology.

    The log norms of ``A = -(H kron I_2)`` are those of ``-H`` (the Kronecker factor changes
    none of the 1-, 2- or inf-norm measures), so ``A`` itself is never built.

    Args:
        topology: Any object with ``.n``, ``.alpha``, ``.leader_access`` (``(n,)`` 0/1) and
            ``.pinned_laplacian`` (``(n, n)`` ``H = L + alpha*M``; a zero-argument method is
            also accepted).
        threshold: Trigger threshold ``g``.
        c_r: Reference speed bound.
        cert: The certificate of ``H`` when the caller already has it (else computed).

    Returns:
        The stability report.

    Raises:
        ValueError: If no certificate exists (a robot the leader cannot reach).

    """
    n = int(topology.n)
    H = pinned_matrix(topology)
    if callable(H):
        H = H()
    h = _square(H, "pinned_laplacian")
    if h.shape[0] != n:
        raise UsageError(f"pinned_laplacian has shape {h.shape}, expected ({n}, {n})")
    alpha = float(topology.alpha)
    m = np.asarray(topology.leader_access, dtype=float).ravel()
    if m.size != n:
        raise UsageError(f"leader_access must have length {n}, got {m.size}")
    neg_h = -h  # the log norms of A = -(H kron I_2) are those of -H
    mu2 = cert.mu if cert is not None and cert.norm == "2" else log_norm(neg_h, "2")
    nA = norm_A(h)
    K = _gain(n, nA, m, alpha)
    if cert is None:
        cert = certificate(h, reachable=_all_reachable(topology))
    c_r = float(c_r)
    nan = float("nan")
    if mu2 < 0.0:
        eps = convergence_radius(mu2, K, threshold.sup, n, c_r)
        eps_lim = convergence_radius(mu2, K, threshold.limit, n, c_r)
        tau = settling_constant(mu2)
    else:
        eps = eps_lim = tau = nan
    return StabilityReport(
        n_followers=n,
        alpha=alpha,
        mu=mu2,
        mu_1=log_norm(neg_h, "1"),
        mu_inf=log_norm(neg_h, "inf"),
        norm_A=nA,
        K=K,
        c_r=c_r,
        epsilon=eps,
        epsilon_limit=eps_lim,
        tau=tau,
        epsilon_certified=convergence_radius(cert.mu, K, threshold.sup, n, c_r, cert.factor),
        tau_certified=settling_constant(cert.mu),
        certificate=cert,
    )


def pinned_matrix(topology: Any) -> Any:
    """The ``H = L + alpha*M`` of ``topology`` to analyse, sparse for large teams.

    Its ``pinned_laplacian_csr`` (a :class:`~etc_envs.topology.Topology` has one) above
    :data:`DENSE_MAX` robots, else the dense ``pinned_laplacian`` (as always), so small
    graphs give bit-for-bit the results they gave before.

    Args:
        topology: A Topology, or any object with ``.n`` and ``.pinned_laplacian``.

    Returns:
        A ``scipy.sparse`` matrix or a dense array (or the ``pinned_laplacian`` method).

    """
    sparse = getattr(topology, "pinned_laplacian_csr", None)
    if sparse is not None and int(topology.n) > DENSE_MAX:
        return sparse
    return topology.pinned_laplacian


def _all_reachable(topology: Any) -> bool | None:
    """Whether the leader reaches every robot of ``topology`` (``None`` if it cannot say)."""
    weights = getattr(topology, "weights_csr", None)
    if weights is None:
        weights = getattr(topology, "weights", None)
    access = getattr(topology, "leader_access", None)
    if weights is None or access is None:
        return None
    # here: the topology package loads networkx, which the analysis's numbers do not need
    from etc_envs.topology import reachable_from_leader

    try:
        return bool(np.all(reachable_from_leader(weights, access)))
    except (TypeError, ValueError):  # pragma: no cover - a malformed duck-typed topology
        return None
