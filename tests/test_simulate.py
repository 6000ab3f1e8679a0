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
    assert 2.0e-3 < limit < 2.5e-3  # the step size the paper suggests for explicit Euler at n = 61
    x0 = advdiff.initial_states["figure"]
    with pytest.raises(ValueError, match=r"dt=0.003 exceeds explicit Euler's stability limit 0.00225"):
        pr.simulate(advdiff, x0, 1.0, dt=3e-3)
    with pytest.warns(pr.StabilityWarning, match="within 5 %"):
        pr.simulate(advdiff, x0, 0.01, dt=0.97 * limit)


def test_unchecked_euler_blowup_never_returns_nans(advdiff):
    x0 = advdiff.initial_states["figure"]
    unstable = r"dt=0.01 exceeds explicit Euler's stability limit 0.00225.*so the step was unstable"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no overflow warnings on the way
        for T in (50.0, 1.0, 0.1):  # states overflow / cost overflows / states grow by 1e7
            with pytest.raises(FloatingPointError, match=unstable):
                pr.simulate(advdiff, x0, T, dt=1e-2, check_stability=False)
    # growth within a stable step is the solution's, and is handed on
    tr = pr.simulate(advdiff, x0, 0.1, dt=2e-3, check_stability=False)
    assert np.all(np.isfinite(tr.y)) and np.isfinite(tr.cost)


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


# -- non-finite inputs and blow-ups -----------------------------------------------------
def _blowup_problem():
    # w' = w^2 + u blows up at t = 1 from w(0) = 1 (u = 0)
    import casadi as ca

    w, u = ca.SX.sym("w"), ca.SX.sym("u")
    return pr.Problem(state=w, control=u, rhs=w**2 + u, cost=w**2 + u**2, name="riccati_blowup")


def test_non_finite_inputs_are_named(burgers):
    x0 = burgers.initial_states["x01"].copy()
    x0[3] = np.nan
    with pytest.raises(ValueError, match=r"x0 has non-finite entries at indices \[3\]"):
        pr.simulate(burgers, x0, 0.1)
    x0 = burgers.initial_states["x01"]
    for method, kw in [("euler", {}), ("radau", {"hold": 0.01}), ("radau", {}), ("bdf", {"hold": 0.01})]:
        with pytest.raises(ValueError, match="feedback returned a non-finite control"):
            pr.simulate(burgers, x0, 0.1, feedback=lambda y: np.array([np.nan]), method=method,
                        dt=1e-2 if method != "euler" else 1e-3, **kw)
    with pytest.raises(ValueError, match=r"control returned a non-finite control \[inf\] at t=0"):
        pr.simulate(burgers, x0, 0.1, control=lambda t: np.array([np.inf]))
    with pytest.raises(ValueError, match=r"control=\[nan\] is not finite"):
        pr.simulate(burgers, x0, 0.1, control=np.nan)


@pytest.mark.parametrize("kw", [dict(hold=0.1), dict(), dict(control=lambda t: np.array([0.0]))])
def test_radau_blowup_passes_on_the_integrators_reason(kw):
    p = _blowup_problem()
    with pytest.raises(FloatingPointError, match=r"radau failed .*(step size|exceeded 1e\+100)") as err:
        pr.simulate(p, np.array([1.0]), 2.0, method="radau", dt=0.1, **kw)
    assert "reduce dt" not in str(err.value)


def test_euler_blowup_of_the_solution_itself():
    p = _blowup_problem()
    with pytest.raises(FloatingPointError, match="within explicit Euler's stability limit .* the solution itself blows up"):
        pr.simulate(p, np.array([1.0]), 2.0, dt=1e-3, check_stability=False)


# -- provenance -------------------------------------------------------------------------
def test_fingerprint_identifies_the_problem(burgers):
    fp = pr.problem_fingerprint(burgers)
    assert fp == pr.problem_fingerprint(pr.burgers()) and len(fp) == 16  # same build, same hash
    others = [pr.burgers(nu=0.21), pr.burgers(discount=0.5), pr.burgers(output_weight=99.0),
              pr.allen_cahn(), pr.advection_diffusion()]
    assert len({fp, *map(pr.problem_fingerprint, others)}) == 6


