"""Balanced truncation by the square-root method (paper, section 2).

For ``y' = Ay + Bu``, ``z = Cy`` with stable A: Gramians ``AP + PA' + BB' = 0`` and
``A'Q + QA + C'C = 0``, factors ``P = L_c L_c'``, ``Q = L_o L_o'``, the SVD
``L_o' L_c = U S Z'`` (S: Hankel singular values) and

    ``V = L_c Z_1 S_1^{-1/2}``,  ``W = L_o U_1 S_1^{-1/2}``,  ``W'V = I``.

**Note**: the paper prints ``S_1^{+1/2}`` and one factor for both, which is not
biorthogonal; this is the standard method. The factors come from eigendecompositions
(:func:`reduction.solvers.psd_factor`), so Gramians that are only semidefinite (rank-deficient
to rounding, as for these one-input, one-output PDEs) are fine, where a Cholesky would fail.

On the low-rank path (``solver='lowrank'``, see :mod:`reduction.solvers`) pyMOR's ADI gives
the factors ``L_c``, ``L_o`` directly from a sparse ``A`` (no Gramian is formed) and the same
formulas apply.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg
import scipy.sparse as sp
from numpy.typing import ArrayLike

import problems
from problems.container import check_choice

from .basis import Basis, check_rank, effective_mass
from .solvers import (
    LowRankOptions,
    LowRankSolution,
    check_backend,
    check_solver,
    choose_solver,
    psd_factor,
    solve_lyapunov,
)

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
    controllability : ndarray, shape (n, n), or None
        ``P`` with ``AP + PA' + BB' = 0`` (None on the low-rank path).
    observability : ndarray, shape (n, n), or None
        ``Q`` with ``A'Q + QA + C'C = 0`` (None on the low-rank path).
    residuals : tuple of float
        Relative residuals ``|AP + PA' + BB'|_F / (2 |A|_F |P|_F + |BB'|_F)`` and likewise
        for Q (from the factors on the low-rank path).
    hankel_singular_values : ndarray, shape (r,)
        Singular values of ``L_o' L_c`` (decreasing), ``r`` the smaller numerical rank of the
        two Gramians; equal to ``sqrt(eig(PQ))``.
    backend : str
        The dense backend, or ``'pymor'`` on the low-rank path.
    solver : str
        ``'dense'`` or ``'lowrank'``.
    controllability_factor : ndarray, shape (n, r_c)
        ``L_c`` with ``P ~ L_c L_c'``, orthogonal columns (eigenvectors of P times the square
        roots of its eigenvalues above ``1e-14`` times the largest).
    observability_factor : ndarray, shape (n, r_o)
        ``L_o`` with ``Q ~ L_o L_o'``, likewise.
    lowrank : tuple of LowRankSolution, or None
        The two low-rank solves (low-rank path only).
    """

    controllability: np.ndarray | None
    observability: np.ndarray | None
    residuals: tuple[float, float]
    hankel_singular_values: np.ndarray
    backend: str
    solver: str = "dense"
    controllability_factor: np.ndarray | None = None
    observability_factor: np.ndarray | None = None
    lowrank: tuple[LowRankSolution, LowRankSolution] | None = None


def _raise_unstable(worst: float, shift: float, note: str = "") -> None:
    hint = (
        f"pass shift > {worst:.4g} for alpha-shifted balanced truncation "
        f"(Gramians of A - shift I), or use the Riccati basis"
    )
    what = "A" if shift == 0 else f"A - {shift:g} I"
    raise ValueError(
        f"{what} is not stable: A has an eigenvalue with real part {worst:.4g}"
        f"{'' if shift == 0 else f' >= shift={shift:g}'}{note}; balanced truncation needs a "
        f"stable system; {hint}"
    )


def _stable_or_raise(A: np.ndarray, shift: float, E: np.ndarray | None = None) -> None:
    mu = scipy.linalg.eigvals(A) if E is None else scipy.linalg.eigvals(A, E)
    worst = float(np.max(mu.real))
    if worst >= shift:
        _raise_unstable(worst, shift)


