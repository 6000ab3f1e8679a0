"""The feet and costs of all node-control pairs: threads and the C allocator."""
import subprocess
import sys
import textwrap

import numpy as np
import pytest

import hjb
from hjb.stepping import blockwise, chunks, steps, velocities
from hjb.testing import manufactured


def _case():
    p = manufactured(3)
    grid = hjb.Grid.uniform(p.lo, p.hi, [9, 9, 9])
    return p, grid, grid.nodes()


@pytest.mark.parametrize("scheme", ["heun", "euler"])
def test_workers_do_not_change_the_feet_and_costs_bitwise(scheme):
    p, grid, X = _case()
    assert len(list(chunks(X.shape[0], p.controls.shape[0]))) >= 4  # several blocks
    out = {}
    for workers in (1, 2, 3):
        F, speed = velocities(p.f, X, p.controls, workers=workers)
        feet, costs, outside = steps(p.f, p.g, X, p.controls, grid, dt=0.05, discount=p.discount,
                                     scheme=scheme, velocities=F, count_outside=True,
                                     workers=workers)
        out[workers] = (speed, feet, costs, outside)
    for workers in (2, 3):
        for a, b in zip(out[1], out[workers]):
            np.testing.assert_array_equal(a, b)


def test_a_solve_with_threads_equals_the_serial_solve_bitwise():
    p = manufactured(2)
    grid = hjb.Grid.uniform(p.lo, p.hi, [41, 41])
    sols = [hjb.solve(p.f, p.g, grid, p.controls, discount=p.discount,
                      settings=hjb.GridSettings(progress=False, workers=w)) for w in (1, 2)]
    np.testing.assert_array_equal(sols[0].values, sols[1].values)
    np.testing.assert_array_equal(sols[0].policy, sols[1].policy)


def test_blockwise_raises_the_first_failing_block_in_order():
    def work(s):
        if s.start >= 2:
            raise ValueError(f"block {s.start}")
        return s.start

    blocks = [slice(i, i + 1) for i in range(6)]
    with pytest.raises(ValueError, match="block 2"):
        blockwise(work, blocks, 2)
    assert blockwise(lambda s: s.start, blocks, 2) == list(range(6))


def test_a_shape_error_in_f_names_the_shapes_from_a_worker_thread():
    p, grid, X = _case()
    with pytest.raises(ValueError, match=r"f\(X, U\) returned shape"):
        velocities(lambda X, U: X[:, :2], X, p.controls, workers=2)


def test_blas_is_held_to_one_thread_while_blocks_run_on_threads():
    from threadpoolctl import threadpool_info, threadpool_limits

    def blas_threads(s=None):
        return max(i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas")

    blocks = [slice(i, i + 1) for i in range(4)]
    with threadpool_limits(limits=2, user_api="blas"):  # the tests run with one (conftest)
        assert blas_threads() == 2
        assert blockwise(blas_threads, blocks, 2) == [1, 1, 1, 1]
        assert blockwise(blas_threads, blocks, 1) == [2, 2, 2, 2]  # serial: left alone
        assert blas_threads() == 2


@pytest.mark.parametrize("bad", [0, -1, 1.5, True])
def test_workers_must_be_a_positive_int(bad):
    with pytest.raises((TypeError, ValueError), match="workers"):
        hjb.GridSettings(workers=bad)


def test_workers_is_not_part_of_the_settings_key():
    assert hjb.GridSettings(workers=1).to_dict() == hjb.GridSettings().to_dict()


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="glibc malloc")
def test_freed_temporaries_are_reused_instead_of_faulted_in_again():
    # In a fresh process: four 1 MiB temporaries at a time, touched and freed, 40 times.
    # glibc's mmap threshold adapts to the size of the first freed one, and a block of
    # that size is mapped afresh each time (256 page faults); after keep_freed_memory()
    # they are reused.
    code = textwrap.dedent("""
        import resource, numpy as np
        from hjb.stepping import keep_freed_memory
        from hjb.interpolation import _COMPILE
        _COMPILE.join()  # the kernels' background compile (or cache load) allocates too
        def faults():
            return resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        def churn():
            before = faults()
            for _ in range(40):
                a = [np.ones(1 << 17) for _ in range(4)]
                del a
            return faults() - before
        cold = churn()
        keep_freed_memory()
        print(cold, churn())
    """)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={"PATH": "", "PYTHONPATH": ":".join(sys.path)})
    cold, warm = map(int, out.stdout.split())
    if cold < 20_000:
        pytest.skip(f"this allocator keeps freed blocks anyway ({cold} faults before)")
    assert warm < 2_000, (cold, warm)


def test_casadi_evaluated_models_give_the_same_feet_on_threads():
    # ReducedModel.f and g by CasADi's Function.map (which releases the GIL) from two
    # threads at once: the same values as one thread, bitwise.
    import problems
    import reduction

    problem = problems.burgers(n=31)
    basis = reduction.compute_basis(problem, "BT", 3)
    model = reduction.project(problem, basis, structure="casadi")
    assert model.evaluation[:2] == ("casadi", "casadi")
    grid = hjb.Grid.uniform([-1.0] * 3, [1.0] * 3, [7, 7, 7])
    X, controls = grid.nodes(), np.linspace(-1.0, 1.0, 201)[:, None]
    assert len(list(chunks(X.shape[0], controls.shape[0]))) >= 2  # several blocks
    out = [steps(model.f, model.g, X, controls, grid, dt=0.01, discount=0.0, scheme="heun",
                 workers=w) for w in (1, 2)]
    for a, b in zip(*out):
        np.testing.assert_array_equal(a, b)
