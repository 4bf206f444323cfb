"""Passages between floors learnt from the companion's own sensors (paper Sect. II-E: the
stairwell and atrium holes are the only ways from one floor's map to another's).

A floor's slab is *open* at a plan cell when something the vehicle measured went through the
plane of that floor's surface (its elevation, up from the take-off floor) there:

- a **down-mirror beam** that starts above the plane and ends more than ``through_m`` below it
  (it saw a surface a storey down, or the stairs, through the hole): open where the beam
  crosses the plane. A down beam ending within ``tolerance_m`` of the plane hit the floor's own
  surface: *closed* there (the slab is present);
- an **up-mirror beam** that starts more than ``through_m`` below the plane and ends above it
  (from the floor below, it saw a ceiling a storey higher): open where it crosses. An up beam
  ending between ``through_m`` below the plane and the plane hit the slab's underside: closed;
- the **vehicle itself**: where its centre (the pose estimate and the altitude filter's height)
  crossed the plane, the disc of ``vehicle_radius_m`` around it is open (it flew through), and
  the cells within ``centre_radius_m`` are a *proven passage centre*: the vehicle's centre may
  cross there again without further margin from the hole's edge.

A cell is part of a floor's hole when it has at least ``min_open_hits`` open beams and more open
than ``closed_weight`` times its closed beams (a stray long range over a slab is outvoted by the
many beams that saw the slab there); the hole mask is closed morphologically over ``fill_m``
(the gaps between the beams of the narrow mirror fans) and components of fewer than
``min_cells`` cells are dropped. The beams that went through a slab and landed within
``tolerance_m`` of a lower floor mark that floor's *foot* cells (the area under a passage).

Beam evidence is kept per map layer id (the layer elevations known when it was measured: a
layer opened later gets only what is measured from then on; no closed counts are kept for the
lowest floor, which has no passage to vote on); the pipeline hands over every
``every_n_scans``-th scan (:meth:`PassageMap.update_scan`). The vehicle's track is kept as is
and crossed with the layers' *current* elevations at :meth:`PassageMap.snapshot`, so a floor
whose elevation is refined later (a provisional slab underside fixed once its surface is seen)
still gets the crossing.

Frames: the level frame of the beams (x forward, y right, z down, m, from the body origin), the
map frame (north, east) of the SLAM grids, heights up from the take-off floor. Grids as the SLAM
grids: rows along east, columns along north, cell (row, col) centred at
``origin_xy_m + ((col, row) + 0.5) * resolution_m``. Pure numpy/OpenCV.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import cv2
import numpy as np

from floorhop.config import Section, param
from floorhop.laser_head import LaserHead

log = logging.getLogger(__name__)

_CHUNK = 32  # cells: the evidence grids grow by whole chunks
OPEN, CLOSED, FOOT = 0, 1, 2


class PassageConfig(Section):
    """Passage (slab hole) detection from the mirror beams and the vehicle's own track."""

    resolution_m: float = param(0.05, "cell size of the passage grids", "m", ge=0.01, le=1.0)
    every_n_scans: int = param(2, "use every n-th scan of the pipeline (40 Hz laser: 20 Hz, a fan every 5 cm at 1 m/s)", "", ge=1, le=100)
    tolerance_m: float = param(0.15, "a beam ending this close to a floor's elevation hit that floor's surface", "m", ge=0.01, le=1.0)
    through_m: float = param(0.6, "a beam must reach this far past a floor's plane to have gone through its slab (more than any slab is thick)", "m", ge=0.05, le=5.0)
    min_open_hits: int = param(2, "open beams a cell needs to be part of a hole", "", ge=1)
    closed_weight: float = param(1.0, "a cell is a hole only with more open beams than this times its closed beams", "", ge=0.0)
    fill_m: float = param(0.1, "morphological closing radius of the hole mask (the gaps between the beams of the mirror fans)", "m", ge=0.0, le=2.0)
    min_cells: int = param(4, "hole components with fewer cells are dropped (stray beams)", "", ge=1)
    vehicle_radius_m: float = param(0.35, "where the vehicle's centre crossed a floor's plane, the slab is open this far around (its body went through)", "m", ge=0.0, le=2.0)
    centre_radius_m: float = param(0.1, "and its centre may cross again within this of where it did", "m", ge=0.0, le=1.0)
    track_step_m: float = param(0.05, "the vehicle's track keeps a point every this much of motion", "m", ge=0.005, le=1.0)
    track_max_gap_m: float = param(0.5, "consecutive track points farther apart than this are a jump (a reset, a relocalisation), not a crossing", "m", ge=0.01)
    max_track_points: int = param(200_000, "the track keeps at most this many points (the oldest dropped)", "", ge=100)


