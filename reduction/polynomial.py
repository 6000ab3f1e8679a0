"""Exact polynomial form of a CasADi expression, for fast vectorized NumPy evaluation.

A reduced right-hand side ``W' f(V y_l, u)`` of a polynomial PDE (linear, Burgers' quadratic,
Allen-Cahn's cubic term) is a polynomial of low degree in ``xi = (y_l, u)`` whose
coefficients can be computed once from derivatives at 0: the coefficient of the monomial
``xi_{i1} ... xi_{id}`` (``i1 <= ... <= id``) is ``T[i1, ..., id] / prod(multiplicities!)``
with T the d-th derivative tensor. Evaluating it costs O(l * (l + m)^d / d!) per point,
independent of n.

:func:`polynomial_form` finds the degree by AD: structurally (the d-th derivative does not
depend on ``xi``), else numerically (the d-th derivative is the same at random points); in
both cases the resulting polynomial is compared with the expression at random points at three
scales, and ``None`` is returned if they differ. It differentiates the expression as a whole,
which is fine for a small expression but not for a reduced map built by lifting through a
large full model (the lifted graph has O(n l) nodes and its Jacobians are built densely).

:func:`row_degrees` works on the *full-order* expression ``f(xi)``, ``xi = (y, u)``, instead,
row by row and without forming any derivative tensor: it nests forward-mode directional
derivatives ``D_d = D^d f(xi)[v_1, ..., v_d]`` (symbolic directions ``v_j``, each step about as
large as f's graph) and gives row i the smallest d for which ``D_d`` of that row does not depend
on ``xi`` (structurally; then checked at random points). The reduced coefficients are then
``W' D^d f(0)[d_{i1}, ..., d_{id}]`` for the lifted directions ``d_i = (V e_i, 0)`` and
``(0, e_j)`` (:meth:`RowDegrees.taylor`), O(n) work per monomial.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from math import factorial

import casadi as ca
import numpy as np

from .sxeval import call_points

__all__ = ["PolynomialMap", "polynomial_form", "RowDegrees", "row_degrees"]

# Rows per block in PolynomialMap.__call__ (bounds the feature matrix to a few MB).
_CHUNK = 1 << 14


@dataclass(frozen=True, eq=False)
class PolynomialMap:
    """``xi -> sum_a c_a xi^a`` for all monomials of degree <= ``degree`` in k variables.

    Attributes
    ----------
    degree : int
    n_in : int
        Number k of variables.
    n_out : int
        Number q of outputs.
    monomials : tuple of ndarray
        ``monomials[d]`` has shape (M_d, d): the sorted index tuples of the degree-d terms
        kept (zero coefficients dropped).
    coefficients : tuple of ndarray
        ``coefficients[d]`` has shape (q, M_d).
    """

    degree: int
    n_in: int
    n_out: int
    monomials: tuple[np.ndarray, ...]
    coefficients: tuple[np.ndarray, ...]

    @property
    def terms(self) -> int:
        """Number of monomials kept."""
        return sum(c.shape[1] for c in self.coefficients)

    @classmethod
    def from_taylor(cls, entries: list[np.ndarray], n_in: int) -> "PolynomialMap":
        """Polynomial from its derivatives at 0 on sorted index tuples.

        Parameters
        ----------
        entries : list of ndarray
            ``entries[d]`` has shape (q, M_d): the d-th derivative tensor ``T_d[:, i1, ..., id]``
            for the index tuples ``itertools.combinations_with_replacement(range(n_in), d)``,
            in that order (``entries[0]`` of shape (q, 1) is the value at 0).
        n_in : int
            Number k of variables.

        Returns
        -------
        PolynomialMap
            Degree ``len(entries) - 1``; monomials with zero coefficients dropped.
        """
        q = entries[0].shape[0]
        monomials = [np.zeros((1, 0), dtype=int)]
        coefficients = [np.asarray(entries[0], dtype=float).reshape(q, 1)]
        for d in range(1, len(entries)):
            idx = _index_tuples(n_in, d)
            if entries[d].shape != (q, idx.shape[0]):
                raise ValueError(
                    f"entries[{d}] must have shape ({q}, {idx.shape[0]}), got {entries[d].shape}"
                )
            coef = entries[d] / _multiplicities(idx)
            keep = np.any(coef != 0.0, axis=0)
            monomials.append(idx[keep])
            coefficients.append(coef[:, keep])
        return cls(
            degree=len(entries) - 1, n_in=n_in, n_out=q, monomials=tuple(monomials),
            coefficients=tuple(coefficients),
        )

    def __call__(self, Xi: np.ndarray) -> np.ndarray:
        """Evaluate at the rows of ``Xi`` (N, k); returns (N, q)."""
        return self.evaluate_columns(Xi.T).T

    def evaluate_columns(self, XT: np.ndarray) -> np.ndarray:
        """Evaluate at the columns of ``XT`` (k, N); returns (q, N) (no transposes)."""
        N = XT.shape[1]
        out = np.empty((self.n_out, N))
        for s in range(0, N, _CHUNK):
            Xc = XT[:, s : s + _CHUNK]
            acc = out[:, s : s + _CHUNK]
            acc[...] = self.coefficients[0]  # constant term
            for d in range(1, self.degree + 1):
                idx = self.monomials[d]
                if idx.shape[0] == 0:
                    continue
                phi = Xc[idx[:, 0]]
                for j in range(1, d):
                    phi *= Xc[idx[:, j]]
                acc += self.coefficients[d] @ phi
        return out

    def expression(self, xi: ca.SX) -> ca.SX:
        """The polynomial as a CasADi expression in the symbol ``xi`` (k, 1); shape (q, 1)."""
        terms = [ca.DM(self.coefficients[0])]
        for d in range(1, self.degree + 1):
            for col, idx in enumerate(self.monomials[d]):
                mono = xi[int(idx[0])]
                for j in idx[1:]:
                    mono = mono * xi[int(j)]
                terms.append(ca.DM(self.coefficients[d][:, col]) * mono)
        out = terms[0]
        for t in terms[1:]:
            out = out + t
        return out


def _taylor_tensors(expr, xi, degree: int) -> list[np.ndarray]:
    """Derivative tensors T_0..T_degree at 0, T_d of shape (q,) + (k,) * d."""
    q, k = expr.shape[0], xi.shape[0]
    zero = np.zeros(k)
    tensors, D = [], expr
    for d in range(degree + 1):
        val = np.asarray(ca.Function("D", [xi], [D])(zero).full(), dtype=float)
        tensors.append(val.reshape((q,) + (k,) * d, order="F"))
        if d < degree:
            D = ca.jacobian(ca.vec(D), xi)
    return tensors


def _index_tuples(k: int, d: int) -> np.ndarray:
    """Sorted index tuples of degree d in k variables, shape (M_d, d)."""
    idx = list(itertools.combinations_with_replacement(range(k), d))
    return np.array(idx, dtype=int).reshape(-1, d)


def _multiplicities(idx: np.ndarray) -> np.ndarray:
    """``prod(multiplicity!)`` of each index tuple (Taylor coefficient = T / this)."""
    return np.array([np.prod([factorial(c) for c in np.bincount(r)]) for r in idx], dtype=float)


def _from_tensors(tensors: list[np.ndarray], q: int, k: int) -> PolynomialMap:
    entries = [T.reshape(q, 1) if d == 0 else T[(slice(None),) + tuple(_index_tuples(k, d).T)]
               for d, T in enumerate(tensors)]
    return PolynomialMap.from_taylor(entries, k)


def _structural_degree(expr, xi, max_degree: int) -> int | None:
    D = expr
    for d in range(max_degree + 1):
        if not ca.depends_on(D, xi):
            return d
        if d < max_degree:
            D = ca.jacobian(ca.vec(D), xi)
    return None


def _numerical_degree(expr, xi, max_degree: int, points: np.ndarray) -> int | None:
    D = expr
    for d in range(max_degree + 1):
        fn = ca.Function("D", [xi], [D]).map(points.shape[0])
        vals = np.asarray(fn(points.T).full(), dtype=float)
        ref = vals[:, :1]
        if np.all(np.isfinite(vals)) and np.abs(vals - ref).max() <= 1e-10 * (1 + np.abs(ref).max()):
            return d
        if d < max_degree:
            D = ca.jacobian(ca.vec(D), xi)
    return None


def polynomial_form(
    expr: ca.SX, xi: ca.SX, *, max_degree: int = 3, seed: int = 0, points: int = 8, rtol: float = 1e-10
) -> PolynomialMap | None:
    """Exact polynomial of ``expr`` in ``xi`` if it is one of degree <= ``max_degree``.

    Parameters
    ----------
    expr : casadi.SX, shape (q, 1)
    xi : casadi.SX, shape (k, 1)
        Pure symbol; ``expr`` depends on nothing else.
    max_degree : int
    seed : int
        Seed of the random test points.
    points : int
        Number of random points per scale (scales 0.1, 1, 10) for the numerical degree test
        and the final comparison.
    rtol : float
        Accepted ``max |poly - expr| / max(1, max |expr|)`` at each scale.

    Returns
    -------
    PolynomialMap or None
        ``None`` if ``expr`` is not (verified to be) such a polynomial.
    """
    if not isinstance(expr, ca.SX):
        return None
    q, k = expr.shape[0], xi.shape[0]
    rng = np.random.default_rng(seed)
    test = [scale * rng.standard_normal((points, k)) for scale in (0.1, 1.0, 10.0)]
    degree = _structural_degree(expr, xi, max_degree)
    if degree is None:
        degree = _numerical_degree(expr, xi, max_degree, test[1])
    if degree is None:
        return None
    poly = _from_tensors(_taylor_tensors(expr, xi, degree), q, k)
    fn = ca.Function("F", [xi], [expr]).map(points)
    for P in test:
        exact = np.asarray(fn(P.T).full(), dtype=float).T
        if not np.all(np.isfinite(exact)):
            return None
        if np.abs(poly(P) - exact).max() > rtol * max(1.0, np.abs(exact).max()):
            return None
    return poly


def _depends_rows(expr, xi) -> np.ndarray:
    """Bool per row of the column ``expr``: does it (structurally) depend on ``xi``?"""
    q = expr.shape[0]
    out = np.zeros(q, dtype=bool)
    if expr.nnz():
        out[np.asarray(expr.sparsity().row(), dtype=int)] = ca.which_depends(expr, xi, 1, True)
    return out


@dataclass(frozen=True, eq=False)
class RowDegrees:
    """Per-row polynomial degree of a (large) column expression and its derivatives at any point.

    Attributes
    ----------
    degrees : ndarray of int, shape (q,)
        Degree of each row in ``xi``, or -1 where the row is not (verified to be) a polynomial
        of degree <= ``max_degree``.
    max_degree : int
    n_in : int
        Number k of variables.
    derivatives : tuple of casadi.Function
        ``derivatives[d]``: ``(xi, v_1, ..., v_d) -> D^d expr(xi)[v_1, ..., v_d]``, shape
        (q, 1), for ``d = 0..max(1, max_degree)``.
    """

    degrees: np.ndarray
    max_degree: int
    n_in: int
    derivatives: tuple = field(repr=False)

    @property
    def polynomial(self) -> np.ndarray:
        """Bool mask of the polynomial rows, shape (q,)."""
        return self.degrees >= 0

    def taylor(self, directions: np.ndarray, degree: int) -> np.ndarray:
        """``D^d expr(0)[d_{i1}, ..., d_{id}]`` for all sorted index tuples of the directions.

        Parameters
        ----------
        directions : ndarray, shape (k, r)
            Directions ``d_i`` as columns.
        degree : int
            ``0 <= degree < len(derivatives)``.

        Returns
        -------
        ndarray, shape (q, M_d)
            Columns in the order of ``combinations_with_replacement(range(r), degree)``:
            the entries :meth:`PolynomialMap.from_taylor` takes.
        """
        directions = np.asarray(directions, dtype=float)
        k, r = directions.shape
        fn = self.derivatives[degree]
        if degree == 0:
            return call_points(fn, np.zeros((1, k))).T
        idx = _index_tuples(r, degree)
        args = [np.zeros((idx.shape[0], k))] + [directions[:, idx[:, j]].T for j in range(degree)]
        return call_points(fn, *args).T


def row_degrees(
    expr: ca.SX,
    xi: ca.SX,
    *,
    max_degree: int = 3,
    seed: int = 0,
    points: int = 4,
    rtol: float = 1e-10,
) -> RowDegrees:
    """Polynomial degree of each row of ``expr`` in ``xi``, by nested directional derivatives.

    Row i gets the smallest d <= ``max_degree`` for which ``D^d expr_i(xi)[v_1, ..., v_d]``
    (symbolic directions) does not depend on ``xi``; each row found so is then compared with
    its Taylor polynomial at 0 at ``points`` random points at each of the scales 0.1, 1, 10
    and marked -1 if they differ (piecewise definitions such as ``floor`` pass the structural
    test but not this one). The work is a few times that of evaluating ``expr``: no
    derivative tensor is formed, so this suits full-order models with 10^4 and more states.

    Parameters
    ----------
    expr : casadi.SX, shape (q, 1)
    xi : casadi.SX, shape (k, 1)
        Pure symbol; ``expr`` depends on nothing else.
    max_degree : int
        At least 1.
    seed : int
        Seed of the random test points.
    points : int
        Random points per scale.
    rtol : float
        Accepted ``max |taylor_i - expr_i| / max(1, max |expr_i|)`` per row and scale.

    Returns
    -------
    RowDegrees
    """
    if (isinstance(max_degree, bool) or not isinstance(max_degree, (int, np.integer))
            or max_degree < 1):
        raise ValueError(f"max_degree={max_degree!r} must be an int >= 1")
    q, k = expr.shape[0], xi.shape[0]
    degrees = np.full(q, -1)
    D, vs = [expr], []
    for d in range(max_degree + 1):
        degrees[(~_depends_rows(D[d], xi)) & (degrees < 0)] = d
        if d == max_degree or (d >= 1 and np.all(degrees >= 0)):
            break
        vs.append(ca.SX.sym(f"v{d + 1}", k))
        D.append(ca.jtimes(D[d], xi, vs[-1]))
    fns = tuple(ca.Function(f"D{d}", [xi] + vs[:d], [D[d]]) for d in range(len(D)))
    poly = degrees >= 0
    if np.any(poly):
        top = int(degrees[poly].max())
        rng = np.random.default_rng(seed)
        scales = np.repeat([0.1, 1.0, 10.0], points)
        P = scales[:, None] * rng.standard_normal((scales.size, k))  # one point per row
        exact = call_points(fns[0], P)
        taylor = call_points(fns[0], np.zeros((1, k)))
        for d in range(1, top + 1):
            taylor = taylor + call_points(fns[d], np.zeros_like(P), *([P] * d)) / factorial(d)
        for block in np.split(np.arange(scales.size), 3):  # per scale
            E, T = exact[block], taylor[block]
            with np.errstate(invalid="ignore"):
                err = np.abs(T - E).max(axis=0)
                tol = rtol * np.maximum(1.0, np.abs(E).max(axis=0))
                ok = np.isfinite(E).all(axis=0) & (err <= tol)
            degrees[poly & ~ok] = -1
    degrees.setflags(write=False)
    return RowDegrees(degrees=degrees, max_degree=max_degree, n_in=k, derivatives=fns)
