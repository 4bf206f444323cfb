"""Ray casting for many rays that share one origin (a camera frame; paper Sect. II-C): the same
hits as the general caster, organised per azimuth, screened in float32.

A ray's plan direction decides which vertical primitives it can meet, so the rays are binned by
the pseudo-angle of their plan direction (``N_BINS`` bins over the full turn, one or two columns
of the 376-px camera each) and sorted by bin, then by their vertical direction component (the
camera casts its pixels column by column, bottom to top, so the adaptive sort finds them nearly
in order). For every bin
that holds rays, the reachable primitives (:mod:`.culling`, with the origin as the cluster
centre) that cross the bin's wedge are its candidates, sorted by a lower bound of their plan
distance within the wedge (:mod:`.camera_candidates`). A candidate at plan distances ``d0..d1``
with relative elevations ``zl..zh`` can only be met by rays whose slope lies in
``[min(zl/d0, zl/d1), max(zh/d0, zh/d1)]``: with the rays sorted, one run of the bin's rays.

The large horizontal surfaces are intersected first (planes in elevation order, raster
point-in-region test). Then, rank by rank, each bin's next candidate is tested with the exact
kernels of :mod:`.raycast_kernels` against its run of rays; a bin leaves when its next candidate
is beyond the farthest best hit of its rays (a ray looking at a plain wall tests one candidate,
one looking at the floor in front of it none).

Both stages run in float32 on the sorted rays (half the memory traffic of float64); the ray
parameter of the hit each ray ends with is then recomputed in float64 from the same formula as
the general caster, so ranges and texture coordinates agree with ``cast`` to float64 rounding.
float32 can only change which surface is hit for a ray passing within about 1e-5 m of an edge.
Vertical rays (no azimuth) go to the general caster.
"""

from __future__ import annotations

import numpy as np

from autopilot_sim.world.camera_candidates import N_BINS, candidates
from autopilot_sim.world.cast_scene import CastScene
from autopilot_sim.world.cluster_cast import cast_cluster
from autopilot_sim.world.culling import prepare_primitives
from autopilot_sim.world.geometry2d import pseudo_angle
from autopilot_sim.world.ray_hits import RayHits, Rays, hit_attributes
from autopilot_sim.world.raycast_kernels import KERNELS, T_CYL, T_MIN, T_NONE, T_PANEL, T_QUAD, T_SLAB, T_SPH
from autopilot_sim.world.slab_cast import cast_slabs

_F = np.float32
_WIDEN, _WIDEN_M = 1.0 + 1e-6, 1e-6  # float32 reaches are widened by this (relative, m)


def cast_one_origin(scene: CastScene, R: Rays, max_range_m: float) -> RayHits:
    """First hits of rays ``R`` (one origin, given as floats; float64 unit directions) within
    ``max_range_m``."""
    n = len(R.dx)
    typ = np.zeros(n, dtype=np.int8)
    ids = np.zeros(n, dtype=np.int32)
    if not n:
        return hit_attributes(scene, R, np.zeros(0), typ, ids)
    lim = 1.0 - 1e-12  # |de| beyond it: no azimuth (or almost)
    vertical = ()
    if not -lim < float(R.de.min()) <= float(R.de.max()) < lim:
        vertical = np.flatnonzero(~(np.abs(R.de) < lim))
    _cast_sorted(scene, R, max_range_m, vertical if len(vertical) else None, typ, ids)
    hits = _exact_hits(scene, R, typ, ids, max_range_m)
    if len(vertical):  # no azimuth (or almost): the general caster
        sub = Rays(R.ox, R.oy, R.oe, R.dx[vertical], R.dy[vertical], R.de[vertical])
        vt, vtyp, vid = np.full(len(vertical), np.nextafter(max_range_m, np.inf)), typ[vertical], ids[vertical]
        cast_slabs(scene, sub, vt, vtyp, vid)
        cast_cluster(scene, sub, None, np.array([R.ox, R.oy, R.oe]), 0.0, vt, vtyp, vid)
        hv = hit_attributes(scene, sub, vt, vtyp, vid)
        for a, b in zip((hits.range_m, hits.surface, hits.texture, hits.u_m, hits.v_m),
                        (hv.range_m, hv.surface, hv.texture, hv.u_m, hv.v_m)):
            a[vertical] = b
    return hits


