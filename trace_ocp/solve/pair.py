"""One encounter, end to end: detect → optimize SC / DC / AC / BP (IPOPT and/or PSO) → fly → label.

BP is the minimum-snap lateral bump (:mod:`trace_ocp.maneuvers.bump`), a reciprocal maneuver that
is not
a waypoint strategy: its four parameters are optimized by IPOPT over the flown simulator
(:mod:`trace_ocp.optimize.flown.bump`; also for ``--solver boundary``, which is SC/DC's method) or
by
PSO (:mod:`trace_ocp.optimize.pso.bump`), and it is labelled against the other strategies by the
same
constrained dominance.

Every maneuver an optimizer returns is flown in the reference simulator and the numbers reported
are the simulator's (SPEC.md §3); IPOPT's model energy (collocation or shooting) is reported
next to it. The
chosen strategy is the constrained-dominance label (§3.5.1) among the IPOPT results, or among
the results of the only solver run.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.dataset import BUMP, BUMP_SOLVERS
from trace_ocp.encounter import Detection, designate, detect
from trace_ocp.labels import Outcome, label
from trace_ocp.maneuvers.bump import BumpProblem, bump_reference, offsets_m
from trace_ocp.maneuvers.reference import outer_times_s, straight_paths
from trace_ocp.maneuvers.waypoints import (
    TIMINGS,
    ReciprocalProblem,
    Strategy,
    apex_time,
    plan_problem,
    reciprocal_assignment,
    t2_bounds,
    validated_problem,
)
from trace_ocp.result import ManeuverResult, finite_or_none
from trace_ocp.scenario import Scenario, check_scenario
from trace_ocp.sim.flight import (
    energy_increase_pct,
    fly_plan,
    fly_reference,
    followed_reference,
    inner_times_s,
    maneuver_reference,
    tracking_error_m,
)
from trace_ocp.sim.quadrotor import FlightResult

# IPOPT on the maneuver NLP, the paper's PSO, and the structure-exploiting boundary method.
SOLVERS = ("ipopt", "pso", "boundary")
# The IPOPT NLP's transcriptions, as trace_ocp.optimize.ocp.driver names them (kept here so that
# the CLI
# can list them without importing CasADi; a test checks the two agree).
TRANSCRIPTIONS = ("collocation", "shooting")
# Output name of each strategy's attribute, and its conversion from SI (m/s or rad).
ATTRIBUTE_OUTPUT = {Strategy.SC: ("delta_v_mps", 1.0), Strategy.DC: ("phi_deg", 180.0 / math.pi),
                    Strategy.AC: ("psi_deg", 180.0 / math.pi)}


@dataclass(frozen=True)
class PreparedEncounter:
    """A 2-UAV scenario with its detection, the A/B designation (SPEC.md §2) and the rule
    that times the maneuver (:data:`~trace_ocp.maneuvers.waypoints.TIMINGS`)."""

    scenario: Scenario
    detection: Detection
    a_index: int
    timing: str = "paper"
    # The maneuver's apex t3 (eq. 20) under ``timing`` (trace_ocp.maneuvers.waypoints.apex_time);
    # None
    # when no collision is predicted.
    t3_s: float | None = None

    @property
    def apex_s(self) -> float:
        """:attr:`t3_s`, refused when no collision is predicted (nothing to time)."""
        if self.t3_s is None:
            raise ValueError("detection: no collision is predicted, so no maneuver is timed")
        return self.t3_s

    @property
    def order(self) -> np.ndarray:
        """Indices of the file's UAVs in designation order (A, B)."""
        return np.array([self.a_index, 1 - self.a_index])

    @property
    def file_order(self) -> np.ndarray:
        """Indices of the designation-ordered UAVs in file order."""
        return np.argsort(self.order)

    @property
    def positions_m(self) -> np.ndarray:
        return self.scenario.positions_m[self.order]

    @property
    def velocities_mps(self) -> np.ndarray:
        return self.scenario.velocities_mps[self.order]

    @property
    def roles(self) -> list[str]:
        return ["A" if i == self.a_index else "B" for i in range(2)]

    def problem(self, strategy: Strategy, config: TraceConfig = DEFAULT_CONFIG
                ) -> ReciprocalProblem:
        """The reciprocal problem of ``strategy`` on the apex, from the states :func:`prepare`
        validated (designation order): the optimizers take it without checking them again."""
        return validated_problem(self.positions_m, self.velocities_mps, self.apex_s, strategy,
                                 config)


