"""Saving and loading: round trips reproduce every number exactly; bad files are refused."""
import dataclasses
import json

import casadi as ca
import numpy as np
import pytest

import problems as pr


def _same_numbers(p, q, rng):
    Y = rng.standard_normal((5, p.n))
    U = rng.standard_normal((5, p.m))
    np.testing.assert_array_equal(q.f(Y, U), p.f(Y, U))
    np.testing.assert_array_equal(q.g(Y, U), p.g(Y, U))
    if p.p:
        np.testing.assert_array_equal(q.h(Y), p.h(Y))
    np.testing.assert_array_equal(q.f_y(Y[0], U[0]), p.f_y(Y[0], U[0]))


@pytest.mark.parametrize(
    "make",
    [
        lambda: pr.burgers(n=15),
        lambda: pr.advection_diffusion(n=9),
        lambda: pr.allen_cahn(n=7),
        lambda: pr.reaction_diffusion_2d(n=4, reaction="exp"),
    ],
)
def test_problem_round_trip_is_exact(make, tmp_path):
    p = make()
    q = pr.load(pr.save(p, tmp_path / "p.npz"))
    _same_numbers(p, q, np.random.default_rng(0))
    assert (q.name, q.discount, q.n, q.m, q.p) == (p.name, p.discount, p.n, p.m, p.p)
    assert q.mesh == p.mesh
    for a, b in zip(q.control_bounds + q.set_point, p.control_bounds + p.set_point):
        np.testing.assert_array_equal(a, b)
    assert list(q.initial_states) == list(p.initial_states)
    for k in p.initial_states:
        np.testing.assert_array_equal(q.initial_states[k], p.initial_states[k])


def test_mx_problem_without_output_and_a_robin_mesh(tmp_path):
    mesh = pr.Mesh1D.with_boundaries(0.0, 1.0, 6, left=pr.Boundary.robin(1.5), right="neumann")
    w, u = ca.MX.sym("w", mesh.n), ca.MX.sym("u", 2)
    p = pr.Problem(state=w, control=u, rhs=mesh.second_derivative() @ ca.sin(w) + u[0] - u[1],
                   cost=ca.sumsqr(w) + ca.sumsqr(u), discount=0.3, control_bounds=(-1.0, [2.0, 3.0]),
                   mesh=mesh, name="mx")
    q = pr.load(pr.save(p, tmp_path / "mx.npz"))
    assert isinstance(q.state, ca.MX) and q.output is None and q.mesh == mesh
    _same_numbers(p, q, np.random.default_rng(1))


def test_bad_files_are_refused(tmp_path):
    p = pr.burgers(n=5)
    path = pr.save(p, tmp_path / "p.npz")
    with pytest.raises(FileNotFoundError):
        pr.load(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="is not a saved Problem"):
        pr.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "plain.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="no hjbmor header"):
        pr.load(tmp_path / "plain.npz")
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    header = json.loads(str(arrays["__header__"]))
    header["version"] = 99
    arrays["__header__"] = np.array(json.dumps(header))
    np.savez(tmp_path / "future.npz", **arrays)
    with pytest.raises(ValueError, match="version 99"):
        pr.load(tmp_path / "future.npz")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        pr.save(p, tmp_path / "no" / "dir.npz")
    with pytest.raises(TypeError, match="problem must be a problems.Problem"):
        pr.save("burgers", tmp_path / "x.npz")

    @dataclasses.dataclass(frozen=True)
    class MyMesh:
        n: int

    with pytest.raises(TypeError, match="mesh=None"):
        pr.save(dataclasses.replace(p, mesh=MyMesh(5)), tmp_path / "m.npz")


def test_basis_round_trip_is_exact(tmp_path):
    import reduction

    p = pr.advection_diffusion(n=21)
    for basis in (reduction.riccati_basis(p, 3), reduction.balanced_truncation(p, 2)):
        b = reduction.load(reduction.save(basis, tmp_path / "b.npz"))
        np.testing.assert_array_equal(b.V, basis.V)
        np.testing.assert_array_equal(b.W, basis.W)
        np.testing.assert_array_equal(b.values, basis.values)
        assert (b.rank, b.method, b.galerkin, b.available) == (
            basis.rank, basis.method, basis.galerkin, basis.available)
        assert b.info["backend"] == basis.info["backend"]
    assert "lqr" in reduction.load(reduction.save(reduction.riccati_basis(p, 1), tmp_path / "r.npz")).info["not_saved"]
    with pytest.raises(ValueError, match="holds a Basis, not a Problem"):
        pr.load(tmp_path / "b.npz")
    with pytest.raises(TypeError, match="obj must be a reduction.Basis or a reduction.ReducedModel"):
        reduction.save(p, tmp_path / "x.npz")
