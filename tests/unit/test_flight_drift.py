"""Issue #7 (``two_floor_loops_large`` in SITL): the along-corridor drift of the laser odometry's
inertial velocity filter (companion/estimation/inertial_velocity.py) in a degenerate corridor.

In flight the body x/y accelerometer carries the rotor drag, ``f_body = -c v_body + d`` with
``d`` the accelerometer's bias ``beta``: the one velocity reference independent of the attitude
where the matches observe nothing along the corridor. The levelled force that predicts the
velocity is levelled with the autopilot's attitude (EKF2, which fuses this filter's velocity), so
its bias ``b`` is ``beta`` as EKF2 sees it (its own bias estimate, lagging) plus its tilt error.
The filter had ``b`` and ``d`` independent, ``d`` walking at 0.01 m/s^2/sqrt(s): the drag
residual of a velocity driven off by the prediction went into ``d``, and the drag stopped holding
the velocity. Recorded SITL flight (seed 2), replayed offline through the same Pipeline: in the
north ring corridor of floor 0 after the first corner ``d_x`` rose 0.08 -> 0.14 m/s^2 in 7 s
while ``b_x`` stayed 0.013 -> 0.025, the along-corridor velocity error grew +0.05 -> +0.29 m/s
and the estimate error to 0.92 m. With ``d`` walking at 0.003 and a shared walk of 0.006 (the
accelerometer's bias instability) moving ``b`` and ``d`` together: the same replay, 0.38 m
(docs/BENCHMARKS.md, "Inertial velocity in flight"; the default since the end of session 4).

Synthetic route: take-off and 1 m/s (with a slow +-0.08 m/s speed wobble) along a corridor whose
matches observe both directions (``c``, ``b``, ``d`` learnt), then 20 s where they observe only
the across direction. Two disturbances of the flight's size:

- ``ekf2_bias``: ``beta_x`` ramps by +0.04 m/s^2 in 5 s from 5 s before the stretch; the drag sees
  it at once, the levelled force through EKF2's bias estimate, a 10 s first-order lag;
- ``tilt``: the levelled force's bias steps by +0.04 m/s^2 (0.23 deg of tilt) in 2 s inside the
  stretch; the drag does not see it.
"""

import numpy as np
import pytest

from companion.estimation.inertial_velocity import InertialVelocityKF
from companion.estimation.laser_odometry import LaserOdometryConfig

DT = 0.025  # scan period (s)
SUB = 25  # IMU substeps per scan (1 ms)
C_TRUE = 0.25  # drag over mass of the simulator's airframe (1/s)
OLD = {"drag_bias_walk_m_s3": 0.01, "shared_bias_walk_m_s3": 0.0}  # the filter before the shared walk (independent biases)


def _filter(cfg: LaserOdometryConfig) -> InertialVelocityKF:
    return InertialVelocityKF(cfg.accel_noise_m_s2, cfg.accel_bias_walk_m_s3, cfg.accel_bias_sigma_m_s2,
                              cfg.match_position_sigma_m, cfg.match_information_floor, cfg.match_gate_sigma,
                              cfg.drag_bias_walk_m_s3, cfg.accel_bias_sigma_m_s2, cfg.drag_c0_1_s,
                              cfg.drag_c_sigma_1_s, cfg.drag_c_walk, cfg.drag_learn_velocity_sigma_m_s,
                              cfg.drag_significance, cfg.shared_bias_walk_m_s3, cfg.shared_bias_sigma_m_s2)


def _biases(t: np.ndarray, kind: str, size_m_s2: float) -> tuple[np.ndarray, np.ndarray]:
    """(levelled force bias, body accelerometer bias), both (N, 2) m/s^2, x along the corridor."""
    beta = np.stack([np.full_like(t, 0.03), np.full_like(t, -0.02)], 1)
    level = beta + np.array([0.01, 0.005])  # plus a constant tilt error
    if kind == "ekf2_bias":
        beta[:, 0] += size_m_s2 * np.clip((t - 20.0) / 5.0, 0.0, 1.0)
        h, tau = t[1] - t[0], 10.0
        lag = np.empty(len(t))
        y = 0.0
        for i, x in enumerate(beta[:, 0] - 0.03):  # EKF2 learns the change with a 10 s lag
            y += h / tau * (x - y)
            lag[i] = y
        level[:, 0] += lag
    elif kind == "tilt":
        level[:, 0] += size_m_s2 * np.clip((t - 26.0) / 2.0, 0.0, 1.0)
    else:
        raise ValueError(kind)
    return level, beta


