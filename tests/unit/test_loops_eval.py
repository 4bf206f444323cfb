"""The loop-closure evaluation's own parts (tools/bench/loops_route.py, loops_eval.py), against
analytic answers: the route is long enough, covers both floors, stays in the corridors and is
refused when it would hit a wall; a trajectory's speed and yaw are bounded; the metrics give the
known answers on constructed maps, closures and trajectories."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from autopilot_sim.world.building_file import load_building
from autopilot_sim.world.raycast import Raycaster
from companion.slam.occupancy_grid import OccupancyGrid
from floorhop.geometry import se2_between
from tools.bench import loops_eval as ev
from tools.bench import loops_route as lr


@pytest.fixture(scope="module")
def building():
    return load_building(lr.BUILDING)


@pytest.fixture(scope="module")
def caster(building):
    return Raycaster(building)


def test_the_corridor_centre_lines_are_corridor_middles(building):
    for k in (0, 1):
        lr.check_corridor_lines(building, k)


def test_a_centre_line_off_the_middle_is_refused(building, monkeypatch):
    monkeypatch.setattr(lr, "CROSS_X_M", 31.5)  # 0.5 m off the cross corridor's middle
    with pytest.raises(ValueError, match="from a wall"):
        lr.check_corridor_lines(building, 0)


def test_the_evaluation_route_is_long_with_loops_on_both_floors(caster):
    r = lr.evaluation_route()
    assert r.length_m >= 400.0
    f0, f1 = r.floor_length_m()
    assert f0 >= 200.0 and f1 >= 200.0
    w = r.waypoints_ned_m
    # the start is revisited on floor 0, and the foot of the cross corridor x = 32 on both floors
    for floor, (n, e), visits in ((0, lr.START_NE_M, 3), (0, (lr.CROSS_X_M, lr.RING_Y_M[0]), 3), (1, (lr.CROSS_X_M, lr.RING_Y_M[0]), 3)):
        z = -(lr.FLOOR_ELEVATIONS_M[floor] + lr.FLIGHT_HEIGHT_M)
        hits = np.sum((np.hypot(w[:, 0] - n, w[:, 1] - e) < 1e-6) & (np.abs(w[:, 2] - z) < 1e-6))
        assert hits >= visits - 1, (floor, n, e, hits)
    # the north ring corridor (floor 0's repeated poster_5) is flown on both floors
    on_north = np.abs(w[:, 0] - lr.RING_X_M[1]) < 1e-6
    assert {round(-z - lr.FLIGHT_HEIGHT_M, 2) for z in w[on_north, 2]} == set(lr.FLOOR_ELEVATIONS_M)
    traj, dur = lr.route_trajectory(r)
    assert lr.check_clearance(traj, dur, caster) >= 0.5
    st = lr.speed_stats(traj, dur)
    assert 0.5 <= st["mean_moving_speed_m_s"] <= 1.0 and st["max_speed_m_s"] <= 1.0
    assert st["max_yaw_rate_deg_s"] <= 60.0 and st["max_tilt_deg"] <= 10.0
    # the climb happens in the shaft, and the trajectory ends at the last waypoint
    p = traj.position_ned(np.linspace(0, dur, 4000))
    mid = (-p[:, 2] > 2.0) & (-p[:, 2] < 4.2)
    assert mid.any() and np.all(np.hypot(p[mid, 0] - lr.SHAFT_NE_M[0], p[mid, 1] - lr.SHAFT_NE_M[1]) < 0.3)
    assert np.allclose(traj.position_ned(np.array([dur + 5.0]))[0], w[-1], atol=1e-6)


def test_a_route_through_a_wall_is_refused(caster):
    r = lr.build_route([lr.Leg([lr.START_NE_M, (10.0, 6.0)], 0)])  # east through the SW block's wall
    traj, dur = lr.route_trajectory(r)
    with pytest.raises(ValueError, match="from a surface"):
        lr.check_clearance(traj, dur, caster)


def test_the_camera_source_adds_frames_at_its_rate(caster):
    from companion.sources import ImageSample
    from companion.sources.sim_trajectory import SimulatedFlight
    traj, _ = lr.route_trajectory(lr.short_route())
    src = lr.FlightWithCamera(SimulatedFlight(traj, 2.0, building=lr.BUILDING, caster=caster), camera_hz=2.0)
    imgs, last = [], -math.inf
    for s in src:
        assert s.t_s >= last - 0.03  # a scan is stamped with its start, 25 ms before it is yielded
        if isinstance(s, ImageSample):
            imgs.append(s)
            last = s.t_s
    assert [s.t_s for s in imgs] == [0.25, 0.75, 1.25, 1.75]
    assert imgs[0].image.shape == (240, 376) and imgs[0].image.std() > 5


def _layer(points_xy, elevation_m, res=0.05):
    g = OccupancyGrid(res, 0.7, 0.4)
    pts = np.asarray(points_xy, float)
    g.ensure_contains(pts.min(0) - 1.0, pts.max(0) + 1.0)
    cells = g.world_to_cell(pts)
    g.log_odds[cells[:, 1], cells[:, 0]] = 2.0
    return SimpleNamespace(grid=g, elevation_m=elevation_m, scans=10, id=0)


def _shaft_points(step=0.01, inset_m=0.012):
    """Points ``inset_m`` inside the shaft's four inner faces (x 2.8..5.8, y 2.8..5.3): clear of
    the cell boundaries, so every point's cell centre is 2.5 cm inside its face."""
    s = np.arange(0.0, 1.0, step)
    centre = np.array([4.3, 4.05])
    pts = []
    for a, b in (((2.8, 2.8), (5.8, 2.8)), ((5.8, 2.8), (5.8, 5.3)), ((5.8, 5.3), (2.8, 5.3)), ((2.8, 5.3), (2.8, 2.8))):
        a, b = np.array(a), np.array(b)
        p = a + s[:, None] * (b - a)
        pts.append(p + inset_m * np.sign(centre - p) * (np.abs(b - a) < 1e-9))  # inwards, across the face only
    return np.concatenate(pts)


