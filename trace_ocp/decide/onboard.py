"""ctypes binding to the generated onboard C library (``generated/``, docs/onboard.md).

:func:`load` compiles the library's C sources with the system C compiler into a shared object
(once: the object is cached under a key made of the sources' hash, the precision and the
compiler command) and loads it; :meth:`OnboardLibrary.decide_batch` makes N decisions in one
call of the batched C entry point ``trace_decide_batch``, writing straight into a numpy
structured array laid out like ``trace_decision``, so the per-call overhead is one ctypes call
per batch.

Cache directory: ``$TRACE_OCP_ONBOARD_DIR`` if set, else ``$XDG_CACHE_HOME/trace-ocp/onboard``
(``~/.cache/trace-ocp/onboard``). The compiler: ``$CC`` if set, else ``cc``.
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import shlex
import subprocess
import tempfile
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from trace_ocp.decide.decide import DecisionBatch

PRECISIONS = ("double", "float")
# The C sources: the checkout's generated/ beside the package, or trace_ocp/generated in an
# installed wheel (setup.py maps the one into the other).
_CHECKOUT_DIR, _WHEEL_DIR = (Path(__file__).resolve().parents[k] / "generated" for k in (2, 1))
GENERATED_DIR = _WHEEL_DIR if _WHEEL_DIR.is_dir() and not _CHECKOUT_DIR.is_dir() else _CHECKOUT_DIR
N_KNOTS, N_SEGMENTS, N_COEF, MAX_DIM = 5, 4, 8, 3  # trace.h
BUMP_N_PARAMS = 4  # TRACE_BUMP_N_PARAMS: t_peak_s, t_end_s, lateral_m, split (bump.PARAM_NAMES)
ABI_VERSION = 3  # TRACE_ABI_VERSION: the layout below (3: AC decided)
# Status codes of trace.h (enum trace_status).
STATUS = {0: "TRACE_OK", 1: "TRACE_NO_TIME", -1: "TRACE_ERR_NULL", -2: "TRACE_ERR_BUFFER",
          -3: "TRACE_ERR_DIM", -4: "TRACE_ERR_NONFINITE", -5: "TRACE_ERR_SPEED",
          -6: "TRACE_ERR_COINCIDENT", -7: "TRACE_ERR_NUMERIC", -8: "TRACE_ERR_SETTINGS"}
STATUS_OK, STATUS_NO_TIME = 0, 1
# enum trace_strategy (= the data set's LABEL_CODES).
STRATEGY_NONE, STRATEGY_SC, STRATEGY_DC, STRATEGY_AC, STRATEGY_BP = -1, 0, 1, 2, 3
# -O3 without fast-math or fused multiply-add: IEEE arithmetic in source order, so the double
# build repeats numpy's arithmetic.
CFLAGS = ("-O3", "-std=c99", "-ffp-contract=off", "-fPIC", "-shared")


def _real(precision: str) -> type:
    return np.float64 if precision == "double" else np.float32


def decision_dtype(precision: str) -> np.dtype:
    """numpy dtype with the memory layout of ``trace_decision`` (trace.h)."""
    r = _real(precision)
    det = np.dtype([("conflict", np.int32), ("t_col_s", r), ("t_min_s", r), ("d_min_m", r)],
                   align=True)
    return np.dtype([("detection", det), ("dim", np.int32), ("role", np.int32),
                     ("role_tie_broken", np.int32), ("decided", np.int32),
                     ("strategy", np.int32), ("t2_s", r), ("attribute", r),
                     ("own_attribute", r), ("knot_times_s", r, (N_KNOTS,)),
                     ("waypoints_m", r, (N_KNOTS, MAX_DIM)),
                     ("coefficients", r, (N_SEGMENTS, N_COEF, MAX_DIM)),
                     ("minsnap_residual", r),
                     # ABI 2: the bump (strategy BP; zero otherwise).
                     ("bump_params", r, (BUMP_N_PARAMS,)), ("bump_own_share", r),
                     ("bump_own_direction", r, (MAX_DIM,)),
                     ("bump_own_offset_m", r, (MAX_DIM,))], align=True)


def cache_dir() -> Path:
    env = os.environ.get("TRACE_OCP_ONBOARD_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "trace-ocp" / "onboard"


def _sources(source_dir: Path) -> list[Path]:
    srcs = sorted((source_dir / "src").glob("*.c"))
    if not srcs or not (source_dir / "include" / "trace.h").is_file():
        raise ValueError(f"source_dir: {source_dir} holds no generated C library "
                         "(include/trace.h, src/*.c); run `python -m codegen`")
    return srcs


def build(source_dir: str | Path = GENERATED_DIR, precision: str = "double", *,
          half_weights: bool = False) -> Path:
    """Compile the library into the cache (if not there yet) and return the shared object;
    ``half_weights``: with ``-DTRACE_HALF_WEIGHTS`` (the MLP weights of a half-precision set
    stored as binary16 patterns, docs/onboard.md; the same decisions)."""
    if precision not in PRECISIONS:
        raise ValueError(f"precision: must be one of {PRECISIONS}, got {precision!r}")
    src_dir = Path(source_dir).resolve()
    srcs = _sources(src_dir)
    cc = shlex.split(os.environ.get("CC", "cc"))
    flags = [*CFLAGS, *(["-DTRACE_FLOAT"] if precision == "float" else []),
             *(["-DTRACE_HALF_WEIGHTS"] if half_weights else [])]
    key = hashlib.sha256()
    for p in [*srcs, *sorted((src_dir / "src").glob("*.h")), src_dir / "include" / "trace.h"]:
        key.update(p.name.encode() + b"\0" + p.read_bytes() + b"\0")
    key.update(" ".join([*cc, *flags]).encode())
    out = cache_dir() / f"libtrace-{precision}{'-half' * half_weights}-{key.hexdigest()[:16]}.so"
    if out.is_file():
        return out
    out.parent.mkdir(parents=True, exist_ok=True)
    # Build under a temporary name and rename: concurrent builds never see a partial file.
    fd, tmp = tempfile.mkstemp(prefix=out.stem, suffix=".so.tmp", dir=out.parent)
    os.close(fd)
    cmd = [*cc, *flags, f"-I{src_dir / 'include'}", f"-I{src_dir / 'src'}",
           *map(str, srcs), "-lm", "-o", tmp]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True, check=False)
        if proc.returncode != 0:
            raise RuntimeError(f"cc: building the onboard library failed:\n{' '.join(cmd)}\n"
                               f"{proc.stderr}")
        os.replace(tmp, out)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out


@dataclass(frozen=True, eq=False)
class OnboardResult:
    """The C decisions of N rows: ``status`` (N,) and ``decisions`` (N,) structured array
    (fields of ``trace_decision``: ``detection``, ``role`` 0 = A, ``strategy`` −1/0/1/2/3, ``t2_s``,
    ``attribute``, ``knot_times_s``, ``waypoints_m``, ``coefficients``; for BP ``bump_params``,
    ``bump_own_share``, ``bump_own_direction``, ``bump_own_offset_m`` …)."""

    status: np.ndarray
    decisions: np.ndarray

    def __len__(self) -> int:
        return int(self.status.shape[0])


class OnboardLibrary:
    """The loaded C library of one precision (use :func:`load`)."""

    def __init__(self, path: str | Path, precision: str) -> None:
        self.path = Path(path)
        self.precision = precision
        self.real = _real(precision)
        self.dtype = decision_dtype(precision)
        lib = ctypes.CDLL(str(self.path))
        ptr = ctypes.c_void_p
        size = ctypes.c_size_t
        lib.trace_decide_batch.argtypes = [ptr, ptr, size, size, ptr, size, ptr, size]
        lib.trace_decide_batch.restype = ctypes.c_int
        lib.trace_decide.argtypes = [ptr, ptr, size, ptr, size]
        lib.trace_decide.restype = ctypes.c_int
        lib.trace_detect.argtypes = [ptr, ptr, size, ptr]
        lib.trace_detect.restype = ctypes.c_int
        for name in ("trace_real_size", "trace_decision_size"):
            getattr(lib, name).restype = size
        for name in ("trace_model_format_version", "trace_abi_version", "trace_has_bump"):
            getattr(lib, name).restype = ctypes.c_int
        for name in ("trace_dataset_sha256", "trace_models_sha256", "trace_feature_kind"):
            getattr(lib, name).restype = ctypes.c_char_p
        if lib.trace_real_size() != np.dtype(self.real).itemsize:
            raise RuntimeError(f"{self.path}: trace_real is {lib.trace_real_size()} bytes, "
                               f"expected {np.dtype(self.real).itemsize} ({precision})")
        if lib.trace_abi_version() != ABI_VERSION:
            raise RuntimeError(f"{self.path}: ABI version {lib.trace_abi_version()}, the binding "
                               f"expects {ABI_VERSION}")
        if lib.trace_decision_size() != self.dtype.itemsize:
            raise RuntimeError(f"{self.path}: sizeof(trace_decision) is "
                               f"{lib.trace_decision_size()}, the binding expects "
                               f"{self.dtype.itemsize}")
        self._lib = lib

    @property
    def model_format_version(self) -> int:
        return int(self._lib.trace_model_format_version())

    @property
    def abi_version(self) -> int:
        return int(self._lib.trace_abi_version())

    @property
    def has_bump(self) -> bool:
        """True when the compiled-in models can choose BP (an SC/DC/BP model set)."""
        return bool(self._lib.trace_has_bump())

    @property
    def dataset_sha256(self) -> str:
        return self._lib.trace_dataset_sha256().decode()

    @property
    def models_sha256(self) -> str:
        return self._lib.trace_models_sha256().decode()

    @property
    def feature_kind(self) -> str:
        return self._lib.trace_feature_kind().decode()

    def states(self, positions_m: object, velocities_mps: object, name: str) -> np.ndarray:
        """(N, 2·dim) C-contiguous state rows {p, v} in this library's precision."""
        p = np.asarray(positions_m, dtype=np.float64)
        v = np.asarray(velocities_mps, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] not in (2, 3) or v.shape != p.shape:
            raise ValueError(f"{name}: positions and velocities must both have shape (n, 2) or "
                             f"(n, 3), got {p.shape} and {v.shape}")
        return np.ascontiguousarray(np.concatenate([p, v], axis=1), dtype=self.real)

    def decide_states(self, own: np.ndarray, other: np.ndarray) -> OnboardResult:
        """:meth:`decide_batch` on prepared state rows (see :meth:`states`); no copies."""
        n, state_len = own.shape
        out = np.zeros(n, dtype=self.dtype)
        status = np.zeros(n, dtype=np.intc)
        self._lib.trace_decide_batch(own.ctypes.data, other.ctypes.data, n, state_len,
                                     out.ctypes.data, n, status.ctypes.data, n)
        return OnboardResult(status, out)

    def decide_batch(self, own_positions_m: object, own_velocities_mps: object,
                     other_positions_m: object, other_velocities_mps: object) -> OnboardResult:
        """N decisions, row i by the UAV in state (own_positions_m[i], own_velocities_mps[i])
        seeing the other at (other_positions_m[i], other_velocities_mps[i]); (N, dim) arrays."""
        own = self.states(own_positions_m, own_velocities_mps, "own")
        other = self.states(other_positions_m, other_velocities_mps, "other")
        if own.shape != other.shape:
            raise ValueError(f"other: shape {other.shape} does not match own {own.shape}")
        return self.decide_states(own, other)

    def detect(self, own_state: object, other_state: object) -> tuple[int, np.ndarray]:
        """``trace_detect`` on one pair of state vectors {p, v}: (status, detection record)."""
        own = np.ascontiguousarray(own_state, dtype=self.real)
        other = np.ascontiguousarray(other_state, dtype=self.real)
        out = np.zeros(1, dtype=self.dtype["detection"])
        status = self._lib.trace_detect(own.ctypes.data, other.ctypes.data, own.size,
                                        out.ctypes.data)
        return int(status), out[0]

    def raw(self) -> ctypes.CDLL:
        """The ctypes handle, for calls with deliberately bad arguments (tests)."""
        return self._lib


