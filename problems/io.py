"""Saving and loading problems: one ``.npz`` file with a JSON header.

A :class:`~problems.Problem` holds CasADi expressions, which do not pickle on their own;
:func:`save` writes them as one serialized :class:`casadi.Function` ``(state, control) ->
(rhs, cost, output)`` (CasADi's own format, zlib-compressed), the arrays (control bounds, set
point, initial states, and a mass matrix in CSC form if the problem has one) as NumPy
arrays and the rest (name, discount, mesh) as JSON.
:func:`load` rebuilds the problem from fresh symbols of the same kind (SX or MX), so every
function of the loaded problem returns the same numbers as the original's. The file is read
without pickle. ``pickle.dumps(problem)`` goes through the same serialization
(``Problem.__reduce__``), so problems can be sent to Dask workers and ``multiprocessing``.

The container itself (a JSON header plus named arrays) is :mod:`problems.container`, the one
serializer that :func:`reduction.save` and :func:`hjb.save` use too.
:func:`content_digest` (in :mod:`problems.container`) of a problem's state is its
fingerprint in a study's cache key.
"""

from __future__ import annotations

import dataclasses
import os
import zlib
from pathlib import Path
from typing import Any, Callable

import casadi as ca
import numpy as np
import scipy.sparse

from .container import read_container, write_container
from .fd import Boundary, Mesh1D, Mesh2D
from .safeload import RefusedFunction, deserialize_function
from .parametric import Parameter
from .problem import Problem

__all__ = ["save", "load", "problem_state", "problem_from_state", "encode_function",
           "decode_function", "mesh_to_json", "mesh_from_json"]

_MESHES = {"Mesh1D": Mesh1D, "Mesh2D": Mesh2D}


def encode_function(fn: ca.Function) -> np.ndarray:
    """A :class:`casadi.Function` as a uint8 array (its serialization, zlib-compressed)."""
    return np.frombuffer(zlib.compress(fn.serialize().encode("ascii"), 1), dtype=np.uint8)


def decode_function(data: np.ndarray, what: str = "function") -> ca.Function:
    """Inverse of :func:`encode_function` (also reads version 1's text arrays).

    Only plain SX/MX function serializations are deserialized: the stream is read first by
    :func:`problems.safeload.check_function`, which refuses any External, jit, plugin or
    unknown node by name before CasADi sees it (loading a file never loads code).
    """
    if not isinstance(data, np.ndarray) or data.dtype.kind not in "Uu" or data.ndim > 1:
        raise ValueError(f"the stored CasADi {what} is not a uint8 or text array "
                         f"(got {getattr(data, 'dtype', type(data).__name__)}); save it again")
    try:
        text = str(data) if data.dtype.kind == "U" else zlib.decompress(data.tobytes()).decode("ascii")
    except (zlib.error, UnicodeDecodeError) as exc:
        raise ValueError(f"the stored CasADi {what} is damaged ({type(exc).__name__}); save it again") from None
    try:
        return deserialize_function(text)
    except RefusedFunction as exc:
        raise RefusedFunction(f"the stored CasADi {what} is refused, not loaded: {exc}") from None
    except RuntimeError as exc:
        raise ValueError(f"the stored CasADi {what} is damaged ({type(exc).__name__}); save it again") from None


def mesh_to_json(mesh: Any) -> dict | None:
    """A shipped mesh (``Mesh1D``, ``Mesh2D``, ``problems.fem.FESpace``) as JSON, None for no
    mesh."""
    if mesh is None:
        return None
    if type(mesh).__name__ == "FESpace":
        from .fem import FESpace

        if isinstance(mesh, FESpace):
            fields = {k: getattr(mesh, k) for k in ("domain", "refine", "element", "boundary")}
            if mesh.alpha is not None or mesh.parts or mesh.file is not None:  # older files: without
                fields.update(alpha=mesh.alpha, file=mesh.file,
                              parts=[_part_to_json(q) for q in mesh.parts])
            if mesh.cells is not None:
                fields["cells"] = mesh.cells
            return {"type": "FESpace", "fields": fields}
    if type(mesh).__name__ not in _MESHES or not isinstance(mesh, tuple(_MESHES.values())):
        raise TypeError(
            f"cannot save the problem's mesh of type {type(mesh).__name__}: only "
            f"{sorted(_MESHES)} and problems.fem.FESpace are supported; use dataclasses.replace(problem, mesh=None)"
        )
    return {"type": type(mesh).__name__, "fields": dataclasses.asdict(mesh)}


