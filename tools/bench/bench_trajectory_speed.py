"""Cruise speed of the planning server's minimum-snap trajectories (issue 7): duration, mean,
peak speed and peak acceleration of the same paths timed as before (``allocation="segment"``:
each straight run a rest-to-rest trapezoid, the baseline) and now (``allocation="profile"``:
one trapezoidal profile along the whole path, straight runs cut every metre), at the default
limits (``planning.server.trajectory``).

    .venv/bin/python -m tools.bench.bench_trajectory_speed
"""

from __future__ import annotations

import numpy as np

from companion.planning.planner_server import densify
from companion.planning.trajectory_qp import TrajectoryConfig, min_snap_trajectory

PATHS = {"straight 7 m": np.array([[1.5, 5, 1], [8.5, 5, 1.0]]),
         "Z 3+3+3 m (two right angles)": np.array([[0, 0, 1.2], [3, 0, 1.2], [3, 3, 1.2], [6, 3, 1.2]])}


def main() -> None:
    print("| path | time allocation | duration s | mean speed m/s | peak speed m/s | peak accel m/s^2 |")
    print("|---|---|---|---|---|---|")
    for name, p in PATHS.items():
        length = float(np.sum(np.linalg.norm(np.diff(p, axis=0), axis=1)))
        for label, cfg, pp in (("segment (before, baseline)", TrajectoryConfig(allocation="segment"), p),
                               ("profile + 1 m segments (now)", TrajectoryConfig(allocation="profile"), densify(p, 1.0))):
            tr = min_snap_trajectory(pp, cfg)
            t = np.linspace(0, tr.duration_s, 600)
            v, a = np.linalg.norm(tr.sample(t, 1), axis=1), np.linalg.norm(tr.sample(t, 2), axis=1)
            print(f"| {name} | {label} | {tr.duration_s:.2f} | {length / tr.duration_s:.2f} | {v.max():.2f} | {a.max():.2f} |")


if __name__ == "__main__":
    main()
