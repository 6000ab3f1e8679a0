"""Petrov-Galerkin projection of a problem onto a basis (paper, section 2).

``y ~ V y_l``: ``y_l' = W' f(V y_l, u)``, cost ``g(V y_l, u)``, output ``h(V y_l)``,
``y_l(0) = W'x``; same discount and control bounds; set point ``W'y*``. The result is again a
:class:`problems.Problem` (CasADi), so simulation, linearization, Jacobians and the adjoint
work unchanged on it, plus vectorized NumPy callables for the HJB stage.

How f is evaluated (``structure``) is decided on the full-order expression, row by row
(:func:`reduction.polynomial.row_degrees`: nested forward derivatives, O(n) work; no lifted
n-sized graph is differentiated):

* rows that are polynomials of degree <= ``max_degree`` in ``xi = (y, u)`` are projected
  exactly: the reduced coefficients are ``W' D^d f(0)[d_{i1}, ..., d_{id}]`` along the lifted
  directions, computed once (cost per point independent of n);
* every other row is split into its affine part ``f_i(0) + J_i(0) xi`` (projected exactly with
  the rest) and the remainder ``N_i = f_i - f_i(0) - J_i(0) xi``, hyper-reduced by (Q-)DEIM
  (:mod:`reduction.deim`) from snapshots of N: ``W'N(V z, u) ~ W_N'U (P'U)^{-1} N_P(V_S z, u)``.
  S are the states whose Jacobian entries in the selected rows P are not constant (found
  structurally); f_P depends only linearly on the others, so ``N_P`` is ``f_P`` evaluated with
  ``y_S`` and zeros elsewhere, minus its affine part at 0, which is folded into the exact
  polynomial once. Before f_P is compiled to NumPy (:mod:`reduction.sxeval`), its top-level
  affine summands (a Laplacian row, ``b u``), which N does not see, are dropped and constant
  factors moved into the projector (``mu (exp(w_i) - 1)`` is evaluated as ``exp(w_i)``). Each
  point then costs O(l m) plus m entries of f.

g and h are not hyper-reduced: they are exact polynomials when they are polynomials, else
evaluated by CasADi at the lifted state (``ReducedModel.evaluation`` says which).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from types import MappingProxyType
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse
from numpy.typing import ArrayLike

import problems
from problems.container import check_choice, real_array

from .basis import Basis, effective_mass
from .deim import DEIM_METHODS, DEIMTerm, _deim_basis
from .polynomial import PolynomialMap, row_degrees
from .sxeval import call_points, numpy_function

__all__ = ["ReducedModel", "project", "STRUCTURES"]

#: Evaluation strategies of :func:`project`.
STRUCTURES = ("auto", "polynomial", "deim", "casadi")

# Test points of the DEIM error estimate (lifted, independent of the snapshots).
_DEIM_TEST_POINTS = 64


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
        How the HJB's callables f and g are evaluated. ``'polynomial'``: both are exact
        polynomials evaluated from coefficients computed once (cost independent of n);
        ``'deim'``: g is, and f is an exact polynomial plus a DEIM term (cost O(l m), see
        :attr:`deim`); ``'casadi'``: f or g is evaluated by CasADi's ``Function.map`` of the
        lifted expression (O(n l) per point). Per function, h included: :attr:`evaluation`.
    degrees : tuple
        ``(deg f, deg g, deg h)``: the degree of the exact polynomial (for a ``'deim'`` f, of
        its exactly projected part), None where a function is evaluated by CasADi or absent.
    polynomials : tuple
        The :class:`reduction.polynomial.PolynomialMap` of f, g, h (or None).
    deim : DEIMTerm or None
        The hyper-reduced part of f: rank, interpolation rows, error bound and measured
        errors against the exact projection.
    evaluation : tuple of str
        How f, g and h are evaluated: ``'polynomial'``, ``'deim'`` or ``'casadi'`` (None for
        an absent output).
    timings : mapping of str to float
        Seconds spent in ``'analysis'`` (row degrees), ``'deim'`` and ``'total'``.
    """

    problem: problems.Problem
    basis: Basis
    full: problems.Problem = field(repr=False)
    structure: str
    degrees: tuple
    polynomials: tuple = field(repr=False)
    deim: DEIMTerm | None = None
    evaluation: tuple = ("casadi", "casadi", "casadi")
    timings: Mapping[str, float] = field(default_factory=dict, repr=False)

    @property
    def rank(self) -> int:
        """Reduced dimension l."""
        return self.basis.rank

    def _pair(self, X: ArrayLike, U: ArrayLike) -> tuple[np.ndarray, bool]:
        """Stack ``(y_l, u)`` as columns: returns ``XiT`` of shape (l + m, N)."""
        l, m = self.rank, self.problem.m
        X, U = real_array("X", X), real_array("U", U)
        single = X.ndim <= 1 and U.ndim <= 1
        X2 = X.reshape(1, -1) if X.ndim <= 1 else X
        U2 = U.reshape(1, -1) if U.ndim <= 1 else U
        if X2.ndim != 2 or X2.shape[1] != l:
            raise ValueError(f"X must have shape ({l},) or (N, {l}), got shape {X.shape}")
        if U2.ndim != 2 or U2.shape[1] != m:
            raise ValueError(f"U must have shape ({m},) or (N, {m}), got shape {U.shape}")
        N = X2.shape[0] if U2.shape[0] == 1 else U2.shape[0]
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

        A row with NaN in ``X`` or ``U`` gives a row of NaN (also in g and h); ``N = 0``
        gives an empty result.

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
        X = real_array("X", X)
        U = np.zeros((1, self.problem.m))
        XiT, _ = self._pair(X, U)
        out = self._eval(2, XiT)
        return out[0] if X.ndim == 1 else out

    def _eval(self, which: int, XiT: np.ndarray) -> np.ndarray:
        """Evaluate f, g or h (``which`` = 0, 1, 2) at the columns of ``XiT``; rows out.

        Columns with a NaN give NaN rows: neither the polynomial (a term absent from it)
        nor CasADi (which drops what an output does not depend on) would propagate it.
        """
        kind = self.evaluation[which]
        l = self.rank
        N = XiT.shape[1]
        if N == 0:
            sizes = (l, 1, self.problem.p)
            return np.zeros((0, sizes[which]))
        if kind in ("polynomial", "deim"):
            out = self.polynomials[which].evaluate_columns(XiT[:l] if which == 2 else XiT)
            if kind == "deim":
                out += self.deim.evaluate_columns(XiT)
            out = out.T
        else:
            fn = (self.problem.functions.f, self.problem.functions.g, self.problem.functions.h)[which]
            args = [XiT[:l]] if which == 2 else [XiT[:l], XiT[l:]]
            res = (fn if N == 1 else fn.map(N))(*args)
            out = np.asarray(res.full(), dtype=float).T
        if np.isnan(XiT.min()):  # one fast pass (min propagates NaN); the mask only if needed
            out[np.isnan(XiT).any(axis=0)] = np.nan
        return out

    def reduce(self, X: ArrayLike) -> np.ndarray:
        """``W'x`` for rows of ``X`` (N, n); see :meth:`Basis.reduce`."""
        return self.basis.reduce(X)

    def lift(self, Z: ArrayLike) -> np.ndarray:
        """``V z`` for rows of ``Z`` (N, l); see :meth:`Basis.lift`."""
        return self.basis.lift(Z)

    def __reduce__(self) -> tuple:
        """Pickle by the serialization of :func:`reduction.save` (problems and basis by theirs)."""
        from .io import reduce_model

        return reduce_model(self)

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


