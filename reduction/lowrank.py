"""Low-rank Lyapunov and Riccati solves for large sparse ``A``, by pyMOR's ADI and RADI.

The only module of the package that imports pyMOR; :mod:`reduction.riccati` and
:mod:`reduction.balanced` import it on the first ``solver='lowrank'`` call, so
``import reduction`` stays fast. Matrices go to pyMOR as ``NumpyMatrixOperator``s and the
factors come back as NumPy arrays ``Z`` (n, r) with ``X ~ Z Z'``. Residuals are computed
here, after the solve and without n x n matrices: the residual of a factored solution is
``U M U'`` with a tall ``U`` (n, k) and a small ``M``, so ``|R|_F = |T M T'|_F`` for the
thin QR ``U = Q T``.
"""

from __future__ import annotations

import contextlib
import sys
import time
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from problems import LowRankSymmetric
from problems.container import one_blas_thread
from pymor.core.logger import log_levels
from pymor.solvers.matrix_equations.adi import ADILyapunovSolver
from pymor.solvers.matrix_equations.equations import LyapunovEquation, RiccatiEquation
from pymor.solvers.matrix_equations.radi import RADIRiccatiSolver

from .solvers import LowRankOptions, LowRankSolution, NotConvergedError

__all__ = [
    "as_sparse", "solve_lyapunov_lr", "solve_care_lr", "lyapunov_residuals", "riccati_residuals",
    "eigenvalues_near", "weight_factor",
]

_EPS = np.finfo(float).eps
# The rounding error of an evaluated residual is about eps | |A| |Z| |_F |Z|_2 (from A Z);
# the convergence test tolerates this multiple of it on top of residual_tol.
_ROUNDING = 8.0


def as_sparse(A: Any) -> sp.csc_array:
    """``A`` as a CSC sparse array (dense input is converted, dropping zeros)."""
    return sp.csc_array(A, dtype=float)


@contextlib.contextmanager
def _quiet(progress: bool):
    """pyMOR's loggers at ERROR for the solve (its residual lines kept with progress), and
    no NumPy warnings from its shift heuristics (a 0/0 in a candidate's score is skipped)."""
    levels = {"pymor": "ERROR"}
    if progress:
        levels["pymor.solvers.matrix_equations"] = "INFO"
    with log_levels(levels), np.errstate(invalid="ignore", divide="ignore"):
        yield


def _real(Z: np.ndarray) -> np.ndarray:
    if np.iscomplexobj(Z):
        if np.abs(Z.imag).max(initial=0.0) > 1e-12 * max(np.abs(Z).max(initial=0.0), 1e-300):
            raise RuntimeError("pyMOR returned a complex factor for a real equation")
        Z = Z.real
    return np.ascontiguousarray(Z, dtype=float)


def _r_factor(U: np.ndarray) -> np.ndarray:
    """``T`` of the thin QR ``U = Q T`` (Householder, Q not formed)."""
    return np.linalg.qr(U, mode="r")


_AMG_TOL = 1e-12  # relative residual of the AMG-preconditioned CG solves


class _NotDefinite(ArithmeticError):
    """CG did not reach its tolerance: the matrix is not (numerically) definite."""


class _AMGInverse:
    """``x -> S^{-1} x`` for a sparse symmetric definite ``S`` by CG preconditioned with
    smoothed-aggregation AMG (pyamg); :class:`_NotDefinite` if ``S`` is not symmetric with a
    one-signed diagonal or CG stalls above the tolerance."""

    def __init__(self, S: Any, tol: float = _AMG_TOL, maxiter: int = 400) -> None:
        import pyamg

        S = sp.csr_matrix(S)
        d = S.diagonal()
        scale = abs(S).max()
        if np.iscomplexobj(S) or not (np.all(d > 0) or np.all(d < 0)) \
                or abs(S - S.T).max() > 1e-12 * scale:
            raise _NotDefinite
        self.sign = 1.0 if d[0] > 0 else -1.0
        self.S = self.sign * S
        self.tol, self.maxiter = tol, maxiter
        self.ml = pyamg.smoothed_aggregation_solver(self.S, symmetry="symmetric", max_coarse=500)

    def _column(self, b: np.ndarray) -> np.ndarray:
        if np.iscomplexobj(b):
            return self._column(b.real) + 1j * self._column(b.imag)
        nb = np.linalg.norm(b)
        if nb == 0:
            return np.zeros_like(b)
        x = self.ml.solve(b, tol=self.tol, accel="cg", maxiter=self.maxiter)
        if not np.linalg.norm(self.S @ x - b) <= 10 * self.tol * nb:
            raise _NotDefinite
        return self.sign * x

    def solve(self, b: np.ndarray) -> np.ndarray:
        b = np.asarray(b)
        if b.ndim == 1:
            return self._column(b)
        return np.column_stack([self._column(b[:, j]) for j in range(b.shape[1])])


