"""hjb.solve against exact solutions: LQ oracles, the manufactured problem, closed-form feedback."""
import dataclasses

import numpy as np
import pytest

import hjb
from hjb.testing import linear_quadratic, manufactured


def _fitted_order(ns, errs, width=2.0):
    return np.polyfit(np.log(width / (np.asarray(ns) - 1)), np.log(errs), 1)[0]


def _lq1(discount):
    # x' = 0.5 x + u, g = x^2 + 0.5 u^2: unstable open loop, P from the shifted ARE.
    return linear_quadratic([[0.5]], [[1.0]], [[1.0]], [[0.5]], discount=discount)


def _lq1_error(p, n, *, interpolation="cubic", scheme="heun", K=2001):
    grid = hjb.Grid.uniform([-1], [1], [n])
    umax = 1.2 * np.abs(p.optimal_control([[1.0]])).max()
    controls = np.linspace(-umax, umax, K)[:, None]
    sol = hjb.solve(p.f, p.g, grid, controls, discount=p.discount,
                    settings=hjb.GridSettings(interpolation=interpolation, scheme=scheme, progress=False))
    assert sol.converged, sol.message
    X = np.linspace(-0.5, 0.5, 101)[:, None]
    return np.abs(sol.value(X) - p.value(X)).max() / p.value(X).max()


def test_shifted_are_is_the_discounted_hjb_solution():
    # lambda P = A'P + PA - PBR^-1B'P + Q (the ARE of A - lambda/2 I), not A - lambda I.
    p = linear_quadratic([[0.5, 1.0], [0.0, -1.0]], [[0.0], [1.0]], np.eye(2), [[0.5]],
                         discount=0.7)
    A, B, Q, R, P = p.A, p.B, p.Q, p.R, p.P
    residual = A.T @ P + P @ A - P @ B @ np.linalg.solve(R, B.T @ P) + Q - 0.7 * P
    assert np.abs(residual).max() < 1e-10 * np.abs(P).max()


@pytest.mark.parametrize("discount", [0.0, 0.5])
@pytest.mark.parametrize(
    "interpolation, scheme, order",
    [("cubic", "heun", 2.0), ("cubic", "euler", 1.0), ("linear", "euler", 1.0)],
)
def test_lq_1d_converges_with_expected_order(discount, interpolation, scheme, order):
    p = _lq1(discount)
    ns = [11, 21, 41, 81]
    errs = [_lq1_error(p, n, interpolation=interpolation, scheme=scheme) for n in ns]
    slope = _fitted_order(ns, errs)
    assert abs(slope - order) < 0.35, (slope, errs)
    if interpolation == "cubic" and scheme == "heun":
        assert errs[-1] < 1e-4, errs


@pytest.mark.parametrize("discount", [0.0, 0.3])
def test_lq_2d_converges_with_at_least_second_order(discount):
    p = linear_quadratic([[0, 1], [-0.5, -0.2]], [[0], [1]], np.eye(2), [[1.0]],
                         discount=discount)
    corners = np.array([[-1, -1], [-1, 1], [1, -1], [1, 1]], dtype=float)
    umax = 1.1 * np.abs(p.optimal_control(corners)).max()
    controls = np.linspace(-umax, umax, 1601)[:, None]
    X = np.random.default_rng(0).uniform(-0.5, 0.5, (200, 2))
    ns = [17, 25, 33, 49]
    errs = []
    for n in ns:
        sol = hjb.solve(p.f, p.g, hjb.Grid.uniform([-1, -1], [1, 1], [n, n]), controls,
                        discount=discount, settings=hjb.GridSettings(progress=False))
        assert sol.converged, sol.message
        errs.append(np.abs(sol.value(X) - p.value(X)).max() / p.value(X).max())
    # At least the second order of Heun's step (dt ~ dx); on these grids the fit is steeper
    # (about 4) because a layer from the box corners and the control step fades as well.
    slope = _fitted_order(ns, errs)
    assert slope > 1.7, (slope, errs)
    assert errs[-1] < 2e-5, errs


def test_manufactured_2d_converges():
    p = manufactured(2, control_step=0.02)
    X = p.test_points(200)
    ns = [11, 15, 21, 31]
    errs = []
    for n in ns:
        sol = hjb.solve(p.f, p.g, p.grid(n), p.controls, discount=p.discount,
                        settings=hjb.GridSettings(progress=False))
        assert sol.converged, sol.message
        errs.append(np.abs(sol.value(X) - p.value(X)).max() / p.value(X).max())
    # Cubic interpolation error dx^4/dt ~ dx^3 dominates on these grids.
    slope = _fitted_order(ns, errs)
    assert 2.5 < slope < 4.5, (slope, errs)
    assert errs[-1] < 5e-4, errs
    # The feedback approaches u* = -B'DV/(2R) (errors in units of the control step).
    du = np.abs(sol.feedback(X) - p.optimal_control(X)).max()
    assert du < 5 * 0.02, du
    # The gradient of the interpolant approaches DV.
    dv = np.abs(sol.gradient(X) - p.gradient(X)).max() / np.abs(p.gradient(X)).max()
    assert dv < 5e-3, dv


