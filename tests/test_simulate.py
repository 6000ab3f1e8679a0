"""Simulation, discounted cost, stability check and the adjoint."""
import warnings

import numpy as np
import pytest

import problems as pr


@pytest.fixture(scope="module")
def advdiff():
    return pr.advection_diffusion()


@pytest.fixture(scope="module")
def burgers():
    return pr.burgers()


def test_trajectory_layout(advdiff):
    tr = pr.simulate(advdiff, advdiff.initial_states["figure"], 0.1, control=np.sin, dt=1e-3)
    assert tr.t.shape == (101,) and tr.y.shape == (101, 61) and tr.u.shape == (101, 1)
    assert tr.z.shape == (101, 1) and tr.running_cost.shape == (101,)
    assert tr.success and tr.method == "euler"
    np.testing.assert_allclose(tr.u[:, 0], np.sin(tr.t))
    lin = advdiff.linearize()
    np.testing.assert_allclose(tr.z, tr.y @ lin.C.T, atol=1e-14)
    np.testing.assert_allclose(tr.running_cost, 20 * tr.z[:, 0] ** 2 + 0.1 * tr.u[:, 0] ** 2, rtol=1e-12)


def test_discounted_cost_trapezoid_exact_for_linear_integrand():
    t = np.linspace(0, 2, 11)
    # trapezoid on exp(-t) * exp(t) = 1 is exact
    assert pr.discounted_cost(t, np.exp(t), 1.0) == pytest.approx(2.0, rel=1e-14)


def test_linear_simulation_matches_matrix_exponential(advdiff):
    # Uncontrolled linear system: y(T) = expm(A T) x0; Radau to its tolerance.
    import scipy.linalg

    x0 = advdiff.initial_states["figure"]
    tr = pr.simulate(advdiff, x0, 0.5, method="radau", dt=0.05, rtol=1e-10, atol=1e-12)
    exact = scipy.linalg.expm(advdiff.linearize().A * 0.5) @ x0
    assert np.abs(tr.y[-1] - exact).max() < 1e-8 * np.abs(x0).max()


def test_euler_is_first_order(burgers):
    # Explicit Euler against Radau (rtol 1e-10): fitted slope of the final-time error is 1.
    x0 = burgers.initial_states["x02"]
    T = 0.4
    ref = pr.simulate(burgers, x0, T, control=np.sin, method="radau", dt=0.02, rtol=1e-11, atol=1e-13)
    dts = np.array([2e-3, 1e-3, 5e-4, 2.5e-4])
    errs = [np.abs(pr.simulate(burgers, x0, T, control=np.sin, dt=dt).y[-1] - ref.y[-1]).max() for dt in dts]
    slope = np.polyfit(np.log(dts), np.log(errs), 1)[0]
    assert slope == pytest.approx(1.0, abs=0.1)


def test_radau_and_bdf_agree_with_fine_euler(burgers):
    x0 = burgers.initial_states["x01"]
    K = -np.ones((1, 61))  # a crude continuous feedback
    costs = [
        pr.simulate(burgers, x0, 1.0, feedback=lambda y: 0.5 * K @ y, method=m, dt=1e-2 if m != "euler" else 1e-4).cost
        for m in ("radau", "bdf", "euler")
    ]
    assert costs[1] == pytest.approx(costs[0], rel=1e-5)
    assert costs[2] == pytest.approx(costs[0], rel=1e-3)


def test_zero_order_hold(advdiff):
    x0 = advdiff.initial_states["figure"]
    # A hold over each output interval with a constant-in-time feedback reproduces exact ZOH:
    # with u held, y(t_{k+1}) = expm(A dt) y_k + int_0^dt expm(A s) ds B u_k.
    import scipy.linalg

    lin = advdiff.linearize()
    dt = 0.05
    fb = lambda y: np.array([-(lin.C @ y)[0] * 5.0])
    tr = pr.simulate(advdiff, x0, 0.3, feedback=fb, method="radau", dt=dt, hold=dt, rtol=1e-10, atol=1e-12)
    n = lin.n
    M = scipy.linalg.expm(np.block([[lin.A, lin.B], [np.zeros((1, n + 1))]]) * dt)
    Ad, Bd = M[:n, :n], M[:n, n:]
    y = x0.copy()
    for k in range(len(tr.t) - 1):
        np.testing.assert_allclose(tr.u[k], fb(tr.y[k]))
        y = Ad @ y + Bd @ fb(y)
        assert np.abs(tr.y[k + 1] - y).max() < 1e-8
    with pytest.raises(ValueError, match="hold=0.07 must be a positive multiple of dt=0.05"):
        pr.simulate(advdiff, x0, 0.3, feedback=fb, method="radau", dt=dt, hold=0.07)


