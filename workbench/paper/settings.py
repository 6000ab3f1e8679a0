"""The paper's two experiments as study settings, and their problems.

Table 1 is a study of the linear advection-diffusion example with a value test (errors of
``v_hat`` against ``x'Px`` at 50 seeded states in ``|x|_inf <= 0.2``), the paper's box and
closed loops only from the control figure's state ``0.2 (B + C')`` at the figure rank.
Table 2 is a study of the Burgers example from ``x01`` and ``x02`` with every reference row.
``quick`` keeps the problems (n = 61) and shrinks the HJB grids, the hold and the open-loop
transcription, for tests and ``python -m workbench paper --quick``.

Either table runs with either solver (``solver='grid'``, the paper's, or ``'polynomial'``,
which adds the ranks :data:`EXTENDED_RANKS`). Beside the paper's rows the paper run adds
:func:`exact_rows` (Table 2 with the exact minimizer) and :func:`polynomial_columns` (the
polynomial solver at l = 6 and 8).
"""

from __future__ import annotations

import dataclasses
import math

from ..openloop import OpenLoopSettings
from ..registry import METHODS
from ..settings import ReductionSettings, hjb_table
from ..studies import StudySettings, ValueTest

__all__ = ["table1_settings", "table2_settings", "table1_problem", "table2_problem", "paper_scheme",
           "exact_rows", "polynomial_columns", "beside", "table1_spaces", "table2_spaces", "FIGURE_RANK", "EXTENDED_RANKS", "TABLE1_POLYNOMIAL",
           "TABLE2_POLYNOMIAL"]

#: Rank of the value and control figures of Table 1 (the paper's l = 3).
FIGURE_RANK = 3
_A = 0.2  # Table 1: radius of the test cube and of the paper's box
#: The ranks the polynomial solver adds to both tables (beyond the grids' l <= 4).
EXTENDED_RANKS = (6, 8)
#: The polynomial solver's space per rank, ``(rank, degree, index_set)``, for Table 1 (the
#: paper's box, discount 0; full settings, then ``quick``) and Table 2 (Burgers). Table 2 at
#: l = 8: total degree 6 (3003 functions), measured against the open-loop optimum with the
#: exact minimizer at +0.064 % / +0.024 % from x01 / x02 (degree 4: +0.361 % / +0.017 %;
#: ``benchmarks/bench_polynomial.py --cases burgers-8,burgers-8-deg6 --refine none``).
TABLE1_POLYNOMIAL = ((1, 12, "total"), (2, 10, "total"), (3, 8, "total"), (4, 8, "total"), (6, 8, "total"),
                     (8, 24, "hyperbolic"))
TABLE1_POLYNOMIAL_QUICK = ((1, 8, "total"), (2, 6, "total"), (3, 6, "total"), (4, 4, "total"),
                           (6, 4, "total"), (8, 4, "total"))
TABLE2_POLYNOMIAL = ((1, 8, "total"), (2, 8, "total"), (3, 6, "total"), (4, 6, "total"), (6, 6, "total"),
                     (8, 6, "total"))
TABLE2_POLYNOMIAL_QUICK = ((1, 6, "total"), (2, 4, "total"), (3, 4, "total"), (4, 4, "total"),
                           (6, 4, "total"), (8, 4, "total"))


def table1_problem():
    """The linear example (n = 61) with the initial states of its figures: ``'figure'``
    (``0.2`` on ``(-0.8, -0.6)``) and ``'control_figure'`` (``0.2 (B + C')``)."""
    import problems

    p = problems.advection_diffusion()
    lin = p.linearize()
    states = dict(p.initial_states, control_figure=_A * (lin.B[:, 0] + lin.C[0]))
    return dataclasses.replace(p, initial_states=states)


def table2_problem():
    """The Burgers example (n = 61) with its initial states ``x01``, ``x02``, ``figure``."""
    import problems

    return problems.burgers()


