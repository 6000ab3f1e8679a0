"""Equilibria, finite-difference linearization and the LQR policy used to start policy iteration."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.linalg as sla

from .stepping import call_f, call_g

__all__ = ["Equilibrium", "find_equilibrium_control", "linearize", "lqr_gain"]


@dataclass(frozen=True)
class Equilibrium:
    """A zero-cost equilibrium: ``f(state, control) = 0`` and ``g(state, control) = 0``.

    Attributes
    ----------
    state : ndarray, shape (l,)
    control_index : int
        Index of ``control`` in the control set.
    control : ndarray, shape (m,)
    node : int or None
        Flat grid index of ``state`` if it is a grid node.
    """

    state: np.ndarray
    control_index: int
    control: np.ndarray
    node: int | None


def find_equilibrium_control(
    f: Callable, g: Callable, x: np.ndarray, controls: np.ndarray, *, f_scale: float, g_scale: float
) -> tuple[int | None, float, float]:
    """Control index making ``x`` a zero-cost equilibrium, or None.

    A control qualifies when ``|f(x, u)|_inf <= 1e-9 f_scale`` and ``|g(x, u)| <= 1e-9 g_scale``.

    Returns
    -------
    index : int or None
    fmin, gmin : float
        Smallest ``|f(x, u)|_inf`` and ``|g(x, u)|`` over the controls (for error messages).
    """
    X = np.repeat(x[None, :], controls.shape[0], axis=0)
    F = np.abs(call_f(f, X, controls)).max(axis=1)
    G = np.abs(call_g(g, X, controls))
    ok = np.flatnonzero((F <= 1e-9 * f_scale) & (G <= 1e-9 * g_scale))
    index = int(ok[np.argmin(G[ok])]) if ok.size else None
    return index, float(F.min()), float(G.min())


def linearize(
    f: Callable, g: Callable, x: np.ndarray, u: np.ndarray, *, hx: np.ndarray, hu: np.ndarray
):
    """Central-difference linearization of f and quadratic model of g at (x, u).

    Returns
    -------
    A : ndarray, shape (l, l)
        ``df/dx``.
    B : ndarray, shape (l, m)
        ``df/du``.
    Q, R, S : ndarray, shapes (l, l), (m, m), (l, m)
        Halves of the Hessian blocks of g, so ``g ~ dx'Q dx + du'R du + 2 dx'S du``.
    """
    l, m = x.size, u.size
    z = np.concatenate([x, u])
    h = np.concatenate([hx, hu])
    p = l + m
    E = np.diag(h)
    # f: central differences, one vectorized call.
    Z = np.concatenate([z + E, z - E])
    F = call_f(f, Z[:, :l], Z[:, l:])
    J = (F[:p] - F[p:]).T / (2 * h)
    # g: Hessian by central differences with steps h_i + h_j (i <= j), one vectorized call.
    pts, pairs = [], []
    for i in range(p):
        for j in range(i, p):
            for si, sj in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
                pts.append(z + si * E[i] + sj * E[j])
            pairs.append((i, j))
    Zg = np.array(pts)
    G = call_g(g, Zg[:, :l], Zg[:, l:]).reshape(-1, 4)
    H = np.empty((p, p))
    for (i, j), (pp, pm, mp, mm) in zip(pairs, G):
        H[i, j] = H[j, i] = (pp - pm - mp + mm) / (4 * h[i] * h[j])
    H = 0.5 * (H + H.T)
    return J[:, :l], J[:, l:], 0.5 * H[:l, :l], 0.5 * H[l:, l:], 0.5 * H[:l, l:]


def lqr_gain(A, B, Q, R, S, *, discount: float) -> np.ndarray:
    """Gain K (m, l) of the discounted LQR ``u = -K x``.

    With discount lambda the value ``x'Px`` solves ``lambda P = A'P + PA - (PB + S) R^-1
    (B'P + S') + Q``, the ARE of ``A - (lambda/2) I`` (the paper prints ``A - lambda I``).

    Raises
    ------
    ValueError
        If R is not positive definite or the Riccati equation has no stabilizing solution.
    """
    l = A.shape[0]
    R = 0.5 * (R + R.T)
    if np.linalg.eigvalsh(R).min() <= 0:
        raise ValueError(f"the Hessian of g in u is not positive definite (R={R.tolist()})")
    # Clip round-off negative curvature of the state cost (Q - S R^-1 S' must be >= 0).
    Qs = Q - S @ np.linalg.solve(R, S.T)
    w, U = np.linalg.eigh(0.5 * (Qs + Qs.T))
    Q = U @ np.diag(np.maximum(w, 0.0)) @ U.T + S @ np.linalg.solve(R, S.T)
    Ashift = A - 0.5 * discount * np.eye(l)
    try:
        P = sla.solve_continuous_are(Ashift, B, Q, R, s=S)
    except (np.linalg.LinAlgError, ValueError) as err:
        raise ValueError(f"the Riccati equation of the linearization has no solution: {err}") from None
    K = np.linalg.solve(R, B.T @ P + S.T)
    if np.linalg.eigvals(Ashift - B @ K).real.max() >= 0:
        raise ValueError("the LQR feedback of the linearization is not stabilizing")
    return K
