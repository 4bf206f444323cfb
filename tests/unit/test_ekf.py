"""Unit tests of EKF 2's maths (ekf_core) and of the Ekf step object's bookkeeping.

Scenario tests on simulated flights are in test_ekf_scenarios.py."""

from __future__ import annotations

import math

import numpy as np
import pytest
from pydantic import ValidationError
from scipy.spatial.transform import Rotation

from autopilot_sim.firmware import ekf as ekf_mod
from autopilot_sim.firmware.ekf import Ekf
from autopilot_sim.firmware.ekf_config import EkfConfig, HeightRef
from autopilot_sim.firmware.ekf_core import (N_ERR, CovariancePrediction, DeltaSample, ImuDownsampler, NavState,
                                             dense_predict_reference, gated_update, inject, joseph_update, qrot,
                                             qyaw, rotate_yaw, strapdown, yaw_jacobian)
from autopilot_sim.firmware.types import BaroSample, ImuSample, MagSample, VisionSample
from floorhop.config import load_config
from floorhop.errors import ConfigError
from floorhop.geometry import euler_to_quat, quat_to_euler

G = 9.80665


def random_spd(rng, n=N_ERR):
    A = rng.normal(size=(n, n))
    return A @ A.T * 1e-3 + np.eye(n) * 1e-4


def random_state(rng) -> NavState:
    q = Rotation.random(random_state=rng).as_quat()[[3, 0, 1, 2]]
    return NavState(q=q.tolist(), v=rng.normal(size=3).tolist(), p=rng.normal(size=3).tolist(),
                    bg=(0.01 * rng.normal(size=3)).tolist(), ba=(0.1 * rng.normal(size=3)).tolist(), bb=0.3)


def error_between(a: NavState, b: NavState) -> np.ndarray:
    """Error state taking nominal a to b (world-frame attitude error, as in ekf_core)."""
    Ra, Rb = np.array(qrot(a.q)), np.array(qrot(b.q))
    dth = Rotation.from_matrix(Rb @ Ra.T).as_rotvec()
    return np.concatenate([dth, np.subtract(b.v, a.v), np.subtract(b.p, a.p), np.subtract(b.bg, a.bg),
                           np.subtract(b.ba, a.ba), [b.bb - a.bb]])


# --- configuration ---------------------------------------------------------------------------
def test_config_defaults_bounds_and_overrides():
    c = EkfConfig()
    assert c.ev_timeout_s == pytest.approx(0.4) and c.hgt_ref is HeightRef.VISION
    with pytest.raises(ValidationError):
        EkfConfig(ev_pos_gate=0.5)
    with pytest.raises(ValidationError):
        EkfConfig(hgt_ref="gps")
    c = load_config(EkfConfig, overrides=["hgt_ref=baro", "ev_delay_ms=80"])
    assert c.hgt_ref is HeightRef.BARO and c.ev_delay_ms == 80
    with pytest.raises(ConfigError):
        load_config(EkfConfig, overrides=["no_such_key=1"])


# --- prediction maths --------------------------------------------------------------------------
def test_covariance_prediction_equals_dense_reference():
    rng = np.random.default_rng(0)
    cov = CovariancePrediction(rng.uniform(1e-6, 1e-2, N_ERR))
    for _ in range(5):
        P = random_spd(rng)
        R0 = Rotation.random(random_state=rng).as_matrix()
        dvw = rng.normal(size=3) * 0.1
        dt = rng.uniform(0.005, 0.02)
        ours = cov.predict(P, R0.tolist(), tuple(dvw), dt)
        ref = dense_predict_reference(P, R0, dvw, dt, cov.q_density2)
        np.testing.assert_allclose(ours, ref, rtol=1e-12, atol=1e-15)


