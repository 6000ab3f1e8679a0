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
# # A study of your own problem: the paper's comparison in one call
#
# The paper compares reduction methods and ranks by the closed-loop cost of their HJB
# feedbacks on the full model, against the LQR law, no control and the open-loop optimum.
# `workbench.study` makes that comparison for any `problems.Problem`. Here a problem the
# package does not ship: a reaction-diffusion equation with an exponential source whose
# origin is unstable,
#
# $$ w_t = 0.05\, w_{xx} + 0.3\,(e^{w} - 1) + 1_{[0.1, 0.4]}(x)\, u(t), $$
#
# on (0, 1) with Dirichlet boundaries, output $z$ = mean of $w$ over $[0.5, 0.9]$, cost
# $\int (20 z^2 + 0.02\,|w|^2/n + 0.05 u^2) e^{-0.5 t} dt$ and controls in $[-2, 2]$.
# The same study from the command line, for a file `my_pde.py` with a function
# `make_problem()`:
#
# ```bash
# python -m workbench study my_pde.py:make_problem --methods Ricc,PODadj,POD --ranks 1,2 --T 3
# ```
#
# Set `WORKBENCH_NOTEBOOK_QUICK=1` for small settings (the test suite does).

# %%
import os
import pathlib
import tempfile

import casadi as ca
import numpy as np

import problems
import workbench
from workbench.figures import study_figures
from workbench.report import findings, study_markdown

QUICK = os.environ.get("WORKBENCH_NOTEBOOK_QUICK") == "1"
OUT = pathlib.Path(tempfile.mkdtemp(prefix="wb-study-")) if QUICK else pathlib.Path("results/study-notebook")
# jobs=1 in quick mode (one process): this file also runs as a plain script, which Dask's
# worker processes would re-import; in a notebook the default (a LocalCluster) is fine.
JOBS = 1 if QUICK else None

# %% [markdown]
# ## 1. The problem

# %%
mesh = problems.Mesh1D.dirichlet(0.0, 1.0, n=16 if QUICK else 30)
w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
z = mesh.average_weights(0.5, 0.9) @ w
p = problems.Problem(
    state=w, control=u,
    rhs=0.05 * (mesh.second_derivative() @ w) + 0.3 * (ca.exp(w) - 1) + mesh.indicator(0.1, 0.4) * u,
    cost=20 * z**2 + 0.02 * ca.sumsqr(w) / mesh.n + 0.05 * u**2, output=z, discount=0.5,
    control_bounds=(-2.0, 2.0), mesh=mesh, name="exp_source",
)
x = mesh.x
states = {"hump": 0.4 * np.sin(np.pi * x), "front": 0.3 * (x > 0.5)}
print(f"n = {p.n}; spectral abscissa of A = {np.linalg.eigvals(p.linearize().A).real.max():.3f} "
      "(> 0: the origin is unstable without control)")

# %% [markdown]
# ## 2. The study
# Bases x ranks, one reduced HJB each, closed loops of the full model from each initial
# state, and the reference rows. The reduced HJB solver is one entry per rank
# (`workbench.GridHJB(nodes, hjb.GridSettings(...))`); everything not passed as a keyword
# is in a frozen `StudySettings` (hold, output grid, box, open-loop transcription, ...).

# %%
settings = workbench.StudySettings(hold=0.1, dt=0.05) if QUICK else workbench.StudySettings(hold=0.05, dt=0.01)
nodes = (21, 9) if QUICK else (81, 25)  # HJB grid nodes per axis at l = 1, 2
result = workbench.study(
    p, states, methods=("Ricc", "PODadj", "POD"), T=2.0 if QUICK else 3.0,
    hjb={rank: workbench.GridHJB(n) for rank, n in zip((1, 2), nodes)},
    controls=11 if QUICK else 41, settings=settings,
    cache=workbench.Cache(OUT / "cache"), jobs=JOBS, progress=not QUICK,
)
print(study_markdown(result))

# %% [markdown]
# ## 3. The numbers as JSON, the findings, the figures
# `to_json()` is what `--json` writes: costs per method, keyed by the initial states, one
# entry per rank; the reference rows; the gaps to the open-loop optimum with verdicts.

# %%
doc = result.to_json()
print({k: doc["rows"][k] for k in ("LQR", "uncontrolled", "open_loop")})
for line in findings(result):
    print("-", line)
for path in study_figures(result, out=OUT / "figures"):
    print(path)
assert not result.gaps.bugs, [g.message for g in result.gaps.bugs]
