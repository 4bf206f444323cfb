"""Loop closure over the keyframes of :mod:`companion.slam.scan_to_map` (paper Sect. III-C).

Candidates come from pose-graph proximity: earlier keyframes (not among the most recent
``min_gap_keyframes``) within ``radius = min(k * sigma + base, max)`` of the new keyframe, sigma
being the translation uncertainty accumulated along the odometry chain between the two (the sum
of the matched edges' covariances). Each candidate is verified by matching the new keyframe's
scan against a local map built from the old keyframe's neighbour keyframes (at their current
graph poses), with the correlative matcher over a wide window around the graph's pose. The
window is searched as a grid of tiles, so besides the best pose we also get the best pose of every
other tile: the *second-best distinct peak*. Acceptance (all must hold): normalised score above
``min_score``, refined overlap (mean likelihood of the end points) above ``min_overlap``, enough
points, the second distinct peak clearly below the best (``max_second_ratio``), and the
correction within the graph's uncertainty.

Cost (issue 6): the local maps are sums of keyframe scans ray-traced once each
(:mod:`companion.slam.scan_raster`, ``raster_cache_keyframes``), and the tiles are searched by
branch and bound over rotation and translation (:mod:`companion.slam.multires_matcher`,
``multires_search``) with thresholds: only tile bests that can pass ``min_score`` or make the
best ambiguous are looked for. The decision and the accepted pose are those of the per-tile
exhaustive search (``multires_search: false``, ``raster_cache_keyframes: 0``: the reference).

An accepted match gives a loop constraint (relative
pose of the new keyframe in the old one's frame, with covariance) for
:class:`companion.slam.pose_graph.PoseGraph`.

:class:`LoopCloser` drives it: ``add_keyframes(slam)`` after each scan adds new keyframes to
the graph, tries closures, and on acceptance optimises, writes the poses back into the front
end (``set_keyframe_pose``) and rebuilds its local map.

Pure numpy/gtsam; no clock, no I/O.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from companion.slam.correlative_matcher import CorrelativeMatcher, MatcherConfig, SearchResult
from companion.slam.cost_map import CostMap
from companion.slam.occupancy_grid import OccupancyGrid
from floorhop.config import Section, param
from floorhop.geometry import se2_between, wrap_angle

log = logging.getLogger(__name__)


class LoopClosureConfig(Section):
    """Loop-closure detection and verification parameters."""

    min_gap_keyframes: int = param(40, "candidates are not among this many most recent keyframes", ge=1)
    check_every_keyframes: int = param(3, "try closures on every n-th keyframe", ge=1)
    cooldown_keyframes: int = param(0, "no check for this many keyframes after an accepted closure", ge=0)
    max_candidates: int = param(2, "candidates verified per check (nearest first, spread in time)", ge=1)
    radius_sigma_k: float = param(3.0, "search radius: this many accumulated sigmas ...", ge=0.0)
    radius_base_m: float = param(1.5, "... plus this constant", unit="m", ge=0.0)
    radius_max_m: float = param(4.0, "search radius cap", unit="m", ge=0.0)
    neighbour_keyframes: int = param(10, "the old keyframe's local map: this many keyframes each side", ge=0)
    window_xy_m: float = param(3.0, "half-width of the verification search window", unit="m", ge=0.1, le=20.0)
    tile_xy_m: float = param(1.0, "half-width of one search tile (the window is a grid of tiles)", unit="m", ge=0.1, le=10.0)
    window_theta_rad: float = param(0.52, "half-width of the rotation window", unit="rad", ge=0.0, le=math.pi)
    angular_step_rad: float = param(0.0, "rotation step of the verification search (0: the front end's)", unit="rad", ge=0.0, le=0.2)
    min_score: float = param(0.60, "accept: normalised search score at least this", ge=0.0, le=1.0)
    min_overlap: float = param(0.55, "accept: mean likelihood of the refined end points at least this", ge=0.0, le=1.0)
    min_points: int = param(60, "accept: at least this many scan end points", ge=3)
    max_second_ratio: float = param(0.85, "accept: second distinct peak's score below this share of the best", ge=0.0, le=1.0)
    distinct_xy_m: float = param(0.4, "a peak this far from the best is distinct ...", unit="m", ge=0.0)
    distinct_theta_rad: float = param(0.15, "... or turned this much", unit="rad", ge=0.0)
    max_correction_sigma_k: float = param(3.0, "accept: correction within k sigmas + max_correction_base_m", ge=0.0)
    max_correction_base_m: float = param(1.5, "... plus this constant", unit="m", ge=0.0)
    max_correction_theta_rad: float = param(math.pi, "accept: heading correction at most this (pi: no bound)", unit="rad",
                                            ge=0.0, le=math.pi)
    cov_scale: float = param(4.0, "loop edge covariance: matcher covariance times this ...", ge=0.0)
    cov_floor_xy_m: float = param(0.03, "... plus this sigma on x and y", unit="m", ge=0.0)
    cov_floor_theta_rad: float = param(0.01, "... and this sigma on the heading", unit="rad", ge=0.0)
    odom_cov_floor_xy_m: float = param(0.01, "odometry edge covariance floor (sigma, x and y)", unit="m", ge=1e-6)
    odom_cov_floor_theta_rad: float = param(0.003, "odometry edge covariance floor (sigma, heading)", unit="rad", ge=1e-7)
    raster_cache_keyframes: int = param(200, "local maps summed from keyframe scans ray-traced once (this many kept; "
                                        "companion.slam.scan_raster); 0: every local map ray-traced afresh", ge=0)
    multires_search: bool = param(True, "verification search: branch and bound over rotation and translation with thresholds "
                                  "(companion.slam.multires_matcher; the same acceptance as the per-tile exhaustive search)")


@dataclass
class LoopConstraint:
    """A verified closure: pose of keyframe ``j`` (new) in ``i``'s (old) frame and its 3x3 covariance."""

    i: int
    j: int
    z_xy_theta: np.ndarray
    cov: np.ndarray
    score: float
    second_score: float
    overlap: float
    correction_m: float
    max_correction_m: float = math.inf  # the bound it was accepted under
    correction_theta_rad: float = 0.0


