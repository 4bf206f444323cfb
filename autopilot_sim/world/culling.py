"""Culling of primitives for a cluster of rays whose origins lie within a small ball (one origin
for a camera frame; a laser revolution swept from a moving vehicle): only the primitives that some
ray of the cluster can reach (plan range; elevation given the rays' slopes and the band of
elevations their segments span; faces turned away from every origin; up-facing quads above every
origin and down-facing ones below), relative to the cluster centre, sorted by plan distance, with
the range of pseudo-angle bins that each one covers as seen from the cluster (widened by the
cluster's parallax). Quads, cylinders and spheres take the interval of their bounding circle;
the kernels' columns of a type are kept as one (columns, primitives) array.
"""

from __future__ import annotations

import numpy as np

from autopilot_sim.world.cast_scene import CastScene
from autopilot_sim.world.geometry2d import pseudo_angle, segment_distance_to_origin
from autopilot_sim.world.raycast_kernels import T_CYL, T_PANEL, T_PIECE, T_QUAD, T_SPH


def prepare_primitives(scene: CastScene, c, eps: float, smin: float, smax: float, reach_max: float, n_bins: int,
                       split: bool, band: tuple[float, float]) -> dict[int, dict]:
    """Per-cluster primitive data relative to the centre ``c`` (x, y, elevation): only the
    primitives that some ray of the cluster can reach (plan range, and elevation given the
    rays' slopes in [smin, smax] and the band of elevations ``band`` their segments span
    relative to their origins), sorted by distance, with their bin ranges."""
    out = {}
    cx, cy, ce = float(c[0]), float(c[1]), float(c[2])
    cull_back = not scene.maybe_in_solid(c, eps)

    def reachable(dmin, dmax, zlo, zhi):
        # the slopes bound what the non-vertical rays reach; primitives near enough to be
        # global (tested against every ray, vertical ones included) are always kept
        dlo, dhi = np.maximum(dmin - eps, 0.0), dmax + eps
        z_lo = np.minimum(dlo * smin, dhi * smin) - eps
        z_hi = np.maximum(dlo * smax, dhi * smax) + eps
        ok = (dmin - eps < reach_max) & (zhi >= z_lo) & (zlo <= z_hi)
        ok &= (zhi >= band[0] - 2.0 * eps) & (zlo <= band[1] + 2.0 * eps)
        near = dmin <= 2.0 * eps + 1e-6
        return np.flatnonzero(ok | (near & (zhi >= band[0] - 2.0 * eps) & (zlo <= band[1] + 2.0 * eps)))

    ps = scene.panel_sets[split]
    if len(ps.zl):
        ax, ay = ps.a[:, 0] - cx, ps.a[:, 1] - cy
        bx, by = ps.b[:, 0] - cx, ps.b[:, 1] - cy
        dmin = segment_distance_to_origin(ax, ay, bx, by)
        dmax = np.maximum(np.hypot(ax, ay), np.hypot(bx, by))
        zl, zh = ps.zl - ce, ps.zh - ce
        k = reachable(dmin, dmax, zl, zh)
        if cull_back and len(k):  # faces turned away from every origin of the cluster
            k = k[ps.nx[k] * ax[k] + ps.ny[k] * ay[k] <= eps + 1e-9]
        if len(k):
            ax, ay, bx, by = ax[k], ay[k], bx[k], by[k]
            cr = ax * by - ay * bx
            pA, pB = pseudo_angle(ax, ay), pseudo_angle(bx, by)
            lo, hi = np.where(cr >= 0, pA, pB), np.where(cr >= 0, pB, pA)
            cols = (ax, ay, bx - ax, by - ay, zl[k], zh[k])
            out[T_PIECE if split else T_PANEL] = finish_primitives(k, cols, dmin[k], lo, hi, eps, n_bins, zl[k], zh[k], dmax[k])
    if len(scene.qz):
        z = scene.qz - ce
        dc = np.hypot(scene.qctr[:, 0] - cx, scene.qctr[:, 1] - cy)
        dlo = np.maximum(dc - scene.qrad, 0.0)
        k = reachable(dlo, dc + scene.qrad, z, z)
        if len(k):  # an up-facing quad above every origin (or down-facing below) is never hit
            fk, zk = scene.qf[k], z[k]
            k = k[~(((fk > 0) & (zk > eps)) | ((fk < 0) & (zk < -eps)))]
        if len(k):
            # the quad's bounding circle (centre, radius): a distance bound and an angular
            # interval as for a cylinder (looser than the corners', much cheaper)
            Cx, Cy = scene.qctr[k, 0] - cx, scene.qctr[k, 1] - cy
            lo, hi = circle_interval(Cx, Cy, dc[k], scene.qrad[k])
            cols = np.empty((14, len(k)))
            cols[0], cols[1] = z[k], scene.qf[k]
            cols[2:10] = scene.qn_cols[:, k]
            # edge offsets relative to the centre: w_k - n_k . c
            cols[10:14] = scene.qw_cols[:, k] - (scene.qn_cols[0::2, k] * cx + scene.qn_cols[1::2, k] * cy)
            out[T_QUAD] = finish_primitives(k, cols, dlo[k], lo, hi, eps, n_bins, z[k], z[k], dc[k] + scene.qrad[k])
    for typ in (T_CYL, T_SPH):
        if typ == T_CYL:
            if not len(scene.cr):
                continue
            cxy, rad, zl, zh = scene.cc, scene.cr, scene.czl - ce, scene.czh - ce
        else:
            if not len(scene.sr):
                continue
            cxy, rad = scene.sc[:, :2], scene.sr
            zl, zh = scene.sc[:, 2] - rad - ce, scene.sc[:, 2] + rad - ce
        Cx, Cy = cxy[:, 0] - cx, cxy[:, 1] - cy
        Dc = np.hypot(Cx, Cy)
        k = reachable(np.maximum(Dc - rad, 0.0), Dc + rad, zl, zh)
        if not len(k):
            continue
        Cx, Cy, Dc, rad, zl, zh = Cx[k], Cy[k], Dc[k], rad[k], zl[k], zh[k]
        lo, hi = circle_interval(Cx, Cy, Dc, rad)
        cols = (Cx, Cy, rad, zl, zh) if typ == T_CYL else (Cx, Cy, scene.sc[k, 2] - ce, rad)
        out[typ] = finish_primitives(k, cols, np.maximum(Dc - rad, 0.0), lo, hi, eps, n_bins, zl, zh, Dc + rad)
    return out


