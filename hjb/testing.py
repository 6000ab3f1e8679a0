"""Problems with known solutions, shared by the tests and the benchmark.

- :func:`manufactured`: a nonlinear, non-quadratic problem built so that
  ``V(z) = z'Pz + c |z|**4`` solves the discounted HJB exactly.
- :func:`linear_quadratic`: ``f = Ax + Bu``, ``g = x'Qx + u'Ru`` with the exact value
  ``x'Px`` from the ARE shifted by half the discount.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import ArrayLike

from .controls import control_grid
from .grid import Grid

__all__ = ["Manufactured", "manufactured", "LinearQuadratic", "linear_quadratic"]


def _row_sums(A: np.ndarray) -> np.ndarray:
    """``A.sum(axis=1)`` of an (n, k) array, a column at a time (as NumPy adds the columns
    of a short row, but 5-10x faster than its reduction over the short axis)."""
    out = A[:, 0].copy()
    for j in range(1, A.shape[1]):
        out += A[:, j]
    return out


def _times(U: np.ndarray, Bt: np.ndarray) -> np.ndarray:
    """``U @ Bt`` for U (n, m), Bt (m, l); for m = 1 the outer product by broadcasting (one
    product per entry either way, and 5x faster than the matrix product)."""
    return U * Bt if Bt.shape[0] == 1 else U @ Bt


@dataclass(frozen=True)
class Manufactured:
    """``f(z, u) = Az - 0.5 z**3 + Bu``, ``g(z, u) = q(z) + R|u|**2``, discount lambda > 0.

    ``q = lambda V - DV.(Az - 0.5 z**3) + |B'DV|**2 / (4R)`` makes ``V(z) = z'Pz + c|z|**4``
    the exact solution of ``lambda V + max_u {-f.DV - g} = 0`` with the feedback
    ``u* = -B'DV / (2R)``.

    Attributes
    ----------
    A : ndarray, shape (l, l)
    B : ndarray, shape (l, m)
    P : ndarray, shape (l, l)
    c, R, discount : float
    lo, hi : ndarray, shape (l,)
        The box; ``q >= 0`` and u* inside ``controls``' range were checked on it by sampling.
    controls : ndarray, shape (K, m)
        Product control set containing u* on the box.
    """

    A: np.ndarray
    B: np.ndarray
    P: np.ndarray
    c: float
    R: float
    discount: float
    lo: np.ndarray
    hi: np.ndarray
    controls: np.ndarray

    @property
    def ndim(self) -> int:
        return self.A.shape[0]

    def value(self, Z: ArrayLike) -> np.ndarray:
        """Exact value ``z'Pz + c |z|**4``, shape (n, l) -> (n,)."""
        Z = np.asarray(Z, dtype=float)
        return ((Z @ self.P) * Z).sum(axis=1) + self.c * (Z**2).sum(axis=1) ** 2

    def gradient(self, Z: ArrayLike) -> np.ndarray:
        """Exact gradient ``2Pz + 4c|z|**2 z``, shape (n, l) -> (n, l)."""
        Z = np.asarray(Z, dtype=float)
        return 2.0 * Z @ self.P + 4.0 * self.c * (Z**2).sum(axis=1)[:, None] * Z

    def drift(self, Z: np.ndarray) -> np.ndarray:
        return Z @ self.A.T - 0.5 * (Z * Z * Z)  # not Z**3: np.power is ~100x slower

    def f(self, Z: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Dynamics, (n, l), (n, m) -> (n, l)."""
        return self.drift(Z) + _times(U, self.B.T)

    def state_cost(self, Z: np.ndarray) -> np.ndarray:
        """q(z), shape (n, l) -> (n,)."""
        Z = np.asarray(Z, dtype=float)
        r2 = _row_sums(Z * Z)
        PZ = Z @ self.P
        V = _row_sums(PZ * Z) + self.c * r2 * r2
        DV = 2.0 * PZ + (4.0 * self.c * r2)[:, None] * Z
        BDV = DV @ self.B
        return (self.discount * V - _row_sums(DV * self.drift(Z))
                + _row_sums(BDV * BDV) / (4.0 * self.R))

    def g(self, Z: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Running cost, (n, l), (n, m) -> (n,)."""
        return self.state_cost(Z) + self.R * _row_sums(U**2)

    def optimal_control(self, Z: ArrayLike) -> np.ndarray:
        """Exact feedback ``-B'DV / (2R)``, shape (n, l) -> (n, m)."""
        return -(self.gradient(Z) @ self.B) / (2.0 * self.R)

    def grid(self, n: int) -> Grid:
        """Grid with n nodes per axis on the problem's box."""
        return Grid.uniform(self.lo, self.hi, [n] * self.ndim)

    def test_points(self, n: int = 50, *, seed: int = 0, fraction: float = 0.5) -> np.ndarray:
        """n points uniform in the inner ``fraction`` of the box (centred), shape (n, l)."""
        rng = np.random.default_rng(seed)
        mid, half = 0.5 * (self.lo + self.hi), 0.5 * (self.hi - self.lo)
        return mid + fraction * half * rng.uniform(-1.0, 1.0, (n, self.ndim))


def manufactured(l: int, *, c: float = 0.5, R: float = 1.0, discount: float = 0.5,
                 control_step: float = 0.05) -> Manufactured:
    """The manufactured problem in dimension l = 1, ..., 4 on the box [-1, 1]**l.

    ``P = diag(1, 0.8, 0.6, 0.5)``, ``A = -0.5 I + 0.8 (E_+1 - E_-1)`` (a stable rotation),
    ``B = (1, 0.5, -0.5, 0.25)'`` (first l entries, one input), ``c = 0.5``, ``R = 1``,
    ``lambda = 0.5``. The controls are equidistant with step ``control_step`` on the
    smallest symmetric interval (a multiple of 0.5) holding u* on the box.

    Raises
    ------
    ValueError
        If q < 0 somewhere on the box (checked on 10**5 seeded samples and the corners).
    """
    if l not in (1, 2, 3, 4):
        raise ValueError(f"l={l!r}: the manufactured problem is defined for l in 1..4")
    P = np.diag([1.0, 0.8, 0.6, 0.5][:l])
    A = -0.5 * np.eye(l) + 0.8 * (np.eye(l, k=1) - np.eye(l, k=-1))
    B = np.array([1.0, 0.5, -0.5, 0.25][:l])[:, None]
    lo, hi = -np.ones(l), np.ones(l)
    probe = Manufactured(A, B, P, c, R, discount, lo, hi, np.zeros((1, 1)))
    rng = np.random.default_rng(12345)
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * l, indexing="ij")).reshape(l, -1).T
    Z = np.concatenate([rng.uniform(lo, hi, (100_000, l)), corners])
    qmin = float(probe.state_cost(Z).min())
    if qmin < 0:
        raise ValueError(f"q(z) = {qmin:.3g} < 0 on the box: change c, R or the discount")
    umax = float(np.abs(probe.optimal_control(Z)).max())
    bound = 0.5 * np.ceil(umax / 0.5)
    count = int(round(2 * bound / control_step)) + 1
    controls = control_grid((-bound, bound, count))
    return Manufactured(A, B, P, c, R, discount, lo, hi, controls)


