"""Configuration of EKF 2 (external vision + IMU, PX4 EKF2-like); names follow PX4's EKF2_* parameters.

Noise densities are continuous-time (per square-root hertz) so that they do not depend on the filter
rate: the discrete variance of one prediction step of length ``dt`` is ``density**2 * dt``.
"""

from __future__ import annotations

from enum import Enum

from floorhop.config import Section, param


class HeightRef(str, Enum):
    """Primary height source (EKF2_HGT_REF): the one the local z follows."""

    BARO = "baro"
    VISION = "vision"
    RANGE = "range"


class EkfConfig(Section):
    # --- rates, buffer, delays -------------------------------------------------------------
    filter_dt_ms: float = param(10.0, "IMU down-sampling period: the EKF predicts on delta angles/velocities over this interval (100 Hz)", unit="ms", ge=2.0, le=50.0)
    imu_max_dt_ms: float = param(50.0, "largest gap between two IMU samples that is integrated as is; longer gaps are clamped (and counted)", unit="ms", ge=1.0, le=1000.0)
    horizon_ms: float = param(120.0, "lag of the fusion horizon behind the newest IMU sample (IMU buffer length); must cover the age at which measurements arrive (transport latency + their *_delay_ms). The effective horizon is max(this, every *_delay_ms)", unit="ms", ge=0.0, le=1000.0)
    delay_compensation: bool = param(True, "False: fuse every measurement at its arrival on a zero-lag horizon (no IMU buffer); only for comparison")
    ev_delay_ms: float = param(0.0, "EKF2_EV_DELAY: subtracted from VisionSample.t_s to get the time the pose was valid (0 when the stamp is already the valid time, mapped by TIMESYNC)", unit="ms", ge=0.0, le=500.0)
    baro_delay_ms: float = param(0.0, "EKF2_BARO_DELAY: subtracted from the barometer stamp", unit="ms", ge=0.0, le=300.0)
    mag_delay_ms: float = param(0.0, "EKF2_MAG_DELAY: subtracted from the magnetometer stamp", unit="ms", ge=0.0, le=300.0)
    range_delay_ms: float = param(0.0, "EKF2_RNG_DELAY: subtracted from the range stamp", unit="ms", ge=0.0, le=300.0)
    late_tolerance_ms: float = param(150.0, "a measurement older than the fusion horizon by more than this is refused as stale; a younger late one is fused at once, shifted by the estimated velocity", unit="ms", ge=0.0, le=2000.0)
    future_tolerance_ms: float = param(500.0, "a measurement stamped later than the newest IMU sample by more than this is refused", unit="ms", ge=0.0, le=5000.0)

    # --- IMU process noise -----------------------------------------------------------------
    gyro_noise: float = param(0.005, "gyro white noise density (EKF2_GYR_NOISE as a density)", unit="rad/s/sqrt(Hz)", ge=1e-6, le=1.0)
    accel_noise: float = param(0.05, "accelerometer white noise density (EKF2_ACC_NOISE as a density)", unit="m/s^2/sqrt(Hz)", ge=1e-5, le=10.0)
    gyro_bias_noise: float = param(1e-4, "gyro bias random walk (EKF2_GYR_B_NOISE)", unit="rad/s^2/sqrt(Hz)", ge=0.0, le=0.1)
    accel_bias_noise: float = param(3e-3, "accelerometer bias random walk (EKF2_ACC_B_NOISE)", unit="m/s^3/sqrt(Hz)", ge=0.0, le=1.0)
    baro_bias_noise: float = param(0.01, "baro offset random walk when baro is not the height reference", unit="m/s/sqrt(Hz)", ge=0.0, le=10.0)
    gyro_bias_limit_rad_s: float = param(0.3, "the gyro bias estimate is clipped to +-this", unit="rad/s", ge=0.0, le=2.0)
    accel_bias_limit_m_s2: float = param(0.4, "EKF2_ABL_LIM: the accelerometer bias estimate is clipped to +-this", unit="m/s^2", ge=0.0, le=5.0)
    gravity_m_s2: float = param(9.80665, "gravity magnitude", unit="m/s^2", ge=9.7, le=9.9)

    # --- initialisation --------------------------------------------------------------------
    init_imu_samples: int = param(100, "raw IMU samples averaged at rest for the tilt alignment", ge=1, le=10000)
    init_accel_tol_m_s2: float = param(1.0, "tilt alignment waits while |mean accel| differs from g by more than this", unit="m/s^2", ge=0.01, le=5.0)
    init_gyro_bias_from_rest: bool = param(True, "start the gyro bias at the mean gyro of the alignment window (a gyro calibration at rest), if under init_gyro_bias_std_rad_s * 5")
    init_tilt_std_rad: float = param(0.05, "initial roll/pitch standard deviation", unit="rad", ge=1e-4, le=1.0)
    init_yaw_std_rad: float = param(0.5, "initial yaw standard deviation (from the magnetometer; pi without one)", unit="rad", ge=1e-3, le=3.2)
    init_vel_std_m_s: float = param(0.5, "initial velocity standard deviation", unit="m/s", ge=1e-3, le=10.0)
    init_pos_std_m: float = param(0.5, "initial position standard deviation", unit="m", ge=1e-3, le=100.0)
    init_gyro_bias_std_rad_s: float = param(0.02, "initial gyro bias standard deviation", unit="rad/s", ge=0.0, le=1.0)
    init_accel_bias_std_m_s2: float = param(0.1, "initial accelerometer bias standard deviation (EKF2_ABIAS_INIT; the horizontal part is only observable through yaw changes, so a tight prior keeps it from absorbing early tilt errors)", unit="m/s^2", ge=0.0, le=5.0)

    # --- external vision (EKF2_EV_*) ---------------------------------------------------------
    ev_fuse_pos: bool = param(True, "EKF2_EV_CTRL bit 0: fuse the vision horizontal position")
    ev_fuse_vel: bool = param(True, "EKF2_EV_CTRL bit 2: fuse the vision velocity when the sample has one")
    ev_fuse_yaw: bool = param(True, "EKF2_EV_CTRL bit 3: fuse the vision yaw (and align the yaw to it)")
    ev_noise_mode: int = param(0, "EKF2_EV_NOISE_MD: 0 the sample's covariance, each variance bounded below by its EKF2_EV*_NOISE (the parameter when the covariance is unknown: NaN, negative); 1 the parameters only", ge=0, le=1)
    ev_quality_min: int = param(0, "EKF2_EV_QMIN: samples whose quality (ODOMETRY.quality, 0 unknown) is under this are not fused (0: quality ignored)", ge=0, le=100)
    ev_pos_noise_m: float = param(0.01, "EKF2_EVP_NOISE: position std, the lower bound of the sample's (EKF2_EV_NOISE_MD 0) and the value without one. PX4's default is 0.1; 0.01 (PX4's minimum) here, where the vision is mocap or laser SLAM at mm-cm: a 0.1 m bound costs the mocap estimate its sub-cm accuracy", unit="m", ge=1e-4, le=10.0)
    ev_vel_noise_m_s: float = param(0.1, "EKF2_EVV_NOISE: velocity std, the lower bound of the sample's (EKF2_EV_NOISE_MD 0) and the value without one", unit="m/s", ge=1e-4, le=10.0)
    ev_yaw_noise_rad: float = param(0.05, "EKF2_EVA_NOISE: yaw std, the lower bound of the sample's (EKF2_EV_NOISE_MD 0) and the value without one", unit="rad", ge=1e-4, le=1.0)
    ev_noise_floor_m: float = param(2e-4, "absolute lower bound on every vision position / velocity std (PX4 hard-codes 0.01)", unit="m", ge=0.0, le=1.0)
    ev_yaw_noise_floor_rad: float = param(1e-3, "absolute lower bound on the vision yaw std", unit="rad", ge=0.0, le=1.0)
    ev_pos_gate: float = param(5.0, "EKF2_EVP_GATE: position innovation gate", unit="SD", ge=1.0, le=100.0)
    ev_vel_gate: float = param(3.0, "EKF2_EVV_GATE: velocity innovation gate", unit="SD", ge=1.0, le=100.0)
    ev_yaw_gate: float = param(5.0, "EKF2_EVA_GATE: yaw innovation gate", unit="SD", ge=1.0, le=100.0)
    ev_timeout_s: float = param(0.4, "vision counts as lost (fusion stops, vision_fusing False) after this long without a sample", unit="s", ge=0.05, le=10.0)
    reject_reset_s: float = param(1.0, "a reference measurement (vision position, velocity or yaw, reference height) rejected this long while samples keep coming resets the state to it (0: never); PX4's fusion-failing timeout", unit="s", ge=0.0, le=30.0)

    # --- validity after aiding stops ---------------------------------------------------------
    noaid_timeout_s: float = param(1.0, "EKF2_NOAID_TOUT: horizontal dead-reckoning is reported valid this long after the last position fusion", unit="s", ge=0.0, le=30.0)
    max_eph_m: float = param(1.0, "horizontal position invalid once its std (sqrt(var_n + var_e)) exceeds this", unit="m", ge=0.01, le=100.0)
    max_evh_m_s: float = param(1.0, "horizontal velocity invalid once its std exceeds this", unit="m/s", ge=0.01, le=100.0)
    max_epv_m: float = param(1.0, "vertical position invalid once its std exceeds this", unit="m", ge=0.01, le=100.0)
    hgt_timeout_s: float = param(1.0, "height is reported valid this long after the last height fusion", unit="s", ge=0.05, le=30.0)
    noaid_noise_m: float = param(10.0, "EKF2_NOAID_NOISE: std of the fake position held without horizontal aiding (CONST_POS_MODE)", unit="m", ge=0.1, le=100.0)
    noaid_noise_ground_m: float = param(0.5, "std of the fake position held before the first vision sample, when the vehicle is assumed to wait on the ground (PX4 uses 0.5 m when landed)", unit="m", ge=0.01, le=100.0)
    fake_fusion_period_s: float = param(0.2, "period of the fake position / height fusion", unit="s", ge=0.01, le=5.0)

    # --- height ------------------------------------------------------------------------------
    hgt_ref: HeightRef = param(HeightRef.VISION, "EKF2_HGT_REF: primary height source (baro, vision, range)")
    baro_fuse: bool = param(True, "fuse the barometer (as reference, or with an offset state otherwise)")
    baro_noise_m: float = param(0.5, "EKF2_BARO_NOISE: baro height std", unit="m", ge=1e-3, le=20.0)
    baro_gate: float = param(5.0, "EKF2_BARO_GATE", unit="SD", ge=1.0, le=100.0)
    range_noise_m: float = param(0.05, "EKF2_RNG_NOISE: range std when the caller gives no variance", unit="m", ge=1e-4, le=10.0)
    range_gate: float = param(5.0, "EKF2_RNG_GATE", unit="SD", ge=1.0, le=100.0)
    range_min_m: float = param(0.05, "shorter ranges are refused", unit="m", ge=0.0, le=10.0)
    range_max_m: float = param(30.0, "longer ranges are refused", unit="m", ge=0.1, le=500.0)
    range_max_tilt_rad: float = param(0.6, "ranges taken with more tilt are refused", unit="rad", ge=0.0, le=1.5)
    terrain_noise_m_s: float = param(0.5, "EKF2_TERR_NOISE: floor height random walk of the terrain (AGL) estimator", unit="m/s/sqrt(Hz)", ge=0.0, le=10.0)

    # --- magnetometer ------------------------------------------------------------------------
    mag_fuse: bool = param(True, "fuse the magnetic heading until vision has aligned the yaw")
    mag_yaw_noise_rad: float = param(0.2, "EKF2_HEAD_NOISE: magnetic heading std", unit="rad", ge=1e-3, le=3.0)
    mag_gate: float = param(3.0, "EKF2_HDG_GATE", unit="SD", ge=1.0, le=100.0)
    mag_declination_rad: float = param(0.0, "magnetic declination (EKF2_MAG_DECL), east positive", unit="rad", ge=-3.2, le=3.2)
