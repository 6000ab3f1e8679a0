"""Policy iteration with a global polynomial value function (HJB beyond the grid).

The value function is ``V(x) = sum_a c_a phi_a(x)`` in a tensor polynomial space on the box
(:class:`hjb.polyspace.PolynomialSpace`: Legendre or Chebyshev, total-degree or
hyperbolic-cross index set), as in Kalise and Kunisch (SIAM J. Sci. Comput. 2018). Policy
iteration alternates

* evaluation: the linear generalized HJB ``lambda V - DV . f(x, u_pi(x)) = g(x, u_pi(x))``
  solved for c by weighted least squares at M quasi-random collocation points (columns
  scaled to unit norm; normal equations by Cholesky, Householder QR when they are
  ill-conditioned; optional Tikhonov term; the condition estimate of every solve is
  recorded);
* improvement: ``u(x) = argmin_u { DV(x) . f(x, u) + g(x, u) }`` at the points, over the
  discrete control set (``minimizer="set"``) or, for control-affine f and quadratic control
  cost, exactly over the set's bounding box (``minimizer="exact"``, :mod:`hjb.affine`).

The basis is shifted to vanish at the zero-cost equilibrium when there is one (V = 0 there,
exact for a nonnegative running cost). For discount 0 this is needed (V is otherwise
determined only up to a constant); for discount > 0 the equation at the equilibrium,
``lambda V = 0``, holds only weakly in the least squares, and pinning it was measured to cut
the error of V on the manufactured problems by a factor of 10 to 20.

The collocated least squares minimize the residual of the equation, not the error of V, and
land 4-6x above the best fit of V in the space on the manufactured problems with a fixed
nonlinearity; ``settings.refine="rollout"`` refits V to the simulated closed-loop cost of its
greedy policy and lands within 1.05x of it (``benchmarks/bench_polynomial.py``, ``hard-*``).
``refine="gradient"`` fits V and grad V (the costate of each rollout at t = 0) together, from
fewer rollouts; it lands above the value refit (docs/method.md). A cycle of the set minimizer
is continued with relaxed controls (``settings.policy_update="relaxed"``) or stopped
(``"switch"``). Every solution carries a status (a cycle or a stagnation is detected and
reported, not run to ``max_iterations``) and an a-posteriori indicator, the HJB residual
relative to g at fresh points, checked against ``settings.indicator_tol``.
"""

from __future__ import annotations

import math
import sys
import time
import warnings
from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike
from scipy.linalg.lapack import dtrcon

from problems.container import check_choice, real_array

from .affine import AffineSplit, check_control_cost, split
from .controls import as_control_set, snap
from .grid import as_points, check_solution_controls
from .linearize import linearize, lqr_gain
from .polyspace import FAMILIES, INDEX_SETS, PolynomialSpace
from .result import ConvergenceWarning, Timings
from .settings import PolynomialSettings
from .stepping import PAIRS_PER_CHUNK, call_f, call_g

__all__ = ["solve_polynomial", "PolynomialSolution", "ConditioningWarning", "MINIMIZERS",
           "SAMPLINGS", "WEIGHTINGS", "OVERSAMPLING", "CONDITION_LIMIT", "RELATIVE_FLOOR",
           "STATUSES", "INDICATOR_POINTS", "STALL_WINDOW", "error_indicator", "REFINEMENTS",
           "ROLLOUT_MAX_STEPS", "ROLLOUT_CONTROLS", "POLICY_UPDATES",
           "closed_loop_values", "GRADIENT_WEIGHT"]

#: Improvement steps: argmin over the discrete control set, or the exact minimizer.
MINIMIZERS = {
    "set": "over the discrete control set (the paper's)",
    "exact": "exactly over the control set's bounding box (control-affine f, quadratic control cost)",
}
#: Quasi-random collocation points (scrambled with seed 0, so deterministic).
SAMPLINGS = ("halton", "sobol")
#: Row weights of the least squares: ``1 / (|g_j| + RELATIVE_FLOOR max|g|)`` or none.
WEIGHTINGS = ("relative", "uniform")
#: Floor of the relative weights (a fraction of the largest running cost).
RELATIVE_FLOOR = 0.01
#: Default number of collocation points per basis function.
OVERSAMPLING = 3
#: Condition estimate above which the least-squares problem counts as ill-conditioned.
CONDITION_LIMIT = 1e8
#: Largest squared condition estimate of A (that of the normal equations) solved by
#: Cholesky; beyond it the least squares use QR.
NORMAL_CONDITION_LIMIT = 1e10
_PROGRESS_AFTER = 2.0
#: Fresh points (scrambled Halton, seed 1: not the collocation points) of the a-posteriori
#: error indicator.
INDICATOR_POINTS = 2000
#: Iterations without a 10 % decrease of the smallest residual after which the policy
#: iteration counts as stalled.
STALL_WINDOW = 8
#: After the policy iteration: nothing, or ``"rollout"``: the closed-loop cost of the greedy
#: policy of V simulated from every collocation point (RK4), and V refitted to those values;
#: ``"gradient"``: from fewer points, the cost and its gradient (the costate at t = 0, by the
#: forward variational equation with the control held), V and grad V fitted together.
REFINEMENTS = ("none", "rollout", "gradient")
#: Controls of the rollouts of ``minimizer="set"``: the set itself, or its bounding box (the
#: set's best control refined by the vertex of a parabola along each control axis).
ROLLOUT_CONTROLS = ("set", "box")
#: Policy updates of ``minimizer="set"``: see ``PolynomialSettings.policy_update``.
POLICY_UPDATES = ("relaxed", "switch")
#: First step theta of the relaxed policy update, and the smallest (halved while the residual
#: does not decrease).
RELAXATION_STEP = 0.5
RELAXATION_MIN = 1.0 / 64
#: Weight of the gradient rows of ``refine="gradient"`` against the value rows (each row
#: relative: ``|V_h - V| / (|V| + floor)``, ``|dV_h/dx_i - p_i| / (|p| + floor)``).
GRADIENT_WEIGHT = 1.0
#: Largest number of RK4 steps of a rollout.
ROLLOUT_MAX_STEPS = 2000
#: ``status`` of a :class:`PolynomialSolution`: the first is success, the others say why not.
STATUSES = ("converged", "max_iterations", "cycle", "stalled", "inaccurate", "ill-conditioned",
            "non-finite")


class ConditioningWarning(RuntimeWarning):
    """A least-squares policy evaluation was ill-conditioned (see ``condition``)."""


