"""Inertial velocity filter of the laser odometry (paper Sect. III-A: the IMU carries the motion
where the scan match does not observe it, e.g. along a featureless corridor).

State ``[p (2), v (2), b (2), d (2), c]``: horizontal position and velocity (odometry frame, m,
m/s), the horizontal accelerometer bias in the level body frame (m/s^2; an attitude bias tilts
gravity into the horizontal), the bias of the rotor-drag measurement (m/s^2) and the drag over
mass ``c`` (1/s).

Rotor drag (Leishman et al., "Quadrotors and accelerometers", IEEE CSM 2014): a multirotor's
accelerometer sees no gravity in its body x/y, only the drag, ``f_body_xy = -c v_body + d``.
The measurement is bilinear in ``c`` and ``v``, and ``c`` is physically ``>= 0``; without care
an EKF makes it a free parameter: while the velocity is small or wrong, ``c`` follows noise
(the carried route of ``two_floor_loops``, whose accelerometer has no drag, learnt ``c = -0.5 ..
-2``), and an anti-drag ``c < 0`` then *pins* the velocity to ``(d - f) / c``, overriding the
accelerometer: 20 % too slow along the corridors after each corner and still moving after the
vehicle stopped. So (:meth:`InertialVelocityKF.update_drag`):

* ``c`` is learnt only while the velocity is known from the matches (the last match observed both
  directions and the velocity's std is below ``drag_learn_v_sigma``), never from the filter's own
  inertial (or drag-aided) velocity along a corridor;
* the drag measures the velocity only where the matches do not (fewer than two directions
  observed) and only once ``c`` is significantly positive (``c > drag_significance * std(c)``):
  otherwise, and always for a vehicle without drag, the velocity states are not changed by it
  (Schmidt "consider" update, Joseph form). Learning ``c`` and measuring the velocity with it in
  the same update fed back on itself: a tilt wobble in the body accelerometer moved the
  velocity, whose error then correlated with the accelerometer and drove ``c`` to twice its value;
* ``c`` is kept ``>= 0``.

Biases in flight (issue #7). The levelled force is levelled with the autopilot's attitude (EKF2,
which fuses this filter's own velocity), so ``b`` is the accelerometer's body x/y bias ``beta``
plus what that attitude makes of it (its own bias estimate, its tilt error); ``d`` is ``beta``
itself, the one velocity reference independent of the attitude where the matches observe nothing
along a corridor. So ``d`` walks no faster than the accelerometer's bias instability (a free
``d`` soaked up the drag residual of a velocity driven off by a tilt error: recorded flight,
``d_x`` +0.06 m/s^2 in 7 s and the velocity +0.29 m/s off), and a shared random walk
``shared_bias_walk`` (``beta``'s own; the laser odometry passes 6e-3) moves ``b`` and ``d`` together (correlated process noise;
``shared_bias_sigma`` the same for the initial covariance), so a drag residual explained as a
change of ``beta`` corrects the prediction's bias too.

Even so the drag knows the speed only as well as ``d`` is known: the simulator's IMU bias walks
by up to 0.06 m/s^2 in 10 s, 0.25 m/s of speed (BENCHMARKS "Sixth session"). Where a camera
sees the walls, :meth:`InertialVelocityKF.update_velocity` fuses the velocity of its flow made
metric by the laser's depth (``visual_velocity.py``): a direct velocity measurement, which makes
``d`` and ``b`` observable along the corridor too.
"""

from __future__ import annotations

import math

import numpy as np


