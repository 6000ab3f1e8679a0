"""Open-loop validation: no admissible feedback may beat the open-loop optimum.

The open-loop problem (:func:`workbench.open_loop_optimum`) minimizes the same discounted
cost over controls in the same bounds that are piecewise constant on ``T / hold``
intervals. A feedback applied with a zero-order hold ``hold`` and values in the bounds
produces such a control, so its cost is at least the optimum, up to

* the transcription error: the optimum is re-simulated with the same integrator and
  quadrature as the feedbacks; ``|objective - cost|`` of the optimum measures the gap
  between Ipopt's collocation and that re-simulation;
* ``rtol``, a relative allowance for integrator tolerances;
* local optimality: Ipopt finds a local optimum of a nonconvex problem (a feedback beating
  it would reveal that, and is flagged too).

A bounded feedback whose cost is below ``optimum (1 - tolerance)`` is flagged as a bug.
Feedbacks whose control leaves the bounds (the unbounded LQR law) solve a different
problem: their gap is reported but never flagged.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass

import numpy as np

import problems

from .openloop import OpenLoopResult, OpenLoopSettings, open_loop_optimum
from .registry import INTEGRATORS
from .settings import plain

__all__ = ["Gap", "ValidationResult", "validate_feedbacks", "study_gaps", "VERDICTS",
           "within_bounds", "feedback_name", "combine"]

#: Verdicts of a :class:`Gap`.
VERDICTS = ("ok", "bug", "unbounded", "no optimum")


def within_bounds(U: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """All rows of ``U`` (N, m) in ``[lo, hi]`` up to 1e-6 relative (Ipopt's bound slack)."""
    lo, hi = np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)
    scale = np.where(np.isfinite(lo) & np.isfinite(hi), np.maximum(np.abs(lo), np.abs(hi)), 1.0)
    slack = 1e-6 * np.maximum(scale, 1.0)
    return bool(np.all(U >= lo - slack) and np.all(U <= hi + slack))


@dataclass(frozen=True)
class Gap:
    """One feedback's cost against the open-loop optimum from one initial state.

    Attributes
    ----------
    name : str
        Feedback (``'Ricc l=4'``, ``'LQR'``, ...).
    state : str
        Initial state.
    cost, optimum : float
        Closed-loop cost and the open-loop optimum's re-simulated cost.
    gap : float
        ``(cost - optimum) / optimum``.
    tolerance : float
        Relative allowance ``rtol + |objective - optimum| / optimum``.
    max_control : float
    bounded : bool
        The feedback's control stayed in the bounds.
    verdict : str
        ``'ok'``; ``'bug'`` (bounded and ``gap < -tolerance``); ``'unbounded'`` (not
        comparable); ``'no optimum'`` (the open-loop solve failed, no bound available).
    """

    name: str
    state: str
    cost: float
    optimum: float
    gap: float
    tolerance: float
    max_control: float
    bounded: bool
    verdict: str

    @property
    def message(self) -> str:
        """A one-line explanation of the verdict."""
        pct = f"{100 * self.gap:+.3f} %"
        if self.verdict == "bug":
            return (f"BUG: {self.name} from {self.state} costs {self.cost:.6g}, below the open-loop "
                    f"optimum {self.optimum:.6g} by {-100 * self.gap:.3f} % > tolerance "
                    f"{100 * self.tolerance:.3f} %")
        if self.verdict == "unbounded":
            return (f"{self.name} from {self.state}: gap {pct}, not comparable: its control reaches "
                    f"|u| = {self.max_control:.3g}, outside the bounds of the open-loop problem")
        if self.verdict == "no optimum":
            return f"{self.name} from {self.state}: the open-loop solve failed, no lower bound"
        return f"{self.name} from {self.state}: gap {pct} (tolerance {100 * self.tolerance:.3f} %)"


