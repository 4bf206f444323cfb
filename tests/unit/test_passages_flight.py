"""End to end on the REAL simulated sensors: the companion pipeline with online SLAM flies the
``two_floor_office`` stairwell climb (corridor of floor 0, up the shaft, corridor of floor 1;
about 37 s of data), learns the hole of floor 1's slab from its own mirror beams and track
(companion/slam/passage_map.py), and a floor 0 -> floor 1 query on its own map (build_cspace +
RRT*, and the planning server's node) goes through that hole without touching a true wall.

The truth is used only to EVALUATE: the map frame is brought into the building's by the best
rigid fit of the estimated trajectory to the true one (as tests/unit/test_online_slam.py).

Run as a script for the bench figures (the same query on the true building's map as baseline):
``MAVLINK20=1 .venv/bin/python -m tests.unit.test_passages_flight [--trials 10]``.
"""

import argparse
import time

import numpy as np
import pytest

from autopilot_sim.world.building_file import load_building
from companion.config import CompanionConfig
from companion.link.planner_io import PlannerNode
from companion.pipeline import OdometryOutput, Pipeline
from companion.planning.map_cspace import build_cspace, snapshot_layers
from companion.planning.planner_server import COLS, ROWS
from companion.planning.planning_config import PlanningConfig
from companion.planning.rrt_star import RrtStar, RrtStarConfig
from companion.slam.online_slam import OnlineSlam
from companion.sources.sim_stairwell import stairwell_climb
from companion.sources.sim_trajectory import SimulatedFlight

HOLE = (np.array([26.0, 11.2]), np.array([29.7, 13.925]))  # two_floor_office.yaml: floor 1's stairwell hole
SLAB = (3.0, 3.5)  # floor 0's ceiling, floor 1's surface
# the query (building frame): from the corridor of floor 0 to the corridor of floor 1, where the climb
# started and ended (mapped on both floors; the laser sees 270 deg: the corridor behind stays unknown)
START_B, GOAL_B = np.array([24.5, 10.0, 1.2]), np.array([24.5, 10.0, 4.7])
FAR_B = np.array([21.5, 10.0, 0.0])  # bench: 3 m further south, in the unmapped corridor (unknown space, free)


def fly(seed=5):
    traj, dur = stairwell_climb()
    src = SimulatedFlight(traj, dur, building="two_floor_office", seed=seed)
    cfg = CompanionConfig()
    pipe = Pipeline(cfg)
    hook = OnlineSlam(cfg.slam)
    hook.floor_elevation = lambda k: pipe.altitude.floors[k]
    pipe.slam = hook
    rows = [(o.estimate.t_s, *o.estimate.pose_xy_psi) for o in pipe.run(src) if isinstance(o, OdometryOutput) and o.from_scan]
    rows = np.array(rows)
    pos, _ = src.truth(rows[:, 0])
    ma, mb = rows[:, 1:3].mean(0), pos[:, :2].mean(0)  # map -> building: 2-D Procrustes (evaluation only)
    u, _, vt = np.linalg.svd((rows[:, 1:3] - ma).T @ (pos[:, :2] - mb))
    r = (u @ vt).T
    return pipe, hook, r, mb - r @ ma


@pytest.fixture(scope="module")
def flight():
    return fly()


def to_building(xy, fit):
    r, t = fit
    return np.atleast_2d(xy) @ r.T + t


def to_map(p_b, fit):
    r, t = fit
    p = np.array(p_b, float)
    p[..., :2] = (p[..., :2] - t) @ r  # r^T (p - t)
    return p


def in_hole(xy_b, grow=0.0):
    return np.all((xy_b >= HOLE[0] - grow) & (xy_b <= HOLE[1] + grow), axis=1)


def dense(path, step=0.02):
    out = [path[0]]
    for a, b in zip(path[:-1], path[1:]):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        out.extend(a + (b - a) * (np.arange(1, n + 1) / n)[:, None])
    return np.array(out)


def wall_distance(p_b, segs):
    a, d = segs[:, 0], segs[:, 1] - segs[:, 0]
    t = np.clip(np.einsum("nkj,kj->nk", p_b[:, None, :] - a[None], d) / np.maximum((d * d).sum(1), 1e-12), 0.0, 1.0)
    return np.min(np.linalg.norm(p_b[:, None, :] - (a[None] + t[..., None] * d[None]), axis=2), axis=1)


