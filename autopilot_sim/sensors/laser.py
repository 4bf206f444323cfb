"""Simulated scanning laser (Hokuyo UTM-30LX class) with mirror-deflected beams (paper Sect. II).

Frames and conventions
- ROS ``sensor_msgs/LaserScan``: beam ``i`` has angle ``a_i = angle_min + i * angle_increment``,
  counter-clockwise about the laser's up axis, 0 forward. With the laser mounted level at the body
  origin, a beam at angle ``a`` points ``(cos a, -sin a, 0)`` in the body frame FRD (``a > 0``
  to the left). ``mount_rpy_deg`` rotates the laser relative to the body; ``offset_frd_m``
  places its centre.
- Mirrors: the first ``mirror_down_beams`` beams (from angle_min, behind-right) are deflected
  straight down and the last ``mirror_up_beams`` (to angle_max, behind-left) straight up. A
  45-degree mirror maps the horizontal scan plane onto the vertical plane through the mirror's
  hinge line, so a set of M beams centred on angle ``a_c`` becomes a fan in the vertical plane
  spanned by the vertical and ``h = (-sin a_c, -cos a_c, 0)`` (FRD, the direction of increasing
  scan angle at a_c): beam ``k`` (0..M-1, in scan order) points
  ``cos(e_k) * v + sin(e_k) * h`` with ``v = (0, 0, +1)`` (down) or ``(0, 0, -1)`` (up) and
  ``e_k = (k - (M - 1) / 2) * angle_increment``; the fan is centred on the vertical and its
  beams are one beam spacing apart. The deflected beams leave the mirror, ``mirror_distance_m``
  from the laser centre along ``a_c``; the reported range is the whole optical path
  (laser-to-mirror distance included), as a real laser reports it.
- Sweep: beam i is measured at ``stamp + i * time_increment`` with ``time_increment =
  1 / (rate_hz * steps_per_revolution)`` (UTM-30LX: 25 ms / 1440), from the pose at that time,
  so a moving, turning vehicle skews its scan as a real one does.
- Invalid readings follow REP 117: no return (nothing within range_max, or a random dropout)
  is ``+inf``; a return closer than range_min is ``-inf``.
- Noise: Gaussian, std ``noise_sigma_near_m`` below ``noise_switch_range_m`` and
  ``noise_sigma_far_m`` at and beyond it.
- Faults (failure injection, ``faults``): scheduled windows in which a group of beams returns
  nothing (``+inf``), e.g. the down mirror; see ``sensors/laser_faults.py``. They draw no random
  numbers, so a run with faults has the same noise as one without.
"""

from __future__ import annotations

import logging
import math
from typing import Callable, Protocol

import numpy as np

from autopilot_sim.sensors.config import LaserConfig
from autopilot_sim.sensors.laser_faults import LaserFaults
from floorhop.scan import LaserScanData  # noqa: F401  (re-exported: the scan type the simulator publishes)
from floorhop.laser_head import LaserHead

log = logging.getLogger(__name__)

# Relative reflectivity by RayHits.surface code (0 none, 1 wall, 2 floor, 3 ceiling, 4 obstacle).
_REFLECTIVITY = np.array([0.0, 0.7, 0.5, 0.6, 0.8])


class RayCaster(Protocol):
    """What the sensors need from the world: ``autopilot_sim.world.raycast.Raycaster``."""

    def cast(self, origins_ned, dirs_ned, max_range_m: float): ...


PoseAt = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray]]


def laser_head(cfg: LaserConfig) -> LaserHead:
    """The physical head described by ``cfg`` (shared with the companion's scan preprocessing)."""
    return LaserHead(
        beams=cfg.beams, angle_min_rad=math.radians(cfg.angle_min_deg), angle_increment_rad=math.radians(cfg.angle_increment_deg),
        mirror_down=cfg.mirror_down_beams, mirror_up=cfg.mirror_up_beams, mirror_distance_m=cfg.mirror_distance_m,
        offset_frd_m=tuple(cfg.offset_frd_m), mount_rpy_rad=tuple(math.radians(x) for x in cfg.mount_rpy_deg),
    )


