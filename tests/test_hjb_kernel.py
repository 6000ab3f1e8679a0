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


@pytest.mark.parametrize("kind", ["cubic", "linear"])
def test_the_local_kernel_without_a_window_is_the_full_kernel_bitwise(kind):
    # Two compiled kernels share one source (numba prunes the local search from one of
    # them): with window 0 the local one must compute exactly what the other does.
    interp, V, feet, costs, current = _inputs(3, kind, K=7)
    feet[5, :, 1] = np.nan
    feet[6, 2, 0] = np.nan
    n = feet.shape[0]
    outs = []
    for window in (1, 0):  # the kernel of window 1, run with window 0
        out = (np.empty(n), np.empty(n, dtype=np.int64), np.full(n, np.nan))
        interp._minimize(window)(V, feet, costs, 0.97, interp._args, current, 0, out, 0, n)
        outs.append(out)
    assert interp._minimize(1).args[0] is not interp._minimize(0).args[0]
    for a, b in zip(*outs):
        np.testing.assert_array_equal(a, b)


def test_nan_foot_gives_nan_only_where_every_control_is_nan():
    interp, V, feet, costs, current = _inputs(4, "cubic", n=4, K=3)
    feet[1, :, 2] = np.nan
    feet[2, 0, 0] = np.nan
    q, arg, _ = interp.min_over_controls(V, feet, costs, 1.0, current=current)
    assert np.isnan(q[1]) and arg[1] == -1
    assert np.all(np.isfinite(q[[0, 2, 3]])) and arg[2] in (1, 2)


def test_window_search_is_bounded_by_the_full_search_and_the_current_control():
    interp, V, feet, costs, current = _inputs(3, "cubic", K=41)
    full = interp.min_over_controls(V, feet, costs, 0.97, current=current)
    local = interp.min_over_controls(V, feet, costs, 0.97, current=current, window=3)
    np.testing.assert_array_equal(local[2], full[2])  # the current control's Q-value
    assert np.all(full[0] <= local[0]) and np.all(local[0] <= local[2])
    # from the argmin, a window search returns the full search's minimum
    again = interp.min_over_controls(V, feet, costs, 0.97, current=full[1], window=3)
    np.testing.assert_array_equal(again[0], full[0])
    np.testing.assert_array_equal(again[1], full[1])


@pytest.mark.parametrize("K, window", [(441, 6), (301, 4), (60, 2), (9, 1)])
def test_window_search_finds_a_far_minimum_of_each_basin_wider_than_its_step(K, window):
    # V = 0, so Q = costs: per node two parabolas in k, the lower one (by 0.5) centred
    # anywhere, both wider than the step 2 w + 1; the current control anywhere. The search
    # must return the full search's minimum and argmin at every node.
    rng = np.random.default_rng(K)
    n = 2000
    grid = hjb.Grid.uniform([-1.0], [1.0], [7])
    interp = hjb.Interpolator.on(grid, "cubic")
    k = np.arange(K)[None, :]
    a, b = rng.uniform(0, K - 1, (2, n, 1))
    width = (2 * window + 1) * rng.uniform(1.5, 4.0, (n, 1))
    costs = np.minimum(((k - a) / width) ** 2, ((k - b) / width) ** 2 - 0.5)
    feet = np.zeros((n, K, 1))
    current = rng.integers(0, K, n)
    full = interp.min_over_controls(np.zeros(7), feet, costs, 1.0, current=current)
    local = interp.min_over_controls(np.zeros(7), feet, costs, 1.0, current=current,
                                     window=window)
    np.testing.assert_array_equal(local[1], full[1])
    np.testing.assert_array_equal(local[0], full[0])
    np.testing.assert_array_equal(local[2], costs[np.arange(n), current])


@pytest.mark.parametrize("centre, depth, why", [
    (58, 0.1, "a sample farther out is the side's lowest"),
    (52, 0.05, "the sample next to the window is below the window's edge"),
])
def test_window_search_finds_a_lower_valley_whose_samples_are_above_the_window(centre, depth,
                                                                              why):
    # As at nodes on the box's boundary (the feet's projection makes Q two-valleyed in u):
    # K = 101, w = 6 (step 13), current control 40, so the window 34..46 and the samples
    # 48, 61, 74, 87, 100 above it. Q = min(1 + 0.01 (k - 40)^2, 0.5 + depth (k - centre)^2):
    # the lower valley (0.5 at the centre) has its samples on its walls, above the window's
    # minimum 1, but they show it (see ``why``).
    grid = hjb.Grid.uniform([-1.0], [1.0], [7])
    interp = hjb.Interpolator.on(grid, "cubic")
    k = np.arange(101.0)
    costs = np.minimum(1 + 0.01 * (k - 40) ** 2, 0.5 + depth * (k - centre) ** 2)[None, :]
    samples = costs[0, [48, 61, 74, 87, 100]]
    assert samples.min() > 1.0  # no sample below the window's minimum
    q, arg, qc = interp.min_over_controls(np.zeros(7), np.zeros((1, 101, 1)), costs, 1.0,
                                          current=np.array([40]), window=6)
    assert (q[0], arg[0], qc[0]) == (0.5, centre, 1.0)