def _stable_or_raise_sparse(A: Any, shift: float, E: Any = None) -> None:
    from . import lowrank as lr

    mu = lr.eigenvalues_near(A, shift, E=E)
    worst = float(np.max(mu.real))
    if worst >= shift:
        _raise_unstable(worst, shift, " (found among the eigenvalues nearest to the shift)")


def _lyap_residual(A: np.ndarray, X: np.ndarray, F: np.ndarray, E: np.ndarray | None = None) -> float:
    if E is None:
        res = A @ X + X @ A.T + F
        scale = 2 * np.linalg.norm(A) * np.linalg.norm(X) + np.linalg.norm(F)
    else:
        AXE = A @ X @ E
        res = AXE + AXE.T + F
        scale = 2 * np.linalg.norm(AXE) + np.linalg.norm(F)
    return float(np.linalg.norm(res) / max(scale, 1e-300))


def _compress(L: np.ndarray, *, rtol: float = 1e-14) -> np.ndarray:
    """The factor ``U S`` (orthogonal columns) of ``L L' = U S^2 U'``, like :func:`psd_factor`
    (columns with ``s^2 < rtol s_1^2`` dropped). ADI's columns are far from orthogonal; this
    keeps ``W'V = I`` as accurate as on the dense path."""
    U, s, _ = np.linalg.svd(L, full_matrices=False)
    keep = s**2 > rtol * s[0] ** 2 if s.size and s[0] > 0 else np.zeros(s.size, bool)
    return U[:, keep] * s[keep]


def _square_root(Lc: np.ndarray, Lo: np.ndarray):
    U, s, Zt = np.linalg.svd(Lo.T @ Lc, full_matrices=False)
    return U, s, Zt.T


def gramians(
    A: ArrayLike,
    B: ArrayLike,
    C: ArrayLike,
    *,
    shift: float = 0.0,
    backend: str = "scipy",
    solver: str = "auto",
    lowrank: LowRankOptions | None = None,
    E: ArrayLike | None = None,
) -> Gramians:
    """Gramians of ``(A - shift I, B, C)``: dense Lyapunov solves or low-rank factors.

    With a mass matrix ``E`` (``E y' = Ay + Bu``): the generalized Gramians of
    ``(A - shift E, E, B, C)``, ``A P E + E P A' + BB' = 0`` and ``A'QE + EQA + C'C = 0``;
    the stability check is on the pencil ``(A, E)``.

    Parameters
    ----------
    A : array_like or scipy.sparse matrix, shape (n, n)
        ``A - shift I`` must be stable.
    B : array_like, shape (n, m)
    C : array_like, shape (p, n)
    shift : float
        Alpha shift (0: plain Gramians).
    backend : {'scipy', 'control', 'slycot'}
        Dense Lyapunov solver (O(n^3)).
    solver : {'auto', 'dense', 'lowrank'}
        ``'lowrank'``: pyMOR's ADI on sparse A, factors only (``controllability`` and
        ``observability`` are None). ``'auto'``: dense for ``n < SPARSE_MIN_N``.
    lowrank : LowRankOptions, optional

    Returns
    -------
    Gramians

    Raises
    ------
    ValueError
        ``A - shift I`` is not stable (dense: all eigenvalues; low-rank: the six nearest to
        the shift, by shift-invert ARPACK).
    NotConvergedError
        A low-rank solve did not reach its residual tolerance (also the symptom of an
        instability the eigenvalue check missed).
    """
    check_backend(backend)
    check_solver(solver)
    A, B, C = _system(A, B, C)
    n = A.shape[0]
    E = _mass(E, n)
    shift = float(shift)
    if not (np.isfinite(shift) and shift >= 0):
        raise ValueError(f"shift={shift} must be finite and >= 0")
    if choose_solver(solver, n) == "lowrank":
        from . import lowrank as lr

        A = lr.as_sparse(A)
        Es = None if E is None else lr.as_sparse(E)
        _stable_or_raise_sparse(A, shift, E=Es)
        As = A - shift * (sp.identity(n, format="csc") if E is None else Es)
        solc = lr.solve_lyapunov_lr(As, B, options=lowrank, E=Es)
        solo = lr.solve_lyapunov_lr(As, C.T, trans=True, options=lowrank, E=Es)
        Lc, Lo = _compress(solc.factor), _compress(solo.factor)
        _, s, _ = _square_root(Lc, Lo if Es is None else np.asarray(Es @ Lo, dtype=float))
        return Gramians(
            controllability=None, observability=None, residuals=(solc.residual, solo.residual),
            hankel_singular_values=s, backend="pymor", solver="lowrank",
            controllability_factor=Lc, observability_factor=Lo, lowrank=(solc, solo),
        )
    A = A.toarray() if sp.issparse(A) else A
    Ed = None if E is None else np.asarray(E.toarray() if sp.issparse(E) else E, dtype=float)
    _stable_or_raise(A, shift, E=Ed)
    As = A - shift * (np.eye(n) if E is None else Ed)
    BB, CC = B @ B.T, C.T @ C
    Pc = solve_lyapunov(As, BB, backend=backend, E=Ed)
    Po = solve_lyapunov(As.T, CC, backend=backend, E=Ed)
    Lc, _, _ = psd_factor(Pc)
    Lo, _, _ = psd_factor(Po)
    _, s, _ = _square_root(Lc, Lo if Ed is None else Ed @ Lo)
    return Gramians(
        controllability=Pc, observability=Po,
        residuals=(_lyap_residual(As, Pc, BB, Ed), _lyap_residual(As.T, Po, CC, Ed)),
        hankel_singular_values=s, backend=backend, solver="dense",
        controllability_factor=Lc, observability_factor=Lo,
    )


