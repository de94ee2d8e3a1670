"""Compiled reference simulator: cascaded PID + 6-DoF quadrotor + eq. 24/25 energy (SPEC.md §3).

Timing (paper §3.4.4): the outer loop runs at t_k = k·outer_dt_s on the reference sample k and
holds its set-point; the inner loop runs at t_j = j·inner_dt_s and holds the four rotor thrusts
(zero-order hold) while the rigid body is integrated by classical RK4 over the inner step.
Energy (eq. 25) is Σ_j Σ_rotors W(f_ij)·inner_dt_s over the n_inner_steps steps of
[0, horizon_s], exact for the held thrusts.

Separation is checked between samples (SPEC.md §2 "Success"): on every inner interval the
closed-form minimum of the linearly interpolated relative position is taken; on the interval
holding the smallest of these and its two neighbours the minimum is refined on the cubic Hermite
interpolant of relative position and velocity (Newton on d/ds |r(s)|²), which is 4th-order
accurate in inner_dt_s. Selecting by the linear value and refining costs at most twice the
linear-vs-Hermite difference (~1e-4 m at 10 m/s² relative acceleration).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numba
import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.jitcache import tolerate_cache_write_errors
from trace_ocp.sim.quadrotor.controller import inner_control_trig, position_control
from trace_ocp.sim.quadrotor.dynamics import (
    JIT_OPTIONS,
    attitude_trig,
    params_from_config,
    rigid_body_rhs_trig,
)

# The kernels compile (and write numba's cache) at their first call: a full disk must not
# turn that cache write into a traceback (trace_ocp.jitcache). They compile with IEEE
# semantics (dynamics.JIT_OPTIONS), so a cached and a fresh compilation give the same bits.
tolerate_cache_write_errors()

__all__ = ["FlightResult", "pair_min_separation", "simulate", "trim"]

# RK4 steps per inner (ZOH) interval. At inner_dt_s = 0.01 s one step is enough: against 16
# substeps it is off by 3e-8 (relative) in energy and 2e-7 m in position on aggressive
# minimum-snap maneuvers (12-14 m/s², tilt up to 58°).
RK4_SUBSTEPS = 1
# Largest RK-stage angle increment (rad) handled by the Taylor series in _sincos_shift: the
# first omitted term is |δ|⁹/9! < 6e-18 there.
_SMALL_ANGLE_RAD = 0.05
# Newton iterations for the Hermite refinement of the closest approach (converges in 2–3).
_NEWTON_ITERS = 6
# Encounters per compiled call when not recording (thrust buffer ~0.6 MB).
_CHUNK = 8
# Recorded flights per call (B·U): each keeps ~150 kB of samples (positions, velocities,
# attitudes, rates at 1201 ticks, thrusts at 1200), so the maximum stays near 1.5 GB.
MAX_RECORDED_FLIGHTS = 10_000


@dataclass(frozen=True)
class FlightResult:
    """Executed flights of B encounters with U UAVs each (index order: batch, UAV, time, axis).

    ``energy_J`` is eq. 25 over [0, horizon_s]; ``max_speed_mps`` the largest |v| at the inner
    ticks. ``pair_min_separation_m[b, i, j]`` is symmetric with +inf on the diagonal; with one
    UAV the minimum separation is +inf and its time ``t_min_separation_s`` is 0.
    ``lost_control[b, u]`` flags a UAV that tumbled (tilt ≥ 90°) or diverged: its energy and
    speed are +inf (never NaN) and its samples after the last good outer tick repeat that
    state. The recorded arrays are ``None`` with ``record=False``.
    """

    t_s: np.ndarray
    energy_J: np.ndarray
    max_speed_mps: np.ndarray
    min_separation_m: np.ndarray
    t_min_separation_s: np.ndarray
    pair_min_separation_m: np.ndarray
    lost_control: np.ndarray
    positions: np.ndarray | None = None
    velocities: np.ndarray | None = None
    euler_rad: np.ndarray | None = None
    body_rates_radps: np.ndarray | None = None
    rotor_thrusts_N: np.ndarray | None = None


def _energy_J(thrusts_N: np.ndarray, config: TraceConfig) -> np.ndarray:
    """Eq. 25 with eq. 24 per rotor for held thrusts (..., N, 4) → (...). Same law as
    :func:`~trace_ocp.sim.quadrotor.dynamics.rotor_power_W`, vectorized by numpy (7× faster than
    the scalar pow inside the compiled loop)."""
    power = config.power_coeff_W * np.power(thrusts_N, config.power_exponent)
    return power.sum(axis=(-2, -1)) * config.inner_dt_s


@numba.njit(**JIT_OPTIONS)
def _axpy(x, a, k):
    return (x[0] + a * k[0], x[1] + a * k[1], x[2] + a * k[2], x[3] + a * k[3],
            x[4] + a * k[4], x[5] + a * k[5], x[6] + a * k[6], x[7] + a * k[7],
            x[8] + a * k[8], x[9] + a * k[9], x[10] + a * k[10], x[11] + a * k[11])


@numba.njit(**JIT_OPTIONS)
def _sincos_shift(angle, s, c, delta):
    """(sin, cos)(angle + δ) from (s, c) = (sin, cos)(angle): angle addition with a Taylor series
    in small δ (truncation < 1e-17 for |δ| ≤ _SMALL_ANGLE_RAD), direct sin/cos beyond."""
    if abs(delta) > _SMALL_ANGLE_RAD:
        return math.sin(angle + delta), math.cos(angle + delta)
    d2 = delta * delta
    sd = delta * (1.0 - d2 / 6.0 * (1.0 - d2 / 20.0 * (1.0 - d2 / 42.0)))
    cd = 1.0 - d2 / 2.0 * (1.0 - d2 / 12.0 * (1.0 - d2 / 30.0 * (1.0 - d2 / 56.0)))
    return s * cd + c * sd, c * cd - s * sd


@numba.njit(**JIT_OPTIONS)
def _stage_trig(x, trig, a, k):
    """attitude_trig of the RK stage state x + a·k, from trig = attitude_trig(x)."""
    sphi, cphi = _sincos_shift(x[6], trig[0], trig[1], a * k[6])
    stheta, ctheta = _sincos_shift(x[7], trig[2], trig[3], a * k[7])
    spsi, cpsi = _sincos_shift(x[8], trig[4], trig[5], a * k[8])
    return sphi, cphi, stheta, ctheta, spsi, cpsi


@numba.njit(**JIT_OPTIONS)
def _rk4(x, trig, f, P, h):
    """One classical RK4 step of rigid_body_rhs with thrusts f held; trig = attitude_trig(x).
    The stage attitudes' sines and cosines come from the step's start by angle addition."""
    k1 = rigid_body_rhs_trig(x, trig, f, P)
    k2 = rigid_body_rhs_trig(_axpy(x, 0.5 * h, k1), _stage_trig(x, trig, 0.5 * h, k1), f, P)
    k3 = rigid_body_rhs_trig(_axpy(x, 0.5 * h, k2), _stage_trig(x, trig, 0.5 * h, k2), f, P)
    k4 = rigid_body_rhs_trig(_axpy(x, h, k3), _stage_trig(x, trig, h, k3), f, P)
    w = h / 6.0
    return (x[0] + w * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
            x[1] + w * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
            x[2] + w * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
            x[3] + w * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
            x[4] + w * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
            x[5] + w * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
            x[6] + w * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6]),
            x[7] + w * (k1[7] + 2.0 * (k2[7] + k3[7]) + k4[7]),
            x[8] + w * (k1[8] + 2.0 * (k2[8] + k3[8]) + k4[8]),
            x[9] + w * (k1[9] + 2.0 * (k2[9] + k3[9]) + k4[9]),
            x[10] + w * (k1[10] + 2.0 * (k2[10] + k3[10]) + k4[10]),
            x[11] + w * (k1[11] + 2.0 * (k2[11] + k3[11]) + k4[11]))


@numba.njit(**JIT_OPTIONS)
def _store(x, n, pos, vel, eul, rates):
    for d in range(3):
        pos[n, d] = x[d]
        vel[n, d] = x[3 + d]
        eul[n, d] = x[6 + d]
        rates[n, d] = x[9 + d]


@numba.njit(**JIT_OPTIONS)
def _outer_tick(x, ix, iy, iz, rp, rv, ra, P, outer_dt, n_sub, n_rk, n, pos, vel, eul, rates,
                thr, vmax_sq):
    """One position-loop tick on the reference sample (rp, rv, ra): the integrators, the outer
    set-point, then n_sub inner steps with held thrusts, samples n+1…n+n_sub written. Returns
    (x, ix, iy, iz, n, vmax_sq) after the tick. The one tick both :func:`_fly_one` and the
    stepper (:mod:`~trace_ocp.sim.quadrotor.stepper`) fly, so they agree bit for bit."""
    h = outer_dt / n_sub / n_rk
    yaw_des = 0.0
    ex = rp[0] - x[0]
    ey = rp[1] - x[1]
    ez = rp[2] - x[2]
    ix += ex * outer_dt
    iy += ey * outer_dt
    iz += ez * outer_dt
    thrust, roll_des, pitch_des = position_control(
        (x[0], x[1], x[2]), (x[3], x[4], x[5]), (rp[0], rp[1], rp[2]), (rv[0], rv[1], rv[2]),
        (ra[0], ra[1], ra[2]), (ix, iy, iz), yaw_des, P)
    setpoint = (thrust, roll_des, pitch_des, yaw_des)
    for _ in range(n_sub):
        trig = attitude_trig(x)
        f = inner_control_trig(x, setpoint, trig, P)
        thr[n, 0] = f[0]
        thr[n, 1] = f[1]
        thr[n, 2] = f[2]
        thr[n, 3] = f[3]
        x = _rk4(x, trig, f, P, h)
        for _s in range(1, n_rk):
            x = _rk4(x, attitude_trig(x), f, P, h)
        n += 1
        _store(x, n, pos, vel, eul, rates)
        v_sq = x[3] * x[3] + x[4] * x[4] + x[5] * x[5]
        if v_sq > vmax_sq:
            vmax_sq = v_sq
    return x, ix, iy, iz, n, vmax_sq


@numba.njit(**JIT_OPTIONS)
def _trim_state(rp, rv, ra, P):
    """The start state on the reference sample (rp, rv, ra): trim (the outer loop's own
    set-point at zero error), yaw 0, zero body rates."""
    yaw_des = 0.0
    p0 = (rp[0], rp[1], rp[2])
    v0 = (rv[0], rv[1], rv[2])
    _, roll0, pitch0 = position_control(p0, v0, p0, v0, (ra[0], ra[1], ra[2]),
                                        (0.0, 0.0, 0.0), yaw_des, P)
    return (p0[0], p0[1], p0[2], v0[0], v0[1], v0[2], roll0, pitch0, yaw_des, 0.0, 0.0, 0.0)


@numba.njit(**JIT_OPTIONS)
def _stop(x_good, n_good, pos, vel, eul, rates, thr):
    """Control lost: the samples after n_good repeat the last good state, later thrusts 0."""
    for m in range(n_good + 1, pos.shape[0]):
        _store(x_good, m, pos, vel, eul, rates)
    for m in range(n_good, thr.shape[0]):
        for r in range(4):
            thr[m, r] = 0.0


@numba.njit(**JIT_OPTIONS)
def _upright(x):
    """At an outer tick: finite state and the body z axis above the horizon."""
    return math.cos(x[6]) * math.cos(x[7]) > 0.0 and math.isfinite(sum(x))


@numba.njit(**JIT_OPTIONS)
def _fly_one(ref_pos, ref_vel, ref_acc, P, outer_dt, n_sub, n_rk, pos, vel, eul, rates, thr):
    """Fly one UAV; writes inner-tick samples into pos/vel/eul/rates (N+1, 3) and the held
    rotor thrusts into thr (N, 4). Returns (max_speed_mps, lost_control).

    Control is lost when, at an outer tick, the state is not finite or the body z axis points
    at or below the horizon (cos φ cos θ ≤ 0). The flight then stops: later samples repeat the
    last good outer-tick state, later thrusts are 0 and the speed is reported as +inf.
    """
    n_outer = ref_pos.shape[0] - 1
    x = _trim_state(ref_pos[0], ref_vel[0], ref_acc[0], P)
    x_good = x
    ix = 0.0
    iy = 0.0
    iz = 0.0
    vmax_sq = 0.0
    n = 0
    _store(x, 0, pos, vel, eul, rates)
    for k in range(n_outer):
        if not _upright(x):
            _stop(x_good, (k - 1) * n_sub, pos, vel, eul, rates, thr)
            return np.inf, True
        x_good = x
        x, ix, iy, iz, n, vmax_sq = _outer_tick(x, ix, iy, iz, ref_pos[k], ref_vel[k],
                                                ref_acc[k], P, outer_dt, n_sub, n_rk, n, pos,
                                                vel, eul, rates, thr, vmax_sq)
    if not math.isfinite(sum(x)):
        return np.inf, True
    return math.sqrt(vmax_sq), False


@numba.njit(**JIT_OPTIONS)
def _hermite_dist_sq(r0, w0, r1, w1, h, s):
    """|r(s)|² and its first two s-derivatives on the cubic Hermite segment of relative position
    r (end values r0, r1, end velocities w0, w1, length h s)."""
    s2 = s * s
    s3 = s2 * s
    h00 = 2.0 * s3 - 3.0 * s2 + 1.0
    h10 = h * (s3 - 2.0 * s2 + s)
    h01 = 1.0 - h00
    h11 = h * (s3 - s2)
    d00 = 6.0 * s2 - 6.0 * s
    d10 = h * (3.0 * s2 - 4.0 * s + 1.0)
    d11 = h * (3.0 * s2 - 2.0 * s)
    e00 = 12.0 * s - 6.0
    e10 = h * (6.0 * s - 4.0)
    e11 = h * (6.0 * s - 2.0)
    q = 0.0
    dq = 0.0
    ddq = 0.0
    for d in range(3):
        r = h00 * r0[d] + h10 * w0[d] + h01 * r1[d] + h11 * w1[d]
        dr = d00 * (r0[d] - r1[d]) + d10 * w0[d] + d11 * w1[d]
        ddr = e00 * (r0[d] - r1[d]) + e10 * w0[d] + e11 * w1[d]
        q += r * r
        dq += 2.0 * r * dr
        ddq += 2.0 * (dr * dr + r * ddr)
    return q, dq, ddq


@numba.njit(**JIT_OPTIONS)
def _hermite_interval_min(pa, va, pb, vb, n, h, s0):
    """Minimum of |r(s)| on inner interval n (Hermite), Newton from s0. Returns (dist, s)."""
    r0 = (pa[n, 0] - pb[n, 0], pa[n, 1] - pb[n, 1], pa[n, 2] - pb[n, 2])
    r1 = (pa[n + 1, 0] - pb[n + 1, 0], pa[n + 1, 1] - pb[n + 1, 1], pa[n + 1, 2] - pb[n + 1, 2])
    w0 = (va[n, 0] - vb[n, 0], va[n, 1] - vb[n, 1], va[n, 2] - vb[n, 2])
    w1 = (va[n + 1, 0] - vb[n + 1, 0], va[n + 1, 1] - vb[n + 1, 1], va[n + 1, 2] - vb[n + 1, 2])
    best_sq = r0[0] * r0[0] + r0[1] * r0[1] + r0[2] * r0[2]
    best_s = 0.0
    end_sq = r1[0] * r1[0] + r1[1] * r1[1] + r1[2] * r1[2]
    if end_sq < best_sq:
        best_sq = end_sq
        best_s = 1.0
    s = s0
    for _ in range(_NEWTON_ITERS):
        _, dq, ddq = _hermite_dist_sq(r0, w0, r1, w1, h, s)
        if ddq <= 0.0:
            break
        s = min(1.0, max(0.0, s - dq / ddq))
    q, _, _ = _hermite_dist_sq(r0, w0, r1, w1, h, s)
    if q < best_sq:
        best_sq = q
        best_s = s
    return math.sqrt(best_sq), best_s


@numba.njit(**JIT_OPTIONS)
def _pair_min(pa, va, pb, vb, h):
    """Between-sample minimum distance of two sampled flights. Returns (dist_m, time_s)."""
    n_int = pa.shape[0] - 1
    best_sq = np.inf
    best_n = 0
    best_s = 0.0
    for n in range(n_int):
        r0x = pa[n, 0] - pb[n, 0]
        r0y = pa[n, 1] - pb[n, 1]
        r0z = pa[n, 2] - pb[n, 2]
        dx = (pa[n + 1, 0] - pb[n + 1, 0]) - r0x
        dy = (pa[n + 1, 1] - pb[n + 1, 1]) - r0y
        dz = (pa[n + 1, 2] - pb[n + 1, 2]) - r0z
        dd = dx * dx + dy * dy + dz * dz
        s = 0.0
        if dd > 0.0:
            s = min(1.0, max(0.0, -(r0x * dx + r0y * dy + r0z * dz) / dd))
        cx = r0x + s * dx
        cy = r0y + s * dy
        cz = r0z + s * dz
        d_sq = cx * cx + cy * cy + cz * cz
        if d_sq < best_sq:
            best_sq = d_sq
            best_n = n
            best_s = s
    best = np.inf
    t_best = 0.0
    for n in range(max(0, best_n - 1), min(n_int, best_n + 2)):
        s0 = best_s if n == best_n else (1.0 if n < best_n else 0.0)
        dist, s = _hermite_interval_min(pa, va, pb, vb, n, h, s0)
        if dist < best:
            best = dist
            t_best = (n + s) * h
    return best, t_best


@numba.njit(**JIT_OPTIONS)
def _fly_batch(ref_pos, ref_vel, ref_acc, P, outer_dt, n_sub, n_rk, record, pos, vel, eul,
               rates, thr, vmax, lost, pair_min, sep_min, t_sep):
    n_b, n_u = ref_pos.shape[0], ref_pos.shape[1]
    inner_dt = outer_dt / n_sub
    for b in range(n_b):
        bi = b if record else 0
        for u in range(n_u):
            vmax[b, u], lost[b, u] = _fly_one(ref_pos[b, u], ref_vel[b, u], ref_acc[b, u], P,
                                              outer_dt, n_sub, n_rk, pos[bi, u], vel[bi, u],
                                              eul[bi, u], rates[bi, u], thr[b, u])
        sep_min[b] = np.inf
        t_sep[b] = 0.0
        for u in range(n_u):
            pair_min[b, u, u] = np.inf
            for w in range(u + 1, n_u):
                d, t = _pair_min(pos[bi, u], vel[bi, u], pos[bi, w], vel[bi, w], inner_dt)
                pair_min[b, u, w] = d
                pair_min[b, w, u] = d
                if d < sep_min[b]:
                    sep_min[b] = d
                    t_sep[b] = t


@numba.njit(**JIT_OPTIONS)
def _pair_min_many(pos, vel, ia, ib, h, dist, t_min):
    for n in range(ia.shape[0]):
        dist[n], t_min[n] = _pair_min(pos[ia[n]], vel[ia[n]], pos[ib[n]], vel[ib[n]], h)


def pair_min_separation(positions_m: np.ndarray, velocities_mps: np.ndarray,
                        index_a: np.ndarray, index_b: np.ndarray,
                        config: TraceConfig = DEFAULT_CONFIG) -> tuple[np.ndarray, np.ndarray]:
    """Between-sample minimum distance (m) and its time (s) of n pairs of recorded flights.

    ``positions_m``, ``velocities_mps`` (F, T, 3) are F recorded flights on the inner-tick grid
    (``FlightResult.positions[b, u]``, ``velocities[b, u]``); pair k is flights
    ``index_a[k]`` and ``index_b[k]``. The same routine as :func:`simulate`'s
    ``pair_min_separation_m``, so two UAVs flown in separate calls give bit for bit the
    separation of one call (UAVs do not interact in the simulator); the N-UAV mixed maneuver
    (:mod:`trace_ocp.maneuvers.mixed`) flies each UAV alone and pairs the recordings.
    """
    pos = np.ascontiguousarray(positions_m, dtype=np.float64)
    vel = np.ascontiguousarray(velocities_mps, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[-1] != 3 or vel.shape != pos.shape:
        raise ValueError(f"positions_m: expected two arrays of one shape (F, T, 3), got "
                         f"{pos.shape}, {vel.shape}")
    ia = np.ascontiguousarray(index_a, dtype=np.int64)
    ib = np.ascontiguousarray(index_b, dtype=np.int64)
    if ia.shape != ib.shape or ia.ndim != 1 or (ia.size and (
            min(ia.min(), ib.min()) < 0 or max(ia.max(), ib.max()) >= pos.shape[0])):
        raise ValueError(f"index_a: expected two (n,) arrays of flight indices in "
                         f"[0, {pos.shape[0]}), got shapes {ia.shape}, {ib.shape}")
    dist, t_min = np.empty(ia.size), np.empty(ia.size)
    # The step exactly as _fly_batch forms it, so that the results agree bit for bit.
    _pair_min_many(pos, vel, ia, ib, float(config.outer_dt_s) / config.inner_per_outer, dist,
                   t_min)
    return dist, t_min


def _as_reference(name: str, value: object, config: TraceConfig) -> np.ndarray:
    try:
        arr = np.ascontiguousarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: must be a numeric array ({exc})") from exc
    k1 = config.n_outer_steps + 1
    if arr.ndim != 4 or arr.shape[2] != k1 or arr.shape[3] != 3 or arr.shape[0] < 1 \
            or arr.shape[1] < 1:
        raise ValueError(f"{name}: expected shape (B, U, {k1}, 3) with B, U >= 1 (the reference "
                         f"at the outer-loop ticks), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite (contains NaN or inf)")
    return arr


def simulate(ref_pos: np.ndarray, ref_vel: np.ndarray, ref_acc: np.ndarray,
             config: TraceConfig = DEFAULT_CONFIG, *, record: bool = True,
             rk4_substeps: int = RK4_SUBSTEPS) -> FlightResult:
    """Fly B encounters of U UAVs through the cascaded PID on the 6-DoF model (SPEC.md §3).

    ``ref_*`` have shape (B, U, K+1, 3): reference position (m), velocity (m/s) and acceleration
    (m/s²) at the outer-loop ticks t_k = k·outer_dt_s, k = 0..K = n_outer_steps. Each UAV starts
    in trim on its reference (see :func:`trim`) with zero body rates and yaw 0. Energy is eq. 25
    over [0, horizon_s] with the rotor power of eq. 24; ``max_speed_mps`` is over the inner ticks.
    With ``record=False`` only the scalar results are returned (PSO use).
    """
    if not isinstance(config, TraceConfig):
        raise ValueError(f"config: must be a TraceConfig, got {type(config).__name__}")
    if not isinstance(rk4_substeps, int) or isinstance(rk4_substeps, bool) or rk4_substeps < 1:
        raise ValueError(f"rk4_substeps: must be a positive integer, got {rk4_substeps!r}")
    rp = _as_reference("ref_pos", ref_pos, config)
    rv = _as_reference("ref_vel", ref_vel, config)
    ra = _as_reference("ref_acc", ref_acc, config)
    if not rp.shape == rv.shape == ra.shape:
        raise ValueError(f"ref_vel, ref_acc: shapes {rv.shape}, {ra.shape} must equal ref_pos "
                         f"shape {rp.shape}")
    n_b, n_u = rp.shape[:2]
    n = config.n_inner_steps
    if record and n_b * n_u > MAX_RECORDED_FLIGHTS:
        raise ValueError(f"ref_pos: {n_b * n_u} UAV flights recorded at once; at most "
                         f"{MAX_RECORDED_FLIGHTS} (~150 kB each): fly with record=False or in "
                         "smaller batches")
    P = params_from_config(config)
    # Without recording, fly in chunks so the thrust buffer (needed for the vectorized eq. 24
    # pass) stays cache-sized; state samples go to a one-encounter scratch buffer.
    chunk = n_b if record else min(n_b, _CHUNK)
    nb_rec = n_b if record else 1
    pos = np.empty((nb_rec, n_u, n + 1, 3))
    vel = np.empty((nb_rec, n_u, n + 1, 3))
    eul = np.empty((nb_rec, n_u, n + 1, 3))
    rates = np.empty((nb_rec, n_u, n + 1, 3))
    thr = np.empty((chunk, n_u, n, 4))
    energy = np.empty((n_b, n_u))
    vmax = np.empty((n_b, n_u))
    lost = np.empty((n_b, n_u), dtype=np.bool_)
    pair_min = np.empty((n_b, n_u, n_u))
    sep_min = np.empty(n_b)
    t_sep = np.empty(n_b)
    for b0 in range(0, n_b, chunk):
        b1 = min(n_b, b0 + chunk)
        sl = slice(b0, b1)
        _fly_batch(rp[sl], rv[sl], ra[sl], P, float(config.outer_dt_s), config.inner_per_outer,
                   rk4_substeps, bool(record), pos, vel, eul, rates, thr, vmax[sl], lost[sl],
                   pair_min[sl], sep_min[sl], t_sep[sl])
        energy[sl] = _energy_J(thr[: b1 - b0], config)
    energy[lost] = np.inf
    t_s = np.arange(n + 1) * config.inner_dt_s
    if not record:
        return FlightResult(t_s, energy, vmax, sep_min, t_sep, pair_min, lost)
    return FlightResult(t_s, energy, vmax, sep_min, t_sep, pair_min, lost, pos, vel, eul, rates,
                        thr)


def trim(v_mps: np.ndarray, a_mps2: np.ndarray | None = None,
         config: TraceConfig = DEFAULT_CONFIG) -> tuple[float, float, float]:
    """Trim (thrust_N, roll_rad, pitch_rad) at yaw 0 for velocity ``v_mps`` and acceleration
    ``a_mps2`` (default 0): the outer loop's set-point at zero tracking error, i.e. the
    tilt-limited F = m (a + g ẑ) + A v. For straight flight |F| = |m g ẑ + A v| and the body z
    axis is along F; every simulated UAV starts in this state with zero body rates.
    """
    v = np.asarray(v_mps, dtype=np.float64)
    a = np.zeros(3) if a_mps2 is None else np.asarray(a_mps2, dtype=np.float64)
    for name, arr in (("v_mps", v), ("a_mps2", a)):
        if arr.shape != (3,) or not np.all(np.isfinite(arr)):
            raise ValueError(f"{name}: must be a finite 3-vector, got {arr!r}")
    zero = (0.0, 0.0, 0.0)
    vt = (float(v[0]), float(v[1]), float(v[2]))
    at = (float(a[0]), float(a[1]), float(a[2]))
    thrust, roll, pitch = position_control(zero, vt, zero, vt, at, zero, 0.0,
                                           params_from_config(config))
    return float(thrust), float(roll), float(pitch)
