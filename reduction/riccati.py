"""Discounted LQR and the Riccati basis (paper, section 2, "Riccati basis").

For ``y' = Ay + Bu`` and the cost ``int (y'Qy + u'Ru + 2 y'Su) exp(-lambda t) dt`` the value
is ``v(x) = x'Px``; inserting it into the HJB ``lambda v = min_u {Dv.f + g}`` gives
``lambda P = A'P + PA - (PB + S) R^{-1} (B'P + S') + Q``, i.e. the standard ARE for the
shifted matrix ``A - (lambda/2) I``. The paper writes the shift as ``A - lambda I``, which
is wrong for the discount ``exp(-lambda t)``; this module uses ``A - (lambda/2) I``.

Two solver paths (``solver=``, see :mod:`reduction.solvers`): dense (the full ``P``) and,
for large sparse ``A`` and a state weight of small rank ``Q = Cq'Cq``, pyMOR's low-rank
RADI iteration (a factor ``P ~ Z Z'``, never an n x n matrix).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import problems
import scipy.linalg
import scipy.sparse as sp
from numpy.typing import ArrayLike
from problems import LowRankSymmetric

from .basis import Basis, check_rank, effective_mass, mass_orthonormal_svd
from .solvers import (
    LowRankOptions,
    LowRankSolution,
    check_backend,
    check_solver,
    choose_solver,
    psd_factor,
    solve_care,
)

__all__ = ["LQRResult", "lqr", "riccati_basis", "riccati_basis_from_matrices"]

# PBH test: a mode counts as uncontrollable if sigma_min([A - mu I, B]) <= this * |[A, B]|.
_PBH_RTOL = 1e-9


@dataclass(frozen=True, eq=False)
class LQRResult:
    """Solution of the discounted LQR problem; the optimal feedback is ``u = -K y``.

    Attributes
    ----------
    P : ndarray, shape (n, n), or None
        Stabilizing solution of ``lambda P = A'P + PA - (PB + S) R^{-1} (B'P + S') + Q``;
        the value is ``v(x) = x'Px``. None on the low-rank path (see ``Z``).
    K : ndarray, shape (m, n)
        ``R^{-1} (B'P + S')``.
    residual : float
        Relative residual ``|ARE(P)|_F / (2 |A_s'P|_F + |(PB+S) R^{-1} (B'P+S')|_F + |Q|_F)``
        with ``A_s = A - (lambda/2) I`` (from the factor on the low-rank path).
    closed_loop_eigenvalues : ndarray
        Eigenvalues of ``A - BK``, real parts below ``lambda / 2``: all n (dense), or the six
        nearest to ``lambda / 2`` (low-rank, shift-invert ARPACK).
    discount : float
    backend : str
        The dense backend, or ``'pymor'`` on the low-rank path.
    solver : str
        ``'dense'`` or ``'lowrank'``.
    Z : ndarray, shape (n, r), or None
        Low-rank factor ``P ~ Z Z'`` (low-rank path only); the value is ``|Z'x|^2``.
    lowrank : LowRankSolution or None
        The low-rank solve (residuals, time, options).
    """

    P: np.ndarray | None
    K: np.ndarray
    residual: float
    closed_loop_eigenvalues: np.ndarray
    discount: float
    backend: str
    solver: str = "dense"
    Z: np.ndarray | None = None
    lowrank: LowRankSolution | None = None

    @property
    def n(self) -> int:
        """State dimension."""
        return self.K.shape[1]

    @classmethod
    def from_problem(
        cls,
        problem: problems.Problem,
        *,
        backend: str = "scipy",
        solver: str = "auto",
        lowrank: LowRankOptions | None = None,
    ) -> "LQRResult":
        """LQR of the problem's linearization at the set point (``A, B`` and half the cost's
        Hessian ``Q, R, S``, the problem's discount); states are deviations from ``y*``."""
        path = choose_solver(solver, problem.n)
        lin = problem.linearize(sparse=path == "lowrank")
        return lqr(
            lin.A, lin.B, lin.Q, lin.R, S=lin.S, discount=lin.discount, backend=backend,
            solver=path, lowrank=lowrank, E=lin.E,
        )

    def value(self, X: ArrayLike) -> np.ndarray | float:
        """``x'Px`` at the rows of ``X`` (N, n); returns (N,) or a float for one state."""
        X = np.asarray(X, dtype=float)
        single = X.ndim == 1
        X2 = X[None, :] if single else X
        if X2.ndim != 2 or X2.shape[1] != self.n:
            raise ValueError(f"X must have shape ({self.n},) or (N, {self.n}), got {np.shape(X)}")
        if self.P is None:
            v = np.sum((X2 @ self.Z) ** 2, axis=1)
        else:
            v = np.einsum("ni,ij,nj->n", X2, self.P, X2)
        return float(v[0]) if single else v

    def feedback(self, Y: ArrayLike) -> np.ndarray:
        """``u = -K y`` at the rows of ``Y`` (N, n); returns (N, m) or (m,)."""
        Y = np.asarray(Y, dtype=float)
        if Y.shape[-1] != self.n:
            raise ValueError(f"Y must have shape ({self.n},) or (N, {self.n}), got {Y.shape}")
        return -(Y @ self.K.T)


def _matrix(name: str, value: ArrayLike, shape: tuple[int | None, int | None]) -> np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim == 0 and shape == (1, 1):
        a = a.reshape(1, 1)
    ok = a.ndim == 2 and all(s is None or s == d for s, d in zip(shape, a.shape))
    if not ok:
        want = "(" + ", ".join("k" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name} must have shape {want}, got shape {np.shape(value)}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name} contains non-finite values")
    return a