def _rot_world_to_frame(theta: float) -> np.ndarray:
    c, s = math.cos(theta), math.sin(theta)
    return np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


class LoopClosureVerifier:
    """Candidate proposal and match verification over a list of keyframes.

    ``match_inputs``: the front end's ``ScanToMapSlam.match_inputs`` (search, refinement and
    free-space points of a scan); ``matcher_config``, ``resolution_m``, ``p_hit``, ``p_miss``,
    ``occupied_logodds``: as the front end's local map.
    """

    def __init__(self, config: LoopClosureConfig, matcher_config: MatcherConfig, match_inputs, resolution_m=0.05,
                 p_hit=0.7, p_miss=0.4, occupied_logodds=0.0, map_margin_m=1.0) -> None:
        self.config = cfg = config
        self.matcher = CorrelativeMatcher(matcher_config.model_copy(update={
            "window_xy_m": cfg.tile_xy_m, "window_theta_rad": cfg.window_theta_rad,
            "prior_translation_weight": 0.0, "prior_rotation_weight": 0.0,
            "angular_step_rad": cfg.angular_step_rad or matcher_config.angular_step_rad}))
        self._match_inputs = match_inputs
        self._grid_args = (resolution_m, p_hit, p_miss)
        self._occ = occupied_logodds
        self._margin = map_margin_m
        n = max(int(math.ceil((cfg.window_xy_m - cfg.tile_xy_m) / (2 * cfg.tile_xy_m))), 0)
        offs = np.arange(-n, n + 1) * 2 * cfg.tile_xy_m
        self._tiles = np.array([(x, y) for y in offs for x in offs])
        self.rasters = None
        if cfg.raster_cache_keyframes > 0:
            from companion.slam.scan_raster import ScanRasterCache

            self.rasters = ScanRasterCache(resolution_m, p_hit, p_miss, cfg.raster_cache_keyframes)

    # ---- candidates -----------------------------------------------------------------------
    def radius(self, sigma_m: float) -> float:
        c = self.config
        return min(c.radius_sigma_k * sigma_m + c.radius_base_m, c.radius_max_m)

    def candidates(self, poses: np.ndarray, cum_var_xy: np.ndarray, new_id: int,
                   floors: np.ndarray | None = None) -> list[int]:
        """Earlier keyframes near keyframe ``new_id`` (poses (K, 3), cumulative translation
        variance (K,) along the chain), nearest first, at least ``min_gap_keyframes`` apart;
        with ``floors`` (K,) only those on the new keyframe's floor."""
        c = self.config
        last = new_id - c.min_gap_keyframes
        if last < 0:
            return []
        d = np.hypot(*(poses[: last + 1, :2] - poses[new_id, :2]).T)
        if floors is not None:
            floors = np.asarray(floors)
            d = np.where(floors[: last + 1] == floors[new_id], d, np.inf)
        sigma = np.sqrt(np.maximum(cum_var_xy[new_id] - cum_var_xy[: last + 1], 0.0))
        r = np.minimum(c.radius_sigma_k * sigma + c.radius_base_m, c.radius_max_m)
        ok = np.flatnonzero(d <= r)
        out: list[int] = []
        for i in ok[np.argsort(d[ok])]:
            if all(abs(int(i) - o) >= c.min_gap_keyframes for o in out):
                out.append(int(i))
            if len(out) >= c.max_candidates:
                break
        return out

    # ---- verification ---------------------------------------------------------------------
    def local_map(self, keyframes, old_id: int, new_id: int, centre_xy: np.ndarray, reach_m: float) -> CostMap | None:
        """Cost map of the old keyframe's neighbours (ids older than the recent window only; when
        keyframes have a ``floor``, only those on the old keyframe's floor)."""
        c = self.config
        lo, hi = max(0, old_id - c.neighbour_keyframes), min(old_id + c.neighbour_keyframes, new_id - c.min_gap_keyframes)
        floor = getattr(keyframes[old_id], "floor", None)
        ids = [k for k in range(lo, hi + 1) if getattr(keyframes[k], "floor", None) == floor]
        if not ids:
            return None
        half = reach_m + c.window_xy_m + self._margin
        res = self._grid_args[0]
        if self.rasters is not None:
            rs = [self.rasters.get(k, keyframes[k].pose_xy_theta, keyframes[k].points_xy_m) for k in ids]
            crop, origin = self.rasters.crop(rs, centre_xy - half, centre_xy + half)
        else:
            g = OccupancyGrid(*self._grid_args)
            for k in ids:
                g.integrate_scan(keyframes[k].pose_xy_theta, keyframes[k].points_xy_m)
            crop, origin = g.crop(centre_xy - half, centre_xy + half)
        cm = CostMap.from_log_odds(crop, res, origin, self._occ)
        return cm if cm.n_obstacles > 0 else None

    def _tile_bests(self, cm: CostMap, search_pts, pred, free_pts=None) -> list[tuple[SearchResult, np.ndarray]]:
        """The best pose of every tile of the window (exhaustive over the window, per tile; the
        reference), with the tile's prediction, in tile order."""
        out = []
        for off in self._tiles:
            p = pred + np.array([off[0], off[1], 0.0])
            out.append((self.matcher.search(cm, search_pts, p, free_pts), p))
        return out

    def _tile_bests_multires(self, cm: CostMap, search_pts, pred) -> list[tuple[SearchResult, np.ndarray]]:
        """The tile bests that can decide the acceptance test, in tile order, found by the
        rotation-and-translation branch and bound (:mod:`companion.slam.multires_matcher`) with
        thresholds: a tile's best is looked for only above ``max_second_ratio`` times the best
        score known so far (or the lowest best that can pass ``min_score``), the centre tile first.
        Every tile best that :meth:`_tile_bests` returns and that can be the best or a rejecting
        second peak is returned, exactly; the others (they can do neither) are left out, so the
        accept/reject decision and the accepted pose are those of :meth:`_tile_bests` (the
        reported second-peak ratio is then a lower bound when below ``max_second_ratio``). An
        empty list: no tile reaches ``min_score``."""
        from companion.slam.multires_matcher import MultiresSearch, search_result

        c = self.config
        pts = np.asarray(search_pts, dtype=np.float32).reshape(-1, 2)
        n = len(pts)
        n_xy, d_theta, _ = self.matcher._window(cm, pts)
        ms = MultiresSearch(self.matcher, cm, n_xy, self.matcher.config.bnb_greedy_starts)
        preds = [pred + np.array([off[0], off[1], 0.0]) for off in self._tiles]
        rot = ms.rotated(pts, pred, d_theta)  # the tiles differ in translation only
        wins = [ms.window(pts, p, d_theta, rot) for p in preds]
        drops = [w[2] for w in wins]
        out_u8 = ms.outside
        # a passing best has score_all >= s_min: in tile units at least s_min - (its dropped) * outside
        s_min = int(math.ceil(c.min_score * 255.0 * n - 1e-9))
        floor_best = s_min - max(drops) * out_u8
        order = sorted(range(len(preds)), key=lambda t: (float(np.hypot(*self._tiles[t])), t))
        found: dict[int, SearchResult] = {}
        best_so_far = -(1 << 62)
        for t in order:
            thr = int(math.floor(c.max_second_ratio * max(best_so_far, floor_best)))
            hit = ms.search(pts, preds[t], d_theta, lower_bound=thr, window=wins[t])
            if hit is None:
                continue
            found[t] = search_result(self.matcher, cm, hit, pts, preds[t], d_theta, n_xy)
            best_so_far = max(best_so_far, hit.score)
        if not found or max(r.score_norm for r in found.values()) < c.min_score - 1e-12:
            return []
        return [(found[t], preds[t]) for t in sorted(found)]

    def verify(self, keyframes, old_id: int, new_id: int, sigma_m: float) -> LoopConstraint | None:
        """Match keyframe ``new_id``'s scan against ``old_id``'s local map; None if rejected."""
        c = self.config
        new, old = keyframes[new_id], keyframes[old_id]
        pts = new.points_xy_m
        if len(pts) < c.min_points:
            return None
        pred = new.pose_xy_theta
        reach = float(np.max(np.hypot(pts[:, 0], pts[:, 1])))
        cm = self.local_map(keyframes, old_id, new_id, pred[:2], reach)
        if cm is None:
            return None
        _, search_pts, refine_pts, free_pts = self._match_inputs(pts, pred, cm)
        use_free = free_pts is not None and len(free_pts) and self.matcher.config.free_weight > 0
        if c.multires_search and not use_free:
            results = self._tile_bests_multires(cm, search_pts, pred)
        else:
            results = self._tile_bests(cm, search_pts, pred, free_pts)
        if not results:
            log.debug("closure %d->%d rejected: score below %s", old_id, new_id, c.min_score)
            return None
        scores = np.array([r.score for r, _ in results], dtype=float)
        b = int(np.argmax(scores))
        best, best_pred = results[b]
        second = 0.0
        for r, _ in results:
            dxy = math.hypot(*(r.pose_xy_theta[:2] - best.pose_xy_theta[:2]))
            dth = abs(float(wrap_angle(r.pose_xy_theta[2] - best.pose_xy_theta[2])))
            if dxy > c.distinct_xy_m or dth > c.distinct_theta_rad:
                second = max(second, float(r.score))
        ratio = second / max(float(best.score), 1.0)
        pose, overlap = self.matcher.refine(cm, refine_pts, best.pose_xy_theta)
        if math.hypot(*(pose[:2] - best.pose_xy_theta[:2])) > self.matcher.config.refine_max_shift_m:
            pose = best.pose_xy_theta.copy()
        corr = se2_between(pred, pose)
        corr_m = math.hypot(corr[0], corr[1])
        max_corr = c.max_correction_sigma_k * sigma_m + c.max_correction_base_m
        why = None
        if best.score_norm < c.min_score:
            why = f"score {best.score_norm:.2f} < {c.min_score}"
        elif overlap < c.min_overlap:
            why = f"overlap {overlap:.2f} < {c.min_overlap}"
        elif ratio > c.max_second_ratio:
            why = f"ambiguous: second peak {ratio:.2f} of the best"
        elif corr_m > max_corr:
            why = f"correction {corr_m:.2f} m > {max_corr:.2f} m"
        elif abs(float(corr[2])) > c.max_correction_theta_rad:
            why = f"heading correction {math.degrees(abs(float(corr[2]))):.2f} deg > {math.degrees(c.max_correction_theta_rad):.2f} deg"
        if why is not None:
            log.debug("closure %d->%d rejected: %s", old_id, new_id, why)
            return None
        cov_w = self.matcher.covariance(cm, search_pts, best, best_pred)
        rot = _rot_world_to_frame(float(old.pose_xy_theta[2]))
        cov = c.cov_scale * (rot @ cov_w @ rot.T) + np.diag([c.cov_floor_xy_m**2, c.cov_floor_xy_m**2, c.cov_floor_theta_rad**2])
        z = se2_between(old.pose_xy_theta, pose)
        log.debug("closure %d->%d accepted: score %.2f second %.2f overlap %.2f correction %.2f m",
                  old_id, new_id, best.score_norm, ratio, overlap, corr_m)
        return LoopConstraint(old_id, new_id, z, cov, best.score_norm, ratio, overlap, corr_m, max_corr, float(corr[2]))


