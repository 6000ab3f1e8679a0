"""Simulation of a problem under open-loop or feedback control, discounted cost, adjoint.

Two integrators:

* ``'euler'``: explicit Euler on the uniform grid ``t_k = k dt``, as in the paper. Before
  stepping, ``dt`` is checked against the stability limit of the linearization (see
  :func:`euler_stability_limit`).
* ``'radau'`` / ``'bdf'``: SciPy's stiff integrators with the AD Jacobian ``f_y``, tolerances
  ``rtol``/``atol``, output on the grid ``t_k = k dt``. Use these for cost evaluation. A
  discontinuous feedback (an HJB feedback over a discrete control set) should be applied with
  a zero-order hold, ``hold=tau``: the control is sampled every ``tau`` and held constant.

The cost ``int_0^T g(y, u) exp(-discount t) dt`` is the trapezoidal rule on the output grid.
Where the control is piecewise constant (explicit Euler, or a hold), each segment
``[t_k, t_{k+1}]`` is integrated with the control held there, ``g(y_k, u_k)`` and
``g(y_{k+1}, u_k)`` at its ends, so the jumps of ``u`` cost no accuracy.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.integrate
import scipy.linalg
import scipy.sparse.linalg

from .problem import Problem

__all__ = [
    "Trajectory",
    "Adjoint",
    "simulate",
    "adjoint",
    "discounted_cost",
    "euler_stability_limit",
    "SIMULATION_METHODS",
    "StabilityWarning",
]

SIMULATION_METHODS = ("euler", "radau", "bdf")


class StabilityWarning(UserWarning):
    """Explicit Euler runs with a step at or near its stability limit."""


@dataclass(frozen=True, eq=False)
class Trajectory:
    """A simulated trajectory on the grid ``t``.

    Attributes
    ----------
    t : ndarray, shape (K,)
    y : ndarray, shape (K, n)
    u : ndarray, shape (K, m)
        Control at ``t[k]``; if ``piecewise``, the value held on ``[t[k], t[k+1])``.
    z : ndarray, shape (K, p)
    running_cost : ndarray, shape (K,)
        ``g(y_k, u_k)`` (undiscounted).
    cost : float
        Discounted cost by the trapezoidal rule (segment-wise if ``piecewise``).
    piecewise : bool
        True if the control is piecewise constant on the output grid (Euler, or a hold).
    discount : float
    method : str
    dt : float
    status : int
        0 success; the integrator's failure code otherwise.
    message : str
    nfev : int
        Right-hand-side evaluations.
    elapsed : float
        Wall time in seconds.
    """

    t: np.ndarray
    y: np.ndarray
    u: np.ndarray
    z: np.ndarray
    running_cost: np.ndarray
    cost: float
    piecewise: bool
    discount: float
    method: str
    dt: float
    status: int
    message: str
    nfev: int
    elapsed: float

    @property
    def success(self) -> bool:
        """True if the integrator reached ``T``."""
        return self.status == 0


def discounted_cost(t: np.ndarray, running_cost: np.ndarray, discount: float) -> float:
    """Trapezoidal rule for ``int g(t) exp(-discount t) dt`` on the grid ``t`` (shape (K,))."""
    t = np.asarray(t, dtype=float)
    return float(np.trapezoid(np.asarray(running_cost) * np.exp(-discount * t), t))


def _held_cost(problem: Problem, t: np.ndarray, y: np.ndarray, u: np.ndarray) -> float:
    """Segment-wise trapezoid with ``u[k]`` held on ``[t_k, t_{k+1}]``."""
    decay = np.exp(-problem.discount * t)
    left = problem.g(y[:-1], u[:-1]) * decay[:-1]
    right = problem.g(y[1:], u[:-1]) * decay[1:]
    return float(np.sum(0.5 * np.diff(t) * (left + right)))


def euler_stability_limit(A: np.ndarray) -> float:
    """Largest ``dt`` with ``|1 + dt mu| <= 1`` for every stable eigenvalue ``mu`` of ``A``.

    Explicit Euler on ``y' = Ay`` is stable iff ``dt <= -2 Re(mu) / |mu|^2`` for each
    eigenvalue with ``Re(mu) < 0``. Eigenvalues with ``Re(mu) >= 0`` grow in the exact flow too
    and set no limit. Dense eigenvalues up to n = 2000, an ARPACK estimate of the extreme
    eigenvalue beyond.

    Parameters
    ----------
    A : ndarray, shape (n, n)

    Returns
    -------
    float
        ``inf`` if no eigenvalue has a negative real part.
    """
    A = np.asarray(A, dtype=float)
    if A.shape[0] <= 2000:
        mu = scipy.linalg.eigvals(A)
    else:
        mu = scipy.sparse.linalg.eigs(A, k=6, which="LM", return_eigenvectors=False)
    mu = mu[mu.real < -1e-14 * max(1.0, np.abs(mu).max())]
    if mu.size == 0:
        return float("inf")
    return float(np.min(-2.0 * mu.real / np.abs(mu) ** 2))


def _control_of(problem: Problem, control, feedback) -> tuple[Callable, bool]:
    if control is not None and feedback is not None:
        raise ValueError("pass either control=u(t) or feedback=u(y), not both")
    m = problem.m

    def checked(value, what):
        v = np.asarray(value, dtype=float).reshape(-1)
        if v.shape != (m,):
            raise ValueError(f"{what} must return shape ({m},), got shape {np.shape(value)}")
        return v

    if feedback is not None:
        if not callable(feedback):
            raise TypeError(f"feedback must be a callable y -> u, got {type(feedback).__name__}")
        return (lambda t, y: checked(feedback(y), "feedback")), True
    if control is None:
        u_star = problem.set_point[1]
        return (lambda t, y: u_star), False
    if callable(control):
        return (lambda t, y: checked(control(t), "control")), False
    u_const = checked(control, "control")
    return (lambda t, y: u_const), False


def simulate(
    problem: Problem,
    x0: np.ndarray,
    T: float,
    *,
    control: Callable[[float], np.ndarray] | np.ndarray | float | None = None,
    feedback: Callable[[np.ndarray], np.ndarray] | None = None,
    method: str = "euler",
    dt: float = 1e-3,
    hold: float | None = None,
    rtol: float = 1e-8,
    atol: float = 1e-10,
    check_stability: bool = True,
) -> Trajectory:
    """Simulate ``y' = f(y, u)``, ``y(0) = x0`` on ``[0, T]``.

    Parameters
    ----------
    problem : Problem
    x0 : array_like, shape (n,)
    T : float
        Final time, ``T > 0``.
    control : callable ``t -> (m,)``, array_like (m,) or float, optional
        Open-loop input; default the set point control ``u*``.
    feedback : callable ``y -> (m,)``, optional
        State feedback ``u(y)`` (exclusive with ``control``).
    method : {'euler', 'radau', 'bdf'}
        Explicit Euler (the paper's scheme) or a stiff SciPy integrator with the AD Jacobian.
    dt : float
        Euler step, and the output grid spacing for all methods (``T`` is rounded to a
        multiple of ``dt``).
    hold : float, optional
        Zero-order hold period for ``'radau'``/``'bdf'``: the control is sampled at multiples
        of ``hold`` (a multiple of ``dt``) and held constant in between. Use it for
        discontinuous feedback. Default: the control is evaluated continuously.
    rtol, atol : float
        Tolerances of the stiff integrators.
    check_stability : bool
        For ``'euler'``: raise if ``dt`` exceeds the stability limit of the linearization at
        the set point (warn within 5 % below it).

    Returns
    -------
    Trajectory

    Raises
    ------
    ValueError
        Bad shapes, ``dt`` beyond the explicit stability limit.
    FloatingPointError
        The states became non-finite (the run is never handed on with NaNs).
    """
    if method not in SIMULATION_METHODS:
        raise ValueError(f"method must be one of {list(SIMULATION_METHODS)}, got {method!r}")
    x0 = np.asarray(x0, dtype=float).reshape(-1) if np.size(x0) == problem.n else np.asarray(x0)
    if x0.shape != (problem.n,):
        raise ValueError(f"x0 must have shape ({problem.n},), got shape {np.shape(x0)}")
    T, dt = float(T), float(dt)
    if not (np.isfinite(T) and T > 0):
        raise ValueError(f"T={T} must be positive and finite")
    if not (np.isfinite(dt) and 0 < dt <= T):
        raise ValueError(f"dt={dt} must be positive and at most T={T}")
    steps = max(1, int(round(T / dt)))
    t = dt * np.arange(steps + 1)
    u_of, is_feedback = _control_of(problem, control, feedback)
    start = time.perf_counter()
    if method == "euler":
        if hold is not None:
            raise ValueError("hold applies to 'radau'/'bdf'; explicit Euler holds u over each step")
        if check_stability:
            _check_euler_step(problem, dt)
        y, u, nfev = _euler(problem, x0, t, u_of)
        status, message = 0, "explicit Euler reached T"
    else:
        y, u, nfev, status, message = _stiff(
            problem, x0, t, u_of, method=method, hold=hold, rtol=rtol, atol=atol
        )
    if not np.all(np.isfinite(y)):
        bad = int(np.argmax(~np.all(np.isfinite(y), axis=1)))
        raise FloatingPointError(
            f"{method} produced non-finite states at t={t[bad]:.4g} (dt={dt}); "
            f"reduce dt or use method='radau'"
        )
    running = problem.g(y, u)
    z = problem.h(y) if problem.p else np.zeros((len(t), 0))
    piecewise = method == "euler" or hold is not None
    cost = _held_cost(problem, t, y, u) if piecewise else discounted_cost(t, running, problem.discount)
    return Trajectory(
        t=t, y=y, u=u, z=z, running_cost=running, cost=cost, piecewise=piecewise,
        discount=problem.discount,
        method=method, dt=dt, status=status, message=message, nfev=nfev,
        elapsed=time.perf_counter() - start,
    )


def _check_euler_step(problem: Problem, dt: float) -> None:
    limit = euler_stability_limit(problem.linearize().A)
    if dt > limit:
        raise ValueError(
            f"dt={dt:.4g} exceeds explicit Euler's stability limit {limit:.4g} for this problem "
            f"(from the linearization at the set point); pass dt <= {limit:.3g} or "
            f"method='radau'"
        )
    if dt > 0.95 * limit:
        warnings.warn(
            f"dt={dt:.4g} is within 5 % of explicit Euler's stability limit {limit:.4g}",
            StabilityWarning,
            stacklevel=3,
        )


def _euler(problem: Problem, x0: np.ndarray, t: np.ndarray, u_of) -> tuple:
    f = problem.functions.f
    K = len(t)
    y = np.empty((K, problem.n))
    u = np.empty((K, problem.m))
    y[0] = x0
    for k in range(K - 1):
        u[k] = u_of(t[k], y[k])
        y[k + 1] = y[k] + (t[k + 1] - t[k]) * np.asarray(f(y[k], u[k])).reshape(-1)
        if not np.all(np.isfinite(y[k + 1])):
            y[k + 1 :] = np.nan
            u[k + 1 :] = np.nan
            return y, u, k + 1
    u[-1] = u_of(t[-1], y[-1])
    return y, u, K - 1


def _stiff(problem, x0, t, u_of, *, method, hold, rtol, atol):
    fn = problem.functions
    ivp_method = {"radau": "Radau", "bdf": "BDF"}[method]
    nfev = 0
    if hold is None:

        def rhs(s, y):
            return np.asarray(fn.f(y, u_of(s, y))).reshape(-1)

        def jac(s, y):
            return np.asarray(fn.f_y(y, u_of(s, y)))

        sol = scipy.integrate.solve_ivp(
            rhs, (t[0], t[-1]), x0, method=ivp_method, t_eval=t, jac=jac, rtol=rtol, atol=atol
        )
        y = np.full((len(t), problem.n), np.nan)
        y[: sol.y.shape[1]] = sol.y.T
        u = np.array([u_of(s, yk) for s, yk in zip(t, y)]) if sol.status == 0 else np.full((len(t), problem.m), np.nan)
        return y, u, sol.nfev, sol.status, sol.message

    hold = float(hold)
    dt = t[1] - t[0]
    per = int(round(hold / dt))
    if per < 1 or abs(per * dt - hold) > 1e-9 * hold:
        raise ValueError(f"hold={hold} must be a positive multiple of dt={dt}")
    y = np.empty((len(t), problem.n))
    u = np.empty((len(t), problem.m))
    y[0] = x0
    status, message = 0, "reached T"
    for k0 in range(0, len(t) - 1, per):
        k1 = min(k0 + per, len(t) - 1)
        uk = u_of(t[k0], y[k0])
        u[k0:k1] = uk
        sol = scipy.integrate.solve_ivp(
            lambda s, yy: np.asarray(fn.f(yy, uk)).reshape(-1),
            (t[k0], t[k1]), y[k0], method=ivp_method, t_eval=t[k0 : k1 + 1],
            jac=lambda s, yy: np.asarray(fn.f_y(yy, uk)), rtol=rtol, atol=atol,
        )
        nfev += sol.nfev
        if sol.status != 0 or sol.y.shape[1] != k1 - k0 + 1:
            y[k0 + 1 :] = np.nan
            u[k0:] = np.nan
            return y, u, nfev, sol.status or -1, f"failed at t={t[k0]:.4g}: {sol.message}"
        y[k0 + 1 : k1 + 1] = sol.y.T[1:]
    u[-1] = u_of(t[-1], y[-1])
    return y, u, nfev, status, message


@dataclass(frozen=True, eq=False)
class Adjoint:
    """Adjoint state along a trajectory.

    Attributes
    ----------
    t : ndarray, shape (K,)
    p : ndarray, shape (K, n)
        ``p[0]`` is the gradient of the trajectory's discounted cost with respect to ``x0``.
    method : str
        ``'discrete'`` (exact adjoint of explicit Euler and the trapezoidal cost) or the
        stiff integrator used for the continuous adjoint.
    """

    t: np.ndarray
    p: np.ndarray
    method: str

    @property
    def gradient(self) -> np.ndarray:
        """``dJ/dx0``, shape (n,)."""
        return self.p[0]


def adjoint(problem: Problem, trajectory: Trajectory, *, rtol: float = 1e-8, atol: float = 1e-10) -> Adjoint:
    """Solve the adjoint ``-p' = f_y(y, u)' p + exp(-discount t) g_y(y, u)``, ``p(T) = 0``.

    The controls ``u`` of the trajectory are held fixed (open loop), so ``p(0)`` is the
    gradient of the cost with respect to the initial state. For an explicit Euler trajectory
    the exact discrete adjoint is returned: with ``s_k`` the derivative of the segment-wise
    trapezoidal cost with respect to ``y_k``, ``p_K = s_K`` and
    ``p_k = (I + dt f_y(y_k, u_k))' p_{k+1} + s_k``, a consistent discretization of the
    continuous adjoint that gives the gradient of the *discrete* cost to rounding. For a stiff-integrator trajectory the continuous adjoint
    is integrated backward with the state interpolated linearly between output points.
    The paper writes the adjoint without the discount factor (its linear example has
    ``discount = 0``, where the two agree).

    Parameters
    ----------
    problem : Problem
    trajectory : Trajectory
        From :func:`simulate` with this problem.

    Returns
    -------
    Adjoint
    """
    y, u, t = trajectory.y, trajectory.u, trajectory.t
    if y.shape[1] != problem.n:
        raise ValueError(
            f"trajectory has states of size {y.shape[1]}, the problem has n={problem.n}"
        )
    lam = problem.discount
    vjp = problem.functions.f_y_vjp  # f_y' p by reverse mode: O(n) memory, no Jacobians kept
    gy = np.atleast_2d(problem.g_y(y, u))  # (K, n)
    if trajectory.method == "euler":
        dts = np.diff(t)
        decay = np.exp(-lam * t)
        # source s_k: g(y_k, u_k) ends segment k on the left, g(y_k, u_{k-1}) segment k-1
        s = np.zeros_like(y)
        s[:-1] += (0.5 * dts * decay[:-1])[:, None] * gy[:-1]
        s[1:] += (0.5 * dts * decay[1:])[:, None] * np.atleast_2d(problem.g_y(y[1:], u[:-1]))
        p = np.empty_like(y)
        p[-1] = s[-1]
        for k in range(len(t) - 2, -1, -1):
            p[k] = p[k + 1] + dts[k] * np.asarray(vjp(y[k], u[k], p[k + 1])).reshape(-1) + s[k]
        return Adjoint(t=t, p=p, method="discrete")

    def interp(arr, s):
        k = int(np.clip(np.searchsorted(t, s) - 1, 0, len(t) - 2))
        w = (s - t[k]) / (t[k + 1] - t[k])
        return (1 - w) * arr[k] + w * arr[k + 1]

    f_y = problem.functions.f_y
    ivp_method = {"radau": "Radau", "bdf": "BDF"}[trajectory.method]
    # In reversed time s = T - t: dp/ds = f_y' p + exp(-lam t) g_y.
    T = t[-1]
    # the state and control are interpolated linearly between output points
    sol = scipy.integrate.solve_ivp(
        lambda s, p: np.asarray(vjp(interp(y, T - s), interp(u, T - s), p)).reshape(-1)
        + np.exp(-lam * (T - s)) * interp(gy, T - s),
        (0.0, T), np.zeros(problem.n), method=ivp_method, t_eval=(T - t)[::-1],
        jac=lambda s, p: np.asarray(f_y(interp(y, T - s), interp(u, T - s))).T, rtol=rtol, atol=atol,
    )
    if sol.status != 0:
        raise RuntimeError(f"adjoint integration failed: {sol.message}")
    return Adjoint(t=t, p=sol.y.T[::-1].copy(), method=trajectory.method)
