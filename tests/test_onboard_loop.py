"""The decision in flight through the generated C (``trace_loop.c``, trace_ocp/decide/loop/
c_machine.py; docs/onboard.md "In flight"): the closed loop through C against the Python loop
on the off-manifold panel of docs/inflight.md (first sight 2.7–10 s), exact and under
(0.1, 0.1) noise, for SC/DC/BP, SC/DC and SC/DC/AC sets and both policies; the float build; the
state machine's transitions, the settings and the status codes through the C API."""

from __future__ import annotations

import ctypes
from functools import cache
from pathlib import Path

import numpy as np
import pytest
from inflight_cases import meeting

from trace_ocp.config import DEFAULT_CONFIG, DEFAULT_INFLIGHT_SETTINGS
from trace_ocp.decide.decide import PAPER_POLICY, ROBUST_POLICY
from trace_ocp.decide.loop import Sensing, fly_in_flight
from trace_ocp.decide.loop.compat import CompatibleModels
from trace_ocp.decide.onboard import load
from trace_ocp.decide.onboard_loop import (
    EVENT_BITS,
    NO_END_S,
    LoopStates,
    loop_settings,
    settings_dtype,
)

C = DEFAULT_CONFIG
S = DEFAULT_INFLIGHT_SETTINGS
ROOT = Path(__file__).resolve().parents[1]
PANEL_DATA = ROOT / "data" / "trace-doe-4271-seed0-bp.npz"
EVENT = dict(EVENT_BITS)
EXACT = Sensing()
# C against Python, double build: the target on the flown minimum separation (measured
# 1.2e-14 m exact, 1.1e-11 m under (0.1, 0.1): the same branches, numpy's and the C's rounding
# of the same sums); the logged decision values the same to 1e-9.
SEPARATION_TOL_M = 1e-6
VALUE_TOL = 1e-9
# Float build against double Python: single-precision decisions move the flown separation by
# up to 7.8e-6 m on the panel with exact views and 9.1e-5 m under (0.1, 0.1) (measured, seeds
# 0-2); the logged values by ~3e-6 relative. Tolerance 1 mm.
FLOAT_SEPARATION_TOL_M = 1e-3
FLOAT_VALUE_TOL = 1e-4
# The energy increase (percentage points): 1e-12 measured in double, 2.5e-6 in float.
ENERGY_TOL_PCT = 1e-6
FLOAT_ENERGY_TOL_PCT = 1e-4
# Panel flights (of 64, seed 2) where the float build refused a decision: none since its
# minimum snap takes every maneuver window (2 under (0.1, 0.1) before, at first sights below
# ~2.85 s).
FLOAT_REFUSED_MAX = 0


@cache
def default_models():
    from trace_ocp.learn import DecisionModels

    return DecisionModels.load()


@cache
def ac_models():
    """The SC/DC/AC set of the first-sight data set (its loops decide on the flown 3-D
    states)."""
    from trace_ocp.learn import DecisionModels
    from trace_ocp.learn.persist import DEFAULT_MODEL_DIR

    return DecisionModels.load(DEFAULT_MODEL_DIR.parent / "models-ac-tcol")


@cache
def scdc_models():
    from trace_ocp.learn import DecisionModels
    from trace_ocp.learn.persist import DEFAULT_MODEL_DIR

    return DecisionModels.load(DEFAULT_MODEL_DIR.parent / "models")


@cache
def panel(n: int) -> tuple[np.ndarray, np.ndarray]:
    from trace_ocp.decide.loop.figures import panel as figure_panel

    p, v, _ = figure_panel(PANEL_DATA)
    return p[:n], v[:n]


def _same_events(a: list[dict], b: list[dict], tol: float) -> bool:
    """The same events in the same order, numbers within ``tol`` (relative above 1)."""
    if len(a) != len(b):
        return False
    for x, y in zip(a, b, strict=True):
        if x.keys() != y.keys():
            return False
        for key, value in x.items():
            if isinstance(value, float):
                if not abs(value - y[key]) <= tol * max(1.0, abs(value)):
                    return False
            elif value != y[key]:
                return False
    return True