def _cast_sorted(scene: CastScene, R: Rays, max_range_m: float, vertical, typ, ids) -> None:
    """Nearest primitive (type ``typ``, id ``ids``) of every non-vertical ray, in float32 on the
    rays sorted by bin and slope (see module docstring)."""
    n = len(R.dx)
    dx, dy, de = R.dx.astype(_F), R.dy.astype(_F), R.de.astype(_F)
    # bins from float32 directions: a ray put in a neighbouring bin by rounding (1e-7 of a turn)
    # still meets its candidates, the wedges being widened by more than that
    b = np.minimum((pseudo_angle(dx, dy) * _F(N_BINS / 4.0)).astype(np.int64), N_BINS - 1)
    if vertical is not None:
        b[vertical] = N_BINS  # a bin of their own, after all the others
    key = b * 4.0
    key += R.de
    key += 1.0  # the vertical component in [-1, 1] grows with the slope
    perm = np.argsort(key, kind="stable")  # adaptive: a camera frame comes in long sorted runs
    key = key[perm]
    dx, dy, de = dx.take(perm), dy.take(perm), de.take(perm)
    rho = np.sqrt(dx * dx + dy * dy)
    counts = np.bincount(b, minlength=N_BINS + 1)[:N_BINS]
    m = int(counts.sum())  # the non-vertical rays come first
    bt = np.full(n, _F(max_range_m), dtype=_F)
    btype = np.zeros(n, dtype=np.int8)
    bid = np.zeros(n, dtype=np.int32)
    _slabs(scene, R.ox, R.oy, R.oe, dx[:m], dy[:m], de[:m], bt, btype, bid)
    roff = np.zeros(N_BINS + 1, dtype=np.int64)
    np.cumsum(counts, out=roff[1:])
    occ = np.flatnonzero(counts)
    if len(occ):
        # slopes from the float64 keys: the first and last ray of each bin bound its slopes
        de_lo = key[roff[occ]] - 4.0 * occ - 1.0
        de_hi = key[roff[occ + 1] - 1] - 4.0 * occ - 1.0
        s_lo = np.full(N_BINS, np.inf)
        s_hi = np.full(N_BINS, -np.inf)
        r_hi = np.full(N_BINS, -1.0)
        s_lo[occ] = de_lo / np.sqrt(np.maximum(1.0 - de_lo * de_lo, 1e-300))
        s_hi[occ] = de_hi / np.sqrt(np.maximum(1.0 - de_hi * de_hi, 1e-300))
        r_hi[occ] = np.maximum.reduceat(bt[:m] * rho[:m], roff[occ]) * _WIDEN + _WIDEN_M
        rise = de[:m] * bt[:m]
        band = (min(float(rise.min()), 0.0) - _WIDEN_M, max(float(rise.max()), 0.0) + _WIDEN_M)
        centre = np.array([R.ox, R.oy, R.oe])
        prims = prepare_primitives(scene, centre, 0.0, float(s_lo[occ].min()), float(s_hi[occ].max()),
                                   float(r_hi.max()), N_BINS, False, band)
        cand = candidates(prims, key, s_lo, s_hi, r_hi)
        if cand is not None:
            cols32 = {k: P["cols"].astype(_F) for k, P in prims.items()}
            _test_candidates(prims, cols32, cand, roff, counts, r_hi, dx, dy, de, rho, bt, btype, bid)
    typ[perm], ids[perm] = btype, bid  # back to the callers' order


def _slabs(scene: CastScene, ox: float, oy: float, oe: float, dx, dy, de, bt, btype, bid) -> None:
    """The large horizontal surfaces for rays from one origin (``cast_slabs`` in float32)."""
    initial = bt[0]  # every ray's best so far: the range
    for going_down, order in ((True, scene.up_order), (False, scene.down_order)):
        act = np.flatnonzero(de < 0) if going_down else np.flatnonzero(de > 0)
        first = True  # no hit yet on this side (the rays of the two sides are disjoint)
        for k in order:
            if not len(act):
                break
            z = float(scene.slab_z[k])
            if (going_down and z >= oe) or (not going_down and z <= oe):
                continue  # behind the origin
            # (np.compress and take: boolean-mask indexing is several times slower)
            t = (z - oe) / de.take(act)
            near = t < (initial if first else bt.take(act))  # a ray leaves when the plane is beyond its best hit
            first = False
            near &= t > T_MIN
            ci, tc = np.compress(near, act), np.compress(near, t)
            x = dx.take(ci)
            x *= tc
            x += ox
            y = dy.take(ci)
            y *= tc
            y += oy
            hit = scene.grids[k].contains(x, y)
            hi = np.compress(hit, ci)
            bt[hi], btype[hi], bid[hi] = np.compress(hit, tc), T_SLAB, k
            act = np.compress(~hit, ci)


