"""Online SLAM hook of the companion pipeline: scan-to-map matching on a multi-layer occupancy map
(paper Sect. II-C "SLAM" and III-B: one map per floor, the SLAM pose fed back into EKF 1 as a
delayed update).

:class:`OnlineSlam` implements :class:`companion.pipeline.SlamHook`. Every ``update_every``-th
matched scan (40 Hz laser: 10 Hz):

1. the projected, de-skewed level-frame points of the scan (``OdometryStep.points_xy_m``)
   within ``max_range_m`` (the laser's 30 m: along a corridor only its far end and the rooms
   seen through doorways fix the along-corridor position) are aligned to the current floor's layer by the correlative matcher
   (:mod:`companion.slam.correlative_matcher`: exact branch-and-bound window search around the
   EKF 1 prediction, default +-0.3 m and +-10 deg, on the distance-transform cost map of the
   layer's obstacles, measured to the cells' mean hit points (sub-cell: a wall on a cell
   boundary does not snap half a cell to one side), then Levenberg-Marquardt refinement);
2. the matched pose, with its covariance (default ``cov_model = hessian``: the point-to-wall
   information of the scan, :func:`alignment_covariance`, large along a featureless corridor
   where the matcher's score surface of +-3 cells cannot tell, inflated ``cov_inflation`` for
   the errors the points, and the consecutive corrections, share through the map; plus a
   floor), is returned as a
   :class:`companion.pipeline.Correction` stamped with the scan's pose time: EKF 1 applies it as a
   delayed update (``PoseEkf.correct``);
3. a well-matched scan (or any while the layer is too empty to match) is integrated into the
   layer at EKF 1's posterior pose (:func:`fused_pose`: a match sliding along a corridor moves it
   only as far as its covariance allows), without the end points the tilt puts more than
   ``max_integrate_dz_m`` off the flight height (window sills, slab edges) and not while
   climbing or descending faster than ``max_integrate_vz_m_s`` (the slab edges of a stairwell
   are not walls), nor while EKF 1's posterior position std exceeds
   ``integrate_max_std_m`` (motion onset, a featureless corridor: a scan written at an uncertain pose moves the walls
   it adds and the map then holds the pose there; at most ``integrate_gap_m`` without one);
   a keyframe (pose, points, layer, and the nearest camera image) is kept for
   loop closure.

Floor events (:meth:`on_floor`) select the layer; with ``floor_elevation`` (the altitude
filter's elevation of a floor index) each update also follows the estimator's refinements of the
current floor's elevation (a provisional storey fixed once its surface is seen, no event) (:mod:`companion.slam.multilayer_map`). With
``localise_only`` (a map loaded from disk), the hook matches and corrects but integrates nothing
and opens no layer.

Pure numpy; time is the samples' ``t_s``.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from pydantic import Field

from companion.estimation.icp import downsample_by_arc, project_degenerate
from companion.estimation.icp import scan_normals as line_normals
from companion.slam.correlative_matcher import CorrelativeMatcher, MatcherConfig, adaptive_voxel_filter, voxel_filter
from companion.slam.cost_map import CostMap
from companion.slam.multilayer_map import Layer, MultiLayerMap
from companion.slam.online_loop_closure import OnlineLoopClosureConfig
from floorhop.config import Section, param
from floorhop.geometry import se2_between

log = logging.getLogger(__name__)


class SlamConfig(Section):
    """Online SLAM (multi-layer map, scan-to-map corrections into EKF 1)."""

    enabled: bool = param(True, "run online SLAM (map per floor, corrections into EKF 1)")
    map_file: str = param("", "a saved map index (map_index.yaml) to localise in: localisation only, nothing integrated")
    resolution_m: float = param(0.05, "map cell size", "m", ge=0.005, le=1.0)
    p_hit: float = param(0.7, "occupancy probability of a beam end cell", "", ge=0.51, le=0.99)
    p_miss: float = param(0.4, "occupancy probability of a crossed cell", "", ge=0.01, le=0.49)
    occupied_logodds: float = param(0.0, "cells above this log-odds are obstacles of the cost map", "", ge=-5.0, le=10.0)
    same_floor_m: float = param(1.0, "a floor within this of a layer's elevation is that layer's floor", "m", ge=0.05)
    update_every: int = param(4, "match every n-th matched scan (40 Hz laser: 10 Hz)", "", ge=1, le=100)
    window_xy_m: float = param(0.3, "half-width of the translation search window", "m", ge=0.0, le=5.0)
    window_theta_deg: float = param(10.0, "half-width of the rotation search window", "deg", ge=0.0, le=90.0)
    sigma_search_m: float = param(0.10, "likelihood field width of the search", "m", ge=0.005, le=2.0)
    sigma_refine_m: float = param(0.05, "likelihood field width of the refinement", "m", ge=0.005, le=2.0)
    max_range_m: float = param(30.0, "points further than this are not matched or integrated (the laser's 30 m: along a 2.4 m corridor only its far end and the rooms seen through doorways fix the along-corridor position; short carried loop of two_floor_loops: ATE 23 cm at 12 m, 18 cm at 30 m; the full carried route slips 0.5-1.8 m in its featureless corridors at any range: 143 / 153 / 159 cm at 12 / 20 / 30 m; docs/BENCHMARKS.md, 'SLAM front end in long corridors')", "m", ge=0.5)
    search_min_points: int = param(150, "adaptive voxel filter: fewest search points", "", ge=3)
    search_max_voxel_m: float = param(0.15, "adaptive voxel filter: largest voxel", "m", ge=0.0)
    min_points: int = param(60, "fewer points than this: the scan is not used", "", ge=3)
    min_map_obstacles: int = param(200, "fewer obstacle cells around the pose: integrate at the prediction, no correction", "", ge=1)
    min_score: float = param(0.35, "a match scoring below this (normalised) gives no correction", "", ge=0.0, le=1.0)
    cov_floor_m: float = param(0.01, "translation std added to every correction", "m", ge=0.0)
    cov_floor_deg: float = param(0.2, "yaw std added to every correction", "deg", ge=0.0)
    cov_model: str = param("hessian", "correction covariance: hessian (point-to-wall information of the matched scan: large along a corridor) or score (the matcher's score surface, +-3 cells)", pattern="^(hessian|score)$")
    cov_point_sigma_m: float = param(0.02, "hessian covariance: std of one point's distance to its wall", "m", ge=1e-4)
    cov_inflation: float = param(100.0, "hessian covariance: variance multiplier: the points' errors are not independent (map, attitude; x10) and neither are consecutive corrections (10 Hz against the same map cells, the poses they were integrated at: x10 more, one independent correction per second); at 10, EKF 1 took ten a second as independent, claimed 4 mm while 7 cm off and followed the map's own drift along a corridor (two_floor_return seed 3)", "", ge=1.0)
    cov_inlier_m: float = param(0.1, "hessian covariance: points this close to an obstacle inform the match", "m", ge=0.005)
    integrate_matched_only: bool = param(True, "integrate only scans whose match was good (or while the layer has too few obstacles to match)")
    max_integrate_dz_m: float = param(0.25, "integrate only end points the tilt (roll, pitch) leaves within this of the flight height: the map is the slice at that height, a tilted beam far off hits a sill or a slab edge (0: all)", "m", ge=0.0)
    integrate_max_std_m: float = param(0.015, "integrate only while EKF 1's posterior position std (largest, after this scan's correction) is at most this: a scan written at an uncertain pose (motion onset, a featureless stretch) moves the walls it adds, and the map then holds the pose there (0: off). SITL two_floor_loops_large seed 1: max estimate error 0.40 m, return 0.19 m with it; without it the estimate left by 0.6 m on floor 1 and the vehicle hit a wall. Short carried loop ATE 14.2 cm (off: 18.1); but the full carried route 262 cm (off: 159), docs/BENCHMARKS.md, 'SLAM front end in long corridors'", "m", ge=0.0)
    integrate_gap_m: float = param(3.0, "with integrate_max_std_m: integrate anyway once the pose is this far from the last integrated one (the map must grow)", "m", ge=0.0)
    integrate_max_range_m: float = param(0.0, "integrate only end points this close (0: max_range_m); matching still uses max_range_m", "m", ge=0.0)
    map_margin_m: float = param(0.5, "extra cost-map border around the reach of the scan", "m", ge=0.0)
    integrate_distance_m: float = param(0.1, "integrate a scan once the pose moved this far from the last integrated one", "m", ge=0.0)
    integrate_angle_deg: float = param(3.0, "or turned this much", "deg", ge=0.0)
    integrate_interval_s: float = param(1.0, "or this long after the last integration (hover)", "s", ge=0.0)
    integrate_voxel_m: float = param(0.025, "voxel filter of the integrated end points (0: all)", "m", ge=0.0)
    cost_map_refresh_m: float = param(1.0, "rebuild the cost map when the pose is this far from its centre", "m", ge=0.0)
    cost_map_refresh_s: float = param(0.5, "or when it is this old (new obstacles integrated)", "s", ge=0.0)
    max_integrate_vz_m_s: float = param(0.25, "no integration while the vertical speed exceeds this", "m/s", ge=0.0)
    keyframe_distance_m: float = param(0.5, "a scan this far from the last keyframe becomes one", "m", ge=0.0)
    keyframe_angle_deg: float = param(15.0, "a scan turned this much from the last keyframe becomes one", "deg", ge=0.0)
    image_max_dt_s: float = param(0.5, "a camera image this close in time is attached to a keyframe", "s", ge=0.0)
    save_interval_s: float = param(5.0, "write the maps into --out this often (wall time; and at exit)", "s", ge=0.1)
    publish_rate_hz: float = param(1.0, "publish each layer on companion/map/<floor> at most this often", "Hz", ge=0.0, le=20.0)
    loop_closure: OnlineLoopClosureConfig = Field(default_factory=OnlineLoopClosureConfig, description="loop closure during flight (companion/slam/online_loop_closure.py)")


@dataclass
class SlamKeyframe:
    """A keyframe for loop closure: map pose (x, y, psi) on layer ``layer_id``, level-frame scan
    points (float32, x fwd, y right) and the camera image nearest in time (or None)."""

    id: int
    t_s: float
    layer_id: int
    pose_xy_psi: np.ndarray
    points_xy_m: np.ndarray
    image: object | None = None
    image_t_s: float = float("nan")


@dataclass
class SlamUpdate:
    """What one update did: ``matched`` (a correction was made), the score, pose, ``integrated``."""

    t_s: float
    layer_id: int
    matched: bool
    score: float
    pose_xy_psi: np.ndarray
    integrated: bool


def crop_cost_map(layer: Layer, lo_xy_m: np.ndarray, hi_xy_m: np.ndarray, occupied_logodds: float) -> CostMap | None:
    """Cost map of the layer's obstacles in the box ``lo_xy_m`` .. ``hi_xy_m`` (map frame, m),
    clipped to the grid (None when the grid is empty or the box misses it)."""
    g = layer.grid
    if g.shape[0] == 0:
        return None
    lo = np.maximum(np.asarray(lo_xy_m, float), g.origin_xy_m)
    hi = np.minimum(np.asarray(hi_xy_m, float), g.origin_xy_m + np.array(g.shape[::-1]) * g.resolution_m - 1e-6)
    if np.any(hi <= lo):
        return None
    crop, origin = g.crop(lo, hi)
    # sub-cell hit positions when the grid keeps them (walls where they were seen, not at centres)
    return CostMap.from_log_odds(crop, g.resolution_m, origin, occupied_logodds, obstacle_offset_m=g.crop_hit_offsets(lo, hi))


def scan_normals(points_xy_m: np.ndarray, max_gap_m: float = 0.2) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (N, 2) of scan points in beam order from their two neighbours, and a mask of
    the points that have both neighbours within ``max_gap_m``."""
    p = np.asarray(points_xy_m, dtype=np.float64)
    n = np.zeros_like(p)
    ok = np.zeros(len(p), dtype=bool)
    if len(p) < 3:
        return n, ok
    t = p[2:] - p[:-2]
    gap = np.maximum(np.hypot(*(p[2:] - p[1:-1]).T), np.hypot(*(p[1:-1] - p[:-2]).T))
    ln = np.hypot(t[:, 0], t[:, 1])
    ok[1:-1] = (gap <= max_gap_m) & (ln > 1e-9)
    n[1:-1] = np.stack([-t[:, 1], t[:, 0]], axis=1) / np.maximum(ln, 1e-9)[:, None]
    return n, ok