def _compare(models, policy, sensing: Sensing, n: int, backend: str = "c",
             separation_tol: float = SEPARATION_TOL_M, value_tol: float = VALUE_TOL,
             energy_tol: float = ENERGY_TOL_PCT, seed: int = 0) -> dict:
    """The panel's first n encounters through Python and through C: every flight the same
    (or, with ``backend`` c-float, every flight where the C refused no decision)."""
    p, v = panel(n)
    py = fly_in_flight(p, v, models, sensing=sensing, seed=seed, policy=policy)
    cc = fly_in_flight(p, v, models, sensing=sensing, seed=seed, policy=policy, backend=backend)
    refused = np.array([any(e["event"] == "refused" for e in ev) for ev in cc.events])
    assert backend == "c-float" or not refused.any()
    ok = ~refused
    gap = np.abs(py.min_separation_m - cc.min_separation_m)[ok]
    assert gap.max() <= separation_tol, (gap.max(), int(np.flatnonzero(ok)[gap.argmax()]))
    assert [s for s, k in zip(cc.strategies, ok, strict=True) if k] == \
        [s for s, k in zip(py.strategies, ok, strict=True) if k]
    for name in ("success", "lost_control", "redecisions"):
        assert np.array_equal(getattr(cc, name)[ok], getattr(py, name)[ok]), name
    bad = [b for b in np.flatnonzero(ok)
           if not _same_events(py.events[b], cc.events[b], value_tol)]
    assert not bad, (bad[0], py.events[bad[0]], cc.events[bad[0]])
    np.testing.assert_allclose(cc.energy_increase_pct[ok], py.energy_increase_pct[ok], rtol=0,
                               atol=energy_tol)
    kinds = [e["event"] for ev in py.events for e in ev]
    return {k: kinds.count(k) for k in set(kinds)} | {"refused": int(refused.sum())}


def test_default_set_through_c_is_the_python_loop_exact_views():
    """The 64 panel encounters, exact views: the same flights (separation within 1e-6 m),
    strategies, failures and events."""
    kinds = _compare(default_models(), ROBUST_POLICY, Sensing(), 64)
    assert kinds["decide"] == 128


def test_default_set_through_c_is_the_python_loop_under_noise():
    """The same under (0.1 m, 0.1 m/s): the window estimate, the confirmation, the
    compatibility rule's half split and 'alone' offsets, and the escapes (2 on this seed)."""
    kinds = _compare(default_models(), ROBUST_POLICY, Sensing(0.1, 0.1), 64)
    assert kinds.get("escape", 0) >= 1


@pytest.mark.parametrize("models, policy", [(scdc_models, PAPER_POLICY),
                                            (scdc_models, ROBUST_POLICY),
                                            (default_models, PAPER_POLICY)],
                         ids=["scdc-paper", "scdc-robust", "default-paper"])
def test_other_sets_and_policies_through_c_are_the_python_loop(models, policy):
    """The SC/DC set (SC flown under the paper policy; the speed-gap rule under noise) and the
    default set under the paper policy, each in the library codegen generates for it."""
    _compare(models(), policy, Sensing(0.1, 0.1), 24)


@pytest.mark.parametrize("sensing", [EXACT, Sensing(0.1, 0.1)], ids=["exact", "noisy"])
def test_ac_set_through_c_is_the_python_loop(sensing):
    """The SC/DC/AC set with the default policy on 16 panel encounters: the C loops fly the 3-D
    mission paths and decide AC as the Python machine does on the flown 3-D states (the same
    flights within 1e-6 m, strategies, events and failures; measured 1e-12 m exact, 6e-11 m
    under (0.1, 0.1) on the 64 encounters and seeds 0-2). The float build within 1 mm."""
    kinds = _compare(ac_models(), ROBUST_POLICY, sensing, 16)
    assert kinds["decide"] == 32
    _compare(ac_models(), ROBUST_POLICY, sensing, 16, backend="c-float",
             separation_tol=FLOAT_SEPARATION_TOL_M, value_tol=FLOAT_VALUE_TOL,
             energy_tol=FLOAT_ENERGY_TOL_PCT)


