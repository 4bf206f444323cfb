"""Loop-closure benchmarks: place recognition per keyframe (ORB + bag of words + inverted-index
voting) beside brute-force histogram comparison, and pose-graph updates at 2,000 nodes (iSAM2,
the paper's loop contraction, and batch Levenberg-Marquardt as the baseline).

    python -m tools.bench.bench_loop_closure                  # all
    python -m tools.bench.bench_loop_closure --verification   # verification and re-render only
"""

from __future__ import annotations

import math
import time

import gtsam
import numpy as np

from companion.slam.place_recognition import PlaceRecognitionConfig, PlaceRecognizer
from companion.slam.pose_graph import PoseGraph
from companion.slam.vocabulary_file import load_vocabulary
from floorhop.geometry import se2_between, se2_compose


def _ms(f, n=1):
    t = time.perf_counter()
    for _ in range(n):
        f()
    return (time.perf_counter() - t) / n * 1e3


def bench_place_recognition(n_keyframes=300):
    from autopilot_sim.sensors.camera import Camera
    from autopilot_sim.sensors.config import CameraConfig
    from autopilot_sim.world.building_file import load_building
    from autopilot_sim.world.raycast import Raycaster
    from autopilot_sim.world.textures import texture_intensity
    from tools.vocabulary_build import random_views

    b = load_building("two_floor_loops")
    caster = Raycaster(b)
    cam = Camera(CameraConfig(), caster, texture_intensity, np.random.default_rng(1))
    views = random_views(b, caster, 40, np.random.default_rng(2))
    images = [cam.render(0.1 * k, p, R) for k, (p, R) in enumerate(views)]
    pr = PlaceRecognizer(load_vocabulary(), PlaceRecognitionConfig())
    bows = [pr.bow(im) for im in images]
    # fill the database to n_keyframes with the real histograms (repeated, as a long flight revisits)
    for k in range(n_keyframes):
        pr.add(k, 0, bows[k % len(bows)])
    orb, quant, vote = [], [], []
    for im in images:
        t0 = time.perf_counter()
        d = pr.describe(im)
        t1 = time.perf_counter()
        h = pr.vocab.bow(d)
        t2 = time.perf_counter()
        pr.query(h, 0)
        t3 = time.perf_counter()
        orb.append(t1 - t0)
        quant.append(t2 - t1)
        vote.append(t3 - t2)
    H = np.array([bows[k % len(bows)] for k in range(n_keyframes)])
    brute = _ms(lambda: np.argsort(-(H @ bows[0])), 50)
    total = np.median(np.array(orb) + np.array(quant) + np.array(vote)) * 1e3
    print(f"place recognition per keyframe ({n_keyframes} keyframes in the database): "
          f"ORB {np.median(orb) * 1e3:.2f} ms + BoW {np.median(quant) * 1e3:.2f} ms + voting {np.median(vote) * 1e3:.2f} ms "
          f"= {total:.2f} ms median (target <= 15 ms)")
    print(f"  baseline: brute-force cosine against every keyframe histogram {brute:.2f} ms (voting alone above)")


def chain_with_loops(n=2000, loop_every=40, rng=None):
    truth = [np.zeros(3)]
    for k in range(1, n):
        turn = 0.3 * np.sin(k / 50.0)
        truth.append(se2_compose(truth[-1], [0.5, 0.0, turn * 0.1]))
    odo = [se2_between(a, b) + rng.normal(0, [0.01, 0.01, 0.002]) for a, b in zip(truth[:-1], truth[1:])]
    loops = [(k - loop_every * 3, k) for k in range(loop_every * 3, n, loop_every)]
    return truth, odo, loops


