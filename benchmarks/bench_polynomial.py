"""Accuracy and speed of ``hjb.solve_polynomial`` beyond the grid (d = 4 to 10), beside the grid
solver at l = 4, against exact answers and the open-loop optimum.

Case families (each in its own subprocess; the numba kernels are warmed up first):

1. ``manufactured-d``: :func:`hjb.manufactured.smooth_manufactured` (non-polynomial
   ``V = z'Pz + log(1 + (4/d)|z|^2)``, cubic damping, 2 inputs), mean relative error of V at
   200 seeded points in the inner half of ``[-1, 1]^d``; exact minimizer.
2. ``lq-10``: ``f = Ax + Bu``, ``g = x'x + u'Ru`` in d = 10 (A seeded, unstable modes), exact
   value ``x'Px`` from the ARE shifted by half the discount (0.5); control bounds that never
   bind; exact minimizer, started from the LQR law of a 10x larger state cost.
3. ``paper-l``: the paper's linear advection-diffusion example (n = 61), Riccati basis of rank
   l, the paper's box ``[-0.2 |w_i|_1, 0.2 |w_i|_1]`` and 301 controls on [-2, 2] (the bound
   binds on about 14 % of the box), discount 0; the Table 1 number (mean relative error of
   ``v_l(W'x)`` against ``x'Px`` at 50 seeded x in ``|x|_inf <= 0.2``) minus the
   projection-only number (reduced ARE ``(W'x)' P_l (W'x)``).
4. ``burgers-l``: the paper's Burgers example (n = 61), Riccati basis, Table 2's box (around
   the uncontrolled and LQR trajectories, margin 0.2), 41 controls on [-5, 5], discount 1;
   closed-loop cost of the full-order feedback ``workbench.HJBFeedback`` (Radau, hold 0.01,
   T = 5) from x01 and x02 against the bounded open-loop optimum (Ipopt, 500 intervals),
   computed in the same run.
5. ``hard-d``: the same manufactured family with the nonlinearity FIXED (``a = 1``, ``b = 1``,
   the d = 4 strength, for every d), one input, 21 controls; ``-set``: the control-set
   minimizer; ``-sat``: a control bound at 0.3 max|u*| (binds on 46 % of the box, 21 % of the
   inner half; ``q`` from the saturated minimum); ``-m2``: two inputs. Beside the solver's
   error the best weighted least-squares fit of the true V in the same space (same points,
   relative weights ``1 / (V + RELATIVE_FLOOR max V)``) and the ratio. ``--refine none``
   runs them with the plain policy iteration (default: ``refine="rollout"``), ``--refine
   gradient`` with the gradient-augmented regression; ``--compare`` runs hard-4, 6 and 8 with
   both minimizers under every refine and prints them side by side (error, its ratio to the
   best fit, the mean relative error of grad V, wall, status). ``hard-12``:
   the hyperbolic cross of degree 11 (1804 functions; its best fit 2.8 %, that of total
   degree 4 with 1819 functions 8.1 %).
6. ``*-grid``: ``hjb.solve`` at l = 4 on the same problem in the same run (13^4 nodes; the
   paper case 9^4 as in ``bench_hjb.py``).

Baselines in the same run: the grid solver at l = 4 (time and accuracy side by side); for
every polynomial solve, SciPy's ``lstsq`` (``gelsy``) on its last least-squares problem
against ours (normal equations / QR), time ratio and coefficient agreement; for d > 4 the
grid's memory at 13^d nodes (``hjb.memory_estimate``), which rules it out.

After the table, the honest-status line: how many polynomial solves converged, how many of
those have an indicator over 10x their ``indicator_tol`` or no ``indicator_tol`` at all, how
many did not converge without a ``ConvergenceWarning``, and every indicator.

Run: ``python benchmarks/bench_polynomial.py [--quick] [--cases manufactured-4,lq-10]``
(from the repository root; ``--quick`` skips the d = 8 case and everything Burgers).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
import warnings
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402
import scipy.linalg as sla  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import hjb  # noqa: E402
from hjb.manufactured import smooth_manufactured  # noqa: E402
from hjb.polynomial import RELATIVE_FLOOR, ConditioningWarning, _least_squares  # noqa: E402
from hjb.testing import linear_quadratic  # noqa: E402

# name: settings and targets (error, seconds); "grid" = nodes per axis of hjb.solve.
CASES = {
    "manufactured-4": dict(kind="manufactured", d=4, degree=10, target=(0.01, 30.0)),
    "manufactured-4-set": dict(kind="manufactured", d=4, degree=10, minimizer="set",
                               target=(None, None)),
    "manufactured-4-grid": dict(kind="manufactured", d=4, grid=13, target=(None, None)),
    "manufactured-6": dict(kind="manufactured", d=6, degree=8, target=(0.02, 120.0)),
    "manufactured-8": dict(kind="manufactured", d=8, degree=6, target=(0.05, 600.0)),
    "hard-3": dict(kind="hard", d=3, degree=8, target=(None, None)),
    "hard-3-set": dict(kind="hard", d=3, degree=8, minimizer="set", target=(None, None)),
    "hard-4": dict(kind="hard", d=4, degree=8, target=(None, None)),
    "hard-4-set": dict(kind="hard", d=4, degree=8, minimizer="set", target=(None, None)),
    "hard-4-sat": dict(kind="hard", d=4, degree=8, saturation=0.3, target=(None, None)),
    "hard-4-sat-set": dict(kind="hard", d=4, degree=8, saturation=0.3, minimizer="set",
                           target=(None, None)),
    "hard-4-m2": dict(kind="hard", d=4, degree=8, m=2, target=(None, None)),
    "hard-6": dict(kind="hard", d=6, degree=6, target=(0.02, 150.0)),
    "hard-6-set": dict(kind="hard", d=6, degree=6, minimizer="set", target=(0.02, 150.0)),
    "hard-8": dict(kind="hard", d=8, degree=6, target=(0.05, 600.0)),
    "hard-8-set": dict(kind="hard", d=8, degree=6, minimizer="set", target=(0.05, 600.0)),
    "hard-12": dict(kind="hard", d=12, degree=11, index_set="hyperbolic", target=(0.05, 900.0)),
    "lq-10": dict(kind="lq", d=10, degree=2, target=(0.005, 120.0)),
    "lq-10-deg4": dict(kind="lq", d=10, degree=4, target=(0.005, 120.0)),
    "lq-16": dict(kind="lq", d=16, degree=2, target=(0.005, 300.0)),
    "paper-4": dict(kind="paper", l=4, degree=6, target=(None, None)),
    "paper-4-grid": dict(kind="paper", l=4, grid=9, target=(None, None)),
    "paper-6": dict(kind="paper", l=6, degree=8, target=(0.005, None)),
    "paper-8": dict(kind="paper", l=8, degree=24, index_set="hyperbolic", target=(0.005, None)),
    "burgers-4": dict(kind="burgers", l=4, degree=4, target=(None, None)),
    "burgers-4-grid": dict(kind="burgers", l=4, grid=13, target=(0.005, None)),
    "burgers-6": dict(kind="burgers", l=6, degree=6, target=(0.005, None)),
    "burgers-8": dict(kind="burgers", l=8, degree=4, target=(0.005, None)),
    "burgers-8-deg6": dict(kind="burgers", l=8, degree=6, target=(0.005, None)),
}
HARD = [c for c in CASES if c.startswith("hard-")]
# --compare: the refinements side by side on these cases (one process per case and refine).
COMPARE = ["hard-4", "hard-4-set", "hard-6", "hard-6-set", "hard-8", "hard-8-set"]
QUICK = ["manufactured-4", "manufactured-4-grid", "manufactured-6", "lq-10", "lq-10-deg4", "paper-4",
         "paper-4-grid", "paper-6", "paper-8"]


# ----- problems ------------------------------------------------------------------------------
def lq_problem(d: int):
    rng = np.random.default_rng(0)
    A = 0.3 * rng.standard_normal((d, d)) - 0.2 * np.eye(d)
    B = rng.standard_normal((d, 2))
    R = np.diag([1.0, 0.5])
    lq = linear_quadratic(A, B, np.eye(d), R, discount=0.5)
    corners = np.array(np.meshgrid(*[[-1.0, 1.0]] * d, indexing="ij")).reshape(d, -1).T
    c = 1.5 * np.abs(lq.optimal_control(corners)).max(axis=0)
    return lq, np.array([-c, c]), float(np.max(np.linalg.eigvals(A).real))


def paper_case(l: int):
    import problems
    import reduction

    p = problems.advection_diffusion()
    basis = reduction.riccati_basis(p, l)
    model = reduction.project(p, basis)
    lo, hi = reduction.reduced_box(basis, 0.2)
    lin = p.linearize()
    full = reduction.lqr(lin.A, lin.B, lin.Q, lin.R, S=lin.S, discount=lin.discount)
    X = reduction.cube_samples(p.n, 0.2, 50, seed=0)
    pe = reduction.projection_errors(p, basis, X, full=full)
    return model, lo, hi, basis.reduce(X), pe


def burgers_case(l: int):
    """Table 2's Ricc case of rank l (HJB grid 13^l, box around the reference runs from x01, x02
    and the figure's state): the study case, its reduced model, box and control set."""
    import dataclasses

    from workbench.paper.settings import table2_problem, table2_settings
    from workbench.pipeline import control_set, hjb_box, reduce_case
    from workbench.problemspec import ProblemSpec

    from workbench.settings import hjb_table

    s = table2_settings()
    s = dataclasses.replace(s, reduction=dataclasses.replace(
        s.reduction, methods=("Ricc",), ranks=(l,), hjb=hjb_table((l,), grid=((l, 13),))),
        figure_cases=())
    [case] = s.cases(ProblemSpec.from_problem(table2_problem()))
    red = reduce_case(case.reduction)
    lo, hi = hjb_box(case.reduction, red.basis, states=case.box_states, T=case.T)
    return case, red, lo, hi, control_set(case.reduction)