@dataclass
class MirrorSegments:
    """Valid mirror beams of one scan in the level frame (x fwd, y right, z down; m from the body
    origin): where each leaves its mirror, where it ends, and whether it points down."""

    start_level_m: np.ndarray  # (M, 3)
    end_level_m: np.ndarray  # (M, 3)
    down: np.ndarray  # (M,) bool


class MirrorBeams:
    """The mirror beams of a laser head: ``segments(ranges, roll, pitch) -> MirrorSegments``
    (as :class:`companion.estimation.scan_projection.ScanProjector` projects them)."""

    def __init__(self, head: LaserHead, range_min_m: float = 0.1, range_max_m: float = 30.0):
        dirs, origins = head.geometry_frd()
        idx = np.r_[np.arange(head.beams)[head.down_slice], np.arange(head.beams)[head.up_slice]]
        self.idx = idx
        self.dirs, self.origins = dirs[idx], origins[idx]
        self.down = np.r_[np.ones(head.mirror_down, bool), np.zeros(head.mirror_up, bool)]
        # a mirror beam's reported range includes the laser-to-mirror path; its ray starts at the mirror
        self.offset_m = head.mirror_distance_m
        self.beams = head.beams
        self.range_min_m, self.range_max_m = float(range_min_m), float(range_max_m)

    def segments(self, ranges_m: np.ndarray, roll_rad, pitch_rad) -> MirrorSegments:
        """``ranges_m`` (beams,) as published (inf/NaN invalid); roll/pitch scalars or per beam."""
        r = np.asarray(ranges_m, float)
        if r.shape != (self.beams,):
            raise ValueError(f"scan has {r.shape} ranges, the laser head has {self.beams} beams")
        rr = r[self.idx]
        ok = np.isfinite(rr) & (rr >= self.range_min_m) & (rr < self.range_max_m)
        roll = np.broadcast_to(np.asarray(roll_rad, float), (self.beams,))[self.idx][ok]
        pitch = np.broadcast_to(np.asarray(pitch_rad, float), (self.beams,))[self.idx][ok]
        cr, sr, cp, sp = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch)

        def tilt(p):  # Ry(pitch) Rx(roll) p, per beam
            x, y, z = p[:, 0], p[:, 1], p[:, 2]
            return np.stack([cp * x + sp * (sr * y + cr * z), cr * y - sr * z, -sp * x + cp * (sr * y + cr * z)], axis=1)

        start = self.origins[ok]  # the mirror (the laser centre when mirror_distance_m is 0)
        end = start + (rr[ok] - self.offset_m)[:, None] * self.dirs[ok]
        return MirrorSegments(tilt(start), tilt(end), self.down[ok].copy())


@dataclass
class PassageLayer:
    """One floor's learnt passage on its own grid (rows east, columns north): ``hole`` (the slab
    is open), ``centres`` (the vehicle's centre crossed the floor's plane there), ``foot`` (this
    floor's area under a hole above)."""

    layer_id: int
    origin_xy_m: np.ndarray
    resolution_m: float
    hole: np.ndarray
    centres: np.ndarray
    foot: np.ndarray

    def at(self, mask: np.ndarray, xy_m: np.ndarray) -> np.ndarray:
        """Values of one of the masks at points (N, 2) (north, east); False outside the grid."""
        c = np.floor((np.atleast_2d(xy_m) - self.origin_xy_m) / self.resolution_m).astype(np.int64)
        rows, cols = mask.shape
        ok = (c[:, 0] >= 0) & (c[:, 0] < cols) & (c[:, 1] >= 0) & (c[:, 1] < rows)
        out = np.zeros(len(c), bool)
        out[ok] = mask[c[ok, 1], c[ok, 0]]
        return out


