"""The compiled evaluation of the per-UAV mixed-maneuver surrogate (paper §5.2.2, eqs. 29–31).

Tensor-product cubic B-splines of the tabulated single-UAV flights (energy, peak speed, kept
positions and velocities) at unit points, and each pair's between-sample minimum separation
with its envelope-theorem gradient; the model and its NLP are
:mod:`trace_ocp.optimize.flown.mixed_surrogate` (whose docstring states the method).
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from scipy.interpolate import make_interp_spline

from trace_ocp.sim.quadrotor.dynamics import JIT_OPTIONS

SPLINE_DEGREE = 3  # cubic B-splines (not-a-knot): 4th-order accurate in the grid step
STATE_COLUMNS = 6  # x, y, z, v_x, v_y, v_z at every kept sample


class SurrogateTables(NamedTuple):
    """What the compiled evaluation reads (numba takes a named tuple as one argument):
    ``traj`` (M, 2, G_t, G_a, W, 6), ``energy``, ``speed`` (M, 2, G_t, G_a) the B-spline
    coefficients, ``straight`` (S, W, 6) the straight UAVs' samples, ``pair_a``, ``pair_b``
    (P,) each pair's UAV slots, ``knots_t``, ``knots_a`` the knot vectors, ``step_s`` the kept
    samples' spacing (s) and ``n_newton`` the Newton steps of the separation refinement."""

    traj: np.ndarray
    energy: np.ndarray
    speed: np.ndarray
    straight: np.ndarray
    pair_a: np.ndarray
    pair_b: np.ndarray
    knots_t: np.ndarray
    knots_a: np.ndarray
    step_s: float
    n_newton: int


def unit_grid(n_points: int) -> tuple[np.ndarray, np.ndarray]:
    """Grid of [0, 1] with ``n_points`` nodes and its not-a-knot cubic knot vector."""
    x = np.linspace(0.0, 1.0, n_points)
    return x, make_interp_spline(x, x, k=SPLINE_DEGREE).t


@numba.njit(**JIT_OPTIONS)
def _basis(knots, n_coef, x, values, slopes):
    """The 4 non-zero cubic B-spline basis functions at x and their derivatives (Cox–de Boor,
    Piegl & Tiller A2.2, the derivative from the quadratic basis). Returns the first index."""
    span = SPLINE_DEGREE
    while span < n_coef - 1 and x >= knots[span + 1]:
        span += 1
    left = np.empty(SPLINE_DEGREE + 1)
    right = np.empty(SPLINE_DEGREE + 1)
    n = values  # built in place
    quad = np.zeros(SPLINE_DEGREE + 1)
    n[:] = 0.0
    n[0] = 1.0
    for j in range(1, SPLINE_DEGREE + 1):
        left[j] = x - knots[span + 1 - j]
        right[j] = knots[span + j] - x
        saved = 0.0
        for r in range(j):
            temp = n[r] / (right[r + 1] + left[j - r])
            n[r] = saved + right[r + 1] * temp
            saved = left[j - r] * temp
        n[j] = saved
        if j == SPLINE_DEGREE - 1:
            for r in range(SPLINE_DEGREE):
                quad[r] = n[r]
    first = span - SPLINE_DEGREE
    for a in range(SPLINE_DEGREE + 1):
        j = first + a
        d = 0.0
        if a >= 1:
            d += quad[a - 1] / (knots[j + SPLINE_DEGREE] - knots[j])
        if a <= SPLINE_DEGREE - 1:
            d -= quad[a] / (knots[j + SPLINE_DEGREE + 1] - knots[j + 1])
        slopes[a] = SPLINE_DEGREE * d
    return first


@numba.njit(**JIT_OPTIONS)
def _spline(coef, it, wt, ia, wa, out):
    """Tensor B-spline ``coef`` (G_t, G_a, D) at one point (basis ``wt``, ``wa`` from index
    ``it``, ``ia``) into ``out`` (D,). Derivatives: pass the derivative basis of one axis."""
    out[:] = 0.0
    for a in range(SPLINE_DEGREE + 1):
        for b in range(SPLINE_DEGREE + 1):
            w = wt[a] * wa[b]
            c = coef[it + a, ia + b]
            for k in range(out.shape[0]):
                out[k] += w * c[k]


