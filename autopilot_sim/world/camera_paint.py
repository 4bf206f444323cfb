"""First walls resolved without candidate tests, for rays from one origin (a camera frame; paper
Sect. II-C; see :mod:`.camera_cast`).

The building is 2.5-D: a vertical panel met along a plan direction at plan distance ``r`` is hit
by the ray of slope ``s`` (elevation per plan metre) iff ``zl <= s r <= zh``. Take an azimuth
bin whose nearest candidate (:mod:`.camera_candidates`) is a panel that crosses the whole wedge
of the bin, widened by ``_EDGE_WIDEN`` of a bin on each side (so that a ray put in the bin by
float32 rounding is inside too): every ray of the bin crosses it, at a plan distance within
``[d0, d1]``, computed exactly from the crossings of the widened wedge edges. If the bin's next
candidate starts beyond ``d1``, nothing but a large horizontal surface can come in front of the
panel, and every ray whose slope lies in the panel's certain window
``[max(zl/d0, zl/d1), min(zh/d0, zh/d1)]``, cut to ``(z_dn/d1, z_up/d1)`` (the nearest slab
planes below and above the origin: the ray meets the panel before it can reach either; all
shrunk by ``_Z_TOL`` in elevation), hits it: with the rays of a bin sorted by slope, one run of
rays, found by binary search. Those rays take the panel with no intersection computed (their hit
is recomputed in float64 with the others); the rest of the panel's run (slopes near its top and
bottom edges) is tested against it with the panel kernel, and the bin's other rays go on to the
slabs and to the candidate tests from its second candidate on.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from autopilot_sim.world.camera_candidates import KEY_QUANTUM, N_BINS
from autopilot_sim.world.cast_scene import CastScene
from autopilot_sim.world.geometry2d import pseudo_angle_direction
from autopilot_sim.world.raycast_kernels import KERNELS, T_PANEL

_F = np.float32
_EDGE_WIDEN = 1e-3  # of a bin (float32 binning errs by < 1e-4 of a bin)
_W0 = pseudo_angle_direction((np.arange(N_BINS) - _EDGE_WIDEN) * (4.0 / N_BINS))
_W1 = pseudo_angle_direction((np.arange(N_BINS) + 1.0 + _EDGE_WIDEN) * (4.0 / N_BINS))
_Z_TOL = 1e-6  # m: the certain window is shrunk by this in elevation
_D_REL, _D_ABS = 1e-6, 1e-6  # plan distance bounds widened by this (relative, m)
_KEY_TOL = 1e-9  # runs shrunk by this (units of the vertical direction component)
_D_MIN = 1e-3  # m: panels nearer than this are left to the candidate tests


@dataclass(frozen=True)
class Paint:
    """Painted bins ``bins`` and their runs of resolved rays ``q0..q1`` (sorted-ray positions),
    each taking the panel ``ids`` (the bin's first candidate); ``r0..r1``: that candidate's
    whole run, ``cols32`` its kernel columns (float32, one column per bin)."""

    bins: np.ndarray
    q0: np.ndarray
    q1: np.ndarray
    ids: np.ndarray
    r0: np.ndarray
    r1: np.ndarray
    cols32: np.ndarray


def plan_paint(scene: CastScene, oe: float, prims: dict, cand, roff, key) -> Paint | None:
    """The bins whose first candidate is a spanning panel that nothing can come in front of,
    and their runs of rays that certainly hit it (see module docstring), for rays sorted by
    ``key`` (bin * 4 + vertical component + 1, rounded down to ``KEY_QUANTUM``) with bin
    offsets ``roff``, from the origin at elevation ``oe``; None when there are none."""
    P = prims.get(T_PANEL)
    if P is None:
        return None
    typ, pos, dist, r0, r1, off = cand
    bins = np.flatnonzero(off[1:] > off[:-1])
    c0 = off[bins]
    first_panel = typ.take(c0) == T_PANEL
    bins, c0 = bins[first_panel], c0[first_panel]
    if not len(bins):
        return None
    p = pos.take(c0)
    ax, ay, ex, ey, zl, zh = P["cols"][:, p]
    A = ax * ey - ay * ex  # cross(a, e)
    ok = np.ones(len(bins), dtype=bool)
    ts, ss, norms = [], [], []
    with np.errstate(divide="ignore", invalid="ignore"):
        for W in (_W0, _W1):
            wx, wy = W[0][bins], W[1][bins]
            den = wx * ey - wy * ex  # cross(w, e): a + s e = t w
            t = A / den
            s = (ax * wy - ay * wx) / den
            ok &= (t > 0.0) & (s > 0.0) & (s < 1.0)
            ts.append(t)
            ss.append(s)
            norms.append(np.hypot(wx, wy))
        dA, dB = ts[0] * norms[0], ts[1] * norms[1]  # plan distances of the two edge crossings
        d1 = np.maximum(dA, dB)
        L2 = ex * ex + ey * ey
        sf = -(ax * ex + ay * ey) / L2  # foot of the perpendicular from the origin
        foot_in = (sf - ss[0]) * (sf - ss[1]) <= 0.0
        d0 = np.where(foot_in, np.abs(A) / np.sqrt(L2), np.minimum(dA, dB))
        d0 = d0 * (1.0 - _D_REL) - _D_ABS
        d1 = d1 * (1.0 + _D_REL) + _D_ABS
        ok &= d0 > _D_MIN
        # nothing else of the bin can come in front: its next candidate starts beyond d1
        nxt = c0 + 1
        has_next = nxt < off[bins + 1]
        ok &= ~has_next | (dist.take(np.minimum(nxt, len(dist) - 1)) > d1)
        lo_z, hi_z = zl + _Z_TOL, zh - _Z_TOL
        s_lo = np.maximum(lo_z / d0, lo_z / d1)
        s_hi = np.minimum(hi_z / d0, hi_z / d1)
        # nor a large horizontal surface: the ray must reach the panel (by plan distance d1)
        # before the nearest slab plane above the origin (z_up) or below it (z_dn)
        z = scene.slab_z - oe
        z_up = float(z[z > 0.0].min()) if (z > 0.0).any() else np.inf
        z_dn = float(z[z < 0.0].max()) if (z < 0.0).any() else -np.inf
        s_lo = np.maximum(s_lo, (z_dn + _Z_TOL) / d1)
        s_hi = np.minimum(s_hi, (z_up - _Z_TOL) / d1)
        ok &= s_lo < s_hi
    sel = np.flatnonzero(ok)
    if not len(sel):
        return None
    bins, p, c0, s_lo, s_hi = bins[sel], p[sel], c0[sel], s_lo[sel], s_hi[sel]
    base = bins * 4.0 + 1.0  # slope -> vertical component of the unit direction
    # keys hold the vertical component rounded down: a ray's may be up to a quantum below its own
    q0 = np.searchsorted(key, base + s_lo / np.sqrt(1.0 + s_lo * s_lo) + _KEY_TOL, side="left")
    hi_key = base + s_hi / np.sqrt(1.0 + s_hi * s_hi) - KEY_QUANTUM - _KEY_TOL
    q1 = np.searchsorted(key, hi_key, side="right")
    q0 = np.maximum(q0, roff[bins])
    q1 = np.minimum(q1, roff[bins + 1])
    keep = np.flatnonzero(q1 > q0)
    if not len(keep):
        return None
    bins, p, c0, q0, q1 = bins[keep], p[keep], c0[keep], q0[keep], q1[keep]
    return Paint(bins, q0, q1, P["index"].take(p).astype(np.int32), r0.take(c0), r1.take(c0),
                 P["cols"][:, p].astype(_F))


def painted_rays(paint: Paint) -> np.ndarray:
    """Sorted-ray positions of the painted runs, concatenated."""
    return runs(paint.q0, paint.q1 - paint.q0)


def test_sides(paint: Paint, dx, dy, de, bt, btype, bid) -> None:
    """The painted bins' other rays that their panel's run holds (slopes near its top and
    bottom edges) against it, with the panel kernel; hits kept where nearer than ``bt``."""
    la, lb = np.maximum(paint.q0 - paint.r0, 0), np.maximum(paint.r1 - paint.q1, 0)
    starts, lens = np.concatenate([paint.r0, paint.q1]), np.concatenate([la, lb])
    if not lens.sum():
        return
    rays = runs(starts, lens)
    g = np.repeat(np.concatenate([paint.cols32, paint.cols32], axis=1), lens, axis=1)
    t = KERNELS[T_PANEL](dx.take(rays), dy.take(rays), de.take(rays), g, None)
    win = np.flatnonzero(t < bt.take(rays))
    if len(win):
        r = rays.take(win)
        bt[r] = t.take(win)
        btype[r] = T_PANEL
        bid[r] = np.repeat(np.concatenate([paint.ids, paint.ids]), lens).take(win)


def clip_runs(off, r0, r1, paint: Paint):
    """Candidate runs ``r0..r1`` (copies; bins' candidates from offsets ``off``) without the
    painted bins' resolved rays where that leaves one run (a run straddling them keeps them: they
    fail every test, their best hit being set to 0)."""
    pb, q0, q1 = paint.bins, paint.q0, paint.q1
    r0, r1 = r0.copy(), r1.copy()
    cnt = off[pb + 1] - off[pb]
    ends = np.cumsum(cnt)
    c = np.arange(int(ends[-1]), dtype=np.int64) + np.repeat(off[pb] - (ends - cnt), cnt)
    a, b = np.repeat(q0, cnt), np.repeat(q1, cnt)
    lo, hi = r0[c], r1[c]
    inside = (lo >= a) & (hi <= b)
    low = (lo < a) & (hi > a) & (hi <= b)
    high = (lo >= a) & (lo < b) & (hi > b)
    hi = np.where(inside, lo, np.where(low, a, hi))
    lo = np.where(high, b, lo)
    r0[c], r1[c] = lo, hi
    return r0, r1


def runs(starts, lens) -> np.ndarray:
    """Indices of the runs ``starts[k] .. starts[k] + lens[k]``, concatenated (int64)."""
    ends = np.cumsum(lens)
    rays = np.arange(int(ends[-1]) if len(ends) else 0, dtype=np.int64)
    rays += np.repeat(starts - (ends - lens), lens)
    return rays
