"""N-UAV mixed maneuvers (§5.2.2): detection over all pairs, the per-UAV assignment and its
planner against the reciprocal planner, the decomposed flights against one simulator call,
the enumeration against a dense grid, UAV-order invariance, MDPSO, solve and the CLI."""

import json
import math
import os
import pickle
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from trace_ocp import labels
from trace_ocp.cli import main
from trace_ocp.config import DEFAULT_CONFIG, MixedSettings
from trace_ocp.encounter import designate, detect, detect_all, faster_uav
from trace_ocp.maneuvers.mixed import STRAIGHT_CODE, MixedAssignment, plan_assignment, plan_batch
from trace_ocp.maneuvers.waypoints import plan
from trace_ocp.optimize.flown.mixed import latin_hypercube, solve_enumeration
from trace_ocp.optimize.pso.mixed import solve_mdpso
from trace_ocp.scenario import BUILTIN, Scenario
from trace_ocp.sim.mixed import evaluate, fly_plans, mixed_problem, outcomes_of_flight
from trace_ocp.sim.quadrotor.simulator import pair_min_separation
from trace_ocp.solve.pair import solve_encounter
from trace_ocp.studies.mixed_bench import (
    benchmark_problems,
    no_worse,
    random_encounter,
    summary_table,
)
from trace_ocp.studies.mixed_bench import main as bench_main

C = DEFAULT_CONFIG
SC, DC = 0, 1


def _head_on_pair():
    s = BUILTIN["head-on"]
    p, v = s.positions_m, s.velocities_mps
    d = designate(p[0], v[0], p[1], v[1])
    order = [d.a_index, d.b_index]
    return p[order], v[order]


def _three_uavs():
    """A head-on pair and a third UAV in no predicted conflict that crosses 4 m from the
    pair's meeting point, close enough for large deviations to matter."""
    p, v = _head_on_pair()
    return (np.vstack([p, [4.0, -20.0]]), np.vstack([v, [0.0, 4.0]]))


@pytest.fixture(scope="module")
def three():
    return mixed_problem(*_three_uavs())


@pytest.fixture(scope="module")
def four():
    s = BUILTIN["paper-4uav"]
    return mixed_problem(s.positions_m, s.velocities_mps)


# ---------------------------------------------------------------------------------------------
# Detection over all pairs
# ---------------------------------------------------------------------------------------------

def test_detect_all_equals_pairwise_detect_in_either_order():
    s = BUILTIN["paper-4uav"]
    p, v = s.positions_m, s.velocities_mps
    det = detect_all(p, v)
    assert det.pairs.tolist() == [[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]]
    for k, (i, j) in enumerate(det.pairs):
        assert det.pair_index(i, j) == det.pair_index(j, i) == k
        for a, b in ((i, j), (j, i)):
            one = detect(p[a], v[a], p[b], v[b])
            assert one.collision == det.detections.collision[k]
            assert one.t_col == det.detections.t_col[k] and one.d_min == det.detections.d_min[k]
    # A–C is the designed closest pair: exactly head-on, 0.31 m apart (§5.2.2).
    assert det.detections.d_min.min() == pytest.approx(0.31, abs=1e-12)
    expected = [min(det.detections.t_col[k] for k, pr in enumerate(det.pairs) if u in pr)
                for u in range(4)]
    np.testing.assert_array_equal(det.t_col_per_uav(), expected)


def test_detect_all_marks_uavs_in_no_conflict():
    det = detect_all(*_three_uavs())
    assert det.in_conflict().tolist() == [True, True, False]
    assert math.isnan(det.t_col_per_uav()[2])


def test_detect_all_refusals_name_the_field():
    with pytest.raises(ValueError, match="positions_m"):
        detect_all([[0.0, 0.0]], [[1.0, 0.0]])
    with pytest.raises(ValueError, match="velocities_mps"):
        detect_all([[0.0, 0.0], [5.0, 0.0]], [[1.0, 0.0]])
    with pytest.raises(ValueError, match=r"velocities_mps\[1\]"):
        detect_all([[0.0, 0.0], [5.0, 0.0]], [[1.0, 0.0], [99.0, 0.0]])


# ---------------------------------------------------------------------------------------------
# The assignment and the planner
# ---------------------------------------------------------------------------------------------

