"""A study of one problem: bases x ranks, reduced HJBs, full-order closed loops, references.

For every basis method and rank a :class:`StudyCase` builds the basis, the reduced model
and its HJB box, solves the reduced HJB equation (on a grid, ``hjb.solve``, or with a
polynomial value function, ``hjb.solve_polynomial``), and simulates the full model under the
feedback ``u_hat(x) = argmin_u {f(x,u) . W Dv_l(W'x) + g(x,u)}`` (over the control set, or
exactly with ``minimizer='exact'``) from each initial state
(stiff integrator, zero-order hold, trapezoidal discounted cost). Reference rows
(:class:`BaselineCase`, :data:`workbench.registry.BASELINES`) per initial state: the
full-order LQR law of the linearization (unbounded), the same law snapped to the control
set, no control, and the bounded open-loop optimum (Ipopt), which no bounded held feedback
may beat (:func:`workbench.validation.study_gaps`). With a :class:`ValueTest` each case also
measures its value function against ``x'Px`` of the linearization at random test states
(exact for a linear-quadratic problem), split into the basis' projection error and the
solver's error.

:func:`study` runs all of it through the cache on Dask (:func:`workbench.sweep.run_cases`)
and returns a :class:`StudyResult`; ``python -m workbench study MODULE:FUNCTION`` is the
same from the command line.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from .cases import BaselineCase, StudyCase, ValueTest, failed_numbers, run_any, solve_key
from .problemspec import ProblemSpec
from .openloop import OpenLoopSettings
from .registry import BASELINES, INTEGRATORS
from .settings import (OMIT_DEFAULT, ReductionSettings, as_dict, check_positive, default_nodes,
                       plain)

__all__ = ["study", "StudySettings", "StudyResult", "sweep_order", "work"]

#: Values per control component when ``controls`` is not given.
DEFAULT_CONTROL_COUNT = 21


def _multiple(name: str, value: float, of_name: str, of: float) -> None:
    k = value / of
    if abs(k - round(k)) > 1e-9 * k or round(k) < 1:
        raise ValueError(f"{name}={value} must be a positive multiple of {of_name}={of}")


@dataclass(frozen=True)
class StudySettings:
    """Everything a study runs, apart from the problem.

    Attributes
    ----------
    reduction : ReductionSettings
        Methods, ranks, HJB grid or polynomial space per rank, control set, box, snapshot
        run, solver, minimizer.
    initial_states : tuple of str
        The tables' columns (names of the problem's initial states); empty: all of the
        problem's initial states (:func:`study` fills them in).
    figure_states : tuple of str
        Extra states simulated for figures only: by the ``figure_cases`` and the LQR and
        uncontrolled rows.
    figure_cases : tuple of (method, rank)
    T, dt, hold : float
        Closed loops on ``[0, T]``: the feedback is sampled every ``hold`` and held;
        ``dt`` is the output grid of the trapezoidal cost (``hold`` a multiple of ``dt``,
        ``T`` a multiple of ``hold``).
    integrator : {'radau', 'bdf'}
    baselines : tuple of str
        Reference rows (:data:`workbench.registry.BASELINES`); ``'open_loop'`` gives the
        gaps and verdicts.
    open_loop : workbench.OpenLoopSettings
        How the open-loop optimum is solved (:func:`workbench.open_loop_optimum`: collocation
        or shooting, the optimizer's tolerance and iteration limit); its control intervals
        equal the hold (``T / hold``), so every held feedback is a feasible point of it.
        A study starts it from the LQR closed loop only (``starts=('lqr',)``; the
        uncontrolled run as the fallback), where the function's default adds the uncontrolled
        start: measured on Burgers (100 intervals, x01 and x02) both starts reach the same
        optimum to 1e-9, and the uncontrolled one takes 2-4x longer.
    validation_rtol : float
        Relative allowance of the open-loop check beyond the transcription error.
    value_test : ValueTest or None
    """

    reduction: ReductionSettings = ReductionSettings()
    initial_states: tuple = ()
    figure_states: tuple = ()
    figure_cases: tuple = ()
    T: float = 5.0
    dt: float = 1e-2
    hold: float = 5e-2
    integrator: str = "radau"
    baselines: tuple = BASELINES.names
    open_loop: OpenLoopSettings = OpenLoopSettings(starts=("lqr",))
    validation_rtol: float = 1e-4
    value_test: ValueTest | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__.__get__(self)
        if not isinstance(self.reduction, ReductionSettings):
            raise TypeError(f"reduction must be a ReductionSettings, got {type(self.reduction).__name__}")
        INTEGRATORS.check(self.integrator)
        if not isinstance(self.open_loop, OpenLoopSettings):
            raise TypeError(f"open_loop must be a workbench.OpenLoopSettings, got "
                            f"{type(self.open_loop).__name__}")
        for name in ("T", "dt", "hold", "validation_rtol"):
            check_positive(name, getattr(self, name))
        _multiple("hold", self.hold, "dt", self.dt)
        _multiple("T", self.T, "hold", self.hold)
        for b in self.baselines:
            BASELINES.check(b)
        states = tuple(self.initial_states)
        extra = tuple(s for s in self.figure_states if s not in states)
        cases = tuple(tuple(c) for c in self.figure_cases)
        for m, r in cases:
            if m not in self.reduction.methods or r not in self.reduction.ranks:
                raise ValueError(f"figure_cases entry ({m!r}, {r}) is not among methods "
                                 f"{list(self.reduction.methods)} x ranks {list(self.reduction.ranks)}")
        if self.value_test is not None and not isinstance(self.value_test, ValueTest):
            raise TypeError(f"value_test must be a ValueTest or None, got {type(self.value_test).__name__}")
        set_("initial_states", states)
        set_("figure_states", extra)
        set_("figure_cases", cases)
        set_("baselines", tuple(self.baselines))

    @property
    def intervals(self) -> int:
        """Open-loop control intervals, ``T / hold``."""
        return int(round(self.T / self.hold))

    def cases(self, problem: ProblemSpec) -> list[StudyCase]:
        """One case per method and rank (each: one HJB solve, all its closed loops)."""
        r = self.reduction
        box_states = self.initial_states + self.figure_states
        if r.box == "trajectories" and not box_states:
            raise ValueError("box='trajectories' spans the closed loops from the initial states; "
                             "pass initial_states or use box='paper'")
        boxed = box_states if r.box == "trajectories" else ()
        out = []
        for m in r.methods:
            for k in r.ranks:
                states = self.initial_states + (self.figure_states if (m, k) in self.figure_cases else ())
                out.append(StudyCase(
                    reduction=r.case(problem, m, k), initial_states=states, box_states=boxed,
                    T=self.T, dt=self.dt, hold=self.hold, integrator=self.integrator,
                    value_test=self.value_test, states=problem.state_keys(dict.fromkeys(states + boxed))))
        return out

    def baseline_cases(self, problem: ProblemSpec) -> list[BaselineCase]:
        """The open-loop optimum per initial state (slowest, first), LQR and uncontrolled
        runs for every initial and figure state, LQR snapped per initial state."""
        common = dict(problem=problem, T=self.T, dt=self.dt, hold=self.hold, integrator=self.integrator)
        out = []
        if "open_loop" in self.baselines:
            out += [BaselineCase(baseline="open_loop", initial_state=s, intervals=self.intervals,
                                 open_loop=self.open_loop, states=problem.state_keys((s,)), **common)
                    for s in self.initial_states]
        states = self.initial_states + self.figure_states
        out += [BaselineCase(baseline=b, initial_state=s, states=problem.state_keys((s,)), **common)
                for b in ("LQR", "uncontrolled") if b in self.baselines for s in states]
        if "LQR_snapped" in self.baselines:
            out += [BaselineCase(baseline="LQR_snapped", initial_state=s, states=problem.state_keys((s,)),
                                 controls=self.reduction.controls, **common)
                    for s in self.initial_states]
        return out


def work(case: Any) -> float:
    """A rough measure of an HJB solve's cost, to order a sweep: the grid's nodes, or for the
    polynomial solver ``K^2 / 300`` (K basis functions; its least squares cost ``3 K^3`` per
    iteration)."""
    if case.solver == "polynomial":
        return case.size ** 2 / 300
    return float(case.size)


#: HJB cases run before the open-loop optima (one per worker of a two-core machine), so that
#: a sweep shows feedbacks first and a slow optimum never holds them back.
FEEDBACKS_FIRST = 2


def sweep_order(cases: Sequence[Any]) -> list:
    """The largest :data:`FEEDBACKS_FIRST` HJB cases (by :func:`work`), then the open-loop
    optima (the slowest baselines), the other HJB cases by work, then the rest; identical
    cases once."""
    opt = [c for c in cases if isinstance(c, BaselineCase) and c.baseline == "open_loop"]
    hjb_cases = sorted((c for c in cases if isinstance(c, StudyCase)), key=lambda c: -work(c.reduction))
    rest = [c for c in cases if c not in opt and not isinstance(c, StudyCase)]
    first = hjb_cases[:FEEDBACKS_FIRST]
    return list(dict.fromkeys(first + opt + hjb_cases[FEEDBACKS_FIRST:] + rest))


def with_progress(case: Any) -> Any:
    """``case`` with its solvers' progress lines on (the HJB solve, the open loop's
    optimizer): an equal case with the same cache key, as ``progress`` is not part of
    either. A running case's lines reach the study's stderr with its label
    (:func:`workbench.sweep.run_cases`)."""
    if isinstance(case, StudyCase):
        solver = case.reduction.hjb
        solver = dataclasses.replace(solver, settings=dataclasses.replace(solver.settings, progress=True))
        return dataclasses.replace(case, reduction=dataclasses.replace(case.reduction, hjb=solver))
    if isinstance(case, BaselineCase) and case.open_loop is not None:
        return dataclasses.replace(case, open_loop=dataclasses.replace(case.open_loop, progress=True))
    return case


# -- the result --------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class StudyResult:
    """A study and what produced it.

    Attributes
    ----------
    name : str
        The problem's name.
    problem : ProblemSpec
    settings : StudySettings
    cases, results : tuples
        HJB cases and their results (same order).
    baselines, baseline_results : tuples
        Reference cases and their results.
    seconds : float
        Wall time of the sweep (cache hits included).
    """

    name: str
    problem: ProblemSpec
    settings: StudySettings
    cases: tuple
    results: tuple
    baselines: tuple
    baseline_results: tuple
    seconds: float

    def __post_init__(self) -> None:
        for name in ("cases", "results", "baselines", "baseline_results"):
            object.__setattr__(self, name, tuple(getattr(self, name)))

    def entry(self, method: str, rank: int):
        """Result of one method and rank (``KeyError`` if not in the study)."""
        for c, r in zip(self.cases, self.results):
            if c.reduction.method == method and c.reduction.rank == rank:
                return r
        raise KeyError(f"no HJB case for method={method!r}, rank={rank}")

    def baseline(self, kind: str, state: str):
        """Result of one reference row and initial state (``KeyError`` if not run)."""
        for c, r in zip(self.baselines, self.baseline_results):
            if c.baseline == kind and c.initial_state == state:
                return r
        raise KeyError(f"no {kind} reference for initial state {state!r}")

    def has_baseline(self, kind: str) -> bool:
        """True if the reference row ``kind`` was run."""
        return any(c.baseline == kind for c in self.baselines)

    @property
    def failures(self) -> list[tuple[str, str]]:
        """``(case, error)`` of every case that raised (its numbers are NaN)."""
        from .sweep import _label

        return [(_label(c), r.numbers["failed"])
                for c, r in zip(self.cases + self.baselines, self.results + self.baseline_results)
                if "failed" in r.numbers]

    def costs(self, method: str, state: str) -> list[float]:
        """Closed-loop costs of one method over the ranks."""
        return [self.entry(method, r).numbers["cost"][state] for r in self.settings.reduction.ranks]

    def column(self, method: str, name: str) -> list:
        """``numbers[name]`` of one method over the ranks."""
        return [self.entry(method, r).numbers[name] for r in self.settings.reduction.ranks]

    @property
    def gaps(self):
        """:func:`workbench.validation.study_gaps` of this study."""
        from .validation import study_gaps

        return study_gaps(self)

    def to_json(self) -> dict:
        """``{"study", "settings", "rows": {method: {state: [cost per rank]}, "LQR": {state:
        cost}, ...}, "gaps": {feedback: {state: {...}}}}`` (plus ``"values"`` with a value
        test, ``"diagnosis"``: per method the numbers behind :func:`workbench.report.cause`,
        per state a list over the ranks, and the spectral abscissae per rank)."""
        s = self.settings
        rows: dict = {m: {x: self.costs(m, x) for x in s.initial_states} for m in s.reduction.methods}
        for kind in ("LQR", "uncontrolled", "open_loop", "LQR_snapped"):
            if self.has_baseline(kind):
                rows[kind] = {x: self.baseline(kind, x).numbers["cost"] for x in s.initial_states}
        doc = {"study": self.name,
               "settings": dict(as_dict(s), problem=as_dict(self.problem)),
               "rows": rows, "gaps": self.gaps.to_json()["rows"]}
        diag = _diagnosis_json(self)
        if diag:
            doc["diagnosis"] = diag
        if s.value_test is not None:
            doc["values"] = {m: {k: self.column(m, k) for k in
                                 ("hjb_error", "projection_error", "discretization_error")}
                             for m in s.reduction.methods}
        if self.failures:
            doc["failures"] = dict(self.failures)
        return plain(doc)


#: Per-state numbers of a case's diagnosis (workbench.cases.run_case) in ``to_json``.
DIAGNOSIS_STATE_KEYS = ("predicted_value", "reduced_cost", "reduced_uncontrolled", "reduced_snapped_lqr_l",
                        "snapped_lqr_l", "initial_projection_error")
DIAGNOSIS_KEYS = ("abscissa", "abscissa_full_lqr", "half_discount")


def _diagnosis_json(result: StudyResult) -> dict:
    """``{method: {key: {state: [per rank]} or [per rank]}}`` of the cases that have them."""
    s = result.settings
    doc = {}
    for m in s.reduction.methods:
        entries = [result.entry(m, r).numbers for r in s.reduction.ranks]
        if not all("reduced_cost" in n for n in entries):
            continue
        doc[m] = {k: {x: [n[k][x] for n in entries] for x in s.initial_states} for k in DIAGNOSIS_STATE_KEYS}
        doc[m].update({k: [n.get(k) for n in entries] for k in DIAGNOSIS_KEYS})
    return doc


# -- the entry point -------------------------------------------------------------------------
def _controls_from(problem, controls) -> tuple:
    if controls is not None and not isinstance(controls, int | np.integer):
        return controls
    count = DEFAULT_CONTROL_COUNT if controls is None else int(controls)
    lo, hi = problem.control_bounds
    bad = [i for i in range(problem.m) if not (np.isfinite(lo[i]) and np.isfinite(hi[i]))]
    if bad:
        raise ValueError(f"problem {problem.name!r} has unbounded controls (component(s) {bad} of "
                         f"control_bounds); pass controls=(lo, hi, count)")
    return tuple((float(lo[i]), float(hi[i]), count) for i in range(problem.m))


def _with_hjb(red: ReductionSettings, ranks: tuple | None, hjb: Any) -> ReductionSettings:
    """``red`` with the ranks and HJB table of :func:`study`'s ``ranks`` and ``hjb``."""
    import hjb as _hjb

    from .solvers import GridHJB, PolynomialHJB

    if hjb is None:
        return red if ranks is None else red.with_hjb(ranks=ranks)
    if isinstance(hjb, str):
        return red.with_hjb(hjb, ranks=ranks)
    if isinstance(hjb, _hjb.GridSettings | _hjb.PolynomialSettings):
        solver = "grid" if isinstance(hjb, _hjb.GridSettings) else "polynomial"
        minimizer = getattr(hjb, "minimizer", None)
        return red.with_hjb(solver, ranks=ranks, settings=hjb, minimizer=minimizer)
    if isinstance(hjb, Mapping) and all(isinstance(k, str) for k in hjb):
        return red.with_hjb(ranks=ranks, **hjb)
    if isinstance(hjb, Mapping) and all(isinstance(v, GridHJB | PolynomialHJB) for v in hjb.values()):
        ranks = tuple(hjb) if ranks is None else ranks
        return dataclasses.replace(red, ranks=ranks, hjb=dict(hjb))
    raise TypeError(
        f"hjb must be 'grid' or 'polynomial', an hjb.GridSettings or hjb.PolynomialSettings, "
        f"a mapping of rank to workbench.GridHJB / PolynomialHJB, or the keywords of "
        f"ReductionSettings.with_hjb (solver, grid, polynomial, minimizer, settings); got "
        f"{type(hjb).__name__} {hjb!r:.80}"
    )


