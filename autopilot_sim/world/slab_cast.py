"""Large horizontal surfaces first (floors, ceilings, roofs, ground): one plane intersection per
ray and surface, planes in elevation order (up-facing ones from the top for rays going down,
down-facing ones from the bottom for rays going up), so most rays stop at the first plane; the
point-in-region test uses each surface's :class:`RegionGrid`.
"""

from __future__ import annotations

import numpy as np

from autopilot_sim.world.cast_scene import CastScene
from autopilot_sim.world.ray_hits import Rays, take
from autopilot_sim.world.raycast_kernels import T_MIN, T_SLAB


def cast_slabs(scene: CastScene, R: Rays, best_t, best_type, best_id) -> None:
    """Nearest slab hit of every ray, kept in (best_t, best_type, best_id) where it is nearer."""
    e_lo, e_hi = (R.oe, R.oe) if isinstance(R.oe, float) else (float(R.oe.min()), float(R.oe.max()))
    for going_down, order in ((True, scene.up_order), (False, scene.down_order)):
        active = np.flatnonzero(R.de < 0) if going_down else np.flatnonzero(R.de > 0)
        for k in order:
            if not len(active):
                break
            z = scene.slab_z[k]
            if (going_down and z >= e_hi) or (not going_down and z <= e_lo):
                continue  # behind every origin
            # (np.compress and take: boolean-mask indexing is several times slower)
            t = (z - take(R.oe, active)) / R.de.take(active)
            ahead = t > T_MIN
            cand = ahead & (t < best_t.take(active))
            ci = np.compress(cand, active)
            tc = np.compress(cand, t)
            hit = scene.grids[k].contains(take(R.ox, ci) + tc * R.dx.take(ci), take(R.oy, ci) + tc * R.dy.take(ci))
            hi = np.compress(hit, ci)
            best_t[hi], best_type[hi], best_id[hi] = np.compress(hit, tc), T_SLAB, k
            # a ray leaves when it hit, or when this plane is already beyond its best hit
            keep = ~ahead
            keep[np.compress(~hit, np.flatnonzero(cand))] = True
            active = np.compress(keep, active)


def cast_slabs_few(scene: CastScene, R: Rays, best_t, best_type, best_id) -> None:
    """``cast_slabs`` for a small batch (a laser scan): every (non-level ray, surface) pair at
    once, with the surfaces' rasters in one table; the same ray parameters (of coincident
    surfaces, either may be reported)."""
    nz = np.flatnonzero(R.de != 0.0)  # level rays meet no horizontal surface
    if not len(nz) or not len(scene.slab_z):
        return
    de = R.de.take(nz)
    oe = take(R.oe, nz)
    T = (scene.slab_z[None, :] - (oe if isinstance(oe, float) else oe[:, None])) / de[:, None]
    # facing the ray (up-facing surfaces for rays going down), ahead of it and nearer than its best
    ok = scene.slab_up[None, :] == (de < 0.0)[:, None]
    ok &= T > T_MIN
    ok &= T < best_t.take(nz)[:, None]
    r, k = np.nonzero(ok)
    if not len(r):
        return
    t = T[r, k]
    ri = nz.take(r)
    hit = scene.grid_set.contains(k, take(R.ox, ri) + t * R.dx.take(ri), take(R.oy, ri) + t * R.dy.take(ri))
    h = np.flatnonzero(hit)
    if not len(h):
        return
    M = np.full(T.shape, np.inf)
    M[r.take(h), k.take(h)] = t.take(h)
    j = M.argmin(axis=1)
    tb = M[np.arange(len(nz)), j]
    g = np.flatnonzero(tb < np.inf)
    rr = nz.take(g)
    best_t[rr], best_type[rr], best_id[rr] = tb.take(g), T_SLAB, j.take(g)
