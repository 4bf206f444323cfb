"""Online loop closure (companion/slam/online_loop_closure.py) on the REAL simulated laser, IMU,
barometer, attitude and camera in ``two_floor_loops``, through the offline companion pipeline.

- A loop through the room of block SW (west corridor, room, south corridor, back: 45 m) with
  drift injected into the laser odometry (0.25 deg/s yaw bias, 2 % scale) and the front end's
  scan-to-map corrections off (``slam.min_score: 1``, ``slam.integrate_matched_only: false``:
  the map is built at the drifting prediction), so that only loop closure can remove the drift:
  the closure is found (place recognition on the camera images), verified, the graph optimised,
  the layer re-rendered, EKF 1 re-anchored in steps no larger than the configured jump
  (``reset_counter`` bumped), and the final error drops.
- The same keyframes replayed into the paper's loop contraction.
- The north ring corridor of floor 0, whose walls repeat one poster along its whole length, flown
  once with place recognition made eager: look-alike places are proposed and verified, none is
  accepted.

The truth is used only to EVALUATE (and to decide in the test which closures are false)."""

import math
import time

import numpy as np
import pytest

from autopilot_sim.world.building_file import load_building
from companion.config import CompanionConfig
from companion.estimation.pose_ekf import PoseEkf, PoseEkfConfig
from companion.pipeline import OdometryOutput, Pipeline
from companion.slam.loop_closure_io import build_slam_hook
from companion.slam.online_loop_closure import LoopClosingSlam, LoopClosureBackend, OnlineLoopClosureConfig
from companion.slam.online_slam import OnlineSlam, SlamConfig
from companion.sources.sim_trajectory import SimulatedFlight
from floorhop.config import load_config
from floorhop.geometry import se2_between, se2_compose, wrap_angle
from tests.support.loop_flight import CameraFlight, inject_odometry_drift, tour

LOOP = [(4.0, 1.4), (8.7, 1.4), (8.7, 11.7), (1.4, 11.7), (1.4, 1.4), (8.7, 1.4), (8.7, 5.0)]
CORRIDOR = [(62.6, 2.0), (62.6, 26.0)]  # floor 0's north ring corridor, posters repeated on both walls


DRIFTING_FRONT_END = ("slam.loop_closure.odom_sigma_per_m=0.02", "slam.loop_closure.verify.radius_base_m=1.5",
                      "slam.loop_closure.verify.max_correction_sigma_k=3", "slam.loop_closure.verify.max_correction_base_m=1.5",
                      "slam.loop_closure.verify.max_correction_theta_rad=3.14")


def fly(points, start_yaw_deg, seed, sets=(), drift=None, record_jobs=False):
    traj, dur = tour(points, -1.2, speed_m_s=1.5)
    src = CameraFlight(SimulatedFlight(traj, dur, building="two_floor_loops", seed=seed), 2.0, seed=seed + 1)
    overrides = [f"pipeline.start_north_m={points[0][0]}", f"pipeline.start_east_m={points[0][1]}",
                 f"pipeline.start_yaw_deg={start_yaw_deg}", "slam.loop_closure.enabled=true",
                 "slam.loop_closure.worker=inline", *sets]
    cfg = load_config(CompanionConfig, None, overrides)
    pipe = Pipeline(cfg)
    hook = build_slam_hook(cfg.slam, floor_elevation=lambda k: pipe.altitude.floors[k], clock=time.thread_time)
    assert isinstance(hook, LoopClosingSlam)
    pipe.slam = hook
    grid0 = hook.map.layers[0].grid
    jobs = []
    if record_jobs:
        process = hook.backend.process
        hook.backend.process = lambda job: (jobs.append(job), process(job))[1]
    if drift is not None:
        inject_odometry_drift(pipe, *drift)
    rows = [(o.estimate.t_s, *o.estimate.pose_xy_psi, o.estimate.reset_counter)
            for o in pipe.run(src) if isinstance(o, OdometryOutput)]
    return dict(src=src, pipe=pipe, hook=hook, rows=np.array(rows), grid0=grid0, jobs=jobs, cfg=cfg)


def true_pose(src, t):
    p, e = src.truth(np.atleast_1d(t))
    return np.column_stack([p[:, 0], p[:, 1], e[:, 2]])


