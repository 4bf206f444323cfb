"""A building's primitives prepared for ray casting and proximity queries (struct of arrays in
float64, per-primitive surface codes and textures in one lookup table, plan rasters of the large
horizontal surfaces, solids for back-face culling). Built once per :class:`Raycaster`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopilot_sim.world.primitives import SURFACE_NONE, SURFACE_OBSTACLE, Building, HorizontalSurface
from autopilot_sim.world.raycast_kernels import T_CYL, T_NONE, T_PANEL, T_PIECE, T_QUAD, T_SLAB, T_SPH
from autopilot_sim.world.region_grid import RegionGrid, RegionGridSet

PIECE_M = 1.5  # long panels are cut into pieces of at most this length (tighter culling)


@dataclass(frozen=True)
class PanelSet:
    """Vertical panels as arrays: plan ends a, b (M, 2), elevations zl..zh, texture u at a, v
    origin (base elevation), surface kind and texture, outward normal (nx, ny), unit direction
    a -> b (ux, uy) and ``uc``, the texture u at the plan origin: u(p) = uc + p . (ux, uy)."""

    a: np.ndarray
    b: np.ndarray
    zl: np.ndarray
    zh: np.ndarray
    u0: np.ndarray
    base: np.ndarray
    kind: np.ndarray
    tex: np.ndarray
    nx: np.ndarray
    ny: np.ndarray
    ux: np.ndarray
    uy: np.ndarray
    uc: np.ndarray


def split_panels(a, b, u0, piece_m):
    """Cut panels longer than ``piece_m`` into equal pieces: (a, b, u0, source index)."""
    L = np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1])
    k = np.maximum(1, np.ceil(L / piece_m)).astype(np.int64)
    src = np.repeat(np.arange(len(L)), k)
    first = np.repeat(np.cumsum(k) - k, k)
    i = np.arange(len(src)) - first
    f0, f1 = i / k[src], (i + 1) / k[src]
    e = b[src] - a[src]
    pa, pb = a[src] + f0[:, None] * e, a[src] + f1[:, None] * e
    pb = np.where((i + 1 == k[src])[:, None], b[src], pb)  # exact end points
    return pa, pb, u0[src] + f0 * L[src], src


def _panel_set(p, split: bool) -> PanelSet:
    if split:
        a, b, u0, src = split_panels(p.a_xy, p.b_xy, p.u0_m, PIECE_M)
    else:
        a, b, u0, src = p.a_xy.astype(float), p.b_xy.astype(float), p.u0_m.astype(float), np.arange(len(p))
    L = np.maximum(np.hypot(b[:, 0] - a[:, 0], b[:, 1] - a[:, 1]), 1e-12)
    ux, uy = (b[:, 0] - a[:, 0]) / L, (b[:, 1] - a[:, 1]) / L
    return PanelSet(a, b, p.z_lo_m[src].astype(float), p.z_hi_m[src].astype(float), u0, p.base_m[src], p.kind[src],
                    p.texture[src], p.normal_xy[src, 0].copy(), p.normal_xy[src, 1].copy(), ux, uy,
                    u0 - (a[:, 0] * ux + a[:, 1] * uy))


class CastScene:
    """Prepared arrays of one building (see module docstring); attributes are read by the casting
    modules (``cluster_cast``, ``camera_cast``, ``slab_cast``, ``ray_hits``, ``proximity_query``)."""

    def __init__(self, building: Building):
        self.building = building
        p = building.panels
        # the panels as compiled (few primitives: cheap per cast, for small batches) and cut into
        # pieces (tighter culling, for large batches)
        self.panel_sets = {False: _panel_set(p, False), True: _panel_set(p, True)}
        ps = self.panel_sets[False]
        # the compiled panels' columns as contiguous arrays (gathered per hit by the camera path)
        self.panel_cols = {name: np.ascontiguousarray(c, dtype=float) for name, c in (
            ("ax", ps.a[:, 0]), ("ay", ps.a[:, 1]), ("bx", ps.b[:, 0]), ("by", ps.b[:, 1]), ("uc", ps.uc),
            ("ux", ps.ux), ("uy", ps.uy), ("base", ps.base))}
        self.pzl, self.pzh = p.z_lo_m, p.z_hi_m
        ex, ey = p.b_xy[:, 0] - p.a_xy[:, 0], p.b_xy[:, 1] - p.a_xy[:, 1]
        self.prox_panels = (p.a_xy[:, 0].copy(), p.a_xy[:, 1].copy(), ex, ey, 1.0 / np.maximum(ex * ex + ey * ey, 1e-18))
        q = building.hquads
        c = q.corners_xy.astype(float)
        self.qc, self.qc_next = c, np.roll(c, -1, axis=1)
        e = self.qc_next - c
        nrm = np.stack([e[..., 1], -e[..., 0]], axis=-1)  # outward normals of CCW quads
        nrm /= np.maximum(np.linalg.norm(nrm, axis=-1, keepdims=True), 1e-12)
        self.qn, self.qw = nrm, np.einsum("qkd,qkd->qk", nrm, c)
        # the same as rows (edge normals n0x, n0y, n1x, ... and offsets), for the culling
        self.qn_cols = np.ascontiguousarray(nrm.reshape(len(c), 8).T)
        self.qw_cols = np.ascontiguousarray(self.qw.T)
        self.qctr = c.mean(axis=1) if len(c) else np.zeros((0, 2))
        self.qrad = np.linalg.norm(c - self.qctr[:, None, :], axis=-1).max(axis=1) if len(c) else np.zeros(0)
        self.qz, self.qf = q.z_m.astype(float), q.facing.astype(float)
        cy = building.cylinders
        self.cc, self.cr, self.czl, self.czh = cy.center_xy, cy.radius_m, cy.z_lo_m, cy.z_hi_m
        sp = building.spheres
        self.sc, self.sr = sp.center, sp.radius_m
        self._init_slabs(building)
        self._init_solids(building)
        self._init_luts(building)

    def _init_slabs(self, building: Building) -> None:
        self.slabs: list[HorizontalSurface] = list(building.slabs)
        self.grids = [RegionGrid(s.outline, s.holes) for s in self.slabs]
        self.grid_set = RegionGridSet(self.grids)
        self.slab_z = np.array([s.z_m for s in self.slabs], dtype=float)
        self.slab_up = np.array([s.facing > 0 for s in self.slabs], dtype=bool)
        self.up_order = [int(i) for i in np.argsort(-self.slab_z) if self.slab_up[i]]  # for rays going down
        self.down_order = [int(i) for i in np.argsort(self.slab_z) if not self.slab_up[i]]  # for rays going up
        self.slab_tex = np.array([s.texture for s in self.slabs], dtype=np.int16)
        self.slab_face = np.array([s.facing for s in self.slabs], dtype=float)
        self.slab_kind = np.array([s.kind for s in self.slabs], dtype=np.int8)
        ea, eb, first = [], [], []
        for s in self.slabs:
            first.append(sum(len(x) for x in ea))
            for poly in (s.outline,) + tuple(s.holes):
                ea.append(poly)
                eb.append(np.roll(poly, -1, axis=0))
        self.edge_a, self.edge_b = np.concatenate(ea), np.concatenate(eb)
        self.slab_first_edge = np.array(first, dtype=np.int64)
        od = building.outdoor
        self.outdoor_grid = RegionGrid(np.asarray(od.polygon, float), (), max_cells=256) if od is not None else None

    def _init_solids(self, building: Building) -> None:
        so = building.solids
        sc = so.footprint
        se = np.roll(sc, -1, axis=1) - sc
        sn = np.stack([se[..., 1], -se[..., 0]], axis=-1)
        sn /= np.maximum(np.linalg.norm(sn, axis=-1, keepdims=True), 1e-12)
        self.solid_n, self.solid_w = sn, np.einsum("skd,skd->sk", sn, sc)
        self._solid_nx, self._solid_ny = np.ascontiguousarray(sn[..., 0]), np.ascontiguousarray(sn[..., 1])
        self.solid_zl, self.solid_zh = so.z_lo_m, so.z_hi_m
        fl = list(building.floors)
        ranges = [(fl[0].elevation_m - 1.0, fl[0].elevation_m)]  # the ground slab (and below)
        for k, f in enumerate(fl):
            top = fl[k + 1].elevation_m if k + 1 < len(fl) else f.ceiling_elevation_m + building.roof_thickness_m
            ranges.append((f.ceiling_elevation_m, top))
        if building.outdoor is not None:
            g = building.outdoor.ground_elevation_m
            ranges.append((g - 1.0, g))
        self.slab_ranges = np.array(ranges, dtype=float)

    def _init_luts(self, b: Building) -> None:
        """Surface code and texture of every primitive of every type in one table: entry
        ``lut_off[type] + id`` (type T_NONE, no hit, has surface 0 and texture -1)."""
        parts = {
            T_NONE: (np.array([SURFACE_NONE]), np.array([-1])),
            T_PANEL: (self.panel_sets[False].kind, self.panel_sets[False].tex),
            T_QUAD: (b.hquads.kind, b.hquads.texture),
            T_SLAB: (self.slab_kind, self.slab_tex),
            T_CYL: (np.full(len(b.cylinders), SURFACE_OBSTACLE), b.cylinders.texture),
            T_SPH: (np.full(len(b.spheres), SURFACE_OBSTACLE), b.spheres.texture),
            T_PIECE: (self.panel_sets[True].kind, self.panel_sets[True].tex),
        }
        off, surf, tex, n = [], [], [], 0
        for typ in range(T_PIECE + 1):
            k, t = parts[typ]
            off.append(n)
            surf.append(np.asarray(k, dtype=np.int8))
            tex.append(np.asarray(t, dtype=np.int16))
            n += len(k)
        self.lut_off = np.array(off, dtype=np.int64)
        self.lut_surface = np.concatenate(surf)
        self.lut_texture = np.concatenate(tex)

    def maybe_in_solid(self, c, eps: float) -> bool:
        """True unless the ball of radius ``eps`` around ``c`` (x, y, elevation) is certainly
        outside every solid (walls, boxes, slabs, trees): then a ray from it can only hit faces
        from their front, and back faces can be culled."""
        x, y, e = float(c[0]), float(c[1]), float(c[2])
        r = self.slab_ranges
        if np.any((e >= r[:, 0] - eps) & (e <= r[:, 1] + eps)):
            return True  # at the height of a slab (its plan extent not considered: conservative)
        if len(self.solid_zl):
            zin = (e >= self.solid_zl - eps) & (e <= self.solid_zh + eps)
            if zin.any():
                d = self._solid_nx * x
                d += self._solid_ny * y
                if np.any((d <= self.solid_w + eps).all(axis=1) & zin):
                    return True
        if len(self.cr):
            d = np.hypot(self.cc[:, 0] - x, self.cc[:, 1] - y)
            if np.any((d <= self.cr + eps) & (e >= self.czl - eps) & (e <= self.czh + eps)):
                return True
        if len(self.sr) and np.any(np.linalg.norm(self.sc - (x, y, e), axis=1) <= self.sr + eps):
            return True
        return False