def _factor(M: Any, options: LowRankOptions | None) -> Any:
    """An object with ``solve`` for ``M^{-1}``: AMG-CG if ``options.shifted == 'amg'`` and it
    applies, else the sparse LU."""
    if options is not None and options.shifted == "amg":
        try:
            return _AMGInverse(M)
        except _NotDefinite:
            pass
    return spla.splu(sp.csc_matrix(M))


def _shifted_solver(opt: LowRankOptions) -> Any:
    """pyMOR's solver of the shifted systems: None (its sparse LU) or AMG-CG."""
    if opt.shifted == "lu":
        return None
    from pymor.bindings.scipy import ScipyLinearSolver, ScipySpSolveSolver

    class AMGCGSolver(ScipyLinearSolver):
        def _solve_impl(self, matrix, V, initial_guess, promoted_type):
            try:
                return _AMGInverse(matrix).solve(V).astype(promoted_type, copy=False)
            except _NotDefinite:  # complex shifts, non-symmetric or indefinite: LU
                return ScipySpSolveSolver()._solve_impl(matrix, V, initial_guess, promoted_type)

    return AMGCGSolver()


def lyapunov_residuals(A: sp.csc_array, Z: np.ndarray, F: np.ndarray, *, trans: bool = False,
                       E: Any = None):
    """Residual of ``X = ZZ'`` in ``A X + X A' + F F' = 0`` (``A' X + X A + ...`` if trans).

    ``R = U M U'`` with ``U = [Z, AZ, F]``; one thin QR of ``U`` gives ``|R|_F`` and ``|X|_F``.
    With a mass matrix ``E``: ``A X E' + E X A' + FF'`` (``A'XE + E'XA + FF'``), from
    ``U = [EZ, AZ, F]`` (``[E'Z, A'Z, F]``); ``|X|_F`` is then ``|EZ Z'|``-based.

    Returns
    -------
    residual : float
        ``|R|_F / (2 |A|_F |X|_F + |FF'|_F)``.
    rhs_residual : float
        ``|R|_F / |FF'|_F``.
    floor : float
        Rounding level of ``rhs_residual`` (``eps | |A| |Z| |_F |Z|_2 / |FF'|_F``, times
        a safety factor).
    """
    Op = A.T if trans else A
    r, m = Z.shape[1], F.shape[1]
    M = np.zeros((2 * r + m, 2 * r + m))
    M[:r, r:2 * r] = M[r:2 * r, :r] = np.eye(r)
    M[2 * r:, 2 * r:] = np.eye(m)
    EZ = Z if E is None else np.asarray((E.T if trans else E) @ Z, dtype=float)
    T = _r_factor(np.hstack([EZ, Op @ Z, F]))
    res = float(np.linalg.norm(T @ M @ T.T))
    Tz = T[:r, :r]  # the R factor of Z (EZ) alone
    X = float(np.linalg.norm(Tz.T @ Tz))
    FF = float(np.linalg.norm(F.T @ F))
    scale = 2 * float(spla.norm(A)) * X + FF
    Z2 = float(np.linalg.norm(Tz, 2)) if r else 0.0  # |Z|_2 from its R factor
    floor = _ROUNDING * _EPS * (2 * np.linalg.norm(abs(Op) @ np.abs(Z)) * Z2 + FF)
    return res / max(scale, 1e-300), res / max(FF, 1e-300), floor / max(FF, 1e-300)