def closure_error(src, c):
    """(m, deg) between an accepted closure's relative pose and the true one."""
    a, b = true_pose(src, [c.t_old_s, c.t_new_s])
    d = np.asarray(c.z_xy_psi) - se2_between(a, b)
    return math.hypot(d[0], d[1]), abs(math.degrees(wrap_angle(d[2])))


def distance_to_segments(p, segs):
    a, d = segs[:, 0], segs[:, 1] - segs[:, 0]
    t = np.clip(np.einsum("nkj,kj->nk", p[:, None, :] - a[None], d) / np.maximum((d * d).sum(1), 1e-12), 0.0, 1.0)
    return np.min(np.linalg.norm(p[:, None, :] - (a[None] + t[..., None] * d[None]), axis=2), axis=1)


def wall_error(grid, floor=0):
    occ = np.argwhere(grid.occupied_mask())[:, ::-1]
    d = distance_to_segments(grid.cell_center_m(occ), load_building("two_floor_loops").true_wall_segments(floor, height_m=1.3))
    return float(d.mean())


@pytest.fixture(scope="module")
def loop():
    # the acceptance bounds follow the front end's drift: this one drifts 0.74 m and 7 deg in
    # 45 m, so its keyframe edges and bounds say so (2 % of distance, 3 sigma + 1.5 m, no heading bound)
    return fly(LOOP, 0.0, seed=3, sets=("slam.min_score=1.0", "slam.integrate_matched_only=false",
                                        "slam.loop_closure.place_recognition.max_candidates=1",
                                        *DRIFTING_FRONT_END,
                                        # the inertial filter as when the thresholds below were measured:
                                        # this test is about the closure on an injected drift
                                        "odometry.shared_bias_walk_m_s3=0", "odometry.drag_bias_walk_m_s3=0.01"),
               drift=(math.radians(0.25), 1.02), record_jobs=True)


def test_the_drifting_loop_is_closed_and_the_error_drops(loop):
    src, hook, rows = loop["src"], loop["hook"], loop["rows"]
    applied = [c for c in hook.closures if c.applied]
    assert applied and applied[0].source == "visual"  # found by place recognition on the images
    for c in hook.closures:  # every accepted closure is a true one
        e_m, e_deg = closure_error(src, c)
        assert e_m < 0.25 and e_deg < 2.0, (c.old_id, c.new_id, e_m, e_deg)
    err = np.hypot(*(rows[:, 1:3] - true_pose(src, rows[:, 0])[:, :2]).T)
    before = err[rows[:, 0] < applied[0].t_applied_s][-1]  # the drift when the loop closed
    assert before > 0.5  # measured 0.74 m
    assert err[-1] < 0.5 * before, (before, err[-1])  # measured 0.29 m at the end (no closure: 0.99 m)
    ids, t, floor, poses = hook.keyframe_poses(0)
    kf_err = np.hypot(*(poses[:, :2] - true_pose(src, t)[:, :2]).T)
    assert kf_err.mean() < 0.3, kf_err.mean()  # measured 0.19 m (the odometry alone: 0.68 m along the flight)


def test_the_status_reports_the_closures(loop):
    import json

    from companion.pipeline import json_ready

    hook, pipe, rows = loop["hook"], loop["pipe"], loop["rows"]
    st = json.loads(json.dumps(json_ready(pipe.status(float(rows[-1, 0])))))  # as written to status.jsonl
    lc = st["loop_closure"]
    assert lc["accepted"] == len(hook.closures) >= 1 and lc["applied"] == sum(c.applied for c in hook.closures)
    assert lc["verifications"] >= lc["accepted"] and lc["keyframes"] == len(hook.keyframes)
    assert lc["last"]["new_id"] == hook.closures[-1].new_id and lc["last"]["source"] in ("visual", "proximity")
    from companion.pipeline import closure_event

    ev = json.loads(json.dumps(closure_event(hook.closures[0])))  # as the companion writes it to events.jsonl
    c = hook.closures[0]
    assert ev["event"] == "loop_closure" and (ev["old_id"], ev["new_id"]) == (c.old_id, c.new_id)
    assert ev["t_old_s"] < ev["t_s"] and np.allclose(ev["z_xy_psi"], c.z_xy_psi)
    first = next(c for c in hook.closures if c.applied)
    ev = json.loads(json.dumps(json_ready(closure_event(first))))
    # inline, the re-render comes with the poses: taken in at the same scan, nothing left unmatched
    assert ev["t_applied_s"] == pytest.approx(first.t_applied_s) and first.t_rendered_s == first.t_applied_s
    assert lc["suspended_scans"] == 0