class DEIMEntries:
    """``DEIMTerm.entries``: ``f_P`` compiled to NumPy (CasADi's ``map`` where that fails).

    Pickles as the serialized ``f_P`` and compiles it again (the same code, the same numbers).

    Attributes
    ----------
    function : casadi.Function
        ``f_P``: ``(y_S, u) ->`` the nonlinear cores of the selected entries of f.
    compiled : reduction.sxeval.NumpyFunction or None
        ``f_P`` compiled to NumPy, None where that is not possible.
    """

    __slots__ = ("function", "compiled")

    def __init__(self, function: ca.Function):
        self.function = function
        self.compiled = numpy_function(function)

    def __call__(self, YS: np.ndarray, UT: np.ndarray) -> np.ndarray:
        if self.compiled is not None:
            return self.compiled(YS, UT)[0]
        K = YS.shape[1]
        fn = self.function if K == 1 else self.function.map(K)
        return np.asarray(fn(YS, UT).full(), dtype=float)

    def __reduce__(self) -> tuple:
        from .io import reduce_entries

        return reduce_entries(self)


def _functions_sx(problem: problems.Problem):
    """``(f, g, h)`` as SX functions (MX ones expanded), or the originals if that fails."""
    fn = problem.functions
    if isinstance(problem.state, ca.SX):
        return ca.SX, (fn.f, fn.g, fn.h)
    try:
        return ca.SX, (fn.f.expand(), fn.g.expand(), fn.h.expand())
    except RuntimeError:  # MX nodes without an SX form (external functions, solvers)
        return ca.MX, (fn.f, fn.g, fn.h)


def _functions_of(problem: problems.Problem) -> tuple:
    fn = problem.functions
    return fn.f, fn.g, fn.h


