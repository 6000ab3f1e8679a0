"""Does a reduced feedback stabilize the full model? The spectral abscissa of its linearization.

A reduced linear law ``u = -K_l W'(x - y*)`` (e.g. the reduced LQR gain,
:func:`reduction.reduced_lqr`) closes the full linearization to ``x' = (A - B K_l W') x``. A
basis that misses an unstable mode of ``A`` the actuator can reach leaves it unstable: the
spectral abscissa (largest real part of an eigenvalue) stays at that mode's eigenvalue. With
a discount ``lambda`` the discounted cost of the linear closed loop is finite exactly when the
abscissa is below ``lambda / 2`` (the shift of :func:`reduction.lqr`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import problems
import scipy.linalg as sla
import scipy.sparse as sp
from numpy.typing import ArrayLike

from .basis import Basis
from .errors import reduced_lqr

__all__ = ["Abscissa", "closed_loop_abscissa", "reduced_lqr_abscissa", "DENSE_EIG_MAX_N"]

#: Up to this state dimension the abscissa is taken from all eigenvalues (dense ``eig``);
#: above it from the ``k`` eigenvalues nearest a shift (shift-invert ARPACK, one sparse LU).
DENSE_EIG_MAX_N = 2000


@dataclass(frozen=True, eq=False)
class Abscissa:
    """The spectral abscissa of a closed-loop linearization.

    Attributes
    ----------
    value : float
        ``max Re(lambda)`` over :attr:`eigenvalues`.
    eigenvalues : ndarray, shape (n,) or (k,)
        All eigenvalues (``method='dense'``), or the ``k`` nearest to :attr:`shift`
        (``'shift-invert'``): then ``value`` is the abscissa of those only.
    method : {'dense', 'shift-invert'}
    shift : float
        The shift of ``'shift-invert'`` (unused by ``'dense'``).
    seconds : float
    """

    value: float
    eigenvalues: np.ndarray
    method: str
    shift: float
    seconds: float


def closed_loop_abscissa(A: Any, B: ArrayLike, K: ArrayLike, *, E: Any = None, shift: float = 0.0,
                         k: int = 6, dense_max: int = DENSE_EIG_MAX_N) -> Abscissa:
    """Spectral abscissa of ``A - B K`` (of the pencil ``(A - B K, E)`` with a mass matrix).

    Parameters
    ----------
    A : ndarray or scipy.sparse matrix, shape (n, n)
    B : array_like, shape (n, m)
    K : array_like, shape (m, n)
    E : ndarray or scipy.sparse matrix, shape (n, n), optional
    shift : float
        Where shift-invert looks (above ``dense_max``): the ``k`` eigenvalues nearest to it.
    k : int
    dense_max : int
        Largest ``n`` for the dense eigenvalues.

    Returns
    -------
    Abscissa
    """
    start = time.perf_counter()
    B = np.atleast_2d(np.asarray(B, dtype=float))
    K = np.atleast_2d(np.asarray(K, dtype=float))
    n = A.shape[0]
    if B.shape[0] != n or K.shape != (B.shape[1], n):
        raise ValueError(f"B must have shape ({n}, m) and K shape (m, {n}) for A of shape {A.shape}, "
                         f"got B {B.shape} and K {K.shape}")
    if n <= dense_max:
        dense = (lambda M: M.toarray() if sp.issparse(M) else np.asarray(M, dtype=float))
        eig = sla.eigvals(dense(A) - B @ K, None if E is None else dense(E))
        eig = eig[np.isfinite(eig)]
        method = "dense"
    else:
        from .lowrank import eigenvalues_near  # pyMOR's module, imported on first use

        eig = eigenvalues_near(A, float(shift), k=k, U=B, V=K.T, E=E)
        method = "shift-invert"
    return Abscissa(value=float(np.max(eig.real)), eigenvalues=eig, method=method, shift=float(shift),
                    seconds=time.perf_counter() - start)


def reduced_lqr_abscissa(problem: problems.Problem, basis: Basis, *, K: ArrayLike | None = None,
                         k: int = 6, dense_max: int = DENSE_EIG_MAX_N) -> Abscissa:
    """Spectral abscissa of ``A - B K_l W'``: the full linearization at the set point closed by
    the reduced law ``u = -K_l W'x`` (default ``K_l`` the reduced LQR gain of ``basis``).

    Parameters
    ----------
    problem : problems.Problem
        The full model (n states).
    basis : Basis
        Rank l; reduced coordinates ``W'x``.
    K : array_like, shape (m, l), optional
        The reduced gain; default ``reduction.reduced_lqr(problem, basis).K``.
    k, dense_max
        See :func:`closed_loop_abscissa`; shift-invert looks near ``discount / 2``.

    Returns
    -------
    Abscissa
    """
    if basis.n != problem.n:
        raise ValueError(f"basis has n={basis.n} rows but problem {problem.name!r} has n={problem.n} states")
    lin = problem.linearize(sparse=problem.n > dense_max)
    Kl = reduced_lqr(problem, basis).K if K is None else np.atleast_2d(np.asarray(K, dtype=float))
    if Kl.shape != (problem.m, basis.rank):
        raise ValueError(f"K must have shape ({problem.m}, {basis.rank}) (m, l), got {Kl.shape}")
    return closed_loop_abscissa(lin.A, lin.B, Kl @ basis.W.T, E=lin.E, shift=0.5 * lin.discount,
                                k=k, dense_max=dense_max)
