"""Bad inputs across the packages: every one gets a clear error (or a warning), none a number.

One table, :data:`CASES`, of ``(id, build the bad input, expected exception or warning type,
fragment of the message[, fragment the message must not contain])``, over ``hjb``,
``problems``, ``reduction`` and ``workbench``; then the property that no public evaluation
returns a finite number for a NaN input (NaN out, or a clear error), empty batches, and the
command line's usage errors (exit status 2, one line, before computing anything).

Covered elsewhere because they need their own machinery: the interpolation kernels under
numba's bounds checking (``test_hjb_guards.py``) and a sweep worker killed by the system
(``test_workbench_cache.py``, a Dask cluster).
"""
from __future__ import annotations

import re
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp
import pytest

import hjb
import problems
import reduction
from hjb.testing import linear_quadratic
import workbench
from workbench import sweep
from workbench.cache import Cache
from workbench.feedback import HJBFeedback
from workbench.openloop import OpenLoopSettings, open_loop_optimum
from workbench.validation import validate_feedbacks

ROOT = Path(__file__).resolve().parents[1]


# ----- the shared small objects (built once) -------------------------------------------------
@pytest.fixture(scope="module")
def o(tmp_path_factory) -> SimpleNamespace:
    lq = linear_quadratic([[0, 1], [-0.5, -0.2]], [[0], [1]], np.eye(2), [[1.0]], discount=0.5)
    grid = hjb.Grid.uniform([-1, -1], [1, 1], [21, 21])
    controls = np.linspace(-3, 3, 31)
    solutions = {
        kind: hjb.solve(lq.f, lq.g, grid, controls, discount=0.5,
                        settings=hjb.GridSettings(interpolation=kind, progress=False))
        for kind in ("cubic", "linear")
    }
    poly = hjb.solve_polynomial(lq.f, lq.g, ([-1, -1], [1, 1]), controls[:, None], discount=0.5,
                                settings=hjb.PolynomialSettings(degree=4, progress=False))
    ad = problems.advection_diffusion(n=20)
    basis = reduction.compute_basis(ad, "BT", 2)
    model = reduction.project(ad, basis)
    lo, hi = reduction.reduced_box(basis, 0.6)
    reduced = hjb.solve(model.f, model.g, hjb.Grid.uniform(lo, hi, [11, 11]),
                        np.linspace(-2, 2, 11), discount=0.0,
                        settings=hjb.GridSettings(progress=False))
    feedback = HJBFeedback.from_solution(ad, basis, reduced)
    burgers = problems.burgers(n=20)
    y, u = ca.SX.sym("y", 2), ca.SX.sym("u")
    ym, um = ca.MX.sym("y", 2), ca.MX.sym("u")
    return SimpleNamespace(
        lq=lq, grid=grid, controls=controls, solutions=solutions, poly=poly, ad=ad,
        basis=basis, model=model, reduced=reduced, feedback=feedback, burgers=burgers,
        y=y, u=u, ym=ym, um=um, cache=Cache(tmp_path_factory.mktemp("cache"), version="test"),
        tmp=tmp_path_factory.mktemp("edited"),
    )


def _solve(o, **kw):
    kw = {"discount": 0.5, "progress": False, **kw}
    return hjb.solve(o.lq.f, o.lq.g, kw.pop("grid", o.grid), kw.pop("controls", o.controls),
                     discount=kw.pop("discount"), equilibrium=kw.pop("equilibrium", None),
                     settings=hjb.GridSettings(**kw))


def _polynomial(o, **kw):
    kw = {"discount": 0.5, "degree": 4, "progress": False, **kw}
    return hjb.solve_polynomial(o.lq.f, o.lq.g, ([-1, -1], [1, 1]), o.controls[:, None],
                                discount=kw.pop("discount"), equilibrium=kw.pop("equilibrium", None),
                                settings=hjb.PolynomialSettings(**kw))


def _problem(o, **kw):
    """A 2-state SX problem with the given fields replaced."""
    kw = {"state": o.y, "control": o.u, "rhs": -o.y + o.u, "cost": ca.sumsqr(o.y) + o.u**2, **kw}
    return problems.Problem(**kw)


def _feet_leave_the_box():
    # x' = 1 + x/4 + u/4 > 0 everywhere; Courant number 8 (within MAX_COURANT) on 9 nodes
    f = lambda X, U: 1.0 + 0.25 * X + 0.25 * U  # noqa: E731
    g = lambda X, U: X[:, 0] ** 2 + U[:, 0] ** 2  # noqa: E731
    grid, controls = hjb.Grid.uniform([-1], [1], [9]), np.linspace(-1, 1, 5)
    ref = hjb.solve(f, g, grid, controls, discount=1.0, settings=hjb.GridSettings(progress=False))
    hjb.solve(f, g, grid, controls, discount=1.0,
              settings=hjb.GridSettings(dt=8 * ref.dt / ref.courant, progress=False))


def _blowup():
    w, u = ca.SX.sym("w"), ca.SX.sym("u")
    return problems.Problem(state=w, control=u, rhs=w**2 + u, cost=w**2 + u**2, name="blowup")


def _with_nan(x, i=3):
    x = np.array(x, dtype=float)
    x[i] = np.nan
    return x


def _W_with_nan(o):
    W = np.array(o.basis.W)
    W[0, 0] = np.nan
    return W


def _other_trajectory(o):
    other = problems.burgers(n=20, nu=0.3)  # same name and size, another problem
    return problems.simulate(other, other.initial_states["x01"], 0.01)


def _edited(o, which, fields=None, **arrays):
    """Save a solution (``"poly"`` or ``"cubic"``), edit its header fields (dotted names) and
    arrays, load it with f and g and evaluate value and feedback (the kernels' inputs)."""
    import json

    sol = o.poly if which == "poly" else o.solutions[which]
    path = hjb.save(sol, o.tmp / f"{which}-{len(list(o.tmp.iterdir()))}.npz")
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    header = json.loads(str(data["__header__"]))
    for key, value in (fields or {}).items():
        node = header["meta"]["fields"]
        *parents, last = key.split(".")
        for k in parents:
            node = node[k]["fields"]
        node[last] = value
    data["__header__"] = np.array(json.dumps(header))
    for key, edit in arrays.items():
        key = key.replace("__", ".")
        data[key] = edit(data[key])
    np.savez(path, **data)
    loaded = hjb.load(path, f=o.lq.f, g=o.lq.g)
    X = np.array([[0.3, -0.2]])
    return loaded.value(X), loaded.gradient(X), loaded.feedback(X)


def _set(a, index, value):
    a = np.array(a)
    a[index] = value
    return a


def _edited_problem(o, edit):
    """A saved advection-diffusion problem (n=20, a Mesh1D) whose JSON header ``edit`` changes."""
    import json

    path = problems.save(o.ad, o.tmp / f"problem-{len(list(o.tmp.iterdir()))}.npz")
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    header = json.loads(str(data["__header__"]))
    edit(header)
    data["__header__"] = np.array(json.dumps(header))
    np.savez(path, **data)
    return path


def _study(o, **kw):
    from workbench.studies import study

    kw = {"initial_states": None, "methods": ("BT",), "ranks": (2,), "progress": False, "dry_run": True, **kw}
    return study(o.ad, kw.pop("initial_states"), **kw)


def _bounded_ad(o):
    import dataclasses

    return dataclasses.replace(o.ad, control_bounds=(-1.0, 1.0))


def _swapped_model(o, what):
    """A saved reduced model of advection-diffusion with its basis or full problem swapped."""
    import dataclasses

    if what == "basis":
        other = dataclasses.replace(o.model, basis=reduction.compute_basis(o.ad, "POD", 2))
    elif what == "full":
        other = dataclasses.replace(o.model, full=dataclasses.replace(o.ad, rhs=2 * o.ad.rhs))
    else:
        other = dataclasses.replace(o.model, full=problems.advection_diffusion(n=12))
    return reduction.save(other, o.tmp / f"model-{what}-{len(list(o.tmp.iterdir()))}.npz")


def _shared_symbol_parameters():
    k = ca.SX.sym("k")
    return (problems.Parameter("b", k, 1.0, (0.0, 2.0)), problems.Parameter("c", k, 1.0, (0.0, 2.0)))


def _paper_scheme_at_the_cap(o):
    ref = _solve(o, scheme="euler", interpolation="linear")
    return _solve(o, scheme="euler", interpolation="linear", dt=9.9 * ref.dt / ref.courant)


def _fem_space(**kw):
    import problems.fem

    return problems.fem.FESpace(**dict(dict(domain="lshape", refine=2), **kw))


