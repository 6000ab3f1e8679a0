"""hjb.solve's guardrails: bounded phases, time limit, dt checks, grid validation, NaN safety,
and the recomputing storage mode (bitwise the stored mode's values)."""
import os
import re
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import numpy as np
import pytest

import hjb
import hjb.solver as solver
from hjb.testing import linear_quadratic, manufactured

ROOT = Path(__file__).resolve().parents[1]


# ----- a problem whose dynamics blow up on a too-large box -------------------------------
def _blowup_f(X, U):
    # x1' = 0.8 (exp(x1) - 1) + u blows up in finite time for x1 > log(3.5) whatever |u| <= 2.
    return np.stack([0.8 * (np.exp(X[:, 0]) - 1.0) + U[:, 0], X[:, 0] - X[:, 1]], axis=1)


def _blowup_g(X, U):
    return (X**2).sum(axis=1) + 0.1 * U[:, 0] ** 2


BLOWUP_CONTROLS = np.linspace(-2.0, 2.0, 21)


def _blowup_grid(L):
    return hjb.Grid.uniform([-L, -L], [L, L], [21, 21])


def test_blowup_problem_converges_on_a_small_box():
    sol = hjb.solve(_blowup_f, _blowup_g, _blowup_grid(1.0), BLOWUP_CONTROLS,
                    settings=hjb.GridSettings(progress=False))
    assert sol.converged and sol.status == "converged" and sol.phase == ""


def test_blowup_on_too_large_box_stops_at_max_iterations_with_the_phase():
    # the snapped LQR start is improper: the discounted starts take the 5 steps
    with pytest.warns(hjb.ConvergenceWarning,
                      match=r"policy iteration stopped after 5 steps \(max_iterations=5\)"):
        sol = hjb.solve(_blowup_f, _blowup_g, _blowup_grid(12.0), BLOWUP_CONTROLS,
                        settings=hjb.GridSettings(max_iterations=5, progress=False))
    assert not sol.converged and sol.status == "max_iterations"
    assert sol.phase == "policy iteration" and sol.phase in sol.message
    assert "improper policy" in sol.message and "discounted at rate" in sol.message
    assert "no progress" in sol.message and "shrink it" in sol.message
    assert sol.iterations <= 5 and np.all(np.isfinite(sol.values))


@pytest.mark.parametrize("method, phase", [("policy", "repair value iteration"),
                                           ("value", "value iteration")])
def test_blowup_on_too_large_box_stops_at_time_limit(method, phase):
    # Without a time limit both would run 100000 sweeps per phase.
    with pytest.warns(hjb.ConvergenceWarning, match=rf"{phase} stopped after \d+ sweeps "
                                                    r"\(time_limit=0.5 s, after"):
        sol = hjb.solve(_blowup_f, _blowup_g, _blowup_grid(12.0), BLOWUP_CONTROLS,
                        settings=hjb.GridSettings(method=method, time_limit=0.5, progress=False))
    assert not sol.converged and sol.status == "time_limit" and sol.phase == phase
    assert sol.iterations == len(sol.residuals) > 0


@pytest.mark.parametrize("method, phase", [("policy", "repair value iteration"),
                                           ("value", "value iteration")])
def test_blowup_with_the_default_caps_stops_as_stalled(method, phase):
    # The default caps are 100000 sweeps per phase: the stall check gives up after a few
    # thousand, when the last window's rate cannot reach tol within the cap.
    with pytest.warns(hjb.ConvergenceWarning, match=rf"{phase} stopped after \d+ sweeps \(stalled: "
                                                    r"the best residual (went from .* beyond the cap|stayed at .* no progress)"):
        sol = hjb.solve(_blowup_f, _blowup_g, _blowup_grid(12.0), BLOWUP_CONTROLS,
                        settings=hjb.GridSettings(method=method, progress=False))
    assert not sol.converged and sol.status == "stalled" and sol.phase == phase
    window = solver._stall_window(np.exp(-sol.discount * sol.dt))
    assert sol.iterations <= (solver.MAX_RESTARTS + 1) * 3 * window
    assert sol.iterations == len(sol.residuals) and np.all(np.isfinite(sol.values))
    assert "shrink it" in sol.message


