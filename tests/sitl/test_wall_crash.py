"""A flight into a wall with the real firmware (in-process, seeded, simulated time): OFFBOARD to a
point beyond the lab's east wall (face at east 4.45 m).

- at 1 m/s (MPC_XY_VEL_MAX): the vehicle presses against the wall and never enters it; one wall
  collision is recorded (the flight has failed), no crash;
- at 3 m/s: the impact crashes it (above ``crash_speed_m_s``): the motors stop, the firmware
  reports "Crash detected" and terminates, the vehicle falls and rests on the floor at the wall's
  foot, never inside the wall nor below the floor.
"""

from __future__ import annotations

import numpy as np
import pytest

from tests.sitl.conftest import OFFBOARD, OffboardStream

TARGET = np.array([4.0, 6.0, -1.0])  # 1.5 m beyond the wall's face
WALL_E = 4.45


@pytest.mark.parametrize("speed", [1.0, 3.0])
def test_offboard_into_the_wall(vehicle, speed):
    v = vehicle(seed=5, params={"MPC_XY_VEL_MAX": speed})
    v.take_off(settle_s=0.5)
    v.hooks.append(OffboardStream(TARGET))
    v.run(0.3)
    assert v.command(176, 1, 6, 0).result == 0 and v.mode == OFFBOARD
    r = v.cfg.vehicle.collision.radius_m
    gaps, floors = [], []

    def watch(veh):
        prox = veh.sim.caster.proximity(veh.sim.state.position_ned_m)
        gaps.append(prox.wall_dist_m - r)
        floors.append(prox.floor_below_m)

    v.hooks.append(watch)
    v.run(8.0)
    events = [text for text, _ in v.ap.pop_events()]
    kinds = [c.kind.value for _, c in v.collisions]
    print(f"\n{speed} m/s: collisions {[(round(t, 2), c.kind.value, round(c.speed_m_s, 2)) for t, c in v.collisions]}, "
          f"closest {min(gaps) * 1000:.2f} mm, crash {v.sim.crash}")
    assert min(gaps) >= -1e-6  # never inside the wall (at any step)
    assert min(floors) >= v.cfg.vehicle.airframe.gear_height_m - 1e-6  # never below the floor
    assert kinds[0] == "wall"
    if speed < v.cfg.vehicle.collision.crash_speed_m_s:
        assert v.sim.crash is None and v.armed and v.mode == OFFBOARD
        assert min(gaps[-100:]) < 0.03  # still pressing on the wall, out of it
    else:
        assert v.sim.crash is not None and v.sim.crash["kind"] == "wall"
        assert any(t.startswith("Crash detected (wall impact at") for t in events), events
        assert "Failsafe: flight terminated" in events and not v.armed
        s = v.sim.state
        assert s.on_ground and np.abs(s.velocity_ned_m_s).max() < 1e-6
        assert s.position_ned_m[2] == pytest.approx(-v.cfg.vehicle.airframe.gear_height_m, abs=1e-6)
        assert np.all(v.sim.quad.rotor_thrust_n < 1e-9)  # the motors stopped