def check_path_through_the_stairwell(path_up, fit, clearance_m=0.3):
    """A map-frame path (north, east, up) from floor 0 to floor 1: it passes the slab inside the
    true hole with the vehicle's body inside it, and keeps ``clearance_m`` from the true walls."""
    p = dense(np.asarray(path_up, float))
    xy_b = to_building(p[:, :2], fit)
    slab = (p[:, 2] >= SLAB[0] - 0.05) & (p[:, 2] <= SLAB[1] + 0.05)
    assert slab.any() and p[0, 2] < SLAB[0] and p[-1, 2] > SLAB[1]
    assert in_hole(xy_b[slab], grow=-0.3).all(), xy_b[slab][~in_hole(xy_b[slab], grow=-0.3)]
    building = load_building("two_floor_office")
    for k, (lo, hi) in enumerate(((-1.0, SLAB[0]), (SLAB[1], 9.0))):
        on = (p[:, 2] >= lo) & (p[:, 2] <= hi)
        for h in (0.6, 1.2, 1.8):
            segs = np.array(building.true_wall_segments(k, height_m=h))
            d = wall_distance(xy_b[on], segs)
            assert d.min() >= clearance_m, (k, h, float(d.min()))
    return xy_b[slab]


def test_the_stairwell_hole_is_learnt_from_the_flight(flight):
    pipe, slam, r, t = flight
    layers = slam.map.layers
    assert len(layers) == 2 and abs(layers[1].elevation_m - 3.5) < 0.05
    pm = slam.map.passages
    snap = pm.snapshot([(l.id, l.elevation_m) for l in layers])
    assert set(snap) == {layers[1].id}  # only floor 1 has a passage
    p = snap[layers[1].id]
    hole_b = to_building(p.origin_xy_m + (np.argwhere(p.hole)[:, ::-1] + 0.5) * p.resolution_m, (r, t))
    assert len(hole_b) > 100 and in_hole(hole_b, grow=0.1).all()  # every learnt cell in the true hole
    cross = to_building(pm.crossings(layers[1].elevation_m), (r, t))
    assert len(cross) == 1 and np.hypot(*(cross[0] - [27.8, 12.4])) < 0.1  # where it climbed
    assert p.centres.any() and pm.beams_used["open"] > 1000
    foot = pm.layer(layers[0].id, layers[0].elevation_m)
    foot_b = to_building(foot.origin_xy_m + (np.argwhere(foot.foot)[:, ::-1] + 0.5) * foot.resolution_m, (r, t))
    assert len(foot_b) > 50 and in_hole(foot_b, grow=0.1).all()  # floor 0 under the hole


def plan_on_companion_map(slam, fit, seed, budget_s=None, cfg=None, start_b=START_B, goal_b=GOAL_B):
    """build_cspace + RRT* for start_b -> goal_b (building frame; planned in the map frame), as the
    planning server does it."""
    pc = cfg or PlanningConfig()
    start, goal = to_map(start_b, fit), to_map(goal_b, fit)
    t0 = time.perf_counter()
    snaps = snapshot_layers(slam.map)
    cover = np.array([start[:2], goal[:2]])
    cs = build_cspace(snaps, pc.map, cover, (start[2], goal[2]))
    t1 = time.perf_counter()
    stop = None if budget_s is None else (lambda: time.perf_counter() - t1 > budget_s)
    res = RrtStar(pc.server.rrt).plan(cs, start, goal, np.random.default_rng(seed), stop)
    return cs, res, (t1 - t0) * 1e3, (time.perf_counter() - t1) * 1e3


def test_a_cross_floor_query_on_the_companions_map_goes_through_the_stairwell(flight):
    pipe, slam, r, t = flight
    cfg = PlanningConfig(server={"rrt": RrtStarConfig(max_iterations=6000)})
    for seed in range(3):  # a retry with new samples, as the server's after a failed plan
        cs, res, cs_ms, plan_ms = plan_on_companion_map(slam, (r, t), seed, cfg=cfg)
        if res.ok:
            break
    print(f"\ncross-floor query on the companion's map: cspace {cs_ms:.0f} ms, RRT* {plan_ms:.0f} ms "
          f"({res.iterations} iterations, seed {seed}), path {res.cost_m:.1f} m")
    assert res.ok
    assert all(cs.segment_free(a, b) for a, b in zip(res.path[:-1], res.path[1:]))
    assert res.cost_m < 1.3 * (np.linalg.norm(START_B[:2] - [27.8, 12.4]) * 2 + 3.5)  # no wild detour
    check_path_through_the_stairwell(res.path, (r, t))
    # no passage learnt, no way up: the same query with the passages left out fails
    snaps = snapshot_layers(slam.map, passages=_NoPassages())
    start, goal = to_map(START_B, (r, t)), to_map(GOAL_B, (r, t))
    blind = build_cspace(snaps, cfg.map, np.array([start[:2], goal[:2]]), (start[2], goal[2]))
    assert not RrtStar(RrtStarConfig(max_iterations=300)).plan(blind, start, goal, np.random.default_rng(0)).ok


class _NoPassages:
    def snapshot(self, floors):
        return {}