def bench_pose_graph(n=2000):
    rng = np.random.default_rng(0)
    truth, odo, loops = chain_with_loops(n, rng=rng)
    cov = np.diag([0.01**2, 0.01**2, 0.002**2])
    lcov = np.diag([0.02**2, 0.02**2, 0.005**2])
    loop_at = {j: i for i, j in loops}
    for optimiser in ("isam2", "contraction"):
        g = PoseGraph(optimiser)
        g.add_node(0, truth[0])
        g.update()
        t_odo, t_loop = [], []
        for k in range(1, n):
            t = time.perf_counter()
            g.extend_with_odometry(k, odo[k - 1], cov)
            is_loop = k in loop_at
            if is_loop:
                i = loop_at[k]
                g.add_loop(i, k, se2_between(truth[i], truth[k]), lcov)
            g.update()
            (t_loop if is_loop else t_odo).append(time.perf_counter() - t)
        # accuracy of what the closures constrain: relative poses over the closure span
        rel = [np.linalg.norm(se2_between(g.poses[i], g.poses[j])[:2] - se2_between(truth[i], truth[j])[:2]) for i, j in loops]
        last = [x for x in t_loop[-10:]]
        print(f"pose graph {optimiser:11s} at {n} nodes: odometry step {np.median(t_odo[-200:]) * 1e3:.3f} ms, "
              f"step with a closure {np.median(last) * 1e3:.2f} ms (median of the last 10 of {len(t_loop)}), "
              f"closure-span error {np.mean(rel) * 100:.1f} cm")
    # baseline: batch Levenberg-Marquardt on the whole graph at the end
    graph = gtsam.NonlinearFactorGraph()
    vals = gtsam.Values()
    graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(0, 0, 0), gtsam.noiseModel.Diagonal.Sigmas(np.array([1e-3, 1e-3, 1e-4]))))
    p = np.zeros(3)
    vals.insert(0, gtsam.Pose2(*p))
    for k in range(1, n):
        graph.add(gtsam.BetweenFactorPose2(k - 1, k, gtsam.Pose2(*odo[k - 1]), gtsam.noiseModel.Gaussian.Covariance(cov)))
        p = se2_compose(p, odo[k - 1])
        vals.insert(k, gtsam.Pose2(*p))
    for i, j in loops:
        graph.add(gtsam.BetweenFactorPose2(i, j, gtsam.Pose2(*se2_between(truth[i], truth[j])), gtsam.noiseModel.Gaussian.Covariance(lcov)))
    t = _ms(lambda: gtsam.LevenbergMarquardtOptimizer(graph, vals).optimize(), 3)
    print(f"  baseline: batch Levenberg-Marquardt over all {n} nodes and {len(loops)} closures: {t:.1f} ms per optimisation")




# ---- verification and re-render (issue 6: cheap enough for a whole flight) ------------------------
def _ring(n_blocks=3, size_m=14.0):
    """Segments of a corridor ring round ``n_blocks`` blocks with wall features (boxes)."""
    rng = np.random.default_rng(3)
    boxes = [(-0.2, -0.2, n_blocks * size_m + 0.2, 0.0), (-0.2, size_m, n_blocks * size_m + 0.2, size_m + 0.2),
             (-0.2, -0.2, 0.0, size_m + 0.2), (n_blocks * size_m, -0.2, n_blocks * size_m + 0.2, size_m + 0.2)]
    for b in range(n_blocks):
        boxes.append((b * size_m + 3.0, 3.0, (b + 1) * size_m - 3.0, size_m - 3.0))
    for _ in range(40):
        x, y = rng.uniform(0.5, n_blocks * size_m - 0.5), rng.choice([0.0, size_m - 0.4, 3.0 - 0.4, size_m - 3.0])
        boxes.append((x, y, x + rng.uniform(0.2, 0.8), y + 0.4))
    seg = []
    for x0, y0, x1, y1 in boxes:
        c = [(x0, y0), (x1, y0), (x1, y1), (x0, y1)]
        seg += [(*c[k], *c[(k + 1) % 4]) for k in range(4)]
    return np.array(seg, float)


def _scan(pose, seg, max_range_m=30.0):
    ang = np.deg2rad(np.arange(-135.0, 135.0, 0.25))
    a = ang + pose[2]
    d = np.stack([np.cos(a), np.sin(a)], 1)
    p, q = seg[:, :2], seg[:, 2:] - seg[:, :2]
    den = d[:, None, 0] * q[None, :, 1] - d[:, None, 1] * q[None, :, 0]
    w = p[None] - pose[None, None, :2]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (w[..., 0] * q[None, :, 1] - w[..., 1] * q[None, :, 0]) / den
        u = (w[..., 0] * d[:, None, 1] - w[..., 1] * d[:, None, 0]) / den
    r = np.where((np.abs(den) > 1e-12) & (u >= 0) & (u <= 1) & (t > 0), t, np.inf).min(1)
    ok = r < max_range_m
    pts = np.stack([r[ok] * np.cos(ang[ok]), r[ok] * np.sin(ang[ok])], 1)
    from companion.slam.correlative_matcher import voxel_filter
    return voxel_filter(pts, 0.025).astype(float)


