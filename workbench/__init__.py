"""Full-order feedback from reduced HJB solutions, open-loop validation, studies (stage 4).

``problems`` -> ``reduction`` -> ``hjb`` -> **workbench**. What a user of the pipeline calls:

* :class:`HJBFeedback` (``HJBFeedback.from_solution(problem, basis, solution)``): the
  full-order feedback ``u(x) = argmin_u {f(x,u) . W Dv_l(W'x) + g(x,u)}`` of either solver's
  value function (``hjb.solve`` or ``hjb.solve_polynomial``), over the control set or, with
  ``minimizer="exact"``, exactly;
* :func:`open_loop_optimum` and :func:`validate_feedbacks`: the bounded open-loop optimum
  (Ipopt) and the gap of feedbacks to it;
* :func:`study`: bases x ranks, reduced HJBs (``solver="grid" | "polynomial"``), closed
  loops of the full model, LQR, uncontrolled and open-loop references, gaps and verdicts,
  cached and run on Dask (``python -m workbench study MODULE:FUNCTION`` from the command
  line).

Names are imported on first use, so ``import workbench`` is cheap and imports neither
matplotlib nor the paper's app (:mod:`workbench.paper`, used by ``python -m workbench
paper``). Everything else is importable by module path (``workbench.report``,
``workbench.figures``, ``workbench.sweep``, ``workbench.registry``).
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

__all__ = [
    "HJBFeedback", "open_loop_optimum", "OpenLoopResult", "OpenLoopSettings", "validate_feedbacks", "ValidationResult",
    "Gap", "study", "StudySettings", "ReductionSettings", "GridHJB", "PolynomialHJB", "ValueTest",
    "StudyResult", "Cache",
]

_WHERE = {
    "HJBFeedback": "feedback", "open_loop_optimum": "openloop", "OpenLoopResult": "openloop",
    "OpenLoopSettings": "openloop",
    "validate_feedbacks": "validation", "ValidationResult": "validation", "Gap": "validation",
    "study": "studies", "StudySettings": "studies", "StudyResult": "studies", "ValueTest": "cases",
    "ReductionSettings": "settings", "Cache": "cache", "GridHJB": "solvers",
    "PolynomialHJB": "solvers", "hjb_table": "settings", "default_nodes": "settings",
}

if TYPE_CHECKING:  # pragma: no cover - for type checkers and IDEs
    from .cache import Cache
    from .cases import ValueTest
    from .feedback import HJBFeedback
    from .openloop import OpenLoopResult, OpenLoopSettings, open_loop_optimum
    from .settings import ReductionSettings, default_nodes, hjb_table
    from .solvers import GridHJB, PolynomialHJB
    from .studies import StudyResult, StudySettings, study
    from .validation import Gap, ValidationResult, validate_feedbacks


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        value = getattr(importlib.import_module(f".{_WHERE[name]}", __name__), name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'workbench' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))