@dataclass(frozen=True, eq=False)
class _SplitDegrees:
    """Row degrees and Taylor derivatives at 0 of ``f = A y + B u + c + P t(y_K)`` (an
    elementwise :class:`problems.splitting.AffineSplit`), with the interface of
    :class:`reduction.polynomial.RowDegrees` that :func:`project` uses.

    ``D^d f_i(0)[v_1, ..., v_d]`` is ``c_i + t(0)`` (d = 0), ``([A B] v)_i + t'(0) v[k_i]``
    (d = 1) and ``t^(d)(0) prod_j v_j[k_i]`` (d >= 2) on a row with ``t``; ``t`` is a scalar
    polynomial (checked by :func:`reduction.polynomial.row_degrees`).
    """

    degrees: np.ndarray
    J: Any = field(repr=False)  # [A B], shape (n, n + m)
    c: np.ndarray = field(repr=False)
    rows: np.ndarray = field(repr=False)
    columns: np.ndarray = field(repr=False)
    t_derivatives: np.ndarray = field(repr=False)  # t^(d)(0), d = 0..degree of t

    @property
    def polynomial(self) -> np.ndarray:
        return self.degrees >= 0

    def taylor(self, directions: np.ndarray, degree: int) -> np.ndarray:
        from .polynomial import _index_tuples

        directions = np.asarray(directions, dtype=float)
        r = directions.shape[1]
        td = self.t_derivatives[degree] if degree < self.t_derivatives.size else 0.0
        if degree == 0:
            out = self.c.copy()[:, None]
            out[self.rows, 0] += td
            return out
        if degree == 1:
            out = np.asarray(self.J @ directions, dtype=float)
            out[self.rows] += td * directions[self.columns]
            return out
        idx = _index_tuples(r, degree)
        out = np.zeros((self.c.size, idx.shape[0]))
        if td != 0:
            picked = directions[self.columns]  # (rows, r)
            out[self.rows] = td * np.prod(picked[:, idx], axis=2)
        return out


def _split_degrees(problem: problems.Problem, *, max_degree: int, seed: int):
    """:class:`_SplitDegrees` of ``problem``'s right-hand side from its (memoized) affine
    split, if that is elementwise (or affine) with a polynomial ``t`` of degree at most
    ``max_degree``; else None (then :func:`reduction.polynomial.row_degrees` on the whole
    graph, several times slower at n = 10^5)."""
    split = problems.split_of(problem, problems.problem_fingerprint(problem), general=False)
    if split is None or (split.nonlinear is not None and split.template is None):
        return None
    J = scipy.sparse.hstack([split.A, split.B]).tocsr()
    degrees = (np.diff(J.indptr) > 0).astype(int)
    rows = np.asarray(split.rows, dtype=np.intp)
    if split.template is None:
        return _SplitDegrees(degrees, J, np.asarray(split.c, float), rows[:0], rows[:0],
                             np.zeros(1))
    x = ca.SX.sym("x")
    rd_t = row_degrees(split.template(x), x, max_degree=max_degree, seed=seed)
    top = int(rd_t.degrees[0])
    if top < 0:
        return None
    t_derivatives = np.array([float(rd_t.taylor(np.ones((1, 1)), d)[0, 0])
                              for d in range(top + 1)])
    degrees[rows] = np.maximum(degrees[rows], top)
    degrees.setflags(write=False)
    return _SplitDegrees(degrees, J, np.asarray(split.c, float), rows,
                         np.asarray(split.columns, dtype=np.intp), t_derivatives)


def _check_int(name: str, value: Any, lowest: int) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < lowest:
        raise ValueError(f"{name}={value!r} must be an int >= {lowest}")
    return int(value)


def _check_box(box: Any, l: int) -> tuple[np.ndarray, np.ndarray]:
    try:
        lo, hi = (np.asarray(b, dtype=float) for b in box)
    except (TypeError, ValueError):
        raise ValueError(
            f"deim_box must be a pair (lo, hi) of arrays of shape ({l},), got {box!r}"
        ) from None
    lo, hi = np.broadcast_to(lo, (l,)).copy(), np.broadcast_to(hi, (l,)).copy()
    if not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi)) and np.all(lo < hi)):
        raise ValueError(f"deim_box must have finite lo < hi in every component, got {lo}, {hi}")
    return lo, hi


def _default_box(problem: problems.Problem, basis: Basis) -> tuple[np.ndarray, np.ndarray]:
    """Box around ``W'y*`` reaching every named initial state's reduced coordinates."""
    center = basis.reduce(problem.set_point[0])
    states = list(problem.initial_states.values())
    r = np.zeros(basis.rank)
    if states:
        r = np.abs(basis.reduce(np.array(states)) - center).max(axis=0)
    r = np.where(r > 0, r, r.max()) if np.any(r > 0) else np.ones(basis.rank)
    return center - r, center + r


