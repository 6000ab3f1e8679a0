"""Lyapunov and Riccati solvers behind one call: dense backends and the low-rank path.

Dense (``solver='dense'``): ``backend='scipy'`` (default) uses
:func:`scipy.linalg.solve_continuous_lyapunov` and :func:`scipy.linalg.solve_continuous_are`;
``'control'`` uses python-control's ``lyap`` / ``care`` with their default method (slycot
when installed, SciPy otherwise); ``'slycot'`` forces python-control's slycot method and
fails clearly without slycot. Dense solvers cost O(n^3) time and O(n^2) memory.

Low-rank (``solver='lowrank'``): pyMOR's ADI (Lyapunov) and RADI (Riccati) iterations on a
sparse ``A`` return a factor ``Z`` with ``X ~ Z Z'`` (:mod:`reduction.lowrank`, imported
only when used). They need the right-hand side of small rank (``B`` with few columns,
``C`` or the state weight ``Q = Cq'Cq`` with few rows); their cost grows about linearly
in n. :func:`reduction.balanced_truncation` and :func:`reduction.riccati_basis` only need
the factors.

``solver='auto'`` (the default everywhere) is dense for ``n < SPARSE_MIN_N`` and low-rank
from there on, the same threshold at which :meth:`problems.Problem.linearize` turns sparse.
``benchmarks/bench_lowrank.py`` times both paths against each other and against pyMOR
called directly.
"""

from __future__ import annotations

import importlib.util
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg

from problems import SPARSE_MIN_N
from problems.container import check_choice

__all__ = [
    "BACKENDS", "SOLVERS", "SPARSE_MIN_N", "check_backend", "check_solver", "choose_solver",
    "LowRankOptions", "LowRankSolution", "NotConvergedError",
    "solve_lyapunov", "solve_care", "psd_factor", "has_slycot",
]

#: Backends accepted by every dense solver of this package.
BACKENDS = ("scipy", "control", "slycot")

#: Solver paths of :func:`reduction.lqr`, :func:`reduction.riccati_basis` and
#: :func:`reduction.balanced_truncation`.
SOLVERS = ("auto", "dense", "lowrank")


#: Solvers of the shifted systems ``(A + s E) v = f`` of the low-rank iterations (and of the
#: shift-invert closed-loop eigenvalues): :attr:`LowRankOptions.shifted`.
SHIFTED_SOLVERS = {
    "lu": "a sparse LU (SuperLU) per shift",
    "amg": "conjugate gradients preconditioned by smoothed-aggregation AMG (pyamg, to relative "
           "residual 1e-12) where the shifted matrix is symmetric and definite, a sparse LU "
           "elsewhere: for 3-D finite elements, whose LU fill grows like n^(4/3)",
}


class NotConvergedError(RuntimeError):
    """A low-rank Lyapunov or Riccati iteration stopped above its residual tolerance."""


@dataclass(frozen=True)
class LowRankOptions:
    """Settings of the low-rank Lyapunov (ADI) and Riccati (RADI) solves.

    Attributes
    ----------
    tol : float
        pyMOR's stopping tolerance: the iteration stops when its residual's 2-norm falls
        below ``tol`` times the right-hand side's (``|B B'|`` or ``|Cq'Cq|``).
    maxiter : int
        Most ADI / RADI steps (a complex shift pair counts as two).
    residual_tol : float
        The factor is accepted only if the residual computed afterwards,
        ``|R(ZZ')|_F / |right-hand side|_F``, is below this (plus the rounding level of
        evaluating ``R``, ``LowRankSolution.rounding_level``); else :class:`NotConvergedError`.
    progress : bool
        Show pyMOR's residual per step and a summary per solve on stderr.
    shifted : {'lu', 'amg'}
        The solver of the shifted systems, see :data:`SHIFTED_SOLVERS` (``'amg'`` needs
        pyamg).
    """

    tol: float = 1e-10
    maxiter: int = 500
    residual_tol: float = 1e-8
    progress: bool = False
    shifted: str = "lu"

    def __post_init__(self) -> None:
        for name in ("tol", "residual_tol"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and np.isfinite(v) and 0 < v < 1):
                raise ValueError(f"{name}={v!r} must be a float in (0, 1)")
        if isinstance(self.maxiter, bool) or not isinstance(self.maxiter, (int, np.integer)) \
                or self.maxiter < 1:
            raise ValueError(f"maxiter={self.maxiter!r} must be a positive int")
        check_choice("shifted", self.shifted, SHIFTED_SOLVERS)
        if self.shifted == "amg" and importlib.util.find_spec("pyamg") is None:
            raise ImportError("LowRankOptions(shifted='amg') needs pyamg: pip install pyamg (or pass "
                              "shifted='lu')")


