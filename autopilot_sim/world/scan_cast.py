"""Vertical panels, small horizontal quads, cylinders and spheres for a small batch of rays from
nearby origins (a laser revolution, from one origin or swept from a moving vehicle; paper
Sect. II), with few numpy calls: the same hits as :mod:`.cluster_cast`, whose per-call overhead
dominates for a thousand rays (a scan makes only a few thousand ray-primitive tests).

One pass, no distance rounds:

1. Panels (as compiled), cylinders and spheres: culled by the band of elevations the rays can
   still reach, by plan reach and (outside every solid) by facing; then each meets the rays of
   the pseudo-angle bins its angular interval covers (widened by the cluster's parallax), in one
   exact float64 kernel call per type (:mod:`.raycast_kernels`) and a scatter-min per ray.
2. Horizontal quads, after the panels: only rays whose segment (origin to current best hit)
   crosses a quad's elevation can hit it, so each ray is paired with the run of quads, sorted by
   elevation, inside its elevation span (two binary searches; horizontal beams meet none). When
   that would make too many pairs (many steep rays), the cluster is finished by
   :func:`.cluster_cast.cast_cluster` instead.

Panels and the other primitives come relative to the cluster centre exactly as the culling of
:mod:`.culling` computes them, so the kernels see the same numbers and give the same ``t``.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot_sim.world.cast_scene import CastScene
from autopilot_sim.world.cluster_cast import cast_cluster
from autopilot_sim.world.culling import circle_interval
from autopilot_sim.world.geometry2d import pseudo_angle
from autopilot_sim.world.ray_hits import Rays
from autopilot_sim.world.raycast_kernels import T_CYL, T_PANEL, T_QUAD, T_SPH, cylinder_t, panel_t, quad_t, sphere_t

FEW_RAYS = 2048  # batches below this use this module (larger ones: ``cluster_cast``, in distance rounds)
PAIR_CHUNK = 65536  # ray-primitive pairs per kernel call
QUAD_PAIRS_PER_RAY = 8  # more elevation-band quad pairs than this per ray (plus a floor): binned instead
QUAD_PAIRS_MIN = 4096


class FewRayScene:
    """Per-building arrays for this module: compiled panels as rows (ax, ay, bx, by, zl, zh, nx,
    ny), quads sorted by elevation with their kernel columns, cylinders and spheres as rows."""

    def __init__(self, scene: CastScene):
        ps = scene.panel_sets[False]
        self.panels = np.ascontiguousarray(np.array([ps.a[:, 0], ps.a[:, 1], ps.b[:, 0], ps.b[:, 1], ps.zl, ps.zh,
                                                     ps.nx, ps.ny], dtype=float).reshape(8, len(ps.zl)))
        self.n_quads = len(scene.qz)
        order = np.argsort(scene.qz, kind="stable")
        self.quad_order = order.astype(np.int64)
        self.quad_z = np.ascontiguousarray(scene.qz[order])
        # kernel columns (z, facing, 4 normals (nx, ny), 4 offsets w), z and w absolute
        cols = np.empty((14, self.n_quads))
        cols[0], cols[1] = scene.qz[order], scene.qf[order]
        cols[2:10] = scene.qn_cols[:, order]
        cols[10:14] = scene.qw_cols[:, order]
        self.quad_cols = cols
        self.n_cyl, self.n_sph = len(scene.cr), len(scene.sr)
        self.cyl = np.array([scene.cc[:, 0], scene.cc[:, 1], scene.cr, scene.czl, scene.czh], dtype=float).reshape(5, self.n_cyl)
        self.sph = np.array([scene.sc[:, 0], scene.sc[:, 1], scene.sc[:, 2], scene.sr], dtype=float).reshape(4, self.n_sph)


def few_scene(scene: CastScene) -> FewRayScene:
    """The :class:`FewRayScene` of ``scene``, made on first use."""
    fs = getattr(scene, "_few_ray_scene", None)
    if fs is None:
        fs = scene._few_ray_scene = FewRayScene(scene)
    return fs


def cast_few(scene: CastScene, R: Rays, idx, centre, eps: float, best_t, best_type, best_id) -> None:
    """``cast_cluster`` for a small batch (see module docstring): nearest hits of the vertical
    primitives, quads, cylinders and spheres for the rays ``idx`` (None: all) whose origins lie
    within ``eps`` of ``centre`` (x, y, elevation), kept in (best_t, best_type, best_id) where
    nearer."""
    fs = few_scene(scene)
    whole = idx is None
    dx, dy, de = (R.dx, R.dy, R.de) if whole else (R.dx[idx], R.dy[idx], R.de[idx])
    cx, cy, ce = float(centre[0]), float(centre[1]), float(centre[2])
    off = None
    if eps > 0.0:
        off = tuple((a if whole else a[idx]) - c for a, c in zip((R.ox, R.oy, R.oe), (cx, cy, ce)))
    bt, btype, bid = (best_t, best_type, best_id) if whole else (best_t[idx], best_type[idx], best_id[idx])
    m = len(bt)
    oe = R.oe if isinstance(R.oe, float) or whole else R.oe[idx]
    D = (dx, dy, de)
    rho = np.sqrt(np.maximum(1.0 - de * de, 0.0))  # unit directions: plan length from de
    rise = de * bt
    band = (min(float(rise.min()), 0.0) - 2.0 * eps, max(float(rise.max()), 0.0) + 2.0 * eps)
    n_bins = min(max(2 ** round(math.log2(max(m, 1) / 4 + 1)), 64), 8192)
    rbin = (pseudo_angle(dx, dy) * (n_bins / 4.0)).astype(np.int16)
    np.minimum(rbin, n_bins - 1, out=rbin)
    act = np.argsort(rbin, kind="stable")  # rays in bin order (intp: int32 indexing is slower)
    planar = rho > 1e-12
    if not planar.all():
        act = act[planar[act]]
    reach = bt * rho
    rmax = float(reach.take(act).max()) + eps if len(act) else -math.inf
    bins = _Bins(rbin.take(act), act, n_bins, m)
    cull_back = not scene.maybe_in_solid((cx, cy, ce), eps)
    lo_z, hi_z = band[0], band[1]
    # panels: relative to the centre as the culling computes them
    P = fs.panels
    ax, ay, bx, by = P[0] - cx, P[1] - cy, P[2] - cx, P[3] - cy
    zl, zh = P[4] - ce, P[5] - ce
    ok = (zh >= lo_z) & (zl <= hi_z)
    if cull_back:  # faces turned away from every origin of the cluster
        ok &= P[6] * ax + P[7] * ay <= eps + 1e-9
    k = np.flatnonzero(ok)
    if len(k):
        cols = np.array([ax.take(k), ay.take(k), bx.take(k), by.take(k), zl.take(k), zh.take(k)])
        ax, ay, bx, by = cols[0], cols[1], cols[2].copy(), cols[3].copy()
        cols[2] -= ax  # the edge a -> b
        cols[3] -= ay
        ex, ey = cols[2], cols[3]
        L2 = ex * ex + ey * ey
        with np.errstate(divide="ignore", invalid="ignore"):
            s = np.clip(-(ax * ex + ay * ey) / L2, 0.0, 1.0)
        s[~(L2 > 0)] = 0.0
        dmin = np.hypot(ax + s * ex, ay + s * ey)
        pa = pseudo_angle(np.array([ax, bx]), np.array([ay, by]))
        ccw = ax * by - ay * bx >= 0
        lo, hi = np.where(ccw, pa[0], pa[1]), np.where(ccw, pa[1], pa[0])
        bins.test(T_PANEL, panel_t, cols, k, dmin, lo, hi, eps, rmax, D, off, bt, btype, bid)
    for typ in (T_CYL, T_SPH):
        n = fs.n_cyl if typ == T_CYL else fs.n_sph
        if not n:
            continue
        if typ == T_CYL:
            C = fs.cyl
            Cx, Cy, rad, zl, zh = C[0] - cx, C[1] - cy, C[2], C[3] - ce, C[4] - ce
        else:
            C = fs.sph
            Cx, Cy, rad = C[0] - cx, C[1] - cy, C[3]
            zl, zh = C[2] - rad - ce, C[2] + rad - ce
        Dc = np.hypot(Cx, Cy)
        k = np.flatnonzero((zh >= lo_z) & (zl <= hi_z) & (Dc - rad - eps < max(rmax, 2.0 * eps + 1e-6)))
        if not len(k):
            continue
        Cx, Cy, Dc, rad, zl, zh = Cx[k], Cy[k], Dc[k], rad[k], zl[k], zh[k]
        lo, hi = circle_interval(Cx, Cy, Dc, rad)
        cols = np.array([Cx, Cy, rad, zl, zh] if typ == T_CYL else [Cx, Cy, C[2, k] - ce, rad])
        kern = cylinder_t if typ == T_CYL else sphere_t
        bins.test(typ, kern, cols, k, np.maximum(Dc - rad, 0.0), lo, hi, eps, rmax, D, off, bt, btype, bid)
    if fs.n_quads:
        i, j, tot = _quad_pairs(fs, oe, de, bt, eps)
        if tot > QUAD_PAIRS_PER_RAY * m + QUAD_PAIRS_MIN:  # many steep rays: binned quads instead
            if not whole:
                best_t[idx], best_type[idx], best_id[idx] = bt, btype, bid
            cast_cluster(scene, R, idx, centre, eps, best_t, best_type, best_id)
            return
        if tot:
            cnt = j - i
            r = np.flatnonzero(cnt)
            cnt = cnt.take(r)
            ends = np.cumsum(cnt)
            q = np.arange(tot, dtype=np.int64) + np.repeat(i.take(r) - (ends - cnt), cnt)
            r = np.repeat(r, cnt)
            g = fs.quad_cols[:, q]
            g[0] -= ce
            # edge offsets relative to the centre: w_k - n_k . c
            g[10:14] -= g[2:10:2] * cx + g[3:10:2] * cy
            o = None if off is None else (off[0][r], off[1][r], off[2][r])
            t = quad_t(dx.take(r), dy.take(r), de.take(r), g, o)
            _keep_nearest(T_QUAD, t, r, fs.quad_order.take(q), bt, btype, bid)
    if not whole:
        best_t[idx], best_type[idx], best_id[idx] = bt, btype, bid


def _quad_pairs(fs: FewRayScene, oe, de, bt, eps: float):
    """Per ray, the run ``i..j`` of quads (sorted by elevation) within the elevations its segment
    from the origin to its current best hit spans; and the number of pairs."""
    rise = de * bt
    lo = np.minimum(rise, 0.0)
    lo += oe
    lo -= 2.0 * eps + 1e-9
    hi = np.maximum(rise, 0.0)
    hi += oe
    hi += 2.0 * eps + 1e-9
    hi[de == 0.0] = -np.inf  # level rays never hit a horizontal face
    i = np.searchsorted(fs.quad_z, lo, side="left")
    j = np.searchsorted(fs.quad_z, hi, side="right")
    np.maximum(j, i, out=j)
    return i, j, int((j - i).sum())


class _Bins:
    """The planar rays of a cluster in pseudo-angle bin order, for pairing with primitives."""

    def __init__(self, bin_act, act, n_bins: int, m: int):
        self.act, self.n_bins, self.m = act, n_bins, m
        offs = np.zeros(n_bins + 1, dtype=np.int64)
        np.cumsum(np.bincount(bin_act, minlength=n_bins), out=offs[1:])
        self.offs2 = np.concatenate([offs[:-1], offs + len(act)])  # bins twice, for wrapping intervals
        self._act2 = None

    def test(self, typ, kernel, cols, index, dmin, lo, hi, eps, rmax, D, off, bt, btype, bid) -> None:
        """Primitives (kernel columns ``cols`` (columns, K) relative to the centre, type ids
        ``index``, plan distance bound ``dmin``, pseudo-angle interval ``lo..hi``) against the
        rays of the bins their intervals cover (all rays for those within the cluster's reach)."""
        glob = dmin <= 2.0 * eps + 1e-6
        near = np.flatnonzero(~glob & (dmin < rmax))
        runs_p, runs_n, runs_r = [], [], []
        if glob.any():
            g = np.flatnonzero(glob)
            runs_p.append(g)
            runs_n.append(np.full(len(g), self.m, dtype=np.int64))
            runs_r.append(np.tile(np.arange(self.m), len(g)))
        if len(near) and len(self.act):
            lo_n, hi_n, dn = lo.take(near), hi.take(near), dmin.take(near)
            hi_n = np.where(hi_n < lo_n, hi_n + 4.0, hi_n)
            if eps > 0.0:
                margin = np.arcsin(np.clip(eps / dn, 0.0, 1.0)) + 1e-9
            else:
                margin = 1e-9
            nb = self.n_bins
            blo = np.floor((lo_n - margin) * (nb / 4.0)).astype(np.int64)
            bhi = np.floor((hi_n + margin) * (nb / 4.0)).astype(np.int64)
            neg = blo < 0
            if neg.any():
                blo[neg] += nb
                bhi[neg] += nb
            full = bhi - blo + 1 >= nb
            if full.any():
                blo[full], bhi[full] = 0, nb - 1
            start = self.offs2.take(blo)
            cnt = self.offs2.take(bhi + 1) - start
            tot = int(cnt.sum())
            if tot:
                if int(bhi.max()) >= nb:
                    if self._act2 is None:
                        self._act2 = np.concatenate([self.act, self.act])
                    rays = self._act2
                else:
                    rays = self.act
                ends = np.cumsum(cnt)
                pos = np.arange(tot, dtype=np.int64) + np.repeat(start - (ends - cnt), cnt)
                runs_p.append(near)
                runs_n.append(cnt)
                runs_r.append(rays.take(pos))
        if not runs_p:
            return
        if len(runs_p) == 1:
            p, n, r = runs_p[0], runs_n[0], runs_r[0]
        else:
            p, n, r = np.concatenate(runs_p), np.concatenate(runs_n), np.concatenate(runs_r)
        pr_all, r_all = np.repeat(p, n), r
        for a in range(0, len(r_all), PAIR_CHUNK):
            pr, r = pr_all[a:a + PAIR_CHUNK], r_all[a:a + PAIR_CHUNK]
            o = None if off is None else (off[0][r], off[1][r], off[2][r])
            t = kernel(D[0].take(r), D[1].take(r), D[2].take(r), cols[:, pr], o)
            _keep_nearest(typ, t, r, index.take(pr), bt, btype, bid)


def _keep_nearest(typ, t, r, ids, bt, btype, bid) -> None:
    """Scatter-min of hits ``t`` of rays ``r`` on primitives ``ids`` of type ``typ``."""
    ok = np.flatnonzero(t < bt.take(r))
    if not len(ok):
        return
    r, t = r.take(ok), t.take(ok)
    np.minimum.at(bt, r, t)
    win = np.flatnonzero(t == bt.take(r))
    rw = r.take(win)
    btype[rw] = typ
    bid[rw] = ids.take(ok).take(win)