# ----- baselines -----------------------------------------------------------------------------
def lstsq_baseline(sol) -> dict:
    """Our least squares against SciPy's lstsq (gelsy) on the last policy evaluation."""
    X, U = sol.points, sol.policy
    F, G = np.asarray(sol.f(X, U), float), np.asarray(sol.g(X, U), float)
    A = sol.space.transport(X, F, sol.discount)
    if sol.weighting == "relative":
        w = 1.0 / (np.abs(G) + RELATIVE_FLOOR * np.abs(G).max())
        A *= w[:, None]
        G = G * w
    t = time.perf_counter()
    c_ours, _, _ = _least_squares(A.copy(), G, sol.regularization, sol.space)
    ours = time.perf_counter() - t
    t = time.perf_counter()
    c_ref = sla.lstsq(A, G, lapack_driver="gelsy", check_finite=False)[0]
    ref = time.perf_counter() - t
    return dict(ours=ours, scipy=ref,
                difference=float(np.abs(c_ours - c_ref).max() / np.abs(c_ref).max()))


def best_fit(sol, value, Z) -> float:
    """Mean relative error at Z of the best weighted least-squares fit of the true V in the
    solution's space, at its points, with relative weights ``1 / (V + RELATIVE_FLOOR max V)``."""
    X = sol.points
    V = value(X)
    w = 1.0 / (np.abs(V) + RELATIVE_FLOOR * np.abs(V).max())
    c, _, _ = _least_squares(sol.space.basis_values(X) * w[:, None], V * w, 0.0, sol.space)
    return float(np.mean(np.abs(sol.space.evaluate(c, Z) - value(Z)) / value(Z)))


