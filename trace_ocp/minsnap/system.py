"""The eq. 23 system of minimum snap (paper eqs. 22–23): its duration-independent structure,
its matrix in physical-unit rows, and the power-of-two Ruiz equilibration.

This is the algebra shared by the numeric solve (:mod:`trace_ocp.minsnap.numeric`) and the
symbolic one (:mod:`trace_ocp.minsnap.symbolic`); numpy only. The package docstring
(:mod:`trace_ocp.minsnap`) states the conditions and the numerics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np

POLY_DEGREE = 7  # eq. 22
N_COEF = POLY_DEGREE + 1
MAX_DERIVATIVE = POLY_DEGREE  # the 8th and higher derivatives vanish identically
CONTINUOUS_DERIVATIVES = range(1, 7)  # eq. 23: derivatives 1…6 continuous at interior knots
ZERO_END_DERIVATIVES = (2, 3)  # eq. 23: acceleration and jerk zero at both ends

# Ruiz sweeps. Condition number at t2 = 0.1 s: 6e15 unscaled, 4e8 / 8e6 / 6e6 after 1 / 2 / 3
# sweeps; more sweeps change little.
EQUILIBRATION_SWEEPS = 3
# The dense helpers (system_structure, system_matrix, condition_numbers) build (8n)² matrices
# and are refused beyond DENSE_HELPER_MAX_SEGMENTS.
DENSE_HELPER_MAX_SEGMENTS = 512

# FALLING[k, j] = j! / (j − k)!: d^k/dτ^k τ^j = FALLING[k, j] τ^(j−k).
FALLING = np.array([[math.perm(j, k) for j in range(N_COEF)] for k in range(N_COEF)],
                   dtype=float)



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

