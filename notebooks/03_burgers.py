# ---
# jupyter:
#   jupytext:
#     formats: py:percent
#     text_representation:
#       extension: .py
#       format_name: percent
#   kernelspec:
#     display_name: Python 3
#     language: python
#     name: python3
# ---

# %% [markdown]
# # The paper's Burgers example: Table 2 and the open-loop check
#
# `w_t - 0.2 w_xx + 5 w w_x = 1_[-0.7,-0.5](x) u(t)`, n = 61, cost
# `int (100 z^2 + 0.1 u^2) e^{-t} dt` with `z = int w dx`, 41 controls in [-5, 5]. The HJB of
# each reduced model gives the full-order feedback `u(x) = argmin_u {f(x,u) . W Dv_l(W'x) + g(x,u)}`;
# its closed loop on the full nonlinear model is simulated to T = 5 (Radau, zero-order hold).
# The reference rows: LQR of the linearization (unbounded), no control, and the bounded
# open-loop optimum (single shooting on the hold intervals), which no bounded held feedback may beat.
#
# Set `WORKBENCH_NOTEBOOK_QUICK=1` for small settings (the test suite does).

# %%
import os
import pathlib
import tempfile

import numpy as np

import problems
import reduction
import workbench
from workbench.paper import table2, table2_settings
from workbench.paper.figures import make_figures
from workbench.paper.report import table2_markdown, validation_markdown

QUICK = os.environ.get("WORKBENCH_NOTEBOOK_QUICK") == "1"
OUT = pathlib.Path(tempfile.mkdtemp(prefix="wb-burgers-")) if QUICK else pathlib.Path("results")
JOBS = 1 if QUICK else None  # plain-script runs have no __main__ guard

# %% [markdown]
# ## The model and its LQR oracle

# %%
p = problems.burgers()
lq = reduction.LQRResult.from_problem(p)
for name in ("x01", "x02"):
    x0 = p.initial_states[name]
    print(f"{name}: |x0|_inf = {np.abs(x0).max():.3f}, x'Px of the linearization = {lq.value(x0):.5f}")

# %% [markdown]
# ## Table 2
# Table 2 is a study of the Burgers problem (`workbench.study` runs the same for any problem,
# see the notebook `04_study.py`), shown beside the paper's numbers.

# %%
import dataclasses

settings = table2_settings(quick=QUICK)
if QUICK:
    red = dataclasses.replace(settings.reduction, methods=("Ricc", "POD"), ranks=(1, 2))
    settings = dataclasses.replace(settings, reduction=red, initial_states=("x01",),
                                   figure_cases=(("Ricc", 2),))
t2 = table2(settings, cache=workbench.Cache(OUT / "cache"), jobs=JOBS, progress=not QUICK)
print(table2_markdown(t2))

# %% [markdown]
# ## Open-loop validation
# The gap of every feedback to the open-loop optimum; the unbounded LQR law is reported but
# not compared (its control may leave [-5, 5]).

# %%
check = t2.gaps  # the gaps of every feedback to the open-loop optimum
print(validation_markdown(check, t2))
assert not check.bugs

# %% [markdown]
# ## Figures: space-time states, output and control

# %%
paths = make_figures(None, t2, out=OUT / "figures")
print("\n".join(str(path) for path in paths))
