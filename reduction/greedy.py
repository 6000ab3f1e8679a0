"""Greedy multi-point Riccati basis: linearize where an error indicator is largest.

The Riccati basis (:func:`reduction.riccati_basis`) sees the problem only through its
linearization at the set point. Far from it (a large initial state of Allen-Cahn or
Burgers) the value function bends, and the directions that matter there can differ. The
greedy loop of :func:`greedy_riccati_basis` starts from the one-point basis and repeatedly

1. evaluates an error indicator at every candidate state (a training set: snapshots of
   uncontrolled and closed-loop runs, or states given by the user) with the current basis;
2. linearizes the full model at the untried candidate where it is largest and solves that
   point's ARE (discount shift ``A - (lambda/2) I`` as everywhere);
3. adds the point's weighted factor ``Psi diag(sqrt(s))`` of ``P = Psi diag(s) Psi'`` to the
   union of the factors of the points taken so far and compresses the union by an SVD: its
   left singular vectors are the eigenvectors of ``sum_i c_i^2 P_i``, so the directions a new
   point shares with the others add up and those it does not have enter with its own
   eigenvalues (orthogonalized against the rest); the squared singular values rank them;
4. keeps the point if the mean indicator over the candidates falls (``acceptance='improve'``,
   the default) or always (``'always'``).

Linearizing at a state that is not an equilibrium gives an affine model
``f(x + d, u) ~ f0 + A d + B (u - u0)`` with ``f0 = f(x, u0) != 0``; the ARE uses only
``A, B`` and the cost's quadratic part ``Q, R, S`` there (the drift ``f0`` shifts the LQ
problem's optimum but not its curvature ``P``). At a point where ``(A - (lambda/2) I, B)`` is
not stabilizable, or the ARE has no stabilizing solution, the point is skipped and the loop
goes on with the next candidate; ``basis.info['skipped']`` says which and why.

An *indicator* is a callable ``indicator(problem, basis, candidates) -> values`` (shape (N,),
larger is worse), or ``-> (values, info)`` with a mapping of diagnostics. The built-in one
(``indicator='lqr_residual'``, :class:`LQRResidual`) needs no HJB solve: the residual of the
HJB equation ``lambda v = min_u {Dv . f + g}`` of the *full* model at the candidate ``x``,
with the reduced LQR value ``v_l(z) = z'P_l z`` (reduced ARE of the projected
linearization, :func:`reduction.reduced_lqr`) lifted to ``v(x) = v_l(W'x)``:
``|lambda v_l(W'x) - min_u {f(x, u) . W Dv_l(W'x) + g(x, u)}|``. The same residual with the
reduced *HJB* solution and the gap of closed-loop costs to the open-loop optimum are in
:mod:`workbench.greedy` (they need ``hjb`` and the open-loop solver, which sit above this
package).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.linalg
from numpy.typing import ArrayLike

import problems
from problems.container import check_choice, flag, real_number, whole_number

from .basis import Basis, check_rank
from .errors import reduced_lqr
from .riccati import LQRResult, _signs, lqr, riccati_basis
from .solvers import LowRankOptions, NotConvergedError, check_solver, choose_solver

__all__ = [
    "greedy_riccati_basis", "GreedySettings", "riccati_factor", "compress_factors", "LQRResidual",
    "GreedyStep",
    "INDICATORS", "WEIGHTINGS", "ACCEPTANCES",
]

#: Built-in indicators (any callable ``(problem, basis, candidates) -> values`` also works).
INDICATORS = ("lqr_residual",)
#: How each point's factor is weighted in the union: by its eigenvalues as they are
#: (``sum P_i``), or with each ``P_i`` scaled to largest eigenvalue 1 (every point counts alike).
WEIGHTINGS = ("normalized", "eigenvalues")
#: When a trial point is kept: if it lowers the mean indicator, or always.
ACCEPTANCES = ("improve", "always")

# Singular values of the weighted union below this times the largest are dropped.
_SVD_RTOL = 1e-7
# Eigenvalues of a point's P below this times its largest are dropped from its factor.
_EIG_RTOL = 1e-14
# Control values per component of the discrete minimization in LQRResidual (no structure).
_CONTROL_COUNT = 21


@dataclass(frozen=True)
class GreedyStep:
    """One trial of the greedy loop.

    Attributes
    ----------
    iteration : int
        Trial number, from 1 (the one-point basis is trial 0 and has no step).
    candidate : int
        Row of ``candidates`` linearized at.
    indicator : float
        The indicator there, with the basis current when it was chosen (the largest among
        the untried candidates).
    status : str
        ``'accepted'``, ``'rejected'`` (the mean indicator did not fall, or was not finite)
        or ``'skipped'`` (the ARE failed there).
    are_residual : float
        Relative residual of that point's ARE (NaN if skipped).
    mean, maximum : float
        Mean and largest indicator over the candidates with the trial basis (NaN if skipped).
    message : str
    seconds : float
    """

    iteration: int
    candidate: int
    indicator: float
    status: str
    are_residual: float
    mean: float
    maximum: float
    message: str
    seconds: float


def _candidates(problem: problems.Problem, candidates: Any) -> np.ndarray:
    X = np.asarray(candidates, dtype=float)
    if X.ndim == 1 and X.size == problem.n:
        X = X[None, :]
    if X.ndim != 2 or X.shape[1] != problem.n or X.shape[0] < 1:
        raise ValueError(
            f"candidates must have shape (N, {problem.n}) (one state of problem "
            f"{problem.name!r} per row, N >= 1), got shape {np.shape(candidates)}"
        )
    if not np.all(np.isfinite(X)):
        raise ValueError("candidates contain NaN or inf; pass finite states")
    X = X.copy()
    X.setflags(write=False)
    return X


def riccati_factor(
    problem: problems.Problem,
    y0: ArrayLike | None = None,
    u0: ArrayLike | None = None,
    *,
    backend: str = "scipy",
    solver: str = "auto",
    lowrank: LowRankOptions | None = None,
) -> tuple[np.ndarray, np.ndarray, LQRResult]:
    """Factor ``F = Psi diag(sqrt(s))`` of the ARE solution at ``(y0, u0)``: ``P ~ F F'``.

    The linearization at a state that is not an equilibrium is affine (``f0 != 0``); the
    ARE uses its ``A, B, Q, R, S`` (and the problem's discount, shift ``A - (lambda/2) I``).

    Parameters
    ----------
    problem : problems.Problem
    y0 : array_like, shape (n,), optional
        Default the set point.
    u0 : array_like, shape (m,), optional
        Default the set point's control.
    backend, solver, lowrank
        As in :func:`reduction.lqr`.

    Returns
    -------
    factor : ndarray, shape (n, r)
        Columns ``sqrt(s_i) psi_i`` for the eigenvalues ``s_i`` above ``1e-14 s_1``
        (dense), or the low-rank factor ``Z`` (low-rank path).
    eigenvalues : ndarray, shape (r,)
        ``s_i``, decreasing.
    lqr : LQRResult

    Raises
    ------
    ValueError
        ``(A - (lambda/2) I, B)`` not stabilizable at that point, or no stabilizing solution.
    NotConvergedError
        The low-rank iteration did not converge.
    """
    check_solver(solver)
    path = choose_solver(solver, problem.n)
    lin = problem.linearize(y0, u0, sparse=path == "lowrank")
    res = lqr(lin.A, lin.B, lin.Q, lin.R, S=lin.S, discount=lin.discount, backend=backend,
              solver=path, lowrank=lowrank)
    if res.solver == "dense":
        w, U = scipy.linalg.eigh(0.5 * (res.P + res.P.T))
        w, U = w[::-1], U[:, ::-1]
        keep = w > _EIG_RTOL * w[0] if w[0] > 0 else np.zeros(w.size, bool)
        return U[:, keep] * np.sqrt(w[keep]), w[keep], res
    U, s, _ = np.linalg.svd(res.Z, full_matrices=False)
    keep = s > np.sqrt(_EIG_RTOL) * s[0] if s.size and s[0] > 0 else np.zeros(s.size, bool)
    return U[:, keep] * s[keep], s[keep] ** 2, res


def compress_factors(
    factors: list[np.ndarray], weights: ArrayLike | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal basis of the weighted union ``[c_1 F_1, ..., c_k F_k]`` by an SVD.

    The left singular vectors are the eigenvectors of ``sum_i c_i^2 F_i F_i'`` (for Riccati
    factors ``sum_i c_i^2 P_i``), the squared singular values its eigenvalues.

    Parameters
    ----------
    factors : list of ndarray, each shape (n, r_i)
    weights : array_like, shape (k,), optional
        ``c_i``; default ones.

    Returns
    -------
    vectors : ndarray, shape (n, q)
        Orthonormal, largest entry of each column positive; singular values below
        ``1e-7`` times the largest dropped.
    values : ndarray, shape (q,)
        The squared singular values, decreasing.
    """
    if not factors:
        raise ValueError("factors must hold at least one matrix (n, r)")
    n = factors[0].shape[0]
    c = np.ones(len(factors)) if weights is None else np.asarray(weights, dtype=float)
    if c.shape != (len(factors),) or not np.all(np.isfinite(c)) or np.any(c < 0):
        raise ValueError(f"weights must be {len(factors)} finite numbers >= 0, got {weights!r}")
    for i, F in enumerate(factors):
        if F.ndim != 2 or F.shape[0] != n:
            raise ValueError(f"factors[{i}] must have shape ({n}, r), got shape {F.shape}")
    M = np.hstack([ci * F for ci, F in zip(c, factors)])
    U, s, _ = np.linalg.svd(M, full_matrices=False)
    keep = s > _SVD_RTOL * s[0] if s.size and s[0] > 0 else np.zeros(s.size, bool)
    return _signs(U[:, keep]), s[keep] ** 2


@dataclass(frozen=True, eq=False)
class LQRResidual:
    """HJB residual of the full model at the lifted reduced LQR value (no HJB solve).

    ``r(x) = |lambda v_l(z) - min_u {f(x, u) . W Dv_l(z) + g(x, u)}|`` with
    ``z = W'(x - y*)``, ``v_l(z) = z'P_l z`` and ``P_l`` the reduced ARE's solution
    (:func:`reduction.reduced_lqr`). For a control-affine problem with quadratic control cost
    and ``m = 1`` or a diagonal R the minimum is exact (``u = clip(-R^{-1} (B(x)'p + s(x)) /
    2)`` within the control bounds, ``B = f_u`` and ``s = g_u(x, 0)`` by AD); otherwise it is
    taken over 21 values per control component in the (finite) control bounds.

    Build it with :meth:`for_problem`; call it as ``indicator(problem, basis, candidates)``.

    Attributes
    ----------
    control_cost : ndarray, shape (m, m), or None
        R when the exact minimizer applies, else None.
    controls : ndarray, shape (K, m), or None
        The discrete control set otherwise.
    """

    control_cost: np.ndarray | None = field(default=None, repr=False)
    controls: np.ndarray | None = field(default=None, repr=False)

    @classmethod
    def for_problem(cls, problem: problems.Problem) -> "LQRResidual":
        """The indicator for ``problem`` (checks its control structure once)."""
        try:
            R = problem.control_affine_cost()
        except ValueError:
            R = None
        if R is not None and (problem.m == 1 or np.allclose(R, np.diag(np.diag(R)))):
            return cls(control_cost=R)
        lo, hi = problem.control_bounds
        if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))):
            raise ValueError(
                f"indicator='lqr_residual' for problem {problem.name!r} needs finite "
                f"control_bounds (it minimizes over a grid of controls: the problem is not "
                f"control-affine with a diagonal quadratic control cost); pass an indicator "
                f"callable (e.g. workbench.greedy.HJBResidual)"
            )
        axes = [np.linspace(a, b, _CONTROL_COUNT) for a, b in zip(lo, hi)]
        U = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, problem.m)
        return cls(controls=U)

    def hamiltonian(self, problem: problems.Problem, X: np.ndarray, P: np.ndarray):
        """``min_u {f(x, u) . p + g(x, u)}`` at rows of X (N, n) and costates P (N, n).

        Returns
        -------
        H : ndarray, shape (N,)
        U : ndarray, shape (N, m)
        """
        N, m = X.shape[0], problem.m
        if self.control_cost is not None:
            zero = np.zeros((1, m))
            B = problem.f_u(X, zero).reshape(N, problem.n, m)
            s = problem.g_u(X, zero).reshape(N, m)
            c = np.einsum("nim,ni->nm", B, P) + s
            U = -0.5 * np.linalg.solve(self.control_cost, c.T).T
            lo, hi = problem.control_bounds
            U = np.clip(U, lo, hi)
            F = problem.f(X, U).reshape(N, -1)
            G = np.asarray(problem.g(X, U)).reshape(N)
            return np.einsum("ni,ni->n", F, P) + G, U
        K = self.controls.shape[0]
        Xk, Uk = np.repeat(X, K, axis=0), np.tile(self.controls, (N, 1))
        F = problem.f(Xk, Uk).reshape(N, K, -1)
        G = np.asarray(problem.g(Xk, Uk)).reshape(N, K)
        H = np.einsum("nkj,nj->nk", F, P) + G
        k = np.argmin(H, axis=1)
        return H[np.arange(N), k], self.controls[k]

    def __call__(self, problem: problems.Problem, basis: Basis, candidates: np.ndarray):
        """Residuals at the rows of ``candidates`` (N, n); returns ``(values (N,), info)``."""
        red = reduced_lqr(problem, basis)
        D = np.asarray(candidates, dtype=float) - problem.set_point[0]
        Z = basis.reduce(D)
        PZ = Z @ red.P
        v = np.einsum("ni,ni->n", PZ, Z)
        H, _ = self.hamiltonian(problem, np.asarray(candidates, dtype=float), 2.0 * PZ @ basis.W_rhs.T)
        return np.abs(problem.discount * v - H), {"reduced_are_residual": red.residual}


