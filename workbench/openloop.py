"""Open-loop optimal control of the full model with CasADi ``Opti`` and Ipopt (validation).

The discounted finite-horizon problem

    minimize  int_0^T g(y, u) exp(-lambda t) dt   s.t.  y' = f(y, u),  y(0) = x0,
              lo <= u <= hi,  u piecewise constant on ``intervals`` equal intervals,

is transcribed by direct collocation (Radau IIA, L-stable, so the stiff diffusion sets no
step restriction; PAPER.md section 5) and solved with Ipopt. Its optimal cost is a lower bound
for the cost of every feedback whose control is piecewise constant on the same intervals
(or on a refinement that the optimizer could also represent), up to the transcription error.
To compare like with like, the optimal control is re-simulated with the same stiff
integrator and trapezoidal rule as any feedback (:func:`problems.simulate`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

import problems

__all__ = ["OpenLoopResult", "open_loop_optimum", "HESSIANS"]

HESSIANS = ("limited-memory", "exact")


@dataclass(frozen=True, eq=False)
class OpenLoopResult:
    """An open-loop optimum.

    Attributes
    ----------
    t : ndarray, shape (intervals + 1,)
        Control interval boundaries.
    u : ndarray, shape (intervals, m)
        Optimal control, constant on ``[t[k], t[k+1])``.
    cost : float
        Cost of ``u`` re-simulated with ``problems.simulate(method='radau', hold=...)`` and the
        trapezoidal rule on the grid of spacing ``dt`` (comparable with feedback costs).
    objective : float
        Ipopt's optimal objective (collocation quadrature).
    trajectory : problems.Trajectory
        The re-simulation.
    success : bool
    status : str
        Ipopt's return status.
    iterations : int
    solve_time : float
        Seconds in Ipopt.
    message : str
    """

    t: np.ndarray
    u: np.ndarray
    cost: float
    objective: float
    trajectory: problems.Trajectory
    success: bool
    status: str
    iterations: int
    solve_time: float
    message: str

    def control(self, t: float) -> np.ndarray:
        """The optimal control at time ``t`` (piecewise constant), shape (m,)."""
        return _piecewise_constant(self.u, self.t[-1], t)


def _piecewise_constant(u: np.ndarray, T: float, t: float) -> np.ndarray:
    # Interval index with a tolerance, so t = k T / N in floating point picks interval k.
    k = int(np.floor(t * len(u) / T + 1e-9))
    return u[min(max(k, 0), len(u) - 1)]


def _radau_coefficients(degree: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Collocation nodes (with 0), derivative matrix C and quadrature weights B."""
    tau = np.append(0.0, ca.collocation_points(degree, "radau"))
    C = np.zeros((degree + 1, degree + 1))
    B = np.zeros(degree + 1)
    for j in range(degree + 1):
        basis = np.poly1d([1.0])
        for r in range(degree + 1):
            if r != j:
                basis *= np.poly1d([1.0, -tau[r]]) / (tau[j] - tau[r])
        dbasis = np.polyder(basis)
        C[j] = [dbasis(tau[r]) for r in range(degree + 1)]
        B[j] = np.polyint(basis)(1.0)
    return tau, C, B


