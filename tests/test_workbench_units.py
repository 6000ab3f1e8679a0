"""Workbench building blocks against exact answers: the full-order HJB feedback, the
open-loop check's verdicts, registries, settings, problem specs, the import boundary."""
import dataclasses
import os
import pathlib
import subprocess
import sys
import types

import numpy as np
import pytest

import hjb
import problems
import reduction
from workbench import GridHJB
from workbench.feedback import HJBFeedback, outside_fraction
from workbench.openloop import OpenLoopResult
from workbench.problemspec import ProblemSpec
from workbench.registry import BASELINES, INTEGRATORS, METHODS, PROBLEMS, SOLVERS, Registry
from workbench.settings import ReductionSettings
from workbench.studies import StudySettings, study
from workbench.validation import _gap, validate_feedbacks

ROOT = pathlib.Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def linear():
    p = problems.advection_diffusion(n=21)
    basis = reduction.riccati_basis(p, 3)
    red = reduction.reduced_lqr(p, basis)
    return p, basis, red


def test_hjb_feedback_is_the_discrete_argmin_of_the_hamiltonian(linear, rng):
    """With Dv_l = 2 P_l z (exact reduced value z'P_l z), f = Ax + Bu and g = x'Qx + R u^2,
    the Hamiltonian is a parabola in u: its argmin over the set is the control nearest to
    the clipped minimizer u* = -B'W Dv_l / (2R)."""
    p, basis, red = linear
    lin = p.linearize()
    controls = np.linspace(-2, 2, 41)[:, None]
    fb = HJBFeedback(problem=p, W=basis.W, gradient=lambda Z: 2 * Z @ red.P, controls=controls)
    X = rng.uniform(-0.4, 0.4, (30, p.n))
    U, H = fb.values(X)
    p_full = 2 * (X @ basis.W) @ red.P @ basis.W.T  # (N, n): W Dv_l(W'x)
    u_star = np.clip(-(p_full @ lin.B[:, 0]) / (2 * lin.R[0, 0]), -2, 2)
    expected = controls[np.argmin(np.abs(controls[:, 0][None, :] - u_star[:, None]), axis=1)]
    np.testing.assert_array_equal(U, expected)
    # the minimized Hamiltonian equals f . Dv + g at that control
    Hx = np.einsum("nj,nj->n", p.f(X, U), p_full) + p.g(X, U)
    np.testing.assert_allclose(H, Hx, rtol=1e-12, atol=1e-14)
    assert fb(X[0]).shape == (1,) and fb(X[0])[0] == U[0, 0]


def test_feedback_from_solution_uses_the_basis_gradient_and_control_set(linear):
    p, basis, _ = linear
    b1 = basis.truncate(1)
    model = reduction.project(p, b1)
    lo, hi = reduction.reduced_box(b1, 0.2)
    controls = np.linspace(-2, 2, 21)[:, None]
    sol = hjb.solve(model.f, model.g, hjb.Grid.uniform(lo, hi, (41,)), controls,
                    discount=p.discount, settings=hjb.GridSettings(progress=False))
    fb = HJBFeedback.from_solution(p, b1, sol)
    np.testing.assert_array_equal(fb.W, b1.W)
    np.testing.assert_array_equal(fb.controls, sol.controls)
    x = 0.1 * np.ones(p.n)
    np.testing.assert_array_equal(fb.gradient(b1.reduce(x)[None]), sol.gradient(b1.reduce(x)[None]))
    coarse = HJBFeedback.from_solution(p, b1, sol, controls=np.array([-1.0, 0.0, 1.0]))
    assert coarse.controls.shape == (3, 1) and coarse(x)[0] in (-1.0, 0.0, 1.0)
    assert {f.name for f in dataclasses.fields(HJBFeedback) if f.init} == {
        "problem", "W", "gradient", "controls", "minimizer", "W_rhs", "box"}
    np.testing.assert_array_equal(fb.box[0], sol.grid.lo)
    np.testing.assert_array_equal(fb.box[1], sol.grid.hi)
    with pytest.raises(ValueError, match=r"solution is a 1-D value function but the basis has 3 vectors"):
        HJBFeedback.from_solution(p, basis, sol)
    with pytest.raises(ValueError, match=r"controls must have shape \(K, 1\)"):
        HJBFeedback.from_solution(p, b1, sol, controls=np.zeros((3, 2)))
    with pytest.raises(ValueError, match=r"basis.W must have shape \(11, l\) for a problem with n = 11, got shape \(21, 1\)"):
        HJBFeedback.from_solution(problems.advection_diffusion(n=11), b1, sol)


