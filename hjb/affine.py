"""The exact minimizer of the Hamiltonian for control-affine problems with quadratic control cost.

If ``f(x, u) = f0(x) + B(x) u`` and ``g(x, u) = g0(x) + s(x)'u + u'Ru`` with a constant
symmetric positive definite R, then

    argmin_{lo <= u <= hi} { f(x, u) . p + g(x, u) } = argmin_{lo <= u <= hi} { u'Ru + c'u },
    c = B(x)'p + s(x),

a strictly convex box QP. For a diagonal R (and always for m = 1) its solution is the
clipped formula ``u = clip(-R^{-1} c / 2, lo, hi)``; otherwise :func:`box_qp` solves it
exactly by enumerating the active sets (m <= ``MAX_QP_INPUTS``).

The structure crosses into ``hjb`` as plain data: the matrix R (from the CasADi side,
``Problem.control_affine_cost()``), and B(x), s(x) are recovered here from evaluations of the
vectorized f and g (:func:`split`): ``B e_j = (f(x, h e_j) - f(x, 0)) / h`` and
``s_j = (g(x, h e_j) - g(x, 0)) / h - h R_jj``, exact for affine f and quadratic g.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from typing import Callable

import numpy as np
from numpy.typing import ArrayLike

from .stepping import call_f, call_g

__all__ = ["AffineSplit", "split", "box_qp", "check_control_cost", "MAX_QP_INPUTS"]

#: Largest control dimension for which a non-diagonal R is minimized exactly (3**m active sets).
MAX_QP_INPUTS = 6
# Relative mismatch above which f is not affine in u or g not quadratic with this R.
_STRUCTURE_RTOL = 1e-7


def check_control_cost(R: ArrayLike, m: int, *, name: str = "control_cost") -> np.ndarray:
    """R as a symmetric positive definite (m, m) float array, or a clear error.

    A scalar is accepted for m = 1.
    """
    try:
        R = np.array(R, dtype=float)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name} must be a numeric (m, m) matrix: {err}") from None
    if R.ndim == 0 and m == 1:
        R = R.reshape(1, 1)
    if R.shape != (m, m):
        raise ValueError(f"{name} must have shape ({m}, {m}) (m = number of controls), got {R.shape}")
    if not np.all(np.isfinite(R)):
        raise ValueError(f"{name} contains NaN or inf: {R.tolist()}")
    if not np.allclose(R, R.T, rtol=1e-12, atol=1e-14 * np.abs(R).max()):
        raise ValueError(f"{name} must be symmetric (the control part u'Ru of g), got {R.tolist()}")
    R = 0.5 * (R + R.T)
    if np.linalg.eigvalsh(R).min() <= 0:
        raise ValueError(
            f"{name}={R.tolist()} is not positive definite; the exact minimizer needs a running "
            "cost g = g0(x) + s(x)'u + u'Ru with R > 0 (use minimizer='set' otherwise)"
        )
    R.flags.writeable = False
    return R


@dataclass(frozen=True)
class AffineSplit:
    """``f(x, u) = f0 + B u`` and ``g(x, u) = g0 + s'u + u'Ru`` at a set of points.

    Attributes
    ----------
    f0 : ndarray, shape (n, d)
    B : ndarray, shape (n, d, m)
    g0 : ndarray, shape (n,)
    s : ndarray, shape (n, m)
    R : ndarray, shape (m, m)
    """

    f0: np.ndarray
    B: np.ndarray
    g0: np.ndarray
    s: np.ndarray
    R: np.ndarray

    def f(self, U: np.ndarray) -> np.ndarray:
        """``f0 + B u`` for the rows of U (n, m), shape (n, d)."""
        return self.f0 + np.einsum("ndm,nm->nd", self.B, U)

    def g(self, U: np.ndarray) -> np.ndarray:
        """``g0 + s'u + u'Ru`` for the rows of U (n, m), shape (n,)."""
        return self.g0 + (self.s * U).sum(axis=1) + ((U @ self.R) * U).sum(axis=1)

    def minimize(self, P: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
        """``argmin_{lo <= u <= hi} f(x, u) . p + g(x, u)`` for the costates P (n, d), shape (n, m)."""
        c = np.einsum("ndm,nd->nm", self.B, P) + self.s
        return box_qp(self.R, c, lo, hi)


def split(f: Callable, g: Callable, X: np.ndarray, R: np.ndarray, *, scale: ArrayLike | None = None,
          check: bool = True, seed: int = 0) -> AffineSplit:
    """Recover ``f0, B, g0, s`` from m + 1 evaluations of f and g at the rows of X (n, d).

    Parameters
    ----------
    f, g : callable
        Vectorized ``f(X, U) -> (n, d)`` and ``g(X, U) -> (n,)``.
    X : ndarray, shape (n, d)
    R : ndarray, shape (m, m)
        The constant control cost (see :func:`check_control_cost`).
    scale : array_like, shape (m,), optional
        Step per control component (default 1): use the width of the control box.
    check : bool
        Compare f and g at one seeded random control per point with the split (one more
        evaluation of each) and raise if they differ.

    Raises
    ------
    ValueError
        If ``check`` and f is not affine in u, or g is not quadratic in u with this R.
    """
    X = np.asarray(X, dtype=float)
    n, m = X.shape[0], R.shape[0]
    h = np.ones(m) if scale is None else np.asarray(scale, dtype=float).reshape(m)
    U0 = np.zeros((n, m))
    f0 = np.array(call_f(f, X, U0), dtype=float)
    g0 = np.array(call_g(g, X, U0), dtype=float)
    B = np.empty(f0.shape + (m,))
    s = np.empty((n, m))
    for j in range(m):
        Uj = np.zeros((n, m))
        Uj[:, j] = h[j]
        B[:, :, j] = (call_f(f, X, Uj) - f0) / h[j]
        s[:, j] = (call_g(g, X, Uj) - g0) / h[j] - h[j] * R[j, j]
    out = AffineSplit(f0=f0, B=B, g0=g0, s=s, R=R)
    if check:
        U = np.random.default_rng(seed).uniform(-1.0, 1.0, (n, m)) * h
        F, G = call_f(f, X, U), call_g(g, X, U)
        ef = np.abs(F - out.f(U)).max() / max(np.abs(F).max(), np.abs(f0).max(), 1e-300)
        eg = np.abs(G - out.g(U)).max() / max(np.abs(G).max(), np.abs(g0).max(), 1e-300)
        if ef > _STRUCTURE_RTOL or eg > _STRUCTURE_RTOL:
            which = []
            if ef > _STRUCTURE_RTOL:
                which.append(f"f is not affine in u (relative mismatch {ef:.2e})")
            if eg > _STRUCTURE_RTOL:
                which.append(f"g is not g0(x) + s(x)'u + u'Ru with control_cost R={R.tolist()} "
                             f"(relative mismatch {eg:.2e})")
            raise ValueError(
                "minimizer='exact' needs a control-affine problem with quadratic control cost: "
                + "; ".join(which) + "; check control_cost or use minimizer='set'"
            )
    return out


def box_qp(R: np.ndarray, C: np.ndarray, lo: ArrayLike, hi: ArrayLike) -> np.ndarray:
    """Exact ``argmin_{lo <= u <= hi} u'Ru + c'u`` for each row c of C (n, m), shape (n, m).

    R symmetric positive definite (m, m); bounds may be infinite. Diagonal R: the clipped
    formula ``clip(-c / (2 R_jj), lo_j, hi_j)``. Otherwise every active set (each component
    free, at lo or at hi; 3**m of them) is solved as an equality-constrained QP and the best
    feasible candidate kept: the minimizer is one of them, and every feasible candidate's
    objective is at least the minimum.

    Raises
    ------
    ValueError
        For a non-diagonal R with m > ``MAX_QP_INPUTS``.
    """
    C = np.atleast_2d(np.asarray(C, dtype=float))
    n, m = C.shape
    lo = np.broadcast_to(np.asarray(lo, dtype=float), (m,))
    hi = np.broadcast_to(np.asarray(hi, dtype=float), (m,))
    diag = np.diag(R)
    if np.count_nonzero(R - np.diag(diag)) == 0:
        return np.clip(-C / (2.0 * diag), lo, hi)
    if m > MAX_QP_INPUTS:
        raise ValueError(
            f"the exact minimizer for a non-diagonal control_cost enumerates 3**m active sets and "
            f"is limited to m <= {MAX_QP_INPUTS} controls, got m = {m}; diagonalize the control "
            "cost (change control variables u = L'v with R = L L') or use minimizer='set'"
        )
    best = np.full(n, np.inf)
    U = np.zeros((n, m))
    for state in itertools.product((0, -1, 1), repeat=m):  # free, at lo, at hi
        state = np.array(state)
        if np.any((state == -1) & ~np.isfinite(lo)) or np.any((state == 1) & ~np.isfinite(hi)):
            continue
        fixed = np.where(state == -1, lo, np.where(state == 1, hi, 0.0))
        free = state == 0
        cand = np.broadcast_to(fixed, (n, m)).copy()
        if np.any(free):
            # min over the free block: 2 R_ff u_f = -(c_f + 2 R_fb u_b)
            rhs = -(C[:, free] + 2.0 * fixed[~free] @ R[~free][:, free]) / 2.0
            cand[:, free] = np.linalg.solve(R[np.ix_(free, free)], rhs.T).T
            ok = np.all((cand >= lo - 1e-12 * (1 + np.abs(lo))) & (cand <= hi + 1e-12 * (1 + np.abs(hi))), axis=1)
        else:
            ok = np.ones(n, dtype=bool)
        val = ((cand @ R) * cand).sum(axis=1) + (C * cand).sum(axis=1)
        take = ok & (val < best)
        best[take] = val[take]
        U[take] = cand[take]
    return np.clip(U, lo, hi)
