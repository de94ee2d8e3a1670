"""Minimum-snap piecewise polynomials through time-stamped waypoints (paper eqs. 22–23).

Each axis of the trajectory is ``n`` segments of 7th-degree polynomials in normalized time
``τ = (t − s_i) / h_i`` with ``h_i = s_{i+1} − s_i`` (eq. 22). The ``8n`` coefficients per axis
solve the linear system of eq. 23 as read in SPEC.md §2:

* position at both ends of every segment (2n rows),
* velocity at the first and last knot equal to ``v_start`` / ``v_end`` (2 rows),
* continuity of derivatives 1…6 at the ``n − 1`` interior knots (6n − 6 rows),
* zero acceleration and jerk at the first and last knot (4 rows).

This interpolant is the minimizer of ∫ snap² under positions at the knots, C³ continuity and those
end conditions (the Euler–Lagrange equation p⁽⁸⁾ = 0 gives degree 7; the natural conditions at
interior knots give continuity of derivatives 4…6), which the tests check against an exact QP.

Numerics. The k-th time derivative of segment i carries ``1/h_i^k``. Rows are kept in physical
units (m/s^k), which makes the right-hand side independent of the durations, and the matrix is
then equilibrated (Ruiz scaling of rows and columns, factors rounded to powers of two so the
scaling itself is exact). Unscaled, the condition number at the TRACE times with t2 = 0.1 s is
~6e15; after equilibration it is ~6e6, and position, velocity and acceleration agree with an
exact rational QP solution to ~1e-14 of their magnitude. Every solve is followed by a check of the
relative residual of the scaled system; that bounds the backward error only. Forward accuracy
degrades once durations differ by orders of magnitude far beyond TRACE's (a straight line with a
1e-5 s first segment next to 5 s ones comes out with ~2e-6 m/s² of spurious acceleration).

The assembly (:func:`system_structure`, :func:`system_matrix`, :func:`equilibrate`) is the same
algebra that :func:`minimum_snap_casadi` evaluates on CasADi expressions for the NLP graphs.

Long waypoint lists. The system is banded: ordered knot by knot (the conditions at knot m touch
only segments m − 1 and m), it has 4 sub- and 4 super-diagonals. Up to
:data:`DENSE_MAX_SEGMENTS` segments (TRACE's maneuvers have 4) the batch goes through one stacked
dense LU, as before; longer lists are solved banded (LAPACK ``gbsv`` through
``scipy.linalg.solve_banded``, partial pivoting) in O(n) time and memory, with the same Ruiz
factors and the same residual check; the two agree to ~1e-13 of the coefficients' size where
both apply. A call holds at most :data:`MAX_SEGMENTS` segments in all (batch × segments).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numba
import numpy as np

from trace_ocp.jitcache import tolerate_cache_write_errors

# The kernels compile (and write numba's cache) at their first call: a full disk must not
# turn that cache write into a traceback (trace_ocp.jitcache).
tolerate_cache_write_errors()

__all__ = [
    "BandedStructure",
    "MinSnapBatch",
    "MinSnapCasadi",
    "MinSnapConditioningError",
    "MinSnapTrajectory",
    "SystemStructure",
    "banded_structure",
    "condition_numbers",
    "equilibrate",
    "minimum_snap",
    "minimum_snap_batch",
    "minimum_snap_casadi",
    "system_matrix",
    "system_structure",
]

POLY_DEGREE = 7  # eq. 22
N_COEF = POLY_DEGREE + 1
MAX_DERIVATIVE = POLY_DEGREE  # the 8th and higher derivatives vanish identically
CONTINUOUS_DERIVATIVES = range(1, 7)  # eq. 23: derivatives 1…6 continuous at interior knots
ZERO_END_DERIVATIVES = (2, 3)  # eq. 23: acceleration and jerk zero at both ends

# Numerical settings, not physical parameters, so they live here rather than in TraceConfig.
# Relative residual ‖Mz − Rb‖∞ / (‖M‖∞‖z‖∞ + ‖Rb‖∞) above which a solve is rejected. LU with
# partial pivoting gives ~1e-16; 1e-9 only trips on a genuinely broken (near-singular) system.
RESIDUAL_TOL = 1e-9
# Sample times this far outside [times[0], times[-1]] are clamped instead of rejected, so that
# grids built as k·dt that overshoot the horizon by rounding are accepted.
TIME_TOL_S = 1e-9
# Ruiz sweeps. Condition number at t2 = 0.1 s: 6e15 unscaled, 4e8 / 8e6 / 6e6 after 1 / 2 / 3
# sweeps; more sweeps change little.
EQUILIBRATION_SWEEPS = 3
# Segment counts up to this go through the stacked dense LU (fastest for many short systems);
# longer ones are solved banded. The dense helpers (system_structure, system_matrix,
# condition_numbers) build (8n)² matrices and are refused beyond DENSE_HELPER_MAX_SEGMENTS.
DENSE_MAX_SEGMENTS = 16
DENSE_HELPER_MAX_SEGMENTS = 512
# Segments per call in all (batch × segments). The banded solve peaks at ~6 KB per segment
# (measured: 5000 segments 0.16 s and 0.14 GB in all, 1e5 segments 2.8 s and 0.65 GB), so the
# maximum stays near 1.5 GB.
MAX_SEGMENTS = 250_000
# Trajectories per stacked dense LU: bounds the (chunk, 8n, 8n) work arrays of a large batch.
DENSE_CHUNK = 1024

# FALLING[k, j] = j! / (j − k)!: d^k/dτ^k τ^j = FALLING[k, j] τ^(j−k).
FALLING = np.array([[math.perm(j, k) for j in range(N_COEF)] for k in range(N_COEF)],
                   dtype=float)


class MinSnapConditioningError(ValueError):
    """The eq. 23 solve failed: ``1/h^k`` overflowed, the matrix was singular, or the relative
    residual exceeded :data:`RESIDUAL_TOL`. A ``ValueError``: the cause is the ``times`` given."""


# ---------------------------------------------------------------------------------------------
# System assembly (shared by the numpy and CasADi paths)
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class SystemStructure:
    """The duration-independent part of the eq. 23 system for ``n`` segments.

    Unknown ``8 i + j`` is coefficient ``α_ij`` of segment ``i`` (normalized time, eq. 22).
    Entry ``(r, c)`` of the system matrix is ``coeff[r, c] · h_{col_segment[c]}^(−row_order[r])``:
    every row is one derivative order ``k`` in physical units, so the duration enters only as
    ``1/h^k``. The right-hand side is ``rhs_map @ [w_0 … w_n, v_start, v_end]`` (rows × dim), with
    no duration in it.
    """

    n_segments: int
    coeff: np.ndarray  # (8n, 8n)
    row_order: np.ndarray  # (8n,) derivative order of each row
    col_segment: np.ndarray  # (8n,) segment of each unknown
    rhs_map: np.ndarray  # (8n, n + 3)
    # The structural nonzeros in row-major order, and the permutation to column-major order,
    # for the fast batched assembly and equilibration (~156 of 1024 entries at n = 4).
    nz_rows: np.ndarray
    nz_cols: np.ndarray
    nz_row_starts: np.ndarray
    nz_col_perm: np.ndarray
    nz_col_starts: np.ndarray

    @property
    def size(self) -> int:
        return N_COEF * self.n_segments

    def nonzero_values(self, durations_s: np.ndarray) -> np.ndarray:
        """Values ``(…, nnz)`` of the structural nonzeros for durations ``(…, n)``."""
        h = np.asarray(durations_s, dtype=float)
        with np.errstate(over="ignore", divide="ignore"):
            inv_pow = (1.0 / h)[..., None] ** np.arange(N_COEF)  # (…, n, 8): h_i^(−k)
        return (self.coeff[self.nz_rows, self.nz_cols]
                * inv_pow[..., self.col_segment[self.nz_cols], self.row_order[self.nz_rows]])

    def densify(self, values: np.ndarray) -> np.ndarray:
        """Dense ``(…, 8n, 8n)`` matrices from nonzero values ``(…, nnz)``."""
        a = np.zeros((*values.shape[:-1], self.size, self.size))
        a[..., self.nz_rows, self.nz_cols] = values
        return a


@lru_cache(maxsize=32)
def system_structure(n_segments: int) -> SystemStructure:
    """Row/column structure of the eq. 23 system for ``n_segments`` segments (cached)."""
    n = int(n_segments)
    if n < 1:
        raise ValueError(f"n_segments: must be >= 1, got {n_segments!r}")
    if n > DENSE_HELPER_MAX_SEGMENTS:
        raise ValueError(f"n_segments: the dense eq. 23 system is built for at most "
                         f"{DENSE_HELPER_MAX_SEGMENTS} segments, got {n} (minimum_snap solves "
                         "longer lists banded)")
    size = N_COEF * n
    coeff = np.zeros((size, size))
    row_order = np.zeros(size, dtype=np.int64)
    rhs_map = np.zeros((size, n + 3))
    at_start = np.diag(np.diag(FALLING))  # τ = 0: only τ^k survives the k-th derivative
    at_end = FALLING  # τ = 1: every power is 1
    row = 0

    def put(order: int, entries: list[tuple[int, np.ndarray]], source: int | None) -> None:
        nonlocal row
        for seg, values in entries:
            coeff[row, N_COEF * seg:N_COEF * (seg + 1)] += values
        row_order[row] = order
        if source is not None:
            rhs_map[row, source] = 1.0
        row += 1

    for i in range(n):  # position at the start of every segment
        put(0, [(i, at_start[0])], i)
    for i in range(n):  # position at the end of every segment
        put(0, [(i, at_end[0])], i + 1)
    put(1, [(0, at_start[1])], n + 1)  # velocity at the first knot
    put(1, [(n - 1, at_end[1])], n + 2)  # velocity at the last knot
    for m in range(1, n):  # continuity at interior knot m (end of m − 1, start of m)
        for k in CONTINUOUS_DERIVATIVES:
            put(k, [(m - 1, at_end[k]), (m, -at_start[k])], None)
    for k in ZERO_END_DERIVATIVES:
        put(k, [(0, at_start[k])], None)
        put(k, [(n - 1, at_end[k])], None)
    assert row == size, "eq. 23 must give exactly 8n conditions"
    for arr in (coeff, row_order, rhs_map):
        arr.setflags(write=False)
    col_segment = np.repeat(np.arange(n), N_COEF)
    nz_rows, nz_cols = np.nonzero(coeff)
    nz_col_perm = np.lexsort((nz_rows, nz_cols))
    nz_row_starts = np.searchsorted(nz_rows, np.arange(size))
    nz_col_starts = np.searchsorted(nz_cols[nz_col_perm], np.arange(size))
    extra = (col_segment, nz_rows, nz_cols, nz_row_starts, nz_col_perm, nz_col_starts)
    for arr in extra:
        arr.setflags(write=False)
    return SystemStructure(n, coeff, row_order, col_segment, rhs_map, *extra[1:])


@dataclass(frozen=True)
class BandedStructure:
    """The eq. 23 system of ``n`` segments in banded row order, as structural nonzeros only.

    Rows go knot by knot: knot 0 (position, velocity, acceleration, jerk at the start of segment
    0), then per interior knot m the end position of segment m − 1, the continuity of
    derivatives 1…6 and the start position of segment m, then the last knot (end position,
    velocity, acceleration, jerk). Unknowns keep the order ``8 i + j`` of
    :class:`SystemStructure`, so the matrix has :data:`BANDED_LOWER` sub- and
    :data:`BANDED_UPPER` super-diagonals. Entry ``k`` is ``coeff[k] · h_{segment(cols[k])}^(−
    row_order[rows[k]])``; row ``r``'s right-hand side is ``data[source[r]]`` (zero where
    ``source[r] < 0``) with ``data = [w_0 … w_n, v_start, v_end]``. Everything is O(n).
    """

    n_segments: int
    rows: np.ndarray  # (nnz,) sorted, each row at least once
    cols: np.ndarray  # (nnz,)
    coeff: np.ndarray  # (nnz,)
    row_order: np.ndarray  # (8n,)
    source: np.ndarray  # (8n,)
    row_starts: np.ndarray  # (8n,) first nonzero of each row
    col_perm: np.ndarray  # nonzeros in column-major order
    col_starts: np.ndarray  # (8n,) first nonzero of each column in that order

    @property
    def size(self) -> int:
        return N_COEF * self.n_segments

    def nonzero_values(self, durations_s: np.ndarray) -> np.ndarray:
        """Values ``(…, nnz)`` of the nonzeros for durations ``(…, n)``."""
        h = np.asarray(durations_s, dtype=float)
        with np.errstate(over="ignore", divide="ignore"):
            inv_pow = (1.0 / h)[..., None] ** np.arange(N_COEF)
        return self.coeff * inv_pow[..., self.cols // N_COEF, self.row_order[self.rows]]


BANDED_LOWER = 4
BANDED_UPPER = 4


def _banded_block(conditions: list[tuple[int, list[tuple[int, np.ndarray]], int]],
                  ) -> tuple[np.ndarray, ...]:
    """(rows, cols, coeff) relative to the block, per-row order and source, of a list of
    conditions ``(order, [(segment offset, coefficients of that segment)], source)``."""
    rows, cols, coeff, order, source = [], [], [], [], []
    for r, (k, entries, src) in enumerate(conditions):
        for seg, values in entries:
            for j in np.flatnonzero(values):
                rows.append(r)
                cols.append(N_COEF * seg + int(j))
                coeff.append(float(values[j]))
        order.append(k)
        source.append(src)
    return tuple(np.array(x) for x in (rows, cols, coeff, order, source))


@lru_cache(maxsize=8)
def banded_structure(n_segments: int) -> BandedStructure:
    """:class:`BandedStructure` of ``n_segments`` segments (cached), built in O(n)."""
    n = int(n_segments)
    if n < 1:
        raise ValueError(f"n_segments: must be >= 1, got {n_segments!r}")
    at_start = np.diag(np.diag(FALLING))
    at_end = FALLING
    first = [(0, [(0, at_start[0])], 0), (1, [(0, at_start[1])], n + 1),
             *[(k, [(0, at_start[k])], -1) for k in ZERO_END_DERIVATIVES]]
    # Interior knot m (1 … n − 1), segments m − 1 (offset 0) and m (offset 1); sources are
    # relative to m (the waypoint index), fixed up below.
    interior = [(0, [(0, at_end[0])], 0),
                *[(k, [(0, at_end[k]), (1, -at_start[k])], -1)
                  for k in CONTINUOUS_DERIVATIVES],
                (0, [(1, at_start[0])], 0)]
    last = [(0, [(0, at_end[0])], n), (1, [(0, at_end[1])], n + 2),
            *[(k, [(0, at_end[k])], -1) for k in ZERO_END_DERIVATIVES]]
    blocks = []
    row0 = 0
    for conditions, knots in ((first, [0]), (interior, range(1, n)), (last, [n - 1])):
        r, c, v, order, src = _banded_block(conditions)
        m = np.asarray(knots, dtype=np.int64)
        if m.size == 0:
            continue
        base_seg = m - 1 if conditions is interior else m
        n_rows = order.size
        row_off = row0 + n_rows * np.arange(m.size)
        blocks.append((
            (row_off[:, None] + r[None, :]).ravel(),
            (N_COEF * base_seg[:, None] + c[None, :]).ravel(),
            np.tile(v, m.size),
            np.tile(order, m.size),
            np.where(src[None, :] < 0, -1,
                     src[None, :] + (m[:, None] if conditions is interior else 0)).ravel()))
        row0 += n_rows * m.size
    rows, cols, coeff, order, source = (np.concatenate([b[i] for b in blocks])
                                        for i in range(5))
    size = N_COEF * n
    assert row0 == size, "eq. 23 must give exactly 8n conditions"
    assert (rows - cols).max() <= BANDED_LOWER and (cols - rows).max() <= BANDED_UPPER
    perm = np.lexsort((cols, rows))
    rows, cols, coeff = rows[perm], cols[perm], coeff[perm]
    col_perm = np.lexsort((rows, cols))
    arrays = (rows, cols, coeff, order.astype(np.int64), source.astype(np.int64),
              np.searchsorted(rows, np.arange(size)), col_perm,
              np.searchsorted(cols[col_perm], np.arange(size)))
    for arr in arrays:
        arr.setflags(write=False)
    return BandedStructure(n, *arrays)


def system_matrix(durations_s: np.ndarray) -> np.ndarray:
    """Unscaled eq. 23 matrix, rows in physical units: durations ``(…, n)`` → ``(…, 8n, 8n)``."""
    h = np.asarray(durations_s, dtype=float)
    st = system_structure(h.shape[-1])
    return st.densify(st.nonzero_values(h))


def _pow2_inv_sqrt(x: np.ndarray) -> np.ndarray:
    """A power of two within a factor 2 of ``1/sqrt(x)``, so that scaling by it is exact.

    With ``x = f·2^e``, ``f ∈ [½, 1)``: ``2^(−⌊e/2⌋)``. (The CasADi path computes the same
    ``e`` as ``⌊log2 x⌋ + 1``.)
    """
    _, e = np.frexp(x)
    return np.ldexp(1.0, -(e // 2))


def equilibrate(matrix: np.ndarray, sweeps: int = EQUILIBRATION_SWEEPS
                ) -> tuple[np.ndarray, np.ndarray]:
    """Ruiz row/column scaling ``(r, c)``: ``diag(r) A diag(c)`` has rows/columns of max-norm ~1.

    Works on stacks ``(…, N, N)``; factors are powers of two. No row or column of the eq. 23
    matrix is zero, so every factor is finite.
    """
    s = np.abs(np.asarray(matrix, dtype=float))
    r = np.ones(s.shape[:-1])
    c = np.ones(s.shape[:-2] + s.shape[-1:])
    for _ in range(sweeps):
        fr = _pow2_inv_sqrt(s.max(axis=-1))
        s *= fr[..., :, None]
        r *= fr
        fc = _pow2_inv_sqrt(s.max(axis=-2))
        s *= fc[..., None, :]
        c *= fc
    return r, c


def _equilibrate_nonzeros(st: SystemStructure | BandedStructure, values: np.ndarray,
                          sweeps: int = EQUILIBRATION_SWEEPS, *, rows: np.ndarray | None = None,
                          cols: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """:func:`equilibrate` on the nonzero values ``(B, nnz)``; same factors, less work.

    ``rows`` / ``cols`` are the nonzeros' indices when ``st`` is a :class:`BandedStructure`
    (its row starts and column permutation are then ``row_starts`` / ``col_perm``)."""
    if isinstance(st, BandedStructure):
        row_starts, col_perm, col_starts = st.row_starts, st.col_perm, st.col_starts
    else:
        rows, cols = st.nz_rows, st.nz_cols
        row_starts, col_perm, col_starts = st.nz_row_starts, st.nz_col_perm, st.nz_col_starts
    s = np.abs(values)
    r = np.ones((values.shape[0], st.size))
    c = np.ones((values.shape[0], st.size))
    for _ in range(sweeps):
        fr = _pow2_inv_sqrt(np.maximum.reduceat(s, row_starts, axis=1))
        s *= fr[:, rows]
        r *= fr
        fc = _pow2_inv_sqrt(np.maximum.reduceat(s[:, col_perm], col_starts, axis=1))
        s *= fc[:, cols]
        c *= fc
    return r, c


def condition_numbers(times_s: np.ndarray) -> tuple[float, float]:
    """2-norm condition number of the eq. 23 matrix for knots ``times_s``: (unscaled, scaled)."""
    t = _check_times(times_s, "times", batched=False)
    a = system_matrix(np.diff(t))
    r, c = equilibrate(a)
    return float(np.linalg.cond(a)), float(np.linalg.cond(r[:, None] * a * c[None, :]))


# ---------------------------------------------------------------------------------------------
# Input checks
# ---------------------------------------------------------------------------------------------

def _as_float_array(value: Any, name: str) -> np.ndarray:
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: must be a numeric array ({exc})") from None
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: must be finite (no NaN or inf)")
    return arr


def _check_times(value: Any, name: str, *, batched: bool) -> np.ndarray:
    t = _as_float_array(value, name)
    want = 2 if batched else 1
    if t.ndim != want:
        shape = "(B, n + 1)" if batched else "(n + 1,)"
        raise ValueError(f"{name}: must have shape {shape}, got {t.shape}")
    if t.shape[-1] < 2:
        raise ValueError(f"{name}: needs at least 2 knots (n >= 1 segment), got {t.shape[-1]}")
    if batched and t.shape[0] < 1:
        raise ValueError(f"{name}: batch must not be empty")
    if not np.all(np.diff(t, axis=-1) > 0):
        raise ValueError(f"{name}: must be strictly increasing")
    return t


def _check_inputs(times: Any, waypoints: Any, v_start: Any, v_end: Any, *, batched: bool
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    t = _check_times(times, "times", batched=batched)
    total = (t.shape[-1] - 1) * (t.shape[0] if batched else 1)
    if total > MAX_SEGMENTS:
        raise ValueError(f"times: {total} segments in one call; at most {MAX_SEGMENTS} "
                         "(batch x segments) are served")
    w = _as_float_array(waypoints, "waypoints")
    lead = t.shape[:-1]
    if w.ndim != t.ndim + 1 or w.shape[:-1] != t.shape or w.shape[-1] < 1:
        want = "(B, n + 1, dim)" if batched else "(n + 1, dim)"
        raise ValueError(f"waypoints: must have shape {want} matching times {t.shape}, "
                         f"got {w.shape}")
    dim = w.shape[-1]
    vs = _as_float_array(v_start, "v_start")
    ve = _as_float_array(v_end, "v_end")
    for name, v in (("v_start", vs), ("v_end", ve)):
        if v.shape != (*lead, dim):
            raise ValueError(f"{name}: must have shape {(*lead, dim)}, got {v.shape}")
    return t, w, vs, ve


def _check_derivative(derivative: Any) -> int:
    if isinstance(derivative, bool) or not isinstance(derivative, (int, np.integer)):
        raise ValueError(f"derivative: must be an integer 0…{MAX_DERIVATIVE}, got {derivative!r}")
    if not 0 <= derivative <= MAX_DERIVATIVE:
        raise ValueError(f"derivative: must be in 0…{MAX_DERIVATIVE}, got {derivative}")
    return int(derivative)


def _check_sample_times(t: Any, knots: np.ndarray) -> np.ndarray:
    """1-D sample times, clamped into every trajectory's span (``knots`` is (B, n + 1))."""
    ts = _as_float_array(t, "t")
    if ts.ndim == 0:
        ts = ts[None]
    if ts.ndim != 1:
        raise ValueError(f"t: must be a scalar or 1-D array, got shape {ts.shape}")
    lo, hi = knots[:, 0].max(), knots[:, -1].min()
    if ts.size and (ts.min() < lo - TIME_TOL_S or ts.max() > hi + TIME_TOL_S):
        raise ValueError(f"t: must lie in [{lo}, {hi}] (the trajectory span), "
                         f"got [{ts.min()}, {ts.max()}]")
    return np.clip(ts, lo, hi)