def _part_to_json(part: Any) -> dict:
    if callable(part.region):
        raise TypeError(f"cannot save the FESpace's boundary part {part.name!r}: its region is a "
                        "callable; give it a box region or use dataclasses.replace(problem, mesh=None)")
    return {"name": part.name, "region": [list(r) for r in part.region], "condition": part.condition,
            "alpha": part.alpha}


def mesh_from_json(data: dict | None) -> Any:
    """Inverse of :func:`mesh_to_json`."""
    if data is None:
        return None
    try:
        if data["type"] not in (*_MESHES, "FESpace"):
            raise ValueError(f"the type is not one of {[*_MESHES, 'FESpace']}")
        fields = dict(data["fields"])
        if data["type"] == "FESpace":
            from .fem import BoundaryPart, FESpace

            if "parts" in fields:
                fields["parts"] = tuple(BoundaryPart(**dict(q, region=tuple(map(tuple, q["region"]))))
                                        for q in fields["parts"])
            return FESpace(**fields)
        if data["type"] == "Mesh1D":
            fields["left"] = Boundary(**fields["left"])
            fields["right"] = Boundary(**fields["right"])
        else:
            fields["boundaries"] = tuple(Boundary(**b) for b in fields["boundaries"])
            for key in ("x_interval", "y_interval", "shape"):
                fields[key] = tuple(fields[key])
        return _MESHES[data["type"]](**fields)
    except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
        kind = data.get("type") if isinstance(data, dict) else type(data).__name__
        raise ValueError(f"the stored mesh ({kind!r}) is damaged ({type(exc).__name__}: {exc}); "
                         "save it again") from None


