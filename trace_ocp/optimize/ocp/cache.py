"""Built IPOPT solvers kept on disk across processes (docs/optimal-control.md, "Solver cache").

Building a maneuver NLP is a one-off cost per process that dwarfs one solve: CasADi derives
the exact Jacobian and Hessian of the collocation NLP (1.5 million SX instructions, ~2 s), and
shooting compiles its RK4 step and the step's derivatives to C (~4 s). This module stores what
the build produced — CasADi Functions (``Function.save``: the ``nlpsol`` with its derivative
functions; shooting's compiled code embedded, ``jit_serialize="embed"``) and the small layout
that goes with them (JSON) — so that a later process loads it instead of building it.

Where. ``$TRACE_OCP_CACHE_DIR`` if set (``off`` disables the disk cache), else
``$XDG_CACHE_HOME/trace-ocp``, else ``~/.cache/trace-ocp``; entries go to its ``solvers/``.

Key. Everything that changes the built Functions: the entry kind, strategy, dimension, the
config's digest (:meth:`~trace_ocp.config.TraceConfig.digest`), the transcription settings and
their IPOPT options (shooting: also its RK4 grid), the code version (package version and a hash
of the source files that define the NLP, :data:`NLP_SOURCES`), CasADi's version and the machine
architecture (shooting's entries hold machine code). The entry's directory name is a hash of
the key; the key itself is stored in the entry and compared on load.

Safety. An entry is written to a private temporary directory and renamed into place whole, so
two processes building the same key never mix their files (the first rename wins; the loser's
copy is discarded). Every file's size and CRC-32 are in the entry's ``meta.json`` and checked
before CasADi reads a byte (a damaged file could crash CasADi's reader); an entry that is
incomplete, damaged, from another key or that CasADi refuses is removed and rebuilt, never
used. A directory that cannot be written leaves the solver built in memory, as without cache.

Size. After each store, least recently used entries (a load touches its ``meta.json``) are
evicted until the cache fits ``$TRACE_OCP_CACHE_MAX_MB`` (default :data:`DEFAULT_MAX_MB`), and a
dead writer's temporary directories are removed (:func:`prune`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import platform
import shutil
import threading
import time
import uuid
import zlib
from collections.abc import Callable
from functools import lru_cache
from pathlib import Path
from typing import Any, TypeVar

import casadi as ca

CACHE_ENV = "TRACE_OCP_CACHE_DIR"
DISABLED = "off"
# The solver cache's size cap in MB, and its default: a campaign with SC and DC by
# collocation fills ~500 MB, and every edit of an NLP source adds a new set (the old one stays
# until evicted), so 2 GB keeps about four sets. Least recently used entries go first.
CACHE_MAX_ENV = "TRACE_OCP_CACHE_MAX_MB"
DEFAULT_MAX_MB = 2048.0
# A temporary or trash directory this old is a dead writer's (a store takes seconds).
STALE_TMP_S = 3600.0
# Bumped when the entry layout (meta.json fields, file naming) changes.
FORMAT_VERSION = 1
META_FILE = "meta.json"
# The modules whose source defines a built NLP, relative to the package: the transcriptions,
# the problem statement and what it calls symbolically (maneuver geometry, minimum snap, the
# quadrotor's closed loop, the config). tests/test_cache.py checks that every module these
# import is listed.
NLP_SOURCES = (
    "config.py",
    "encounter.py",
    "envelope.py",
    "jitcache.py",
    "maneuvers/waypoints.py",
    "minsnap/__init__.py",
    "minsnap/numeric.py",
    "minsnap/symbolic.py",
    "minsnap/system.py",
    "optimize/ocp/cache.py",
    "optimize/ocp/collocation.py",
    "optimize/ocp/ipopt.py",
    "optimize/ocp/problem.py",
    "optimize/ocp/sampling.py",
    "optimize/ocp/shooting.py",
    "sim/quadrotor/__init__.py",
    "sim/quadrotor/controller.py",
    "sim/quadrotor/dynamics.py",
    "sim/quadrotor/simulator.py",
)

# CasADi's nlpsol construction (and its plugin loader) is not thread-safe: with a cold cache,
# a preload thread building one NLP while the main thread built another crashed 7 of 49 `solve`
# runs (segmentation faults, heap corruption). Every build and every read of a compiled NLP in
# this process holds this lock (re-entrant: a build may read or build a part); solves do not,
# so a preload still reads the next NLP while the current one is solved. Across processes the
# entries are written to a private directory and renamed into place (:func:`store_entry`).
BUILD_LOCK = threading.RLock()

T = TypeVar("T")
Functions = dict[str, Any]


def cache_root() -> Path | None:
    """The cache directory (not created here), or None when ``$TRACE_OCP_CACHE_DIR=off``."""
    override = os.environ.get(CACHE_ENV)
    if override is not None and override != "":
        return None if override.strip().lower() == DISABLED else Path(override).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path.home() / ".cache"
    return base / "trace-ocp"


@lru_cache(maxsize=1)
def code_version() -> str:
    """``<package version>+nlp.<12 hex>``: the package version and a hash of the
    :data:`NLP_SOURCES` files (path and content)."""
    import trace_ocp

    root = Path(trace_ocp.__file__).resolve().parent
    digest = hashlib.sha256()
    for rel in NLP_SOURCES:
        digest.update(rel.encode())
        digest.update(b"\0")
        digest.update((root / rel).read_bytes())
        digest.update(b"\0")
    return f"{trace_ocp.__version__}+nlp.{digest.hexdigest()[:12]}"


def max_bytes() -> float:
    """The cache's size cap in bytes (``$TRACE_OCP_CACHE_MAX_MB``, default
    :data:`DEFAULT_MAX_MB`)."""
    raw = os.environ.get(CACHE_MAX_ENV, "").strip()
    if not raw:
        return DEFAULT_MAX_MB * 1e6
    try:
        mb = float(raw)
    except ValueError:
        mb = float("nan")
    if not (mb > 0.0 and mb < float("inf")):
        raise ValueError(f"{CACHE_MAX_ENV}: must be a positive number of MB, got {raw!r}")
    return mb * 1e6


def _entry_bytes(path: Path) -> int:
    try:
        return sum(f.stat().st_size for f in path.iterdir() if f.is_file())
    except OSError:
        return 0


def prune(solvers: Path, keep: Path | None = None) -> int:
    """Evict least recently used entries (by their ``meta.json``'s mtime, which a load
    touches) until the cache is within :func:`max_bytes`, never ``keep``; also remove a dead
    writer's leftovers. Returns how many entries were removed."""
    cap = max_bytes()
    now = time.time()
    entries = []
    try:
        children = list(solvers.iterdir())
    except OSError:
        return 0
    for path in children:
        if not path.is_dir():
            continue
        if path.name.startswith("."):
            try:
                stale = now - path.stat().st_mtime > STALE_TMP_S
            except OSError:
                continue
            if stale:
                shutil.rmtree(path, ignore_errors=True)
            continue
        try:
            used = (path / META_FILE).stat().st_mtime
        except OSError:
            used = 0.0  # no meta: not a usable entry, evicted first
        entries.append((used, path, _entry_bytes(path)))
    total = sum(size for _, _, size in entries)
    removed = 0
    for _, path, size in sorted(entries, key=lambda e: e[0]):
        if total <= cap:
            break
        if keep is not None and path == keep:
            continue
        _discard(path)
        total -= size
        removed += 1
    return removed


