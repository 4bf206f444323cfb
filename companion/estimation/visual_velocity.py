"""Visual velocity: the camera's optical flow, made metric by the laser's depth (issue #7).

Why: along a featureless corridor the laser match observes nothing along the corridor, so the
inertial velocity filter (``inertial_velocity.py``) has only the rotor drag there, and the drag
measures the speed only as well as the accelerometer's bias is known (about 0.04-0.12 m/s with
the simulator's IMU: up to 0.9 m of drift over one corridor, BENCHMARKS "Sixth session"). The
camera sees the walls, floor and ceiling move past; the laser has just measured how far away
they are. Together they give the velocity along the corridor, independent of the accelerometer.

Per pair of consecutive frames used (every ``frame_stride``-th; ``t0``, ``t1`` at most
``max_interval_s`` apart):

1. the frames are blurred (``blur_sigma_px``: the simulator's point-sampled textures alias);
   corners of frame 0 (Shi-Tomasi, ``cv2.goodFeaturesToTrack``) are tracked into frame 1 with
   pyramidal Lucas-Kanade, and back again; a track whose round trip ends more than
   ``fb_max_px`` from its start is dropped;
2. each corner's depth: its ray (level frame, from the camera centre) is intersected, in plan
   view, with the scan's wall segments (consecutive beams closer than ``max_gap_m`` plus
   ``gap_per_m`` times the range: one surface), the walls taken as vertical; and with the floor
   and the ceiling, level planes at the distances the mirror beams measure (as an optical-flow
   sensor over a range finder does). The nearer of the two is the point: a wall point between
   floor and ceiling, or a floor (ceiling) point short of the wall seen behind it. Without the
   mirrors' distances only wall points within ``wall_band_m`` of the laser's plane are kept.
   Plain corridor walls have few corners near the laser's plane; the floor tiles many;
3. with the rotation between the frames from the autopilot's attitude, the translation is the
   least-squares fit of the reprojection (Gauss-Newton, Huber weights at ``huber_px``, then the
   tracks beyond ``outlier_px`` dropped and the fit repeated);
4. the camera centre's motion gives the body's: ``v`` (level frame at ``t1``: x forward, y right,
   z down) with its covariance from the fit (pixel noise from the residuals, at least
   ``pixel_sigma_px``).

The result is the mean velocity over the interval. Pure numpy/OpenCV: no I/O.

API::

    vv = VisualVelocity(cfg)
    m = vv.process(t_s, image_u8, roll, pitch, yaw, scan_level_xy, scan_beams, laser_z_level,
                   floor_below_m, ceiling_above_m)
    # None for a skipped or first frame, or when too few tracks have depth; else VelocityMeasurement
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import cv2
import numpy as np

from floorhop.config import Section, param
from floorhop.geometry import R_BODY_OPTICAL, euler_to_rot

log = logging.getLogger(__name__)

CANDIDATES = 6  # scan segments tried per ray in ray_scan_depth


class VisualVelocityConfig(Section):
    """The camera (it must describe the same camera as the simulator's ``sensors.camera``) and the
    visual velocity's tracking and fit."""

    enabled: bool = param(True, "fuse the camera's flow with the laser's depth as a velocity measurement into the inertial velocity filter")
    width_px: int = param(376, "image width", "px", ge=8, le=4096)
    height_px: int = param(240, "image height", "px", ge=8, le=4096)
    hfov_deg: float = param(90.0, "horizontal field of view (pinhole, square pixels, principal point at the centre)", "deg", ge=10.0, le=150.0)
    pitch_deg: float = param(0.0, "camera pitch relative to the body's forward axis, positive up", "deg", ge=-90.0, le=90.0)
    offset_frd_m: tuple[float, float, float] = param((0.05, 0.0, 0.03), "camera centre in the body frame (FRD)", "m")
    max_features: int = param(150, "corners tracked per frame pair", "", ge=8, le=2000)
    redetect_below: float = param(0.6, "the tracks of the last pair (the fit's inliers) are tracked on into the next one; new corners are detected (away from them) only when fewer than this share of max_features remain (1: fresh corners every frame)", "", ge=0.0, le=1.0)
    min_tracks: int = param(20, "fewer tracks with depth: no measurement", "", ge=4)
    quality_level: float = param(0.01, "Shi-Tomasi quality level", "", gt=0.0, le=1.0)
    min_distance_px: float = param(10.0, "least distance between corners", "px", ge=1.0)
    lk_window_px: int = param(15, "Lucas-Kanade window", "px", ge=5, le=61)
    lk_levels: int = param(3, "Lucas-Kanade pyramid levels above the image", "", ge=0, le=6)
    fb_max_px: float = param(0.5, "forward-backward track error beyond which a track is dropped", "px", gt=0.0)
    frame_stride: int = param(2, "use every n-th frame (10 Hz camera, 2: a velocity every 0.2 s at half the CPU, as accurate: BENCHMARKS \"Sixth session\")", "", ge=1, le=10)
    max_interval_s: float = param(0.35, "frames further apart are not paired", "s", gt=0.0)
    wall_band_m: float = param(0.5, "without the mirror beams' floor and ceiling distances, a corner's wall point must lie this close to the laser's plane", "m", gt=0.0)
    plane_margin_m: float = param(0.1, "wall points this close to the floor or ceiling, and floor/ceiling points this close to the wall, are not used (the corner where they meet)", "m", ge=0.0)
    max_gap_m: float = param(0.05, "neighbouring beams this close (plus gap_per_m times the range) are one surface", "m", gt=0.0)
    gap_per_m: float = param(0.02, "the surface gap's growth with range", "", ge=0.0)
    max_depth_m: float = param(12.0, "corners farther than this are not used (little parallax)", "m", gt=0.0)
    huber_px: float = param(1.0, "Huber threshold of the reprojection fit", "px", gt=0.0)
    outlier_px: float = param(2.0, "tracks with a larger residual after the first fit are dropped", "px", gt=0.0)
    pixel_sigma_px: float = param(0.3, "least pixel noise assumed for the covariance", "px", gt=0.0)
    scan_age_max_s: float = param(0.1, "the scan giving the depth must be this close to frame 0", "s", gt=0.0)
    blur_sigma_px: float = param(1.0, "Gaussian blur before tracking: the rendered (point-sampled) wall textures alias, which biased the flow by -2 % unblurred, -0.6 % at 1 px", "px", ge=0.0, le=5.0)
    sigma_floor_m_s: float = param(0.01, "least velocity std per axis fused (the flow's residual bias, about 0.5 cm/s at 1 m/s)", "m/s", gt=0.0)
    lag_accel_m_s2: float = param(0.1, "the velocity is fused at the next scan as a delayed measurement (against the filter's velocity at the frames' mid-time): its std grows by this times the lag, for what the accelerometer's prediction over the lag misses", "m/s^2", ge=0.0)


@dataclass
class VelocityMeasurement:
    """Mean velocity over ``t0_s..t1_s`` in the level frame at ``t1_s`` (x forward, y right, z down)."""

    t0_s: float
    t1_s: float
    velocity_m_s: np.ndarray
    covariance: np.ndarray
    tracks: int
    inliers: int
    rms_px: float

    @property
    def t_mid_s(self) -> float:
        return 0.5 * (self.t0_s + self.t1_s)


def ray_scan_depth(c_xy: np.ndarray, d_xy: np.ndarray, pts: np.ndarray, beams: np.ndarray,
                   max_gap_m: float, gap_per_m: float) -> np.ndarray:
    """Plan-view distance along each ray (``c_xy`` (2,) origin, ``d_xy`` (N, 2) unit directions)
    to the scan's surfaces: segments between consecutive beams (``beams`` their indices, ``pts``
    (M, 2) their end points, in beam order) that lie on one surface. NaN where a ray meets none."""
    n = len(d_xy)
    out = np.full(n, np.nan)
    if len(pts) < 2 or n == 0:
        return out
    a, b = pts[:-1], pts[1:]
    seg = b - a
    rng = np.linalg.norm(a - c_xy, axis=1)
    ok = (np.diff(beams) == 1) & (np.linalg.norm(seg, axis=1) <= max_gap_m + gap_per_m * rng)
    if not ok.any():
        return out
    a, seg = a[ok], seg[ok]
    # each segment's azimuth interval from the camera centre; a ray meets the segment whose interval holds its azimuth
    az_a = np.arctan2(a[:, 1] - c_xy[1], a[:, 0] - c_xy[0])
    az_b = np.arctan2(a[:, 1] + seg[:, 1] - c_xy[1], a[:, 0] + seg[:, 0] - c_xy[0])
    lo, hi = np.minimum(az_a, az_b), np.maximum(az_a, az_b)
    wrap = (hi - lo) > math.pi  # a segment behind the camera straddling +-pi: never in the camera's view
    az_r = np.arctan2(d_xy[:, 1], d_xy[:, 0])
    order = np.argsort(lo)
    j_hi = np.searchsorted(lo[order], az_r, side="right")
    best = np.full(n, np.inf)
    # candidates: the intervals starting at or before the azimuth (neighbouring beams' intervals
    # barely overlap: the last few suffice)
    for back in range(1, CANDIDATES + 1):
        k = j_hi - back
        have = k >= 0
        j = order[np.where(have, k, 0)]
        inside = have & ~wrap[j] & (lo[j] <= az_r) & (az_r <= hi[j])
        # c + s d = a + u seg  (Cramer's rule)
        m01, m11 = -seg[j, 0], -seg[j, 1]
        det = d_xy[:, 0] * m11 - m01 * d_xy[:, 1]
        rx, ry = a[j, 0] - c_xy[0], a[j, 1] - c_xy[1]
        with np.errstate(divide="ignore", invalid="ignore"):
            sj = (rx * m11 - m01 * ry) / det
        use = inside & (np.abs(det) >= 1e-12) & (sj > 0.0) & (sj < best)
        best[use] = sj[use]
    hit = np.isfinite(best)
    out[hit] = best[hit]
    return out


class VisualVelocity:
    """See the module docstring. One instance per camera; frames in time order."""

    def __init__(self, cfg: VisualVelocityConfig | None = None):
        self.cfg = cfg = cfg or VisualVelocityConfig()
        self.f = 0.5 * cfg.width_px / math.tan(math.radians(cfg.hfov_deg) / 2.0)
        self.cx, self.cy = (cfg.width_px - 1) / 2.0, (cfg.height_px - 1) / 2.0
        self.R_body_cam = euler_to_rot(0.0, math.radians(cfg.pitch_deg), 0.0) @ R_BODY_OPTICAL
        self.c_body = np.asarray(cfg.offset_frd_m, dtype=float)
        self._prev: tuple | None = None  # (t, image, R_wb, corners (K, 2) px, P_cam (K, 3) or None)
        self._n_seen = 0
        self.counts = {"frames": 0, "measurements": 0, "few_tracks": 0, "few_depths": 0, "no_scan": 0, "gaps": 0, "out_of_order": 0, "wrong_size": 0, "detections": 0}

    # ---------------------------------------------------------------------------- one frame
    def process(self, t_s: float, image: np.ndarray, roll: float, pitch: float, yaw: float,
                scan_level_xy: np.ndarray | None, scan_beams: np.ndarray | None,
                laser_z_level_m: float = 0.0, floor_below_m: float = math.nan,
                ceiling_above_m: float = math.nan) -> VelocityMeasurement | None:
        """Frame at ``t_s`` (uint8 (H, W)) with the attitude at that time (rad; any constant yaw
        offset) and the scan nearest in time (level-frame end points (M, 2) about
        the body origin, the laser's plane ``laser_z_level_m`` below the body origin, beam indices
        (M,); None: no scan), and the floor's and the ceiling's distances below and above the
        laser's plane (the mirror beams; NaN unknown). Returns the velocity over the interval from
        the previous frame, or None."""
        cfg = self.cfg
        self.counts["frames"] += 1
        self._n_seen += 1
        if (self._n_seen - 1) % cfg.frame_stride:
            return None
        img = np.ascontiguousarray(image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_RGB2GRAY))
        if img.shape != (cfg.height_px, cfg.width_px):
            if not self.counts["wrong_size"]:
                log.warning("visual velocity: image %s is not the configured %d x %d (visual_velocity.width_px/height_px): "
                            "frames ignored", img.shape, cfg.height_px, cfg.width_px)
            self.counts["wrong_size"] += 1
            self._prev = None
            return None
        if cfg.blur_sigma_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), cfg.blur_sigma_px)
        R_wb = euler_to_rot(roll, pitch, yaw)
        out = None
        prev = self._prev
        carried = None  # the last pair's inlier tracks in this frame (px), tracked on
        if prev is not None:
            if t_s <= prev[0]:
                self.counts["out_of_order"] += 1
            elif t_s - prev[0] > cfg.max_interval_s:
                self.counts["gaps"] += 1
            elif prev[4] is not None:
                out, carried = self._measure(prev, t_s, img, R_wb)
        corners = self._corners(img, carried)
        P = None
        if scan_level_xy is None or scan_beams is None:
            self.counts["no_scan"] += 1
        else:
            corners, P = self._depths(corners, roll, pitch, scan_level_xy, scan_beams, laser_z_level_m,
                                      floor_below_m, ceiling_above_m)
        self._prev = (t_s, img, R_wb, corners, P)
        return out

    def _corners(self, img, carried):
        """The corners to track from this frame: the carried tracks, topped up with new Shi-Tomasi
        corners at least ``min_distance_px`` from them when fewer than ``redetect_below`` of
        ``max_features`` are left (detection is the largest cost of a frame)."""
        cfg = self.cfg
        have = np.zeros((0, 2), np.float32) if carried is None else carried.astype(np.float32)
        if len(have) >= cfg.redetect_below * cfg.max_features and len(have):
            return have
        self.counts["detections"] += 1
        mask = None
        if len(have):
            mask = np.full(img.shape, 255, np.uint8)
            r = max(int(round(cfg.min_distance_px)), 1)
            for x, y in np.rint(have).astype(int):
                cv2.circle(mask, (int(x), int(y)), r, 0, -1)
        new = cv2.goodFeaturesToTrack(img, cfg.max_features - len(have), cfg.quality_level, cfg.min_distance_px,
                                      mask=mask, blockSize=5) if cfg.max_features > len(have) else None
        new = np.zeros((0, 2), np.float32) if new is None else new.reshape(-1, 2)
        return np.concatenate([have, new]) if len(have) else new

    def _depths(self, corners, roll, pitch, pts, beams, laser_z, floor_below=math.nan, ceiling_above=math.nan):
        """Keep the corners whose ray meets a scanned wall, or the floor or ceiling short of it
        (module docstring, step 2); their points in the camera frame."""
        cfg = self.cfg
        xn = np.column_stack([(corners[:, 0] - self.cx) / self.f, (corners[:, 1] - self.cy) / self.f, np.ones(len(corners))])
        R_lb = euler_to_rot(roll, pitch, 0.0)  # body -> level frame
        R_lc = R_lb @ self.R_body_cam
        d_l = xn @ R_lc.T  # ray directions (z-depth 1) in the level frame
        c_l = R_lb @ self.c_body
        h = np.hypot(d_l[:, 0], d_l[:, 1])
        good = h > 1e-6
        s = np.full(len(corners), np.nan)
        if good.any():
            s[good] = ray_scan_depth(c_l[:2], d_l[good, :2] / h[good, None], np.asarray(pts, float),
                                     np.asarray(beams), cfg.max_gap_m, cfg.gap_per_m)
        lam = s / np.where(good, h, 1.0)  # z-depth along the optical axis, to the wall
        z = c_l[2] + lam * d_l[:, 2]
        wall = np.isfinite(lam) & (s <= cfg.max_depth_m)
        planes = math.isfinite(floor_below) and math.isfinite(ceiling_above) and floor_below > 0.2 and ceiling_above > 0.2
        if not planes:
            keep = wall & (lam > 0.2) & (np.abs(z - laser_z) <= cfg.wall_band_m)
        else:
            z_floor, z_ceil = laser_z + floor_below, laser_z - ceiling_above  # level frame, z down
            margin = cfg.plane_margin_m
            on_wall = wall & (z < z_floor - margin) & (z > z_ceil + margin)
            with np.errstate(divide="ignore", invalid="ignore"):
                lam_p = np.where(d_l[:, 2] > 0, (z_floor - c_l[2]) / d_l[:, 2], (z_ceil - c_l[2]) / d_l[:, 2])
            # a floor/ceiling point short of the wall behind it (a wall must be seen: not through a door)
            on_plane = wall & (z >= z_floor - margin) | wall & (z <= z_ceil + margin)
            on_plane &= np.isfinite(lam_p) & (lam_p > 0) & (lam_p * h <= s - margin) & (lam_p * h <= cfg.max_depth_m)
            lam = np.where(on_plane, lam_p, lam)
            keep = (on_wall | on_plane) & (lam > 0.2)
        if keep.sum() < cfg.min_tracks:
            self.counts["few_depths"] += 1
            return corners, None
        return corners[keep], xn[keep] * lam[keep, None]

    def _measure(self, prev, t1, img1, R_wb1) -> tuple[VelocityMeasurement | None, np.ndarray | None]:
        """The measurement over the pair (or None) and the fit's inlier tracks in frame 1 (px, inside the image)."""
        cfg = self.cfg
        t0, img0, R_wb0, c0, P0 = prev
        lk = dict(winSize=(cfg.lk_window_px, cfg.lk_window_px), maxLevel=cfg.lk_levels,
                  criteria=(cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01))
        p0 = c0.reshape(-1, 1, 2).astype(np.float32)
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(img0, img1, p0, None, **lk)
        pb, st2, _ = cv2.calcOpticalFlowPyrLK(img1, img0, p1, None, **lk)
        fb = np.linalg.norm((pb - p0).reshape(-1, 2), axis=1)
        ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb <= cfg.fb_max_px)
        if ok.sum() < cfg.min_tracks:
            self.counts["few_tracks"] += 1
            return None, None
        u1 = p1.reshape(-1, 2)[ok].astype(float)
        P0 = P0[ok]
        x1 = np.column_stack([(u1[:, 0] - self.cx) / self.f, (u1[:, 1] - self.cy) / self.f])
        R_wc0, R_wc1 = R_wb0 @ self.R_body_cam, R_wb1 @ self.R_body_cam
        R10 = R_wc1.T @ R_wc0
        Q = P0 @ R10.T  # the points rotated into frame 1; P1 = Q + t
        t, cov_t, inl, rms, use = self._fit(Q, x1)
        if t is None:
            self.counts["few_tracks"] += 1
            return None, None
        h, w = img1.shape
        u_in = u1[use]
        inside = (u_in[:, 0] >= 0) & (u_in[:, 0] <= w - 1) & (u_in[:, 1] >= 0) & (u_in[:, 1] <= h - 1)
        dt = t1 - t0
        dc_w = -R_wc1 @ t
        dp_w = dc_w - (R_wb1 - R_wb0) @ self.c_body
        yaw1 = math.atan2(R_wb1[1, 0], R_wb1[0, 0])
        Rz = euler_to_rot(0.0, 0.0, yaw1)
        A = Rz.T @ (-R_wc1) / dt  # t -> level-frame velocity
        self.counts["measurements"] += 1
        return VelocityMeasurement(t0, t1, Rz.T @ dp_w / dt, A @ cov_t @ A.T, int(len(Q)), int(inl), float(rms)), u_in[inside]

    def _reprojection(self, P, x1):
        """Residuals (px, (n, 2)) of the points ``P`` (frame 1) against ``x1``, and their Jacobians
        (n, 2, 3) in the translation; None when a point is not in front of the camera."""
        f = self.f
        z = P[:, 2]
        if np.any(z <= 0.05):
            return None, None
        r = (np.column_stack([P[:, 0] / z, P[:, 1] / z]) - x1) * f
        J = np.zeros((len(z), 2, 3))
        J[:, 0, 0] = J[:, 1, 1] = f / z
        J[:, 0, 2] = -f * P[:, 0] / z ** 2
        J[:, 1, 2] = -f * P[:, 1] / z ** 2
        return r, J

    def _fit(self, Q, x1):
        """Translation t (frame 1) minimising the reprojection of ``Q + t`` onto ``x1`` (normalised
        coordinates); (t, cov, inliers, rms px, inlier mask) or (None, ...)."""
        cfg = self.cfg
        fail = None, None, 0, 0.0, None
        use = np.ones(len(Q), bool)
        t = np.zeros(3)
        for rnd in range(2):
            for _ in range(6):
                r, J = self._reprojection(Q[use] + t, x1[use])
                if r is None:
                    return fail
                e = np.linalg.norm(r, axis=1)
                w = np.where(e <= cfg.huber_px, 1.0, cfg.huber_px / np.maximum(e, 1e-12))
                try:
                    step = -np.linalg.solve(np.einsum("n,nki,nkj->ij", w, J, J), np.einsum("n,nki,nk->i", w, J, r))
                except np.linalg.LinAlgError:
                    return fail
                t = t + step
                if np.linalg.norm(step) < 1e-6:
                    break
            if rnd == 0:
                r, _ = self._reprojection(Q + t, x1)
                if r is None:
                    return fail
                use = np.linalg.norm(r, axis=1) <= cfg.outlier_px
                if use.sum() < cfg.min_tracks:
                    return fail
        r, J = self._reprojection(Q[use] + t, x1[use])
        if r is None:
            return fail
        n = int(use.sum())
        sigma = max(cfg.pixel_sigma_px, float(np.sqrt(np.sum(r * r) / max(2 * n - 3, 1))))
        try:
            cov = sigma ** 2 * np.linalg.inv(np.einsum("nki,nkj->ij", J, J))
        except np.linalg.LinAlgError:
            return fail
        return t, cov, n, float(np.sqrt(np.mean(np.sum(r * r, axis=1)))), use
