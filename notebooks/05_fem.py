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
# # Finite elements on your own domain: Allen-Cahn in an L-shaped room
#
# A finite-element model has the form $M y' = f(y, u)$ with a sparse SPD mass matrix $M$.
# `problems.fem` assembles one with scikit-fem: P1 elements on an L-shaped domain
# $\Omega = (-1, 1)^2 \setminus (0, 1)^2$, homogeneous Dirichlet boundaries, the unstable
# reaction of Allen-Cahn,
#
# $$ w_t = 0.08\, \Delta w + w - w^3 + 1_{\Omega_c}(x)\, u(t), $$
#
# controlled on a patch $\Omega_c$ of the lower-left arm, output $z$ = the mean of $w$ over a
# patch $\Omega_o$ of the upper-left arm, cost $\int (10 z^2 + 0.01 u^2) e^{-0.1 t} dt$,
# $|u| \le 5$. The Riccati basis is computed in the $M$ inner product ($W' M V = I$), the
# reduced HJB is solved on a grid, and the full-order feedback controls the finite-element
# model. The same problem is `docs/examples/fem_allen_cahn.py`, which
# `python -m workbench study docs/examples/fem_allen_cahn.py:make_problem` studies.
#
# Set `WORKBENCH_NOTEBOOK_QUICK=1` for small settings (the test suite does).

# %%
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import hjb  # noqa: E402
import problems  # noqa: E402
import reduction  # noqa: E402
import workbench  # noqa: E402
from problems.fem import FESpace, fem_problem  # noqa: E402

QUICK = os.environ.get("WORKBENCH_NOTEBOOK_QUICK") == "1"
ACTUATOR = ((-0.8, -0.4), (-0.8, -0.4))  # (x range, y range)
SENSOR = ((-0.8, -0.4), (0.4, 0.8))

room = FESpace("lshape", 3 if QUICK else 5, element="P1", boundary="dirichlet")
p = fem_problem(
    room, nu=0.08, reaction=lambda w: w - w**3, control_regions=(ACTUATOR,),
    output_region=SENSOR, weights=(10.0, 0.01), control_bounds=(-5.0, 5.0), discount=0.1,
    initial_states={"bump": lambda x, y: 0.5 * (1 - x**2) * (1 - y**2)}, name="allen_cahn_lshape",
)
x0 = p.initial_states["bump"]
print(f"n = {p.n} unknowns (P1, {room.mesh.t.shape[1]} triangles), mass matrix "
      f"{p.mass.shape} with {p.mass.nnz} nonzeros")

# %% [markdown]
# ## The domain, the actuator and the sensor
#
# `room.mesh` is scikit-fem's mesh (`p` the vertices, `t` the triangles); the state holds the
# free nodal values (`room.free`), the boundary values are 0.

# %%
mesh = room.mesh


def nodal(y):
    """Nodal values on every vertex (0 on the Dirichlet boundary) of a state y (n,)."""
    full = np.zeros(mesh.p.shape[1])
    full[room.free] = y
    return full


def patch(ax, region, color, label):
    (x0_, x1_), (y0_, y1_) = region
    ax.add_patch(plt.Rectangle((x0_, y0_), x1_ - x0_, y1_ - y0_, fill=False, lw=2, ec=color, label=label))


fig, ax = plt.subplots(figsize=(4.5, 4.5))
ax.triplot(mesh.p[0], mesh.p[1], mesh.t.T, lw=0.3, color="0.6")
patch(ax, ACTUATOR, "tab:red", "actuator $\\Omega_c$")
patch(ax, SENSOR, "tab:blue", "sensor $\\Omega_o$")
ax.set_aspect("equal")
ax.legend(loc="upper right", fontsize=8)
ax.set_title("L-shaped room, P1 mesh")
fig.savefig("fem_domain.png", dpi=100)

# %% [markdown]
# ## Riccati basis in the M inner product, reduced HJB, full-order feedback
#
# The generalized Riccati equation $A'PE + E'PA - E'PBR^{-1}B'PE + Q = 0$ with $E = M$ gives
# the basis; `reduction.project` builds the Petrov-Galerkin model with $W'MV = I$.