def _gap(name, state, cost, max_control, bounded, optimum: Mapping, rtol: float) -> Gap:
    opt, obj, ok = optimum["cost"], optimum["objective"], optimum["success"]
    tol = rtol + abs(obj - opt) / abs(opt)
    gap = (cost - opt) / abs(opt)
    if not ok or not np.isfinite(opt):
        verdict = "no optimum"
    elif not bounded:
        verdict = "unbounded"
    elif gap < -tol:
        verdict = "bug"
    else:
        verdict = "ok"
    return Gap(name=name, state=state, cost=float(cost), optimum=float(opt), gap=float(gap),
               tolerance=float(tol), max_control=float(max_control), bounded=bool(bounded),
               verdict=verdict)


@dataclass(frozen=True)
class ValidationResult:
    """Gaps of all feedbacks to the open-loop optima.

    Attributes
    ----------
    gaps : tuple of Gap
    optima : dict
        Per initial state: the open-loop optimum's ``cost``, ``objective``, ``status``,
        ``iterations``, ``solve_time``, ``success``.
    rtol : float
    """

    gaps: tuple
    optima: dict
    rtol: float

    @property
    def bugs(self) -> list[Gap]:
        """The flagged gaps."""
        return [g for g in self.gaps if g.verdict == "bug"]

    def to_json(self, settings: dict | None = None) -> dict:
        """``{"table": "validation", "settings", "open_loop", "rows": {name: {state: ...}},
        "bugs": [messages]}``."""
        rows: dict = {}
        for g in self.gaps:
            rows.setdefault(g.name, {})[g.state] = dict(
                cost=g.cost, optimum=g.optimum, gap=g.gap, tolerance=g.tolerance,
                max_control=g.max_control, bounded=g.bounded, verdict=g.verdict)
        return plain({"table": "validation", "settings": settings or {"rtol": self.rtol},
                      "open_loop": self.optima, "rows": rows,
                      "bugs": [g.message for g in self.bugs]})


def combine(main: ValidationResult, *more: ValidationResult) -> ValidationResult:
    """``main``'s gaps followed by the gaps of ``more`` that ``main`` does not have (same
    name and state), e.g. a table's and those of the rows shown beside it."""
    seen = {(g.name, g.state) for g in main.gaps}
    gaps = list(main.gaps)
    for v in more:
        gaps += [g for g in v.gaps if (g.name, g.state) not in seen]
        seen |= {(g.name, g.state) for g in v.gaps}
    return ValidationResult(gaps=tuple(gaps), optima=main.optima, rtol=main.rtol)


def _optimum_numbers(res: OpenLoopResult) -> dict:
    return dict(cost=res.cost, objective=res.objective, status=res.status,
                iterations=res.iterations, solve_time=res.solve_time, success=res.success)