def test_error_state_jacobian_matches_finite_differences():
    """Columns of F (ekf_core docstring) against perturbing the nominal state and propagating."""
    rng = np.random.default_rng(1)
    x0 = random_state(rng)
    d = DeltaSample(0.0, 0.01, tuple(rng.normal(size=3) * 0.003), tuple(np.array([0.01, -0.02, -G * 0.01]) + rng.normal(size=3) * 0.01))
    cov = CovariancePrediction(np.zeros(N_ERR))
    a = x0.copy()
    R0, dvw = strapdown(a, d, G, want_jacobian=True)
    cov.predict(np.zeros((N_ERR, N_ERR)), R0, dvw, d.dt_s)
    F = cov.F
    eps = 1e-6
    for j in range(N_ERR):
        dx = np.zeros(N_ERR)
        dx[j] = eps
        b = x0.copy()
        inject(b, dx)
        strapdown(b, d, G)
        col = error_between(a, b) / eps
        np.testing.assert_allclose(col, F[:, j], atol=2e-4, err_msg=f"column {j}")


def test_strapdown_keeps_a_vehicle_at_rest_still():
    x = NavState(q=euler_to_quat(0.1, -0.2, 0.7).tolist())
    f_body = np.array(qrot(x.q)).T @ np.array([0.0, 0.0, -G])
    d = DeltaSample(0.0, 0.01, (0.0, 0.0, 0.0), tuple(f_body * 0.01))
    for _ in range(1000):
        strapdown(x, d, G)
    np.testing.assert_allclose(x.v, 0.0, atol=1e-9)
    np.testing.assert_allclose(x.p, 0.0, atol=1e-8)


def test_strapdown_integrates_constant_acceleration_exactly():
    """Trapezoidal position integration is exact for constant acceleration."""
    x = NavState()
    a_ned = np.array([1.0, -0.5, 0.0])
    d = DeltaSample(0.0, 0.01, (0.0, 0.0, 0.0), tuple((a_ned - [0, 0, G]) * 0.01))
    for _ in range(300):
        strapdown(x, d, G)
    np.testing.assert_allclose(x.v, a_ned * 3.0, atol=1e-12)
    np.testing.assert_allclose(x.p, 0.5 * a_ned * 9.0, atol=1e-10)


# --- IMU down-sampling ---------------------------------------------------------------------------
def test_downsampler_constant_rate_250hz_alternates_and_is_exact():
    ds = ImuDownsampler(0.01, 0.05)
    w = np.array([0.3, -0.2, 0.5])
    axis = w / np.linalg.norm(w)
    acc = 2.0 * axis  # along the rotation axis: constant in every frame
    out = [d for k in range(1001) if (d := ds.push(k * 0.004, acc, w)) is not None]
    dts = np.array([d.dt_s for d in out])
    assert set(np.round(dts, 6)) == {0.008, 0.012}
    assert dts.sum() == pytest.approx(out[-1].t_s - 0.0)
    assert abs(len(out) - 400) <= 1
    for d in out:
        np.testing.assert_allclose(d.dang, w * d.dt_s, atol=1e-12)
        np.testing.assert_allclose(d.dvel, acc * d.dt_s, atol=1e-12)


def test_downsampler_coning_and_sculling_against_exact_composition():
    rng = np.random.default_rng(2)
    ds = ImuDownsampler(0.01, 0.05)
    ds.push(0.0, np.zeros(3), np.zeros(3))
    R = np.eye(3)
    dv = np.zeros(3)
    out = None
    for k in range(1, 5):
        w, a = rng.normal(size=3) * 2.0, rng.normal(size=3) * 5.0
        Rk = Rotation.from_rotvec(w * 0.0025).as_matrix()
        dv += R @ Rotation.from_rotvec(w * 0.00125).as_matrix() @ a * 0.0025  # exact to O(dt^3)
        R = R @ Rk
        out = ds.push(k * 0.0025, a, w) or out
    assert out is not None
    ang_err = np.linalg.norm(Rotation.from_matrix(Rotation.from_rotvec(out.dang).as_matrix().T @ R).as_rotvec())
    assert ang_err < 2e-6
    np.testing.assert_allclose(out.dvel, dv, atol=2e-6)


