"""The one serializer of the project, and the checks every package shares (NumPy only).

Every saved object (a problem, a basis, a reduced model, an HJB solution) is one ``.npz``
file: a JSON header ``{"format": "hjbmor", "version": ..., "kind": ..., "meta": ...}`` in
the entry ``__header__`` plus named numeric arrays, read without pickle. :func:`write_container`
and :func:`read_container` are the only code that writes and reads that layout;
:func:`check_choice` makes every "must be one of [...]" message and :func:`real_array` every
"must be real" one.

This module imports nothing but the standard library and NumPy, so that :mod:`hjb` (which
never imports CasADi) uses it too: ``import problems.container`` does not load the rest of
:mod:`problems` (the package loads its names on first use).
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import numpy as np

__all__ = ["write_container", "read_container", "check_choice", "real_array", "prefixed",
           "unprefixed", "FORMAT_VERSION", "READABLE_VERSIONS"]

#: Version of the container layout written. 1: CasADi functions as text; 2: as
#: zlib-compressed bytes; 3: HJB solutions carry their solver settings.
FORMAT_VERSION = 3
#: Versions :func:`read_container` accepts (a reader upgrades older files itself).
READABLE_VERSIONS = (1, 2, 3)
_FORMAT = "hjbmor"


def check_choice(name: str, value: Any, choices: Iterable[str], *, optional: Iterable[str] = ()) -> str:
    """``value`` if it is one of ``choices`` (or ``optional``), else ``ValueError`` listing them.

    ``optional`` are valid choices listed apart ("or an optional entry: [...]"), e.g. those
    a default leaves out.

    >>> check_choice("method", "polcy", ("policy", "value"))
    Traceback (most recent call last):
    ...
    ValueError: method must be one of ['policy', 'value'], got 'polcy'
    """
    choices, optional = tuple(choices), tuple(optional)
    if not isinstance(value, str) or value not in choices + optional:
        extra = f" (or an optional entry: {list(optional)})" if optional else ""
        raise ValueError(f"{name} must be one of {list(choices)}, got {value!r}{extra}")
    return value


def real_array(name: str, value: Any, *, shape: str = "") -> np.ndarray:
    """``value`` as a float array; TypeError naming ``name`` for non-numeric or complex data
    (NumPy would say "could not convert" or drop the imaginary part). ``shape`` completes
    the message ("must be an array of numbers{shape}")."""
    if np.iscomplexobj(value):
        raise TypeError(f"{name} must be real, got a complex array; pass its real part")
    try:
        return np.asarray(value, dtype=float)
    except (TypeError, ValueError) as err:
        raise TypeError(f"{name} must be an array of numbers{shape}, got {type(value).__name__} "
                        f"({err})") from None


def write_container(path: str | os.PathLike, kind: str, meta: dict[str, Any],
                    arrays: dict[str, np.ndarray]) -> Path:
    """Write ``meta`` (JSON) and ``arrays`` to ``path`` atomically; returns the path.

    Parameters
    ----------
    path : str or PathLike
        Written as given (no suffix is added; ``.npz`` is the convention).
    kind : str
        What the file holds (``'Problem'``, ``'Basis'``, ``'HJBSolution'``, ...), checked on
        reading.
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
) -> tuple[str, int, dict[str, Any], dict[str, np.ndarray]]:
    """Read a file written by :func:`write_container`; returns ``(kind, version, meta, arrays)``.

    ``kind`` is the kind expected, or a tuple of accepted kinds.

    Raises
    ------
    FileNotFoundError
        No file at ``path``.
    ValueError
        The file is not such a container, has a version not in :data:`READABLE_VERSIONS`,
        or holds another kind.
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
    version = header.get("version")
    if header.get("format") != _FORMAT or version not in READABLE_VERSIONS:
        raise ValueError(
            f"path={str(path)!r} has format {header.get('format')!r} version {version!r}; this "
            f"code reads {_FORMAT!r} versions {list(READABLE_VERSIONS)}"
        )
    if header.get("kind") not in kinds:
        raise ValueError(f"path={str(path)!r} holds a {header.get('kind')}, not a {kind}")
    meta = header.get("meta", {})
    if not isinstance(meta, dict):
        raise ValueError(f"path={str(path)!r}: the header's meta is not a JSON object; save it again")
    return header["kind"], int(version), meta, arrays


def prefixed(prefix: str, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The arrays under keys ``prefix + key`` (to nest one object's arrays in another's)."""
    return {prefix + k: v for k, v in arrays.items()}


def unprefixed(prefix: str, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The arrays whose keys start with ``prefix``, without it (inverse of :func:`prefixed`)."""
    return {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
