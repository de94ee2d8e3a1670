"""Maneuver geometry (paper eqs. 11-20, 28): SC/DC/AC waypoints, the bump, the N-UAV mixed
assignment.

Pure numpy: assignments, bounds, knot times and references; the flights live in
:mod:`trace_ocp.sim`.
"""
