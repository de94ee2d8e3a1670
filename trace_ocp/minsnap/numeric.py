"""The numeric minimum-snap solve and its trajectories (paper eqs. 22–23).

Checked inputs → the eq. 23 system (:mod:`trace_ocp.minsnap.system`) equilibrated and solved,
stacked dense LU for short lists and banded (LAPACK ``gbsv``) for long ones, each followed by a
relative-residual check → :class:`MinSnapTrajectory` / :class:`MinSnapBatch`, evaluated by a
compiled Horner kernel. The package docstring (:mod:`trace_ocp.minsnap`) states the numerics.
"""

from __future__ import annotations

from typing import Any

import numba
import numpy as np

from trace_ocp.jitcache import tolerate_cache_write_errors
from trace_ocp.minsnap.system import (
    BANDED_LOWER,
    BANDED_UPPER,
    FALLING,
    MAX_DERIVATIVE,
    N_COEF,
    _equilibrate_nonzeros,
    banded_structure,
    equilibrate,
    system_matrix,
    system_structure,
)

# The kernels compile (and write numba's cache) at their first call: a full disk must not
# turn that cache write into a traceback (trace_ocp.jitcache).
tolerate_cache_write_errors()

# Numerical settings, not physical parameters, so they live here rather than in TraceConfig.
# Relative residual ‖Mz − Rb‖∞ / (‖M‖∞‖z‖∞ + ‖Rb‖∞) above which a solve is rejected. LU with
# partial pivoting gives ~1e-16; 1e-9 only trips on a genuinely broken (near-singular) system.
RESIDUAL_TOL = 1e-9
# Sample times this far outside [times[0], times[-1]] are clamped instead of rejected, so that
# grids built as k·dt that overshoot the horizon by rounding are accepted.
TIME_TOL_S = 1e-9
# Segment counts up to this go through the stacked dense LU (fastest for many short systems);
# longer ones are solved banded.
DENSE_MAX_SEGMENTS = 16
# Segments per call in all (batch × segments). The banded solve peaks at ~6 KB per segment
# (measured: 5000 segments 0.16 s and 0.14 GB in all, 1e5 segments 2.8 s and 0.65 GB), so the
# maximum stays near 1.5 GB.
MAX_SEGMENTS = 250_000
# Trajectories per stacked dense LU: bounds the (chunk, 8n, 8n) work arrays of a large batch.
DENSE_CHUNK = 1024


class MinSnapConditioningError(ValueError):
    """The eq. 23 solve failed: ``1/h^k`` overflowed, the matrix was singular, or the relative
    residual exceeded :data:`RESIDUAL_TOL`. A ``ValueError``: the cause is the ``times`` given."""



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
