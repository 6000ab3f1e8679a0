"""Open-loop optima with Ipopt against LQR oracles."""
import numpy as np
import pytest
import scipy.linalg

import problems as pr
from workbench.openloop import open_loop_optimum


@pytest.fixture(scope="module")
def small():
    # linear example on a coarse mesh, effectively unbounded controls, a discount for decay
    return pr.advection_diffusion(n=15, discount=0.5, control_bounds=(-100.0, 100.0))


def _lqr_gain(p):
    lin = p.linearize()
    A = lin.A - 0.5 * p.discount * np.eye(p.n)
    P = scipy.linalg.solve_continuous_are(A, lin.B, lin.Q, lin.R)
    return P, np.linalg.solve(lin.R, lin.B.T @ P)


def test_open_loop_approaches_lqr_value(small):
    P, K = _lqr_gain(small)
    x0 = 0.2 * small.linearize().B[:, 0]
    T, intervals = 6.0, 120
    lqr = pr.simulate(small, x0, T, feedback=lambda y: -K @ y, method="radau", dt=T / intervals / 5)
    res = open_loop_optimum(small, x0, T, intervals=intervals, initial_guess=lqr, dt=T / intervals / 5)
    assert res.success, res.message
    assert res.iterations > 0 and res.u.shape == (intervals, 1) and res.t.shape == (intervals + 1,)
    # the re-simulated cost agrees with Ipopt's quadrature
    assert res.cost == pytest.approx(res.objective, rel=2e-3)
    # x'Px is the infinite-horizon optimum over continuous controls: the piecewise-constant
    # finite-horizon optimum lies within the control-discretization error of it
    exact = x0 @ P @ x0
    assert res.objective == pytest.approx(exact, rel=5e-3)  # measured 2.5e-3
    # and no feedback held on the same intervals beats it
    held = pr.simulate(small, x0, T, feedback=lambda y: -K @ y, method="radau", dt=T / intervals / 5, hold=T / intervals)
    assert res.cost <= held.cost * (1 + 1e-3)


def test_open_loop_respects_bounds():
    p = pr.advection_diffusion(n=15, control_bounds=(-0.5, 0.5))
    x0 = 0.2 * p.linearize().B[:, 0]
    res = open_loop_optimum(p, x0, 2.0, intervals=20)
    assert res.success
    assert np.all(np.abs(res.u) <= 0.5 + 1e-7)
    assert np.isclose(np.abs(res.u).max(), 0.5, atol=1e-6)  # saturates at first


def test_open_loop_bad_input(small):
    with pytest.raises(ValueError, match=r"x0 must have shape \(15,\)"):
        open_loop_optimum(small, np.zeros(3))
    with pytest.raises(ValueError, match="intervals=0"):
        open_loop_optimum(small, np.zeros(15), intervals=0)
    with pytest.raises(ValueError, match=r"hessian must be one of \['limited-memory', 'exact'\]"):
        open_loop_optimum(small, np.zeros(15), hessian="bfgs")