def test_manufactured_problem_is_exact():
    # The HJB residual lambda V + max_u{-f.DV - g} vanishes at u* (checked symbolically by
    # construction; here numerically on random points).
    p = manufactured(3)
    Z = np.random.default_rng(1).uniform(-1, 1, (100, 3))
    u = p.optimal_control(Z)
    DV = p.gradient(Z)
    ham = p.discount * p.value(Z) - (p.f(Z, u) * DV).sum(axis=1) - p.g(Z, u)
    assert np.abs(ham).max() < 1e-12 * np.abs(p.value(Z)).max()
    assert p.state_cost(Z).min() >= 0
    assert np.abs(u).max() <= np.abs(p.controls).max()
    h = 1e-6
    fd = np.stack([(p.value(Z + h * e) - p.value(Z - h * e)) / (2 * h) for e in np.eye(3)], 1)
    np.testing.assert_allclose(fd, DV, atol=1e-7)


@pytest.mark.parametrize("discount", [0.0, 0.5])
def test_value_and_policy_iteration_agree(discount):
    p = _lq1(discount) if discount else linear_quadratic(
        [[0, 1], [-0.5, -0.2]], [[0], [1]], np.eye(2), [[1.0]])
    l = p.A.shape[0]
    grid = hjb.Grid.uniform([-1] * l, [1] * l, [15] * l)
    controls = np.linspace(-3, 3, 61)[:, None]
    kw = dict(progress=False, tol=1e-8)
    pi = hjb.solve(p.f, p.g, grid, controls, discount=discount,
                   settings=hjb.GridSettings(method="policy", **kw))
    vi = hjb.solve(p.f, p.g, grid, controls, discount=discount,
                   settings=hjb.GridSettings(method="value", **kw))
    assert pi.converged and vi.converged
    assert pi.iterations < vi.iterations / 10
    scale = np.abs(pi.values).max()
    # VI stops at a residual of tol per unit time: error about tol / decay rate.
    assert np.abs(pi.values - vi.values).max() < 1e-6 * scale
    assert np.mean(pi.policy == vi.policy) > 0.97


def test_direct_and_krylov_policy_evaluation_agree():
    p = manufactured(2)
    kw = dict(progress=False, tol=1e-8)
    a = hjb.solve(p.f, p.g, p.grid(15), p.controls, discount=p.discount,
                  settings=hjb.GridSettings(evaluation="direct", **kw))
    b = hjb.solve(p.f, p.g, p.grid(15), p.controls, discount=p.discount,
                  settings=hjb.GridSettings(evaluation="krylov", **kw))
    assert a.converged and b.converged
    assert np.abs(a.values - b.values).max() < 1e-6 * np.abs(a.values).max()
    assert "direct" in a.message and "krylov" in b.message


def test_feedback_1d_bang_bang_closed_form():
    # x' = u, |u| <= 1, g = x^2, no discount: drive to 0 at full speed, V = |x|^3 / 3.
    f = lambda X, U: U.copy()
    g = lambda X, U: X[:, 0] ** 2
    grid = hjb.Grid.uniform([-1], [1], [81])
    controls = np.linspace(-1, 1, 21)[:, None]
    sol = hjb.solve(f, g, grid, controls, discount=0.0, settings=hjb.GridSettings(progress=False))
    assert sol.converged, sol.message
    X = np.linspace(-0.9, 0.9, 181)[:, None]
    away = np.abs(X[:, 0]) > 3 * grid.spacing[0]  # away from the switching point x = 0
    np.testing.assert_array_equal(sol.feedback(X)[away, 0], -np.sign(X[away, 0]))
    exact = np.abs(X[:, 0]) ** 3 / 3
    assert np.abs(sol.value(X) - exact).max() < 2e-3 * exact.max()
    np.testing.assert_allclose(sol.gradient(X[away])[:, 0], np.sign(X[away, 0]) * X[away, 0] ** 2,
                               atol=0.02)


