"""Cascaded PID trajectory-tracking controller (paper §3.4.4, SPEC.md §1 and §3).

Outer position loop (every ``outer_dt_s``, 20 Hz)::

    a_cmd = a_ref + Kp (p_ref − p) + Kd (v_ref − v) + Ki ∫(p_ref − p) dt
    F     = m (a_cmd + g ẑ) + A v_ref          (drag fed forward: straight flight is a trim)

F is tilt-limited (angle to ẑ ≤ ``max_tilt_deg``, vertical part ≥ 10 % of the weight) and
turned into the thrust set-point T = |F| and the roll/pitch whose body z axis points along F, at
the held yaw ψ_des (0, the initial yaw). Inner attitude loop (every ``inner_dt_s``, 100 Hz)::

    α = Kp_att (η_des − η) − Kd_att η̇   (yaw with Kp_yaw, Kd_yaw),    τ = I W(η) α

(W(η) maps Euler rates to body rates; Luukkonen's τ = I α is its small-angle form). The
plus-frame mixer then inverts :func:`~trace_ocp.sim.quadrotor.dynamics.thrust_and_moments`; rotor
thrusts stay in [rotor_thrust_min_N, rotor_thrust_max_N] with roll/pitch > collective > yaw
priority when saturated (:func:`mix_and_clip`).

All functions are :func:`~trace_ocp.sim.quadrotor.dynamics.shared`: numba-compiled for the
simulator (IEEE semantics, no fastmath: ``dynamics.JIT_OPTIONS``), and available to CasADi
through :func:`~trace_ocp.sim.quadrotor.dynamics.symbolic`.
"""

from __future__ import annotations

from math import atan2, cos, sin, sqrt  # re-bound to CasADi's by `symbolic`
from typing import Any

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.sim.quadrotor.dynamics import (
    HORIZONTAL_FORCE_SQ_FLOOR_N2,
    attitude_trig,
    euler_rates_trig,
    fmax,
    fmin,
    params_from_config,
    shared,
    symbolic,
)

__all__ = [
    "attitude_control",
    "attitude_control_trig",
    "casadi_closed_loop_rhs",
    "casadi_controller",
    "force_to_setpoint",
    "inner_control",
    "inner_control_trig",
    "mix_and_clip",
    "position_control",
]


@shared
def force_to_setpoint(force, yaw_des, P):
    """Required force F (N, world) → (thrust_N, roll_des_rad, pitch_des_rad) at yaw ``yaw_des``.

    Tilt limit: the vertical part is floored at ``P.min_vertical_force_N`` and the horizontal
    part scaled down so that its angle to ẑ is at most atan(``P.tan_max_tilt``), keeping its
    direction. Body z of Rz(ψ) Ry(θ) Rx(φ) is (sθ cφ, −sφ, cθ cφ) in the yaw frame, hence
    φ = atan2(−F_y', √(F_x'² + F_z²)), θ = atan2(F_x', F_z).
    """
    fz = fmax(force[2], P.min_vertical_force_N)
    h_sq = force[0] * force[0] + force[1] * force[1]
    h_lim = fz * P.tan_max_tilt
    scale = sqrt(fmin(1.0, h_lim * h_lim / fmax(h_sq, HORIZONTAL_FORCE_SQ_FLOOR_N2)))
    fx = scale * force[0]
    fy = scale * force[1]
    cpsi = cos(yaw_des)
    spsi = sin(yaw_des)
    fx_yaw = cpsi * fx + spsi * fy
    fy_yaw = -spsi * fx + cpsi * fy
    thrust = sqrt(fx * fx + fy * fy + fz * fz)
    roll = atan2(-fy_yaw, sqrt(fx_yaw * fx_yaw + fz * fz))
    pitch = atan2(fx_yaw, fz)
    return thrust, roll, pitch


