"""Saving and loading bases (the container of :mod:`problems.io`: JSON header + arrays).

``info`` entries that are plain data (numbers, strings, booleans and lists of them) are
saved; the others (trajectories, adjoints, solver results) are not, and the loaded basis
lists their keys in ``info['not_saved']``.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

import numpy as np
from problems.io import read_container, write_container

from .basis import Basis

__all__ = ["save", "load"]


def _plain(value: Any) -> bool:
    if isinstance(value, bool | str | int) or value is None:
        return True
    if isinstance(value, float | np.floating):
        return math.isfinite(float(value))
    if isinstance(value, list | tuple):
        return all(_plain(v) for v in value)
    return False


def save(basis: Basis, path: str | os.PathLike) -> Path:
    """Save a :class:`Basis` to ``path`` (``.npz``); returns the path.

    Examples
    --------
    >>> import numpy as np, reduction, tempfile, os
    >>> b = reduction.Basis.from_vectors(np.eye(4)[:, :2], values=[2.0, 1.0])
    >>> c = reduction.load(reduction.save(b, os.path.join(tempfile.mkdtemp(), "b.npz")))
    >>> bool((c.V == b.V).all()), c.rank, c.method
    (True, 2, 'custom')
    """
    if not isinstance(basis, Basis):
        raise TypeError(f"basis must be a reduction.Basis, got {type(basis).__name__}")
    info = {k: (float(v) if isinstance(v, np.floating) else v)
            for k, v in basis.info.items() if _plain(v)}
    meta = {
        "rank": basis.rank, "method": basis.method, "galerkin": basis.galerkin, "info": info,
        "not_saved": sorted(k for k in basis.info if k not in info),
    }
    arrays = {"trial": basis.trial, "values": basis.values}
    if not basis.galerkin:
        arrays["test"] = basis.test
    return write_container(path, "Basis", meta, arrays)


def load(path: str | os.PathLike) -> Basis:
    """Load a :class:`Basis` saved by :func:`save` (same vectors, rank, method, values)."""
    _, meta, arrays = read_container(path, "Basis")
    trial = arrays["trial"]
    info = dict(meta["info"])
    if meta["not_saved"]:
        info["not_saved"] = meta["not_saved"]
    return Basis(
        trial=trial, test=trial if meta["galerkin"] else arrays["test"], rank=meta["rank"],
        method=meta["method"], values=arrays["values"], info=info,
    )