def _mass(E: Any, n: int) -> Any:
    """The mass matrix checked for its shape, None for the identity."""
    if E is not None and getattr(E, "shape", None) != (n, n):
        raise ValueError(f"E must have the shape ({n}, {n}) of A, got shape "
                         f"{getattr(E, 'shape', None)}; pass the mass matrix of the system")
    return effective_mass(E)


def _system(A: ArrayLike, B: ArrayLike, C: ArrayLike) -> tuple[Any, np.ndarray, np.ndarray]:
    if sp.issparse(A):
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ValueError(f"A must be square (n, n), got shape {A.shape}")
        finite = np.all(np.isfinite(A.data))
    else:
        A = np.asarray(A, dtype=float)
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ValueError(f"A must be square (n, n), got shape {A.shape}")
        finite = np.all(np.isfinite(A))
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
    if not finite:
        raise ValueError("A contains non-finite values")
    for name, M in (("B", B), ("C", C)):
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
    solver: str = "auto",
    lowrank: LowRankOptions | None = None,
    E: ArrayLike | None = None,
) -> Basis:
    """Balanced truncation basis of ``y' = Ay + Bu``, ``z = Cy`` (square-root method).

    With a mass matrix ``E`` (``E y' = Ay + Bu``): the generalized Gramians ``P = L_c L_c'``,
    ``Q = L_o L_o'`` and the SVD ``L_o' E L_c = U S Z'``, so that ``W' E V = I`` for
    ``V = L_c Z S^{-1/2}``, ``W = L_o U S^{-1/2}``; the basis has ``rhs_test = W`` and
    ``test = E W`` (:meth:`Basis.generalized`).

    Parameters
    ----------
    A : array_like or scipy.sparse matrix, shape (n, n)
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
    solver : {'auto', 'dense', 'lowrank'}
        See :func:`gramians`; the low-rank path uses the two ADI factors directly.
    lowrank : LowRankOptions, optional

    Returns
    -------
    Basis
        ``method='BT'``, ``W'V = I`` (about 1e-13 on the paper's example), ``values`` the
        Hankel singular values; ``info`` has ``'gramians'`` (:class:`Gramians`),
        ``'lyapunov_residuals'``, ``'shift'``, ``'backend'``, ``'solver'`` and ``'lowrank'``
        (the two :class:`LowRankSolution`, or None).
    """
    E = _mass(E, np.shape(A)[0])
    gram = gramians(A, B, C, shift=shift, backend=backend, solver=solver, lowrank=lowrank, E=E)
    Lc, Lo = gram.controllability_factor, gram.observability_factor
    U, s, Z = _square_root(Lc, Lo if E is None else np.asarray(E @ Lo, dtype=float))
    available = int(np.sum(s > _HSV_RTOL * s[0]))
    check_rank(rank, available, what=f"Hankel singular values above {_HSV_RTOL:g} s_1")
    d = 1.0 / np.sqrt(s[:available])
    V = Lc @ Z[:, :available] * d
    W = Lo @ U[:, :available] * d
    sign = np.sign(V[np.argmax(np.abs(V), axis=0), np.arange(available)])
    info = {
        "gramians": gram, "lyapunov_residuals": gram.residuals, "shift": float(shift),
        "backend": gram.backend, "solver": gram.solver, "lowrank": gram.lowrank,
    }
    if E is not None:
        return Basis.generalized(V * sign, W * sign, E, rank=rank, method="BT", values=s,
                                 info=info)
    return Basis(trial=V * sign, test=W * sign, rank=rank, method="BT", values=s, info=info)


