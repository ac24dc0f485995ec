"""The whole-box raster through the lock-step graph (quick: the eight corners of +-50 um lateral, +-9 um axial),
both inverse models: with the exact inverse every point's mean is zero and its std the exact theory; with eq. 9
the means sit at the offsets its uncancelled bias force predicts, and they are not zero. Tolerances are the
experiment's own (hexapole_experiments.whole_box_raster.analyse: 4 SE per (point, axis), a binomial count beyond
3 SE, chi2 of the offsets against zero at 1e-3)."""

from __future__ import annotations

import pytest

from hexapole_bringup import reproduce, whole_box_graph_raster
pytestmark = [pytest.mark.graph, pytest.mark.slow]


def test_whole_box_raster_through_the_graph_matches_the_theory_with_both_inverse_models(tmp_path):
    assert reproduce.main(["--quick", "--only", "whole_box_raster", "--out", str(tmp_path), "--seed", "5"]) == 0
    report = (tmp_path / "report.md").read_text()
    assert "## Beyond the paper: the whole-box raster" in report and "**NO**" not in report
    for model in ("exact", "linearised"):
        assert (tmp_path / "whole_box_raster" / f"whole_box_raster_{model}" / "run.json").exists()
    rows = [line for line in report.splitlines() if line.startswith("| exact inverse:") or line.startswith("| eq. 9:")]
    assert len(rows) == 8 and all(line.endswith("| yes |") for line in rows), rows
    points = (tmp_path / whole_box_graph_raster.POINTS_TABLE).read_text().splitlines()
    assert sum(line.startswith("| +50.0 / +50.0 / +9.0 |") for line in points) == 2  # a corner, once per inverse model
    assert sum(line.startswith("| ") and "/" in line.split("|")[1] for line in points) == 16  # 8 corners x 2 models
    # re-analysis from the saved bags gives the same table
    assert reproduce.main(["--from", str(tmp_path), "--only", "whole_box_raster"]) == 0
    again = [line for line in (tmp_path / "report.md").read_text().splitlines() if line.startswith("| exact inverse:") or line.startswith("| eq. 9:")]
    assert again == rows
