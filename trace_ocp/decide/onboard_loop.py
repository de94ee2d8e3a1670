"""ctypes binding to the in-flight loop of the generated C library (``trace_loop.c``,
docs/onboard.md "In flight"): one ``trace_loop_state`` per UAV in a numpy buffer, the settings
and the per-step output as numpy structured arrays laid out like their C structs, and the three
calls a flight controller makes: ``trace_loop_init``, ``trace_loop_step`` (batched over the
UAVs of one sample) and ``trace_loop_reference``.

:func:`loop_settings` fills ``trace_loop_settings`` from :class:`~trace_ocp.config.
InFlightSettings`, the sensor (:class:`~trace_ocp.decide.loop.sensing.Sensing`), the config and
the repair floors of :class:`~trace_ocp.decide.loop.compat.CompatibleModels`, so the C flies
the Python loop's parameters; :func:`loop_library` picks the library of a model set and policy
(``generated/`` for the default ones, else :func:`codegen.library.library_for`).
"""

from __future__ import annotations

import ctypes
from functools import lru_cache
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, InFlightSettings, TraceConfig
from trace_ocp.decide.onboard import STATUS, OnboardLibrary, load

__all__ = ["EVENT_BITS", "LoopStates", "loop_library", "loop_settings", "output_dtype",
           "settings_dtype"]

# trace.h: TRACE_LOOP_MAX_REPAIRS, TRACE_LOOP_OBS_LEN, enum trace_loop_event (in the order
# LoopMachine logs them within one sample).
MAX_REPAIRS = 8
OBS_LEN = 6
EVENT_BITS = (("return", 1), ("decide", 2), ("switch", 4), ("hold", 8), ("escape", 16))
SPACE_DIM = 3
# A reference_end_s beyond any flight: the monitor reads the reference wherever it looks.
NO_END_S = 1e30


def _real(precision: str) -> type:
    return np.float64 if precision == "double" else np.float32


def settings_dtype(precision: str) -> np.dtype:
    """numpy dtype with the memory layout of ``trace_loop_settings`` (trace.h)."""
    r, i = _real(precision), np.int32
    return np.dtype([("sensor_rate_hz", r), ("tick_s", r), ("d_safe_m", r),
                     ("sensed_speed_limit_mps", r), ("sigma_position_m", r),
                     ("sigma_velocity_mps", r), ("window_samples", i), ("confirm_samples", i),
                     ("switch_samples", i), ("act_t_col_s", r), ("ambiguity_sigmas", r),
                     ("alone_factor", r), ("plan_margin_m", r), ("plan_margin_sigmas", r),
                     ("n_repair_factors", i), ("repair_factors", r, (MAX_REPAIRS,)),
                     ("repair_floor_rad", r), ("repair_floor_m", r), ("look_ahead_s", r),
                     ("escalate_margin_m", r), ("escape_max_m", r), ("escape_rise_s", r),
                     ("escape_hold_s", r), ("reference_end_s", r)], align=True)


def output_dtype(precision: str) -> np.dtype:
    """numpy dtype with the memory layout of ``trace_loop_output`` (trace.h)."""
    r, i = _real(precision), np.int32
    return np.dtype([("events", i), ("status", i), ("mode", i), ("strategy", i),
                     ("reference_changed", i), ("conflict", i), ("count", i),
                     ("estimate", r, (OBS_LEN,)), ("pivot_s", r), ("t_col_s", r), ("t2_s", r),
                     ("attribute", r), ("repair_scale", r), ("escape_offset_m", r),
                     ("escape_t_peak_s", r)], align=True)


def loop_settings(settings: InFlightSettings, sigma_position_m: float,
                  sigma_velocity_mps: float, precision: str = "double",
                  config: TraceConfig = DEFAULT_CONFIG, reference_end_s: float = NO_END_S
                  ) -> np.ndarray:
    """One ``trace_loop_settings`` (a 0-d structured array) of the Python loop's parameters."""
    from trace_ocp.decide.loop.compat import CompatibleModels

    factors = tuple(settings.repair_factors)
    if len(factors) > MAX_REPAIRS:
        raise ValueError(f"repair_factors: the C loop holds at most {MAX_REPAIRS}, got "
                         f"{len(factors)}")
    out = np.zeros((), dtype=settings_dtype(precision))
    for name in ("sensor_rate_hz", "act_t_col_s", "ambiguity_sigmas", "alone_factor",
                 "plan_margin_m", "plan_margin_sigmas", "look_ahead_s", "escalate_margin_m",
                 "escape_max_m", "escape_rise_s", "escape_hold_s", "window_samples",
                 "confirm_samples", "switch_samples"):
        out[name] = getattr(settings, name)
    out["n_repair_factors"] = len(factors)
    out["repair_factors"][:len(factors)] = factors
    out["repair_floor_rad"] = CompatibleModels.floor_rad
    out["repair_floor_m"] = CompatibleModels.floor_m
    out["tick_s"] = config.outer_dt_s
    out["d_safe_m"] = config.d_safe_m
    out["sensed_speed_limit_mps"] = config.sensed_speed_limit_mps
    out["sigma_position_m"] = sigma_position_m
    out["sigma_velocity_mps"] = sigma_velocity_mps
    out["reference_end_s"] = reference_end_s
    return out


