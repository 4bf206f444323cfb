"""Datasheet-like configuration of the simulated sensors (one section per sensor).

Defaults and where they come from:

- IMU: noise densities and bias random walks of the ADIS16448 figures used by the PX4/RotorS
  Gazebo IMU plugin, with turn-on biases as left after a factory/PX4 calibration. The gyro and
  accelerometer biases are first-order Gauss-Markov processes (correlation time ``tau``) driven
  by the random walk: for times much shorter than ``tau`` they behave as a random walk, and the
  Allan-deviation floor ("bias instability") is about ``random_walk * sqrt(tau) * 0.664``.
- Magnetometer: the Earth field at the University of Pennsylvania, Philadelphia (39.95 N,
  75.19 W; the paper's lab), approximately as given by the World Magnetic Model around 2020:
  total intensity 0.52 gauss, inclination 66.8 deg (down), declination -11.8 deg (west).
- Barometer: an MS5611-class sensor (about 1.5 Pa rms at its highest oversampling, i.e. about
  12 cm), an indoor drift as a slow random walk, origin elevation 12 m (Philadelphia).
- Laser: Hokuyo UTM-30LX (270 deg in 1081 steps of 0.25 deg, 40 Hz, 0.1-30 m, +-10 mm below
  10 m and +-30 mm beyond per its datasheet), with mirrors as in the paper (Sect. II); no faults
  unless scheduled (``faults``, failure injection: ``sensors/laser_faults.py``).
- Camera: a global-shutter mono camera as on the paper's vehicle, 376x240 (752x480 binned).
"""

from __future__ import annotations

import numpy as np
from pydantic import Field

from autopilot_sim.sensors.laser_faults import LaserFault
from floorhop.config import Section, param


class ImuConfig(Section):
    rate_hz: float = param(250.0, "sample rate (the firmware's attitude loop runs off it)", "Hz", ge=200.0, le=2000.0)
    gyro_noise_density: float = param(3.394e-4, "gyro white noise density", "rad/s/sqrt(Hz)", ge=0.0)
    gyro_bias_random_walk: float = param(3.8785e-5, "gyro bias random walk (drives the Gauss-Markov bias)", "rad/s^2/sqrt(Hz)", ge=0.0)
    gyro_bias_correlation_time_s: float = param(1000.0, "gyro bias correlation time", "s", ge=1.0)
    gyro_turn_on_bias_sigma: float = param(2.0e-3, "std of the constant per-axis gyro bias drawn at start", "rad/s", ge=0.0)
    gyro_scale_error_sigma: float = param(2.0e-3, "std of the per-axis gyro scale factor error", "1", ge=0.0, le=0.1)
    gyro_range_rad_s: float = param(34.9, "gyro full-scale range (+-, saturates), 2000 deg/s", "rad/s", ge=1.0)
    accel_noise_density: float = param(4.0e-3, "accelerometer white noise density", "m/s^2/sqrt(Hz)", ge=0.0)
    accel_bias_random_walk: float = param(6.0e-3, "accelerometer bias random walk", "m/s^3/sqrt(Hz)", ge=0.0)
    accel_bias_correlation_time_s: float = param(300.0, "accelerometer bias correlation time", "s", ge=1.0)
    accel_turn_on_bias_sigma: float = param(0.03, "std of the constant per-axis accelerometer bias drawn at start", "m/s^2", ge=0.0)
    accel_scale_error_sigma: float = param(2.0e-3, "std of the per-axis accelerometer scale factor error", "1", ge=0.0, le=0.1)
    accel_range_m_s2: float = param(156.9, "accelerometer full-scale range (+-, saturates), 16 g", "m/s^2", ge=10.0)
    trim_enabled: bool = param(False, "mount the IMU with a small roll/pitch misalignment (paper Sect. III-D 'IMU trim')")
    trim_roll_deg: float = param(1.0, "IMU mounting roll misalignment relative to the body frame", "deg", ge=-10.0, le=10.0)
    trim_pitch_deg: float = param(-0.8, "IMU mounting pitch misalignment relative to the body frame", "deg", ge=-10.0, le=10.0)


