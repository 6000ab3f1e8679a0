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
scales, and ``None`` is returned if they differ.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from math import factorial

import casadi as ca
import numpy as np

__all__ = ["PolynomialMap", "polynomial_form"]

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


def _from_tensors(tensors: list[np.ndarray], q: int, k: int) -> PolynomialMap:
    monomials, coefficients = [], []
    for d, T in enumerate(tensors):
        if d == 0:
            monomials.append(np.zeros((1, 0), dtype=int))
            coefficients.append(T.reshape(q, 1))
            continue
        idx = np.array(list(itertools.combinations_with_replacement(range(k), d)), dtype=int)
        mult = np.array([np.prod([factorial(c) for c in np.bincount(r)]) for r in idx], dtype=float)
        coef = T[(slice(None),) + tuple(idx.T)] / mult  # (q, M_d)
        keep = np.any(coef != 0.0, axis=0)
        monomials.append(idx[keep])
        coefficients.append(coef[:, keep])
    return PolynomialMap(
        degree=len(tensors) - 1, n_in=k, n_out=q, monomials=tuple(monomials),
        coefficients=tuple(coefficients),
    )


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