def table1_spaces(quick: bool = False) -> tuple:
    """The polynomial solver's spaces of Table 1 (:data:`TABLE1_POLYNOMIAL`, or the quick ones)."""
    return TABLE1_POLYNOMIAL_QUICK if quick else TABLE1_POLYNOMIAL


def table2_spaces(quick: bool = False) -> tuple:
    """The polynomial solver's spaces of Table 2 (:data:`TABLE2_POLYNOMIAL`, or the quick ones)."""
    return TABLE2_POLYNOMIAL_QUICK if quick else TABLE2_POLYNOMIAL


def _ranks(solver: str) -> tuple:
    return (1, 2, 3, 4) + (EXTENDED_RANKS if solver == "polynomial" else ())


def table1_settings(quick: bool = False, *, solver: str = "grid", minimizer: str = "set") -> StudySettings:
    """Table 1: HJB grids 201, 61^2, 25^3, 13^4 and 301 controls in [-2, 2] (``quick``: 51,
    21^2, 9^3, 7^4 and 101 controls; control figure on a 0.01 grid with hold 0.05).

    ``solver='polynomial'``: l = 1, 2, 3, 4, 6, 8 in the spaces :data:`TABLE1_POLYNOMIAL`;
    ``minimizer``: of the feedback and the polynomial solver (the paper's: ``'set'``).
    """
    grid = ((1, 51), (2, 21), (3, 9), (4, 7)) if quick else ((1, 201), (2, 61), (3, 25), (4, 13))
    controls = (-2.0, 2.0, 101 if quick else 301)
    table = hjb_table(_ranks(solver), solver, grid=grid, polynomial=table1_spaces(quick),
                      minimizer=minimizer)
    red = ReductionSettings(methods=METHODS.names, ranks=_ranks(solver), hjb=table, controls=controls,
                            box="paper", a=_A, box_margin=0.0, snapshot_T=2 * math.pi,
                            snapshot_dt=1e-3, snapshot_integrator="euler", box_growth=0, diagnosis=False)
    return StudySettings(
        reduction=red, initial_states=(), figure_states=("control_figure",),
        figure_cases=tuple((m, FIGURE_RANK) for m in METHODS.names),
        T=1.5, dt=1e-2 if quick else 1e-3, hold=5e-2 if quick else 1e-2, integrator="radau",
        baselines=("LQR",), value_test=ValueTest(a=_A, vectors=50, seed=0),
    )


def table2_settings(quick: bool = False, *, solver: str = "grid", minimizer: str = "set") -> StudySettings:
    """Table 2: grids 201, 51^2, 21^3, 13^4, 41 controls in [-5, 5], hold 0.01 on a 1e-3 grid
    (``quick``: 41, 15^2, 9^3, 7^4, hold 0.05 on a 0.01 grid, 100 open-loop intervals).

    ``solver='polynomial'``: l = 1, 2, 3, 4, 6, 8 in the spaces :data:`TABLE2_POLYNOMIAL`;
    ``minimizer``: of the feedback and the polynomial solver (the paper's: ``'set'``).
    """
    grid = ((1, 41), (2, 15), (3, 9), (4, 7)) if quick else ((1, 201), (2, 51), (3, 21), (4, 13))
    table = hjb_table(_ranks(solver), solver, grid=grid, polynomial=table2_spaces(quick),
                      minimizer=minimizer)
    red = ReductionSettings(methods=("Ricc", "POD", "BT", "PODadj"), ranks=_ranks(solver), hjb=table,
                            controls=(-5.0, 5.0, 41), box="trajectories", a=0.8, box_margin=0.2,
                            snapshot_T=2 * math.pi, snapshot_dt=1e-3, snapshot_integrator="euler",
                            box_growth=0, diagnosis=False)
    return StudySettings(
        reduction=red, initial_states=("x01", "x02"), figure_states=("figure",),
        figure_cases=(("Ricc", 4),), T=5.0, dt=1e-2 if quick else 1e-3,
        hold=5e-2 if quick else 1e-2, integrator="radau",
        baselines=("LQR", "uncontrolled", "open_loop", "LQR_snapped"),
        open_loop=OpenLoopSettings(formulation="shooting", elements=1, degree=3, tol=1e-8,
                                   max_iter=500, starts=("lqr",)), validation_rtol=1e-4,
    )