def test_a_slow_discounted_contraction_is_not_taken_for_a_stall():
    # f = 0, g = x^2, discount 0.02, dt = 0.01: value iteration contracts by exactly
    # beta = exp(-2e-4) per sweep, about 50000 sweeps to tol; V = x^2 / 0.02.
    grid = hjb.Grid.uniform([-1], [1], [41])
    sol = hjb.solve(lambda X, U: 0.0 * X, lambda X, U: X[:, 0] ** 2, grid, np.linspace(-1, 1, 3),
                    discount=0.02,
                    settings=hjb.GridSettings(method="value", dt=0.01, scheme="euler", progress=False))
    window = solver._stall_window(np.exp(-0.02 * 0.01))
    assert sol.converged and sol.status == "converged" and sol.iterations > 2 * window
    np.testing.assert_allclose(sol.values, grid.nodes()[:, 0] ** 2 / 0.02, rtol=1e-4, atol=1e-6)


def test_progress_false_silences_progress_but_not_the_warning(capsys, monkeypatch):
    monkeypatch.setattr(solver, "_PROGRESS_AFTER", 0.0)
    monkeypatch.setattr(solver, "_PROGRESS_EVERY", 0.0)
    with pytest.warns(hjb.ConvergenceWarning, match="not converged"):
        hjb.solve(_blowup_f, _blowup_g, _blowup_grid(12.0), BLOWUP_CONTROLS,
                  settings=hjb.GridSettings(max_iterations=3, progress=False))
    assert capsys.readouterr().err == ""
    with pytest.warns(hjb.ConvergenceWarning, match="not converged"):
        hjb.solve(_blowup_f, _blowup_g, _blowup_grid(12.0), BLOWUP_CONTROLS,
                  settings=hjb.GridSettings(max_iterations=3, progress=True))
    assert "improper policy, discounted start: iteration" in capsys.readouterr().err


def test_warmup_is_bounded_by_max_iterations_and_hands_over():
    # x' = u, g = x^2: no LQR policy (g has no curvature in u), so value iteration warms up.
    f = lambda X, U: U.copy()
    g = lambda X, U: X[:, 0] ** 2
    grid = hjb.Grid.uniform([-1], [1], [81])
    controls = np.linspace(-1, 1, 21)
    ref = hjb.solve(f, g, grid, controls, settings=hjb.GridSettings(progress=False))
    warm = re.search(r"from the policy of (\d+) value-iteration sweeps", ref.message)
    assert ref.converged and warm and int(warm.group(1)) > 10
    # Bounded warm-up: its policy goes to policy iteration, which still converges.
    sol = hjb.solve(f, g, grid, controls,
                    settings=hjb.GridSettings(max_iterations=10, progress=False))
    assert sol.converged and "the policy of 10 value-iteration sweeps" in sol.message
    assert np.abs(sol.values - ref.values).max() < 1e-8 * np.abs(ref.values).max()
    # On the blow-up box (no LQR policy either: g has no u term) the warm-up is cut short
    # and hands an improper policy over; the discounted start makes it proper and policy
    # iteration reaches a fixed point (with the default caps the warm-up itself diverges
    # there and the solve stops as stalled, test_blowup_with_the_default_caps_stops_as_stalled).
    sol = hjb.solve(_blowup_f, lambda X, U: (X**2).sum(axis=1), _blowup_grid(12.0), BLOWUP_CONTROLS,
                    settings=hjb.GridSettings(max_iterations=3, progress=False))
    assert sol.converged and sol.residual <= sol.tol and "the policy of 3 value-iteration sweeps" in sol.message
    assert "improper policy" in sol.message and "discounted at rate" in sol.message
    assert sol.iterations <= 3 * (solver.MAX_RESTARTS + 3) and np.all(np.isfinite(sol.values))


