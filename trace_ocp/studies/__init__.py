"""Measured studies over many encounters: optimizers against the oracle, the bump, the horizon, the
N-UAV benchmark.
"""
