"""RRT* in (north, east, up) across floors (Karaman and Frazzoli, IJRR 2011), grown from both
ends (RRT*-Connect), then shortcutting.

1. Sample a point in the free space reachable from the start (a share towards the other tree, a
   share inside the floor passages, the narrow part of a cross-floor problem), find the nearest
   node of the growing tree, steer at most ``step_m`` towards it.
2. If the new edge is free, choose as parent the node within the shrinking radius
   ``r = min(gamma (log n / n)^(1/3), step)`` that gives the lowest cost-to-come with a free edge.
3. Rewire: every near node that is cheaper through the new node takes it as its parent.
4. Offer the new node to the other tree through a free straight segment; keep the cheapest
   connection. After the iteration budget (or when ``should_stop()``
   says so: the caller owns the clock), shortcut it (random pairs of path points joined by free
   straight segments) and return it.

Nodes live in preallocated numpy arrays; nearest and near queries are brute-force vectorised
distance computations (fast up to a few thousand nodes, which is what a 200 ms budget allows).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from companion.planning.configuration_space import ConfigurationSpace
from floorhop.config import Section, param


class RrtStarConfig(Section):
    max_iterations: int = param(3000, "samples at most", "", ge=10, le=1_000_000)
    step_m: float = param(2.0, "longest new edge", "m", ge=0.05, le=20.0)
    goal_bias: float = param(0.1, "share of samples drawn at the goal", "", ge=0.0, le=1.0)
    passage_bias: float = param(0.15, "share of samples drawn inside floor passages (stairwells)", "", ge=0.0, le=1.0)
    goal_tolerance_m: float = param(0.2, "a node this close to the goal reaches it", "m", ge=0.01, le=5.0)
    gamma: float = param(12.0, "RRT* neighbourhood constant", "m", ge=0.1)
    shortcut_rounds: int = param(150, "random shortcut attempts on the final path", "", ge=0, le=10000)
    stop_after_solution: int = param(600, "iterations to keep improving after the first solution (0: use the whole budget)", "", ge=0)


@dataclass
class PlanResult:
    ok: bool
    path: np.ndarray  # (K, 3) waypoints north, east, up (m), start first
    cost_m: float
    iterations: int
    nodes: int
    raw_cost_m: float  # before shortcutting


def path_length(path: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))) if len(path) > 1 else 0.0


class _Tree:
    """An RRT* tree in preallocated arrays (positions, parents, costs from its root)."""

    def __init__(self, root: np.ndarray, capacity: int):
        self.pos = np.empty((capacity, 3))
        self.parent = np.full(capacity, -1, np.int64)
        self.cost = np.empty(capacity)
        self.pos[0], self.cost[0] = root, 0.0
        self.n = 1

    def nearest(self, x: np.ndarray) -> tuple[int, np.ndarray]:
        d = np.sqrt(((self.pos[: self.n] - x) ** 2).sum(axis=1))
        return int(np.argmin(d)), d

    def extend(self, cs: ConfigurationSpace, x: np.ndarray, cfg: RrtStarConfig) -> int:
        """Steer towards x, choose the cheapest free parent nearby, rewire; the new node or -1."""
        i_near, d = self.nearest(x)
        if d[i_near] < 1e-9 or self.n >= len(self.pos):
            return -1
        new = self.pos[i_near] + (x - self.pos[i_near]) * min(1.0, cfg.step_m / d[i_near])
        if not cs.is_free(new[None])[0]:
            return -1
        n = self.n
        dn = np.sqrt(((self.pos[:n] - new) ** 2).sum(axis=1))
        r = min(cfg.gamma * (np.log(n + 1) / (n + 1)) ** (1 / 3), cfg.step_m)
        near = np.nonzero(dn <= max(r, dn[i_near] + 1e-9))[0]
        order = near[np.argsort(self.cost[near] + dn[near])]
        free = cs.segments_free(new, self.pos[order])
        if not free.any():
            return -1
        cand = order[free]
        j = int(cand[0])
        k = n
        self.pos[k], self.parent[k], self.cost[k] = new, j, self.cost[j] + dn[j]
        self.n += 1
        better = cand[self.cost[k] + dn[cand] < self.cost[cand] - 1e-9]
        for m in better:
            delta = self.cost[k] + dn[m] - self.cost[m]
            self.parent[m] = k
            self._propagate(int(m), delta)
        return k

    def _propagate(self, m: int, delta: float) -> None:
        """Lower the cost of node m and of all its descendants by the same amount."""
        stack = [m]
        par = self.parent[: self.n]
        while stack:
            a = stack.pop()
            self.cost[a] += delta
            stack.extend(np.nonzero(par == a)[0].tolist())

    def branch(self, k: int) -> list[np.ndarray]:
        """Positions from node k back to the root."""
        out = []
        while k >= 0:
            out.append(self.pos[k].copy())
            k = self.parent[k]
        return out


class RrtStar:
    """Bidirectional RRT* (RRT*-Connect, Klemm et al. 2015): two RRT* trees grown from the start and
    the goal, each new node of one tree offered to the other through a free straight segment; the
    cheapest connection is kept while both trees keep rewiring. ``plan(cspace, start, goal, rng,
    should_stop=None) -> PlanResult``."""

    def __init__(self, cfg: RrtStarConfig | None = None):
        self.cfg = cfg or RrtStarConfig()

    def plan(self, cs: ConfigurationSpace, start, goal, rng: np.random.Generator,
             should_stop: Callable[[], bool] | None = None) -> PlanResult:
        cfg = self.cfg
        start = np.asarray(start, float)
        goal = np.asarray(goal, float)
        fail = PlanResult(False, np.array([start]), np.inf, 0, 0, np.inf)
        if not cs.is_free(start[None])[0] or not cs.is_free(goal[None])[0]:
            return fail
        if cs.segment_free(start, goal):
            p = np.array([start, goal])
            return PlanResult(True, p, path_length(p), 0, 2, path_length(p))
        sampler = ReachableSampler(cs, start)
        if not sampler.reaches(goal):
            return fail
        lo, hi = cs.bounds_z
        passage_pts = cs.passage_points()
        trees = [_Tree(start, cfg.max_iterations + 2), _Tree(goal, cfg.max_iterations + 2)]
        best_cost, best = np.inf, None  # (node in tree 0, node in tree 1)
        first_solution_it = None
        it = 0
        for it in range(1, cfg.max_iterations + 1):
            if should_stop is not None and should_stop():
                break
            if first_solution_it is not None and cfg.stop_after_solution and it - first_solution_it > cfg.stop_after_solution:
                break
            a = it % 2  # alternate the tree that grows
            u = rng.random()
            if u < cfg.goal_bias:
                x = trees[1 - a].pos[rng.integers(trees[1 - a].n)]  # towards the other tree
            elif u < cfg.goal_bias + cfg.passage_bias and len(passage_pts):
                x = np.append(passage_pts[rng.integers(len(passage_pts))], rng.uniform(lo, hi))
            else:
                x = sampler.sample(rng)
            k = trees[a].extend(cs, x, cfg)
            if k < 0:
                continue
            other = trees[1 - a]
            new = trees[a].pos[k]
            d = np.sqrt(((other.pos[: other.n] - new) ** 2).sum(axis=1))
            near = np.nonzero(d <= cfg.step_m)[0]
            if len(near) == 0:
                near = np.array([int(np.argmin(d))])
            order = near[np.argsort(other.cost[near] + d[near])][:8]
            free = cs.segments_free(new, other.pos[order])
            if free.any():
                j = int(order[free][0])
                c = trees[a].cost[k] + d[j] + other.cost[j]
                if c < best_cost - 1e-9:
                    best_cost = c
                    best = (k, j) if a == 0 else (j, k)
                    first_solution_it = first_solution_it or it
        if best is None:
            return PlanResult(False, np.array([start]), np.inf, it, trees[0].n + trees[1].n, np.inf)
        path = np.array(trees[0].branch(best[0])[::-1] + trees[1].branch(best[1]))
        raw = path_length(path)
        path = shortcut(cs, path, cfg.shortcut_rounds, rng)
        return PlanResult(True, path, path_length(path), it, trees[0].n + trees[1].n, raw)


class ReachableSampler:
    """Uniform samples in the free space *reachable* from the start (per-layer connected
    components joined through the shafts): samples in closed rooms or behind walls can never join
    the tree and would only waste iterations."""

    def __init__(self, cs: ConfigurationSpace, start: np.ndarray):
        self.cs = cs
        self.masks = cs.reachable_cells(start)
        self.cells = [np.argwhere(m) for m in self.masks]  # (row, col)
        heights = np.array([np.diff(cs.layer_z_range(k))[0] for k in range(len(self.masks))])
        vol = np.array([len(c) for c in self.cells]) * heights
        self.p = vol / vol.sum() if vol.sum() > 0 else None

    def reaches(self, q: np.ndarray) -> bool:
        cs = self.cs
        layer = int(np.searchsorted(cs._z_edges, q[2], side="right") - 1)
        c = np.floor((np.asarray(q[:2]) - cs.origin) / cs.res).astype(int)
        if not (0 <= layer < len(self.masks)):
            return False
        rows, cols = self.masks[layer].shape
        return bool(0 <= c[0] < cols and 0 <= c[1] < rows and self.masks[layer][c[1], c[0]])

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        k = int(rng.choice(len(self.cells), p=self.p))
        r, c = self.cells[k][rng.integers(len(self.cells[k]))]
        z0, z1 = self.cs.layer_z_range(k)
        xy = self.cs.origin + (np.array([c, r]) + rng.random(2)) * self.cs.res
        return np.array([xy[0], xy[1], rng.uniform(z0, z1)])


def _point_at(path: np.ndarray, cum: np.ndarray, s: float) -> tuple[int, np.ndarray]:
    """Segment index and point at arc length ``s`` along a polyline."""
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(path) - 2))
    seg = cum[i + 1] - cum[i]
    f = 0.0 if seg <= 0 else (s - cum[i]) / seg
    return i, path[i] + f * (path[i + 1] - path[i])


def shortcut(cs: ConfigurationSpace, path: np.ndarray, rounds: int, rng: np.random.Generator) -> np.ndarray:
    """Randomised partial shortcutting: join two random points *along* the path (not only its
    vertices) by a straight free segment when possible, then a greedy pass over the vertices."""
    p = np.asarray(path, float)
    for _ in range(rounds):
        if len(p) < 3:
            break
        cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        s1, s2 = np.sort(rng.uniform(0.0, cum[-1], 2))
        i, a = _point_at(p, cum, s1)
        j, b = _point_at(p, cum, s2)
        if j <= i:
            continue
        # the pieces left of the two cut edges are checked too: a sub-segment is sampled at other
        # points than its edge was, so it is not free just because the edge was
        if cs.segment_free(a, b) and cs.segment_free(p[i], a) and cs.segment_free(b, p[j + 1]):
            p = np.vstack([p[: i + 1], a, b, p[j + 1:]])
            # drop repeated points
            keep = np.ones(len(p), bool)
            keep[1:] = np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9
            p = p[keep]
    out = [p[0]]
    i = 0
    while i < len(p) - 1:
        j = len(p) - 1
        while j > i + 1 and not cs.segment_free(p[i], p[j]):
            j -= 1
        out.append(p[j])
        i = j
    return np.array(out)
