"""The figures of docs/inflight.md: one noisy encounter flown with the decision in flight and
with ORCA (both trajectories, the separation and each UAV's decision over time), the panel's
separations against first-sight time to collision, and one encounter of six UAVs flown with
the joint decision and with ORCA, with exact views and under noise (with and without the
guard).

    python -m trace_ocp.decide.loop.figures --out docs/inflight [--only two|n]
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, TraceConfig

__all__ = ["encounter_figure", "main", "n_uav_encounter", "n_uav_figure",
           "n_uav_noise_figure", "panel", "panel_figure"]

# The figure's encounter: a 150° approach at 9 and 6 m/s, missing by 0.6 m, first seen at
# t_col = 7.5 s, under (0.1 m, 0.1 m/s) per-sample noise; seed 0.
FIGURE_SPEEDS_MPS = (9.0, 6.0)
FIGURE_HEADING_B_DEG = 150.0
FIGURE_MISS_M = 0.6
FIGURE_T_COL_S = 7.5
FIGURE_SIGMAS = (0.1, 0.1)
# The panel: the first 64 test encounters of the committed SC/DC/BP data set, each first seen at
# a t_col drawn uniformly in 2.7–10 s (seed 11), the off-manifold range.
PANEL_SIZE = 64
PANEL_T_COL_RANGE_S = (2.7, 10.0)
PANEL_SEED = 11
# The N-UAV figure: a random encounter of the kind (mixed_bench.random_encounter: every
# UAV in conflict, the paths within 1 m of a point passed 5–8 s after first sight), exact
# views.
N_FIGURE_UAVS = 6
N_FIGURE_SEED = 106
# The N-UAV noise figure: encounter 7 of the same draw's 30 (tests/benchmarks'), flown among the
# first 8 so that its noise is the study's (noise_rng(seed 0, encounter 7)), under
# FIGURE_SIGMAS; without the guard its closest pair passed at 0.12 m.
N_NOISE_ENCOUNTERS = 30
N_NOISE_INDEX = 7


def figure_encounter() -> tuple[np.ndarray, np.ndarray]:
    """(1, 2, 2) states of the figure's encounter at first sight."""
    s_a, s_b = FIGURE_SPEEDS_MPS
    h = np.radians(FIGURE_HEADING_B_DEG)
    v = np.array([[s_a, 0.0], [s_b * np.cos(h), s_b * np.sin(h)]])
    at_col = np.array([[0.0, 0.0], [0.0, FIGURE_MISS_M]])
    return (at_col - v * FIGURE_T_COL_S)[None], v[None]


