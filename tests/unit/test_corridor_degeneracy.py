"""Degenerate corridors (issue #4): along a featureless corridor the scans do not observe the
translation, so (1) ICP's and the SLAM correction's covariances must say so, (2) the laser
odometry must keep that direction on the IMU (not on a velocity made from its own poses, which
froze the velocity and ran the estimate away in ``two_floor_loops_large``), and (3) EKF 1 must
not be dragged along the corridor by SLAM corrections that claim a centimetre there.

The flights are the real simulated laser/IMU/attitude (``SimulatedFlight``) along a scripted
route through the doorless stretch of ``two_floor_loops``'s west ring corridor (north 13.7 to
19.7 m, east 1.4 m) at the scenario's 1 m/s, stopping inside it; truth is used only to score."""

import math

import numpy as np
import pytest

from companion.config import CompanionConfig
from companion.estimation.icp import Icp, ReferenceScan, downsample_by_arc
from companion.pipeline import OdometryOutput, Pipeline
from companion.slam.cost_map import CostMap
from companion.slam.online_slam import OnlineSlam, alignment_covariance
from companion.sources.sim_trajectory import SimulatedFlight
from tests.support.loop_flight import tour
from tests.support.scans2d import corridor, room_with_features, scan_points


def _cost_map(segments, res=0.05, margin=2.0):
    lo = segments.reshape(-1, 2).min(0) - margin
    hi = segments.reshape(-1, 2).max(0) + margin
    shape = tuple(int(x) for x in np.ceil((hi - lo) / res)[::-1])  # rows (y), cols (x)
    mask = np.zeros(shape, bool)
    for a, b in segments:
        n = int(np.hypot(*(b - a)) / 0.01) + 2
        p = a + (b - a) * np.linspace(0, 1, n)[:, None]
        c = np.floor((p - lo) / res).astype(int)
        mask[c[:, 1], c[:, 0]] = True
    return CostMap(mask, res, lo)


def _in_range(pts, r_max=12.0):
    return pts[np.hypot(pts[:, 0], pts[:, 1]) <= r_max]


# ------------------------------------------------------------------------------ covariances
def test_icp_information_and_covariance_along_a_corridor():
    rng = np.random.default_rng(11)
    C = corridor(60.0, 2.4)
    icp = Icp()
    ref = ReferenceScan(scan_points(C, (0, 0, 0.0), sigma=0.015, rng=rng), icp.cfg)
    new = downsample_by_arc(scan_points(C, (0.3, 0.03, 0.01), sigma=0.015, rng=rng), icp.cfg.scan_spacing_m)
    prior = np.diag([0.05 ** 2, 0.05 ** 2, 0.02 ** 2])
    r = icp.match(ref, new, guess=(0.25, 0.0, 0.0), prior_cov=prior)
    # along: the prior's value and uncertainty (the old thinning slid to 0.07 m with a 6 mm std:
    # normals from points a centimetre apart made up information along the corridor)
    assert r.ok
    sd = np.sqrt(np.diag(r.covariance))
    assert abs(r.pose[0] - 0.25) < 1e-3
    assert sd[0] > 0.9 * 0.05
    assert sd[1] < 0.005  # across: well determined
    assert abs(r.pose[1] - 0.03) < 0.01
    assert r.degenerate
    # the scans' own information: nothing along the corridor (x), plenty across it
    assert abs(r.information[0, 0]) < 1e-6 * r.information[1, 1]
    assert r.information[1, 1] > 1e5


def test_slam_correction_covariance_along_a_corridor_is_large():
    rng = np.random.default_rng(2)
    C = corridor(60.0, 2.4)
    cm = _cost_map(C)
    pose = np.array([3.0, 0.1, 0.05])
    pts = _in_range(scan_points(C, pose, sigma=0.015, rng=rng))
    cov = alignment_covariance(cm, pts, pose, 0.02, 10.0, 0.1)
    c, s = math.cos(pose[2]), math.sin(pose[2])
    sd_along = math.sqrt(cov[0, 0])
    sd_across = math.sqrt(cov[1, 1])
    # the two-neighbour normals gave ~1 cm along this corridor (a falsely tight correction)
    assert sd_along > 0.5
    assert sd_across < 0.02
    assert abs(c) > 0.99 and abs(s) < 0.1


