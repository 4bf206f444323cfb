"""Planner benchmark: our RRT* (bidirectional, reachable-space sampling, shortcutting) against
OMPL's RRT* on the same problems (maps rasterised from the shipped buildings' walls) with the
same wall-clock budget, plus the time to a first cross-floor solution in two_floor_office.

    python -m tools.bench.bench_planner [--budget-ms 200] [--trials 10]

The last section measures the companion's path-planning server (``companion/link/planner_io.py``)
in the lab: map snapshot, configuration space, plan, and the main-thread time per request of
the threaded node against the synchronous server.

OMPL (``pip install ompl``, the `bench` extra) gets the same state validity test through a
scalar callback (``ConfigurationSpace.is_free_point``) and the same bounds; both paths are
reported raw and, for OMPL, after its own ``simplifySolution``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from autopilot_sim.world.building_file import load_building
from companion.planning.configuration_space import ConfigurationSpace
from companion.planning.rrt_star import ReachableSampler, RrtStar, RrtStarConfig, path_length
from tools.bench.truth_maps import floor_maps

PROBLEMS = [
    ("two_floor_office", "cross-floor: corridor floor 0 -> corridor floor 1", (3.0, 10.0, 1.2), (3.0, 10.0, 4.7)),
    ("two_floor_office", "same floor: corridor end to end", (2.0, 10.0, 1.2), (28.0, 10.0, 1.2)),
    ("two_floor_loops", "same floor, loops", None, None),
    ("lab", "lab: around the partition", (4.0, 3.5, 1.2), (4.0, 5.4, 1.2)),
]


def _free_pair(cs, rng, min_dist=15.0):
    """A random start and goal at 1.2 m, both free, mutually reachable and at least min_dist apart."""
    lo, hi = cs.bounds_xy
    while True:
        a = np.append(rng.uniform(lo, hi), 1.2)
        if not cs.is_free(a[None])[0]:
            continue
        sampler = ReachableSampler(cs, a)
        for _ in range(200):
            b = np.append(rng.uniform(lo, hi), 1.2)
            if np.linalg.norm(a - b) > min_dist and cs.is_free(b[None])[0] and sampler.reaches(b):
                return a, b


def ompl_plan(cs, start, goal, budget_s):
    from ompl import base as ob
    from ompl import geometric as og

    space = ob.RealVectorStateSpace(3)
    bounds = ob.RealVectorBounds(3)
    for i, (lo, hi) in enumerate(zip([*cs.bounds_xy[0], cs.bounds_z[0]], [*cs.bounds_xy[1], cs.bounds_z[1]])):
        bounds.setLow(i, float(lo))
        bounds.setHigh(i, float(hi))
    space.setBounds(bounds)
    si = ob.SpaceInformation(space)
    si.setStateValidityChecker(lambda s: cs.is_free_point(s[0], s[1], s[2]))
    si.setStateValidityCheckingResolution(0.5 * cs.res / max(np.ptp(np.array([*cs.bounds_xy]).T, axis=1).max(), 1.0))
    si.setup()
    pdef = ob.ProblemDefinition(si)
    s, g = space.allocState(), space.allocState()
    for i in range(3):
        s[i], g[i] = float(start[i]), float(goal[i])
    pdef.setStartAndGoalStates(s, g, 0.2)
    pdef.setOptimizationObjective(ob.PathLengthOptimizationObjective(si))
    planner = og.RRTstar(si)
    planner.setRange(2.0)
    planner.setProblemDefinition(pdef)
    planner.setup()
    solved = planner.solve(budget_s)
    if not solved or not pdef.hasExactSolution():
        return None, None
    path = pdef.getSolutionPath()
    raw = np.array([[path.getState(i)[j] for j in range(3)] for i in range(path.getStateCount())])
    og.PathSimplifier(si).simplifyMax(path)
    simp = np.array([[path.getState(i)[j] for j in range(3)] for i in range(path.getStateCount())])
    return raw, simp


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--budget-ms", type=float, default=200.0)
    ap.add_argument("--trials", type=int, default=10)
    a = ap.parse_args(argv)
    try:
        from ompl import util as ou

        ou.setLogLevel(ou.LOG_ERROR)
        have_ompl = True
    except ImportError:
        have_ompl = False
        print("ompl not installed (pip install ompl): OMPL columns skipped")
    budget = a.budget_ms / 1e3
    cache = {}
    print(f"budget {a.budget_ms:.0f} ms per query, {a.trials} trials per problem")
    print(f"{'problem':52s} {'ours ok':>7s} {'ours cost':>9s} {'ompl ok':>7s} {'ompl raw':>8s} {'ompl simp':>9s} {'ratio':>6s}")
    for name, label, s, g in PROBLEMS:
        if name not in cache:
            cache[name] = ConfigurationSpace(floor_maps(load_building(name)))
        cs = cache[name]
        rng = np.random.default_rng(0)
        ours, theirs_raw, theirs = [], [], []
        for trial in range(a.trials):
            start, goal = (np.array(s), np.array(g)) if s is not None else _free_pair(cs, rng)
            t0 = time.perf_counter()
            r = RrtStar().plan(cs, start, goal, np.random.default_rng(trial), should_stop=lambda: time.perf_counter() - t0 > budget)
            ours.append(r.cost_m if r.ok else np.nan)
            if have_ompl:
                raw, simp = ompl_plan(cs, start, goal, budget)
                theirs_raw.append(path_length(raw) if raw is not None else np.nan)
                theirs.append(path_length(simp) if simp is not None else np.nan)
        o = np.array(ours)
        line = f"{label:52s} {np.isfinite(o).mean():7.0%} {np.nanmedian(o) if np.isfinite(o).any() else np.nan:9.2f}"
        if have_ompl:
            tr, ts = np.array(theirs_raw), np.array(theirs)
            both = np.isfinite(o) & np.isfinite(ts)
            ratio = np.median(o[both] / ts[both]) if both.any() else np.nan
            line += f" {np.isfinite(ts).mean():7.0%} {np.nanmedian(tr) if np.isfinite(tr).any() else np.nan:8.2f} {np.nanmedian(ts) if np.isfinite(ts).any() else np.nan:9.2f} {ratio:6.3f}"
        print(line, flush=True)
    cs = cache["two_floor_office"]
    times = []
    for trial in range(a.trials * 2):
        t0 = time.perf_counter()
        r = RrtStar(RrtStarConfig(stop_after_solution=1)).plan(cs, np.array(PROBLEMS[0][2]), np.array(PROBLEMS[0][3]), np.random.default_rng(100 + trial))
        times.append((time.perf_counter() - t0) * 1e3 if r.ok else np.inf)
    t = np.array(times)
    print(f"cross-floor first solution (two_floor_office): median {np.median(t):.0f} ms, p90 {np.percentile(t, 90):.0f} ms, "
          f"within 200 ms {np.mean(t <= 200):.0%} of {len(t)}")
    bench_doors(a.trials, budget)
    bench_server(a.trials)
    return 0


def bench_doors(trials: int, budget_s: float) -> None:
    """Issue 7: a 1 m door (two_floor_office, floor 1: corridor -> west room through the doorway
    at north 23.35..24.35) with the companion's map configuration (hard clearance 0.40 m, 0.6 m
    kept as a cost) against the baseline, the former configuration: the first search with
    0.35 + 0.15 + 0.1 m and the fallback with 0.35 + 0.15 m, both doors closed."""
    from companion.planning.map_cspace import MapPlanningConfig
    from companion.planning.planning_config import PlanningConfig
    from companion.planning.rrt_star import path_cost

    # walls at the mission's 1.3 m (+-0.3 m) only: the lintel over the door (at 2.4 m) would close it
    fm = floor_maps(load_building("two_floor_office"), heights_m=(1.0, 1.3, 1.6))[1]
    new = MapPlanningConfig().cspace.model_copy(update={"unknown_is_free": False, "min_height_m": 1.1,
                                                        "ceiling_margin_m": fm.ceiling_height_m - 1.5})
    spaces = [("map config 0.40 m hard + cost to 0.60 m", new),
              ("baseline 0.60 m (search space)", new.model_copy(update={"margin_m": 0.25, "preferred_margin_m": 0.0})),
              ("baseline 0.50 m (fallback)", new.model_copy(update={"margin_m": 0.15, "preferred_margin_m": 0.0}))]
    start, goal = np.array([27.85, 10.0, 4.8]), np.array([20.5, 3.0, 4.8])
    ref = ConfigurationSpace([fm], new)  # clearances measured on the same distance transform
    rrt = PlanningConfig().server.rrt
    print(f"1 m door, floor 1 corridor (27.85, 10.0) -> west room (20.5, 3.0), {trials} trials, budget {budget_s * 1e3:.0f} ms")
    for label, cfg in spaces:
        cs = ConfigurationSpace([fm], cfg)
        ok, length, door, least, ms = [], [], [], [], []
        for trial in range(trials):
            t0 = time.perf_counter()
            r = RrtStar(rrt).plan(cs, start, goal, np.random.default_rng(trial), should_stop=lambda: time.perf_counter() - t0 > budget_s)
            ms.append((time.perf_counter() - t0) * 1e3)
            ok.append(r.ok)
            if r.ok:
                pts = np.concatenate([np.linspace(a, b, 100) for a, b in zip(r.path[:-1], r.path[1:])])
                c = ref.clearance(pts)
                length.append(r.cost_m)
                at = np.abs(pts[:, 1] - 8.65) < 0.3
                door.append(c[at].min() if at.any() else np.nan)
                least.append(c[~at].min() if (~at).any() else np.nan)
                assert np.isfinite(path_cost(cs, r.path)).all()
        med = lambda v: np.nanmedian(v) if len(v) else np.nan  # noqa: E731
        print(f"  {label:42s} found {np.mean(ok):4.0%}  length {med(length):5.2f} m  clearance at the door {med(door):4.2f} m, "
              f"elsewhere (least) {med(least):4.2f} m  time median {np.median(ms):4.0f} ms")


def _lab_map():
    """The lab's true walls at flight height as the companion's map layer (known free elsewhere)."""
    from companion.slam.multilayer_map import MultiLayerMap

    fm = floor_maps(load_building("lab"))[0]
    m = MultiLayerMap(fm.resolution_m)
    g = m.add_layer(0.0).grid
    g.origin_xy_m = fm.origin_xy_m.copy()
    g.log_odds = np.where(fm.occupancy > 0.5, 3.0, -2.0).astype(np.float32)
    return m


def bench_server(trials: int) -> None:
    """The path-planning server as the companion runs it, in the lab (partition problem): per new
    target the map snapshot, the configuration space, the plan (RRT* + minimum-snap QP); per
    request the main-thread time of the threaded node (answers from the worker's plan) against
    the baseline, the synchronous server (which blocks the request that needs a plan)."""
    from companion.link.planner_io import PlannerNode
    from companion.planning.map_cspace import build_cspace, snapshot_layers
    from companion.planning.planner_server import PlannerServer
    from companion.planning.planning_config import PlanningConfig

    m = _lab_map()
    pc = PlanningConfig()
    start, goal = np.array([4.0, 3.0, -1.2]), np.array([4.0, 5.4, -1.2])
    block = np.full((5, 11), np.nan)
    block[0, 0:3], block[1, 0:3] = start, goal
    snap_ms, cs_ms, plan_ms, sync_ms, node_ms = [], [], [], [], []
    for trial in range(trials):
        t0 = time.perf_counter()
        snaps = snapshot_layers(m)
        t1 = time.perf_counter()
        cover = np.array([start[:2], goal[:2]])
        cs = build_cspace(snaps, pc.map, cover, (1.2, 1.2))
        m_plan = pc.map.planning_margin_m
        cs_plan = build_cspace(snaps, pc.map, cover, (1.2, 1.2), m_plan) if m_plan > 0 else None  # as planner_io
        t2 = time.perf_counter()
        srv = PlannerServer(pc.server, rng=np.random.default_rng(trial))
        ok = srv.plan_path(0.0, start, goal, cs, lambda: time.perf_counter() - t2 > pc.budget_s, cs_plan) is not None
        t3 = time.perf_counter()
        snap_ms.append((t1 - t0) * 1e3)
        cs_ms.append((t2 - t1) * 1e3)
        plan_ms.append((t3 - t2) * 1e3 if ok else np.nan)
        base = PlannerServer(pc.server, rng=np.random.default_rng(trial))
        t4 = time.perf_counter()
        base.answer(0.0, block, cs)  # the request that makes the plan waits for it
        sync_ms.append((time.perf_counter() - t4) * 1e3)
        node = PlannerNode(PlanningConfig(seed=trial), lambda: snapshot_layers(m), threaded=True)
        try:
            worst = 0.0
            for k in range(15):  # 3 s of 5 Hz requests (wall paced), the worker planning meanwhile
                t5 = time.perf_counter()
                node.on_estimate(0.2 * k, start)
                node.on_request(0.2 * k, block)
                worst = max(worst, time.perf_counter() - t5)
                time.sleep(0.2)
            node_ms.append(worst * 1e3)
        finally:
            node.close()
    f = lambda v: f"median {np.nanmedian(v):.1f} ms, max {np.nanmax(v):.1f} ms"  # noqa: E731
    print(f"planning server, lab partition ({trials} trials, budget {pc.budget_s * 1e3:.0f} ms): map snapshot {f(snap_ms)}; "
          f"configuration spaces (check + search) {f(cs_ms)}; plan (RRT* + QP) {f(plan_ms)}, found {np.isfinite(plan_ms).mean():.0%}")
    print(f"  main thread per request: threaded node worst {f(node_ms)}  vs  baseline synchronous server {f(sync_ms)}")


if __name__ == "__main__":
    raise SystemExit(main())