@dataclass(frozen=True, eq=False)
class LowRankSolution:
    """A low-rank factor ``Z`` of a Lyapunov or Riccati solution, ``X ~ Z Z'``.

    Attributes
    ----------
    factor : ndarray, shape (n, r)
        ``Z``.
    equation : str
        ``'lyapunov'`` (``A X + X A' + F F' = 0``, or the transposed one) or ``'riccati'``
        (``A'X + XA - X B R^{-1} B'X + Cq'Cq = 0``).
    method : str
        pyMOR's solver: ``'ADI'`` or ``'RADI'``.
    residual : float
        Relative residual normalized as for the dense solutions (Lyapunov:
        ``|R|_F / (2 |A|_F |X|_F + |FF'|_F)``; Riccati:
        ``|R|_F / (2 |A'X|_F + |XBR^{-1}B'X|_F + |Cq'Cq|_F)``), computed from thin QR
        factors, no n x n matrix.
    rhs_residual : float
        ``|R|_F`` relative to the right-hand side ``|FF'|_F`` or ``|Cq'Cq|_F`` (the
        convergence test: accepted if below ``options.residual_tol + rounding_level``).
    rounding_level : float
        Estimated rounding error of ``rhs_residual`` itself (``8 eps | |A| |Z| |_F |Z|_2``
        relative to the right-hand side); about 1e-7 for stiff A with ``|A|`` near 1e9.
    seconds : float
        Wall time of the solve.
    options : LowRankOptions
    """

    factor: np.ndarray
    equation: str
    method: str
    residual: float
    rhs_residual: float
    rounding_level: float
    seconds: float
    options: LowRankOptions

    @property
    def rank(self) -> int:
        """Number of columns of the factor."""
        return self.factor.shape[1]


def check_solver(solver: str) -> str:
    """Validate ``solver`` against :data:`SOLVERS`."""
    check_choice("solver", solver, SOLVERS)
    return solver


def choose_solver(solver: str, n: int) -> str:
    """``'dense'`` or ``'lowrank'``: ``'auto'`` is dense for ``n < SPARSE_MIN_N``."""
    check_solver(solver)
    if solver == "auto":
        return "dense" if n < SPARSE_MIN_N else "lowrank"
    return solver


def has_slycot() -> bool:
    """True if slycot can be imported."""
    return importlib.util.find_spec("slycot") is not None


def check_backend(backend: str) -> str:
    """Validate ``backend`` against :data:`BACKENDS` (and slycot's presence for ``'slycot'``)."""
    check_choice("backend", backend, BACKENDS)
    if backend == "slycot" and not has_slycot():
        raise ValueError(
            "backend='slycot' needs the slycot package, which is not installed; "
            "pip install slycot or pass backend='scipy'"
        )
    return backend


def _only_scipy(backend: str, E: Any) -> None:
    if E is not None and backend != "scipy":
        raise ValueError(f"backend={backend!r} takes no mass matrix E; pass backend='scipy' for "
                         "the generalized equation")