def test_reciprocal_assignment_gives_exactly_plans_waypoints():
    p, v = _head_on_pair()
    prob = mixed_problem(p, v)
    t_col = detect(p[0], v[0], p[1], v[1]).t_col
    assert prob.t_col_s.tolist() == [t_col, t_col]
    t2 = np.array([0.1, 0.7, 2.2])
    phi = np.array([0.0, 0.2, np.deg2rad(30.0)])
    ref = plan("DC", p, v, t_col, t2, phi)
    mixed = plan_batch(prob, np.full((3, 2), DC), np.repeat(t2[:, None], 2, 1),
                       np.repeat(phi[:, None], 2, 1))
    np.testing.assert_array_equal(mixed.times_s, ref.times_s)
    np.testing.assert_array_equal(mixed.waypoints_m, ref.waypoints_m)
    dv = np.array([0.0, 1.0, 3.5])
    sign = np.full(2, -1.0)
    sign[faster_uav(p[0], v[0], p[1], v[1]).faster_index] = 1.0
    ref = plan("SC", p, v, t_col, t2, dv)
    mixed = plan_batch(prob, np.full((3, 2), SC), np.repeat(t2[:, None], 2, 1),
                       dv[:, None] * sign)
    np.testing.assert_array_equal(mixed.waypoints_m, ref.waypoints_m)
    # Through the assignment type too.
    one = plan_assignment(prob, MixedAssignment(("DC", "DC"), (0.7, 0.7), (0.2, 0.2)))
    np.testing.assert_array_equal(one.waypoints_m[0], plan("DC", p, v, t_col, 0.7, 0.2)
                                  .waypoints_m[0])


def test_straight_uav_has_no_waypoints(three):
    out = plan_assignment(three, MixedAssignment(("SC", "DC", None), (1.0, 1.0, 0.0),
                                                 (0.5, -0.1, 0.0)))
    assert out.codes[0].tolist() == [SC, DC, STRAIGHT_CODE]
    assert np.isnan(out.waypoints_m[0, 2]).all() and np.isfinite(out.waypoints_m[0, :2]).all()


@pytest.mark.parametrize(("kwargs", "field"), [
    ({"strategies": ("SC", "AC"), "t2_s": (1.0, 1.0), "attribute": (0.0, 0.0)},
     r"strategies\[1\]"),
    ({"strategies": ("SC", "DC"), "t2_s": (1.0, float("nan")), "attribute": (0.0, 0.0)},
     r"t2_s\[1\]"),
    ({"strategies": ("SC", "DC"), "t2_s": (1.0, 1.0), "attribute": (0.0,)}, "attribute"),
    ({"strategies": ("SC", "DC"), "t2_s": (0.0, 1.0), "attribute": (0.0, 0.0)},
     r"t2_s\[0\]"),
    ({"strategies": ("SC", None), "t2_s": (1.0, 1.0), "attribute": (0.0, 0.0)},
     r"t2_s\[1\]"),
    ({"strategies": ("SC", "DC"), "t2_s": (1.0, True), "attribute": (0.0, 0.0)},
     r"t2_s\[1\]"),
    ({"strategies": "SC", "t2_s": (1.0,), "attribute": (0.0,)}, "strategies"),
])
def test_assignment_refusals_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        MixedAssignment(**kwargs)


@pytest.mark.parametrize(("assignment", "field"), [
    (MixedAssignment(("SC", "DC", "DC"), (1.0, 1.0, 1.0), (0.0, 0.0, 0.0)), r"strategies\[2\]"),
    (MixedAssignment(("SC", None, None), (1.0, 0.0, 0.0), (0.0, 0.0, 0.0)), r"strategies\[1\]"),
    (MixedAssignment(("SC", "DC", None), (2.95, 1.0, 0.0), (0.0, 0.0, 0.0)), r"t2_s\[0\]"),
    (MixedAssignment(("SC", "DC", None), (1.0, 1.0, 0.0), (-4.5, 0.0, 0.0)),
     r"attribute\[0\]"),
    (MixedAssignment(("SC", "DC", None), (1.0, 1.0, 0.0), (0.0, 0.6, 0.0)),
     r"attribute\[1\]"),
    (MixedAssignment(("SC", "DC"), (1.0, 1.0), (0.0, 0.0)), "strategies"),
])
def test_assignment_against_the_encounter_names_the_field(three, assignment, field):
    with pytest.raises(ValueError, match=field):
        three.check(assignment)


