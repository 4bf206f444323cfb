"""``slam.cov_inflation`` (the seed-3 fix of ``companion/slam/online_slam.py``): ten SLAM corrections a
second against the same map cells are not independent, so the hessian covariance of each
correction is multiplied by ``cov_inflation`` (default 100) before the floor is added.

GIVEN a room mapped from scans at known poses (exact ray casts, :mod:`tests.support.scans2d`) and
one scan with an offset EKF 1 prediction, the same input for every inflation
THEN the :class:`companion.pipeline.Correction` that :meth:`OnlineSlam.on_scan` hands to EKF 1 has
     the same pose, and its covariance less the floor (``cov_floor_m``, ``cov_floor_deg``) grows
     in proportion to ``cov_inflation`` (the weak prior of :func:`alignment_covariance` is
     negligible against the room's information); the default is 100; and EKF 1's posterior
     (:func:`fused_pose`) moves less towards the match the larger the inflation.
"""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from companion.slam.online_slam import OnlineSlam, SlamConfig, fused_pose
from tests.support.scans2d import room_with_features, scan_points

MAP_POSES = [(4.0, 3.0, 0.0), (5.0, 3.5, 0.5), (6.0, 2.5, -0.4), (3.0, 4.5, 1.0)]
TRUTH = np.array([4.6, 3.2, 0.2])
PRED = TRUTH + [0.06, -0.04, 0.01]  # EKF 1's prediction, off by a few cm and half a degree
PRED_COV = np.diag([0.1 ** 2, 0.1 ** 2, math.radians(2.0) ** 2])


def correction(cfg: SlamConfig):
    """The one correction of an update at TRUTH predicted at PRED, on a room mapped at MAP_POSES."""
    rng = np.random.default_rng(7)  # the same scans for every configuration
    segs = room_with_features()
    slam = OnlineSlam(cfg)
    for pose in MAP_POSES:
        slam.map.current.grid.integrate_scan(np.array(pose), scan_points(segs, pose, sigma=0.01, rng=rng))
    step = SimpleNamespace(ok=True, t_s=1.0, points_xy_m=scan_points(segs, TRUTH, sigma=0.015, rng=rng))
    est = SimpleNamespace(pose_xy_psi=PRED.copy(), velocity_ned_m_s=np.zeros(3), pose_cov_xy_psi=PRED_COV, rpy_rad=np.zeros(3))
    out = slam.on_scan(step, est, 0)
    assert len(out) == 1 and slam.counts["corrections"] == 1
    return out[0]


def floor_cov(cfg: SlamConfig) -> np.ndarray:
    return np.diag([cfg.cov_floor_m ** 2, cfg.cov_floor_m ** 2, math.radians(cfg.cov_floor_deg) ** 2])


def test_the_correction_covariance_scales_with_cov_inflation():
    assert SlamConfig().cov_inflation == 100.0 and SlamConfig().cov_model == "hessian"
    base_cfg = SlamConfig(cov_inflation=1.0, update_every=1)
    base = correction(base_cfg)
    assert np.allclose(base.pose[:2], TRUTH[:2], atol=0.02)  # a good match, so the covariance is the hessian's
    info_cov = base.covariance - floor_cov(base_cfg)
    assert np.all(np.linalg.eigvalsh(info_cov) > 0)
    for inflation in (10.0, 100.0, 1000.0):
        cfg = SlamConfig(cov_inflation=inflation, update_every=1)
        c = correction(cfg)
        np.testing.assert_array_equal(c.pose, base.pose)  # only the covariance depends on it
        scale = inflation * float(np.max(np.diag(info_cov)))
        np.testing.assert_allclose(c.covariance - floor_cov(cfg), inflation * info_cov, rtol=0.01, atol=0.01 * scale)
    default = correction(SlamConfig(update_every=1))
    np.testing.assert_allclose(default.covariance, correction(SlamConfig(cov_inflation=100.0, update_every=1)).covariance)
    # at the default the inflated part, not the floor, dominates along x: 100 x the hessian's variance
    assert default.covariance[0, 0] == pytest.approx(100.0 * info_cov[0, 0] + base_cfg.cov_floor_m ** 2, rel=0.01)
    assert 100.0 * info_cov[0, 0] > base_cfg.cov_floor_m ** 2


def test_ekf1_moves_less_towards_the_match_the_larger_the_inflation():
    pulled = []
    for inflation in (1.0, 100.0, 10000.0):
        c = correction(SlamConfig(cov_inflation=inflation, update_every=1))
        post = fused_pose(PRED, PRED_COV, c.pose, c.covariance)
        pulled.append(np.linalg.norm(post[:2] - PRED[:2]) / np.linalg.norm(c.pose[:2] - PRED[:2]))
    assert pulled[0] > 0.95 and pulled[0] > pulled[1] > pulled[2]
    assert pulled[2] < 0.9
