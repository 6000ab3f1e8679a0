"""The symbolic control problem ``y' = f(y, u)``, cost ``g(y, u)``, output ``z = h(y)``.

A :class:`Problem` holds CasADi expressions and, derived once at construction, compiled
:class:`casadi.Function` objects (``problem.functions``). Its NumPy-facing methods take
states as rows: ``Y`` of shape ``(N, n)`` (or ``(n,)`` for one state) and controls ``U`` of
shape ``(N, m)`` (or ``(m,)``), and evaluate all ``N`` points in one vectorized call
(``Function.map``).

:meth:`Problem.linearize` is dense below :data:`SPARSE_MIN_N` states and sparse from there
on (``A`` a SciPy sparse array, the state weight ``Q`` a :class:`LowRankSymmetric` or sparse
array; see :class:`LinearSystem`); construction never forms an n x n dense matrix there.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from types import MappingProxyType
from numbers import Number
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp

from .container import real_array
from .parametric import Parameter, check_parameters, substitute

__all__ = ["Problem", "ProblemFunctions", "LinearSystem", "LowRankSymmetric", "SPARSE_MIN_N",
           "check_mass", "mass_diagonal", "mass_solver", "ElementMass", "MASS_CHECKS"]

_Symbolic = (ca.SX, ca.MX)

#: State dimension from which :meth:`Problem.linearize` returns a sparse ``A`` by default
#: (and :mod:`reduction`'s ``solver='auto'`` switches to the low-rank Lyapunov and Riccati
#: solvers). Measured by ``benchmarks/bench_lowrank.py`` (its ``threshold`` rows): the
#: low-rank path is already faster from n of about 150 (Riccati) and 250 (Lyapunov) on; the
#: dense path handles every cost (full-rank ``Q``, cross terms ``S``, the full ``P``) but its
#: O(n^3) time dominates soon after: at n = 400 (2-D Allen-Cahn, 20 x 20) one dense CARE (QZ
#: of 800 x 800) took 17 s against 1.8 s low-rank, and a study case 86 s against 11 s.
SPARSE_MIN_N = 256

# A sparse linearization holds Q as a LowRankSymmetric if its numerical rank is below this.
_Q_MAX_RANK = 64
# ... or as a sparse matrix if no probed column of the Hessian has more nonzeros than this.
_Q_MAX_COLUMN_NNZ = 64
_Q_PROBES = 8


def _is_pure_symbol(x: Any) -> bool:
    return isinstance(x, _Symbolic) and x.is_valid_input() and x.nnz() == x.numel()


def _as_column(name: str, expr: Any, *, allow_none: bool = False):
    if expr is None and allow_none:
        return None
    if not isinstance(expr, _Symbolic):
        raise TypeError(
            f"{name} must be a CasADi SX or MX expression built from the state and control "
            f"symbols, got {type(expr).__name__}; build it from ca.SX.sym(...) symbols"
        )
    if expr.shape[1] != 1:
        if expr.shape[0] == 1:
            return expr.T
        raise ValueError(f"{name} must be a column vector, got shape {expr.shape}")
    return expr


def _as_vector(
    name: str, value: Any, size: int, default: float, *, allow_inf: bool = False
) -> np.ndarray:
    """``value`` as a float vector of shape (size,): a scalar fills it, None gives
    ``default``; NaN is refused, and so is inf unless ``allow_inf``."""
    if value is None:
        return np.full(size, float(default))
    if np.iscomplexobj(value):
        raise TypeError(f"{name} must be real, got the complex value {value!r}")
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name} must be a number or an array of numbers of shape ({size},), "
                        f"got {value!r} ({err})") from None
    if arr.ndim == 0:
        arr = np.full(size, float(arr))
    arr = arr.reshape(-1) if arr.size == size else arr
    if arr.shape != (size,):
        raise ValueError(f"{name} must have shape ({size},), got shape {np.shape(value)}")
    bad = np.isnan(arr) if allow_inf else ~np.isfinite(arr)
    if bad.any():
        what = "NaN" if allow_inf else "NaN or inf"
        raise ValueError(
            f"{name} contains {what} at indices {np.flatnonzero(bad)[:5].tolist()} "
            f"(value {arr[bad][0]}); pass {'numbers (+-inf for no bound)' if allow_inf else 'finite numbers'}"
        )
    return arr


def _as_pair(name: str, value: Any) -> tuple[Any, Any]:
    """``value`` as ``(first, second)``; None gives ``(None, None)``."""
    if value is None:
        return None, None
    if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) != 2:
        raise TypeError(f"{name} must be a pair (first, second) or None, got {value!r}")
    return value[0], value[1]


def _symbol_kind(expr: Any) -> str:
    return "SX" if isinstance(expr, ca.SX) else "MX"


@dataclass(frozen=True, eq=False)
class LowRankSymmetric:
    """Symmetric n x n matrix of small rank k held by its eigenpairs: ``M = U diag(w) U'``.

    The state weight ``Q`` of a sparse :class:`LinearSystem` when the cost's state Hessian
    has small rank (an output cost ``w |Cy|^2`` gives ``Q = w C'C``). It is never formed:
    ``M @ X`` and ``X @ M`` cost ``O(n k)`` per column, :meth:`toarray` forms it on request.

    Attributes
    ----------
    vectors : ndarray, shape (n, k)
        Orthonormal eigenvectors ``U``.
    eigenvalues : ndarray, shape (k,)
        The nonzero eigenvalues ``w``, decreasing.
    """

    vectors: np.ndarray = field(repr=False)
    eigenvalues: np.ndarray
    __array_ufunc__ = None  # so that ``ndarray @ M`` calls M.__rmatmul__

    def __post_init__(self) -> None:
        U = np.array(self.vectors, dtype=float)
        w = np.array(self.eigenvalues, dtype=float).reshape(-1)
        if U.ndim != 2 or U.shape[1] != w.size:
            raise ValueError(
                f"vectors must have shape (n, k) with k = eigenvalues.size = {w.size}, got "
                f"shape {np.shape(self.vectors)}"
            )
        for a in (U, w):
            a.setflags(write=False)
        object.__setattr__(self, "vectors", U)
        object.__setattr__(self, "eigenvalues", w)

    @classmethod
    def from_factor(cls, F: Any) -> "LowRankSymmetric":
        """``M = F'F`` from a factor ``F`` of shape (k, n)."""
        F = np.atleast_2d(np.asarray(F, dtype=float))
        if F.shape[0] == 0:
            return cls(np.zeros((F.shape[1], 0)), np.zeros(0))
        Qf, T = np.linalg.qr(F.T)  # F' = Qf T, M = Qf (T T') Qf'
        w, W = np.linalg.eigh(T @ T.T)
        keep = w > 1e-14 * max(w.max(), 0.0) if w.size and w.max() > 0 else np.zeros(w.size, bool)
        order = np.argsort(w[keep])[::-1]
        return cls((Qf @ W[:, keep])[:, order], w[keep][order])

    @classmethod
    def from_matmat(
        cls,
        matmat: Any,
        n: int,
        *,
        max_rank: int = _Q_MAX_RANK,
        rtol: float = 1e-12,
        seed: int = 0,
    ) -> "LowRankSymmetric | None":
        """Eigenpairs of a symmetric matrix known by its products, if its rank is small.

        Randomized range finder (Halko, Martinsson, Tropp 2011): ``Y = M Omega`` for a
        Gaussian block of 16, 32, ... up to ``max_rank`` columns until ``Y`` has numerical
        rank (relative to its largest singular value, ``rtol``) below the block size; then the
        Rayleigh-Ritz step on that range and a check on four fresh random vectors.

        Parameters
        ----------
        matmat : callable
            ``X (n, k) -> M X (n, k)`` for symmetric ``M``.
        n : int
        max_rank : int
        rtol : float
        seed : int

        Returns
        -------
        LowRankSymmetric or None
            None if the rank is not below ``max_rank`` or the check fails (error above
            ``1e-8`` relative): the matrix is not numerically of small rank.
        """
        rng = np.random.default_rng(seed)
        k = min(n, 16)
        while True:
            Y = np.asarray(matmat(rng.standard_normal((n, k))), dtype=float)
            U, s, _ = np.linalg.svd(Y, full_matrices=False)
            if s[0] == 0.0:
                return cls(np.zeros((n, 0)), np.zeros(0))
            r = int(np.sum(s > rtol * s[0]))
            if r < k or k == n:
                break
            if k >= max_rank:
                return None
            k = min(n, 2 * k, max_rank)
        U = U[:, :r]
        T = U.T @ np.asarray(matmat(U), dtype=float)
        w, W = np.linalg.eigh(0.5 * (T + T.T))
        keep = np.abs(w) > rtol * np.abs(w).max()
        order = np.argsort(w[keep])[::-1]
        M = cls((U @ W[:, keep])[:, order], w[keep][order])
        X = rng.standard_normal((n, 4))
        MX = np.asarray(matmat(X), dtype=float)
        if np.linalg.norm(MX - M @ X) > 1e-8 * max(np.linalg.norm(MX), 1e-300):
            return None
        return M

    # -- array-like behaviour ---------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        n = self.vectors.shape[0]
        return (n, n)

    ndim = 2
    dtype = np.dtype(float)

    @property
    def rank(self) -> int:
        """Number k of stored eigenpairs."""
        return self.eigenvalues.size

    @property
    def T(self) -> "LowRankSymmetric":
        """The transpose (itself)."""
        return self

    def __matmul__(self, X: Any) -> np.ndarray:
        X = X.toarray() if sp.issparse(X) else np.asarray(X, dtype=float)
        w = self.eigenvalues[:, None] if X.ndim == 2 else self.eigenvalues
        return self.vectors @ (w * (self.vectors.T @ X))

    def __rmatmul__(self, X: Any) -> np.ndarray:
        X = X.toarray() if sp.issparse(X) else np.asarray(X, dtype=float)
        return ((X @ self.vectors) * self.eigenvalues) @ self.vectors.T

    def toarray(self) -> np.ndarray:
        """The dense matrix, shape (n, n)."""
        return (self.vectors * self.eigenvalues) @ self.vectors.T

    def factor(self, *, rtol: float = 1e-10) -> np.ndarray:
        """``F`` of shape (k, n) with ``M = F'F``; ``ValueError`` if M is not semidefinite.

        Eigenvalues above ``-rtol * max |w|`` count as zero.
        """
        w = self.eigenvalues
        if w.size and w.min() < -rtol * np.abs(w).max():
            raise ValueError(
                f"the matrix is not positive semidefinite: it has the eigenvalue {w.min():.3g} "
                f"(largest {w.max():.3g}); a state weight Q must be semidefinite"
            )
        keep = w > 0
        return np.sqrt(w[keep])[:, None] * self.vectors[:, keep].T


@dataclass(frozen=True, eq=False)
class ProblemFunctions:
    """Compiled CasADi functions of a problem (column-vector inputs, one point each).

    Attributes
    ----------
    f : casadi.Function
        ``(y, u) -> f(y, u)``, shape (n, 1).
    g : casadi.Function
        ``(y, u) -> g(y, u)``, scalar running cost.
    h : casadi.Function
        ``y -> z``, shape (p, 1) (``p = 0`` without output).
    f_y, f_u : casadi.Function
        ``(y, u) ->`` Jacobians, shapes (n, n) and (n, m).
    f_y_vjp : casadi.Function
        ``(y, u, p) -> f_y(y, u)' p`` by reverse mode, shape (n, 1), without forming ``f_y``.
    g_y, g_u : casadi.Function
        ``(y, u) ->`` gradients of the cost, shapes (n, 1) and (m, 1).
    h_y : casadi.Function
        ``y ->`` Jacobian of the output, shape (p, n).
    g_hess : casadi.Function or None
        ``(y, u) -> (g_yy, g_uu, g_yu)``, the blocks of the cost's Hessian. Compiled only for
        ``n < SPARSE_MIN_N`` (None above: for an output cost ``g_yy`` is dense, so building
        it symbolically costs O(n^2) time and memory; :meth:`Problem.cost_hessian` compiles
        it on request).
    g_yy_v : casadi.Function
        ``(y, u, v) -> g_yy(y, u) v``, Hessian-vector product by forward-over-reverse AD,
        shape (n, 1), without forming ``g_yy``.
    g_u_hess : casadi.Function
        ``(y, u) -> (g_uu, g_yu)``, the control rows of the Hessian, shapes (m, m), (n, m).
    """

    f: ca.Function
    g: ca.Function
    h: ca.Function
    f_y: ca.Function
    f_u: ca.Function
    f_y_vjp: ca.Function
    g_y: ca.Function
    g_u: ca.Function
    h_y: ca.Function
    g_hess: ca.Function | None
    g_yy_v: ca.Function
    g_u_hess: ca.Function


@dataclass(frozen=True, eq=False)
class LinearSystem:
    """Linearization ``dy' = A dy + B du``, ``dz = C dy`` with the cost's quadratic part.

    Around ``(y0, u0)``: ``f(y0 + dy, u0 + du) ~ f0 + A dy + B du`` and
    ``g ~ g0 + ... + dy' Q dy + du' R du + 2 dy' S du``.

    A linearization is *dense* (all NumPy arrays, the default for ``n < SPARSE_MIN_N``) or
    *sparse* (``Problem.linearize(sparse=True)``, the default from ``SPARSE_MIN_N`` on). A
    sparse one holds no n x n dense matrix: ``A`` is a ``scipy.sparse.csc_array`` from
    CasADi's sparse Jacobian, and ``Q`` is a :class:`LowRankSymmetric` if the cost's state
    Hessian has numerical rank below 64 (output costs; found from Hessian-vector products by
    a randomized range finder), else a ``scipy.sparse.csc_array`` (structurally sparse
    Hessians such as ``int w^2 dx``). ``B, C, R, S`` are dense NumPy arrays in both.

    Attributes
    ----------
    A : ndarray or scipy.sparse.csc_array, shape (n, n)
    B : ndarray, shape (n, m)
    C : ndarray, shape (p, n)
        Output Jacobian; ``p = 0`` if the problem has no output.
    Q : ndarray, LowRankSymmetric or scipy.sparse.csc_array, shape (n, n)
        Half the state block of the cost's Hessian (for ``g = y'Qy + u'Ru`` it is ``Q``).
        All three support ``Q @ X``, ``X @ Q`` and ``.shape``.
    R : ndarray, shape (m, m)
        Half the control block of the cost's Hessian.
    S : ndarray, shape (n, m)
        Half the mixed block of the cost's Hessian.
    discount : float
        The problem's discount ``lambda``.
    y0 : ndarray, shape (n,)
    u0 : ndarray, shape (m,)
    f0 : ndarray, shape (n,)
        ``f(y0, u0)``; zero at an equilibrium.
    E : ndarray, scipy.sparse.csc_array or None, shape (n, n)
        The problem's mass matrix M (``E dy' = A dy + B du``); None for the identity.
        Dense in a dense linearization, sparse in a sparse one.
    """

    A: Any
    B: np.ndarray
    C: np.ndarray
    Q: Any
    R: np.ndarray
    S: np.ndarray
    discount: float
    y0: np.ndarray
    u0: np.ndarray
    f0: np.ndarray
    E: Any = None

    @property
    def n(self) -> int:
        """State dimension."""
        return self.A.shape[0]

    @property
    def m(self) -> int:
        """Control dimension."""
        return self.B.shape[1]

    @property
    def sparse(self) -> bool:
        """True for a sparse linearization (``A`` a SciPy sparse array)."""
        return sp.issparse(self.A)

    @classmethod
    def from_problem(
        cls,
        problem: "Problem",
        y0: np.ndarray | None = None,
        u0: np.ndarray | None = None,
        *,
        sparse: bool | None = None,
    ) -> "LinearSystem":
        """Same as :meth:`Problem.linearize`."""
        return problem.linearize(y0, u0, sparse=sparse)


@dataclass(frozen=True, eq=False)
class Problem:
    """Infinite-horizon optimal control problem, defined by CasADi expressions.

    ``y' = f(y, u)``, ``y(0) = x``; minimize ``int_0^inf g(y, u) exp(-discount t) dt``
    over controls with values in the box ``control_bounds``; output ``z = h(y)``.

    Parameters
    ----------
    state : casadi.SX or casadi.MX, shape (n, 1)
        Pure symbol of the state (``ca.SX.sym('w', n)``).
    control : casadi.SX or casadi.MX, shape (m, 1)
        Pure symbol of the control.
    rhs : casadi.SX or casadi.MX, shape (n, 1)
        ``f(y, u)`` in terms of ``state`` and ``control``.
    cost : casadi.SX or casadi.MX, scalar
        Running cost ``g(y, u)``.
    output : casadi.SX or casadi.MX, shape (p, 1), optional
        ``h(y)``; depends on the state only.
    discount : float
        ``lambda >= 0``, a real number (not a string or bool).
    control_bounds : (lo, hi), optional
        Box of admissible control values, each scalar or shape (m,); default unbounded.
        ``-inf``/``inf`` leave a side open; NaN is refused. Used by the HJB control set and
        open-loop optimization; simulation does not clip.
    set_point : (y_star, u_star), optional
        Point of linearization (default zeros), shapes (n,) and (m,), finite.
    name : str
        Short name for reports.
    mesh : optional
        Spatial mesh of the state (:class:`problems.Mesh1D` or :class:`problems.Mesh2D`).
    initial_states : mapping of str to ndarray, optional
        Named initial states, each shape (n,), finite.
    parameters : tuple of problems.Parameter, optional
        Scalar parameters (symbol, default, range) that ``rhs``, ``cost`` and ``output`` may
        use (:mod:`problems.parametric`). The compiled functions, and so every method, take
        them at their defaults; :meth:`at` substitutes other values, :meth:`augmented`
        makes them constant states.
    mass : scipy.sparse matrix or ndarray, shape (n, n), optional
        Constant symmetric positive definite mass matrix M: the dynamics are then
        ``M y' = f(y, u)`` (finite elements, :mod:`problems.fem`). Default None, the identity
        (``y' = f``). Stored as a read-only ``scipy.sparse.csc_array`` (sparse input) or
        ndarray (dense input); :meth:`linearize` returns it as ``E``.

    Raises
    ------
    TypeError
        A field of the wrong type, or expressions that mix CasADi SX and MX.
    ValueError
        Wrong shapes, NaN bounds, a non-finite set point or initial state, a negative
        discount, or expressions depending on other symbols.

    Notes
    -----
    The NumPy evaluation methods (:meth:`f`, :meth:`g`, :meth:`h` and the derivatives) give
    a row of NaN for a row of ``Y`` or ``U`` with a NaN, and empty results for ``N = 0``.

    Examples
    --------
    >>> import casadi as ca, problems
    >>> mesh = problems.Mesh1D.dirichlet(0.0, 1.0, 20)
    >>> w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    >>> p = problems.Problem(state=w, control=u,
    ...                      rhs=0.1 * (mesh.second_derivative() @ w) + mesh.indicator(0.2, 0.4) * u,
    ...                      cost=mesh.integral_weights() @ w**2 + 0.1 * u**2)
    >>> p.linearize().A.shape
    (20, 20)
    """

    state: Any = field(repr=False)
    control: Any = field(repr=False)
    rhs: Any = field(repr=False)
    cost: Any = field(repr=False)
    output: Any = field(default=None, repr=False)
    discount: float = 0.0
    control_bounds: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    set_point: tuple[np.ndarray, np.ndarray] | None = field(default=None, repr=False)
    name: str = "problem"
    mesh: Any = field(default=None, repr=False)
    initial_states: Mapping[str, np.ndarray] = field(default_factory=dict, repr=False)
    parameters: tuple[Parameter, ...] = field(default=(), repr=False)
    mass: Any = field(default=None, repr=False)
    functions: ProblemFunctions = field(init=False, repr=False)

    def __post_init__(self) -> None:
        setattr_ = object.__setattr__.__get__(self)
        for name in ("state", "control"):
            sym = getattr(self, name)
            if not _is_pure_symbol(sym):
                raise TypeError(
                    f"{name} must be a pure CasADi symbol such as ca.SX.sym('{name[0]}', k), "
                    f"got {type(sym).__name__}"
                )
            setattr_(name, _as_column(name, sym))
        self._check_one_symbol_type()
        n, m = self.state.shape[0], self.control.shape[0]
        if ca.depends_on(self.state, self.control):
            k = next(j for j in range(m) if ca.depends_on(self.state, self.control[j]))
            raise ValueError(
                f"control[{k}]={self.control[k]} is also a symbol of the state; the control needs "
                f"symbols of its own, e.g. ca.{_symbol_kind(self.state)}.sym('u', {m})")
        rhs = _as_column("rhs", self.rhs)
        if rhs.shape != (n, 1):
            raise ValueError(f"rhs must have the state's shape ({n}, 1), got {rhs.shape}")
        if not isinstance(self.cost, _Symbolic):
            raise TypeError(
                f"cost must be a scalar CasADi expression, got {type(self.cost).__name__}"
            )
        if self.cost.numel() != 1:
            raise ValueError(f"cost must be scalar, got shape {self.cost.shape}")
        output = _as_column("output", self.output, allow_none=True)
        if isinstance(self.discount, (bool, np.bool_)) or not isinstance(
            self.discount, (int, float, np.integer, np.floating)
        ):
            raise TypeError(f"discount must be a real number, got {type(self.discount).__name__} "
                            f"{self.discount!r}; pass e.g. discount=0.5")
        discount = float(self.discount)
        if not (np.isfinite(discount) and discount >= 0):
            raise ValueError(f"discount={self.discount} must be finite and >= 0")
        if not isinstance(self.name, str):
            raise TypeError(f"name must be a str, got {type(self.name).__name__} {self.name!r}")
        lo, hi = _as_pair("control_bounds", self.control_bounds)
        lo = _as_vector("control_bounds[0]", lo, m, -np.inf, allow_inf=True)
        hi = _as_vector("control_bounds[1]", hi, m, np.inf, allow_inf=True)
        if np.any(lo > hi) or np.any(lo == np.inf) or np.any(hi == -np.inf):
            raise ValueError(f"control_bounds=({lo}, {hi}) is an empty box (lo > hi or an "
                             "infinite bound on the wrong side); pass lo <= hi")
        ys, us = _as_pair("set_point", self.set_point)
        ys = _as_vector("set_point[0]", ys, n, 0.0)
        us = _as_vector("set_point[1]", us, m, 0.0)
        if not isinstance(self.initial_states, Mapping):
            raise TypeError(f"initial_states must be a mapping of names to states of shape "
                            f"({n},), got {type(self.initial_states).__name__}")
        states = {}
        for key, x in self.initial_states.items():
            if str(key) in states:
                raise ValueError(f"initial_states has two keys named {str(key)!r} (e.g. 1 and '1'); "
                                 "the names are strings, pass distinct names")
            states[str(key)] = _as_vector(f"initial_states[{key!r}]", x, n, 0.0)
            states[str(key)].setflags(write=False)
        for arr in (lo, hi, ys, us):
            arr.setflags(write=False)
        setattr_("rhs", rhs)
        setattr_("output", output)
        setattr_("discount", discount)
        setattr_("control_bounds", (lo, hi))
        setattr_("set_point", (ys, us))
        setattr_("initial_states", MappingProxyType(states))
        setattr_("parameters", check_parameters(self.parameters, type(self.state), self.state,
                                                self.control))
        _check_mesh(self.mesh, n)
        setattr_("mass", check_mass(self.mass, n, mesh=self.mesh))
        setattr_("functions", self._compile())

    def _check_one_symbol_type(self) -> None:
        """TypeError if the expressions mix SX and MX (CasADi's own errors do not say so)."""
        kind = _symbol_kind(self.state)
        for name in ("control", "rhs", "cost", "output"):
            expr = getattr(self, name)
            if isinstance(expr, _Symbolic) and _symbol_kind(expr) != kind:
                raise TypeError(
                    f"{name} is a CasADi {_symbol_kind(expr)} expression but state is {kind}; "
                    f"build state, control, rhs, cost and output from symbols of one type "
                    f"(all ca.SX.sym or all ca.MX.sym)"
                )

    # -- construction -----------------------------------------------------------------
    def _expressions(self) -> tuple[Any, Any, Any]:
        """``(rhs, cost, output)`` with the parameters at their defaults."""
        if not self.parameters:
            return self.rhs, self.cost, self.output
        rhs, cost, output = substitute([self.rhs, self.cost, self.output], self.parameters,
                                       [p.default for p in self.parameters])
        return rhs, cost, output

    def _compile(self) -> ProblemFunctions:
        y, u = self.state, self.control
        rhs, g, output = self._expressions()
        z = output if output is not None else ca.SX(0, 1) if isinstance(y, ca.SX) else ca.MX(0, 1)
        if output is not None and ca.depends_on(z, u):
            raise ValueError("output must depend on the state only, but it depends on the control")

        def function(name, inputs, outputs, labels_in, labels_out):
            try:
                return ca.Function(name, inputs, outputs, labels_in, labels_out)
            except RuntimeError as exc:
                if "free variables" in str(exc) or "free" in str(exc):
                    raise ValueError(
                        f"the expression for {name} depends on symbols other than the state, "
                        f"the control and the declared parameters; substitute them, make them "
                        f"part of the state or declare them (parameters=)"
                    ) from None
                raise

        gy = ca.gradient(g, y)
        adj = type(y).sym("p", y.shape[0])
        direction = type(y).sym("v", y.shape[0])
        gu = ca.gradient(g, u)
        small = y.shape[0] < SPARSE_MIN_N
        return ProblemFunctions(
            f=function("f", [y, u], [rhs], ["y", "u"], ["f"]),
            g=function("g", [y, u], [g], ["y", "u"], ["g"]),
            h=function("h", [y], [z], ["y"], ["z"]),
            f_y=function("f_y", [y, u], [ca.jacobian(rhs, y)], ["y", "u"], ["f_y"]),
            f_u=function("f_u", [y, u], [ca.jacobian(rhs, u)], ["y", "u"], ["f_u"]),
            f_y_vjp=function(
                "f_y_vjp", [y, u, adj], [ca.jtimes(rhs, y, adj, True)], ["y", "u", "p"], ["vjp"]
            ),
            g_y=function("g_y", [y, u], [gy], ["y", "u"], ["g_y"]),
            g_u=function("g_u", [y, u], [gu], ["y", "u"], ["g_u"]),
            h_y=function("h_y", [y], [ca.jacobian(z, y)], ["y"], ["h_y"]),
            g_hess=self._hessian_function() if small else None,
            g_yy_v=function(
                "g_yy_v", [y, u, direction], [ca.jtimes(gy, y, direction)], ["y", "u", "v"],
                ["g_yy_v"],
            ),
            g_u_hess=function(
                "g_u_hess", [y, u], [ca.jacobian(gu, u), ca.jacobian(gy, u)], ["y", "u"],
                ["g_uu", "g_yu"],
            ),
        )

    def _hessian_function(self) -> ca.Function:
        y, u = self.state, self.control
        cost = self._expressions()[1]
        gy, gu = ca.gradient(cost, y), ca.gradient(cost, u)
        return ca.Function(
            "g_hess", [y, u], [ca.jacobian(gy, y), ca.jacobian(gu, u), ca.jacobian(gy, u)],
            ["y", "u"], ["g_yy", "g_uu", "g_yu"],
        )

    # -- sizes ------------------------------------------------------------------------
    @property
    def n(self) -> int:
        """State dimension."""
        return self.state.shape[0]

    @property
    def m(self) -> int:
        """Control dimension."""
        return self.control.shape[0]

    @property
    def p(self) -> int:
        """Output dimension (0 without output)."""
        return 0 if self.output is None else self.output.shape[0]

    # -- NumPy-facing evaluation ------------------------------------------------------
    def _rows(self, name: str, arr: Any, width: int) -> tuple[np.ndarray, bool]:
        a = real_array(name, arr, shape=f" of shape ({width},) or (N, {width})")
        single = a.ndim <= 1
        if a.ndim == 0 and width == 1:
            a = a.reshape(1, 1)
        elif a.ndim == 1:
            a = a.reshape(1, -1)
        if a.ndim != 2 or a.shape[1] != width:
            raise ValueError(
                f"{name} must have shape ({width},) or (N, {width}), got shape {np.shape(arr)}"
            )
        return a, single

    def _pair(self, Y: Any, U: Any) -> tuple[np.ndarray, np.ndarray, bool]:
        Y, single_y = self._rows("Y", Y, self.n)
        U, single_u = self._rows("U", U, self.m)
        if Y.shape[0] != U.shape[0]:
            if U.shape[0] == 1:
                U = np.broadcast_to(U, (Y.shape[0], self.m))
            elif Y.shape[0] == 1:
                Y = np.broadcast_to(Y, (U.shape[0], self.n))
            else:
                raise ValueError(
                    f"Y and U must have the same number of rows, got {Y.shape[0]} and {U.shape[0]}"
                )
        return Y, U, single_y and single_u

    @staticmethod
    def _nan_rows(args: list[np.ndarray]) -> np.ndarray | None:
        """Rows with a NaN in any argument (None if there are none)."""
        bad = np.zeros(args[0].shape[0], dtype=bool)
        for a in args:
            bad |= np.isnan(a).any(axis=1)
        return bad if bad.any() else None

    @staticmethod
    def _map(fn: ca.Function, args: list[np.ndarray], single: bool) -> list[np.ndarray]:
        """Evaluate ``fn`` at the rows of each argument, one vectorized call.

        A row with a NaN in any argument gives NaN in every output entry of that row (CasADi
        drops terms that do not depend on an input, so ``f_i`` would stay finite); no rows
        give empty outputs (CasADi's ``map`` refuses ``N = 0``).
        """
        N = args[0].shape[0]
        if N == 0:
            return [np.zeros((0, fn.size1_out(i))) for i in range(fn.n_out())]
        mapped = fn if N == 1 else fn.map(N)
        res = mapped(*[a.T for a in args])
        res = res if isinstance(res, tuple) else (res,)
        bad = Problem._nan_rows(args)
        out = []
        for r in res:
            r = np.asarray(r.full() if isinstance(r, ca.DM) else r, dtype=float)
            if bad is not None:
                r[:, bad] = np.nan
            out.append(r[:, 0] if single else r.T)
        return out

    def f(self, Y: Any, U: Any) -> np.ndarray:
        """Right-hand side at rows of ``Y`` (N, n) and ``U`` (N, m); returns (N, n) or (n,).

        A row with NaN in ``Y`` or ``U`` gives a row of NaN (all evaluation methods).
        """
        Y, U, single = self._pair(Y, U)
        return self._map(self.functions.f, [Y, U], single)[0]

    def g(self, Y: Any, U: Any) -> np.ndarray | float:
        """Running cost at rows of ``Y`` and ``U``; returns (N,) or a float."""
        Y, U, single = self._pair(Y, U)
        r = self._map(self.functions.g, [Y, U], False)[0][:, 0]
        return float(r[0]) if single else r

    def h(self, Y: Any) -> np.ndarray:
        """Output at rows of ``Y`` (N, n); returns (N, p) or (p,)."""
        Y, single = self._rows("Y", Y, self.n)
        return self._map(self.functions.h, [Y], single)[0]

    def _jac(self, fn: ca.Function, Y: Any, U: Any, shape: tuple[int, int]) -> np.ndarray:
        Y, U, single = self._pair(Y, U)
        if Y.shape[0] == 0:
            return np.zeros((0, *shape))
        mapped = fn if Y.shape[0] == 1 else fn.map(Y.shape[0])
        r = mapped(Y.T, U.T)
        r = r.sparse().toarray()  # (rows, N * cols), blocks side by side; 5x faster than full()
        r = r.reshape(shape[0], Y.shape[0], shape[1]).transpose(1, 0, 2)
        bad = self._nan_rows([Y, U])
        if bad is not None:
            r[bad] = np.nan
        return r[0] if single else r

    def f_y(self, Y: Any, U: Any) -> np.ndarray:
        """Jacobian ``df/dy`` by AD; returns (N, n, n) or (n, n)."""
        return self._jac(self.functions.f_y, Y, U, (self.n, self.n))

    def f_u(self, Y: Any, U: Any) -> np.ndarray:
        """Jacobian ``df/du`` by AD; returns (N, n, m) or (n, m)."""
        return self._jac(self.functions.f_u, Y, U, (self.n, self.m))

    def g_y(self, Y: Any, U: Any) -> np.ndarray:
        """Gradient ``dg/dy`` by AD; returns (N, n) or (n,)."""
        Y, U, single = self._pair(Y, U)
        return self._map(self.functions.g_y, [Y, U], single)[0]

    def g_u(self, Y: Any, U: Any) -> np.ndarray:
        """Gradient ``dg/du`` by AD; returns (N, m) or (m,)."""
        Y, U, single = self._pair(Y, U)
        return self._map(self.functions.g_u, [Y, U], single)[0]

    def cost_hessian(
        self, y0: Any = None, u0: Any = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Blocks ``(g_yy, g_uu, g_yu)`` of the cost's Hessian at ``(y0, u0)`` (default: set point).

        Returns
        -------
        g_yy : ndarray, shape (n, n)
        g_uu : ndarray, shape (m, m)
        g_yu : ndarray, shape (n, m)
        """
        y0, u0 = self._point(y0, u0)
        g_hess = self.functions.g_hess
        if g_hess is None:  # n >= SPARSE_MIN_N: not compiled at construction
            g_hess = self._hessian_function()
        return tuple(np.asarray(b.full(), dtype=float) for b in g_hess(y0, u0))

    def _point(self, y0: Any, u0: Any) -> tuple[np.ndarray, np.ndarray]:
        ys, us = self.set_point
        y0 = ys if y0 is None else _as_vector("y0", y0, self.n, 0.0)
        u0 = us if u0 is None else _as_vector("u0", u0, self.m, 0.0)
        return y0, u0

    def _sparse_state_weight(self, y0: np.ndarray, u0: np.ndarray) -> Any:
        """Half the state Hessian without forming it densely: low rank, else sparse."""
        n, hvp = self.n, self.functions.g_yy_v

        def half_hessian_times(X: np.ndarray) -> np.ndarray:
            X = np.asarray(X, dtype=float)
            return 0.5 * np.asarray(hvp.map(X.shape[1])(y0, u0, X).full(), dtype=float)

        low = LowRankSymmetric.from_matmat(half_hessian_times, n, max_rank=_Q_MAX_RANK)
        if low is not None:
            return low
        # not of small rank: probe a few columns before building the sparse Hessian
        cols = np.random.default_rng(0).choice(n, size=min(n, _Q_PROBES), replace=False)
        E = np.zeros((n, cols.size))
        E[cols, np.arange(cols.size)] = 1.0
        nnz = np.count_nonzero(half_hessian_times(E), axis=0)
        if nnz.max() > _Q_MAX_COLUMN_NNZ:
            raise ValueError(
                f"the cost's state Hessian of problem {self.name!r} is neither of small rank "
                f"(numerical rank >= {_Q_MAX_RANK}) nor sparse (a column has {nnz.max()} "
                f"nonzeros); a sparse linearization cannot hold Q: pass sparse=False for the "
                f"dense form (O(n^2) memory)"
            )
        g_yy = ca.Function("g_yy", [self.state, self.control],
                           [ca.hessian(self._expressions()[1], self.state)[0]])
        return sp.csc_array(0.5 * g_yy(y0, u0).sparse())

    def linearize(
        self, y0: Any = None, u0: Any = None, *, sparse: bool | None = None
    ) -> LinearSystem:
        """Linearization at ``(y0, u0)`` (default: the set point), by automatic differentiation.

        Parameters
        ----------
        y0 : array_like, shape (n,), optional
        u0 : array_like, shape (m,), optional
        sparse : bool, optional
            ``False``: dense NumPy ``A`` and ``Q``. ``True``: ``A`` a
            ``scipy.sparse.csc_array`` and ``Q`` a :class:`LowRankSymmetric` or sparse array,
            no n x n dense matrix formed (see :class:`LinearSystem`). Default: sparse iff
            ``n >= SPARSE_MIN_N``.

        Returns
        -------
        LinearSystem
            ``A = f_y``, ``B = f_u``, ``C = h_y`` and ``Q, R, S`` as half the cost's Hessian;
            ``E`` the mass matrix (None for the identity).

        Raises
        ------
        ValueError
            ``sparse=True`` and the cost's state Hessian is neither of small rank nor sparse
            (then only the dense form exists).
        """
        if sparse is not None and not isinstance(sparse, (bool, np.bool_)):
            raise TypeError(f"sparse must be True, False or None, got {sparse!r}")
        sparse = self.n >= SPARSE_MIN_N if sparse is None else bool(sparse)
        y0, u0 = self._point(y0, u0)
        fn = self.functions
        B = np.asarray(fn.f_u(y0, u0).full(), dtype=float)
        C = np.asarray(fn.h_y(y0).full(), dtype=float).reshape(self.p, self.n)
        f0 = np.asarray(fn.f(y0, u0).full(), dtype=float)[:, 0]
        if sparse:
            A = sp.csc_array(fn.f_y(y0, u0).sparse())
            guu, gyu = (np.asarray(b.full(), dtype=float) for b in fn.g_u_hess(y0, u0))
            Q = self._sparse_state_weight(y0, u0)
        else:
            A = np.asarray(fn.f_y(y0, u0).full(), dtype=float)
            gyy, guu, gyu = self.cost_hessian(y0, u0)
            Q = 0.5 * gyy
        E = None
        if self.mass is not None:
            E = sp.csc_array(self.mass) if sparse else (
                self.mass.toarray() if sp.issparse(self.mass) else np.array(self.mass))
        return LinearSystem(
            A=A, B=B, C=C, Q=Q, R=0.5 * guu, S=0.5 * gyu,
            discount=self.discount, y0=y0.copy(), u0=u0.copy(), f0=f0, E=E,
        )

    # -- control structure (for the exact HJB minimizer) ----------------------------------
    def control_affine_cost(self) -> np.ndarray:
        """R of a control-affine problem with quadratic control cost, checked symbolically.

        The exact minimizer of the HJB Hamiltonian (``hjb.affine``) needs
        ``f(y, u) = f0(y) + B(y) u`` and ``g(y, u) = g0(y) + s(y)'u + u'Ru`` with a constant
        symmetric positive definite R: ``f_u`` must not depend on u and ``g_uu`` on neither
        y nor u (CasADi ``depends_on`` on the expressions). Works on reduced problems too.

        Returns
        -------
        ndarray, shape (m, m)
            ``R = g_uu / 2`` (read-only).

        Raises
        ------
        ValueError
            If f is not affine in u, g is not quadratic in u with a constant Hessian, or R
            is not positive definite.
        """
        y, u = self.state, self.control
        rhs, cost, _ = self._expressions()
        fu = ca.jacobian(rhs, u)
        if ca.depends_on(fu, u):
            raise ValueError(
                f"problem {self.name!r} is not control-affine: df/du depends on u; the exact "
                "minimizer needs f(y, u) = f0(y) + B(y) u (use minimizer='set')"
            )
        guu = ca.hessian(cost, u)[0]
        if ca.depends_on(guu, ca.vertcat(y, u)):
            raise ValueError(
                f"the running cost of problem {self.name!r} is not quadratic in u with a "
                "constant Hessian (d2g/du2 depends on y or u); the exact minimizer needs "
                "g(y, u) = g0(y) + s(y)'u + u'Ru (use minimizer='set')"
            )
        fn = ca.Function("g_uu", [y, u], [guu])
        R = 0.5 * np.asarray(fn(np.zeros(self.n), np.zeros(self.m)).full(), dtype=float)
        R = 0.5 * (R + R.T)
        if np.linalg.eigvalsh(R).min() <= 0:
            raise ValueError(
                f"the control cost R = g_uu / 2 = {R.tolist()} of problem {self.name!r} is not "
                "positive definite; the exact minimizer needs u'Ru with R > 0 (use minimizer='set')"
            )
        R.setflags(write=False)
        return R

    # -- parameters -----------------------------------------------------------------------
    def at(self, **values: float) -> "Problem":
        """The non-parametric problem with the parameters at ``values`` (others: defaults).

        Parameters
        ----------
        **values : float
            ``name=value`` for parameters in :attr:`parameters`, each inside its bounds.

        Returns
        -------
        Problem
            No parameters; its expressions are this problem's with the values substituted
            (name ``'<name>[nu=0.25]'``). Without parameters: the problem itself.

        Raises
        ------
        ValueError
            An unknown name, or a value outside the parameter's bounds.
        """
        from .parametric import at

        return at(self, values)

    def augmented(self) -> "Problem":
        """The problem in the state ``(y, p)`` (n + q states) with ``p' = 0``.

        Its trajectories from ``(x, p0)`` are this problem's at ``p0``; set point and
        initial states get the defaults appended; no mesh, no parameters. Without
        parameters: the problem itself.
        """
        from .parametric import augmented

        return augmented(self)

    @property
    def parameter_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``(lo, hi)`` of the parameters, shapes (q,)."""
        lo = np.array([p.bounds[0] for p in self.parameters], dtype=float)
        hi = np.array([p.bounds[1] for p in self.parameters], dtype=float)
        return lo, hi

    # -- pickling -------------------------------------------------------------------------
    def __reduce__(self) -> tuple:
        """Pickle by the serialization of :func:`problems.save` (SX does not pickle itself)."""
        from .io import reduce_problem

        return reduce_problem(self)


def _check_mesh(mesh: Any, n: int) -> None:
    """The mesh is None or a mesh (``problems.Mesh1D``/``Mesh2D``, or another class with the
    attribute ``n``) whose unknowns are the n states."""
    if mesh is None:
        return
    count = getattr(mesh, "n", None)
    if isinstance(mesh, (str, bytes, np.ndarray, Number)) or isinstance(count, bool) \
            or not isinstance(count, (int, np.integer)):
        raise TypeError(f"mesh must be a mesh of the state's unknowns (a problems.Mesh1D or "
                        f"Mesh2D: an object with an int attribute n) or None, got "
                        f"{type(mesh).__name__} {mesh!r:.60}")
    if mesh.n != n:
        raise ValueError(f"mesh has {mesh.n} unknowns but the state has n={n}; pass the mesh the "
                         "expressions were built on (or mesh=None)")


#: How :func:`check_mass` proves a mass matrix positive definite (``method=``). Each is a
#: proof (in exact arithmetic, with the stated rounding margin); none is an estimate.
MASS_CHECKS = {
    "auto": "'cholesky' for dense M; for sparse M 'gershgorin' if it proves it, else "
            "'elements' if n >= MASS_FACTOR_MAX_N and the mesh describes M, else 'cholesky'",
    "cholesky": "a Cholesky factorization (dense) or a symmetric-mode sparse LU with all pivots "
                "> 0 (sparse): proves M itself positive definite, but in 3-D its fill and "
                "memory grow faster than n (benchmarks/README.md, bench_fem.py)",
    "gershgorin": "O(nnz): positive diagonal D and the Jacobi-scaled D^-1/2 M D^-1/2 strictly "
                  "diagonally dominant (Gershgorin); proves diagonal and lumped masses, fails "
                  "for consistent P1/P2 masses (their scaled rows sum to >= 1)",
    "elements": "O(nnz): M equals (to a bounded difference) the assembly of positive weights "
                "times one positive definite reference matrix over the mesh's elements "
                "(``mesh.mass_elements()``, e.g. problems.fem.FESpace), every unknown in an "
                "element; proves lambda_min(M) >= min weight x lambda_min(reference) - the "
                "difference - rounding",
}

#: ``check_mass(method='auto')`` factorizes a sparse M below this n (and above it too if no
#: cheaper proof applies); from here on it uses the mesh's element decomposition if there is one.
MASS_FACTOR_MAX_N = 20_000


@dataclass(frozen=True, eq=False)
class ElementMass:
    """A mass matrix as a sum of element matrices: ``M = sum_e weights[e] P_e' reference P_e``.

    The form in which a finite-element assembly knows its mass matrix (affine elements: the
    element mass is ``|det J_e|`` times the reference element's); :func:`check_mass` uses it
    to prove M positive definite without factorizing it.

    Parameters
    ----------
    dofs : ndarray of int, shape (E, k)
        The unknowns (0..n-1) of each element's k local basis functions, ``-1`` for a local
        function whose unknown is removed (a Dirichlet node).
    weights : ndarray, shape (E,)
        The element scalings (``|det J_e|``); finite.
    reference : ndarray, shape (k, k)
        The reference element's mass matrix (symmetric).
    n : int
        Number of unknowns.
    """

    dofs: np.ndarray
    weights: np.ndarray
    reference: np.ndarray
    n: int

    def __post_init__(self) -> None:
        dofs = np.asarray(self.dofs)
        ref = np.asarray(self.reference, dtype=float)
        w = np.asarray(self.weights, dtype=float)
        if dofs.ndim != 2 or not np.issubdtype(dofs.dtype, np.integer) or ref.shape != (dofs.shape[1],) * 2 \
                or w.shape != (dofs.shape[0],):
            raise ValueError(f"ElementMass needs integer dofs (E, k), weights (E,) and a reference (k, k); "
                             f"got shapes {dofs.shape} ({dofs.dtype}), {w.shape}, {ref.shape}")
        if dofs.size and (dofs.min() < -1 or dofs.max() >= self.n):
            raise ValueError(f"ElementMass dofs must lie in -1..n-1 = {self.n - 1}, got "
                             f"{dofs.min()}..{dofs.max()}")
        for name, arr in (("dofs", dofs.astype(np.int64)), ("weights", w), ("reference", ref)):
            arr = np.array(arr)
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    def assemble(self, *, absolute: bool = False) -> sp.csr_array:
        """``sum_e w_e P_e' reference P_e`` (``|w_e| P_e' |reference| P_e`` if ``absolute``),
        shape (n, n)."""
        k = self.reference.shape[0]
        ref, w = (np.abs(self.reference), np.abs(self.weights)) if absolute else (self.reference, self.weights)
        rows = np.repeat(self.dofs, k, axis=1).reshape(-1)
        cols = np.tile(self.dofs, (1, k)).reshape(-1)
        vals = (w[:, None] * ref.reshape(1, -1)).reshape(-1)
        keep = (rows >= 0) & (cols >= 0)
        return sp.csr_array(sp.coo_array((vals[keep], (rows[keep], cols[keep])),
                                         shape=(self.n, self.n)))


def check_mass(mass: Any, n: int, *, mesh: Any = None, method: str = "auto") -> Any:
    """The mass matrix ``mass`` checked: None, or a finite symmetric positive definite
    matrix of shape (n, n), returned read-only (a ``csc_array`` if sparse, else an ndarray).

    Shape, finiteness, symmetry (to ``1e-12 max |M|``) and, for sparse M, a positive diagonal
    are always checked; positive definiteness is then proved by one of :data:`MASS_CHECKS`.
    ``'auto'`` keeps the factorization where it is cheap (dense M, sparse n below
    :data:`MASS_FACTOR_MAX_N`) and, for large sparse M, first tries the two O(nnz) proofs:
    Gershgorin on the Jacobi-scaled M, then the mesh's element decomposition
    (``mesh.mass_elements()`` returning an :class:`ElementMass`, as
    :class:`problems.fem.FESpace` does). That proof is exact arithmetic plus explicit bounds:
    ``lambda_min(M) >= min_e w_e lambda_min(reference) - |M - sum_e ...|_inf - rounding``,
    where the difference is measured, so it holds for the M passed, not for the mesh's idea
    of it. What each proof shows is ``x'Mx > 0`` for every ``x != 0`` (M's symmetric part,
    the inner product the reductions use); the O(nnz) proofs are rigorous for the stored
    floating-point numbers up to the rounding of LAPACK's eigenvalue of the small reference
    matrix, covered by a margin ``4 k eps |R|``. Not proved: any bound on M's condition
    number (the element proof gives only a lower eigenvalue bound). Where no cheap proof
    applies, M is factorized whatever its size.

    Parameters
    ----------
    mass : scipy.sparse matrix, ndarray or None
    n : int
    mesh : object, optional
        The problem's mesh; its ``mass_elements()`` (if it has one) is used by ``'elements'``.
    method : {'auto', 'cholesky', 'gershgorin', 'elements'}
        See :data:`MASS_CHECKS`; anything but ``'auto'`` raises if its proof does not apply.

    Raises
    ------
    TypeError
        Not a matrix (a SciPy sparse matrix or an array of real numbers).
    ValueError
        The wrong shape, non-finite entries, not symmetric, or not positive definite (or the
        requested proof does not apply).
    """
    from .container import check_choice

    check_choice("method", method, MASS_CHECKS)
    if mass is None:
        return None
    if sp.issparse(mass):
        M = sp.csc_array(mass, dtype=float, copy=True)
        M.sum_duplicates()
        values = M.data
    else:
        if isinstance(mass, (str, bytes, bool)) or np.iscomplexobj(mass):
            raise TypeError(f"mass must be a real (n, n) matrix (scipy.sparse or ndarray) or None, "
                            f"got {type(mass).__name__} {mass!r:.60}")
        try:
            M = np.array(mass, dtype=float)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"mass must be a real (n, n) matrix (scipy.sparse or ndarray) or None, "
                            f"got {type(mass).__name__} ({exc})") from None
        values = M
    if M.ndim != 2 or M.shape != (n, n):
        raise ValueError(f"mass must have the shape (n, n) = ({n}, {n}) of the state, got shape "
                         f"{M.shape}; pass the mass matrix of the state's unknowns")
    if not np.all(np.isfinite(values)):
        raise ValueError("mass has non-finite entries (NaN or inf); pass a finite mass matrix")
    asym = abs(M - M.T).max() if n else 0.0
    scale = abs(M).max() if n else 0.0
    if not asym <= 1e-12 * scale:
        raise ValueError(f"mass is not symmetric (max |M - M'| = {float(asym):.3g}, max |M| = "
                         f"{float(scale):.3g}); a mass matrix is symmetric positive definite")
    if not sp.issparse(M):
        if method not in ("auto", "cholesky"):
            raise ValueError(f"method={method!r} checks sparse mass matrices; a dense mass is "
                             "checked by method='cholesky' (or 'auto')")
        try:
            np.linalg.cholesky(M)
        except np.linalg.LinAlgError:
            raise ValueError("mass is not positive definite (Cholesky failed); a mass matrix is "
                             "symmetric positive definite") from None
        M.setflags(write=False)
        return M
    d = M.diagonal()
    if n and not d.min() > 0:
        i = int(np.argmin(d))
        raise ValueError(f"mass is not positive definite: its diagonal entry M[{i}, {i}] = {d[i]:.3g} "
                         "is <= 0; a mass matrix is symmetric positive definite")
    proved = False
    if method in ("auto", "gershgorin"):
        proved = _gershgorin_proves(M, d)
        if method == "gershgorin" and not proved:
            raise ValueError("mass: method='gershgorin' does not apply (the Jacobi-scaled mass is not "
                             "strictly diagonally dominant, as for consistent finite-element masses); "
                             "pass method='elements' with a mesh, or 'cholesky'")
    if not proved and (method == "elements" or (method == "auto" and n >= MASS_FACTOR_MAX_N)):
        elements = getattr(mesh, "mass_elements", None)
        why = "the mesh has no mass_elements()" if elements is None else _elements_disprove(M, elements())
        proved = why is None
        if method == "elements" and not proved:
            raise ValueError(f"mass: method='elements' does not apply ({why}); pass method='cholesky' "
                             "(a factorization) or the mesh the mass was assembled on")
    if not proved:
        try:
            lu = _spd_factor(M)
        except (RuntimeError, ValueError) as exc:
            raise ValueError(f"mass is not positive definite (its factorization failed: {exc}); "
                             "a mass matrix is symmetric positive definite") from None
        if lu is None:
            raise ValueError("mass is not positive definite (a pivot of its symmetric "
                             "factorization is <= 0); a mass matrix is symmetric positive definite")
    M.data.setflags(write=False)
    return M


_EPS = np.finfo(float).eps


def _gershgorin_proves(M: sp.csc_array, d: np.ndarray) -> bool:
    """True if ``D^-1/2 M D^-1/2`` (unit diagonal) has all off-diagonal row sums of
    magnitudes below ``1`` by more than their rounding: then every eigenvalue is > 0."""
    s = 1.0 / np.sqrt(d)
    A = abs(M)
    # row and column sums of |scaled M| minus the unit diagonal: their mean bounds the rows
    # of the symmetric part, so the larger of the two does too
    off = np.maximum(s * (A @ s), s * (A.T @ s)) - 1.0
    width = np.diff(M.indptr).max(initial=1)
    return bool(np.max(off, initial=-1.0) < 1.0 - 4 * width * _EPS)


def _elements_disprove(M: sp.csc_array, em: Any) -> str | None:
    """None if ``em`` (an :class:`ElementMass`) proves M positive definite, else why not.

    ``x'Sx = sum_e w_e x_e' R x_e >= min w lambda_min(R) |x|^2`` for the exact element sum
    ``S`` when every unknown is in an element (a principal submatrix of R, for removed
    nodes, has lambda_min >= lambda_min(R)); then ``x'Mx >= (that - |M - S|_2) |x|^2``, and
    ``|M - S|_2 <= max(|M - S|_1, |M - S|_inf)``, with the rounding of the computed S bounded
    by ``(c + 2) eps`` times its absolute assembly, c the most elements sharing an unknown.
    """
    if not isinstance(em, ElementMass) or em.n != M.shape[0]:
        return f"mass_elements() returned {type(em).__name__}, not an ElementMass of n={M.shape[0]}"
    R = em.reference
    if np.abs(R - R.T).max(initial=0.0) > 1e-14 * np.abs(R).max(initial=0.0):
        return "its reference matrix is not symmetric"
    k = R.shape[0]
    lam = float(np.linalg.eigvalsh(R)[0]) - 4 * k * _EPS * float(np.abs(R).sum(axis=1).max(initial=0.0))
    if not lam > 0:
        return f"its reference matrix is not positive definite (lambda_min {lam:.3g})"
    w = em.weights
    if w.size == 0 or not (np.all(np.isfinite(w)) and w.min() > 0):
        return "an element weight is not positive (a degenerate element)"
    counts = np.bincount(em.dofs[em.dofs >= 0], minlength=em.n)
    if counts.min(initial=1) < 1:
        return f"unknown {int(np.argmin(counts))} is in no element"
    S = em.assemble()
    D = np.abs(M - S)
    diff = float(max(D.sum(axis=0).max(initial=0.0), D.sum(axis=1).max(initial=0.0)))
    rounding = (counts.max() + 2) * _EPS * float(em.assemble(absolute=True).sum(axis=1).max(initial=0.0))
    bound = float(w.min()) * lam - diff - rounding
    if not bound > 0:
        return (f"the mass differs from the element sum by {diff:.3g} (1- or inf-norm), more than its "
                f"lower bound {float(w.min()) * lam:.3g}")
    return None


def _spd_factor(M: Any) -> Any:
    """Symmetric-mode SuperLU of a sparse symmetric M (None if a pivot is <= 0)."""
    import scipy.sparse.linalg as spla

    lu = spla.splu(sp.csc_matrix(M), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                   options={"SymmetricMode": True})
    if not np.array_equal(lu.perm_r, lu.perm_c) or not np.all(lu.U.diagonal() > 0):
        return None
    return lu


def mass_diagonal(problem: "Problem") -> np.ndarray | None:
    """The diagonal of the problem's mass matrix if it is diagonal (ones without mass),
    else None."""
    M = problem.mass
    if M is None:
        return np.ones(problem.n)
    d = np.asarray(M.diagonal(), dtype=float)
    if sp.issparse(M):
        C = sp.coo_array(M)
        off = np.any((C.row != C.col) & (C.data != 0))
    else:
        off = np.count_nonzero(M - np.diag(d)) > 0
    return None if off else d


def mass_solver(problem: "Problem") -> Any:
    """``b -> M^{-1} b`` (vectors or (n, k) blocks) for the problem's mass matrix, factorized
    once per problem (identity without mass)."""
    if problem.mass is None:
        return lambda b: np.array(b, dtype=float)
    cached = problem.__dict__.get("_mass_solve")
    if cached is not None:
        return cached
    M = problem.mass
    if sp.issparse(M):
        lu = _spd_factor(M)
        solve = lu.solve
    else:
        import scipy.linalg

        factor = scipy.linalg.cho_factor(M)
        solve = lambda b: scipy.linalg.cho_solve(factor, b)  # noqa: E731
    object.__setattr__(problem, "_mass_solve", solve)
    return solve
