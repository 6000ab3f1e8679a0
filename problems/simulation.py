"""Simulation of a problem under open-loop or feedback control, discounted cost, adjoint.

Integrators (``method``):

* ``'euler'``: explicit Euler on the uniform grid ``t_k = k dt``, as in the paper. Before
  stepping, ``dt`` is checked against the stability limit of the linearization (see
  :func:`euler_stability_limit`).
* ``'radau'``: Radau IIA of order 5 with error control (``rtol``, ``atol``) and the sparse AD
  Jacobian ``f_y``, output on the grid ``t_k = k dt``. With a zero-order hold
  (``hold=tau``: the control is sampled every ``tau`` and held, the way to apply a
  discontinuous feedback such as an HJB feedback over a discrete control set), one
  integrator (:class:`problems.integrators.HeldRadau`) is set up for the whole run and steps
  every hold interval without restarting: step size, Jacobian and LU factors carry over.
  The same integrator runs a constant or open-loop control ``u(t)`` (evaluated at its
  stages). A feedback ``u(y)`` applied continuously (no hold) goes to SciPy's ``Radau``.
  From :data:`problems.splitting.SPLIT_MIN_N` states on it evaluates an SX right-hand side
  as sparse ``A y + B u + c`` plus its nonlinear summands
  (:class:`problems.splitting.AffineSplit`, the same ``f`` to rounding; built once per
  problem content, :func:`problems.splitting.split_of`), and it runs with
  one BLAS thread (its BLAS calls are small; a threaded BLAS only spins on busy cores).
* ``'bdf'``: SciPy's variable-order BDF with the same Jacobian. A multistep method must
  restart after every jump of the control, so with a hold it restarts on every interval
  (slower; use ``'radau'`` for held loops).

A problem with a mass matrix M (``M y' = f(y, u)``, ``Problem(mass=M)``): ``'radau'`` runs
:class:`problems.integrators.HeldRadau` with M (any SPD M; a continuous feedback is then
evaluated at the stage states). Explicit Euler and SciPy's ``'bdf'`` take a *diagonal* M
exactly (``y' = M^{-1} f``; so does SciPy's Radau for a continuous feedback) and refuse any
other with a ``ValueError`` naming ``mass``: explicit Euler would need a solve with M per step
and is never run with a lumped M behind the user's back (lump the mass yourself, e.g.
``problems.fem`` with ``lumped=True``, to run it).

Jacobians are ``scipy.sparse`` (SuperLU) above
:data:`problems.integrators.DENSE_MAX` states and dense below, never formed as dense
matrices at large ``n``. Memory is linear in ``n``: the trajectory (``8 K n`` bytes for
``K`` output points) plus the LU factors.

The cost ``int_0^T g(y, u) exp(-discount t) dt`` is the trapezoidal rule on the output grid.
Where the control is piecewise constant (explicit Euler, a hold, or a constant control), each
segment ``[t_k, t_{k+1}]`` is integrated with the control held there, ``g(y_k, u_k)`` and
``g(y_{k+1}, u_k)`` at its ends, so the jumps of ``u`` cost no accuracy.

Runs never hand on non-finite numbers: non-finite inputs (``x0``, a control or feedback
value) raise ``ValueError`` naming the input; a run whose states become non-finite or exceed
:data:`BLOWUP` in magnitude raises ``FloatingPointError`` with the reason (an unstable
explicit step, or the integrator's own message). Each :class:`Trajectory` records the
problem that made it (name and :func:`problem_fingerprint`), and :func:`adjoint` refuses a
trajectory of another problem.
"""

from __future__ import annotations

import hashlib
import time
import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import scipy.integrate
import scipy.linalg
import scipy.sparse
import scipy.sparse.linalg

from .container import check_choice, one_blas_thread, real_array, real_number
from .integrators import DENSE_MAX, FastCall, HeldRadau, SparseJacobian
from .problem import Problem, mass_diagonal, mass_solver, real_array
from .splitting import SPLIT_MIN_N, split_of

__all__ = [
    "Trajectory",
    "Adjoint",
    "simulate",
    "adjoint",
    "discounted_cost",
    "euler_stability_limit",
    "problem_fingerprint",
    "euler_step_limit",
    "tolerances",
    "SCALE_MIN_N",
    "SIMULATION_METHODS",
    "StabilityWarning",
    "BLOWUP",
]

SIMULATION_METHODS = {
    "euler": "explicit Euler (refuses a step beyond its stability limit)",
    "radau": "Radau IIA (order 5), AD Jacobian; sparse LU for large n",
    "bdf": "BDF (orders 1-5), AD Jacobian",
}

#: States or costs beyond this magnitude count as a blow-up: a cubic term of such a state
#: is within a factor 1e8 of float64 overflow, so the numbers no longer mean anything.
BLOWUP = 1e100

_IVP_NAMES = {"radau": "Radau", "bdf": "BDF"}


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
        True if the control is piecewise constant on the output grid (Euler, a hold, or a
        constant control).
    discount : float
    method : str
    dt : float
    status : int
        0 success (a failed run raises instead).
    message : str
        What the integrator did (steps, factorizations).
    nfev : int
        Right-hand-side evaluations.
    elapsed : float
        Wall time in seconds.
    problem_name : str
        ``problem.name`` of the problem simulated.
    fingerprint : str
        :func:`problem_fingerprint` of that problem.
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
    problem_name: str
    fingerprint: str

    @property
    def success(self) -> bool:
        """True if the integrator reached ``T``."""
        return self.status == 0


