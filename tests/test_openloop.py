"""Open-loop optima (collocation and shooting) against LQR oracles and each other."""
import casadi as ca
import numpy as np
import pytest
import scipy.linalg

import problems as pr
from workbench import openloop
from workbench.openloop import FORMULATIONS, OpenLoopSettings, open_loop_optimum

# Relative discretization error of Radau collocation (one element of degree 3 per interval)
# on the paper's Burgers open loops, 500 intervals: objective against its re-simulation
# (measured 2.9e-6 from x01, 2.4e-5 from x02, the bang-bang switches).
COLLOCATION_RTOL = 1e-4


@pytest.fixture(scope="module")
def small():
    # linear example on a coarse mesh, effectively unbounded controls, a discount for decay
    return pr.advection_diffusion(n=15, discount=0.5, control_bounds=(-100.0, 100.0))


@pytest.fixture(scope="module")
def readme():
    """The README's reaction-diffusion problem on 20 nodes, and its initial state."""
    mesh = pr.Mesh1D.dirichlet(0.0, 1.0, n=20)
    w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    rhs = 0.1 * (mesh.second_derivative() @ w) + 0.5 * w - w**3 + mesh.indicator(0.2, 0.4) * u
    z = mesh.average_weights(0.6, 0.9) @ w
    p = pr.Problem(state=w, control=u, rhs=rhs, cost=10 * z**2 + 0.01 * u**2, output=z,
                   discount=0.5, control_bounds=(-3.0, 3.0), mesh=mesh, name="readme")
    return p, 0.3 * np.sin(np.pi * mesh.x)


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
    assert res.formulation == "collocation"  # 'auto' at n = 15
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


@pytest.mark.parametrize("formulation", ["collocation", "shooting"])
def test_open_loop_respects_bounds(formulation):
    p = pr.advection_diffusion(n=15, control_bounds=(-0.5, 0.5))
    x0 = 0.2 * p.linearize().B[:, 0]
    res = open_loop_optimum(p, x0, 2.0, intervals=20,
                            settings=OpenLoopSettings(formulation=formulation, substeps=4))
    assert res.success, res.message
    assert res.formulation == formulation
    assert np.all(np.abs(res.u) <= 0.5 + 1e-7)
    assert np.isclose(np.abs(res.u).max(), 0.5, atol=1e-6)  # saturates at first


def test_shooting_matches_collocation(readme):
    """Same optimum from both formulations; the shooting objective is the re-simulated cost."""
    p, x0 = readme
    T, intervals = 1.0, 10
    hold = T / intervals
    col = open_loop_optimum(p, x0, T, intervals=intervals, dt=hold / 10,
                            settings=OpenLoopSettings(formulation="collocation"))
    sho = open_loop_optimum(p, x0, T, intervals=intervals, dt=hold / 10,
                            settings=OpenLoopSettings(formulation="shooting"))
    assert col.success and sho.success, (col.message, sho.message)
    assert sho.formulation == "shooting" and sho.evaluations >= sho.iterations > 0
    assert sho.substeps >= 1
    # the bound is active on the first intervals, and the control agrees to its accuracy
    assert np.abs(col.u).max() == pytest.approx(3.0, abs=1e-6)
    assert np.abs(sho.u - col.u).max() < 1e-4 * np.abs(col.u).max()  # measured 2.5e-5 / 3
    # the re-simulated costs of the two optimal controls agree far below the gain over the
    # uncontrolled run
    uncontrolled = pr.simulate(p, x0, T, method="radau", dt=hold / 10, hold=hold)
    assert sho.cost < 0.9 * uncontrolled.cost
    assert sho.cost == pytest.approx(col.cost, rel=1e-8)  # measured 1e-10
    # the shooting objective is the same integral as an accurate re-simulation
    fine = pr.simulate(p, x0, T, control=sho.control, method="radau", dt=hold / 100, hold=hold,
                       rtol=1e-10, atol=1e-12)
    assert sho.objective == pytest.approx(fine.cost, rel=3e-6)  # target 1e-6, measured 1.4e-6
    assert col.objective == pytest.approx(fine.cost, rel=3e-6)  # measured 5e-7


