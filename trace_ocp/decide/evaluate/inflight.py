"""The test split flown in flight (docs/inflight.md): every UAV runs the onboard loop at the
sensor rate from first sight, under exact views and under each noise level of the noise study,
beside the one decision at first sight of the closed loop (Fig. 18). With ``orca`` among the
baselines ORCA flies the same encounters under the same sensing, seeds and noise."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from trace_ocp.config import DEFAULT_CONFIG, DEFAULT_INFLIGHT_SETTINGS, TraceConfig
from trace_ocp.decide.evaluate.studies import NOISE_LEVELS, NOISE_SEEDS
from trace_ocp.decide.evaluate.tables import Encounters

# The methods of the in-flight rows: the learned decision's loop, and ORCA's.
TRACE, ORCA = "trace", "orca"


def in_flight_study(table: Encounters, models: Any, config: TraceConfig = DEFAULT_CONFIG,
                    seeds: Sequence[int] = NOISE_SEEDS,
                    levels: Sequence[tuple[float, float]] = NOISE_LEVELS,
                    baselines: Sequence[str] = (), progress: Any = None,
                    backend: str = "python") -> list[dict[str, Any]]:
    """One row per method and sensing (exact views once, each of ``levels`` (σ position m,
    σ velocity m/s) with every seed; the noise drawn per sample, independent per observer, at
    the sensor rate of :data:`~trace_ocp.config.DEFAULT_INFLIGHT_SETTINGS`): the summary of
    all its flights (:func:`~trace_ocp.decide.loop.fly.flight_summary`) and the smallest
    success rate of one seed, and every flight below d_col (or out of control): its
    encounter id, seed, first sight, separation, the strategies flown per UAV. ``backend``
    runs TRACE's loop (:data:`~trace_ocp.decide.loop.fly.BACKENDS`: 'python', or the
    generated C library 'c'); a set the C cannot take is ``ValueError`` naming --backend."""
    from trace_ocp.decide.loop import Sensing, fly_in_flight
    from trace_ocp.decide.loop.fly import flight_summary

    settings = DEFAULT_INFLIGHT_SETTINGS
    methods = [TRACE] + ([ORCA] if ORCA in baselines else [])
    rows = []
    for level in ((0.0, 0.0), *levels):
        sensing = Sensing(*level)
        for method in methods:
            flights, failures = [], []
            for seed in (seeds if level != (0.0, 0.0) else seeds[:1]):
                if method == TRACE:
                    try:
                        f = fly_in_flight(table.positions_m, table.velocities_mps, models,
                                          sensing=sensing, seed=seed, settings=settings,
                                          config=config, backend=backend)
                    except ValueError as exc:
                        if backend == "python":
                            raise
                        raise ValueError(f"--backend: {backend} cannot fly these models: "
                                         f"{exc}") from None
                else:
                    from trace_ocp.decide.loop.orca_loop import fly_orca_in_flight

                    f = fly_orca_in_flight(table.positions_m, table.velocities_mps,
                                           sensing=sensing, seed=seed, settings=settings,
                                           config=config)
                flights.append(f)
                failures += [{"id": int(table.ids[i]), "seed": int(seed),
                              "t_col_first_s": float(f.t_col_first_s[i]),
                              "min_separation_m": float(f.min_separation_m[i]),
                              "lost_control": bool(f.lost_control[i]),
                              "strategies": f.strategies[i],
                              "redecisions": int(f.redecisions[i])}
                             for i in np.flatnonzero(~f.success)]
                if progress is not None:
                    progress.update(1)
            summary = flight_summary(*(np.concatenate([getattr(f, k) for f in flights])
                                       for k in ("min_separation_m", "energy_increase_pct",
                                                 "lost_control", "redecisions")), config)
            rows.append({"method": method, "sensing": sensing.to_dict(settings.sensor_rate_hz),
                         "backend": backend if method == TRACE else "python",
                         "seeds": len(flights), **summary,
                         "min_success_pct": min(100.0 * float(np.mean(f.success))
                                                for f in flights),
                         "failures": failures})
    return rows


def in_flight_steps(seeds: Sequence[int], levels: Sequence[tuple[float, float]] = NOISE_LEVELS,
                    baselines: Sequence[str] = ()) -> int:
    """The runs of :func:`in_flight_study` (for a progress bar)."""
    return (1 + len(levels) * len(seeds)) * (2 if ORCA in baselines else 1)
