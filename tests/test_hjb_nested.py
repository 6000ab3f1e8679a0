"""The nested (coarse-grid) start of policy iteration: ``GridSettings(start=...)``.

On fine 1-D grids the policy iteration from the LQR policy needs ever more steps (a 1-D
linear-quadratic problem with an unstable origin and 21 controls: 17 877 value-iteration
sweeps at 1001 nodes, not converged in 30 s at 10 001; with 301 controls not converged at
1001 nodes, 55 % error). From the solution of the same problem on every k-th node it needs
two or three steps per level.
"""
import numpy as np
import pytest

import hjb
from hjb.solver import COARSE_FACTORS, COARSE_MIN_NODES, coarse_grid
from hjb.testing import linear_quadratic

LQ = linear_quadratic([[0.5]], [[1.0]], [[1.0]], [[1.0]])  # unstable origin, discount 0
X = np.array([[-0.6], [-0.4], [0.4], [0.6]])


def test_coarse_grid_keeps_every_kth_node_and_the_equilibrium():
    grid = hjb.Grid.uniform([-1.0, 0.0], [1.0, 3.0], (201, 61))
    anchor = (100, 20)  # the node (0, 1)
    coarse = coarse_grid(grid, anchor)
    assert coarse.shape == (41, 13)  # k = 5 on both (8 does not divide 100, 6 not 20)
    fine, nodes = grid.nodes(), coarse.nodes()
    k = [(n - 1) // (c - 1) for n, c in zip(grid.shape, coarse.shape)]
    idx = np.ravel_multi_index(np.meshgrid(np.arange(0, 201, k[0]), np.arange(0, 61, k[1]),
                                           indexing="ij"), grid.shape).ravel()
    assert np.allclose(nodes, fine[idx], rtol=0, atol=1e-14)
    eq = fine[np.ravel_multi_index(anchor, grid.shape)]
    assert np.min(np.abs(nodes - eq).sum(axis=1)) < 1e-14
    # an axis whose intervals no factor divides keeps its nodes; too little left: None
    assert coarse_grid(hjb.Grid.uniform([0.0, 0.0], [1.0, 1.0], (14, 81))).shape == (14, 11)
    assert coarse_grid(hjb.Grid.uniform([0.0], [1.0], (14,))) is None
    assert coarse_grid(hjb.Grid.uniform([0.0], [1.0], (2 * COARSE_MIN_NODES - 3,))) is None
    assert max(COARSE_FACTORS) <= 8


@pytest.mark.parametrize("n, K, bound", [(10_001, 21, 0.1), (10_001, 301, 1e-3)])
def test_a_fine_1d_grid_converges_from_the_nested_start(n, K, bound):
    grid = hjb.Grid.uniform([-1.0], [1.0], (n,))
    sol = hjb.solve(LQ.f, LQ.g, grid, hjb.control_grid((-3.0, 3.0, K)),
                    settings=hjb.GridSettings(progress=False, time_limit=120))
    assert sol.converged, sol.message
    assert "from the multilinear solution on the 1251 grid" in sol.message
    assert sol.iterations <= 10
    # x'Px up to the control set's rounding (21 controls: 9.6 %; 301: 7e-4)
    assert np.max(np.abs(sol.value(X) / LQ.value(X) - 1)) < bound


def test_the_nested_start_reaches_the_same_fixed_point_as_the_lqr_start():
    grid = hjb.Grid.uniform([-1.0], [1.0], (201,))
    U = hjb.control_grid((-3.0, 3.0, 301))
    lqr = hjb.solve(LQ.f, LQ.g, grid, U, settings=hjb.GridSettings(progress=False, start="lqr"))
    nested = hjb.solve(LQ.f, LQ.g, grid, U, settings=hjb.GridSettings(progress=False, start="coarse"))
    assert lqr.converged and nested.converged and "41 grid" in nested.message
    # both solve the same discrete equations to tol (per unit time, relative)
    assert np.abs(lqr.values - nested.values).max() <= 10 * lqr.settings.tol * lqr.dt * np.abs(lqr.values).max()


def test_start_is_checked_and_not_part_of_the_key():
    with pytest.raises(ValueError, match="start"):
        hjb.GridSettings(start="coarsest")
    assert "start" not in hjb.GridSettings(start="lqr").to_dict()
    small = hjb.Grid.uniform([-1.0], [1.0], (51,))
    sol = hjb.solve(LQ.f, LQ.g, small, hjb.control_grid((-3.0, 3.0, 21)),
                    settings=hjb.GridSettings(progress=False, start="coarse"))
    assert sol.converged and "multilinear solution on the 11 grid" in sol.message
    # an axis below COARSE_MIN_AXIS starts from the LQR policy by default
    auto = hjb.solve(LQ.f, LQ.g, small, hjb.control_grid((-3.0, 3.0, 21)),
                     settings=hjb.GridSettings(progress=False))
    assert "multilinear solution" not in auto.message


def test_the_nested_start_reports_its_levels(capsys, monkeypatch):
    from hjb import solver

    monkeypatch.setattr(solver, "_PROGRESS_AFTER", 0.0)
    monkeypatch.setattr(solver, "_PROGRESS_EVERY", 0.0)
    grid = hjb.Grid.uniform([-1.0], [1.0], (201,))
    hjb.solve(LQ.f, LQ.g, grid, hjb.control_grid((-3.0, 3.0, 21)), settings=hjb.GridSettings(start="coarse"))
    assert "nested start: the 41 grid solved" in capsys.readouterr().err
