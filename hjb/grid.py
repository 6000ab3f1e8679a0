"""Uniform tensor grids on a box: the nodes on which the value function is stored."""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["Grid"]


def _floats(name: str, value) -> tuple[float, ...]:
    try:
        a = np.atleast_1d(np.asarray(value, dtype=float))
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name} must be a sequence of numbers, got {value!r}: {err}") from None
    if a.ndim != 1:
        raise ValueError(f"{name} must be 1-D, got shape {a.shape}; pass one entry per state "
                         "dimension")
    return tuple(float(v) for v in a)


def as_points(X: ArrayLike) -> np.ndarray:
    """Evaluation points ``X`` as a float array; TypeError naming X for non-numeric or
    complex input (NumPy would say "could not convert" or drop the imaginary part)."""
    if np.iscomplexobj(X):
        raise TypeError("X must be real, got a complex array; pass its real part")
    try:
        arr = np.asarray(X, dtype=float)
    except (TypeError, ValueError) as err:
        raise TypeError(f"X must be an array of numbers of shape (n, l), got "
                        f"{type(X).__name__} ({err})") from None
    return arr



def check_solution_controls(controls: np.ndarray) -> np.ndarray:
    """The control set of a solution, (K, m) with K, m >= 1, before a feedback indexes it
    (an empty or 1-D set gave ZeroDivisionError or IndexError there)."""
    shape = np.shape(controls)
    if len(shape) != 2 or shape[0] < 1 or shape[1] < 1:
        raise ValueError(f"the solution's controls have shape {shape}; a feedback needs a control "
                         "set of shape (K, m) with K, m >= 1 (one control per row: pass "
                         "controls[:, None] for one input)")
    return controls


def _integers(value) -> tuple[int, ...]:
    raw = np.atleast_1d(np.asarray(value))
    if raw.ndim != 1:
        raise ValueError(f"shape must be 1-D, got shape {raw.shape}; pass one entry per state "
                         "dimension")
    out = []
    for v in raw.tolist():  # Python ints and floats: no int64 overflow
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise TypeError(f"shape must hold integers, got {raw.tolist()}")
        if isinstance(v, float):
            if not (math.isfinite(v) and v == round(v)):
                raise TypeError(f"shape must hold integers, got {raw.tolist()}")
            v = int(v)
        out.append(v)
    return tuple(out)


@dataclass(frozen=True)
class Grid:
    """Equidistant tensor grid on the box ``[lo_1, hi_1] x ... x [lo_l, hi_l]``.

    Build it with :meth:`Grid.uniform` (the constructor runs the same checks). Nodes are
    ordered C-style (the last axis varies fastest), so ``values.reshape(grid.shape)`` is the
    value array on the grid and node ``k`` of :meth:`nodes` is
    ``np.unravel_index(k, grid.shape)``.

    Attributes
    ----------
    lo, hi : tuple of float, length l
        Box corners.
    shape : tuple of int, length l
        Nodes per axis (each at least 2).
    """

    lo: tuple[float, ...]
    hi: tuple[float, ...]
    shape: tuple[int, ...]

    def __post_init__(self) -> None:
        # Validated here (not only in ``uniform``) so that ``Grid(lo=..., hi=..., shape=...)``
        # cannot build an empty, reversed or overflowing grid.
        lo, hi = _floats("lo", self.lo), _floats("hi", self.hi)
        shape = _integers(self.shape)
        if not (len(lo) == len(hi) == len(shape)) or len(lo) == 0:
            raise ValueError(
                f"lo, hi and shape must have the same positive length, got {len(lo)}, "
                f"{len(hi)}, {len(shape)}; pass one entry per state dimension"
            )
        if not all(math.isfinite(v) for v in lo + hi):
            raise ValueError(f"lo={list(lo)} and hi={list(hi)} must be finite")
        for i, (l, h) in enumerate(zip(lo, hi)):
            if not l < h:
                raise ValueError(
                    f"lo[{i}]={l} must be below hi[{i}]={h}; pass lo < hi on every axis"
                )
        for i, n in enumerate(shape):
            if n < 2:
                raise ValueError(
                    f"shape[{i}]={n} is below 2; pass at least 2 nodes per axis "
                    "(4 for cubic interpolation)"
                )
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "shape", shape)

    @classmethod
    def uniform(cls, lo: ArrayLike, hi: ArrayLike, shape: ArrayLike) -> "Grid":
        """Equidistant grid with ``shape[i]`` nodes on ``[lo[i], hi[i]]`` (ends included).

        Parameters
        ----------
        lo, hi : array_like, shape (l,)
            Box corners, finite, ``lo < hi`` componentwise. Scalars mean l = 1.
        shape : array_like of int, shape (l,)
            Nodes per axis, each at least 2 (cubic interpolation needs at least 4).

        Examples
        --------
        >>> Grid.uniform([-1, -1], [1, 1], [41, 41]).spacing
        (0.05, 0.05)
        """
        return cls(lo=lo, hi=hi, shape=shape)

    @property
    def ndim(self) -> int:
        """State dimension l."""
        return len(self.shape)

    @property
    def size(self) -> int:
        """Number of nodes N = prod(shape) (a Python int: no overflow for huge shapes)."""
        return math.prod(self.shape)

    @property
    def spacing(self) -> tuple[float, ...]:
        """Node spacing dx per axis, ``(hi - lo) / (shape - 1)``."""
        return tuple((h - l) / (n - 1) for l, h, n in zip(self.lo, self.hi, self.shape))

    @property
    def axes(self) -> tuple[np.ndarray, ...]:
        """Node coordinates per axis, ``axes[i]`` of shape ``(shape[i],)``."""
        return tuple(np.linspace(l, h, n) for l, h, n in zip(self.lo, self.hi, self.shape))

    def nodes(self) -> np.ndarray:
        """All nodes, shape (N, l), C order (last axis fastest)."""
        mesh = np.meshgrid(*self.axes, indexing="ij")
        return np.stack([m.ravel() for m in mesh], axis=1)

    def clip(self, X: ArrayLike) -> np.ndarray:
        """Project points onto the box (componentwise clipping), shape (N, l) -> (N, l)."""
        return np.clip(np.asarray(X, dtype=float), self.lo, self.hi)

    def node_index(self, x: ArrayLike, *, rtol: float = 1e-9) -> int | None:
        """Flat index of the node at ``x`` (shape (l,)), or None if ``x`` is not a node.

        ``x`` counts as a node when it lies within ``rtol * dx`` of one on every axis.
        """
        x = np.asarray(x, dtype=float).reshape(-1)
        if x.size != self.ndim:
            raise ValueError(f"x has {x.size} entries, the grid has dimension {self.ndim}")
        idx = []
        for xi, l, d, n in zip(x, self.lo, self.spacing, self.shape):
            s = (xi - l) / d
            k = int(round(s))
            if not (0 <= k < n) or abs(s - k) > rtol:
                return None
            idx.append(k)
        return int(np.ravel_multi_index(tuple(idx), self.shape))
