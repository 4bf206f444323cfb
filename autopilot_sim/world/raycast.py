"""Vectorised ray casting and proximity queries against a compiled building (laser, camera,
aerodynamics, collisions; paper Sect. II and IV).

Rays are given in NED (``z`` down); internally the code works in plan ``(x, y)`` and elevation
``e = -z``. One call handles any number of rays with numpy only (no Python loop per ray); the
loops are over a handful of slabs, primitive types and distance rounds or candidate ranks.

:class:`Raycaster` is the facade; the work is done in modules of one concept each:

1. :mod:`.cast_scene`: the building's primitives prepared once (struct of arrays, lookup tables,
   plan rasters of the large horizontal surfaces).
2. :mod:`.slab_cast`: large horizontal surfaces first, one plane intersection per ray and surface
   in elevation order, with an exact raster-accelerated point-in-region test (:mod:`.region_grid`).
3. :mod:`.cluster_cast` (``cast``, large batches): vertical panels, small horizontal quads,
   cylinders and spheres, culled per cluster of nearby origins (:mod:`.culling`), binned by
   pseudo-angle and tested in rounds of increasing distance with the exact kernels of
   :mod:`.raycast_kernels`. Batches below ``FEW_RAYS`` (a laser scan) take :mod:`.scan_cast`
   instead (the same primitives and kernels in one pass with few numpy calls, quads paired by
   elevation) and ``slab_cast.cast_slabs_few`` (all ray-surface pairs at once): the same hits.
4. :mod:`.camera_cast` (``cast_from``, rays sharing one origin, as a camera frame): per bin of
   azimuth, the candidate primitives sorted by their distance within the bin's wedge; each ray
   tests its bin's candidates in order until the next one is farther than its best hit.
5. :mod:`.ray_hits`: hit attributes (surface code, texture, texture coordinates).
6. :mod:`.proximity_query`: distances from a point to floor, ceiling, walls and anything.

Surface codes (``RayHits.surface``): 0 none, 1 wall (vertical), 2 upward-facing (floor, ground,
tops), 3 downward-facing (ceilings, undersides), 4 outdoor obstacle (trees, box sides).
"""

from __future__ import annotations

import logging

import numpy as np

from autopilot_sim.world.camera_cast import cast_one_origin
from autopilot_sim.world.cast_scene import CastScene
from autopilot_sim.world.cluster_cast import cast_cluster, clusters
from autopilot_sim.world.geometry2d import pseudo_angle
from autopilot_sim.world.primitives import Building
from autopilot_sim.world.proximity import Proximity
from autopilot_sim.world.proximity_query import proximity
from autopilot_sim.world.ray_hits import RayHits, Rays, hit_attributes
from autopilot_sim.world.scan_cast import FEW_RAYS, cast_few
from autopilot_sim.world.slab_cast import cast_slabs, cast_slabs_few

log = logging.getLogger(__name__)

__all__ = ["Raycaster", "RayHits", "pseudo_angle"]


