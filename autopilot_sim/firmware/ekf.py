"""EKF 2 of the paper (Sect. II-D, "pose + IMU to 100 Hz pose and velocity"), built as PX4's EKF2
with external vision, as a step object. Maths (state order, Jacobians) in :mod:`ekf_core`.

Time horizons, as PX4:

1. :meth:`Ekf.predict_imu` down-samples the raw IMU (250-400 Hz) into 100 Hz delta angles and
   delta velocities (``filter_dt_ms``).
2. :meth:`Ekf.update` appends them to an IMU buffer. The filter (state and covariance) runs on a
   *delayed* horizon ``horizon_ms`` behind the newest IMU sample, so a measurement that arrives
   late (vision 30-100 ms) is fused at the time it was valid: its stamp minus ``*_delay_ms``
   (EKF2_EV_DELAY), at the nearest 10 ms step, shifted by the estimated velocity over what is left.
3. Output predictor: the estimate is the delayed state propagated through the buffered IMU samples
   to the newest one. Rather than PX4's complementary filter (which blends corrections in over
   EKF2_TAU_VEL/POS) the output is re-propagated from the delayed state after each fusion: exact
   (no lag), and a correction shows at once as a step of its own size (mm at the vision rate).

Aiding sources: external vision in :mod:`ekf_vision` (first sample and ``reset_counter`` changes
re-anchor the state and bump ``reset_counter_xy/z``, deltas in :meth:`Ekf.last_reset`); baro,
range, magnetometer and the fake position in :mod:`ekf_aiding`; status flags, ratios, counters and
reset info in :mod:`ekf_status`; the measurement buffers in :mod:`ekf_buffers`.

Vision noise: the sample's covariance bounded below by EKF2_EVP/EVV/EVA_NOISE, or those
parameters alone (EKF2_EV_NOISE_MD), as in :mod:`ekf_vision`.

Vision loss: ``vision_fusing`` drops ``ev_timeout_s`` after the last fused sample arrived. The
position then dead-reckons: ``xy_valid`` stays while the last position fusion is at most
``noaid_timeout_s`` old (EKF2_NOAID_TOUT) and the horizontal std is under ``max_eph_m``, then
drops; the filter then holds a fake position with std ``noaid_noise_m`` (CONST_POS_MODE). Before
the first vision sample it holds the origin so, with std ``noaid_noise_ground_m``.

Height (``hgt_ref``): vision z, range (tilt-corrected, floor at z = 0) or baro; the first sample of
the reference resets the height to it; the baro, when not the reference, holds it when vision is lost.

Yaw: from the magnetometer (tilt-compensated heading) until vision yaw is fused, from vision after.
"""

from __future__ import annotations

import logging
import math
from collections import deque

import numpy as np

from autopilot_sim.firmware.ekf_aiding import AidingFusion
from autopilot_sim.firmware.ekf_buffers import BUFFER_MAX, MeasurementBuffers, _Meas  # noqa: F401 - _Meas re-exported
from autopilot_sim.firmware.ekf_config import EkfConfig, HeightRef
from autopilot_sim.firmware.ekf_core import (BA, BG, I_BB, N_ERR, TH, V, CovariancePrediction, DeltaSample,
                                             ImuDownsampler, NavState, TerrainEstimator, gated_update,
                                             inject, qyaw, reset_block, rotate_yaw,
                                             strapdown, yaw_jacobian)
from autopilot_sim.firmware.ekf_status import (  # noqa: F401 - flags re-exported
    ESTIMATOR_ACCEL_ERROR, ESTIMATOR_ATTITUDE, ESTIMATOR_CONST_POS_MODE, ESTIMATOR_GPS_GLITCH, ESTIMATOR_POS_HORIZ_ABS,
    ESTIMATOR_POS_HORIZ_REL, ESTIMATOR_POS_VERT_ABS, ESTIMATOR_POS_VERT_AGL, ESTIMATOR_PRED_POS_HORIZ_ABS,
    ESTIMATOR_PRED_POS_HORIZ_REL, ESTIMATOR_VELOCITY_HORIZ, ESTIMATOR_VELOCITY_VERT, EkfCounters, InnovationRatios,
    ResetInfo, solution_flags,
)
from autopilot_sim.firmware.ekf_vision import VisionFusion
from autopilot_sim.firmware.types import BaroSample, Estimate, ImuSample, MagSample
from floorhop.geometry import euler_to_quat, wrap_angle

