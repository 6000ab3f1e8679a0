"""On-disk cache of experiment results: JSON for numbers and settings, ``.npz`` for arrays.

An entry is the pair ``<key>.npz`` (arrays) and ``<key>.json`` (settings, numbers, the
SHA-256 of the ``.npz``), where ``key`` is the SHA-256 of the canonical JSON of the case's
settings together with :data:`SCHEMA_VERSION` and the code version (a fingerprint of the
pipeline's source, :func:`code_version`). Both files are written atomically (temporary file
in the same directory, then :func:`os.replace`); the ``.json`` is written last and marks the
entry complete, so an interrupted run leaves either a complete entry or none (at worst a
``.tmp-*`` file or an orphan ``.npz``, which are reported and ignored).

Every file that is not a complete, valid entry written by this schema is *reported* (a
:class:`CacheWarning`) and never used: unparsable JSON, a wrong schema, settings that do not
hash to the file's name, a missing or altered ``.npz``, stray files. A bad entry for a key
that is needed is recomputed and overwritten.
"""

from __future__ import annotations

import functools
import hashlib
import io
import json
import os
import pathlib
import re
import tempfile
import warnings
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Cache", "CacheWarning", "CachedResult", "SCHEMA_VERSION", "code_version", "canonical_json"]

#: Bump when the layout of cached results or the meaning of a case's fields changes.
SCHEMA_VERSION = 1
#: Source that computes results: these packages, and the workbench modules that run cases
#: (not the report, figures, command line or this cache, whose edits change no number).
_PACKAGES = ("problems", "reduction", "hjb")
_WORKBENCH_COMPUTE = ("settings.py", "pipeline.py", "feedback.py", "table1.py", "table2.py",
                      "openloop.py")
_ENTRY = re.compile(r"^[0-9a-f]{64}\.(json|npz)$")


class CacheWarning(UserWarning):
    """A file in the cache directory is corrupt, foreign or stale and is not used."""


@dataclass(frozen=True, eq=False)
class CachedResult:
    """A case's result: JSON numbers and named arrays.

    Attributes
    ----------
    numbers : dict
        JSON-ready numbers, strings, lists.
    arrays : dict of str to ndarray
    cached : bool
        True if loaded from the cache (not computed in this run).
    key : str
    """

    numbers: dict
    arrays: dict = field(default_factory=dict)
    cached: bool = False
    key: str = ""


