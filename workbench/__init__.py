"""Experiments, command line and report for the MOR + HJB pipeline (stage 4).

``problems`` -> ``reduction`` -> ``hjb`` -> **workbench**. The paper's experiments are
frozen settings (:class:`Table1Settings`, :class:`Table2Settings`) and pure functions of
them (:func:`table1`, :func:`table2`, :func:`run_experiments`), cached on disk
(:class:`Cache`) and run in parallel processes (:func:`run_cases`);
:func:`validate_table2` and :func:`validate_feedbacks` check feedbacks against the
open-loop optimum (:func:`open_loop_optimum`); :class:`HJBFeedback` turns a reduced HJB
solution into a full-order feedback. ``python -m workbench paper`` runs everything and
writes the report.
"""

from .cache import Cache, CacheWarning, code_version
from .experiments import run_experiments
from .feedback import HJBFeedback, build_problem, linear_feedback, outside_fraction
from .figures import make_figures
from .openloop import OpenLoopResult, open_loop_optimum
from .report import write_report
from .settings import BaselineCase, Table1Case, Table1Settings, Table2Case, Table2Settings
from .sweep import Progress, SweepError, run_cases
from .table1 import Table1Result, table1
from .table2 import Table2Result, full_lqr, table2
from .validation import Gap, ValidationResult, validate_feedbacks, validate_table2

__all__ = [
    "Table1Settings", "Table2Settings", "Table1Case", "Table2Case", "BaselineCase",
    "table1", "table2", "run_experiments", "Table1Result", "Table2Result", "full_lqr",
    "Cache", "CacheWarning", "code_version", "run_cases", "Progress", "SweepError",
    "HJBFeedback", "build_problem", "linear_feedback", "outside_fraction",
    "open_loop_optimum", "OpenLoopResult",
    "validate_feedbacks", "validate_table2", "ValidationResult", "Gap",
    "make_figures", "write_report",
]
