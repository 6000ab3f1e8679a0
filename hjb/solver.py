"""Semi-Lagrangian value and policy iteration for the discounted infinite-horizon HJB.

The scheme (the paper, section 1) on the nodes x_i of a :class:`~hjb.grid.Grid` reads

    V_i = min_k { beta I[V](y_ik) + c_ik },   beta = exp(-lambda dt),

with the feet y_ik and running costs c_ik of one step from x_i with control u_k
(:mod:`hjb.stepping`) and the interpolant I (:mod:`hjb.interpolation`). The feet and costs
of all node-control pairs are either stored (``N K (l + 1)`` floats) or recomputed from f
and g block by block in every sweep (``storage="recompute"``, for grids where they do not
fit in memory).
"""

from __future__ import annotations

import dataclasses
import math
import sys
import time
import warnings
from concurrent.futures import Future, ThreadPoolExecutor, wait
from dataclasses import dataclass, field
from typing import Callable

import numba
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike

from problems.container import check_choice, one_blas_thread

from .controls import as_control_set, snap
from .evaluation import gmres, multilinear_ilu
from .grid import Grid
from .interpolation import INTERPOLATIONS, Interpolator
from .linearize import Equilibrium, find_equilibrium_control, linearize, lqr_gain
from .result import ConvergenceWarning, GridDetails, HJBSolution, Timings
from .settings import EVALUATIONS, MAX_COURANT, METHODS, STARTS, STORAGES, GridSettings
from problems.container import real_array, real_number
from .stepping import (PAIRS_PER_CHUNK, SCHEMES, blockwise, call_f, call_g, chunks,
                       keep_freed_memory, policy_feet, step_block, steps, velocities)

__all__ = ["solve", "memory_estimate", "default_dt", "coarse_grid", "METHODS", "EVALUATIONS",
           "STORAGES", "STARTS", "MAX_COURANT", "MAX_OUTSIDE", "WARN_COURANT", "CourantWarning"]


# Policy evaluation by sparse LU up to this many matrix entries (N width**l); beyond, the
# fill-in in 3-D/4-D makes matrix-free Krylov far cheaper.
DIRECT_MAX_NONZEROS = 20_000
# On 1-D and 2-D grids the LU of I - beta P is banded (1-D) or nearly so (2-D), with little
# fill, while Krylov stalls on fine grids (a Courant-limited dt makes beta P_pi close to a
# singular matrix: a 1-D grid of 1e5 nodes took > 1800 GMRES products in 60 s). Direct up
# to these many entries.
DIRECT_MAX_NONZEROS_LOW_DIMENSION = {1: 40_000_000, 2: 4_000_000}


#: ``evaluation='auto'`` on 3-D and 4-D grids: after a Krylov evaluation that failed (GMRES
#: stalls when beta P_pi is close to singular, e.g. a Courant-limited dt with a discount
#: of 1: beta = 1 - 3e-4), sparse LU takes over up to this many matrix entries and nodes
#: (21^3 nodes with the 64-point cubic stencil: about 2 s per LU).
DIRECT_FALLBACK_MAX_NONZEROS = 2_000_000
DIRECT_FALLBACK_MAX_NODES = 20_000
#: Default work of one value-iteration phase in stencil operations (nodes x controls x
#: stencil points per sweep), when ``max_iterations`` is None: about ten minutes of the
#: sweep kernel on one core (1.7e9 per second measured on 21^3 nodes, 41 controls, cubic),
#: at most ``_MAX_ITERATIONS["value"]`` and at least ``MIN_VALUE_SWEEPS`` sweeps. Progress
#: is checked every twentieth of it (about 30 s): a phase whose rate cannot reach tol
#: within the cap stops as "stalled" after about a minute (:func:`_value_iteration`).
VALUE_ITERATION_WORK = 1e12
MIN_VALUE_SWEEPS = 200


def _direct(N: int, ndim: int, stencil: int) -> bool:
    """``evaluation='auto'``: sparse LU for this grid, or matrix-free Krylov."""
    return N * stencil <= DIRECT_MAX_NONZEROS_LOW_DIMENSION.get(ndim, DIRECT_MAX_NONZEROS)


def _direct_fallback(N: int, stencil: int) -> bool:
    """``evaluation='auto'``: may sparse LU replace a Krylov evaluation that failed?"""
    return N <= DIRECT_FALLBACK_MAX_NODES and N * stencil <= DIRECT_FALLBACK_MAX_NONZEROS
# Matrix-free policy evaluation: GMRES with this many Krylov vectors per cycle (BiCGSTAB
# stalled for thousands of products at beta close to 1: benchmarks/bench_hjb.py --paper),
# and at most this many products per evaluation.
GMRES_RESTART = 60
MAX_PRODUCTS = 2000
# Its right preconditioner: incomplete LU of I - beta P_lin with the multilinear P_lin at the
# policy's feet (drop tolerance, fill factor), built for the first Krylov evaluation of a
# solve (on a thread during the steps phase when the start policy is known before the feet:
# _factor_ahead) and kept while an evaluation needs at most REBUILD_PRODUCTS products. In 3-D
# and 4-D the factorization is a large part of the evaluation phase: drop tolerance 3e-2
# instead of 1e-2 factored manufactured-4 (13^4 nodes) in 0.43-0.46 s instead of 0.70-0.73
# s, with its triangular solves twice as fast, for 0-3 more products per evaluation; every
# Table 1 and 2 case at l = 4 evaluated 0.2-0.6 s faster but one (0.02 s slower). On fine
# 2-D grids (which use Krylov beyond DIRECT_MAX_NONZEROS_LOW_DIMENSION) it needed up to 302
# products per evaluation instead of 246 (paper-2 at 201^2 nodes): 1e-2 there.
ILU_DROP_TOL = 3e-2
ILU_DROP_TOL_LOW_DIMENSION = {1: 1e-2, 2: 1e-2}
ILU_FILL_FACTOR = 3.0
REBUILD_PRODUCTS = 60
# Residual at which value iteration hands over to policy iteration when discount = 0 and
# no LQR policy is available.
WARMUP_TOL = 1e-2
# Failed policy evaluations repaired by value iteration before value iteration finishes.
MAX_RESTARTS = 3
#: Discount rates (fractions of max|f| / the box's width) of the policy iterations that give
#: a discount-0 policy iteration its next start after an improper policy.
DISCOUNT_STEPS = (1.0, 0.1, 0.01, 0.001)
#: Steps without a residual below the first step's after which a cubic policy iteration
#: restarts from the multilinear one's policy (:func:`_linear_start`).
DIVERGE_STEPS = 6
#: Above this Courant number a solve warns (``CourantWarning``): accepted, but the
#: discretization error of the scheme is large.
WARN_COURANT = 2.0
#: ``start='auto'`` uses the nested (coarse-grid) start on grids of at most COARSE_MAX_DIM
#: dimensions with at least COARSE_MIN_AXIS nodes on some axis (measured:
#: ``benchmarks/bench_hjb.py --nested``).
COARSE_MAX_DIM = 2
COARSE_MIN_AXIS = 129
#: Coarsening factors per axis, largest first (every k-th node; k divides the intervals and
#: the equilibrium's index), and the fewest nodes a coarsened axis keeps.
COARSE_FACTORS = (8, 6, 5, 4, 3, 2)
COARSE_MIN_NODES = 9


class CourantWarning(RuntimeWarning):
    """The time step of a solve has a Courant number above ``WARN_COURANT``."""
#: Largest fraction of feet outside the box (before the projection) accepted for a given dt.
MAX_OUTSIDE = 0.5
_MAX_ITERATIONS = {"policy": 100, "value": 100_000}
# Stencil operations per kernel call in stored mode: the time limit is checked in between.
_KERNEL_WORK = 1 << 29
_PROGRESS_AFTER = 2.0  # seconds before the first progress line
_PROGRESS_EVERY = 2.0


class _OutOfTime(Exception):
    """The solve's time_limit passed (internal: caught by the phase that was running)."""


@dataclass(frozen=True)
class _Budget:
    limit: float | None
    deadline: float

    @classmethod
    def start(cls, t0: float, limit: float | None) -> "_Budget":
        return cls(limit=limit, deadline=np.inf if limit is None else t0 + limit)

    def check(self) -> None:
        if time.perf_counter() > self.deadline:
            raise _OutOfTime


