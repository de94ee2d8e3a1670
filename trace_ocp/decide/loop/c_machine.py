"""The decision in flight through the generated C (``trace_loop.c``; docs/onboard.md "In
flight"): :class:`OnboardLoopMachine` is :class:`~.machine.LoopMachine`'s twin for
:func:`~.fly.fly_in_flight` ``backend="c"``. Every UAV's loop state lives in the C library;
at each sample the C takes the raw observation of the neighbour (the window estimate, the
prediction, the state machine with its hysteresis and commitment, the compatibility rule, the
plan check and the escape monitor are the C's), and a UAV whose reference changed has it
sampled from the C's ``trace_loop_reference`` over the rest of the flight, written into the
stepper's reference as the Python machine's "set" is. The simulator, the sensing noise and the
stepping stay in Python.

Two UAVs per encounter (the C loop decides against one neighbour). A model set that can choose
AC decides on the flown 3-D states whatever the encounters' dimension, as the Python machine
does: its C loops fly the 3-D mission paths. A decision the C refuses (a negative status:
the float build's minimum snap at the shortest first sights, say) keeps the UAV's plan and is
logged once per plan as a ``refused`` event with the status' name (the Python loop has none).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, InFlightSettings, TraceConfig
from trace_ocp.decide.decide import CODE_NAME, NO_MANEUVER, DecisionPolicy, decides_in_3d
from trace_ocp.decide.loop.machine import Change, LoopMachine
from trace_ocp.decide.loop.sensing import Sensing
from trace_ocp.decide.onboard import STATUS, STATUS_NO_TIME
from trace_ocp.decide.onboard_loop import (
    EVENT_BITS,
    LoopStates,
    loop_library,
    loop_settings,
)

__all__ = ["OnboardLoopMachine"]

# Digits of the logged times and escape offsets (LoopMachine._event and ._monitor).
TIME_DIGITS, OFFSET_DIGITS = 9, 6


def check_serves(models: Any, config: TraceConfig = DEFAULT_CONFIG) -> None:
    """``ValueError`` unless the C loop can fly ``models`` with ``config``: the strategy sets
    the generator takes (``codegen.generate.STRATEGY_SETS``: SC/DC, SC/DC/BP, SC/DC/AC), on
    the default TraceConfig only. Checked before anything is flown, so that ``evaluate
    --backend c`` refuses in one line before its one-shot sections."""
    from codegen.generate import STRATEGY_SETS

    strategies = tuple(getattr(models, "strategies", ("SC", "DC")))
    if strategies not in STRATEGY_SETS:
        raise ValueError(f"models: the C library decides among "
                         f"{' or '.join('/'.join(s) for s in STRATEGY_SETS)}, not "
                         f"{'/'.join(strategies)}")
    if config != DEFAULT_CONFIG:
        raise ValueError("config: the C library holds the default TraceConfig only")


class OnboardLoopMachine:
    """The loops of F UAVs (rows) on mission paths ``path_p`` + ``path_v``·t (F, 3), each against
    one neighbour, in the C library of ``models`` and ``policy`` (``precision`` 'double' or
    'float'); decisions in ``dim`` (2: planar, 3; 3 for models that can choose AC, as
    :class:`~.machine.LoopMachine`). ``end_s``: the last time of the flight's
    reference (the monitor reads it no later, as the Python machine reads its reference
    array). ``step`` takes the raw observations (a window-1 estimate)."""

    # The Python machine's report (it reads the events only).
    report = LoopMachine.report

    def __init__(self, path_p: np.ndarray, path_v: np.ndarray, dim: int, models: Any,
                 sensing: Sensing, settings: InFlightSettings, policy: DecisionPolicy,
                 config: TraceConfig = DEFAULT_CONFIG, *, end_s: float, n_ticks: int,
                 precision: str = "double") -> None:
        check_serves(models, config)
        library = loop_library(models, policy, precision=precision)
        self.config = config
        self.n_ticks = int(n_ticks)
        dim = 3 if decides_in_3d(models) else dim
        self.states = LoopStates(library, path_p[:, :dim], path_v[:, :dim],
                                 loop_settings(settings, sensing.sigma_position_m,
                                               sensing.sigma_velocity_mps, precision, config,
                                               end_s))
        n = path_p.shape[0]
        self.code = np.full(n, NO_MANEUVER)
        self.events: list[list[dict]] = [[] for _ in range(n)]
        # Rows whose refused decision is logged (until their next plan).
        self._refused = np.zeros(n, dtype=bool)

    def step(self, t_s: float, est_p: np.ndarray, est_v: np.ndarray, count: np.ndarray,
             own_future_m: np.ndarray | None = None) -> dict[int, Change]:
        """One sensor sample at t of the observations ``est_p``, ``est_v`` (F, 1, 3) (raw: the
        C forms the window estimate; ``count`` and ``own_future_m`` are the Python machine's
        and unused). Returns the rows whose reference changes: ("set", pos, vel, acc) from t to
        the end of the flight, sampled from the C."""
        del count, own_future_m
        out = self.states.step(t_s, est_p[:, 0], est_v[:, 0])
        self.code = out["strategy"].astype(int)
        k = round(t_s / self.config.outer_dt_s)
        changes: dict[int, Change] = {}
        for row in np.flatnonzero(out["events"]):
            self._log(int(row), t_s, out[row])
        for row in np.flatnonzero((out["status"] < 0) & ~self._refused):
            self.events[row].append({"t_s": round(t_s, TIME_DIGITS), "event": "refused",
                                     "status": STATUS.get(int(out["status"][row]),
                                                          str(out["status"][row]))})
        self._refused = (self._refused | (out["status"] < 0)) & (out["reference_changed"] == 0)
        for row in np.flatnonzero(out["reference_changed"]):
            changes[int(row)] = ("set", *self.states.reference(int(row), t_s,
                                                               self.n_ticks - k))
        return changes

    def _log(self, row: int, t_s: float, out: np.void) -> None:
        """The step's events of one row, as LoopMachine logs them."""
        for kind, bit in EVENT_BITS:
            if not int(out["events"]) & bit:
                continue
            event: dict[str, Any] = {"t_s": round(t_s, TIME_DIGITS), "event": kind}
            if kind in ("decide", "switch"):
                event |= {"strategy": CODE_NAME[int(out["strategy"])],
                          "t_col_s": float(out["t_col_s"]), "t2_s": float(out["t2_s"]),
                          "attribute": float(out["attribute"]),
                          "repair_scale": float(out["repair_scale"])}
            elif kind == "hold":
                event["note"] = _hold_note(int(out["status"]), float(out["t_col_s"]),
                                           self.config)
            elif kind == "escape":
                event |= {"offset_m": round(float(out["escape_offset_m"]), OFFSET_DIGITS),
                          "t_peak_s": float(out["escape_t_peak_s"])}
            self.events[row].append(event)


def _hold_note(status: int, t3_s: float, config: TraceConfig) -> str:
    """The Python decision's note of a row that does not maneuver (decide._window)."""
    from trace_ocp.decide.decide import _window

    if status != STATUS_NO_TIME:
        return "no collision predicted within the horizon"
    return _window(t3_s, config) or "no maneuver window"
