"""Semi-Lagrangian value and policy iteration for the discounted infinite-horizon HJB.

The scheme (PAPER.md, section 1) on the nodes x_i of a :class:`~hjb.grid.Grid` reads

    V_i = min_k { beta I[V](y_ik) + c_ik },   beta = exp(-lambda dt),

with the feet y_ik and running costs c_ik of one step from x_i with control u_k
(:mod:`hjb.stepping`) and the interpolant I (:mod:`hjb.interpolation`).
"""

from __future__ import annotations

import sys
import time
import warnings
from dataclasses import dataclass
from typing import Callable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from numpy.typing import ArrayLike

from .controls import as_control_set, snap
from .grid import Grid
from .interpolation import INTERPOLATIONS, Interpolator
from .linearize import Equilibrium, find_equilibrium_control, linearize, lqr_gain
from .result import ConvergenceWarning, HJBSolution, Timings
from .stepping import PAIRS_PER_CHUNK, SCHEMES, call_f, call_g, steps, velocities

__all__ = ["solve", "memory_estimate", "default_dt", "METHODS", "EVALUATIONS"]

METHODS = ("policy", "value")
EVALUATIONS = ("auto", "direct", "krylov")

# Policy evaluation by sparse LU up to this many matrix entries (N width**l); beyond, the
# fill-in in 3-D/4-D makes matrix-free BiCGSTAB far cheaper.
DIRECT_MAX_NONZEROS = 20_000
# Residual at which value iteration hands over to policy iteration when discount = 0 and
# no LQR policy is available.
WARMUP_TOL = 1e-2
# Failed policy evaluations repaired by value iteration before value iteration finishes.
MAX_RESTARTS = 3
_MAX_ITERATIONS = {"policy": 100, "value": 100_000}
_PROGRESS_AFTER = 2.0  # seconds before the first progress line
_PROGRESS_EVERY = 2.0


@dataclass(frozen=True)
class _Problem:
    f: Callable
    g: Callable
    grid: Grid
    controls: np.ndarray
    interp: Interpolator
    feet: np.ndarray  # (N, K, l)
    costs: np.ndarray  # (N, K)
    beta: float
    dt: float
    pinned: int | None  # node where V = 0 is imposed (discount = 0)
    pinned_control: int | None
    nodes: np.ndarray  # (N, l)


class _Progress:
    def __init__(self, enabled: bool, t0: float, method: str):
        self.enabled, self.t0, self.method = enabled, t0, method
        self.last = -np.inf

    def __call__(self, iteration: int, residual: float, *, final: bool = False) -> None:
        if not self.enabled:
            return
        now = time.perf_counter() - self.t0
        if now < _PROGRESS_AFTER or (now - self.last < _PROGRESS_EVERY and not final):
            return
        if final and self.last == -np.inf:
            return
        self.last = now
        print(f"hjb.solve[{self.method}]: iteration {iteration}, residual {residual:.3e}, "
              f"elapsed {now:.1f} s", file=sys.stderr, flush=True)


def memory_estimate(grid: Grid, n_controls: int, n_inputs: int, *, interpolation: str = "cubic",
                    evaluation: str = "auto") -> int:
    """Bytes :func:`solve` allocates for this grid and control set (an upper estimate).

    Dominated by the feet and running costs of all node-control pairs, ``N K (l + 1) 8``
    bytes (the interpolation weights are never stored: the fused kernel recomputes them).
    Plus one chunk of pairs for the calls of f and g, work vectors, and for the direct
    policy evaluation the sparse matrix (``N width**l`` entries) and an allowance of 10x
    its size for the LU factors. The interpreter and libraries (~150 MB) are not counted.
    """
    N, l = grid.size, grid.ndim
    width = {"linear": 2, "cubic": 4}[interpolation]
    stage = N * n_controls * (l + 1) * 8
    chunk = PAIRS_PER_CHUNK * (10 * l + 2 * n_inputs + 4) * 8
    vectors = 80 * N * 8  # values, policy, Q, BiCGSTAB and GMRES(60) work vectors
    nnz = N * width**l
    direct = evaluation == "direct" or (evaluation == "auto" and nnz <= DIRECT_MAX_NONZEROS)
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


def _check_choice(name: str, value, choices: tuple) -> str:
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")
    return value


def _check_positive(name: str, value, *, allow_zero: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    v = float(value)
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name}={value!r} must be finite and {bound}")
    return v