@lru_cache(maxsize=8)
def _load(source_dir: Path, precision: str, half_weights: bool) -> OnboardLibrary:
    return OnboardLibrary(build(source_dir, precision, half_weights=half_weights), precision)


def load(source_dir: str | Path = GENERATED_DIR, precision: str = "double", *,
         half_weights: bool = False) -> OnboardLibrary:
    """Build (if needed, cached) and load the C library of ``source_dir`` (default: the
    committed ``generated/``) in ``precision`` 'double' or 'float'; ``half_weights``: as
    :func:`build`."""
    return _load(Path(source_dir).resolve(), precision, half_weights)


def decide_batch_c(own_positions_m: object, own_velocities_mps: object,
                   other_positions_m: object, other_velocities_mps: object, *,
                   library: OnboardLibrary | None = None) -> DecisionBatch:
    """:func:`trace_ocp.decide.decide.decide_batch` computed by the C library (its compiled-in
    models and policy): the same :class:`~trace_ocp.decide.decide.DecisionBatch`, so the rest
    of the pipeline (flying, reciprocity checks, JSON) is shared. The other UAV's waypoints
    (and bump offset) come from the C call with the two views swapped (reciprocity makes them
    what this UAV plans for it). The bump rows (BP) carry the C's parameters, own share and
    offsets, and no waypoints, as in Python. A library that can choose AC decides planar views
    on the lifted 3-D states (as ``decide_batch`` with AC models): the batch is 3-D then. A
    negative C status raises ``ValueError`` naming the row."""
    from trace_ocp.config import DEFAULT_CONFIG
    from trace_ocp.decide.decide import NO_MANEUVER, DecisionBatch
    from trace_ocp.encounter import DetectionBatch
    from trace_ocp.maneuvers.waypoints import t2_bounds
    from trace_ocp.minsnap import MinSnapBatch
    from trace_ocp.scenario import lift_states

    lib = load() if library is None else library
    p_own = np.asarray(own_positions_m, dtype=np.float64)
    v_own = np.asarray(own_velocities_mps, dtype=np.float64)
    p_oth = np.asarray(other_positions_m, dtype=np.float64)
    v_oth = np.asarray(other_velocities_mps, dtype=np.float64)
    mine = lib.decide_batch(p_own, v_own, p_oth, v_oth)
    theirs = lib.decide_batch(p_oth, v_oth, p_own, v_own)
    for res in (mine, theirs):
        bad = np.flatnonzero(res.status < 0)
        if bad.size:
            i = int(bad[0])
            raise ValueError(f"own_positions_m: row {i}: the C decision failed with "
                             f"{STATUS.get(int(res.status[i]), res.status[i])}")
    d, o = mine.decisions, theirs.decisions
    if p_own.shape[1] == 2 and np.any(d["dim"] == 3):
        # The C lifted the planar views (an AC library): the batch holds the states it decided.
        p_own, v_own = lift_states(p_own, v_own)
    n, dim = p_own.shape
    det = d["detection"]
    hit = det["conflict"] == 1
    decided = d["decided"] == 1
    bump = decided & (d["strategy"] == STRATEGY_BP)
    waypoint = decided & ~bump
    nan = np.full(n, np.nan)
    notes = []
    for i in range(n):
        if decided[i]:
            notes.append("maneuver")
        elif not hit[i]:
            notes.append("no collision predicted within the horizon")
        elif not det["t_col_s"][i] > 0.0:
            notes.append("no maneuver window: the UAVs are already within d_col")
        else:
            try:
                t2_bounds(float(det["t_col_s"][i]), DEFAULT_CONFIG)
                notes.append("no maneuver window")
            except ValueError as exc:
                notes.append("no maneuver window: " + str(exc).removeprefix("t_col_s: "))
    rows = waypoint[:, None]
    times = np.where(rows, d["knot_times_s"], np.nan)
    trajectories = None
    if waypoint.any():
        trajectories = MinSnapBatch(d["knot_times_s"][waypoint],
                                    d["coefficients"][waypoint][..., :dim],
                                    d["minsnap_residual"][waypoint])
    detection = DetectionBatch(collision=hit, t_col=np.where(hit, det["t_col_s"], np.nan),
                               t_min=det["t_min_s"].astype(np.float64),
                               d_min=det["d_min_m"].astype(np.float64))
    # The pivot t3: the waypoint rows' third knot (t_col); a bump's third knot is its peak, so
    # its pivot is the policy's (t_col where eq. 4 sees the collision, else t_min).
    pivot = np.where(hit, det["t_col_s"], det["t_min_s"]).astype(np.float64)
    t3 = np.where(waypoint, d["knot_times_s"][:, 2], np.where(bump, pivot, nan))
    b = bump[:, None]
    return DecisionBatch(
        own_positions_m=p_own, own_velocities_mps=v_own, own_is_a=d["role"] == 0,
        tie_broken=d["role_tie_broken"] == 1, detection=detection, t3_s=t3,
        strategy=np.where(decided, d["strategy"], NO_MANEUVER),
        t2_s=np.where(decided, d["t2_s"], nan), attribute=np.where(decided, d["attribute"], nan),
        times_s=times, waypoints_m=np.where(rows[..., None], d["waypoints_m"][..., :dim], np.nan),
        other_waypoints_m=np.where(rows[..., None], o["waypoints_m"][..., :dim], np.nan),
        trajectories=trajectories, notes=tuple(notes),
        bump_params=np.where(b, d["bump_params"], np.nan).astype(np.float64),
        bump_share=np.where(bump, d["bump_own_share"], np.nan).astype(np.float64),
        bump_offset_m=np.where(b, d["bump_own_offset_m"], np.nan).astype(np.float64),
        other_bump_offset_m=np.where(b, o["bump_own_offset_m"], np.nan).astype(np.float64))
