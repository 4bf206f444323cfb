"""Timing of cross-floor planning queries (issue 7), shared by the passage benchmarks that run as
``python -m tests.unit.test_passages_flight`` and ``python -m tests.unit.test_passages_first_climb``
(their data comes from the real pipeline flown in those modules).

:func:`time_queries` plans one query on each configuration space with our RRT* until its first
solution and under the planning server's budget, and with the server's ``plan_path`` (RRT* + QP),
``trials`` seeds each; :func:`print_rows` prints success rate, median / p90 / max wall ms and the
median iteration count. Printed figures, never asserted.
"""

from __future__ import annotations

import time

import numpy as np

from companion.planning.map_cspace import build_cspace, snapshot_layers
from companion.planning.planner_server import PlannerServer
from companion.planning.rrt_star import RrtStar, RrtStarConfig

HEADER_COLUMNS = ("ok", "median ms", "p90 ms", "max ms", "median it.")


def companion_spaces(mlmap, map_cfg, start, goal, repeats: int = 3):
    """Snapshot + configuration space of the companion's map for start -> goal (map frame, up),
    timed ``repeats`` times: (snapshots, space, space with the planning margin, median wall ms)."""
    cover = np.array([start[:2], goal[:2]])
    heights = (start[2], goal[2])
    ms = []
    for _ in range(repeats):
        t1 = time.perf_counter()
        snaps = snapshot_layers(mlmap)
        cs = build_cspace(snaps, map_cfg, cover, heights)
        ms.append((time.perf_counter() - t1) * 1e3)
    csp = build_cspace(snaps, map_cfg, cover, heights, map_cfg.planning_margin_m)
    return snaps, cs, csp, float(np.median(ms))


def time_queries(spaces: dict, server_cfg, budget_s: float, trials: int, start, goal, cs, csp) -> dict:
    """``spaces``: name -> (configuration space, start, goal) in that space's frame (plan frame, up).
    ``server_cfg``: :class:`PlanningConfig().server`; ``cs`` / ``csp``: the companion map's spaces
    (normal and with the planning margin) for the server's ``plan_path`` from ``start`` to ``goal``.
    Returns name -> list of (ok, wall ms, iterations)."""
    first = RrtStarConfig(stop_after_solution=1, max_iterations=6000)
    rows = {}
    for name, (space, s, g) in spaces.items():
        for tag, rc, stop in (("first", first, False), ("budget", server_cfg.rrt, True)):
            out = []
            for k in range(trials):
                t1 = time.perf_counter()
                res = RrtStar(rc).plan(space, s, g, np.random.default_rng(k), (lambda: time.perf_counter() - t1 > budget_s) if stop else None)
                out.append((res.ok, (time.perf_counter() - t1) * 1e3, res.iterations))
            rows[f"{name}: {tag}"] = out
    out = []
    for k in range(trials):
        t1 = time.perf_counter()
        plan = PlannerServer(server_cfg, np.random.default_rng(k)).plan_path(
            0.0, start * [1, 1, -1], goal * [1, 1, -1], cs, lambda: time.perf_counter() - t1 > budget_s, csp)
        out.append((plan is not None, (time.perf_counter() - t1) * 1e3, np.nan))
    rows["companion map: server plan_path (RRT* + QP), budget"] = out
    return rows


def print_rows(rows: dict, width: int = 56) -> None:
    for name, v in rows.items():
        ok, ms, it = (np.array([x[i] for x in v], float) for i in range(3))
        print(f"  {name:{width}s} {ok.mean():5.0%} {np.median(ms):10.0f} {np.percentile(ms, 90):8.0f} {ms.max():8.0f} {np.median(it):10.0f}")
