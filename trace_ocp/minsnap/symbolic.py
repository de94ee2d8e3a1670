"""The eq. 23 solve as CasADi expressions (paper eqs. 22–23), for symbolic inputs.

The same assembly (:func:`~trace_ocp.minsnap.system.system_structure`) and the same
power-of-two Ruiz equilibration as the numeric path, on CasADi MX. The NLP graphs do not use
it (they state eq. 23 as Hermite equality constraints, ``optimize/ocp/problem.py``); the tests
use it to check that the symbolic solve and its derivatives agree with the numeric one.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from trace_ocp.minsnap.system import EQUILIBRATION_SWEEPS, N_COEF, system_structure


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