def rot2(psi: float) -> np.ndarray:
    """2-D rotation by ``psi`` (rad)."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s], [s, c]])


class InertialVelocityKF:
    """Horizontal position, velocity (odometry frame) and accelerometer bias (level body frame) from
    the accelerometer and the directions a scan match observed (see the module docstring).

    Predict: ``a = R(psi) (f - b)`` with ``f`` the mean level-frame horizontal specific force over
    the step (x fwd, y right; gravity has no horizontal component), ``p += v dt + a dt^2 / 2``,
    ``v += a dt``. Update: the matched position ``z`` with the match's own information ``I``
    (2x2, odometry frame, without the motion prior), one scalar update per eigen-direction of
    ``I`` with more than ``info_floor`` (an along-corridor direction has none: there the filter
    keeps its inertial prediction instead of its own prediction fed back by the match). A
    direction more than ``gate`` std off is a slip: the position follows, the velocity is kept.
    """

    def __init__(self, accel_noise: float, bias_walk: float, bias_sigma: float, pos_sigma: float,
                 info_floor: float, gate: float, drag_bias_walk: float = 0.0, drag_bias_sigma: float = 0.1,
                 drag_c0: float = 0.0, drag_c_sigma: float = 0.0, drag_c_walk: float = 0.0,
                 drag_learn_v_sigma: float = 0.05, drag_significance: float = 3.0,
                 shared_bias_walk: float = 0.0, shared_bias_sigma: float = 0.0):
        if drag_c0 < 0:
            raise ValueError(f"drag_c0 must be >= 0 (drag opposes the motion), got {drag_c0}")
        if shared_bias_walk < 0 or shared_bias_sigma < 0:
            raise ValueError(f"shared_bias_walk and shared_bias_sigma must be >= 0, got {shared_bias_walk}, {shared_bias_sigma}")
        self.qa, self.qb, self.qd, self.qc = accel_noise ** 2, bias_walk ** 2, drag_bias_walk ** 2, drag_c_walk ** 2
        self.qs = shared_bias_walk ** 2
        self.pos_var, self.info_floor, self.gate2 = pos_sigma ** 2, info_floor, gate ** 2
        self.drag_learn_v_var = drag_learn_v_sigma ** 2
        self.drag_significance = drag_significance
        self.x = np.zeros(9)
        self.x[8] = drag_c0
        self.P = np.diag([0.0, 0.0, 0.5 ** 2, 0.5 ** 2, bias_sigma ** 2, bias_sigma ** 2,
                          drag_bias_sigma ** 2, drag_bias_sigma ** 2, drag_c_sigma ** 2])
        self.P[4:8, 4:8] += shared_bias_sigma ** 2 * np.kron(np.ones((2, 2)), np.eye(2))  # b = beta + ..., d = beta + ...
        self.started = False
        self.slips = 0
        self.drag_rejected = 0
        self.drag_velocity_updates = 0  # drag updates that measured the velocity (c significant)
        self.velocity_updates = 0  # visual velocities fused (update_velocity)
        self.velocity_rejected = 0
        self.observed_directions = 0  # directions the last match observed (not slips)

    def start(self, p_xy, v_xy, v_sigma: float = 0.5) -> None:
        self.x[:2], self.x[2:4] = p_xy, v_xy
        self.P[:4, :] = self.P[:, :4] = 0.0
        self.P[2, 2] = self.P[3, 3] = v_sigma ** 2
        self.started = True

    def predict(self, dt: float, f_level_xy, psi: float) -> None:
        if dt <= 0:
            return
        R = rot2(psi)
        a = R @ (np.asarray(f_level_xy, float) - self.x[4:6])
        self.x[:2] += self.x[2:4] * dt + 0.5 * a * dt * dt
        self.x[2:4] += a * dt
        F = np.eye(9)
        F[0:2, 2:4] = np.eye(2) * dt
        F[0:2, 4:6] = -0.5 * R * dt * dt
        F[2:4, 4:6] = -R * dt
        Q = np.zeros((9, 9))
        Q[0:2, 0:2] = np.eye(2) * self.qa * dt ** 3 / 3
        Q[0:2, 2:4] = Q[2:4, 0:2] = np.eye(2) * self.qa * dt ** 2 / 2
        Q[2:4, 2:4] = np.eye(2) * self.qa * dt
        Q[4:6, 4:6] = np.eye(2) * self.qb * dt
        Q[6:8, 6:8] = np.eye(2) * self.qd * dt
        if self.qs > 0:  # the accelerometer's own bias moves b and d alike (module docstring)
            Q[4:8, 4:8] += self.qs * dt * np.kron(np.ones((2, 2)), np.eye(2))
        Q[8, 8] = self.qc * dt
        self.P = F @ self.P @ F.T + Q

    @property
    def drag_significant(self) -> bool:
        """Whether the learnt drag is known to be positive well enough to measure the velocity."""
        return self.x[8] > self.drag_significance * math.sqrt(max(self.P[8, 8], 0.0)) and self.x[8] > 0.0

    def update_drag(self, f_body_xy, psi: float, sigma: float) -> bool:
        """Fuse the mean body-frame horizontal specific force ``f_body_xy`` (m/s^2, x fwd, y right)
        as the drag of the current velocity (heading ``psi``); gated at ``gate``. Which states it
        may change: see the module docstring."""
        Rt = rot2(psi).T
        vb = Rt @ self.x[2:4]
        c = self.x[8]
        pred = -c * vb + self.x[6:8]
        H = np.zeros((2, 9))
        H[:, 2:4] = -c * Rt
        H[:, 6:8] = np.eye(2)
        H[:, 8] = -vb
        nu = np.asarray(f_body_xy, float) - pred
        Rm = np.eye(2) * sigma ** 2
        S = H @ self.P @ H.T + Rm
        if float(nu @ np.linalg.solve(S, nu)) > 2.0 * self.gate2:
            self.drag_rejected += 1
            return False
        K = self.P @ H.T @ np.linalg.inv(S)
        matched = self.observed_directions >= 2
        if matched or not self.drag_significant:  # p, v, b are "consider" states
            K[0:6] = 0.0
        else:
            self.drag_velocity_updates += 1
        if not matched or np.linalg.eigvalsh(self.P[2:4, 2:4])[-1] > self.drag_learn_v_var:
            K[8] = 0.0  # the velocity is the filter's own (inertial or drag) guess: c is not learnt from it
        self.x += K @ nu
        IKH = np.eye(9) - K @ H
        self.P = IKH @ self.P @ IKH.T + K @ Rm @ K.T  # Joseph form: K is not the optimal gain
        self.P = 0.5 * (self.P + self.P.T)
        if self.x[8] < 0.0:
            self.x[8] = 0.0  # drag opposes the motion
        return True

    def update_velocity(self, v_xy, cov_xy: np.ndarray) -> bool:
        """Fuse a measured horizontal velocity (odometry frame, m/s) with covariance ``cov_xy``
        (2, 2): the camera's flow with the laser's depth (``visual_velocity.py``); gated at
        ``gate``. Moves every state, as any direct velocity measurement would."""
        H = np.zeros((2, 9))
        H[0, 2] = H[1, 3] = 1.0
        nu = np.asarray(v_xy, float) - self.x[2:4]
        S = self.P[2:4, 2:4] + np.asarray(cov_xy, float)
        if not np.all(np.isfinite(nu)) or float(nu @ np.linalg.solve(S, nu)) > 2.0 * self.gate2:
            self.velocity_rejected += 1
            return False
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x += K @ nu
        self.P -= K @ H @ self.P
        self.P = 0.5 * (self.P + self.P.T)
        if self.x[8] < 0.0:
            self.x[8] = 0.0
        self.velocity_updates += 1
        return True

    def update(self, z_xy, info_xy: np.ndarray) -> int:
        """Fuse a matched position; returns how many directions were observed."""
        lam, U = np.linalg.eigh(0.5 * (info_xy + info_xy.T))
        n = seen = 0
        for k in range(2):
            if not lam[k] > self.info_floor:
                continue
            h = np.zeros(9)
            h[:2] = U[:, k]
            nu = float(U[:, k] @ (np.asarray(z_xy, float) - self.x[:2]))
            Ph = self.P @ h
            S = float(h @ Ph) + 1.0 / lam[k] + self.pos_var
            n += 1
            if nu * nu > self.gate2 * S:  # a slip: follow it with the position only
                self.slips += 1
                self.x[:2] += nu * h[:2]
                continue
            seen += 1
            K = Ph / S
            self.x += K * nu
            self.P -= np.outer(K, Ph)
        self.P = 0.5 * (self.P + self.P.T)
        self.observed_directions = seen
        if self.x[8] < 0.0:
            self.x[8] = 0.0
        return n

    @property
    def velocity(self) -> np.ndarray:
        return self.x[2:4].copy()
