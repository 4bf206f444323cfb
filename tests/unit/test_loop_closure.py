"""Loop closure: on a drifting loop in a ray-cast 2-D world the closure is proposed, verified
(relative pose close to the truth) and the graph removes the drift; in a featureless corridor a
wrong graph pose is refused as ambiguous, while the same corridor with wall features closes."""

import numpy as np
import pytest

from companion.slam.loop_closure import LoopCloser, LoopClosureConfig, LoopClosureVerifier
from companion.slam.scan_to_map import Keyframe, ScanToMapConfig, ScanToMapSlam
from floorhop.geometry import se2_between, se2_compose

ANGLES = np.deg2rad(np.arange(-135.0, 135.0 + 1e-9, 0.5))
MAX_RANGE_M = 10.0


def boxes_to_segments(boxes):
    seg = []
    for x0, y0, x1, y1 in boxes:
        c = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        seg += [(*c[k], *c[(k + 1) % 4]) for k in range(4)]
    return np.array(seg, float)


def raycast(pose, segments):
    """End points (sensor frame, float32) of the beams that hit a segment within MAX_RANGE_M."""
    a = ANGLES + pose[2]
    d = np.stack([np.cos(a), np.sin(a)], 1)  # (B, 2)
    p, q = segments[:, :2], segments[:, 2:] - segments[:, :2]  # (S, 2)
    den = d[:, None, 0] * q[None, :, 1] - d[:, None, 1] * q[None, :, 0]
    w = p[None] - pose[None, None, :2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * q[None, :, 1] - w[..., 1] * q[None, :, 0]) / den
        u = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / den
    t = np.where((np.abs(den) > 1e-12) & (u >= 0) & (u <= 1) & (t > 0), t, np.inf)
    r = t.min(1)
    ok = r < MAX_RANGE_M
    return np.stack([r[ok] * np.cos(ANGLES[ok]), r[ok] * np.sin(ANGLES[ok])], 1).astype(np.float32)


def ring_world():
    outer = [(-0.2, -0.2, 0.0, 16.2), (16.0, -0.2, 16.2, 16.2), (-0.2, -0.2, 16.2, 0.0), (-0.2, 16.0, 16.2, 16.2)]
    inner = [(4.0, 4.0, 12.0, 12.0)]
    features = [(6.0, 0.0, 6.5, 0.6), (10.0, 0.0, 11.0, 0.4), (16.0 - 0.5, 7.0, 16.0, 7.8), (3.0, 16.0 - 0.7, 3.4, 16.0),
                (0.0, 9.0, 0.8, 9.3), (12.0, 6.0, 12.4, 6.3), (7.0, 12.0, 7.6, 12.5), (3.6, 8.0, 4.0, 9.0)]
    return boxes_to_segments(outer + inner + features)


def square_truth(step=0.5, laps=1.15):
    """Poses along the ring corridor's centre line (a 12 m square), counter-clockwise."""
    truth = [np.array([2.0, 2.0, 0.0])]
    n_side = int(round(12.0 / step))
    for k in range(int(4 * n_side * laps)):
        turn = np.pi / 2 if (k + 1) % n_side == 0 else 0.0
        truth.append(se2_compose(truth[-1], [step, 0.0, turn]))
    return truth


def drifting_keyframes(truth, segments, yaw_bias=0.0015, rng=None):
    cov = np.diag([0.02**2, 0.02**2, 0.002**2])
    kfs, pose = [], truth[0].copy()
    for k, tp in enumerate(truth):
        z = np.zeros(3)
        if k:
            z = se2_between(truth[k - 1], tp) + np.array([0.0, 0.0, yaw_bias]) + rng.normal(0, [0.005, 0.005, 0.0005])
            pose = se2_compose(pose, z)
        kfs.append(Keyframe(k, float(k), pose.copy(), raycast(tp, segments), z, cov if k else np.zeros((3, 3))))
    return kfs