@dataclass(frozen=True)
class LinearQuadratic:
    """``f = Ax + Bu``, ``g = x'Qx + u'Ru`` with value ``x'Px``.

    P solves ``lambda P = A'P + PA - PBR^-1B'P + Q``, i.e. the ARE of ``A - (lambda/2) I``
    (not ``A - lambda I`` as the paper prints).
    """

    A: np.ndarray
    B: np.ndarray
    Q: np.ndarray
    R: np.ndarray
    discount: float
    P: np.ndarray

    def f(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        return X @ self.A.T + U @ self.B.T

    def g(self, X: np.ndarray, U: np.ndarray) -> np.ndarray:
        return ((X @ self.Q) * X).sum(axis=1) + ((U @ self.R) * U).sum(axis=1)

    def value(self, X: ArrayLike) -> np.ndarray:
        X = np.asarray(X, dtype=float)
        return ((X @ self.P) * X).sum(axis=1)

    def optimal_control(self, X: ArrayLike) -> np.ndarray:
        """Unconstrained LQR feedback ``-R^-1 B'P x``, shape (n, l) -> (n, m)."""
        return -np.asarray(X, dtype=float) @ np.linalg.solve(self.R, self.B.T @ self.P).T


def linear_quadratic(A: ArrayLike, B: ArrayLike, Q: ArrayLike, R: ArrayLike, *,
                     discount: float = 0.0) -> LinearQuadratic:
    """Linear-quadratic problem with its exact value from the (shifted) ARE."""
    A, B = np.atleast_2d(np.asarray(A, float)), np.atleast_2d(np.asarray(B, float))
    Q, R = np.atleast_2d(np.asarray(Q, float)), np.atleast_2d(np.asarray(R, float))
    P = sla.solve_continuous_are(A - 0.5 * discount * np.eye(A.shape[0]), B, Q, R)
    return LinearQuadratic(A, B, Q, R, float(discount), P)