def test_time_limit_during_setup_gives_nan_values():
    p = manufactured(2)
    with pytest.warns(hjb.ConvergenceWarning, match="setup stopped while computing"):
        sol = hjb.solve(p.f, p.g, p.grid(11), p.controls, discount=p.discount,
                        settings=hjb.GridSettings(time_limit=1e-9, progress=False))
    assert not sol.converged and sol.status == "time_limit" and sol.phase == "setup"
    assert sol.iterations == 0 and np.all(np.isnan(sol.values))
    X = p.test_points(5)
    assert np.all(np.isnan(sol.value(X))) and np.all(np.isnan(sol.feedback(X)))


@pytest.mark.parametrize("bad", [0.0, -1.0, np.inf, "1"])
def test_time_limit_is_validated(bad):
    p = manufactured(1)
    error = TypeError if isinstance(bad, str) else ValueError
    with pytest.raises(error, match="time_limit"):
        hjb.solve(p.f, p.g, p.grid(11), p.controls, discount=p.discount,
                  settings=hjb.GridSettings(time_limit=bad))


def test_reduced_blowup_problem_on_the_papers_box_is_flagged():
    # The reported case in small: an exp reaction (Bratu type), balanced truncation l = 3,
    # the paper's box at a = 0.6 lifts to |V y|_inf ~ 27 where exp(w) blows up.
    import problems
    import reduction
    from reduction.box import BoxWarning

    p = problems.reaction_diffusion_2d(n=10, reaction="exp")
    basis = reduction.compute_basis(p, "BT", 3)
    with pytest.warns(BoxWarning, match=r"lifts to full states with \|V y\|_inf up to .* a at "
                                        r"its corners \(a=0.6"):
        lo, hi = reduction.reduced_box(basis, 0.6)
    model = reduction.project(p, basis)
    with pytest.warns(hjb.ConvergenceWarning, match=r"stopped after \d+ (sweeps|steps) "
                                                    r"\((max_iterations=10|time_limit=30 s)"):
        sol = hjb.solve(model.f, model.g, hjb.Grid.uniform(lo, hi, [7, 7, 7]),
                        np.linspace(-5, 5, 11), discount=p.discount,
                        settings=hjb.GridSettings(max_iterations=10, time_limit=30.0, progress=False))
    assert not sol.converged and sol.phase in sol.message
    assert sol.status in ("max_iterations", "time_limit")


# ----- the time step ------------------------------------------------------------------------
LQ = linear_quadratic([[0, 1], [-0.5, -0.2]], [[0], [1]], np.eye(2), [[1.0]], discount=0.5)
LQ_GRID = hjb.Grid.uniform([-1, -1], [1, 1], [21, 21])
LQ_CONTROLS = np.linspace(-3, 3, 31)


def test_default_dt_records_its_courant_number_and_feet_outside():
    sol = hjb.solve(LQ.f, LQ.g, LQ_GRID, LQ_CONTROLS, discount=0.5,
                    settings=hjb.GridSettings(progress=False))
    assert sol.courant == pytest.approx(0.5)
    assert 0.0 <= sol.feet_outside < 0.2  # a layer at the outflow boundary
    fast = hjb.solve(LQ.f, LQ.g, LQ_GRID, LQ_CONTROLS, discount=0.5,
                     settings=hjb.GridSettings(progress=False, dt=4 * sol.dt))
    assert fast.courant == pytest.approx(2.0) and fast.converged


@pytest.mark.parametrize("dt", [1.0, 100.0])
def test_dt_beyond_the_courant_bound_is_refused(dt):
    ref = hjb.solve(LQ.f, LQ.g, LQ_GRID, LQ_CONTROLS, discount=0.5,
                    settings=hjb.GridSettings(progress=False))
    largest = solver.MAX_COURANT * ref.dt / ref.courant
    with pytest.raises(ValueError, match=rf"dt={dt} gives the Courant number .* above "
                                         rf"MAX_COURANT=10.*pass dt <= {largest:.3g}"):
        hjb.solve(LQ.f, LQ.g, LQ_GRID, LQ_CONTROLS, discount=0.5,
                  settings=hjb.GridSettings(dt=dt, progress=False))
    ok = hjb.solve(LQ.f, LQ.g, LQ_GRID, LQ_CONTROLS, discount=0.5,
                   settings=hjb.GridSettings(dt=largest, progress=False))
    assert ok.courant == pytest.approx(solver.MAX_COURANT)


