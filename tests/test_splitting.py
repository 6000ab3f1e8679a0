"""The affine split of an SX right-hand side (problems.splitting)."""
import casadi as ca
import numpy as np
import pytest

import problems
from problems.integrators import FastCall, HeldRadau
from problems.splitting import SPLIT_MIN_N, AffineSplit


def _check_equal(p, split, *, points=3, tol=1e-14):
    rng = np.random.default_rng(0)
    f, g = FastCall(p.functions.f), FastCall(split.function)
    f3, g3 = FastCall(p.functions.f.map(3)), FastCall(split.function.map(3))
    for _ in range(points):
        y, u = 0.7 * rng.standard_normal(p.n), rng.standard_normal(p.m)
        ref = f(y, u).copy()
        np.testing.assert_allclose(g(y, u), ref, rtol=0, atol=tol * np.abs(ref).max())
        Y, U = rng.standard_normal((3, p.n)), rng.standard_normal((3, p.m))
        ref = f3(Y, U).copy()
        np.testing.assert_allclose(g3(Y, U), ref, rtol=0, atol=tol * np.abs(ref).max())


@pytest.mark.parametrize("reaction", problems.REACTIONS)
def test_reaction_terms_are_evaluated_elementwise(reaction):
    p = problems.reaction_diffusion_2d(n=12, reaction=reaction)
    split = AffineSplit.from_problem(p)
    assert split.elementwise and split.rows.size == p.n
    assert split.A.nnz == p.n * 5 - 4 * 12  # the 5-point Laplacian (the diagonal included)
    lin = p.linearize()
    np.testing.assert_allclose(split.B.toarray(), lin.B, atol=1e-15)
    _check_equal(p, split)


def test_neighbour_coupled_nonlinearity_and_parameters():
    # Burgers' (w_{i+1}^2 - w_{i-1}^2) / (4h) couples neighbours: N is called, not vectorized
    p = problems.parametric_burgers(n=40)
    split = AffineSplit.from_problem(p)
    assert not split.elementwise and split.nonlinear is not None
    _check_equal(p, split)


def test_affine_and_mx_problems():
    p = problems.heat_2d(n=8)
    split = AffineSplit.from_problem(p)
    assert split.nonlinear is None and split.rows.size == 0
    _check_equal(p, split)
    w, u = ca.MX.sym("w", 3), ca.MX.sym("u")
    q = problems.Problem(state=w, control=u, rhs=-w + u, cost=ca.sumsqr(w))
    assert AffineSplit.from_problem(q) is None


def test_spatially_varying_reaction_is_not_taken_for_one_template():
    mesh = problems.Mesh1D.dirichlet(0.0, 1.0, 30)
    w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    a = ca.DM(1.0 + mesh.x)
    rhs = 0.1 * (mesh.second_derivative() @ w) + 2.0 - a * w**3 + u * w
    p = problems.Problem(state=w, control=u, rhs=rhs, cost=ca.sumsqr(w))
    split = AffineSplit.from_problem(p)
    assert not split.elementwise
    np.testing.assert_allclose(split.c, 2.0)
    _check_equal(p, split)


def test_held_loop_with_the_split_matches_casadi_f():
    p = problems.reaction_diffusion_2d(n=45)  # 2025 states
    assert p.n >= SPLIT_MIN_N
    split = AffineSplit.from_problem(p)
    x0, u = p.initial_states["bump"], np.array([1.0])
    out = []
    for rhs in (None, split.function):
        R = HeldRadau(p.functions, p.n, p.m, rtol=1e-8, atol=1e-10, rhs=rhs)
        Y, status, _ = R.advance(x0, u, 0.05, np.array([0.025, 0.05]))
        assert status == 0
        out.append(Y)
    np.testing.assert_allclose(out[1], out[0], rtol=0, atol=1e-11)


def test_piecewise_constant_terms_are_not_taken_for_affine():
    # CasADi's dependency analysis counts floor, sign and comparisons as of order 1
    mesh = problems.Mesh1D.dirichlet(0.0, 1.0, 20)
    w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    lap = 0.1 * (mesh.second_derivative() @ w)
    for term in (ca.floor(w), ca.sign(w), ca.fmod(w, 1.0), w > 0.3):
        p = problems.Problem(state=w, control=u, rhs=lap + term + u, cost=ca.sumsqr(w))
        assert AffineSplit.from_problem(p) is None
    # inside a nonlinear summand they are fine
    p = problems.Problem(state=w, control=u, rhs=lap + ca.floor(w) * w**2 + u, cost=ca.sumsqr(w))
    split = AffineSplit.from_problem(p)
    assert split.elementwise
    _check_equal(p, split)


def test_split_of_builds_once_per_content_and_checks_a_hit():
    from problems import splitting

    p = problems.reaction_diffusion_2d(n=10)
    key = problems.problem_fingerprint(p)
    first = splitting.split_of(p, key)
    assert splitting.split_of(problems.reaction_diffusion_2d(n=10), key) is first  # rebuilt p
    # a key that collides with another problem's is not trusted: the split is rebuilt
    q = problems.reaction_diffusion_2d(n=10, reaction="exp")
    other = splitting.split_of(q, key)
    assert other is not first
    _check_equal(q, other)
    for i in range(splitting.SPLIT_MEMO_SIZE + 2):  # bounded
        splitting.split_of(p, f"key {i}")
    assert len(splitting._MEMO) <= splitting.SPLIT_MEMO_SIZE


def test_elementwise_fast_path_and_its_fallback():
    from problems.splitting import _elementwise_split

    p = problems.reaction_diffusion_2d(n=12)
    y, u = p.state, p.control
    rhs = ca.densify(p._expressions()[0])
    fast = _elementwise_split(AffineSplit, p, rhs, y, u, ca.vertcat(y, u))
    assert fast is not None and fast.elementwise and fast.rows.size == p.n
    _check_equal(p, fast)
    # a coefficient varying in space fails the check at the random points: the general path
    mesh = problems.Mesh1D.dirichlet(0.0, 1.0, 30)
    w, v = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    q = problems.Problem(state=w, control=v, rhs=0.1 * (mesh.second_derivative() @ w)
                         - ca.DM(1.0 + mesh.x) * w**3 + v, cost=ca.sumsqr(w))
    rhs = ca.densify(q._expressions()[0])
    assert _elementwise_split(AffineSplit, q, rhs, w, v, ca.vertcat(w, v)) is None


def test_split_of_without_the_general_walk():
    from problems import splitting

    p = problems.parametric_burgers(n=40)  # neighbour-coupled: no elementwise split
    key = "burgers, general=False"
    assert splitting.split_of(p, key, general=False) is None
    assert key not in splitting._MEMO  # nothing memoized: the general walk may still run
    assert splitting.split_of(p, key) is not None
