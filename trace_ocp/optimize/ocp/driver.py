"""Solving one maneuver NLP: seeding, multi-start, feasibility in the simulator (§3.3.3).

:func:`solve_maneuver` poses the SC, DC or AC problem of one detected two-UAV encounter
(:mod:`trace_ocp.optimize.ocp.problem`), transcribes it by direct collocation
(:mod:`trace_ocp.optimize.ocp.collocation`, the default) or single shooting
(:mod:`trace_ocp.optimize.ocp.shooting`) and solves it with IPOPT. Around the NLP, the same for
both:

* Seeding (§3.3.3: the problem is multi-modal; :mod:`~trace_ocp.optimize.ocp.seeding`). A
  batch of reference-simulator flights over a coarse grid of (t2, attribute) — 5 × 8
  candidates, attribute = 0 left out since it leaves IPOPT no feasible direction — is ranked by
  constrained dominance (§3.5.1). Where the best flies feasible, a few regula-falsi flights
  narrow the flown separation's root along the attribute at the t2 lower bound (where every
  optimum of the DoE problems lies), and that root starts IPOPT if it is better by constrained
  dominance and the transcription asks for it (``root_start``: collocation): it is
  millimetres from the optimum, so IPOPT needs about half the iterations it needs from the best
  grid point. With ``n_starts`` = 2 the best candidate whose t2 lies in the
  other half of the t2 range starts a second solve; on 20 DoE encounters (SC and DC) both
  starts always reached the same optimum (t2 at its lower bound), so the default is
  :data:`N_STARTS` = 1. For collocation the state guess is the flight of the start
  interpolated on the collocation grid, the minimum-snap knot derivatives its numpy solution;
  shooting needs only the start and the model's energy there. The best converged start wins
  (lowest model energy).
* Feasibility in the reference simulator. The model checks speed and separation at a finite
  set of points, and its closed loop has no 20/100 Hz sample-and-hold, so once flown the
  separation can fall short of the model's. The first solve asks for d_safe plus the
  transcription's ``initial_separation_margin_m`` (1 cm for both), or, from a feasible start,
  plus what the model over-states the start's flown separation and :data:`GAP_MARGIN_M` if
  that is more (near the optimum the gap is nearly the optimum's). The winner is flown; while
  its executed separation is below d_safe (or its speed above V_max), the model's target is
  moved by the shortfall plus :data:`TARGET_MARGIN_M` (:data:`TARGET_MARGIN_MPS`) and the NLP
  is re-solved warm from the previous optimum (its point and multipliers,
  :data:`~trace_ocp.optimize.ocp.ipopt.WARM_START_OPTIONS`), at most
  :data:`FEASIBILITY_ROUNDS` times. A feasible optimum whose surplus separation IPOPT's
  multipliers price above :data:`TRIM_MIN_SAVING` of the energy is re-solved with the target
  lowered by the surplus (the earlier optimum stands, and trimming ends, if that flies short).
* Feasibility phase. A start that flies infeasible first goes to the transcription's
  ``solve_separation`` (:class:`~trace_ocp.optimize.ocp.ipopt.MaxSeparation`: the largest smallest
  separation under the same dynamics, speed limit and bounds, capped at the target). Converged
  below d_safe: the energy NLP is not solved, and the result is that point with ``status``
  :data:`SEPARATION_OUT_OF_REACH`. Converged at or above d_safe: the energy NLP starts from it,
  a feasible point. Not converged within its iteration limit (the transcription's
  ``SEPARATION_MAX_ITER``: 60 collocation, 120 shooting): if its last point flies feasible, the
  energy NLP starts from it; if not, no feasible point was found, the energy NLP is not solved
  either, and the result is the less violating flight of that point and the start (``status``
  the phase's IPOPT status). Before the feasibility phase, a seeding without a feasible
  flight gets one more batch of flights along the attribute at the t2 lower bound
  (:data:`~trace_ocp.optimize.ocp.seeding.LINE_ATTRIBUTE_POINTS`); its best flight becomes
  the start if it is better by constrained dominance (a feasible one, or a smaller violation
  for the feasibility phase).
* IPOPT failures are reported (``success`` False, ``status`` the return_status), never
  replaced: every solve is listed in ``starts``.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trace_ocp import labels
from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.maneuvers.waypoints import Strategy, plan, reciprocal_problem
from trace_ocp.optimize.ocp.collocation import CollocationSettings
from trace_ocp.optimize.ocp.ipopt import separation_price_J_per_m
from trace_ocp.optimize.ocp.seeding import Flights, Start, start_points
from trace_ocp.optimize.ocp.shooting import ShootingSettings
from trace_ocp.optimize.ocp.transcription import METHODS, Transcription, transcribe
from trace_ocp.result import ManeuverResult

__all__ = ["SEPARATION_OUT_OF_REACH", "OcpSolution", "SolveRecord", "solve_maneuver"]

# What the first target asks above d_safe plus the model-minus-flight gap at a feasible start
# (_gap_target): at the optimum the gap differs from the start's by ~1 mm, and where a
# separation is dear (27 J/m on the overtaking SC test problem) every millimetre kept costs
# 1.3e-5 of the energy.
GAP_MARGIN_M = 0.0005
N_STARTS = 1
# Flights of the feasibility phase's point, each followed by a re-solve with the cap raised by
# the model-minus-flight gap when it flies short.
REACH_FLIGHT_CHECKS = 2
# Re-solves after the first flight: raising the target where it flew short, or trimming.
FEASIBILITY_ROUNDS = 6
# Extra target on top of the measured shortfall (the shortfall itself moves a little when the
# maneuver changes).
TARGET_MARGIN_M = 0.002
TARGET_MARGIN_MPS = 0.002
# A feasible optimum whose flown separation exceeds d_safe by more than TRIM_KEEP_M is
# re-solved with the target lowered by that surplus while the multipliers predict a saving
# above this fraction of the energy: a fifth of the 0.01 % that issue #11 allows against the
# oracle (collocation's margin for the closest approach between its checks flies 3.1–3.3 m
# and costs 1e-4–2e-4 of the energy on DoE problems); a warm re-solve costs 7–15 iterations.
TRIM_MIN_SAVING = 2e-5
# The surplus a trim keeps: the flown gap moves by a millimetre or so with the optimum.
TRIM_KEEP_M = 0.002
# At most this many trims; a trim that flies short ends them (the best feasible flight stands).
MAX_TRIMS = 3
# The transcription methods (trace_ocp.optimize.ocp.transcription), collocation first (the default).
TRANSCRIPTIONS = tuple(METHODS)
# The status when the feasibility phase converged below d_safe from every start: no maneuver of
# this strategy reaches the separation in the model (locally), so the energy NLP is not solved.
SEPARATION_OUT_OF_REACH = "Separation_Out_Of_Reach"


@dataclass(frozen=True)
class SolveRecord:
    """One IPOPT solve: where it started, what it returned."""

    # "start" (an energy solve from a multi-start point), "separation" (the feasibility phase
    # from a start that flies infeasible) or "refine" (an energy re-solve after a flight)
    kind: str
    start_t2_s: float
    start_attribute: float
    status: str
    success: bool
    objective_J: float
    iterations: int
    wall_s: float
    t2_s: float
    attribute: float
    separation_target_m: float
    speed_target_mps: float


@dataclass(frozen=True)
class OcpSolution:
    """Result of :func:`solve_maneuver`.

    ``attribute`` is δV (m/s, SC), φ (rad, DC) or ψ (rad, AC). ``model_energy_J`` is the
    transcribed model's energy at its optimum, ``model_separation_m`` its smallest separation
    at the path points; ``flown_*`` are the reference simulator's values for (t2, attribute).
    ``phase`` says what the reported point optimizes: "energy" (eqs. 13–19), or "separation"
    (the feasibility phase's largest smallest separation, when d_safe is out of the model's
    reach). ``success``/``status`` belong to the solve that produced the reported point, except
    when d_safe is out of reach: then ``success`` is False and ``status`` is
    :data:`SEPARATION_OUT_OF_REACH`. ``iterations`` and ``wall_s`` cover every solve, the
    seeding and the flights (not the one-off costs in ``build_s``: a solver's build at first
    use, its load from the disk cache, trace_ocp.optimize.ocp.cache, and the feasibility phase's NLP
    built at its first use; 0 once the process has them). ``minsnap_error`` is the largest
    difference between the model's minimum-snap coefficients and numpy's at the solution,
    relative to their largest magnitude.
    """

    strategy: Strategy
    transcription: str
    t2_s: float
    attribute: float
    model_energy_J: float
    model_separation_m: float
    phase: str
    success: bool
    status: str
    iterations: int
    wall_s: float
    build_s: float
    n_variables: int
    starts: tuple[SolveRecord, ...]
    separation_target_m: float
    speed_target_mps: float
    flown_energy_J: float
    flown_separation_m: float
    flown_max_speed_mps: float
    flown_feasible: bool
    minsnap_error: float
    flights: int = 0

    def result(self) -> ManeuverResult:
        """The common result type of every optimizer (the flown point's outcome)."""
        return ManeuverResult(
            self.strategy, "ipopt", self.t2_s, self.attribute, self.flown_energy_J,
            self.flown_separation_m, self.flown_max_speed_mps, self.status, self.success,
            self.iterations, self.flights, self.wall_s, self.build_s,
            {"transcription": self.transcription, "phase": self.phase,
             "model_energy_J": float(self.model_energy_J),
             "model_separation_m": float(self.model_separation_m)})


def _feasible(flown: tuple[float, float, float], config: TraceConfig) -> bool:
    return bool(labels.feasible(*flown, config=config))


def _minsnap_error(solver: Transcription, w: np.ndarray, params: np.ndarray,
                   p: np.ndarray, v: np.ndarray, t_col_s: float, t2_s: float,
                   attribute: float) -> float:
    """Model minimum-snap coefficients against numpy's at the solution (relative max-norm)."""
    from trace_ocp.sim.flight import plan_trajectories

    model = solver.evaluate(w, params)["alpha"]
    traj = plan_trajectories(plan(solver.strategy, p, v, t_col_s, t2_s, attribute,
                                  solver.config, check_bounds=False))
    err = 0.0
    for u, alpha in enumerate(model):
        ref = traj.coefficients[u].reshape(alpha.shape)
        err = max(err, float(np.abs(alpha - ref).max() / max(np.abs(ref).max(), 1e-300)))
    return err


@dataclass
class _Problem(Flights):
    """One maneuver NLP being solved: its encounter and flights (:class:`~trace_ocp.optimize.
    ocp.seeding.Flights`), its solver and parameters, the current targets, and the record of
    every solve (the state the steps of :func:`solve_maneuver` share)."""

    solver: Transcription
    params: np.ndarray
    sep_target: float
    speed_target: float
    # One-off costs at first use: the feasibility phase's NLP built, a cached NLP read.
    build_s: float = 0.0
    records: list[SolveRecord] = field(default_factory=list)

    def attributes(self, w: np.ndarray) -> tuple[float, float]:
        return self.solver.attributes(w, self.t2_lim, self.attr_lim)

    def model_separation_m(self, w: np.ndarray) -> float:
        return float(self.solver.evaluate(w, self.params)["separation_m"].min())

    def fly(self, w: np.ndarray) -> tuple[float, float, float]:
        """(energy, separation, peak speed) of the point ``w`` flown in the simulator."""
        return self.one(*self.attributes(w))

    def record(self, kind: str, t2_0: float, a_0: float, raw: Any) -> Any:
        t2_o, a_o = self.attributes(raw.w)
        self.records.append(SolveRecord(kind, t2_0, a_0, raw.status, raw.success,
                                        raw.objective_J, raw.iterations, raw.wall_s, t2_o, a_o,
                                        self.sep_target, self.speed_target))
        return raw

    def energy(self, kind: str, t2_0: float, a_0: float, w0: np.ndarray,
               warm: Any = None) -> Any:
        """One energy solve (eqs. 13–19) at the current targets; a warm start from the solve
        ``warm`` (its point and multipliers) when given."""
        # A solver restored from the disk cache reads its energy NLP at the first solve
        # (trace_ocp.optimize.ocp.cache), and makes its warm-start twin at the first re-solve:
        # one-off
        # costs, reported in build_s.
        self.build_s += self.solver.prepare_solve(warm is not None)
        raw = self.solver.solve(self.params, w0, self.t2_lim, self.attr_lim, self.sep_target,
                                self.speed_target, warm=warm)
        return self.record(kind, t2_0, a_0, raw)

    def separation(self, w0: np.ndarray, cap_m: float, t2_0: float, a_0: float) -> Any:
        """One feasibility-phase solve (:class:`~trace_ocp.optimize.ocp.ipopt.MaxSeparation`)."""
        raw, build_s = self.solver.solve_separation(self.params, w0, self.t2_lim,
                                                    self.attr_lim, cap_m, self.speed_target)
        self.build_s += build_s
        return self.record("separation", t2_0, a_0, raw)


def _reach(pb: _Problem, w0: np.ndarray, t2_0: float, a_0: float
           ) -> tuple[Any, float, bool]:
    """The feasibility phase from an infeasible start: (its last solve, the model separation
    the flight needs there, whether that is within the model's reach).

    The model's reach is trusted only once flown: where the closest approach falls between the
    model's checks, the model over-states the separation (by up to 2 m near head-on at 20 m/s
    closing speed), so the cap is raised by the measured model-minus-flight gap until the
    flight keeps d_safe or the model cannot reach it (:data:`REACH_FLIGHT_CHECKS` times).
    """
    d_safe = pb.config.d_safe_m
    raw = pb.separation(w0, pb.sep_target, t2_0, a_0)
    need_m = d_safe
    for _ in range(REACH_FLIGHT_CHECKS):
        if not raw.success:
            break
        model_m = pb.model_separation_m(raw.w)
        if model_m < need_m:
            break
        flown = pb.fly(raw.w)
        if flown[1] >= d_safe:
            break
        need_m = model_m + (d_safe - flown[1]) + TARGET_MARGIN_M
        raw = pb.separation(raw.w, need_m, *pb.attributes(raw.w))
    return raw, need_m, bool(raw.success and pb.model_separation_m(raw.w) >= need_m)


def _refine(pb: _Problem, raw: Any, rounds: int) -> tuple[Any, tuple[float, float, float]]:
    """Fly the optimum and re-solve until it flies feasible, then trim a costly separation
    surplus (module docstring); returns the reported solve and its flight."""
    flown = pb.fly(raw.w)
    # The cheapest feasible flight so far (a trim that flies short falls back to it).
    best: tuple[Any, tuple[float, float, float], float] | None = None
    trims = 0
    config = pb.config
    for _ in range(rounds if raw.success else 0):
        sep_short = config.d_safe_m - flown[1]
        speed_over = flown[2] - config.v_max_mps
        if _feasible(flown, config):
            if best is None or flown[0] < best[1][0]:
                best = (raw, flown, pb.sep_target)
            # The separation surplus costs dE/d(target) per metre, which IPOPT's multipliers
            # give: trim it while that saves more than a re-solve is worth.
            trim = -sep_short - TRIM_KEEP_M
            if trims >= MAX_TRIMS or trim <= 0.0 or trim * separation_price_J_per_m(
                    raw.lam_g, pb.solver.n_sep, pb.sep_target) < TRIM_MIN_SAVING * flown[0]:
                break
            pb.sep_target -= trim
            trims += 1
        elif best is not None:
            # A trim flew short: the best feasible flight stands. (Moving back halfway took up
            # to 124 iterations where the model's separation has kinks, for less than 0.01 %.)
            break
        else:
            if sep_short > 0.0:
                pb.sep_target += sep_short + TARGET_MARGIN_M
            if speed_over > 0.0:
                pb.speed_target -= speed_over + TARGET_MARGIN_MPS
        new = pb.energy("refine", *pb.attributes(raw.w), raw.w, warm=raw)
        if not new.success:
            break
        raw, flown = new, pb.fly(new.w)
    if best is not None and not (_feasible(flown, config) and flown[0] <= best[1][0]):
        # The last re-solve flew short, failed or saved nothing: the best feasible flight stands.
        raw, flown, pb.sep_target = best
    return raw, flown


def _check_int(name: str, value: Any, lo: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise ValueError(f"{name}: must be an integer >= {lo}, got {value!r}")


def solve_maneuver(positions_m: Any, velocities_mps: Any, t_col_s: float,
                   strategy: Strategy | str, config: TraceConfig = DEFAULT_CONFIG, *,
                   transcription: str = "collocation",
                   starts: list[tuple[float, float]] | None = None,
                   settings: CollocationSettings | ShootingSettings | None = None,
                   n_starts: int = N_STARTS,
                   feasibility_rounds: int = FEASIBILITY_ROUNDS) -> OcpSolution:
    """Energy-optimal reciprocal maneuver of one 2-UAV encounter (eqs. 13–19, 26–28).

    ``positions_m``/``velocities_mps`` (2, dim), dim 2 or 3, in designation order (UAV-A first),
    at t1 = 0; ``t_col_s`` from detection. ``starts`` replaces the seeding by explicit
    (t2_s, attribute) start points. ``transcription`` is "collocation" or "shooting";
    ``settings`` (:class:`CollocationSettings` or :class:`ShootingSettings`, to match) selects
    grid and IPOPT options (e.g. ``CollocationSettings(ipopt=(("max_iter", 1),))``); one solver
    per (strategy, dim, config, settings) — for shooting also per RK4 grid — is built per
    process and cached.
    """
    wall0 = time.perf_counter()
    if transcription not in TRANSCRIPTIONS:
        raise ValueError(f"transcription: must be one of {TRANSCRIPTIONS}, got {transcription!r}")
    _check_int("feasibility_rounds", feasibility_rounds, 0)
    problem = reciprocal_problem(positions_m, velocities_mps, t_col_s, strategy, config)
    solver, build_s = transcribe(transcription, problem, config, settings)
    wall0 += build_s  # the one-off build is reported separately
    _check_int("n_starts", n_starts, 1)
    p, v = problem.positions_m, problem.velocities_mps
    closing_mps = float(np.linalg.norm(v[0] - v[1]))
    pb = _Problem(problem, config, solver, solver.parameters(p, v, problem.t_col_s),
                  config.d_safe_m + solver.initial_separation_margin_m(closing_mps),
                  config.v_max_mps)
    out = _Outcomes()
    for start in start_points(pb, starts, n_starts, solver.root_start):
        if not _solve_start(pb, start, out):
            break
    raw, flown, phase, success, status = _pick(pb, out, feasibility_rounds)
    return _solution(pb, transcription, raw, flown, phase, success, status,
                     time.perf_counter() - wall0 - pb.build_s, build_s)


@dataclass
class _Outcomes:
    """What the starts of :func:`solve_maneuver` gave."""

    # The energy solves.
    results: list[Any] = field(default_factory=list)
    # The feasibility phase's best point: (model separation above what the flight needs, solve).
    reach: tuple[float, Any] | None = None
    # A feasibility phase that did not converge: (its solve, its flight, the start it came from).
    unresolved: tuple[Any, tuple[float, float, float], np.ndarray] | None = None


def _solve_start(pb: _Problem, start: Start, out: _Outcomes) -> bool:
    """The solves from one start, into ``out``; False when IPOPT found the constraints locally
    inconsistent (a further start costs as much again and, on the encounters tried, never
    turned feasible)."""
    t2_0, a_0 = start.t2_s, start.attribute
    w0 = pb.solver.initial_guess(pb.p, pb.v, pb.t_col_s, t2_0, a_0, pb.params)
    if start.violation(pb.config) > 0.0:
        # No flown feasible start: find out first whether the separation is within the
        # model's reach at all (a converging NLP), instead of letting the energy NLP search
        # for a feasible point (its restoration phase, 5–30 s near head-on).
        w0 = _reach_start(pb, w0, t2_0, a_0, out)
        if w0 is None:
            return True
    elif not out.results:
        _gap_target(pb, start, w0)
    out.results.append(pb.energy("start", t2_0, a_0, w0))
    if (out.results[-1].status == "Infeasible_Problem_Detected"
            and pb.sep_target > pb.config.d_safe_m):
        # The margin may ask for more separation than the maneuver can give (e.g. φ at its
        # bound): try the bare d_safe once before calling the problem infeasible.
        pb.sep_target = pb.config.d_safe_m
        out.results.append(pb.energy("start", t2_0, a_0, w0))
    return out.results[-1].status != "Infeasible_Problem_Detected"


def _gap_target(pb: _Problem, start: Start, w0: np.ndarray) -> None:
    """Raise the first target by what the model over-states the start's flown separation
    (the closest approach between its checks) plus :data:`TARGET_MARGIN_M`: near the optimum
    the gap is nearly the optimum's, so its first flight keeps d_safe without the re-solve
    that would move the target by the shortfall (SC benchmark problem: a 9 cm gap, 11
    iterations saved)."""
    gap_m = pb.model_separation_m(w0) - start.flown[1]
    pb.sep_target = max(pb.sep_target, pb.config.d_safe_m + gap_m + GAP_MARGIN_M)


def _reach_start(pb: _Problem, w0: np.ndarray, t2_0: float, a_0: float, out: _Outcomes
                 ) -> np.ndarray | None:
    """The feasibility phase from an infeasible start (:func:`_reach`): the energy NLP's start,
    or None when there is none (out of reach, or no feasible point found)."""
    raw_sep, need_m, within = _reach(pb, w0, t2_0, a_0)
    if raw_sep.success:
        model_m = pb.model_separation_m(raw_sep.w)
        if out.reach is None or model_m - need_m > out.reach[0]:
            out.reach = (model_m - need_m, raw_sep)
        if not within:
            return None  # out of reach from this start: no energy solve
        pb.sep_target = max(min(pb.sep_target, model_m), need_m)
        return raw_sep.w
    # Not converged within its iteration limit. A last point that flies feasible still
    # starts the energy NLP; otherwise no feasible point was found, and the energy NLP from
    # the same infeasible start never turned feasible on the comparison's problems either
    # (its restoration phase took 1–3 s to say so).
    flown_sep = pb.fly(raw_sep.w)
    if not _feasible(flown_sep, pb.config):
        out.unresolved = (raw_sep, flown_sep, w0)
        return None
    return raw_sep.w


def _pick(pb: _Problem, out: _Outcomes, feasibility_rounds: int
          ) -> tuple[Any, tuple[float, float, float], str, bool, str]:
    """The reported solve, its flight, phase, success and status."""
    if out.results:
        converged = [i for i, r in enumerate(out.results) if r.success]
        pick = (min(converged, key=lambda i: out.results[i].objective_J) if converged else 0)
        raw, flown = _refine(pb, out.results[pick], feasibility_rounds)
        return raw, flown, "energy", raw.success, raw.status
    if out.reach is not None:  # every start was out of reach: the phase's best point
        raw = out.reach[1]
        return raw, pb.fly(raw.w), "separation", False, SEPARATION_OUT_OF_REACH
    # The feasibility phase did not converge: the less violating of its point and start.
    assert out.unresolved is not None
    raw, flown, w_start = out.unresolved
    flown_start = pb.fly(w_start)
    if labels.violation(*flown_start, pb.config) < labels.violation(*flown, pb.config):
        raw, flown = dataclasses.replace(raw, w=w_start), flown_start
    return raw, flown, "separation", False, raw.status


def _solution(pb: _Problem, transcription: str, raw: Any, flown: tuple[float, float, float],
              phase: str, success: bool, status: str, wall_s: float, build_s: float
              ) -> OcpSolution:
    """The reported solve ``raw`` and its flight as an :class:`OcpSolution`, with the model's
    view of that point and the record of every solve."""
    t2_s, attr = pb.attributes(raw.w)
    model = pb.solver.evaluate(raw.w, pb.params)
    return OcpSolution(
        strategy=pb.strategy, transcription=transcription, t2_s=t2_s, attribute=attr,
        model_energy_J=float(model["energy_J"]),
        model_separation_m=float(model["separation_m"].min()), phase=phase,
        success=success, status=status,
        iterations=sum(r.iterations for r in pb.records),
        wall_s=wall_s, build_s=build_s + pb.build_s,
        n_variables=pb.solver.n_variables, starts=tuple(pb.records),
        separation_target_m=pb.sep_target, speed_target_mps=pb.speed_target,
        flown_energy_J=flown[0], flown_separation_m=flown[1], flown_max_speed_mps=flown[2],
        flown_feasible=_feasible(flown, pb.config),
        minsnap_error=_minsnap_error(pb.solver, raw.w, pb.params, pb.p, pb.v, pb.t_col_s,
                                     t2_s, attr),
        flights=pb.flights)
