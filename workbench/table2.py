"""Table 2: closed-loop costs of the HJB feedbacks on the full nonlinear Burgers model.

For each method and rank l the reduced HJB is solved once; its full-order feedback
``u_hat(x) = argmin_u {f(x,u) . W Dv_l(W'x) + g(x,u)}`` (:class:`workbench.HJBFeedback`)
controls the full model (n = 61) from each initial state, simulated to T = 5 with the stiff
integrator (Radau) and a zero-order hold, the cost by the trapezoidal rule with the held
control (``problems.simulate``). Reference rows (:class:`~workbench.settings.BaselineCase`):
the full-order LQR feedback of the linearization (unbounded), the uncontrolled system, and
the bounded open-loop optimum (Ipopt) on the hold's intervals.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import numpy as np

import hjb
import problems
import reduction

from .cache import Cache
from .feedback import HJBFeedback, linear_feedback, outside_fraction
from .openloop import open_loop_optimum
from .paper_values import TABLE2 as PAPER_TABLE2
from .pipeline import control_set, hjb_numbers, plain, reduce_case, shared_problem, solve_case
from .settings import BASELINES, BaselineCase, Table2Case, Table2Settings, as_dict
from .sweep import Progress, find_result
from .validation import within_bounds

__all__ = ["run_case", "run_baseline", "table2", "Table2Result", "reference_trajectories",
           "full_lqr"]

_BOX_DT = 0.05  # output spacing of the reference trajectories that span the box


def full_lqr(problem: problems.Problem) -> reduction.LQRResult:
    """Discounted LQR of the problem's linearization at the set point (unbounded control)."""
    lin = problem.linearize()
    return reduction.lqr(lin.A, lin.B, lin.Q, lin.R, S=lin.S, discount=lin.discount)


@functools.lru_cache(maxsize=8)
def reference_trajectories(problem: str, problem_options: tuple, states: tuple,
                           T: float) -> np.ndarray:
    """States (rows) of the uncontrolled and LQR closed-loop runs from ``states``.

    Radau, output every 0.05; the LQR feedback is unbounded and continuous. A pure
    function of its arguments (memoized per process, the sweep's cases share it).
    """
    p = shared_problem(problem, problem_options)
    lq = full_lqr(p)
    rows = []
    for s in states:
        x0 = p.initial_states[s]
        rows.append(problems.simulate(p, x0, T, method="radau", dt=_BOX_DT).y)
        rows.append(problems.simulate(p, x0, T, feedback=linear_feedback(lq.K), method="radau",
                                      dt=_BOX_DT).y)
    Y = np.vstack(rows)
    Y.setflags(write=False)
    return Y


def _box(case: Table2Case, basis: reduction.Basis) -> tuple[np.ndarray, np.ndarray]:
    if case.box == "paper":
        return reduction.reduced_box(basis, case.a)
    Y = reference_trajectories(case.problem, case.problem_options, case.box_states, case.T)
    return reduction.box_from_states(basis, Y, coverage=1.0, margin=case.box_margin)