def alignment_covariance(cost_map: CostMap, points_xy_m: np.ndarray, pose_xy_psi: np.ndarray, sigma_m: float,
                         inflation: float, inlier_m: float, prior_m: float = 1.0, prior_rad: float = 0.2,
                         degeneracy_ratio: float = 0.02, spacing_m: float = 0.05, normal_neighbours: int = 3) -> np.ndarray:
    """Covariance (3x3: x, y, psi) of a matched pose from the point-to-wall information of its
    scan (as point-to-line ICP): each end point within ``inlier_m`` of an obstacle of the cost map
    constrains the pose along its normal (from its neighbours in the scan) with std ``sigma_m``;
    the information, divided by ``inflation``, plus a weak prior (``prior_m``, ``prior_rad``),
    inverted. Along a featureless corridor the information is small and the variance large,
    where the matcher's score surface (a few cells around its best pose) cannot tell.

    The points are thinned to one per ``spacing_m`` of scan path and each normal is the line
    through ``normal_neighbours`` points each side (as the ICP's): normals from the two nearest
    neighbours are noisy enough (range noise over centimetres) to give a featureless corridor
    a false centimetre along itself. Degenerate geometry (translation eigenvalue ratio below
    ``degeneracy_ratio``) has its weakest direction projected out: there only the prior
    (``prior_m``) remains, so EKF 1 keeps that direction on the odometry."""
    p = downsample_by_arc(np.asarray(points_xy_m, dtype=np.float64), spacing_m)
    c, s = math.cos(pose_xy_psi[2]), math.sin(pose_xy_psi[2])
    w = p @ np.array([[c, s], [-s, c]]) + pose_xy_psi[:2]
    d, _, inside = cost_map.distance_and_gradient(w)
    n, ok = line_normals(p, normal_neighbours, 0.3)
    sel = ok & inside & (d <= inlier_m)
    nm = n[sel] @ np.array([[c, s], [-s, c]])  # normals in the map frame
    q = w[sel] - pose_xy_psi[:2]
    J = np.column_stack([nm, nm[:, 1] * q[:, 0] - nm[:, 0] * q[:, 1]])  # d(n . (R p + t)) / d(x, y, psi)
    H, _, _ = project_degenerate(J.T @ J / (sigma_m * sigma_m * inflation), degeneracy_ratio)
    H = H + np.diag([prior_m ** -2, prior_m ** -2, prior_rad ** -2])
    return np.linalg.inv(H)


