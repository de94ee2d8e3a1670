"""The optimizers of a maneuver: the IPOPT NLPs (:mod:`~trace_ocp.optimize.ocp`), IPOPT over the
simulator itself
(:mod:`~trace_ocp.optimize.flown`), the paper's PSO (:mod:`~trace_ocp.optimize.pso`), the dense-grid
oracles (:mod:`~trace_ocp.optimize.oracle`) and the boundary method.
"""