# ---------------------------------------------------------------------------------------------
# Solve and evaluate
# ---------------------------------------------------------------------------------------------

def _solve(t: np.ndarray, w: np.ndarray, vs: np.ndarray, ve: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients (B, n, 8, dim) and relative residuals (B,) for checked batched inputs:
    stacked dense LU up to :data:`DENSE_MAX_SEGMENTS` segments (in chunks of
    :data:`DENSE_CHUNK` trajectories), banded beyond."""
    n_batch, n_knots, _ = w.shape
    n = n_knots - 1
    if n > DENSE_MAX_SEGMENTS:
        parts = [_solve_banded(t[b], w[b], vs[b], ve[b], b) for b in range(n_batch)]
    else:
        parts = [_solve_dense(t[lo:lo + DENSE_CHUNK], w[lo:lo + DENSE_CHUNK],
                              vs[lo:lo + DENSE_CHUNK], ve[lo:lo + DENSE_CHUNK], lo)
                 for lo in range(0, n_batch, DENSE_CHUNK)]
    if len(parts) == 1:
        return parts[0]
    return (np.concatenate([a for a, _ in parts]), np.concatenate([r for _, r in parts]))


def _residual_error(rel: float, index: int, t: np.ndarray) -> MinSnapConditioningError:
    durations = np.diff(t)
    shown = durations.tolist() if durations.size <= 8 else (
        f"{durations.size} durations in [{durations.min():.6g}, {durations.max():.6g}] s")
    return MinSnapConditioningError(
        f"times: relative residual {rel:.3e} of trajectory {index} exceeds {RESIDUAL_TOL:g} "
        f"(durations {shown})")


def _solve_banded(t: np.ndarray, w: np.ndarray, vs: np.ndarray, ve: np.ndarray, index: int
                  ) -> tuple[np.ndarray, np.ndarray]:
    """One long trajectory: (1, n, 8, dim) coefficients and (1,) residual, banded solve."""
    from scipy.linalg import LinAlgError, solve_banded

    n = t.size - 1
    dim = w.shape[-1]
    bs = banded_structure(n)
    values = bs.nonzero_values(np.diff(t))[None]  # (1, nnz)
    if not np.all(np.isfinite(values)):
        raise MinSnapConditioningError("times: segment durations too short for float64 "
                                       "(1/h^6 overflows)")
    r, c = _equilibrate_nonzeros(bs, values, rows=bs.rows, cols=bs.cols)
    r, c, values = r[0], c[0], values[0]
    scaled = values * r[bs.rows] * c[bs.cols]
    data = np.concatenate([w, vs[None], ve[None]], axis=0)  # (n + 3, dim)
    rb = np.where(bs.source[:, None] >= 0, data[np.maximum(bs.source, 0)], 0.0) * r[:, None]
    ab = np.zeros((BANDED_LOWER + BANDED_UPPER + 1, bs.size))
    ab[BANDED_UPPER + bs.rows - bs.cols, bs.cols] = scaled
    try:
        with np.errstate(all="ignore"):
            z = solve_banded((BANDED_LOWER, BANDED_UPPER), ab, rb, check_finite=False)
    except (LinAlgError, ValueError) as exc:
        raise MinSnapConditioningError(f"times: eq. 23 system is singular ({exc})") from None
    with np.errstate(all="ignore"):
        mz = np.add.reduceat(scaled[:, None] * z[bs.cols], bs.row_starts, axis=0)
        resid = np.abs(mz - rb).max()
        m_norm = np.add.reduceat(np.abs(scaled), bs.row_starts).max()
        scale = m_norm * np.abs(z).max() + np.abs(rb).max()
        rel = resid / scale if scale > 0 else resid
    if not rel <= RESIDUAL_TOL:
        raise _residual_error(float(rel), index, t)
    alpha = (c[:, None] * z).reshape(1, n, N_COEF, dim)
    return alpha, np.array([rel])


def _solve_dense(t: np.ndarray, w: np.ndarray, vs: np.ndarray, ve: np.ndarray, offset: int
                 ) -> tuple[np.ndarray, np.ndarray]:
    """A chunk of short trajectories through one stacked dense LU (``offset``: the chunk's
    first trajectory, for the error message)."""
    n_batch, n_knots, dim = w.shape
    n = n_knots - 1
    st = system_structure(n)
    values = st.nonzero_values(np.diff(t, axis=-1))  # (B, nnz)
    if not np.all(np.isfinite(values)):
        raise MinSnapConditioningError("times: segment durations too short for float64 "
                                       "(1/h^6 overflows)")
    data = np.concatenate([w, vs[:, None, :], ve[:, None, :]], axis=1)  # (B, n + 3, dim)
    r, c = _equilibrate_nonzeros(st, values)
    scaled = values * r[:, st.nz_rows] * c[:, st.nz_cols]
    m = st.densify(scaled)
    rb = r[:, :, None] * (st.rhs_map @ data)
    try:
        z = np.linalg.solve(m, rb)
    except np.linalg.LinAlgError as exc:
        raise MinSnapConditioningError(f"times: eq. 23 system is singular ({exc})") from None
    resid = np.abs(m @ z - rb).max(axis=(-2, -1))
    m_norm = np.add.reduceat(np.abs(scaled), st.nz_row_starts, axis=1).max(axis=-1)
    scale = (m_norm * np.abs(z).max(axis=(-2, -1))
             + np.abs(rb).max(axis=(-2, -1)))
    rel = resid / np.where(scale > 0, scale, 1.0)
    bad = ~(rel <= RESIDUAL_TOL)
    if np.any(bad):
        i = int(np.flatnonzero(bad)[0])
        raise _residual_error(float(rel[i]), offset + i, t[i])
    alpha = (c[:, :, None] * z).reshape(n_batch, n, N_COEF, dim)
    return alpha, rel


@numba.njit(cache=True)
def _evaluate_kernel(knots: np.ndarray, coefficients: np.ndarray, ts: np.ndarray,
                     derivatives: np.ndarray, falling: np.ndarray,
                     out: np.ndarray) -> None:  # pragma: no cover - compiled
    n_batch, n, n_coef, dim = coefficients.shape
    for b in range(n_batch):
        for q in range(ts.size):
            t = ts[q]
            # A sample on an interior knot belongs to the segment that starts there: the last
            # segment i with knots[i] <= t (binary search, O(log n) for long lists).
            i = 0
            hi = n - 1
            while i < hi:
                mid = (i + hi + 1) // 2
                if t >= knots[b, mid]:
                    i = mid
                else:
                    hi = mid - 1
            inv_h = 1.0 / (knots[b, i + 1] - knots[b, i])
            tau = (t - knots[b, i]) * inv_h
            for slot in range(derivatives.size):
                k = derivatives[slot]
                scale = 1.0  # d^k/dt^k = h^(−k) d^k/dτ^k
                for _ in range(k):
                    scale *= inv_h
                for d in range(dim):
                    # Horner in τ on the k-th derivative's coefficients FALLING[k, j] α_j.
                    acc = falling[k, n_coef - 1] * coefficients[b, i, n_coef - 1, d]
                    for j in range(n_coef - 2, k - 1, -1):
                        acc = acc * tau + falling[k, j] * coefficients[b, i, j, d]
                    out[slot, b, q, d] = acc * scale


def _evaluate(knots: np.ndarray, coefficients: np.ndarray, ts: np.ndarray,
              derivatives: tuple[int, ...]) -> np.ndarray:
    """Derivatives ``(len(derivatives), B, T, dim)`` at clamped sample times ``ts``."""
    out = np.empty((len(derivatives), coefficients.shape[0], ts.size, coefficients.shape[-1]))
    _evaluate_kernel(np.ascontiguousarray(knots), np.ascontiguousarray(coefficients),
                     np.ascontiguousarray(ts), np.array(derivatives, dtype=np.int64), FALLING,
                     out)
    return out


def _check_derivatives(derivatives: Any) -> tuple[int, ...]:
    try:
        items = tuple(derivatives)
    except TypeError:
        raise ValueError(f"derivatives: must be a sequence of integers, got {derivatives!r}"
                         ) from None
    if not items:
        raise ValueError("derivatives: must not be empty")
    return tuple(_check_derivative(k) for k in items)


class MinSnapTrajectory:
    """One minimum-snap trajectory (eq. 22): ``n`` segments, ``dim`` axes.

    ``coefficients[i, j, d]`` is ``α_ij`` of axis ``d`` in normalized time of segment ``i``.
    """

    def __init__(self, times: np.ndarray, coefficients: np.ndarray, residual: float) -> None:
        self.times = np.array(times, dtype=float)
        self.coefficients = np.array(coefficients, dtype=float)
        self.residual = float(residual)
        self.times.setflags(write=False)
        self.coefficients.setflags(write=False)

    @property
    def dim(self) -> int:
        return self.coefficients.shape[-1]

    @property
    def n_segments(self) -> int:
        return self.coefficients.shape[0]

    def __call__(self, t: Any, derivative: int = 0) -> np.ndarray:
        """The ``derivative``-th time derivative at ``t`` (scalar or 1-D) → ``(len(t), dim)``."""
        k = _check_derivative(derivative)
        ts = _check_sample_times(t, self.times[None])
        return _evaluate(self.times[None], self.coefficients[None], ts, (k,))[0, 0]

    def evaluate(self, t: Any, derivatives: Any = (0, 1, 2)) -> np.ndarray:
        """Several derivatives at once → ``(len(derivatives), len(t), dim)``."""
        ks = _check_derivatives(derivatives)
        ts = _check_sample_times(t, self.times[None])
        return _evaluate(self.times[None], self.coefficients[None], ts, ks)[:, 0]

    def __repr__(self) -> str:
        return (f"MinSnapTrajectory(n_segments={self.n_segments}, dim={self.dim}, "
                f"span=[{self.times[0]}, {self.times[-1]}])")


class MinSnapBatch:
    """``B`` minimum-snap trajectories with the same segment count and dimension.

    ``times`` is ``(B, n + 1)`` (each row its own knots), ``coefficients`` ``(B, n, 8, dim)``,
    ``residuals`` ``(B,)`` the relative residuals of the scaled solves.
    """

    def __init__(self, times: np.ndarray, coefficients: np.ndarray,
                 residuals: np.ndarray) -> None:
        self.times = np.array(times, dtype=float)
        self.coefficients = np.array(coefficients, dtype=float)
        self.residuals = np.array(residuals, dtype=float)
        for arr in (self.times, self.coefficients, self.residuals):
            arr.setflags(write=False)

    @property
    def dim(self) -> int:
        return self.coefficients.shape[-1]

    @property
    def n_segments(self) -> int:
        return self.coefficients.shape[1]

    @property
    def batch_size(self) -> int:
        return self.coefficients.shape[0]

    def __len__(self) -> int:
        return self.batch_size

    def __getitem__(self, index: int) -> MinSnapTrajectory:
        if isinstance(index, bool) or not isinstance(index, (int, np.integer)):
            raise ValueError(f"index: must be an integer, got {index!r}")
        if not -self.batch_size <= index < self.batch_size:
            raise IndexError(f"index: {index} out of range for batch of {self.batch_size}")
        return MinSnapTrajectory(self.times[index], self.coefficients[index],
                                 self.residuals[index])

    def __call__(self, t: Any, derivative: int = 0) -> np.ndarray:
        """The ``derivative``-th time derivative at ``t`` (1-D) → ``(B, len(t), dim)``."""
        k = _check_derivative(derivative)
        ts = _check_sample_times(t, self.times)
        return _evaluate(self.times, self.coefficients, ts, (k,))[0]

    def evaluate(self, t: Any, derivatives: Any = (0, 1, 2)) -> np.ndarray:
        """Several derivatives at once (one segment lookup) → ``(len(derivatives), B, T, dim)``."""
        ks = _check_derivatives(derivatives)
        ts = _check_sample_times(t, self.times)
        return _evaluate(self.times, self.coefficients, ts, ks)

    def __repr__(self) -> str:
        return (f"MinSnapBatch(batch_size={self.batch_size}, n_segments={self.n_segments}, "
                f"dim={self.dim})")


def minimum_snap(times: Any, waypoints: Any, v_start: Any, v_end: Any) -> MinSnapTrajectory:
    """Minimum-snap trajectory through ``waypoints`` (n + 1, dim) at ``times`` (n + 1,).

    Eqs. 22–23: end velocities ``v_start`` / ``v_end`` (dim,), zero end acceleration and jerk,
    C⁶ at interior knots. Raises ``ValueError`` naming the bad argument, and
    :class:`MinSnapConditioningError` (a ``ValueError``) if the solve fails its residual check.
    """
    t, w, vs, ve = _check_inputs(times, waypoints, v_start, v_end, batched=False)
    alpha, rel = _solve(t[None], w[None], vs[None], ve[None])
    return MinSnapTrajectory(t, alpha[0], rel[0])


def minimum_snap_batch(times: Any, waypoints: Any, v_start: Any, v_end: Any) -> MinSnapBatch:
    """``B`` minimum-snap trajectories solved at once (eqs. 22–23).

    ``times`` (B, n + 1), ``waypoints`` (B, n + 1, dim), ``v_start`` / ``v_end`` (B, dim). All axes
    of a trajectory share one equilibrated matrix; the B systems go through one stacked LU.
    """
    t, w, vs, ve = _check_inputs(times, waypoints, v_start, v_end, batched=True)
    alpha, rel = _solve(t, w, vs, ve)
    return MinSnapBatch(t, alpha, rel)


# ---------------------------------------------------------------------------------------------
# CasADi
# ---------------------------------------------------------------------------------------------

@dataclass(frozen=True)
class MinSnapCasadi:
    """CasADi expressions of a minimum-snap solve.

    ``coefficients[i]`` is the (8, dim) matrix of ``α_ij`` of segment ``i``; ``residual`` the
    relative residual of the scaled system (the same quantity :func:`minimum_snap` checks), to be
    evaluated or bounded by the caller.
    """

    coefficients: list[Any]
    residual: Any


def minimum_snap_casadi(times: Any, waypoints: Any, v_start: Any, v_end: Any, *,
                        linear_solver: str = "lapacklu") -> MinSnapCasadi:
    """The eq. 23 solve as CasADi MX expressions of symbolic ``times`` / ``waypoints`` / velocities.

    ``times`` is an (n + 1)-vector, ``waypoints`` (n + 1) × dim, ``v_start`` / ``v_end`` dim-vectors
    (MX or numbers). The matrix is assembled from :func:`system_structure` exactly as in the numpy
    path and equilibrated with power-of-two Ruiz factors (piecewise constant in the inputs, so the
    derivatives of the coefficients are those of the unscaled solve). The solve is
    ``casadi.solve(M, b, linear_solver)``: a numeric pivoted factorization at evaluation time,
    differentiable by CasADi. SX inputs are refused: CasADi's symbolic QR (the only SX solve) has
    no pivoting and was measured to lose 5e-4 in the coefficients at t2 = 0.1 s even after
    scaling.
    """
    import casadi as ca

    if any(isinstance(x, ca.SX) for x in (times, waypoints, v_start, v_end)):
        raise ValueError("times: SX inputs are not supported (symbolic QR is inaccurate here); "
                         "pass MX symbols")
    sym = ca.MX
    t = sym(times)
    w = sym(waypoints)
    vs = sym(v_start)
    ve = sym(v_end)
    if t.size2() != 1:
        t = t.T
    n = t.size1() - 1
    if n < 1:
        raise ValueError(f"times: needs at least 2 knots, got {t.size1()}")
    if w.size1() != n + 1:
        raise ValueError(f"waypoints: must be (n + 1) x dim = {n + 1} x dim, got {w.shape}")
    dim = w.size2()
    vs = vs if vs.size2() == dim else vs.T
    ve = ve if ve.size2() == dim else ve.T
    for name, v in (("v_start", vs), ("v_end", ve)):
        if v.shape != (1, dim):
            raise ValueError(f"{name}: must have {dim} elements, got {v.shape}")
    st = system_structure(n)
    h_inv = [1 / (t[i + 1] - t[i]) for i in range(n)]
    rows, cols = np.nonzero(st.coeff)
    a = sym.zeros(st.size, st.size)
    for r_i, c_i in zip(rows.tolist(), cols.tolist(), strict=True):
        k = int(st.row_order[r_i])
        value = float(st.coeff[r_i, c_i])
        a[r_i, c_i] = value * h_inv[int(st.col_segment[c_i])] ** k if k else value
    rhs = ca.mtimes(ca.DM(st.rhs_map), ca.vertcat(w, vs, ve))

    def pow2_inv_sqrt(x: Any) -> Any:
        # As _pow2_inv_sqrt: 2^(−⌊e/2⌋) with e = ⌊log2 x⌋ + 1. Rounding in log can move e by
        # one at exact powers of two; the factor is then off by 2, which only changes rounding.
        e = ca.floor(ca.log(x) / math.log(2.0)) + 1
        return 2 ** (-ca.floor(e / 2))

    abs_a = ca.fabs(a)
    r = sym.ones(st.size, 1)
    c = sym.ones(st.size, 1)
    for _ in range(EQUILIBRATION_SWEEPS):
        scaled = ca.diag(r) @ abs_a @ ca.diag(c)
        r = r * ca.vertcat(*[pow2_inv_sqrt(ca.mmax(scaled[i, :])) for i in range(st.size)])
        scaled = ca.diag(r) @ abs_a @ ca.diag(c)
        c = c * ca.vertcat(*[pow2_inv_sqrt(ca.mmax(scaled[:, j])) for j in range(st.size)])
    m = ca.diag(r) @ a @ ca.diag(c)
    rb = ca.diag(r) @ rhs
    z = ca.solve(m, rb, linear_solver)
    alpha = ca.diag(c) @ z
    resid = ca.mmax(ca.fabs(m @ z - rb))
    row_sums = ca.vertcat(*[ca.sum2(ca.fabs(m[i, :])) for i in range(st.size)])
    scale = ca.mmax(row_sums) * ca.mmax(ca.fabs(z)) + ca.mmax(ca.fabs(rb))
    coefficients = [alpha[N_COEF * i:N_COEF * (i + 1), :] for i in range(n)]
    return MinSnapCasadi(coefficients, resid / scale)
