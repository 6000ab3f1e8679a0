"""On-disk cache of case results: JSON for numbers and settings, ``.npz`` for arrays.

An entry is the pair ``<key>.npz`` (arrays) and ``<key>.json`` (settings, numbers, the
SHA-256 of the numbers and of the ``.npz``), where ``key`` is the SHA-256 of the canonical
JSON of the case's settings together with :data:`SCHEMA_VERSION` and the code version
(:func:`code_version`: every source file the computation imports, and the versions of the
numerical libraries). Both files are written atomically (temporary file in the same
directory, then :func:`os.replace`); the ``.json`` is written last and marks the entry
complete, so an interrupted run leaves either a complete entry or none.

Every file that is not a complete, valid entry written by this schema is *reported* (a
:class:`CacheWarning`) and never used: unparsable JSON, a wrong schema, settings that do not
hash to the file's name, numbers or arrays that do not match their checksums (an edited
number), stray files. A bad entry for a key that is needed is recomputed and overwritten.

Only the process that runs a sweep writes (workers return their results to it), so the
directory needs no locking and no shared filesystem.
"""

from __future__ import annotations

import ast
import functools
import hashlib
import importlib.metadata
import io
import json
import math
import os
import pathlib
import platform
import re
import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["Cache", "CacheWarning", "CachedResult", "SCHEMA_VERSION", "code_version",
           "canonical_json", "source_files"]

#: Bump when the layout of cached results or the meaning of a case's fields changes.
SCHEMA_VERSION = 2
#: The modules whose import closure computes cached results (the case runners).
COMPUTE_MODULES = ("workbench.cases",)
#: Libraries whose versions enter the code version (their numbers are in our results).
_LIBRARIES = ("numpy", "scipy", "casadi", "numba", "pymor")
_PACKAGES = ("problems", "reduction", "hjb", "workbench")
_ENTRY = re.compile(r"^[0-9a-f]{64}\.(json|npz)$")
# "module:attribute" strings name lazy imports (workbench.registry); they count as imports.
_LAZY = re.compile(r"^([A-Za-z_][\w.]*):[A-Za-z_]\w*$")
_ROOT = pathlib.Path(__file__).resolve().parents[1]


class CacheWarning(UserWarning):
    """A file in the cache directory is corrupt, foreign or stale and is not used."""