def closed_loop(case, red, gradient, minimizers) -> dict:
    import problems
    from workbench.feedback import HJBFeedback
    from workbench.pipeline import control_set

    p = red.problem
    out = {}
    for mz in minimizers:
        fb = HJBFeedback(problem=p, W=red.basis.W, gradient=gradient, controls=control_set(case.reduction),
                         minimizer=mz)
        for s in ("x01", "x02"):
            tr = problems.simulate(p, p.initial_states[s], case.T, feedback=fb,
                                   method=case.integrator, dt=case.dt, hold=case.hold)
            out[f"{mz}-{s}"] = tr.cost if tr.success else float("nan")
    return out


def open_loop() -> dict:
    from workbench.cases import run_baseline
    from workbench.paper.settings import table2_problem, table2_settings
    from workbench.problemspec import ProblemSpec

    out = {}
    for b in table2_settings().baseline_cases(ProblemSpec.from_problem(table2_problem())):
        if b.baseline in ("open_loop", "LQR_snapped") and b.initial_state in ("x01", "x02"):
            t = time.perf_counter()
            numbers, _ = run_baseline(b)
            out[f"{b.baseline}-{b.initial_state}"] = dict(
                cost=numbers["cost"], seconds=time.perf_counter() - t,
                status=numbers.get("status", ""))
    return out


