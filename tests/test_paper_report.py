"""The paper report reads the numbers the run computed: rendering it from stored results
builds no problem and no basis, and its box-fraction sentence equals the fractions
recomputed from the bases."""
import dataclasses

import numpy as np
import pytest

import problems
import reduction
import workbench.pipeline as pipeline
import workbench.problemspec as ps
from workbench.paper import experiments
from workbench.paper.report import box_fractions, write_report
from workbench.paper.settings import paper_scheme, table1_settings
from workbench.report import fmt


@pytest.fixture(scope="module")
def table1():
    """A small Table 1 (n = 15, POD and Ricc at l = 1, 2) and its paper's-scheme variant,
    run as the paper run runs them."""
    s = table1_settings(True)
    red = dataclasses.replace(s.reduction.with_hjb(ranks=(1, 2), grid={1: 21, 2: 9}),
                              methods=("POD", "Ricc"), controls=(-2.0, 2.0, 21))
    s = dataclasses.replace(s, reduction=red, figure_states=(), figure_cases=(), baselines=())
    small = problems.advection_diffusion(n=15)
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(experiments, "table1_problem", lambda: small)
        ran = experiments.run_experiments(s, None, variants=(paper_scheme(s),), jobs=1, progress=False)
    return ran.table1, ran.variants[0]


def _recomputed(t1):
    """The fractions from the bases themselves (what the report used to compute)."""
    s = t1.settings
    r, vt = s.reduction, s.value_test
    p = t1.problem.build()
    X = reduction.cube_samples(p.n, vt.a, vt.vectors, seed=vt.seed)
    fr = []
    for m in r.methods:
        for k in r.ranks:
            b = pipeline.full_basis(t1.problem, m, r.snapshot_T, r.snapshot_dt, r.snapshot_integrator).truncate(k)
            fr.append((np.abs(b.reduce(X)) / reduction.reduced_box(b, r.a)[1]).ravel())
    allf = np.concatenate(fr)
    return float(allf.max()), float(allf.mean())


def _refuse(*args, **kwargs):
    raise AssertionError("the report computed: it built a problem or a basis")


def test_the_report_only_reads_the_run_s_numbers(table1, tmp_path, monkeypatch):
    t1, variant = table1
    expected = _recomputed(t1)
    ours = box_fractions(t1)
    assert ours[0] == expected[0] and ours[1] == pytest.approx(expected[1], rel=1e-12)
    assert 0 < ours[1] < ours[0] <= 1  # test states of the cube |x| <= a lie in the paper's box
    # a stored result in a fresh process: no problem memoized, and nothing may be built
    ps._BUILT.clear()
    pipeline.full_basis.cache_clear()
    for owner, name in ((problems.Problem, "__post_init__"), (reduction.Basis, "__post_init__"),
                        (reduction, "compute_basis"), (reduction, "cube_samples"), (reduction, "reduced_box"),
                        (pipeline, "full_basis"), (ps.ProblemSpec, "build"), (experiments, "table1_problem"),
                        (problems, "advection_diffusion")):
        monkeypatch.setattr(owner, name, _refuse)
    text = write_report(tmp_path, t1=t1, variant=variant, quick=True).read_text()
    assert (f"lie at most {fmt(ours[0], 2)}, on average {fmt(ours[1], 2)}, of the way to the box's faces"
            in text)
    assert "lambda = 0 here" in text  # the discount, read from the stored problem
