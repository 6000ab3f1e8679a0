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
# # The paper's linear example: Table 1 and where its errors come from
#
# `w_t - 0.2 w_xx + 2 w_x = 1_[-0.5,-0.1](x) u(t)` on (-1, 1), n = 61, cost
# `int (20 z^2 + 0.1 u^2) dt`. For each basis (POD, POD-adjoint, balanced truncation, Riccati)
# and rank l the reduced HJB is solved and `v_hat(x) = v_l(W'x)` is compared with the exact
# LQR value `x'Px` at 50 seeded test states. The reduced ARE value `(W'x)' P_l (W'x)` splits
# every entry into the basis' projection error and the HJB solver's error.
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
from workbench.paper import table1, table1_settings
from workbench.paper.figures import make_figures
from workbench.paper.report import table1_markdown

QUICK = os.environ.get("WORKBENCH_NOTEBOOK_QUICK") == "1"
OUT = pathlib.Path(tempfile.mkdtemp(prefix="wb-linear-")) if QUICK else pathlib.Path("results")
# jobs=1 in quick mode: this file also runs as a plain script without a __main__ guard.
JOBS = 1 if QUICK else None

# %% [markdown]
# ## The oracles first
# `x'Px` from the full ARE is the exact value; the Riccati basis' eigenvalues of P give the
# Eckart-Young bound `|x'Px - x'P_l x| <= s_{l+1} |x|^2`.

# %%
p = problems.advection_diffusion()
lin = p.linearize()
full = reduction.lqr(lin.A, lin.B, lin.Q, lin.R)
X = reduction.cube_samples(p.n, 0.2, 50, seed=0)
print(f"ARE residual {full.residual:.1e}; mean x'Px over the test set {full.value(X).mean():.6f}")
ricc = reduction.riccati_basis(p, 4)
print("leading eigenvalues of P:", np.array2string(ricc.values[:5], precision=4))

# %% [markdown]
# ## Table 1
# Table 1 is a study of the linear example with a value test: `table1_settings()` fixes
# everything (grid per l, controls, test set, seeds) in a frozen `StudySettings`;
# `table1` runs the sweep on Dask worker processes and caches every entry on disk, so a
# second call is instant.

# %%
import dataclasses

settings = table1_settings(quick=QUICK)
if QUICK:  # ranks 1 and 2 only, and the control figure at l = 2
    settings = dataclasses.replace(settings, reduction=dataclasses.replace(settings.reduction, ranks=(1, 2)),
                                   figure_cases=tuple((m, 2) for m in settings.reduction.methods))
cache = workbench.Cache(OUT / "cache")
t1 = table1(settings, cache=cache, jobs=JOBS, progress=not QUICK)
print(table1_markdown(t1))

# %%
again = table1(settings, cache=cache, jobs=JOBS, progress=False)
assert all(r.cached for r in again.results)
print("second call: every entry from the cache")

# %% [markdown]
# ## Figures
# The value at `0.2 e_i`, the controls from `x = 0.2 (B + C')`, the dominant basis vectors,
# and our error split (projection against HJB discretization).

# %%
paths = make_figures(t1, out=OUT / "figures")
print("\n".join(str(path) for path in paths))