def _test_candidates(prims, cols32, cand, roff, counts, r_hi, dx, dy, de, rho, bt, btype, bid) -> None:
    """Rank by rank, every bin's next candidate against its run of the (sorted) rays; a bin
    leaves when its next candidate's distance bound is beyond the farthest best hit of its rays.
    Hits are kept in (bt, btype, bid)."""
    typ, pos, dist, r0, r1, off = cand
    bins = np.flatnonzero(off[1:] > off[:-1])
    c0, c1 = off[bins], off[bins + 1]
    multi = len(prims) > 1
    n_rays = int(roff[-1])
    reach = bt[:n_rays] * rho[:n_rays]  # plan distance of each ray's best hit, kept up to date
    rank = 0
    while len(bins):
        c = c0 + rank
        live = c < c1
        live[live] = dist[c[live]] < r_hi[bins[live]]
        if not live.all():
            bins, c0, c1, c = bins[live], c0[live], c1[live], c[live]
            if not len(bins):
                break
        for t_, P in prims.items():
            cc = c[typ[c] == t_] if multi else c
            lens = r1[cc] - r0[cc]
            nz = lens > 0
            if not nz.all():
                cc, lens = cc[nz], lens[nz]
            if not len(cc):
                continue
            ends = np.cumsum(lens)
            rays = np.arange(int(ends[-1]), dtype=np.int64) + np.repeat(r0[cc] - (ends - lens), lens)
            p = pos[cc]
            # (take: faster than fancy indexing)
            t = KERNELS[t_](dx.take(rays), dy.take(rays), de.take(rays), np.repeat(cols32[t_][:, p], lens, axis=1), None)
            win = np.flatnonzero(t < bt.take(rays))
            if len(win):
                r = rays.take(win)
                tw = t.take(win)
                bt[r] = tw
                btype[r] = t_
                bid[r] = np.repeat(P["index"].take(p), lens).take(win)
                tw *= rho.take(r)
                reach[r] = tw
        # the bins' farthest reach after this rank (over all their rays)
        starts = roff[bins]
        if len(bins) * 4 > len(counts):  # many bins: reduce over [start, end) pairs, no gather
            pairs = np.stack([starts, roff[bins + 1]], axis=1).ravel()
            r_hi[bins] = np.maximum.reduceat(reach, pairs[:-1] if pairs[-1] >= n_rays else pairs)[::2]
        else:
            lens = counts[bins]
            ends = np.cumsum(lens)
            rays = np.arange(int(ends[-1]), dtype=np.int64) + np.repeat(starts - (ends - lens), lens)
            r_hi[bins] = np.maximum.reduceat(reach[rays], ends - lens)
        r_hi[bins] *= _WIDEN
        r_hi[bins] += _WIDEN_M
        rank += 1


def panel_origin_cols(scene: CastScene, ox: float, oy: float, oe: float) -> tuple[np.ndarray, ...]:
    """Per compiled panel, for rays from (ox, oy, oe): cross(a - o, e), ex, ey, the texture u and
    v at the origin's plan position and elevation, ux, uy (see ``_exact_hits``)."""
    c = scene.panel_cols
    ax, ay = c["ax"] - ox, c["ay"] - oy
    ex, ey = (c["bx"] - ox) - ax, (c["by"] - oy) - ay  # as the culling computes them
    return ax * ey - ay * ex, ex, ey, c["uc"] + ox * c["ux"] + oy * c["uy"], c["ux"], c["uy"], oe - c["base"]