def prepare(scenario: Scenario, config: TraceConfig = DEFAULT_CONFIG, *,
            timing: str = "paper") -> PreparedEncounter:
    """Detect (eqs. 2–4) and designate A/B for a 2-UAV scenario inside the physical envelope
    (:func:`trace_ocp.scenario.check_scenario`); ``timing`` times the maneuvers."""
    if timing not in TIMINGS:
        raise ValueError(f"--timing: must be one of {TIMINGS}, got {timing!r}")
    if scenario.n_uavs != 2:
        raise ValueError(f"uavs: a reciprocal maneuver takes 2 UAVs, got {scenario.n_uavs}")
    check_scenario(scenario, config)
    p, v = scenario.positions_m, scenario.velocities_mps
    detection = detect(p[0], v[0], p[1], v[1], d_col=config.d_col_m, horizon_s=config.horizon_s,
                       config=config)
    t3 = (apex_time(detection.t_col, detection.t_min, timing, config) if detection.collision
          else None)
    return PreparedEncounter(scenario, detection, designate(p[0], v[0], p[1], v[1]).a_index,
                             timing, t3)


def check_maneuver(enc: PreparedEncounter, strategy: Strategy | None,
                   config: TraceConfig = DEFAULT_CONFIG) -> tuple[float, float]:
    """Refuse, in one line, an encounter that ``strategy`` cannot serve: no collision ahead, a
    collision that has begun (inside d_col at t = 0), one too soon or too late for the horizon,
    AC on a 2-D scenario. ``strategy`` None: a maneuver that is not a waypoint strategy (the
    bump), which needs the same window as every maneuver the decision flies
    (:mod:`trace_ocp.decide.decide`). Returns the bounds of t2 (s)."""
    if strategy is Strategy.AC and enc.scenario.dim != 3:
        raise ValueError("--strategy: AC needs a 3-D scenario (positions and velocities with z)")
    det = enc.detection
    if not det.collision:
        raise ValueError("--strategy: no collision is predicted within the horizon, so there is "
                         "nothing to avoid")
    if det.t_col == 0.0:
        gap = float(np.linalg.norm(enc.positions_m[0] - enc.positions_m[1]))
        raise ValueError(f"uavs: the UAVs are {gap:.6g} m apart at t = 0, already within d_col "
                         f"= {config.d_col_m:g} m: the collision has begun and no maneuver can "
                         "avoid it")
    try:
        return t2_bounds(enc.apex_s, config)
    except ValueError as exc:
        raise ValueError("uavs: " + str(exc).removeprefix("t_col_s: ")) from None


def flight_summary(enc: PreparedEncounter, flight: FlightResult, k: int,
                   baseline_energy_J: float, config: TraceConfig = DEFAULT_CONFIG,
                   reference_m: np.ndarray | None = None) -> dict:
    """The JSON-ready scalars of row ``k`` of a flight, UAVs in file order.

    With ``reference_m`` (the planned positions (U, T, 3) on the flight's grid, designation
    order) it also says whether the vehicles followed their references: ``tracking_error_m``
    (the larger UAV's largest distance from its reference; null if one lost control, per UAV
    in ``uavs``) and ``followed_reference`` (within ``config.tracking_tol_m``).
    """
    energy = float(flight.energy_J[k].sum())
    separation = float(flight.min_separation_m[k])
    speed = float(flight.max_speed_mps[k].max())
    uavs = [{"role": enc.roles[i], "energy_J": finite_or_none(flight.energy_J[k, j]),
             "max_speed_mps": finite_or_none(flight.max_speed_mps[k, j])}
            for i, j in enumerate(enc.file_order)]
    summary = {
        "energy_J": finite_or_none(energy),
        "energy_increase_pct": finite_or_none(energy_increase_pct(energy, baseline_energy_J)),
        "uavs": uavs,
        "min_separation_m": separation,
        "max_speed_mps": finite_or_none(speed),
        "feasible": Outcome(energy, separation, speed).feasible(config),
        "collision_free": bool(separation >= config.d_col_m),
        "lost_control": bool(flight.lost_control[k].any()),
    }
    if reference_m is not None:
        error = tracking_error_m(_row(flight, k), reference_m)[0]
        for uav, j in zip(uavs, enc.file_order, strict=True):
            uav["tracking_error_m"] = finite_or_none(error[j])
        summary["tracking_error_m"] = finite_or_none(error.max())
        summary["followed_reference"] = bool(followed_reference(error, config).all())
    return summary