@dataclass(frozen=True)
class _Stage:
    """Feet and running costs of all node-control pairs: stored, or recomputed per block."""

    f: Callable
    g: Callable
    grid: Grid
    controls: np.ndarray
    nodes: np.ndarray  # (N, l)
    interp: Interpolator
    dt: float
    discount: float
    scheme: str
    beta: float
    feet: np.ndarray | None  # (N, K, l), None when recomputed
    costs: np.ndarray | None  # (N, K)
    pinned: int | None  # node where V = 0 is imposed (discount = 0)
    pinned_control: int | None
    budget: _Budget
    window: int = 0  # control_window of the local improvements (0: every control)
    rate: float = 1.0  # 1 / the box's crossing time, max|f| / max width (discounted warm start)

    @property
    def storage(self) -> str:
        return "recompute" if self.feet is None else "stored"

    def blocks(self):
        N, K = self.grid.size, self.controls.shape[0]
        if self.feet is None:
            yield from chunks(N, K)  # the blocks of the stored mode's f and g calls
            return
        rows = max(1, _KERNEL_WORK // (K * self.interp.stencil_size))
        for s in range(0, N, rows):
            yield slice(s, min(N, s + rows))

    def block(self, s: slice) -> tuple[np.ndarray, np.ndarray]:
        """Feet (n, K, l) and costs (n, K) of the nodes ``s``."""
        if self.feet is not None:
            return self.feet[s], self.costs[s]
        F, C, _ = step_block(self.f, self.g, self.nodes[s], self.controls,
                             np.array(self.grid.lo), np.array(self.grid.hi), dt=self.dt,
                             beta=self.beta, scheme=self.scheme)
        return F, C

    def minimize(self, V: np.ndarray, current: np.ndarray | None = None, *,
                 columns: bool = False, window: int = 0):
        """Min over the controls of the Q-values; with ``columns`` also the feet and costs of
        the argmin and of ``current`` per node, ``(Y_arg, c_arg, Y_cur, c_cur)``. ``window``:
        of :meth:`Interpolator.min_over_controls` (needs ``current``)."""
        N, l = self.nodes.shape
        qmin, arg, qcur = np.empty(N), np.empty(N, dtype=np.int64), np.full(N, np.nan)
        cols = (np.empty((N, l)), np.empty(N), np.empty((N, l)), np.empty(N)) if columns else None
        p = self.pinned
        for s in self.blocks():
            self.budget.check()
            F, C = self.block(s)
            cur = None if current is None else current[s]
            q, a, qc = self.interp.min_over_controls(V, F, C, self.beta, current=cur,
                                                     window=window if cur is not None else 0)
            if p is not None and s.start <= p < s.stop:
                q[p - s.start] = qc[p - s.start] = 0.0
                a[p - s.start] = self.pinned_control
            qmin[s], arg[s], qcur[s] = q, a, qc
            if columns:
                r = np.arange(F.shape[0])
                cols[0][s], cols[1][s] = F[r, a], C[r, a]
                cols[2][s], cols[3][s] = F[r, cur], C[r, cur]
        return qmin, arg, qcur, cols

    def columns(self, policy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Feet (N, l) and costs (N,) of a policy (control index per node)."""
        if self.feet is not None:
            rows = np.arange(self.grid.size)
            return self.feet[rows, policy], self.costs[rows, policy]
        N, l = self.nodes.shape
        Y, c = np.empty((N, l)), np.empty(N)
        for s in self.blocks():
            self.budget.check()
            F, C = self.block(s)
            r = np.arange(F.shape[0])
            Y[s], c[s] = F[r, policy[s]], C[r, policy[s]]
        return Y, c

    def greedy(self) -> np.ndarray:
        """``argmin_k c_ik`` per node."""
        if self.feet is not None:
            return np.argmin(self.costs, axis=1)
        out = np.empty(self.grid.size, dtype=np.int64)
        for s in self.blocks():
            self.budget.check()
            out[s] = np.argmin(self.block(s)[1], axis=1)
        return out


class _Progress:
    def __init__(self, enabled: bool, t0: float, method: str):
        self.enabled, self.t0, self.method = enabled, t0, method
        self.last = -np.inf

    def __call__(self, iteration: int, residual: float, *, phase: str = "",
                 final: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter() - self.t0
        if now < _PROGRESS_AFTER or (now - self.last < _PROGRESS_EVERY and not final):
            return
        if final and self.last == -np.inf:
            return
        self.last = now
        where = f" {phase}" if phase else ""
        print(f"hjb.solve[{self.method}]{where}: iteration {iteration}, residual {residual:.3e}, "
              f"elapsed {now:.1f} s", file=sys.stderr, flush=True)

    def evaluation(self, products: int) -> None:
        """A line within a long policy evaluation (same pacing as the iterations)."""
        if not self.enabled:
            return
        now = time.perf_counter() - self.t0
        if now < _PROGRESS_AFTER or now - self.last < _PROGRESS_EVERY:
            return
        self.last = now
        print(f"hjb.solve[{self.method}] policy evaluation: {products} Krylov products, "
              f"elapsed {now:.1f} s", file=sys.stderr, flush=True)


def memory_estimate(grid: Grid, n_controls: int, n_inputs: int, *, interpolation: str = "cubic",
                    evaluation: str = "auto", storage: str = "stored") -> int:
    """Bytes :func:`solve` allocates for this grid and control set (an upper estimate).

    With ``storage="stored"`` dominated by the feet and running costs of all node-control
    pairs, ``N K (l + 1) 8`` bytes (the interpolation weights are never stored: the fused
    kernel recomputes them). With ``storage="recompute"`` only the feet and costs of two
    policies are kept, ``4 N (l + 1) 8`` bytes. Plus one block of pairs for the calls of f
    and g, the nodes, work vectors, and for the direct policy evaluation the sparse matrix
    (``N width**l`` entries) and an allowance of 10x its size for the LU factors. The
    interpreter and libraries (~150 MB) are not counted. Python integers throughout: no
    overflow for huge grids.
    """
    check_choice("storage", storage, STORAGES[1:])
    N, l = int(grid.size), int(grid.ndim)
    K, m = int(n_controls), int(n_inputs)
    width = {"linear": 2, "cubic": 4}[interpolation]
    stage = N * K * (l + 1) * 8 if storage == "stored" else 4 * N * (l + 1) * 8
    chunk = PAIRS_PER_CHUNK * (10 * l + 2 * m + 4) * 8
    vectors = 80 * N * 8 + N * l * 8  # values, policy, Q, Krylov work vectors; the nodes
    nnz = N * width**l
    direct = evaluation == "direct" or (evaluation == "auto" and _direct(N, l, width**l))
    matrix = 13 * nnz * 12 if direct else 0
    return int(stage + chunk + vectors + matrix)


def default_dt(speed: np.ndarray, spacing: tuple[float, ...], courant: float) -> float:
    """Time step ``courant * min_j dx_j / max|f_j|`` (max over nodes and controls).

    With ``courant <= 1`` no foot moves more than one cell per axis. Axes with
    ``max|f_j| = 0`` are ignored; if f vanishes everywhere, ``dt = courant * min_j dx_j``.
    """
    dx = np.asarray(spacing, dtype=float)
    moving = speed > 0
    if not np.any(moving):
        return float(courant * dx.min())
    return float(courant * np.min(dx[moving] / speed[moving]))


def _resolve_equilibrium(f, g, grid, controls, equilibrium, discount, f_scale, g_scale):
    """The zero-cost equilibrium: required (and a grid node) for discount = 0."""
    explicit = equilibrium is not None
    x = np.zeros(grid.ndim) if not explicit else real_array("equilibrium", equilibrium).reshape(-1)
    if x.size != grid.ndim:
        raise ValueError(
            f"equilibrium must be a state of shape ({grid.ndim},), got shape "
            f"{np.shape(equilibrium)}; pass one entry per state dimension"
        )
    if not np.all(np.isfinite(x)):
        raise ValueError(f"equilibrium must be finite, got {x.tolist()}; pass the zero-cost "
                         "equilibrium state (or omit it for the origin)")
    inside = bool(np.all(x >= np.array(grid.lo)) and np.all(x <= np.array(grid.hi)))
    where = "equilibrium" if explicit else "the default equilibrium (the origin)"
    if not inside:
        if discount == 0:
            raise ValueError(
                f"{where} {x.tolist()} lies outside the box lo={list(grid.lo)}, hi={list(grid.hi)}; "
                "discount=0 needs the zero-cost equilibrium inside the box: pass equilibrium="
            )
        return None
    k, fmin, gmin = find_equilibrium_control(f, g, x, controls, f_scale=f_scale, g_scale=g_scale)
    if k is None:
        if discount == 0 or explicit:
            raise ValueError(
                f"{where} {x.tolist()} is not a zero-cost equilibrium for any control in the set "
                f"(min |f(x, u)| = {fmin:.3g}, min g(x, u) = {gmin:.3g}); discount=0 needs a state "
                "and a control in the set with f = 0 and g = 0 there: pass equilibrium= or add "
                "the equilibrium control to the set (e.g. an odd number of symmetric controls)"
            )
        return None
    node = grid.node_index(x)
    if discount == 0 and node is None:
        raise ValueError(
            f"{where} {x.tolist()} is not a grid node; discount=0 pins V = 0 there, so choose "
            "the box and shape to put a node on it (a box symmetric about the origin needs an "
            "odd number of nodes per axis)"
        )
    return Equilibrium(state=x, control_index=k, control=controls[k], node=node)


def _known_policy(f, g, grid, controls, nodes, eq, discount, initial_policy):
    """The start of policy iteration that needs no feet: control index per node and a note.

    The given ``initial_policy``, else the LQR policy of the linearization at the
    equilibrium, else ``(None, reason)`` (see :func:`_initial_policy`).
    """
    if initial_policy is not None:
        U = real_array("initial_policy(X)", initial_policy(nodes))
        if U.ndim == 1 and controls.shape[1] == 1:
            U = U[:, None]
        if U.shape != (nodes.shape[0], controls.shape[1]):
            raise ValueError(
                f"initial_policy(X) must return controls of shape ({nodes.shape[0]}, "
                f"{controls.shape[1]}) for X of shape {nodes.shape}, got {U.shape}"
            )
        if not np.all(np.isfinite(U)):
            raise ValueError(
                f"initial_policy(X) returned {int(np.sum(~np.isfinite(U)))} non-finite entries "
                f"(first at X[{int(np.flatnonzero(~np.isfinite(U).all(axis=1))[0])}]); it must "
                "return finite controls at every node")
        return snap(controls, U), "the given initial policy"
    if eq is not None:
        span = np.ptp(controls, axis=0)
        hu = 1e-4 * np.where(span > 0, span, 1.0)
        hx = 1e-4 * (np.array(grid.hi) - np.array(grid.lo))
        try:
            A, B, Q, R, S = linearize(f, g, eq.state, eq.control, hx=hx, hu=hu)
            K = lqr_gain(A, B, Q, R, S, discount=discount)
        except ValueError as err:
            reason = f"no LQR policy at {eq.state.tolist()}: {err}"
        else:
            U = eq.control[None, :] - (nodes - eq.state[None, :]) @ K.T
            return snap(controls, U), "the LQR policy of the linearization, snapped to the set"
    else:
        reason = "no zero-cost equilibrium"
    return None, reason


def _initial_policy(known, discount: float, greedy: Callable):
    """Control index per node to start policy iteration with, and a note for the message.

    Order: the given ``initial_policy`` or the LQR policy (``known``, from
    :func:`_known_policy`); for discount > 0 the greedy policy (``greedy()``). For
    discount = 0 without an LQR policy, returns ``(None, reason)`` and the caller warms up
    with value iteration.
    """
    policy, note = known
    if policy is not None:
        return policy, note
    if discount > 0:
        return greedy(), f"the greedy policy argmin_u g ({note})"
    return None, note


def coarse_grid(grid: Grid, anchor: tuple[int, ...] | None = None) -> Grid | None:
    """The next grid of the nested start: every k-th node of ``grid`` per axis, or None.

    Per axis the largest k in :data:`COARSE_FACTORS` that divides the axis's intervals (and
    ``anchor``'s index on it, the equilibrium's node, which stays a node) and leaves at
    least :data:`COARSE_MIN_NODES` nodes; an axis without one keeps its nodes. None if that
    leaves more than half of the nodes.
    """
    shape = []
    for j, n in enumerate(grid.shape):
        k = next((k for k in COARSE_FACTORS if (n - 1) % k == 0
                  and (anchor is None or anchor[j] % k == 0)
                  and (n - 1) // k + 1 >= COARSE_MIN_NODES), 1)
        shape.append((n - 1) // k + 1)
    if 2 * math.prod(shape) > grid.size:
        return None
    return Grid.uniform(grid.lo, grid.hi, shape)


def _uses_coarse(settings: GridSettings, grid: Grid) -> bool:
    """Whether policy iteration starts from a coarser grid (``settings.start``)."""
    if settings.initial_policy is not None or settings.method != "policy":
        return False
    if settings.start == "auto":
        return grid.ndim <= COARSE_MAX_DIM and max(grid.shape) >= COARSE_MIN_AXIS
    return settings.start == "coarse"


def _coarse_start(stage: _Stage, settings: GridSettings, eq, budget: _Budget, report: _Progress):
    """Nested iteration: the policy and values of the same problem on a coarser grid.

    The problem is solved on :func:`coarse_grid` of this grid by multilinear policy
    iteration (whose own start is nested again while the grid allows), its values are
    interpolated to this grid's nodes, and the greedy policy of those values on this
    grid's feet is the start. Returns ``(policy, V, note)``, or ``(None, None, note)`` if
    there is no coarser grid or its solve did not converge.
    """
    grid = stage.grid
    anchor = None if stage.pinned is None else tuple(
        int(i) for i in np.unravel_index(stage.pinned, grid.shape))
    coarse = coarse_grid(grid, anchor)
    if coarse is None:
        return None, None, f"no coarser grid than {'x'.join(map(str, grid.shape))}"
    remaining = None if budget.limit is None else max(budget.deadline - time.perf_counter(), 1e-3)
    sub = settings.replace(interpolation="linear", progress=False, time_limit=remaining)
    t = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        warnings.simplefilter("ignore", CourantWarning)
        sol = solve(stage.f, stage.g, coarse, stage.controls, discount=stage.discount,
                    equilibrium=None if eq is None else eq.state, settings=sub)
    budget.check()
    shape = "x".join(map(str, coarse.shape))
    report(0, sol.residual, phase=f"nested start: the {shape} grid solved")
    if not sol.converged:
        return None, None, f"the {shape} grid's solve did not converge ({sol.message[:200]})"
    V = np.asarray(sol.value(stage.nodes), dtype=float)
    policy = stage.minimize(V)[1]
    inner = sol.message.split(": ", 1)[1].split("; residual")[0] if ": " in sol.message else ""
    note = (f"the multilinear solution on the {shape} grid ({time.perf_counter() - t:.2g} s; "
            f"{inner})")
    return np.asarray(policy, dtype=np.int64), V, note


def _control_window(controls: np.ndarray, given: int | None) -> int:
    """The local improvements' window: ``given`` (default ``K // 64`` for K >= 128
    controls, else 0) for a strictly increasing 1-D control set, else 0 (every control)."""
    K, m = controls.shape
    if m != 1 or K < 2 or not np.all(np.diff(controls[:, 0]) > 0):
        return 0
    w = (K // 64 if K >= 128 else 0) if given is None else int(given)
    return w if 2 * w + 1 < K else 0


def _trapped(P: sp.spmatrix, fixed: np.ndarray) -> int:
    """Nodes from which the chain of ``P`` (rows: a node's interpolation weights at its
    foot) never reaches a ``fixed`` node: for discount 0, an improper policy (infinite cost,
    a singular evaluation). Breadth-first search backwards from the fixed nodes."""
    from scipy.sparse.csgraph import breadth_first_order

    N = P.shape[0]
    if len(fixed) == 0:
        return N
    A = (P != 0).astype(np.int8).T.tocsr()  # j -> i where node i's foot uses node j
    source = sp.csr_matrix((np.ones(len(fixed), dtype=np.int8), (np.zeros(len(fixed), dtype=np.int64),
                            np.asarray(fixed, dtype=np.int64))), shape=(1, N))
    G = sp.bmat([[A, sp.csr_matrix((N, 1), dtype=np.int8)], [source, None]], format="csr")
    reached = breadth_first_order(G, N, directed=True, return_predecessors=False)
    return N + 1 - len(reached)


def _identity_rows(Y: np.ndarray, nodes: np.ndarray, pinned: int | None, beta: float
                   ) -> tuple[np.ndarray, np.ndarray]:
    """The rows of ``I - beta P_pi`` that are identity rows (V = 0 there).

    Returns the nodes the policy keeps in place for ``beta = 1`` (feet ``Y`` (N, l) equal to
    the nodes: another equilibrium if its cost is zero, else an improper policy) and those
    together with the ``pinned`` node, sorted.
    """
    fixed = np.array([] if pinned is None else [pinned], dtype=np.int64)
    stay = (np.flatnonzero(np.all(Y == nodes, axis=1)) if beta == 1.0
            else np.array([], dtype=np.int64))
    return stay, np.union1d(fixed, stay).astype(np.int64)


def _factor(grid: Grid, Y: np.ndarray, beta: float, fixed: np.ndarray):
    """The Krylov evaluation's preconditioner for the policy with feet Y (N, l)."""
    return multilinear_ilu(grid, Y, beta, fixed, fill_factor=ILU_FILL_FACTOR,
                           drop_tol=ILU_DROP_TOL_LOW_DIMENSION.get(grid.ndim, ILU_DROP_TOL))