def _fly(kf: InertialVelocityKF, seed: int, kind: str, size_m_s2: float = 0.04):
    """Fly the route; returns the along-corridor velocity error (m/s) per scan of the degenerate
    stretch."""
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, 45.0, DT / SUB)
    spd = np.interp(t, [0, 2, 5, 45], [0, 0, 1.0, 1.0]) + 0.08 * np.sin(2 * np.pi * 0.15 * t) * (t > 5)
    a = np.gradient(spd, t[1] - t[0])
    p = np.cumsum(spd) * (t[1] - t[0])
    degenerate = t >= 25.0
    level_bias, beta = _biases(t, kind, size_m_s2)
    f_level = np.stack([a, np.zeros_like(t)], 1) + level_bias + rng.normal(0.0, 0.1, (len(t), 2))
    f_body = -C_TRUE * np.stack([spd, np.zeros_like(t)], 1) + beta + rng.normal(0.0, 0.1, (len(t), 2))
    kf.start(np.array([p[0], 0.0]), np.zeros(2))
    ev = []
    for k in range(SUB, len(t), SUB):
        seg = slice(k - SUB + 1, k + 1)
        kf.predict(DT, f_level[seg].mean(0), 0.0)
        kf.update_drag(f_body[seg].mean(0), 0.0, 0.05)
        info = np.diag([0.0, 1e5]) if degenerate[k] else np.diag([1e5, 1e5])
        kf.update(np.array([p[k], 0.0]) + rng.normal(0.0, 0.003, 2), info)
        if degenerate[k]:
            ev.append(kf.velocity[0] - spd[k])
    return np.abs(ev)


# measured max along-corridor velocity errors over seeds 0-3 (m/s; the tests run 0-2):
#   ekf2_bias: shared walk 0.035-0.057, before 0.090-0.111;  tilt: shared walk 0.083-0.111, before 0.147-0.169
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("kind, limit", [("ekf2_bias", 0.07), ("tilt", 0.125)])
def test_a_bias_change_in_a_degenerate_corridor_is_held_by_the_drag(kind, limit, seed):
    kf = _filter(LaserOdometryConfig())
    ev = _fly(kf, seed, kind)
    assert kf.drag_significant  # learnt before the corridor: the drag measures the velocity in it
    assert ev.max() < limit


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("kind, limit", [("ekf2_bias", 0.085), ("tilt", 0.14)])
def test_independent_biases_let_the_velocity_run_off(kind, limit, seed):
    """The mechanism on the same data, with the filter before the shared walk: independent
    ``b`` and ``d``, ``d`` walking at 0.01."""
    kf = _filter(LaserOdometryConfig(**OLD))
    ev = _fly(kf, seed, kind)
    assert ev.max() > limit
    if kind == "tilt":
        assert kf.x[6] > 0.03 + 0.02  # d soaked up the drag residual of the tilt (measured 0.061-0.066 for 0.03)


def test_without_a_disturbance_both_hold_the_velocity():
    for cfg in (LaserOdometryConfig(), LaserOdometryConfig(**OLD)):
        for kind in ("ekf2_bias", "tilt"):
            assert _fly(_filter(cfg), 5, kind, size_m_s2=0.0).max() < 0.06


def test_the_shared_walk_moves_both_biases_alike():
    with pytest.raises(ValueError):
        InertialVelocityKF(0.05, 0.002, 0.1, 0.005, 1e3, 5.0, shared_bias_walk=-0.001)
    kf = InertialVelocityKF(0.05, 0.002, 0.1, 0.005, 1e3, 5.0, shared_bias_walk=0.006, shared_bias_sigma=0.05)
    assert kf.P[4, 6] == pytest.approx(0.05 ** 2) and kf.P[5, 7] == pytest.approx(0.05 ** 2) and kf.P[4, 7] == 0.0
    kf.start(np.zeros(2), np.zeros(2))
    kf.predict(1.0, np.zeros(2), 0.3)
    assert kf.P[4, 6] == pytest.approx(0.05 ** 2 + 0.006 ** 2)
    assert kf.P[6, 6] == pytest.approx(0.1 ** 2 + 0.05 ** 2 + 0.006 ** 2)  # d's own walk is 0 here
