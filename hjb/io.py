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
    if kind == "PolynomialSolution" and "status" not in fields:
        fields = _status_of_old(fields)
    return _construct(_KINDS[kind], dict(fields, f=f, g=g))


def _status_of_old(fields: dict[str, Any]) -> dict[str, Any]:
    """A polynomial solution saved before the status, the indicator and the rollout refit:
    the status read off ``converged`` and the message, the indicator unknown (NaN)."""
    message = fields.get("message", "")
    status = ("converged" if fields.get("converged") else
              "non-finite" if "non-finite" in message else
              "ill-conditioned" if "ill-conditioned" in message else "max_iterations")
    return dict(fields, status=status, indicator=float("nan"), indicator_max=float("nan"),
                collocation_coefficients=None, rollout_fits=np.zeros(0), rollout_steps=0,
                rollout_seconds=0.0)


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
        solution = _restore(kind, meta, arrays, f, g, version)
    except (KeyError, TypeError, AttributeError, ImportError, ValueError) as exc:
        raise ValueError(
            f"path={str(path)!r}: the saved {kind} does not match this code "
            f"({type(exc).__name__}: {exc}); save it again"
        ) from None
    try:
        _validate_solution(solution)
    except _Invalid as exc:
        raise ValueError(f"path={str(path)!r}: the saved {kind} is inconsistent: {exc}; "
                         "the file was edited or damaged, save it again") from None
    return solution


# -- validation of a loaded solution (before any kernel reads its arrays) ----------------------
class _Invalid(Exception):
    pass


def _array(name: str, a: Any, ndim: int, kind: str = "f", finite: bool = True) -> np.ndarray:
    if not isinstance(a, np.ndarray):
        raise _Invalid(f"{name} is a {type(a).__name__}, not an array")
    if a.ndim != ndim:
        raise _Invalid(f"{name} has shape {a.shape}, {ndim} axes expected")
    dtype = np.float64 if kind == "f" else np.int64
    if a.dtype != dtype:
        raise _Invalid(f"{name} has dtype {a.dtype}, {np.dtype(dtype)} expected")
    if finite and kind == "f" and not np.all(np.isfinite(a)):
        raise _Invalid(f"{name} holds {int(np.sum(~np.isfinite(a)))} non-finite entries")
    return a


def _number(name: str, v: Any, *, lo: float = -np.inf, allow_nan: bool = False) -> float:
    """A number >= lo; finite unless ``allow_nan`` (then NaN and +inf pass: a failed solve)."""
    if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
        raise _Invalid(f"{name}={v!r} is not a number")
    if (np.isnan(v) or v == np.inf) and allow_nan:
        return float(v)
    if not np.isfinite(v) or v < lo:
        raise _Invalid(f"{name}={v!r} is not a finite number >= {lo}")
    return float(v)


def _choice(name: str, v: Any, choices: tuple) -> None:
    if v not in choices:
        raise _Invalid(f"{name}={v!r} is not one of {list(choices)}")


def _validate_common(sol: Any) -> tuple[int, int]:
    from .result import Timings

    controls = _array("controls", sol.controls, 2)
    if controls.shape[0] < 1 or controls.shape[1] < 1:
        raise _Invalid(f"controls has shape {controls.shape}; (K, m) with K, m >= 1 expected")
    if not isinstance(sol.converged, (bool, np.bool_)):
        raise _Invalid(f"converged={sol.converged!r} is not a bool")
    if isinstance(sol.iterations, bool) or not isinstance(sol.iterations, (int, np.integer)) \
            or sol.iterations < 0:
        raise _Invalid(f"iterations={sol.iterations!r} is not a count")
    residuals = _array("residuals", sol.residuals, 1, finite=False)
    if residuals.size != sol.iterations:
        raise _Invalid(f"residuals has {residuals.size} entries for iterations={sol.iterations}")
    if not isinstance(sol.timings, Timings):
        raise _Invalid(f"timings is a {type(sol.timings).__name__}")
    if not isinstance(sol.message, str):
        raise _Invalid("message is not a string")
    _number("discount", sol.discount, lo=0.0)
    _number("tol", sol.tol, lo=0.0)
    return controls.shape