@dataclass(frozen=True, eq=False)
class PolynomialSolution:
    """Polynomial value function from :func:`solve_polynomial` and what the solve did.

    Shares ``value``, ``gradient``, ``feedback``, ``converged``, ``iterations``,
    ``residual``, ``residuals``, ``timings`` and ``message`` with :class:`hjb.HJBSolution`
    (the :class:`hjb.HJBResult` protocol).

    Attributes
    ----------
    coefficients : ndarray, shape (K,)
        Coefficients of ``space``'s basis (read-only).
    space : PolynomialSpace
        Box, index set, family and the anchor where V = 0 (the equilibrium, if any).
    controls : ndarray, shape (K_u, m)
        The control set; ``minimizer="exact"`` minimizes over its bounding box.
    discount : float
    equilibrium : ndarray, shape (d,), or None
        The zero-cost equilibrium (anchor of V, LQR start).
    settings : PolynomialSettings
        How the solve ran (``minimizer``, ``regularization``, ``sampling``, ``weighting``
        and ``tol`` are also properties).
    control_cost : ndarray, shape (m, m), or None
        R of the exact minimizer (read off g).
    converged : bool
        True if ``residual <= tol``.
    iterations : int
        Policy evaluations (each followed by an improvement), ``len(residuals)``.
    residual : float
        Final policy-improvement gap per unit time, ``max_j (H(x_j, u_pi) - min_u H(x_j, u))
        / max_j |V(x_j)|`` with ``H(x, u) = DV(x) . f(x, u) + g(x, u)``: zero when the policy
        is greedy for its own value.
    residuals : ndarray, shape (iterations,)
    equation_residual : float
        ``max_j |discount V(x_j) - min_u H(x_j, u)| / max_j |g(x_j, u_pi(x_j))|`` at the
        collocation points: the HJB residual of the final V (approximation included).
    fit_residuals : ndarray, shape (iterations,)
        Relative least-squares residual ``|A c - b| / |b|`` of each evaluation (weighted).
    condition : float
        Largest condition estimate (LAPACK ``trcon``, 1-norm, column-scaled) of the
        least-squares matrices over the evaluations.
    conditions : ndarray, shape (iterations,)
    points : ndarray, shape (M, d)
        Collocation points (read-only).
    policy : ndarray, shape (M, m)
        The final policy at the points (after relaxed updates of the set minimizer: the mean
        control of each point's convex combination).
    timings : Timings
        ``steps``: calls of f and g for the policy (and the control-affine split),
        ``evaluate``: assembly and least squares, ``improve``: values, gradients and the
        minimization at the points (with the calls of f and g of the set minimizer).
    message : str
    f, g : callable
    status : str
        One of ``STATUSES``: ``"converged"``, or why not: ``"max_iterations"``, ``"cycle"``
        (the set minimizer returned a policy of an earlier iteration), ``"stalled"`` (the
        residual did not decrease by 10 % in ``STALL_WINDOW`` iterations, or the policy stopped
        changing above tol), ``"inaccurate"`` (``indicator > settings.indicator_tol``),
        ``"ill-conditioned"``, ``"non-finite"``.
    indicator : float
        A-posteriori error indicator: the root mean square over ``INDICATOR_POINTS`` fresh
        points x (not the collocation points) of ``|discount V(x) - min_u H(x, u)| / (g(x,
        u_V(x)) + RELATIVE_FLOOR max g)``, the HJB residual relative to the running cost at the
        greedy control (a bound ``|r| <= eps g`` along the optimal trajectories gives
        ``|V_h - V| <= eps V`` to first order).
    indicator_max : float
        The largest of those ratios.
    collocation_coefficients : ndarray, shape (K,), or None
        With ``settings.refine="rollout"`` or ``"gradient"``: the coefficients of the policy
        iteration before the refit (read-only); None without.
    rollout_fits : ndarray, shape (rounds,)
        Relative weighted residual of each rollout refit to the simulated values (empty
        without).
    rollout_steps : int
        RK4 steps of the longest rollout (summed over the rounds).
    rollout_seconds : float
        Time of the rollouts and refits (not in ``timings``).
    """

    coefficients: np.ndarray
    space: PolynomialSpace
    controls: np.ndarray
    discount: float
    equilibrium: np.ndarray | None
    settings: PolynomialSettings
    control_cost: np.ndarray | None
    converged: bool
    iterations: int
    residual: float
    residuals: np.ndarray
    equation_residual: float
    fit_residuals: np.ndarray
    condition: float
    conditions: np.ndarray
    points: np.ndarray = field(repr=False)
    policy: np.ndarray = field(repr=False)
    timings: Timings
    message: str
    f: Callable = field(repr=False)
    g: Callable = field(repr=False)
    status: str
    indicator: float
    indicator_max: float
    collocation_coefficients: np.ndarray | None = field(repr=False)
    rollout_fits: np.ndarray = field(repr=False)
    rollout_steps: int
    rollout_seconds: float

    @property
    def minimizer(self) -> str:
        """``settings.minimizer``."""
        return self.settings.minimizer

    @property
    def regularization(self) -> float:
        """``settings.regularization``."""
        return self.settings.regularization

    @property
    def sampling(self) -> str:
        """``settings.sampling``, or ``"given"`` for points passed in the settings."""
        return "given" if isinstance(self.settings.points, tuple) else self.settings.sampling

    @property
    def weighting(self) -> str:
        """``settings.weighting``."""
        return self.settings.weighting

    @property
    def tol(self) -> float:
        """``settings.tol``."""
        return self.settings.tol

    @property
    def refine(self) -> str:
        """``settings.refine``."""
        return self.settings.refine

    @property
    def lo(self) -> np.ndarray:
        """Lower corner of the box, shape (d,)."""
        return self.space.lo

    @property
    def hi(self) -> np.ndarray:
        """Upper corner of the box, shape (d,)."""
        return self.space.hi

    @property
    def degree(self) -> int:
        return self.space.degree

    @property
    def index_set(self) -> str:
        return self.space.index_set

    @property
    def family(self) -> str:
        return self.space.family

    @property
    def size(self) -> int:
        """Number of basis functions K."""
        return self.space.size

    def _points(self, X: ArrayLike) -> np.ndarray:
        X = as_points(X)
        d = self.space.ndim
        if X.ndim == 1 and X.size == d:
            X = X[None, :]
        if X.ndim != 2 or X.shape[1] != d:
            raise ValueError(f"X must have shape (n, {d}), got {X.shape}; pass one point per row")
        if not np.all(np.isfinite(X)):
            raise ValueError("X contains NaN or inf; pass finite points")
        return np.clip(X, self.space.lo, self.space.hi)

    def value(self, X: ArrayLike) -> np.ndarray:
        """Value function at the rows of X, shape (n, d) -> (n,).

        Points outside the box are projected onto it (componentwise clipping), as in
        :meth:`hjb.HJBSolution.value`.
        """
        return self.space.evaluate(self.coefficients, self._points(X))

    def gradient(self, X: ArrayLike) -> np.ndarray:
        """Gradient of the value function, shape (n, d) -> (n, d) (at the projection onto
        the box for points outside it). For a reduced model ``v_hat(x) = v(W'x)`` the full
        gradient is ``W @ gradient(W'x)``."""
        return self.space.gradient(self.coefficients, self._points(X))

    def feedback(self, X: ArrayLike) -> np.ndarray:
        """``argmin_u { f(x, u) . DV(x) + g(x, u) }``, shape (n, d) -> (n, m).

        Over the control set (``minimizer="set"``) or exactly over its bounding box
        (``"exact"``). Points outside the box are projected onto it first.
        """
        check_solution_controls(self.controls)
        X = self._points(X)
        P = self.space.gradient(self.coefficients, X)
        if self.minimizer == "exact":
            lo_u, hi_u = self.controls.min(axis=0), self.controls.max(axis=0)
            parts = split(self.f, self.g, X, self.control_cost, scale=_steps(lo_u, hi_u), check=False)
            return parts.minimize(P, lo_u, hi_u)
        Hmin, arg = _min_over_set(self.f, self.g, X, P, self.controls)
        out = self.controls[arg].astype(float)
        out[~np.isfinite(Hmin)] = np.nan  # no minimizer where H is NaN (argmin would say 0)
        return out

    def __reduce__(self) -> tuple:
        """Pickle by the serialization of :func:`hjb.save`, with ``f`` and ``g`` as they are."""
        from .io import reduce_solution

        return reduce_solution(self)


