"""Finite elements (problems.fem): matrices, eigenvalue convergence, problems with a mass."""

import dataclasses
import pathlib

import numpy as np
import pytest
import scipy.sparse as sp

import problems
import reduction
from problems.fem import BoundaryPart, FESpace, fem_problem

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
    (dict(domain="sphere"), "domain"),
    (dict(element="P3"), "element"),
    (dict(boundary="periodic"), "boundary"),
    (dict(boundary="robin"), "boundary='robin' needs the Robin coefficient alpha"),
    (dict(boundary="robin", alpha=0.0), r"alpha=0.0 must be a positive finite number"),
    (dict(boundary="dirichlet", alpha=1.0), r"alpha=1.0 is the Robin coefficient but boundary='dirichlet'"),
    (dict(refine=-1), "refine"),
    (dict(domain="square", refine=0, cells=4), r"cells=4 makes a tensor mesh of the 'cube'"),
    (dict(domain="cube", refine=1, cells=4), r"got domain='cube', refine=1"),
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


def _robin_roots(alpha, count):
    """The first ``count`` roots k of (k^2 - alpha^2) sin k = 2 alpha k cos k: -u'' = k^2 u on
    (0, 1) with -u'(0) + alpha u(0) = u'(1) + alpha u(1) = 0 (one in each (j pi, (j + 1) pi))."""
    from scipy.optimize import brentq

    f = lambda k: (k * k - alpha * alpha) * np.sin(k) - 2 * alpha * k * np.cos(k)  # noqa: E731
    return np.array([brentq(f, j * np.pi + 1e-9, (j + 1) * np.pi - 1e-9) for j in range(count)])


def test_p1_robin_eigenvalues_converge_at_order_two():
    alpha = 1.0
    k = _robin_roots(alpha, 2)
    exact = np.array([2 * k[0] ** 2, k[0] ** 2 + k[1] ** 2, k[0] ** 2 + k[1] ** 2])  # separable
    h, err = [], []
    for refine in (2, 3, 4, 5):
        space = FESpace("square", refine, boundary="robin", alpha=alpha)
        h.append(space.h)
        err.append(np.abs(space.eigenvalues(3) - exact) / exact)
    slopes = [np.polyfit(np.log(h), np.log(np.array(err)[:, j]), 1)[0] for j in range(3)]
    assert min(slopes) >= 1.9 and max(slopes) <= 2.2
    assert np.array(err)[-1].max() < 2e-3
    # Robin on the side x = 0 only, Dirichlet elsewhere: k_x from tan k = -k / alpha, k_y = pi
    from scipy.optimize import brentq

    kx = brentq(lambda s: np.sin(s) * alpha + s * np.cos(s), np.pi / 2 + 1e-9, np.pi - 1e-9)
    mixed = FESpace("square", 5, parts=(BoundaryPart("left", ((0, 0), (0, 1)), "robin", alpha=alpha),))
    assert mixed.eigenvalues(1)[0] == pytest.approx(kx**2 + np.pi**2, rel=2e-3)


@pytest.mark.parametrize("element", ["P1", "P2"])
def test_boundary_control_integrates_the_part(element):
    left = BoundaryPart("left", ((0, 0), (0, 1)))
    bottom = BoundaryPart("bottom", lambda x, y: np.isclose(y, 0.0), condition="robin", alpha=2.0)
    space = FESpace("square", 3, element=element, boundary="neumann", parts=(left, bottom))
    for name, length in (("left", 1.0), ("bottom", 1.0)):
        b = space.boundary_control(name)
        assert b.shape == (space.n,) and b.min() >= 0
        assert b.sum() == pytest.approx(length, rel=1e-13)
        assert space.boundary_measure(name) == pytest.approx(length, rel=1e-13)
    x, y = space.nodes.T
    assert np.all(np.isclose(x[space.boundary_control("left") > 0], 0.0))
    # exact on P2: int_left y^2 dy = 1/3, the Robin term alpha int_bottom x^2 dx = 2/3
    q = y**2 if element == "P2" else None
    if q is not None:
        assert space.boundary_control("left") @ q == pytest.approx(1 / 3, rel=1e-12)
        K = space.stiffness()
        g = x**2
        assert g @ K @ g == pytest.approx(4 / 3 + 2 / 5, rel=1e-12)  # int |2x|^2 + alpha int_0^1 x^4
    # a Dirichlet rest removes the side's end nodes, whose integrals are e/2 (P1), e/6 (P2)
    e = 2.0 ** -(3 + 1)  # the side's edge length at refine 3
    d = FESpace("square", 3, element=element, parts=(left,))
    assert d.boundary_control("left").sum() == pytest.approx(1.0 - (e if element == "P1" else e / 3),
                                                             rel=1e-13)


