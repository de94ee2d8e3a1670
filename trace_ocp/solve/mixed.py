"""One N-UAV encounter end to end (N > 2): detect over all pairs → mixed maneuver (exact
enumeration with IPOPT, or MDPSO) → fly with all N UAVs → report (§5.2.2).

:func:`trace_ocp.solve.pair.solve_encounter` hands scenarios with more than two UAVs here; the
result
is the JSON-ready dict ``python -m trace_ocp solve`` prints (:func:`mixed_summary`) and writes.
Every number is the reference simulator's flight of the returned assignment.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from trace_ocp.config import (
    DEFAULT_CONFIG,
    DEFAULT_MIXED_SETTINGS,
    MAX_ENUMERATION_UAVS,
    MAX_MDPSO_UAVS,
    MixedSettings,
    TraceConfig,
)
from trace_ocp.maneuvers.mixed import MIXED_STRATEGIES, STRAIGHT_CODE, MixedProblem, plan_assignment
from trace_ocp.maneuvers.waypoints import Strategy
from trace_ocp.minsnap import minimum_snap_batch
from trace_ocp.result import ManeuverResult, finite_or_none
from trace_ocp.scenario import Scenario, check_scenario
from trace_ocp.sim.flight import (
    energy_increase_pct,
    followed_reference,
    inner_times_s,
    tracking_error_m,
)
from trace_ocp.sim.mixed import mixed_problem

# solve's solver names → the mixed maneuver's optimizers.
MIXED_SOLVERS = {"ipopt": "enumeration", "pso": "mdpso"}
# The most UAVs each optimizer serves in about a minute (trace_ocp.config, measured there).
MAX_UAVS = {"ipopt": MAX_ENUMERATION_UAVS, "pso": MAX_MDPSO_UAVS}


def check_size(n_uavs: int, solvers: Sequence[str]) -> None:
    """Refuse, before any work, an encounter too large for one of ``solvers``: the exact
    enumeration solves all 2^N strategy combinations (eq. 31's s_i ∈ {SC, DC} per UAV), MDPSO
    flies every candidate with all N UAVs and their N(N−1)/2 pairs."""
    for s in solvers:
        if s in MAX_UAVS and n_uavs > MAX_UAVS[s]:
            what = ("the exact enumeration of the 2^N strategy combinations" if s == "ipopt"
                    else "MDPSO")
            other = (f"; --solver pso takes up to {MAX_UAVS['pso']}"
                     if s == "ipopt" and n_uavs <= MAX_UAVS["pso"] else "")
            raise ValueError(f"uavs: {n_uavs} UAVs; --solver {s} ({what}) serves at most "
                             f"{MAX_UAVS[s]} in about a minute{other}")


def _allowed(strategies: Sequence[Strategy | str]) -> tuple[int, ...]:
    parsed = [Strategy.parse(s) for s in strategies]
    for s in parsed:
        if s not in MIXED_STRATEGIES:
            raise ValueError(f"--strategy: the mixed maneuver of more than 2 UAVs takes SC and "
                             f"DC (Table 4), got {s.value}")
    return tuple(sorted({MIXED_STRATEGIES.index(s) for s in parsed}))


def run_mixed_solver(problem: MixedProblem, solver: str, *, seed: int = 0,
                     allowed: tuple[int, ...] = (0, 1),
                     settings: MixedSettings = DEFAULT_MIXED_SETTINGS,
                     progress: bool = False) -> ManeuverResult:
    """One optimizer of :data:`MIXED_SOLVERS` on ``problem``."""
    check_size(problem.n_uavs, (solver,))
    if solver == "ipopt":
        from trace_ocp.optimize.flown.mixed import solve_enumeration

        return solve_enumeration(problem, settings, allowed=allowed, progress=progress)
    if solver == "pso":
        from trace_ocp.optimize.pso.mixed import solve_mdpso

        return solve_mdpso(problem, seed=seed, settings=settings, allowed=allowed)
    raise ValueError(f"--solver: with more than 2 UAVs the solvers are {sorted(MIXED_SOLVERS)} "
                     f"(exact enumeration with IPOPT, MDPSO), got {solver!r}")


def _entry(problem: MixedProblem, res: ManeuverResult, with_trajectory: bool,
           config: TraceConfig) -> dict:
    """One optimizer's assignment as a ``maneuvers`` entry, from its recorded flight (the
    optimizer's own, with all N UAVs; nothing is flown again). ``flights`` is the mixed
    JSON's name for :attr:`ManeuverResult.evaluations` (single-UAV flights)."""
    if res.assignment is None or res.flight is None or res.uav_energy_J is None:
        raise ValueError("res: a mixed entry needs the assignment, per-UAV figures and "
                         "recorded flight of trace_ocp.sim.mixed.mixed_result")
    total = res.energy_J
    uavs = []
    for i, a in enumerate(res.assignment.to_list()):
        a |= {"energy_J": finite_or_none(res.uav_energy_J[i]),
              "max_speed_mps": finite_or_none(res.uav_max_speed_mps[i]),
              "t_col_s": finite_or_none(problem.t_col_s[i])}
        uavs.append(a)
    entry = {
        "solver": res.solver, "status": res.status,
        "strategies": [u["strategy"] for u in uavs], "uavs": uavs,
        "energy_J": finite_or_none(total),
        "energy_increase_pct": finite_or_none(energy_increase_pct(total,
                                                                  res.baseline_energy_J)),
        "min_separation_m": res.min_separation_m,
        "pair_separation_m": [{"uavs": [int(i), int(j)], "separation_m": float(d)}
                              for (i, j), d in zip(problem.pairs, res.pair_separation_m,
                                                   strict=True)],
        "max_speed_mps": finite_or_none(res.max_speed_mps),
        "feasible": res.feasible(config),
        "collision_free": bool(res.min_separation_m >= config.d_col_m),
        "flights": int(res.evaluations), "wall_s": float(res.wall_s),
    }
    entry |= {k: v for k, v in res.details.items() if k != "per_combination"}
    if "per_combination" in res.details:
        entry["per_combination"] = res.details["per_combination"]
    flight = res.flight
    planned = planned_positions(problem, res)
    error = tracking_error_m(flight, planned[None])[0]
    entry["tracking_error_m"] = finite_or_none(float(error.max()))
    entry["followed_reference"] = bool(followed_reference(error, config).all())
    if with_trajectory:
        entry["trajectory"] = {"t": flight.t_s.tolist(),
                               "positions": [x.tolist() for x in flight.positions[0]],
                               "planned_positions": [x.tolist() for x in planned]}
    return entry


def planned_positions(problem: MixedProblem, res: ManeuverResult) -> np.ndarray:
    """The planned positions (N, T, 3) of a result at the 100 Hz grid: minimum snap for the
    maneuvering UAVs (eqs. 22–23), the straight path for the others."""
    plan = plan_assignment(problem, res.assignment)
    planned = np.array(problem.straight.positions[0])
    idx = np.flatnonzero(plan.codes[0] != STRAIGHT_CODE)
    if idx.size:
        v = problem.velocities_mps[idx]
        traj = minimum_snap_batch(plan.times_s[0, idx], plan.waypoints_m[0, idx], v, v)
        pos = traj(inner_times_s(problem.config), 0)
        planned[idx] = 0.0
        planned[idx, :, :pos.shape[-1]] = pos
    return planned


def solve_mixed_encounter(scenario: Scenario, strategies: Sequence[Strategy | str] = ("SC", "DC"),
                          solvers: Sequence[str] = ("ipopt",),
                          config: TraceConfig = DEFAULT_CONFIG, *, seed: int = 0,
                          with_trajectories: bool = True,
                          settings: MixedSettings = DEFAULT_MIXED_SETTINGS) -> dict:
    """Optimize the mixed maneuver of an N-UAV scenario with each solver ("ipopt": exact
    enumeration, "pso": MDPSO) and fly each result with all N UAVs. ``chosen`` is the first
    solver's per-UAV strategies (None when no collision is predicted)."""
    allowed = _allowed(strategies)
    for s in solvers:
        if s not in MIXED_SOLVERS:
            raise ValueError(f"--solver: with more than 2 UAVs the solvers are "
                             f"{sorted(MIXED_SOLVERS)}, got {s!r}")
    check_size(scenario.n_uavs, solvers)
    check_scenario(scenario, config)
    problem = mixed_problem(scenario.positions_m, scenario.velocities_mps, config)
    det = problem.detection
    result: dict = {
        "scenario": scenario.to_dict(), "n_uavs": problem.n_uavs, "mixed": True,
        "roles": [chr(ord("A") + i) if i < 26 else str(i) for i in range(problem.n_uavs)],
        "detection": {
            "collision": bool(det.detections.collision.any()),
            "t_col_s": [finite_or_none(t) for t in problem.t_col_s],
            "pairs": [{"uavs": [int(i), int(j)]} | det.detections[k].to_dict()
                      for k, (i, j) in enumerate(det.pairs)]},
        "baseline": {"energy_J": problem.baseline_energy_J,
                     "min_separation_m": float(problem.straight.min_separation_m[0]),
                     "uavs": [{"energy_J": float(e)} for e in problem.straight.energy_J[0]]},
        "maneuvers": [], "chosen": None,
    }
    if not problem.moving.any():
        return result
    for solver in solvers:
        res = run_mixed_solver(problem, solver, seed=seed, allowed=allowed, settings=settings)
        result["maneuvers"].append(_entry(problem, res, with_trajectories, config))
    result["chosen"] = result["maneuvers"][0]["strategies"]
    return result


def mixed_summary(result: dict) -> str:
    """The text ``solve`` prints for an N-UAV scenario."""
    det = result["detection"]
    n = result["n_uavs"]
    hits = [p for p in det["pairs"] if p["collision"]]
    lines = [f"{n} UAVs, {len(hits)} of {len(det['pairs'])} pairs predicted to collide"
             + (": " + ", ".join(f"{result['roles'][p['uavs'][0]]}-{result['roles'][p['uavs'][1]]}"
                                 f" at {p['t_col_s']:.3f} s" for p in hits) if hits else "")]
    base = result["baseline"]
    lines.append(f"no maneuver: energy {base['energy_J']:.2f} J, min separation "
                 f"{base['min_separation_m']:.3f} m")
    if not det["collision"]:
        lines.append("no collision predicted within the horizon: no maneuver needed")
        return "\n".join(lines)
    for m in result["maneuvers"]:
        lines.append(f"{m['solver']}: energy {_fmt(m['energy_J'], '.2f')} J "
                     f"({_fmt(m['energy_increase_pct'], '+.3f')} %), min separation over all "
                     f"pairs {m['min_separation_m']:.3f} m, max speed "
                     f"{_fmt(m['max_speed_mps'], '.2f')} m/s, feasible {m['feasible']}, "
                     f"{m['flights']} UAV flights, {m['wall_s']:.2f} s, {m['status']}")
        lines.append(f"  {'uav':4}{'strategy':9}{'t2_s':>7}{'attribute':>19}{'energy_J':>10}"
                     f"{'vmax':>7}")
        for role, u in zip(result["roles"], m["uavs"], strict=True):
            if u["strategy"] == "straight":
                attr, t2 = "-", "-"
            elif u["strategy"] == "SC":
                attr, t2 = f"delta_v={u['delta_v_mps']:+.3f} m/s", f"{u['t2_s']:.3f}"
            else:
                attr, t2 = f"phi={u['phi_deg']:+.3f} deg", f"{u['t2_s']:.3f}"
            lines.append(f"  {role:4}{u['strategy']:9}{t2:>7}{attr:>19}"
                         f"{_fmt(u['energy_J'], '10.2f')}{_fmt(u['max_speed_mps'], '7.2f')}")
        if not m["followed_reference"]:
            lines.append(f"  tracking: a vehicle strayed {m['tracking_error_m']} m from its "
                         "reference: the numbers above are that flight's")
    lines.append("chosen: " + ", ".join(f"{r}={s}" for r, s in zip(result["roles"],
                                                                    result["chosen"] or [],
                                                                    strict=False)))
    return "\n".join(lines)


def _fmt(value: float | None, spec: str) -> str:
    return "n/a" if value is None else format(value, spec)
