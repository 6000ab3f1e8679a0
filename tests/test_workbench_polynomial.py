"""The polynomial HJB solver and the exact minimizer in the workbench.

Cross-validation of the two solvers through the workbench's own case runner: on the paper's
linear example both agree with the exact reduced value (reduced ARE) and with each other at
l = 2..4; on Burgers their full-order closed loops agree in cost, with either minimizer, and
the exact minimizer beats the discrete control set from x01. Then a study with
``solver='polynomial'`` and ``minimizer='exact'`` end to end (cache, gaps, command line) and the
checks of the new settings.
"""
import json
import textwrap

import numpy as np
import pytest

import problems
from workbench.cache import Cache
from workbench.cases import StudyCase, ValueTest, run_case
from workbench.problemspec import ProblemSpec
import hjb
from workbench import GridHJB, PolynomialHJB
from workbench.settings import ReductionSettings, as_dict, hjb_table
from workbench.studies import StudySettings, study

#: Grid nodes per axis and polynomial total degree per rank of the cross-validation.
GRID = ((2, 31), (3, 13), (4, 9))
DEGREE = ((2, 8), (3, 8), (4, 8))
#: Linear example: mean relative distance of each solver's v_l(W'x) to the reduced ARE value
#: and of the two solvers to each other (measured at most 0.0085 over methods and ranks).
VALUE_TOL = 0.012
#: Burgers: relative difference of the two solvers' closed-loop costs (measured at most 0.4 %).
COST_RTOL = 0.01


def _case(spec, method, rank, solver, *, minimizer="set", states=(), box="paper", value_test=None,
          controls=(-2.0, 2.0, 101), T=1.0):
    table = hjb_table((rank,), solver, grid=GRID, polynomial=DEGREE, minimizer=minimizer)
    red = ReductionSettings(methods=(method,), ranks=(rank,), hjb=table, controls=controls,
                            box=box, a=0.2 if box == "paper" else 0.8)
    return StudyCase(reduction=red.case(spec, method, rank), initial_states=states,
                     box_states=states if box == "trajectories" else (), T=T, dt=0.01, hold=0.05,
                     integrator="radau", value_test=value_test)


@pytest.fixture(scope="module")
def linear():
    return ProblemSpec.from_problem(problems.advection_diffusion())


@pytest.fixture(scope="module")
def burgers():
    return ProblemSpec.from_problem(problems.burgers(n=31))


@pytest.mark.parametrize("method", ["Ricc", "BT", "POD", "PODadj"])
def test_linear_example_both_solvers_meet_the_reduced_are(linear, method):
    """The paper's linear example (n = 61, the paper's box and 101 controls on [-2, 2]): at
    l = 2..4 the grid and the polynomial solver's v_l(W'x) at the 50 test states are within
    VALUE_TOL of the exact reduced value (W'x)'P_l(W'x) and of each other."""
    for rank in (2, 3, 4):
        v = {}
        for solver in ("grid", "polynomial"):
            numbers, arrays = run_case(_case(linear, method, rank, solver, value_test=ValueTest()))
            assert numbers["converged"], numbers["message"]
            assert numbers["discretization_error"] < VALUE_TOL, (solver, rank, numbers["discretization_error"])
            v[solver] = arrays["v_hjb"]
        reduced = arrays["v_reduced"]
        assert np.mean(np.abs(v["grid"] - v["polynomial"]) / reduced) < VALUE_TOL, rank
    assert numbers["degree"] == 8 and numbers["basis_size"] == 494  # binom(12, 4) minus the constant


@pytest.mark.parametrize("rank", [2, 3, pytest.param(4, marks=pytest.mark.slow)])  # l = 4: about 15 s
@pytest.mark.parametrize("method", ["Ricc", pytest.param("PODadj", marks=pytest.mark.slow)])
def test_burgers_closed_loops_of_both_solvers_agree(burgers, method, rank):
    """Burgers (n = 31, box around the reference runs, 41 controls on [-5, 5], T = 1, hold
    0.05): at l = 2..4 the full-order closed-loop costs of the grid and the polynomial solver's
    feedbacks agree within COST_RTOL from x01 and x02, with the discrete and with the exact
    minimizer, and from x01 the exact minimizer costs less than the control set for both."""
    cost = {}
    for solver in ("grid", "polynomial"):
        for minimizer in ("set", "exact"):
            numbers, _ = run_case(_case(burgers, method, rank, solver, minimizer=minimizer,
                                        states=("x01", "x02"), box="trajectories", controls=(-5.0, 5.0, 41)))
            assert numbers["converged"], numbers["message"]
            cost[solver, minimizer] = numbers["cost"]
    for minimizer in ("set", "exact"):
        for x in ("x01", "x02"):
            a, b = cost["grid", minimizer][x], cost["polynomial", minimizer][x]
            assert abs(a / b - 1) < COST_RTOL, (minimizer, x, a, b)
    for solver in ("grid", "polynomial"):
        assert cost[solver, "exact"]["x01"] < cost[solver, "set"]["x01"], (solver, cost)


