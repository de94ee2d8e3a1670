"""Tests of trace_ocp.minsnap (paper eqs. 22–23, SPEC.md §2 "Minimum snap").

The reference is an independent formulation solved exactly: the QP that minimizes ∫ snap² over
the whole trajectory, with a monomial basis in local absolute time (t − s_i), polynomial degree 9
or 7 (not the module's normalized degree-7 basis), only C³ continuity, positions at all knots,
end velocities and zero end acceleration and jerk, solved through its KKT system in exact rational
arithmetic (``fractions.Fraction``). Minimum-snap theory says its optimum is the C⁶ piecewise
degree-7 interpolant of eq. 23; numerically the module must match it.
"""

from __future__ import annotations

import math
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from trace_ocp import minsnap as ms
from trace_ocp.minsnap import (
    MinSnapBatch,
    MinSnapConditioningError,
    MinSnapTrajectory,
    condition_numbers,
    equilibrate,
    minimum_snap,
    minimum_snap_batch,
    system_matrix,
)

# ---------------------------------------------------------------------------------------------
# Exact QP reference (independent of the module)
# ---------------------------------------------------------------------------------------------


def _gauss_jordan(a: list[list[Fraction]], b: list[list[Fraction]]) -> list[list[Fraction]]:
    """Exact solve of a x = b (b has several columns) by Gauss–Jordan elimination."""
    n = len(a)
    m = [row[:] + rhs[:] for row, rhs in zip(a, b, strict=True)]
    width = len(m[0])
    for col in range(n):
        piv = next(r for r in range(col, n) if m[r][col] != 0)
        m[col], m[piv] = m[piv], m[col]
        inv = 1 / m[col][col]
        prow = [x * inv for x in m[col]]
        m[col] = prow
        nz = [j for j in range(col, width) if prow[j] != 0]
        for r in range(n):
            f = m[r][col]
            if r != col and f != 0:
                row = m[r]
                for j in nz:
                    row[j] -= f * prow[j]
    return [row[n:] for row in m]


def _deriv_row(k: int, u: Fraction, degree: int) -> list[Fraction]:
    """d^k/du^k of [1, u, …, u^degree]."""
    return [Fraction(math.perm(j, k)) * u ** (j - k) if j >= k else Fraction(0)
            for j in range(degree + 1)]