def basis_size(d: int, degree: int, index_set: str = "total") -> int:
    """Number of multi-indices of :func:`hjb.polyspace.multi_indices` without building them:
    ``binom(d + degree, d)`` (total), or the d-tuples with ``prod(a_i + 1) <= degree + 1``."""
    if index_set == "total":
        return math.comb(d + degree, d)
    memo: dict[tuple[int, int], int] = {}

    def count(k: int, n: int) -> int:  # k-tuples of a_i >= 0 with prod(a_i + 1) <= n
        if k == 0:
            return 1
        if (k, n) not in memo:
            total, j = 0, 1
            while j <= n:  # blocks of equal n // j
                q = n // j
                j2 = n // q
                total += (j2 - j + 1) * count(k - 1, q)
                j = j2 + 1
            memo[k, n] = total
        return memo[k, n]

    return count(d, degree + 1)


def _check_size(d: int, degree: object, index_set: str, points: object, memory_limit: float) -> None:
    """Refuse, with the estimate, a space whose least squares exceed ``memory_limit`` (before
    the multi-indices or any table are allocated)."""
    if isinstance(degree, bool) or not isinstance(degree, (int, np.integer)) or degree < 1 or d < 1:
        return  # PolynomialSpace.create raises the argument's error
    K = basis_size(int(d), int(degree), index_set)
    M = OVERSAMPLING * K if points is None or isinstance(points, bool) or not isinstance(points, (int, np.integer)) \
        else max(int(points), K)
    need = 2.0 * (M + K) * (K + 1) * 8 + 16.0 * K * d  # least squares and the indices
    if need > memory_limit:
        raise ValueError(
            f"degree={degree} with index_set={index_set!r} in dimension {d} has K={K:.4g} basis "
            f"functions; {M:.4g} points x K need about {need / 1e9:.3g} GB (memory_limit="
            f"{memory_limit / 1e9:.1f} GB); lower the degree, use index_set='hyperbolic', fewer "
            "points, or a larger memory_limit")


def _steps(lo_u: np.ndarray, hi_u: np.ndarray) -> np.ndarray:
    """Control step per component for :func:`hjb.affine.split` (half the box width)."""
    w = 0.5 * (hi_u - lo_u)
    return np.where(w > 0, w, 1.0)