def _fem(**kw):
    import problems.fem

    good = dict(nu=0.08, reaction=lambda w: w - w**3, control_regions=(((-0.8, -0.4), (-0.8, -0.4)),),
                output_region=((-0.8, -0.4), (0.4, 0.8)), control_bounds=(-5.0, 5.0))
    return problems.fem.fem_problem(_fem_space(), **dict(good, **kw))


def _part(condition="neumann", *, region=((-1, -1), (-1, 1)), alpha=None):
    import problems.fem

    return problems.fem.BoundaryPart("left", region, condition, alpha)


def _text_file(o, name):
    path = o.tmp / name
    path.write_text("this is not a mesh\n")
    return path



def _replaced(obj, **fields):
    import dataclasses

    return dataclasses.replace(obj, **fields)

# ----- the table ---------------------------------------------------------------------------------
@dataclass(frozen=True)
class Bad:
    id: str
    build: Callable[[SimpleNamespace], Any]
    error: type
    match: str
    absent: str | None = None  # a fragment the message must not contain (a wrong hint)


CASES = [
    # -- loading an edited solution: refused before a kernel reads it ------------------------
    Bad("hjb.load poly 3 of 14 coefficients", lambda o: _edited(o, "poly", coefficients=lambda a: a[:3]),
        ValueError, r"path=.*inconsistent: coefficients has shape \(3,\); the space of degree 4 has K=14"),
    Bad("hjb.load poly status edited to cycle", lambda o: _edited(
        o, "poly", {"status": "cycle"}), ValueError, r"inconsistent: converged=True with status='cycle'"),
    Bad("hjb.load poly unknown status", lambda o: _edited(o, "poly", {"status": "fine"}),
        ValueError, r"inconsistent: status='fine' is not one of \['converged', 'max_iterations'"),
    Bad("hjb.load poly degree edited 4 -> 1", lambda o: _edited(o, "poly", {"space.degree": 1}),
        ValueError, r"inconsistent: space.indices holds entries outside 0..degree=1"),
    Bad("hjb.load poly degree edited 4 -> 6", lambda o: _edited(o, "poly", {"space.degree": 6}),
        ValueError, r"degree=6 with index_set='total' in dimension 2 gives 27 basis functions "
                    r"\(anchored\); the file holds 14"),
    Bad("hjb.load poly NaN coefficient", lambda o: _edited(o, "poly", coefficients=lambda a: _set(a, 2, np.nan)),
        ValueError, r"coefficients holds 1 non-finite entries"),
    Bad("hjb.load poly index beyond the degree", lambda o: _edited(
        o, "poly", space__indices=lambda a: _set(a, (-1, 0), 9)), ValueError, r"outside 0..degree=4"),
    Bad("hjb.load poly duplicated index", lambda o: _edited(
        o, "poly", space__indices=lambda a: _set(a, -1, a[-2])), ValueError, r"indices that are not that set"),
    Bad("hjb.load poly int32 indices", lambda o: _edited(o, "poly", space__indices=lambda a: a.astype(np.int32)),
        ValueError, r"space.indices has dtype int32, int64 expected"),
    Bad("hjb.load poly float32 coefficients", lambda o: _edited(o, "poly", coefficients=lambda a: a.astype(np.float32)),
        ValueError, r"coefficients has dtype float32, float64 expected"),
    Bad("hjb.load poly 1-D controls", lambda o: _edited(o, "poly", controls=lambda a: a[:, 0]),
        ValueError, r"controls has shape \(31,\), 2 axes expected"),
    Bad("hjb.load poly empty controls", lambda o: _edited(o, "poly", controls=lambda a: a[:0]),
        ValueError, r"controls has shape \(0, 1\); \(K, m\) with K, m >= 1 expected"),
    Bad("hjb.load poly unknown family", lambda o: _edited(o, "poly", {"space.family": "hermite"}),
        ValueError, r"space.family='hermite' is not one of \['legendre', 'chebyshev'\]"),
    Bad("hjb.load poly reversed box", lambda o: _edited(o, "poly", space__lo=lambda a: -a * 3),
        ValueError, r"is not lo < hi"),
    Bad("hjb.load poly points of another dimension", lambda o: _edited(o, "poly", points=lambda a: a[:, :1]),
        ValueError, r"points has shape \(\d+, 1\), \(M, 2\) expected"),
    Bad("hjb.load poly unknown minimizer", lambda o: _edited(o, "poly", {"settings.minimizer": "best"}),
        ValueError, r"poly-\d+\.npz.*minimizer must be one of \[.*\], got 'best'"),
    Bad("hjb.load poly offsets edited", lambda o: _edited(o, "poly", space__offsets=lambda a: a + 1),
        ValueError, r"space.offsets are not the basis values at the anchor"),
    Bad("hjb.load grid values of another shape", lambda o: _edited(o, "cubic", values=lambda a: a[:-1]),
        ValueError, r"values has shape \(20, 21\); the grid has shape \(21, 21\)"),
    Bad("hjb.load grid shape edited", lambda o: _edited(o, "cubic", {"grid.shape": {"tuple": [5, 5]}}),
        ValueError, r"values has shape \(21, 21\); the grid has shape \(5, 5\)"),
    Bad("hjb.load grid NaN values of a converged solve", lambda o: _edited(
        o, "cubic", values=lambda a: _set(a, (3, 3), np.nan)), ValueError, r"values holds 1 non-finite"),
    Bad("hjb.load grid policy beyond the controls", lambda o: _edited(o, "cubic", policy=lambda a: a + 40),
        ValueError, r"policy holds indices outside 0..30"),
    Bad("hjb.load grid float policy", lambda o: _edited(o, "cubic", policy=lambda a: a.astype(float)),
        ValueError, r"policy has dtype float64, int64 expected"),
    Bad("hjb.load grid unknown interpolation", lambda o: _edited(o, "cubic", {"settings.interpolation": "quintic"}),
        ValueError, r"cubic-\d+\.npz.*interpolation must be one of \[.*\], got 'quintic'"),
    Bad("hjb.load grid NaN control", lambda o: _edited(o, "cubic", controls=lambda a: _set(a, 0, np.nan)),
        ValueError, r"controls holds 1 non-finite"),
    Bad("hjb.load grid residuals not matching iterations", lambda o: _edited(o, "cubic", residuals=lambda a: a[:1]),
        ValueError, r"residuals has 1 entries for iterations="),
    # -- accepted without a word before ----------------------------------------------------------
    Bad("Problem with a mesh of another size", lambda o: _problem(o, mesh=problems.Mesh1D.dirichlet(0, 1, 50)),
        ValueError, r"mesh has 50 unknowns but the state has n=2; pass the mesh the expressions were built on"),
    Bad("Problem mesh='mesh'", lambda o: _problem(o, mesh="mesh"), TypeError,
        r"mesh must be a mesh of the state's unknowns .* got str 'mesh'"),
    Bad("Mesh1D(5, 0, -3) reversed", lambda o: problems.Mesh1D(5, 0, -3), ValueError,
        r"\(lo, hi\)=\(5.0, 0.0\) is empty or inverted; pass \(lo, hi\) with lo < hi"),
    Bad("Mesh1D n=2", lambda o: problems.Mesh1D(0.0, 1.0, 2), ValueError, r"n=2 is too small"),
    Bad("Mesh2D one-entry shape", lambda o: problems.Mesh2D((0, 1), (0, 1), (5,)), ValueError,
        r"shape=\(5,\) must be \(nx, ny\)"),
    Bad("problems.load mesh of another size", lambda o: problems.load(_edited_problem(
        o, lambda h: h["meta"]["mesh"]["fields"].update(n=50))), ValueError,
        r"path=.*mesh has 50 unknowns but the state has n=20"),
    Bad("problems.load mesh without boundaries", lambda o: problems.load(_edited_problem(
        o, lambda h: h["meta"]["mesh"].update(type="Mesh2D"))), ValueError,
        r"path=.*the stored mesh \('Mesh2D'\) is damaged \(KeyError: 'boundaries'\); save it again"),
    Bad("problems.load mesh with a stray field", lambda o: problems.load(_edited_problem(
        o, lambda h: h["meta"]["mesh"]["fields"].update(spacing=0.1))), ValueError,
        r"path=.*the stored mesh \('Mesh1D'\) is damaged \(TypeError: .*spacing"),
    Bad("problems.load initial_states not a list", lambda o: problems.load(_edited_problem(
        o, lambda h: h["meta"].update(initial_states=7))), ValueError,
        r"path=.*the stored problem is damaged \(TypeError"),
    Bad("Basis with NaN vectors", lambda o: reduction.Basis(trial=_W_with_nan(o), test=o.basis.W, rank=2,
                                                            method="x", values=np.ones(2)),
        ValueError, r"trial has 1 non-finite entries \(first at \(0, 0\)\); a basis needs finite vectors"),
    Bad("Basis with W'V = 4I", lambda o: reduction.Basis(trial=2 * o.basis.V, test=2 * o.basis.W, rank=2,
                                                         method="x", values=np.ones(2)),
        ValueError, r"W'V of the first rank=2 vectors differs from the identity by 3 .*rescale W"),
    Bad("Problem initial_states 1 and '1'", lambda o: _problem(o, initial_states={1: [0, 0], "1": [1, 1]}),
        ValueError, r"initial_states has two keys named '1' \(e.g. 1 and '1'\)"),
    Bad("study initial_states 1 and '1'", lambda o: _study(o, initial_states={1: np.zeros(20), "1": np.ones(20)}),
        ValueError, r"initial_states has keys \[1, '1'\] with the same name as strings"),
    Bad("hjb.solve complex controls", lambda o: _solve(o, controls=o.controls + 0j), TypeError,
        r"controls must be real, got a complex array"),
    Bad("hjb.solve complex f", lambda o: hjb.solve(lambda X, U: o.lq.f(X, U) + 0j, o.lq.g, o.grid, o.controls,
                                                   discount=0.5, settings=hjb.GridSettings(progress=False)),
        TypeError, r"f\(X, U\) returned complex values; f must return real numbers"),
    Bad("hjb.solve complex g", lambda o: hjb.solve(o.lq.f, lambda X, U: o.lq.g(X, U) + 0j, o.grid, o.controls,
                                                   discount=0.5, settings=hjb.GridSettings(progress=False)),
        TypeError, r"g\(X, U\) returned complex values"),
    Bad("solve_polynomial complex f", lambda o: hjb.solve_polynomial(
        lambda X, U: o.lq.f(X, U) + 0j, o.lq.g, ([-1, -1], [1, 1]), o.controls[:, None], discount=0.5,
        settings=hjb.PolynomialSettings(degree=2, progress=False)), TypeError, r"f\(X, U\) returned complex values"),
    Bad("simulate complex x0", lambda o: problems.simulate(o.burgers, o.burgers.initial_states["x01"] + 0j, 0.1),
        TypeError, r"x0 must be real, got a complex array"),
    Bad("HJBFeedback controls outside the bounds", lambda o: HJBFeedback.from_solution(_bounded_ad(o), o.basis,
                                                                                     o.reduced), ValueError,
        r"controls\[0\]=\[-2.0\] is outside the control bounds of problem .*\(lo=\[-1.0\], hi=\[1.0\]; 6 of 11 "
        r"controls\)"),
    Bad("reduction.load model with another basis", lambda o: reduction.load(_swapped_model(o, "basis")), ValueError,
        r"path=.*reduced f is not the projection W'f\(Vx\) of its full problem .*swapped"),
    Bad("reduction.load model with another full problem", lambda o: reduction.load(_swapped_model(o, "full")),
        ValueError, r"path=.*reduced f is not the projection W'f\(Vx\) of its full problem"),
    Bad("reduction.load model with a full problem of another size", lambda o: reduction.load(
        _swapped_model(o, "size")), ValueError, r"path=.*does not fit together: basis of 20 x 2 vectors, full "
                                                r"problem .* of n=12"),
    # -- complex inputs that passed with only NumPy's ComplexWarning (re-verified)
    Bad("simulate complex constant control", lambda o: problems.simulate(o.burgers, o.burgers.initial_states["x01"],
                                                                         0.1, control=1 + 1j),
        TypeError, r"control must be real, got a complex array; pass its real part", absent="float() argument"),
    Bad("simulate feedback returns complex", lambda o: problems.simulate(
        o.burgers, o.burgers.initial_states["x01"], 0.1, feedback=lambda y: np.array([1j])),
        TypeError, r"feedback returned a complex control \[1j\] at t=0; the feedback must return real numbers"),
    Bad("simulate open-loop control returns complex", lambda o: problems.simulate(
        o.burgers, o.burgers.initial_states["x01"], 0.1, control=lambda t: np.array([1 + 0j])),
        TypeError, r"control returned a complex control .* at t=0"),
    Bad("HJBFeedback complex state", lambda o: o.feedback(np.zeros(o.ad.n) + 0j), TypeError,
        r"y must be real, got a complex array; pass its real part"),
    Bad("HJBFeedback.values complex states", lambda o: o.feedback.values(np.zeros((2, o.ad.n)) + 0j), TypeError,
        r"Y must be real, got a complex array"),
    Bad("Basis complex vectors", lambda o: reduction.Basis(trial=o.basis.V + 0j, test=o.basis.W, rank=2, method="x",
                                                       values=np.ones(2)),
        TypeError, r"trial must be real, got a complex array; pass its real part"),
    Bad("Basis complex values", lambda o: reduction.Basis(trial=o.basis.V, test=o.basis.W, rank=2, method="x",
                                                      values=np.ones(2) + 1j),
        TypeError, r"values must be real, got a complex array"),
    Bad("simulate complex T", lambda o: problems.simulate(o.burgers, np.zeros(20), 1j), TypeError,
        r"T must be a real number, got complex 1j", absent="float() argument"),
    Bad("simulate str dt", lambda o: problems.simulate(o.burgers, np.zeros(20), 0.1, dt="0.001"), TypeError,
        r"dt must be a real number, got str '0.001'"),
    # -- solutions built in memory with an unusable control set or coefficients (the kernels
    #    index without bounds checks; before: ZeroDivisionError, IndexError or a wrong number)
    Bad("HJBSolution with empty controls: feedback", lambda o: _replaced(o.solutions["cubic"], controls=np.zeros((0, 1)))
        .feedback([[0.3, -0.2]]), ValueError, r"the solution's controls have shape \(0, 1\); a feedback needs a "
                                              r"control set of shape \(K, m\)", absent="division"),
    Bad("HJBSolution with empty controls: feedback_index", lambda o: _replaced(
        o.solutions["linear"], controls=np.zeros((0, 1))).feedback_index([[0.3, -0.2]]), ValueError,
        r"controls have shape \(0, 1\)"),
    Bad("PolynomialSolution with empty controls: feedback", lambda o: _replaced(o.poly, controls=np.zeros((0, 1)))
        .feedback([[0.3, -0.2]]), ValueError, r"controls have shape \(0, 1\)", absent="division"),
    Bad("PolynomialSolution with 1-D controls: feedback", lambda o: _replaced(o.poly, controls=o.controls)
        .feedback([[0.3, -0.2]]), ValueError, r"controls have shape \(31,\); .*pass controls\[:, None\]"),
    Bad("PolynomialSolution with 3 of 14 coefficients: gradient", lambda o: _replaced(
        o.poly, coefficients=o.poly.coefficients[:3]).gradient([[0.3, -0.2]]), ValueError,
        r"coefficients has shape \(3,\), but the space \(degree 4, index_set='total'\) has K=14 basis functions"),
    Bad("PolynomialSolution with 3 of 14 coefficients: value", lambda o: _replaced(
        o.poly, coefficients=o.poly.coefficients[:3]).value([[0.3, -0.2]]), ValueError, r"has K=14 basis functions"),
    Bad("problems.load unknown mesh type", lambda o: problems.load(_edited_problem(
        o, lambda h: h["meta"]["mesh"].update(type="Mesh9D"))), ValueError,
        r"path=.*the stored mesh \('Mesh9D'\) is damaged \(ValueError: the type is not one of \['Mesh1D', "
        r"'Mesh2D', 'FESpace'\]\)", absent="boundaries"),
    # -- unclear before ----------------------------------------------------------------------------
    Bad("simulate constant control 1e60", lambda o: problems.simulate(o.burgers, o.burgers.initial_states["x01"],
                                                                      0.1, control=1e60),
        FloatingPointError, r"the states exceeded 1e\+100", absent="cannot convert float infinity"),
    Bad("study cache='dir'", lambda o: _study(o, cache="dir"), TypeError,
        r"cache must be a workbench.Cache or None, got str 'dir'; pass workbench.Cache\('dir'\)"),
    Bad("run_cases cache='dir'", lambda o: sweep.run_cases("t", [], print, cache="dir", progress=False), TypeError,
        r"cache must be a workbench.Cache or None, got str"),
    Bad("Problem control=w[0]", lambda o: problems.Problem(state=o.y, control=o.y[0], rhs=-o.y, cost=ca.sumsqr(o.y)),
        ValueError, r"control\[0\]=y_0 is also a symbol of the state; the control needs symbols of its own, "
                    r"e.g. ca.SX.sym\('u', 1\)", absent="not independent"),
    Bad("hjb.load poly empty controls feedback", lambda o: _edited(o, "poly", controls=lambda a: a[:, :0]),
        ValueError, r"controls has shape \(31, 0\)", absent="ZeroDivisionError"),
    # -- memory: estimated and refused before allocating ---------------------------------------
    Bad("solve_polynomial degree=10**6", lambda o: _polynomial(o, degree=10**6), ValueError,
        r"degree=1000000 with index_set='total' in dimension 2 has K=5e\+11 basis functions; .* GB "
        r"\(memory_limit=6.0 GB\); lower the degree"),
    Bad("solve_polynomial d=8 degree 30", lambda o: hjb.solve_polynomial(
        lambda X, U: -X, lambda X, U: (X**2).sum(axis=1), (-np.ones(8), np.ones(8)), o.controls[:, None],
        discount=0.5, settings=hjb.PolynomialSettings(degree=30, progress=False)), ValueError, r"dimension 8 has K=4.89e\+07 basis functions",
        absent="MemoryError"),
    Bad("heat_2d(n=2000)", lambda o: problems.heat_2d(n=2000), ValueError,
        r"heat_2d\(n=2000, n x n nodes\): 4,000,000 states .* needs about 16 GB; pass n <= 1,000"),
    Bad("simulate T=1e9", lambda o: problems.simulate(o.burgers, o.burgers.initial_states["x01"], 1e9),
        ValueError, r"T=1e\+09 with dt=0.001 is 1,000,000,000,001 time points .* GB \(memory_limit=6 GB\)"),
    # -- silently wrong before ------------------------------------------------------------------
    Bad("HJBFeedback set minimizer at 1e200", lambda o: o.feedback(np.full(20, 1e200)), ValueError,
        r"Hamiltonian .* is not finite at Y\[0\] \(\|y\|_inf = 1e\+200\)"),
    Bad("HJBFeedback set minimizer at 1e300", lambda o: o.feedback.values(np.full((2, 20), 1e300)), ValueError,
        r"not finite at Y\[0\] .*\(2 of 2 states\)"),
    Bad("Parameter with the control's symbol", lambda o: _problem(
        o, parameters=(problems.Parameter("k", o.u, 1.0, (0.0, 2.0)),)), ValueError,
        r"parameter 'k' has the symbol u of the control \(control\[0\]\); .*ca.SX.sym\('k'\)"),
    Bad("Parameter with a state's symbol", lambda o: _problem(
        o, state=ca.vertcat(o.y[0], o.y[1]), rhs=-o.y + o.u,
        parameters=(problems.Parameter("k", o.y[1], 1.0, (0.0, 2.0)),)), ValueError,
        r"parameter 'k' has the symbol y_1 of the state \(state\[1\]\)"),
    Bad("two Parameters with one symbol", lambda o: _problem(o, parameters=_shared_symbol_parameters()),
        ValueError, r"parameters 'b' and 'c' share the symbol k; give each parameter its own symbol"),
    Bad("paper scheme just under the Courant cap", _paper_scheme_at_the_cap, hjb.solver.CourantWarning,
        r"Courant number 9.9 \(above WARN_COURANT=2; MAX_COURANT=10\).*'converged' only says"),
    # -- hjb: silently wrong numbers before -------------------------------------------------
    Bad("hjb.solve dt=1", lambda o: _solve(o, dt=1.0), ValueError,
        r"dt=1.0 gives the Courant number dt max_j \(max\|f_j\| / dx_j\) = .* above MAX_COURANT=10"),
    Bad("hjb.solve dt=100", lambda o: _solve(o, dt=100.0), ValueError,
        r"dt=100.0 gives the Courant number .*; pass dt <= "),
    Bad("hjb.solve dt sends the feet out", lambda o: _feet_leave_the_box(), ValueError,
        r"sends \d+ % of the feet .* outside the box"),
    Bad("hjb.Grid lo > hi", lambda o: hjb.Grid(lo=(1, 1), hi=(-1, -1), shape=(5, 5)), ValueError,
        r"lo\[0\]=1.0 must be below hi\[0\]=-1.0"),
    Bad("hjb.Grid NaN lo", lambda o: hjb.Grid(lo=(np.nan, 0), hi=(1, 1), shape=(5, 5)), ValueError,
        r"lo=\[nan, 0.0\] and hi=\[1.0, 1.0\] must be finite"),
    Bad("hjb.solve huge grid", lambda o: _solve(o, grid=hjb.Grid.uniform([0] * 4, [1] * 4, [10**6] * 4)),
        ValueError, r"needs about .* GB with stored feet"),
    # -- hjb: misleading messages before ----------------------------------------------------
    Bad("hjb.solve equilibrium NaN", lambda o: _solve(o, equilibrium=[np.nan, 0]), ValueError,
        r"equilibrium must be finite, got \[nan, 0.0\]", absent="got (2,)"),
    Bad("hjb.solve_polynomial equilibrium NaN", lambda o: _polynomial(o, equilibrium=[np.nan, 0]),
        ValueError, r"equilibrium must be finite, got \[nan, 0.0\]", absent="got (2,)"),
    Bad("hjb.solve_polynomial equilibrium shape", lambda o: _polynomial(o, equilibrium=[0.0]),
        ValueError, r"equilibrium must be a state of shape \(2,\), got shape \(1,\)"),
    Bad("PolynomialSettings policy_update", lambda o: _polynomial(o, policy_update="damped"),
        ValueError, r"policy_update must be one of \['relaxed', 'switch'\], got 'damped'"),
    Bad("hjb.Grid one node, linear", lambda o: _solve(o, grid=hjb.Grid.uniform([-1, -1], [1, 1], [1, 5]),
                                                      interpolation="linear"),
        ValueError, r"shape\[0\]=1 is below 2; pass at least 2 nodes", absent="interpolation='linear'"),
    Bad("hjb.solve controls of the wrong width", lambda o: _solve(o, controls=np.zeros((3, 2))),
        ValueError, r"f\(X, U\) failed for X of shape \(1, 2\) and U of shape \(1, 2\): .*check the "
                    r"width of controls"),
    Bad("hjb.solve discount str", lambda o: _solve(o, discount="0.5"), TypeError,
        "discount must be a real number, got str"),
    Bad("HJBSolution.value of text", lambda o: o.solutions["cubic"].value("ab"), TypeError,
        r"X must be an array of numbers of shape \(n, l\), got str"),
    Bad("HJBSolution.value complex", lambda o: o.solutions["cubic"].value([[0.1 + 1j, 0]]), TypeError,
        "X must be real"),
    Bad("PolynomialSolution.value complex", lambda o: o.poly.value([[0.1 + 1j, 0]]), TypeError,
        "X must be real"),
    Bad("HJBSolution.value wrong width", lambda o: o.solutions["cubic"].value([[0.1, 0.2, 0.3]]),
        ValueError, r"X must have shape \(n, 2\), got \(1, 3\)"),
    # -- HJBFeedback ------------------------------------------------------------------------
    Bad("HJBFeedback NaN state", lambda o: o.feedback(_with_nan(np.zeros(o.ad.n))), ValueError,
        r"Y contains NaN or inf in 1 of 1 states"),
    Bad("HJBFeedback NaN W", lambda o: HJBFeedback(problem=o.ad, W=_W_with_nan(o),
                                                   gradient=o.reduced.gradient, controls=o.reduced.controls),
        ValueError, "W contains NaN or inf"),
    Bad("HJBFeedback NaN gradient",
        lambda o: HJBFeedback(problem=o.ad, W=o.basis.W, gradient=lambda Z: np.full(Z.shape, np.nan),
                              controls=o.reduced.controls)(np.zeros(o.ad.n)),
        ValueError, r"gradient\(W'y\) returned \[nan, nan\] \(non-finite\)"),
    Bad("HJBFeedback state of the wrong length", lambda o: o.feedback(np.zeros(o.ad.n + 1)), ValueError,
        r"y must have shape \(20,\) \(one state of problem 'advection_diffusion'\), got shape \(21,\)"),
    Bad("HJBFeedback W of the wrong width",
        lambda o: HJBFeedback(problem=o.ad, W=np.zeros((o.ad.n, 3)), gradient=o.reduced.gradient,
                              controls=o.reduced.controls)(np.zeros(o.ad.n)),
        ValueError, r"gradient\(W'y\) failed for reduced coordinates of shape \(1, 3\) \(W has shape "
                    r"\(20, 3\)\)", absent="matmul"),
    Bad("HJBFeedback 1-D controls",
        lambda o: HJBFeedback(problem=o.ad, W=o.basis.W, gradient=o.reduced.gradient,
                              controls=np.linspace(-2, 2, 5)),
        ValueError, r"controls must have shape \(K, 1\) .*got shape \(5,\); pass controls\[:, None\]"),
    Bad("HJBFeedback problem not a Problem",
        lambda o: HJBFeedback.from_solution(o.model, o.basis, o.reduced), TypeError,
        "problem must be the full problems.Problem, got ReducedModel"),
    Bad("HJBFeedback basis not a Basis", lambda o: HJBFeedback.from_solution(o.ad, o.basis.W, o.reduced),
        TypeError, "basis must be a reduction.Basis"),
    Bad("HJBFeedback state of text", lambda o: o.feedback("abc"), TypeError,
        r"y must be a state of shape \(20,\), got str"),
    # -- problems: silently wrong numbers before ---------------------------------------------
    Bad("simulate unstable step, unchecked",
        lambda o: problems.simulate(o.ad, o.ad.initial_states["figure"], 1.0, dt=0.1,
                                    check_stability=False),
        FloatingPointError, "so the step was unstable; pass dt <= "),
    Bad("Problem control_bounds NaN", lambda o: _problem(o, control_bounds=(np.nan, 1)), ValueError,
        r"control_bounds\[0\] contains NaN at indices \[0\]"),
    Bad("Problem control_bounds lo > hi", lambda o: _problem(o, control_bounds=(1, -1)), ValueError,
        "is an empty box"),
    Bad("Problem control_bounds not a pair", lambda o: _problem(o, control_bounds=(0, 1, 2)), TypeError,
        r"control_bounds must be a pair \(first, second\) or None, got \(0, 1, 2\)"),
    Bad("Problem control_bounds text", lambda o: _problem(o, control_bounds=("a", 1)), TypeError,
        r"control_bounds\[0\] must be a number"),
    Bad("Problem control_bounds complex", lambda o: _problem(o, control_bounds=(-1j, 1)), TypeError,
        r"control_bounds\[0\] must be real"),
    Bad("Problem set_point inf", lambda o: _problem(o, set_point=([np.inf, 0], 0)), ValueError,
        r"set_point\[0\] contains NaN or inf at indices \[0\]"),
    Bad("Problem set_point NaN control", lambda o: _problem(o, set_point=(None, np.nan)), ValueError,
        r"set_point\[1\] contains NaN or inf"),
    Bad("Problem initial state NaN", lambda o: _problem(o, initial_states={"a": [0, np.nan]}), ValueError,
        r"initial_states\['a'\] contains NaN or inf at indices \[1\]"),
    Bad("Problem initial_states not a mapping", lambda o: _problem(o, initial_states=[[0, 0]]), TypeError,
        "initial_states must be a mapping"),
    Bad("Problem discount str", lambda o: _problem(o, discount="0.5"), TypeError,
        "discount must be a real number, got str '0.5'"),
    Bad("Problem discount bool", lambda o: _problem(o, discount=True), TypeError,
        "discount must be a real number, got bool"),
    Bad("Problem discount negative", lambda o: _problem(o, discount=-1.0), ValueError,
        r"discount=-1.0 must be finite and >= 0"),
    Bad("Problem name not str", lambda o: _problem(o, name=3), TypeError, "name must be a str, got int"),
    Bad("advection_diffusion nu=-1", lambda o: problems.advection_diffusion(nu=-1), ValueError,
        r"nu=-1.0 must be positive and finite: it is the diffusion coefficient"),
    Bad("burgers nu=0", lambda o: problems.burgers(nu=0.0), ValueError, r"nu=0.0 must be positive"),
    Bad("adjoint of another problem's trajectory", lambda o: problems.adjoint(o.burgers, _other_trajectory(o)),
        ValueError, r"simulated with problem 'burgers' \(fingerprint [0-9a-f]{16}\), not with this "
                    r"problem 'burgers' \([0-9a-f]{16}\)"),
    # -- problems: misleading messages before ------------------------------------------------
    Bad("simulate NaN x0", lambda o: problems.simulate(o.burgers, _with_nan(np.zeros(20)), 0.1), ValueError,
        r"x0 has non-finite entries at indices \[3\]", absent="reduce dt"),
    Bad("simulate feedback returns NaN",
        lambda o: problems.simulate(o.burgers, np.zeros(20), 0.1, feedback=lambda y: np.array([np.nan])),
        ValueError, r"feedback returned a non-finite control \[nan\] at t=0", absent="reduce dt"),
    Bad("simulate constant NaN control", lambda o: problems.simulate(o.burgers, np.zeros(20), 0.1, control=np.nan),
        ValueError, r"control=\[nan\] is not finite", absent="reduce dt"),
    Bad("simulate radau blows up", lambda o: problems.simulate(_blowup(), np.array([1.0]), 2.0, method="radau", dt=0.1),
        FloatingPointError, r"radau failed in \[0, 2\]", absent="method='radau'"),
    Bad("Problem MX state, SX control", lambda o: _problem(o, state=o.ym, rhs=-o.ym, cost=ca.sumsqr(o.ym)),
        TypeError, "control is a CasADi SX expression but state is MX; build state, control, rhs, cost "
                   "and output from symbols of one type"),
    Bad("Problem MX symbols, SX cost",
        lambda o: _problem(o, state=o.ym, control=o.um, rhs=-o.ym + o.um, cost=ca.sumsqr(o.y)),
        TypeError, "cost is a CasADi SX expression but state is MX"),
    Bad("Problem MX symbols, SX output",
        lambda o: _problem(o, state=o.ym, control=o.um, rhs=-o.ym + o.um, cost=ca.sumsqr(o.ym), output=o.y[0]),
        TypeError, "output is a CasADi SX expression but state is MX"),
    Bad("Problem.f of text", lambda o: o.ad.f("ab", 0.0), TypeError,
        r"Y must be an array of numbers of shape \(20,\) or \(N, 20\)"),
    Bad("Problem.f complex", lambda o: o.ad.f(np.zeros(20) + 1j, 0.0), TypeError, "Y must be real"),
    Bad("Problem.f rows differ", lambda o: o.ad.f(np.zeros((3, 20)), np.zeros((2, 1))), ValueError,
        "Y and U must have the same number of rows, got 3 and 2"),
    Bad("Problem.linearize at NaN", lambda o: o.ad.linearize(_with_nan(np.zeros(20))), ValueError,
        r"y0 contains NaN or inf at indices \[3\]"),
    # -- reduction ---------------------------------------------------------------------------
    Bad("ReducedModel.f wrong width", lambda o: o.model.f(np.zeros((4, 3)), np.zeros((4, 1))), ValueError,
        r"X must have shape \(2,\) or \(N, 2\), got shape \(4, 3\)"),
    Bad("ReducedModel.g of text", lambda o: o.model.g("ab", 0.0), TypeError, "X must be an array of numbers"),
    Bad("ReducedModel.f complex control", lambda o: o.model.f([0.0, 0.0], [1j]), TypeError, "U must be real"),
    # -- workbench ---------------------------------------------------------------------------
    Bad("sweep jobs above the cores", lambda o: sweep._plan(sweep.default_jobs() + 1, 3, None),
        sweep.SweepWarning, r"jobs=\d+ exceeds the \d+ available cores; .*at most \d+ start"),
    Bad("sweep jobs=0", lambda o: sweep._plan(0, 3, None), ValueError, "jobs=0 must be a positive int"),
    Bad("Cache.store object array", lambda o: o.cache.store({"case": "obj"}, {"x": 1.0},
                                                            {"a": np.array([np.ones(2), np.ones(1)], dtype=object)}),
        TypeError, r"arrays\['a'\] has dtype object"),
    Bad("Cache.store numbers a set", lambda o: o.cache.store({"case": "set"}, {"x": {1, 2}}), TypeError,
        r"numbers\['x'\] is a set"),
    Bad("Cache.store NaN setting", lambda o: o.cache.store({"tol": float("nan")}, {"x": 1.0}), ValueError,
        r"settings\['tol'\]=nan is not finite", absent="JSON compliant"),
    Bad("Cache.key of an array setting", lambda o: o.cache.key({"x0": np.zeros(2)}), TypeError,
        r"settings\['x0'\] is a ndarray"),
    Bad("open_loop_optimum tol=-1", lambda o: open_loop_optimum(o.ad, np.zeros(20), 1.0,
                                                                intervals=4,
                                                                settings=OpenLoopSettings(tol=-1)),
        ValueError, r"tol=-1 must be finite and > 0"),
    Bad("validate_feedbacks a list", lambda o: validate_feedbacks(o.ad, np.zeros(20), [o.feedback], 1.0),
        TypeError, "feedbacks must be a mapping of names to callables"),
    Bad("validate_feedbacks hold=-1", lambda o: validate_feedbacks(o.ad, np.zeros(20), {"HJB": o.feedback}, 1.0,
                                                                   hold=-1),
        ValueError, r"hold=-1 must be a positive finite number"),
    # the settings objects and the seam between hjb and workbench
    Bad("OpenLoopSettings tol=10**400 (an int beyond the float range)",
        lambda o: OpenLoopSettings(tol=10**400), ValueError, r"tol=1000.* must be finite and > 0"),
    Bad("OpenLoopSettings progress='yes'", lambda o: OpenLoopSettings(progress="yes"), TypeError,
        r"progress must be True or False, got 'yes'"),
    Bad("GreedySettings progress=1", lambda o: reduction.GreedySettings(progress=1), TypeError,
        r"progress must be True or False, got 1"),
    Bad("GreedySettings tol=nan", lambda o: reduction.GreedySettings(tol=float("nan")), ValueError,
        r"tol=nan must be finite and >= 0"),
    Bad("hjb.solve settings=dict", lambda o: hjb.solve(o.lq.f, o.lq.g, o.grid, o.controls, discount=0.5,
                                                       settings={"tol": 1e-3}),
        TypeError, r"settings must be an hjb.GridSettings, got dict"),
    Bad("GridSettings.from_dict unknown field", lambda o: hjb.GridSettings.from_dict({"tol": 1e-3, "nope": 1}),
        ValueError, r"\['nope'\] are not GridSettings fields; valid: \['method'"),
    Bad("hjb_table ranks=(0,)", lambda o: workbench.hjb_table((0,)), ValueError,
        r"ranks must be positive ints, got \(0,\)"),
    Bad("hjb_table ranks repeated", lambda o: workbench.hjb_table((2, 2)), ValueError,
        r"ranks must be distinct, got \(2, 2\)"),
    Bad("ReductionSettings hjb=(rank, solver) unpaired", lambda o: workbench.ReductionSettings(
        ranks=(1,), hjb=(1, workbench.GridHJB(9))), TypeError, r"hjb as a sequence must hold \(rank, solver\) pairs"),
    # -- finite-element problems (problems.fem): 31 inputs fuzzed, these were accepted or unclear
    Bad("FESpace with no free nodes", lambda o: _fem_space(refine=0), ValueError,
        r"FESpace\('lshape', refine=0, boundary='dirichlet'\) has 0 free degrees of freedom; pass a larger refine"),
    Bad("fem_problem negative output weight", lambda o: _fem(weights=(-1.0, 0.01)), ValueError,
        r"weights=\(-1.0, 0.01\): the output weight must be finite and >= 0"),
    Bad("fem_problem zero control weight", lambda o: _fem(weights=(10.0, 0.0)), ValueError,
        r"the control weight must be finite and > 0"),
    Bad("fem_problem three weights", lambda o: _fem(weights=(1.0, 2.0, 3.0)), ValueError,
        r"weights=\(1.0, 2.0, 3.0\) must be two numbers"),
    Bad("fem_problem NaN velocity", lambda o: _fem(velocity=(np.nan, 0.0)), ValueError,
        r"velocity=\(nan, 0.0\) must be finite"),
    Bad("fem_problem one velocity", lambda o: _fem(velocity=(1.0,)), ValueError,
        r"velocity=\(1.0,\) must be two numbers \(bx, by\)"),
    Bad("fem_problem reaction not elementwise", lambda o: _fem(reaction=lambda w: w[0]), ValueError,
        r"the nonlinearity \(reaction\) must act elementwise, returning the state's shape \(33, 1\)"),
    Bad("fem_problem reaction not callable", lambda o: _fem(reaction=3.0), TypeError,
        r"the nonlinearity \(reaction\) must be a callable"),
    Bad("fem_problem initial state of the wrong size", lambda o: _fem(initial_states={"a": lambda x, y: np.ones(3)}),
        ValueError, r"function\(x, y\) returned 3 values \(shape \(3,\)\) at the 33 free nodes"),
    Bad("fem_problem space a string", lambda o: problems.fem.fem_problem("lshape", nu=0.1, control_regions=(
        ((-0.8, -0.4), (-0.8, -0.4)),)), TypeError, r"space must be a problems.fem.FESpace, got str 'lshape'"),
    # -- boundary parts, Robin, boundary control, 3-D and mesh files (problems.fem)
    Bad("BoundaryPart robin without alpha", lambda o: _part("robin"), ValueError,
        r"BoundaryPart 'left': condition='robin' needs the Robin coefficient alpha > 0 .*e.g. alpha=1.0"),
    Bad("BoundaryPart negative alpha", lambda o: _part("robin", alpha=-1.0), ValueError,
        r"BoundaryPart 'left': alpha=-1.0 must be a positive finite number"),
    Bad("BoundaryPart alpha without robin", lambda o: _part("neumann", alpha=1.0), ValueError,
        r"alpha=1.0 is the Robin coefficient but condition='neumann'; pass condition='robin' or drop alpha"),
    Bad("BoundaryPart unknown condition", lambda o: _part("periodic"), ValueError,
        r"condition must be one of \['dirichlet', 'neumann', 'robin'\], got 'periodic'"),
    Bad("BoundaryPart region a string", lambda o: _part(region="left"), TypeError,
        r"BoundaryPart 'left': region must be a box"),
    Bad("FESpace parts a single part", lambda o: _fem_space(parts=_part()), TypeError,
        r"parts must be a tuple of problems.fem.BoundaryPart"),
    Bad("FESpace parts name twice", lambda o: _fem_space(parts=(_part(), _part())), ValueError,
        r"parts names a boundary part twice: \['left', 'left'\]"),
    Bad("FESpace part off the boundary", lambda o: _fem_space(parts=(_part(region=((-0.5, -0.4), (-0.5, -0.4))),)),
        ValueError, r"parts\[0\] \('left'\): region=.* holds no boundary facet midpoint"),
    Bad("FESpace 2-D part with a 3-D box", lambda o: _fem_space(parts=(_part(region=((0, 0), (0, 1), (0, 1))),)),
        TypeError, r"parts\[0\] \('left'\) region must be a box \(\(x0, x1\), \(y0, y1\)\) .* for this 2-D mesh"),
    Bad("FESpace cube subdomain with a 2-D box", lambda o: _fem_space(domain="cube", refine=2).indicator(
        ((0, 0.5), (0, 0.5))), TypeError, r"region must be a box \(\(x0, x1\), \(y0, y1\), \(z0, z1\)\)"),
    Bad("FESpace cube refine 7", lambda o: _fem_space(domain="cube", refine=7), ValueError,
        r"refine=7 on 'cube' gives more than 10\^6 cells; pass refine <= 6"),
    Bad("boundary_control of an unknown part", lambda o: _fem_space(parts=(_part(),)).boundary_control("top"),
        ValueError, r"boundary part 'top' is not one of the space's parts \['left'\]"),
    Bad("boundary_control of a Dirichlet part", lambda o: _fem_space(parts=(_part("dirichlet"),)).boundary_control(
        "left"), ValueError, r"boundary part 'left' is Dirichlet .* pass condition='neumann' or 'robin'"),
    Bad("fem_problem control names no part", lambda o: _fem(control_regions=("left",)), ValueError,
        r"boundary part 'left' is not one of the space's parts \[\]"),
    Bad("FESpace file without domain='file'", lambda o: _fem_space(file="mesh.msh"), ValueError,
        r"domain='lshape' with file='mesh.msh': a mesh file goes with domain='file'; use FESpace.from_file"),
    Bad("FESpace.from_file missing file", lambda o: problems.fem.FESpace.from_file(o.tmp / "nope.msh"),
        FileNotFoundError, r"mesh file '.*nope.msh' does not exist"),
    Bad("FESpace.from_file not a mesh", lambda o: problems.fem.FESpace.from_file(_text_file(o, "bad.msh")),
        ValueError, r"mesh file '.*bad.msh' could not be read as a triangle or tetrahedron mesh"),
    Bad("save a FEM problem whose boundary part is a callable", lambda o: problems.save(problems.fem.fem_problem(
        _fem_space(parts=(_part(region=lambda x, y: x < -0.99),)), nu=0.1, control_regions=("left",)),
        o.tmp / "callable_part.npz"), TypeError,
        r"cannot save the FESpace's boundary part 'left': its region is a callable; give it a box region"),
    # -- fuzz of this round's surfaces (settings, FEM, solver options): unclear or accepted before
    Bad("ReductionSettings methods a str", lambda o: workbench.ReductionSettings(methods="BT"), TypeError,
        r"methods must be a sequence of method names, got the str 'BT'; pass \('BT',\)", absent="got 'B'"),
    Bad("BoundaryPart NaN region", lambda o: problems.fem.BoundaryPart("left", ((np.nan, 0), (0, 1))), ValueError,
        r"BoundaryPart 'left': region=.* is an empty box; pass finite bounds with lo <= hi"),
    Bad("BoundaryPart reversed region", lambda o: problems.fem.BoundaryPart("left", ((1, 0), (0, 1))), ValueError,
        r"BoundaryPart 'left': region=\(\(1, 0\), \(0, 1\)\) is an empty box"),
    Bad("FESpace.from_file(None)", lambda o: problems.fem.FESpace.from_file(None), TypeError,
        r"path must be the mesh file's path \(a str or os.PathLike\), got NoneType", absent="expected str"),
    Bad("FESpace.from_file of a directory", lambda o: problems.fem.FESpace.from_file(o.tmp), IsADirectoryError,
        r"mesh file '.*' is a directory", absent="does not exist"),
    Bad("fem_problem initial_states a list", lambda o: _fem(initial_states=[1, 2]), TypeError,
        r"initial_states must be a mapping of names to states .* got list", absent="attribute 'items'"),
    Bad("fem_problem reaction NaN at the set point", lambda o: _fem(reaction=lambda w: w * np.nan), ValueError,
        r"the nonlinearity \(reaction\) is not finite at w = 0 \(got nan\)"),
    Bad("fem_problem reaction 1/w (SX)", lambda o: _fem(reaction=lambda w: 1 / w, symbols="SX"), ValueError,
        r"the nonlinearity \(reaction\) is not finite at w = 0 \(got inf\)"),
    Bad("control_grid 10**12 values", lambda o: hjb.control_grid((-1, 1, 10**12)), ValueError,
        r"control_grid of axes with 1000000000000 values is 1e\+12 controls .* about 8e\+03 GB .*pass fewer "
        r"values per axis", absent="Unable to allocate"),
    Bad("control_grid 10**8 x 10 values (MemoryError in itertools before)", lambda o: hjb.control_grid(
        (-1, 1, 10**8), (-1, 1, 10)), ValueError, r"about 16 GB"),
    Bad("control_grid of text", lambda o: hjb.control_grid("abc"), TypeError,
        r"axes\[0\] must be \(lo, hi, n\) or a 1-D array of numbers, got str 'abc'"),
    Bad("control_grid complex", lambda o: hjb.control_grid([1j, 2]), TypeError, r"axes\[0\] must be real"),
    Bad("ReductionSettings controls of 10**9 values", lambda o: workbench.ReductionSettings(controls=(-1, 1, 10**9)),
        ValueError, r"controls=\(\(-1.0, 1.0, 1000000000\),\) is a set of 1e\+09 controls, about 8 GB"),
    Bad("ReductionSettings ranks an int", lambda o: workbench.ReductionSettings(ranks=2), TypeError,
        r"ranks must be a sequence of positive ints, got int 2; e.g. ranks=\(2,\)", absent="not iterable"),
    Bad("hjb_table grid a str", lambda o: workbench.hjb_table((1,), grid="9"), TypeError,
        r"grid must map ranks to nodes per axis .* got str '9'", absent="dictionary update"),
    Bad("hjb.solve complex equilibrium", lambda o: _solve(o, equilibrium=[0j, 0]), TypeError,
        r"equilibrium must be real, got a complex array", absent="float() argument"),
    Bad("hjb.solve initial_policy NaN", lambda o: _solve(
        o, initial_policy=lambda X: np.full((X.shape[0], 1), np.nan)), ValueError,
        r"initial_policy\(X\) returned \d+ non-finite entries \(first at X\[0\]\)", absent="got (",),
    Bad("GridSettings start with value iteration", lambda o: hjb.GridSettings(method="value", start="coarse"),
        ValueError, r"start='coarse' picks where policy iteration starts, but method='value' has no"),
    Bad("GridSettings start with an initial policy", lambda o: hjb.GridSettings(
        start="lqr", initial_policy=lambda X: X[:, :1]), ValueError,
        r"start='lqr' picks where policy iteration starts, but an initial_policy is the start"),
    Bad("solve_polynomial initial_policy NaN", lambda o: _polynomial(
        o, degree=2, initial_policy=lambda X: np.full((X.shape[0], 1), np.nan)), ValueError,
        r"initial_policy\(X\) must return finite controls of shape \(\d+, 1\) .*got shape \(\d+, 1\) with \d+ "
        r"non-finite entries"),
    # -- the mass check (problems.check_mass): the proofs that do not factorize M
    Bad("check_mass unknown method", lambda o: problems.check_mass(sp.identity(3), 3, method="lu"), ValueError,
        r"method must be one of \['auto', 'cholesky', 'gershgorin', 'elements'\], got 'lu'"),
    Bad("check_mass elements without a mesh", lambda o: problems.check_mass(
        sp.csc_array(np.array([[2.0, 1.5], [1.5, 2.0]])), 2, method="elements"), ValueError,
        r"method='elements' does not apply \(the mesh has no mass_elements\(\)\); pass method='cholesky'"),
    Bad("check_mass sparse zero diagonal", lambda o: problems.check_mass(
        sp.csc_array(np.array([[1.0, 0.0], [0.0, 0.0]])), 2), ValueError,
        r"not positive definite: its diagonal entry M\[1, 1\] = 0 is <= 0"),
    Bad("check_mass dense with gershgorin", lambda o: problems.check_mass(np.eye(2), 2, method="gershgorin"),
        ValueError, r"method='gershgorin' checks sparse mass matrices; a dense mass is checked by method='cholesky'"),
    Bad("ElementMass reference of the wrong size", lambda o: problems.problem.ElementMass(
        dofs=np.zeros((2, 3), int), weights=np.ones(2), reference=np.eye(2), n=3), ValueError,
        r"ElementMass needs integer dofs \(E, k\), weights \(E,\) and a reference \(k, k\)"),
    Bad("ReductionSettings hjb repeats a rank", lambda o: workbench.ReductionSettings(
        ranks=(1,), hjb=((1, workbench.GridHJB(9)), (1, workbench.GridHJB(11)))), ValueError,
        r"hjb names a rank twice: ranks \[1, 1\]"),
]


