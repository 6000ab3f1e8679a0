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

import contextlib
import hashlib
import io
import json
import os
import stat
import tempfile
import zipfile
from collections.abc import Iterable
from pathlib import Path
from typing import Any, Callable, Iterator

import numpy as np

__all__ = ["write_container", "read_container", "container_bytes", "container_from_bytes",
           "content_digest", "check_choice", "positive_number", "real_number", "whole_number",
           "flag", "real_array", "prefixed", "unprefixed", "replace_file", "replace_text",
           "write_target", "one_blas_thread", "FORMAT_VERSION", "READABLE_VERSIONS"]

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


def positive_number(name: str, value: Any, *, why: str = "") -> float:
    """``value`` as a positive finite float, else TypeError (not a real number) or ValueError
    naming ``name`` and the value, followed by ``why`` (what the number means, the fix)."""
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    v = float(value)
    if not (np.isfinite(v) and v > 0):
        raise ValueError(f"{name}={v!r} must be positive and finite" + (f": {why}" if why else ""))
    return v


def real_number(name: str, value: Any, *, allow_zero: bool = False,
                optional: bool = False) -> float | None:
    """``value`` as a finite float > 0 (``>= 0`` with ``allow_zero``; None passes with
    ``optional``), else TypeError (not a real number) or ValueError naming ``name``."""
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, int | float | np.integer | np.floating):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__} {value!r}")
    try:
        v = float(value)
    except OverflowError:
        v = float("inf")
    if not np.isfinite(v) or v < 0 or (v == 0 and not allow_zero):
        raise ValueError(f"{name}={value!r} must be finite and {'>= 0' if allow_zero else '> 0'}")
    return v


def whole_number(name: str, value: Any, *, least: int = 1, optional: bool = False,
                 none: str = "the defaults") -> int | None:
    """``value`` as an int >= ``least`` (None passes with ``optional``: it means ``none``),
    else ValueError naming ``name``."""
    if value is None and optional:
        return None
    if isinstance(value, bool) or not isinstance(value, int | np.integer) or value < least:
        extra = f" (or None for {none})" if optional else ""
        raise ValueError(f"{name}={value!r} must be an int >= {least}{extra}")
    return int(value)


def flag(name: str, value: Any) -> bool:
    """``value`` as a bool (Python or NumPy), else TypeError naming ``name``."""
    if not isinstance(value, bool | np.bool_):
        raise TypeError(f"{name} must be True or False, got {value!r}")
    return bool(value)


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


def _header_text(kind: str, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> str:
    header = {"format": _FORMAT, "version": FORMAT_VERSION, "kind": kind, "meta": meta}
    try:
        text = json.dumps(header, allow_nan=False)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"cannot save this {kind}: its header is not JSON ({exc})") from None
    for key, a in arrays.items():
        if np.asarray(a).dtype == object:
            raise TypeError(f"cannot save array {key!r} of this {kind}: object arrays are not supported")
    return text


def _dump(fh: Any, text: str, arrays: dict[str, np.ndarray]) -> None:
    np.savez(fh, __header__=np.array(text), **{k: np.asarray(v) for k, v in arrays.items()})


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
    text = _header_text(kind, meta, arrays)
    replace_file(path, lambda fh: _dump(fh, text, arrays))
    return Path(path)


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


def container_bytes(kind: str, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> bytes:
    """The bytes :func:`write_container` would write (read them with :func:`container_from_bytes`)."""
    fh = io.BytesIO()
    _dump(fh, _header_text(kind, meta, arrays), arrays)
    return fh.getvalue()


def _parse(source: Any, where: str, kinds: tuple[str, ...]
           ) -> tuple[str, int, dict[str, Any], dict[str, np.ndarray]]:
    kind = " or ".join(kinds)
    try:
        with np.load(source, allow_pickle=False) as data:
            arrays = {k: data[k] for k in data.files}
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as exc:
        raise ValueError(
            f"{where} is not a saved {kind}, or the file is truncated or damaged "
            f"({type(exc).__name__}: {exc}); save it again"
        ) from None
    try:
        header = json.loads(str(arrays.pop("__header__")))
        if not isinstance(header, dict):
            raise ValueError
    except (KeyError, ValueError):
        raise ValueError(f"{where} is not a saved {kind}: no hjbmor header") from None
    version = header.get("version")
    if header.get("format") != _FORMAT or version not in READABLE_VERSIONS:
        raise ValueError(
            f"{where} has format {header.get('format')!r} version {version!r}; this code reads "
            f"{_FORMAT!r} versions {list(READABLE_VERSIONS)}"
        )
    if header.get("kind") not in kinds:
        raise ValueError(f"{where} holds a {header.get('kind')}, not a {kind}")
    meta = header.get("meta", {})
    if not isinstance(meta, dict):
        raise ValueError(f"{where}: the header's meta is not a JSON object; save it again")
    return header["kind"], int(version), meta, arrays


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
    if not path.is_file():
        raise FileNotFoundError(f"path={str(path)!r}: no such file (a saved {' or '.join(kinds)} "
                                "was expected)")
    return _parse(path, f"path={str(path)!r}", kinds)


def container_from_bytes(
    data: bytes, kind: str | tuple[str, ...], what: str = "the data"
) -> tuple[str, int, dict[str, Any], dict[str, np.ndarray]]:
    """:func:`read_container` of the bytes of :func:`container_bytes` (``what`` names them in
    errors)."""
    kinds = (kind,) if isinstance(kind, str) else tuple(kind)
    if not isinstance(data, bytes | bytearray | memoryview):
        raise TypeError(f"data must be bytes, got {type(data).__name__}")
    return _parse(io.BytesIO(bytes(data)), what, kinds)


def content_digest(kind: str, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> str:
    """SHA-256 (hex) of a container's content in a canonical form.

    The kind and ``meta`` as JSON with sorted keys, then every array by sorted name with its
    dtype, shape and C-order bytes: equal for equal content (a file written again, or its
    bytes read back), different when any number, name or shape differs.
    """
    h = hashlib.sha256()
    h.update(json.dumps([_FORMAT, kind, meta], sort_keys=True, allow_nan=False,
                        separators=(",", ":")).encode())
    for key in sorted(arrays):
        a = np.asarray(arrays[key])
        if a.dtype == object:
            raise TypeError(f"array {key!r}: object arrays have no canonical bytes")
        h.update(json.dumps([key, a.dtype.str, list(a.shape)]).encode())
        h.update(a.tobytes(order="C"))
    return h.hexdigest()


def prefixed(prefix: str, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The arrays under keys ``prefix + key`` (to nest one object's arrays in another's)."""
    return {prefix + k: v for k, v in arrays.items()}


def unprefixed(prefix: str, arrays: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The arrays whose keys start with ``prefix``, without it (inverse of :func:`prefixed`)."""
    return {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}


@contextlib.contextmanager
def one_blas_thread(active: bool = True) -> Iterator[None]:
    """One BLAS thread (threadpoolctl) inside the block while ``active``.

    For work whose BLAS calls are small (level 1-2 on n-vectors, small dense products,
    SuperLU's supernode kernels): a threaded BLAS on busy cores only spins there, at up to
    4-6x the CPU time (benchmarks/README.md: the held Radau loop, AMG-CG, the sweep's cases),
    and the last bits of a sum then do not depend on the thread count.
    """
    if not active:
        yield
        return
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        yield
