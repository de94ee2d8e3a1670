"""Latency of one loop step in the generated C (``trace_loop_step``, docs/onboard.md "In
flight") against the Python machine's step for the same UAV: a sample where the UAV decides
(detection, the models, the plan check of both plans: the dearest) and one where it only
senses and predicts. The C step is one ``trace_loop_step`` call through ctypes on a copy of
the state before the sample (the copy is ~3 KB; ctypes' overhead is included). Run with
``python -m pytest tests/benchmarks/test_bench_onboard_loop.py --benchmark-enable -n 0``."""

from __future__ import annotations

import ctypes

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG, DEFAULT_INFLIGHT_SETTINGS
from trace_ocp.decide.decide import ROBUST_POLICY
from trace_ocp.decide.loop import Sensing
from trace_ocp.decide.loop.compat import compatible_models
from trace_ocp.decide.loop.figures import panel
from trace_ocp.decide.loop.machine import LoopMachine
from trace_ocp.decide.onboard import load
from trace_ocp.decide.onboard_loop import LoopStates, loop_settings

pytestmark = pytest.mark.benchmark(group="onboard-loop")
DATA = "data/trace-doe-4271-seed0-bp.npz"
S = DEFAULT_INFLIGHT_SETTINGS
# The panel encounter timed (its first UAV), moved to first sight at t_col = 5 s.
ENCOUNTER = 0
# Paths this far apart (m) have nothing to decide.
APART_M = 500.0


def _pair(kind: str) -> tuple[np.ndarray, np.ndarray]:
    p, v, t_col = panel(DATA)
    p = p + v * (t_col - DEFAULT_CONFIG.t_col_doe_s)[:, None, None]
    p, v = p[ENCOUNTER], v[ENCOUNTER]
    if kind == "predict":
        p = p + np.array([[0.0, 0.0], [0.0, APART_M]])
    return p, v


@pytest.mark.parametrize("kind", ["decide", "predict"])
def test_bench_c_loop_step(benchmark, kind):
    p, v = _pair(kind)
    loops = LoopStates(load(), p[:1], v[:1], loop_settings(S, 0.0, 0.0))
    lib = loops._lib
    lib.trace_loop_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_void_p,
                                    ctypes.c_void_p]
    saved = loops.state_bytes(0)
    work = (ctypes.c_uint8 * loops.state_size)()
    obs = np.ascontiguousarray(np.concatenate([np.pad(p[1], (0, 1)), np.pad(v[1], (0, 1))]))
    out = np.zeros(1, dtype=loops.out_dtype)
    state, obs_ptr, out_ptr = ctypes.addressof(work), obs.ctypes.data, out.ctypes.data

    def step() -> int:
        ctypes.memmove(work, saved, len(saved))
        return lib.trace_loop_step(state, 0.0, obs_ptr, out_ptr)

    assert benchmark(step) == 0
    assert bool(out["reference_changed"][0]) == (kind == "decide")
    benchmark.extra_info["us"] = 1e6 * benchmark.stats.stats.median


@pytest.mark.parametrize("kind", ["decide", "predict"])
def test_bench_python_loop_step(benchmark, models, kind):
    p, v = _pair(kind)
    sensing = Sensing()
    path_p, path_v = np.pad(p[:1], ((0, 0), (0, 1))), np.pad(v[:1], ((0, 0), (0, 1)))
    seen_p = np.pad(p[1:], ((0, 0), (0, 1)))[:, None]
    seen_v = np.pad(v[1:], ((0, 0), (0, 1)))[:, None]
    count = np.ones((1, 1), dtype=int)
    own_future = np.repeat(path_p[:, None], round(S.look_ahead_s / DEFAULT_CONFIG.outer_dt_s)
                           + 1, axis=1)
    compat = compatible_models(models, sensing, S)

    def setup():
        machine = LoopMachine(path_p, path_v, 2, compat, S, ROBUST_POLICY, DEFAULT_CONFIG, 1)
        return (machine,), {}

    def step(machine: LoopMachine) -> dict:
        return machine.step(0.0, seen_p, seen_v, count, own_future)

    result = benchmark.pedantic(step, setup=setup, rounds=30, iterations=1)
    assert (len(result) > 0) == (kind == "decide")
    benchmark.extra_info["us"] = 1e6 * benchmark.stats.stats.median