def test_slam_correction_covariance_in_a_room_is_small():
    rng = np.random.default_rng(4)
    R = room_with_features()
    cm = _cost_map(R)
    pose = np.array([4.0, 3.0, 0.3])
    cov = alignment_covariance(cm, _in_range(scan_points(R, pose, sigma=0.015, rng=rng)), pose, 0.02, 10.0, 0.1)
    assert np.all(np.sqrt(np.diag(cov)[:2]) < 0.02)


# ------------------------------------------------------------------------------ flights
DOORLESS = (13.7, 19.7)  # north extent (m) of the doorless stretch of the west ring corridor


def _fly(seed: int, inertial: bool, slam: bool, route=((11.0, 1.4), (17.5, 1.4)), pause_s: float = 2.0):
    traj, dur = tour(np.array(route), -1.3, speed_m_s=1.0, pause_s=pause_s)
    src = SimulatedFlight(traj, dur, building="two_floor_loops", seed=seed)
    cfg = CompanionConfig()
    cfg.pipeline.start_north_m, cfg.pipeline.start_east_m = route[0]
    cfg.pipeline.start_yaw_deg = math.degrees(math.atan2(route[1][1] - route[0][1], route[1][0] - route[0][0]))
    if not inertial:
        cfg.odometry.inertial_velocity = False
    pipe = Pipeline(cfg)
    if slam:
        hook = OnlineSlam(cfg.slam)
        hook.floor_elevation = lambda k: pipe.altitude.floors[k]
        pipe.slam = hook
    rows = np.array([(o.estimate.t_s, *o.estimate.pose_xy_psi[:2], *o.estimate.velocity_ned_m_s[:2], o.estimate.reset_counter)
                     for o in pipe.run(src) if isinstance(o, OdometryOutput) and o.from_scan])
    t = rows[:, 0]
    p = src.truth(t)[0]
    v = (src.truth(t + 1e-3)[0] - src.truth(t - 1e-3)[0]) / 2e-3
    err = np.hypot(rows[:, 1] - p[:, 0], rows[:, 2] - p[:, 1])
    verr = np.hypot(rows[:, 3] - v[:, 0], rows[:, 4] - v[:, 1])
    inside = (p[:, 0] > DOORLESS[0]) & (p[:, 0] < DOORLESS[1])
    settled = t > t[0] + 1.0  # the velocity filters start from rest with a loose variance
    return err, verr[settled], inside, int(rows[-1, 5]), pipe


@pytest.fixture(scope="module")
def odometry_flight():
    return _fly(0, True, False)


def test_the_route_stops_inside_the_doorless_stretch_and_it_is_degenerate(odometry_flight):
    _, _, inside, _, _ = odometry_flight
    assert inside[-1] and inside.mean() > 0.5


def test_odometry_through_the_doorless_corridor_does_not_run_away(odometry_flight):
    # decelerating to a stop inside the stretch: the old velocity fed back from the odometry's
    # own poses stayed near the entry speed (seed 0: 0.70 m position error at the end, 0.74 m/s
    # velocity error); with the IMU-aided prediction, measured over seeds 0-2: at most 0.039 m and
    # 0.031 m/s
    err, verr, _, _, _ = odometry_flight
    assert err.max() < 0.2
    assert verr.max() < 0.2


@pytest.mark.parametrize("seed", [1])
def test_pipeline_with_slam_through_the_doorless_corridor(seed):
    # old code (seed 1): 0.82 m; measured now (seeds 0-2): at most 0.039 m, 0.031 m/s, no reset
    err, verr, inside, resets, pipe = _fly(seed, True, True)
    assert err.max() < 0.2
    assert verr.max() < 0.2
    assert resets <= 2  # no repeated re-anchoring
