"""Finite-difference building blocks on uniform meshes with homogeneous Dirichlet boundaries.

The meshes hold only the interior nodes; the boundary values are zero and never stored.
Operators are returned as sparse :class:`casadi.DM` matrices, so they apply directly to
CasADi symbols (``D2 @ w``); ``D.sparse()`` gives a SciPy matrix and ``D.full()`` a dense
NumPy array. Indicators are NumPy vectors of shape (n,) (``b * u`` is a column); quadrature
and output weights are NumPy rows of shape (1, n), i.e. output matrices (``c @ w``).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sp

__all__ = ["Mesh1D", "Mesh2D", "FIRST_DERIVATIVE_SCHEMES"]

FIRST_DERIVATIVE_SCHEMES = ("backward", "forward", "central")

# Nodes within this fraction of h of an interval end count as inside it.
_EDGE_TOL = 1e-9


def _check_interval(name: str, lo: float, hi: float) -> tuple[float, float]:
    lo, hi = float(lo), float(hi)
    if not (np.isfinite(lo) and np.isfinite(hi)):
        raise ValueError(f"{name}=({lo}, {hi}) must have finite ends")
    if not lo < hi:
        raise ValueError(
            f"{name}=({lo}, {hi}) is empty or inverted; pass (lo, hi) with lo < hi"
        )
    return lo, hi


def _check_n(name: str, n: int) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {type(n).__name__} {n!r}")
    if n < 3:
        raise ValueError(f"{name}={n} is too small; pass at least 3 interior nodes")
    return int(n)


def _to_dm(matrix: sp.spmatrix | sp.sparray) -> ca.DM:
    return ca.DM(sp.csc_matrix(matrix))


def _second_difference(n: int, h: float) -> sp.csc_matrix:
    return sp.diags([1.0, -2.0, 1.0], [-1, 0, 1], shape=(n, n), format="csc") / h**2


def _first_difference(n: int, h: float, scheme: str) -> sp.csc_matrix:
    if scheme not in FIRST_DERIVATIVE_SCHEMES:
        raise ValueError(f"scheme must be one of {list(FIRST_DERIVATIVE_SCHEMES)}, got {scheme!r}")
    if scheme == "backward":  # (w_i - w_{i-1}) / h
        diagonals, offsets, scale = [1.0, -1.0], [0, -1], 1.0 / h
    elif scheme == "forward":  # (w_{i+1} - w_i) / h
        diagonals, offsets, scale = [-1.0, 1.0], [0, 1], 1.0 / h
    else:  # (w_{i+1} - w_{i-1}) / (2h)
        diagonals, offsets, scale = [-1.0, 1.0], [-1, 1], 0.5 / h
    return sp.diags(diagonals, offsets, shape=(n, n), format="csc") * scale


@dataclass(frozen=True)
class Mesh1D:
    """Uniform mesh of the interior of ``[lo, hi]`` with homogeneous Dirichlet boundaries.

    Build it with :meth:`Mesh1D.dirichlet`. Node ``i`` (``0 <= i < n``) sits at
    ``x[i] = lo + (i + 1) h`` with ``h = (hi - lo) / (n + 1)``.

    Attributes
    ----------
    lo, hi : float
        Ends of the interval.
    n : int
        Number of interior nodes (the state dimension).
    """

    lo: float
    hi: float
    n: int

    @classmethod
    def dirichlet(cls, lo: float, hi: float, n: int) -> "Mesh1D":
        """Mesh of ``n >= 3`` interior nodes on ``[lo, hi]``, boundary values zero."""
        lo, hi = _check_interval("interval", lo, hi)
        return cls(lo, hi, _check_n("n", n))

    @property
    def h(self) -> float:
        """Mesh width ``(hi - lo) / (n + 1)``."""
        return (self.hi - self.lo) / (self.n + 1)

    @property
    def x(self) -> np.ndarray:
        """Interior node coordinates, shape (n,)."""
        return self.lo + self.h * np.arange(1, self.n + 1)

    @property
    def points(self) -> np.ndarray:
        """Node coordinates as a column, shape (n, 1) (same layout as :attr:`Mesh2D.points`)."""
        return self.x[:, None]

    def second_derivative(self) -> ca.DM:
        """``w_xx`` by the 3-point stencil ``(w_{i-1} - 2 w_i + w_{i+1}) / h^2``, sparse (n, n)."""
        return _to_dm(_second_difference(self.n, self.h))

    def first_derivative(self, *, scheme: str = "central") -> ca.DM:
        """``w_x`` by a 2-point stencil, sparse (n, n).

        Parameters
        ----------
        scheme : {'backward', 'forward', 'central'}
            ``(w_i - w_{i-1})/h``, ``(w_{i+1} - w_i)/h`` or ``(w_{i+1} - w_{i-1})/(2h)``.
        """
        return _to_dm(_first_difference(self.n, self.h, scheme))

    def upwind_derivative(self, velocity: float) -> ca.DM:
        """``w_x`` upwinded for the transport ``w_t + velocity w_x = 0``, sparse (n, n).

        Backward differences for ``velocity > 0``, forward for ``velocity < 0``.
        """
        velocity = float(velocity)
        if velocity == 0.0 or not np.isfinite(velocity):
            raise ValueError(f"velocity={velocity} must be finite and nonzero to define upwinding")
        return self.first_derivative(scheme="backward" if velocity > 0 else "forward")

    def indicator(self, lo: float, hi: float) -> np.ndarray:
        """Indicator of the subinterval ``[lo, hi]`` at the nodes, shape (n,).

        Raises if no node lies in the subinterval (the control or output would vanish).
        """
        lo, hi = _check_interval("subinterval", lo, hi)
        tol = _EDGE_TOL * self.h
        mask = (self.x >= lo - tol) & (self.x <= hi + tol)
        if not mask.any():
            raise ValueError(
                f"subinterval=({lo}, {hi}) contains no node of the mesh on "
                f"[{self.lo}, {self.hi}] with h={self.h:.4g}; widen it or refine n"
            )
        return mask.astype(float)

    def integral_weights(self, lo: float | None = None, hi: float | None = None) -> np.ndarray:
        """Row ``c`` with ``c @ w ~ int_lo^hi w dx`` (rectangle rule), shape (1, n).

        Without bounds the integral is over the whole interval; with zero boundary values the
        rectangle rule then equals the trapezoidal rule.
        """
        if lo is None and hi is None:
            return np.full((1, self.n), self.h)
        lo = self.lo if lo is None else lo
        hi = self.hi if hi is None else hi
        return self.h * self.indicator(lo, hi)[None, :]

    def average_weights(self, lo: float, hi: float) -> np.ndarray:
        """Row ``c`` with ``c @ w ~ (1 / (hi - lo)) int_lo^hi w dx``, shape (1, n)."""
        lo, hi = _check_interval("subinterval", lo, hi)
        return self.integral_weights(lo, hi) / (hi - lo)


@dataclass(frozen=True)
class Mesh2D:
    """Uniform mesh of the interior of a rectangle with homogeneous Dirichlet boundaries.

    Build it with :meth:`Mesh2D.dirichlet`. Unknowns are ordered with x fastest:
    index ``k = i + nx * j`` for node ``(x[i], y[j])``.

    Attributes
    ----------
    x_interval, y_interval : tuple of float
        Sides of the rectangle.
    shape : tuple of int
        Interior nodes ``(nx, ny)``; the state dimension is ``nx * ny``.
    """

    x_interval: tuple[float, float]
    y_interval: tuple[float, float]
    shape: tuple[int, int]

    @classmethod
    def dirichlet(
        cls,
        x_interval: tuple[float, float],
        y_interval: tuple[float, float],
        shape: tuple[int, int],
    ) -> "Mesh2D":
        """Mesh of ``nx x ny`` interior nodes (each at least 3) on a rectangle."""
        xi = _check_interval("x_interval", *x_interval)
        yi = _check_interval("y_interval", *y_interval)
        if len(shape) != 2:
            raise ValueError(f"shape={shape!r} must be (nx, ny)")
        nx, ny = _check_n("shape[0]", shape[0]), _check_n("shape[1]", shape[1])
        return cls(xi, yi, (nx, ny))

    @property
    def axes(self) -> tuple[Mesh1D, Mesh1D]:
        """The two 1-D meshes whose tensor product this is."""
        return Mesh1D(*self.x_interval, self.shape[0]), Mesh1D(*self.y_interval, self.shape[1])

    @property
    def n(self) -> int:
        """Number of unknowns ``nx * ny``."""
        return self.shape[0] * self.shape[1]

    @property
    def h(self) -> tuple[float, float]:
        """Mesh widths ``(hx, hy)``."""
        ax, ay = self.axes
        return ax.h, ay.h

    @property
    def points(self) -> np.ndarray:
        """Node coordinates, shape (n, 2), x fastest."""
        ax, ay = self.axes
        xx, yy = np.meshgrid(ax.x, ay.x, indexing="xy")
        return np.column_stack([xx.ravel(), yy.ravel()])

    def laplacian(self) -> ca.DM:
        """5-point Laplacian ``w_xx + w_yy``, sparse (n, n)."""
        ax, ay = self.axes
        dxx = sp.kron(sp.identity(ay.n), _second_difference(ax.n, ax.h))
        dyy = sp.kron(_second_difference(ay.n, ay.h), sp.identity(ax.n))
        return _to_dm(dxx + dyy)

    def indicator(self, x_range: tuple[float, float], y_range: tuple[float, float]) -> np.ndarray:
        """Indicator of the sub-rectangle ``x_range x y_range`` at the nodes, shape (n,)."""
        ax, ay = self.axes
        return np.kron(ay.indicator(*y_range), ax.indicator(*x_range))

    def integral_weights(
        self,
        x_range: tuple[float, float] | None = None,
        y_range: tuple[float, float] | None = None,
    ) -> np.ndarray:
        """Row ``c`` with ``c @ w ~`` the integral over a sub-rectangle (default: all), (1, n)."""
        ax, ay = self.axes
        wx = ax.integral_weights(*(x_range or (None, None)))
        wy = ay.integral_weights(*(y_range or (None, None)))
        return np.kron(wy, wx)

    def average_weights(
        self, x_range: tuple[float, float], y_range: tuple[float, float]
    ) -> np.ndarray:
        """Row ``c`` with ``c @ w ~`` the mean over the sub-rectangle, shape (1, n)."""
        xr = _check_interval("x_range", *x_range)
        yr = _check_interval("y_range", *y_range)
        area = (xr[1] - xr[0]) * (yr[1] - yr[0])
        return self.integral_weights(xr, yr) / area
