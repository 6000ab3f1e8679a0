"""The Krylov policy evaluation (GMRES, ILU of the multilinear matrix) against a direct sparse solve."""
import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla

import hjb
from hjb.evaluation import gmres, multilinear_ilu
from hjb.testing import manufactured


def _system(shape, beta, *, pinned=None, seed=0):
    # A policy's feet: each node moved by up to half a cell along a smooth field, as in a solve.
    grid = hjb.Grid.uniform([-1.0] * len(shape), [1.0] * len(shape), shape)
    X = grid.nodes()
    rng = np.random.default_rng(seed)
    drift = -X + 0.3 * np.sin(3.0 * X[:, ::-1]) + 0.05 * rng.standard_normal(X.shape)
    Y = grid.clip(X + 0.5 * np.min(grid.spacing) * drift / np.abs(drift).max())
    c = np.sum(X**2, axis=1) * 1e-3 + 1e-4
    fixed = np.array([] if pinned is None else [pinned], dtype=np.int64)
    c[fixed] = 0.0
    P = hjb.Interpolator.on(grid, "cubic").matrix(Y)
    for i in fixed:
        P.data[P.indptr[i]:P.indptr[i + 1]] = 0.0
    A = (sp.identity(grid.size, format="csr") - beta * P).tocsr()
    return grid, Y, c, fixed, A


@pytest.mark.parametrize("shape, beta, pinned", [((9, 9, 9), 0.9995, None), ((9, 9, 9), 1.0, 364),
                                                 ((7, 7, 7, 7), 0.9999, None),
                                                 ((7, 7, 7, 7), 1.0, 1200)])
def test_preconditioned_gmres_agrees_with_a_direct_sparse_solve(shape, beta, pinned):
    grid, Y, c, fixed, A = _system(shape, beta, pinned=pinned)
    V_direct = spla.spsolve(A.tocsc(), c)
    M = multilinear_ilu(grid, Y, beta, fixed, drop_tol=1e-2, fill_factor=3.0)
    assert M is not None
    atol = 1e-12 * np.linalg.norm(c)
    V, products, r = gmres(lambda v: A @ v, c, np.zeros_like(c), atol=atol, restart=60,
                           max_products=2000, precondition=M)
    assert r <= atol
    assert np.abs(V - V_direct).max() <= 1e-10 * np.abs(V_direct).max()
    # the preconditioner is what keeps the products few (beta close to 1)
    assert products < 100


def test_gmres_without_preconditioner_reports_the_true_residual():
    _, _, c, _, A = _system((9, 9), 0.99)
    V, products, r = gmres(lambda v: A @ v, c, np.zeros_like(c), atol=1e-12, restart=10,
                           max_products=5000)
    assert r == pytest.approx(np.linalg.norm(c - A @ V), rel=1e-12)
    assert r <= 1e-12


def test_policy_evaluation_keeps_the_preconditioner_while_it_works():
    import hjb.solver as solver

    p = manufactured(3)
    settings = hjb.GridSettings(progress=False, tol=1e-8)
    a, b = (hjb.solve(p.f, p.g, p.grid(9), p.controls, discount=p.discount,
                      settings=settings.replace(evaluation=e)) for e in ("direct", "krylov"))
    assert a.converged and b.converged
    assert np.abs(a.values - b.values).max() <= 10 * settings.tol * b.dt * np.abs(a.values).max()
    assert solver.REBUILD_PRODUCTS < solver.MAX_PRODUCTS


def test_gmres_gives_up_early_when_restarted_gmres_stagnates(monkeypatch):
    # GMRES(5) on I - beta P with beta = 1 - 1e-5 and no preconditioner: each cycle gains
    # less than the last; without the stagnation test it runs on and still does not gain
    # the factor 10 that policy evaluation asks for.
    import hjb.evaluation as evaluation

    _, _, c, _, A = _system((30, 30), 0.99999)
    atol = 1e-12 * np.linalg.norm(c)
    V, products, r = gmres(lambda v: A @ v, c, np.zeros_like(c), atol=atol, restart=5,
                           max_products=20000)
    assert products <= 6 * (evaluation.STAGNATION_CYCLES + 2)
    assert r == pytest.approx(np.linalg.norm(c - A @ V), rel=1e-12)
    monkeypatch.setattr(evaluation, "STAGNATION_CYCLES", 10**9)
    _, more, r_more = gmres(lambda v: A @ v, c, np.zeros_like(c), atol=atol, restart=5,
                            max_products=20000)
    assert more > products and r_more > 0.1 * np.linalg.norm(c)


