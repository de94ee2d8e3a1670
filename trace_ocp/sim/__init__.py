"""The reference flight (SPEC.md section 3): the 6-DoF quadrotor with its cascaded PID, and
waypoints flown to energy and separation.
"""