# ----- one case (in a subprocess) --------------------------------------------------------------
def warm_up() -> float:
    t = time.perf_counter()
    p = smooth_manufactured(2)
    hjb.solve_polynomial(p.f, p.g, (p.lo, p.hi), p.controls(3), discount=p.discount,
                         settings=hjb.PolynomialSettings(degree=3, minimizer="exact", progress=False))
    hjb.solve_polynomial(p.f, p.g, (p.lo, p.hi), p.controls(3), discount=p.discount,
                         settings=hjb.PolynomialSettings(degree=3, progress=False))
    hjb.solve(p.f, p.g, hjb.Grid.uniform(p.lo, p.hi, [9, 9]), p.controls(3), discount=p.discount,
              settings=hjb.GridSettings(progress=False))
    return time.perf_counter() - t


def _solve(spec, f, g, lo, hi, controls, discount, R, **extra):
    """hjb.solve (``grid`` in spec) or hjb.solve_polynomial; returns (solution, seconds)."""
    t = time.perf_counter()
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", hjb.ConvergenceWarning)
        if "grid" in spec:
            sol = hjb.solve(f, g, hjb.Grid.uniform(lo, hi, [spec["grid"]] * len(lo)), controls,
                            discount=discount, settings=hjb.GridSettings(progress=False))
        else:
            minimizer = spec.get("minimizer", "exact")
            sol = hjb.solve_polynomial(f, g, (lo, hi), controls, discount=discount,
                                       settings=hjb.PolynomialSettings(
                                           degree=spec["degree"],
                                           index_set=spec.get("index_set", "total"),
                                           minimizer=minimizer, progress=False, **extra))
    wall = time.perf_counter() - t
    for w in caught:  # shown as before; the rows record whether a solve warned
        warnings.showwarning(w.message, w.category, w.filename, w.lineno)
    _WARNED[id(sol)] = [str(w.message) for w in caught
                        if issubclass(w.category, (hjb.ConvergenceWarning, ConditioningWarning))]
    return sol, wall


_WARNED: dict[int, list[str]] = {}