def _with_states(problem, initial_states):
    """The problem whose ``initial_states`` are exactly the study's."""
    if initial_states is None:
        states = dict(problem.initial_states)
    elif isinstance(initial_states, Mapping):
        states = {str(k): np.asarray(v, dtype=float) for k, v in initial_states.items()}
        if len(states) != len(initial_states):
            names = [k for k in initial_states if list(map(str, initial_states)).count(str(k)) > 1]
            raise ValueError(f"initial_states has keys {names!r} with the same name as strings "
                             f"({str(names[0])!r}): one column of the tables each; pass distinct names")
    else:
        raise TypeError(f"initial_states must be a mapping of name to state (n,), got "
                        f"{type(initial_states).__name__}")
    if not states:
        raise ValueError(f"problem {problem.name!r} has no initial_states; pass initial_states="
                         "{'x0': array of shape (n,)}")
    same = (set(states) == set(problem.initial_states)
            and all(np.array_equal(states[k], problem.initial_states[k]) for k in states))
    return problem if same else dataclasses.replace(problem, initial_states=states)


def study(
    problem: Any,
    initial_states: Mapping[str, Any] | None = None,
    *,
    methods: Sequence[str] | None = None,
    ranks: Sequence[int] | None = None,
    T: float | None = None,
    hjb: Any = None,
    controls: Any = None,
    settings: StudySettings | None = None,
    cache: Any = None,
    jobs: Any = None,
    progress: Any = True,
    dry_run: bool = False,
) -> StudyResult | None:
    """Bases x ranks, reduced HJBs and full-order closed loops of a problem, with the LQR,
    uncontrolled and open-loop references, through the cache on Dask.

    A parametric problem (built with ``parameters=``, e.g. :func:`problems.parametric_burgers`)
    is studied at its parameters' defaults, its nominal values: the study of
    ``problem.at()``, named ``'<name>[nu=0.2]'``. For other values pass ``problem.at(nu=...)``;
    one feedback over the whole parameter range (the augmented problem, ``Problem.augmented``,
    and :mod:`reduction.parametric`) is not a study.

    Parameters
    ----------
    problem : problems.Problem
    initial_states : mapping of str to array_like (n,), optional
        The closed loops' initial states (the tables' columns); default the problem's
        ``initial_states``.
    methods : sequence of str, optional
        Basis methods (:data:`workbench.registry.METHODS`); default all four.
    ranks : sequence of int, optional
        Default ``(1, 2, 3)`` (``settings.reduction.ranks``).
    T : float, optional
        Horizon of the closed loops (a multiple of the hold; default 5).
    hjb : str, hjb settings, or mapping, optional
        The reduced HJB solver per rank: ``'grid'`` or ``'polynomial'`` (the solver with
        its defaults, :data:`workbench.settings.DEFAULT_NODES` and
        :data:`~workbench.settings.DEFAULT_POLYNOMIAL`); an ``hjb.GridSettings`` or
        ``hjb.PolynomialSettings`` (that solver with these settings at every rank); a mapping
        of rank to :class:`workbench.GridHJB` / :class:`workbench.PolynomialHJB`; or the
        keywords of :meth:`ReductionSettings.with_hjb` (e.g. ``{'solver': 'grid',
        'minimizer': 'exact', 'grid': {2: 21}}``). Default: ``settings``' table (the grid
        solver), extended to ``ranks``.
    controls : int or (lo, hi, count) or tuple of triples, optional
        Discrete control set; an int is the count per component over the problem's
        ``control_bounds``; default 21 values per component over the bounds.
    settings : StudySettings, optional
        Everything else (hold, output grid, integrator, box, snapshot run, baselines,
        open-loop transcription, HJB options); the keywords above override it.
    cache : workbench.Cache, optional
        Reuse and store results (default: none, everything is computed).
    jobs : int, str or distributed.Client, optional
        Where the cases run: an int is the worker processes of the embedded Dask
        ``LocalCluster`` (default: the cores; ``jobs=1`` runs in this process); a scheduler
        address or a ``distributed.Client`` is an existing cluster.
    progress : bool or workbench.sweep.Progress
    dry_run : bool
        Check everything (arguments, settings, initial states, jobs) and return None
        without computing.

    Returns
    -------
    StudyResult
        Frozen; ``to_json()`` gives the tables' layout.

    Notes
    -----
    An HJB feedback that beats the open-loop row of its initial state beyond the tolerance
    makes the study re-optimize the open loop from that feedback's control
    (:func:`confirm_violations`); a lower cost replaces the row.

    Raises
    ------
    workbench.sweep.SweepError
        If every case to run failed. If only some did, the result holds the others: the
        failed ones have NaN numbers and their error (``StudyResult.failures``), and the
        study warns (``SweepWarning``).
    """
    import problems as _problems

    from .sweep import check_cache, run_cases

    if not isinstance(problem, _problems.Problem):
        raise TypeError(f"problem must be a problems.Problem, got {type(problem).__name__}")
    check_cache(cache)
    if settings is not None and not isinstance(settings, StudySettings):
        raise TypeError(f"settings must be a StudySettings, got {type(settings).__name__}")
    base = settings if settings is not None else StudySettings()
    p = _with_states(problem.at(), initial_states)  # a parametric problem at its defaults
    red = _with_hjb(base.reduction, None if ranks is None else tuple(ranks), hjb)
    red_changes: dict = {}
    if methods is not None:
        red_changes["methods"] = tuple(methods)
    if controls is not None or not red.controls:
        red_changes["controls"] = _controls_from(p, controls)
    changes: dict = {"reduction": dataclasses.replace(red, **red_changes)}
    if T is not None:
        changes["T"] = T
    if initial_states is not None or not base.initial_states:
        changes["initial_states"] = tuple(p.initial_states)
    s = dataclasses.replace(base, **changes)
    missing = [x for x in s.initial_states + s.figure_states if x not in p.initial_states]
    if missing:
        raise ValueError(f"initial states {missing} are not among the problem's initial_states "
                         f"{list(p.initial_states)}")
    if s.value_test is None and not s.initial_states:
        raise ValueError("a study needs initial states (closed loops) or a value_test")
    if "exact" in {e.minimizer for _, e in s.reduction.hjb}:
        p.control_affine_cost()  # ValueError now, not in every worker
    jobs_and_scheduler = ((jobs, None) if jobs is None or isinstance(jobs, int | np.integer)
                          else (None, jobs))
    spec = ProblemSpec.from_problem(p)
    cases, baselines = s.cases(spec), s.baseline_cases(spec)
    if dry_run:
        from .sweep import check_jobs

        check_jobs(*jobs_and_scheduler)
        return None
    start = time.perf_counter()
    order = sweep_order(cases + baselines)
    if getattr(progress, "enabled", progress):
        order = [with_progress(c) for c in order]  # equal cases, the same cache keys
    results = run_cases(p.name, order, run_any, cache=cache, jobs=jobs_and_scheduler[0],
                        scheduler=jobs_and_scheduler[1], progress=progress, failed=failed_numbers,
                        share=solve_key)
    by_case = dict(zip(order, results))
    result = StudyResult(name=p.name, problem=spec, settings=s, cases=cases,
                         results=[by_case[c] for c in cases], baselines=baselines,
                         baseline_results=[by_case[c] for c in baselines],
                         seconds=time.perf_counter() - start)
    result = confirm_violations(result, progress=progress)
    return dataclasses.replace(result, seconds=time.perf_counter() - start)