def open_loop_optimum(
    problem: problems.Problem,
    x0: np.ndarray,
    T: float = 5.0,
    *,
    intervals: int = 100,
    elements: int = 1,
    degree: int = 3,
    initial_guess: problems.Trajectory | None = None,
    dt: float = 1e-2,
    tol: float = 1e-8,
    max_iter: int = 500,
    hessian: str = "limited-memory",
) -> OpenLoopResult:
    """Solve the discounted open-loop optimal control problem of ``problem`` on ``[0, T]``.

    Parameters
    ----------
    problem : problems.Problem
        Its ``control_bounds`` bound the control (as for the HJB control set).
    x0 : array_like, shape (n,)
    T : float
        Horizon.
    intervals : int
        Number of equal control intervals (the control is constant on each).
    elements : int
        Collocation elements per control interval.
    degree : int
        Radau collocation degree (order ``2 degree - 1``).
    initial_guess : problems.Trajectory, optional
        A trajectory (typically the LQR closed loop) whose states and controls start Ipopt;
        default: the uncontrolled run.
    dt : float
        Output grid of the re-simulation (a divisor of ``T / intervals``).
    tol, max_iter : float, int
        Ipopt's tolerance (also its constraint-violation tolerance) and iteration limit.
    hessian : {'limited-memory', 'exact'}
        Ipopt's Hessian. A cost of a spatial integral (``(c'y)^2``) has a dense ``n x n``
        state Hessian at every collocation point, and the exact-Hessian KKT solves then
        dominate. Measured with one element per interval: Burgers, n = 61, 500 intervals,
        x02: exact 151 s (11 iterations), limited-memory 40 s (13), same optimum to 1e-8;
        the README's problem, n = 40, 200 intervals: exact 13 s, limited-memory 8 s. (With
        two elements per interval the latter took 255 s and ended at Ipopt's acceptable
        level, hence ``elements=1``.)

    Returns
    -------
    OpenLoopResult
        Ipopt's output is silenced; its status and iteration count are in the result.
    """
    x0 = np.asarray(x0, dtype=float).reshape(-1)
    if x0.shape != (problem.n,):
        raise ValueError(f"x0 must have shape ({problem.n},), got shape {x0.shape}")
    for name, value in (("intervals", intervals), ("elements", elements), ("degree", degree)):
        if not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError(f"{name}={value!r} must be a positive int")
    if hessian not in HESSIANS:
        raise ValueError(f"hessian must be one of {list(HESSIANS)}, got {hessian!r}")
    n, m = problem.n, problem.m
    lo, hi = problem.control_bounds
    E = intervals * elements
    h = T / E
    tau, C, B = _radau_coefficients(degree)
    f, g = problem.functions.f, problem.functions.g

    opti = ca.Opti()
    X0 = opti.variable(n, E + 1)  # element start states
    Xc = opti.variable(n, E * degree)  # collocation states, element-major
    U = opti.variable(m, intervals)
    # control of each element: U @ kron(I, 1') repeats each interval's control
    U_el = U @ ca.DM(np.kron(np.eye(intervals), np.ones((1, elements))))
    U_col = U_el @ ca.DM(np.kron(np.eye(E), np.ones((1, degree))))
    F = f.map(E * degree)(Xc, U_col)
    G = g.map(E * degree)(Xc, U_col)
    t_col = (np.arange(E)[:, None] + tau[None, 1:]) * h  # (E, degree)
    weights = (h * B[1:] * np.exp(-problem.discount * t_col)).reshape(1, -1)
    objective = ca.mtimes(G, ca.DM(weights).T)
    for j in range(1, degree + 1):
        lhs = C[0, j] * X0[:, :E]
        for r in range(1, degree + 1):
            lhs = lhs + C[r, j] * Xc[:, r - 1 :: degree]
        opti.subject_to(lhs == h * F[:, j - 1 :: degree])
    opti.subject_to(X0[:, 1:] == Xc[:, degree - 1 :: degree])  # Radau: end = last node
    opti.subject_to(X0[:, 0] == x0)
    for i in range(m):
        if np.isfinite(lo[i]):
            opti.subject_to(U[i, :] >= lo[i])
        if np.isfinite(hi[i]):
            opti.subject_to(U[i, :] <= hi[i])
    opti.minimize(objective)

    guess = initial_guess or problems.simulate(problem, x0, T, method="radau", dt=dt)
    t_el = h * np.arange(E + 1)
    interp = lambda times, arr: np.stack([np.interp(times, guess.t, arr[:, k]) for k in range(arr.shape[1])])
    opti.set_initial(X0, interp(t_el, guess.y))
    opti.set_initial(Xc, interp(t_col.ravel(), guess.y))
    t_int = (T / intervals) * (np.arange(intervals) + 0.5)
    opti.set_initial(U, np.clip(interp(t_int, guess.u), lo[:, None], hi[:, None]))
    ipopt = {"print_level": 0, "sb": "yes", "tol": tol, "max_iter": max_iter,
             "constr_viol_tol": tol}
    if hessian == "limited-memory":
        ipopt["hessian_approximation"] = "limited-memory"
    opti.solver("ipopt", {"print_time": False, "expand": True}, ipopt)
    start = time.perf_counter()
    try:
        sol = opti.solve()
        stats = sol.stats()
        u_opt = np.asarray(sol.value(U), dtype=float).reshape(m, intervals).T
        obj = float(sol.value(objective))
    except RuntimeError:
        stats = opti.stats()
        u_opt = np.asarray(opti.debug.value(U), dtype=float).reshape(m, intervals).T
        obj = float(opti.debug.value(objective))
    solve_time = time.perf_counter() - start
    status = str(stats.get("return_status", "unknown"))
    success = bool(stats.get("success", False))
    t_nodes = (T / intervals) * np.arange(intervals + 1)
    trajectory = problems.simulate(
        problem, x0, T, control=lambda t: _piecewise_constant(u_opt, T, t), method="radau",
        dt=dt, hold=T / intervals,
    )
    return OpenLoopResult(
        t=t_nodes, u=u_opt, cost=trajectory.cost, objective=obj, trajectory=trajectory,
        success=success, status=status, iterations=int(stats.get("iter_count", -1)),
        solve_time=solve_time,
        message=f"Ipopt: {status} after {stats.get('iter_count', '?')} iterations",
    )