def run_case(name: str, refine: str | None = None) -> dict:
    import resource

    if name == "open-loop":
        t = time.perf_counter()
        return dict(case=name, open_loop=open_loop(), wall=time.perf_counter() - t)
    warmup = warm_up()
    spec = CASES[name]
    kind = spec["kind"]
    row = dict(case=name, kind=kind, solver="grid" if "grid" in spec else "polynomial",
               target=spec["target"], warmup=warmup)
    if kind == "hard":
        p = smooth_manufactured(spec["d"], m=spec.get("m", 1), a=1.0, b=1.0,
                                saturation=spec.get("saturation"))
        how = refine or spec.get("refine", "rollout")
        sol, wall = _solve(spec, p.f, p.g, p.lo, p.hi, p.controls(21), p.discount, p.R, refine=how,
                           rollout_controls="box" if spec.get("minimizer") == "set" else "set")
        Z = p.test_points(200)
        rel = np.abs(sol.value(Z) - p.value(Z)) / p.value(Z)
        from hjb.polynomial import rollout_start_count

        G = p.gradient(Z)
        row.update(d=spec["d"], error=float(rel.mean()), error_max=float(rel.max()),
                   best=best_fit(sol, p.value, Z), refine=how, metric="mean rel. error of V",
                   rollout_seconds=sol.rollout_seconds,
                   gradient_error=float(np.mean(np.linalg.norm(sol.gradient(Z) - G, axis=1)
                                                / np.linalg.norm(G, axis=1))),
                   rollout_starts=0 if how == "none" else rollout_start_count(
                       sol.points.shape[0], sol.size, sol.space.ndim, sol.settings))
        if sol.collocation_coefficients is not None:  # the policy iteration alone, same run
            v0 = sol.space.evaluate(sol.collocation_coefficients, Z)
            row["collocation_error"] = float(np.mean(np.abs(v0 - p.value(Z)) / p.value(Z)))
        controls = p.controls(21)
    elif kind == "manufactured":
        p = smooth_manufactured(spec["d"])
        sol, wall = _solve(spec, p.f, p.g, p.lo, p.hi, p.controls(21), p.discount, p.R)
        Z = p.test_points(200)
        rel = np.abs(sol.value(Z) - p.value(Z)) / p.value(Z)
        row.update(d=spec["d"], error=float(rel.mean()), error_max=float(rel.max()),
                   metric="mean rel. error of V")
        if "grid" not in spec:
            row["best"] = best_fit(sol, p.value, Z)
            quad, _ = _solve(dict(degree=2), p.f, p.g, p.lo, p.hi, p.controls(21), p.discount, p.R)
            row["quadratic_error"] = float(np.mean(np.abs(quad.value(Z) - p.value(Z)) / p.value(Z)))
        controls = p.controls(21)
    elif kind == "lq":
        lq, controls, growth = lq_problem(spec["d"])
        d = spec["d"]
        t = time.perf_counter()
        lq_again = linear_quadratic(lq.A, lq.B, lq.Q, lq.R, discount=lq.discount)
        row["are_seconds"] = time.perf_counter() - t
        # Start from a stabilizing but suboptimal law (the LQR gain for 10x the state cost), so
        # that policy iteration has to work (from the problem's own LQR policy it is done in one).
        K0 = np.linalg.solve(lq.R, lq.B.T @ linear_quadratic(lq.A, lq.B, 10 * lq.Q, lq.R,
                                                             discount=lq.discount).P)
        sol, wall = _solve(spec, lq.f, lq.g, -np.ones(d), np.ones(d), controls, lq.discount, lq.R,
                           initial_policy=lambda X: -X @ K0.T)
        Z = 0.5 * np.random.default_rng(0).uniform(-1, 1, (200, d))
        rel = np.abs(sol.value(Z) - lq_again.value(Z)) / lq_again.value(Z)
        row.update(d=d, error=float(rel.mean()), error_max=float(rel.max()), open_loop_growth=growth,
                   metric="mean rel. error of V")
    elif kind == "paper":
        model, lo, hi, Z, pe = paper_case(spec["l"])
        controls = np.linspace(-2, 2, 301)[:, None]
        sol, wall = _solve(spec, model.f, model.g, lo, hi, controls, 0.0, model.control_cost)
        v = sol.value(Z)
        table1 = float(np.mean(np.abs(v - pe.full) / pe.full))
        row.update(d=spec["l"], table1=table1, projection=pe.mean, error=abs(table1 - pe.mean),
                   metric="|Table 1 - projection only|")
    else:  # burgers
        case, red, lo, hi, controls = burgers_case(spec["l"])
        m = red.model
        sol, wall = _solve(spec, m.f, m.g, lo, hi, controls, red.problem.discount, m.control_cost)
        t = time.perf_counter()
        mins = ("set", "exact") if "grid" in spec else ("exact",)
        row["costs"] = closed_loop(case, red, sol.gradient, mins)
        row.update(d=spec["l"], simulation_seconds=time.perf_counter() - t,
                   metric="closed loop vs open-loop optimum")
    row.update(wall=wall, converged=bool(sol.converged), iterations=int(sol.iterations),
               message=sol.message, rss_mb=resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
               timings=dict(steps=sol.timings.steps, improve=sol.timings.improve,
                            evaluate=sol.timings.evaluate))
    if "grid" in spec:
        row.update(size=int(sol.grid.size), points=None, condition=None)
    else:
        row.update(size=int(sol.size), points=int(sol.points.shape[0]),
                   condition=float(sol.condition), degree=sol.degree, index_set=sol.index_set,
                   equation_residual=sol.equation_residual, lstsq=lstsq_baseline(sol),
                   status=sol.status, indicator=sol.indicator,
                   indicator_tol=sol.settings.indicator_tol, tol=sol.tol,
                   warnings=_WARNED.get(id(sol), []))
        if row["d"] > 4:
            grid = hjb.Grid.uniform(-np.ones(row["d"]), np.ones(row["d"]), [13] * row["d"])
            row["grid_gb"] = hjb.memory_estimate(grid, len(controls), controls.shape[1]) / 1e9
    return row


