"""A cold solver cache never crashes: concurrent NLP builds in threads and in processes.

CasADi's ``nlpsol`` construction is not thread-safe; a preload thread building one NLP while
the main thread built another crashed `solve` runs with a cold cache (seen: segmentation
faults). Every build and read of a compiled NLP now holds ``cache.BUILD_LOCK``, and processes
sharing one cache directory write entries atomically. Here two processes (one building two
NLPs in two threads at once, both building one of them) share one new cache directory; each
must finish cleanly (a crash is a negative return code of the subprocess), and the entries they
left must restore.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

# argv[1]: the strategies this process builds, one thread each.
BUILD_IN_THREADS = """
import sys
import threading
from trace_ocp.maneuvers.waypoints import Strategy
from trace_ocp.optimize.ocp import collocation
errors = []
def build(strategy):
    try:
        collocation.get_solver(strategy, 2)[0].prepare_solve()
    except Exception as exc:
        errors.append(repr(exc))
threads = [threading.Thread(target=build, args=(Strategy(s),)) for s in sys.argv[1:]]
for t in threads:
    t.start()
for t in threads:
    t.join()
print("errors", errors)
"""

# A third process may only restore: building an NLP would raise.
RESTORE = """
from trace_ocp.maneuvers.waypoints import Strategy
from trace_ocp.optimize.ocp import collocation
def no_build(*args, **kwargs):
    raise AssertionError("built instead of restored")
collocation.CollocationSolver.__init__ = no_build
for s in (Strategy.SC, Strategy.DC):
    collocation.get_solver(s, 2)[0].prepare_solve()
    print(s.value, "restored")
"""


def _env(cache_dir: Path) -> dict[str, str]:
    return {**os.environ, "TRACE_OCP_CACHE_DIR": str(cache_dir), "OMP_NUM_THREADS": "1",
            "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}


def test_threads_and_processes_build_one_cold_cache_without_a_crash(tmp_path: Path) -> None:
    cache_dir = tmp_path / "cache"
    # Both processes build SC (the same entry, renamed into place once), the first DC too.
    procs = [subprocess.Popen([sys.executable, "-c", BUILD_IN_THREADS, *strategies], cwd=ROOT,
                              env=_env(cache_dir), stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True)
             for strategies in (("SC", "DC"), ("SC",))]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (out, err) in zip(procs, outs, strict=True):
        assert p.returncode == 0, (p.returncode, err[-2000:])
        assert out.strip() == "errors []", out
    entries = sorted(p.name for p in (cache_dir / "solvers").iterdir())
    assert len(entries) == 2, entries  # one entry per NLP, whichever process renamed first
    done = subprocess.run([sys.executable, "-c", RESTORE], cwd=ROOT, env=_env(cache_dir),
                          capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr[-2000:]
    assert done.stdout.split() == ["SC", "restored", "DC", "restored"]
