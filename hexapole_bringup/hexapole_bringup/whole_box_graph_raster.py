"""Beyond the paper: the whole-box raster through the lock-step graph, with both inverse models.

The raster of hexapole_experiments.whole_box_raster (`scripts/reproduce-paper
--beyond-paper`, or `--only whole_box_raster`) as one bead visiting every point
in serpentine order, moves shaped at half the force capacity's speed, once
with each inverse model (buoyancy off: the inverse model's effect alone).
Judged per (point, axis): the mean against the prediction (zero for the exact
inverse, eq. 9's uncancelled bias force otherwise) and the std against the
exact theory, each within 4 standard errors of that point's record, with no
more pairs beyond 3 SE than a binomial at the nominal 0.27 % allows at a 1e-3
false-alarm rate. Quick mode visits the eight corners of the box.
"""

from __future__ import annotations

import numpy as np
from scipy.stats import binom, chi2, norm

from hexapole_bringup.experiment import Result, Row, shaped_speed_m_per_s
from hexapole_bringup.graph import CONTROLLER, SIMULATOR
from hexapole_bringup.graph_session import Action, Plan
from hexapole_control import controller_parameters
from hexapole_control.exact_inverse_force_model import ExactInverseForceModel
from hexapole_control.inverse_force_model import InverseForceModel
from hexapole_control.inverse_model_error import steady_offset_m
from hexapole_control.trajectory import raster_grid
from hexapole_experiments.segments import steady_segments
from hexapole_experiments.whole_box_raster import GAIN_N_PER_M, expected

NAME = "whole_box_raster"
TITLE = "Beyond the paper: the whole-box raster through the lock-step graph, both inverse models"
INVERSE_MODELS = {"exact": ExactInverseForceModel, "linearised": InverseForceModel}
POINTS_TABLE = "whole_box_raster/whole_box_raster_points.md"
"""The per-point table, in the output folder."""
GRAPH_SETTLE_S = 0.5
"""Dropped at the start of every hold (the shaped reference has arrived; the loop's transient decays in ~0.1 s), s."""


def _visits(quick: bool) -> tuple[np.ndarray, float]:
    """Raster points (serpentine order) and the analysed hold per point, s."""
    if quick:
        return raster_grid((2, 2, 2), (100e-6, 100e-6, 18e-6)), 2.0
    return raster_grid((5, 5, 3), (25e-6, 25e-6, 9e-6)), 5.0


def plans(quick: bool) -> list[Plan]:
    """One plan per inverse model: every point in turn, each action when the previous hold is over."""
    points, hold_s = _visits(quick)
    out = []
    for model in INVERSE_MODELS:
        ctrl = {"mode": "minimum_variance", "inverse_model": model}
        speed = shaped_speed_m_per_s({**controller_parameters.DEFAULTS, **ctrl})
        actions, at_s, here = [], 0.0, np.zeros(3)
        for i, point in enumerate(points):
            actions.append(Action(at_s, {"setpoint_max_speed_m_per_s": speed} if i == 0 else {}, tuple(point)))
            at_s += float(np.linalg.norm(point - here)) / speed + GRAPH_SETTLE_S + hold_s + 0.2  # the shaped move, then the hold
            here = point
        out.append(Plan(f"{NAME}_{model}", round(at_s, 3), actions, {CONTROLLER: ctrl, SIMULATOR: {"buoyancy": False}}))
    return out


def pairs_beyond_allowed(pairs: int, false_alarm: float = 1e-3) -> int:
    """The most (point, axis) pairs beyond 3 SE that sampling alone explains at this false-alarm rate."""
    p = 2 * norm.sf(3.0)
    return int(binom.isf(false_alarm, pairs, p))


