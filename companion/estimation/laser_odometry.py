"""Laser odometry: the ICP front end of the companion (paper Sect. II-B, III-A).

Per scan:

1. *Project* the horizontal beams into the level frame with the roll and pitch at each beam's
   time (:class:`~companion.estimation.scan_projection.ScanProjector`; floor and ceiling hits
   dropped, mirror heights measured for the altitude filter).
2. *De-skew*: the sweep takes about 19 ms, during which the vehicle turns and moves. Beam ``i``
   (time ``t_i``) is moved into the level frame at the scan's *pose time* ``t_p`` (the middle of
   the horizontal sweep): ``p = R(dpsi_i) p_i + v (t_i - t_p)`` with ``dpsi_i`` the integrated
   gyro yaw between ``t_p`` and ``t_i`` (bias removed) and ``v`` the velocity estimate in the
   level frame.
3. *Predict* the pose relative to the keyframe from the previous match: translation from the
   velocity estimate, rotation from the integrated gyro yaw. Its covariance (velocity and gyro
   uncertainty over the interval, plus a floor) is the ICP motion prior.
4. *Match* the thinned scan against the keyframe with point-to-line ICP
   (:class:`~companion.estimation.icp.Icp`).
5. *Compose* ``pose = pose_keyframe (+) T_keyframe_scan`` in the odometry frame; the keyframe's
   covariance accumulates the match covariance at every keyframe switch (drift), so while the
   vehicle hovers over one keyframe nothing accumulates.
6. *Switch keyframe* when the scan has moved or turned past a threshold from the keyframe, or the
   overlap (paired fraction of the scan's points) falls below a threshold; after repeated match
   failures the odometry re-anchors on the predicted pose.

With the accelerometer given, step 3's translation comes from the inertial velocity filter
(:class:`~companion.estimation.inertial_velocity.InertialVelocityKF`: levelled accelerometer, rotor
drag, fused only along the directions a match observes), so a featureless corridor keeps its
along-corridor motion on the IMU.

A slow gyro yaw-rate bias is estimated from the ICP yaw increments (scalar Kalman filter), so the
motion prior and the between-scan prediction do not drift with it.

Frames: the odometry frame is 2-D (north, east, yaw about down); body points are (x forward,
y right) in the level frame, so a yaw is a standard 2-D rotation. Times are simulated seconds.
"""

from __future__ import annotations

import bisect
import logging
import math
from dataclasses import dataclass

import numpy as np

from companion.estimation.icp import Icp, IcpConfig, IcpResult, ReferenceScan, downsample_by_arc
from companion.estimation.inertial_velocity import InertialVelocityKF, rot2 as _rot2
from companion.estimation.scan_projection import ProjectedScan, ScanProjector
from floorhop.config import Section, param
from floorhop.geometry import se2_between, se2_compose, wrap_angle
from floorhop.laser_head import LaserHead

log = logging.getLogger(__name__)


