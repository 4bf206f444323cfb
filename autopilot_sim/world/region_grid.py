"""Point-in-region lookup for a large horizontal surface (an outline minus holes): a plan raster
whose cells are classified as inside, outside or boundary; only points in boundary cells get the
exact crossing-number test, so the answer is exact everywhere.

The raster is built by scan conversion (per row of cell centres, the crossing abscissae of the
polygon edges, accumulated as a difference array), so a fine raster is cheap to build.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot_sim.world.geometry2d import points_in_region, segment_distance_to_origin

INSIDE, OUTSIDE, BOUNDARY = 1, 0, 2


def _centres_inside(poly: np.ndarray, lo: np.ndarray, cell: float, n: np.ndarray) -> np.ndarray:
    """(nx, ny) bool: which cell centres lie inside ``poly`` (the crossing-number rule of
    ``points_in_polygon``)."""
    nx, ny = int(n[0]), int(n[1])
    yc = lo[1] + (np.arange(ny) + 0.5) * cell
    q = np.roll(poly, -1, axis=0)
    x1, y1, x2, y2 = poly[:, 0], poly[:, 1], q[:, 0], q[:, 1]
    k = y1 != y2
    x1, y1, x2, y2 = x1[k, None], y1[k, None], x2[k, None], y2[k, None]
    crosses = (y1 > yc) != (y2 > yc)
    xc = x1 + (yc - y1) * ((x2 - x1) / (y2 - y1))
    e, j = np.nonzero(crosses)
    # cells i with centre x below the crossing flip: i < (xc - lo) / cell - 0.5
    cnt = np.clip(np.ceil((xc[e, j] - lo[0]) / cell - 0.5), 0, nx).astype(np.int64)
    # int8 wraps modulo 256, which keeps the parity; accumulating along axis 0 is row-vectorised
    diff = np.zeros((nx + 1, ny), dtype=np.int8)
    np.add.at(diff[0], j, 1)
    np.add.at(diff, (cnt, j), 1)
    return (np.cumsum(diff[:nx], axis=0, dtype=np.int8) & 1).astype(bool)


class RegionGrid:
    """Exact point-in-region test for ``outline`` minus ``holes`` (see module docstring), with
    cells of about ``extent / max_cells`` (at least ``min_cell_m``) and a ring of outside cells
    around the outline's bounding box."""

    def __init__(self, outline: np.ndarray, holes: tuple[np.ndarray, ...] = (), max_cells: int = 1024,
                 min_cell_m: float = 0.05):
        self.outline = np.asarray(outline, dtype=float)
        self.holes = tuple(np.asarray(h, dtype=float) for h in holes)
        lo, hi = self.outline.min(axis=0), self.outline.max(axis=0)
        self.cell = max(float((hi - lo).max()) / max_cells, min_cell_m)
        self.lo = lo - self.cell
        n = np.ceil((hi - lo) / self.cell).astype(int) + 3
        self.n = n
        inside = _centres_inside(self.outline, self.lo, self.cell, n)
        for h in self.holes:
            inside &= ~_centres_inside(h, self.lo, self.cell, n)
        state = inside.astype(np.int8)
        boundary = np.zeros(n, dtype=bool)
        for poly in (self.outline,) + self.holes:
            q = np.roll(poly, -1, axis=0)
            for a, b in zip(poly, q):
                k = int(np.ceil(np.linalg.norm(b - a) / (0.25 * self.cell))) + 1
                s = np.linspace(0.0, 1.0, k + 1)
                ij = np.floor((a + s[:, None] * (b - a) - self.lo) / self.cell).astype(int)
                for di in (-1, 0, 1):
                    for dj in (-1, 0, 1):
                        boundary[np.clip(ij[:, 0] + di, 0, n[0] - 1), np.clip(ij[:, 1] + dj, 0, n[1] - 1)] = True
        state[boundary] = BOUNDARY
        state[0, :] = state[-1, :] = state[:, 0] = state[:, -1] = OUTSIDE  # beyond the outline's box
        self.state = state
        self.flat = state.ravel()
        self.inv_cell = 1.0 / self.cell
        # Python floats, so that float32 points stay float32 (a point moved into a neighbouring
        # cell by rounding is still classified right: boundary cells are a band 3 cells wide)
        self._x0, self._y0 = float(self.lo[0]), float(self.lo[1])
        self._i_max, self._j_max = float(n[0] - 1), float(n[1] - 1)
        self._ny = int(n[1])

    def cell_index(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Flat cell index of points (far points go to the ring of outside cells)."""
        fx = x - self._x0
        fx *= self.inv_cell
        np.clip(fx, 0.0, self._i_max, out=fx)
        fy = y - self._y0
        fy *= self.inv_cell
        np.clip(fy, 0.0, self._j_max, out=fy)
        i = fx.astype(np.int32)
        i *= self._ny
        i += fy.astype(np.int32)
        return i

    def contains(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Which points (x, y) (arrays, m) lie in the region (exact)."""
        st = self.flat.take(self.cell_index(x, y))
        out = st == INSIDE
        b = np.flatnonzero(st == BOUNDARY)
        if len(b):
            out[b] = points_in_region(x.take(b), y.take(b), self.outline, self.holes)
        return out

    def contains_point(self, x: float, y: float) -> bool:
        i = min(max(int((x - self.lo[0]) * self.inv_cell), 0), self.n[0] - 1)
        j = min(max(int((y - self.lo[1]) * self.inv_cell), 0), self.n[1] - 1)
        st = self.state[i, j]
        if st == BOUNDARY:
            return bool(points_in_region(np.array([x]), np.array([y]), self.outline, self.holes)[0])
        return bool(st == INSIDE)

    def boundary_distance(self, x: float, y: float) -> float:
        """Plan distance (m) from (x, y) to the nearest edge of the outline or a hole."""
        d = math.inf
        for poly in (self.outline,) + self.holes:
            q = np.roll(poly, -1, axis=0)
            d = min(d, float(segment_distance_to_origin(poly[:, 0] - x, poly[:, 1] - y, q[:, 0] - x, q[:, 1] - y).min()))
        return d


class RegionGridSet:
    """The rasters of several regions in one table, for point-in-region tests of (region, point)
    pairs in a few numpy calls (the same cells and answers as each :class:`RegionGrid`)."""

    def __init__(self, grids: list[RegionGrid]):
        self.grids = list(grids)
        self.flat = np.concatenate([g.flat for g in grids]) if grids else np.zeros(0, np.int8)
        sizes = [len(g.flat) for g in grids]
        self.base = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64) if grids else np.zeros(0, np.int64)
        self.x0 = np.array([g._x0 for g in grids], float)
        self.y0 = np.array([g._y0 for g in grids], float)
        self.inv = np.array([g.inv_cell for g in grids], float)
        self.i_max = np.array([g._i_max for g in grids], float)
        self.j_max = np.array([g._j_max for g in grids], float)
        self.ny = np.array([g._ny for g in grids], np.int64)

    def contains(self, k: np.ndarray, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Whether point (x[i], y[i]) lies in region k[i] (exact)."""
        fx = x - self.x0.take(k)
        fx *= self.inv.take(k)
        np.clip(fx, 0.0, self.i_max.take(k), out=fx)
        fy = y - self.y0.take(k)
        fy *= self.inv.take(k)
        np.clip(fy, 0.0, self.j_max.take(k), out=fy)
        cell = fx.astype(np.int64)
        cell *= self.ny.take(k)
        cell += fy.astype(np.int64)
        cell += self.base.take(k)
        st = self.flat.take(cell)
        out = st == INSIDE
        b = np.flatnonzero(st == BOUNDARY)
        if len(b):
            kb = k.take(b)
            for g in np.unique(kb):
                s = b[kb == g]
                grid = self.grids[int(g)]
                out[s] = points_in_region(x.take(s), y.take(s), grid.outline, grid.holes)
        return out