def loop_library(models: Any, policy: Any, source: str = "in flight",
                 precision: str = "double") -> OnboardLibrary:
    """The C library deciding with ``models`` and ``policy``: ``generated/`` when they are the
    default set and policy, else the one :func:`codegen.library.library_for` generates (a set
    the C cannot take: ``ValueError``)."""
    from trace_ocp.decide.policy import DEFAULT_POLICY
    from trace_ocp.learn.persist import DEFAULT_MODEL_DIR

    if policy == DEFAULT_POLICY and _is_default_set(models, DEFAULT_MODEL_DIR):
        return load(precision=precision)
    from codegen.library import library_for

    return library_for(models, policy, source, precision)


def _is_default_set(models: Any, directory: Any) -> bool:
    """True when ``models`` are the default set's (its manifest: the files' hashes) with its
    saved margin."""
    manifest = getattr(models, "manifest", None)
    if not isinstance(manifest, dict):
        return False
    default_manifest, default_margin = _identity(str(directory))
    return (manifest == default_manifest
            and getattr(models, "margin_quantile", None) == default_margin)


@lru_cache(maxsize=4)
def _identity(directory: str) -> tuple[dict, Any]:
    """(manifest, margin quantile) of the set saved in ``directory``, read once."""
    from trace_ocp.learn import DecisionModels

    models = DecisionModels.load(directory)
    return models.manifest, models.margin_quantile


class LoopStates:
    """``n`` loop states of one library (one per UAV), initialised on mission paths
    ``path_p`` + ``path_v``·t ((n, dim) each) with ``settings`` (:func:`loop_settings`)."""

    def __init__(self, library: OnboardLibrary, path_p: np.ndarray, path_v: np.ndarray,
                 settings: np.ndarray) -> None:
        lib = library.raw()
        ptr, size, real = ctypes.c_void_p, ctypes.c_size_t, _ctypes_real(library.precision)
        lib.trace_loop_init.argtypes = [ptr, size, ptr, ptr, size]
        lib.trace_loop_step_batch.argtypes = [ptr, size, real, ptr, ptr, size]
        lib.trace_loop_reference.argtypes = [ptr, real, size, ptr, ptr, ptr]
        for name in ("trace_loop_init", "trace_loop_step_batch", "trace_loop_reference"):
            getattr(lib, name).restype = ctypes.c_int
        for name in ("trace_loop_state_size", "trace_loop_output_size",
                     "trace_loop_settings_size"):
            getattr(lib, name).restype = size
        self.precision = library.precision
        self.real = _real(self.precision)
        self.out_dtype = output_dtype(self.precision)
        for name, dtype in (("output", self.out_dtype), ("settings", settings.dtype)):
            if getattr(lib, f"trace_loop_{name}_size")() != dtype.itemsize:
                raise RuntimeError(f"{library.path}: sizeof(trace_loop_{name}) is "
                                   f"{getattr(lib, f'trace_loop_{name}_size')()}, the binding "
                                   f"expects {dtype.itemsize}")
        self._lib = lib
        self.state_size = int(lib.trace_loop_state_size())
        p = np.asarray(path_p, dtype=np.float64)
        v = np.asarray(path_v, dtype=np.float64)
        self.n = p.shape[0]
        self._states = np.zeros((self.n, self.state_size), dtype=np.uint8)
        self._settings = np.ascontiguousarray(settings)
        paths = np.ascontiguousarray(np.concatenate([p, v], axis=1), dtype=self.real)
        for k in range(self.n):
            status = lib.trace_loop_init(self._states[k].ctypes.data, self.state_size,
                                         self._settings.ctypes.data, paths[k].ctypes.data,
                                         paths.shape[1])
            if status != 0:
                raise ValueError(f"path_p: row {k}: trace_loop_init failed with "
                                 f"{STATUS.get(int(status), status)}")

    def step(self, t_s: float, observed_p: np.ndarray, observed_v: np.ndarray) -> np.ndarray:
        """Every loop's sample at ``t_s`` of its neighbour observed at (n, 3) each: the
        outputs (n,) (``output_dtype``)."""
        obs = np.ascontiguousarray(np.concatenate([observed_p, observed_v], axis=1),
                                   dtype=self.real)
        out = np.zeros(self.n, dtype=self.out_dtype)
        failed = self._lib.trace_loop_step_batch(self._states.ctypes.data, self.n, t_s,
                                                 obs.ctypes.data, out.ctypes.data, self.n)
        if failed:
            raise ValueError(f"observed_p: {failed} loop steps failed (a non-finite "
                             "observation or time)")
        return out

    def reference(self, row: int, t_s: float, n_ticks: int
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Loop ``row``'s own reference at ``n_ticks`` ticks from ``t_s``: position, velocity,
        acceleration, (n_ticks, 3) each, in float64."""
        pos, vel, acc = (np.zeros((n_ticks, SPACE_DIM), dtype=self.real) for _ in range(3))
        self._lib.trace_loop_reference(self._states[row].ctypes.data, t_s, n_ticks,
                                       pos.ctypes.data, vel.ctypes.data, acc.ctypes.data)
        return pos.astype(np.float64), vel.astype(np.float64), acc.astype(np.float64)

    def state_bytes(self, row: int) -> bytes:
        """Loop ``row``'s whole state (the caller owns it: a plain struct)."""
        return self._states[row].tobytes()


def _ctypes_real(precision: str) -> type:
    return ctypes.c_double if precision == "double" else ctypes.c_float
