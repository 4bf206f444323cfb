"""Visual velocity (``companion/estimation/visual_velocity.py``): the scan-depth intersection
against analytic answers, and the whole measurement on frames and scans rendered by the
simulator's own camera and laser in a corridor of ``two_floor_loops`` (ring corridor at
x = 1.4, 2.8 m wide; flying east along it, as the flights where the laser sees nothing along the
corridor), moving, turning, and with the depth taken from the wrong wall; the inertial velocity
filter's use of it (``InertialVelocityKF.update_velocity``)."""

import math

import numpy as np
import pytest

from autopilot_sim.sensors.camera import Camera
from autopilot_sim.sensors.config import CameraConfig, LaserConfig
from autopilot_sim.sensors.laser import Laser, laser_head
from autopilot_sim.world.building_file import load_building
from autopilot_sim.world.raycast import Raycaster
from autopilot_sim.world.textures import texture_intensity
from companion.config import CompanionConfig
from companion.estimation.inertial_velocity import InertialVelocityKF
from companion.estimation.scan_projection import ScanProjector
from companion.pipeline import finite_median
from companion.estimation.visual_velocity import VisualVelocity, VisualVelocityConfig, ray_scan_depth
from floorhop.geometry import euler_to_rot, rot_to_euler


def test_ray_scan_depth_straight_wall_and_gaps():
    # a wall at y = 2 from x = -5 to 5, sampled every 0.05 m, one missing beam at x = 1
    xs = np.arange(-5.0, 5.0001, 0.05)
    pts = np.column_stack([xs, np.full_like(xs, 2.0)])
    beams = np.arange(len(xs))
    gap = np.argmin(np.abs(xs - 1.0))
    keep = np.ones(len(xs), bool)
    keep[gap] = False
    c = np.array([0.0, 0.0])
    ang = np.radians([90.0, 60.0, 120.0, -90.0])
    dirs = np.column_stack([np.cos(ang), np.sin(ang)])
    s = ray_scan_depth(c, dirs, pts[keep], beams[keep], 0.1, 0.0)
    np.testing.assert_allclose(s[:3], [2.0, 2.0 / math.sin(math.radians(60)), 2.0 / math.sin(math.radians(60))], atol=1e-9)
    assert math.isnan(s[3])  # behind: no wall there
    # the ray through the missing beam's place meets no surface (two beams apart are not one surface)
    a = math.atan2(2.0, 1.0)
    s_gap = ray_scan_depth(c, np.array([[math.cos(a), math.sin(a)]]), pts[keep], beams[keep], 0.1, 0.0)
    assert math.isnan(s_gap[0])
    # a depth jump (a recess behind a door jamb) between neighbouring beams is not a surface either
    ang = np.radians(np.arange(40.0, 100.0, 0.25))
    y = np.where(ang < math.radians(70.0), 2.0, 3.0)
    pts2 = np.column_stack([y / np.tan(ang), y])
    b2 = np.arange(len(ang))
    k = int(np.searchsorted(ang, math.radians(70.0)))
    mid = 0.5 * (ang[k - 1] + ang[k])
    s2 = ray_scan_depth(c, np.array([[math.cos(mid), math.sin(mid)], [0.0, 1.0]]), pts2, b2, 0.1, 0.02)
    assert math.isnan(s2[0])
    assert s2[1] == pytest.approx(3.0)


@pytest.fixture(scope="module")
def corridor():
    b = load_building("two_floor_loops")
    return Raycaster(b)


class Rig:
    """The simulator's camera and laser on a given trajectory (level flight, 1.3 m up)."""

    def __init__(self, caster, pose):
        self.caster, self.pose = caster, pose  # pose(t) -> (p_ned (3,), R_world_body)
        rng = np.random.default_rng(7)
        self.cam = Camera(CameraConfig(), caster, texture_intensity, rng)
        lc = LaserConfig()
        self.laser = Laser(lc, caster, rng)
        self.proj = ScanProjector(laser_head(lc))

    def pose_at(self, ts):
        ps, Rs = zip(*(self.pose(t) for t in ts))
        return np.array(ps), np.array(Rs)

    def frame(self, t):
        p, R = self.pose(t)
        roll, pitch, yaw = rot_to_euler(R)
        img = self.cam.render(t, p, R)
        scan = self.laser.scan(t - 0.0125, self.pose_at)
        ps = self.proj.project(t, scan.ranges, roll, pitch)
        return img, roll, pitch, yaw, ps


def fly(rig, vv, times, yaw_offset=0.0, shift_scan_m=0.0, mirrors=True):
    out = []
    for t in times:
        img, roll, pitch, yaw, ps = rig.frame(t)
        planes = (finite_median(ps.down_m), finite_median(ps.up_m)) if mirrors else (math.nan, math.nan)
        pts = ps.points_xy_m + np.array([0.0, shift_scan_m])
        m = vv.process(t, img, roll, pitch, yaw + yaw_offset, pts, ps.beam_index, 0.0, *planes)
        if m is not None:
            p0, R0 = rig.pose(m.t0_s)
            p1, R1 = rig.pose(m.t1_s)
            yaw1 = rot_to_euler(R1)[2]
            v_true = euler_to_rot(0.0, 0.0, yaw1).T @ ((p1 - p0) / (m.t1_s - m.t0_s))
            out.append((m, v_true))
    return out