def test_adjoint_refuses_a_trajectory_of_another_problem(burgers):
    other = pr.allen_cahn()  # also n = 61
    tr = pr.simulate(other, other.initial_states["bump"], 0.01)
    assert tr.problem_name == "allen_cahn" and tr.fingerprint == pr.problem_fingerprint(other)
    with pytest.raises(ValueError, match=r"simulated with problem 'allen_cahn' \(fingerprint [0-9a-f]{16}\), not with this problem 'burgers'"):
        pr.adjoint(burgers, tr)


# -- the persistent Radau for held loops ------------------------------------------------
def _restarted_radau(problem, x0, T, feedback, dt, hold, rtol, atol):
    """Reference: one SciPy Radau run per hold interval (independent of HeldRadau)."""
    import scipy.integrate

    fn = problem.functions
    t = dt * np.arange(int(round(T / dt)) + 1)
    per = int(round(hold / dt))
    y = np.empty((len(t), problem.n))
    u = np.empty((len(t), problem.m))
    y[0] = x0
    for k0 in range(0, len(t) - 1, per):
        k1 = k0 + per
        uk = feedback(y[k0])
        u[k0:k1] = uk
        sol = scipy.integrate.solve_ivp(
            lambda s, yy: np.asarray(fn.f(yy, uk)).ravel(), (t[k0], t[k1]), y[k0], method="Radau",
            t_eval=t[k0:k1 + 1], jac=lambda s, yy: fn.f_y(yy, uk).full(), rtol=rtol, atol=atol)
        y[k0 + 1:k1 + 1] = sol.y.T[1:]
    u[-1] = feedback(y[-1])
    decay = np.exp(-problem.discount * t)
    return float(np.sum(0.5 * np.diff(t) * (problem.g(y[:-1], u[:-1]) * decay[:-1]
                                            + problem.g(y[1:], u[:-1]) * decay[1:])))


def test_held_radau_cost_matches_restarted_scipy(burgers):
    # LQR snapped to 41 controls (a discontinuous feedback), hold 0.01 as in Table 2
    import reduction

    lin = burgers.linearize()
    K = reduction.lqr(lin.A, lin.B, lin.Q, lin.R, S=lin.S, discount=lin.discount).K
    U = np.linspace(-5, 5, 41)
    fb = lambda y: np.array([U[np.argmin(np.abs(U + K[0] @ y))]])  # noqa: E731
    x0 = burgers.initial_states["x02"]
    ref = _restarted_radau(burgers, x0, 0.5, fb, 1e-3, 1e-2, rtol=1e-12, atol=1e-14)
    tr = pr.simulate(burgers, x0, 0.5, feedback=fb, method="radau", dt=1e-3, hold=1e-2)
    assert tr.piecewise and "one integrator for 50 hold intervals" in tr.message
    assert tr.cost == pytest.approx(ref, rel=1e-9)
    bdf = pr.simulate(burgers, x0, 0.5, feedback=fb, method="bdf", dt=1e-3, hold=1e-2)
    assert "restarted on each of 50 hold intervals" in bdf.message
    assert bdf.cost == pytest.approx(ref, rel=1e-6)


@pytest.mark.parametrize("rtol", [1e-5, 1e-7, 1e-9])
def test_held_radau_error_in_units_of_tolerance(advdiff, rtol):
    # exact zero-order hold of the linear model; the global error stays within a few tolerances
    import scipy.linalg

    lin = advdiff.linearize()
    dt = 0.02
    fb = lambda y: np.array([-5.0 * (lin.C @ y)[0]])  # noqa: E731
    x0 = advdiff.initial_states["figure"]
    atol = 1e-3 * rtol
    tr = pr.simulate(advdiff, x0, 0.4, feedback=fb, method="radau", dt=dt, hold=dt, rtol=rtol, atol=atol)
    n = lin.n
    M = scipy.linalg.expm(np.block([[lin.A, lin.B], [np.zeros((1, n + 1))]]) * dt)
    y = x0.copy()
    worst = 0.0
    for k in range(len(tr.t) - 1):
        y = M[:n, :n] @ y + M[:n, n:] @ fb(y)
        worst = max(worst, np.max(np.abs(tr.y[k + 1] - y) / (atol + rtol * np.abs(y))))
    assert worst < 5