def test_the_layer_is_rerendered_at_the_corrected_poses(loop):
    hook, src = loop["hook"], loop["src"]
    layer = hook.map.layers[0]
    assert layer.grid is not loop["grid0"]  # swapped for the re-rendered grid
    assert all(c.rerendered_floors == (0,) for c in hook.closures if c.applied)
    # the re-rendered map against one built from the same keyframes' scans at their drifting
    # poses as submitted (before any closure moved them)
    assert wall_error(layer.grid) < 0.2, wall_error(layer.grid)  # measured 0.12 m
    be = LoopClosureBackend(OnlineLoopClosureConfig(proximity=False, visual=False), hook.inner.cfg, hook.map.new_grid)
    for job in loop["jobs"]:
        be.process(job)
    drifting = be.render(0)
    assert wall_error(layer.grid) < 0.6 * wall_error(drifting), (wall_error(layer.grid), wall_error(drifting))  # 0.39 m


def test_reset_counter_bumps_and_no_jump_beyond_the_limit(loop):
    hook, rows, cfg = loop["hook"], loop["rows"], loop["cfg"].slam.loop_closure
    assert rows[-1, 4] >= 3  # the 0.7 m correction went out in >= 3 re-anchoring steps
    assert rows[0, 4] == 0 and np.all(np.diff(rows[:, 4]) >= 0)
    assert len(hook.frame_steps) >= 3
    assert all(m <= cfg.max_jump_m + 1e-9 and d <= cfg.max_jump_deg + 1e-9 for _, m, d in hook.frame_steps)
    step = np.hypot(*np.diff(rows[:, 1:3], axis=0).T)
    assert step.max() < cfg.max_jump_m + 0.1, step.max()  # motion between outputs is < 6 cm
    assert hook.pending_m < 1e-6  # everything was handed to EKF 1
    assert all(np.isfinite(c.optimise_s) and c.optimise_s >= 0 for c in hook.closures)


def test_the_papers_contraction_closes_the_same_keyframes(loop):
    """The flight's keyframes (as handed to the backend) up to just after the loop closed, replayed
    into the contraction."""
    src, jobs, hook = loop["src"], loop["jobs"][:76], loop["hook"]  # up to just after the loop closed
    cfg = loop["cfg"].slam.loop_closure.model_copy(update={"optimiser": "contraction"})
    be = LoopClosureBackend(cfg, hook.inner.cfg, hook.map.new_grid, hook.backend.recognizer.vocab)
    closed = [r.closure for r in map(be.process, jobs) if r.closure is not None]
    assert closed and closed[0].source == "visual"
    first = closed[0].new_id
    t = np.array([n.t_s for n in be.nodes[:first + 1]])
    truth = true_pose(src, t)[:, :2]
    after = np.hypot(*(np.array([n.pose_xy_theta[:2] for n in be.nodes[:first + 1]]) - truth).T)
    # dead reckoning over the same chain of relative poses
    dr = [np.asarray(jobs[0].pose_xy_psi)]
    for j in jobs[1:first + 1]:
        dr.append(se2_compose(dr[-1], j.z_from_previous))
    before = np.hypot(*(np.array(dr)[:, :2] - truth).T)
    assert after[-1] < 0.3 * before[-1], (before[-1], after[-1])
    assert after.mean() < 0.7 * before.mean(), (before.mean(), after.mean())


def test_repeated_textures_give_no_false_closure():
    """One pass along the corridor of repeated posters: no place is visited twice, so every
    accepted closure would be false. Place recognition is made eager (any score, the best one)
    so that look-alike places are proposed and have to be refused by the scan matching."""
    f = fly(CORRIDOR, 90.0, seed=8, sets=("slam.loop_closure.place_recognition.min_score=0.05",
                                          "slam.loop_closure.place_recognition.min_ratio_to_median=1.0",
                                          "slam.loop_closure.place_recognition.max_candidates=1",
                                          "slam.loop_closure.place_recognition.exclude_recent=20",
                                          "slam.loop_closure.verify.min_gap_keyframes=20",
                                          *DRIFTING_FRONT_END))  # the loose bounds: only the scan match can refuse
    hook, src = f["hook"], f["src"]
    st = hook.stats
    assert st["visual_candidates"] >= 10 and st["verifications"] >= 10, st  # measured 37: it was tempted
    false = []
    for c in hook.closures:
        a, b = true_pose(src, [c.t_old_s, c.t_new_s])
        if math.hypot(*(b[:2] - a[:2])) > 1.0 or closure_error(src, c)[0] > 0.3:
            false.append((c.old_id, c.new_id))
    assert false == []
    assert st["accepted"] == len(hook.closures)