def _sample_controls(problem: problems.Problem, count: int, rng: np.random.Generator) -> np.ndarray:
    """Uniform in the control box where it is finite, else ``u* + N(0, 1)``."""
    lo, hi = problem.control_bounds
    us = problem.set_point[1]
    finite = np.isfinite(lo) & np.isfinite(hi)
    U = us + rng.standard_normal((count, problem.m))
    U[:, finite] = rng.uniform(lo[finite], hi[finite], (count, int(finite.sum())))
    return U


def _snapshot_input(problem: problems.Problem, snapshots: Any) -> tuple[np.ndarray, np.ndarray]:
    """States (K, n) and controls (K, m) from an array, a pair or a Trajectory."""
    n, m = problem.n, problem.m
    if isinstance(snapshots, problems.Trajectory):
        Y, U = snapshots.y, snapshots.u
    elif isinstance(snapshots, tuple):
        if len(snapshots) != 2:
            raise ValueError(
                f"deim_snapshots must be states (K, n), a pair (states, controls) or a "
                f"Trajectory, got a tuple of length {len(snapshots)}"
            )
        Y, U = snapshots
    else:
        Y, U = snapshots, None
    Y = np.asarray(Y, dtype=float)
    if Y.ndim != 2 or Y.shape[1] != n or Y.shape[0] < 1:
        raise ValueError(
            f"deim_snapshots must hold states of shape (K, {n}), one per row, got shape "
            f"{Y.shape}"
        )
    if U is None:
        U = np.broadcast_to(problem.set_point[1], (Y.shape[0], m))
    U = np.asarray(U, dtype=float)
    if U.shape != (Y.shape[0], m):
        raise ValueError(
            f"the controls of deim_snapshots must have shape ({Y.shape[0]}, {m}), got {U.shape}"
        )
    if not (np.all(np.isfinite(Y)) and np.all(np.isfinite(U))):
        raise ValueError("deim_snapshots contain non-finite values")
    return Y, U


def _remainder(f_fn, affine, rows: np.ndarray, Y: np.ndarray, U: np.ndarray):
    """``N = f - f(0) - J(0) xi`` on ``rows`` at the points ``(Y, U)``.

    Returns ``f`` (q, K), ``N`` (K, r) and the Frobenius size of the three terms (N is exact
    only to rounding relative to it: the noise floor of its singular values).
    """
    f0, Jy, Ju = affine
    f = call_points(f_fn, Y, U).T
    lin = (Jy[rows] @ Y.T) + (Ju[rows] @ U.T)
    size = np.linalg.norm(f[rows]) + np.linalg.norm(lin)
    size += np.sqrt(Y.shape[0]) * np.linalg.norm(f0[rows])
    return f, (f[rows] - f0[rows, None] - lin).T, float(size)


def _nonlinear_inputs(expr: ca.SX, xi: ca.SX, n: int) -> np.ndarray:
    """States whose Jacobian entries in ``expr`` are not constant (sorted)."""
    J = ca.jacobian(expr, xi)
    if not J.nnz():
        return np.zeros(0, dtype=int)
    dep = np.asarray(ca.which_depends(J.nz[:], xi, 1, True), dtype=bool)
    cols = np.asarray(J.sparsity().get_col(), dtype=int)[dep]
    return np.unique(cols[cols < n])


def _additive_terms(e: ca.SX, sign: float = 1.0) -> list[tuple[float, ca.SX]]:
    """Split a scalar expression at its top-level sums: ``[(sign, term), ...]``."""
    if e.is_op(ca.OP_ADD) or e.is_op(ca.OP_SUB):
        return _additive_terms(e.dep(0), sign) + _additive_terms(
            e.dep(1), -sign if e.is_op(ca.OP_SUB) else sign
        )
    if e.is_op(ca.OP_NEG):
        return _additive_terms(e.dep(0), -sign)
    return [(sign, e)]


def _nonlinear_core(e: ca.SX, v: ca.SX) -> tuple[float, ca.SX]:
    """``e = a t + (affine in v)``: the scale a and the core t of a scalar expression.

    Drops top-level affine summands and peels constant factors and divisors off a single
    nonlinear summand (``0.5 (exp(y) - 1)`` gives ``(0.5, exp(y))``); N only sees the core.
    """
    a = 1.0
    while True:
        kept = [(sg, t) for sg, t in _additive_terms(e) if ca.which_depends(t, v, 2, True)[0]]
        if len(kept) != 1:
            core = ca.SX(0.0)
            for sg, t in kept:
                core = core + t if sg > 0 else core - t
            return a, core
        sg, e = kept[0]
        a *= sg
        if e.is_op(ca.OP_MUL) and (e.dep(0).is_constant() or e.dep(1).is_constant()):
            c, e = (e.dep(0), e.dep(1)) if e.dep(0).is_constant() else (e.dep(1), e.dep(0))
            a *= float(c)
        elif e.is_op(ca.OP_DIV) and e.dep(1).is_constant() and float(e.dep(1)) != 0.0:
            a /= float(e.dep(1))
            e = e.dep(0)
        else:
            return a, e


