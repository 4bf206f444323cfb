"""The companion's estimation pipeline: samples in, odometry, obstacles, floor events and status
out (paper Sect. II-B, II-D, III-A, III-B). The same object runs online (fed from MAVLink and
Zenoh by ``companion/app.py``) and offline (fed from any source, :meth:`Pipeline.run`).

Samples (``companion.sources`` and ``companion.sources.samples``), all in one time base (the
autopilot's clock; simulated seconds in SITL):

- :class:`AttitudeSample` (ATTITUDE): roll/pitch history for scan projection, yaw at start;
- :class:`ImuSample` (HIGHRES_IMU, FRD): gyro yaw rate integrated into the yaw prior; vertical
  acceleration for the altitude filter's prediction;
- :class:`BaroSample`: barometric height for the altitude filter's gaps;
- :class:`ScanSample` / :class:`SweptScanSample`: a laser scan, matched when the attitude
  history covers its sweep (or when :meth:`Pipeline.flush` forces it);
- :class:`ImageSample`: handed to the SLAM hook (loop closure) when there is one, and (in time
  order, once the attitude covers it) to the visual velocity (``estimation/visual_velocity.py``):
  the flow between consecutive frames with the depth of the latest scan; the velocity is fused
  into the laser odometry's inertial velocity filter at the next matched scan.

Time order: attitude and gyro histories are updated as samples arrive (they are looked up); the
filters (altitude prediction, barometer, scans) consume samples in time order, a scan blocking
later samples until it is ready, so the altitude filter is predicted exactly to each scan.

Outputs: :class:`OdometryOutput` (the 3-D pose for ODOMETRY: per matched scan, moved on by the
velocity and gyro to the pose time of a scan skipped by the rate limit, and extrapolated at
attitude times when the laser itself is slower than ``odometry_min_rate_hz``), :class:`ObstacleOutput` (72 x 5 deg sectors, body
FRD), :class:`FloorOutput`, :class:`ScanDone` (every scan, matched or skipped: what lockstep
acknowledges) and :class:`StatusOutput` (floor, health and per-module CPU time and share, as the
paper's Fig. 6). CPU time is measured only when a ``cpu_clock`` is given (the app passes
``time.thread_time``), so offline runs stay deterministic.
"""

from __future__ import annotations

import bisect
import logging
import math
from collections.abc import Iterable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Callable, Protocol

import numpy as np

from companion.config import CompanionConfig
from companion.estimation.altitude_kf import AltitudeKF, FloorEvent
from companion.estimation.laser_odometry import LaserOdometry, OdometryStep
from companion.estimation.pose_ekf import PoseEkf, PoseEstimate
from companion.estimation.scan_projection import ProjectedScan
from companion.estimation.visual_velocity import VisualVelocity
from companion.sources import ImageSample, ImuSample, OdometrySample, ScanSample
from companion.sources.samples import AttitudeSample, BaroSample, LocalPositionSample, SweptScanSample
from companion.slam.passage_map import passage_map_of
from floorhop.geometry import euler_to_rot, wrap_angle

log = logging.getLogger(__name__)

GRAVITY_M_S2 = 9.80665
MODULES = ("projection", "icp", "altitude", "ekf", "obstacles", "slam", "visual")


# ------------------------------------------------------------------------------------------ outputs
@dataclass
class OdometryOutput:
    """The pose for ODOMETRY. ``from_scan``: a matched scan's pose; otherwise moved on by the
    velocity and gyro, to a skipped scan's pose time or, ``between_scans``, to an attitude time."""

    estimate: PoseEstimate
    from_scan: bool
    between_scans: bool = False


@dataclass
class ObstacleOutput:
    """OBSTACLE_DISTANCE content: ``distances_cm`` (sectors,) uint16, sector ``i`` centred
    ``angle_offset_deg + i * increment_deg`` clockwise from forward (body FRD); 65535 where the
    laser does not look, ``max_cm + 1`` where it looks and sees nothing."""

    t_s: float
    distances_cm: np.ndarray
    increment_deg: float
    angle_offset_deg: float
    min_cm: int
    max_cm: int


@dataclass
class FloorOutput:
    event: FloorEvent


@dataclass
class ScanDone:
    """A scan was consumed (``matched`` or skipped by the rate limit); ``stamp_raw_s`` as sent."""

    t_s: float
    stamp_raw_s: float
    matched: bool
    step: OdometryStep | None = None


