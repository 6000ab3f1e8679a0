"""Accuracy and speed of ``hjb.solve`` (defaults only) against exact answers and a NumPy baseline.

Two case families, error = mean relative error at seeded test points:

1. ``paper-l``: the paper's linear advection-diffusion example (n = 61) reduced with the
   Riccati basis (l leading eigenvectors of the ARE solution P); exact answer ``z' P_l z``
   from the reduced ARE at the 50 test vectors ``z = W'x``, x uniform in [-0.2, 0.2]^61
   (seed 0); box ``[-0.2 |w_i|_1, 0.2 |w_i|_1]``; 301 controls on [-2, 2]; discount 0.
2. ``manufactured-l``: :func:`hjb.testing.manufactured` (``V = z'Pz + 0.5 |z|^4`` exact),
   discount 0.5, 50 test points in the inner half of [-1, 1]^l.

Each case runs in its own subprocess: a warm-up solve loads the numba kernels (excluded from
the time), then ``hjb.solve`` with default options on the case's grid (the only choice made
per case), its peak RSS, then the baseline in the same process on the same case. The
baseline is plain NumPy value iteration with the paper's scheme (multilinear interpolation,
explicit Euler foot, all controls, chunked fancy indexing) on the same grid, controls, dt
and tolerance. It stops at a time budget; its total time is then extrapolated from the
time per sweep and the sweeps still needed at its measured contraction rate (marked ``*``).

Memory-lean grids (``--memory``): ``paper-5``, the same example with the Riccati basis at
l = 5 on a 13^5 grid (371 293 nodes) with 41 controls on [-2, 2], solved with
``storage="recompute"`` (feet and costs recomputed from f and g in every sweep) and, as the
baseline, ``storage="stored"`` (both fit in 6 GB here), each in its own process for its peak
RSS; error against ``z' P_5 z`` of the reduced ARE, and the largest difference between the
two modes' values (they must be identical).

The paper run's l = 4 grid solves (``--paper``): every Table 1 and Table 2 case of
``python -m workbench paper`` at l = 4, built by the workbench pipeline, with its time per
phase and Krylov products per policy evaluation, against the same solve with
``control_window=0`` in the same process. The improvement sweep (``--kernel``): against the
matmul peak and memory bandwidth measured in the same run, 1 and 2 threads, and NumPy.

Cold start (``--cold``): the first solves in a fresh process with an empty numba cache
(``NUMBA_CACHE_DIR`` a new temporary directory), wall and CPU seconds per step, then the same
in a second process with the cache the first wrote.

The nested start (``--nested``): a 1-D linear-quadratic problem with an unstable origin
(f = x/2 + u, g = x^2 + u^2, discount 0) on 1001 to 10^6 nodes and a 2-D one on 129^2 and
257^2 nodes, ``start='auto'`` (nested there) against ``start='lqr'`` in the same run, with
the error against x'Px.

Run: ``python benchmarks/bench_hjb.py [--quick] [--study] [--memory] [--paper] [--kernel]
[--cold] [--nested] [--cases paper-2,...]`` (from the repository root; ``--study`` prints the measurements
behind the defaults).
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

# One BLAS thread (as in tests/conftest.py): on 2 cores, a threaded BLAS made the small
# (n, l) @ (l, l) products inside f and g 10-40x slower whenever the machine was busy.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

_START = time.perf_counter(), time.process_time()
import hjb  # noqa: E402  (starts the kernels' background compile)
from hjb.testing import manufactured  # noqa: E402

_IMPORT = (time.perf_counter() - _START[0], time.process_time() - _START[1])

# Grid nodes per axis of each case (the only per-case choice), and the targets:
# (mean relative error, wall seconds).
CASES = {
    "paper-2": (21, (0.005, 1.0)),
    "paper-3": (11, (0.01, 10.0)),
    "paper-4": (13, (0.02, 6.0)),
    "manufactured-2": (21, (0.01, 2.0)),
    "manufactured-3": (21, (0.02, 20.0)),
    "manufactured-4": (13, (0.03, 5.0)),
}
QUICK = ["paper-2", "paper-3", "manufactured-2", "manufactured-3"]


# ----- case family 1: the paper's linear example ------------------------------------------
def paper_case(l: int, a: float = 0.2):
    """Riccati-reduced linear example: model, box, test points and exact values ``z'P_l z``."""
    import problems
    import reduction

    problem = problems.advection_diffusion()
    basis = reduction.riccati_basis(problem, l)
    model = reduction.project(problem, basis)  # exact polynomial (here linear) evaluation
    lo, hi = reduction.reduced_box(basis, a)
    Z = basis.reduce(reduction.cube_samples(problem.n, a, 50, seed=0))
    oracle = reduction.reduced_lqr(problem, basis)  # reduced ARE: z' P_l z
    return dict(f=model.f, g=model.g, lo=lo, hi=hi, controls=np.linspace(-2, 2, 301)[:, None],
                discount=problem.discount, Z=Z, exact=oracle.value(Z))


def manufactured_case(l: int):
    p = manufactured(l)
    Z = p.test_points(50)
    return dict(f=p.f, g=p.g, lo=p.lo, hi=p.hi, controls=p.controls, discount=p.discount,
                Z=Z, exact=p.value(Z))


def build_case(name: str):
    family, l = name.rsplit("-", 1)
    return (paper_case if family == "paper" else manufactured_case)(int(l))