def test_downsampler_rejects_time_going_backwards():
    ds = ImuDownsampler(0.01, 0.05)
    ds.push(1.0, np.zeros(3), np.zeros(3))
    with pytest.raises(ValueError, match="increase"):
        ds.push(1.0, np.zeros(3), np.zeros(3))


# --- measurement maths -----------------------------------------------------------------------------
def test_yaw_jacobian_matches_finite_differences():
    rng = np.random.default_rng(3)
    for _ in range(5):
        q = euler_to_quat(*rng.uniform(-0.6, 0.6, 2), rng.uniform(-3, 3)).tolist()
        h = yaw_jacobian(q)
        for j in range(3):
            e = np.zeros(3)
            e[j] = 1e-7
            s = NavState(q=q)
            inject(s, np.concatenate([e, np.zeros(13)]))
            num = math.remainder(qyaw(s.q) - qyaw(q), 2 * math.pi) / 1e-7
            assert num == pytest.approx(h[j], abs=1e-5)


def test_gated_update_equals_textbook_joseph_update():
    rng = np.random.default_rng(4)
    P = random_spd(rng)
    H = np.zeros((4, N_ERR))
    H[0, 6] = H[1, 7] = H[2, 8] = 1.0
    H[3, 0:3] = [0.1, -0.05, 1.0]
    innov = np.array([0.01, -0.02, 0.005, 0.01])
    r, gate, groups = np.full(4, 1e-3), np.full(4, 5.0), [(0, 2), (2, 3), (3, 4)]
    P1, dx1, ratios1, ok1 = gated_update(P, H, innov, r, gate, groups)
    P2, dx2, ratios2, ok2 = joseph_update(P, H, innov, r, gate, groups)
    assert ok1.all() and ok2.all()
    np.testing.assert_allclose(P1, P2, atol=1e-12)
    np.testing.assert_allclose(dx1, dx2, atol=1e-12)
    np.testing.assert_allclose(ratios1, ratios2)
    # the posterior variance of a measured state drops below the measurement variance
    assert P1[6, 6] < r[0] and P1[6, 6] < P[6, 6]


def test_gated_update_refuses_a_group_together():
    rng = np.random.default_rng(5)
    P = random_spd(rng)
    H = np.zeros((3, N_ERR))
    H[0, 6] = H[1, 7] = H[2, 8] = 1.0
    r, gate = np.full(3, 1e-4), np.full(3, 3.0)
    innov = np.array([5.0, 0.0, 0.001])  # x is an outlier: x and y (one group) are refused, z is fused
    P1, dx, ratios, ok = gated_update(P, H, innov, r, gate, [(0, 2), (2, 3)])
    assert ok.tolist() == [False, False, True]
    assert ratios[0] > 1 and ratios[1] == 0.0
    P_ref, dx_ref, _, _ = joseph_update(P, H[2:], innov[2:], r[2:], gate[2:], [(0, 1)])
    np.testing.assert_allclose(P1, P_ref, atol=1e-12)
    np.testing.assert_allclose(dx, dx_ref, atol=1e-12)
    _, dx_none, _, ok_none = gated_update(P, H[:1], innov[:1], r[:1], gate[:1], [(0, 1)])
    assert dx_none is None and not ok_none.any()


def test_rotate_yaw_rotates_attitude_velocity_and_covariance():
    rng = np.random.default_rng(6)
    s = NavState(q=euler_to_quat(0.1, 0.2, 0.3).tolist(), v=[1.0, 0.0, 0.5])
    P = random_spd(rng)
    P0 = P.copy()
    rotate_yaw(s, P, 0.5)
    r, p, y = quat_to_euler(np.array(s.q))
    assert (r, p, y) == pytest.approx((0.1, 0.2, 0.8), abs=1e-12)
    np.testing.assert_allclose(s.v, [math.cos(0.5), math.sin(0.5), 0.5], atol=1e-12)
    assert P[2, 2] == pytest.approx(P0[2, 2]) and P[6:, 6:] == pytest.approx(P0[6:, 6:])
    assert np.trace(P[0:2, 0:2]) == pytest.approx(np.trace(P0[0:2, 0:2]))


