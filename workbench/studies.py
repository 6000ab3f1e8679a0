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

from .cases import BaselineCase, StudyCase, ValueTest, run_any
from .problemspec import ProblemSpec
from .registry import BASELINES, INTEGRATORS, OPEN_LOOP_FORMULATIONS
from .settings import OMIT_DEFAULT, ReductionSettings, as_dict, check_positive, plain

__all__ = ["study", "StudySettings", "StudyResult", "default_nodes", "sweep_order", "work"]

#: HJB nodes per axis by rank when ``grid`` is not given (about 2e3 to 3e3 nodes).
DEFAULT_NODES = {1: 41, 2: 15, 3: 9, 4: 7}
#: Values per control component when ``controls`` is not given.
DEFAULT_CONTROL_COUNT = 21


def default_nodes(rank: int) -> int:
    """Default HJB nodes per axis for ``rank`` (5 beyond rank 4)."""
    return DEFAULT_NODES.get(rank, 5)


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
    open_loop_elements, open_loop_degree, ipopt_tol, ipopt_max_iter
        Open-loop transcription; its control intervals equal the hold (``T / hold``), so
        every held feedback is a feasible point of it. For shooting, ``ipopt_tol`` and
        ``ipopt_max_iter`` are L-BFGS-B's tolerance and iteration limit.
    open_loop_formulation : {'auto', 'collocation', 'shooting'}
        ``formulation`` of :func:`workbench.open_loop_optimum`.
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
    open_loop_elements: int = 1
    open_loop_degree: int = 3
    ipopt_tol: float = 1e-8
    ipopt_max_iter: int = 500
    open_loop_formulation: str = dataclasses.field(default="auto", metadata=OMIT_DEFAULT)
    validation_rtol: float = 1e-4
    value_test: ValueTest | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__.__get__(self)
        if not isinstance(self.reduction, ReductionSettings):
            raise TypeError(f"reduction must be a ReductionSettings, got {type(self.reduction).__name__}")
        INTEGRATORS.check(self.integrator)
        OPEN_LOOP_FORMULATIONS.check(self.open_loop_formulation)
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
        return [
            StudyCase(
                reduction=r.case(problem, m, k),
                initial_states=self.initial_states + (self.figure_states if (m, k) in self.figure_cases else ()),
                box_states=box_states if r.box == "trajectories" else (),
                T=self.T, dt=self.dt, hold=self.hold, integrator=self.integrator,
                value_test=self.value_test,
            )
            for m in r.methods
            for k in r.ranks
        ]

    def baseline_cases(self, problem: ProblemSpec) -> list[BaselineCase]:
        """The open-loop optimum per initial state (slowest, first), LQR and uncontrolled
        runs for every initial and figure state, LQR snapped per initial state."""
        common = dict(problem=problem, T=self.T, dt=self.dt, hold=self.hold, integrator=self.integrator)
        out = []
        if "open_loop" in self.baselines:
            out += [BaselineCase(baseline="open_loop", initial_state=s, intervals=self.intervals,
                                 elements=self.open_loop_elements, degree=self.open_loop_degree,
                                 ipopt_tol=self.ipopt_tol, ipopt_max_iter=self.ipopt_max_iter,
                                 formulation=self.open_loop_formulation, **common)
                    for s in self.initial_states]
        states = self.initial_states + self.figure_states
        out += [BaselineCase(baseline=b, initial_state=s, **common)
                for b in ("LQR", "uncontrolled") if b in self.baselines for s in states]
        if "LQR_snapped" in self.baselines:
            out += [BaselineCase(baseline="LQR_snapped", initial_state=s,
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


def sweep_order(cases: Sequence[Any]) -> list:
    """Open-loop optima first (the slowest), then HJB cases by :func:`work`, then the rest;
    identical cases once."""
    opt = [c for c in cases if isinstance(c, BaselineCase) and c.baseline == "open_loop"]
    hjb_cases = sorted((c for c in cases if isinstance(c, StudyCase)), key=lambda c: -work(c.reduction))
    rest = [c for c in cases if c not in opt and not isinstance(c, StudyCase)]
    return list(dict.fromkeys(opt + hjb_cases + rest))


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
        test)."""
        s = self.settings
        rows: dict = {m: {x: self.costs(m, x) for x in s.initial_states} for m in s.reduction.methods}
        for kind in ("LQR", "uncontrolled", "open_loop", "LQR_snapped"):
            if self.has_baseline(kind):
                rows[kind] = {x: self.baseline(kind, x).numbers["cost"] for x in s.initial_states}
        doc = {"study": self.name,
               "settings": dict(as_dict(s), problem=as_dict(self.problem)),
               "rows": rows, "gaps": self.gaps.to_json()["rows"]}
        if s.value_test is not None:
            doc["values"] = {m: {k: self.column(m, k) for k in
                                 ("hjb_error", "projection_error", "discretization_error")}
                             for m in s.reduction.methods}
        return plain(doc)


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


def _grid_from(ranks: tuple, grid) -> tuple:
    if grid is None:
        return tuple((r, default_nodes(r)) for r in ranks)
    if isinstance(grid, int | np.integer) and not isinstance(grid, bool):
        return tuple((r, int(grid)) for r in ranks)
    grid = tuple(grid)
    if grid and all(isinstance(g, tuple | list) and len(g) == 2 for g in grid):
        return tuple((int(r), int(n)) for r, n in grid)
    if len(grid) != len(ranks):
        raise ValueError(f"grid={grid!r}: pass one nodes-per-axis count for all ranks, one per rank "
                         f"({len(ranks)} for ranks {list(ranks)}), or ((rank, nodes), ...)")
    return tuple(zip(ranks, (int(n) for n in grid)))


def _polynomial_from(ranks: tuple, polynomial) -> tuple:
    if isinstance(polynomial, int | np.integer) and not isinstance(polynomial, bool):
        return tuple((r, int(polynomial), "total") for r in ranks)
    polynomial = tuple(polynomial)
    if polynomial and all(isinstance(e, tuple | list) for e in polynomial):
        return polynomial
    if len(polynomial) != len(ranks):
        raise ValueError(f"polynomial={polynomial!r}: pass one degree for all ranks, one per rank "
                         f"({len(ranks)} for ranks {list(ranks)}), or ((rank, degree, index_set), ...)")
    return tuple((r, d, "total") for r, d in zip(ranks, polynomial))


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
    grid: Any = None,
    controls: Any = None,
    solver: str | None = None,
    minimizer: str | None = None,
    polynomial: Any = None,
    settings: StudySettings | None = None,
    cache: Any = None,
    jobs: int | None = None,
    scheduler: Any = None,
    progress: Any = True,
    dry_run: bool = False,
) -> StudyResult | None:
    """Bases x ranks, reduced HJBs and full-order closed loops of a problem, with the LQR,
    uncontrolled and open-loop references, through the cache on Dask.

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
    grid : int, sequence of int, or ((rank, nodes), ...), optional
        HJB nodes per axis: one count for every rank, one per rank, or pairs; default
        :func:`default_nodes`.
    controls : int or (lo, hi, count) or tuple of triples, optional
        Discrete control set; an int is the count per component over the problem's
        ``control_bounds``; default 21 values per component over the bounds.
    solver : str, optional
        :data:`workbench.registry.SOLVERS`: ``'grid'`` (the default) or ``'polynomial'``.
    minimizer : str, optional
        :data:`workbench.registry.MINIMIZERS`: ``'set'`` (the default, the paper's) or
        ``'exact'``, in the feedback and in the polynomial solver.
    polynomial : int, sequence of int, or ((rank, degree[, index_set]), ...), optional
        The polynomial solver's degree: one for every rank, one per rank, or entries (total
        degree unless an index set is given); default
        :data:`workbench.settings.DEFAULT_POLYNOMIAL`.
    settings : StudySettings, optional
        Everything else (hold, output grid, integrator, box, snapshot run, baselines,
        open-loop transcription, HJB options); the keywords above override it.
    cache : workbench.Cache, optional
        Reuse and store results (default: none, everything is computed).
    jobs : int, optional
        Worker processes of the embedded Dask ``LocalCluster`` (default: the cores;
        ``jobs=1`` runs in this process).
    scheduler : str or distributed.Client, optional
        An existing Dask cluster instead of the embedded one.
    progress : bool or workbench.sweep.Progress
    dry_run : bool
        Check everything (arguments, settings, initial states, jobs) and return None
        without computing.

    Returns
    -------
    StudyResult
        Frozen; ``to_json()`` gives the tables' layout.

    Raises
    ------
    workbench.sweep.SweepError
        If any case failed (after all others finished).
    """
    import problems as _problems

    from .sweep import check_cache, run_cases

    if not isinstance(problem, _problems.Problem):
        raise TypeError(f"problem must be a problems.Problem, got {type(problem).__name__}")
    check_cache(cache)
    if settings is not None and not isinstance(settings, StudySettings):
        raise TypeError(f"settings must be a StudySettings, got {type(settings).__name__}")
    base = settings if settings is not None else StudySettings()
    p = _with_states(problem, initial_states)
    red = base.reduction
    red_changes: dict = {}
    if methods is not None:
        red_changes["methods"] = tuple(methods)
    new_ranks = tuple(ranks) if ranks is not None else red.ranks
    if grid is not None:
        red_changes["grid"] = _grid_from(new_ranks, grid)
    elif ranks is not None:
        known = dict(red.grid)
        red_changes["grid"] = tuple((r, known.get(r, default_nodes(r))) for r in new_ranks)
    if ranks is not None:
        red_changes["ranks"] = new_ranks
    if controls is not None or not red.controls:
        red_changes["controls"] = _controls_from(p, controls)
    if solver is not None:
        red_changes["solver"] = solver
    if minimizer is not None:
        red_changes["minimizer"] = minimizer
    if polynomial is not None:
        red_changes["polynomial"] = _polynomial_from(new_ranks, polynomial)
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
    if s.reduction.minimizer == "exact":
        p.control_affine_cost()  # ValueError now, not in every worker
    spec = ProblemSpec.from_problem(p)
    cases, baselines = s.cases(spec), s.baseline_cases(spec)
    if dry_run:
        from .sweep import check_jobs

        check_jobs(jobs, scheduler)
        return None
    start = time.perf_counter()
    order = sweep_order(cases + baselines)
    results = run_cases(p.name, order, run_any, cache=cache, jobs=jobs, scheduler=scheduler,
                        progress=progress)
    by_case = dict(zip(order, results))
    return StudyResult(name=p.name, problem=spec, settings=s, cases=cases,
                       results=[by_case[c] for c in cases], baselines=baselines,
                       baseline_results=[by_case[c] for c in baselines],
                       seconds=time.perf_counter() - start)

