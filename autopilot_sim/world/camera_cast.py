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

The candidates are found first, for rays that may reach the range. In a bin whose nearest
candidate is a wall panel spanning the bin's wedge that nothing can come in front of (the 2-D
structure of the building), the rays whose slopes certainly meet it take it at once, with no
test and no slab intersection (:mod:`.camera_paint`; most of a frame's wall pixels). The large
horizontal surfaces are intersected next, for the other rays (planes in elevation order, raster
point-in-region test). Then, rank by rank, each bin's next candidate is tested with the exact
kernels of :mod:`.raycast_kernels` against its run of the remaining rays; a bin leaves when its
next candidate is beyond the farthest best hit of its rays (a ray looking at the floor in front
of a wall tests no candidate).

Both stages run in float32 on the sorted rays (half the memory traffic of float64); the ray
parameter of the hit each ray ends with is then recomputed in float64 from the same formula as
the general caster, so ranges and texture coordinates agree with ``cast`` to float64 rounding.
float32 can only change which surface is hit for a ray passing within about 1e-5 m of an edge.
Vertical rays (no azimuth) go to the general caster.
"""

from __future__ import annotations

import numpy as np

from autopilot_sim.world.camera_candidates import KEY_QUANTUM, N_BINS, candidates
from autopilot_sim.world.camera_paint import clip_runs, painted_rays, plan_paint, test_sides
from autopilot_sim.world.cast_scene import CastScene
from autopilot_sim.world.cluster_cast import cast_cluster
from autopilot_sim.world.culling import prepare_primitives
from autopilot_sim.world.geometry2d import pseudo_angle
from autopilot_sim.world.ray_hits import RayHits, Rays, hit_attributes
from autopilot_sim.world.raycast_kernels import KERNELS, T_CYL, T_MIN, T_NONE, T_PANEL, T_QUAD, T_SLAB, T_SPH
from autopilot_sim.world.slab_cast import cast_slabs

_F = np.float32
_WIDEN, _WIDEN_M = 1.0 + 1e-6, 1e-6  # float32 reaches are widened by this (relative, m)


def cast_one_origin(scene: CastScene, R: Rays, max_range_m: float, paint: bool = True,
                    stats: dict | None = None) -> RayHits:
    """First hits of rays ``R`` (one origin, given as floats; float64 unit directions) within
    ``max_range_m``. ``paint``: resolve the first walls of the bins without candidate tests
    (:mod:`.camera_paint`; False: every ray through the candidate tests, the same hits);
    ``stats``: when given, ``stats["painted"]`` is set to the number of rays so resolved."""
    n = len(R.dx)
    typ = np.zeros(n, dtype=np.int8)
    ids = np.zeros(n, dtype=np.int32)
    if not n:
        return hit_attributes(scene, R, np.zeros(0), typ, ids)
    lim = 1.0 - 1e-12  # |de| beyond it: no azimuth (or almost)
    vertical = ()
    if not -lim < float(R.de.min()) <= float(R.de.max()) < lim:
        vertical = np.flatnonzero(~(np.abs(R.de) < lim))
    painted = _cast_sorted(scene, R, max_range_m, vertical if len(vertical) else None, typ, ids, paint)
    if stats is not None:
        stats["painted"] = painted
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


def _cast_sorted(scene: CastScene, R: Rays, max_range_m: float, vertical, typ, ids, paint: bool = True) -> int:
    """Nearest primitive (type ``typ``, id ``ids``) of every non-vertical ray, in float32 on the
    rays sorted by bin and slope (see module docstring); returns the number of painted rays."""
    n = len(R.dx)
    dx, dy, de = R.dx.astype(_F), R.dy.astype(_F), R.de.astype(_F)
    # bins from float32 directions: a ray put in a neighbouring bin by rounding (1e-7 of a turn)
    # still meets its candidates, the wedges being widened by more than that
    b = np.minimum((pseudo_angle(dx, dy) * _F(N_BINS / 4.0)).astype(np.uint32), N_BINS - 1)
    if vertical is not None:
        b[vertical] = N_BINS  # a bin of their own, after all the others
    # sort key bin * 4 + vertical component + 1 (which grows with the slope), the vertical
    # component rounded down to KEY_QUANTUM: as uint32 (bin << 21 | quantum count), which sorts
    # twice as fast as float64, then exactly as float64 for the binary searches
    q = R.de + 1.0
    q *= 1.0 / KEY_QUANTUM
    kq = b << 21
    kq |= q.astype(np.uint32)
    perm = np.argsort(kq, kind="stable")  # adaptive: a camera frame comes in long sorted runs
    key = kq.take(perm).astype(np.float64)
    key *= KEY_QUANTUM
    dx, dy, de = dx.take(perm), dy.take(perm), de.take(perm)
    counts = np.bincount(b, minlength=N_BINS + 1)[:N_BINS]
    m = int(counts.sum())  # the non-vertical rays come first
    bt = np.full(n, _F(max_range_m), dtype=_F)
    btype = np.zeros(n, dtype=np.int8)
    bid = np.zeros(n, dtype=np.int32)
    roff = np.zeros(N_BINS + 1, dtype=np.int64)
    np.cumsum(counts, out=roff[1:])
    occ = np.flatnonzero(counts)
    cand = None
    if len(occ):
        # slopes from the float64 keys: the first and last ray of each bin bound its slopes
        de_lo = key[roff[occ]] - 4.0 * occ - 1.0
        de_hi = key[roff[occ + 1] - 1] - 4.0 * occ - 1.0 + KEY_QUANTUM
        s_lo = np.full(N_BINS, np.inf)
        s_hi = np.full(N_BINS, -np.inf)
        r_hi = np.full(N_BINS, -1.0)
        s_lo[occ] = de_lo / np.sqrt(np.maximum(1.0 - de_lo * de_lo, 1e-300))
        s_hi[occ] = de_hi / np.sqrt(np.maximum(1.0 - de_hi * de_hi, 1e-300))
        # candidates before the slabs: every ray may reach the range
        r_hi[occ] = max_range_m * _WIDEN + _WIDEN_M
        lo_de, hi_de = float(de_lo.min()), float(de_hi.max())
        band = (min(lo_de * max_range_m, 0.0) - _WIDEN_M, max(hi_de * max_range_m, 0.0) + _WIDEN_M)
        centre = np.array([R.ox, R.oy, R.oe])
        prims = prepare_primitives(scene, centre, 0.0, float(s_lo[occ].min()), float(s_hi[occ].max()),
                                   float(r_hi.max()), N_BINS, False, band)
        cand = candidates(prims, key, s_lo, s_hi, r_hi)
    painted = None
    if cand is not None and paint:
        painted = plan_paint(scene, R.oe, prims, cand, roff, key)
    todo = None
    n_painted = 0
    if painted is not None:  # the painted rays take their panel: no slab comes in front of it
        done = painted_rays(painted)
        btype[done] = T_PANEL
        bid[done] = np.repeat(painted.ids, painted.q1 - painted.q0)
        bt[done] = 0.0  # resolved: no later test wins, and they hold no reach
        todo = np.ones(m, dtype=bool)
        todo[done] = False
        n_painted = len(done)
    _slabs(scene, R.ox, R.oy, R.oe, dx[:m], dy[:m], de[:m], bt, btype, bid, todo)
    if cand is not None:
        if painted is not None:
            test_sides(painted, dx, dy, de, bt, btype, bid)
        rho = np.sqrt(dx * dx + dy * dy)
        cols32 = {k: P["cols"].astype(_F) for k, P in prims.items()}
        _test_candidates(prims, cols32, cand, roff, counts, r_hi, dx, dy, de, rho, bt, btype, bid, painted)
    typ[perm], ids[perm] = btype, bid  # back to the callers' order
    return n_painted


def _slabs(scene: CastScene, ox: float, oy: float, oe: float, dx, dy, de, bt, btype, bid, todo=None) -> None:
    """The large horizontal surfaces for rays from one origin (``cast_slabs`` in float32), for
    the rays ``todo`` (a mask; None: all), whose best so far is the range."""
    initial = bt[0] if todo is None else _F(bt.max())  # every ray's best so far: the range
    for going_down, order in ((True, scene.up_order), (False, scene.down_order)):
        side = de < 0 if going_down else de > 0
        if todo is not None:
            side &= todo
        act = np.flatnonzero(side)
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


def _test_candidates(prims, cols32, cand, roff, counts, r_hi, dx, dy, de, rho, bt, btype, bid, painted) -> None:
    """Rank by rank, every bin's next candidate against its run of the (sorted) rays; a bin
    leaves when its next candidate's distance bound is beyond the farthest best hit of its rays.
    Hits are kept in (bt, btype, bid). ``painted`` (:class:`.camera_paint.Paint` or None): bins
    whose first candidate is done, their rays ``q0..q1`` resolved (:mod:`.camera_paint`): they
    start at their second candidate, whose runs leave those rays out where they end inside them."""
    typ, pos, dist, r0, r1, off = cand
    bins = np.flatnonzero(off[1:] > off[:-1])
    c0, c1 = off[bins], off[bins + 1]
    multi = len(prims) > 1
    n_rays = int(roff[-1])
    reach = bt[:n_rays] * rho[:n_rays]  # plan distance of each ray's best hit, kept up to date
    if painted is not None:  # (their rays' reach is 0: resolved)
        r0, r1 = clip_runs(off, r0, r1, painted)
        start = np.zeros(N_BINS, dtype=np.int64)
        start[painted.bins] = 1
        c0 = c0 + start[bins]
    _update_reach(bins, roff, counts, reach, r_hi, n_rays)  # after the slabs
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
        _update_reach(bins, roff, counts, reach, r_hi, n_rays)  # the bins' farthest reach after this rank
        rank += 1


def _update_reach(bins, roff, counts, reach, r_hi, n_rays) -> None:
    """``r_hi`` of ``bins``: the farthest ``reach`` over their rays, widened."""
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
    # contiguous columns (a row gather is cheaper, but arithmetic on its strided columns is not),
    # gathered into one block: take with out= and mode "clip" (every entry is valid) writes in
    # place, where mode "raise" would buffer
    tab = plane_table(scene, ox, oy, oe)
    block = np.empty((len(tab), len(lut)))
    for k, c in enumerate(tab):
        np.take(c, lut, out=block[k], mode="clip")
    A, Bx, By, Be, U0, Ux, Uy, V0, Vy, Ve = block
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
    round_types = [k for k, r in ((T_CYL, scene.cr), (T_SPH, scene.sr)) if len(r)]
    for k in round_types:
        s = np.flatnonzero(typ == k)
        if not len(s):
            continue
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
