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
# # Quick start: your own PDE, reduced, controlled through the HJB equation, validated
#
# This notebook defines a control problem that the package does **not** ship, a nonlinear
# advection-diffusion-reaction equation on (0, 1) with a non-polynomial source,
#
# $$ w_t = 0.1\, w_{xx} - 0.5\, w_x + 0.5 \sin w + 1_{[0.1, 0.3]}(x)\, u(t), $$
#
# with homogeneous Dirichlet boundaries, output $z = $ mean of $w$ over $[0.6, 0.9]$, cost
# $\int (10 z^2 + 0.05 u^2) e^{-0.5 t} dt$ and controls in $[-3, 3]$, and runs the whole
# pipeline on it: reduction (Riccati basis and POD-adjoint), the reduced HJB, the full-order
# feedback, and the check against the open-loop optimum.
#
# Set `WORKBENCH_NOTEBOOK_QUICK=1` for small settings (the test suite does).

# %%
import os

import casadi as ca
import numpy as np

import hjb
import problems
import reduction
import workbench

QUICK = os.environ.get("WORKBENCH_NOTEBOOK_QUICK") == "1"
NODES = 31 if QUICK else 81  # HJB nodes per axis (l = 2)
T, HOLD = (2.0, 0.1) if QUICK else (4.0, 0.05)

# %% [markdown]
# ## 1. The problem, symbolically
# Finite differences come from `problems.Mesh1D`; everything else is CasADi. The upwind
# first derivative matches the flow direction (velocity 0.5 > 0).

# %%
mesh = problems.Mesh1D.dirichlet(0.0, 1.0, n=30)
w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
rhs = (0.1 * (mesh.second_derivative() @ w) - 0.5 * (mesh.upwind_derivative(0.5) @ w)
       + 0.5 * ca.sin(w) + mesh.indicator(0.1, 0.3) * u)
z = mesh.average_weights(0.6, 0.9) @ w
p = problems.Problem(
    state=w, control=u, rhs=rhs, cost=10 * z**2 + 0.05 * u**2, output=z, discount=0.5,
    control_bounds=(-3.0, 3.0), mesh=mesh, name="sine_reaction",
    initial_states={"bump": 0.5 * np.sin(np.pi * mesh.x) ** 2},
)
x0 = p.initial_states["bump"]
lin = p.linearize()
print(f"n = {p.n}, spectral abscissa of A = {np.linalg.eigvals(lin.A).real.max():.3f}")

# %% [markdown]
# ## 2. Reduction
# Two bases of rank 2: the Riccati basis (leading eigenvectors of the LQR solution P of the
# linearization) and POD of the adjoint along the paper's snapshot run (`u = sin t`).
# `reduction.project` returns a reduced `Problem` whose `f` and `g` are fast NumPy callables;
# `sin w` is not a polynomial, so the projection evaluates `W' f(V y, u)` with CasADi.

# %%
bases = {"Ricc": reduction.riccati_basis(p, 2), "PODadj": reduction.pod_adjoint(p, 2)}
models = {name: reduction.project(p, b) for name, b in bases.items()}
full = reduction.lqr(lin.A, lin.B, lin.Q, lin.R, discount=p.discount)
for name, b in bases.items():
    err = reduction.projection_errors(p, b, reduction.cube_samples(p.n, 0.5, 50, seed=0), full=full)
    print(f"{name}: W'V = I to {b.biorthogonality_error():.1e}, structure {models[name].structure}, "
          f"projection error of the value (reduced ARE vs x'Px) {err.mean:.4f}")

# %% [markdown]
# ## 3. The reduced HJB
# The box Theta_2 contains `W'x` for every `|x|_inf <= 0.5` (the paper's construction); the
# solver's defaults choose the scheme and the time step.

# %%
controls = np.linspace(-3.0, 3.0, 31)[:, None]
solutions = {}
for name, b in bases.items():
    lo, hi = reduction.reduced_box(b, 0.5)
    grid = hjb.Grid.uniform(lo, hi, (NODES, NODES))
    sol = hjb.solve(models[name].f, models[name].g, grid, controls, discount=p.discount,
                    settings=hjb.GridSettings(progress=False))
    solutions[name] = sol
    v, vx = sol.value(b.reduce(x0)[None])[0], full.value(x0)
    print(f"{name}: {sol.message}; v_hat(x0) = {v:.5f}, x'Px = {vx:.5f} (LQR oracle of the linearization)")

# %% [markdown]
# ## 4. Full-order feedback and closed loops
# `workbench.HJBFeedback` is `u(x) = argmin_u { f(x,u) . W Dv_l(W'x) + g(x,u) }` with the
# *full* model's f and g, built from the basis and the reduced solution (its gradient and
# control set). Closed loops use a zero-order hold (the feedback is discontinuous).

# %%
feedbacks = {f"HJB {name}": workbench.HJBFeedback.from_solution(p, b, solutions[name])
             for name, b in bases.items()}
feedbacks["LQR (clipped to [-3, 3])"] = lambda y: np.clip(-full.K @ y, -3.0, 3.0)
feedbacks["uncontrolled"] = lambda y: np.zeros(1)
for name, fb in feedbacks.items():
    tr = problems.simulate(p, x0, T, feedback=fb, method="radau", dt=HOLD / 10, hold=HOLD)
    print(f"{name:>26}: cost {tr.cost:.5f}, max |u| {np.abs(tr.u).max():.2f}")

# %% [markdown]
# ## 5. Validation against the open-loop optimum
# No feedback held on the same intervals and bounded like the HJB controls can beat the
# open-loop optimum (Ipopt) by more than the transcription tolerance; one that did would be
# flagged as a bug.

# %%
result, opt = workbench.validate_feedbacks(p, x0, feedbacks, T, hold=HOLD)
print(f"open-loop optimum {opt.cost:.5f} ({opt.message}, {opt.solve_time:.1f} s)")
for gap in result.gaps:
    print(" ", gap.message)
assert not result.bugs, [g.message for g in result.bugs]
