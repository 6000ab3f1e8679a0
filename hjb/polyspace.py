"""Tensor polynomial spaces on a box: index sets, values, gradients and transport terms.

A :class:`PolynomialSpace` spans ``phi_a(x) = prod_i p_{a_i}(t_i)`` over a set of
multi-indices ``a``, where ``t = (2x - lo - hi) / (hi - lo)`` maps the box onto
``[-1, 1]^d`` and ``p_n`` is the Legendre (orthonormal for the uniform measure) or
Chebyshev polynomial of degree n. Every evaluation works from the 1-D tables
``p_n(t_i)``, ``p_n'(t_i)`` (three-term recurrences) in numba kernels over the points.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np
from numpy.typing import ArrayLike

from problems.container import check_choice

__all__ = ["PolynomialSpace", "INDEX_SETS", "FAMILIES", "multi_indices"]

#: Multi-index sets: ``|a|_1 <= degree`` or ``prod(a_i + 1) <= degree + 1``.
INDEX_SETS = {"total": "|a|_1 <= degree", "hyperbolic": "prod(a_i + 1) <= degree + 1"}
#: 1-D polynomial families.
FAMILIES = ("legendre", "chebyshev")


def multi_indices(d: int, degree: int, kind: str = "total") -> np.ndarray:
    """Multi-indices of the total-degree or hyperbolic-cross set, shape (K, d).

    Sorted by total degree, then lexicographically (the constant comes first).
    ``total``: ``K = binom(d + degree, d)``; ``hyperbolic``: ``prod(a_i + 1) <= degree + 1``.
    """
    check_choice("index_set", kind, INDEX_SETS)
    out: list[tuple[int, ...]] = []

    def grow(prefix: tuple[int, ...], budget: int) -> None:
        if len(prefix) == d:
            out.append(prefix)
            return
        n = 0
        while True:
            if kind == "total":
                if n > budget:
                    break
                rest = budget - n
            else:
                if (n + 1) > budget:
                    break
                rest = budget // (n + 1)
            grow(prefix + (n,), rest)
            n += 1

    grow((), degree if kind == "total" else degree + 1)
    idx = np.array(out, dtype=np.int64).reshape(-1, d)
    order = np.lexsort(tuple(idx[:, ::-1].T) + (idx.sum(axis=1),))
    return idx[order]


def _tables(t: np.ndarray, degree: int, family: str) -> tuple[np.ndarray, np.ndarray]:
    """``p_n(t)`` and ``p_n'(t)`` for n = 0..degree, shapes (..., degree + 1)."""
    P = np.empty(t.shape + (degree + 1,))
    D = np.empty_like(P)
    P[..., 0], D[..., 0] = 1.0, 0.0
    if degree >= 1:
        P[..., 1], D[..., 1] = t, 1.0
    for n in range(1, degree):
        if family == "legendre":  # (n+1) P_{n+1} = (2n+1) t P_n - n P_{n-1}
            P[..., n + 1] = ((2 * n + 1) * t * P[..., n] - n * P[..., n - 1]) / (n + 1)
            D[..., n + 1] = ((2 * n + 1) * (P[..., n] + t * D[..., n]) - n * D[..., n - 1]) / (n + 1)
        else:  # T_{n+1} = 2 t T_n - T_{n-1}
            P[..., n + 1] = 2 * t * P[..., n] - P[..., n - 1]
            D[..., n + 1] = 2 * (P[..., n] + t * D[..., n]) - D[..., n - 1]
    n = np.arange(degree + 1)
    scale = np.sqrt(2 * n + 1.0) if family == "legendre" else np.where(n > 0, np.sqrt(2.0), 1.0)
    return P * scale, D * scale


