"""Multi-layer occupancy map: one 2-D log-odds grid per floor (paper Sect. II-C, III-B: "a 2-D
map per floor", the floors told apart by the altitude estimator's floor elevations).

A layer is opened when the altitude filter reports a floor whose elevation is at least
``same_floor_m`` away from every known layer's elevation (a new floor), and reused when the
vehicle comes back to a known floor's elevation. Layers are keyed by their own id (0, 1, ...) in
opening order, not by the estimator's floor index (which may shift when a lower floor is found);
:meth:`MultiLayerMap.layer_at_elevation` maps an elevation to its layer. A layer's elevation
follows the estimator's refinements of that floor (e.g. a provisional slab underside replaced by
the surface seen from above) while they stay within ``same_floor_m``. Each grid grows as needed
(:class:`companion.slam.occupancy_grid.OccupancyGrid`). Pure numpy.
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np

from companion.slam.occupancy_grid import OccupancyGrid

log = logging.getLogger(__name__)


@dataclass
class Layer:
    """One floor's map: ``elevation_m`` (up from the take-off floor), the grid, scans integrated."""

    id: int
    elevation_m: float
    grid: OccupancyGrid
    scans: int = 0


class MultiLayerMap:
    """Layers per floor elevation; ``select(elevation_m)`` returns the layer to use (opening one)."""

    def __init__(self, resolution_m: float = 0.05, p_hit: float = 0.7, p_miss: float = 0.4,
                 same_floor_m: float = 1.0, clamp_logodds: float = 6.0, track_hits: bool = True) -> None:
        if same_floor_m <= 0:
            raise ValueError(f"same_floor_m must be positive, got {same_floor_m}")
        self.resolution_m = float(resolution_m)
        self.p_hit, self.p_miss, self.clamp_logodds = float(p_hit), float(p_miss), float(clamp_logodds)
        self.track_hits = bool(track_hits)  # sub-cell hit offsets per cell (OccupancyGrid.track_hits)
        self.same_floor_m = float(same_floor_m)
        self.layers: list[Layer] = []
        self.current: Layer | None = None

    def new_grid(self) -> OccupancyGrid:
        return OccupancyGrid(self.resolution_m, self.p_hit, self.p_miss, self.clamp_logodds, self.track_hits)

    def layer_at_elevation(self, elevation_m: float) -> Layer | None:
        """The known layer nearest ``elevation_m`` if within ``same_floor_m``, else None."""
        best = min(self.layers, key=lambda l: abs(l.elevation_m - elevation_m), default=None)
        if best is None or abs(best.elevation_m - elevation_m) >= self.same_floor_m:
            return None
        return best

    def add_layer(self, elevation_m: float, grid: OccupancyGrid | None = None) -> Layer:
        """Open a layer at ``elevation_m`` (with an existing grid, e.g. a loaded map)."""
        if self.layer_at_elevation(elevation_m) is not None:
            raise ValueError(f"a layer already exists within {self.same_floor_m} m of elevation {elevation_m:.2f} m")
        layer = Layer(len(self.layers), float(elevation_m), grid if grid is not None else self.new_grid())
        self.layers.append(layer)
        log.info("map layer %d opened at elevation %.2f m", layer.id, layer.elevation_m)
        return layer

    def select(self, elevation_m: float, allow_new: bool = True) -> Layer | None:
        """Make the layer of the floor at ``elevation_m`` current: a known one (its elevation
        updated to the estimator's), else a new one when ``allow_new`` (else None, current kept)."""
        layer = self.layer_at_elevation(elevation_m)
        if layer is None:
            if not allow_new:
                log.debug("no map layer near elevation %.2f m (localisation only: none opened)", elevation_m)
                return None
            layer = self.add_layer(elevation_m)
        else:
            layer.elevation_m = float(elevation_m)
        if layer is not self.current:
            log.info("map layer %d current (elevation %.2f m)", layer.id, layer.elevation_m)
        self.current = layer
        return layer

    def __len__(self) -> int:
        return len(self.layers)


def occupancy_percent(grid: OccupancyGrid) -> np.ndarray:
    """nav_msgs/OccupancyGrid data of a grid: (rows, cols) int8, row along +y, col along +x;
    -1 where nothing was observed, else the occupancy probability in percent (0..100)."""
    p = grid.probability()
    out = np.round(p * 100.0).astype(np.int8)
    out[grid.log_odds == 0.0] = -1
    return out