def _resolve_equilibrium(f, g, grid, controls, equilibrium, discount, f_scale, g_scale):
    """The zero-cost equilibrium: required (and a grid node) for discount = 0."""
    explicit = equilibrium is not None
    x = np.zeros(grid.ndim) if not explicit else np.asarray(equilibrium, dtype=float).reshape(-1)
    if x.size != grid.ndim or not np.all(np.isfinite(x)):
        raise ValueError(
            f"equilibrium must be a finite state of shape ({grid.ndim},), got {np.shape(equilibrium)}"
        )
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


def _initial_policy(f, g, grid, controls, nodes, eq, discount, initial_policy, prob_costs):
    """Control index per node to start policy iteration with, and a note for the message.

    Order: the given ``initial_policy``; the LQR policy of the linearization at the
    equilibrium; for discount > 0 the greedy policy. For discount = 0 without an LQR policy,
    returns ``(None, reason)`` and the caller warms up with value iteration.
    """
    if initial_policy is not None:
        U = np.asarray(initial_policy(nodes), dtype=float)
        if U.ndim == 1 and controls.shape[1] == 1:
            U = U[:, None]
        if U.shape != (nodes.shape[0], controls.shape[1]) or not np.all(np.isfinite(U)):
            raise ValueError(
                f"initial_policy(X) must return finite controls of shape "
                f"({nodes.shape[0]}, {controls.shape[1]}) for X of shape {nodes.shape}, got {U.shape}"
            )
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
    if discount > 0:
        return np.argmin(prob_costs, axis=1), f"the greedy policy argmin_u g ({reason})"
    return None, reason


def _evaluate_policy(prob: _Problem, policy: np.ndarray, V0: np.ndarray, solver: str,
                     target: float) -> tuple[np.ndarray | None, int, str]:
    """Solve ``V = beta P_pi V + c_pi`` (V pinned to 0 at the equilibrium for discount 0).

    ``"direct"``: sparse LU of ``I - beta P_pi``. ``"krylov"``: BiCGSTAB from ``V0``,
    matrix-free (``P_pi V`` is the interpolant at the policy's feet), to a 2-norm of the
    linear residual ``<= target`` (which bounds its sup norm); GMRES(60) takes over if
    BiCGSTAB stops early. Returns the values (None if the system is singular or the solve
    diverged: an improper policy for discount 0), the Krylov products and a note.
    """
    N = prob.grid.size
    rows = np.arange(N)
    Y = prob.feet[rows, policy]
    c = prob.costs[rows, policy].copy()
    fixed = [] if prob.pinned is None else [prob.pinned]
    if prob.beta == 1.0:
        # Nodes the policy keeps in place: zero cost means another equilibrium (V = 0 there);
        # positive cost means the policy is improper (infinite value), so the system is
        # singular and inconsistent.
        stay = np.flatnonzero(np.all(Y == prob.nodes, axis=1))
        if np.any(c[stay] > 0):
            return None, 0, f"improper policy: {int(np.sum(c[stay] > 0))} nodes stay put at positive cost"
        fixed = np.union1d(fixed, stay).astype(np.int64)
    e = np.asarray(fixed, dtype=np.int64)
    c[e] = 0.0
    if solver == "direct":
        P = prob.interp.matrix(Y)
        for i in e:
            P.data[P.indptr[i]:P.indptr[i + 1]] = 0.0
        M = (sp.identity(N, format="csc") - prob.beta * P).tocsc()
        with warnings.catch_warnings():
            warnings.simplefilter("error", spla.MatrixRankWarning)
            try:
                V = spla.spsolve(M, c)
            except (spla.MatrixRankWarning, RuntimeError):
                return None, 0, "singular policy evaluation"
        return (V, 0, "") if np.all(np.isfinite(V)) else (None, 0, "singular policy evaluation")
    interp_at = prob.interp.at(Y)
    beta = prob.beta
    count = [0]

    def matvec(v):
        v = np.asarray(v).reshape(-1)
        count[0] += 1
        out = v - beta * interp_at(v)
        out[e] = v[e]
        return out

    op = spla.LinearOperator((N, N), matvec=matvec, dtype=float)
    r0 = float(np.linalg.norm(c - matvec(V0)))
    V, info = spla.bicgstab(op, c, x0=V0, rtol=0.0, atol=target, maxiter=1000)
    if info != 0 and np.all(np.isfinite(V)):
        V, info = spla.gmres(op, c, x0=V, rtol=0.0, atol=target, restart=60, maxiter=5)
    if not np.all(np.isfinite(V)):
        return None, count[0], "policy evaluation diverged"
    if info != 0:
        r = float(np.linalg.norm(c - matvec(V)))
        if r > 0.1 * r0:  # no progress: singular and inconsistent, i.e. an improper policy
            return None, count[0], "policy evaluation made no progress"
        return V, count[0], f"the Krylov solver missed its target after {count[0]} products"
    return V, count[0], ""


