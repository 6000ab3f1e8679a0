"""Projection error of a basis measured by exact LQR values, no HJB (Table 1's oracle).

For the linearization at the set point, the full value is ``v(x) = x'Px`` (discounted ARE of
``(A, B, Q, R)``) and the reduced value ``v_l(W'x) = (W'x)' P_l (W'x)`` with ``P_l`` from the
ARE of ``(W'AV, W'B, V'QV, R)`` (and ``V'S``). Their gap is the part of an HJB-based error
that comes from the basis alone. States are deviations from the set point.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import problems
from numpy.typing import ArrayLike

from .basis import Basis
from .riccati import LQRResult, lqr

__all__ = ["ProjectionErrors", "projection_errors", "reduced_lqr"]


@dataclass(frozen=True, eq=False)
class ProjectionErrors:
    """Full and reduced LQR values at test states.

    Attributes
    ----------
    full : ndarray, shape (N,)
        ``x'Px``.
    reduced : ndarray, shape (N,)
        ``(W'x)' P_l (W'x)``.
    relative : ndarray, shape (N,)
        ``|reduced - full| / full``.
    reduced_lqr : LQRResult
        The reduced ARE's solution (``P_l`` is ``reduced_lqr.P``, shape (l, l)).
    """

    full: np.ndarray
    reduced: np.ndarray
    relative: np.ndarray
    reduced_lqr: LQRResult

    @property
    def mean(self) -> float:
        """Mean relative error (the Table 1 number)."""
        return float(np.mean(self.relative))


def reduced_lqr(problem: problems.Problem, basis: Basis, *, backend: str = "scipy") -> LQRResult:
    """LQR of the projected linearization ``(W'AV, W'B, V'QV, R, V'S)`` at the set point.

    ``P_l`` (shape (l, l)) gives the reduced-ARE oracle ``z'P_l z`` for ``z = W'(x - y*)``.
    """
    _check_sizes(problem, basis)
    lin = problem.linearize()
    V, W = basis.V, basis.W_rhs  # W_f' M V = I with a mass matrix
    return lqr(
        W.T @ lin.A @ V, W.T @ lin.B, V.T @ lin.Q @ V, lin.R, S=V.T @ lin.S,
        discount=lin.discount, backend=backend,
    )


def projection_errors(
    problem: problems.Problem,
    basis: Basis,
    states: ArrayLike,
    *,
    full: LQRResult | None = None,
    backend: str = "scipy",
) -> ProjectionErrors:
    """Relative error of the reduced LQR value against the full one at given states.

    Parameters
    ----------
    problem : problems.Problem
        Its linearization at the set point defines the LQR problems.
    basis : Basis
    states : array_like, shape (N, n)
        Test states (deviations from the set point are used).
    full : LQRResult, optional
        The full LQR solution, to reuse across a sweep; default computed here.
    backend : {'scipy', 'control', 'slycot'}

    Returns
    -------
    ProjectionErrors

    Examples
    --------
    >>> import problems, reduction
    >>> p = problems.advection_diffusion()
    >>> X = reduction.cube_samples(p.n, 0.2, 50, seed=0)
    >>> err = reduction.projection_errors(p, reduction.riccati_basis(p, 4), X)
    >>> err.mean < 0.01
    True
    """
    _check_sizes(problem, basis)
    X = np.asarray(states, dtype=float)
    if X.ndim != 2 or X.shape[1] != problem.n:
        raise ValueError(f"states must have shape (N, {problem.n}), got shape {np.shape(states)}")
    if full is None:
        full = LQRResult.from_problem(problem, backend=backend)
    elif full.n != problem.n:
        raise ValueError(f"full has n={full.n}, the problem has n={problem.n}")
    D = X - problem.set_point[0]
    red = reduced_lqr(problem, basis, backend=backend)
    vf = full.value(D)
    vr = red.value(basis.reduce(D))
    with np.errstate(divide="ignore", invalid="ignore"):
        rel = np.abs(vr - vf) / np.abs(vf)
    return ProjectionErrors(full=vf, reduced=vr, relative=rel, reduced_lqr=red)


def _check_sizes(problem: problems.Problem, basis: Basis) -> None:
    if basis.n != problem.n:
        raise ValueError(
            f"basis has n={basis.n} rows but problem {problem.name!r} has n={problem.n} "
            f"states; build the basis from this problem"
        )
