"""Per-UAV surrogate of the flown N-UAV mixed maneuver (paper §5.2.2, eqs. 29–31) and its NLP.

Why a surrogate is exact enough to search with
----------------------------------------------
UAVs do not interact in the reference simulator (:mod:`trace_ocp.maneuvers.mixed`): UAV i's energy
(eq. 25), peak speed and recorded trajectory depend on its own (s_i, t2_i, attribute_i) only.
So for every maneuvering UAV and strategy one batch of ``G_t × G_a`` flights over a grid of
the unit box (t2 and the attribute mapped onto [0, 1], eq. 31) tabulates everything the NLP of
any strategy combination needs; only the pair separations couple the UAVs, and they are
computed from the tabulated trajectories.

Interpolation: tensor-product cubic B-splines of the energy, the peak speed and the positions and
velocities at every ``surrogate_stride``-th inner tick of the time window where some pair can
come within ``d_safe + surrogate_window_slack_m`` (outside it, the largest deviation any grid
flight makes from the straight path cannot close the pair's straight-path distance, so no
separation constraint can be active there). A pair's separation is the between-sample minimum
of the interpolated relative position: the smallest linearly interpolated sample distance,
refined on the cubic Hermite interpolant of the neighbouring intervals (the simulator's rule,
:func:`trace_ocp.sim.quadrotor.simulator.pair_min_separation`, on the coarser grid). Its gradient
is the envelope theorem's: (r/|r|)·∂r/∂z at the minimizing time.

Interpolation coefficients come from the inverted collocation matrices of
:func:`scipy.interpolate.make_interp_spline` (not-a-knot), applied along both grid axes.

The NLP of one combination on the surrogate (:class:`SurrogateNlp`) has the rows of the flown
NLP, :class:`trace_ocp.optimize.flown.mixed.CombinationNlp` (same objective and constraint rows,
same
margins), with exact derivatives of the surrogate; an optional offset per row is the
zeroth-order correction of the flown polish. :func:`solve_lockstep` solves many of them by
SLSQP at once (scipy's reverse-communication core, one compiled evaluation of all the points
asked for per step), in the energy phase (the NLP) or the feasibility phase (maximize the
smallest pair separation). The surrogate's accuracy against real flights at off-grid points
is measured in the tests and docs/multi-uav.md; what is returned to a caller is always flown
(:func:`trace_ocp.optimize.flown.mixed.solve_enumeration`).

By role: the compiled evaluation is :mod:`trace_ocp.optimize.flown.mixed_surrogate_eval`, the
lockstep SLSQP :mod:`trace_ocp.optimize.flown.lockstep`; this module holds the model
(:class:`MixedSurrogate`, :func:`build_surrogate`) and its NLP.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.interpolate import make_interp_spline
from scipy.optimize import minimize

from trace_ocp import labels
from trace_ocp.config import DEFAULT_MIXED_SETTINGS, MixedSettings
from trace_ocp.maneuvers.mixed import MIXED_STRATEGIES, MixedProblem, plan_batch
from trace_ocp.optimize.flown.lockstep import lockstep, lockstep_available, sequential
from trace_ocp.optimize.flown.mixed_surrogate_eval import (
    SPLINE_DEGREE,
    STATE_COLUMNS,
    SurrogateTables,
    evaluate_many,
    unit_grid,
)
from trace_ocp.sim.mixed import fly_uavs

# A grid flight that lost control enters the peak-speed table at this multiple of V_max, so
# that its neighbourhood is infeasible on the surrogate.
LOST_SPEED_FACTOR = 2.0


@dataclass(frozen=True, eq=False)
class MixedSurrogate:
    """The tabulated per-UAV flights of one encounter (module docstring), in the problem's UAV
    order. ``traj`` (M, 2, G_t, G_a, W, 6) are the tensor B-spline coefficients of the kept
    samples (positions, velocities) of maneuvering UAV slot m under strategy code s;
    ``energy``, ``speed`` (M, 2, G_t, G_a) those of the energy (J) and peak speed (m/s);
    ``straight`` (S, W, 6) the straight UAVs' samples; ``sample_index`` the kept inner ticks,
    ``sample_step_s`` their spacing; ``pair_a``, ``pair_b`` (P,) each pair's UAVs as slots
    (≥ 0 maneuvering, −1 − j straight j); ``flights`` the single-UAV flights of the grid and
    ``lost_flights`` how many of them lost control."""

    problem: MixedProblem
    traj: np.ndarray
    energy: np.ndarray
    speed: np.ndarray
    straight: np.ndarray
    knots_t: np.ndarray
    knots_a: np.ndarray
    sample_index: np.ndarray
    sample_step_s: float
    pair_a: np.ndarray
    pair_b: np.ndarray
    flights: int
    lost_flights: int
    settings: MixedSettings

    @property
    def n_moving(self) -> int:
        return self.traj.shape[0]

    def _tables(self) -> SurrogateTables:
        return SurrogateTables(self.traj, self.energy, self.speed, self.straight, self.pair_a,
                               self.pair_b, self.knots_t, self.knots_a, self.sample_step_s,
                               self.settings.surrogate_newton_iterations)

    def _straight_pairs(self, values: np.ndarray) -> None:
        """A pair of two straight UAVs: their recorded separation (over the whole horizon)."""
        both = (self.pair_a < 0) & (self.pair_b < 0)
        if np.any(both):
            pairs = self.problem.pairs[both]
            values[..., 2 * self.n_moving + np.flatnonzero(both)] = \
                self.problem.straight.pair_min_separation_m[0][pairs[:, 0], pairs[:, 1]]

    def evaluate(self, z: np.ndarray, combo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(values (2M + P,), jac (2M + P, 2M)) at unit point z (2M,) for strategy codes
        ``combo`` (M,) of the maneuvering UAVs: energies (J), peak speeds (m/s), then the
        separations (m) of :attr:`MixedProblem.pairs`."""
        values, jac = self.evaluate_many(np.asarray(z, dtype=float)[None],
                                         np.asarray(combo)[None])
        return values[0], jac[0]

    def evaluate_many(self, z: np.ndarray, combos: np.ndarray, *, with_jac: bool = True
                      ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`evaluate` at unit points z (B, 2M) with strategy codes ``combos`` (B, M) (or
        one (M,) for all), in one compiled call: values (B, 2M + P), jac (B, 2M + P, 2M)
        (zeros unless ``with_jac``)."""
        z = np.ascontiguousarray(np.clip(np.atleast_2d(np.asarray(z, dtype=float)), 0.0, 1.0))
        codes = np.ascontiguousarray(np.broadcast_to(np.asarray(combos, dtype=np.int64),
                                                     (z.shape[0], self.n_moving)))
        n_v = 2 * self.n_moving + self.pair_a.size
        values = np.empty((z.shape[0], n_v))
        jac = np.empty((z.shape[0], n_v, z.shape[1]))
        evaluate_many(z, codes, self._tables(), with_jac, values, jac)
        self._straight_pairs(values)
        return values, jac

    def totals(self, values: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(total energy J, min separation m, max speed m/s) of values (..., 2M + P): the
        triple :mod:`trace_ocp.labels` ranks (straight UAVs' recorded values included)."""
        m = self.n_moving
        still = ~self.problem.moving
        f = self.problem.straight
        energy = values[..., :m].sum(axis=-1) + f.energy_J[0][still].sum()
        speed = np.maximum(values[..., m:2 * m].max(axis=-1),
                           np.max(f.max_speed_mps[0][still], initial=0.0))
        sep = values[..., 2 * m:].min(axis=-1, initial=np.inf)
        return energy, sep, speed


def _interpolation_inverse(knots: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """Inverse of the cubic B-spline collocation matrix: coefficients = inverse @ values."""
    eye = np.eye(nodes.size)
    return make_interp_spline(nodes, eye, k=SPLINE_DEGREE, t=knots).c


def build_surrogate(problem: MixedProblem,
                    settings: MixedSettings = DEFAULT_MIXED_SETTINGS) -> MixedSurrogate:
    """Fly every maneuvering UAV under both strategies over the unit grid (one batch of
    2·M·G_t·G_a single-UAV flights) and interpolate (module docstring)."""
    cfg = problem.config
    moving = problem.moving_index
    m = moving.size
    g_t, g_a = settings.surrogate_grid_t2, settings.surrogate_grid_attribute
    x_t, knots_t = unit_grid(g_t)
    x_a, knots_a = unit_grid(g_a)
    grid_t, grid_a = np.meshgrid(x_t, x_a, indexing="ij")
    n_g = grid_t.size
    n_s = len(MIXED_STRATEGIES)
    # One candidate row per (strategy, grid point): every maneuvering UAV flies the same unit
    # point, so each row holds M distinct single-UAV flights.
    codes = np.repeat(np.arange(n_s), n_g)
    full_codes = np.where(problem.moving[None, :], codes[:, None], -1)
    lower, upper = problem.lower_upper(full_codes)
    unit = np.stack([np.tile(grid_t.ravel(), n_s), np.tile(grid_a.ravel(), n_s)], axis=-1)
    x = lower + unit[:, None, :] * (upper - lower)
    x = np.where(problem.moving[None, :, None], x, 0.0)
    plan = plan_batch(problem, full_codes, x[..., 0], x[..., 1])
    rows, uav = np.meshgrid(np.arange(n_s * n_g), moving, indexing="ij")
    rows, uav = rows.ravel(), uav.ravel()
    energy, speed, lost, pos, vel = fly_uavs(problem, uav, plan.times_s[rows, uav],
                                             plan.waypoints_m[rows, uav])
    if np.any(lost):
        # A tumbling grid flight has no finite energy or speed to interpolate: it enters the
        # tables as the dearest controlled flight of the batch and LOST_SPEED_FACTOR·V_max.
        energy = np.where(lost, np.max(energy[~lost], initial=0.0), energy)
        speed = np.where(lost, LOST_SPEED_FACTOR * cfg.v_max_mps, speed)
    straight_pos = problem.straight.positions[0]
    straight_vel = problem.straight.velocities[0]
    n_ticks = straight_pos.shape[1]
    # The time window: ticks where some pair can come within d_safe + slack, given the
    # largest deviation from the straight path of any grid flight of either UAV.
    dev = np.linalg.norm(pos.reshape(n_s * n_g, m, n_ticks, 3) - straight_pos[moving][None],
                         axis=-1).max(axis=0)  # (M, T)
    reach = np.zeros((problem.n_uavs, n_ticks))
    reach[moving] = dev
    pairs = problem.pairs
    gap = np.linalg.norm(straight_pos[pairs[:, 0]] - straight_pos[pairs[:, 1]], axis=-1)
    bound = gap - reach[pairs[:, 0]] - reach[pairs[:, 1]]  # (P, T): no grid pair is closer
    near = np.flatnonzero((bound < cfg.d_safe_m + settings.surrogate_window_slack_m).any(axis=0))
    stride = settings.surrogate_stride
    lo = 0 if near.size == 0 else max(0, (near[0] // stride - 1) * stride)
    hi = stride if near.size == 0 else (near[-1] // stride + 2) * stride
    index = np.arange(lo, min(hi, n_ticks - 1) + 1, stride)
    samples = np.concatenate([pos[:, index], vel[:, index]], axis=-1)  # (F, W, 6)
    # Coefficients: the inverse collocation matrices applied along both grid axes.
    inv_t, inv_a = _interpolation_inverse(knots_t, x_t), _interpolation_inverse(knots_a, x_a)

    def coefficients(values: np.ndarray) -> np.ndarray:
        # values (n_s, G_t, G_a, M, ...) → (M, n_s, G_t, G_a, ...)
        c = np.einsum("ij,sjk...->sik...", inv_t, values)
        c = np.einsum("ij,skj...->ski...", inv_a, c)
        return np.ascontiguousarray(np.moveaxis(c, 3, 0))

    traj = coefficients(samples.reshape(n_s, g_t, g_a, m, index.size, STATE_COLUMNS))
    e = coefficients(energy.reshape(n_s, g_t, g_a, m))
    v = coefficients(speed.reshape(n_s, g_t, g_a, m))
    slot = np.zeros(problem.n_uavs, dtype=np.int64)
    slot[moving] = np.arange(m)
    still = np.flatnonzero(~problem.moving)
    slot[still] = -1 - np.arange(still.size)
    straight = np.concatenate([straight_pos, straight_vel], axis=-1)[still][:, index]
    if still.size == 0:
        straight = np.zeros((1, index.size, STATE_COLUMNS))
    return MixedSurrogate(problem, traj, e, v, np.ascontiguousarray(straight), knots_t, knots_a,
                          index, float(stride * cfg.inner_dt_s), slot[pairs[:, 0]],
                          slot[pairs[:, 1]], int(rows.size), int(lost.sum()), settings)


class SurrogateNlp:
    """The NLP of one combination (codes ``combo`` of the maneuvering UAVs) on the surrogate:
    the rows of :class:`trace_ocp.optimize.flown.mixed.CombinationNlp` (objective: the energy
    increase in
    percent of the straight flights; one row per pair with a maneuvering UAV,
    (d − d_safe − margin)/d_safe ≥ 0, and per maneuvering UAV, (V_max − margin − v)/V_max ≥ 0)
    with the surrogate's exact derivatives, memoised on z. ``offset`` (2M + P,) is added to
    the surrogate's values (energies, speeds, separations): the flown-minus-surrogate
    discrepancy at a flown point, the zeroth-order correction of the polish."""

    def __init__(self, surrogate: MixedSurrogate, combo: np.ndarray,
                 offset: np.ndarray | None = None) -> None:
        self.surrogate = surrogate
        self.combo = np.asarray(combo, dtype=np.int64)
        problem = surrogate.problem
        self.m = surrogate.n_moving
        pairs = problem.pairs
        self.pair_rows = np.flatnonzero(problem.moving[pairs[:, 0]] | problem.moving[pairs[:, 1]])
        self.offset = None if offset is None else np.asarray(offset, dtype=float)
        self.base_J = problem.baseline_energy_J
        self.straight_J = float(problem.straight.energy_J[0][~problem.moving].sum())
        self.evaluations = 0
        self._key: bytes | None = None
        self._out: tuple[np.ndarray, ...] = ()

    def values(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Surrogate values (offset included) and their Jacobian at z (memoised)."""
        key = np.asarray(z, dtype=float).tobytes()
        if key != self._key:
            values, jac = self.surrogate.evaluate(z, self.combo)
            self.evaluations += 1
            if self.offset is not None:
                values = values + self.offset
            self._key, self._out = key, (values, jac)
        return self._out

    def objective(self, z: np.ndarray) -> tuple[float, np.ndarray]:
        values, jac = self.values(z)
        scale = 100.0 / self.base_J
        m = self.m
        return (scale * (values[:m].sum() + self.straight_J - self.base_J),
                scale * jac[:m].sum(axis=0))

    def constraints(self, z: np.ndarray) -> np.ndarray:
        values, _ = self.values(z)
        s, cfg, m = self.surrogate.settings, self.surrogate.problem.config, self.m
        return np.concatenate([
            (values[2 * m + self.pair_rows] - cfg.d_safe_m - s.separation_margin_m)
            / cfg.d_safe_m,
            (cfg.v_max_mps - s.speed_margin_mps - values[m:2 * m]) / cfg.v_max_mps])

    def constraints_jacobian(self, z: np.ndarray) -> np.ndarray:
        _, jac = self.values(z)
        cfg, m = self.surrogate.problem.config, self.m
        return np.vstack([jac[2 * m + self.pair_rows] / cfg.d_safe_m,
                          -jac[m:2 * m] / cfg.v_max_mps])

    def key(self, z: np.ndarray) -> tuple[float, float]:
        """(violation, energy J) of :mod:`trace_ocp.labels` on the surrogate at z."""
        viol, energy = labels.sort_key(*self.surrogate.totals(self.values(z)[0]),
                                       self.surrogate.problem.config)
        return float(viol), float(energy)

    def solve(self, z0: np.ndarray, max_iter: int) -> tuple[np.ndarray, int]:
        """SLSQP from z0 on the unit box: (the better of z0 and SLSQP's point by
        constrained dominance on the surrogate, SLSQP's iterations)."""
        s = self.surrogate.settings
        z0 = np.clip(np.asarray(z0, dtype=float), 0.0, 1.0)
        res = minimize(self.objective, z0, jac=True, method="SLSQP",
                       bounds=[(0.0, 1.0)] * z0.size,
                       constraints=[{"type": "ineq", "fun": self.constraints,
                                     "jac": self.constraints_jacobian}],
                       options={"maxiter": max_iter, "ftol": s.surrogate_ftol})
        z = np.clip(res.x, 0.0, 1.0)
        if not np.all(np.isfinite(z)) or self.key(z0) < self.key(z):
            z = z0
        return z, int(res.nit)

    def rank_seeds(self, seeds: np.ndarray) -> np.ndarray:
        """Indices of unit points ``seeds`` (S, 2M) from best to worst on the surrogate by
        constrained dominance (one batched evaluation)."""
        values, _ = self.surrogate.evaluate_many(seeds, self.combo, with_jac=False)
        if self.offset is not None:
            values = values + self.offset
        viol, energy = labels.sort_key(*self.surrogate.totals(values),
                                       self.surrogate.problem.config)
        return np.lexsort((energy, viol))

def solve_lockstep(surrogate: MixedSurrogate, combos: np.ndarray, z0: np.ndarray,
                   offsets: np.ndarray | None = None, max_iter: int | None = None, *,
                   separation: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """SLSQP on B surrogate NLPs at once (:class:`SurrogateNlp` rows; strategy codes
    ``combos`` (B, M), starts z0 (B, 2M), ``offsets`` (B, 2M + P) or None), advanced in
    lockstep: every step, each unfinished run takes one step of scipy's SLSQP core (the same
    reverse-communication loop as :func:`scipy.optimize.minimize`'s ``method="SLSQP"``), and
    all the points they ask for are evaluated in one compiled call. Returns (z (B, 2M): per run
    the better of its start and SLSQP's point by constrained dominance on the surrogate,
    iterations (B,)). Without that core (scipy older than 1.16; it is private API), each run
    is one ``minimize`` call, the same algorithm.

    ``separation``: the feasibility phase instead, for encounters where no combination meets
    the constraints: maximize τ ∈ [0, 1] subject to every pair row d ≥ τ·(d_safe + margin)
    and the speed rows, i.e. the smallest pair separation (labels' violation), from τ at the
    start's smallest separation."""
    s = surrogate.settings
    max_iter = s.surrogate_max_iter if max_iter is None else max_iter
    combos = np.atleast_2d(np.asarray(combos, dtype=np.int64))
    z0 = np.clip(np.atleast_2d(np.asarray(z0, dtype=float)), 0.0, 1.0)
    n_b = z0.shape[0]
    models = [SurrogateNlp(surrogate, combos[k], None if offsets is None else offsets[k])
              for k in range(n_b)]
    n_con = models[0].pair_rows.size + surrogate.n_moving
    cfg = surrogate.problem.config

    def evaluate(rows: list[int], points: np.ndarray, with_jac: bool = True
                 ) -> tuple[np.ndarray, ...]:
        values, jac = surrogate.evaluate_many(points[:, :n_z], combos[rows], with_jac=with_jac)
        if offsets is not None:
            values = values + offsets[rows]
        m = surrogate.n_moving
        scale = 100.0 / models[0].base_J
        f = scale * (values[:, :m].sum(axis=1) + models[0].straight_J - models[0].base_J)
        df = scale * jac[:, :m].sum(axis=1)
        pr = 2 * m + models[0].pair_rows
        g = np.concatenate([(values[:, pr] - cfg.d_safe_m - s.separation_margin_m)
                            / cfg.d_safe_m,
                            (cfg.v_max_mps - s.speed_margin_mps - values[:, m:2 * m])
                            / cfg.v_max_mps], axis=1)
        dg = np.concatenate([jac[:, pr] / cfg.d_safe_m, -jac[:, m:2 * m] / cfg.v_max_mps],
                            axis=1)
        if separation:
            reach = cfg.d_safe_m + s.separation_margin_m
            tau = points[:, n_z]
            f = -tau
            df = np.zeros((len(rows), n_z + 1))
            df[:, n_z] = -1.0
            g[:, :pr.size] = (values[:, pr] - tau[:, None] * reach) / cfg.d_safe_m
            column = np.zeros((len(rows), g.shape[1], 1))
            column[:, :pr.size, 0] = -reach / cfg.d_safe_m
            dg = np.concatenate([dg, column], axis=2)
        return f, df, g, dg

    n_z = z0.shape[1]
    x = z0.copy()
    if separation:
        values, _ = surrogate.evaluate_many(z0, combos, with_jac=False)
        if offsets is not None:
            values = values + offsets
        closest = values[:, 2 * surrogate.n_moving + models[0].pair_rows].min(axis=1)
        tau0 = np.clip(closest / (cfg.d_safe_m + s.separation_margin_m), 0.0, 1.0)
        x = np.column_stack([z0, tau0])
    if not lockstep_available():  # the same algorithm, one minimize() per run
        return _finish(models, z0, *sequential(evaluate, x, max_iter, s.surrogate_ftol))
    return _finish(models, z0, *lockstep(evaluate, x, n_con, max_iter, s.surrogate_ftol))



def _finish(models: list[SurrogateNlp], z0: np.ndarray, x: np.ndarray,
            iterations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per run the better of its start and SLSQP's point (constrained dominance on the
    surrogate), and the iterations."""
    z = np.clip(np.asarray(x)[:, :z0.shape[1]], 0.0, 1.0)
    for k in range(len(z)):
        if not np.all(np.isfinite(z[k])) or models[k].key(z0[k]) < models[k].key(z[k]):
            z[k] = z0[k]
    return z, np.asarray(iterations)
