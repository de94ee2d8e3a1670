"""Solving one maneuver NLP: seeding, multi-start, feasibility in the simulator (§3.3.3).

:func:`solve_maneuver` poses the SC, DC or AC problem of one detected two-UAV encounter
(:mod:`trace_ocp.ocp.problem`), transcribes it by direct collocation
(:mod:`trace_ocp.ocp.collocation`, the default) or single shooting
(:mod:`trace_ocp.ocp.shooting`) and solves it with IPOPT. Around the NLP, the same for both:

* Seeding (§3.3.3: the problem is multi-modal). A batch of reference-simulator flights over a
  coarse grid of (t2, attribute) — :data:`SEED_T2_POINTS` × :data:`SEED_ATTRIBUTE_POINTS`
  candidates, attribute = 0 left out since it leaves IPOPT no feasible direction — is ranked by
  constrained dominance (§3.5.1); the best candidate starts IPOPT. With ``n_starts`` = 2 the
  best candidate whose t2 lies in the other half of the t2 range starts a second solve; on 20
  DoE encounters (SC and DC) both starts always reached the same optimum (t2 at its lower
  bound), so the default is :data:`N_STARTS` = 1. For collocation the state guess is the flight
  of the seed interpolated on the collocation grid, the minimum-snap knot derivatives its numpy
  solution; shooting needs only the seed and the model's energy there. The best converged
  start wins (lowest model energy).
* Feasibility in the reference simulator. The model checks speed and separation at a finite
  set of points, and its closed loop has no 20/100 Hz sample-and-hold, so once flown the
  separation can fall short of the model's. The first solve asks for d_safe plus the
  transcription's ``initial_separation_margin_m`` (collocation: grows with the closing speed;
  shooting: 1 cm). The winner is flown; while its
  executed separation is below d_safe (or its speed above V_max), the model's target is moved
  by the shortfall plus :data:`TARGET_MARGIN_M` (:data:`TARGET_MARGIN_MPS`) and the NLP is
  re-solved warm from the previous optimum, at most :data:`FEASIBILITY_ROUNDS` times. A
  feasible optimum whose surplus separation IPOPT's multipliers price above
  :data:`TRIM_MIN_SAVING` of the energy is re-solved with the target lowered by the surplus
  (the earlier optimum stands if that flies short).
* Feasibility phase. A start that flies infeasible first goes to the transcription's
  ``solve_separation`` (:class:`~trace_ocp.ocp.ipopt.MaxSeparation`: the largest smallest
  separation under the same dynamics, speed limit and bounds, capped at the target). Converged
  below d_safe: the energy NLP is not solved, and the result is that point with ``status``
  :data:`SEPARATION_OUT_OF_REACH`. Converged at or above d_safe: the energy NLP starts from it,
  a feasible point. Not converged: no verdict, the energy NLP starts from the seed.
* IPOPT failures are reported (``success`` False, ``status`` the return_status), never
  replaced: every solve is listed in ``starts``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from trace_ocp import labels
from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.flight import fly_plan
from trace_ocp.maneuvers import Strategy, attribute_bounds, check_state, plan, t2_bounds
from trace_ocp.ocp import collocation, shooting
from trace_ocp.ocp.collocation import CollocationSettings
from trace_ocp.ocp.ipopt import separation_price_J_per_m
from trace_ocp.ocp.shooting import ShootingSettings

__all__ = ["SEPARATION_OUT_OF_REACH", "OcpSolution", "SolveRecord", "solve_maneuver"]

SEED_T2_POINTS = 5
SEED_ATTRIBUTE_POINTS = 8
N_STARTS = 1
FEASIBILITY_ROUNDS = 5
# Extra target on top of the measured shortfall (the shortfall itself moves a little when the
# maneuver changes).
TARGET_MARGIN_M = 0.002
TARGET_MARGIN_MPS = 0.002
# A feasible optimum whose flown separation exceeds d_safe by more than TRIM_KEEP_M is
# re-solved once with the target lowered by that surplus when the multipliers predict a saving
# above this fraction of the energy: a quarter of the 0.1 % that the comparison with PSO allows
# (collocation's margin for the closest approach between its checks costs ~1e-5 on DC problems,
# up to 5e-3 on SC ones near head-on); a warm re-solve costs 7–15 iterations.
TRIM_MIN_SAVING = 2.5e-4
# The surplus a trim keeps: the flown gap moves by a few mm with the optimum, and a trim that
# flies short is not re-solved again.
TRIM_KEEP_M = 0.01
# Each transcription and the settings type it takes.
SETTINGS: dict[str, type] = {"collocation": CollocationSettings, "shooting": ShootingSettings}
TRANSCRIPTIONS = tuple(SETTINGS)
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
    seeding and the flights (not the one-off solver builds, ``build_s``, 0 when cached; the
    feasibility phase's NLP is built at its first use). ``minsnap_error`` is the largest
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


def _rank(energy: np.ndarray, violation: np.ndarray) -> np.ndarray:
    """Indices best-first by constrained dominance (§3.5.1): feasible by energy, then the
    infeasible by violation; ties keep grid order (stable sort, deterministic)."""
    feasible = violation <= 0.0
    key = np.where(feasible, energy, np.inf)
    order_f = np.flatnonzero(feasible)[np.argsort(key[feasible], kind="stable")]
    order_i = np.flatnonzero(~feasible)[np.argsort(violation[~feasible], kind="stable")]
    return np.concatenate([order_f, order_i])


def _fly_points(strategy: Strategy, p: np.ndarray, v: np.ndarray, t_col_s: float,
                t2_s: Any, attribute: Any, config: TraceConfig
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(energy, separation, peak speed) of each (t2, attribute) candidate, flown as one batch."""
    return labels.outcome_arrays(fly_plan(plan(strategy, p, v, t_col_s, t2_s, attribute, config),
                                          config, record=False))


