"""IPOPT over the reference simulator itself: the shared base, the bump, the N-UAV mixed maneuver
and its surrogate.
"""