def riccati_residuals(
    A: sp.csc_array, B: np.ndarray, Cq: np.ndarray, R: np.ndarray, Z: np.ndarray, *,
    E: Any = None,
):
    """Residual of ``X = ZZ'`` in ``A'X + XA - X B R^{-1} B'X + Cq'Cq = 0``.

    ``Res = U M U'`` with ``U = [Z, A'Z, Cq']``; one thin QR of ``U`` gives all the norms.
    With a mass matrix ``E``: ``A'XE + E'XA - E'XBR^{-1}B'XE + Cq'Cq``, from
    ``U = [E'Z, A'Z, Cq']`` (the norms with ``E'Z`` in place of ``Z``).

    Returns
    -------
    residual : float
        ``|Res|_F / (2 |A'X|_F + |XBR^{-1}B'X|_F + |Cq'Cq|_F)`` (as :class:`LQRResult`).
    rhs_residual : float
        ``|Res|_F / |Cq'Cq|_F``.
    floor : float
        Rounding level of ``rhs_residual``.
    """
    ATZ = A.T @ Z
    BZ = B.T @ Z  # (m, r)
    G = BZ.T @ np.linalg.solve(R, BZ)  # Z'B R^{-1} B'Z
    r, k = Z.shape[1], Cq.shape[0]
    M = np.zeros((2 * r + k, 2 * r + k))
    M[:r, r:2 * r] = M[r:2 * r, :r] = np.eye(r)
    M[:r, :r] = -G
    M[2 * r:, 2 * r:] = np.eye(k)
    EZ = Z if E is None else np.asarray(E.T @ Z, dtype=float)
    T = _r_factor(np.hstack([EZ, ATZ, Cq.T]))
    res = float(np.linalg.norm(T @ M @ T.T))
    Tz = T[:r, :r]
    QQ = float(np.linalg.norm(Cq @ Cq.T))
    ATX = float(np.linalg.norm(ATZ @ Tz.T))
    XGX = float(np.linalg.norm(Tz @ G @ Tz.T))
    scale = 2 * ATX + XGX + QQ
    Z2 = float(np.linalg.norm(Tz, 2)) if r else 0.0
    floor = _ROUNDING * _EPS * (2 * np.linalg.norm(abs(A.T) @ np.abs(Z)) * Z2 + XGX + QQ)
    return res / max(scale, 1e-300), res / max(QQ, 1e-300), floor / max(QQ, 1e-300)


def _accept(sol: LowRankSolution, what: str, hint: str) -> LowRankSolution:
    opt = sol.options
    if opt.progress:
        print(
            f"{sol.method} ({what}): rank {sol.rank}, residual {sol.residual:.2e} "
            f"(relative to the right-hand side {sol.rhs_residual:.2e}), {sol.seconds:.2f} s",
            file=sys.stderr, flush=True,
        )
    if not np.isfinite(sol.rhs_residual) or sol.rhs_residual > opt.residual_tol + sol.rounding_level:
        raise NotConvergedError(
            f"the low-rank {what} solve ({sol.method}, pyMOR) did not converge: residual "
            f"|R|_F / |right-hand side|_F = {sol.rhs_residual:.3g} > residual_tol="
            f"{opt.residual_tol:g} after at most maxiter={opt.maxiter} steps (factor rank "
            f"{sol.rank}); {hint}, or pass lowrank=LowRankOptions(maxiter=...) with more steps"
        )
    return sol


def solve_lyapunov_lr(
    A: Any, F: np.ndarray, *, trans: bool = False, options: LowRankOptions | None = None,
    E: Any = None,
) -> LowRankSolution:
    """Low-rank factor of ``A X + X A' + F F' = 0`` (``A' X + X A + F F' = 0`` if ``trans``).

    With a mass matrix ``E`` (sparse, shape (n, n)): ``A X E' + E X A' + FF' = 0``
    (``A'XE + E'XA + FF' = 0``), pyMOR's ``E`` argument.

    Parameters
    ----------
    A : sparse or ndarray, shape (n, n)
        Stable.
    F : ndarray, shape (n, m)
        Few columns.
    trans : bool
    options : LowRankOptions, optional

    Returns
    -------
    LowRankSolution

    Raises
    ------
    NotConvergedError
        The residual is above ``options.residual_tol``.
    """
    opt = LowRankOptions() if options is None else options
    A = as_sparse(A)
    F = np.asarray(F, dtype=float)
    t0 = time.perf_counter()
    E = None if E is None else as_sparse(E)
    eq = LyapunovEquation.from_matrices(A, E, F.T if trans else F, trans=trans)
    solver = ADILyapunovSolver(adi_tol=opt.tol, adi_maxiter=opt.maxiter,
                               shifted_system_solver=_shifted_solver(opt))
    with _quiet(opt.progress), one_blas_thread(opt.shifted == "amg"):
        Z = _real(eq.solve_lr(solver).to_numpy())
    seconds = time.perf_counter() - t0
    res, rhs, floor = lyapunov_residuals(A, Z, F, trans=trans, E=E)
    sol = LowRankSolution(
        factor=Z, equation="lyapunov", method="ADI", residual=res, rhs_residual=rhs,
        rounding_level=floor, seconds=seconds, options=opt,
    )
    return _accept(sol, "Lyapunov", "check that A (after any shift) is stable")


