"""How an HJB equation is solved: one frozen, validated settings object per solver.

The problem's data (f, g, the box or grid, the control set, the discount, the equilibrium)
are the solver's arguments; everything about *how* it is solved is one settings object:

>>> import hjb
>>> hjb.GridSettings(tol=1e-8).tol
1e-08
>>> hjb.GridSettings.paper().scheme            # the paper's Euler step, linear interpolation
'euler'
>>> hjb.GridSettings(method="polcy")
Traceback (most recent call last):
...
ValueError: method must be one of ['policy', 'value'], got 'polcy'

Change one by ``settings.replace(tol=1e-8)``. A result carries the settings it ran with
(``solution.settings``), so a solve is reproducible from its result. :meth:`to_dict` is the
canonical JSON form (the cache key of a study); ``progress`` and ``initial_policy`` are not
part of it: they do not change the fixed point the solver converges to.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Callable, ClassVar

import numpy as np

from problems.container import check_choice, flag, real_number, whole_number

__all__ = ["GridSettings", "PolynomialSettings", "METHODS", "EVALUATIONS", "STORAGES", "STARTS",
           "MAX_COURANT"]

#: Policy iteration or value iteration (grid solver).
METHODS = ("policy", "value")
#: Policy evaluation of the grid solver: sparse LU, matrix-free Krylov, or chosen by size.
EVALUATIONS = ("auto", "direct", "krylov")
#: Feet and costs of all node-control pairs kept in memory, or recomputed in every sweep.
STORAGES = ("auto", "stored", "recompute")
#: Where policy iteration starts: chosen by the grid, the LQR policy of the linearization, or
#: the solution of the same problem on a coarser grid (nested iteration).
STARTS = ("auto", "lqr", "coarse")
#: Largest Courant number ``dt max_j |f_j| / dx_j`` accepted (feet cross at most this many
#: cells per step).
MAX_COURANT = 10.0
# Not part of the canonical form (they do not change the answer).
_NOT_KEY = {"key": False}


class _Settings:
    """Shared behaviour: replace, canonical dict, construction from a dict."""

    _CHOICES: ClassVar[dict[str, tuple[str, ...]]] = {}

    def replace(self, **changes: Any):
        """A copy with ``changes`` (validated like the constructor)."""
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """The canonical JSON form: every field that can change the answer."""
        out = {}
        for f in dataclasses.fields(self):
            if not f.metadata.get("key", True):
                continue
            v = getattr(self, f.name)
            out[f.name] = [list(r) for r in v] if isinstance(v, tuple) else v
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]):
        """Inverse of :meth:`to_dict` (missing entries take their defaults).

        Raises
        ------
        ValueError
            An entry that is not a field of these settings (named, with the valid names).
        """
        if not isinstance(data, dict):
            raise TypeError(f"{cls.__name__}.from_dict needs a dict, got {type(data).__name__}")
        valid = [f.name for f in dataclasses.fields(cls) if f.metadata.get("key", True)]
        bad = sorted(set(data) - set(valid))
        if bad:
            raise ValueError(f"{bad} are not {cls.__name__} fields; valid: {valid}")
        return cls(**data)


@dataclass(frozen=True)
class GridSettings(_Settings):
    """How :func:`hjb.solve` solves the semi-Lagrangian scheme on a grid.

    Attributes
    ----------
    method : {"policy", "value"}, default "policy"
        Policy iteration (Alla, Falcone, Kalise 2015): evaluate the policy by a linear
        solve, improve by the argmin over the controls, until the Bellman residual meets
        ``tol``. Value iteration: repeated sweeps ``V <- T(V)`` from V = 0.
    interpolation : {"cubic", "linear"}, default "cubic"
        Tensor cubic Lagrange (O(dx**4), needs 4 nodes per axis) or the paper's multilinear
        interpolation (O(dx**2), monotone; first-order numerical diffusion near the
        equilibrium).
    scheme : {"heun", "euler"}, default "heun"
        One-step foot and running-cost quadrature: Heun with the trapezoidal rule
        (O(dt**2)) or the paper's explicit Euler with the rectangle rule (O(dt)).
    dt : float, optional
        Time step. Default: ``courant * min_j dx_j / max|f_j|`` with the maximum over all
        nodes and controls (:func:`hjb.solver.default_dt`). A given dt is refused by the
        solve if its Courant number exceeds :data:`MAX_COURANT` or if more than half of the
        feet leave the box.
    courant : float, default 0.5
        Courant number of the default time step (ignored if ``dt`` is given), at most
        :data:`MAX_COURANT`. 0.5 was measured 3-4x more accurate than 1 where the O(dt**2)
        error dominates, at the same cost (``benchmarks/bench_hjb.py --study``).
    tol : float, default 1e-6
        Stop when the relative Bellman residual per unit time
        ``max|T(V) - V| / (dt max|V|)`` is at most ``tol``. With discount lambda > 0 it
        bounds the relative error of the discrete fixed point by about ``tol / lambda``.
    max_iterations : int, optional
        Bound of every phase: policy-iteration steps, and sweeps of each value iteration.
        Default 100 policy-iteration steps and 100000 sweeps per value iteration.
    time_limit : float, optional
        Seconds for the whole solve; when it passes, the solve returns the last iterate,
        flagged ``converged=False`` (values NaN if no iteration finished).
    evaluation : {"auto", "direct", "krylov"}, default "auto"
        Policy evaluation: sparse LU (``"direct"``), or matrix-free Krylov from the previous
        values (``"krylov"``), solved to 1 % of the current residual. ``"auto"``: LU while
        the matrix has at most ``hjb.solver.DIRECT_MAX_NONZEROS`` entries (on 1-D and 2-D
        grids ``DIRECT_MAX_NONZEROS_LOW_DIMENSION``, where the LU has little fill), else
        Krylov.
    storage : {"auto", "stored", "recompute"}, default "auto"
        Feet and costs of all node-control pairs kept (``N K (l + 1) 8`` bytes) or
        recomputed block by block in every sweep (bitwise the same values); ``"auto"``:
        stored if that fits in ``memory_limit``.
    memory_limit : float, default 6e9
        Bytes; grids whose :func:`hjb.memory_estimate` exceeds it are refused before
        allocating.
    progress : bool, default True
        Print iteration, residual and elapsed time to stderr during solves longer than 2 s
        (never silences the ``ConvergenceWarning``).
    initial_policy : callable, optional
        ``initial_policy(X) -> U`` of shape (n, m), snapped to the nearest control; replaces
        the LQR policy of the linearization at the equilibrium. For ``discount = 0`` it must
        stabilize the equilibrium. A starting point only: not saved, not in :meth:`to_dict`.
    control_window : int, optional
        Policy iteration with a sorted 1-D control set: an improvement searches the
        controls within this many indices ``w`` of the current one and every
        ``(2 w + 1)``-th other one, the controls near the best of those on a side where
        they show another valley of Q, then, at nodes where the minimum is not inside
        those ranges, the controls near it, and all of them only where that minimum is
        on an edge too (:meth:`Interpolator.min_over_controls`); convergence is always
        confirmed by an improvement over every control, so the solve meets the same
        residual ``tol``. Default ``K // 64`` for K >= 128 controls (measured: 301
        controls, Table 1 at l = 4: the whole solve 1.2-1.6x faster than with every
        control, values within 0.08 ``tol * dt * max|V|`` of that one's), else 0: every
        control in every step (at 41 controls the local steps needed more iterations than
        they saved). Other control sets (m > 1, unsorted) always search every control.
        The residual history records a local step's residual over the controls it
        searched (a lower bound). It changes the path, not the fixed point: not in
        :meth:`to_dict`.
    start : {"auto", "lqr", "coarse"}, default "auto"
        Where policy iteration starts when no ``initial_policy`` is given. ``"lqr"``: the
        LQR policy of the linearization at the equilibrium (for discount 0 without one,
        value-iteration sweeps; for discount > 0 the greedy policy). ``"coarse"``: nested
        iteration: the same problem on a grid with every k-th node per axis (k <= 8, the
        equilibrium kept as a node; recursively down to about 10 nodes per axis) solved by
        multilinear policy iteration, its values interpolated to this grid give the first
        policy, multilinear policy iteration on this grid's feet refines it, and the chosen
        interpolation finishes. ``"auto"``: ``"coarse"`` on 1-D and 2-D grids with at least
        ``hjb.solver.COARSE_MIN_AXIS`` nodes on an axis, else ``"lqr"``. On fine grids the
        number of policy-iteration steps from the LQR policy grows with the nodes per axis
        (a 1-D linear-quadratic problem with 21 controls: 17 877 value-iteration sweeps at
        1001 nodes, not converged in 30 s at 10 001), while the nested start needs two steps
        per level (10^6 nodes in seconds); at 13^4 it saved nothing. A path, not the fixed
        point: not in :meth:`to_dict`.
    workers : int, optional
        Threads that call f and g on separate blocks of node-control pairs while the feet
        and costs are computed (1.86x on two threads at 13^4 nodes and 441 controls).
        Default: ``numba.get_num_threads()``, the threads of the interpolation kernels
        (``NUMBA_NUM_THREADS``, all cores unless set). f and g must then be safe to call
        from several threads at once: vectorized NumPy functions are, and so are the
        models of ``problems`` and ``reduction``; pass ``workers=1`` for one that is not
        (e.g. one that fills a cache of its own). Each block is computed by one call, so
        the values do not depend on it: not in :meth:`to_dict`.
    """

    method: str = "policy"
    interpolation: str = "cubic"
    scheme: str = "heun"
    dt: float | None = None
    courant: float = 0.5
    tol: float = 1e-6
    max_iterations: int | None = None
    time_limit: float | None = None
    evaluation: str = "auto"
    storage: str = "auto"
    memory_limit: float = 6e9
    progress: bool = field(default=True, compare=False, metadata=_NOT_KEY)
    initial_policy: Callable[[np.ndarray], np.ndarray] | None = field(
        default=None, repr=False, compare=False, metadata=_NOT_KEY)
    control_window: int | None = field(default=None, compare=False, metadata=_NOT_KEY)
    start: str = field(default="auto", compare=False, metadata=_NOT_KEY)
    workers: int | None = field(default=None, compare=False, metadata=_NOT_KEY)

    def __post_init__(self) -> None:
        from .interpolation import INTERPOLATIONS
        from .stepping import SCHEMES

        set_ = object.__setattr__.__get__(self)
        check_choice("method", self.method, METHODS)
        check_choice("interpolation", self.interpolation, INTERPOLATIONS)
        check_choice("scheme", self.scheme, SCHEMES)
        check_choice("evaluation", self.evaluation, EVALUATIONS)
        check_choice("storage", self.storage, STORAGES)
        check_choice("start", self.start, STARTS)
        courant = real_number("courant", self.courant)
        if courant > MAX_COURANT:
            raise ValueError(f"courant={courant!r} exceeds MAX_COURANT={MAX_COURANT:g} (feet would "
                             "cross more cells per step than the scheme is accurate for); pass "
                             f"courant <= {MAX_COURANT:g} (default 0.5)")
        set_("courant", courant)
        set_("dt", real_number("dt", self.dt, optional=True))
        set_("tol", real_number("tol", self.tol))
        set_("time_limit", real_number("time_limit", self.time_limit, optional=True))
        set_("memory_limit", real_number("memory_limit", self.memory_limit))
        set_("max_iterations", whole_number("max_iterations", self.max_iterations, optional=True))
        set_("progress", flag("progress", self.progress))
        set_("control_window", whole_number("control_window", self.control_window, least=0,
                                            optional=True, none="K // 64 from 128 controls"))
        set_("workers", whole_number("workers", self.workers, least=1, optional=True,
                                     none="numba.get_num_threads()"))
        if self.initial_policy is not None and not callable(self.initial_policy):
            raise TypeError(f"initial_policy must be a callable X -> U, got "
                            f"{type(self.initial_policy).__name__}")
        if self.start != "auto" and (self.method != "policy" or self.initial_policy is not None):
            why = ("method='value' has no policy-iteration start" if self.method != "policy"
                   else "an initial_policy is the start")
            raise ValueError(f"start={self.start!r} picks where policy iteration starts, but {why}; "
                             "drop start (or pass start='auto')")

    @classmethod
    def paper(cls, **changes: Any) -> "GridSettings":
        """The paper's scheme: explicit Euler step with the rectangle rule and multilinear
        interpolation (O(dt + dx**2)); other fields as given."""
        return cls(**{"scheme": "euler", "interpolation": "linear", **changes})


@dataclass(frozen=True)
class PolynomialSettings(_Settings):
    """How :func:`hjb.solve_polynomial` solves the HJB with a global polynomial value function.

    Attributes
    ----------
    degree : int, default 6
        Polynomial degree (``index_set`` decides which products enter).
    index_set : {"total", "hyperbolic"}, default "total"
        ``|a|_1 <= degree`` (``binom(d + degree, d)`` functions) or the hyperbolic cross
        ``prod(a_i + 1) <= degree + 1`` (far fewer in high dimension, but it misses mixed
        terms such as ``x_1^2 x_2^2``).
    family : {"legendre", "chebyshev"}, default "legendre"
    points : int, tuple of points, or None
        Number of collocation points (default ``OVERSAMPLING`` times the number of basis
        functions, at least that number), or the points themselves (an (M, d) array, kept
        as a tuple of tuples; inside the box).
    sampling : {"halton", "sobol"}, default "halton"
        Scrambled (seed 0) quasi-random points on the box.
    weighting : {"relative", "uniform"}, default "relative"
        Row weights of the least squares. ``"relative"``: ``1 / (|g_j| + RELATIVE_FLOOR
        max_j |g_j|)``, the residual relative to the running cost.
    regularization : float, default 0
        Tikhonov weight alpha on the column-scaled coefficients.
    minimizer : {"set", "exact"}, default "set"
        Improvement over the discrete set, or the exact minimizer of a control-affine
        problem with running cost ``g0(x) + s(x)'u + u'Ru`` over the set's bounding box
        (:mod:`hjb.affine`; R is read off g by second differences in u and the structure is
        checked at the points).
    tol : float, default 1e-6
        Stop when the policy-improvement gap per unit time is at most tol.
    max_iterations : int, default 50
    memory_limit : float, default 6e9
        Bytes; a least-squares matrix (about ``2 M K 8`` bytes) over it is refused.
    indicator_tol : float or None, default 0.1
        Accuracy asked of the a-posteriori indicator (``solution.indicator``, the rms HJB
        residual relative to g at fresh points): above it the result is
        ``status="inaccurate"``, not converged, so "converged" never stands for a fixed point
        whose equation error is not controlled. None: reported, not checked. Measured on the
        manufactured problems (a = b = 1, d = 3 to 8): 0.014 to 0.031 where the error of V
        is 0.1 to 1.9 %; 0.13 for a quadratic V with a 24 % error.
    refine : {"none", "rollout"}, default "none"
        ``"rollout"``: after the policy iteration, simulate the closed loop of the greedy
        policy of V from every collocation point (RK4 on the state and the discounted cost;
        the tail ``e^{-discount t} V(x(t))`` is added at the end) and refit V to these values
        by weighted least squares (``weighting``) in the same space, ``rollout_rounds`` times.
        The collocated residual fit measures the equation, not V, and can land several times
        above the best fit of V in the space (docs/method.md); the simulated values are the
        value of a near-optimal policy (second order in the policy error), so the refit
        lands near the best fit.
        ``"gradient"``: the same rollouts from fewer points (``rollout_points``), each also
        giving the gradient of the simulated cost in its initial state (the costate at t = 0,
        by the forward variational equation with the control held; grad V for the optimal
        policy), and V and grad V fitted together (Azmi, Kalise and Kunisch, JMLR 2021).
    rollout_rounds : int, default 1
        Rounds of rollouts and refits (``refine="rollout"`` or ``"gradient"``).
    rollout_points : int, optional
        Collocation points the rollouts start from (a prefix of them): default all for
        ``"rollout"``, ``ceil(M / (1 + d))`` (at least ``ceil(K / (1 + d))``) for
        ``"gradient"``.
    rollout_step : float, optional
        RK4 step of the rollouts; default ``0.5 / rate`` with ``rate = max_j |f(x_j, u_j)| /
        |x_j - x_eq|`` over the collocation points.
    rollout_tol : float, default 1e-2
        A rollout stops when ``e^{-discount t} |V(x(t))| <= rollout_tol`` times its
        accumulated cost, or after ``hjb.polynomial.ROLLOUT_MAX_STEPS`` steps.
    rollout_controls : {"set", "box"}, default "set"
        ``minimizer="set"`` only: the rollouts use the set's best control (the value of the
        discrete-control feedback, which near the equilibrium can be far from that of the
        continuous problem), or ``"box"``: the control set read as a discretization of its
        bounding box, the best control refined along each axis by the vertex of the parabola
        through it and its two neighbours (exact for control-affine f with quadratic control
        cost; needs a product set with >= 3 values per component, e.g. ``hjb.control_grid``).
    policy_update : {"relaxed", "switch"}, default "relaxed"
        ``minimizer="set"`` only. Both switch to the set's best control where it is strictly
        better until the improvement returns a policy of an earlier iteration (a cycle).
        ``"switch"`` stops there (``status="cycle"``); ``"relaxed"`` continues with relaxed
        controls: the policy's ``(f, g)`` at each point become convex combinations over the
        set, moved a step theta toward the best control (``hjb.polynomial.RELAXATION_STEP``,
        halved while the residual does not decrease), which has the same value function and
        ends the cycle at the tie (``policy`` is then the mean control).
    progress : bool, default True
        Print iteration, residual, condition and elapsed time to stderr after 2 s.
    initial_policy : callable, optional
        ``initial_policy(X) -> U`` (n, m); snapped to the set (``"set"``) or clipped to the
        box (``"exact"``). Default: the LQR policy at the equilibrium. Not saved, not in
        :meth:`to_dict`.
    """

    degree: int = 6
    index_set: str = "total"
    family: str = "legendre"
    points: int | tuple | None = None
    sampling: str = "halton"
    weighting: str = "relative"
    regularization: float = 0.0
    minimizer: str = "set"
    tol: float = 1e-6
    max_iterations: int = 50
    memory_limit: float = 6e9
    indicator_tol: float | None = 0.1
    refine: str = "none"
    rollout_rounds: int = 1
    rollout_points: int | None = None
    rollout_step: float | None = None
    rollout_tol: float = 1e-2
    rollout_controls: str = "set"
    policy_update: str = "relaxed"
    progress: bool = field(default=True, compare=False, metadata=_NOT_KEY)
    initial_policy: Callable[[np.ndarray], np.ndarray] | None = field(
        default=None, repr=False, compare=False, metadata=_NOT_KEY)

    def __post_init__(self) -> None:
        from .polynomial import (MINIMIZERS, POLICY_UPDATES, REFINEMENTS, ROLLOUT_CONTROLS,
                                 SAMPLINGS, WEIGHTINGS)
        from .polyspace import FAMILIES, INDEX_SETS

        set_ = object.__setattr__.__get__(self)
        set_("degree", whole_number("degree", self.degree))
        check_choice("index_set", self.index_set, INDEX_SETS)
        check_choice("family", self.family, FAMILIES)
        check_choice("sampling", self.sampling, SAMPLINGS)
        check_choice("weighting", self.weighting, WEIGHTINGS)
        check_choice("minimizer", self.minimizer, MINIMIZERS)
        set_("regularization", real_number("regularization", self.regularization, allow_zero=True))
        set_("tol", real_number("tol", self.tol))
        set_("max_iterations", whole_number("max_iterations", self.max_iterations))
        set_("memory_limit", real_number("memory_limit", self.memory_limit))
        set_("indicator_tol", real_number("indicator_tol", self.indicator_tol, optional=True))
        check_choice("refine", self.refine, REFINEMENTS)
        set_("rollout_rounds", whole_number("rollout_rounds", self.rollout_rounds))
        set_("rollout_points", whole_number("rollout_points", self.rollout_points, optional=True,
                                            none="the default count"))
        set_("rollout_step", real_number("rollout_step", self.rollout_step, optional=True))
        set_("rollout_tol", real_number("rollout_tol", self.rollout_tol))
        check_choice("rollout_controls", self.rollout_controls, ROLLOUT_CONTROLS)
        check_choice("policy_update", self.policy_update, POLICY_UPDATES)
        set_("progress", flag("progress", self.progress))
        if self.initial_policy is not None and not callable(self.initial_policy):
            raise TypeError(f"initial_policy must be a callable X -> U, got "
                            f"{type(self.initial_policy).__name__}")
        pts = self.points
        if pts is None or (isinstance(pts, (int, np.integer)) and not isinstance(pts, bool)):
            set_("points", None if pts is None else whole_number("points", pts))
            return
        try:
            X = np.array(pts, dtype=float)
        except (TypeError, ValueError):
            X = np.empty(0)
        if X.ndim != 2 or X.shape[0] == 0 or not np.all(np.isfinite(X)):
            raise ValueError(f"points must be an int, None, or a finite array of shape (M, d), "
                             f"got {type(pts).__name__} of shape {np.shape(X)}")
        set_("points", tuple(map(tuple, X.tolist())))

    def size(self, d: int) -> int:
        """Basis functions of this space in dimension ``d`` (before the anchoring at an
        equilibrium drops the constant), counted without building the index set (a study's
        description of degree 10^6 in dimension 3 would need terabytes)."""
        from .polynomial import basis_size

        d = whole_number("d", d)
        return int(basis_size(d, self.degree, self.index_set))