def _deim_term(problem, basis, f_fn, xi, f_x, rows, options: dict):
    """DEIM of the remainder N on ``rows`` of f; ``options``: the DEIM ``rank``, ``tol``,
    ``method`` and where it samples (``snapshots``, ``box``, ``samples``, ``seed``).

    Returns the term, the affine correction ``(fold0, fold1)`` for the reduced polynomial, the
    CasADi function ``f_P`` and the test data ``(Zt, Ut, F)`` with ``F = W'f(V Zt, Ut)``.
    """
    rank, tol, method = options["rank"], options["tol"], options["method"]
    snapshots, box = options["snapshots"], options["box"]
    samples, seed = options["samples"], options["seed"]
    n, m, l = problem.n, problem.m, basis.rank
    V, W = basis.V, basis.W_rhs
    zy, zu = np.zeros(n), np.zeros(m)
    affine = (
        np.asarray(f_fn(zy, zu).full(), dtype=float)[:, 0],
        problem.functions.f_y(zy, zu).sparse().tocsr(),
        problem.functions.f_u(zy, zu).sparse().tocsr(),
    )
    rng = np.random.default_rng(seed)
    if snapshots is not None:
        Y, U = _snapshot_input(problem, snapshots)
        source = "snapshots"
        if box is None:
            Z = basis.reduce(Y)
            box = (Z.min(axis=0), Z.max(axis=0))
    else:
        source = "box"
        box = _default_box(problem, basis) if box is None else box
        Y = basis.lift(rng.uniform(box[0], box[1], (samples, l)))
        U = _sample_controls(problem, samples, rng)
    _, S, size = _remainder(f_fn, affine, rows, Y, U)
    deim = _deim_basis(S, rank, tol, method, "deim_", size)
    indices = rows[deim.indices]
    projector = W[rows].T @ deim.interpolation_matrix()
    inputs = _nonlinear_inputs(f_x[indices.tolist()], xi, n)
    # f at the selected rows as a function of (y_S, u) (the other states enter linearly),
    # reduced to its nonlinear cores t: f_P = diag(a) t + affine, so N_P = diag(a) (t - its
    # affine part); a goes into the projector.
    ys, us = ca.SX.sym("y_S", inputs.size), ca.SX.sym("u", m)
    arg = ca.SX(n + m, 1)
    if inputs.size:
        arg[inputs.tolist()] = ys
    arg[n:] = us
    sel = ca.Function("f_sel", [xi], [f_x[indices.tolist()]])(arg)
    cores = [_nonlinear_core(sel[i], ca.vertcat(ys, us)) for i in range(indices.size)]
    projector = projector * np.array([c[0] for c in cores])
    f_P = ca.Function("f_P", [ys, us], [ca.vertcat(*[c[1] for c in cores])])
    entries = DEIMEntries(f_P)
    lift = V[inputs]
    # N_P = f_P - (its affine part at 0); that part is subtracted once, in the polynomial.
    P0 = np.asarray(f_P(np.zeros(inputs.size), zu).full(), dtype=float)
    J_P = ca.Function("J_P", [ys, us], [ca.jacobian(f_P(ys, us), ca.vertcat(ys, us))])
    JP0 = np.asarray(J_P(np.zeros(inputs.size), zu).full(), dtype=float).reshape(indices.size, -1)
    fold0 = -projector @ P0
    fold1 = -projector @ np.hstack([JP0[:, : inputs.size] @ lift, JP0[:, inputs.size :]])
    # Test points: lifted, uniform in the box, independent of the snapshots.
    trng = np.random.default_rng(seed + 1)
    Zt = trng.uniform(box[0], box[1], (_DEIM_TEST_POINTS, l))
    Ut = _sample_controls(problem, _DEIM_TEST_POINTS, trng)
    Ft, Nt, _ = _remainder(f_fn, affine, rows, basis.lift(Zt), Ut)
    tiny = np.finfo(float).tiny
    term_error = np.linalg.norm(Nt - deim.approximate(Nt), axis=1).max()
    term_error /= max(np.linalg.norm(Nt, axis=1).max(), tiny)
    error_bound = deim.bound_factor * deim.tail / max(np.linalg.norm(S, axis=1).max(), tiny)
    for a in (rows, indices, inputs, projector, lift):
        a.setflags(write=False)
    term = DEIMTerm(
        rows=rows, deim=deim, indices=indices, inputs=inputs, projector=projector, lift=lift,
        source=source, box=(np.array(box[0], dtype=float), np.array(box[1], dtype=float)),
        samples=Y.shape[0], test_points=_DEIM_TEST_POINTS, error_bound=float(error_bound),
        term_error=float(term_error), reduced_error=float("nan"), entries=entries,
    )
    return term, (fold0, fold1), f_P, (Zt, Ut, W.T @ Ft)


