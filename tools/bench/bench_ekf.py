"""Benchmark: EKF 2 (``autopilot_sim.firmware.ekf``) costs, each beside a named baseline measured in
the same run on the same numbers:

- raw IMU sample (``Ekf.predict_imu``: checks + delta-angle/velocity accumulation);
- one filter prediction on the delayed horizon (strapdown + covariance), ours vs ``numpy-dense``:
  the same maths written plainly (numpy 3-vectors, ``geometry.quat_to_rot``/``quat_integrate``,
  F assembled with ``np.block`` every step, full Q matrix) — ``ekf_core.dense_predict_reference``;
- covariance prediction alone, ours (preallocated F, diagonal Q) vs the same ``np.block`` version;
- one vision fusion (gates, x/y/z position + yaw in one batch, injection, conditioning), ours
  (``ekf_core.gated_update``: P H^T computed once and reused, P - K (P H^T)^T) vs ``dense-joseph``:
  the same fusion with ``ekf_core.joseph_update`` (textbook: H P H^T, P H^T inv(S), Joseph form);
  the same with the vision velocity (its variances from the sample); the vision input
  (``Ekf.fuse_vision``: checks, the EKF2_EV_NOISE_MD variance bounds, queueing);
- output re-propagation after a fusion (12 buffered samples);
- the whole filter per second of simulated flight (400 Hz IMU, 30 Hz vision, 50 Hz baro and mag,
  ``update`` after every IMU sample), ours vs the same stream predicted at every raw IMU sample
  with the dense baseline (what the 100 Hz down-sampling saves).

    python -m tools.bench.bench_ekf [--n 3000]
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import numpy as np

import autopilot_sim.firmware.ekf as ekf_mod
from autopilot_sim.firmware.ekf import Ekf, _Meas
from autopilot_sim.firmware.ekf_config import EkfConfig
from autopilot_sim.firmware.ekf_core import (DeltaSample, dense_predict_reference, gated_update, joseph_update,
                                             strapdown, yaw_jacobian)
from autopilot_sim.firmware.types import BaroSample, ImuSample, MagSample, VisionSample
from floorhop import geometry as g

G = 9.80665


def median_us(fn, n: int, warmup: int = 200) -> float:
    for _ in range(warmup):
        fn()
    ts = []
    for _ in range(n):
        t0 = time.perf_counter_ns()
        fn()
        ts.append(time.perf_counter_ns() - t0)
    return statistics.median(ts) / 1000.0


def stream(duration_s: float, seed: int = 0):
    """A slowly turning, gently accelerating vehicle: (IMU list, [(arrival, kind, sample)])."""
    rng = np.random.default_rng(seed)
    imu, ev = [], []
    dt = 1.0 / 400
    for k in range(1, int(duration_s * 400) + 1):
        t = k * dt
        w = np.array([0.05 * np.sin(t), 0.04 * np.cos(0.7 * t), 0.2]) + rng.normal(0, 0.1, 3)
        a = np.array([0.1 * np.sin(0.5 * t), 0.0, -G]) + rng.normal(0, 0.05, 3)
        imu.append(ImuSample(t, a, w))
    for t in np.arange(0.0, duration_s, 1 / 30):
        q = g.euler_to_quat(0.0, 0.0, 0.2 * t)
        ev.append((t + 0.05, 0, VisionSample(t, rng.normal(0, 0.01, 3), q, position_var_m2=np.full(3, 1e-4))))
    for t in np.arange(0.0, duration_s, 1 / 50):
        ev.append((t, 1, BaroSample(t, 101325.0 + rng.normal(0, 1.0), 20.0)))
        ev.append((t, 2, MagSample(t, np.array([0.2, 0.0, 0.4]) + rng.normal(0, 0.003, 3))))
    ev.sort(key=lambda e: e[0])
    return imu, ev


def drive(ekf: Ekf, imu, ev) -> None:
    j = 0
    for s in imu:
        ekf.predict_imu(s)
        while j < len(ev) and ev[j][0] <= s.t_s:
            kind, x = ev[j][1], ev[j][2]
            (ekf.fuse_vision, ekf.fuse_baro, ekf.fuse_mag)[kind](x)
            j += 1
        ekf.update(s.t_s)


def numpy_strapdown(q, v, p, bg, ba, dang, dvel, dt):
    """Baseline strapdown with numpy 3-vectors and the shared geometry helpers."""
    R0 = g.quat_to_rot(q)
    dvel_w = R0 @ (dvel - ba * dt)
    q = g.quat_integrate(q, (dang - bg * dt) / dt, dt)
    v_new = v + dvel_w + np.array([0.0, 0.0, G * dt])
    return q, v_new, p + 0.5 * (v + v_new) * dt, R0, dvel_w


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=3000, help="timed calls per micro-benchmark")
    ap.add_argument("--seconds", type=float, default=20.0, help="simulated seconds for the whole-filter run")
    args = ap.parse_args(argv)

    imu, ev = stream(args.seconds)
    ekf = Ekf(EkfConfig())
    drive(ekf, imu[:4000], [e for e in ev if e[0] <= imu[3999].t_s])  # 10 s: converged filter
    rows = []

    # 1. raw IMU sample
    e1 = copy.deepcopy(ekf)
    t_next = [imu[3999].t_s]
    a, w = imu[0].accel_frd_m_s2, imu[0].gyro_frd_rad_s

    def raw():
        t_next[0] += 0.0025
        e1.predict_imu(ImuSample(t_next[0], a, w))
        e1._pending.clear()
    rows.append(("raw IMU sample: Ekf.predict_imu", median_us(raw, args.n), None))

    # 2. prediction step on the delayed horizon
    d = DeltaSample(0.0, 0.01, (0.001, -0.0005, 0.002), (0.001, -0.002, -0.098))
    e2 = copy.deepcopy(ekf)
    P0 = e2._P.copy()
    qd = e2._cov.q_density2

    def ours_predict():
        x = e2._x.copy()
        R0, dvw = strapdown(x, d, G, want_jacobian=True)
        e2._cov.predict(P0, R0, dvw, 0.01)
    x0 = e2._x
    qn, vn, pn, bgn, ban = (np.array(v) for v in (x0.q, x0.v, x0.p, x0.bg, x0.ba))
    dang, dvel = np.array(d.dang), np.array(d.dvel)

    def base_predict():
        _, _, _, R0, dvw = numpy_strapdown(qn, vn, pn, bgn, ban, dang, dvel, 0.01)
        dense_predict_reference(P0, R0, dvw, 0.01, qd)
    t_ours, t_base = median_us(ours_predict, args.n), median_us(base_predict, args.n)
    rows.append(("prediction step (strapdown + covariance)", t_ours, ("numpy-dense", t_base)))
    R0, dvw = strapdown(e2._x.copy(), d, G, want_jacobian=True)
    t_ours = median_us(lambda: e2._cov.predict(P0, R0, dvw, 0.01), args.n)
    t_base = median_us(lambda: dense_predict_reference(P0, R0, dvw, 0.01, qd), args.n)
    rows.append(("covariance prediction alone", t_ours, ("np.block F, full Q", t_base)))

    # 3. one vision fusion (position x/y/z + yaw)
    e3 = copy.deepcopy(ekf)
    xq = e3._x.q
    # payload as fuse_vision queues it: position, q, position variances, velocity, velocity
    # variances, yaw variance (all already bounded as EKF2_EV_NOISE_MD says), reset_counter
    pm = [e3._x.p[0] + 0.003, e3._x.p[1] - 0.002, e3._x.p[2] + 0.001]
    nan3 = [float("nan")] * 3
    m = _Meas(e3._t_delayed, e3._t_imu, (pm, xq, [1e-4] * 3, nan3, [0.01] * 3, 0.0025, e3._ev_counter))
    vel = [e3._x.v[0] + 0.01, e3._x.v[1], e3._x.v[2]]
    m_vel = _Meas(e3._t_delayed, e3._t_imu, (pm, xq, [1e-4] * 3, vel, [0.04, 0.01, 0.01], 0.0025, e3._ev_counter))
    P_saved = e3._P.copy()

    def fuse(meas):
        def run():
            e3._P = P_saved.copy()
            e3._fuse_ev(meas)
            e3._condition()
        return run

    t_ours = median_us(fuse(m), args.n)
    ekf_mod.gated_update = joseph_update  # the same fusion with the textbook dense update
    try:
        t_base = median_us(fuse(m), args.n)
    finally:
        ekf_mod.gated_update = gated_update
    rows.append(("vision fusion (gate, x/y/z + yaw, inject)", t_ours, ("dense-joseph", t_base)))
    extra = [("vision fusion with velocity (x/y/z + yaw + v)", median_us(fuse(m_vel), args.n), None)]
    s_in = VisionSample(e3._t_delayed, np.array(pm), np.array(xq), velocity_ned_m_s=np.array(vel),
                        position_var_m2=np.full(3, 1e-4), velocity_var_m2_s2=np.array([0.04, 0.01, 0.01]),
                        yaw_var_rad2=1e-4)
    e6 = copy.deepcopy(ekf)

    def queue_one():
        e6.fuse_vision(s_in)
        e6._bufs.pop("ev", float("inf"))
    extra.append(("vision input (checks, EV_NOISE_MD bounds, queue)", median_us(queue_one, args.n), None))
    H = np.zeros((4, 16))
    H[0, 6] = H[1, 7] = H[2, 8] = 1.0
    H[3, 0:3] = yaw_jacobian(xq)
    args_u = (P_saved, H, np.array([0.003, -0.002, 0.001, 0.0]), np.array([1e-4, 1e-4, 1e-4, 0.0025]),
              np.full(4, 5.0), [(0, 1), (1, 3), (3, 4)])
    t_ours = median_us(lambda: gated_update(*args_u), args.n)
    t_base = median_us(lambda: joseph_update(*args_u), args.n)
    rows.append(("  of which the 4-row update alone", t_ours, ("dense-joseph", t_base)))
    rows += extra

    # 4. output re-propagation
    e4 = copy.deepcopy(ekf)

    def repro():
        out = e4._x.copy()
        for s in e4._queue:
            strapdown(out, s, G)
    rows.append((f"output re-propagation ({len(e4._queue)} samples)", median_us(repro, args.n // 3), None))

    # 5. whole filter per simulated second
    e5 = Ekf(EkfConfig())
    t0 = time.perf_counter()
    drive(e5, imu, ev)
    whole = (time.perf_counter() - t0) / args.seconds * 1e3

    def dense_every_sample():
        P = np.eye(16) * 1e-2
        q, v, p, bg, ba = np.array([1.0, 0, 0, 0]), np.zeros(3), np.zeros(3), np.zeros(3), np.zeros(3)
        for s in imu:
            dt = 0.0025
            q, v, p, R0, dvw = numpy_strapdown(q, v, p, bg, ba, s.gyro_frd_rad_s * dt, s.accel_frd_m_s2 * dt, dt)
            P = dense_predict_reference(P, R0, dvw, dt, qd)
    t0 = time.perf_counter()
    dense_every_sample()
    dense = (time.perf_counter() - t0) / args.seconds * 1e3

    print("EKF 2 benchmark (median per call; baselines in the same run)")
    for name, t, base in rows:
        line = f"  {name:48s} {t:8.1f} us"
        if base:
            line += f"   baseline {base[0]}: {base[1]:8.1f} us  ({base[1] / t:4.1f}x)"
        print(line)
    print(f"  whole filter, ms of CPU per simulated second     {whole:8.1f} ms  ({whole / 10:.1f} % of real time,"
          f" {whole / 0.4:.1f} us per raw IMU sample with everything amortised)")
    print(f"  baseline: prediction only, dense, at every raw IMU sample (400 Hz): {dense:.1f} ms per simulated second")
    print(f"  counters of the whole run: {e5.counters}")


if __name__ == "__main__":
    main()
