"""Vertical panels, small horizontal quads, cylinders and spheres for a batch of rays, by clusters
of nearby origins (any batch: a laser revolution from one origin or swept from a moving vehicle,
rays from scattered origins).

For each cluster the reachable primitives are culled (:mod:`.culling`); the rays are
counting-sorted into bins of a pseudo-angle, so each primitive meets only the rays of the bins
its angular interval covers. Primitives go in rounds of increasing distance: a ray whose best hit
is nearer than a round's inner radius leaves. Large batches use the panels cut into pieces of at
most 1.5 m (tighter intervals and distances), small ones the panels as compiled. Exact float64
intersections per (primitive, run of rays) pair, in cache-sized chunks, then a scatter-min per ray.
Rays whose origins are far apart are cast in clusters of nearby origins.
"""

from __future__ import annotations

import math

import numpy as np

from autopilot_sim.world.cast_scene import CastScene
from autopilot_sim.world.culling import prepare_primitives
from autopilot_sim.world.geometry2d import pseudo_angle
from autopilot_sim.world.ray_hits import Rays
from autopilot_sim.world.raycast_kernels import KERNELS

ROUNDS_FEW_M = (0.0, 3.0, 8.0, math.inf)  # distance rounds for small batches (a laser scan)
ROUNDS_MANY_M = (0.0, 1.5, 3.0, 5.0, 8.0, 13.0, 20.0, math.inf)  # ... and for large ones
MANY_RAYS = 8192
CHUNK = 16384  # pairs per kernel call: keeps the temporaries in cache
PAIR_BUDGET = 600_000  # pairs per cluster when rays do not share a neighbourhood


