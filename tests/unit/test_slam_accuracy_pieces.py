"""The pieces behind the main job's estimate and map accuracy (issues 5, 7): sub-cell hit positions
in the occupancy grid and the cost map, the point-to-wall covariance of a SLAM match, the velocity
filter's slip gate, and the report's map wall error."""

import math

import numpy as np

from companion.estimation.pose_ekf import PoseEkf, PoseEkfConfig, VelocityKF
from companion.slam.cost_map import CostMap
from companion.slam.occupancy_grid import OccupancyGrid
from companion.slam.online_slam import alignment_covariance, fused_pose
from mission.evaluation import GridMap, distance_to_segments, map_wall_error


def wall_scan(wall_x_m: float, n: int = 200, noise_m: float = 0.0, rng=None):
    """End points (sensor frame at the origin) on the wall x = wall_x_m, y in [-2, 2]."""
    y = np.linspace(-2.0, 2.0, n)
    x = np.full(n, wall_x_m) + (0.0 if rng is None else rng.normal(0.0, noise_m, n))
    return np.stack([x, y], axis=1)


def test_grid_keeps_the_mean_hit_offset_and_removal_is_exact():
    g = OccupancyGrid(0.05, track_hits=True)
    pts = wall_scan(2.012)  # cell [2.00, 2.05): centre 2.025, hits 13 mm short of it
    g.integrate_scan(np.zeros(3), pts)
    off = g.crop_hit_offsets(np.array([1.9, -1.0]), np.array([2.1, 1.0]))
    lo, _ = g.crop(np.array([1.9, -1.0]), np.array([2.1, 1.0]))
    occ = lo > 0
    assert occ.any()
    np.testing.assert_allclose(off[occ][:, 0], -0.013, atol=1e-4)
    assert np.all(off[~occ] == 0.0)
    g.integrate_scan(np.zeros(3), pts, weight=-1.0)
    assert np.all(np.abs(g.log_odds) < 1e-5) and np.all(np.abs(g.hit_weight) < 1e-5)
    assert OccupancyGrid(0.05).crop_hit_offsets(np.zeros(2), np.ones(2)) is None  # off by default


def test_cost_map_distance_is_zero_at_the_seen_wall_not_at_the_cell_centres():
    g = OccupancyGrid(0.05, track_hits=True)
    g.integrate_scan(np.zeros(3), wall_scan(2.0))  # a wall face on a cell boundary, one side hit
    lo_xy, hi_xy = np.array([0.5, -1.0]), np.array([3.0, 1.0])
    crop, origin = g.crop(lo_xy, hi_xy)
    plain = CostMap.from_log_odds(crop, 0.05, origin)
    sub = CostMap.from_log_odds(crop, 0.05, origin, obstacle_offset_m=g.crop_hit_offsets(lo_xy, hi_xy))
    c = np.floor((np.array([1.975, 2.025]) - origin[0]) / 0.05).astype(int)  # the centres either side
    r = int(np.floor((0.0 - origin[1]) / 0.05))
    np.testing.assert_allclose(plain.distance_m[r, c], [0.05, 0.0], atol=1e-6)  # the wall at 2.025
    np.testing.assert_allclose(sub.distance_m[r, c], [0.025, 0.025], atol=1e-3)  # the wall at 2.0
    xs = np.linspace(1.9, 2.1, 401)
    q = np.stack([xs, np.full_like(xs, 0.013)], axis=1)
    d_sub, n_sub, ok = sub.distance_and_gradient(q)  # exact to the nearest obstacle point
    assert ok.all() and abs(d_sub[np.argmin(np.abs(xs - 2.03))] - 0.03) < 1e-3
    assert abs(xs[np.argmin(d_sub)] - 2.0) < 0.001
    assert n_sub[np.argmin(np.abs(xs - 1.98)), 0] < 0 and n_sub[np.argmin(np.abs(xs - 2.02)), 0] > 0  # outward


