"""Finite elements (problems.fem): matrices, eigenvalue convergence, problems with a mass."""

import dataclasses
import pathlib

import numpy as np
import pytest
import scipy.sparse as sp

import problems
import reduction
from problems.fem import FESpace, fem_problem

EXAMPLE = pathlib.Path(__file__).resolve().parents[1] / "docs" / "examples" / "fem_allen_cahn.py"


def test_p1_laplacian_eigenvalues_converge_at_order_two():
    exact = np.pi**2 * np.array([2.0, 5.0, 5.0, 8.0])  # j^2 + k^2 = 2, 5, 5, 8
    h, err = [], []
    for refine in (2, 3, 4, 5):
        space = FESpace("square", refine)
        h.append(space.h)
        err.append(np.abs(space.dirichlet_eigenvalues(4) - exact) / exact)
    slopes = [np.polyfit(np.log(h), np.log(np.array(err)[:, j]), 1)[0] for j in range(4)]
    assert min(slopes) >= 1.9 and max(slopes) <= 2.2
    p2 = FESpace("square", 3, element="P2").dirichlet_eigenvalues(4)
    assert np.max(np.abs(p2 - exact) / exact) < np.min(np.array(err)[-1])  # P2 on h beats P1 on h/4


@pytest.mark.parametrize("domain, area", [("square", 1.0), ("lshape", 3.0), ("disc", None)])
def test_mass_and_regions_integrate_areas(domain, area):
    space = FESpace(domain, 3, boundary="neumann")
    M = space.mass()
    one = np.ones(space.n)
    total = one @ M @ one
    if area is not None:
        assert total == pytest.approx(area, rel=1e-12)
    else:
        assert total == pytest.approx(np.pi, rel=0.05)
    assert np.abs(space.stiffness() @ one).max() <= 1e-10  # constants in the Neumann kernel
    box = ((-0.5, 0.0), (-0.5, 0.0)) if domain != "square" else ((0.25, 0.5), (0.25, 0.5))
    assert space.mean(box) @ one == pytest.approx(1.0, rel=1e-12)
    lumped = space.mass(lumped=True)
    assert np.allclose(lumped.diagonal(), M @ one)


def test_group_nonlinearity_linearizes_by_ad():
    space = FESpace("square", 3)
    p = fem_problem(space, nu=0.1, reaction=lambda w: w - w**3, control_regions=(((0.2, 0.5), (0.2, 0.5)),),
                    output_region=((0.5, 0.8), (0.5, 0.8)))
    lin = p.linearize()
    K, M = space.stiffness().toarray(), space.mass().toarray()
    assert np.allclose(lin.A, -0.1 * K + M, atol=1e-14)
    assert np.array_equal(lin.E, M)
    y = np.random.default_rng(0).uniform(-1, 1, p.n)
    assert np.allclose(p.f(y, [0.0]), -0.1 * K @ y + M @ (y - y**3), atol=1e-13)
    assert np.allclose(p.f_y(y, [0.0]), -0.1 * K + M * (1 - 3 * y**2)[None, :], atol=1e-13)
    sx = fem_problem(space, nu=0.1, reaction=lambda w: w - w**3, symbols="SX",
                     control_regions=(((0.2, 0.5), (0.2, 0.5)),), output_region=((0.5, 0.8), (0.5, 0.8)))
    assert np.allclose(sx.f(y, [0.3]), p.f(y, [0.3]), atol=1e-13)


def test_lumped_mass_problem_runs_explicit_euler():
    space = FESpace("square", 3)
    p = fem_problem(space, nu=0.1, control_regions=(((0.2, 0.5), (0.2, 0.5)),),
                    output_region=((0.5, 0.8), (0.5, 0.8)),
                    initial_states={"bump": lambda x, y: np.sin(np.pi * x) * np.sin(np.pi * y)})
    lumped = dataclasses.replace(p, mass=space.mass(lumped=True))
    x0 = p.initial_states["bump"]
    e = problems.simulate(lumped, x0, 0.5, method="euler", dt=1e-3)
    r = problems.simulate(lumped, x0, 0.5, method="radau", dt=1e-3, hold=0.05)
    assert np.abs(e.y[-1] - r.y[-1]).max() < 1e-3 * np.abs(r.y[-1]).max() + 1e-4
    with pytest.raises(ValueError, match="explicit Euler refuses a non-diagonal mass"):
        problems.simulate(p, x0, 0.5, method="euler")


def test_fem_problem_round_trips_and_reduces(tmp_path):
    p = problems.allen_cahn_lshape(3)
    q = problems.load(problems.save(p, tmp_path / "ac.npz"))
    assert isinstance(q.mesh, FESpace) and q.mesh.n == p.n
    assert (q.mass != p.mass).nnz == 0
    x = p.initial_states["bump"]
    assert np.array_equal(q.f(x, [0.2]), p.f(x, [0.2]))
    basis = reduction.riccati_basis(p, 3)
    assert basis.biorthogonality_error() <= 1e-12
    red = reduction.project(p, basis)
    z = basis.reduce(x)
    assert np.allclose(red.problem.f(z, [0.1]), basis.W_rhs.T @ p.f(basis.lift(z), [0.1]), atol=1e-10)


@pytest.mark.parametrize("kwargs, match", [
    (dict(domain="cube"), "domain"),
    (dict(element="P3"), "element"),
    (dict(boundary="robin"), "boundary"),
    (dict(refine=-1), "refine"),
    (dict(refine=12), "refine"),
])
def test_bad_spaces_are_refused_by_name(kwargs, match):
    with pytest.raises(ValueError, match=match):
        FESpace(**kwargs)


def test_bad_regions_are_refused_by_name():
    space = FESpace("square", 2)
    with pytest.raises(ValueError, match="empty box"):
        space.indicator(((0.5, 0.2), (0.0, 1.0)))
    with pytest.raises(ValueError, match="no quadrature point"):
        space.indicator(((2.0, 3.0), (2.0, 3.0)))
    with pytest.raises(TypeError, match="region must be a box"):
        space.indicator("left")


def test_example_file_is_short():
    assert len(EXAMPLE.read_text().splitlines()) <= 30


@pytest.mark.slow
def test_example_study_runs_at_a_coarse_mesh(tmp_path, monkeypatch, capsys):
    from workbench.cli import main

    monkeypatch.chdir(tmp_path)
    code = main(["study", f"{EXAMPLE}:coarse", "--methods", "Ricc,PODadj", "--ranks", "2",
                 "--grid", "15", "--controls", "11", "--T", "1", "--hold", "0.1", "--dt", "0.05",
                 "--jobs", "1", "--no-progress", "--out", str(tmp_path / "out")])
    assert code == 0
    assert (tmp_path / "out" / "study.json").exists()