def _canonical(value: Any) -> str:
    return json.dumps(value, sort_keys=True, separators=(",", ":"), default=repr)


def solver_key(kind: str, **parts: Any) -> dict[str, Any]:
    """The full key of one entry: ``parts`` (strategy, dim, config digest, settings, …) plus
    what every entry depends on (code and CasADi versions, architecture, entry format)."""
    key = {"kind": kind, **parts, "code_version": code_version(),
           "casadi_version": ca.__version__, "machine": platform.machine(),
           "format": FORMAT_VERSION}
    # A round trip through JSON, so that the key compares equal to the one read back.
    return json.loads(_canonical(key))


def transcription_key(kind: str, strategy: Any, dim: int, config: Any, settings: Any,
                      **extra: Any) -> dict[str, Any]:
    """The key of a transcription's solver: :func:`solver_key` of the strategy, dimension,
    config digest, settings (all fields) and the IPOPT options they resolve to, and ``extra``."""
    return solver_key(kind, strategy=strategy.value, dim=int(dim), config=config.digest(),
                      settings=dataclasses.asdict(settings), ipopt=settings.ipopt_options(),
                      **extra)


def entry_name(key: dict[str, Any]) -> str:
    """Directory name of an entry: readable kind, then a hash of the whole key."""
    digest = hashlib.sha256(_canonical(key).encode()).hexdigest()[:24]
    return f"{key['kind']}-{digest}"