def test_boundary_controlled_heat_problem_solves_the_generalized_are(tmp_path):
    space = FESpace("square", 3, boundary="robin", alpha=1.0,
                    parts=(BoundaryPart("left", ((0, 0), (0, 1))),
                           BoundaryPart("right", ((1, 1), (0, 1)), condition="dirichlet")))
    p = fem_problem(space, nu=0.1, reaction=lambda w: 0.5 * w, control_regions=("left",),
                    output_region=((0.6, 0.9), (0.2, 0.8)),
                    initial_states={"bump": lambda x, y: np.sin(np.pi * y) * (1 - x)})
    lin = p.linearize()
    K, M = space.stiffness(), space.mass()
    A = lin.A.toarray() if sp.issparse(lin.A) else lin.A
    assert np.allclose(A, (-0.1 * K + 0.5 * M).toarray(), atol=1e-14)
    assert np.allclose(np.asarray(lin.B).ravel(), space.boundary_control("left"), atol=1e-15)
    basis = reduction.riccati_basis(p, 3)
    sol = basis.info["lqr"]
    assert sol.residual <= 1e-8
    assert basis.biorthogonality_error() <= 1e-12
    q = problems.load(problems.save(p, tmp_path / "robin.npz"))
    assert q.mesh.parts == space.parts and q.mesh.alpha == 1.0 and q.mesh.n == p.n
    assert (q.mesh.stiffness() != K).nnz == 0


def test_p1_cube_eigenvalues_converge_at_order_two():
    exact = np.pi**2 * np.array([3.0, 6.0, 6.0, 6.0])  # i^2 + j^2 + k^2 = 3, 6, 6, 6
    err = np.array([np.abs(FESpace("cube", r).eigenvalues(4) - exact) / exact for r in (2, 3, 4)])
    h = 2.0 ** -np.arange(2, 5)  # nominal: the largest edge of red-refined tetrahedra alternates
    slopes = [np.polyfit(np.log(h), np.log(err[:, j]), 1)[0] for j in range(4)]
    assert min(slopes) >= 1.9 and max(slopes) <= 2.2
    tensor = FESpace("cube", 0, cells=8)  # 6 tetrahedra per cube: a finer first eigenvalue
    assert tensor.n == 7**3 and abs(tensor.eigenvalues(1)[0] - exact[0]) / exact[0] < err[1, 0]
    p2 = FESpace("cube", 3, element="P2")  # the same nodes as P1 at refine 4
    assert p2.dim == 3 and np.max(np.abs(p2.eigenvalues(4) - exact) / exact) < np.min(err[-1])


def test_cube_robin_boundary_and_subdomain_controls():
    from scipy.optimize import brentq

    k = _robin_roots(1.0, 1)[0]
    kx = brentq(lambda s: s * np.tan(s) - 1.0, 1e-9, np.pi / 2 - 1e-9)  # u'(0) = 0, u'(1) + u(1) = 0
    face = BoundaryPart("x0", ((0, 0), (0, 1), (0, 1)))  # Neumann at x = 0, Robin elsewhere
    space = FESpace("cube", 3, boundary="robin", alpha=1.0, parts=(face,))
    assert space.eigenvalues(1)[0] == pytest.approx(kx**2 + 2 * k**2, rel=0.02)  # P1 at h = 1/8
    one = np.ones(space.n)
    assert one @ space.mass() @ one == pytest.approx(1.0, rel=1e-12)
    assert space.boundary_control("x0").sum() == pytest.approx(1.0, rel=1e-12)
    box = ((0.5, 0.75), (0.25, 0.75), (0.25, 0.75))
    assert space.mean(box) @ one == pytest.approx(1.0, rel=1e-12)
    p = fem_problem(space, nu=0.1, reaction=lambda w: 0.5 * w, velocity=(0.1, 0.0, 0.0),
                    control_regions=("x0", ((0.1, 0.4), (0.2, 0.8), (0.2, 0.8))), output_region=box,
                    initial_states={"bump": lambda x, y, z: np.sin(np.pi * x) * y * z})
    basis = reduction.riccati_basis(p, 2)
    assert basis.info["lqr"].residual <= 1e-8
    assert basis.biorthogonality_error() <= 1e-12