def _symmetric(name: str, M: np.ndarray, *, definite: bool) -> np.ndarray:
    scale = max(np.abs(M).max(), 1e-300)
    if np.abs(M - M.T).max() > 1e-10 * scale:
        raise ValueError(f"{name} must be symmetric; max |{name} - {name}'| = {np.abs(M - M.T).max():.3g}")
    M = 0.5 * (M + M.T)
    w = np.linalg.eigvalsh(M)
    if definite and w[0] <= 0:
        raise ValueError(f"{name} must be positive definite, its smallest eigenvalue is {w[0]:.3g}")
    if not definite and w[0] < -1e-10 * scale:
        raise ValueError(f"{name} must be positive semidefinite, its smallest eigenvalue is {w[0]:.3g}")
    return M


def _check_stabilizable(As: np.ndarray, B: np.ndarray, discount: float) -> None:
    """PBH test on the modes of ``As`` with nonnegative real part."""
    mu = scipy.linalg.eigvals(As)
    scale = max(np.linalg.norm(np.hstack([As, B]), 2), 1e-300)
    n = As.shape[0]
    for lam in mu[mu.real >= -1e-12 * scale]:
        M = np.hstack([As - lam * np.eye(n), B.astype(complex)])
        smin = scipy.linalg.svdvals(M)[-1] if M.shape[0] <= M.shape[1] else 0.0
        if smin <= _PBH_RTOL * scale:
            mode = lam + discount / 2
            mode_str = f"{mode.real:.4g}" if abs(mode.imag) <= 1e-12 * abs(mode) else f"{mode:.4g}"
            shift = f" (A - {discount / 2:g} I for discount={discount:g})" if discount else ""
            raise ValueError(
                f"(A, B) is not stabilizable{shift}: the mode with eigenvalue "
                f"{mode_str} of A has nonnegative real part after the discount "
                f"shift and is not controllable (PBH sigma_min = {smin:.2g}); move or add an "
                f"actuator (B), or increase the discount above {2 * lam.real + discount:.4g}"
            )


def _square(name: str, A: Any) -> Any:
    """A dense or sparse square matrix, validated; sparse stays sparse."""
    if sp.issparse(A):
        if A.ndim != 2 or A.shape[0] != A.shape[1]:
            raise ValueError(f"{name} must be square, got shape {A.shape}")
        if not np.all(np.isfinite(A.data)):
            raise ValueError(f"{name} contains non-finite values")
        return sp.csc_array(A, dtype=float)
    A = _matrix(name, A, (None, None))
    if A.shape[0] != A.shape[1]:
        raise ValueError(f"{name} must be square, got shape {A.shape}")
    return A