def _subsample(y: np.ndarray, rows: int = 501) -> np.ndarray:
    step = max(1, (len(y) - 1) // (rows - 1))
    return y[::step]


def run_case(case: Table2Case) -> tuple[dict, dict]:
    """One method and rank: HJB solve, then the full-order closed loop from each state.

    Returns
    -------
    numbers : dict
        ``cost`` (state -> float), ``max_control``, ``outside`` (fraction of the held
        samples whose ``W'x`` is outside the box), simulation seconds, HJB diagnostics.
    arrays : dict
        ``t`` and, per state ``s``: ``u_<s>``, ``z_<s>`` (held control and output).
    """
    red = reduce_case(case)
    p, basis = red.problem, red.basis
    lo, hi = _box(case, basis)
    sol = solve_case(case, red, lo, hi)
    fb = HJBFeedback(problem=p, W=basis.W, gradient=sol.gradient, controls=control_set(case),
                     lo=lo, hi=hi)
    per = int(round(case.hold / case.dt))
    cost, umax, outside, sim_seconds, status = {}, {}, {}, {}, {}
    arrays: dict = {}
    for s in case.initial_states:
        start = time.perf_counter()
        tr = problems.simulate(p, p.initial_states[s], case.T, feedback=fb, method=case.integrator,
                               dt=case.dt, hold=case.hold)
        sim_seconds[s] = time.perf_counter() - start
        cost[s] = tr.cost if tr.success else float("nan")
        status[s] = tr.message
        umax[s] = float(np.max(np.abs(tr.u)))
        outside[s] = outside_fraction(basis.W, lo, hi, tr.y[:-1:per])
        arrays["t"] = tr.t
        arrays[f"u_{s}"] = tr.u[:, 0]
        arrays[f"z_{s}"] = tr.z[:, 0]
    numbers = dict(cost=cost, max_control=umax, outside=outside, simulation_seconds=sim_seconds,
                   simulation_status=status, basis_seconds=red.seconds, box_lo=lo, box_hi=hi,
                   reduced_initial_states={s: basis.reduce(p.initial_states[s]) for s in case.initial_states},
                   **hjb_numbers(sol))
    return plain(numbers), arrays


def run_baseline(case: BaselineCase) -> tuple[dict, dict]:
    """One reference row entry: LQR, uncontrolled, or the open-loop optimum.

    Returns
    -------
    numbers : dict
        ``cost`` and the oracles: for LQR ``value`` (x'Px of the linearization, the
        infinite-horizon optimum of the *linear* model) and ``cost_continuous`` (no hold);
        for the open loop Ipopt's ``objective``, ``status``, ``iterations``, ``solve_time``.
    arrays : dict
        ``t``, ``u``, ``z``, and ``y`` (every ~10th output row) for the figures.
    """
    p = shared_problem(case.problem, case.problem_options)
    x0 = p.initial_states[case.initial_state]
    kw = dict(method=case.integrator, dt=case.dt)
    numbers: dict = {}
    if case.baseline == "LQR":
        lq = full_lqr(p)
        tr = problems.simulate(p, x0, case.T, feedback=linear_feedback(lq.K), hold=case.hold, **kw)
        cont = problems.simulate(p, x0, case.T, feedback=linear_feedback(lq.K), **kw)
        numbers.update(value=float(lq.value(x0 - p.set_point[0])), cost_continuous=cont.cost,
                       are_residual=lq.residual)
    elif case.baseline == "LQR_snapped":
        lq = full_lqr(p)
        lo_u, hi_u, count = case.controls
        U = np.linspace(lo_u, hi_u, count)[:, None]
        tr = problems.simulate(p, x0, case.T, feedback=lambda y: U[hjb.snap(U, -(lq.K @ y)[None])[0]],
                               hold=case.hold, **kw)
    elif case.baseline == "uncontrolled":
        tr = problems.simulate(p, x0, case.T, **kw)
    elif case.baseline == "open_loop":
        lq = full_lqr(p)
        guess = problems.simulate(p, x0, case.T, feedback=linear_feedback(lq.K), **kw)
        res = open_loop_optimum(p, x0, case.T, intervals=case.intervals, elements=case.elements,
                                degree=case.degree, initial_guess=guess, dt=case.dt,
                                tol=case.ipopt_tol, max_iter=case.ipopt_max_iter)
        tr = res.trajectory
        numbers.update(objective=res.objective, success=res.success, status=res.status,
                       iterations=res.iterations, solve_time=res.solve_time, message=res.message)
    else:
        raise ValueError(f"baseline must be one of {list(BASELINES)}, got {case.baseline!r}")
    numbers.update(cost=tr.cost, max_control=float(np.max(np.abs(tr.u))),
                   bounded=within_bounds(tr.u, *p.control_bounds),
                   simulation_status=tr.message)
    arrays = dict(t=tr.t, u=tr.u[:, 0], z=tr.z[:, 0], y=_subsample(tr.y), t_y=_subsample(tr.t[:, None])[:, 0])
    return plain(numbers), arrays


@dataclass(frozen=True, eq=False)
class Table2Result:
    """Table 2 and what produced it.

    Attributes
    ----------
    settings : Table2Settings
    cases, results : lists
        HJB cases and their results (same order).
    baselines, baseline_results : lists
        Reference cases (LQR, uncontrolled, open loop per state) and their results.
    seconds : float
    """

    settings: Table2Settings
    cases: list
    results: list
    baselines: list
    baseline_results: list
    seconds: float

    def entry(self, method: str, rank: int):
        """Cached result of one method and rank."""
        return find_result(self.cases, self.results, "Table 2", method=method, rank=rank)

    def baseline(self, kind: str, state: str):
        """Cached result of one reference row and initial state."""
        return find_result(self.baselines, self.baseline_results, "Table 2 baseline",
                           baseline=kind, initial_state=state)

    def costs(self, method: str, state: str) -> list[float]:
        """Closed-loop costs over the ranks."""
        return [self.entry(method, r).numbers["cost"][state] for r in self.settings.ranks]

    def to_json(self) -> dict:
        """The ``--json`` layout ``{"table": "2", "settings", "rows", "paper"}``."""
        s = self.settings
        rows: dict = {m: {x: self.costs(m, x) for x in s.initial_states} for m in s.methods}
        for kind in ("LQR", "uncontrolled", "open_loop"):
            rows[kind] = {x: self.baseline(kind, x).numbers["cost"] for x in s.initial_states}
        paper: dict = {}
        for m in s.methods:
            paper[m] = {x: [PAPER_TABLE2[m][x].get(r) for r in s.ranks] if x in PAPER_TABLE2[m] else None
                        for x in s.initial_states}
        paper["LQR"] = {x: PAPER_TABLE2["LQR"].get(x) for x in s.initial_states}
        return {"table": "2", "settings": as_dict(s), "rows": rows, "paper": paper}


def table2(
    settings: Table2Settings | None = None,
    *,
    cache: Cache,
    jobs: int | None = None,
    progress: Progress | bool = True,
) -> Table2Result:
    """Run (or load) Table 2 with its reference rows.

    The open-loop optima (the slowest cases) and the HJB cases share one process pool.

    Parameters
    ----------
    settings : Table2Settings, optional
        Default :meth:`Table2Settings.paper`.
    cache : Cache
    jobs : int, optional
    progress : Progress or bool

    Returns
    -------
    Table2Result
    """
    from .experiments import run_experiments

    settings = Table2Settings.paper() if settings is None else settings
    return run_experiments(None, settings, cache=cache, jobs=jobs, progress=progress,
                           name="table2").table2
