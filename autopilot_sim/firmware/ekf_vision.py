"""External vision in EKF2 (PX4 ``ev_control.cpp``, ``ev_pos_control.cpp``, ``ev_yaw_control.cpp``):
the input check of a pose and its fusion on the delayed horizon. A mixin of :class:`ekf.Ekf`.

Observation noise (PX4 ``EKF2::UpdateExtVisionSample`` and the ``ev_*_control`` bounds): with
EKF2_EV_NOISE_MD 0 each variance is the sample's (position, velocity, yaw) bounded below by the
square of its parameter (EKF2_EVP_NOISE, EKF2_EVV_NOISE, EKF2_EVA_NOISE); a covariance that is
unknown (any component NaN) uses the parameter, a negative variance is bounded up to it. With
EKF2_EV_NOISE_MD 1 the parameters are used whatever the sample says. So an honest, large
covariance widens the innovation gate (EKF2_EVP_GATE / EKF2_EVV_GATE / EKF2_EVA_GATE, in standard
deviations of the innovation) and the pose is fused with a small gain instead of being rejected.
Samples whose ``quality`` is under EKF2_EV_QMIN (when > 0) are not used at all, as PX4.

The first sample (and any after ``ev_timeout_s`` without one) resets the position (and the height
with ``hgt_ref=vision``) to it; the first also resets the yaw to the vision yaw. A change of
``reset_counter`` (the source re-anchored its frame: a loop closure) re-anchors the same way, yaw
too, keeping the velocity (PX4 resets the velocity only when vision velocity is the sole
horizontal aiding). Other samples are gated: a rejected one is counted, and after
``reject_reset_s`` of rejections the position, yaw or velocity is reset to vision (PX4's
"fusion failing, resetting" after its timeout). The sample is moved to the delayed time by the
estimated velocity (and yaw rate) over what is left.
"""

from __future__ import annotations

import logging
import math

import numpy as np

from autopilot_sim.firmware.ekf_buffers import _Meas
from autopilot_sim.firmware.ekf_config import HeightRef
from autopilot_sim.firmware.ekf_core import qyaw
from autopilot_sim.firmware.types import VisionSample

log = logging.getLogger(__name__)


def ev_variances(var, noise: float, floor: float, use_sample: bool) -> list[float]:
    """Observation variances of one vision quantity (PX4 ``UpdateExtVisionSample``): the sample's
    ``var`` bounded below by ``max(noise, floor)**2`` when ``use_sample`` (EKF2_EV_NOISE_MD 0) and
    every component is finite, else that bound for each component. Negative variances are bounded
    up to it. ``noise``: the EKF2_EV*_NOISE std; ``floor``: an absolute std floor."""
    lo = max(noise, floor) ** 2
    if use_sample and all(math.isfinite(v) for v in var):
        return [v if v > lo else lo for v in var]
    return [lo] * len(var)