def solve_lyapunov(A: np.ndarray, Q: np.ndarray, *, backend: str = "scipy",
                   E: np.ndarray | None = None) -> np.ndarray:
    """Solve ``A X + X A' + Q = 0`` (dense); returns the symmetrized X, shape (n, n).

    With a symmetric positive definite ``E`` (shape (n, n)): ``A X E + E X A' + Q = 0``, by
    the Cholesky factor ``E = L L'``: ``X = L^{-T} Xt L^{-1}`` with ``Xt`` the solution for
    ``(L^{-1} A L^{-T}, L^{-1} Q L^{-T})`` (scipy backend only). The same call with ``A'``
    solves ``A' X E + E X A + Q = 0``.
    """
    check_backend(backend)
    _only_scipy(backend, E)
    if E is not None:
        L = np.linalg.cholesky(np.asarray(E, dtype=float))
        solve = lambda M: scipy.linalg.solve_triangular(L, M, lower=True)  # noqa: E731
        At = solve(solve(A).T).T  # L^{-1} A L^{-T}
        Qt = solve(solve(Q).T).T
        Xt = scipy.linalg.solve_continuous_lyapunov(At, -0.5 * (Qt + Qt.T))
        X = scipy.linalg.solve_triangular(L.T, scipy.linalg.solve_triangular(L.T, Xt).T).T
        return 0.5 * (X + X.T)
    if backend == "scipy":
        X = scipy.linalg.solve_continuous_lyapunov(A, -Q)
    else:
        import control

        X = control.lyap(A, Q, method=None if backend == "control" else "slycot")
    X = np.asarray(X, dtype=float)
    return 0.5 * (X + X.T)


def solve_care(
    A: np.ndarray,
    B: np.ndarray,
    Q: np.ndarray,
    R: np.ndarray,
    S: np.ndarray | None = None,
    *,
    backend: str = "scipy",
    E: np.ndarray | None = None,
) -> np.ndarray:
    """Stabilizing solution of ``A'X + XA - (XB + S) R^{-1} (B'X + S') + Q = 0`` (dense).

    With ``E`` (shape (n, n), scipy backend only) the generalized equation
    ``A'XE + E'XA - (E'XB + S) R^{-1} (B'XE + S') + Q = 0``.

    Returns the symmetrized X, shape (n, n). Raises :class:`numpy.linalg.LinAlgError` (or the
    backend's error) if the solver fails.
    """
    check_backend(backend)
    _only_scipy(backend, E)
    cross = S is not None and np.any(S)
    if backend == "scipy":
        X = scipy.linalg.solve_continuous_are(A, B, Q, R, s=S if cross else None,
                                              **({} if E is None else {"e": E}))
    else:
        import control

        kw = {"S": S} if cross else {}
        X, _, _ = control.care(A, B, Q, R, method=None if backend == "control" else "slycot", **kw)
    X = np.asarray(X, dtype=float)
    return 0.5 * (X + X.T)


def psd_factor(X: np.ndarray, *, rtol: float = 1e-14) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Factor of a symmetric positive semidefinite matrix by its eigendecomposition.

    Unlike a Cholesky factorization it works when X is only semidefinite (or has tiny
    negative eigenvalues from rounding): eigenvalues below ``rtol * max eigenvalue`` are
    dropped.

    Parameters
    ----------
    X : ndarray, shape (n, n)
    rtol : float

    Returns
    -------
    L : ndarray, shape (n, r)
        ``X ~ L L'`` with ``r`` the numerical rank.
    eigenvalues : ndarray, shape (n,)
        All eigenvalues of X, decreasing.
    eigenvectors : ndarray, shape (n, n)
        Matching orthonormal eigenvectors (columns).
    """
    w, U = scipy.linalg.eigh(X)
    w, U = w[::-1], U[:, ::-1]
    keep = w > rtol * max(w[0], 0.0) if w[0] > 0 else np.zeros_like(w, dtype=bool)
    L = U[:, keep] * np.sqrt(w[keep])
    return L, w, U