def confirm_violations(result: StudyResult, *, progress: Any = False) -> StudyResult:
    """Re-optimize the open loop from every HJB feedback that beats it (a gap below minus
    the tolerance), as :func:`workbench.validate_feedbacks` does: a lower cost replaces the
    open-loop row's numbers (``reoptimized`` says from which feedback and what it was), and
    a violation that remains is a bug. Returns ``result`` itself when nothing beats it."""
    import problems as _problems

    from .openloop import open_loop_optimum
    from .validation import study_gaps

    s = result.settings
    if not result.has_baseline("open_loop"):
        return result
    tried: set = set()
    while True:
        bugs = [g for g in study_gaps(result).bugs if (g.name, g.state) not in tried
                and (g.name, g.state) in _hjb_runs(result)]
        if not bugs:
            return result
        g = bugs[0]
        tried.add((g.name, g.state))
        (m, r) = _hjb_runs(result)[(g.name, g.state)]
        p = result.problem.build()
        arrays = result.entry(m, r).arrays
        t, u = np.asarray(arrays["t"]), np.asarray(arrays[f"u_{g.state}"]).reshape(len(arrays["t"]), -1)
        held = lambda tt: u[min(int(np.searchsorted(t, tt + 1e-12, side="right")) - 1, len(t) - 1)]
        guess = _problems.simulate(p, p.initial_states[g.state], s.T, control=held,
                                   method=s.integrator, dt=s.dt, hold=s.hold)
        i = next(k for k, c in enumerate(result.baselines)
                 if c.baseline == "open_loop" and c.initial_state == g.state)
        case, old = result.baselines[i], result.baseline_results[i].numbers
        report = progress if callable(progress) else (lambda text: None)
        report(f"[study] {g.name} from {g.state} beats the open-loop optimum ({g.cost:.8g} < "
               f"{old['cost']:.8g}): re-optimizing from its control")
        again = open_loop_optimum(p, p.initial_states[g.state], s.T, intervals=case.intervals,
                                  dt=s.dt, initial_guess={g.name: guess},
                                  settings=case.open_loop.replace(starts=()))
        if not (again.success and again.cost < old["cost"]):
            continue
        numbers = dict(old, cost=again.cost, objective=again.objective, status=again.status,
                       iterations=again.iterations, solve_time=old["solve_time"] + again.solve_time,
                       success=again.success, message=again.message, start=again.start,
                       optimality=again.optimality,
                       discretization_error=again.discretization_error,
                       reoptimized=f"from {g.name}'s control: {again.cost:.8g}, below the first "
                                   f"optimum {old['cost']:.8g}")
        rows = list(result.baseline_results)
        rows[i] = dataclasses.replace(rows[i], numbers=plain(numbers))
        result = dataclasses.replace(result, baseline_results=tuple(rows))


def _hjb_runs(result: StudyResult) -> dict:
    """``{(feedback name, state): (method, rank)}`` of a study's HJB closed loops."""
    from .validation import feedback_name

    red = result.settings.reduction
    return {(feedback_name(red, m, r), x): (m, r) for m in red.methods for r in red.ranks
            for x in result.settings.initial_states}