def test_the_cache_key_is_the_solver_settings_canonical_form(linear):
    """A case's JSON (its cache key) holds the rank's solver: its kind, nodes or space, the
    canonical form of its hjb settings (without progress and the initial policy, which do not
    change the answer) and the feedback's minimizer."""
    grid = as_dict(_case(linear, "Ricc", 2, "grid").reduction)
    assert set(grid) == {"a", "box", "box_margin", "controls", "hjb", "kind", "method", "problem",
                         "rank", "snapshot_T", "snapshot_dt", "snapshot_integrator"}
    assert grid["hjb"] == {"nodes": 31, "settings": hjb.GridSettings().to_dict(), "minimizer": "set",
                           "solver": "grid"}
    assert "progress" not in grid["hjb"]["settings"]
    exact = as_dict(_case(linear, "Ricc", 2, "grid", minimizer="exact").reduction)
    assert {k: v for k, v in exact.items() if k != "hjb"} == {k: v for k, v in grid.items() if k != "hjb"}
    assert exact["hjb"] == dict(grid["hjb"], minimizer="exact")
    poly = as_dict(_case(linear, "Ricc", 4, "polynomial").reduction)["hjb"]
    assert poly["solver"] == "polynomial" and (poly["settings"]["degree"], poly["settings"]["index_set"]) == (8, "total")


def test_settings_of_the_polynomial_solver_are_checked():
    with pytest.raises(ValueError, match=r"^solver must be one of \['grid', 'polynomial'\], got 'poly'$"):
        hjb_table((2,), "poly")
    with pytest.raises(ValueError, match=r"^minimizer must be one of \['set', 'exact'\], got 'exakt'$"):
        GridHJB(15, minimizer="exakt")
    with pytest.raises(ValueError, match=r"polynomial has no \(rank, degree, index_set\) entry for ranks \[9\]"):
        ReductionSettings().with_hjb("polynomial", ranks=(2, 9))
    with pytest.raises(ValueError, match=r"polynomial\[3\] index_set must be one of \['total', 'hyperbolic'\], "
                                         r"got 'cross'"):
        hjb_table((3,), "polynomial", polynomial=((3, 4, "cross"),))
    with pytest.raises(ValueError, match=r"polynomial entries must be \(rank, degree\) or \(rank, degree, "
                                         r"index_set\) with positive int rank and degree, got \(3, 0\)"):
        hjb_table((3,), "polynomial", polynomial=((3, 0),))
    with pytest.raises(TypeError, match="settings must be an hjb.PolynomialSettings, got GridSettings"):
        PolynomialHJB(hjb.GridSettings())
    # the polynomial space is the polynomial solver's, per rank
    s = ReductionSettings(ranks=(6,), hjb={6: PolynomialHJB(hjb.PolynomialSettings(degree=4))},
                          controls=(-1, 1, 5))
    assert s.solver == "polynomial" and s.minimizer == "set"
    spec = ProblemSpec(name="p", fingerprint="0" * 64)
    assert s.case(spec, "Ricc", 6).size == 210  # binom(10, 4) multi-indices
    with pytest.raises(ValueError, match=r"hjb has no solver for ranks \[6\]"):
        ReductionSettings(ranks=(6,))
    mixed = ReductionSettings(ranks=(2, 6), hjb={2: GridHJB(15), 6: s.solver_at(6)}, controls=(-1, 1, 5))
    assert mixed.solver == "mixed" and mixed.case(spec, "Ricc", 2).solver == "grid"
    with pytest.raises(ValueError, match="the ranks use different solvers; pass solver= to with_hjb"):
        mixed.with_hjb(minimizer="exact")