def _double_integrator():
    # x1' = x2 + u1, x2' = u2: two inputs, a product control set (m = 2).
    p = linear_quadratic([[0, 1], [0, 0]], np.eye(2), np.eye(2), np.diag([1.0, 0.5]))
    corners = np.array([[-1, -1], [-1, 1], [1, -1], [1, 1]], dtype=float)
    umax = 1.1 * np.abs(p.optimal_control(corners)).max(axis=0)
    return p, umax


def test_double_integrator_with_two_dimensional_controls():
    p, umax = _double_integrator()
    X = np.random.default_rng(2).uniform(-0.5, 0.5, (100, 2))
    errs = []
    for k in (21, 41):
        controls = hjb.control_grid((-umax[0], umax[0], k), (-umax[1], umax[1], k))
        sol = hjb.solve(p.f, p.g, hjb.Grid.uniform([-1, -1], [1, 1], [17, 17]), controls,
                        discount=0.0, settings=hjb.GridSettings(progress=False))
        assert sol.converged, sol.message
        errs.append(np.abs(sol.value(X) - p.value(X)).max() / p.value(X).max())
        step = 2 * umax / (k - 1)
        U = sol.feedback(X)
        assert U.shape == (100, 2)
        assert (np.abs(U - p.optimal_control(X)) / step).max() < 2.0  # within two steps
    # The error is dominated by the control step and falls with its square.
    assert errs[1] < 1e-2 and errs[0] / errs[1] > 3.0, errs


def test_improper_initial_policy_is_repaired():
    # With coarse controls the snapped LQR policy is 0 near the x1 axis, where x' = 0 at a
    # positive cost: policy evaluation is singular for discount 0. The discounted problem's
    # policy (or value iteration) gives the next start.
    p, umax = _double_integrator()
    controls = hjb.control_grid((-umax[0], umax[0], 21), (-umax[1], umax[1], 21))
    grid = hjb.Grid.uniform([-1, -1], [1, 1], [33, 33])
    for evaluation in ("direct", "krylov"):
        sol = hjb.solve(p.f, p.g, grid, controls, discount=0.0,
                        settings=hjb.GridSettings(progress=False, evaluation=evaluation))
        assert sol.converged, sol.message
        assert "improper" in sol.message and ("repaired by value iteration" in sol.message
                                              or "discounted at rate" in sol.message)
        assert np.all(np.isfinite(sol.values))
        X = np.random.default_rng(2).uniform(-0.5, 0.5, (100, 2))
        assert np.abs(sol.value(X) - p.value(X)).max() < 0.05 * p.value(X).max()


def test_discounted_problem_without_equilibrium_starts_greedy():
    # x' = -x + u, g = (x - 0.3)^2 + u^2: g > 0 at the origin, V = p x^2 + q x + r exactly.
    lam = 0.5
    f = lambda X, U: -X + U
    g = lambda X, U: (X[:, 0] - 0.3) ** 2 + U[:, 0] ** 2
    p = 0.5 * (-(2 + lam) + np.sqrt((2 + lam) ** 2 + 4))
    q = -0.6 / (lam + p + 1)
    r = (0.09 - q**2 / 4) / lam
    sol = hjb.solve(f, g, hjb.Grid.uniform([-1], [1], [41]), np.linspace(-2, 2, 401), discount=lam,
                    settings=hjb.GridSettings(progress=False))
    assert sol.converged and "greedy" in sol.message and sol.equilibrium is None
    X = np.linspace(-0.5, 0.5, 51)[:, None]
    exact = p * X[:, 0] ** 2 + q * X[:, 0] + r
    assert np.abs(sol.value(X) - exact).max() < 1e-4 * np.abs(exact).max()


