"""Both tables in one sweep (slowest cases first), and the one-table shortcuts.

:func:`run_experiments` is what ``python -m workbench paper`` runs: the Table 1 study of the
linear example, the Table 2 study of Burgers, Table 1 variants (e.g. the paper's HJB
scheme) and the studies shown beside either table (the exact minimizer's rows, the
polynomial solver's columns) share one Dask sweep; :func:`table1` and :func:`table2` run one
of them.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from ..cases import run_any, solve_key
from ..problemspec import ProblemSpec
from ..studies import StudyResult, StudySettings, sweep_order
from ..sweep import Progress, run_cases
from .settings import table1_problem, table1_settings, table2_problem, table2_settings
from .values import TABLE1, TABLE2

__all__ = ["run_experiments", "table1", "table2", "Experiments", "table1_json", "table2_json"]


@dataclass(frozen=True, eq=False)
class Experiments:
    """What :func:`run_experiments` ran.

    Attributes
    ----------
    table1 : StudyResult or None
    table2 : StudyResult or None
    variants : tuple of StudyResult
        Table 1 under the variant settings, in the order given.
    seconds : float
        Wall time of the joint sweep (also the ``seconds`` of each result).
    table1_extra, table2_extra : tuple of StudyResult
        Studies shown beside Table 1 / Table 2 (rows or columns of the same table), in the
        order given.
    """

    table1: StudyResult | None
    table2: StudyResult | None
    variants: tuple
    seconds: float
    table1_extra: tuple = ()
    table2_extra: tuple = ()


def run_experiments(
    table1: StudySettings | None = None,
    table2: StudySettings | None = None,
    *,
    variants: Sequence[StudySettings] = (),
    table1_extra: Sequence[StudySettings] = (),
    table2_extra: Sequence[StudySettings] = (),
    cache: Any = None,
    jobs: int | None = None,
    scheduler: Any = None,
    progress: Progress | bool = True,
    name: str = "paper",
) -> Experiments:
    """Run (or load) Table 1, Table 2 and Table 1 variants in one sweep.

    Parameters
    ----------
    table1, table2 : StudySettings, optional
        :func:`~workbench.paper.settings.table1_settings` /
        :func:`~workbench.paper.settings.table2_settings`; omit one to run only the other.
    variants : sequence of StudySettings
        More Table 1 studies (e.g. other ``hjb_options``) in the same sweep.
    table1_extra, table2_extra : sequence of StudySettings
        Studies of the linear example / of Burgers shown beside Table 1 / Table 2
        (:func:`~workbench.paper.settings.exact_rows`,
        :func:`~workbench.paper.settings.polynomial_columns`).
    cache : workbench.Cache, optional
    jobs, scheduler
        See :func:`workbench.sweep.run_cases`.
    progress : Progress or bool
    name : str
        Label of the progress lines.

    Returns
    -------
    Experiments
    """
    start = time.perf_counter()
    need1 = table1 is not None or variants or table1_extra
    need2 = table2 is not None or table2_extra
    spec1 = ProblemSpec.from_problem(table1_problem()) if need1 else None
    spec2 = ProblemSpec.from_problem(table2_problem()) if need2 else None
    plans = ([("table1", table1, spec1)] if table1 is not None else []) + [
        ("variant", s, spec1) for s in variants] + [("table1_extra", s, spec1) for s in table1_extra] + (
        [("table2", table2, spec2)] if table2 is not None else []) + [
        ("table2_extra", s, spec2) for s in table2_extra]
    built = [(tag, s, spec, s.cases(spec), s.baseline_cases(spec)) for tag, s, spec in plans]
    order = sweep_order([c for *_, cs, bs in built for c in cs + bs])
    results = run_cases(name, order, run_any, cache=cache, jobs=jobs, scheduler=scheduler,
                        progress=progress, share=solve_key)
    by_case = dict(zip(order, results))
    seconds = time.perf_counter() - start
    out: dict = {"table1": [], "variant": [], "table1_extra": [], "table2": [], "table2_extra": []}
    for tag, s, spec, cs, bs in built:
        out[tag].append(StudyResult(name=spec.name, problem=spec, settings=s, cases=cs,
                                    results=[by_case[c] for c in cs], baselines=bs,
                                    baseline_results=[by_case[c] for c in bs], seconds=seconds))
    return Experiments(table1=(out["table1"] or [None])[0], table2=(out["table2"] or [None])[0],
                       variants=tuple(out["variant"]), seconds=seconds,
                       table1_extra=tuple(out["table1_extra"]), table2_extra=tuple(out["table2_extra"]))


def table1(settings: StudySettings | None = None, *, cache: Any = None, jobs: int | None = None,
           scheduler: Any = None, progress: Progress | bool = True) -> StudyResult:
    """Run (or load) Table 1 (default :func:`~workbench.paper.settings.table1_settings`)."""
    settings = table1_settings() if settings is None else settings
    return run_experiments(settings, None, cache=cache, jobs=jobs, scheduler=scheduler,
                           progress=progress, name="table1").table1


def table2(settings: StudySettings | None = None, *, cache: Any = None, jobs: int | None = None,
           scheduler: Any = None, progress: Progress | bool = True) -> StudyResult:
    """Run (or load) Table 2 with its reference rows (default
    :func:`~workbench.paper.settings.table2_settings`)."""
    settings = table2_settings() if settings is None else settings
    return run_experiments(None, settings, cache=cache, jobs=jobs, scheduler=scheduler,
                           progress=progress, name="table2").table2


def _beside_json(result: StudyResult, rows: dict) -> dict:
    r = result.settings.reduction
    return {"solver": r.solver, "minimizer": r.minimizer, "ranks": list(r.ranks), "rows": rows}


def table1_json(t1: StudyResult, extra: Sequence[StudyResult] = ()) -> dict:
    """``{"table": "1", "settings", "rows": {method: {hjb_error, projection_error,
    discretization_error: [per rank], paper: [per rank]}}}``; with ``extra`` (studies shown
    beside it) also ``"beside": [{solver, minimizer, ranks, rows}]``."""
    from ..settings import as_dict

    keys = ("hjb_error", "projection_error", "discretization_error")
    s = t1.settings
    rows = {m: dict(**{k: t1.column(m, k) for k in keys},
                    paper=[TABLE1[m].get(r) for r in s.reduction.ranks])
            for m in s.reduction.methods}
    doc = {"table": "1", "settings": dict(as_dict(s), problem=as_dict(t1.problem)), "rows": rows}
    if extra:
        doc["beside"] = [_beside_json(e, {m: {k: e.column(m, k) for k in keys}
                                          for m in e.settings.reduction.methods}) for e in extra]
    return doc


def table2_json(t2: StudyResult, extra: Sequence[StudyResult] = ()) -> dict:
    """The study's JSON (:meth:`StudyResult.to_json`) with ``"table": "2"`` and the paper's
    numbers (``"paper"``); with ``extra`` also ``"beside": [{solver, minimizer, ranks, rows:
    {method: {state: [cost per rank]}}, gaps}]``."""
    s = t2.settings
    paper: dict = {}
    for m in s.reduction.methods:
        paper[m] = {x: [TABLE2[m][x].get(r) for r in s.reduction.ranks] if x in TABLE2.get(m, {}) else None
                    for x in s.initial_states}
    paper["LQR"] = {x: TABLE2["LQR"].get(x) for x in s.initial_states}
    doc = dict({"table": "2"}, **t2.to_json(), paper=paper)
    if extra:
        doc["beside"] = []
        for e in extra:
            d = e.to_json()
            rows = {m: d["rows"][m] for m in e.settings.reduction.methods}
            doc["beside"].append(dict(_beside_json(e, rows), gaps=d["gaps"]))
    return doc