class MagConfig(Section):
    rate_hz: float = param(50.0, "sample rate", "Hz", ge=1.0, le=500.0)
    earth_field_gauss: float = param(0.52, "total intensity of the Earth field at the site (Philadelphia)", "gauss", ge=0.1, le=0.7)
    inclination_deg: float = param(66.8, "inclination (dip) of the field, positive down", "deg", ge=-90.0, le=90.0)
    declination_deg: float = param(-11.8, "declination, positive east of true north", "deg", ge=-180.0, le=180.0)
    noise_sigma_gauss: float = param(3.0e-3, "white noise std per axis", "gauss", ge=0.0)
    distortion_gauss: float = param(0.06, "rms magnitude of the indoor field distortion (steel, wiring)", "gauss", ge=0.0, le=1.0)
    distortion_wavelength_min_m: float = param(2.0, "shortest spatial wavelength of the distortion", "m", ge=0.2)
    distortion_wavelength_max_m: float = param(12.0, "longest spatial wavelength of the distortion", "m", ge=0.2)
    distortion_modes: int = param(24, "number of random Fourier modes of the distortion field", "", ge=0, le=512)
    distortion_seed: int = param(7, "seed of the distortion field (a property of the building, not of a run)", "", ge=0)
    range_gauss: float = param(4.0, "full-scale range (+-, saturates)", "gauss", ge=0.5)


class BaroConfig(Section):
    rate_hz: float = param(50.0, "sample rate", "Hz", ge=1.0, le=500.0)
    origin_altitude_m: float = param(12.0, "altitude above mean sea level of the world origin (ground floor)", "m", ge=-400.0, le=8000.0)
    noise_sigma_pa: float = param(1.5, "white noise std", "Pa", ge=0.0)
    drift_random_walk_pa: float = param(0.1, "random walk of the offset (weather, ventilation)", "Pa/sqrt(s)", ge=0.0)
    temperature_c: float = param(22.0, "reported (indoor) temperature", "degC", ge=-40.0, le=85.0)
    temperature_noise_c: float = param(0.05, "white noise std of the reported temperature", "degC", ge=0.0)


class LaserConfig(Section):
    rate_hz: float = param(40.0, "scan rate (one mirror revolution per scan)", "Hz", ge=1.0, le=100.0)
    beams: int = param(1081, "beams per scan", "", ge=3, le=4000)
    angle_min_deg: float = param(-135.0, "angle of the first beam (ROS LaserScan, CCW about the laser's up axis, 0 forward)", "deg", ge=-180.0, le=0.0)
    angle_increment_deg: float = param(0.25, "angle between beams", "deg", ge=0.01, le=5.0)
    steps_per_revolution: int = param(1440, "beam slots per full 360 deg revolution (time_increment = scan period / this)", "", ge=3)
    range_min_m: float = param(0.1, "minimum range (closer returns are reported as -inf, REP 117)", "m", ge=0.0)
    range_max_m: float = param(30.0, "maximum range (no return beyond it: +inf, REP 117)", "m", ge=0.5)
    noise_sigma_near_m: float = param(0.01, "range noise std below noise_switch_range_m", "m", ge=0.0)
    noise_sigma_far_m: float = param(0.03, "range noise std at and beyond noise_switch_range_m", "m", ge=0.0)
    noise_switch_range_m: float = param(10.0, "range at which the noise std switches from near to far", "m", ge=0.0)
    dropout_prob: float = param(0.005, "probability that a beam returns nothing (reported as +inf)", "", ge=0.0, le=1.0)
    mirror_down_beams: int = param(20, "beams at angle_min deflected straight down by a mirror", "", ge=0, le=200)
    mirror_up_beams: int = param(20, "beams at angle_max deflected straight up by a mirror", "", ge=0, le=200)
    mirror_distance_m: float = param(0.0, "distance from the laser centre to the mirrors along the beam (included in the reported range)", "m", ge=0.0, le=0.5)
    offset_frd_m: tuple[float, float, float] = param((0.0, 0.0, 0.0), "laser centre in the body frame (FRD)", "m")
    mount_rpy_deg: tuple[float, float, float] = param((0.0, 0.0, 0.0), "laser frame orientation relative to the body (roll, pitch, yaw, ZYX)", "deg")
    intensities: bool = param(False, "fill LaserScan.intensities (surface-kind reflectivity over range); empty otherwise")
    faults: list[LaserFault] = param([], "scheduled faults: beams that return nothing (+inf) in a time window, e.g. [{start_s: 20, duration_s: 6, beams: mirror}] (see sensors/laser_faults.py)")