def test_courant_beyond_the_bound_is_refused():
    with pytest.raises(ValueError, match=r"courant=20.0 exceeds MAX_COURANT=10"):
        hjb.solve(LQ.f, LQ.g, LQ_GRID, LQ_CONTROLS, discount=0.5,
                  settings=hjb.GridSettings(courant=20.0))


def test_dt_sending_most_feet_out_of_the_box_is_refused():
    # x' = 1 + x/4 + u/4 > 0 everywhere: a foot leaves unless it starts far from hi.
    f = lambda X, U: 1.0 + 0.25 * X + 0.25 * U
    g = lambda X, U: X[:, 0] ** 2 + U[:, 0] ** 2
    grid = hjb.Grid.uniform([-1], [1], [9])
    controls = np.linspace(-1, 1, 5)
    ref = hjb.solve(f, g, grid, controls, discount=1.0, settings=hjb.GridSettings(progress=False))
    assert ref.feet_outside < 0.5
    dt = 8 * ref.dt / ref.courant  # Courant number 8: within MAX_COURANT, 8 of 8 cells
    with pytest.raises(ValueError, match=r"dt=.* sends \d+ % of the feet .* outside the box"):
        hjb.solve(f, g, grid, controls, discount=1.0,
                  settings=hjb.GridSettings(dt=dt, progress=False))


# ----- grids ----------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kw, error, match",
    [
        (dict(lo=(1.0, 1.0), hi=(0.0, 0.0), shape=(5, 5)), ValueError, r"lo\[0\]=1.0 must be below"),
        (dict(lo=(0.0,), hi=(1.0,), shape=(1,)), ValueError, r"shape\[0\]=1 is below 2"),
        (dict(lo=(0.0,), hi=(1.0,), shape=(2.5,)), TypeError, "integers"),
        (dict(lo=(0.0, 0.0), hi=(1.0,), shape=(3, 3)), ValueError, "same positive length"),
        (dict(lo=(), hi=(), shape=()), ValueError, "same positive length"),
        (dict(lo=(0.0,), hi=(np.inf,), shape=(3,)), ValueError, "finite"),
        (dict(lo=("a",), hi=(1.0,), shape=(3,)), TypeError, "lo must be a sequence of numbers"),
    ],
)
def test_grid_constructor_validates_like_uniform(kw, error, match):
    with pytest.raises(error, match=match):
        hjb.Grid(**kw)


def test_grid_constructor_normalizes_types():
    grid = hjb.Grid(lo=np.array([-1, 0]), hi=[1, 2], shape=np.array([3, 5]))
    assert grid == hjb.Grid.uniform([-1, 0], [1, 2], [3, 5])
    assert all(type(v) is float for v in grid.lo + grid.hi)
    assert all(type(n) is int for n in grid.shape)


def test_huge_grid_sizes_do_not_overflow_and_are_refused_before_allocating():
    big = hjb.Grid.uniform([0.0] * 3, [1.0] * 3, [10**7] * 3)
    assert big.size == 10**21
    need = hjb.memory_estimate(big, 41, 1)
    assert need > 10**21 * 41 * 4 * 8
    assert hjb.Grid.uniform([0.0], [1.0], [1e30]).size == int(1e30)
    with pytest.raises(ValueError, match=r"needs about .* GB with stored feet"):
        hjb.solve(LQ.f, LQ.g, hjb.Grid.uniform([-1, -1], [1, 1], [10**10] * 2), LQ_CONTROLS,
                  discount=0.5)


def test_cubic_on_too_few_nodes_suggests_linear_only_where_it_works():
    with pytest.raises(ValueError, match=r"needs at least 4 nodes per axis.* or pass "
                                         r"interpolation='linear'"):
        hjb.Interpolator.on(hjb.Grid.uniform([0], [1], [3]), "cubic")
    sol = hjb.solve(LQ.f, LQ.g, hjb.Grid.uniform([-1, -1], [1, 1], [2, 3]), LQ_CONTROLS,
                    discount=0.5, settings=hjb.GridSettings(interpolation="linear", progress=False))
    assert sol.values.shape == (2, 3)


