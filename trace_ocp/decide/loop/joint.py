"""The joint decision of a conflict cluster in flight: N UAVs (docs/inflight.md "N UAVs").

Every UAV evaluates this rule from its own views of all the UAVs it sees (its own flown state
exactly, the others' estimates), and computes with it the maneuvers of *every* UAV of the
cluster, its own and its neighbours'. The rule takes no argument naming who evaluates it, and
each cluster is planned on its own (:func:`plan_clusters`): equal views give bit-identical
joint plans in every UAV (tested); the UAVs' indices (their broadcast identities, which every
UAV knows alike) fix every order in it.

1. **The conflict graph** (:func:`conflict_graph`): eq. 4 on every pair of UAVs free to decide
   (cruising, or in a cluster none of whose plans began), within the policy's detection
   radius: an *edge* where the pair's pivot (t_col at d_col, else the closest approach: the
   decision's t3) is at most ``cluster_t_col_s``, a *trigger* where it is at most
   ``act_t_col_s`` (with the pairwise loop's estimate window), a *link* where it is at most
   ``link_t_col_s``. Pairs with a UAV on a plan that began are predicted on that plan, sampled
   (:func:`planned_conflicts`), and are links. A cluster is a connected component
   (:func:`components`).
2. **Pairwise proposals** (:func:`_proposals`). Each edge (i, j) is decided as a pair by the
   learned decision under the compatibility rule (:mod:`~.compat`), i's half from (i, j) and
   j's from (j, i): the same designation-ordered pair, so the complementary halves of one
   pairwise maneuver; on the pair's own first-sight horizon (TraceConfig.for_t_col).
3. **Superposition.** Every maneuver is a displacement from the straight path that starts and
   ends at zero (the waypoints P1, P5 and the bump's β lie on the path): UAV u flies its
   straight path (or, on a plan that began, that plan) plus g_e times each of its edges'
   displacements, plus a_u,across and a_u,along times its own bumps of 1 m across and along its
   path (:func:`plateau`: up at its earliest pivot, held to its latest, :func:`_free_basis`).
   Each pair keeps its own timing.
4. **Gains** (:func:`_gains`): the least Σ c_k g_k² (c_k the displacement's acceleration
   effort ∫|p̈|², for the energy) that keeps every pair the cluster touches — member against
   member, against a UAV on a plan that began (its plan as this UAV holds it), against a
   cruising UAV outside the cluster (its straight path) — d_safe + ``cluster_margin_m`` +
   ``cluster_margin_sigmas`` σ_miss(τ) apart over the plan's grid (:func:`plan_grid_s`): cutting
   planes on each pair's gap at its closest approach and a small quadratic program per round
   (:func:`_solve_cuts`). Edges' gains lie in [``gain_min``, ``gain_max``] (the learned
   proposal is the least a pair takes alone), own bumps within ``free_max_m`` and
   ``free_accel_max_mps2``; under noise the own bumps go only to the UAV's left (two views then
   differ in how far, not which way). A pair that cannot be cleared pays
   ``gain_slack_weight`` per m² short, and the monitor's escape remains.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, InFlightSettings, TraceConfig
from trace_ocp.decide.decide import NO_MANEUVER, DecisionPolicy, decide_batch
from trace_ocp.decide.loop.compat import CompatibleModels
from trace_ocp.encounter import detect_batch

__all__ = ["ClusterRequest", "ConflictGraph", "JointPlan", "components", "conflict_graph",
           "plan_clusters", "plan_grid_s", "plan_target_m", "planned_conflicts",
           "plateau"]

SPACE_DIM = 3


@dataclass(frozen=True)
class ConflictGraph:
    """Pairwise conflicts of N UAVs in one view: ``pairs`` (P, 2) i < j, ``pivot_s`` (P,),
    ``edge`` (P,) in conflict with the pivot within ``cluster_t_col_s``, ``trigger`` (P,)
    within ``act_t_col_s``, ``link`` (P,) in conflict beyond ``cluster_t_col_s`` but within
    ``link_t_col_s`` (clustered and checked, no learned proposal), ``deferred`` (P,) in
    conflict beyond that."""

    pairs: np.ndarray
    pivot_s: np.ndarray
    edge: np.ndarray
    trigger: np.ndarray
    link: np.ndarray
    deferred: np.ndarray


def conflict_graph(positions_m: np.ndarray, velocities_mps: np.ndarray, free: np.ndarray,
                   count: np.ndarray, window: int, dim: int, settings: InFlightSettings,
                   policy: DecisionPolicy, config: TraceConfig = DEFAULT_CONFIG
                   ) -> ConflictGraph:
    """Step 1 of the module docstring on one view: states (N, 3), ``free`` (N,) the UAVs free
    to decide, ``count`` (N,) the samples behind each UAV's estimate (the own: ``window``). A
    pair is acted on with a full ``window`` behind both estimates, or without one when its
    pivot is closer than ``act_t_col_s`` less the window (the pairwise loop's rule)."""
    n = positions_m.shape[0]
    first, second = np.triu_indices(n, k=1)
    p, v = positions_m[:, :dim], velocities_mps[:, :dim]
    sensed = config.sensed_speed_limit_mps
    args = (p[first], v[first], p[second], v[second])
    det = detect_batch(*args, d_col=policy.radius_m(config), horizon_s=config.horizon_s,
                       config=config, speed_limit_mps=sensed)
    at_d_col = detect_batch(*args, d_col=config.d_col_m, horizon_s=config.horizon_s,
                            config=config, speed_limit_mps=sensed)
    pivot = np.where(at_d_col.collision, at_d_col.t_col, at_d_col.t_min)
    held = np.minimum(count[first], count[second])
    confirm = 1 if window == 1 else settings.confirm_samples
    urgent_s = settings.act_t_col_s - (window - 1) / settings.sensor_rate_hz
    warm = (held >= window) | ((held >= confirm) & (pivot <= urgent_s))
    # A pair joins a cluster on any estimate (a neighbour seen for fewer samples than the
    # window, with a conflict beyond the urgent one, must still be planned with it); only the
    # trigger waits for the window.
    ok = det.collision & free[first] & free[second] & (held >= confirm)
    edge = ok & (pivot <= settings.cluster_t_col_s)
    return ConflictGraph(np.column_stack([first, second]), pivot, edge,
                         edge & warm & (pivot <= settings.act_t_col_s),
                         ok & ~edge & (pivot <= settings.link_t_col_s),
                         det.collision & (pivot > settings.link_t_col_s))


def planned_conflicts(planned_m: np.ndarray, committed: np.ndarray, count: np.ndarray,
                      window: int, tau_s: np.ndarray, dim: int, settings: InFlightSettings,
                      policy: DecisionPolicy, config: TraceConfig = DEFAULT_CONFIG
                      ) -> ConflictGraph:
    """Step 1 of the module docstring for the pairs with a UAV on a plan that began: eq. 4
    sampled on the planned positions ``planned_m`` (N, T, 3) over ``tau_s`` (straight for the
    others), the pivot the first time within d_col, else the closest approach. No learned
    proposal holds for a UAV off its straight path: every such pair is a ``link`` (its
    ``trigger`` within ``act_t_col_s``), none an ``edge``."""
    n = planned_m.shape[0]
    first, second = np.triu_indices(n, k=1)
    gap = planned_m[first, :, :dim] - planned_m[second, :, :dim]
    dist = np.sqrt(np.sum(gap * gap, axis=-1))
    inside = dist < config.d_col_m
    pivot = np.where(inside.any(axis=1), tau_s[inside.argmax(axis=1)],
                     tau_s[dist.argmin(axis=1)])
    held = np.minimum(count[first], count[second])
    ok = (dist.min(axis=1) < policy.radius_m(config)) & (committed[first] | committed[second])
    ok &= (held >= min(window, settings.confirm_samples if window > 1 else 1))
    link = ok & (pivot <= settings.link_t_col_s)
    none = np.zeros(first.size, dtype=bool)
    return ConflictGraph(np.column_stack([first, second]), pivot, none,
                         link & (pivot <= settings.act_t_col_s), link, none)


def components(n: int, pairs: np.ndarray) -> list[tuple[int, ...]]:
    """The connected components (sorted tuples, by their least UAV) of the graph on n UAVs
    with edges ``pairs`` (E, 2); singletons left out."""
    root = list(range(n))

    def find(a: int) -> int:
        while root[a] != a:
            root[a] = root[root[a]]
            a = root[a]
        return a

    for a, b in pairs:
        ra, rb = find(int(a)), find(int(b))
        if ra != rb:
            root[max(ra, rb)] = min(ra, rb)
    groups: dict[int, list[int]] = {}
    for u in range(n):
        groups.setdefault(find(u), []).append(u)
    return sorted(tuple(g) for g in groups.values() if len(g) > 1)


@dataclass(frozen=True, eq=False)
class ClusterRequest:
    """One cluster to plan in one view: every UAV's state (N, 3) as seen (lifted to 3-D), the
    ``members`` and their ``edges`` (E, 2) i < j with pivots (E,), the ``fixed`` UAVs on a plan
    that began (UAV → its planned positions (T, 3) over the plan's grid from now) and the
    cruising ``outsiders`` (straight); the members on such a plan, ``base`` (UAV → its
    planned positions (T, 3)), whose own bumps add to it; the ``links`` (L, 2) with pivots
    (L,), the members' conflicts with no learned proposal (beyond ``cluster_t_col_s``, or with
    a UAV on a plan: the members' own bumps); the
    ``deferred`` pairs (D, 2) in conflict beyond
    ``cluster_t_col_s``, left to a later decision and out of the plan check."""

    positions_m: np.ndarray
    velocities_mps: np.ndarray
    members: tuple[int, ...]
    edges: np.ndarray
    pivots_s: np.ndarray
    fixed: dict[int, np.ndarray] = field(default_factory=dict)
    outsiders: tuple[int, ...] = ()
    base: dict[int, np.ndarray] = field(default_factory=dict)
    links: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=int))
    link_pivots_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    deferred: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=int))