def problem_fingerprint(problem: Problem) -> str:
    """A short hash identifying the problem's dynamics, cost and output.

    The compiled ``f``, ``g`` and ``h`` evaluated at one fixed pseudo-random point (seeded),
    together with ``n, m, p`` and the discount, hashed with SHA-256. Two problems built
    the same way get the same fingerprint; problems that differ in ``f``, ``g``, ``h`` or the
    discount almost surely do not. One evaluation of each function, so it stays cheap at any
    ``n`` (serializing the functions would take seconds at n = 10^4).

    Returns
    -------
    str
        16 hexadecimal digits.
    """
    rng = np.random.default_rng(20261214)
    y = rng.uniform(-0.5, 0.5, problem.n)
    u = rng.uniform(-0.5, 0.5, problem.m)
    fn = problem.functions
    parts = [
        np.array([problem.n, problem.m, problem.p, problem.discount], dtype=float),
        np.asarray(fn.f(y, u), dtype=float),
        np.asarray(fn.g(y, u), dtype=float),
        np.asarray(fn.h(y), dtype=float),
    ]
    if problem.mass is not None:  # M y' = f: the same f with another M is another problem
        parts.append(np.asarray(problem.mass @ y, dtype=float))
    sha = hashlib.sha256()
    for a in parts:
        sha.update(np.ascontiguousarray(a, dtype=float).tobytes())
    return sha.hexdigest()[:16]


def discounted_cost(t: np.ndarray, running_cost: np.ndarray, discount: float) -> float:
    """Trapezoidal rule for ``int g(t) exp(-discount t) dt`` on the grid ``t`` (shape (K,))."""
    t = np.asarray(t, dtype=float)
    return float(np.trapezoid(np.asarray(running_cost) * np.exp(-discount * t), t))