def test_frame_shift_moves_ekf1_exactly_and_bumps_reset_counter():
    ekf = PoseEkf(PoseEkfConfig())
    ekf.update_odometry(1.0, [2.0, 1.0, 0.3], np.eye(3) * 1e-4, np.zeros((3, 3)))
    p0 = ekf.pose_xy_psi()
    T = np.array([0.2, -0.1, math.radians(1.0)])
    ekf.shift_frame(T)
    assert np.allclose(ekf.pose_xy_psi(), se2_compose(T, p0)) and ekf.reset_counter == 1
    ekf.shift_frame([0.01, 0.0, 0.0])  # below reset_jump_m: no re-anchoring
    assert ekf.reset_counter == 1
    ekf.update_odometry(1.1, [2.1, 1.0, 0.3], np.eye(3) * 1e-4, np.zeros((3, 3)))  # odometry continues in the new frame
    assert np.allclose(ekf.pose_xy_psi(), se2_compose([0.01, 0.0, 0.0], se2_compose(T, [2.1, 1.0, 0.3])))


def test_a_large_correction_is_split_into_bounded_steps():
    cfg = OnlineLoopClosureConfig(enabled=True, worker="inline", visual=False, max_jump_m=0.2, max_jump_deg=2.0,
                                  jump_interval_s=0.0)
    lcs = LoopClosingSlam(OnlineSlam(SlamConfig()), cfg)
    lcs.T = np.array([0.9, -0.4, math.radians(7.0)])
    pose = np.array([5.0, 3.0, 0.4])
    target = se2_compose(lcs.T, pose)
    pose0 = pose.copy()
    for k in range(40):
        piece = lcs._step(0.1 * k, pose)
        if piece is None:
            break
        new = se2_compose(piece, pose)
        assert math.hypot(*(new[:2] - pose[:2])) <= 0.2 + 1e-9 and abs(wrap_angle(new[2] - pose[2])) <= math.radians(2.0) + 1e-9
        pose = new
    d = target - pose0
    need = math.ceil(max(math.hypot(d[0], d[1]) / 0.2, 7.0 / 2.0) - 1e-9)  # the larger of the two limits
    assert need <= k <= need + 1 and np.allclose(pose, target, atol=1e-9), (k, need)


def test_config_selects_optimiser_and_switch():
    assert load_config(CompanionConfig, None, []).slam.loop_closure.enabled is False
    cfg = load_config(CompanionConfig, None, ["slam.loop_closure.enabled=true", "slam.loop_closure.optimiser=contraction",
                                              "slam.loop_closure.worker=inline"])
    hook = build_slam_hook(cfg.slam)
    assert isinstance(hook, LoopClosingSlam) and hook.graph.optimiser == "contraction"
    assert isinstance(build_slam_hook(load_config(CompanionConfig, None, []).slam), OnlineSlam)
    with pytest.raises(Exception):
        load_config(CompanionConfig, None, ["slam.loop_closure.optimiser=gauss"])


def test_the_worker_thread_gives_the_same_closures(loop):
    """The flight's first 76 keyframes handed to a worker thread: the same closures as inline, and
    their results applied on the caller's thread (poses, layer, frame correction)."""
    from companion.slam.online_slam import SlamKeyframe

    jobs, hook = loop["jobs"][:76], loop["hook"]
    cfg = loop["cfg"].slam.loop_closure.model_copy(update={"worker": "thread"})
    inner = OnlineSlam(loop["cfg"].slam)
    lcs = LoopClosingSlam(inner, cfg, hook.backend.recognizer.vocab)
    try:
        for job in jobs:
            inner.keyframes.append(SlamKeyframe(job.id, job.t_s, job.floor, np.asarray(job.pose_xy_psi).copy(),
                                                job.points_xy_m.astype(np.float32), job.image))
            lcs._integrated[job.id] = job.integrated
        grid0 = inner.map.layers[0].grid
        lcs._submit(jobs[-1].t_s + 10.0)
        lcs.finish()
    finally:
        lcs.close()
    want = [(c.old_id, c.new_id) for c in hook.closures if c.new_id <= jobs[-1].id]
    assert want and [(c.old_id, c.new_id) for c in lcs.closures] == want
    assert inner.map.layers[0].grid is not grid0 and lcs.pending_m > 0.3  # re-rendered; EKF 1 not yet told
    assert not np.allclose(inner.keyframes[want[0][1]].pose_xy_psi, jobs[want[0][1]].pose_xy_psi)


