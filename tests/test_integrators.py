"""Fast CasADi calls and the persistent Radau IIA stepper."""
import casadi as ca
import numpy as np
import pytest
import scipy.linalg
import scipy.sparse

import problems
from problems.integrators import FastCall, HeldRadau, SparseJacobian


def test_fast_call_matches_casadi_and_fills_structural_zeros():
    x = ca.SX.sym("x", 4)
    y = ca.SX.sym("y", 2)
    out = ca.SX(4, 1)
    out[0], out[2] = x[0] * y[1], ca.sin(x[3])
    fn = ca.Function("f", [x, y], [out])
    assert fn.nnz_out(0) < 4  # structural zeros
    call = FastCall(fn)
    rng = np.random.default_rng(0)
    for _ in range(3):
        a, b = rng.standard_normal(4), rng.standard_normal(2)
        np.testing.assert_array_equal(call(a, b), np.asarray(fn(a, b)).ravel())


def test_sparse_jacobian_keeps_the_pattern():
    p = problems.heat_2d(n=12)
    y, u = p.initial_states["bump"], np.array([0.3])
    J = SparseJacobian(p.functions.f_y, dense=False)(y, u)
    ref = p.functions.f_y(y, u)
    assert scipy.sparse.issparse(J) and J.nnz == ref.nnz() < p.n**2 / 10
    np.testing.assert_array_equal(J.toarray(), ref.full())
    np.testing.assert_array_equal(SparseJacobian(p.functions.f_y, dense=True)(y, u), ref.full())


def test_held_radau_reuses_one_factorization_for_a_steady_step():
    # a linear problem held over equal intervals: the step settles, the LU is kept
    p = problems.advection_diffusion()
    R = HeldRadau(p.functions, p.n, p.m, rtol=1e-6, atol=1e-9)
    steps = set()
    factor = R._factor
    R._factor = lambda h: steps.add(h) or factor(h)
    y = p.initial_states["figure"]
    lin = p.linearize()
    tau = 0.05
    for k in range(40):
        u = np.array([0.5 * np.sin(k * tau)])
        Y, status, _ = R.advance(y, u, tau, np.array([tau / 2, tau]), t0=k * tau)
        assert status == 0
        M = scipy.linalg.expm(np.block([[lin.A, lin.B], [np.zeros((1, p.n + 1))]]) * tau)
        exact = M[: p.n, : p.n] @ y + M[: p.n, p.n:] @ u
        assert np.abs(Y[-1] - exact).max() / (1e-9 + 1e-6 * np.abs(exact).max()) < 5
        y = Y[-1]
    assert R.njev == 1  # f_y is constant: never renewed
    # each step size tau / 2^j used is factored once (real + complex), then reused
    assert R.nlu == 2 * len(steps) and len(steps) < 16 < R.nsteps


def test_held_radau_reports_failure_instead_of_numbers():
    w, u = ca.SX.sym("w"), ca.SX.sym("u")
    p = problems.Problem(state=w, control=u, rhs=w**2 + u, cost=w**2)
    R = HeldRadau(p.functions, 1, 1, rtol=1e-8, atol=1e-10)
    Y, status, message = R.advance(np.array([1.0]), np.array([0.0]), 2.0, np.array([0.5, 2.0]))
    assert status == -1 and "step size fell below" in message
    assert Y[0, 0] == pytest.approx(2.0, rel=1e-6)  # w(0.5) = 1 / (1 - 0.5) before the blow-up
    assert np.isnan(Y[1, 0])


def test_held_radau_takes_exact_steps_without_dividing_by_zero():
    # x' = u with a constant control: every Radau step is exact (error estimate 0); the step
    # size grows by the capped factor instead of 0 ** -0.25 raising ZeroDivisionError.
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    p = problems.Problem(state=x, control=u, rhs=u, cost=x**2, discount=0.0, control_bounds=(-1.0, 1.0),
                   name="integrator")
    tr = problems.simulate(p, np.zeros(1), 4.0, control=lambda t: np.ones(1), method="radau", dt=0.05,
                     hold=0.1)
    assert tr.success
    np.testing.assert_allclose(tr.y[:, 0], tr.t, atol=1e-12)
    np.testing.assert_allclose(tr.cost, 4.0**3 / 3, rtol=1e-3)  # trapezoidal rule of t^2
