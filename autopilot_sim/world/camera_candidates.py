"""Candidate primitives per azimuth bin for rays from one origin (see :mod:`.camera_cast`).

The full turn of plan directions is cut into ``N_BINS`` bins of the pseudo-angle
(:func:`pseudo_angle`); bin ``k`` is the wedge between the directions of pseudo-angles
``4 k / N_BINS`` and ``4 (k + 1) / N_BINS``. A primitive that some ray of a bin can reach is a
candidate of the bin, with a lower bound of its plan distance within the wedge: for a panel, the
distance to the part of its segment inside the wedge (exact clipping against the two wedge edges,
slightly widened against rounding); for quads, cylinders and spheres their nearest distance. A
candidate is dropped when it lies beyond the bin's farthest reach or when no ray of the bin has a
slope that reaches its elevations over its distances; otherwise it keeps the run of the bin's
rays (sorted by slope) that can meet it, found by binary search in the rays' sort keys.
"""

from __future__ import annotations

import numpy as np

from autopilot_sim.world.geometry2d import pseudo_angle_direction
from autopilot_sim.world.raycast_kernels import T_PANEL

N_BINS = 1024  # azimuth bins over the full turn (0.35-0.7 deg: one or two columns of a 376-px, 90-deg camera)
_WEDGE_TOL = 4e-6  # wedges are widened by this (relative): rounding (float32 bins) cannot lose a crossing
_KEY_TOL = 1e-9  # slope runs are widened by this (in units of the vertical direction component)
KEY_QUANTUM = 2.0**-19  # the rays' sort keys hold their vertical component rounded down to this
_BIN_X, _BIN_Y = pseudo_angle_direction(np.arange(N_BINS + 1) * (4.0 / N_BINS))


def candidates(prims: dict, key, s_lo, s_hi, r_hi):
    """Candidate pairs of the primitives ``prims`` (from ``prepare_primitives`` with ``N_BINS``
    bins), for rays sorted by ``key`` (bin * 4 + vertical component + 1, the vertical component
    rounded down to a multiple of ``KEY_QUANTUM``), in bins with slopes
    ``s_lo..s_hi`` and farthest plan reach ``r_hi`` (negative: no rays). Sorted by bin and
    distance bound: (type, position in the type's list, distance bound, first ray, end ray of the
    run that can meet it) and the first pair of every bin (``N_BINS + 1`` offsets); None if none."""
    cols = {name: [] for name in ("typ", "pos", "bin", "d0", "r0", "r1")}
    occupied = r_hi >= 0.0
    for typ, P in prims.items():
        glob, near = P["glob"], P["near"]
        pos = np.concatenate([glob, near])
        blo = np.concatenate([np.zeros(len(glob), np.int64), P["blo"]])
        bhi = np.concatenate([np.full(len(glob), N_BINS - 1, np.int64), P["bhi"]])
        cnt = bhi - blo + 1
        total = int(cnt.sum())
        if not total:
            continue
        p = np.repeat(pos, cnt)
        bb = np.arange(total, dtype=np.int64) - np.repeat(np.cumsum(cnt) - cnt - blo, cnt)
        bb[bb >= N_BINS] -= N_BINS  # intervals wrapping past bin 0
        keep = np.flatnonzero(occupied[bb])
        p, bb = p[keep], bb[keep]
        if typ == T_PANEL:
            d0, d1, ok = wedge_distances(P["cols"], p, bb)
        else:
            d0, d1, ok = P["dmin"][p], P["dmax"][p], np.ones(len(p), dtype=bool)
        zl, zh = P["zlo"][p], P["zhi"][p]
        d1 = np.minimum(d1, r_hi[bb])
        ok &= d0 <= r_hi[bb]
        # slopes that reach the candidate's elevations somewhere in d0..d1, within the bin's
        with np.errstate(divide="ignore", invalid="ignore"):
            d0c = np.maximum(d0, 1e-9)
            lo = np.maximum(np.minimum(zl / d0c, zl / d1), s_lo[bb])
            hi = np.minimum(np.maximum(zh / d0c, zh / d1), s_hi[bb])
        lo = np.where(np.isnan(lo), s_lo[bb], lo)
        hi = np.where(np.isnan(hi), s_hi[bb], hi)
        ok &= lo <= hi + 1e-9
        sel = np.flatnonzero(ok)
        bb, lo, hi = bb[sel], lo[sel], hi[sel]
        cols["typ"].append(np.full(len(sel), typ, dtype=np.int8))
        cols["pos"].append(p[sel])
        cols["bin"].append(bb)
        cols["d0"].append(d0[sel])
        base = bb * 4.0 + 1.0  # slope -> vertical component of the unit direction
        # (a ray's key is its vertical component rounded down: the run starts a quantum lower)
        lo_key = base + lo / np.sqrt(1.0 + lo * lo) - KEY_QUANTUM - _KEY_TOL
        cols["r0"].append(np.searchsorted(key, lo_key, side="left"))
        cols["r1"].append(np.searchsorted(key, base + hi / np.sqrt(1.0 + hi * hi) + _KEY_TOL, side="right"))
    if not cols["typ"]:
        return None
    c = {name: np.concatenate(v) for name, v in cols.items()}
    if not len(c["d0"]):
        return None
    order = np.lexsort((c["d0"], c["bin"]))
    off = np.zeros(N_BINS + 1, dtype=np.int64)
    np.cumsum(np.bincount(c["bin"], minlength=N_BINS), out=off[1:])
    return c["typ"][order], c["pos"][order], c["d0"][order], c["r0"][order], c["r1"][order], off


def wedge_distances(cols, p, bb):
    """Panels ``p`` (positions; columns ``ax, ay, ex, ey`` relative to the origin) against the
    wedges of bins ``bb``: the nearest and farthest plan distance of the part of each segment
    inside its wedge, and whether there is such a part."""
    ax, ay, ex, ey = cols[0][p], cols[1][p], cols[2][p], cols[3][p]
    s_lo = np.zeros(len(p))
    s_hi = np.ones(len(p))
    L = np.sqrt(ex * ex + ey * ey)
    slack = _WEDGE_TOL * (np.abs(ax) + np.abs(ay) + L)
    with np.errstate(divide="ignore", invalid="ignore"):
        for wx, wy, sign in ((_BIN_X[bb], _BIN_Y[bb], 1.0), (_BIN_X[bb + 1], _BIN_Y[bb + 1], -1.0)):
            # the point a + s e is on the inner side of the wedge edge w where
            # sign * cross(w, a + s e) >= -slack, linear in s: A + s B >= 0
            A = sign * (wx * ay - wy * ax) + slack
            B = sign * (wx * ey - wy * ex)
            r = -A / B
            s_lo = np.where(B > 0, np.maximum(s_lo, r), s_lo)
            s_hi = np.where(B < 0, np.minimum(s_hi, r), s_hi)
            s_hi = np.where((B == 0) & (A < 0), -1.0, s_hi)
        ok = s_hi >= s_lo
        sf = np.clip(-(ax * ex + ay * ey) / (L * L), s_lo, np.maximum(s_hi, s_lo))
    d0 = np.hypot(ax + sf * ex, ay + sf * ey)
    d1 = np.maximum(np.hypot(ax + s_lo * ex, ay + s_lo * ey), np.hypot(ax + s_hi * ex, ay + s_hi * ey))
    return d0, d1, ok
