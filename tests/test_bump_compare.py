"""The bump comparison's CLI (trace_ocp.studies.compare_bump): the seeded test-split draw, refusals,
and a small end-to-end run."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from trace_ocp.studies import compare_bump as bump_compare


def test_draw_is_seeded_and_from_the_test_split() -> None:
    one = bump_compare.draw_test_encounters(5, 7)
    two = bump_compare.draw_test_encounters(5, 7)
    assert [e.id for e in one] == [e.id for e in two]
    assert [e.id for e in one] != [e.id for e in bump_compare.draw_test_encounters(5, 8)]
    with np.load(bump_compare.DEFAULT_DATASET) as d:
        split = dict(zip(d["id"].tolist(), d["split"].tolist(), strict=True))
    assert all(split[e.id] == "test" for e in one)
    assert all(e.label in ("SC", "DC") for e in one)


@pytest.mark.parametrize(("argv", "flag"), [
    (["--n", "0"], "--n"),
    (["--n", "426"], "--n"),
    (["--seed", "-1"], "--seed"),
    (["--methods", "cobyla"], "--methods"),
    (["--direction", "up"], "--direction"),
])
def test_cli_refuses_bad_input(argv: list[str], flag: str, tmp_path: Path,
                               capsys: pytest.CaptureFixture[str]) -> None:
    assert bump_compare.main([*argv, "--out", str(tmp_path), "--no-progress"]) == 2
    assert flag in capsys.readouterr().err


def test_plot_only_needs_results(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert bump_compare.main(["--out", str(tmp_path), "--plot-only"]) == 2
    assert "--out" in capsys.readouterr().err


@pytest.mark.slow
def test_small_run_writes_everything(tmp_path: Path) -> None:
    argv = ["--n", "2", "--seed", "3", "--methods", "ipopt", "pso", "--out", str(tmp_path),
            "--no-progress"]
    assert bump_compare.main(argv) == 0
    for name in ("results.csv", "summary.json", "table.md", "paths.png", "separation.png",
                 "energy_by_angle.png"):
        assert (tmp_path / name).stat().st_size > 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["family"]["all"]["n"] == 2
    assert summary["wall_ratio_ipopt_over_pso"]["of_medians"] > 0
    rows = bump_compare.read_rows(tmp_path / "results.csv")
    assert {r["method"] for r in rows} == {"ipopt", "pso"}
    assert all(r["off_path_m"] < 5e-3 for r in rows)
    assert bump_compare.main([*argv, "--plot-only"]) == 0
