"""Workbench building blocks against exact answers: the full-order HJB feedback, the
open-loop check's verdicts, the report's tables."""
import dataclasses

import numpy as np
import pytest

import problems
import reduction
from workbench.feedback import HJBFeedback, outside_fraction
from workbench.openloop import OpenLoopResult
from workbench.validation import _gap, validate_feedbacks


@pytest.fixture(scope="module")
def linear():
    p = problems.advection_diffusion(n=21)
    basis = reduction.riccati_basis(p, 3)
    red = reduction.reduced_lqr(p, basis)
    return p, basis, red


def test_hjb_feedback_is_the_discrete_argmin_of_the_hamiltonian(linear, rng):
    """With Dv_l = 2 P_l z (exact reduced value z'P_l z), f = Ax + Bu and g = x'Qx + R u^2,
    the Hamiltonian is a parabola in u: its argmin over the set is the control nearest to
    the clipped minimizer u* = -B'W Dv_l / (2R)."""
    p, basis, red = linear
    lin = p.linearize()
    controls = np.linspace(-2, 2, 41)[:, None]
    lo, hi = reduction.reduced_box(basis, 0.2)
    fb = HJBFeedback(problem=p, W=basis.W, gradient=lambda Z: 2 * Z @ red.P, controls=controls,
                     lo=lo, hi=hi)
    X = rng.uniform(-0.4, 0.4, (30, p.n))
    U, H = fb.values(X)
    p_full = 2 * (X @ basis.W) @ red.P @ basis.W.T  # (N, n): W Dv_l(W'x)
    u_star = np.clip(-(p_full @ lin.B[:, 0]) / (2 * lin.R[0, 0]), -2, 2)
    expected = controls[np.argmin(np.abs(controls[:, 0][None, :] - u_star[:, None]), axis=1)]
    np.testing.assert_array_equal(U, expected)
    # the minimized Hamiltonian equals f . Dv + g at that control
    Hx = np.einsum("nj,nj->n", p.f(X, U), p_full) + p.g(X, U)
    np.testing.assert_allclose(H, Hx, rtol=1e-12, atol=1e-14)
    assert fb(X[0]).shape == (1,) and fb(X[0])[0] == U[0, 0]


def test_outside_fraction(linear):
    p, basis, _ = linear
    lo, hi = reduction.reduced_box(basis, 0.2)
    inside = reduction.cube_samples(p.n, 0.2, 20, seed=1)
    assert outside_fraction(basis.W, lo, hi, inside) == 0.0  # the paper's box contains the cube
    assert outside_fraction(basis.W, lo, hi, 10 * inside) > 0.5


def _optimum(cost, objective=None, success=True):
    return dict(cost=cost, objective=cost if objective is None else objective, success=success)


def test_gap_verdicts():
    opt = _optimum(1.0, objective=0.999)  # transcription discrepancy 1e-3
    assert _gap("a", "x", 1.05, 1.0, True, opt, 1e-4).verdict == "ok"
    assert _gap("a", "x", 0.9995, 1.0, True, opt, 1e-4).verdict == "ok"  # within 1.1e-3
    bug = _gap("a", "x", 0.99, 1.0, True, opt, 1e-4)
    assert bug.verdict == "bug" and "BUG" in bug.message and bug.tolerance == pytest.approx(1.1e-3)
    assert _gap("LQR", "x", 0.8, 12.0, False, opt, 1e-4).verdict == "unbounded"
    assert _gap("a", "x", 0.5, 1.0, True, _optimum(1.0, success=False), 1e-4).verdict == "no optimum"


def test_validate_feedbacks_on_a_small_problem():
    """Clipped LQR and u = 0 stay above the bounded optimum; an optimum that is not optimal
    (inflated by hand) is exposed as a bug; unbounded LQR is not compared."""
    p = problems.advection_diffusion(n=11, discount=0.5, control_bounds=(-0.3, 0.3))
    lin = p.linearize()
    lq = reduction.lqr(lin.A, lin.B, lin.Q, lin.R, discount=p.discount)
    x0 = 0.3 * lin.B[:, 0]
    feedbacks = {
        "clipped LQR": lambda y: np.clip(-lq.K @ y, -0.3, 0.3),
        "zero": lambda y: np.zeros(1),
        "LQR": lambda y: -lq.K @ y,
    }
    res, opt = validate_feedbacks(p, x0, feedbacks, 2.0, hold=0.1, state="B")
    assert opt.success and len(opt.u) == 20
    verdict = {g.name: g.verdict for g in res.gaps}
    assert verdict == {"clipped LQR": "ok", "zero": "ok", "LQR": "unbounded"}
    assert all(g.gap > -g.tolerance for g in res.gaps if g.bounded)
    assert res.to_json()["bugs"] == []
    fake = dataclasses.replace(opt, cost=opt.cost * 1.5, objective=opt.cost * 1.5)
    res2, _ = validate_feedbacks(p, x0, {"clipped LQR": feedbacks["clipped LQR"]}, 2.0, hold=0.1,
                                 open_loop=fake)
    assert [g.verdict for g in res2.gaps] == ["bug"] and len(res2.to_json()["bugs"]) == 1
    with pytest.raises(ValueError, match="T=2.0 must be a positive multiple of hold=0.3"):
        validate_feedbacks(p, x0, feedbacks, 2.0, hold=0.3)
    with pytest.raises(ValueError, match=r"integrator must be one of \['radau', 'bdf'\]"):
        validate_feedbacks(p, x0, feedbacks, 2.0, hold=0.1, integrator="euler")
    assert isinstance(opt, OpenLoopResult)
