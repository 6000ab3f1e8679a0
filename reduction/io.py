"""Saving and loading bases and reduced models (the container of :mod:`problems.io`).

:func:`save` writes a :class:`Basis` or a :class:`ReducedModel` to one ``.npz`` file with a
JSON header; :func:`load` returns the object of the kind stored. No pickle is involved.

* A basis keeps its vectors, rank, method and values. ``info`` entries that are plain data
  (numbers, strings, booleans and lists of them) are saved; the others (trajectories,
  adjoints, solver results) are not, and the loaded basis lists their keys in
  ``info['not_saved']``.
* A reduced model keeps the reduced problem, the basis, the full problem (its CasADi
  expressions compressed: about 2 MB for the shipped problems at n = 10^4), the polynomial
  coefficients, the DEIM term (its interpolation data and the function ``f_P`` of the
  selected entries, compiled again on loading) and the timings. The loaded model's ``f``,
  ``g`` and ``h`` return bitwise the original's numbers on every evaluation path.

``pickle`` uses the same serialization (``ReducedModel.__reduce__``), except that the basis
and the problems are pickled as objects (a pickled basis keeps all of ``info``).
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from types import MappingProxyType
from typing import Any

import numpy as np
from problems import decode_function, encode_function, problem_from_state, problem_state
from problems.container import prefixed, read_container, unprefixed, write_container

from .basis import Basis
from .deim import DEIMBasis, DEIMTerm
from .polynomial import PolynomialMap
from .projection import DEIMEntries, ReducedModel

__all__ = ["save", "load", "KINDS"]

#: What :func:`load` reads.
KINDS = ("Basis", "ReducedModel")


def _plain(value: Any) -> bool:
    if isinstance(value, bool | str | int) or value is None:
        return True
    if isinstance(value, float | np.floating):
        return math.isfinite(float(value))
    if isinstance(value, list | tuple):
        return all(_plain(v) for v in value)
    return False


def _frozen(a: np.ndarray) -> np.ndarray:
    a.setflags(write=False)
    return a


# -- Basis ----------------------------------------------------------------------------------
def _basis_state(basis: Basis) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    info = {k: (float(v) if isinstance(v, np.floating) else v)
            for k, v in basis.info.items() if _plain(v)}
    meta = {
        "rank": basis.rank, "method": basis.method, "galerkin": basis.galerkin, "info": info,
        "not_saved": sorted(k for k in basis.info if k not in info),
    }
    arrays = {"trial": basis.trial, "values": basis.values}
    if not basis.galerkin:
        arrays["test"] = basis.test
    if basis.rhs_test is not None:  # a problem with a mass matrix (absent otherwise)
        arrays["rhs_test"] = basis.rhs_test
    return meta, arrays


def _basis_from_state(meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> Basis:
    trial = arrays["trial"]
    info = dict(meta["info"])
    if meta["not_saved"]:
        info["not_saved"] = meta["not_saved"]
    return Basis(
        trial=trial, test=trial if meta["galerkin"] else arrays["test"], rank=meta["rank"],
        method=meta["method"], values=arrays["values"], info=info,
        rhs_test=arrays.get("rhs_test"),
    )


def _restore_basis(fields: dict[str, Any]) -> Basis:
    if fields["test"] is None:
        fields = dict(fields, test=fields["trial"])
    return Basis(**fields)


def reduce_basis(basis: Basis) -> tuple:
    """``Basis.__reduce__``: the fields, ``info`` as a dict (its entries pickled as they are)."""
    return _restore_basis, ({
        "trial": basis.trial, "test": None if basis.galerkin else basis.test, "rank": basis.rank,
        "method": basis.method, "values": basis.values, "info": dict(basis.info),
        "rhs_test": basis.rhs_test,
    },)


# -- ReducedModel ---------------------------------------------------------------------------
def _restore_entries(data: np.ndarray) -> DEIMEntries:
    return DEIMEntries(decode_function(data, "DEIM function f_P"))


def reduce_entries(entries: DEIMEntries) -> tuple:
    """``DEIMEntries.__reduce__``: the serialized ``f_P`` (compiled again on unpickling)."""
    return _restore_entries, (encode_function(entries.function),)


def _polynomial_state(pm: PolynomialMap, arrays: dict[str, np.ndarray], prefix: str) -> dict:
    for d in range(pm.degree + 1):
        arrays[f"{prefix}monomials{d}"] = pm.monomials[d]
        arrays[f"{prefix}coefficients{d}"] = pm.coefficients[d]
    return {"degree": int(pm.degree), "n_in": int(pm.n_in), "n_out": int(pm.n_out)}


def _polynomial_from_state(meta: dict, arrays: dict[str, np.ndarray], prefix: str) -> PolynomialMap:
    d = range(meta["degree"] + 1)
    return PolynomialMap(
        degree=meta["degree"], n_in=meta["n_in"], n_out=meta["n_out"],
        monomials=tuple(arrays[f"{prefix}monomials{k}"] for k in d),
        coefficients=tuple(arrays[f"{prefix}coefficients{k}"] for k in d),
    )


_DEIM_ARRAYS = ("rows", "indices", "inputs", "projector", "lift")
_DEIM_FLOATS = ("error_bound", "term_error", "reduced_error")


def _deim_state(term: DEIMTerm, arrays: dict[str, np.ndarray]) -> dict:
    if not isinstance(term.entries, DEIMEntries):
        raise TypeError(
            f"cannot save a DEIM term whose entries are a {type(term.entries).__name__}: only "
            "the terms built by reduction.project (entries a DEIMEntries) are supported"
        )
    arrays.update({f"deim.{k}": getattr(term, k) for k in _DEIM_ARRAYS})
    arrays.update({f"deim.{k}": np.float64(getattr(term, k)) for k in _DEIM_FLOATS})
    arrays["deim.box_lo"], arrays["deim.box_hi"] = term.box
    arrays["deim.f_P"] = encode_function(term.entries.function)
    b = term.deim
    arrays["deim.basis.basis"], arrays["deim.basis.indices"] = b.basis, b.indices
    arrays["deim.basis.values"] = b.values
    return {"source": term.source, "samples": int(term.samples),
            "test_points": int(term.test_points), "available": int(b.available),
            "method": b.method}


def _deim_from_state(meta: dict, arrays: dict[str, np.ndarray]) -> DEIMTerm:
    basis = DEIMBasis(
        basis=_frozen(arrays["deim.basis.basis"]), indices=_frozen(arrays["deim.basis.indices"]),
        values=_frozen(arrays["deim.basis.values"]), available=meta["available"],
        method=meta["method"],
    )
    return DEIMTerm(
        **{k: _frozen(arrays[f"deim.{k}"]) for k in _DEIM_ARRAYS},
        **{k: float(arrays[f"deim.{k}"]) for k in _DEIM_FLOATS},
        deim=basis, source=meta["source"], box=(arrays["deim.box_lo"], arrays["deim.box_hi"]),
        samples=meta["samples"], test_points=meta["test_points"],
        entries=_restore_entries(arrays["deim.f_P"]),
    )


def _model_state(model: ReducedModel) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
    """``(meta, arrays)`` of a model without its problems and basis."""
    arrays: dict[str, np.ndarray] = {}
    polys = [None if pm is None else _polynomial_state(pm, arrays, f"poly{i}.")
             for i, pm in enumerate(model.polynomials)]
    timings = list(model.timings)
    arrays.update({f"timing{i}": np.float64(model.timings[k]) for i, k in enumerate(timings)})
    meta = {
        "structure": model.structure, "evaluation": list(model.evaluation),
        "degrees": [None if d is None else int(d) for d in model.degrees],
        "polynomials": polys, "timings": timings,
        "deim": None if model.deim is None else _deim_state(model.deim, arrays),
    }
    return meta, arrays


def _model_from_state(meta: dict[str, Any], arrays: dict[str, np.ndarray], problem, basis,
                      full) -> ReducedModel:
    return ReducedModel(
        problem=problem, basis=basis, full=full, structure=meta["structure"],
        degrees=tuple(meta["degrees"]),
        polynomials=tuple(None if pm is None else _polynomial_from_state(pm, arrays, f"poly{i}.")
                          for i, pm in enumerate(meta["polynomials"])),
        deim=None if meta["deim"] is None else _deim_from_state(meta["deim"], arrays),
        evaluation=tuple(meta["evaluation"]),
        timings=MappingProxyType({k: float(arrays[f"timing{i}"])
                                  for i, k in enumerate(meta["timings"])}),
    )


def _check_model(model: ReducedModel) -> None:
    """A loaded model's problem, basis and full problem belong together: the sizes agree and
    (without DEIM, whose f is an approximation) ``f_r(x, u) = W' f(V x, u)`` at 3 points."""
    p, b, full = model.problem, model.basis, model.full
    if b.n != full.n or p.n != b.rank or p.m != full.m:
        raise ValueError(f"the saved model does not fit together: basis of {b.n} x {b.rank} "
                         f"vectors, full problem {full.name!r} of n={full.n}, m={full.m}, reduced "
                         f"problem of n={p.n}, m={p.m}; save the model again")
    if model.deim is not None:
        return
    rng = np.random.default_rng(0)
    lo, hi = full.control_bounds
    u = np.where(np.isfinite(lo) & np.isfinite(hi), 0.5 * (lo + hi), 0.0) + 0.0
    V, W = b.V, b.W_rhs
    for _ in range(3):
        x = 0.1 * rng.standard_normal(p.n)
        fr, ff = np.asarray(p.f(x, u), dtype=float).reshape(-1), W.T @ np.asarray(full.f(V @ x, u), dtype=float).reshape(-1)
        if not np.allclose(fr, ff, rtol=1e-6, atol=1e-9 * max(1.0, float(np.abs(ff).max()))):
            raise ValueError(
                f"the saved model's reduced f is not the projection W'f(Vx) of its full problem "
                f"{full.name!r} on its basis (max difference {float(np.abs(fr - ff).max()):.3g} at "
                f"a test point): the basis or the full problem was swapped; save the model again")