class _Counts:
    """Growing per-cell counts (channels OPEN, CLOSED, FOOT), origin on multiples of the cell."""

    def __init__(self, res: float):
        self.res = res
        self.origin = np.zeros(2)
        self.n = np.zeros((3, 0, 0), np.int32)

    def add(self, channel: int, xy: np.ndarray) -> None:
        if len(xy) == 0:
            return
        self._ensure(xy.min(axis=0), xy.max(axis=0))
        c = np.floor((xy - self.origin) / self.res).astype(np.int64)
        np.add.at(self.n[channel], (c[:, 1], c[:, 0]), 1)

    def _ensure(self, lo: np.ndarray, hi: np.ndarray) -> None:
        res = self.res
        if self.n.shape[1]:
            cur_lo, cur_hi = self.origin, self.origin + np.array(self.n.shape[:0:-1]) * res
            if np.all(lo >= cur_lo) and np.all(hi < cur_hi):
                return
            lo, hi = np.minimum(lo, cur_lo), np.maximum(hi, cur_hi - res)
        new_lo = (np.floor(lo / res / _CHUNK) * _CHUNK) * res
        new_hi = (np.floor(hi / res / _CHUNK) + 1) * _CHUNK * res
        cols, rows = (int(round(v)) for v in (new_hi - new_lo) / res)
        n = np.zeros((3, rows, cols), np.int32)
        if self.n.shape[1]:
            c0, r0 = (int(round(v)) for v in (self.origin - new_lo) / res)
            n[:, r0:r0 + self.n.shape[1], c0:c0 + self.n.shape[2]] = self.n
        self.n, self.origin = n, new_lo


