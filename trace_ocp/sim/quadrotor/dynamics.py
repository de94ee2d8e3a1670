"""6-DoF plus-frame quadrotor, Luukkonen (2011) form with linear drag (SPEC.md §3, paper §3.4.4).

State (12, this order): position p (m), velocity v (m/s), Euler angles η = (φ roll, θ pitch,
ψ yaw) in the ZYX convention R = Rz(ψ) Ry(θ) Rx(φ) (body → world, rad), body rates
ω = (p, q, r) (rad/s). Input: the four rotor thrusts f1..f4 (N).

    m p̈ = −m g ẑ + T R(η) ẑ − A ṗ,      η̇ = W(η)⁻¹ ω,      I ω̇ = τ − ω × I ω

Rotor gyroscopic effects are neglected (SPEC.md §1). Plus frame with arm l and Luukkonen's
moments (with f_i = k ω_i²):

    T = f1 + f2 + f3 + f4,   τφ = l (f4 − f2),   τθ = l (f3 − f1),   τψ = c (f1 − f2 + f3 − f4)

with c = ``yaw_torque_per_thrust_m`` (b/k). As moments r_i × f_i ẑ these place rotor 1 on +x,
2 on −y, 3 on −x and 4 on +y (body axes, z up); rotors 1 and 3 spin clockwise seen from above,
so their drag reaction on the body is +z.

One definition, two uses
------------------------
The right-hand side and the control law (:mod:`trace_ocp.sim.quadrotor.controller`) are written
once, as scalar functions of tuples using only ``sin, cos, tan, sqrt, atan2, asin, fmin, fmax``,
``abs`` and arithmetic. Decorated with :func:`shared`, each is compiled by numba for the reference
simulator; :func:`symbolic` re-binds the very same code objects to CasADi's operators so that
the same functions build SX expressions for the optimal-control model.
"""

from __future__ import annotations

import types
from collections.abc import Callable
from math import cos, sin
from typing import Any, NamedTuple

import numba
import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.jitcache import tolerate_cache_write_errors

# The kernels compile (and write numba's cache) at their first call: a full disk must not
# turn that cache write into a traceback (trace_ocp.jitcache).
tolerate_cache_write_errors()

__all__ = [
    "QuadParams",
    "casadi_dynamics",
    "params_from_config",
    "rigid_body_rhs",
    "rotor_power_W",
    "shared",
    "symbolic",
]

# Numerical settings (not physical parameters, hence not in TraceConfig).
# IEEE semantics, no fastmath: with contraction (FMA), reassociation or approximate functions,
# LLVM rounds a kernel differently when it inlines a callee compiled in the same session than
# when it links the callee's cached object, so a cold and a warm numba cache gave the same
# campaign rows differing by up to 3.6e-7 J (and another data_sha256). Without them every
# compilation rounds alike (tests/test_reproducible.py), at ~20 % more simulator time.
# numpy's error model: x/0 gives inf instead of raising and costs no branch.
JIT_OPTIONS: dict[str, Any] = {"cache": True, "error_model": "numpy"}
# Floor (N²) on the squared horizontal force inside the tilt limiter, only to avoid 0/0 at
# exact hover; any value far below (min_vertical_force·tan(tilt))² is equivalent.
HORIZONTAL_FORCE_SQ_FLOOR_N2 = 1e-24


class QuadParams(NamedTuple):
    """Flat, numba-friendly copy of the vehicle and controller parameters of a TraceConfig."""

    mass_kg: float
    gravity_mps2: float
    arm_length_m: float
    inertia_xx_kgm2: float
    inertia_yy_kgm2: float
    inertia_zz_kgm2: float
    yaw_torque_per_thrust_m: float
    drag_kgps: float
    rotor_thrust_min_N: float
    rotor_thrust_max_N: float
    power_coeff_W: float
    power_exponent: float
    kp_pos_per_s2: float
    kd_pos_per_s: float
    ki_pos_per_s3: float
    kp_att_per_s2: float
    kd_att_per_s: float
    kp_yaw_per_s2: float
    kd_yaw_per_s: float
    tan_max_tilt: float
    min_vertical_force_N: float