def test_window_search_does_not_search_farther_where_q_rises_away_from_the_window():
    # One valley at the current control: the window and the samples only (the lowest sample
    # on each side the one next to the window, above the window's edge), whatever lies
    # between two samples.
    grid = hjb.Grid.uniform([-1.0], [1.0], [7])
    interp = hjb.Interpolator.on(grid, "cubic")
    k = np.arange(101.0)
    costs = (1 + 0.01 * (k - 40) ** 2)[None, :].copy()
    costs[0, 55] = 0.0  # a dip the samples 48 and 61 do not show
    q, arg, _ = interp.min_over_controls(np.zeros(7), np.zeros((1, 101, 1)), costs, 1.0,
                                         current=np.array([40]), window=6)
    assert (q[0], arg[0]) == (1.0, 40)


def test_window_search_falls_back_to_every_control_from_an_edge_of_the_last_search():
    # K = 60, w = 2 (step 5), current control 0: the window 0..2 and controls 4, 9, ..., 59.
    # The best sample, 9, is not the one next to the window (another valley), so 5..13 come
    # next; their best, 13, is on that range's edge, so 9..17; their best, 17, is on that
    # edge too, so every control is searched, which finds the narrow lower dip at 30.
    grid = hjb.Grid.uniform([-1.0], [1.0], [7])
    interp = hjb.Interpolator.on(grid, "linear")
    costs = np.ones((1, 60))
    costs[0, [9, 13, 17, 30]] = 0.5, 0.4, 0.35, 0.1
    q, arg, qc = interp.min_over_controls(np.zeros(7), np.zeros((1, 60, 1)), costs, 1.0,
                                          current=np.array([0]), window=2)
    assert (q[0], arg[0], qc[0]) == (0.1, 30, 1.0)
    costs[0, 30] = 1.0  # without the dip: 17, from the third search
    q, arg, _ = interp.min_over_controls(np.zeros(7), np.zeros((1, 60, 1)), costs, 1.0,
                                         current=np.array([0]), window=2)
    assert (q[0], arg[0]) == (0.35, 17)
    costs[0, 17] = 1.0  # 13 inside the third search: no full search, the dip unseen
    costs[0, 30] = 0.1
    q, arg, _ = interp.min_over_controls(np.zeros(7), np.zeros((1, 60, 1)), costs, 1.0,
                                         current=np.array([0]), window=2)
    assert (q[0], arg[0]) == (0.4, 13)


def test_window_must_be_a_nonnegative_int():
    interp, V, feet, costs, current = _inputs(2, "linear", n=4, K=3)
    with pytest.raises(ValueError, match="window=-1"):
        interp.min_over_controls(V, feet, costs, 1.0, current=current, window=-1)


def test_local_improvements_reach_the_full_search_fixed_point():
    from hjb.testing import manufactured

    p = manufactured(2)
    settings = hjb.GridSettings(progress=False, tol=1e-8)
    a, b = (hjb.solve(p.f, p.g, p.grid(15), p.controls, discount=p.discount,
                      settings=settings.replace(control_window=w)) for w in (0, None))
    assert a.converged and b.converged
    assert np.abs(a.values - b.values).max() <= 10 * settings.tol * a.dt * np.abs(a.values).max()
    with pytest.raises(ValueError, match="control_window=-2"):
        hjb.GridSettings(control_window=-2)
    assert "control_window" not in hjb.GridSettings().to_dict()


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
def test_thread_count_does_not_change_a_solve_bitwise():
    from hjb.testing import manufactured

    p = manufactured(3)
    grid = p.grid(11)
    assert grid.size * len(p.controls) * 4**3 >= PARALLEL_WORK  # threaded improvement sweeps
    settings = hjb.GridSettings(progress=False, evaluation="krylov")
    before = numba.get_num_threads()
    out = {}
    try:
        for threads in (1, 2):
            numba.set_num_threads(threads)
            out[threads] = hjb.solve(p.f, p.g, grid, p.controls, discount=p.discount,
                                     settings=settings)
    finally:
        numba.set_num_threads(before)
    assert out[1].converged and out[1].iterations == out[2].iterations
    np.testing.assert_array_equal(out[1].values, out[2].values)
    np.testing.assert_array_equal(out[1].policy, out[2].policy)


