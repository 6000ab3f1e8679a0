"""Uniform tensor grids on a box: the nodes on which the value function is stored."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

__all__ = ["Grid"]


@dataclass(frozen=True)
class Grid:
    """Equidistant tensor grid on the box ``[lo_1, hi_1] x ... x [lo_l, hi_l]``.

    Build it with :meth:`Grid.uniform`. Nodes are ordered C-style (the last axis varies
    fastest), so ``values.reshape(grid.shape)`` is the value array on the grid and node
    ``k`` of :meth:`nodes` is ``np.unravel_index(k, grid.shape)``.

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
        lo_a = np.atleast_1d(np.asarray(lo, dtype=float))
        hi_a = np.atleast_1d(np.asarray(hi, dtype=float))
        shape_raw = np.atleast_1d(np.asarray(shape))
        if lo_a.ndim != 1 or hi_a.ndim != 1 or shape_raw.ndim != 1:
            raise ValueError(
                f"lo, hi and shape must be 1-D, got shapes {lo_a.shape}, {hi_a.shape}, "
                f"{shape_raw.shape}; pass one entry per state dimension"
            )
        if not (lo_a.size == hi_a.size == shape_raw.size) or lo_a.size == 0:
            raise ValueError(
                f"lo, hi and shape must have the same positive length, got {lo_a.size}, "
                f"{hi_a.size}, {shape_raw.size}; pass one entry per state dimension"
            )
        if not np.issubdtype(shape_raw.dtype, np.integer):
            if not np.all(np.isfinite(shape_raw.astype(float))) or np.any(
                shape_raw.astype(float) != np.round(shape_raw.astype(float))
            ):
                raise TypeError(f"shape must hold integers, got {shape_raw.tolist()}")
        shape_a = shape_raw.astype(np.int64)
        if not (np.all(np.isfinite(lo_a)) and np.all(np.isfinite(hi_a))):
            raise ValueError(f"lo={lo_a.tolist()} and hi={hi_a.tolist()} must be finite")
        bad = np.flatnonzero(~(lo_a < hi_a))
        if bad.size:
            i = int(bad[0])
            raise ValueError(
                f"lo[{i}]={lo_a[i]} must be below hi[{i}]={hi_a[i]}; pass lo < hi on every axis"
            )
        small = np.flatnonzero(shape_a < 2)
        if small.size:
            i = int(small[0])
            raise ValueError(
                f"shape[{i}]={shape_a[i]} is below 2; pass at least 2 nodes per axis "
                "(4 for cubic interpolation)"
            )
        return cls(
            lo=tuple(float(v) for v in lo_a),
            hi=tuple(float(v) for v in hi_a),
            shape=tuple(int(v) for v in shape_a),
        )

    @property
    def ndim(self) -> int:
        """State dimension l."""
        return len(self.shape)

    @property
    def size(self) -> int:
        """Number of nodes N = prod(shape)."""
        return int(np.prod(self.shape, dtype=np.int64))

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