@dataclass(frozen=True)
class _Ahead:
    """The first Krylov evaluation's preconditioner, factored on a thread during the steps
    phase from the feet of a start policy known before them (given, or LQR)."""

    feet: np.ndarray  # (N, l), of the start policy
    factors: Future  # of _factor

    def preconditioner(self, Y: np.ndarray) -> Callable | None:
        """The factored preconditioner if Y (N, l) are bitwise these feet, else None (the
        evaluation then factors its own, as without this)."""
        if not np.array_equal(Y, self.feet):
            return None
        try:
            return self.factors.result()
        except Exception:  # noqa: BLE001 - the evaluation's own factorization raises it
            return None


def _factor_ahead(f, grid: Grid, nodes: np.ndarray, controls: np.ndarray, policy: np.ndarray,
                  *, dt: float, scheme: str, beta: float, pinned: int | None) -> _Ahead:
    """Start :func:`_factor` for ``policy`` on a thread (SuperLU releases the GIL): the
    factorization's 0.45 s at 13^4 nodes ran beside the steps phase instead of after it."""
    Y = policy_feet(f, nodes, controls[policy], np.array(grid.lo), np.array(grid.hi), dt=dt,
                    scheme=scheme)
    pool = ThreadPoolExecutor(max_workers=1, thread_name_prefix="hjb-factor")
    try:
        return _Ahead(Y, pool.submit(_factor, grid, Y, beta,
                                     _identity_rows(Y, nodes, pinned, beta)[1]))
    finally:
        pool.shutdown(wait=False)


