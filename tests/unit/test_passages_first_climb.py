"""A first climb: the floor above has no map layer yet. The up-mirror beams that went through the
slab over the top floor are kept (companion/slam/passage_map.py: PassageMap.above_top, handed to
the upper floor's layer once it opens), and a query whose goal lies above that slab gets a
provisional floor with the hole seen from below (companion/planning/map_cspace.py); never
under a hole, no passage is invented.

Synthetic beams over the slab of tests/unit/test_passages.py (floor 0 at 0, slab 3.0..3.5 m with
a hole over north 2..4, east 1..2.5), then the REAL pipeline + online SLAM in ``two_floor_office``
(corridor of floor 0 to under the stairwell, no climb; the truth only evaluates, as in
tests/unit/test_passages_flight.py).
"""

import numpy as np
import pytest

from companion.planning.map_cspace import build_cspace, floor_maps, snapshot_layers
from companion.planning.planning_config import PlanningConfig
from companion.planning.rrt_star import RrtStar, RrtStarConfig
from companion.slam.multilayer_map import MultiLayerMap
from companion.slam.passage_map import PassageMap
from tests.unit.test_passages import CEILING_0, CFG, HEAD, cells_xy, in_hole, scan


class _Layer:
    def __init__(self, i, e):
        self.id, self.elevation_m = i, e


def lanes(pm, z, north_range, east_range, floors, step=0.1, lane=0.2):
    for n in np.arange(north_range[0], north_range[1] + 1e-9, lane):
        for e in np.arange(east_range[0], east_range[1] + 1e-9, step):
            pose = np.array([n, e, 0.3])
            pm.update_scan(HEAD, scan(pose, z), 0.0, 0.0, pose, z, [_Layer(i, el) for i, el in floors])


def one_floor_map(pm) -> MultiLayerMap:
    m = MultiLayerMap(0.05)
    g = m.add_layer(0.0).grid
    g.ensure_contains(np.array([-1.0, -1.0]), np.array([9.0, 5.0]))
    g.log_odds[:] = -2.0  # observed free
    m.passages = pm
    return m


def test_up_beams_through_the_slab_over_the_top_floor_are_kept():
    pm = PassageMap(CFG)
    lanes(pm, 1.2, (1.0, 5.0), (0.0, 3.5), [(0, 0.0)])  # floor 1 has no layer
    assert pm.ceiling(0, 0.0) == pytest.approx(CEILING_0, abs=0.03)  # the slab's underside from the up beams
    c, p = pm.above_top([(0, 0.0)])
    assert c == pytest.approx(CEILING_0, abs=0.03)
    hole = cells_xy(p, p.hole)
    assert in_hole(hole, grow=0.1).all() and len(hole) > 0.8 * (2.0 * 1.5 / 0.05 ** 2)
    centres = cells_xy(p, p.centres)  # the centre may rise only where no slab was seen within the vehicle's radius
    assert len(centres) > 0 and in_hole(centres, grow=-CFG.vehicle_radius_m + 0.05).all()
    assert pm.snapshot([(0, 0.0)]) == {}  # the lowest floor still has no passage
    # floor 1's layer opens (provisional at the ceiling, then at its surface): the evidence is its own
    lanes(pm, 1.2, (6.0, 6.0), (0.0, 0.2), [(0, 0.0), (1, 3.0)])
    assert pm.pending == {}
    q = pm.snapshot([(0, 0.0), (1, 3.5)])[1]
    assert in_hole(cells_xy(q, q.hole), grow=0.1).all() and q.hole.sum() >= p.hole.sum()
    assert q.centres.sum() >= p.centres.sum()


def test_never_under_a_hole_nothing_is_open_above():
    pm = PassageMap(CFG)
    lanes(pm, 1.2, (5.0, 8.0), (0.0, 3.0), [(0, 0.0)])
    c, p = pm.above_top([(0, 0.0)])
    assert c == pytest.approx(CEILING_0, abs=0.03) and p is None
    assert PassageMap(CFG).above_top([(0, 0.0)]) is None  # no up beams: no ceiling known


