"""The pose graph over keyframes of all floors (paper Sect. III-C), with two optimisers.

Nodes are keyframe poses ``(x_m, y_m, psi_rad)`` in the plan (north, east, yaw) — one Pose2
graph for all floors: the floors share the plan frame and are linked by the odometry edges
through the stairwell (the altitude filter carries the height, which the graph does not need).
Edges: odometry/SLAM (consecutive keyframes) and loop closures (within a floor only), each a
relative pose with a covariance; loop edges get a Huber kernel (gtsam robust noise model) so a
false closure that slipped past verification cannot drag the map far.

Optimisers, selectable (``PoseGraph(optimiser=...)``):

- ``"isam2"``: gtsam's iSAM2 (Kaess et al.), handed only the new factors and values at each
  update (as the GTSAM ``VisualISAM2Example`` does), relinearising as needed — the "more
  advanced technique" the paper points to.
- ``"contraction"``: the paper's incremental approximate loop contraction (Sect. III-C, Fig. 3).
  On a closure i -> j (j the newer node) the residual ``e = T_j^-1 * (T_i * Z_ij)`` is spread
  along the chain of nodes i+1..j in proportion to their accumulated odometry uncertainty
  (translation and rotation separately, rotation first so that the positions move with the
  corrected headings); the closed loop is then *contracted*: its nodes are frozen relative to
  each other and never optimised again, and later closures move only nodes after the last
  contracted loop (or the whole frozen block rigidly). It costs O(loop length) per closure.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from floorhop.geometry import se2_compose, se2_between, se2_inverse, wrap_angle


@dataclass
class Edge:
    i: int
    j: int
    z: np.ndarray  # relative pose of j in i's frame (x, y, psi)
    cov: np.ndarray  # 3x3, (x, y, psi)
    loop: bool


def _noise(cov: np.ndarray, robust: bool, huber_k: float):
    base = gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov, float))
    if not robust:
        return base
    return gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(huber_k), base)


class PoseGraph:
    """Keyframe pose graph; ``add_node``/``add_odometry``/``add_loop`` then ``update()``."""

    def __init__(self, optimiser: str = "isam2", huber_k: float = 1.345, relinearize_skip: int = 1):
        if optimiser not in ("isam2", "contraction"):
            raise ValueError(f"optimiser must be 'isam2' or 'contraction', got {optimiser!r}")
        self.optimiser = optimiser
        self.huber_k = huber_k
        self.poses: dict[int, np.ndarray] = {}
        self.floor: dict[int, int] = {}
        self.edges: list[Edge] = []
        self.order: list[int] = []
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        params = gtsam.ISAM2Params()
        params.relinearizeSkip = relinearize_skip
        self._isam = gtsam.ISAM2(params)
        self._odo_var_cum: dict[int, np.ndarray] = {}
        self._frozen_upto = -1  # index in self.order of the last node inside a contracted loop
        self.closures = 0

    # --- building the graph -----------------------------------------------------------------
    def add_node(self, key: int, pose, floor: int = 0, prior_cov: np.ndarray | None = None) -> None:
        pose = np.asarray(pose, float)
        self.poses[key] = pose.copy()
        self.floor[key] = floor
        self.order.append(key)
        self._new_values.insert(key, gtsam.Pose2(*pose))
        if len(self.order) == 1 or prior_cov is not None:
            cov = prior_cov if prior_cov is not None else np.diag([1e-6, 1e-6, 1e-8])
            self._new_factors.add(gtsam.PriorFactorPose2(key, gtsam.Pose2(*pose), _noise(cov, False, 0)))
            self._odo_var_cum[key] = np.zeros(2)

    def add_odometry(self, i: int, j: int, z, cov) -> None:
        z, cov = np.asarray(z, float), np.asarray(cov, float)
        self.edges.append(Edge(i, j, z, cov, False))
        self._new_factors.add(gtsam.BetweenFactorPose2(i, j, gtsam.Pose2(*z), _noise(cov, False, 0)))
        prev = self._odo_var_cum.get(i, np.zeros(2))
        self._odo_var_cum[j] = prev + np.array([cov[0, 0] + cov[1, 1], cov[2, 2]])

    def add_loop(self, i: int, j: int, z, cov) -> None:
        """A verified loop closure: pose of ``j`` in ``i``'s frame. Only within one floor."""
        if self.floor.get(i) != self.floor.get(j):
            raise ValueError(f"loop closure {i}->{j} crosses floors ({self.floor.get(i)} vs {self.floor.get(j)})")
        z, cov = np.asarray(z, float), np.asarray(cov, float)
        self.edges.append(Edge(i, j, z, cov, True))
        self._new_factors.add(gtsam.BetweenFactorPose2(i, j, gtsam.Pose2(*z), _noise(cov, True, self.huber_k)))
        self.closures += 1
        if self.optimiser == "contraction":
            self._contract(i, j, z)

    # --- optimisation -----------------------------------------------------------------------
    def update(self, iterations: int = 1) -> dict[int, np.ndarray]:
        """Apply what was added since the last call; returns the current poses. ``iterations``
        > 1: iSAM2 relinearises and solves that many times (a large loop correction converges
        in a few; the contraction ignores it)."""
        if self.optimiser == "isam2":
            self._isam.update(self._new_factors, self._new_values)
            for _ in range(max(int(iterations), 1) - 1):
                self._isam.update()
            est = self._isam.calculateEstimate()
            for k in self.order:
                p = est.atPose2(k)
                self.poses[k] = np.array([p.x(), p.y(), p.theta()])
        self._new_factors = gtsam.NonlinearFactorGraph()
        self._new_values = gtsam.Values()
        return self.poses

    def _contract(self, i: int, j: int, z: np.ndarray) -> None:
        """Spread the closure error over the nodes after i up to j, then freeze the loop."""
        idx = {k: n for n, k in enumerate(self.order)}
        a, b = idx[i], idx[j]
        if a > b:
            i, j, a, b, z = j, i, b, a, se2_inverse(z)
        start = max(a, self._frozen_upto)  # nodes of an earlier contracted loop do not move
        chain = self.order[start + 1: b + 1]
        if not chain:
            return
        target_j = se2_compose(self.poses[i], z)
        base = self._odo_var_cum.get(self.order[start], np.zeros(2))
        w = np.array([self._odo_var_cum.get(k, base) - base for k in chain])
        w = w / np.maximum(w[-1], 1e-12)  # fraction of the loop's uncertainty accumulated at each node
        anchor = self.poses[self.order[start]]
        rel = [se2_between(anchor, self.poses[k]) for k in chain]
        # 1) rotation: rotate each node's relative pose by its share of the heading error
        dpsi = float(wrap_angle(target_j[2] - self.poses[j][2]))
        moved = []
        for k, r, f in zip(chain, rel, w[:, 1]):
            c, s = np.cos(dpsi * f), np.sin(dpsi * f)
            moved.append(np.array([c * r[0] - s * r[1], s * r[0] + c * r[1], r[2] + dpsi * f]))
        # rotating the chain by its own shares is approximate; re-express through the anchor
        new = [se2_compose(anchor, m) for m in moved]
        # 2) translation: shift each node by its share of the remaining position error
        dxy = target_j[:2] - new[-1][:2]
        for k, p, f in zip(chain, new, w[:, 0]):
            self.poses[k] = np.array([p[0] + dxy[0] * f, p[1] + dxy[1] * f, float(wrap_angle(p[2]))])
        self._frozen_upto = b

    def extend_with_odometry(self, key: int, z, cov, floor: int = 0) -> None:
        """Add a new keyframe after the last one, its guess composed from the last optimised pose."""
        last = self.order[-1]
        self.add_node(key, se2_compose(self.poses[last], z), floor)
        self.add_odometry(last, key, z, cov)
