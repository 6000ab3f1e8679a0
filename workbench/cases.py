"""The cases of a study and their runners: pure functions of a case, run in worker processes.

A :class:`StudyCase` is one basis method and rank: basis, reduced model, HJB box, reduced HJB
solve, and the full-order closed loops under ``u_hat(x) = argmin_u {f(x,u) . W Dv_l(W'x) +
g(x,u)}`` (over the control set, or exactly with ``minimizer='exact'``) from each initial state (with a :class:`ValueTest`, also the value function's
errors against ``x'Px`` of the linearization). A :class:`BaselineCase` is one reference row
for one initial state (:data:`workbench.registry.BASELINES`). :func:`run_any` maps a case to
``(numbers, arrays)``; the source files this module imports are the cache's code version
(:func:`workbench.cache.code_version`).
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from .problemspec import ProblemSpec
from .registry import BASELINES
from .settings import ReductionCase, check_positive, plain

__all__ = ["StudyCase", "BaselineCase", "ValueTest", "run_case", "run_shared", "run_baseline", "run_any",
           "solve_key"]


@dataclass(frozen=True)
class ValueTest:
    """Value-function errors against ``x'Px`` of the linearization at test states.

    Attributes
    ----------
    a : float
        Test states are uniform in the cube ``|x|_inf <= a`` (``reduction.cube_samples``).
    vectors : int
    seed : int
    """

    a: float = 0.2
    vectors: int = 50
    seed: int = 0

    def __post_init__(self) -> None:
        check_positive("value_test.a", self.a)
        check_positive("value_test.vectors", self.vectors, integer=True)


@dataclass(frozen=True)
class StudyCase:
    """One method and rank: an HJB feedback and its full-order closed loops.

    Attributes
    ----------
    reduction : ReductionCase
    initial_states : tuple of str
        Closed loops simulated (names of the problem's initial states).
    box_states : tuple of str
        States whose uncontrolled and LQR runs span a ``'trajectories'`` box.
    T, dt, hold, integrator
        Closed loops on ``[0, T]`` with ``problems.simulate(method=integrator, dt=dt,
        hold=hold)``.
    value_test : ValueTest or None
    states : tuple of (name, digest)
        The values of the initial and box states (``ProblemSpec.state_keys``), in the key
        instead of the problem's whole set of initial states.
    """

    reduction: ReductionCase
    initial_states: tuple
    box_states: tuple
    T: float
    dt: float
    hold: float
    integrator: str
    value_test: ValueTest | None = None
    states: tuple = ()


@dataclass(frozen=True)
class BaselineCase:
    """A reference row for one initial state (:data:`workbench.registry.BASELINES`).

    ``'LQR'``: the full-order LQR law of the linearization, unbounded, held;
    ``'LQR_snapped'``: the same law snapped to the control set ``controls``;
    ``'uncontrolled'``; ``'open_loop'``: bounded, piecewise constant on ``intervals`` equal
    intervals (:func:`workbench.open_loop_optimum` with the settings ``open_loop``: Radau
    collocation and Ipopt, or single shooting and L-BFGS-B).
    """

    problem: ProblemSpec
    baseline: str
    initial_state: str
    T: float
    dt: float
    hold: float
    integrator: str
    controls: tuple = ()
    intervals: int = 0
    open_loop: Any = None  # workbench.OpenLoopSettings of the 'open_loop' row
    states: tuple = ()  # (name, digest) of the initial state (ProblemSpec.state_keys)


# -- runners (pure functions of a case; they run in worker processes) ----------------------
def _subsample(y: np.ndarray, rows: int = 501) -> np.ndarray:
    step = max(1, (len(y) - 1) // (rows - 1))
    return y[::step]


def _value_numbers(case: StudyCase, red, sol) -> tuple[dict, dict]:
    import reduction

    from .pipeline import full_lqr

    vt = case.value_test
    p, basis = red.problem, red.basis
    full = full_lqr(case.reduction.problem)
    X = reduction.cube_samples(p.n, vt.a, vt.vectors, seed=vt.seed)
    pe = reduction.projection_errors(p, basis, X, full=full)
    v = sol.value(basis.reduce(X))
    E = vt.a * np.eye(p.n)
    pe_e = reduction.projection_errors(p, basis, E, full=full)
    v_e = sol.value(basis.reduce(E))
    # Would the reduced LQR control leave the control set at the test states?
    u_red = pe.reduced_lqr.feedback(basis.reduce(X))
    lo_u = np.array([c[0] for c in case.reduction.controls])
    hi_u = np.array([c[1] for c in case.reduction.controls])
    # where in the paper's box [-a |w_i|_1, a |w_i|_1] (a of the case) the test states' W'x lie
    fraction = np.abs(basis.reduce(X)) / reduction.reduced_box(basis, case.reduction.a, max_lift=np.inf)[1]
    numbers = dict(
        hjb_error=float(np.mean(np.abs(v - pe.full) / pe.full)),
        projection_error=pe.mean,
        discretization_error=float(np.mean(np.abs(v - pe.reduced) / pe.reduced)),
        mean_exact_value=float(np.mean(pe.full)),
        mean_reduced_value=float(np.mean(pe.reduced)),
        mean_hjb_value=float(np.mean(v)),
        saturated=float(np.mean(np.any((u_red < lo_u) | (u_red > hi_u), axis=1))),
        reduced_are_residual=pe.reduced_lqr.residual,
        full_are_residual=full.residual,
        box_fraction_max=float(fraction.max()),
        box_fraction_mean=float(fraction.mean()),
    )
    arrays = dict(v_hjb=v, v_exact=pe.full, v_reduced=pe.reduced, ei_hjb=v_e,
                  ei_exact=pe_e.full, ei_reduced=pe_e.reduced,
                  basis_values=np.asarray(basis.values), first_vector=basis.V[:, 0])
    return numbers, arrays


def solve_key(case: Any) -> str | None:
    """The digest of what fixes a case's HJB solution, or None if nothing can share it.

    A grid case's solve depends on its basis, box and grid settings, not on the feedback's
    minimizer (``GridHJB.minimizer``), the closed loops' states or the value test: the set
    and exact rows of one method and rank have the same key, and :func:`run_shared` solves
    their HJB once. The polynomial solver minimizes inside its iteration, so its cases never
    share (None), nor do baselines.
    """
    import hashlib
    import json

    from .settings import as_dict
    from .solvers import GridHJB

    if not isinstance(case, StudyCase) or not isinstance(case.reduction.hjb, GridHJB):
        return None
    rc = case.reduction
    neutral = dataclasses.replace(rc, hjb=dataclasses.replace(rc.hjb, minimizer="set"))
    text = json.dumps(dict(reduction=as_dict(neutral), box_states=list(case.box_states), T=case.T),
                      sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _solve_part(case: StudyCase):
    """Basis, reduced model, box and reduced HJB solution of a case."""
    from .pipeline import hjb_box, reduce_case, solve_case

    rc = case.reduction
    red = reduce_case(rc)
    lo, hi = hjb_box(rc, red.basis, states=case.box_states, T=case.T)
    return red, lo, hi, solve_case(rc, red, lo, hi)


def _closed_loops(case: StudyCase, red, lo: np.ndarray, hi: np.ndarray, sol,
                  reused: bool = False) -> tuple[dict, dict]:
    """The full-order closed loops of ``case`` under the feedback of ``sol`` (and the value
    test); ``reused``: ``sol`` was solved for another case with the same :func:`solve_key`."""
    import problems

    from .feedback import HJBFeedback, outside_fraction
    from .pipeline import hjb_numbers
    from .validation import within_bounds

    rc = case.reduction
    p, basis = red.problem, red.basis
    fb = HJBFeedback.from_solution(p, basis, sol, minimizer=rc.minimizer)
    per = int(round(case.hold / case.dt))
    cost, umax, bounded, outside, sim_seconds, status = {}, {}, {}, {}, {}, {}
    arrays: dict = {}
    visited = None  # range of W'x over the held samples of every closed loop
    for s in case.initial_states:
        start = time.perf_counter()
        tr = problems.simulate(p, p.initial_states[s], case.T, feedback=fb, method=case.integrator,
                               dt=case.dt, hold=case.hold)
        sim_seconds[s] = time.perf_counter() - start
        cost[s] = tr.cost if tr.success else float("nan")
        status[s] = tr.message
        umax[s] = float(np.max(np.abs(tr.u)))
        bounded[s] = within_bounds(tr.u, *p.control_bounds)
        held = tr.y[:-1:per] @ basis.W
        outside[s] = outside_fraction(basis.W, lo, hi, tr.y[:-1:per])
        visited = (held.min(axis=0), held.max(axis=0)) if visited is None else (
            np.minimum(visited[0], held.min(axis=0)), np.maximum(visited[1], held.max(axis=0)))
        arrays["t"] = tr.t
        arrays[f"u_{s}"] = tr.u
        arrays[f"z_{s}"] = tr.z
        arrays[f"ynorm_{s}"] = np.linalg.norm(tr.y, axis=1)
    numbers = dict(cost=cost, max_control=umax, bounded=bounded, outside=outside,
                   simulation_seconds=sim_seconds, simulation_status=status,
                   basis_seconds=red.seconds, box_lo=lo, box_hi=hi,
                   reduced_initial_states={s: basis.reduce(p.initial_states[s]) for s in case.initial_states},
                   **hjb_numbers(sol))
    if visited is not None:
        numbers.update(visited_lo=visited[0], visited_hi=visited[1])
    key = solve_key(case)
    if key is not None:
        numbers.update(hjb_solve=key, hjb_reused=reused)
    if case.value_test is not None:
        more, more_arrays = _value_numbers(case, red, sol)
        numbers.update(more)
        arrays.update(more_arrays)
    return plain(numbers), arrays


#: Above this state dimension a case skips the spectral abscissa of ``A - B K_l W'`` (shift-
#: invert ARPACK from ``reduction.stability.DENSE_EIG_MAX_N`` on; measured in
#: benchmarks/README.md, the Allen-Cahn study).
ABSCISSA_MAX_N = 20_000


def _diagnosis(case: StudyCase, red, lo: np.ndarray, hi: np.ndarray, sol) -> dict:
    """Why a feedback costs what it costs: the same feedback on the reduced model, its
    prediction, the snapped reduced LQR law on the full model and the spectral abscissa of
    ``A - B K_l W'`` (see :func:`run_case`)."""
    import hjb
    import problems
    import reduction

    from .feedback import HJBFeedback
    from .pipeline import control_set, full_lqr

    start = time.perf_counter()
    rc = case.reduction
    p, basis, rp = red.problem, red.basis, red.model.problem
    l = basis.rank
    U = control_set(rc)
    local = HJBFeedback(problem=rp, W=np.eye(l), gradient=sol.gradient, controls=U,
                        minimizer=rc.minimizer, box=(lo, hi))
    ys, us = p.set_point
    zs = basis.reduce(ys)
    numbers: dict = {}
    try:
        K = reduction.reduced_lqr(p, basis).K
    except (ValueError, np.linalg.LinAlgError) as exc:  # e.g. a reduced model not stabilizable
        K, numbers["reduced_lqr_error"] = None, f"{type(exc).__name__}: {exc}"

    def snapped_local(z):  # the reduced LQR law snapped to the control set, in W'x
        return U[hjb.snap(U, (us - K @ (z - zs))[None])[0]]

    def snapped(y):
        return snapped_local(basis.reduce(y))

    def cost(problem, x, **more):  # NaN where a diagnostic run fails: it never fails the case
        try:
            tr = problems.simulate(problem, x, case.T, method=case.integrator, dt=case.dt, **more)
        except (FloatingPointError, ValueError, RuntimeError, np.linalg.LinAlgError):
            return float("nan")
        return tr.cost if tr.success else float("nan")

    names = ("predicted_value", "reduced_cost", "reduced_uncontrolled", "reduced_snapped_lqr_l",
             "snapped_lqr_l", "initial_projection_error")
    numbers.update({k: {} for k in names})
    nan = float("nan")
    for s in case.initial_states:
        x0 = p.initial_states[s]
        z0, d = basis.reduce(x0), x0 - ys
        numbers["predicted_value"][s] = float(np.asarray(sol.value(z0[None])).ravel()[0])
        numbers["reduced_cost"][s] = cost(rp, z0, feedback=local, hold=case.hold)
        numbers["reduced_uncontrolled"][s] = cost(rp, z0)
        numbers["reduced_snapped_lqr_l"][s] = nan if K is None else cost(rp, z0, feedback=snapped_local,
                                                                          hold=case.hold)
        numbers["snapped_lqr_l"][s] = nan if K is None else cost(p, x0, feedback=snapped, hold=case.hold)
        numbers["initial_projection_error"][s] = float(
            np.linalg.norm(d - basis.lift(basis.reduce(d))) / max(np.linalg.norm(d), 1e-300))
    numbers["half_discount"] = 0.5 * p.discount
    if p.n <= ABSCISSA_MAX_N and K is not None:
        ab = reduction.reduced_lqr_abscissa(p, basis, K=K)
        try:
            full = float(np.max(full_lqr(rc.problem).closed_loop_eigenvalues.real))
        except (ValueError, np.linalg.LinAlgError, reduction.NotConvergedError):
            full = nan  # no full LQR to compare with
        numbers.update(abscissa=ab.value, abscissa_method=ab.method, abscissa_seconds=ab.seconds,
                       abscissa_full_lqr=full)
    numbers["diagnosis_seconds"] = time.perf_counter() - start
    return numbers


def grown_box(first: tuple, box: tuple, visited: tuple, *, margin: float,
              limit: float) -> tuple[np.ndarray, np.ndarray]:
    """The box ``box`` grown to cover the visited range ``visited`` (widened by ``margin``
    times its width per side), each side at most ``limit`` widths of the ``first`` box
    beyond it. All pairs ``(lo, hi)`` of shape (l,)."""
    (f_lo, f_hi), (lo, hi), (v_lo, v_hi) = ([np.asarray(b, dtype=float) for b in pair]
                                            for pair in (first, box, visited))
    pad = margin * (v_hi - v_lo)
    width = f_hi - f_lo
    new_lo = np.maximum(np.minimum(lo, v_lo - pad), f_lo - limit * width)
    new_hi = np.minimum(np.maximum(hi, v_hi + pad), f_hi + limit * width)
    return new_lo, new_hi


def _with_growth(case: StudyCase, red, lo: np.ndarray, hi: np.ndarray, sol,
                 reused: bool = False) -> tuple[dict, dict]:
    """:func:`_closed_loops`, and while more than ``OUTSIDE_WARNING`` of some closed loop's
    held samples lie outside the box (up to ``box_growth`` rounds): the box grown to the
    visited ``W'x`` (:func:`grown_box`), the HJB solved on it, the closed loops again."""
    from .feedback import OUTSIDE_WARNING
    from .pipeline import solve_case
    from .settings import BOX_GROWTH_LIMIT

    numbers, arrays = _closed_loops(case, red, lo, hi, sol, reused)
    rc = case.reduction
    first = (np.asarray(lo, dtype=float), np.asarray(hi, dtype=float))
    rounds = [max(numbers["outside"].values(), default=0.0)]
    while len(rounds) <= rc.box_growth and rounds[-1] > OUTSIDE_WARNING and "visited_lo" in numbers:
        new = grown_box(first, (lo, hi), (numbers["visited_lo"], numbers["visited_hi"]),
                        margin=rc.box_margin, limit=BOX_GROWTH_LIMIT)
        if np.array_equal(new[0], lo) and np.array_equal(new[1], hi):
            break  # at the growth limit
        lo, hi = new
        sol = solve_case(rc, red, lo, hi)
        numbers, arrays = _closed_loops(case, red, lo, hi, sol)
        rounds.append(max(numbers["outside"].values(), default=0.0))
    if len(rounds) > 1:
        numbers.update(outside_rounds=rounds, box_first_lo=plain(first[0]), box_first_hi=plain(first[1]))
    if rc.diagnosis:
        numbers.update(plain(_diagnosis(case, red, lo, hi, sol)))
    return numbers, arrays


def run_case(case: StudyCase) -> tuple[dict, dict]:
    """One method and rank: HJB solve, then the full-order closed loop from each state.

    Returns
    -------
    numbers : dict
        Per state: ``cost``, ``max_control``, ``bounded`` (the control stayed in the
        problem's bounds), ``outside`` (fraction of the held samples whose ``W'x`` is outside
        the box), simulation seconds and status; the box, ``visited_lo`` / ``visited_hi``
        (the range of ``W'x`` over the held samples), HJB diagnostics, timings; after box
        growth (``box_growth``) the grown box, ``box_first_lo`` / ``box_first_hi`` and
        ``outside_rounds`` (the largest share outside per round); for the grid solver
        ``hjb_solve`` (:func:`solve_key`) and ``hjb_reused`` (False: this case solved it,
        or grew its box); with a value test its errors, and ``box_fraction_max`` /
        ``box_fraction_mean``: max and mean of ``|(W'x)_i| / (a |w_i|_1)`` over its test
        states and components (where in the paper's box their reduced coordinates lie).
        Why the feedback costs what it costs (on the final box), per state:
        ``predicted_value`` (``V_l(W'x0)``, the HJB's infinite-horizon prediction),
        ``reduced_cost`` (the same feedback closing the reduced model from ``W'x0``, same
        horizon, hold and integrator), ``reduced_uncontrolled`` (the reduced model with
        ``u = u*``), ``snapped_lqr_l`` (the full model under the reduced LQR law
        ``-K_l W'x`` snapped to the control set: the same coordinates without the HJB) and
        ``reduced_snapped_lqr_l`` (that law on the reduced model),
        ``initial_projection_error`` (``|d - V W'd| / |d|``, ``d = x0 - y*``); and
        ``abscissa`` (the spectral abscissa of ``A - B K_l W'``, the full linearization closed
        by the reduced LQR law; ``reduction.reduced_lqr_abscissa``) beside
        ``abscissa_full_lqr`` (of ``A - B K``, the full LQR) and ``half_discount`` (below it
        the discounted linear closed loop has a finite cost); skipped above
        :data:`ABSCISSA_MAX_N` states; ``diagnosis_seconds``. If the reduced LQR fails
        (``reduced_lqr_error``), the snapped law's costs are NaN and the abscissa is skipped.
    arrays : dict
        ``t`` and per state ``s``: ``u_<s>`` (K, m), ``z_<s>`` (K, p), ``ynorm_<s>`` (K,)
        (Euclidean norm of the state); with a value test the values at the test states.
    """
    return _with_growth(case, *_solve_part(case))


def run_shared(cases: tuple) -> list[tuple[dict, dict]]:
    """Cases with one :func:`solve_key` (e.g. the set and exact rows of a method and rank):
    one HJB solve, then each case's closed loops under its own minimizer.

    Returns
    -------
    list of (numbers, arrays)
        In the order of ``cases``, as :func:`run_case` gives them; ``hjb_reused`` is True
        for every case after the first.
    """
    keys = {solve_key(c) for c in cases}
    if len(cases) == 0 or None in keys or len(keys) != 1:
        raise ValueError(f"run_shared needs grid cases with one solve key, got {len(cases)} cases "
                         f"with keys {sorted(map(str, keys))}; run the others with run_case")
    solved = _solve_part(cases[0])
    return [_with_growth(c, *solved, reused=i > 0) for i, c in enumerate(cases)]


def lqr_row(case: BaselineCase, p) -> tuple[Any, dict, dict]:
    """The LQR law of the linearization, held; its oracle ``x'Px`` and the continuous run."""
    import problems

    from .pipeline import full_lqr, linear_law

    lq = full_lqr(case.problem)
    x0 = p.initial_states[case.initial_state]
    kw = dict(method=case.integrator, dt=case.dt)
    tr = problems.simulate(p, x0, case.T, feedback=linear_law(lq.K), hold=case.hold, **kw)
    cont = problems.simulate(p, x0, case.T, feedback=linear_law(lq.K), **kw)
    numbers = dict(value=float(lq.value(x0 - p.set_point[0])), cost_continuous=cont.cost,
                   are_residual=lq.residual)
    return tr, numbers, dict(u_continuous=cont.u)


def snapped_lqr_row(case: BaselineCase, p) -> tuple[Any, dict, dict]:
    """The LQR law clipped and snapped to the nearest control of the set, held."""
    import hjb
    import problems

    from .pipeline import full_lqr

    lq = full_lqr(case.problem)
    U = hjb.control_grid(*case.controls)
    x0 = p.initial_states[case.initial_state]
    tr = problems.simulate(p, x0, case.T, feedback=lambda y: U[hjb.snap(U, -(lq.K @ y)[None])[0]],
                           hold=case.hold, method=case.integrator, dt=case.dt)
    return tr, {}, {}


def uncontrolled_row(case: BaselineCase, p) -> tuple[Any, dict, dict]:
    """``u = 0``."""
    import problems

    x0 = p.initial_states[case.initial_state]
    return problems.simulate(p, x0, case.T, method=case.integrator, dt=case.dt), {}, {}


def open_loop_row(case: BaselineCase, p) -> tuple[Any, dict, dict]:
    """The bounded open-loop optimum on ``case.intervals`` intervals, from the starts of
    ``case.open_loop`` (a study's default: the LQR closed loop, or the uncontrolled run if
    that fails)."""
    from .openloop import open_loop_optimum

    x0 = p.initial_states[case.initial_state]
    res = open_loop_optimum(p, x0, case.T, intervals=case.intervals, dt=case.dt,
                            settings=case.open_loop)
    numbers = dict(objective=res.objective, success=res.success, status=res.status,
                   iterations=res.iterations, solve_time=res.solve_time, message=res.message,
                   formulation=res.formulation, start=res.start, optimality=res.optimality,
                   discretization_error=res.discretization_error,
                   starts={st.name: st.objective for st in res.starts})
    return res.trajectory, numbers, {}


def run_baseline(case: BaselineCase) -> tuple[dict, dict]:
    """One reference row entry (:data:`workbench.registry.BASELINES`).

    Returns
    -------
    numbers : dict
        ``cost``, ``max_control``, ``bounded`` and the row's oracles: for LQR ``value``
        (x'Px of the linearization, the infinite-horizon optimum of the *linear* model) and
        ``cost_continuous`` (no hold); for the open loop Ipopt's ``objective``, ``status``,
        ``iterations``, ``solve_time``.
    arrays : dict
        ``t``, ``u`` (K, m), ``z`` (K, p), ``ynorm`` (K,) and ``y``, ``t_y`` (every ~10th
        output row) for the figures.
    """
    from .validation import within_bounds

    p = case.problem.build()
    tr, numbers, arrays = BASELINES[case.baseline](case, p)
    numbers.update(cost=tr.cost, max_control=float(np.max(np.abs(tr.u))),
                   bounded=within_bounds(tr.u, *p.control_bounds), simulation_status=tr.message)
    arrays.update(t=tr.t, u=tr.u, z=tr.z, ynorm=np.linalg.norm(tr.y, axis=1), y=_subsample(tr.y),
                  t_y=_subsample(tr.t[:, None])[:, 0])
    return plain(numbers), arrays


_VALUE_KEYS = ("hjb_error", "projection_error", "discretization_error", "mean_exact_value",
               "mean_reduced_value", "mean_hjb_value", "saturated", "reduced_are_residual",
               "full_are_residual", "box_fraction_max", "box_fraction_mean")


def failed_numbers(case: StudyCase | BaselineCase, error: str) -> dict:
    """The numbers of a case that raised ``error``: NaN costs, unbounded, not converged, and
    the error as its message (:func:`workbench.sweep.run_cases` adds ``failed``), so that
    tables, findings and the JSON show the failure where its numbers would be."""
    nan = float("nan")
    if isinstance(case, BaselineCase):
        return dict(cost=nan, max_control=nan, bounded=False, simulation_status=f"FAILED: {error}",
                    objective=nan, success=False, status="failed", message=error)
    states = case.initial_states
    numbers = dict(cost=dict.fromkeys(states, nan), max_control=dict.fromkeys(states, nan),
                   bounded=dict.fromkeys(states, False), outside=dict.fromkeys(states, nan),
                   simulation_seconds=dict.fromkeys(states, nan),
                   simulation_status=dict.fromkeys(states, f"FAILED: {error}"),
                   converged=False, iterations=0, residual=nan, hjb_seconds=nan,
                   message=f"FAILED: {error}", grid_shape=[], grid_lo=[], grid_hi=[])
    if case.value_test is not None:
        numbers.update(dict.fromkeys(_VALUE_KEYS, nan))
    return numbers


def run_any(case: StudyCase | BaselineCase | tuple) -> tuple[dict, dict] | list:
    """Dispatch a study's case to its runner (a tuple of cases with one :func:`solve_key`:
    :func:`run_shared`, a list of results)."""
    if isinstance(case, tuple):
        return run_shared(case)
    if isinstance(case, BaselineCase):
        return run_baseline(case)
    if isinstance(case, StudyCase):
        return run_case(case)
    raise TypeError(f"case must be a StudyCase or BaselineCase, got {type(case).__name__}")


