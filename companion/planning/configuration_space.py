"""The configuration space for a point vehicle of radius ``r`` across floors (paper Sect. II-E).

Input per floor (a layer of the multi-floor map): an occupancy probability grid (rows = north...
see :class:`FloorMap` for the axes), the floor's elevation and ceiling height, and a *passage*
mask: the cells above which the floor slab is open (a stairwell or atrium hole, learnt from the
down-mirror beams seeing the floor below), the only places where the vehicle may move between
floors (and, optionally, the cells where the vehicle's own centre is known to cross the slab).
Obstacles are inflated by ``radius + margin`` with a distance transform; unknown cells
count as free or occupied as configured. That inflation is the *hard* free space: ``margin_m``
small (the map's configuration uses 0.05 m) so a 1 m door (0.5 m half-width against a 0.35 m
radius) stays open. The clearance the vehicle should keep where the space allows is a *cost*:
the distance transform is kept (:meth:`ConfigurationSpace.clearance`) and
:meth:`ConfigurationSpace.segments_cost` charges each metre of a segment
``1 + clearance_weight * s`` with ``s`` falling linearly from 1 at the hard clearance to 0 at
``radius + margin + preferred_margin`` (Sect. II-E's planner then prefers the middle of a corridor,
and goes through a door where a door is the only way).

A point ``p = (north, east, up)`` is free when it lies in some floor's flight band
``[elevation + min_height, elevation + ceiling - ceiling_margin]`` with enough clearance in that
floor's map, or, between two bands, above a passage cell of the upper floor with clearance in the
lower floor's map (the stairwell shaft). Everything is vectorised over points.
"""

from __future__ import annotations

from dataclasses import dataclass

import bisect

import cv2
import numpy as np

from floorhop.config import Section, param


class CSpaceConfig(Section):
    radius_m: float = param(0.35, "vehicle radius (arm + propeller)", "m", ge=0.05, le=2.0)
    margin_m: float = param(0.15, "extra clearance from obstacles", "m", ge=0.0, le=2.0)
    unknown_is_free: bool = param(False, "treat unknown cells as free (exploration) instead of occupied")
    occupied_threshold: float = param(0.6, "occupancy probability above which a cell is an obstacle", "", ge=0.5, le=1.0)
    min_height_m: float = param(0.5, "lowest flight height above a floor", "m", ge=0.1, le=5.0)
    ceiling_margin_m: float = param(0.5, "closest approach to a ceiling", "m", ge=0.1, le=5.0)
    passage_margin_m: float = param(0.35, "clearance from the edge of a slab hole when passing through it", "m", ge=0.0, le=3.0)
    preferred_margin_m: float = param(0.0, "clearance beyond radius + margin kept where there is room: a path cost, not a constraint (0: none)", "m", ge=0.0, le=2.0)
    clearance_weight: float = param(3.0, "extra cost per metre of path at the hard clearance (falls linearly to 0 at the preferred clearance)", "", ge=0.0, le=100.0)


@dataclass
class FloorMap:
    """One floor layer: ``occupancy`` (rows, cols) probabilities in [0, 1], negative = unknown.
    Columns run north and rows east (as the SLAM grids): the centre of cell (row, col) is
    ``origin_xy_m + ((col, row) + 0.5) * resolution_m`` in (north, east), metres.
    ``passage`` (rows, cols) bool on the same grid: the slab of this floor is open there.
    ``passage_centres`` (rows, cols) bool, optional: cells where the vehicle's centre is known to
    cross the slab (it flew through there: a learnt passage, :mod:`companion.slam.passage_map`),
    passable without ``passage_margin_m`` from the edge of ``passage`` (clearance still applies)."""

    elevation_m: float
    ceiling_height_m: float
    occupancy: np.ndarray
    origin_xy_m: np.ndarray
    resolution_m: float
    passage: np.ndarray | None = None
    passage_centres: np.ndarray | None = None


