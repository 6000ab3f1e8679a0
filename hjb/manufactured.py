"""Manufactured HJB problems in any dimension with a smooth, non-polynomial value function.

:func:`smooth_manufactured` builds ``f(z, u) = Az - k z**3 + Bu`` (cubic damping, m inputs)
and ``g(z, u) = q(z) + u'Ru`` such that

    V(z) = z'Pz + a log(1 + b |z|^2)

solves ``lambda V + max_u {-f . DV - g} = 0`` exactly, with the feedback
``u* = -R^{-1} B'DV / 2``: ``q = lambda V - DV . (Az - k z**3) + DV'B R^{-1} B'DV / 4``.
With ``saturate=True`` the control box ``[-c, c]^m`` binds: then (diagonal R) ``u* =
clip(-R^{-1} B'DV / 2, -c, c)`` and ``q = lambda V - DV . (Az - k z**3) - sum_i h_i(B'DV)``
with ``h(s) = min_{|u| <= c} (s u + r u^2)`` (``-s^2 / 4r``, or ``r c^2 - c|s|`` where it
saturates; C^1, so V is still a classical solution). No polynomial represents V exactly (its Taylor series in ``b |z|^2`` converges only for
``b |z|^2 < 1``), so the error of a polynomial solver decreases with the degree but never
vanishes. Used by the tests and ``benchmarks/bench_polynomial.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .controls import control_grid

__all__ = ["SmoothManufactured", "smooth_manufactured"]


@dataclass(frozen=True)
class SmoothManufactured:
    """``f = Az - k z**3 + Bu``, ``g = q(z) + u'Ru`` with value ``z'Pz + a log(1 + b|z|^2)``.

    Attributes
    ----------
    A : ndarray, shape (d, d)
    B : ndarray, shape (d, m)
    P : ndarray, shape (d, d)
    R : ndarray, shape (m, m)
        Diagonal, positive.
    damping, a, b, discount : float
    lo, hi : ndarray, shape (d,)
        The box ``[-1, 1]^d``; ``q >= 0`` was checked on it by sampling.
    control_lo, control_hi : ndarray, shape (m,)
        A control box holding u* on the state box (checked by sampling), so the exact
        minimizer never saturates and V is the value function of the bounded problem too.
    """

    A: np.ndarray
    B: np.ndarray
    P: np.ndarray
    R: np.ndarray
    damping: float
    a: float
    b: float
    discount: float
    lo: np.ndarray
    hi: np.ndarray
    control_lo: np.ndarray
    control_hi: np.ndarray
    saturate: bool = False

    @property
    def ndim(self) -> int:
        return self.A.shape[0]

    @property
    def m(self) -> int:
        return self.B.shape[1]

    def value(self, Z: ArrayLike) -> np.ndarray:
        """Exact value, shape (n, d) -> (n,)."""
        Z = np.asarray(Z, dtype=float)
        return ((Z @ self.P) * Z).sum(axis=1) + self.a * np.log1p(self.b * (Z * Z).sum(axis=1))

    def gradient(self, Z: ArrayLike) -> np.ndarray:
        """Exact gradient ``2Pz + 2ab z / (1 + b|z|^2)``, shape (n, d) -> (n, d)."""
        Z = np.asarray(Z, dtype=float)
        r2 = (Z * Z).sum(axis=1)
        return 2.0 * Z @ self.P + (2.0 * self.a * self.b / (1.0 + self.b * r2))[:, None] * Z

    def drift(self, Z: np.ndarray) -> np.ndarray:
        return Z @ self.A.T - self.damping * (Z * Z * Z)

    def f(self, Z: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Dynamics, (n, d), (n, m) -> (n, d)."""
        return self.drift(Z) + U @ self.B.T

    def state_cost(self, Z: ArrayLike) -> np.ndarray:
        """q(z), shape (n, d) -> (n,)."""
        Z = np.asarray(Z, dtype=float)
        DV = self.gradient(Z)
        BDV = DV @ self.B
        if self.saturate:
            r, c = np.diag(self.R)[None, :], self.control_hi[None, :]
            h = np.where(np.abs(BDV) <= 2 * r * c, -BDV**2 / (4 * r), r * c**2 - c * np.abs(BDV))
            return self.discount * self.value(Z) - (DV * self.drift(Z)).sum(axis=1) - h.sum(axis=1)
        return (self.discount * self.value(Z) - (DV * self.drift(Z)).sum(axis=1)
                + (BDV * np.linalg.solve(self.R, BDV.T).T).sum(axis=1) / 4.0)

    def g(self, Z: np.ndarray, U: np.ndarray) -> np.ndarray:
        """Running cost, (n, d), (n, m) -> (n,)."""
        return self.state_cost(Z) + ((U @ self.R) * U).sum(axis=1)

    def optimal_control(self, Z: ArrayLike) -> np.ndarray:
        """Exact feedback ``-R^{-1} B'DV / 2`` (clipped to the control box if ``saturate``),
        shape (n, d) -> (n, m)."""
        u = -np.linalg.solve(self.R, (self.gradient(Z) @ self.B).T).T / 2.0
        return np.clip(u, self.control_lo, self.control_hi) if self.saturate else u

    def controls(self, count: int = 21) -> np.ndarray:
        """Product control set with ``count`` values per component on the control box,
        shape (count**m, m) (its bounding box is the control box)."""
        return control_grid(*[(float(a), float(b), int(count))
                              for a, b in zip(self.control_lo, self.control_hi)])

    def test_points(self, n: int = 200, *, seed: int = 0, fraction: float = 0.5) -> np.ndarray:
        """n points uniform in the inner ``fraction`` of the box, shape (n, d)."""
        rng = np.random.default_rng(seed)
        return fraction * rng.uniform(-1.0, 1.0, (n, self.ndim)) * self.hi