class LoopCloser:
    """Step object over a :class:`~companion.slam.scan_to_map.ScanToMapSlam`: call
    :meth:`add_keyframes` after each scan; returns the closures accepted in that call."""

    def __init__(self, slam, config: LoopClosureConfig | None = None, optimiser: str = "isam2") -> None:
        self.config = cfg = config or LoopClosureConfig()
        sc = slam.config
        from companion.slam.pose_graph import PoseGraph  # gtsam: imported when a closer is made, not with the config

        self.slam = slam
        self.graph = PoseGraph(optimiser)
        self.verifier = LoopClosureVerifier(cfg, sc.matcher, slam.match_inputs, sc.resolution_m, sc.p_hit, sc.p_miss,
                                            sc.occupied_logodds, sc.map_margin_m)
        self._cum_var: list[float] = []
        self.closures: list[LoopConstraint] = []
        self.verifications = 0

    def _odom_cov(self, cov: np.ndarray) -> np.ndarray:
        c = self.config
        cov = np.where(np.isfinite(cov), cov, 0.0)
        return cov + np.diag([c.odom_cov_floor_xy_m**2, c.odom_cov_floor_xy_m**2, c.odom_cov_floor_theta_rad**2])

    def add_keyframes(self, slam=None) -> list[LoopConstraint]:
        """Add the front end's keyframes not yet in the graph (odometry edges: their matched edge
        from the previous keyframe, covariance floored), try a closure on every
        ``check_every_keyframes``-th; on acceptance optimise and write the poses back."""
        slam = slam or self.slam
        accepted: list[LoopConstraint] = []
        for kf in slam.keyframes[len(self._cum_var):]:
            if kf.id == 0:
                self.graph.add_node(0, kf.pose_xy_theta)
                self._cum_var.append(0.0)
                continue
            cov = self._odom_cov(kf.from_previous_cov)
            self.graph.add_node(kf.id, kf.pose_xy_theta)
            self.graph.add_odometry(kf.id - 1, kf.id, kf.from_previous_xy_theta, cov)
            self._cum_var.append(self._cum_var[-1] + float(cov[0, 0] + cov[1, 1]))
            due = kf.id % self.config.check_every_keyframes == 0
            if due and (not self.closures or kf.id - self.closures[-1].j >= self.config.cooldown_keyframes):
                accepted += self._try_close(slam, kf.id)
        if not accepted:
            self.graph.update()
        return accepted

    def _try_close(self, slam, new_id: int) -> list[LoopConstraint]:
        kfs = slam.keyframes
        poses = np.array([k.pose_xy_theta for k in kfs[: new_id + 1]])
        cum = np.array(self._cum_var[: new_id + 1])
        found = []
        for old_id in self.verifier.candidates(poses, cum, new_id):
            self.verifications += 1
            lc = self.verifier.verify(kfs, old_id, new_id, math.sqrt(max(cum[new_id] - cum[old_id], 0.0)))
            if lc is not None:
                found.append(lc)
                break  # one closure per check: the graph moves, the next candidates would be stale
        for lc in found:
            self.graph.add_loop(lc.i, lc.j, lc.z_xy_theta, lc.cov)
            self.closures.append(lc)
        if found:
            poses = self.graph.update()
            for k, p in poses.items():
                slam.set_keyframe_pose(k, p)
            slam.rebuild_local_map()
        return found
