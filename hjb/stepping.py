"""One semi-Lagrangian time step: feet ``x + dt f(x, u)`` and running costs, for all controls.

The scheme (PAPER.md, section 1) needs, for every node x_i and control u_k, the foot y_ik
of one step of length dt and the discounted running cost c_ik over that step:

``"euler"`` (the paper's scheme)
    ``y = x + dt f(x, u)``, ``c = dt g(x, u)``; consistency O(dt).
``"heun"``
    ``y1 = x + dt f(x, u)``, ``y = x + dt/2 (f(x, u) + f(y1, u))`` and the trapezoidal rule
    ``c = dt/2 (g(x, u) + exp(-lambda dt) g(y, u))`` for the discounted cost integral;
    consistency O(dt**2) (the control is held constant over the step).

Feet leaving the box are projected onto it (componentwise clipping), i.e. the value outside
is extended constantly along the normals. Characteristics of a stabilizing feedback point
into the box, so this only affects a layer near outflow boundaries.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from .grid import Grid

__all__ = ["SCHEMES", "call_f", "call_g", "velocities", "steps"]

SCHEMES = ("heun", "euler")

# Rows (node-control pairs) per call of f and g: as fast per pair as 2**17 rows (measured
# 130-320 ns per pair for the benchmark's f and g, single-threaded BLAS) with 4x smaller
# temporaries. Note: a multithreaded BLAS on a busy 2-core machine made these small
# (n, l) @ (l, l) products 10-40x slower; run with OPENBLAS_NUM_THREADS=1 there.
PAIRS_PER_CHUNK = 1 << 15


def _where_bad(arr: np.ndarray) -> int:
    bad = ~np.isfinite(arr)
    if bad.ndim > 1:
        bad = bad.any(axis=tuple(range(1, bad.ndim)))
    return int(np.flatnonzero(bad)[0])


def call_f(f: Callable, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """``f(X, U)`` checked to have shape (n, l) and finite entries."""
    F = np.asarray(f(X, U), dtype=float)
    if F.shape != X.shape:
        raise ValueError(
            f"f(X, U) returned shape {F.shape} for X of shape {X.shape} and U of shape "
            f"{U.shape}; f must return one velocity per row, shape {X.shape}"
        )
    if not np.all(np.isfinite(F)):
        i = _where_bad(F)
        raise ValueError(
            f"f(X, U) returned {F[i].tolist()} (non-finite) at X={X[i].tolist()}, "
            f"U={U[i].tolist()}; f must be finite on the box and one step beyond"
        )
    return F


def call_g(g: Callable, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """``g(X, U)`` checked to have shape (n,) and finite entries."""
    G = np.asarray(g(X, U), dtype=float)
    if G.shape != (X.shape[0],):
        raise ValueError(
            f"g(X, U) returned shape {G.shape} for X of shape {X.shape} and U of shape "
            f"{U.shape}; g must return one cost per row, shape ({X.shape[0]},)"
        )
    if not np.all(np.isfinite(G)):
        i = _where_bad(G)
        raise ValueError(
            f"g(X, U) returned {G[i]} (non-finite) at X={X[i].tolist()}, U={U[i].tolist()}; "
            "g must be finite on the box and one step beyond"
        )
    return G


def _chunks(n: int, K: int):
    rows = max(1, PAIRS_PER_CHUNK // K)
    for s in range(0, n, rows):
        yield slice(s, min(n, s + rows))


def _pairs(X: np.ndarray, controls: np.ndarray):
    """All (x, u) pairs of a block of points, x-major: shapes (n K, l) and (n K, m)."""
    K = controls.shape[0]
    return np.repeat(X, K, axis=0), np.tile(controls, (X.shape[0], 1))


def velocities(f: Callable, X: np.ndarray, controls: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``f`` at every point and control, shape (n, K, l), and its largest ``|f_j|`` per axis."""
    n, l = X.shape
    K = controls.shape[0]
    F = np.empty((n, K, l))
    for s in _chunks(n, K):
        XX, UU = _pairs(X[s], controls)
        F[s] = call_f(f, XX, UU).reshape(-1, K, l)
    speed = np.zeros(l)
    for s in _chunks(n, K):
        speed = np.maximum(speed, np.abs(F[s]).max(axis=(0, 1)))
    return F, speed


def steps(
    f: Callable,
    g: Callable,
    X: np.ndarray,
    controls: np.ndarray,
    grid: Grid,
    *,
    dt: float,
    discount: float,
    scheme: str,
    velocities: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Feet and running costs of one step from each point with each control.

    Parameters
    ----------
    f, g : callable
        Dynamics ``f(X, U) -> (n, l)`` and running cost ``g(X, U) -> (n,)``.
    X : ndarray, shape (n, l)
        Start points.
    controls : ndarray, shape (K, m)
    grid : Grid
        Feet are projected onto its box.
    dt, discount : float
    scheme : str
        One of :data:`SCHEMES`.
    velocities : ndarray, shape (n, K, l), optional
        ``f`` at the points and controls (from :func:`velocities`); overwritten by the feet.

    Returns
    -------
    feet : ndarray, shape (n, K, l)
    costs : ndarray, shape (n, K)
    """
    n, l = X.shape
    K = controls.shape[0]
    feet = np.empty((n, K, l)) if velocities is None else velocities
    costs = np.empty((n, K))
    beta = np.exp(-discount * dt)
    lo, hi = np.array(grid.lo), np.array(grid.hi)
    for s in _chunks(n, K):
        XX, UU = _pairs(X[s], controls)
        F0 = call_f(f, XX, UU) if velocities is None else feet[s].reshape(-1, l)
        G0 = call_g(g, XX, UU)
        if scheme == "euler":
            Y = XX + dt * F0
            C = dt * G0
        else:
            Y = XX + dt * 0.5 * (F0 + call_f(f, XX + dt * F0, UU))
            C = 0.5 * dt * (G0 + beta * call_g(g, Y, UU))  # trapezoidal rule
        np.clip(Y, lo, hi, out=Y)
        feet[s] = Y.reshape(-1, K, l)
        costs[s] = C.reshape(-1, K)
    return feet, costs