@dataclass(frozen=True, eq=False)
class CachedResult:
    """A case's result: JSON numbers and named arrays.

    Attributes
    ----------
    numbers : dict
        JSON-ready numbers, strings, lists (non-finite floats allowed).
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
    """Sorted-key, compact, strict JSON: the text the cache key and checksums hash."""
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), allow_nan=False)


# -- the code version ------------------------------------------------------------------------
def _module_file(name: str) -> pathlib.Path | None:
    top = name.split(".")[0]
    if top not in _PACKAGES:
        return None
    parts = name.split(".")
    path = _ROOT.joinpath(*parts)
    if (path / "__init__.py").is_file():
        return path / "__init__.py"
    if path.with_suffix(".py").is_file():
        return path.with_suffix(".py")
    return None


def _walk(tree: ast.AST):
    """``ast.walk`` without the bodies of ``if TYPE_CHECKING:`` (never executed)."""
    todo = [tree]
    while todo:
        node = todo.pop()
        yield node
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            todo.extend(node.orelse)
            continue
        todo.extend(ast.iter_child_nodes(node))


def _imports(path: pathlib.Path, module: str, *, lazy: bool = True) -> set[str]:
    """Modules imported anywhere in a file (top level or inside functions), and the
    ``"module:attribute"`` names of lazy imports; with ``lazy``, for a package's
    ``__init__``, the submodules named in it (the names it loads on first use, for code that
    imports the package itself)."""
    tree = ast.parse(path.read_text(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    out: set[str] = set()
    for node in _walk(tree):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            out.add(mod)
            out.update(f"{mod}.{a.name}" for a in node.names)  # submodules imported by name
        elif isinstance(node, ast.Constant) and isinstance(node.value, str):
            m = _LAZY.match(node.value)
            if m:
                out.add(m.group(1))
            elif lazy and path.name == "__init__.py" and node.value.isidentifier():
                # a lazy package's map of names to its submodules: a submodule it can load
                if _module_file(f"{module}.{node.value}") is not None:
                    out.add(f"{module}.{node.value}")
    return out


@functools.cache
def source_files(modules: tuple[str, ...] = COMPUTE_MODULES) -> tuple[pathlib.Path, ...]:
    """Every source file of this repository that ``modules`` import, transitively
    (parent packages' ``__init__`` included), sorted."""
    seen: dict[str, pathlib.Path] = {}
    expanded: set[str] = set()
    todo = [(m, True) for m in modules]
    while todo:
        name, imported = todo.pop()
        if name in expanded or (name in seen and not imported):
            continue
        path = _module_file(name)
        if path is None:
            continue
        seen[name] = path
        parts = name.split(".")
        # parent packages run their __init__, but their lazy names load only when used
        todo.extend((".".join(parts[:k]), False) for k in range(1, len(parts)))
        todo.extend((m, True) for m in _imports(path, name, lazy=imported))
        if imported:
            expanded.add(name)
    return tuple(sorted(set(seen.values())))


@functools.cache
def code_version() -> str:
    """Fingerprint of the code that computes results: SHA-256 (16 hex digits) over the path
    and content of every file in :func:`source_files` and the versions of Python and of the
    numerical libraries, so a result computed by other code is never reused. Computed once
    per process."""
    h = hashlib.sha256()
    for path in source_files():
        h.update(str(path.relative_to(_ROOT)).encode())
        h.update(path.read_bytes())
    h.update(platform.python_version().encode())
    for lib in _LIBRARIES:
        try:
            h.update(f"{lib}=={importlib.metadata.version(lib)}".encode())
        except importlib.metadata.PackageNotFoundError:
            h.update(f"{lib} absent".encode())
    return h.hexdigest()[:16]


# -- numbers: strict JSON with non-finite floats tagged ---------------------------------------
def _encode(value: Any, where: str) -> Any:
    if isinstance(value, dict):
        out = {}
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"{where}: key {k!r} is a {type(k).__name__}; number keys must be str")
            out[k] = _encode(v, f"{where}[{k!r}]")
        return out
    if isinstance(value, list | tuple):
        return [_encode(v, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        x = float(value)
        return x if math.isfinite(x) else {"__float__": repr(x)}
    if value is None or isinstance(value, str):
        return value
    raise TypeError(f"{where} is a {type(value).__name__} ({value!r:.60}); numbers must be "
                    f"JSON-ready (dict, list, str, bool, int, float, None)")


def _check_settings(value: Any, where: str) -> None:
    """TypeError/ValueError naming the first setting with no canonical JSON form."""
    if isinstance(value, dict):
        for k, v in value.items():
            if not isinstance(k, str):
                raise TypeError(f"{where}: key {k!r} is a {type(k).__name__}; setting keys must be str")
            _check_settings(v, f"{where}[{k!r}]")
    elif isinstance(value, list | tuple):
        for i, v in enumerate(value):
            _check_settings(v, f"{where}[{i}]")
    elif isinstance(value, float) and not math.isfinite(value):
        raise ValueError(f"{where}={value!r} is not finite; a cache key needs finite settings "
                         "(NaN has no canonical JSON form), pass a finite number or None")
    elif not (value is None or isinstance(value, str | bool | int | float)):
        raise TypeError(f"{where} is a {type(value).__name__} ({value!r:.60}); settings must be "
                        f"JSON-ready (dict, list, str, bool, int, float, None)")


def _decode(value: Any) -> Any:
    if isinstance(value, dict):
        if value.keys() == {"__float__"}:
            return float(value["__float__"])
        return {k: _decode(v) for k, v in value.items()}
    if isinstance(value, list):
        return [_decode(v) for v in value]
    return value


def _sha(text: str | bytes) -> str:
    return hashlib.sha256(text.encode() if isinstance(text, str) else text).hexdigest()


def _write_atomic(path: pathlib.Path, data: bytes) -> None:
    """``problems.io.replace_file``: temporary file, fsync, rename; never over a non-regular file."""
    from problems import replace_file

    replace_file(path, lambda fh: fh.write(data), prefix=".tmp-")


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
    Instances hold no results in memory (every :meth:`load` reads the disk).
    """

    def __init__(self, directory: str | os.PathLike, *, version: str | None = None):
        self.directory = pathlib.Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.version = code_version() if version is None else str(version)

    def __repr__(self) -> str:
        return f"Cache({str(self.directory)!r}, version={self.version!r})"

    # -- keys -----------------------------------------------------------------------
    def _envelope(self, settings: dict) -> dict:
        return {"schema": SCHEMA_VERSION, "code": self.version, "settings": settings}

    def key(self, settings: dict) -> str:
        """SHA-256 hex digest of the canonical JSON of settings, schema and code version.

        Raises
        ------
        TypeError, ValueError
            A setting that has no canonical JSON form (not JSON-ready, or a non-finite
            float), named by its key.
        """
        _check_settings(settings, "settings")
        return _sha(canonical_json(self._envelope(settings)))

    def paths(self, key: str) -> tuple[pathlib.Path, pathlib.Path]:
        """``(<key>.json, <key>.npz)``."""
        return self.directory / f"{key}.json", self.directory / f"{key}.npz"

    # -- store / load -----------------------------------------------------------------
    def store(self, settings: dict, numbers: dict, arrays: dict | None = None) -> str:
        """Write an entry atomically (arrays first, JSON last); returns the key.

        Raises
        ------
        TypeError
            Before writing anything, if a number is not JSON-ready or an array has dtype
            object (both named by their key). Non-finite floats are stored.
        OSError
            If the directory cannot be written (nothing is left behind).
        """
        key = self.key(settings)
        if not isinstance(numbers, dict):
            raise TypeError(f"numbers must be a dict of str keys, got {type(numbers).__name__}")
        if arrays is not None and not isinstance(arrays, Mapping):
            raise TypeError(f"arrays must be a mapping of names to arrays (or None), got "
                            f"{type(arrays).__name__}")
        encoded = _encode(numbers, "numbers")
        packed = {}
        for name, value in (arrays or {}).items():
            a = np.asarray(value)
            if a.dtype.hasobject:
                raise TypeError(f"arrays[{name!r}] has dtype object (ragged or mixed data); the cache "
                                "stores numeric and string arrays only, convert it first")
            packed[name] = a
        numbers_text = canonical_json(encoded)
        buf = io.BytesIO()
        np.savez(buf, **packed)
        data = buf.getvalue()
        jpath, npath = self.paths(key)
        doc = dict(self._envelope(settings), key=key, numbers=encoded,
                   numbers_sha256=_sha(numbers_text), npz_sha256=_sha(data))
        _write_atomic(npath, data)
        try:
            _write_atomic(jpath, canonical_json(doc).encode())
        except BaseException:
            npath.unlink(missing_ok=True)
            raise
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
        return CachedResult(numbers=_decode(doc["numbers"]), arrays=arrays, cached=True, key=key)

    def _read(self, jpath: pathlib.Path) -> tuple[dict | None, str | None]:
        try:
            doc = json.loads(jpath.read_text())
        except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
            return None, f"unreadable JSON ({type(exc).__name__}: {exc})"
        fields = {"schema", "code", "settings", "numbers", "key", "npz_sha256", "numbers_sha256"}
        if not isinstance(doc, dict) or not fields <= doc.keys():
            if isinstance(doc, dict) and "schema" in doc and doc["schema"] != SCHEMA_VERSION:
                return None, f"schema {doc['schema']!r}, this code writes {SCHEMA_VERSION}"
            return None, "not a workbench cache entry (missing fields)"
        if doc["schema"] != SCHEMA_VERSION:
            return None, f"schema {doc['schema']!r}, this code writes {SCHEMA_VERSION}"
        if doc["key"] != jpath.stem:
            return None, f"its key {str(doc['key'])[:12]}... does not match its file name"
        if _sha(canonical_json({k: doc[k] for k in ("schema", "code", "settings")})) != jpath.stem:
            return None, "its settings do not hash to its file name"
        try:
            ok = _sha(canonical_json(doc["numbers"])) == doc["numbers_sha256"]
        except ValueError:  # a bare NaN typed into the file
            ok = False
        if not ok:
            return None, "its numbers do not match their checksum (edited?)"
        return doc, None

    def _arrays(self, npath: pathlib.Path, sha: str) -> tuple[dict, str | None]:
        try:
            data = npath.read_bytes()
        except OSError:
            return {}, "its .npz arrays are missing"
        if _sha(data) != sha:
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
            ``'valid'`` (keys of complete entries of this schema and code version),
            ``'stale'`` (valid entries of another code version: harmless, never matched),
            ``'corrupt'`` and ``'foreign'`` (file names); each corrupt or foreign file gets a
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