def test_outside_fraction(linear):
    p, basis, _ = linear
    lo, hi = reduction.reduced_box(basis, 0.2)
    inside = reduction.cube_samples(p.n, 0.2, 20, seed=1)
    assert outside_fraction(basis.W, lo, hi, inside) == 0.0  # the paper's box contains the cube
    assert outside_fraction(basis.W, lo, hi, 10 * inside) > 0.5


def _optimum(cost, objective=None, success=True):
    return dict(cost=cost, objective=cost if objective is None else objective, success=success)


def test_gap_verdicts():
    opt = _optimum(1.0, objective=0.999)  # transcription discrepancy 1e-3
    assert _gap("a", "x", 1.05, 1.0, True, opt, 1e-4).verdict == "ok"
    assert _gap("a", "x", 0.9995, 1.0, True, opt, 1e-4).verdict == "ok"  # within 1.1e-3
    bug = _gap("a", "x", 0.99, 1.0, True, opt, 1e-4)
    assert bug.verdict == "bug" and "BUG" in bug.message and bug.tolerance == pytest.approx(1.1e-3)
    assert _gap("LQR", "x", 0.8, 12.0, False, opt, 1e-4).verdict == "unbounded"
    assert _gap("a", "x", 0.5, 1.0, True, _optimum(1.0, success=False), 1e-4).verdict == "no optimum"


def test_validate_feedbacks_on_a_small_problem():
    """Clipped LQR and u = 0 stay above the bounded optimum; an optimum that is not optimal
    (inflated by hand) is beaten by a feedback, re-optimized from its control and replaced;
    unbounded LQR is not compared."""
    p = problems.advection_diffusion(n=11, discount=0.5, control_bounds=(-0.3, 0.3))
    lin = p.linearize()
    lq = reduction.lqr(lin.A, lin.B, lin.Q, lin.R, discount=p.discount)
    x0 = 0.3 * lin.B[:, 0]
    feedbacks = {
        "clipped LQR": lambda y: np.clip(-lq.K @ y, -0.3, 0.3),
        "zero": lambda y: np.zeros(1),
        "LQR": lambda y: -lq.K @ y,
    }
    res, opt = validate_feedbacks(p, x0, feedbacks, 2.0, hold=0.1, state="B")
    assert opt.success and len(opt.u) == 20
    verdict = {g.name: g.verdict for g in res.gaps}
    assert verdict == {"clipped LQR": "ok", "zero": "ok", "LQR": "unbounded"}
    assert all(g.gap > -g.tolerance for g in res.gaps if g.bounded)
    assert res.to_json()["bugs"] == []
    fake = dataclasses.replace(opt, cost=opt.cost * 1.5, objective=opt.cost * 1.5)
    res2, again = validate_feedbacks(p, x0, {"clipped LQR": feedbacks["clipped LQR"]}, 2.0,
                                     hold=0.1, open_loop=fake)
    assert [g.verdict for g in res2.gaps] == ["ok"] and res2.to_json()["bugs"] == []
    assert again.start == "clipped LQR" and again.cost == pytest.approx(opt.cost, rel=1e-6)
    assert "which replaces the optimum" in res2.notes[0]
    with pytest.raises(ValueError, match="T=2.0 must be a positive multiple of hold=0.3"):
        validate_feedbacks(p, x0, feedbacks, 2.0, hold=0.3)
    with pytest.raises(ValueError, match=r"integrator must be one of \['radau', 'bdf'\], got 'euler'"):
        validate_feedbacks(p, x0, feedbacks, 2.0, hold=0.1, integrator="euler")
    assert isinstance(opt, OpenLoopResult)


# -- registries -------------------------------------------------------------------------------
def test_registry_is_lookup_and_validation():
    reg = Registry("color", {"red": 1, "blue": "math:pi"})
    assert reg.names == ("red", "blue") and "red" in reg and "green" not in reg and len(reg) == 2
    assert reg["red"] == 1 and reg["blue"] == pytest.approx(np.pi)  # "module:attribute" imported
    with pytest.raises(ValueError, match=r"^color must be one of \['red', 'blue'\], got 'green'$"):
        reg["green"]
    with pytest.raises(ValueError, match=r"^shade must be one of"):
        reg.check("green", what="shade")