def test_problem_refusals():
    with pytest.raises(ValueError, match="positions_m"):
        mixed_problem([[0.0, 0.0]], [[1.0, 0.0]])
    with pytest.raises(ValueError, match=r"positions_m\[1\]"):
        mixed_problem([[0.0, 0.0], [0.0, 0.0]], [[1.0, 0.0], [-1.0, 0.0]])
    with pytest.raises(ValueError, match="uavs: UAV 0 is already within d_col"):
        mixed_problem([[0.0, 0.0], [1.0, 0.0], [50.0, 50.0]],
                      [[1.0, 0.0], [-1.0, 0.0], [1.0, 0.0]])
    with pytest.raises(ValueError, match="fd_step_unit"):
        MixedSettings(fd_step_unit=0.5)
    with pytest.raises(ValueError, match="seed_points"):
        MixedSettings(seed_points=0)


# ---------------------------------------------------------------------------------------------
# Flights: decomposed per UAV = one simulator call
# ---------------------------------------------------------------------------------------------

def test_pair_min_separation_is_the_simulators(four):
    f = four.straight
    n = four.n_uavs
    ia, ib = np.triu_indices(n, 1)
    dist, _ = pair_min_separation(f.positions[0], f.velocities[0], ia, ib)
    np.testing.assert_array_equal(dist, f.pair_min_separation_m[0][ia, ib])


def test_decomposed_flights_equal_one_simulator_call(three, four):
    for prob in (three, four):
        rng = np.random.default_rng(3)
        n = prob.n_uavs
        codes = np.where(prob.moving, rng.integers(0, 2, (5, n)), STRAIGHT_CODE)
        lower, upper = prob.lower_upper(codes)
        x = lower + rng.random((5, n, 2)) * (upper - lower)
        x = np.where(prob.moving[None, :, None], x, 0.0)
        x[1] = x[0]  # repeated candidates are flown once
        codes[1] = codes[0]
        split = evaluate(prob, codes, x[..., 0], x[..., 1])
        whole = outcomes_of_flight(fly_plans(prob, plan_batch(prob, codes, x[..., 0],
                                                              x[..., 1])), prob)
        for name in ("energy_J", "max_speed_mps", "pair_separation_m", "lost_control"):
            np.testing.assert_array_equal(getattr(split, name), getattr(whole, name))
        assert split.flights < whole.flights


def test_straight_assignment_flies_the_baseline(three):
    out = evaluate(three, np.array([[SC, SC, STRAIGHT_CODE]]), np.array([[1.0, 1.0, 0.0]]),
                   np.zeros((1, 3)))
    # δV = 0 is the straight path up to the minimum-snap solve's rounding.
    assert out.energy_J.sum() == pytest.approx(three.baseline_energy_J, rel=1e-9)
    assert out.pair_separation_m.min() == pytest.approx(
        float(three.straight.min_separation_m[0]), abs=1e-6)


# ---------------------------------------------------------------------------------------------
# The optimizers
# ---------------------------------------------------------------------------------------------

GRID_POINTS = 11  # per variable: 4 combinations × 11⁴ candidates


def test_enumeration_matches_a_dense_grid(three):
    """Three UAVs, two maneuvering (4 variables per combination): every combination's
    11⁴ grid is flown (the per-UAV flights are shared, so it is cheap); the enumeration must
    be feasible and no worse than the grid's best beyond 0.01 % of the energy."""
    res = solve_enumeration(three)
    assert res.feasible()
    g = np.linspace(0.0, 1.0, GRID_POINTS)
    mesh = np.stack(np.meshgrid(g, g, g, g, indexing="ij"), -1).reshape(-1, 4)
    best = None
    for c0 in (SC, DC):
        for c1 in (SC, DC):
            codes = np.array([c0, c1, STRAIGHT_CODE])
            lower, upper = three.lower_upper(codes)
            t2 = np.zeros((len(mesh), 3))
            attr = np.zeros((len(mesh), 3))
            for u in (0, 1):
                t2[:, u] = lower[u, 0] + mesh[:, 2 * u] * (upper[u, 0] - lower[u, 0])
                attr[:, u] = lower[u, 1] + mesh[:, 2 * u + 1] * (upper[u, 1] - lower[u, 1])
            out = evaluate(three, np.broadcast_to(codes, t2.shape), t2, attr)
            k = labels.best_index(*out.totals())
            cand = tuple(float(x[k]) for x in out.totals())
            if best is None or labels.dominates(labels.Outcome(*cand), labels.Outcome(*best)):
                best = cand
    assert labels.Outcome(*best).feasible()
    assert res.energy_J <= best[0] * (1 + 1e-4)


