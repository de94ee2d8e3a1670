"""Direct collocation of the maneuver problem (:mod:`trace_ocp.optimize.ocp.problem`), solved by
IPOPT.

Grid. Each of the four phases t1–t2–t3–t4–t5 is cut into ``intervals_per_phase`` equal
intervals; since the phase durations are expressions of t2, so are the interval lengths, while
the normalized times of the nodes are fixed. On every interval the state of each UAV is a
Lagrange polynomial through the interval's start and ``degree`` Gauss–Legendre points
(A-stable, so the stiff attitude loop, ~25 rad/s, needs no small steps); the collocation
equations impose the closed-loop ODE at the Legendre points, continuity joins the intervals,
and the energy is the Gauss quadrature of the rotor power (eqs. 24–25).

Path constraints. Speed (g1) and separation (g2) are imposed on the collocation polynomials at
the Legendre points *and* at ``checks_per_interval`` uniformly spaced points of every
interval (linear combinations of the node states, so free of extra variables): with intervals
of ~1 s and closing speeds up to 30 m/s the closest approach often falls between nodes. Their
targets enter as bounds on |v|² and |Δp|² that are set per solve.

Parameters. The encounter (positions, velocities, t_col), the trim state, the reciprocal signs
and the minimum-snap scaling factors are NLP parameters, so one solver per
(strategy, dimension, config, settings) is built and cached, in the process and on disk
(:func:`get_solver`, :mod:`trace_ocp.optimize.ocp.cache`); bounds on t2 and the attribute are set
per
solve.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import casadi as ca
import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.maneuvers.waypoints import Strategy, knot_times, plan
from trace_ocp.minsnap import N_COEF
from trace_ocp.optimize.ocp import cache
from trace_ocp.optimize.ocp.ipopt import (
    BASE_IPOPT_OPTIONS,
    NLPSOL_OPTIONS,
    MaxSeparation,
    RawSolve,
    clip_attributes,
    constraint_bounds,
    run_ipopt,
    warm_start_args,
    warm_start_solver,
)
from trace_ocp.optimize.ocp.problem import (
    N_BASE_STATES,
    N_PHASES,
    ClosedLoop,
    ReciprocalRule,
    initial_state,
    lift3,
    minsnap_hermite_sym,
    n_states,
    phase_durations_sym,
    reference_dim,
    reference_sym,
    separation_sq,
    speed_sq,
    waypoints_sym,
)

N_UAV = 2
# Euler-angle bounds on the collocated states (rad): keep iterates away from the W(η) pole at
# θ = ±90°; the simulator calls a UAV at 90° tilt lost anyway.
EULER_BOUND_RAD = 1.4
# The first solve asks for d_safe plus this margin, so that most optima fly feasible without a
# re-solve: 1 cm of separation costs ~0.01 J (1e-5 of the energy), far less than a second IPOPT
# solve costs in time. The margin can stay this small because the separation is checked densely
# enough that the model's smallest separation is the flight's (CHECKS_PER_INTERVAL).
SEPARATION_MARGIN_M = 0.01
# Separation (and speed) checks per interval besides the Legendre points. The collocated states
# fly true (node positions within 1 mm of the flight), but the closest approach falls between
# the checks, and where it does the model's smallest separation jumps as the attribute moves
# (kinks). With 4 checks on DoE encounters the flight fell 0.4–1.3 % of the closing speed (in
# m per m/s) short of the model, and on a slow 19° SC encounter by 0.24–0.44 m, growing with
# the attribute: the re-solves that raise the target by the shortfall never caught up, and the
# problem was called infeasible where a 3.000 m maneuver exists (issue #11). With 12 the model
# is within 2 cm of the flight there and all 600 verdicts of the 300-encounter comparison are
# the oracle's; an iteration costs ~6 % more (18.7 against 17.7 ms, median of 20 DC problems).
CHECKS_PER_INTERVAL = 12
# The feasibility phase's iteration limit (ipopt.MaxSeparation). On the 103 problems of the
# 300-encounter comparison whose seeding flew no feasible point, 96 of the 101 phase solves
# that converged within IPOPT's 150 iterations did so within 60 (median 21); the 4 beyond (62–99)
# were out of reach; the 5 that ran to 150 (3.5 s each) were out of reach, or had a feasible
# point that the driver's line of flights at the t2 bound finds.
SEPARATION_MAX_ITER = 60

DEFAULT_IPOPT_OPTIONS: dict[str, Any] = {
    **BASE_IPOPT_OPTIONS,
    # MUMPS' own scaling/permutation cost half the solve time and are not needed: the KKT
    # rows are already O(1) (Hermite minimum snap, objective in J). SPRAL was 3x slower.
    "mumps_scaling": 0,
    "mumps_permuting_scaling": 0,
    # METIS nested dissection keeps the fill of the interval-banded KKT (with its few dense
    # columns: t2, the attribute, the minimum-snap knot derivatives) lowest: on 10 DoE
    # problems it halved the time per iteration against MUMPS' automatic choice (AMD, AMF,
    # QAMD and PORD were no faster than the automatic one).
    "mumps_pivot_order": 5,
    "hessian_approximation": "exact",
}


@dataclass(frozen=True)
class CollocationSettings:
    """Transcription settings (numerical choices, not physical parameters)."""

    # Phase 1 ([t1, t2], 0.1–3 s, straight flight up to the maneuver start) needs fewer
    # intervals than the maneuver phases; (2, 4, 4, 4) and (4, 4, 4, 4) gave the same optimum
    # to 1e-4 J on the head-on encounter.
    intervals_per_phase: tuple[int, int, int, int] = (2, 4, 4, 4)
    degree: int = 3
    checks_per_interval: int = CHECKS_PER_INTERVAL
    ipopt: tuple[tuple[str, Any], ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        n = self.intervals_per_phase
        if len(n) != N_PHASES or any(not isinstance(k, int) or k < 1 for k in n):
            raise ValueError(f"intervals_per_phase: 4 positive integers, got {n!r}")
        if not isinstance(self.degree, int) or not 1 <= self.degree <= 9:
            raise ValueError(f"degree: must be an integer 1…9, got {self.degree!r}")
        if not isinstance(self.checks_per_interval, int) or self.checks_per_interval < 1:
            raise ValueError(f"checks_per_interval: must be >= 1, got {self.checks_per_interval}")

    def ipopt_options(self) -> dict[str, Any]:
        return {**DEFAULT_IPOPT_OPTIONS, **dict(self.ipopt)}


def _lagrange_basis(nodes: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """Values and derivatives of the Lagrange basis on ``nodes`` at ``tau``."""
    n = nodes.size
    val = np.zeros(n)
    der = np.zeros(n)
    for r in range(n):
        poly = np.poly1d([1.0])
        for m in range(n):
            if m != r:
                poly *= np.poly1d([1.0, -nodes[m]]) / (nodes[r] - nodes[m])
        val[r] = poly(tau)
        der[r] = np.polyder(poly)(tau)
    return val, der


@dataclass(frozen=True)
class _Basis:
    nodes: np.ndarray  # (d + 1,) 0 and the Legendre points
    colloc_der: np.ndarray  # (d + 1, d): dL_r/dτ at Legendre point c
    end_val: np.ndarray  # (d + 1,) L_r(1)
    quad: np.ndarray  # (d,) Gauss weights ∫_0^1 L_c
    check_tau: np.ndarray  # (q,) normalized times of the extra path-constraint checks
    check_val: np.ndarray  # (d + 1, q)


def _basis(degree: int, checks: int) -> _Basis:
    nodes = np.array([0.0, *ca.collocation_points(degree, "legendre")])
    der = np.zeros((degree + 1, degree))
    for c in range(degree):
        der[:, c] = _lagrange_basis(nodes, nodes[c + 1])[1]
    end = _lagrange_basis(nodes, 1.0)[0]
    quad = np.zeros(degree)
    for c in range(degree):
        poly = np.poly1d([1.0])
        for m in range(degree + 1):
            if m != c + 1:
                poly *= np.poly1d([1.0, -nodes[m]]) / (nodes[c + 1] - nodes[m])
        quad[c] = np.polyint(poly)(1.0)
    # The interval start (τ = 0) is itself a node; checks at k/q for k = 1…q−1 plus the
    # Legendre points cover the interval.
    check_tau = np.arange(1, checks) / checks
    check_val = np.stack([_lagrange_basis(nodes, t)[0] for t in check_tau], axis=1) \
        if check_tau.size else np.zeros((degree + 1, 0))
    return _Basis(nodes, der, end, quad, check_tau, check_val)


@dataclass
class _Layout:
    """Index slices of the decision vector and the parameter vector."""

    n_w: int = 0
    n_p: int = 0
    w_slices: dict[str, slice] = field(default_factory=dict)
    p_slices: dict[str, slice] = field(default_factory=dict)

    def add_w(self, name: str, size: int) -> slice:
        s = slice(self.n_w, self.n_w + size)
        self.w_slices[name] = s
        self.n_w += size
        return s

    def add_p(self, name: str, size: int) -> slice:
        s = slice(self.n_p, self.n_p + size)
        self.p_slices[name] = s
        self.n_p += size
        return s


class CollocationSolver:
    """The transcribed NLP for one (strategy, dim, config, settings), built once."""

    def __init__(self, strategy: Strategy, dim: int, config: TraceConfig = DEFAULT_CONFIG,
                 settings: CollocationSettings = CollocationSettings()) -> None:
        t0 = time.perf_counter()
        self._setup(strategy, dim, config, settings)
        self._build()
        self.build_s = time.perf_counter() - t0

    def _setup(self, strategy: Strategy, dim: int, config: TraceConfig,
               settings: CollocationSettings) -> None:
        """What both a build and a restore from the disk cache start from (cheap, numeric)."""
        self.strategy = strategy
        self.dim = dim
        self.config = config
        self.settings = settings
        self.rule = ReciprocalRule(strategy)
        self.rdim = reference_dim(strategy, dim)
        self.nx = n_states(config)
        self.basis = _basis(settings.degree, settings.checks_per_interval)
        # Held while the energy NLP is read from the disk cache (prepare_solve, preload).
        self._load_lock = threading.Lock()

    # -- construction ---------------------------------------------------------------------------

    def _build(self) -> None:
        cfg, d, nx, rdim = self.config, self.settings.degree, self.nx, self.rdim
        bs = self.basis
        lay = _Layout()
        sx = ca.SX
        w_parts: list[Any] = []

        def new_var(name: str, size: int) -> Any:
            lay.add_w(name, size)
            v = sx.sym(name, size)
            w_parts.append(v)
            return v

        t2 = new_var("t2", 1)
        attr = new_var("attribute", 1)
        n_kd = 3 * (N_PHASES - 1)
        kd = [ca.reshape(new_var(f"kd{u}", n_kd * rdim), n_kd, rdim) for u in range(N_UAV)]
        # Parameters.
        p_p1 = sx.sym("p1", N_UAV, self.dim)
        p_v1 = sx.sym("v1", N_UAV, self.dim)
        p_tcol = sx.sym("t_col")
        p_x0 = sx.sym("x0", nx, N_UAV)
        p_sign = sx.sym("sign", N_UAV)
        for name, sym in (("p1", p_p1), ("v1", p_v1), ("t_col", p_tcol), ("x0", p_x0),
                          ("sign", p_sign)):
            lay.add_p(name, sym.numel())
        params = ca.vertcat(*(ca.vec(s) for s in (p_p1, p_v1, p_tcol, p_x0, p_sign)))

        lift = self.rdim > self.dim  # AC of a 2-D encounter
        p1 = ca.horzcat(p_p1, sx.zeros(N_UAV, rdim - self.dim)) if lift else p_p1
        v1 = ca.horzcat(p_v1, sx.zeros(N_UAV, rdim - self.dim)) if lift else p_v1
        durations = phase_durations_sym(t2, p_tcol, cfg)

        g_eq: list[Any] = []
        alphas = []
        for u in range(N_UAV):
            wp = waypoints_sym(self.strategy, p1[u, :], v1[u, :], t2, p_tcol,
                               p_sign[u] * attr, cfg)
            resid, alpha = minsnap_hermite_sym(durations, wp, v1[u, :], v1[u, :], kd[u])
            g_eq.append(ca.vec(resid))
            alphas.append(alpha)

        loop = ClosedLoop(cfg)
        energy = 0
        # Node states per UAV and interval: the start (x0 for the first interval) and the d
        # Legendre points; ends[u][i] is the polynomial's value at the interval's end.
        interval_info = [(k, j) for k in range(N_PHASES)
                         for j in range(self.settings.intervals_per_phase[k])]
        self.n_intervals = len(interval_info)
        starts: list[list[Any]] = [[] for _ in range(N_UAV)]
        colloc: list[list[Any]] = [[] for _ in range(N_UAV)]
        ends: list[list[Any]] = [[] for _ in range(N_UAV)]
        for i, (k, j) in enumerate(interval_info):
            n_k = self.settings.intervals_per_phase[k]
            h = durations[k] / n_k
            refs = [[reference_sym(alphas[u], k, (j + bs.nodes[c + 1]) / n_k, durations[k])
                     for c in range(d)] for u in range(N_UAV)]
            for u in range(N_UAV):
                x_start = p_x0[:, u] if i == 0 else new_var(f"xs{u}_{i}", nx)
                xc = [new_var(f"xc{u}_{i}_{c}", nx) for c in range(d)]
                nodes = [x_start, *xc]
                for c in range(d):
                    pr, vr, ar = refs[u][c]
                    xdot, power = loop(xc[c], lift3(pr), lift3(vr), lift3(ar))
                    poly_der = sum(bs.colloc_der[r, c] * nodes[r] for r in range(d + 1))
                    g_eq.append(poly_der - h * xdot)
                    energy = energy + h * bs.quad[c] * power
                starts[u].append(x_start)
                colloc[u].append(xc)
                ends[u].append(sum(bs.end_val[r] * nodes[r] for r in range(d + 1)))
        for u in range(N_UAV):
            for i in range(self.n_intervals - 1):
                g_eq.append(starts[u][i + 1] - ends[u][i])
        finals = [ends[u][-1] for u in range(N_UAV)]

        # Path-constraint points: every node, the extra checks, and t5.
        path_states: list[list[Any]] = [[] for _ in range(N_UAV)]
        path_times: list[tuple[int, int, float]] = []
        for i, (k, j) in enumerate(interval_info):
            taus = [0.0, *bs.nodes[1:].tolist(), *bs.check_tau.tolist()]
            for u in range(N_UAV):
                nodes = [starts[u][i], *colloc[u][i]]
                pts = [nodes[0], *nodes[1:]]
                for q in range(bs.check_tau.size):
                    pts.append(sum(bs.check_val[r, q] * nodes[r] for r in range(d + 1)))
                # At t = 0 the state is the fixed trim: a constant constraint, left out.
                path_states[u].extend(pts[1:] if i == 0 else pts)
            path_times.extend((k, j, float(t)) for t in (taus[1:] if i == 0 else taus))
        for u in range(N_UAV):
            path_states[u].append(finals[u])
        path_times.append((N_PHASES - 1, self.settings.intervals_per_phase[-1], 0.0))
        speed = ca.vertcat(*[speed_sq(x) for u in range(N_UAV) for x in path_states[u]])
        sep = ca.vertcat(*[separation_sq(xa, xb)
                           for xa, xb in zip(path_states[0], path_states[1], strict=True)])

        w = ca.vertcat(*w_parts)
        g_eq_v = ca.vertcat(*g_eq)
        g = ca.vertcat(g_eq_v, speed, sep)
        self.n_eq = g_eq_v.numel()
        self.n_speed = speed.numel()
        self.n_sep = sep.numel()
        self.layout = lay
        self.n_variables = w.numel()
        self.path_times = path_times
        self.interval_info = interval_info

        nlp = {"x": w, "p": params, "f": energy, "g": g}
        solver = ca.nlpsol("maneuver_collocation", "ipopt", nlp,
                           NLPSOL_OPTIONS | {"ipopt": self.settings.ipopt_options()})
        diagnostics = ca.Function(
            "diagnostics", [w, params],
            [energy, ca.sqrt(speed), ca.sqrt(sep), g_eq_v, *[ca.vec(a) for a in alphas]])
        parts = ca.Function("separation_parts", [w, params], [g_eq_v, speed, sep])
        self._finish(solver, diagnostics, parts)

    def _finish(self, solver: Any, diagnostics: Any, separation_parts: Any) -> None:
        """The built (or restored) Functions, and what follows from them and the layout.
        ``solver`` is the nlpsol, or a loader of it (a restored entry reads it at first use)."""
        lay, d = self.layout, self.settings.degree
        loaded = isinstance(solver, ca.Function)
        self._solver = solver if loaded else None
        self._solver_loader = None if loaded else solver
        self._warm_solver: Any = None  # its warm-start twin, made at the first re-solve
        self.diagnostics = diagnostics
        if not isinstance(separation_parts, ca.Function):
            separation_parts = self._parts_loader(separation_parts)
        self._separation = MaxSeparation(
            "maneuver_collocation_separation", separation_parts, self.settings.ipopt_options(),
            self.config.d_safe_m, cache_key=self.cache_key(),
            sizes=(self.n_eq, self.n_speed, self.n_sep), max_iter=SEPARATION_MAX_ITER)
        # Node state indices for warm starts: (interval, node r, uav) → slice in w.
        self._node_slices = {}
        for i in range(self.n_intervals):
            for u in range(N_UAV):
                if i > 0:
                    self._node_slices[(i, 0, u)] = lay.w_slices[f"xs{u}_{i}"]
                for c in range(d):
                    self._node_slices[(i, c + 1, u)] = lay.w_slices[f"xc{u}_{i}_{c}"]
        # State bounds: Euler roll/pitch bounded, everything else free.
        lbx = np.full(self.n_variables, -np.inf)
        ubx = np.full(self.n_variables, np.inf)
        for s in self._node_slices.values():
            idx = np.arange(s.start, s.stop)
            lbx[idx[6:8]] = -EULER_BOUND_RAD
            ubx[idx[6:8]] = EULER_BOUND_RAD
        self._lbx = lbx
        self._ubx = ubx

    @property
    def solver(self) -> Any:
        """The energy NLP's IPOPT nlpsol."""
        self.prepare_solve()
        return self._solver

    def prepare_solve(self, warm: bool = False) -> float:
        """Read the energy NLP from the disk cache if that is still to do (and, with ``warm``,
        make its warm-start twin, :func:`~trace_ocp.optimize.ocp.ipopt.warm_start_solver`): the
        seconds
        it took (0 when it is in memory). A solver restored from the cache defers this ~130 MB
        read to its first solve, which many problems never make (the feasibility phase finds
        the separation out of reach). Should the file fail its check by then, it is built."""
        seconds = self._load_solver()
        if warm and self._warm_solver is None:
            t0 = time.perf_counter()
            self._warm_solver = warm_start_solver(self._solver, self.settings.ipopt_options())
            seconds += time.perf_counter() - t0
            self.build_s += time.perf_counter() - t0
        return seconds

    def _load_solver(self) -> float:
        if self._solver is not None:
            return 0.0
        t0 = time.perf_counter()
        with self._load_lock:  # a preload (:func:`preload`) may be reading it: wait for it
            if self._solver is None:
                try:
                    self._solver = self._solver_loader()
                except cache.CacheEntryError:
                    self._solver = CollocationSolver(self.strategy, self.dim, self.config,
                                                     self.settings)._solver
                self._solver_loader = None
        seconds = time.perf_counter() - t0
        self.build_s += seconds
        return seconds

    def _parts_loader(self, load: Any) -> Any:
        """The feasibility phase's rows, read from the disk cache only when its NLP must be
        built (not when that NLP is itself in the cache); built anew if the file went bad."""
        def parts() -> Any:
            try:
                return load()
            except cache.CacheEntryError:
                return CollocationSolver(self.strategy, self.dim, self.config,
                                         self.settings)._separation.parts
        return parts

    # -- disk cache (trace_ocp.optimize.ocp.cache)
    # ---------------------------------------------------------

    def cache_key(self) -> dict[str, Any]:
        """The disk-cache key of this solver
        (:func:`~trace_ocp.optimize.ocp.cache.transcription_key`)."""
        return cache.transcription_key("collocation", self.strategy, self.dim, self.config,
                                       self.settings)

    def _dump(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """The layout (JSON-ready) and the Functions that :meth:`_restore` rebuilds it from."""
        lay = self.layout
        data = {"n_w": lay.n_w, "n_p": lay.n_p, "w_slices": cache.slices_to_json(lay.w_slices),
                "p_slices": cache.slices_to_json(lay.p_slices), "n_eq": self.n_eq,
                "n_speed": self.n_speed, "n_sep": self.n_sep, "n_intervals": self.n_intervals,
                "path_times": self.path_times, "interval_info": self.interval_info}
        return data, {"solver": self.solver, "diagnostics": self.diagnostics,
                      "separation_parts": self._separation.parts}

    @classmethod
    def _restore(cls, strategy: Strategy, dim: int, config: TraceConfig,
                 settings: CollocationSettings, data: dict[str, Any],
                 functions: dict[str, Any]) -> CollocationSolver:
        self = cls.__new__(cls)
        self._setup(strategy, dim, config, settings)
        self.layout = _Layout(n_w=int(data["n_w"]), n_p=int(data["n_p"]),
                              w_slices=cache.slices_from_json(data["w_slices"]),
                              p_slices=cache.slices_from_json(data["p_slices"]))
        self.n_eq, self.n_speed, self.n_sep = (int(data[k]) for k in ("n_eq", "n_speed", "n_sep"))
        self.n_intervals = int(data["n_intervals"])
        self.n_variables = self.layout.n_w
        self.path_times = [(int(k), int(j), float(t)) for k, j, t in data["path_times"]]
        self.interval_info = [(int(k), int(j)) for k, j in data["interval_info"]]
        diagnostics = functions["diagnostics"]
        if ((diagnostics.numel_in(0), diagnostics.numel_in(1),
             *(diagnostics.numel_out(i) for i in (3, 1, 2)))
                != (self.n_variables, self.layout.n_p, self.n_eq, self.n_speed, self.n_sep)):
            raise ValueError("cached solver: sizes disagree with its layout")
        self.build_s = 0.0
        self._finish(functions["solver"], diagnostics, functions["separation_parts"])
        return self

    # -- numeric helpers ------------------------------------------------------------------------

    def initial_separation_margin_m(self, closing_speed_mps: float) -> float:
        """Separation asked of the model above d_safe in the first solve: a constant
        :data:`SEPARATION_MARGIN_M` (the dense checks make the model's separation the
        flight's, whatever the closing speed)."""
        return SEPARATION_MARGIN_M

    def node_times(self, t2_s: float, t_col_s: float) -> dict[tuple[int, int], float]:
        """Absolute time of every state node (interval, r) for a numeric t2."""
        knots = knot_times(t2_s, t_col_s, self.config.horizon_s)
        out = {}
        for i, (k, j) in enumerate(self.interval_info):
            n_k = self.settings.intervals_per_phase[k]
            h = (knots[k + 1] - knots[k]) / n_k
            for r, tau in enumerate(self.basis.nodes):
                out[(i, r)] = knots[k] + h * (j + tau)
        return out

    def path_time_values(self, t2_s: float, t_col_s: float) -> np.ndarray:
        knots = knot_times(t2_s, t_col_s, self.config.horizon_s)
        out = []
        for k, j, tau in self.path_times:
            n_k = self.settings.intervals_per_phase[k]
            out.append(knots[k] + (knots[k + 1] - knots[k]) / n_k * (j + tau))
        return np.array(out)

    def parameters(self, positions_m: np.ndarray, velocities_mps: np.ndarray,
                   t_col_s: float) -> np.ndarray:
        """The parameter vector of one encounter (designation order)."""
        lay = self.layout
        p = np.zeros(lay.n_p)
        # CasADi's vec is column-major.
        p[lay.p_slices["p1"]] = np.asarray(positions_m, float).ravel(order="F")
        p[lay.p_slices["v1"]] = np.asarray(velocities_mps, float).ravel(order="F")
        p[lay.p_slices["t_col"]] = t_col_s
        p[lay.p_slices["x0"]] = initial_state(positions_m, velocities_mps, self.config).T.ravel(
            order="F")
        p[lay.p_slices["sign"]] = self.rule.signs(np.asarray(positions_m, float),
                                                  np.asarray(velocities_mps, float))
        return p

    def _durations(self, t2_s: float, t_col_s: float) -> np.ndarray:
        return np.diff(knot_times(t2_s, t_col_s, self.config.horizon_s))

    def initial_guess(self, positions_m: np.ndarray, velocities_mps: np.ndarray,
                      t_col_s: float, t2_s: float, attribute: float, params: np.ndarray,
                      flight: Any | None = None) -> np.ndarray:
        """Warm start from a reference-simulator flight of (t2, attribute): node states are
        the flown states interpolated at the node times, coefficients the numpy minimum snap."""
        from trace_ocp.sim.flight import fly_plan, plan_trajectories

        pl = plan(self.strategy, positions_m, velocities_mps, t_col_s, t2_s, attribute,
                  self.config)
        if flight is None:
            flight = fly_plan(pl, self.config, record=True)
        lay = self.layout
        w0 = np.zeros(self.n_variables)
        w0[lay.w_slices["t2"]] = t2_s
        w0[lay.w_slices["attribute"]] = attribute
        traj = plan_trajectories(pl)
        knots = pl.times_s[0, 0]
        for u in range(N_UAV):
            kd = np.concatenate([traj[u].evaluate(knots[m:m + 1], (1, 2, 3))[:, 0, :]
                                 for m in range(1, N_PHASES)])  # (9, rdim)
            w0[lay.w_slices[f"kd{u}"]] = kd.ravel(order="F")
        t_grid = flight.t_s
        states = np.concatenate([flight.positions[0], flight.velocities[0],
                                 flight.euler_rad[0], flight.body_rates_radps[0]], axis=-1)
        times = self.node_times(t2_s, t_col_s)
        for (i, r, u), s in self._node_slices.items():
            t = times[(i, r)]
            x = np.array([np.interp(t, t_grid, states[u, :, m]) for m in range(N_BASE_STATES)])
            w0[s][:N_BASE_STATES] = x
        return w0

    # -- solve ------------------------------------------------------------------------------------

    def _bounds(self, t2_bounds: tuple[float, float], attribute_bounds: tuple[float, float]
                ) -> tuple[np.ndarray, np.ndarray]:
        lay = self.layout
        lbx = self._lbx.copy()
        ubx = self._ubx.copy()
        lbx[lay.w_slices["t2"]], ubx[lay.w_slices["t2"]] = t2_bounds
        lbx[lay.w_slices["attribute"]], ubx[lay.w_slices["attribute"]] = attribute_bounds
        return lbx, ubx

    def solve(self, params: np.ndarray, w0: np.ndarray, t2_bounds: tuple[float, float],
              attribute_bounds: tuple[float, float], separation_target_m: float,
              speed_target_mps: float, warm: RawSolve | None = None) -> RawSolve:
        """One energy solve from ``w0``; ``warm``, an earlier solve of this NLP, makes it a
        warm start from that solve's multipliers too (``w0`` is then its point)."""
        lbx, ubx = self._bounds(t2_bounds, attribute_bounds)
        lbg, ubg = constraint_bounds(self.n_eq, self.n_speed, self.n_sep, separation_target_m,
                                     speed_target_mps)
        self.prepare_solve(warm is not None)
        solver = self._solver if warm is None else self._warm_solver
        return run_ipopt(solver, x0=np.clip(w0, lbx, ubx), p=params,
                         lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg, **warm_start_args(warm))

    def solve_separation(self, params: np.ndarray, w0: np.ndarray,
                         t2_bounds: tuple[float, float], attribute_bounds: tuple[float, float],
                         separation_cap_m: float, speed_target_mps: float
                         ) -> tuple[RawSolve, float]:
        """The largest smallest separation at the path points, up to ``separation_cap_m``,
        under the same dynamics, speed limit and bounds
        (:class:`~trace_ocp.optimize.ocp.ipopt.MaxSeparation`); and the one-off build time of that
        NLP
        (0 once built)."""
        lbx, ubx = self._bounds(t2_bounds, attribute_bounds)
        return self._separation.solve(params, w0, lbx, ubx, separation_cap_m, speed_target_mps,
                                      self.evaluate)

    def attributes(self, w: np.ndarray, t2_bounds: tuple[float, float],
                   attribute_bounds: tuple[float, float]) -> tuple[float, float]:
        """(t2, attribute) of a solution, clipped into their bounds (:func:`clip_attributes`)."""
        lay = self.layout
        return clip_attributes(w[lay.w_slices["t2"]][0], w[lay.w_slices["attribute"]][0],
                               t2_bounds, attribute_bounds)

    def evaluate(self, w: np.ndarray, params: np.ndarray) -> dict[str, np.ndarray]:
        """Model energy, speeds and separations at the path points, equality residuals, α."""
        out = self.diagnostics(w, params)
        return {"energy_J": float(out[0]), "speed_mps": np.array(out[1]).ravel(),
                "separation_m": np.array(out[2]).ravel(),
                "eq_residual": np.array(out[3]).ravel(),
                "alpha": [np.array(a).reshape(N_COEF * N_PHASES, -1, order="F")
                          for a in out[4:]]}


_CACHE: dict[tuple[Any, ...], CollocationSolver] = {}
# One lock per solver key (preload() reads solvers in a thread), and one guarding that dict.
_KEY_LOCKS: dict[tuple[Any, ...], threading.Lock] = {}
_KEY_LOCKS_GUARD = threading.Lock()


def _key_lock(key: tuple[Any, ...]) -> threading.Lock:
    with _KEY_LOCKS_GUARD:
        return _KEY_LOCKS.setdefault(key, threading.Lock())


def get_solver(strategy: Strategy, dim: int, config: TraceConfig = DEFAULT_CONFIG,
               settings: CollocationSettings = CollocationSettings()
               ) -> tuple[CollocationSolver, float]:
    """The solver for this key and the seconds it took: 0 when this process already has it,
    the load time when it came from the disk cache (:mod:`trace_ocp.optimize.ocp.cache`; the energy
    NLP itself is read at its first solve, :meth:`CollocationSolver.prepare_solve`), the build
    (and store) time otherwise, or the wait for a :func:`preload` reading the same key."""
    key = (strategy, dim, config, settings)
    lock = _key_lock(key)
    t0 = time.perf_counter()
    waited = not lock.acquire(blocking=False)
    if waited:
        lock.acquire()
    try:
        if key in _CACHE:
            return _CACHE[key], (time.perf_counter() - t0 if waited else 0.0)
        solver, seconds, _ = cache.cached(
            cache.transcription_key("collocation", strategy, dim, config, settings),
            lambda: CollocationSolver(strategy, dim, config, settings),
            CollocationSolver._dump,
            lambda data, functions: CollocationSolver._restore(strategy, dim, config,
                                                               settings, data, functions),
            deferred=("solver", "separation_parts"))
        solver.build_s = seconds
        _CACHE[key] = solver
        return solver, seconds
    finally:
        lock.release()


def preload(strategies: Sequence[Strategy], dim: int, config: TraceConfig = DEFAULT_CONFIG,
            settings: CollocationSettings = CollocationSettings()) -> threading.Thread:
    """Read (or build) the energy NLPs of ``strategies`` in a background thread, started and
    returned: a caller that solves several strategies in turn has the next one's ~130 MB
    NLP read while it solves the current one (CasADi's reader releases the GIL). A solve that
    needs a solver still being read waits for it, and counts the wait in its ``build_s``."""
    def run() -> None:
        for strategy in strategies:
            try:
                get_solver(strategy, dim, config, settings)[0].prepare_solve()
            except Exception:
                # Nothing is lost: the solve that needs this solver gets it (or the same
                # error, in one line) on the main thread, instead of a thread's traceback.
                return

    thread = threading.Thread(target=run, name="trace-ocp-preload", daemon=True)
    thread.start()
    return thread