# ----- the table -------------------------------------------------------------------------------
def _ok(row, opt) -> tuple[str, str]:
    err_t, time_t = row["target"]
    if row["kind"] == "hard":
        value = (f"{100 * row['error']:.3f}% best {100 * row['best']:.3f}% "
                 f"x{row['error'] / row['best']:.2f}")
        ok = row["converged"] and row["error"] <= 2 * row["best"] and (
            err_t is None or (row["error"] <= err_t and row["wall"] <= time_t))
        return value, "yes" if ok else "NO"
    if row["kind"] == "burgers":
        gaps = {s: row["costs"][f"exact-{s}"] / opt[f"open_loop-{s}"]["cost"] - 1 for s in ("x01", "x02")}
        row["gaps"] = gaps
        value = f"x01 {100 * gaps['x01']:+.3f}%, x02 {100 * gaps['x02']:+.3f}%"
        if err_t is None:
            return value, "-"
        return value, "yes" if max(abs(g) for g in gaps.values()) <= err_t and row["converged"] else "NO"
    if row["kind"] == "manufactured" and "best" in row:
        row_best = f" best {100 * row['best']:.3f}%"
    else:
        row_best = ""
    value = (f"{100 * row['error']:.3f}%{row_best}" if row["kind"] in ("manufactured", "lq")
             else f"{row['error']:.4f}")
    if err_t is None:
        return value, "-"
    ok = row["error"] <= err_t and row["converged"] and (time_t is None or row["wall"] <= time_t)
    return value, "yes" if ok else "NO"


