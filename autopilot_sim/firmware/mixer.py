"""Quad-X mixer: collective thrust (N) and body torques (N m, FRD) -> motor commands in [0, 1].

Motor order, positions and spin directions are PX4's quad-X (``quad_x`` geometry, seen from above,
x forward, y right)::

        3 (FL, CW)    1 (FR, CCW)
                 \\  /
                  \\/
                  /\\
                 /  \\
        2 (RL, CCW)   4 (RR, CW)

motor  position (x, y) / (L/sqrt2)   spin   yaw torque sign (FRD, reaction of the rotor)
  1          (+1, +1)                 CCW       +
  2          (-1, -1)                 CCW       +
  3          (+1, -1)                 CW        -
  4          (-1, +1)                 CW        -

A rotor at ``(x, y)`` pushing ``T`` along body -z gives roll torque ``-y T`` and pitch torque
``+x T``; a CCW rotor (seen from above) drags the body clockwise, i.e. positive yaw about FRD z,
with torque ``(k_m / k_f) T`` (PX4 ``KM > 0`` for CCW).

Airframe model inverted here (the vehicle's steady state): ``T_i = k_f (u_i w_max)^2``, so with
``T_max = k_f w_max^2`` and ``t_i = T_i / T_max``, ``u_i = sqrt(t_i)``. The allocation is done
on the normalised thrusts ``t_i`` (linear in thrust and torque) with PX4's sequential
desaturation (``ControlAllocationSequentialDesaturation``, airmode off):

1. mix roll, pitch and collective; shift the collective to unsaturate (only down, unless airmode);
2. reduce roll, then pitch, until the motors fit (roll/pitch come before yaw);
3. add yaw and reduce it to fit, allowing ``yaw_headroom_frac`` above full thrust;
4. reduce the collective (never raise it) to absorb that headroom, then clip to [0, 1].

The collective is thus kept unless full thrust leaves no room for roll/pitch. After each call
``saturation_positive`` / ``saturation_negative`` (roll, pitch, yaw) tell which torque could not be
delivered and in which direction, for the rate controller's anti-windup (PX4 control_allocator_status).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from autopilot_sim.firmware.control_config import MixerConfig

log = logging.getLogger(__name__)

# PX4 quad-X: unit position directions (x forward, y right) and spin (+1 CCW) of motors 1..4.
QUAD_X_POSITIONS = np.array([[1.0, 1.0], [-1.0, -1.0], [1.0, -1.0], [-1.0, 1.0]]) / math.sqrt(2.0)
QUAD_X_SPIN_CCW = np.array([1.0, 1.0, -1.0, -1.0])


def quad_x_effectiveness(k_f: float, k_m: float, w_max_rad_s: float, arm_length_m: float) -> np.ndarray:
    """4x4 map from normalised motor thrusts ``t`` (0..1) to ``[roll, pitch, yaw] (N m), thrust (N)``."""
    t_max = k_f * w_max_rad_s**2
    pos = QUAD_X_POSITIONS * arm_length_m
    return t_max * np.vstack([-pos[:, 1], pos[:, 0], QUAD_X_SPIN_CCW * (k_m / k_f), np.ones(4)])


def _desaturation_gain(vec: list[float], t: list[float], t_min: float, t_max: float) -> float:
    """PX4 ``computeDesaturationGain``: the k that moves ``t + k vec`` out of saturation as far as possible."""
    k_min = 0.0
    k_max = 0.0
    for v, ti in zip(vec, t):
        if -1e-12 < v < 1e-12:
            continue
        if ti < t_min:
            k = (t_min - ti) / v
        elif ti > t_max:
            k = (t_max - ti) / v
        else:
            continue
        if k < k_min:
            k_min = k
        if k > k_max:
            k_max = k
    return k_min + k_max


def _desaturate(t: list[float], vec: list[float], t_min: float, t_max: float, sign: int = 0) -> None:
    """PX4 ``desaturateActuators`` in place; ``sign`` -1/+1 allows only decreasing/increasing along ``vec``."""
    for half in (1.0, 0.5):  # a second half step balances the saturation between opposite motors (as PX4)
        k = half * _desaturation_gain(vec, t, t_min, t_max)
        if k == 0.0 or (sign < 0 and k > 0.0) or (sign > 0 and k < 0.0):
            return
        for i in range(4):
            t[i] += k * vec[i]


class Mixer:
    """Quad-X mixer inverting ``T_i = k_f (u_i w_max)^2`` (see module docstring for order/spin).

    Parameters are the airframe's: ``k_f`` thrust coefficient (N/(rad/s)^2), ``k_m`` rotor drag
    moment coefficient (N m/(rad/s)^2), ``w_max_rad_s`` rotor speed at command 1, ``arm_length_m``
    centre to rotor axis.
    """

    def __init__(self, k_f: float, k_m: float, w_max_rad_s: float, arm_length_m: float, cfg: MixerConfig | None = None):
        for name, v in (("k_f", k_f), ("k_m", k_m), ("w_max_rad_s", w_max_rad_s), ("arm_length_m", arm_length_m)):
            if not (math.isfinite(v) and v > 0.0):
                raise ValueError(f"Mixer: {name} must be finite and > 0 (got {v})")
        self.cfg = cfg or MixerConfig()
        self.effectiveness = quad_x_effectiveness(k_f, k_m, w_max_rad_s, arm_length_m)
        self._mix = np.linalg.inv(self.effectiveness)  # columns: roll, pitch, yaw, thrust
        self._m_roll, self._m_pitch, self._m_yaw, self._m_thrust = (self._mix[:, i].tolist() for i in range(4))
        self._eff = self.effectiveness.tolist()
        self.max_thrust_n = float(4.0 * k_f * w_max_rad_s**2)
        self.saturation_positive = np.zeros(3, dtype=bool)
        self.saturation_negative = np.zeros(3, dtype=bool)
        self.thrust_achieved_n = 0.0

    def update(self, thrust_n: float, torque_frd_nm: np.ndarray) -> np.ndarray:
        """Motor commands ``u`` (4,) in [0, 1], PX4 order, for the collective ``thrust_n`` (N, along
        body -z, >= 0) and ``torque_frd_nm`` (3,) (N m); updates the saturation flags."""
        tau = torque_frd_nm.tolist() if isinstance(torque_frd_nm, np.ndarray) else list(torque_frd_nm)
        if len(tau) != 3 or not math.isfinite(thrust_n + sum(tau)):
            raise ValueError(f"Mixer.update: need a finite thrust and a finite (3,) torque (got {thrust_n}, {tau})")
        roll, pitch, yaw = (float(v) for v in tau)
        thrust = max(float(thrust_n), 0.0)
        mr, mp, my, mt = self._m_roll, self._m_pitch, self._m_yaw, self._m_thrust
        # 1-2: roll, pitch and collective; collective first (down only unless airmode), then roll, pitch
        t = [roll * mr[i] + pitch * mp[i] + thrust * mt[i] for i in range(4)]
        _desaturate(t, mt, 0.0, 1.0, sign=0 if self.cfg.airmode else -1)
        _desaturate(t, mr, 0.0, 1.0)
        _desaturate(t, mp, 0.0, 1.0)
        # 3-4: yaw with some headroom above full thrust, then the collective absorbs the headroom
        t = [t[i] + yaw * my[i] for i in range(4)]
        _desaturate(t, my, 0.0, 1.0 + self.cfg.yaw_headroom_frac)
        _desaturate(t, mt, 0.0, 1.0, sign=-1)
        _desaturate(t, my, 0.0, 1.0)  # what the collective could not absorb comes off the yaw, never off roll/pitch
        t = [0.0 if v < 0.0 else (1.0 if v > 1.0 else v) for v in t]

        e = self._eff
        achieved = [e[r][0] * t[0] + e[r][1] * t[1] + e[r][2] * t[2] + e[r][3] * t[3] for r in range(4)]
        self.thrust_achieved_n = achieved[3]
        sat_pos, sat_neg = [False] * 3, [False] * 3
        for i, want in enumerate((roll, pitch, yaw)):
            un = want - achieved[i]
            tol = 1e-6 * (1.0 + abs(achieved[i]))
            sat_pos[i], sat_neg[i] = un > tol, un < -tol
        self.saturation_positive = np.array(sat_pos)
        self.saturation_negative = np.array(sat_neg)
        return np.sqrt(t)

    def motor_thrusts_n(self, u: np.ndarray) -> np.ndarray:
        """Per-motor steady-state thrust (N) of commands ``u`` (the airframe model this mixer inverts)."""
        return np.square(np.asarray(u, dtype=float)) * (self.max_thrust_n / 4.0)