def solve_care_lr(
    A: Any,
    B: np.ndarray,
    Cq: np.ndarray,
    R: np.ndarray,
    *,
    options: LowRankOptions | None = None,
    E: Any = None,
) -> LowRankSolution:
    """Low-rank factor of the stabilizing solution of ``A'X + XA - XBR^{-1}B'X + Cq'Cq = 0``.

    With a mass matrix ``E`` (sparse, shape (n, n)) the generalized equation
    ``A'XE + E'XA - E'XBR^{-1}B'XE + Cq'Cq = 0`` (pyMOR's ``E`` argument).

    Parameters
    ----------
    A : sparse or ndarray, shape (n, n)
    B : ndarray, shape (n, m)
    Cq : ndarray, shape (k, n)
        Factor of the state weight, ``Q = Cq'Cq``, few rows.
    R : ndarray, shape (m, m)
        Symmetric positive definite.
    options : LowRankOptions, optional

    Returns
    -------
    LowRankSolution

    Raises
    ------
    NotConvergedError
        The residual is above ``options.residual_tol``.
    """
    opt = LowRankOptions() if options is None else options
    A = as_sparse(A)
    B, Cq, R = (np.asarray(M, dtype=float) for M in (B, Cq, R))
    t0 = time.perf_counter()
    E = None if E is None else as_sparse(E)
    eq = RiccatiEquation.from_matrices(A, E, B, Cq, R=R, trans=True)
    solver = RADIRiccatiSolver(radi_tol=opt.tol, radi_maxiter=opt.maxiter,
                               shifted_system_solver=_shifted_solver(opt))
    with _quiet(opt.progress), one_blas_thread(opt.shifted == "amg"):
        Z = _real(eq.solve_lr(solver).to_numpy())
    seconds = time.perf_counter() - t0
    res, rhs, floor = riccati_residuals(A, B, Cq, R, Z, E=E)
    sol = LowRankSolution(
        factor=Z, equation="riccati", method="RADI", residual=res, rhs_residual=rhs,
        rounding_level=floor, seconds=seconds, options=opt,
    )
    return _accept(
        sol, "Riccati",
        "check that (A, B) is stabilizable and (A, Cq) detectable after the discount shift",
    )


def eigenvalues_near(
    A: Any,
    sigma: float,
    *,
    k: int = 6,
    U: np.ndarray | None = None,
    V: np.ndarray | None = None,
    E: Any = None,
    options: LowRankOptions | None = None,
) -> np.ndarray:
    """The ``k`` eigenvalues of ``A - U V'`` nearest to ``sigma`` (shift-invert ARPACK).

    With a mass matrix ``E``: of the pencil ``(A - UV', E)``, from the largest eigenvalues
    ``nu`` of ``(A - sigma E - UV')^{-1} E`` (``lambda = sigma + 1 / nu``).

    ``(A - sigma I - U V')^{-1}`` is applied by one sparse LU of ``A - sigma I`` and the
    Sherman-Morrison-Woodbury formula (``U``, ``V`` of shape (n, m), few columns). If
    ``A - sigma I`` is singular and there is no update, ``sigma`` itself is returned (it is
    an eigenvalue); with an update, ``sigma`` is moved by ``1e-6 (1 + |sigma|)``.

    With ``options.shifted == 'amg'`` the pencil's ``A - sigma E`` is solved by AMG-CG where
    it is symmetric definite (e.g. a stable symmetric ``A``), else by the LU. Runs with one
    BLAS thread (ARPACK's and CG's BLAS calls are on n-vectors).

    Returns
    -------
    ndarray, shape (k,) or fewer
        Complex eigenvalues (the ones ARPACK converged).
    """
    with one_blas_thread():
        return _eigenvalues_near(as_sparse(A), sigma, k=k, U=U, V=V,
                                 E=None if E is None else as_sparse(E), options=options)