class LaserOdometryConfig(Section):
    keyframe_distance_m: float = param(1.0, "switch keyframe when the scan is this far from it", "m", ge=0.01, le=10.0)
    keyframe_angle_deg: float = param(30.0, "switch keyframe when the scan has turned this much from it", "deg", ge=0.1, le=180.0)
    keyframe_min_overlap: float = param(0.6, "switch keyframe when fewer than this fraction of the scan's points pair with it", "", ge=0.0, le=1.0)
    min_points: int = param(60, "fewer level-frame points than this: the scan is not matched", "", ge=3)
    velocity_sigma_m_s: float = param(0.3, "uncertainty of the velocity estimate used in the motion prior", "m/s", ge=0.0)
    gyro_sigma_rad_s: float = param(0.02, "uncertainty of the integrated gyro yaw rate in the motion prior", "rad/s", ge=0.0)
    prior_floor_m: float = param(0.02, "translation std added to every motion prior", "m", ge=1e-4)
    prior_floor_deg: float = param(0.5, "yaw std added to every motion prior", "deg", ge=1e-3)
    max_correction_m: float = param(0.3, "a match further than this from the prediction is rejected", "m", ge=0.01)
    max_correction_deg: float = param(10.0, "a match turned further than this from the prediction is rejected", "deg", ge=0.1)
    reanchor_after: int = param(5, "consecutive failed matches after which the current scan becomes the keyframe", "", ge=1)
    deskew: bool = param(True, "correct the sweep's motion with the gyro yaw and the velocity estimate")
    gyro_bias_walk_rad_s2: float = param(2e-4, "random walk of the gyro yaw-rate bias (its estimator's process noise)", "rad/s/sqrt(s)", ge=0.0)
    max_gyro_bias_rad_s: float = param(0.05, "bound of the estimated gyro yaw-rate bias", "rad/s", ge=0.0)
    gyro_noise_density: float = param(4e-4, "gyro white noise density (angle random walk)", "rad/s/sqrt(Hz)", ge=0.0)
    gyro_bias_window_s: float = param(1.0, "length of the windows over which the gyro bias is measured", "s", ge=0.05)
    inertial_velocity: bool = param(True, "with the accelerometer given, predict the motion with the inertial velocity filter (IMU + observed ICP directions) instead of the caller's velocity")
    accel_noise_m_s2: float = param(0.05, "inertial velocity filter: white acceleration noise (vibration, attitude error)", "m/s^2/sqrt(Hz)", ge=1e-4)
    accel_bias_walk_m_s3: float = param(0.002, "inertial velocity filter: random walk of the horizontal accelerometer bias (attitude bias)", "m/s^2/sqrt(s)", ge=0.0)
    accel_bias_sigma_m_s2: float = param(0.1, "inertial velocity filter: initial std of that bias", "m/s^2", ge=0.0)
    match_position_sigma_m: float = param(0.005, "inertial velocity filter: std added to a match's position along each observed direction (correlated errors)", "m", ge=1e-5)
    match_information_floor: float = param(1e3, "inertial velocity filter: directions with less match information than this (1/m^2) are unobserved", "1/m^2", ge=0.0)
    drag_aiding: bool = param(True, "inertial velocity filter: fuse the body x/y accelerometer as drag (a velocity measurement independent of the attitude)")
    drag_c0_1_s: float = param(0.0, "inertial velocity filter: initial drag over mass (learnt in flight; the sim airframe has about 0.25)", "1/s", ge=0.0)
    drag_c_sigma_1_s: float = param(0.3, "inertial velocity filter: initial std of the drag over mass", "1/s", ge=0.0)
    drag_c_walk: float = param(0.002, "inertial velocity filter: random walk of the drag over mass", "1/s/sqrt(s)", ge=0.0)
    drag_sigma_m_s2: float = param(0.05, "inertial velocity filter: std of the drag model per scan interval (noise, vibration, rotor-speed changes)", "m/s^2", ge=1e-4)
    drag_learn_velocity_sigma_m_s: float = param(0.05, "inertial velocity filter: the drag over mass is learnt only while the velocity's std is below this (the matches observe it), never from the filter's own inertial velocity", "m/s", ge=1e-4)
    drag_significance: float = param(3.0, "inertial velocity filter: the drag measures the velocity only once the learnt drag over mass exceeds this many of its std (a vehicle without drag never does)", "", ge=0.0)
    drag_bias_walk_m_s3: float = param(0.003, "inertial velocity filter: random walk of the drag measurement's own bias beyond the shared accelerometer bias (drag model misfit, wind). Small: where the matches observe nothing along a corridor the drag is the only velocity reference independent of the autopilot's attitude, and a freely walking bias soaks up its residual (issue #7: 0.01 let the velocity run 0.29 m/s off in flight; tests/unit/test_flight_drift.py, BENCHMARKS.md)", "m/s^2/sqrt(s)", ge=0.0)
    shared_bias_walk_m_s3: float = param(0.006, "inertial velocity filter: random walk of the accelerometer's own body x/y bias (its bias instability; the simulator's IMU: 6e-3), which moves the levelled force's bias and the drag measurement's bias alike (correlated process noise of the two; issue #7, tests/unit/test_flight_drift.py); 0: b and d independent", "m/s^2/sqrt(s)", ge=0.0)
    shared_bias_sigma_m_s2: float = param(0.0, "inertial velocity filter: initial std of that shared bias", "m/s^2", ge=0.0)
    inertial_prior_floor_m: float = param(0.005, "translation std added to every motion prior when the inertial velocity filter predicts it (a weak prior lets the match slide along a corridor by millimetres a scan)", "m", ge=1e-4)
    match_gate_sigma: float = param(5.0, "inertial velocity filter: a match this many std off the prediction is a slip (position follows, velocity kept)", "", ge=1.0)