def reduce_model(model: ReducedModel) -> tuple:
    """``ReducedModel.__reduce__``: the state of :func:`save`, problems and basis as objects."""
    meta, arrays = _model_state(model)
    return _model_from_state, (meta, arrays, model.problem, model.basis, model.full)


# -- files ----------------------------------------------------------------------------------
def save(obj: Basis | ReducedModel, path: str | os.PathLike) -> Path:
    """Save a :class:`Basis` or a :class:`ReducedModel` to ``path`` (``.npz``); returns the path.

    Parameters
    ----------
    obj : Basis or ReducedModel
    path : str or PathLike

    Returns
    -------
    pathlib.Path

    Examples
    --------
    >>> import numpy as np, reduction, tempfile, os
    >>> b = reduction.Basis.from_vectors(np.eye(4)[:, :2], values=[2.0, 1.0])
    >>> c = reduction.load(reduction.save(b, os.path.join(tempfile.mkdtemp(), "b.npz")))
    >>> bool((c.V == b.V).all()), c.rank, c.method
    (True, 2, 'custom')
    """
    if isinstance(obj, Basis):
        meta, arrays = _basis_state(obj)
        return write_container(path, "Basis", meta, arrays)
    if not isinstance(obj, ReducedModel):
        raise TypeError(
            f"obj must be a reduction.Basis or a reduction.ReducedModel, got {type(obj).__name__}"
        )
    meta, arrays = _model_state(obj)
    for key, problem in (("problem", obj.problem), ("full", obj.full)):
        meta[key], parrays = problem_state(problem, mesh=True)
        arrays.update(prefixed(f"{key}.", parrays))
    bmeta, barrays = _basis_state(obj.basis)
    meta["basis"] = bmeta
    arrays.update(prefixed("basis.", barrays))
    return write_container(path, "ReducedModel", meta, arrays)


def load(path: str | os.PathLike) -> Basis | ReducedModel:
    """Load what :func:`save` wrote: a :class:`Basis` or a :class:`ReducedModel`.

    Raises
    ------
    FileNotFoundError
        No file at ``path``.
    ValueError
        Not a saved basis or model (another kind, another version, a truncated or damaged
        file).
    """
    kind, _, meta, arrays = read_container(path, KINDS)
    try:
        if kind == "Basis":
            return _basis_from_state(meta, arrays)
        problems_ = [
            problem_from_state(meta[key], unprefixed(f"{key}.", arrays))
            for key in ("problem", "full")
        ]
        basis = _basis_from_state(meta["basis"], unprefixed("basis.", arrays))
        model = _model_from_state(meta, arrays, problems_[0], basis, problems_[1])
        _check_model(model)
        return model
    except KeyError as exc:
        raise ValueError(
            f"path={str(path)!r}: the saved {kind} lacks the entry {exc}; save it again"
        ) from None
    except ValueError as exc:
        if str(exc).startswith("path="):
            raise
        raise type(exc)(f"path={str(path)!r}: {exc}") from None