def test_shaft_alignment_measures_a_known_shift_between_floors(building):
    base = _shaft_points()
    same = ev.shaft_alignment({0: _layer(base, 0.0), 1: _layer(base, 3.6)}, building)
    assert same["measured_faces"] == 4 and same["worst_m"] < 1e-9 and same["chamfer_m"] < 1e-9
    for f in same["faces"]:
        assert abs(f["fits"][0]["offset_m"] - 0.025) < 1e-6 and abs(f["fits"][0]["angle_deg"]) < 1e-6
    shifted = ev.shaft_alignment({0: _layer(base, 0.0), 1: _layer(base + [0.0, 0.05], 3.6)}, building)
    # 5 cm east (one cell): the two faces along x move 5 cm, the faces along y slide along themselves
    d = sorted(abs(f["d_offset_m"]) for f in shifted["faces"])
    assert d[0] < 1e-6 and d[1] < 1e-6 and abs(d[2] - 0.05) < 1e-6 and abs(d[3] - 0.05) < 1e-6
    assert abs(shifted["worst_m"] - 0.05) < 1e-6 and 0.0 < shifted["chamfer_m"] <= 0.05
    # turned by 1 deg about the shaft's centre: every face turns, the ends move by L/2 sin(1 deg)
    c, s_ = math.cos(math.radians(1.0)), math.sin(math.radians(1.0))
    rot = (base - [4.3, 4.05]) @ np.array([[c, s_], [-s_, c]]) + [4.3, 4.05]
    turned = ev.shaft_alignment({0: _layer(base, 0.0), 1: _layer(rot, 3.6)}, building)
    assert turned["measured_faces"] == 4
    assert all(abs(abs(f["d_angle_deg"]) - 1.0) < 0.3 for f in turned["faces"])
    assert 0.5 * 3.0 * math.sin(math.radians(0.7)) < turned["worst_m"] < 0.5 * 3.0 * math.sin(math.radians(1.3)) + 0.03


def test_the_far_side_of_a_shaft_wall_is_not_taken_for_it(building):
    # the block wall's corridor face (x = 2.6, 0.2 m behind the shaft's face x = 2.8) only
    pts = np.stack([np.full(200, 2.6), np.linspace(2.9, 5.2, 200)], axis=1)
    r = ev.shaft_alignment({0: _layer(pts, 0.0), 1: _layer(pts, 3.6)}, building)
    assert r["measured_faces"] == 0 and all(all(v is None for v in f["fits"].values()) for f in r["faces"])


def test_the_far_side_of_the_wall_mapped_a_few_cm_off_is_not_mixed_into_the_face(building):
    # Both floors' maps 6 cm south (-x) of the truth: the shaft's faces move alike on both, so the
    # floors coincide. Floor 0 also saw the shaft wall's far side (x = 5.95, from the room to the
    # north), now in the cells centred 7.5 cm behind the face x = 5.8, half-way to the far side:
    # not the face (a fit taking them said the floors were 7 cm apart, as the carried route's
    # map did).
    base = _shaft_points() - [0.06, 0.0]
    far = np.stack([np.full(200, 5.95 - 0.06 - 0.012), np.linspace(2.9, 5.2, 200)], axis=1)
    r = ev.shaft_alignment({0: _layer(np.concatenate([base, far]), 0.0), 1: _layer(base, 3.6)}, building)
    face = next(f for f in r["faces"] if f["a"] == [5.8, 2.8])
    assert face["fits"][0]["cells"] == face["fits"][1]["cells"]
    assert abs(face["d_offset_m"]) < 1e-6 and r["worst_m"] < 1e-6
    # the far side alone, 2 cm off (cells 10 cm behind the face, 5 cm from the far side): never the face
    only_far = ev.shaft_alignment({0: _layer(far + [0.04, 0.0], 0.0), 1: _layer(far + [0.04, 0.0], 3.6)}, building)
    assert all(all(v is None for v in f["fits"].values()) for f in only_far["faces"])


