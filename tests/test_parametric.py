"""Parametric problems: declared parameters, substitution, the augmented problem, save/load,
parametric bases, the reduced model that keeps the parameters and one HJB over a range."""

import pickle

import casadi as ca
import numpy as np
import pytest

import hjb
import problems
import reduction
from problems import Parameter


@pytest.fixture(scope="module")
def family():
    return problems.parametric_burgers(n=21, nu=(0.1, 0.3), coefficient=(3.0, 7.0))


def _points(n, m=1, N=6, seed=0):
    rng = np.random.default_rng(seed)
    return 0.3 * rng.standard_normal((N, n)), rng.standard_normal((N, m))


@pytest.mark.parametrize("nu, coefficient", [(0.1, 5.0), (0.25, 3.0), (0.3, 6.5)])
def test_at_a_value_is_bitwise_the_problem_built_with_it(family, nu, coefficient):
    q = family.at(nu=nu, coefficient=coefficient)
    ref = problems.burgers(n=21, nu=nu, coefficient=coefficient)
    Y, U = _points(21)
    assert q.parameters == () and q.name == f"burgers[nu={nu:g}, coefficient={coefficient:g}]"
    np.testing.assert_array_equal(q.f(Y, U), ref.f(Y, U))
    np.testing.assert_array_equal(q.g(Y, U), ref.g(Y, U))
    np.testing.assert_array_equal(q.h(Y), ref.h(Y))
    np.testing.assert_array_equal(q.f_y(Y[0], U[0]), ref.f_y(Y[0], U[0]))
    np.testing.assert_array_equal(q.linearize().A, ref.linearize().A)


def test_a_parametric_problem_evaluates_at_its_defaults(family):
    ref = problems.burgers(n=21)
    Y, U = _points(21)
    np.testing.assert_array_equal(family.f(Y, U), ref.f(Y, U))
    np.testing.assert_array_equal(family.g(Y, U), ref.g(Y, U))
    assert ca.depends_on(family.rhs, family.parameters[0].symbol)  # the expression keeps nu
    # unnamed parameters keep their defaults
    np.testing.assert_array_equal(family.at(nu=0.15).f(Y, U),
                                  problems.burgers(n=21, nu=0.15).f(Y, U))
    lo, hi = family.parameter_bounds
    np.testing.assert_array_equal(lo, [0.1, 3.0]) and np.testing.assert_array_equal(hi, [0.3, 7.0])


def test_at_checks_names_and_bounds(family):
    with pytest.raises(ValueError, match=r"has no parameters \['mu'\]; its parameters are \['nu', 'coefficient'\]"):
        family.at(mu=1.0)
    with pytest.raises(ValueError, match=r"nu=0.5 lies outside the parameter's bounds \[0.1, 0.3\]"):
        family.at(nu=0.5)
    plain = problems.burgers(n=11)
    assert plain.at() is plain and plain.augmented() is plain
    with pytest.raises(ValueError, match=r"has no parameters, got \['nu'\]"):
        plain.at(nu=0.2)


def test_parameter_validation():
    a = ca.SX.sym("a")
    with pytest.raises(ValueError, match=r"default=2.0 of parameter 'a' lies outside its bounds"):
        Parameter("a", a, 2.0, (0.0, 1.0))
    with pytest.raises(TypeError, match=r"must be a pure scalar CasADi symbol"):
        Parameter("a", 2 * a, 0.5, (0.0, 1.0))
    with pytest.raises(ValueError, match=r"must be finite with lo <= hi"):
        Parameter("a", a, 0.5, (1.0, 0.0))
    with pytest.raises(ValueError, match=r"must be a Python identifier"):
        Parameter("a b", a, 0.5, (0.0, 1.0))
    y, u = ca.SX.sym("y"), ca.SX.sym("u")
    p = Parameter("a", a, 0.5, (0.0, 1.0))
    with pytest.raises(ValueError, match=r"parameter names must be distinct"):
        problems.Problem(state=y, control=u, rhs=-a * y + u, cost=y**2 + u**2, parameters=(p, p))
    with pytest.raises(TypeError, match=r"is a MX symbol but the state is SX"):
        problems.Problem(state=y, control=u, rhs=-y + u, cost=y**2 + u**2,
                         parameters=(Parameter("b", ca.MX.sym("b"), 0.0, (0.0, 1.0)),))
    with pytest.raises(ValueError, match=r"other than the state, the control and the declared parameters"):
        problems.Problem(state=y, control=u, rhs=-a * y + u, cost=y**2 + u**2)


@pytest.mark.parametrize("kind", [ca.SX, ca.MX])
def test_augmented_trajectories_are_those_at_the_value(kind):
    n = 8
    y, u, k = kind.sym("y", n), kind.sym("u"), kind.sym("k")
    L = -2 * np.eye(n) + np.eye(n, k=1) + np.eye(n, k=-1)
    rhs = k * (ca.DM(L) @ y) + y - y**3 + ca.DM(np.linspace(0, 1, n)) @ u
    p = problems.Problem(state=y, control=u, rhs=rhs, cost=ca.sumsqr(y) + u**2, discount=0.5,
                         parameters=(Parameter("k", k, 1.0, (0.5, 2.0)),),
                         initial_states={"a": np.linspace(-1, 1, n)})
    aug = p.augmented()
    assert aug.n == n + 1 and aug.parameters == () and aug.set_point[0][-1] == 1.0
    np.testing.assert_array_equal(aug.initial_states["a"][-1], 1.0)
    x0 = np.sin(np.linspace(0, 3, n))
    law = lambda x: np.array([-0.5 * x[:n].sum()])  # noqa: E731
    ref = problems.simulate(p.at(k=1.5), x0, 1.0, feedback=law, method="radau", dt=0.05)
    tr = problems.simulate(aug, np.r_[x0, 1.5], 1.0, feedback=law, method="radau", dt=0.05)
    np.testing.assert_allclose(tr.y[:, :n], ref.y, rtol=1e-7, atol=1e-9)
    np.testing.assert_array_equal(tr.y[:, n], 1.5)
    assert abs(tr.cost - ref.cost) <= 1e-7 * ref.cost


