"""What every paper experiment provides: its plans (graph runs), its analysis, and the report rows it yields.

An experiment is a module with NAME, TITLE, plans(quick) -> list[Plan] and
analyse(runs, out_dir) -> Result, where runs are the RunData of its plans in
order (read back from their bags, so an analysis reruns offline on saved
data: scripts/reproduce-paper --from DIR).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hexapole_control import controller_parameters
from hexapole_sim import simulator_parameters
from hexapole_bringup.graph import CONTROLLER, SIMULATOR

from hexapole_experiments.run_data import RunData
from hexapole_control.trajectory import speed_limit_m_per_s


@dataclass
class Row:
    """One line of the report: a quantity, the paper's value, the theory, this run, and whether it matches."""

    quantity: str
    paper: str
    theory: str
    measured: str
    tolerance: str
    ok: bool | None  # None: reported, not judged


@dataclass
class Result:
    rows: list[Row] = field(default_factory=list)
    figures: list[Path] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)
    values: dict = field(default_factory=dict)  # numbers for tests and the benchmark


def node_params(run: RunData) -> tuple[dict, dict]:
    """The simulator's and the controller's parameters of a run."""
    return (run.parameters(SIMULATOR, simulator_parameters.DEFAULTS), run.parameters(CONTROLLER, controller_parameters.DEFAULTS))


def shaped_speed_m_per_s(p_ctrl: dict | None = None, fraction: float = 0.5) -> float:
    """Half the force capacity's speed (trajectory.speed_limit_m_per_s) for the controller's inverse model."""

    p_ctrl = p_ctrl or controller_parameters.DEFAULTS
    capacity = controller_parameters.make_inverse_model(p_ctrl).capacity_n().min()
    return float(speed_limit_m_per_s(capacity, p_ctrl["drag_n_s_per_m"], fraction))


def within(measured: float, expected: float, tolerance: float) -> bool:
    return bool(np.isfinite(measured) and abs(measured - expected) <= tolerance)