def _central_differences(step, x0, U, eps=1e-6):
    """d objective / dU by central differences of the shooting objective, shape of U."""
    fd = np.empty_like(U)
    for k in range(len(U)):
        e = np.zeros_like(U)
        e[k] = eps
        fd[k] = (openloop._shooting_objective(step, x0, U + e, gradient=False)[0]
                 - openloop._shooting_objective(step, x0, U - e, gradient=False)[0]) / (2 * eps)
    return fd


def test_shooting_gradient_is_exact(readme):
    """The discrete adjoint is the derivative of the discrete objective (central FD)."""
    p, x0 = readme
    rng = np.random.default_rng(0)
    U = rng.uniform(-1.0, 1.0, size=(6, 1))
    step = openloop._hold_step(p, 0.1, 2)
    value, grad = openloop._shooting_objective(step, x0, U, gradient=True)
    eps = 1e-6
    fd = _central_differences(step, x0, U, eps)
    assert np.abs(fd - grad).max() < 1e-7 * np.abs(grad).max()  # FD error ~ 1e-10 / eps
    # and the state gradient of one interval, along a random direction
    x1, cost, stages = step.forward(x0, U[0], 0.0)
    ybar = rng.standard_normal(p.n)
    xbar, ubar = step.adjoint(stages, U[0], 0.0, ybar)
    d = rng.standard_normal(p.n)

    def J(x):
        x_next, c, _ = step.forward(x, U[0], 0.0)
        return ybar @ x_next + c

    assert (J(x0 + eps * d) - J(x0 - eps * d)) / (2 * eps) == pytest.approx(xbar @ d, rel=1e-7)


@pytest.mark.parametrize("mass", [False, True])
def test_compiled_horizon_is_the_step_by_step_objective(readme, mass):
    """The compiled step (one mapaccum call forward and one back; C or CasADi's interpreter)
    gives the NumPy path's objective and gradient up to rounding, with and without a mass
    matrix."""
    import dataclasses

    import scipy.sparse as sp

    p, x0 = readme
    if mass:
        p = dataclasses.replace(p, mass=sp.diags([np.full(p.n - 1, 0.1), np.ones(p.n),
                                                  np.full(p.n - 1, 0.1)], [-1, 0, 1], format="csc"))
    U = np.random.default_rng(1).uniform(-3.0, 3.0, size=(7, 1))
    reference = openloop._hold_step(p, 0.1, 3, compiled=False)
    assert reference.compiled is None
    value, grad = openloop._shooting_objective(reference, x0, U, gradient=True)
    step = openloop._hold_step(p, 0.1, 3)
    interpreted = openloop._StepCompiler(p, step.A, compile_c=False).at(step.h)
    assert not interpreted.compiled
    for fast in (step, dataclasses.replace(step, compiled=interpreted),
                 openloop._resized(openloop._hold_step(p, 0.1, 1), 3)):
        v, g = openloop._shooting_objective(fast, x0, U, gradient=True)
        assert v == pytest.approx(value, rel=1e-13)
        assert np.abs(g - grad).max() <= 1e-12 * np.abs(grad).max()
    # the same when the integration blows up: an infinite objective, a zero gradient
    assert openloop._shooting_objective(step, 1e3 * np.ones(p.n), U, gradient=True)[0] == np.inf


def test_ros34pw2_is_third_order_with_an_inexact_matrix(readme):
    """The W-method keeps order 3 although its matrix is the Jacobian at the origin, not
    along the nonlinear trajectory: fitted slope of the objective error under step halving."""
    p, x0 = readme
    U = np.linspace(-3.0, 1.0, 10)[:, None]  # jumps at every interval boundary
    values = {s: openloop._shooting_objective(openloop._hold_step(p, 0.2, s), x0, U,
                                              gradient=False)[0] for s in (16, 32, 64, 256)}
    steps = np.array([16, 32, 64])  # asymptotic from about 16 steps per interval here
    errors = np.array([abs(values[s] - values[256]) for s in steps])
    slope = -np.polyfit(np.log(steps), np.log(errors), 1)[0]
    assert slope == pytest.approx(3.0, abs=0.3)


def _jump(p):
    """A discontinuous initial state: its fast modes need many steps in the first intervals."""
    return np.where((p.mesh.x > 0.5) & (p.mesh.x < 0.8), 0.8, 0.0)