def balanced_truncation(
    problem: problems.Problem,
    rank: int,
    *,
    observation: str = "output",
    shift: float = 0.0,
    backend: str = "scipy",
    solver: str = "auto",
    lowrank: LowRankOptions | None = None,
) -> Basis:
    """Balanced truncation of the problem's linearization at the set point.

    Parameters
    ----------
    problem : problems.Problem
    rank : int
    observation : {'output', 'cost'}
        ``'output'`` (the paper): ``C = h_y``, an error if the problem has no output.
        ``'cost'``: ``C = Q^{1/2}`` from half the cost's state Hessian, a fallback for
        problems without output that balances what the cost sees (the low-rank path needs
        that Q of small rank).
    shift : float
        Alpha shift, see :func:`balanced_truncation_from_matrices`. An unstable
        linearization (Allen-Cahn's origin) raises unless ``shift`` exceeds its growth rate.
    backend : {'scipy', 'control', 'slycot'}
    solver : {'auto', 'dense', 'lowrank'}
        ``'auto'``: dense for ``n < SPARSE_MIN_N``, else a sparse linearization and ADI.
    lowrank : LowRankOptions, optional

    Returns
    -------
    Basis
    """
    check_choice("observation", observation, OBSERVATIONS)
    path = choose_solver(solver, problem.n)
    lin = problem.linearize(sparse=path == "lowrank")
    if observation == "output":
        if lin.C.shape[0] == 0:
            raise ValueError(
                f"problem {problem.name!r} has no output (p = 0); balanced truncation needs "
                f"one: pass observation='cost' to observe Q^(1/2) y instead"
            )
        C = lin.C
    elif lin.sparse:
        from . import lowrank as lr

        C = lr.weight_factor(lin.Q, lin.n, purpose="observation='cost' on the low-rank path")
        if C.shape[0] == 0:
            raise ValueError("the cost's state Hessian is zero; observation='cost' has nothing to observe")
    else:
        L, _, _ = psd_factor(lin.Q)
        if L.shape[1] == 0:
            raise ValueError("the cost's state Hessian is zero; observation='cost' has nothing to observe")
        C = L.T
    return balanced_truncation_from_matrices(
        lin.A, lin.B, C, rank, shift=shift, backend=backend, solver=path, lowrank=lowrank,
        E=lin.E,
    )
