"""2-D log-odds occupancy grid with ray-traced free space (paper Sect. II-C: one grid per floor).

Cell ``(row, col)`` covers ``[x0 + col*res, x0 + (col+1)*res) x [y0 + row*res, y0 + (row+1)*res)``
of the map frame, where ``(x0, y0) = origin_xy_m`` is the corner of cell (0, 0); rows grow with y.
The grid grows (in chunks) whenever a scan reaches outside it.

Integrating a scan adds ``l_hit`` to each cell holding a beam end point and ``l_miss`` (< 0) to
each cell a beam crosses before it, each cell at most once per scan, hits winning over misses
(as Cartographer's range-data inserter). Log-odds are stored unclamped so a scan can be taken out
again exactly (``weight=-1``: a sliding-window local map); clamping applies when reading
probabilities.

Sub-cell hits (``track_hits``): the grid also keeps, per cell, the sum of its beam end points'
offsets from the cell centre and their count (weighted as the log-odds), so a cost map can put a
wall where its hits are rather than at the cell centres (:meth:`crop_hit_offsets`). A wall face
on a cell boundary otherwise snaps to the centres half a cell to either side, and a pose off by
a millimetre decides which side new scans fill: the matcher then drags the pose by up to half a
cell, and the map with it. Pure numpy.
"""

from __future__ import annotations

import numpy as np

_CHUNK = 64  # cells: the grid grows by whole chunks so growth is rare


def logodds(p: float) -> float:
    """log(p / (1 - p))."""
    return float(np.log(p / (1.0 - p)))