def print_table(rows: list[dict], opt: dict | None) -> None:
    head = (f"{'case':<20}{'solver':<22}{'K/nodes':>8}{'M':>7}{'it':>4}{'wall s':>8}{'cond':>9}"
            f"  {'accuracy':<28}{'target':<18}{'ok':>4}  baseline")
    print(head)
    print("-" * (len(head) + 30))
    for r in rows:
        if r["case"] == "open-loop":
            continue
        value, ok = _ok(r, opt)
        err_t, time_t = r["target"]
        target = "-" if err_t is None else (
            (f"<={err_t:g}" if r["kind"] == "paper" else f"<={100 * err_t:g}%")
            + (f" <={time_t:g}s" if time_t else ""))
        if r["kind"] == "hard":
            target = "<=2x best" + ("" if err_t is None else f", {target}")
        if r["solver"] == "grid":
            solver = f"grid {CASES[r['case']]['grid']}^{r['d']}"
            base = ""
        else:
            spec = CASES[r["case"]]
            solver = (f"{r['index_set'][:5]} deg {r['degree']} {spec.get('minimizer', 'exact')}"
                      + (f" {r['refine'][:4]}" if "refine" in r else ""))
            b = r["lstsq"]
            base = (f"lstsq {b['scipy']:.2f}s / ours {b['ours']:.2f}s = "
                    f"{b['scipy'] / max(b['ours'], 1e-9):.1f}x (diff {b['difference']:.0e})")
            if "grid_gb" in r:
                base += f"; grid 13^{r['d']}: {r['grid_gb']:.0f} GB"
        cond = f"{r['condition']:.1e}" if r["condition"] is not None else "-"
        M = str(r["points"]) if r["points"] is not None else "-"
        print(f"{r['case']:<20}{solver:<22}{r['size']:>8}{M:>7}{r['iterations']:>4}"
              f"{r['wall']:>8.1f}{cond:>9}  {value:<28}{target:<18}{ok:>4}  {base}")
    print("\nl = 4, grid beside polynomial (same run): ")
    by_name = {r["case"]: r for r in rows}
    for name, r in by_name.items():
        grid = by_name.get(f"{name}-grid")
        if grid is None or r["solver"] != "polynomial":
            continue
        acc = (lambda x: _ok(x, opt)[0])
        print(f"  {name}: grid {grid['wall']:.1f} s ({acc(grid)}), polynomial {r['wall']:.1f} s "
              f"({acc(r)}): {grid['wall'] / max(r['wall'], 1e-9):.0f}x faster")
    poly = [r for r in rows if r.get("solver") == "polynomial"]
    if poly:
        conv = [r for r in poly if r["converged"]]
        loose = [r["case"] for r in conv if r["indicator_tol"] is not None
                 and r["indicator"] > 10 * r["indicator_tol"]]
        unchecked = [r["case"] for r in conv if r["indicator_tol"] is None]
        silent = [r["case"] for r in poly if not r["converged"] and not r["warnings"]]
        print(f"\nhonest status: {len(conv)} of {len(poly)} polynomial solves converged; "
              f"converged with indicator > 10 x indicator_tol: {len(loose)} {loose}; converged "
              f"without indicator_tol: {len(unchecked)}; not converged without a warning: "
              f"{len(silent)} {silent}")
        print("  indicators: " + ", ".join(f"{r['case']} {r['indicator']:.1e} ({r['status']})"
                                           for r in poly))
    print()
    for r in rows:
        if r["case"] == "open-loop":
            for k, v in r["open_loop"].items():
                print(f"  {k}: cost {v['cost']:.6f} ({v['seconds']:.0f} s) {v['status']}")
            continue
        extra = ""
        if r["kind"] == "manufactured" and "quadratic_error" in r:
            extra = (f"max rel. error {100 * r['error_max']:.2f}%, degree-2 error "
                     f"{100 * r['quadratic_error']:.1f}% (V is not polynomial); ")
        if r["kind"] == "hard":
            extra = (f"max rel. error {100 * r['error_max']:.2f}%, grad V error "
                     f"{100 * r['gradient_error']:.2f}%, status {r['status']}, "
                     f"indicator {r['indicator']:.2e}, {r['rollout_starts']} rollout starts; ")
            if "collocation_error" in r:
                extra += (f"policy iteration alone {100 * r['collocation_error']:.3f}% "
                          f"(x{r['collocation_error'] / r['best']:.2f} best) in "
                          f"{r['wall'] - r['rollout_seconds']:.1f} s, rollout refit "
                          f"{r['rollout_seconds']:.1f} s; ")
        if r["kind"] == "lq":
            extra = (f"max rel. error {r['error_max']:.1e}, ARE {r['are_seconds']:.3f} s, "
                     f"max Re eig(A) {r['open_loop_growth']:.2f}; ")
        if r["kind"] == "paper":
            extra = f"Table 1 {r['table1']:.4f}, projection only {r['projection']:.4f}; "
        if r["kind"] == "burgers":
            extra = ("costs " + ", ".join(f"{k} {v:.6f}" for k, v in r["costs"].items())
                     + f" (simulations {r['simulation_seconds']:.0f} s); ")
        t = r["timings"]
        print(f"  {r['case']}: {extra}steps {t['steps']:.2f} s, improve {t['improve']:.2f} s, "
              f"evaluate {t['evaluate']:.2f} s, peak RSS {r['rss_mb']:.0f} MB; {r['message']}")


