"""Many SLSQP runs advanced in lockstep through scipy's reverse-communication core.

Every step, each unfinished run takes one step of scipy's SLSQP core (the loop of
:func:`scipy.optimize.minimize`'s ``method="SLSQP"``), and all the points the runs ask for are
evaluated in one call of the caller's ``evaluate(rows, points, with_jac) → (f, df, g, dg)``.
The core is private API (scipy ≥ 1.16): :func:`lockstep_available` checks once per process
that it still reaches ``minimize``'s points bit for bit, and :func:`sequential` is the same
algorithm as one ``minimize`` per run. The mixed maneuver's surrogate NLPs use it
(:func:`trace_ocp.optimize.flown.mixed_surrogate.solve_lockstep`).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np
from scipy.optimize import minimize

try:  # scipy >= 1.16: SLSQP's reverse-communication core, one call per step
    from scipy.optimize._slsqplib import slsqp as _slsqp_step
except ImportError:  # pragma: no cover - older scipy: one minimize() per problem
    _slsqp_step = None


def lockstep(evaluate: Any, x: np.ndarray, n_con: int, max_iter: int, ftol: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """B SLSQP runs on [0, 1]^n from the rows of ``x`` (B, n), advanced together through
    scipy's reverse-communication core (:func:`solve_lockstep`); ``evaluate(rows, points,
    with_jac)`` returns (f, df, g, dg) of those runs at those points, g ≥ 0 the ``n_con``
    inequality rows. Returns (points (B, n), iterations (B,))."""
    assert _slsqp_step is not None
    n_b, n = x.shape
    f, df, g, dg = evaluate(list(range(n_b)), x)
    fx = f.tolist()
    grad = [df[k].copy() for k in range(n_b)]
    cons = [np.array(g[k]) for k in range(n_b)]
    normals = [np.asfortranarray(dg[k]) for k in range(n_b)]
    # The work array size of scipy's _minimize_slsqp (scipy 1.16-1.17).
    buffer_size = n * (n + 1) // 2 + 3 * n_con * n + 9 * n_con + 8 * n * n + 35 * n + 28
    buffers = [np.zeros(max(buffer_size, 1)) for _ in range(n_b)]
    indices = [np.zeros(max(n_con + 2 * n + 2, 1), dtype=np.int32) for _ in range(n_b)]
    mult = [np.zeros(max(1, n_con + 2 * n + 2)) for _ in range(n_b)]
    lower, upper = np.zeros(n), np.ones(n)
    states = [{"acc": ftol, "alpha": 0.0, "f0": 0.0, "gs": 0.0, "h1": 0.0,
               "h2": 0.0, "h3": 0.0, "h4": 0.0, "t": 0.0, "t0": 0.0,
               "tol": 10.0 * ftol, "exact": 0, "inconsistent": 0, "reset": 0,
               "iter": 0, "itermax": int(max_iter), "line": 0, "m": n_con, "meq": 0,
               "mode": 0, "n": n} for _ in range(n_b)]
    rows = [np.ascontiguousarray(x[k]) for k in range(n_b)]
    active = list(range(n_b))
    while active:
        asking = []
        for k in active:
            _slsqp_step(states[k], fx[k], grad[k], normals[k], cons[k], rows[k], mult[k],
                        lower, upper, buffers[k], indices[k])
            if abs(states[k]["mode"]) == 1:
                asking.append(k)
        if not asking:
            break
        for mode in (1, -1):  # objective and constraints; their gradients
            ask = [k for k in asking if states[k]["mode"] == mode]
            if not ask:
                continue
            f, df, g, dg = evaluate(ask, np.array([rows[k] for k in ask]), mode == -1)
            for j, k in enumerate(ask):
                if mode == 1:
                    fx[k] = float(f[j])
                    cons[k][:] = g[j]
                else:
                    grad[k] = df[j].copy()
                    normals[k][:] = dg[j]
        active = asking
    return np.array(rows), np.array([st["iter"] for st in states])


def lockstep_available() -> bool:
    """Whether scipy's private SLSQP core is there and still the algorithm of
    ``minimize(method="SLSQP")``: checked once per process (:func:`_core_matches_minimize`).
    A scipy whose private core moved or changed makes the enumeration fall back on one
    ``minimize`` per run (slower, the same results), never fail."""
    return _slsqp_step is not None and _core_matches_minimize(_slsqp_step)


@lru_cache(maxsize=4)
def _core_matches_minimize(step: Any) -> bool:
    """``step`` (the private core) drives two runs of a small constrained problem to the
    points that two ``minimize(method="SLSQP")`` calls reach, bit for bit."""
    assert step is _slsqp_step
    centre = np.array([[0.9, 0.2], [0.3, 0.8]])

    def evaluate(rows: list[int], points: np.ndarray, with_jac: bool = True
                 ) -> tuple[np.ndarray, ...]:
        d = points - centre[rows]
        f = np.sum(d * d, axis=1)
        df = 2.0 * d
        g = (1.0 - points[:, 0] - points[:, 1])[:, None]  # stay below x + y = 1
        dg = np.broadcast_to(np.array([[[-1.0, -1.0]]]), (len(rows), 1, 2)).copy()
        return f, df, g, dg

    x0 = np.array([[0.1, 0.1], [0.5, 0.0]])
    try:
        lock, _ = lockstep(evaluate, x0, 1, 50, 1e-10)
        seq, _ = sequential(evaluate, x0, 50, 1e-10)
    except Exception:  # any change of the private API means: do not use it
        return False
    return bool(np.array_equal(lock, seq))


def sequential(evaluate: Any, x: np.ndarray, max_iter: int, ftol: float
                ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`solve_lockstep`'s runs one after the other through ``minimize`` (points (B, n),
    iterations (B,))."""
    out, iterations = x.copy(), np.zeros(len(x), dtype=np.int64)
    for k in range(len(x)):
        def fun(p: np.ndarray, k: int = k) -> tuple[float, np.ndarray]:
            f, df, _, _ = evaluate([k], p[None])
            return float(f[0]), df[0]

        res = minimize(fun, x[k], jac=True, method="SLSQP", bounds=[(0.0, 1.0)] * x.shape[1],
                       constraints=[{"type": "ineq",
                                     "fun": lambda p, k=k: evaluate([k], p[None], False)[2][0],
                                     "jac": lambda p, k=k: evaluate([k], p[None])[3][0]}],
                       options={"maxiter": max_iter, "ftol": ftol})
        out[k], iterations[k] = res.x, res.nit
    return out, iterations