def paper_scheme(settings: StudySettings) -> StudySettings:
    """Table 1 settings with the paper's HJB scheme (multilinear interpolation, explicit
    Euler foot: ``hjb.GridSettings.paper()``) on the same grids, without the figure runs."""
    r = settings.reduction
    table = {k: dataclasses.replace(e, settings=e.settings.replace(interpolation="linear",
                                                                   scheme="euler"))
             for k, e in r.hjb}
    red = dataclasses.replace(r, hjb=table)
    return dataclasses.replace(settings, reduction=red, figure_cases=(), figure_states=(),
                               baselines=())


def _beside(settings: StudySettings, reduction: ReductionSettings) -> StudySettings:
    """Settings of rows or columns shown beside a table: no figure runs, and of the reference
    rows only the open-loop optimum (the same cases as the table's, so run once). The figure
    states stay: they span the table's 'trajectories' box, so rows beside it solve on the
    same box (and a grid row shares the table's HJB solve, :func:`workbench.cases.solve_key`)."""
    return dataclasses.replace(settings, reduction=reduction, figure_cases=(),
                               baselines=tuple(b for b in settings.baselines if b == "open_loop"))


def exact_rows(settings: StudySettings, *, methods: tuple = ("Ricc",)) -> StudySettings:
    """The table's settings with the exact minimizer (same solver, grids and ranks), for
    ``methods``: the rows beside the paper's discrete-set rows."""
    r = settings.reduction
    red = dataclasses.replace(r.with_hjb(minimizer="exact"),
                              methods=tuple(m for m in r.methods if m in methods))
    return _beside(settings, red)


def polynomial_columns(settings: StudySettings, *, spaces: tuple, minimizer: str = "set",
                       ranks: tuple = EXTENDED_RANKS, methods: tuple | None = None) -> StudySettings:
    """The table's settings with the polynomial solver at ``ranks`` (default l = 6, 8) in
    ``spaces`` (``(rank, degree, index_set)``, e.g. :func:`table2_spaces`): the columns
    beyond the grids' l <= 4."""
    r = settings.reduction
    red = r.with_hjb("polynomial", ranks=tuple(ranks), polynomial=spaces, minimizer=minimizer)
    red = dataclasses.replace(red, methods=r.methods if methods is None else
                              tuple(m for m in r.methods if m in methods))
    return _beside(settings, red)


def beside(table1: StudySettings | None, table2: StudySettings | None, *,
           extended: bool = False, quick: bool = False) -> tuple[tuple, tuple]:
    """The studies shown beside Table 1 and Table 2 in the paper run.

    Table 2 gets the exact minimizer's rows for Ricc (:func:`exact_rows`; for every method
    with ``extended``) unless it uses the exact minimizer itself. With ``extended``, tables
    of the grid solver also get the polynomial solver's columns at :data:`EXTENDED_RANKS`
    (:func:`polynomial_columns`; Table 2 with either minimizer).

    Returns
    -------
    (table1_extra, table2_extra) : tuples of StudySettings
    """
    extra1, extra2 = [], []
    if table2 is not None and table2.reduction.minimizer == "set":
        extra2.append(exact_rows(table2, methods=METHODS.names if extended else ("Ricc",)))
    if extended:
        if table1 is not None and table1.reduction.solver == "grid":
            extra1.append(polynomial_columns(table1, spaces=table1_spaces(quick),
                                             minimizer=table1.reduction.minimizer))
        if table2 is not None and table2.reduction.solver == "grid":
            extra2 += [polynomial_columns(table2, spaces=table2_spaces(quick), minimizer=m)
                       for m in ("set", "exact")]
    return tuple(extra1), tuple(extra2)

