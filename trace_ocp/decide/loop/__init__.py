"""The decision in flight (docs/inflight.md): each UAV's onboard loop at the sensor rate —
sense (:mod:`.sensing`), predict, decide with a small explicit state and hysteresis
(:mod:`.machine`) under the compatibility rule and the plan check (:mod:`.compat`) — flown in
the reference simulator (:mod:`.fly`)."""

from trace_ocp.decide.loop.fly import InFlightResult, fly_in_flight
from trace_ocp.decide.loop.sensing import Sensing

__all__ = ["InFlightResult", "Sensing", "fly_in_flight"]