@numba.njit(**JIT_OPTIONS)
def _herm(s, h):
    """Cubic Hermite basis (h00, h10, h01, h11) at s ∈ [0, 1] on an interval of length h."""
    s2 = s * s
    s3 = s2 * s
    return 2.0 * s3 - 3.0 * s2 + 1.0, h * (s3 - 2.0 * s2 + s), 3.0 * s2 - 2.0 * s3, h * (s3 - s2)


@numba.njit(**JIT_OPTIONS)
def _hermite_min(ya0, ya1, yb0, yb1, h, s, n_newton):
    """Minimum of |r(s)| on one cubic Hermite interval of the relative state of two UAVs
    (states (6,) at the interval's ends), Newton on d/ds |r|² from s, both ends compared.
    Returns (distance, s)."""
    for _ in range(n_newton):
        s2 = s * s
        h00, h10, h01, h11 = _herm(s, h)
        d00, d10, d11 = 6.0 * s2 - 6.0 * s, h * (3.0 * s2 - 4.0 * s + 1.0), \
            h * (3.0 * s2 - 2.0 * s)
        e00, e10, e11 = 12.0 * s - 6.0, h * (6.0 * s - 4.0), h * (6.0 * s - 2.0)
        dq = 0.0
        ddq = 0.0
        for d in range(3):
            r0, r1 = ya0[d] - yb0[d], ya1[d] - yb1[d]
            w0, w1 = ya0[3 + d] - yb0[3 + d], ya1[3 + d] - yb1[3 + d]
            r = h00 * r0 + h10 * w0 + h01 * r1 + h11 * w1
            v = d00 * (r0 - r1) + d10 * w0 + d11 * w1
            acc = e00 * (r0 - r1) + e10 * w0 + e11 * w1
            dq += 2.0 * r * v
            ddq += 2.0 * (v * v + r * acc)
        if ddq <= 0.0:
            break
        s = min(1.0, max(0.0, s - dq / ddq))
    best_q = np.inf
    best_s = 0.0
    for cand in (0.0, 1.0, s):
        q = _hermite_sq(ya0, ya1, yb0, yb1, h, cand)
        if q < best_q:
            best_q, best_s = q, cand
    return np.sqrt(best_q), best_s


@numba.njit(**JIT_OPTIONS)
def _hermite_sq(ya0, ya1, yb0, yb1, h, s):
    """|r(s)|² of the relative position on one cubic Hermite interval."""
    h00, h10, h01, h11 = _herm(s, h)
    q = 0.0
    for d in range(3):
        r = (h00 * (ya0[d] - yb0[d]) + h10 * (ya0[3 + d] - yb0[3 + d])
             + h01 * (ya1[d] - yb1[d]) + h11 * (ya1[3 + d] - yb1[3 + d]))
        q += r * r
    return q


@numba.njit(**JIT_OPTIONS)
def _sample(traj, slot, code, it, wt, ia, wa, k, out):
    """Tensor B-spline of ``traj[slot, code]`` at kept sample k into ``out`` (6,), indexed in
    place (no array views: their reference counting dominated the cost)."""
    for d in range(STATE_COLUMNS):
        out[d] = 0.0
    for a in range(SPLINE_DEGREE + 1):
        for b in range(SPLINE_DEGREE + 1):
            w = wt[a] * wa[b]
            for d in range(STATE_COLUMNS):
                out[d] += w * traj[slot, code, it + a, ia + b, k, d]


@numba.njit(**JIT_OPTIONS)
def _state(traj, straight, slot, code, basis, k, out):
    """Position and velocity (6,) of UAV ``slot`` (≥ 0 maneuvering, −1 − j straight j) at kept
    sample k."""
    if slot < 0:
        for d in range(STATE_COLUMNS):
            out[d] = straight[-1 - slot, k, d]
        return
    _sample(traj, slot, code, int(basis[slot, 0, 0]), basis[slot, 1], int(basis[slot, 0, 1]),
            basis[slot, 3], k, out)


