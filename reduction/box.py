"""The reduced domain Theta_l on which the HJB is solved (paper, section 2).

``'paper'``: the box that contains ``W'x`` for *every* x with ``|x|_inf <= a``: component i
in ``[-a |w_i|_1, a |w_i|_1]`` (guaranteed, no sampling). ``'sampled'`` (beyond the paper):
quantiles of ``W'x`` over random x of the cube, widened by a margin. For random x of the cube
``w_i'x`` has standard deviation ``a |w_i|_2 / sqrt(3)``, far below the worst case
``a |w_i|_1`` when ``w_i`` is spread over many nodes (up to a factor ``sqrt(3 n)``): the
paper's box then spends most HJB grid nodes where no projected state of the cube lies, while
the sampled box resolves the typical states finely but may miss rare extreme ones (the HJB
then extrapolates at the boundary). The paper's box is the default.

Measured on the linear example (n = 61, a = 0.2, l = 4, all four bases): the sampled box
(10^4 samples, coverage 0.999, margin 0.1) is 0.32-0.41 of the paper's width per axis (about
1/80 of its volume at l = 4), and holds 99.96-99.97 % of 10^5 fresh states of the cube; the
largest ``|w_i'x|`` over those states reaches only 0.33-0.49 of the paper's bound.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from .basis import Basis

__all__ = ["reduced_box", "box_from_states", "cube_samples", "BOX_METHODS"]

#: Box constructions of :func:`reduced_box`.
BOX_METHODS = ("paper", "sampled")


def _radius(a: float) -> float:
    if isinstance(a, bool) or not isinstance(a, (int, float, np.integer, np.floating)):
        raise TypeError(f"a must be a positive number, got {type(a).__name__} {a!r}")
    a = float(a)
    if not (np.isfinite(a) and a > 0):
        raise ValueError(
            f"a={a} must be positive and finite: it is the radius of the set |x|_inf <= a "
            f"(the paper uses a = 0.2)"
        )
    return a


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

    Returns
    -------
    lo, hi : ndarray, shape (l,)
        For the HJB grid: ``hjb.Grid.uniform(lo, hi, shape)``.
    """
    if method not in BOX_METHODS:
        raise ValueError(f"method must be one of {list(BOX_METHODS)}, got {method!r}")
    a = _radius(a)
    r = a * np.abs(basis.W).sum(axis=0)
    if method == "paper":
        return -r, r.copy()
    X = cube_samples(basis.n, a, samples, seed=seed)
    lo, hi = box_from_states(basis, X, coverage=coverage, margin=margin)
    return np.maximum(lo, -r), np.minimum(hi, r)
