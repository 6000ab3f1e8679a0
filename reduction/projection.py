"""Petrov-Galerkin projection of a problem onto a basis (paper, section 2).

``y ~ V y_l``: ``y_l' = W' f(V y_l, u)``, cost ``g(V y_l, u)``, output ``h(V y_l)``,
``y_l(0) = W'x``; same discount and control bounds; set point ``W'y*``. The result is again a
:class:`problems.Problem` (CasADi), so simulation, linearization, Jacobians and the adjoint
work unchanged on it, plus vectorized NumPy callables for the HJB stage.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import casadi as ca
import numpy as np
import problems
from numpy.typing import ArrayLike

from .basis import Basis
from .polynomial import polynomial_form

__all__ = ["ReducedModel", "project", "STRUCTURES"]

#: Evaluation strategies of :func:`project`.
STRUCTURES = ("auto", "polynomial", "casadi")


@dataclass(frozen=True, eq=False)
class ReducedModel:
    """A problem projected onto a basis.

    Attributes
    ----------
    problem : problems.Problem
        The reduced problem in ``y_l`` (dimension l); named initial states are ``W'x``.
    basis : Basis
    full : problems.Problem
        The problem that was projected.
    structure : str
        ``'polynomial'``: ``f``, ``g`` (and ``h``) are exact polynomials evaluated from
        coefficients computed once (cost independent of n); ``'casadi'``: evaluated by
        CasADi's ``Function.map`` of ``W' f(V y_l, u)`` (O(n l) per point).
    degrees : tuple
        ``(deg f, deg g, deg h)`` for ``'polynomial'`` (``deg h`` is None without output),
        ``(None, None, None)`` otherwise.
    polynomials : tuple
        The :class:`reduction.polynomial.PolynomialMap` of f, g, h (or None).
    """

    problem: problems.Problem
    basis: Basis
    full: problems.Problem = field(repr=False)
    structure: str
    degrees: tuple
    polynomials: tuple = field(repr=False)

    @property
    def rank(self) -> int:
        """Reduced dimension l."""
        return self.basis.rank

    def _pair(self, X: ArrayLike, U: ArrayLike) -> tuple[np.ndarray, bool]:
        """Stack ``(y_l, u)`` as columns: returns ``XiT`` of shape (l + m, N)."""
        l, m = self.rank, self.problem.m
        X = np.asarray(X, dtype=float)
        U = np.asarray(U, dtype=float)
        single = X.ndim <= 1 and U.ndim <= 1
        X2 = X.reshape(1, -1) if X.ndim <= 1 else X
        U2 = U.reshape(1, -1) if U.ndim <= 1 else U
        if X2.ndim != 2 or X2.shape[1] != l:
            raise ValueError(f"X must have shape ({l},) or (N, {l}), got shape {X.shape}")
        if U2.ndim != 2 or U2.shape[1] != m:
            raise ValueError(f"U must have shape ({m},) or (N, {m}), got shape {U.shape}")
        N = max(X2.shape[0], U2.shape[0])
        if X2.shape[0] not in (1, N) or U2.shape[0] not in (1, N):
            raise ValueError(
                f"X and U must have the same number of rows (or one), got {X2.shape[0]} and "
                f"{U2.shape[0]}"
            )
        XiT = np.empty((l + m, N))
        XiT[:l] = X2.T
        XiT[l:] = U2.T
        return XiT, single

    def f(self, X: ArrayLike, U: ArrayLike) -> np.ndarray:
        """Reduced right-hand side at rows ``X`` (N, l), ``U`` (N, m) (one row broadcasts).

        Returns
        -------
        ndarray, shape (N, l), or (l,) for one point
            For N > 1 a transposed (Fortran-ordered) view; copy it if C order matters.
        """
        XiT, single = self._pair(X, U)
        out = self._eval(0, XiT)
        return out[0] if single else out

    def g(self, X: ArrayLike, U: ArrayLike) -> np.ndarray | float:
        """Reduced running cost ``g(V y_l, u)``; returns (N,) or a float for one point."""
        XiT, single = self._pair(X, U)
        out = self._eval(1, XiT)[:, 0]
        return float(out[0]) if single else out

    def h(self, X: ArrayLike) -> np.ndarray:
        """Reduced output ``h(V y_l)`` at rows ``X`` (N, l); returns (N, p) or (p,)."""
        X = np.asarray(X, dtype=float)
        U = np.zeros((1, self.problem.m))
        XiT, _ = self._pair(X, U)
        out = self._eval(2, XiT)
        return out[0] if X.ndim == 1 else out

    def _eval(self, which: int, XiT: np.ndarray) -> np.ndarray:
        """Evaluate f, g or h (``which`` = 0, 1, 2) at the columns of ``XiT``; rows out."""
        poly = self.polynomials[which]
        l = self.rank
        if poly is not None:
            return poly.evaluate_columns(XiT[:l] if which == 2 else XiT).T
        fn = (self.problem.functions.f, self.problem.functions.g, self.problem.functions.h)[which]
        N = XiT.shape[1]
        args = [XiT[:l]] if which == 2 else [XiT[:l], XiT[l:]]
        res = (fn if N == 1 else fn.map(N))(*args)
        return np.asarray(res.full(), dtype=float).T

    def reduce(self, X: ArrayLike) -> np.ndarray:
        """``W'x`` for rows of ``X`` (N, n); see :meth:`Basis.reduce`."""
        return self.basis.reduce(X)

    def lift(self, Z: ArrayLike) -> np.ndarray:
        """``V z`` for rows of ``Z`` (N, l); see :meth:`Basis.lift`."""
        return self.basis.lift(Z)

    @property
    def control_cost(self) -> np.ndarray:
        """R of the reduced problem, for ``hjb.solve_polynomial(..., minimizer="exact",
        control_cost=model.control_cost)``.

        The reduced f and g are control-affine with the quadratic control cost u'Ru when the
        full ones are (``problems.Problem.control_affine_cost``, checked on the reduced
        expressions); raises ValueError otherwise.

        Returns
        -------
        ndarray, shape (m, m)
        """
        return self.problem.control_affine_cost()