def _dense(M: Any) -> Any:
    """A weight or system matrix as a dense array (for the dense path)."""
    if sp.issparse(M):
        return M.toarray()
    if isinstance(M, LowRankSymmetric):
        return M.toarray()
    return M


def lqr(
    A: ArrayLike,
    B: ArrayLike,
    Q: ArrayLike,
    R: ArrayLike,
    *,
    S: ArrayLike | None = None,
    discount: float = 0.0,
    backend: str = "scipy",
    solver: str = "auto",
    lowrank: LowRankOptions | None = None,
    E: ArrayLike | None = None,
) -> LQRResult:
    """Discounted infinite-horizon LQR: ``min int (y'Qy + u'Ru + 2y'Su) exp(-discount t) dt``.

    Solves ``(A - d I)'P + P(A - d I) - (PB + S) R^{-1} (B'P + S') + Q = 0`` with
    ``d = discount / 2`` (the correct shift; the paper's ``A - lambda I`` is wrong), which is
    the HJB identity ``discount P = A'P + PA - ... + Q`` for ``v(x) = x'Px``.

    Parameters
    ----------
    A : array_like or scipy.sparse matrix, shape (n, n)
    B : array_like, shape (n, m)
    Q : array_like, scipy.sparse matrix or problems.problem.LowRankSymmetric, shape (n, n)
        Symmetric positive semidefinite (for ``g = y'Qy + ...``; that is half the Hessian).
        The low-rank path needs it of small rank (``Q = Cq'Cq``, rank below 64).
    R : array_like, shape (m, m)
        Symmetric positive definite.
    S : array_like, shape (n, m), optional
        Cross weight; default zero. Not supported by the low-rank path.
    discount : float
        ``lambda >= 0``.
    backend : {'scipy', 'control', 'slycot'}
        Dense solver (see :mod:`reduction.solvers`).
    solver : {'auto', 'dense', 'lowrank'}
        ``'dense'``: the full P (sparse A is densified). ``'lowrank'``: pyMOR's RADI, a
        factor ``P ~ ZZ'`` (``LQRResult.Z``). ``'auto'``: dense for ``n < SPARSE_MIN_N``.
    lowrank : LowRankOptions, optional
        Tolerances of the low-rank solve.
    E : array_like or scipy.sparse matrix, shape (n, n), optional
        Mass matrix of ``E y' = Ay + Bu`` (symmetric positive definite; default the
        identity). The generalized ARE ``A_s'XE + EXA_s - (EXB + S) R^{-1} (B'XE + S') + Q = 0``
        with ``A_s = A - d E`` is solved (dense: SciPy's ``e=``; low-rank: pyMOR's ``E``); the
        result's ``P`` (and ``Z``) are those of the value ``x'Px`` with ``P = E X E``
        (``Z = E Z_X``), and ``K = R^{-1} (B'XE + S')``, so ``value`` and ``feedback`` mean
        what they mean without E.

    Returns
    -------
    LQRResult

    Raises
    ------
    ValueError
        Bad shapes, Q not semidefinite, R not definite, ``(A - d I, B)`` not stabilizable
        (dense PBH test), the solver found no stabilizing solution, or (low-rank) Q not of
        small rank or S nonzero.
    NotConvergedError
        The low-rank iteration did not reach its residual tolerance.

    Examples
    --------
    >>> res = lqr([[0.0]], [[1.0]], [[1.0]], [[1.0]], discount=2.0)
    >>> round(float(res.P[0, 0]), 6)  # 2P = -P^2 + 1 -> P = sqrt(2) - 1
    0.414214
    """
    check_backend(backend)
    check_solver(solver)
    A = _square("A", A)
    n = A.shape[0]
    E = effective_mass(None if E is None else _square("E", E))
    if choose_solver(solver, n) == "lowrank":
        return _lqr_lowrank(A, B, Q, R, S=S, discount=discount, options=lowrank, E=E)
    if E is not None:
        return _lqr_generalized(A, B, Q, R, S=S, discount=discount, backend=backend, E=E)
    A = _dense(A)
    B, Q, R, S, discount = _lqr_weights(n, B, Q, R, S, discount)
    As = A - 0.5 * discount * np.eye(n)
    _check_stabilizable(As, B, discount)
    try:
        P = solve_care(As, B, Q, R, S, backend=backend)
    except (np.linalg.LinAlgError, ValueError, ArithmeticError) as exc:
        raise ValueError(
            f"the Riccati solver ({backend}) found no stabilizing solution: {exc}; check that "
            f"(A, Q) has no unobservable modes on the imaginary axis (after the discount shift)"
        ) from None
    PBS = P @ B + S
    K = np.linalg.solve(R, PBS.T)
    res = As.T @ P + P @ As - PBS @ K + Q
    scale = 2 * np.linalg.norm(As.T @ P) + np.linalg.norm(PBS @ K) + np.linalg.norm(Q)
    residual = float(np.linalg.norm(res) / max(scale, 1e-300))
    eig = scipy.linalg.eigvals(A - B @ K)
    _check_closed_loop(eig, discount)
    return LQRResult(
        P=P, K=K, residual=residual, closed_loop_eigenvalues=eig, discount=discount,
        backend=backend,
    )


