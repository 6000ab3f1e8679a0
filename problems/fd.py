"""Finite-difference building blocks on uniform meshes.

Each end of an interval (each side of a rectangle) carries a :class:`Boundary`: homogeneous
Dirichlet ``w = 0`` (the default; the boundary node is not stored), Neumann ``dw/dn = 0``
(zero flux) or Robin ``dw/dn + alpha w = 0`` with ``n`` the outward normal. At a Neumann or
Robin end the boundary node is an unknown, and the stencils that reach past it use the
ghost value the boundary condition gives to second order: at the left end
``w_{-1} = w_1 - 2 h alpha w_0`` (central difference of ``dw/dn = -w_x``), at the right end
``w_{n} = w_{n-2} - 2 h alpha w_{n-1}``. Operators are returned as sparse :class:`casadi.DM` matrices, so they apply directly to
CasADi symbols (``D2 @ w``); ``D.sparse()`` gives a SciPy matrix and ``D.full()`` a dense
NumPy array. Indicators are NumPy vectors of shape (n,) (``b * u`` is a column); quadrature
and output weights are NumPy rows of shape (1, n), i.e. output matrices (``c @ w``).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np
import scipy.sparse as sp

from .container import check_choice

__all__ = ["Boundary", "Mesh1D", "Mesh2D", "FIRST_DERIVATIVE_SCHEMES", "BOUNDARY_KINDS"]

FIRST_DERIVATIVE_SCHEMES = ("backward", "forward", "central")
#: Boundary conditions of :class:`Boundary`.
BOUNDARY_KINDS = ("dirichlet", "neumann", "robin")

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


def _numbers(name: str, values) -> tuple[float, ...]:
    try:
        return tuple(float(v) for v in values)
    except (TypeError, ValueError):
        raise TypeError(f"{name}={values!r} must be numbers") from None


def _check_n(name: str, n: int) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {type(n).__name__} {n!r}")
    if n < 3:
        raise ValueError(f"{name}={n} is too small; pass at least 3 interior nodes")
    return int(n)


def _to_dm(matrix: sp.spmatrix | sp.sparray) -> ca.DM:
    m = sp.csc_matrix(matrix)
    m.eliminate_zeros()
    m.sort_indices()  # CasADi requires sorted row indices in each column
    return ca.DM(m)


@dataclass(frozen=True)
class Boundary:
    """A homogeneous boundary condition at one end of an interval or side of a rectangle.

    Build it with :meth:`dirichlet`, :meth:`neumann` or :meth:`robin`.

    Attributes
    ----------
    kind : {'dirichlet', 'neumann', 'robin'}
        ``w = 0``, ``dw/dn = 0`` or ``dw/dn + alpha w = 0`` (``n`` the outward normal).
    alpha : float
        Robin coefficient (0 for the other kinds); ``alpha > 0`` means heat loss.
    """

    kind: str = "dirichlet"
    alpha: float = 0.0

    def __post_init__(self) -> None:
        check_choice("kind", self.kind, BOUNDARY_KINDS)
        alpha = float(self.alpha)
        if not np.isfinite(alpha):
            raise ValueError(f"alpha={self.alpha!r} must be finite")
        if self.kind != "robin" and alpha != 0.0:
            raise ValueError(
                f"alpha={alpha} applies to Robin boundaries only; use Boundary.robin({alpha})"
            )
        object.__setattr__(self, "alpha", alpha)

    @classmethod
    def dirichlet(cls) -> "Boundary":
        """``w = 0``."""
        return cls("dirichlet")

    @classmethod
    def neumann(cls) -> "Boundary":
        """``dw/dn = 0`` (zero flux)."""
        return cls("neumann")

    @classmethod
    def robin(cls, alpha: float) -> "Boundary":
        """``dw/dn + alpha w = 0`` with the outward normal ``n``."""
        return cls("robin", alpha)

    @property
    def stored(self) -> bool:
        """True if the boundary node is an unknown (Neumann, Robin)."""
        return self.kind != "dirichlet"


_DIRICHLET = Boundary()


def _as_boundary(name: str, value: "Boundary | str") -> Boundary:
    if isinstance(value, Boundary):
        return value
    if value in ("dirichlet", "neumann"):
        return Boundary(value)
    raise TypeError(
        f"{name} must be a problems.Boundary or one of ['dirichlet', 'neumann'], got {value!r}; "
        f"use Boundary.robin(alpha) for a Robin condition"
    )


def _extension(n: int, h: float, left: Boundary, right: Boundary) -> sp.csc_matrix:
    """Map the n unknowns to the n + 2 values ``(outer left, unknowns, outer right)``.

    The outer value is the boundary value 0 (Dirichlet) or the ghost value of the boundary
    condition (Neumann, Robin; see the module docstring).
    """
    rows, cols, vals = [np.arange(1, n + 1)], [np.arange(n)], [np.ones(n)]
    if left.stored:
        rows.append([0, 0])
        cols.append([1, 0])
        vals.append([1.0, -2.0 * h * left.alpha])
    if right.stored:
        rows.append([n + 1, n + 1])
        cols.append([n - 2, n - 1])
        vals.append([1.0, -2.0 * h * right.alpha])
    X = sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n + 2, n))
    X.eliminate_zeros()  # a Neumann end's 0 * alpha
    return X


def _stencil(n: int, h: float, left: Boundary, right: Boundary, diagonals, offsets) -> sp.csc_matrix:
    """A 3-point stencil on the unknowns, with the outer values eliminated."""
    full = sp.diags(diagonals, [o + 1 for o in offsets], shape=(n, n + 2), format="csc")
    return (full @ _extension(n, h, left, right)).tocsc()


def _second_difference(n: int, h: float, left: Boundary = _DIRICHLET,
                       right: Boundary = _DIRICHLET) -> sp.csc_matrix:
    return _stencil(n, h, left, right, [1.0, -2.0, 1.0], [-1, 0, 1]) / h**2


def _first_difference(n: int, h: float, scheme: str, left: Boundary = _DIRICHLET,
                      right: Boundary = _DIRICHLET) -> sp.csc_matrix:
    check_choice("scheme", scheme, FIRST_DERIVATIVE_SCHEMES)
    if scheme == "backward":  # (w_i - w_{i-1}) / h
        diagonals, offsets, scale = [1.0, -1.0], [0, -1], 1.0 / h
    elif scheme == "forward":  # (w_{i+1} - w_i) / h
        diagonals, offsets, scale = [-1.0, 1.0], [0, 1], 1.0 / h
    else:  # (w_{i+1} - w_{i-1}) / (2h)
        diagonals, offsets, scale = [-1.0, 1.0], [-1, 1], 0.5 / h
    return _stencil(n, h, left, right, diagonals, offsets) * scale


@dataclass(frozen=True)
class Mesh1D:
    """Uniform mesh of ``[lo, hi]``; the unknowns are the nodes not fixed by a Dirichlet end.

    Build it with :meth:`Mesh1D.dirichlet` (both ends ``w = 0``: interior nodes only, node
    ``i`` at ``lo + (i + 1) h`` with ``h = (hi - lo) / (n + 1)``), :meth:`Mesh1D.neumann` (both
    ends zero flux: ``n`` nodes including both ends, ``h = (hi - lo) / (n - 1)``) or
    :meth:`Mesh1D.with_boundaries` (any :class:`Boundary` per end).

    Attributes
    ----------
    lo, hi : float
        Ends of the interval.
    n : int
        Number of unknowns (the state dimension).
    left, right : Boundary
        Boundary conditions at ``lo`` and ``hi``.
    """

    lo: float
    hi: float
    n: int
    left: Boundary = _DIRICHLET
    right: Boundary = _DIRICHLET

    def __post_init__(self) -> None:
        # validated here (not only in the named constructors): Mesh1D(5, 0, -3) is refused
        lo, hi = _check_interval("(lo, hi)", *_numbers("Mesh1D (lo, hi)", (self.lo, self.hi)))
        object.__setattr__(self, "lo", lo)
        object.__setattr__(self, "hi", hi)
        object.__setattr__(self, "n", _check_n("n", self.n))
        object.__setattr__(self, "left", _as_boundary("left", self.left))
        object.__setattr__(self, "right", _as_boundary("right", self.right))

    @classmethod
    def dirichlet(cls, lo: float, hi: float, n: int) -> "Mesh1D":
        """Mesh of ``n >= 3`` interior nodes on ``[lo, hi]``, boundary values zero."""
        return cls.with_boundaries(lo, hi, n)

    @classmethod
    def neumann(cls, lo: float, hi: float, n: int) -> "Mesh1D":
        """Mesh of ``n >= 3`` nodes on ``[lo, hi]`` (both ends included), zero flux at both."""
        return cls.with_boundaries(lo, hi, n, left="neumann", right="neumann")

    @classmethod
    def with_boundaries(
        cls,
        lo: float,
        hi: float,
        n: int,
        *,
        left: Boundary | str = "dirichlet",
        right: Boundary | str = "dirichlet",
    ) -> "Mesh1D":
        """Mesh of ``n >= 3`` unknowns on ``[lo, hi]`` with the given boundary conditions.

        Parameters
        ----------
        lo, hi : float
        n : int
            Number of unknowns: the interior nodes plus the Neumann/Robin end nodes.
        left, right : Boundary or {'dirichlet', 'neumann'}
            E.g. ``left=Boundary.robin(2.0)``.

        Examples
        --------
        >>> m = Mesh1D.with_boundaries(0.0, 1.0, 10, left="neumann")
        >>> float(m.x[0]), round(m.h, 12)
        (0.0, 0.1)
        """
        lo, hi = _check_interval("interval", lo, hi)
        return cls(lo, hi, _check_n("n", n), _as_boundary("left", left),
                   _as_boundary("right", right))

    @property
    def h(self) -> float:
        """Mesh width ``(hi - lo) / (n + 1 - #stored ends)``."""
        return (self.hi - self.lo) / (self.n + 1 - self.left.stored - self.right.stored)

    @property
    def x(self) -> np.ndarray:
        """Node coordinates of the unknowns, shape (n,)."""
        first = 0 if self.left.stored else 1
        return self.lo + self.h * np.arange(first, first + self.n)

    @property
    def points(self) -> np.ndarray:
        """Node coordinates as a column, shape (n, 1) (same layout as :attr:`Mesh2D.points`)."""
        return self.x[:, None]

    def second_derivative(self) -> ca.DM:
        """``w_xx`` by the 3-point stencil ``(w_{i-1} - 2 w_i + w_{i+1}) / h^2``, sparse (n, n).

        At a Neumann/Robin end the ghost value of the boundary condition closes the stencil.
        """
        return _to_dm(self._second_difference())

    def _second_difference(self) -> sp.csc_matrix:
        return _second_difference(self.n, self.h, self.left, self.right)

    def first_derivative(self, *, scheme: str = "central") -> ca.DM:
        """``w_x`` by a 2-point stencil, sparse (n, n).

        Parameters
        ----------
        scheme : {'backward', 'forward', 'central'}
            ``(w_i - w_{i-1})/h``, ``(w_{i+1} - w_i)/h`` or ``(w_{i+1} - w_{i-1})/(2h)``.
        """
        return _to_dm(_first_difference(self.n, self.h, scheme, self.left, self.right))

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
        """Row ``c`` with ``c @ w ~ int_lo^hi w dx``, shape (1, n).

        Without bounds: the trapezoidal rule over the whole interval (weight ``h``, and
        ``h / 2`` at a stored end node; zero Dirichlet values need no weight). With bounds:
        the rectangle rule ``h`` times the indicator of ``[lo, hi]``.
        """
        if lo is None and hi is None:
            c = np.full((1, self.n), self.h)
            if self.left.stored:
                c[0, 0] *= 0.5
            if self.right.stored:
                c[0, -1] *= 0.5
            return c
        lo = self.lo if lo is None else lo
        hi = self.hi if hi is None else hi
        return self.h * self.indicator(lo, hi)[None, :]

    def average_weights(self, lo: float, hi: float) -> np.ndarray:
        """Row ``c`` with ``c @ w ~ (1 / (hi - lo)) int_lo^hi w dx``, shape (1, n)."""
        lo, hi = _check_interval("subinterval", lo, hi)
        return self.integral_weights(lo, hi) / (hi - lo)


@dataclass(frozen=True)
class Mesh2D:
    """Uniform tensor mesh of a rectangle, with a :class:`Boundary` on each side.

    Build it with :meth:`Mesh2D.dirichlet` (``w = 0`` on every side, interior nodes only),
    :meth:`Mesh2D.neumann` (zero flux on every side) or :meth:`Mesh2D.with_boundaries`.
    Unknowns are ordered with x fastest: index ``k = i + nx * j`` for node ``(x[i], y[j])``.

    Attributes
    ----------
    x_interval, y_interval : tuple of float
        Sides of the rectangle.
    shape : tuple of int
        Unknowns per direction ``(nx, ny)``; the state dimension is ``nx * ny``.
    boundaries : tuple of Boundary
        ``(left, right, bottom, top)``: at ``x = x_interval[0]``, ``x = x_interval[1]``,
        ``y = y_interval[0]``, ``y = y_interval[1]``.
    """

    x_interval: tuple[float, float]
    y_interval: tuple[float, float]
    shape: tuple[int, int]
    boundaries: tuple[Boundary, Boundary, Boundary, Boundary] = (_DIRICHLET,) * 4

    def __post_init__(self) -> None:
        for name in ("x_interval", "y_interval"):
            value = _numbers(name, getattr(self, name))
            if len(value) != 2:
                raise ValueError(f"{name}={getattr(self, name)!r} must be (lo, hi)")
            object.__setattr__(self, name, _check_interval(name, *value))
        if isinstance(self.shape, (str, bytes)) or not hasattr(self.shape, "__len__") or len(self.shape) != 2:
            raise ValueError(f"shape={self.shape!r} must be (nx, ny)")
        object.__setattr__(self, "shape", (_check_n("shape[0]", self.shape[0]),
                                           _check_n("shape[1]", self.shape[1])))
        b = self.boundaries
        if isinstance(b, (str, Boundary)) or not hasattr(b, "__len__") or len(b) != 4:
            raise ValueError(f"boundaries={b!r} must be 4 boundary conditions (left, right, "
                             "bottom, top)")
        object.__setattr__(self, "boundaries", tuple(
            _as_boundary(f"boundaries[{i}]", v) for i, v in enumerate(b)))

    @classmethod
    def dirichlet(
        cls,
        x_interval: tuple[float, float],
        y_interval: tuple[float, float],
        shape: tuple[int, int],
    ) -> "Mesh2D":
        """Mesh of ``nx x ny`` interior nodes (each at least 3) on a rectangle."""
        return cls.with_boundaries(x_interval, y_interval, shape)

    @classmethod
    def neumann(
        cls,
        x_interval: tuple[float, float],
        y_interval: tuple[float, float],
        shape: tuple[int, int],
    ) -> "Mesh2D":
        """Mesh of ``nx x ny`` nodes (boundary included) with zero flux on every side."""
        return cls.with_boundaries(x_interval, y_interval, shape, left="neumann",
                                   right="neumann", bottom="neumann", top="neumann")

    @classmethod
    def with_boundaries(
        cls,
        x_interval: tuple[float, float],
        y_interval: tuple[float, float],
        shape: tuple[int, int],
        *,
        left: Boundary | str = "dirichlet",
        right: Boundary | str = "dirichlet",
        bottom: Boundary | str = "dirichlet",
        top: Boundary | str = "dirichlet",
    ) -> "Mesh2D":
        """Mesh of ``nx x ny`` unknowns (each at least 3) with a boundary condition per side.

        Parameters
        ----------
        x_interval, y_interval : (float, float)
        shape : (int, int)
        left, right, bottom, top : Boundary or {'dirichlet', 'neumann'}
            At ``x = x_interval[0]``, ``x = x_interval[1]``, ``y = y_interval[0]``,
            ``y = y_interval[1]``.
        """
        xi = _check_interval("x_interval", *x_interval)
        yi = _check_interval("y_interval", *y_interval)
        if len(shape) != 2:
            raise ValueError(f"shape={shape!r} must be (nx, ny)")
        nx, ny = _check_n("shape[0]", shape[0]), _check_n("shape[1]", shape[1])
        sides = tuple(_as_boundary(name, b) for name, b in
                      (("left", left), ("right", right), ("bottom", bottom), ("top", top)))
        return cls(xi, yi, (nx, ny), sides)

    @property
    def axes(self) -> tuple[Mesh1D, Mesh1D]:
        """The two 1-D meshes whose tensor product this is."""
        left, right, bottom, top = self.boundaries
        return (Mesh1D(*self.x_interval, self.shape[0], left, right),
                Mesh1D(*self.y_interval, self.shape[1], bottom, top))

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
        dxx = sp.kron(sp.identity(ay.n), ax._second_difference())
        dyy = sp.kron(ay._second_difference(), sp.identity(ax.n))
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