@pytest.mark.parametrize("optimiser, share", [("isam2", 0.12), ("contraction", 0.25)])
def test_drifting_loop_is_closed(optimiser, share):
    """iSAM2 removes the drift (measured: 1.7 % and 7 % of it left at the start and at the end); the
    paper's contraction (approximate, O(loop)) a little less (2.4 %, 15 %)."""
    rng = np.random.default_rng(1)
    seg = ring_world()
    truth = square_truth()
    kfs = drifting_keyframes(truth, seg, rng=rng)
    slam = ScanToMapSlam(ScanToMapConfig())
    closer = LoopCloser(slam, LoopClosureConfig(), optimiser)
    open_loop = np.array([kf.pose_xy_theta for kf in kfs])  # dead reckoning: no closure
    accepted = []
    for kf in kfs:
        if kf.id:  # as a front end would: the new keyframe sits on the (corrected) previous one
            kf.pose_xy_theta = se2_compose(slam.keyframes[-1].pose_xy_theta, kf.from_previous_xy_theta)
        slam.keyframes.append(kf)
        accepted += closer.add_keyframes(slam)
    assert accepted, "no closure accepted"
    for lc in accepted:  # every accepted closure is right
        z_true = se2_between(truth[lc.i], truth[lc.j])
        assert np.hypot(*(lc.z_xy_theta[:2] - z_true[:2])) < 0.08
        assert abs(lc.z_xy_theta[2] - z_true[2]) < 0.02
        assert lc.cov.shape == (3, 3) and np.all(np.linalg.eigvalsh(lc.cov) > 0)
    for k in (96, len(truth) - 1):  # back at the start, and the end of the run
        drift = np.hypot(*(open_loop[k, :2] - truth[k][:2]))
        err = np.hypot(*(slam.keyframes[k].pose_xy_theta[:2] - truth[k][:2]))
        assert drift > 0.5  # the heading bias opened the loop
        assert err < share * drift  # the graph removed most of the drift


def corridor_keyframes(features):
    walls = [(-5.0, -1.2, 45.0, -1.0), (-5.0, 1.0, 45.0, 1.2)] + features
    seg = boxes_to_segments(walls)
    truth = [np.array([2.0 + 0.5 * k, 0.0, 0.0]) for k in range(61)]
    cov = np.diag([0.02**2, 0.02**2, 0.002**2])
    kfs = [Keyframe(k, float(k), p.copy(), raycast(p, seg), np.array([0.5, 0, 0]) if k else np.zeros(3), cov) for k, p in enumerate(truth)]
    # keyframe 60 is back at x = 12.0 (keyframe 20's place) but the graph believes x = 13.2
    kfs[60] = Keyframe(60, 60.0, np.array([13.2, 0.0, 0.0]), raycast(np.array([12.0, 0.0, 0.0]), seg), np.zeros(3), cov)
    return kfs


def _verifier(cfg=None):
    sc = ScanToMapConfig()
    return LoopClosureVerifier(cfg or LoopClosureConfig(), sc.matcher, ScanToMapSlam(sc).match_inputs, sc.resolution_m)


def test_featureless_corridor_is_rejected_as_ambiguous():
    kfs = corridor_keyframes([])
    v = _verifier()
    assert v.candidates(np.array([k.pose_xy_theta for k in kfs]), np.arange(61) * 8e-4, 60)  # it is proposed
    assert v.verify(kfs, 20, 60, sigma_m=0.3) is None
    # without the uniqueness and consistency tests the match passes, and it is a false closure
    loose = _verifier(LoopClosureConfig(max_second_ratio=1.0, max_correction_sigma_k=100.0))
    lc = loose.verify(kfs, 20, 60, sigma_m=0.3)
    assert lc is not None and lc.score > 0.8
    assert np.hypot(*lc.z_xy_theta[:2]) > 0.3  # the truth is (0, 0): slid along the corridor


def test_corridor_with_features_is_accepted():
    feats = [(9.0, 0.6, 9.4, 1.0), (13.5, -1.0, 14.3, -0.5), (15.5, 0.7, 15.8, 1.0)]
    kfs = corridor_keyframes(feats)
    lc = _verifier().verify(kfs, 20, 60, sigma_m=0.3)
    assert lc is not None
    z_true = np.zeros(3)  # keyframe 60 was really at keyframe 20's pose
    assert np.hypot(*(lc.z_xy_theta[:2] - z_true[:2])) < 0.05 and abs(lc.z_xy_theta[2]) < 0.01
    assert lc.correction_m == pytest.approx(1.2, abs=0.05)


def test_a_correction_beyond_the_drift_bound_is_refused():
    """The same true closure (a 1.2 m correction) against a front end that cannot have drifted
    that far: within 2 sigma + 0.3 m of the chain's sigma (0.3 m: 0.9 m) it is refused, and so
    is a heading correction over the heading bound."""
    feats = [(9.0, 0.6, 9.4, 1.0), (13.5, -1.0, 14.3, -0.5), (15.5, 0.7, 15.8, 1.0)]
    kfs = corridor_keyframes(feats)
    tight = LoopClosureConfig(max_correction_sigma_k=2.0, max_correction_base_m=0.3)
    assert _verifier(tight).verify(kfs, 20, 60, sigma_m=0.3) is None
    lc = _verifier(tight).verify(kfs, 20, 60, sigma_m=0.5)  # 1.3 m allowed
    assert lc is not None and lc.max_correction_m == pytest.approx(1.3) and abs(lc.correction_theta_rad) < 0.01
    # the graph's heading 3 deg off: the match turns it back by 3 deg
    kfs[60] = Keyframe(60, 60.0, np.array([13.2, 0.0, np.radians(3.0)]), kfs[60].points_xy_m, np.zeros(3), kfs[60].from_previous_cov)
    lc = _verifier(tight).verify(kfs, 20, 60, sigma_m=0.5)
    assert lc is not None and np.degrees(abs(lc.correction_theta_rad)) == pytest.approx(3.0, abs=0.5)
    bounded = tight.model_copy(update={"max_correction_theta_rad": np.radians(1.0)})
    assert _verifier(bounded).verify(kfs, 20, 60, sigma_m=0.5) is None