# ----- baseline: plain NumPy value iteration (the paper's scheme) -------------------------
def baseline_value_iteration(f, g, grid, controls, *, discount, dt, tol, budget,
                             pinned=None, chunk_pairs=1 << 18):
    """Value iteration with multilinear interpolation and Euler feet, pure NumPy.

    Returns (values, sweeps done, seconds, converged, estimated total seconds, residuals).
    """
    t0 = time.perf_counter()
    X = grid.nodes()
    N, l = X.shape
    K = controls.shape[0]
    lo, dx, shape = np.array(grid.lo), np.array(grid.spacing), np.array(grid.shape)
    strides = np.array([int(np.prod(shape[d + 1:])) for d in range(l)])
    rows = max(1, chunk_pairs // K)
    feet = np.empty((N, K, l))
    costs = np.empty((N, K))
    for s in range(0, N, rows):
        XX = np.repeat(X[s:s + rows], K, axis=0)
        UU = np.tile(controls, (XX.shape[0] // K, 1))
        feet[s:s + rows] = np.clip(XX + dt * f(XX, UU), grid.lo, grid.hi).reshape(-1, K, l)
        costs[s:s + rows] = (dt * g(XX, UU)).reshape(-1, K)
    beta = np.exp(-discount * dt)
    corners = np.array(np.meshgrid(*[[0, 1]] * l, indexing="ij")).reshape(l, -1).T
    V = np.zeros(N)
    residuals = []
    setup = time.perf_counter() - t0
    t_sweeps = time.perf_counter()
    converged = False
    while True:
        Vn = np.empty(N)
        for s in range(0, N, rows):
            Y = (feet[s:s + rows] - lo) / dx
            i0 = np.minimum(np.floor(Y).astype(np.int64), shape - 2)
            t = Y - i0
            Q = np.zeros(Y.shape[:2])
            for c in corners:
                w = np.prod(np.where(c == 1, t, 1.0 - t), axis=-1)
                Q += w * V[((i0 + c) * strides).sum(axis=-1)]
            Vn[s:s + rows] = (beta * Q + costs[s:s + rows]).min(axis=1)
        if pinned is not None:
            Vn[pinned] = 0.0
        residuals.append(np.abs(Vn - V).max() / (dt * max(np.abs(Vn).max(), 1e-300)))
        V = Vn
        if residuals[-1] <= tol:
            converged = True
            break
        if time.perf_counter() - t_sweeps > budget and len(residuals) >= 20:
            break
    elapsed = time.perf_counter() - t0
    per_sweep = (time.perf_counter() - t_sweeps) / len(residuals)
    if converged:
        estimate = elapsed
    else:
        k = min(10, len(residuals) - 1)
        rate = (residuals[-1] / residuals[-1 - k]) ** (1.0 / k)
        more = np.log(tol / residuals[-1]) / np.log(rate) if rate < 1 else np.inf
        estimate = setup + per_sweep * (len(residuals) + more)
    return V, len(residuals), elapsed, converged, estimate, residuals


# ----- one case (in a subprocess) -----------------------------------------------------------
def run_case(name: str, budget: float) -> dict:
    import resource

    # Warm-up: load the numba kernels from their cache (or compile them) outside the timing.
    warm = hjb.testing.linear_quadratic([[0.0, 1.0], [-1.0, -1.0]], [[0.0], [1.0]], np.eye(2), [[1.0]])
    t = time.perf_counter()
    for kw in (dict(evaluation="direct"), dict(evaluation="krylov")):
        hjb.solve(warm.f, warm.g, hjb.Grid.uniform([-1, -1], [1, 1], [9, 9]),
                  np.linspace(-1, 1, 5), discount=0.0,
                  settings=hjb.GridSettings(progress=False, **kw))
    warmup = time.perf_counter() - t

    n, target = CASES[name]
    case = build_case(name)
    l = len(case["lo"])
    grid = hjb.Grid.uniform(case["lo"], case["hi"], [n] * l)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t = time.perf_counter()
    sol = hjb.solve(case["f"], case["g"], grid, case["controls"], discount=case["discount"],
                    settings=hjb.GridSettings(progress=False))
    wall = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    estimate = hjb.memory_estimate(grid, len(case["controls"]), case["controls"].shape[1]) / 2**20
    err = float(np.mean(np.abs(sol.value(case["Z"]) - case["exact"]) / np.abs(case["exact"])))

    pinned = grid.node_index(np.zeros(l)) if case["discount"] == 0 else None
    Vb, sweeps, b_wall, b_conv, b_est, _ = baseline_value_iteration(
        case["f"], case["g"], grid, case["controls"], discount=case["discount"], dt=sol.dt,
        tol=1e-6, budget=budget, pinned=pinned)
    b_err = None
    if b_conv:
        Ib = hjb.Interpolator.on(grid, "linear")
        b_err = float(np.mean(np.abs(Ib(Vb, case["Z"]) - case["exact"]) / np.abs(case["exact"])))
    return dict(case=name, nodes=grid.size, shape=n, controls=len(case["controls"]),
                iterations=sol.iterations, wall=wall, rss_mb=rss, rss_before_mb=rss0, error=err,
                estimate_mb=estimate,
                converged=sol.converged, dt=sol.dt, message=sol.message, target=target,
                warmup=warmup, timings=dict(steps=sol.timings.steps, improve=sol.timings.improve,
                                            evaluate=sol.timings.evaluate),
                baseline=dict(sweeps=sweeps, wall=b_wall, converged=b_conv, estimate=b_est,
                              error=b_err))


def print_table(rows: list[dict]) -> None:
    head = (f"{'case':<16}{'nodes':>8}{'K':>5}{'iter':>6}{'wall s':>9}{'peak MB':>9}{'est MB':>8}"
            f"{'error':>9}{'target':>16}{'ok':>4}  {'baseline s':>12}{'sweeps':>8}"
            f"{'base err':>10}{'speed-up':>10}")
    print(head)
    print("-" * len(head))
    for r in rows:
        b = r["baseline"]
        err_t, time_t = r["target"]
        ok = r["error"] <= err_t and r["wall"] <= time_t and r["converged"]
        base = f"{b['estimate']:.1f}" + ("" if b["converged"] else "*")
        b_err = f"{100 * b['error']:.1f}%" if b["error"] is not None else "n/a*"
        print(f"{r['case']:<16}{r['nodes']:>8}{r['controls']:>5}{r['iterations']:>6}"
              f"{r['wall']:>9.2f}{r['rss_mb']:>9.0f}{r['estimate_mb']:>8.0f}{100 * r['error']:>8.3f}%"
              f"{f'<={100 * err_t:g}% <={time_t:g}s':>16}{'yes' if ok else 'NO':>4}  {base:>12}"
              f"{b['sweeps']:>8}{b_err:>10}{b['estimate'] / r['wall']:>9.0f}x")
    print("\n* baseline stopped at its time budget: total time extrapolated from its time per "
          "sweep\n  and its measured contraction rate; its error is not available then.")
    print("nodes = grid nodes (shape^l), K = controls, iter = policy-iteration steps, wall = "
          "hjb.solve only\n(numba kernels warmed up first), peak MB = process peak RSS after "
          "the solve (includes\nthe interpreter and libraries, about 170 MB), est MB = hjb.memory_estimate. Baseline: "
          "NumPy value iteration,\nmultilinear + Euler, same grid, controls, dt, tol.")
    for r in rows:
        t = r["timings"]
        print(f"  {r['case']}: dt={r['dt']:.3g}, steps {t['steps']:.2f} s, improve "
              f"{t['improve']:.2f} s, evaluate {t['evaluate']:.2f} s; {r['message']}")


# ----- memory-lean grids: storage="recompute" against storage="stored" ---------------------
MEMORY_CASE = dict(l=5, nodes=13, controls=41, limit_gb=6.0)
MEMORY_QUICK_NODES = 7


def run_memory_case(l: int, nodes: int, K: int, storage: str, out: str) -> dict:
    """One solve of the Riccati-reduced linear example with ``storage``; values saved to out."""
    import resource

    warm = hjb.testing.linear_quadratic([[0.0, 1.0], [-1.0, -1.0]], [[0.0], [1.0]], np.eye(2), [[1.0]])
    hjb.solve(warm.f, warm.g, hjb.Grid.uniform([-1, -1], [1, 1], [9, 9]), np.linspace(-1, 1, 5),
              discount=0.0,
              settings=hjb.GridSettings(progress=False, evaluation="krylov", storage=storage))
    case = paper_case(l)
    controls = np.linspace(-2, 2, K)[:, None]
    grid = hjb.Grid.uniform(case["lo"], case["hi"], [nodes] * l)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    t = time.perf_counter()
    sol = hjb.solve(case["f"], case["g"], grid, controls, discount=case["discount"],
                    settings=hjb.GridSettings(storage=storage, progress=False))
    wall = time.perf_counter() - t
    rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
    np.save(out, np.asarray(sol.values))
    err = float(np.mean(np.abs(sol.value(case["Z"]) - case["exact"]) / np.abs(case["exact"])))
    return dict(storage=sol.storage, nodes=grid.size, shape=nodes, controls=K, wall=wall,
                rss_mb=rss, rss_before_mb=rss0, error=err, iterations=sol.iterations,
                converged=sol.converged, message=sol.message,
                estimate_mb=hjb.memory_estimate(grid, K, 1, storage=storage) / 2**20,
                timings=dict(steps=sol.timings.steps, improve=sol.timings.improve,
                             evaluate=sol.timings.evaluate))


def memory_study(nodes: int) -> None:
    """``paper-5`` with ``storage="recompute"`` and the stored baseline, one process each."""
    import tempfile

    l, K, limit = MEMORY_CASE["l"], MEMORY_CASE["controls"], MEMORY_CASE["limit_gb"]
    rows, values = [], {}
    with tempfile.TemporaryDirectory() as tmp:
        for storage in ("recompute", "stored"):
            out = str(Path(tmp) / f"{storage}.npy")
            args = [sys.executable, __file__, "--one-memory", f"{l},{nodes},{K},{storage},{out}"]
            res = subprocess.run(args, capture_output=True, text=True, check=True)
            rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
            values[storage] = np.load(out)
            print(f"  done {storage}: {rows[-1]['wall']:.1f} s", file=sys.stderr, flush=True)
    diff = float(np.max(np.abs(values["recompute"] - values["stored"])))
    same = bool(np.array_equal(values["recompute"], values["stored"]))
    base = rows[1]
    print(f"paper-{l}: Riccati basis l = {l}, grid {nodes}^{l} = {rows[0]['nodes']} nodes, "
          f"{K} controls; error = mean relative error against z'P_{l} z (reduced ARE)")
    head = (f"{'storage':<11}{'iter':>6}{'wall s':>9}{'peak MB':>9}{'est MB':>8}{'error':>9}"
            f"{f'<= {limit:g} GB':>10}{'time ratio':>12}{'peak ratio':>12}")
    print(head)
    print("-" * len(head))
    for r in rows:
        print(f"{r['storage']:<11}{r['iterations']:>6}{r['wall']:>9.1f}{r['rss_mb']:>9.0f}"
              f"{r['estimate_mb']:>8.0f}{100 * r['error']:>8.3f}%"
              f"{'yes' if r['rss_mb'] <= limit * 1e9 / 2**20 else 'NO':>10}"
              f"{r['wall'] / base['wall']:>11.2f}x{r['rss_mb'] / base['rss_mb']:>11.2f}x")
    print(f"values: recompute vs stored max |difference| = {diff:.1e} "
          f"({'bitwise identical' if same else 'NOT identical'})")
    grid = hjb.Grid.uniform([-1.0] * l, [1.0] * l, [nodes] * l)
    est = {s: hjb.memory_estimate(grid, 301, 1, storage=s) / 1e9 for s in ("stored", "recompute")}
    auto = "stored" if est["stored"] <= limit else "recompute"
    print(f"with the paper's 301 controls: memory_estimate {est['stored']:.2f} GB stored, "
          f"{est['recompute']:.2f} GB recompute (storage='auto' picks {auto!r} at the default "
          f"memory_limit of {limit:g} GB)")
    before = max(r["rss_before_mb"] for r in rows)
    print(f"peak MB = process peak RSS after the solve (includes the interpreter, CasADi and "
          f"the problem set-up,\nat most {before:.0f} MB before the solve); ratios against the "
          "stored mode in the same run.")
    for r in rows:
        t = r["timings"]
        print(f"  {r['storage']}: before the solve {r['rss_before_mb']:.0f} MB, steps "
              f"{t['steps']:.1f} s, improve {t['improve']:.1f} s, evaluate {t['evaluate']:.1f} s;"
              f" {r['message']}")


# ----- the measurements behind the defaults --------------------------------------------------
def study() -> None:
    """Error and time of option combinations on small cases (the evidence for the defaults)."""
    print("study: mean relative error / wall time per option combination (defaults marked *)")
    combos = [
        dict(interpolation="linear", scheme="euler"),  # the paper's scheme
        dict(interpolation="linear", scheme="heun"),
        dict(interpolation="cubic", scheme="euler"),
        dict(interpolation="cubic", scheme="heun"),  # default
    ]
    for name, ns in [("paper-2", (11, 21, 41)), ("manufactured-2", (11, 21, 41)),
                     ("paper-3", (9, 11, 15)), ("manufactured-3", (11, 15, 21))]:
        case = build_case(name)
        l = len(case["lo"])
        for n in ns:
            grid = hjb.Grid.uniform(case["lo"], case["hi"], [n] * l)
            cells = []
            for kw in combos + [dict(courant=0.25), dict(courant=1.0), dict(method="value")]:
                t = time.perf_counter()
                sol = hjb.solve(case["f"], case["g"], grid, case["controls"],
                                discount=case["discount"],
                                settings=hjb.GridSettings(progress=False, **kw))
                wall = time.perf_counter() - t
                err = np.mean(np.abs(sol.value(case["Z"]) - case["exact"]) / np.abs(case["exact"]))
                label = ",".join(f"{k}={v}" if k == "courant" else f"{v}" for k, v in kw.items())
                star = "*" if kw == combos[-1] else ""
                cells.append(f"{label}{star}: {100 * err:.3g}% {wall:.2f}s")
            print(f"{name} n={n}: " + " | ".join(cells), flush=True)


def study_evaluation() -> None:
    """Policy evaluation: sparse LU against matrix-free Krylov (GMRES, ILU-preconditioned), whole solves."""
    print("\nstudy: policy evaluation, seconds in evaluation (whole solve) and error")
    for name, n in [("paper-2", 41), ("paper-2", 101), ("paper-3", 11), ("paper-3", 15),
                    ("manufactured-3", 21), ("paper-4", 7), ("paper-4", 9)]:
        case = build_case(name)
        l = len(case["lo"])
        grid = hjb.Grid.uniform(case["lo"], case["hi"], [n] * l)
        cells = []
        for evaluation in ("direct", "krylov"):
            t = time.perf_counter()
            sol = hjb.solve(case["f"], case["g"], grid, case["controls"],
                            discount=case["discount"],
                            settings=hjb.GridSettings(progress=False, evaluation=evaluation))
            wall = time.perf_counter() - t
            err = np.mean(np.abs(sol.value(case["Z"]) - case["exact"]) / np.abs(case["exact"]))
            cells.append(f"{evaluation}: {sol.timings.evaluate:.2f}s ({wall:.2f}s) "
                         f"{100 * err:.4f}% {sol.iterations} it")
        print(f"{name} n={n} N={grid.size}: " + " | ".join(cells), flush=True)


def _numpy_min_over_controls(V, feet, costs, beta, grid, width, rows=256):
    """Reference for the kernel study: the fused min with NumPy fancy indexing."""
    import itertools

    lo, dx, shape = np.array(grid.lo), np.array(grid.spacing), np.array(grid.shape)
    l = len(shape)
    strides = np.array([int(np.prod(shape[d + 1:])) for d in range(l)])
    combos = np.array(list(itertools.product(range(width), repeat=l)))
    qmin = np.empty(feet.shape[0])
    for s in range(0, feet.shape[0], rows):
        Y = (feet[s:s + rows] - lo) / dx
        i = np.minimum(np.floor(Y).astype(np.int64), shape - 2)
        if width == 4:
            base = np.clip(i - 1, 0, shape - 4)
            a = Y - base
            b, c, d = a - 1, a - 2, a - 3
            W = np.stack([-b * c * d / 6, a * c * d / 2, -a * b * d / 2, a * b * c / 6], -1)
        else:
            base, t = i, Y - i
            W = np.stack([1 - t, t], -1)
        first = (base * strides).sum(-1)
        acc = np.zeros(Y.shape[:2])
        for cmb in combos:
            w = W[..., 0, cmb[0]].copy()
            for dd in range(1, l):
                w *= W[..., dd, cmb[dd]]
            acc += w * V[first + int((cmb * strides).sum())]
        qmin[s:s + rows] = (beta * acc + costs[s:s + rows]).min(axis=1)
    return qmin


def study_kernel() -> None:
    """The numba kernel against the same computation in NumPy (fancy indexing)."""
    from hjb.stepping import steps, velocities

    print("\nstudy: one minimization over the controls, numba kernel vs NumPy fancy indexing")
    for name, n in [("paper-3", 11), ("manufactured-3", 21), ("paper-4", 9), ("manufactured-4", 11)]:
        case = build_case(name)
        l = len(case["lo"])
        grid = hjb.Grid.uniform(case["lo"], case["hi"], [n] * l)
        X = grid.nodes()
        dt = 0.005
        F, _ = velocities(case["f"], X, case["controls"])
        feet, costs = steps(case["f"], case["g"], X, case["controls"], grid, dt=dt,
                            discount=case["discount"], scheme="heun", velocities=F)
        V = np.random.default_rng(0).uniform(size=grid.size)
        for kind, width in (("linear", 2), ("cubic", 4)):
            interp = hjb.Interpolator.on(grid, kind)
            interp.min_over_controls(V, feet[:2], costs[:2], 1.0)
            t = time.perf_counter()
            q1, _, _ = interp.min_over_controls(V, feet, costs, 1.0)
            t_numba = time.perf_counter() - t
            t = time.perf_counter()
            q2 = _numpy_min_over_controls(V, feet, costs, 1.0, grid, width)
            t_numpy = time.perf_counter() - t
            print(f"{name} n={n} {kind}: numba {t_numba:.3f}s, NumPy {t_numpy:.3f}s, gain "
                  f"{t_numpy / t_numba:.1f}x (max difference {np.abs(q1 - q2).max():.1e})",
                  flush=True)


# ----- the improvement sweep against the machine's roofline ---------------------------------
def sweep_flops(l: int, width: int) -> int:
    """Floating-point operations per node-control pair of the fused improvement kernel.

    1-D weights (about 12 per axis), the stencil contracted axis by axis, first axis first
    (``width**l + ... + width`` multiply-adds, ``2 (width**l + ... + width)`` flops), and
    ``beta I + c`` (2).
    """
    return 12 * l + 2 * sum(width**d for d in range(1, l + 1)) + 2


def sweep_bytes(l: int) -> int:
    """Bytes streamed per node-control pair: the foot (8 l) and the cost (8). The values
    (8 N bytes, 228 kB at 13^4) stay in cache; a stencil is gathered only when its first
    node changes from one control to the next (measured: 46 179 times in 8.6 M pairs)."""
    return 8 * l + 8


def kernel_study(n: int = 13) -> None:
    """Fused min over the controls on ``paper-4`` (n^4 nodes, 301 controls) against the
    measured one-core matmul peak and memory bandwidth, 1 and 2 numba threads, and the
    NumPy fancy-indexing computation (on a subset) in the same run."""
    import numba

    from hjb.stepping import steps, velocities

    rng = np.random.default_rng(0)
    A, B = rng.standard_normal((1500, 1500)), rng.standard_normal((1500, 1500))
    A @ B
    t = time.perf_counter()
    for _ in range(3):
        A @ B
    peak = 3 * 2 * 1500**3 / (time.perf_counter() - t)
    # The machine's own two-core scaling: two one-thread matmuls on two threads against the
    # same two in turn (the ceiling a compute-bound kernel can expect from a second core on
    # this machine), measured in every round of the kernel's timings too: the second vCPU's
    # share of its core drifts within minutes.
    from concurrent.futures import ThreadPoolExecutor

    pool = ThreadPoolExecutor(2)

    def matmul_scaling() -> float:
        t = time.perf_counter()
        A @ B, A @ B
        one = time.perf_counter() - t
        t = time.perf_counter()
        [job.result() for job in [pool.submit(np.matmul, A, B) for _ in range(2)]]
        return one / (time.perf_counter() - t)

    matmul_two = float(np.median([matmul_scaling() for _ in range(5)]))
    big = rng.standard_normal(2**25)  # 256 MB
    t = time.perf_counter()
    for _ in range(3):
        float(big.sum())
    bandwidth = 3 * big.nbytes / (time.perf_counter() - t)
    del big
    case = build_case("paper-4")
    grid = hjb.Grid.uniform(case["lo"], case["hi"], [n] * 4)
    X = grid.nodes()
    F, speed = velocities(case["f"], X, case["controls"])
    dt = hjb.solver.default_dt(speed, grid.spacing, 0.5)
    feet, costs = steps(case["f"], case["g"], X, case["controls"], grid, dt=dt, discount=0.0,
                        scheme="heun", velocities=F)
    V = np.sum(X**2, axis=1) + 1e-3 * rng.standard_normal(grid.size)
    pairs = feet.shape[0] * feet.shape[1]
    rows = []
    before = numba.get_num_threads()
    for kind, width in (("cubic", 4), ("linear", 2)):
        interp = hjb.Interpolator.on(grid, kind)
        interp.min_over_controls(V, feet[:64], costs[:64], 1.0)
        flops = sweep_flops(4, width)
        counts = sorted({1, min(2, numba.config.NUMBA_NUM_THREADS)})
        times = {threads: [] for threads in counts}
        machine = []  # the matmul's two-thread scaling in each round
        out = {}
        # Seven rounds, the thread counts alternating: the VM's speed drifts by up to 1.5x
        # within minutes, so the speed-up is the median of each round's own ratio (runs a
        # second apart), not a ratio of best times that may come from different minutes.
        for _ in range(7):
            for threads in counts:
                numba.set_num_threads(threads)
                t = time.perf_counter()
                out[threads] = interp.min_over_controls(V, feet, costs, 1.0)
                times[threads].append(time.perf_counter() - t)
            machine.append(matmul_scaling())  # after the kernel: no round starts hot
        ref = out[1]
        for threads in counts:
            q = out[threads]
            best = min(times[threads])
            own = np.array(times[1]) / np.array(times[threads])
            rows.append((kind, threads, best, flops * pairs / best, float(np.median(own)),
                         bool(np.array_equal(q[0], ref[0]) and np.array_equal(q[1], ref[1])),
                         float(np.median(machine)), float(np.median(own / np.array(machine)))))
        numba.set_num_threads(before)
        sub = slice(0, grid.size // 16)
        t = time.perf_counter()
        q_np = _numpy_min_over_controls(V, feet[sub], costs[sub], 1.0, grid, width)
        t_np = (time.perf_counter() - t) * grid.size / (sub.stop - sub.start)
        rows.append((kind, "NumPy", t_np, flops * pairs / t_np, np.nan,
                     float(np.abs(q_np - ref[0][sub]).max()), np.nan, np.nan))
    pool.shutdown()
    print(f"kernel: fused min over {feet.shape[1]} controls at {grid.size} nodes ({pairs} pairs), "
          f"machine: matmul {peak / 1e9:.1f} GFLOP/s (one BLAS thread) and {matmul_two:.2f}x that on "
          f"two threads, sum {bandwidth / 1e9:.1f} GB/s")
    print(f"per pair: cubic {sweep_flops(4, 4)} flops, linear {sweep_flops(4, 2)} flops; "
          f"{sweep_bytes(4)} bytes streamed (intensity {sweep_flops(4, 4) / sweep_bytes(4):.1f} and "
          f"{sweep_flops(4, 2) / sweep_bytes(4):.1f} flop/byte)")
    head = (f"{'interp':<8}{'threads':>8}{'sweep s':>9}{'GFLOP/s':>9}{'of peak':>9}"
            f"{'vs 1 thread':>12}{'matmul':>8}{'of matmul':>10}{'vs NumPy':>10}  same values")
    print(head)
    print("-" * len(head))
    for kind in ("cubic", "linear"):
        mine = [r for r in rows if r[0] == kind]
        numpy_t = mine[-1][2]
        for r in mine:
            same = (f"max diff {r[5]:.1e}" if r[1] == "NumPy" else
                    ("bitwise" if r[5] else "DIFFERENT"))
            ratio = f"{mine[0][2] / r[2]:>11.2f}x" if r[1] == "NumPy" else f"{r[4]:>11.2f}x"
            two = r[1] not in ("NumPy", 1)
            machine = f"{r[6]:>7.2f}x{100 * r[7]:>9.0f}%" if two else " " * 18
            print(f"{kind:<8}{r[1]!s:>8}{r[2]:>9.3f}{r[3] / 1e9:>9.2f}{100 * r[3] / peak:>8.1f}%"
                  f"{ratio}{machine}{numpy_t / r[2]:>9.1f}x  {same}")
    print("(sweep s: best of 7; vs 1 thread: median over the 7 rounds of the round's own ratio; "
          "matmul: the median of the two-thread matmul scaling measured in each of those "
          "rounds, of matmul: the median of the rounds' kernel / matmul scaling; NumPy: the "
          "same min with fancy indexing on 1/16 of the nodes, scaled; GFLOP/s counts the "
          "flops above)")


# ----- the paper's l = 4 cases (Table 1 and Table 2 of `python -m workbench paper`) ---------
def paper_l4_case(table: str, method: str):
    """The reduced HJB of one l = 4 row of the paper run: model, box, controls, settings."""
    import dataclasses

    from workbench.paper.settings import (table1_problem, table1_settings, table2_problem,
                                          table2_settings)
    from workbench.pipeline import control_set, hjb_box, reduce_case
    from workbench.problemspec import ProblemSpec

    settings, problem = ((table1_settings, table1_problem) if table == "1" else
                         (table2_settings, table2_problem))
    settings = settings()
    spec = ProblemSpec.from_problem(problem())
    case = next(c for c in settings.cases(spec)
                if c.reduction.method == method and c.reduction.rank == 4)
    rc = case.reduction
    red = reduce_case(rc)
    lo, hi = hjb_box(rc, red.basis, states=case.box_states, T=case.T)
    grid = hjb.Grid.uniform(lo, hi, [rc.hjb.nodes] * 4)
    return dict(f=red.model.f, g=red.model.g, grid=grid, controls=control_set(rc),
                discount=red.problem.discount,
                settings=dataclasses.replace(rc.hjb.settings, progress=False))


PAPER_L4 = [("1", m) for m in ("POD", "PODadj", "BT", "Ricc")] + [
    ("2", m) for m in ("Ricc", "POD", "BT", "PODadj")]


def run_paper_l4(table: str, method: str) -> dict:
    """One solve of a paper l = 4 case (warm kernels): time, products per evaluation."""
    warm = hjb.testing.linear_quadratic([[0.0, 1.0], [-1.0, -1.0]], [[0.0], [1.0]], np.eye(2), [[1.0]])
    hjb.solve(warm.f, warm.g, hjb.Grid.uniform([-1, -1], [1, 1], [9, 9]), np.linspace(-1, 1, 5),
              settings=hjb.GridSettings(progress=False, evaluation="krylov"))
    c = paper_l4_case(table, method)
    t = time.perf_counter()
    sol = hjb.solve(c["f"], c["g"], c["grid"], c["controls"], discount=c["discount"],
                    settings=c["settings"])
    wall = time.perf_counter() - t
    # the same solve searching every control in every improvement (control_window=0)
    t = time.perf_counter()
    full = hjb.solve(c["f"], c["g"], c["grid"], c["controls"], discount=c["discount"],
                     settings=c["settings"].replace(control_window=0))
    wall_full = time.perf_counter() - t
    V, W = np.asarray(sol.values), np.asarray(full.values)
    return dict(case=f"Table {table} {method} l=4", nodes=c["grid"].size,
                controls=len(c["controls"]), wall=wall, converged=sol.converged,
                iterations=sol.iterations, products=list(sol.details.krylov_products),
                improve=sol.timings.improve, evaluate=sol.timings.evaluate,
                steps=sol.timings.steps, residual=float(sol.residuals[-1]),
                wall_full=wall_full, converged_full=full.converged,
                iterations_full=full.iterations, tol=sol.settings.tol,
                difference=float(np.abs(V - W).max() / (sol.dt * np.abs(W).max())))


def paper_l4_study(names: list[str] | None = None) -> None:
    """Every Table 1 and 2 l = 4 grid solve of the paper run, one process each."""
    rows = []
    for table, method in PAPER_L4:
        if names and f"{table}-{method}" not in names:
            continue
        out = subprocess.run([sys.executable, __file__, "--one-paper", f"{table},{method}"],
                             capture_output=True, text=True, check=True)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(f"  done {rows[-1]['case']}: {rows[-1]['wall']:.1f} s", file=sys.stderr, flush=True)
    head = (f"{'case':<20}{'nodes':>7}{'K':>5}{'iter':>6}{'wall s':>8}{'improve':>9}"
            f"{'evaluate':>9}{'steps':>7}{'conv':>6}{'full s':>8}{'iter':>6}{'ratio':>7}"
            f"{'diff/tol':>9}  Krylov products per evaluation (max)")
    print(head)
    print("-" * len(head))
    for r in rows:
        p = r["products"]
        conv = ("yes" if r["converged"] else "NO") + ("" if r["converged_full"] else "/NO")
        print(f"{r['case']:<20}{r['nodes']:>7}{r['controls']:>5}{r['iterations']:>6}"
              f"{r['wall']:>8.1f}{r['improve']:>9.1f}{r['evaluate']:>9.1f}{r['steps']:>7.1f}"
              f"{conv:>6}{r['wall_full']:>8.1f}{r['iterations_full']:>6}"
              f"{r['wall_full'] / r['wall']:>6.2f}x{r['difference'] / r['tol']:>9.2f}"
              f"  {p} ({max(p) if p else 0})")
    print("wall = hjb.solve with the defaults (warm kernels); full s, iter = the same solve with "
          "control_window=0 (every control in every improvement) in the same process; "
          "ratio = full / default; diff/tol = max|V - V_full| / (dt max|V_full|) / tol. "
          "steps = feet and costs (f and g); improve and evaluate: the policy-iteration phases.")


# ----- cold start: the first solves in a fresh process with an empty numba cache ------------
def run_cold(wait: bool) -> dict:
    """In this process (started with its own NUMBA_CACHE_DIR): the import of ``hjb``, then
    (``wait``) the background compile it started, then the first default solve of a small
    problem and the same solve again (the warm time), as wall and process CPU seconds."""
    from hjb.interpolation import _COMPILE

    out = {"import hjb": _IMPORT}

    def timed(name, fn):
        w, c = time.perf_counter(), time.process_time()
        fn()
        out[name] = (time.perf_counter() - w, time.process_time() - c)

    if wait:
        timed("background compile", _COMPILE.join)
    warm = hjb.testing.linear_quadratic([[0.0, 1.0], [-1.0, -1.0]], [[0.0], [1.0]], np.eye(2),
                                        [[1.0]])
    for name in ("first small solve", "second small solve"):
        timed(name, lambda: hjb.solve(
            warm.f, warm.g, hjb.Grid.uniform([-1, -1], [1, 1], [9, 9]), np.linspace(-1, 1, 5),
            settings=hjb.GridSettings(progress=False)))
    return out


def cold_study() -> None:
    """:func:`run_cold` in fresh processes with an empty numba cache (the first run after an
    install) and with the cache they wrote: the first solve right after the import, and
    after the import's background compile finished (a user's set-up at least that long)."""
    import tempfile

    rows = {}
    for state in ("empty cache", "warm cache"):
        for wait in (False, True):
            with tempfile.TemporaryDirectory() as cache:
                env = dict(os.environ, NUMBA_CACHE_DIR=cache)
                if state == "warm cache":  # a process that wrote the cache first
                    subprocess.run([sys.executable, __file__, "--one-cold", "wait"], env=env,
                                   capture_output=True, text=True, check=True)
                t = time.perf_counter()
                out = subprocess.run([sys.executable, __file__, "--one-cold",
                                      "wait" if wait else "now"], env=env,
                                     capture_output=True, text=True, check=True)
                run = json.loads(out.stdout.strip().splitlines()[-1])
                run["process (wall)"] = (time.perf_counter() - t, np.nan)
                rows[state, wait] = run
    print(f"cold start (load average {os.getloadavg()[0]:.1f}): wall s / CPU s per step; "
          "first solve right after the import, or after its background compile")
    cols = [(state, wait) for state in ("empty cache", "warm cache") for wait in (False, True)]
    print(f"{'step':<22}" + "".join(f"{s.split()[0] + (', after' if w else ', now'):>18}"
                                    for s, w in cols))
    for name in ("import hjb", "background compile", "first small solve", "second small solve",
                 "process (wall)"):
        cells = []
        for key in cols:
            wall, cpu = rows[key].get(name, (np.nan, np.nan))
            cells.append("" if np.isnan(wall) else (f"{wall:8.2f}" if np.isnan(cpu) else
                                                     f"{wall:8.2f} /{cpu:6.2f}"))
        print(f"{name:<22}" + "".join(f"{c:>18}" for c in cells))


# The nested start (``GridSettings(start=...)``): fine 1-D and 2-D grids of linear-quadratic
# problems with an unstable origin and discount 0, against the LQR start in the same run.
NESTED_1D = [(1001, 21), (1001, 301), (10_001, 21), (10_001, 301), (100_001, 301), (1_000_001, 21)]
NESTED_2D = [(129, 41), (257, 41)]
NESTED_LQR_MAX = 66_049  # the LQR start only up to this many nodes (it stalls beyond)
NESTED_LIMIT = 60.0  # time limit of each solve, seconds


def nested_study(quick: bool = False) -> None:
    """Times, steps and errors against x'Px of the nested and the LQR start."""
    from hjb.testing import linear_quadratic

    lq1 = linear_quadratic([[0.5]], [[1.0]], [[1.0]], [[1.0]])
    lq2 = linear_quadratic([[0.5, 1.0], [0.0, -0.5]], [[0.0], [1.0]], np.eye(2), [[1.0]])
    rng = np.random.default_rng(0)
    X1 = np.array([[-0.6], [-0.4], [0.4], [0.6]])
    X2 = rng.uniform(-0.5, 0.5, (50, 2))
    cases = [(lq1, (n,), K, (-3.0, 3.0), X1) for n, K in NESTED_1D[: 3 if quick else None]]
    cases += [(lq2, (n, n), K, (-4.0, 4.0), X2) for n, K in NESTED_2D[: 1 if quick else None]]
    hjb.solve(lq2.f, lq2.g, hjb.Grid.uniform([-1, -1], [1, 1], [9, 9]), np.linspace(-1, 1, 5),
              settings=hjb.GridSettings(progress=False))  # load the numba kernels
    head = (f"{'grid':>10}{'K':>5}  {'start':<6}{'wall s':>8}{'steps':>7}  {'conv':<5}"
            f"{'max rel err':>12}{'mean rel err':>13}{'lqr/nested':>11}")
    print(head)
    print("-" * len(head))
    for lq, shape, K, (a, b), X in cases:
        grid = hjb.Grid.uniform([-1.0] * len(shape), [1.0] * len(shape), shape)
        U = hjb.control_grid((a, b, K))
        walls = {}
        for start in ("auto", "lqr"):
            if start == "lqr" and grid.size > NESTED_LQR_MAX:
                continue
            settings = hjb.GridSettings(progress=False, time_limit=NESTED_LIMIT, start=start)
            t = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", hjb.ConvergenceWarning)
                sol = hjb.solve(lq.f, lq.g, grid, U, settings=settings)
            walls[start] = time.perf_counter() - t
            err = np.abs(sol.value(X) / lq.value(X) - 1)
            ratio = f"{walls['lqr'] / walls['auto']:>10.1f}x" if start == "lqr" else ""
            print(f"{'x'.join(map(str, shape)):>10}{K:>5}  {start:<6}{walls[start]:>8.2f}"
                  f"{sol.iterations:>7}  {'yes' if sol.converged else 'NO':<5}{err.max():>12.2e}"
                  f"{err.mean():>13.2e}{ratio}", flush=True)
    print(f"start 'auto' is the nested start on these grids; each solve has time_limit="
          f"{NESTED_LIMIT:g} s; the error is against x'Px of the ARE at the points of the inner "
          "box (the control set's rounding bounds it from below)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="l = 2, 3 only, 5 s baseline budget")
    parser.add_argument("--study", action="store_true",
                        help="print the measurements behind the defaults instead")
    parser.add_argument("--cases", help="comma-separated case names, e.g. paper-2,manufactured-4")
    parser.add_argument("--budget", type=float, help="baseline time budget per case in seconds")
    parser.add_argument("--memory", action="store_true",
                        help="the memory-lean l = 5 case (13^5 nodes; --quick: 7^5), recompute "
                             "vs stored")
    parser.add_argument("--one", help=argparse.SUPPRESS)  # internal: run one case, print JSON
    parser.add_argument("--one-memory", help=argparse.SUPPRESS)
    parser.add_argument("--paper", nargs="?", const="",
                        help="the paper run's l = 4 grid solves (Table 1 and 2; optionally "
                             "comma-separated table-method names, e.g. 2-POD,1-Ricc): time and "
                             "Krylov products per evaluation")
    parser.add_argument("--one-paper", help=argparse.SUPPRESS)
    parser.add_argument("--kernel", action="store_true",
                        help="the improvement sweep against the measured matmul peak and "
                             "memory bandwidth, 1 and 2 threads, and NumPy")
    parser.add_argument("--cold", action="store_true",
                        help="cold start: the first solve in fresh processes, right after the "
                             "import and after its background compile, with an empty and a "
                             "warm numba cache")
    parser.add_argument("--one-cold", choices=("now", "wait"), help=argparse.SUPPRESS)
    parser.add_argument("--nested", action="store_true",
                        help="the nested (coarse-grid) start against the LQR start on fine 1-D "
                             "and 2-D grids (up to 10^6 nodes)")
    args = parser.parse_args()
    if args.nested:
        nested_study(args.quick)
        return
    if args.one_cold:
        print(json.dumps(run_cold(args.one_cold == "wait")))
        return
    if args.cold:
        cold_study()
        return
    if args.one_paper:
        print(json.dumps(run_paper_l4(*args.one_paper.split(","))))
        return
    if args.kernel:
        kernel_study()
        return
    if args.paper is not None:
        paper_l4_study([n for n in args.paper.split(",") if n])
        return
    if args.one_memory:
        l, nodes, K, storage, out = args.one_memory.split(",")
        print(json.dumps(run_memory_case(int(l), int(nodes), int(K), storage, out)))
        return
    if args.memory:
        memory_study(MEMORY_QUICK_NODES if args.quick else MEMORY_CASE["nodes"])
        return
    budget = args.budget if args.budget is not None else (5.0 if args.quick else 30.0)
    if args.one:
        print(json.dumps(run_case(args.one, budget)))
        return
    if args.study:
        study()
        study_evaluation()
        study_kernel()
        return
    names = args.cases.split(",") if args.cases else (QUICK if args.quick else list(CASES))
    unknown = [c for c in names if c not in CASES]
    if unknown:
        parser.error(f"unknown cases {unknown}; choose from {list(CASES)}")
    rows = []
    for name in names:
        out = subprocess.run([sys.executable, __file__, "--one", name, "--budget", str(budget)],
                             capture_output=True, text=True, check=True)
        rows.append(json.loads(out.stdout.strip().splitlines()[-1]))
        print(f"  done {name}: {rows[-1]['wall']:.2f} s", file=sys.stderr, flush=True)
    print_table(rows)


if __name__ == "__main__":
    main()