def test_registries_match_what_they_dispatch_to():
    from reduction.basis import BASIS_METHODS
    from problems import SIMULATION_METHODS

    from workbench import GridHJB, PolynomialHJB
    from workbench.openloop import FORMULATIONS
    from workbench.registry import INDEX_SETS, MINIMIZERS, OPEN_LOOP_FORMULATIONS

    assert set(METHODS) == set(BASIS_METHODS)
    assert SOLVERS["grid"] is GridHJB and SOLVERS["polynomial"] is PolynomialHJB
    assert all(SOLVERS[name].solver == name for name in SOLVERS)
    # the owners' lists, read (not copied): one list per concept
    assert MINIMIZERS.names == tuple(hjb.MINIMIZERS) and INDEX_SETS.names == tuple(hjb.INDEX_SETS)
    assert OPEN_LOOP_FORMULATIONS.names == tuple(FORMULATIONS)
    assert MINIMIZERS.describe("exact") == hjb.MINIMIZERS["exact"]
    assert set(INTEGRATORS) <= set(SIMULATION_METHODS)
    for name in PROBLEMS:
        assert callable(PROBLEMS[name]) and PROBLEMS[name] is getattr(problems, name)
    for name in BASELINES:
        assert callable(BASELINES[name])
    with pytest.raises(ValueError, match=r"solver must be one of \['grid', 'polynomial'\], got 'polynomal'"):
        ReductionSettings().with_hjb("polynomal")


# -- settings -----------------------------------------------------------------------------------
def test_settings_validation_names_the_argument():
    with pytest.raises(ValueError, match=r"methods entry must be one of \['POD', 'PODadj', 'BT', 'Ricc'\], got 'PCA'"):
        ReductionSettings(methods=("PCA",))
    with pytest.raises(ValueError, match=r"hjb has no solver for ranks \[5\]"):
        ReductionSettings(ranks=(1, 5))
    with pytest.raises(TypeError, match=r"hjb\[2\] must be a workbench.GridHJB or PolynomialHJB, got int"):
        ReductionSettings(hjb={1: GridHJB(41), 2: 15, 3: GridHJB(9)})
    with pytest.raises(ValueError, match=r"box must be one of \['paper', 'trajectories'\]"):
        ReductionSettings(box="cube")
    with pytest.raises(ValueError, match=r"controls=\(lo, hi, count\) needs finite lo < hi"):
        ReductionSettings(controls=(1.0, -1.0, 5))
    with pytest.raises(ValueError, match="hold=0.015 must be a positive multiple of dt=0.01"):
        StudySettings(dt=0.01, hold=0.015)
    with pytest.raises(ValueError, match=r"integrator must be one of \['radau', 'bdf'\], got 'euler'"):
        StudySettings(integrator="euler")
    with pytest.raises(ValueError, match=r"baselines entry must be one of"):
        StudySettings(baselines=("LQG",))
    with pytest.raises(TypeError, match="settings must be an hjb.GridSettings, got PolynomialSettings"):
        GridHJB(15, hjb.PolynomialSettings())
    with pytest.raises(ValueError, match=r"nodes=1 must be an int >= 2"):
        GridHJB(1)
    fine = hjb.GridSettings(tol=1e-7, interpolation="linear", progress=False)
    s = ReductionSettings(controls=(-1, 1, 5)).with_hjb(settings=fine)
    assert all(e.settings == fine for _, e in s.hjb) and s.solver == "grid"
    assert [e.nodes for _, e in s.hjb] == [41, 15, 9]  # the nodes per axis are kept
    assert s.controls == ((-1.0, 1.0, 5),)
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.a = 0.3


def test_study_checks_its_arguments_before_computing():
    p = problems.advection_diffusion(n=11, control_bounds=(-np.inf, np.inf))
    with pytest.raises(ValueError, match=r"unbounded controls .* pass controls=\(lo, hi, count\)"):
        study(p, {"x": np.ones(11)}, dry_run=True)
    q = problems.advection_diffusion(n=11)
    with pytest.raises(ValueError, match=r"has no initial_states; pass initial_states="):
        study(dataclasses.replace(q, initial_states={}), dry_run=True)
    with pytest.raises(ValueError, match=r"hjb has no solver for ranks \[3\]"):
        study(q, {"x": np.ones(11)}, ranks=(1, 2, 3), hjb={1: GridHJB(41), 2: GridHJB(9)}, dry_run=True)
    with pytest.raises(TypeError, match=r"hjb must be 'grid' or 'polynomial'"):
        study(q, {"x": np.ones(11)}, hjb=15, dry_run=True)
    with pytest.raises(ValueError, match=r"jobs=0 must be a positive int"):
        study(q, {"x": np.ones(11)}, jobs=0, dry_run=True)
    with pytest.raises(TypeError, match="problem must be a problems.Problem"):
        study("burgers", dry_run=True)
    assert study(q, {"x": np.ones(11)}, hjb={1: GridHJB(41), 2: GridHJB(9)}, dry_run=True) is None