def params_from_config(config: TraceConfig = DEFAULT_CONFIG) -> QuadParams:
    """The parameters the shared functions read, taken from ``config`` (floats only)."""
    if not isinstance(config, TraceConfig):
        raise ValueError(f"config: must be a TraceConfig, got {type(config).__name__}")
    g = config.gains
    return QuadParams(
        mass_kg=float(config.mass_kg),
        gravity_mps2=float(config.gravity_mps2),
        arm_length_m=float(config.arm_length_m),
        inertia_xx_kgm2=float(config.inertia_xx_kgm2),
        inertia_yy_kgm2=float(config.inertia_yy_kgm2),
        inertia_zz_kgm2=float(config.inertia_zz_kgm2),
        yaw_torque_per_thrust_m=float(config.yaw_torque_per_thrust_m),
        drag_kgps=float(config.drag_kgps),
        rotor_thrust_min_N=float(config.rotor_thrust_min_N),
        rotor_thrust_max_N=float(config.rotor_thrust_max_N),
        power_coeff_W=float(config.power_coeff_W),
        power_exponent=float(config.power_exponent),
        kp_pos_per_s2=float(g.kp_pos_per_s2),
        kd_pos_per_s=float(g.kd_pos_per_s),
        ki_pos_per_s3=float(g.ki_pos_per_s3),
        kp_att_per_s2=float(g.kp_att_per_s2),
        kd_att_per_s=float(g.kd_att_per_s),
        kp_yaw_per_s2=float(g.kp_yaw_per_s2),
        kd_yaw_per_s=float(g.kd_yaw_per_s),
        tan_max_tilt=float(np.tan(np.deg2rad(g.max_tilt_deg))),
        min_vertical_force_N=float(g.min_vertical_force_fraction * config.weight_N),
    )


# --- the one-definition machinery ----------------------------------------------------------

_SHARED: dict[str, Any] = {}
_SYMBOLIC: dict[str, Callable[..., Any]] = {}


def shared(fn: Callable[..., Any]) -> Any:
    """Compile ``fn`` with numba and register it for :func:`symbolic` (one definition)."""
    jitted = numba.njit(**JIT_OPTIONS)(fn)
    _SHARED[fn.__name__] = jitted
    _SYMBOLIC.clear()
    return jitted


@numba.njit(**JIT_OPTIONS)
def fmin(a: float, b: float) -> float:
    """Scalar minimum; CasADi's ``fmin`` replaces it in the symbolic form."""
    return a if a < b else b


@numba.njit(**JIT_OPTIONS)
def fmax(a: float, b: float) -> float:
    """Scalar maximum; CasADi's ``fmax`` replaces it in the symbolic form."""
    return a if a > b else b


def symbolic(name: str) -> Callable[..., Any]:
    """The shared function ``name`` with its maths bound to CasADi (works on SX/MX scalars).

    The code object is the one numba compiled; only the global names ``sin, cos, tan, sqrt,
    atan2, asin, fmin, fmax`` and the other shared functions are re-bound.
    """
    if not _SYMBOLIC:
        import casadi as ca

        ops = {"sin": ca.sin, "cos": ca.cos, "tan": ca.tan, "sqrt": ca.sqrt,
               "atan2": ca.atan2, "asin": ca.asin, "fmin": ca.fmin, "fmax": ca.fmax}
        namespaces: dict[int, dict[str, Any]] = {}
        clones: dict[str, Callable[..., Any]] = {}
        for fname, jitted in _SHARED.items():
            py = jitted.py_func
            ns = namespaces.setdefault(id(py.__globals__), {**py.__globals__, **ops})
            clones[fname] = types.FunctionType(py.__code__, ns, fname, py.__defaults__)
        for ns in namespaces.values():
            ns.update(clones)
        _SYMBOLIC.update(clones)
    if name not in _SYMBOLIC:
        raise ValueError(f"name: {name!r} is not a shared function ({sorted(_SYMBOLIC)})")
    return _SYMBOLIC[name]


# --- the shared model ----------------------------------------------------------------------

@shared
def euler_rates_trig(sphi, cphi, stheta, ctheta, omega):
    """η̇ = W(η)⁻¹ ω for ZYX angles from sin/cos of φ and θ."""
    q_s = sphi * omega[1] + cphi * omega[2]
    return (omega[0] + stheta / ctheta * q_s,
            cphi * omega[1] - sphi * omega[2],
            q_s / ctheta)


