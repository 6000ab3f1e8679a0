"""Open-loop optimum: single shooting against Radau collocation, and the n = 10^4 showcase.

Part 0 (the paper run's open loops): Table 2's Burgers open loop from ``x01`` and ``x02``
(T = 5, 500 intervals, the paper's settings: shooting, L-BFGS-B, the LQR start) with the
step-by-step NumPy shooting (``compiled=False``, the baseline) and the compiled horizon,
first with an empty compiled-code cache (``XDG_CACHE_HOME`` a fresh directory: the C
compilation included), then again with the cache filled. Oracle: each optimal control
re-simulated with Radau at rtol 1e-10 and 100 output steps per interval. Targets: x02 <= 15 s,
x01 <= 8 s, the objective unchanged to its estimated error (1e-6 relative).

Part 1 (both formulations run, 100 intervals): the README's 1-D reaction-diffusion problem
at n = 20 (small) and n = 160 (mid), the paper's Burgers problem at n = 61 (bang-bang
control, the hard case for shooting) and the 2-D showcase on a 6 x 6 mesh. Same optimum?
Each optimal control is re-simulated accurately (Radau, rtol 1e-10, 100 output steps per
interval) as the oracle for both objectives; the time ratio is collocation / shooting (CPU
seconds, less sensitive to other jobs on the machine than wall seconds).

Part 2: ``problems.reaction_diffusion_2d(n=100)`` (n = 10^4 states) from ``'bump'`` and
``'patch'``, T = 3, 60 intervals, shooting. Targets: each optimum (with its re-simulation) in
at most 2 minutes, peak memory at most 4 GB
(``ru_maxrss`` of this process, which includes everything it did before). Oracle of each
objective: its control re-simulated at rtol 1e-10 with a fine, Richardson-extrapolated cost
quadrature (``oracle_cost``). Sanity checks:
the optimum must cost less than the uncontrolled run and a proportional output feedback.
The baseline for the time ratio is one uncontrolled simulation with SciPy's BDF and a
sparse AD Jacobian, restarted on every hold interval (``scipy_simulate`` below); the
re-simulations of the optimum use ``problems.simulate`` (sparse Radau IIA).

Run: ``PYTHONPATH=. python benchmarks/bench_openloop.py [--skip-paper] [--skip-showcase]
[--skip-comparison]``
"""

from __future__ import annotations

import os

