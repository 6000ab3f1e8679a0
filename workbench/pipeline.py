"""The steps every HJB case shares: basis, reduced model, box, HJB solve.

Pure functions of a case (:mod:`workbench.settings`); they rebuild the CasADi problem from
its name, so they run unchanged in worker processes.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

import hjb
import problems
import reduction

from .feedback import build_problem

__all__ = ["Reduced", "reduce_case", "solve_case", "snapshot_control", "plain"]


def snapshot_control(m: int):
    """The paper's snapshot input ``u(t) = sin t`` in every control component."""
    return lambda t: np.full(m, np.sin(t))


def plain(x: Any) -> Any:
    """NumPy scalars and arrays as JSON-ready Python floats, ints and lists."""
    if isinstance(x, dict):
        return {str(k): plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, np.ndarray):
        return plain(x.tolist())
    if isinstance(x, (np.bool_, bool)):
        return bool(x)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.floating, float)):
        return float(x)
    return x


@dataclass(frozen=True, eq=False)
class Reduced:
    """A problem, its basis and reduced model for one case.

    Attributes
    ----------
    problem : problems.Problem
    basis : reduction.Basis
    model : reduction.ReducedModel
    seconds : float
        Time for the basis and the projection.
    """

    problem: problems.Problem
    basis: reduction.Basis
    model: reduction.ReducedModel
    seconds: float


@functools.lru_cache(maxsize=4)
def shared_problem(name: str, options: tuple) -> problems.Problem:
    """``build_problem(name, options)``, memoized per process (a Problem is immutable)."""
    return build_problem(name, options)


@functools.lru_cache(maxsize=16)
def full_basis(name: str, options: tuple, method: str, snapshot_T: float,
               snapshot_dt: float) -> reduction.Basis:
    """All vectors of one method's basis (rank 1 stored; :meth:`Basis.truncate` gives any
    rank, from the same SVD / Gramians / Riccati solve). Memoized per process.

    POD and POD-adjoint use the paper's snapshot run: ``u = sin t`` on ``[0, snapshot_T]``
    from the set point, explicit Euler with step ``snapshot_dt``; POD-adjoint uses the
    adjoint snapshots only (the variant ``reduction`` documents as the paper's). BT and Ricc
    use the linearization at the set point.
    """
    p = shared_problem(name, options)
    opts: dict[str, Any] = {}
    if method in ("POD", "PODadj"):
        opts = dict(control=snapshot_control(p.m), T=snapshot_T, dt=snapshot_dt)
        if method == "PODadj":
            opts["snapshots"] = "adjoint"
    return reduction.compute_basis(p, method, 1, options=opts)


def reduce_case(case: Any) -> Reduced:
    """Basis ``case.method`` of rank ``case.rank`` (see :func:`full_basis`) and the
    projected model."""
    start = time.perf_counter()
    p = shared_problem(case.problem, case.problem_options)
    basis = full_basis(case.problem, case.problem_options, case.method, case.snapshot_T,
                       case.snapshot_dt).truncate(case.rank)
    model = reduction.project(p, basis)
    return Reduced(problem=p, basis=basis, model=model, seconds=time.perf_counter() - start)


def control_set(case: Any) -> np.ndarray:
    """The discrete control set ``(count, 1)`` of ``case.controls = (lo, hi, count)``."""
    lo, hi, count = case.controls
    return np.linspace(lo, hi, count)[:, None]


def solve_case(case: Any, red: Reduced, lo: np.ndarray, hi: np.ndarray) -> hjb.HJBSolution:
    """The reduced HJB on ``Grid.uniform(lo, hi, (case.nodes,) * rank)`` with the solver's
    defaults (plus ``case.hjb_options``), discount of the problem, progress off."""
    grid = hjb.Grid.uniform(lo, hi, case.nodes_shape())
    options = dict(case.hjb_options)
    options.setdefault("progress", False)
    return hjb.solve(red.model.f, red.model.g, grid, control_set(case),
                     discount=red.problem.discount, **options)


def hjb_numbers(sol: hjb.HJBSolution) -> dict:
    """Diagnostics of a solve for the cache and the report."""
    return plain(dict(
        converged=sol.converged, iterations=sol.iterations, residual=sol.residual,
        hjb_dt=sol.dt, grid_shape=list(sol.grid.shape), grid_lo=list(sol.grid.lo),
        grid_hi=list(sol.grid.hi), hjb_seconds=sol.timings.total, interpolation=sol.interpolation,
        scheme=sol.scheme, method=sol.method, message=sol.message,
    ))