@shared
def thrust_and_moments(f, P):
    """Plus-frame map rotor thrusts (N) → total thrust T (N) and body moments τ (N m)."""
    thrust = f[0] + f[1] + f[2] + f[3]
    tau_phi = P.arm_length_m * (f[3] - f[1])
    tau_theta = P.arm_length_m * (f[2] - f[0])
    tau_psi = P.yaw_torque_per_thrust_m * (f[0] - f[1] + f[2] - f[3])
    return thrust, (tau_phi, tau_theta, tau_psi)


@shared
def attitude_trig(x):
    """(sin φ, cos φ, sin θ, cos θ, sin ψ, cos ψ) of state ``x``."""
    return sin(x[6]), cos(x[6]), sin(x[7]), cos(x[7]), sin(x[8]), cos(x[8])


@shared
def rigid_body_rhs_trig(x, trig, f, P):
    """:func:`rigid_body_rhs` with the attitude sines and cosines ``trig`` supplied
    (= :func:`attitude_trig` of ``x``), so an integrator may update them cheaply."""
    thrust, tau = thrust_and_moments(f, P)
    sphi, cphi, stheta, ctheta, spsi, cpsi = trig
    a_t = thrust / P.mass_kg
    k_d = P.drag_kgps / P.mass_kg
    # Thrust along R(η) ẑ, the third column of Rz(ψ) Ry(θ) Rx(φ); drag −A v.
    ax = a_t * (cpsi * stheta * cphi + spsi * sphi) - k_d * x[3]
    ay = a_t * (spsi * stheta * cphi - cpsi * sphi) - k_d * x[4]
    az = a_t * ctheta * cphi - P.gravity_mps2 - k_d * x[5]
    phi_dot, theta_dot, psi_dot = euler_rates_trig(sphi, cphi, stheta, ctheta,
                                                   (x[9], x[10], x[11]))
    ixx = P.inertia_xx_kgm2
    iyy = P.inertia_yy_kgm2
    izz = P.inertia_zz_kgm2
    # I ω̇ = τ − ω × I ω, diagonal inertia.
    p_dot = (tau[0] - (izz - iyy) * x[10] * x[11]) / ixx
    q_dot = (tau[1] - (ixx - izz) * x[11] * x[9]) / iyy
    r_dot = (tau[2] - (iyy - ixx) * x[9] * x[10]) / izz
    return (x[3], x[4], x[5], ax, ay, az, phi_dot, theta_dot, psi_dot, p_dot, q_dot, r_dot)


@shared
def rigid_body_rhs(x, f, P):
    """Continuous-time right-hand side ẋ(x, f) of the 12-state model (module docstring).

    ``x`` = (px, py, pz, vx, vy, vz, φ, θ, ψ, p, q, r), ``f`` = (f1, f2, f3, f4); returns a
    12-tuple. Thrust acts along the body z axis R(η) ẑ, drag is −A v (Luukkonen).
    """
    return rigid_body_rhs_trig(x, attitude_trig(x), f, P)


@shared
def rotor_power_W(f, P):
    """Total electrical power of the four rotors, eq. 24: Σ power_coeff · f_i^power_exponent."""
    c = P.power_coeff_W
    e = P.power_exponent
    return c * (f[0] ** e + f[1] ** e + f[2] ** e + f[3] ** e)


def casadi_dynamics(config: TraceConfig = DEFAULT_CONFIG) -> Any:
    """CasADi ``Function('quad_rhs', [x(12), f(4)], [xdot(12)])`` built from :func:`rigid_body_rhs`.

    Same code as the compiled simulator's right-hand side (see "One definition, two uses").
    """
    import casadi as ca

    P = params_from_config(config)
    x = ca.SX.sym("x", 12)
    f = ca.SX.sym("f", 4)
    xdot = symbolic("rigid_body_rhs")(tuple(x[i] for i in range(12)),
                                      tuple(f[i] for i in range(4)), P)
    return ca.Function("quad_rhs", [x, f], [ca.vertcat(*xdot)], ["x", "f"], ["xdot"])
