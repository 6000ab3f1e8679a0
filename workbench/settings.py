"""Frozen settings of the paper's experiments, and the cases a sweep runs.

A *settings* object (:class:`Table1Settings`, :class:`Table2Settings`) describes a whole
table: problem, methods, ranks, HJB grid per rank, time step, control set, seeds, test set.
It expands into *cases* (:class:`Table1Case`, :class:`Table2Case`, :class:`BaselineCase`),
each holding only the fields that influence its own result, so its cache key
(:mod:`workbench.cache`) changes exactly when its result can. Every case is a plain frozen
dataclass of numbers, strings and tuples: picklable, so worker processes rebuild the CasADi
problem from it. Change a field with :func:`dataclasses.replace`.

Named constructors: :meth:`Table1Settings.paper` / :meth:`Table1Settings.quick` and the
same for Table 2; ``quick`` keeps the paper's problems (n = 61) and shrinks the HJB grids,
the hold and the open-loop transcription so that ``python -m workbench paper --quick``
finishes in well under two minutes on 2 cores.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "METHODS",
    "PROBLEMS",
    "BOXES",
    "BASELINES",
    "Table1Settings",
    "Table2Settings",
    "Table1Case",
    "Table2Case",
    "BaselineCase",
    "as_dict",
    "freeze_options",
]

#: Basis methods of the paper, in the order of its tables.
METHODS = ("POD", "PODadj", "BT", "Ricc")
#: Problems the workbench builds by name (``problems.<name>(**problem_options)``).
PROBLEMS = ("advection_diffusion", "burgers")
#: HJB box constructions: the paper's ``[-a |w_i|_1, a |w_i|_1]``, or the box around the
#: reduced coordinates of reference trajectories (uncontrolled and LQR closed loops).
BOXES = ("paper", "trajectories")
#: Reference rows of Table 2 (``LQR_snapped``: the LQR law clipped and snapped to the HJB
#: control set, the best a feedback restricted to that set can do near the linearization).
BASELINES = ("LQR", "uncontrolled", "open_loop", "LQR_snapped")
_INTEGRATORS = ("radau", "bdf")


def freeze_options(options: Mapping[str, Any] | tuple | None, *, name: str) -> tuple:
    """Options as a sorted tuple of ``(key, value)`` pairs (hashable, canonical).

    Values must be JSON scalars (bool, int, float, str, None) or tuples/lists of them.
    """
    if options is None:
        return ()
    items = dict(options).items() if isinstance(options, Mapping) else tuple(options)
    out = []
    for pair in items:
        if not (isinstance(pair, tuple) and len(pair) == 2 and isinstance(pair[0], str)):
            raise TypeError(f"{name} must be a mapping of str to values, got item {pair!r}")
        key, value = pair
        if isinstance(value, list):
            value = tuple(value)
        scalars = (bool, int, float, str, type(None))
        if not (isinstance(value, scalars) or (isinstance(value, tuple) and all(isinstance(v, scalars) for v in value))):
            raise TypeError(
                f"{name}[{key!r}]={value!r}: option values must be JSON scalars or tuples of "
                f"them (numbers, strings, bools, None)"
            )
        out.append((key, value))
    return tuple(sorted(out))


def _jsonable(value: Any) -> Any:
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return {f.name: _jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)}
    if isinstance(value, tuple | list):
        return [_jsonable(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    return value


def as_dict(obj: Any) -> dict:
    """Settings or case as a JSON-ready dict (tuples become lists), plus its ``kind``."""
    d = _jsonable(obj)
    d["kind"] = type(obj).__name__
    return d


def _choice(name: str, value: Any, choices: tuple) -> None:
    if value not in choices:
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}")


def _positive(name: str, value: Any, *, integer: bool = False) -> None:
    kinds = (int,) if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kinds) or not value > 0 or (
        not integer and not math.isfinite(value)
    ):
        what = "a positive int" if integer else "a positive finite number"
        raise ValueError(f"{name}={value!r} must be {what}")


def _check_common(s: Any) -> None:
    _choice("problem", s.problem, PROBLEMS)
    if not s.methods or len(set(s.methods)) != len(s.methods):
        raise ValueError(f"methods must be distinct entries of {list(METHODS)}, got {s.methods!r}")
    for m in s.methods:
        _choice("methods entry", m, METHODS)
    if not s.ranks or any(isinstance(r, bool) or not isinstance(r, int) or r < 1 for r in s.ranks):
        raise ValueError(f"ranks must be positive ints, got {s.ranks!r}")
    grid = dict(s.grid)
    missing = [r for r in s.ranks if r not in grid]
    if missing:
        raise ValueError(
            f"grid has no nodes-per-axis entry for ranks {missing}; pass grid=((rank, nodes), ...) "
            f"covering ranks {list(s.ranks)}"
        )
    for r, nodes in grid.items():
        _positive(f"grid[{r}]", nodes, integer=True)
    lo, hi, count = s.controls
    if not (lo < hi) or isinstance(count, bool) or not isinstance(count, int) or count < 2:
        raise ValueError(f"controls=(lo, hi, count) needs lo < hi and count >= 2, got {s.controls!r}")
    _choice("box", s.box, BOXES)
    _positive("a", s.a)
    _positive("snapshot_T", s.snapshot_T)
    _positive("snapshot_dt", s.snapshot_dt)
    object.__setattr__(s, "problem_options", freeze_options(s.problem_options, name="problem_options"))
    object.__setattr__(s, "hjb_options", freeze_options(s.hjb_options, name="hjb_options"))
    object.__setattr__(s, "grid", tuple(sorted((int(r), int(n)) for r, n in grid.items())))
    object.__setattr__(s, "methods", tuple(s.methods))
    object.__setattr__(s, "ranks", tuple(s.ranks))
    object.__setattr__(s, "controls", (float(lo), float(hi), int(count)))


@dataclass(frozen=True)
class _Reduction:
    """Fields shared by every case that builds a basis and solves an HJB (not public)."""

    problem: str
    problem_options: tuple
    method: str
    rank: int
    nodes: int
    controls: tuple
    box: str
    a: float
    box_margin: float
    snapshot_T: float
    snapshot_dt: float
    hjb_options: tuple

    def nodes_shape(self) -> tuple[int, ...]:
        """HJB grid shape ``(nodes,) * rank``."""
        return (self.nodes,) * self.rank


@dataclass(frozen=True)
class Table1Case(_Reduction):
    """One entry of Table 1: method ``method`` at rank ``rank`` on the linear example.

    Result: mean relative errors of the HJB value ``v_l(W'x)`` and of the reduced-ARE value
    ``(W'x)' P_l (W'x)`` against ``x'Px`` at ``test_vectors`` states uniform in the cube
    ``|x|_inf <= a`` (seed ``test_seed``), the values at ``a e_i`` (figure), and, if
    ``control_figure``, the closed-loop controls from ``x = a (B + C')``.
    """

    test_vectors: int = 50
    test_seed: int = 0
    control_figure: bool = False
    figure_T: float = 1.5
    figure_dt: float = 1e-3
    figure_hold: float = 1e-2


@dataclass(frozen=True)
class Table2Case(_Reduction):
    """One method and rank of Table 2: an HJB feedback and its full-order closed loops.

    ``initial_states`` are the closed loops simulated (names of ``problem.initial_states``);
    ``box_states`` the states whose uncontrolled and LQR trajectories span the
    ``'trajectories'`` box.
    """

    initial_states: tuple = ("x01", "x02")
    box_states: tuple = ("x01", "x02")
    T: float = 5.0
    dt: float = 1e-3
    hold: float = 1e-2
    integrator: str = "radau"


@dataclass(frozen=True)
class BaselineCase:
    """A reference row of Table 2 for one initial state: ``'LQR'`` (full-order, linearized,
    unbounded), ``'LQR_snapped'`` (the same law snapped to the control set ``controls``),
    ``'uncontrolled'`` or ``'open_loop'`` (Ipopt, bounded, piecewise constant on
    ``intervals`` equal intervals)."""

    problem: str
    problem_options: tuple
    baseline: str
    initial_state: str
    T: float
    dt: float
    hold: float
    integrator: str
    controls: tuple = ()
    intervals: int = 0
    elements: int = 1
    degree: int = 3
    ipopt_tol: float = 1e-8
    ipopt_max_iter: int = 500


@dataclass(frozen=True)
class Table1Settings:
    """Table 1: value-function errors on the linear advection-diffusion example.

    Attributes
    ----------
    problem, problem_options
        ``problems.<problem>(**problem_options)``; default the paper's example (n = 61).
    methods, ranks
        The sweep (paper: all four methods, l = 1..4).
    grid : tuple of (rank, nodes)
        HJB nodes per axis for each rank (odd, so the origin is a node: ``discount = 0``
        pins V there).
    controls : (lo, hi, count)
        Discrete control set, ``count`` equidistant values (paper: 301 in [-2, 2]).
    box, a, box_margin
        HJB box: ``'paper'`` is ``[-a |w_i|_1, a |w_i|_1]`` (paper, a = 0.2).
    snapshot_T, snapshot_dt
        POD / POD-adjoint snapshot run: ``u = sin t`` on ``[0, snapshot_T]`` from the set
        point (zero), explicit Euler with step ``snapshot_dt``.
    test_vectors, test_seed
        Test states, uniform in ``|x|_inf <= a`` (``reduction.cube_samples``).
    figure_rank
        Rank of the value and control figures (paper: l = 3 for the value figure).
    figure_T, figure_dt, figure_hold
        Closed loops of the control figure from ``a (B + C')``: Radau on ``[0, figure_T]``,
        output grid ``figure_dt``, the HJB feedback held for ``figure_hold``.
    hjb_options : tuple of (name, value)
        Extra keywords of ``hjb.solve``; empty means the solver's defaults.
    """

    problem: str = "advection_diffusion"
    problem_options: tuple = ()
    methods: tuple = METHODS
    ranks: tuple = (1, 2, 3, 4)
    grid: tuple = ((1, 201), (2, 61), (3, 25), (4, 13))
    controls: tuple = (-2.0, 2.0, 301)
    box: str = "paper"
    a: float = 0.2
    box_margin: float = 0.0
    snapshot_T: float = 2 * math.pi
    snapshot_dt: float = 1e-3
    test_vectors: int = 50
    test_seed: int = 0
    figure_rank: int = 3
    figure_T: float = 1.5
    figure_dt: float = 1e-3
    figure_hold: float = 1e-2
    hjb_options: tuple = ()

    def __post_init__(self) -> None:
        _check_common(self)
        _positive("test_vectors", self.test_vectors, integer=True)
        for name in ("figure_T", "figure_dt", "figure_hold"):
            _positive(name, getattr(self, name))

    @classmethod
    def paper(cls, **changes: Any) -> "Table1Settings":
        """The default ``paper`` run's settings (HJB grids 201, 61^2, 25^3, 13^4)."""
        return cls(**changes)

    @classmethod
    def quick(cls, **changes: Any) -> "Table1Settings":
        """Small HJB grids (51, 21^2, 9^3, 7^4), 101 controls, a coarse figure hold (0.05),
        for tests and ``--quick``."""
        base = dict(grid=((1, 51), (2, 21), (3, 9), (4, 7)), controls=(-2.0, 2.0, 101),
                    figure_dt=1e-2, figure_hold=5e-2)
        base.update(changes)
        return cls(**base)

    def cases(self) -> list[Table1Case]:
        """One case per method and rank, in table order."""
        grid = dict(self.grid)
        return [
            Table1Case(
                problem=self.problem, problem_options=self.problem_options, method=m, rank=r,
                nodes=grid[r], controls=self.controls, box=self.box, a=self.a,
                box_margin=self.box_margin, snapshot_T=self.snapshot_T,
                snapshot_dt=self.snapshot_dt, hjb_options=self.hjb_options,
                test_vectors=self.test_vectors, test_seed=self.test_seed,
                control_figure=(r == self.figure_rank), figure_T=self.figure_T,
                figure_dt=self.figure_dt, figure_hold=self.figure_hold,
            )
            for m in self.methods
            for r in self.ranks
        ]


@dataclass(frozen=True)
class Table2Settings:
    """Table 2: closed-loop costs of HJB feedbacks on the full Burgers model (n = 61).

    Attributes
    ----------
    problem, problem_options, methods, ranks, grid, controls, snapshot_T, snapshot_dt,
    hjb_options
        As in :class:`Table1Settings` (controls: 41 values in [-5, 5]).
    box : {'trajectories', 'paper'}
        ``'trajectories'`` (default): the box around ``W'y(t)`` of the uncontrolled and the
        LQR closed-loop trajectories from ``initial_states`` and ``figure_state``, widened by
        ``box_margin`` times its width per side. ``'paper'``: ``[-a |w_i|_1, a |w_i|_1]``.
    a : float
        Radius of the paper's box (0.8 = max |x02|, the larger initial state).
    initial_states : tuple of str
        The table's columns.
    T, dt, hold, integrator
        Closed loops on ``[0, T]`` with ``problems.simulate(method=integrator, dt=dt,
        hold=hold)``: the feedback is sampled every ``hold`` and held (zero-order hold);
        ``dt`` is the output grid of the trapezoidal cost.
    open_loop_elements, open_loop_degree, ipopt_tol, ipopt_max_iter
        Open-loop transcription (Radau collocation); its control intervals equal the hold,
        ``intervals = T / hold``, so every held feedback is a feasible point of it.
    figure_state, figure_cases
        The figures' initial state and the (method, rank) whose closed loop is plotted.
    validation_rtol : float
        Relative allowance of the open-loop check beyond the transcription error.
    """

    problem: str = "burgers"
    problem_options: tuple = ()
    methods: tuple = ("Ricc", "POD", "BT", "PODadj")
    ranks: tuple = (1, 2, 3, 4)
    grid: tuple = ((1, 201), (2, 51), (3, 21), (4, 13))
    controls: tuple = (-5.0, 5.0, 41)
    box: str = "trajectories"
    a: float = 0.8
    box_margin: float = 0.2
    snapshot_T: float = 2 * math.pi
    snapshot_dt: float = 1e-3
    initial_states: tuple = ("x01", "x02")
    T: float = 5.0
    dt: float = 1e-3
    hold: float = 1e-2
    integrator: str = "radau"
    open_loop_elements: int = 1
    open_loop_degree: int = 3
    ipopt_tol: float = 1e-8
    ipopt_max_iter: int = 500
    figure_state: str = "figure"
    figure_cases: tuple = (("Ricc", 4),)
    validation_rtol: float = 1e-4
    hjb_options: tuple = ()

    def __post_init__(self) -> None:
        _check_common(self)
        _choice("integrator", self.integrator, _INTEGRATORS)
        for name in ("T", "dt", "hold"):
            _positive(name, getattr(self, name))
        per = self.hold / self.dt
        if abs(per - round(per)) > 1e-9 * per or round(per) < 1:
            raise ValueError(f"hold={self.hold} must be a positive multiple of dt={self.dt}")
        k = self.T / self.hold
        if abs(k - round(k)) > 1e-9 * k:
            raise ValueError(f"T={self.T} must be a multiple of hold={self.hold}")
        if not self.initial_states:
            raise ValueError("initial_states must name at least one initial state, e.g. ('x01', 'x02')")
        object.__setattr__(self, "initial_states", tuple(self.initial_states))
        object.__setattr__(self, "figure_cases", tuple(tuple(c) for c in self.figure_cases))

    @classmethod
    def paper(cls, **changes: Any) -> "Table2Settings":
        """The default ``paper`` run's settings (grids 201, 51^2, 21^3, 13^4; hold 0.01)."""
        return cls(**changes)

    @classmethod
    def quick(cls, **changes: Any) -> "Table2Settings":
        """Small grids (41, 15^2, 9^3, 7^4), hold 0.05, output grid 0.01 (100 open-loop
        intervals), for tests and ``--quick``."""
        base = dict(grid=((1, 41), (2, 15), (3, 9), (4, 7)), hold=0.05, dt=1e-2)
        base.update(changes)
        return cls(**base)

    @property
    def intervals(self) -> int:
        """Open-loop control intervals, ``T / hold``."""
        return int(round(self.T / self.hold))

    def _figure_states(self) -> tuple:
        return (self.figure_state,) if self.figure_state not in self.initial_states else ()

    def cases(self) -> list[Table2Case]:
        """One case per method and rank (each: one HJB solve, all closed loops)."""
        grid = dict(self.grid)
        box_states = self.initial_states + self._figure_states()
        return [
            Table2Case(
                problem=self.problem, problem_options=self.problem_options, method=m, rank=r,
                nodes=grid[r], controls=self.controls, box=self.box, a=self.a,
                box_margin=self.box_margin, snapshot_T=self.snapshot_T,
                snapshot_dt=self.snapshot_dt, hjb_options=self.hjb_options,
                initial_states=self.initial_states + (
                    self._figure_states() if (m, r) in self.figure_cases else ()),
                box_states=box_states, T=self.T, dt=self.dt, hold=self.hold,
                integrator=self.integrator,
            )
            for m in self.methods
            for r in self.ranks
        ]

    def baseline_cases(self) -> list[BaselineCase]:
        """The open-loop optimum for every initial state (slowest, first), LQR and
        uncontrolled runs for every initial state and the figure state, LQR snapped to the
        control set for every initial state."""
        common = dict(problem=self.problem, problem_options=self.problem_options, T=self.T,
                      dt=self.dt, hold=self.hold, integrator=self.integrator)
        opt = [
            BaselineCase(baseline="open_loop", initial_state=s, intervals=self.intervals,
                         elements=self.open_loop_elements, degree=self.open_loop_degree,
                         ipopt_tol=self.ipopt_tol, ipopt_max_iter=self.ipopt_max_iter, **common)
            for s in self.initial_states
        ]
        states = self.initial_states + self._figure_states()
        cheap = [BaselineCase(baseline=b, initial_state=s, **common)
                 for b in ("LQR", "uncontrolled") for s in states]
        snapped = [BaselineCase(baseline="LQR_snapped", initial_state=s, controls=self.controls,
                                **common) for s in self.initial_states]
        return opt + cheap + snapped