def _row(flight: FlightResult, k: int) -> FlightResult:
    """Row ``k`` of a batch of flights as a batch of one."""
    fields = {f.name: getattr(flight, f.name) for f in dataclasses.fields(flight)}
    return FlightResult(**{name: (value if name == "t_s" or value is None else value[k:k + 1])
                           for name, value in fields.items()})


def trajectory_record(enc: PreparedEncounter, flight: FlightResult, k: int,
                      planned_m: np.ndarray | None = None) -> dict:
    """``t`` (0…t_H at the attitude rate), executed (and planned) positions per UAV, file order."""
    record = {"t": flight.t_s.tolist(),
              "positions": [flight.positions[k, j].tolist() for j in enc.file_order]}
    if planned_m is not None:
        record["planned_positions"] = [planned_m[j].tolist() for j in enc.file_order]
    return record


def fly_attributes(enc: PreparedEncounter, strategy: Strategy, t2_s: float, attribute: float,
                   config: TraceConfig = DEFAULT_CONFIG) -> tuple[FlightResult, np.ndarray]:
    """Fly one maneuver (recorded) and return it with its planned positions at the 100 Hz grid."""
    check_maneuver(enc, strategy, config)
    maneuver = plan_problem(enc.problem(strategy, config), t2_s, attribute, config)
    planned = maneuver_reference(maneuver, config, inner_times_s(config)).pos_m[0]
    return fly_plan(maneuver, config), planned


def baseline_reference(enc: PreparedEncounter, config: TraceConfig = DEFAULT_CONFIG
                       ) -> np.ndarray:
    """The straight paths' positions (U, T, 3) at the 100 Hz grid, designation order."""
    return straight_paths(enc.positions_m, enc.velocities_mps, inner_times_s(config)).pos_m[0]


def baseline(enc: PreparedEncounter, config: TraceConfig = DEFAULT_CONFIG) -> FlightResult:
    """Both UAVs on their original straight paths (the reference of every energy increase),
    recorded, from the states :func:`prepare` validated."""
    return fly_reference(straight_paths(enc.positions_m, enc.velocities_mps,
                                        outer_times_s(config)), config)


def run_solver(enc: PreparedEncounter, strategy: Strategy, solver: str,
               config: TraceConfig, seed: int, transcription: str = "collocation",
               baseline_energy_J: float | None = None) -> ManeuverResult:
    """Optimize one strategy with one solver of :data:`SOLVERS`: one result type for all.

    ``seed`` is PSO's; ``transcription`` selects IPOPT's NLP (the others ignore it);
    ``baseline_energy_J`` (the straight flights) spares the boundary method one flight.
    """
    # Every optimizer times the maneuver on the apex t3 where the paper puts t_col.
    p, v, t_col = enc.positions_m, enc.velocities_mps, enc.apex_s
    if solver == "ipopt":
        from trace_ocp.optimize.ocp import solve_maneuver

        sol = solve_maneuver(p, v, t_col, strategy, config, transcription=transcription)
        return sol.result()
    if solver == "boundary":
        from trace_ocp.optimize.boundary import solve_boundary_problem

        return solve_boundary_problem(enc.problem(strategy, config), config,
                                      baseline_energy_J=baseline_energy_J)
    if solver == "pso":
        from trace_ocp.optimize.pso.pair import solve_pso_problem

        return solve_pso_problem(enc.problem(strategy, config), config, seed=seed).result()
    raise ValueError(f"--solver: must be one of {SOLVERS}, got {solver!r}")


def _requested(strategies: Sequence[Strategy | str], solvers: Sequence[str],
               transcription: str) -> tuple[list[Strategy], bool]:
    """The waypoint strategies asked for and whether the bump is, with every solver and the
    transcription checked (one-line ``ValueError`` naming the flag)."""
    names = [s.value if isinstance(s, Strategy) else str(s).upper() for s in strategies]
    for s in solvers:
        if s not in SOLVERS:
            raise ValueError(f"--solver: must be one of {SOLVERS}, got {s!r}")
    if transcription not in TRANSCRIPTIONS:
        raise ValueError(f"--transcription: must be one of {TRANSCRIPTIONS}, "
                         f"got {transcription!r}")
    return [Strategy.parse(s) for s in names if s != BUMP], BUMP in names


