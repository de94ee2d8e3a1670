"""Test-session setup shared by every test module: one session-wide scratch directory for the
on-disk caches, so that no test reads or writes the user's caches and the suite always starts
cold (what a fresh clone and CI see).

* The solver cache (:mod:`trace_ocp.optimize.ocp.cache`) is off (``$TRACE_OCP_CACHE_DIR=off``):
  NLPs are built in each process and kept in its memory. Storing every NLP the suite builds
  (127 MB for a collocation NLP, 1.6 GB for a whole run) cost more than the subprocesses saved
  by loading them: the suite took 467 s with the session cache on, and four IPOPT tests of
  tests/test_ocp.py 54 s against 27 s with it off. Tests of the cache itself, of a cold cache
  and of the campaign's reuse point ``$TRACE_OCP_CACHE_DIR`` at directories of their own.
* The onboard C library (:mod:`trace_ocp.decide.onboard`) is built once per precision into
  ``<scratch>/onboard``, not into ``~/.cache``.
* numba's cache of compiled kernels stays where ``$NUMBA_CACHE_DIR`` says (numba reads it once,
  at import, before this file could change it; default: ``__pycache__`` beside the sources).
  ``.ci/run`` sets it to a fresh directory, so CI compiles every kernel cold.
* Where ``$PYTHONDONTWRITEBYTECODE`` is set (nothing written beside the sources), the suite and
  its subprocesses (CLI runs, campaign drivers and workers: dozens) would compile trace_ocp and
  rewrite the tests from source again at every start; they write and share their bytecode
  under ``trace-ocp-pycache-<uid>`` in the system's temporary directory instead
  (``$PYTHONPYCACHEPREFIX``), still nothing beside the sources.

The scratch directory is removed when the session ends; subprocesses inherit the variables.

The latency benchmarks (tests/benchmarks) run on request: when a path into that folder is on
the command line, or with ``--benchmark-enable`` / ``--benchmark-only``; ``python -m pytest``
alone leaves them out (what they exercise has its own tests; timing it is their only point).
"""

from __future__ import annotations

import os
import shutil
import sys
import tempfile
from pathlib import Path

import pytest

# One BLAS thread for the session and its subprocesses, set before casadi or numpy load their
# OpenBLAS: with several threads the order of BLAS sums follows the core count, and IPOPT's
# iteration counts with it (a warm re-solve took 7 iterations against a cold one's 6 in a CI
# run, 6 against more in every other); two xdist workers on two cores need no more threads.
for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

# The variables this file sets, and the subdirectory of the scratch directory each names.
SCRATCH_DIRS = {"TRACE_OCP_ONBOARD_DIR": "onboard"}
BENCHMARKS = Path(__file__).resolve().parent / "benchmarks"
_scratch: Path | None = None


def pytest_configure(config: pytest.Config) -> None:
    """Turn the solver cache off and point the other caches at a fresh scratch directory
    before any test module is imported (a user's ``$TRACE_OCP_CACHE_DIR`` is overridden on
    purpose: tests never touch it)."""
    global _scratch
    _scratch = Path(tempfile.mkdtemp(prefix="trace-ocp-tests-"))
    os.environ["TRACE_OCP_CACHE_DIR"] = "off"
    for name, sub in SCRATCH_DIRS.items():
        os.environ[name] = str(_scratch / sub)
    if os.environ.pop("PYTHONDONTWRITEBYTECODE", ""):
        # Outside the tree and kept between sessions (the system's temporary directory), so
        # that collection reads the test modules' and the package's bytecode instead of
        # compiling and rewriting them again (7-10 s against 4.5-4.9 s here).
        prefix = Path(tempfile.gettempdir()) / f"trace-ocp-pycache-{os.getuid()}"
        os.environ["PYTHONPYCACHEPREFIX"] = str(prefix)
        sys.pycache_prefix = str(prefix)
        sys.dont_write_bytecode = False


def pytest_unconfigure(config: pytest.Config) -> None:
    if _scratch is not None:
        shutil.rmtree(_scratch, ignore_errors=True)


def benchmarks_requested(config: pytest.Config) -> bool:
    """Whether this run asked for the benchmarks: a path into tests/benchmarks among the
    arguments, or pytest-benchmark told to measure."""
    if config.getoption("benchmark_enable", False) or config.getoption("benchmark_only", False):
        return True
    for arg in config.args:
        path = (config.invocation_params.dir / arg.split("::")[0]).resolve()
        if path == BENCHMARKS or BENCHMARKS in path.parents:
            return True
    return False


def pytest_ignore_collect(collection_path: Path, config: pytest.Config) -> bool | None:
    """Leave tests/benchmarks out of a run that did not ask for it (module docstring)."""
    if collection_path == BENCHMARKS and not benchmarks_requested(config):
        return True
    return None


@pytest.fixture(scope="session")
def session_scratch() -> Path:
    """The session's scratch directory (the caches live in its subdirectories)."""
    assert _scratch is not None
    return _scratch


@pytest.fixture(scope="session")
def dask_cluster(tmp_path_factory: pytest.TempPathFactory):
    """One external Dask cluster (a scheduler and two workers without nanny, on loopback) for
    every campaign test that is not about the cluster's own life: its workers stay warm
    (imports, compiled kernels, built solvers) from one campaign to the next, where each
    LocalCluster would start cold. A campaign's rows do not depend on the cluster it ran on
    (tests/test_campaign.py::test_local_cluster_run_is_identical)."""
    from dask_cluster import DaskProcesses

    procs = DaskProcesses(tmp_path_factory.mktemp("dask"), 2)
    yield procs
    procs.close()