# ---- the rotation-and-translation branch and bound of the verification (multires_matcher) ------
def _local_cost_map(seg, poses, res=0.05):
    from companion.slam.cost_map import CostMap
    from companion.slam.occupancy_grid import OccupancyGrid

    g = OccupancyGrid(res)
    for p in poses:
        g.integrate_scan(p, raycast(p, seg))
    crop, origin = g.crop(np.array([-2.0, -2.0]), np.array([18.0, 18.0]))
    return CostMap.from_log_odds(crop, res, origin)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_multires_search_equals_the_exhaustive_search(seed):
    """Same best pose, same integer and normalised score as the correlative matcher's brute force
    (every rotation and translation of the window scored), including near the map's edge where
    points fall off it; with a lower bound, None exactly when the best is below it."""
    from companion.slam.correlative_matcher import CorrelativeMatcher, MatcherConfig
    from companion.slam.multires_matcher import MultiresSearch, search_result

    rng = np.random.default_rng(seed)
    seg = ring_world()
    truth = square_truth()
    cm = _local_cost_map(seg, truth[:30:3])
    m = CorrelativeMatcher(MatcherConfig(window_xy_m=0.5, window_theta_rad=0.15, free_weight=0.0, unknown_score=0.3))
    for _ in range(4):
        tp = truth[int(rng.integers(0, 30))]
        pts = raycast(tp, seg)[:: int(rng.integers(1, 4))]
        pred = tp + rng.normal(0, [0.3, 0.3, 0.06])
        ref = m.search_brute_force(cm, pts, pred)
        n_xy, d_theta, _ = m._window(cm, pts)
        ms = MultiresSearch(m, cm, n_xy)
        hit = ms.search(pts, pred, d_theta)
        assert (hit.k, hit.j, hit.i) == ref.index_kji and hit.score == ref.score
        sr = search_result(m, cm, hit, pts, pred, d_theta, n_xy)
        np.testing.assert_allclose(sr.pose_xy_theta, ref.pose_xy_theta, atol=1e-12)
        assert sr.score_norm == pytest.approx(ref.score_norm, abs=1e-12)
        assert ms.search(pts, pred, d_theta, lower_bound=ref.score + 1) is None
        again = ms.search(pts, pred, d_theta, lower_bound=ref.score)
        assert again is not None and (again.k, again.j, again.i) == ref.index_kji
    # prediction far off the map: most points never reach it (dropped from the integer score)
    pts = raycast(truth[0], seg)
    pred = np.array([-3.0, 1.0, 0.1])
    ref = m.search_brute_force(cm, pts, pred)
    n_xy, d_theta, _ = m._window(cm, pts)
    hit = MultiresSearch(m, cm, n_xy).search(pts, pred, d_theta)
    assert (hit.k, hit.j, hit.i) == ref.index_kji and hit.score == ref.score


def _backend_like_verifier(**kw):
    """The online backend's verifier (no free-space samples; all-points search input)."""
    from companion.slam.correlative_matcher import MatcherConfig, adaptive_voxel_filter

    def inputs(pts, pred, cm):
        return cm, adaptive_voxel_filter(np.asarray(pts, float), 150, 0.5), np.asarray(pts, float), None

    return LoopClosureVerifier(LoopClosureConfig(**kw), MatcherConfig(free_weight=0.0, refine_max_shift_m=0.3), inputs)


def _same_decision(kfs, old, new, sigma):
    fast = _backend_like_verifier(multires_search=True).verify(kfs, old, new, sigma)
    ref = _backend_like_verifier(multires_search=False).verify(kfs, old, new, sigma)
    assert (fast is None) == (ref is None), (old, new, fast, ref)
    if ref is not None:
        np.testing.assert_allclose(fast.z_xy_theta, ref.z_xy_theta, atol=1e-9)
        assert fast.score == pytest.approx(ref.score, abs=1e-12) and fast.overlap == pytest.approx(ref.overlap, abs=1e-12)
        np.testing.assert_allclose(fast.cov, ref.cov, rtol=1e-9, atol=1e-15)
    return fast, ref