def _check_mass_basis(problem: problems.Problem, basis: Basis) -> None:
    """ValueError unless the basis fits the problem's mass matrix: ``test = M rhs_test``
    (a basis of the generalized methods) for a problem with M, no ``rhs_test`` without."""
    if effective_mass(problem.mass) is None:
        if basis.rhs_test is not None:
            raise ValueError(f"the basis has rhs_test (it was built for a problem with a mass "
                             f"matrix) but problem {problem.name!r} has none; build the basis "
                             "from this problem")
        return
    if basis.rhs_test is None:
        raise ValueError(f"problem {problem.name!r} has a mass matrix (M y' = f) but the basis has "
                         "no rhs_test (W_f with W_f' M V = I); build it from this problem with "
                         "a reduction method, or with Basis.generalized(V, W, problem.mass, ...)")
    MW = np.asarray(problem.mass @ basis.W_rhs, dtype=float)
    err = float(np.abs(MW - basis.W).max()) / max(float(np.abs(basis.W).max()), 1e-300)
    if not err <= 1e-10:
        raise ValueError(f"the basis was built for another mass matrix than problem "
                         f"{problem.name!r}'s (|M W_f - W| / |W| = {err:.3g}); build the basis "
                         "from this problem")


def _casadi_lift(problem, basis, fns, sym):
    """``W'f(V y_l, u)``, ``g(V y_l, u)``, ``h(V y_l)`` as expressions (O(n l) nodes)."""
    f_fn, g_fn, h_fn = fns
    l, m = basis.rank, problem.m
    yl, u = sym.sym("y", l), sym.sym("u", m)
    lifted = ca.DM(basis.V) @ yl
    rhs = ca.DM(basis.W_rhs.T) @ f_fn(lifted, u)
    cost = g_fn(lifted, u)
    output = h_fn(lifted) if problem.p else None
    return yl, u, rhs, cost, output


