"""Saving and loading problems: one ``.npz`` file with a JSON header.

A :class:`~problems.Problem` holds CasADi expressions, which do not pickle on their own;
:func:`save` writes them as one serialized :class:`casadi.Function` ``(state, control) ->
(rhs, cost, output)`` (CasADi's own format, zlib-compressed), the arrays (control bounds, set
point, initial states) as NumPy arrays and the rest (name, discount, mesh) as JSON.
:func:`load` rebuilds the problem from fresh symbols of the same kind (SX or MX), so every
function of the loaded problem returns the same numbers as the original's. The file is read
without pickle. ``pickle.dumps(problem)`` goes through the same serialization
(``Problem.__reduce__``), so problems can be sent to Dask workers and ``multiprocessing``.

:func:`write_container` / :func:`read_container` are the container itself (a JSON header
plus named arrays), shared by :func:`reduction.save`; ``hjb.io`` writes the same layout.
"""

from __future__ import annotations

import dataclasses
import json
import os
import stat
import tempfile
import zipfile
import zlib
from pathlib import Path
from typing import Any, Callable

import casadi as ca
import numpy as np

from .fd import Boundary, Mesh1D, Mesh2D
from .safeload import RefusedFunction, deserialize_function
from .parametric import Parameter
from .problem import Problem

__all__ = ["save", "load", "write_container", "read_container", "FORMAT_VERSION", "problem_state",
           "problem_from_state", "encode_function", "decode_function", "prefixed", "unprefixed",
           "replace_file", "replace_text", "write_target"]

#: Version of the container layout; :func:`read_container` refuses versions it cannot read.
#: Version 2 stores the CasADi function as zlib-compressed bytes (version 1: as text).
FORMAT_VERSION = 2
_READABLE = (1, 2)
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
    replace_file(path, lambda fh: np.savez(fh, __header__=np.array(text),
                                           **{k: np.asarray(v) for k, v in arrays.items()}))
    return path


_KINDS_OF_FILES = ((stat.S_ISDIR, "a directory"), (stat.S_ISCHR, "a character device"),
                   (stat.S_ISBLK, "a block device"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                   (stat.S_ISSOCK, "a socket"))


def write_target(path: str | os.PathLike) -> Path:
    """The regular file a write to ``path`` replaces: ``path``, or a symlink's final target.

    Raises
    ------
    FileNotFoundError
        The directory of the target does not exist.
    ValueError
        The target exists and is not a regular file (a directory, device, FIFO or socket):
        replacing it would destroy it.
    """
    path = Path(path)
    target = Path(os.path.realpath(path)) if path.is_symlink() else path
    try:
        mode = os.stat(target).st_mode
    except FileNotFoundError:
        mode = None
    for test, kind in _KINDS_OF_FILES:
        if mode is not None and test(mode):
            via = f" (the target of the symlink {str(path)!r})" if target != path else ""
            raise ValueError(f"path={str(target)!r}{via} is {kind}, not a regular file; a save "
                             "would replace it; pass the path of a regular file")
    if not target.parent.is_dir():
        raise FileNotFoundError(f"path={str(path)!r}: directory {str(target.parent)!r} does not exist")
    return target


def replace_file(path: str | os.PathLike, write: Callable[[Any], Any], *,
                 prefix: str | None = None) -> Path:
    """Write ``path`` atomically: ``write(fh)`` into a temporary file beside the target, flush
    and fsync, then rename it over the target (see :func:`write_target`: through a symlink,
    never over a non-regular file). On any error (a full disk, an interrupt) the temporary
    file is removed and the old content of ``path`` is untouched; the error propagates.

    Returns the path written (the symlink's target for a symlink). ``prefix``: of the
    temporary file's name (default ``.<name>.``).
    """
    target = write_target(path)
    fd, tmp = tempfile.mkstemp(dir=target.parent, prefix=prefix or f".{target.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            fh.flush()
            os.fsync(fh.fileno())
        if target.exists():
            os.chmod(tmp, stat.S_IMODE(os.stat(target).st_mode))
        os.replace(tmp, target)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return target


def replace_text(path: str | os.PathLike, text: str) -> Path:
    """:func:`replace_file` with ``text`` (UTF-8)."""
    data = text.encode("utf-8")
    return replace_file(path, lambda fh: fh.write(data))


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
    if not path.is_file():
        raise FileNotFoundError(f"path={str(path)!r}: no such file (a saved {kind} was expected)")
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(
            f"path={str(path)!r} is not a saved {kind}, or the file is truncated or damaged "
            f"({type(exc).__name__}: {exc}); save it again"
        ) from None
    try:
        header = json.loads(str(arrays.pop("__header__")))
        if not isinstance(header, dict):
            raise ValueError
    except (KeyError, ValueError):
        raise ValueError(f"path={str(path)!r} is not a saved {kind}: no hjbmor header") from None
    if header.get("format") != _FORMAT or header.get("version") not in _READABLE:
        raise ValueError(
            f"path={str(path)!r} has format {header.get('format')!r} version "
            f"{header.get('version')!r}; this code reads {_FORMAT!r} versions {list(_READABLE)}"
        )
    if header.get("kind") not in kinds:
        raise ValueError(f"path={str(path)!r} holds a {header.get('kind')}, not a {kind}")
    return header["kind"], header.get("meta", {}), arrays


def prefixed(prefix: str, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The arrays under keys ``prefix + key`` (to nest one object's arrays in another's)."""
    return {prefix + k: v for k, v in arrays.items()}


def unprefixed(prefix: str, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The arrays whose keys start with ``prefix``, without it (inverse of :func:`prefixed`)."""
    return {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}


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
    try:
        fields = dict(data["fields"])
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


def problem_state(problem: Problem) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``(meta, arrays)`` of a problem without its mesh (see :func:`problem_from_state`)."""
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
    return meta, arrays


def problem_from_state(meta: dict[str, Any], arrays: dict[str, np.ndarray], mesh: Any = None) -> Problem:
    """The problem of :func:`problem_state`; its functions give the original's numbers."""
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
            parameters=parameters,
        )
    except KeyError as exc:
        raise ValueError(f"the stored problem lacks the entry {exc}; save it again") from None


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
    meta, arrays = problem_state(problem)
    meta["mesh"] = _mesh_to_json(problem.mesh)
    return write_container(path, "Problem", meta, arrays)


def load(path: str | os.PathLike) -> Problem:
    """Load a problem saved by :func:`save`; its functions give the original's numbers.

    Raises
    ------
    FileNotFoundError
        No file at ``path``.
    ValueError
        Not a saved problem (another kind, another version, a truncated or damaged file).
    """
    _, meta, arrays = read_container(path, "Problem")
    try:
        return problem_from_state(meta, arrays, _mesh_from_json(meta.get("mesh")))
    except (ValueError, TypeError, AttributeError, IndexError) as exc:
        kind = type(exc) if isinstance(exc, ValueError) else ValueError
        raise kind(f"path={str(path)!r}: {exc}" if isinstance(exc, ValueError) else
                   f"path={str(path)!r}: the stored problem is damaged ({type(exc).__name__}: "
                   f"{exc}); save it again") from None