def solve(
    f: Callable[[np.ndarray, np.ndarray], np.ndarray],
    g: Callable[[np.ndarray, np.ndarray], np.ndarray],
    grid: Grid,
    controls: ArrayLike,
    *,
    discount: float = 0.0,
    method: str = "policy",
    interpolation: str = "cubic",
    scheme: str = "heun",
    dt: float | None = None,
    courant: float = 0.5,
    tol: float = 1e-6,
    max_iterations: int | None = None,
    evaluation: str = "auto",
    equilibrium: ArrayLike | None = None,
    initial_policy: Callable[[np.ndarray], np.ndarray] | None = None,
    progress: bool = True,
    memory_limit: float = 6e9,
) -> HJBSolution:
    """Solve the discounted infinite-horizon HJB on a grid by the semi-Lagrangian scheme.

    Finds V on the nodes with ``V_i = min_k { exp(-discount dt) I[V](y_ik) + c_ik }``
    (PAPER.md, section 1), where y_ik and c_ik are the foot and running cost of one step
    of length dt from node x_i with control u_k.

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
        nodes and controls (:func:`default_dt`).
    courant : float, default 0.5
        Courant number of the default time step (ignored if ``dt`` is given). 0.5 was
        measured 3-4x more accurate than 1 where the O(dt**2) error dominates (the paper's
        linear example) at the same cost, and within 10 % elsewhere
        (``benchmarks/bench_hjb.py --study``).
    tol : float, default 1e-6
        Stop when the relative Bellman residual per unit time
        ``max|T(V) - V| / (dt max|V|)`` is at most ``tol``. With discount lambda > 0 it
        bounds the relative error of the discrete fixed point by about ``tol / lambda``.
    max_iterations : int, optional
        Default 100 policy iterations or 100000 value-iteration sweeps.
    evaluation : {"auto", "direct", "krylov"}, default "auto"
        Policy evaluation: sparse LU (``"direct"``), or matrix-free BiCGSTAB from the
        previous values (``"krylov"``), solved to 1 % of the current residual (inexact
        policy iteration). ``"auto"``: LU while the matrix has at most
        ``DIRECT_MAX_NONZEROS`` entries (``N 4**l`` for cubic), else Krylov.
    equilibrium : array_like, shape (l,), optional
        Zero-cost equilibrium state. Default: the origin, used when it is one. It gives the
        initial policy (LQR of a central-difference linearization of f and quadratic model
        of g there, for the ARE shifted by ``discount / 2``, snapped to the control set)
        and, for ``discount = 0``, the node where V = 0 is imposed.
    initial_policy : callable, optional
        ``initial_policy(X) -> U`` of shape (n, m), snapped to the nearest control; replaces
        the LQR policy. For ``discount = 0`` it must stabilize the equilibrium.
        Without an LQR policy: for ``discount > 0`` the greedy ``argmin_u g(x, u)``; for
        ``discount = 0`` the greedy policy of value iteration from V = 0 once its residual
        is below ``WARMUP_TOL``.
    progress : bool, default True
        Print iteration, residual and elapsed time to stderr during solves longer than 2 s.
    memory_limit : float, default 6e9
        Bytes; grids whose :func:`memory_estimate` exceeds it are refused before allocating.

    Returns
    -------
    HJBSolution
        Values on the grid, the policy, convergence diagnostics and timings;
        ``sol.value(X)``, ``sol.gradient(X)`` and ``sol.feedback(X)`` evaluate them.

    Raises
    ------
    ValueError, TypeError
        For invalid arguments, f or g returning the wrong shape or non-finite values, or a
        grid over ``memory_limit``.

    Warns
    -----
    ConvergenceWarning
        If the tolerance is not met within ``max_iterations`` (``sol.converged`` is False).
    """
    t0 = time.perf_counter()
    if not callable(f) or not callable(g):
        raise TypeError(f"f and g must be callables (X, U) -> array, got {type(f).__name__} "
                        f"and {type(g).__name__}")
    if not isinstance(grid, Grid):
        raise TypeError(f"grid must be an hjb.Grid (use hjb.Grid.uniform(lo, hi, shape)), got "
                        f"{type(grid).__name__}")
    controls = as_control_set(controls)
    discount = _check_positive("discount", discount, allow_zero=True)
    method = _check_choice("method", method, METHODS)
    interpolation = _check_choice("interpolation", interpolation, INTERPOLATIONS)
    scheme = _check_choice("scheme", scheme, SCHEMES)
    evaluation = _check_choice("evaluation", evaluation, EVALUATIONS)
    courant = _check_positive("courant", courant)
    tol = _check_positive("tol", tol)
    memory_limit = _check_positive("memory_limit", memory_limit)
    if dt is not None:
        dt = _check_positive("dt", dt)
    if max_iterations is None:
        max_iterations = _MAX_ITERATIONS[method]
    if isinstance(max_iterations, bool) or not isinstance(max_iterations, (int, np.integer)) \
            or max_iterations < 1:
        raise ValueError(f"max_iterations={max_iterations!r} must be an int >= 1")
    if initial_policy is not None and not callable(initial_policy):
        raise TypeError(f"initial_policy must be a callable X -> U, got {type(initial_policy).__name__}")
    interp = Interpolator.on(grid, interpolation)
    N = grid.size
    K, m = controls.shape

    need = memory_estimate(grid, K, m, interpolation=interpolation,
                           evaluation=evaluation if method == "policy" else "krylov")
    if need > memory_limit:
        raise ValueError(
            f"grid.shape={grid.shape} with {K} controls needs about {need / 1e9:.2f} GB "
            f"(memory_limit={memory_limit / 1e9:.2f} GB); pass a coarser grid, fewer controls "
            "or a larger memory_limit"
        )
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

    t_steps = time.perf_counter()
    F, speed = velocities(f, nodes, controls)
    if dt is None:
        dt = default_dt(speed, grid.spacing, courant)
    beta = float(np.exp(-discount * dt))
    feet, costs = steps(f, g, nodes, controls, grid, dt=dt, discount=discount, scheme=scheme,
                        velocities=F)
    del F
    t_steps = time.perf_counter() - t_steps

    pinned = eq.node if (eq is not None and discount == 0) else None
    prob = _Problem(f=f, g=g, grid=grid, controls=controls, interp=interp, feet=feet,
                    costs=costs, beta=beta, dt=dt, pinned=pinned,
                    pinned_control=None if pinned is None else eq.control_index, nodes=nodes)
    report = _Progress(progress, t0, method)
    setup = time.perf_counter() - t0 - t_steps

    log = _Log(residuals=[])
    solver = ""
    if method == "policy":
        policy, start = _initial_policy(f, g, grid, controls, nodes, eq, discount,
                                        initial_policy, costs)
        V = np.zeros(N)
        if policy is None:
            # discount = 0 and no stabilizing policy at hand: the greedy policy of value
            # iteration (finite-horizon values from V = 0) once its residual is WARMUP_TOL.
            V, policy = _value_iteration(prob, V, max(tol, WARMUP_TOL),
                                         _MAX_ITERATIONS["value"], report, log)
            start = f"the policy of {log.sweeps} value-iteration sweeps ({start})"
        if pinned is not None:
            policy[pinned] = eq.control_index
        solver = evaluation if evaluation != "auto" else (
            "direct" if N * interp.stencil_size <= DIRECT_MAX_NONZEROS else "krylov")
        V, policy = _policy_iteration(prob, policy, V, solver, tol, max_iterations, report, log)
        how = (f"policy iteration ({solver} evaluation"
               + (f", {log.products} Krylov products" if solver == "krylov" else "")
               + f") from {start}: {log.steps} steps")
        if log.restarts:
            how += (f", {log.restarts} failed evaluations ({log.failure}) repaired by "
                    "value iteration")
        if log.sweeps:
            how += f", {log.sweeps} value-iteration sweeps"
    else:
        V, policy = _value_iteration(prob, np.zeros(N), tol, max_iterations, report, log)
        how = f"value iteration from V = 0: {log.sweeps} sweeps"
    hist = log.residuals
    residual = float(hist[-1]) if len(hist) else np.inf
    converged = residual <= tol
    iterations = len(hist)
    report(iterations, residual, final=True)
    if converged:
        message = f"converged: {how}; residual {residual:.2e} <= tol {tol:.1e}"
    else:
        message = (f"not converged: {how}; residual {residual:.2e} > tol {tol:.1e}"
                   + (f"; {log.note}" if log.note else ""))
        warnings.warn(message + "; increase max_iterations or check the problem",
                      ConvergenceWarning, stacklevel=2)
    t_imp, t_eval, n_solves = log.improve, log.evaluate, log.solves
    total = time.perf_counter() - t0
    values = np.asarray(V, dtype=float).reshape(grid.shape).copy()
    pol = np.asarray(policy, dtype=np.int64).reshape(grid.shape).copy()
    values.flags.writeable = False
    pol.flags.writeable = False
    hist_a = np.asarray(hist, dtype=float)
    hist_a.flags.writeable = False
    controls = controls.copy()
    controls.flags.writeable = False
    return HJBSolution(
        values=values, policy=pol, grid=grid, controls=controls, converged=converged,
        iterations=iterations, residual=residual, residuals=hist_a,
        timings=Timings(setup=setup, steps=t_steps, improve=t_imp, evaluate=t_eval, total=total),
        message=message, method=method, dt=dt, discount=discount, interpolation=interpolation,
        scheme=scheme, equilibrium=None if eq is None else eq.state.copy(),
        linear_solves=n_solves, evaluation=solver, tol=tol, f=f, g=g,
    )