@dataclass(frozen=True, eq=False)
class JointPlan:
    """A cluster's joint plan: per UAV (N rows, zero off the members) the displacement from its
    straight path ``delta`` (pos, vel, acc) (N, T, 3); per edge (E,) the strategy code and the
    gain on its proposal (``scale``), and per edge and direction (E, 2: i's half, j's half)
    the maneuver's start t2 and its return time (s from now), the attribute; ``separation_m`` the
    smallest planned separation over the checked pairs, ``clear`` whether the check passed
    (``cleared`` the pairs (a, b) that passed); ``free_m`` (N, 2) each UAV's own bumps
    (across, along; m) and ``free_times_s`` (N, 2) their peak and end."""

    request: ClusterRequest
    delta: tuple[np.ndarray, np.ndarray, np.ndarray]
    codes: np.ndarray
    scale: np.ndarray
    t2_s: np.ndarray
    back_s: np.ndarray
    attribute: np.ndarray
    separation_m: float
    clear: bool
    free_m: np.ndarray
    free_times_s: np.ndarray
    cleared: frozenset = frozenset()

    def maneuvers(self, u: int) -> bool:
        """Whether UAV u flies a displacement: an edge's proposal or its own bump."""
        return self.uav_edges(u).size > 0 or bool(np.any(self.free_m[u] != 0.0))

    def uav_edges(self, u: int) -> np.ndarray:
        """(k, 2): the edges of UAV u that maneuver, (edge index, its side 0 | 1)."""
        e = self.request.edges
        rows = [(k, side) for k in range(e.shape[0]) for side in (0, 1)
                if e[k, side] == u and self.codes[k] != NO_MANEUVER]
        return np.array(rows, dtype=int).reshape(-1, 2)

    def choice(self) -> tuple:
        """The discrete joint choice, compared by the hysteresis: (edges, strategy codes)."""
        return (tuple(map(tuple, self.request.edges.tolist())), tuple(self.codes.tolist()))