def _seeds(strategy: Strategy, p: np.ndarray, v: np.ndarray, t_col_s: float,
           t2_lim: tuple[float, float], attr_lim: tuple[float, float],
           config: TraceConfig, n_starts: int) -> list[tuple[float, float, bool]]:
    """Start points (t2, attribute, flies feasible) from one batch of reference-simulator
    flights over a (t2, attribute) grid."""
    t2_grid = np.linspace(*t2_lim, SEED_T2_POINTS)
    if attr_lim[1] > attr_lim[0]:
        a_grid = np.linspace(*attr_lim, SEED_ATTRIBUTE_POINTS + 1)[1:]
    else:
        a_grid = np.array([attr_lim[0]])
    tt, aa = (x.ravel() for x in np.meshgrid(t2_grid, a_grid, indexing="ij"))
    energy, sep, speed = _fly_points(strategy, p, v, t_col_s, tt, aa, config)
    violation = labels.violation(energy, sep, speed, config)
    order = _rank(energy, violation)
    best = int(order[0])
    chosen = [best]
    half = 0.5 * (t2_lim[1] - t2_lim[0])
    for i in order[1:]:
        if len(chosen) >= n_starts:
            break
        if abs(tt[i] - tt[best]) >= half:
            chosen.append(int(i))
    return [(float(tt[i]), float(aa[i]), bool(violation[i] == 0.0)) for i in chosen]


def _fly(strategy: Strategy, p: np.ndarray, v: np.ndarray, t_col_s: float, t2_s: float,
         attribute: float, config: TraceConfig) -> tuple[float, float, float]:
    energy, sep, speed = _fly_points(strategy, p, v, t_col_s, t2_s, attribute, config)
    return float(energy[0]), float(sep[0]), float(speed[0])


def _feasible(flown: tuple[float, float, float], config: TraceConfig) -> bool:
    return bool(labels.feasible(*flown, config=config))