@shared
def position_control(pos, vel, pos_ref, vel_ref, acc_ref, pos_err_int, yaw_des, P):
    """Outer loop: state and reference (3-tuples, SI) → (thrust_N, roll_des_rad, pitch_des_rad).

    ``pos_err_int`` is ∫(p_ref − p) dt (m s), kept by the caller.
    """
    kp = P.kp_pos_per_s2
    kd = P.kd_pos_per_s
    ki = P.ki_pos_per_s3
    m = P.mass_kg
    a = P.drag_kgps
    fx = m * (acc_ref[0] + kp * (pos_ref[0] - pos[0]) + kd * (vel_ref[0] - vel[0])
              + ki * pos_err_int[0]) + a * vel_ref[0]
    fy = m * (acc_ref[1] + kp * (pos_ref[1] - pos[1]) + kd * (vel_ref[1] - vel[1])
              + ki * pos_err_int[1]) + a * vel_ref[1]
    fz = m * (acc_ref[2] + kp * (pos_ref[2] - pos[2]) + kd * (vel_ref[2] - vel[2])
              + ki * pos_err_int[2] + P.gravity_mps2) + a * vel_ref[2]
    return force_to_setpoint((fx, fy, fz), yaw_des, P)


@shared
def attitude_control_trig(eta, omega, eta_des, trig, P):
    """:func:`attitude_control` with ``trig`` = (sin φ, cos φ, sin θ, cos θ, ...) supplied."""
    sphi = trig[0]
    cphi = trig[1]
    stheta = trig[2]
    ctheta = trig[3]
    eta_dot = euler_rates_trig(sphi, cphi, stheta, ctheta, omega)
    a_phi = P.kp_att_per_s2 * (eta_des[0] - eta[0]) - P.kd_att_per_s * eta_dot[0]
    a_theta = P.kp_att_per_s2 * (eta_des[1] - eta[1]) - P.kd_att_per_s * eta_dot[1]
    a_psi = P.kp_yaw_per_s2 * (eta_des[2] - eta[2]) - P.kd_yaw_per_s * eta_dot[2]
    tau_phi = P.inertia_xx_kgm2 * (a_phi - stheta * a_psi)
    tau_theta = P.inertia_yy_kgm2 * (cphi * a_theta + sphi * ctheta * a_psi)
    tau_psi = P.inertia_zz_kgm2 * (-sphi * a_theta + cphi * ctheta * a_psi)
    return tau_phi, tau_theta, tau_psi


@shared
def attitude_control(eta, omega, eta_des, P):
    """Inner loop PD on Euler angles → body moments τ (N m), 3-tuple.

    The PD gives the commanded Euler acceleration α = Kp (η_des − η) − Kd η̇ (yaw with its own
    gains); τ = I W(η) α maps it to body axes with ω = W(η) η̇, so that the
    three axes stay decoupled at large roll and pitch. At small angles W ≈ 1 and this is
    Luukkonen's τ = I (Kp e − Kd η̇); at trim (e = 0, η̇ = 0) both give τ = 0.
    """
    trig = (sin(eta[0]), cos(eta[0]), sin(eta[1]), cos(eta[1]))
    return attitude_control_trig(eta, omega, eta_des, trig, P)


@shared
def mix_and_clip(thrust, tau, P):
    """Plus-frame mixer (inverse of ``thrust_and_moments``) with saturation priority, 4-tuple (N).

    Unsaturated, this is the exact inverse: f1,3 = T/4 + τψ/(4c) ∓ τθ/(2l),
    f2,4 = T/4 − τψ/(4c) ∓ τφ/(2l). When a rotor would leave [min, max], roll and pitch come
    first (each differential limited to half the thrust range, the collective lowered to make
    room under the maximum), then the collective, and the yaw part gets what is left. Plain
    per-rotor clipping leaks yaw torque and distorts both moments; it was seen to tumble the
    vehicle after large set-point steps.
    """
    lo = P.rotor_thrust_min_N
    hi = P.rotor_thrust_max_N
    half = 0.5 * (hi - lo)
    d13 = fmin(fmax(0.5 * tau[1] / P.arm_length_m, -half), half)
    d24 = fmin(fmax(0.5 * tau[0] / P.arm_length_m, -half), half)
    # At the top, the collective gives way to roll and pitch; at the bottom it is not raised
    # above the demand (that makes the vehicle climb), the differentials are cut instead.
    base = fmin(fmax(0.25 * thrust, lo), hi - fmax(abs(d13), abs(d24)))
    room = base - lo
    d13 = fmin(fmax(d13, -room), room)
    d24 = fmin(fmax(d24, -room), room)
    a13 = abs(d13)
    a24 = abs(d24)
    yaw = 0.25 * tau[2] / P.yaw_torque_per_thrust_m
    yaw = fmin(fmax(yaw, fmax(lo - base + a13, base - hi + a24)),
               fmin(hi - base - a13, base - lo - a24))
    # The final clip only removes rounding.
    return (fmin(fmax(base + yaw - d13, lo), hi),
            fmin(fmax(base - yaw - d24, lo), hi),
            fmin(fmax(base + yaw + d13, lo), hi),
            fmin(fmax(base - yaw + d24, lo), hi))