def print_compare(rows: list[dict]) -> None:
    """The refinements side by side: error (x best fit), wall, status per case."""
    refines = list(dict.fromkeys(r["refine"] for r in rows))
    head = f"{'case':<12}{'best fit':>9}" + "".join(f"  {rf + ': error (x best) grad err wall status':<50}"
                                                  for rf in refines)
    print(head)
    print("-" * len(head))
    for case in dict.fromkeys(r["case"] for r in rows):
        by = {r["refine"]: r for r in rows if r["case"] == case}
        best = next(iter(by.values()))["best"]
        cells = []
        for rf in refines:
            r = by.get(rf)
            cells.append("-" if r is None else
                         f"{100 * r['error']:.3f}% (x{r['error'] / r['best']:.2f}) "
                         f"{100 * r['gradient_error']:.2f}% {r['wall']:.1f}s {r['status']}")
        print(f"{case:<12}{100 * best:>8.3f}%" + "".join(f"  {c:<50}" for c in cells))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip d = 8 and the Burgers cases")
    parser.add_argument("--cases", help="comma-separated case names, e.g. manufactured-4,lq-10")
    parser.add_argument("--hard", action="store_true", help="only the hard-* cases")
    parser.add_argument("--json", help="also write the rows to this JSON file")
    parser.add_argument("--refine", choices=hjb.polynomial.REFINEMENTS,
                        help="refine= of the hard-* cases (default: rollout)")
    parser.add_argument("--compare", action="store_true",
                        help="hard-4/6/8 (both minimizers) with every refine, side by side")
    parser.add_argument("--one", help=argparse.SUPPRESS)  # internal: run one case, print JSON
    args = parser.parse_args()
    if args.one:
        print(json.dumps(run_case(args.one, args.refine)))
        return
    if args.compare:
        names = args.cases.split(",") if args.cases else COMPARE
        rows = []
        for name in names:
            for rf in hjb.polynomial.REFINEMENTS:
                out = subprocess.run([sys.executable, __file__, "--one", name, "--refine", rf],
                                     capture_output=True, text=True)
                if out.returncode != 0:
                    print(out.stderr, file=sys.stderr)
                    raise SystemExit(f"case {name} --refine {rf} failed")
                rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
                print(f"  done {name} {rf}: {rows[-1]['wall']:.1f} s", file=sys.stderr, flush=True)
                if args.json:
                    Path(args.json).write_text(json.dumps(rows, indent=1))
        print_compare(rows)
        return
    names = args.cases.split(",") if args.cases else (
        HARD if args.hard else QUICK if args.quick else list(CASES))
    unknown = [c for c in names if c not in CASES]
    if unknown:
        parser.error(f"unknown cases {unknown}; choose from {list(CASES)}")
    if any(CASES[c]["kind"] == "burgers" for c in names):
        names = ["open-loop"] + names
    rows = []
    for name in names:
        cmd = [sys.executable, __file__, "--one", name] + (
            ["--refine", args.refine] if args.refine else [])
        out = subprocess.run(cmd, capture_output=True, text=True)
        if out.returncode != 0:
            print(out.stderr, file=sys.stderr)
            raise SystemExit(f"case {name} failed")
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(f"  done {name}: {rows[-1]['wall']:.1f} s", file=sys.stderr, flush=True)
    opt = next((r["open_loop"] for r in rows if r["case"] == "open-loop"), None)
    print_table(rows, opt)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