class VisionFusion:
    """``fuse_vision`` (input) and ``_fuse_ev`` (fusion) of :class:`ekf.Ekf`, which owns the state."""

    def fuse_vision(self, s: VisionSample) -> bool:
        """Queue an external pose for fusion at the time it was valid; False (counted) when refused:
        malformed, non-finite, under EKF2_EV_QMIN (counted as invalid), stale (older than the horizon
        by ``late_tolerance_ms``) or from the future. Unknown or negative variances are not refused:
        they fall back to the parameters (module docstring)."""
        c = self.cfg
        self.counters.ev_received += 1
        try:
            p = np.asarray(s.position_ned_m, dtype=float).reshape(3)
            q = np.asarray(s.q, dtype=float).reshape(4)
            var = np.asarray(s.position_var_m2, dtype=float).reshape(3).tolist()
            vel = np.asarray(s.velocity_ned_m_s, dtype=float).reshape(3)
            vel_var = np.asarray(s.velocity_var_m2_s2, dtype=float).reshape(3).tolist()
            yaw_var = float(s.yaw_var_rad2)
        except (ValueError, TypeError):
            self.counters.ev_invalid += 1
            return False
        qn = float(np.linalg.norm(q))
        if (not np.all(np.isfinite(p)) or not math.isfinite(s.t_s) or not 0.5 < qn < 1.5
                or (c.ev_quality_min > 0 and s.quality < c.ev_quality_min)):
            self.counters.ev_invalid += 1
            return False
        arrival = self._t_imu if math.isfinite(self._t_imu) else float(s.t_s)
        t_f = float(s.t_s) - c.ev_delay_ms * 1e-3 if c.delay_compensation else arrival
        if not self._age_ok(t_f, arrival):
            self.counters.ev_stale += 1
            return False
        restart = arrival - self._t_ev_arrival > c.ev_timeout_s
        self._t_ev_arrival = arrival
        md0 = c.ev_noise_mode == 0
        var = ev_variances(var, c.ev_pos_noise_m, c.ev_noise_floor_m, md0)
        vel_var = ev_variances(vel_var, c.ev_vel_noise_m_s, c.ev_noise_floor_m, md0)
        yaw_var = ev_variances((yaw_var,), c.ev_yaw_noise_rad, c.ev_yaw_noise_floor_rad, md0)[0]
        data = (p.tolist(), (q / qn).tolist(), var, vel.tolist(), vel_var, yaw_var, int(s.reset_counter))
        self._push("ev", _Meas(t_f, arrival, data, restart))
        return True

    def _fuse_ev(self, m: _Meas) -> bool:
        c, x, td = self.cfg, self._x, self._t_delayed
        (pm, q, var, vel, vel_var, yaw_var, counter) = m.data
        if m.t_f < td - 0.5 * self._dt - 1e-9:
            self.counters.ev_late += 1
        off = td - m.t_f
        pm = [pm[i] + x.v[i] * off for i in range(3)]
        yaw_m = qyaw(q) + self._yaw_rate * off
        hgt = c.hgt_ref is HeightRef.VISION
        counter_changed = self._ev_started and counter != self._ev_counter
        self._ev_counter = counter
        first = not self._ev_started
        anchored = False
        if first or counter_changed or m.restart:
            # (re-)anchor: the position (and vision height) jump to the measurement; the yaw too on
            # the first sample and on a reset_counter change; on a restart the yaw is fused below
            yaw_reset = c.ev_fuse_yaw and (first or counter_changed)
            if yaw_reset:
                self._reset_yaw(yaw_m, yaw_var)
                self._yaw_from_ev = True
                self._t_ev_yaw_fused = td
            if c.ev_fuse_pos:
                self._reset_xy(pm[:2], var[:2])
                if hgt:
                    self._reset_z(pm[2], var[2])
                    self._t_ev_hgt_fused = td
            self._ev_started = anchored = True
            self._t_ev_fused_arrival = m.t_arr
            self._t_ev_vel_fused = td
            self.counters.ev_resets += 1
            log.info("EKF: vision %s, state reset", "start" if first else "reset_counter change" if counter_changed else "restart")
            if yaw_reset or not c.ev_fuse_yaw:
                return True
        groups, names = [], []
        if c.ev_fuse_yaw:
            groups.append((c.ev_yaw_gate, [self._yaw_row(yaw_m, yaw_var)]))
            names.append("yaw")
        if c.ev_fuse_pos and not anchored:
            groups.append((c.ev_pos_gate, [(6, 1.0, pm[0] - x.p[0], var[0]), (7, 1.0, pm[1] - x.p[1], var[1])]))
            names.append("xy")
            if hgt:
                groups.append((c.ev_pos_gate, [(8, 1.0, pm[2] - x.p[2], var[2])]))
                names.append("z")
        if c.ev_fuse_vel and not anchored and all(math.isfinite(v) for v in vel):
            groups.append((c.ev_vel_gate, [(3 + i, 1.0, vel[i] - x.v[i], vel_var[i]) for i in range(3)]))
            names.append("vel")
        if not groups:
            return False
        res = dict(zip(names, self._fuse_groups(groups)))
        fused = False
        reset_after = c.reject_reset_s
        if "yaw" in res:
            ok, self._ratios.mag_ratio = res["yaw"]
            if ok:
                self._t_ev_yaw_fused, self._yaw_from_ev = td, True
            else:
                self.counters.ev_yaw_rejected += 1
                if 0 < reset_after < td - self._t_ev_yaw_fused:
                    self._reset_yaw(yaw_m, yaw_var)
                    self._t_ev_yaw_fused = td
                    ok = True
            fused |= ok
        if "xy" in res:
            ok, self._ratios.pos_horiz_ratio = res["xy"]
            if ok:
                self._t_hpos_fused = td
                self.counters.ev_pos_fused += 1
            else:
                self.counters.ev_pos_rejected += 1
                if 0 < reset_after < td - self._t_hpos_fused:
                    self._reset_xy(pm[:2], var[:2])
                    self.counters.ev_resets += 1
                    ok = True
            fused |= ok
        if "z" in res:
            ok, self._ratios.pos_vert_ratio = res["z"]
            if ok:
                self._t_hgt_fused = self._t_ev_hgt_fused = td
            else:
                self.counters.ev_hgt_rejected += 1
                if 0 < reset_after < td - self._t_ev_hgt_fused:
                    self._reset_z(pm[2], var[2])
                    self._t_ev_hgt_fused = td
                    ok = True
            fused |= ok
        if "vel" in res:
            ok, self._ratios.vel_ratio = res["vel"]
            if ok:
                self._t_ev_vel_fused = td
            else:
                self.counters.ev_vel_rejected += 1
                if 0 < reset_after < td - self._t_ev_vel_fused:
                    self._reset_vel(vel, vel_var)
                    self._t_ev_vel_fused = td
                    self.counters.ev_resets += 1
                    ok = True
            fused |= ok
        if fused:
            self._t_ev_fused_arrival = m.t_arr
        return fused or anchored