def _lqr_weights(n: int, B, Q, R, S, discount) -> tuple:
    """``B`` (n, m), ``Q`` (n, n) symmetric, ``R`` (m, m) symmetric positive definite, ``S``
    (n, m) (zeros for None) and the discount, checked: the dense LQR's inputs."""
    B = _matrix("B", B, (n, None))
    m = B.shape[1]
    Q = _symmetric("Q", _matrix("Q", _dense(Q), (n, n)), definite=False)
    R = _symmetric("R", _matrix("R", R, (m, m)), definite=True)
    S = np.zeros((n, m)) if S is None else _matrix("S", S, (n, m))
    return B, Q, R, S, _discount(discount)


def _lqr_generalized(A, B, Q, R, *, S, discount, backend, E) -> LQRResult:
    """Dense LQR of ``E y' = Ay + Bu`` (see :func:`lqr`)."""
    A = _dense(A)
    n = A.shape[0]
    E = _symmetric("E", _matrix("E", _dense(E), (n, n)), definite=True)
    B, Q, R, S, discount = _lqr_weights(n, B, Q, R, S, discount)
    As = A - 0.5 * discount * E
    try:
        X = solve_care(As, B, Q, R, S, backend=backend, E=E)
    except (np.linalg.LinAlgError, ValueError, ArithmeticError) as exc:
        raise ValueError(
            f"the generalized Riccati solver ({backend}) found no stabilizing solution: {exc}; "
            "check that (A, B) is stabilizable and (A, Q) detectable after the discount shift"
        ) from None
    EXB = E @ X @ B + S
    K = np.linalg.solve(R, EXB.T)
    EXA = E @ X @ As
    res = EXA.T + EXA - EXB @ K + Q
    scale = 2 * np.linalg.norm(EXA) + np.linalg.norm(EXB @ K) + np.linalg.norm(Q)
    residual = float(np.linalg.norm(res) / max(scale, 1e-300))
    eig = scipy.linalg.eigvals(A - B @ K, E)
    _check_closed_loop(eig, discount)
    P = E @ X @ E
    return LQRResult(
        P=0.5 * (P + P.T), K=K, residual=residual, closed_loop_eigenvalues=eig,
        discount=discount, backend=backend,
    )


def _discount(discount: float) -> float:
    discount = float(discount)
    if not (np.isfinite(discount) and discount >= 0):
        raise ValueError(f"discount={discount} must be finite and >= 0")
    return discount


