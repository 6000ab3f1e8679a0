"""Saving and loading problems: one ``.npz`` file with a JSON header.

A :class:`~problems.Problem` holds CasADi expressions, which do not pickle; :func:`save`
writes them as one serialized :class:`casadi.Function` ``(state, control) -> (rhs, cost,
output)`` (CasADi's own text format), the arrays (control bounds, set point, initial states)
as NumPy arrays and the rest (name, discount, mesh) as JSON. :func:`load` rebuilds the
problem from fresh symbols of the same kind (SX or MX), so every function of the loaded
problem returns the same numbers as the original's. The file is read without pickle.

:func:`write_container` / :func:`read_container` are the container itself (a JSON header
plus named arrays), shared by :func:`reduction.save`.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .fd import Boundary, Mesh1D, Mesh2D
from .problem import Problem

__all__ = ["save", "load", "write_container", "read_container", "FORMAT_VERSION"]

#: Version of the container layout; :func:`read_container` refuses other versions.
FORMAT_VERSION = 1
_FORMAT = "hjbmor"
_MESHES = {"Mesh1D": Mesh1D, "Mesh2D": Mesh2D}


def write_container(path: str | os.PathLike, kind: str, meta: dict[str, Any],
                    arrays: dict[str, np.ndarray]) -> Path:
    """Write ``meta`` (JSON) and ``arrays`` to ``path`` atomically; returns the path.

    Parameters
    ----------
    path : str or PathLike
        Written as given (no suffix is added; ``.npz`` is the convention).
    kind : str
        What the file holds (``'Problem'``, ``'Basis'``, ...), checked on reading.
    meta : dict
        JSON-serializable header (finite floats, strings, lists, dicts).
    arrays : dict of str to ndarray
        Numeric arrays (no object arrays).
    """
    path = Path(path)
    header = {"format": _FORMAT, "version": FORMAT_VERSION, "kind": kind, "meta": meta}
    try:
        text = json.dumps(header, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"cannot save this {kind}: its header is not JSON ({exc})") from None
    for key, a in arrays.items():
        if np.asarray(a).dtype == object:
            raise TypeError(f"cannot save array {key!r} of this {kind}: object arrays are not supported")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"path={str(path)!r}: directory {str(path.parent)!r} does not exist")
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, __header__=np.array(text), **{k: np.asarray(v) for k, v in arrays.items()})
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def read_container(
    path: str | os.PathLike, kind: str | tuple[str, ...]
) -> tuple[str, dict[str, Any], dict[str, np.ndarray]]:
    """Read a file written by :func:`write_container`; returns ``(kind, meta, arrays)``.

    ``kind`` is the kind expected, or a tuple of accepted kinds.

    Raises
    ------
    ValueError
        The file is not such a container, has another version, or holds another kind.
    """
    path = Path(path)
    kinds = (kind,) if isinstance(kind, str) else tuple(kind)
    kind = " or ".join(kinds)
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError) as exc:
        if isinstance(exc, FileNotFoundError):
            raise
        raise ValueError(f"path={str(path)!r} is not a saved {kind} ({exc})") from None
    try:
        header = json.loads(str(arrays.pop("__header__")))
    except (KeyError, json.JSONDecodeError):
        raise ValueError(f"path={str(path)!r} is not a saved {kind}: no hjbmor header") from None
    if header.get("format") != _FORMAT or header.get("version") != FORMAT_VERSION:
        raise ValueError(
            f"path={str(path)!r} has format {header.get('format')!r} version "
            f"{header.get('version')!r}; this code reads {_FORMAT!r} version {FORMAT_VERSION}"
        )
    if header.get("kind") not in kinds:
        raise ValueError(f"path={str(path)!r} holds a {header.get('kind')}, not a {kind}")
    return header["kind"], header["meta"], arrays


def _mesh_to_json(mesh: Any) -> dict | None:
    if mesh is None:
        return None
    if type(mesh).__name__ not in _MESHES or not isinstance(mesh, tuple(_MESHES.values())):
        raise TypeError(
            f"cannot save the problem's mesh of type {type(mesh).__name__}: only "
            f"{sorted(_MESHES)} are supported; use dataclasses.replace(problem, mesh=None)"
        )
    return {"type": type(mesh).__name__, "fields": dataclasses.asdict(mesh)}


def _mesh_from_json(data: dict | None) -> Any:
    if data is None:
        return None
    fields = dict(data["fields"])
    if data["type"] == "Mesh1D":
        fields["left"] = Boundary(**fields["left"])
        fields["right"] = Boundary(**fields["right"])
    else:
        fields["boundaries"] = tuple(Boundary(**b) for b in fields["boundaries"])
        for key in ("x_interval", "y_interval", "shape"):
            fields[key] = tuple(fields[key])
    return _MESHES[data["type"]](**fields)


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
    if not isinstance(problem, Problem):
        raise TypeError(f"problem must be a problems.Problem, got {type(problem).__name__}")
    output = problem.output if problem.output is not None else type(problem.state)(0, 1)
    fn = ca.Function("problem", [problem.state, problem.control],
                     [problem.rhs, problem.cost, output], ["y", "u"], ["f", "g", "h"])
    lo, hi = problem.control_bounds
    ys, us = problem.set_point
    names = list(problem.initial_states)
    meta = {
        "name": problem.name, "discount": problem.discount, "symbols": type(problem.state).__name__,
        "has_output": problem.output is not None, "mesh": _mesh_to_json(problem.mesh),
        "initial_states": names,
    }
    arrays = {
        "casadi": np.array(fn.serialize()), "control_lo": lo, "control_hi": hi,
        "set_point_y": ys, "set_point_u": us,
    }
    arrays.update({f"x0_{i}": problem.initial_states[k] for i, k in enumerate(names)})
    return write_container(path, "Problem", meta, arrays)


def load(path: str | os.PathLike) -> Problem:
    """Load a problem saved by :func:`save`; its functions give the original's numbers."""
    _, meta, arrays = read_container(path, "Problem")
    fn = ca.Function.deserialize(str(arrays["casadi"]))
    symbols = fn.sx_in() if meta["symbols"] == "SX" else fn.mx_in()
    rhs, cost, output = fn(*symbols)
    return Problem(
        state=symbols[0], control=symbols[1], rhs=rhs, cost=cost,
        output=output if meta["has_output"] else None, discount=meta["discount"],
        control_bounds=(arrays["control_lo"], arrays["control_hi"]),
        set_point=(arrays["set_point_y"], arrays["set_point_u"]), name=meta["name"],
        mesh=_mesh_from_json(meta["mesh"]),
        initial_states={k: arrays[f"x0_{i}"] for i, k in enumerate(meta["initial_states"])},
    )