def _validate_solution(sol: HJBSolution | PolynomialSolution) -> None:
    """Every array of a loaded solution against the others: shapes, dtypes, finiteness,
    choices, the degree against the index set (the kernels index without bounds checks)."""
    K_u, m = _validate_common(sol)
    if isinstance(sol, PolynomialSolution):
        _validate_polynomial(sol, m)
    else:
        _validate_grid_solution(sol, K_u)


def _validate_polynomial(sol: PolynomialSolution, m: int) -> None:
    import math

    from .polynomial import MINIMIZERS, SAMPLINGS, STATUSES, WEIGHTINGS
    from .polyspace import FAMILIES, INDEX_SETS, PolynomialSpace, multi_indices

    space = sol.space
    if type(space) is not PolynomialSpace:
        raise _Invalid(f"space is a {type(space).__name__}")
    lo, hi = _array("space.lo", space.lo, 1), _array("space.hi", space.hi, 1)
    d = lo.size
    if d < 1 or hi.shape != lo.shape or np.any(lo >= hi):
        raise _Invalid(f"the box lo={lo.tolist()}, hi={hi.tolist()} is not lo < hi")
    _choice("space.family", space.family, FAMILIES)
    _choice("space.index_set", space.index_set, INDEX_SETS)
    p = space.degree
    if isinstance(p, bool) or not isinstance(p, (int, np.integer)) or p < 1:
        raise _Invalid(f"degree={p!r} is not an int >= 1")
    idx = _array("space.indices", space.indices, 2, kind="i")
    K = idx.shape[0]
    if idx.shape[1] != d:
        raise _Invalid(f"space.indices has shape {idx.shape} for a box of dimension {d}")
    if K < 1 or idx.min() < 0 or idx.max() > p:
        raise _Invalid(f"space.indices holds entries outside 0..degree={p}")
    anchored = space.anchor is not None
    if anchored:
        anchor = _array("space.anchor", space.anchor, 1)
        if anchor.shape != (d,):
            raise _Invalid(f"space.anchor has shape {anchor.shape}, ({d},) expected")
    if space.index_set == "total":
        inside = idx.sum(axis=1) <= p
        expected = math.comb(d + p, d) - anchored
    else:
        inside = np.prod(idx + 1, axis=1, dtype=float) <= p + 1
        expected = None if K < d * p + 1 - anchored else multi_indices(d, int(p), "hyperbolic").shape[0] - anchored
    if not np.all(inside) or expected != K or np.unique(idx, axis=0).shape[0] != K \
            or (anchored and np.any(idx.sum(axis=1) == 0)):
        raise _Invalid(f"degree={p} with index_set={space.index_set!r} in dimension {d} "
                       f"gives {expected} basis functions{' (anchored)' if anchored else ''}; "
                       f"the file holds {K} indices that are not that set")
    coefficients = _array("coefficients", sol.coefficients, 1)
    if coefficients.shape != (K,):
        raise _Invalid(f"coefficients has shape {coefficients.shape}; the space of degree {p} "
                       f"has K={K} basis functions")
    offsets = _array("space.offsets", space.offsets, 1)
    if offsets.shape != (K,):
        raise _Invalid(f"space.offsets has shape {offsets.shape}, ({K},) expected")
    if anchored:
        raw = space._raw_values(space.anchor[None, :])[0]
        if not np.allclose(raw, offsets, rtol=1e-12, atol=1e-12):
            raise _Invalid("space.offsets are not the basis values at the anchor")
    elif np.any(offsets != 0):
        raise _Invalid("space.offsets are not zero without an anchor")
    _choice("minimizer", sol.minimizer, MINIMIZERS)
    _choice("sampling", sol.sampling, SAMPLINGS)
    _choice("weighting", sol.weighting, WEIGHTINGS)
    if sol.control_cost is not None:
        R = _array("control_cost", sol.control_cost, 2)
        if R.shape != (m, m):
            raise _Invalid(f"control_cost has shape {R.shape}, ({m}, {m}) expected")
    points = _array("points", sol.points, 2)
    if points.shape[1] != d:
        raise _Invalid(f"points has shape {points.shape}, (M, {d}) expected")
    policy = _array("policy", sol.policy, 2, finite=False)
    if policy.shape != (points.shape[0], m):
        raise _Invalid(f"policy has shape {policy.shape}, ({points.shape[0]}, {m}) expected")
    if sol.equilibrium is not None and _array("equilibrium", sol.equilibrium, 1).shape != (d,):
        raise _Invalid(f"equilibrium has shape {sol.equilibrium.shape}, ({d},) expected")
    for name in ("residual", "equation_residual", "condition", "regularization", "indicator",
                 "indicator_max"):
        _number(name, getattr(sol, name), allow_nan=True)
    _choice("status", sol.status, STATUSES)
    if sol.converged != (sol.status == "converged"):
        raise _Invalid(f"converged={sol.converged} with status={sol.status!r}")
    fits = _array("rollout_fits", sol.rollout_fits, 1, finite=False)
    if not isinstance(sol.settings, PolynomialSettings):
        raise _Invalid(f"settings is a {type(sol.settings).__name__}")
    if sol.settings.refine == "none" and fits.size:
        raise _Invalid(f"rollout_fits has {fits.size} entries with refine='none'")
    if sol.collocation_coefficients is not None and \
            _array("collocation_coefficients", sol.collocation_coefficients, 1).shape != (K,):
        raise _Invalid(f"collocation_coefficients has shape "
                       f"{sol.collocation_coefficients.shape}, ({K},) expected")
    for name in ("rollout_steps",):
        v = getattr(sol, name)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 0:
            raise _Invalid(f"{name}={v!r} is not a count")
    _number("rollout_seconds", sol.rollout_seconds, lo=0.0)
    for name, size in (("fit_residuals", sol.iterations),
                       ("conditions", sol.iterations + fits.size)):
        if _array(name, getattr(sol, name), 1, finite=False).size != size:
            raise _Invalid(f"{name} has {getattr(sol, name).size} entries for "
                           f"iterations={sol.iterations}"
                           + (f" and {fits.size} rollout refits" if fits.size else ""))


