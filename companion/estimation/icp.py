"""Point-to-line ICP in {x, y, psi} with a grid nearest-neighbour lookup (paper Sect. II-B).

Given a reference scan (points in its own level frame) and a new scan, find the planar rigid
transform ``T = (x, y, psi)`` that maps the new scan's points into the reference frame:
``q ~ R(psi) p + t``. Each iteration (Censi's PL-ICP in its Gauss-Newton form):

1. transform the new points with the current estimate;
2. look up each point's nearest reference point in the :class:`NearestNeighbourGrid` (one array
   read) and take the reference normal ``n`` there (precomputed from its scan neighbours);
3. drop pairs farther than a threshold that shrinks over the iterations, and weight the rest
   with a Huber kernel on the point-to-line residual ``e = n . (R p + t - q)``;
4. solve the 3x3 normal equations ``(J^T W J) d = -J^T W e`` with
   ``J = [n_x, n_y, n . (dR/dpsi p)]`` plus the motion prior as a Gaussian term, and update.

The covariance is ``sigma^2 (J^T W J + P^-1)^-1`` with ``sigma^2`` from the weighted residuals.
Degenerate geometry (a long featureless corridor) shows as a small eigenvalue of the
information ``J^T W J``: along that direction the scans say nothing, so the estimate there is
the prior's and the covariance reports the prior's uncertainty, not a falsely small one.
``IcpResult.degenerate`` flags it with the direction.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from companion.estimation.nn_grid import NearestNeighbourGrid
from floorhop.config import Section, param


class IcpConfig(Section):
    grid_resolution_m: float = param(0.04, "cell size of the nearest-neighbour grid", "m", ge=0.005, le=0.5)
    max_iterations: int = param(20, "Gauss-Newton iterations at most", "", ge=1, le=200)
    converged_m: float = param(1e-4, "stop when the update is below this (translation)", "m", ge=0.0)
    converged_rad: float = param(1e-5, "stop when the update is below this (rotation)", "rad", ge=0.0)
    max_pair_distance_m: float = param(1.0, "initial pair rejection distance", "m", ge=0.01, le=5.0)
    min_pair_distance_m: float = param(0.08, "final pair rejection distance (after shrinking)", "m", ge=0.005, le=5.0)
    huber_m: float = param(0.03, "Huber kernel width on the point-to-line residual", "m", ge=1e-4, le=1.0)
    min_pairs: int = param(30, "fewer accepted pairs than this: the match fails", "", ge=3)
    normal_neighbours: int = param(3, "reference neighbours each side used for a point's normal", "", ge=1, le=10)
    max_normal_gap_m: float = param(0.3, "neighbours farther apart than this do not define a normal", "m", ge=0.01)
    reference_spacing_m: float = param(0.05, "reference points thinned to one per this much scan path (normals span several)", "m", ge=0.0, le=1.0)
    scan_spacing_m: float = param(0.10, "new-scan points thinned to one per this much scan path before matching", "m", ge=0.0, le=1.0)
    range_sigma_m: float = param(0.015, "floor of the residual std used in the covariance", "m", ge=1e-4)
    degeneracy_ratio: float = param(0.02, "information eigenvalue ratio (min/max, translation) below which the geometry is degenerate", "", ge=0.0, le=1.0)


@dataclass
class IcpResult:
    """Transform new->reference ``(x_m, y_m, psi_rad)``, its 3x3 covariance (m^2, rad^2), and quality."""

    pose: np.ndarray
    covariance: np.ndarray
    pairs: int
    iterations: int
    rms_m: float
    ok: bool
    degenerate: bool
    degenerate_dir: np.ndarray
    information: np.ndarray = field(default_factory=lambda: np.zeros((3, 3)))
    """the scans' own information on (x, y, psi) (3x3, 1/m^2, 1/rad^2), without the prior: zero
    along a degenerate direction (projected out), so a filter fusing the match can tell what the
    scans observed from what it told them"""


def scan_normals(points: np.ndarray, k: int, max_gap_m: float) -> tuple[np.ndarray, np.ndarray]:
    """Unit normals (M, 2) of ordered scan points from the line through their neighbours
    (i-k .. i+k, principal axis of the covariance), and a validity mask (M,)."""
    m = len(points)
    normals = np.zeros((m, 2))
    valid = np.zeros(m, bool)
    if m < 2 * k + 1:
        return normals, valid
    idx = np.arange(m)[:, None] + np.arange(-k, k + 1)[None, :]
    idx = np.clip(idx, 0, m - 1)
    nb = points[idx]  # (M, 2k+1, 2)
    c = nb - nb.mean(axis=1, keepdims=True)
    sxx = np.einsum("ij,ij->i", c[:, :, 0], c[:, :, 0])
    syy = np.einsum("ij,ij->i", c[:, :, 1], c[:, :, 1])
    sxy = np.einsum("ij,ij->i", c[:, :, 0], c[:, :, 1])
    # normal = eigenvector of the smallest eigenvalue of [[sxx, sxy], [sxy, syy]]
    theta = 0.5 * np.arctan2(2 * sxy, sxx - syy)  # principal (line) direction
    normals[:, 0] = -np.sin(theta)
    normals[:, 1] = np.cos(theta)
    span = np.linalg.norm(nb[:, -1] - nb[:, 0], axis=1)
    gaps = np.linalg.norm(np.diff(nb, axis=1), axis=2).max(axis=1)
    valid = (gaps < max_gap_m) & (span > 1e-6)
    valid[:k] = False
    valid[-k:] = False
    return normals, valid


def downsample_by_arc(points: np.ndarray, spacing_m: float, smooth: int = 7) -> np.ndarray:
    """Ordered scan points thinned to about one per ``spacing_m`` of path along the scan (adaptive:
    dense near the sensor, where beams crowd, untouched far away where they are sparse).

    The path is measured on the points smoothed by a moving average of ``smooth`` points: near a
    wall the beams are millimetres apart and the range noise is centimetres, so the raw polyline
    zig-zags and is several times longer than the wall. Thinned by it, the kept points were a
    centimetre or two apart, and normals from a few of them were tens of degrees off: along a
    featureless corridor that was false information along the corridor (a wrong minimum with a
    tiny covariance)."""
    if len(points) < 3 or spacing_m <= 0:
        return points
    q = points
    if smooth > 1 and len(points) > smooth:
        c = np.cumsum(np.vstack([np.zeros((1, 2)), points]), axis=0)
        h = smooth // 2
        lo = np.clip(np.arange(len(points)) - h, 0, len(points) - 1)
        hi = np.clip(np.arange(len(points)) + h, 0, len(points) - 1)
        q = (c[hi + 1] - c[lo]) / (hi - lo + 1)[:, None]
    step = np.linalg.norm(np.diff(q, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(step)])
    bins = np.floor(cum / spacing_m).astype(np.int64)
    keep = np.ones(len(points), bool)
    keep[1:] = bins[1:] != bins[:-1]
    return points[keep]


class ReferenceScan:
    """A reference scan prepared once for many matches: thinned points, lookup grid and normals.

    For the matcher's inner loop the grid is also kept as one flat table whose cells map straight
    to a row of ``rows = [q_x, q_y, n_x, n_y, n . q]``; cells whose nearest point has no valid
    normal, and the grid's border cells (where out-of-grid queries are clipped to), map to a
    sentinel row far away, which no distance threshold accepts. So an iteration needs no masks.
    """

    def __init__(self, points: np.ndarray, cfg: IcpConfig):
        self.points = downsample_by_arc(np.asarray(points, dtype=np.float64), cfg.reference_spacing_m)
        self.normals, self.normal_ok = scan_normals(self.points, cfg.normal_neighbours, cfg.max_normal_gap_m)
        self.grid = NearestNeighbourGrid(self.points, cfg.grid_resolution_m, margin_m=cfg.max_pair_distance_m + 0.2)
        m = len(self.points)
        rows = np.empty((m + 1, 5))
        rows[:m, :2] = self.points
        rows[:m, 2:4] = self.normals
        rows[:m, 4] = np.einsum("ij,ij->i", self.points, self.normals)
        rows[m] = (_FAR, _FAR, 0.0, 0.0, 0.0)
        self.rows = rows
        table = self.grid.table.copy()  # (ny, nx) -> point index, -1 outside
        table[table >= 0] = np.where(self.normal_ok[table[table >= 0]], table[table >= 0], m)
        table[table < 0] = m
        table[0, :] = table[-1, :] = m
        table[:, 0] = table[:, -1] = m
        self.flat_table = table.reshape(-1)


_FAR = 1e9


class Icp:
    """Point-to-line ICP step object: ``match(reference, points, guess, prior_cov) -> IcpResult``."""

    def __init__(self, cfg: IcpConfig | None = None):
        self.cfg = cfg or IcpConfig()

    def match(self, ref: ReferenceScan, points: np.ndarray, guess=(0.0, 0.0, 0.0),
              prior_cov: np.ndarray | None = None) -> IcpResult:
        """Align ``points`` (N, 2, new scan frame) to ``ref``, starting at ``guess`` (x, y, psi).

        ``prior_cov`` (3x3): uncertainty of ``guess`` (a motion prior from IMU and velocity); it
        regularises the solution and is what the result falls back on along degenerate directions.
        """
        cfg = self.cfg
        p = np.asarray(points, dtype=np.float64)
        p0, p1 = np.ascontiguousarray(p[:, 0]), np.ascontiguousarray(p[:, 1])
        x = np.array(guess, dtype=np.float64)
        x0 = x.copy()
        P_inv = np.linalg.inv(prior_cov) if prior_cov is not None else np.zeros((3, 3))
        thr = cfg.max_pair_distance_m
        shrink = (cfg.min_pair_distance_m / cfg.max_pair_distance_m) ** (1.0 / max(1, cfg.max_iterations // 2))
        g = ref.grid
        ox, oy = g.origin
        inv_res = 1.0 / g.res
        nx_cells, ny_cells = g.shape
        rows, table = ref.rows, ref.flat_table
        huber = cfg.huber_m
        it = 0
        H = np.zeros((3, 3))
        degenerate, v = False, np.zeros(2)
        pairs = 0
        rms = np.inf
        sigma2 = cfg.range_sigma_m ** 2
        J = np.empty((len(p0), 3))
        d_prev = np.full(3, np.inf)
        for it in range(1, cfg.max_iterations + 1):
            c, s = np.cos(x[2]), np.sin(x[2])
            px = c * p0 - s * p1 + x[0]
            py = s * p0 + c * p1 + x[1]
            ix = ((px - ox) * inv_res).astype(np.int64)
            iy = ((py - oy) * inv_res).astype(np.int64)
            np.clip(ix, 0, nx_cells - 1, out=ix)
            np.clip(iy, 0, ny_cells - 1, out=iy)
            r = rows[table[iy * nx_cells + ix]]
            dx, dy = px - r[:, 0], py - r[:, 1]
            close = dx * dx + dy * dy < thr * thr
            pairs = int(np.count_nonzero(close))
            if pairs < cfg.min_pairs:
                return self._fail(x, it, pairs, prior_cov)
            nx, ny = r[:, 2], r[:, 3]
            e = nx * px + ny * py - r[:, 4]
            ae = np.abs(e)
            w = np.where(ae <= huber, 1.0, huber / np.maximum(ae, 1e-12)) * close
            # d/dpsi of R p = [-(py - t_y), px - t_x]
            J[:, 0] = nx
            J[:, 1] = ny
            J[:, 2] = ny * (px - x[0]) - nx * (py - x[1])
            Jw = J * w[:, None]
            H = Jw.T @ J
            gv = Jw.T @ e
            degenerate, v = self._degeneracy(H)
            if degenerate:
                # the scans carry no information along v (what little there is comes from noisy
                # normals): project it out so that direction is the prior's alone.
                Pv = np.eye(3)
                Pv[:2, :2] -= np.outer(v, v)
                H = Pv @ H @ Pv
                gv = Pv @ gv
            we = w * e
            sw = float(w.sum())
            sigma2 = max(float(we @ e) / max(1.0, sw - 3), cfg.range_sigma_m ** 2)
            rms = float(np.sqrt((e * e) @ close / pairs))
            # prior as a Gaussian term, in units of the residual variance
            r_prior = x - x0
            r_prior[2] = (r_prior[2] + np.pi) % (2 * np.pi) - np.pi
            A = H + sigma2 * P_inv
            b = -(gv + sigma2 * P_inv @ r_prior)
            d = _solve(A, b)
            x = x + d
            thr = max(cfg.min_pair_distance_m, thr * shrink)
            if np.hypot(d[0], d[1]) < cfg.converged_m and abs(d[2]) < cfg.converged_rad:
                break
            # a 2-cycle between two sets of grid neighbours: stop half way between them
            s2 = d + d_prev
            if np.hypot(s2[0], s2[1]) < cfg.converged_m and abs(s2[2]) < cfg.converged_rad:
                x = x - 0.5 * d
                break
            d_prev = d
        x[2] = (x[2] + np.pi) % (2 * np.pi) - np.pi
        info = H / sigma2 + P_inv
        cov = np.linalg.pinv(info) if prior_cov is None else np.linalg.inv(info)
        if degenerate and prior_cov is None:
            # no prior to fall back on: report a large variance along the unobservable direction
            cov[:2, :2] += 1e2 * np.outer(v, v)
        return IcpResult(x, cov, pairs, it, rms, True, degenerate, v if degenerate else np.zeros(2), H / sigma2)

    def _degeneracy(self, H: np.ndarray) -> tuple[bool, np.ndarray]:
        return translation_degeneracy(H, self.cfg.degeneracy_ratio)

    def _fail(self, x, it, pairs, prior_cov) -> IcpResult:
        cov = prior_cov.copy() if prior_cov is not None else np.diag([1e2, 1e2, 1e1])
        return IcpResult(x, cov, pairs, it, float("inf"), False, False, np.zeros(2))


def translation_degeneracy(H: np.ndarray, ratio: float) -> tuple[bool, np.ndarray]:
    """Is the translation information of ``H`` (3x3, x, y, psi) ill-conditioned (a corridor:
    smallest/largest eigenvalue of the 2x2 translation block below ``ratio``)? and its weakest
    direction (unit 2-vector; closed-form eigen-decomposition)."""
    a, b, d = H[0, 0], H[0, 1], H[1, 1]
    m, r = 0.5 * (a + d), math.hypot(0.5 * (a - d), b)
    lo, hi = m - r, m + r
    if abs(b) > 1e-12 * max(abs(a), abs(d), 1e-300):
        vec = np.array([b, lo - a])
    else:
        vec = np.array([1.0, 0.0]) if a <= d else np.array([0.0, 1.0])
    vec = vec / np.hypot(vec[0], vec[1])
    return bool(lo < ratio * max(hi, 1e-12)), vec


def project_degenerate(H: np.ndarray, ratio: float) -> tuple[np.ndarray, bool, np.ndarray]:
    """``H`` (3x3 information, x, y, psi) with its weakest translation direction projected out
    when the geometry is degenerate (see :func:`translation_degeneracy`): what little information
    a featureless corridor shows along itself comes from noisy normals, and would make a
    covariance falsely small there. Returns (H', degenerate, direction)."""
    degenerate, v = translation_degeneracy(H, ratio)
    if not degenerate:
        return H, False, v
    Pv = np.eye(3)
    Pv[:2, :2] -= np.outer(v, v)
    return Pv @ H @ Pv, True, v


def _solve(A: np.ndarray, b: np.ndarray) -> np.ndarray:
    try:
        return np.linalg.solve(A, b)
    except np.linalg.LinAlgError:
        return np.linalg.lstsq(A, b, rcond=None)[0]