def test_per_interval_steps_follow_a_discontinuous_start(readme, monkeypatch):
    """Beyond the compiled step's size each interval gets its own steps, graded by the
    dual-weighted error estimate; the estimate matches the error against a fine run."""
    monkeypatch.setattr(openloop, "COMPILED_MAX_N", 0)
    p, _ = readme
    x0, U = _jump(p), np.zeros((10, 1))
    pool = {1: openloop._hold_step(p, 0.2, 1)}
    plans, estimate = openloop._choose_plans(pool, [(1,)] * 10, x0, U)
    value, shares = openloop._piece_errors(pool, plans, x0, U)
    fine = openloop._shooting_objective(openloop._resized(pool[1], 1024), x0, U, gradient=False)[0]
    error = (fine - value) / value
    assert estimate <= openloop._SHOOTING_RTOL
    assert abs(error) <= openloop._SHOOTING_RTOL  # measured 1.5e-7
    assert sum(map(sum, shares)) / value == pytest.approx(error, rel=0.1)  # measured 1.5e-7
    assert all(sum(1 / d for d in plan) == pytest.approx(1.0, abs=1e-12) for plan in plans)
    counts = np.array([len(plan) for plan in plans])
    assert counts[0] >= 8 * counts[-1]  # measured 71 against 4
    assert plans[0][0] >= 4 * plans[0][-1]  # graded: hold/256 first, hold/32 last
    assert counts.sum() <= 0.25 * counts.size * plans[0][0]  # uniform hold/256: 2560 steps


def test_per_interval_gradient_is_exact(readme):
    """The discrete adjoint through steps of different sizes (central FD)."""
    p, _ = readme
    x0 = _jump(p)
    U = np.random.default_rng(2).uniform(-2.0, 2.0, size=(4, 1))
    pool = {1: openloop._hold_step(p, 0.1, 1, compiled=False)}
    steps = openloop._pieces(pool, [(4, 4, 2), (1,), (2, 4, 4), (2, 2)])
    assert sorted(pool) == [1, 2, 4] and [s.hold for s in steps[0]] == [0.025, 0.025, 0.05]
    value, grad = openloop._shooting_objective(steps, x0, U, gradient=True)
    fd = _central_differences(steps, x0, U)
    assert np.abs(fd - grad).max() < 1e-7 * np.abs(grad).max()
    # two pieces of half the step are the uniform run with two substeps
    two = openloop._shooting_objective(openloop._resized(pool[1], 2), x0, U, gradient=False)[0]
    halves = openloop._shooting_objective(openloop._pieces(pool, [(2, 2)] * 4), x0, U,
                                          gradient=False)[0]
    assert halves == pytest.approx(two, rel=1e-14)


def test_per_interval_optimum_is_the_uniform_one(readme, monkeypatch):
    """open_loop_optimum with per-interval substeps reaches the optimum of one count for all
    intervals (the compiled path), to the objectives' error estimates."""
    p, _ = readme
    x0 = _jump(p)
    settings = OpenLoopSettings(formulation="shooting", starts=("uncontrolled",))
    uniform = open_loop_optimum(p, x0, 2.0, intervals=10, dt=0.02, settings=settings)
    monkeypatch.setattr(openloop, "COMPILED_MAX_N", 0)
    own = open_loop_optimum(p, x0, 2.0, intervals=10, dt=0.02, settings=settings)
    assert uniform.success and own.success, (uniform.message, own.message)
    assert len(set(uniform.substep_counts)) == 1 and len(set(own.substep_counts)) > 1
    assert sum(own.substep_counts) < sum(uniform.substep_counts)
    assert own.objective == pytest.approx(uniform.objective, rel=2e-6)
    assert "steps per interval" in own.message and "in all" in own.message