# -- problem specs --------------------------------------------------------------------------------
def test_problem_spec_rebuilds_the_same_problem_and_fingerprints_its_content(rng):
    import workbench.problemspec as ps

    p = problems.burgers(n=15)
    spec = ProblemSpec.from_problem(p)
    assert spec.build() is p  # the registered object in the process that made the spec
    ps._BUILT.clear()  # a worker's view: only the payload
    q = spec.build()
    assert q is not p and q.n == p.n and list(q.initial_states) == list(p.initial_states)
    assert q.mesh == p.mesh and q.name == p.name and q.discount == p.discount
    Y, U = rng.normal(size=(6, p.n)), rng.normal(size=(6, 1))
    np.testing.assert_array_equal(q.f(Y, U), p.f(Y, U))  # same operations, same bits
    np.testing.assert_array_equal(q.g(Y, U), p.g(Y, U))
    np.testing.assert_array_equal(q.h(Y), p.h(Y))
    np.testing.assert_array_equal(q.linearize().A, p.linearize().A)
    assert ProblemSpec.from_problem(problems.burgers(n=15)).fingerprint == spec.fingerprint  # deterministic
    assert ProblemSpec.from_problem(problems.burgers(n=15, discount=0.5)).fingerprint != spec.fingerprint
    moved = dataclasses.replace(p, initial_states={"x01": 2 * p.initial_states["x01"]})
    assert ProblemSpec.from_problem(moved).fingerprint != spec.fingerprint
    # what a report reads about the problem comes from the payload, nothing is built
    ps._BUILT.clear()
    assert (spec.n, spec.discount, list(spec.initial_states)) == (p.n, p.discount, list(p.initial_states))
    np.testing.assert_array_equal(spec.initial_states["x02"], p.initial_states["x02"])
    assert not ps._BUILT
    ps._BUILT.clear()
    middle = len(spec.payload) // 2  # inside the stored arrays: the zip's checksum fails
    bad = dataclasses.replace(spec, payload=spec.payload[:middle] + bytes([spec.payload[middle] ^ 1])
                              + spec.payload[middle + 1:])
    with pytest.raises(ValueError, match=r"payload is corrupt|payload does not match its fingerprint"):
        bad.build()
    other = dataclasses.replace(spec, payload=ProblemSpec.from_problem(moved).payload)
    ps._BUILT.clear()
    with pytest.raises(ValueError, match=r"payload does not match its fingerprint"):
        other.build()


def test_problem_spec_is_the_saved_file_without_pickle(tmp_path):
    """The payload is the container problems.save writes (read with allow_pickle=False), the
    fingerprint the digest of its content; the module uses no pickle."""
    import io

    import workbench.problemspec as ps
    from problems import problem_state
    from problems.container import content_digest

    p = problems.burgers(n=9)
    spec = ProblemSpec.from_problem(p)
    with np.load(io.BytesIO(spec.payload), allow_pickle=False) as data:
        assert "__header__" in data.files and data["casadi"].dtype == np.uint8
    assert spec.fingerprint == content_digest("Problem", *problem_state(p, mesh=True))
    (tmp_path / "p.npz").write_bytes(spec.payload)
    q = problems.load(tmp_path / "p.npz")
    assert q.mesh == p.mesh and ProblemSpec.from_problem(q).fingerprint == spec.fingerprint
    assert ProblemSpec.from_problem(problems.load(problems.save(p, tmp_path / "again.npz"))).fingerprint \
        == spec.fingerprint
    source = pathlib.Path(ps.__file__).read_text()
    assert "import pickle" not in source and "pickle." not in source
    mesh_like = types.SimpleNamespace(n=p.n)  # a Problem takes it; a file cannot hold it
    with pytest.raises(TypeError, match=r"mesh of type SimpleNamespace: only \['Mesh1D', 'Mesh2D'\]"):
        ProblemSpec.from_problem(dataclasses.replace(p, mesh=mesh_like))


def _numbers_in_a_worker(spec, Y, U):
    import workbench.problemspec as ps

    assert not ps._BUILT  # a fresh process: the problem comes from the payload
    q = spec.build()
    return q.f(Y, U), q.g(Y, U), q.at(nu=0.25).f(Y, U), q.linearize().A


