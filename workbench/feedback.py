"""Full-order feedback laws from a reduced HJB solution, and the LQR reference.

The reduced value function ``v_l`` (on the box Theta_l of reduced coordinates) gives the
full-order approximation ``v_hat(x) = v_l(W'x)`` with gradient ``Dv_hat(x) = W Dv_l(W'x)``
and the feedback (PAPER.md, section 2)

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

import numpy as np
from numpy.typing import ArrayLike

import problems

__all__ = ["HJBFeedback", "outside_fraction", "build_problem", "linear_feedback"]


def build_problem(name: str, options: tuple | dict = ()) -> problems.Problem:
    """``problems.<name>(**options)`` for a shipped problem named in settings."""
    makers = {"advection_diffusion": problems.advection_diffusion, "burgers": problems.burgers,
              "allen_cahn": problems.allen_cahn, "heat_2d": problems.heat_2d}
    if name not in makers:
        raise ValueError(f"problem must be one of {list(makers)}, got {name!r}")
    return makers[name](**dict(options))


@dataclass(frozen=True, eq=False)
class HJBFeedback:
    """``u_hat(x) = argmin_u { f(x,u) . W Dv_l(W'x) + g(x,u) }`` over a control set.

    Attributes
    ----------
    problem : problems.Problem
        The full model (its f and g are used).
    W : ndarray, shape (n, l)
        Test basis: reduced coordinates are ``W'x``.
    gradient : callable
        ``Dv_l``: ``(N, l) -> (N, l)``, e.g. ``hjb.HJBSolution.gradient`` (clips to its box).
    controls : ndarray, shape (K, m)
    lo, hi : ndarray, shape (l,)
        The HJB box (for :func:`outside_fraction` and the documentation of the clipping).
    """

    problem: problems.Problem
    W: np.ndarray
    gradient: Callable[[np.ndarray], np.ndarray]
    controls: np.ndarray
    lo: np.ndarray
    hi: np.ndarray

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