class PassageMap:
    """Passage evidence per map layer; see the module docstring. ``update(...)`` per scan,
    ``snapshot(floors)`` for the planner."""

    def __init__(self, cfg: PassageConfig | None = None):
        self.cfg = cfg or PassageConfig()
        self.counts: dict[int, _Counts] = {}
        self.track = np.empty((1024, 3))  # north, east, up (m)
        self.n_track = 0
        self.beams_used = {"open": 0, "closed": 0, "foot": 0}
        self._mirrors: tuple[int, MirrorBeams] | None = None
        self._scans = 0

    # ------------------------------------------------------------------ evidence
    def update(self, beams: MirrorSegments, pose_xy_psi: np.ndarray, z_m: float,
               floors: Sequence[tuple[int, float]]) -> dict:
        """One scan's mirror beams with the vehicle's map pose (north, east, yaw rad) and height
        (m up), against ``floors`` ``[(layer_id, elevation_m), ...]``. Returns the beams counted
        per kind in this update."""
        cfg = self.cfg
        pose = np.asarray(pose_xy_psi, float)
        if not (np.all(np.isfinite(pose)) and math.isfinite(z_m)):
            raise ValueError(f"passage update needs a finite pose and height, got {pose}, {z_m}")
        self._track(np.array([pose[0], pose[1], float(z_m)]))
        got = {"open": 0, "closed": 0, "foot": 0}
        if len(beams.down) == 0 or not floors:
            return got
        c, s = math.cos(pose[2]), math.sin(pose[2])
        rot = np.array([[c, s], [-s, c]])

        def world(p):
            return p[:, :2] @ rot + pose[:2], float(z_m) - p[:, 2]

        xy0, z0 = world(np.asarray(beams.start_level_m, float))
        xy1, z1 = world(np.asarray(beams.end_level_m, float))
        down = np.asarray(beams.down, bool)
        tol, thr = cfg.tolerance_m, cfg.through_m
        lowest = min(e for _, e in floors)
        for lid, e in floors:
            opened = np.where(down, (z0 > e + tol) & (z1 < e - thr), (z0 < e - thr) & (z1 > e + tol))
            any_open = bool(opened.any())
            if e - lowest >= thr:  # only a floor above another can have a passage: the slab is closed elsewhere
                closed = np.where(down, (z0 > e + tol) & (np.abs(z1 - e) <= tol), (z0 < e - thr) & (z1 >= e - thr) & (z1 <= e + tol))
            else:  # (the lowest floor's slab is evidence of nothing yet: no counts kept for it)
                closed = np.zeros_like(opened)
            if not (any_open or closed.any()):
                continue
            grid = self.counts.setdefault(int(lid), _Counts(cfg.resolution_m))
            if any_open:
                f = ((z0[opened] - e) / (z0[opened] - z1[opened]))[:, None]
                grid.add(OPEN, xy0[opened] + f * (xy1[opened] - xy0[opened]))
                got["open"] += int(opened.sum())
                landed = opened & down
                for lid2, e2 in floors:  # the foot: through this slab onto a lower floor
                    on = landed & (np.abs(z1 - e2) <= tol) & (e2 < e - thr)
                    if on.any():
                        self.counts.setdefault(int(lid2), _Counts(cfg.resolution_m)).add(FOOT, xy1[on])
                        got["foot"] += int(on.sum())
            if closed.any():
                grid.add(CLOSED, xy1[closed])
                got["closed"] += int(closed.sum())
        for k in got:
            self.beams_used[k] += got[k]
        return got

    def update_scan(self, head: LaserHead, ranges_m: np.ndarray, roll_rad, pitch_rad, pose_xy_psi: np.ndarray,
                    z_m: float, layers: Iterable, range_min_m: float = 0.1, range_max_m: float = 30.0) -> dict:
        """:meth:`update` from a raw scan (the pipeline's hook; every ``every_n_scans``-th call):
        the mirror beams of ``head`` at the scan's per-beam roll and pitch, the floors of the map
        ``layers`` (``.id``, ``.elevation_m``)."""
        self._scans += 1
        if (self._scans - 1) % self.cfg.every_n_scans:
            return {"open": 0, "closed": 0, "foot": 0}
        if self._mirrors is None or self._mirrors[0] != id(head):
            self._mirrors = (id(head), MirrorBeams(head, range_min_m, range_max_m))
        segs = self._mirrors[1].segments(ranges_m, roll_rad, pitch_rad)
        return self.update(segs, pose_xy_psi, z_m, [(int(l.id), float(l.elevation_m)) for l in layers])

    def _track(self, p: np.ndarray) -> None:
        n = self.n_track
        if n and np.linalg.norm(p - self.track[n - 1]) < self.cfg.track_step_m:
            return
        if n == len(self.track):
            if n >= self.cfg.max_track_points:
                keep = n // 2
                self.track[:keep] = self.track[n - keep:n]
                self.n_track = n = keep
            else:
                self.track = np.concatenate([self.track, np.empty_like(self.track)])
        self.track[n] = p
        self.n_track = n + 1

    # ------------------------------------------------------------------ queries
    def crossings(self, elevation_m: float) -> np.ndarray:
        """(K, 2) plan points (north, east) where the vehicle's centre crossed ``elevation_m``."""
        t = self.track[: self.n_track]
        if len(t) < 2:
            return np.zeros((0, 2))
        d = t[:, 2] - elevation_m
        near = np.linalg.norm(np.diff(t, axis=0), axis=1) <= self.cfg.track_max_gap_m
        i = np.flatnonzero(((d[:-1] * d[1:] < 0) | ((d[1:] == 0) & (d[:-1] != 0))) & near)
        f = (d[i] / (d[i] - d[i + 1]))[:, None]
        return t[i, :2] + f * (t[i + 1, :2] - t[i, :2])

    def snapshot(self, floors: Sequence[tuple[int, float]]) -> dict[int, PassageLayer]:
        """The learnt passage of every floor that has a floor below it (``floors``:
        ``[(layer_id, elevation_m), ...]``, current elevations), by layer id; floors with nothing
        learnt are left out."""
        out = {}
        elev = [e for _, e in floors]
        for lid, e in floors:
            if not any(e2 < e - self.cfg.through_m for e2 in elev):
                continue
            p = self.layer(int(lid), float(e))
            if p is not None:
                out[int(lid)] = p
        return out

    def layer(self, layer_id: int, elevation_m: float) -> PassageLayer | None:
        """The passage of one floor (its current elevation); None when nothing was learnt."""
        cfg = self.cfg
        res = cfg.resolution_m
        grid = self.counts.get(layer_id)
        cross = self.crossings(elevation_m)
        if (grid is None or not grid.n[OPEN].any() and not grid.n[FOOT].any()) and len(cross) == 0:
            return None
        # extent: the evidence grid and the discs around the crossings
        pad = cfg.vehicle_radius_m + cfg.fill_m + 2 * res
        los, his = [], []
        if grid is not None and grid.n.shape[1]:
            los.append(grid.origin)
            his.append(grid.origin + np.array(grid.n.shape[:0:-1]) * res)
        if len(cross):
            los.append(cross.min(axis=0) - pad)
            his.append(cross.max(axis=0) + pad)
        lo = np.floor(np.min(los, axis=0) / res) * res
        hi = np.ceil(np.max(his, axis=0) / res) * res
        cols, rows = (int(round(v)) for v in (hi - lo) / res)
        counts = np.zeros((3, rows, cols), np.int32)
        if grid is not None and grid.n.shape[1]:
            c0, r0 = (int(round(v)) for v in (grid.origin - lo) / res)
            counts[:, r0:r0 + grid.n.shape[1], c0:c0 + grid.n.shape[2]] = grid.n
        op, cl, ft = counts
        hole = (op >= cfg.min_open_hits) & (op > cfg.closed_weight * cl)
        hole = _clean(hole, cfg.fill_m / res, cfg.min_cells)
        foot = _clean(ft >= cfg.min_open_hits, cfg.fill_m / res, cfg.min_cells)
        centres = np.zeros((rows, cols), bool)
        if len(cross):
            centre_xy = lo + (np.stack(np.meshgrid(np.arange(cols), np.arange(rows)), axis=-1) + 0.5) * res
            d2 = np.full((rows, cols), np.inf)
            for q in cross:  # few: one or two per climb
                d2 = np.minimum(d2, ((centre_xy - q) ** 2).sum(axis=-1))
            hole |= d2 <= cfg.vehicle_radius_m ** 2
            centres = d2 <= max(cfg.centre_radius_m, 0.5 * res) ** 2
        return PassageLayer(layer_id, lo, res, hole, centres, foot)