def _evaluate_policy(stage: _Stage, Y: np.ndarray, c: np.ndarray, V0: np.ndarray, solver: str,
                     target: float, preconditioner: Callable | None = None,
                     progress: "_Progress | None" = None
                     ) -> tuple[np.ndarray | None, int, str, Callable | None]:
    """Solve ``V = beta P_pi V + c_pi`` (V pinned to 0 at the equilibrium for discount 0).

    ``Y`` (N, l) and ``c`` (N,) are the feet and costs of the policy. ``"direct"``: sparse
    LU of ``I - beta P_pi``. ``"krylov"``: GMRES(``GMRES_RESTART``) from ``V0``
    (:func:`hjb.evaluation.gmres`), matrix-free (``P_pi V`` is the interpolant at the
    policy's feet), to a 2-norm of the linear residual ``<= target`` (which bounds its sup
    norm), at most ``MAX_PRODUCTS`` products, right-preconditioned by ``preconditioner`` (a
    :func:`hjb.evaluation.multilinear_ilu` of an earlier policy) or, if None, by a new one of
    this policy. Returns the values (None if the system is singular or the solve diverged:
    an improper policy for discount 0), the Krylov products, a note and the preconditioner
    used (None for ``"direct"``). The time limit is checked per product (an interrupted
    evaluation's products ride on the ``_OutOfTime`` exception), and ``progress`` reports a
    long evaluation's products.
    """
    N = stage.grid.size
    c = np.array(c, dtype=float)
    stay, e = _identity_rows(Y, stage.nodes, stage.pinned, stage.beta)
    if np.any(c[stay] > 0):
        # Positive cost at a node the policy keeps in place: the policy is improper
        # (infinite value), so the system is singular and inconsistent.
        return (None, 0, f"improper policy: {int(np.sum(c[stay] > 0))} nodes stay put at "
                "positive cost", preconditioner)
    c[e] = 0.0
    if solver == "direct":
        P = stage.interp.matrix(Y)
        for i in e:
            P.data[P.indptr[i]:P.indptr[i + 1]] = 0.0
        if stage.beta == 1.0:
            trapped = _trapped(P, e)
            if trapped:
                # Singular and inconsistent: sparse LU would return huge values whose
                # residual relative to max|V| looks converged.
                return (None, 0, f"improper policy: {trapped} nodes never reach the equilibrium",
                        None)
        M = (sp.identity(N, format="csc") - stage.beta * P).tocsc()
        with warnings.catch_warnings():
            warnings.simplefilter("error", spla.MatrixRankWarning)
            try:
                V = spla.spsolve(M, c)
            except (spla.MatrixRankWarning, RuntimeError):
                return None, 0, "singular policy evaluation", None
        return (V, 0, "", None) if np.all(np.isfinite(V)) else (
            None, 0, "singular policy evaluation", None)
    interp_at = stage.interp.at(Y)
    beta = stage.beta

    count = [0]

    def matvec(v):
        try:
            stage.budget.check()
        except _OutOfTime as exc:
            exc.products = count[0]  # the products of this evaluation, for the message
            raise
        count[0] += 1
        if progress is not None:
            progress.evaluation(count[0])
        v = np.asarray(v).reshape(-1)
        out = v - beta * interp_at(v)
        out[e] = v[e]
        return out

    # One BLAS thread: GMRES's products with its basis are level-2 BLAS on N-vectors, and
    # OpenBLAS's threads spin on after each call, taking a core from the interpolation
    # kernels' threads. manufactured-4: each local improvement sweep after an evaluation
    # took 0.11-0.14 s instead of 0.08-0.09 s (improvement phase 1.8-1.9 s, not 1.5-1.7 s),
    # and the evaluations' GMRES was slower too.
    with one_blas_thread(), np.errstate(over="ignore", invalid="ignore"):
        if preconditioner is None:
            preconditioner = _factor(stage.grid, Y, beta, e)
        V, products, r = gmres(matvec, c, V0, atol=target, restart=GMRES_RESTART,
                               max_products=MAX_PRODUCTS, precondition=preconditioner)
        if not (np.isfinite(r) and np.all(np.isfinite(V))):
            return None, products, "policy evaluation diverged", None
        if r > target:
            r0 = float(np.linalg.norm(c - matvec(V0)))
            products += 1
            if not r <= 0.1 * r0:  # no progress: singular and inconsistent (improper policy)
                return None, products, "policy evaluation made no progress", None
            return (V, products, f"the Krylov solver missed its target after {products} "
                    "products", None)
    return V, products, "", preconditioner


