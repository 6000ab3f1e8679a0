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


def test_an_improper_policy_is_never_taken_for_a_converged_solution():
    """1-D LQ, f = x/2 + u, discount 0, 21 controls on [-3, 3]: the snapped LQR start rounds to
    u = 0 near the unstable origin, an improper policy (nodes that never reach it). Sparse LU
    of its singular system returned values ~1e15 whose residual relative to max|V| looked
    converged ('converged', error 2.7e15 at 201 nodes). Now the evaluation detects it, the
    discounted problem's policy is the next start, and the values are those of x'Px up to
    the control set's rounding (and to 5e-4 with 301 controls)."""
    from hjb.testing import linear_quadratic

    lq = linear_quadratic([[0.5]], [[1.0]], [[1.0]], [[1.0]])
    grid = hjb.Grid.uniform([-1.0], [1.0], (201,))
    X = np.array([[-0.6], [-0.4], [0.4], [0.6]])
    for interpolation in ("linear", "cubic"):
        sol = hjb.solve(lq.f, lq.g, grid, hjb.control_grid((-3.0, 3.0, 21)),
                        settings=hjb.GridSettings(interpolation=interpolation, progress=False))
        assert sol.converged and "improper policy" in sol.message, sol.message
        assert np.max(np.abs(sol.value(X) / lq.value(X) - 1)) < 0.12
    fine = hjb.solve(lq.f, lq.g, grid, hjb.control_grid((-3.0, 3.0, 301)), settings=hjb.GridSettings(progress=False))
    assert fine.converged and np.max(np.abs(fine.value(X) / lq.value(X) - 1)) < 1e-3


def test_trapped_counts_the_nodes_that_never_reach_a_fixed_node():
    import scipy.sparse as sp

    from hjb.solver import _trapped

    # 0 <- 1 <- 2, and 3 <-> 4 a closed class
    P = sp.csr_matrix(np.array([[0, 0, 0, 0, 0], [1, 0, 0, 0, 0], [0, 0.5, 0.5, 0, 0],
                                [0, 0, 0, 0, 1.0], [0, 0, 0, 1.0, 0]]))
    assert _trapped(P, np.array([0])) == 2
    assert _trapped(P, np.array([0, 3])) == 0
    assert _trapped(P, np.array([], dtype=np.int64)) == 5
