"""Projection time and evaluation rate at n = 10^4: exact polynomial path and DEIM.

The 2-D showcase ``problems.reaction_diffusion_2d(n=100)`` (10^4 states) with an orthonormal
POD basis (l = 4) of a cheap semi-implicit simulation (patch initial state, ``u = 3 sin 2t``):

1. ``reduction.project`` time for the cubic reaction (exact polynomial path) and the
   ``exp`` reaction (affine part exact, ``mu (exp(w) - 1 - w)`` by Q-DEIM), against the plain
   CasADi projection ``structure='casadi'`` (symbolic lift, no analysis) and, unless
   ``--quick``, the former detection (``reduction.polynomial_form`` on the lifted
   ``W' f(V y_l, u)``) in the same run;
2. points/s of the reduced f for DEIM (default rank and two smaller ones) against CasADi's
   ``Function.map`` of the lifted f (``structure='casadi'``) and NumPy lift-evaluate-project
   ``W' f(V z, u)`` (scipy.sparse Laplacian), each with its max relative error against the
   exact projection at the same random points of the DEIM box (for DEIM: independent of
   the points DEIM was trained and tested on).

Targets (2 cores): ``project`` <= 10 s for both reactions; DEIM f >= 1e6 points/s at l = 4
with relative error <= 1e-3. Rates are the best of 5 runs (3 for the slow baselines).

Run: ``PYTHONPATH=. python benchmarks/bench_deim.py [--points 200000] [--quick]``
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import casadi as ca  # noqa: E402
import numpy as np  # noqa: E402
import problems  # noqa: E402
import scipy.sparse as sp  # noqa: E402
import scipy.sparse.linalg as spla  # noqa: E402

import reduction  # noqa: E402

NU, MU = 0.05, 0.5  # the defaults of problems.reaction_diffusion_2d


def best_rate(fn, *args, points: int, repeats: int = 5) -> float:
    """Points per second of ``fn(*args)``, best of ``repeats``."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - t)
    return points / min(times)


def operators(p: problems.Problem):
    """Sparse Laplacian, actuator and reaction of the showcase as NumPy objects."""
    L = sp.csr_matrix(p.mesh.laplacian().sparse())
    b = p.mesh.indicator((0.2, 0.4), (0.2, 0.4))
    return L, b


def snapshots(p: problems.Problem, reaction, *, T: float = 4.0, dt: float = 0.02) -> np.ndarray:
    """States of a semi-implicit Euler run ``(I - dt nu L) y+ = y + dt (r(y) + b u)``; (K, n)."""
    L, b = operators(p)
    lu = spla.splu(sp.csc_matrix(sp.identity(p.n) - dt * NU * L))
    y = p.initial_states["patch"].copy()
    out = [y]
    for k in range(int(round(T / dt))):
        y = lu.solve(y + dt * (reaction(y) + b * 3.0 * np.sin(2.0 * k * dt)))
        out.append(y)
    return np.array(out)


def numpy_baseline(p: problems.Problem, basis: reduction.Basis, reaction, *, block: int = 500):
    """Lift-evaluate-project ``W' f(V z, u)`` with a scipy.sparse Laplacian, in blocks."""
    L, b = operators(p)
    V, W = basis.V, basis.W
    nuL = sp.csr_matrix(NU * L)

    def f(X, U):
        out = np.empty((W.shape[1], X.shape[0]))
        for s in range(0, X.shape[0], block):
            Y = V @ X[s : s + block].T  # states as columns (n, B)
            out[:, s : s + block] = W.T @ (nuL @ Y + reaction(Y) + b[:, None] * U[s : s + block].T)
        return out.T

    return f


