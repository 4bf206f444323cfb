"""Distance-transform cost map and likelihood field of a grid's obstacles (paper Sect. II-C).

The map's occupied cells become zeros of a binary image (OpenCV's ``distanceTransform`` measures
the distance to the nearest ZERO pixel), the exact Euclidean distance ``d`` (m) from every cell
centre to the nearest obstacle centre follows, and the likelihood field ``exp(-d^2 / (2 sigma^2))``
scores a scan end point (Thrun's likelihood-field model, Olson 2009's correlative cost).

With ``obstacle_offset_m`` (the mean offset of each obstacle cell's hits from its centre,
:meth:`companion.slam.occupancy_grid.OccupancyGrid.crop_hit_offsets`) the distance is measured
to the nearest obstacle's hit point instead of its centre (the nearest obstacle cell from
OpenCV's labelled distance transform, then the exact distance to its point): a wall between two
cell centres stays where it was seen, not half a cell to one side.

For branch and bound the field is quantised to ``uint8`` (0..255, so sums are exact integers) and
max-pooled into a pyramid: level ``h`` holds at cell ``(r, c)`` the maximum of level 0 over
``[r, r + 2^h) x [c, c + 2^h)`` (Cartographer's precomputation grids, built by doubling windows).

Cell convention as :mod:`companion.slam.occupancy_grid`: cell (row, col) centre at
``origin + ((col, row) + 0.5) * resolution``. Pure numpy/OpenCV.
"""

from __future__ import annotations

import cv2
import numpy as np


