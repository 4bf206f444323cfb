"""Rays and their first hits: the ray batch as contiguous columns, and the per-ray hit attributes
(range, surface code, texture, texture coordinates) computed from the nearest primitive found.

Surface codes (``RayHits.surface``): 0 none, 1 wall (vertical), 2 upward-facing (floor, ground,
tops), 3 downward-facing (ceilings, undersides), 4 outdoor obstacle (trees, box sides).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopilot_sim.world.cast_scene import CastScene
from autopilot_sim.world.raycast_kernels import T_CYL, T_NONE, T_PANEL, T_PIECE, T_SPH


@dataclass(frozen=True)
class RayHits:
    """First hits of N rays. ``range_m`` (inf: nothing within max range), ``surface`` (int8 code),
    ``texture`` (int16 catalogue index, -1 none), ``u_m``/``v_m`` texture coordinates: on a wall,
    distance along it and height above its floor; on horizontal surfaces, plan x and y."""

    range_m: np.ndarray
    surface: np.ndarray
    texture: np.ndarray
    u_m: np.ndarray
    v_m: np.ndarray

    def __len__(self) -> int:
        return len(self.range_m)


@dataclass(frozen=True)
class Rays:
    """Rays as contiguous columns: origin (x, y, elevation), floats when shared by all rays, and
    unit direction (x, y, elevation)."""

    ox: float | np.ndarray
    oy: float | np.ndarray
    oe: float | np.ndarray
    dx: np.ndarray
    dy: np.ndarray
    de: np.ndarray


def take(a, idx):
    """a[idx] for an array, a itself for a scalar shared by all rays."""
    return a if isinstance(a, float) else a[idx]


def hit_attributes(scene: CastScene, R: Rays, best_t, best_type, best_id) -> RayHits:
    """Hit attributes of rays ``R`` whose nearest hits are the primitives (type, id) at ray
    parameters ``best_t`` (type T_NONE: no hit)."""
    hit = best_type != T_NONE
    rng = np.where(hit, best_t, np.inf)
    lut = scene.lut_off.take(best_type)
    lut += best_id
    surface, texture = scene.lut_surface.take(lut), scene.lut_texture.take(lut)
    t = np.where(hit, best_t, 0.0)
    x = R.ox + t * R.dx
    y = R.oy + t * R.dy
    u = np.where(hit, x, 0.0)  # horizontal surfaces: plan x, y
    v = np.where(hit, y, 0.0)
    present = np.bincount(best_type, minlength=T_PIECE + 1)
    for typ in (T_PANEL, T_PIECE, T_CYL, T_SPH):
        if not present[typ]:
            continue
        s = np.flatnonzero(best_type == typ)
        j = best_id.take(s).astype(np.intp)  # (int32 fancy indices are several times slower)
        xs, ys = x[s], y[s]
        e = take(R.oe, s) + t[s] * R.de[s]
        if typ in (T_PANEL, T_PIECE):
            ps = scene.panel_sets[typ == T_PIECE]
            u[s] = ps.uc[j] + xs * ps.ux[j] + ys * ps.uy[j]
            v[s] = e - ps.base[j]
        else:
            b = scene.building
            if typ == T_CYL:
                cxy, rad, base = scene.cc[j], scene.cr[j], b.cylinders.base_m[j]
            else:
                cxy, rad, base = scene.sc[j, :2], scene.sr[j], b.spheres.base_m[j]
            u[s] = np.arctan2(ys - cxy[:, 1], xs - cxy[:, 0]) * rad
            v[s] = e - base
    return RayHits(range_m=rng, surface=surface, texture=texture, u_m=u, v_m=v)