def smooth_manufactured(d: int, *, m: int = 2, a: float = 1.0, b: float | None = None,
                        damping: float = 0.5, discount: float = 0.5,
                        saturation: float | None = None) -> SmoothManufactured:
    """The manufactured problem in dimension d on ``[-1, 1]^d``.

    ``P = diag(linspace(1, 0.5, d))``, ``A = -0.5 I + 0.8 (E_+1 - E_-1)`` (a stable
    rotation), ``B[i, j] = cos((i + 1)(j + 1))``, ``R = diag(linspace(1, 2, m))``, cubic
    damping ``k = 0.5``, ``a = 1`` and ``b = 4 / d`` (so ``b |z|^2 <= 4`` on every box),
    ``lambda = 0.5``. The control box is ``[-c, c]^m`` with c the smallest multiple of 0.5
    above ``max |u*|`` on the box. ``saturation=s`` in (0, 1): the control box is ``s`` times
    ``max |u*|`` of the unconstrained problem instead, and binds (q from the saturated
    minimum, see the module docstring).

    Raises
    ------
    ValueError
        If ``d < 1``, ``m < 1``, or q < 0 somewhere on the box (checked on 2 10**4 seeded
        samples and the corners up to d = 10).
    """
    for name, v in (("d", d), ("m", m)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name}={v!r} must be an int >= 1")
    b = 4.0 / d if b is None else float(b)
    P = np.diag(np.linspace(1.0, 0.5, d))
    A = -0.5 * np.eye(d) + 0.8 * (np.eye(d, k=1) - np.eye(d, k=-1))
    B = np.cos(np.outer(np.arange(1, d + 1), np.arange(1, m + 1)))
    R = np.diag(np.linspace(1.0, 2.0, m))
    lo, hi = -np.ones(d), np.ones(d)
    probe = SmoothManufactured(A, B, P, R, float(damping), float(a), b, float(discount), lo, hi,
                               -np.ones(m), np.ones(m))
    rng = np.random.default_rng(12345)
    Z = rng.uniform(lo, hi, (20_000, d))
    if d <= 10:
        corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * d, indexing="ij")).reshape(d, -1).T
        Z = np.concatenate([Z, corners])
    qmin = float(probe.state_cost(Z).min())
    if qmin < 0:
        raise ValueError(f"q(z) = {qmin:.3g} < 0 on the box: change a, b, damping or the discount")
    umax = np.abs(probe.optimal_control(Z)).max(axis=0)
    if saturation is None:
        c = 0.5 * np.ceil(umax / 0.5 + 1e-12)
        return SmoothManufactured(A, B, P, R, float(damping), float(a), b, float(discount), lo,
                                  hi, -c, c)
    if not 0 < saturation < 1:
        raise ValueError(f"saturation={saturation!r} must lie in (0, 1) (the fraction of max|u*| "
                         "kept as the control bound)")
    if np.count_nonzero(R - np.diag(np.diag(R))):
        raise ValueError("saturation needs a diagonal R")
    c = saturation * umax
    out = SmoothManufactured(A, B, P, R, float(damping), float(a), b, float(discount), lo, hi,
                             -c, c, True)
    qmin = float(out.state_cost(Z).min())
    if qmin < 0:
        raise ValueError(f"q(z) = {qmin:.3g} < 0 on the box with saturation={saturation}: raise it")
    return out