def analyse(runs, out) -> Result:
    result = Result()
    for run in runs:
        ctrl = run.parameters(CONTROLLER, controller_parameters.DEFAULTS)
        model = ctrl["inverse_model"]
        inverse = INVERSE_MODELS[model]()
        points = [tuple(a["setpoint_m"]) for a in run.run.get("plan", {}).get("actions", []) if a.get("setpoint_m") is not None]
        found = steady_segments(run, GRAPH_SETTLE_S)
        mean_z, std_z, zero_z, worst_offset = [], [], [], 0.0
        held = {"point_m": [], "std_m": [], "mean_m": [], "predicted_m": [], "mean_se_m": [], "std_expected_m": [], "std_rel_se": []}
        for point in points:
            holds = [seg for seg in found if np.allclose(seg.reference_m, point, atol=1e-12)]
            if not holds:
                continue
            seg = max(holds, key=lambda h: h.duration_s)
            deviation = seg.deviation_m
            std_expected, std_rel_se, mean_se = expected(inverse, len(deviation))
            predicted = steady_offset_m(inverse, np.array(point), GAIN_N_PER_M) if model == "linearised" else np.zeros(3)
            mean_z.append((deviation.mean(axis=0) - predicted) / mean_se)
            zero_z.append(deviation.mean(axis=0) / mean_se)
            std_z.append((deviation.std(axis=0) / std_expected - 1) / std_rel_se)
            worst_offset = max(worst_offset, float(np.linalg.norm(predicted)))
            for key, value in zip(held, (point, deviation.std(axis=0), deviation.mean(axis=0), predicted, mean_se, std_expected, std_rel_se)):
                held[key].append(np.asarray(value, dtype=float))
        mean_z, std_z = np.array(mean_z), np.array(std_z)
        allowed = pairs_beyond_allowed(max(mean_z.size, 1))
        label = "exact inverse" if model == "exact" else "eq. 9"
        result.rows.append(Row(f"{label}: points held", "", "", f"{len(mean_z)} of {len(points)}", "all", len(mean_z) == len(points)))
        for what, z, theory in (("mean offset", mean_z, "0" if model == "exact" else f"eq. 9's, up to {worst_offset * 1e9:.0f} nm"),
                                ("std", std_z, "exact theory")):
            ok = bool(z.size and np.all(np.abs(z) <= 4) and np.sum(np.abs(z) > 3) <= allowed)
            result.rows.append(Row(f"{label}: {what} per point and axis", "", theory,
                                   f"largest {np.abs(z).max() if z.size else np.nan:.1f} SE, {int(np.sum(np.abs(z) > 3))} beyond 3 SE",
                                   f"4 SE, at most {allowed} beyond 3 SE", ok))
        # the offset itself against zero: absent with the exact inverse, plain under eq. 9 (the degradation shown, not hidden)
        zero_chi2 = float(np.sum(np.square(zero_z)))
        p_zero = float(chi2.sf(zero_chi2, max(np.size(zero_z), 1)))
        result.rows.append(Row(f"{label}: mean offsets against zero (chi2 over {np.size(zero_z)} pairs)", "",
                               "consistent with zero" if model == "exact" else "not zero", f"chi2 {zero_chi2:.0f}, p = {p_zero:.2g}",
                               "p > 1e-3" if model == "exact" else "p < 1e-3", p_zero > 1e-3 if model == "exact" else p_zero < 1e-3))
        result.values[model] = {"mean_z": mean_z, "std_z": std_z, "zero_chi2": zero_chi2, **{k: np.array(v) for k, v in held.items()}}
    if result.values:
        path = out / POINTS_TABLE
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(points_table_markdown(result.values) + "\n")
        result.notes.append(f"per point and axis: {POINTS_TABLE}")
    return result


def _triple(values, fmt: str) -> str:
    return " / ".join(format(v, fmt) for v in values)


def points_table_markdown(values: dict) -> str:
    """Every point's std against the exact theory and its mean error in standard errors, for each inverse model run
    (values: analyse's Result.values): the exact inverse's mean against zero, eq. 9's against its predicted offset."""
    lines = []
    for model, v in values.items():
        if not len(v["point_m"]):
            continue
        label = "exact inverse" if model == "exact" else "eq. 9"
        theory = _triple(1e9 * v["std_expected_m"][0], ".1f")
        lines += [f"{label}: std per axis x_m / y_m / z_m against the exact theory {theory} nm "
                  f"(one point's standard error {_triple(100 * v['std_rel_se'][0], '.1f')} %, of its mean {_triple(1e9 * v['mean_se_m'][0], '.1f')} nm)", ""]
        header = "| point (um) | std (nm) | std - theory (SE) | mean (nm) |"
        rule = "| --- | --- | --- | --- |"
        if model == "exact":
            header, rule = header + " mean (SE) |", rule + " --- |"
        else:
            header, rule = header + " predicted (nm) | mean - predicted (SE) |", rule + " --- | --- |"
        lines += [header, rule]
        for i, point in enumerate(v["point_m"]):
            row = [_triple(1e6 * point, "+.1f"), _triple(1e9 * v["std_m"][i], ".1f"), _triple(v["std_z"][i], "+.1f"), _triple(1e9 * v["mean_m"][i], "+.1f")]
            row += [_triple(v["mean_z"][i], "+.1f")] if model == "exact" else [_triple(1e9 * v["predicted_m"][i], "+.1f"), _triple(v["mean_z"][i], "+.1f")]
            lines.append("| " + " | ".join(row) + " |")
        lines.append("")
    return "\n".join(lines).rstrip()
