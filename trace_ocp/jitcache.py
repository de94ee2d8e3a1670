"""numba's on-disk cache of compiled functions, made tolerant of a full or failing disk.

The compiled kernels (simulator, minimum snap, DoE) use ``cache=True``; the first run after an
install compiles them and writes the cache. numba lets an ``OSError`` from that write (disk
full, a file-size limit, an I/O error) escape from the *call* that triggered the compilation,
which would turn a full disk into a traceback of an unrelated computation. A failed cache write
loses nothing but the cache: the function is compiled and runs, and the next process compiles
it again. numba writes the index before the data and skips an index entry whose data file is
missing, so a failed write leaves the cache consistent.
"""

from __future__ import annotations

from typing import Any

_MARK = "_trace_ocp_tolerant"


def tolerate_cache_write_errors() -> None:
    """Make numba's cache file writer ignore ``OSError`` (idempotent)."""
    from numba.core import caching

    save = caching.IndexDataCacheFile.save
    if getattr(save, _MARK, False):
        return

    def tolerant_save(self: Any, key: Any, data: Any) -> None:
        try:
            save(self, key, data)
        except OSError:
            pass  # the compiled function still runs; only its cache entry is lost

    setattr(tolerant_save, _MARK, True)
    caching.IndexDataCacheFile.save = tolerant_save
