"""IPOPT over the reference simulator itself: the transcription of the flown NLPs.

The N-UAV mixed maneuver's fallback (:mod:`trace_ocp.optimize.flown.mixed`) and the bump family
(:mod:`trace_ocp.optimize.flown.bump`) pose their NLP on the flights: the variables are scaled to
the unit
box z ∈ [0, 1]^n, every evaluation of [f; g] is a batch of reference-simulator flights, and the
Jacobian is a finite difference of the flights in z. :class:`FlownNlp` holds what they share —
the memoised values, the finite-difference Jacobian (forward or central; one-sided at a bound,
and the other side where a flight lost control) — and :func:`flown_solver` wraps one in a
``casadi.Callback`` for IPOPT (limited-memory Hessian). A subclass only says how to fly a batch
of unit points (:meth:`FlownNlp.fly`).

CasADi (and the OCP package's solver cache) is imported only when a solver is built: the
mixed maneuver's enumeration needs IPOPT only on encounters where nothing else found a
flown-feasible maneuver, and importing CasADi with the OCP package costs a ``solve`` process
0.2–0.4 s (docs/multi-uav.md).
"""

from __future__ import annotations

from functools import lru_cache
from typing import Any

import numpy as np


class FlownNlp:
    """[f; g] of unit points by flights, memoised, with their finite-difference Jacobian.

    Subclasses set ``n_x`` (variables), ``n_g`` (constraint rows, g ≥ 0), ``fd_step_unit``
    (the step in z) and ``fd_central`` and implement :meth:`fly`."""

    n_x: int
    n_g: int
    fd_step_unit: float
    fd_central: bool

    def __init__(self) -> None:
        self._cache: dict[bytes, np.ndarray] = {}
        self._jac_cache: dict[bytes, np.ndarray] = {}

    def fly(self, z: np.ndarray) -> np.ndarray:
        """[f; g] rows (B, 1 + n_g) of unit points z (B, n_x); NaN rows where a flight lost
        control (IPOPT backs off a NaN trial)."""
        raise NotImplementedError

    def values(self, z: np.ndarray) -> np.ndarray:
        """[f; g] at one unit point (memoised)."""
        key = np.asarray(z, dtype=float).tobytes()
        if key not in self._cache:
            self._cache[key] = self.fly(np.asarray(z, dtype=float)[None])[0]
        return self._cache[key]

    def jacobian(self, z: np.ndarray) -> np.ndarray:
        """Finite differences of [f; g], (1 + n_g, n_x), in one flown batch: forward (backward
        at the upper bound) or central (one-sided at a bound); where one side lost control,
        the other side's one-sided difference (memoised)."""
        key = np.asarray(z, dtype=float).tobytes()
        if key in self._jac_cache:
            return self._jac_cache[key]
        h = self.fd_step_unit
        zc = np.clip(z, 0.0, 1.0)
        eye = np.eye(self.n_x)
        if self.fd_central:
            up = np.minimum(zc + h * eye, 1.0)
            down = np.maximum(zc - h * eye, 0.0)
        else:
            at_top = zc + h > 1.0
            up = np.where(at_top[:, None], zc, zc + h * eye)
            down = np.where(at_top[:, None], zc - h * eye, zc)
        # Forward differences repeat the centre in ``down``: fly each distinct point once.
        points = np.vstack([zc[None], up, down])
        unique, inverse = np.unique(points, axis=0, return_inverse=True)
        rows = self.fly(unique)[inverse.ravel()]
        centre, f_up, f_down = rows[0], rows[1:1 + self.n_x], rows[1 + self.n_x:]
        self._cache.setdefault(key, centre)
        step_up = np.diag(up) - zc
        step_down = zc - np.diag(down)
        ok_up, ok_down = np.isfinite(f_up).all(axis=1), np.isfinite(f_down).all(axis=1)
        hi = np.where(ok_up[:, None], f_up, centre)
        lo = np.where(ok_down[:, None], f_down, centre)
        span = np.where(ok_up, step_up, 0.0) + np.where(ok_down, step_down, 0.0)
        jac = ((hi - lo) / np.where(span > 0, span, 1.0)[:, None]).T
        jac = np.where(np.isfinite(jac), jac, 0.0)
        self._jac_cache[key] = jac
        return jac


@lru_cache(maxsize=1)
def _callbacks() -> tuple[type, type]:
    """The ``casadi.Callback`` classes of [f; g] and of its Jacobian, defined at first use
    (module docstring: CasADi is imported only when a solver is built)."""
    import casadi as ca

    class _Values(ca.Callback):
        def __init__(self, nlp: FlownNlp, name: str) -> None:
            ca.Callback.__init__(self)
            self.nlp = nlp
            self.construct(f"{name}_values", {"enable_fd": False})

        def get_n_in(self) -> int:
            return 1

        def get_n_out(self) -> int:
            return 1

        def get_sparsity_in(self, i: int) -> ca.Sparsity:
            return ca.Sparsity.dense(self.nlp.n_x, 1)

        def get_sparsity_out(self, i: int) -> ca.Sparsity:
            return ca.Sparsity.dense(1 + self.nlp.n_g, 1)

        def eval(self, arg: list) -> list:
            return [ca.DM(self.nlp.values(np.asarray(arg[0]).ravel()))]

        def has_jacobian(self) -> bool:
            return True

        def get_jacobian(self, name: str, inames: list, onames: list, opts: dict) -> ca.Callback:
            self._jac = _Jacobian(self.nlp, name, opts)  # kept alive by self
            return self._jac

    class _Jacobian(ca.Callback):
        def __init__(self, nlp: FlownNlp, name: str, opts: dict) -> None:
            ca.Callback.__init__(self)
            self.nlp = nlp
            self.construct(name, opts)

        def get_n_in(self) -> int:
            return 2

        def get_n_out(self) -> int:
            return 1

        def get_sparsity_in(self, i: int) -> ca.Sparsity:
            return ca.Sparsity.dense(self.nlp.n_x if i == 0 else 1 + self.nlp.n_g, 1)

        def get_sparsity_out(self, i: int) -> ca.Sparsity:
            return ca.Sparsity.dense(1 + self.nlp.n_g, self.nlp.n_x)

        def eval(self, arg: list) -> list:
            return [ca.DM(self.nlp.jacobian(np.asarray(arg[0]).ravel()))]

    return _Values, _Jacobian


def flown_solver(name: str, nlp: FlownNlp, ipopt_options: dict[str, Any]
                 ) -> tuple[Any, Any]:
    """IPOPT (limited-memory Hessian, bounds honoured exactly) on ``nlp``: min f s.t. g ≥ 0,
    z ∈ [0, 1]^n_x. Returns (solver, callback); keep the callback alive while solving."""
    import casadi as ca

    from trace_ocp.optimize.ocp import cache

    values_class, _ = _callbacks()
    values = values_class(nlp, name)
    x = ca.MX.sym("z", nlp.n_x)
    out = values(x)
    solver = cache.nlpsol(name, "ipopt", {"x": x, "f": out[0], "g": out[1:]}, {
        # A lost-control flight is NaN on purpose (IPOPT backs off); no warning per trial.
        "print_time": False, "error_on_fail": False, "show_eval_warnings": False,
        "ipopt": {"print_level": 0, "sb": "yes", "hessian_approximation": "limited-memory",
                  "bound_relax_factor": 0.0, "honor_original_bounds": "yes",
                  **ipopt_options}})
    return solver, values