def _validate_grid_solution(sol: HJBSolution, K_u: int) -> None:
    from .grid import Grid
    from .interpolation import INTERPOLATIONS
    from .solver import METHODS
    from .stepping import SCHEMES

    if type(sol.grid) is not Grid:
        raise _Invalid(f"grid is a {type(sol.grid).__name__}")
    shape = tuple(sol.grid.shape)
    values = _array("values", sol.values, len(shape), finite=bool(sol.converged))
    if values.shape != shape:
        raise _Invalid(f"values has shape {values.shape}; the grid has shape {shape}")
    policy = _array("policy", sol.policy, len(shape), kind="i")
    if policy.shape != shape:
        raise _Invalid(f"policy has shape {policy.shape}; the grid has shape {shape}")
    if policy.size and (policy.min() < -1 or policy.max() >= K_u):
        raise _Invalid(f"policy holds indices outside 0..{K_u - 1} (the controls)")
    _choice("interpolation", sol.interpolation, INTERPOLATIONS)
    if sol.interpolation == "cubic" and min(shape) < 4:
        raise _Invalid(f"cubic interpolation on a grid of shape {shape} (4 nodes per axis needed)")
    _choice("scheme", sol.scheme, SCHEMES)
    _choice("method", sol.method, METHODS)
    dt = _number("dt", sol.dt, lo=0.0, allow_nan=True)
    if dt == 0.0:
        raise _Invalid("dt=0")
    _number("courant", sol.courant, lo=0.0, allow_nan=True)
    if sol.equilibrium is not None and _array("equilibrium", sol.equilibrium, 1).shape != (len(shape),):
        raise _Invalid(f"equilibrium has shape {sol.equilibrium.shape}, ({len(shape)},) expected")