def test_ac_set_flies_ac():
    """The panel's first 16 encounters under the AC set: most UAVs climb or descend (AC), as
    designated (A up, B down)."""
    p, v = panel(16)
    flown = fly_in_flight(p, v, ac_models(), backend="c")
    ac = sum(s == ["AC"] for enc in flown.strategies for s in enc)
    assert ac >= 24
    assert np.all(flown.success)


@pytest.mark.parametrize("sensing", [EXACT, Sensing(0.1, 0.1)], ids=["exact", "noisy"])
def test_float_build_flies_the_same_loop(sensing):
    """The float build: the same strategies, events and failures, separations within 1 mm
    (single-precision decisions); a decision it refused would be a 'refused' event (the plan
    kept) and leave its flight out of the comparison: none on the panel."""
    kinds = _compare(default_models(), ROBUST_POLICY, sensing, 64, backend="c-float",
                     separation_tol=FLOAT_SEPARATION_TOL_M, value_tol=FLOAT_VALUE_TOL,
                     energy_tol=FLOAT_ENERGY_TOL_PCT, seed=2)
    assert kinds["refused"] <= FLOAT_REFUSED_MAX


def test_backend_refusals():
    from trace_ocp.learn import DecisionModels
    from trace_ocp.learn.persist import DEFAULT_MODEL_DIR

    p, v = panel(1)
    with pytest.raises(ValueError, match="backend"):
        fly_in_flight(p, v, default_models(), backend="fortran")
    three = (np.concatenate([p, p[:, :1] + 40.0], axis=1),
             np.concatenate([v, v[:, :1]], axis=1))
    with pytest.raises(ValueError, match="one neighbour"):
        fly_in_flight(*three, DecisionModels.load(DEFAULT_MODEL_DIR.parent / "models-ac"),
                      backend="c")


def test_an_ac_library_loop_needs_a_3d_path():
    """An AC library's loops decide in 3-D: trace_loop_init refuses a planar path (one line,
    TRACE_ERR_DIM); a 3-D path starts."""
    from trace_ocp.decide.onboard_loop import loop_library

    lib = loop_library(ac_models(), ROBUST_POLICY)
    settings = loop_settings(S, 0.0, 0.0, "double", C, NO_END_S)
    with pytest.raises(ValueError, match="TRACE_ERR_DIM"):
        LoopStates(lib, np.zeros((1, 2)), np.array([[5.0, 0.0]]), settings)
    LoopStates(lib, np.zeros((1, 3)), np.array([[5.0, 0.0, 0.0]]), settings)


# ---- the C API --------------------------------------------------------------------------------


def _lifted(x: np.ndarray) -> np.ndarray:
    return np.pad(x, ((0, 0), (0, 3 - x.shape[1])))


def _loops(p: np.ndarray, v: np.ndarray, sensing: Sensing = EXACT) -> LoopStates:
    return LoopStates(load(), p, v, loop_settings(S, sensing.sigma_position_m,
                                                  sensing.sigma_velocity_mps))


def _events(out: np.void) -> list[str]:
    return [kind for kind, bit in EVENT_BITS if int(out["events"]) & bit]


def test_default_settings_are_the_python_loops():
    lib = load().raw()
    lib.trace_loop_default_settings.argtypes = [ctypes.c_void_p]
    c = np.zeros((), dtype=settings_dtype("double"))
    lib.trace_loop_default_settings(c.ctypes.data)
    py = loop_settings(S, 0.0, 0.0, reference_end_s=NO_END_S)
    for name in py.dtype.names:
        np.testing.assert_allclose(c[name], py[name], rtol=1e-15, err_msg=name)
    assert float(c["repair_floor_rad"]) == CompatibleModels.floor_rad