def straight(v_m_s):
    # east along the ring corridor x = 1.4 from y = 10 (the corridor runs y 1.4 .. 42.6), heading east
    def pose(t):
        return np.array([1.45, 10.0 + v_m_s * t, -1.3]), euler_to_rot(0.01, -0.02, math.pi / 2)
    return pose


def test_speed_along_a_corridor_from_the_simulators_frames(corridor):
    rig = Rig(corridor, straight(1.0))
    vv = VisualVelocity(VisualVelocityConfig(frame_stride=1))
    res = fly(rig, vv, np.arange(0.0, 2.05, 0.1))
    assert len(res) == 20
    err = np.array([m.velocity_m_s - vt for m, vt in res])
    assert np.all(np.abs(err[:, 0]) < 0.05)  # each 0.1 s pair within 5 cm/s of 1 m/s
    assert abs(err[:, 0].mean()) < 0.015  # the mean within 1.5 %
    assert np.sqrt(np.mean(err[:, 1] ** 2)) < 0.03
    sd = np.array([math.sqrt(m.covariance[0, 0]) for m, _ in res])
    assert np.all(sd < 0.05) and np.all(sd > 0.0)
    assert all(m.inliers >= 20 for m, _ in res)


def test_every_second_frame_by_default(corridor):
    # frame_stride 2: pairs 0.2 s apart from a 10 Hz camera, as accurate
    rig = Rig(corridor, straight(1.0))
    vv = VisualVelocity(VisualVelocityConfig())
    res = fly(rig, vv, np.arange(0.0, 2.05, 0.1))
    assert len(res) == 10 and vv.counts["frames"] == 21
    assert all(m.t1_s - m.t0_s == pytest.approx(0.2) for m, _ in res)
    err = np.array([m.velocity_m_s - vt for m, vt in res])
    assert np.all(np.abs(err[:, 0]) < 0.05) and abs(err[:, 0].mean()) < 0.015


def test_tracks_carried_on_and_topped_up(corridor):
    # the last pair's inliers are tracked into the next pair: corners are detected on only some
    # frames (at 1 m/s along the corridor the tracks leave the image and are topped up), and the
    # speed is as accurate as with fresh corners on every frame
    times = np.arange(0.0, 3.05, 0.1)
    carried = VisualVelocity(VisualVelocityConfig(frame_stride=1))
    fresh = VisualVelocity(VisualVelocityConfig(frame_stride=1, redetect_below=1.0))
    res_c = fly(Rig(corridor, straight(1.0)), carried, times)
    res_f = fly(Rig(corridor, straight(1.0)), fresh, times)
    assert len(res_c) == len(res_f) == 30
    assert fresh.counts["detections"] == 31
    assert 2 <= carried.counts["detections"] <= 20
    err_c = np.array([m.velocity_m_s[0] - vt[0] for m, vt in res_c])
    err_f = np.array([m.velocity_m_s[0] - vt[0] for m, vt in res_f])
    assert np.all(np.abs(err_c) < 0.05) and abs(err_c.mean()) < 0.015
    assert np.sqrt(np.mean(err_c ** 2)) < np.sqrt(np.mean(err_f ** 2)) + 0.005
    assert all(m.inliers >= 20 for m, _ in res_c)


def test_turning_while_moving(corridor):
    # yawing at 0.5 rad/s while flying 0.6 m/s forward: the rotation comes from the attitude, the
    # translation from the flow; a constant yaw offset of the attitude changes nothing
    def pose(t):
        yaw = math.pi / 2 + 0.5 * (t - 1.0) * 0.2
        return np.array([1.45, 10.0 + 0.6 * t, -1.3]), euler_to_rot(0.0, 0.0, yaw)
    for off in (0.0, 1.0):
        rig = Rig(corridor, pose)
        res = fly(rig, VisualVelocity(VisualVelocityConfig(frame_stride=1)), np.arange(0.0, 1.05, 0.1), yaw_offset=off)
        assert len(res) == 10
        err = np.array([m.velocity_m_s[:2] - vt[:2] for m, vt in res])
        assert np.sqrt(np.mean(np.sum(err ** 2, axis=1))) < 0.04


def test_wrong_depth_gives_wrong_speed(corridor):
    # depth from a scan moved 0.5 m sideways (walls closer on one side, farther on the other):
    # the measurement is no longer the true speed (the test above would fail with a broken depth)
    rig = Rig(corridor, straight(1.0))
    res = fly(rig, VisualVelocity(VisualVelocityConfig(frame_stride=1)), np.arange(0.0, 1.05, 0.1), shift_scan_m=0.5)
    err = np.array([m.velocity_m_s - vt for m, vt in res])
    assert np.sqrt(np.mean(np.sum(err[:, :2] ** 2, axis=1))) > 0.05