@shared
def inner_control_trig(x, setpoint, trig, P):
    """:func:`inner_control` with ``trig`` = attitude_trig(x) supplied."""
    tau = attitude_control_trig((x[6], x[7], x[8]), (x[9], x[10], x[11]),
                                (setpoint[1], setpoint[2], setpoint[3]), trig, P)
    return mix_and_clip(setpoint[0], tau, P)


@shared
def inner_control(x, setpoint, P):
    """Inner tick: state x (12-tuple) and set-point (T, φ_des, θ_des, ψ_des) → rotor thrusts."""
    return inner_control_trig(x, setpoint, attitude_trig(x), P)


def _sym_tuple(v: Any) -> tuple[Any, ...]:
    return tuple(v[i] for i in range(v.shape[0]))


def casadi_controller(config: TraceConfig = DEFAULT_CONFIG) -> dict[str, Any]:
    """CasADi Functions of the control law, the same code as the simulator's.

    Returns ``{"outer": Function([p, v, p_ref, v_ref, a_ref, e_int, yaw_des] → [setpoint(3) =
    (T, φ_des, θ_des)]), "inner": Function([x(12), setpoint(4) = (T, φ_des, θ_des, ψ_des)] →
    [f(4)])}``.
    """
    import casadi as ca

    P = params_from_config(config)
    p, v, p_ref, v_ref, a_ref, e_int = (ca.SX.sym(n, 3) for n in
                                        ("p", "v", "p_ref", "v_ref", "a_ref", "e_int"))
    yaw = ca.SX.sym("yaw_des")
    out = symbolic("position_control")(*(_sym_tuple(a) for a in (p, v, p_ref, v_ref, a_ref,
                                                                  e_int)), yaw, P)
    outer = ca.Function("quad_outer", [p, v, p_ref, v_ref, a_ref, e_int, yaw], [ca.vertcat(*out)],
                        ["p", "v", "p_ref", "v_ref", "a_ref", "e_int", "yaw_des"], ["setpoint"])
    x = ca.SX.sym("x", 12)
    sp = ca.SX.sym("setpoint", 4)
    f = symbolic("inner_control")(_sym_tuple(x), _sym_tuple(sp), P)
    inner = ca.Function("quad_inner", [x, sp], [ca.vertcat(*f)], ["x", "setpoint"], ["f"])
    return {"outer": outer, "inner": inner}


def casadi_closed_loop_rhs(config: TraceConfig = DEFAULT_CONFIG) -> Any:
    """Continuous-time closed loop for direct collocation, built from the shared functions.

    ``Function("quad_closed_loop", [x(12), p_ref(3), v_ref(3), a_ref(3), e_int(3)] →
    [xdot(12), f(4), power_W])``: both loops evaluated on the current state (no sample-and-hold;
    the simulator's 20 Hz / 100 Hz holds are the discrete counterpart), yaw set-point 0,
    ``e_int`` = ∫(p_ref − p) dt for the optional integral gain (its derivative is
    p_ref − p), power of eq. 24 summed over the rotors.
    """
    import casadi as ca

    P = params_from_config(config)
    x = ca.SX.sym("x", 12)
    p_ref, v_ref, a_ref, e_int = (ca.SX.sym(n, 3) for n in ("p_ref", "v_ref", "a_ref", "e_int"))
    xt = _sym_tuple(x)
    thrust, roll_des, pitch_des = symbolic("position_control")(
        xt[0:3], xt[3:6], _sym_tuple(p_ref), _sym_tuple(v_ref), _sym_tuple(a_ref),
        _sym_tuple(e_int), 0.0, P)
    f = symbolic("inner_control")(xt, (thrust, roll_des, pitch_des, 0.0), P)
    xdot = symbolic("rigid_body_rhs")(xt, f, P)
    power = symbolic("rotor_power_W")(f, P)
    return ca.Function("quad_closed_loop", [x, p_ref, v_ref, a_ref, e_int],
                       [ca.vertcat(*xdot), ca.vertcat(*f), power],
                       ["x", "p_ref", "v_ref", "a_ref", "e_int"], ["xdot", "f", "power_W"])