def test_hjb_never_imports_casadi_or_other_stages():
    # hjb's one import from another package is the NumPy-only serializer problems.container.
    import subprocess
    import sys

    code = ("import sys, hjb, hjb.testing; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('casadi', 'problems', "
            "'reduction', 'workbench') and m not in ('problems', 'problems.container')]; "
            "print(bad); sys.exit(1 if bad else 0)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stdout + out.stderr


def test_result_is_frozen_and_describes_the_solve():
    p = _lq1(0.5)
    sol = hjb.solve(p.f, p.g, hjb.Grid.uniform([-1], [1], [21]), np.linspace(-3, 3, 31),
                    discount=0.5, settings=hjb.GridSettings(progress=False))
    assert sol.converged and sol.method == "policy" and sol.interpolation == "cubic"
    assert sol.scheme == "heun" and sol.discount == 0.5 and sol.dt > 0 and sol.tol == 1e-6
    assert sol.evaluation in ("direct", "krylov") and sol.linear_solves == sol.iterations
    assert sol.residuals.shape == (sol.iterations,) and sol.residual == sol.residuals[-1]
    assert sol.residual <= 1e-6 and "converged" in sol.message
    assert sol.values.shape == (21,) and sol.policy.shape == (21,)
    assert sol.timings.total >= sol.timings.improve
    with pytest.raises(dataclasses.FrozenInstanceError):
        sol.dt = 1.0
    with pytest.raises(ValueError):
        sol.values[0] = 1.0


def test_default_dt_follows_grid_and_dynamics():
    p = _lq1(0.5)
    controls = np.linspace(-3, 3, 31)
    for n, courant in [(21, 1.0), (41, 1.0), (41, 0.5)]:
        grid = hjb.Grid.uniform([-1], [1], [n])
        sol = hjb.solve(p.f, p.g, grid, controls, discount=0.5,
                        settings=hjb.GridSettings(courant=courant, progress=False))
        speed = np.abs(p.f(grid.nodes()[:, None, :].repeat(31, 1).reshape(-1, 1),
                           np.tile(controls[:, None], (n, 1)))).max()
        assert sol.dt == pytest.approx(courant * grid.spacing[0] / speed)
    sol = hjb.solve(p.f, p.g, grid, controls, discount=0.5,
                    settings=hjb.GridSettings(dt=0.01, progress=False))
    assert sol.dt == 0.01


def test_points_outside_the_box_are_projected():
    p = _lq1(0.5)
    sol = hjb.solve(p.f, p.g, hjb.Grid.uniform([-1], [1], [21]), np.linspace(-3, 3, 31),
                    discount=0.5, settings=hjb.GridSettings(progress=False))
    np.testing.assert_allclose(sol.value([[3.0], [-5.0]]), sol.value([[1.0], [-1.0]]))
    np.testing.assert_allclose(sol.feedback([[3.0]]), sol.feedback([[1.0]]))
    np.testing.assert_allclose(sol.gradient([[3.0]]), sol.gradient([[1.0]]))


def test_initial_policy_is_used_and_snapped():
    p = _lq1(0.0)
    grid = hjb.Grid.uniform([-1], [1], [21])
    controls = np.linspace(-3, 3, 31)
    gain = 3.0  # stabilizing: 0.5 - 3 < 0
    sol = hjb.solve(p.f, p.g, grid, controls, discount=0.0,
                    settings=hjb.GridSettings(progress=False, initial_policy=lambda X: -gain * X))
    ref = hjb.solve(p.f, p.g, grid, controls, discount=0.0,
                    settings=hjb.GridSettings(progress=False))
    assert "given initial policy" in sol.message and "LQR" in ref.message
    assert np.abs(sol.values - ref.values).max() < 1e-8 * np.abs(ref.values).max()


def test_non_convergence_warns_and_says_so():
    p = _lq1(0.5)
    with pytest.warns(hjb.ConvergenceWarning, match="not converged"):
        sol = hjb.solve(p.f, p.g, hjb.Grid.uniform([-1], [1], [21]), np.linspace(-3, 3, 31),
                        discount=0.5,
                        settings=hjb.GridSettings(method="value", max_iterations=5, progress=False))
    assert not sol.converged and sol.iterations == 5 and "not converged" in sol.message


def test_progress_goes_to_stderr_and_can_be_silenced(capsys, monkeypatch):
    import hjb.solver as solver

    monkeypatch.setattr(solver, "_PROGRESS_AFTER", 0.0)
    monkeypatch.setattr(solver, "_PROGRESS_EVERY", 0.0)
    p = _lq1(0.5)
    args = (p.f, p.g, hjb.Grid.uniform([-1], [1], [21]), np.linspace(-3, 3, 31))
    hjb.solve(*args, discount=0.5, settings=hjb.GridSettings(progress=True))
    out = capsys.readouterr()
    assert "iteration" in out.err and "residual" in out.err and "elapsed" in out.err
    assert out.out == ""
    hjb.solve(*args, discount=0.5, settings=hjb.GridSettings(progress=False))
    assert capsys.readouterr().err == ""


def test_discount_zero_pins_the_equilibrium():
    p = _lq1(0.0)
    sol = hjb.solve(p.f, p.g, hjb.Grid.uniform([-1], [1], [21]), np.linspace(-3, 3, 31),
                    discount=0.0, settings=hjb.GridSettings(progress=False))
    assert sol.values[10] == 0.0
    np.testing.assert_allclose(sol.equilibrium, [0.0])


def test_inputs_are_not_mutated():
    p = _lq1(0.5)
    controls = np.linspace(-3, 3, 31)[:, None]
    before = controls.copy()
    hjb.solve(p.f, p.g, hjb.Grid.uniform([-1], [1], [21]), controls, discount=0.5,
              settings=hjb.GridSettings(progress=False))
    np.testing.assert_array_equal(controls, before)


# ----- bad input -------------------------------------------------------------------------

GRID = hjb.Grid.uniform([-1, -1], [1, 1], [9, 9])
CONTROLS = np.linspace(-1, 1, 5)[:, None]
F = lambda X, U: -X + np.hstack([U, U])
G = lambda X, U: (X**2).sum(axis=1) + (U**2).sum(axis=1)


def _solve(**kw):
    args = dict(f=F, g=G, grid=GRID, controls=CONTROLS, discount=0.5, progress=False)
    args.update(kw)
    return hjb.solve(args.pop("f"), args.pop("g"), args.pop("grid"), args.pop("controls"),
                     discount=args.pop("discount"), equilibrium=args.pop("equilibrium", None),
                     settings=hjb.GridSettings(**args))


@pytest.mark.parametrize(
    "kw, error, match",
    [
        (dict(f=lambda X, U: X[:, :1]), ValueError, r"f\(X, U\) returned shape \(1, 1\).*\(1, 2\)"),
        (dict(g=lambda X, U: X), ValueError, r"g\(X, U\) returned shape \(1, 2\).*\(1,\)"),
        (dict(f=lambda X, U: np.where(X > 0.5, np.nan, -X)), ValueError, r"f\(X, U\) returned .*non-finite"),
        (dict(g=lambda X, U: np.where(X[:, 0] < -0.9, np.inf, 1.0)), ValueError, r"g\(X, U\) returned .*non-finite"),
        (dict(controls=np.empty((0, 1))), ValueError, "controls is empty"),
        (dict(controls=[[np.nan]]), ValueError, "NaN"),
        (dict(discount=-0.1), ValueError, r"discount=-0.1 must be finite and >= 0"),
        (dict(discount="0"), TypeError, "discount must be a real number"),
        (dict(method="polcy"), ValueError, r"method must be one of \['policy', 'value'\], got 'polcy'"),
        (dict(interpolation="spline"), ValueError, r"one of \['cubic', 'linear'\]"),
        (dict(scheme="rk4"), ValueError, r"scheme must be one of \['heun', 'euler'\]"),
        (dict(evaluation="lu"), ValueError, r"evaluation must be one of"),
        (dict(dt=0.0), ValueError, r"dt=0.0 must be finite and > 0"),
        (dict(tol=-1.0), ValueError, "tol"),
        (dict(max_iterations=0), ValueError, "max_iterations"),
        (dict(grid=np.zeros((9, 9))), TypeError, "grid must be an hjb.Grid"),
        (dict(f=None), TypeError, "callables"),
        (dict(memory_limit=1e6), ValueError, r"needs about .* GB with stored .* GB with storage=.recompute. \(memory_limit=0.00 GB"),
        (dict(grid=hjb.Grid.uniform([-1, -1], [1, 1], [3, 3])), ValueError, "at least 4 nodes"),
        (dict(initial_policy=lambda X: X), ValueError, r"initial_policy\(X\) must return"),
    ],
)
def test_bad_input_gives_clear_errors(kw, error, match):
    with pytest.raises(error, match=match):
        _solve(**kw)


def test_unknown_keyword_is_a_type_error():
    with pytest.raises(TypeError):
        _solve(dicount=0.5)


def test_grid_beyond_memory_limit_is_refused_before_allocating():
    big = hjb.Grid.uniform([-1] * 4, [1] * 4, [60] * 4)
    need = hjb.memory_estimate(big, 301, 1)
    assert need > 6e9
    with pytest.raises(ValueError, match=rf"needs about {need / 1e9:.2f} GB"):
        _solve(grid=big, f=lambda X, U: -X, g=lambda X, U: (X**2).sum(1),
               controls=np.linspace(-2, 2, 301))


def test_discount_zero_needs_a_zero_cost_equilibrium_node():
    shifted = lambda X, U: (X**2).sum(axis=1) + 1.0  # g > 0 everywhere: no equilibrium
    with pytest.raises(ValueError, match="not a zero-cost equilibrium"):
        _solve(discount=0.0, g=shifted)
    with pytest.raises(ValueError, match="not a grid node"):
        _solve(discount=0.0, grid=hjb.Grid.uniform([-1, -1], [1, 1], [8, 8]))
    with pytest.raises(ValueError, match="outside the box"):
        _solve(discount=0.0, equilibrium=[3.0, 0.0])