def test_a_worker_process_rebuilds_the_same_numbers_to_the_last_bit(rng):
    import concurrent.futures
    import multiprocessing

    p = problems.parametric_burgers(n=12)
    spec = ProblemSpec.from_problem(p)
    Y, U = rng.normal(size=(4, p.n)), rng.normal(size=(4, 1))
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        got = pool.submit(_numbers_in_a_worker, spec, Y, U).result(timeout=120)
    for a, b in zip(got, (p.f(Y, U), p.g(Y, U), p.at(nu=0.25).f(Y, U), p.linearize().A)):
        np.testing.assert_array_equal(a, b)


def test_problem_spec_of_a_parametric_problem_keeps_its_parameters(rng):
    import workbench.problemspec as ps

    p = problems.parametric_burgers(n=8, coefficient=(4.0, 6.0))
    spec = ProblemSpec.from_problem(p)  # was: CasADi's "variables [nu] are free"
    ps._BUILT.clear()
    q = spec.build()
    assert [(a.name, a.default, a.bounds) for a in q.parameters] == [
        (a.name, a.default, a.bounds) for a in p.parameters]
    Y, U = rng.normal(size=(5, p.n)), rng.normal(size=(5, 1))
    for values in ({}, {"nu": 0.25}, {"nu": 0.1, "coefficient": 6.0}):
        np.testing.assert_array_equal(q.at(**values).f(Y, U), p.at(**values).f(Y, U))
        np.testing.assert_array_equal(q.at(**values).g(Y, U), p.at(**values).g(Y, U))
    assert ProblemSpec.from_problem(problems.parametric_burgers(n=8, coefficient=(4.0, 6.0))).fingerprint \
        == spec.fingerprint
    wider = problems.parametric_burgers(n=8, nu=(0.1, 0.4), coefficient=(4.0, 6.0))
    assert ProblemSpec.from_problem(wider).fingerprint != spec.fingerprint  # the ranges are content


# -- the import boundary --------------------------------------------------------------------------
def test_import_workbench_is_light_and_names_load_on_use():
    code = ("import sys, workbench; "
            "heavy = [m for m in ('matplotlib', 'dask', 'distributed', 'casadi', 'numba', 'workbench.paper') "
            "if m in sys.modules]; "
            "assert heavy == [], heavy; "
            "assert set(workbench.__all__) <= set(dir(workbench)); "
            "assert callable(workbench.study) and workbench.HJBFeedback.__module__ == 'workbench.feedback'; "
            "assert 'matplotlib' not in sys.modules; print('ok')")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0 and proc.stdout.strip() == "ok", proc.stderr