def test_shooting_at_scale_evaluates_f_by_its_split(monkeypatch):
    """From SPLIT_MIN_N states the shooting step evaluates f by the affine split (sparse
    products and an elementwise rest): the objective and gradient of the SX graph."""
    mesh = pr.Mesh1D.dirichlet(0.0, 1.0, n=pr.SPLIT_MIN_N)
    w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    rhs = 0.1 * (mesh.second_derivative() @ w) + 0.5 * w - w**3 + mesh.indicator(0.2, 0.4) * u
    z = mesh.average_weights(0.6, 0.9) @ w
    p = pr.Problem(state=w, control=u, rhs=rhs, cost=10 * z**2 + 0.01 * u**2, output=z,
                   discount=0.5, control_bounds=(-3.0, 3.0), mesh=mesh, name="readme-2000")
    x0, U = _jump(p), np.random.default_rng(3).uniform(-3.0, 3.0, size=(4, 1))
    split = openloop._hold_step(p, 0.1, 2)
    assert isinstance(split.fg._fn, ca.Function) and split.fg._fn.is_a("MXFunction")
    monkeypatch.setattr(pr, "SPLIT_MIN_N", p.n + 1)
    graph = openloop._hold_step(p, 0.1, 2)
    assert graph.fg._fn.is_a("SXFunction")
    v_split, g_split = openloop._shooting_objective(split, x0, U, gradient=True)
    v_graph, g_graph = openloop._shooting_objective(graph, x0, U, gradient=True)
    # rounding: the stencil's entries (0.1 n^2 = 4e5) are summed in another order
    assert v_split == pytest.approx(v_graph, rel=1e-10)  # measured 2.9e-12
    assert np.abs(g_split - g_graph).max() <= 1e-10 * np.abs(g_graph).max()  # measured 2.0e-12


def test_auto_chooses_shooting_for_large_n():
    p = pr.allen_cahn(n=openloop.AUTO_SHOOTING_ABOVE_N + 1)
    x0 = p.initial_states["bump"]
    res = open_loop_optimum(p, x0, 0.2, intervals=2, dt=0.05, settings=OpenLoopSettings(substeps=2))
    assert res.formulation == "shooting" and res.success, res.message
    assert res.substeps == 2 and res.u.shape == (2, 1)
    uncontrolled = pr.simulate(p, x0, 0.2, method="radau", dt=0.05, hold=0.1)
    assert res.cost < uncontrolled.cost


def test_open_loop_bad_input(small):
    with pytest.raises(ValueError, match=r"x0 must have shape \(15,\)"):
        open_loop_optimum(small, np.zeros(3))
    with pytest.raises(ValueError, match="intervals=0"):
        open_loop_optimum(small, np.zeros(15), intervals=0)
    with pytest.raises(ValueError, match=r"hessian must be one of \['limited-memory', 'exact'\]"):
        open_loop_optimum(small, np.zeros(15), settings=OpenLoopSettings(hessian="bfgs"))
    with pytest.raises(ValueError, match=r"formulation must be one of \['auto', 'collocation', "
                                         r"'shooting'\], got 'shoot'"):
        open_loop_optimum(small, np.zeros(15), settings=OpenLoopSettings(formulation="shoot"))
    assert tuple(FORMULATIONS) == ("auto", "collocation", "shooting")
    with pytest.raises(ValueError, match=r"substeps=0 must be an int >= 1 \(or None for automatic\)"):
        open_loop_optimum(small, np.zeros(15),
                          settings=OpenLoopSettings(formulation="shooting", substeps=0))
    with pytest.raises(ValueError, match=r"T=-1.0 must be positive"):
        open_loop_optimum(small, np.zeros(15), -1.0)


def test_shooting_says_when_it_falls_short(readme, monkeypatch):
    p, x0 = readme
    with pytest.warns(RuntimeWarning, match="did not converge: L-BFGS-B"):
        res = open_loop_optimum(p, x0, 0.5, intervals=5, dt=0.05,
                                settings=OpenLoopSettings(formulation="shooting", substeps=1, max_iter=1))
    assert not res.success and res.iterations == 1
    # the accuracy target cannot be met within the cap on the steps per interval
    monkeypatch.setattr(openloop, "_MAX_SUBSTEPS", 1)
    with pytest.warns(RuntimeWarning, match=r"estimated relative error .* exceeds 1e-06 with 1 "
                                            r"steps per interval \(the cap\)"):
        res = open_loop_optimum(p, x0, 2.0, intervals=4, dt=0.05,
                                settings=OpenLoopSettings(formulation="shooting"))
    assert res.success and res.substeps == 1


# ----- a problem with two local optima ---------------------------------------------------
def _double_well():
    """x' = u, |u| <= 1, from x = 0: wells at x = -1 (cost +0.2) and x = +1 (cost -0.2), a
    bump just right of 0 so that the gradient at u = 0 points to the worse well."""
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    q = (x**2 - 1) ** 2 - 0.2 * x + 0.5 * ca.exp(-((x - 0.2) ** 2) / 0.02) + 0.01 * u**2
    p = pr.Problem(state=x, control=u, rhs=u, cost=q + 0.2, discount=0.0,
                   control_bounds=(-1.0, 1.0), name="double_well")
    return p, np.zeros(1)