@pytest.mark.parametrize("eq, match", [([np.nan, 0.0], r"equilibrium must be finite, got \[nan, 0.0\]"),
                                       ([0.0], r"shape \(2,\), got shape \(1,\)")])
def test_bad_equilibrium_says_what_is_wrong(eq, match):
    with pytest.raises(ValueError, match=match):
        hjb.solve(LQ.f, LQ.g, LQ_GRID, LQ_CONTROLS, discount=0.5, equilibrium=eq)


# ----- NaN in, NaN out --------------------------------------------------------------------
@pytest.mark.parametrize("interpolation", ["cubic", "linear"])
@pytest.mark.parametrize("l", [1, 2, 3])
def test_no_public_evaluation_is_finite_at_a_nan_point(interpolation, l):
    p = manufactured(l)
    sol = hjb.solve(p.f, p.g, p.grid(7), p.controls, discount=p.discount,
                    settings=hjb.GridSettings(interpolation=interpolation, progress=False))
    rng = np.random.default_rng(l)
    X = rng.uniform(-1.5, 1.5, (60, l))
    nan_rows = rng.random(60) < 0.5
    for i in np.flatnonzero(nan_rows):  # NaN in one or more coordinates
        X[i, rng.random(l) < 0.5] = np.nan
        X[i, rng.integers(l)] = np.nan
    ok = ~nan_rows
    for name in ("value", "gradient", "feedback"):
        out = np.asarray(getattr(sol, name)(X))
        out = out.reshape(60, -1)
        assert np.all(np.isnan(out[nan_rows])), name
        assert np.all(np.isfinite(out[ok])), name
        if name != "feedback":  # per-point kernels: the NaN rows do not disturb the others
            np.testing.assert_array_equal(out[ok], getattr(sol, name)(X[ok]).reshape(ok.sum(), -1))
    with pytest.raises(ValueError, match=r"X\[\d+\]=.* is not finite"):
        sol.feedback_index(X)


def test_min_over_controls_with_all_nan_feet_gives_nan_and_minus_one():
    grid = hjb.Grid.uniform([-1, -1], [1, 1], [6, 6])
    I = hjb.Interpolator.on(grid, "linear")
    V = np.random.default_rng(0).standard_normal(grid.size)
    feet = np.random.default_rng(1).uniform(-1, 1, (4, 3, 2))
    feet[0] = np.nan  # every control
    feet[1, 0] = np.nan  # one control: skipped
    costs = np.ones((4, 3))
    qmin, arg, _ = I.min_over_controls(V, feet, costs, 0.9)
    assert np.isnan(qmin[0]) and arg[0] == -1
    Q = np.stack([0.9 * I(V, feet[1:, k]) + 1.0 for k in range(3)], axis=1)
    np.testing.assert_allclose(qmin[1:], np.nanmin(Q, axis=1), atol=1e-14)
    assert arg[1] in (1, 2)


_BOUNDSCHECK_SCRIPT = textwrap.dedent("""
    import numpy as np, hjb
    rng = np.random.default_rng(0)
    for kind in ("linear", "cubic"):
        for l in (1, 2, 3):
            grid = hjb.Grid.uniform([-1] * l, [1] * l, [5] * l)
            I = hjb.Interpolator.on(grid, kind)
            V = rng.standard_normal(grid.size)
            X = rng.uniform(-1.5, 1.5, (200, l))
            X[0], X[1], X[2], X[3] = grid.lo, grid.hi, np.inf, -np.inf
            X[4::3, rng.integers(l)] = np.nan
            bad = np.isnan(X).any(axis=1)
            outs = [I(V, X), I.at(X)(V), I.matrix(X) @ V] + list(I.gradient(V, X).T)
            for out in outs:
                assert np.all(np.isnan(out[bad])) and np.all(np.isfinite(out[~bad]))
            feet = np.stack([X, X[::-1]], axis=1)
            qmin, arg, qcur = I.min_over_controls(V, feet, np.ones((200, 2)), 0.9,
                                                  current=np.zeros(200, dtype=np.int64))
            both = bad & bad[::-1]
            assert np.all(np.isnan(qmin[both])) and np.all(arg[both] == -1)
            assert np.all(np.isfinite(qmin[~both])) and np.all(arg[~both] >= 0)
            # the local search (its own kernel): windows at both ends of 9 controls, NaN feet
            feet = rng.uniform(-1.5, 1.5, (200, 9, l))
            feet[4::5, :, 0] = np.nan
            feet[6::5, 2:7, 0] = np.nan
            costs = rng.uniform(size=(200, 9))
            full = I.min_over_controls(V, feet, costs, 0.9)[0]
            for window in (1, 2, 3):
                current = rng.integers(-1, 9, 200)
                current[:3] = 0, 8, -1
                q, arg, _ = I.min_over_controls(V, feet, costs, 0.9, current=current,
                                                window=window)
                ok = np.isfinite(full)
                assert np.all(np.isnan(q[~ok])) and np.all(arg[~ok] == -1)
                # (the bounds checks change the two kernels' code and their last bits)
                assert np.all(q[ok] >= full[ok] - 1e-13 * np.abs(full[ok]).max())
                assert np.all((0 <= arg[ok]) & (arg[ok] < 9))
    print("kernels ok")
""")


