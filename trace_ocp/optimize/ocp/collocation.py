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
from trace_ocp.optimize.ocp import cache
from trace_ocp.optimize.ocp.ipopt import BASE_IPOPT_OPTIONS, NLPSOL_OPTIONS
from trace_ocp.optimize.ocp.problem import (
    N_BASE_STATES,
    N_PHASES,
    ClosedLoop,
    initial_state,
    lift3,
    minsnap_hermite_sym,
    n_states,
    phase_durations_sym,
    reference_sym,
    separation_sq,
    speed_sq,
    waypoints_sym,
)
from trace_ocp.optimize.ocp.sampling import (
    ATTRIBUTE_INDEX,
    N_UAV,
    T2_INDEX,
    SamplingMethod,
    diagnostics_function,
    separation_parts_function,
)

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


@dataclass
class _Graph:
    """The symbols of one collocation graph while :meth:`CollocationSolver._build` builds it:
    the decision vector's parts in order (t2, the attribute, the knot derivatives, the node
    states) and the parameters."""

    layout: _Layout
    w_parts: list[Any] = field(default_factory=list)
    params: dict[str, Any] = field(default_factory=dict)

    def new_var(self, name: str, size: int) -> Any:
        self.layout.add_w(name, size)
        v = ca.SX.sym(name, size)
        self.w_parts.append(v)
        return v

    def new_param(self, name: str, rows: int, cols: int = 1) -> Any:
        self.layout.add_p(name, rows * cols)
        self.params[name] = ca.SX.sym(name, rows, cols)
        return self.params[name]


@dataclass
class _Nodes:
    """Node states per UAV and interval: the start (x0 for the first interval) and the d
    Legendre points; ``ends[u][i]`` is the polynomial's value at the interval's end."""

    starts: list[list[Any]]
    colloc: list[list[Any]]
    ends: list[list[Any]]


