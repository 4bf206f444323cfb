"""Branch and bound over rotation AND translation for the wide loop-closure window (paper Sect. III-C).

The correlative matcher (:mod:`companion.slam.correlative_matcher`) bounds only translations
(Cartographer's precomputation grids, Hess et al. 2016) and scores every one of the window's
rotations at the top level: with the automatic step (one cell of arc at a far point, ~0.002 rad
with 30 m beams) a +-0.52 rad verification window has ~500 rotations, each a root of its own tree.
Here a node is a block of ``2^a`` consecutive rotations times a ``2^h x 2^h`` block of
translations. Its bound: for every scan point, the box of cells the point occupies over the
block's rotations (exact per-point min/max of the discretised cells, a segment tree over the
rotation index), widened by the translation block, read as ONE value of the max-pooled grid whose
window covers that box (level ``ceil(log2(box side))``; boxes wider than the deepest level count
255). The bound never under-estimates any leaf; a leaf (one rotation, one translation) reads the
exact integer score of :meth:`CorrelativeMatcher.search` (same cells, same padding, so the same
integers up to the constant contribution of points that never reach the map, which the correlative
matcher drops), and ties go to the lowest (k, j, i) index as there: the best pose is the same.

Levels are searched breadth-first (all nodes of a level at once, numpy); greedy descents from the
most promising nodes give reachable scores that prune, except on a thin front (few nodes), which is
simply expanded.

``lower_bound``: leaves scoring below it are not looked for (the search returns None when nothing
reaches it), so a search that only needs to know whether a window holds a score above a
threshold prunes far more.

Pure numpy.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.slam.correlative_matcher import CorrelativeMatcher, SearchResult
from companion.slam.cost_map import CostMap

_BATCH_ELEMS = 1 << 18


@dataclass
class TileHit:
    """Best leaf of a window search: integer score as :meth:`CorrelativeMatcher.search` reports it
    (points that never reach the map left out), rotation index k, cell offsets j, i, and the score
    over all points (``score_all``: what the normalised score divides by 255 N)."""

    score: int
    k: int
    j: int
    i: int
    score_all: int


class MultiresSearch:
    """Rotation-and-translation branch and bound over one cost map with ``matcher``'s configuration
    (its rotation step, likelihood field and max-pooled grids, which it shares with ``matcher``).
    ``n_xy``: half-width of each window searched (cells)."""

    def __init__(self, matcher: CorrelativeMatcher, cost_map: CostMap, n_xy: int, greedy_starts: int = 8) -> None:
        self.matcher, self.cost_map, self.n_xy = matcher, cost_map, int(n_xy)
        self.greedy_starts = int(greedy_starts)
        self.prep = prep = matcher._prepare(cost_map, self.n_xy)
        self.depth, self.P, self.cols = prep.depth, prep.margin, prep.cols
        if self.P < 2 * self.n_xy + 1 + (1 << self.depth):
            raise ValueError("multires search: the prepared grids' margin is too small for the window")
        plane = prep.plane
        # all levels of the hit plane in one flat array (the prepared pyramid itself when it holds
        # only that plane, else a copy)
        owner = prep.levels[0].base
        if len(prep.levels[0]) == plane and owner is not None and owner.size == (self.depth + 1) * plane \
                and owner.flags.c_contiguous:
            self.flat = owner.reshape(-1)
        else:
            self.flat = np.concatenate([lv[:plane] for lv in prep.levels])
        self.plane = plane
        self.outside = prep.outside[0]
        # level of the pooled grid covering a box side w: ceil(log2(w)); depth + 1: wider than any
        cap = (1 << self.depth) + 1
        self._level_of = np.array([0] + [int(math.ceil(math.log2(w))) for w in range(1, cap + 1)], dtype=np.int32)
        self._level_of[cap] = self.depth + 1

    # ---- per window ----------------------------------------------------------------------------
    def _cells(self, pts: np.ndarray, pred: np.ndarray, d_theta: np.ndarray, rotated=None):
        """Cells (K, N) (row, col) of the points at every rotation, as the correlative matcher's
        discretisation, clipped so that a point far off the map reads the padding at every read;
        and the number of points that never reach the map. ``rotated``: :meth:`rotated` of the
        same points and rotations (reused across windows that differ in translation only)."""
        cm = self.cost_map
        rx, ry = rotated if rotated is not None else self.rotated(pts, pred, d_theta)
        res = cm.resolution_m
        ci = np.floor((rx + (float(pred[0]) - cm.origin_xy_m[0])) / res)
        ri = np.floor((ry + (float(pred[1]) - cm.origin_xy_m[1])) / res)
        rows0, cols0 = cm.shape
        n = self.n_xy
        reach = (ci >= -n) & (ci < cols0 + n) & (ri >= -n) & (ri < rows0 + n)
        n_dropped = int((~reach.any(axis=0)).sum())  # the correlative matcher leaves these out
        q = self.n_xy + 1
        return (np.clip(ri, -q, rows0 + q - 1).astype(np.int32), np.clip(ci, -q, cols0 + q - 1).astype(np.int32),
                n_dropped)

    @staticmethod
    def rotated(points_xy_m: np.ndarray, prediction: np.ndarray, d_theta: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The points rotated by ``prediction[2] + d_theta`` (K, N each, x and y; float64 as the
        correlative matcher computes them)."""
        pts = np.asarray(points_xy_m, dtype=np.float32).reshape(-1, 2)
        th = float(prediction[2]) + np.asarray(d_theta, float)
        c, s = np.cos(th)[:, None], np.sin(th)[:, None]
        px, py = pts[:, 0][None, :].astype(np.float64), pts[:, 1][None, :].astype(np.float64)
        return c * px - s * py, s * px + c * py

    def window(self, points_xy_m: np.ndarray, prediction: np.ndarray, d_theta: np.ndarray, rotated=None) -> tuple:
        """The discretised points of the window around ``prediction``: (rows (K, N), cols (K, N),
        the number of points that never reach the map: the correlative matcher leaves them out of
        its integer score), for :meth:`search`."""
        pts = np.asarray(points_xy_m, dtype=np.float32).reshape(-1, 2)
        return self._cells(pts, np.asarray(prediction, float), np.asarray(d_theta, float), rotated)

    @staticmethod
    def _angle_tree(r: np.ndarray, c: np.ndarray, levels: int):
        """Per level a: min/max of rows and cols over blocks of 2^a rotations, (B_a, N) each."""
        tree = [(r, r, c, c)]
        for _ in range(levels):
            rmin, rmax, cmin, cmax = tree[-1]
            if len(rmin) % 2:
                rmin, rmax, cmin, cmax = (np.vstack([x, x[-1:]]) for x in (rmin, rmax, cmin, cmax))
            tree.append((np.minimum(rmin[0::2], rmin[1::2]), np.maximum(rmax[0::2], rmax[1::2]),
                         np.minimum(cmin[0::2], cmin[1::2]), np.maximum(cmax[0::2], cmax[1::2])))
        return tree

    def _bounds(self, tree, a: int, h: int, b: np.ndarray, j: np.ndarray, i: np.ndarray) -> np.ndarray:
        """Bound (int64) of nodes (rotation block b of size 2^a, translations [j, j+2^h) x [i, i+2^h))."""
        rmin, rmax, cmin, cmax = tree[a]
        n = rmin.shape[1]
        out = np.empty(len(b), dtype=np.int64)
        step = max(1, _BATCH_ELEMS // max(n, 1))
        size = 1 << h
        P, cols, plane = self.P, self.cols, self.plane
        for s0 in range(0, len(b), step):
            bb, jj, ii = b[s0 : s0 + step], j[s0 : s0 + step, None], i[s0 : s0 + step, None]
            r0 = rmin[bb] + jj
            c0 = cmin[bb] + ii
            if a == 0 and h == 0:
                idx = (r0 + P) * cols + (c0 + P)
                out[s0 : s0 + step] = np.take(self.flat, idx).sum(axis=1, dtype=np.int64)
            else:
                w = np.maximum(rmax[bb] - rmin[bb], cmax[bb] - cmin[bb]) + size  # box side (cells)
                lev = np.take(self._level_of, np.minimum(w, len(self._level_of) - 1))
                wide = lev > self.depth  # wider than the deepest level: bound 255
                idx = np.minimum(lev, self.depth) * plane + (r0 + P) * cols + (c0 + P)
                v = np.take(self.flat, idx)
                v[wide] = 255
                out[s0 : s0 + step] = v.sum(axis=1, dtype=np.int64)
        return out

    def search(self, points_xy_m: np.ndarray, prediction: np.ndarray, d_theta: np.ndarray,
               lower_bound: int | None = None, window: tuple | None = None) -> TileHit | None:
        """Best (score, k, j, i) over rotations ``prediction[2] + d_theta`` and offsets |j|, |i| <=
        n_xy cells; None if no leaf scores ``lower_bound`` or more (both in the correlative
        matcher's units, see :class:`TileHit`). ``window``: :meth:`window` of the same arguments."""
        n_xy, n_k = self.n_xy, len(d_theta)
        w = 2 * n_xy + 1
        r, c, n_dropped = window if window is not None else self.window(points_xy_m, prediction, d_theta)
        const = n_dropped * self.outside
        A = max(0, int(math.ceil(math.log2(n_k)))) if n_k > 1 else 0
        D = max(0, int(math.ceil(math.log2(w))))
        tree = self._angle_tree(r, c, A)
        L = max(A, D)
        # root nodes: level L covers all rotations (one block) and the translation window in blocks
        h0 = min(L, D)
        top = np.arange(-n_xy, n_xy + 1, 1 << h0)
        jj, ii = np.meshgrid(top, top, indexing="ij")
        n_b = tree[min(L, A)][0].shape[0]
        bb = np.repeat(np.arange(n_b), jj.size)
        j, i = np.tile(jj.reshape(-1), n_b), np.tile(ii.reshape(-1), n_b)
        best = -(1 << 62) if lower_bound is None else int(lower_bound) + const
        best_key, best_kji = (1 << 62), None

        def key(k_, j_, i_):
            return (k_.astype(np.int64) * w + (j_ + n_xy)) * w + (i_ + n_xy)

        def children(lv, b_, j_, i_):
            a1, h1 = min(lv, A), min(lv, D)
            a2, h2 = min(lv - 1, A), min(lv - 1, D)
            if a2 < a1:
                nb = tree[a2][0].shape[0]
                b_, j_, i_ = np.repeat(b_ * 2, 2) + np.tile([0, 1], len(b_)), np.repeat(j_, 2), np.repeat(i_, 2)
                ok = b_ < nb
                b_, j_, i_ = b_[ok], j_[ok], i_[ok]
            if h2 < h1:
                s = 1 << h2
                b_ = np.repeat(b_, 4)
                j_ = np.repeat(j_, 4) + np.tile([0, 0, s, s], len(j_))
                i_ = np.repeat(i_, 4) + np.tile([0, s, 0, s], len(i_))
                ok = (j_ <= n_xy) & (i_ <= n_xy)
                b_, j_, i_ = b_[ok], j_[ok], i_[ok]
            return b_, j_, i_

        def consider(scores, b_, j_, i_):
            nonlocal best, best_key, best_kji
            if len(scores) == 0:
                return
            m = int(scores.max())
            if m < best:
                return
            sel = scores == m
            keys = key(b_[sel], j_[sel], i_[sel])
            a_ = int(np.argmin(keys))
            if m > best or int(keys[a_]) < best_key:
                best, best_key = m, int(keys[a_])
                best_kji = (int(b_[sel][a_]), int(j_[sel][a_]), int(i_[sel][a_]))

        for lv in range(L, -1, -1):
            if len(bb) == 0:
                break
            bnd = self._bounds(tree, min(lv, A), min(lv, D), bb, j, i)
            if lv == 0:
                consider(bnd, bb, j, i)
                break
            keep = bnd >= best
            bb, j, i, bnd = bb[keep], j[keep], i[keep], bnd[keep]
            if len(bb) == 0:
                break
            if len(bnd) <= 4 * self.greedy_starts:
                bb, j, i = children(lv, bb, j, i)  # a thin front: expanding costs less than descents
                continue
            # greedy descents from the most promising nodes: reachable scores that prune the rest
            g = min(self.greedy_starts, len(bnd))
            sel = np.argpartition(-bnd, g - 1)[:g] if g < len(bnd) else np.arange(len(bnd))
            gb, gj, gi = bb[sel], j[sel], i[sel]
            for gl in range(lv, 0, -1):
                cb, cj, ci = children(gl, gb, gj, gi)
                owner = np.repeat(np.arange(len(gb)), _child_counts(gl, gb, gj, gi, A, D, n_xy, tree))
                cs = self._bounds(tree, min(gl - 1, A), min(gl - 1, D), cb, cj, ci)
                order = np.lexsort((-cs, owner))
                first = np.r_[True, owner[order][1:] != owner[order][:-1]]
                pick = order[first]
                gb, gj, gi = cb[pick], cj[pick], ci[pick]
                gs = cs[pick]
            consider(gs, gb, gj, gi)
            keep = bnd >= best
            bb, j, i = children(lv, bb[keep], j[keep], i[keep])
        if best_kji is None:
            return None
        return TileHit(int(best) - const, *best_kji, int(best))


def _child_counts(lv, b_, j_, i_, A, D, n_xy, tree) -> np.ndarray:
    """Number of valid children of each node at level lv (as ``children`` keeps them)."""
    a1, h1 = min(lv, A), min(lv, D)
    a2, h2 = min(lv - 1, A), min(lv - 1, D)
    n = np.ones(len(b_), dtype=np.int64)
    if a2 < a1:
        nb = tree[a2][0].shape[0]
        n = n * (1 + (b_ * 2 + 1 < nb))
    if h2 < h1:
        s = 1 << h2
        n = n * ((1 + (j_ + s <= n_xy)) * (1 + (i_ + s <= n_xy)))
    return n


def search_result(matcher: CorrelativeMatcher, cost_map: CostMap, hit: TileHit, points_xy_m: np.ndarray,
                  prediction: np.ndarray, d_theta: np.ndarray, n_xy: int) -> SearchResult:
    """The :class:`SearchResult` the correlative matcher reports for the leaf ``hit`` of the window
    around ``prediction`` (pose, integer score, normalised score, index)."""
    res = cost_map.resolution_m
    pred = np.asarray(prediction, float)
    th = float(pred[2]) + float(d_theta[hit.k])
    pose = np.array([pred[0] + hit.i * res, pred[1] + hit.j * res, math.remainder(th, 2 * math.pi)])
    n = len(points_xy_m)
    w = 2 * n_xy + 1
    return SearchResult(pose, int(hit.score), float(hit.score_all) / (255.0 * n) if n else 0.0, (hit.k, hit.j, hit.i),
                        len(d_theta) * w * w, 0)