def _evaluate(indicator: Callable, problem, basis, X) -> tuple[np.ndarray, dict]:
    out = indicator(problem, basis, X)
    info: Mapping = {}
    if isinstance(out, tuple):
        if len(out) != 2 or not isinstance(out[1], Mapping):
            raise TypeError("an indicator must return values (N,) or a pair (values, info mapping)")
        out, info = out
    values = np.asarray(out, dtype=float).reshape(-1)
    if values.shape != (X.shape[0],):
        raise ValueError(
            f"the indicator returned shape {np.shape(out)} for {X.shape[0]} candidates; it must "
            f"return one value per candidate"
        )
    return values, dict(info)


def _summary(values: np.ndarray) -> tuple[float, float]:
    if not np.all(np.isfinite(values)):
        return float("nan"), float("nan")
    return float(np.mean(values)), float(np.max(values))


@dataclass(frozen=True)
class GreedySettings:
    """How :func:`greedy_riccati_basis` runs its loop (frozen, validated).

    Attributes
    ----------
    max_points : int
        Most linearization points, the set point included.
    max_trials : int
        Most ARE solves and indicator evaluations after the first basis.
    weighting : {'normalized', 'eigenvalues'}
        Weights of the points' factors in the union: every ``P_i`` scaled to largest
        eigenvalue 1, or as it is (the SVD then ranks by the eigenvalues of ``sum P_i``).
    acceptance : {'improve', 'always'}
        Keep a trial point only if the mean indicator over the candidates falls, or always
        (a finite mean).
    loop_rank : int, optional
        Rank at which the loop evaluates the indicator (default: the basis' rank). The
        returned basis holds every vector of the compressed union, so :meth:`Basis.truncate`
        gives other ranks; those are not chosen for their rank.
    tol : float
        Stop once the mean indicator is at most ``tol``.
    progress : bool
        One line per trial on stderr.
    """

    max_points: int = 4
    max_trials: int = 8
    weighting: str = "normalized"
    acceptance: str = "improve"
    loop_rank: int | None = None
    tol: float = 0.0
    progress: bool = False

    def __post_init__(self) -> None:
        set_ = object.__setattr__.__get__(self)
        for name in ("max_points", "max_trials"):
            set_(name, whole_number(name, getattr(self, name)))
        check_choice("weighting", self.weighting, WEIGHTINGS)
        check_choice("acceptance", self.acceptance, ACCEPTANCES)
        set_("tol", real_number("tol", self.tol, allow_zero=True))
        set_("loop_rank", whole_number("loop_rank", self.loop_rank, optional=True,
                                           none="the basis' rank"))
        set_("progress", flag("progress", self.progress))