def plane_table(scene: CastScene, ox: float, oy: float, oe: float) -> np.ndarray:
    """Per primitive (rows by lookup-table entry ``lut_off[type] + id``), for rays from (ox, oy,
    oe): the hit of a panel, slab or quad is a plane's, ``t = A / (Bx dx + By dy + Be de)``,
    ``u = U0 + t (Ux dx + Uy dy)``, ``v = V0 + t (Vy dy + Ve de)``. Columns (A, Bx, By, Be, U0,
    Ux, Uy, V0, Vy, Ve); the coefficients that are 0 or 1 make every formula the per-type one of
    ``hit_attributes`` to the bit (panels: ``t = cross(a - o, e) / cross(d, e)``; horizontal
    surfaces: ``t = (z - oe) / de``, u, v the plan position). A is NaN for the other types."""
    off = scene.lut_off
    tab = np.zeros((10, len(scene.lut_surface)))
    tab[0] = np.nan
    tab[3] = 1.0  # Be: den = de unless set
    a0, a1 = int(off[T_PANEL]), int(off[T_PANEL + 1])
    if a1 > a0:
        c = panel_origin_cols(scene, ox, oy, oe)
        rows = tab[:, a0:a1]
        rows[0], rows[1], rows[2], rows[3] = c[0], c[2], -c[1], 0.0
        rows[4], rows[5], rows[6], rows[7], rows[9] = c[3], c[4], c[5], c[6], 1.0
    for k, z in ((T_QUAD, scene.qz), (T_SLAB, scene.slab_z)):
        a0, a1 = int(off[k]), int(off[k + 1])
        if a1 > a0:
            rows = tab[:, a0:a1]
            rows[0] = z - oe
            rows[4], rows[5], rows[7], rows[8] = ox, 1.0, oy, 1.0
    return tab


def _exact_hits(scene: CastScene, R: Rays, typ, ids, max_range_m: float) -> RayHits:
    """Hit attributes of rays ``R`` whose nearest primitives are (type ``typ``, id ``ids``), with
    the ray parameter recomputed in float64 by the general caster's formulas (``hit_attributes``
    on its ``t`` gives the same values): panels, slabs and quads in one pass through
    :func:`plane_table`; a hit that float64 puts beyond ``max_range_m`` is dropped."""
    ox, oy, oe = R.ox, R.oy, R.oe
    dx, dy, de = R.dx, R.dy, R.de
    lut = scene.lut_off.take(typ)
    lut += ids
    # contiguous columns (a row gather is cheaper, but arithmetic on its strided columns is not)
    A, Bx, By, Be, U0, Ux, Uy, V0, Vy, Ve = (c.take(lut) for c in plane_table(scene, ox, oy, oe))
    with np.errstate(divide="ignore", invalid="ignore"):  # in place: no temporaries
        den = np.multiply(Bx, dx, out=Bx)
        den += np.multiply(By, dy, out=By)
        den += np.multiply(Be, de, out=Be)
        t = np.divide(A, den, out=A)
        w = np.multiply(Ux, dx, out=Ux)
        w += np.multiply(Uy, dy, out=Uy)
        w *= t
        u = np.add(U0, w, out=U0)
        w = np.multiply(Vy, dy, out=Vy)
        w += np.multiply(Ve, de, out=Ve)
        w *= t
        v = np.add(V0, w, out=V0)
    counts = np.bincount(typ, minlength=T_SPH + 1)
    for k in (T_CYL, T_SPH):
        if not counts[k]:
            continue
        s = np.flatnonzero(typ == k)
        j = ids.take(s).astype(np.intp)  # (int32 fancy indices are several times slower)
        sdx, sdy, sde = dx.take(s), dy.take(s), de.take(s)
        with np.errstate(divide="ignore", invalid="ignore"):
            if k == T_CYL:
                g = (scene.cc[j, 0] - ox, scene.cc[j, 1] - oy, scene.cr[j], scene.czl[j] - oe, scene.czh[j] - oe)
                cxy, rad, base = scene.cc[j], scene.cr[j], scene.building.cylinders.base_m[j]
            else:
                g = (scene.sc[j, 0] - ox, scene.sc[j, 1] - oy, scene.sc[j, 2] - oe, scene.sr[j])
                cxy, rad, base = scene.sc[j, :2], scene.sr[j], scene.building.spheres.base_m[j]
            ts = KERNELS[k](sdx, sdy, sde, g, None)
            x, y = ox + ts * sdx, oy + ts * sdy
            u[s] = np.arctan2(y - cxy[:, 1], x - cxy[:, 0]) * rad
            v[s] = (oe + ts * sde) - base
        t[s] = ts
    # no hit (NaN), or beyond the range in float64
    gone = np.flatnonzero(~(t <= max_range_m))
    if len(gone):
        t[gone], u[gone], v[gone], lut[gone] = np.inf, 0.0, 0.0, 0  # entry 0: no surface
    return RayHits(range_m=t, surface=scene.lut_surface.take(lut), texture=scene.lut_texture.take(lut), u_m=u, v_m=v)
