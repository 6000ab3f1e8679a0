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

The container (a JSON header plus named arrays in an ``.npz``) is
:mod:`problems.container`, the project's one serializer (NumPy only). Files of format
version 2 (before the solutions carried their settings) load too: their settings are
rebuilt from the fields they stored.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any, Callable

import numpy as np

from problems.container import read_container, write_container

from .grid import Grid
from .polynomial import PolynomialSolution
from .polyspace import PolynomialSpace
from .result import GridDetails, HJBSolution, Timings
from .settings import GridSettings, PolynomialSettings

__all__ = ["save", "load", "MissingDynamics"]

_KINDS = {"HJBSolution": HJBSolution, "PolynomialSolution": PolynomialSolution}
_CALLABLES = ("f", "g")
#: The only classes a file may name (nothing else is imported or constructed on load).
_CLASSES = {f"{c.__module__}:{c.__qualname__}": c
            for c in (Grid, Timings, GridDetails, PolynomialSpace)}
_SETTINGS = {c.__name__: c for c in (GridSettings, PolynomialSettings)}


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
    if cls in _SETTINGS.values():
        return {"settings": cls.__name__, "fields": value.to_dict()}
    if f"{cls.__module__}:{cls.__qualname__}" in _CLASSES:
        fields = {f.name: _encode(getattr(value, f.name), f"{key}.{f.name}", arrays)
                  for f in dataclasses.fields(value)}
        return {"dataclass": f"{cls.__module__}:{cls.__qualname__}", "fields": fields}
    raise TypeError(
        f"cannot save the field {key!r} of type {cls.__name__}: only numbers, strings, "
        "arrays, tuples, settings and the hjb classes " + str(sorted(_CLASSES)) + " are supported"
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
    if "settings" in value:
        if value["settings"] not in _SETTINGS:
            raise ValueError(f"the stored settings class {value['settings']!r} is not one of "
                             f"{sorted(_SETTINGS)}")
        return _SETTINGS[value["settings"]].from_dict(value["fields"])
    if value.get("dataclass") not in _CLASSES:
        raise ValueError(f"the stored class {value.get('dataclass')!r} is not one of "
                         f"{sorted(_CLASSES)}")
    cls = _CLASSES[value["dataclass"]]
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
             g: Callable, version: int = 3) -> HJBSolution | PolynomialSolution:
    fields = {k: _decode(v, arrays) for k, v in meta["fields"].items()}
    if version < 3:
        fields = _upgrade(kind, fields)
    return _construct(_KINDS[kind], dict(fields, f=f, g=g))


def _upgrade(kind: str, fields: dict[str, Any]) -> dict[str, Any]:
    """The fields of a version-2 solution (settings stored one by one) in today's shape."""
    if kind == "HJBSolution":
        dt = fields.pop("dt")
        fields["settings"] = GridSettings(
            method=fields.pop("method"), interpolation=fields.pop("interpolation"),
            scheme=fields.pop("scheme"), tol=fields.pop("tol"),
            dt=dt if np.isfinite(dt) and dt > 0 else None)
        fields["details"] = GridDetails(
            dt=dt, courant=fields.pop("courant"), feet_outside=fields.pop("feet_outside"),
            storage=fields.pop("storage"), evaluation=fields.pop("evaluation"),
            linear_solves=fields.pop("linear_solves"))
        return fields
    space, sampling = fields["space"], fields.pop("sampling")
    points = fields["points"]
    fields["settings"] = PolynomialSettings(
        degree=space.degree, index_set=space.index_set, family=space.family,
        points=points if sampling == "given" else int(points.shape[0]),
        sampling="halton" if sampling == "given" else sampling,
        weighting=fields.pop("weighting"), regularization=fields.pop("regularization"),
        minimizer=fields.pop("minimizer"), tol=fields.pop("tol"))
    return fields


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
    ...                 discount=1.0, settings=hjb.GridSettings(progress=False))
    >>> path = hjb.save(sol, os.path.join(tempfile.mkdtemp(), "sol.npz"))
    >>> again = hjb.load(path, f=f, g=g)
    >>> X = np.array([[0.3], [-0.7]])
    >>> bool((again.value(X) == sol.value(X)).all() and (again.feedback(X) == sol.feedback(X)).all())
    True
    """
    kind, meta, arrays = _state(solution)
    return write_container(path, kind, meta, arrays)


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
    kind, version, meta, arrays = read_container(path, tuple(_KINDS))
    source = repr(str(path))
    if f is None:
        f, g = MissingDynamics("f", source), MissingDynamics("g", source)
    try:
        return _restore(kind, meta, arrays, f, g, version)
    except (KeyError, TypeError, AttributeError, ValueError) as exc:
        raise ValueError(
            f"path={str(path)!r}: the saved {kind} does not match this code "
            f"({type(exc).__name__}: {exc}); save it again"
        ) from None
