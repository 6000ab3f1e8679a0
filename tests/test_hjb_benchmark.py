"""The HJB benchmark's baseline solves the same scheme as hjb.solve (so its speed-up is fair)."""
import importlib.util
from pathlib import Path

import numpy as np

import hjb

_PATH = Path(__file__).resolve().parents[1] / "benchmarks" / "bench_hjb.py"
_spec = importlib.util.spec_from_file_location("bench_hjb", _PATH)
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def test_baseline_is_the_papers_value_iteration():
    case = bench.build_case("paper-2")
    grid = hjb.Grid.uniform(case["lo"], case["hi"], [11, 11])
    dt = 0.01
    ref = hjb.solve(case["f"], case["g"], grid, case["controls"], discount=0.0,
                    settings=hjb.GridSettings(dt=dt, method="value", interpolation="linear", scheme="euler", tol=1e-8, progress=False))
    V, sweeps, _, converged, _, _ = bench.baseline_value_iteration(
        case["f"], case["g"], grid, case["controls"], discount=0.0, dt=dt, tol=1e-8,
        budget=60.0, pinned=grid.node_index([0.0, 0.0]))
    assert converged and ref.converged
    assert sweeps == ref.iterations
    np.testing.assert_allclose(V, ref.values.ravel(), rtol=1e-10, atol=1e-14)


def test_paper_case_exact_values_solve_the_reduced_riccati_equation():
    import problems
    import reduction

    case = bench.build_case("paper-3")
    assert case["Z"].shape == (50, 3) and np.all(case["exact"] > 0)
    p = problems.advection_diffusion()
    lin = p.linearize()
    basis = reduction.riccati_basis(p, 3)
    V, W = basis.V, basis.W
    Al, Bl, Ql, R = W.T @ lin.A @ V, W.T @ lin.B, V.T @ lin.Q @ V, lin.R
    # the exact values are z' P_l z with P_l solving the reduced ARE (discount 0)
    Pl = reduction.reduced_lqr(p, basis).P
    residual = Al.T @ Pl + Pl @ Al - Pl @ Bl @ np.linalg.solve(R, Bl.T @ Pl) + Ql
    assert np.abs(residual).max() < 1e-10 * np.abs(Ql).max()
    np.testing.assert_allclose(case["exact"], np.einsum("ni,ij,nj->n", case["Z"], Pl, case["Z"]), rtol=1e-12)
    X = np.random.default_rng(5).uniform(-1, 1, (4, 3))
    U = np.random.default_rng(6).uniform(-2, 2, (4, 1))
    np.testing.assert_allclose(case["f"](X, U), X @ Al.T + U @ Bl.T, atol=1e-10 * np.abs(Al).max())
    # Test vectors z = W'x with |x|_inf <= 0.2 lie in the box [-0.2 |w_i|_1, 0.2 |w_i|_1].
    assert np.all(np.abs(case["Z"]) <= case["hi"])


def test_manufactured_case_points_are_in_the_inner_half():
    case = bench.build_case("manufactured-4")
    assert np.all(np.abs(case["Z"]) <= 0.5 * case["hi"])