def _proposals(req: ClusterRequest, models: Any, dim: int, policy: DecisionPolicy,
               config: TraceConfig, tau_s: np.ndarray) -> list[tuple]:
    """Both halves of the pairwise decision of each edge of a cluster (module docstring, 2);
    per edge (its strategy code, t2 (2,), return time (2,), attribute (2,), displacement
    (pos, vel, acc) (2, T, 3) over ``tau_s``). One ``decide_batch`` call per horizon."""
    out: list[tuple] = [()] * req.edges.shape[0]
    # Each pair is decided on its first sight's horizon (the data set's, TraceConfig.for_t_col):
    # the fixed 12 s has no maneuver window beyond t_col ≈ 6 s.
    configs = [_edge_config(float(t), config) for t in req.pivots_s]
    for horizon in sorted({c.horizon_s for c in configs}):
        idx = [e for e, c in enumerate(configs) if c.horizon_s == horizon]
        cfg = configs[idx[0]]
        i, j = req.edges[idx, 0], req.edges[idx, 1]
        p, v = req.positions_m[:, :dim], req.velocities_mps[:, :dim]
        own = np.stack([i, j], axis=1).ravel()
        other = np.stack([j, i], axis=1).ravel()
        batch = decide_batch(p[own], v[own], p[other], v[other],
                             _on_config(models, config, cfg), cfg, policy)
        # Past the pair's horizon t5 every maneuver is back on its path (P5, eq. 20; the
        # bump's end): the displacement is zero there, and no trajectory is evaluated.
        inside = tau_s[tau_s <= cfg.horizon_s + 1e-9]
        ref = batch.reference(inside)
        p0, v0 = batch.own_positions_m, batch.own_velocities_mps
        pad = [(0, 0), (0, SPACE_DIM - p0.shape[-1])]
        p0, v0 = np.pad(p0, pad), np.pad(v0, pad)
        straight = p0[:, None, :] + v0[:, None, :] * inside[None, :, None]
        tail = [(0, 0), (0, tau_s.size - inside.size), (0, 0)]
        disp = tuple(np.pad(x, tail)
                     for x in (ref[0] - straight, ref[1] - v0[:, None, :], ref[2]))
        back = np.where(batch.bumping, batch.bump_params[:, 1], batch.times_s[:, 3])
        for n, e in enumerate(idx):
            rows = slice(2 * n, 2 * n + 2)
            man = batch.maneuvering[rows]
            out[e] = (int(batch.strategy[2 * n]) if man.all() else NO_MANEUVER,
                      batch.t2_s[rows], back[rows], batch.attribute[rows],
                      tuple(np.where(man[:, None, None], x[rows], 0.0) for x in disp))
    return out