def pair_entry(enc: PreparedEncounter, res: ManeuverResult, base_energy_J: float,
               config: TraceConfig, with_trajectories: bool) -> dict:
    """One SC / DC / AC optimum as a ``maneuvers`` entry: :meth:`ManeuverResult.to_dict` with
    the strategy's named attribute, the recorded flight's summary (:func:`flight_summary`)
    and each UAV's own strategy, t2 and signed attribute in ``uavs``."""
    strategy = Strategy.parse(res.strategy_name)
    # The pair's optimizers rank unrecorded batches (IPOPT, PSO, boundary): the reported
    # optimum is flown here once, recorded, for its trajectory and tracking error.
    flight, planned = fly_attributes(enc, strategy, res.t2_s, res.attribute, config)
    name, scale = ATTRIBUTE_OUTPUT[strategy]
    fields = res.to_dict()
    entry = {"strategy": fields.pop("strategy"), "solver": fields.pop("solver"),
             "t2_s": float(fields.pop("t2_s")), name: float(fields.pop("attribute")) * scale}
    entry |= flight_summary(enc, flight, 0, base_energy_J, config, reference_m=planned)
    # Each UAV's own strategy, t2 and signed attribute, as the mixed maneuver reports them:
    # the reciprocal maneuver is the case of a shared t2 and |attribute|.
    own = reciprocal_assignment(strategy, enc.positions_m, enc.velocities_mps,
                                res.t2_s, res.attribute).permuted(enc.file_order)
    for uav, assigned in zip(entry["uavs"], own.to_list(), strict=True):
        uav |= assigned
    entry |= fields
    if with_trajectories:
        entry["trajectory"] = trajectory_record(enc, flight, 0, planned)
    return entry


def solve_encounter(scenario: Scenario, strategies: Sequence[Strategy | str] = ("SC", "DC"),
                    solvers: Sequence[str] = ("ipopt",), config: TraceConfig = DEFAULT_CONFIG,
                    *, seed: int = 0, with_trajectories: bool = True,
                    transcription: str = "collocation", timing: str = "paper") -> dict:
    """Optimize every (strategy, solver), fly each optimum, and label the encounter.

    Returns the JSON-ready result of ``python -m trace_ocp solve``: ``detection``,
    ``baseline``, ``maneuvers`` (one entry per strategy and solver) and ``chosen`` (None when
    no collision is predicted or nothing was solved). ``transcription`` is IPOPT's NLP;
    ``timing`` the rule that places the apex t3 (:func:`trace_ocp.maneuvers.waypoints.apex_time`),
    reported with t3 as ``timing`` and ``apex_s``. The scenario is validated once, here
    (:func:`prepare`); everything below takes its validated arrays.

    A scenario of more than 2 UAVs goes to the mixed maneuver (§5.2.2,
    :func:`trace_ocp.solve.mixed.solve_mixed_encounter`): "ipopt" is the exact enumeration of
    the strategy combinations, "pso" MDPSO; ``transcription`` does not apply there.
    """
    if isinstance(scenario, Scenario) and scenario.n_uavs > 2:
        if timing != "paper":
            raise ValueError("--timing: the mixed maneuver of more than 2 UAVs times every UAV "
                             "on its own t_col (docs/multi-uav.md); only 'paper' applies")
        from trace_ocp.solve.mixed import solve_mixed_encounter

        return solve_mixed_encounter(scenario, strategies, solvers, config, seed=seed,
                                     with_trajectories=with_trajectories)
    strategies, with_bump = _requested(strategies, solvers, transcription)
    enc = prepare(scenario, config, timing=timing)
    if Strategy.AC in strategies and scenario.dim != 3:
        raise ValueError("--strategy: AC needs a 3-D scenario (positions and velocities with z)")
    if enc.detection.collision:
        for strategy in strategies:
            check_maneuver(enc, strategy, config)
        if with_bump:
            check_maneuver(enc, None, config)
        if "ipopt" in solvers and transcription == "collocation" and len(strategies) > 1:
            # The later strategies' NLPs are read from the disk cache while the baseline
            # flies and the first strategy is solved.
            from trace_ocp.optimize.ocp.collocation import preload

            preload(strategies[1:], scenario.dim, config)
    base = baseline(enc, config)
    base_energy = float(base.energy_J[0].sum())
    result: dict = {
        "scenario": scenario.to_dict(), "roles": enc.roles,
        "detection": enc.detection.to_dict(), "timing": timing, "apex_s": enc.t3_s,
        "baseline": {"energy_J": base_energy,
                     "min_separation_m": float(base.min_separation_m[0])},
        "maneuvers": [], "chosen": None,
    }
    if not enc.detection.collision:
        return result
    for strategy in strategies:
        for solver in solvers:
            res = run_solver(enc, strategy, solver, config, seed, transcription, base_energy)
            result["maneuvers"].append(pair_entry(enc, res, base_energy, config,
                                                  with_trajectories))
    if with_bump:
        for solver in dict.fromkeys(BUMP_SOLVERS[s] for s in solvers):
            problem, res = solve_bump(enc, solver, config, seed, base)
            result["maneuvers"].append(bump_entry(enc, problem, res, with_trajectories))
    pool = [m for m in result["maneuvers"]
            if m["solver"] in (solvers[0], BUMP_SOLVERS[solvers[0]])]
    if pool:
        result["chosen"] = label({m["strategy"]: _outcome(m) for m in pool}, config)
    return result