class ExactMinSnapQP:
    """argmin Σ_i ∫ (p_i'''')² dt subject to the C³ / interpolation / end constraints, exactly."""

    def __init__(self, times: list[Fraction], waypoints: list[list[Fraction]],
                 v_start: list[Fraction], v_end: list[Fraction], degree: int = 9) -> None:
        n = len(times) - 1
        dim = len(v_start)
        nc = degree + 1
        h = [times[i + 1] - times[i] for i in range(n)]
        nv = nc * n
        zero = Fraction(0)
        # Hessian of ∫_0^h (p'''')² du in the local monomial basis.
        hess = [[zero] * nv for _ in range(nv)]
        for i in range(n):
            for j in range(4, nc):
                for m in range(4, nc):
                    p = j + m - 7
                    hess[nc * i + j][nc * i + m] = (
                        Fraction(math.perm(j, 4) * math.perm(m, 4)) * h[i] ** p / p)
        cons: list[list[Fraction]] = []
        rhs: list[list[Fraction]] = []

        def add(entries: list[tuple[int, list[Fraction], int]], value: list[Fraction]) -> None:
            row = [zero] * nv
            for seg, vals, sign in entries:
                for j in range(nc):
                    row[nc * seg + j] += sign * vals[j]
            cons.append(row)
            rhs.append(value)

        zeros = [zero] * dim
        for i in range(n):
            add([(i, _deriv_row(0, zero, degree), 1)], waypoints[i])
            add([(i, _deriv_row(0, h[i], degree), 1)], waypoints[i + 1])
            if i < n - 1:
                for k in (1, 2, 3):  # C³ only: higher continuity must come out of optimality
                    add([(i, _deriv_row(k, h[i], degree), 1),
                         (i + 1, _deriv_row(k, zero, degree), -1)], zeros)
        add([(0, _deriv_row(1, zero, degree), 1)], v_start)
        add([(n - 1, _deriv_row(1, h[-1], degree), 1)], v_end)
        for k in (2, 3):
            add([(0, _deriv_row(k, zero, degree), 1)], zeros)
            add([(n - 1, _deriv_row(k, h[-1], degree), 1)], zeros)
        nk = len(cons)
        kkt = [[2 * hess[r][c] for c in range(nv)] + [cons[q][r] for q in range(nk)]
               for r in range(nv)]
        kkt += [cons[q] + [zero] * nk for q in range(nk)]
        sol = _gauss_jordan(kkt, [zeros[:] for _ in range(nv)] + rhs)
        self.times = times
        self.degree = degree
        self.coef = [[[sol[nc * i + j][d] for d in range(dim)] for j in range(nc)]
                     for i in range(n)]

    def __call__(self, t: float, k: int) -> np.ndarray:
        """k-th derivative at float time t (exact rational evaluation, rounded at the end)."""
        tf = Fraction(t)
        n = len(self.times) - 1
        i = 0
        while i < n - 1 and tf >= self.times[i + 1]:
            i += 1
        row = _deriv_row(k, tf - self.times[i], self.degree)
        c = self.coef[i]
        return np.array([float(sum(row[j] * c[j][d] for j in range(len(row))))
                         for d in range(len(c[0]))])

    def sample(self, ts: np.ndarray, k: int) -> np.ndarray:
        return np.array([self(t, k) for t in ts])


def _frac(a: np.ndarray) -> list:
    """Exact rationals of float arrays (nested lists)."""
    return np.vectorize(Fraction, otypes=[object])(np.asarray(a, dtype=float)).tolist()


def _trace_times(t2_s: float) -> np.ndarray:
    """TRACE knots t1 = 0, t2, t3 = 5, t4 = 10 − t2, t5 = 12 (SPEC.md §2, t_col = 5 s)."""
    return np.array([0.0, t2_s, 5.0, 10.0 - t2_s, 12.0])