@numba.njit(**JIT_OPTIONS)
def _uav_values(z, codes, tab, with_jac, values, jac, basis, pos):
    """Per maneuvering UAV u: its basis at z into ``basis[u]``, its energy (J) and peak speed
    (m/s) into ``values[u]``, ``values[M + u]`` (derivatives into ``jac`` ``with_jac``), its
    interpolated positions at every kept sample into ``pos[u]``."""
    m = codes.shape[0]
    traj = tab.traj
    n_t, n_a, n_w = traj.shape[2], traj.shape[3], traj.shape[4]
    scalar = np.empty(1)
    for u in range(m):
        it = _basis(tab.knots_t, n_t, z[2 * u], basis[u, 1], basis[u, 2])
        ia = _basis(tab.knots_a, n_a, z[2 * u + 1], basis[u, 3], basis[u, 4])
        basis[u, 0, 0], basis[u, 0, 1] = it, ia
        c = codes[u]
        for row, table in ((u, tab.energy), (m + u, tab.speed)):
            coef = table[u, c].reshape(n_t, n_a, 1)
            _spline(coef, it, basis[u, 1], ia, basis[u, 3], scalar)
            values[row] = scalar[0]
            if not with_jac:
                continue
            _spline(coef, it, basis[u, 2], ia, basis[u, 3], scalar)
            jac[row, 2 * u] = scalar[0]
            _spline(coef, it, basis[u, 1], ia, basis[u, 4], scalar)
            jac[row, 2 * u + 1] = scalar[0]
        pos[u] = 0.0
        for a in range(SPLINE_DEGREE + 1):
            for b in range(SPLINE_DEGREE + 1):
                w = basis[u, 1, a] * basis[u, 3, b]
                for k in range(n_w):
                    for d in range(3):
                        pos[u, k, d] += w * traj[u, c, it + a, ia + b, k, d]


@numba.njit(**JIT_OPTIONS)
def _closest_linear(pa, pb):
    """The simulator's rule on the kept samples: (interval n, fraction s) of the smallest
    linearly interpolated distance between positions ``pa`` and ``pb`` (W, 3)."""
    best_sq = np.inf
    best_n = 0
    best_s = 0.0
    for n in range(pa.shape[0] - 1):
        dd = 0.0
        rd = 0.0
        r0sq = 0.0
        for d in range(3):
            r0 = pa[n, d] - pb[n, d]
            dr = pa[n + 1, d] - pb[n + 1, d] - r0
            dd += dr * dr
            rd += r0 * dr
            r0sq += r0 * r0
        s = 0.0
        if dd > 0.0:
            s = min(1.0, max(0.0, -rd / dd))
        d_sq = r0sq + 2.0 * s * rd + s * s * dd
        if d_sq < best_sq:
            best_sq, best_n, best_s = d_sq, n, s
    return best_n, best_s