def test_a_goal_above_the_slab_gets_a_provisional_floor_with_the_hole_seen_from_below():
    pm = PassageMap(CFG)
    lanes(pm, 1.2, (1.0, 8.0), (0.0, 3.5), [(0, 0.0)])
    m = one_floor_map(pm)
    snaps = snapshot_layers(m)
    assert snaps[0].above is not None and snaps[0].above.underside_m == pytest.approx(CEILING_0, abs=0.03)
    pc = PlanningConfig().map
    start, goal = np.array([3.0, 1.75, 1.2]), np.array([3.0, 1.75, 4.7])
    cover = np.array([start[:2], goal[:2]])
    assert len(build_cspace(snaps, pc, cover, (1.2, 1.5)).floors) == 1  # a same-floor query: no floor added
    cs = build_cspace(snaps, pc, cover, (start[2], goal[2]))
    assert [round(f.elevation_m, 2) for f in cs.floors] == [0.0, round(snaps[0].above.underside_m + pc.provisional_slab_m, 2)]
    assert cs.floors[0].ceiling_height_m == pytest.approx(min(pc.ceiling_height_m, snaps[0].above.underside_m))  # capped at the slab
    assert cs.is_free(np.array([[3.0, 1.75, 3.2]]))[0] and not cs.is_free(np.array([[6.0, 1.75, 3.2]]))[0]
    assert cs.is_free(goal[None])[0] and cs.is_free(np.array([[7.0, 4.0, 4.7]]))[0]  # unknown above: free
    res = RrtStar(RrtStarConfig(max_iterations=3000)).plan(cs, start, goal, np.random.default_rng(0))
    assert res.ok
    p = res.path
    dense = np.concatenate([a + (b - a) * np.linspace(0, 1, 50)[:, None] for a, b in zip(p[:-1], p[1:])])
    slab = dense[(dense[:, 2] >= 3.0) & (dense[:, 2] <= 3.5)]
    assert len(slab) and in_hole(slab[:, :2], grow=-0.3).all()
    # a goal just over the slab: the provisional floor is lowered to keep it in its flight band
    low = floor_maps(snaps, pc, cover, goal_up_m=3.8)
    assert low[1].elevation_m == pytest.approx(3.8 - pc.cspace.min_height_m - 0.05)
    # the same query with the passages left out (or under no hole): no floor above, no path
    assert len(build_cspace(snapshot_layers(m, passages=_NoPassages()), pc, cover, (1.2, 4.7)).floors) == 1
    # climbing, the altitude filter opens floor 1 at the slab's underside; its layer is still empty
    # (no scan integrated while climbing): an unknown floor, the evidence now its own passage
    assert m.add_layer(3.0).grid.log_odds.size == 0
    pm.update_scan(HEAD, scan(np.array([3.0, 1.75, 0.3]), 3.2), 0.0, 0.0, np.array([3.0, 1.75, 0.3]), 3.2, m.layers)
    assert pm.pending == {}
    snaps = snapshot_layers(m)
    assert snaps[1].above is None and snaps[1].passage is not None and snaps[1].passage.centres.any()
    cs = build_cspace(snaps, pc, cover, (start[2], goal[2]))
    assert [f.elevation_m for f in cs.floors] == [0.0, 3.0] and cs.is_free(np.array([[3.0, 1.75, 3.2], goal])).all()
    assert RrtStar(RrtStarConfig(max_iterations=3000)).plan(cs, start, goal, np.random.default_rng(0)).ok
    above = build_cspace(snaps, pc, cover, (3.56, goal[2]))  # from inside the hole, on floor 1's band
    assert len(above.floors) == 1 and above.is_free(np.array([[3.0, 1.75, 3.56], goal])).all()


def test_without_up_beam_evidence_through_the_slab_the_floor_above_has_no_passage():
    pm = PassageMap(CFG)
    lanes(pm, 1.2, (5.0, 8.0), (0.0, 3.5), [(0, 0.0)])  # under the slab only
    snaps = snapshot_layers(one_floor_map(pm))
    cs = build_cspace(snaps, PlanningConfig().map, np.array([[3.0, 1.75]]), (1.2, 4.7))
    assert len(cs.floors) == 2 and not cs.layers[1].any()  # the shaft layer is closed everywhere
    assert not RrtStar(RrtStarConfig(max_iterations=300)).plan(cs, np.array([3.0, 1.75, 1.2]), np.array([3.0, 1.75, 4.7]),
                                                                np.random.default_rng(0)).ok


class _NoPassages:
    def snapshot(self, floors):
        return {}


# ------------------------------------------------------------------ the real sensors, no climb yet
def fly_floor0(waypoints_b, durations_s, seed=5):
    """The pipeline + online SLAM along ``waypoints_b`` (building frame, NED, all on floor 0)."""
    from companion.config import CompanionConfig
    from companion.pipeline import OdometryOutput, Pipeline
    from companion.slam.online_slam import OnlineSlam
    from companion.sources.sim_stairwell import waypoint_path
    from companion.sources.sim_trajectory import SimulatedFlight

    src = SimulatedFlight(waypoint_path(waypoints_b, durations_s), float(sum(durations_s)), building="two_floor_office", seed=seed)
    cfg = CompanionConfig()
    pipe = Pipeline(cfg)
    hook = OnlineSlam(cfg.slam)
    hook.floor_elevation = lambda k: pipe.altitude.floors[k]
    pipe.slam = hook
    rows = np.array([(o.estimate.t_s, *o.estimate.pose_xy_psi) for o in pipe.run(src) if isinstance(o, OdometryOutput) and o.from_scan])
    pos, _ = src.truth(rows[:, 0])
    ma, mb = rows[:, 1:3].mean(0), pos[:, :2].mean(0)  # map -> building: 2-D Procrustes (evaluation only)
    u, _, vt = np.linalg.svd((rows[:, 1:3] - ma).T @ (pos[:, :2] - mb))
    r = (u @ vt).T
    return hook, (r, mb - r @ ma)


Z0 = -1.2
UNDER = (27.8, 12.4)  # in the stairwell shaft, under floor 1's hole