def test_krylov_evaluation_runs_on_one_blas_thread(monkeypatch):
    # OpenBLAS's threads spin on after GMRES's level-2 products and slowed the improvement
    # sweeps' kernel threads; the evaluation holds BLAS to one thread, whatever the caller's.
    from threadpoolctl import threadpool_info, threadpool_limits

    import hjb.solver as solver

    seen = []

    def recording(*args, **kwargs):
        seen.append(max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"))
        return gmres(*args, **kwargs)

    monkeypatch.setattr(solver, "gmres", recording)
    p = manufactured(3)
    with threadpool_limits(limits=2, user_api="blas"):  # the tests run with one (conftest)
        sol = hjb.solve(p.f, p.g, p.grid(9), p.controls, discount=p.discount,
                        settings=hjb.GridSettings(progress=False, evaluation="krylov"))
        after = max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")
    assert sol.converged and seen and set(seen) == {1}
    assert after == 2  # the caller's setting is restored


@pytest.mark.parametrize("scheme", ["heun", "euler"])
def test_policy_feet_are_bitwise_the_feet_of_the_steps(scheme):
    from hjb.stepping import policy_feet, step_block

    p = manufactured(3)
    grid = p.grid(7)
    X = grid.nodes()
    lo, hi = np.array(grid.lo), np.array(grid.hi)
    feet, _, outside = step_block(p.f, p.g, X, p.controls, lo, hi, dt=0.3, beta=0.9,
                                  scheme=scheme)
    assert outside > 0  # the projection matters
    k = np.random.default_rng(0).integers(0, len(p.controls), X.shape[0])
    Y = policy_feet(p.f, X, p.controls[k], lo, hi, dt=0.3, scheme=scheme)
    np.testing.assert_array_equal(Y, feet[np.arange(X.shape[0]), k])


def test_the_preconditioner_factored_during_the_steps_gives_the_same_values(monkeypatch):
    # workers=2 factors the first evaluation's ILU on a thread beside the steps phase,
    # workers=1 in the evaluation: bitwise the same solve.
    import hjb.solver as solver

    used = []
    original = solver._Ahead.preconditioner

    def recording(self, Y):
        out = original(self, Y)
        used.append(out is not None)
        return out

    monkeypatch.setattr(solver._Ahead, "preconditioner", recording)
    p = manufactured(3)
    settings = hjb.GridSettings(progress=False, evaluation="krylov")
    a, b = (hjb.solve(p.f, p.g, p.grid(9), p.controls, discount=p.discount,
                      settings=settings.replace(workers=w)) for w in (1, 2))
    assert used == [True]  # once, by the workers=2 solve
    assert a.converged and b.converged and a.iterations == b.iterations
    np.testing.assert_array_equal(a.values, b.values)
    np.testing.assert_array_equal(a.policy, b.policy)
    assert a.details.krylov_products == b.details.krylov_products


def test_a_preconditioner_factored_for_other_feet_is_not_used():
    import hjb.solver as solver

    p = manufactured(2)
    grid = p.grid(9)
    X = grid.nodes()
    policy = np.zeros(X.shape[0], dtype=np.int64)
    ahead = solver._factor_ahead(p.f, grid, X, p.controls, policy, dt=0.05, scheme="heun",
                                 beta=0.99, pinned=None)
    assert ahead.preconditioner(ahead.feet.copy()) is not None
    other = ahead.feet.copy()
    other[3, 0] = np.nextafter(other[3, 0], np.inf)
    assert ahead.preconditioner(other) is None


def test_policy_feet_checks_its_arguments():
    from hjb.stepping import policy_feet

    p = manufactured(2)
    X, U = np.zeros((3, 2)), np.zeros((3, 1))
    with pytest.raises(ValueError, match="scheme must be one of"):
        policy_feet(p.f, X, U, p.lo, p.hi, dt=0.1, scheme="rk4")
    with pytest.raises(ValueError, match=r"shapes \(3, 2\) and \(2, 1\)"):
        policy_feet(p.f, X, U[:2], p.lo, p.hi, dt=0.1, scheme="heun")
