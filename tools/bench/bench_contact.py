"""Benchmark: the cost of physical contacts in ``Simulation.step`` (no firmware, camera off, laser
2 Hz as in the SITL tests), each case beside the baseline ``mid-room`` of the same run:

- ``mid-room``: hovering 1 m up in the middle of the lab (proximity at its 100 Hz rate only);
- ``at-wall``: pushed against the east wall at 0.3 m/s and hovering there (contact resolved,
  proximity queried in every step the vehicle could have closed the gap);
- ``crashed``: a 3 m/s wall impact, the motors stopped, falling and resting at the wall's foot.

Printed per case: mean and median wall time of one 500 Hz step (us) and proximity queries per
simulated second.

    python -m tools.bench.bench_contact [--seconds 4]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from autopilot_sim.config import SimConfig
from autopilot_sim.simulation import Simulation
from autopilot_sim.vehicle.params import QuadrotorParams
from autopilot_sim.vehicle.quadrotor import QuadrotorState
from autopilot_sim.world.building_file import load_building
from floorhop.config import load_config

CASES = {"mid-room": ((4.0, 2.5, -1.0), (0.0, 0.0, 0.0)),
         "at-wall": ((4.0, 4.45 - 0.34, -1.0), (0.0, 0.3, 0.0)),
         "crashed": ((4.0, 4.45 - 0.34, -1.0), (0.0, 3.0, 0.0))}


def run_case(building, p, v, seconds: float) -> tuple[float, float, float]:
    cfg = load_config(SimConfig, None, ["world=lab", "output.camera=false", "sensors.laser.rate_hz=2",
                                        "start.north_m=4", "start.east_m=2.5"])
    sim = Simulation(cfg, building)
    hover = QuadrotorParams().hover_command()
    sim.reset_state(QuadrotorState(position_ned_m=np.array(p), velocity_ned_m_s=np.array(v),
                                   rotor_speed_rad_s=np.full(4, hover * QuadrotorParams().w_max_rad_s)))
    sim.set_motor_command(np.full(4, hover))
    for _ in range(250):  # settle into the case (the contact, the crash) before timing
        sim.step()
    n = [0]
    query = sim.caster.proximity

    def counted(x):
        n[0] += 1
        return query(x)

    sim.caster.proximity = counted
    dts = []
    for _ in range(round(seconds / sim.dt_s)):
        t0 = time.perf_counter()
        sim.step()
        dts.append(time.perf_counter() - t0)
    return statistics.fmean(dts) * 1e6, statistics.median(dts) * 1e6, n[0] / seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=4.0, help="simulated seconds timed per case (default 4)")
    args = ap.parse_args()
    building = load_building("lab")
    rows = {name: run_case(building, p, v, args.seconds) for name, (p, v) in CASES.items()}
    base = rows["mid-room"][0]
    print(f"{'case':10s} {'mean us/step':>13s} {'median us':>10s} {'queries/s':>10s} {'x baseline':>10s}")
    for name, (mean, med, q) in rows.items():
        print(f"{name:10s} {mean:13.1f} {med:10.1f} {q:10.1f} {mean / base:10.2f}")


if __name__ == "__main__":
    main()
