"""Keyframe scans rasterised once and summed into local maps (loop-closure verification, paper Sect. III-C).

Verifying a loop-closure candidate matches the new keyframe's scan against a local map of the old
keyframe's neighbours (:meth:`companion.slam.loop_closure.LoopClosureVerifier.local_map`). Ray
tracing ~20 scans of 30 m beams into a fresh :class:`~companion.slam.occupancy_grid.OccupancyGrid`
per candidate cost most of a verification, and the same keyframes are the neighbours of many
candidates. Here each keyframe's scan is ray-traced ONCE at its pose into its own grid (the same
inverse sensor model: each cell at most once per scan, hits winning over misses), kept as the
global cells it hit and crossed, and a local map is the sum of those contributions over the cells
of the requested box, added scan by scan in the same order and float32 as ``integrate_scan`` (so
the same log-odds; cell indices agree except for points within rounding of a cell boundary). A
keyframe whose pose changed (a closure moved it) is ray-traced again when next needed; the cache
holds at most ``max_keyframes`` (least recently used dropped).

Pure numpy.
"""

from __future__ import annotations

import math
from collections import OrderedDict
from dataclasses import dataclass

import numpy as np

from companion.slam.occupancy_grid import OccupancyGrid


@dataclass
class ScanRaster:
    """One scan's cells in global cell indices (col = floor(x / res), row = floor(y / res), as a
    chunk-aligned grid): rows and cols of the crossed (miss) and end-point (hit) cells, and the
    pose it was traced at."""

    pose_xy_theta: np.ndarray
    reach_m: float
    miss_rc: np.ndarray  # (M, 2) int32
    hit_rc: np.ndarray  # (H, 2) int32


class ScanRasterCache:
    """Rasterised keyframe scans keyed by keyframe id (see the module docstring). ``resolution_m``,
    ``p_hit``, ``p_miss``: the grid's inverse sensor model; ``pose_tol_m``: a keyframe whose
    farthest point moved less than this (translation + reach x heading change) is reused."""

    def __init__(self, resolution_m: float = 0.05, p_hit: float = 0.7, p_miss: float = 0.4, max_keyframes: int = 200,
                 pose_tol_m: float = 1e-6) -> None:
        if max_keyframes < 1:
            raise ValueError(f"max_keyframes must be >= 1, got {max_keyframes}")
        self._grid_args = (float(resolution_m), float(p_hit), float(p_miss))
        self.resolution_m = float(resolution_m)
        g = OccupancyGrid(*self._grid_args)
        self.l_hit, self.l_miss = np.float32(g.l_hit), np.float32(g.l_miss)
        self.max_keyframes = int(max_keyframes)
        self.pose_tol_m = float(pose_tol_m)
        self._items: OrderedDict[int, ScanRaster] = OrderedDict()
        self.traced = 0
        self.reused = 0

    def _trace(self, pose: np.ndarray, pts: np.ndarray) -> ScanRaster:
        g = OccupancyGrid(*self._grid_args)
        g.integrate_scan(pose, pts)
        off = np.round(g.origin_xy_m / self.resolution_m).astype(np.int64)  # chunk-aligned: whole cells
        lo = g.log_odds
        hit = np.argwhere(lo == self.l_hit)
        miss = np.argwhere(lo == self.l_miss)
        shift = np.array([off[1], off[0]])
        reach = float(np.max(np.hypot(pts[:, 0], pts[:, 1]))) if len(pts) else 0.0
        return ScanRaster(np.asarray(pose, float).copy(), reach, (miss + shift).astype(np.int32), (hit + shift).astype(np.int32))

    def get(self, kf_id: int, pose_xy_theta: np.ndarray, points_xy_m: np.ndarray) -> ScanRaster:
        """The raster of keyframe ``kf_id``'s scan at ``pose_xy_theta`` (traced now if not cached
        at that pose)."""
        r = self._items.get(kf_id)
        pose = np.asarray(pose_xy_theta, float)
        if r is not None:
            d = pose - r.pose_xy_theta
            dth = abs(math.remainder(float(d[2]), 2 * math.pi))
            if math.hypot(d[0], d[1]) + r.reach_m * dth <= self.pose_tol_m:
                self._items.move_to_end(kf_id)
                self.reused += 1
                return r
        r = self._trace(pose, np.asarray(points_xy_m, float).reshape(-1, 2))
        self.traced += 1
        self._items[kf_id] = r
        self._items.move_to_end(kf_id)
        while len(self._items) > self.max_keyframes:
            self._items.popitem(last=False)
        return r

    def crop(self, rasters: list[ScanRaster], xy_min_m: np.ndarray, xy_max_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Log-odds (float32, rows x cols) of the cells covering the box, summed over ``rasters``
        in order (misses then hits of each, as ``integrate_scan``), and the crop's origin (m)."""
        res = self.resolution_m
        c0, r0 = np.floor(np.asarray(xy_min_m, float) / res).astype(np.int64)
        c1, r1 = np.floor(np.asarray(xy_max_m, float) / res).astype(np.int64) + 1
        out = np.zeros((int(r1 - r0), int(c1 - c0)), dtype=np.float32)
        flat = out.reshape(-1)
        w = out.shape[1]
        for r in rasters:
            for rc, val in ((r.miss_rc, self.l_miss), (r.hit_rc, self.l_hit)):
                if not len(rc):
                    continue
                rr, cc = rc[:, 0] - r0, rc[:, 1] - c0
                ok = (rr >= 0) & (rr < out.shape[0]) & (cc >= 0) & (cc < w)
                flat[rr[ok] * w + cc[ok]] += val  # each cell at most once per scan: no repeated index
        return out, np.array([c0 * res, r0 * res], dtype=float)
