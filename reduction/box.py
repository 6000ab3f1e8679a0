"""The reduced domain Theta_l on which the HJB is solved (paper, section 2).

``'paper'``: the box that contains ``W'x`` for *every* x with ``|x|_inf <= a``: component i
in ``[-a |w_i|_1, a |w_i|_1]`` (guaranteed, no sampling). ``'sampled'`` (beyond the paper):
quantiles of ``W'x`` over random x of the cube, widened by a margin. For random x of the cube
``w_i'x`` has standard deviation ``a |w_i|_2 / sqrt(3)``, far below the worst case
``a |w_i|_1`` when ``w_i`` is spread over many nodes (up to a factor ``sqrt(3 n)``): the
paper's box then spends most HJB grid nodes where no projected state of the cube lies, while
the sampled box resolves the typical states finely but may miss rare extreme ones (the HJB
then extrapolates at the boundary). The paper's box is the default.

The HJB is solved on every node of the box, so what matters for the reduced dynamics is
where the box's nodes lie in the full space: ``V y`` for y in the box. Its largest
``|V y|_inf`` is reached at a corner (:func:`lifted_radius`, closed form). For a
non-orthogonal basis (balanced truncation) or several modes it can be tens of times ``a``:
the box's nodes then sit at full states far outside ``|x|_inf <= a``, where nonlinear full
dynamics such as ``exp(w)`` blow up, the HJB time step shrinks with ``1 / max|f|`` and the
solve cannot converge. :func:`reduced_box` warns (:class:`BoxWarning`) when the lift exceeds
``max_lift * a`` (default :data:`MAX_LIFT` = 10).

When to use ``'sampled'``: when that warning fires for the paper's box (typically balanced
truncation bases and l >= 3), or whenever the reduced dynamics are strongly nonlinear and
the HJB solve of the paper's box stalls. The sampled box is about 1/3 of the paper's width
per axis and its corners lift 2-3x less far (the shipped examples, l <= 4); if even it
warns, use a smaller ``a``.

Measured on the linear example (n = 61, a = 0.2, l = 4, all four bases): the sampled box
(10^4 samples, coverage 0.999, margin 0.1) is 0.32-0.41 of the paper's width per axis (about
1/80 of its volume at l = 4), and holds 99.96-99.97 % of 10^5 fresh states of the cube; the
largest ``|w_i'x|`` over those states reaches only 0.33-0.49 of the paper's bound.
"""

from __future__ import annotations

import warnings

import numpy as np
from numpy.typing import ArrayLike

from problems.container import check_choice, positive_number

from .basis import Basis

__all__ = ["reduced_box", "box_from_states", "cube_samples", "lifted_radius", "BoxWarning",
           "BOX_METHODS", "MAX_LIFT"]

#: Box constructions of :func:`reduced_box`.
BOX_METHODS = ("paper", "sampled")
#: :func:`reduced_box` warns when its corners lift beyond ``MAX_LIFT * a`` in ``|.|_inf``.
MAX_LIFT = 10.0


class BoxWarning(UserWarning):
    """The reduced box lifts to full states far outside the set ``|x|_inf <= a``."""


def lifted_radius(basis: Basis, lo: ArrayLike, hi: ArrayLike) -> float:
    """Largest ``|V y|_inf`` over the box ``lo <= y <= hi`` (attained at a corner).

    Row j of ``V y`` is linear in y, so its extremes over the box are
    ``sum_i max(V_ji lo_i, V_ji hi_i)`` and ``sum_i min(V_ji lo_i, V_ji hi_i)``.

    Parameters
    ----------
    basis : Basis
    lo, hi : array_like, shape (l,)

    Returns
    -------
    float
    """
    lo, hi = np.asarray(lo, dtype=float).reshape(-1), np.asarray(hi, dtype=float).reshape(-1)
    if lo.shape != (basis.rank,) or hi.shape != (basis.rank,):
        raise ValueError(f"lo and hi must have shape ({basis.rank},), got {lo.shape} and "
                         f"{hi.shape}")
    V = basis.V
    top = np.maximum(V * lo, V * hi).sum(axis=1)
    bottom = np.minimum(V * lo, V * hi).sum(axis=1)
    return float(np.max(np.maximum(np.abs(top), np.abs(bottom))))


def _radius(a: float) -> float:
    return positive_number("a", a, why="it is the radius of the set |x|_inf <= a (the paper uses "
                           "a = 0.2)")


def cube_samples(n: int, a: float, count: int, *, seed: int = 0) -> np.ndarray:
    """``count`` states uniform in the cube ``|x|_inf <= a`` of R^n, shape (count, n).

    ``np.random.default_rng(seed).uniform(-a, a, (count, n))``.
    """
    a = _radius(a)
    for name, v in (("n", n), ("count", count)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name}={v!r} must be a positive int")
    return np.random.default_rng(seed).uniform(-a, a, (int(count), int(n)))


