"""The heavy part of online loop closure (paper Sect. III-C): per keyframe, a pose-graph node,
place recognition and proximity candidates, verification by wide-window scan matching under the
strict acceptance test, optimisation, and the re-render of the floors whose keyframes moved
(incremental: the backend keeps its own grid per floor and re-inserts only the keyframes that moved,
``rerender_incremental``).
:class:`LoopClosureBackend` is driven by :class:`companion.slam.online_loop_closure.LoopClosingSlam`
(inline or in its worker thread), one :class:`KeyframeJob` at a time, in keyframe order; its
:class:`JobResult` (the optimised poses) and, for an applied closure, the :class:`RenderResult` of
:meth:`LoopClosureBackend.render_result` (the layers) are applied by the caller, in that order. Also the configuration (``slam.loop_closure``) and
the closure records read back by benchmarks.

Pure numpy/cv2/gtsam; no clock (the optional ``clock`` only times the closures), no I/O.
"""

from __future__ import annotations

import copy
import logging
import math
from dataclasses import dataclass, field
from typing import Callable, Literal

import cv2
import numpy as np
from pydantic import Field

from companion.slam.correlative_matcher import MatcherConfig, adaptive_voxel_filter
from companion.slam.loop_closure import LoopClosureConfig, LoopClosureVerifier
from companion.slam.place_recognition import PlaceRecognitionConfig, PlaceRecognizer
from floorhop.config import Section, param
from floorhop.geometry import wrap_angle

log = logging.getLogger(__name__)


def _default_verify() -> LoopClosureConfig:
    # keyframes every 0.5 m: 30 keyframes (15 m) before a closure; wider heading window (drift).
    # The search window stays wide (+-3 m, +-30 deg) so that a repeated structure shows up as a
    # second peak, but the accepted correction is bounded by the front end's drift: measured on
    # the carried 496 m two_floor_loops route, the front end's relative pose between two visits
    # 190-455 keyframes apart is off by 0-13 cm and 0.0-0.3 deg, while the false closures it
    # tempts are along-corridor shifts of 1.2-2.6 m (BENCHMARKS.md, issue 6). With the keyframe
    # edges' 0.5 % of distance (odom_sigma_per_m) 2 sigma + 0.3 m is 0.65-0.8 m over such gaps.
    return LoopClosureConfig(min_gap_keyframes=30, check_every_keyframes=2, cooldown_keyframes=8, window_xy_m=3.0,
                             tile_xy_m=1.0, window_theta_rad=0.52, radius_max_m=4.0, radius_base_m=0.75,
                             max_correction_sigma_k=2.0, max_correction_base_m=0.3, max_correction_theta_rad=math.radians(1.0))


def _default_place() -> PlaceRecognitionConfig:
    return PlaceRecognitionConfig(exclude_recent=30, max_candidates=3)


