"""Both tables in one sweep: one process pool for all cases, slowest first.

:func:`run_experiments` is what ``python -m workbench paper`` runs; :func:`workbench.table1`
and :func:`workbench.table2` are the one-table shortcuts.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

from .cache import Cache
from .settings import BaselineCase, Table1Case, Table1Settings, Table2Case, Table2Settings
from .sweep import Progress, run_cases
from .table1 import Table1Result
from .table1 import run_case as run_table1_case
from .table2 import Table2Result, run_baseline
from .table2 import run_case as run_table2_case

__all__ = ["run_experiments", "run_any", "Experiments"]


def run_any(case: Table1Case | Table2Case | BaselineCase) -> tuple[dict, dict]:
    """Dispatch a case to its runner (a pure function of the case)."""
    if isinstance(case, BaselineCase):
        return run_baseline(case)
    if isinstance(case, Table2Case):
        return run_table2_case(case)
    if isinstance(case, Table1Case):
        return run_table1_case(case)
    raise TypeError(f"case must be a Table1Case, Table2Case or BaselineCase, got {type(case).__name__}")


@dataclass(frozen=True, eq=False)
class Experiments:
    """What :func:`run_experiments` ran.

    Attributes
    ----------
    table1 : Table1Result or None
    table2 : Table2Result or None
    variants : tuple of Table1Result
        Table 1 under the variant settings, in the order given.
    seconds : float
        Wall time of the joint sweep (also the ``seconds`` of each result).
    """

    table1: Table1Result | None
    table2: Table2Result | None
    variants: tuple
    seconds: float


def run_experiments(
    table1: Table1Settings | None = None,
    table2: Table2Settings | None = None,
    *,
    variants: Sequence[Table1Settings] = (),
    cache: Cache,
    jobs: int | None = None,
    progress: Progress | bool = True,
    name: str = "paper",
) -> Experiments:
    """Run (or load) Table 1, Table 2 and Table 1 variants in one parallel sweep.

    The open-loop optima (the slowest cases) are submitted first, then the HJB cases with
    the largest grids, so the pool stays busy to the end.

    Parameters
    ----------
    table1, table2 : settings, optional
        Omit one to run only the other.
    variants : sequence of Table1Settings
        More Table 1 sweeps (e.g. other ``hjb_options``) in the same pool.
    cache : Cache
    jobs : int, optional
        Worker processes (default: the available cores).
    progress : Progress or bool
    name : str
        Label of the progress lines.

    Returns
    -------
    Experiments
    """
    start = time.perf_counter()
    sets1 = ([table1] if table1 is not None else []) + list(variants)
    c1 = [s.cases() for s in sets1]
    c2 = table2.cases() if table2 is not None else []
    b2 = table2.baseline_cases() if table2 is not None else []
    opt = [c for c in b2 if c.baseline == "open_loop"]
    cheap = [c for c in b2 if c.baseline != "open_loop"]
    # Largest HJB grids first (nodes ** rank), then the rest; identical cases run once.
    hjb_cases = sorted(c2 + [c for cs in c1 for c in cs], key=lambda c: -(c.nodes ** c.rank))
    order = list(dict.fromkeys(opt + hjb_cases + cheap))
    results = run_cases(name, order, run_any, cache=cache, jobs=jobs, progress=progress)
    by_case = dict(zip(order, results))
    seconds = time.perf_counter() - start
    t1s = [Table1Result(settings=s, cases=cs, results=[by_case[c] for c in cs], seconds=seconds)
           for s, cs in zip(sets1, c1)]
    r2 = None
    if table2 is not None:
        r2 = Table2Result(settings=table2, cases=c2, results=[by_case[c] for c in c2],
                          baselines=b2, baseline_results=[by_case[c] for c in b2],
                          seconds=seconds)
    r1 = t1s.pop(0) if table1 is not None else None
    return Experiments(table1=r1, table2=r2, variants=tuple(t1s), seconds=seconds)
