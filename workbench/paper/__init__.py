"""The paper's experiments, report and figures (the app behind ``python -m workbench paper``).

Table 1 and Table 2 are two studies (:mod:`workbench.paper.settings`) run in one sweep
(:func:`run_experiments`), shown beside the paper's numbers (:mod:`workbench.paper.values`)
in the report (:mod:`workbench.paper.report`) and the paper's figures
(:mod:`workbench.paper.figures`). Only the command line's paper commands import this
package.
"""

from .experiments import Experiments, run_experiments, table1, table1_json, table2, table2_json
from .settings import (beside, exact_rows, paper_scheme, polynomial_columns, table1_problem, table1_settings,
                       table2_problem, table2_settings)

__all__ = ["run_experiments", "table1", "table2", "Experiments", "table1_settings", "table2_settings",
           "table1_problem", "table2_problem", "paper_scheme", "exact_rows", "polynomial_columns", "beside",
           "table1_json", "table2_json"]