def test_fast_verification_rejects_the_featureless_corridor_and_accepts_the_featured_one():
    """The thresholded multi-resolution search decides as the per-tile exhaustive search: the
    ambiguous corridor (a wrong match would slide along it) is refused by both, the corridor with
    features accepted by both at the same pose (the truth)."""
    fast, _ = _same_decision(corridor_keyframes([]), 20, 60, 0.3)
    assert fast is None
    feats = [(9.0, 0.6, 9.4, 1.0), (13.5, -1.0, 14.3, -0.5), (15.5, 0.7, 15.8, 1.0)]
    fast, _ = _same_decision(corridor_keyframes(feats), 20, 60, 0.3)
    assert fast is not None and np.hypot(*fast.z_xy_theta[:2]) < 0.05


def test_fast_verification_decides_as_the_exhaustive_one_on_true_and_wrong_candidates():
    """On the drifting ring: true candidates (same place) and wrong ones (a place 2-3 m away along
    the corridor, or across the block) get the same verdict and pose from both searches; the true
    ones are accepted, the wrong ones refused (a wrong match accepted would fail here)."""
    rng = np.random.default_rng(4)
    seg = ring_world()
    truth = square_truth()
    kfs = drifting_keyframes(truth, seg, rng=rng)
    n = len(truth)
    accepted = 0
    for new in (n - 8, n - 4, n - 1):
        old = new - 96  # one lap earlier: the same place
        fast, _ = _same_decision(kfs, old, new, 0.4)
        accepted += fast is not None
        for wrong in (old + 5, old + 24):  # 2.5 m along the corridor; round the corner
            kw = kfs[new]
            moved = Keyframe(kw.id, kw.t_s, kfs[wrong].pose_xy_theta.copy(), kw.points_xy_m, kw.from_previous_xy_theta,
                             kw.from_previous_cov)
            ks = list(kfs)
            ks[new] = moved  # the graph believes the new keyframe is at the wrong place
            f2, _ = _same_decision(ks, old, new, 0.4)
            if f2 is not None:  # accepted: then it must be the right relative pose, never a wrong one
                z_true = se2_between(truth[old], truth[new])
                assert np.hypot(*(f2.z_xy_theta[:2] - z_true[:2])) < 0.1
    assert accepted >= 2


def test_local_maps_from_the_raster_cache_equal_fresh_ray_tracing():
    """The cached per-keyframe rasters summed over the box give the same log-odds as ray-tracing
    the neighbours into a fresh grid; a keyframe that moved is traced again, one that did not is
    reused."""
    from companion.slam.occupancy_grid import OccupancyGrid
    from companion.slam.scan_raster import ScanRasterCache

    rng = np.random.default_rng(5)
    seg = ring_world()
    truth = square_truth()
    kfs = drifting_keyframes(truth, seg, rng=rng)
    cache = ScanRasterCache(0.05, 0.7, 0.4, max_keyframes=30)
    lo_xy, hi_xy = np.array([-1.013, -1.482]), np.array([9.021, 7.537])  # off the cell boundaries
    for ids in (range(0, 21), range(3, 24), range(3, 24)):
        g = OccupancyGrid(0.05, 0.7, 0.4)
        for k in ids:
            g.integrate_scan(kfs[k].pose_xy_theta, kfs[k].points_xy_m)
        ref, ref_origin = g.crop(lo_xy, hi_xy)
        got, origin = cache.crop([cache.get(k, kfs[k].pose_xy_theta, kfs[k].points_xy_m) for k in ids], lo_xy, hi_xy)
        np.testing.assert_allclose(origin, ref_origin, atol=1e-9)
        assert got.shape == ref.shape and np.array_equal(got, ref)
    assert cache.traced == 24 and cache.reused == 18 + 21
    kfs[10].pose_xy_theta = kfs[10].pose_xy_theta + np.array([0.2, 0.0, 0.01])  # a closure moved it
    cache.get(10, kfs[10].pose_xy_theta, kfs[10].points_xy_m)
    assert cache.traced == 25
    with pytest.raises(ValueError):
        ScanRasterCache(max_keyframes=0)


def test_verifier_with_and_without_the_raster_cache_agree():
    """The backend-like verifier with the cache and the multi-resolution search against the one
    without either (fresh local maps, per-tile exhaustive search): same verdict and pose on every
    candidate of the drifting ring's second lap."""
    rng = np.random.default_rng(6)
    seg = ring_world()
    truth = square_truth()
    kfs = drifting_keyframes(truth, seg, rng=rng)
    fast = _backend_like_verifier()
    ref = _backend_like_verifier(multires_search=False, raster_cache_keyframes=0)
    n_acc = 0
    for new in range(96, len(truth), 6):
        for old in (new - 96, new - 94):
            a, b = fast.verify(kfs, old, new, 0.4), ref.verify(kfs, old, new, 0.4)
            assert (a is None) == (b is None), (old, new)
            if a is not None:
                n_acc += 1
                np.testing.assert_allclose(a.z_xy_theta, b.z_xy_theta, atol=1e-9)
    assert n_acc >= 3 and fast.rasters.reused > 0
