"""The decision in flight among more than two UAVs (trace_ocp.decide.loop.joint and .cluster,
docs/inflight.md "N UAVs"): the conflict graph, the joint rule's identity across the UAVs that
evaluate it (bit for bit where their views are equal), a small closed loop of three UAVs and
``evaluate --scenarios`` with any number of UAVs. The 30-encounter runs at N = 3, 4, 6 are
benchmarks (tests/benchmarks/test_bench_inflight_n.py)."""

from __future__ import annotations

import json
import subprocess
import sys
from functools import cache

import numpy as np
import pytest

from trace_ocp.config import DEFAULT_CONFIG, DEFAULT_INFLIGHT_SETTINGS
from trace_ocp.decide.decide import ROBUST_POLICY
from trace_ocp.decide.loop import Sensing, fly_in_flight
from trace_ocp.decide.loop.cluster import ClusterMachine
from trace_ocp.decide.loop.compat import compatible_models
from trace_ocp.decide.loop.joint import components, conflict_graph, plateau
from trace_ocp.studies.mixed_bench import random_states

C = DEFAULT_CONFIG
S = DEFAULT_INFLIGHT_SETTINGS


@cache
def bp_models():
    from trace_ocp.learn import DecisionModels

    return DecisionModels.load()


def encounters(n_uavs: int, count: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """The issue's encounters: conflicts among several pairs, first seen 5–8 s before them."""
    return random_states(n_uavs, count, seed)


def test_components_are_sorted_and_leave_singletons_out():
    assert components(6, np.array([[4, 5], [0, 2], [2, 3]])) == [(0, 2, 3), (4, 5)]
    assert components(3, np.zeros((0, 2), dtype=int)) == []


def test_the_conflict_graph_acts_at_act_t_col_and_clusters_to_cluster_t_col():
    """Three UAVs crossing one point at 4.5 s and a fourth far away: every pair of the three
    is an edge and triggers; the fourth is in no pair."""
    v = np.array([[6.0, 0.0, 0.0], [-3.0, 5.2, 0.0], [-3.0, -5.2, 0.0], [0.0, 5.0, 0.0]])
    p = -v * 4.5 + np.array([[0.0, 0.0, 0.0]] * 3 + [[400.0, 0.0, 0.0]])
    graph = conflict_graph(p, v, np.ones(4, dtype=bool), np.ones(4, dtype=int), 1, 2, S,
                           ROBUST_POLICY, C)
    three = np.all(graph.pairs < 3, axis=1)
    assert np.all(graph.edge == three) and np.all(graph.trigger == three)
    assert components(4, graph.pairs[graph.edge]) == [(0, 1, 2)]


def test_plateau_rises_holds_and_falls_smoothly():
    tau = np.linspace(0.0, 10.0, 2001)
    beta = [plateau(tau, 2.0, 6.0, 9.0, order=k) for k in range(3)]
    assert beta[0][0] == 0.0 and beta[0][-1] == 0.0
    assert np.all(beta[0][(tau >= 2.0) & (tau <= 6.0)] == 1.0)
    for k in range(3):  # continuous: no jump between neighbouring samples at the knots
        step = np.abs(np.diff(beta[k])).max()
        assert step < 0.05 * max(np.abs(beta[k]).max(), 1.0), (k, step)


def test_every_uav_reaches_the_same_joint_choice_from_the_same_views():
    """One replica per UAV (the onboard computation), each from its own views, with exact
    views: the joint plans every UAV holds for every UAV of the cluster are equal bit for
    bit, and each UAV flies its own row of them."""
    p, v = encounters(4, 1, 7)
    n = p.shape[1]
    path_p = np.pad(p[0], ((0, 0), (0, 1)))
    path_v = np.pad(v[0], ((0, 0), (0, 1)))
    sensing = Sensing()
    machine = ClusterMachine(1, n, path_p, path_v, 2,
                             compatible_models(bp_models(), sensing, S, C), S, ROBUST_POLICY,
                             C, 1, shared=False)
    others = np.array([[u for u in range(n) if u != o] for o in range(n)])
    t = 0.0
    while not machine.replicas[0].plans:
        now_p, now_v = path_p + path_v * t, path_v
        out = machine.step(t, now_p[others], now_v[others], np.ones((n, n - 1), dtype=int),
                           own_state=(now_p, now_v))
        t += 1.0 / S.sensor_rate_hz
    plans = [rep.plans for rep in machine.replicas]
    assert all(set(x) == set(plans[0]) for x in plans) and len(plans[0]) >= 2
    for u in plans[0]:
        for x in plans[1:]:
            assert np.array_equal(x[u].pos, plans[0][u].pos)
            assert x[u].back_s == plans[0][u].back_s
    assert {rep.clusters[c].choice for rep in machine.replicas for c in rep.clusters} \
        == {next(iter(machine.replicas[0].clusters.values())).choice}
    for o, rep in enumerate(machine.replicas):
        if o in rep.plans:  # the own row is the mission path plus the own displacement
            assert o in out and out[o][0] == "set"
            assert np.abs(out[o][1] - rep.plans[o].pos).max() < 1e-9


def test_shared_and_per_uav_replicas_fly_the_same_bits():
    """Exact views: the one replica per encounter that fly_in_flight computes is every UAV's
    own replica (tested above), flown whole."""
    p, v = encounters(3, 2, 3)
    shared = fly_in_flight(p, v, bp_models())
    own = fly_in_flight(p, v, bp_models(), shared_replicas=False)
    assert np.array_equal(shared.min_separation_m, own.min_separation_m)
    assert np.array_equal(shared.energy_J, own.energy_J)
    assert shared.events == own.events


def test_a_small_closed_loop_of_three_uavs():
    """Random 3-UAV encounters first seen 5–8 s before their conflicts: exact views keep
    d_safe (to the tracking's 2 cm) at a small energy; under noise every pair stays beyond
    d_col and the same seed flies the same bits twice."""
    p, v = encounters(3, 3, 103)
    exact = fly_in_flight(p, v, bp_models())
    assert np.all(exact.min_separation_m >= C.d_safe_m - 0.02), exact.min_separation_m
    assert np.all((exact.energy_increase_pct > 0) & (exact.energy_increase_pct < 1.0))
    decided = [e for ev in exact.events for e in ev if e["event"] == "decide"]
    assert decided and all(len(e["cluster"]) >= 2 for e in decided)
    noisy = [fly_in_flight(p[:2], v[:2], bp_models(), sensing=Sensing(0.1, 0.1), seed=1)
             for _ in range(2)]
    assert np.array_equal(noisy[0].min_separation_m, noisy[1].min_separation_m)
    assert np.all(noisy[0].min_separation_m >= C.d_col_m)


def test_evaluate_scenarios_with_any_number_of_uavs(tmp_path):
    """A 3-UAV and a 2-UAV scenario in one file: one record each in file order, the worst
    pair and the mean energy increase for three, the two-UAV loop's flight for two."""
    p3, v3 = encounters(3, 1, 11)
    pair_p = np.array([[-20.0, 0.0], [20.0, 0.5]])
    pair_v = np.array([[4.0, 0.0], [-4.0, 0.0]])
    scenarios = [(p3[0], v3[0]), (pair_p, pair_v)]
    file = tmp_path / "mine.json"
    file.write_text(json.dumps([{"uavs": [{"position": a.tolist(), "velocity": b.tolist()}
                                          for a, b in zip(p, w, strict=True)]}
                                for p, w in scenarios]))
    out = tmp_path / "out.json"
    run = subprocess.run([sys.executable, "-m", "trace_ocp", "evaluate", "--no-progress",
                          "--scenarios", str(file), "--json", str(out)],
                         capture_output=True, text=True, cwd=tmp_path)
    assert run.returncode == 0, run.stderr
    records = json.loads(out.read_text())["encounters"]
    assert [r["scenario"] for r in records] == [0, 1]
    three = fly_in_flight(p3, v3, bp_models())
    two = fly_in_flight(pair_p[None], pair_v[None], bp_models())
    for record, flown in zip(records, (three, two), strict=True):
        # The CLI's flight and the library's: two paths (the file's JSON, one batch per size).
        assert record["min_separation_m"] == pytest.approx(float(flown.min_separation_m[0]),
                                                           rel=1e-12, abs=1e-12)
        assert record["energy_increase_pct"] == pytest.approx(
            float(flown.energy_increase_pct[0]), rel=1e-12, abs=1e-12)
        assert {"strategies", "redecisions", "events", "success"} <= set(record)
    assert len(records[0]["strategies"]) == 3


def test_the_joint_settings_are_checked():
    import dataclasses

    for change, name in (({"cluster_t_col_s": 4.0}, "cluster_t_col_s"),
                         ({"gain_min": 4.0}, "gain_min"), ({"gain_rounds": 0}, "gain_rounds"),
                         ({"cluster_margin_sigmas": -1.0}, "cluster_margin_sigmas")):
        with pytest.raises(ValueError, match=name):
            dataclasses.replace(S, **change)
