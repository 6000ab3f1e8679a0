"""Spectral abscissa of the full linearization closed by a reduced law (reduction.stability)."""

import casadi as ca
import numpy as np
import pytest
import scipy.sparse as sp

import problems
import reduction
from reduction.stability import closed_loop_abscissa

A = np.diag([0.5, -1.0, -2.0])


def _linear(discount: float = 0.2) -> problems.Problem:
    w, u = ca.SX.sym("w", 3), ca.SX.sym("u")
    return problems.Problem(state=w, control=u, rhs=ca.DM(A) @ w + ca.DM(np.ones(3)) * u,
                            cost=ca.sumsqr(w) + u**2, discount=discount, name="unstable3")


def test_a_basis_that_misses_the_unstable_mode_leaves_its_eigenvalue():
    # u = -K_l W'x with W = [e2, e3] has no first column: (A - B K_l W') e1 = 0.5 e1 exactly,
    # and the other eigenvalues are the reduced closed loop's (stable)
    p = _linear()
    miss = reduction.Basis.from_vectors(np.eye(3)[:, 1:])
    ab = reduction.reduced_lqr_abscissa(p, miss)
    assert ab.method == "dense" and ab.value == pytest.approx(0.5, abs=1e-12)
    Kl = reduction.reduced_lqr(p, miss).K
    rest = np.linalg.eigvals(np.diag([-1.0, -2.0]) - np.ones((2, 1)) @ Kl)
    np.testing.assert_allclose(np.sort(ab.eigenvalues.real), np.sort(np.r_[0.5, rest.real]), atol=1e-12)
    # a basis with the unstable mode: the reduced LQR stabilizes the full model below discount/2
    hit = reduction.Basis.from_vectors(np.eye(3)[:, :2])
    assert reduction.reduced_lqr_abscissa(p, hit).value < 0.5 * p.discount


def test_shift_invert_agrees_with_the_dense_eigenvalues(rng):
    n = 60
    main = -np.linspace(0.5, 30.0, n)
    main[0] = 0.3
    M = np.diag(main) + np.diag(0.1 * np.ones(n - 1), 1)
    B, K = rng.standard_normal((n, 1)), 0.05 * rng.standard_normal((1, n))
    dense = closed_loop_abscissa(M, B, K)
    near = closed_loop_abscissa(sp.csc_array(M), B, K,
                                shift=0.5, dense_max=10)
    assert near.method == "shift-invert" and len(near.eigenvalues) == 6
    assert near.value == pytest.approx(dense.value, abs=1e-9)
    assert dense.value == pytest.approx(np.max(np.linalg.eigvals(M - B @ K).real), abs=1e-12)


def test_bad_shapes_name_them():
    with pytest.raises(ValueError, match=r"K shape \(m, 3\)"):
        closed_loop_abscissa(A, np.ones((3, 1)), np.ones((1, 2)))
    with pytest.raises(ValueError, match=r"K must have shape \(1, 2\)"):
        reduction.reduced_lqr_abscissa(_linear(), reduction.Basis.from_vectors(np.eye(3)[:, 1:]), K=np.ones((1, 3)))