# One BLAS thread, as in the tests: on 2 shared cores multithreaded BLAS made the dense
# re-simulation of n = 160 about 40 times slower.
for _var in ("OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS", "OMP_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import resource  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402
import scipy.integrate  # noqa: E402
import scipy.sparse as sp  # noqa: E402

import problems  # noqa: E402
from workbench import openloop  # noqa: E402
from workbench.openloop import OpenLoopSettings, open_loop_optimum  # noqa: E402

TIME_TARGET = 120.0  # seconds, per initial state
PAPER_TARGETS = {"x01": 8.0, "x02": 15.0}  # seconds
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


def oracle_cost(p, x0, T, control, hold, *, first=4000, rest=50):
    """Cost of the held ``control`` by Radau at rtol 1e-10, atol 1e-12: the first hold
    interval on an output grid of ``hold / first`` (a discontinuous state's initial layer
    decays within about 1e-4 time units), the rest on ``hold / rest``; each trapezoidal sum
    Richardson-extrapolated from its grid and the grid of half the spacing (``O(dt^2)``)."""
    def part(x, t0, length, per):
        costs = []
        for k in (per, 2 * per):
            tr = problems.simulate(p, x, length, control=lambda t: control(t0 + t), method="radau",
                                   dt=hold / k, hold=hold, rtol=1e-10, atol=1e-12)
            costs.append(tr.cost)
        return (4 * costs[1] - costs[0]) / 3, tr.y[-1]

    head, x1 = part(x0, 0.0, hold, first)
    tail, _ = part(x1, hold, T - hold, rest)
    return head + np.exp(-p.discount * hold) * tail


def scipy_simulate(problem, x0, T, *, control=None, feedback=None, method="radau", dt=1e-2,
                   hold=None, rtol=1e-8, atol=1e-10):
    """The baseline of ``problems.simulate(..., hold=hold)``: SciPy BDF with a sparse AD
    Jacobian, restarted on every hold interval; returns the segment-wise trapezoidal cost on
    the grid ``dt``."""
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
    for k0 in range(0, steps, per):
        k1 = min(k0 + per, steps)
        uk = np.ravel(feedback(y[k0]) if feedback is not None else control(t[k0]))
        u[k0:k1] = uk
        sol = scipy.integrate.solve_ivp(
            lambda s, yy: f(yy, uk)[0], (t[k0], t[k1]), y[k0], method="BDF",
            t_eval=t[k0 : k1 + 1], rtol=rtol, atol=atol,
            jac=lambda s, yy: sp.csc_matrix((J(yy, uk)[0], rows, colind), shape=(n, n)))
        if sol.status != 0:
            raise RuntimeError(f"SciPy BDF failed at t={t[k0]}: {sol.message}")
        y[k0 + 1 : k1 + 1] = sol.y.T[1:]
    u[-1] = u[-2]
    decay = np.exp(-problem.discount * t)
    cost = float(np.sum(0.5 * dt * (problem.g(y[:-1], u[:-1]) * decay[:-1]
                                     + problem.g(y[1:], u[:-1]) * decay[1:])))
    return cost


def compare(name, p, x0, T, intervals):
    """Both formulations on one problem; prints one row per formulation and the ratio."""
    hold = T / intervals
    results = {}
    for formulation in ("collocation", "shooting"):
        cpu, start = time.process_time(), time.perf_counter()
        res = open_loop_optimum(p, x0, T, intervals=intervals, dt=hold / 5,
                                settings=OpenLoopSettings(formulation=formulation))
        cpu, elapsed = time.process_time() - cpu, time.perf_counter() - start
        fine = problems.simulate(p, x0, T, control=res.control, method="radau", dt=hold / 100,
                                 hold=hold, rtol=1e-10, atol=1e-12)
        results[formulation] = (res, cpu, fine.cost)
        print(f"| {name} | {p.n} | {formulation} | {elapsed:.1f} | {cpu:.1f} | {res.iterations} | "
              f"{res.evaluations} | {res.substeps} | {res.objective:.10f} | {res.cost:.10f} | "
              f"{fine.cost:.10f} | {abs(res.objective - fine.cost) / fine.cost:.1e} | "
              f"{res.success} |", flush=True)
    (col, t_col, c_col), (sho, t_sho, c_sho) = results["collocation"], results["shooting"]
    return dict(name=name, n=p.n, ratio=t_col / t_sho, cost_gap=(c_sho - c_col) / c_col,
                du=float(np.abs(col.u - sho.u).max()), umax=float(np.abs(col.u).max()))


def _cpu_with_children() -> float:
    """CPU seconds of this process and its finished children (the C compiler)."""
    own, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + kids.ru_utime + kids.ru_stime


def part0() -> None:
    import tempfile

    from workbench.paper.settings import table2_problem, table2_settings

    print("\n## The paper's Burgers open loops (T = 5, 500 intervals, Table 2's settings)\n")
    print("| state | shooting | wall s | CPU s (incl. the compiler) | iterations | gradients | substeps | objective | "
          "oracle cost | abs(objective - oracle) / oracle | objective change vs baseline |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    p, settings = table2_problem(), table2_settings().open_loop
    T, intervals = 5.0, 500
    hold = T / intervals
    summary = []
    for state in ("x01", "x02"):
        x0 = p.initial_states[state]
        base = None
        for label, compiled in (("NumPy (baseline)", False), ("compiled, cold cache", True),
                                ("compiled, warm cache", True)):
            if label.endswith("cold cache"):  # an empty cache: compiled again for each state
                os.environ["XDG_CACHE_HOME"] = tempfile.mkdtemp(prefix="bench_openloop_")
            cpu, start = _cpu_with_children(), time.perf_counter()
            res = open_loop_optimum(p, x0, T, intervals=intervals,
                                    settings=settings.replace(compiled=compiled))
            cpu, elapsed = _cpu_with_children() - cpu, time.perf_counter() - start
            fine = problems.simulate(p, x0, T, control=res.control, method="radau",
                                     dt=hold / 100, hold=hold, rtol=1e-10, atol=1e-12)
            base = res.objective if base is None else base
            print(f"| {state} | {label} | {elapsed:.1f} | {cpu:.1f} | {res.iterations} | "
                  f"{res.evaluations} | {res.substeps} | {res.objective:.10f} | {fine.cost:.10f} | "
                  f"{abs(res.objective - fine.cost) / fine.cost:.1e} | "
                  f"{abs(res.objective - base) / base:.1e} |", flush=True)
            summary.append((state, label, elapsed, cpu))
    # the targets are for an idle core: judged on CPU seconds (wall is several times that
    # when other jobs share the cores)
    print("\n| target (CPU s, for an idle core) | measured CPU s (wall s), load average | met |")
    print("|---|---|---|")
    load = os.getloadavg()[0]
    for state, label, elapsed, cpu in summary:
        if label.startswith("compiled"):
            target = PAPER_TARGETS[state]
            print(f"| {state} <= {target:.0f} s ({label}) | {cpu:.1f} ({elapsed:.1f}), {load:.1f} | "
                  f"{'yes' if cpu <= target else 'no'} |")


def part1() -> None:
    print("\n## Shooting against collocation (100 intervals)\n")
    print("| problem | n | formulation | wall s | CPU s | iterations | evaluations | substeps | "
          "objective | cost (dt = hold/5) | oracle cost | abs(objective - oracle) / oracle | success |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    rows = []
    p, x = readme_problem(20)
    rows.append(compare("README 1-D, T = 2", p, x, 2.0, 100))
    p = problems.burgers(n=61)
    rows.append(compare("burgers x02, T = 5", p, p.initial_states["x02"], 5.0, 100))
    p = problems.reaction_diffusion_2d(n=6)
    rows.append(compare("reaction_diffusion_2d(n=6), T = 5", p, p.initial_states["bump"], 5.0, 100))
    p, x = readme_problem(160)
    rows.append(compare("README 1-D, T = 2", p, x, 2.0, 100))
    print("\n| problem | n | CPU collocation / shooting | oracle costs: (shooting - collocation) / collocation | "
          "max abs(u_col - u_sho) | max abs(u) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['name']} | {r['n']} | {r['ratio']:.2f} | {r['cost_gap']:.1e} | {r['du']:.1e} | "
              f"{r['umax']:.2f} |")


def part2(mesh: int = 100, states: tuple = ("bump", "patch")) -> None:
    T, intervals = 3.0, 60
    hold = T / intervals
    print(f"\n## Showcase: reaction_diffusion_2d(n={mesh}), n = {mesh**2}, T = {T:g}, {intervals} "
          f"intervals, shooting\n")
    start = time.perf_counter()
    p = problems.reaction_diffusion_2d(n=mesh)
    build = time.perf_counter() - start
    sim = problems.simulate
    x0 = p.initial_states[states[0]]
    cpu, start = time.process_time(), time.perf_counter()
    baseline_cost = scipy_simulate(p, x0, T, control=lambda t: p.set_point[1], dt=hold / 5, hold=hold)
    baseline, baseline_cpu = time.perf_counter() - start, time.process_time() - cpu
    print(f"problem build (CasADi) {build:.1f} s; baseline: one uncontrolled simulation from "
          f"{states[0]!r}, SciPy BDF sparse: {baseline:.1f} s wall, {baseline_cpu:.1f} s CPU\n")
    rows, met = [], []
    for state in states:
        x0 = p.initial_states[state]
        uncontrolled = sim(p, x0, T, control=lambda t: p.set_point[1], method="radau", dt=hold / 5,
                           hold=hold)
        k = 5.0
        lo, hi = p.control_bounds
        proportional = sim(p, x0, T, feedback=lambda y: np.clip(-k * p.h(y), lo, hi), method="radau",
                           dt=hold / 5, hold=hold)
        cpu = time.process_time()
        start = time.perf_counter()
        res = open_loop_optimum(p, x0, T, intervals=intervals, dt=hold / 5,
                                settings=OpenLoopSettings(formulation="shooting"))
        total = time.perf_counter() - start
        cpu = time.process_time() - cpu
        peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6  # kB -> GB
        # oracle for the objective: the same control re-simulated at rtol 1e-10 (see oracle_cost)
        fine_cost = oracle_cost(p, x0, T, res.control, hold)
        if state == states[0]:
            rows.append(("uncontrolled cost: problems.simulate vs SciPy BDF, relative difference",
                         f"{abs(uncontrolled.cost - baseline_cost) / baseline_cost:.1e}"))
        rows += [
            (f"{state}: open_loop_optimum incl. re-simulation, wall (s) / CPU (s) / CPU "
             "/ baseline CPU", f"{total:.1f} / {cpu:.1f} / {cpu / baseline_cpu:.2f}"),
            (f"{state}: optimizer wall (s), re-simulation wall (s)",
             f"{res.solve_time:.1f}, {total - res.solve_time:.1f}"),
            (f"{state}: status", res.status),
            (f"{state}: iterations / gradients / ROS34PW2 steps per interval",
             f"{res.iterations} / {res.evaluations} / {res.substeps}"),
            (f"{state}: objective; oracle (oracle_cost); abs(objective - oracle) / oracle",
             f"{res.objective:.10f}; {fine_cost:.10f}; {abs(res.objective - fine_cost) / fine_cost:.1e}"),
            (f"{state}: steps per interval (first 8, of {intervals}) and in all",
             f"{res.substep_counts[:8]}, {sum(res.substep_counts)}"),
            (f"{state}: uncontrolled; proportional u = -{k:g} z; optimum below both",
             f"{uncontrolled.cost:.10f}; {proportional.cost:.10f}; "
             f"{res.cost < min(uncontrolled.cost, proportional.cost)}"),
            (f"{state}: max abs(u)", f"{np.abs(res.u).max():.4f}"),
        ]
        met.append((state, total, cpu, peak))
    print("| quantity | value |\n|---|---|")
    for key, value in rows:
        print(f"| {key} | {value} |")
    print("\n| target | measured | met |\n|---|---|---|")
    for state, total, cpu, peak in met:
        print(f"| open-loop optimum from {state!r} <= {TIME_TARGET:.0f} s (CPU, incl. re-simulation) | "
              f"{cpu:.1f} s CPU ({total:.1f} s wall, load {os.getloadavg()[0]:.1f}) | "
              f"{'yes' if cpu <= TIME_TARGET else 'no'} |")
    peak = max(m[3] for m in met)
    print(f"| peak memory <= {MEMORY_TARGET:.0f} GB | {peak:.2f} GB | "
          f"{'yes' if peak <= MEMORY_TARGET else 'no'} |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--skip-paper", action="store_true", help="without part 0")
    parser.add_argument("--skip-showcase", action="store_true", help="without part 2")
    parser.add_argument("--skip-comparison", action="store_true", help="without part 1")
    parser.add_argument("--showcase-mesh", type=int, default=100,
                        help="mesh of part 2 (n = mesh^2; the target is for 100)")
    args = parser.parse_args()
    print(f"open-loop benchmark; 'auto' takes shooting above n = {openloop.AUTO_SHOOTING_ABOVE_N}; "
          f"load average at start {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    if not args.skip_paper:
        part0()
    if not args.skip_comparison:
        part1()
    if not args.skip_showcase:
        part2(args.showcase_mesh)
    print(f"\nload average at the end {os.getloadavg()[0]:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