# --- the step object --------------------------------------------------------------------------------
def feed_static(ekf: Ekf, roll=0.0, pitch=0.0, yaw=0.0, seconds=1.0, t0=0.0, mag=True, baro=True, vision=None):
    """A vehicle at rest: IMU at 400 Hz, mag and baro at 50 Hz, ``vision`` (position, q) at 40 Hz."""
    q = euler_to_quat(roll, pitch, yaw)
    R = qrot(q.tolist())
    f = np.array(R).T @ np.array([0.0, 0.0, -G])
    m = np.array(R).T @ np.array([0.21, 0.0, 0.42])
    est = None
    for k in range(1, int(seconds * 400) + 1):
        t = t0 + k / 400
        ekf.predict_imu(ImuSample(t, f, np.zeros(3)))
        if k % 8 == 0:
            if mag:
                ekf.fuse_mag(MagSample(t, m))
            if baro:
                ekf.fuse_baro(BaroSample(t, 100000.0, 20.0))
        if vision is not None and k % 10 == 0:
            ekf.fuse_vision(VisionSample(t - 0.02, vision[0], vision[1]))
        est = ekf.update(t)
    return est, t


def test_alignment_recovers_tilt_and_magnetic_yaw():
    ekf = Ekf()
    est, t_end = feed_static(ekf, 0.1, -0.2, 1.0, seconds=0.5)
    assert ekf.initialised and est.yaw_valid
    assert quat_to_euler(est.q) == pytest.approx((0.1, -0.2, 1.0), abs=1e-6)
    assert not est.xy_valid and not est.vision_fusing
    np.testing.assert_allclose(est.position_ned_m, 0.0, atol=1e-6)  # at the origin until vision arrives
    flags = ekf.estimator_status_flags()
    assert flags & ekf_mod.ESTIMATOR_ATTITUDE and flags & ekf_mod.ESTIMATOR_CONST_POS_MODE
    assert not flags & ekf_mod.ESTIMATOR_POS_HORIZ_REL


def test_alignment_without_magnetometer_leaves_yaw_invalid_until_vision():
    ekf = Ekf()
    est, t_end = feed_static(ekf, seconds=0.5, mag=False)
    assert ekf.initialised and not est.yaw_valid
    q_v = euler_to_quat(0.0, 0.0, -2.0)
    assert ekf.fuse_vision(VisionSample(t_end, np.array([1.0, 2.0, -0.1]), q_v))
    est, t_end = feed_static(ekf, seconds=0.5, t0=t_end, mag=False, vision=(np.array([1.0, 2.0, -0.1]), q_v))
    assert est.yaw_valid and est.vision_fusing and est.xy_valid
    assert quat_to_euler(est.q)[2] == pytest.approx(-2.0, abs=1e-3)
    np.testing.assert_allclose(est.position_ned_m, [1.0, 2.0, -0.1], atol=0.02)
    rs = ekf.last_reset()
    assert rs.counter_xy == 1 and rs.counter_z == 1 and rs.counter_yaw == 1
    np.testing.assert_allclose(rs.delta_xy_m, [1.0, 2.0], atol=0.01)


def test_alignment_waits_while_not_at_rest():
    ekf = Ekf()
    for k in range(1, 400):
        ekf.predict_imu(ImuSample(k / 400, np.array([0.0, 0.0, -12.0]), np.zeros(3)))
        ekf.update(k / 400)
    assert not ekf.initialised
    assert ekf.estimator_status_flags() == 0


def test_bad_imu_input_raises_clear_errors():
    ekf = Ekf()
    with pytest.raises(ValueError, match="3-vectors"):
        ekf.predict_imu(ImuSample(0.0, np.zeros(2), np.zeros(3)))
    with pytest.raises(ValueError, match="non-finite"):
        ekf.predict_imu(ImuSample(0.0, np.array([0.0, np.nan, 0.0]), np.zeros(3)))
    ekf.predict_imu(ImuSample(1.0, np.zeros(3), np.zeros(3)))
    with pytest.raises(ValueError, match="increase"):
        ekf.predict_imu(ImuSample(0.5, np.zeros(3), np.zeros(3)))