def solve_bump(enc: PreparedEncounter, solver: str, config: TraceConfig, seed: int,
               straight: FlightResult) -> tuple[BumpProblem, ManeuverResult]:
    """The bump (:mod:`trace_ocp.maneuvers.bump`) of a prepared encounter optimized by
    ``solver`` ("ipopt-bump" or "pso-bump"); ``straight`` is the encounter's recorded
    baseline flight (designation order), so the bump's problem does not fly it again."""
    from trace_ocp.optimize.flown.bump import SOLVER_NAME as IPOPT_NAME
    from trace_ocp.optimize.flown.bump import solve_bump_ipopt
    from trace_ocp.optimize.pso.bump import SOLVER_NAME as PSO_NAME
    from trace_ocp.optimize.pso.bump import solve_bump_pso
    from trace_ocp.sim.bump import bump_problem

    if solver not in (IPOPT_NAME, PSO_NAME):
        raise ValueError(f"solver: the bump is solved by {IPOPT_NAME} or {PSO_NAME}, "
                         f"got {solver!r}")
    problem = bump_problem(enc.positions_m, enc.velocities_mps, config, straight=straight)
    return problem, (solve_bump_pso(problem, seed) if solver == PSO_NAME
                     else solve_bump_ipopt(problem))


def bump_entry(enc: PreparedEncounter, problem: BumpProblem, res: ManeuverResult,
               with_trajectories: bool) -> dict:
    """A bump optimum (:func:`solve_bump`) as a ``maneuvers`` entry:
    :meth:`ManeuverResult.to_dict` (the parameters, ``t2_s`` its fixed start, how the solver
    ended), the summary of its recorded flight (:func:`flight_summary`; the optimizer's own
    flight, nothing is flown again), ``off_path_m`` (the largest distance of a UAV from its
    original path and schedule at the horizon) and each UAV's share and offset (m) in
    ``uavs``."""
    from trace_ocp.sim.bump import off_path_m

    if res.params is None or res.flight is None:
        raise ValueError("res: a bump entry needs the bump's parameters and recorded flight")
    config = problem.config
    x = res.params.array()
    planned = bump_reference(problem, x, inner_times_s(config)).pos_m[0]
    fields = res.to_dict()
    entry: dict = {k: fields.pop(k) for k in ("strategy", "solver", "t2_s", *res.params.to_dict())}
    entry |= flight_summary(enc, res.flight, 0, res.baseline_energy_J, config,
                            reference_m=planned)
    entry["off_path_m"] = float(off_path_m(problem, res.flight)[0])
    offsets = offsets_m(problem, x)[0]
    shares = problem.shares(x[3])[0]
    for uav, j in zip(entry["uavs"], enc.file_order, strict=True):
        uav |= {"strategy": BUMP, "share": float(shares[j]),
                "offset_m": offsets[j, :enc.scenario.dim].tolist()}
    entry |= fields
    if with_trajectories:
        entry["trajectory"] = trajectory_record(enc, res.flight, 0, planned)
    return entry


def _outcome(entry: dict) -> Outcome:
    inf = math.inf
    return Outcome(energy_J=entry["energy_J"] if entry["energy_J"] is not None else inf,
                   min_separation_m=entry["min_separation_m"],
                   max_speed_mps=(entry["max_speed_mps"] if entry["max_speed_mps"] is not None
                                  else inf))
