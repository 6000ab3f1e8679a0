"""The fused improvement kernel (Interpolator.min_over_controls): values and thread invariance."""
import numba
import numpy as np
import pytest

import hjb
from hjb.interpolation import PARALLEL_WORK


def _inputs(l, kind, n=600, K=9, seed=0):
    rng = np.random.default_rng(seed)
    grid = hjb.Grid.uniform([-1.0] * l, [1.0] * l, [7] * l)
    V = rng.standard_normal(grid.size)
    feet = np.clip(rng.uniform(-1.1, 1.1, (n, K, l)), -1.0, 1.0)
    costs = rng.uniform(size=(n, K))
    current = rng.integers(0, K, n)
    return hjb.Interpolator.on(grid, kind), V, feet, costs, current


@pytest.mark.parametrize("l, kind", [(1, "cubic"), (2, "linear"), (3, "cubic"), (4, "cubic"),
                                     (4, "linear")])
def test_min_over_controls_is_the_min_of_the_interpolation_matrix_products(l, kind):
    interp, V, feet, costs, current = _inputs(l, kind)
    q, arg, qc = interp.min_over_controls(V, feet, costs, 0.97, current=current)
    Q = np.stack([0.97 * (interp.matrix(feet[:, k]) @ V) + costs[:, k]
                  for k in range(feet.shape[1])], axis=1)
    scale = np.abs(Q).max()
    assert np.abs(q - Q.min(axis=1)).max() <= 1e-13 * scale
    assert np.abs(qc - Q[np.arange(len(q)), current]).max() <= 1e-13 * scale
    np.testing.assert_array_equal(Q[np.arange(len(q)), arg] - q <= 1e-13 * scale, True)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
def test_thread_count_does_not_change_the_values_bitwise():
    interp, V, feet, costs, current = _inputs(4, "cubic", n=800)
    assert feet.shape[0] * feet.shape[1] * interp.stencil_size >= PARALLEL_WORK  # threaded path
    before = numba.get_num_threads()
    out = {}
    try:
        for threads in (1, 2):
            numba.set_num_threads(threads)
            out[threads] = interp.min_over_controls(V, feet, costs, 0.97, current=current)
    finally:
        numba.set_num_threads(before)
    for a, b in zip(out[1], out[2]):
        np.testing.assert_array_equal(a, b)


def test_nan_foot_gives_nan_only_where_every_control_is_nan():
    interp, V, feet, costs, current = _inputs(4, "cubic", n=4, K=3)
    feet[1, :, 2] = np.nan
    feet[2, 0, 0] = np.nan
    q, arg, _ = interp.min_over_controls(V, feet, costs, 1.0, current=current)
    assert np.isnan(q[1]) and arg[1] == -1
    assert np.all(np.isfinite(q[[0, 2, 3]])) and arg[2] in (1, 2)
