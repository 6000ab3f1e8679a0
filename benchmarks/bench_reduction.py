"""Evaluation rate of reduced models (points per second), against plain NumPy baselines.

The HJB stage evaluates the reduced ``f(X, U)`` and ``g(X, U)`` at every grid node for every
control. :func:`reduction.project` turns the reduced Burgers model into an exact quadratic
polynomial in ``(y_l, u)`` (coefficients computed once); the baselines lift, evaluate the full
model with NumPy matrices and project: ``W' f(V y, u)`` (dense and ``scipy.sparse``). The
CasADi fallback (``structure='casadi'``, for non-polynomial problems) is timed too.
Each rate is the best of 5 runs on the same random points in this process.

Run: ``PYTHONPATH=. python benchmarks/bench_reduction.py [--points 200000] [--rank 4]``
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import problems
import scipy.sparse as sp

import reduction


def best_rate(fn, *args, points: int, repeats: int = 5) -> float:
    """Points per second of ``fn(*args)``, best of ``repeats``."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn(*args)
        times.append(time.perf_counter() - t)
    return points / min(times)


def burgers_baselines(p: problems.Problem, basis: reduction.Basis, *, nu=0.2, coefficient=5.0):
    """Lift-evaluate-project ``W' f(V y, u)`` with dense and sparse NumPy matrices.

    ``f(y, u) = nu D2 y - coefficient (D_c (y*y)) / 2 + b u``, the conservative stencil of
    ``problems.burgers`` (checked against it in :func:`main`).
    """
    mesh = p.mesh
    D2 = mesh.second_derivative().sparse()
    Dc = mesh.first_derivative(scheme="central").sparse()
    b = mesh.indicator(-0.7, -0.5)
    V, W = basis.V, basis.W
    L_s, N_s = sp.csc_matrix((nu * D2).T), sp.csc_matrix((-0.5 * coefficient * Dc).T)
    L_d, N_d = L_s.toarray(), N_s.toarray()

    def dense(X, U):
        Y = X @ V.T
        return (Y @ L_d + (Y * Y) @ N_d + U * b) @ W

    def sparse(X, U):
        Y = X @ V.T
        return (np.asarray(Y @ L_s) + np.asarray((Y * Y) @ N_s) + U * b) @ W

    return dense, sparse


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--points", type=int, default=200_000)
    parser.add_argument("--rank", type=int, default=4)
    args = parser.parse_args()
    N, l = args.points, args.rank

    p = problems.burgers()
    t = time.perf_counter()
    basis = reduction.pod(p, l)
    t_basis = time.perf_counter() - t
    t = time.perf_counter()
    model = reduction.project(p, basis)
    t_project = time.perf_counter() - t
    fallback = reduction.project(p, basis, structure="casadi")
    dense, sparse = burgers_baselines(p, basis)

    rng = np.random.default_rng(0)
    X = 0.3 * rng.standard_normal((N, l))
    U = rng.uniform(-5.0, 5.0, (N, 1))
    ref = p.f(basis.lift(X[:100]), U[:100]) @ basis.W
    scale = np.abs(ref).max()
    checks = {
        "polynomial": np.abs(model.f(X[:100], U[:100]) - ref).max() / scale,
        "numpy dense": np.abs(dense(X[:100], U[:100]) - ref).max() / scale,
        "numpy sparse": np.abs(sparse(X[:100], U[:100]) - ref).max() / scale,
        "casadi map": np.abs(fallback.f(X[:100], U[:100]) - ref).max() / scale,
    }
    n_cas = min(N, 50_000)
    rates = {
        "polynomial": best_rate(model.f, X, U, points=N),
        "numpy dense": best_rate(dense, X, U, points=N),
        "numpy sparse": best_rate(sparse, X, U, points=N),
        "casadi map": best_rate(fallback.f, X[:n_cas], U[:n_cas], points=n_cas, repeats=3),
    }
    poly = model.polynomials[0]
    print(f"reduced Burgers, n = {p.n}, l = {l} (POD basis {t_basis:.2f} s, projection with "
          f"polynomial detection {t_project:.2f} s)")
    print(f"f is a polynomial of degree {model.degrees[0]} in (y_l, u) with {poly.terms} "
          f"monomials; g of degree {model.degrees[1]}")
    print(f"\n{'f(X, U) evaluation':22s}{'points/s':>12s}{'vs dense':>10s}{'vs sparse':>11s}"
          f"{'max rel. error':>16s}")
    for name, r in rates.items():
        print(f"{name:22s}{r:12.3g}{r / rates['numpy dense']:10.1f}{r / rates['numpy sparse']:11.1f}"
              f"{checks[name]:16.1e}")
    g_rate = best_rate(model.g, X, U, points=N)
    print(f"\ng(X, U) polynomial: {g_rate:.3g} points/s")
    print(f"speed-up of the polynomial f over the NumPy lift-evaluate-project baseline: "
          f"{rates['polynomial'] / rates['numpy dense']:.1f}x (dense), "
          f"{rates['polynomial'] / rates['numpy sparse']:.1f}x (sparse)")


if __name__ == "__main__":
    main()
