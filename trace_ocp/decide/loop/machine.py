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
  duration (a neighbour first seen close is not kept waiting). The decision is the learned one under the compatibility rule, checked and repaired
  against both planned references (:mod:`~.compat`).
* MANEUVER, before the maneuver begins (t < t_d + t2), → MANEUVER on another plan (*switch*)
  when the decision from the newer estimates picks another strategy on ``switch_samples``
  consecutive samples (the hysteresis that keeps noise from flipping it). A plan that began is
  flown to its end: its commitment.
* MANEUVER → CRUISE (*return*) once the plan is back on the path; the reference then is the
  path, and a later conflict is decided anew.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, InFlightSettings, TraceConfig
from trace_ocp.decide.decide import CODE_NAME, NO_MANEUVER, DecisionBatch, DecisionPolicy
from trace_ocp.decide.loop.compat import planned_separation_m
from trace_ocp.encounter import detect_batch

__all__ = ["CRUISE", "MANEUVER", "LoopMachine"]

CRUISE, MANEUVER = 0, 1


class LoopMachine:
    """The loop state of F UAVs (rows) on mission paths ``path_p`` + ``path_v``·t (F, 3);
    decisions in ``dim`` (2: planar, 3) with ``models`` (a
    :class:`~.compat.CompatibleModels`); a decision waits for ``window`` samples of the
    estimate."""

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
        self.path_p, self.path_v, self.dim = path_p, path_v, dim
        self.models, self.settings, self.policy, self.config = models, settings, policy, config
        self.mode = np.full(n, CRUISE)
        self.code = np.full(n, NO_MANEUVER)
        self.begins_s = np.full(n, np.inf)
        self.back_s = np.full(n, np.inf)
        self.conflicts = np.zeros(n, dtype=int)
        self.disagreements = np.zeros(n, dtype=int)
        self.events: list[list[dict]] = [[] for _ in range(n)]
        self.tau_s = np.arange(config.n_outer_steps + 1) * config.outer_dt_s

    def step(self, t_s: float, est_p: np.ndarray, est_v: np.ndarray, count: np.ndarray
             ) -> dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """One sensor sample at t: the transitions of the module docstring. Returns the rows
        whose reference changes, with the new reference (pos, vel, acc) (T, 3) from t on."""
        d = self.dim
        own_p = self.path_p + self.path_v * t_s
        back = (self.mode == MANEUVER) & (t_s >= self.back_s)
        for row in np.flatnonzero(back):
            self._event(row, t_s, "return", None, None, None)
        self.mode[back], self.code[back] = CRUISE, NO_MANEUVER
        self.begins_s[back] = self.back_s[back] = np.inf
        det = detect_batch(own_p[:, :d], self.path_v[:, :d], est_p[:, :d], est_v[:, :d],
                           d_col=self.policy.radius_m(self.config),
                           horizon_s=self.config.horizon_s, config=self.config,
                           speed_limit_mps=self.config.sensed_speed_limit_mps)
        # The pivot the decision will take (DecisionPolicy): t_col at d_col, else t_min.
        at_d_col = detect_batch(own_p[:, :d], self.path_v[:, :d], est_p[:, :d], est_v[:, :d],
                                d_col=self.config.d_col_m, horizon_s=self.config.horizon_s,
                                config=self.config,
                                speed_limit_mps=self.config.sensed_speed_limit_mps)
        pivot = np.where(at_d_col.collision, at_d_col.t_col, at_d_col.t_min)
        warm = (count >= self.window) | ((count >= self.confirm) & (pivot <= self.urgent_s))
        conflict = det.collision & (pivot <= self.settings.act_t_col_s) & warm
        cruise = self.mode == CRUISE
        self.conflicts = np.where(cruise & conflict, self.conflicts + 1, 0)
        trigger = cruise & (self.conflicts >= self.confirm)
        pending = (self.mode == MANEUVER) & (t_s < self.begins_s) & warm & conflict
        rows = np.flatnonzero(trigger | pending)
        if rows.size == 0:
            return {}
        batch, index, scale = self._decide(rows, own_p, est_p, est_v)
        out = {}
        for i, row in enumerate(rows):
            b, k = batch[i], index[i]
            fresh = int(b.strategy[k])
            if fresh == NO_MANEUVER:
                continue
            if self.mode[row] == MANEUVER:
                same = fresh == self.code[row]
                self.disagreements[row] = 0 if same else self.disagreements[row] + 1
                if self.disagreements[row] < self.settings.switch_samples:
                    continue
                kind = "switch"
            else:
                kind = "decide"
            out[row] = self._commit(row, t_s, b, k, float(b.t3_s[k]), scale[i], kind)
        return out

    def _decide(self, rows: np.ndarray, own_p: np.ndarray, est_p: np.ndarray,
                est_v: np.ndarray) -> tuple[list[DecisionBatch], list[int], list[float]]:
        """Decisions of the rows with the plan check and its repair (module docstring of
        :mod:`~.compat`): per row, (the batch holding it, its index there, the scale)."""
        d = self.dim
        views = (own_p[rows, :d], self.path_v[rows, :d], est_p[rows, :d], est_v[rows, :d])
        first, sep = planned_separation_m(*views, self.models, self.policy, self.config)
        # d_safe, the margin, and the σ of this view's miss at the decision's t_col.
        target = (self.config.d_safe_m + self.settings.plan_margin_m
                  + self.settings.plan_margin_sigmas
                  * self.models.miss_sigma_m(np.nan_to_num(first.t3_s)))
        batch = [first] * rows.size
        index = list(range(rows.size))
        scale = [1.0] * rows.size
        need = np.flatnonzero(first.maneuvering & (sep < target))
        for factor in self.settings.repair_factors:
            if need.size == 0:
                break
            fixed, sep_f = planned_separation_m(*(x[need] for x in views),
                                                self.models.scaled(factor), self.policy,
                                                self.config)
            for j, i in enumerate(need):
                batch[i], index[i], scale[i] = fixed, j, factor
            need = need[~(fixed.maneuvering & (sep_f >= target[need]))]
        return batch, index, scale

    def _commit(self, row: int, t_s: float, batch: DecisionBatch, k: int, t_col_s: float,
                scale: float, kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        code = int(batch.strategy[k])
        pos, vel, acc = (x[k] for x in batch.reference(self.tau_s))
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
        return pos, vel, acc

    def _event(self, row: int, t_s: float, kind: str, code: int | None, t_col_s: float | None,
               scale: float | None, t2_s: float | None = None,
               attribute: float | None = None) -> None:
        event = {"t_s": round(t_s, 9), "event": kind}
        if code is not None:
            event |= {"strategy": CODE_NAME[code], "t_col_s": t_col_s, "t2_s": t2_s,
                      "attribute": attribute, "repair_scale": scale}
        self.events[row].append(event)

    def report(self, n_enc: int) -> tuple[list[list[dict]], list[list[list[str]]], np.ndarray]:
        """(events per encounter with the UAV index, strategies flown per UAV, re-decisions
        per encounter) for rows 2b, 2b + 1 = encounter b's UAVs."""
        events, strategies = [], []
        redecisions = np.zeros(n_enc, dtype=int)
        for b in range(n_enc):
            merged, flown = [], []
            for u in range(2):
                rows = self.events[2 * b + u]
                merged += [{"uav": u, **e} for e in rows]
                flown.append([e["strategy"] for e in rows if e["event"] != "return"])
                redecisions[b] += sum(e["event"] == "switch" for e in rows)
            events.append(sorted(merged, key=lambda e: (e["t_s"], e["uav"])))
            strategies.append(flown)
        return events, strategies, redecisions