def legacy_project_time(p: problems.Problem, basis: reduction.Basis) -> float:
    """The former detection: polynomial_form on the lifted reduced expressions."""
    t = time.perf_counter()
    yl, u = ca.SX.sym("y", basis.rank), ca.SX.sym("u", p.m)
    lifted = ca.DM(basis.V) @ yl
    xi = ca.vertcat(yl, u)
    reduction.polynomial_form(ca.DM(basis.W.T) @ p.functions.f(lifted, u), xi)
    reduction.polynomial_form(p.functions.g(lifted, u), xi)
    reduction.polynomial_form(p.functions.h(lifted), yl)
    return time.perf_counter() - t


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=200_000)
    parser.add_argument("--rank", type=int, default=4)
    parser.add_argument("--quick", action="store_true", help="skip the former detection (about 1 min)")
    args = parser.parse_args()
    N, l = args.points, args.rank
    reactions = {"cubic": lambda y: MU * y - y * y * y, "exp": lambda y: MU * np.expm1(y)}

    print(f"reaction_diffusion_2d(n=100): n = 10^4 states, POD basis l = {l}; timings on a "
          f"shared 2-core machine\n")
    print(f"{'project':10s}{'structure':>11s}{'time [s]':>10s}{'casadi [s]':>12s}{'ratio':>7s}"
          f"{'former [s]':>12s}{'target':>9s}{'met':>5s}")
    models, setups = {}, {}
    for name, r in reactions.items():
        t = time.perf_counter()
        p = problems.reaction_diffusion_2d(n=100, reaction=name)
        t_problem = time.perf_counter() - t
        basis = reduction.pod_from_snapshots(snapshots(p, r), l)
        t = time.perf_counter()
        model = reduction.project(p, basis)
        t_project = time.perf_counter() - t
        t = time.perf_counter()
        fallback = reduction.project(p, basis, structure="casadi")
        t_casadi = time.perf_counter() - t
        former = float("nan") if args.quick else legacy_project_time(p, basis)
        print(f"{name:10s}{model.structure:>11s}{t_project:10.2f}{t_casadi:12.2f}"
              f"{t_project / t_casadi:7.2f}{former:12.1f}{'<= 10':>9s}"
              f"{'yes' if t_project <= 10 else 'NO':>5s}")
        models[name], setups[name] = model, (p, basis, fallback, t_problem)
    print("(time: project with the row-wise analysis (+ DEIM); casadi: structure='casadi'; "
          "former: the previous polynomial detection alone, on the lifted expression; "
          f"building the problem itself: {setups['cubic'][3]:.1f} s / {setups['exp'][3]:.1f} s)")

    for name in ("exp", "cubic"):
        p, basis, fallback, _ = setups[name]
        model = models[name]
        baseline = numpy_baseline(p, basis, reactions[name])
        box = model.deim.box if model.deim is not None else models["exp"].deim.box
        rng = np.random.default_rng(0)
        X = rng.uniform(box[0], box[1], (N, l))
        U = rng.uniform(-5.0, 5.0, (N, 1))
        n_check = 200
        ref = p.f(basis.lift(X[:n_check]), U[:n_check]) @ basis.W  # exact projection (CasADi)
        scale = np.linalg.norm(ref, axis=1).max()

        def err(F):
            return np.linalg.norm(F[:n_check] - ref, axis=1).max() / scale

        rows = []
        candidates = [("default", model)]
        if name == "exp":
            for m in (20, 10):
                candidates.append((f"rank {m}", reduction.project(p, basis, deim_rank=m)))
        for label, mdl in candidates:
            kind = "deim" if mdl.deim is not None else mdl.structure
            rank = mdl.deim.rank if mdl.deim is not None else "-"
            rows.append((f"{kind} ({label})", rank, best_rate(mdl.f, X, U, points=N), err(mdl.f(X[:n_check], U[:n_check])), mdl))
        n_slow = min(N, 20_000)
        rows.append(("numpy lift-eval-project", "-", best_rate(baseline, X[:n_slow], U[:n_slow], points=n_slow, repeats=3),
                     err(baseline(X[:n_check], U[:n_check])), None))
        n_cas = min(N, 5_000)
        rows.append(("casadi map (lifted)", "-", best_rate(fallback.f, X[:n_cas], U[:n_cas], points=n_cas, repeats=3),
                     err(fallback.f(X[:n_check], U[:n_check])), None))
        r_np, r_cas = rows[-2][2], rows[-1][2]
        print(f"\nreduced f(X, U), {name} reaction, l = {l}, {N} points (baselines on fewer)")
        print(f"{'evaluation':28s}{'m':>4s}{'points/s':>11s}{'vs numpy':>10s}{'vs casadi':>11s}"
              f"{'rel. error':>12s}{'bound':>10s}{'test err':>10s}")
        for label, rank, rate, e, mdl in rows:
            bound = f"{mdl.deim.error_bound:10.1e}" if mdl is not None and mdl.deim is not None else f"{'':10s}"
            test = f"{mdl.deim.reduced_error:10.1e}" if mdl is not None and mdl.deim is not None else f"{'':10s}"
            print(f"{label:28s}{rank!s:>4s}{rate:11.3g}{rate / r_np:10.1f}{rate / r_cas:11.1f}{e:12.1e}{bound}{test}")
        print("(rel. error: max |F - F_exact| / max |F_exact| at 200 of these points, F_exact = W'f(V z, u)"
              " by CasADi; bound: model.deim.error_bound, the DEIM bound on N relative to its largest"
              " snapshot; test err: model.deim.reduced_error, measured by project on its own 64 points)")
        if name == "exp":
            d = model.deim
            print(f"DEIM (default): rank {d.rank} ({d.deim.method}), {d.inputs.size} of {p.n} states "
                  f"read, {d.samples} snapshots from the {d.source}; bound = |(P'U)^-1| s_(m+1) / "
                  f"max |N_j| = {d.deim.bound_factor:.1f} x {d.deim.tail / d.deim.values[0]:.1e} s_1-relative; "
                  f"term error on {d.test_points} test points {d.term_error:.1e}")
            rate, e = rows[0][2], rows[0][3]
            print(f"target: DEIM f >= 1e6 points/s: {rate:.3g} ({'met' if rate >= 1e6 else 'NOT met'}); "
                  f"relative error <= 1e-3: {e:.1e} ({'met' if e <= 1e-3 else 'NOT met'})")


if __name__ == "__main__":
    main()