def test_the_planning_server_answers_a_cross_floor_request_through_the_stairwell(flight):
    pipe, slam, r, t = flight
    cfg = PlanningConfig(budget_s=30.0, retry_s=0.5)  # the iteration budget decides, not the wall clock
    node = PlannerNode(cfg, lambda: snapshot_layers(slam.map), threaded=False)
    start, goal = to_map(START_B, (r, t)), to_map(GOAL_B, (r, t))
    ned = lambda p: np.array([p[0], p[1], -p[2]])  # noqa: E731
    req = np.full((ROWS, COLS), np.nan)
    req[0, 0:3], req[0, 3:6], req[0, 9] = ned(start), 0.0, 0.0
    req[1, 0:3] = ned(goal)
    for k in range(15):  # 3 s of requests at 5 Hz: a failed plan is retried every 0.5 s
        node.on_estimate(0.2 * k, ned(start))
        ans = node.on_request(0.2 * k, req)
        assert np.all(np.isfinite(ans[0, 0:3]))
        if node.server.plan is not None:
            break
    assert node.server.plan is not None and node.state == "following", node.status()
    path_up = node.server.plan.path_ned * np.array([1.0, 1.0, -1.0])
    check_path_through_the_stairwell(path_up, (r, t))
    # the smooth trajectory the answers follow stays in free space too (the server checked it)
    traj = node.server.plan.traj
    s = traj.sample(np.arange(0.0, traj.duration_s, 0.05))
    far = np.linalg.norm(s - path_up[0], axis=1) > 1.0  # (the rescue segment from the start is not checked)
    cs = build_cspace(snapshot_layers(slam.map), cfg.map, np.array([start[:2], goal[:2]]), (start[2], goal[2]))
    assert cs.is_free(s[far]).mean() > 0.99
    ev = node.events()
    assert any(e["event"] == "planner_plan" for e in ev)


# ------------------------------------------------------------------------------------------ bench
def truth_cspace():
    """The map rasterised from the true building (tools/bench/truth_maps.py), the companion's
    configuration-space settings."""
    from companion.planning.configuration_space import ConfigurationSpace
    from tools.bench.truth_maps import floor_maps

    return ConfigurationSpace(floor_maps(load_building("two_floor_office")), PlanningConfig().map.cspace)


def with_true_hole(snaps, fit):
    """The companion's snapshot with floor 1's learnt passage replaced by the true hole (in the
    map frame): what the learnt passage's narrowness costs, apart from the map itself."""
    import dataclasses

    p = snaps[1].passage
    rows, cols = p.hole.shape
    xy = p.origin_xy_m + (np.stack(np.meshgrid(np.arange(cols), np.arange(rows)), axis=-1) + 0.5) * p.resolution_m
    hole = in_hole(to_building(xy.reshape(-1, 2), fit)).reshape(rows, cols)
    return snaps[:1] + [dataclasses.replace(snaps[1], passage=dataclasses.replace(p, hole=hole, centres=np.zeros_like(hole)))]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="cross-floor planning on the companion's own map vs the true building's")
    ap.add_argument("--trials", type=int, default=10)
    ap.add_argument("--budget-ms", type=float, default=500.0, help="wall-clock budget per query (PlanningConfig.budget_s)")
    a = ap.parse_args(argv)
    from tools.bench.cross_floor_timing import companion_spaces, print_rows, time_queries

    t0 = time.perf_counter()
    pipe, slam, r, t = fly()
    fit = (r, t)
    print(f"flight (37 s of data, pipeline + SLAM + passages): {time.perf_counter() - t0:.1f} s wall")
    budget = a.budget_ms / 1e3
    pc = PlanningConfig()
    truth = truth_cspace()
    print(f"budget {a.budget_ms:.0f} ms; {a.trials} seeds; 'first': RRT* to its first solution (<= 6000 iterations, "
          "no clock), 'budget': the server's RRT* settings within the budget")
    print(f"{'':58s} {'ok':>5s} {'median ms':>10s} {'p90 ms':>8s} {'max ms':>8s} {'median it.':>10s}")
    for label, s_b in (("from the mapped corridor (24.5, 10)", START_B), ("from the unmapped corridor (21.5, 10)", FAR_B)):
        s_b = np.array([s_b[0], s_b[1], 1.2])
        g_b = np.array([s_b[0], s_b[1], 4.7])
        start, goal = to_map(s_b, fit), to_map(g_b, fit)
        snaps, cs, csp, cs_ms = companion_spaces(slam.map, pc.map, start, goal)
        cs_true_hole = build_cspace(with_true_hole(snaps, fit), pc.map, np.array([start[:2], goal[:2]]), (start[2], goal[2]))
        print(f"query {label} floor 0 at 1.2 m -> floor 1 at 4.7 m; snapshot + build_cspace: median {cs_ms:.0f} ms")
        spaces = {"companion map, learnt passage": (cs, start, goal), "companion map, true hole": (cs_true_hole, start, goal),
                  "true building map": (truth, s_b, g_b)}
        print_rows(time_queries(spaces, pc.server, budget, a.trials, start, goal, cs, csp))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
