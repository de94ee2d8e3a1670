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
algebra that :func:`minimum_snap_casadi` evaluates on CasADi expressions; the tests compare the
two. (The NLP graphs state eq. 23 as Hermite equality constraints instead, using only
:data:`FALLING` and :data:`N_COEF` from here: ``optimize/ocp/problem.py``.)

Long waypoint lists. The system is banded: ordered knot by knot (the conditions at knot m touch
only segments m − 1 and m), it has 4 sub- and 4 super-diagonals. Up to
:data:`DENSE_MAX_SEGMENTS` segments (TRACE's maneuvers have 4) the batch goes through one stacked
dense LU, as before; longer lists are solved banded (LAPACK ``gbsv`` through
``scipy.linalg.solve_banded``, partial pivoting) in O(n) time and memory, with the same Ruiz
factors and the same residual check; the two agree to ~1e-13 of the coefficients' size where
both apply. A call holds at most :data:`MAX_SEGMENTS` segments in all (batch × segments).

The package by role: :mod:`~trace_ocp.minsnap.system` (the eq. 23 structure, matrix and
equilibration, numpy only), :mod:`~trace_ocp.minsnap.numeric` (checked inputs, dense and banded
solves, trajectories and the compiled evaluation; what the simulator flies) and
:mod:`~trace_ocp.minsnap.symbolic` (the same solve on CasADi MX). Every public name is
importable from ``trace_ocp.minsnap``.
"""

from __future__ import annotations

from trace_ocp.minsnap.numeric import (
    DENSE_CHUNK,
    DENSE_MAX_SEGMENTS,
    MAX_SEGMENTS,
    RESIDUAL_TOL,
    TIME_TOL_S,
    MinSnapBatch,
    MinSnapConditioningError,
    MinSnapTrajectory,
    condition_numbers,
    minimum_snap,
    minimum_snap_batch,
)
from trace_ocp.minsnap.symbolic import MinSnapCasadi, minimum_snap_casadi
from trace_ocp.minsnap.system import (
    BANDED_LOWER,
    BANDED_UPPER,
    CONTINUOUS_DERIVATIVES,
    DENSE_HELPER_MAX_SEGMENTS,
    EQUILIBRATION_SWEEPS,
    FALLING,
    MAX_DERIVATIVE,
    N_COEF,
    POLY_DEGREE,
    ZERO_END_DERIVATIVES,
    BandedStructure,
    SystemStructure,
    banded_structure,
    equilibrate,
    system_matrix,
    system_structure,
)

__all__ = [
    "BANDED_LOWER",
    "BANDED_UPPER",
    "CONTINUOUS_DERIVATIVES",
    "DENSE_CHUNK",
    "DENSE_HELPER_MAX_SEGMENTS",
    "DENSE_MAX_SEGMENTS",
    "EQUILIBRATION_SWEEPS",
    "FALLING",
    "MAX_DERIVATIVE",
    "MAX_SEGMENTS",
    "N_COEF",
    "POLY_DEGREE",
    "RESIDUAL_TOL",
    "TIME_TOL_S",
    "ZERO_END_DERIVATIVES",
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
