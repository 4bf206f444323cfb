"""Issue 7: the companion's planner passes 1 m doors (0.5 m half-width against a 0.35 m radius)
and keeps the full clearance from walls where there is room.

GIVEN synthetic maps (0.05 m cells) with walls as boxes, planned with the companion's map
      configuration (hard clearance radius 0.35 + 0.05 m, preferred 0.6 m as a cost)
THEN  a query through a 1 m door succeeds, and the path and the flown (minimum-snap) trajectory
      keep at least the radius from the door's jambs (true distance to the wall boxes);
      in a wide L-shaped corridor the path keeps radius + the full 0.15 m margin from the walls;
      the per-segment QP corridor keeps the trajectory inside the segment's box.
"""

from __future__ import annotations

import numpy as np
import pytest

from companion.planning.configuration_space import ConfigurationSpace, CSpaceConfig, FloorMap
from companion.planning.map_cspace import LayerSnapshot, MapPlanningConfig, build_cspace
from companion.planning.planner_server import PlannerServer
from companion.planning.planning_config import PlanningConfig
from companion.planning.rrt_star import RrtStar, path_cost, relax, shortcut
from companion.planning.trajectory_qp import TrajectoryConfig, min_snap_trajectory

RES = 0.05
RADIUS = 0.35
FULL_MARGIN = 0.15  # the clearance the planner used to require everywhere, beyond the radius


def raster(boxes, size_ne=(12.0, 8.0)) -> np.ndarray:
    """Occupancy (rows = east, cols = north) with 1.0 in cells whose centre is inside a box
    (n0, n1, e0, e1), 0.0 (known free) elsewhere; origin (0, 0)."""
    cols, rows = int(round(size_ne[0] / RES)), int(round(size_ne[1] / RES))
    n = (np.arange(cols) + 0.5) * RES
    e = (np.arange(rows) + 0.5) * RES
    occ = np.zeros((rows, cols))
    for n0, n1, e0, e1 in boxes:
        occ[np.ix_((e > e0) & (e < e1), (n > n0) & (n < n1))] = 1.0
    return occ


def true_clearance(pts: np.ndarray, boxes) -> np.ndarray:
    """Distance (m) in (north, east) from each point to the nearest wall box."""
    p = np.atleast_2d(pts)[:, :2]
    out = np.full(len(p), np.inf)
    for n0, n1, e0, e1 in boxes:
        dn = np.maximum(np.maximum(n0 - p[:, 0], p[:, 0] - n1), 0.0)
        de = np.maximum(np.maximum(e0 - p[:, 1], p[:, 1] - e1), 0.0)
        out = np.minimum(out, np.hypot(dn, de))
    return out


def outer(size_ne=(12.0, 8.0), t=0.1):
    N, E = size_ne
    return [(0.0, N, 0.0, t), (0.0, N, E - t, E), (0.0, t, 0.0, E), (N - t, N, 0.0, E)]


# a wall across north = 6 m (0.1 m thick) with one 1.0 m door, east 3.5 .. 4.5
DOOR_E = (3.5, 4.5)
DOOR_WALLS = outer() + [(5.95, 6.05, 0.0, DOOR_E[0]), (5.95, 6.05, DOOR_E[1], 8.0)]


def map_cspace(boxes, size_ne=(12.0, 8.0)) -> ConfigurationSpace:
    """The companion's configuration (MapPlanningConfig's cspace) on a single floor, flight band
    1.0 .. 1.4 m."""
    cfg = MapPlanningConfig().cspace.model_copy(update={"min_height_m": 1.0, "ceiling_margin_m": 1.4})
    return ConfigurationSpace([FloorMap(0.0, 2.8, raster(boxes, size_ne), np.zeros(2), RES)], cfg)


def door_crossing(path: np.ndarray) -> np.ndarray:
    """Points of a polyline (densely resampled) within 0.3 m of the door wall's plane."""
    pts = np.concatenate([np.linspace(a, b, 200) for a, b in zip(path[:-1], path[1:])])
    return pts[np.abs(pts[:, 0] - 6.0) < 0.3]


