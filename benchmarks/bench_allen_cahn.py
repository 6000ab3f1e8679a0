"""A hard user problem end to end: unstable 2-D Allen-Cahn through ``workbench.study``.

The problem (our own copy of the one a new user tried): ``w_t = nu (w_xx + w_yy) + 0.6 (w -
w^3) + 1_[0.1,0.4]^2(x) u`` on the unit square with Neumann (zero-flux) boundaries on an
``m x m`` node mesh (``n = m^2`` states), output the mean over ``[0.6, 0.9]^2``, cost
``10 z^2 + 0.01 u^2`` discounted at 0.5, ``|u| <= 5``; the origin is unstable (the
linearization's largest eigenvalue is 0.6). Initial states: ``'smooth'`` ``0.4 cos(pi x)
cos(pi y)`` and ``'step'`` ``0.5`` on ``x < 0.5``, ``-0.2`` elsewhere (discontinuous).

Every method (Ricc, PODadj, POD, BT with shift 1.0) at l = 2, 3, 4 with the study's defaults
(grid HJB, 'trajectories' box, box growth, time limit), T = 3, hold 0.05, against the
uncontrolled run and the bounded open-loop optimum (single shooting from the LQR closed loop,
60 intervals), with the polynomial solver at l = 6 for Ricc (total degree 6). For every
feedback: its cost, the gap to the open-loop optimum, the ratio to no control, the largest
share of held samples outside the HJB box (and per growth round), convergence; then why each
costs what it does
(``workbench.report.cause``: the HJB's prediction, the feedback on its reduced model, the
reduced LQR law snapped to the control set on the reduced and the full model, the spectral
abscissa of ``A - B K_l W'``). Targets: every grid
feedback at l = 2..4 costs less than no control from every state; Ricc within 10 % of the
open-loop optimum; the polynomial l = 6 row within 3 %.

Run: ``python benchmarks/bench_allen_cahn.py [--m 20] [--jobs N] [--methods Ricc,PODadj]``
(m = 20, n = 400 by default; ``--m 100`` is the n = 10^4 case).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import hjb  # noqa: E402
import problems  # noqa: E402
import workbench  # noqa: E402
from workbench.openloop import OpenLoopSettings  # noqa: E402


def allen_cahn_2d(m: int = 20) -> problems.Problem:
    """The unstable 2-D Allen-Cahn problem on an m x m Neumann mesh (n = m^2)."""
    mesh = problems.Mesh2D.neumann((0.0, 1.0), (0.0, 1.0), (m, m))
    w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    rhs = 0.05 * (mesh.laplacian() @ w) + 0.6 * (w - w**3) + mesh.indicator((0.1, 0.4), (0.1, 0.4)) * u
    z = mesh.average_weights((0.6, 0.9), (0.6, 0.9)) @ w
    X, Y = mesh.points[:, 0], mesh.points[:, 1]
    states = {"smooth": 0.4 * np.cos(np.pi * X) * np.cos(np.pi * Y),
              "step": np.where(X < 0.5, 0.5, -0.2)}
    return problems.Problem(state=w, control=u, rhs=rhs, cost=10 * z**2 + 0.01 * u**2, output=z,
                            discount=0.5, control_bounds=(-5.0, 5.0), mesh=mesh,
                            name=f"allen_cahn_2d_{m}", initial_states=states)


POLYNOMIAL_DEGREE = 6  # total degree of the polynomial row's space (l = 6: 923 functions)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--m", type=int, default=20, help="nodes per side (n = m^2)")
    parser.add_argument("--jobs", type=int, default=1)
    parser.add_argument("--methods", default="Ricc,PODadj,POD,BT")
    parser.add_argument("--ranks", default="2,3,4")
    parser.add_argument("--no-polynomial", action="store_true")
    args = parser.parse_args()
    p = allen_cahn_2d(args.m)
    methods = tuple(args.methods.split(","))
    ranks = tuple(int(r) for r in args.ranks.split(","))
    base = workbench.StudySettings(hold=0.05, dt=0.01, baselines=("uncontrolled", "open_loop"),
                                   open_loop=OpenLoopSettings(formulation="shooting", starts=("lqr",)))
    base = dataclasses.replace(base, reduction=dataclasses.replace(base.reduction, bt_shift=1.0))
    t0 = time.perf_counter()
    grid = workbench.study(p, methods=methods, ranks=ranks, T=3.0, controls=41, settings=base,
                           jobs=args.jobs, progress=True)
    results = [("grid", grid)]
    if not args.no_polynomial and "Ricc" in methods:
        # total degree 6 (923 functions): with 4 (209) the solver's a-posteriori check fails
        # on the grown box at n = 10^4 (indicator 0.24 > 0.1, "raise the degree"; +4.20 % from
        # 'step'); with 6 it passes (0.011-0.014)
        poly = workbench.study(p, methods=("Ricc",), ranks=(6,), T=3.0, controls=41, settings=base,
                               hjb={6: workbench.PolynomialHJB(hjb.PolynomialSettings(
                                   degree=POLYNOMIAL_DEGREE, progress=False))},
                               jobs=args.jobs, progress=True)
        results.append(("polynomial", poly))
    seconds = time.perf_counter() - t0
    states = tuple(p.initial_states)
    opt = {s: grid.baseline("open_loop", s).numbers["cost"] for s in states}
    free = {s: grid.baseline("uncontrolled", s).numbers["cost"] for s in states}
    print(f"\nallen_cahn_2d m={args.m} (n = {p.n}), T = 3, hold 0.05; {seconds:.0f} s in all "
          f"(load {os.getloadavg()[0]:.1f})")
    print("open-loop optimum: " + ", ".join(f"{s} {opt[s]:.5f}" for s in states)
          + "; uncontrolled: " + ", ".join(f"{s} {free[s]:.5f}" for s in states))
    head = f"{'solver':<10} {'method':<7} {'l':>2} " + " ".join(
        f"{s + ' cost':>12} {'gap %':>8} {'/free':>6} {'out %':>6}" for s in states) + "  conv  box rounds (max out %)"
    print(head)
    print("-" * len(head))
    ok_free, ok_ricc, ok_poly = True, True, True
    for solver, res in results:
        for case, r in zip(res.cases, res.results):
            n = r.numbers
            m, k = case.reduction.method, case.reduction.rank
            cells = []
            for s in states:
                c = n["cost"][s]
                gap = 100 * (c / opt[s] - 1)
                cells.append(f"{c:>12.5f} {gap:>+8.2f} {c / free[s]:>6.2f} {100 * n['outside'][s]:>6.1f}")
                if solver == "grid" and not c < free[s]:
                    ok_free = False
                if solver == "grid" and m == "Ricc" and not gap <= 10:
                    ok_ricc = False
                if solver == "polynomial" and not gap <= 3:
                    ok_poly = False
            rounds = n.get("outside_rounds")
            rounds = " -> ".join(f"{100 * o:.0f}" for o in rounds) if rounds else "-"
            print(f"{solver:<10} {m:<7} {k:>2} " + " ".join(cells)
                  + f"  {'yes' if n['converged'] else 'NO':>4}  {rounds}")
    print("\nwhy (per grid feedback and state: V_l(W'x0) the HJB's prediction; reduced, the feedback on its "
          "reduced model;\n LQR_l red/full, the reduced LQR law snapped to the control set on the reduced / "
          "full model;\n x0 err |x0 - V W'x0|/|x0|; abscissa of A - B K_l W' (full LQR "
          f"{grid.results[0].numbers.get('abscissa_full_lqr', float('nan')):+.4f}, discount/2 "
          f"{0.5 * p.discount:g}))")
    head = f"{'method':<7} {'l':>2} " + " ".join(
        f"{s + ' V_l':>10} {'reduced':>8} {'LQR_l red':>9} {'LQR_l full':>10} {'x0 err':>6}" for s in states) + "  abscissa"
    print(head)
    print("-" * len(head))
    for case, r in zip(grid.cases, grid.results):
        n = r.numbers
        if "reduced_cost" not in n:
            continue
        cells = [f"{n['predicted_value'][s]:>10.4f} {n['reduced_cost'][s]:>8.4f} {n['reduced_snapped_lqr_l'][s]:>9.4f} "
                 f"{n['snapped_lqr_l'][s]:>10.4f} {n['initial_projection_error'][s]:>6.2f}" for s in states]
        print(f"{case.reduction.method:<7} {case.reduction.rank:>2} " + " ".join(cells)
              + f"  {n.get('abscissa', float('nan')):+.4f}")
    from workbench.report import findings

    print("\n" + "\n".join(line for line in findings(grid) if line.startswith("Why")))
    print("\ntarget                                                         met")
    print(f"every grid feedback (l = {ranks}) below no control, every state  {'yes' if ok_free else 'NO'}"
          + ("" if ok_free else " (the causes: 'why' above)"))
    print(f"Ricc grid feedbacks within 10 % of the open-loop optimum       {'yes' if ok_ricc else 'NO'}")
    if len(results) > 1:
        print(f"polynomial Ricc l = 6 within 3 %                               {'yes' if ok_poly else 'NO'}")
    if not math.isfinite(sum(opt.values())):
        print("(an open-loop optimum failed: gaps are NaN)")


if __name__ == "__main__":
    main()