def panel(data: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(positions (64, 2, 2), velocities, first-sight t_col) of the figure's panel."""
    from trace_ocp.dataset import load_dataset

    columns, _ = load_dataset(data)
    rows = np.flatnonzero(np.asarray(columns["split"]) == "test")[:PANEL_SIZE]
    f = np.asarray(columns["features"])[rows]
    p = np.stack([f[:, 0:2], f[:, 4:6]], axis=1)
    v = np.stack([f[:, 2:4], f[:, 6:8]], axis=1)
    rng = np.random.default_rng(PANEL_SEED)
    t_col = rng.uniform(*PANEL_T_COL_RANGE_S, p.shape[0])
    # The DoE's pairs meet at t_col_doe_s; shifted back along their paths they meet at t_col.
    return p + v * (DEFAULT_CONFIG.t_col_doe_s - t_col)[:, None, None], v, t_col


def encounter_figure(out: Path, models: object, config: TraceConfig = DEFAULT_CONFIG) -> dict:
    """docs/inflight/encounter.png: paths, separation and decisions of one noisy encounter."""
    from trace_ocp.decide.decide import CODE_NAME
    from trace_ocp.decide.loop import Sensing, fly_in_flight
    from trace_ocp.decide.loop.orca_loop import fly_orca_in_flight
    from trace_ocp.plotting import UAV_COLOURS, figure

    p, v = figure_encounter()
    sensing = Sensing(*FIGURE_SIGMAS)
    trace = fly_in_flight(p, v, models, sensing=sensing, seed=0, record=True, config=config)
    orca = fly_orca_in_flight(p, v, sensing=sensing, seed=0, record=True, config=config)
    t = np.arange(trace.positions_m.shape[2]) * config.inner_dt_s
    with figure(out / "encounter.png", flag="--out", figsize=(12, 8), nrows=2, ncols=2) as (
            fig, ax):
        for u in range(2):
            for result, style, name in ((trace, "-", "TRACE in flight"), (orca, ":", "ORCA")):
                xy = result.positions_m[0, u]
                ax[0, 0].plot(xy[:, 0], xy[:, 1], style, color=UAV_COLOURS[u],
                              label=f"UAV {u + 1}, {name}")
        ax[0, 0].set(xlabel="x (m)", ylabel="y (m)", title="flown paths", aspect="equal")
        ax[0, 0].legend(fontsize=7)
        _plot_separation(ax[0, 1], trace, orca, t, config, "separation (m)", 10.0,
                         "separation")
        names = {-1: "none", **CODE_NAME}
        codes = sorted(names)
        for u in range(2):
            ax[1, 0].step(trace.sample_times_s, trace.timeline[0, u] + 0.08 * u, where="post",
                          color=UAV_COLOURS[u], label=f"UAV {u + 1}")
        for e in trace.events[0]:
            ax[1, 0].annotate(e["event"], (e["t_s"], 3.3 - 0.3 * e["uav"]), fontsize=7,
                              color=UAV_COLOURS[e["uav"]])
        ax[1, 0].set(yticks=codes, yticklabels=[names[c] for c in codes], xlabel="t (s)",
                     title="each UAV's decision at every sensor sample (10 Hz)")
        ax[1, 0].legend(fontsize=7)
        _plot_return(ax[1, 1], trace, p, v, t, UAV_COLOURS, "return to the path", first=1)
        fig.suptitle(f"First seen {FIGURE_T_COL_S} s from collision, sensing noise "
                     f"{FIGURE_SIGMAS[0]} m / {FIGURE_SIGMAS[1]} m/s per axis, per sample "
                     f"at 10 Hz: TRACE {trace.min_separation_m[0]:.2f} m, "
                     f"+{trace.energy_increase_pct[0]:.3f} %; ORCA "
                     f"{orca.min_separation_m[0]:.2f} m, +{orca.energy_increase_pct[0]:.3f} %")
        fig.tight_layout()
    return _flight_summary(trace, orca)


def n_uav_encounter(config: TraceConfig = DEFAULT_CONFIG) -> tuple[np.ndarray, np.ndarray]:
    """(1, N, 2) states of the N-UAV figure's encounter: the issue's random draw
    (trace_ocp.studies.mixed_bench.random_encounter) of :data:`N_FIGURE_UAVS` UAVs."""
    from trace_ocp.studies.mixed_bench import random_states

    return random_states(N_FIGURE_UAVS, 1, N_FIGURE_SEED, config=config)


def n_uav_figure(out: Path, models: object, config: TraceConfig = DEFAULT_CONFIG) -> dict:
    """docs/inflight/n-uavs.png: one encounter of N UAVs flown with the joint decision and
    with ORCA (exact views): paths, the worst pair's separation, each UAV's decisions over
    time and its distance from its mission path."""
    from trace_ocp.decide.loop import fly_in_flight
    from trace_ocp.decide.loop.orca_loop import fly_orca_in_flight
    from trace_ocp.plotting import figure

    p, v = n_uav_encounter(config)
    n = p.shape[1]
    trace = fly_in_flight(p, v, models, record=True, config=config)
    orca = fly_orca_in_flight(p, v, record=True, config=config)
    t = np.arange(trace.positions_m.shape[2]) * config.inner_dt_s
    colours = [f"C{u}" for u in range(n)]
    with figure(out / "n-uavs.png", flag="--out", figsize=(12, 9), nrows=2, ncols=2) as (
            fig, ax):
        _plot_paths(ax[0, 0], trace, orca, p, v, t, colours,
                    "flown paths (TRACE solid, ORCA dotted, mission paths faint)")
        _plot_separation(ax[0, 1], trace, orca, t, config,
                         "separation of the closest pair (m)", 12.0, "worst pair")
        period = trace.sample_times_s[1] - trace.sample_times_s[0]
        for u in range(n):
            on = trace.timeline[0, u] >= 0
            starts = np.flatnonzero(on & ~np.concatenate([[False], on[:-1]]))
            ends = np.flatnonzero(on & ~np.concatenate([on[1:], [False]]))
            ax[1, 0].broken_barh([(trace.sample_times_s[a], (b - a + 1) * period)
                                  for a, b in zip(starts, ends, strict=True)],
                                 (u - 0.3, 0.6), color=colours[u], alpha=0.5)
        for e in trace.events[0]:
            if e["event"] in ("decide", "switch", "escape"):
                label = e.get("strategy", e["event"]) if e["event"] != "escape" else "escape"
                ax[1, 0].annotate(label, (e["t_s"], e["uav"] + 0.35), fontsize=6)
        ax[1, 0].set(yticks=range(n), yticklabels=[f"UAV {u}" for u in range(n)],
                     xlabel="t (s)", xlim=(0, float(trace.horizon_s[0])),
                     title="each UAV's plan (bars: on a maneuver; labels: the pairwise "
                           "proposals it flies)")
        _plot_return(ax[1, 1], trace, p, v, t, colours, "return to the path (TRACE)", first=0)
        fig.suptitle(f"{n} UAVs, exact views: TRACE in flight (joint decision) "
                     f"{trace.min_separation_m[0]:.2f} m, "
                     f"+{trace.energy_increase_pct[0]:.3f} % (mean over the UAVs); ORCA "
                     f"{orca.min_separation_m[0]:.2f} m, +{orca.energy_increase_pct[0]:.3f} %")
        fig.tight_layout()
    return _flight_summary(trace, orca)


def n_uav_noise_figure(out: Path, models: object, config: TraceConfig = DEFAULT_CONFIG
                       ) -> dict:
    """docs/inflight/n-uavs-noise.png: one encounter of six UAVs under (0.1 m, 0.1 m/s) per
    axis, drawn per sample at 10 Hz, independent per observer (seed 0), flown with the joint
    decision under the guard, without it, and with ORCA: paths, the worst pair's separation,
    each UAV's offset from its plan (the guard's) and its distance from its mission path."""
    import dataclasses

    from trace_ocp.config import DEFAULT_INFLIGHT_SETTINGS
    from trace_ocp.decide.loop import Sensing, fly_in_flight
    from trace_ocp.decide.loop.orca_loop import fly_orca_in_flight
    from trace_ocp.plotting import figure
    from trace_ocp.studies.mixed_bench import random_states

    p, v = random_states(N_FIGURE_UAVS, N_NOISE_ENCOUNTERS, N_FIGURE_SEED, config=config)
    p, v = p[:N_NOISE_INDEX + 1], v[:N_NOISE_INDEX + 1]
    noise = Sensing(*FIGURE_SIGMAS)
    unguarded = dataclasses.replace(DEFAULT_INFLIGHT_SETTINGS, guard=False)
    flights = [fly_in_flight(p, v, models, sensing=noise, seed=0, record=True, config=config,
                             settings=settings)
               for settings in (DEFAULT_INFLIGHT_SETTINGS, unguarded)]
    orca = fly_orca_in_flight(p, v, sensing=noise, seed=0, record=True, config=config)
    trace, bare, orca = (_one(r, N_NOISE_INDEX) for r in (*flights, orca))
    p, v = p[N_NOISE_INDEX:], v[N_NOISE_INDEX:]
    n = p.shape[1]
    t = np.arange(trace.positions_m.shape[2]) * config.inner_dt_s
    colours = [f"C{u}" for u in range(n)]
    with figure(out / "n-uavs-noise.png", flag="--out", figsize=(12, 9), nrows=2, ncols=2) as (
            fig, ax):
        _plot_paths(ax[0, 0], trace, orca, p, v, t, colours,
                    "flown paths (TRACE with the guard solid, ORCA dotted)")
        _plot_separation(ax[0, 1], trace, orca, t, config,
                         "separation of the closest pair (m)", 12.0, "worst pair",
                         extra=(bare, "--", "TRACE without the guard"))
        samples = trace.sample_times_s
        for u in range(n):
            ax[1, 0].plot(samples, trace.guard_offset_m[0, u], color=colours[u],
                          label=f"UAV {u}")
        ax[1, 0].set(xlabel="t (s)", ylabel="offset from its plan (m)",
                     title="the guard: each UAV's offset from its joint plan")
        ax[1, 0].legend(fontsize=7)
        _plot_return(ax[1, 1], trace, p, v, t, colours, "return to the path (TRACE)", first=0)
        fig.suptitle(f"{n} UAVs, noise {FIGURE_SIGMAS[0]} m / {FIGURE_SIGMAS[1]} m/s per axis, "
                     f"per sample at 10 Hz (seed 0)\nTRACE with the guard "
                     f"{trace.min_separation_m[0]:.2f} m, +{trace.energy_increase_pct[0]:.3f} %; "
                     f"without {bare.min_separation_m[0]:.2f} m, "
                     f"+{bare.energy_increase_pct[0]:.3f} %; ORCA "
                     f"{orca.min_separation_m[0]:.2f} m, +{orca.energy_increase_pct[0]:.3f} %")
        fig.tight_layout()
    summary = _flight_summary(trace, orca)
    summary["trace"].pop("events")
    summary["without_guard"] = {"min_separation_m": float(bare.min_separation_m[0]),
                                "energy_increase_pct": float(bare.energy_increase_pct[0])}
    return summary


def _one(result: Any, b: int) -> Any:
    """Encounter b of a recorded flight as a flight of one encounter (the figures' arrays)."""
    import dataclasses

    one = {name: getattr(result, name)[b:b + 1]
           for name in ("min_separation_m", "energy_increase_pct", "positions_m",
                        "guard_offset_m")
           if getattr(result, name) is not None}
    return dataclasses.replace(result, events=[result.events[b]], **one)


def _plot_paths(ax: Any, trace: Any, orca: Any, p: np.ndarray, v: np.ndarray, t: np.ndarray,
                colours: Any, title: str) -> None:
    """Every UAV's flown path, TRACE solid and ORCA dotted, over its faint mission path."""
    for u in range(p.shape[1]):
        straight = p[0, u] + v[0, u] * t[:, None]
        ax.plot(straight[:, 0], straight[:, 1], color=colours[u], lw=0.5, alpha=0.4)
        for result, style in ((trace, "-"), (orca, ":")):
            xy = result.positions_m[0, u]
            ax.plot(xy[:, 0], xy[:, 1], style, color=colours[u],
                    label=f"UAV {u}" if style == "-" else None)
    ax.set(xlabel="x (m)", ylabel="y (m)", aspect="equal", title=title)
    ax.legend(fontsize=7)


def _plot_separation(ax: Any, trace: Any, orca: Any, t: np.ndarray, config: TraceConfig,
                     ylabel: str, top_m: float, title: str,
                     extra: tuple[Any, str, str] | None = None) -> None:
    """The closest pair's separation over time, TRACE against ORCA (and ``extra``: another
    flight, its line style and name), with d_safe and d_col."""
    first, second = np.triu_indices(trace.positions_m.shape[1], k=1)
    lines = [(trace, "-", "TRACE"), (orca, ":", "ORCA")] + ([extra] if extra else [])
    for result, style, name in lines:
        pos = result.positions_m[0]
        gap = np.linalg.norm(pos[first] - pos[second], axis=-1).min(axis=0)
        ax.plot(t, gap, style, color="k", label=name)
    ax.axhline(config.d_safe_m, color="tab:green", lw=0.8, label="d_safe")
    ax.axhline(config.d_col_m, color="tab:red", lw=0.8, label="d_col")
    ax.set(xlabel="t (s)", ylabel=ylabel, ylim=(0, top_m), title=title)
    ax.legend(fontsize=7)


def _plot_return(ax: Any, trace: Any, p: np.ndarray, v: np.ndarray, t: np.ndarray,
                 colours: Any, title: str, first: int) -> None:
    """Each UAV's distance from its mission path and schedule over time (UAVs numbered from
    ``first``)."""
    for u in range(trace.positions_m.shape[1]):
        off = trace.positions_m[0, u, :, :2] - (p[0, u] + v[0, u] * t[:, None])
        ax.plot(t, np.linalg.norm(off, axis=1), color=colours[u], label=f"UAV {u + first}")
    ax.set(xlabel="t (s)", ylabel="distance from the mission path and schedule (m)", title=title)
    ax.legend(fontsize=7)


def _flight_summary(trace: Any, orca: Any) -> dict:
    """The figure's flight in summary.json: TRACE's separation, energy and events, ORCA's."""
    return {"trace": {"min_separation_m": float(trace.min_separation_m[0]),
                      "energy_increase_pct": float(trace.energy_increase_pct[0]),
                      "events": trace.events[0]},
            "orca": {"min_separation_m": float(orca.min_separation_m[0]),
                     "energy_increase_pct": float(orca.energy_increase_pct[0])}}


def panel_figure(out: Path, models: object, data: Path,
                 config: TraceConfig = DEFAULT_CONFIG) -> dict:
    """docs/inflight/panel.png: the panel's flown separation against first-sight t_col,
    exact views and (0.1 m, 0.1 m/s), TRACE in flight and ORCA."""
    from trace_ocp.decide.loop import Sensing, fly_in_flight
    from trace_ocp.decide.loop.orca_loop import fly_orca_in_flight
    from trace_ocp.plotting import figure

    p, v, t_col = panel(data)
    cases = {"exact views": Sensing(), "(0.1 m, 0.1 m/s)": Sensing(*FIGURE_SIGMAS)}
    summary = {}
    with figure(out / "panel.png", flag="--out", figsize=(12, 4.5), ncols=2) as (fig, ax):
        for a, (name, sensing) in zip(ax, cases.items(), strict=True):
            trace = fly_in_flight(p, v, models, sensing=sensing, seed=0, config=config)
            orca = fly_orca_in_flight(p, v, sensing=sensing, seed=0, config=config)
            a.scatter(t_col, trace.min_separation_m, s=12, label="TRACE in flight")
            a.scatter(t_col, orca.min_separation_m, s=12, marker="x", label="ORCA")
            a.axhline(config.d_safe_m, color="tab:green", lw=0.8)
            a.axhline(config.d_col_m, color="tab:red", lw=0.8)
            a.set(xlabel="t_col at first sight (s)", ylabel="flown min separation (m)",
                  title=f"{name}: TRACE median +{np.median(trace.energy_increase_pct):.4f} %, "
                        f"ORCA +{np.median(orca.energy_increase_pct):.4f} %")
            a.legend(fontsize=7)
            summary[name] = {m: {"below_d_col": int(np.sum(r.min_separation_m < config.d_col_m)),
                                 "safe": int(np.sum(r.min_separation_m
                                                    >= config.separation_limit_m)),
                                 "median_energy_increase_pct":
                                     float(np.median(r.energy_increase_pct))}
                             for m, r in (("trace", trace), ("orca", orca))}
        fig.tight_layout()
    return summary


def main(argv: list[str] | None = None) -> int:
    from trace_ocp.learn import DecisionModels
    from trace_ocp.learn.persist import DEFAULT_MODEL_DIR

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, required=True, help="directory for the figures")
    parser.add_argument("--models", type=Path, default=DEFAULT_MODEL_DIR)
    parser.add_argument("--data", type=Path, default=Path("data/trace-doe-4271-seed0-bp.npz"))
    parser.add_argument("--only", choices=("two", "n"), default=None,
                        help="the two-UAV figures (encounter, panel) or the N-UAV one alone")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    models = DecisionModels.load(args.models)
    result = {}
    if args.only != "n":
        result |= {"encounter": encounter_figure(args.out, models),
                   "panel": panel_figure(args.out, models, args.data)}
        (args.out / "summary.json").write_text(json.dumps(result, indent=1) + "\n")
    if args.only != "two":
        n_result = n_uav_figure(args.out, models)
        (args.out / "n-uavs.json").write_text(json.dumps(n_result, indent=1) + "\n")
        result["n_uavs"] = {k: {m: x for m, x in r.items() if m != "events"}
                            for k, r in n_result.items()}
        result["n_uavs_noise"] = n_uav_noise_figure(args.out, models)
        (args.out / "n-uavs-noise.json").write_text(
            json.dumps(result["n_uavs_noise"], indent=1) + "\n")
    print(json.dumps({k: v for k, v in result.items()
                      if k in ("panel", "n_uavs", "n_uavs_noise")}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
