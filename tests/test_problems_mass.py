"""Problems with a mass matrix, M y' = f(y, u): validation, simulation, adjoint, files."""

import dataclasses

import casadi as ca
import numpy as np
import pytest
import scipy.sparse as sp

import problems


@pytest.fixture(scope="module")
def base():
    return problems.allen_cahn(n=21)


def _x0(p):
    return p.initial_states[next(iter(p.initial_states))]


def _tridiagonal(n):
    return sp.diags([np.full(n - 1, 1 / 6), np.full(n, 2 / 3), np.full(n - 1, 1 / 6)], [-1, 0, 1],
                    format="csc")


@pytest.mark.parametrize("run", [dict(method="euler", dt=1e-3),
                                 dict(method="radau", dt=0.01, hold=0.05),
                                 dict(method="radau", dt=0.01, control=lambda t: [np.sin(t)]),
                                 dict(method="bdf", dt=0.01, hold=0.1)])
def test_identity_mass_is_bitwise_todays_path(base, run):
    pI = dataclasses.replace(base, mass=sp.identity(base.n, format="csc"))
    a = problems.simulate(base, _x0(base), 1.0, **run)
    b = problems.simulate(pI, _x0(base), 1.0, **run)
    assert np.array_equal(a.y, b.y) and a.cost == b.cost
    assert np.array_equal(problems.adjoint(base, a).p, problems.adjoint(pI, b).p)
    assert np.array_equal(base.linearize().A, pI.linearize().A)
    assert np.array_equal(pI.linearize().E, np.eye(base.n)) and base.linearize().E is None


@pytest.mark.parametrize("method", ["euler", "radau"])
def test_diagonal_mass_equals_rescaled_problem(base, method):
    d = np.random.default_rng(0).uniform(0.5, 2.0, base.n)
    pD = dataclasses.replace(base, rhs=ca.DM(d) * base.rhs, mass=sp.diags(d, format="csc"))
    run = dict(method=method, dt=1e-3) if method == "euler" else dict(
        method=method, dt=0.01, hold=0.05, rtol=1e-10, atol=1e-12)
    a = problems.simulate(base, _x0(base), 1.0, **run)
    b = problems.simulate(pD, _x0(base), 1.0, **run)
    assert np.abs(a.y - b.y).max() <= 1e-12
    assert b.cost == pytest.approx(a.cost, rel=1e-12)
    ga, gb = problems.adjoint(base, a).gradient, problems.adjoint(pD, b).gradient
    assert np.abs(ga - gb).max() <= 1e-7 * np.abs(ga).max()


def test_adjoint_with_mass_matches_finite_differences(base):
    pM = dataclasses.replace(base, mass=_tridiagonal(base.n))
    run = dict(method="radau", dt=0.01, hold=0.1, rtol=1e-10, atol=1e-12)
    tr = problems.simulate(pM, _x0(base), 1.0, **run)
    g = problems.adjoint(pM, tr, rtol=1e-10, atol=1e-12).gradient
    e = np.random.default_rng(1).standard_normal(base.n)
    h = 1e-5
    fd = (problems.simulate(pM, _x0(base) + h * e, 1.0, **run).cost
          - problems.simulate(pM, _x0(base) - h * e, 1.0, **run).cost) / (2 * h)
    assert g @ e == pytest.approx(fd, rel=1e-4)


def test_mass_changes_the_trajectory_and_fingerprint(base):
    pM = dataclasses.replace(base, mass=_tridiagonal(base.n))
    a = problems.simulate(base, _x0(base), 0.5, method="radau", dt=0.01, hold=0.05)
    b = problems.simulate(pM, _x0(base), 0.5, method="radau", dt=0.01, hold=0.05)
    assert np.abs(a.y - b.y).max() > 1e-5
    assert problems.problem_fingerprint(base) != problems.problem_fingerprint(pM)
    with pytest.raises(ValueError, match="trajectory was simulated"):
        problems.adjoint(pM, a)


def test_explicit_euler_and_scipy_refuse_a_non_diagonal_mass(base):
    pM = dataclasses.replace(base, mass=_tridiagonal(base.n))
    with pytest.raises(ValueError, match="explicit Euler refuses a non-diagonal mass"):
        problems.simulate(pM, _x0(base), 0.1, method="euler")
    with pytest.raises(ValueError, match="method='bdf'"):
        problems.simulate(pM, _x0(base), 0.1, method="bdf", dt=0.01)


@pytest.mark.parametrize("dense", [False, True])
def test_mass_round_trips_through_a_file(base, tmp_path, dense):
    M = _tridiagonal(base.n)
    pM = dataclasses.replace(base, mass=M.toarray() if dense else M)
    q = problems.load(problems.save(pM, tmp_path / "p.npz"))
    assert sp.issparse(q.mass) != dense
    assert np.array_equal(sp.csc_array(q.mass).toarray(), M.toarray())
    assert problems.problem_fingerprint(q) == problems.problem_fingerprint(pM)
    from workbench.problemspec import ProblemSpec

    assert ProblemSpec.from_problem(pM).fingerprint != ProblemSpec.from_problem(base).fingerprint
    assert ProblemSpec.from_problem(q).fingerprint == ProblemSpec.from_problem(pM).fingerprint


def test_linearize_returns_the_mass_as_E(base):
    pM = dataclasses.replace(base, mass=_tridiagonal(base.n))
    assert isinstance(pM.linearize().E, np.ndarray)
    assert sp.issparse(pM.linearize(sparse=True).E)


@pytest.mark.parametrize("mass, match", [
    (np.eye(3), r"shape \(n, n\) = \(21, 21\)"),
    (sp.diags(np.r_[np.ones(20), np.nan]), "non-finite"),
    (sp.diags(np.r_[np.ones(20), -1.0]), "not positive definite"),
    (-np.eye(21), "not positive definite"),
    (np.triu(np.ones((21, 21))), "not symmetric"),
    ("identity", "mass must be a real"),
])
def test_bad_mass_is_refused_by_name(base, mass, match):
    with pytest.raises((ValueError, TypeError), match=match):
        dataclasses.replace(base, mass=mass)


def test_continuous_feedback_with_mass_matches_a_fine_hold(base):
    pM = dataclasses.replace(base, mass=_tridiagonal(base.n))
    K = 0.5 * np.ones((1, base.n))
    law = lambda y: -(K @ y)  # noqa: E731
    a = problems.simulate(pM, _x0(base), 1.0, feedback=law, method="radau", dt=0.01)
    assert not a.piecewise and "feedback u(y) at the stages" in a.message
    errors = []
    for hold in (0.004, 0.001):  # the zero-order hold's error is first order in the hold
        b = problems.simulate(pM, _x0(base), 1.0, feedback=law, method="radau", dt=hold, hold=hold)
        errors.append(np.abs(a.y[-1] - b.y[-1]).max() / np.abs(a.y[-1]).max())
    assert errors[1] <= 3e-3 and 3.0 <= errors[0] / errors[1] <= 5.0