class CameraConfig(Section):
    rate_hz: float = param(10.0, "frame rate", "Hz", ge=1.0, le=60.0)
    width_px: int = param(376, "image width", "px", ge=8, le=4096)
    height_px: int = param(240, "image height", "px", ge=8, le=4096)
    hfov_deg: float = param(90.0, "horizontal field of view (pinhole, square pixels)", "deg", ge=10.0, le=150.0)
    pitch_deg: float = param(0.0, "camera pitch relative to the body's forward axis, positive up", "deg", ge=-90.0, le=90.0)
    offset_frd_m: tuple[float, float, float] = param((0.05, 0.0, 0.03), "camera centre in the body frame (FRD)", "m")
    max_range_m: float = param(40.0, "farthest surface rendered; beyond it the background", "m", ge=1.0)
    background: float = param(0.6, "brightness (0-1) where no surface is hit (sky, open stairwell)", "", ge=0.0, le=1.0)
    falloff_m: float = param(15.0, "distance at which the brightness has dropped to half (1 / (1 + (d/falloff)^2))", "m", ge=0.1)
    shade_wall: float = param(1.0, "brightness factor of walls", "", ge=0.0, le=2.0)
    shade_floor: float = param(0.8, "brightness factor of floors and other up-facing surfaces", "", ge=0.0, le=2.0)
    shade_ceiling: float = param(0.9, "brightness factor of ceilings (down-facing surfaces)", "", ge=0.0, le=2.0)
    shade_obstacle: float = param(0.85, "brightness factor of obstacles", "", ge=0.0, le=2.0)
    noise_sigma_dn: float = param(2.0, "read noise std in grey levels (0-255)", "DN", ge=0.0)
    exposure_sigma: float = param(0.05, "std of the log-gain exposure variation (stationary)", "", ge=0.0, le=1.0)
    exposure_time_constant_s: float = param(4.0, "correlation time of the exposure variation", "s", ge=0.01)


class SensorsConfig(Section):
    """All simulated sensors. Their noise is seeded by the run's seed through ``sensor_rngs``."""

    imu: ImuConfig = Field(default_factory=ImuConfig, description="IMU (gyro + accelerometer)")
    mag: MagConfig = Field(default_factory=MagConfig, description="magnetometer")
    baro: BaroConfig = Field(default_factory=BaroConfig, description="barometer")
    laser: LaserConfig = Field(default_factory=LaserConfig, description="scanning laser with mirrors")
    camera: CameraConfig = Field(default_factory=CameraConfig, description="mono camera")


SENSOR_NAMES = ("imu", "mag", "baro", "laser", "camera")


def sensor_rngs(seed: int) -> dict[str, np.random.Generator]:
    """One independent, reproducible generator per sensor (``SeedSequence.spawn``), so adding draws
    to one sensor does not change the noise of the others."""
    children = np.random.SeedSequence(seed).spawn(len(SENSOR_NAMES))
    return {name: np.random.default_rng(c) for name, c in zip(SENSOR_NAMES, children)}