def test_mesh_from_a_file_matches_the_generator(tmp_path):
    meshio = pytest.importorskip("meshio")
    import skfem

    tri = skfem.MeshTri.init_lshaped().refined(2)
    points = np.column_stack([tri.p.T, np.zeros(tri.p.shape[1])])  # gmsh stores 3-D points
    meshio.write_points_cells(tmp_path / "l.msh", points, [("triangle", tri.t.T)], file_format="gmsh22")
    tet = skfem.MeshTet().refined(1)
    meshio.write_points_cells(tmp_path / "c.msh", tet.p.T, [("tetra", tet.t.T)], file_format="gmsh22")
    robin = dict(boundary="robin", alpha=2.0)
    for path, generated in ((tmp_path / "l.msh", FESpace("lshape", 3, **robin)),
                            (tmp_path / "c.msh", FESpace("cube", 2, **robin))):
        space = FESpace.from_file(path, refine=1, **robin)
        assert space.dim == generated.dim and space.n == generated.n
        assert np.allclose(space.eigenvalues(3), generated.eigenvalues(3), rtol=1e-12)
    space = FESpace.from_file(tmp_path / "l.msh", parts=(BoundaryPart("bottom", ((-1, 1), (-1, -1))),))
    p = fem_problem(space, nu=0.1, control_regions=("bottom",), output_region=((-0.8, -0.4), (0.4, 0.8)))
    q = problems.load(problems.save(p, tmp_path / "file.npz"))
    assert q.mesh.file == str(tmp_path / "l.msh") and q.mesh.n == p.n
    assert np.array_equal(q.f(np.ones(p.n), [0.5]), p.f(np.ones(p.n), [0.5]))
    meshio.write_points_cells(tmp_path / "q.vtk", np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]]),
                              [("quad", np.array([[0, 1, 2, 3]]))])
    with pytest.raises(ValueError, match=r"mesh file '.*q.vtk' holds a MeshQuad1; only linear triangle"):
        FESpace.from_file(tmp_path / "q.vtk")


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


@pytest.mark.slow
def test_cube_heat_problem_on_the_amg_lowrank_path():
    pytest.importorskip("pyamg")
    from reduction.solvers import LowRankOptions

    box = lambda lo, hi: ((lo, hi),) * 3  # noqa: E731
    p = fem_problem(FESpace("cube", 0, cells=20), nu=0.05, reaction=lambda w: 0.2 * w,
                    control_regions=(box(0.2, 0.5),), output_region=box(0.5, 0.8))
    assert p.n == 19**3
    basis = reduction.riccati_basis(p, 4, solver="lowrank", lowrank=LowRankOptions(shifted="amg"))
    assert basis.info["lqr"].residual <= 1e-8
    assert basis.biorthogonality_error() <= 1e-12


# -- the mass check without a factorization (problems.problem.check_mass) -------------------
@pytest.mark.parametrize("kwargs", [dict(domain="square", refine=3), dict(domain="square", refine=2, element="P2"),
                                    dict(domain="lshape", refine=3, boundary="neumann"),
                                    dict(domain="cube", refine=1, element="P2", boundary="neumann"),
                                    dict(domain="cube", refine=0, cells=5)])
def test_element_certificate_proves_the_fem_mass(kwargs):
    from problems.problem import check_mass

    space = FESpace(**kwargs)
    M = space.mass()
    em = space.mass_elements()
    assert abs(M - em.assemble()).max() <= 1e-14 * abs(M).max()  # M is the element sum
    checked = check_mass(M, space.n, mesh=space, method="elements")
    assert (checked != M).nnz == 0 and not checked.data.flags.writeable


