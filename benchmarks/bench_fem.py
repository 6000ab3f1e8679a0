"""Finite elements with mass matrices (problems.fem, M y' = f): accuracy and cost.

Rows (one table):

* ``eig-order``: P1 (and P2) Dirichlet Laplacian eigenvalues on the unit square against
  ``pi^2 (j^2 + k^2)``: P1 the fitted slope of log error over log h for refine 2..5 (target
  order 2); P2 (refine 1..6) the last local slope and its extrapolation to h -> 0 by Aitken's
  delta^2 of the last three local slopes (they approach 4 from below on coarse meshes;
  target order 4);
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
  (T = 3, hold 0.05, target <= 30 s); the open-loop optimum by single shooting from the LQR
  closed loop (T = 3, 60 intervals, target <= 5 min), its objective beside the LQR loop's.

* ``robin-order`` / ``boundary-control``: P1 Robin (``alpha = 1``) eigenvalues on the square
  against the separable tan-equation roots (target: order 2); the boundary control vector's
  sum against the side's length, and the generalized ARE residual of a boundary-controlled
  heat problem (Robin, a Neumann control side, a Dirichlet side; target <= 1e-8);
* ``cube-order``: P1 (P2) Dirichlet eigenvalues on the cube against ``pi^2 (i^2 + j^2 + k^2)``
  (P1: refine 2..4, nominal h = 2^-refine, target order 2; P2: the tensor cubes with 4, 6, 8,
  12, 16 cells per side, the last local slope and its h -> 0 extrapolation as for the square,
  target order 4); ``p2-quadrature``: the P2 mass and stiffness of an interpolated quadratic
  against its exact integrals (exact quadrature, target <= 1e-12);
* ``file-mesh``: a mesh written by meshio (gmsh 2.2) and read by ``FESpace.from_file``
  against the generator's (eigenvalues equal to rounding);
* ``cube-3d`` (not with ``--quick``): a 3-D P1 heat problem on the tensor cube
  (``FESpace('cube', 0, cells=k)``, n = (k-1)^3) in a subprocess each: build + linearize and
  ``riccati_basis(p, 4)`` with the shifted systems by sparse LU and by AMG-CG
  (``LowRankOptions(shifted='amg')``), wall and CPU seconds and the peak memory
  (``ru_maxrss``); target at n ~ 10^5: <= 2 min and <= 4 GB.

Run: ``PYTHONPATH=. python benchmarks/bench_fem.py [--quick]`` (``--quick`` skips the
n = 10^4 and 3-D n >= 10^4 rows). Timings are wall-clock on whatever else the machine runs: compare the ratios
of the same run.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

TARGET_BUILD_S = 5.0
TARGET_RICCATI_S = 10.0
TARGET_LOOP_S = 30.0
TARGET_OPEN_LOOP_S = 300.0
TARGET_CUBE_S = 120.0
TARGET_CUBE_GB = 4.0


def _row(rows, name, value, target, met, note=""):
    rows.append((name, value, target, "met" if met else "NOT met", note))
    print(f"  {name}: {value} (target {target}: {rows[-1][3]}) {note}", flush=True)


def _local_slopes(h, err) -> np.ndarray:
    """Slopes of log error over log h between consecutive levels, shape (levels - 1, k)."""
    return np.diff(np.log(err), axis=0) / np.diff(np.log(h))[:, None]


def _asymptotic_order(h, err) -> tuple[np.ndarray, np.ndarray]:
    """The last local slope and the order extrapolated to h -> 0, each shape (k,).

    The local slopes of a pre-asymptotic error approach the order geometrically when the
    levels' h are geometric (as do the midpoints of consecutive pairs); Aitken's delta^2 of
    the last three slopes, ``s3 - (s3 - s2)^2 / ((s3 - s2) - (s2 - s1))``, estimates their
    limit without assuming the order or the next term of the error.
    """
    s = _local_slopes(h, err)
    s1, s2, s3 = s[-3], s[-2], s[-1]
    d1, d2 = s2 - s1, s3 - s2
    return s3, s3 - d2**2 / (d2 - d1)


def _fmt(values) -> str:
    return ", ".join(f"{v:.3f}" for v in values)


def eigen_order(rows) -> None:
    from problems.fem import FESpace

    exact = np.pi**2 * np.array([2.0, 5.0, 5.0, 8.0])
    for element, refines in (("P1", (2, 3, 4, 5)), ("P2", (1, 2, 3, 4, 5, 6))):
        h, err = [], []
        for r in refines:
            space = FESpace("square", r, element=element)
            h.append(space.h)
            err.append(np.abs(space.dirichlet_eigenvalues(4) - exact) / exact)
        err = np.array(err)
        if element == "P1":
            slopes = [np.polyfit(np.log(h), np.log(err[:, j]), 1)[0] for j in range(4)]
            _row(rows, f"eig-order {element}", f"slopes {_fmt(slopes)}", "2",
                 min(slopes) >= 1.9, f"last n = {space.n}")
            continue
        coarse = [np.polyfit(np.log(h[:4]), np.log(err[:4, j]), 1)[0] for j in range(4)]
        last, extrapolated = _asymptotic_order(h, err)
        _row(rows, f"eig-order {element}", f"local {_fmt(last)}; h->0 {_fmt(extrapolated)}", "4",
             min(extrapolated) >= 3.9, f"last n = {space.n}, error {err[-1].max():.1e}; "
             f"refine 1-4 fit {_fmt(coarse)}")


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
    import workbench
    from workbench.openloop import OpenLoopSettings

    t0 = time.perf_counter()
    c0 = time.process_time()
    ol = workbench.open_loop_optimum(p, p.initial_states["bump"], 3.0, intervals=60, dt=0.05,
                                     settings=OpenLoopSettings(formulation="shooting", starts=("lqr",)))
    t_ol, c_ol = time.perf_counter() - t0, time.process_time() - c0
    _row(rows, f"lshape open loop (shooting) T=3 n={p.n}", f"{t_ol:.1f} s (CPU {c_ol:.1f} s)",
         f"<= {TARGET_OPEN_LOOP_S:g} s", t_ol <= TARGET_OPEN_LOOP_S,
         f"objective {ol.cost:.6g} against the LQR loop's {tr.cost:.6g} ({ol.message[:60]})")


def robin_and_boundary_control(rows) -> None:
    from scipy.optimize import brentq

    import reduction
    from problems.fem import BoundaryPart, FESpace, fem_problem

    f = lambda k: (k * k - 1.0) * np.sin(k) - 2.0 * k * np.cos(k)  # noqa: E731  alpha = 1
    k1, k2 = (brentq(f, j * np.pi + 1e-9, (j + 1) * np.pi - 1e-9) for j in range(2))
    exact = np.array([2 * k1**2, k1**2 + k2**2, k1**2 + k2**2])
    h, err = [], []
    for r in (2, 3, 4, 5):
        space = FESpace("square", r, boundary="robin", alpha=1.0)
        h.append(space.h)
        err.append(np.abs(space.eigenvalues(3) - exact) / exact)
    err = np.array(err)
    slopes = [np.polyfit(np.log(h), np.log(err[:, j]), 1)[0] for j in range(3)]
    _row(rows, "robin-order P1", f"slopes {', '.join(f'{s:.3f}' for s in slopes)}", "2",
         min(slopes) >= 1.9, f"mu1 = {exact[0]:.6f}, last error {err[-1, 0]:.1e} at n = {space.n}")
    left = BoundaryPart("left", ((0, 0), (0, 1)))
    sums = [abs(FESpace("square", 4, element=e, boundary="neumann", parts=(left,))
                .boundary_control("left").sum() - 1.0) for e in ("P1", "P2")]
    space = FESpace("square", 5, boundary="robin", alpha=1.0,
                    parts=(left, BoundaryPart("right", ((1, 1), (0, 1)), condition="dirichlet")))
    p = fem_problem(space, nu=0.1, reaction=lambda w: 0.5 * w, control_regions=("left",),
                    output_region=((0.6, 0.9), (0.2, 0.8)))
    t0 = time.perf_counter()
    basis = reduction.riccati_basis(p, 4)
    t = time.perf_counter() - t0
    res = basis.info["lqr"].residual
    _row(rows, f"boundary-control n={p.n}", f"|sum b - 1| P1 {sums[0]:.1e}, P2 {sums[1]:.1e}; ARE {res:.1e}",
         "<= 1e-8", max(sums + [res]) <= 1e-8, f"riccati_basis l=4 {t:.2f} s, "
         f"W'MV err {basis.biorthogonality_error():.1e}")


def cube_order(rows) -> None:
    from problems.fem import FESpace

    exact = np.pi**2 * np.array([3.0, 6.0, 6.0, 6.0])
    h = 2.0 ** -np.arange(2, 5)
    spaces = [FESpace("cube", r) for r in (2, 3, 4)]
    err = np.array([np.abs(s.eigenvalues(4) - exact) / exact for s in spaces])
    slopes = [np.polyfit(np.log(h), np.log(err[:, j]), 1)[0] for j in range(4)]
    _row(rows, "cube-order P1", f"slopes {_fmt(slopes)}", "2", min(slopes) >= 1.9,
         f"last n = {spaces[-1].n}, error {err[-1].max():.1e}")
    # P2 on the tensor cubes (h = sqrt(3)/cells exactly halves; the red-refined 5-tetrahedron
    # cube's longest edge alternates, which blurs the pairing of error and h)
    cells = (4, 6, 8, 12, 16)  # pair midpoints sqrt(c_i c_i+1) geometric (ratio sqrt 2)
    spaces = [FESpace("cube", 0, cells=c, element="P2") for c in cells]
    err = np.array([np.abs(s.dirichlet_eigenvalues(4) - exact) / exact for s in spaces])
    last, extrapolated = _asymptotic_order(np.sqrt(3.0) / np.array(cells), err)
    _row(rows, "cube-order P2", f"local {_fmt(last)}; h->0 {_fmt(extrapolated)}", "4",
         min(extrapolated) >= 3.9, f"cells {cells}, last n = {spaces[-1].n}, error "
         f"{err[-1].max():.1e}")
    # quadrature: P2 reproduces quadratics, so y'My = int q^2 and y'Ky = int |grad q|^2 exactly
    q = lambda x, y, z: x * (1 - x) + y * z  # noqa: E731
    space = FESpace("cube", 2, element="P2", boundary="neumann")
    yq = space.interpolate(q)
    mass_exact = 1 / 30 + 1 / 12 + 1 / 9  # int q^2 over the unit cube
    stiff_exact = 1.0  # int (1 - 2x)^2 + z^2 + y^2
    dm = abs(yq @ space.mass() @ yq - mass_exact) / mass_exact
    dk = abs(yq @ space.stiffness() @ yq - stiff_exact) / stiff_exact
    _row(rows, "p2-quadrature cube", f"y'My {dm:.1e}, y'Ky {dk:.1e}", "<= 1e-12", max(dm, dk) <= 1e-12,
         "degree-4 integrands exact: no quadrature defect behind the P2 slopes")


def file_mesh(rows) -> None:
    import meshio
    import skfem

    from problems.fem import FESpace

    with tempfile.TemporaryDirectory() as tmp:
        tri = skfem.MeshTri.init_lshaped()
        points = np.column_stack([tri.p.T, np.zeros(tri.p.shape[1])])
        meshio.write_points_cells(Path(tmp) / "l.msh", points, [("triangle", tri.t.T)],
                                  file_format="gmsh22")
        t0 = time.perf_counter()
        space = FESpace.from_file(Path(tmp) / "l.msh", refine=5)
        mu = space.eigenvalues(4)
        t = time.perf_counter() - t0
    ref = FESpace("lshape", 5).eigenvalues(4)
    d = float(np.max(np.abs(mu - ref) / ref))
    _row(rows, f"file-mesh n={space.n}", f"eigenvalues vs generator {d:.1e}", "<= 1e-12", d <= 1e-12,
         f"read + refine + eigenvalues {t:.2f} s")


def _cube_child(cells: int, shifted: str) -> None:
    """One 3-D run (in its own process, for its peak memory): JSON on stdout."""
    import resource

    import reduction
    from problems.fem import FESpace, fem_problem
    from problems.problem import check_mass
    from reduction.solvers import LowRankOptions

    box = lambda lo, hi: ((lo, hi),) * 3  # noqa: E731
    t0, c0 = time.perf_counter(), time.process_time()
    p = fem_problem(FESpace("cube", 0, cells=cells), nu=0.05, reaction=lambda w: 0.2 * w,
                    control_regions=(box(0.2, 0.5),), output_region=box(0.5, 0.8))
    p.linearize(sparse=True)
    build = (time.perf_counter() - t0, time.process_time() - c0)
    c0 = time.process_time()
    check_mass(p.mass, p.n, mesh=p.mesh)  # once more, alone: its share of the build
    check = time.process_time() - c0
    t0, c0 = time.perf_counter(), time.process_time()
    basis = reduction.riccati_basis(p, 4, solver="lowrank", lowrank=LowRankOptions(shifted=shifted))
    ricc = (time.perf_counter() - t0, time.process_time() - c0)
    sol = basis.info["lowrank"]
    print(json.dumps({"n": p.n, "build": build, "riccati": ricc, "residual": sol.residual,
                      "rhs_residual": sol.rhs_residual, "radi_wall": sol.seconds, "check_cpu": check,
                      "rank": sol.rank, "wmv": basis.biorthogonality_error(),
                      "gb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1e6}))


def cube_3d(rows) -> None:
    for cells, shifted in ((48, "amg"), (24, "lu"), (24, "amg")):
        out = subprocess.run([sys.executable, __file__, "--cube-child", f"{cells},{shifted}"],
                             capture_output=True, text=True, check=True).stdout
        r = json.loads(out.strip().splitlines()[-1])
        (tw, tc), (bw, bc) = r["riccati"], r["build"]
        big = r["n"] >= 50_000
        _row(rows, f"cube-3d riccati_basis l=4 n={r['n']} {shifted}", f"{tw:.1f} s (CPU {tc:.1f} s)",
             f"<= {TARGET_CUBE_S:g} s" if big else "-", (tw <= TARGET_CUBE_S) if big else True,
             f"build+linearize {bw:.1f} s (CPU {bc:.1f} s, mass check {r.get('check_cpu', 0):.1f}); "
             f"RADI {r.get('radi_wall', 0):.1f} s; residual {r['residual']:.1e} (rhs-relative "
             f"{r.get('rhs_residual', 0):.1e}), rank {r['rank']}, W'MV err {r['wmv']:.1e}")
        _row(rows, f"cube-3d peak memory n={r['n']} {shifted}", f"{r['gb']:.2f} GB",
             f"<= {TARGET_CUBE_GB:g} GB", r["gb"] <= TARGET_CUBE_GB)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="skip the n = 10^4 rows")
    parser.add_argument("--only", default="", help="comma-separated cases (eigen_order, "
                        "fem_vs_fd, generalized, robin_and_boundary_control, cube_order, "
                        "file_mesh, large, cube_3d)")
    parser.add_argument("--cube-child", default="", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.cube_child:
        cells, shifted = args.cube_child.split(",")
        _cube_child(int(cells), shifted)
        return
    rows: list = []
    cases = (eigen_order, fem_vs_fd, generalized, robin_and_boundary_control, cube_order,
             file_mesh) + (() if args.quick else (large, cube_3d))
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