@pytest.mark.skipif(numba.config.NUMBA_NUM_THREADS < 2, reason="needs 2 numba threads")
@pytest.mark.parametrize("n, work", [(10, PARALLEL_WORK), (1000, 1 << 26), (7, 1 << 30)])
def test_launch_covers_every_point_once_and_raises_a_block_failure(n, work):
    from hjb.interpolation import _launch

    before = numba.get_num_threads()
    numba.set_num_threads(2)
    try:
        hits = np.zeros(n, dtype=int)

        def block(out, start, stop):
            out[start:stop] += 1

        _launch(block, n, work, hits)
        np.testing.assert_array_equal(hits, 1)

        def failing(start, stop):
            if start <= n // 2 < stop:
                raise IndexError(f"block {start}:{stop}")

        with pytest.raises(IndexError, match="block"):
            _launch(failing, n, work)
    finally:
        numba.set_num_threads(before)


# ----- the background compile started by ``import hjb`` --------------------------------------
def _fresh(code: str) -> str:
    import subprocess
    import sys
    import textwrap

    out = subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True,
                         text=True, timeout=300)
    assert out.returncode == 0, out.stdout + out.stderr
    return out.stdout


def test_background_compile_has_the_signatures_of_real_calls():
    # Each kernel compiled (or loaded) once by the import's thread; a solve of each interpolant,
    # with Krylov evaluation and local improvements, and a result's value and gradient add
    # no second signature (a mismatch of types would compile the kernel again, seconds).
    out = _fresh("""
        import numpy as np, hjb
        from hjb import interpolation as I
        I._COMPILE.join()
        kernels = (I._min_block_cubic, I._local_block_cubic, I._evaluate_cubic,
                   I._min_block_linear, I._local_block_linear, I._evaluate_linear)
        before = [len(k.signatures) for k in kernels]
        from hjb.testing import linear_quadratic
        p = linear_quadratic([[0.5]], [[1.0]], [[1.0]], [[1.0]])
        for kind in ("cubic", "linear"):
            sol = hjb.solve(p.f, p.g, hjb.Grid.uniform([-1], [1], [41]), np.linspace(-3, 3, 301),
                            settings=hjb.GridSettings(progress=False, interpolation=kind))
            sol.value(np.zeros((3, 1))), sol.gradient(np.zeros((3, 1)))
        print(before, [len(k.signatures) for k in kernels])
    """)
    ones = str([1] * 6)
    assert out.split("]")[0] + "]" == ones and out.strip().endswith(ones), out


def test_fork_waits_for_the_background_compile():
    # A child forked right after the import never inherits numba's compiler lock held by the
    # compile thread (it would hang at its first compile): the fork waits for the thread.
    out = _fresh("""
        import os, numpy as np, hjb
        from hjb import interpolation as I
        pid = os.fork()
        if pid == 0:
            grid = hjb.Grid.uniform([0.0], [1.0], [5])
            interp = hjb.Interpolator.on(grid, "cubic")
            q = interp.min_over_controls(np.arange(5.0), np.full((1, 2, 1), 0.5),
                                         np.zeros((1, 2)), 1.0)[0]
            os._exit(0 if (not I._COMPILE.is_alive() and q[0] == 2.0) else 3)
        _, status = os.waitpid(pid, 0)
        print(os.waitstatus_to_exitcode(status))
    """)
    assert out.strip() == "0", out


def test_cache_lock_lets_one_holder_compile_at_a_time():
    # The background compiles of processes sharing a numba cache take turns per kernel
    # (flock); two holders in one process conflict the same way (one open file each).
    import threading

    from hjb import interpolation as I

    pytest.importorskip("fcntl")
    I._COMPILE.join()  # its compile takes the same lock
    entered = threading.Event()

    def second():
        with I._cache_lock():
            entered.set()

    with I._cache_lock():
        other = threading.Thread(target=second)
        other.start()
        assert not entered.wait(0.5)  # blocked while this one holds it
    assert entered.wait(30)
    other.join()
