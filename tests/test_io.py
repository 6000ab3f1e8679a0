"""Saving, loading and pickling: round trips reproduce every number exactly; bad files are
refused with clear errors."""
import concurrent.futures
import dataclasses
import json
import multiprocessing
import pathlib
import pickle
import zipfile

import casadi as ca
import numpy as np
import pytest

import hjb
import problems as pr
import reduction


def _pickled(obj):
    return pickle.loads(pickle.dumps(obj))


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
    for q in (pr.load(pr.save(p, tmp_path / "p.npz")), _pickled(p)):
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
    for q in (pr.load(pr.save(p, tmp_path / "mx.npz")), _pickled(p)):
        assert isinstance(q.state, ca.MX) and q.output is None and q.mesh == mesh
        _same_numbers(p, q, np.random.default_rng(1))


def _arrays(path):
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    return json.loads(str(arrays.pop("__header__"))), arrays


def _write(path, header, arrays):
    np.savez(path, __header__=np.array(json.dumps(header)), **arrays)


def test_version_1_files_still_load(tmp_path):
    # version 1 stored the CasADi function as text; version 2 compresses it
    p = pr.burgers(n=9)
    header, arrays = _arrays(pr.save(p, tmp_path / "p.npz"))
    assert header["version"] == pr.container.FORMAT_VERSION == 3 and arrays["casadi"].dtype == np.uint8
    fn = ca.Function("problem", [p.state, p.control], [p.rhs, p.cost, p.output], ["y", "u"], ["f", "g", "h"])
    _write(tmp_path / "v1.npz", dict(header, version=1), dict(arrays, casadi=np.array(fn.serialize())))
    _same_numbers(p, pr.load(tmp_path / "v1.npz"), np.random.default_rng(2))