def beam_geometry_frd(cfg: LaserConfig) -> tuple[np.ndarray, np.ndarray]:
    """Per-beam unit directions (N, 3) and ray origins (N, 3) in the body frame FRD (m), for a
    laser mounted as ``cfg`` says; mirror beams start at their mirror (see module docstring)."""
    return laser_head(cfg).geometry_frd()


class Laser:
    """Scanning laser: ``scan(t_start_s, pose_at)`` returns one swept scan (one ``cast`` call)."""

    def __init__(self, cfg: LaserConfig, caster: RayCaster, rng: np.random.Generator):
        self.cfg = cfg
        self.caster = caster
        self._rng = rng
        self.period_s = 1.0 / cfg.rate_hz
        self.time_increment_s = self.period_s / cfg.steps_per_revolution
        self.head = laser_head(cfg)
        self.dirs_frd, self.origins_frd = self.head.geometry_frd()
        self._path_offset_m = np.zeros(cfg.beams)
        self._path_offset_m[self.head.down_slice] = cfg.mirror_distance_m
        self._path_offset_m[self.head.up_slice] = cfg.mirror_distance_m
        self._beam_dt_s = self.time_increment_s * np.arange(cfg.beams)
        inc = math.radians(cfg.angle_increment_deg)
        self._angle_min = math.radians(cfg.angle_min_deg)
        self._angle_max = self._angle_min + inc * (cfg.beams - 1)
        self._inc = inc
        self.faults = LaserFaults(self.head, cfg.faults)

    def beam_times_s(self, t_start_s: float) -> np.ndarray:
        """Measurement time (s) of every beam of the scan starting at t_start_s."""
        return t_start_s + self._beam_dt_s

    def scan(self, t_start_s: float, pose_at: PoseAt) -> LaserScanData:
        """Sweep one scan starting at t_start_s (s). ``pose_at(times_s (N,))`` returns the true
        body positions (N, 3, NED, m) and attitudes R_world_body (N, 3, 3) at those times."""
        cfg, n = self.cfg, self.cfg.beams
        times = self.beam_times_s(t_start_s)
        pos, R = pose_at(times)
        pos, R = np.asarray(pos, dtype=float), np.asarray(R, dtype=float)
        if pos.shape != (n, 3) or R.shape != (n, 3, 3):
            raise ValueError(f"Laser.scan: pose_at must return ({n}, 3) positions and ({n}, 3, 3) rotations, got {pos.shape} and {R.shape}")
        origins = pos + np.einsum("nij,nj->ni", R, self.origins_frd)
        dirs = np.einsum("nij,nj->ni", R, self.dirs_frd)
        hits = self.caster.cast(origins, dirs, cfg.range_max_m + 0.5)
        true_r = np.asarray(hits.range_m, dtype=float) + self._path_offset_m
        ranges = self._measure(true_r)
        if self.faults:
            ranges[self.faults.lost(times)] = np.inf  # no return (REP 117), as a failed mirror/laser reports
        intensities = None
        if cfg.intensities:
            surf = np.asarray(hits.surface, dtype=np.int64)
            inten = _REFLECTIVITY[surf] * 1.0e4 / (1.0 + np.where(np.isfinite(ranges), np.abs(ranges), 0.0) / 10.0)
            intensities = np.where(np.isfinite(ranges), inten, 0.0).astype(np.float32)
        return LaserScanData(
            stamp_s=float(t_start_s), angle_min=self._angle_min, angle_max=self._angle_max,
            angle_increment=self._inc, time_increment=self.time_increment_s, scan_time=self.period_s,
            range_min=cfg.range_min_m, range_max=cfg.range_max_m, ranges=ranges, intensities=intensities,
        )

    def _measure(self, true_r: np.ndarray) -> np.ndarray:
        """True ranges (m, inf = no hit) to reported float32 ranges: noise, dropouts, REP 117 codes."""
        cfg = self.cfg
        n = true_r.shape[0]
        noise = self._rng.standard_normal(n)
        drop = self._rng.random(n) < cfg.dropout_prob
        sigma = np.where(true_r < cfg.noise_switch_range_m, cfg.noise_sigma_near_m, cfg.noise_sigma_far_m)
        with np.errstate(invalid="ignore"):
            r = true_r + sigma * noise
        r[(r > cfg.range_max_m) | drop | ~np.isfinite(true_r)] = np.inf
        r[r < cfg.range_min_m] = -np.inf
        return r.astype(np.float32)
