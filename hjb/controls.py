"""Discrete control sets: validation, product grids and snapping to the nearest control."""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["control_grid", "as_control_set", "snap"]

#: Largest product control set :func:`control_grid` builds (bytes of the (K, m) array).
MAX_CONTROL_BYTES = 2e9


def control_grid(*axes: ArrayLike) -> np.ndarray:
    """Product control set of 1-D sets, shape (K, m) with K = prod of the axis sizes.

    Parameters
    ----------
    *axes : array_like
        One entry per control component: either ``(lo, hi, n)`` for ``n`` equidistant values
        on ``[lo, hi]`` (``n`` an int, at least 1) or an explicit 1-D array of values.

    Returns
    -------
    ndarray, shape (K, m)
        All combinations, last component varying fastest.

    Examples
    --------
    >>> control_grid((-2, 2, 301)).shape
    (301, 1)
    >>> control_grid((-1, 1, 21), [-0.5, 0.0, 0.5]).shape
    (63, 2)
    """
    if not axes:
        raise ValueError("control_grid needs at least one axis, e.g. control_grid((-1, 1, 21))")
    sizes = []
    for i, axis in enumerate(axes):  # the sizes first: refuse a huge set before allocating it
        if isinstance(axis, tuple) and len(axis) == 3 and isinstance(axis[2], (int, np.integer)):
            if isinstance(axis[2], bool) or axis[2] < 1:
                raise ValueError(f"axes[{i}]={axis!r}: the count must be an int >= 1")
            sizes.append(int(axis[2]))
        else:
            sizes.append(int(np.size(axis)))
    K = math.prod(sizes)
    if K * len(axes) * 8 > MAX_CONTROL_BYTES:
        raise ValueError(f"control_grid of axes with {' x '.join(map(str, sizes))} values is {K:.3g} "
                         f"controls of {len(axes)} components, about {K * len(axes) * 8 / 1e9:.3g} GB "
                         f"(more than {MAX_CONTROL_BYTES / 1e9:g} GB); pass fewer values per axis")
    values = []
    for i, axis in enumerate(axes):
        if isinstance(axis, tuple) and len(axis) == 3 and isinstance(axis[2], (int, np.integer)):
            lo, hi, n = axis
            if isinstance(lo, (bool, str, bytes)) or isinstance(hi, (bool, str, bytes)) \
                    or np.iscomplexobj(lo) or np.iscomplexobj(hi) \
                    or not (np.isfinite(lo) and np.isfinite(hi)) or lo > hi:
                raise ValueError(f"axes[{i}]={axis!r}: need finite lo <= hi")
            v = np.linspace(float(lo), float(hi), int(n))
        else:
            if np.iscomplexobj(axis):
                raise TypeError(f"axes[{i}] must be real, got a complex array; pass its real part")
            try:
                v = np.asarray(axis, dtype=float)
            except (TypeError, ValueError):
                raise TypeError(f"axes[{i}] must be (lo, hi, n) or a 1-D array of numbers, got "
                                f"{type(axis).__name__} {axis!r}") from None
            if v.ndim != 1 or v.size == 0:
                raise ValueError(
                    f"axes[{i}] must be (lo, hi, n) or a non-empty 1-D array, got shape {v.shape}"
                )
        values.append(v)
    mesh = np.meshgrid(*values, indexing="ij")  # the last component varies fastest
    return np.stack([c.reshape(-1) for c in mesh], axis=1)


def as_control_set(controls: ArrayLike) -> np.ndarray:
    """Validate a discrete control set and return it as a float array of shape (K, m).

    A 1-D array of K values means m = 1.
    """
    if np.iscomplexobj(controls):
        raise TypeError("controls must be real, got a complex array; pass its real part")
    try:
        c = np.asarray(controls, dtype=float)
    except (TypeError, ValueError) as err:
        raise TypeError(f"controls must be a numeric array of shape (K, m): {err}") from None
    if c.ndim == 1:
        c = c[:, None]
    if c.ndim != 2:
        raise ValueError(f"controls must have shape (K, m), got {c.shape}")
    if c.shape[0] == 0 or c.shape[1] == 0:
        raise ValueError(
            f"controls is empty (shape {c.shape}); pass at least one control, e.g. "
            "np.linspace(-2, 2, 301)[:, None] or hjb.control_grid((-2, 2, 301))"
        )
    if not np.all(np.isfinite(c)):
        raise ValueError("controls contains NaN or inf; pass finite control values")
    return np.ascontiguousarray(c)


def snap(controls: np.ndarray, U: ArrayLike, *, chunk: int = 4096) -> np.ndarray:
    """Index of the nearest control for each row of ``U``.

    Distance is Euclidean after scaling each component by the control set's range (so a
    saturated value snaps to the nearest bound).

    Parameters
    ----------
    controls : ndarray, shape (K, m)
    U : array_like, shape (n, m)

    Returns
    -------
    ndarray of int, shape (n,)
    """
    U = np.asarray(U, dtype=float)
    if U.ndim == 1 and controls.shape[1] == 1:
        U = U[:, None]
    if U.ndim != 2 or U.shape[1] != controls.shape[1]:
        raise ValueError(f"U must have shape (n, {controls.shape[1]}), got {U.shape}")
    span = np.ptp(controls, axis=0)
    scale = np.where(span > 0, span, 1.0)
    c = controls / scale
    c2 = (c**2).sum(axis=1)
    out = np.empty(U.shape[0], dtype=np.int64)
    for s in range(0, U.shape[0], chunk):
        u = U[s : s + chunk] / scale
        out[s : s + chunk] = np.argmin(c2[None, :] - 2.0 * u @ c.T, axis=1)
    return out