def test_euler_step_beyond_stability_limit_raises(advdiff):
    limit = pr.euler_stability_limit(advdiff.linearize().A)
    assert 2.0e-3 < limit < 2.5e-3  # PAPER.md: about 2.5e-3 for n = 61
    x0 = advdiff.initial_states["figure"]
    with pytest.raises(ValueError, match=r"dt=0.003 exceeds explicit Euler's stability limit 0.00225"):
        pr.simulate(advdiff, x0, 1.0, dt=3e-3)
    with pytest.warns(pr.StabilityWarning, match="within 5 %"):
        pr.simulate(advdiff, x0, 0.01, dt=0.97 * limit)


def test_unchecked_euler_blowup_never_returns_nans(advdiff):
    x0 = advdiff.initial_states["figure"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with pytest.raises(FloatingPointError, match="non-finite states"):
            pr.simulate(advdiff, x0, 50.0, dt=1e-2, check_stability=False)


def test_stability_limit_of_diagonal():
    # eigenvalues -1 and -4: limits 2 and 0.5
    assert pr.euler_stability_limit(np.diag([-1.0, -4.0])) == pytest.approx(0.5)
    assert pr.euler_stability_limit(np.diag([1.0, 2.0])) == np.inf


def test_simulate_bad_input(advdiff):
    x0 = advdiff.initial_states["figure"]
    with pytest.raises(ValueError, match=r"method must be one of \['euler', 'radau', 'bdf'\]"):
        pr.simulate(advdiff, x0, 1.0, method="rk4")
    with pytest.raises(ValueError, match=r"x0 must have shape \(61,\)"):
        pr.simulate(advdiff, x0[:10], 1.0)
    with pytest.raises(ValueError, match="either control"):
        pr.simulate(advdiff, x0, 1.0, control=np.sin, feedback=lambda y: 0.0)
    with pytest.raises(ValueError, match=r"feedback must return shape \(1,\)"):
        pr.simulate(advdiff, x0, 0.01, feedback=lambda y: np.zeros(3))
    with pytest.raises(ValueError, match="T=-1.0"):
        pr.simulate(advdiff, x0, -1.0)


@pytest.mark.parametrize("make", [pr.burgers, pr.allen_cahn])
def test_adjoint_gradient_matches_finite_differences(make):
    # Nonlinear, discounted: the discrete adjoint is the exact gradient of the Euler cost.
    p = make()
    x0 = next(iter(p.initial_states.values()))
    kw = dict(control=lambda t: np.array([np.sin(3 * t)]), dt=1e-3)
    T = 0.5
    tr = pr.simulate(p, x0, T, **kw)
    grad = pr.adjoint(p, tr).gradient
    rng = np.random.default_rng(3)
    for _ in range(3):
        d = rng.standard_normal(p.n)
        eps = 1e-5
        fd = (pr.simulate(p, x0 + eps * d, T, **kw).cost - pr.simulate(p, x0 - eps * d, T, **kw).cost) / (2 * eps)
        assert grad @ d == pytest.approx(fd, rel=1e-6, abs=1e-10)


def test_continuous_adjoint_close_to_discrete(burgers):
    x0 = burgers.initial_states["x02"]
    u = lambda t: np.array([np.sin(t)])
    discrete = pr.adjoint(burgers, pr.simulate(burgers, x0, 1.0, control=u, dt=2.5e-4))
    cont = pr.adjoint(burgers, pr.simulate(burgers, x0, 1.0, control=u, method="radau", dt=5e-3))
    scale = np.abs(discrete.p[0]).max()
    assert np.abs(cont.p[0] - discrete.p[0]).max() < 1e-2 * scale
    assert np.abs(cont.p[-1]).max() == 0.0


def test_adjoint_size_mismatch(advdiff, burgers):
    tr = pr.simulate(pr.advection_diffusion(n=11), np.zeros(11), 0.01, dt=1e-3)
    with pytest.raises(ValueError, match="states of size 11"):
        pr.adjoint(burgers, tr)
