"""Open-loop optimum: single shooting against Radau collocation, and the n = 10^4 showcase.

Part 1 (both formulations run): the README's 1-D reaction-diffusion problem (n = 20) and the
2-D showcase on a 10 x 10 mesh (n = 100), 100 intervals. Same optimum? Each optimal control
is re-simulated accurately (Radau, rtol 1e-10, 100 output steps per interval) as the oracle
for both objectives; the time ratio is collocation / shooting.

Part 2: ``problems.reaction_diffusion_2d(n=100)`` (n = 10^4 states) from ``'bump'``, T = 5,
100 intervals, shooting. Targets: optimum in at most 5 minutes, peak memory at most 4 GB
(``ru_maxrss`` of this process, which includes everything it did before). Sanity checks:
the optimum must cost less than the uncontrolled run and a proportional output feedback.
The baseline for the time ratio is one uncontrolled simulation with SciPy's BDF and a
sparse Jacobian.

``problems.simulate`` forms dense Jacobians, so at n = 10^4 it is far too slow; until it is
sparse-aware, ``--resimulate standin`` (default) re-simulates with the sparse SciPy BDF
stand-in below (same hold, output grid and segment-wise trapezoidal cost) by substituting
it for ``problems.simulate`` during part 2. ``--resimulate project`` uses the project's.

Run: ``PYTHONPATH=. python benchmarks/bench_openloop.py [--skip-showcase] [--resimulate ...]``
"""

from __future__ import annotations

import argparse
import resource
import sys
import time
from unittest import mock

import casadi as ca
import numpy as np
import scipy.integrate
import scipy.sparse as sp

import problems
from workbench import openloop
from workbench.openloop import open_loop_optimum

TIME_TARGET = 300.0  # seconds
MEMORY_TARGET = 4.0  # GB


def readme_problem(n: int = 20):
    """The README's reaction-diffusion example and its initial state."""
    mesh = problems.Mesh1D.dirichlet(0.0, 1.0, n=n)
    w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    rhs = 0.1 * (mesh.second_derivative() @ w) + 0.5 * w - w**3 + mesh.indicator(0.2, 0.4) * u
    z = mesh.average_weights(0.6, 0.9) @ w
    p = problems.Problem(state=w, control=u, rhs=rhs, cost=10 * z**2 + 0.01 * u**2, output=z,
                         discount=0.5, control_bounds=(-3.0, 3.0), mesh=mesh, name="readme")
    return p, 0.3 * np.sin(np.pi * mesh.x)


def sparse_simulate(problem, x0, T, *, control=None, feedback=None, method="radau", dt=1e-2,
                    hold=None, rtol=1e-8, atol=1e-10):
    """Stand-in for ``problems.simulate(..., hold=hold)``: SciPy BDF with a sparse AD Jacobian,
    restarted on every hold interval, segment-wise trapezoidal cost on the grid ``dt``."""
    start = time.perf_counter()
    n = problem.n
    sparsity = problem.functions.f_y.sparsity_out(0)
    rows, colind = np.array(sparsity.row()), np.array(sparsity.colind())
    f = openloop._Evaluator(ca.Function("f", [problem.state, problem.control], [ca.densify(problem.rhs)]))
    J = openloop._Evaluator(ca.Function("J", [problem.state, problem.control],
                                        [ca.jacobian(problem.rhs, problem.state)]))
    steps = int(round(T / dt))
    per = int(round(hold / dt))
    t = dt * np.arange(steps + 1)
    y = np.empty((steps + 1, n))
    u = np.empty((steps + 1, problem.m))
    y[0] = x0
    nfev = 0
    for k0 in range(0, steps, per):
        k1 = min(k0 + per, steps)
        uk = np.ravel(feedback(y[k0]) if feedback is not None else control(t[k0]))
        u[k0:k1] = uk
        sol = scipy.integrate.solve_ivp(
            lambda s, yy: f(yy, uk)[0], (t[k0], t[k1]), y[k0], method="BDF",
            t_eval=t[k0 : k1 + 1], rtol=rtol, atol=atol,
            jac=lambda s, yy: sp.csc_matrix((J(yy, uk)[0], rows, colind), shape=(n, n)))
        if sol.status != 0:
            raise RuntimeError(f"stand-in BDF failed at t={t[k0]}: {sol.message}")
        nfev += sol.nfev
        y[k0 + 1 : k1 + 1] = sol.y.T[1:]
    u[-1] = u[-2]
    decay = np.exp(-problem.discount * t)
    cost = float(np.sum(0.5 * dt * (problem.g(y[:-1], u[:-1]) * decay[:-1]
                                     + problem.g(y[1:], u[:-1]) * decay[1:])))
    running = problem.g(y, u)
    return problems.Trajectory(
        t=t, y=y, u=u, z=problem.h(y), running_cost=running, cost=cost, piecewise=True,
        discount=problem.discount, method="bdf (sparse stand-in)", dt=dt, status=0,
        message="reached T", nfev=nfev, elapsed=time.perf_counter() - start)