def _eigenvalues_near(A, sigma: float, *, k: int, U, V, E, options) -> np.ndarray:
    n = A.shape[0]
    if E is not None:
        return _pencil_eigenvalues_near(A, E, sigma, k=k, U=U, V=V, options=options)
    try:
        lu = spla.splu(sp.csc_matrix(A - sigma * sp.identity(n, format="csc")))
    except RuntimeError:  # A - sigma I exactly singular: sigma is an eigenvalue of A
        if U is None:
            return np.array([complex(sigma)])
        sigma = sigma + 1e-6 * (1.0 + abs(sigma))  # but maybe not of A - UV': move a little
        lu = spla.splu(sp.csc_matrix(A - sigma * sp.identity(n, format="csc")))
    solve = _updated_solve(lu, U, V)
    if U is None:
        matvec = A.__matmul__
    else:
        def matvec(x):
            return A @ x - U @ (V.T @ x)

    k = max(1, min(k, n - 2))
    op = spla.LinearOperator((n, n), matvec=matvec, dtype=float)
    opinv = spla.LinearOperator((n, n), matvec=solve, dtype=float)
    v0 = np.random.default_rng(0).standard_normal(n)
    try:
        return spla.eigs(op, k=k, sigma=sigma, OPinv=opinv, v0=v0, return_eigenvectors=False)
    except spla.ArpackNoConvergence as exc:
        return np.asarray(exc.eigenvalues)


def _updated_solve(lu: Any, U, V):
    """``x -> (M - U V')^{-1} x`` from the LU of ``M`` by the Sherman-Morrison-Woodbury
    formula (``lu.solve`` itself without an update)."""
    if U is None:
        return lu.solve
    MU = lu.solve(np.asarray(U, dtype=float))
    cap = np.eye(U.shape[1]) - V.T @ MU

    def solve(x):
        y = lu.solve(np.asarray(x, dtype=float))
        return y + MU @ np.linalg.solve(cap, V.T @ y)

    return solve


def _pencil_eigenvalues_near(A, E, sigma: float, *, k: int, U, V, options=None) -> np.ndarray:
    n = A.shape[0]
    solve = _updated_solve(_factor(A - sigma * E, options), U, V)

    k = max(1, min(k, n - 2))
    op = spla.LinearOperator((n, n), matvec=lambda x: solve(E @ x), dtype=float)
    v0 = np.random.default_rng(0).standard_normal(n)
    try:
        nu = spla.eigs(op, k=k, which="LM", v0=v0, return_eigenvectors=False)
    except spla.ArpackNoConvergence as exc:
        nu = np.asarray(exc.eigenvalues)
    return sigma + 1.0 / nu


def weight_factor(Q: Any, n: int, *, purpose: str = "the low-rank Riccati solver") -> np.ndarray:
    """``Cq`` of shape (k, n) with ``Q = Cq'Cq`` and small k, for the low-rank Riccati solver.

    ``Q`` may be a :class:`problems.problem.LowRankSymmetric`, a sparse matrix or an array;
    the latter two are factored by a randomized range finder on ``Q @ X``.

    Raises
    ------
    ValueError
        Q is not of small rank (rank >= 64) or not positive semidefinite.
    """
    if not isinstance(Q, LowRankSymmetric):
        Qm = Q

        def matmat(X):
            return np.asarray(Qm @ X, dtype=float)

        low = LowRankSymmetric.from_matmat(matmat, n)
        if low is None:
            raise ValueError(
                f"the state weight Q is not of small rank (numerical rank >= 64; e.g. a cost "
                f"int w^2 dx gives a full-rank Q), so {purpose} cannot use it: it needs "
                f"Q = Cq'Cq with few rows (an output cost w |Cy|^2); pass solver='dense' "
                f"(O(n^3) time, O(n^2) memory)"
            )
        Q = low
    try:
        return Q.factor()
    except ValueError as exc:
        raise ValueError(f"Q must be positive semidefinite: {exc}") from None
