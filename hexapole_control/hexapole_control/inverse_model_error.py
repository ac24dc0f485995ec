"""How far the centre-linearised inverse model (eq. 9) is off away from the centre.

For bead positions on a sphere of radius r (measurement frame) and desired
forces of 1 pN in many directions, the forward model's force for the
allocated currents is compared with the desired one. Feedback has to absorb
this error; the paper names a full-workspace inverse model as future work.
"""

from __future__ import annotations

import numpy as np

from .actuator_geometry import to_actuation, to_measurement
from .force_model import force_n
from .inverse_force_model import InverseForceModel


def fibonacci_sphere(n: int) -> np.ndarray:
    """n nearly uniform unit vectors (n, 3), deterministic."""
    k = np.arange(n) + 0.5
    polar = np.arccos(1 - 2 * k / n)
    azimuth = np.pi * (1 + 5**0.5) * k
    return np.column_stack([np.sin(polar) * np.cos(azimuth), np.sin(polar) * np.sin(azimuth), np.cos(polar)])


def off_centre_force_error(radius_m: float, model: InverseForceModel, force_n_magnitude: float = 1e-12, n_positions: int = 100, n_forces: int = 50) -> tuple[float, float]:
    """Median and largest relative force error |F - F_d| / |F_d| at distance radius_m from the centre."""
    positions = radius_m * fibonacci_sphere(n_positions)[:, None, :]
    forces = force_n_magnitude * fibonacci_sphere(n_forces)[None, :, :]
    positions, forces = np.broadcast_arrays(positions, forces)
    allocation = model.allocate(forces, positions)
    achieved = to_measurement(force_n(to_actuation(positions), allocation.i_hat, model.force_gain_n, model.pole_distance_m))
    error = np.linalg.norm(achieved - allocation.applied_force_n, axis=-1) / np.linalg.norm(allocation.applied_force_n, axis=-1)
    return float(np.median(error)), float(np.max(error))


def error_table_markdown(radii_m=(0.0, 1e-6, 2e-6, 5e-6, 10e-6, 20e-6, 50e-6, 100e-6), model: InverseForceModel | None = None) -> str:
    """The table of docs/inverse-model.md."""
    model = model or InverseForceModel()
    lines = ["| distance from centre (um) | median error (%) | largest error (%) |", "| --- | --- | --- |"]
    for r in radii_m:
        median, worst = off_centre_force_error(r, model)
        lines.append(f"| {r * 1e6:g} | {100 * median:.3f} | {100 * worst:.3f} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(error_table_markdown())