@dataclass(frozen=True, eq=False)
class PolynomialSpace:
    """Span of tensor polynomials ``phi_a`` on the box ``[lo, hi]``.

    With an ``anchor`` x0 the basis is ``phi_a(x) - phi_a(x0)`` without the constant, so
    every element vanishes at x0 (the value function is pinned to 0 at the equilibrium).

    Attributes
    ----------
    lo, hi : ndarray, shape (d,)
    indices : ndarray of int, shape (K, d)
    family : str
    index_set : str
    degree : int
    anchor : ndarray, shape (d,), or None
    offsets : ndarray, shape (K,)
        ``phi_a(anchor)`` (zeros without an anchor).
    """

    lo: np.ndarray
    hi: np.ndarray
    indices: np.ndarray
    family: str
    index_set: str
    degree: int
    anchor: np.ndarray | None
    offsets: np.ndarray

    @classmethod
    def create(cls, lo: ArrayLike, hi: ArrayLike, degree: int, *, index_set: str = "total",
               family: str = "legendre", anchor: ArrayLike | None = None) -> "PolynomialSpace":
        """The space of ``index_set`` polynomials of ``degree`` on ``[lo, hi]``.

        Raises
        ------
        ValueError
            For an unknown ``index_set`` or ``family``, a degree below 1, or a box with
            ``lo >= hi``.
        """
        check_choice("family", family, FAMILIES)
        if isinstance(degree, bool) or not isinstance(degree, (int, np.integer)) or degree < 1:
            raise ValueError(f"degree={degree!r} must be an int >= 1")
        lo = np.array(lo, dtype=float).reshape(-1)
        hi = np.array(hi, dtype=float).reshape(-1)
        if lo.shape != hi.shape or lo.size == 0 or not (np.all(np.isfinite(lo)) and np.all(np.isfinite(hi))) \
                or np.any(lo >= hi):
            raise ValueError(f"the box needs finite lo < hi of the same shape (d,), got lo={lo.tolist()}, "
                             f"hi={hi.tolist()}")
        idx = multi_indices(lo.size, int(degree), index_set)
        offsets = np.zeros(idx.shape[0])
        x0 = None
        if anchor is not None:
            x0 = np.array(anchor, dtype=float).reshape(-1)
            if x0.shape != lo.shape:
                raise ValueError(f"anchor must have shape ({lo.size},), got {np.shape(anchor)}")
            idx = idx[idx.sum(axis=1) > 0]  # no constant: phi_a - phi_a(x0) spans the rest
        space = cls(lo=lo, hi=hi, indices=idx, family=family, index_set=index_set,
                    degree=int(degree), anchor=x0, offsets=offsets[: idx.shape[0]])
        if x0 is not None:
            offsets = space._raw_values(x0[None, :])[0]
            object.__setattr__(space, "offsets", offsets)
        for a in (space.lo, space.hi, space.indices, space.offsets) + ((x0,) if x0 is not None else ()):
            a.flags.writeable = False
        return space

    @property
    def ndim(self) -> int:
        """Dimension d of the box."""
        return self.lo.size

    @property
    def size(self) -> int:
        """Number K of basis functions."""
        return self.indices.shape[0]

    # -- internals --------------------------------------------------------------------------
    def _scaled(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = (2.0 * X - (self.lo + self.hi)) / (self.hi - self.lo)
        L, D = _tables(t, self.degree, self.family)  # (n, d, p + 1)
        return L, np.ascontiguousarray(D * (2.0 / (self.hi - self.lo))[None, :, None])

    def _raw_values(self, X: np.ndarray) -> np.ndarray:
        L, _ = self._scaled(X)
        out = np.empty((X.shape[0], self.size))
        _values_kernel(L, self.indices, np.zeros(self.size), out)
        return out

    # -- evaluation ---------------------------------------------------------------------------
    def basis_values(self, X: np.ndarray) -> np.ndarray:
        """``phi_a(x)`` (minus ``offsets``) at the rows of X (n, d), shape (n, K)."""
        X = np.asarray(X, dtype=float)
        L, _ = self._scaled(X)
        out = np.empty((X.shape[0], self.size))
        _values_kernel(L, self.indices, np.ascontiguousarray(self.offsets), out)
        return out

    def _coefficients(self, coefficients: np.ndarray) -> np.ndarray:
        """``coefficients`` as a contiguous (K,) float array: the kernels index them without
        bounds checks, so another length would read outside the array."""
        c = np.ascontiguousarray(coefficients, dtype=float)
        if c.shape != (self.size,):
            raise ValueError(f"coefficients has shape {c.shape}, but the space (degree "
                             f"{self.degree}, index_set={self.index_set!r}) has K={self.size} "
                             "basis functions; pass one coefficient per basis function")
        return c

    def evaluate(self, coefficients: np.ndarray, X: np.ndarray) -> np.ndarray:
        """``sum_a c_a phi_a(x)`` at the rows of X (n, d), shape (n,)."""
        c = self._coefficients(coefficients)
        X = np.asarray(X, dtype=float)
        L, _ = self._scaled(X)
        out = np.empty(X.shape[0])
        _evaluate_kernel(L, self.indices, c, float(c @ self.offsets), out)
        return out

    def gradient(self, coefficients: np.ndarray, X: np.ndarray) -> np.ndarray:
        """Gradient of ``sum_a c_a phi_a`` at the rows of X (n, d), shape (n, d).

        ``d_i phi_a = (prod_{k<i} p_{a_k}) p'_{a_i} (prod_{k>i} p_{a_k})`` from prefix and
        suffix products.
        """
        X = np.asarray(X, dtype=float)
        L, D = self._scaled(X)
        out = np.empty(X.shape)
        _gradient_kernel(L, D, self.indices, self._coefficients(coefficients), out)
        return out

    def transport(self, X: np.ndarray, F: np.ndarray, discount: float) -> np.ndarray:
        """Rows of the generalized HJB operator: ``discount phi_a(x) - D phi_a(x) . F(x)``.

        Parameters
        ----------
        X : ndarray, shape (n, d)
            Points.
        F : ndarray, shape (n, d)
            Velocities ``f(x, u_pi(x))`` at the points.
        discount : float

        Returns
        -------
        ndarray, shape (n, K)
        """
        X = np.asarray(X, dtype=float)
        L, D = self._scaled(X)
        out = np.empty((X.shape[0], self.size))
        _transport_kernel(L, D, np.ascontiguousarray(F, dtype=float), self.indices,
                          np.ascontiguousarray(self.offsets), float(discount), out)
        return out


# Kernels over points j (parallel) and basis functions a; L, D are the 1-D tables (n, d, p + 1).
@nb.njit(cache=True, parallel=True)
def _values_kernel(L, idx, offsets, out):
    n, d = L.shape[0], L.shape[1]
    K = idx.shape[0]
    for j in nb.prange(n):
        for a in range(K):
            v = 1.0
            for k in range(d):
                v *= L[j, k, idx[a, k]]
            out[j, a] = v - offsets[a]


@nb.njit(cache=True, parallel=True)
def _evaluate_kernel(L, idx, c, shift, out):
    n, d = L.shape[0], L.shape[1]
    K = idx.shape[0]
    for j in nb.prange(n):
        s = 0.0
        for a in range(K):
            v = c[a]
            for k in range(d):
                v *= L[j, k, idx[a, k]]
            s += v
        out[j] = s - shift


@nb.njit(cache=True, parallel=True)
def _gradient_kernel(L, D, idx, c, out):
    n, d = L.shape[0], L.shape[1]
    K = idx.shape[0]
    for j in nb.prange(n):
        g = np.zeros(d)
        pre = np.empty(d + 1)
        for a in range(K):
            pre[0] = c[a]
            for k in range(d):
                pre[k + 1] = pre[k] * L[j, k, idx[a, k]]
            suf = 1.0
            for k in range(d - 1, -1, -1):
                g[k] += pre[k] * D[j, k, idx[a, k]] * suf
                suf *= L[j, k, idx[a, k]]
        for k in range(d):
            out[j, k] = g[k]


@nb.njit(cache=True, parallel=True)
def _transport_kernel(L, D, F, idx, offsets, discount, out):
    n, d = L.shape[0], L.shape[1]
    K = idx.shape[0]
    for j in nb.prange(n):
        for a in range(K):
            # Forward mode: (val + eps der) = prod_k (p_k + eps p_k' F_k).
            val = 1.0
            der = 0.0
            for k in range(d):
                ln = L[j, k, idx[a, k]]
                der = der * ln + val * D[j, k, idx[a, k]] * F[j, k]
                val *= ln
            out[j, a] = discount * (val - offsets[a]) - der
