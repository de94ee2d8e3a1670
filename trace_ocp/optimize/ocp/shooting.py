"""Single shooting of the maneuver problem (:mod:`trace_ocp.optimize.ocp.problem`), solved by IPOPT.

The second transcription of the same NLP (rockit's idea: one problem, several transcriptions).
Only the maneuver attributes are decision variables; the closed-loop ODE of both UAVs is
integrated inside the graph, so every iterate is a trajectory of the model:

* Reference. The minimum-snap coefficients (eqs. 22–23, Hermite form of
  :func:`~trace_ocp.optimize.ocp.problem.minsnap_hermite_sym`) are an explicit function of (t2,
  attribute): the C⁴…C⁶ residual is linear in the knot derivatives, which are obtained by a
  pivoted numeric solve inside the graph (differentiable, no extra variables).
* Grid. Each phase t1–t2–t3–t4–t5 is cut into a fixed number of classical Runge–Kutta (RK4)
  steps, uniform in the phase's normalized time, so the step lengths are expressions of t2.
  The step counts come from the longest each phase can be for the encounter's t_col
  (:func:`steps_per_phase`, at most :attr:`ShootingSettings.max_step_s` per step); one solver
  is cached per (strategy, dim, config, settings, step counts). The attitude loop's poles are
  at |λ| ≈ 25 rad/s, so RK4 at 0.05 s (|λ h| ≈ 1.25) is stable and, against the reference
  simulator, within 0.01 J of the flown energy.
* Objective in epigraph form. The energy (eqs. 13, 24–25, integrated with the state) is a
  third variable e with the equality E(t2, attribute) − e = 0, so IPOPT differentiates
  everything by forward mode in two directions (the objective's reverse-mode gradient through
  the integration cost as much as the whole Jacobian).
* Path constraints. Speed (g1) at every step; separation (g2) at every step and at the middle
  of every step, from the cubic Hermite interpolant of position and velocity (the closest
  approach falls between steps: at 30 m/s closing speed a half-step miss would cost up to
  9 cm at 3 m).
* Hessian: limited-memory BFGS (two active variables; the exact one costs five Jacobians).
* Speed: the RK4 step is compiled to C once per process (CasADi's JIT through the system C
  compiler) when :attr:`ShootingSettings.jit` is on; the virtual machine is ~3× slower.
"""

from __future__ import annotations

