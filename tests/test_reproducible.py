"""The same flights, rows and data set from a cold and a warm numba cache.

The compiled kernels (simulator, minimum snap, DoE) are cached on disk by numba. With fastmath
a fresh compilation (callees inlined) and a cached one (callees linked) rounded differently,
so one campaign gave other rows and another ``data_sha256`` depending on the cache. The kernels
now compile with IEEE semantics (``sim.quadrotor.dynamics.JIT_OPTIONS``); these tests fly the
same batch in two processes sharing one new cache directory, the first compiling it (cold),
the second loading it (warm), and compare the bits: the claim *is* bit equality.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# DoE encounters flown with SC and DC (the campaign's flight path: plan → minimum snap →
# simulator → energy, separation, speed); prints one digest of every figure's bytes.
FLY = """
import hashlib
import numpy as np
from trace_ocp.config import DEFAULT_CONFIG
from trace_ocp.doe import sample_encounters
from trace_ocp.maneuvers.waypoints import Strategy, plan
from trace_ocp.sim.flight import fly_plan
enc = sample_encounters(4, seed=5)
digest = hashlib.sha256()
for i in range(4):
    p = np.stack([enc.p_a[i], enc.p_b[i]]); v = np.stack([enc.v_a[i], enc.v_b[i]])
    for strategy, attribute in ((Strategy.SC, 0.2), (Strategy.DC, 0.3)):
        flight = fly_plan(plan(strategy, p, v, DEFAULT_CONFIG.t_col_doe_s, 1.0, attribute,
                               check_bounds=False),
                          DEFAULT_CONFIG, record=False)
        for x in (flight.energy_J, flight.min_separation_m, flight.max_speed_mps):
            digest.update(np.ascontiguousarray(x, dtype=float).tobytes())
print(digest.hexdigest())
"""


def _fly(cache_dir: Path) -> str:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir),
           "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    done = subprocess.run([sys.executable, "-c", FLY], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    return done.stdout.strip()


def test_cold_and_warm_numba_cache_fly_the_same_bits(tmp_path: Path) -> None:
    cache = tmp_path / "numba"
    cold = _fly(cache)
    assert any(cache.rglob("*.nbi")), "the first run did not write numba's cache"
    assert _fly(cache) == cold


def test_kernels_compile_without_fastmath() -> None:
    from trace_ocp.sim.quadrotor.dynamics import JIT_OPTIONS

    assert not JIT_OPTIONS.get("fastmath")


def _campaign_sha(db: Path, workers: int, cache_dir: Path) -> str:
    env = {**os.environ, "NUMBA_CACHE_DIR": str(cache_dir), "OMP_NUM_THREADS": "1",
           "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    for argv in (["campaign", "--n", "4", "--seed", "3", "--db", str(db), "--no-progress",
                  "--workers", str(workers)],
                 ["dataset", "--db", str(db), "--out", str(db.with_suffix(".npz")),
                  "--json", str(db.with_suffix(".json"))]):
        done = subprocess.run([sys.executable, "-m", "trace_ocp", *argv], cwd=ROOT, env=env,
                              capture_output=True, text=True, timeout=600, check=False)
        assert done.returncode == 0, done.stderr
    import json

    return json.loads(db.with_suffix(".json").read_text())["data_sha256"]


@pytest.mark.slow
def test_campaign_data_sha256_from_cold_and_warm_cache_and_any_workers(tmp_path: Path) -> None:
    """The whole claim on a small campaign: cold cache with 2 workers, warm with 2 and 1."""
    cache = tmp_path / "numba"
    cold = _campaign_sha(tmp_path / "cold.sqlite", 2, cache)
    assert _campaign_sha(tmp_path / "warm.sqlite", 2, cache) == cold
    assert _campaign_sha(tmp_path / "one.sqlite", 1, cache) == cold