def _discard(path: Path) -> None:
    """Remove an entry: renamed out of the way first, so no reader sees it half-deleted."""
    trash = path.with_name(f".trash-{uuid.uuid4().hex}")
    try:
        path.rename(trash)
    except OSError:
        return  # already gone (another process discarded it)
    shutil.rmtree(trash, ignore_errors=True)


class CacheEntryError(RuntimeError):
    """A deferred file of an entry could not be loaded (the entry has been removed)."""


def _crc32(path: Path) -> int:
    crc = 0
    with path.open("rb") as fh:
        while chunk := fh.read(1 << 22):
            crc = zlib.crc32(chunk, crc)
    return crc


def _load_file(directory: Path, name: str, info: dict[str, Any]) -> Any:
    path = directory / f"{name}.casadi"
    if path.stat().st_size != info["size"] or _crc32(path) != info["crc32"]:
        raise ValueError(f"{path.name}: size or checksum mismatch")
    # Function.load, not deserialize from a string: 1.3 s against 1.7 s for 127 MB.
    with BUILD_LOCK:
        fn = ca.Function.load(str(path))
    if fn.is_null():
        raise ValueError(f"{path.name}: not a saved Function")
    return fn


def load_entry(directory: Path, key: dict[str, Any], deferred: tuple[str, ...] = ()
               ) -> tuple[dict[str, Any], Functions] | None:
    """(metadata, Functions) of a complete, intact entry for ``key``; None if there is none.
    A damaged or foreign entry is removed (and None returned). Files named in ``deferred`` are
    not read now: their value is a function that reads (and checks) them when called, raising
    :class:`CacheEntryError` (and removing the entry) if that fails."""
    meta_path = directory / META_FILE
    if not meta_path.is_file():
        if directory.exists():
            _discard(directory)  # a directory without its meta is not an entry
        return None
    try:
        meta = json.loads(meta_path.read_text())
        if meta.get("key") != key:
            raise ValueError("key mismatch")
        files = meta["files"]
        functions: Functions = {}
        for name, info in files.items():
            if name in deferred:
                if not (directory / f"{name}.casadi").is_file():
                    raise ValueError(f"{name}: missing")
                functions[name] = _deferred(directory, name, info)
            else:
                functions[name] = _load_file(directory, name, info)
        if any(name not in functions for name in deferred):
            raise ValueError("deferred file missing from the entry")
        return meta["data"], functions
    except (OSError, ValueError, KeyError, TypeError, RuntimeError):
        _discard(directory)
        return None


def _deferred(directory: Path, name: str, info: dict[str, Any]) -> Callable[[], Any]:
    def load() -> Any:
        try:
            return _load_file(directory, name, info)
        except (OSError, ValueError, KeyError, TypeError, RuntimeError) as exc:
            _discard(directory)
            raise CacheEntryError(f"{directory.name}/{name}: {exc}") from None
    return load


