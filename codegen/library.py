"""The C library of any model set and policy, generated and built on demand (``decide --backend
c --models DIR --policy NAME``, docs/onboard.md "Any set").

The sources are generated into the onboard cache directory (:func:`trace_ocp.decide.onboard.
cache_dir`) under a name made of their own hash, so the same set and policy reuse one
directory, and :func:`trace_ocp.decide.onboard.load` builds and caches the shared object by
the hash of those sources: a second call with the same set compiles nothing.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

from codegen.generate import DATA_FILE, FIXED_FILES, DecisionSpec, generate

__all__ = ["library_for", "sources_for"]


def sources_for(models: Any, policy: Any, source: str) -> Path:
    """The generated C sources of ``models`` (a :class:`trace_ocp.learn.DecisionModels`) with
    ``policy`` (a :class:`trace_ocp.decide.decide.DecisionPolicy`), ``source`` naming the set
    in the data file's comments; their directory in the onboard cache."""
    from trace_ocp.decide.onboard import cache_dir

    root = cache_dir()
    root.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix="src-tmp-", dir=root))
    try:
        generate(DecisionSpec.from_models(models, source, policy), tmp)
        digest = hashlib.sha256()
        for rel in sorted((*FIXED_FILES, DATA_FILE)):
            digest.update(str(rel).encode() + b"\0" + (tmp / rel).read_bytes() + b"\0")
        out = root / f"src-{digest.hexdigest()[:16]}"
        if not out.is_dir():
            # A rename is atomic: a concurrent call either finds the whole directory or
            # renames its own identical copy.
            try:
                os.rename(tmp, out)
            except OSError:
                if not out.is_dir():
                    raise
        return out
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)


def library_for(models: Any, policy: Any, source: str, precision: str = "double") -> Any:
    """:func:`sources_for` built and loaded (a :class:`trace_ocp.decide.onboard.
    OnboardLibrary`) in ``precision`` 'double' or 'float'."""
    from trace_ocp.decide import onboard

    return onboard.load(sources_for(models, policy, source), precision=precision)