def test_the_c_machine_waits_then_commits_then_returns():
    """First seen 8 s from collision: watched until t_col <= act_t_col_s, both commit at the
    same sample, the reference starts on the path, and both return after the maneuver. Each
    sees the other on its reference (a closed loop of perfect tracking)."""
    p, v = meeting([(6.0, 0.0), (5.0, 180.0)], 8.0)
    loops = _loops(p, v)
    seen = {0: [], 1: []}
    decided_at = None
    for j in range(200):
        t = 0.1 * j
        ref = [loops.reference(row, t, 1) for row in (1, 0)]
        out = loops.step(t, np.concatenate([r[0] for r in ref]),
                         np.concatenate([r[1] for r in ref]))
        for row in (0, 1):
            seen[row] += _events(out[row])
        if decided_at is None and out["reference_changed"].any():
            decided_at = t
            assert np.all(out["reference_changed"] == 1) and np.all(out["mode"] == 1)
            pos, _, _ = loops.reference(0, t, 1)
            np.testing.assert_allclose(pos[0, :2], p[0] + v[0] * t, atol=1e-9)
        if decided_at is not None and np.all(out["mode"] == 0):
            break
    assert decided_at is not None
    t_col_then = 8.0 - decided_at - C.d_col_m / np.linalg.norm(v[0] - v[1])
    assert t_col_then <= S.act_t_col_s and decided_at > 8.0 - S.act_t_col_s - 0.5
    assert seen[0] == seen[1] == ["decide", "return"]


def test_a_neighbour_seen_beyond_the_envelope_is_taken_at_its_limit():
    """An observation faster than the sensed speed limit (a neighbour mid-maneuver) is decided
    on at the limit: both UAVs still decide, and the estimate is at the limit."""
    p, v = meeting([(6.0, 0.0), (5.0, 180.0)], 4.0)
    loops = _loops(p, v)
    fast = _lifted(v[::-1])
    fast *= 1.2 * C.sensed_speed_limit_mps / np.linalg.norm(fast, axis=1, keepdims=True)
    out = loops.step(0.0, _lifted(p[::-1]), fast)
    assert np.all(out["reference_changed"] == 1) and np.all(out["mode"] == 1)
    np.testing.assert_allclose(np.linalg.norm(out["estimate"][:, 3:], axis=1),
                               C.sensed_speed_limit_mps, rtol=1e-12)


def test_the_c_machine_confirms_under_noise():
    """Under noise a conflict must be predicted on confirm_samples consecutive samples; an
    urgent one (closer than act_t_col_s less the window) does not wait for a full window."""
    p, v = meeting([(6.0, 0.0), (5.0, 180.0)], 3.0)
    loops = _loops(p, v, Sensing(0.1, 0.1))
    vel, seen = _lifted(v[::-1]), _lifted(p[::-1])
    # Counted once the estimate holds confirm_samples samples, decided confirm_samples later.
    for j in range(S.confirm_samples + 1):
        out = loops.step(0.1 * j, seen + 0.1 * j * vel, vel)
        assert bool(out["reference_changed"].all()) == (j == S.confirm_samples), j
    assert np.all(out["count"] == S.confirm_samples + 1)
    assert S.confirm_samples + 1 < S.window_samples


def test_the_c_machine_switches_before_the_maneuver_begins_as_the_python_one():
    """A plan committed from one view changes when newer views pick another strategy before
    the maneuver begins (here DC, then the neighbour seen 6 m to the other side: BP; with
    switch_samples 1, since the DC plan begins one sample later): the C and the Python
    machines fed the same observations log the same decide and switch."""
    import dataclasses

    from trace_ocp.decide.loop.compat import compatible_models
    from trace_ocp.decide.loop.machine import LoopMachine
    from trace_ocp.decide.loop.sensing import WindowEstimate

    settings = dataclasses.replace(S, switch_samples=1)
    sensing = Sensing(0.1, 0.1)
    p, v = meeting([(6.0, 0.0), (5.0, 150.0)], 4.0, miss_m=0.5)
    loops = LoopStates(load(), p[:1], v[:1], loop_settings(settings, 0.1, 0.1))
    machine = LoopMachine(_lifted(p[:1]), _lifted(v[:1]), 2,
                          compatible_models(default_models(), sensing, settings), settings,
                          ROBUST_POLICY, C, settings.window_samples)
    estimate = WindowEstimate(1, settings.window_samples)
    kinds = []
    for j in range(5):
        t = 0.1 * j
        q, w = meeting([(6.0, 0.0), (5.0, 150.0)], 4.0, miss_m=-6.0 if j >= 3 else 0.5)
        seen_p, seen_v = _lifted(q[1:] + w[1:] * t), _lifted(w[1:])
        out = loops.step(t, seen_p, seen_v)
        est_p, est_v = estimate.update(t, seen_p, seen_v)
        machine.step(t, est_p[:, None], est_v[:, None], estimate.count[:, None])
        kinds += _events(out[0])
        assert int(out["strategy"][0]) == int(machine.code[0]), t
    assert kinds == [e["event"] for e in machine.events[0]] == ["decide", "switch"]
    assert [e["strategy"] for e in machine.events[0]] == ["DC", "BP"]