def test_the_frame_is_corrected_before_the_re_render(loop):
    """The flight's first 76 keyframes again, with the worker's re-render held back (as when it
    takes seconds in flight): the optimised poses and the frame correction are taken in at once,
    the front end is suspended on the old layers meanwhile, and the layers come with the render."""
    from companion.slam.online_slam import SlamKeyframe

    jobs, hook = loop["jobs"][:76], loop["hook"]
    inner = OnlineSlam(loop["cfg"].slam)
    lcs = LoopClosingSlam(inner, loop["cfg"].slam.loop_closure, hook.backend.recognizer.vocab)
    held = []

    def work(job):  # the worker's two results, the re-render held back
        res = lcs.backend.process(job)
        lcs._results.put(res)
        if res.render_floors:
            held.append(lcs.backend.render_result(res))
    lcs._work = work
    for job in jobs:
        inner.keyframes.append(SlamKeyframe(job.id, job.t_s, job.floor, np.asarray(job.pose_xy_psi).copy(),
                                            job.points_xy_m.astype(np.float32), job.image))
        lcs._integrated[job.id] = job.integrated
    grid0 = inner.map.layers[0].grid
    lcs._t_now = jobs[-1].t_s
    lcs._submit(jobs[-1].t_s + 10.0)
    lcs._collect()
    applied = [c for c in lcs.closures if c.applied]
    assert applied and held and all(r.grids for r in held)
    j = applied[0].new_id
    assert not np.allclose(inner.keyframes[j].pose_xy_psi, jobs[j].pose_xy_psi)  # poses taken in
    assert lcs.pending_m > 0.3  # the frame correction is due now
    assert inner.suspended and inner.map.layers[0].grid is grid0  # the old layer, not matched meanwhile
    assert all(math.isnan(c.t_rendered_s) for c in applied)
    for r in held:
        lcs._results.put(r)
    lcs._t_now += 2.0
    lcs._collect()
    assert not inner.suspended and inner.map.layers[0].grid is not grid0
    assert all(c.t_rendered_s - c.t_applied_s == pytest.approx(2.0) for c in applied)


def test_the_closure_goes_to_the_oldest_candidate_that_verifies(loop):
    """Candidates 30, 45 and 5 for keyframe 60 (a proximity check is due), of which 30 and 5 would verify: by default the
    closure is made to 5 (the oldest, best anchored; 45 is not tried once 30 verified), with
    ``prefer_oldest`` off to 30, the first that verifies. The verifier is replaced to decide."""
    from companion.slam.loop_closure import LoopConstraint

    jobs = loop["jobs"][:61]
    slam_cfg = loop["cfg"].slam
    for prefer, want_old, want_tried in ((True, 5, [30, 5]), (False, 30, [30])):
        cfg = slam_cfg.loop_closure.model_copy(update={"visual": False, "prefer_oldest": prefer})
        be = LoopClosureBackend(cfg, slam_cfg, OnlineSlam(slam_cfg).map.new_grid)
        be.verifier.candidates = lambda poses, cum_var, new_id, floors: [30, 45, 5] if new_id == 60 else []
        tried = []

        def verify(nodes, old_id, new_id, sigma, tried=tried):
            tried.append(old_id)
            if old_id not in (30, 5):
                return None
            z = se2_between(nodes[old_id].pose_xy_theta, nodes[new_id].pose_xy_theta) + np.array([0.2, 0.0, 0.0])
            return LoopConstraint(old_id, new_id, z, np.diag([1e-4, 1e-4, 1e-5]), 0.9, 0.1, 0.8, 0.2, 1.0)
        be.verifier.verify = verify
        results = [be.process(job) for job in jobs]
        closures = [r.closure for r in results if r.closure is not None]
        assert [(c.old_id, c.new_id) for c in closures] == [(want_old, 60)]
        assert tried == want_tried