def problem_state(problem: Problem, *, mesh: bool = False) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``(meta, arrays)`` of a problem (see :func:`problem_from_state`): the file's content.

    ``mesh=True`` puts the mesh (a :class:`Mesh1D` or :class:`Mesh2D`, or None) in
    ``meta['mesh']`` as JSON (``TypeError`` for another type); without it the mesh is left
    out (pickling passes the mesh object itself).
    """
    if not isinstance(problem, Problem):
        raise TypeError(f"problem must be a problems.Problem, got {type(problem).__name__}")
    output = problem.output if problem.output is not None else type(problem.state)(0, 1)
    params = [p.symbol for p in problem.parameters]
    fn = ca.Function("problem", [problem.state, problem.control, *params],
                     [problem.rhs, problem.cost, output],
                     ["y", "u", *[f"p_{p.name}" for p in problem.parameters]], ["f", "g", "h"])
    lo, hi = problem.control_bounds
    ys, us = problem.set_point
    names = list(problem.initial_states)
    meta = {
        "name": problem.name, "discount": problem.discount, "symbols": type(problem.state).__name__,
        "has_output": problem.output is not None, "initial_states": names,
    }
    if problem.parameters:  # absent for problems without parameters (files as before)
        meta["parameters"] = [{"name": p.name, "default": p.default, "bounds": list(p.bounds)}
                              for p in problem.parameters]
    arrays = {
        "casadi": encode_function(fn), "control_lo": lo, "control_hi": hi,
        "set_point_y": ys, "set_point_u": us,
    }
    arrays.update({f"x0_{i}": problem.initial_states[k] for i, k in enumerate(names)})
    if problem.mass is not None:  # absent without a mass matrix (files as before)
        arrays.update(_mass_arrays(problem.mass))
        meta["mass"] = "sparse" if scipy.sparse.issparse(problem.mass) else "dense"
    if mesh:
        meta["mesh"] = mesh_to_json(problem.mesh)
    return meta, arrays


def problem_from_state(meta: dict[str, Any], arrays: dict[str, np.ndarray], mesh: Any = None) -> Problem:
    """The problem of :func:`problem_state`; its functions give the original's numbers.

    ``mesh``: the problem's mesh; default the one in ``meta['mesh']`` (if any).
    """
    if mesh is None:
        mesh = mesh_from_json(meta.get("mesh"))
    try:
        fn = decode_function(arrays["casadi"], "expressions of the problem")
        symbols = fn.sx_in() if meta["symbols"] == "SX" else fn.mx_in()
        rhs, cost, output = fn(*symbols)
        parameters = tuple(
            Parameter(d["name"], symbols[2 + i], d["default"], tuple(d["bounds"]))
            for i, d in enumerate(meta.get("parameters", []))
        )
        return Problem(
            state=symbols[0], control=symbols[1], rhs=rhs, cost=cost,
            output=output if meta["has_output"] else None, discount=meta["discount"],
            control_bounds=(arrays["control_lo"], arrays["control_hi"]),
            set_point=(arrays["set_point_y"], arrays["set_point_u"]), name=meta["name"],
            mesh=mesh,
            initial_states={k: arrays[f"x0_{i}"] for i, k in enumerate(meta["initial_states"])},
            parameters=parameters, mass=_mass_from_arrays(meta.get("mass"), arrays),
        )
    except KeyError as exc:
        raise ValueError(f"the stored problem lacks the entry {exc}; save it again") from None


def _mass_arrays(M: Any) -> dict[str, np.ndarray]:
    """The mass matrix as arrays: CSC data, indices and pointers (sparse) or the matrix."""
    if not scipy.sparse.issparse(M):
        return {"mass": np.asarray(M, dtype=float)}
    M = scipy.sparse.csc_array(M)
    return {"mass_data": np.asarray(M.data, dtype=float),
            "mass_indices": np.asarray(M.indices, dtype=np.int64),
            "mass_indptr": np.asarray(M.indptr, dtype=np.int64)}


def _mass_from_arrays(kind: Any, arrays: dict[str, np.ndarray]) -> Any:
    """Inverse of :func:`_mass_arrays` (None without a stored mass matrix)."""
    if kind is None:
        return None
    if kind == "dense":
        return arrays["mass"]
    if kind != "sparse":
        raise ValueError(f"the stored mass matrix has the unknown kind {kind!r}; save it again")
    n = arrays["set_point_y"].size
    try:
        return scipy.sparse.csc_array(
            (arrays["mass_data"], arrays["mass_indices"], arrays["mass_indptr"]), shape=(n, n))
    except (ValueError, TypeError) as exc:
        raise ValueError(f"the stored mass matrix is damaged ({exc}); save it again") from None


def _restore_problem(meta: dict[str, Any], arrays: dict[str, np.ndarray], mesh: Any) -> Problem:
    return problem_from_state(meta, arrays, mesh)


def reduce_problem(problem: Problem) -> tuple:
    """``Problem.__reduce__``: pickle the serialized expressions, the arrays and the mesh."""
    meta, arrays = problem_state(problem)
    return _restore_problem, (meta, arrays, problem.mesh)


def save(problem: Problem, path: str | os.PathLike) -> Path:
    """Save a problem to ``path`` (an ``.npz`` file with a JSON header).

    Parameters
    ----------
    problem : Problem
    path : str or PathLike

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import problems, tempfile, os
    >>> p = problems.burgers(n=11)
    >>> f = os.path.join(tempfile.mkdtemp(), "burgers.npz")
    >>> q = problems.load(problems.save(p, f))
    >>> bool((q.f(p.initial_states["x02"], [1.0]) == p.f(p.initial_states["x02"], [1.0])).all())
    True
    """
    return write_container(path, "Problem", *problem_state(problem, mesh=True))


def load(path: str | os.PathLike) -> Problem:
    """Load a problem saved by :func:`save`; its functions give the original's numbers.

    Raises
    ------
    FileNotFoundError
        No file at ``path``.
    ValueError
        Not a saved problem (another kind, another version, a truncated or damaged file).
    """
    _, _, meta, arrays = read_container(path, "Problem")
    try:
        return problem_from_state(meta, arrays)
    except (ValueError, TypeError, AttributeError, IndexError) as exc:
        kind = type(exc) if isinstance(exc, ValueError) else ValueError
        raise kind(f"path={str(path)!r}: {exc}" if isinstance(exc, ValueError) else
                   f"path={str(path)!r}: the stored problem is damaged ({type(exc).__name__}: "
                   f"{exc}); save it again") from None