def test_dense_and_sparse_linear_algebra_agree(burgers, monkeypatch):
    import sys

    x0 = burgers.initial_states["x02"]
    fb = lambda y: np.array([-2.0 * y.sum() / 30])  # noqa: E731
    runs = {}
    for dense_max in (10**6, 0):
        monkeypatch.setattr(sys.modules["problems.integrators"], "DENSE_MAX", dense_max)
        monkeypatch.setattr(sys.modules["problems.simulation"], "DENSE_MAX", dense_max)
        held = pr.simulate(burgers, x0, 0.3, feedback=fb, method="radau", dt=1e-2, hold=1e-2)
        cont = pr.simulate(burgers, x0, 0.3, control=np.sin, method="radau", dt=1e-2)
        runs[dense_max] = (held, cont, pr.adjoint(burgers, cont))
    for a, b in zip(runs[10**6][:2], runs[0][:2]):
        np.testing.assert_allclose(a.y, b.y, rtol=0, atol=1e-10)
    # the backward solve's step choices differ with the rounding of the LU: agree to its tolerance
    np.testing.assert_allclose(runs[10**6][2].p, runs[0][2].p, rtol=0, atol=1e-6 * np.abs(runs[0][2].p).max())


class _NoDense(__import__("scipy.sparse", fromlist=["csr_matrix"]).csr_matrix):
    def toarray(self, *args, **kwargs):
        raise AssertionError("densified")

    todense = toarray


def test_stability_limit_of_a_large_sparse_matrix_never_densifies():
    import scipy.sparse

    n = 1000
    d = -np.linspace(1.0, 400.0, n)  # limit 2 / 400
    A = _NoDense(scipy.sparse.diags(d).tocsr())
    assert pr.euler_stability_limit(A) == pytest.approx(2 / 400, rel=1e-6)
    # a 1-D Laplacian at n = 1000: ARPACK agrees with the dense eigenvalues
    L = scipy.sparse.diags([np.ones(n - 1), -2 * np.ones(n), np.ones(n - 1)], [-1, 0, 1]) * 1e4
    assert pr.euler_stability_limit(L.tocsc()) == pytest.approx(pr.euler_stability_limit(L.toarray()), rel=1e-6)


def test_large_sparse_closed_loop_runs_without_dense_jacobians(monkeypatch):
    # n = 400 > DENSE_MAX: the held loop and the continuous run use scipy.sparse Jacobians
    import scipy.sparse
    import problems.integrators as integ

    p = pr.heat_2d(n=20)
    seen = []
    real_call = integ.SparseJacobian.__call__

    def spy(self, y, u):
        J = real_call(self, y, u)
        seen.append(scipy.sparse.issparse(J))
        return J

    monkeypatch.setattr(integ.SparseJacobian, "__call__", spy)
    x0 = p.initial_states["bump"]
    fb = lambda y: np.clip(np.array([-50 * y.mean()]), -5, 5)  # noqa: E731
    tr = pr.simulate(p, x0, 0.2, feedback=fb, method="radau", dt=0.01, hold=0.02)
    ref = pr.simulate(p, x0, 0.2, feedback=fb, method="bdf", dt=0.01, hold=0.02, rtol=1e-10, atol=1e-12)
    assert seen and all(seen)
    assert tr.cost == pytest.approx(ref.cost, rel=1e-6)


def test_rows_of_a_wide_function_equal_its_rows():
    # _rows caps the map's chunk at 2^16 input entries; the values stay row by row
    from problems.simulation import _rows

    p = pr.reaction_diffusion_2d(n=90)  # 8100 states: chunk 8 instead of 256
    rng = np.random.default_rng(0)
    Y, U = rng.standard_normal((21, p.n)), rng.standard_normal((21, p.m))
    ref = np.array([float(p.functions.g(y, u)) for y, u in zip(Y, U)])
    np.testing.assert_array_equal(_rows(p.functions.g, Y, U)[:, 0], ref)
