"""The steps every HJB case shares: basis, reduced model, box, HJB solve, LQR.

Pure functions of a :class:`~workbench.settings.ReductionCase`; they rebuild the problem
from its spec, so they run unchanged in worker processes. Per-process memos
(``functools.lru_cache``) share a problem's full basis and LQR between the cases a worker
runs.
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

from .problemspec import ProblemSpec
from .registry import BOXES, METHODS
from .settings import plain

__all__ = ["Reduced", "reduce_case", "solve_case", "control_set", "full_lqr", "plain"]

_BOX_DT = 0.05  # output spacing of the reference trajectories that span a 'trajectories' box


def snapshot_control(m: int):
    """The paper's snapshot input ``u(t) = sin t`` in every control component."""
    return lambda t: np.full(m, np.sin(t))


def snapshot_options(problem: problems.Problem, T: float, dt: float, integrator: str) -> dict:
    """``reduction.pod`` options of the snapshot run (registry entry of ``'POD'``)."""
    return dict(control=snapshot_control(problem.m), T=T, dt=dt, method=integrator)


def adjoint_snapshot_options(problem: problems.Problem, T: float, dt: float, integrator: str) -> dict:
    """``reduction.pod_adjoint`` options: the same run, adjoint snapshots only."""
    return dict(snapshot_options(problem, T, dt, integrator), snapshots="adjoint")


def no_options(problem: problems.Problem, T: float, dt: float, integrator: str) -> dict:
    """BT and the Riccati basis use the linearization at the set point: no options."""
    return {}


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


@functools.lru_cache(maxsize=16)
def full_basis(spec: ProblemSpec, method: str, snapshot_T: float, snapshot_dt: float,
               snapshot_integrator: str, bt_shift: float = 0.0) -> reduction.Basis:
    """All vectors of one method's basis (rank 1 requested; :meth:`Basis.truncate` gives any
    rank from the same SVD / Gramians / Riccati solve). Memoized per process.

    POD and POD-adjoint use the snapshot run ``u = sin t`` on ``[0, snapshot_T]`` from the
    set point; POD-adjoint uses the adjoint snapshots only. BT and Ricc use the
    linearization at the set point. A problem with a non-diagonal mass matrix, which explicit
    Euler refuses, takes ``snapshot_integrator='auto'`` in place of ``'euler'`` (Radau IIA;
    the basis's ``info['integrator_reason']`` says so).
    """
    p = spec.build()
    if snapshot_integrator == "euler" and p.mass is not None and problems.mass_diagonal(p) is None:
        snapshot_integrator = "auto"
    options = METHODS[method](p, snapshot_T, snapshot_dt, snapshot_integrator)
    if method == "BT" and bt_shift:
        options = dict(options, shift=bt_shift)
    return reduction.compute_basis(p, method, 1, options=options)


def reduce_case(case: Any) -> Reduced:
    """Basis ``case.method`` of rank ``case.rank`` (see :func:`full_basis`) and the
    projected model."""
    start = time.perf_counter()
    p = case.problem.build()
    basis = full_basis(case.problem, case.method, case.snapshot_T, case.snapshot_dt,
                       case.snapshot_integrator, case.bt_shift).truncate(case.rank)
    model = reduction.project(p, basis)
    return Reduced(problem=p, basis=basis, model=model, seconds=time.perf_counter() - start)


@functools.lru_cache(maxsize=8)
def full_lqr(spec: ProblemSpec) -> reduction.LQRResult:
    """Discounted LQR of the problem's linearization at the set point (unbounded control),
    ``reduction.LQRResult.from_problem``; memoized per process."""
    return reduction.LQRResult.from_problem(spec.build())


def linear_law(K: np.ndarray):
    """``y -> -K y``."""
    K = np.asarray(K, dtype=float)
    return lambda y: -(K @ y)