def canonical_json(obj: Any) -> str:
    """Sorted-key, compact JSON: the text the cache key hashes."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


@functools.cache
def code_version() -> str:
    """Fingerprint of the code that computes results: SHA-256 (16 hex digits) over the
    ``.py`` files of ``problems``, ``reduction``, ``hjb`` and the computing modules of
    ``workbench`` (path and content), so a result computed by other code is never reused.
    Computed once per process."""
    root = pathlib.Path(__file__).resolve().parents[1]
    files = [p for pkg in _PACKAGES for p in sorted((root / pkg).rglob("*.py"))]
    files += [root / "workbench" / name for name in _WORKBENCH_COMPUTE]
    h = hashlib.sha256()
    for path in files:
        h.update(str(path.relative_to(root)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _write_atomic(path: pathlib.Path, data: bytes) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=".tmp-", suffix=path.suffix)
    try:
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


class Cache:
    """Results on disk under ``directory``, keyed by settings.

    Parameters
    ----------
    directory : path
        Created if missing.
    version : str, optional
        Code version mixed into every key; default :func:`code_version`.

    Notes
    -----
    Instances hold no results in memory (every :meth:`load` reads the disk), so worker
    processes and the parent see the same state.
    """

    def __init__(self, directory: str | os.PathLike, *, version: str | None = None):
        self.directory = pathlib.Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.version = code_version() if version is None else str(version)

    def __repr__(self) -> str:
        return f"Cache({str(self.directory)!r}, version={self.version!r})"

    def __reduce__(self):
        return (_rebuild, (str(self.directory), self.version))

    # -- keys -----------------------------------------------------------------------
    def _envelope(self, settings: dict) -> dict:
        return {"schema": SCHEMA_VERSION, "code": self.version, "settings": settings}

    def key(self, settings: dict) -> str:
        """SHA-256 hex digest of the canonical JSON of settings, schema and code version."""
        return hashlib.sha256(canonical_json(self._envelope(settings)).encode()).hexdigest()

    def paths(self, key: str) -> tuple[pathlib.Path, pathlib.Path]:
        """``(<key>.json, <key>.npz)``."""
        return self.directory / f"{key}.json", self.directory / f"{key}.npz"

    # -- store / load -----------------------------------------------------------------
    def store(self, settings: dict, numbers: dict, arrays: dict | None = None) -> str:
        """Write an entry atomically (arrays first, JSON last); returns the key."""
        key = self.key(settings)
        jpath, npath = self.paths(key)
        buf = io.BytesIO()
        np.savez(buf, **{k: np.asarray(v) for k, v in (arrays or {}).items()})
        data = buf.getvalue()
        _write_atomic(npath, data)
        doc = dict(self._envelope(settings), key=key, numbers=numbers,
                   npz_sha256=hashlib.sha256(data).hexdigest())
        _write_atomic(jpath, canonical_json(doc).encode())
        return key

    def load(self, settings: dict) -> CachedResult | None:
        """The entry for ``settings``, or None if absent. A present but invalid entry is
        reported with a :class:`CacheWarning` and treated as absent."""
        key = self.key(settings)
        jpath, npath = self.paths(key)
        if not jpath.exists():
            if npath.exists():
                self._warn(npath, "orphan arrays without their .json (interrupted write?); ignored")
            return None
        doc, problem = self._read(jpath)
        if problem is None and doc["settings"] != json.loads(canonical_json(settings)):
            problem = "its settings differ from the ones that hash to its name"
        if problem is None:
            arrays, problem = self._arrays(npath, doc["npz_sha256"])
        if problem is not None:
            self._warn(jpath, f"{problem}; not used, recomputing")
            return None
        return CachedResult(numbers=doc["numbers"], arrays=arrays, cached=True, key=key)

    def _read(self, jpath: pathlib.Path) -> tuple[dict | None, str | None]:
        try:
            doc = json.loads(jpath.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            return None, f"unreadable JSON ({type(exc).__name__}: {exc})"
        if not isinstance(doc, dict) or not {"schema", "code", "settings", "numbers", "key", "npz_sha256"} <= doc.keys():
            return None, "not a workbench cache entry (missing fields)"
        if doc["schema"] != SCHEMA_VERSION:
            return None, f"schema {doc['schema']!r}, this code writes {SCHEMA_VERSION}"
        if doc["key"] != jpath.stem:
            return None, f"its key {str(doc['key'])[:12]}... does not match its file name"
        h = hashlib.sha256(canonical_json({k: doc[k] for k in ("schema", "code", "settings")}).encode())
        if h.hexdigest() != jpath.stem:
            return None, "its settings do not hash to its file name"
        return doc, None

    def _arrays(self, npath: pathlib.Path, sha: str) -> tuple[dict, str | None]:
        try:
            data = npath.read_bytes()
        except OSError:
            return {}, "its .npz arrays are missing"
        if hashlib.sha256(data).hexdigest() != sha:
            return {}, "its .npz arrays do not match the checksum in the .json"
        try:
            with np.load(io.BytesIO(data), allow_pickle=False) as z:
                return {k: z[k] for k in z.files}, None
        except Exception as exc:  # noqa: BLE001 - any unreadable file is reported, not raised
            return {}, f"unreadable .npz ({type(exc).__name__}: {exc})"

    # -- inspection -------------------------------------------------------------------
    def scan(self) -> dict[str, list[str]]:
        """Classify every file in the directory, warning about each bad one.

        Returns
        -------
        dict
            ``'valid'`` (keys of complete entries of this schema), ``'stale'`` (valid
            entries of another code version: harmless, never matched), ``'corrupt'`` and
            ``'foreign'`` (file names); each corrupt or foreign file gets a
            :class:`CacheWarning`.
        """
        out: dict[str, list[str]] = {"valid": [], "stale": [], "corrupt": [], "foreign": []}
        names = sorted(p.name for p in self.directory.iterdir())
        for name in names:
            path = self.directory / name
            if not _ENTRY.match(name):
                reason = ("leftover temporary file of an interrupted write" if name.startswith(".tmp-")
                          else "not a cache entry")
                self._warn(path, f"{reason}; ignored")
                out["foreign"].append(name)
                continue
            stem, ext = name.split(".")
            if ext == "npz":
                if f"{stem}.json" not in names:
                    self._warn(path, "orphan arrays without their .json (interrupted write?); ignored")
                    out["foreign"].append(name)
                continue
            doc, problem = self._read(path)
            if problem is None:
                _, problem = self._arrays(self.directory / f"{stem}.npz", doc["npz_sha256"])
            if problem is not None:
                self._warn(path, f"{problem}; ignored")
                out["corrupt"].append(name)
            elif doc["code"] != self.version:
                out["stale"].append(stem)
            else:
                out["valid"].append(stem)
        return out

    def _warn(self, path: pathlib.Path, message: str) -> None:
        warnings.warn(f"cache file {path}: {message}", CacheWarning, stacklevel=3)


def _rebuild(directory: str, version: str) -> Cache:
    return Cache(directory, version=version)
