"""trace-ocp: reciprocal collision avoidance between quadrotors (TRACE) as optimal control.

The pipeline flows one way: scenario → detection (:func:`detect`) → maneuver waypoints
(:mod:`trace_ocp.maneuvers`) → minimum-snap trajectory (:func:`minimum_snap`) → reference
simulator (:mod:`trace_ocp.quadrotor`) → energy and separation (:mod:`trace_ocp.flight`).
"""

from trace_ocp.config import DEFAULT_CONFIG, ControllerGains, TraceConfig
from trace_ocp.doe import EncounterSet, sample_encounters
from trace_ocp.encounter import Detection, DetectionBatch, designate, detect, detect_batch
from trace_ocp.jitcache import tolerate_cache_write_errors
from trace_ocp.minsnap import MinSnapBatch, MinSnapTrajectory, minimum_snap, minimum_snap_batch

# The kernels compile (and write numba's cache) at their first call, after this: a full disk
# must not turn that cache write into a traceback (trace_ocp.jitcache).
tolerate_cache_write_errors()

__all__ = [
    "DEFAULT_CONFIG",
    "ControllerGains",
    "Detection",
    "DetectionBatch",
    "EncounterSet",
    "MinSnapBatch",
    "MinSnapTrajectory",
    "TraceConfig",
    "designate",
    "detect",
    "detect_batch",
    "minimum_snap",
    "minimum_snap_batch",
    "sample_encounters",
]
__version__ = "0.1.0"
