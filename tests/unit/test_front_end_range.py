"""Far-range matching in a long corridor (issues #6/#7): along a 2.4 m corridor the side walls
say nothing about the along-corridor position; the end wall 20 m ahead does. With the default
``slam.max_range_m`` the scan-to-map correction must recover an along-corridor offset of the
prediction from that end wall; cut at 12 m (the old default) it cannot, and EKF 1's posterior
(:func:`fused_pose`) stays at the prediction. Scans are exact ray casts
(:mod:`tests.support.scans2d`) with 1.5 cm range noise; the map is built from scans at the true
poses. Also: the optional integration gate on EKF 1's posterior std (``integrate_max_std_m``,
``integrate_gap_m``), and the cost map, which is the strip the scan reaches, not the square of
``max_range_m``."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from companion.slam.online_slam import OnlineSlam, SlamConfig, fused_pose
from tests.support.scans2d import scan_points

HALF_W = 1.2
END_X = 25.0  # the end wall ahead; the corridor's other end (x = -40) is out of the laser's 30 m


def _corridor():
    return np.array([((-40.0, -HALF_W), (END_X, -HALF_W)), ((-40.0, HALF_W), (END_X, HALF_W)),
                     ((END_X, -HALF_W), (END_X, HALF_W))], float)


def _slam(cfg: SlamConfig, rng) -> OnlineSlam:
    """A SLAM hook whose floor-0 layer holds scans integrated at the true poses x = 0 .. 6 m."""
    slam = OnlineSlam(cfg)
    segs = _corridor()
    for x in np.arange(0.0, 6.01, 0.25):
        pose = np.array([x, 0.0, 0.0])
        pts = scan_points(segs, pose, sigma=0.015, rng=rng)
        r = np.hypot(pts[:, 0], pts[:, 1])
        slam.map.current.grid.integrate_scan(pose, pts[r <= 30.0])
    return slam


def _correct(slam: OnlineSlam, truth, offset, rng):
    """One update at ``truth`` with the EKF 1 prediction ``truth + offset`` (0.3 m std along
    the corridor, the odometry's); returns (correction or None, posterior pose)."""
    segs = _corridor()
    pts = scan_points(segs, truth, sigma=0.015, rng=rng)
    pred = np.asarray(truth, float) + offset
    P = np.diag([0.3 ** 2, 0.05 ** 2, math.radians(1.0) ** 2])
    step = SimpleNamespace(ok=True, t_s=10.0, points_xy_m=pts)
    est = SimpleNamespace(pose_xy_psi=pred, velocity_ned_m_s=np.zeros(3), pose_cov_xy_psi=P, rpy_rad=np.zeros(3))
    out = slam.on_scan(step, est, 0)
    if not out:
        return None, pred
    c = out[0]
    return c, fused_pose(pred, P, c.pose, c.covariance)


@pytest.mark.parametrize("along", [0.2, -0.15])
def test_default_range_recovers_the_along_corridor_offset_from_the_end_wall(along):
    rng = np.random.default_rng(3)
    cfg = SlamConfig()
    assert cfg.max_range_m >= 20.0  # the end wall must be in matching range
    slam = _slam(cfg, rng)
    truth = np.array([5.0, 0.05, 0.01])  # the end wall 20 m ahead
    c, post = _correct(slam, truth, np.array([along, 0.03, 0.0]), rng)
    assert c is not None
    assert abs(c.pose[0] - truth[0]) < 0.03
    assert math.sqrt(c.covariance[0, 0]) < 0.15  # the correction knows it observed x
    assert abs(post[0] - truth[0]) < 0.05
    assert abs(post[1] - truth[1]) < 0.02


def test_cut_at_twelve_metres_the_corridor_is_blind_along_itself():
    rng = np.random.default_rng(3)
    slam = _slam(SlamConfig(max_range_m=12.0), rng)
    truth = np.array([5.0, 0.05, 0.01])
    c, post = _correct(slam, truth, np.array([0.2, 0.03, 0.0]), rng)
    # no along-corridor information: the posterior stays (nearly) at the prediction, 0.2 m off
    assert abs(post[0] - truth[0]) > 0.15
    if c is not None:
        assert math.sqrt(c.covariance[0, 0]) > 0.3


def _update(slam, truth, P, rng, t_s):
    pts = scan_points(_corridor(), truth, sigma=0.015, rng=rng)
    step = SimpleNamespace(ok=True, t_s=t_s, points_xy_m=pts)
    est = SimpleNamespace(pose_xy_psi=np.asarray(truth, float), velocity_ned_m_s=np.zeros(3), pose_cov_xy_psi=P,
                          rpy_rad=np.zeros(3))
    slam.on_scan(step, est, 0)
    return slam.updates[-1]


def test_an_uncertain_pose_writes_no_map_until_the_gap():
    rng = np.random.default_rng(5)
    cfg = SlamConfig(update_every=1, integrate_max_std_m=0.015)
    slam = _slam(cfg, rng)
    sure = np.diag([0.005 ** 2, 0.005 ** 2, math.radians(0.2) ** 2])
    unsure = np.diag([0.3 ** 2, 0.3 ** 2, math.radians(1.0) ** 2])
    assert _update(slam, [2.0, 0.0, 0.0], sure, rng, 1.0).integrated
    # 0.3 m prior std: after the correction (about 4 cm along the corridor) still above 1.5 cm
    u = _update(slam, [2.3, 0.0, 0.0], unsure, rng, 1.1)
    assert u.matched and not u.integrated
    assert slam.counts["uncertain"] == 1
    # the map must grow: integrate_gap_m from the last integrated pose, it integrates anyway
    assert _update(slam, [2.0 + cfg.integrate_gap_m + 0.1, 0.0, 0.0], unsure, rng, 1.2).integrated
    # off: the old behaviour
    slam0 = _slam(SlamConfig(update_every=1, integrate_max_std_m=0.0), np.random.default_rng(5))
    assert _update(slam0, [2.0, 0.0, 0.0], sure, rng, 1.0).integrated
    assert _update(slam0, [2.3, 0.0, 0.0], unsure, rng, 1.1).integrated


def test_the_cost_map_is_the_strip_the_scan_reaches_not_the_range_square():
    rng = np.random.default_rng(7)
    slam = _slam(SlamConfig(update_every=1), rng)
    truth = np.array([3.0, 0.0, 0.02])
    _update(slam, truth, np.diag([0.005 ** 2, 0.005 ** 2, 1e-4]), rng, 1.0)
    pts = scan_points(_corridor(), truth)
    c, s = math.cos(truth[2]), math.sin(truth[2])
    w = pts @ np.array([[c, s], [-s, c]]) + truth[:2]
    n = slam.counts["cost_maps"]
    cm = slam.cost_map(1.0, slam.map.current, truth[:2], w)
    assert slam.counts["cost_maps"] == n  # the same scan: the cached one
    lo, hi = cm.origin_xy_m, cm.origin_xy_m + np.array(cm.shape[::-1]) * cm.resolution_m
    grid = slam.map.current.grid
    g_lo, g_hi = grid.origin_xy_m, grid.origin_xy_m + np.array(grid.shape[::-1]) * grid.resolution_m
    # every end point (within the grid) lies on the cost map, the window and margin around it too
    pad = slam.cfg.window_xy_m + slam.cfg.map_margin_m
    assert np.all(w.min(0) - pad >= np.minimum(lo, g_lo + pad) - 1e-6)
    assert np.all(np.minimum(w.max(0) + pad, g_hi) <= hi + 1e-6)
    # a strip: far less than the square of side 2 (max_range + window + margin + refresh)
    side = 2 * (slam.cfg.max_range_m + pad + slam.cfg.cost_map_refresh_m)
    assert cm.shape[0] * cm.shape[1] * cm.resolution_m ** 2 < 0.25 * side * side
    # the box's height is the corridor's, not the range's
    assert hi[1] - lo[1] < 2 * HALF_W + 2 * (pad + slam.cfg.cost_map_refresh_m) + 0.2
