"""Plain data passed between the firmware's step objects (as PX4's uORB messages, without uORB).

All vectors are numpy float arrays in SI units; world frame NED, body frame FRD; quaternions
[w, x, y, z] body->world (see ``floorhop.geometry``). NaN in a setpoint field means "not
controlled" (PX4 ``trajectory_setpoint`` semantics).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _nan3() -> np.ndarray:
    return np.full(3, np.nan)


@dataclass
class ImuSample:
    """One IMU reading: time of sample (s, simulated), specific force (m/s^2, FRD), body rates (rad/s)."""

    t_s: float
    accel_frd_m_s2: np.ndarray
    gyro_frd_rad_s: np.ndarray


@dataclass
class BaroSample:
    t_s: float
    pressure_pa: float
    temperature_c: float


@dataclass
class MagSample:
    t_s: float
    field_frd_gauss: np.ndarray


@dataclass
class VisionSample:
    """External pose (ODOMETRY / VISION_POSITION_ESTIMATE), already in NED and in the autopilot's clock.

    ``t_s`` is the time the pose was valid (after TIMESYNC mapping); ``position_var_m2``,
    ``yaw_var_rad2`` and ``velocity_var_m2_s2`` (NED, (m/s)^2) come from the message's covariances
    (NaN or negative: unknown, EKF2 uses EKF2_EVP/EVA/EVV_NOISE; see EKF2_EV_NOISE_MD).
    ``reset_counter`` changes on every discontinuity of the source frame. ``quality``: ODOMETRY's
    0..100 (0 unknown), compared with EKF2_EV_QMIN.
    """

    t_s: float
    position_ned_m: np.ndarray
    q: np.ndarray
    velocity_ned_m_s: np.ndarray = field(default_factory=_nan3)
    position_var_m2: np.ndarray = field(default_factory=_nan3)
    yaw_var_rad2: float = float("nan")
    reset_counter: int = 0
    velocity_var_m2_s2: np.ndarray = field(default_factory=_nan3)
    quality: int = 0


@dataclass
class Estimate:
    """What EKF2 publishes (vehicle_local_position + vehicle_attitude).

    ``attitude_valid``: the tilt is aligned (False before, when ``q`` is a placeholder).
    ``reset_counter_xy/z`` count the estimator's position/height resets (a vision re-anchor on a
    ``reset_counter`` change, a vision restart, a reset after rejections...); ``reset_delta_xy_m``
    (north, east) and ``reset_delta_z_m`` are the jump of the last one (new - old, m), as PX4's
    ``delta_xy`` / ``delta_z``. A reset moves the estimate, not the vehicle: whatever holds a
    position derived from the vehicle's state (a hold point, a trajectory point) shifts by the delta
    when the counter changes, so the vehicle does not fly the jump.
    """

    t_s: float
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    q: np.ndarray
    omega_frd_rad_s: np.ndarray
    xy_valid: bool = False
    z_valid: bool = False
    v_xy_valid: bool = False
    v_z_valid: bool = False
    yaw_valid: bool = False
    vision_fusing: bool = False
    attitude_valid: bool = True  # False before the tilt alignment (PX4 publishes no vehicle_attitude then)
    position_std_m: np.ndarray = field(default_factory=lambda: np.full(3, np.inf))
    reset_counter_xy: int = 0
    reset_counter_z: int = 0
    reset_delta_xy_m: np.ndarray = field(default_factory=lambda: np.zeros(2))
    reset_delta_z_m: float = 0.0


@dataclass
class TrajectorySetpoint:
    """Position/velocity/acceleration/yaw target in NED; NaN fields are not controlled.

    ``reset_counter_xy/z``: the estimator frame (``Estimate.reset_counter_*``) the position was
    expressed in when the setpoint was made; None means "the current one". The position
    controller moves a setpoint made before a reset by the reset's delta (PX4 mc_pos_control's
    adjustment of an older setpoint), e.g. the last offboard setpoint until a new one arrives.
    """

    position_ned_m: np.ndarray = field(default_factory=_nan3)
    velocity_ned_m_s: np.ndarray = field(default_factory=_nan3)
    acceleration_ned_m_s2: np.ndarray = field(default_factory=_nan3)
    yaw_rad: float = float("nan")
    yaw_rate_rad_s: float = float("nan")
    reset_counter_xy: int | None = None
    reset_counter_z: int | None = None


@dataclass
class AttitudeSetpoint:
    """Output of the position controller: desired attitude and collective thrust (N, along -z body)."""

    q_d: np.ndarray
    thrust_n: float
    yaw_rate_ff_rad_s: float = 0.0


@dataclass
class ActuatorCommand:
    """Normalised motor commands in [0, 1], PX4 quad-X order (1 front-right, 2 rear-left, 3 front-left, 4 rear-right)."""

    motors: np.ndarray
    armed: bool = False