def test_uav_order_does_not_change_the_result(three):
    res = solve_enumeration(three, MixedSettings(seed_points=16, ipopt_max_iter=15))
    order = [2, 0, 1]
    p, v = _three_uavs()
    shuffled = solve_enumeration(mixed_problem(p[order], v[order]),
                                 MixedSettings(seed_points=16, ipopt_max_iter=15))
    assert shuffled.assignment == res.assignment.permuted(order)
    # The same flights bit for bit; only the sum over UAVs runs in another order.
    np.testing.assert_array_equal(shuffled.uav_energy_J, res.uav_energy_J[order])
    assert shuffled.energy_J == pytest.approx(res.energy_J, rel=1e-15)
    assert shuffled.min_separation_m == res.min_separation_m


def test_paper_4uav_case_meets_its_targets(four):
    """§5.2.2: original paths within 0.31 m; every pair ≥ 3.0 m flown, energy increase ≤ the
    paper's +2.5 %; enumeration no worse than MDPSO."""
    assert float(four.straight.min_separation_m[0]) == pytest.approx(0.31, abs=0.01)
    res = solve_enumeration(four)
    assert res.feasible() and res.min_separation_m >= C.separation_limit_m
    increase = 100 * (res.energy_J / four.baseline_energy_J - 1)
    assert 0 < increase <= 2.5
    pso = solve_mdpso(four, seed=0)
    assert no_worse({"energy_J": res.energy_J, "min_separation_m": res.min_separation_m,
                     "max_speed_mps": res.max_speed_mps},
                    {"energy_J": pso.energy_J, "min_separation_m": pso.min_separation_m,
                     "max_speed_mps": pso.max_speed_mps})


