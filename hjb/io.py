"""Saving and loading HJB solutions: one ``.npz`` file with a JSON header, no pickle.

:func:`save` writes every field of an :class:`~hjb.HJBSolution` or a
:class:`~hjb.PolynomialSolution` (values, policy, grid or polynomial space, controls, what
the solve did: status, iterations, residuals, timings, message, settings) except the
callables ``f`` and ``g``, which cannot be stored. A loaded solution's ``value`` and
``gradient`` reproduce the original's numbers exactly without them; ``feedback`` needs
them: pass them to :func:`load` (``hjb.load(path, f=model.f, g=model.g)``), else it raises
an error that says so. ``pickle`` uses the same serialization (``__reduce__``) and keeps
``f`` and ``g`` (they must pickle themselves: a ``reduction.ReducedModel``'s ``f`` and
``g`` do, a lambda does not under the standard pickle).

The container (a JSON header plus named arrays in an ``.npz``) has the layout of
``problems.io``'s, written here again because ``hjb`` imports nothing of the other stages.
"""

from __future__ import annotations

import dataclasses
import importlib
import json
import os
import tempfile
import zipfile
from pathlib import Path
from typing import Any, Callable

import numpy as np

from .polynomial import PolynomialSolution
from .result import HJBSolution

__all__ = ["save", "load", "MissingDynamics", "FORMAT_VERSION"]

#: Version of the container layout (the same as ``problems.io.FORMAT_VERSION``).
FORMAT_VERSION = 2
_FORMAT = "hjbmor"
_KINDS = {"HJBSolution": HJBSolution, "PolynomialSolution": PolynomialSolution}
_CALLABLES = ("f", "g")


class MissingDynamics:
    """Stands in for ``f`` or ``g`` of a solution loaded without them; calling it raises.

    Attributes
    ----------
    name : str
        ``'f'`` or ``'g'``.
    source : str
        Where the solution was loaded from.
    """

    def __init__(self, name: str, source: str):
        self.name = name
        self.source = source

    def __call__(self, *args: Any) -> np.ndarray:
        raise ValueError(
            f"this solution was loaded from {self.source} without f and g, and feedback needs "
            f"them (here {self.name}): pass the callables of the solve, e.g. "
            f"hjb.load(path, f=model.f, g=model.g) for a reduction.ReducedModel, or "
            f"dataclasses.replace(solution, f=f, g=g)"
        )

    def __repr__(self) -> str:
        return f"MissingDynamics({self.name!r}, not stored in {self.source})"


# -- the container (same layout as problems.io) ---------------------------------------------
def _write(path: str | os.PathLike, kind: str, meta: dict, arrays: dict[str, np.ndarray]) -> Path:
    path = Path(path)
    text = json.dumps({"format": _FORMAT, "version": FORMAT_VERSION, "kind": kind, "meta": meta},
                      allow_nan=False)
    if not path.parent.is_dir():
        raise FileNotFoundError(f"path={str(path)!r}: directory {str(path.parent)!r} does not exist")
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            np.savez(fh, __header__=np.array(text), **arrays)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def _read(path: str | os.PathLike) -> tuple[str, dict, dict[str, np.ndarray]]:
    path = Path(path)
    kind = " or ".join(_KINDS)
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
    if header.get("format") != _FORMAT or header.get("version") != FORMAT_VERSION:
        raise ValueError(
            f"path={str(path)!r} has format {header.get('format')!r} version "
            f"{header.get('version')!r}; this code reads {_FORMAT!r} versions [{FORMAT_VERSION}]"
        )
    if header.get("kind") not in _KINDS:
        raise ValueError(f"path={str(path)!r} holds a {header.get('kind')}, not a {kind}")
    return header["kind"], header.get("meta", {}), arrays


# -- fields: JSON for ints, strings, bools, None; arrays for floats and ndarrays --------------
def _encode(value: Any, key: str, arrays: dict[str, np.ndarray]) -> Any:
    if value is None or isinstance(value, bool | str):
        return value
    if isinstance(value, np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):  # an array: exact, and NaN/inf allowed
        arrays[key] = np.float64(value)
        return {"float": key}
    if isinstance(value, np.ndarray):
        if value.dtype == object:
            raise TypeError(f"cannot save the field {key!r}: object arrays are not supported")
        arrays[key] = value
        return {"array": key, "writeable": bool(value.flags.writeable)}
    if isinstance(value, tuple | list):
        items = [_encode(v, f"{key}.{i}", arrays) for i, v in enumerate(value)]
        return {"tuple": items} if isinstance(value, tuple) else items
    cls = type(value)
    if dataclasses.is_dataclass(value) and cls.__module__.split(".")[0] == "hjb":
        fields = {f.name: _encode(getattr(value, f.name), f"{key}.{f.name}", arrays)
                  for f in dataclasses.fields(value)}
        return {"dataclass": f"{cls.__module__}:{cls.__qualname__}", "fields": fields}
    raise TypeError(
        f"cannot save the field {key!r} of type {cls.__name__}: only numbers, strings, "
        "arrays, tuples and hjb dataclasses are supported"
    )