def _on_config(models: Any, base: TraceConfig, config: TraceConfig) -> Any:
    """The compatible models (:class:`~.compat.CompatibleModels`) clipping to the bounds of
    ``config`` (a pair's longer horizon) when it is not ``base``: the learned models'
    ``with_config``, as the test split's horizons use it (decide/evaluate/horizons.py)."""
    if config is base:
        return models
    with_config = getattr(models.models, "with_config", None)
    return CompatibleModels(models.models if with_config is None else with_config(config),
                            sigma_position_m=models.sigma_position_m,
                            sigma_velocity_mps=models.sigma_velocity_mps,
                            ambiguity_sigmas=models.ambiguity_sigmas,
                            half_split=models.half_split, scale=models.scale,
                            alone_factor=models.alone_factor, config=config,
                            bump_settings=models.bump_settings)


def _edge_config(pivot_s: float, config: TraceConfig) -> TraceConfig:
    """The config a pair pivoting at ``pivot_s`` is decided with: the data set's horizon."""
    return config.for_t_col(pivot_s) if pivot_s > config.t_col_doe_s else config


def plan_target_m(tau_s: float, models: Any, settings: InFlightSettings,
                  config: TraceConfig = DEFAULT_CONFIG) -> float:
    """The separation a joint plan keeps a pair apart τ from now (module docstring, 4):
    d_safe + ``cluster_margin_m`` + ``cluster_margin_sigmas`` σ of a view's miss at τ."""
    return (config.d_safe_m + settings.cluster_margin_m
            + settings.cluster_margin_sigmas * float(models.miss_sigma_m(tau_s)))


