"""trace-ocp: reciprocal collision avoidance between quadrotors (TRACE) as optimal control.

The pipeline flows one way: scenario → detection (:func:`detect`) → maneuver waypoints
(:mod:`trace_ocp.maneuvers.waypoints`) → minimum-snap trajectory (:func:`minimum_snap`) → reference
simulator (:mod:`trace_ocp.sim.quadrotor`) → energy and separation (:mod:`trace_ocp.sim.flight`).

The names below are imported on first use (PEP 562), so that a module that needs only the
config, the labels or the data set (learning, codegen) does not pull in the compiled
simulator and its numba kernels.
"""

from __future__ import annotations

import importlib
from typing import Any

# Where each public name lives.
_EXPORTS = {
    "DEFAULT_CONFIG": "trace_ocp.config",
    "ControllerGains": "trace_ocp.config",
    "TraceConfig": "trace_ocp.config",
    "EncounterSet": "trace_ocp.doe",
    "sample_encounters": "trace_ocp.doe",
    "Detection": "trace_ocp.encounter",
    "DetectionBatch": "trace_ocp.encounter",
    "designate": "trace_ocp.encounter",
    "detect": "trace_ocp.encounter",
    "detect_batch": "trace_ocp.encounter",
    "MinSnapBatch": "trace_ocp.minsnap",
    "MinSnapTrajectory": "trace_ocp.minsnap",
    "minimum_snap": "trace_ocp.minsnap",
    "minimum_snap_batch": "trace_ocp.minsnap",
}

__all__ = sorted(_EXPORTS)
__version__ = "0.1.0"


def __getattr__(name: str) -> Any:
    if name not in _EXPORTS:
        raise AttributeError(f"module 'trace_ocp' has no attribute {name!r}")
    value = getattr(importlib.import_module(_EXPORTS[name]), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted([*globals(), *_EXPORTS])