def test_bad_vision_samples_are_refused_and_counted():
    ekf = Ekf()
    est, t_end = feed_static(ekf, seconds=0.6)
    q = np.array([1.0, 0.0, 0.0, 0.0])
    t = t_end
    assert not ekf.fuse_vision(VisionSample(t, np.array([np.nan, 0.0, 0.0]), q))
    assert not ekf.fuse_vision(VisionSample(t, np.zeros(3), np.zeros(4)))
    assert not ekf.fuse_vision(VisionSample(t, np.zeros(2), q))
    assert ekf.counters.ev_invalid == 3
    # a negative variance is not a reason to refuse the pose: it is bounded up to EKF2_EVP_NOISE
    assert ekf.fuse_vision(VisionSample(t, np.zeros(3), q, position_var_m2=np.array([-1.0, 0.0, 0.0])))
    assert ekf.counters.ev_invalid == 3
    assert not ekf.fuse_vision(VisionSample(t - 1.0, np.zeros(3), q))  # older than horizon + late tolerance
    assert not ekf.fuse_vision(VisionSample(t + 5.0, np.zeros(3), q))  # from the future
    assert ekf.counters.ev_stale == 2
    assert ekf.fuse_vision(VisionSample(t - 0.05, np.zeros(3), q))
    assert not ekf.fuse_baro(BaroSample(t, -5.0, 20.0))
    assert not ekf.fuse_mag(MagSample(t, np.array([np.inf, 0.0, 0.0])))
    assert not ekf.fuse_range(t, 0.01)  # under range_min_m
    assert ekf.on_range(t, 1.0)


def test_estimator_flag_values_match_the_mavlink_common_dialect():
    from pymavlink.dialects.v20 import common

    for name in ["ATTITUDE", "VELOCITY_HORIZ", "VELOCITY_VERT", "POS_HORIZ_REL", "POS_HORIZ_ABS", "POS_VERT_ABS",
                 "POS_VERT_AGL", "CONST_POS_MODE", "PRED_POS_HORIZ_REL", "PRED_POS_HORIZ_ABS", "GPS_GLITCH",
                 "ACCEL_ERROR"]:
        assert getattr(ekf_mod, f"ESTIMATOR_{name}") == getattr(common, f"ESTIMATOR_{name}")


def test_horizon_covers_every_configured_delay():
    assert Ekf(EkfConfig(horizon_ms=50, ev_delay_ms=200)).horizon_s == pytest.approx(0.2)
    assert Ekf(EkfConfig(horizon_ms=50)).horizon_s == pytest.approx(0.05)
    assert Ekf(EkfConfig(horizon_ms=50, ev_delay_ms=200, delay_compensation=False)).horizon_s == 0.0


def test_reset_block_sets_only_the_diagonal_and_forgets_correlations():
    P = random_spd(np.random.default_rng(7))
    from autopilot_sim.firmware.ekf_core import reset_block

    reset_block(P, [6, 7], [0.01, 0.02])
    assert P[6, 6] == 0.01 and P[7, 7] == 0.02 and P[6, 7] == 0.0
    assert not P[6, :6].any() and not P[:6, 7].any() and P[8, 8] > 0


def test_terrain_estimator_converges_and_gates_a_step():
    from autopilot_sim.firmware.ekf_core import TerrainEstimator

    rng = np.random.default_rng(8)
    te = TerrainEstimator(noise_m_s=0.1, gate=5.0)
    for k in range(200):
        z = -1.0 - 0.5 * math.sin(0.05 * k)
        assert te.update(k * 0.05, z, 1e-4, -z + 0.2 + rng.normal(0, 0.01), 1e-4)
    assert te.z_floor == pytest.approx(0.2, abs=0.01)
    assert not te.update(10.0, -1.0, 1e-4, 3.0, 1e-4) and te.ratio > 1  # a 2 m step is refused