def _rows(fn, *arrays: np.ndarray, chunk: int = 256) -> np.ndarray:
    """``fn`` at the rows of ``arrays`` (each (K, .)): returns (K, nnz of fn's output).

    ``fn.map(chunk)`` through the buffer interface, ``ceil(K / chunk)`` calls; a map over
    all ``K`` rows costs far more to build and call for long trajectories, and so does a
    wide one: ``chunk`` is capped at ``2^16`` input entries per call (building ``g.map(256)``
    at n = 10^5 took 1.4 CPU s, one call of it 0.3 s; ``g`` itself 0.3 ms). The values are
    those of ``fn`` row by row whatever the chunk.
    """
    K = arrays[0].shape[0]
    width_in = sum(a.shape[1] for a in arrays)
    chunk = max(1, min(chunk, K, 2**16 // max(1, width_in)))
    call = FastCall(fn.map(chunk) if chunk > 1 else fn)
    width = fn.nnz_out(0)
    out = np.empty((K, width))
    pads = [np.zeros((chunk, a.shape[1])) for a in arrays]
    for s in range(0, K, chunk):
        e = min(s + chunk, K)
        for pad, a in zip(pads, arrays):
            pad[: e - s] = a[s:e]
        out[s:e] = call(*pads).reshape(chunk, width)[: e - s]
    return out


def _held_cost(problem: Problem, t: np.ndarray, y: np.ndarray, u: np.ndarray) -> float:
    """Segment-wise trapezoid with ``u[k]`` held on ``[t_k, t_{k+1}]``."""
    decay = np.exp(-problem.discount * t)
    g = problem.functions.g
    left = _rows(g, y[:-1], u[:-1])[:, 0] * decay[:-1]
    right = _rows(g, y[1:], u[:-1])[:, 0] * decay[1:]
    return float(np.sum(0.5 * np.diff(t) * (left + right)))


def euler_stability_limit(A) -> float:
    """Largest ``dt`` with ``|1 + dt mu| <= 1`` for every stable eigenvalue ``mu`` of ``A``.

    Explicit Euler on ``y' = Ay`` is stable iff ``dt <= -2 Re(mu) / |mu|^2`` for each
    eigenvalue with ``Re(mu) < 0``. Eigenvalues with ``Re(mu) >= 0`` grow in the exact flow too
    and set no limit. All eigenvalues (dense) up to n = 300; beyond, ARPACK's six eigenvalues
    of largest magnitude (relative tolerance 1e-6), which set the limit of diffusion-dominated
    operators. A sparse ``A`` is never densified above n = 300.

    Parameters
    ----------
    A : ndarray or scipy.sparse matrix, shape (n, n)

    Returns
    -------
    float
        ``inf`` if no eigenvalue has a negative real part.
    """
    sparse = scipy.sparse.issparse(A)
    if not sparse:
        A = np.asarray(A, dtype=float)
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ValueError(f"A must be a square matrix, got shape {A.shape}")
    n = A.shape[0]
    if n <= 300:
        mu = scipy.linalg.eigvals(A.toarray() if sparse else A)
    else:
        try:
            mu = scipy.sparse.linalg.eigs(A, k=6, which="LM", return_eigenvectors=False, tol=1e-6)
        except scipy.sparse.linalg.ArpackNoConvergence as exc:  # use what converged
            mu = exc.eigenvalues
            if mu.size == 0:
                raise RuntimeError(
                    "ARPACK found no eigenvalue of A for explicit Euler's stability limit; "
                    "pass check_stability=False and a small dt, or use method='radau'"
                ) from None
    mu = mu[mu.real < -1e-14 * max(1.0, np.abs(mu).max())]
    if mu.size == 0:
        return float("inf")
    return float(np.min(-2.0 * mu.real / np.abs(mu) ** 2))


def euler_step_limit(problem: Problem) -> float:
    """Explicit Euler's stability limit for ``problem``: :func:`euler_stability_limit` of
    ``f_y`` at the set point (a ``scipy.sparse`` matrix above
    :data:`problems.integrators.DENSE_MAX` states, never densified)."""
    J = problem.functions.f_y(*problem.set_point)
    J = J.sparse() if problem.n > DENSE_MAX else J.full()
    if problem.mass is not None:  # y' = M^{-1} f for a diagonal M
        d = mass_diagonal(problem)
        if d is None:
            raise ValueError(f"problem {problem.name!r} has a non-diagonal mass: explicit Euler "
                             "does not apply to it (pass method='radau')")
        J = scipy.sparse.diags(1.0 / d) @ J if scipy.sparse.issparse(J) else J / d[:, None]
    return euler_stability_limit(J)


def _time(name: str, value: object) -> float:
    """``value`` (a horizon or step) as a float; TypeError naming ``name`` for a complex,
    boolean or non-numeric value (``float`` would say only "argument must be ... a real number")."""
    if isinstance(value, (bool, np.bool_, str, bytes)) or np.iscomplexobj(value):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    try:
        return float(value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}") from None


def _control_of(problem: Problem, control, feedback) -> tuple[Callable, str]:
    """``u_of(t, y)`` with checks of shape and finiteness, and the control's kind:
    ``'constant'``, ``'open-loop'`` (``u(t)``) or ``'feedback'``."""
    if control is not None and feedback is not None:
        raise ValueError("pass either control=u(t) or feedback=u(y), not both")
    m = problem.m

    def checked(value, what, t, y):
        if np.iscomplexobj(value):  # NumPy would drop the imaginary part with a ComplexWarning
            raise TypeError(f"{what} returned a complex control {np.asarray(value).tolist()} at "
                            f"t={t:.6g}; the {what} must return real numbers")
        v = np.asarray(value, dtype=float).reshape(-1)
        if v.shape != (m,):
            raise ValueError(f"{what} must return shape ({m},), got shape {np.shape(value)}")
        if not np.all(np.isfinite(v)):
            if not np.all(np.isfinite(y)):
                raise FloatingPointError(
                    f"the integrator evaluated the {what} at a non-finite state at t={t:.6g}"
                )
            where = " (the state there is finite)" if what == "feedback" else ""
            raise ValueError(
                f"{what} returned a non-finite control {v} at t={t:.6g}{where}; fix the "
                f"{what} or the range it is evaluated on"
            )
        return v

    if feedback is not None:
        if not callable(feedback):
            raise TypeError(f"feedback must be a callable y -> u, got {type(feedback).__name__}")
        return (lambda t, y: checked(feedback(y), "feedback", t, y)), "feedback"
    if callable(control):
        return (lambda t, y: checked(control(t), "control", t, y)), "open-loop"
    if control is None:
        u_const = np.array(problem.set_point[1])
    else:
        u_const = real_array("control", control, shape=f" of shape ({m},)").reshape(-1)
        if u_const.shape != (m,):
            raise ValueError(f"control must have shape ({m},), got shape {np.shape(control)}")
        if not np.all(np.isfinite(u_const)):
            raise ValueError(f"control={u_const} is not finite; pass a finite constant control")
    return (lambda t, y: u_const), "constant"


#: State dimension from which :func:`simulate`'s default tolerances are the loose ones of
#: :func:`tolerances` (``rtol=1e-5, atol=1e-7``).
SCALE_MIN_N = 2000


def tolerances(n: int, *, rtol: float | None = None, atol: float | None = None) -> tuple[float, float]:
    """:func:`simulate`'s local error tolerances ``(rtol, atol)`` for ``n`` states.

    ``rtol`` defaults to 1e-8 below :data:`SCALE_MIN_N` states and 1e-5 from there; ``atol``
    to ``rtol / 100``. Given values are checked (positive and finite) and passed through.
    """
    rtol = real_number("rtol", rtol, optional=True)
    atol = real_number("atol", atol, optional=True)
    if rtol is None:
        rtol = 1e-8 if n < SCALE_MIN_N else 1e-5
    return float(rtol), float(rtol / 100 if atol is None else atol)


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
    rtol: float | None = None,
    atol: float | None = None,
    check_stability: bool = True,
    memory_limit: float = 6e9,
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
        Explicit Euler (the paper's scheme), Radau IIA (order 5; one integrator for a whole
        held, constant or open-loop run) or SciPy's BDF; the implicit ones use the sparse AD
        Jacobian. See the module docstring.
    dt : float
        Euler step, and the output grid spacing for all methods (``T`` is rounded to a
        multiple of ``dt``).
    hold : float, optional
        Zero-order hold period for ``'radau'``/``'bdf'``: the control is sampled at multiples
        of ``hold`` (a multiple of ``dt``) and held constant in between. Use it for
        discontinuous feedback. Default: the control is evaluated continuously.
    rtol, atol : float, optional
        Local error tolerances of the implicit integrators. Defaults (:func:`tolerances`):
        ``rtol=1e-8, atol=1e-10`` below ``SCALE_MIN_N`` (2000) states, ``rtol=1e-5,
        atol=1e-7`` from there; ``atol`` defaults to ``rtol / 100`` where only ``rtol`` is
        given. The small-n defaults keep the paper's closed loops (Burgers n = 61) to about
        1e-13 of a tight reference; looser ones move those costs (rtol 1e-6: 1e-9, rtol
        1e-5: 2e-8 there). At scale the cost of a held loop is insensitive to the local
        tolerance far beyond it: ``rtol=1e-5`` takes a third to a quarter of the steps and
        kept the costs of ``benchmarks/bench_simulate.py --parts scale`` (n = 10^4, 12 033,
        10^5) within 1e-9 of their references (see ``benchmarks/README.md``). Pass tighter
        ones where a state trajectory itself must be accurate beyond about 1e-5.
    check_stability : bool
        For ``'euler'``: raise if ``dt`` exceeds the stability limit of the linearization at
        the set point (warn within 5 % below it). Without the check, a run whose states grow
        by more than 1e6 (relative to ``max(1, |x0|)``) with ``dt`` beyond the limit still
        raises ``FloatingPointError``: that growth is the step's instability.
    memory_limit : float, default 6e9
        Bytes; a trajectory (``T / dt + 1`` time points) beyond it is refused before
        allocating.

    Returns
    -------
    Trajectory

    Raises
    ------
    ValueError
        Bad shapes; non-finite ``x0``, control or feedback value; ``dt`` beyond the explicit
        stability limit.
    FloatingPointError
        The run blew up: states non-finite or beyond :data:`BLOWUP` (with explicit Euler the
        message says whether ``dt`` exceeds the stability limit), or the implicit integrator
        failed (its reason is passed on). A run is never handed on with such numbers.
    """
    check_choice("method", method, SIMULATION_METHODS)
    rtol, atol = tolerances(problem.n, rtol=rtol, atol=atol)
    x0 = real_array("x0", x0)
    x0 = x0.reshape(-1) if x0.size == problem.n else x0
    if x0.shape != (problem.n,):
        raise ValueError(f"x0 must have shape ({problem.n},), got shape {np.shape(x0)}")
    if not np.all(np.isfinite(x0)):
        bad = np.flatnonzero(~np.isfinite(x0))
        raise ValueError(
            f"x0 has non-finite entries at indices {bad[:5].tolist()}"
            f"{' ...' if bad.size > 5 else ''} ({x0[bad[0]]}); pass a finite initial state"
        )
    T, dt = _time("T", T), _time("dt", dt)
    if not (np.isfinite(T) and T > 0):
        raise ValueError(f"T={T} must be positive and finite")
    if not (np.isfinite(dt) and 0 < dt <= T):
        raise ValueError(f"dt={dt} must be positive and at most T={T}")
    steps = max(1, int(round(T / dt)))
    need = 8.0 * (steps + 1) * (problem.n + problem.m + problem.p + 1)  # t, y, u, z
    if not need <= memory_limit:
        raise ValueError(
            f"T={T:g} with dt={dt:g} is {steps + 1:,} time points of {problem.n} states: the "
            f"trajectory needs about {need / 1e9:.3g} GB (memory_limit={memory_limit / 1e9:.3g} GB); "
            "pass a shorter T, a larger dt or a larger memory_limit")
    t = dt * np.arange(steps + 1)
    u_of, kind = _control_of(problem, control, feedback)
    per = None
    if hold is not None:
        if method == "euler":
            raise ValueError("hold applies to 'radau'/'bdf'; explicit Euler holds u over each step")
        hold = float(hold)
        per = int(round(hold / dt))
        if per < 1 or abs(per * dt - hold) > 1e-9 * hold:
            raise ValueError(f"hold={hold} must be a positive multiple of dt={dt}")
    _check_mass_method(problem, method)
    start = time.perf_counter()
    fingerprint = problem_fingerprint(problem)
    if method == "euler":
        if check_stability:
            _check_euler_step(problem, dt)
        y, u, nfev, status, message = _euler(problem, x0, t, u_of)
        if status == 0 and not check_stability:
            status, message = _unchecked_growth(problem, x0, t, y)
        piecewise = True
    elif method == "radau" and (per is not None or kind != "feedback"):
        y, u, nfev, status, message = _held_radau(
            problem, x0, t, u_of, per=per or steps, rtol=rtol, atol=atol,
            open_loop=per is None and kind == "open-loop", fingerprint=fingerprint,
        )
        piecewise = per is not None or kind == "constant"
    elif method == "radau" and mass_diagonal(problem) is None:  # a feedback with M
        y, u, nfev, status, message = _held_radau(
            problem, x0, t, u_of, per=steps, rtol=rtol, atol=atol, open_loop=False,
            feedback=True, fingerprint=fingerprint,
        )
        piecewise = False
    elif per is not None:
        y, u, nfev, status, message = _restarted(
            problem, x0, t, u_of, method=method, per=per, rtol=rtol, atol=atol
        )
        piecewise = True
    else:
        y, u, nfev, status, message = _continuous(
            problem, x0, t, u_of, method=method, rtol=rtol, atol=atol
        )
        piecewise = kind == "constant"
    if status != 0:
        raise FloatingPointError(message)
    running = _rows(problem.functions.g, y, u)[:, 0]
    z = _rows(problem.functions.h, y) if problem.p else np.zeros((len(t), 0))
    cost = _held_cost(problem, t, y, u) if piecewise else discounted_cost(t, running, problem.discount)
    if not (np.isfinite(cost) and abs(cost) <= BLOWUP):
        why = (_euler_reason(problem, dt) if method == "euler" else
               "the running cost g is not finite or huge along the run")
        raise FloatingPointError(
            f"{method}: the cost {cost:.3g} overflows (beyond {BLOWUP:.0e}); {why}"
        )
    return Trajectory(
        t=t, y=y, u=u, z=z, running_cost=running, cost=cost, piecewise=piecewise,
        discount=problem.discount, method=method, dt=dt, status=status, message=message,
        nfev=nfev, elapsed=time.perf_counter() - start, problem_name=problem.name,
        fingerprint=fingerprint,
    )


def _check_mass_method(problem: Problem, method: str) -> None:
    """ValueError if the integrator cannot take the problem's mass matrix (see the module
    docstring): only HeldRadau takes a non-diagonal M."""
    if problem.mass is None or method == "radau" or mass_diagonal(problem) is not None:
        return
    what = ("explicit Euler refuses a non-diagonal mass matrix (each step would need a solve "
            "with M; it does not lump M silently)" if method == "euler" else
            f"method={method!r} runs SciPy's BDF, which takes no mass matrix")
    raise ValueError(f"problem {problem.name!r} has a non-diagonal mass (M y' = f): {what}; pass "
                     "method='radau', or a lumped (diagonal) mass")


def _velocity(problem: Problem):
    """``(y, u) -> M^{-1} f(y, u)`` for a diagonal (or no) mass, and the inverse diagonal."""
    f = FastCall(problem.functions.f)
    if problem.mass is None:
        return f, None
    inv = 1.0 / mass_diagonal(problem)
    return (lambda y, u: f(y, u) * inv), inv


def _check_euler_step(problem: Problem, dt: float) -> None:
    limit = euler_step_limit(problem)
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


def _blown_up(v: np.ndarray) -> bool:
    s = float(v @ v)
    return not s <= BLOWUP * BLOWUP  # also true for nan and inf


def _blowup_what(v: np.ndarray) -> str:
    return "became non-finite" if not np.all(np.isfinite(v)) else f"exceeded {BLOWUP:.0e}"


def _euler_reason(problem: Problem, dt: float) -> str:
    """Why an explicit Euler run blew up: the step, or the solution itself."""
    limit = euler_step_limit(problem)
    if dt > limit:
        return (f"dt={dt:.4g} exceeds explicit Euler's stability limit {limit:.4g} for this "
                f"problem, so the step was unstable; pass dt <= {limit:.3g} or method='radau'")
    return (f"dt={dt:.4g} is within explicit Euler's stability limit {limit:.4g} at the set "
            f"point, so the solution itself blows up (or the step is unstable far from the set "
            f"point); check the model, the control or the feedback, or try method='radau'")


def _unchecked_growth(problem: Problem, x0: np.ndarray, t: np.ndarray, y: np.ndarray):
    """After an unchecked Euler run: growth by more than 1e6 with a step beyond the
    stability limit is the step's instability, not the solution's."""
    peak = np.abs(y).max(axis=1)
    growth = peak.max() / max(1.0, np.abs(x0).max())
    dt = t[1] - t[0]
    if growth > 1e6 and dt > euler_step_limit(problem):
        k = int(np.argmax(peak))
        return -1, (f"euler: the states grew by a factor {growth:.2g} (to {peak[k]:.3g} at "
                    f"t={t[k]:.4g}); {_euler_reason(problem, dt)}")
    return 0, f"explicit Euler reached T in {len(t) - 1} steps"


def _euler(problem: Problem, x0: np.ndarray, t: np.ndarray, u_of) -> tuple:
    f = _velocity(problem)[0]
    K = len(t)
    y = np.empty((K, problem.n))
    u = np.empty((K, problem.m))
    y[0] = x0
    for k in range(K - 1):
        u[k] = u_of(t[k], y[k])
        y[k + 1] = y[k] + (t[k + 1] - t[k]) * f(y[k], u[k])
        if _blown_up(y[k + 1]):
            message = (f"euler: the states {_blowup_what(y[k + 1])} at t={t[k + 1]:.4g}; "
                       f"{_euler_reason(problem, t[1] - t[0])}")
            return y, u, k + 1, -1, message
    u[-1] = u_of(t[-1], y[-1])
    return y, u, K - 1, 0, f"explicit Euler reached T in {K - 1} steps"


def _held_radau(problem, x0, t, u_of, **options):
    """:func:`_held_radau_run` with one BLAS thread: its BLAS calls are small (3 x n
    products, SuperLU's supernode kernels), and a threaded BLAS on busy cores spends up to
    6x the CPU time spinning (bench_simulate.py's n = 10^4 loop: 35 CPU s instead of 6 for
    0.5 time units under load 3)."""
    with one_blas_thread():
        return _held_radau_run(problem, x0, t, u_of, **options)


def _held_radau_run(problem, x0, t, u_of, *, per, rtol, atol, open_loop, fingerprint,
                    feedback=False):
    """One :class:`HeldRadau` for the run: ``u`` sampled and held every ``per`` output
    steps, or (``open_loop``) ``u(t)`` evaluated at the stages over the whole run, or
    (``feedback``, for a non-diagonal mass) ``u(y)`` evaluated at the stage states. The
    affine split (from SPLIT_MIN_N states) is memoized by the problem's ``fingerprint``
    (:func:`problems.splitting.split_of`)."""
    split = split_of(problem, fingerprint) if problem.n >= SPLIT_MIN_N else None
    stepper = HeldRadau(problem.functions, problem.n, problem.m, rtol=rtol, atol=atol,
                        mass=problem.mass,
                        mass_solve=None if problem.mass is None else mass_solver(problem),
                        rhs=None if split is None else split.function)
    K = len(t)
    dt = t[1] - t[0]
    y = np.empty((K, problem.n))
    u = np.empty((K, problem.m))
    y[0] = x0
    for k0 in range(0, K - 1, per):
        k1 = min(k0 + per, K - 1)
        if feedback:
            uk = u_of
        elif open_loop:
            uk = lambda s: u_of(s, x0)  # noqa: E731 - the state is not used
        else:
            uk = u_of(t[k0], y[k0])
            u[k0:k1] = uk
        # interval length and offsets from integers: equal intervals, equal step sizes
        Y, status, reason = stepper.advance(
            y[k0], uk, (k1 - k0) * dt, dt * np.arange(1, k1 - k0 + 1), t0=t[k0],
            **({"feedback": True} if feedback else {}),
        )
        y[k0 + 1 : k1 + 1] = Y
        if status == 0 and _blown_up(Y[-1]):
            status, reason = -1, f"the states {_blowup_what(Y[-1])} by t={t[k1]:.4g}"
        if status != 0:
            return y, u, stepper.nfev, -1, f"radau failed in [{t[k0]:.4g}, {t[k1]:.4g}]: {reason}"
    if open_loop:
        u[:] = [u_of(s, x0) for s in t]
    if feedback:
        u[:] = [u_of(s, yk) for s, yk in zip(t, y)]
    u[-1] = u_of(t[-1], y[-1])
    what = ("u(t) at the stages" if open_loop else "the feedback u(y) at the stages" if feedback
            else f"{-(-(K - 1) // per)} hold intervals")
    message = (f"Radau IIA (one integrator for {what}) reached T: {stepper.nsteps} steps, "
               f"{stepper.nrejected} rejected, {stepper.njev} Jacobians, {stepper.nlu} LU "
               f"factorizations")
    return y, u, stepper.nfev, 0, message


def _ivp_functions(problem: Problem, u_of):
    """Right-hand side and Jacobian callables for ``solve_ivp`` (sparse above DENSE_MAX)."""
    f, inv = _velocity(problem)
    jac = SparseJacobian(problem.functions.f_y, dense=problem.n <= DENSE_MAX)
    rhs = lambda s, y: f(y, u_of(s, y)).copy()  # noqa: E731 - solve_ivp keeps the array
    if inv is None:
        return rhs, (lambda s, y: jac(y, u_of(s, y)))
    scale = scipy.sparse.diags(inv)
    return rhs, (lambda s, y: _row_scaled(scale, inv, jac(y, u_of(s, y))))


def _column_scaled(J, inv: np.ndarray):
    """``J diag(inv)`` for a dense or sparse ``J``."""
    return J @ scipy.sparse.diags(inv) if scipy.sparse.issparse(J) else J * inv[None, :]


def _row_scaled(scale, inv: np.ndarray, J):
    """``diag(inv) J`` for a dense or sparse ``J``."""
    return scale @ J if scipy.sparse.issparse(J) else J * inv[:, None]


def _ivp_failure(method, sol, y_last) -> str:
    t_fail = sol.t[-1] if sol.t.size else 0.0
    return (f"{method} failed at t={t_fail:.4g}: {sol.message} (max |y| there: "
            f"{np.max(np.abs(y_last)):.3g})")


def _continuous(problem, x0, t, u_of, *, method, rtol, atol):
    rhs, jac = _ivp_functions(problem, u_of)
    sol = scipy.integrate.solve_ivp(
        rhs, (t[0], t[-1]), x0, method=_IVP_NAMES[method], t_eval=t, jac=jac, rtol=rtol,
        atol=atol,
    )
    if sol.status != 0 or sol.y.shape[1] != len(t):
        last = sol.y[:, -1] if sol.y.size else x0
        return None, None, sol.nfev, -1, _ivp_failure(method, sol, last)
    y = np.ascontiguousarray(sol.y.T)
    if _blown_up(y[-1]) or not np.all(np.isfinite(y)):
        return y, None, sol.nfev, -1, f"{method}: the states {_blowup_what(y[-1])} by T"
    u = np.array([u_of(s, yk) for s, yk in zip(t, y)])
    return y, u, sol.nfev, 0, f"{method} (SciPy) reached T: {sol.nfev} evaluations of f, {sol.nlu} LU"


def _restarted(problem, x0, t, u_of, *, method, per, rtol, atol):
    """One ``solve_ivp`` per hold interval (for BDF, which cannot step over a jump of u)."""
    y = np.empty((len(t), problem.n))
    u = np.empty((len(t), problem.m))
    y[0] = x0
    nfev = 0
    for k0 in range(0, len(t) - 1, per):
        k1 = min(k0 + per, len(t) - 1)
        uk = u_of(t[k0], y[k0])
        u[k0:k1] = uk
        rhs, jac = _ivp_functions(problem, lambda s, yy, uk=uk: uk)
        sol = scipy.integrate.solve_ivp(
            rhs, (t[k0], t[k1]), y[k0], method=_IVP_NAMES[method], t_eval=t[k0 : k1 + 1],
            jac=jac, rtol=rtol, atol=atol,
        )
        nfev += sol.nfev
        if sol.status != 0 or sol.y.shape[1] != k1 - k0 + 1:
            last = sol.y[:, -1] if sol.y.size else y[k0]
            return y, u, nfev, -1, _ivp_failure(method, sol, last)
        y[k0 + 1 : k1 + 1] = sol.y.T[1:]
        if _blown_up(y[k1]):
            return y, u, nfev, -1, f"{method}: the states {_blowup_what(y[k1])} by t={t[k1]:.4g}"
    u[-1] = u_of(t[-1], y[-1])
    return y, u, nfev, 0, f"{method} (SciPy, restarted on each of {-(-(len(t) - 1) // per)} hold intervals) reached T"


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


def _check_provenance(problem: Problem, trajectory: Trajectory) -> None:
    if not isinstance(trajectory, Trajectory):
        raise TypeError(f"trajectory must be a problems.Trajectory, got {type(trajectory).__name__}")
    if trajectory.y.shape[1] != problem.n:
        raise ValueError(
            f"trajectory has states of size {trajectory.y.shape[1]}, the problem has n={problem.n}"
        )
    mine = problem_fingerprint(problem)
    if trajectory.fingerprint != mine:
        raise ValueError(
            f"trajectory was simulated with problem {trajectory.problem_name!r} (fingerprint "
            f"{trajectory.fingerprint}), not with this problem {problem.name!r} ({mine}); pass "
            f"a trajectory from problems.simulate(problem, ...)"
        )


def adjoint(problem: Problem, trajectory: Trajectory, *, rtol: float = 1e-8, atol: float = 1e-10) -> Adjoint:
    """Solve the adjoint ``-p' = f_y(y, u)' p + exp(-discount t) g_y(y, u)``, ``p(T) = 0``.

    The controls ``u`` of the trajectory are held fixed (open loop), so ``p(0)`` is the
    gradient of the cost with respect to the initial state. For an explicit Euler trajectory
    the exact discrete adjoint is returned: with ``s_k`` the derivative of the segment-wise
    trapezoidal cost with respect to ``y_k``, ``p_K = s_K`` and
    ``p_k = (I + dt f_y(y_k, u_k))' p_{k+1} + s_k``, a consistent discretization of the
    continuous adjoint that gives the gradient of the *discrete* cost to rounding; each
    step is one reverse-mode product ``f_y' p`` (no Jacobian is formed). For an
    implicit-integrator trajectory the continuous adjoint is integrated backward by the same
    SciPy method, with the state interpolated linearly between output points (the control
    too, or held where the trajectory's control is piecewise constant) and the sparse
    ``f_y'`` as its Jacobian. Memory: ``p`` and ``g_y`` along the trajectory, ``16 K n``
    bytes, plus the LU factors; linear in ``n``.
    With a mass matrix (``M y' = f``) the adjoint is ``-M q' = f_y' q + exp(-discount t)
    g_y``, ``q(T) = 0``, and ``p = M q`` is the gradient (for a diagonal M and explicit
    Euler again the exact discrete adjoint, and for a diagonal M the same backward SciPy
    integration with ``f_y' M^{-1}``); for a non-diagonal M an implicit trajectory's adjoint
    is integrated by :class:`problems.integrators.HeldRadau` with the mass M (``method``
    ``'radau'``).
    The paper writes the adjoint without the discount factor (its linear example has
    ``discount = 0``, where the two agree).

    Parameters
    ----------
    problem : Problem
    trajectory : Trajectory
        From :func:`simulate` with this problem (checked by its fingerprint).
    rtol, atol : float
        Tolerances of the backward integration (implicit trajectories).

    Returns
    -------
    Adjoint
    """
    _check_provenance(problem, trajectory)
    y, u, t = trajectory.y, trajectory.u, trajectory.t
    lam = problem.discount
    vjp = FastCall(problem.functions.f_y_vjp)  # f_y' p by reverse mode: O(n) memory
    gy = _rows(problem.functions.g_y, y, u)  # (K, n)
    if trajectory.method == "euler":
        dts = np.diff(t)
        decay = np.exp(-lam * t)
        # source s_k: g(y_k, u_k) ends segment k on the left, g(y_k, u_{k-1}) segment k-1
        s = np.zeros_like(y)
        s[:-1] += (0.5 * dts * decay[:-1])[:, None] * gy[:-1]
        s[1:] += (0.5 * dts * decay[1:])[:, None] * _rows(problem.functions.g_y, y[1:], u[:-1])
        p = np.empty_like(y)
        p[-1] = s[-1]
        if problem.mass is None:
            for k in range(len(t) - 2, -1, -1):
                p[k] = p[k + 1] + dts[k] * vjp(y[k], u[k], p[k + 1]) + s[k]
        else:  # y_{k+1} = y_k + dt M^{-1} f with a diagonal M
            inv = 1.0 / mass_diagonal(problem)
            for k in range(len(t) - 2, -1, -1):
                p[k] = p[k + 1] + dts[k] * vjp(y[k], u[k], p[k + 1] * inv) + s[k]
        return Adjoint(t=t, p=p, method="discrete")

    K = len(t)
    inv = None if problem.mass is None else mass_diagonal(problem)
    if problem.mass is not None and inv is None:
        return _mass_adjoint(problem, trajectory, gy, rtol=rtol, atol=atol)
    if inv is not None:  # a diagonal M: p' form with f_y' M^{-1} (exact for M = I)
        inv = 1.0 / inv
        vjp_f = vjp
        vjp = lambda y_, u_, p_: vjp_f(y_, u_, p_ * inv)  # noqa: E731

    def locate(tt):
        k = int(np.clip(np.searchsorted(t, tt, side="right") - 1, 0, K - 2))
        return k, (tt - t[k]) / (t[k + 1] - t[k])

    def state(tt):
        k, w = locate(tt)
        return (1 - w) * y[k] + w * y[k + 1], k, w

    def control(k, w):
        return u[k] if trajectory.piecewise else (1 - w) * u[k] + w * u[k + 1]

    jacobian = SparseJacobian(problem.functions.f_y, dense=problem.n <= DENSE_MAX)
    T = t[-1]

    # In reversed time s = T - t: dp/ds = f_y' p + exp(-lam t) g_y.
    def rhs(s, p):
        ys, k, w = state(T - s)
        return vjp(ys, control(k, w), p) + np.exp(-lam * (T - s)) * ((1 - w) * gy[k] + w * gy[k + 1])

    def jac(s, p):
        ys, k, w = state(T - s)
        J = jacobian(ys, control(k, w)).T
        return J if inv is None else _column_scaled(J, inv)

    sol = scipy.integrate.solve_ivp(
        rhs, (0.0, T), np.zeros(problem.n), method=_IVP_NAMES[trajectory.method],
        t_eval=(T - t)[::-1], jac=jac, rtol=rtol, atol=atol,
    )
    if sol.status != 0:
        raise RuntimeError(f"adjoint integration failed at t={T - sol.t[-1]:.4g}: {sol.message}")
    return Adjoint(t=t, p=sol.y.T[::-1].copy(), method=trajectory.method)


def _mass_adjoint(problem: Problem, trajectory: Trajectory, gy: np.ndarray, *, rtol: float,
                  atol: float) -> Adjoint:
    """The continuous adjoint of ``M y' = f``: ``M dq/ds = f_y' q + exp(-lam t) g_y`` in
    reversed time ``s = T - t`` by Radau IIA with the mass M; returns ``p = M q``.

    The state, control and source along the run enter as the held integrator's open-loop
    "control" ``w(s) = (y, u, exp(-lam t) g_y)``, interpolated linearly (the control held
    where the trajectory's is piecewise constant).
    """
    import casadi as ca

    y, u, t = trajectory.y, trajectory.u, trajectory.t
    n, m, K = problem.n, problem.m, len(t)
    kind = type(problem.state)
    q, w = kind.sym("q", n), kind.sym("w", 2 * n + m)
    expr = problem.functions.f_y_vjp(w[:n], w[n:n + m], q) + w[n + m:]
    functions = _AdjointFunctions(
        f=ca.Function("adjoint", [q, w], [expr]),
        f_y=ca.Function("adjoint_q", [q, w], [ca.jacobian(expr, q)]),
    )
    lam, T = problem.discount, t[-1]
    decay = np.exp(-lam * t)[:, None] * gy

    def drive(s: float) -> np.ndarray:
        tt = T - s
        k = int(np.clip(np.searchsorted(t, tt, side="right") - 1, 0, K - 2))
        a = (tt - t[k]) / (t[k + 1] - t[k])
        uk = u[k] if trajectory.piecewise else (1 - a) * u[k] + a * u[k + 1]
        return np.concatenate([(1 - a) * y[k] + a * y[k + 1], uk,
                               (1 - a) * decay[k] + a * decay[k + 1]])

    stepper = HeldRadau(functions, n, 2 * n + m, rtol=rtol, atol=atol, mass=problem.mass,
                        mass_solve=mass_solver(problem))
    Q, status, reason = stepper.advance(np.zeros(n), drive, T, (T - t)[::-1][1:])
    if status != 0:
        raise RuntimeError(f"adjoint integration (with the mass matrix) failed: {reason}")
    qs = np.vstack([np.zeros((1, n)), Q])[::-1]
    p = np.asarray((problem.mass @ qs.T).T, dtype=float)
    return Adjoint(t=t, p=np.ascontiguousarray(p), method="radau")


@dataclass(frozen=True)
class _AdjointFunctions:
    """The two compiled functions :class:`HeldRadau` uses (``f`` and ``f_y``)."""

    f: object
    f_y: object