def test_enumeration_imports_no_casadi():
    """The solve process of an encounter the surrogate solves needs no CasADi: the flown
    IPOPT base imports it when it builds a solver (0.2-0.4 s a process)."""
    code = ("import sys, trace_ocp.optimize.flown.mixed, trace_ocp.solve.mixed; "
            "print('casadi' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    assert out.stdout.strip() == "False"


def test_benchmark_command_names_its_outputs_and_times_commands(tmp_path):
    """--uavs/--n write benchmark-<sizes>uav-<n>.*; the table gains the solve-command columns
    when every row has its command time."""
    assert bench_main(["--uavs", "3", "--n", "1", "--no-matched", "--no-progress",
                       "--out", str(tmp_path)]) == 0
    for ext in ("md", "json", "png"):
        assert (tmp_path / f"benchmark-3uav-1.{ext}").stat().st_size > 0
    rows = json.loads((tmp_path / "benchmark-3uav-1.json").read_text())["rows"]
    assert "solve command" not in summary_table(rows)
    for r, seconds in zip(rows, (1.0, 2.0), strict=True):
        r["command_s"] = seconds
    table = summary_table(rows)
    assert "solve command" in table and "| 1.00 (1.00) / 2.00 (2.00) | 1 / 1 |" in table


def test_benchmark_only_reruns_one_row_of_the_same_draws(tmp_path, capsys):
    """--only K solves encounter K of the full run's draws, alone (-only-K in the names);
    an index outside --n is refused naming the flag."""
    assert bench_main(["--uavs", "3", "--n", "2", "--only", "1", "--no-matched",
                       "--no-progress", "--out", str(tmp_path)]) == 0
    rows = json.loads((tmp_path / "benchmark-3uav-2-only-1.json").read_text())["rows"]
    assert {(r["encounter"], r["solver"]) for r in rows} == {(1, "ipopt-enum"), (1, "mdpso")}
    full = benchmark_problems((3,), 2)[(3, 1)]
    assert rows[0]["baseline_energy_J"] == full.baseline_energy_J
    with pytest.raises(SystemExit):
        bench_main(["--uavs", "3", "--n", "2", "--only", "2", "--out", str(tmp_path)])
    assert "--only" in capsys.readouterr().err


def test_mdpso_is_seeded_bounded_and_counts_flights(three):
    a = solve_mdpso(three, seed=4, particles=8, iterations=6)
    b = solve_mdpso(three, seed=4, particles=8, iterations=6)
    assert a.assignment == b.assignment and a.energy_J == b.energy_J
    three.check(a.assignment)  # inside eq. 31's bounds, straight UAV kept straight
    assert a.assignment.strategies[2] is None
    assert a.evaluations == 8 * 6 * 2
    only_dc = solve_mdpso(three, seed=4, particles=8, iterations=3, allowed=(DC,))
    assert only_dc.assignment.strategies[:2] == ("DC", "DC")
    with pytest.raises(ValueError, match="particles"):
        solve_mdpso(three, particles=0)


def test_random_encounters_are_seeded_and_all_in_conflict():
    a = random_encounter(4, np.random.default_rng(1))
    b = random_encounter(4, np.random.default_rng(1))
    np.testing.assert_array_equal(a.positions_m, b.positions_m)
    assert a.moving.all()


def test_latin_hypercube_covers_every_cell():
    x = latin_hypercube(8, 3, 0)
    assert ((x >= 0) & (x < 1)).all()
    assert all(sorted(np.floor(x[:, d] * 8).astype(int).tolist()) == list(range(8))
               for d in range(3))


# ---------------------------------------------------------------------------------------------
# solve and the CLI
# ---------------------------------------------------------------------------------------------

def test_solve_encounter_with_three_uavs(three):
    p, v = _three_uavs()
    out = solve_encounter(Scenario(p, v), with_trajectories=False)
    assert out["mixed"] and out["n_uavs"] == 3
    m = out["maneuvers"][0]
    assert m["solver"] == "ipopt-enum" and m["feasible"]
    assert m["uavs"][2] == {"strategy": "straight", "energy_J": m["uavs"][2]["energy_J"],
                            "max_speed_mps": m["uavs"][2]["max_speed_mps"], "t_col_s": None}
    assert len(m["pair_separation_m"]) == 3
    assert m["min_separation_m"] == min(x["separation_m"] for x in m["pair_separation_m"])
    assert out["chosen"] == m["strategies"]


def test_cli_solve_three_uav_file(tmp_path, capsys):
    p, v = _three_uavs()
    path = tmp_path / "three.json"
    path.write_text(json.dumps(Scenario(p, v).to_dict()))
    out = tmp_path / "out.json"
    plot = tmp_path / "out.png"
    assert main(["solve", "--scenario", str(path), "--json", str(out), "--plot",
                 str(plot)]) == 0
    text = capsys.readouterr().out
    assert "3 UAVs" in text and "min separation over all pairs" in text and "chosen:" in text
    result = json.loads(out.read_text())
    assert result["maneuvers"][0]["feasible"] and plot.stat().st_size > 0


@pytest.mark.parametrize(("args", "needle"), [
    (["--solver", "boundary"], "--solver"),
    (["--strategy", "ac"], "--strategy"),
])
def test_cli_solve_three_uav_refusals(tmp_path, capsys, args, needle):
    p, v = _three_uavs()
    path = tmp_path / "three.json"
    path.write_text(json.dumps(Scenario(p, v).to_dict()))
    assert main(["solve", "--scenario", str(path), *args]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and needle in err


def test_flown_feasibility_phase_rows_and_result(three):
    """The flown feasibility phase of a combination (ocp.mixed.SeparationNlp): its rows are
    −τ and the pair and speed margins of one N-UAV simulator call at the same maneuvers, and
    IPOPT on it, started from a flight far inside d_safe, ends on a point that flies with a
    larger smallest separation (here: feasible), never a worse one."""
    from trace_ocp.optimize.flown.mixed import (
        CombinationNlp,
        SeparationNlp,
        solve_combination_separation,
    )
    from trace_ocp.sim.mixed import fly_assignment

    codes = np.array([DC, DC, STRAIGHT_CODE])
    z0 = np.array([0.0, 0.5, 0.0, 0.5])  # t2 at its lower bound, φ = 0: the head-on itself
    nlp = CombinationNlp(three, codes)
    phase = SeparationNlp(nlp)
    tau = 0.25
    rows = phase.fly(np.append(z0, tau)[None])[0]
    flight = fly_assignment(three, nlp.assignment(z0))
    pair = flight.pair_min_separation_m[0][three.pairs[nlp.pair_rows, 0],
                                           three.pairs[nlp.pair_rows, 1]]
    reach = C.d_safe_m + MixedSettings().separation_margin_m
    assert rows[0] == -tau
    np.testing.assert_allclose(rows[1:1 + pair.size], (pair - tau * reach) / C.d_safe_m,
                               rtol=0, atol=1e-12)
    start = labels.violation(flight.energy_J[0].sum(), flight.min_separation_m[0],
                             flight.max_speed_mps[0].max())
    res = solve_combination_separation(three, codes, z0)
    assert start > 0.0 and res.violation <= start
    again = fly_assignment(three, CombinationNlp(three, codes).assignment(res.z))
    assert labels.violation(again.energy_J[0].sum(), again.min_separation_m[0],
                            again.max_speed_mps[0].max()) == res.violation
    assert res.violation == 0.0


# ---------------------------------------------------------------------------------------------
# Reproducibility: the same encounter gives the same bits whatever ran before it
# ---------------------------------------------------------------------------------------------
def _short_head_on():
    """A head-on pair 0.30 s from d_col (so t2 ≤ μ·t_col = 0.18 s) and a straight third UAV:
    no maneuver reaches d_safe, so the enumeration goes through every step, the flown IPOPT
    restarts (step 5) included, where state carried between calls would show first."""
    return (np.array([[-2.25, 0.1], [2.25, -0.1], [1.0, -12.0]]),
            np.array([[5.0, 0.0], [-5.0, 0.0], [0.0, 3.0]]))


# Solves the short head-on in a new process and pickles the whole result (recorded flight
# included), so that the parent compares every field with the same code as its own result.
FRESH_SOLVE = """
import pickle, sys
import numpy as np
from trace_ocp.optimize.flown.mixed import solve_enumeration
from trace_ocp.sim.mixed import mixed_problem
p, v = (np.array(x) for x in {states!r})
with open(sys.argv[1], "wb") as out:
    pickle.dump(solve_enumeration(mixed_problem(p, v)), out)
"""


def _solve_in_fresh_process(tmp_path, env_extra=None):
    out = tmp_path / "fresh.pkl"
    states = tuple(x.tolist() for x in _short_head_on())
    root = str(Path(__file__).resolve().parents[1])
    env = {**os.environ, **(env_extra or {}),
           "PYTHONPATH": os.pathsep.join([root, *filter(None, [os.environ.get("PYTHONPATH")])])}
    done = subprocess.run([sys.executable, "-c", FRESH_SOLVE.format(states=states), str(out)],
                          env=env, capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr
    with out.open("rb") as f:
        return pickle.load(f)  # written by this test a moment ago


def _bits(res):
    """Every figure of an enumeration result but its wall time: the reported fields, the
    per-combination table and the recorded flight, floats as their bytes."""
    fields = {k: v for k, v in res.to_dict().items() if k not in ("wall_s", "build_s")}
    arrays = {name: np.asarray(getattr(res, name), dtype=float).tobytes()
              for name in ("energy_J", "min_separation_m", "max_speed_mps", "uav_energy_J",
                           "uav_max_speed_mps", "pair_separation_m")}
    flight = {name: np.asarray(getattr(res.flight, name)).tobytes()
              for name in ("positions", "velocities", "energy_J", "max_speed_mps")}
    return json.dumps(fields, sort_keys=True), arrays, flight


@pytest.fixture(scope="module")
def short_solved():
    return solve_enumeration(mixed_problem(*_short_head_on()))


def test_enumeration_result_does_not_depend_on_what_the_process_ran_before(
        short_solved, three, tmp_path):
    """docs/multi-uav.md, "Reproducibility": the short head-on solved, another encounter
    solved, the short head-on solved again, in one process, and in a fresh process: the same
    bits every time (the project's rule for the same call twice)."""
    assert not short_solved.feasible()  # so the flown IPOPT restarts (step 5) ran
    solve_enumeration(three)
    again = solve_enumeration(mixed_problem(*_short_head_on()))
    assert _bits(again) == _bits(short_solved)
    assert _bits(_solve_in_fresh_process(tmp_path)) == _bits(short_solved)


@pytest.mark.slow
def test_enumeration_result_does_not_depend_on_numbas_cache(short_solved, tmp_path):
    """The fresh process compiles every kernel into an empty numba cache (the first `solve`
    after an install) and still gives this process's bits. With fastmath kernels (before
    b026ae1) a fresh compilation rounded differently from a cached one; the enumeration's
    restarts carried that into other results (docs/multi-uav.md, "Reproducibility")."""
    cold = _solve_in_fresh_process(tmp_path, {"NUMBA_CACHE_DIR": str(tmp_path / "numba")})
    assert any((tmp_path / "numba").rglob("*.nbi")), "the fresh process did not compile"
    assert _bits(cold) == _bits(short_solved)