def circle_interval(Cx, Cy, Dc, rad):
    """Pseudo-angle interval (lo, hi) of the directions from the centre that meet a disc of
    radius ``rad`` centred at (Cx, Cy), ``Dc`` from the centre."""
    alpha = np.arcsin(np.clip(rad / np.maximum(Dc, 1e-12), 0.0, 1.0))
    ca, sa = np.cos(alpha), np.sin(alpha)
    lo = pseudo_angle(Cx * ca + Cy * sa, -Cx * sa + Cy * ca)
    hi = pseudo_angle(Cx * ca - Cy * sa, Cx * sa + Cy * ca)
    return lo, hi


def finish_primitives(index, cols, dmin, lo, hi, eps, n_bins, zlo, zhi, dmax):
    """Culling data of one primitive type for a cluster of radius ``eps``. ``index`` maps the
    reachable primitives (whose data ``cols``, ``dmin``, ``lo``, ``hi`` are given) to the type's
    arrays (``cols``: the kernel's columns, kept as one (columns, primitives) float64 array)
    arrays. ``glob`` lists those near enough to the cluster to be tested against every ray and
    ``near`` the others, each sorted by plan distance (``*_dmin``); a ``near`` primitive's
    pseudo-angle interval (widened by the cluster's parallax) gives its bin range ``blo..bhi``
    (``bhi`` may exceed ``n_bins - 1`` when the interval wraps past bin 0). ``dmin``, ``dmax``
    (plan distance bounds from the centre) and ``zlo``, ``zhi`` (elevations relative to it) are
    kept by position too."""
    order = np.argsort(dmin, kind="stable")
    is_glob = dmin[order] <= 2.0 * eps + 1e-6
    gi, ni = order[is_glob], order[~is_glob]
    dn = dmin[ni]
    with np.errstate(divide="ignore", invalid="ignore"):
        margin = np.arcsin(np.clip(eps / np.maximum(dn, 1e-12), 0.0, 1.0)) + 1e-9
    lo_n, hi_n = lo[ni], hi[ni]
    hi_n = np.where(hi_n < lo_n, hi_n + 4.0, hi_n)
    blo = np.floor((lo_n - margin) * (n_bins / 4.0)).astype(np.int64)
    bhi = np.floor((hi_n + margin) * (n_bins / 4.0)).astype(np.int64)
    shift = np.where(blo < 0, n_bins, 0)
    blo, bhi = blo + shift, bhi + shift
    full = bhi - blo + 1 >= n_bins
    blo, bhi = np.where(full, 0, blo), np.where(full, n_bins - 1, bhi)
    return {"index": index, "cols": np.ascontiguousarray(np.asarray(cols, dtype=float)),
            "glob": gi.astype(np.int64), "glob_dmin": dmin[gi], "near": ni.astype(np.int64), "near_dmin": dn,
            "near_zlo": np.asarray(zlo, float)[ni], "near_zhi": np.asarray(zhi, float)[ni],
            "blo": blo, "bhi": bhi, "wraps": bool(len(bhi)) and int(bhi.max()) >= n_bins,
            "dmin": np.asarray(dmin, float), "dmax": np.asarray(dmax, float),
            "zlo": np.asarray(zlo, float), "zhi": np.asarray(zhi, float)}