class CostMap:
    """Distance (m) to the nearest obstacle for each cell, with likelihood fields on demand."""

    def __init__(
        self, obstacle_mask: np.ndarray, resolution_m: float, origin_xy_m: np.ndarray, free_mask: np.ndarray | None = None,
        obstacle_offset_m: np.ndarray | None = None,
    ) -> None:
        mask = np.asarray(obstacle_mask, dtype=bool)
        if mask.ndim != 2 or min(mask.shape) == 0:
            raise ValueError(f"obstacle mask must be a non-empty 2-D array, got shape {mask.shape}")
        self.resolution_m = float(resolution_m)
        self.origin_xy_m = np.asarray(origin_xy_m, dtype=np.float64).copy()
        self.obstacle_mask = mask
        self.free_mask = None if free_mask is None else np.asarray(free_mask, dtype=bool)
        if self.free_mask is not None and self.free_mask.shape != mask.shape:
            raise ValueError(f"free mask {self.free_mask.shape} and obstacle mask {mask.shape} differ in shape")
        self.n_obstacles = int(mask.sum())
        self.nearest_xy_m: np.ndarray | None = None  # with obstacle offsets: each cell's nearest obstacle point
        if self.n_obstacles == 0:
            self.distance_m = np.full(mask.shape, np.inf, dtype=np.float32)
        elif obstacle_offset_m is None:
            img = np.where(mask, 0, 255).astype(np.uint8)  # obstacles must be 0 for OpenCV
            d = cv2.distanceTransform(img, cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
            self.distance_m = (d * self.resolution_m).astype(np.float32)
        else:
            off = np.asarray(obstacle_offset_m, dtype=np.float32)
            if off.shape != mask.shape + (2,):
                raise ValueError(f"obstacle offsets {off.shape} do not match the obstacle mask {mask.shape} (+ 2)")
            img = np.where(mask, 0, 255).astype(np.uint8)
            _, labels = cv2.distanceTransformWithLabels(img, cv2.DIST_L2, cv2.DIST_MASK_PRECISE,
                                                        labelType=cv2.DIST_LABEL_PIXEL)
            rc = np.argwhere(mask)  # raster order: label k is the k-th obstacle cell (1-based)
            pt = rc[:, ::-1].astype(np.float32) + off[rc[:, 0], rc[:, 1]] / np.float32(self.resolution_m)  # (col, row)
            near = pt[labels.reshape(-1) - 1]
            rows, cols = mask.shape
            cc, rr = np.meshgrid(np.arange(cols, dtype=np.float32), np.arange(rows, dtype=np.float32))
            dx = cc.reshape(-1) - near[:, 0]
            dy = rr.reshape(-1) - near[:, 1]
            self.distance_m = (np.sqrt(dx * dx + dy * dy) * np.float32(self.resolution_m)).reshape(mask.shape)
            # the nearest obstacle point of every cell (map frame, m): exact sub-cell reads
            self.nearest_xy_m = (self.origin_xy_m + (near.astype(np.float64) + 0.5) * self.resolution_m).reshape(mask.shape + (2,))
        self._fields: dict[float, np.ndarray] = {}

    @classmethod
    def from_log_odds(
        cls,
        log_odds: np.ndarray,
        resolution_m: float,
        origin_xy_m: np.ndarray,
        occupied_logodds: float = 0.0,
        free_logodds: float = -0.1,
        obstacle_offset_m: np.ndarray | None = None,
    ) -> "CostMap":
        """Obstacles: log-odds above ``occupied_logodds``; known free: below ``free_logodds``;
        ``obstacle_offset_m``: sub-cell hit offsets (see the module docstring)."""
        lo = np.asarray(log_odds)
        return cls(lo > occupied_logodds, resolution_m, origin_xy_m, lo < free_logodds, obstacle_offset_m)

    @property
    def shape(self) -> tuple[int, int]:
        return self.distance_m.shape

    def likelihood(self, sigma_m: float) -> np.ndarray:
        """exp(-d^2 / (2 sigma^2)) per cell, float32 in [0, 1] (cached per sigma)."""
        key = float(sigma_m)
        f = self._fields.get(key)
        if f is None:
            z = self.distance_m / np.float32(sigma_m)
            f = np.exp(np.float32(-0.5) * z * z).astype(np.float32)
            self._fields[key] = f
        return f

    def score_u8(self, sigma_m: float, unknown_score: float = 0.0) -> np.ndarray:
        """Search score per cell, uint8: ``255 * (u * (1 - free) + (1 - u) * f)``.

        ``f`` is the likelihood field, ``u = unknown_score`` the score of a cell that is neither
        near an obstacle nor known free, so an end point in space seen free scores less than one
        in unexplored space (negative information). ``u = 0``: the plain likelihood field.
        """
        f = self.likelihood(sigma_m)
        if unknown_score <= 0.0:
            return np.round(f * 255.0).astype(np.uint8)
        u = np.float32(unknown_score)
        base = np.full(f.shape, u, dtype=np.float32)
        if self.free_mask is not None:
            base[self.free_mask] = 0.0
        return np.round((base + (np.float32(1.0) - u) * f) * 255.0).astype(np.uint8)

    def unknown_u8(self, unknown_score: float) -> int:
        """The uint8 score of a cell outside the map (unexplored, far from obstacles)."""
        return int(round(max(unknown_score, 0.0) * 255.0))

    def _bilinear(self, f: np.ndarray, xy_m: np.ndarray):
        """Bilinear value of the cell-centred grid ``f`` at map-frame points (N, 2), its gradient
        per metre (gx, gy) and the mask of points whose 2x2 neighbourhood is inside the grid."""
        rows, cols = f.shape
        u = (np.asarray(xy_m, dtype=np.float64) - self.origin_xy_m) / self.resolution_m - 0.5
        c0 = np.floor(u[:, 0]).astype(np.int64)
        r0 = np.floor(u[:, 1]).astype(np.int64)
        ok = (c0 >= 0) & (r0 >= 0) & (c0 < cols - 1) & (r0 < rows - 1)
        c0c, r0c = np.where(ok, c0, 0), np.where(ok, r0, 0)
        ax, ay = u[:, 0] - c0, u[:, 1] - r0
        f00, f01 = f[r0c, c0c], f[r0c, c0c + 1]
        f10, f11 = f[r0c + 1, c0c], f[r0c + 1, c0c + 1]
        val = (1 - ay) * ((1 - ax) * f00 + ax * f01) + ay * ((1 - ax) * f10 + ax * f11)
        gx = ((1 - ay) * (f01 - f00) + ay * (f11 - f10)) / self.resolution_m
        gy = ((1 - ax) * (f10 - f00) + ax * (f11 - f01)) / self.resolution_m
        return val, gx, gy, ok

    def interpolate(self, xy_m: np.ndarray, sigma_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Bilinear likelihood at map-frame points (N, 2) and its gradient (N, 2) per metre.

        Points whose 2x2 neighbourhood leaves the map get value 0 and gradient 0.
        """
        val, gx, gy, ok = self._bilinear(self.likelihood(sigma_m), xy_m)
        val = np.where(ok, val, 0.0)
        grad = np.stack([np.where(ok, gx, 0.0), np.where(ok, gy, 0.0)], axis=1)
        return val, grad


    def _nearest(self, xy_m: np.ndarray):
        """(distance, q - nearest obstacle point (N, 2), inside mask) with obstacle offsets."""
        q = np.asarray(xy_m, dtype=np.float64).reshape(-1, 2)
        rows, cols = self.distance_m.shape
        c = np.floor((q[:, 0] - self.origin_xy_m[0]) / self.resolution_m).astype(np.int64)
        r = np.floor((q[:, 1] - self.origin_xy_m[1]) / self.resolution_m).astype(np.int64)
        ok = (c >= 0) & (r >= 0) & (c < cols) & (r < rows)
        m = self.nearest_xy_m[np.where(ok, r, 0), np.where(ok, c, 0)]
        d = np.where(ok[:, None], q - m, 0.0)
        return np.where(ok, np.hypot(d[:, 0], d[:, 1]), np.inf), d, ok

    def distance_and_gradient(self, xy_m: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distance to the nearest obstacle (m) at map-frame points (N, 2) (bilinear; exact to the
        nearest obstacle point with obstacle offsets), its gradient (N, 2; about the obstacle's
        outward normal near a wall) and a mask of the points inside the map (elsewhere distance
        inf, gradient 0)."""
        if self.nearest_xy_m is not None:
            dist, d, ok = self._nearest(xy_m)
            g = np.where(ok[:, None], d / np.maximum(dist, 1e-9)[:, None], 0.0)
            return dist, g, ok
        val, gx, gy, ok = self._bilinear(self.distance_m, xy_m)
        ok &= np.isfinite(val)
        grad = np.stack([np.where(ok, gx, 0.0), np.where(ok, gy, 0.0)], axis=1)
        return np.where(ok, val, np.inf), grad, ok


def max_pool_pyramid(score: np.ndarray, levels: int, out: np.ndarray | None = None) -> list[np.ndarray]:
    """Levels 0..levels of sliding-window maxima, all the shape of ``score``.

    Level h at (r, c) = max of ``score[r : r + 2^h, c : c + 2^h]`` (cells beyond the array count
    as 0, so scores must be non-negative). ``out`` (levels + 1, rows, cols), if given, receives them.
    """
    if levels < 0:
        raise ValueError("levels must be >= 0")
    if out is None:
        out = np.empty((levels + 1,) + score.shape, dtype=score.dtype)
    out[0] = score
    rows, cols = score.shape
    tmp = np.empty_like(score)
    for h in range(1, levels + 1):
        prev, cur = out[h - 1], out[h]
        w = 1 << (h - 1)
        tmp[...] = prev
        if w < cols:
            np.maximum(tmp[:, :-w], prev[:, w:], out=tmp[:, :-w])
        cur[...] = tmp
        if w < rows:
            np.maximum(cur[:-w, :], tmp[w:, :], out=cur[:-w, :])
    return [out[h] for h in range(levels + 1)]
