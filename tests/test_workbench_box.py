"""A box that covers the closed loop, or a feedback that says it left it: box growth in a
study (``ReductionSettings.box_growth``), :func:`workbench.cases.grown_box`, and
``HJBFeedback.outside`` / ``check_outside``."""
import dataclasses

import numpy as np
import pytest

import problems
import reduction
from workbench import GridHJB, HJBFeedback
from workbench.cases import grown_box
from workbench.settings import BOX_GROWTH, BOX_GROWTH_LIMIT, ReductionSettings, as_dict
from workbench.studies import StudySettings, study


def test_grown_box_covers_the_visited_range_within_the_limit():
    first = (np.array([-1.0, -1.0]), np.array([1.0, 1.0]))
    lo, hi = grown_box(first, first, (np.array([0.0, -3.0]), np.array([1.5, 0.5])), margin=0.1, limit=3.0)
    np.testing.assert_allclose(lo, [-1.0, -3.35])  # grown below on axis 1 only (pad 0.1 * 3.5)
    np.testing.assert_allclose(hi, [1.65, 1.0])
    far = grown_box(first, first, (np.array([-100.0, 0.0]), np.array([0.0, 0.0])), margin=0.0, limit=3.0)
    np.testing.assert_allclose(far[0], [-7.0, -1.0])  # capped: 3 widths of the first box
    inside = grown_box(first, first, (np.array([-0.5, -0.5]), np.array([0.5, 0.5])), margin=0.2, limit=3.0)
    np.testing.assert_array_equal(inside[0], first[0])
    np.testing.assert_array_equal(inside[1], first[1])


def _study(growth):
    p = problems.allen_cahn(n=10)
    s = StudySettings(hold=0.1, dt=0.05, baselines=("uncontrolled",))
    s = dataclasses.replace(s, reduction=dataclasses.replace(s.reduction, box="paper", a=0.05, box_growth=growth))
    return study(p, {"bump": p.initial_states["bump"]}, methods=("Ricc",), ranks=(1, 2),
                 hjb={1: GridHJB(41), 2: GridHJB(15)}, controls=11, T=1.0, settings=s, jobs=1, progress=False)


@pytest.fixture(scope="module")
def studies():
    return _study(0), _study(BOX_GROWTH)


def test_a_study_grows_a_box_its_closed_loops_leave(studies):
    fixed, grown = studies
    for before, after in zip(fixed.results, grown.results):
        b, a = before.numbers, after.numbers
        assert b["outside"]["bump"] == 1.0 and "outside_rounds" not in b  # box_growth=0: as built
        rounds = a["outside_rounds"]
        assert rounds[0] == 1.0 and rounds[-1] == a["outside"]["bump"] and 2 <= len(rounds) <= BOX_GROWTH + 1
        assert np.all(np.array(a["box_lo"]) <= a["box_first_lo"]) and np.all(np.array(a["box_hi"]) >= a["box_first_hi"])
        width = np.array(a["box_first_hi"]) - np.array(a["box_first_lo"])
        assert np.all(np.array(a["box_hi"]) <= np.array(a["box_first_hi"]) + BOX_GROWTH_LIMIT * width + 1e-12)
        assert a["converged"] and not a["hjb_reused"]
    # rank 2: the grown box holds most of the closed loop, and the feedback costs less
    r2 = grown.results[1].numbers
    assert r2["outside"]["bump"] <= 0.5 and r2["cost"]["bump"] < fixed.results[1].numbers["cost"]["bump"]


def test_box_growth_is_a_checked_setting_out_of_the_key_at_its_default():
    assert "box_growth" not in as_dict(ReductionSettings())
    assert as_dict(ReductionSettings(box_growth=0))["box_growth"] == 0
    with pytest.raises(ValueError, match=r"box_growth=-1 must be an int >= 0"):
        ReductionSettings(box_growth=-1)
    with pytest.raises(ValueError, match=r"box_growth=1.5 must be an int >= 0"):
        ReductionSettings(box_growth=1.5)


def test_the_feedback_measures_and_warns_how_often_a_trajectory_leaves_its_box():
    p = problems.allen_cahn(n=10)
    basis = reduction.riccati_basis(p, 1)
    fb = HJBFeedback(problem=p, W=basis.W, gradient=lambda Z: np.zeros_like(Z),
                     controls=np.linspace(-1, 1, 5)[:, None], box=([-0.1], [0.1]))
    Y = np.outer([0.0, 0.05, -0.05, 0.5, -0.5, 1, 2, 3, 4, 5], basis.V[:, 0])  # W'y = t (W'V = I)
    share = fb.outside(Y)
    assert share == pytest.approx(0.7)
    with pytest.warns(reduction.BoxWarning, match=r"70 % of the 10 states have W'y outside the HJB box"):
        fb.check_outside(Y, what="Ricc l=1 from 'bump'")
    assert fb.check_outside(Y, threshold=0.9) == share  # below the threshold: no warning
    assert HJBFeedback(problem=p, W=basis.W, gradient=fb.gradient, controls=fb.controls).outside(Y) == 0.0
    with pytest.raises(ValueError, match=r"box must be \(lo, hi\) with lo <= hi of shape \(1,\)"):
        HJBFeedback(problem=p, W=basis.W, gradient=fb.gradient, controls=fb.controls, box=([0.0, 0.0], [1.0, 1.0]))


def test_the_findings_name_the_growth_rounds(studies):
    from workbench.report import findings

    _, grown = studies
    lines = [t for t in findings(grown) if t.startswith("The HJB box grew")]
    assert len(lines) == 1 and "Ricc l=2 (100 % -> " in lines[0]