@dataclass
class StatusOutput:
    t_s: float
    status: dict


Output = OdometryOutput | ObstacleOutput | FloorOutput | ScanDone | StatusOutput


@dataclass
class Correction:
    """A map pose (x, y, psi) with covariance valid at the past time ``t_s`` (from SLAM)."""

    t_s: float
    pose: np.ndarray
    covariance: np.ndarray


@dataclass
class FrameCorrection:
    """A rigid correction of the map frame (x, y, psi: new map <- old map) at ``t_s``, from loop
    closure: EKF 1 shifts its map->odom offset by it exactly (``PoseEkf.shift_frame``)."""

    t_s: float
    transform_xy_psi: np.ndarray


class SlamHook(Protocol):
    """What the pipeline asks of SLAM (``companion/slam``), if one is attached."""

    def on_scan(self, step: OdometryStep, estimate: PoseEstimate, floor_index: int) -> list[Correction]: ...
    def on_image(self, sample: ImageSample) -> list[Correction]: ...
    def on_floor(self, event: FloorEvent) -> None: ...


# ------------------------------------------------------------------------------------------ helpers
class _Series:
    """Time-ordered samples of a few channels, oldest dropped beyond ``capacity``; linear lookups."""

    def __init__(self, channels: int, capacity: int = 4096):
        self.t = np.empty(capacity)
        self.v = np.empty((capacity, channels))
        self.n = 0
        self.rejected = 0

    def append(self, t: float, values) -> bool:
        if self.n and t <= self.t[self.n - 1]:
            self.rejected += 1
            return False
        if self.n == len(self.t):
            half = len(self.t) // 2
            self.t[:half] = self.t[self.n - half:self.n]
            self.v[:half] = self.v[self.n - half:self.n]
            self.n = half
        self.t[self.n] = t
        self.v[self.n] = values
        self.n += 1
        return True

    @property
    def last_t(self) -> float:
        return self.t[self.n - 1] if self.n else -math.inf

    def last(self) -> np.ndarray:
        return self.v[self.n - 1]

    def window(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """Samples covering [t0, t1] (one beyond each end when there is one)."""
        t = self.t[:self.n]
        i0 = max(int(np.searchsorted(t, t0)) - 1, 0)
        i1 = min(int(np.searchsorted(t, t1)) + 1, self.n)
        return t[i0:i1], self.v[i0:i1]

    def at_time(self, t: float) -> np.ndarray:
        """All channels at one time (linear, clamped at the ends)."""
        n = self.n
        i = int(np.searchsorted(self.t[:n], t))
        if i <= 0:
            return self.v[0]
        if i >= n:
            return self.v[n - 1]
        t0, t1 = self.t[i - 1], self.t[i]
        w = (t - t0) / (t1 - t0)
        return (1.0 - w) * self.v[i - 1] + w * self.v[i]

    def at(self, times, channel: int, extrapolate: bool = False) -> np.ndarray:
        """Channel values at ``times`` (linear; clamped at the ends, or linear extrapolation)."""
        times = np.asarray(times, dtype=float)
        t, v = self.window(float(np.min(times)), float(np.max(times)))
        y = v[:, channel]
        out = np.interp(times, t, y)
        if extrapolate and len(t) >= 2:
            hi = times > t[-1]
            if np.any(hi):
                rate = (y[-1] - y[-2]) / max(t[-1] - t[-2], 1e-9)
                out[hi] = y[-1] + rate * (times[hi] - t[-1])
        return out


def _closure_counters(slam) -> dict:
    """The loop closure's counters for the status (keyframes, candidates, verifications,
    accepted, applied, ...), the scans the front end left unmatched while a re-render was due
    (``suspended_scans``) and the last accepted closure's keyframes, correction and the data times
    its frame correction began and its layers were taken in."""
    out = {k: int(v) for k, v in dict(getattr(slam, "stats", {}) or {}).items() if isinstance(v, (int, np.integer))}
    counts = getattr(slam, "counts", None)
    if isinstance(counts, dict) and "suspended" in counts:
        out["suspended_scans"] = int(counts["suspended"])
    if slam.closures:
        c = slam.closures[-1]
        out["last"] = {"old_id": int(c.old_id), "new_id": int(c.new_id), "source": c.source, "t_s": float(c.t_new_s),
                       "correction_m": float(c.correction_m), "applied": bool(c.applied),
                       "t_applied_s": float(c.t_applied_s), "t_rendered_s": float(c.t_rendered_s)}
    return out


def closure_event(c) -> dict:
    """An accepted loop closure (``ClosureRecord``) as an ``events.jsonl`` line: keyframes, their
    times, floor, source, the relative pose (x, y m, psi rad; the new keyframe in the old one's
    frame), the verifier's score and correction, whether the map was re-rendered."""
    return {"t_s": float(c.t_new_s), "event": "loop_closure", "old_id": int(c.old_id), "new_id": int(c.new_id),
            "t_old_s": float(c.t_old_s), "floor": int(c.floor), "source": c.source,
            "z_xy_psi": [float(v) for v in c.z_xy_psi], "score": float(c.score), "correction_m": float(c.correction_m),
            "applied": bool(c.applied), "t_applied_s": float(c.t_applied_s)}


def json_ready(o):
    """A status value made JSON-safe: numpy scalars and arrays to Python, non-finite floats to
    None (JSON has no NaN), recursively."""
    if isinstance(o, dict):
        return {str(k): json_ready(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [json_ready(v) for v in o]
    if isinstance(o, np.ndarray):
        return json_ready(o.tolist())
    if isinstance(o, (float, np.floating)):
        return float(o) if math.isfinite(o) else None
    if isinstance(o, (np.integer, np.bool_)):
        return o.item()
    return o


def finite_median(x: np.ndarray) -> float:
    """Median of the finite values (mirror-beam distances), NaN when there are fewer than 3."""
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.median(x)) if len(x) >= 3 else math.nan


def baro_height_m(pressure_pa: float) -> float:
    """ISA pressure altitude (m) of a static pressure (Pa); only differences matter here."""
    return 44330.77 * (1.0 - (pressure_pa / 101325.0) ** 0.190263)


def obstacle_sectors(points_xy_m: np.ndarray, covered: np.ndarray, sectors: int, max_m: float,
                     min_m: float) -> np.ndarray:
    """Nearest point per sector (cm, uint16) from level-frame points (x fwd, y right): sector ``i``
    is centred on ``i * 360/sectors`` deg clockwise from forward. ``covered`` (sectors,) bool: the
    sectors the laser looks into (others 65535); covered sectors without a point get
    ``max_cm + 1``."""
    inc = 360.0 / sectors
    max_cm = int(round(max_m * 100))
    out = np.full(sectors, 65535, dtype=np.uint16)
    out[covered] = max_cm + 1
    if len(points_xy_m):
        ang = np.degrees(np.arctan2(points_xy_m[:, 1], points_xy_m[:, 0]))  # clockwise from forward (y right)
        idx = np.floor(((ang + 0.5 * inc) % 360.0) / inc).astype(np.int64) % sectors
        d = np.hypot(points_xy_m[:, 0], points_xy_m[:, 1])
        keep = (d >= min_m) & (d <= max_m) & covered[idx]
        best = np.full(sectors, np.inf)
        np.minimum.at(best, idx[keep], d[keep])
        hit = np.isfinite(best)
        out[hit] = np.clip(np.round(best[hit] * 100), 0, max_cm).astype(np.uint16)
    return out


# ------------------------------------------------------------------------------------------ pipeline
class Pipeline:
    """See the module docstring. ``push(sample) -> [outputs]``; ``flush() -> [outputs]``."""

    def __init__(self, cfg: CompanionConfig | None = None, slam: SlamHook | None = None,
                 cpu_clock: Callable[[], float] | None = None):
        self.cfg = cfg = cfg or CompanionConfig()
        lc = cfg.laser
        self.head = lc.head()
        self.odometry = LaserOdometry(self.head, cfg.odometry, cfg.icp, lc.range_min_m, lc.range_max_m, lc.floor_margin_m)
        self.altitude = AltitudeKF(cfg.altitude)
        self.ekf = PoseEkf(cfg.ekf)
        self.slam = slam
        self._clock = cpu_clock
        self.visual = VisualVelocity(cfg.visual_velocity) if cfg.visual_velocity.enabled else None
        self._last_proj: tuple[float, ProjectedScan] | None = None  # the last matched scan (pose time, projection)
        self._visual_pending = None  # (VelocityMeasurement, gyro yaw at its t1)
        pc = cfg.pipeline
        cap = max(256, int(pc.attitude_history_s * 500))
        self._att = _Series(3, cap)  # roll, pitch, yaw (unwrapped)
        self._gyro = _Series(1, cap)  # integrated yaw rate (rad)
        self._last_rates = np.full(3, np.nan)
        self._last_gyro: tuple[float, float] | None = None  # (t, yaw rate)
        self._a_up = 0.0
        self._f_level = [np.zeros(2), 0, np.zeros(2)]  # specific force summed since the last matched scan: level x/y, count, body x/y
        self._pending: list[tuple[float, int, object]] = []
        self._seq = 0
        self._started = False
        self._t_last_matched = -math.inf
        self._t_last_scan: float | None = None
        self._scan_period: float | None = None
        self._t_last_out = -math.inf
        self._t_last_obstacle = -math.inf
        self._t_last_status: float | None = None
        self._t_first: float | None = None
        self._last_step: OdometryStep | None = None
        self._last_local: LocalPositionSample | None = None
        self._n_events = 0
        self.cpu_s = {m: 0.0 for m in MODULES}
        self.counts = {"scans": 0, "matched": 0, "skipped": 0, "failed": 0, "keyframes": 0, "images": 0,
                       "imu": 0, "attitude": 0, "baro": 0, "out_of_order": 0, "corrections": 0}
        dirs, _ = self.head.geometry_frd()
        hs = self.head.horizontal_slice
        d = dirs[hs]
        ang = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
        n_sec = pc.obstacle_sectors
        inc = 360.0 / n_sec
        self._covered = np.zeros(n_sec, bool)
        self._covered[np.floor(((ang + 0.5 * inc) % 360.0) / inc).astype(int) % n_sec] = True

    # ---------------------------------------------------------------------------- timing
    @contextmanager
    def _timed(self, module: str):
        if self._clock is None:
            yield
            return
        t0 = self._clock()
        try:
            yield
        finally:
            self.cpu_s[module] += self._clock() - t0

    # ---------------------------------------------------------------------------- input
    def run(self, source: Iterable) -> Iterator[Output]:
        """Offline: every sample of ``source`` (time order), then a flush."""
        for s in source:
            yield from self.push(s)
        yield from self.flush()

    def push(self, sample) -> list[Output]:
        """Consume one sample; returns the outputs it made due."""
        out: list[Output] = []
        if isinstance(sample, AttitudeSample):
            self._on_attitude(sample, out)
        elif isinstance(sample, ImuSample):
            self._on_imu(sample)
            self._queue(sample.t_s, sample)
        elif isinstance(sample, (BaroSample, ScanSample)):
            self._queue(sample.t_s, sample)
        elif isinstance(sample, ImageSample):
            self.counts["images"] += 1
            if self.slam is not None:
                with self._timed("slam"):
                    self._apply(self.slam.on_image(sample))
            if self.visual is not None:
                self._queue(sample.t_s, sample)
        elif isinstance(sample, LocalPositionSample):
            self._last_local = sample
        elif isinstance(sample, OdometrySample):
            pass  # wheel odometry of planar datasets: not used by this estimator
        else:
            raise TypeError(f"Pipeline.push: unsupported sample type {type(sample).__name__}")
        self._drain(False, out)
        return out

    def flush(self) -> list[Output]:
        """Process every pending sample now (scans whose attitude has not fully arrived included)."""
        out: list[Output] = []
        self._drain(True, out)
        return out

    @property
    def pending_scans(self) -> int:
        return sum(1 for _, _, s in self._pending if isinstance(s, ScanSample))

    def _queue(self, t: float, s) -> None:
        self._seq += 1
        bisect.insort(self._pending, (t, self._seq, s), key=lambda e: (e[0], e[1]))
        if self._t_first is None:
            self._t_first = t

    def _on_attitude(self, a: AttitudeSample, out: list) -> None:
        prev = self._att.last() if self._att.n else None
        yaw = a.yaw_rad if prev is None else prev[2] + float(wrap_angle(a.yaw_rad - prev[2]))
        if not self._att.append(a.t_s, (a.roll_rad, a.pitch_rad, yaw)):
            self.counts["out_of_order"] += 1
            return
        self.counts["attitude"] += 1
        if np.all(np.isfinite(a.rates_frd_rad_s)):
            self._last_rates = np.asarray(a.rates_frd_rad_s, dtype=float)
        self._maybe_extrapolate(a.t_s, out)

    def _on_imu(self, s: ImuSample) -> None:
        self.counts["imu"] += 1
        w = np.asarray(s.angular_velocity_rad_s, dtype=float)
        roll, pitch = self._roll_pitch_now()
        cp = max(math.cos(pitch), 0.1)
        rate = (w[1] * math.sin(roll) + w[2] * math.cos(roll)) / cp  # Euler yaw rate (ZYX)
        if self._last_gyro is None:
            self._gyro.append(s.t_s, (0.0,))
        else:
            t0, r0 = self._last_gyro
            if s.t_s > t0:
                self._gyro.append(s.t_s, (self._gyro.last()[0] + 0.5 * (rate + r0) * (s.t_s - t0),))
        self._last_gyro = (s.t_s, rate)
        self._last_rates = w

    def _roll_pitch_now(self) -> tuple[float, float]:
        if not self._att.n:
            return 0.0, 0.0
        v = self._att.last()
        return float(v[0]), float(v[1])

    # ---------------------------------------------------------------------------- ordered stage
    def _drain(self, force: bool, out: list) -> None:
        while self._pending:
            t, _, s = self._pending[0]
            if isinstance(s, ScanSample) and not force and not self._scan_ready(s):
                return
            if (isinstance(s, ImageSample) and not force and self.cfg.pipeline.require_attitude
                    and self._att.last_t < t):
                return
            self._pending.pop(0)
            if isinstance(s, ImuSample):
                with self._timed("altitude"):
                    self._a_up = self._a_up_at(s)
                    self.altitude.predict(t, self._a_up)
                    self._add_f_level(s)
            elif isinstance(s, ImageSample):
                with self._timed("visual"):
                    self._on_image_visual(s)
            elif isinstance(s, BaroSample):
                self.counts["baro"] += 1
                if math.isfinite(s.pressure_pa) and s.pressure_pa > 0:
                    with self._timed("altitude"):
                        self.altitude.update_baro(t, baro_height_m(s.pressure_pa))
            else:
                self._on_scan(s, out)
            self._maybe_status(t, out)

    def _add_f_level(self, s: ImuSample) -> None:
        """Accumulate the level-frame horizontal specific force (x fwd, y right) of an IMU sample, and
        its body x/y (rotor drag), for the laser odometry's inertial velocity filter."""
        f = np.asarray(s.linear_acceleration_m_s2, dtype=float)
        if not np.all(np.isfinite(f)) or not self._att.n:
            return
        roll, pitch = self._att.at_time(s.t_s)[:2]
        cr, sr, cp, sp = math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch)
        self._f_level[0] += (cp * f[0] + sp * sr * f[1] + sp * cr * f[2], cr * f[1] - sr * f[2])
        self._f_level[1] += 1
        self._f_level[2] += f[:2]

    def _on_image_visual(self, s: ImageSample) -> None:
        """The visual velocity of this frame and the previous one (pending for the next scan)."""
        if not self._att.n:
            return
        roll, pitch, yaw = (float(v) for v in self._att.at_time(s.t_s))
        scan = self._last_proj
        vc = self.cfg.visual_velocity
        pts = beams = None
        down = up = math.nan
        if scan is not None and abs(scan[0] - s.t_s) <= vc.scan_age_max_s:
            p = scan[1]
            pts, beams, down, up = p.points_xy_m, p.beam_index, finite_median(p.down_m), finite_median(p.up_m)
        lz = float((euler_to_rot(roll, pitch, 0.0) @ np.asarray(self.cfg.laser.offset_frd_m, float))[2])
        m = self.visual.process(s.t_s, np.asarray(s.image), roll, pitch, yaw, pts, beams, lz, down, up)
        if m is not None:
            yaw_g = float(self._yaw_prior(np.array([m.t1_s]))[0])
            self._visual_pending = (m, yaw_g)

    def _visual_for_scan(self, t_p: float, yaw_scan: float):
        """The pending visual velocity in the level frame at the scan's heading, its covariance
        (grown by ``lag_accel_m_s2`` over the lag from the frames' mid-time to the scan: what the
        delayed fusion's accelerometer prediction may miss) and its time; None when none."""
        if self._visual_pending is None:
            return None
        m, yaw1 = self._visual_pending
        self._visual_pending = None
        vc = self.cfg.visual_velocity
        lag = t_p - m.t_mid_s
        if lag < -vc.max_interval_s or lag > 2.0 * vc.max_interval_s:
            return None
        a = yaw1 - yaw_scan  # v_scan = Rz(yaw1 - yaw_scan) v1
        c, sn = math.cos(a), math.sin(a)
        R = np.array([[c, -sn], [sn, c]])
        v = R @ m.velocity_m_s[:2]
        C = R @ m.covariance[:2, :2] @ R.T + np.eye(2) * (vc.sigma_floor_m_s ** 2 + (vc.lag_accel_m_s2 * lag) ** 2)
        return v, C, m.t_mid_s

    def _a_up_at(self, s: ImuSample) -> float:
        f = np.asarray(s.linear_acceleration_m_s2, dtype=float)
        if not np.all(np.isfinite(f)):
            return 0.0
        if self._att.n:
            roll, pitch = self._att.at_time(s.t_s)[:2]
        else:
            roll = pitch = 0.0
        # vertical component of R(roll, pitch) f, plus gravity (NED, down), as "up"
        cp = math.cos(pitch)
        f_down = -math.sin(pitch) * f[0] + cp * math.sin(roll) * f[1] + cp * math.cos(roll) * f[2]
        return float(-(f_down + GRAVITY_M_S2))

    def _scan_dt(self, s: ScanSample) -> float:
        dt = getattr(s, "time_increment_s", 0.0)
        return dt if dt > 0 else self.cfg.laser.time_increment_s

    def _scan_ready(self, s: ScanSample) -> bool:
        pc = self.cfg.pipeline
        end = s.t_s + (len(s.ranges_m) - 1) * self._scan_dt(s) - pc.attitude_extrapolation_s
        if pc.require_attitude and self._att.last_t < end:
            return False
        if pc.yaw_source == "gyro" and self._gyro.n and self._gyro.last_t < end:
            return False
        return True

    # ---------------------------------------------------------------------------- scans
    def _on_scan(self, s: ScanSample, out: list) -> None:
        self.counts["scans"] += 1
        raw = getattr(s, "stamp_raw_s", s.t_s)
        n = self.head.beams
        if len(s.ranges_m) != n:
            raise ValueError(f"scan at t={s.t_s}: {len(s.ranges_m)} beams, the configured laser head has {n} "
                             "(laser.beams, laser.mirror_*_beams must match the sensor)")
        pc = self.cfg.pipeline
        dt_beam = self._scan_dt(s)
        t_p = self.odometry.pose_time(s.t_s, dt_beam)
        if pc.require_attitude and not self._att.n:
            self.counts["skipped"] += 1
            out.append(ScanDone(s.t_s, raw, False))
            return
        if self._t_last_scan is not None and t_p > self._t_last_scan:
            dt = t_p - self._t_last_scan
            self._scan_period = dt if self._scan_period is None else 0.9 * self._scan_period + 0.1 * dt
        self._t_last_scan = t_p
        if t_p - self._t_last_matched < 0.75 / pc.max_scan_rate_hz:  # 25 % slack for stamp jitter
            self.counts["skipped"] += 1
            if self._started and pc.odometry_min_rate_hz > 0 and self.ekf.t_s is not None:
                with self._timed("ekf"):  # keep the output at the scan rate: the pose moved on to this scan's time
                    self._emit(self._estimate(t_p, from_scan=False), False, out)
            out.append(ScanDone(s.t_s, raw, False))
            return
        beam_t = s.t_s + dt_beam * np.arange(n)
        with self._timed("projection"):
            if self._att.n:
                roll = self._att.at(beam_t, 0)
                pitch = self._att.at(beam_t, 1)
            else:
                roll = pitch = np.zeros(n)
            yaw_g = self._yaw_prior(beam_t)
            proj = self.odometry.project(s.t_s, s.ranges_m, dt_beam, roll, pitch)
        if not self._started:
            pc0 = self.cfg.pipeline
            if pc0.start_yaw_deg is not None:
                yaw0 = math.radians(pc0.start_yaw_deg)
            else:
                yaw0 = float(wrap_angle(self._att.at_time(t_p)[2])) if self._att.n else 0.0
            n0, e0 = pc0.start_north_m, pc0.start_east_m
            self.odometry.reset((n0, e0, yaw0))
            self.ekf.odom = np.array([n0, e0, yaw0])
            self._started = True
            log.info("odometry frame: the first scan (t=%.3f s) at (%.2f, %.2f) m, yaw %.1f deg from ATTITUDE",
                     t_p, n0, e0, math.degrees(yaw0))
        v_odom = self.ekf.vel.velocity if self.ekf.vel.t_s is not None else np.zeros(2)
        with self._timed("icp"):
            f_sum, f_n, fb_sum = self._f_level
            f_lvl, f_body = (f_sum / f_n, fb_sum / f_n) if f_n else (None, None)
            self._f_level = [np.zeros(2), 0, np.zeros(2)]
            vis = self._visual_for_scan(t_p, float(yaw_g[self.odometry.mid_beam])) if self.visual is not None else None
            step = self.odometry.process(s.t_s, s.ranges_m, dt_beam, roll, pitch, yaw_g, v_odom, proj, f_lvl, f_body, vis)
        if self.visual is not None:
            self._last_proj = (t_p, proj)
        self._t_last_matched = t_p
        self._last_step = step
        self.counts["matched"] += 1
        self.counts["failed"] += 0 if step.ok else 1
        self.counts["keyframes"] = step.keyframes
        with self._timed("altitude"):
            t_down = s.t_s + 0.5 * (self.head.mirror_down - 1) * dt_beam
            self.altitude.predict(t_down, self._a_up)
            self.altitude.update_laser(t_down, proj.down_m, proj.up_m)
            new_events = self.altitude.events[self._n_events:]
            self._n_events = len(self.altitude.events)
        with self._timed("ekf"):
            self.ekf.update_odometry(t_p, step.pose, step.match_cov, step.drift_cov, step.ok,
                                     step.velocity_m_s, step.velocity_cov)
            est = self._estimate(t_p, from_scan=True)
        for ev in new_events:
            out.append(FloorOutput(ev))
            if self.slam is not None:
                self.slam.on_floor(ev)
        if self.slam is not None:
            with self._timed("slam"):
                n_corr = self._apply(self.slam.on_scan(step, est, self.altitude.floor_index))
            if n_corr:
                with self._timed("ekf"):
                    est = self._estimate(t_p, from_scan=True)
        passages = passage_map_of(self.slam, self.cfg.passages) if self.slam is not None and self.altitude.initialised else None
        if passages is not None:  # slab holes from the mirror beams and the track (companion/slam/passage_map.py)
            with self._timed("slam"):
                passages.update_scan(self.head, s.ranges_m, roll, pitch, est.pose_xy_psi, float(self.altitude.x[0]),
                                     self.slam.map.layers, self.cfg.laser.range_min_m, self.cfg.laser.range_max_m)
        self._emit(est, True, out)
        if pc.obstacle_rate_hz > 0 and t_p - self._t_last_obstacle >= 1.0 / pc.obstacle_rate_hz - 1e-4:
            with self._timed("obstacles"):
                d = obstacle_sectors(step.points_xy_m, self._covered, pc.obstacle_sectors, pc.obstacle_max_m, self.cfg.laser.range_min_m)
            self._t_last_obstacle = t_p
            lc = self.cfg.laser
            out.append(ObstacleOutput(t_p, d, 360.0 / pc.obstacle_sectors, 0.0, int(round(lc.range_min_m * 100)),
                                      int(round(pc.obstacle_max_m * 100))))
        out.append(ScanDone(s.t_s, raw, True, step))

    def _yaw_prior(self, times: np.ndarray) -> np.ndarray:
        pc = self.cfg.pipeline
        if pc.yaw_source == "gyro" and self._gyro.n >= 2:
            return self._gyro.at(times, 0, extrapolate=True)
        if self._att.n >= 2:
            return self._att.at(times, 2, extrapolate=True)
        return np.zeros(len(times))

    def _apply(self, corrections: list[Correction] | None) -> int:
        n = 0
        for c in corrections or []:
            if isinstance(c, FrameCorrection):
                self.ekf.shift_frame(c.transform_xy_psi)
                n += 1
            elif self.ekf.correct(c.t_s, c.pose, c.covariance):
                n += 1
        self.counts["corrections"] += n
        return n

    # ---------------------------------------------------------------------------- outputs
    def _estimate(self, t_s: float, from_scan: bool) -> PoseEstimate:
        if self._att.n:
            roll, pitch = (float(x) for x in self._att.at_time(t_s)[:2])
        else:
            roll = pitch = 0.0
        a = self.altitude.state()
        dt_alt = t_s - a.t_s
        z = a.z_m + a.vz_m_s * dt_alt
        dyaw = 0.0
        if not from_scan and self.ekf.t_s is not None:
            y = self._yaw_prior(np.array([self.ekf.t_s, t_s]))
            dyaw = float(y[1] - y[0]) - self.odometry.gyro_bias * (t_s - self.ekf.t_s)
        quality = None
        st = self._last_step
        if st is not None and not self.ekf.lost(t_s):
            quality = int(np.clip(round(100 * st.overlap), 1, 100)) if st.ok else 1
        return self.ekf.estimate(t_s, roll, pitch, z, a.vz_m_s, a.z_sigma_m, self._last_rates,
                                 self.altitude.floor_index, quality, dyaw,
                                 vz_sigma_m_s=math.sqrt(max(float(self.altitude.P[1, 1]), 0.0)))

    def _emit(self, est: PoseEstimate, from_scan: bool, out: list, between_scans: bool = False) -> None:
        if est.t_s <= self._t_last_out:
            return
        self._t_last_out = est.t_s
        out.append(OdometryOutput(est, from_scan, between_scans))

    def _maybe_extrapolate(self, t_s: float, out: list) -> None:
        """Between scans, at attitude times, when the laser itself is slower than
        ``odometry_min_rate_hz`` (a skipped scan already gets its own extrapolated output), and
        never at or past the next scan's pose time (its output must come out in time order)."""
        hz = self.cfg.pipeline.odometry_min_rate_hz
        period = self._scan_period
        if (hz <= 0 or not self._started or self.pending_scans or self.ekf.t_s is None or period is None
                or period <= 1.0 / hz or self._t_last_scan is None):
            return
        if t_s - self._t_last_out >= 0.75 / hz and t_s < self._t_last_scan + period - 1e-3 and t_s - self.ekf.t_s < 1.0:
            with self._timed("ekf"):
                self._emit(self._estimate(t_s, from_scan=False), False, out, between_scans=True)

    def _maybe_status(self, t_s: float, out: list) -> None:
        hz = self.cfg.pipeline.status_rate_hz
        if hz <= 0:
            return
        if self._t_last_status is None:
            self._t_last_status = t_s
            return
        if t_s - self._t_last_status < 1.0 / hz:
            return
        self._t_last_status = t_s
        out.append(StatusOutput(t_s, self.status(t_s)))

    def _inertial_health(self) -> dict:
        """The laser odometry's inertial velocity filter (issue #7: its biases and drag, to tell a
        flight's along-corridor drift from the recordings)."""
        kf = self.odometry.inertial
        return {"velocity_m_s": kf.x[2:4], "accel_bias_m_s2": kf.x[4:6], "drag_bias_m_s2": kf.x[6:8],
                "drag_c_1_s": float(kf.x[8]), "drag_significant": bool(kf.drag_significant),
                "drag_velocity_updates": int(kf.drag_velocity_updates), "observed_directions": int(kf.observed_directions),
                "visual_velocity_updates": int(kf.velocity_updates), "visual_velocity_rejected": int(kf.velocity_rejected),
                "visual": dict(self.visual.counts) if self.visual is not None else None}

    def status(self, t_s: float) -> dict:
        """Floor, health and per-module CPU time (s) and share of one core over the data so far."""
        a = self.altitude.state()
        span = max(t_s - (self._t_first if self._t_first is not None else t_s), 1e-9)
        st = self._last_step
        return {
            "t_s": t_s,
            "floor": a.floor_index,
            "floor_elevation_m": a.floor_elevation_m,
            "altitude_source": a.source,
            "lower_setpoint": bool(self.altitude.lower_setpoint),
            "health": {
                "odometry_ok": bool(st.ok) if st is not None else False,
                "lost": bool(self.ekf.lost(t_s)),
                "overlap": float(st.overlap) if st is not None else 0.0,
                "icp_pairs": int(st.icp.pairs) if st is not None and st.icp is not None else 0,
                "degenerate": bool(st.icp.degenerate) if st is not None and st.icp is not None else False,
                "gyro_bias_rad_s": float(self.odometry.gyro_bias),
                "reset_counter": int(self.ekf.reset_counter),
                "deferred_altitude": int(self.altitude.deferred),
                "inertial": self._inertial_health(),
            },
            "counts": dict(self.counts),
            **({"loop_closure": _closure_counters(self.slam)} if hasattr(self.slam, "closures") else {}),
            "modules": {m: {"cpu_s": self.cpu_s[m], "share": self.cpu_s[m] / span} for m in MODULES},
            "cpu_share_total": sum(self.cpu_s.values()) / span,
        }