def _minsnap_error(solver: Any, w: np.ndarray, params: np.ndarray,
                   p: np.ndarray, v: np.ndarray, t_col_s: float, t2_s: float,
                   attribute: float) -> float:
    """Model minimum-snap coefficients against numpy's at the solution (relative max-norm)."""
    from trace_ocp.flight import plan_trajectories

    model = solver.evaluate(w, params)["alpha"]
    traj = plan_trajectories(plan(solver.strategy, p, v, t_col_s, t2_s, attribute,
                                  solver.config, check_bounds=False))
    err = 0.0
    for u, alpha in enumerate(model):
        ref = traj.coefficients[u].reshape(alpha.shape)
        err = max(err, float(np.abs(alpha - ref).max() / max(np.abs(ref).max(), 1e-300)))
    return err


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
    strategy = Strategy.parse(strategy)
    if not isinstance(config, TraceConfig):
        raise ValueError(f"config: must be a TraceConfig, got {type(config).__name__}")
    if transcription not in TRANSCRIPTIONS:
        raise ValueError(f"transcription: must be one of {TRANSCRIPTIONS}, got {transcription!r}")
    if (isinstance(feasibility_rounds, bool) or not isinstance(feasibility_rounds, int)
            or feasibility_rounds < 0):
        raise ValueError(f"feasibility_rounds: must be an integer >= 0, got {feasibility_rounds!r}")
    p, v = check_state(positions_m, velocities_mps)
    if p.shape[0] != 2:
        raise ValueError(f"positions_m: a reciprocal maneuver needs 2 UAVs, got {p.shape[0]}")
    try:
        t_col = float(t_col_s)
    except (TypeError, ValueError):
        raise ValueError(f"t_col_s: must be a number, got {t_col_s!r}") from None
    t2_lim = t2_bounds(t_col, config)
    attr_lim = attribute_bounds(strategy, v, config)
    if strategy is Strategy.AC:
        plan(strategy, p, v, t_col, t2_lim[0], attr_lim[0], config)  # refuses vertical flight
    settings_type = SETTINGS[transcription]
    settings = settings_type() if settings is None else settings
    if not isinstance(settings, settings_type):
        raise ValueError(f"settings: {transcription} takes {settings_type.__name__}, got "
                         f"{type(settings).__name__}")
    if transcription == "collocation":
        solver, build_s = collocation.get_solver(strategy, p.shape[1], config, settings)
    else:  # the RK4 grid depends on t_col
        solver, build_s = shooting.get_solver(strategy, p.shape[1], t_col, config, settings)
    wall0 += build_s  # the one-off build is reported separately

    if isinstance(n_starts, bool) or not isinstance(n_starts, int) or n_starts < 1:
        raise ValueError(f"n_starts: must be an integer >= 1, got {n_starts!r}")
    if starts is None:
        start_points = _seeds(strategy, p, v, t_col, t2_lim, attr_lim, config, n_starts)
    else:
        given = []
        for i, sp in enumerate(starts):
            try:
                t2_i, a_i = (float(x) for x in sp)
            except (TypeError, ValueError):
                raise ValueError(f"starts[{i}]: must be a (t2_s, attribute) pair") from None
            if not (t2_lim[0] <= t2_i <= t2_lim[1] and attr_lim[0] <= a_i <= attr_lim[1]):
                raise ValueError(f"starts[{i}]: ({t2_i}, {a_i}) outside the bounds "
                                 f"t2 {t2_lim}, attribute {attr_lim}")
            given.append((t2_i, a_i))
        if not given:
            raise ValueError("starts: must contain at least one (t2_s, attribute) pair")
        t2_given, a_given = (np.array(x) for x in zip(*given, strict=True))
        flown_given = _fly_points(strategy, p, v, t_col, t2_given, a_given, config)
        start_points = [(t2_i, a_i, bool(f)) for (t2_i, a_i), f
                        in zip(given, labels.feasible(*flown_given, config=config), strict=True)]

    params = solver.parameters(p, v, t_col)
    records: list[SolveRecord] = []
    closing_mps = float(np.linalg.norm(v[0] - v[1]))
    sep_target = config.d_safe_m + solver.initial_separation_margin_m(closing_mps)
    speed_target = config.v_max_mps

    def record(kind: str, t2_0: float, a_0: float, raw: Any) -> None:
        t2_o, a_o = solver.attributes(raw.w, t2_lim, attr_lim)
        records.append(SolveRecord(kind, t2_0, a_0, raw.status, raw.success, raw.objective_J,
                                   raw.iterations, raw.wall_s, t2_o, a_o, sep_target,
                                   speed_target))

    def run(kind: str, t2_0: float, a_0: float, w0: np.ndarray) -> Any:
        nonlocal build_s, wall0
        # A solver restored from the disk cache reads its energy NLP at the first solve
        # (trace_ocp.ocp.cache): a one-off cost, reported in build_s.
        load_s = solver.prepare_solve()
        build_s += load_s
        wall0 += load_s
        raw = solver.solve(params, w0, t2_lim, attr_lim, sep_target, speed_target)
        record(kind, t2_0, a_0, raw)
        return raw

    results = []
    # The converged feasibility phase's best point: (its smallest model separation, raw solve).
    reach: tuple[float, Any] | None = None
    for t2_0, a_0, feasible0 in start_points:
        w0 = solver.initial_guess(p, v, t_col, t2_0, a_0, params)
        if not feasible0:
            # No flown feasible start: find out first whether the separation is within the
            # model's reach at all (a converging NLP), instead of letting the energy NLP
            # search for a feasible point (its restoration phase, 5–30 s near head-on).
            raw_sep, sep_build_s = solver.solve_separation(params, w0, t2_lim, attr_lim,
                                                           sep_target, speed_target)
            build_s += sep_build_s
            wall0 += sep_build_s
            record("separation", t2_0, a_0, raw_sep)
            if raw_sep.success:
                max_sep = float(solver.evaluate(raw_sep.w, params)["separation_m"].min())
                if reach is None or max_sep > reach[0]:
                    reach = (max_sep, raw_sep)
                if max_sep < config.d_safe_m:
                    continue  # out of reach from this start: no energy solve
                sep_target = min(sep_target, max_sep)
                w0 = raw_sep.w
            # Not converged: no verdict, the energy NLP starts from the seed as it would have.
        results.append(run("start", t2_0, a_0, w0))
        if results[-1].status == "Infeasible_Problem_Detected" and sep_target > config.d_safe_m:
            # The margin may ask for more separation than the maneuver can give (e.g. φ at its
            # bound): try the bare d_safe once before calling the problem infeasible.
            sep_target = config.d_safe_m
            results.append(run("start", t2_0, a_0, w0))
        if results[-1].status == "Infeasible_Problem_Detected":
            break  # IPOPT found the constraints locally inconsistent: a further start costs
            # as much again and, on the encounters tried, never turned feasible
    phase = "energy"
    if results:
        converged = [i for i, r in enumerate(results) if r.success]
        pick = (min(converged, key=lambda i: results[i].objective_J) if converged else 0)
        raw = results[pick]
        success, status = raw.success, raw.status
    else:  # every start was out of reach: report the feasibility phase's best point
        assert reach is not None
        raw, phase = reach[1], "separation"
        success, status = False, SEPARATION_OUT_OF_REACH
    t2_s, attr = solver.attributes(raw.w, t2_lim, attr_lim)
    flown = _fly(strategy, p, v, t_col, t2_s, attr, config)
    # The feasible optimum a trim started from; the trim is tried once: the flown gap moves
    # with the optimum, and a second trim chased it.
    untrimmed: tuple[Any, ...] | None = None
    for _ in range(feasibility_rounds if success else 0):
        sep_short = config.d_safe_m - flown[1]
        speed_over = flown[2] - config.v_max_mps
        if _feasible(flown, config):
            # The separation surplus costs dE/d(target) per metre, which IPOPT's multipliers
            # give: trim it only when that saves more than a re-solve is worth.
            trim = -sep_short - TRIM_KEEP_M
            if untrimmed is not None or trim <= 0.0 or trim * separation_price_J_per_m(
                    raw.lam_g, solver.n_sep, sep_target) < TRIM_MIN_SAVING * flown[0]:
                break
            untrimmed = (raw, success, status, t2_s, attr, flown)
            sep_target -= trim
        elif untrimmed is not None:
            break  # the trim flew short: the optimum before it stands (restored below)
        else:
            if sep_short > 0.0:
                sep_target += sep_short + TARGET_MARGIN_M
            if speed_over > 0.0:
                speed_target -= speed_over + TARGET_MARGIN_MPS
        raw = run("refine", t2_s, attr, raw.w)
        success, status = raw.success, raw.status
        t2_s, attr = solver.attributes(raw.w, t2_lim, attr_lim)
        flown = _fly(strategy, p, v, t_col, t2_s, attr, config)
        if not raw.success:
            break
    if untrimmed is not None and not (success and _feasible(flown, config)
                                      and flown[0] <= untrimmed[5][0]):
        # The trimmed re-solve flew short, failed or saved nothing: the earlier optimum stands.
        raw, success, status, t2_s, attr, flown = untrimmed
    model = solver.evaluate(raw.w, params)
    return OcpSolution(
        strategy=strategy, transcription=transcription, t2_s=t2_s, attribute=attr,
        model_energy_J=float(model["energy_J"]),
        model_separation_m=float(model["separation_m"].min()), phase=phase,
        success=success, status=status,
        iterations=sum(r.iterations for r in records),
        wall_s=time.perf_counter() - wall0, build_s=build_s, n_variables=solver.n_variables,
        starts=tuple(records), separation_target_m=sep_target, speed_target_mps=speed_target,
        flown_energy_J=flown[0], flown_separation_m=flown[1], flown_max_speed_mps=flown[2],
        flown_feasible=_feasible(flown, config),
        minsnap_error=_minsnap_error(solver, raw.w, params, p, v, t_col, t2_s, attr))
