"""The paper reproduction in quick mode, through the real graph: every figure, the key matches, re-analysis from bags.

Runs scripts/reproduce-paper --quick (lock-step, position backend, seed 1)
once for the module; the tolerances are the experiments' own (5 % or 4
standard errors from the exact theory for the std, 3 % and 3 SE for k_Ihat,
100 +- 10 nm and 4 SE for the steps, ...), computed from each run's sample size.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hexapole_bag.bag_writer import BagWriter
from hexapole_common.ros_conventions import TOPIC_BEAD_POSITION, TOPIC_CONTROLLER_STATUS
from hexapole_bringup import reproduce
from hexapole_bringup.graph_session import RECORDED_TOPICS
from hexapole_experiments.run_comparison import differences
from hexapole_experiments.run_data import MissingTopics, load_run

pytestmark = [pytest.mark.graph, pytest.mark.slow]

FIGURES = ("fig07_p_gain_psd.png", "fig08_p_gain_std.png", "fig09_force_gain_saturation.png", "fig10_mv_gain_std.png",
           "fig11_raster_scan.png", "fig12_stepping.png", "fig13_cube_outline.png")


@pytest.fixture(scope="module")
def quick_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("paper")
    code = reproduce.main(["--quick", "--out", str(out), "--seed", "1"])
    return out, code


def test_quick_reproduction_writes_every_figure_and_matches(quick_run):
    out, code = quick_run
    report = (out / "report.md").read_text()
    for figure in FIGURES:
        assert (out / figure).stat().st_size > 10_000, figure
        assert figure in report
    assert "**NO**" not in report, report
    assert code == 0
    for name in ("p_gain_sweep", "force_gain_saturation", "mv_gain_sweep", "raster_scan", "stepping", "cube_outline"):
        assert f"| {name} |" in report  # frames and wall time per experiment


def test_reanalysis_from_the_saved_bags_gives_the_same_numbers(quick_run):
    out, _ = quick_run
    first = _quantity_rows(out / "report.md")  # the quantity tables (the timing table has 5 columns)
    assert reproduce.main(["--from", str(out)]) == 0
    assert len(first) > 20 and _quantity_rows(out / "report.md") == first
    assert "(re-analysed; as recorded)" in (out / "report.md").read_text()


def _quantity_rows(report: Path) -> list[str]:
    return [line for line in report.read_text().splitlines() if line.startswith("| ") and line.count("|") == 7]


def _section_rows(report: Path, titles) -> list[str]:
    """The quantity rows of the sections with these titles, in report order."""
    rows, inside = [], False
    for line in report.read_text().splitlines():
        if line.startswith("## "):
            inside = line[3:] in titles
        elif inside and line.startswith("| ") and line.count("|") == 7 and not line.startswith(("| quantity |", "| --- |")):
            rows.append(line)
    return rows


BUSY_EXPERIMENTS = ("raster_scan", "stepping")
"""The experiments whose actions come thickest (a setpoint every 2.5 s, steps every 0.5 s): where a session acting
in wall time used to give a machine-dependent result (raster points held 6 or 7 of 8)."""


def test_the_same_seed_on_a_busy_machine_records_the_same_messages_and_report(quick_run, tmp_path):
    """Lock-step is deterministic: a second run beside two CPU-bound processes equals the first message for message
    (the experiments with the densest actions; the full set is the quick run itself)."""
    quiet, _ = quick_run
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(2)]
    try:
        code = reproduce.main(["--quick", "--only", *BUSY_EXPERIMENTS, "--out", str(tmp_path), "--seed", "1"])
    finally:
        for hog in hogs:
            hog.kill()
            hog.wait()
    assert code == 0
    bags = sorted(bag for name in BUSY_EXPERIMENTS for bag in quiet.glob(f"{name}/*/bag"))
    assert len(bags) >= len(BUSY_EXPERIMENTS)
    for bag in bags:
        assert differences(bag, tmp_path / bag.relative_to(quiet), RECORDED_TOPICS) == [], bag
    titles = {reproduce.EXPERIMENTS[name].TITLE for name in BUSY_EXPERIMENTS}
    busy = _section_rows(tmp_path / "report.md", titles)
    assert busy and busy == _section_rows(quiet / "report.md", titles)


def test_reanalysis_of_a_folder_without_runs_says_so(tmp_path, capsys):
    assert reproduce.main(["--from", str(tmp_path), "--only", "stepping"]) == 2
    assert "no saved runs of stepping" in capsys.readouterr().err


def test_a_bag_without_the_needed_topics_is_named(tmp_path):
    bag = tmp_path / "only_positions"
    with BagWriter(bag) as writer:
        writer.add_topic("/some/other", "std_msgs/msg/String")
    with pytest.raises(MissingTopics) as error:
        load_run(bag)
    assert TOPIC_BEAD_POSITION in str(error.value) and TOPIC_CONTROLLER_STATUS in str(error.value) and str(bag) in str(error.value)


def test_ctrl_c_leaves_a_readable_bag_and_the_coils_at_zero(tmp_path):
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1")
    process = subprocess.Popen([sys.executable, "-m", "hexapole_bringup.reproduce", "--quick", "--only", "raster_scan",
                                "--out", str(tmp_path)], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
    run_dir = tmp_path / "raster_scan" / "raster_scan"
    deadline = time.monotonic() + 120
    def recorded_bytes() -> int:
        return sum(f.stat().st_size for f in (run_dir / "bag").glob("*.mcap"))

    while recorded_bytes() < 200_000:  # the loop is running and its first chunks are written (start-up on a loaded machine varies)
        assert time.monotonic() < deadline and process.poll() is None, "the run did not start"
        time.sleep(0.2)
    time.sleep(1.0)
    os.killpg(process.pid, signal.SIGINT)
    output = process.communicate(timeout=60)[0].decode(errors="replace")
    assert process.returncode == 130, output
    record = json.loads((run_dir / "run.json").read_text())
    assert record["complete"] is False and record["interrupted_at_s"] > 0
    data = load_run(run_dir)
    assert len(data.status) > 100 and np.all(np.isfinite(data.status["reference_m"]))
    assert data.applied["currents_a"].shape[1] == 6
    log = (run_dir / "logs" / "hexapole_coil_output.log").read_text(errors="replace")
    assert record["exit_codes"]["hexapole_coil_output"] == 0, log  # clean shutdown: backend closed at zero; the plant takes missing commands as zero current
    assert "interrupted during raster_scan" in output