def _min_over_set(f, g, X, P, controls) -> tuple[np.ndarray, np.ndarray]:
    """``min_k DV . f(x, u_k) + g(x, u_k)`` and its argmin at the rows of X (n, d)."""
    n, K = X.shape[0], controls.shape[0]
    Hmin = np.empty(n)
    arg = np.empty(n, dtype=np.int64)
    rows = max(1, PAIRS_PER_CHUNK // K)
    for s in range(0, n, rows):
        Xs, Ps = X[s:s + rows], P[s:s + rows]
        r = Xs.shape[0]
        XX = np.repeat(Xs, K, axis=0)
        UU = np.tile(controls, (r, 1))
        H = (np.einsum("nkd,nd->nk", call_f(f, XX, UU).reshape(r, K, -1), Ps)
             + call_g(g, XX, UU).reshape(r, K))
        arg[s:s + r] = np.argmin(H, axis=1)
        Hmin[s:s + r] = H[np.arange(r), arg[s:s + r]]
        Hmin[s:s + r][np.isnan(H).any(axis=1)] = np.nan  # a NaN entry: no valid argmin
    return Hmin, arg


def _least_squares(A: np.ndarray, b: np.ndarray, regularization: float, space: PolynomialSpace):
    """``min |A c - b|^2 + regularization^2 |S c|^2`` (S: the column norms of A); A is overwritten.

    Columns are scaled to unit norm. Normal equations (Cholesky, one step of iterative
    refinement) while the squared condition estimate is at most ``NORMAL_CONDITION_LIMIT``
    (about 3-4x faster than QR at K = 3000), else Householder QR of ``[A b]``. The estimate
    is LAPACK's ``trcon`` (1-norm) of the triangular factor R (Cholesky or QR: the same R).

    Returns ``(c, condition estimate of the scaled A, relative residual)``; raises
    ValueError if the problem is singular.
    """
    M, K = A.shape
    norms = np.sqrt(np.einsum("ij,ij->j", A, A))
    zero = np.flatnonzero(~(norms > 0))
    if zero.size:
        raise ValueError(
            f"the collocation least-squares problem is singular: {zero.size} of {K} basis "
            f"functions (e.g. multi-index {space.indices[zero[0]].tolist()}) vanish in "
            "lambda phi - Dphi . f at every point (f = 0 there and discount 0?); check f, pass "
            "a positive discount, other points, or a smaller space"
        )
    A /= norms
    G = A.T @ A
    G[np.diag_indices(K)] += regularization**2
    try:
        chol = sla.cho_factor(G, lower=False, check_finite=False)
    except np.linalg.LinAlgError:
        rcond = 0.0
    else:
        # The Cholesky factor is the R of a QR of A: the same condition estimate as below.
        rcond, _ = dtrcon(np.triu(chol[0]))
    if rcond**2 >= 1.0 / NORMAL_CONDITION_LIMIT:
        y = sla.cho_solve(chol, A.T @ b, check_finite=False)
        r = b - A @ y
        if regularization > 0:
            y += sla.cho_solve(chol, A.T @ r - regularization**2 * y, check_finite=False)
        else:
            y += sla.cho_solve(chol, A.T @ r, check_finite=False)
        condition = 1.0 / rcond
    else:
        del G
        rows = M + (K if regularization > 0 else 0)
        aug = np.zeros((rows, K + 1))
        aug[:M, :K] = A
        aug[:M, K] = b
        if regularization > 0:
            aug[M:, :K] = regularization * np.eye(K)
        R = sla.qr(aug, mode="r", overwrite_a=True, check_finite=False)[0]
        del aug
        Rk = np.ascontiguousarray(R[:K, :K])
        rcond, _ = dtrcon(Rk)
        if not rcond > 50 * K * np.finfo(float).eps:
            raise ValueError(
                f"the collocation least-squares problem is singular (condition estimate "
                f"{1 / max(rcond, 1e-300):.1e}) with {K} basis functions and {M} points; pass "
                "more points, a lower degree, a positive regularization, or points spread over "
                "the box"
            )
        y = sla.solve_triangular(Rk, R[:K, K], check_finite=False)
        condition = 1.0 / rcond
    bn = float(np.linalg.norm(b))
    res = float(np.linalg.norm(A @ y - b))
    return y / norms, condition, res / bn if bn > 0 else res


def _collocation(lo: np.ndarray, hi: np.ndarray, M: int, sampling: str) -> np.ndarray:
    from scipy.stats import qmc  # here: importing scipy.stats costs about 1 s

    d = lo.size
    engine = qmc.Halton(d, scramble=True, seed=0) if sampling == "halton" else \
        qmc.Sobol(d, scramble=True, seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # Sobol: "balance properties" for M != 2^k
        T = engine.random(M)
    return lo + T * (hi - lo)


def _check_number(name, value, *, allow_zero=False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    v = float(value)
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name}={value!r} must be finite and {'>= 0' if allow_zero else '> 0'}")
    return v


class _Progress:
    def __init__(self, enabled: bool, t0: float):
        self.enabled, self.t0 = enabled, t0

    def __call__(self, k: int, residual: float, condition: float, fit: float) -> None:
        now = time.perf_counter() - self.t0
        if self.enabled and now >= _PROGRESS_AFTER:
            what = "rollout refit" if residual != residual else f"residual {residual:.3e}"
            print(f"hjb.solve_polynomial: iteration {k}, {what}, condition "
                  f"{condition:.2e}, fit {fit:.2e}, elapsed {now:.1f} s", file=sys.stderr, flush=True)


def solve_polynomial(
    f: Callable[[np.ndarray, np.ndarray], np.ndarray],
    g: Callable[[np.ndarray, np.ndarray], np.ndarray],
    box: tuple[ArrayLike, ArrayLike],
    controls: ArrayLike,
    *,
    discount: float,
    equilibrium: ArrayLike | None = None,
    settings: PolynomialSettings = PolynomialSettings(),
) -> PolynomialSolution:
    """Solve the discounted infinite-horizon HJB with a polynomial value function.

    Policy iteration: each evaluation solves ``discount V - DV . f(x, u_pi) = g(x, u_pi)``
    for the coefficients of V by least squares at collocation points; each improvement takes
    ``u_pi(x) = argmin_u { DV(x) . f(x, u) + g(x, u) }`` at the points. The arguments are
    the problem; the space, the points and the iteration are ``settings``.

    Parameters
    ----------
    f : callable
        Dynamics, vectorized: ``f(X, U) -> (n, d)`` for X of shape (n, d), U of shape (n, m).
    g : callable
        Running cost, vectorized: ``g(X, U) -> (n,)``.
    box : (lo, hi), each array_like of shape (d,)
        The box (e.g. ``reduction.reduced_box(basis, a)``).
    controls : array_like, shape (K_u, m)
        Discrete control set; ``settings.minimizer="exact"`` uses its bounding box
        ``[controls.min(0), controls.max(0)]``.
    discount : float
        lambda >= 0. For 0, ``equilibrium`` must be a zero-cost equilibrium in the box:
        V = 0 is imposed there and the initial policy must stabilize it.
    equilibrium : array_like, shape (d,), optional
        Zero-cost equilibrium (default: the origin, when it is one): V = 0 is imposed there
        (the basis vanishes at it; exact for g >= 0), and it is the point of the LQR
        initial policy. Required in the box for discount 0.
    settings : PolynomialSettings, default PolynomialSettings()
        :class:`hjb.PolynomialSettings`: degree, index set and family of the space, the
        collocation points, sampling and weighting, regularization, the minimizer,
        tolerance and iteration limit, memory limit, progress, initial policy. With
        ``minimizer="exact"`` the constant R of ``u'Ru`` in g is read off g by second
        differences in u (exact for a g quadratic in u) and f and g are checked to have
        that structure at the points.

    Returns
    -------
    PolynomialSolution

    Raises
    ------
    ValueError, TypeError
        Invalid arguments; f, g of the wrong shape or non-finite; ``minimizer="exact"`` for a
        problem that is not control-affine with quadratic control cost; fewer points than
        basis functions; a singular least-squares problem.

    Warns
    -----
    ConvergenceWarning
        The tolerance was not met: within ``max_iterations``, or the policy iteration cycled
        or stalled (detected and stopped), or the indicator exceeds ``indicator_tol``; the
        message names the phase and the reason (``converged`` is False, ``status`` says why).
    ConditioningWarning
        A least-squares condition estimate exceeded ``CONDITION_LIMIT`` (``converged`` is
        False and the message says so).
    """
    t0 = time.perf_counter()
    t_steps = 0.0
    if not callable(f) or not callable(g):
        raise TypeError(f"f and g must be callables (X, U) -> array, got {type(f).__name__} "
                        f"and {type(g).__name__}")
    if not isinstance(settings, PolynomialSettings):
        raise TypeError(f"settings must be an hjb.PolynomialSettings, got {type(settings).__name__} "
                        "(hjb.GridSettings go to hjb.solve)")
    lo, hi = _box(box)
    controls = as_control_set(controls)
    m = controls.shape[1]
    discount = _check_number("discount", discount, allow_zero=True)
    degree, index_set, family = settings.degree, settings.index_set, settings.family
    sampling, weighting, minimizer = settings.sampling, settings.weighting, settings.minimizer
    regularization, tol, memory_limit = settings.regularization, settings.tol, settings.memory_limit
    max_iterations, progress = settings.max_iterations, settings.progress
    initial_policy = settings.initial_policy
    indicator_tol = settings.indicator_tol
    points = settings.points if not isinstance(settings.points, tuple) else np.array(settings.points)
    R = None
    if minimizer == "exact":
        R = check_control_cost(control_cost_of(g, lo, hi, controls), m,
                               name="the control cost R read off g")
    lo_u, hi_u = controls.min(axis=0), controls.max(axis=0)
    spacing = None
    if settings.refine != "none" and settings.rollout_controls == "box" and minimizer == "set":
        axes = [np.unique(controls[:, i]) for i in range(m)]
        if min(a.size for a in axes) < 3 or int(np.prod([a.size for a in axes])) != controls.shape[0]:
            raise ValueError(
                f"settings.rollout_controls='box' needs a product control set with >= 3 values "
                f"per component, got {controls.shape[0]} controls with "
                f"{[a.size for a in axes]} distinct values per component; build it with "
                "hjb.control_grid or use rollout_controls='set'")
        spacing = np.array([np.diff(a).min() for a in axes])
    _check_size(np.size(lo), degree, index_set, points, memory_limit)  # before building the basis
    # The box (validated by the space; the anchor is set below once the equilibrium is known).
    probe = PolynomialSpace.create(lo, hi, degree, index_set=index_set, family=family)
    lo, hi, d = probe.lo, probe.hi, probe.ndim

    # Equilibrium and the space (anchored at it for discount 0).
    ts = time.perf_counter()
    eq_state, eq_control = _equilibrium(f, g, lo, hi, controls, R, equilibrium, discount)
    t_steps += time.perf_counter() - ts
    space = probe if eq_state is None else PolynomialSpace.create(
        lo, hi, degree, index_set=index_set, family=family, anchor=eq_state)
    K = space.size

    if points is None or isinstance(points, (int, np.integer)) and not isinstance(points, bool):
        M = OVERSAMPLING * K if points is None else int(points)
        if M < K:
            raise ValueError(f"points={M} is fewer than the {K} basis functions; pass at least "
                             f"{K} (default {OVERSAMPLING * K}) or a lower degree")
        need = 2 * (M + K) * (K + 1) * 8
        if need > memory_limit:
            raise ValueError(
                f"{M} points x {K} basis functions need about {need / 1e9:.1f} GB "
                f"(memory_limit={memory_limit / 1e9:.1f} GB); lower the degree, use "
                "index_set='hyperbolic', fewer points, or a larger memory_limit"
            )
        X = _collocation(lo, hi, M, sampling)
    else:
        X = np.array(points, dtype=float)
        if X.ndim != 2 or X.shape[1] != d or not np.all(np.isfinite(X)):
            raise ValueError(f"points must be an int or a finite array of shape (M, {d}), got "
                             f"shape {X.shape}")
        if np.any(X < lo - 1e-12 * (hi - lo)) or np.any(X > hi + 1e-12 * (hi - lo)):
            raise ValueError("points must lie inside the box [lo, hi]")
        if X.shape[0] < K:
            raise ValueError(f"points has {X.shape[0]} rows, fewer than the {K} basis functions")
        sampling = "given"
    X.flags.writeable = False
    M = X.shape[0]

    ts = time.perf_counter()
    parts: AffineSplit | None = None
    if minimizer == "exact":
        parts = split(f, g, X, R, scale=_steps(lo_u, hi_u), check=True)
    U, start = _initial_policy(f, g, X, controls, parts, (lo_u, hi_u), (eq_state, eq_control),
                               discount, initial_policy, (lo, hi))
    t_steps += time.perf_counter() - ts
    report = _Progress(progress, t0)
    setup = time.perf_counter() - t0 - t_steps

    residuals, fits, conds = [], [], []
    t_eval = t_imp = 0.0
    c = np.zeros(K)
    note = ""
    stop = ""  # "cycle" or "stalled", detected below
    seen: dict[bytes, int] = {}  # set minimizer: policy (control indices) -> its evaluation
    if parts is None:
        seen[snap(controls, U).astype(np.int32).tobytes()] = 1
    equation = np.inf
    theta = 1.0  # step of the relaxed policy update (1: plain switches)
    relaxed_from = 0  # the iteration whose cycle started the relaxed updates (0: none)
    mixed = None  # relaxed policy: (F, G) at the points, convex combinations over the set
    for k in range(1, max_iterations + 1):
        ts = time.perf_counter()
        if mixed is not None:
            F, G = mixed
        elif parts is not None:
            F, G = parts.f(U), parts.g(U)
        else:
            F, G = call_f(f, X, U), call_g(g, X, U)
        t_steps += time.perf_counter() - ts
        te = time.perf_counter()
        A = space.transport(X, F, discount)
        if weighting == "relative":
            w = 1.0 / (np.abs(G) + RELATIVE_FLOOR * max(float(np.abs(G).max()), 1e-300))
            A *= w[:, None]
            c_new, cond, fit = _least_squares(A, G * w, regularization, space)
        else:
            c_new, cond, fit = _least_squares(A, G, regularization, space)
        del A
        t_eval += time.perf_counter() - te
        if not np.all(np.isfinite(c_new)):
            note = f"policy evaluation {k} returned non-finite coefficients"
            break
        c = c_new
        conds.append(cond)
        fits.append(fit)
        ti = time.perf_counter()
        V = space.evaluate(c, X)
        P = space.gradient(c, X)
        Hpi = (P * F).sum(axis=1) + G
        if parts is not None:
            U_new = parts.minimize(P, lo_u, hi_u)
            Hmin = (P * parts.f(U_new)).sum(axis=1) + parts.g(U_new)
        else:
            Hmin, arg = _min_over_set(f, g, X, P, controls)
            U_new = controls[arg]
        t_imp += time.perf_counter() - ti
        scale = max(float(np.abs(V).max()), 1e-300)
        res = float(max((Hpi - Hmin).max(), 0.0)) / scale
        equation = float(np.abs(discount * V - Hmin).max()) / max(float(np.abs(G).max()), 1e-300)
        residuals.append(res)
        report(k, res, cond, fit)
        if res <= tol:
            break
        if parts is None:
            # Switch only where strictly better, so ties cannot make the policy cycle.
            better = Hmin < Hpi - 1e-12 * scale
            if not better.any():
                stop = (f"stalled: policy improvement {k} changes no control although the "
                        f"residual {res:.2e} > tol {tol:.1e}")
                break
            if mixed is None:
                U_switch = np.where(better[:, None], U_new, U)
                key = snap(controls, U_switch).astype(np.int32).tobytes()
                if key in seen:
                    j = seen[key]
                    cycle = (f"policy improvement {k} returns the policy evaluated at iteration "
                             f"{j} (period {k + 1 - j}; residuals since "
                             f"{', '.join(f'{r:.2e}' for r in residuals[j - 1:])})")
                    if settings.policy_update == "switch":
                        stop = "cycle: " + cycle
                        break
                    # Relaxed controls from here: same value function (min over the convex hull
                    # of {(f, g)(x, u_k)} = min over the set), and a step theta < 1 damps the cycle.
                    relaxed_from, theta = k, RELAXATION_STEP
                    mixed = (F.copy(), G.copy())
                else:
                    seen[key] = k + 1
                    U = U_switch
            if mixed is not None:
                if k > relaxed_from and res >= residuals[-2]:
                    theta = max(0.5 * theta, RELAXATION_MIN)  # no decrease: a shorter step
                ts = time.perf_counter()
                F_new, G_new = call_f(f, X, U_new), call_g(g, X, U_new)
                t_steps += time.perf_counter() - ts
                step = np.where(better, theta, 0.0)
                mixed = (F + step[:, None] * (F_new - F), G + step * (G_new - G))
                U = U + step[:, None] * (U_new - U)  # the mean control (reported as the policy)
        else:
            U = U_new
        if k > STALL_WINDOW and min(residuals[-STALL_WINDOW:]) > 0.9 * min(residuals[:-STALL_WINDOW]):
            stop = (f"stalled: the residual did not decrease by 10 % in the last {STALL_WINDOW} "
                    f"policy evaluations (smallest {min(residuals):.2e}, last {res:.2e})")
            break

    residual = residuals[-1] if residuals else np.inf
    n_eval = len(conds)
    rollout_fits, rollout_steps, t_roll = [], 0, 0.0
    c_collocation = None
    if settings.refine != "none" and not note:
        c_collocation = np.array(c)
        tr = time.perf_counter()
        c, U, rollout_steps, note = _refine_by_rollouts(
            (f, g, parts), space, c, (X, U), (controls, R, lo_u, hi_u, spacing), discount,
            eq_state, settings, (conds, rollout_fits), report)
        t_roll = time.perf_counter() - tr
    condition = max(conds) if conds else np.inf
    ill = condition > CONDITION_LIMIT
    ti = time.perf_counter()
    indicator, indicator_max = _indicator(f, g, space, c, controls, R, lo_u, hi_u, discount)
    t_imp += time.perf_counter() - ti
    inaccurate = indicator_tol is not None and not indicator <= indicator_tol
    converged = residual <= tol and not ill and not note and not stop and not inaccurate
    how = (f"policy iteration from {start}, {minimizer} minimizer, {K} {index_set}-degree-{degree} "
           f"{family} functions, {M} {sampling} points: {n_eval} evaluations, "
           + (f"{len(rollout_fits)} rollout refits ({rollout_steps} RK4 steps, {t_roll:.1f} s), "
              if rollout_fits else "") + f"condition "
           f"<= {condition:.1e}, HJB residual {equation:.1e} (collocation points), indicator "
           f"{indicator:.1e} (rms, {INDICATOR_POINTS} fresh points; max {indicator_max:.1e})")
    if note:
        status = "non-finite"
    elif stop:
        status = stop.split(":")[0]
    elif residual > tol:
        status = "max_iterations"
    elif ill:
        status = "ill-conditioned"
    elif inaccurate:
        status = "inaccurate"
    else:
        status = "converged"
    if converged:
        message = f"converged: {how}; residual {residual:.2e} <= tol {tol:.1e}"
    else:
        reasons = []
        if note:
            reasons.append(note)
        if stop:
            reasons.append(f"policy iteration {stop}")
        elif residual > tol:
            reasons.append(f"policy iteration: residual {residual:.2e} > tol {tol:.1e} after "
                           f"max_iterations={max_iterations}")
        if ill:
            reasons.append(f"policy evaluation: ill-conditioned least squares (condition "
                           f"estimate {condition:.1e} > {CONDITION_LIMIT:.0e}): pass more points, "
                           "a lower degree or a positive regularization")
        if inaccurate:
            reasons.append(f"a-posteriori check: indicator {indicator:.2e} > indicator_tol "
                           f"{indicator_tol:.1e} (raise the degree or the points)")
        message = f"not converged ({status}): {how}; " + "; ".join(reasons)
        if ill:
            warnings.warn(message, ConditioningWarning, stacklevel=2)
        if residual > tol or note or stop or inaccurate:
            hint = ("; increase max_iterations or check the problem" if status == "max_iterations"
                    else "")
            warnings.warn(message + hint, ConvergenceWarning, stacklevel=2)
    total = time.perf_counter() - t0
    arrays = dict(coefficients=np.array(c), residuals=np.array(residuals, dtype=float),
                  fit_residuals=np.array(fits, dtype=float), conditions=np.array(conds, dtype=float),
                  policy=np.array(U, dtype=float), controls=controls.copy(),
                  rollout_fits=np.array(rollout_fits, dtype=float))
    if c_collocation is not None:
        arrays["collocation_coefficients"] = c_collocation
    for a in arrays.values():
        a.flags.writeable = False
    return PolynomialSolution(
        space=space, discount=discount, equilibrium=eq_state, settings=settings, control_cost=R,
        converged=converged, iterations=len(residuals), residual=float(residual),
        equation_residual=float(equation), condition=float(condition), points=X,
        timings=Timings(setup=setup, steps=t_steps, improve=t_imp, evaluate=t_eval, total=total),
        message=message, f=f, g=g, status=status, indicator=float(indicator),
        indicator_max=float(indicator_max), rollout_steps=int(rollout_steps),
        rollout_seconds=float(t_roll), **dict({"collocation_coefficients": None}, **arrays),
    )


def _refine_by_rollouts(problem, space, c, state, control_data, discount, eq_state, settings,
                        records, report):
    """``settings.rollout_rounds`` rounds of: simulate the greedy closed loop of V from the
    collocation points (:func:`_rollout`; ``refine="gradient"``: from the first
    ``rollout_points`` of them, with the gradient of the cost), refit V to the simulated values
    (and gradients) by weighted least squares. Appends the condition estimates and fits to
    ``records``; returns ``(c, U at the points, RK4 steps, note)`` (note: non-empty if a refit
    failed)."""
    (f, g, parts), (X, U), (controls, R, lo_u, hi_u, spacing) = problem, state, control_data
    conds, fits = records
    lo, hi = space.lo, space.hi
    d = space.ndim
    x0 = eq_state if eq_state is not None else 0.5 * (lo + hi)
    F = parts.f(U) if parts is not None else call_f(f, X, U)
    dist = np.linalg.norm(X - x0[None, :], axis=1)
    rate = float(np.max(np.linalg.norm(F, axis=1)
                        / np.maximum(dist, 1e-12 * np.abs(hi - lo).max())))
    dt = settings.rollout_step if settings.rollout_step is not None else 0.5 / max(rate, 1e-300)
    with_gradient = settings.refine == "gradient"
    n0 = rollout_start_count(X.shape[0], space.size, d, settings)
    X0 = X[:n0]
    Phi = space.basis_values(X0)
    if with_gradient:
        E = np.zeros_like(X0)
        D = []  # d phi / d x_i at the start points, each (n0, K)
        for i in range(d):
            E[:, i] = -1.0
            D.append(space.transport(X0, E, 0.0))
            E[:, i] = 0.0
    steps, note = 0, ""
    for _ in range(settings.rollout_rounds):
        out = _rollout((f, g), space, c, X0, (controls, R, lo_u, hi_u, spacing), discount,
                       (dt, settings.rollout_tol), sensitivities=with_gradient)
        Vr, n = out[0], out[-1]
        steps += n
        if settings.weighting == "relative":
            w = 1.0 / (np.abs(Vr) + RELATIVE_FLOOR * max(float(np.abs(Vr).max()), 1e-300))
        else:
            w = np.ones_like(Vr)
        if with_gradient:
            Pr = out[1]
            norm = np.linalg.norm(Pr, axis=1)
            wg = GRADIENT_WEIGHT * (1.0 / (norm + RELATIVE_FLOOR * max(float(norm.max()), 1e-300))
                                    if settings.weighting == "relative" else np.ones_like(norm))
            A = np.concatenate([Phi * w[:, None]] + [Di * wg[:, None] for Di in D])
            b = np.concatenate([Vr * w] + [Pr[:, i] * wg for i in range(d)])
        else:
            A, b = Phi * w[:, None], Vr * w
        c_new, cond, fit = _least_squares(A, b, settings.regularization, space)
        del A
        if not np.all(np.isfinite(c_new)):
            note = "rollout refit: the least squares returned non-finite coefficients"
            break
        c = c_new
        conds.append(cond)
        fits.append(fit)
        report(len(conds), float("nan"), cond, fit)
    del Phi
    P = space.gradient(c, X)
    if parts is not None:
        U = parts.minimize(P, lo_u, hi_u)
    else:
        U = controls[_min_over_set(f, g, X, P, controls)[1]]
    return c, U, steps, note


def rollout_start_count(M: int, K: int, d: int, settings: PolynomialSettings) -> int:
    """Number of collocation points the rollouts start from: ``settings.rollout_points``, or
    all M for ``refine="rollout"`` and ``max(ceil(M / (1 + d)), ceil(K / (1 + d)))`` for
    ``"gradient"`` (each start gives 1 + d rows: about as many rows as the value fit), at most
    M."""
    if settings.rollout_points is not None:
        return min(int(settings.rollout_points), M)
    if settings.refine == "gradient":
        return min(M, max(math.ceil(M / (1 + d)), math.ceil(K / (1 + d))))
    return M


def _parabolic(f, g, X, P, U, h, lo_u, hi_u):
    """Refine the controls U (n, m) along each axis by the vertex of the parabola of
    ``H = P . f + g`` through ``u_i - h_i, u_i, u_i + h_i`` (within ``[lo_u, hi_u]``)."""
    U = U.copy()
    for i in range(U.shape[1]):
        c = np.clip(U[:, i], lo_u[i] + h[i], hi_u[i] - h[i])
        H = []
        for shift in (-h[i], 0.0, h[i]):
            V = U.copy()
            V[:, i] = c + shift
            H.append((P * call_f(f, X, V)).sum(axis=1) + call_g(g, X, V))
        Hm, H0, Hp = H
        curv = Hm - 2.0 * H0 + Hp
        safe = np.where(curv > 0, curv, 1.0)
        vertex = np.where(curv > 0, c - 0.5 * h[i] * (Hp - Hm) / safe,
                          c + h[i] * (np.argmin(np.stack(H), axis=0) - 1))
        U[:, i] = np.clip(np.clip(vertex, c - h[i], c + h[i]), lo_u[i], hi_u[i])
    return U


def _rollout(problem, space, c, X0, control_data, discount, stepping, *, sensitivities=False):
    """Discounted closed-loop cost of the greedy policy of V = space(c) from the rows of X0.

    RK4 with step ``dt`` on ``x' = f(x, u_V(x))``, ``J' = e^{-discount t} g(x, u_V(x))``; a
    trajectory stops when ``e^{-discount t} |V(x)| <= tail_tol J`` (then the tail is added) or
    after ``ROLLOUT_MAX_STEPS``. The feedback is evaluated at the projection onto the box.
    With ``sensitivities``, also the gradient of that cost in x0, with the control held at
    each stage (the costate p(0) of Pontryagin's principle, exact for the optimal policy, whose
    derivative drops out of the Hamiltonian): the forward variational equation ``S' = (df/dx)
    S``, ``dJ' = e^{-discount t} S' dg/dx`` (central differences of f and g in x, in the same
    RK4 stages), and the tail ``e^{-discount t} S' DV(x(t))``.
    Returns ``(J + e^{-discount t} V(x(t)), steps)``, shapes (n,) and int, or with
    ``sensitivities`` ``(values, gradients (n, d), steps)``.
    """
    (f, g), (controls, R, lo_u, hi_u, spacing), (dt, tail_tol) = problem, control_data, stepping
    lo, hi = space.lo, space.hi
    d = lo.size
    h = np.cbrt(np.finfo(float).eps) * (hi - lo)  # central differences: O(h^2) + O(eps / h)

    def rhs(x, S=None):
        xc = np.clip(x, lo, hi)
        P = space.gradient(c, xc)
        if R is not None:
            parts = split(f, g, x, R, scale=_steps(lo_u, hi_u), check=False)
            u = parts.minimize(P, lo_u, hi_u)
            Fx, Gx = parts.f(u), parts.g(u)
        else:
            _, arg = _min_over_set(f, g, x, P, controls)
            u = controls[arg]
            if spacing is not None:
                u = _parabolic(f, g, x, P, u, spacing, lo_u, hi_u)
            Fx, Gx = call_f(f, x, u), call_g(g, x, u)
        if S is None:
            return Fx, Gx
        Jf = np.empty((x.shape[0], d, d))  # df_k / dx_i
        Jg = np.empty((x.shape[0], d))
        for i in range(d):
            xp, xm = x.copy(), x.copy()
            xp[:, i] += h[i]
            xm[:, i] -= h[i]
            Jf[:, :, i] = (call_f(f, xp, u) - call_f(f, xm, u)) / (2 * h[i])
            Jg[:, i] = (call_g(g, xp, u) - call_g(g, xm, u)) / (2 * h[i])
        return Fx, Gx, np.einsum("nki,nij->nkj", Jf, S), np.einsum("ni,nij->nj", Jg, S)

    x = np.array(X0, dtype=float)
    n = x.shape[0]
    J = np.zeros(n)
    out = np.zeros(n)
    if sensitivities:
        S = np.repeat(np.eye(d)[None], n, axis=0)  # d x(t) / d x0
        dJ = np.zeros((n, d))
        grad = np.zeros((n, d))
    active = np.arange(n)
    t = 0.0
    steps = 0
    while active.size and steps < ROLLOUT_MAX_STEPS:
        xa = x[active]
        e0, eh, e1 = (np.exp(-discount * t), np.exp(-discount * (t + 0.5 * dt)),
                      np.exp(-discount * (t + dt)))
        if sensitivities:
            Sa = S[active]
            k1, j1, K1, l1 = rhs(xa, Sa)
            k2, j2, K2, l2 = rhs(xa + 0.5 * dt * k1, Sa + 0.5 * dt * K1)
            k3, j3, K3, l3 = rhs(xa + 0.5 * dt * k2, Sa + 0.5 * dt * K2)
            k4, j4, K4, l4 = rhs(xa + dt * k3, Sa + dt * K3)
            S[active] = Sa + dt / 6.0 * (K1 + 2.0 * K2 + 2.0 * K3 + K4)
            dJ[active] += dt / 6.0 * (e0 * l1 + 2.0 * eh * (l2 + l3) + e1 * l4)
        else:
            k1, j1 = rhs(xa)
            k2, j2 = rhs(xa + 0.5 * dt * k1)
            k3, j3 = rhs(xa + 0.5 * dt * k2)
            k4, j4 = rhs(xa + dt * k3)
        x[active] = xa + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        J[active] += dt / 6.0 * (e0 * j1 + 2.0 * eh * (j2 + j3) + e1 * j4)
        t += dt
        steps += 1
        xc = np.clip(x[active], lo, hi)
        tail = np.exp(-discount * t) * space.evaluate(c, xc)
        done = np.abs(tail) <= tail_tol * np.abs(J[active])
        if steps == ROLLOUT_MAX_STEPS:
            done[:] = True
        fin = active[done]
        out[fin] = J[fin] + tail[done]
        if sensitivities and fin.size:
            DV = space.gradient(c, xc[done])
            grad[fin] = dJ[fin] + np.exp(-discount * t) * np.einsum("nij,ni->nj", S[fin], DV)
        active = active[~done]
    return (out, grad, steps) if sensitivities else (out, steps)


def closed_loop_values(solution: PolynomialSolution, X0: ArrayLike, *, step: float,
                       tail_tol: float = 1e-2) -> tuple[np.ndarray, np.ndarray, int]:
    """Simulated closed-loop cost of a solution's greedy feedback from the rows of X0, and
    its gradient in the initial state (what ``refine="gradient"`` fits V and grad V to).

    RK4 with ``step`` as in the rollouts of :func:`solve_polynomial` (the feedback of
    ``solution.minimizer``; the tail ``e^{-discount t} V(x(t))`` added once it is at most
    ``tail_tol`` times the accumulated cost); the gradient by the forward variational
    equation with the control held at each stage, which is grad V at x0 when the policy is
    optimal (Pontryagin: the costate p(0)).

    Parameters
    ----------
    solution : PolynomialSolution
    X0 : array_like, shape (n, d)
    step : float
        RK4 step (> 0).
    tail_tol : float, default 1e-2

    Returns
    -------
    values : ndarray, shape (n,)
    gradients : ndarray, shape (n, d)
    steps : int
        RK4 steps of the longest trajectory.
    """
    X0 = solution._points(X0)
    step = _check_number("step", step)
    tail_tol = _check_number("tail_tol", tail_tol)
    lo_u, hi_u = solution.controls.min(axis=0), solution.controls.max(axis=0)
    R = solution.control_cost if solution.minimizer == "exact" else None
    return _rollout((solution.f, solution.g), solution.space, solution.coefficients, X0,
                    (solution.controls, R, lo_u, hi_u, None), solution.discount,
                    (step, tail_tol), sensitivities=True)


def error_indicator(solution: PolynomialSolution) -> tuple[float, float]:
    """The a-posteriori indicator of a solution's coefficients: ``(rms, max)`` over
    ``INDICATOR_POINTS`` fresh points of ``|discount V - min_u H| / (g + RELATIVE_FLOOR max
    g)`` (as ``solution.indicator``, ``solution.indicator_max``; recomputed, so it also checks
    coefficients changed with ``dataclasses.replace``)."""
    lo_u, hi_u = solution.controls.min(axis=0), solution.controls.max(axis=0)
    R = solution.control_cost if solution.minimizer == "exact" else None
    return _indicator(solution.f, solution.g, solution.space, solution.coefficients,
                      solution.controls, R, lo_u, hi_u, solution.discount)


def _indicator(f, g, space, c, controls, R, lo_u, hi_u, discount) -> tuple[float, float]:
    """RMS and max over fresh points of ``|discount V - min_u H| / (g(x, u_V) + floor max g)``."""
    from scipy.stats import qmc

    T = qmc.Halton(space.ndim, scramble=True, seed=1).random(INDICATOR_POINTS)
    X = space.lo + T * (space.hi - space.lo)
    V, P = space.evaluate(c, X), space.gradient(c, X)
    if R is not None:
        parts = split(f, g, X, R, scale=_steps(lo_u, hi_u), check=False)
        U = parts.minimize(P, lo_u, hi_u)
        G = parts.g(U)
        Hmin = (P * parts.f(U)).sum(axis=1) + G
    else:
        Hmin, arg = _min_over_set(f, g, X, P, controls)
        G = call_g(g, X, controls[arg])
    ratio = np.abs(discount * V - Hmin) / (np.abs(G) + RELATIVE_FLOOR * max(float(np.abs(G).max()), 1e-300))
    if not np.all(np.isfinite(ratio)):
        return np.inf, np.inf
    return float(np.sqrt(np.mean(ratio**2))), float(ratio.max())


def _box(box: Any) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)`` of ``box`` as float vectors (the space validates them further)."""
    if not (isinstance(box, (tuple, list)) and len(box) == 2):
        raise TypeError(f"box must be a pair (lo, hi) of arrays of shape (d,), got "
                        f"{type(box).__name__}" + (f" of length {len(box)}" if hasattr(box, "__len__") else ""))
    lo, hi = (real_array(name, v).reshape(-1) for name, v in zip(("box[0] (lo)", "box[1] (hi)"), box))
    return lo, hi


def control_cost_of(g: Callable, lo: ArrayLike, hi: ArrayLike, controls: np.ndarray) -> np.ndarray:
    """The constant R of ``g(x, u) = g0(x) + s(x)'u + u'Ru``, read off g by second differences.

    ``g(x, u0 + h_j e_j + h_k e_k) - g(x, u0 + h_j e_j) - g(x, u0 + h_k e_k) + g(x, u0) =
    2 h_j h_k R_jk`` for any x and u0 (exact for g quadratic in u, up to rounding); taken at
    16 quasi-random points of the box with u0 the centre of the controls' bounding box and
    h the half widths, and the median over the points. Whether g really has this form is
    checked afterwards, at the collocation points (:func:`hjb.affine.split`).

    Returns
    -------
    ndarray, shape (m, m)
    """
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    lo_u, hi_u = controls.min(axis=0), controls.max(axis=0)
    m = controls.shape[1]
    u0, h = 0.5 * (lo_u + hi_u), _steps(lo_u, hi_u)
    X = _collocation(lo, hi, 16, "halton")
    n = X.shape[0]

    def G(shift: np.ndarray) -> np.ndarray:
        return call_g(g, X, np.repeat((u0 + shift)[None, :], n, axis=0))

    g00 = G(np.zeros(m))
    one = [G(h[j] * np.eye(m)[j]) for j in range(m)]
    R = np.empty((m, m))
    for j in range(m):
        for k in range(j, m):
            both = G(h[j] * np.eye(m)[j] + h[k] * np.eye(m)[k])
            R[j, k] = R[k, j] = float(np.median(both - one[j] - one[k] + g00)) / (2 * h[j] * h[k])
    return R


def _scales(f, g, lo, hi, controls):
    """Scales of |f| and |g| from 64 quasi-random points and up to 16 controls."""
    X = _collocation(lo, hi, 64, "halton")
    C = controls[np.unique(np.linspace(0, controls.shape[0] - 1, 16).astype(np.int64))]
    XX, UU = np.repeat(X, C.shape[0], axis=0), np.tile(C, (X.shape[0], 1))
    return (max(float(np.abs(call_f(f, XX, UU)).max()), 1e-300),
            max(float(np.abs(call_g(g, XX, UU)).max()), 1e-300))


def _equilibrium(f, g, lo, hi, controls, R, equilibrium, discount):
    """The zero-cost equilibrium ``(state, control)`` or ``(None, None)``; required for discount 0."""
    explicit = equilibrium is not None
    x = np.zeros(lo.size) if not explicit else np.asarray(equilibrium, dtype=float).reshape(-1)
    where = "equilibrium" if explicit else "the default equilibrium (the origin)"
    if x.size != lo.size:
        raise ValueError(f"equilibrium must be a state of shape ({lo.size},), got shape "
                         f"{np.shape(equilibrium)}; pass one entry per state dimension")
    if not np.all(np.isfinite(x)):
        raise ValueError(f"equilibrium must be finite, got {x.tolist()}; pass the zero-cost "
                         "equilibrium state (or omit it for the origin)")
    if np.any(x < lo) or np.any(x > hi):
        if discount == 0 or explicit:
            raise ValueError(f"{where} {x.tolist()} lies outside the box lo={lo.tolist()}, "
                             f"hi={hi.tolist()}; discount=0 needs it inside: pass equilibrium=")
        return None, None
    f_scale, g_scale = _scales(f, g, lo, hi, controls)
    if R is not None:
        lo_u, hi_u = controls.min(axis=0), controls.max(axis=0)
        parts = split(f, g, x[None, :], R, scale=_steps(lo_u, hi_u), check=False)
        cand = parts.minimize(np.zeros((1, lo.size)), lo_u, hi_u)  # argmin_u g(x, u)
    else:
        cand = controls
    X = np.repeat(x[None, :], cand.shape[0], axis=0)
    F = np.abs(call_f(f, X, cand)).max(axis=1)
    G = np.abs(call_g(g, X, cand))
    ok = np.flatnonzero((F <= 1e-9 * f_scale) & (G <= 1e-9 * g_scale))
    if ok.size == 0:
        if discount == 0 or explicit:
            raise ValueError(
                f"{where} {x.tolist()} is not a zero-cost equilibrium (min |f(x, u)| = "
                f"{F.min():.3g}, min g(x, u) = {G.min():.3g} over the candidate controls); "
                "discount=0 needs f = 0 and g = 0 there: pass equilibrium= or a positive discount"
            )
        return None, None
    j = int(ok[np.argmin(G[ok])])
    return x, cand[j].copy()


def _initial_policy(f, g, X, controls, parts, control_box, equilibrium, discount, initial_policy,
                    box):
    """Controls at the points to start with, and a note for the message."""
    (lo_u, hi_u), (eq_state, eq_control), (lo, hi) = control_box, equilibrium, box
    M, m = X.shape[0], controls.shape[1]

    def admissible(U):
        if parts is not None:
            return np.clip(U, lo_u, hi_u)
        return controls[snap(controls, U)]

    if initial_policy is not None:
        U = np.asarray(initial_policy(X), dtype=float)
        if U.ndim == 1 and m == 1:
            U = U[:, None]
        if U.shape != (M, m) or not np.all(np.isfinite(U)):
            bad = "" if U.shape != (M, m) else f" with {int(np.sum(~np.isfinite(U)))} non-finite entries"
            raise ValueError(f"initial_policy(X) must return finite controls of shape ({M}, {m}) "
                             f"for X of shape {X.shape}, got shape {U.shape}{bad}")
        return admissible(U), "the given initial policy"
    reason = "no zero-cost equilibrium"
    if eq_state is not None:
        span = hi_u - lo_u
        hu = 1e-4 * np.where(span > 0, span, 1.0)
        try:
            A, B, Q, Rl, S = linearize(f, g, eq_state, eq_control, hx=1e-4 * (hi - lo), hu=hu)
            K = lqr_gain(A, B, Q, Rl, S, discount=discount)
        except ValueError as err:
            reason = f"no LQR policy at {eq_state.tolist()}: {err}"
        else:
            U = eq_control[None, :] - (X - eq_state[None, :]) @ K.T
            how = "clipped to the box" if parts is not None else "snapped to the set"
            return admissible(U), f"the LQR policy of the linearization, {how}"
    if discount == 0:
        raise ValueError(f"discount=0 needs a stabilizing initial policy and there is {reason}; "
                         "pass initial_policy=")
    if parts is not None:
        return parts.minimize(np.zeros_like(X), lo_u, hi_u), f"the greedy policy argmin_u g ({reason})"
    _, arg = _min_over_set(f, g, X, np.zeros_like(X), controls)
    return controls[arg], f"the greedy policy argmin_u g ({reason})"
