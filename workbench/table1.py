"""Table 1: value-function errors on the linear example, split into projection and solver.

For each method and rank l the HJB of the reduced model is solved on the box Theta_l and
``v_hat(x) = v_l(W'x)`` is compared with three numbers at seeded test states x uniform in
``|x|_inf <= a`` (a = 0.2):

* ``hjb_error``: mean ``|v_hat(x) - x'Px| / x'Px`` (the paper's Table 1 number; ``x'Px`` from
  the full ARE is exact for this linear-quadratic problem);
* ``projection_error``: mean ``|z'P_l z - x'Px| / x'Px`` with ``z = W'x`` and ``P_l`` from the
  reduced ARE: the error of the basis alone, no HJB (``reduction.projection_errors``);
* ``discretization_error``: mean ``|v_hat(x) - z'P_l z| / z'P_l z``: the HJB solver's error
  against the exact value of the reduced problem (unbounded controls; the set [-2, 2] is
  not active at the test states' optimal controls unless ``saturated`` says otherwise).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

import problems
import reduction

from .cache import Cache
from .feedback import HJBFeedback, linear_feedback, outside_fraction
from .paper_values import TABLE1 as PAPER_TABLE1
from .pipeline import control_set, hjb_numbers, plain, reduce_case, solve_case
from .settings import Table1Case, Table1Settings, as_dict
from .sweep import Progress, find_result

__all__ = ["run_case", "table1", "Table1Result", "figure_state"]


def figure_state(problem: problems.Problem, a: float) -> np.ndarray:
    """The control figure's initial state ``a (B + C')`` (paper: ``0.2 (B + C')``)."""
    lin = problem.linearize()
    return a * (lin.B[:, 0] + lin.C[0])


def run_case(case: Table1Case) -> tuple[dict, dict]:
    """Compute one Table 1 entry (pure function of the case; see the module docstring).

    Returns
    -------
    numbers : dict
        The three errors, oracle means, HJB diagnostics, timings.
    arrays : dict
        Per test vector: ``v_hjb``, ``v_exact`` (x'Px), ``v_reduced`` (reduced ARE); at
        ``a e_i``: ``ei_hjb``, ``ei_exact``, ``ei_reduced``; ``basis_values``, ``first_vector``;
        with ``control_figure``: ``t``, ``u_hjb``, ``u_lqr`` from ``a (B + C')``.
    """
    if case.box != "paper":
        raise ValueError(f"Table 1 uses box='paper' (the test set is the cube |x|_inf <= a), got {case.box!r}")
    red = reduce_case(case)
    p, basis = red.problem, red.basis
    lo, hi = reduction.reduced_box(basis, case.a)
    sol = solve_case(case, red, lo, hi)
    lin = p.linearize()
    full = reduction.lqr(lin.A, lin.B, lin.Q, lin.R, S=lin.S, discount=lin.discount)
    X = reduction.cube_samples(p.n, case.a, case.test_vectors, seed=case.test_seed)
    pe = reduction.projection_errors(p, basis, X, full=full)
    v = sol.value(basis.reduce(X))
    E = case.a * np.eye(p.n)
    pe_e = reduction.projection_errors(p, basis, E, full=full)
    v_e = sol.value(basis.reduce(E))
    # Would the reduced LQR control leave the control set at the test states?
    u_red = pe.reduced_lqr.feedback(basis.reduce(X))
    lo_u, hi_u = case.controls[0], case.controls[1]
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
        basis_seconds=red.seconds,
        box_lo=lo, box_hi=hi,
        **hjb_numbers(sol),
    )
    arrays = dict(v_hjb=v, v_exact=pe.full, v_reduced=pe.reduced, ei_hjb=v_e,
                  ei_exact=pe_e.full, ei_reduced=pe_e.reduced,
                  basis_values=np.asarray(basis.values), first_vector=basis.V[:, 0])
    if case.control_figure:
        x0 = figure_state(p, case.a)
        fb = HJBFeedback(problem=p, W=basis.W, gradient=sol.gradient, controls=control_set(case),
                         lo=lo, hi=hi)
        kw = dict(method="radau", dt=case.figure_dt, hold=case.figure_hold)
        tr = problems.simulate(p, x0, case.figure_T, feedback=fb, **kw)
        ref = problems.simulate(p, x0, case.figure_T, feedback=linear_feedback(full.K), method="radau",
                                dt=case.figure_dt)
        per = int(round(case.figure_hold / case.figure_dt))
        arrays.update(t=tr.t, u_hjb=tr.u[:, 0], u_lqr=ref.u[:, 0], z_hjb=tr.z[:, 0], z_lqr=ref.z[:, 0])
        numbers.update(figure_cost_hjb=tr.cost, figure_cost_lqr=ref.cost,
                       figure_value_exact=float(full.value(x0)),
                       figure_outside=outside_fraction(basis.W, lo, hi, tr.y[::per]))
    return plain(numbers), arrays


@dataclass(frozen=True, eq=False)
class Table1Result:
    """Table 1 and what produced it.

    Attributes
    ----------
    settings : Table1Settings
    cases : list of Table1Case
    results : list of CachedResult
        In the order of ``cases``.
    seconds : float
        Wall time of the sweep (cache hits included).
    """

    settings: Table1Settings
    cases: list
    results: list
    seconds: float

    def entry(self, method: str, rank: int):
        """The cached result of one method and rank."""
        return find_result(self.cases, self.results, "Table 1", method=method, rank=rank)

    def column(self, method: str, name: str) -> list[float]:
        """``numbers[name]`` over the ranks of one method."""
        return [self.entry(method, r).numbers[name] for r in self.settings.ranks]

    def to_json(self) -> dict:
        """The ``--json`` layout: ``{"table": "1", "settings": ..., "rows": {method: {...}}}``."""
        rows = {}
        for m in self.settings.methods:
            rows[m] = {
                "hjb_error": self.column(m, "hjb_error"),
                "projection_error": self.column(m, "projection_error"),
                "discretization_error": self.column(m, "discretization_error"),
                "paper": [PAPER_TABLE1[m].get(r) for r in self.settings.ranks],
            }
        return {"table": "1", "settings": as_dict(self.settings), "rows": rows}


def table1(
    settings: Table1Settings | None = None,
    *,
    cache: Cache,
    jobs: int | None = None,
    progress: Progress | bool = True,
) -> Table1Result:
    """Run (or load) Table 1.

    Parameters
    ----------
    settings : Table1Settings, optional
        Default :meth:`Table1Settings.paper`.
    cache : Cache
    jobs : int, optional
        Worker processes (default: the available cores).
    progress : Progress or bool

    Returns
    -------
    Table1Result
    """
    from .experiments import run_experiments

    settings = Table1Settings.paper() if settings is None else settings
    return run_experiments(settings, None, cache=cache, jobs=jobs, progress=progress,
                           name="table1").table1