def test_case_ids_are_unique():
    ids = [c.id for c in CASES]
    assert len(ids) == len(set(ids))


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_refused_clearly(case, o):
    if issubclass(case.error, Warning):
        with pytest.warns(case.error, match=case.match) as record:
            case.build(o)
        message = " ".join(str(w.message) for w in record if issubclass(w.category, case.error))
    else:
        with pytest.raises(case.error, match=case.match) as err:
            case.build(o)
        message = str(err.value)
    if case.absent is not None:
        assert case.absent not in message


def test_cache_refusals_leave_nothing_behind_and_nan_numbers_round_trip(o, tmp_path):
    cache = Cache(tmp_path, version="test")
    with pytest.raises(TypeError, match="dtype object"):
        cache.store({"case": 1}, {"x": 1.0}, {"a": np.array([None, 1])})
    with pytest.raises(ValueError, match="not finite"):
        cache.store({"tol": float("inf")}, {"x": 1.0})
    assert list(tmp_path.iterdir()) == []
    cache.store({"case": 2}, {"x": float("nan"), "y": [float("inf"), 1.0]})
    numbers = cache.load({"case": 2}).numbers
    assert np.isnan(numbers["x"]) and numbers["y"] == [float("inf"), 1.0]


def test_jobs_are_capped_at_the_cases(o):
    with pytest.warns(sweep.SweepWarning):
        assert sweep._plan(sweep.default_jobs() + 1000, 3, None) == 3



