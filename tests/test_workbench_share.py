"""One solve, two minimizers: the set and exact rows of one method and rank share one grid HJB
solution (:func:`workbench.cases.solve_key`), are computed as one task and cached one by one,
with the same numbers as when each runs alone."""
import dataclasses

import numpy as np
import pytest

import problems
from workbench import GridHJB, PolynomialHJB
from workbench import pipeline
from workbench.cache import Cache
from workbench.cases import run_any, run_case, run_shared, solve_key
from workbench.problemspec import ProblemSpec
from workbench.studies import StudySettings, sweep_order
from workbench.sweep import run_cases


def _settings(minimizer: str, **hjb) -> StudySettings:
    s = StudySettings(initial_states=("bump",), T=1.0, hold=0.1, dt=0.05, baselines=())
    r = dataclasses.replace(s.reduction, methods=("Ricc",), ranks=(1, 2), controls=((-2.0, 2.0, 11),),
                            hjb={1: GridHJB(21, minimizer=minimizer), 2: GridHJB(15, minimizer=minimizer)},
                            **hjb)
    return dataclasses.replace(s, reduction=r)


@pytest.fixture(scope="module")
def cases():
    spec = ProblemSpec.from_problem(problems.allen_cahn(n=10))
    return _settings("set").cases(spec), _settings("exact").cases(spec)


def test_set_and_exact_rows_have_one_solve_key_and_other_cases_another(cases):
    set_rows, exact_rows = cases
    assert [solve_key(c) for c in set_rows] == [solve_key(c) for c in exact_rows]
    assert solve_key(set_rows[0]) != solve_key(set_rows[1])  # rank 1 and rank 2
    other_box = dataclasses.replace(set_rows[0], box_states=("bump", "other"))
    assert solve_key(other_box) != solve_key(set_rows[0])
    # the closed loops' own settings do not enter the key
    assert solve_key(dataclasses.replace(set_rows[0], hold=0.2, initial_states=())) == solve_key(set_rows[0])
    poly = dataclasses.replace(set_rows[0], reduction=dataclasses.replace(set_rows[0].reduction, hjb=PolynomialHJB()))
    assert solve_key(poly) is None


def test_run_shared_solves_once_and_equals_each_case_alone(cases, monkeypatch):
    set_rows, exact_rows = cases
    alone = [run_case(set_rows[1]), run_case(exact_rows[1])]
    calls = []
    solve = pipeline.solve_case
    monkeypatch.setattr(pipeline, "solve_case", lambda *a: calls.append(1) or solve(*a))
    shared = run_any((set_rows[1], exact_rows[1]))
    assert len(calls) == 1
    for (n_alone, a_alone), (n_shared, a_shared) in zip(alone, shared):
        assert n_shared["cost"] == n_alone["cost"]  # bitwise: the same solution, the same loops
        np.testing.assert_array_equal(a_shared["u_bump"], a_alone["u_bump"])
    assert [n["hjb_reused"] for n, _ in shared] == [False, True]
    assert shared[0][0]["hjb_solve"] == shared[1][0]["hjb_solve"] == solve_key(set_rows[1])
    assert shared[0][0]["cost"] != shared[1][0]["cost"]  # the two minimizers do differ
    with pytest.raises(ValueError, match="one solve key"):
        run_shared((set_rows[0], exact_rows[1]))


def test_a_sweep_runs_shared_cases_as_one_task_and_caches_each(cases, tmp_path, monkeypatch):
    set_rows, exact_rows = cases
    order = sweep_order(set_rows + exact_rows)
    calls = []
    solve = pipeline.solve_case
    monkeypatch.setattr(pipeline, "solve_case", lambda *a: calls.append(1) or solve(*a))
    cache = Cache(tmp_path / "cache")
    first = run_cases("t", order, run_any, cache=cache, jobs=1, progress=False, share=solve_key)
    assert len(calls) == 2  # two ranks, four rows
    assert sorted(r.numbers["hjb_reused"] for r in first) == [False, False, True, True]
    assert not any(r.cached for r in first)
    # each row is its own cache entry: the exact rows alone come from the cache
    again = run_cases("t", exact_rows, run_any, cache=cache, jobs=1, progress=False, share=solve_key)
    assert all(r.cached for r in again) and len(calls) == 2
    by_case = dict(zip(order, first))
    assert [r.numbers["cost"] for r in again] == [by_case[c].numbers["cost"] for c in exact_rows]
    # without share every case solves its own HJB
    run_cases("t", order, run_any, cache=None, jobs=1, progress=False)
    assert len(calls) == 2 + 4


def test_a_sweep_shows_feedbacks_before_the_open_loop_optima():
    from workbench.paper.settings import table2_problem, table2_settings
    from workbench.studies import FEEDBACKS_FIRST

    s = table2_settings(quick=True)
    spec = ProblemSpec.from_problem(table2_problem())
    order = sweep_order(s.cases(spec) + s.baseline_cases(spec))
    kinds = [getattr(c, "baseline", "hjb") for c in order]
    assert kinds[:FEEDBACKS_FIRST] == ["hjb"] * FEEDBACKS_FIRST
    assert kinds[FEEDBACKS_FIRST:FEEDBACKS_FIRST + 2] == ["open_loop", "open_loop"]
    assert [c.reduction.rank for c in order[:FEEDBACKS_FIRST]] == [4, 4]  # the largest first
