"""Frozen settings shared by every experiment: how each basis, box and HJB is built.

:class:`ReductionSettings` is the one shape of an experiment's reduction settings (methods,
ranks, HJB grid or polynomial space per rank, control set, box, snapshot run, solver,
minimizer); its :meth:`case` gives the :class:`ReductionCase` of one method and rank, which
holds only the fields that influence that case's basis, HJB solution and feedback. Cases
are plain frozen dataclasses of numbers, strings and tuples (plus the problem's
:class:`~workbench.problemspec.ProblemSpec`), so they pickle to worker processes, and their
JSON (:func:`as_dict`) is the cache key. A
field added later is declared with ``metadata=OMIT_DEFAULT`` and left out of the JSON while it
has its default, so the cases that existed before it keep their keys.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from problems.container import flag, real_number, whole_number

from .problemspec import ProblemSpec
from .registry import BOXES, INDEX_SETS, METHODS, MINIMIZERS, SNAPSHOT_INTEGRATORS, SOLVERS
from .solvers import QUIET_GRID, QUIET_POLYNOMIAL, GridHJB, PolynomialHJB

__all__ = ["ReductionSettings", "ReductionCase", "as_dict", "freeze_options", "normalize_controls",
           "normalize_polynomial", "hjb_table", "plain", "OMIT_DEFAULT", "DEFAULT_POLYNOMIAL",
           "DEFAULT_NODES", "default_nodes", "BOX_GROWTH", "BOX_GROWTH_LIMIT"]

#: Field metadata: leave the field out of :func:`as_dict` while it has its default value.
OMIT_DEFAULT = {"omit_default": True}

#: Polynomial space per rank of the ``'polynomial'`` solver, ``(rank, degree, index_set)``:
#: total degree up to l = 6 (``binom(l + degree, l)`` functions, at most 3003), the
#: hyperbolic cross of degree 24 beyond (2839 functions at l = 8). The paper's experiments
#: choose their own (:mod:`workbench.paper.settings`).
DEFAULT_POLYNOMIAL = ((1, 12, "total"), (2, 10, "total"), (3, 8, "total"), (4, 8, "total"),
                      (5, 8, "total"), (6, 8, "total"), (7, 24, "hyperbolic"), (8, 24, "hyperbolic"))
#: HJB nodes per axis of the ``'grid'`` solver by rank (about 2e3 to 3e3 nodes).
DEFAULT_NODES = {1: 41, 2: 15, 3: 9, 4: 7}
#: Default rounds of box growth (``ReductionSettings.box_growth``).
BOX_GROWTH = 2
#: A grown box extends each side by at most this many widths of the first box.
BOX_GROWTH_LIMIT = 3.0


def _check_ranks(ranks: Any) -> tuple:
    if not isinstance(ranks, tuple | list | range | np.ndarray):
        raise TypeError(f"ranks must be a sequence of positive ints, got {type(ranks).__name__} "
                        f"{ranks!r}; e.g. ranks=({ranks!r},)")
    ranks = tuple(ranks)
    if not ranks or any(isinstance(r, bool) or not isinstance(r, int | np.integer) or r < 1
                        for r in ranks):
        raise ValueError(f"ranks must be positive ints, got {ranks!r}")
    if len(set(ranks)) != len(ranks):
        raise ValueError(f"ranks must be distinct, got {ranks!r}")
    return tuple(int(r) for r in ranks)


def _rank_table(table: Any) -> dict:
    """``hjb`` (a mapping or pairs of rank and solver) as a dict; pairs that repeat a rank or
    are not pairs are refused."""
    if isinstance(table, Mapping):
        return dict(table)
    if not isinstance(table, tuple | list):
        raise TypeError(f"hjb must map ranks to workbench.GridHJB or PolynomialHJB, got "
                        f"{type(table).__name__}")
    pairs = list(table)
    if any(not isinstance(p, tuple | list) or len(p) != 2 for p in pairs):
        raise TypeError(f"hjb as a sequence must hold (rank, solver) pairs, got {table!r}; e.g. "
                        "hjb={1: workbench.GridHJB(41)} or ((1, workbench.GridHJB(41)),)")
    ranks = [p[0] for p in pairs]
    if len(set(ranks)) != len(ranks):
        raise ValueError(f"hjb names a rank twice: ranks {ranks}; give one solver per rank")
    return dict(pairs)


def default_nodes(rank: int) -> int:
    """Default HJB nodes per axis for ``rank`` (5 beyond rank 4)."""
    return DEFAULT_NODES.get(rank, 5)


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
        return {f.name: _jsonable(getattr(value, f.name)) for f in dataclasses.fields(value)
                if f.metadata.get("key", True)
                and not (f.metadata.get("omit_default") and getattr(value, f.name) == f.default)}
    if isinstance(value, tuple | list):
        return [_jsonable(v) for v in value]
    if isinstance(value, Mapping):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, float) and not math.isfinite(value):
        return repr(value)
    return value


def as_dict(obj: Any) -> dict:
    """Settings or case as a JSON-ready dict (tuples become lists), plus its ``kind``.

    Fields declared with ``metadata={'key': False}`` (a problem's serialized payload) are
    left out: they are carried along, not part of the identity; fields declared with
    ``metadata=OMIT_DEFAULT`` are left out while they have their default value.
    """
    d = _jsonable(obj)
    d["kind"] = type(obj).__name__
    return d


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


def check_positive(name: str, value: Any, *, integer: bool = False) -> None:
    """``ValueError`` naming ``name`` unless ``value`` is a positive (finite) number."""
    kinds = (int,) if integer else (int, float)
    if isinstance(value, bool) or not isinstance(value, kinds) or not value > 0 or (
        not integer and not math.isfinite(value)
    ):
        what = "a positive int" if integer else "a positive finite number"
        raise ValueError(f"{name}={value!r} must be {what}")


def normalize_controls(controls: Any) -> tuple:
    """``(lo, hi, count)`` or one such triple per control component, as a tuple of triples.

    The control set is the product of ``count`` equidistant values on ``[lo, hi]`` per
    component (``hjb.control_grid``).
    """
    if (isinstance(controls, tuple | list) and len(controls) == 3
            and not isinstance(controls[0], tuple | list)):
        controls = (controls,)
    if isinstance(controls, tuple | list) and not controls:
        return ()
    if not isinstance(controls, tuple | list):
        raise ValueError(f"controls must be (lo, hi, count) or one such triple per control "
                         f"component, got {controls!r}")
    out = []
    for c in controls:
        ok = isinstance(c, tuple | list) and len(c) == 3
        if ok:
            lo, hi, count = c
            ok = (isinstance(lo, int | float) and isinstance(hi, int | float) and lo < hi
                  and not isinstance(count, bool) and isinstance(count, int) and count >= 2
                  and math.isfinite(lo) and math.isfinite(hi))
        if not ok:
            raise ValueError(f"controls=(lo, hi, count) needs finite lo < hi and an int count >= 2, "
                             f"got {c!r}")
        out.append((float(c[0]), float(c[1]), int(c[2])))
    import hjb

    K = math.prod(c[2] for c in out)
    if K * len(out) * 8 > hjb.MAX_CONTROL_BYTES:  # refused here, not in every case of a study
        raise ValueError(f"controls={tuple(out)!r} is a set of {K:.3g} controls, about "
                         f"{K * len(out) * 8 / 1e9:.3g} GB (more than {hjb.MAX_CONTROL_BYTES / 1e9:g} GB); "
                         "pass smaller counts")
    return tuple(out)


def normalize_polynomial(polynomial: Any) -> tuple:
    """``((rank, degree[, index_set]), ...)`` as a sorted tuple of ``(rank, degree, index_set)``
    (index set ``'total'`` when not given)."""
    if not isinstance(polynomial, tuple | list):
        raise ValueError(f"polynomial must be ((rank, degree, index_set), ...), got {polynomial!r}")
    out = {}
    for entry in polynomial:
        ok = isinstance(entry, tuple | list) and len(entry) in (2, 3)
        if ok:
            rank, degree = entry[0], entry[1]
            index_set = entry[2] if len(entry) == 3 else "total"
            ok = all(not isinstance(v, bool) and isinstance(v, int) and v >= 1 for v in (rank, degree))
        if not ok:
            raise ValueError(f"polynomial entries must be (rank, degree) or (rank, degree, index_set) with "
                             f"positive int rank and degree, got {entry!r}")
        INDEX_SETS.check(index_set, what=f"polynomial[{rank}] index_set")
        out[int(rank)] = (int(rank), int(degree), str(index_set))
    return tuple(out[r] for r in sorted(out))


def hjb_table(ranks: tuple, solver: str = "grid", *, grid: Any = None, polynomial: Any = None,
              minimizer: str = "set", settings: Any = None) -> tuple:
    """The per-rank HJB solvers ``((rank, GridHJB | PolynomialHJB), ...)`` of one solver.

    Parameters
    ----------
    ranks : tuple of int
    solver : {'grid', 'polynomial'}
        :data:`workbench.registry.SOLVERS`.
    grid : mapping or pairs of (rank, nodes), optional
        Nodes per axis (read with ``solver='grid'``, ignored otherwise, so that one call
        site can hold both tables); default :data:`DEFAULT_NODES` (5 beyond rank 4).
    polynomial : ((rank, degree[, index_set]), ...), optional
        The space per rank (read with ``solver='polynomial'``, ignored otherwise); default
        :data:`DEFAULT_POLYNOMIAL`.
    minimizer : {'set', 'exact'}
        The feedback's (and the polynomial solve's) minimizer.
    settings : hjb.GridSettings or hjb.PolynomialSettings, optional
        The solver's settings (the polynomial space and minimizer are set per rank);
        default without progress lines.
    """
    SOLVERS.check(solver)
    MINIMIZERS.check(minimizer)
    ranks = _check_ranks(ranks)
    if solver == "grid":
        base = QUIET_GRID if settings is None else settings
        if grid is not None and not isinstance(grid, Mapping) and not (
                isinstance(grid, tuple | list) and all(isinstance(p, tuple | list) and len(p) == 2
                                                       for p in grid)):
            raise TypeError(f"grid must map ranks to nodes per axis (or hold (rank, nodes) pairs), got "
                            f"{type(grid).__name__} {grid!r}; e.g. grid={{1: 41, 2: 21}}")
        nodes = {r: default_nodes(r) for r in ranks} | dict(grid or {})
        for r, n in nodes.items():
            check_positive(f"grid[{r}]", n, integer=True)
        return tuple((r, GridHJB(nodes[r], base, minimizer)) for r in ranks)
    base = QUIET_POLYNOMIAL if settings is None else settings
    if not hasattr(base, "degree"):
        raise TypeError(f"settings must be an hjb.PolynomialSettings for solver='polynomial', got "
                        f"{type(base).__name__}")
    spaces = {e[0]: e for e in normalize_polynomial(DEFAULT_POLYNOMIAL if polynomial is None
                                                    else polynomial)}
    missing = [r for r in ranks if r not in spaces]
    if missing:
        raise ValueError(
            f"polynomial has no (rank, degree, index_set) entry for ranks {missing}; pass "
            f"polynomial=((rank, degree, index_set), ...) covering ranks {list(ranks)}"
        )
    return tuple((r, PolynomialHJB(base.replace(degree=spaces[r][1], index_set=spaces[r][2],
                                                minimizer=minimizer))) for r in ranks)


@dataclass(frozen=True)
class ReductionCase:
    """How one method and rank builds its basis, box, HJB solution and feedback.

    Attributes
    ----------
    problem : ProblemSpec
    method : str
        A key of :data:`workbench.registry.METHODS`.
    rank : int
    controls : tuple of (lo, hi, count)
        One triple per control component.
    box, a, box_margin, snapshot_T, snapshot_dt, snapshot_integrator, bt_shift, box_growth, diagnosis
        See :class:`ReductionSettings`.
    hjb : GridHJB or PolynomialHJB
        The reduced HJB solver of this rank (its type picks the solver) and the feedback's
        minimizer.
    """

    problem: ProblemSpec
    method: str
    rank: int
    controls: tuple
    box: str
    a: float
    box_margin: float
    snapshot_T: float
    snapshot_dt: float
    snapshot_integrator: str
    hjb: GridHJB | PolynomialHJB
    bt_shift: float = field(default=0.0, metadata=OMIT_DEFAULT)
    box_growth: int = field(default=BOX_GROWTH, metadata=OMIT_DEFAULT)
    diagnosis: bool = field(default=True, metadata=OMIT_DEFAULT)

    @property
    def solver(self) -> str:
        """``'grid'`` or ``'polynomial'``."""
        return self.hjb.solver

    @property
    def minimizer(self) -> str:
        """The feedback's minimizer."""
        return self.hjb.minimizer

    @property
    def size(self) -> int:
        """Unknowns of the HJB solve: grid nodes, or the multi-indices of the polynomial space
        (the solver drops the constant when it anchors V at an equilibrium)."""
        return self.hjb.size(self.rank)