class ConfigurationSpace:
    """Free-space queries over the floors of a map; see the module docstring.

    At construction every floor is resampled onto one common plan grid and the free space is
    stacked into layers ``2k`` (floor k's flight band) and ``2k + 1`` (the shaft between floor k's
    band and floor k+1's: free only over a passage of floor k+1 with clearance on both floors),
    so a query is one ``searchsorted`` on height and one array read per point.
    """

    def __init__(self, floors: list[FloorMap], cfg: CSpaceConfig | None = None):
        self.cfg = cfg = cfg or CSpaceConfig()
        if not floors:
            raise ValueError("ConfigurationSpace needs at least one floor")
        self.floors = sorted(floors, key=lambda f: f.elevation_m)
        self.res = min(f.resolution_m for f in self.floors)
        lo = np.min([f.origin_xy_m for f in self.floors], axis=0).astype(float)
        hi = np.max([f.origin_xy_m + np.array(f.occupancy.shape[::-1]) * f.resolution_m for f in self.floors], axis=0)
        self.origin = lo
        self.bounds_xy = (lo, hi)
        cols, rows = (np.ceil((hi - lo) / self.res).astype(int))
        centres = lo + (np.stack(np.meshgrid(np.arange(cols), np.arange(rows)), axis=-1) + 0.5) * self.res
        need = cfg.radius_m + cfg.margin_m
        clear, passage, dists = [], [], []
        for f in self.floors:
            occ = np.asarray(f.occupancy, float)
            obstacle = occ >= cfg.occupied_threshold
            if not cfg.unknown_is_free:
                obstacle |= occ < 0
            img = np.where(obstacle, 0, 255).astype(np.uint8)  # OpenCV: distance to the nearest zero pixel
            dist = cv2.distanceTransform(img, cv2.DIST_L2, cv2.DIST_MASK_PRECISE) * f.resolution_m
            dist = _resample(dist.astype(np.float32), f, centres, 0.0)
            dists.append(dist)
            clear.append(dist >= need)
            if f.passage is not None and f.passage.any():
                inside = cv2.distanceTransform(f.passage.astype(np.uint8) * 255, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
                passage.append(_resample(inside * f.resolution_m, f, centres, 0.0) >= cfg.passage_margin_m)
            else:
                passage.append(np.zeros((rows, cols), bool))
            if f.passage_centres is not None and f.passage_centres.any():
                passage[-1] |= _resample(f.passage_centres.astype(bool), f, centres, False)
        layers, clearance = [], []
        for k in range(len(self.floors)):
            layers.append(clear[k])
            clearance.append(dists[k])
            if k + 1 < len(self.floors):
                layers.append(clear[k] & clear[k + 1] & passage[k + 1])
                clearance.append(np.minimum(dists[k], dists[k + 1]))
        self.layers = np.stack(layers)
        self.clearance_layers = np.stack(clearance)  # (L, rows, cols) m to the nearest obstacle
        self.hard_clearance_m = float(need)
        self.preferred_clearance_m = float(need + cfg.preferred_margin_m)
        self._soft = cfg.preferred_margin_m > 0 and cfg.clearance_weight > 0
        self.passages = passage
        self.bands = np.array([[f.elevation_m + cfg.min_height_m, f.elevation_m + f.ceiling_height_m - cfg.ceiling_margin_m]
                               for f in self.floors])
        self._z_edges = self.bands.reshape(-1)
        if np.any(np.diff(self._z_edges) < 0):
            raise ValueError("floor flight bands overlap: check elevations and ceiling heights")
        self.bounds_z = (float(self.bands[0, 0]), float(self.bands[-1, 1]))
        self._z_edges_list = [float(z) for z in self._z_edges]
        self._ox, self._oy = float(self.origin[0]), float(self.origin[1])

    def layer_z_range(self, layer: int) -> tuple[float, float]:
        """Heights (m, up) covered by a layer: a flight band (even) or a shaft between bands (odd)."""
        return float(self._z_edges[layer]), float(self._z_edges[layer + 1])

    def reachable_cells(self, p) -> list[np.ndarray]:
        """Per layer, the free cells (bool grid) connected to point ``p`` (north, east, up) through
        free space: connected components within each layer (8-connected), joined across layers
        where a shaft component overlaps a band component. Empty masks if ``p`` is not free."""
        L = len(self.layers)
        labels = []
        for k in range(L):
            _, lab = cv2.connectedComponents(self.layers[k].astype(np.uint8), connectivity=8)
            labels.append(lab)
        out = [np.zeros(self.layers.shape[1:], bool) for _ in range(L)]
        if not self.is_free(np.atleast_2d(p))[0]:
            return out
        layer = int(np.searchsorted(self._z_edges, p[2], side="right") - 1)
        c = np.floor((np.asarray(p[:2]) - self.origin) / self.res).astype(int)
        todo = [(layer, int(labels[layer][c[1], c[0]]))]
        seen = set(todo)
        while todo:
            k, a = todo.pop()
            m = labels[k] == a
            out[k] |= m
            for j in (k - 1, k + 1):
                if 0 <= j < L:
                    for b in np.unique(labels[j][m & self.layers[j]]):
                        if b and (j, int(b)) not in seen:
                            seen.add((j, int(b)))
                            todo.append((j, int(b)))
        return out

    def passage_points(self) -> np.ndarray:
        """Plan centres (M, 2) of every cell inside a passage (for biased sampling)."""
        pts = [self.origin + (np.argwhere(p)[:, ::-1] + 0.5) * self.res for p in self.passages if p.any()]
        return np.concatenate(pts) if pts else np.zeros((0, 2))

    def narrow_cells(self) -> list[np.ndarray]:
        """Per layer, the (row, col) cells on the ridge of the free space's clearance (a local
        maximum across some direction, not along it: the middle of a corridor or a door) where the clearance is
        below the preferred one: the middle of the doors and gaps narrower than the clearance the
        planner keeps (for biased sampling: a door is a narrow passage RRT* rarely samples).
        Computed once, on the first call."""
        if getattr(self, "_narrow", None) is None:
            self._narrow = []
            for k in range(len(self.layers)):
                c = self.clearance_layers[k]
                p = np.pad(c, 1, constant_values=0.0)
                ridge = np.zeros(c.shape, bool)
                rows, cols = c.shape

                def nb(dr: int, dc: int) -> tuple[np.ndarray, np.ndarray]:
                    return p[1 + dr:1 + dr + rows, 1 + dc:1 + dc + cols], p[1 - dr:1 - dr + rows, 1 - dc:1 - dc + cols]

                for (dr, dc), (er, ec) in (((0, 1), (1, 0)), ((1, 0), (0, 1)), ((1, 1), (1, -1)), ((1, -1), (1, 1))):
                    a, b = nb(dr, dc)
                    a2, b2 = nb(er, ec)
                    # a maximum across, no maximum along (a door's saddle, a narrow corridor's
                    # middle; not the bisector of a room's corner, which falls towards the corner)
                    ridge |= (c >= a) & (c >= b) & ((c > a) | (c > b)) & (c <= a2) & (c <= b2)
                narrow = ridge & self.layers[k] & (c < max(self.preferred_clearance_m, self.hard_clearance_m + 2 * self.res))
                self._narrow.append(np.argwhere(narrow))
        return self._narrow

    def floor_of(self, z: np.ndarray) -> np.ndarray:
        """Index of the storey each height lies in (the highest floor whose elevation is below it)."""
        elev = np.array([f.elevation_m for f in self.floors])
        return np.clip(np.searchsorted(elev, np.asarray(z, float), side="right") - 1, 0, len(elev) - 1)

    def _cells(self, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(N, 3) points -> (inside the grid and a layer, layer index, (col, row) cell)."""
        p = np.atleast_2d(np.asarray(pts, float))
        layer = np.searchsorted(self._z_edges, p[:, 2], side="right") - 1
        c = np.floor((p[:, :2] - self.origin) / self.res).astype(np.int64)
        L, rows, cols = self.layers.shape
        ok = (layer >= 0) & (layer < L) & (c[:, 0] >= 0) & (c[:, 0] < cols) & (c[:, 1] >= 0) & (c[:, 1] < rows)
        return ok, layer, c

    def is_free(self, pts: np.ndarray) -> np.ndarray:
        """(N, 3) points (north, east, up) -> (N,) bool."""
        ok, layer, c = self._cells(pts)
        out = np.zeros(len(ok), bool)
        out[ok] = self.layers[layer[ok], c[ok, 1], c[ok, 0]]
        return out

    def clearance(self, pts: np.ndarray) -> np.ndarray:
        """(N, 3) points -> (N,) distance (m) from the cell's centre to the nearest obstacle cell's
        centre in its layer (a shaft: the nearer of its two floors); 0 outside every layer. The
        true distance to the obstacle's surface is up to half a cell less."""
        ok, layer, c = self._cells(pts)
        out = np.zeros(len(ok))
        out[ok] = self.clearance_layers[layer[ok], c[ok, 1], c[ok, 0]]
        return out

    def is_free_point(self, x: float, y: float, z: float) -> bool:
        """Scalar :meth:`is_free` (no array overhead): for per-state callbacks such as OMPL's."""
        layer = bisect.bisect_right(self._z_edges_list, z) - 1
        c = int((x - self._ox) // self.res)
        r = int((y - self._oy) // self.res)
        L, rows, cols = self.layers.shape
        return 0 <= layer < L and 0 <= c < cols and 0 <= r < rows and bool(self.layers[layer, r, c])

    def segment_free(self, a: np.ndarray, b: np.ndarray, step_m: float | None = None) -> bool:
        """Is the straight segment a -> b free (checked every ``step_m``, default half a cell)?"""
        return bool(self.segments_free(np.asarray(a, float), np.asarray(b, float)[None], step_m)[0])

    def segments_free(self, a: np.ndarray, B: np.ndarray, step_m: float | None = None) -> np.ndarray:
        """Is each straight segment from ``a`` to a row of ``B`` (M, 3) free? -> (M,) bool."""
        return self.segments_cost(a, B, step_m, cost=False)[0]

    def segments_cost(self, A: np.ndarray, B: np.ndarray, step_m: float | None = None,
                      cost: bool = True) -> tuple[np.ndarray, np.ndarray]:
        """Each straight segment from ``A`` (3,) or a row of ``A`` (M, 3) to a row of ``B`` (M, 3):
        (free (M,) bool, cost (M,) m). The cost is the length times ``1 + w * mean(s)`` over the
        segment's samples, ``s`` the clearance shortfall (see the module docstring); without a
        preferred margin, the length."""
        B = np.atleast_2d(np.asarray(B, float))
        if len(B) == 0:
            return np.zeros(0, bool), np.zeros(0)
        A = np.asarray(A, float)
        A = A[None, :] if A.ndim == 1 else A
        step = step_m or 0.5 * self.res
        L = np.linalg.norm(B - A, axis=1)
        # each segment sampled exactly as on its own (segment_free): n_i points, the rest of the row
        # repeats its end point, so a batch and a single check always agree
        n_i = np.maximum(2, np.ceil(L / step).astype(np.int64) + 1)
        n = int(n_i.max())
        t = np.minimum(np.arange(n)[None, :] / (n_i - 1)[:, None], 1.0)
        pts = (A[:, None, :] + t[:, :, None] * (B - A)[:, None, :]).reshape(-1, 3)
        ok, layer, c = self._cells(pts)
        free = np.zeros(len(pts), bool)
        free[ok] = self.layers[layer[ok], c[ok, 1], c[ok, 0]]
        free = free.reshape(len(B), n).all(axis=1)
        if not (cost and self._soft):
            return free, L
        clear = np.zeros(len(pts))
        clear[ok] = self.clearance_layers[layer[ok], c[ok, 1], c[ok, 0]]
        short = np.clip((self.preferred_clearance_m - clear) / self.cfg.preferred_margin_m, 0.0, 1.0).reshape(len(B), n)
        short[np.arange(n)[None, :] >= n_i[:, None]] = 0.0  # the repeated end points
        return free, L * (1.0 + self.cfg.clearance_weight * short.sum(axis=1) / n_i)

    def min_clearance(self, path: np.ndarray, step_m: float | None = None) -> np.ndarray:
        """Per segment of a polyline (K, 3): the least :meth:`clearance` of its samples -> (K-1,) m."""
        P = np.asarray(path, float)
        if len(P) < 2:
            return np.zeros(0)
        step = step_m or 0.5 * self.res
        L = np.linalg.norm(np.diff(P, axis=0), axis=1)
        n_i = np.maximum(2, np.ceil(L / step).astype(np.int64) + 1)
        n = int(n_i.max())
        t = np.minimum(np.arange(n)[None, :] / (n_i - 1)[:, None], 1.0)
        pts = P[:-1, None, :] + t[:, :, None] * (P[1:] - P[:-1])[:, None, :]
        return self.clearance(pts.reshape(-1, 3)).reshape(len(L), n).min(axis=1)


def _resample(grid: np.ndarray, f: FloorMap, centres: np.ndarray, outside: float) -> np.ndarray:
    """Nearest-cell resampling of a floor's grid onto the common plan grid's cell centres."""
    c = np.floor((centres - f.origin_xy_m) / f.resolution_m).astype(np.int64)
    rows, cols = grid.shape
    ok = (c[..., 0] >= 0) & (c[..., 0] < cols) & (c[..., 1] >= 0) & (c[..., 1] < rows)
    out = np.full(centres.shape[:2], outside, dtype=grid.dtype)
    out[ok] = grid[c[ok][:, 1], c[ok][:, 0]]
    return out