def plan_grid_s(settings: InFlightSettings, config: TraceConfig = DEFAULT_CONFIG
                ) -> np.ndarray:
    """The joint plans' time grid from the decision (s): the position-loop ticks over the
    horizon of a pair first seen at ``cluster_t_col_s`` (TraceConfig.for_t_col), the same for
    every cluster, so that a cluster's plan does not depend on what else is planned."""
    horizon = config.for_t_col(settings.cluster_t_col_s).horizon_s
    return np.arange(round(horizon / config.outer_dt_s) + 1) * config.outer_dt_s


def _planned(request: ClusterRequest, tau_s: np.ndarray) -> np.ndarray:
    """(N, T, 3): every UAV's straight path over ``tau_s``, the plans of those on one instead."""
    p, v = request.positions_m, request.velocities_mps
    planned = p[:, None, :] + v[:, None, :] * tau_s[None, :, None]
    for u, path in (request.fixed | request.base).items():
        planned[u] = path
    return planned


def _checked_pairs(request: ClusterRequest) -> np.ndarray:
    """(P, 2): the pairs the plan check covers (module docstring, 4)."""
    members = request.members
    others = tuple(sorted(set(request.fixed) | set(request.outsiders)))
    later = set(map(tuple, request.deferred.tolist()))
    return np.array([(a, b) for ia, a in enumerate(members) for b in members[ia + 1:] + others
                     if (min(a, b), max(a, b)) not in later], dtype=int).reshape(-1, 2)


def _solve_cuts(a: np.ndarray, b: np.ndarray, cost: np.ndarray, lower: np.ndarray,
                upper: np.ndarray, start: np.ndarray, settings: InFlightSettings
                ) -> np.ndarray:
    """The quadratic program of :func:`_gains`: min Σ cost_e g_e² + w Σ s_k² over
    lower ≤ g ≤ upper, s ≥ 0, subject to the cuts a g + s ≥ b (K, E); SLSQP from ``start``
    (deterministic: equal inputs give equal gains)."""
    from scipy.optimize import minimize

    n_edge, n_cut = a.shape[1], b.size
    weight = settings.gain_slack_weight

    def objective(x: np.ndarray) -> float:
        return float(cost @ (x[:n_edge] ** 2) + weight * x[n_edge:] @ x[n_edge:])

    def gradient(x: np.ndarray) -> np.ndarray:
        return np.concatenate([2.0 * cost * x[:n_edge], 2.0 * weight * x[n_edge:]])

    slack = np.eye(n_cut)
    cuts = {"type": "ineq", "fun": lambda x: a @ x[:n_edge] + x[n_edge:] - b,
            "jac": lambda x: np.hstack([a, slack])}
    bounds = list(zip(lower, upper, strict=True)) + [(0.0, None)] * n_cut
    x0 = np.concatenate([start, np.maximum(b - a @ start, 0.0)])
    res = minimize(objective, x0, jac=gradient, bounds=bounds, constraints=[cuts],
                   method="SLSQP", options={"maxiter": settings.gain_iterations})
    return np.clip(res.x[:n_edge], lower, upper)


