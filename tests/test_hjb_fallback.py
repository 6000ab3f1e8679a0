"""Cubic policy iteration that cycles or wanders is not left to run into max_iterations: it
restarts from the multilinear policy iteration's policy, then, if that fails too, value
iteration finishes. Found on Allen-Cahn (unstable origin), Ricc rank 2, a trajectory box that
excludes the equilibrium (12-20 % of the feet outside): before, 100 steps, residual 2.5e-2
(9^2, a two-cycle), 85 (15^2) and 56 (21^2), 'not converged'."""
import dataclasses

import numpy as np
import pytest

import hjb
import problems
from workbench import GridHJB
from workbench.pipeline import control_set, hjb_box, reduce_case
from workbench.problemspec import ProblemSpec
from workbench.studies import StudySettings


@pytest.fixture(scope="module")
def reduced():
    s = StudySettings(initial_states=("bump",), T=1.0, hold=0.1, dt=0.05, baselines=())
    r = dataclasses.replace(s.reduction, methods=("Ricc",), ranks=(2,), controls=((-2.0, 2.0, 11),),
                            hjb={2: GridHJB(9)})
    case = dataclasses.replace(s, reduction=r).cases(ProblemSpec.from_problem(problems.allen_cahn(n=10)))[0]
    red = reduce_case(case.reduction)
    lo, hi = hjb_box(case.reduction, red.basis, states=case.box_states, T=case.T)
    assert lo[0] > 0  # the box excludes the equilibrium: the hard case
    return red, lo, hi, control_set(case.reduction)


@pytest.mark.parametrize("nodes, how", [
    (9, "restarted from the policy of multilinear policy iteration"),  # a two-cycle before
    (21, "value iteration from the values of the lowest residual"),  # the restart wanders too
])
def test_a_cycling_cubic_policy_iteration_converges_to_the_value_iteration_fixed_point(reduced, nodes, how):
    red, lo, hi, U = reduced
    grid = hjb.Grid.uniform(lo, hi, (nodes, nodes))
    kw = dict(discount=red.problem.discount)
    pi = hjb.solve(red.model.f, red.model.g, grid, U, settings=hjb.GridSettings(progress=False), **kw)
    assert pi.converged and pi.status == "converged", pi.message
    assert "cubic policy iteration made no progress in 6 steps" in pi.message and how in pi.message
    vi = hjb.solve(red.model.f, red.model.g, grid, U, settings=hjb.GridSettings(method="value", progress=False),
                   **kw)
    assert vi.converged
    # the same fixed point, to value iteration's stopping error (tol 1e-6 per dt over 1 - beta)
    assert np.abs(pi.values - vi.values).max() <= 2e-5 * np.abs(vi.values).max()


def test_the_linear_scheme_converges_without_a_fallback(reduced):
    red, lo, hi, U = reduced
    grid = hjb.Grid.uniform(lo, hi, (15, 15))
    sol = hjb.solve(red.model.f, red.model.g, grid, U, discount=red.problem.discount,
                    settings=hjb.GridSettings(interpolation="linear", progress=False))
    assert sol.converged and "no progress" not in sol.message and sol.iterations <= 20