@dataclass
class OdometryStep:
    """One processed scan. ``pose`` (x_m, y_m, psi_rad) in the odometry frame at ``t_s`` (the pose
    time, mid-sweep) with ``covariance`` (3x3); ``match_cov`` is the part relative to the current
    keyframe and ``drift_cov`` the covariance frozen into the odometry at this step (non-zero on a
    keyframe switch), both in the odometry frame. ``points_xy_m`` are the de-skewed level-frame
    points at the pose time (x fwd, y right); ``overlap`` the paired fraction; ``ok`` False when
    the match failed and the pose is the prediction."""

    t_s: float
    pose: np.ndarray
    covariance: np.ndarray
    match_cov: np.ndarray
    drift_cov: np.ndarray
    ok: bool
    overlap: float
    keyframe_switched: bool
    keyframes: int
    points_xy_m: np.ndarray
    projected: ProjectedScan
    icp: IcpResult | None
    gyro_bias_rad_s: float
    velocity_m_s: np.ndarray | None = None  # the inertial velocity filter's (odometry frame), None without IMU
    velocity_cov: np.ndarray | None = None  # its 2x2 covariance


def compose_jacobians(a, b) -> tuple[np.ndarray, np.ndarray]:
    """First-order Jacobians of ``a (+) b`` (2-D poses) with respect to ``a`` and ``b``."""
    c, s = math.cos(a[2]), math.sin(a[2])
    Ja = np.array([[1.0, 0.0, -s * b[0] - c * b[1]], [0.0, 1.0, c * b[0] - s * b[1]], [0.0, 0.0, 1.0]])
    Jb = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Ja, Jb


