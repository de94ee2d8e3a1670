"""Figures of a trained model directory: the CV table against size, the attribute models on
the test split, and the CV residuals the safety margin is taken from.

``python -m trace_ocp.learn.figures --models DIR --data FILE.npz --out docs/learning``
"""

from __future__ import annotations

import argparse
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from trace_ocp.dataset import load_dataset
from trace_ocp.files import save_figure
from trace_ocp.learn.features import dataset_pairs
from trace_ocp.learn.models import DecisionModels
from trace_ocp.learn.train import targets
from trace_ocp.learn.zoo import budget_for

_TITLES = {"strategy": "strategy (cost-weighted accuracy)", "sc_t2_s": "SC t2",
           "sc_delta_v_mps": "SC δV", "dc_t2_s": "DC t2", "dc_phi_rad": "DC φ",
           "ac_t2_s": "AC t2", "ac_psi_rad": "AC ψ", "bp_t_peak_s": "BP t_peak",
           "bp_t_end_s": "BP t_end", "bp_lateral_m": "BP lateral", "bp_split": "BP split"}
# (output, scale to the plotted unit, unit) of the attribute panels (the margin's outputs).
_ATTRIBUTE_PANELS = (("sc_delta_v_mps", 1.0, "m/s"), ("dc_phi_rad", float(np.rad2deg(1.0)), "deg"),
                     ("ac_psi_rad", float(np.rad2deg(1.0)), "deg"), ("bp_lateral_m", 1.0, "m"))


def _panels(models: DecisionModels) -> tuple[tuple[str, float, str], ...]:
    return tuple(x for x in _ATTRIBUTE_PANELS if x[0] in models.outputs)


def plot_cv(models: DecisionModels, path: Path) -> Path:
    """CV score against float parameters, one panel per output; the budget as a line."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = models.manifest["cv_table"]
    outputs, budget = models.outputs, budget_for(models.strategies)
    fig, axes = plt.subplots(1, len(outputs), figsize=(3.6 * len(outputs), 3.8))
    for ax, name in zip(axes, outputs, strict=True):
        sel = models.manifest["outputs"][name]
        for r in (r for r in rows if r["output"] == name):
            chosen = (r["candidate"], r["feature_set"]) == (sel["candidate"], sel["feature_set"])
            ax.errorbar(r["n_params"], r["cv_score_pct"], yerr=r["cv_se_pct"], fmt="o",
                        color="tab:red" if chosen else
                        ("tab:blue" if r["feature_set"] == "relative" else "tab:gray"))
            ax.annotate(f"{r['candidate']}@{r['feature_set'][:3]}",
                        (r["n_params"], r["cv_score_pct"]), fontsize=6,
                        xytext=(3, 2), textcoords="offset points")
        ax.axvline(budget[name][0], color="k", ls="--", lw=0.8)
        ax.set_xscale("log")
        ax.set_xlabel("float parameters (dashed: budget)")
        ax.set_title(_TITLES[name], fontsize=9)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("CV score % (red: selected; gray: paper features)")
    fig.tight_layout()
    try:
        return save_figure(fig, path, flag="--out", dpi=120)
    finally:
        plt.close(fig)


def plot_attributes(models: DecisionModels, cols: dict, path: Path) -> Path:
    """Predicted against optimal δV and φ (ψ, the bump's lateral offset) on the test rows
    where the strategy is feasible."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    te = cols["split"] == "test"
    p, v = dataset_pairs(cols)
    raw = models.raw_outputs(models.features(p[te], v[te], cols["t_col_s"][te]))
    tg = targets(cols, models.strategies)
    panels = _panels(models)
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 4.2))
    for ax, (name, scale, unit) in zip(axes, panels, strict=True):
        y, rows = tg[name]
        rows = rows[te]
        truth, pred = y[te][rows] * scale, raw[name][rows] * scale
        ax.plot(truth, pred, ".", ms=3)
        lim = [0.0, max(truth.max(), pred.max()) * 1.05]
        ax.plot(lim, lim, "k-", lw=0.8)
        acc = models.manifest["outputs"][name].get("test_accuracy_pct", float("nan"))
        ax.set_title(f"{_TITLES[name]}: test accuracy {acc:.2f} % (n={rows.sum()})",
                     fontsize=9)
        ax.set_xlabel(f"data-set optimum ({unit})")
        ax.set_ylabel(f"model ({unit}, no margin)")
        ax.grid(alpha=0.3)
    fig.tight_layout()
    try:
        return save_figure(fig, path, flag="--out", dpi=120)
    finally:
        plt.close(fig)


def plot_residuals(models: DecisionModels, path: Path) -> Path:
    """CV residuals (optimum − prediction) of δV and φ (ψ, the bump's lateral offset) with
    the margin quantiles marked."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    panels = _panels(models)
    fig, axes = plt.subplots(1, len(panels), figsize=(4.5 * len(panels), 3.6))
    for ax, (name, scale, unit) in zip(axes, panels, strict=True):
        r = np.asarray(models.residuals[name]) * scale
        lo, hi = np.quantile(r, [0.005, 0.995])
        ax.hist(np.clip(r, lo, hi), bins=80, color="tab:blue", alpha=0.8)
        for q, ls in ((0.5, ":"), (0.75, "--"), (0.9, "-."), (0.98, "-")):
            ax.axvline(np.quantile(r, q), color="k", ls=ls, lw=0.8, label=f"q={q}")
        ax.set_title(f"{_TITLES[name]}: out-of-fold residual", fontsize=9)
        ax.set_xlabel(f"optimum - prediction ({unit}), central 99 %")
        ax.legend(fontsize=7)
    fig.tight_layout()
    try:
        return save_figure(fig, path, flag="--out", dpi=120)
    finally:
        plt.close(fig)


def make_figures(models_dir: str | os.PathLike | None, data: str | os.PathLike,
                 out: str | os.PathLike) -> list[Path]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    models = DecisionModels.load(models_dir)
    cols, prov = load_dataset(data)
    if prov["data_sha256"] != models.manifest["data_sha256"]:
        raise ValueError(f"--data: {data} is not the data set the models were trained on")
    return [plot_cv(models, out / "cv.png"), plot_attributes(models, cols, out / "attributes.png"),
            plot_residuals(models, out / "residuals.png")]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m trace_ocp.learn.figures")
    parser.add_argument("--models", type=Path, default=None, help="model directory "
                        "(default: the committed models)")
    parser.add_argument("--data", type=Path, required=True, help="their training data set")
    parser.add_argument("--out", type=Path, required=True, help="figure directory")
    args = parser.parse_args(argv)
    try:
        for path in make_figures(args.models, args.data, args.out):
            print(path)
    except ValueError as exc:
        print(f"error: {exc}")
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