def clusters(scene: CastScene, o_ned: np.ndarray, n: int, cluster_radius_m: float):
    """Yield (ray indices, centre (x, y, elevation), radius) groups of rays whose origins lie
    within the radius of the centre."""
    O = np.array(o_ned, dtype=float)
    O[:, 2] = -O[:, 2]
    if O.shape[0] == 1 or bool(np.all(O == O[0])):
        yield None, O[0], 0.0  # None: all rays
        return
    centre = O.mean(axis=0)
    eps = float(np.sqrt(((O - centre) ** 2).sum(axis=1).max()))
    if eps <= cluster_radius_m:
        yield None, centre, eps
        return
    keys = np.floor(O / cluster_radius_m).astype(np.int64)
    _, inv = np.unique(keys, axis=0, return_inverse=True)
    inv = inv.ravel()
    order = np.argsort(inv, kind="stable")
    n_groups = int(inv.max()) + 1
    if n_groups <= 32:
        bounds = np.searchsorted(inv[order], np.arange(n_groups + 1))
        for g in range(n_groups):
            idx = order[bounds[g]:bounds[g + 1]]
            yield from _cluster_of(O, idx)
        return
    chunk = max(32, PAIR_BUDGET // max(1, len(scene.pzl) + len(scene.qz) + len(scene.cr) + len(scene.sr)))
    for s in range(0, n, chunk):
        yield from _cluster_of(O, order[s:s + chunk])


def _cluster_of(O, idx):
    c = O[idx].mean(axis=0)
    yield idx, c, float(np.sqrt(((O[idx] - c) ** 2).sum(axis=1).max()))


def cast_cluster(scene: CastScene, R: Rays, idx, centre, eps: float, best_t, best_type, best_id) -> None:
    """Nearest hits of the vertical primitives, quads, cylinders and spheres for the rays ``idx``
    (None: all) whose origins lie within ``eps`` of ``centre`` (x, y, elevation), kept in
    (best_t, best_type, best_id) where nearer (see module docstring)."""
    whole = idx is None
    m = len(best_t) if whole else len(idx)
    D = (R.dx, R.dy, R.de) if whole else (R.dx[idx], R.dy[idx], R.de[idx])
    off = None
    if eps > 0.0:
        off = tuple((a if whole else a[idx]) - c for a, c in zip((R.ox, R.oy, R.oe), centre))
    bt, btype, bid = (best_t, best_type, best_id) if whole else (best_t[idx], best_type[idx], best_id[idx])
    # directions are unit vectors: plan length from the vertical component
    rho = np.sqrt(np.maximum(1.0 - D[2] * D[2], 0.0))
    planar = rho > 1e-12
    all_planar = bool(planar.all())
    n_bins = min(max(2 ** round(math.log2(max(m, 1) / 4 + 1)), 64), 8192)
    rbin = np.minimum((pseudo_angle(D[0], D[1]) * (n_bins / 4.0)).astype(np.int16), n_bins - 1)
    act = np.argsort(rbin, kind="stable")  # rays in bin order, once (intp: int32 indexing is slower)
    if not all_planar:
        act = act[planar[act]]
    everyone = np.arange(m)
    smin = smax = 0.0
    if len(act):  # the slope de / rho grows with de: its extremes are those of de
        de_p = D[2] if all_planar else D[2][planar]
        lo_de, hi_de = float(de_p.min()), float(de_p.max())
        smin, smax = lo_de / math.sqrt(max(1.0 - lo_de * lo_de, 1e-300)), hi_de / math.sqrt(max(1.0 - hi_de * hi_de, 1e-300))
    rho_act, bin_act = rho[act], rbin[act]
    # elevations the rays can still reach (relative to their origins), given their current
    # best hits from the slabs: usually no more than the storey they are in
    rise = D[2] * bt
    band = (min(float(rise.min()), 0.0), max(float(rise.max()), 0.0))
    prims = prepare_primitives(scene, centre, eps, smin, smax, float((bt * rho).max()) + eps, n_bins, m >= MANY_RAYS, band)
    any_glob = any(len(P["glob"]) for P in prims.values())
    rounds = ROUNDS_MANY_M if m >= MANY_RAYS else ROUNDS_FEW_M
    for r_in, r_out in zip(rounds[:-1], rounds[1:]):
        # rays whose best hit is nearer than r_in are done: the sets only shrink
        reach_act = bt[act] * rho_act
        if r_in > 0.0:
            keep = reach_act >= r_in - eps
            act, rho_act, bin_act, reach_act = act[keep], rho_act[keep], bin_act[keep], reach_act[keep]
            if any_glob:
                everyone = everyone[bt[everyone] * rho[everyone] >= r_in - eps]
            if not len(everyone) or (not any_glob and not len(act)):
                break
        offs2 = sr2 = None
        if len(act):
            rmax = float(reach_act.max()) + eps
            # the elevations the active rays can still reach shrink as they find hits
            rise = D[2][act] * (reach_act / rho_act)
            z_lo, z_hi = min(float(rise.min()), 0.0) - 2.0 * eps, max(float(rise.max()), 0.0) + 2.0 * eps
        for typ, P in prims.items():
            g0, g1 = np.searchsorted(P["glob_dmin"], (r_in, r_out))
            if g1 > g0 and len(everyone):
                gj = P["glob"][g0:g1]
                _runs(typ, P, gj, np.full(len(gj), len(everyone)), np.tile(everyone, len(gj)), D, off, bt, btype, bid)
            if not len(act):
                continue
            n0, n1 = np.searchsorted(P["near_dmin"], (r_in, min(r_out, rmax)))
            if n1 <= n0:
                continue
            sel = np.flatnonzero((P["near_zhi"][n0:n1] >= z_lo) & (P["near_zlo"][n0:n1] <= z_hi)) + n0
            if not len(sel):
                continue
            if offs2 is None:
                offs = np.zeros(n_bins + 1, dtype=np.int64)
                np.cumsum(np.bincount(bin_act, minlength=n_bins), out=offs[1:])
                offs2 = np.concatenate([offs[:-1], offs + len(act)])
            start = offs2[P["blo"][sel]]
            cnt = offs2[P["bhi"][sel] + 1] - start
            tot = int(cnt.sum())
            if tot == 0:
                continue
            csum = np.cumsum(cnt)
            pos = np.arange(tot, dtype=np.int64) + np.repeat(start - (csum - cnt), cnt)
            if P["wraps"] and (sr2 is None or len(sr2) == len(act)):
                sr2 = np.concatenate([act, act])  # rays in bin order, twice, for wrapping intervals
            elif sr2 is None:
                sr2 = act
            _runs(typ, P, P["near"][sel], cnt, sr2[pos], D, off, bt, btype, bid)
    if whole:
        best_t[:], best_type[:], best_id[:] = bt, btype, bid
    else:
        best_t[idx], best_type[idx], best_id[idx] = bt, btype, bid


def _runs(typ, P, prims, counts, rays, D, off, bt, btype, bid) -> None:
    """Exact intersections of pairs given as runs: primitive ``prims[k]`` (position in the
    cluster's list ``P``) against the next ``counts[k]`` rays of ``rays``. Runs are grouped
    into cache-sized chunks; primitive data are expanded by ``np.repeat`` (sequential), not
    gathered per pair. Keeps each ray's nearest hit in (bt, btype, bid)."""
    keep = counts > 0
    if not keep.all():
        prims, counts = prims[keep], counts[keep]
    if not len(prims):
        return
    kernel = KERNELS[typ]
    cols = P["cols"]
    csum = np.cumsum(counts)
    total = int(csum[-1])
    if total <= CHUNK:
        bounds = (0, len(prims))
    else:
        ends = np.unique(np.searchsorted(csum, np.arange(CHUNK, total, CHUNK), side="left"))
        bounds = np.concatenate([[0], ends[ends < len(prims) - 1] + 1, [len(prims)]])
    for a, b in zip(bounds[:-1], bounds[1:]):
        p0 = int(csum[a - 1]) if a > 0 else 0
        r = rays[p0:int(csum[b - 1])]
        jj, cc = prims[a:b], counts[a:b]
        g = np.repeat(cols[:, jj], cc, axis=1)  # (columns, pairs): one gather, one expansion
        o = None if off is None else (off[0][r], off[1][r], off[2][r])
        t = kernel(D[0][r], D[1][r], D[2][r], g, o)
        ok = np.flatnonzero(t < bt[r])
        if not len(ok):
            continue
        r, t = r[ok], t[ok]
        j = jj[np.searchsorted(csum[a:b] - p0, ok, side="right")]
        np.minimum.at(bt, r, t)
        win = t == bt[r]
        btype[r[win]] = typ
        bid[r[win]] = P["index"][j[win]]