def test_a_suspended_front_end_neither_matches_nor_integrates(loop):
    """While a closure's layers are being re-rendered the front end keeps its keyframes but makes
    no correction and writes nothing into the (old-frame) layer."""
    hook = loop["hook"]
    inner = OnlineSlam(loop["cfg"].slam.model_copy(update={"update_every": 1}))
    step = type("Step", (), {})()
    step.ok, step.t_s = True, 1.0
    step.points_xy_m = np.asarray(hook.keyframes[5].points_xy_m, float)
    est = type("Est", (), {})()
    est.pose_xy_psi, est.pose_cov_xy_psi = np.array([4.0, 1.4, 0.0]), np.eye(3) * 1e-4
    est.velocity_ned_m_s, est.rpy_rad = np.zeros(3), np.zeros(3)
    assert inner.on_scan(step, est, 0) == [] and inner.counts["integrated"] == 1  # empty layer: integrated
    inner.suspended = True
    before = inner.map.layers[0].grid.log_odds.copy()
    for k in range(1, 9):
        step.t_s = 1.0 + 0.1 * k
        est.pose_xy_psi = np.array([4.0 + 0.2 * k, 1.4, 0.0])
        assert inner.on_scan(step, est, 0) == []
    assert inner.counts["suspended"] == 8
    assert inner.counts["integrated"] == 1 and inner.counts["corrections"] == 0
    np.testing.assert_array_equal(inner.map.layers[0].grid.log_odds, before)
    assert len(inner.keyframes) >= 2  # keyframes go on (1.6 m travelled)
    inner.suspended = False
    step.t_s = 2.0
    inner.on_scan(step, est, 0)
    assert inner.counts["updates"] == 2 and inner.counts["suspended"] == 8  # matched (or tried) again