def test_bad_files_are_refused(tmp_path):
    p = pr.burgers(n=5)
    path = pr.save(p, tmp_path / "p.npz")
    with pytest.raises(FileNotFoundError, match="missing.npz.*no such file"):
        pr.load(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    with pytest.raises(ValueError, match="is not a saved Problem"):
        pr.load(tmp_path / "junk.npz")
    np.savez(tmp_path / "plain.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="no hjbmor header"):
        pr.load(tmp_path / "plain.npz")
    header, arrays = _arrays(path)
    _write(tmp_path / "future.npz", dict(header, version=99), arrays)
    with pytest.raises(ValueError, match=r"version 99; this code reads 'hjbmor' versions \[1, 2, 3\]"):
        pr.load(tmp_path / "future.npz")
    raw = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(ValueError, match="truncated or damaged.*BadZipFile"):
        pr.load(tmp_path / "cut.npz")
    flipped = bytearray(raw)
    flipped[len(raw) // 3] ^= 1  # inside the CasADi payload: the zip's CRC-32 catches it
    (tmp_path / "flip.npz").write_bytes(bytes(flipped))
    with pytest.raises(ValueError, match="truncated or damaged.*CRC"):
        pr.load(tmp_path / "flip.npz")
    _write(tmp_path / "payload.npz", header, dict(arrays, casadi=np.frombuffer(b"junk", np.uint8)))
    with pytest.raises(ValueError, match="stored CasADi expressions of the problem is damaged"):
        pr.load(tmp_path / "payload.npz")
    _write(tmp_path / "short.npz", header, {k: v for k, v in arrays.items() if k != "control_lo"})
    with pytest.raises(ValueError, match="lacks the entry 'control_lo'"):
        pr.load(tmp_path / "short.npz")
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
    p = pr.advection_diffusion(n=21)
    for basis in (reduction.riccati_basis(p, 3), reduction.balanced_truncation(p, 2)):
        for b in (reduction.load(reduction.save(basis, tmp_path / "b.npz")), _pickled(basis)):
            np.testing.assert_array_equal(b.V, basis.V)
            np.testing.assert_array_equal(b.W, basis.W)
            np.testing.assert_array_equal(b.values, basis.values)
            assert (b.rank, b.method, b.galerkin, b.available) == (
                basis.rank, basis.method, basis.galerkin, basis.available)
            assert b.info["backend"] == basis.info["backend"]
            assert not b.V.flags.writeable
    # a pickled basis keeps all of info (the file only its plain entries)
    ricc = _pickled(reduction.riccati_basis(p, 2))
    np.testing.assert_array_equal(ricc.info["lqr"].P, reduction.riccati_basis(p, 2).info["lqr"].P)
    assert "lqr" in reduction.load(reduction.save(reduction.riccati_basis(p, 1), tmp_path / "r.npz")).info["not_saved"]
    with pytest.raises(ValueError, match="holds a Basis, not a Problem"):
        pr.load(tmp_path / "b.npz")
    with pytest.raises(TypeError, match="obj must be a reduction.Basis or a reduction.ReducedModel"):
        reduction.save(p, tmp_path / "x.npz")


# -- reduced models ---------------------------------------------------------------------------
def _cosh_cost():
    # f polynomial, g not: f and h by polynomials, g by CasADi at the lifted state
    mesh = pr.Mesh1D.dirichlet(0.0, 1.0, 12)
    w, u = ca.SX.sym("w", mesh.n), ca.SX.sym("u")
    return pr.Problem(state=w, control=u, rhs=0.05 * (mesh.second_derivative() @ w) - w**2
                      + mesh.indicator(0.2, 0.5) * u, cost=ca.sum1(ca.cosh(w)) + u**2,
                      output=ca.sum1(w), name="cosh", mesh=mesh)


def _mx_problem():
    mesh = pr.Mesh1D.dirichlet(0.0, 1.0, 10)
    w, u = ca.MX.sym("w", mesh.n), ca.MX.sym("u")
    return pr.Problem(state=w, control=u, rhs=0.05 * (ca.MX(mesh.second_derivative()) @ w)
                      + ca.sin(w) + ca.MX(mesh.indicator(0.2, 0.5)) * u, cost=ca.sumsqr(w) + u**2,
                      output=ca.sum1(w), name="mx")


MODELS = {
    "polynomial": (lambda: pr.burgers(n=31), {}, ("polynomial",) * 3),
    "deim": (lambda: pr.reaction_diffusion_2d(n=6, reaction="exp"), {}, ("deim", "polynomial", "polynomial")),
    "deim-forced": (lambda: pr.allen_cahn(n=21), {"structure": "deim"}, ("deim", "polynomial", "polynomial")),
    "casadi": (lambda: pr.burgers(n=31), {"structure": "casadi"}, ("casadi",) * 3),
    "casadi-g": (_cosh_cost, {}, ("polynomial", "casadi", "polynomial")),
    "casadi-mx": (_mx_problem, {"structure": "casadi"}, ("casadi",) * 3),
}


def _same_model(m, q, rng):
    X = 0.3 * rng.standard_normal((40, m.rank))
    U = rng.uniform(-1, 1, (40, m.problem.m))
    for a, b in ((m.f(X, U), q.f(X, U)), (m.g(X, U), q.g(X, U)), (m.h(X), q.h(X)),
                 (m.f(X[0], U[0]), q.f(X[0], U[0])), (m.g(X[0], U[0]), q.g(X[0], U[0]))):
        np.testing.assert_array_equal(b, a)
    _same_numbers(m.problem, q.problem, rng)
    _same_numbers(m.full, q.full, rng)
    assert q.full.mesh == m.full.mesh and q.problem.name == m.problem.name
    np.testing.assert_array_equal(q.basis.V, m.basis.V)
    np.testing.assert_array_equal(q.basis.W, m.basis.W)
    assert (q.structure, q.evaluation, q.degrees) == (m.structure, m.evaluation, m.degrees)
    assert dict(q.timings) == dict(m.timings)
    for pa, pb in zip(m.polynomials, q.polynomials):
        assert (pa is None) == (pb is None)
        if pa is not None:
            assert (pb.degree, pb.n_in, pb.n_out, pb.terms) == (pa.degree, pa.n_in, pa.n_out, pa.terms)
    assert (m.deim is None) == (q.deim is None)
    if m.deim is not None:
        a, b = m.deim, q.deim
        assert repr(b) == repr(a) and b.box[0].tolist() == a.box[0].tolist()
        for key in ("rows", "indices", "inputs", "projector", "lift"):
            np.testing.assert_array_equal(getattr(b, key), getattr(a, key))
            assert not getattr(b, key).flags.writeable
        np.testing.assert_array_equal(b.deim.basis, a.deim.basis)
        assert (b.reduced_error, b.error_bound, b.deim.available) == (a.reduced_error, a.error_bound, a.deim.available)
        assert b.entries.function.is_a("SXFunction") and (b.entries.compiled is None) == (a.entries.compiled is None)


@pytest.mark.parametrize("kind", list(MODELS))
def test_reduced_model_round_trip_is_bitwise(kind, tmp_path):
    make, options, evaluation = MODELS[kind]
    p = make()
    model = reduction.project(p, reduction.riccati_basis(p, 3), **options)
    assert model.evaluation == evaluation
    loaded = reduction.load(reduction.save(model, tmp_path / "m.npz"))
    assert isinstance(loaded, reduction.ReducedModel)
    for q in (loaded, _pickled(model)):
        _same_model(model, q, np.random.default_rng(0))
    if kind == "casadi-mx":
        assert isinstance(loaded.problem.state, ca.MX) and isinstance(loaded.full.state, ca.MX)
    if kind == "deim":
        np.testing.assert_array_equal(loaded.control_cost, model.control_cost)


def test_deim_entries_evaluated_by_casadi_pickle():
    # the fallback of an f_P that does not compile to NumPy (here an MX function)
    y, u = ca.MX.sym("y", 2), ca.MX.sym("u")
    entries = reduction.projection.DEIMEntries(ca.Function("f_P", [y, u], [ca.exp(y) * u]))
    assert entries.compiled is None
    YS, UT = np.random.default_rng(0).standard_normal((2, 5)), np.ones((1, 5))
    np.testing.assert_array_equal(_pickled(entries)(YS, UT), entries(YS, UT))


def test_a_model_goes_to_a_worker_process_and_back():
    p = pr.burgers(n=21)
    model = reduction.project(p, reduction.riccati_basis(p, 2), structure="deim")
    X, U = 0.2 * np.ones((3, 2)), np.ones((3, 1))
    with concurrent.futures.ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        np.testing.assert_array_equal(pool.submit(model.f, X, U).result(), model.f(X, U))
        back = pool.submit(_pickled, model).result()  # pickled there and back
    _same_model(model, back, np.random.default_rng(1))


def test_reduced_model_bad_input(tmp_path):
    p = pr.burgers(n=11)
    model = reduction.project(p, reduction.riccati_basis(p, 2))
    path = reduction.save(model, tmp_path / "m.npz")
    with pytest.raises(TypeError, match="obj must be a reduction.Basis or a reduction.ReducedModel, got Problem"):
        reduction.save(p, tmp_path / "x.npz")
    with pytest.raises(ValueError, match="holds a ReducedModel, not a Problem"):
        pr.load(path)
    with pytest.raises(ValueError, match="holds a Problem, not a Basis or ReducedModel"):
        reduction.load(pr.save(p, tmp_path / "p.npz"))
    with pytest.raises(FileNotFoundError, match="no such file"):
        reduction.load(tmp_path / "nothing.npz")
    header, arrays = _arrays(path)
    _write(tmp_path / "short.npz", header, {k: v for k, v in arrays.items() if k != "basis.trial"})
    with pytest.raises(ValueError, match="the saved ReducedModel lacks the entry 'trial'"):
        reduction.load(tmp_path / "short.npz")
    raw = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[:-100])
    with pytest.raises(ValueError, match="is not a saved Basis or ReducedModel, or the file is truncated"):
        reduction.load(tmp_path / "cut.npz")


# -- HJB solutions ----------------------------------------------------------------------------
def _lq(X, U):
    return -X + U


def _cost(X, U):
    return X[:, 0] ** 2 + U[:, 0] ** 2


def _same_solution(a, b, *, dynamics=True):
    for field in dataclasses.fields(a):
        x, y = getattr(a, field.name), getattr(b, field.name)
        if field.name in ("f", "g"):
            assert (y is x) if dynamics else isinstance(y, hjb.io.MissingDynamics)
        elif isinstance(x, np.ndarray):
            assert y.dtype == x.dtype and y.flags.writeable == x.flags.writeable, field.name
            np.testing.assert_array_equal(y, x)
        elif field.name == "space":
            for key in ("lo", "hi", "indices", "offsets", "anchor"):
                np.testing.assert_array_equal(getattr(y, key), getattr(x, key))
            assert (y.family, y.index_set, y.degree) == (x.family, x.index_set, x.degree)
        else:
            assert type(y) is type(x) and (y == x or (x != x and y != y)), field.name


@pytest.fixture(scope="module")
def solutions():
    grid = hjb.solve(_lq, _cost, hjb.Grid.uniform([-1], [1], [21]), np.linspace(-1, 1, 21),
                     discount=1.0, settings=hjb.GridSettings(progress=False))
    poly = hjb.solve_polynomial(_lq, _cost, ([-1], [1]), np.linspace(-1, 1, 21)[:, None],
                                discount=1.0,
                                settings=hjb.PolynomialSettings(degree=4, minimizer="exact", progress=False))
    rollout = hjb.solve_polynomial(
        _lq, _cost, ([-1], [1]), np.linspace(-1, 1, 21)[:, None], discount=1.0,
        settings=hjb.PolynomialSettings(degree=4, refine="rollout", rollout_controls="box",
                                        progress=False))
    return {"grid": grid, "polynomial": poly, "rollout": rollout}


@pytest.mark.parametrize("kind", ["grid", "polynomial", "rollout"])
def test_solution_round_trip_is_exact(kind, solutions, tmp_path):
    sol = solutions[kind]
    X = np.linspace(-1.2, 1.2, 25)[:, None]
    path = hjb.save(sol, tmp_path / "s.npz")
    bare = hjb.load(path)
    _same_solution(sol, bare, dynamics=False)
    np.testing.assert_array_equal(bare.value(X), sol.value(X))
    np.testing.assert_array_equal(bare.gradient(X), sol.gradient(X))
    with pytest.raises(ValueError, match=r"without f and g.*hjb.load\(path, f=model.f, g=model.g\)"):
        bare.feedback(X)
    for again in (hjb.load(path, f=_lq, g=_cost), _pickled(sol)):
        _same_solution(sol, dataclasses.replace(again, f=_lq, g=_cost))
        assert again.f is _lq and again.g is _cost  # module functions pickle by name
        np.testing.assert_array_equal(again.feedback(X), sol.feedback(X))
    # a bare solution pickles too (and still says what to pass)
    with pytest.raises(ValueError, match="without f and g"):
        _pickled(bare).feedback(X)


def test_non_finite_fields_round_trip(solutions, tmp_path):
    grid = solutions["grid"]
    sol = dataclasses.replace(grid, residual=np.inf, details=dataclasses.replace(grid.details, dt=float("nan")),
                              converged=False, status="time_limit", message="not converged: stopped")
    for q in (hjb.load(hjb.save(sol, tmp_path / "s.npz")), _pickled(sol)):
        assert q.residual == np.inf and np.isnan(q.dt) and q.status == "time_limit" and not q.converged


def test_solution_of_a_reduced_model_pickles_with_its_dynamics(tmp_path):
    p = pr.advection_diffusion(n=21)
    model = reduction.project(p, reduction.riccati_basis(p, 2))
    lo, hi = reduction.reduced_box(model.basis, 0.3)
    sol = hjb.solve(model.f, model.g, hjb.Grid.uniform(lo, hi, (9, 9)),
                    np.linspace(-2, 2, 9)[:, None], discount=p.discount,
                    settings=hjb.GridSettings(progress=False))
    X = np.random.default_rng(0).uniform(lo, hi, (20, 2))
    again = _pickled(sol)  # f and g are the model's bound methods: the model pickles
    assert isinstance(again.f.__self__, reduction.ReducedModel) and again.f.__self__ is again.g.__self__
    np.testing.assert_array_equal(again.value(X), sol.value(X))
    np.testing.assert_array_equal(again.feedback(X), sol.feedback(X))
    loaded = hjb.load(hjb.save(sol, tmp_path / "s.npz"), f=model.f, g=model.g)
    np.testing.assert_array_equal(loaded.feedback(X), sol.feedback(X))


def test_solution_bad_files_and_arguments(solutions, tmp_path):
    sol = solutions["grid"]
    path = hjb.save(sol, tmp_path / "s.npz")
    with pytest.raises(TypeError, match="pass both f and g"):
        hjb.load(path, f=_lq)
    with pytest.raises(TypeError, match="g must be callable, got int"):
        hjb.load(path, f=_lq, g=3)
    with pytest.raises(TypeError, match="solution must be an hjb.HJBSolution or hjb.PolynomialSolution, got Grid"):
        hjb.save(sol.grid, tmp_path / "x.npz")
    with pytest.raises(FileNotFoundError, match="no such file"):
        hjb.load(tmp_path / "missing.npz")
    with pytest.raises(FileNotFoundError, match="does not exist"):
        hjb.save(sol, tmp_path / "no" / "s.npz")
    with pytest.raises(ValueError, match="holds a Problem, not a HJBSolution or PolynomialSolution"):
        hjb.load(pr.save(pr.burgers(n=5), tmp_path / "p.npz"))
    with pytest.raises(ValueError, match="holds a HJBSolution, not a Basis or ReducedModel"):
        reduction.load(path)
    header, arrays = _arrays(path)
    _write(tmp_path / "future.npz", dict(header, version=4), arrays)
    with pytest.raises(ValueError, match=r"version 4; this code reads 'hjbmor' versions \[1, 2, 3\]"):
        hjb.load(tmp_path / "future.npz")
    raw = path.read_bytes()
    (tmp_path / "cut.npz").write_bytes(raw[: len(raw) - 10])
    with pytest.raises(ValueError, match="truncated or damaged"):
        hjb.load(tmp_path / "cut.npz")
    _write(tmp_path / "short.npz", header, {k: v for k, v in arrays.items() if k != "values"})
    with pytest.raises(ValueError, match="the saved HJBSolution does not match this code"):
        hjb.load(tmp_path / "short.npz")


def test_readme_saving_and_loading_block_runs(tmp_path, monkeypatch):
    import pathlib
    import re

    readme = (pathlib.Path(__file__).resolve().parents[1] / "README.md").read_text()
    code = re.search(r"## Saving and loading.*?```python\n(.*?)```", readme, re.S).group(1)
    assert len(code.strip().splitlines()) == 3
    p = pr.advection_diffusion(n=11)
    model = reduction.project(p, reduction.riccati_basis(p, 1))
    sol = hjb.solve(model.f, model.g, hjb.Grid.uniform([-1], [1], [9]),
                    np.linspace(-1, 1, 5)[:, None], discount=0.1,
                    settings=hjb.GridSettings(progress=False))
    namespace = {"problems": pr, "reduction": reduction, "hjb": hjb, "p": p, "model": model, "sol": sol}
    monkeypatch.chdir(tmp_path)
    exec(compile(code, "README saving and loading", "exec"), namespace)
    X = np.linspace(-1, 1, 7)[:, None]
    np.testing.assert_array_equal(namespace["sol"].feedback(X), sol.feedback(X))
    np.testing.assert_array_equal(namespace["model"].f(X, X), model.f(X, X))
    assert namespace["p"] is not p and namespace["sol"] is not sol


# -- format 2 (before the settings objects): files saved by version 0.1 still load -----------
DATA = pathlib.Path(__file__).parent / "data"


def _v2_dynamics():
    return (lambda X, U: -X + U), (lambda X, U: X[:, 0] ** 2 + 0.5 * U[:, 0] ** 2)


def test_format_2_solutions_load_with_their_settings_rebuilt():
    # saved by version 0.1: hjb.solve(f, g, Grid.uniform([-1], [1], [21]), linspace(-1, 1, 21),
    # discount=1) and solve_polynomial(..., degree=6, minimizer="exact", control_cost=[[0.5]])
    f, g = _v2_dynamics()
    grid = hjb.load(DATA / "format2_grid_solution.npz", f=f, g=g)
    assert grid.settings == hjb.GridSettings(dt=grid.dt) and grid.details.evaluation == "direct"
    again = hjb.solve(f, g, grid.grid, grid.controls, discount=grid.discount,
                      equilibrium=grid.equilibrium, settings=grid.settings.replace(progress=False))
    np.testing.assert_allclose(again.values, grid.values, rtol=0, atol=1e-12)
    poly = hjb.load(DATA / "format2_polynomial_solution.npz", f=f, g=g)
    s = poly.settings
    assert (s.degree, s.minimizer, s.points, poly.sampling) == (6, "exact", 18, "halton")
    again = hjb.solve_polynomial(f, g, (poly.lo, poly.hi), poly.controls, discount=poly.discount,
                                 settings=s.replace(progress=False))
    np.testing.assert_allclose(again.coefficients, poly.coefficients, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(again.control_cost, [[0.5]])  # R read off g: exact here
    p = pr.load(DATA / "format2_burgers.npz")
    _same_numbers(pr.burgers(n=11), p, np.random.default_rng(3))


def test_a_solve_is_reproducible_from_its_result():
    f, g = _v2_dynamics()
    settings = hjb.GridSettings(interpolation="linear", scheme="euler", tol=1e-9, progress=False)
    sol = hjb.solve(f, g, hjb.Grid.uniform([-1], [1], [31]), np.linspace(-1, 1, 11), discount=0.5,
                    settings=settings)
    again = hjb.solve(sol.f, sol.g, sol.grid, sol.controls, discount=sol.discount,
                      equilibrium=sol.equilibrium, settings=sol.settings)
    assert sol.settings is settings
    np.testing.assert_array_equal(again.values, sol.values)
    assert hjb.GridSettings.from_dict(settings.to_dict()) == settings
    with pytest.raises(ValueError, match=r"\['tolerance'\] are not GridSettings fields; valid: \['method'"):
        hjb.GridSettings.from_dict({"tolerance": 1e-3})