def project(
    problem: problems.Problem,
    basis: Basis,
    *,
    structure: str = "auto",
    max_degree: int = 3,
    seed: int = 0,
    deim_rank: int | None = None,
    deim_tol: float = 1e-5,
    deim_method: str = "qdeim",
    deim_snapshots: Any = None,
    deim_box: tuple[ArrayLike, ArrayLike] | None = None,
    deim_samples: int = 200,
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
    structure : {'auto', 'polynomial', 'deim', 'casadi'}
        ``'auto'``: rows of f that are polynomials of degree <= ``max_degree`` in ``(y, u)``
        (found by AD on the full model, checked at random points) are projected exactly
        (linear: ``W'AV``, ``W'B``; Burgers: an l x l x l tensor; Allen-Cahn: l^4); if any
        row is not, its affine part is projected exactly and the rest hyper-reduced by DEIM
        (see the module docstring). ``'polynomial'``: raise unless f, g and h are all
        polynomials. ``'deim'``: only the affine part of f is exact, every nonlinear term
        (polynomial or not) goes to DEIM. ``'casadi'``: no analysis; CasADi's
        ``Function.map`` of the lifted ``W'f(V y_l, u)`` (O(n l) per point, the plain
        baseline). g and h are exact polynomials when they are polynomials (except for
        ``'casadi'``), else evaluated by CasADi at ``V y_l`` (``model.evaluation`` says which).
    max_degree : int
        Highest degree tried (coefficient count grows like ``(l + m)^d / d!``).
    seed : int
        Seed of the random points of the detection and of the DEIM samples.
    deim_rank : int, optional
        DEIM rank m (at most the number of numerically nonzero singular values of the
        snapshots); default the smallest m with ``s_{m+1} <= deim_tol s_1``.
    deim_tol : float
        Singular-value threshold of the default rank (a warning if ``deim_samples`` are too
        few to reach it).
    deim_method : {'qdeim', 'deim'}
        Row selection, see :func:`reduction.deim.deim_indices`.
    deim_snapshots : array_like (K, n), pair of arrays (K, n) and (K, m), or Trajectory, optional
        States at which N is sampled (e.g. ``trajectory.y``; controls default to ``u*``).
        Default: ``deim_samples`` lifted states ``V z`` with z uniform in ``deim_box`` and
        controls uniform in the control bounds (``u* + N(0, 1)`` where unbounded): the
        reduced model evaluates N only at such states.
    deim_box : (lo, hi), optional
        Box of reduced coordinates, shapes (l,), for the default snapshots and the test
        points (pass the HJB domain, e.g. ``reduction.reduced_box(basis, a)``). Default:
        centred at ``W'y*``, reaching the reduced coordinates of every named initial state
        (``[-1, 1]^l`` around ``W'y*`` without any); with ``deim_snapshots``, the box of
        their reduced coordinates.
    deim_samples : int
        Number of default snapshots.

    Returns
    -------
    ReducedModel
        With ``structure='deim'``-type evaluation, ``model.deim`` reports the rank, the rows,
        the error bound and the errors measured against the exact projection at 64 test
        points lifted from the box.

        For a problem with q parameters (:mod:`problems.parametric`) the parameters stay
        symbolic: the result is the projection of ``problem.augmented()`` (state ``(y, p)``,
        ``p' = 0``) onto ``reduction.parametric.augmented_basis(basis, problem)``, a model of
        rank ``l + q`` in ``(W'y, p)`` whose ``full`` is the augmented problem (its
        ``basis`` has ``n + q`` rows). ``deim_box`` may then have shape (l,) (the parameter
        bounds are appended) or (l + q,); ``deim_snapshots`` are states of the augmented
        problem, shape (K, n + q).

    Raises
    ------
    ValueError
        ``basis.n != problem.n``, unknown ``structure`` or ``deim_method``,
        ``structure='polynomial'`` for a non-polynomial problem, a ``deim_rank`` larger than
        the snapshots allow, snapshots of the wrong shape.
    """
    t_start = time.perf_counter()
    if not isinstance(problem, problems.Problem):
        raise TypeError(f"problem must be a problems.Problem, got {type(problem).__name__}")
    if not isinstance(basis, Basis):
        raise TypeError(f"basis must be a reduction.Basis, got {type(basis).__name__}")
    check_choice("structure", structure, STRUCTURES)
    check_choice("deim_method", deim_method, DEIM_METHODS)
    if basis.n != problem.n:
        raise ValueError(
            f"basis has n={basis.n} rows but problem {problem.name!r} has n={problem.n} "
            f"states; build the basis from this problem"
        )
    if problem.parameters:
        return _project_parametric(
            problem, basis, structure=structure, max_degree=max_degree, seed=seed,
            deim_rank=deim_rank, deim_tol=deim_tol, deim_method=deim_method,
            deim_snapshots=deim_snapshots, deim_box=deim_box, deim_samples=deim_samples,
        )
    max_degree = _check_int("max_degree", max_degree, 1)
    deim_samples = _check_int("deim_samples", deim_samples, 1)
    if not (isinstance(deim_tol, (int, float, np.floating)) and 0.0 < deim_tol < 1.0):
        raise ValueError(f"deim_tol={deim_tol!r} must lie in (0, 1), e.g. 1e-5")
    n, m, l, p = problem.n, problem.m, basis.rank, problem.p
    _check_mass_basis(problem, basis)
    V, W = basis.V, basis.W_rhs  # W_f' f: the test vectors of the right-hand side
    box = _check_box(deim_box, l) if deim_box is not None else None
    sym, fns = _functions_sx(problem) if structure != "casadi" else (type(problem.state), None)
    if sym is ca.MX and structure in ("polynomial", "deim"):
        raise ValueError(
            f"structure={structure!r} needs a problem whose MX expressions expand to SX; "
            f"problem {problem.name!r} does not: pass structure='casadi'"
        )
    timings = {"analysis": 0.0, "deim": 0.0}
    if structure == "casadi" or sym is ca.MX:
        yl, u, rhs, cost, output = _casadi_lift(
            problem, basis, fns or _functions_of(problem), sym
        )
        evaluation = ("casadi", "casadi", "casadi" if p else None)
        polys, degrees, term = (None, None, None), (None, None, None), None
    else:
        f_fn, g_fn, h_fn = fns
        t = time.perf_counter()
        xi = ca.SX.sym("xi", n + m)
        g_x = g_fn(xi[:n], xi[n:])
        rd_f = (_split_degrees(problem, max_degree=max_degree, seed=seed)
                if structure != "deim" and n >= problems.SPLIT_MIN_N else None)
        f_x = None
        if rd_f is None:
            f_x = f_fn(xi[:n], xi[n:])
            rd_f = row_degrees(f_x, xi, max_degree=1 if structure == "deim" else max_degree,
                               seed=seed)
        rd_g = row_degrees(g_x, xi, max_degree=max_degree, seed=seed)
        rd_h = row_degrees(h_fn(xi[:n]), xi, max_degree=max_degree, seed=seed) if p else None
        timings["analysis"] = time.perf_counter() - t
        if structure == "polynomial":
            bad = [name for name, rd in (("f", rd_f), ("g", rd_g), ("h", rd_h))
                   if rd is not None and not np.all(rd.polynomial)]
            if bad:
                raise ValueError(
                    f"structure='polynomial' but the reduced {', '.join(bad)} of problem "
                    f"{problem.name!r} is not a polynomial of degree <= {max_degree} in "
                    f"(y_l, u); raise max_degree or pass structure='auto'"
                )
        dirs = np.zeros((n + m, l + m))
        dirs[:n, :l], dirs[n:, l:] = V, np.eye(m)
        # f: affine part of every row, higher terms of the polynomial rows.
        poly_rows = rd_f.polynomial
        T0, T1 = rd_f.taylor(dirs, 0), rd_f.taylor(dirs, 1)
        entries = [W.T @ T0, W.T @ T1]
        top = int(rd_f.degrees[poly_rows].max()) if np.any(poly_rows) else 1
        for d in range(2, top + 1):
            entries.append(W[poly_rows].T @ rd_f.taylor(dirs, d)[poly_rows])
        term = None
        if not np.all(poly_rows):
            t = time.perf_counter()
            if f_x is None:
                f_x = f_fn(xi[:n], xi[n:])
            term, (fold0, fold1), f_P, test = _deim_term(
                problem, basis, f_fn, xi, f_x, np.flatnonzero(~poly_rows),
                dict(rank=deim_rank, tol=deim_tol, method=deim_method, snapshots=deim_snapshots,
                     box=box, samples=deim_samples, seed=seed),
            )
            entries[0] = entries[0] + fold0
            entries[1] = entries[1] + fold1
            timings["deim"] = time.perf_counter() - t
        poly_f = PolynomialMap.from_taylor(entries, l + m)
        polys, degrees, evaluation = [poly_f], [poly_f.degree], ["deim" if term else "polynomial"]
        yl, u = ca.SX.sym("y", l), ca.SX.sym("u", m)
        xr = ca.vertcat(yl, u)
        rhs = poly_f.expression(xr)
        if term is not None:
            rhs = rhs + ca.DM(term.projector) @ f_P(ca.DM(term.lift) @ yl, u)
        for rd, k in ((rd_g, l + m), (rd_h, l)):
            if rd is None:
                polys.append(None), degrees.append(None), evaluation.append(None)
            elif np.all(rd.polynomial):
                top = int(rd.degrees.max())
                taylor = [rd.taylor(dirs[:, :k], d) for d in range(top + 1)]
                pm = PolynomialMap.from_taylor(taylor, k)
                polys.append(pm), degrees.append(pm.degree), evaluation.append("polynomial")
            else:
                polys.append(None), degrees.append(None), evaluation.append("casadi")
        lifted = ca.DM(V) @ yl if "casadi" in evaluation else None
        cost = polys[1].expression(xr) if polys[1] is not None else g_fn(lifted, u)
        output = None
        if p:
            output = polys[2].expression(yl) if polys[2] is not None else h_fn(lifted)
        polys, degrees, evaluation = tuple(polys), tuple(degrees), tuple(evaluation)
        if term is not None:
            term = replace(term, reduced_error=_reduced_error(poly_f, term, *test))
    ys, us = problem.set_point
    lo, hi = problem.control_bounds
    reduced = problems.Problem(
        state=yl, control=u, rhs=rhs, cost=cost, output=output, discount=problem.discount,
        control_bounds=(lo, hi), set_point=(ys @ basis.W, us),
        name=f"{problem.name}[{basis.method} l={l}]",
        initial_states={k: x @ basis.W for k, x in problem.initial_states.items()},
    )
    kind = "casadi" if evaluation[1] == "casadi" else evaluation[0]
    return ReducedModel(
        problem=reduced, basis=basis, full=problem, structure=kind, degrees=degrees,
        polynomials=polys, deim=term, evaluation=evaluation,
        timings=MappingProxyType(dict(timings, total=time.perf_counter() - t_start)),
    )


def _project_parametric(problem: problems.Problem, basis: Basis, *, deim_box, **options):
    """``project`` of the augmented problem onto ``blockdiag(V, I_q)`` (parameters as states)."""
    from .parametric import augmented_basis

    aug = augmented_basis(basis, problem)
    if deim_box is not None:
        lo, hi = _check_box(deim_box, basis.rank) if np.size(deim_box[0]) in (1, basis.rank) \
            else _check_box(deim_box, aug.rank)
        if lo.size == basis.rank:
            plo, phi = problem.parameter_bounds
            lo, hi = np.concatenate([lo, plo]), np.concatenate([hi, phi])
        deim_box = (lo, hi)
    return project(problem.augmented(), aug, deim_box=deim_box, **options)


def _reduced_error(poly_f: PolynomialMap, term: DEIMTerm, Zt, Ut, exact) -> float:
    """``max_j |F~_j - F_j| / max_j |F_j|`` at the test points, ``exact = F'`` of shape (l, T)."""
    XrT = np.vstack([Zt.T, Ut.T])
    approx = poly_f.evaluate_columns(XrT) + term.evaluate_columns(XrT)
    scale = max(np.linalg.norm(exact, axis=0).max(), np.finfo(float).tiny)
    return float(np.linalg.norm(approx - exact, axis=0).max() / scale)
