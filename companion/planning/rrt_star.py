"""RRT* in (north, east, up) across floors (Karaman and Frazzoli, IJRR 2011), grown from both
ends (RRT*-Connect), then shortcutting.

1. Sample a point in the free space reachable from the start (a share towards the other tree, a
   share inside the floor passages, the narrow part of a cross-floor problem, a share in the
   middle of doors narrower than the preferred clearance), find the nearest
   node of the growing tree, steer at most ``step_m`` towards it.
2. If the new edge is free, choose as parent the node within the shrinking radius
   ``r = min(gamma (log n / n)^(1/3), step)`` that gives the lowest cost-to-come with a free edge.
3. Rewire: every near node that is cheaper through the new node takes it as its parent.
4. Offer the new node to the other tree through a free straight segment; keep the cheapest
   connection. After the iteration budget (or when ``should_stop()``
   says so: the caller owns the clock), shortcut it (random pairs of path points joined by free
   straight segments) and return it.

Edge costs are :meth:`ConfigurationSpace.segments_cost`: the length, plus a charge for the part
of an edge closer to the obstacles than the preferred clearance when the configuration space has
one (so trees, connections and shortcuts keep away from walls where there is room, and still pass
a door whose free width is only the hard clearance's). Without it, the length.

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
    narrow_bias: float = param(0.1, "share of samples drawn in the middle of doors and gaps narrower than the preferred clearance (ConfigurationSpace.narrow_cells)", "", ge=0.0, le=1.0)
    goal_tolerance_m: float = param(0.2, "a node this close to the goal reaches it", "m", ge=0.01, le=5.0)
    gamma: float = param(12.0, "RRT* neighbourhood constant", "m", ge=0.1)
    shortcut_rounds: int = param(150, "random shortcut attempts on the final path", "", ge=0, le=10000)
    relax_passes: int = param(4, "passes sliding each interior path vertex towards its neighbours' midpoint while that lowers the cost (after shortcutting)", "", ge=0, le=100)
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
        free, ec = cs.segments_cost(new, self.pos[near])
        if not free.any():
            return -1
        cand, ec = near[free], ec[free]
        o = np.argsort(self.cost[cand] + ec, kind="stable")
        cand, ec = cand[o], ec[o]
        j = int(cand[0])
        k = n
        self.pos[k], self.parent[k], self.cost[k] = new, j, self.cost[j] + ec[0]
        self.n += 1
        sel = self.cost[k] + ec < self.cost[cand] - 1e-9
        for m, e in zip(cand[sel], ec[sel]):
            delta = self.cost[k] + e - self.cost[m]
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
        direct = np.array([start, goal])
        d_free, d_cost = cs.segments_cost(start, goal[None])
        if d_free[0] and d_cost[0] <= path_length(direct) + 1e-9:  # free, and clear of the walls' margins
            return PlanResult(True, direct, path_length(direct), 0, 2, path_length(direct))
        sampler = ReachableSampler(cs, start)
        if not sampler.reaches(goal):
            return fail
        lo, hi = cs.bounds_z
        passage_pts = cs.passage_points()
        narrow = _CellSampler(cs, cs.narrow_cells()) if cfg.narrow_bias > 0 else None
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
            elif u < cfg.goal_bias + cfg.passage_bias + cfg.narrow_bias and narrow is not None and narrow.p is not None:
                x = narrow.sample(rng)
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
            free, ec = cs.segments_cost(new, other.pos[order])
            if free.any():
                tot = np.where(free, other.cost[order] + ec, np.inf)
                i_best = int(np.argmin(tot))
                j = int(order[i_best])
                c = trees[a].cost[k] + tot[i_best]
                if c < best_cost - 1e-9:
                    best_cost = c
                    best = (k, j) if a == 0 else (j, k)
                    first_solution_it = first_solution_it or it
        if best is None and not d_free[0]:
            return PlanResult(False, np.array([start]), np.inf, it, trees[0].n + trees[1].n, np.inf)
        if best is None:
            return PlanResult(True, direct, path_length(direct), it, trees[0].n + trees[1].n, path_length(direct))
        path = np.array(trees[0].branch(best[0])[::-1] + trees[1].branch(best[1]))
        raw = path_length(path)
        path = relax(cs, shortcut(cs, path, cfg.shortcut_rounds, rng), cfg.relax_passes)
        if d_free[0] and d_cost[0] <= path_cost(cs, path).sum():  # the straight segment (near a wall) is still cheaper
            path = direct
        return PlanResult(True, path, path_length(path), it, trees[0].n + trees[1].n, raw)


class _CellSampler:
    """Uniform samples in a set of cells per layer ((row, col) arrays), weighted by layer volume."""

    def __init__(self, cs: ConfigurationSpace, cells: list[np.ndarray]):
        self.cs = cs
        self.cells = cells
        heights = np.array([np.diff(cs.layer_z_range(k))[0] for k in range(len(cells))])
        vol = np.array([len(c) for c in cells]) * heights
        self.p = vol / vol.sum() if vol.sum() > 0 else None

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        k = int(rng.choice(len(self.cells), p=self.p))
        r, c = self.cells[k][rng.integers(len(self.cells[k]))]
        z0, z1 = self.cs.layer_z_range(k)
        xy = self.cs.origin + (np.array([c, r]) + rng.random(2)) * self.cs.res
        return np.array([xy[0], xy[1], rng.uniform(z0, z1)])


class ReachableSampler(_CellSampler):
    """Uniform samples in the free space *reachable* from the start (per-layer connected
    components joined through the shafts): samples in closed rooms or behind walls can never join
    the tree and would only waste iterations."""

    def __init__(self, cs: ConfigurationSpace, start: np.ndarray):
        self.masks = cs.reachable_cells(start)
        super().__init__(cs, [np.argwhere(m) for m in self.masks])  # (row, col)

    def reaches(self, q: np.ndarray) -> bool:
        cs = self.cs
        layer = int(np.searchsorted(cs._z_edges, q[2], side="right") - 1)
        c = np.floor((np.asarray(q[:2]) - cs.origin) / cs.res).astype(int)
        if not (0 <= layer < len(self.masks)):
            return False
        rows, cols = self.masks[layer].shape
        return bool(0 <= c[0] < cols and 0 <= c[1] < rows and self.masks[layer][c[1], c[0]])


def _point_at(path: np.ndarray, cum: np.ndarray, s: float) -> tuple[int, np.ndarray]:
    """Segment index and point at arc length ``s`` along a polyline."""
    i = int(np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(path) - 2))
    seg = cum[i + 1] - cum[i]
    f = 0.0 if seg <= 0 else (s - cum[i]) / seg
    return i, path[i] + f * (path[i + 1] - path[i])


def path_cost(cs: ConfigurationSpace, path: np.ndarray) -> np.ndarray:
    """Cost (m) of each segment of a polyline (K, 3) -> (K-1,) (:meth:`ConfigurationSpace.segments_cost`)."""
    p = np.asarray(path, float)
    return cs.segments_cost(p[:-1], p[1:])[1] if len(p) > 1 else np.zeros(0)


def shortcut(cs: ConfigurationSpace, path: np.ndarray, rounds: int, rng: np.random.Generator) -> np.ndarray:
    """Randomised partial shortcutting: join two random points *along* the path (not only its
    vertices) by a straight free segment when that costs no more than the part of the path it
    replaces (the length; with a preferred clearance, the clearance charge too: a shortcut never
    cuts into a wall's margin to save length it pays more for), then a greedy pass over the
    vertices."""
    p = np.asarray(path, float)
    sc = path_cost(cs, p)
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
        free, c = cs.segments_cost(np.array([a, p[i], b]), np.array([b, a, p[j + 1]]))
        if free.all() and c.sum() <= sc[i:j + 1].sum() + 1e-9:
            p = np.vstack([p[: i + 1], a, b, p[j + 1:]])
            # drop repeated points
            keep = np.ones(len(p), bool)
            keep[1:] = np.linalg.norm(np.diff(p, axis=0), axis=1) > 1e-9
            p = p[keep]
            sc = path_cost(cs, p)
    out = [p[0]]
    cum = np.concatenate([[0.0], np.cumsum(sc)])
    i = 0
    while i < len(p) - 1:
        j = i + 1
        if i + 2 < len(p):
            free, c = cs.segments_cost(p[i], p[i + 2:])
            ok = np.nonzero(free & (c <= cum[i + 2:] - cum[i] + 1e-9))[0]
            if len(ok):
                j = i + 2 + int(ok[-1])
        out.append(p[j])
        i = j
    return np.array(out)


def relax(cs: ConfigurationSpace, path: np.ndarray, passes: int) -> np.ndarray:
    """Slide each interior vertex towards the midpoint of its neighbours (all the way, a quarter,
    1/16 of the way) or along an axis (0.1, 0.025 m), the best move while both its segments stay
    free and their cost drops, ``passes`` times: a random shortcut leaves corners where its random
    cut points fell; this pulls them to a local optimum of the cost (tight round an obstacle edge
    with no preferred clearance, at the preferred clearance with one; along a narrow strip of free
    space such as a learnt stairwell passage). Candidates are costed on samples two cells apart,
    the chosen one checked as every segment is (half a cell)."""
    p = np.array(path, float)
    fr = np.array([1.0, 0.25, 0.0625])
    axes = np.vstack([np.eye(3), -np.eye(3)])
    steps = np.concatenate([axes * h for h in (0.1, 0.025)])
    for _ in range(passes):
        moved = False
        for i in range(1, len(p) - 1):
            cand = np.vstack([p[i] + fr[:, None] * (0.5 * (p[i - 1] + p[i + 1]) - p[i]), p[i] + steps])
            m = len(cand)
            A = np.vstack([np.repeat(p[i - 1][None], m, axis=0), cand, [p[i - 1], p[i]]])
            B = np.vstack([cand, np.repeat(p[i + 1][None], m, axis=0), [p[i], p[i + 1]]])
            free, c = cs.segments_cost(A, B, step_m=2 * cs.res)
            old = c[2 * m] + c[2 * m + 1]
            new = np.where(free[:m] & free[m:2 * m], c[:m] + c[m:2 * m], np.inf)
            for k in np.argsort(new)[:3]:
                if not new[k] < old - 1e-6:
                    break
                if cs.segments_free(cand[k], np.array([p[i - 1], p[i + 1]])).all():
                    p[i] = cand[k]
                    moved = True
                    break
        if not moved:
            break
    return p
