import numpy as np
import pytest

from hexapole_bringup import trajectory_publisher
from hexapole_control.bead import BeadProperties
from hexapole_control.inverse_force_model import InverseForceModel
from hexapole_control.trajectory import cube_outline, raster_grid, read_csv, speed_limit_m_per_s, steps_along, through_waypoints

TS = 0.005
LIMIT = speed_limit_m_per_s(InverseForceModel().capacity_n().min(), BeadProperties().drag_n_s_per_m)


def test_speed_limit_keeps_drag_within_half_the_capacity():
    assert LIMIT == pytest.approx(0.5 * 2.12e-12 / 2.639e-8, rel=1e-3)  # about 40 um/s


def test_moves_never_exceed_the_speed_limit_and_reach_every_waypoint():
    waypoints = np.array([[5e-6, 0, 0], [5e-6, 5e-6, 0], [0, 0, 3e-6]])
    trajectory = through_waypoints(waypoints, dwell_s=0.5, max_speed_m_per_s=LIMIT, sample_time_s=TS)
    speeds = np.linalg.norm(np.diff(trajectory.point_m, axis=0), axis=1) / TS
    assert speeds.max() <= LIMIT * (1 + 1e-9)
    for point in waypoints:
        held = np.all(np.isclose(trajectory.point_m, point, atol=1e-15), axis=1)
        assert held.sum() == pytest.approx(0.5 / TS, abs=1)
    assert np.allclose(trajectory.at(trajectory.duration_s + 1), waypoints[-1])


def test_cube_outline_covers_all_twelve_edges_at_5_um_per_s():
    waypoints = cube_outline(10e-6)
    edges = {tuple(sorted((tuple(np.round(a * 1e7)), tuple(np.round(b * 1e7))))) for a, b in zip(waypoints[:-1], waypoints[1:])}
    assert len(edges) == 12
    assert all(np.isclose(np.linalg.norm(a - b), 10e-6) for a, b in zip(waypoints[:-1], waypoints[1:]))
    trajectory = through_waypoints(waypoints, 0.0, 5e-6, TS, start_m=waypoints[0])
    assert trajectory.duration_s == pytest.approx(15 * 10e-6 / 5e-6, abs=2 * TS)  # 15 segments of 10 um


def test_raster_and_steps():
    grid = raster_grid()
    assert grid.shape == (75, 3)
    assert np.allclose(grid.min(axis=0), [-40e-6, -40e-6, -5e-6]) and np.allclose(grid.max(axis=0), [40e-6, 40e-6, 5e-6])
    assert np.allclose(np.linalg.norm(np.diff(grid, axis=0), axis=1).max(), 20e-6)  # serpentine: neighbours only
    assert np.allclose(steps_along(0, 100e-9, 3), [[1e-7, 0, 0], [2e-7, 0, 0], [3e-7, 0, 0]])


def test_refuses_waypoints_outside_the_workspace_and_bad_csv(tmp_path):
    with pytest.raises(ValueError, match="outside the workspace"):
        through_waypoints([[0, 0, 20e-6]], 1.0, LIMIT)
    good = tmp_path / "good.csv"
    good.write_text("x_m,y_m,z_m,dwell_s\n1e-6,0,0,0.5\n0,2e-6,0,1\n")
    points, dwell = read_csv(good)
    assert np.allclose(points[1], [0, 2e-6, 0]) and np.allclose(dwell, [0.5, 1])
    bad = tmp_path / "bad.csv"
    bad.write_text("x,y\n1,2\n")
    with pytest.raises(ValueError, match="needs a header"):
        read_csv(bad)


@pytest.mark.parametrize("shape", [["cube"], ["raster"], ["steps"], ["point", "5", "0", "0", "--unit", "um"]])
def test_send_trajectory_starts_where_the_bead_is_and_never_jumps(shape):
    """Every shape starts at --start (default the origin), so even the cube's first corner is reached at the speed limit:
    the controller does not shape setpoints by default (setpoint_max_speed_m_per_s = inf), a first corner would be a jump."""
    for start in ([], ["--start", "1e-6", "-0.000002", "5e-7"]):
        args = trajectory_publisher.parse_args(shape + start)
        trajectory = trajectory_publisher.build(args)
        step_m = np.linalg.norm(np.diff(np.vstack([args.start, trajectory.point_m]), axis=0), axis=1)
        assert np.allclose(trajectory.point_m[0], args.start, atol=args.speed * TS if args.speed else LIMIT * TS)
        assert step_m.max() <= (args.speed or LIMIT) * TS * (1 + 1e-9)