def test_wall_error_of_cells_on_and_off_the_walls(building):
    segs = building.true_wall_segments(0, height_m=lr.FLIGHT_HEIGHT_M)
    on = np.array([0.5 * (a + b) for a, b in segs[:200]])
    r = ev.wall_error(_layer(on, 0.0), building, 0)
    assert r["cells"] == len(np.unique(_layer(on, 0.0).grid.world_to_cell(on), axis=0))
    assert r["mean_m"] <= 0.5 * 0.05 * math.sqrt(2)  # at most half a cell's diagonal off
    mid = np.array([[10.0, 1.4], [20.0, 1.4]])  # corridor middle: 1.2 m from both walls
    assert abs(ev.wall_error(_layer(mid, 0.0), building, 0)["mean_m"] - 1.2) < 0.04


def test_closure_errors_flag_a_wrong_relative_pose():
    def truth(t):
        t = np.asarray(t, float)
        return np.stack([t, 0.5 * t, np.zeros_like(t)], axis=1), np.stack([0 * t, 0 * t, 0.1 * t], axis=1)

    kf_t = {0: 1.0, 7: 9.0}
    p, rpy = truth(np.array([1.0, 9.0]))
    z = se2_between([p[0, 0], p[0, 1], rpy[0, 2]], [p[1, 0], p[1, 1], rpy[1, 2]])
    good, shifted, turned = ev.closure_errors([(0, 7, z), (0, 7, z + [0.25, 0.25, 0.0]), (0, 7, z + [0, 0, math.radians(6)])], kf_t, truth)
    assert good.err_xy_m < 1e-9 and good.err_deg < 1e-9 and not good.false
    assert abs(shifted.err_xy_m - math.hypot(0.25, 0.25)) < 1e-9 and shifted.false
    assert abs(turned.err_deg - 6.0) < 1e-9 and turned.false


def test_trajectory_error_per_floor(building):
    def truth(t):
        t = np.asarray(t, float)
        z = np.where(t < 5, -1.2, -4.8)
        return np.stack([t, 0 * t, z], axis=1), np.zeros((len(t), 3))

    t = np.arange(10.0)
    rows = np.stack([t, t + np.where(t < 5, 0.03, 0.04), 0 * t, 0 * t], axis=1)
    e = ev.trajectory_error(rows, truth, building)
    assert abs(e["floor0"]["rms_m"] - 0.03) < 1e-12 and abs(e["floor1"]["max_m"] - 0.04) < 1e-12
    assert abs(e["all"]["rms_m"] - math.sqrt((5 * 0.03 ** 2 + 5 * 0.04 ** 2) / 10)) < 1e-12


def test_the_optimisers_replay_one_graph_and_take_out_a_known_drift():
    """A square loop of 40 keyframes flown with a heading drift, closed by one exact loop edge:
    both optimisers, replayed on the same graph, bring the keyframes back towards the truth; the
    chain (no closure) keeps the drift."""
    import time
    from companion.slam.pose_graph import PoseGraph
    from floorhop.geometry import se2_compose

    true = [np.array([0.0, 0.0, 0.0])]
    for k in range(1, 41):
        turn = math.pi / 2 if k % 10 == 0 else 0.0
        true.append(se2_compose(true[-1], [1.0, 0.0, turn]))
    t = {k: float(k) for k in range(41)}

    def truth(ts):
        idx = np.asarray(ts, int)
        p = np.array([true[i] for i in idx])
        return np.column_stack([p[:, :2], np.zeros(len(p))]), np.column_stack([np.zeros((len(p), 2)), p[:, 2]])

    g = PoseGraph("isam2")
    g.add_node(0, true[0])
    cov = np.diag([0.01 ** 2, 0.01 ** 2, 0.003 ** 2])
    for k in range(1, 41):
        z = se2_between(true[k - 1], true[k]) + [0.0, 0.0, math.radians(0.5)]  # heading drift
        g.extend_with_odometry(k, z, cov)
    g.add_loop(0, 40, se2_between(true[0], true[40]), np.diag([0.02 ** 2, 0.02 ** 2, 0.005 ** 2]))
    r = ev.replay_optimisers(g, true[0], t, truth, time.perf_counter)
    chain = r["chain"]["ate"]["all"]["max_m"]
    assert chain > 1.0 and r["chain"]["closure_update_s"] == []
    for name in ("isam2", "contraction"):
        assert len(r[name]["closure_update_s"]) == 1
        assert r[name]["ate"]["all"]["max_m"] < 0.6 * chain, (name, r[name]["ate"], chain)
