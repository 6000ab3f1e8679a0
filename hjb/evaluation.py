"""Restarted GMRES for the policy evaluation ``(I - beta P_pi) V = c`` (matrix-free).

GMRES(m) (Saad and Schultz 1986) with classical Gram-Schmidt applied twice (CGS2: as
accurate as modified Gram-Schmidt, but two matrix-vector products with the basis per step
instead of k dot products) and Givens rotations for the residual norm. The true residual is
recomputed at every restart and at the end, so the returned residual is never an estimate.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

__all__ = ["gmres"]


#: GMRES stops when its residual fell by less than 10 % over this many restart cycles.
STAGNATION_CYCLES = 3


def gmres(apply: Callable[[np.ndarray], np.ndarray], b: np.ndarray, x0: np.ndarray, *,
          atol: float, restart: int, max_products: int,
          precondition: Callable[[np.ndarray], np.ndarray] | None = None
          ) -> tuple[np.ndarray, int, float]:
    """Solve ``A x = b`` to ``|b - A x|_2 <= atol`` by GMRES(``restart``) from ``x0``.

    Parameters
    ----------
    apply : callable
        ``v (N,) -> A v (N,)``.
    b, x0 : ndarray, shape (N,)
    atol : float
        Target of the 2-norm of the true residual.
    restart : int
        Krylov vectors per cycle.
    max_products : int
        Bound on the calls of ``apply``. GMRES also stops early when the residual fell
        by less than 10 % over ``STAGNATION_CYCLES`` cycles (restarted GMRES stagnates).
    precondition : callable, optional
        ``v -> M^-1 v`` of a right preconditioner (GMRES on ``A M^-1``; the residual
        minimized is the true one).

    Returns
    -------
    x : ndarray, shape (N,)
    products : int
        Calls of ``apply``.
    residual : float
        ``|b - A x|_2`` of the returned x (NaN if it is not finite).
    """
    x = np.array(x0, dtype=float)
    N = b.shape[0]
    m = max(1, min(int(restart), N))
    Q = np.empty((m + 1, N))
    H = np.zeros((m + 1, m))
    cs, sn = np.zeros(m), np.zeros(m)
    r = b - apply(x)
    products = 1
    beta = float(np.linalg.norm(r))
    cycles = [beta]  # the residual after each cycle
    while True:
        if not np.isfinite(beta):
            return x, products, np.nan
        if beta <= atol or products >= max_products:
            return x, products, beta
        Q[0] = r / beta
        g = np.zeros(m + 1)
        g[0] = beta
        k = 0
        while k < m and products < max_products:
            w = apply(Q[k] if precondition is None else precondition(Q[k]))
            products += 1
            basis = Q[:k + 1]
            h = basis @ w
            w -= h @ basis
            h2 = basis @ w  # second pass (CGS2)
            w -= h2 @ basis
            h += h2
            hn = float(np.linalg.norm(w))
            H[:k + 1, k] = h
            H[k + 1, k] = hn
            for j in range(k):  # previous rotations
                a, c = H[j, k], H[j + 1, k]
                H[j, k], H[j + 1, k] = cs[j] * a + sn[j] * c, -sn[j] * a + cs[j] * c
            rho = float(np.hypot(H[k, k], H[k + 1, k]))
            if rho == 0.0 or not np.isfinite(rho):
                break
            cs[k], sn[k] = H[k, k] / rho, H[k + 1, k] / rho
            H[k, k], H[k + 1, k] = rho, 0.0
            g[k + 1] = -sn[k] * g[k]
            g[k] = cs[k] * g[k]
            k += 1
            if abs(g[k]) <= atol or hn == 0.0:
                break
            Q[k] = w / hn
        if k == 0:
            return x, products, beta
        y = np.linalg.solve(np.triu(H[:k, :k]), g[:k])
        dx = y @ Q[:k]
        x += dx if precondition is None else precondition(dx)
        r = b - apply(x)
        products += 1
        last, beta = beta, float(np.linalg.norm(r))
        cycles.append(beta)
        if not beta < last:  # no progress over a whole cycle
            return x, products, beta
        if len(cycles) > STAGNATION_CYCLES and beta > 0.9 * cycles[-1 - STAGNATION_CYCLES]:
            # Stagnated: at under 10 % per STAGNATION_CYCLES cycles, the products left
            # could not gain the usual orders of magnitude.
            return x, products, beta


def multilinear_ilu(grid, Y: np.ndarray, beta: float, fixed: np.ndarray, *, drop_tol: float,
                    fill_factor: float) -> Callable[[np.ndarray], np.ndarray] | None:
    """``v -> M^-1 v`` with M the incomplete LU (SuperLU's ILUTP) of ``I - beta P_lin``.

    ``P_lin`` interpolates multilinearly at the policy's feet ``Y`` (N, l): the same
    transport as the cubic ``P_pi`` with 2**l instead of 4**l entries per row, so its
    factors are small. Rows ``fixed`` are identity rows. None if the factorization fails
    (a zero pivot).

    SuperLU's default COLAMD column order: the grid's own order (``permc_spec="NATURAL"``)
    factored manufactured-4 at 13^4 nodes in 0.36 s instead of 0.78 s with the same GMRES
    iterations, but Table 2's Riccati case at l = 4 then needed 290-468 products per
    evaluation instead of 7-30.
    """
    import scipy.sparse as sp
    import scipy.sparse.linalg as spla

    from .interpolation import Interpolator

    P = Interpolator.on(grid, "linear").matrix(Y)
    for i in fixed:
        P.data[P.indptr[i]:P.indptr[i + 1]] = 0.0
    A = (sp.identity(P.shape[0], format="csr") - beta * P).tocsc()
    try:
        factors = spla.spilu(A, drop_tol=drop_tol, fill_factor=fill_factor)
    except RuntimeError:
        return None
    return factors.solve