def test_multi_start_finds_the_better_of_two_local_optima():
    p, x0 = _double_well()
    T, N = 4.0, 40
    right = pr.simulate(p, x0, T, control=lambda t: np.ones(1), method="radau", dt=0.05)
    one = open_loop_optimum(p, x0, T, intervals=N, dt=0.05,
                            settings=OpenLoopSettings(starts=("uncontrolled",)))
    both = open_loop_optimum(p, x0, T, intervals=N, dt=0.05, initial_guess={"right": right},
                             settings=OpenLoopSettings(starts=("uncontrolled",)))
    assert one.success and one.trajectory.y[-1, 0] < -0.5   # the worse well
    assert both.success and both.start == "right" and both.trajectory.y[-1, 0] > 0.5
    assert [s.name for s in both.starts] == ["right", "uncontrolled"]
    objectives = {s.name: s.objective for s in both.starts}
    assert objectives["uncontrolled"] == pytest.approx(one.objective, rel=1e-9)
    assert both.objective == min(objectives.values()) < one.objective - 0.5
    assert both.spread > 0.1 and one.spread == 0.0
    # the certificate: first-order optimal, and the quadrature against the re-simulation
    assert both.optimality < 1e-6 and both.discretization_error < 1e-2
    assert "best of 2 starts" in both.message


def test_the_lqr_start_falls_back_to_the_uncontrolled_run_and_says_so():
    # x' = u^3 has B = 0 at the set point: no LQR law, so that start is skipped.
    x, u = ca.SX.sym("x"), ca.SX.sym("u")
    p = pr.Problem(state=x, control=u, rhs=u**3, cost=x**2 + 0.01 * u**2, discount=0.0,
                   control_bounds=(-1.0, 1.0), name="cubic_input")
    res = open_loop_optimum(p, np.ones(1), 2.0, intervals=10, dt=0.05,
                            settings=OpenLoopSettings(starts=("lqr",)))
    assert [s.name for s in res.starts] == ["lqr", "uncontrolled (fallback)"]
    assert res.starts[0].status.startswith("skipped: no LQR law ((A, B) is not stabilizable")
    assert res.start == "uncontrolled (fallback)" and np.isinf(res.starts[0].objective)


def test_starts_are_validated():
    with pytest.raises(ValueError, match=r"starts must be one of \['uncontrolled', 'lqr'\], got 'zero'"):
        OpenLoopSettings(starts=("zero",))
    with pytest.raises(ValueError, match=r"names a start twice"):
        OpenLoopSettings(starts=("lqr", "lqr"))
    p, x0 = _double_well()
    with pytest.raises(ValueError, match=r"has no start: settings.starts=\(\)"):
        open_loop_optimum(p, x0, 1.0, intervals=4, settings=OpenLoopSettings(starts=()))
    with pytest.raises(TypeError, match=r"initial_guess\['a'\] must be a problems.Trajectory"):
        open_loop_optimum(p, x0, 1.0, intervals=4, initial_guess={"a": np.zeros(3)})


def test_a_feedback_below_a_local_optimum_triggers_a_reoptimization():
    from workbench.validation import validate_feedbacks

    p, x0 = _double_well()
    T, hold = 4.0, 0.1
    local = open_loop_optimum(p, x0, T, intervals=40, dt=0.01,
                              settings=OpenLoopSettings(starts=("uncontrolled",)))
    to_the_right = lambda y: np.clip(3.0 * (1.0 - y), -1.0, 1.0)
    v, res = validate_feedbacks(p, x0, {"right": to_the_right}, T, hold=hold, dt=0.01,
                                open_loop=local)
    [gap] = v.gaps
    assert res.cost < local.cost - 0.5 and res.start == "right"
    assert gap.verdict == "ok" and not v.bugs and gap.optimum == pytest.approx(res.cost)
    assert len(v.notes) == 1 and "which replaces the optimum" in v.notes[0]
    assert v.to_json()["notes"] == list(v.notes)


