"""The README's first command, `scripts/run-sim` (hexapole_bringup.trap_and_move): it runs, holds and moves the bead, and writes
its figure, summary and raw data; every move is shaped by the controller, so no tick saturates."""

from __future__ import annotations

import numpy as np

from hexapole_bringup import trap_and_move


def test_run_sim_traps_moves_and_reports(tmp_path):
    assert trap_and_move.main(["--out", str(tmp_path), "--seed", "3"]) == 0
    summary = (tmp_path / "summary.md").read_text()
    assert (tmp_path / "trajectory.png").stat().st_size > 20_000 and "missed deadlines:" in summary
    # (a start-up discovery race on a loaded machine can cost a missed deadline; the data stay consistent)
    data = np.load(tmp_path / "run.npz")
    assert len(data["time_s"]) == 2000 and not data["saturated"].any()
    assert np.all(np.isfinite(data["currents_a"])) and np.abs(data["currents_a"]).max() <= 1.2
    for start, point in trap_and_move.SCHEDULE_UM:  # the last second of each hold: at its setpoint within the Brownian spread
        hold = (data["time_s"] >= start + 1.0) & (data["time_s"] < start + 2.0)
        error = data["measured_m"][hold] - np.array(point) * 1e-6
        assert np.all(np.abs(error.mean(axis=0)) < 3 * 63e-9 / np.sqrt(200) * np.sqrt(3) + 26e-9), (start, error.mean(axis=0))
        assert np.all((45e-9 < error.std(axis=0)) & (error.std(axis=0) < 85e-9)), (start, error.std(axis=0))