class CollocationSolver(SamplingMethod):
    """The transcribed NLP for one (strategy, dim, config, settings), built once."""

    method = "collocation"
    separation_max_iter = SEPARATION_MAX_ITER

    def __init__(self, strategy: Strategy, dim: int, config: TraceConfig = DEFAULT_CONFIG,
                 settings: CollocationSettings = CollocationSettings()) -> None:
        t0 = time.perf_counter()
        self._setup(strategy, dim, config, settings)
        self._build()
        self.build_s = time.perf_counter() - t0

    def _setup(self, strategy: Strategy, dim: int, config: TraceConfig,
               settings: CollocationSettings) -> None:
        super()._setup(strategy, dim, config, settings)
        self.nx = n_states(config)
        self.basis = _basis(settings.degree, settings.checks_per_interval)
        self.interval_info = [(k, j) for k in range(N_PHASES)
                              for j in range(settings.intervals_per_phase[k])]
        self.n_intervals = len(self.interval_info)
        # Held while the energy NLP is read from the disk cache (prepare_solve, preload).
        self._load_lock = threading.Lock()

    # -- construction ---------------------------------------------------------------------------

    def _symbols(self) -> _Graph:
        """(t2, attribute) first (sampling.T2_INDEX, ATTRIBUTE_INDEX), then each UAV's knot
        derivatives; the encounter's parameters."""
        gr = _Graph(_Layout())
        gr.new_var("t2", 1)
        gr.new_var("attribute", 1)
        n_kd = 3 * (N_PHASES - 1)
        for u in range(N_UAV):
            gr.new_var(f"kd{u}", n_kd * self.rdim)
        gr.new_param("p1", N_UAV, self.dim)
        gr.new_param("v1", N_UAV, self.dim)
        gr.new_param("t_col", 1)
        gr.new_param("x0", self.nx, N_UAV)
        gr.new_param("sign", N_UAV)
        return gr

    def _minsnap(self, gr: _Graph, durations: list[Any]) -> tuple[list[Any], list[Any]]:
        """Each UAV's waypoints (eq. 20) and minimum snap (eqs. 22–23, Hermite form): the
        C⁴…C⁶ residuals and α."""
        t2, attr = gr.w_parts[T2_INDEX], gr.w_parts[ATTRIBUTE_INDEX]
        p1, v1, sign = gr.params["p1"], gr.params["v1"], gr.params["sign"]
        if self.rdim > self.dim:  # AC of a 2-D encounter
            p1 = ca.horzcat(p1, ca.SX.zeros(N_UAV, self.rdim - self.dim))
            v1 = ca.horzcat(v1, ca.SX.zeros(N_UAV, self.rdim - self.dim))
        g_eq, alphas = [], []
        n_kd = 3 * (N_PHASES - 1)
        for u in range(N_UAV):
            wp = waypoints_sym(self.strategy, p1[u, :], v1[u, :], t2, gr.params["t_col"],
                               sign[u] * attr, self.config)
            kd = ca.reshape(gr.w_parts[2 + u], n_kd, self.rdim)
            resid, alpha = minsnap_hermite_sym(durations, wp, v1[u, :], v1[u, :], kd)
            g_eq.append(ca.vec(resid))
            alphas.append(alpha)
        return g_eq, alphas

    def _collocate(self, gr: _Graph, durations: list[Any], alphas: list[Any]
                   ) -> tuple[Any, list[Any], _Nodes]:
        """The collocation equations of both UAVs' closed loops on every interval, the
        continuity between intervals, and the energy's Gauss quadrature (eqs. 24–25)."""
        d, nx, bs = self.settings.degree, self.nx, self.basis
        loop = ClosedLoop(self.config)
        energy: Any = 0
        g_eq: list[Any] = []
        nodes = _Nodes([[] for _ in range(N_UAV)], [[] for _ in range(N_UAV)],
                       [[] for _ in range(N_UAV)])
        for i, (k, j) in enumerate(self.interval_info):
            n_k = self.settings.intervals_per_phase[k]
            h = durations[k] / n_k
            for u in range(N_UAV):
                x_start = gr.params["x0"][:, u] if i == 0 else gr.new_var(f"xs{u}_{i}", nx)
                xc = [gr.new_var(f"xc{u}_{i}_{c}", nx) for c in range(d)]
                x_nodes = [x_start, *xc]
                for c in range(d):
                    pr, vr, ar = reference_sym(alphas[u], k, (j + bs.nodes[c + 1]) / n_k,
                                               durations[k])
                    xdot, power = loop(xc[c], lift3(pr), lift3(vr), lift3(ar))
                    poly_der = sum(bs.colloc_der[r, c] * x_nodes[r] for r in range(d + 1))
                    g_eq.append(poly_der - h * xdot)
                    energy = energy + h * bs.quad[c] * power
                nodes.starts[u].append(x_start)
                nodes.colloc[u].append(xc)
                nodes.ends[u].append(sum(bs.end_val[r] * x_nodes[r] for r in range(d + 1)))
        for u in range(N_UAV):
            for i in range(self.n_intervals - 1):
                g_eq.append(nodes.starts[u][i + 1] - nodes.ends[u][i])
        return energy, g_eq, nodes

    def _path_points(self, nodes: _Nodes) -> tuple[list[list[Any]], list[tuple[int, int, float]]]:
        """The states where g1 and g2 are imposed: every node, the extra checks, and t5; and
        their (phase, interval in phase, normalized time)."""
        bs, d = self.basis, self.settings.degree
        path_states: list[list[Any]] = [[] for _ in range(N_UAV)]
        path_times: list[tuple[int, int, float]] = []
        for i, (k, j) in enumerate(self.interval_info):
            taus = [0.0, *bs.nodes[1:].tolist(), *bs.check_tau.tolist()]
            for u in range(N_UAV):
                pts = [nodes.starts[u][i], *nodes.colloc[u][i]]
                pts += [sum(bs.check_val[r, q] * pts[r] for r in range(d + 1))
                        for q in range(bs.check_tau.size)]
                # At t = 0 the state is the fixed trim: a constant constraint, left out.
                path_states[u].extend(pts[1:] if i == 0 else pts)
            path_times.extend((k, j, float(t)) for t in (taus[1:] if i == 0 else taus))
        for u in range(N_UAV):
            path_states[u].append(nodes.ends[u][-1])
        path_times.append((N_PHASES - 1, self.settings.intervals_per_phase[-1], 0.0))
        return path_states, path_times

    def _build(self) -> None:
        gr = self._symbols()
        p = gr.params
        durations = phase_durations_sym(gr.w_parts[T2_INDEX], p["t_col"], self.config)
        g_minsnap, alphas = self._minsnap(gr, durations)
        energy, g_dynamics, nodes = self._collocate(gr, durations, alphas)
        path_states, self.path_times = self._path_points(nodes)
        speed = ca.vertcat(*[speed_sq(x) for u in range(N_UAV) for x in path_states[u]])
        sep = ca.vertcat(*[separation_sq(xa, xb)
                           for xa, xb in zip(path_states[0], path_states[1], strict=True)])
        w = ca.vertcat(*gr.w_parts)
        params = ca.vertcat(*(ca.vec(p[name]) for name in gr.layout.p_slices))
        g_eq = ca.vertcat(*g_minsnap, *g_dynamics)
        self.layout = gr.layout
        nlp = {"x": w, "p": params, "f": energy, "g": ca.vertcat(g_eq, speed, sep)}
        solver = cache.nlpsol("maneuver_collocation", "ipopt", nlp,
                           NLPSOL_OPTIONS | {"ipopt": self.settings.ipopt_options()})
        self._finish(solver, diagnostics_function(w, params, energy, speed, sep, g_eq, alphas),
                     separation_parts_function(w, params, g_eq, speed, sep),
                     (g_eq.numel(), speed.numel(), sep.numel()))

    def _finish(self, solver: Any, diagnostics: Any, separation_parts: Any,
                sizes: tuple[int, int, int] | None = None) -> None:
        """The built (or restored) Functions (:meth:`SamplingMethod._finish`); ``solver`` is
        the nlpsol, or a loader of it (a restored entry reads it at first use), and
        ``separation_parts`` may be a loader too."""
        lay = self.layout
        if (lay.w_slices["t2"].start, lay.w_slices["attribute"].start) != (T2_INDEX,
                                                                          ATTRIBUTE_INDEX):
            raise ValueError("collocation layout: (t2, attribute) must lead w")
        loaded = isinstance(solver, ca.Function)
        self._solver_loader = None if loaded else solver
        if not isinstance(separation_parts, ca.Function):
            separation_parts = self._parts_loader(separation_parts)
        # Node state indices for warm starts: (interval, node r, uav) → slice in w.
        self._node_slices = {}
        for i in range(self.n_intervals):
            for u in range(N_UAV):
                if i > 0:
                    self._node_slices[(i, 0, u)] = lay.w_slices[f"xs{u}_{i}"]
                for c in range(self.settings.degree):
                    self._node_slices[(i, c + 1, u)] = lay.w_slices[f"xc{u}_{i}_{c}"]
        super()._finish(solver if loaded else None, diagnostics, separation_parts, sizes)

    def _state_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Euler roll/pitch of every node state bounded (:data:`EULER_BOUND_RAD`)."""
        lbx, ubx = super()._state_bounds()
        for s in self._node_slices.values():
            idx = np.arange(s.start, s.stop)
            lbx[idx[6:8]] = -EULER_BOUND_RAD
            ubx[idx[6:8]] = EULER_BOUND_RAD
        return lbx, ubx

    def _load_solver(self) -> float:
        """A solver restored from the disk cache defers the ~130 MB read of its energy NLP to
        its first solve, which many problems never make (the feasibility phase finds the
        separation out of reach); should the file fail its check by then, it is built."""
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

    # -- disk cache (trace_ocp.optimize.ocp.cache) ----------------------------------------------

    def _dump(self) -> tuple[dict[str, Any], dict[str, Any]]:
        """The layout (JSON-ready) and the Functions that :meth:`_restore` rebuilds it from."""
        lay = self.layout
        data = {"n_w": lay.n_w, "n_p": lay.n_p, "w_slices": cache.slices_to_json(lay.w_slices),
                "p_slices": cache.slices_to_json(lay.p_slices), "n_eq": self.n_eq,
                "n_speed": self.n_speed, "n_sep": self.n_sep, "path_times": self.path_times}
        return data, self._functions()

    @classmethod
    def _restore(cls, strategy: Strategy, dim: int, config: TraceConfig,
                 settings: CollocationSettings, data: dict[str, Any],
                 functions: dict[str, Any]) -> CollocationSolver:
        self = cls.__new__(cls)
        self._setup(strategy, dim, config, settings)
        self.layout = _Layout(n_w=int(data["n_w"]), n_p=int(data["n_p"]),
                              w_slices=cache.slices_from_json(data["w_slices"]),
                              p_slices=cache.slices_from_json(data["p_slices"]))
        sizes = tuple(int(data[k]) for k in ("n_eq", "n_speed", "n_sep"))
        self.path_times = [(int(k), int(j), float(t)) for k, j, t in data["path_times"]]
        diagnostics = functions["diagnostics"]
        if ((diagnostics.numel_in("w"), diagnostics.numel_in("p"),
             *(diagnostics.numel_out(name) for name in ("eq_residual", "speed_mps",
                                                         "separation_m")))
                != (self.layout.n_w, self.layout.n_p, *sizes)):
            raise ValueError("cached solver: sizes disagree with its layout")
        self.build_s = 0.0
        self._finish(functions["solver"], diagnostics, functions["separation_parts"], sizes)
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
        w0[T2_INDEX] = t2_s
        w0[ATTRIBUTE_INDEX] = attribute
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