def _check_closed_loop(eig: np.ndarray, discount: float) -> None:
    if eig.size and np.max(eig.real) >= 0.5 * discount:
        raise ValueError(
            f"the Riccati solution is not stabilizing: A - BK has an eigenvalue with real part "
            f"{np.max(eig.real):.3g} >= discount/2 = {0.5 * discount:g}"
        )


def _lqr_lowrank(
    A: Any, B: ArrayLike, Q: Any, R: ArrayLike, *, S: ArrayLike | None, discount: float,
    options: LowRankOptions | None, E: Any = None,
) -> LQRResult:
    from . import lowrank as lr  # pyMOR, imported on first use

    A = lr.as_sparse(A)
    n = A.shape[0]
    B = _matrix("B", B, (n, None))
    m = B.shape[1]
    R = _symmetric("R", _matrix("R", R, (m, m)), definite=True)
    if S is not None and np.any(_matrix("S", S, (n, m))):
        raise ValueError(
            "the low-rank Riccati solver (pyMOR's RADI) does not support a cross weight S; "
            "pass solver='dense', or remove the cross term (A -> A - B R^{-1} S', "
            "Q -> Q - S R^{-1} S')"
        )
    if getattr(Q, "shape", None) != (n, n):
        raise ValueError(f"Q must have shape ({n}, {n}), got shape {getattr(Q, 'shape', None)}")
    discount = _discount(discount)
    Cq = lr.weight_factor(Q, n)
    if Cq.shape[0] == 0:
        raise ValueError(
            "the state weight Q is zero: the low-rank Riccati solver needs Q = Cq'Cq with at "
            "least one row; pass solver='dense'"
        )
    if E is None:
        As = A - 0.5 * discount * sp.identity(n, format="csc")
        sol = lr.solve_care_lr(As, B, Cq, R, options=options)
        Z = sol.factor
        K = np.linalg.solve(R, (B.T @ Z) @ Z.T)
        eig = lr.eigenvalues_near(A, 0.5 * discount, U=B, V=K.T)
    else:
        E = lr.as_sparse(E)
        sol = lr.solve_care_lr(A - 0.5 * discount * E, B, Cq, R, options=options, E=E)
        Z = np.asarray(E @ sol.factor, dtype=float)  # the value's factor: P = E X E = Z Z'
        K = np.linalg.solve(R, (B.T @ sol.factor) @ Z.T)
        eig = lr.eigenvalues_near(A, 0.5 * discount, U=B, V=K.T, E=E, options=options)
    _check_closed_loop(eig, discount)
    return LQRResult(
        P=None, K=K, residual=sol.residual, closed_loop_eigenvalues=eig, discount=discount,
        backend="pymor", solver="lowrank", Z=Z, lowrank=sol,
    )


def _signs(U: np.ndarray) -> np.ndarray:
    """Columns of U with their largest-magnitude entry positive."""
    return U * np.sign(U[np.argmax(np.abs(U), axis=0), np.arange(U.shape[1])])