@numba.njit(**JIT_OPTIONS)
def _pair_separation(p, codes, tab, basis, pos, with_jac, values, jac, states):
    """Pair p's separation (m) into ``values[2M + p]``: the linear selection refined on the
    cubic Hermite interpolant of the interval and its neighbours; ``with_jac`` its gradient
    by the envelope theorem, d|r(t*)|/dz = (r/|r|)·∂r(t*)/∂z. ``states`` (6, 6) is scratch."""
    m = codes.shape[0]
    traj, straight, h = tab.traj, tab.straight, tab.step_s
    ya0, ya1, yb0, yb1, grad, unit = states[0], states[1], states[2], states[3], states[4], \
        states[5]
    ka, kb = tab.pair_a[p], tab.pair_b[p]
    pa = pos[ka] if ka >= 0 else straight[-1 - ka, :, :3]
    pb = pos[kb] if kb >= 0 else straight[-1 - kb, :, :3]
    best_n, best_s = _closest_linear(pa, pb)
    best = np.inf
    out_n, out_s = best_n, best_s
    ca = codes[ka] if ka >= 0 else 0
    cb = codes[kb] if kb >= 0 else 0
    for n in range(max(0, best_n - 1), min(pa.shape[0] - 1, best_n + 2)):
        _state(traj, straight, ka, ca, basis, n, ya0)
        _state(traj, straight, ka, ca, basis, n + 1, ya1)
        _state(traj, straight, kb, cb, basis, n, yb0)
        _state(traj, straight, kb, cb, basis, n + 1, yb1)
        s0 = best_s if n == best_n else (1.0 if n < best_n else 0.0)
        dist, s = _hermite_min(ya0, ya1, yb0, yb1, h, s0, tab.n_newton)
        if dist < best:
            best, out_n, out_s = dist, n, s
    values[2 * m + p] = best
    if not with_jac:
        return
    h00, h10, h01, h11 = _herm(out_s, h)
    _state(traj, straight, ka, ca, basis, out_n, ya0)
    _state(traj, straight, ka, ca, basis, out_n + 1, ya1)
    _state(traj, straight, kb, cb, basis, out_n, yb0)
    _state(traj, straight, kb, cb, basis, out_n + 1, yb1)
    for d in range(3):
        unit[d] = (h00 * (ya0[d] - yb0[d]) + h10 * (ya0[3 + d] - yb0[3 + d])
                   + h01 * (ya1[d] - yb1[d]) + h11 * (ya1[3 + d] - yb1[3 + d])) \
            / max(best, 1e-12)
    for k, sign in ((ka, 1.0), (kb, -1.0)):
        if k < 0:
            continue
        it, ia = int(basis[k, 0, 0]), int(basis[k, 0, 1])
        for var in range(2):
            wt = basis[k, 2] if var == 0 else basis[k, 1]
            wa = basis[k, 3] if var == 0 else basis[k, 4]
            total = 0.0
            for n, weight_p, weight_v in ((out_n, h00, h10), (out_n + 1, h01, h11)):
                _sample(traj, k, codes[k], it, wt, ia, wa, n, grad)
                for d in range(3):
                    total += unit[d] * (weight_p * grad[d] + weight_v * grad[3 + d])
            jac[2 * m + p, 2 * k + var] += sign * total


@numba.njit(**JIT_OPTIONS)
def _evaluate(z, codes, tab, with_jac, values, jac):
    """Surrogate outcome of one unit point z (2M,) under strategy codes (M,) (module
    docstring of :mod:`trace_ocp.optimize.flown.mixed_surrogate`): ``values`` (2M + P,)
    receives the M energies (J), M peak speeds (m/s) and P pair separations (m), ``jac``
    (2M + P, 2M) their derivatives. A pair's UAV index ≥ 0 is a maneuvering UAV's slot,
    −1 − j straight UAV j's (``tab.straight`` (S, W, 6)).

    Positions are interpolated at every kept sample only to select each pair's closest
    interval; velocities and derivatives only on the intervals refined, derivatives only
    ``with_jac``."""
    m = codes.shape[0]
    # basis[u] rows: (it, ia, -, -), t-values, t-slopes, a-values, a-slopes.
    basis = np.zeros((m, 5, SPLINE_DEGREE + 1))
    pos = np.empty((m, tab.traj.shape[4], 3))
    jac[:] = 0.0
    _uav_values(z, codes, tab, with_jac, values, jac, basis, pos)
    states = np.empty((6, 6))
    for p in range(tab.pair_a.shape[0]):
        _pair_separation(p, codes, tab, basis, pos, with_jac, values, jac, states)


@numba.njit(**JIT_OPTIONS)
def evaluate_many(z, codes, tab, with_jac, values, jac):
    """:func:`_evaluate` at many unit points z (B, 2M) with strategy codes (B, M) into
    ``values`` (B, 2M + P) and ``jac`` (B, 2M + P, 2M)."""
    for b in range(z.shape[0]):
        _evaluate(z[b], codes[b], tab, with_jac, values[b], jac[b])