def test_study_with_the_polynomial_solver_and_the_exact_minimizer(tmp_path):
    """End to end on Burgers (n = 21): the study runs the polynomial solver with the exact
    minimizer, is no better than the open-loop optimum, names its feedbacks by solver and
    minimizer, and a second run comes from the cache with the same numbers."""
    p = problems.burgers(n=21)
    states = {"x01": p.initial_states["x01"]}
    settings = StudySettings(T=1.0, hold=0.05, dt=0.01, baselines=("open_loop", "LQR_snapped"))
    kw = dict(methods=("Ricc",), ranks=(2, 3), controls=(-5.0, 5.0, 41),
              hjb={"solver": "polynomial", "minimizer": "exact", "polynomial": ((2, 6), (3, 4))},
              settings=settings, jobs=1, progress=False)
    first = study(p, states, cache=Cache(tmp_path), **kw)
    r = first.settings.reduction
    assert (r.solver, r.minimizer) == ("polynomial", "exact")
    assert [(e.settings.degree, e.settings.index_set) for _, e in r.hjb] == [(6, "total"), (4, "total")]
    for rank, size in ((2, 27), (3, 34)):
        n = first.entry("Ricc", rank).numbers
        assert n["converged"] and n["minimizer"] == "exact" and n["basis_size"] == size
        assert n["bounded"]["x01"] and np.isfinite(n["cost"]["x01"])
    gaps = {g.name: g for g in first.gaps.gaps}
    assert set(gaps) == {"Ricc l=2 polynomial exact", "Ricc l=3 polynomial exact", "LQR_snapped"}
    assert not first.gaps.bugs and all(g.verdict == "ok" for g in gaps.values())
    # the exact argmin does better than the control set alone (the snapped LQR law)
    assert gaps["Ricc l=2 polynomial exact"].gap < gaps["LQR_snapped"].gap
    again = study(p, states, cache=Cache(tmp_path), **kw)
    assert all(res.cached for res in again.results + again.baseline_results)
    assert again.to_json() == first.to_json()
    doc = first.to_json()
    assert [e["settings"]["minimizer"] for _, e in doc["settings"]["reduction"]["hjb"]] == ["exact", "exact"]


USER_FILE = textwrap.dedent('''
    import casadi as ca
    import numpy as np
    import problems


    def _problem(power):
        mesh = problems.Mesh1D.dirichlet(0.0, 1.0, n=12)
        w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
        rhs = 0.1 * (mesh.second_derivative() @ w) + 0.3 * ca.sin(w) + mesh.indicator(0.2, 0.5) * u**power
        z = mesh.average_weights(0.5, 0.9) @ w
        return problems.Problem(state=w, control=u, rhs=rhs, cost=10 * z**2 + 0.05 * u**2, output=z,
                                discount=0.5, control_bounds=(-2.0, 2.0), mesh=mesh, name=f"sine_{power}",
                                initial_states={"bump": 0.5 * np.sin(np.pi * mesh.x)})


    def affine():
        return _problem(1)


    def cubic():
        return _problem(3)
''')
CLI_ARGS = ["--methods", "Ricc", "--ranks", "2", "--controls", "11", "--T", "1", "--hold", "0.1", "--dt", "0.05"]


def test_cli_study_with_the_polynomial_solver(tmp_path, capsys, monkeypatch):
    from workbench.cli import main

    (tmp_path / "my_pde.py").write_text(USER_FILE)
    monkeypatch.chdir(tmp_path)
    out = tmp_path / "out"
    code = main(["study", "my_pde.py:affine", *CLI_ARGS, "--solver", "polynomial", "--minimizer", "exact",
                 "--degree", "6", "--index-set", "hyperbolic", "--out", str(out), "--jobs", "1", "--no-progress"])
    assert code == 0, capsys.readouterr().err
    doc = json.loads((out / "study.json").read_text())
    [[rank, entry]] = doc["settings"]["reduction"]["hjb"]
    assert (rank, entry["solver"], entry["settings"]["minimizer"], entry["settings"]["degree"],
            entry["settings"]["index_set"]) == (2, "polynomial", "exact", 6, "hyperbolic")
    assert "Ricc l=2 polynomial exact" in doc["gaps"]
    assert "| HJB Ricc, exact minimizer |" in (out / "report.md").read_text()
    # the exact minimizer on a problem that is not control-affine: one line, nothing computed
    code = main(["study", "my_pde.py:cubic", *CLI_ARGS, "--minimizer", "exact", "--out", str(tmp_path / "o2"),
                 "--jobs", "1"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "is not control-affine" in err[0], err
    assert not (tmp_path / "o2" / "cache").exists()
