"""Finite elements with mass matrices (problems.fem, M y' = f): accuracy and cost.

Rows (one table):

* ``eig-order``: P1 (and P2) Dirichlet Laplacian eigenvalues on the unit square against
  ``pi^2 (j^2 + k^2)``, the fitted slope of log error over log h for refine 2..5
  (target: P1 order 2);
* ``fem-vs-fd``: the same 2-D heat problem (nu = 0.05, Gaussian actuator and output weight,
  so both discretizations are second order) by P1 elements and by the 5-point stencil on the
  same nodes: the LQR value ``x'Px`` of the bump and the LQR closed-loop cost (T = 3,
  Radau with hold 0.01), relative difference (target <= 1 % at comparable n);
* ``gen-are`` / ``gen-lyap``: relative residuals of the generalized ARE and Lyapunov
  equations (dense and low-rank, factored form; target <= 1e-8) and ``W'MV = I`` errors of
  the Riccati, BT, POD and POD-adjoint bases (target <= 1e-12), Allen-Cahn on the L-shape;
* ``lshape-1e4``: ``allen_cahn_lshape(6)`` (n = 12033): build + linearize (target <= 5 s) and
  ``riccati_basis(p, 4)`` (target <= 10 s), with same-run baselines: the FD showcase
  ``reaction_diffusion_2d(n=100)`` (n = 10^4, identity mass) for the same two steps, and
  pyMOR's direct ``RiccatiEquation.from_matrices(A, E, B, C, R, trans=True).solve_lr()`` on
  the same matrices for the Riccati solve (our call's overhead ratio); one LQR closed loop
  (T = 3, hold 0.05, target <= 30 s).

Run: ``PYTHONPATH=. python benchmarks/bench_fem.py [--quick]`` (``--quick`` skips the
n = 10^4 rows). Timings are wall-clock on whatever else the machine runs: compare the ratios
of the same run.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

TARGET_BUILD_S = 5.0
TARGET_RICCATI_S = 10.0
TARGET_LOOP_S = 30.0


def _row(rows, name, value, target, met, note=""):
    rows.append((name, value, target, "met" if met else "NOT met", note))
    print(f"  {name}: {value} (target {target}: {rows[-1][3]}) {note}", flush=True)


def eigen_order(rows) -> None:
    from problems.fem import FESpace

    exact = np.pi**2 * np.array([2.0, 5.0, 5.0, 8.0])
    for element, refines in (("P1", (2, 3, 4, 5)), ("P2", (1, 2, 3, 4))):
        h, err = [], []
        for r in refines:
            space = FESpace("square", r, element=element)
            h.append(space.h)
            err.append(np.abs(space.dirichlet_eigenvalues(4) - exact) / exact)
        err = np.array(err)
        slopes = [np.polyfit(np.log(h), np.log(err[:, j]), 1)[0] for j in range(4)]
        target = 2.0 if element == "P1" else 4.0
        _row(rows, f"eig-order {element}", f"slopes {', '.join(f'{s:.3f}' for s in slopes)}",
             f"{target:g}", min(slopes) >= target - 0.1, f"last n = {space.n}")


def fem_vs_fd(rows) -> None:
    import casadi as ca

    import problems
    import reduction
    from problems.fem import FESpace, fem_problem

    b = lambda x, y: np.exp(-((x - 0.35) ** 2 + (y - 0.35) ** 2) / 0.02)  # noqa: E731
    c = lambda x, y: np.exp(-((x - 0.65) ** 2 + (y - 0.65) ** 2) / 0.02)  # noqa: E731
    bump = lambda x, y: np.sin(np.pi * x) * np.sin(np.pi * y)  # noqa: E731

    def fd_problem(k):
        mesh = problems.Mesh2D.dirichlet((0.0, 1.0), (0.0, 1.0), (k, k))
        w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
        x, y = mesh.points.T
        cw = c(x, y) / c(x, y).sum()
        z = ca.DM(cw[None, :]) @ w
        rhs = 0.05 * (mesh.laplacian() @ w) + ca.DM(b(x, y)) * u
        return problems.Problem(state=w, control=u, rhs=rhs, cost=10 * z**2 + 0.01 * u**2,
                                output=z, mesh=mesh, initial_states={"bump": bump(x, y)})

    for r in (3, 4):
        fd = fd_problem(2 ** (r + 1) - 1)
        fe = fem_problem(FESpace("square", r), nu=0.05, control_regions=(b,), output_region=c,
                         initial_states={"bump": bump})
        out = []
        for p in (fd, fe):
            x = p.initial_states["bump"]
            lq = reduction.LQRResult.from_problem(p)
            tr = problems.simulate(p, x, 3.0, feedback=lq.feedback, method="radau", dt=0.01,
                                   hold=0.01)
            out.append((lq.value(x), tr.cost))
        (v_fd, c_fd), (v_fe, c_fe) = out
        dv, dc = abs(v_fe - v_fd) / v_fd, abs(c_fe - c_fd) / c_fd
        _row(rows, f"fem-vs-fd n={fe.n}", f"x'Px {dv:.2%}, cost {dc:.2%}", "<= 1 %",
             max(dv, dc) <= 0.01, f"x'Px FD {v_fd:.5g} FEM {v_fe:.5g}")


def generalized(rows) -> None:
    import problems
    import reduction

    p = problems.allen_cahn_lshape(4)  # n = 705: both paths
    lin = p.linearize(sparse=False)
    dense = reduction.lqr(lin.A, lin.B, lin.Q, lin.R, E=lin.E)
    sl = p.linearize(sparse=True)
    low = reduction.lqr(sl.A, sl.B, sl.Q, sl.R, E=sl.E, solver="lowrank")
    _row(rows, f"gen-are n={p.n}", f"dense {dense.residual:.2e}, low-rank {low.residual:.2e} "
         f"(rhs-relative {low.lowrank.rhs_residual:.2e})", "<= 1e-8",
         max(dense.residual, low.residual, low.lowrank.rhs_residual) <= 1e-8)
    bt_shift = 0.5  # the origin is unstable (growth about 0.23): alpha-shifted BT
    errs = {}
    for name, make in (("Ricc", lambda: reduction.riccati_basis(p, 4)),
                       ("BT", lambda: reduction.balanced_truncation(p, 4, shift=bt_shift)),
                       ("POD", lambda: reduction.pod(p, 4, x0="bump", T=2.0, dt=0.02)),
                       ("PODadj", lambda: reduction.pod_adjoint(p, 4, x0="bump", T=2.0, dt=0.02))):
        basis = make()
        errs[name] = float(np.abs(basis.W_rhs.T @ (p.mass @ basis.V) - np.eye(4)).max())
        if name == "BT":
            res = basis.info["lyapunov_residuals"]
            lr = basis.info["lowrank"]
            note = "" if lr is None else f", rhs-relative {max(s.rhs_residual for s in lr):.2e}"
            _row(rows, f"gen-lyap n={p.n}", f"{max(res):.2e}{note}", "<= 1e-8", max(res) <= 1e-8)
    _row(rows, f"W'MV=I n={p.n}", ", ".join(f"{k} {v:.1e}" for k, v in errs.items()), "<= 1e-12",
         max(errs.values()) <= 1e-12)


def large(rows) -> None:
    import problems
    import reduction
    from pymor.core.logger import set_log_levels
    from pymor.solvers.matrix_equations.equations import RiccatiEquation

    from reduction.lowrank import as_sparse, weight_factor

    t0 = time.perf_counter()
    p = problems.allen_cahn_lshape(6)
    lin = p.linearize()
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    fd = problems.reaction_diffusion_2d(n=100)
    fd.linearize()
    t_fd_build = time.perf_counter() - t0
    _row(rows, f"lshape build+linearize n={p.n}", f"{t_build:.2f} s", f"<= {TARGET_BUILD_S:g} s",
         t_build <= TARGET_BUILD_S, f"FD showcase n={fd.n}: {t_fd_build:.2f} s "
         f"(ratio {t_build / t_fd_build:.2f})")
    t0 = time.perf_counter()
    basis = reduction.riccati_basis(p, 4)
    t_ricc = time.perf_counter() - t0
    t0 = time.perf_counter()
    reduction.riccati_basis(fd, 4)
    t_fd_ricc = time.perf_counter() - t0
    sol = basis.info["lowrank"]
    _row(rows, f"lshape riccati_basis l=4 n={p.n}", f"{t_ricc:.2f} s", f"<= {TARGET_RICCATI_S:g} s",
         t_ricc <= TARGET_RICCATI_S, f"FD showcase {t_fd_ricc:.2f} s (ratio {t_ricc / t_fd_ricc:.2f}); "
         f"residual {sol.residual:.1e}, rank {sol.rank}, W'MV err {basis.biorthogonality_error():.1e}")
    E = as_sparse(lin.E)
    A = as_sparse(lin.A) - 0.5 * p.discount * E  # the discount shift, as riccati_basis solves
    Cq = weight_factor(lin.Q, p.n)
    set_log_levels({"pymor": "ERROR"})  # as our call runs it
    t0 = time.perf_counter()
    RiccatiEquation.from_matrices(A, E, lin.B, Cq, R=lin.R, trans=True).solve_lr()
    t_pymor = time.perf_counter() - t0
    _row(rows, "lshape our low-rank ARE / pyMOR direct", f"{sol.seconds / t_pymor:.2f}x",
         "<= 1.2x", sol.seconds / t_pymor <= 1.2,
         f"ours {sol.seconds:.2f} s (incl. residual), pyMOR {t_pymor:.2f} s")
    lq = basis.info["lqr"]
    t0 = time.perf_counter()
    tr = problems.simulate(p, p.initial_states["bump"], 3.0, feedback=lq.feedback, method="radau",
                           dt=0.05, hold=0.05)
    t_loop = time.perf_counter() - t0
    _row(rows, f"lshape LQR closed loop T=3 n={p.n}", f"{t_loop:.2f} s", f"<= {TARGET_LOOP_S:g} s",
         t_loop <= TARGET_LOOP_S, f"cost {tr.cost:.4g}")


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip the n = 10^4 rows")
    parser.add_argument("--only", default="", help="comma-separated cases (eigen_order, "
                        "fem_vs_fd, generalized, large)")
    args = parser.parse_args(argv)
    rows: list = []
    cases = (eigen_order, fem_vs_fd, generalized) + (() if args.quick else (large,))
    if args.only:
        cases = tuple(c for c in cases if c.__name__ in args.only.split(","))
    for case in cases:
        t0 = time.perf_counter()
        case(rows)
        print(f"[{case.__name__}: {time.perf_counter() - t0:.1f} s]", flush=True)
    width = max(len(r[0]) for r in rows)
    print(f"\n{'case':<{width}}  {'value':<48} {'target':<10} {'':<8} note")
    for name, value, target, met, note in rows:
        print(f"{name:<{width}}  {value:<48} {target:<10} {met:<8} {note}")


if __name__ == "__main__":
    main()
