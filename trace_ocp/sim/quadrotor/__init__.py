"""Reference simulator: 6-DoF quadrotor, cascaded PID, rotor energy (SPEC.md §3).

The model and the control law are written once (:mod:`~trace_ocp.sim.quadrotor.dynamics`,
:mod:`~trace_ocp.sim.quadrotor.controller`) and used both compiled by numba in :func:`simulate` and
symbolically by CasADi (:func:`casadi_dynamics`, :func:`casadi_controller`,
:func:`casadi_closed_loop_rhs`) for the optimal-control model.
"""

from trace_ocp.sim.quadrotor.controller import casadi_closed_loop_rhs, casadi_controller
from trace_ocp.sim.quadrotor.dynamics import QuadParams, casadi_dynamics, params_from_config
from trace_ocp.sim.quadrotor.simulator import FlightResult, simulate, trim

__all__ = [
    "FlightResult",
    "QuadParams",
    "casadi_closed_loop_rhs",
    "casadi_controller",
    "casadi_dynamics",
    "params_from_config",
    "simulate",
    "trim",
]