def fused_pose(pred_xy_psi: np.ndarray, pred_cov: np.ndarray, z_xy_psi: np.ndarray, z_cov: np.ndarray) -> np.ndarray:
    """The Kalman update of the predicted pose by a pose measurement of the same time (both 3x3
    covariances): what EKF 1 makes of the correction."""
    P = np.asarray(pred_cov, dtype=float)
    nu = np.asarray(z_xy_psi, dtype=float) - pred_xy_psi
    nu[2] = math.remainder(nu[2], 2 * math.pi)
    if not np.all(np.isfinite(P)):
        return np.asarray(z_xy_psi, dtype=float).copy()
    out = np.asarray(pred_xy_psi, dtype=float) + P @ np.linalg.solve(P + z_cov, nu)
    out[2] = math.remainder(out[2], 2 * math.pi)
    return out


def fused_covariance(pred_cov: np.ndarray, z_cov: np.ndarray) -> np.ndarray:
    """The posterior covariance of :func:`fused_pose` (3x3)."""
    P = np.asarray(pred_cov, dtype=float)
    if not np.all(np.isfinite(P)):
        return np.asarray(z_cov, dtype=float).copy()
    out = P - P @ np.linalg.solve(P + z_cov, P)
    return 0.5 * (out + out.T)


class OnlineSlam:
    """The pipeline's SLAM hook (see the module docstring). ``layers`` is the map."""

    def __init__(self, cfg: SlamConfig | None = None, layers: MultiLayerMap | None = None,
                 localise_only: bool = False, floor_elevation: Callable[[int], float] | None = None) -> None:
        self.cfg = cfg = cfg or SlamConfig()
        self.floor_elevation = floor_elevation
        self.map = layers or MultiLayerMap(cfg.resolution_m, cfg.p_hit, cfg.p_miss, cfg.same_floor_m)
        self.localise_only = bool(localise_only)
        self.matcher = CorrelativeMatcher(MatcherConfig(
            window_xy_m=cfg.window_xy_m, window_theta_rad=math.radians(cfg.window_theta_deg),
            sigma_search_m=cfg.sigma_search_m, sigma_refine_m=cfg.sigma_refine_m, free_weight=0.0,
            refine_max_shift_m=max(cfg.window_xy_m, 0.05)))
        self.keyframes: list[SlamKeyframe] = []
        self.updates: list[SlamUpdate] = []
        self.counts = {"scans": 0, "updates": 0, "corrections": 0, "low_score": 0, "integrated": 0, "no_layer": 0, "cost_maps": 0, "uncertain": 0, "suspended": 0}
        self._n = 0
        self._image: tuple[float, object] | None = None
        self._cost: tuple[int, np.ndarray, np.ndarray, float, CostMap | None] | None = None  # (layer id, box lo, box hi, t_s, map)
        self._last_integrated: dict[int, tuple[float, np.ndarray]] = {}  # layer id -> (t_s, pose)
        # set by loop closure between its frame correction and its re-rendered layers: the layers
        # are then in the old frame, so scans are neither matched nor integrated (keyframes go on)
        self.suspended = False
        if not localise_only:
            self.map.select(0.0)  # the take-off floor
        elif self.map.layers:
            self.map.current = self.map.layer_at_elevation(0.0) or self.map.layers[0]

    # ------------------------------------------------------------------ hook
    def on_floor(self, event) -> None:
        """A floor event (``companion.estimation.altitude_kf.FloorEvent``): select its layer."""
        self.map.select(float(event.floor_elevation_m), allow_new=not self.localise_only)

    def on_image(self, sample) -> list:
        """Keep the image for the next keyframe (or attach it to the last one if close in time)."""
        self._image = (float(sample.t_s), sample)
        kf = self.keyframes[-1] if self.keyframes else None
        if kf is not None and kf.image is None and abs(kf.t_s - sample.t_s) <= self.cfg.image_max_dt_s:
            kf.image, kf.image_t_s = sample, float(sample.t_s)
        return []

    def on_scan(self, step, estimate, floor_index: int) -> list:
        """One matched scan (``OdometryStep``) with the EKF 1 estimate at its pose time; returns
        the corrections (``companion.pipeline.Correction``) for EKF 1."""
        from companion.pipeline import Correction  # the hook's output type (pure module; late import: no cycle)

        self.counts["scans"] += 1
        self._n += 1
        if not step.ok or (self._n - 1) % self.cfg.update_every:
            return []
        if self.floor_elevation is not None:  # the estimator refines a floor's elevation without an event
            self.map.select(float(self.floor_elevation(floor_index)), allow_new=not self.localise_only)
        layer = self.map.current
        if layer is None:
            self.counts["no_layer"] += 1
            return []
        pts = np.asarray(step.points_xy_m, dtype=np.float64).reshape(-1, 2)
        r = np.hypot(pts[:, 0], pts[:, 1])
        pts = pts[(r <= self.cfg.max_range_m) & np.isfinite(r)]
        if len(pts) < self.cfg.min_points:
            return []
        pred = np.asarray(estimate.pose_xy_psi, dtype=float)
        vz = float(estimate.velocity_ned_m_s[2]) if np.isfinite(estimate.velocity_ned_m_s[2]) else 0.0
        if self.suspended:
            self.counts["suspended"] += 1
            self.updates.append(SlamUpdate(float(step.t_s), layer.id, False, float("nan"), pred.copy(), False))
            self._maybe_keyframe(float(step.t_s), layer, pred, pts)
            return []
        z, cov, score, matched = self._match(float(step.t_s), layer, pts, pred)
        self.counts["updates"] += 1
        out = []
        pose = pred
        if matched:
            out.append(Correction(float(step.t_s), z.copy(), cov))
            self.counts["corrections"] += 1
            # the map pose is EKF 1's posterior (the correction is of this very scan): a match
            # sliding along a corridor moves it only as far as its covariance allows
            pose = fused_pose(pred, estimate.pose_cov_xy_psi, z, cov)
            post_cov = fused_covariance(estimate.pose_cov_xy_psi, cov)
        else:
            post_cov = np.asarray(estimate.pose_cov_xy_psi, dtype=float)
        bootstrap = z is pred and cov is None and np.isnan(score)  # too few obstacles on the layer to match
        integrate = (not self.localise_only and abs(vz) <= self.cfg.max_integrate_vz_m_s
                     and (matched or bootstrap or not self.cfg.integrate_matched_only)
                     and self._wants_integration(float(step.t_s), layer, pose)
                     and (bootstrap or self._confident(layer, pose, post_cov)))
        if integrate:
            v = self.cfg.integrate_voxel_m
            ip = pts
            if self.cfg.integrate_max_range_m > 0:
                ip = ip[np.hypot(ip[:, 0], ip[:, 1]) <= self.cfg.integrate_max_range_m]
            if self.cfg.max_integrate_dz_m > 0 and np.all(np.isfinite(estimate.rpy_rad[:2])):
                # height of a level-frame end point (x fwd, y right) above/below the laser's plane
                dz = -ip[:, 0] * math.tan(estimate.rpy_rad[1]) + ip[:, 1] * math.tan(estimate.rpy_rad[0])
                ip = ip[np.abs(dz) <= self.cfg.max_integrate_dz_m]
            layer.grid.integrate_scan(pose, voxel_filter(ip, v) if v > 0 else ip)
            layer.scans += 1
            self.counts["integrated"] += 1
            self._last_integrated[layer.id] = (float(step.t_s), pose.copy())
        self.updates.append(SlamUpdate(float(step.t_s), layer.id, matched, score, pose.copy(), integrate))
        self._maybe_keyframe(float(step.t_s), layer, pose, pts)
        return out

    # ------------------------------------------------------------------ internals
    def _wants_integration(self, t_s: float, layer: Layer, pose: np.ndarray) -> bool:
        cfg = self.cfg
        last = self._last_integrated.get(layer.id)
        if last is None:
            return True
        d = se2_between(last[1], pose)
        return (math.hypot(d[0], d[1]) >= cfg.integrate_distance_m or abs(d[2]) >= math.radians(cfg.integrate_angle_deg)
                or t_s - last[0] >= cfg.integrate_interval_s)

    def _confident(self, layer: Layer, pose: np.ndarray, cov: np.ndarray) -> bool:
        """The pose is sure enough to write the map (``integrate_max_std_m``), or the map must grow."""
        cfg = self.cfg
        if cfg.integrate_max_std_m <= 0:
            return True
        c2 = np.asarray(cov, dtype=float)[:2, :2]
        if not np.all(np.isfinite(c2)) or math.sqrt(max(float(np.linalg.eigvalsh(c2)[-1]), 0.0)) <= cfg.integrate_max_std_m:
            return True
        last = self._last_integrated.get(layer.id)
        if last is None or math.hypot(*(pose[:2] - last[1][:2])) >= cfg.integrate_gap_m:
            return True
        self.counts["uncertain"] += 1
        return False

    def invalidate_cost_map(self) -> None:
        """Drop the cached cost map (a layer was re-rendered, e.g. after a loop closure)."""
        self._cost = None

    def cost_map(self, t_s: float, layer: Layer, centre_xy_m: np.ndarray, reach_xy_m: np.ndarray | None = None) -> CostMap | None:
        """The cost map around ``centre_xy_m`` on ``layer``: cached (the matcher then reuses its
        branch-and-bound pyramid) until it is ``cost_map_refresh_s`` old, the layer changes, or
        the scan leaves it. With ``reach_xy_m`` (the scan's end points in the map frame at the
        prediction) it covers their bounding box plus window + margin + refresh distance, and a
        scan whose box (plus window + margin) is not inside it rebuilds it: along a corridor a
        strip, not the square of ``max_range_m`` (30 m: 64 x 64 m, 80 ms a rebuild). Without
        ``reach_xy_m``, the square of ``max_range_m`` + window + margin + refresh distance,
        rebuilt when the pose is ``cost_map_refresh_m`` from its centre."""
        cfg = self.cfg
        c = self._cost
        centre = np.asarray(centre_xy_m, float)
        pad = cfg.window_xy_m + cfg.map_margin_m
        if reach_xy_m is not None and len(reach_xy_m):
            r_lo = np.minimum(reach_xy_m.min(0), centre) - pad
            r_hi = np.maximum(reach_xy_m.max(0), centre) + pad
        else:
            r_lo = r_hi = None
        stale = c is None or c[0] != layer.id or t_s - c[3] >= cfg.cost_map_refresh_s or t_s < c[3]
        if not stale:
            if r_lo is not None:
                stale = bool(np.any(r_lo < c[1]) or np.any(r_hi > c[2]))
            else:
                stale = float(np.hypot(*(centre - 0.5 * (c[1] + c[2])))) > cfg.cost_map_refresh_m
        if stale:
            if r_lo is not None:
                lo, hi = r_lo - cfg.cost_map_refresh_m, r_hi + cfg.cost_map_refresh_m
            else:
                half = cfg.max_range_m + pad + cfg.cost_map_refresh_m
                lo, hi = centre - half, centre + half
            cm = crop_cost_map(layer, lo, hi, cfg.occupied_logodds)
            self.counts["cost_maps"] += 1
            self._cost = c = (layer.id, lo, hi, t_s, cm)
        return c[4]

    def _match(self, t_s: float, layer: Layer, pts: np.ndarray, pred: np.ndarray):
        cfg = self.cfg
        c, s = math.cos(pred[2]), math.sin(pred[2])
        reach = pts @ np.array([[c, s], [-s, c]]) + pred[:2]  # the scan in the map frame at the prediction
        cm = self.cost_map(t_s, layer, pred[:2], reach)
        if cm is None or cm.n_obstacles < cfg.min_map_obstacles:
            return pred, None, float("nan"), False
        search = adaptive_voxel_filter(pts, cfg.search_min_points, cfg.search_max_voxel_m)
        mr = self.matcher.match(cm, search, pred, pts)
        score = float(mr.search.score_norm)
        if score < cfg.min_score or not np.all(np.isfinite(mr.covariance)):
            self.counts["low_score"] += 1
            return pred, None, score, False
        fl = np.array([cfg.cov_floor_m ** 2, cfg.cov_floor_m ** 2, math.radians(cfg.cov_floor_deg) ** 2])
        z = np.asarray(mr.pose_xy_theta, dtype=float)
        c = mr.covariance
        if cfg.cov_model == "hessian":
            c = alignment_covariance(cm, pts, z, cfg.cov_point_sigma_m, cfg.cov_inflation, cfg.cov_inlier_m)
        cov = 0.5 * (c + c.T) + np.diag(fl)
        return z, cov, score, True

    def _maybe_keyframe(self, t_s: float, layer: Layer, pose: np.ndarray, pts: np.ndarray) -> None:
        cfg = self.cfg
        last = self.keyframes[-1] if self.keyframes else None
        if last is not None and last.layer_id == layer.id:
            d = se2_between(last.pose_xy_psi, pose)
            if math.hypot(d[0], d[1]) < cfg.keyframe_distance_m and abs(d[2]) < math.radians(cfg.keyframe_angle_deg):
                return
        kf = SlamKeyframe(len(self.keyframes), t_s, layer.id, pose.copy(), pts.astype(np.float32))
        if self._image is not None and abs(self._image[0] - t_s) <= cfg.image_max_dt_s:
            kf.image, kf.image_t_s = self._image[1], self._image[0]
        self.keyframes.append(kf)
