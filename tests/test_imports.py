"""Heavy imports do not leak (STYLE.md item 7): the config, labels, data set, maneuvers and
the learning code stand without the compiled simulator."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("module", ["trace_ocp", "trace_ocp.config", "trace_ocp.labels",
                                    "trace_ocp.dataset", "trace_ocp.maneuvers.waypoints",
                                    "trace_ocp.encounter", "trace_ocp.learn"])
def test_light_modules_do_not_import_numba(module):
    code = (f"import sys, {module}; "
            "print(sorted(m for m in ('numba', 'casadi') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, check=True, timeout=120).stdout
    assert out.strip() == "[]", (module, out)


def test_package_names_import_on_first_use():
    import trace_ocp
    from trace_ocp.encounter import detect

    assert trace_ocp.detect is detect
    assert "sample_encounters" in dir(trace_ocp)
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        trace_ocp.nothing  # noqa: B018


def test_compiled_modules_install_the_cache_write_guard():
    code = ("import trace_ocp.minsnap; from numba.core import caching; "
            "print(getattr(caching.IndexDataCacheFile.save, '_trace_ocp_tolerant', False))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True,
                         text=True, check=True, timeout=120).stdout
    assert out.strip() == "True"