def _construct(cls: type, fields: dict[str, Any]) -> Any:
    init = {f.name for f in dataclasses.fields(cls) if f.init}
    obj = cls(**{k: v for k, v in fields.items() if k in init})
    for k, v in fields.items():
        if k not in init:
            object.__setattr__(obj, k, v)
    return obj


def _decode(value: Any, arrays: dict[str, np.ndarray]) -> Any:
    if isinstance(value, list):
        return [_decode(v, arrays) for v in value]
    if not isinstance(value, dict):
        return value
    if "float" in value:
        return float(arrays[value["float"]])
    if "array" in value:
        a = arrays[value["array"]]
        if value["writeable"] and not a.flags.writeable:
            a = a.copy()  # e.g. unpickled from a read-only buffer
        a.setflags(write=value["writeable"])
        return a
    if "tuple" in value:
        return tuple(_decode(v, arrays) for v in value["tuple"])
    module, name = value["dataclass"].split(":")
    if module.split(".")[0] != "hjb":
        raise ValueError(f"the stored class {value['dataclass']!r} is not part of hjb")
    cls = getattr(importlib.import_module(module), name)
    return _construct(cls, {k: _decode(v, arrays) for k, v in value["fields"].items()})


def _state(solution: HJBSolution | PolynomialSolution) -> tuple[str, dict, dict[str, np.ndarray]]:
    if type(solution) not in _KINDS.values():
        raise TypeError(
            f"solution must be an hjb.HJBSolution or hjb.PolynomialSolution, got "
            f"{type(solution).__name__}"
        )
    arrays: dict[str, np.ndarray] = {}
    fields = {f.name: _encode(getattr(solution, f.name), f.name, arrays)
              for f in dataclasses.fields(solution) if f.name not in _CALLABLES}
    return type(solution).__name__, {"fields": fields}, arrays


def _restore(kind: str, meta: dict, arrays: dict[str, np.ndarray], f: Callable,
             g: Callable) -> HJBSolution | PolynomialSolution:
    fields = {k: _decode(v, arrays) for k, v in meta["fields"].items()}
    return _construct(_KINDS[kind], dict(fields, f=f, g=g))


def reduce_solution(solution: HJBSolution | PolynomialSolution) -> tuple:
    """``__reduce__`` of the solutions: the state of :func:`save` plus ``f`` and ``g``."""
    kind, meta, arrays = _state(solution)
    return _restore, (kind, meta, arrays, solution.f, solution.g)


def save(solution: HJBSolution | PolynomialSolution, path: str | os.PathLike) -> Path:
    """Save a solution to ``path`` (an ``.npz`` file with a JSON header); returns the path.

    Everything but ``f`` and ``g`` is stored; see :func:`load`.

    Parameters
    ----------
    solution : HJBSolution or PolynomialSolution
    path : str or PathLike
        Written as given (``.npz`` is the convention), atomically.

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import numpy as np, hjb, tempfile, os
    >>> f = lambda X, U: -X + U
    >>> g = lambda X, U: X[:, 0] ** 2 + U[:, 0] ** 2
    >>> sol = hjb.solve(f, g, hjb.Grid.uniform([-1], [1], [21]), np.linspace(-1, 1, 21),
    ...                 discount=1.0, progress=False)
    >>> path = hjb.save(sol, os.path.join(tempfile.mkdtemp(), "sol.npz"))
    >>> again = hjb.load(path, f=f, g=g)
    >>> X = np.array([[0.3], [-0.7]])
    >>> bool((again.value(X) == sol.value(X)).all() and (again.feedback(X) == sol.feedback(X)).all())
    True
    """
    kind, meta, arrays = _state(solution)
    return _write(path, kind, meta, arrays)


def load(path: str | os.PathLike, *, f: Callable | None = None,
         g: Callable | None = None) -> HJBSolution | PolynomialSolution:
    """Load a solution saved by :func:`save`.

    Parameters
    ----------
    path : str or PathLike
    f, g : callable, optional
        The dynamics and running cost of the solve (for a reduced model ``model.f`` and
        ``model.g``), needed by ``feedback`` only. Without them, ``feedback`` raises a
        ``ValueError`` that says to pass them; ``value`` and ``gradient`` work.

    Returns
    -------
    HJBSolution or PolynomialSolution
        The kind stored; every field equal to the original's.

    Raises
    ------
    FileNotFoundError
        No file at ``path``.
    ValueError
        Not a saved solution (another kind, another version, a truncated or damaged file).
    TypeError
        Only one of ``f`` and ``g``, or one that is not callable.
    """
    if (f is None) != (g is None):
        raise TypeError("pass both f and g (the callables of the solve) or neither")
    for name, fn in (("f", f), ("g", g)):
        if fn is not None and not callable(fn):
            raise TypeError(f"{name} must be callable, got {type(fn).__name__}")
    kind, meta, arrays = _read(path)
    source = repr(str(path))
    if f is None:
        f, g = MissingDynamics("f", source), MissingDynamics("g", source)
    try:
        return _restore(kind, meta, arrays, f, g)
    except (KeyError, TypeError, AttributeError, ImportError) as exc:
        raise ValueError(
            f"path={str(path)!r}: the saved {kind} does not match this code "
            f"({type(exc).__name__}: {exc}); save it again"
        ) from None