class OnlineLoopClosureConfig(Section):
    """Online loop closure (``slam.loop_closure``): candidates, verification, pose graph, re-anchoring."""

    enabled: bool = param(False, "close loops during flight (place recognition and proximity, verified by scan matching)")
    optimiser: Literal["isam2", "contraction"] = param("isam2", "pose-graph optimiser: iSAM2 or the paper's loop contraction (Sect. III-C)")
    worker: Literal["inline", "thread"] = param("thread", "where the heavy work runs: inline at the keyframe (deterministic) or in a worker thread")
    visual: bool = param(True, "place recognition on the keyframe images (when images arrive)")
    proximity: bool = param(True, "proximity candidates from the pose graph")
    prefer_oldest: bool = param(True, "after a candidate verifies, the older candidates are verified too and the closure is made to the oldest that verifies (the best anchored: the take-off keyframes' poses are exact; a later pass agrees with the map's own offset); off: the first that verifies")
    vocabulary_file: str = param("", "bag-of-words vocabulary (.npz; empty: the shipped one)")
    place_recognition: PlaceRecognitionConfig = Field(default_factory=_default_place, description="bag-of-words place recognition")
    verify: LoopClosureConfig = Field(default_factory=_default_verify, description="candidate radius and the strict acceptance test")
    odom_sigma_xy_m: float = param(0.01, "keyframe edge: translation std ...", "m", ge=1e-4)
    odom_sigma_per_m: float = param(0.005, "... plus this per metre travelled", "", ge=0.0)
    odom_sigma_theta_rad: float = param(0.003, "keyframe edge: heading std ...", "rad", ge=1e-5)
    odom_sigma_theta_per_m: float = param(0.003, "... plus this per metre travelled", "rad/m", ge=0.0)
    odom_sigma_theta_per_rad: float = param(0.01, "... plus this per radian turned", "", ge=0.0)
    odom_degenerate_sigma_per_m: float = param(0.0, "keyframe edge: extra translation std per metre travelled in the directions the "
                                               "front end's corrections left unconstrained (their mean covariance: weight "
                                               "lambda / (lambda + degenerate_cov_sigma_m^2) per eigen-direction; no correction: both); "
                                               "a closure's correction then goes where the front end drifted (along a corridor); 0: off", "", ge=0.0)
    degenerate_cov_sigma_m: float = param(0.05, "a front-end correction std above this counts as unconstrained", "m", ge=1e-4)
    floor_change_sigma_xy_m: float = param(0.05, "extra translation std of the edge between keyframes on two floors (stairwell)", "m", ge=0.0)
    isam2_iterations: int = param(3, "iSAM2 relinearise-and-solve passes after a closure", "", ge=1, le=20)
    min_shift_m: float = param(0.03, "an optimisation moving no keyframe this much is kept in the graph only (no re-render, no re-anchor)", "m", ge=0.0)
    max_jump_m: float = param(0.25, "largest pose jump of one re-anchoring step (larger corrections are split)", "m", ge=0.001)
    max_jump_deg: float = param(3.0, "largest heading jump of one re-anchoring step", "deg", ge=0.01)
    jump_interval_s: float = param(0.2, "at most one re-anchoring step this often", "s", ge=0.0)
    rerender_incremental: bool = param(True, "re-render a floor by taking out and re-inserting only the keyframes that moved "
                                       "(log-odds are stored unclamped: exact); a full re-render when most moved")
    rerender_min_shift_m: float = param(0.01, "incremental re-render: a keyframe whose farthest point moved less than this "
                                        "(translation + range x heading change) keeps its earlier insertion", "m", ge=0.0)


@dataclass
class ClosureRecord:
    """An accepted closure: ``new_id`` (newer keyframe) seen from ``old_id``, on ``floor``;
    ``source`` "visual" or "proximity"; the verifier's score, overlap and correction (m); the
    largest keyframe displacement of the optimisation (m); times (s, by the clock given, NaN
    without one) of verification, optimisation and re-render; ``applied`` (keyframes moved by at
    least ``min_shift_m``: map re-rendered, frame corrected), ``t_applied_s`` (data time the frame
    correction began) and ``t_rendered_s`` (data time the re-rendered layers were taken in)."""

    old_id: int
    new_id: int
    t_old_s: float
    t_new_s: float
    floor: int
    source: str
    z_xy_psi: np.ndarray
    score: float
    overlap: float
    correction_m: float
    max_correction_m: float = float("inf")
    correction_theta_rad: float = 0.0
    shift_max_m: float = 0.0
    verify_s: float = float("nan")
    optimise_s: float = float("nan")
    rerender_s: float = float("nan")
    applied: bool = False
    rerendered_floors: tuple[int, ...] = ()
    t_applied_s: float = float("nan")
    t_rendered_s: float = float("nan")


@dataclass
class GraphKeyframe:
    """The backend's copy of a keyframe: graph pose (x, y, psi), floor (layer id), points (level
    frame, voxel-filtered), whether its scan was integrated into the layer."""

    id: int
    t_s: float
    floor: int
    pose_xy_theta: np.ndarray
    points_xy_m: np.ndarray
    integrated: bool
    render_pts: np.ndarray | None = None  # the points a re-render inserts (range-limited), cached
    rendered_pose: np.ndarray | None = None  # the pose it was inserted at in the backend's floor grid


@dataclass
class KeyframeJob:
    id: int
    t_s: float
    floor: int
    pose_xy_psi: np.ndarray
    z_from_previous: np.ndarray | None  # relative pose from the previous keyframe (same frame)
    points_xy_m: np.ndarray
    integrated: bool
    image: np.ndarray | None
    front_cov_xy: np.ndarray | None = None  # mean 2x2 covariance (map frame) of the front end's corrections since the previous keyframe


@dataclass
class JobResult:
    """A keyframe's outcome. An applied closure carries the optimised poses and the floors whose
    layers are to be re-rendered (``render_floors``); the re-render is a second result
    (:class:`RenderResult`), so the frame correction need not wait for it."""

    job_id: int
    closure: ClosureRecord | None = None
    poses: dict[int, np.ndarray] | None = None  # all nodes up to job_id, when applied
    render_floors: tuple[int, ...] = ()