def test_match_covariance_is_large_along_a_corridor_and_small_across():
    g = OccupancyGrid(0.05, track_hits=True)
    x = np.linspace(-5.0, 5.0, 400)
    walls = np.concatenate([np.stack([x, np.full_like(x, -1.2)], 1), np.stack([x, np.full_like(x, 1.2)], 1)])
    g.integrate_scan(np.zeros(3), walls)
    lo_xy, hi_xy = np.array([-6.0, -2.0]), np.array([6.0, 2.0])
    crop, origin = g.crop(lo_xy, hi_xy)
    cm = CostMap.from_log_odds(crop, 0.05, origin, obstacle_offset_m=g.crop_hit_offsets(lo_xy, hi_xy))
    # scan points in beam order along each wall
    scan = np.concatenate([walls[:400], walls[400:][::-1]])
    c = alignment_covariance(cm, scan, np.zeros(3), 0.02, 10.0, 0.1)
    assert math.sqrt(c[1, 1]) < 0.005  # across: hundreds of points on both walls
    assert math.sqrt(c[0, 0]) > 0.5  # along: nothing but the weak prior (1 m)
    # a correction sliding along the corridor barely moves the fused pose along it
    z = np.array([0.3, 0.01, 0.0])
    f = fused_pose(np.zeros(3), np.diag([0.02 ** 2, 0.02 ** 2, 1e-4]), z, c + np.diag([1e-4, 1e-4, 1e-6]))
    assert abs(f[0]) < 0.01 and abs(f[1] - 0.01) < 0.003


def test_velocity_filter_takes_an_odometry_slip_as_a_jump_not_as_speed():
    kf = VelocityKF(1.0, jump_m=0.03)
    t, v = 0.0, 0.8
    for k in range(80):  # 2 s at 0.8 m/s, 40 Hz
        t = k * 0.025
        kf.update(t, np.array([v * t, 0.0]), np.array([1e-6, 1e-6]))
    assert abs(kf.velocity[0] - v) < 0.02
    kf.update(t + 0.025, np.array([v * (t + 0.025) + 0.2, 0.0]), np.array([1e-6, 1e-6]))  # a 20 cm slip
    assert abs(kf.velocity[0] - v) < 0.02 and kf.jumps == 1
    for k in range(2, 40):  # the odometry goes on from the slipped position: the same speed
        kf.update(t + 0.025 * k, np.array([v * (t + 0.025 * k) + 0.2, 0.0]), np.array([1e-6, 1e-6]))
    assert abs(kf.velocity[0] - v) < 0.02 and kf.jumps == 1
    plain = VelocityKF(1.0)  # without the gate the slip is metres per second for a while
    for k in range(80):
        plain.update(k * 0.025, np.array([v * k * 0.025, 0.0]), np.array([1e-6, 1e-6]))
    plain.update(80 * 0.025, np.array([v * 2.0 + 0.2, 0.0]), np.array([1e-6, 1e-6]))
    assert plain.velocity[0] > v + 1.0


def test_pose_ekf_passes_the_gate_settings_to_its_velocity_filter():
    ekf = PoseEkf(PoseEkfConfig(velocity_jump_m=0.05, velocity_max_jumps=3))
    assert ekf.vel.jump_m == 0.05 and ekf.vel.max_jumps == 3


class _Building:
    """Two walls: x = 0 (y 0..10) and y = 5 (x 0..10), on floor 0 only."""

    def true_wall_segments(self, floor, height_m=None):
        assert floor == 0
        return np.array([[[0.0, 0.0], [0.0, 10.0]], [[0.0, 5.0], [10.0, 5.0]]])


def test_map_wall_error_of_a_saved_layer():
    img = np.full((40, 40), 254, np.uint8)  # 5 cm cells, origin (-1, -1): x -1..1, y -1..1
    img[:, 20] = 0  # column 20: cell centres at x = 0.025, every row
    gm = GridMap(img, 0.05, np.array([-1.0, -1.0]))
    xy = gm.occupied_xy_m()
    np.testing.assert_allclose(xy[:, 0], 0.025)
    assert np.isclose(xy[:, 1].min(), -0.975) and np.isclose(xy[:, 1].max(), 0.975)
    m = map_wall_error(_Building(), 0, xy)
    assert m["cells"] == 40
    # cells above y = 0 are 25 mm from the wall x = 0; below it, the nearest point is its end (0, 0)
    d = distance_to_segments(xy, _Building().true_wall_segments(0))
    np.testing.assert_allclose(m["wall_error_mean_m"], d.mean())
    assert np.allclose(d[xy[:, 1] > 0], 0.025)