def greedy_riccati_basis(
    problem: problems.Problem,
    rank: int,
    *,
    candidates: ArrayLike,
    indicator: str | Callable = "lqr_residual",
    settings: GreedySettings = GreedySettings(),
    backend: str = "scipy",
    solver: str = "auto",
    lowrank: LowRankOptions | None = None,
) -> Basis:
    """Riccati basis from several linearization points chosen greedily by an error indicator.

    See the module docstring for the loop. With ``max_points=1`` (or when no trial point is
    accepted) the result is :func:`reduction.riccati_basis` itself, with the loop's ``info``.

    Parameters
    ----------
    problem : problems.Problem
    rank : int
        Size l of the returned basis.
    candidates : array_like, shape (N, n)
        Training states: where the indicator is evaluated and the points are chosen from
        (e.g. snapshots of uncontrolled and LQR closed-loop runs from large initial states).
    indicator : 'lqr_residual' or callable
        ``indicator(problem, basis, candidates) -> values (N,)`` or ``(values, info)``,
        larger meaning worse (:class:`LQRResidual`, or ``workbench.greedy.HJBResidual`` and
        ``workbench.greedy.ClosedLoopGap``, which solve the reduced HJB for each basis).
    settings : GreedySettings
        The loop: most points and trials, the weighting of the points' factors, the
        acceptance rule, the loop's rank, the tolerance, progress.
    backend, solver, lowrank
        The ARE solves, as in :func:`reduction.riccati_basis`.

    Returns
    -------
    Basis
        Orthonormal, ``method='RiccGreedy'``; ``values`` the eigenvalues of the weighted sum
        ``sum_i c_i^2 P_i`` of the accepted points (of P alone for one point). ``info``:

        * ``'points'``: rows of ``candidates`` linearized at and kept (-1 is the set point);
        * ``'states'``: those states, shape (k, n);
        * ``'indicator_history'``, ``'indicator_max_history'``: mean and largest indicator
          over the candidates after each kept point (the first is the one-point basis');
        * ``'indicator_values'``, ``'initial_indicator_values'``: per candidate, final and
          for the one-point basis, shape (N,);
        * ``'are_residuals'``: relative ARE residual of each kept point;
        * ``'steps'``: every trial (:class:`GreedyStep`, kept, rejected or skipped);
        * ``'skipped'``: ``(row, message)`` of the points whose ARE failed;
        * ``'message'``: why the loop stopped; ``'indicator'``, ``'weighting'``,
          ``'acceptance'``, ``'loop_rank'``, ``'seconds'``;
        * as for the Riccati basis: ``'lqr'`` (the set point's), ``'residual'``,
          ``'backend'``, ``'solver'``, ``'discount'``.

    Raises
    ------
    ValueError
        Bad arguments, or the ARE at the set point fails (the loop needs its basis), or the
        indicator of the one-point basis is not finite.

    Examples
    --------
    >>> import numpy as np, problems, reduction
    >>> p = problems.allen_cahn(n=21)
    >>> X = np.array([a * np.cos(np.pi * p.mesh.x / 2) for a in (0.5, 1.0)])
    >>> b = reduction.greedy_riccati_basis(p, 2, candidates=X,
    ...                                    settings=reduction.GreedySettings(max_points=2))
    >>> b.method, b.rank, len(b.info["indicator_history"]) >= 1
    ('RiccGreedy', 2, True)
    """
    start = time.perf_counter()
    if not isinstance(problem, problems.Problem):
        raise TypeError(f"problem must be a problems.Problem, got {type(problem).__name__}")
    check_rank(rank, problem.n, what="states (the state dimension n)")
    if not isinstance(settings, GreedySettings):
        raise TypeError(f"settings must be a reduction.GreedySettings, got {type(settings).__name__}")
    max_points, max_trials, tol = settings.max_points, settings.max_trials, settings.tol
    weighting, acceptance, progress = settings.weighting, settings.acceptance, settings.progress
    loop_rank = rank if settings.loop_rank is None else settings.loop_rank
    check_rank(loop_rank, problem.n, what="states (the state dimension n)")
    X = _candidates(problem, candidates)
    if isinstance(indicator, str):
        check_choice("indicator", indicator, INDICATORS)
        indicator_name = indicator
        indicator = LQRResidual.for_problem(problem)
    elif callable(indicator):
        indicator_name = getattr(indicator, "name", type(indicator).__name__)
    else:
        raise TypeError(f"indicator must be one of {list(INDICATORS)} or a callable "
                        f"(problem, basis, candidates) -> values, got {type(indicator).__name__}")

    def say(text: str) -> None:
        if progress:
            print(f"greedy_riccati_basis[{problem.name}] {text} "
                  f"({time.perf_counter() - start:.1f} s)", file=sys.stderr, flush=True)

    first = riccati_basis(problem, max(rank, loop_rank), backend=backend, solver=solver,
                          lowrank=lowrank)
    keep = first.values > _EIG_RTOL * first.values[0]
    w0 = first.values[: first.available][keep[: first.available]]
    factors = [first.trial[:, : w0.size] * np.sqrt(w0)]
    tops = [float(w0[0])]
    values, extra = _evaluate(indicator, problem, first.truncate(loop_rank), X)
    mean, top = _summary(values)
    if not np.isfinite(mean):
        raise ValueError(
            f"the indicator of the one-point Riccati basis is not finite at "
            f"{int(np.sum(~np.isfinite(values)))} of {X.shape[0]} candidates; check the "
            f"candidates and the indicator's settings"
        )
    say(f"set point: mean indicator {mean:.4g}, max {top:.4g}")
    initial = values.copy()
    vectors, vals = first.trial, first.values
    points, states, residuals = [-1], [problem.set_point[0]], [first.info["residual"]]
    history, history_max = [mean], [top]
    steps, skipped, infos = [], [], [extra]
    tried = np.zeros(X.shape[0], bool)
    message = f"max_trials={max_trials} reached"
    for it in range(1, max_trials + 1):
        if len(points) >= max_points:
            message = f"max_points={max_points} reached"
            break
        if mean <= tol:
            message = f"mean indicator {mean:.3g} <= tol={tol:g}"
            break
        if tried.all():
            message = "every candidate tried"
            break
        t0 = time.perf_counter()
        j = int(np.argmax(np.where(tried, -np.inf, values)))
        tried |= np.all(X == X[j], axis=1)  # repeated states are tried once
        try:
            F, w, res = riccati_factor(problem, X[j], backend=backend, solver=solver,
                                       lowrank=lowrank)
        except (ValueError, np.linalg.LinAlgError, NotConvergedError) as exc:
            text = f"ARE at candidate {j} failed: {exc}"
            skipped.append((j, str(exc)))
            steps.append(GreedyStep(it, j, float(values[j]), "skipped", float("nan"),
                                    float("nan"), float("nan"), text, time.perf_counter() - t0))
            say(f"trial {it}: {text}")
            continue
        trial_factors, trial_tops = factors + [F], tops + [float(w[0])]
        weights = (1.0 / np.sqrt(trial_tops) if weighting == "normalized"
                   else np.ones(len(trial_factors)))
        U, s2 = compress_factors(trial_factors, weights)
        if U.shape[1] < max(rank, loop_rank):
            text = (f"the union has only {U.shape[1]} directions, fewer than the rank "
                    f"{max(rank, loop_rank)}")
            steps.append(GreedyStep(it, j, float(values[j]), "rejected", res.residual,
                                    float("nan"), float("nan"), text, time.perf_counter() - t0))
            say(f"trial {it}: {text}")
            continue
        trial = Basis(trial=U, test=U, rank=loop_rank, method="RiccGreedy", values=s2)
        try:
            trial_values, trial_extra = _evaluate(indicator, problem, trial, X)
        except (ValueError, np.linalg.LinAlgError, ArithmeticError) as exc:
            trial_values, trial_extra = np.full(X.shape[0], np.nan), {"error": str(exc)}
        t_mean, t_max = _summary(trial_values)
        ok = np.isfinite(t_mean) and (acceptance == "always" or t_mean < mean)
        status = "accepted" if ok else "rejected"
        text = (f"candidate {j} (indicator {values[j]:.4g}): mean indicator {mean:.4g} -> "
                f"{t_mean:.4g}, {status}")
        steps.append(GreedyStep(it, j, float(values[j]), status, res.residual, t_mean, t_max,
                                text, time.perf_counter() - t0))
        say(f"trial {it}: {text}")
        if ok:
            factors, tops = trial_factors, trial_tops
            vectors, vals, values, mean, top = U, s2, trial_values, t_mean, t_max
            points.append(j), states.append(X[j]), residuals.append(res.residual)
            history.append(mean), history_max.append(top), infos.append(trial_extra)
    else:
        if len(points) >= max_points:
            message = f"max_points={max_points} reached"
    info = {
        "points": tuple(points), "states": np.array(states),
        "indicator_history": tuple(history), "indicator_max_history": tuple(history_max),
        "indicator_values": values, "initial_indicator_values": initial,
        "are_residuals": tuple(float(r) for r in residuals), "steps": tuple(steps),
        "skipped": tuple(skipped), "indicator_info": tuple(infos), "message": message,
        "indicator": indicator_name, "weighting": weighting, "acceptance": acceptance,
        "loop_rank": int(loop_rank), "candidates": X.shape[0],
        "lqr": first.info["lqr"], "residual": first.info["residual"],
        "backend": first.info["backend"], "solver": first.info["solver"],
        "discount": first.info["discount"], "seconds": time.perf_counter() - start,
    }
    say(f"done: {len(points)} points, mean indicator {history[0]:.4g} -> {mean:.4g}; {message}")
    return Basis(trial=vectors, test=vectors, rank=rank, method="RiccGreedy", values=vals,
                 info=info)