@pytest.fixture(scope="module")
def under_the_hole():
    # corridor of floor 0, north to the shaft, east into it, hover: about 15 s of data, no climb
    return fly_floor0([(24.5, 10.0, Z0), (24.5, 10.0, Z0), (27.8, 10.0, Z0), (*UNDER, Z0), (*UNDER, Z0)], [1.5, 6.0, 5.0, 2.5])


def test_first_climb_on_the_companions_map_plans_straight_up_through_the_hole(under_the_hole):
    from tests.unit.test_passages_flight import check_path_through_the_stairwell, in_hole as in_true_hole
    from tests.unit.test_passages_flight import plan_on_companion_map, to_building

    slam, fit = under_the_hole
    assert len(slam.map.layers) == 1  # floor 1 has no layer
    c, p = slam.map.passages.above_top([(l.id, l.elevation_m) for l in slam.map.layers])
    assert abs(c - 3.0) < 0.05  # floor 0's ceiling = floor 1's slab underside
    assert in_true_hole(to_building(cells_xy(p, p.hole), fit), grow=0.1).all() and p.centres.any()
    start_b, goal_b = np.array([*UNDER, 1.2]), np.array([*UNDER, 4.7])
    cfg = PlanningConfig(server={"rrt": RrtStarConfig(max_iterations=3000)})
    cs, res, _, _ = plan_on_companion_map(slam, fit, 0, cfg=cfg, start_b=start_b, goal_b=goal_b)
    assert res.ok and len(cs.floors) == 2
    assert all(cs.segment_free(a, b) for a, b in zip(res.path[:-1], res.path[1:]))
    assert res.cost_m < 3.5 * 1.05  # straight up
    check_path_through_the_stairwell(res.path, fit)
    # and from the corridor, up to the corridor of floor 1 (unknown there: free)
    for seed in range(3):
        cs, res, _, _ = plan_on_companion_map(slam, fit, seed, cfg=cfg, start_b=np.array([24.5, 10.0, 1.2]), goal_b=np.array([24.5, 10.0, 4.7]))
        if res.ok:
            break
    assert res.ok
    check_path_through_the_stairwell(res.path, fit)


def test_first_climb_never_under_the_hole_has_no_path():
    from tests.unit.test_passages_flight import plan_on_companion_map

    slam, fit = fly_floor0([(24.5, 10.0, Z0), (24.5, 10.0, Z0), (27.8, 10.0, Z0), (27.8, 10.0, Z0)], [1.5, 6.0, 2.0])
    c, p = slam.map.passages.above_top([(l.id, l.elevation_m) for l in slam.map.layers])
    assert abs(c - 3.0) < 0.05 and (p is None or not p.hole.any())
    cfg = PlanningConfig(server={"rrt": RrtStarConfig(max_iterations=1000)})
    cs, res, _, _ = plan_on_companion_map(slam, fit, 0, cfg=cfg, start_b=np.array([27.8, 10.0, 1.2]), goal_b=np.array([*UNDER, 4.7]))
    assert not res.ok and not cs.layers[1].any()


# ------------------------------------------------------------------------------------------ bench
def main(argv=None) -> int:
    """First-climb queries on the companion's map (floor 0 only, the provisional floor above) vs
    the true building's map: ``MAVLINK20=1 .venv/bin/python -m tests.unit.test_passages_first_climb``."""
    import argparse
    import time

    from tools.bench.cross_floor_timing import companion_spaces, print_rows, time_queries
    from tests.unit.test_passages_flight import to_map, truth_cspace

    ap = argparse.ArgumentParser(description=main.__doc__)
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--budget-ms", type=float, default=500.0)
    a = ap.parse_args(argv)
    t0 = time.perf_counter()
    slam, fit = fly_floor0([(24.5, 10.0, Z0), (24.5, 10.0, Z0), (27.8, 10.0, Z0), (*UNDER, Z0), (*UNDER, Z0)], [1.5, 6.0, 5.0, 2.5])
    print(f"flight (15 s of data, floor 0 only): {time.perf_counter() - t0:.1f} s wall")
    pc, budget = PlanningConfig(), a.budget_ms / 1e3
    truth = truth_cspace()
    print(f"{'':52s} {'ok':>5s} {'median ms':>10s} {'p90 ms':>8s} {'max ms':>8s} {'median it.':>10s}")
    for label, s_b, g_b in (("straight up under the hole", np.array([*UNDER, 1.2]), np.array([*UNDER, 4.7])),
                            ("corridor (24.5, 10) floor 0 -> floor 1", np.array([24.5, 10.0, 1.2]), np.array([24.5, 10.0, 4.7]))):
        start, goal = to_map(s_b, fit), to_map(g_b, fit)
        _, cs, csp, ms = companion_spaces(slam.map, pc.map, start, goal)
        print(f"query {label}: snapshot + build_cspace (provisional floor) median {ms:.0f} ms")
        spaces = {"companion map, provisional floor 1": (cs, start, goal), "true building map": (truth, s_b, g_b)}
        print_rows(time_queries(spaces, pc.server, budget, a.trials, start, goal, cs, csp))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
