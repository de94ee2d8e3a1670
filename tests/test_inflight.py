"""The decision in flight (trace_ocp.decide.loop, docs/inflight.md): the stepped simulator, the
window estimate, the state machine, the compatibility rule under swapped noisy views, a small
closed loop and the ``evaluate --scenarios`` contract. The 64-encounter runs are benchmarks
(tests/benchmarks/test_bench_inflight.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from functools import cache

import numpy as np
import pytest
from inflight_cases import meeting

from trace_ocp.config import DEFAULT_CONFIG, DEFAULT_INFLIGHT_SETTINGS
from trace_ocp.decide.decide import ROBUST_POLICY, decide_batch
from trace_ocp.decide.loop import Sensing, fly_in_flight
from trace_ocp.decide.loop.compat import compatible_models
from trace_ocp.decide.loop.fly import first_sight_t_col_s, flight_horizon_s
from trace_ocp.decide.loop.machine import CRUISE, MANEUVER, LoopMachine
from trace_ocp.decide.loop.sensing import WindowEstimate, noise_rng

C = DEFAULT_CONFIG
S = DEFAULT_INFLIGHT_SETTINGS


@cache
def bp_models():
    from trace_ocp.learn import DecisionModels

    return DecisionModels.load()


def test_stepper_flies_the_simulators_flight_bit_for_bit():
    """A reference flown in segments of one sensor period is simulate's flight: the same
    position-loop tick on the same state (stepper docstring; equal bits on this machine)."""
    from trace_ocp.maneuvers.waypoints import plan
    from trace_ocp.sim.flight import fly_reference, maneuver_reference
    from trace_ocp.sim.quadrotor.stepper import Stepper

    p, v = meeting([(6.0, 0.0), (5.0, 180.0)], 5.0)
    ref = maneuver_reference(plan("DC", p, v, 5.0, [0.8, 1.6], [0.1, 0.25]), C)
    flight = fly_reference(ref, C)
    shape = (-1, C.n_outer_steps + 1, 3)
    pos, vel, acc = (x.reshape(shape) for x in (ref.pos_m, ref.vel_mps, ref.acc_mps2))
    stepper = Stepper(pos.shape[0], C.n_outer_steps, C)
    stepper.start(pos[:, 0], vel[:, 0], acc[:, 0])
    for k in range(0, C.n_outer_steps, 2):
        stepper.advance(pos[:, k:k + 2], vel[:, k:k + 2], acc[:, k:k + 2])
    stepper.finish()
    # Two compiled kernels around the one tick: bit for bit here; a tolerance for other CPUs.
    np.testing.assert_allclose(stepper.positions_m,
                               flight.positions.reshape(stepper.positions_m.shape), rtol=0,
                               atol=1e-12)
    # Eq. 25 summed per flight instead of per batch: the same terms, another rounding order.
    np.testing.assert_allclose(stepper.energy_J(), flight.energy_J.ravel(), rtol=1e-12)


def test_window_estimate_divides_the_noise_by_the_root_of_the_window():
    rng = np.random.default_rng(3)
    n, window, sigma = 4000, 5, 0.2
    p0, v = rng.normal(size=(n, 3)) * 10, rng.normal(size=(n, 3))
    est = WindowEstimate(n, window)
    for j in range(window):
        t = 0.1 * j
        p_hat, v_hat = est.update(t, p0 + v * t + sigma * rng.standard_normal((n, 3)),
                                  v + sigma * rng.standard_normal((n, 3)))
    # Statistical: the std of the mean of 5 independent draws is sigma/sqrt(5) = 0.089; with
    # 12 000 axis samples it is known to ~1 %.
    assert np.std(v_hat - v) == pytest.approx(sigma / np.sqrt(window), rel=0.05)
    assert np.std(p_hat - (p0 + v * t)) < sigma / np.sqrt(window) * 1.6
    exact = WindowEstimate(2, 1)
    q, w = exact.update(1.0, np.ones((2, 3)), np.zeros((2, 3)))
    assert np.array_equal(q, np.ones((2, 3))) and np.array_equal(w, np.zeros((2, 3)))


def test_noise_is_drawn_per_encounter_and_seed():
    a = noise_rng(0, 3).standard_normal(6)
    assert np.array_equal(a, noise_rng(0, 3).standard_normal(6))
    assert not np.array_equal(a, noise_rng(1, 3).standard_normal(6))
    assert not np.array_equal(a, noise_rng(0, 4).standard_normal(6))
    with pytest.raises(ValueError, match="sigma_velocity_mps"):
        Sensing(0.1, -0.1)


def test_neighbour_rows_list_the_other_uavs_of_each_encounter():
    from trace_ocp.decide.loop.fly import neighbour_rows

    assert neighbour_rows(2, 2).tolist() == [[1], [0], [3], [2]]
    assert neighbour_rows(1, 3).tolist() == [[1, 2], [0, 2], [0, 1]]


def test_flight_horizon_follows_the_data_sets_rule():
    t = np.array([2.7, 5.0, 8.0, 8.2, np.nan])
    assert flight_horizon_s(t, 0.1, C).tolist() == pytest.approx([12.0, 12.0, 15.0, 16.0,
                                                                  12.0])
    p, v = meeting([(6.0, 0.0), (5.0, 90.0)], 7.0, miss_m=0.0)
    assert first_sight_t_col_s(p[None], v[None], C)[0] == pytest.approx(
        7.0 - C.d_col_m / np.linalg.norm(v[0] - v[1]), rel=1e-9)


def _machine(p: np.ndarray, v: np.ndarray, sensing: Sensing) -> LoopMachine:
    rows_p = np.pad(p, ((0, 0), (0, 1)))
    rows_v = np.pad(v, ((0, 0), (0, 1)))
    window = sensing.window(S.window_samples)
    return LoopMachine(rows_p, rows_v, 2, compatible_models(bp_models(), sensing, S, C), S,
                       ROBUST_POLICY, C, window)


def test_the_machine_waits_for_act_t_col_then_commits_then_returns():
    """A neighbour first seen 8 s from collision is watched until t_col <= act_t_col_s (5 s),
    then both UAVs commit at the same sample, and return to their paths after the maneuver."""
    p, v = meeting([(6.0, 0.0), (5.0, 180.0)], 8.0)
    machine = _machine(p, v, Sensing())
    count = np.ones((2, 1), dtype=int)
    decided_at = None
    for j in range(200):
        t = 0.1 * j
        other_p = (p + v * t)[::-1]
        plans = machine.step(t, np.pad(other_p, ((0, 0), (0, 1)))[:, None],
                             np.pad(v[::-1], ((0, 0), (0, 1)))[:, None], count)
        if plans and decided_at is None:
            decided_at = t
            assert set(plans) == {0, 1}
            assert np.all(machine.mode == MANEUVER)
            kind, pos, _, _ = plans[0]
            assert kind == "set"
            # The plan starts on the path (continuity of the reference).
            assert np.allclose(pos[0, :2], p[0] + v[0] * t, atol=1e-9)
        if decided_at is not None and np.all(machine.mode == CRUISE):
            break
    assert decided_at is not None
    t_col_then = 8.0 - decided_at - C.d_col_m / np.linalg.norm(v[0] - v[1])
    assert t_col_then <= S.act_t_col_s
    assert decided_at > 8.0 - S.act_t_col_s - 0.5
    assert [e["event"] for e in machine.events[0]] == ["decide", "return"]


def test_a_neighbour_seen_beyond_the_envelope_is_taken_at_its_limit():
    """An estimate faster than the sensed speed limit (a neighbour mid-maneuver) is decided on
    at the limit, never refused with a traceback: both UAVs still decide."""
    p, v = meeting([(6.0, 0.0), (5.0, 180.0)], 4.0)
    machine = _machine(p, v, Sensing())
    fast = np.pad(v[::-1], ((0, 0), (0, 1)))
    fast *= 1.2 * C.sensed_speed_limit_mps / np.linalg.norm(fast, axis=1, keepdims=True)
    plans = machine.step(0.0, np.pad(p[::-1], ((0, 0), (0, 1)))[:, None], fast[:, None],
                         np.ones((2, 1), dtype=int))
    assert set(plans) == {0, 1} and np.all(machine.mode == MANEUVER)


def test_confirmation_hysteresis_ignores_a_single_noisy_conflict():
    """Under noise a conflict must be predicted on confirm_samples consecutive samples."""
    p, v = meeting([(6.0, 0.0), (5.0, 180.0)], 3.0)
    machine = _machine(p, v, Sensing(0.1, 0.1))
    far = np.array([[500.0, 500.0, 0.0], [-500.0, -500.0, 0.0]])[:, None]
    count = np.full((2, 1), S.window_samples)
    seen = np.pad(p[::-1], ((0, 0), (0, 1)))[:, None]
    vel = np.pad(v[::-1], ((0, 0), (0, 1)))[:, None]
    assert machine.step(0.0, seen, vel, count) == {}          # conflict 1 of 2
    assert machine.step(0.1, far, vel, count) == {}           # gone: counter reset
    assert machine.step(0.2, seen + 0.1 * 2 * vel, vel, count) == {}
    assert set(machine.step(0.3, seen + 0.1 * 3 * vel, vel, count)) == {0, 1}


def _push_12(batch, k: int, own_is_1: bool, v: np.ndarray) -> np.ndarray:
    """The horizontal push a decision's own maneuver plans on p_1 − p_2 (per unit), in global
    UAV order: BP the planned offsets (both UAVs'), DC the own UAV's veer to its left alone
    (what it adds when the other flies something else)."""
    if batch.bumping[k]:
        own, other = batch.bump_offset_m[k, :2], batch.other_bump_offset_m[k, :2]
        push = own - other if own_is_1 else other - own
    else:
        u = v[0] if own_is_1 else v[1]
        push = np.array([-u[1], u[0]]) * (1.0 if own_is_1 else -1.0)
    return push / np.linalg.norm(push)


def test_compatibility_rule_under_swapped_noisy_views():
    """Two UAVs, each deciding from its own noisy view (0.3 m, 0.3 m/s, one sample), push the
    pair the same way in every encounter where both maneuver and one bumps (BP with DC mixed
    included: the DC UAV's own veer must not undo the bump), over every heading, near-parallel
    ones (one overtaking the other) included; both flying DC push along left(w) by
    construction."""
    rng = np.random.default_rng(5)
    n = 64
    speeds = rng.uniform(4.0, 12.0, (n, 2))
    heading_b = np.concatenate([rng.uniform(20.0, 340.0, n // 2),
                                rng.uniform(-15.0, 15.0, n - n // 2)])
    p = np.empty((n, 2, 2))
    v = np.empty((n, 2, 2))
    for i in range(n):
        p[i], v[i] = meeting([(speeds[i, 0], 0.0), (speeds[i, 1], heading_b[i])], 5.0,
                             miss_m=rng.uniform(-1.0, 1.0))
    sensing = Sensing(0.3, 0.3)
    models = compatible_models(bp_models(), sensing, S, C)
    seen = [p[:, ::-1] + 0.3 * rng.standard_normal(p.shape),
            v[:, ::-1] + 0.3 * rng.standard_normal(v.shape)]
    first = decide_batch(p[:, 0], v[:, 0], seen[0][:, 0], seen[1][:, 0], models, C,
                         ROBUST_POLICY)
    second = decide_batch(p[:, 1], v[:, 1], seen[0][:, 1], seen[1][:, 1], models, C,
                          ROBUST_POLICY)
    both = np.flatnonzero(first.maneuvering & second.maneuvering)
    assert both.size >= 0.8 * n
    kinds = set()
    for i in both:
        kinds.add((int(first.strategy[i]), int(second.strategy[i])))
        if not (first.bumping[i] or second.bumping[i]):
            continue
        a = _push_12(first, i, True, v[i])
        b = _push_12(second, i, False, v[i])
        assert a @ b > 0.0, (i, first[i].strategy_name, second[i].strategy_name)
    assert len(kinds) >= 2  # mixed choices happen and stay compatible


def test_a_small_closed_loop():
    """Head-on and crossing pairs first seen at 3, 5 and 8 s: exact views keep d_safe (to the
    tracking's 2 cm); under noise the same seed flies the same bits twice."""
    cases = [meeting([(6.0, 0.0), (5.0, 180.0)], 3.0), meeting([(8.0, 0.0), (7.0, 95.0)], 5.0),
             meeting([(10.0, 0.0), (6.0, 140.0)], 8.0)]
    p = np.stack([c[0] for c in cases])
    v = np.stack([c[1] for c in cases])
    exact = fly_in_flight(p, v, bp_models())
    # Flown, not planned: the tracking of the plan may cost a few millimetres.
    assert np.all(exact.min_separation_m >= C.d_safe_m - 0.02), exact.min_separation_m
    assert np.all((exact.energy_increase_pct > 0) & (exact.energy_increase_pct < 1.0))
    assert all(s[0] and s[1] for s in exact.strategies)
    noisy = [fly_in_flight(p, v, bp_models(), sensing=Sensing(0.1, 0.1), seed=1)
             for _ in range(2)]
    assert np.array_equal(noisy[0].min_separation_m, noisy[1].min_separation_m)
    assert np.all(noisy[0].min_separation_m >= C.d_col_m)


def test_altitude_models_fly_at_the_flown_altitude():
    """A set that can choose AC decides on the flown 3-D states (machine docstring): given
    the planar views it would lift them to its own level altitude, 10 m above the flight, and
    climb there (+3 to +26 % energy). Here every flight keeps d_safe at a DC-like cost."""
    from trace_ocp.learn import DecisionModels
    from trace_ocp.learn.persist import DEFAULT_MODEL_DIR

    models = DecisionModels.load(DEFAULT_MODEL_DIR.parent / "models-ac")
    cases = [meeting([(6.0, 0.0), (5.0, 180.0)], 4.0), meeting([(8.0, 0.0), (7.0, 95.0)], 5.0)]
    p = np.stack([c[0] for c in cases])
    v = np.stack([c[1] for c in cases])
    r = fly_in_flight(p, v, models, record=True)
    assert np.all(r.min_separation_m >= C.d_safe_m - 0.02), r.min_separation_m
    assert np.all((r.energy_increase_pct > 0) & (r.energy_increase_pct < 1.0)), \
        r.energy_increase_pct
    assert np.abs(r.positions_m[..., 2]).max() < 5.0  # an altitude change (2.2 m), not 10 m


def _evaluate(tmp_path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "trace_ocp", "evaluate", "--no-progress",
                           *args], capture_output=True, text=True, cwd=tmp_path)


def test_evaluate_scenarios_contract(tmp_path):
    cases = [meeting([(6.0, 0.0), (5.0, 180.0)], 4.0), meeting([(8.0, 0.0), (7.0, 95.0)], 6.0)]
    file = tmp_path / "mine.json"
    file.write_text(json.dumps([{"uavs": [{"position": p.tolist(), "velocity": w.tolist()}
                                          for p, w in zip(*c, strict=True)]} for c in cases]))
    out = tmp_path / "out.json"
    run = _evaluate(tmp_path, "--scenarios", str(file), "--noise", "0.1", "0.1", "--seeds", "2",
                    "--json", str(out))
    assert run.returncode == 0, run.stderr
    result = json.loads(out.read_text())
    assert len(result["encounters"]) == 4
    assert {(e["scenario"], e["seed"]) for e in result["encounters"]} == {
        (0, 0), (1, 0), (0, 1), (1, 1)}
    for e in result["encounters"]:
        assert {"min_separation_m", "energy_increase_pct", "strategies", "redecisions"} <= set(e)
        assert e["min_separation_m"] >= C.d_col_m
    assert result["sensing"]["rate_hz"] == S.sensor_rate_hz
    assert "trace" in run.stdout


@pytest.mark.parametrize("args, names", [
    (["--scenarios", "missing.json"], "--scenarios"),
    (["--scenarios", "bad.json"], "[0].uavs[1].velocity"),
    (["--scenarios", "mixed.json"], "--scenarios"),
    (["--scenarios", "one.json", "--noise", "-1", "0"], "--noise"),
    (["--scenarios", "one.json", "--seeds", "0"], "--seeds"),
    (["--noise", "0.1", "0.1"], "--noise"),
])
def test_evaluate_scenarios_refusals(tmp_path, args, names):
    uav = {"position": [-20.0, 0.0], "velocity": [4.0, 0.0]}
    other = {"position": [20.0, 0.0], "velocity": [-4.0, 0.0]}
    (tmp_path / "one.json").write_text(json.dumps({"uavs": [uav, other]}))
    (tmp_path / "bad.json").write_text(json.dumps([{"uavs": [uav, {"position": [1, 2],
                                                                   "velocity": "fast"}]}]))
    (tmp_path / "mixed.json").write_text(json.dumps([{"uavs": [uav, other]}, {"uavs": [
        {"position": [-20.0, 0.0, 5.0], "velocity": [4.0, 0.0, 0.0]},
        {"position": [20.0, 0.0, 5.0], "velocity": [-4.0, 0.0, 0.0]}]}]))
    run = _evaluate(tmp_path, *args)
    assert run.returncode == 2
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and names in lines[0], run.stderr