def test_the_c_machine_holds_without_a_window():
    """A neighbour first seen inside the shortest maneuver (mu t_col < t2_min): hold, logged
    once, the path kept."""
    p, v = meeting([(6.0, 0.0), (5.0, 180.0)], 0.12)
    loops = _loops(p, v)
    kinds = []
    for j in range(3):
        t = 0.1 * j
        out = loops.step(t, _lifted((p + v * t)[::-1]), _lifted(v[::-1]))
        kinds += _events(out[0])
        assert out["mode"][0] == 0 and out["reference_changed"][0] == 0
    assert kinds == ["hold"]
    pos, _, _ = loops.reference(0, 0.3, 1)
    np.testing.assert_allclose(pos[0, :2], p[0] + v[0] * 0.3, atol=1e-12)


def test_the_c_monitor_escapes_from_a_neighbour_that_keeps_its_course():
    """A neighbour that does not fly its planned half of the maneuver (it keeps its straight
    course) comes too close to the own plan: the monitor adds an escape bump, and the return
    waits for its end."""
    p, v = meeting([(6.0, 0.0), (5.0, 180.0)], 4.0, miss_m=0.0)
    loops = _loops(p[:1], v[:1])
    kinds, back = [], None
    for j in range(120):
        t = 0.1 * j
        out = loops.step(t, _lifted((p[1] + v[1] * t)[None]), _lifted(v[1][None]))
        kinds += _events(out[0])
        if out["events"][0] & EVENT["escape"]:
            assert 0.0 < out["escape_offset_m"][0] <= S.escape_max_m
            assert out["escape_t_peak_s"][0] >= S.escape_rise_s
            back = t + out["escape_t_peak_s"][0] + S.escape_hold_s
        if out["events"][0] & EVENT["return"]:
            assert back is not None and t >= back - 1e-9
    assert kinds[0] == "decide" and "escape" in kinds


def test_a_state_is_a_plain_struct_and_bad_input_leaves_it_untouched():
    """Copies of a state step alike (no pointers inside); a non-finite observation is refused
    without a change; bad settings are TRACE_ERR_SETTINGS."""
    p, v = meeting([(6.0, 0.0), (5.0, 180.0)], 4.5)
    loops = _loops(p, v, Sensing(0.1, 0.1))
    for j in range(3):
        loops.step(0.1 * j, _lifted(p[::-1] + 0.1 * j * v[::-1]), _lifted(v[::-1]))
    lib = load().raw()
    size = loops.state_size
    copy = (ctypes.c_uint8 * size).from_buffer_copy(loops.state_bytes(0))
    before = loops.state_bytes(0)
    with pytest.raises(ValueError, match="non-finite"):
        loops.step(0.3, np.full((2, 3), np.nan), _lifted(v[::-1]))
    assert loops.state_bytes(0) == before
    out = np.zeros(1, dtype=loops.out_dtype)
    obs = np.concatenate([_lifted(p[::-1] + 0.3 * v[::-1]), _lifted(v[::-1])], axis=1)
    lib.trace_loop_step.argtypes = [ctypes.c_void_p, ctypes.c_double, ctypes.c_void_p,
                                    ctypes.c_void_p]
    assert lib.trace_loop_step(ctypes.addressof(copy), 0.3, obs[0].ctypes.data,
                               out.ctypes.data) == 0
    again = loops.step(0.3, obs[:, :3], obs[:, 3:])
    assert bytes(copy) == loops.state_bytes(0)
    assert out[0].tobytes() == again[0].tobytes()
    bad = loop_settings(S, 0.1, 0.1)
    bad["window_samples"] = 99
    with pytest.raises(ValueError, match="TRACE_ERR_SETTINGS"):
        LoopStates(load(), p, v, bad)
    assert lib.trace_loop_step(None, 0.0, obs[0].ctypes.data, out.ctypes.data) == -1


