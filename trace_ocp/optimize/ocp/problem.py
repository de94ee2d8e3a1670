"""The maneuver optimal-control problem, independent of its transcription (paper §3.3, SPEC.md §3).

For U UAVs with states (p1, v1) at t1 = 0 and a predicted collision at t3 = t_col, each UAV u
flies a maneuver of strategy s_u (SC, DC or AC) that starts at t2 and is fixed by a *signed*
attribute a_u (δV in m/s, φ or ψ in rad). The problem, stated here once for every
transcription (:mod:`trace_ocp.optimize.ocp.collocation`, :mod:`trace_ocp.optimize.ocp.shooting`):

* Waypoints P1…P5 (eq. 20) at t1…t5 with t4 = 2 t3 − t2 and t5 = horizon, the average
  velocity on [t2, t3] from eq. 11 (SC), eq. 16 (DC) or §5.2.1 (AC) — :func:`waypoints_sym`,
  the symbolic twin of :func:`trace_ocp.maneuvers.waypoints.plan`.
* Reference: the minimum-snap trajectory (eqs. 22–23) of those waypoints. Its four segments
  are the four phases [t1, t2], [t2, t3], [t3, t4], [t4, t5], so on phase k the reference is a
  7th-degree polynomial in the phase's normalized time whose coefficients α solve the linear
  system of eq. 23. Here the velocity, acceleration and jerk of the reference at the three
  interior knots are *decision variables* and the rest of eq. 23 (continuity of derivatives
  4…6) are equality constraints (:func:`minsnap_hermite_sym`): the graph stays SX, the system
  is well scaled, and the KKT solver's pivoted factorization does the solve at every iterate.
* Dynamics: the closed-loop quadrotor ODE of :func:`trace_ocp.sim.quadrotor.casadi_closed_loop_rhs`
  (the simulator's own model and control law, without the 20/100 Hz holds), one per UAV. With
  ki_pos = 0 (the default) the integral state e_int is identically zero and is not carried;
  with ki_pos > 0 three states ė_int = p_ref − p per UAV are appended (initial value 0, as in
  the simulator).
* Initial state: trim on the reference at t = 0 (:func:`initial_state`, as the simulator).
* Objective: total rotor energy of all UAVs over [t1, t5] (eqs. 13, 24–25).
* Path constraints: speed ≤ V_max (g1) and pairwise separation ≥ d_target (g2); bounds on t2
  (eqs. 15, 19, 28) and the attributes.

The reciprocal two-UAV maneuver (:class:`ReciprocalRule`) ties the per-UAV variables: one t2,
one |attribute|, signs by designation (SC: faster +, slower −; DC: both +; AC: A +, B −).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.maneuvers.waypoints import Strategy, knot_list, reciprocal_signs
from trace_ocp.minsnap import FALLING, N_COEF
from trace_ocp.sim.quadrotor import casadi_closed_loop_rhs, params_from_config, trim
from trace_ocp.sim.quadrotor.dynamics import symbolic

N_PHASES = 4  # t1–t2–t3–t4–t5: the minimum-snap segments
N_BASE_STATES = 12  # quadrotor state (p, v, η, ω)
SPACE_DIM = 3
# Eq. 24's W = c·T^1.4412 has an infinite second derivative at T = 0, which the mixer's clip
# reaches at poor iterates (0·inf = NaN in the exact Hessian). The model's power is evaluated at
# max(T, floor): at 1e-4 N that changes a rotor's power by < 2e-5 W.
POWER_THRUST_FLOOR_N = 1e-4


# ---------------------------------------------------------------------------------------------
# Maneuver geometry (eqs. 11, 16, 20, §5.2.1), symbolic
# ---------------------------------------------------------------------------------------------

def reference_dim(strategy: Strategy, dim: int) -> int:
    """Dimension of the waypoints: AC lifts a 2-D encounter to 3-D (as maneuvers.plan)."""
    return SPACE_DIM if strategy is Strategy.AC else dim


def knot_times_sym(t2: Any, t_col: Any, config: TraceConfig = DEFAULT_CONFIG) -> list[Any]:
    """t1…t5 of eq. 20 for symbolic t2 and t_col
    (:func:`trace_ocp.maneuvers.waypoints.knot_list`)."""
    return knot_list(t2, t_col, config.horizon_s)


def phase_durations_sym(t2: Any, t_col: Any, config: TraceConfig = DEFAULT_CONFIG) -> list[Any]:
    """Durations of the four phases (= minimum-snap segments) as expressions of t2, t_col."""
    t = knot_times_sym(t2, t_col, config)
    return [t[k + 1] - t[k] for k in range(N_PHASES)]


def v23_sym(strategy: Strategy, v1: Any, attribute: Any) -> Any:
    """Average velocity on [t2, t3] for a signed attribute (row vector, 2 or 3 entries).

    SC eq. 11: (|V1| + δV) V̂1. DC eq. 16: R(φ) V1 / cos φ about the vertical. AC §5.2.1:
    V1 tilted by ψ about V1 × ẑ, / cos ψ. Same formulas as trace_ocp.maneuvers.waypoints.
    """
    dim = v1.shape[1]
    if strategy is Strategy.SC:
        speed = ca.norm_2(v1)
        return v1 * ((speed + attribute) / speed)
    c, s = ca.cos(attribute), ca.sin(attribute)
    if strategy is Strategy.DC:
        rot = ca.horzcat(c * v1[0] - s * v1[1], s * v1[0] + c * v1[1])
        if dim == SPACE_DIM:
            rot = ca.horzcat(rot, v1[2])
        return rot / c
    if dim != SPACE_DIM:
        raise ValueError("velocities_mps: AC needs 3-D states (lift 2-D ones first)")
    # Rodrigues about k = (v × ẑ)/|v × ẑ| = (v_y, −v_x, 0)/|v_h|.
    vh = ca.sqrt(v1[0] ** 2 + v1[1] ** 2)
    k = ca.horzcat(v1[1], -v1[0], 0) / vh
    k_cross_v = ca.horzcat(k[1] * v1[2] - k[2] * v1[1], k[2] * v1[0] - k[0] * v1[2],
                           k[0] * v1[1] - k[1] * v1[0])
    k_dot_v = ca.dot(k, v1)
    return (v1 * c + k_cross_v * s + k * k_dot_v * (1 - c)) / c


def waypoints_sym(strategy: Strategy, p1: Any, v1: Any, t2: Any, t_col: Any, attribute: Any,
                  config: TraceConfig = DEFAULT_CONFIG) -> Any:
    """Waypoints P1…P5 (eq. 20) as a 5 × dim expression; p1, v1 row vectors."""
    t1, t2_, t3, t4, t5 = knot_times_sym(t2, t_col, config)
    p2 = p1 + v1 * (t2_ - t1)
    p3 = p2 + v23_sym(strategy, v1, attribute) * (t3 - t2_)
    return ca.vertcat(p1, p2, p3, p1 + v1 * (t4 - t1), p1 + v1 * (t5 - t1))


# ---------------------------------------------------------------------------------------------
# Minimum snap (eqs. 22–23) as equality constraints, in Hermite form
# ---------------------------------------------------------------------------------------------
# A 7th-degree segment is fixed by its derivatives 0…3 at both ends. Sharing these at the knots
# gives C³ continuity for free; the unknowns are then the velocity, acceleration and jerk at the
# interior knots (physical units, so naturally scaled), and the remaining conditions of eq. 23
# are continuity of derivatives 4…6 there: 9 equations per axis instead of the 32 of the
# monomial system (condition ~6e6 even after equilibration, which left near-null directions in
# the NLP Jacobian). Same conditions, same unique interpolant.

HERMITE_ORDERS = 4  # derivatives 0…3 at each end of a segment
CONTINUITY_ORDERS = (4, 5, 6)  # imposed at interior knots


def _hermite_maps() -> tuple[np.ndarray, np.ndarray]:
    """α = A0 y0 + A1 y1 for the normalized-time end data y = (q, dq, d²q, d³q) at s = 0, 1."""
    a0 = np.zeros((N_COEF, HERMITE_ORDERS))
    a1 = np.zeros((N_COEF, HERMITE_ORDERS))
    for m in range(HERMITE_ORDERS):
        a0[m, m] = 1.0 / math.factorial(m)  # q^(m)(0) = m! α_m
    # q^(m)(1) = Σ_j FALLING[m, j] α_j: solve for α_4…α_7.
    high = np.linalg.inv(FALLING[:HERMITE_ORDERS, HERMITE_ORDERS:])
    low = FALLING[:HERMITE_ORDERS, :HERMITE_ORDERS] @ a0[:HERMITE_ORDERS]
    a0[HERMITE_ORDERS:] = -high @ low
    a1[HERMITE_ORDERS:] = high
    return a0, a1


HERMITE_A0, HERMITE_A1 = _hermite_maps()


def minsnap_hermite_sym(durations: list[Any], waypoints: Any, v_start: Any, v_end: Any,
                        knot_derivatives: Any) -> tuple[Any, Any]:
    """Eq. 23 in Hermite form: residual of C⁴…C⁶ continuity and the coefficients α.

    ``knot_derivatives`` is (3·(n − 1), dim): rows 3 m + (0, 1, 2) are velocity, acceleration
    and jerk at interior knot m + 1 (physical units). End conditions: v_start / v_end, zero
    acceleration and jerk (eq. 23). Returns (residual (3 (n − 1), dim), α (8 n, dim)), row
    8 i + j of α being α_ij (normalized time, eq. 22). Each residual row of order k is scaled by
    σ^k, σ = h_i h_(i+1)/(h_i + h_(i+1)), which gives it units of m and O(1) coefficients.
    """
    n = len(durations)
    dim = waypoints.shape[1]
    zero = ca.DM.zeros(1, dim)
    # Physical derivatives (p, v, a, j) at every knot.
    derivs = [[waypoints[0, :], v_start, zero, zero]]
    for m in range(n - 1):
        kd = knot_derivatives[3 * m:3 * m + 3, :]
        derivs.append([waypoints[m + 1, :], kd[0, :], kd[1, :], kd[2, :]])
    derivs.append([waypoints[n, :], v_end, zero, zero])
    alphas = []
    for i in range(n):
        h = durations[i]
        y0 = ca.vertcat(*[derivs[i][m] * h ** m for m in range(HERMITE_ORDERS)])
        y1 = ca.vertcat(*[derivs[i + 1][m] * h ** m for m in range(HERMITE_ORDERS)])
        alphas.append(ca.mtimes(ca.DM(HERMITE_A0), y0) + ca.mtimes(ca.DM(HERMITE_A1), y1))
    resid = []
    for m in range(n - 1):
        h_l, h_r = durations[m], durations[m + 1]
        sigma = h_l * h_r / (h_l + h_r)
        for k in CONTINUITY_ORDERS:
            left = ca.mtimes(ca.DM(FALLING[k]).T, alphas[m]) / h_l ** k
            right = math.factorial(k) * alphas[m + 1][k, :] / h_r ** k
            resid.append((left - right) * sigma ** k)
    return ca.vertcat(*resid), ca.vertcat(*alphas)


def reference_sym(alpha: Any, phase: int, s: float, duration: Any) -> tuple[Any, Any, Any]:
    """Reference (pos, vel, acc) on ``phase`` at normalized phase time ``s`` ∈ [0, 1].

    eq. 22: p(t) = Σ_j α_j s^j with s = (t − t_k)/h_k, so d^k/dt^k carries h_k^(−k). ``s`` is a
    number (the collocation grid is fixed in normalized time), so this is linear in α.
    """
    seg = alpha[N_COEF * phase:N_COEF * (phase + 1), :]
    out = []
    for k in range(3):
        w = np.array([FALLING[k, j] * s ** (j - k) if j >= k else 0.0 for j in range(N_COEF)])
        out.append(ca.mtimes(ca.DM(w).T, seg) / duration ** k)
    return out[0], out[1], out[2]


# ---------------------------------------------------------------------------------------------
# Per-UAV maneuver variables and the reciprocal rule
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class ReciprocalRule:
    """Two UAVs, one t2, one |attribute| (§3.3): the signed attribute of UAV u is sign_u · a.

    SC: the faster UAV +δV, the slower −δV (``faster_uav`` tie rule); DC: both veer left (+φ);
    AC: A climbs (+ψ), B descends (−ψ). The signs depend on the encounter, so they are NLP
    parameters, not part of the built solver.
    """

    strategy: Strategy

    def signs(self, positions_m: np.ndarray, velocities_mps: np.ndarray) -> np.ndarray:
        """:func:`trace_ocp.maneuvers.waypoints.reciprocal_signs`, the one definition of the
        rule."""
        return reciprocal_signs(self.strategy, positions_m, velocities_mps)


# ---------------------------------------------------------------------------------------------
# Dynamics, initial state, cost, path constraints
# ---------------------------------------------------------------------------------------------

def n_states(config: TraceConfig = DEFAULT_CONFIG) -> int:
    """States per UAV: 12, plus 3 integral states when the position loop has ki > 0."""
    return N_BASE_STATES + (3 if config.gains.ki_pos_per_s3 > 0 else 0)


@dataclass(frozen=True)
class ClosedLoop:
    """The closed-loop ODE of one UAV on the (possibly augmented) state."""

    config: TraceConfig

    def __post_init__(self) -> None:
        object.__setattr__(self, "_rhs", casadi_closed_loop_rhs(self.config))
        object.__setattr__(self, "_params", params_from_config(self.config))

    @property
    def nx(self) -> int:
        return n_states(self.config)

    def __call__(self, x: Any, p_ref: Any, v_ref: Any, a_ref: Any) -> tuple[Any, Any]:
        """(ẋ, total rotor power W) at state x (column) and reference (3-vectors, column)."""
        e_int = x[N_BASE_STATES:] if self.nx > N_BASE_STATES else ca.DM.zeros(3)
        xdot, f, _ = self._rhs(x[:N_BASE_STATES], p_ref, v_ref, a_ref, e_int)
        # The shared eq. 24 code, on thrusts floored at POWER_THRUST_FLOOR_N.
        power = symbolic("rotor_power_W")(
            tuple(ca.fmax(f[i], POWER_THRUST_FLOOR_N) for i in range(4)), self._params)
        if self.nx > N_BASE_STATES:
            xdot = ca.vertcat(xdot, p_ref - x[0:3])
        return xdot, power


def initial_state(positions_m: np.ndarray, velocities_mps: np.ndarray,
                  config: TraceConfig = DEFAULT_CONFIG) -> np.ndarray:
    """Trim on the reference at t = 0 for every UAV, (U, nx): the reference starts at P1 with
    velocity V1 and zero acceleration (eq. 23), so this is straight-flight trim, as
    ``simulator.simulate`` initializes (zero body rates, yaw 0, e_int = 0)."""
    p = np.asarray(positions_m, dtype=float)
    v = np.asarray(velocities_mps, dtype=float)
    x0 = np.zeros((p.shape[0], n_states(config)))
    for u in range(p.shape[0]):
        p3 = np.pad(p[u], (0, SPACE_DIM - p.shape[1]))
        v3 = np.pad(v[u], (0, SPACE_DIM - v.shape[1]))
        _, roll, pitch = trim(v3, None, config)
        x0[u, 0:3] = p3
        x0[u, 3:6] = v3
        x0[u, 6] = roll
        x0[u, 7] = pitch
    return x0


def speed_sq(x: Any) -> Any:
    """|v|² of a state (g1 is imposed as |v|² ≤ V_max², smooth)."""
    return ca.sumsqr(x[3:6])


def separation_sq(x_a: Any, x_b: Any) -> Any:
    """|p_A − p_B|² (g2 is imposed as ≥ d_target², smooth)."""
    return ca.sumsqr(x_a[0:3] - x_b[0:3])


def lift3(row: Any) -> Any:
    """A reference row (dim entries) as a 3-column vector, z = 0 for 2-D encounters."""
    row = ca.reshape(row, -1, 1)
    if row.shape[0] == SPACE_DIM:
        return row
    return ca.vertcat(row, ca.DM.zeros(SPACE_DIM - row.shape[0]))