@dataclass(frozen=True)
class ReductionSettings:
    """Methods, ranks and everything that builds each basis, box, reduced HJB and feedback.

    Attributes
    ----------
    methods : tuple of str
        Keys of :data:`workbench.registry.METHODS` (``'POD'``, ``'PODadj'``, ``'BT'``,
        ``'Ricc'``), distinct.
    ranks : tuple of int
    hjb : mapping of rank to GridHJB or PolynomialHJB
        The reduced HJB solver per rank (:class:`workbench.GridHJB`: nodes per axis and
        ``hjb.GridSettings``; :class:`workbench.PolynomialHJB`: ``hjb.PolynomialSettings``),
        each with the feedback's minimizer; an entry for every rank. Stored as sorted
        ``(rank, solver)`` pairs. Default: the grid solver with :data:`DEFAULT_NODES`;
        :func:`hjb_table` and :meth:`with_hjb` build others.
    controls : (lo, hi, count) or tuple of such triples
        Discrete control set: ``count`` equidistant values per control component; empty
        (the default): 21 values per component over the problem's ``control_bounds``
        (filled in by :func:`workbench.study`).
    box : {'trajectories', 'paper'}
        :data:`workbench.registry.BOXES`: ``'trajectories'`` spans ``W'y(t)`` of the
        uncontrolled and LQR closed loops from the box states, widened by ``box_margin``
        times its width per side; ``'paper'`` is ``[-a |w_i|_1, a |w_i|_1]``.
    a, box_margin : float
    snapshot_T, snapshot_dt, snapshot_integrator
        POD / POD-adjoint snapshot run: ``u = sin t`` on ``[0, snapshot_T]`` from the set
        point with ``problems.simulate(method=snapshot_integrator, dt=snapshot_dt)``;
        ``'auto'`` (default) is explicit Euler where it is stable at ``snapshot_dt`` and
        Radau IIA otherwise (``reduction.pod(method='auto')``), so a study never asks for a
        refused Euler run.
    bt_shift : float
        ``shift`` of balanced truncation (the Gramians of ``A - shift I``), default 0: an
        unstable linearization (e.g. Allen-Cahn's origin) needs a shift above its largest
        real eigenvalue, which BT's error names.
    box_growth : int
        Rounds of box growth (default :data:`BOX_GROWTH`; 0: the box as built): when more
        than :data:`workbench.feedback.OUTSIDE_WARNING` of a closed loop's held samples have
        ``W'x`` outside the HJB box, the box grows to cover the visited ``W'x`` (each side
        by at most :data:`BOX_GROWTH_LIMIT` times the first box's width), the HJB is solved
        again and the closed loops rerun. The case's numbers keep every round's share
        outside (``outside_rounds``).
    diagnosis : bool
        Measure why each feedback costs what it costs (default True; the paper's tables
        False): the feedback on its reduced model, the HJB's prediction, the reduced LQR law
        snapped to the control set, the spectral abscissa of ``A - B K_l W'``
        (:func:`workbench.cases.run_case`; about 1 s per case at n = 61 to 400, four more
        simulations per state), which the findings use to name the cause of a feedback at
        or above no control.
    """

    methods: tuple = METHODS.names
    ranks: tuple = (1, 2, 3)
    hjb: Any = hjb_table((1, 2, 3, 4))
    controls: tuple = ()
    box: str = "trajectories"
    a: float = 0.2
    box_margin: float = 0.2
    snapshot_T: float = 2 * math.pi
    snapshot_dt: float = 1e-3
    snapshot_integrator: str = "auto"
    bt_shift: float = field(default=0.0, metadata=OMIT_DEFAULT)
    box_growth: int = field(default=BOX_GROWTH, metadata=OMIT_DEFAULT)
    diagnosis: bool = field(default=True, metadata=OMIT_DEFAULT)

    def __post_init__(self) -> None:
        set_ = object.__setattr__.__get__(self)
        set_("box_growth", whole_number("box_growth", self.box_growth, least=0))
        set_("diagnosis", flag("diagnosis", self.diagnosis))
        if isinstance(self.methods, str):  # tuple('BT') would be ('B', 'T')
            raise TypeError(f"methods must be a sequence of method names, got the str {self.methods!r}; "
                            f"pass ({self.methods!r},)")
        methods = tuple(self.methods)
        if not methods or len(set(methods)) != len(methods):
            raise ValueError(f"methods must be distinct entries of {list(METHODS.names)}, got {self.methods!r}")
        for m in methods:
            METHODS.check(m)
        ranks = _check_ranks(self.ranks)
        table = _rank_table(self.hjb)
        for r, entry in table.items():
            if not isinstance(entry, GridHJB | PolynomialHJB):
                raise TypeError(f"hjb[{r!r}] must be a workbench.GridHJB or PolynomialHJB, got "
                                f"{type(entry).__name__} (e.g. workbench.GridHJB(15) or "
                                "workbench.PolynomialHJB(hjb.PolynomialSettings(degree=8)))")
        missing = [r for r in ranks if r not in table]
        if missing:
            raise ValueError(f"hjb has no solver for ranks {missing}; pass hjb={{rank: "
                             f"workbench.GridHJB(nodes) or PolynomialHJB(...)}} covering ranks "
                             f"{list(ranks)} (or use ReductionSettings.with_hjb)")
        BOXES.check(self.box)
        SNAPSHOT_INTEGRATORS.check(self.snapshot_integrator)
        set_("bt_shift", real_number("bt_shift", self.bt_shift, allow_zero=True))
        check_positive("a", self.a)
        if not (isinstance(self.box_margin, int | float) and math.isfinite(self.box_margin)
                and self.box_margin >= 0):
            raise ValueError(f"box_margin={self.box_margin!r} must be finite and >= 0")
        check_positive("snapshot_T", self.snapshot_T)
        check_positive("snapshot_dt", self.snapshot_dt)
        set_("methods", methods)
        set_("ranks", ranks)
        set_("hjb", tuple(sorted(table.items())))
        set_("controls", normalize_controls(self.controls))

    def solver_at(self, rank: int) -> GridHJB | PolynomialHJB:
        """The HJB solver of ``rank``."""
        return dict(self.hjb)[rank]

    def _uniform(self, name: str) -> str:
        kinds = {getattr(self.solver_at(r), name) for r in self.ranks}
        return kinds.pop() if len(kinds) == 1 else "mixed"

    @property
    def solver(self) -> str:
        """``'grid'`` or ``'polynomial'`` if every rank uses it, else ``'mixed'``."""
        return self._uniform("solver")

    @property
    def minimizer(self) -> str:
        """``'set'`` or ``'exact'`` if every rank's feedback uses it, else ``'mixed'``."""
        return self._uniform("minimizer")

    def with_hjb(self, solver: str | None = None, *, ranks: tuple | None = None, grid: Any = None,
                 polynomial: Any = None, minimizer: str | None = None,
                 settings: Any = None) -> "ReductionSettings":
        """A copy with the HJB table rebuilt by :func:`hjb_table` (and ``ranks``).

        What is not given is kept from this table where the ranks have entries of the same
        solver: the solver and minimizer (if uniform), the nodes per axis, the polynomial
        spaces and the settings.
        """
        ranks = self.ranks if ranks is None else tuple(ranks)
        solver = self.solver if solver is None else solver
        minimizer = self.minimizer if minimizer is None else minimizer
        for name, value in (("solver", solver), ("minimizer", minimizer)):
            if value == "mixed":
                raise ValueError(f"the ranks use different {name}s; pass {name}= to with_hjb")
        same = {r: e for r, e in self.hjb if e.solver == solver}
        if settings is None and same:
            settings = next(iter(same.values())).settings
        if solver == "grid":
            grid = {r: e.nodes for r, e in same.items()} | dict(grid or {})
        elif polynomial is None:
            known = {r: (r, e.settings.degree, e.settings.index_set) for r, e in same.items()}
            polynomial = tuple(({e[0]: e for e in DEFAULT_POLYNOMIAL} | known).values())
        table = hjb_table(ranks, solver, grid=grid, polynomial=polynomial, minimizer=minimizer,
                          settings=settings)
        return dataclasses.replace(self, ranks=ranks, hjb=table)

    def case(self, problem: ProblemSpec, method: str, rank: int) -> ReductionCase:
        """The reduction of one method and rank.

        Raises
        ------
        ValueError
            Empty ``controls``.
        """
        if not self.controls:
            raise ValueError("controls=() means the problem's control bounds, which workbench.study "
                             "fills in; pass controls=(lo, hi, count) to build cases directly")
        return ReductionCase(
            problem=problem, method=method, rank=rank, controls=self.controls, box=self.box, a=self.a,
            box_margin=self.box_margin, snapshot_T=self.snapshot_T, snapshot_dt=self.snapshot_dt,
            snapshot_integrator=self.snapshot_integrator, bt_shift=self.bt_shift,
            hjb=self.solver_at(rank), box_growth=self.box_growth, diagnosis=self.diagnosis,
        )