def test_a_violation_the_reoptimization_cannot_explain_stands(monkeypatch):
    from workbench import validation

    p, x0 = _double_well()
    T, hold = 4.0, 0.1
    local = open_loop_optimum(p, x0, T, intervals=40, dt=0.01,
                              settings=OpenLoopSettings(starts=("uncontrolled",)))
    # an optimizer that cannot leave the worse well stands in for a real violation
    monkeypatch.setattr(validation, "open_loop_optimum", lambda *a, **k: local)
    v, res = validation.validate_feedbacks(p, x0, {"right": lambda y: np.clip(3.0 * (1.0 - y), -1, 1)},
                                           T, hold=hold, dt=0.01, open_loop=local)
    assert res is local and [g.verdict for g in v.gaps] == ["bug"]
    assert "not better: the violation stands" in v.notes[0]


@pytest.fixture(scope="module")
def paper_burgers():
    from workbench.paper.settings import table2_problem, table2_settings

    return table2_problem(), table2_settings().open_loop


@pytest.mark.slow
@pytest.mark.parametrize("state, paper_objective", [("x01", 0.0202982), ("x02", 3.66413)])
def test_shooting_and_collocation_agree_on_the_paper_burgers(paper_burgers, state, paper_objective):
    """Table 2's open loop (Burgers, T = 5, 500 intervals) by both formulations: each optimal
    control re-simulated accurately (Radau, rtol 1e-10, 100 output steps per interval) is the
    oracle of its objective; both controls cost the same to within collocation's
    discretization error, and shooting reproduces the paper run's objective."""
    p, shooting = paper_burgers
    x0, T, intervals = p.initial_states[state], 5.0, 500
    hold = T / intervals
    runs = {name: open_loop_optimum(p, x0, T, intervals=intervals,
                                    settings=shooting.replace(formulation=name))
            for name in ("shooting", "collocation")}
    oracle = {name: pr.simulate(p, x0, T, control=r.control, method="radau", dt=hold / 100,
                                hold=hold, rtol=1e-10, atol=1e-12).cost
              for name, r in runs.items()}
    sho, col = runs["shooting"], runs["collocation"]
    print(f"\n{state}: shooting {sho.objective:.10g} (oracle {oracle['shooting']:.10g}, "
          f"{sho.solve_time:.1f} s), collocation {col.objective:.10g} (oracle "
          f"{oracle['collocation']:.10g}, {col.solve_time:.1f} s)")
    assert sho.success and col.success, (sho.message, col.message)
    # shooting's objective is the integral it claims (estimated error 1e-6 relative; measured
    # 6e-7 from x01, 1e-8 from x02)
    assert sho.objective == pytest.approx(oracle["shooting"], rel=2e-6)
    assert sho.objective == pytest.approx(paper_objective, rel=2e-6)  # printed to 6 digits
    # collocation's quadrature carries its own discretization error (the bang-bang switches)
    assert col.objective == pytest.approx(oracle["collocation"], rel=COLLOCATION_RTOL)
    # the same optimum: the true costs of the two controls agree (measured 3e-10)
    assert oracle["collocation"] == pytest.approx(oracle["shooting"], rel=1e-6)
    assert oracle["shooting"] <= oracle["collocation"] * (1 + 1e-6)


def test_a_cached_library_loads_only_from_a_private_cache(tmp_path, monkeypatch):
    """Loading a compiled step runs its code: a cache folder others may write is not used
    (the interpreter runs instead), and neither is a library file others may write."""
    import os
    import shutil

    import casadi as ca

    from workbench import openloop

    if shutil.which("gcc") is None and shutil.which("cc") is None:
        pytest.skip("no C compiler")
    x = ca.SX.sym("x")
    fn = ca.Function("private_cache_probe", [x], [2 * x])
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path))
    os.chmod(tmp_path, 0o700)
    compiled, ok = openloop._compile([fn], "probe")
    assert ok and float(compiled[0](3.0)) == 6.0
    library = next((tmp_path / "hjbmor" / "openloop").glob("probe_*.so"))
    os.chmod(library, 0o666)  # world-writable: someone could have replaced it
    assert openloop._compile([fn], "probe") == ([fn], False)
    os.chmod(library, 0o600)
    os.chmod(tmp_path / "hjbmor", 0o777)  # a folder others may write
    assert openloop._compile([fn], "probe") == ([fn], False)
    os.chmod(tmp_path / "hjbmor", 0o700)
    assert openloop._compile([fn], "probe")[1]