def test_save_load_and_pickle_keep_the_parameters(family, tmp_path):
    Y, U = _points(21)
    for q in (problems.load(problems.save(family, tmp_path / "p.npz")),
              pickle.loads(pickle.dumps(family))):
        assert [(p.name, p.default, p.bounds) for p in q.parameters] == \
               [(p.name, p.default, p.bounds) for p in family.parameters]
        np.testing.assert_array_equal(q.at(nu=0.15, coefficient=4.0).f(Y, U),
                                      family.at(nu=0.15, coefficient=4.0).f(Y, U))


def test_projection_keeps_the_parameters_and_fixes_them_exactly(family):
    basis = reduction.riccati_basis(family, 3)
    model = reduction.project(family, basis)
    assert model.rank == 5 and model.basis.n == 23 and model.structure == "polynomial"
    Z, U = _points(3, seed=1)
    for nu, c in ((0.1, 3.0), (0.22, 6.0)):
        ref = reduction.project(family.at(nu=nu, coefficient=c), basis)
        sl = reduction.FixedParameter.of(model, family, nu=nu, coefficient=c)
        scale = np.abs(ref.f(Z, U)).max()
        assert np.abs(sl.f(Z, U) - ref.f(Z, U)).max() <= 1e-13 * scale
        np.testing.assert_allclose(sl.g(Z, U), ref.g(Z, U), rtol=1e-13)
        full = model.f(np.hstack([Z, np.tile([nu, c], (len(Z), 1))]), U)
        np.testing.assert_array_equal(full[:, 3:], 0.0)  # p' = 0
    with pytest.raises(ValueError, match=r"must be the reduced model of the parametric problem"):
        reduction.FixedParameter.of(reduction.project(family.at(), basis), family, nu=0.2)


def test_parametric_riccati_basis_of_one_sample_is_the_riccati_basis(family):
    b = reduction.parametric_basis(family, 3, samples=[{"nu": 0.15}], weighting="values")
    ref = reduction.riccati_basis(family.at(nu=0.15), 3)
    np.testing.assert_allclose(b.values[:4], ref.values[:4], rtol=1e-10)
    np.testing.assert_allclose(b.V, ref.V, atol=1e-8)
    assert b.info["samples"] == ((0.15, 5.0),) and b.info["residuals"][0] < 1e-8


def test_parametric_pod_basis_is_the_pod_of_all_snapshots(family):
    opts = dict(T=1.0, dt=0.05, method="radau")
    samples = [{"nu": 0.1}, {"nu": 0.3, "coefficient": 4.0}]
    b = reduction.parametric_basis(family, 3, samples=samples, method="POD", weighting="values",
                                   options=opts)
    S = np.vstack([reduction.snapshot_trajectory(family.at(**s), **opts).y for s in samples])
    ref = reduction.pod_from_snapshots(S, 3)
    np.testing.assert_allclose(b.values[:3], ref.values[:3], rtol=1e-9)
    np.testing.assert_allclose(np.abs(b.V.T @ ref.V), np.eye(3), atol=1e-7)
    with pytest.raises(ValueError, match=r"samples must be a non-empty sequence of mappings"):
        reduction.parametric_basis(family, 3, samples={"nu": 0.1})
    with pytest.raises(ValueError, match=r"method must be one of \['Ricc', 'POD', 'PODadj'\]"):
        reduction.parametric_basis(family, 3, samples=samples, method="BT")
    with pytest.raises(ValueError, match=r"has no parameters"):
        reduction.parametric_basis(problems.burgers(n=11), 2, samples=samples)


def test_one_hjb_over_the_range_matches_the_hjb_at_each_node():
    # rank 2 + nu: at the nu nodes of the grid the feet stay on the node (nu' = 0), so with
    # the same dt the range solve equals the fixed-value solves there
    fam = problems.parametric_burgers(n=21, nu=(0.1, 0.3))
    basis = reduction.riccati_basis(fam, 2)
    model = reduction.project(fam, basis)
    U = hjb.control_grid((-5.0, 5.0, 11))
    lo, hi = np.array([-0.4, -0.1]), np.array([0.4, 0.1])
    grid = hjb.Grid.uniform(np.r_[lo, 0.1], np.r_[hi, 0.3], (11, 11, 5))
    dt = 0.02
    sol = hjb.solve(model.f, model.g, grid, U, discount=fam.discount,
                    settings=hjb.GridSettings(dt=dt, tol=1e-9, progress=False))
    Z = hjb.Grid.uniform(lo, hi, (11, 11)).nodes()
    for nu in (0.1, 0.2, 0.3):
        sl = reduction.FixedParameter.of(model, fam, nu=nu)
        ref = hjb.solve(sl.f, sl.g, hjb.Grid.uniform(lo, hi, (11, 11)), U, discount=fam.discount,
                        settings=hjb.GridSettings(dt=dt, tol=1e-9, progress=False))
        v = sol.value(np.hstack([Z, np.full((len(Z), 1), nu)]))
        np.testing.assert_allclose(v, ref.value(Z), rtol=1e-8, atol=1e-10 * np.abs(v).max())