log = logging.getLogger(__name__)

_XY, _Z, _YAW, _VEL = [6, 7], [8], [2], [3, 4, 5]
_BUF_MAX = BUFFER_MAX


class Ekf(VisionFusion, AidingFusion):
    """External vision + IMU EKF (PX4 EKF2-like). Feed sensors with ``predict_imu`` / ``fuse_*``,
    then call ``update(t_s)`` (at 100 Hz or at every IMU sample) for the estimate. Vision fusion is
    in ``ekf_vision``, baro / range / magnetometer / fake position in ``ekf_aiding``."""

    def __init__(self, config: EkfConfig | None = None):
        c = self.cfg = config if config is not None else EkfConfig()
        self._dt = c.filter_dt_ms * 1e-3
        delays = (c.ev_delay_ms, c.baro_delay_ms, c.mag_delay_ms, c.range_delay_ms)
        self.horizon_s = max(c.horizon_ms, *delays) * 1e-3 if c.delay_compensation else 0.0
        self._g = c.gravity_m_s2
        self._ds = ImuDownsampler(self._dt, c.imu_max_dt_ms * 1e-3)
        qd = np.zeros(N_ERR)
        qd[TH], qd[V], qd[BG], qd[BA] = c.gyro_noise ** 2, c.accel_noise ** 2, c.gyro_bias_noise ** 2, c.accel_bias_noise ** 2
        self._baro_bias_on = c.hgt_ref is not HeightRef.BARO
        qd[I_BB] = c.baro_bias_noise ** 2 if self._baro_bias_on else 0.0
        self._cov = CovariancePrediction(qd)
        self._x, self._out, self._P = NavState(), NavState(), np.zeros((N_ERR, N_ERR))
        self._pending: list[DeltaSample] = []
        self._queue: deque[DeltaSample] = deque()
        self._bufs = MeasurementBuffers(("ev", "baro", "mag", "rng"))
        self.counters = EkfCounters()
        self._ratios = InnovationRatios()
        self._reset = ResetInfo()
        self.terrain = TerrainEstimator(c.terrain_noise_m_s, c.range_gate)
        self.initialised = False
        self._n_init, self._acc_sum, self._gyro_sum, self._mag_sum, self._n_mag = 0, [0.0] * 3, [0.0] * 3, [0.0] * 3, 0
        self._t_imu = self._t_now = self._t_delayed = self._t_out = math.nan
        self._gyro = [0.0, 0.0, 0.0]
        self._yaw_rate = 0.0
        ninf = -math.inf
        self._ev_started, self._ev_counter = False, 0
        self._t_ev_arrival = self._t_ev_fused_arrival = ninf  # arrival clock
        self._t_hpos_fused = self._t_hgt_fused = self._t_ev_hgt_fused = self._t_ev_yaw_fused = ninf  # delayed clock
        self._t_ev_vel_fused = ninf  # delayed clock
        self._t_range_fused = self._t_fake = ninf
        self._yaw_aligned = self._yaw_from_ev = False
        self._fake_xy: list[float] | None = None
        self._fake_z: float | None = None
        self._baro_alt_ref = math.nan

    # --- inputs ------------------------------------------------------------------------------
    def predict_imu(self, s: ImuSample) -> None:
        """Add one raw IMU sample (accel m/s^2 FRD, gyro rad/s FRD); raises ValueError on bad input."""
        a = np.asarray(s.accel_frd_m_s2, dtype=float)
        w = np.asarray(s.gyro_frd_rad_s, dtype=float)
        if a.shape != (3,) or w.shape != (3,):
            raise ValueError("ImuSample accel/gyro must be 3-vectors")
        al, wl = a.tolist(), w.tolist()
        if not math.isfinite(sum(al) + sum(wl) + s.t_s):
            raise ValueError(f"ImuSample at t={s.t_s} has non-finite values")
        d = self._ds.push(float(s.t_s), al, wl)
        self.counters.imu_samples += 1
        self.counters.imu_gaps = self._ds.gaps
        self._t_imu, self._gyro = float(s.t_s), wl
        if not self.initialised:
            self._n_init += 1
            for i in range(3):
                self._acc_sum[i] += al[i]
                self._gyro_sum[i] += wl[i]
        elif d is not None:
            self._pending.append(d)

    def fuse_baro(self, s: BaroSample) -> bool:
        """Queue a static pressure (Pa); False when not a finite positive pressure or stale."""
        if not (math.isfinite(s.pressure_pa) and s.pressure_pa > 0 and math.isfinite(s.t_s)):
            self.counters.invalid_samples += 1
            return False
        return self._queue_meas("baro", s.t_s - self.cfg.baro_delay_ms * 1e-3, float(s.pressure_pa))

    def fuse_mag(self, s: MagSample) -> bool:
        """Queue a magnetic field (gauss, FRD); before alignment it is averaged for the initial yaw."""
        m = np.asarray(s.field_frd_gauss, dtype=float)
        if m.shape != (3,) or not np.all(np.isfinite(m)) or not math.isfinite(s.t_s) or float(m @ m) < 1e-8:
            self.counters.invalid_samples += 1
            return False
        if not self.initialised:
            self._n_mag += 1
            for i in range(3):
                self._mag_sum[i] += float(m[i])
            return True
        return self._queue_meas("mag", s.t_s - self.cfg.mag_delay_ms * 1e-3, m.tolist())

    def fuse_range(self, t_s: float, distance_m: float, variance_m2: float = math.nan) -> bool:
        """Queue a downward range (m, along body +z down to the floor) with its variance (m^2; NaN:
        ``range_noise_m``). False when non-finite, outside [range_min_m, range_max_m] or stale."""
        c = self.cfg
        if not (math.isfinite(t_s) and math.isfinite(distance_m) and c.range_min_m <= distance_m <= c.range_max_m
                and not variance_m2 < 0):
            self.counters.invalid_samples += 1
            return False
        return self._queue_meas("rng", t_s - c.range_delay_ms * 1e-3, (float(distance_m), float(variance_m2)))

    on_range = fuse_range

    def _age_ok(self, t_f: float, arrival: float) -> bool:
        if t_f > arrival + self.cfg.future_tolerance_ms * 1e-3:
            return False
        return not (self.initialised and t_f < self._t_delayed - self.cfg.late_tolerance_ms * 1e-3)

    def _queue_meas(self, name: str, t_f: float, data) -> bool:
        arrival = self._t_imu if math.isfinite(self._t_imu) else t_f
        if not self.cfg.delay_compensation:
            t_f = arrival
        if not self._age_ok(t_f, arrival):
            self.counters.invalid_samples += 1
            return False
        self._push(name, _Meas(t_f, arrival, data))
        return True

    def _push(self, name: str, m: _Meas) -> None:
        self._bufs.push(name, m)
        self.counters.buffer_overflows = self._bufs.overflows

    # --- the step ------------------------------------------------------------------------------
    def update(self, t_s: float) -> Estimate:
        """Run the delayed-horizon prediction and fusions and the output predictor up to the newest
        IMU sample; ``t_s`` (simulated now) times the vision loss. Returns :meth:`estimate`."""
        self._t_now = float(t_s)
        if not self.initialised and not self._try_align():
            return self.estimate()
        for d in self._pending:
            self._queue.append(d)
            strapdown(self._out, d, self._g)
            self._t_out = d.t_s
        self._pending.clear()
        changed = False
        lim = self._t_out - self.horizon_s + 1e-6
        while self._queue and self._queue[0].t_s <= lim:
            changed |= self._step_delayed(self._queue.popleft())
        if changed:
            out = self._x.copy()
            for d in self._queue:
                strapdown(out, d, self._g)
            self._out = out
        return self.estimate()

    def _try_align(self) -> bool:
        """Tilt from the mean specific force at rest, yaw from the mean magnetic field (0 without)."""
        c = self.cfg
        if self._n_init < c.init_imu_samples:
            return False
        fx, fy, fz = (v / self._n_init for v in self._acc_sum)
        bg = [v / self._n_init for v in self._gyro_sum]
        self._n_init, self._acc_sum, self._gyro_sum = 0, [0.0] * 3, [0.0] * 3
        if abs(math.sqrt(fx * fx + fy * fy + fz * fz) - self._g) > c.init_accel_tol_m_s2:
            log.debug("EKF alignment: vehicle not at rest, waiting")
            self._mag_sum, self._n_mag = [0.0] * 3, 0
            return False
        roll, pitch = math.atan2(-fy, -fz), math.atan2(fx, math.hypot(fy, fz))
        self._x = NavState(q=euler_to_quat(roll, pitch, 0.0).tolist())
        if c.init_gyro_bias_from_rest and math.sqrt(sum(b * b for b in bg)) < 5.0 * c.init_gyro_bias_std_rad_s:
            self._x.bg = bg
        have_mag = c.mag_fuse and self._n_mag > 0
        if have_mag:
            yaw = self._mag_yaw([v / self._n_mag for v in self._mag_sum])
            self._x.q = euler_to_quat(roll, pitch, yaw).tolist()
        self._yaw_aligned = have_mag
        P = np.zeros((N_ERR, N_ERR))
        diag = [c.init_tilt_std_rad] * 2 + [c.init_yaw_std_rad if have_mag else 1.0] + [c.init_vel_std_m_s] * 3 \
            + [c.init_pos_std_m] * 3 + [c.init_gyro_bias_std_rad_s] * 3 + [c.init_accel_bias_std_m_s2] * 3 \
            + [0.1 if self._baro_bias_on else 0.0]
        P[np.diag_indices(N_ERR)] = np.square(diag)
        self._P = P
        self._out = self._x.copy()
        self._t_delayed = self._t_out = self._ds.t_start
        self._pending.clear()
        self._bufs.drop_before(self._t_delayed - c.late_tolerance_ms * 1e-3)
        self.initialised = True
        log.info("EKF aligned: roll %.3f pitch %.3f rad, yaw %s", roll, pitch, "from mag" if have_mag else "unknown")
        return True

    def _step_delayed(self, d: DeltaSample) -> bool:
        """Predict the delayed state by one sample, then fuse what was valid at its time."""
        R0, dvw = strapdown(self._x, d, self._g, want_jacobian=True)
        self._P = self._cov.predict(self._P, R0, dvw, d.dt_s)
        # ZYX yaw rate (rad/s) = (sin(roll) q + cos(roll) r) / cos(pitch), to shift vision yaw in time
        bg = self._x.bg
        wy, wz = d.dang[1] / d.dt_s - bg[1], d.dang[2] / d.dt_s - bg[2]
        self._yaw_rate = (R0[2][1] * wy + R0[2][2] * wz) / max(1.0 - R0[2][0] ** 2, 0.01)
        self._t_delayed = d.t_s
        lim = d.t_s + 0.5 * self._dt
        changed = False
        for m in self._bufs.pop("ev", lim):
            changed |= self._fuse_ev(m)
        for m in self._bufs.pop("baro", lim):
            changed |= self._fuse_baro(m)
        for m in self._bufs.pop("rng", lim):
            changed |= self._fuse_range(m)
        for m in self._bufs.pop("mag", lim):
            changed |= self._fuse_mag(m)
        changed |= self._fake_fusion()
        if changed:
            self._condition()
        return changed

    def _condition(self) -> None:
        c, x = self.cfg, self._x
        P = self._P
        P += P.T
        P *= 0.5
        dg = P.flat[:: N_ERR + 1]
        np.maximum(dg, 0.0, out=dg)
        lg, la = c.gyro_bias_limit_rad_s, c.accel_bias_limit_m_s2
        x.bg = [min(max(b, -lg), lg) for b in x.bg]
        x.ba = [min(max(b, -la), la) for b in x.ba]

    # --- fusion ---------------------------------------------------------------------------------
    def _yaw_row(self, yaw_m: float, var: float):
        q = self._x.q
        return [0, 1, 2], yaw_jacobian(q), float(wrap_angle(yaw_m - qyaw(q))), var

    def _fuse_groups(self, groups) -> list[tuple[bool, float]]:
        """Gate and fuse measurement groups in one batch update (ekf_core.gated_update), then inject.
        ``groups``: [(gate SD, [(state index or index list, H value(s), innovation, variance), ...])].
        Returns (accepted, largest test ratio) per group."""
        m = sum(len(g[1]) for g in groups)
        H = np.zeros((m, N_ERR))
        innov, r, gate = np.empty(m), np.empty(m), np.empty(m)
        bounds = []
        j = 0
        for gt, rows in groups:
            a = j
            for idx, h, inn, var in rows:
                H[j, idx] = h
                innov[j], r[j], gate[j] = inn, var, gt
                j += 1
            bounds.append((a, j))
        self._P, dx, ratios, ok = gated_update(self._P, H, innov, r, gate, bounds)
        if dx is not None:
            inject(self._x, dx)
        rl, okl = ratios.tolist(), ok.tolist()
        return [(okl[a], max(rl[a:b])) for a, b in bounds]

    # --- resets -----------------------------------------------------------------------------------
    def _reset_xy(self, p_xy, var_xy) -> None:
        x = self._x
        self._reset.delta_xy_m = np.array([p_xy[0] - x.p[0], p_xy[1] - x.p[1]])
        x.p[0], x.p[1] = p_xy[0], p_xy[1]
        reset_block(self._P, _XY, var_xy)
        self._reset.counter_xy += 1
        self._t_hpos_fused = self._t_delayed
        self._fake_xy = None

    def _reset_z(self, z: float, var: float) -> None:
        """Reset the height; the baro offset takes the jump so that z + bb (the baro) is unchanged."""
        x, P = self._x, self._P
        dz = z - x.p[2]
        x.p[2] = z
        if self._baro_bias_on:
            x.bb -= dz
            P[I_BB, :] += P[8, :]  # bb_new = bb + z_old - z_meas
            P[:, I_BB] += P[:, 8]
            P[I_BB, I_BB] += var
        reset_block(P, _Z, var)
        self._reset.delta_z_m = dz
        self._reset.counter_z += 1
        self._t_hgt_fused = self._t_delayed
        self._fake_z = None

    def _reset_vel(self, v_ned, var) -> None:
        """Reset the velocity (m/s NED) to a measurement with variances ``var`` ((m/s)^2 per axis)."""
        self._x.v = [float(v_ned[0]), float(v_ned[1]), float(v_ned[2])]
        reset_block(self._P, _VEL, list(var))

    def _reset_yaw(self, yaw: float, var: float) -> None:
        dyaw = float(wrap_angle(yaw - qyaw(self._x.q)))
        rotate_yaw(self._x, self._P, dyaw)
        reset_block(self._P, _YAW, var)
        self._reset.delta_yaw_rad = dyaw
        self._reset.counter_yaw += 1
        self._yaw_aligned = True

    # --- outputs ----------------------------------------------------------------------------------
    def _validity(self) -> tuple[bool, bool, bool, bool]:
        """(xy_valid, v_xy_valid, z_valid, agl_valid) on the delayed horizon's bookkeeping."""
        if not self.initialised:
            return False, False, False, False
        c, P, td = self.cfg, self._P, self._t_delayed
        aided_xy = td - self._t_hpos_fused <= c.noaid_timeout_s
        xy = aided_xy and P[6, 6] + P[7, 7] <= c.max_eph_m ** 2
        vxy = aided_xy and P[3, 3] + P[4, 4] <= c.max_evh_m_s ** 2
        z = td - self._t_hgt_fused <= c.hgt_timeout_s and P[8, 8] <= c.max_epv_m ** 2
        agl = td - self._t_range_fused <= c.hgt_timeout_s
        return xy, vxy, z, agl

    @property
    def vision_fusing(self) -> bool:
        """Vision fused recently: the last fused sample arrived at most ``ev_timeout_s`` ago."""
        now = max(self._t_now, self._t_imu) if math.isfinite(self._t_now) else self._t_imu
        return self._ev_started and now - self._t_ev_fused_arrival <= self.cfg.ev_timeout_s

    def estimate(self) -> Estimate:
        """The output-predictor state at the newest IMU sample (vehicle_local_position + attitude)."""
        if not self.initialised:
            t = self._t_imu if math.isfinite(self._t_imu) else 0.0
            return Estimate(t, np.zeros(3), np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]), np.array(self._gyro),
                            attitude_valid=False)
        o, x, r = self._out, self._x, self._reset
        xy, vxy, z, _ = self._validity()
        omega = np.array([self._gyro[i] - x.bg[i] for i in range(3)])
        std = np.sqrt(np.diag(self._P)[6:9])
        return Estimate(self._t_out, np.array(o.p), np.array(o.v), np.array(o.q), omega,
                        xy_valid=xy, z_valid=z, v_xy_valid=vxy, v_z_valid=z, yaw_valid=self._yaw_aligned,
                        vision_fusing=self.vision_fusing, attitude_valid=True, position_std_m=std,
                        reset_counter_xy=r.counter_xy, reset_counter_z=r.counter_z,
                        reset_delta_xy_m=r.delta_xy_m.copy(), reset_delta_z_m=r.delta_z_m)

    def estimator_status_flags(self) -> int:
        """MAVLink ESTIMATOR_STATUS_FLAGS of the current solution (as PX4 ``getSolutionStatus``)."""
        if not self.initialised:
            return 0
        xy, vxy, z, agl = self._validity()
        return solution_flags(xy, vxy, z, agl or (z and self.cfg.hgt_ref is HeightRef.RANGE))

    status_flags = estimator_status_flags

    def innovation_ratios(self) -> InnovationRatios:
        """ESTIMATOR_STATUS ratios (``mag_ratio`` is the yaw ratio, vision or magnetometer) and the
        horizontal/vertical position accuracies (1-sigma, m)."""
        r = InnovationRatios(**self._ratios.__dict__)
        if self.initialised:
            r.pos_horiz_accuracy = math.sqrt(self._P[6, 6] + self._P[7, 7])
            r.pos_vert_accuracy = math.sqrt(self._P[8, 8])
        return r

    def last_reset(self) -> ResetInfo:
        """Counters and deltas of the last position / height / yaw resets (PX4 delta_xy, delta_z)."""
        r = self._reset
        return ResetInfo(r.delta_xy_m.copy(), r.delta_z_m, r.delta_yaw_rad, r.counter_xy, r.counter_z, r.counter_yaw)

    @property
    def covariance(self) -> np.ndarray:
        """Copy of the 16x16 error-state covariance on the delayed horizon (order in ekf_core)."""
        return self._P.copy()

    @property
    def delayed_time_s(self) -> float:
        return self._t_delayed

    @property
    def biases(self) -> tuple[np.ndarray, np.ndarray, float]:
        """(gyro bias rad/s FRD, accel bias m/s^2 FRD, baro offset m) estimates."""
        return np.array(self._x.bg), np.array(self._x.ba), self._x.bb