def _improve(prob: _Problem, V: np.ndarray, policy: np.ndarray | None):
    qmin, arg, qcur = prob.interp.min_over_controls(V, prob.feet, prob.costs, prob.beta,
                                                    current=policy)
    if prob.pinned is not None:
        qmin[prob.pinned] = 0.0
        qcur[prob.pinned] = 0.0
        arg[prob.pinned] = prob.pinned_control
    return qmin, arg, qcur


def _relative(diff: float, V: np.ndarray, dt: float) -> float:
    return diff / (dt * max(float(np.abs(V).max()), 1e-300))


@dataclass
class _Log:
    """What the iterations did (internal accumulator)."""

    residuals: list
    improve: float = 0.0
    evaluate: float = 0.0
    steps: int = 0  # policy-iteration steps
    sweeps: int = 0  # value-iteration sweeps
    solves: int = 0
    products: int = 0
    restarts: int = 0
    failure: str = ""  # why the last failed policy evaluation failed
    note: str = ""


def _policy_iteration(prob, policy, V, solver, tol, max_iterations, report, log):
    """Inexact policy iteration; value-iteration sweeps take over after a failed evaluation."""
    N = prob.grid.size
    res, changed = np.inf, True
    while log.steps < max_iterations:
        t = time.perf_counter()
        c_scale = float(np.abs(prob.costs[np.arange(N), policy]).max()) / prob.dt
        # Inexact policy iteration: solve to 1 % of the last residual (at most 1e-3), and
        # to the final tol / 10 once the policy stopped changing.
        rel = max(0.1 * tol, min(0.01 * res, 1e-3)) if changed else 0.1 * tol
        target = rel * prob.dt * max(float(np.abs(V).max()), c_scale, 1e-300)
        V_new, products, note = _evaluate_policy(prob, policy, V, solver, target)
        log.solves += 1
        log.products += products
        log.evaluate += time.perf_counter() - t
        if V_new is None:
            # An improper policy (discount 0: some nodes never reach the equilibrium).
            # Value iteration from the last finite values repairs it.
            log.restarts += 1
            log.failure = note
            last = log.restarts > MAX_RESTARTS
            V, policy = _value_iteration(prob, V, tol if last else max(tol, WARMUP_TOL),
                                         _MAX_ITERATIONS["value"], report, log)
            if last or log.residuals[-1] <= tol:
                return V, policy
            res = log.residuals[-1]
            continue
        V = V_new
        log.note = note
        log.steps += 1
        t = time.perf_counter()
        qmin, arg, qcur = _improve(prob, V, policy)
        log.improve += time.perf_counter() - t
        res = _relative(float(np.abs(qmin - V).max()), V, prob.dt)
        log.residuals.append(res)
        report(len(log.residuals), res)
        if res <= tol:
            break
        # Switch only where strictly better, so ties cannot make the policy cycle.
        better = qmin < qcur - 1e-12 * prob.dt * max(float(np.abs(V).max()), 1e-300)
        changed = bool(np.any(better))
        policy = np.where(better, arg, policy)
    return V, policy


def _value_iteration(prob, V, tol, max_sweeps, report, log):
    """Sweeps ``V <- T(V)`` until the relative residual per unit time is <= tol."""
    arg = np.zeros(prob.grid.size, dtype=np.int64)
    t = time.perf_counter()
    for _ in range(max_sweeps):
        qmin, arg, _ = _improve(prob, V, None)
        res = _relative(float(np.abs(qmin - V).max()), qmin, prob.dt)
        V = qmin
        log.sweeps += 1
        log.residuals.append(res)
        report(len(log.residuals), res)
        if res <= tol:
            break
    log.improve += time.perf_counter() - t
    return V, arg