def _gains(basis: np.ndarray, base: np.ndarray, cost: np.ndarray, tau_s: np.ndarray,
           target_m: object, settings: InFlightSettings, lower: np.ndarray,
           upper: np.ndarray, start: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The displacements' gains g (E,) in [lower, upper] from ``start``: the least
    Σ cost_e g_e² whose planned pairs ``base`` (P, T, 3) + Σ_e g_e ``basis`` (E, P, T, 3) keep
    the target apart, by cutting planes: each round linearizes every pair's gap at its closest
    approach (its direction there) and solves the quadratic program over all cuts so far
    (:func:`_solve_cuts`), a pair that cannot be cleared paying ``gain_slack_weight`` per m²
    short; a plan clear from the start is kept. Returns (g, each pair's smallest planned gap
    (P,))."""
    n_edge, n_pair = basis.shape[:2]
    g = start.astype(float)
    if n_edge == 0 or n_pair == 0:
        return g, np.sqrt(np.sum(base * base, axis=-1)).min(axis=1)
    rows, rhs = [], []

    def gaps(gain: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        vec = base + np.tensordot(gain, basis, axes=1)
        return vec, np.sqrt(np.sum(vec * vec, axis=-1))

    for _ in range(settings.gain_rounds):
        vec, dist = gaps(g)
        k = dist.argmin(axis=1)
        near = dist[np.arange(n_pair), k]
        want = np.array([target_m(tau_s[i]) for i in k])
        if np.all(near >= want):
            break
        for q in range(n_pair):
            gap, push = vec[q, k[q]], basis[:, q, k[q]]
            norm = float(np.linalg.norm(gap))
            if norm < 1e-9:  # on top of each other: along the proposals' push
                gap = push.sum(axis=0)
                norm = float(np.linalg.norm(gap))
            if norm < 1e-9:
                continue
            unit = gap / norm
            rows.append(push @ unit)
            rhs.append(want[q] - float(base[q, k[q]] @ unit))
        g = _solve_cuts(np.array(rows), np.array(rhs), cost, lower, upper, g, settings)
    return g, gaps(g)[1].min(axis=1)


def plateau(tau_s: np.ndarray, t_up_s: float, t_down_s: float, t_end_s: float,
            order: int = 0) -> np.ndarray:
    """A bump held at its peak: the bump profile (trace_ocp.maneuvers.bump.profile) rising from
    0 at τ = 0 to 1 at ``t_up_s``, 1 until ``t_down_s``, falling to 0 at ``t_end_s``; its
    ``order``-th derivative. The profile's derivatives vanish at its knots up to the third, so
    the pieces join smoothly."""
    from trace_ocp.maneuvers.bump import profile

    rise = profile(tau_s, 0.0, t_up_s, 2.0 * t_up_s, order=order)
    fall = profile(tau_s, 2.0 * t_down_s - t_end_s, t_down_s, t_end_s, order=order)
    held = 1.0 if order == 0 else 0.0
    return np.where(tau_s <= t_up_s, rise, np.where(tau_s >= t_down_s, fall, held))


def _free_basis(req: ClusterRequest, back_s: np.ndarray, tau_s: np.ndarray,
                settings: InFlightSettings) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each member's own bumps of 1 m (module docstring, 4): across and along its velocity, a
    :func:`plateau` up from now at its earliest pivot (at least ``escape_rise_s``), held to its
    latest, and back when its proposals are (``back_s`` (E, 2), NaN where an edge does not
    maneuver), at least as long after the latest pivot as the rise took, within the plan's
    grid; (3, 2 M, N, T, 3) (pos, vel, acc), the times (M, 2: the earliest pivot, the end) and
    each bump's largest offset (2 M,): ``free_max_m``, or less where its peak acceleration
    would pass ``free_accel_max_mps2``."""
    n, members = req.positions_m.shape[0], req.members
    basis = np.zeros((3, 2 * len(members), n, tau_s.size, SPACE_DIM))
    times = np.zeros((len(members), 2))
    largest = np.zeros(2 * len(members))
    rise, horizon = settings.escape_rise_s, float(tau_s[-1])
    for m, u in enumerate(members):
        pivots = np.concatenate([req.pivots_s[np.any(req.edges == u, axis=1)],
                                 req.link_pivots_s[np.any(req.links == u, axis=1)]])
        t_up = min(max(float(pivots.min()), rise), horizon - rise)
        t_down = min(max(float(pivots.max()), t_up), horizon - rise)
        backs = back_s[req.edges == u]
        backs = backs[np.isfinite(backs)]
        t_end = max(float(backs.max()) if backs.size else 0.0, t_down + t_up)
        t_end = min(t_end, horizon)
        times[m] = t_up, t_end
        peak_acc = float(np.abs(plateau(tau_s, t_up, t_down, t_end, order=2)).max())
        largest[2 * m:2 * m + 2] = min(settings.free_max_m,
                                       settings.free_accel_max_mps2 / peak_acc)
        v = req.velocities_mps[u, :2]
        along = np.array([v[0], v[1], 0.0]) / max(float(np.linalg.norm(v)), 1e-9)
        across = np.array([-along[1], along[0], 0.0])
        for x in range(3):
            beta = plateau(tau_s, t_up, t_down, t_end, order=x)[:, None]
            basis[x, 2 * m, u], basis[x, 2 * m + 1, u] = across * beta, along * beta
    return basis, times, largest


def plan_clusters(requests: list[ClusterRequest], models: object, dim: int,
                  settings: InFlightSettings, policy: DecisionPolicy,
                  config: TraceConfig = DEFAULT_CONFIG, *, exact: bool = True
                  ) -> list[JointPlan]:
    """The joint plans of ``requests`` (steps 2–4 of the module docstring), each on its own:
    its edges' proposals, then its gains."""
    tau = plan_grid_s(settings, config)

    def target(tau_s: float) -> float:
        return plan_target_m(tau_s, models, settings, config)

    # One cluster's proposals per call: a batch's numerics (the models' matrix products) may
    # round its rows differently with its size, and a cluster's plan must not depend on what
    # else is decided beside it (every UAV decides its clusters alone).
    decided = [_proposals(req, models, dim, policy, config, tau) for req in requests]
    plans = []
    for r, req in enumerate(requests):
        n, n_edge = req.positions_m.shape[0], req.edges.shape[0]
        # basis[e, u]: edge e's displacement of UAV u (pos, vel, acc).
        basis = np.zeros((3, n_edge, n, tau.size, SPACE_DIM))
        for e, (i, j) in enumerate(req.edges):
            for x, d in enumerate(decided[r][e][4]):
                basis[x, e, i], basis[x, e, j] = d[0], d[1]
        backs = np.array([np.where(row[0] != NO_MANEUVER, row[2], np.nan)
                          for row in decided[r]]).reshape(-1, 2)
        free, free_times, largest = _free_basis(req, backs, tau, settings)
        basis = np.concatenate([basis, free], axis=1)
        pairs = _checked_pairs(req)
        planned = _planned(req, tau)
        base = planned[pairs[:, 0]] - planned[pairs[:, 1]]
        rel = basis[0][:, pairs[:, 0]] - basis[0][:, pairs[:, 1]]
        # The acceleration effort of each displacement: energy grows with it.
        cost = np.sum(basis[2] ** 2, axis=(1, 2, 3)) * config.outer_dt_s
        lower = np.concatenate([np.full(n_edge, settings.gain_min), -largest])
        upper = np.concatenate([np.full(n_edge, settings.gain_max), largest])
        if not exact:
            # Views that differ solve for different own bumps; each UAV only ever moves to its
            # own left (as DC veers), so that two views differ in how far, not which way.
            lower[n_edge:] = 0.0
            upper[n_edge + 1::2] = 0.0
        start = np.concatenate([np.ones(n_edge), np.zeros(free.shape[1])])
        active = (cost > 0.0) & (upper > lower)
        gain = np.zeros(basis.shape[1])
        gain[active], smallest = _gains(rel[active], base, cost[active], tau, target,
                                        settings, lower[active], upper[active],
                                        start[active])
        delta = tuple(np.tensordot(gain, basis[x], axes=1) for x in range(3))
        free_m = np.zeros((n, 2))
        free_m[list(req.members)] = gain[n_edge:].reshape(-1, 2)
        free_at = np.zeros((n, 2))
        free_at[list(req.members)] = free_times
        gain = gain[:n_edge]
        # Within the quadratic program's tolerance of the target.
        ok = smallest >= config.d_safe_m + settings.cluster_margin_m - settings.gain_tolerance_m
        clear = bool(np.all(ok))
        cleared = frozenset(tuple(q) for q in pairs[ok].tolist())
        rows = decided[r]
        plans.append(JointPlan(
            req, delta, np.array([row[0] for row in rows], dtype=int), gain,
            np.array([row[1] for row in rows]).reshape(-1, 2),
            np.array([row[2] for row in rows]).reshape(-1, 2),
            np.array([row[3] for row in rows]).reshape(-1, 2),
            float(smallest.min()) if smallest.size else np.inf, clear, free_m, free_at,
            cleared))
    return plans