def test_closures_stay_within_a_floor():
    """Two identical floors (the ring world of test_loop_closure), flown one after the other at the
    same plan poses, the stairwell edge between them: floor 0's lap closes on floor 0; floor 1's
    half lap passes exactly over floor 0's places but closes nothing (no own revisit)."""
    from test_loop_closure import raycast, ring_world, square_truth

    from companion.slam.loop_closure_backend import KeyframeJob

    seg = ring_world()
    truth = square_truth(laps=1.15)
    poses = truth + truth[: len(truth) // 2]
    floors = [0] * len(truth) + [1] * (len(truth) // 2)
    # the heading bias opens the loop by 8 deg: the acceptance bounds of a front end drifting so
    cfg = load_config(CompanionConfig, None, ["slam.loop_closure.visual=false", *DRIFTING_FRONT_END]).slam.loop_closure
    be = LoopClosureBackend(cfg, SlamConfig(), lambda: OnlineSlam().map.new_grid())
    rng = np.random.default_rng(2)
    est = [poses[0].copy()]
    for k in range(1, len(poses)):  # a heading bias: the loop opens
        est.append(se2_compose(est[-1], se2_between(poses[k - 1], poses[k]) + np.array([0.0, 0.0, 0.0015])
                               + rng.normal(0, [0.005, 0.005, 0.0005])))
    results = []
    for k, (p, f) in enumerate(zip(poses, floors)):
        z = None if k == 0 else se2_between(est[k - 1], est[k])
        results.append(be.process(KeyframeJob(k, float(k), f, est[k], z, raycast(p, seg).astype(float), True, None)))
    closed = [r.closure for r in results if r.closure is not None]
    assert closed and all(c.floor == 0 and floors[c.old_id] == floors[c.new_id] == 0 for c in closed)
    # floor 1's keyframes lie on floor 0's places: proposed without the floor, not with it
    gp = np.array([n.pose_xy_theta for n in be.nodes])
    cum = np.array(be._cum_var)
    k1 = len(poses) - 1
    assert be.verifier.candidates(gp, cum, k1) and not be.verifier.candidates(gp, cum, k1, np.array(floors))
    first = closed[0]
    z_true = se2_between(truth[first.old_id], truth[first.new_id])
    assert np.hypot(*(first.z_xy_psi[:2] - z_true[:2])) < 0.08
    assert sorted({be.graph.floor[k] for k in be.graph.order}) == [0, 1]


def _ring_backend(cfg):
    from companion.slam.loop_closure_backend import KeyframeJob
    from companion.slam.multilayer_map import MultiLayerMap
    from tests.unit.test_loop_closure import raycast, ring_world, square_truth

    seg, truth = ring_world(), square_truth()[:60]
    be = LoopClosureBackend(cfg, SlamConfig(), MultiLayerMap().new_grid)
    for k, p in enumerate(truth):
        z = None if k == 0 else se2_between(truth[k - 1], p)
        be.process(KeyframeJob(k, float(k), 0, p.copy(), z, raycast(p, seg).astype(float), True, None))
    return be


def test_incremental_rerender_equals_a_full_one():
    """Keyframes moved by a closure are taken out and re-inserted: the layer equals a re-render
    from scratch (log-odds to float32 rounding, same occupied and free cells); keyframes that
    moved less than ``rerender_min_shift_m`` keep their insertion."""
    cfg = OnlineLoopClosureConfig(proximity=False, visual=False, rerender_min_shift_m=1e-6)
    be = _ring_backend(cfg)
    be.render(0)
    assert be.render_counts["full"] == 1
    for n in be.nodes[40:]:  # a correction at the end of the chain
        n.pose_xy_theta = n.pose_xy_theta + np.array([0.12, -0.07, 0.01])
    inc = be.render(0)
    assert be.render_counts["incremental"] == 1 and be.render_counts["moved"] == 20
    full = _ring_backend(cfg.model_copy(update={"rerender_incremental": False}))
    for a, b in zip(full.nodes, be.nodes):
        a.pose_xy_theta = b.pose_xy_theta.copy()
    ref = full.render(0)
    box = (np.array([-1.03, -1.02]), np.array([17.01, 17.02]))
    la, lb = inc.crop(*box)[0], ref.crop(*box)[0]
    np.testing.assert_allclose(la, lb, atol=1e-4)
    assert np.array_equal(la > 0, lb > 0) and np.array_equal(la < -0.1, lb < -0.1)
    np.testing.assert_allclose(inc.crop_hit_offsets(*box), ref.crop_hit_offsets(*box), atol=1e-5)
    # below the threshold a keyframe keeps its insertion (and most moving: a full re-render)
    be2 = _ring_backend(cfg.model_copy(update={"rerender_min_shift_m": 0.05}))
    be2.render(0)
    be2.nodes[5].pose_xy_theta = be2.nodes[5].pose_xy_theta + np.array([0.01, 0.0, 0.0])
    be2.nodes[6].pose_xy_theta = be2.nodes[6].pose_xy_theta + np.array([0.3, 0.0, 0.0])
    be2.render(0)
    assert be2.render_counts["kept"] == 59 and be2.render_counts["moved"] == 1
    for n in be2.nodes[10:]:
        n.pose_xy_theta = n.pose_xy_theta + np.array([0.2, 0.0, 0.0])
    be2.render(0)
    assert be2.render_counts["full"] == 2


def test_edge_covariance_opens_where_the_front_end_was_unconstrained():
    """A corridor along map x (front-end corrections: 0.5 m std along x, 1 cm across), the
    previous keyframe heading 90 deg (map x is its -y): the edge gets the degenerate drift on its
    y axis only; without corrections on both; switched off, the plain distance model."""
    from companion.slam.multilayer_map import MultiLayerMap

    cfg = OnlineLoopClosureConfig(odom_degenerate_sigma_per_m=0.2, degenerate_cov_sigma_m=0.05)
    be = LoopClosureBackend(cfg, SlamConfig(), MultiLayerMap().new_grid)
    z = np.array([0.5, 0.0, 0.0])
    base = LoopClosureBackend(OnlineLoopClosureConfig(), SlamConfig(), MultiLayerMap().new_grid)._edge_cov(z, False)
    k2 = (0.2 * 0.5) ** 2
    c = be._edge_cov(z, False, np.diag([0.5**2, 0.01**2]), math.pi / 2)
    w_along, w_across = 0.25 / (0.25 + 0.0025), 1e-4 / (1e-4 + 0.0025)
    np.testing.assert_allclose(np.diag(c)[:2], [base[0, 0] + k2 * w_across, base[1, 1] + k2 * w_along], rtol=1e-9)
    assert abs(c[0, 1]) < 1e-12 and c[2, 2] == base[2, 2]
    c0 = be._edge_cov(z, False, None)
    np.testing.assert_allclose(np.diag(c0)[:2], np.diag(base)[:2] + k2)
    np.testing.assert_allclose(base, np.diag(np.diag(base)))

