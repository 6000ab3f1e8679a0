"""Balanced truncation by the square-root method (paper, section 2).

For ``y' = Ay + Bu``, ``z = Cy`` with stable A: Gramians ``AP + PA' + BB' = 0`` and
``A'Q + QA + C'C = 0``, factors ``P = L_c L_c'``, ``Q = L_o L_o'``, the SVD
``L_o' L_c = U S Z'`` (S: Hankel singular values) and

    ``V = L_c Z_1 S_1^{-1/2}``,  ``W = L_o U_1 S_1^{-1/2}``,  ``W'V = I``.

**Note** (PAPER.md): the paper prints ``S_1^{+1/2}`` and one factor for both, which is not
biorthogonal; this is the standard method. The factors come from eigendecompositions
(:func:`reduction.solvers.psd_factor`), so Gramians that are only semidefinite (rank-deficient
to rounding, as for these one-input, one-output PDEs) are fine, where a Cholesky would fail.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import problems
import scipy.linalg
from numpy.typing import ArrayLike

from .basis import Basis, check_rank
from .solvers import check_backend, psd_factor, solve_lyapunov

__all__ = ["Gramians", "gramians", "balanced_truncation", "balanced_truncation_from_matrices", "OBSERVATIONS"]

#: What :func:`balanced_truncation` observes: the problem's output, or the cost's state part.
OBSERVATIONS = ("output", "cost")

# Hankel singular values below this fraction of the largest have no stored vectors (S^{-1/2}
# amplifies rounding by up to s_1 / s_i). Measured on the paper's linear example: all 19
# values above 1e-14 s_1 still give max |W'V - I| = 4.5e-13.
_HSV_RTOL = 1e-12


@dataclass(frozen=True, eq=False)
class Gramians:
    """Controllability and observability Gramians of a stable linear system.

    Attributes
    ----------
    controllability : ndarray, shape (n, n)
        ``P`` with ``AP + PA' + BB' = 0``.
    observability : ndarray, shape (n, n)
        ``Q`` with ``A'Q + QA + C'C = 0``.
    residuals : tuple of float
        Relative residuals ``|AP + PA' + BB'|_F / (2 |A|_F |P|_F + |BB'|_F)`` and likewise
        for Q.
    hankel_singular_values : ndarray, shape (r,)
        Singular values of ``L_o' L_c`` (decreasing), ``r`` the smaller numerical rank of the
        two Gramians; equal to ``sqrt(eig(PQ))``.
    backend : str
    """

    controllability: np.ndarray
    observability: np.ndarray
    residuals: tuple[float, float]
    hankel_singular_values: np.ndarray
    backend: str


def _stable_or_raise(A: np.ndarray, shift: float) -> None:
    mu = scipy.linalg.eigvals(A)
    worst = float(np.max(mu.real))
    if worst >= shift:
        hint = (
            f"pass shift > {worst:.4g} for alpha-shifted balanced truncation "
            f"(Gramians of A - shift I), or use the Riccati basis"
        )
        what = "A" if shift == 0 else f"A - {shift:g} I"
        raise ValueError(
            f"{what} is not stable: A has an eigenvalue with real part {worst:.4g}"
            f"{'' if shift == 0 else f' >= shift={shift:g}'}; balanced truncation needs a "
            f"stable system; {hint}"
        )


def _lyap_residual(A: np.ndarray, X: np.ndarray, F: np.ndarray) -> float:
    res = A @ X + X @ A.T + F
    scale = 2 * np.linalg.norm(A) * np.linalg.norm(X) + np.linalg.norm(F)
    return float(np.linalg.norm(res) / max(scale, 1e-300))


def _square_root(Pc: np.ndarray, Po: np.ndarray):
    Lc, _, _ = psd_factor(Pc)
    Lo, _, _ = psd_factor(Po)
    U, s, Zt = np.linalg.svd(Lo.T @ Lc, full_matrices=False)
    return Lc, Lo, U, s, Zt.T


def gramians(
    A: ArrayLike, B: ArrayLike, C: ArrayLike, *, shift: float = 0.0, backend: str = "scipy"
) -> Gramians:
    """Gramians of ``(A - shift I, B, C)`` by dense Lyapunov solves.

    Parameters
    ----------
    A : array_like, shape (n, n)
        ``A - shift I`` must be stable.
    B : array_like, shape (n, m)
    C : array_like, shape (p, n)
    shift : float
        Alpha shift (0: plain Gramians).
    backend : {'scipy', 'control', 'slycot'}
        Dense Lyapunov solver (O(n^3); 1.7 s at n = 1000 with SciPy).

    Returns
    -------
    Gramians
    """
    check_backend(backend)
    A, B, C = _system(A, B, C)
    shift = float(shift)
    if not (np.isfinite(shift) and shift >= 0):
        raise ValueError(f"shift={shift} must be finite and >= 0")
    _stable_or_raise(A, shift)
    As = A - shift * np.eye(A.shape[0])
    BB, CC = B @ B.T, C.T @ C
    Pc = solve_lyapunov(As, BB, backend=backend)
    Po = solve_lyapunov(As.T, CC, backend=backend)
    *_, s, _ = _square_root(Pc, Po)
    return Gramians(
        controllability=Pc, observability=Po,
        residuals=(_lyap_residual(As, Pc, BB), _lyap_residual(As.T, Po, CC)),
        hankel_singular_values=s, backend=backend,
    )


def _system(A: ArrayLike, B: ArrayLike, C: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A must be square (n, n), got shape {A.shape}")
    n = A.shape[0]
    B = np.asarray(B, dtype=float)
    B = B[:, None] if B.ndim == 1 else B
    if B.ndim != 2 or B.shape[0] != n:
        raise ValueError(f"B must have shape ({n}, m), got shape {B.shape}")
    C = np.asarray(C, dtype=float)
    C = C[None, :] if C.ndim == 1 else C
    if C.ndim != 2 or C.shape[1] != n:
        raise ValueError(f"C must have shape (p, {n}), got shape {C.shape}")
    if C.shape[0] == 0 or not np.any(C):
        raise ValueError(
            "C is empty or zero: balanced truncation needs an output to observe; pass an "
            "output matrix, or observation='cost' to observe the cost's state part"
        )
    if not np.any(B):
        raise ValueError("B is zero: balanced truncation needs an input")
    for name, M in (("A", A), ("B", B), ("C", C)):
        if not np.all(np.isfinite(M)):
            raise ValueError(f"{name} contains non-finite values")
    return A, B, C


def balanced_truncation_from_matrices(
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike,
    rank: int,
    *,
    shift: float = 0.0,
    backend: str = "scipy",
) -> Basis:
    """Balanced truncation basis of ``y' = Ay + Bu``, ``z = Cy`` (square-root method).

    Parameters
    ----------
    A : array_like, shape (n, n)
        Stable (or ``A - shift I`` stable); otherwise a ``ValueError`` says so.
    B : array_like, shape (n, m)
    C : array_like, shape (p, n)
    rank : int
        ``1 <= rank <= available``: vectors are kept for the Hankel singular values above
        ``1e-12`` times the largest (``S^{-1/2}`` amplifies rounding by ``s_1 / s_l``).
    shift : float
        Alpha shift: balance ``A - shift I`` (for unstable A, e.g. Allen-Cahn; the basis then
        balances a damped system). Default 0, the paper's method.
    backend : {'scipy', 'control', 'slycot'}

    Returns
    -------
    Basis
        ``method='BT'``, ``W'V = I`` (about 1e-13 on the paper's example), ``values`` the
        Hankel singular values; ``info`` has ``'gramians'`` (:class:`Gramians`),
        ``'lyapunov_residuals'``, ``'shift'``, ``'backend'``.
    """
    gram = gramians(A, B, C, shift=shift, backend=backend)
    Lc, Lo, U, s, Z = _square_root(gram.controllability, gram.observability)
    available = int(np.sum(s > _HSV_RTOL * s[0]))
    check_rank(rank, available, what=f"Hankel singular values above {_HSV_RTOL:g} s_1")
    d = 1.0 / np.sqrt(s[:available])
    V = Lc @ Z[:, :available] * d
    W = Lo @ U[:, :available] * d
    sign = np.sign(V[np.argmax(np.abs(V), axis=0), np.arange(available)])
    return Basis(
        trial=V * sign, test=W * sign, rank=rank, method="BT", values=s,
        info={
            "gramians": gram, "lyapunov_residuals": gram.residuals, "shift": float(shift),
            "backend": backend,
        },
    )


def balanced_truncation(
    problem: problems.Problem,
    rank: int,
    *,
    observation: str = "output",
    shift: float = 0.0,
    backend: str = "scipy",
) -> Basis:
    """Balanced truncation of the problem's linearization at the set point.

    Parameters
    ----------
    problem : problems.Problem
    rank : int
    observation : {'output', 'cost'}
        ``'output'`` (the paper): ``C = h_y``, an error if the problem has no output.
        ``'cost'``: ``C = Q^{1/2}`` from half the cost's state Hessian, a fallback for
        problems without output that balances what the cost sees.
    shift : float
        Alpha shift, see :func:`balanced_truncation_from_matrices`. An unstable
        linearization (Allen-Cahn's origin) raises unless ``shift`` exceeds its growth rate.
    backend : {'scipy', 'control', 'slycot'}

    Returns
    -------
    Basis
    """
    if observation not in OBSERVATIONS:
        raise ValueError(f"observation must be one of {list(OBSERVATIONS)}, got {observation!r}")
    lin = problem.linearize()
    if observation == "output":
        if lin.C.shape[0] == 0:
            raise ValueError(
                f"problem {problem.name!r} has no output (p = 0); balanced truncation needs "
                f"one: pass observation='cost' to observe Q^(1/2) y instead"
            )
        C = lin.C
    else:
        L, _, _ = psd_factor(lin.Q)
        if L.shape[1] == 0:
            raise ValueError("the cost's state Hessian is zero; observation='cost' has nothing to observe")
        C = L.T
    return balanced_truncation_from_matrices(lin.A, lin.B, C, rank, shift=shift, backend=backend)
