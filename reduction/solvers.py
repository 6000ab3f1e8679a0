"""Dense Lyapunov and Riccati solvers behind one call, with a selectable backend.

``backend='scipy'`` (default) uses :func:`scipy.linalg.solve_continuous_lyapunov` and
:func:`scipy.linalg.solve_continuous_are`; ``'control'`` uses python-control's ``lyap`` /
``care`` with their default method (slycot when installed, SciPy otherwise); ``'slycot'``
forces python-control's slycot method and fails clearly without slycot.

Dense solvers cost O(n^3) time and O(n^2) memory. Measured with SciPy on 2 cores for a 1-D
diffusion matrix with one input: Lyapunov 0.04 s (n = 250), 0.4 s (500), 1.7 s (1000);
Riccati 0.7 s (250), 6.8 s (500), 103 s (1000). So the Riccati basis stops being
interactive at n of several hundred, the Gramians at a few thousand. A low-rank solver
(ADI for Lyapunov, Newton-ADI or RADI for Riccati) would return a factor ``Z`` with
``X ~ Z Z'``; :func:`reduction.balanced_truncation` and :func:`reduction.riccati_basis` only
need such factors (:func:`psd_factor`), so it slots in as another backend here.
"""

from __future__ import annotations

import importlib.util

import numpy as np
import scipy.linalg

__all__ = ["BACKENDS", "check_backend", "solve_lyapunov", "solve_care", "psd_factor", "has_slycot"]

#: Backends accepted by every solver of this package.
BACKENDS = ("scipy", "control", "slycot")


def has_slycot() -> bool:
    """True if slycot can be imported."""
    return importlib.util.find_spec("slycot") is not None


def check_backend(backend: str) -> str:
    """Validate ``backend`` against :data:`BACKENDS` (and slycot's presence for ``'slycot'``)."""
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {list(BACKENDS)}, got {backend!r}")
    if backend == "slycot" and not has_slycot():
        raise ValueError(
            "backend='slycot' needs the slycot package, which is not installed; "
            "pip install slycot or pass backend='scipy'"
        )
    return backend


def solve_lyapunov(A: np.ndarray, Q: np.ndarray, *, backend: str = "scipy") -> np.ndarray:
    """Solve ``A X + X A' + Q = 0`` (dense); returns the symmetrized X, shape (n, n)."""
    check_backend(backend)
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
) -> np.ndarray:
    """Stabilizing solution of ``A'X + XA - (XB + S) R^{-1} (B'X + S') + Q = 0`` (dense).

    Returns the symmetrized X, shape (n, n). Raises :class:`numpy.linalg.LinAlgError` (or the
    backend's error) if the solver fails.
    """
    check_backend(backend)
    cross = S is not None and np.any(S)
    if backend == "scipy":
        X = scipy.linalg.solve_continuous_are(A, B, Q, R, s=S if cross else None)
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
