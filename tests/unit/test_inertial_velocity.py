"""The laser odometry's inertial velocity filter (companion/estimation/inertial_velocity.py) on a
synthetic corridor flight: rest, accelerate, slow down for a corner (90 deg at 45 deg/s), then a
long corridor whose matches observe only the across direction, and a stop inside it.

Issue #6/#7: on the carried route of ``two_floor_loops`` (an accelerometer without rotor drag)
the filter learnt a negative drag over mass (-0.5 .. -2 1/s); the anti-drag then pinned the
velocity to ``(d - f) / c``: 20 % slow along the corridors after each corner and still moving
0.6 m/s after the vehicle stopped. The old filter fails the first two tests here (seeds 0/1:
along-corridor velocity error 0.34/0.31 m/s, 0.61/0.58 m/s after the stop, ``c`` ending at
+0.56/-0.35 1/s, learnt from the tilt wobble and its own velocity)."""

import math

import numpy as np
import pytest

from companion.estimation.inertial_velocity import InertialVelocityKF
from companion.estimation.laser_odometry import LaserOdometryConfig

DT = 0.025  # scan period (s)
SUB = 25  # IMU substeps per scan (1 ms)


def _route():
    """Speed (m/s) and heading (rad) on a 1 ms grid, and whether the matches are degenerate."""
    h = DT / SUB
    t = np.arange(0.0, 32.0, h)
    spd = np.interp(t, [0, 2, 6, 7.33, 9.33, 10.67, 24.0, 26.67, 32], [0, 0, 0.8, 0.4, 0.4, 0.8, 0.8, 0.0, 0.0])
    psi = np.interp(t, [0, 7.33, 9.33, 32], [0, 0, math.pi / 2, math.pi / 2])  # 45 deg/s
    degenerate = t >= 10.0  # the corridor along east: nothing observed along it
    return t, spd, psi, degenerate


def _fly(c_true: float, seed: int = 0, kf: InertialVelocityKF | None = None, wobble_m_s2: float = 0.086):
    """Fly the route; returns times, true and estimated velocity (odometry frame) per scan, the
    degenerate flags and the filter."""
    rng = np.random.default_rng(seed)
    cfg = LaserOdometryConfig()
    kf = kf or InertialVelocityKF(cfg.accel_noise_m_s2, cfg.accel_bias_walk_m_s3, cfg.accel_bias_sigma_m_s2,
                                  cfg.match_position_sigma_m, cfg.match_information_floor, cfg.match_gate_sigma,
                                  cfg.drag_bias_walk_m_s3, cfg.accel_bias_sigma_m_s2, cfg.drag_c0_1_s,
                                  cfg.drag_c_sigma_1_s, cfg.drag_c_walk)
    t, spd, psi, degen = _route()
    h = t[1] - t[0]
    v = spd[:, None] * np.stack([np.cos(psi), np.sin(psi)], 1)
    a = np.gradient(v, h, axis=0)
    p = np.cumsum(v, axis=0) * h
    c, s = np.cos(psi), np.sin(psi)
    a_body = np.stack([c * a[:, 0] + s * a[:, 1], -s * a[:, 0] + c * a[:, 1]], 1)  # level frame, x fwd, y right
    v_body = np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1]], 1)
    bias = np.array([-0.03, 0.02])  # level-frame accelerometer bias (m/s^2)
    wobble = wobble_m_s2 * np.stack([np.sin(2 * np.pi * 1.1 * t), np.sin(2 * np.pi * 0.7 * t + 0.5)], 1)  # 0.5 deg tilt
    f_level = a_body + bias + rng.normal(0.0, 0.1, a_body.shape)
    f_body = -c_true * v_body + bias + wobble + rng.normal(0.0, 0.1, a_body.shape)
    kf.start(p[0], v[0])
    out_t, out_v, out_vt, out_d = [], [], [], []
    for k in range(SUB, len(t), SUB):
        seg = slice(k - SUB + 1, k + 1)
        kf.predict(DT, f_level[seg].mean(0), float(psi[k] - 0.5 * (psi[k] - psi[k - SUB])))
        kf.update_drag(f_body[seg].mean(0), float(psi[k]), 0.05)
        info = np.diag([1e5, 0.0]) if degen[k] else np.diag([1e5, 1e5])
        kf.update(p[k] + rng.normal(0.0, 0.003, 2), info)
        out_t.append(t[k])
        out_v.append(kf.velocity)
        out_vt.append(v[k])
        out_d.append(degen[k])
    return np.array(out_t), np.array(out_vt), np.array(out_v), np.array(out_d), kf


@pytest.mark.parametrize("seed", [0, 1])
def test_no_drag_along_the_corridor_after_the_corner(seed):
    t, vt, v, degen, kf = _fly(0.0, seed)
    after = degen & (t < 24.0)  # 14 s at cruise speed after the corner, nothing observed along
    along_err = np.abs(v[after, 1] - vt[after, 1])
    # the old filter: 0.31-0.34 m/s (40 %); now 0.010-0.016 m/s
    assert along_err.max() < 0.05 * 0.8
    assert kf.x[8] >= 0.0
    assert not kf.drag_significant  # no drag: the body accelerometer never measures the velocity
    assert kf.drag_velocity_updates < 0.02 * len(t)  # (a 3-sigma test: the odd excursion of c)


@pytest.mark.parametrize("seed", [0, 1])
def test_no_drag_stops_inside_the_corridor(seed):
    t, _, v, _, _ = _fly(0.0, seed)
    stopped = t > 27.0
    assert np.all(np.hypot(*v[stopped].T) < 0.05)  # the old filter: still 0.58-0.61 m/s; now 0.021-0.030


@pytest.mark.parametrize("seed", [0, 1])
def test_a_vehicle_with_drag_learns_it_and_uses_it(seed):
    # a flying vehicle's tilt and accelerometer agree (no carried wobble: that would be unmodelled,
    # correlated noise in the drag measurement, which biases c)
    t, vt, v, degen, kf = _fly(0.25, seed, wobble_m_s2=0.0)
    c, sd = kf.x[8], math.sqrt(kf.P[8, 8])
    assert abs(c - 0.25) < 0.06 and sd < 0.05
    assert kf.drag_velocity_updates > 100  # along the corridor only
    after = degen & (t < 24.0)
    assert np.abs(v[after, 1] - vt[after, 1]).max() < 0.1 * 0.8  # measured 0.038-0.051 m/s
    assert np.all(np.hypot(*v[t > 27.0].T) < 0.06)


def test_drag_over_mass_is_never_negative_and_not_learnt_from_an_unknown_velocity():
    kf = InertialVelocityKF(0.05, 0.002, 0.1, 0.005, 1e3, 5.0, 0.01, 0.1, 0.0, 0.3, 0.002)
    kf.start(np.zeros(2), np.array([0.8, 0.0]), v_sigma=0.5)  # velocity known to 0.5 m/s only
    for _ in range(200):  # a body accelerometer that says "anti-drag": must not be believed
        kf.predict(DT, np.zeros(2), 0.0)
        kf.update_drag(np.array([0.2, 0.0]), 0.0, 0.05)
    assert kf.x[8] == 0.0
    assert abs(kf.velocity[0] - 0.8) < 1e-9  # nor may it move the velocity while c is not significant
    with pytest.raises(ValueError):
        InertialVelocityKF(0.05, 0.002, 0.1, 0.005, 1e3, 5.0, drag_c0=-0.1)