def box_from_states(
    basis: Basis, states: ArrayLike, *, coverage: float = 1.0, margin: float = 0.1
) -> tuple[np.ndarray, np.ndarray]:
    """Data-driven box around the reduced coordinates ``W'x`` of given states.

    Parameters
    ----------
    basis : Basis
    states : array_like, shape (N, n)
    coverage : float
        Central fraction of the samples per component: the box spans the
        ``(1 - coverage) / 2`` and ``(1 + coverage) / 2`` quantiles (1: min and max).
    margin : float
        Each side is moved out by ``margin`` times the width.

    Returns
    -------
    lo, hi : ndarray, shape (l,)
    """
    X = np.asarray(states, dtype=float)
    if X.ndim != 2 or X.shape[1] != basis.n or X.shape[0] < 1:
        raise ValueError(f"states must have shape (N, {basis.n}), got shape {np.shape(states)}")
    coverage, margin = float(coverage), float(margin)
    if not 0.0 < coverage <= 1.0:
        raise ValueError(f"coverage={coverage} must lie in (0, 1]")
    if not (np.isfinite(margin) and margin >= 0):
        raise ValueError(f"margin={margin} must be finite and >= 0")
    Z = basis.reduce(X)
    q = 0.5 * (1.0 - coverage)
    lo, hi = np.quantile(Z, q, axis=0), np.quantile(Z, 1.0 - q, axis=0)
    width = np.maximum(hi - lo, 1e-12 * np.maximum(1.0, np.abs(Z).max()))
    return lo - margin * width, hi + margin * width


def reduced_box(
    basis: Basis,
    a: float,
    *,
    method: str = "paper",
    samples: int = 10_000,
    seed: int = 0,
    coverage: float = 0.999,
    margin: float = 0.1,
    max_lift: float = MAX_LIFT,
) -> tuple[np.ndarray, np.ndarray]:
    """Box Theta_l of reduced coordinates for the states ``|x|_inf <= a``.

    Parameters
    ----------
    basis : Basis
    a : float
        Radius of the full-order set, ``a > 0`` (paper: 0.2).
    method : {'paper', 'sampled'}
        ``'paper'``: ``[-a |w_i|_1, a |w_i|_1]``, contains ``W'x`` for every x of the set.
        ``'sampled'``: :func:`box_from_states` of ``samples`` states uniform in the cube
        (:func:`cube_samples` with ``seed``), intersected with the paper's box.
    samples, seed, coverage, margin
        Options of ``'sampled'``.
    max_lift : float, default MAX_LIFT (10)
        Warn when the box's corners lift to full states with ``|V y|_inf > max_lift * a``
        (:func:`lifted_radius`); ``np.inf`` never warns.

    Returns
    -------
    lo, hi : ndarray, shape (l,)
        For the HJB grid: ``hjb.Grid.uniform(lo, hi, shape)``.

    Warns
    -----
    BoxWarning
        If the box lifts beyond ``max_lift * a``: the message gives the largest
        ``|V y|_inf`` over the corners against ``a`` and what to do (``'sampled'``, a
        smaller ``a``).
    """
    check_choice("method", method, BOX_METHODS)
    a = _radius(a)
    if isinstance(max_lift, bool) or not isinstance(max_lift, (int, float, np.integer, np.floating)) \
            or not max_lift > 0:
        raise ValueError(f"max_lift={max_lift!r} must be a positive number (np.inf: never warn)")
    r = a * np.abs(basis.W).sum(axis=0)
    if method == "paper":
        lo, hi = -r, r.copy()
    else:
        X = cube_samples(basis.n, a, samples, seed=seed)
        lo, hi = box_from_states(basis, X, coverage=coverage, margin=margin)
        lo, hi = np.maximum(lo, -r), np.minimum(hi, r)
    lift = lifted_radius(basis, lo, hi)
    if lift > max_lift * a:
        fix = ("method='sampled' (a box fitted to W'x of sampled states of the cube) or a "
               "smaller a" if method == "paper" else "a smaller a, coverage or margin")
        warnings.warn(
            f"the {method!r} box of the {basis.method} basis (rank {basis.rank}) lifts to full "
            f"states with |V y|_inf up to {lift:.3g} = {lift / a:.3g} a at its corners (a={a:g}, "
            f"warning above max_lift={max_lift:g} a): the HJB grid reaches states far outside "
            "|x|_inf <= a, where nonlinear full dynamics may blow up (tiny HJB time steps, a "
            f"solve that stalls); use {fix}, or pass max_lift=np.inf to silence this",
            BoxWarning, stacklevel=2)
    return lo, hi
