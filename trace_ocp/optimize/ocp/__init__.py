"""The maneuver NLPs (paper §3.3, SPEC.md §3), rockit-style.

:mod:`~trace_ocp.optimize.ocp.problem` states the problem independent of its transcription;
:mod:`~trace_ocp.optimize.ocp.collocation` (direct collocation, the default) and
:mod:`~trace_ocp.optimize.ocp.shooting` (single shooting) transcribe it for IPOPT;
:mod:`~trace_ocp.optimize.ocp.driver` seeds, multi-starts and secures feasibility in the reference
simulator (:func:`solve_maneuver`).
"""

from trace_ocp.optimize.ocp.driver import OcpSolution, SolveRecord, solve_maneuver

__all__ = ["OcpSolution", "SolveRecord", "solve_maneuver"]