def test_no_measurement_without_depth_or_across_a_gap(corridor):
    rig = Rig(corridor, straight(1.0))
    vv = VisualVelocity(VisualVelocityConfig(frame_stride=1))
    img, roll, pitch, yaw, ps = rig.frame(0.0)
    assert vv.process(0.0, img, roll, pitch, yaw, None, None) is None
    img, roll, pitch, yaw, ps = rig.frame(0.1)
    assert vv.process(0.1, img, roll, pitch, yaw, ps.points_xy_m, ps.beam_index) is None  # frame 0 had no depth
    assert vv.counts["no_scan"] == 1
    img, roll, pitch, yaw, ps = rig.frame(0.6)
    assert vv.process(0.6, img, roll, pitch, yaw, ps.points_xy_m, ps.beam_index) is None  # 0.5 s apart
    assert vv.counts["gaps"] == 1
    assert vv.process(0.7, np.zeros((10, 10), np.uint8), roll, pitch, yaw, ps.points_xy_m, ps.beam_index) is None
    assert vv.counts["wrong_size"] == 1


def test_filter_follows_a_bias_step_with_the_visual_velocity():
    # a corridor where the match observes nothing along x: the accelerometer's bias steps by
    # 0.06 m/s^2; with the drag alone the velocity runs off, with the visual velocity it does not
    def run(visual: bool) -> float:
        kf = InertialVelocityKF(accel_noise=0.05, bias_walk=0.001, bias_sigma=0.05, pos_sigma=0.01, info_floor=1.0,
                                gate=5.0, drag_bias_walk=0.003, drag_c0=0.25, drag_c_sigma=0.01,
                                shared_bias_walk=0.006, shared_bias_sigma=0.05)
        kf.start([0.0, 0.0], [1.0, 0.0], 0.01)
        rng = np.random.default_rng(3)
        worst = 0.0
        for k in range(1600):  # 40 s at 40 Hz, 1 m/s east... along x
            t = k * 0.025
            bias = 0.06 if t > 5.0 else 0.0
            kf.predict(0.025, [bias, 0.0], 0.0)  # level force: true acceleration 0, plus the bias
            kf.update_drag(np.array([-0.25 * 1.0 + bias, 0.0]) + 0.01 * rng.standard_normal(2), 0.0, 0.05)
            kf.update(np.array([kf.x[0], t * 0.0]), np.diag([0.0, 1e4]))  # only y observed
            if visual and k % 4 == 0:
                kf.update_velocity(np.array([1.0, 0.0]) + 0.01 * rng.standard_normal(2), np.eye(2) * 0.015 ** 2)
            worst = max(worst, abs(kf.x[2] - 1.0))
        return worst
    without, with_visual = run(False), run(True)
    assert with_visual < 0.05
    assert without > 3 * with_visual


def test_plain_walls_measured_on_the_floor_tiles(corridor):
    # floor 1's north ring corridor (x = 62.6): the walls are plain near the laser's plane, the
    # corners are on the floor tiles and the posters; with the mirror beams' floor and ceiling
    # distances they get depth, without them (wall band only) almost none do (a flight drifted
    # 0.8 m here and hit the wall before the floor was used)
    def pose(t):
        return np.array([62.65, 5.0 + 1.0 * t, -4.9]), euler_to_rot(0.0, -0.02, math.pi / 2)
    times = np.arange(0.0, 1.05, 0.1)
    res = fly(Rig(corridor, pose), VisualVelocity(VisualVelocityConfig(frame_stride=1)), times)
    assert len(res) == 10
    err = np.array([m.velocity_m_s - vt for m, vt in res])
    assert np.sqrt(np.mean(err[:, 0] ** 2)) < 0.03 and abs(err[:, 0].mean()) < 0.015
    vv = VisualVelocity(VisualVelocityConfig(frame_stride=1))
    assert len(fly(Rig(corridor, pose), vv, times, mirrors=False)) <= 2
    assert vv.counts["few_depths"] >= 9


def test_delayed_velocity_measured_against_the_filters_velocity_then():
    # the laser odometry keeps its velocities of the last second; a measurement from 0.1 s ago is
    # compared with the velocity then (interpolated), the innovation applied now
    from companion.estimation.laser_odometry import LaserOdometry
    od = LaserOdometry(CompanionConfig().laser.head())
    od._v_hist = [(1.0, np.array([0.0, 0.0])), (1.1, np.array([1.0, 0.0]))]
    np.testing.assert_allclose(od._velocity_at(1.05, 1.2, np.array([2.0, 0.0])), [0.5, 0.0])
    np.testing.assert_allclose(od._velocity_at(1.15, 1.2, np.array([2.0, 0.0])), [1.5, 0.0])  # between the last scan and now
    np.testing.assert_allclose(od._velocity_at(0.5, 1.2, np.array([2.0, 0.0])), [0.0, 0.0])  # clamped
    np.testing.assert_allclose(od._velocity_at(1.3, 1.2, np.array([2.0, 0.0])), [2.0, 0.0])