def test_the_map_configuration_keeps_a_1m_door_open_and_the_old_one_closed_it():
    cs = map_cspace(DOOR_WALLS)
    centre = np.array([[6.0, 4.0, 1.2]])
    assert cs.is_free(centre)[0]  # 0.5 m half-width >= 0.35 + 0.05 m hard clearance
    assert cs.hard_clearance_m == pytest.approx(RADIUS + 0.05)
    assert cs.preferred_clearance_m == pytest.approx(0.6)
    old = CSpaceConfig(unknown_is_free=True, margin_m=FULL_MARGIN + 0.1, min_height_m=1.0, ceiling_margin_m=1.4)
    closed = ConfigurationSpace([FloorMap(0.0, 2.8, raster(DOOR_WALLS), np.zeros(2), RES)], old)
    assert not closed.is_free(centre)[0]  # the issue: radius + margin + planning margin = 0.6 m > 0.5 m
    # the clearance is the distance transform (cell centre to obstacle cell centre)
    assert cs.clearance(centre)[0] == pytest.approx(0.5, abs=RES)
    c = cs.clearance(np.array([[3.0, 4.0, 1.2]]))[0]  # true 2.9 m to the outer wall; cell centres: up to a cell more
    assert 2.9 <= c <= 2.9 + RES + 1e-6


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_a_query_through_a_1m_door_succeeds_with_the_radius_kept_at_the_door(seed):
    cs = map_cspace(DOOR_WALLS)
    start, goal = np.array([2.0, 1.5, 1.2]), np.array([10.0, 6.5, 1.2])  # the door is the only way
    res = RrtStar(PlanningConfig().server.rrt).plan(cs, start, goal, np.random.default_rng(seed))
    assert res.ok
    at_door = door_crossing(res.path)
    assert len(at_door) > 0 and np.all((at_door[:, 1] > DOOR_E[0]) & (at_door[:, 1] < DOOR_E[1]))
    assert true_clearance(at_door, DOOR_WALLS).min() >= RADIUS
    assert cs.is_free(np.concatenate([np.linspace(a, b, 100) for a, b in zip(res.path[:-1], res.path[1:])])).all()


def test_the_flown_trajectory_through_the_door_stays_in_the_hard_free_space():
    """The planning server as the companion runs it (build_cspace on a map snapshot, plan_path with
    the per-segment QP corridor): the minimum-snap trajectory, sampled densely, never leaves the
    hard free space and keeps the radius from the jambs."""
    occ = raster(DOOR_WALLS)
    log_odds = np.where(occ > 0.5, 3.0, -2.0).astype(np.float32)
    snaps = [LayerSnapshot(0, 0.0, log_odds, np.zeros(2), RES, 6.0)]
    pc = PlanningConfig()
    start, goal = np.array([2.0, 1.5, -1.2]), np.array([10.0, 6.5, -1.2])  # NED
    cs = build_cspace(snaps, pc.map, np.array([start[:2], goal[:2]]), (1.2, 1.2))
    assert pc.map.planning_margin_m == 0.0  # one search space (no closed-door first search)
    for seed in range(3):
        plan = PlannerServer(pc.server, rng=np.random.default_rng(seed)).plan_path(0.0, start, goal, cs)
        assert plan is not None
        t = np.arange(0.0, plan.traj.duration_s, 0.01)
        pts = plan.traj.sample(t)
        assert cs.is_free(pts).all()
        at_door = pts[np.abs(pts[:, 0] - 6.0) < 0.3]
        assert len(at_door) > 0
        assert true_clearance(at_door, DOOR_WALLS).min() >= RADIUS
        assert np.linalg.norm(pts[-1] - np.array([10.0, 6.5, 1.2])) < 1e-6


# an L-shaped corridor 2.4 m wide: north along east 1..3.4 to north 9, then east at north 6.6..9
L_WALLS = outer((12.0, 10.0)) + [(0.0, 6.6, 3.4, 10.0), (9.0, 12.0, 0.0, 10.0)]


@pytest.mark.parametrize("seed", [0, 1, 2, 3, 4])
def test_in_a_wide_corridor_the_path_keeps_the_full_margin_from_the_walls(seed):
    cs = map_cspace(L_WALLS, (12.0, 10.0))
    start, goal = np.array([1.0, 2.2, 1.2]), np.array([7.8, 9.0, 1.2])  # round the inner corner (6.6, 3.4)
    res = RrtStar(PlanningConfig().server.rrt).plan(cs, start, goal, np.random.default_rng(seed))
    assert res.ok
    pts = np.concatenate([np.linspace(a, b, 200) for a, b in zip(res.path[:-1], res.path[1:])])
    assert true_clearance(pts, L_WALLS).min() >= RADIUS + FULL_MARGIN
    assert res.cost_m < 1.15 * (np.hypot(6.6 - 1.0, 0.0) + 9.0 - 2.2)  # round the corner, no detour


def test_without_a_preferred_margin_the_path_hugs_the_corner():
    """The clearance cost is what keeps the margin: the same query with the hard clearance only
    cuts the corner down to it (so the test above can fail)."""
    cfg = MapPlanningConfig().cspace.model_copy(update={"min_height_m": 1.0, "ceiling_margin_m": 1.4, "preferred_margin_m": 0.0})
    cs = ConfigurationSpace([FloorMap(0.0, 2.8, raster(L_WALLS, (12.0, 10.0)), np.zeros(2), RES)], cfg)
    res = RrtStar(PlanningConfig().server.rrt).plan(cs, np.array([1.0, 2.2, 1.2]), np.array([7.8, 9.0, 1.2]),
                                                    np.random.default_rng(0))
    assert res.ok
    pts = np.concatenate([np.linspace(a, b, 200) for a, b in zip(res.path[:-1], res.path[1:])])
    assert true_clearance(pts, L_WALLS).min() < RADIUS + FULL_MARGIN