def _functions_sx(problem: problems.Problem):
    """``(f, g, h)`` as SX functions (MX ones expanded), or the originals if that fails."""
    fn = problem.functions
    if isinstance(problem.state, ca.SX):
        return ca.SX, (fn.f, fn.g, fn.h)
    try:
        return ca.SX, (fn.f.expand(), fn.g.expand(), fn.h.expand())
    except RuntimeError:  # MX nodes without an SX form (external functions, solvers)
        return ca.MX, (fn.f, fn.g, fn.h)


def project(
    problem: problems.Problem,
    basis: Basis,
    *,
    structure: str = "auto",
    max_degree: int = 3,
    seed: int = 0,
) -> ReducedModel:
    """Reduced problem ``y_l' = W' f(V y_l, u)``, ``g_l = g(V y_l, u)``, ``h_l = h(V y_l)``.

    For a linear problem the reduced matrices are ``W'AV``, ``W'B``, ``V'QV``, ``CV``
    (``model.problem.linearize()``). The ansatz is the paper's ``y ~ V y_l`` (not affine):
    the reduced set point is ``W'y*``, and for ``y* != 0`` in general ``V W'y* != y*``; write
    such a problem in deviation variables first.

    Parameters
    ----------
    problem : problems.Problem
        The full problem (n states).
    basis : Basis
        ``basis.n`` must equal ``problem.n``.
    structure : {'auto', 'polynomial', 'casadi'}
        ``'auto'``: detect by AD whether f, g and h are polynomials of degree <=
        ``max_degree`` in ``(y_l, u)`` (structurally, or numerically with a check at random
        points); if so, build their exact coefficients once (linear: ``W'AV``, ``W'B``;
        Burgers: an l x l x l tensor; Allen-Cahn: l^4) and evaluate those, else fall back to
        CasADi's ``Function.map`` (O(n) per point). ``'polynomial'`` raises if the detection
        fails; ``'casadi'`` skips it.
    max_degree : int
        Highest degree tried (coefficient count grows like ``(l + m)^d / d!``).
    seed : int
        Seed of the random points of the detection.

    Returns
    -------
    ReducedModel

    Raises
    ------
    ValueError
        ``basis.n != problem.n``, unknown ``structure``, or ``structure='polynomial'`` for a
        non-polynomial problem.
    """
    if not isinstance(problem, problems.Problem):
        raise TypeError(f"problem must be a problems.Problem, got {type(problem).__name__}")
    if not isinstance(basis, Basis):
        raise TypeError(f"basis must be a reduction.Basis, got {type(basis).__name__}")
    if structure not in STRUCTURES:
        raise ValueError(f"structure must be one of {list(STRUCTURES)}, got {structure!r}")
    if basis.n != problem.n:
        raise ValueError(
            f"basis has n={basis.n} rows but problem {problem.name!r} has n={problem.n} "
            f"states; build the basis from this problem"
        )
    V, W = basis.V, basis.W
    l, m = basis.rank, problem.m
    sym, (f_fn, g_fn, h_fn) = _functions_sx(problem) if structure != "casadi" else (
        type(problem.state), (problem.functions.f, problem.functions.g, problem.functions.h)
    )
    yl, u = sym.sym("y", l), sym.sym("u", m)
    lifted = ca.DM(V) @ yl
    rhs = ca.DM(W.T) @ f_fn(lifted, u)
    cost = g_fn(lifted, u)
    output = h_fn(lifted) if problem.p else None

    polys: tuple = (None, None, None)
    if structure != "casadi":
        xi = ca.vertcat(yl, u)
        found = [
            polynomial_form(rhs, xi, max_degree=max_degree, seed=seed),
            polynomial_form(cost, xi, max_degree=max_degree, seed=seed),
            polynomial_form(output, yl, max_degree=max_degree, seed=seed) if output is not None else None,
        ]
        ok = found[0] is not None and found[1] is not None and (output is None or found[2] is not None)
        if ok:
            polys = tuple(found)
            # Compact expressions: O(#monomials) per evaluation instead of O(n l).
            rhs = found[0].expression(xi)
            cost = found[1].expression(xi)
            if output is not None:
                output = found[2].expression(yl)
        elif structure == "polynomial":
            which = [name for name, p in zip(("f", "g", "h"), found) if p is None and (name != "h" or output is not None)]
            raise ValueError(
                f"structure='polynomial' but the reduced {', '.join(which)} of problem "
                f"{problem.name!r} is not a polynomial of degree <= {max_degree} in (y_l, u); "
                f"raise max_degree or pass structure='auto'"
            )
    ys, us = problem.set_point
    lo, hi = problem.control_bounds
    reduced = problems.Problem(
        state=yl, control=u, rhs=rhs, cost=cost, output=output, discount=problem.discount,
        control_bounds=(lo, hi), set_point=(ys @ W, us),
        name=f"{problem.name}[{basis.method} l={l}]",
        initial_states={k: x @ W for k, x in problem.initial_states.items()},
    )
    poly = polys[0] is not None
    degrees = tuple(p.degree if p is not None else None for p in polys) if poly else (None, None, None)
    return ReducedModel(
        problem=reduced, basis=basis, full=problem, structure="polynomial" if poly else "casadi",
        degrees=degrees, polynomials=polys,
    )