def _trace_waypoints(t2_s: float, speed_mps: float, heading_rad: float, offset_m: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A DC/AC-like maneuver: straight path with P3 displaced, P4 and P5 back on the path."""
    times = _trace_times(t2_s)
    v = speed_mps * np.array([math.cos(heading_rad), math.sin(heading_rad), 0.0])
    w = times[:, None] * v[None, :]
    w[2] += offset_m
    return times, w, v


def _max_rel_dev(traj: MinSnapTrajectory, ref: ExactMinSnapQP, ts: np.ndarray
                 ) -> list[float]:
    """Max deviation of position, velocity, acceleration over ts, relative to 1 + max |ref|."""
    out = []
    for k in range(3):
        exact = ref.sample(ts, k)
        out.append(float(np.abs(traj(ts, k) - exact).max() / (1.0 + np.abs(exact).max())))
    return out


# Deviation allowed against the exact QP, relative to (1 + magnitude) of each derivative. The
# measured worst case (t2 = 0.1 s, and the random cases below) is ~1e-14.
QP_RTOL = 1e-11


def _sample_times(times: np.ndarray, per_segment: int = 12) -> np.ndarray:
    """Samples inside every segment plus the knots themselves."""
    pieces = [np.linspace(times[i], times[i + 1], per_segment, endpoint=False)
              for i in range(len(times) - 1)]
    return np.concatenate([*pieces, times[-1:]])


# ---------------------------------------------------------------------------------------------
# 1. Against the independent QP
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("t2_s", [0.1, 0.5, 1.7, 3.0])
def test_matches_exact_qp_trace_times(t2_s: float) -> None:
    times, w, v = _trace_waypoints(t2_s, 12.0, 0.7, np.array([1.5, -2.5, 0.8]))
    ref = ExactMinSnapQP(_frac(times), _frac(w), _frac(v), _frac(v), degree=9)
    traj = minimum_snap(times, w, v, v)
    devs = _max_rel_dev(traj, ref, _sample_times(times))
    assert max(devs) < QP_RTOL, devs


def test_qp_optimum_is_degree_seven() -> None:
    """The degree-9 QP optimum has zero 8th/9th coefficients: eq. 22's degree is not a limit."""
    times, w, v = _trace_waypoints(0.1, 7.0, -0.3, np.array([0.0, 3.0, 0.0]))
    ref = ExactMinSnapQP(_frac(times), _frac(w), _frac(v), _frac(v), degree=9)
    assert all(c == 0 for seg in ref.coef for row in seg[8:] for c in row)


def test_exact_qp_is_not_vacuous() -> None:
    """The comparison resolves small differences: a curve through a waypoint moved by 1 µm
    fails it."""
    times, w, v = _trace_waypoints(1.0, 5.0, 0.0, np.array([0.0, 2.0, 0.0]))
    ref = ExactMinSnapQP(_frac(times), _frac(w), _frac(v), _frac(v), degree=7)
    w_bad = w.copy()
    w_bad[2, 1] += 1e-6
    devs = _max_rel_dev(minimum_snap(times, w_bad, v, v), ref, _sample_times(times))
    assert max(devs) > 1e-8


dyadic = st.integers(min_value=1, max_value=6 * 64).map(lambda k: k / 64)  # 1/64 s … 6 s
coord = st.integers(min_value=-160, max_value=160).map(lambda k: k / 8)  # −20 … 20


@st.composite
def problems(draw: st.DrawFn) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    n = draw(st.integers(min_value=1, max_value=5))
    dim = draw(st.integers(min_value=1, max_value=3))
    t0 = draw(st.integers(min_value=-64, max_value=64)) / 16
    durations = draw(st.lists(dyadic, min_size=n, max_size=n))
    times = t0 + np.concatenate([[0.0], np.cumsum(durations)])
    w = np.array(draw(st.lists(coord, min_size=(n + 1) * dim, max_size=(n + 1) * dim)))
    vs = np.array(draw(st.lists(coord, min_size=dim, max_size=dim)))
    ve = np.array(draw(st.lists(coord, min_size=dim, max_size=dim)))
    return times, w.reshape(n + 1, dim), vs, ve


# Random data can put a 1/64 s segment next to a 6 s one with waypoints 40 m apart; float64
# rounding of size ε·|p| in the coefficients then reaches ε·|p|/h_min^k in the k-th derivative,
# so deviations are measured against max |p⁽ᵏ⁾| + max |p| / h_min^k. Worst seen in 400 examples:
# 1.6e-12.
RANDOM_RTOL = 1e-10


@settings(max_examples=25, deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(problems())
def test_matches_exact_qp_random(problem: tuple[np.ndarray, ...]) -> None:
    times, w, vs, ve = problem
    # Dyadic data: floats and rationals are the same numbers, the reference sees the same input.
    ref = ExactMinSnapQP(_frac(times), _frac(w), _frac(vs), _frac(ve), degree=7)
    traj = minimum_snap(times, w, vs, ve)
    ts = _sample_times(times, per_segment=6)
    h_min = np.diff(times).min()
    exact = [ref.sample(ts, k) for k in range(3)]
    p_max = np.abs(exact[0]).max()
    for k in range(3):
        scale = np.abs(exact[k]).max() + p_max / h_min ** k + 1e-300
        dev = np.abs(traj(ts, k) - exact[k]).max() / scale
        assert dev < RANDOM_RTOL, (k, dev)


# ---------------------------------------------------------------------------------------------
# 2. Interpolation conditions of eq. 23
# ---------------------------------------------------------------------------------------------


def _segment_derivative(coef: np.ndarray, h: float, tau: float, k: int) -> np.ndarray:
    """k-th time derivative of one normalized-time segment (eq. 22), written out directly."""
    return sum(math.perm(j, k) * coef[j] * tau ** (j - k) for j in range(k, 8)) / h ** k


@pytest.mark.parametrize("t2_s", [0.1, 2.2])
def test_interpolation_conditions(t2_s: float) -> None:
    times, w, v = _trace_waypoints(t2_s, 9.0, 2.0, np.array([-3.0, 1.0, 2.0]))
    v_end = 0.5 * v + np.array([0.0, 0.0, 1.0])
    traj = minimum_snap(times, w, v, v_end)
    h = np.diff(times)
    c = traj.coefficients
    assert c.shape == (4, 8, 3) and traj.n_segments == 4 and traj.dim == 3
    np.testing.assert_allclose(traj(times, 0), w, rtol=0, atol=1e-12 * np.abs(w).max())
    np.testing.assert_allclose(traj(times[0], 1)[0], v, rtol=0, atol=1e-12 * np.abs(v).max())
    np.testing.assert_allclose(traj(times[-1], 1)[0], v_end, rtol=0,
                               atol=1e-12 * np.abs(v).max())
    for k in (2, 3):
        scale = np.abs(traj(np.linspace(times[0], times[-1], 200), k)).max()
        assert np.abs(traj(times[[0, -1]], k)).max() < 1e-12 * scale
    for i in range(3):  # interior knots: both sides, derivatives 0…6
        for k in range(7):
            left = _segment_derivative(c[i], h[i], 1.0, k)
            right = _segment_derivative(c[i + 1], h[i + 1], 0.0, k)
            scale = 1.0 + np.abs(traj(_sample_times(times), k)).max()
            np.testing.assert_allclose(left, right, rtol=0, atol=1e-11 * scale)
            # traj() at the knot takes the segment that starts there.
            np.testing.assert_allclose(traj(times[i + 1], k)[0], right, rtol=1e-13,
                                       atol=1e-13 * scale)
    # The 7th derivative is piecewise constant 7! α_i7 / h_i^7 (and jumps at knots).
    mid = 0.5 * (times[:-1] + times[1:])
    np.testing.assert_allclose(traj(mid, 7), 5040.0 * c[:, 7] / h[:, None] ** 7, rtol=1e-12)


def test_single_segment_and_one_axis() -> None:
    traj = minimum_snap([2.0, 3.5], [[1.0], [4.0]], [0.5], [-1.0])
    assert traj.coefficients.shape == (1, 8, 1)
    np.testing.assert_allclose(traj([2.0, 3.5]), [[1.0], [4.0]], atol=1e-14)
    np.testing.assert_allclose(traj([2.0, 3.5], 1), [[0.5], [-1.0]], atol=1e-13)
    np.testing.assert_allclose(traj([2.0, 3.5], 2), 0.0, atol=1e-12)
    np.testing.assert_allclose(traj([2.0, 3.5], 3), 0.0, atol=1e-12)


# ---------------------------------------------------------------------------------------------
# 3. Batch equals the single version
# ---------------------------------------------------------------------------------------------


def _random_batch(seed: int, n_batch: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    t2 = rng.uniform(0.1, 3.0, n_batch)
    times = np.stack([np.zeros(n_batch), t2, np.full(n_batch, 5.0), 10.0 - t2,
                      np.full(n_batch, 12.0)], axis=1)
    v = rng.uniform(-15.0, 15.0, (n_batch, 3))
    w = times[:, :, None] * v[:, None, :]
    w[:, 2] += rng.uniform(-4.0, 4.0, (n_batch, 3))
    v_end = v + rng.uniform(-1.0, 1.0, (n_batch, 3))
    return times, w, v, v_end


def test_batch_equals_loop() -> None:
    times, w, vs, ve = _random_batch(seed=7, n_batch=23)
    batch = minimum_snap_batch(times, w, vs, ve)
    assert isinstance(batch, MinSnapBatch) and len(batch) == 23
    assert batch.coefficients.shape == (23, 4, 8, 3) and batch.times.shape == (23, 5)
    ts = np.linspace(0.0, 12.0, 97)
    both = batch.evaluate(ts, (0, 1, 2))
    assert both.shape == (3, 23, 97, 3)
    for i in range(23):
        single = minimum_snap(times[i], w[i], vs[i], ve[i])
        np.testing.assert_allclose(batch.coefficients[i], single.coefficients, rtol=1e-12,
                                   atol=1e-12 * np.abs(single.coefficients).max())
        item = batch[i]
        np.testing.assert_array_equal(item.coefficients, batch.coefficients[i])
        np.testing.assert_array_equal(item.times, times[i])
        for k in range(3):
            expected = single(ts, k)
            np.testing.assert_allclose(batch(ts, k)[i], expected, rtol=1e-12, atol=1e-10)
            np.testing.assert_allclose(both[k, i], expected, rtol=1e-12, atol=1e-10)
    np.testing.assert_array_equal(batch[-1].coefficients, batch.coefficients[22])
    with pytest.raises(IndexError):
        batch[23]


def test_sparse_equilibration_matches_dense() -> None:
    """The fast nonzero-only scaling used in the solve is the documented dense Ruiz scaling."""
    times = _random_batch(seed=3, n_batch=9)[0]
    h = np.diff(times, axis=1)
    st_ = ms.system_structure(4)
    r_dense, c_dense = equilibrate(system_matrix(h))
    r_fast, c_fast = ms.system._equilibrate_nonzeros(st_, st_.nonzero_values(h))
    np.testing.assert_array_equal(r_dense, r_fast)
    np.testing.assert_array_equal(c_dense, c_fast)


# ---------------------------------------------------------------------------------------------
# 4. Straight line
# ---------------------------------------------------------------------------------------------


@pytest.mark.parametrize("t2_s", [0.1, 1.0, 3.0])
def test_straight_line_is_reproduced(t2_s: float) -> None:
    times = _trace_times(t2_s)
    p0 = np.array([-30.0, 12.0, 5.0])
    v = np.array([11.0, -6.5, 0.25])
    w = p0 + times[:, None] * v
    traj = minimum_snap(times, w, v, v)
    ts = np.linspace(0.0, 12.0, 241)
    np.testing.assert_allclose(traj(ts), p0 + ts[:, None] * v, rtol=0, atol=1e-12 * 150)
    np.testing.assert_allclose(traj(ts, 1), np.broadcast_to(v, (241, 3)), rtol=0, atol=1e-11)
    # Rounding in α of size ε·|w| shows up as ε·|w|/h_min^k in the k-th derivative.
    h_min = np.diff(times).min()
    for k in range(2, 8):
        assert np.abs(traj(ts, k)).max() < 1e-13 * np.abs(w).max() / h_min ** k, k


# ---------------------------------------------------------------------------------------------
# Long waypoint lists: the banded solve
# ---------------------------------------------------------------------------------------------


def _random_knots(rng: np.random.Generator, n: int, h_lo: float = 0.5, h_hi: float = 1.5
                  ) -> tuple[np.ndarray, ...]:
    t = np.r_[0.0, np.cumsum(rng.uniform(h_lo, h_hi, n))]
    return t, 20.0 * rng.normal(size=(n + 1, 3)), 5.0 * rng.normal(size=3), 5.0 * rng.normal(
        size=3)


@pytest.mark.parametrize("n", [1, 2, 4, 7, 16])
@pytest.mark.parametrize("spread", [(0.5, 1.5), (0.05, 3.0)])
def test_banded_solve_equals_dense(n: int, spread: tuple[float, float]) -> None:
    """Where both apply, the banded and the stacked dense LU agree to ~1e-13 of the
    coefficients (different pivots, same Ruiz factors, same system)."""
    rng = np.random.default_rng(n)
    for _ in range(5):
        t, w, vs, ve = _random_knots(rng, n, *spread)
        banded, rel_b = ms.numeric._solve_banded(t, w, vs, ve, 0)
        dense, rel_d = ms.numeric._solve_dense(t[None], w[None], vs[None], ve[None], 0)
        assert np.abs(banded - dense).max() <= 1e-12 * np.abs(dense).max()
        assert rel_b[0] < 1e-14 and rel_d[0] < 1e-14


def test_banded_structure_is_the_dense_system_reordered() -> None:
    n = 5
    bs, st_ = ms.banded_structure(n), ms.system_structure(n)
    h = np.linspace(0.3, 1.7, n)
    banded = np.zeros((bs.size, bs.size))
    banded[bs.rows, bs.cols] = bs.nonzero_values(h)
    dense = system_matrix(h)
    # Same rows (as sets), each with the same right-hand side source.
    sources = st_.rhs_map.argmax(axis=1) - (st_.rhs_map.max(axis=1) == 0) * (n + 4)
    key = {(tuple(row), int(src if src >= 0 else -1)) for row, src in zip(dense, sources,
                                                                          strict=True)}
    assert key == {(tuple(row), int(src)) for row, src in zip(banded, bs.source, strict=True)}
    assert (bs.rows - bs.cols).max() == ms.BANDED_LOWER
    assert (bs.cols - bs.rows).max() == ms.BANDED_UPPER


def test_5000_segments_in_linear_time_and_memory() -> None:
    """Dense, 5000 segments needed a (40000, 40000) matrix (11.9 GiB) and was killed; banded
    it is a fraction of a second and a few tens of MB."""
    import time
    import tracemalloc

    n = 5000
    t, w, vs, ve = _random_knots(np.random.default_rng(5), n)
    tracemalloc.start()
    start = time.perf_counter()
    traj = minimum_snap(t, w, vs, ve)
    wall = time.perf_counter() - start
    _, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert peak < 200e6, peak
    assert wall < 10.0, wall
    assert traj.n_segments == n and traj.residual < 1e-14
    scale = np.abs(w).max()
    np.testing.assert_allclose(traj(t), w, rtol=0, atol=1e-11 * scale)
    np.testing.assert_allclose(traj(t[[0, -1]], 1), np.stack([vs, ve]), rtol=0,
                               atol=1e-11 * scale)
    for k in (2, 3):
        assert np.abs(traj(t[[0, -1]], k)).max() < 1e-9 * scale
    c, h = traj.coefficients, np.diff(t)
    for i in (0, 1234, n - 2):  # interior knots: derivatives 0…6 continuous
        for k in range(7):
            left = _segment_derivative(c[i], h[i], 1.0, k)
            right = _segment_derivative(c[i + 1], h[i + 1], 0.0, k)
            np.testing.assert_allclose(left, right, rtol=0, atol=1e-9 * (1.0 + np.abs(
                left).max()))


def test_sizes_beyond_the_maximum_are_refused_by_name() -> None:
    n = ms.MAX_SEGMENTS + 1
    with pytest.raises(ValueError, match=f"times: {n} segments in one call; at most"):
        minimum_snap(np.arange(n + 1.0), np.zeros((n + 1, 1)), [0.0], [0.0])
    with pytest.raises(ValueError, match=r"times: .* segments in one call"):
        minimum_snap_batch(np.tile(np.arange(5.0), (ms.MAX_SEGMENTS // 4 + 1, 1)),
                           np.zeros((ms.MAX_SEGMENTS // 4 + 1, 5, 1)),
                           np.zeros((ms.MAX_SEGMENTS // 4 + 1, 1)),
                           np.zeros((ms.MAX_SEGMENTS // 4 + 1, 1)))
    with pytest.raises(ValueError, match=r"n_segments: the dense eq\. 23 system"):
        ms.system_structure(ms.DENSE_HELPER_MAX_SEGMENTS + 1)


# ---------------------------------------------------------------------------------------------
# Conditioning and residual check
# ---------------------------------------------------------------------------------------------


def test_equilibration_improves_conditioning() -> None:
    raw, scaled = condition_numbers(_trace_times(0.1))
    assert raw > 1e14  # the badly scaled system of SPEC.md §2
    assert scaled < 1e8
    assert scaled < raw * 1e-7


def test_residuals_are_reported_and_small() -> None:
    batch = minimum_snap_batch(*_random_batch(seed=11, n_batch=40))
    assert batch.residuals.shape == (40,)
    assert np.all(batch.residuals < 1e-14)
    assert batch[5].residual == batch.residuals[5]


def test_residual_check_raises(monkeypatch: pytest.MonkeyPatch) -> None:
    times, w, v = _trace_waypoints(0.1, 5.0, 0.0, np.zeros(3))
    monkeypatch.setattr(ms.numeric, "RESIDUAL_TOL", -1.0)  # every residual now fails the check
    with pytest.raises(MinSnapConditioningError, match="times: relative residual"):
        minimum_snap(times, w, v, v)


def test_overflowing_durations_raise() -> None:
    with pytest.raises(MinSnapConditioningError, match="times"):
        minimum_snap([0.0, 1e-60, 1.0], np.zeros((3, 1)), [0.0], [0.0])


# ---------------------------------------------------------------------------------------------
# 5. Error cases
# ---------------------------------------------------------------------------------------------

T5 = _trace_times(1.0)
W5 = np.zeros((5, 3))
V3 = np.zeros(3)


@pytest.mark.parametrize(("args", "name"), [
    ((T5 * np.nan, W5, V3, V3), "times"),
    ((np.array([0.0, 1.0, np.inf, 3.0, 4.0]), W5, V3, V3), "times"),
    ((np.array([0.0, 2.0, 1.0, 3.0, 4.0]), W5, V3, V3), "times"),
    ((np.array([0.0, 1.0, 1.0, 3.0, 4.0]), W5, V3, V3), "times"),
    ((np.array([0.0]), np.zeros((1, 3)), V3, V3), "times"),
    ((T5[None], W5, V3, V3), "times"),
    (("abc", W5, V3, V3), "times"),
    ((T5, np.zeros((4, 3)), V3, V3), "waypoints"),
    ((T5, np.zeros(5), V3, V3), "waypoints"),
    ((T5, np.zeros((5, 0)), np.zeros(0), np.zeros(0)), "waypoints"),
    ((T5, np.where(np.eye(5, 3) > 0, np.nan, 0.0), V3, V3), "waypoints"),
    ((T5, W5, np.zeros(2), V3), "v_start"),
    ((T5, W5, V3, np.array([0.0, np.inf, 0.0])), "v_end"),
])
def test_bad_input_single(args: tuple, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        minimum_snap(*args)


@pytest.mark.parametrize(("args", "name"), [
    ((T5, W5, V3, V3), "times"),  # not batched
    ((np.stack([T5, T5[::-1]]), np.zeros((2, 5, 3)), np.zeros((2, 3)), np.zeros((2, 3))),
     "times"),
    ((np.zeros((0, 5)), np.zeros((0, 5, 3)), np.zeros((0, 3)), np.zeros((0, 3))), "times"),
    ((np.stack([T5, T5]), np.zeros((3, 5, 3)), np.zeros((2, 3)), np.zeros((2, 3))),
     "waypoints"),
    ((np.stack([T5, T5]), np.zeros((2, 5, 3)), np.zeros((3,)), np.zeros((2, 3))), "v_start"),
    ((np.stack([T5, T5]), np.zeros((2, 5, 3)), np.zeros((2, 3)), np.zeros((2, 2))), "v_end"),
])
def test_bad_input_batch(args: tuple, name: str) -> None:
    with pytest.raises(ValueError, match=name):
        minimum_snap_batch(*args)


def test_bad_evaluation_arguments() -> None:
    traj = minimum_snap(T5, W5, V3, V3)
    batch = minimum_snap_batch(T5[None], W5[None], V3[None], V3[None])
    for obj in (traj, batch):
        for bad_t in (-0.001, 12.001, np.nan, [[1.0]]):
            with pytest.raises(ValueError, match="t"):
                obj(bad_t)
        for bad_k in (-1, 8, 1.5, True, "1"):
            with pytest.raises(ValueError, match="derivative"):
                obj(1.0, bad_k)
        with pytest.raises(ValueError, match="derivatives"):
            obj.evaluate([1.0], ())
        with pytest.raises(ValueError, match="derivative"):
            obj.evaluate([1.0], (0, 9))


def test_evaluation_shapes_and_time_tolerance() -> None:
    traj = minimum_snap(T5, W5 + np.arange(5)[:, None], V3, V3)
    assert traj(3.0).shape == (1, 3)
    assert traj([]).shape == (0, 3)
    assert traj.evaluate([0.0, 1.0], (0, 1, 2)).shape == (3, 2, 3)
    # Grids that overshoot the span by rounding are clamped, not rejected.
    np.testing.assert_allclose(traj([12.0 + 5e-10]), traj([12.0]))
    np.testing.assert_allclose(traj([-5e-10]), traj([0.0]))


# ---------------------------------------------------------------------------------------------
# CasADi graph version
# ---------------------------------------------------------------------------------------------


def test_casadi_matches_numpy_with_residual_and_gradient() -> None:
    ca = pytest.importorskip("casadi")
    t = ca.MX.sym("t", 5)
    w = ca.MX.sym("w", 5, 3)
    vs = ca.MX.sym("vs", 3)
    ve = ca.MX.sym("ve", 3)
    sol = ms.minimum_snap_casadi(t, w, vs, ve)
    coef = ca.vertcat(*sol.coefficients)
    fun = ca.Function("minsnap", [t, w, vs, ve], [coef, sol.residual, ca.jacobian(coef, t)])
    times, wn, v = _trace_waypoints(0.1, 10.0, 0.4, np.array([0.5, 2.5, -1.0]))
    ve_n = v * 0.8
    c_ca, resid, jac = (np.array(x) for x in fun(times, wn, v, ve_n))
    ref = minimum_snap(times, wn, v, ve_n).coefficients.reshape(-1, 3)
    np.testing.assert_allclose(c_ca, ref, rtol=0, atol=1e-10 * np.abs(ref).max())
    assert resid.item() < 1e-13
    # d coefficients / d knots against central differences of the numpy solver.
    eps = 1e-6
    fd = np.empty_like(jac)
    for i in range(5):
        e = np.zeros(5)
        e[i] = eps
        plus = minimum_snap(times + e, wn, v, ve_n).coefficients.reshape(-1, 3)
        minus = minimum_snap(times - e, wn, v, ve_n).coefficients.reshape(-1, 3)
        fd[:, i] = ((plus - minus) / (2 * eps)).T.reshape(-1)  # CasADi vec is column-major
    np.testing.assert_allclose(jac, fd, rtol=0, atol=1e-6 * np.abs(fd).max())


def test_casadi_refuses_sx() -> None:
    ca = pytest.importorskip("casadi")
    with pytest.raises(ValueError, match="times"):
        ms.minimum_snap_casadi(ca.SX.sym("t", 3), ca.SX.sym("w", 3, 1), 0.0, 0.0)