class OccupancyGrid:
    """A growing 2-D log-odds grid.

    ``resolution_m``: cell size (m). ``p_hit``/``p_miss``: inverse sensor model probabilities for
    an end-point cell and a crossed cell. ``clamp_logodds``: bound applied when reading.
    """

    def __init__(
        self,
        resolution_m: float = 0.05,
        p_hit: float = 0.7,
        p_miss: float = 0.4,
        clamp_logodds: float = 6.0,
        track_hits: bool = False,
    ) -> None:
        if resolution_m <= 0:
            raise ValueError(f"resolution_m must be positive, got {resolution_m}")
        if not (0.5 < p_hit < 1.0 and 0.0 < p_miss < 0.5):
            raise ValueError(f"need 0.5 < p_hit < 1 and 0 < p_miss < 0.5, got {p_hit}, {p_miss}")
        self.resolution_m = float(resolution_m)
        self.l_hit = logodds(p_hit)
        self.l_miss = logodds(p_miss)
        self.clamp_logodds = float(clamp_logodds)
        self.origin_xy_m = np.zeros(2)
        self.log_odds = np.zeros((0, 0), dtype=np.float32)
        # per cell: summed hit offsets from the centre (m, x and y) and the hit weight (track_hits)
        self.hit_sum_m = np.zeros((0, 0, 2), dtype=np.float32) if track_hits else None
        self.hit_weight = np.zeros((0, 0), dtype=np.float32) if track_hits else None

    # ---- geometry -------------------------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int]:
        """(rows, cols)."""
        return self.log_odds.shape

    def world_to_cell(self, xy_m: np.ndarray) -> np.ndarray:
        """(..., 2) map-frame points to integer (col, row) cells (may be outside the grid)."""
        return np.floor((np.asarray(xy_m) - self.origin_xy_m) / self.resolution_m).astype(np.int64)

    def cell_center_m(self, col_row: np.ndarray) -> np.ndarray:
        """(..., 2) integer (col, row) cells to the map-frame coordinates of their centres."""
        return self.origin_xy_m + (np.asarray(col_row) + 0.5) * self.resolution_m

    def ensure_contains(self, xy_min_m: np.ndarray, xy_max_m: np.ndarray) -> None:
        """Grow the grid (unknown cells) so that the box [xy_min, xy_max] lies inside it."""
        res = self.resolution_m
        lo = np.floor(np.asarray(xy_min_m, float) / res).astype(np.int64)
        hi = np.floor(np.asarray(xy_max_m, float) / res).astype(np.int64) + 1
        rows, cols = self.shape
        if rows == 0:
            lo = (np.floor(lo / _CHUNK) * _CHUNK).astype(np.int64)
            hi = (np.ceil(hi / _CHUNK) * _CHUNK).astype(np.int64)
            self.origin_xy_m = lo * res
            self.log_odds = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), dtype=np.float32)
            if self.hit_weight is not None:
                self.hit_sum_m = np.zeros(self.log_odds.shape + (2,), dtype=np.float32)
                self.hit_weight = np.zeros(self.log_odds.shape, dtype=np.float32)
            return
        cur_lo = np.round(self.origin_xy_m / res).astype(np.int64)
        cur_hi = cur_lo + np.array([cols, rows])
        new_lo = np.where(lo < cur_lo, cur_lo - _CHUNK * np.ceil((cur_lo - lo) / _CHUNK).astype(np.int64), cur_lo)
        new_hi = np.where(hi > cur_hi, cur_hi + _CHUNK * np.ceil((hi - cur_hi) / _CHUNK).astype(np.int64), cur_hi)
        if np.array_equal(new_lo, cur_lo) and np.array_equal(new_hi, cur_hi):
            return
        grown = np.zeros((new_hi[1] - new_lo[1], new_hi[0] - new_lo[0]), dtype=np.float32)
        c0, r0 = cur_lo - new_lo
        grown[r0 : r0 + rows, c0 : c0 + cols] = self.log_odds
        self.log_odds = grown
        self.origin_xy_m = new_lo * res
        if self.hit_weight is not None:
            hs = np.zeros(grown.shape + (2,), dtype=np.float32)
            hs[r0 : r0 + rows, c0 : c0 + cols] = self.hit_sum_m
            hw = np.zeros(grown.shape, dtype=np.float32)
            hw[r0 : r0 + rows, c0 : c0 + cols] = self.hit_weight
            self.hit_sum_m, self.hit_weight = hs, hw

    # ---- integration ----------------------------------------------------------------------
    def integrate_scan(
        self,
        pose_xy_theta: np.ndarray,
        points_sensor_xy_m: np.ndarray,
        weight: float = 1.0,
        free_only_points_sensor_xy_m: np.ndarray | None = None,
    ) -> None:
        """Ray-trace one scan taken at ``pose_xy_theta`` (sensor pose in the map frame).

        ``points_sensor_xy_m`` (N, 2): beam end points in the sensor frame (hits).
        ``free_only_points_sensor_xy_m`` (M, 2): ends of rays that only clear space (no return).
        ``weight``: multiplies the update; -1 removes a previously added scan exactly.
        """
        hits_s = np.asarray(points_sensor_xy_m, dtype=np.float64).reshape(-1, 2)
        free_s = (
            np.zeros((0, 2)) if free_only_points_sensor_xy_m is None else np.asarray(free_only_points_sensor_xy_m, float).reshape(-1, 2)
        )
        x, y, th = (float(v) for v in pose_xy_theta)
        c, s = np.cos(th), np.sin(th)
        rot = np.array([[c, -s], [s, c]])
        hits = hits_s @ rot.T + (x, y)
        frees = free_s @ rot.T + (x, y)
        ends = np.vstack([hits, frees])
        if len(ends) == 0:
            return
        allpts = np.vstack([ends, [[x, y]]])
        self.ensure_contains(allpts.min(0), allpts.max(0))
        res = self.resolution_m

        # Sample every ray at a third of a cell up to (not including) its end cell.
        origin_c = (np.array([x, y]) - self.origin_xy_m) / res
        end_c = (ends - self.origin_xy_m) / res
        d = end_c - origin_c
        length = np.hypot(d[:, 0], d[:, 1])
        n_steps = np.ceil(length * 3.0).astype(np.int64)
        total = int(n_steps.sum())
        ray = np.repeat(np.arange(len(ends)), n_steps)
        starts = np.cumsum(n_steps) - n_steps
        frac = (np.arange(total) - np.repeat(starts, n_steps)) / np.repeat(np.maximum(n_steps, 1), n_steps)
        samp = origin_c + d[ray] * frac[:, None]
        # Mark cells on a boolean patch covering the scan (cheaper than sorting cell indices).
        c0 = np.floor(np.minimum(end_c.min(0), origin_c)).astype(np.int64)
        c1 = np.floor(np.maximum(end_c.max(0), origin_c)).astype(np.int64) + 1
        pw = int(c1[0] - c0[0])
        miss = np.zeros(int((c1[1] - c0[1]) * pw), dtype=bool)
        mc = np.floor(samp).astype(np.int64) - c0
        miss[mc[:, 1] * pw + mc[:, 0]] = True
        ec = np.floor(end_c).astype(np.int64) - c0
        miss[ec[len(hits) :, 1] * pw + ec[len(hits) :, 0]] = True  # no-return rays end free
        hit = np.zeros_like(miss)
        hit[ec[: len(hits), 1] * pw + ec[: len(hits), 0]] = True
        miss &= ~hit
        patch = self.log_odds[c0[1] : c1[1], c0[0] : c1[0]]  # a view: updates land in the grid
        patch[miss.reshape(patch.shape)] += np.float32(weight * self.l_miss)
        patch[hit.reshape(patch.shape)] += np.float32(weight * self.l_hit)
        if self.hit_weight is not None and len(hits):
            cell = ec[: len(hits)] + c0  # (col, row) in the grid
            off = (end_c[: len(hits)] - cell - 0.5) * res  # from the cell centre (m)
            np.add.at(self.hit_weight, (cell[:, 1], cell[:, 0]), np.float32(weight))
            np.add.at(self.hit_sum_m, (cell[:, 1], cell[:, 0]), (weight * off).astype(np.float32))

    # ---- read-out -------------------------------------------------------------------------
    def clamped_log_odds(self) -> np.ndarray:
        """Log-odds clamped to +-clamp_logodds (float32 copy)."""
        return np.clip(self.log_odds, -self.clamp_logodds, self.clamp_logodds)

    def probability(self) -> np.ndarray:
        """Occupancy probability (rows, cols) float32; 0.5 where nothing was observed."""
        return (1.0 / (1.0 + np.exp(-self.clamped_log_odds()))).astype(np.float32)

    def occupied_mask(self, threshold_logodds: float = 0.0) -> np.ndarray:
        """Cells whose log-odds exceed ``threshold_logodds`` (bool, rows x cols)."""
        return self.log_odds > threshold_logodds

    def crop(self, xy_min_m: np.ndarray, xy_max_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Log-odds of the cells covering the box, unknown (0) outside the grid, and the crop's origin."""
        res = self.resolution_m
        lo = np.floor((np.asarray(xy_min_m, float) - self.origin_xy_m) / res).astype(np.int64)
        hi = np.floor((np.asarray(xy_max_m, float) - self.origin_xy_m) / res).astype(np.int64) + 1
        out = np.zeros((hi[1] - lo[1], hi[0] - lo[0]), dtype=np.float32)
        rows, cols = self.shape
        c0, r0 = max(lo[0], 0), max(lo[1], 0)
        c1, r1 = min(hi[0], cols), min(hi[1], rows)
        if c1 > c0 and r1 > r0:
            out[r0 - lo[1] : r1 - lo[1], c0 - lo[0] : c1 - lo[0]] = self.log_odds[r0:r1, c0:c1]
        return out, self.origin_xy_m + lo * res

    def crop_hit_offsets(self, xy_min_m: np.ndarray, xy_max_m: np.ndarray) -> np.ndarray | None:
        """Mean offset (m, x and y) of the hits of each cell of the same box as :meth:`crop` from
        the cell centre, (rows, cols, 2) float32, zero where a cell has no hits; None without
        ``track_hits``."""
        if self.hit_weight is None:
            return None
        res = self.resolution_m
        lo = np.floor((np.asarray(xy_min_m, float) - self.origin_xy_m) / res).astype(np.int64)
        hi = np.floor((np.asarray(xy_max_m, float) - self.origin_xy_m) / res).astype(np.int64) + 1
        out = np.zeros((hi[1] - lo[1], hi[0] - lo[0], 2), dtype=np.float32)
        rows, cols = self.shape
        c0, r0 = max(lo[0], 0), max(lo[1], 0)
        c1, r1 = min(hi[0], cols), min(hi[1], rows)
        if c1 > c0 and r1 > r0:
            w = self.hit_weight[r0:r1, c0:c1]
            rr, cc = np.nonzero(w >= 0.5)  # only the cells with hits (few): not the whole box
            m = self.hit_sum_m[r0:r1, c0:c1][rr, cc] / w[rr, cc][:, None]
            half = np.float32(0.5 * res)
            out[rr + (r0 - lo[1]), cc + (c0 - lo[0])] = np.clip(m, -half, half)
        return out

    def to_pgm_array(self, occupied_thresh: float = 0.65, free_thresh: float = 0.196) -> np.ndarray:
        """uint8 image in ROS map_server's trinary convention (negate 0), top row = largest y.

        0 (black) where p > occupied_thresh, 254 (white) where p < free_thresh, 205 elsewhere.
        """
        p = self.probability()
        img = np.full(p.shape, 205, dtype=np.uint8)
        img[p > occupied_thresh] = 0
        img[p < free_thresh] = 254
        return np.ascontiguousarray(np.flipud(img))