def _directions(dirs_ned) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit directions (x, y, elevation) as contiguous columns from (N, 3) or (3,) NED vectors
    (the columns of a Fortran-ordered (N, 3) array, such as ``(R @ rays.T).T``, are not copied)."""
    d = np.asarray(dirs_ned, dtype=float)
    if d.ndim == 1:
        d = d[None, :]
    if d.ndim != 2 or d.shape[-1] != 3:
        raise ValueError(f"cast: dirs {d.shape} must be (N, 3) (or one direction (3,))")
    dx, dy, dz = (np.ascontiguousarray(d[:, k]) for k in range(3))
    n2 = dx * dx
    n2 += dy * dy
    n2 += dz * dz
    # |n2 - 1| <= 1e-12 (n2 - 1 is exact near 1); NaN fails both tests
    if len(n2) and 1.0 - 1e-12 <= float(n2.min()) and float(n2.max()) <= 1.0 + 1e-12:  # unit, hence finite
        return dx, dy, np.negative(dz)  # elevation up
    if not np.all(np.isfinite(d)):
        raise ValueError("cast: origins and directions must be finite")
    if np.any(~(n2 > 0)):
        raise ValueError("cast: directions must be non-zero")
    norm = np.sqrt(n2)
    return dx / norm, dy / norm, dz / -norm  # elevation up (new arrays: the columns may be views)


class Raycaster:
    """Ray casting and proximity queries against one :class:`Building` (see module docstring).
    ``cluster_radius_m``: rays whose origins are farther apart are cast in separate clusters."""

    def __init__(self, building: Building, cluster_radius_m: float = 0.5):
        self.building = building
        self.cluster_radius_m = float(cluster_radius_m)
        self.scene = CastScene(building)
        log.debug("raycaster: %d panels, %d quads, %d slabs, %d cylinders, %d spheres", len(building.panels),
                  len(building.hquads), len(building.slabs), len(building.cylinders), len(building.spheres))

    def cast(self, origins_ned, dirs_ned, max_range_m: float = 30.0) -> RayHits:
        """First hits of rays from ``origins_ned`` ((N, 3) or (3,), m, NED) along ``dirs_ned``
        ((N, 3) or (3,), normalised here) within ``max_range_m``. Exact float64 for any batch."""
        o = np.asarray(origins_ned, dtype=float)
        if o.ndim == 1:
            o = o[None, :]
        d_shape = np.shape(dirs_ned)
        n = 1 if len(d_shape) == 1 else (d_shape[0] if len(d_shape) == 2 else -1)
        if o.ndim != 2 or o.shape[-1] != 3 or (o.shape[0] not in (1, n)):
            raise ValueError(f"cast: origins {o.shape} and dirs {d_shape} must be (N, 3) (or one origin (3,))")
        if not np.all(np.isfinite(o)):
            raise ValueError("cast: origins and directions must be finite")
        dx, dy, de = _directions(dirs_ned)
        if o.shape[0] == 1:
            ox, oy, oe = float(o[0, 0]), float(o[0, 1]), -float(o[0, 2])
        else:
            ox, oy, oe = (np.ascontiguousarray(o[:, k]) for k in range(3))
            oe = -oe
        rays = Rays(ox, oy, oe, dx, dy, de)
        best_t = np.full(n, np.nextafter(float(max_range_m), np.inf))
        best_type = np.zeros(n, dtype=np.int8)
        best_id = np.zeros(n, dtype=np.int32)
        if n:
            # small batches (a laser scan): few numpy calls, one pass; large ones in rounds
            few = n < FEW_RAYS
            (cast_slabs_few if few else cast_slabs)(self.scene, rays, best_t, best_type, best_id)
            cast = cast_few if few else cast_cluster
            for idx, centre, eps in clusters(self.scene, o, n, self.cluster_radius_m):
                cast(self.scene, rays, idx, centre, eps, best_t, best_type, best_id)
        return hit_attributes(self.scene, rays, best_t, best_type, best_id)

    def cast_from(self, origin_ned, dirs_ned, max_range_m: float = 30.0) -> RayHits:
        """``cast`` for many rays sharing one origin (3,) (a camera frame): the fastest path
        (:mod:`.camera_cast`). The same hits as ``cast``: the same primitives and kernels,
        screened in float32, the hits' ranges and texture coordinates recomputed in float64 (they
        agree with ``cast`` to float64 rounding); a ray passing within about 1e-5 m of an edge may
        see the surface on its other side, and of two coincident surfaces either may be reported."""
        o = np.asarray(origin_ned, dtype=float).reshape(-1)
        if o.shape != (3,) or not np.all(np.isfinite(o)):
            raise ValueError(f"cast_from: origin must be a finite (3,) vector, got {np.shape(origin_ned)}")
        dx, dy, de = _directions(dirs_ned)
        rays = Rays(float(o[0]), float(o[1]), -float(o[2]), dx, dy, de)
        return cast_one_origin(self.scene, rays, float(max_range_m))

    def proximity(self, p_ned) -> Proximity:
        """Distances from a point (NED, m) to the surfaces around it (see ``Proximity``)."""
        return proximity(self.scene, p_ned)