def test_element_certificate_refuses_an_indefinite_mass_with_a_clear_error():
    from problems.problem import check_mass

    space = FESpace("square", 3)
    M = space.mass()
    lam = sp.linalg.eigsh(M, k=1, sigma=0.0, return_eigenvectors=False)[0]
    bad = sp.csc_array(M - 1.5 * lam * sp.identity(space.n))  # symmetric, diagonal > 0, indefinite
    assert bad.diagonal().min() > 0
    for method in ("elements", "gershgorin"):
        with pytest.raises(ValueError, match=f"method='{method}' does not apply"):
            check_mass(bad, space.n, mesh=space, method=method)
    with pytest.raises(ValueError, match="not positive definite"):  # 'auto' falls back to the factorization
        check_mass(bad, space.n, mesh=space)
    near = sp.csc_array(M + 1e-3 * lam * sp.identity(space.n))  # within the bound: still proved
    assert check_mass(near, space.n, mesh=space, method="elements") is not None
    far = sp.csc_array(M + 10 * lam * sp.identity(space.n))  # positive definite, far from the element sum
    with pytest.raises(ValueError, match="differs from the element sum"):
        check_mass(far, space.n, mesh=space, method="elements")
    assert check_mass(far, space.n, mesh=space) is not None


def test_gershgorin_proves_the_lumped_mass_but_not_the_consistent_one():
    from problems.problem import check_mass

    space = FESpace("cube", 2)
    assert check_mass(space.mass(lumped=True), space.n, method="gershgorin") is not None
    with pytest.raises(ValueError, match="not strictly diagonally dominant"):
        check_mass(space.mass(), space.n, method="gershgorin")


def test_large_fem_problem_never_factors_its_mass(monkeypatch):
    import scipy.sparse.linalg as spla

    import problems.problem as pp

    monkeypatch.setattr(pp, "MASS_FACTOR_MAX_N", 0)  # as if this n were large
    space = FESpace("cube", 0, cells=8)
    calls = []
    real_splu = spla.splu

    def spy(A, *args, **kw):
        calls.append(A.shape)
        return real_splu(A, *args, **kw)

    def refuse(M):
        raise AssertionError("the mass matrix was factorized")

    monkeypatch.setattr(pp, "_spd_factor", refuse)
    p = fem_problem(space, nu=0.1, reaction=lambda w: 0.2 * w,
                    control_regions=(((0.2, 0.5),) * 3,), output_region=((0.5, 0.8),) * 3)
    M = p.mass
    monkeypatch.setattr(spla, "splu", lambda A, *a, **k: spy(A, *a, **k) if abs(sp.csc_array(A) - M).max() > 0
                        else refuse(A))
    dataclasses.replace(p, name="again")  # the check runs again, still without a factorization
    basis = reduction.riccati_basis(p, 4, solver="lowrank")
    assert basis.biorthogonality_error() <= 1e-12
    assert calls  # the spy was in place: shifted matrices were factorized, M itself never


@pytest.mark.parametrize("domain, q, mass_exact, stiff_exact", [
    ("square", lambda x, y: x * (1 - x) + x * y, 1 / 30 + 1 / 12 + 1 / 9, 1.0),
    ("cube", lambda x, y, z: x * (1 - x) + y * z, 1 / 30 + 1 / 12 + 1 / 9, 1.0),
])
def test_p2_matrices_integrate_quadratics_exactly(domain, q, mass_exact, stiff_exact):
    # P2 reproduces a quadratic q, so y'My = int q^2 and y'Ky = int |grad q|^2 (degree 4 and 2)
    # exactly: the quadrature is not what keeps the P2 eigenvalue slopes below 4 on coarse meshes
    space = FESpace(domain, 2, element="P2", boundary="neumann")
    y = space.interpolate(q)
    assert abs(y @ space.mass() @ y - mass_exact) <= 1e-14
    assert abs(y @ space.stiffness() @ y - stiff_exact) <= 1e-13


def test_p2_eigenvalue_slopes_approach_four_from_below():
    exact = np.pi**2 * np.array([2.0, 5.0, 5.0, 8.0])
    spaces = [FESpace("square", r, element="P2") for r in (2, 3, 4, 5)]
    err = np.array([np.abs(s.dirichlet_eigenvalues(4) - exact) / exact for s in spaces])
    slopes = np.diff(np.log(err), axis=0) / np.diff(np.log([s.h for s in spaces]))[:, None]
    assert np.all(np.diff(slopes, axis=0) > 0)  # pre-asymptotic: rising with every refinement
    assert np.all((slopes[-1] >= 3.95) & (slopes[-1] <= 4.05))