def store_entry(directory: Path, key: dict[str, Any], data: dict[str, Any],
                functions: Functions) -> bool:
    """Write an entry atomically (temporary directory, one rename); False if it could not be
    written (read-only or full disk: the caller keeps its in-memory build)."""
    tmp = directory.with_name(f".tmp-{uuid.uuid4().hex}")
    try:
        tmp.mkdir(parents=True)
        files = {}
        for name, fn in functions.items():
            path = tmp / f"{name}.casadi"
            fn.save(str(path))
            files[name] = {"size": path.stat().st_size, "crc32": _crc32(path)}
        (tmp / META_FILE).write_text(json.dumps({"key": key, "files": files, "data": data}))
        try:
            tmp.rename(directory)
        except OSError:
            if not (directory / META_FILE).is_file():
                raise
            # Another process stored the same key first: its entry is as good as ours.
        return True
    except (OSError, RuntimeError, ValueError):
        return False
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def cached(key: dict[str, Any], build: Callable[[], T],
           dump: Callable[[T], tuple[dict[str, Any], Functions]],
           restore: Callable[[dict[str, Any], Functions], T],
           deferred: tuple[str, ...] = ()) -> tuple[T, float, bool]:
    """The object for ``key``: restored from the disk cache, else built (and stored).

    Returns (object, seconds spent — the load time when restored, the build and store time
    otherwise —, restored?). ``dump`` turns a built object into JSON-ready data and named
    CasADi Functions, ``restore`` turns those back into an equivalent object; the Functions
    named in ``deferred`` reach ``restore`` as loaders (:func:`load_entry`).
    """
    with BUILD_LOCK:
        return _cached(key, build, dump, restore, deferred)


def _cached(key: dict[str, Any], build: Callable[[], T],
            dump: Callable[[T], tuple[dict[str, Any], Functions]],
            restore: Callable[[dict[str, Any], Functions], T],
            deferred: tuple[str, ...]) -> tuple[T, float, bool]:
    root = cache_root()
    directory = None if root is None else root / "solvers" / entry_name(key)
    if directory is not None and directory.exists():
        t0 = time.perf_counter()
        entry = load_entry(directory, key, deferred)
        if entry is not None:
            try:
                obj = restore(*entry)
            except (KeyError, ValueError, TypeError, RuntimeError):
                _discard(directory)  # readable files, unusable content: rebuild
            else:
                with contextlib.suppress(OSError):  # the LRU stamp; a read-only cache has none
                    os.utime(directory / META_FILE)
                return obj, time.perf_counter() - t0, True
    t0 = time.perf_counter()
    obj = build()
    if directory is not None and store_entry(directory, key, *dump(obj)):
        prune(directory.parent, keep=directory)
    return obj, time.perf_counter() - t0, False


def nlpsol(name: str, plugin: str, problem: Any, options: dict[str, Any]) -> Any:
    """``casadi.nlpsol`` under :data:`BUILD_LOCK`: every NLP of the package is built here."""
    with BUILD_LOCK:
        return ca.nlpsol(name, plugin, problem, options)


def peek(key: dict[str, Any]) -> dict[str, Any] | None:
    """The JSON data of the entry for ``key`` without loading (or checking) its Functions;
    None if there is no readable entry."""
    root = cache_root()
    if root is None:
        return None
    try:
        meta = json.loads((root / "solvers" / entry_name(key) / META_FILE).read_text())
        return meta["data"] if meta.get("key") == key else None
    except (OSError, ValueError, KeyError, TypeError):
        return None


def clear() -> int:
    """Remove every stored solver; returns how many entries there were."""
    root = cache_root()
    solvers = None if root is None else root / "solvers"
    if solvers is None or not solvers.is_dir():
        return 0
    entries = [p for p in solvers.iterdir() if p.is_dir() and not p.name.startswith(".")]
    for path in entries:
        _discard(path)
    return len(entries)


def slices_to_json(slices: dict[str, slice]) -> dict[str, list[int]]:
    return {name: [s.start, s.stop] for name, s in slices.items()}


def slices_from_json(data: dict[str, list[int]]) -> dict[str, slice]:
    return {name: slice(int(a), int(b)) for name, (a, b) in data.items()}
