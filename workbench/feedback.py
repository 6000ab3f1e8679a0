"""Full-order feedback laws from a reduced HJB solution, and the LQR reference.

The reduced value function ``v_l`` (on the box Theta_l of reduced coordinates) gives the
full-order approximation ``v_hat(x) = v_l(W'x)`` with gradient ``Dv_hat(x) = W Dv_l(W'x)``
and the feedback (docs/method.md, section 2)

    u_hat(x) = argmin_{u in U} { f(x, u) . Dv_hat(x) + g(x, u) }

over the discrete control set U, evaluated with the *full* model's f and g (one vectorized
call on all ``len(U)`` controls per state). With ``minimizer="exact"`` the argmin is taken
over the set's bounding box instead, exactly, for control-affine problems with quadratic
control cost (``problems.Problem.control_affine_cost``, ``hjb.affine``): the clipped formula
``u = clip(-R^{-1} (B(x)'p + s(x)) / 2, lo, hi)`` with ``p = W Dv_l(W'x)`` (a box QP for a
non-diagonal R). States whose reduced coordinates ``W'x`` leave
the box use the gradient at the nearest point of the box (componentwise clipping, which is
what ``hjb.HJBSolution.gradient`` does): the value is extended constantly along the box's
normals, so the tangential part of the gradient is kept. :func:`outside_fraction` measures
how often that happens along a trajectory.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

import hjb
import problems
from problems import FastCall

__all__ = ["HJBFeedback", "outside_fraction", "linear_feedback", "OUTSIDE_WARNING"]


@dataclass(frozen=True, eq=False)
class HJBFeedback:
    """``u_hat(x) = argmin_u { f(x,u) . W Dv_l(W'x) + g(x,u) }`` over a control set.

    Build it from a reduced HJB solution with :meth:`from_solution`.

    Attributes
    ----------
    problem : problems.Problem
        The full model (its f and g are used).
    W : ndarray, shape (n, l)
        Test basis: reduced coordinates are ``W'x``.
    gradient : callable
        ``Dv_l``: ``(N, l) -> (N, l)``, e.g. ``hjb.HJBSolution.gradient`` (clips to its box).
    controls : ndarray, shape (K, m)
    minimizer : {"set", "exact"}, default "set"
        ``"set"``: the argmin over ``controls`` (the paper's feedback). ``"exact"``: the exact
        minimizer over the bounding box of ``controls``; the problem must be control-affine
        with quadratic control cost (checked at construction, ValueError otherwise).
    W_rhs : ndarray, shape (n, l), optional
        For a problem with a mass matrix M: ``M^{-1} W`` (``basis.W_rhs``), the costate's
        directions; default ``W`` (no mass matrix).
    box : (lo, hi), optional
        The box of reduced coordinates the value function was solved on (set by
        :meth:`from_solution`); :meth:`outside` and :meth:`check_outside` measure how often
        a trajectory leaves it.

    Raises
    ------
    ValueError
        At construction: ``W`` not of shape (n, l) or not finite, ``controls`` not of shape
        (K, m), an unknown ``minimizer``, or ``"exact"`` for a problem without the structure.
        At a call: states of the wrong shape or not finite, or a gradient that fails, has
        the wrong shape or returns NaN.
    """

    problem: problems.Problem
    W: np.ndarray
    gradient: Callable[[np.ndarray], np.ndarray]
    controls: np.ndarray
    minimizer: str = "set"
    W_rhs: np.ndarray | None = None
    box: tuple | None = None
    _control_cost: np.ndarray | None = field(default=None, init=False, repr=False)
    # f and g at all K controls of one state, compiled once (CasADi's buffer interface: no
    # per-call map construction or DM conversion, which dominate at n = 10^4).
    _f_all: Any = field(default=None, init=False, repr=False, compare=False)
    _g_all: Any = field(default=None, init=False, repr=False, compare=False)

    @classmethod
    def from_solution(cls, problem: problems.Problem, basis: Any, solution: Any, *,
                      controls: np.ndarray | None = None,
                      minimizer: str = "set") -> "HJBFeedback":
        """The full-order feedback of a reduced HJB solution.

        Parameters
        ----------
        problem : problems.Problem
            The full model, ``n`` states.
        basis : reduction.Basis
            The basis of the reduced model the HJB was solved for (``basis.W``, (n, l)).
        solution : hjb.HJBSolution
            Its gradient ``Dv_l`` and, by default, its control set.
        controls : array_like, shape (K, m), optional
            Minimize over this set instead of ``solution.controls``.
        minimizer : {"set", "exact"}
            See the class.

        Returns
        -------
        HJBFeedback
        """
        if not isinstance(problem, problems.Problem):
            raise TypeError(f"problem must be the full problems.Problem, got {type(problem).__name__}")
        if not hasattr(basis, "W"):
            raise TypeError(f"basis must be a reduction.Basis (with the test basis W), got "
                            f"{type(basis).__name__}; for a plain matrix use HJBFeedback(W=...)")
        if not callable(getattr(solution, "gradient", None)):
            raise TypeError(f"solution must be an hjb.HJBSolution or hjb.PolynomialSolution, got "
                            f"{type(solution).__name__}")
        W = np.asarray(basis.W, dtype=float)
        if W.ndim != 2 or W.shape[0] != problem.n:
            raise ValueError(f"basis.W must have shape ({problem.n}, l) for a problem with n = "
                             f"{problem.n}, got shape {W.shape}")
        dim = solution.grid.ndim if hasattr(solution, "grid") else np.size(solution.lo)
        if dim != W.shape[1]:
            raise ValueError(f"solution is a {dim}-D value function but the basis has "
                             f"{W.shape[1]} vectors; pass the basis the HJB was solved for")
        U = np.asarray(solution.controls if controls is None else controls, dtype=float)
        if U.ndim == 1 and problem.m == 1:
            U = U[:, None]
        W_rhs = None if getattr(basis, "rhs_test", None) is None else np.asarray(basis.W_rhs, dtype=float)
        box = (solution.grid.lo, solution.grid.hi) if hasattr(solution, "grid") else (solution.lo, solution.hi)
        return cls(problem=problem, W=W, gradient=solution.gradient, controls=U,
                   minimizer=minimizer, W_rhs=W_rhs, box=box)

    def __post_init__(self) -> None:
        self._validate()
        K = len(self.controls)
        fn = self.problem.functions
        object.__setattr__(self, "_f_all", FastCall(fn.f.map(K) if K > 1 else fn.f))
        object.__setattr__(self, "_g_all", FastCall(fn.g.map(K) if K > 1 else fn.g))

    def __reduce__(self):
        # the compiled buffers do not pickle; rebuild them from the fields
        return (_rebuild, (self.problem, self.W, self.gradient, self.controls, self.minimizer,
                           self.W_rhs, self.box))

    def _validate(self) -> None:
        """Check W, controls, gradient and minimizer; R of the exact minimizer."""
        if not isinstance(self.problem, problems.Problem):
            raise TypeError(f"problem must be the full problems.Problem, got "
                            f"{type(self.problem).__name__}")
        n, m = self.problem.n, self.problem.m
        W = np.asarray(self.W)
        if W.ndim != 2 or W.shape[0] != n:
            raise ValueError(
                f"W must have shape ({n}, l) (one row per state of problem {self.problem.name!r}, "
                f"one column per reduced coordinate), got shape {W.shape}"
            )
        if not np.all(np.isfinite(W)):
            raise ValueError("W contains NaN or inf; pass the finite test basis (basis.W)")
        if self.W_rhs is not None:
            Wf = np.asarray(self.W_rhs)
            if Wf.shape != W.shape or not np.all(np.isfinite(Wf)):
                raise ValueError(f"W_rhs must be a finite matrix of W's shape {W.shape} (M^-1 W, "
                                 f"basis.W_rhs), got shape {Wf.shape}; pass basis.W_rhs or None")
        U = np.asarray(self.controls)
        if U.ndim != 2 or U.shape[1] != m or U.shape[0] == 0:
            hint = "; pass controls[:, None]" if U.ndim == 1 and m == 1 else ""
            raise ValueError(f"controls must have shape (K, {m}) (m = problem.m), got shape "
                             f"{U.shape}{hint}")
        if not np.all(np.isfinite(U)):
            raise ValueError("controls contains NaN or inf; pass finite control values")
        lo, hi = self.problem.control_bounds
        slack = 1e-9 * np.maximum(1.0, np.maximum(np.abs(np.where(np.isfinite(lo), lo, 0)),
                                                  np.abs(np.where(np.isfinite(hi), hi, 0))))
        outside = np.flatnonzero(np.any((U < lo - slack) | (U > hi + slack), axis=1))
        if outside.size:
            k = int(outside[0])
            raise ValueError(
                f"controls[{k}]={U[k].tolist()} is outside the control bounds of problem "
                f"{self.problem.name!r} (lo={np.asarray(lo).tolist()}, hi={np.asarray(hi).tolist()}; "
                f"{outside.size} of {U.shape[0]} controls): the feedback would apply inputs the "
                "problem excludes; pass controls within the bounds (solve the HJB on them)")
        if self.box is not None:
            try:
                lo, hi = (np.asarray(b, dtype=float) for b in self.box)
            except (TypeError, ValueError):
                raise ValueError(f"box must be (lo, hi) of the reduced coordinates, got {self.box!r}") from None
            l = W.shape[1]
            if lo.shape != (l,) or hi.shape != (l,) or not np.all(lo <= hi):
                raise ValueError(f"box must be (lo, hi) with lo <= hi of shape ({l},) (W has {l} "
                                 f"columns), got shapes {lo.shape} and {hi.shape}")
            object.__setattr__(self, "box", (lo, hi))
        if not callable(self.gradient):
            raise TypeError(f"gradient must be a callable (N, l) -> (N, l), got "
                            f"{type(self.gradient).__name__}")
        problems.check_choice("minimizer", self.minimizer, hjb.MINIMIZERS)
        if self.minimizer == "exact":
            object.__setattr__(self, "_control_cost", self.problem.control_affine_cost())

    def _states(self, Y: ArrayLike) -> np.ndarray:
        n = self.problem.n
        if np.iscomplexobj(Y):  # NumPy would drop the imaginary part with a ComplexWarning
            raise TypeError("Y must be real, got a complex array; pass its real part")
        try:
            Y = np.asarray(Y, dtype=float)
        except (TypeError, ValueError) as err:
            raise TypeError(f"Y must be an array of states of shape (N, {n}), got "
                            f"{type(Y).__name__} ({err})") from None
        if Y.ndim == 1 and Y.size == n:
            Y = Y[None, :]
        if Y.ndim != 2 or Y.shape[1] != n:
            raise ValueError(f"Y must have shape (N, {n}) or ({n},) (states of problem "
                             f"{self.problem.name!r}), got shape {Y.shape}")
        if not np.all(np.isfinite(Y)):
            rows = np.flatnonzero(~np.all(np.isfinite(Y), axis=1))
            raise ValueError(f"Y contains NaN or inf in {rows.size} of {Y.shape[0]} states "
                             f"(first: row {rows[0]}); the feedback needs finite states")
        return Y

    def costate(self, Y: ArrayLike) -> np.ndarray:
        """The lifted gradient ``W Dv_l(W'y)`` at the rows of Y (N, n), shape (N, n); for a
        problem with a mass matrix M its representative ``M^{-1} W Dv_l = W_rhs Dv_l`` (the
        Hamiltonian is ``Dv . M^{-1} f``)."""
        Y = self._states(Y)
        Z = Y @ self.W
        try:
            G = np.asarray(self.gradient(Z), dtype=float)
        except (ValueError, TypeError) as err:
            raise ValueError(
                f"gradient(W'y) failed for reduced coordinates of shape {Z.shape} (W has shape "
                f"{np.shape(self.W)}): {err}; W needs one column per coordinate of the value "
                "function"
            ) from err
        if G.shape != Z.shape:
            raise ValueError(f"gradient(W'y) returned shape {G.shape} for reduced coordinates of "
                             f"shape {Z.shape}; it must return one gradient per row (W has shape "
                             f"{np.shape(self.W)})")
        if not np.all(np.isfinite(G)):
            i = int(np.flatnonzero(~np.all(np.isfinite(G), axis=1))[0])
            raise ValueError(f"gradient(W'y) returned {G[i].tolist()} (non-finite) at W'y = "
                             f"{Z[i].tolist()}")
        return G @ (self.W if self.W_rhs is None else self.W_rhs).T

    def values(self, Y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Controls and the minimized Hamiltonian at the rows of ``Y``.

        Parameters
        ----------
        Y : array_like, shape (N, n)

        Returns
        -------
        U : ndarray, shape (N, m)
        H : ndarray, shape (N,)
            ``min_u { f(y,u) . Dv_hat(y) + g(y,u) }``.
        """
        Y = self._states(Y)
        dv = self.costate(Y)  # (N, n): W Dv_l(W'y)
        if self.minimizer == "exact":
            return self._exact(Y, dv)
        (N, n), K = Y.shape, self.controls.shape[0]
        H = np.empty((N, K))
        Yk = np.empty((K, n))
        for i in range(N):  # one buffered call of f and g on all K controls per state
            Yk[:] = Y[i]
            F = self._f_all(Yk, self.controls).reshape(K, n)
            H[i] = F @ dv[i] + self._g_all(Yk, self.controls)
        bad = np.flatnonzero(~np.all(np.isfinite(H), axis=1))
        if bad.size:  # argmin over NaN would return the first control
            i = int(bad[0])
            raise ValueError(
                f"the Hamiltonian f(y, u) . Dv + g(y, u) is not finite at Y[{i}] (|y|_inf = "
                f"{np.max(np.abs(Y[i])):.3g}) for {int(np.sum(~np.isfinite(H[i])))} of {K} "
                f"controls ({bad.size} of {N} states): f or g overflows there; pass states "
                "where the problem's f and g are finite"
            )
        k = np.argmin(H, axis=1)
        return self.controls[k], H[np.arange(N), k]

    def _exact(self, Y: np.ndarray, dv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Exact minimizer over the controls' bounding box and the minimized Hamiltonian."""
        lo_u, hi_u = self.controls.min(axis=0), self.controls.max(axis=0)
        half = 0.5 * (hi_u - lo_u)
        parts = hjb.affine_split(self.problem.f, self.problem.g, Y, self._control_cost,
                      scale=np.where(half > 0, half, 1.0), check=False)
        U = parts.minimize(dv, lo_u, hi_u)
        return U, (parts.f(U) * dv).sum(axis=1) + parts.g(U)

    def __call__(self, y: ArrayLike) -> np.ndarray:
        """The control at one state ``y`` (n,), shape (m,)."""
        if np.iscomplexobj(y):
            raise TypeError("y must be real, got a complex array; pass its real part")
        try:
            y = np.asarray(y, dtype=float)
        except (TypeError, ValueError) as err:
            raise TypeError(f"y must be a state of shape ({self.problem.n},), got "
                            f"{type(y).__name__} ({err})") from None
        if y.shape != (self.problem.n,):
            raise ValueError(f"y must have shape ({self.problem.n},) (one state of problem "
                             f"{self.problem.name!r}), got shape {y.shape}")
        return self.values(y[None, :])[0][0]


    def outside(self, Y: ArrayLike) -> float:
        """Share of the states (rows of ``Y``, shape (N, n)) whose ``W'y`` lies outside
        :attr:`box` (0 without a box)."""
        Y = self._states(Y)
        return 0.0 if self.box is None else outside_fraction(self.W, *self.box, Y)

    def check_outside(self, Y: ArrayLike, *, what: str = "the trajectory",
                      threshold: float | None = None) -> float:
        """:meth:`outside` of ``Y``, with a :class:`reduction.BoxWarning` naming the share when
        it exceeds ``threshold`` (default :data:`OUTSIDE_WARNING`). Pass the held samples of a
        closed loop (``trajectory.y[:-1:hold // dt]``)."""
        import reduction

        share = self.outside(Y)
        limit = OUTSIDE_WARNING if threshold is None else threshold
        if share > limit:
            warnings.warn(
                f"{what}: {100 * share:.0f} % of the {len(np.atleast_2d(Y))} states have W'y outside "
                f"the HJB box (more than {100 * limit:.0f} %); there the feedback uses the value "
                "function's gradient at the box's boundary, so its cost says little about the HJB "
                "solution: solve on a larger box (a study grows it: ReductionSettings.box_growth)",
                reduction.BoxWarning, stacklevel=2)
        return share


#: Share of a closed loop's held samples outside the HJB box above which the feedback's
#: :meth:`HJBFeedback.check_outside`, the findings and a study's box growth act.
OUTSIDE_WARNING = 0.1


def _rebuild(problem, W, gradient, controls, minimizer, W_rhs=None, box=None) -> HJBFeedback:
    return HJBFeedback(problem=problem, W=W, gradient=gradient, controls=controls,
                       minimizer=minimizer, W_rhs=W_rhs, box=box)


def linear_feedback(K: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """``y -> -K y`` (e.g. the LQR gain)."""
    K = np.asarray(K, dtype=float)
    return lambda y: -(K @ y)


def outside_fraction(W: np.ndarray, lo: np.ndarray, hi: np.ndarray, Y: np.ndarray) -> float:
    """Fraction of the states (rows of ``Y``) whose ``W'y`` lies outside the box ``[lo, hi]``."""
    Z = np.asarray(Y) @ W
    out = np.any((Z < lo) | (Z > hi), axis=1)
    return float(np.mean(out)) if len(out) else 0.0
