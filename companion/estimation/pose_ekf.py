"""EKF 1 (paper Sect. II-D): laser odometry fused with delayed SLAM corrections, and the 3-D pose
sent to the autopilot.

Formulation. The laser odometry gives the pose ``O(t)`` in the odometry frame, continuous and
locally accurate, drifting only when it switches keyframes. The map pose is
``X(t) = F (+) O(t)`` with ``F = T_map_odom``, the EKF's state (x, y, psi) and covariance ``P``.
Predicting ``X`` with the odometry increments is the same as holding ``F`` still, so the
prediction step only grows ``P`` by the drift the odometry froze in at this step (its keyframe
switch covariance, mapped into ``F``'s frame: ``G D G^T`` with ``G = Ja^-1 Jb`` of
``F (+) O``). Until SLAM exists ``F`` stays the identity and ``X = O``.

Delayed update. SLAM returns the map pose ``z`` of a *past* scan at ``t_j`` (its cost map takes
a while). The filter keeps a short history of ``(t, O, P before drift, drift)``; ``correct``
finds (interpolates) ``O(t_j)``, updates ``F`` there with ``h(F) = F (+) O(t_j)``,
``H = Ja(F, O(t_j))`` and the covariance ``P(t_j)`` as it was then, and re-applies the drift of
the steps after ``t_j``. The current pose is then ``F' (+) O(now)``: the increments since ``t_j``
re-applied on top of the corrected past pose. A correction that moves the current pose by more
than ``reset_jump_m`` / ``reset_jump_deg`` is a discontinuity: ``reset_counter`` is bumped so the
autopilot's EKF2 re-anchors instead of fighting the jump.

Velocity: a constant-velocity Kalman filter per axis on the odometry positions (continuous, no
correction jumps), rotated into the map frame by ``F``'s yaw. An odometry step far off the
filter's prediction (``velocity_jump_m``) is a slip of the odometry, not motion: the filter's
position follows it and its velocity is kept (:class:`VelocityKF`), so a slip cannot become
metres per second in the odometry's own motion prior and in ODOMETRY. Height: the altitude filter's
(Sect. III-B). Roll and pitch: the autopilot's ATTITUDE (the laser cannot see them).

Output frames: position NED (m), Euler ZYX and quaternion [w, x, y, z] body FRD -> NED, velocity
NED (m/s), covariances in ROS order (x, y, z, roll, pitch, yaw).
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from companion.estimation.laser_odometry import compose_jacobians
from floorhop.config import Section, param
from floorhop.geometry import euler_to_quat, se2_compose, se2_inverse, wrap_angle

log = logging.getLogger(__name__)


class PoseEkfConfig(Section):
    history_s: float = param(5.0, "how far back a delayed SLAM correction may reach", "s", ge=0.1, le=120.0)
    reset_jump_m: float = param(0.05, "a correction moving the pose more than this bumps reset_counter", "m", ge=0.0)
    reset_jump_deg: float = param(2.0, "a correction turning the pose more than this bumps reset_counter", "deg", ge=0.0)
    velocity_accel_sigma_m_s2: float = param(1.0, "acceleration noise of the velocity filter", "m/s^2", ge=1e-3)
    velocity_meas_floor_m: float = param(0.002, "floor of the position noise the velocity filter assumes", "m", ge=1e-5)
    roll_pitch_sigma_deg: float = param(1.0, "std reported for roll and pitch (the autopilot's own estimate)", "deg", ge=0.0)
    min_variance: float = param(1e-6, "floor of every reported variance (m^2, rad^2)", "", ge=0.0)
    coast_growth_m_s: float = param(0.2, "position std growth per second while the odometry coasts (failed matches)", "m/s", ge=0.0)
    lost_after_s: float = param(0.5, "no good match for this long: quality -1 (odometry failed)", "s", ge=0.0)
    max_correction_mahalanobis: float = param(0.0, "reject SLAM corrections beyond this Mahalanobis distance (0: accept all)", "", ge=0.0)
    velocity_jump_m: float = param(0.03, "an odometry step this far (plus 4 sigma) off the velocity filter's prediction is a slip, not motion: the filter's position is moved, its velocity kept (0: off)", "m", ge=0.0)
    velocity_max_jumps: int = param(8, "after this many slips in a row the filter restarts from the odometry (its velocity re-learnt)", "", ge=1)


@dataclass
class PoseEstimate:
    """The fused 3-D pose at ``t_s`` (see module docstring for frames)."""

    t_s: float
    position_ned_m: np.ndarray
    rpy_rad: np.ndarray
    q: np.ndarray
    velocity_ned_m_s: np.ndarray
    angular_velocity_frd_rad_s: np.ndarray
    pose_covariance: np.ndarray  # (6, 6)
    velocity_covariance: np.ndarray  # (3, 3) NED
    reset_counter: int
    quality: int
    floor_index: int
    pose_xy_psi: np.ndarray  # (3,) map frame
    pose_cov_xy_psi: np.ndarray  # (3, 3)


@dataclass
class _Entry:
    t_s: float
    odom: np.ndarray
    match_cov: np.ndarray
    P_before: np.ndarray
    drift: np.ndarray


class VelocityKF:
    """Constant-velocity KF on 2-D positions (both axes share the noise model): state [p, v] per axis.

    Jump gate (``jump_m`` > 0): the laser odometry can slip (a keyframe switch or a match sliding
    along a corridor moves its pose by centimetres to decimetres within one scan). Such a step is
    not motion: taken as a measurement it turns into metres per second of velocity, and the
    velocity is the odometry's own motion prior (de-skew, prediction), so a slip could feed
    itself. A step farther than ``jump_m`` + 4 sigma from the prediction on either axis moves the
    filter's position onto the odometry and keeps its velocity; after ``max_jumps`` such steps in
    a row the odometry is believed (the filter restarts with zero velocity)."""

    def __init__(self, accel_sigma_m_s2: float, jump_m: float = 0.0, max_jumps: int = 8):
        self.q = accel_sigma_m_s2 ** 2
        self.jump_m = float(jump_m)
        self.max_jumps = int(max_jumps)
        self.x = np.zeros((2, 2))  # rows: axes; cols: p, v
        self.P = np.array([np.diag([1.0, 1.0])] * 2)
        self.t_s: float | None = None
        self.jumps = 0  # slips gated so far
        self._in_row = 0

    def update(self, t_s: float, p_xy: np.ndarray, var_xy: np.ndarray) -> None:
        if self.t_s is None:
            self.x[:, 0] = p_xy
            self.x[:, 1] = 0.0
            self.P[:] = np.diag([var_xy.max(), 0.5 ** 2])
            self.t_s = t_s
            return
        dt = t_s - self.t_s
        if dt <= 0:
            return
        self.t_s = t_s
        F = np.array([[1.0, dt], [0.0, 1.0]])
        Q = self.q * np.array([[dt ** 3 / 3, dt ** 2 / 2], [dt ** 2 / 2, dt]])
        xs = [F @ self.x[i] for i in range(2)]
        Ps = [F @ self.P[i] @ F.T + Q for i in range(2)]
        if self.jump_m > 0:
            nu = [abs(float(p_xy[i]) - xs[i][0]) for i in range(2)]
            if any(nu[i] > self.jump_m + 4.0 * math.sqrt(Ps[i][0, 0] + var_xy[i]) for i in range(2)):
                self._in_row += 1
                self.jumps += 1
                if self._in_row >= self.max_jumps:
                    log.warning("odometry: %d slips in a row, velocity filter restarted", self._in_row)
                    self._in_row = 0
                    self.x[:, 0], self.x[:, 1] = p_xy, 0.0
                    self.P[:] = np.diag([float(np.max(var_xy)), 0.5 ** 2])
                    return
                for i in range(2):  # a slip: the position follows the odometry, the velocity is kept
                    self.x[i] = (float(p_xy[i]), xs[i][1])
                    self.P[i] = Ps[i]
                    self.P[i][0, :] = self.P[i][:, 0] = 0.0
                    self.P[i][0, 0] = var_xy[i]
                return
            self._in_row = 0
        for i in range(2):
            x, P = xs[i], Ps[i]
            S = P[0, 0] + var_xy[i]
            K = P[:, 0] / S
            self.x[i] = x + K * (p_xy[i] - x[0])
            self.P[i] = P - np.outer(K, P[0])

    @property
    def velocity(self) -> np.ndarray:
        return self.x[:, 1].copy()

    @property
    def velocity_var(self) -> np.ndarray:
        return self.P[:, 1, 1].copy()


class PoseEkf:
    """Step object: ``update_odometry`` per scan, ``correct`` for delayed SLAM poses, ``estimate``."""

    def __init__(self, cfg: PoseEkfConfig | None = None):
        self.cfg = cfg or PoseEkfConfig()
        self.F = np.zeros(3)
        self.P = np.zeros((3, 3))
        self.history: deque[_Entry] = deque()
        self.reset_counter = 0
        self.corrections = 0
        self.rejected = 0
        self.vel = VelocityKF(self.cfg.velocity_accel_sigma_m_s2, self.cfg.velocity_jump_m, self.cfg.velocity_max_jumps)
        self.odom = np.zeros(3)
        self.match_cov = np.zeros((3, 3))
        self.t_s: float | None = None
        self.t_good_s: float | None = None
        self._coast_var = 0.0
        self._vel_odom: tuple[np.ndarray, np.ndarray] | None = None  # the odometry's inertial velocity and covariance

    # ------------------------------------------------------------------ prediction
    def update_odometry(self, t_s: float, odom_pose, match_cov, drift_cov, ok: bool = True,
                        velocity_xy=None, velocity_cov=None) -> None:
        """One laser odometry step: the odometry pose (x, y, psi) at ``t_s``, its covariance
        relative to the current keyframe and the drift frozen in at this step (odometry frame).
        ``velocity_xy`` (2,) and ``velocity_cov`` (2x2), odometry frame: the odometry's own
        (IMU-aided) velocity; when given it is the output velocity instead of the filter on the
        odometry positions (which, along a degenerate corridor, has no position to follow)."""
        O = np.asarray(odom_pose, dtype=float)
        D = np.asarray(drift_cov, dtype=float)
        P_before = self.P.copy()
        if np.any(D):
            G = self._drift_map(O)
            self.P = self.P + G @ D @ G.T
        self.history.append(_Entry(t_s, O.copy(), np.asarray(match_cov, float).copy(), P_before, D.copy()))
        while self.history and self.history[0].t_s < t_s - self.cfg.history_s:
            self.history.popleft()
        self.odom, self.match_cov = O, np.asarray(match_cov, float)
        if ok:
            self.t_good_s = t_s
            self._coast_var = 0.0
        elif self.t_s is not None:
            self._coast_var += (self.cfg.coast_growth_m_s * max(t_s - self.t_s, 0.0)) ** 2
        var = np.maximum(np.diag(self.match_cov)[:2] + self._coast_var, self.cfg.velocity_meas_floor_m ** 2)
        self.vel.update(t_s, O[:2], var)
        self._vel_odom = None if velocity_xy is None else (np.asarray(velocity_xy, float)[:2].copy(),
                                                           np.asarray(velocity_cov, float)[:2, :2].copy())
        self.t_s = t_s

    def _drift_map(self, O: np.ndarray) -> np.ndarray:
        Ja, Jb = compose_jacobians(self.F, O)
        return np.linalg.solve(Ja, Jb)

    # ------------------------------------------------------------------ delayed update
    def correct(self, t_s: float, pose, cov) -> bool:
        """A map pose (x, y, psi) with covariance (3x3) valid at the past time ``t_s``. Returns
        False if ``t_s`` is outside the history (or the correction is gated out)."""
        if not self.history or t_s < self.history[0].t_s - 1e-9 or t_s > self.history[-1].t_s + 0.1:
            self.rejected += 1
            return False
        z = np.asarray(pose, dtype=float)
        R = np.asarray(cov, dtype=float)
        _, O_j, M_j = self._odom_at(t_s)
        before = self.pose_xy_psi()
        # F's covariance as it was at t_s, and the steps whose drift came after it
        later = [e for e in self.history if e.t_s >= t_s - 1e-9]
        P_j = later[0].P_before if later else self.P
        Ha, Hb = compose_jacobians(self.F, O_j)
        S = Ha @ P_j @ Ha.T + R + Hb @ M_j @ Hb.T
        nu = z - se2_compose(self.F, O_j)
        nu[2] = wrap_angle(nu[2])
        gate = self.cfg.max_correction_mahalanobis
        if gate > 0 and float(nu @ np.linalg.solve(S, nu)) > gate ** 2:
            self.rejected += 1
            return False
        K = P_j @ Ha.T @ np.linalg.inv(S)
        self.F = self.F + K @ nu
        self.F[2] = wrap_angle(self.F[2])
        P = (np.eye(3) - K @ Ha) @ P_j
        P = 0.5 * (P + P.T)
        # re-apply the drift of the later steps (and rewrite their history for later corrections)
        for e in later:
            e.P_before = P.copy()
            if np.any(e.drift):
                G = self._drift_map(e.odom)
                P = P + G @ e.drift @ G.T
        self.P = P
        self.corrections += 1
        after = self.pose_xy_psi()
        jump = after - before
        if (math.hypot(jump[0], jump[1]) > self.cfg.reset_jump_m
                or abs(wrap_angle(jump[2])) > math.radians(self.cfg.reset_jump_deg)):
            self.reset_counter = (self.reset_counter + 1) % 256
            log.info("pose jump of (%.3f m, %.2f deg): reset_counter %d", math.hypot(jump[0], jump[1]),
                     math.degrees(wrap_angle(jump[2])), self.reset_counter)
        return True

    def shift_frame(self, transform_xy_psi) -> None:
        """Move the map frame rigidly (loop closure: ``T`` = new map <- old map): ``F <- T (+) F``,
        the covariance rotated with it; a jump beyond ``reset_jump_*`` bumps ``reset_counter``."""
        T = np.asarray(transform_xy_psi, dtype=float)
        before = self.pose_xy_psi()
        self.F = se2_compose(T, self.F)
        self.F[2] = wrap_angle(self.F[2])
        c, s = math.cos(T[2]), math.sin(T[2])
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        self.P = R @ self.P @ R.T
        for e in self.history:
            e.P_before = R @ e.P_before @ R.T
        jump = self.pose_xy_psi() - before
        if (math.hypot(jump[0], jump[1]) > self.cfg.reset_jump_m
                or abs(wrap_angle(jump[2])) > math.radians(self.cfg.reset_jump_deg)):
            self.reset_counter = (self.reset_counter + 1) % 256
            log.info("map frame shifted by (%.3f m, %.2f deg): reset_counter %d", math.hypot(jump[0], jump[1]),
                     math.degrees(wrap_angle(jump[2])), self.reset_counter)

    def _odom_at(self, t_s: float) -> tuple[int, np.ndarray, np.ndarray]:
        """Index of the last entry at or before ``t_s`` (or the first), and the odometry pose and
        match covariance at ``t_s`` (linear interpolation between the neighbouring scans)."""
        h = self.history
        times = np.fromiter((e.t_s for e in h), float, len(h))
        j = int(np.searchsorted(times, t_s + 1e-9) - 1)
        if j < 0:
            return 0, h[0].odom, h[0].match_cov
        if j >= len(h) - 1 or abs(times[j] - t_s) < 1e-9:
            return j, h[j].odom, h[j].match_cov
        a, b = h[j], h[j + 1]
        w = (t_s - a.t_s) / (b.t_s - a.t_s)
        d = se2_compose(se2_inverse(a.odom), b.odom) * w
        return j, se2_compose(a.odom, d), (1 - w) * a.match_cov + w * b.match_cov

    # ------------------------------------------------------------------ output
    def pose_xy_psi(self) -> np.ndarray:
        """The current map pose (x, y, psi)."""
        return se2_compose(self.F, self.odom)

    def cov_xy_psi(self) -> np.ndarray:
        Ja, Jb = compose_jacobians(self.F, self.odom)
        C = Ja @ self.P @ Ja.T + Jb @ self.match_cov @ Jb.T
        C[:2, :2] += np.eye(2) * self._coast_var
        return 0.5 * (C + C.T)

    def velocity_map(self) -> tuple[np.ndarray, np.ndarray]:
        """Horizontal velocity (2,) in the map frame and its 2x2 covariance."""
        c, s = math.cos(self.F[2]), math.sin(self.F[2])
        R = np.array([[c, -s], [s, c]])
        if self._vel_odom is not None:
            v, Cv = self._vel_odom
            return R @ v, R @ Cv @ R.T
        return R @ self.vel.velocity, R @ np.diag(self.vel.velocity_var) @ R.T

    def lost(self, t_s: float) -> bool:
        return self.t_good_s is None or t_s - self.t_good_s > self.cfg.lost_after_s

    def estimate(self, t_s: float, roll_rad: float, pitch_rad: float, z_up_m: float, vz_up_m_s: float,
                 z_sigma_m: float, omega_frd_rad_s=(np.nan, np.nan, np.nan), floor_index: int = 0,
                 quality: int | None = None, dyaw_rad: float = 0.0, vz_sigma_m_s: float | None = None) -> PoseEstimate:
        """The 3-D pose at ``t_s``: the last fused pose moved on by the velocity estimate and
        ``dyaw_rad`` (integrated gyro yaw since the last scan) when ``t_s`` is after it;
        height ``z_up_m`` (up, the altitude filter's) and its rate, roll/pitch from the autopilot."""
        cfg = self.cfg
        X = self.pose_xy_psi()
        C = self.cov_xy_psi()
        v_xy, Cv = self.velocity_map()
        dt = 0.0 if self.t_s is None else max(0.0, t_s - self.t_s)
        if dt > 0:
            X = X + np.array([v_xy[0] * dt, v_xy[1] * dt, dyaw_rad])
            C = C.copy()
            C[:2, :2] += Cv * dt * dt
        yaw = float(wrap_angle(X[2]))
        rpy = np.array([roll_rad, pitch_rad, yaw])
        mv = cfg.min_variance
        Pc = np.zeros((6, 6))
        Pc[np.ix_([0, 1, 5], [0, 1, 5])] = C
        Pc[2, 2] = z_sigma_m ** 2
        Pc[3, 3] = Pc[4, 4] = math.radians(cfg.roll_pitch_sigma_deg) ** 2
        Pc[np.diag_indices(6)] = np.maximum(np.diag(Pc), mv)
        Vc = np.zeros((3, 3))
        Vc[:2, :2] = Cv
        Vc[2, 2] = (z_sigma_m if vz_sigma_m_s is None else vz_sigma_m_s) ** 2
        Vc[np.diag_indices(3)] = np.maximum(np.diag(Vc), mv)
        if quality is None:
            quality = -1 if self.lost(t_s) else 100
        return PoseEstimate(
            t_s=t_s, position_ned_m=np.array([X[0], X[1], -z_up_m]), rpy_rad=rpy,
            q=euler_to_quat(roll_rad, pitch_rad, yaw), velocity_ned_m_s=np.array([v_xy[0], v_xy[1], -vz_up_m_s]),
            angular_velocity_frd_rad_s=np.asarray(omega_frd_rad_s, dtype=float), pose_covariance=Pc,
            velocity_covariance=Vc, reset_counter=self.reset_counter, quality=int(quality), floor_index=floor_index,
            pose_xy_psi=X, pose_cov_xy_psi=C,
        )
