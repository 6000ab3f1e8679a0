"""The result of an HJB solve: values on the grid, diagnostics, and value/gradient/feedback."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike

from .grid import Grid, as_points, check_solution_controls
from .interpolation import Interpolator
from .settings import GridSettings
from .stepping import steps

__all__ = ["HJBSolution", "GridDetails", "Timings", "ConvergenceWarning"]


class ConvergenceWarning(RuntimeWarning):
    """The HJB iteration stopped before reaching its tolerance."""


@dataclass(frozen=True)
class Timings:
    """Wall-clock seconds spent in each phase of :func:`hjb.solve`.

    Attributes
    ----------
    setup : float
        Validation, time step and equilibrium, initial policy.
    steps : float
        Velocities, feet and running costs of every node and control (calls of f and g).
    improve : float
        Minimization over the controls (all iterations; with ``storage="recompute"`` it
        includes the calls of f and g of every sweep).
    evaluate : float
        Policy evaluation: matrix assembly and linear solves (policy iteration only).
    total : float
    """

    setup: float
    steps: float
    improve: float
    evaluate: float
    total: float


@dataclass(frozen=True)
class GridDetails:
    """What :func:`hjb.solve` chose and measured on the way (beyond its settings).

    Attributes
    ----------
    dt : float
        Time step of the scheme (the given one, or from the Courant number).
    courant : float
        Its Courant number ``dt max_j (max|f_j| / dx_j)`` (max over nodes and controls).
    feet_outside : float
        Fraction of node-control pairs whose foot left the box (projected onto it).
    storage : str
        ``"stored"`` or ``"recompute"``: feet and costs kept in memory or recomputed per sweep.
    evaluation : str
        Policy-evaluation solver used: ``"direct"`` or ``"krylov"`` (``""`` for value
        iteration).
    linear_solves : int
        Policy evaluations (0 for value iteration).
    krylov_products : tuple of int, default ()
        Matrix-vector products of each Krylov policy evaluation, in order (empty for
        ``"direct"`` and value iteration).
    """

    dt: float
    courant: float
    feet_outside: float
    storage: str
    evaluation: str
    linear_solves: int
    krylov_products: tuple = ()


@dataclass(frozen=True)
class HJBSolution:
    """Discrete value function of the semi-Lagrangian scheme and what the solve did.

    The problem (grid, controls, discount, equilibrium, f, g) and the settings it ran with
    are fields, so ``hjb.solve(sol.f, sol.g, sol.grid, sol.controls, discount=sol.discount,
    equilibrium=sol.equilibrium, settings=sol.settings)`` solves it again.

    Attributes
    ----------
    values : ndarray, shape grid.shape
        Value function at the grid nodes (read-only).
    policy : ndarray of int, shape grid.shape
        Index into ``controls`` of the minimizing control at each node (read-only).
    grid : Grid
    controls : ndarray, shape (K, m)
    discount : float
    equilibrium : ndarray, shape (l,), or None
        State at which V is pinned to 0 (discount = 0), or that gave the LQR initial policy.
    settings : GridSettings
        How the solve ran (method, interpolation, scheme, tolerance, limits, ...).
    converged : bool
        True if the residual reached the tolerance.
    status : str
        ``"converged"``, or why the solve stopped: ``"max_iterations"``, ``"time_limit"``,
        ``"stalled"`` (value iteration's residual stopped falling) or ``"non-finite"`` (the
        values overflowed).
    phase : str
        The phase that stopped the solve (``""`` when converged): ``"setup"``,
        ``"initial policy"``, ``"warm-up value iteration"``, ``"policy iteration"``,
        ``"repair value iteration"`` or ``"value iteration"``; ``message`` says after how
        many iterations and at which residual.
    iterations : int
        Policy-iteration steps (evaluation + improvement) plus value-iteration sweeps
        (the only kind for ``method="value"``; with policy iteration only as warm-up or
        repair, see ``message``). Equals ``len(residuals)``.
    residual : float
        Final relative Bellman residual per unit time, ``max|T(V) - V| / (dt max|V|)``.
    residuals : ndarray, shape (iterations,)
        Residual after each iteration.
    timings : Timings
    message : str
    details : GridDetails
        The time step and its Courant number, the feet outside the box, the storage and
        policy-evaluation solver chosen, the number of evaluations (also as properties:
        ``sol.dt``, ``sol.courant``, ...).
    f, g : callable
        The dynamics and running cost of the solve (used by :meth:`feedback`).
    """

    values: np.ndarray
    policy: np.ndarray
    grid: Grid
    controls: np.ndarray
    discount: float
    equilibrium: np.ndarray | None
    settings: GridSettings
    converged: bool
    status: str
    phase: str
    iterations: int
    residual: float
    residuals: np.ndarray
    timings: Timings
    message: str
    details: GridDetails
    f: Callable = field(repr=False)
    g: Callable = field(repr=False)

    @property
    def method(self) -> str:
        """``"policy"`` or ``"value"`` (``settings.method``)."""
        return self.settings.method

    @property
    def interpolation(self) -> str:
        """``settings.interpolation``."""
        return self.settings.interpolation

    @property
    def scheme(self) -> str:
        """``"heun"`` or ``"euler"`` (``settings.scheme``)."""
        return self.settings.scheme

    @property
    def tol(self) -> float:
        """The residual tolerance (``settings.tol``)."""
        return self.settings.tol

    @property
    def dt(self) -> float:
        """Time step of the scheme (``details.dt``)."""
        return self.details.dt

    @property
    def courant(self) -> float:
        """Courant number of ``dt`` (``details.courant``)."""
        return self.details.courant

    @property
    def feet_outside(self) -> float:
        """``details.feet_outside``."""
        return self.details.feet_outside

    @property
    def storage(self) -> str:
        """``details.storage``."""
        return self.details.storage

    @property
    def evaluation(self) -> str:
        """``details.evaluation``."""
        return self.details.evaluation

    @property
    def linear_solves(self) -> int:
        """``details.linear_solves``."""
        return self.details.linear_solves

    @property
    def _interpolator(self) -> Interpolator:
        return Interpolator.on(self.grid, self.interpolation)

    def _points(self, X: ArrayLike) -> np.ndarray:
        X = as_points(X)
        if X.ndim == 1 and X.size == self.grid.ndim:
            X = X[None, :]
        if X.ndim != 2 or X.shape[1] != self.grid.ndim:
            raise ValueError(
                f"X must have shape (n, {self.grid.ndim}), got {X.shape}; pass one point per row"
            )
        return self.grid.clip(X)

    def value(self, X: ArrayLike) -> np.ndarray:
        """Interpolated value function.

        Parameters
        ----------
        X : array_like, shape (n, l)
            Points; points outside the box are projected onto it (componentwise clipping).

        Returns
        -------
        ndarray, shape (n,)
            NaN for a point with a NaN coordinate.
        """
        return self._interpolator(self.values, self._points(X))

    def gradient(self, X: ArrayLike) -> np.ndarray:
        """Gradient of the interpolated value function, shape (n, l) -> (n, l).

        Points outside the box are projected onto it first (the gradient there is the one at
        the projection); NaN rows for points with a NaN coordinate. For a reduced model ``v_hat(x) = v(W'x)`` the full gradient is
        ``W @ gradient(W'x)``.
        """
        return self._interpolator.gradient(self.values, self._points(X))

    def feedback(self, X: ArrayLike) -> np.ndarray:
        """Optimal control from the value function, shape (n, l) -> (n, m).

        The argmin over the control set of the scheme's own one-step cost
        ``exp(-discount dt) V(y(x, u)) + c(x, u)`` (same foot y, running cost c and dt as in
        the solve), i.e. the discrete version of ``argmin_u { f(x,u).Dv(x) + g(x,u) }``.
        Points outside the box are projected onto it first; a point with a NaN coordinate
        (or where every Q-value is NaN, e.g. NaN values of an unfinished solve) gets a NaN
        control.
        """
        finite = np.all(np.isfinite(as_points(X)), axis=-1).reshape(-1)  # before clipping:
        X = self._points(X)                                            # inf -> NaN control
        out = np.full((X.shape[0], self.controls.shape[1]), np.nan)
        ok = np.flatnonzero(finite)
        index = self._feedback_index(X[ok])
        out[ok[index >= 0]] = self.controls[index[index >= 0]]
        return out

    def feedback_index(self, X: ArrayLike) -> np.ndarray:
        """Index into ``controls`` of :meth:`feedback`, shape (n, l) -> (n,).

        Raises
        ------
        ValueError
            If a point has a NaN coordinate or has no finite Q-value (there is no index to
            return; :meth:`feedback` returns NaN there).
        """
        X0 = as_points(X)
        X = self._points(X)
        bad = np.flatnonzero(~np.all(np.isfinite(X0), axis=-1).reshape(-1))
        if bad.size:
            raise ValueError(f"X[{int(bad[0])}]={X0.reshape(X.shape)[bad[0]].tolist()} is not finite; "
                             "feedback_index needs finite points (feedback gives NaN there)")
        index = self._feedback_index(X)
        bad = np.flatnonzero(index < 0)
        if bad.size:
            raise ValueError(f"no finite Q-value at X[{int(bad[0])}]={X[bad[0]].tolist()} "
                             "(the values are NaN there); feedback gives NaN there")
        return index

    def __reduce__(self) -> tuple:
        """Pickle by the serialization of :func:`hjb.save`, with ``f`` and ``g`` as they are."""
        from .io import reduce_solution

        return reduce_solution(self)

    def _feedback_index(self, X: np.ndarray) -> np.ndarray:
        check_solution_controls(self.controls)  # both public feedbacks come through here
        if X.shape[0] == 0 or not np.isfinite(self.dt):  # no dt: the solve never got there
            return np.full(X.shape[0], -1, dtype=np.int64)
        feet, costs = steps(self.f, self.g, X, self.controls, self.grid, dt=self.dt,
                            discount=self.discount, scheme=self.scheme)
        beta = float(np.exp(-self.discount * self.dt))
        _, argmin, _ = self._interpolator.min_over_controls(self.values, feet, costs, beta)
        return argmin