def _clean(mask: np.ndarray, radius_cells: float, min_cells: int) -> np.ndarray:
    """Morphological closing with a disc of ``radius_cells``, then small components dropped."""
    if not mask.any():
        return mask
    m = mask.astype(np.uint8)
    r = int(round(radius_cells))
    if r > 0:
        k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
        m = cv2.morphologyEx(cv2.copyMakeBorder(m, r, r, r, r, cv2.BORDER_CONSTANT, value=0), cv2.MORPH_CLOSE, k)[r:-r, r:-r]
    n, lab, stats, _ = cv2.connectedComponentsWithStats(m, connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= min_cells
    return keep[lab]


def passage_map_of(slam, cfg: PassageConfig | None = None) -> PassageMap | None:
    """The :class:`PassageMap` of a SLAM hook's multi-layer map (``slam.map``), created and
    attached as ``slam.map.passages`` on first use; None for a hook without a map or one that
    only localises (a loaded map: nothing is learnt)."""
    mlmap = getattr(slam, "map", None)
    if mlmap is None or not hasattr(mlmap, "layers") or getattr(slam, "localise_only", False):
        return None
    pm = getattr(mlmap, "passages", None)
    if pm is None:
        pm = PassageMap(cfg)
        mlmap.passages = pm
    return pm
