"""The onboard state of the decision in flight among more than two UAVs (docs/inflight.md
"N UAVs"): the pairwise machine's transitions (:mod:`~.machine`) on the joint decision of a
conflict cluster (:mod:`~.joint`).

Each UAV holds a *replica* of the whole encounter's decisions as its own views give them: for
every UAV it sees, the plan it computed for it (its positions over the joint grid, when it
begins and when it is back on its path) and the clusters those plans belong to. At every
sensor sample, from its views (its own flown state exactly, the neighbours' estimates), it:

* drops the plans that are back on their paths (*return* for its own);
* builds the conflict graph (:func:`~.joint.conflict_graph`, and
  :func:`~.joint.planned_conflicts` for the pairs with a UAV on a plan that began) and counts
  each pair's triggers on consecutive samples (``confirm_samples``; 1 with exact views);
* plans every cluster that holds a confirmed trigger or a pending plan, with the joint rule,
  against the UAVs on a plan that began outside it (their plans as this replica holds them)
  and the cruising outsiders;
* commits a cluster with a confirmed trigger and no pending plan (*decide*); replaces a pending
  cluster's plan when a new pair triggers in it, or when the joint choice (its edges and their
  strategies) differs from the committed one on ``switch_samples`` consecutive samples
  (*switch*, the hysteresis); members left out return to their paths;
* a cluster whose first plan began is flown to its end (its commitment). A pair with a UAV on
  such a plan that triggers is planned *on top* of those plans (*switch*, ``stacked``): their
  UAVs add their own bumps, none is withdrawn; once per pair: a cluster answers for the pairs
  it planned and cleared (a stacked one for all it planned), and those do not trigger again;
* flies its own row of its replica: its mission path plus its own displacement (``set``; a
  stacked bump is added, ``add``).

The monitor is the pairwise loop's (escape bump of the shortfall), with every neighbour
predicted on the plan this replica holds for it, corrected by what it is seen to do, and at
constant velocity when none; a cruising UAV escapes too when the threat flies a committed plan.

With exact views every UAV's views are the same (each sees the others' flown states, and its
own, exactly), so all replicas are equal: they are computed once per encounter (``shared``),
which gives the flights of one replica per UAV bit for bit (tested).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, InFlightSettings, TraceConfig
from trace_ocp.decide.decide import BP_CODE, CODE_NAME, NO_MANEUVER, DecisionPolicy
from trace_ocp.decide.loop.joint import (
    ClusterRequest,
    JointPlan,
    components,
    conflict_graph,
    plan_clusters,
    plan_grid_s,
    planned_conflicts,
)
from trace_ocp.decide.loop.machine import CRUISE, MANEUVER, Change, LoopMachine

__all__ = ["ClusterMachine"]

SPACE_DIM = 3


@dataclass
class _Plan:
    """A UAV's plan in a replica: since ``t0_s``, its positions and velocities (T, 3) on the
    position-loop ticks; when it begins and is back on its path (absolute s); its cluster."""

    t0_s: float
    pos: np.ndarray
    vel: np.ndarray
    begins_s: float
    back_s: float
    cluster: int


@dataclass
class _Cluster:
    """A committed joint plan in a replica: its members, its joint choice (edges and their
    strategies), when its first maneuver begins, the pairs it planned (edges and links) and
    the hysteresis counter."""

    members: tuple[int, ...]
    choice: tuple
    begins_s: float
    pairs: frozenset = frozenset()
    disagreements: int = 0


class _Replica:
    """One UAV's (or, with exact views, every UAV's) view of an encounter's decisions."""

    def __init__(self, enc: int, observers: tuple[int, ...], n_uav: int) -> None:
        self.enc, self.observers, self.n_uav = enc, observers, n_uav
        self.plans: dict[int, _Plan] = {}
        self.clusters: dict[int, _Cluster] = {}
        self.counters = np.zeros(n_uav * (n_uav - 1) // 2, dtype=int)
        self.next_id = 0

    def committed(self, t_s: float) -> np.ndarray:
        """(N,) the UAVs on a plan of a cluster that began."""
        out = np.zeros(self.n_uav, dtype=bool)
        for u, plan in self.plans.items():
            out[u] = t_s >= self.clusters[plan.cluster].begins_s
        return out

    def drop(self, u: int) -> None:
        plan = self.plans.pop(u, None)
        if plan is not None and not any(p.cluster == plan.cluster for p in self.plans.values()):
            self.clusters.pop(plan.cluster, None)


class ClusterMachine(LoopMachine):
    """The loop state of B encounters of N > 2 UAVs (rows b·N + u), module docstring; the
    pairwise machine's settings, counters, events and report (:class:`~.machine.LoopMachine`).
    ``shared``: one replica per encounter (exact views), else one per UAV."""

    def __init__(self, n_enc: int, n_uav: int, path_p: np.ndarray, path_v: np.ndarray,
                 dim: int, models: Any, settings: InFlightSettings, policy: DecisionPolicy,
                 config: TraceConfig = DEFAULT_CONFIG, window: int = 1,
                 shared: bool = True) -> None:
        super().__init__(path_p, path_v, dim, models, settings, policy, config, window)
        self.n_uav = n_uav
        # The joint plans' grid (joint.plan_grid_s), longer than the pairwise plans'.
        self.tau_s = plan_grid_s(settings, config)
        self.replicas = [_Replica(b, tuple(range(n_uav)), n_uav) for b in range(n_enc)] \
            if shared else [_Replica(b, (u,), n_uav) for b in range(n_enc)
                            for u in range(n_uav)]
        self.replica_of = np.empty(n_enc * n_uav, dtype=int)
        for r, rep in enumerate(self.replicas):
            self.replica_of[[rep.enc * n_uav + u for u in rep.observers]] = r

    def _view(self, rep: _Replica, p_true: np.ndarray, v_true: np.ndarray, est_p: np.ndarray,
              est_v: np.ndarray, count: np.ndarray) -> tuple[np.ndarray, ...]:
        """The replica's states of all N UAVs (N, 3) and the samples behind each (N,)."""
        n, base = self.n_uav, rep.enc * self.n_uav
        if len(rep.observers) > 1:
            rows = slice(base, base + n)
            return p_true[rows], v_true[rows], np.full(n, self.window)
        o = rep.observers[0]
        others = [u for u in range(n) if u != o]
        p, v = np.empty((n, SPACE_DIM)), np.empty((n, SPACE_DIM))
        c = np.empty(n, dtype=int)
        p[o], v[o], c[o] = p_true[base + o], v_true[base + o], self.window
        p[others], v[others], c[others] = est_p[base + o], est_v[base + o], count[base + o]
        return p, v, c

    def step(self, t_s: float, est_p: np.ndarray, est_v: np.ndarray, count: np.ndarray,
             own_future_m: np.ndarray | None = None, *,
             own_state: tuple[np.ndarray, np.ndarray] | None = None) -> dict[int, Change]:
        """One sensor sample (module docstring): the estimates (F, N − 1, 3) of every row's
        neighbours in UAV order, ``own_state`` the flown (positions, velocities) (F, 3)."""
        if own_state is None:
            raise ValueError("own_state: the joint decision needs the UAVs' own flown states")
        speed = np.sqrt(np.sum(est_v * est_v, axis=-1, keepdims=True))
        limit = self.config.sensed_speed_limit_mps
        est_v = np.where(speed > limit, est_v * (limit / np.maximum(speed, limit)), est_v)
        p_true, v_true = own_state
        speed = np.sqrt(np.sum(v_true * v_true, axis=-1, keepdims=True))
        v_true = np.where(speed > limit, v_true * (limit / np.maximum(speed, limit)), v_true)
        out: dict[int, Change] = {}
        back = (self.mode == MANEUVER) & (t_s >= self.back_s)
        for row in np.flatnonzero(back):
            self._event(row, t_s, "return", None, None, None)
        self.mode[back], self.code[back] = CRUISE, NO_MANEUVER
        self.begins_s[back] = self.back_s[back] = np.inf
        requests, owners = [], []
        for r, rep in enumerate(self.replicas):
            for u in [u for u, plan in rep.plans.items() if t_s >= plan.back_s]:
                rep.drop(u)
            p, v, c = self._view(rep, p_true, v_true, est_p, est_v, count)
            committed = rep.committed(t_s)
            graph = conflict_graph(p, v, ~committed, c, self.window, self.dim, self.settings,
                                   self.policy, self.config)
            planned = p[:, None, :] + v[:, None, :] * self.tau_s[None, :, None]
            for u in np.flatnonzero(committed):
                planned[u] = self._ahead(rep.plans[int(u)], t_s, p[u])
            stacked = planned_conflicts(planned, committed, c, self.window, self.tau_s,
                                        self.dim, self.settings, self.policy, self.config)
            trigger = graph.trigger | (stacked.trigger & ~self._covered(rep, graph.pairs))
            rep.counters = np.where(trigger, rep.counters + 1, 0)
            confirmed = (rep.counters >= self.confirm) & trigger
            links = graph.link | stacked.link
            for comp in components(self.n_uav, graph.pairs[graph.edge | links]):
                within = np.isin(graph.pairs, comp).all(axis=1)
                inside, linked = within & graph.edge, within & links
                pending = {rep.plans[u].cluster for u in comp
                           if u in rep.plans and not committed[u]}
                if not (pending or np.any(confirmed & within)):
                    continue
                moving = {u for u in comp if committed[u]}
                fixed = {int(u): planned[u] for u in np.flatnonzero(committed)
                         if u not in moving}
                outsiders = tuple(int(u) for u in range(self.n_uav)
                                  if u not in comp and not committed[u])
                requests.append(ClusterRequest(
                    p, v, comp, graph.pairs[inside], graph.pivot_s[inside], fixed, outsiders,
                    {u: planned[u] for u in moving}, graph.pairs[linked],
                    np.where(graph.link, graph.pivot_s, stacked.pivot_s)[linked],
                    graph.pairs[graph.deferred]))
                owners.append((r, pending, graph.pairs[confirmed & within]))
        if requests:
            plans = plan_clusters(requests, self.models, self.dim, self.settings, self.policy,
                                  self.config, exact=self.window == 1)
            for plan, (r, pending, fired) in zip(plans, owners, strict=True):
                self._apply(out, t_s, self.replicas[r], plan, pending, fired)
        if own_future_m is not None:
            self._monitor_all(out, t_s, own_future_m, est_p, est_v, count)
        return out

    @staticmethod
    def _covered(rep: _Replica, pairs: np.ndarray) -> np.ndarray:
        """(P,) the pairs whose two UAVs fly plans of one cluster that answers for that pair
        (:meth:`_commit`): no plan is stacked for them (its commitment; the monitor
        remains)."""
        out = np.zeros(pairs.shape[0], dtype=bool)
        for q, (a, b) in enumerate(pairs.tolist()):
            pa, pb = rep.plans.get(a), rep.plans.get(b)
            if pa is not None and pb is not None and pa.cluster == pb.cluster:
                out[q] = (a, b) in rep.clusters[pa.cluster].pairs
        return out

    def _ahead(self, plan: _Plan, t_s: float, seen_m: np.ndarray) -> np.ndarray:
        """A plan's positions over the joint grid from now (T, 3), corrected by where the UAV
        is seen now, and beyond its end on its path (its last velocity)."""
        k = round((t_s - plan.t0_s) / self.config.outer_dt_s)
        tau = self.tau_s
        left = max(min(plan.pos.shape[0] - k, tau.size), 1)
        out = np.empty((tau.size, SPACE_DIM))
        k = min(k, plan.pos.shape[0] - 1)
        out[:left] = plan.pos[k:k + left]
        out[left:] = out[left - 1] + plan.vel[-1] * (tau[left:] - tau[left - 1])[:, None]
        return out + (seen_m - out[0])

    def _apply(self, out: dict[int, Change], t_s: float, rep: _Replica, plan: JointPlan,
               pending: set[int], fired: np.ndarray) -> None:
        """Commit, keep or count against a cluster's fresh joint plan (module docstring)."""
        kind = "decide"
        if pending:
            old_edges = set()
            for cid in pending:
                old_edges |= set(self.clusters_edges(rep, cid))
            new_trigger = any(tuple(e) not in old_edges for e in fired.tolist())
            same = len(pending) == 1 and rep.clusters[next(iter(pending))].choice \
                == plan.choice()
            if same and not new_trigger:
                rep.clusters[next(iter(pending))].disagreements = 0
                return
            if not new_trigger:
                counts = [rep.clusters[cid].disagreements + 1 for cid in pending]
                for cid in pending:
                    rep.clusters[cid].disagreements += 1
                if max(counts) < self.settings.switch_samples:
                    return
            kind = "switch"
        dropped = [u for u, p in rep.plans.items() if p.cluster in pending]
        for u in dropped:
            rep.drop(u)
        self._commit(out, t_s, rep, plan, kind)
        for u in dropped:
            if u not in rep.plans:
                self._fly_path(out, t_s, rep, u)

    @staticmethod
    def clusters_edges(rep: _Replica, cid: int) -> tuple:
        return rep.clusters[cid].choice[0]

    def _fly_path(self, out: dict[int, Change], t_s: float, rep: _Replica, u: int) -> None:
        """UAV u of the replica, if it flies it, back to its mission path (its cluster was
        replaced by one it is not in)."""
        if u in rep.observers:
            row = rep.enc * self.n_uav + u
            pos = self.path_p[row] + self.path_v[row] * (t_s + self.tau_s[:, None])
            vel = np.broadcast_to(self.path_v[row], pos.shape).copy()
            out[row] = ("set", pos, vel, np.zeros_like(pos))
            self.mode[row], self.code[row] = CRUISE, NO_MANEUVER
            self.begins_s[row] = self.back_s[row] = np.inf
            self._event(row, t_s, "return", None, None, None)

    def _commit(self, out: dict[int, Change], t_s: float, rep: _Replica, plan: JointPlan,
                kind: str) -> None:
        req = plan.request
        tau = self.tau_s
        cid = rep.next_id
        rep.next_id += 1
        begins = np.inf
        for u in req.members:
            if not plan.maneuvers(u):
                continue
            mine = plan.uav_edges(u)
            own = bool(np.any(plan.free_m[u] != 0.0))
            t2 = min([*plan.t2_s[mine[:, 0], mine[:, 1]], *([0.0] if own else [])])
            back = max([*plan.back_s[mine[:, 0], mine[:, 1]],
                        *([plan.free_times_s[u, 1]] if own else [])])
            t2, back = float(t2), float(back)
            if u in req.base:
                # On a plan that began: its own bumps add to it (stacked), from now.
                old = rep.plans[u]
                vel = np.gradient(req.base[u], self.config.outer_dt_s, axis=0)
                rep.plans[u] = _Plan(t_s, req.base[u] + plan.delta[0][u],
                                     vel + plan.delta[1][u], t_s,
                                     max(old.back_s, t_s + back), cid)
                begins = t_s
                if u in rep.observers:
                    self._stack(out, t_s, rep.enc * self.n_uav + u, plan, back)
                continue
            straight = req.positions_m[u] + req.velocities_mps[u] * tau[:, None]
            rep.plans[u] = _Plan(t_s, straight + plan.delta[0][u],
                                 req.velocities_mps[u] + plan.delta[1][u], t_s + t2,
                                 t_s + back, cid)
            begins = min(begins, t_s + t2)
            if u in rep.observers:
                self._fly(out, t_s, rep.enc * self.n_uav + u, plan, mine, t2, back, kind)
        if np.isfinite(begins):
            # The pairs it answers for: those it planned and cleared; a plan stacked on plans
            # that began answers for all it planned (it is not stacked on again).
            planned = {tuple(e) for e in np.concatenate([req.edges, req.links]).tolist()}
            rep.clusters[cid] = _Cluster(req.members, plan.choice(), begins, frozenset(
                planned if req.base else planned & plan.cleared))

    def _stack(self, out: dict[int, Change], t_s: float, row: int, plan: JointPlan,
               back_s: float) -> None:
        """This UAV, on a plan that began, adds its own bump of a joint plan to it."""
        u = row % self.n_uav
        out[row] = ("add", *(plan.delta[x][u].copy() for x in range(3)))
        self.back_s[row] = max(self.back_s[row], t_s + back_s)
        self.events[row].append({
            "t_s": round(t_s, 9), "event": "switch", "strategy": CODE_NAME[BP_CODE],
            "t_col_s": float(plan.free_times_s[u, 0]), "t2_s": 0.0, "attribute": 0.0,
            "repair_scale": 0.0, "own_bump_m": [float(x) for x in plan.free_m[u]],
            "stacked": True, "cluster": list(plan.request.members),
            "plan_clear": bool(plan.clear), "planned_separation_m": float(plan.separation_m)})

    def _fly(self, out: dict[int, Change], t_s: float, row: int, plan: JointPlan,
             mine: np.ndarray, t2_s: float, back_s: float, kind: str) -> None:
        """This UAV's own row of a committed joint plan: its mission path plus its
        displacement; the state and the event."""
        tau = self.tau_s
        u = row % self.n_uav
        pos = self.path_p[row] + self.path_v[row] * (t_s + tau[:, None]) + plan.delta[0][u]
        vel = self.path_v[row] + plan.delta[1][u]
        out[row] = ("set", pos, vel, plan.delta[2][u].copy())
        edges = plan.request.edges
        order = np.argsort(plan.request.pivots_s[mine[:, 0]], kind="stable")
        mine = mine[order]
        own = [float(x) for x in plan.free_m[u]]
        if mine.size:
            first = int(mine[0, 0])
            code = int(plan.codes[first])
            t_col = float(plan.request.pivots_s[first])
            attribute = float(plan.attribute[first, mine[0, 1]])
            scale = float(plan.scale[mine[:, 0]].max())
        else:  # its own bump alone
            code, t_col, attribute, scale = BP_CODE, float(plan.free_times_s[u, 0]), 0.0, 0.0
        self.mode[row], self.code[row] = MANEUVER, code
        self.begins_s[row], self.back_s[row] = t_s + t2_s, t_s + back_s
        names = [CODE_NAME[int(plan.codes[k])] for k in mine[:, 0]]
        name = "+".join(names or [CODE_NAME[BP_CODE]])
        self.events[row].append({
            "t_s": round(t_s, 9), "event": kind, "strategy": name,
            "t_col_s": t_col, "t2_s": t2_s, "attribute": attribute, "repair_scale": scale,
            "own_bump_m": own,
            "cluster": list(plan.request.members),
            "pairs": [{"with": int(edges[k, 1 - side]), "strategy": CODE_NAME[int(plan.codes[k])],
                       "t_col_s": float(plan.request.pivots_s[k]),
                       "attribute": float(plan.attribute[k, side]),
                       "repair_scale": float(plan.scale[k])} for k, side in mine.tolist()],
            "plan_clear": bool(plan.clear),
            "planned_separation_m": float(plan.separation_m)})

    def _monitor_all(self, out: dict[int, Change], t_s: float, own_future_m: np.ndarray,
                     est_p: np.ndarray, est_v: np.ndarray, count: np.ndarray) -> None:
        """The pairwise monitor (:meth:`~.machine.LoopMachine._monitor`) with every neighbour
        on the plan this row's replica holds for it (module docstring)."""
        config = self.config
        n = est_p.shape[0]
        n_look = own_future_m.shape[1]
        tau = np.arange(n_look) * config.outer_dt_s
        other = est_p[:, :, None, :] + est_v[:, :, None, :] * tau[None, None, :, None]
        threat_committed = np.zeros(est_p.shape[:2], dtype=bool)
        for row in range(n):
            rep = self.replicas[self.replica_of[row]]
            me = row % self.n_uav
            committed = rep.committed(t_s)
            for u, plan in rep.plans.items():
                if u == me:
                    continue
                k = round((t_s - plan.t0_s) / config.outer_dt_s)
                if k + n_look > plan.pos.shape[0]:
                    continue
                j = u if u < me else u - 1
                ahead = plan.pos[k:k + n_look]
                other[row, j] = (ahead + (est_p[row, j] - plan.pos[k])
                                 + (est_v[row, j] - plan.vel[k]) * tau[:, None])
                threat_committed[row, j] = committed[u]
        self._escape(out, t_s, own_future_m[:, None] - other, count, tau, threat_committed)
