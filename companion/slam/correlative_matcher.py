"""Windowed exhaustive scan matching on a likelihood-field cost map (paper Sect. II-C).

Search: every pose ``(pred_x + i*res, pred_y + j*res, pred_theta + k*dtheta)`` with ``|i|, |j| <=
n_xy``, ``|k| <= n_theta`` is scored by the sum over the (voxel-filtered) scan points of the
uint8 likelihood field at their cells. The scan is rotated once per angle and then translated in
whole cells (integer lookups), as Olson's correlative matcher (Olson 2009). Branch and bound over
translations on max-pooled grids (Hess et al. 2016, Cartographer's fast correlative scan matcher)
returns EXACTLY the best pose of the full window (same integer scores, ties broken towards the
lowest (k, j, i) index), checked against :meth:`CorrelativeMatcher.search_brute_force`.

Refinement: Levenberg-Marquardt on ``sum (1 - f(T p))^2`` with ``f`` the bilinear-interpolated
float likelihood field and all scan points, to sub-cell accuracy.

Covariance: the score surface around the best pose (Olson 2009, Sect. IV): weights
``exp(N (s - s_max) / s_max)`` over a neighbourhood, plus the discretisation variance.

Pure numpy.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from companion.slam.cost_map import CostMap, max_pool_pyramid
from floorhop.config import Section, param

log = logging.getLogger(__name__)

_BATCH_ELEMS = 1 << 18  # gather at most this many (candidate, point) pairs at once


class MatcherConfig(Section):
    """Correlative matcher parameters."""

    window_xy_m: float = param(1.5, "half-width of the translation search window", unit="m", ge=0.0, le=20.0)
    window_theta_rad: float = param(0.7, "half-width of the rotation search window", unit="rad", ge=0.0, le=math.pi)
    angular_step_rad: float = param(
        0.0, "rotation step; 0 = one cell of arc at a far search point (Cartographer)", unit="rad", ge=0.0, le=0.2
    )
    angular_step_range_percentile: float = param(
        90.0, "automatic rotation step: range percentile of the search points that moves one cell", ge=0.0, le=100.0
    )
    min_angular_step_rad: float = param(0.002, "lower bound on the automatic rotation step", unit="rad", ge=1e-5, le=0.2)
    sigma_search_m: float = param(0.10, "likelihood field width used by the search", unit="m", ge=0.005, le=2.0)
    unknown_score: float = param(
        0.3, "search score of an unexplored cell relative to an obstacle (1); known-free cells score 0", ge=0.0, le=0.99
    )
    prior_translation_weight: float = param(
        0.0, "search prior: normalised score lost per squared metre away from the prediction", unit="1/m^2", ge=0.0
    )
    prior_rotation_weight: float = param(
        0.0, "search prior: normalised score lost per squared radian away from the prediction", unit="1/rad^2", ge=0.0
    )
    free_weight: float = param(
        0.3, "weight of free-space samples along the beams (they lose it on an obstacle); 0: off", ge=0.0, le=1.0
    )
    sigma_free_m: float = param(0.05, "obstacle width seen by the free-space samples", unit="m", ge=0.005, le=1.0)
    sigma_refine_m: float = param(0.05, "likelihood field width used by the refinement", unit="m", ge=0.005, le=2.0)
    max_depth: int = param(6, "branch-and-bound levels (coarsest node covers 2^depth cells)", ge=0, le=10)
    bnb_greedy_starts: int = param(8, "branch and bound: greedy descents per level that seed the lower bound", ge=1, le=1024)
    refine: bool = param(True, "refine the search result to sub-cell accuracy")
    refine_iterations: int = param(20, "maximum Levenberg-Marquardt iterations", ge=1, le=200)
    refine_max_shift_m: float = param(0.15, "refinement further than this from the search pose is rejected", unit="m", ge=0.0)


@dataclass
class SearchResult:
    """Best pose of the window search: pose (m, m, rad), integer score, normalised score in [0, 1]."""

    pose_xy_theta: np.ndarray
    score: int
    score_norm: float
    index_kji: tuple[int, int, int]
    n_candidates: int
    n_evaluated: int


@dataclass
class MatchResult:
    """Matched pose (m, m, rad) with its 3x3 covariance (x, y, theta), and the search details."""

    pose_xy_theta: np.ndarray
    covariance: np.ndarray
    search: SearchResult
    refined: bool
    refine_score: float = float("nan")
    extra: dict = field(default_factory=dict)


def voxel_filter_indices(points_xy_m: np.ndarray, voxel_m: float) -> np.ndarray:
    """Indices (sorted) of the first point of each ``voxel_m`` square."""
    p = np.asarray(points_xy_m, dtype=np.float32).reshape(-1, 2)
    if voxel_m <= 0 or len(p) == 0:
        return np.arange(len(p))
    key = np.floor(p / voxel_m).astype(np.int64)
    flat = (key[:, 0] << 32) ^ (key[:, 1] & 0xFFFFFFFF)
    _, first = np.unique(flat, return_index=True)
    return np.sort(first)


def voxel_filter(points_xy_m: np.ndarray, voxel_m: float) -> np.ndarray:
    """Keep the first point of each ``voxel_m`` square (order preserved)."""
    p = np.asarray(points_xy_m, dtype=np.float32).reshape(-1, 2)
    return p[voxel_filter_indices(p, voxel_m)]


def adaptive_voxel_filter(points_xy_m: np.ndarray, min_points: int = 150, max_voxel_m: float = 0.5, min_voxel_m: float = 0.02) -> np.ndarray:
    """The coarsest voxel filter (halving from ``max_voxel_m``) that keeps at least ``min_points``."""
    p = np.asarray(points_xy_m, dtype=np.float32).reshape(-1, 2)
    if len(p) <= min_points:
        return p
    size = max_voxel_m
    while size >= min_voxel_m:
        q = voxel_filter(p, size)
        if len(q) >= min_points:
            return q
        size *= 0.5
    return p


class _Prepared:
    """A cost map's uint8 score planes padded by ``margin`` cells and max-pooled for branch and bound.

    Plane 0 scores beam end points (hits), plane 1 scores free-space samples along the beams
    (``255 w (1 - obstacle likelihood)``); both live in one flat array per level.
    """

    @staticmethod
    def key_of(cfg: "MatcherConfig", depth: int) -> tuple:
        """What the planes depend on besides the cost map: prepare again when it changes."""
        return (cfg.sigma_search_m, cfg.unknown_score, cfg.free_weight, cfg.sigma_free_m, depth)

    def __init__(self, cost_map: CostMap, cfg: "MatcherConfig", depth: int, margin: int) -> None:
        self.cost_map, self.depth, self.margin = cost_map, depth, margin
        self.key = self.key_of(cfg, depth)
        self.outside = (cost_map.unknown_u8(cfg.unknown_score), int(round(255.0 * cfg.free_weight)))
        hit = np.pad(cost_map.score_u8(cfg.sigma_search_m, cfg.unknown_score), margin, constant_values=self.outside[0])
        self.rows, self.cols = hit.shape
        self.plane = hit.size
        n_planes = 2 if cfg.free_weight > 0 else 1
        pyr = np.empty((depth + 1, n_planes, self.rows, self.cols), dtype=np.uint8)
        max_pool_pyramid(hit, depth, out=pyr[:, 0])
        if n_planes == 2:
            f = cost_map.likelihood(cfg.sigma_free_m)
            free = np.round(255.0 * cfg.free_weight * (1.0 - f)).astype(np.uint8)
            max_pool_pyramid(np.pad(free, margin, constant_values=self.outside[1]), depth, out=pyr[:, 1])
        self.levels = [pyr[h].reshape(-1) for h in range(depth + 1)]


class CorrelativeMatcher:
    """Exhaustive window search (branch and bound) plus local refinement against a :class:`CostMap`."""

    def __init__(self, config: MatcherConfig | None = None) -> None:
        self.config = config or MatcherConfig()
        self._prep: _Prepared | None = None

    # ---- set-up ---------------------------------------------------------------------------
    def _window(self, cost_map: CostMap, points: np.ndarray) -> tuple[int, np.ndarray, float]:
        cfg, res = self.config, cost_map.resolution_m
        n_xy = int(math.ceil(cfg.window_xy_m / res - 1e-9))
        step = cfg.angular_step_rad
        if step <= 0:
            r = float(np.percentile(np.hypot(points[:, 0], points[:, 1]), cfg.angular_step_range_percentile)) if len(points) else 1.0
            step = max(math.acos(max(-1.0, 1.0 - res * res / (2.0 * max(r, res) ** 2))), cfg.min_angular_step_rad)
        n_th = int(math.floor(cfg.window_theta_rad / step + 1e-9))
        return n_xy, np.arange(-n_th, n_th + 1) * step, step

    def _prepare(self, cost_map: CostMap, n_xy: int) -> _Prepared:
        depth = min(self.config.max_depth, max(0, int(math.ceil(math.log2(2 * n_xy + 1)))))
        # room for every read: window offsets (+3 for the covariance), pooled windows, the sink
        margin = 2 * (n_xy + 4) + (1 << depth)
        p = self._prep
        cfg = self.config
        key = _Prepared.key_of(cfg, depth)
        if p is None or p.cost_map is not cost_map or p.key != key or p.margin < margin:
            p = self._prep = _Prepared(cost_map, cfg, depth, margin)
        return p

    def _discretise(self, prep: _Prepared, points: np.ndarray, prediction: np.ndarray, d_theta: np.ndarray, n_xy: int, plane: int = 0):
        """Flat base indices (K, N') of the rotated points into score plane ``plane``, keeping the
        points that can score differently at all, and the number dropped."""
        cm = prep.cost_map
        th = float(prediction[2]) + d_theta
        c, s = np.cos(th)[:, None], np.sin(th)[:, None]
        px, py = points[:, 0][None, :].astype(np.float64), points[:, 1][None, :].astype(np.float64)
        wx = c * px - s * py + (float(prediction[0]) - cm.origin_xy_m[0])
        wy = s * px + c * py + (float(prediction[1]) - cm.origin_xy_m[1])
        ci = np.floor(wx / cm.resolution_m).astype(np.int64)
        ri = np.floor(wy / cm.resolution_m).astype(np.int64)
        rows0, cols0 = cm.shape
        # A point whose cell stays off the map for every translation of the window scores the
        # same ("outside") for every candidate: dropping it changes no ranking.
        reach = (ci >= -n_xy) & (ci < cols0 + n_xy) & (ri >= -n_xy) & (ri < rows0 + n_xy)
        keep = reach.any(axis=0)
        ci, ri, reach = ci[:, keep], ri[:, keep], reach[:, keep]
        m = prep.margin
        base = (ri + m) * prep.cols + (ci + m)
        # where a kept point is out of reach at some angle, it reads a cell deep inside the
        # padding (the "sink") whose every window and pooled read stays in the padding, so it
        # scores "outside" for every candidate and bound at that angle
        sink = (n_xy + 4) * (prep.cols + 1)
        base = np.where(reach, base, sink) + plane * prep.plane
        return base.astype(np.int32), th, int((~keep).sum())

    def _scores(self, level: np.ndarray, base: np.ndarray, k: np.ndarray, off: np.ndarray) -> np.ndarray:
        """Sum over points of ``level[base[k] + off]`` for each candidate (int64)."""
        n = base.shape[1]
        out = np.empty(len(k), dtype=np.int64)
        step = max(1, _BATCH_ELEMS // max(n, 1))
        off = off.astype(np.int32)
        for a in range(0, len(k), step):
            idx = base[k[a : a + step]]
            idx += off[a : a + step, None]  # in place: a broadcast add would allocate again
            out[a : a + step] = np.take(level, idx).sum(axis=1, dtype=np.int32)
        return out

    # ---- search ---------------------------------------------------------------------------
    def _setup(
        self,
        cost_map: CostMap,
        points_xy_m: np.ndarray,
        prediction: np.ndarray,
        free_xy_m: np.ndarray | None = None,
        prior_xy_m: np.ndarray | None = None,
    ):
        pts = np.asarray(points_xy_m, dtype=np.float32).reshape(-1, 2)
        pred = np.asarray(prediction, dtype=np.float64)
        n_xy, d_theta, step = self._window(cost_map, pts)
        prep = self._prepare(cost_map, n_xy)
        base, th, n_dropped = self._discretise(prep, pts, pred, d_theta, n_xy)
        self._n_hit_base = base.shape[1]
        self._dropped_score = n_dropped * prep.outside[0]
        if free_xy_m is not None and len(free_xy_m) and self.config.free_weight > 0:
            fb, _, nf = self._discretise(prep, np.asarray(free_xy_m, np.float32).reshape(-1, 2), pred, d_theta, n_xy, plane=1)
            base = np.concatenate([base, fb], axis=1)
        # Integer prior penalties (score units): per prior centre c, separable tables over the
        # window's i and j offsets; the penalty is the smallest over the centres. Each table is a
        # rounded convex sequence, so its minimum over a node's interval sits at its argmin
        # clipped into the interval: node bounds stay exact.
        cfg, res, unit = self.config, cost_map.resolution_m, 255.0 * len(pts)
        centres = pred[None, :2] if prior_xy_m is None else np.asarray(prior_xy_m, dtype=np.float64).reshape(-1, 2)
        offs = np.arange(-n_xy, n_xy + 1) * res
        d = offs[None, None, :] - (centres - pred[:2])[:, :, None]  # (C, 2 axes x/y, 2n+1)
        self._pen = np.round(unit * cfg.prior_translation_weight * d * d).astype(np.int64)
        self._pen_arg = np.argmin(self._pen, axis=2) - n_xy  # (C, 2)
        self._pen_th = np.round(unit * cfg.prior_rotation_weight * d_theta * d_theta).astype(np.int64)
        return pts, pred, n_xy, d_theta, prep, base, th

    def _penalty(self, n_xy: int, k: np.ndarray, j: np.ndarray, i: np.ndarray, size: int) -> np.ndarray:
        """Smallest prior penalty over nodes covering offsets [j, j+size) x [i, i+size) at angle k."""
        j1, i1 = np.minimum(j + size - 1, n_xy), np.minimum(i + size - 1, n_xy)
        best = None
        for c in range(len(self._pen)):
            im = np.clip(self._pen_arg[c, 0], i, i1)
            jm = np.clip(self._pen_arg[c, 1], j, j1)
            p = self._pen[c, 0, im + n_xy] + self._pen[c, 1, jm + n_xy]
            best = p if best is None else np.minimum(best, p)
        return self._pen_th[k] + best

    def _result(self, prep, base, pred, th, n_xy, k, j, i, score, n_pts, n_cand, n_eval) -> SearchResult:
        res = prep.cost_map.resolution_m
        pose = np.array([pred[0] + i * res, pred[1] + j * res, math.remainder(float(th[k]), 2 * math.pi)])
        hits = self._scores(prep.levels[0], base[:, : self._n_hit_base], np.array([k]), np.array([j * prep.cols + i]))[0]
        norm = (hits + self._dropped_score) / (255.0 * n_pts) if n_pts else 0.0
        return SearchResult(pose, int(score), float(norm), (int(k), int(j), int(i)), n_cand, n_eval)

    def search_brute_force(
        self,
        cost_map: CostMap,
        points_xy_m: np.ndarray,
        prediction: np.ndarray,
        free_xy_m: np.ndarray | None = None,
        prior_xy_m: np.ndarray | None = None,
    ) -> SearchResult:
        """Score every candidate of the window (the reference the branch and bound must equal)."""
        pts, pred, n_xy, d_theta, prep, base, th = self._setup(cost_map, points_xy_m, prediction, free_xy_m, prior_xy_m)
        w = 2 * n_xy + 1
        jj, ii = np.meshgrid(np.arange(-n_xy, n_xy + 1), np.arange(-n_xy, n_xy + 1), indexing="ij")
        off = (jj * prep.cols + ii).reshape(-1)
        pen_ji = np.min(self._pen[:, 0, ii + n_xy] + self._pen[:, 1, jj + n_xy], axis=0).reshape(-1)
        all_scores = np.empty((len(th), w * w), dtype=np.int64)
        for k in range(len(th)):
            all_scores[k] = self._scores(prep.levels[0], base, np.full(len(off), k), off) - pen_ji - self._pen_th[k]
        flat = int(np.argmax(all_scores))
        k, rem = divmod(flat, w * w)
        j, i = divmod(rem, w)
        best = int(all_scores.reshape(-1)[flat])
        return self._result(prep, base, pred, th, n_xy, k, j - n_xy, i - n_xy, best, len(pts), all_scores.size, all_scores.size)

    def search(
        self,
        cost_map: CostMap,
        points_xy_m: np.ndarray,
        prediction: np.ndarray,
        free_xy_m: np.ndarray | None = None,
        prior_xy_m: np.ndarray | None = None,
    ) -> SearchResult:
        """Branch and bound over the window: the same best pose as :meth:`search_brute_force`.

        ``points_xy_m``: beam end points; ``free_xy_m``: optional samples along the beams short of
        their end (sensor frame), scored on the free-space plane (``free_weight``).
        ``prior_xy_m`` (C, 2): centres of the translation prior (default: the prediction); the
        penalty is the one of the nearest centre."""
        pts, pred, n_xy, d_theta, prep, base, th = self._setup(cost_map, points_xy_m, prediction, free_xy_m, prior_xy_m)
        n_k, w, cols = len(th), 2 * n_xy + 1, prep.cols
        depth = prep.depth
        top = np.arange(-n_xy, n_xy + 1, 1 << depth)
        kk, jj, ii = np.meshgrid(np.arange(n_k), top, top, indexing="ij")
        k, j, i = kk.reshape(-1), jj.reshape(-1), ii.reshape(-1)
        best, best_key, best_kji = None, None, (n_k // 2, 0, 0)
        n_eval = 0

        def key(k_, j_, i_):
            return (k_ * w + (j_ + n_xy)) * w + (i_ + n_xy)

        def bounds(h, k_, j_, i_):
            raw = self._scores(prep.levels[h], base, k_, j_ * cols + i_)
            return raw - self._penalty(n_xy, k_, j_, i_, 1 << h)

        def quads(k_, j_, i_, h):
            """The four children (level h - 1) of each level-h node, and which start in the window."""
            s = 1 << (h - 1)
            ck = np.repeat(k_, 4)
            cj = np.repeat(j_, 4) + np.tile([0, 0, s, s], len(j_))
            ci = np.repeat(i_, 4) + np.tile([0, s, 0, s], len(i_))
            return ck, cj, ci, (cj <= n_xy) & (ci <= n_xy)

        def children(k_, j_, i_, h):
            ck, cj, ci, ok = quads(k_, j_, i_, h)
            return ck[ok], cj[ok], ci[ok]

        def pick(scores, k_, j_, i_):
            """Best score and the lowest key among its ties."""
            m = scores.max()
            sel = scores == m
            keys = key(k_[sel], j_[sel], i_[sel])
            a = int(np.argmin(keys))
            return int(m), int(keys[a]), (int(k_[sel][a]), int(j_[sel][a]), int(i_[sel][a]))

        def offer(scores, k_, j_, i_):
            """Keep the best of these candidates if it beats the best so far (ties: lower key)."""
            nonlocal best, best_key, best_kji
            m, kkey, kji = pick(scores, k_, j_, i_)
            if best is None or m > best or (m == best and kkey < best_key):
                best, best_key, best_kji = m, kkey, kji

        for h in range(depth, -1, -1):
            if len(k) == 0:
                break
            b = bounds(h, k, j, i)
            n_eval += len(k)
            if h == 0:
                offer(b, k, j, i)
                break
            # greedy descents from the most promising nodes give reachable lower bounds
            g_n = min(self.config.bnb_greedy_starts, len(b))
            a = np.argpartition(-b, g_n - 1)[:g_n] if g_n < len(b) else np.arange(len(b))
            gk, gj, gi = k[a], j[a], i[a]
            for g in range(h, 0, -1):
                ck, cj, ci, ok = quads(gk, gj, gi, g)
                cj, ci = np.where(ok, cj, gj.repeat(4)), np.where(ok, ci, gi.repeat(4))
                gb = np.where(ok, bounds(g - 1, ck, cj, ci), np.iinfo(np.int64).min).reshape(-1, 4)
                n_eval += int(ok.sum())
                sel = np.argmax(gb, axis=1) + 4 * np.arange(len(gb))
                gk, gj, gi, gbest = ck[sel], cj[sel], ci[sel], gb.reshape(-1)[sel]
            offer(gbest, gk, gj, gi)
            keep = b >= best
            k, j, i = children(k[keep], j[keep], i[keep], h)
        kb, jb, ib = best_kji
        return self._result(prep, base, pred, th, n_xy, kb, jb, ib, best, len(pts), n_k * w * w, n_eval)

    # ---- refinement and covariance --------------------------------------------------------
    def refine(self, cost_map: CostMap, points_xy_m: np.ndarray, start_xy_theta: np.ndarray) -> tuple[np.ndarray, float]:
        """Levenberg-Marquardt on sum (1 - f)^2 over the bilinear field; returns (pose, mean f)."""
        sigma = self.config.sigma_refine_m
        p = np.asarray(points_xy_m, dtype=np.float64).reshape(-1, 2)
        x = np.asarray(start_xy_theta, dtype=np.float64).copy()

        def residual(pose):
            c, s = math.cos(pose[2]), math.sin(pose[2])
            w = p @ np.array([[c, s], [-s, c]]) + pose[:2]
            val, grad = cost_map.interpolate(w, sigma)
            return 1.0 - val, grad, c, s

        r, grad, c, s = residual(x)
        cost = float(r @ r)
        lam = 1e-3
        for _ in range(self.config.refine_iterations):
            dth = grad[:, 0] * (-s * p[:, 0] - c * p[:, 1]) + grad[:, 1] * (c * p[:, 0] - s * p[:, 1])
            J = -np.column_stack([grad, dth])
            H = J.T @ J
            g = J.T @ r
            step = np.linalg.solve(H + lam * np.diag(np.diag(H) + 1e-9), -g)
            xn = x + step
            rn, gn, cn, sn = residual(xn)
            cn_cost = float(rn @ rn)
            if cn_cost < cost:
                x, r, grad, c, s, cost = xn, rn, gn, cn, sn, cn_cost
                lam = max(lam * 0.3, 1e-7)
                if abs(step[0]) < 1e-5 and abs(step[1]) < 1e-5 and abs(step[2]) < 1e-6:
                    break
            else:
                lam *= 10.0
                if lam > 1e6:
                    break
        x[2] = math.remainder(x[2], 2 * math.pi)
        return x, float(1.0 - r.mean()) if len(r) else 0.0

    def covariance(self, cost_map: CostMap, points_xy_m: np.ndarray, best: SearchResult, prediction: np.ndarray) -> np.ndarray:
        """3x3 (x, y, theta) covariance from the end-point score surface within +-3 cells and
        +-3 angle steps of the best search pose."""
        pts, pred, n_xy, d_theta, prep, base, th = self._setup(cost_map, points_xy_m, prediction)
        kb, jb, ib = best.index_kji
        res = cost_map.resolution_m
        step = float(d_theta[1] - d_theta[0]) if len(d_theta) > 1 else self.config.min_angular_step_rad
        ks = np.arange(max(0, kb - 3), min(len(th), kb + 4))
        js = np.arange(jb - 3, jb + 4)
        kk, jj, ii = np.meshgrid(ks, js, np.arange(ib - 3, ib + 4), indexing="ij")
        kk, jj, ii = kk.reshape(-1), jj.reshape(-1), ii.reshape(-1)
        s = self._scores(prep.levels[0], base, kk, jj * prep.cols + ii).astype(np.float64)
        s_max = max(float(s.max()), 1.0)
        wts = np.exp(base.shape[1] * (s - s_max) / s_max)
        d = np.column_stack([(ii - ib) * res, (jj - jb) * res, (kk - kb) * step])
        mu = (wts[:, None] * d).sum(0) / wts.sum()
        e = d - mu
        cov = (wts[:, None, None] * e[:, :, None] * e[:, None, :]).sum(0) / wts.sum()
        return cov + np.diag([res * res / 12.0, res * res / 12.0, step * step / 12.0])

    def match(
        self,
        cost_map: CostMap,
        search_points_xy_m: np.ndarray,
        prediction_xy_theta: np.ndarray,
        refine_points_xy_m: np.ndarray | None = None,
        free_points_xy_m: np.ndarray | None = None,
        prior_xy_m: np.ndarray | None = None,
    ) -> MatchResult:
        """Search the window around the prediction, then refine with ``refine_points`` (default:
        the search points). Points are in the sensor frame; poses in the cost map's frame."""
        sr = self.search(cost_map, search_points_xy_m, prediction_xy_theta, free_points_xy_m, prior_xy_m)
        cov = self.covariance(cost_map, search_points_xy_m, sr, prediction_xy_theta)
        pose, refined, fscore = sr.pose_xy_theta.copy(), False, float("nan")
        if self.config.refine and sr.score > 0:
            rp = search_points_xy_m if refine_points_xy_m is None else refine_points_xy_m
            cand, fscore = self.refine(cost_map, rp, sr.pose_xy_theta)
            if np.hypot(*(cand[:2] - sr.pose_xy_theta[:2])) <= self.config.refine_max_shift_m:
                pose, refined = cand, True
        return MatchResult(pose, cov, sr, refined, fscore)
