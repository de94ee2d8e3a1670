"""The onboard state of the decision in flight and its transitions (docs/inflight.md).

Each UAV holds a small explicit state: its **mode** (CRUISE on its mission path, MANEUVER on a
committed plan), the plan's strategy, since when it flies it (the decision time t_d), when the
maneuver begins (t_d + t2) and when it is back on its path (t_d + t4 for SC/DC/AC: P4 lies on
the path, eq. 20; t_d + t_end for BP), and two hysteresis counters. At every sensor sample:

* CRUISE → MANEUVER (*decide*) when eq. 4, from its own path against the estimate of the
  neighbour, predicts a conflict within the policy's detection radius, with the maneuver's
  pivot (t_col at d_col, else the time of closest approach: the decision's t3) at most
  ``act_t_col_s``, on ``confirm_samples`` consecutive samples, with a full estimate
  window, or without one when the conflict is closer than ``act_t_col_s`` less the window's
  duration (a neighbour first seen close is not kept waiting). The decision is the learned
  one under the compatibility rule, checked and repaired against both planned references
  (:mod:`~.compat`).
* MANEUVER, before the maneuver begins (t < t_d + t2), → MANEUVER on another plan (*switch*)
  when the decision from the newer estimates picks another strategy on ``switch_samples``
  consecutive samples (the hysteresis that keeps noise from flipping it). A plan that began is
  flown to its end: its commitment.
* CRUISE, a conflict confirmed but no maneuver window (too close: eq. 15's μ·t_col < t2_min):
  the UAV keeps its path and logs *hold* once with the decision's note.
* MANEUVER → CRUISE (*return*) once the plan is back on the path; the reference then is the
  path, and a later conflict is decided anew.
* With more than one neighbour (K > 1), every neighbour is predicted and the most urgent
  conflict (the smallest pivot) is the one decided; the monitor watches all neighbours and
  escapes from the worst. :func:`~.fly.fly_in_flight` flies more than two UAVs with the joint
  decision of a conflict cluster instead (:mod:`~.cluster`, :mod:`~.joint`), which resolves
  every conflict of a UAV with one plan.
* *escape* (a re-decision inside a flown plan, and for ``look_ahead_s`` after one): the monitor
  predicts the neighbour over the next ``look_ahead_s`` — on a plan, as this UAV planned it
  corrected by the estimate's difference from that plan now (position, and velocity carried
  forward); else its estimate at constant velocity — against the UAV's own reference; when
  they come closer than d_safe − ``escalate_margin_m`` on ``confirm_samples`` consecutive
  samples (the two views' plans did not match, or the pair re-converges after a short
  maneuver), the UAV adds to its reference a smooth bump (the
  minimum-snap profile of trace_ocp.maneuvers.bump, 0 → 1 → 0 with zero end derivatives) of
  the shortfall to d_safe, away from the predicted closest point, peaking there; it keeps its
  plan and its return. Both UAVs move away from each other, each by the whole shortfall:
  compatible without agreeing.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, InFlightSettings, TraceConfig
from trace_ocp.decide.decide import (
    CODE_NAME,
    NO_MANEUVER,
    DecisionBatch,
    DecisionPolicy,
    decides_in_3d,
)
from trace_ocp.decide.loop.compat import Planned, planned_separation_m
from trace_ocp.encounter import detect_batch

__all__ = ["CRUISE", "MANEUVER", "Change", "LoopMachine"]

CRUISE, MANEUVER = 0, 1
# A change of one UAV's reference: ("set" | "add", pos, vel, acc), (T, 3) each from now on.
Change = tuple[str, np.ndarray, np.ndarray, np.ndarray]


class LoopMachine:
    """The loop state of F UAVs (rows), each with K neighbours, on mission paths ``path_p`` +
    ``path_v``·t (F, 3);
    decisions in ``dim`` (2: planar, 3) with ``models`` (a
    :class:`~.compat.CompatibleModels`); a decision waits for ``window`` samples of the
    estimate. Models that can choose AC decide on the flown 3-D states whatever ``dim``:
    given planar states they would lift them to their own level altitude
    (:func:`trace_ocp.scenario.lift_states`), not the one the UAVs fly at."""

    def __init__(self, path_p: np.ndarray, path_v: np.ndarray, dim: int, models: Any,
                 settings: InFlightSettings, policy: DecisionPolicy,
                 config: TraceConfig = DEFAULT_CONFIG, window: int = 1) -> None:
        n = path_p.shape[0]
        self.window = int(window)
        # Exact views need no confirmation: a conflict seen once is there.
        self.confirm = 1 if self.window == 1 else settings.confirm_samples
        # A full window is awaited unless the conflict is closer than one first seen at
        # act_t_col_s would be once its window is full.
        self.urgent_s = settings.act_t_col_s - (self.window - 1) / settings.sensor_rate_hz
        self.path_p, self.path_v = path_p, path_v
        self.dim = 3 if decides_in_3d(models) else dim
        self.models, self.settings, self.policy, self.config = models, settings, policy, config
        self.mode = np.full(n, CRUISE)
        self.code = np.full(n, NO_MANEUVER)
        self.begins_s = np.full(n, np.inf)
        self.back_s = np.full(n, np.inf)
        self.conflicts = np.zeros(n, dtype=int)
        self.alarms = np.zeros(n, dtype=int)
        # The earliest next escape (after the last one's peak) and the end of the last one.
        self.escape_ready_s = np.full(n, -np.inf)
        # Per row with a committed plan: (its time, the other's planned position and velocity
        # (T, 3) from then), the monitor's prediction of the other.
        self.other_plan: dict[int, tuple[float, np.ndarray, np.ndarray]] = {}
        self.escaped_s = np.full(n, -np.inf)
        # The neighbour each row's plan was decided against (its index among the K).
        self.partner = np.full(n, -1)
        self.disagreements = np.zeros(n, dtype=int)
        self.held = np.zeros(n, dtype=bool)
        self.events: list[list[dict]] = [[] for _ in range(n)]
        self.tau_s = np.arange(config.n_outer_steps + 1) * config.outer_dt_s

    def step(self, t_s: float, est_p: np.ndarray, est_v: np.ndarray, count: np.ndarray,
             own_future_m: np.ndarray | None = None) -> dict[int, Change]:
        """One sensor sample at t: the transitions of the module docstring, each UAV (row)
        against its K neighbours: estimates ``est_p``, ``est_v`` (F, K, 3) from ``count``
        (F, K) samples. ``own_future_m`` (F, L, 3): each UAV's reference at the next L
        position-loop ticks from t (the monitor's look-ahead). Returns the rows whose
        reference changes: (``"set"``, pos, vel, acc) a new reference from t on, or (``"add"``,
        pos, vel, acc) an escape bump to add to it, (T, 3) each."""
        d = self.dim
        n, k_nbr = est_p.shape[:2]
        # A neighbour seen faster than the sensed envelope (mid-maneuver, or through noise) is
        # taken at the envelope's limit: the decision refuses faster states
        # (envelope.check_velocities), and no such speed is flown.
        speed = np.sqrt(np.sum(est_v * est_v, axis=-1, keepdims=True))
        limit = self.config.sensed_speed_limit_mps
        est_v = np.where(speed > limit, est_v * (limit / np.maximum(speed, limit)), est_v)
        own_p = self.path_p + self.path_v * t_s
        back = (self.mode == MANEUVER) & (t_s >= self.back_s)
        for row in np.flatnonzero(back):
            self._event(row, t_s, "return", None, None, None)
        self.mode[back], self.code[back] = CRUISE, NO_MANEUVER
        self.begins_s[back] = self.back_s[back] = np.inf
        own = np.repeat(own_p[:, :d], k_nbr, axis=0)
        own_v = np.repeat(self.path_v[:, :d], k_nbr, axis=0)
        seen_p, seen_v = est_p[..., :d].reshape(-1, d), est_v[..., :d].reshape(-1, d)
        det = detect_batch(own, own_v, seen_p, seen_v, d_col=self.policy.radius_m(self.config),
                           horizon_s=self.config.horizon_s, config=self.config,
                           speed_limit_mps=self.config.sensed_speed_limit_mps)
        # The pivot the decision will take (DecisionPolicy): t_col at d_col, else t_min.
        at_d_col = detect_batch(own, own_v, seen_p, seen_v, d_col=self.config.d_col_m,
                                horizon_s=self.config.horizon_s, config=self.config,
                                speed_limit_mps=self.config.sensed_speed_limit_mps)
        pivot = np.where(at_d_col.collision, at_d_col.t_col, at_d_col.t_min).reshape(n, k_nbr)
        warm = (count >= self.window) | ((count >= self.confirm) & (pivot <= self.urgent_s))
        conflict = (det.collision.reshape(n, k_nbr) & (pivot <= self.settings.act_t_col_s)
                    & warm)
        # The most urgent conflict is the one decided (the others are the monitor's; the
        # joint decision of cluster.py resolves them all).
        urgent = np.argmin(np.where(conflict, pivot, np.inf), axis=1)
        conflict = conflict.any(axis=1)
        cruise = self.mode == CRUISE
        self.conflicts = np.where(cruise & conflict, self.conflicts + 1, 0)
        trigger = cruise & (self.conflicts >= self.confirm)
        pending = (self.mode == MANEUVER) & (t_s < self.begins_s) & conflict
        pending &= urgent == self.partner
        rows = np.flatnonzero(trigger | pending)
        out: dict[int, Change] = {}
        if rows.size:
            j = urgent[rows]
            self._decisions(out, rows, t_s, own_p, est_p[rows, j], est_v[rows, j], j)
        if own_future_m is not None:
            self._monitor(out, t_s, own_future_m, est_p, est_v, count)
        return out

    def _decisions(self, out: dict[int, Change], rows: np.ndarray, t_s: float,
                   own_p: np.ndarray, est_p: np.ndarray, est_v: np.ndarray,
                   neighbour: np.ndarray) -> None:
        """Decide the rows against one neighbour each (its estimates (R, 3), its index)."""
        decided = self._decide(rows, own_p, est_p, est_v)
        for i, (row, (planned, k, scale)) in enumerate(zip(rows, decided, strict=True)):
            b = planned.batch
            fresh = int(b.strategy[k])
            if fresh == NO_MANEUVER:
                if self.mode[row] == CRUISE and not self.held[row]:
                    # Once: the conflict is there but no maneuver fits (the decision's note).
                    self._event(row, t_s, "hold", None, None, None)
                    self.events[row][-1]["note"] = b.notes[k]
                    self.held[row] = True
                continue
            if self.mode[row] == MANEUVER:
                same = fresh == self.code[row]
                self.disagreements[row] = 0 if same else self.disagreements[row] + 1
                if self.disagreements[row] < self.settings.switch_samples:
                    continue
                kind = "switch"
            else:
                kind = "decide"
            self._commit(row, t_s, b, k, float(b.t3_s[k]), scale, kind)
            out[row] = ("set", *(x[k] for x in planned.own))
            self.other_plan[row] = (t_s, *(x[k] for x in planned.other))
            self.partner[row] = neighbour[i]

    def _monitor(self, out: dict[int, Change], t_s: float, own_future_m: np.ndarray,
                 est_p: np.ndarray, est_v: np.ndarray, count: np.ndarray) -> None:
        """The escape of the module docstring on rows that fly a plan (or just left one)."""
        config = self.config
        n_look = own_future_m.shape[1]
        tau = np.arange(n_look) * config.outer_dt_s
        other = est_p[:, :, None, :] + est_v[:, :, None, :] * tau[None, None, :, None]
        for row, (t0, plan_p, plan_v) in self.other_plan.items():
            # The partner's plan as this UAV planned it, corrected by what it is seen to do.
            k = round((t_s - t0) / config.outer_dt_s)
            if self.mode[row] != MANEUVER or k + n_look > plan_p.shape[0]:
                continue
            j = self.partner[row]
            ahead = plan_p[k:k + n_look]
            other[row, j] = (ahead + (est_p[row, j] - plan_p[k])
                             + (est_v[row, j] - plan_v[k]) * tau[:, None])
        self._escape(out, t_s, own_future_m[:, None] - other, count, tau)

    def _escape(self, out: dict[int, Change], t_s: float, gap: np.ndarray, count: np.ndarray,
                tau: np.ndarray, also_alarms: np.ndarray | None = None) -> None:
        """The escapes of the monitor (module docstring) from ``gap`` (F, K, L, 3), each row's
        own look-ahead minus each neighbour's predicted one at the look-ahead times ``tau``
        (L,), with ``count`` (F, K) samples per neighbour; ``also_alarms`` (F, K): neighbours
        that alarm outside a plan too (the joint decision's committed ones)."""
        from trace_ocp.maneuvers.bump import profile

        st, config = self.settings, self.config
        n, n_look = gap.shape[0], gap.shape[2]
        gap[..., 2] = np.where(self.dim == 2, 0.0, gap[..., 2])
        dist = np.sqrt(np.sum(gap * gap, axis=-1)).reshape(n, -1)
        flat = dist.argmin(axis=1)
        worst, i = np.divmod(flat, n_look)
        closest = dist[np.arange(n), flat]
        seen = count[np.arange(n), worst]
        alarm = (closest < config.d_safe_m - st.escalate_margin_m) & (seen >= self.confirm)
        active = (self.mode == MANEUVER) | (t_s <= self.escaped_s + st.look_ahead_s)
        if also_alarms is not None:
            active |= also_alarms[np.arange(n), worst]
        alarm &= active
        self.alarms = np.where(alarm, self.alarms + 1, 0)
        fire = (self.alarms >= self.confirm) & (t_s >= self.escape_ready_s)
        for row in np.flatnonzero(fire):
            if row in out:
                continue
            away = gap[row, worst[row], i[row]].copy()
            norm = float(np.linalg.norm(away))
            if norm < 1e-9:  # on top of each other: to the own left
                away = np.array([-self.path_v[row, 1], self.path_v[row, 0], 0.0])
                norm = float(np.linalg.norm(away))
            size = min(config.d_safe_m + st.plan_margin_m - float(closest[row]), st.escape_max_m)
            t_peak = max(float(tau[i[row]]), st.escape_rise_s)
            t_end = t_peak + st.escape_hold_s
            grid = self.tau_s[self.tau_s <= t_end + 1e-9]
            beta = [profile(grid, 0.0, t_peak, t_end, order=k)[:, None] for k in range(3)]
            delta = away / norm * size
            out[row] = ("add", delta * beta[0], delta * beta[1], delta * beta[2])
            self.escape_ready_s[row] = t_s + t_peak
            self.escaped_s[row] = t_s + t_end
            if self.mode[row] == MANEUVER:
                self.back_s[row] = max(self.back_s[row], t_s + t_end)
            self.alarms[row] = 0
            self._event(row, t_s, "escape", None, None, None)
            self.events[row][-1] |= {"offset_m": round(size, 6), "t_peak_s": t_peak}

    def _decide(self, rows: np.ndarray, own_p: np.ndarray, est_p: np.ndarray,
                est_v: np.ndarray) -> list[tuple[Planned, int, float]]:
        """Decisions of the rows with the plan check and its repair (module docstring of
        :mod:`~.compat`): per row, (the checked decisions holding it, its index there, the
        repair's scale)."""
        d = self.dim
        views = (own_p[rows, :d], self.path_v[rows, :d], est_p[:, :d], est_v[:, :d])
        first = planned_separation_m(*views, self.models, self.policy, self.config)
        # d_safe, the margin, and the σ of this view's miss at the decision's t_col.
        target = (self.config.d_safe_m + self.settings.plan_margin_m
                  + self.settings.plan_margin_sigmas
                  * self.models.miss_sigma_m(np.nan_to_num(first.batch.t3_s)))
        out = [(first, i, 1.0) for i in range(rows.size)]
        need = np.flatnonzero(first.batch.maneuvering & (first.separation_m < target))
        for factor in self.settings.repair_factors:
            if need.size == 0:
                break
            fixed = planned_separation_m(*(x[need] for x in views), self.models.scaled(factor),
                                         self.policy, self.config)
            for j, i in enumerate(need):
                out[i] = (fixed, j, factor)
            need = need[~(fixed.batch.maneuvering & (fixed.separation_m >= target[need]))]
        return out

    def _commit(self, row: int, t_s: float, batch: DecisionBatch, k: int, t_col_s: float,
                scale: float, kind: str) -> None:
        code = int(batch.strategy[k])
        if batch.bumping[k]:
            back = float(batch.bump_params[k, 1])
        else:
            back = float(batch.times_s[k, 3])
        self.mode[row], self.code[row] = MANEUVER, code
        self.begins_s[row] = t_s + float(batch.t2_s[k])
        self.back_s[row] = t_s + back
        self.disagreements[row] = 0
        self._event(row, t_s, kind, code, t_col_s, scale, float(batch.t2_s[k]),
                    float(batch.attribute[k]))

    def _event(self, row: int, t_s: float, kind: str, code: int | None, t_col_s: float | None,
               scale: float | None, t2_s: float | None = None,
               attribute: float | None = None) -> None:
        event = {"t_s": round(t_s, 9), "event": kind}
        if code is not None:
            event |= {"strategy": CODE_NAME[code], "t_col_s": t_col_s, "t2_s": t2_s,
                      "attribute": attribute, "repair_scale": scale}
        self.events[row].append(event)

    def report(self, n_enc: int, n_uav: int = 2
               ) -> tuple[list[list[dict]], list[list[list[str]]], np.ndarray]:
        """(events per encounter with the UAV index, strategies flown per UAV, re-decisions
        per encounter) for rows b·U … b·U + U − 1 = encounter b's UAVs."""
        events, strategies = [], []
        redecisions = np.zeros(n_enc, dtype=int)
        for b in range(n_enc):
            merged, flown = [], []
            for u in range(n_uav):
                rows = self.events[n_uav * b + u]
                merged += [{"uav": u, **e} for e in rows]
                flown.append([e.get("strategy", "escape") for e in rows
                              if e["event"] in ("decide", "switch", "escape")])
                redecisions[b] += sum(e["event"] in ("switch", "escape") for e in rows)
            events.append(sorted(merged, key=lambda e: (e["t_s"], e["uav"])))
            strategies.append(flown)
        return events, strategies, redecisions