def test_narrow_cells_are_the_middle_of_the_door():
    cs = map_cspace(DOOR_WALLS)
    cells = cs.narrow_cells()[0]  # (row = east, col = north)
    ne = (cells[:, ::-1] + 0.5) * RES
    in_door = (np.abs(ne[:, 0] - 6.0) < 0.3) & (np.abs(ne[:, 1] - 4.0) < 0.1)
    assert in_door.sum() >= 3  # the door's centre line, across the wall's thickness and a little beyond
    assert np.all(np.abs(ne[:, 1] - 4.0) < 0.3)  # nowhere else: the rest is wider than 2 x 0.6 m
    assert np.array_equal(cs.narrow_cells()[0], cells)  # computed once


def test_relaxing_a_shortcut_path_lowers_its_cost_and_keeps_it_free():
    cs = map_cspace(DOOR_WALLS)
    # a free detour polyline through the door, corners left where a random shortcut would leave them
    path = np.array([[2.0, 1.5, 1.2], [3.0, 1.5, 1.2], [5.2, 3.9, 1.2], [6.0, 4.1, 1.2], [7.0, 4.0, 1.2], [10.0, 6.5, 1.2]])
    assert all(cs.segment_free(a, b) for a, b in zip(path[:-1], path[1:]))
    short = shortcut(cs, path, 50, np.random.default_rng(0))
    q = relax(cs, short, 4)
    assert all(cs.segment_free(a, b) for a, b in zip(q[:-1], q[1:]))
    assert path_cost(cs, short).sum() <= path_cost(cs, path).sum() + 1e-9
    assert path_cost(cs, q).sum() < path_cost(cs, short).sum() - 0.05  # the corners the shortcut left, pulled in
    assert np.array_equal(q[[0, -1]], path[[0, -1]])
    assert true_clearance(door_crossing(q), DOOR_WALLS).min() >= RADIUS


def test_segment_costs_charge_the_margin_and_match_the_free_check():
    cs = map_cspace(DOOR_WALLS)
    a = np.array([2.0, 4.0, 1.2])
    B = np.array([[2.0, 0.5, 1.2], [2.0, 7.5, 1.2], [10.0, 1.0, 1.2], [2.0, 0.3, 1.2]])
    free, cost = cs.segments_cost(a, B)
    assert np.array_equal(free, cs.segments_free(a, B))
    assert list(free) == [True, True, False, False]  # through the wall; too close to the outer wall
    L = np.linalg.norm(B - a, axis=1)
    # 3.5 m towards the outer wall (inner face at 0.1 m): clearance below 0.6 m on its last
    # ~0.1 m, charged up to 3x -> a little more than its length; a segment in the open: its length
    assert L[0] < cost[0] < L[0] + 0.3
    open_free, open_cost = cs.segments_cost(np.array([1.0, 2.0, 1.2]), np.array([[4.0, 2.0, 1.2]]))
    assert open_free[0] and open_cost[0] == pytest.approx(3.0)
    # batch of starts and ends = one by one
    A = np.array([[1.0, 2.0, 1.2], [2.0, 4.0, 1.2]])
    fb, cb = cs.segments_cost(A, B[:2])
    for k in range(2):
        f1, c1 = cs.segments_cost(A[k], B[k:k + 1])
        assert fb[k] == f1[0] and cb[k] == pytest.approx(c1[0])
    assert cs.min_clearance(np.array([[6.0, 2.0, 1.2], [6.0, 4.0, 1.2]]))[0] == 0.0  # along the wall


def test_per_segment_corridor_bounds_the_trajectory_samples():
    path = np.array([[0.0, 0.0, 1.2], [3.0, 0.0, 1.2], [3.0, 3.0, 1.2], [6.0, 3.0, 1.2]])
    cfg = TrajectoryConfig(corridor_m=0.3, samples=8)
    wide = min_snap_trajectory(path, cfg)
    narrow = min_snap_trajectory(path, cfg, corridor_m=np.array([0.3, 0.05, 0.3]))
    s = (np.arange(8) + 1) / 9

    def dev(tr, seg):  # largest deviation across the middle segment (north axis) at the QP's samples
        t0 = tr.durations[:seg].sum()
        return np.abs(tr.sample(t0 + s * tr.durations[seg])[:, 0] - 3.0).max()

    assert dev(narrow, 1) <= 0.05 + 1e-4
    assert dev(wide, 1) > 0.1  # the wide corridor is used (so the narrow bound is what binds)
    with pytest.raises(ValueError):
        min_snap_trajectory(path, cfg, corridor_m=np.array([0.3, 0.3]))