def validate_feedbacks(
    problem: problems.Problem,
    x0: np.ndarray,
    feedbacks: Mapping[str, Callable[[np.ndarray], np.ndarray]],
    T: float = 5.0,
    *,
    hold: float = 0.05,
    dt: float | None = None,
    integrator: str = "radau",
    rtol: float = 1e-4,
    state: str = "x0",
    open_loop: OpenLoopResult | OpenLoopSettings | None = None,
) -> tuple[ValidationResult, OpenLoopResult]:
    """Check feedbacks of a problem against its open-loop optimum.

    Each feedback is simulated with ``problems.simulate(method=integrator, hold=hold,
    dt=dt)``; the open-loop problem uses ``intervals = T / hold`` (so a held feedback is a
    feasible point of it), the problem's control bounds, and the LQR-free default initial
    guess.

    Parameters
    ----------
    problem : problems.Problem
    x0 : array_like, shape (n,)
    feedbacks : mapping of name to callable ``y -> u``
    T, hold : float
        Horizon and zero-order hold (``T`` a multiple of ``hold``).
    dt : float, optional
        Output grid of the cost quadrature; default ``hold / 10``.
    integrator : {'radau', 'bdf'}
    rtol : float
        Relative allowance beyond the transcription error.
    state : str
        Label of ``x0`` in the result.
    open_loop : OpenLoopResult or OpenLoopSettings, optional
        A precomputed optimum with the same intervals (skips the solve), or the settings of
        :func:`workbench.open_loop_optimum` (default ``OpenLoopSettings()``).

    Returns
    -------
    ValidationResult, OpenLoopResult
    """
    INTEGRATORS.check(integrator)
    if not isinstance(feedbacks, Mapping):
        raise TypeError(f"feedbacks must be a mapping of names to callables y -> u, got "
                        f"{type(feedbacks).__name__}; pass e.g. {{'HJB': feedback}}")
    for name, fb in feedbacks.items():
        if not callable(fb):
            raise TypeError(f"feedbacks[{name!r}] is a {type(fb).__name__}, not a callable y -> u")
    for name, value in (("T", T), ("hold", hold)):
        if isinstance(value, bool) or not isinstance(value, (int, float, np.integer, np.floating)) \
                or not (np.isfinite(value) and value > 0):
            raise ValueError(f"{name}={value!r} must be a positive finite number")
    intervals = int(round(T / hold))
    if intervals < 1 or abs(intervals * hold - T) > 1e-9 * T:
        raise ValueError(f"T={T} must be a positive multiple of hold={hold}")
    dt = hold / 10 if dt is None else float(dt)
    if isinstance(open_loop, OpenLoopResult):
        res = open_loop
    else:
        res = open_loop_optimum(problem, x0, T, intervals=intervals, dt=dt,
                                settings=OpenLoopSettings() if open_loop is None else open_loop)
    if len(res.u) != intervals:
        raise ValueError(f"open_loop has {len(res.u)} intervals, T / hold = {intervals}")
    opt = _optimum_numbers(res)
    gaps = []
    for name, fb in feedbacks.items():
        tr = problems.simulate(problem, x0, T, feedback=fb, method=integrator, dt=dt, hold=hold)
        gaps.append(_gap(name, state, tr.cost, np.max(np.abs(tr.u)),
                         within_bounds(tr.u, *problem.control_bounds), opt, rtol))
    return ValidationResult(gaps=tuple(gaps), optima={state: plain(opt)}, rtol=rtol), res


def feedback_name(reduction, method: str, rank: int) -> str:
    """``'Ricc l=4'``, with the solver and minimizer when they are not the defaults
    (``'Ricc l=6 polynomial exact'``)."""
    name = f"{method} l={rank}"
    entry = reduction.solver_at(rank)
    if entry.solver != "grid":
        name += f" {entry.solver}"
    if entry.minimizer != "set":
        name += f" {entry.minimizer}"
    return name


def study_gaps(result) -> ValidationResult:
    """Gaps of every feedback of a study (HJB per method and rank, LQR, LQR snapped,
    uncontrolled) to the open-loop optimum of the same initial state; HJB feedbacks are
    named by :func:`feedback_name`.

    Parameters
    ----------
    result : workbench.StudyResult

    Returns
    -------
    ValidationResult
        Empty (no gaps) if the study ran no ``'open_loop'`` reference.
    """
    s = result.settings
    rtol = s.validation_rtol
    if not result.has_baseline("open_loop"):
        return ValidationResult(gaps=(), optima={}, rtol=rtol)
    optima = {x: result.baseline("open_loop", x).numbers for x in s.initial_states}
    gaps = []
    for x in s.initial_states:
        for m in s.reduction.methods:
            for r in s.reduction.ranks:
                n = result.entry(m, r).numbers
                gaps.append(_gap(feedback_name(s.reduction, m, r), x, n["cost"][x], n["max_control"][x],
                                 n["bounded"][x], optima[x], rtol))
        for kind in ("LQR", "LQR_snapped", "uncontrolled"):
            if result.has_baseline(kind):
                n = result.baseline(kind, x).numbers
                gaps.append(_gap(kind, x, n["cost"], n["max_control"], n["bounded"], optima[x], rtol))
    keep = ("cost", "objective", "status", "iterations", "solve_time", "success")
    return ValidationResult(gaps=tuple(gaps),
                            optima={x: {k: optima[x][k] for k in keep} for x in s.initial_states},
                            rtol=rtol)