@dataclass
class RenderResult:
    """The layers re-rendered after the closure of keyframe ``job_id`` (floor -> OccupancyGrid),
    and the time it took (s, by the backend's clock; NaN without one)."""

    job_id: int
    grids: dict = field(default_factory=dict)
    rerender_s: float = float("nan")


def _mono(image) -> np.ndarray | None:
    img = getattr(image, "image", image)
    if img is None:
        return None
    img = np.asarray(img)
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    if img.dtype != np.uint8:
        raise ValueError(f"loop closure: camera image must be uint8, got {img.dtype}")
    return np.ascontiguousarray(img)


class LoopClosureBackend:
    """The heavy part (see the module docstring): ``process(job) -> JobResult``, jobs in keyframe
    order. ``new_grid()`` makes an empty layer grid; the matcher, voxel sizes and grid parameters
    follow the front end's ``slam_cfg`` (``companion.slam.online_slam.SlamConfig``)."""

    def __init__(self, cfg: OnlineLoopClosureConfig, slam_cfg, new_grid: Callable, vocabulary=None,
                 clock: Callable[[], float] | None = None) -> None:
        from companion.slam.pose_graph import PoseGraph  # gtsam

        self.cfg = cfg
        self.slam_cfg = sc = slam_cfg
        self.new_grid = new_grid
        self.clock = clock
        self.graph = PoseGraph(cfg.optimiser)
        mc = MatcherConfig(sigma_search_m=sc.sigma_search_m, sigma_refine_m=sc.sigma_refine_m, free_weight=0.0,
                           refine_max_shift_m=0.3)
        self.verifier = LoopClosureVerifier(cfg.verify, mc, self._match_inputs, sc.resolution_m, sc.p_hit, sc.p_miss,
                                            sc.occupied_logodds, sc.map_margin_m)
        pc = cfg.place_recognition.model_copy(update={"exclude_recent": max(cfg.place_recognition.exclude_recent,
                                                                            cfg.verify.min_gap_keyframes)})
        self.recognizer = PlaceRecognizer(vocabulary, pc) if (vocabulary is not None and cfg.visual) else None
        self.nodes: list[GraphKeyframe] = []
        self._cum_var: list[float] = []
        self.stats = {"keyframes": 0, "images": 0, "visual_candidates": 0, "proximity_candidates": 0,
                      "verifications": 0, "accepted": 0, "applied": 0, "rerenders": 0}
        self._last_closure_id = -(10 ** 9)
        self._floor_grids: dict = {}  # floor -> the backend's rendered grid (incremental re-render)
        self.render_counts = {"full": 0, "incremental": 0, "inserted": 0, "moved": 0, "kept": 0}

    def _now(self) -> float:
        return self.clock() if self.clock is not None else float("nan")

    def _match_inputs(self, pts, pred, cm):
        sc = self.slam_cfg
        search = adaptive_voxel_filter(np.asarray(pts, float), sc.search_min_points, sc.search_max_voxel_m)
        return cm, search, np.asarray(pts, float), None

    def _edge_cov(self, z: np.ndarray, floor_change: bool, front_cov_xy: np.ndarray | None = None,
                  prev_psi_rad: float = 0.0) -> np.ndarray:
        """Covariance of a keyframe edge ``z`` (in the previous keyframe's frame): distance- and
        turn-proportional, plus (``odom_degenerate_sigma_per_m``) the drift allowed in the
        directions the front end's corrections (``front_cov_xy``, map frame) left unconstrained."""
        c = self.cfg
        d = math.hypot(z[0], z[1])
        sxy = c.odom_sigma_xy_m + c.odom_sigma_per_m * d + (c.floor_change_sigma_xy_m if floor_change else 0.0)
        sth = c.odom_sigma_theta_rad + c.odom_sigma_theta_per_m * d + c.odom_sigma_theta_per_rad * abs(float(wrap_angle(z[2])))
        cov = np.diag([sxy * sxy, sxy * sxy, sth * sth])
        if c.odom_degenerate_sigma_per_m > 0:
            k2 = (c.odom_degenerate_sigma_per_m * d) ** 2
            if front_cov_xy is None or not np.all(np.isfinite(front_cov_xy)):
                cov[:2, :2] += k2 * np.eye(2)  # no correction: dead reckoning in every direction
            else:
                cs, sn = math.cos(prev_psi_rad), math.sin(prev_psi_rad)
                R = np.array([[cs, -sn], [sn, cs]])  # previous keyframe's frame -> map
                S = R.T @ (0.5 * (front_cov_xy + front_cov_xy.T)) @ R
                lam, U = np.linalg.eigh(S)
                lam = np.maximum(lam, 0.0)
                w = lam / (lam + c.degenerate_cov_sigma_m ** 2)
                cov[:2, :2] += k2 * (U * w) @ U.T
        return cov

    def process(self, job: KeyframeJob) -> JobResult:
        cfg = self.cfg
        if job.id != len(self.nodes):
            raise ValueError(f"loop closure backend: keyframe {job.id} out of order (expected {len(self.nodes)})")
        node = GraphKeyframe(job.id, job.t_s, job.floor, np.asarray(job.pose_xy_psi, float).copy(),
                             np.asarray(job.points_xy_m, float), job.integrated)
        if not self.nodes:
            self.graph.add_node(job.id, node.pose_xy_theta, job.floor)
            self._cum_var.append(0.0)
        else:
            prev = self.nodes[-1]
            z = np.asarray(job.z_from_previous, float)
            cov = self._edge_cov(z, prev.floor != job.floor, job.front_cov_xy, float(prev.pose_xy_theta[2]))
            self.graph.extend_with_odometry(job.id, z, cov, job.floor)
            node.pose_xy_theta = self.graph.poses[job.id].copy()
            self._cum_var.append(self._cum_var[-1] + float(cov[0, 0] + cov[1, 1]))
        self.nodes.append(node)
        self.stats["keyframes"] += 1
        res = JobResult(job.id)
        cands: list[tuple[int, str]] = []
        gap = cfg.verify.min_gap_keyframes
        cooled = job.id - self._last_closure_id > cfg.verify.cooldown_keyframes
        if self.recognizer is not None and job.image is not None:
            self.stats["images"] += 1
            bow = self.recognizer.bow(job.image)
            if cooled:
                for c in self.recognizer.query(bow, job.floor):
                    if c.keyframe <= job.id - gap:
                        cands.append((c.keyframe, "visual"))
            self.recognizer.add(job.id, job.floor, bow)
        self.stats["visual_candidates"] += len(cands)
        due = job.id % cfg.verify.check_every_keyframes == 0 and cooled
        if cfg.proximity and due:
            poses = np.array([n.pose_xy_theta for n in self.nodes])
            floors = np.array([n.floor for n in self.nodes])
            prox = self.verifier.candidates(poses, np.array(self._cum_var), job.id, floors)
            known = {k for k, _ in cands}
            prox = [k for k in prox if k not in known]
            self.stats["proximity_candidates"] += len(prox)
            cands += [(k, "proximity") for k in prox]
        if not cands:
            self.graph.update()
            self._sync_poses()
            return res
        t0 = self._now()
        lc, source = None, ""
        for old_id, src in cands:
            if lc is not None and (not cfg.prefer_oldest or old_id >= lc.i):
                continue
            self.stats["verifications"] += 1
            sigma = math.sqrt(max(self._cum_var[job.id] - self._cum_var[old_id], 0.0))
            r = self.verifier.verify(self.nodes, old_id, job.id, sigma)
            if r is not None:
                lc, source = r, src
        t1 = self._now()
        if math.isfinite(t1 - t0):
            self.stats["verify_s"] = self.stats.get("verify_s", 0.0) + (t1 - t0)  # all verifications, timed
        if lc is None:
            self.graph.update()
            self._sync_poses()
            return res
        old = self.nodes[lc.i]
        rec = ClosureRecord(lc.i, lc.j, old.t_s, job.t_s, job.floor, source, lc.z_xy_theta.copy(), lc.score,
                            lc.overlap, lc.correction_m, lc.max_correction_m, lc.correction_theta_rad, verify_s=t1 - t0)
        self.stats["accepted"] += 1
        self._last_closure_id = job.id
        before = np.array([n.pose_xy_theta for n in self.nodes])
        self.graph.add_loop(lc.i, lc.j, lc.z_xy_theta, lc.cov)
        self.graph.update(cfg.isam2_iterations)
        t2 = self._now()
        self._sync_poses()
        after = np.array([n.pose_xy_theta for n in self.nodes])
        shift = np.hypot(after[:, 0] - before[:, 0], after[:, 1] - before[:, 1])
        rec.optimise_s, rec.shift_max_m = t2 - t1, float(shift.max())
        log.info("loop closure %d -> %d (floor %d, %s): score %.2f, correction %.2f m, keyframes moved up to %.2f m",
                 lc.i, lc.j, job.floor, source, lc.score, lc.correction_m, rec.shift_max_m)
        if rec.shift_max_m >= cfg.min_shift_m:
            floors = {self.nodes[k].floor for k in np.flatnonzero(shift >= cfg.min_shift_m)} | {job.floor}
            res.poses = {n.id: n.pose_xy_theta.copy() for n in self.nodes}
            res.render_floors = tuple(sorted(floors))
            rec.applied, rec.rerendered_floors = True, res.render_floors
            self.stats["applied"] += 1
            self.stats["rerenders"] += len(floors)
        else:
            rec.rerender_s = 0.0  # nothing to re-render (an applied closure's time comes with its RenderResult)
        res.closure = rec
        return res

    def render_result(self, res: JobResult) -> RenderResult:
        """The re-render an applied closure asks for (``res.render_floors``), from the graph's
        poses as that closure left them (call it before the next keyframe's :meth:`process`)."""
        t0 = self._now()
        grids = {f: self.render(f) for f in res.render_floors}
        return RenderResult(res.job_id, grids, self._now() - t0)

    def _sync_poses(self) -> None:
        poses = self.graph.poses
        for n in self.nodes:
            p = poses.get(n.id)
            if p is not None:
                n.pose_xy_theta = np.asarray(p, float).copy()

    def _render_pts(self, n: GraphKeyframe) -> np.ndarray:
        if n.render_pts is None:
            rmax = float(getattr(self.slam_cfg, "integrate_max_range_m", 0.0) or 0.0)
            pts = n.points_xy_m
            n.render_pts = pts[np.hypot(pts[:, 0], pts[:, 1]) <= rmax] if (rmax > 0 and len(pts)) else pts
        return n.render_pts

    def render(self, floor: int):
        """A new layer grid of ``floor`` from its integrated keyframes at their graph poses.

        Incremental (``rerender_incremental``): the backend keeps its own grid of each floor; a
        keyframe whose farthest point moved at least ``rerender_min_shift_m`` since its insertion
        is taken out at the old pose (weight -1: exact, the log-odds are unclamped) and inserted at
        the new one, new keyframes are inserted, the others stay; when more than half of the
        inserted keyframes moved, the floor is rendered from scratch (cheaper). A copy is returned
        (the front end integrates further scans into it)."""
        cfg = self.cfg
        nodes = [n for n in self.nodes if n.floor == floor and n.integrated and len(n.points_xy_m)]
        g = self._floor_grids.get(floor) if cfg.rerender_incremental else None
        moved, new = [], []
        if g is not None:
            for n in nodes:
                if n.rendered_pose is None:
                    new.append(n)
                    continue
                pts = self._render_pts(n)
                reach = float(np.max(np.hypot(pts[:, 0], pts[:, 1]))) if len(pts) else 0.0
                d = n.pose_xy_theta - n.rendered_pose
                shift = math.hypot(d[0], d[1]) + reach * abs(float(wrap_angle(d[2])))
                if shift >= cfg.rerender_min_shift_m:
                    moved.append(n)
            if 2 * len(moved) > len(nodes) - len(new):
                g = None
        if g is None:
            g = self.new_grid()
            for n in self.nodes:
                if n.floor == floor:
                    n.rendered_pose = None
            moved, new = [], nodes
            self.render_counts["full"] += 1
        else:
            self.render_counts["incremental"] += 1
            for n in moved:
                pts = self._render_pts(n)
                g.integrate_scan(n.rendered_pose, pts, weight=-1.0)
                g.integrate_scan(n.pose_xy_theta, pts)
                n.rendered_pose = n.pose_xy_theta.copy()
            _snap_zeros(g)
        for n in new:
            g.integrate_scan(n.pose_xy_theta, self._render_pts(n))
            n.rendered_pose = n.pose_xy_theta.copy()
        self.render_counts["inserted"] += len(new)
        self.render_counts["moved"] += len(moved)
        self.render_counts["kept"] += len(nodes) - len(new) - len(moved)
        if cfg.rerender_incremental:
            self._floor_grids[floor] = g
            return copy.deepcopy(g)
        return g


def _snap_zeros(g) -> None:
    """After scans were taken out: float32 rounding leaves ~1e-7 where a cell's only scans were
    the ones removed; such cells are unknown again (exactly 0). A sum of hits and misses is never
    that small, so no observed cell is touched."""
    lo = g.log_odds
    lo[np.abs(lo) < 1e-5] = 0.0
    if getattr(g, "hit_weight", None) is not None:
        gone = np.abs(g.hit_weight) < 1e-3
        g.hit_weight[gone] = 0.0
        g.hit_sum_m[gone] = 0.0