def riccati_basis_from_matrices(
    A: ArrayLike,
    B: ArrayLike,
    Q: ArrayLike,
    R: ArrayLike,
    rank: int,
    *,
    S: ArrayLike | None = None,
    discount: float = 0.0,
    backend: str = "scipy",
    solver: str = "auto",
    lowrank: LowRankOptions | None = None,
    E: ArrayLike | None = None,
) -> Basis:
    """Riccati basis: the leading eigenvectors of the LQR solution ``P = Psi diag(s) Psi'``.

    With a mass matrix ``E``: the leading eigenvectors of the pencil ``(P, E)`` for the
    value ``x'Px`` (``P = E X E``), E-orthonormal (``Psi' E Psi = I``), the same as the
    eigenvectors of the Riccati operator in the E inner product (see docs/method.md); the
    basis has ``rhs_test = Psi`` and ``test = E Psi`` (:meth:`Basis.generalized`).

    Eckart-Young: with ``P_l = Psi_l diag(s_1..s_l) Psi_l'``,
    ``|x'Px - x'P_l x| <= s_{l+1} |x|^2`` (``s_{l+1} = values[l]``).

    Parameters
    ----------
    A, B, Q, R, S, discount, backend, solver, lowrank
        As in :func:`lqr` (shift ``A - (discount/2) I``, not the paper's ``A - discount I``).
    rank : int
        ``1 <= rank <= n`` (dense), ``<= rank of the factor`` (low-rank).

    Returns
    -------
    Basis
        Orthonormal, ``method='Ricc'``. Dense: ``values`` all n eigenvalues of P
        (decreasing), ``available = n``. Low-rank: the eigenvectors of ``P ~ ZZ'`` are the
        left singular vectors of ``Z`` (no n x n matrix), ``values`` its nonzero eigenvalues,
        ``available`` their number. ``info``: ``'lqr'`` (the :class:`LQRResult`),
        ``'backend'``, ``'discount'``, ``'solver'``, ``'residual'`` (the ARE's relative
        residual) and ``'lowrank'`` (the :class:`LowRankSolution`, or None).
    """
    check_solver(solver)
    A_ = _square("A", A)
    n = A_.shape[0]
    check_rank(rank, n, what="eigenvectors of P (the state dimension n)")
    E = effective_mass(None if E is None else _square("E", E))
    res = lqr(A_, B, Q, R, S=S, discount=discount, backend=backend, solver=solver, lowrank=lowrank,
              E=E)
    info = {"lqr": res, "backend": res.backend, "discount": res.discount, "solver": res.solver,
            "residual": res.residual, "lowrank": res.lowrank}
    if E is not None:
        if res.solver == "dense":
            w, U = scipy.linalg.eigh(res.P, _dense(E))
            w, U = w[::-1], U[:, ::-1]
        else:
            U, s = mass_orthonormal_svd(res.lowrank.factor, E)
            w = s**2
            check_rank(rank, U.shape[1], what="eigenvectors of the low-rank P ~ ZZ' (its rank)")
        U = _signs(U)
        return Basis.generalized(U, U, E, rank=rank, method="Ricc", values=w, info=info)
    if res.solver == "dense":
        _, w, U = psd_factor(res.P)
    else:
        U, s, _ = np.linalg.svd(res.Z, full_matrices=False)
        w = s**2
        keep = w > 1e-14 * w[0] if w.size and w[0] > 0 else np.zeros(w.size, bool)
        U, w = U[:, keep], w[keep]
        check_rank(rank, U.shape[1], what="eigenvectors of the low-rank P ~ ZZ' (its rank)")
    U = _signs(U)
    return Basis(
        trial=U, test=U, rank=rank, method="Ricc", values=w,
        info={
            "lqr": res, "backend": res.backend, "discount": res.discount, "solver": res.solver,
            "residual": res.residual, "lowrank": res.lowrank,
        },
    )


def riccati_basis(
    problem: problems.Problem,
    rank: int,
    *,
    backend: str = "scipy",
    solver: str = "auto",
    lowrank: LowRankOptions | None = None,
) -> Basis:
    """Riccati basis of a problem, from its linearization at the set point.

    ``A, B`` are the AD Jacobians at ``(y*, u*)``, ``Q, R, S`` half the cost's Hessian there,
    and the ARE uses the discount shift ``A - (lambda/2) I`` (the paper's ``A - lambda I`` is
    wrong for the discount ``exp(-lambda t)``). See :func:`riccati_basis_from_matrices`.

    Parameters
    ----------
    problem : problems.Problem
    rank : int
    backend : {'scipy', 'control', 'slycot'}
    solver : {'auto', 'dense', 'lowrank'}
        ``'auto'``: dense for ``n < SPARSE_MIN_N``, else a sparse linearization and the
        low-rank RADI solve (which needs a state weight of small rank, e.g. an output cost).
    lowrank : LowRankOptions, optional

    Returns
    -------
    Basis
    """
    path = choose_solver(solver, problem.n)
    lin = problem.linearize(sparse=path == "lowrank")
    return riccati_basis_from_matrices(
        lin.A, lin.B, lin.Q, lin.R, rank, S=lin.S, discount=lin.discount, backend=backend,
        solver=path, lowrank=lowrank, E=lin.E,
    )