@functools.lru_cache(maxsize=8)
def reference_trajectories(spec: ProblemSpec, states: tuple, T: float) -> np.ndarray:
    """States (rows) of the uncontrolled and LQR closed-loop runs from ``states``.

    Radau, output every 0.05; the LQR feedback is unbounded and continuous. A pure
    function of its arguments (memoized per process, the sweep's cases share it).
    """
    p = spec.build()
    lq = full_lqr(spec)
    rows = []
    for s in states:
        x0 = p.initial_states[s]
        rows.append(problems.simulate(p, x0, T, method="radau", dt=_BOX_DT).y)
        rows.append(problems.simulate(p, x0, T, feedback=linear_law(lq.K), method="radau",
                                      dt=_BOX_DT).y)
    Y = np.vstack(rows)
    Y.setflags(write=False)
    return Y


def paper_box(case: Any, basis: reduction.Basis, *, states: tuple = (), T: float = 0.0):
    """``[-a |w_i|_1, a |w_i|_1]``: contains ``W'x`` for every ``|x|_inf <= a``."""
    return reduction.reduced_box(basis, case.a)


def trajectory_box(case: Any, basis: reduction.Basis, *, states: tuple = (), T: float = 0.0):
    """The box around ``W'y(t)`` of the uncontrolled and LQR runs from ``states`` on
    ``[0, T]``, widened by ``case.box_margin`` times its width per side."""
    if not states or not T > 0:
        raise ValueError("box='trajectories' needs the box states and a horizon T > 0 (a study "
                         "passes its initial states); use box='paper' without closed loops")
    Y = reference_trajectories(case.problem, tuple(states), float(T))
    return reduction.box_from_states(basis, Y, coverage=1.0, margin=case.box_margin)


def hjb_box(case: Any, basis: reduction.Basis, *, states: tuple = (), T: float = 0.0):
    """The HJB box of ``case.box`` (:data:`workbench.registry.BOXES`)."""
    return BOXES[case.box](case, basis, states=states, T=T)


def control_set(case: Any) -> np.ndarray:
    """The discrete control set ``(K, m)`` of ``case.controls``: the product of ``count``
    equidistant values per component."""
    return hjb.control_grid(*case.controls)


def solve_case(case: Any, red: Reduced, lo: np.ndarray, hi: np.ndarray) -> hjb.HJBResult:
    """The reduced HJB on the box ``[lo, hi]`` with the case's solver (``case.hjb``: a
    :class:`~workbench.GridHJB` or :class:`~workbench.PolynomialHJB`), the problem's
    discount."""
    return case.hjb.solve(red.model.f, red.model.g, (lo, hi), control_set(case),
                          discount=red.problem.discount)


def hjb_numbers(sol: hjb.HJBResult) -> dict:
    """Diagnostics of a solve for the cache and the report (the grid solver's keys as they
    were before the polynomial solver; the polynomial solver's with its own)."""
    common = dict(converged=sol.converged, iterations=sol.iterations, residual=sol.residual,
                  hjb_seconds=sol.timings.total, message=sol.message)
    if isinstance(sol, hjb.PolynomialSolution):
        return plain(dict(
            common, grid_lo=list(sol.lo), grid_hi=list(sol.hi), degree=sol.degree,
            index_set=sol.index_set, family=sol.family, basis_size=sol.size,
            points=int(sol.points.shape[0]), condition=sol.condition,
            equation_residual=sol.equation_residual, minimizer=sol.minimizer,
            sampling=sol.sampling, weighting=sol.weighting, status=sol.status,
            indicator=sol.indicator, indicator_max=sol.indicator_max, refine=sol.refine,
        ))
    return plain(dict(
        common, hjb_dt=sol.dt, grid_shape=list(sol.grid.shape), grid_lo=list(sol.grid.lo),
        grid_hi=list(sol.grid.hi), interpolation=getattr(sol, "interpolation", ""),
        scheme=getattr(sol, "scheme", ""), method=getattr(sol, "method", ""),
    ))