def test_polynomial_sizes_are_counted_without_building_the_index_set():
    # before: PolynomialSettings.size (a study's describe) built the multi-indices, and degree
    # 10^6 in dimension 3 was killed by the OS
    from hjb.polyspace import multi_indices

    for d, p, kind in [(1, 5, "total"), (3, 6, "total"), (4, 8, "hyperbolic"), (2, 10, "hyperbolic")]:
        assert hjb.PolynomialSettings(degree=p, index_set=kind).size(d) == multi_indices(d, p, kind).shape[0]
    assert workbench.PolynomialHJB(hjb.PolynomialSettings(degree=10**6)).describe(3) == \
        "total degree 1000000, K = 166667666668500001"
    with pytest.raises(ValueError, match=r"d=0 must be an int >= 1"):
        hjb.PolynomialSettings().size(0)

# ----- NaN in: NaN out, or a clear error ---------------------------------------------------------
def _nan_points(d: int, rng: np.random.Generator, N: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """Points in the unit box, half of them with NaN in one or more coordinates (every
    coordinate gets a NaN somewhere)."""
    X = rng.uniform(-0.9, 0.9, (N, d))
    bad = np.arange(N) % 2 == 1
    for k, i in enumerate(np.flatnonzero(bad)):
        X[i, k % d] = np.nan
        X[i, rng.random(d) < 0.3] = np.nan
    return X, bad


def _assert_nan_rows(out, bad, name):
    out = np.asarray(out, dtype=float).reshape(bad.size, -1)
    assert np.all(np.isnan(out[bad])), f"{name}: a NaN input gave {out[bad]}"
    assert np.all(np.isfinite(out[~bad])), name


@pytest.mark.parametrize("kind", ["cubic", "linear", "polynomial"])
@pytest.mark.parametrize("name", ["value", "gradient", "feedback"])
def test_hjb_evaluations_at_nan_points(o, kind, name):
    X, bad = _nan_points(2, np.random.default_rng(0))
    if kind == "polynomial":  # refuses the batch with a clear error
        with pytest.raises(ValueError, match="X contains NaN or inf; pass finite points"):
            getattr(o.poly, name)(X)
        np.asarray(getattr(o.poly, name)(X[~bad]))  # the finite rows alone work
        return
    _assert_nan_rows(getattr(o.solutions[kind], name)(X), bad, name)


@pytest.mark.parametrize("minimizer", ["set", "exact"])
def test_hjb_feedback_at_nan_states(o, minimizer):
    fb = HJBFeedback.from_solution(o.ad, o.basis, o.reduced, minimizer=minimizer)
    y = np.random.default_rng(1).uniform(-0.1, 0.1, o.ad.n)
    assert np.all(np.isfinite(fb(y)))
    for i in range(o.ad.n):
        with pytest.raises(ValueError, match=r"Y contains NaN or inf in 1 of 1 states"):
            fb(_with_nan(y, i))


@pytest.mark.parametrize("kind", ["cubic", "linear"])
def test_grid_feedback_at_infinite_points_is_nan(o, kind):
    # before: the point was clipped onto the box first, and inf got the corner's control
    sol = o.solutions[kind]
    X = np.array([[np.inf, 0.1], [0.2, -np.inf], [0.3, -0.2], [1e300, 0.0]])
    U = sol.feedback(X)
    assert np.isnan(U[:2]).all() and np.isfinite(U[2:]).all()
    with pytest.raises(ValueError, match=r"X\[0\]=\[inf, 0.1\] is not finite"):
        sol.feedback_index(X)


def test_polynomial_set_feedback_with_nan_values_is_nan(o):
    # before: argmin over NaN Hamiltonians returned the first control
    import dataclasses

    bad = dataclasses.replace(o.poly, coefficients=np.full_like(o.poly.coefficients, np.nan))
    assert np.isnan(bad.feedback(np.array([[0.3, -0.2], [0.0, 0.5]]))).all()
    assert np.isfinite(o.poly.feedback(np.array([[0.3, -0.2]]))).all()


def _problem_evaluations(p):
    return {
        "f": lambda Y, U: p.f(Y, U), "g": lambda Y, U: p.g(Y, U), "h": lambda Y, U: p.h(Y),
        "f_y": lambda Y, U: p.f_y(Y, U), "f_u": lambda Y, U: p.f_u(Y, U),
        "g_y": lambda Y, U: p.g_y(Y, U), "g_u": lambda Y, U: p.g_u(Y, U),
    }


@pytest.mark.parametrize("name", ["f", "g", "h", "f_y", "f_u", "g_y", "g_u"])
def test_problem_evaluations_at_nan_inputs(o, name):
    # The cost of advection_diffusion sees the state only through the output region: CasADi
    # alone would give a finite g (and finite rows of f) at a NaN elsewhere.
    p, fn = o.ad, _problem_evaluations(o.ad)[name]
    rng = np.random.default_rng(2)
    Y = rng.uniform(-0.2, 0.2, (p.n + 2, p.n))
    U = rng.uniform(-1, 1, (p.n + 2, 1))
    Y[np.arange(p.n), np.arange(p.n)] = np.nan  # NaN at each coordinate in turn
    U[p.n] = np.nan
    bad = np.arange(p.n + 2) < p.n + (name != "h")  # h takes no control
    _assert_nan_rows(fn(Y, U), bad, name)
    single = fn(Y[0], U[0])  # one point: NaN out as well
    assert np.all(np.isnan(single))


@pytest.fixture(scope="module")
def reduced_models(o):
    rd = problems.reaction_diffusion_2d(n=6, reaction="exp")
    models = {
        "polynomial": reduction.project(o.burgers, reduction.compute_basis(o.burgers, "BT", 2)),
        "deim": reduction.project(rd, reduction.compute_basis(rd, "BT", 2)),
        "casadi": reduction.project(o.ad, o.basis, structure="casadi"),
    }
    for kind, model in models.items():
        assert model.evaluation[0] == kind
    return models


@pytest.mark.parametrize("kind", ["polynomial", "deim", "casadi"])
@pytest.mark.parametrize("name", ["f", "g", "h"])
def test_reduced_model_evaluations_at_nan_inputs(reduced_models, kind, name):
    model = reduced_models[kind]
    X, bad = _nan_points(2, np.random.default_rng(3))
    U = np.random.default_rng(4).uniform(-1, 1, (X.shape[0], 1))
    if name != "h":
        U[0] = np.nan  # a NaN control alone
        bad = bad.copy()
        bad[0] = True
    out = model.h(X) if name == "h" else getattr(model, name)(X, U)
    _assert_nan_rows(out, bad, f"{kind} {name}")
    single = model.h(X[1]) if name == "h" else getattr(model, name)(X[1], U[1])
    assert np.all(np.isnan(single))


# ----- empty batches: empty results, not CasADi's "Degenerate map operation" -------------------
def test_empty_batches(o, reduced_models):
    p = o.ad
    Y, U = np.zeros((0, p.n)), np.zeros((0, 1))
    shapes = {
        "f": (p.f(Y, U), (0, p.n)), "f, one control": (p.f(Y, 0.0), (0, p.n)),
        "g": (p.g(Y, U), (0,)), "h": (p.h(Y), (0, p.p)), "f_y": (p.f_y(Y, U), (0, p.n, p.n)),
        "f_u": (p.f_u(Y, U), (0, p.n, 1)), "g_y": (p.g_y(Y, U), (0, p.n)), "g_u": (p.g_u(Y, U), (0, 1)),
        "HJBFeedback.values": (o.feedback.values(Y)[0], (0, 1)),
    }
    X = np.zeros((0, 2))
    for kind, model in reduced_models.items():
        shapes[f"{kind} f"] = (model.f(X, U), (0, 2))
        shapes[f"{kind} f, one control"] = (model.f(X, [0.0]), (0, 2))
        shapes[f"{kind} g"] = (model.g(X, U), (0,))
        shapes[f"{kind} h"] = (model.h(X), (0, model.problem.p))
    for sol_name, sol in (("grid", o.solutions["cubic"]), ("polynomial", o.poly)):
        for name, shape in (("value", (0,)), ("gradient", (0, 2)), ("feedback", (0, 1))):
            shapes[f"{sol_name} {name}"] = (getattr(sol, name)(X), shape)
    for label, (out, shape) in shapes.items():
        assert np.shape(out) == shape, label


# ----- the command line: usage errors exit 2 with one line, before computing --------------------
@pytest.mark.parametrize(
    "argv, match",
    [
        (["paper", "--jobs", "0"], r"--jobs 0: pass N >= 1 worker processes"),
        (["paper", "--jobs", "1", "--scheduler", "localhost:1"], r"with --scheduler the existing"),
        (["paper", "--jobs", "abc"], r"argument --jobs: invalid int value: 'abc'"),
        (["study", "no_such_module_xyz:build"], r"problem module 'no_such_module_xyz'"),
        (["study", ":"], r"':': pass MODULE_OR_FILE:FUNCTION with both parts"),
        (["study", "burgers", "--degree", "4"], r"--degree is the polynomial solver's; pass --solver polynomial "
                                                r"or drop --degree"),
        (["study", "burgers", "--scheduler", "notanaddress"], r"--scheduler 'notanaddress': pass the Dask "
                                                              r"scheduler's address HOST:PORT"),
    ],
)
def test_command_line_usage_errors(argv, match, tmp_path):
    out = subprocess.run([sys.executable, "-m", "workbench", *argv, "--out", str(tmp_path)],
                         capture_output=True, text=True, cwd=ROOT, timeout=120,
                         env={"PYTHONPATH": str(ROOT), "PATH": "/usr/bin:/bin"})
    assert out.returncode == 2, out.stderr
    last = out.stderr.strip().splitlines()[-1]
    assert re.search(match, last) and last.startswith("python -m workbench"), out.stderr
    assert list(tmp_path.iterdir()) == []  # nothing computed or written