# ---- evaluate --scenarios --backend c ---------------------------------------------------------


def _evaluate(tmp_path: Path, *args: str):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "trace_ocp", "evaluate", "--no-progress",
                           *args], capture_output=True, text=True, cwd=tmp_path)


def _scenarios(tmp_path: Path, third_uav: bool = False) -> Path:
    """Two head-on and crossing encounters; ``third_uav``: each with a third UAV far away."""
    import json

    cases = [meeting([(6.0, 0.0), (5.0, 180.0)], 4.0), meeting([(8.0, 0.0), (7.0, 95.0)], 6.0)]
    if third_uav:
        cases = [(np.concatenate([p, p[:1] + 60.0]), np.concatenate([w, w[:1]]))
                 for p, w in cases]
    file = tmp_path / "mine.json"
    file.write_text(json.dumps([{"uavs": [{"position": p.tolist(), "velocity": w.tolist()}
                                          for p, w in zip(*c, strict=True)]} for c in cases]))
    return file


@pytest.mark.parametrize("models", [None, "models-ac-tcol"], ids=["default", "ac"])
def test_evaluate_scenarios_backend_c_flies_the_python_loop(tmp_path, models):
    """`evaluate --scenarios --backend c` (the default set; the SC/DC/AC set, whose library
    codegen generates for the call) flies the Python loop's flights."""
    import json

    from trace_ocp.learn.persist import DEFAULT_MODEL_DIR

    file = _scenarios(tmp_path)
    extra = [] if models is None else ["--models", str(DEFAULT_MODEL_DIR.parent / models)]
    results = {}
    for backend in ("python", "c"):
        out = tmp_path / f"{backend}.json"
        run = _evaluate(tmp_path, "--scenarios", str(file), "--noise", "0.1", "0.1",
                        "--backend", backend, "--json", str(out), *extra)
        assert run.returncode == 0, run.stderr
        results[backend] = json.loads(out.read_text())
    py, cc = results["python"], results["c"]
    assert cc["backend"] == "c" and py["backend"] == "python"
    assert set(cc) == set(py) and set(cc["summary"]["trace"]) == set(py["summary"]["trace"])
    for a, b in zip(py["encounters"], cc["encounters"], strict=True):
        assert set(a) == set(b)
        assert abs(a["min_separation_m"] - b["min_separation_m"]) <= SEPARATION_TOL_M
        assert a["strategies"] == b["strategies"] and a["success"] == b["success"]
        assert [e["event"] for e in a["events"]] == [e["event"] for e in b["events"]]


@pytest.mark.parametrize("args", [["--backend", "fortran"], ["--backend", "c", "--three-uavs"],
                                  ["--backend", "c", "--models", "AC", "--three-uavs"]])
def test_evaluate_backend_refusals(tmp_path, args):
    """What the C still refuses, in one line naming --backend: an unknown backend, and
    encounters of more than two UAVs (the C loop decides against one neighbour), with any set
    (an AC set is served: test_evaluate_scenarios_backend_c_flies_the_python_loop)."""
    from trace_ocp.learn.persist import DEFAULT_MODEL_DIR

    file = _scenarios(tmp_path, third_uav="--three-uavs" in args)
    args = [str(DEFAULT_MODEL_DIR.parent / "models-ac") if a == "AC" else a for a in args]
    run = _evaluate(tmp_path, "--scenarios", str(file),
                    *[a for a in args if a != "--three-uavs"])
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and "--backend" in lines[0], run.stderr