@pytest.mark.slow  # 15-20 s: it compiles all six kernels with the bounds check
def test_kernels_never_read_out_of_bounds(tmp_path):
    # NUMBA_BOUNDSCHECK=1 turns any stray read into an IndexError; a fresh cache directory
    # makes numba compile the kernels with the check instead of loading cached ones.
    env = dict(os.environ, NUMBA_BOUNDSCHECK="1", NUMBA_CACHE_DIR=str(tmp_path),
               NUMBA_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    out = subprocess.run([sys.executable, "-c", _BOUNDSCHECK_SCRIPT], capture_output=True,
                         text=True, env=env, cwd=ROOT, timeout=600)
    assert out.returncode == 0 and "kernels ok" in out.stdout, out.stdout + out.stderr


# ----- storage: stored or recomputed feet and costs -----------------------------------------
@pytest.mark.parametrize(
    "case",
    [
        dict(l=2, n=15, method="policy", interpolation="cubic"),
        dict(l=3, n=9, method="policy", interpolation="cubic"),
        dict(l=2, n=11, method="value", interpolation="linear", max_iterations=300),
    ],
)
def test_recompute_gives_bitwise_the_stored_values(case, monkeypatch):
    # Small blocks so that the recomputing mode really works block by block.
    monkeypatch.setattr("hjb.stepping.PAIRS_PER_CHUNK", 3000)
    p = manufactured(case["l"])
    kw = dict(method=case["method"], interpolation=case["interpolation"],
              progress=False, tol=1e-8, max_iterations=case.get("max_iterations"))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", hjb.ConvergenceWarning)  # value iteration: 300 sweeps
        a = hjb.solve(p.f, p.g, p.grid(case["n"]), p.controls, discount=p.discount,
                      settings=hjb.GridSettings(storage="stored", **kw))
        b = hjb.solve(p.f, p.g, p.grid(case["n"]), p.controls, discount=p.discount,
                      settings=hjb.GridSettings(storage="recompute", **kw))
    assert a.converged == b.converged == (case["method"] == "policy")
    assert a.storage == "stored" and b.storage == "recompute"
    np.testing.assert_array_equal(a.values, b.values)
    np.testing.assert_array_equal(a.policy, b.policy)
    np.testing.assert_array_equal(a.residuals, b.residuals)
    assert a.feet_outside == b.feet_outside


def test_recompute_with_discount_zero_and_repairs_matches_stored(monkeypatch):
    monkeypatch.setattr("hjb.stepping.PAIRS_PER_CHUNK", 2000)
    p = linear_quadratic([[0, 1], [0, 0]], np.eye(2), np.eye(2), np.diag([1.0, 0.5]))
    controls = hjb.control_grid((-2.5, 2.5, 11), (-2.5, 2.5, 11))
    grid = hjb.Grid.uniform([-1, -1], [1, 1], [17, 17])
    a = hjb.solve(p.f, p.g, grid, controls,
                  settings=hjb.GridSettings(progress=False, storage="stored"))
    b = hjb.solve(p.f, p.g, grid, controls,
                  settings=hjb.GridSettings(progress=False, storage="recompute"))
    assert a.converged and "improper policy" in a.message and "discounted at rate" in a.message
    np.testing.assert_array_equal(a.values, b.values)
    assert b.message == a.message


def test_auto_storage_recomputes_when_the_stored_feet_do_not_fit():
    p = manufactured(2)
    grid = p.grid(15)
    K = p.controls.shape[0]
    stored = hjb.memory_estimate(grid, K, 1, storage="stored")
    recompute = hjb.memory_estimate(grid, K, 1, storage="recompute")
    assert recompute < stored
    limit = 0.5 * (stored + recompute)
    sol = hjb.solve(p.f, p.g, grid, p.controls, discount=p.discount,
                    settings=hjb.GridSettings(memory_limit=limit, progress=False))
    assert sol.storage == "recompute" and sol.converged
    with pytest.raises(ValueError, match=r"pass storage='recompute' \(or 'auto'\)"):
        hjb.solve(p.f, p.g, grid, p.controls, discount=p.discount,
                  settings=hjb.GridSettings(memory_limit=limit, storage="stored"))
    with pytest.raises(ValueError, match=r"storage must be one of \['auto', 'stored', 'recompute'\]"):
        hjb.solve(p.f, p.g, grid, p.controls, discount=p.discount,
                  settings=hjb.GridSettings(storage="disk"))


def test_memory_estimate_of_recompute_does_not_grow_with_the_controls():
    grid = hjb.Grid.uniform([-1] * 5, [1] * 5, [13] * 5)
    few, many = (hjb.memory_estimate(grid, K, 1, storage="recompute") for K in (41, 301))
    assert few == many < 1e9
    assert hjb.memory_estimate(grid, 301, 1, storage="stored") > 5e9


def test_an_evaluation_cut_by_the_time_limit_counts_its_products_and_reports_progress(capsys, monkeypatch):
    # A fine 1-D grid with a Courant-limited dt, forced to Krylov: the first evaluation is
    # cut by the time limit; the message counts its products, progress lines show them.
    monkeypatch.setattr(solver, "_PROGRESS_AFTER", 0.0)
    monkeypatch.setattr(solver, "_PROGRESS_EVERY", 0.0)
    lq = linear_quadratic([[0.5]], [[1.0]], [[1.0]], [[0.1]], discount=0.0)
    grid = hjb.Grid.uniform([-1], [1], [20_001])
    with pytest.warns(hjb.ConvergenceWarning, match=r"time_limit=1 s"):
        sol = hjb.solve(lq.f, lq.g, grid, np.linspace(-3, 3, 21), discount=0.0,
                        settings=hjb.GridSettings(evaluation="krylov", time_limit=1.0, start="lqr"))
    products = int(re.search(r"krylov evaluation, (\d+) Krylov products", sol.message).group(1))
    assert sol.status == "time_limit" and products > 0
    assert re.search(r"policy evaluation: \d+ Krylov products, elapsed", capsys.readouterr().err)
    assert solver._direct(20_001, 1, 4) and not solver._direct(13**4, 4, 256)


# ----- a lifting box: a reduced Burgers model where the Krylov evaluation stalls ----------
@pytest.fixture(scope="module")
def lifting_box():
    # Burgers (discount 1), balanced truncation of rank 3, the box of |x|_inf <= 0.8 lifted
    # to reduced coordinates: the Courant-limited dt makes beta = exp(-dt) = 1 - 7e-4, and
    # GMRES with the multilinear ILU stagnates on the cubic P_pi.
    import problems
    import reduction

    p = problems.burgers()
    basis = reduction.balanced_truncation(p, 3)
    model = reduction.project(p, basis)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # reduced_box warns about the lift
        lo, hi = reduction.reduced_box(basis, 0.8)
    return model, hjb.Grid.uniform(lo, hi, (11, 11, 11)), np.linspace(-5.0, 5.0, 11), p.discount


def test_a_stalled_krylov_evaluation_hands_over_to_sparse_lu(lifting_box):
    model, grid, controls, discount = lifting_box
    settings = hjb.GridSettings(progress=False)
    auto = hjb.solve(model.f, model.g, grid, controls, discount=discount, settings=settings)
    direct = hjb.solve(model.f, model.g, grid, controls, discount=discount,
                       settings=settings.replace(evaluation="direct"))
    assert auto.converged and direct.converged
    assert "sparse LU evaluation from then on" in auto.message
    assert auto.details.evaluation == "direct"
    # the stagnating GMRES gave up within a few restart cycles, not at MAX_PRODUCTS
    assert auto.details.krylov_products[0] < 0.2 * solver.MAX_PRODUCTS
    np.testing.assert_allclose(auto.values, direct.values, rtol=0, atol=1e-9 * np.abs(direct.values).max())


def test_value_iteration_stops_as_stalled_within_its_default_work(lifting_box, monkeypatch):
    # With evaluation='krylov' there is no hand-over: the repair value iteration contracts
    # by beta = 1 - 7e-4 per sweep. Its default cap is VALUE_ITERATION_WORK stencil
    # operations (about ten minutes); here a small one, so that the test is quick.
    model, grid, controls, discount = lifting_box
    per_sweep = grid.size * controls.size * 64
    monkeypatch.setattr(solver, "VALUE_ITERATION_WORK", 400 * per_sweep)
    monkeypatch.setattr(solver, "MIN_VALUE_SWEEPS", 100)
    with pytest.warns(hjb.ConvergenceWarning, match=r"repair value iteration stopped after \d+ sweeps "
                                                    r"\(stalled: .*beyond the cap of 400\)"):
        sol = hjb.solve(model.f, model.g, grid, controls, discount=discount,
                        settings=hjb.GridSettings(progress=False, evaluation="krylov"))
    assert sol.status == "stalled" and not sol.converged
    assert 0 < sol.iterations == len(sol.residuals) <= 400 and np.all(np.isfinite(sol.residuals))
    assert "evaluation='direct'" in sol.message


def test_modified_policy_iteration_reaches_the_value_iteration_fixed_point(monkeypatch):
    # The repair and fallback value iterations run greedy sweeps followed by MPI_INNER sweeps
    # of their policy: the same fixed point (both certified by the greedy residual <= tol),
    # in fewer greedy sweeps.
    p = manufactured(2)
    grid = p.grid(21)
    settings = hjb.GridSettings(method="value", progress=False)
    plain = hjb.solve(p.f, p.g, grid, p.controls, discount=p.discount, settings=settings)
    original = solver._value_iteration
    monkeypatch.setattr(solver, "_value_iteration",
                        lambda *a, **k: original(*a, **{**k, "inner": solver.MPI_INNER}))
    mpi = hjb.solve(p.f, p.g, grid, p.controls, discount=p.discount, settings=settings)
    assert plain.converged and mpi.converged
    assert mpi.iterations < 0.2 * plain.iterations
    scale = np.abs(plain.values).max()
    # both within tol * dt * max|V| of the fixed point, contracted by 1 - beta
    bound = 2 * settings.tol * plain.dt * scale / (1 - np.exp(-p.discount * plain.dt))
    assert np.abs(mpi.values - plain.values).max() <= bound


def test_policy_sweeps_that_make_it_worse_give_way_to_plain_value_iteration(lifting_box):
    # 9^3 nodes of the lifting box, sparse LU: cubic policy iteration wanders, the multilinear
    # restart too, and the fallback's policy sweeps expand (beta P_pi with cubic weights).
    model, grid, controls, discount = lifting_box
    coarse = hjb.Grid.uniform(grid.lo, grid.hi, (9, 9, 9))
    with pytest.warns(hjb.ConvergenceWarning, match="value iteration after policy iteration stopped"):
        sol = hjb.solve(model.f, model.g, coarse, controls, discount=discount,
                        settings=hjb.GridSettings(progress=False, evaluation="direct"))
    assert "then plain value iteration as they stopped helping" in sol.message
    assert np.all(np.isfinite(sol.values)) and np.abs(sol.values).max() < 1e6