def solve(
    f: Callable[[np.ndarray, np.ndarray], np.ndarray],
    g: Callable[[np.ndarray, np.ndarray], np.ndarray],
    grid: Grid,
    controls: ArrayLike,
    *,
    discount: float = 0.0,
    equilibrium: ArrayLike | None = None,
    settings: GridSettings = GridSettings(),
) -> HJBSolution:
    """Solve the discounted infinite-horizon HJB on a grid by the semi-Lagrangian scheme.

    Finds V on the nodes with ``V_i = min_k { exp(-discount dt) I[V](y_ik) + c_ik }``
    (the paper, section 1), where y_ik and c_ik are the foot and running cost of one step
    of length dt from node x_i with control u_k. The arguments are the problem; how it is
    solved (iteration, interpolation, time step, tolerance, limits) is ``settings``.

    Parameters
    ----------
    f : callable
        Dynamics, vectorized: ``f(X, U) -> (n, l)`` for X of shape (n, l), U of shape (n, m).
    g : callable
        Running cost, vectorized: ``g(X, U) -> (n,)``.
    grid : Grid
        The box and its nodes (:meth:`Grid.uniform`).
    controls : array_like, shape (K, m)
        Discrete control set (see :func:`hjb.control_grid` for products of 1-D sets).
    discount : float, default 0
        lambda >= 0 in ``int g exp(-lambda t) dt``. For ``discount = 0`` the state
        ``equilibrium`` must be a grid node at which some control gives ``f = 0, g = 0``;
        V is pinned to 0 there (otherwise the scheme's fixed point is only defined up to a
        constant) and policy iteration starts from a stabilizing policy.
    equilibrium : array_like, shape (l,), optional
        Zero-cost equilibrium state. Default: the origin, used when it is one. It gives the
        initial policy (LQR of a central-difference linearization of f and quadratic model
        of g there, for the ARE shifted by ``discount / 2``, snapped to the control set)
        and, for ``discount = 0``, the node where V = 0 is imposed.
    settings : GridSettings, default GridSettings()
        How to solve: :class:`hjb.GridSettings` (policy or value iteration, interpolation,
        time-step scheme, dt or Courant number, tolerance, iteration and time limits,
        policy evaluation, storage, memory limit, progress, initial policy). A given dt is
        refused (``ValueError``) if its Courant number ``dt max_j (max|f_j| / dx_j)``
        exceeds ``MAX_COURANT`` or if more than ``MAX_OUTSIDE`` (half) of the feet leave
        the box; the Courant number and the fraction of feet outside are recorded in the
        result. Without an LQR policy, the start is the greedy ``argmin_u g(x, u)`` for
        ``discount > 0``, and for ``discount = 0`` the greedy policy of value iteration from
        V = 0 once its residual is below ``WARMUP_TOL``.

    Returns
    -------
    HJBSolution
        Values on the grid, the policy, convergence diagnostics and timings;
        ``sol.value(X)``, ``sol.gradient(X)`` and ``sol.feedback(X)`` evaluate them.

    Raises
    ------
    ValueError, TypeError
        For invalid arguments, f or g returning the wrong shape or non-finite values, a
        grid over ``memory_limit``, or a ``dt`` beyond the bounds above.

    Warns
    -----
    ConvergenceWarning
        If the tolerance is not met (``sol.converged`` is False): the message names the
        phase that stopped and why (``max_iterations``, ``time_limit``, non-finite values).
    """
    t0 = time.perf_counter()
    keep_freed_memory()
    if not callable(f) or not callable(g):
        raise TypeError(f"f and g must be callables (X, U) -> array, got {type(f).__name__} "
                        f"and {type(g).__name__}")
    if not isinstance(grid, Grid):
        raise TypeError(f"grid must be an hjb.Grid (use hjb.Grid.uniform(lo, hi, shape)), got "
                        f"{type(grid).__name__}")
    if not isinstance(settings, GridSettings):
        raise TypeError(f"settings must be an hjb.GridSettings, got {type(settings).__name__} "
                        "(hjb.PolynomialSettings go to hjb.solve_polynomial)")
    controls = as_control_set(controls)
    discount = real_number("discount", discount, allow_zero=True)
    method, interpolation, scheme = settings.method, settings.interpolation, settings.scheme
    evaluation, storage, courant = settings.evaluation, settings.storage, settings.courant
    tol, memory_limit, dt, time_limit = (settings.tol, settings.memory_limit, settings.dt,
                                         settings.time_limit)
    progress, initial_policy = settings.progress, settings.initial_policy
    workers = settings.workers or numba.get_num_threads()
    N = grid.size
    K, m = controls.shape

    storage = _choose_storage(grid, K, m, interpolation=interpolation,
                              evaluation=evaluation if method == "policy" else "krylov",
                              storage=storage, memory_limit=memory_limit)
    interp = Interpolator.on(grid, interpolation)
    if settings.max_iterations is None:
        per_sweep = grid.size * controls.shape[0] * interp.stencil_size
        caps = (_MAX_ITERATIONS["policy"], int(min(_MAX_ITERATIONS["value"], max(
            MIN_VALUE_SWEEPS, VALUE_ITERATION_WORK // per_sweep))))
    else:
        caps = (settings.max_iterations,) * 2
    nodes = grid.nodes()
    # Shapes and finiteness of f and g on one pair, then the equilibrium, with scales of
    # |f| and |g| from a sample of 64 nodes: clear errors before the big work.
    call_f(f, nodes[:1], controls[:1])
    call_g(g, nodes[:1], controls[:1])
    sample = nodes[np.unique(np.linspace(0, N - 1, 64).astype(np.int64))]
    XS, US = np.repeat(sample, K, axis=0), np.tile(controls, (sample.shape[0], 1))
    f_scale = max(float(np.abs(call_f(f, XS, US)).max()), 1e-300)
    g_scale = max(float(np.abs(call_g(g, XS, US)).max()), 1e-300)
    eq = _resolve_equilibrium(f, g, grid, controls, equilibrium, discount, f_scale, g_scale)
    pinned = eq.node if (eq is not None and discount == 0) else None
    budget = _Budget.start(t0, time_limit)
    common = dict(grid=grid, controls=controls, discount=discount, settings=settings, eq=eq,
                  f=f, g=g, storage=storage, t0=t0)

    t_steps = time.perf_counter()
    stored = storage == "stored"
    try:
        F, speed = velocities(f, nodes, controls, store=stored, check=budget.check,
                              workers=workers)
    except _OutOfTime:
        return _unfinished(common, "computing the velocities f(x_i, u_k)", time_limit,
                           dt=np.nan if dt is None else dt, courant_number=np.nan,
                           outside=np.nan, t_steps=time.perf_counter() - t_steps)
    unit = default_dt(speed, grid.spacing, 1.0)  # dt of Courant number 1
    dt_given = dt is not None
    if dt is None:
        dt = courant * unit
    elif dt > MAX_COURANT * unit * (1 + 1e-12):
        raise ValueError(
            f"dt={dt!r} gives the Courant number dt max_j (max|f_j| / dx_j) = {dt / unit:.3g} "
            f"(max|f| = {float(speed.max()):.3g} on the box), above MAX_COURANT="
            f"{MAX_COURANT:g}: the feet would cross more than {MAX_COURANT:g} cells per step; "
            f"pass dt <= {MAX_COURANT * unit:.3g}, or omit dt for the default "
            f"{courant * unit:.3g} (courant={courant:g})"
        )
    courant_number = dt / unit
    if courant_number > WARN_COURANT * (1 + 1e-12):
        warnings.warn(
            f"dt={dt:.3g} gives the Courant number {courant_number:.3g} (above "
            f"WARN_COURANT={WARN_COURANT:g}; MAX_COURANT={MAX_COURANT:g}): feet cross up to "
            f"{courant_number:.3g} cells per step and the time-discretization error grows with "
            f"it, while 'converged' only says that the discrete scheme was solved; pass "
            f"dt <= {WARN_COURANT * unit:.3g}, or omit dt for the default {courant * unit:.3g}",
            CourantWarning, stacklevel=2)
    beta = float(np.exp(-discount * dt))
    solver = ""
    if method == "policy":
        solver = evaluation if evaluation != "auto" else (
            "direct" if _direct(N, grid.ndim, interp.stencil_size) else "krylov")
    coarse_first = method == "policy" and _uses_coarse(settings, grid)
    known, ahead = (None, ""), None
    if method == "policy" and not coarse_first:
        known = _known_policy(f, g, grid, controls, nodes, eq, discount, initial_policy)
        if known[0] is not None and solver == "krylov" and workers > 1:
            first = np.array(known[0], dtype=np.int64)
            if pinned is not None:
                first[pinned] = eq.control_index
            ahead = _factor_ahead(f, grid, nodes, controls, first, dt=dt, scheme=scheme,
                                  beta=beta, pinned=pinned)
    feet = costs = None
    try:
        # (one BLAS thread for the whole phase while the factorization runs beside it: the
        # limit is the process's, and the evaluation factors on one BLAS thread too)
        with one_blas_thread(ahead is not None):
            if stored:
                feet, costs, outside = steps(f, g, nodes, controls, grid, dt=dt,
                                             discount=discount, scheme=scheme, velocities=F,
                                             count_outside=True, check=budget.check,
                                             workers=workers)
            else:
                lo, hi = np.array(grid.lo), np.array(grid.hi)

                def count(s: slice) -> int:
                    budget.check()
                    return step_block(f, g, nodes[s], controls, lo, hi, dt=dt, beta=beta,
                                      scheme=scheme)[2]

                outside = sum(blockwise(count, list(chunks(N, K)), workers))
            if ahead is not None:  # its last BLAS calls under the limit too
                wait([ahead.factors])
    except _OutOfTime:
        return _unfinished(common, "computing the feet and running costs", time_limit, dt=dt,
                           courant_number=courant_number, outside=np.nan,
                           t_steps=time.perf_counter() - t_steps)
    del F
    outside = outside / (N * K)
    t_steps = time.perf_counter() - t_steps
    if dt_given and outside > MAX_OUTSIDE:
        raise ValueError(
            f"dt={dt!r} sends {100 * outside:.0f} % of the feet x_i + dt f(x_i, u_k) outside the "
            f"box (at most {100 * MAX_OUTSIDE:.0f} % accepted): the solution would mostly be "
            f"the boundary projection; pass a smaller dt (the default is {courant * unit:.3g}) "
            "or a larger box"
        )

    stage = _Stage(f=f, g=g, grid=grid, controls=controls, nodes=nodes, interp=interp, dt=dt,
                   discount=discount, scheme=scheme, beta=beta, feet=feet, costs=costs,
                   pinned=pinned, pinned_control=None if pinned is None else eq.control_index,
                   budget=budget, window=_control_window(controls, settings.control_window),
                   rate=max(float(speed.max()) / float(np.max(np.subtract(grid.hi, grid.lo))), 1e-12))
    report = _Progress(progress, t0, method)
    setup = time.perf_counter() - t0 - t_steps

    log = _Log(residuals=[], limit=time_limit, t0=t0,
               can_switch=evaluation == "auto" and _direct_fallback(N, interp.stencil_size))
    V = np.zeros(N)
    policy = np.zeros(N, dtype=np.int64)
    if method == "policy":
        start_policy, nested = None, False
        try:
            if coarse_first:
                start_policy, V0, start = _coarse_start(stage, settings, eq, budget, report)
                nested = start_policy is not None
                if nested:
                    V = V0
                else:
                    start = f"no nested start: {start}"
            if start_policy is None:
                if coarse_first:  # the nested start failed
                    known = _known_policy(f, g, grid, controls, nodes, eq, discount,
                                          initial_policy)
                start_policy, lqr = _initial_policy(known, discount, stage.greedy)
                start = f"{lqr} ({start})" if coarse_first else lqr
        except _OutOfTime:
            log.stop("initial policy", 0, "", "time_limit", np.inf)
            start_policy, start = None, ""
        else:
            if start_policy is None:
                # discount = 0 and no stabilizing policy at hand: the greedy policy of value
                # iteration (finite-horizon values from V = 0) once its residual is WARMUP_TOL.
                V, start_policy, why = _value_iteration(
                    stage, V, policy, max(tol, WARMUP_TOL), caps[1], "warm-up value iteration",
                    report, log)
                start = f"the policy of {log.sweeps} value-iteration sweeps ({start})"
                if why in ("time_limit", "non-finite", "stalled"):
                    start_policy = None
        if start_policy is not None:
            policy = np.asarray(start_policy, dtype=np.int64)
            if pinned is not None:
                policy[pinned] = eq.control_index
            stopped = False
            if nested and interpolation != "linear":
                # Nested start: multilinear policy iteration on this grid's feet first (a
                # monotone scheme, cheap), then the chosen interpolation from its policy.
                before = len(log.stops)
                V, policy, refined = _linear_start(stage, policy, V, solver, tol, caps, report, log)
                start += f", refined by {refined} multilinear steps on this grid"
                stopped = len(log.stops) > before
            if not stopped:
                V, policy = _policy_iteration(stage, policy, V, solver, tol, caps, report, log,
                                              ahead=None if nested else ahead)
        how = (f"policy iteration ({solver} evaluation"
               + (f", {log.products} Krylov products" if solver == "krylov" else "")
               + f") from {start or 'no policy'}: {log.steps} steps")
        if log.switched:
            how += f"; {log.switched}"
        if log.restarts:
            how += (f", {log.restarts} failed evaluations ({log.failure}) repaired by "
                    "value iteration")
        if log.sweeps:
            how += f", {log.sweeps} value-iteration sweeps"
            if log.policy_sweeps:
                how += (f" (modified policy iteration: {log.policy_sweeps} sweeps of their policies"
                        + (", then plain value iteration as they stopped helping" if log.mpi_dropped
                           else "") + ")")
        if log.discounted:
            how += f"; {log.discounted}"
        if log.fallback:
            how += f"; {log.fallback}"
    else:
        V, policy, _ = _value_iteration(stage, V, policy, tol, caps[1], "value iteration",
                                        report, log)
        how = f"value iteration from V = 0: {log.sweeps} sweeps"
    details = _details(common, stage.dt, courant_number, outside,
                       evaluation="direct" if log.switched else solver)
    return _finish(common, stage, V, policy, log, how, details, setup=setup, t_steps=t_steps,
                   report=report, fmax=float(speed.max()))


def _choose_storage(grid, K, m, *, interpolation, evaluation, storage, memory_limit) -> str:
    """"stored" or "recompute" for ``storage``, refusing a grid over ``memory_limit``."""
    need = {s: memory_estimate(grid, K, m, interpolation=interpolation, evaluation=evaluation,
                               storage=s) for s in STORAGES[1:]}
    chosen = storage
    if storage == "auto":
        chosen = "stored" if need["stored"] <= memory_limit else "recompute"
    if need[chosen] <= memory_limit:
        return chosen
    fix = ("pass storage='recompute' (or 'auto')" if storage == "stored"
           and need["recompute"] <= memory_limit else
           "pass a coarser grid, fewer controls or a larger memory_limit")
    raise ValueError(
        f"grid.shape={grid.shape} with {K} controls needs about {need['stored'] / 1e9:.2f} GB "
        f"with stored feet and costs, {need['recompute'] / 1e9:.2f} GB with "
        f"storage='recompute' (memory_limit={memory_limit / 1e9:.2f} GB, storage="
        f"{storage!r}); {fix}"
    )


@dataclass
class _Log:
    """What the iterations did (internal accumulator)."""

    residuals: list
    limit: float | None = None
    t0: float = 0.0
    improve: float = 0.0
    evaluate: float = 0.0
    steps: int = 0  # policy-iteration steps
    sweeps: int = 0  # value-iteration sweeps
    solves: int = 0
    products: int = 0
    per_solve: list = field(default_factory=list)  # Krylov products of each evaluation
    restarts: int = 0
    failure: str = ""  # why the last failed policy evaluation failed
    note: str = ""
    stops: list = field(default_factory=list)  # (phase, status, text) of phases cut short
    stall: str = ""  # why value iteration gave up as stalled
    fallback: str = ""  # a diverging policy iteration restarted from the linear one's policy
    discounted: str = ""  # an improper policy restarted from the discounted problem's policy
    discounts: list = field(default_factory=list)  # the discount rates of those restarts
    can_switch: bool = False  # may a failed Krylov evaluation hand over to sparse LU?
    policy_sweeps: int = 0  # fixed-policy sweeps of modified policy iteration
    mpi_dropped: bool = False  # they made the residual grow: plain value iteration instead
    switched: str = ""  # it did: why and when

    def stop(self, phase: str, count: int, unit: str, status: str, residual: float,
             first: float = np.nan) -> None:
        """Record that ``phase`` stopped early after ``count`` iterations."""
        if status == "max_iterations":
            why = f"max_iterations={count}"
        elif status == "time_limit":
            why = f"time_limit={self.limit:g} s, after {time.perf_counter() - self.t0:.1f} s"
        elif status == "stalled":
            why = f"stalled: {self.stall}"
        else:
            why = "its values became non-finite"
        after = f" after {count} {unit}" if unit else ""
        text = f"{phase} stopped{after} ({why})"
        if np.isfinite(residual):
            text += f" at residual {residual:.1e}"
        if (status in ("max_iterations", "time_limit") and count >= 2 and np.isfinite(first)
                and np.isfinite(residual) and residual > 0.5 * first):
            text += f" (from {first:.1e}: no progress)"
        self.stops.append((phase, status, text))


def _stall_window(beta: float) -> int:
    """Sweeps between two checks of value iteration's progress (see :func:`_value_iteration`).

    Three contraction lengths of the discounted sweep (``beta**W = e**-3``: a contraction
    lowers the residual twenty-fold in that many sweeps), and at least 1000 sweeps (discount
    0: no contraction bound; progress comes from the target set).
    """
    if beta < 1.0:
        return int(min(10**7, max(1000, np.ceil(3.0 / -np.log(beta)))))
    return 1000


def _relative(diff: float, V: np.ndarray, dt: float) -> float:
    return diff / (dt * max(float(np.abs(V).max()), 1e-300))


def _linear_start(stage: _Stage, policy, V, solver, tol, caps, report, log):
    """Policy iteration with multilinear interpolation on the same feet and costs (a monotone
    scheme: its policy iteration converges), from ``policy``: the start of a higher-order
    policy iteration that diverged."""
    linear = dataclasses.replace(stage, interp=Interpolator.on(stage.grid, "linear"))
    steps = log.steps
    V, policy = _policy_iteration(linear, policy, V, solver, tol, caps, report, log)
    return V, policy, log.steps - steps


def _policy_iteration(stage: _Stage, policy, V, solver, tol, caps, report, log, ahead=None):
    """Inexact policy iteration; value-iteration sweeps take over after a failed evaluation.

    Cubic interpolation has negative weights, so its policy iteration is not monotone: it
    can cycle or wander (residuals rising from the first step on; seen on boxes that exclude
    the equilibrium with many feet outside). After :data:`DIVERGE_STEPS` steps without a new
    lowest residual it restarts, once, from the policy of the multilinear policy iteration
    on the same feet (:func:`_linear_start`); if that makes no progress either, value
    iteration (a contraction) finishes from the values of the lowest residual. The message
    says which happened. ``ahead``: the first evaluation's preconditioner (:class:`_Ahead`).
    """
    cap_pi, cap_vi = caps
    if log.switched:
        solver = "direct"
    res, changed, first = np.inf, True, np.nan
    start_policy, start_V = policy.copy(), V.copy()
    best = (np.inf, V, policy, log.steps)  # lowest residual, its values and policy, its step
    phase = "policy iteration"
    precond = None  # the Krylov evaluation's preconditioner, kept while it works
    # Local improvements (stage.window) from the first one on: a full first one cost 2.5x a
    # local one on manufactured-4 (13^4 nodes, 441 controls) for the same steps. A residual
    # <= tol is confirmed over every control.
    full = False
    tighten, last_res = 1.0, np.inf  # the evaluation's target, shrunk while the residual stalls
    try:
        Y, c = stage.columns(policy)
        if ahead is not None and solver == "krylov":
            precond = ahead.preconditioner(Y)
        while True:
            if log.steps >= cap_pi:
                log.stop(phase, log.steps, "steps", "max_iterations", res, first)
                return V, policy
            t = time.perf_counter()
            c_scale = float(np.abs(c).max()) / stage.dt
            # Inexact policy iteration: solve to 1 % of the last residual (at most 1e-3), and
            # to the final tol / 10 once the policy stopped changing.
            # A residual that stalls with an unchanged policy is the evaluation's: tighten it.
            rel = max(0.1 * tol, min(0.01 * res, 1e-3)) if changed else 0.1 * tol
            target = rel * tighten * stage.dt * max(float(np.abs(V).max()), c_scale, 1e-300)
            try:
                V_new, products, note, precond = _evaluate_policy(stage, Y, c, V, solver, target,
                                                                  precond, report)
            except _OutOfTime as exc:
                log.products += getattr(exc, "products", 0)
                raise
            finally:
                log.solves += 1
                log.evaluate += time.perf_counter() - t
            log.products += products
            if solver == "krylov":
                log.per_solve.append(int(products))
            if products > REBUILD_PRODUCTS:
                precond = None
            if V_new is None and stage.beta == 1.0 and len(log.discounts) < len(DISCOUNT_STEPS):
                # An improper policy (discount 0: some nodes never reach the equilibrium, e.g.
                # a snapped LQR law that rounds to u = 0 near an unstable equilibrium). Policy
                # iteration of the problem discounted at a fraction of the box's crossing rate
                # is well posed from any policy; its policy is the next start, at a smaller
                # discount each time one is still improper (value iteration instead would need
                # about one sweep per dt of the time to reach the equilibrium).
                rate = stage.rate * DISCOUNT_STEPS[len(log.discounts)]
                log.discounts.append(rate)
                log.discounted = (f"{note}: restarted from the policy of the problem discounted at "
                                  f"rate {', then '.join(f'{r:.3g}' for r in log.discounts)} "
                                  f"(max|f| / the box's width {stage.rate:.3g} times "
                                  f"{', '.join(f'{r / stage.rate:g}' for r in log.discounts)})")
                report(len(log.residuals), res, phase=phase + ": improper policy, discounted start")
                warm = dataclasses.replace(stage, beta=math.exp(-rate * stage.dt), discount=rate)
                V, policy = _policy_iteration(warm, policy, V, solver, max(tol, WARMUP_TOL), caps,
                                              report, log)
                if log.stops or log.steps >= cap_pi:
                    return V, policy
                precond, full, tighten, last_res, changed = None, True, 1.0, np.inf, True
                res, first = np.inf, np.nan
                best = (np.inf, V, policy, log.steps)
                start_policy, start_V = policy.copy(), V.copy()  # a linear restart starts here
                Y, c = stage.columns(policy)
                continue
            if V_new is None and solver == "krylov" and log.can_switch:
                # GMRES stalls when beta P_pi is nearly singular (beta = exp(-discount dt)
                # close to 1) and the multilinear ILU is a poor match for the policy's
                # interpolation; sparse LU of a grid this small costs seconds.
                log.can_switch = False
                log.switched = (f"{note} after {products} Krylov products at step "
                                f"{log.steps + 1}, sparse LU evaluation from then on")
                report(len(log.residuals), res, phase=phase + ": Krylov failed, sparse LU")
                solver, precond = "direct", None
                continue
            if V_new is None:
                # An improper policy (discount 0: some nodes never reach the equilibrium).
                # Value iteration from the last finite values repairs it.
                log.restarts += 1
                log.failure = note
                last = log.restarts > MAX_RESTARTS
                V, policy, why = _value_iteration(
                    stage, V, policy, tol if last else max(tol, WARMUP_TOL), cap_vi,
                    "repair value iteration", report, log, inner=_inner_sweeps(stage))
                if why in ("time_limit", "non-finite", "stalled") or last or (
                        not why and log.residuals[-1] <= tol):
                    return V, policy
                res = log.residuals[-1] if log.residuals else np.inf
                Y, c = stage.columns(policy)
                continue
            V = V_new
            log.note = note
            log.steps += 1
            t = time.perf_counter()
            # Local improvement (stage.window) unless the last local one changed nothing; a
            # residual <= tol is confirmed over every control.
            window = 0 if full else stage.window
            try:
                qmin, arg, qcur, cols = stage.minimize(V, policy, columns=True, window=window)
                res = _relative(float(np.abs(qmin - V).max()), V, stage.dt)
                if window and res <= tol and np.all(np.isfinite(qmin)):
                    window = 0
                    qmin, arg, qcur, cols = stage.minimize(V, policy, columns=True)
                    res = _relative(float(np.abs(qmin - V).max()), V, stage.dt)
            finally:
                log.improve += time.perf_counter() - t
            if not np.all(np.isfinite(qmin)):
                log.stop(phase, log.steps, "steps", "non-finite", res, first)
                return V, policy
            first = res if np.isnan(first) else first
            log.residuals.append(res)
            report(len(log.residuals), res, phase=phase)
            if res <= tol:
                return V, policy
            if res < best[0]:
                best = (res, V, policy, log.steps)
            elif log.steps - best[3] >= DIVERGE_STEPS:
                text = (f"{stage.interp.kind} policy iteration made no progress in "
                        f"{DIVERGE_STEPS} steps (lowest residual {best[0]:.1e}, last {res:.1e})")
                if stage.interp.kind != "linear" and not log.fallback:
                    report(len(log.residuals), res, phase=phase + ": no progress, linear start")
                    V, policy, steps = _linear_start(stage, start_policy, start_V, solver, tol,
                                                     caps, report, log)
                    log.fallback = (f"{text}; restarted from the policy of multilinear policy "
                                    f"iteration on the same feet ({steps} steps)")
                    if log.stops or log.steps >= cap_pi:
                        return V, policy
                    best = (np.inf, V, policy, log.steps)
                    precond, full, tighten, last_res, changed = None, True, 1.0, np.inf, True
                    res, first = np.inf, np.nan
                    Y, c = stage.columns(policy)
                    continue
                log.fallback = (log.fallback + "; then " if log.fallback else "") + (
                    f"{text}: value iteration from the values of the lowest residual")
                V, policy, _ = _value_iteration(stage, best[1], best[2], tol, cap_vi,
                                                "value iteration after policy iteration", report, log,
                                                inner=_inner_sweeps(stage))
                return V, policy
            # Switch only where strictly better, so ties cannot make the policy cycle.
            better = qmin < qcur - 1e-12 * stage.dt * max(float(np.abs(V).max()), 1e-300)
            changed = bool(np.any(better))
            if not changed and window == 0 and res > 0.5 * last_res:
                tighten = max(1e-6, 0.01 * tighten)
            if window == 0:
                last_res = res
            full = bool(window) and not changed
            policy = np.where(better, arg, policy)
            Y = np.where(better[:, None], cols[0], cols[2])
            c = np.where(better, cols[1], cols[3])
    except _OutOfTime:
        log.stop(phase, log.steps, "steps", "time_limit", res, first)
    return V, policy


#: Fixed-policy sweeps after each greedy sweep when value iteration repairs or finishes a
#: policy iteration (modified policy iteration), with at least MPI_MIN_CONTROLS controls:
#: a greedy sweep costs K of them.
MPI_INNER = 10
MPI_MIN_CONTROLS = 8
#: ... and plain value iteration takes over when the greedy residual exceeds this many times
#: the lowest so far, or when the modified iteration stalls.
MPI_DIVERGE = 2.0


def _inner_sweeps(stage: _Stage) -> int:
    """Fixed-policy sweeps per greedy sweep in the repair and fallback value iterations."""
    return MPI_INNER if stage.controls.shape[0] >= MPI_MIN_CONTROLS else 0


def _value_iteration(stage: _Stage, V, policy, tol, max_sweeps, phase, report, log, inner=0):
    """Sweeps ``V <- T(V)`` until the relative residual per unit time is <= tol.

    ``inner > 0``: modified policy iteration (Puterman and Shin), each greedy sweep followed
    by ``inner`` sweeps ``V <- beta P_pi V + c_pi`` of its policy, each about K times cheaper
    than a greedy sweep over K controls; the residual is the greedy sweep's, and
    ``max_sweeps`` and the stall window count greedy sweeps.

    Returns the values, their greedy policy (``policy`` if no sweep finished) and why it
    stopped early: ``""`` (tol reached), ``"max_iterations"``, ``"time_limit"``,
    ``"stalled"`` (at the rate of the last check window, the smaller of
    :func:`_stall_window` and a twentieth of ``max_sweeps``, tol is beyond ``max_sweeps``) or
    ``"non-finite"``.
    """
    arg = policy
    t = time.perf_counter()
    count, res, first, why = 0, np.inf, np.nan, ""
    saved = None  # (residual, values, policy) of the last greedy sweep before policy sweeps
    # Progress checks at least twenty times within max_sweeps, so that a rate that cannot
    # reach tol within the cap stops the phase early.
    window = min(_stall_window(stage.beta ** (1 + inner)), max(MIN_VALUE_SWEEPS // 4, max_sweeps // 20))
    best = before = np.inf  # best residual so far, and at the start of the window
    try:
        while True:
            if count >= max_sweeps:
                why = "max_iterations"
                break
            if count and count % window == 0:
                # Stalled: at the last window's rate (geometric, which is optimistic for the
                # 1/k decay of values that grow without bound) tol is beyond max_sweeps.
                if np.isfinite(before):
                    rate = np.log(before / best) if best < before else 0.0
                    more = window * np.log(best / tol) / rate if rate > 0 else np.inf
                    if count + more > max_sweeps and inner:
                        # Modified policy iteration that stalls: plain value iteration
                        # instead, with a fresh window (never worse than plain sweeps).
                        inner, log.mpi_dropped, before = 0, True, np.inf
                        window = min(_stall_window(stage.beta),
                                     max(MIN_VALUE_SWEEPS // 4, max_sweeps // 20))
                        continue
                    if count + more > max_sweeps:
                        why = "stalled"
                        log.stall = (
                            f"the best residual went from {before:.2e} to {best:.2e} over the "
                            f"last {window} sweeps; at that rate tol={tol:.1e} needs about "
                            f"{more:.2g} more sweeps, beyond the cap of {max_sweeps}" if rate > 0
                            else f"the best residual stayed at {best:.2e} over the last "
                                 f"{window} sweeps: no progress")
                        break
                before = best
            if inner:
                qmin, arg_new, _, cols = stage.minimize(V, arg, columns=True)
            else:
                qmin, arg_new, _, _ = stage.minimize(V)
            count += 1
            if not np.all(np.isfinite(qmin)):
                why = "non-finite"
                break
            res = _relative(float(np.abs(qmin - V).max()), qmin, stage.dt)
            if inner and saved is not None and res > MPI_DIVERGE * best:
                # The policy sweeps diverge (cubic weights are not monotone: beta P_pi can
                # expand): plain value iteration from the values before the last ones.
                inner, (res, qmin, arg_new) = 0, saved
                log.mpi_dropped = True
            first = res if np.isnan(first) else first
            V, arg = qmin, arg_new
            best = min(best, res)
            log.sweeps += 1
            log.residuals.append(res)
            report(len(log.residuals), res, phase=phase)
            if res <= tol:
                break
            if inner:
                saved = (res, V, arg)
                at, c = stage.interp.at(cols[0]), cols[1]
                for _ in range(inner):
                    V = stage.beta * at(V) + c
                    if stage.pinned is not None:
                        V[stage.pinned] = 0.0
                    log.policy_sweeps += 1
    except _OutOfTime:
        why = "time_limit"
    finally:
        log.improve += time.perf_counter() - t
    if why:
        log.stop(phase, count, "sweeps", why, res, first)
    return V, arg, why


def _result(common, *, values, policy, status, phase, residuals, message, timings,
            details) -> HJBSolution:
    grid, controls = common["grid"], common["controls"].copy()
    values = np.asarray(values, dtype=float).reshape(grid.shape).copy()
    pol = np.asarray(policy, dtype=np.int64).reshape(grid.shape).copy()
    hist = np.asarray(residuals, dtype=float)
    for a in (values, pol, hist, controls):
        a.flags.writeable = False
    eq = common["eq"]
    return HJBSolution(
        values=values, policy=pol, grid=grid, controls=controls, discount=common["discount"],
        equilibrium=None if eq is None else eq.state.copy(), settings=common["settings"],
        converged=status == "converged", status=status, phase=phase, iterations=len(hist),
        residual=float(hist[-1]) if len(hist) else np.inf, residuals=hist, timings=timings,
        message=message, details=details, f=common["f"], g=common["g"],
    )


def _details(common, dt, courant_number, outside, evaluation="", linear_solves=0) -> GridDetails:
    return GridDetails(dt=float(dt), courant=float(courant_number), feet_outside=float(outside),
                       storage=common["storage"], evaluation=evaluation,
                       linear_solves=int(linear_solves))


def _unfinished(common, during, time_limit, *, dt, courant_number, outside, t_steps):
    """The result of a solve whose time limit passed before any iteration: NaN values."""
    total = time.perf_counter() - common["t0"]
    message = (f"not converged: setup stopped while {during} (time_limit={time_limit:g} s, "
               f"after {total:.1f} s); no iteration ran, the values are NaN")
    warnings.warn(message + "; increase time_limit", ConvergenceWarning, stacklevel=3)
    N = common["grid"].size
    return _result(common, values=np.full(N, np.nan), policy=np.full(N, -1),
                   status="time_limit", phase="setup", residuals=[], message=message,
                   timings=Timings(setup=total - t_steps, steps=t_steps, improve=0.0,
                                   evaluate=0.0, total=total),
                   details=_details(common, dt, courant_number, outside))


def _finish(common, stage, V, policy, log, how, details, *, setup, t_steps, report,
            fmax) -> HJBSolution:
    tol = common["settings"].tol
    hist = log.residuals
    residual = float(hist[-1]) if len(hist) else np.inf
    converged = bool(residual <= tol)
    report(len(hist), residual, final=True)
    if converged:
        status, phase = "converged", ""
        message = f"converged: {how}; residual {residual:.2e} <= tol {tol:.1e}"
    else:
        phase, status, text = log.stops[-1] if log.stops else ("", "max_iterations", "")
        earlier = {ph: t for ph, _, t in log.stops[:-1] if ph != phase}  # last of each phase
        message = (f"not converged: {text}; {how}; residual {residual:.2e} > tol {tol:.1e}"
                   + (f"; earlier: {'; '.join(earlier.values())}" if earlier else "")
                   + (f"; {log.note}" if log.note else ""))
        if status in ("non-finite", "stalled") or "no progress" in text:
            message += (f"; dt={stage.dt:.3g} from max|f|={fmax:.3g} on the box: if the "
                        "dynamics blow up in part of the box, shrink it (for a reduced model, "
                        "e.g. a sampled box of reduced coordinates)")
        if log.restarts and details.evaluation == "krylov":
            message += ("; the Krylov evaluation failed: evaluation='direct' solves each "
                        "policy evaluation by sparse LU")
        if not len(hist):
            message += "; no iteration finished, the values are NaN"
        warnings.warn(message + "; increase max_iterations or time_limit, or check the problem",
                      ConvergenceWarning, stacklevel=3)
    if not len(hist):
        V = np.full(stage.grid.size, np.nan)
    total = time.perf_counter() - common["t0"]
    return _result(common, values=V, policy=policy, status=status, phase=phase,
                   residuals=hist, message=message,
                   timings=Timings(setup=setup, steps=t_steps, improve=log.improve,
                                   evaluate=log.evaluate, total=total),
                   details=dataclasses.replace(details, linear_solves=log.solves,
                                               krylov_products=tuple(log.per_solve)))