import atexit
import math
import shutil
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig
from trace_ocp.maneuvers.waypoints import Strategy, t2_bounds
from trace_ocp.minsnap import FALLING, N_COEF
from trace_ocp.optimize.ocp import cache
from trace_ocp.optimize.ocp.ipopt import BASE_IPOPT_OPTIONS, NLPSOL_OPTIONS
from trace_ocp.optimize.ocp.problem import (
    N_PHASES,
    SPACE_DIM,
    ClosedLoop,
    initial_state,
    minsnap_hermite_sym,
    phase_durations_sym,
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

REF_ROWS = 3 * SPACE_DIM  # p_ref, v_ref, a_ref of one UAV
RK4_STAGES = 3  # distinct reference times of an RK4 step: t, t + h/2, t + h

# The RK4 model flies within millimetres of the reference simulator (its only difference is the
# 20/100 Hz sample-and-hold): on 10 DoE DC problems a first solve at d_safe + 1 cm flew at
# 3.004–3.012 m, all feasible without a re-solve.
SEPARATION_MARGIN_M = 0.01
# The feasibility phase's iteration limit (ipopt.MaxSeparation): its L-BFGS iterations are
# cheap (~10 ms) but many (head-on SC: 101 to the out-of-reach verdict); 120 keeps it under
# ~1.5 s.
SEPARATION_MAX_ITER = 120

DEFAULT_IPOPT_OPTIONS: dict[str, Any] = {
    **BASE_IPOPT_OPTIONS,
    "hessian_approximation": "limited-memory",
    # Two active variables: a short memory is enough, and each stored pair costs back-solves
    # with the ~1400 path constraints. 2 pairs against IPOPT's default 6: median 16 iterations
    # against 15, 32 ms per iteration against 47, and no more 80-iteration stalls (10 DoE DC
    # problems).
    "limited_memory_max_history": 2,
}


@dataclass(frozen=True)
class ShootingSettings:
    """Transcription settings (numerical choices, not physical parameters)."""

    max_step_s: float = 0.05
    jit: bool = True
    jit_flags: tuple[str, ...] = ("-O2",)
    ipopt: tuple[tuple[str, Any], ...] = field(default_factory=tuple)

    def __post_init__(self) -> None:
        if not (isinstance(self.max_step_s, (int, float)) and 0.0 < self.max_step_s <= 0.1):
            # Above 0.1 s RK4 leaves its stability region on the attitude poles (|λ h| > 2.5).
            raise ValueError(f"max_step_s: must lie in (0, 0.1] s, got {self.max_step_s!r}")
        if not isinstance(self.jit, bool):
            raise ValueError(f"jit: must be True or False, got {self.jit!r}")

    def ipopt_options(self) -> dict[str, Any]:
        return {**DEFAULT_IPOPT_OPTIONS, **dict(self.ipopt)}


def steps_per_phase(t_col_s: float, config: TraceConfig = DEFAULT_CONFIG,
                    settings: ShootingSettings = ShootingSettings()) -> tuple[int, ...]:
    """RK4 steps per phase: each phase's longest duration over the t2 range, over max_step_s."""
    lo, hi = t2_bounds(t_col_s, config)
    longest = (hi, t_col_s - lo, t_col_s - lo, config.horizon_s - 2.0 * t_col_s + hi)
    return tuple(max(1, math.ceil(d / settings.max_step_s - 1e-9)) for d in longest)


_JIT_DIRECTORY: list[str] = []


def _jit_directory() -> str:
    """A private temporary directory for the JIT's C sources and shared objects, removed at exit
    (CasADi writes them to the working directory otherwise, and cached solvers are never
    destroyed, so they would be left behind)."""
    if not _JIT_DIRECTORY:
        path = tempfile.mkdtemp(prefix="trace_ocp_jit_")
        atexit.register(shutil.rmtree, path, ignore_errors=True)
        _JIT_DIRECTORY.append(path)
    return _JIT_DIRECTORY[0] + "/"


def _reference_weights(n_steps: int) -> np.ndarray:
    """(3, 2 n + 1, 8): d^k/ds^k of s^j at the half-step normalized times s = m / (2 n)."""
    s = np.arange(2 * n_steps + 1) / (2 * n_steps)
    w = np.zeros((3, s.size, N_COEF))
    for k in range(3):
        for j in range(k, N_COEF):
            w[k, :, j] = FALLING[k, j] * s ** (j - k)
    return w


class ShootingSolver(SamplingMethod):
    """The single-shooting NLP for one (strategy, dim, config, settings, steps), built once."""

    method = "shooting"
    separation_max_iter = SEPARATION_MAX_ITER
    # Not from the flown root: L-BFGS, whose first curvature pairs are then taken on the
    # separation boundary, took 27 and 21 iterations from there on the benchmark's DC and SC
    # problems against 13 and 12 from the seed grid's best, to the same optima.
    root_start = False

    def __init__(self, strategy: Strategy, dim: int, steps: tuple[int, ...],
                 config: TraceConfig = DEFAULT_CONFIG,
                 settings: ShootingSettings = ShootingSettings()) -> None:
        t0 = time.perf_counter()
        self._setup(strategy, dim, steps, config, settings)
        self._build()
        self.build_s = time.perf_counter() - t0

    def _setup(self, strategy: Strategy, dim: int, steps: tuple[int, ...], config: TraceConfig,
               settings: ShootingSettings) -> None:
        """What both a build and a restore from the disk cache start from (cheap)."""
        super()._setup(strategy, dim, config, settings)
        self.steps = tuple(steps)
        self.loop = ClosedLoop(config)
        self.nx = self.loop.nx

    # -- construction ---------------------------------------------------------------------------

    def _step_function(self) -> Any:
        """One RK4 step of both UAVs' closed loops, the energy as the last state."""
        nx = self.nx
        x = ca.SX.sym("x", N_UAV * nx + 1)
        refs = ca.SX.sym("refs", REF_ROWS * N_UAV, RK4_STAGES)
        h = ca.SX.sym("h")

        def rhs(xx: Any, stage: int) -> Any:
            parts, power = [], 0
            for u in range(N_UAV):
                r = refs[REF_ROWS * u:REF_ROWS * (u + 1), stage]
                xdot, p_u = self.loop(xx[nx * u:nx * (u + 1)], r[0:3], r[3:6], r[6:9])
                parts.append(xdot)
                power = power + p_u
            return ca.vertcat(*parts, power)

        k1 = rhs(x, 0)
        k2 = rhs(x + h / 2 * k1, 1)
        k3 = rhs(x + h / 2 * k2, 1)
        k4 = rhs(x + h * k3, 2)
        x_next = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        opts: dict[str, Any] = {}
        if self.settings.jit:
            # The directory is removed at exit as a whole, so CasADi need not remove its files
            # (it would try after the directory is gone, and warn).
            # "embed": a saved solver (trace_ocp.optimize.ocp.cache) carries the compiled code, so
            # loading it compiles nothing.
            opts = {"jit": True, "compiler": "shell", "jit_cleanup": False,
                    "jit_serialize": "embed",
                    "jit_options": {"flags": list(self.settings.jit_flags), "verbose": False,
                                    "directory": _jit_directory(), "cleanup": False}}
        try:
            return ca.Function("rk4_step", [x, refs, h], [x_next], opts)
        except RuntimeError as exc:  # no usable C compiler
            raise ValueError(f"jit: compiling the RK4 step failed ({exc}); install a C "
                             "compiler or use ShootingSettings(jit=False)") from None

    def _minsnap(self) -> tuple[Any, Any]:
        """SX functions of (t2, attribute, encounter) → (A, r0) with C⁴…C⁶ residual A kd + r0,
        and → α given kd."""
        cfg, rdim, dim = self.config, self.rdim, self.dim
        t2, attr, t_col = ca.SX.sym("t2"), ca.SX.sym("attribute"), ca.SX.sym("t_col")
        p1, v1 = ca.SX.sym("p1", N_UAV, dim), ca.SX.sym("v1", N_UAV, dim)
        sign = ca.SX.sym("sign", N_UAV)
        n_kd = 3 * (N_PHASES - 1) * rdim
        kd = ca.SX.sym("kd", n_kd * N_UAV)
        if rdim > dim:
            p1l = ca.horzcat(p1, ca.SX.zeros(N_UAV, rdim - dim))
            v1l = ca.horzcat(v1, ca.SX.zeros(N_UAV, rdim - dim))
        else:
            p1l, v1l = p1, v1
        durations = phase_durations_sym(t2, t_col, cfg)
        resid, alpha = [], []
        for u in range(N_UAV):
            wp = waypoints_sym(self.strategy, p1l[u, :], v1l[u, :], t2, t_col,
                               sign[u] * attr, cfg)
            kd_u = ca.reshape(kd[n_kd * u:n_kd * (u + 1)], 3 * (N_PHASES - 1), rdim)
            r, a = minsnap_hermite_sym(durations, wp, v1l[u, :], v1l[u, :], kd_u)
            resid.append(ca.vec(r))
            alpha.append(ca.vec(a))
        res = ca.vertcat(*resid)
        inputs = [t2, attr, p1, v1, t_col, sign]
        system = ca.Function("minsnap_system", inputs,
                             [ca.jacobian(res, kd), ca.substitute(res, kd, ca.DM.zeros(kd.shape))])
        coefficients = ca.Function("minsnap_alpha", [*inputs, kd], alpha)
        return system, coefficients

    def _build(self) -> None:
        cfg, nx, rdim, dim = self.config, self.nx, self.rdim, self.dim
        mx = ca.MX
        t2, attr, e_J = mx.sym("t2"), mx.sym("attribute"), mx.sym("energy_J")
        p_p1, p_v1 = mx.sym("p1", N_UAV, dim), mx.sym("v1", N_UAV, dim)
        p_tcol, p_x0, p_sign = mx.sym("t_col"), mx.sym("x0", nx, N_UAV), mx.sym("sign", N_UAV)
        params = ca.vertcat(ca.vec(p_p1), ca.vec(p_v1), p_tcol, ca.vec(p_x0), p_sign)

        system, coefficients = self._minsnap()
        enc = [t2, attr, p_p1, p_v1, p_tcol, p_sign]
        a_mat, r0 = system(*enc)
        kd = -ca.solve(a_mat, r0, "qr")
        alphas = coefficients(*enc, kd)  # per UAV vec(32 × rdim)
        durations = phase_durations_sym(t2, p_tcol, cfg)

        ref_cols, h_cols = [], []
        for k, n_k in enumerate(self.steps):
            weights = _reference_weights(n_k)
            rows = []
            for u in range(N_UAV):
                seg = ca.reshape(alphas[u], N_COEF * N_PHASES, rdim)[N_COEF * k:N_COEF * (k + 1), :]
                for d in range(3):
                    m = ca.mtimes(ca.DM(weights[d]), seg) / durations[k] ** d  # (2n+1, rdim)
                    if rdim < SPACE_DIM:
                        m = ca.horzcat(m, mx.zeros(m.shape[0], SPACE_DIM - rdim))
                    rows.append(m.T)
            ref = ca.vertcat(*rows)  # (9 U, 2 n + 1): u-major, then p/v/a, then axis
            cols = [c for j in range(n_k) for c in (2 * j, 2 * j + 1, 2 * j + 2)]
            ref_cols.append(ref[:, cols])
            h_cols.append(ca.repmat(durations[k] / n_k, 1, n_k))
        n_total = sum(self.steps)
        roll = self._step_function().mapaccum("rk4_roll", n_total)
        x_init = ca.vertcat(ca.vec(p_x0), 0)
        hs = ca.horzcat(*h_cols)
        traj = roll(x_init, ca.horzcat(*ref_cols), hs)  # (U nx + 1, n_total)
        energy = traj[-1, -1]
        # Every step end, and the step middles by the cubic Hermite interpolant of (p, v).
        states = ca.horzcat(x_init, traj)
        pos = [states[nx * u:nx * u + 3, :] for u in range(N_UAV)]
        vel = [states[nx * u + 3:nx * u + 6, :] for u in range(N_UAV)]
        mids = [0.5 * (p[:, :-1] + p[:, 1:]) + (v[:, :-1] - v[:, 1:]) * ca.repmat(hs, 3, 1) / 8
                for p, v in zip(pos, vel, strict=True)]
        speed = ca.vertcat(*[ca.sum1(v[:, 1:] ** 2).T for v in vel])
        sep_ends = ca.sum1((pos[0][:, 1:] - pos[1][:, 1:]) ** 2).T
        sep_mids = ca.sum1((mids[0] - mids[1]) ** 2).T
        sep = ca.vertcat(sep_ends, sep_mids)

        w = ca.vertcat(t2, attr, e_J)  # (t2, attribute) first: sampling.T2_INDEX, ATTRIBUTE_INDEX
        g_eq = energy - e_J
        solver = cache.nlpsol("maneuver_shooting", "ipopt",
                           {"x": w, "p": params, "f": e_J, "g": ca.vertcat(g_eq, speed, sep)},
                           NLPSOL_OPTIONS | {"ipopt": self.settings.ipopt_options()})
        diagnostics = diagnostics_function(w, params, energy, speed, sep,
                                           ca.mtimes(a_mat, kd) + r0, alphas)
        # Reuses the compiled RK4 roll: no second JIT build. L-BFGS here too: on 7 infeasible
        # DoE SC problems the exact Hessian converged on all (L-BFGS hit the iteration limit on
        # 2 flat ones) and saved 2 s, but its build took 8.6 s.
        self._finish(solver, diagnostics, separation_parts_function(w, params, g_eq, speed, sep))

    # -- disk cache (trace_ocp.optimize.ocp.cache) ----------------------------------------------

    def _key_extra(self) -> dict[str, Any]:
        """The RK4 grid (:func:`steps_per_phase`)."""
        return {"steps": list(self.steps)}

    def _dump(self) -> tuple[dict[str, Any], dict[str, Any]]:
        # The compiled code is embedded, but loading it writes the shared objects back to the
        # JIT directory the builder used: see get_solver.
        data = {"jit_directory": _jit_directory() if self.settings.jit else None}
        return data, self._functions()

    @classmethod
    def _restore(cls, strategy: Strategy, dim: int, steps: tuple[int, ...],
                 config: TraceConfig, settings: ShootingSettings, functions: dict[str, Any]
                 ) -> ShootingSolver:
        self = cls.__new__(cls)
        self._setup(strategy, dim, steps, config, settings)
        self.build_s = 0.0
        self._finish(functions["solver"], functions["diagnostics"], functions["separation_parts"])
        return self

    # -- numeric helpers ------------------------------------------------------------------------

    def initial_separation_margin_m(self, closing_speed_mps: float) -> float:
        """Separation asked of the model above d_safe in the first solve: a constant
        :data:`SEPARATION_MARGIN_M` (the model is the flight up to its 20/100 Hz holds)."""
        return SEPARATION_MARGIN_M

    def parameters(self, positions_m: np.ndarray, velocities_mps: np.ndarray,
                   t_col_s: float) -> np.ndarray:
        """The parameter vector of one encounter (designation order)."""
        p = np.asarray(positions_m, float)
        v = np.asarray(velocities_mps, float)
        # CasADi's vec is column-major.
        return np.concatenate([p.ravel(order="F"), v.ravel(order="F"), [float(t_col_s)],
                               initial_state(p, v, self.config).ravel(), self.rule.signs(p, v)])

    def initial_guess(self, positions_m: np.ndarray, velocities_mps: np.ndarray,
                      t_col_s: float, t2_s: float, attribute: float,
                      params: np.ndarray) -> np.ndarray:
        """(t2, attribute) and the model's own energy there (the epigraph variable)."""
        w0 = np.zeros(self.n_variables)
        w0[T2_INDEX], w0[ATTRIBUTE_INDEX] = t2_s, attribute
        w0[-1] = self.evaluate(w0, params)["energy_J"]
        return w0


_CACHE: dict[tuple[Any, ...], ShootingSolver] = {}


def get_solver(strategy: Strategy, dim: int, t_col_s: float,
               config: TraceConfig = DEFAULT_CONFIG,
               settings: ShootingSettings = ShootingSettings()) -> tuple[ShootingSolver, float]:
    """The solver for this encounter's grid and the seconds it took: 0 when this process
    already has it, the load time when it came from the disk cache
    (:mod:`trace_ocp.optimize.ocp.cache`), the build (and store) time otherwise."""
    steps = steps_per_phase(t_col_s, config, settings)
    key = (strategy, dim, config, settings, steps)
    if key in _CACHE:
        return _CACHE[key], 0.0
    disk_key = cache.transcription_key("shooting", strategy, dim, config, settings,
                                       steps=list(steps))
    # CasADi writes an entry's embedded shared objects back to the builder's JIT directory
    # when it loads them. If that directory is gone (its process ended), the one CasADi
    # re-creates is this process's to remove at exit, as its own JIT directory is.
    jit_dir = (cache.peek(disk_key) or {}).get("jit_directory")
    if jit_dir and not Path(jit_dir).exists():
        atexit.register(shutil.rmtree, jit_dir, ignore_errors=True)
    solver, seconds, _ = cache.cached(
        disk_key,
        lambda: ShootingSolver(strategy, dim, steps, config, settings),
        ShootingSolver._dump,
        lambda _, functions: ShootingSolver._restore(strategy, dim, steps, config, settings,
                                                      functions))
    solver.build_s = seconds
    _CACHE[key] = solver
    return solver, seconds
