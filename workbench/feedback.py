"""Full-order feedback laws from a reduced HJB solution, and the LQR reference.

The reduced value function ``v_l`` (on the box Theta_l of reduced coordinates) gives the
full-order approximation ``v_hat(x) = v_l(W'x)`` with gradient ``Dv_hat(x) = W Dv_l(W'x)``
and the feedback (docs/method.md, section 2)

    u_hat(x) = argmin_{u in U} { f(x, u) . Dv_hat(x) + g(x, u) }

over the discrete control set U, evaluated with the *full* model's f and g (one vectorized
call on all ``len(U)`` controls per state). States whose reduced coordinates ``W'x`` leave
the box use the gradient at the nearest point of the box (componentwise clipping, which is
what ``hjb.HJBSolution.gradient`` does): the value is extended constantly along the box's
normals, so the tangential part of the gradient is kept. :func:`outside_fraction` measures
how often that happens along a trajectory.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

import problems

__all__ = ["HJBFeedback", "outside_fraction", "linear_feedback"]


@dataclass(frozen=True, eq=False)
class HJBFeedback:
    """``u_hat(x) = argmin_u { f(x,u) . W Dv_l(W'x) + g(x,u) }`` over a control set.

    Build it from a reduced HJB solution with :meth:`from_solution`.

    Attributes
    ----------
    problem : problems.Problem
        The full model (its f and g are used).
    W : ndarray, shape (n, l)
        Test basis: reduced coordinates are ``W'x``.
    gradient : callable
        ``Dv_l``: ``(N, l) -> (N, l)``, e.g. ``hjb.HJBSolution.gradient`` (clips to its box).
    controls : ndarray, shape (K, m)
    """

    problem: problems.Problem
    W: np.ndarray
    gradient: Callable[[np.ndarray], np.ndarray]
    controls: np.ndarray

    @classmethod
    def from_solution(cls, problem: problems.Problem, basis: Any, solution: Any, *,
                      controls: np.ndarray | None = None) -> "HJBFeedback":
        """The full-order feedback of a reduced HJB solution.

        Parameters
        ----------
        problem : problems.Problem
            The full model, ``n`` states.
        basis : reduction.Basis
            The basis of the reduced model the HJB was solved for (``basis.W``, (n, l)).
        solution : hjb.HJBSolution
            Its gradient ``Dv_l`` and, by default, its control set.
        controls : array_like, shape (K, m), optional
            Minimize over this set instead of ``solution.controls``.

        Returns
        -------
        HJBFeedback
        """
        W = np.asarray(basis.W, dtype=float)
        if W.ndim != 2 or W.shape[0] != problem.n:
            raise ValueError(f"basis.W must have shape ({problem.n}, l) for a problem with n = "
                             f"{problem.n}, got shape {W.shape}")
        if solution.grid.ndim != W.shape[1]:
            raise ValueError(f"solution is on a {solution.grid.ndim}-D grid but the basis has "
                             f"{W.shape[1]} vectors; pass the basis the HJB was solved for")
        U = np.asarray(solution.controls if controls is None else controls, dtype=float)
        if U.ndim == 1 and problem.m == 1:
            U = U[:, None]
        if U.ndim != 2 or U.shape[1] != problem.m or len(U) < 1:
            raise ValueError(f"controls must have shape (K, {problem.m}), got shape {np.shape(U)}")
        return cls(problem=problem, W=W, gradient=solution.gradient, controls=U)

    def values(self, Y: ArrayLike) -> tuple[np.ndarray, np.ndarray]:
        """Controls and the minimized Hamiltonian at the rows of ``Y``.

        Parameters
        ----------
        Y : array_like, shape (N, n)

        Returns
        -------
        U : ndarray, shape (N, m)
        H : ndarray, shape (N,)
            ``min_u { f(y,u) . Dv_hat(y) + g(y,u) }``.
        """
        Y = np.atleast_2d(np.asarray(Y, dtype=float))
        N, K = Y.shape[0], self.controls.shape[0]
        dv = self.gradient(Y @ self.W) @ self.W.T  # (N, n): W Dv_l(W'y)
        Yk = np.repeat(Y, K, axis=0)
        Uk = np.tile(self.controls, (N, 1))
        F = self.problem.f(Yk, Uk).reshape(N, K, -1)
        G = np.asarray(self.problem.g(Yk, Uk)).reshape(N, K)
        H = np.einsum("nkj,nj->nk", F, dv) + G
        k = np.argmin(H, axis=1)
        return self.controls[k], H[np.arange(N), k]

    def __call__(self, y: ArrayLike) -> np.ndarray:
        """The control at one state ``y`` (n,), shape (m,)."""
        return self.values(np.asarray(y, dtype=float)[None, :])[0][0]


def linear_feedback(K: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """``y -> -K y`` (e.g. the LQR gain)."""
    K = np.asarray(K, dtype=float)
    return lambda y: -(K @ y)


def outside_fraction(W: np.ndarray, lo: np.ndarray, hi: np.ndarray, Y: np.ndarray) -> float:
    """Fraction of the states (rows of ``Y``) whose ``W'y`` lies outside the box ``[lo, hi]``."""
    Z = np.asarray(Y) @ W
    out = np.any((Z < lo) | (Z > hi), axis=1)
    return float(np.mean(out)) if len(out) else 0.0