def bench_verification(n_candidates=40):
    """Per verification: the backend's verifier with the multi-resolution search and the raster
    cache against the reference (fresh local map per candidate, per-tile exhaustive search), on a
    drifting lap round a 3-block ring (30 m beams, keyframes every 0.5 m); the decisions must agree.
    Re-render: full against incremental after a small correction."""
    from companion.slam.loop_closure_backend import GraphKeyframe, LoopClosureBackend, OnlineLoopClosureConfig
    from companion.slam.multilayer_map import MultiLayerMap
    from companion.slam.online_slam import SlamConfig

    rng = np.random.default_rng(7)
    seg = _ring()
    # the centre line of the ring corridor, counter-clockwise, 0.5 m steps, two laps
    L, H = 3 * 14.0 - 3.0, 14.0 - 3.0
    corners = [(1.5, 1.5), (1.5 + L, 1.5), (1.5 + L, 1.5 + H - 0.0), (1.5, 1.5 + H)]
    truth = []
    for lap in range(2):
        for a, b in zip(corners, corners[1:] + corners[:1]):
            a, b = np.array(a), np.array(b)
            n = int(np.hypot(*(b - a)) / 0.5)
            th = math.atan2(*(b - a)[::-1])
            truth += [np.array([*(a + (b - a) * k / n), th]) for k in range(n)]
    sc = SlamConfig(max_range_m=30.0)
    kfs, pose = [], truth[0].copy()
    for k, tp in enumerate(truth):
        if k:
            pose = se2_compose(pose, se2_between(truth[k - 1], tp) + np.array([0.0, 0.0, 0.002]) + rng.normal(0, [0.005, 0.005, 5e-4]))
        kfs.append(GraphKeyframe(k, float(k), 0, pose.copy(), _scan(tp, seg), True))
    lap = len(truth) // 2
    # as in flight: a candidate at every new keyframe of the second lap (the neighbours' rasters are reused)
    cands = [(new - lap + int(rng.integers(-3, 4)), new) for new in range(lap + 10, len(truth))][:n_candidates]

    def verifier(**kw):
        cfg = OnlineLoopClosureConfig()
        cfg = cfg.model_copy(update={"verify": cfg.verify.model_copy(update=kw)})
        return LoopClosureBackend(cfg, sc, MultiLayerMap().new_grid).verifier

    out = {}
    for name, v in (("reference (fresh local map, per-tile exhaustive)", verifier(multires_search=False, raster_cache_keyframes=0)),
                    ("fast (raster cache + multi-resolution, thresholds)", verifier())):
        ts, acc = [], []
        for old, new in cands:
            t = time.perf_counter()
            lc = v.verify(kfs, old, new, 0.5)
            ts.append(time.perf_counter() - t)
            acc.append(None if lc is None else lc.z_xy_theta)
        out[name] = (np.array(ts) * 1e3, acc)
    (n0, (t0, a0)), (n1, (t1, a1)) = out.items()
    same = all((x is None) == (y is None) and (x is None or np.allclose(x, y, atol=1e-9)) for x, y in zip(a0, a1))
    print(f"verification per candidate ({len(cands)} candidates, {sum(x is not None for x in a1)} accepted): "
          f"fast {np.median(t1):.0f} ms median ({t1.mean():.0f} mean); same decisions and poses as the baseline: {same}")
    print(f"  baseline: {n0} {np.median(t0):.0f} ms median ({t0.mean():.0f} mean)")
    # re-render: a closure's small correction moves the last 20 keyframes
    for inc in (False, True):
        cfg = OnlineLoopClosureConfig(rerender_incremental=inc)
        be = LoopClosureBackend(cfg, sc, MultiLayerMap().new_grid)
        be.nodes = [GraphKeyframe(k.id, k.t_s, 0, k.pose_xy_theta.copy(), k.points_xy_m, True) for k in kfs[:lap]]
        be.render(0)
        for n in be.nodes[-20:]:
            n.pose_xy_theta = n.pose_xy_theta + np.array([0.05, -0.03, 0.002])
        t = time.perf_counter()
        be.render(0)
        print(f"  re-render of {lap} keyframes after a correction moving the last 20: "
              f"{'incremental' if inc else 'full (baseline)'} {1e3 * (time.perf_counter() - t):.0f} ms")


if __name__ == "__main__":
    import sys

    if "--verification" not in sys.argv[1:]:
        bench_place_recognition()
        bench_pose_graph()
    bench_verification()
