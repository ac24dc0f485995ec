"""Setpoint trajectories: single points, CSV sequences, and the paper's shapes (Figs. 11-13).

A trajectory is a sampled sequence of setpoints (one per control tick). Moves
between waypoints are straight lines at a bounded speed, so that the force
they need stays inside the actuator's capacity: a bead at speed v needs
gamma v, and the default limit is half the smallest capacity at the centre
(2.12 pN / gamma / 2, about 40 um/s), never a saturated jump. All in SI units,
measurement frame.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .setpoint_gate import DEFAULT_WORKSPACE_HALF_WIDTH_M


@dataclass(frozen=True)
class Trajectory:
    """Setpoints point_m[i] (metres) to apply from time_s[i] (seconds after the start) on."""

    time_s: np.ndarray
    point_m: np.ndarray

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1]) if len(self.time_s) else 0.0

    def at(self, t_s: float) -> np.ndarray:
        """The setpoint in force at t_s (the last sample at or before it)."""
        i = int(np.searchsorted(self.time_s, t_s, side="right")) - 1
        return self.point_m[max(i, 0)]


def speed_limit_m_per_s(capacity_n: float, drag_n_s_per_m: float, fraction: float = 0.5) -> float:
    """Largest setpoint speed that asks at most `fraction` of the force capacity for the drag alone."""
    return fraction * capacity_n / drag_n_s_per_m


def through_waypoints(waypoints_m, dwell_s, max_speed_m_per_s: float, sample_time_s: float = 0.005,
                      start_m=(0.0, 0.0, 0.0), workspace_half_width_m=DEFAULT_WORKSPACE_HALF_WIDTH_M) -> Trajectory:
    """From start_m, move to each waypoint in a straight line at <= max speed, then hold it for its dwell."""
    points = np.atleast_2d(np.asarray(waypoints_m, dtype=float))
    if points.shape[1] != 3 or not np.all(np.isfinite(points)):
        raise ValueError("waypoints must be finite (x, y, z) triples in metres")
    outside = np.any(np.abs(points) > np.asarray(workspace_half_width_m), axis=1)
    if outside.any():
        raise ValueError(f"waypoint {points[np.argmax(outside)].tolist()} m is outside the workspace +-{list(workspace_half_width_m)} m")
    dwell = np.broadcast_to(np.asarray(dwell_s, dtype=float), (len(points),))
    if np.any(dwell < 0) or not (max_speed_m_per_s > 0):
        raise ValueError("dwell times must be >= 0 and the speed limit > 0")
    step = max_speed_m_per_s * sample_time_s  # largest setpoint change per tick
    samples = [np.asarray(start_m, dtype=float)]
    for point, hold in zip(points, dwell):
        distance = np.linalg.norm(point - samples[-1])
        n_move = int(np.ceil(distance / step - 1e-9))
        if n_move:
            fractions = np.arange(1, n_move + 1) / n_move
            samples.extend(samples[-1] + fractions[:, None] * (point - samples[-1]))
        samples.extend([point] * max(int(round(hold / sample_time_s)), 1 if not n_move else 0))
    point_m = np.array(samples)
    return Trajectory(np.arange(len(point_m)) * sample_time_s, point_m)


def steps_along(axis: int, step_m: float, count: int, start_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Waypoints of `count` equal steps along one axis (Fig. 12: 100 nm steps along x)."""
    offsets = np.zeros((count, 3))
    offsets[:, axis] = step_m * np.arange(1, count + 1)
    return np.asarray(start_m, dtype=float) + offsets


def raster_grid(counts=(5, 5, 3), steps_m=(20e-6, 20e-6, 5e-6), centre_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Waypoints of a grid centred on centre_m, visited in serpentine order (Fig. 11: 5 x 5 x 3)."""
    axes = [(np.arange(n) - (n - 1) / 2) * s for n, s in zip(counts, steps_m)]
    points = []
    for iz, z in enumerate(axes[2]):
        ys = axes[1] if iz % 2 == 0 else axes[1][::-1]
        for iy, y in enumerate(ys):
            xs = axes[0] if (iy + iz * len(ys)) % 2 == 0 else axes[0][::-1]
            points.extend((x, y, z) for x in xs)
    return np.asarray(centre_m, dtype=float) + np.array(points)


def cube_outline(edge_m: float = 10e-6, centre_m=(0.0, 0.0, 0.0)) -> np.ndarray:
    """Waypoints that trace all 12 edges of a cube (Fig. 13), retracing three of them: a cube has no Euler path."""
    v = (np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]]) - 0.5) * edge_m
    order = [0, 1, 2, 3, 0, 4, 5, 6, 7, 4, 5, 1, 2, 6, 7, 3]
    return np.asarray(centre_m, dtype=float) + v[order]


def read_csv(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Waypoints (metres) and dwell times (seconds) from a CSV with the header x_m,y_m,z_m,dwell_s."""
    with open(path, newline="") as handle:
        rows = list(csv.DictReader(handle))
    needed = {"x_m", "y_m", "z_m", "dwell_s"}
    if not rows or not needed <= set(rows[0]):
        raise ValueError(f"{path}: needs a header with columns {sorted(needed)} and at least one row")
    try:
        data = np.array([[float(r[k]) for k in ("x_m", "y_m", "z_m", "dwell_s")] for r in rows])
    except ValueError as error:
        raise ValueError(f"{path}: {error}") from None
    return data[:, :3], data[:, 3]