def compare(name, p, x0, T, intervals):
    """Both formulations on one problem; prints one row per formulation and the ratio."""
    hold = T / intervals
    results = {}
    for formulation in ("collocation", "shooting"):
        start = time.perf_counter()
        res = open_loop_optimum(p, x0, T, intervals=intervals, formulation=formulation, dt=hold / 5)
        elapsed = time.perf_counter() - start
        fine = problems.simulate(p, x0, T, control=res.control, method="radau", dt=hold / 100,
                                 hold=hold, rtol=1e-10, atol=1e-12)
        results[formulation] = (res, elapsed, fine.cost)
        print(f"| {name} | {p.n} | {formulation} | {elapsed:.1f} | {res.iterations} | "
              f"{res.evaluations} | {res.substeps} | {res.objective:.10f} | {res.cost:.10f} | "
              f"{fine.cost:.10f} | {abs(res.objective - fine.cost) / fine.cost:.1e} | {res.status[:40]} |",
              flush=True)
    (col, t_col, c_col), (sho, t_sho, c_sho) = results["collocation"], results["shooting"]
    return dict(name=name, n=p.n, ratio=t_col / t_sho, cost_gap=abs(c_col - c_sho) / c_col,
                du=float(np.abs(col.u - sho.u).max()))


def part1() -> None:
    print("\n## Shooting against collocation (100 intervals)\n")
    print("| problem | n | formulation | time s | iterations | evaluations | substeps | "
          "objective | cost (dt = hold/5) | oracle cost | abs(objective - oracle) / oracle | status |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    p1, x1 = readme_problem(20)
    p2 = problems.reaction_diffusion_2d(n=10)
    rows = [compare("README 1-D, T = 2", p1, x1, 2.0, 100),
            compare("reaction_diffusion_2d(n=10), T = 5", p2, p2.initial_states["bump"], 5.0, 100)]
    print("\n| problem | n | time collocation / shooting | oracle costs: relative gap | max abs(u_col - u_sho) |")
    print("|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['name']} | {r['n']} | {r['ratio']:.2f} | {r['cost_gap']:.1e} | {r['du']:.1e} |")


def part2(resimulate: str) -> None:
    print("\n## Showcase: reaction_diffusion_2d(n=100), n = 10^4, T = 5, 100 intervals, shooting\n")
    start = time.perf_counter()
    p = problems.reaction_diffusion_2d(n=100)
    x0 = p.initial_states["bump"]
    T, intervals = 5.0, 100
    hold = T / intervals
    build = time.perf_counter() - start
    sim = sparse_simulate if resimulate == "standin" else problems.simulate
    start = time.perf_counter()
    uncontrolled = sim(p, x0, T, control=lambda t: p.set_point[1], method="radau", dt=hold / 5, hold=hold)
    baseline = time.perf_counter() - start
    k = 5.0
    lo, hi = p.control_bounds
    proportional = sim(p, x0, T, feedback=lambda y: np.clip(-k * p.h(y), lo, hi), method="radau",
                       dt=hold / 5, hold=hold)
    cpu = time.process_time()
    start = time.perf_counter()
    if resimulate == "standin":
        with mock.patch.object(problems, "simulate", sparse_simulate):
            res = open_loop_optimum(p, x0, T, intervals=intervals, formulation="shooting",
                                    dt=hold / 5, progress=True)
    else:
        res = open_loop_optimum(p, x0, T, intervals=intervals, formulation="shooting",
                                dt=hold / 5, progress=True)
    total = time.perf_counter() - start
    cpu = time.process_time() - cpu
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # kB -> GB
    resim = total - res.solve_time
    print("| quantity | value |\n|---|---|")
    rows = [
        ("problem build (CasADi, s)", f"{build:.1f}"),
        ("re-simulation integrator", res.trajectory.method),
        ("baseline: one uncontrolled simulation, SciPy BDF sparse (s)", f"{baseline:.1f}"),
        ("optimizer time, wall (s)", f"{res.solve_time:.1f}"),
        ("open_loop_optimum total incl. re-simulation, wall (s) / CPU (s)", f"{total:.1f} / {cpu:.1f}"),
        ("re-simulation of the optimum (s)", f"{resim:.1f}"),
        ("optimizer time / baseline simulation", f"{res.solve_time / baseline:.2f}"),
        ("status", res.status),
        ("success", str(res.success)),
        ("iterations / gradient evaluations / ROS34PW2 steps per interval",
         f"{res.iterations} / {res.evaluations} / {res.substeps}"),
        ("objective (shooting quadrature)", f"{res.objective:.10f}"),
        ("re-simulated cost (dt = hold/5)", f"{res.cost:.10f}"),
        ("abs(objective - cost) / cost", f"{abs(res.objective - res.cost) / res.cost:.1e}"),
        ("uncontrolled cost", f"{uncontrolled.cost:.10f}"),
        (f"proportional output feedback u = -{k:g} z cost", f"{proportional.cost:.10f}"),
        ("optimum below both", str(res.cost < min(uncontrolled.cost, proportional.cost))),
        ("max abs(u)", f"{np.abs(res.u).max():.4f}"),
        ("peak memory ru_maxrss (GB)", f"{peak:.2f}"),
    ]
    for key, value in rows:
        print(f"| {key} | {value} |")
    print("\n| target | measured | met |\n|---|---|---|")
    print(f"| open-loop optimum <= {TIME_TARGET:.0f} s (wall, incl. re-simulation) | {total:.1f} s | "
          f"{'yes' if total <= TIME_TARGET else 'no'} |")
    print(f"| peak memory <= {MEMORY_TARGET:.0f} GB | {peak:.2f} GB | "
          f"{'yes' if peak <= MEMORY_TARGET else 'no'} |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-showcase", action="store_true", help="part 1 only")
    parser.add_argument("--resimulate", choices=("standin", "project"), default="standin",
                        help="re-simulation at n = 10^4 (see the module docstring)")
    args = parser.parse_args()
    print(f"open-loop benchmark; 'auto' takes shooting above n = {openloop.AUTO_SHOOTING_ABOVE_N}")
    part1()
    if not args.skip_showcase:
        part2(args.resimulate)
    return 0


if __name__ == "__main__":
    sys.exit(main())
