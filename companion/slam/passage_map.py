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

Beam evidence is kept per map layer id (the layer elevations known when it was measured; no
closed counts are kept for the lowest floor, which has no passage to vote on). The floor above
the top layer has no layer yet (a first climb): the up beams over the top floor give its ceiling
(:meth:`PassageMap.ceiling`: the most frequent end height, the underside of the slab above), and
those that went more than ``through_m`` past it (or ended on it: closed) are kept by the top
layer's id (:attr:`PassageMap.pending`, :meth:`PassageMap.above_top` for the planner's provisional
floor) and handed to the layer of the floor above when it opens within ``through_m`` over that
underside. A cell the up beams saw through with no slab seen within ``vehicle_radius_m`` is a
passage centre too (the vehicle's centre may rise there; across the narrow up fan the slab is
unknown, and unknown space is the planner's to judge); the pipeline hands over every
``every_n_scans``-th scan (:meth:`PassageMap.update_scan`). The vehicle's track is kept as is
and crossed with the layers' *current* elevations at :meth:`PassageMap.snapshot`, so a floor
whose elevation is refined later (a provisional slab underside fixed once its surface is seen)
still gets the crossing.

Everything learnt is plain arrays (:class:`PassageEvidence`, :meth:`PassageMap.evidence`), which
:mod:`companion.slam.map_file` saves with the map (``passages.yaml``) and
:meth:`PassageMap.from_evidence` rebuilds: the same holes, centres and feet from the same counts.
A map loaded for a localisation-only flight is *frozen* (:attr:`PassageMap.frozen`): its updates
are no-ops, as the hook integrates nothing into the loaded layers.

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
OPEN, CLOSED, FOOT, UP = 0, 1, 2, 3  # UP: the open beams that were up beams (seen through from below)
_N_CHANNELS = 4
_CEILING_BIN_M = 0.05  # the histogram of up-beam end heights above the top floor
_CEILING_MAX_M = 15.0
CEILING_BIN_M = _CEILING_BIN_M
CEILING_BINS = int(round(_CEILING_MAX_M / _CEILING_BIN_M))  # bins of a ceiling histogram
N_CHANNELS = _N_CHANNELS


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
    ceiling_min_beams: int = param(200, "up beams over the top floor before its ceiling (the slab above, no layer yet) is estimated", "", ge=1)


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
        self.n = np.zeros((_N_CHANNELS, 0, 0), np.int32)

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
        n = np.zeros((_N_CHANNELS, rows, cols), np.int32)
        if self.n.shape[1]:
            c0, r0 = (int(round(v)) for v in (self.origin - new_lo) / res)
            n[:, r0:r0 + self.n.shape[1], c0:c0 + self.n.shape[2]] = self.n
        self.n, self.origin = n, new_lo

    def merge(self, other: "_Counts") -> None:
        """Add another grid's counts (same cell size) into this one."""
        if not other.n.shape[1]:
            return
        res = self.res
        ext = other.origin + np.array(other.n.shape[:0:-1]) * res
        self._ensure(other.origin + 0.5 * res, ext - 0.5 * res)
        c0, r0 = (int(round(v)) for v in (other.origin - self.origin) / res)
        self.n[:, r0:r0 + other.n.shape[1], c0:c0 + other.n.shape[2]] += other.n


@dataclass
class PassageEvidence:
    """What a :class:`PassageMap` learnt, as plain arrays (copies). ``counts`` and ``pending``:
    per layer id ``(origin_xy_m (2,) north/east m of cell (0, 0)'s corner, counts (4, rows, cols)
    int32: beams per cell, channels OPEN, CLOSED, FOOT, UP)``, ``pending`` the slab over a top
    layer whose floor has no layer yet; ``ceiling_hist``: per layer id the (CEILING_BINS,) int64
    histogram of up-beam end heights over it (bins of CEILING_BIN_M up from its elevation);
    ``track`` (N, 3) the vehicle's centre (north, east, up m); ``beams_used`` totals per kind."""

    config: PassageConfig
    counts: dict[int, tuple[np.ndarray, np.ndarray]]
    pending: dict[int, tuple[np.ndarray, np.ndarray]]
    ceiling_hist: dict[int, np.ndarray]
    track: np.ndarray
    beams_used: dict[str, int]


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
        # the slab over the top floor before its layer exists: up-beam end heights above that
        # floor (histogram, by its layer id) and the beams that went through it (by the same id)
        self.ceiling_hist: dict[int, np.ndarray] = {}
        self.pending: dict[int, _Counts] = {}
        self.frozen = False  # a loaded map (localisation only): updates learn nothing

    # ------------------------------------------------------------------ state
    def evidence(self) -> PassageEvidence:
        """A copy of everything learnt (see :class:`PassageEvidence`)."""
        def grids(d):
            return {int(k): (g.origin.copy(), g.n.copy()) for k, g in d.items()}

        return PassageEvidence(self.cfg.model_copy(), grids(self.counts), grids(self.pending),
                               {int(k): h.copy() for k, h in self.ceiling_hist.items()},
                               self.track[: self.n_track].copy(), dict(self.beams_used))

    @classmethod
    def from_evidence(cls, ev: PassageEvidence, frozen: bool = False) -> "PassageMap":
        """A map holding ``ev`` (copied; ValueError on inconsistent arrays), ``frozen``: its
        updates are no-ops (a loaded map)."""
        pm = cls(ev.config)
        res = pm.cfg.resolution_m

        def grid(what, lid, origin, n):
            origin, n = np.asarray(origin, float), np.asarray(n)
            if origin.shape != (2,) or not np.all(np.isfinite(origin)):
                raise ValueError(f"{what} of layer {lid}: origin must be 2 finite numbers, got {origin}")
            if np.abs(origin / res - np.round(origin / res)).max() > 1e-6:
                raise ValueError(f"{what} of layer {lid}: origin {origin} is not on the {res} m cells")
            if n.ndim != 3 or n.shape[0] != _N_CHANNELS or n.dtype.kind not in "iu" or (n.size and n.min() < 0):
                raise ValueError(f"{what} of layer {lid}: counts must be ({_N_CHANNELS}, rows, cols) non-negative integers, got {n.dtype} {n.shape}")
            g = _Counts(res)
            if n.shape[1] and n.shape[2]:
                g.origin, g.n = origin.copy(), n.astype(np.int32)
            return g

        pm.counts = {int(k): grid("counts", k, *v) for k, v in ev.counts.items()}
        pm.pending = {int(k): grid("pending counts", k, *v) for k, v in ev.pending.items()}
        for k, h in ev.ceiling_hist.items():
            h = np.asarray(h)
            if h.shape != (CEILING_BINS,) or h.dtype.kind not in "iu" or h.min() < 0:
                raise ValueError(f"ceiling histogram of layer {k}: need ({CEILING_BINS},) non-negative integers, got {h.dtype} {h.shape}")
            pm.ceiling_hist[int(k)] = h.astype(np.int64)
        t = np.asarray(ev.track, float)
        if t.ndim != 2 or t.shape[1] != 3 or not np.all(np.isfinite(t)):
            raise ValueError(f"track must be (N, 3) finite (north, east, up), got {t.shape}")
        pm.track = np.empty((max(1024, len(t)), 3))
        pm.track[: len(t)] = t
        pm.n_track = len(t)
        if set(ev.beams_used) != set(pm.beams_used):
            raise ValueError(f"beams_used must have the keys {sorted(pm.beams_used)}, got {sorted(ev.beams_used)}")
        pm.beams_used = {k: int(v) for k, v in ev.beams_used.items()}
        pm.frozen = bool(frozen)
        return pm

    # ------------------------------------------------------------------ evidence
    def update(self, beams: MirrorSegments, pose_xy_psi: np.ndarray, z_m: float,
               floors: Sequence[tuple[int, float]]) -> dict:
        """One scan's mirror beams with the vehicle's map pose (north, east, yaw rad) and height
        (m up), against ``floors`` ``[(layer_id, elevation_m), ...]``. Returns the beams counted
        per kind in this update (none when :attr:`frozen`)."""
        if self.frozen:
            return {"open": 0, "closed": 0, "foot": 0}
        cfg = self.cfg
        pose = np.asarray(pose_xy_psi, float)
        if not (np.all(np.isfinite(pose)) and math.isfinite(z_m)):
            raise ValueError(f"passage update needs a finite pose and height, got {pose}, {z_m}")
        self._track(np.array([pose[0], pose[1], float(z_m)]))
        got = {"open": 0, "closed": 0, "foot": 0}
        if len(beams.down) == 0 or not floors:
            return got
        self._merge_pending(floors)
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
                at = xy0[opened] + f * (xy1[opened] - xy0[opened])
                grid.add(OPEN, at)
                grid.add(UP, at[~down[opened]])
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
        self._over_top(xy0, z0, xy1, z1, down, floors, got)
        for k in got:
            self.beams_used[k] += got[k]
        return got

    def _over_top(self, xy0, z0, xy1, z1, down, floors, got) -> None:
        """The up beams from over the top floor: the histogram of their end heights (its ceiling,
        the underside of the slab above, see :meth:`ceiling`) and, once that is known, the beams
        that went through that slab (ended more than ``through_m`` above it) or hit it (within
        ``tolerance_m``), kept in :attr:`pending` until the floor above gets its layer."""
        cfg = self.cfg
        top, e = max(floors, key=lambda f: f[1])
        up = ~down & (z0 > e + cfg.tolerance_m)
        if not up.any():
            return
        h = self.ceiling_hist.setdefault(int(top), np.zeros(int(round(_CEILING_MAX_M / _CEILING_BIN_M)), np.int64))
        b = np.floor((z1[up] - e) / _CEILING_BIN_M).astype(np.int64)
        np.add.at(h, b[(b >= 0) & (b < len(h))], 1)
        c = self.ceiling(int(top), float(e))
        if c is None:
            return
        tol, thr = cfg.tolerance_m, cfg.through_m
        below = up & (z0 < c - thr)
        opened, closed = below & (z1 > c + thr), below & (np.abs(z1 - c) <= tol)
        if not (opened.any() or closed.any()):
            return
        grid = self.pending.setdefault(int(top), _Counts(cfg.resolution_m))
        if opened.any():
            f = ((z0[opened] - c) / (z0[opened] - z1[opened]))[:, None]
            at = xy0[opened] + f * (xy1[opened] - xy0[opened])
            grid.add(OPEN, at)
            grid.add(UP, at)
            got["open"] += int(opened.sum())
        if closed.any():
            grid.add(CLOSED, xy1[closed])
            got["closed"] += int(closed.sum())

    def ceiling(self, layer_id: int, elevation_m: float) -> float | None:
        """The ceiling over a floor (elevation m up) as its up beams saw it: the most frequent
        end height (0.15 m window) of the up beams measured over it; None before
        ``ceiling_min_beams`` of them."""
        h = self.ceiling_hist.get(int(layer_id))
        if h is None or h.sum() < self.cfg.ceiling_min_beams:
            return None
        k = int(np.argmax(np.convolve(h, np.ones(3), mode="same")))
        lo, hi = max(0, k - 1), min(len(h), k + 2)
        w = h[lo:hi].astype(float)
        return float(elevation_m + ((np.arange(lo, hi) + 0.5) * w).sum() / w.sum() * _CEILING_BIN_M)

    def _merge_pending(self, floors: Sequence[tuple[int, float]]) -> None:
        """The evidence kept for the slab over a floor goes to the layer of the floor above once
        it exists (its elevation within ``through_m`` over that slab's underside)."""
        if not self.pending:
            return
        elev = {int(l): float(e) for l, e in floors}
        for lid in list(self.pending):
            if lid not in elev:
                continue
            c = self.ceiling(lid, elev[lid])
            if c is None:
                continue
            tol = self.cfg.tolerance_m
            for l2, e2 in elev.items():
                if l2 != lid and c - tol <= e2 <= c + self.cfg.through_m + tol:
                    self.counts.setdefault(l2, _Counts(self.cfg.resolution_m)).merge(self.pending.pop(lid))
                    log.info("passage evidence of the slab over layer %d (underside %.2f m) handed to layer %d", lid, c, l2)
                    break

    def update_scan(self, head: LaserHead, ranges_m: np.ndarray, roll_rad, pitch_rad, pose_xy_psi: np.ndarray,
                    z_m: float, layers: Iterable, range_min_m: float = 0.1, range_max_m: float = 30.0) -> dict:
        """:meth:`update` from a raw scan (the pipeline's hook; every ``every_n_scans``-th call):
        the mirror beams of ``head`` at the scan's per-beam roll and pitch, the floors of the map
        ``layers`` (``.id``, ``.elevation_m``)."""
        if self.frozen:
            return {"open": 0, "closed": 0, "foot": 0}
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
        self._merge_pending(floors)
        out = {}
        elev = [e for _, e in floors]
        for lid, e in floors:
            if not any(e2 < e - self.cfg.through_m for e2 in elev):
                continue
            p = self.layer(int(lid), float(e))
            if p is not None:
                out[int(lid)] = p
        return out

    def above_top(self, floors: Sequence[tuple[int, float]]) -> tuple[float, PassageLayer | None] | None:
        """The slab over the top floor of ``floors`` (``[(layer_id, elevation_m), ...]``) while
        the floor above has no layer: ``(elevation of its underside m up, its learnt passage or
        None)``; None while that ceiling is not known (:meth:`ceiling`) or with no floors."""
        if not floors:
            return None
        self._merge_pending(floors)
        top, e = max(floors, key=lambda f: f[1])
        c = self.ceiling(int(top), float(e))
        if c is None:
            return None
        return c, self._build(-1, self.pending.get(int(top)), self.crossings(c))

    def layer(self, layer_id: int, elevation_m: float) -> PassageLayer | None:
        """The passage of one floor (its current elevation); None when nothing was learnt."""
        return self._build(int(layer_id), self.counts.get(layer_id), self.crossings(elevation_m))

    def _build(self, layer_id: int, grid: "_Counts | None", cross: np.ndarray) -> PassageLayer | None:
        cfg = self.cfg
        res = cfg.resolution_m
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
        counts = np.zeros((_N_CHANNELS, rows, cols), np.int32)
        if grid is not None and grid.n.shape[1]:
            c0, r0 = (int(round(v)) for v in (grid.origin - lo) / res)
            counts[:, r0:r0 + grid.n.shape[1], c0:c0 + grid.n.shape[2]] = grid.n
        op, cl, ft, up = counts
        raw = (op >= cfg.min_open_hits) & (op > cfg.closed_weight * cl)
        hole = _clean(raw, cfg.fill_m / res, cfg.min_cells)
        foot = _clean(ft >= cfg.min_open_hits, cfg.fill_m / res, cfg.min_cells)
        centres = np.zeros((rows, cols), bool)
        seen = _clean((up >= cfg.min_open_hits) & (up > cfg.closed_weight * cl), cfg.fill_m / res, cfg.min_cells)
        if seen.any():  # seen through from below, no slab within the vehicle's radius: its centre may rise there
            slab = (cl >= cfg.min_open_hits) & ~raw
            dist = cv2.distanceTransform(np.where(slab, 0, 255).astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * res
            centres |= seen & (dist > cfg.vehicle_radius_m)
        if len(cross):
            centre_xy = lo + (np.stack(np.meshgrid(np.arange(cols), np.arange(rows)), axis=-1) + 0.5) * res
            d2 = np.full((rows, cols), np.inf)
            for q in cross:  # few: one or two per climb
                d2 = np.minimum(d2, ((centre_xy - q) ** 2).sum(axis=-1))
            hole |= d2 <= cfg.vehicle_radius_m ** 2
            centres |= d2 <= max(cfg.centre_radius_m, 0.5 * res) ** 2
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
    attached as ``slam.map.passages`` on first use; None for a hook without a map. A hook that
    only localises (a loaded map) gets the passages loaded with its map
    (:func:`companion.slam.map_file.load_map`: :attr:`PassageMap.frozen`, nothing is learnt),
    None when it has none (a map saved without them); it never gets a new one."""
    mlmap = getattr(slam, "map", None)
    if mlmap is None or not hasattr(mlmap, "layers"):
        return None
    pm = getattr(mlmap, "passages", None)
    if getattr(slam, "localise_only", False):
        return pm if isinstance(pm, PassageMap) and pm.frozen else None
    if pm is None:
        pm = PassageMap(cfg)
        mlmap.passages = pm
    return pm