def test_study_figures_leave_the_matplotlib_backend_alone(tmp_path):
    code = ("import matplotlib; matplotlib.use('svg'); from workbench.figures import new_figure, save; "
            "fig, ax = new_figure(1, 1); ax[0, 0].plot([0, 1], [1, 0]); "
            f"save(fig, __import__('pathlib').Path({str(tmp_path / 'f.png')!r})); "
            "print(matplotlib.get_backend(), 'matplotlib.pyplot' in __import__('sys').modules)")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["svg", "False"]
    assert (tmp_path / "f.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_the_snapshot_integrator_auto_never_asks_for_a_refused_euler_run():
    from workbench.pipeline import full_basis
    from workbench.problemspec import ProblemSpec
    from workbench.settings import ReductionSettings

    p = problems.burgers(n=20)
    limit = problems.euler_step_limit(p)
    assert ReductionSettings().snapshot_integrator == "auto"
    with pytest.raises(ValueError, match=r"snapshot_integrator must be one of \['euler', 'radau', "
                                         r"'bdf'\], got 'rk4' \(or an optional entry: \['auto'\]\)"):
        ReductionSettings(snapshot_integrator="rk4")
    # explicit Euler beyond its limit is refused by simulate; 'auto' takes Radau there
    with pytest.raises(ValueError, match="method='radau'"):
        problems.simulate(p, np.zeros(p.n), 0.1, control=lambda t: np.ones(1), method="euler",
                          dt=2 * limit)
    spec = ProblemSpec.from_problem(p)
    fine = full_basis(spec, "POD", 1.0, 0.5 * limit, "auto")
    coarse = full_basis(spec, "POD", 1.0, 2 * limit, "auto")
    assert fine.info["integrator"] == "euler" and coarse.info["integrator"] == "radau"
    assert "exceeds 0.95 times explicit Euler's stability limit" in coarse.info["integrator_reason"]


def _diagnosed(**change):
    numbers = dict(cost={"x": 0.48}, reduced_cost={"x": 0.37}, reduced_snapped_lqr_l={"x": 0.33},
                   predicted_value={"x": 0.355}, snapped_lqr_l={"x": 0.34}, converged=True,
                   initial_projection_error={"x": 0.89}, abscissa=0.1076, abscissa_full_lqr=0.1076,
                   half_discount=0.25)
    return dict(numbers, **change)


def test_the_cause_of_a_bad_feedback_follows_its_numbers():
    from workbench.report import cause

    # c - s = 0.48 - 0.34 = 0.14 = (r - q) + ((c - r) - (s - q)) = 0.04 (HJB) + 0.10 (reduction)
    assert cause(_diagnosed(), "x", 0.36) == (
        "mainly the reduction error: it costs 0.4800, +0.140 against the reduced LQR law snapped to the "
        "control set in the same coordinates (0.3400); of that +0.100 is the reduction error along the "
        "closed loops (on the reduced model the feedback costs 0.3700 and that law 0.3300) and +0.040 the "
        "reduced HJB solution's (V_l(W'x0) = 0.3550) (|x0 - V W'x0| / |x0| = 0.89; A - B K_l W' has "
        "spectral abscissa +0.108, the full LQR's)")
    # the HJB part larger (and not converged): 0.40 - 0.34 = 0.06 = 0.04 + 0.02
    text = cause(_diagnosed(cost={"x": 0.40}, converged=False), "x", 0.36)
    assert text.startswith("mainly the reduced HJB solution: it costs 0.4000, +0.060 against")
    assert "of that +0.020 is the reduction error" in text and "(V_l(W'x0) = 0.3550, not converged)" in text
    # the reduced law leaves an unstable mode of the full model: the basis, first
    text = cause(_diagnosed(abscissa=0.6), "x", 0.36)
    assert text.startswith("A - B K_l W' (the full linearization under the reduced LQR law) has spectral "
                           "abscissa +0.6, above the full LQR's +0.108 and discount/2 = 0.25: the basis "
                           "does not stabilize the full model; it costs 0.4800, +0.140 against")
    assert text.count("spectral abscissa") == 1  # not repeated in the notes
    # the same coordinates cannot beat no control with the snapped linear law
    text = cause(_diagnosed(snapped_lqr_l={"x": 0.37}), "x", 0.36)
    assert text.startswith("even the reduced LQR law snapped to the control set costs 0.3700 in these "
                           "coordinates, no less than no control (0.3600): the basis and control set; it costs")
    # unstable, but below discount/2 (finite discounted cost): not named as the cause
    assert cause(_diagnosed(abscissa=0.2, abscissa_full_lqr=0.1), "x", 0.36).startswith("mainly")
    # no reduced LQR law (the reduced model not stabilizable): the reduced prediction only
    nan = float("nan")
    text = cause(_diagnosed(snapped_lqr_l={"x": nan}, reduced_snapped_lqr_l={"x": nan},
                            reduced_lqr_error="ValueError: not stabilizable"), "x", 0.36)
    assert text == ("the reduced model predicts 0.3700 (V_l(W'x0) = 0.3550) but the full closed loop costs "
                    "0.4800 (reduction error along the closed loop, +0.110; |x0 - V W'x0| / |x0| = 0.89; "
                    "no reduced LQR law: ValueError: not stabilizable)")
    # no full LQR to compare with: an abscissa at or above discount/2 is the basis'
    assert cause(_diagnosed(abscissa=0.3, abscissa_full_lqr=nan), "x", 0.36).startswith(
        "A - B K_l W' (the full linearization under the reduced LQR law) has spectral abscissa +0.3, "
        "no full LQR to compare with, at or above discount/2 = 0.25: the basis does not stabilize")
    # the feedback's reduced closed loop failed (a diagnostic run that blew up): no split with nan
    text = cause(_diagnosed(reduced_cost={"x": nan}), "x", 0.36)
    assert text == ("it costs 0.4800; on the reduced model its closed loop failed (no finite cost), so its "
                    "excess cannot be split into reduction error and HJB solution (|x0 - V W'x0| / |x0| = 0.89)")
    assert "nan" not in text
    # a case without the diagnosis (failed, or from an older cache): nothing to say
    assert cause({"cost": {"x": 1.0}}, "x", 0.36) is None
