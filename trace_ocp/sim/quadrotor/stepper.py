"""The reference simulator flown segment by segment, for a reference decided while flying.

:func:`~trace_ocp.sim.quadrotor.simulator.simulate` flies a reference known in advance. An
onboard loop (:mod:`trace_ocp.decide.loop`) decides its reference as it goes: at every sensor
sample it reads the flown states, and the reference of the next samples follows from them.
:class:`Stepper` keeps the state of F flights (the 12 states, the position loop's integrators,
the last good state) between calls and flies them one segment of outer ticks at a time, with
the very position-loop tick of :func:`simulate` (``simulator._outer_tick``), so that a
reference flown in segments gives :func:`simulate`'s flight bit for bit (tested).

Energy is eq. 25 over the ticks flown (:func:`energy_J`), separation the between-sample
minimum of :func:`~trace_ocp.sim.quadrotor.simulator.pair_min_separation` over the recorded
inner ticks.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.sim.quadrotor.dynamics import JIT_OPTIONS, params_from_config
from trace_ocp.sim.quadrotor.simulator import (
    RK4_SUBSTEPS,
    _energy_J,
    _outer_tick,
    _stop,
    _store,
    _trim_state,
    _upright,
)

__all__ = ["Stepper"]


@numba.njit(**JIT_OPTIONS)
def _start(X, ref_pos, ref_vel, ref_acc, P, pos, vel, eul, rates):
    for f in range(X.shape[0]):
        x = _trim_state(ref_pos[f], ref_vel[f], ref_acc[f], P)
        for i in range(12):
            X[f, i] = x[i]
        _store(x, 0, pos[f], vel[f], eul[f], rates[f])


@numba.njit(**JIT_OPTIONS)
def _advance(X, X_good, integ, lost, vmax_sq, k0, ref_pos, ref_vel, ref_acc, P, outer_dt, n_sub,
             n_rk, pos, vel, eul, rates, thr):
    """Fly F flights over the outer ticks k0 … k0 + K − 1 on references (F, K, 3)."""
    n_seg = ref_pos.shape[1]
    for f in range(X.shape[0]):
        if lost[f]:
            continue
        x = (X[f, 0], X[f, 1], X[f, 2], X[f, 3], X[f, 4], X[f, 5], X[f, 6], X[f, 7], X[f, 8],
             X[f, 9], X[f, 10], X[f, 11])
        x_good = (X_good[f, 0], X_good[f, 1], X_good[f, 2], X_good[f, 3], X_good[f, 4],
                  X_good[f, 5], X_good[f, 6], X_good[f, 7], X_good[f, 8], X_good[f, 9],
                  X_good[f, 10], X_good[f, 11])
        ix, iy, iz = integ[f, 0], integ[f, 1], integ[f, 2]
        v_sq = vmax_sq[f]
        n = k0 * n_sub
        for k in range(n_seg):
            if not _upright(x):
                _stop(x_good, (k0 + k - 1) * n_sub, pos[f], vel[f], eul[f], rates[f], thr[f])
                lost[f] = True
                break
            x_good = x
            x, ix, iy, iz, n, v_sq = _outer_tick(x, ix, iy, iz, ref_pos[f, k], ref_vel[f, k],
                                                 ref_acc[f, k], P, outer_dt, n_sub, n_rk, n,
                                                 pos[f], vel[f], eul[f], rates[f], thr[f], v_sq)
        for i in range(12):
            X[f, i] = x[i]
            X_good[f, i] = x_good[i]
        integ[f, 0], integ[f, 1], integ[f, 2] = ix, iy, iz
        vmax_sq[f] = v_sq


class Stepper:
    """F flights of ``n_outer`` position-loop ticks, flown segment by segment.

    ``Stepper(n_flights, n_outer, config)``; :meth:`start` puts every flight in trim on its
    reference at t = 0 (as :func:`simulate` does); :meth:`advance` flies the next K ticks on
    references (F, K, 3) at those ticks; the recorded inner-tick ``positions_m`` and
    ``velocities_mps`` (F, N+1, 3), ``thrusts_N`` (F, N, 4) fill as it goes. :attr:`k` is the
    next outer tick; :meth:`state` the flown position and velocity there.
    """

    def __init__(self, n_flights: int, n_outer: int, config: TraceConfig = DEFAULT_CONFIG,
                 rk4_substeps: int = RK4_SUBSTEPS) -> None:
        if n_flights < 1 or n_outer < 1:
            raise ValueError(f"n_flights, n_outer: must be >= 1, got {n_flights}, {n_outer}")
        self.config = config
        self.n_sub = config.inner_per_outer
        self.n_outer = int(n_outer)
        self.rk4_substeps = int(rk4_substeps)
        self.params = params_from_config(config)
        n = self.n_outer * self.n_sub
        self.positions_m = np.zeros((n_flights, n + 1, 3))
        self.velocities_mps = np.zeros((n_flights, n + 1, 3))
        self.euler_rad = np.zeros((n_flights, n + 1, 3))
        self.body_rates_radps = np.zeros((n_flights, n + 1, 3))
        self.thrusts_N = np.zeros((n_flights, n, 4))
        self._x = np.zeros((n_flights, 12))
        self._x_good = np.zeros((n_flights, 12))
        self._integ = np.zeros((n_flights, 3))
        self._vmax_sq = np.zeros(n_flights)
        self.lost_control = np.zeros(n_flights, dtype=np.bool_)
        self.k = -1

    def start(self, pos_m: np.ndarray, vel_mps: np.ndarray, acc_mps2: np.ndarray) -> None:
        """Trim every flight on its reference sample at t = 0, (F, 3) each."""
        refs = [np.ascontiguousarray(a, dtype=np.float64) for a in (pos_m, vel_mps, acc_mps2)]
        _start(self._x, *refs, self.params, self.positions_m, self.velocities_mps,
               self.euler_rad, self.body_rates_radps)
        self._x_good[:] = self._x
        self.k = 0

    def advance(self, pos_m: np.ndarray, vel_mps: np.ndarray, acc_mps2: np.ndarray) -> None:
        """Fly the outer ticks k … k + K − 1 on the reference samples (F, K, 3) there."""
        if self.k < 0:
            raise RuntimeError("Stepper.advance before start")
        refs = [np.ascontiguousarray(a, dtype=np.float64) for a in (pos_m, vel_mps, acc_mps2)]
        n_seg = refs[0].shape[1]
        if self.k + n_seg > self.n_outer:
            raise ValueError(f"pos_m: {n_seg} ticks from tick {self.k} pass the last "
                             f"({self.n_outer})")
        if not all(np.all(np.isfinite(r)) for r in refs):
            raise ValueError("pos_m: the reference must be finite")
        _advance(self._x, self._x_good, self._integ, self.lost_control, self._vmax_sq, self.k,
                 *refs, self.params, float(self.config.outer_dt_s), self.n_sub,
                 self.rk4_substeps, self.positions_m, self.velocities_mps, self.euler_rad,
                 self.body_rates_radps, self.thrusts_N)
        self.k += n_seg

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """The flown (position, velocity) (F, 3) at the next outer tick :attr:`k`."""
        i = self.k * self.n_sub
        return self.positions_m[:, i].copy(), self.velocities_mps[:, i].copy()

    def finish(self) -> None:
        """After the last tick: a flight whose final state is not finite lost control."""
        self.lost_control |= ~np.all(np.isfinite(self._x), axis=1)

    def energy_J(self, n_outer: np.ndarray | int | None = None) -> np.ndarray:
        """Eq. 25 of each flight over its first ``n_outer`` ticks (default all), +inf where
        control was lost; (F,)."""
        n_ticks = np.broadcast_to(self.n_outer if n_outer is None else n_outer,
                                  self.lost_control.shape)
        out = np.empty(self.lost_control.shape)
        for f, ticks in enumerate(n_ticks):
            out[f] = _energy_J(self.thrusts_N[f, : int(ticks) * self.n_sub][None], self.config)[0]
        return np.where(self.lost_control, np.inf, out)

    def max_speed_mps(self) -> np.ndarray:
        """The largest |v| at the inner ticks flown, +inf where control was lost; (F,)."""
        return np.where(self.lost_control, np.inf, np.sqrt(self._vmax_sq))


def horizon_ticks(horizon_s: float, config: TraceConfig = DEFAULT_CONFIG) -> int:
    """Outer ticks in ``horizon_s`` (a multiple of outer_dt_s to 1e-9)."""
    ticks = horizon_s / config.outer_dt_s
    if not (math.isfinite(ticks) and abs(ticks - round(ticks)) < 1e-9 and round(ticks) >= 1):
        raise ValueError(f"horizon_s: must be a positive multiple of outer_dt_s "
                         f"({config.outer_dt_s} s), got {horizon_s!r}")
    return round(ticks)
