"""EKF 2's vision observation noise as PX4's EKF2_EV_NOISE_MD / EKF2_EVP_NOISE / EKF2_EVV_NOISE /
EKF2_EVA_NOISE (``ekf_vision``), EKF2_EV_QMIN, the velocity reset after rejections, and the ODOMETRY
velocity covariance at the wire boundary (``convert.velocity_variances``).

A vehicle at rest (IMU 400 Hz, baro and magnetometer 50 Hz, vision 40 Hz): the filter, not a
trajectory, is what is under test, so the answers are analytic (variances) or counts."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from pydantic import ValidationError

from autopilot_sim.firmware.ekf import Ekf
from autopilot_sim.firmware.ekf_config import EkfConfig
from autopilot_sim.firmware.ekf_vision import ev_variances
from autopilot_sim.firmware.params import ParamStore, default_param_defs
from autopilot_sim.firmware.types import BaroSample, ImuSample, MagSample, VisionSample
from autopilot_sim.mavlink import convert as cv
from floorhop.geometry import euler_to_quat

G = 9.80665
NAN3 = np.full(3, np.nan)
Q0 = euler_to_quat(0.0, 0.0, 0.0)


class Rest:
    """Drive an :class:`Ekf` with a vehicle at rest at the origin; vision samples from ``vision(t)``."""

    def __init__(self, **cfg):
        self.ekf = Ekf(EkfConfig(**cfg))
        self.t = 0.0
        self.est = []  # (t, position, velocity) at every update

    def run(self, seconds: float, vision=None) -> "Rest":
        f, m = np.array([0.0, 0.0, -G]), np.array([0.21, 0.0, 0.42])
        for _ in range(int(round(seconds * 400))):
            k = int(round(self.t * 400)) + 1
            self.t = k / 400
            self.ekf.predict_imu(ImuSample(self.t, f, np.zeros(3)))
            if k % 8 == 0:
                self.ekf.fuse_mag(MagSample(self.t, m))
                self.ekf.fuse_baro(BaroSample(self.t, 100000.0, 20.0))
            if vision is not None and k % 10 == 0:
                self.ekf.fuse_vision(vision(self.t - 0.02))
            e = self.ekf.update(self.t)
            self.est.append((self.t, e.position_ned_m.copy(), e.velocity_ned_m_s.copy()))
        return self

    def series(self, t0: float = -math.inf):
        t = np.array([e[0] for e in self.est])
        m = t > t0
        return t[m], np.array([e[1] for e in self.est])[m], np.array([e[2] for e in self.est])[m]


def pose(p=(0.0, 0.0, 0.0), var=NAN3, v=NAN3, v_var=NAN3, yaw_var=math.nan, quality=0):
    return lambda t: VisionSample(t, np.array(p, float), Q0, velocity_ned_m_s=np.array(v, float),
                                  position_var_m2=np.array(var, float), yaw_var_rad2=yaw_var,
                                  velocity_var_m2_s2=np.array(v_var, float), quality=quality)


def first_fix_variance(sample: VisionSample, **cfg) -> float:
    """P[north, north] just after the first vision sample has reset the position to it."""
    r = Rest(**cfg).run(0.5)  # aligned, no vision yet
    ekf = r.ekf
    sample.t_s = r.t
    assert ekf.fuse_vision(sample)
    before = ekf.counters.ev_resets
    while ekf.counters.ev_resets == before:
        r.run(0.0025)
    return float(ekf.covariance[6, 6])


# --- the rule itself ------------------------------------------------------------------------------
def test_ev_variances_is_px4s_bound_or_replacement():
    assert ev_variances([0.04, 1e-8, 0.09], 0.1, 0.0, True) == pytest.approx([0.04, 0.01, 0.09])
    assert ev_variances([0.04, math.nan, 0.09], 0.1, 0.0, True) == pytest.approx([0.01] * 3)  # unknown: all param
    assert ev_variances([-1.0, 0.5, 0.5], 0.1, 0.0, True) == pytest.approx([0.01, 0.5, 0.5])  # negative: bounded up
    assert ev_variances([0.04, 0.5, 0.5], 0.1, 0.0, False) == pytest.approx([0.01] * 3)  # mode 1: parameters only
    assert ev_variances([1e-12], 1e-4, 2e-4, True) == pytest.approx([4e-8])  # the absolute floor under a tiny param


def test_config_and_parameter_table_carry_px4_names_and_defaults():
    c = EkfConfig()
    assert (c.ev_noise_mode, c.ev_quality_min, c.ev_vel_noise_m_s, c.ev_yaw_noise_rad) == (0, 0, 0.1, 0.05)
    assert (c.ev_pos_gate, c.ev_vel_gate) == (5.0, 3.0)
    with pytest.raises(ValidationError):
        EkfConfig(ev_noise_mode=2)
    store = ParamStore(default_param_defs(ekf=EkfConfig(ev_noise_mode=1, ev_vel_noise_m_s=0.3)))
    assert store.get("EKF2_EV_NOISE_MD") == 1 and store.get("EKF2_EVV_NOISE") == pytest.approx(0.3)
    defaults = ParamStore(default_param_defs())
    assert defaults.get("EKF2_EVV_GATE") == pytest.approx(3.0) and defaults.get("EKF2_EV_QMIN") == 0
    assert defaults.get("EKF2_EVP_NOISE") == pytest.approx(0.01)  # PX4: 0.1 (see EkfConfig.ev_pos_noise_m)
    assert defaults.get("EKF2_EVA_NOISE") == pytest.approx(0.05)


# --- what reaches the filter ----------------------------------------------------------------------
@pytest.mark.parametrize("var, mode, expected_std", [
    ((0.3 ** 2,) * 3, 0, 0.3),      # honest, large: used as sent
    ((1e-10,) * 3, 0, 0.05),        # tiny: bounded below by EKF2_EVP_NOISE
    (NAN3, 0, 0.05),                # unknown (ODOMETRY covariance[0] NaN): EKF2_EVP_NOISE
    ((-1.0, -1.0, -1.0), 0, 0.05),  # negative: EKF2_EVP_NOISE
    ((0.3 ** 2,) * 3, 1, 0.05),     # EKF2_EV_NOISE_MD 1: the message is ignored
])
def test_position_reset_takes_the_noise_the_mode_gives(var, mode, expected_std):
    p = first_fix_variance(VisionSample(0.0, np.zeros(3), Q0, position_var_m2=np.array(var, float)),
                           ev_pos_noise_m=0.05, ev_noise_mode=mode)
    # the reset sets P to the observation variance; one or two 10 ms predictions add < 1 %
    assert p == pytest.approx(expected_std ** 2, rel=0.02)


def test_large_covariance_widens_the_gate_and_a_half_metre_offset_is_fused_gradually():
    """A 0.5 m jump of the vision position that the source reports honestly (std 0.4 m): PX4 with
    EKF2_EV_NOISE_MD 0 fuses it with a small gain (no rejection, no reset); with mode 1 the
    parameter (1 cm) makes it a 50-sigma innovation: rejected for reject_reset_s, then a jump."""
    runs = {}
    still = dict(v=(0.0, 0.0, 0.0), v_var=(0.01,) * 3)  # the source's (correct) velocity: at rest
    for mode in (0, 1):
        r = Rest(ev_noise_mode=mode).run(0.5).run(3.0, pose(var=(1e-4,) * 3, **still))
        r.run(4.0, pose(p=(0.5, 0.0, 0.0), var=(0.16, 0.16, 1e-4), **still))
        runs[mode] = r
    r0 = runs[0]
    c0 = r0.ekf.counters
    assert c0.ev_pos_rejected == 0 and c0.ev_vel_rejected == 0
    assert c0.ev_resets == 1 and r0.ekf.last_reset().counter_xy == 1  # the first sample only
    t, p, _ = r0.series(3.5)
    assert np.abs(np.diff(p[:, 0])).max() < 0.005  # no step: a little at each sample
    assert 0.05 < p[-1, 0] < 0.5 and np.all(np.diff(p[::40, 0]) >= 0)  # moving steadily towards it
    r1 = runs[1]
    c1 = r1.ekf.counters
    assert c1.ev_pos_rejected >= 30 and c1.ev_resets == 2
    rs = r1.ekf.last_reset()
    assert rs.counter_xy == 2 and rs.delta_xy_m[0] == pytest.approx(0.5, abs=0.02)
    _, p1, _ = r1.series(3.5)
    assert np.abs(np.diff(p1[:, 0])).max() > 0.45  # the reset is one jump


def test_velocity_uses_the_message_variance_and_is_reset_after_rejections_with_the_parameter():
    """Vision says 1 m/s north while the IMU says at rest (position aiding off). An honest 1 m/s std
    passes EKF2_EVV_GATE (3 SD) and is fused; with EKF2_EV_NOISE_MD 1 (0.1 m/s) it is a 10-sigma
    innovation: rejected, then after reject_reset_s the velocity is reset to it (PX4's timeout)."""
    out = {}
    for mode in (0, 1):
        r = Rest(ev_noise_mode=mode, ev_fuse_pos=False).run(0.5).run(2.0, pose(v=(0, 0, 0), v_var=(1e-4,) * 3))
        r.run(2.0, pose(v=(1.0, 0.0, 0.0), v_var=(1.0, 1e-4, 1e-4)))
        out[mode] = r
    c0 = out[0].ekf.counters
    assert c0.ev_vel_rejected == 0 and c0.ev_resets == 1
    c1 = out[1].ekf.counters
    assert c1.ev_vel_rejected >= 30 and c1.ev_resets >= 2
    t, _, v = out[1].series(2.5)
    i = int(np.argmax(v[:, 0] > 0.9))  # the reset
    assert v[i, 0] > 0.9 and 2.5 + out[1].ekf.cfg.reject_reset_s < t[i] < 2.5 + out[1].ekf.cfg.reject_reset_s + 0.3


def test_quality_under_ev_qmin_is_not_used():
    r = Rest(ev_quality_min=50).run(0.5)
    ekf = r.ekf
    assert not ekf.fuse_vision(pose(quality=10)(r.t))
    assert not ekf.fuse_vision(pose(quality=0)(r.t))  # unknown quality is not enough either (PX4)
    assert ekf.counters.ev_invalid == 2
    assert ekf.fuse_vision(pose(quality=50)(r.t))
    r = Rest().run(0.5)
    assert r.ekf.fuse_vision(pose(quality=0)(r.t))  # EKF2_EV_QMIN 0: quality ignored


# --- ODOMETRY at the wire boundary ------------------------------------------------------------------
def _vel_cov(diag, xy=0.0):
    c = [0.0] * 21
    c[0], c[6], c[11], c[1] = diag[0], diag[1], diag[2], xy
    return c


def test_odometry_velocity_covariance_is_rotated_from_body_to_ned():
    q = [math.cos(math.pi / 4), 0.0, 0.0, math.sin(math.pi / 4)]  # yaw 90 deg: forward is east
    m = SimpleNamespace(time_usec=1_000_000, frame_id=cv.FRAME_LOCAL_NED, child_frame_id=cv.FRAME_BODY_FRD,
                        x=0.0, y=0.0, z=-1.0, q=q, vx=1.0, vy=0.0, vz=0.0, pose_covariance=[math.nan] * 21,
                        velocity_covariance=_vel_cov((0.25, 0.01, 0.04)), reset_counter=0,
                        estimator_type=cv.EST_VISION, quality=90)
    s = cv.odometry_to_vision(m, 0.0)
    assert s.velocity_var_m2_s2 == pytest.approx([0.01, 0.25, 0.04])  # the forward uncertainty now east
    assert s.quality == 90 and np.all(np.isnan(s.position_var_m2))
    # a correlated body covariance: the NED diagonal of R C R^T
    m.q = list(euler_to_quat(0.0, 0.0, math.pi / 4))
    m.velocity_covariance = _vel_cov((0.25, 0.01, 0.04), xy=0.05)
    C = np.array([[0.25, 0.05, 0.0], [0.05, 0.01, 0.0], [0.0, 0.0, 0.04]])
    c, sn = math.cos(math.pi / 4), math.sin(math.pi / 4)
    R = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
    assert cv.odometry_to_vision(m, 0.0).velocity_var_m2_s2 == pytest.approx(np.diag(R @ C @ R.T))
    m.child_frame_id = cv.FRAME_LOCAL_NED
    assert cv.odometry_to_vision(m, 0.0).velocity_var_m2_s2 == pytest.approx([0.25, 0.01, 0.04])


@pytest.mark.parametrize("cov", [[math.nan] * 21, _vel_cov((0.1, -0.2, 0.1)), _vel_cov((0.1, math.inf, 0.1)),
                                 [0.1] * 5])
def test_unknown_or_invalid_velocity_covariance_is_nan(cov):
    assert np.all(np.isnan(cv.velocity_variances(cov)))


def test_an_unknown_odometry_covariance_reaches_the_filter_as_the_parameter():
    m = SimpleNamespace(time_usec=0, frame_id=cv.FRAME_LOCAL_NED, child_frame_id=cv.FRAME_LOCAL_NED,
                        x=0.0, y=0.0, z=0.0, q=list(Q0), vx=0.0, vy=0.0, vz=0.0, pose_covariance=[math.nan] * 21,
                        velocity_covariance=[math.nan] * 21, reset_counter=0, estimator_type=cv.EST_VISION, quality=0)
    s = cv.odometry_to_vision(m, 0.0)
    assert first_fix_variance(s, ev_pos_noise_m=0.07) == pytest.approx(0.07 ** 2, rel=0.02)


def test_autopilot_builds_its_ekf_from_the_ev_noise_parameters():
    """PARAM values (a params file, PARAM_SET before boot) reach the EKF the autopilot builds."""
    from autopilot_sim.firmware.autopilot import Autopilot

    store = ParamStore(default_param_defs())
    for name, value in (("EKF2_EV_NOISE_MD", 1), ("EKF2_EVV_NOISE", 0.25), ("EKF2_EVV_GATE", 7.0), ("EKF2_EV_QMIN", 20)):
        store.set(name, value)
    cfg = Autopilot(params=store).ekf_cfg
    assert (cfg.ev_noise_mode, cfg.ev_vel_noise_m_s, cfg.ev_vel_gate, cfg.ev_quality_min) == (1, 0.25, 7.0, 20)