class LaserOdometry:
    """Step object: ``process(...) -> OdometryStep`` once per scan (see module docstring)."""

    def __init__(self, head: LaserHead, cfg: LaserOdometryConfig | None = None, icp_cfg: IcpConfig | None = None,
                 range_min_m: float = 0.1, range_max_m: float = 30.0, floor_margin_m: float = 0.15):
        self.head = head
        self.cfg = cfg or LaserOdometryConfig()
        self.icp = Icp(icp_cfg or IcpConfig())
        self.projector = ScanProjector(head, range_min_m, range_max_m, floor_margin_m)
        hs = head.horizontal_slice
        self.mid_beam = (hs.start + hs.stop - 1) // 2
        self.pose = np.zeros(3)
        self.covariance = np.zeros((3, 3))
        self.keyframe: ReferenceScan | None = None
        self.kf_pose = np.zeros(3)
        self.kf_cov = np.zeros((3, 3))
        self.T_kf = np.zeros(3)  # last pose relative to the keyframe
        self.C_kf = np.zeros((3, 3))
        self.keyframes = 0
        self.failures = 0
        self.gyro_bias = 0.0
        self.gyro_bias_var = 0.01 ** 2
        self._t_prev: float | None = None
        self._v_hist: list[tuple[float, np.ndarray]] = []  # (pose time, inertial velocity after the scan), last second
        self._yaw_prev = 0.0
        self._bias_anchor: tuple[float, float, float] | None = None
        c = self.cfg
        self.inertial = InertialVelocityKF(c.accel_noise_m_s2, c.accel_bias_walk_m_s3, c.accel_bias_sigma_m_s2,
                                           c.match_position_sigma_m, c.match_information_floor, c.match_gate_sigma,
                                           c.drag_bias_walk_m_s3, c.accel_bias_sigma_m_s2, c.drag_c0_1_s,
                                           c.drag_c_sigma_1_s, c.drag_c_walk, c.drag_learn_velocity_sigma_m_s,
                                           c.drag_significance, c.shared_bias_walk_m_s3, c.shared_bias_sigma_m_s2)

    def reset(self, pose=(0.0, 0.0, 0.0)) -> None:
        """Start over at ``pose`` (odometry frame); the next scan becomes the keyframe."""
        self.pose = np.array(pose, dtype=float)
        self.covariance = np.zeros((3, 3))
        self.keyframe = None
        self.T_kf, self.C_kf = np.zeros(3), np.zeros((3, 3))
        self._t_prev = None
        self._bias_anchor = None
        self.inertial.started = False
        self._v_hist = []

    def pose_time(self, t0_s: float, time_increment_s: float) -> float:
        """The pose time of a scan starting at ``t0_s``: the middle of its horizontal sweep."""
        return t0_s + self.mid_beam * time_increment_s

    # ------------------------------------------------------------------------------------
    def project(self, t0_s: float, ranges_m: np.ndarray, time_increment_s: float, roll_rad, pitch_rad) -> ProjectedScan:
        """Step 1 alone: the scan projected into the level frame (stamped with its pose time)."""
        return self.projector.project(self.pose_time(t0_s, time_increment_s), ranges_m, roll_rad, pitch_rad)

    def process(self, t0_s: float, ranges_m: np.ndarray, time_increment_s: float, roll_rad, pitch_rad,
                gyro_yaw_rad, velocity_odom_m_s=(0.0, 0.0), projected: ProjectedScan | None = None,
                accel_level_m_s2=None, accel_body_m_s2=None, visual_velocity=None) -> OdometryStep:
        """One scan.

        ``ranges_m`` (N,) as published; ``roll_rad``/``pitch_rad`` per beam (N,) or scalars;
        ``gyro_yaw_rad`` (N,) the integrated gyro yaw rate at each beam's time (any constant
        offset, bias not removed) or a scalar (no rotation during the sweep);
        ``velocity_odom_m_s`` the current horizontal velocity estimate in the odometry frame;
        ``projected``: the result of :meth:`project` if the caller already has it;
        ``accel_level_m_s2``: the mean horizontal specific force (x fwd, y right, level frame, m/s^2)
        since the previous scan, or None. With it the motion is predicted by the inertial velocity
        filter (:class:`InertialVelocityKF`, started from ``velocity_odom_m_s``), not by the
        caller's velocity: along a degenerate direction (a featureless corridor) the match returns
        its prediction, so a velocity made from the odometry's own poses would feed itself.
        ``accel_body_m_s2``: the mean body-frame x/y specific force over the same interval (not
        levelled), fused as drag (:meth:`InertialVelocityKF.update_drag`) with ``drag_aiding``.
        ``visual_velocity``: ``(v (2,), cov (2, 2), t_s)``, a horizontal velocity (m/s) measured
        at ``t_s`` (up to about a second before this scan), in the level frame at this scan's
        heading (x fwd, y right), fused by :meth:`InertialVelocityKF.update_velocity` (the
        camera's flow with the laser's depth) as a delayed measurement: its innovation is taken
        against the filter's velocity at ``t_s``.
        """
        cfg = self.cfg
        n = self.head.beams
        t_p = self.pose_time(t0_s, time_increment_s)
        yaw_g = np.broadcast_to(np.asarray(gyro_yaw_rad, dtype=float), (n,))
        proj = projected if projected is not None else self.projector.project(t_p, ranges_m, roll_rad, pitch_rad)
        v_odom = np.asarray(velocity_odom_m_s, dtype=float)[:2]

        # motion prior relative to the keyframe
        dt = 0.0 if self._t_prev is None else t_p - self._t_prev
        yaw_p = float(yaw_g[self.mid_beam])
        dpsi = (yaw_p - self._yaw_prev) - self.gyro_bias * dt if self._t_prev is not None else 0.0
        c, s = math.cos(self.pose[2]), math.sin(self.pose[2])
        kf = self.inertial
        inertial = (cfg.inertial_velocity and accel_level_m_s2 is not None
                    and bool(np.all(np.isfinite(np.asarray(accel_level_m_s2, dtype=float)))))
        if inertial:
            if not kf.started or self._t_prev is None:
                kf.start(self.pose[:2], v_odom)
            p_before = kf.x[:2].copy()
            kf.predict(dt, np.asarray(accel_level_m_s2, dtype=float)[:2], float(self.pose[2] + 0.5 * dpsi))
            d_odom = kf.x[:2] - p_before
            if cfg.drag_aiding and accel_body_m_s2 is not None and dt > 0:
                fb = np.asarray(accel_body_m_s2, dtype=float)[:2]
                if np.all(np.isfinite(fb)):
                    kf.update_drag(fb, float(self.pose[2] + dpsi), cfg.drag_sigma_m_s2)
            if visual_velocity is not None:
                R = _rot2(float(self.pose[2] + dpsi))
                v_l, C_l, t_meas = visual_velocity
                # a delayed measurement (the mean over two frames, t_meas before this scan): its
                # innovation is against the filter's velocity then, applied to the state now
                z = R @ np.asarray(v_l, float)[:2] + (kf.x[2:4] - self._velocity_at(t_meas, t_p, kf.x[2:4]))
                kf.update_velocity(z, R @ np.asarray(C_l, float)[:2, :2] @ R.T)
            v_odom = kf.velocity
            delta = np.array([c * d_odom[0] + s * d_odom[1], -s * d_odom[0] + c * d_odom[1], dpsi])
        else:
            v_prev = np.array([c * v_odom[0] + s * v_odom[1], -s * v_odom[0] + c * v_odom[1]])
            delta = np.array([v_prev[0] * dt, v_prev[1] * dt, dpsi])
        Q = np.diag([(cfg.velocity_sigma_m_s * dt) ** 2] * 2 + [(cfg.gyro_sigma_rad_s * dt) ** 2])
        Ja, Jb = compose_jacobians(self.T_kf, delta)
        guess = se2_compose(self.T_kf, delta)
        prior = Ja @ self.C_kf @ Ja.T + Jb @ Q @ Jb.T
        floor_m = cfg.inertial_prior_floor_m if inertial else cfg.prior_floor_m
        prior += np.diag([floor_m ** 2] * 2 + [math.radians(cfg.prior_floor_deg) ** 2])

        pts = proj.points_xy_m
        if cfg.deskew and len(pts):
            pts = self._deskew(pts, proj.beam_index, yaw_g, yaw_p, time_increment_s, guess, v_odom)

        switched = False
        result: IcpResult | None = None
        overlap = 0.0
        ok = False
        if self.keyframe is None:
            ok = len(pts) >= cfg.min_points
            if ok:
                self._set_keyframe(pts, self.pose, self.covariance)
                switched = True
                overlap = 1.0
                T, C = np.zeros(3), np.zeros((3, 3))
            else:
                T, C = guess, prior
        else:
            T, C = guess, prior
            if len(pts) >= cfg.min_points:
                q = downsample_by_arc(pts, self.icp.cfg.scan_spacing_m)
                result = self.icp.match(self.keyframe, q, guess, prior)
                corr = result.pose - guess
                if (result.ok and math.hypot(corr[0], corr[1]) <= cfg.max_correction_m
                        and abs(wrap_angle(corr[2])) <= math.radians(cfg.max_correction_deg)):
                    ok = True
                    T, C = result.pose, result.covariance
                    overlap = result.pairs / max(len(q), 1)
        drift = np.zeros((3, 3))
        if self.keyframe is not None and not switched:
            Ja, Jb = compose_jacobians(self.kf_pose, T)
            pose = se2_compose(self.kf_pose, T)
            match_cov = Jb @ C @ Jb.T
            cov = Ja @ self.kf_cov @ Ja.T + match_cov
            self.failures = 0 if ok else self.failures + 1
            self.pose, self.covariance, self.T_kf, self.C_kf = pose, cov, T, C
            if inertial and ok and result is not None:
                kf.update(pose[:2], self._observed_information(result.information, float(self.kf_pose[2])))
            elif inertial:
                kf.observed_directions = 0  # no match fused: the next drag update must not learn c
            if self._wants_new_keyframe(ok, T, overlap, len(pts)):
                drift = match_cov
                self._set_keyframe(pts, pose, cov)
                switched = True
        else:
            match_cov = np.zeros((3, 3))
        self._update_gyro_bias(t_p, yaw_p, ok)
        self._t_prev, self._yaw_prev = t_p, yaw_p
        if inertial:
            self._v_hist.append((t_p, kf.x[2:4].copy()))
            while self._v_hist and self._v_hist[0][0] < t_p - 1.0:
                self._v_hist.pop(0)
        return OdometryStep(t_p, self.pose.copy(), self.covariance.copy(), match_cov, drift, ok, overlap, switched,
                            self.keyframes, pts, proj, result, self.gyro_bias, kf.velocity if inertial else None,
                            kf.P[2:4, 2:4].copy() if inertial else None)

    def _velocity_at(self, t: float, t_now: float, v_now: np.ndarray) -> np.ndarray:
        """The inertial filter's velocity at ``t`` (linear between the scans' posteriors of the last
        second and the current prediction at ``t_now``; clamped at the ends)."""
        ts = [h[0] for h in self._v_hist] + [t_now]
        vs = [h[1] for h in self._v_hist] + [v_now]
        if t <= ts[0]:
            return vs[0]
        i = bisect.bisect_left(ts, t)
        if i >= len(ts):
            return vs[-1]
        w = (t - ts[i - 1]) / max(ts[i] - ts[i - 1], 1e-9)
        return (1.0 - w) * vs[i - 1] + w * vs[i]

    @staticmethod
    def _observed_information(info: np.ndarray, psi_kf: float) -> np.ndarray:
        """The match's translation information (yaw marginalised: Schur complement), rotated from
        the keyframe's frame into the odometry frame (2x2, 1/m^2)."""
        I = np.asarray(info, dtype=float)
        It = I[:2, :2] - (np.outer(I[:2, 2], I[2, :2]) / I[2, 2] if I[2, 2] > 1e-12 else 0.0)
        R = _rot2(psi_kf)
        return R @ It @ R.T

    # ------------------------------------------------------------------------------------
    def _deskew(self, pts, beam_index, yaw_g, yaw_p, dt_beam, guess, v_odom) -> np.ndarray:
        tau = (beam_index - self.mid_beam) * dt_beam
        dpsi = (yaw_g[beam_index] - yaw_p) - self.gyro_bias * tau
        psi = float(self.kf_pose[2] + guess[2]) if self.keyframe is not None else float(self.pose[2])
        c, s = math.cos(psi), math.sin(psi)
        vx, vy = c * v_odom[0] + s * v_odom[1], -s * v_odom[0] + c * v_odom[1]
        cd, sd = np.cos(dpsi), np.sin(dpsi)
        x = cd * pts[:, 0] - sd * pts[:, 1] + vx * tau
        y = sd * pts[:, 0] + cd * pts[:, 1] + vy * tau
        return np.stack([x, y], axis=1)

    def _wants_new_keyframe(self, ok: bool, T: np.ndarray, overlap: float, npts: int) -> bool:
        cfg = self.cfg
        if npts < cfg.min_points:
            return False
        if not ok:
            return self.failures >= cfg.reanchor_after
        return (math.hypot(T[0], T[1]) > cfg.keyframe_distance_m or abs(T[2]) > math.radians(cfg.keyframe_angle_deg)
                or overlap < cfg.keyframe_min_overlap)

    def _set_keyframe(self, pts: np.ndarray, pose: np.ndarray, cov: np.ndarray) -> None:
        self.keyframe = ReferenceScan(pts, self.icp.cfg)
        self.kf_pose, self.kf_cov = pose.copy(), cov.copy()
        self.T_kf, self.C_kf = np.zeros(3), np.zeros((3, 3))
        self.keyframes += 1
        self.failures = 0
        log.debug("keyframe %d at (%.3f, %.3f, %.2f deg)", self.keyframes, pose[0], pose[1], math.degrees(pose[2]))

    def _update_gyro_bias(self, t_s: float, yaw_gyro_raw: float, ok: bool) -> None:
        """Scalar KF on the yaw-rate bias. Over windows of ``gyro_bias_window_s`` of good matches,
        the raw gyro yaw increment minus the odometry's (ICP) yaw increment, over the window's
        length, measures the bias; the odometry yaw is continuous across keyframe switches, and
        the windows do not overlap, so the measurements are nearly independent."""
        cfg = self.cfg
        if not ok:
            self._bias_anchor = None  # coasting integrates the gyro itself: no information
            return
        if self._bias_anchor is None:
            self._bias_anchor = (t_s, yaw_gyro_raw, float(self.pose[2]))
            return
        t_a, y_a, psi_a = self._bias_anchor
        dt = t_s - t_a
        if dt < cfg.gyro_bias_window_s:
            return
        self._bias_anchor = (t_s, yaw_gyro_raw, float(self.pose[2]))
        z = float(wrap_angle((yaw_gyro_raw - y_a) - (self.pose[2] - psi_a))) / dt  # the residual is small: wrap it
        r = 2.0 * max(self.C_kf[2, 2], 1e-8) / (dt * dt) + cfg.gyro_noise_density ** 2 / dt
        self.gyro_bias_var += cfg.gyro_bias_walk_rad_s2 ** 2 * dt
        k = self.gyro_bias_var / (self.gyro_bias_var + r)
        self.gyro_bias = float(np.clip(self.gyro_bias + k * (z - self.gyro_bias), -cfg.max_gyro_bias_rad_s, cfg.max_gyro_bias_rad_s))
        self.gyro_bias_var *= 1.0 - k