# %%
rank = 2 if QUICK else 3
basis = reduction.riccati_basis(p, rank)
# basis.W = M W_f maps states to reduced coordinates W'y; basis.W_rhs = W_f tests f
print("W_f' M V = I to", float(np.abs(basis.W_rhs.T @ (p.mass @ basis.V) - np.eye(rank)).max()))
model = reduction.project(p, basis)
uncontrolled = problems.simulate(p, x0, 3.0, method="radau", dt=0.05)
lqr = reduction.LQRResult.from_problem(p)
lqr_run = problems.simulate(p, x0, 3.0, feedback=lambda y: np.clip(-(lqr.K @ y), -5.0, 5.0),
                            method="radau", dt=0.05, hold=0.05)
# the HJB box around W'y of the uncontrolled and LQR runs, with a margin
lo, hi = reduction.box_from_states(basis, np.vstack([uncontrolled.y, lqr_run.y]), coverage=1.0, margin=0.3)
nodes = (15,) * rank if QUICK else (21,) * rank
sol = hjb.solve(model.f, model.g, hjb.Grid.uniform(lo, hi, nodes), np.linspace(-5.0, 5.0, 41)[:, None],
                discount=p.discount, settings=hjb.GridSettings(progress=False))
print(sol.message[:120])
feedback = workbench.HJBFeedback.from_solution(p, basis, sol)
closed = problems.simulate(p, x0, 3.0, feedback=feedback, method="radau", dt=0.05, hold=0.05)
outside = feedback.check_outside(closed.y[:-1], what="the HJB closed loop")
print(f"costs on [0, 3]: HJB feedback {closed.cost:.4f}, clipped LQR {lqr_run.cost:.4f}, "
      f"uncontrolled {uncontrolled.cost:.4f}; {100 * outside:.0f} % of the samples outside the box")

# %% [markdown]
# ## The controlled state
#
# `tripcolor` of the nodal values at three times: the actuator patch pulls the bump down
# before the unstable reaction grows it.

# %%
times = [0.0, 1.0, 3.0]
fig, axes = plt.subplots(1, len(times), figsize=(11, 3.6), constrained_layout=True)
vmax = float(np.abs(closed.y).max())
for ax, t in zip(axes, times):
    k = int(np.argmin(np.abs(closed.t - t)))
    art = ax.tripcolor(mesh.p[0], mesh.p[1], mesh.t.T, nodal(closed.y[k]), shading="gouraud",
                       cmap="RdBu_r", vmin=-vmax, vmax=vmax)
    patch(ax, ACTUATOR, "k", "")
    patch(ax, SENSOR, "k", "")
    ax.set_aspect("equal")
    ax.set_title(f"t = {closed.t[k]:.1f}")
fig.colorbar(art, ax=axes, shrink=0.8, label="w")
fig.savefig("fem_state.png", dpi=100)

fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(9, 3), constrained_layout=True)
for run, label in ((closed, "HJB feedback"), (lqr_run, "clipped LQR"), (uncontrolled, "u = 0")):
    ax1.plot(run.t[: len(run.u)], run.u[:, 0], label=label)
    ax2.plot(run.t, run.z[:, 0], label=label)
ax1.set_xlabel("t")
ax1.set_ylabel("u")
ax2.set_xlabel("t")
ax2.set_ylabel("z (sensor mean)")
ax2.legend(fontsize=8)
fig.savefig("fem_control.png", dpi=100)

# %% [markdown]
# ## A window instead of a heater: Robin walls and boundary control
#
# The same room with heat loss through every wall (Robin, $\partial_n w + \alpha w = 0$,
# $\alpha = 2$) and the control as the heat flux through a window, the left wall $x = -1$
# ($\nu\, \partial_n w = u(t)$ there; its column is $\int_{\rm window} \varphi_i\, ds$). The
# linearization keeps its structure, so the same Riccati basis applies.

# %%
from problems.fem import BoundaryPart  # noqa: E402

window = BoundaryPart("window", ((-1.0, -1.0), (-1.0, 1.0)), condition="robin", alpha=2.0)
walled = FESpace("lshape", 3, boundary="robin", alpha=2.0, parts=(window,))
pw = fem_problem(walled, nu=0.08, reaction=lambda w: w - w**3, control_regions=("window",),
                 output_region=SENSOR, control_bounds=(-5.0, 5.0), discount=0.1, name="lshape_window")
print(f"window length {walled.boundary_measure('window'):.3f}, B sums to "
      f"{walled.boundary_control('window').sum():.3f}; n = {pw.n} (Robin: every node is a state)")
window_basis = reduction.riccati_basis(pw, 2)
print(f"generalized ARE residual {window_basis.info['lqr'].residual:.1e}")
