"""Physical contacts (vehicle/contact.py, Quadrotor.apply_contact, Simulation): the airframe flown
into a wall or a ceiling of the lab never enters it, is recorded as a collision, crashes (motors
stop) above ``crash_speed_m_s`` and ends at rest on the floor; it never falls below the ground.

The lab (``autopilot_sim/world/buildings/lab.yaml``): at north 4 m the east wall's face is at east
4.45 m; the ceiling is 3 m above the floor (NED z = -3)."""

import math

import numpy as np
import pytest

from autopilot_sim.config import SimConfig
from autopilot_sim.firmware.failsafe import Action, FailsafeMonitor
from autopilot_sim.firmware.params import ParamStore
from autopilot_sim.firmware.types import Estimate
from autopilot_sim.simulation import Simulation
from autopilot_sim.vehicle.collisions import SurfaceKind
from autopilot_sim.vehicle.contact import find_contacts
from autopilot_sim.vehicle.params import QuadrotorParams
from autopilot_sim.vehicle.quadrotor import Quadrotor, QuadrotorState
from autopilot_sim.world.building_file import load_building
from autopilot_sim.world.proximity import Proximity
from floorhop.config import load_config

P = QuadrotorParams()
HOVER = P.hover_command()
WALL_E = 4.45
PEN_TOL_M = 2e-3  # the envelope may be at most this far inside a surface after any step


@pytest.fixture(scope="module")
def lab():
    return load_building("lab")


def make_sim(lab, p, v, seed=1):
    cfg = load_config(SimConfig, None, ["world=lab", f"seed={seed}", "output.camera=false", "sensors.laser.rate_hz=2",
                                        "start.north_m=4", "start.east_m=2.5"])
    sim = Simulation(cfg, lab)
    sim.reset_state(QuadrotorState(position_ned_m=np.array(p, float), velocity_ned_m_s=np.array(v, float),
                                   rotor_speed_rad_s=np.full(4, HOVER * P.w_max_rad_s)))
    sim.set_motor_command(np.full(4, HOVER))
    return sim


def fly(sim, seconds, check):
    """Step ``seconds``; ``check(state, independent proximity)`` after every step; returns outputs."""
    outs = []
    for _ in range(round(seconds / sim.dt_s)):
        outs += sim.step()
        s = sim.state
        check(s, sim.caster.proximity(s.position_ned_m))
    return outs


def wall_check(worst):
    r = 0.33

    def check(s, prox):
        gap = prox.wall_dist_m - r  # the envelope's distance to the wall at its height
        worst[0] = min(worst[0], gap)
        assert gap >= -PEN_TOL_M, (s.position_ned_m, prox)
        assert prox.floor_below_m >= P.gear_height_m - PEN_TOL_M  # never below the floor
    return check


@pytest.mark.parametrize("speed, crashes", [(3.0, True), (0.3, False)])
def test_flown_into_a_wall_it_never_enters_it_and_ends_on_the_floor(lab, speed, crashes):
    # GIVEN the vehicle 1 m up, 0.3 m from touching the east wall, moving towards it
    sim = make_sim(lab, (4.0, WALL_E - 0.33 - 0.3, -1.0), (0.0, speed, 0.0))
    worst = [math.inf]
    check = wall_check(worst)
    # WHEN it hovers on (motors at hover) for 2 s
    outs = fly(sim, 2.0, check)
    kinds = [k for k, _ in outs]
    # THEN one wall collision, recorded with its approach speed, and no penetration
    cols = sim.collisions.collisions
    assert cols[0].kind is SurfaceKind.WALL and [c.kind for c in cols].count(SurfaceKind.WALL) == 1
    assert kinds.count("collision") == len(cols)
    assert cols[0].speed_m_s == pytest.approx(speed, rel=0.15)
    assert worst[0] < 0.02  # it did touch
    if crashes:
        assert sim.crash is not None and sim.crash["kind"] == "wall" and kinds.count("crash") == 1
        assert sim.crash["speed_m_s"] == pytest.approx(cols[0].speed_m_s, rel=0.05)
    else:
        assert sim.crash is None and "crash" not in kinds
        assert sim.state.position_ned_m[2] == pytest.approx(-1.0, abs=0.1)  # still flying beside the wall
        assert WALL_E - sim.state.position_ned_m[1] < 0.33 + 0.05  # at the wall, not through it
        sim.set_motor_command(np.zeros(4))  # the pilot stops the motors: it drops along the wall
    fly(sim, 3.0, check)
    # THEN it rests on the floor, out of the wall; the fall from 1 m ends in a hard touchdown
    # (a floor collision, ~4.4 m/s), the wall contact is still recorded once
    s = sim.state
    assert s.on_ground and np.abs(s.velocity_ned_m_s).max() < 1e-6
    assert s.position_ned_m[2] == pytest.approx(-P.gear_height_m, abs=1e-6)
    assert WALL_E - s.position_ned_m[1] >= 0.33 - PEN_TOL_M
    assert [c.kind for c in sim.collisions.collisions] == [SurfaceKind.WALL, SurfaceKind.FLOOR]
    assert sim.collisions.collisions[1].speed_m_s > 3.5 and sim.collisions.failed


def test_ceiling_hit_is_pushed_back_crashes_and_falls_to_the_floor(lab):
    # GIVEN the vehicle 0.3 m under the ceiling (z = -3), climbing at 2 m/s
    sim = make_sim(lab, (4.0, 2.5, -3.0 + 0.08 + 0.3), (0.0, 0.0, -2.0))

    def check(s, prox):
        assert prox.ceiling_above_m >= 0.08 - PEN_TOL_M, (s.position_ned_m, prox)
        assert prox.floor_below_m >= P.gear_height_m - PEN_TOL_M

    fly(sim, 4.0, check)
    cols = sim.collisions.collisions
    assert cols[0].kind is SurfaceKind.CEILING and cols[0].speed_m_s > 1.5
    assert sim.crash is not None and sim.crash["kind"] == "ceiling" and sim.crash["motors_stopped"]
    assert np.all(sim.quad.rotor_thrust_n < 1e-6)  # motors stopped
    s = sim.state
    assert s.on_ground and s.position_ned_m[2] == pytest.approx(-P.gear_height_m, abs=1e-6)
    # the floor impact after the fall is a second collision (a hard touchdown), not a second crash
    assert [c.kind for c in cols] == [SurfaceKind.CEILING, SurfaceKind.FLOOR]


def test_outside_every_slab_the_ground_plane_holds_it(lab):
    # GIVEN a point outside the lab's footprint (no slab below), the motors off
    sim = make_sim(lab, (-5.0, -5.0, -0.5), (0.0, 0.0, 0.0))
    sim.set_motor_command(np.zeros(4))
    fly(sim, 2.0, lambda s, prox: None)
    # THEN it lands on the ground (NED z = 0), not through it
    assert sim.state.on_ground and sim.state.position_ned_m[2] == pytest.approx(-P.gear_height_m, abs=1e-6)


def test_apply_contact_restitution_and_friction_analytic():
    # GIVEN 3 m/s into a wall at +x (normal -x) with 1 m/s along it
    q = Quadrotor(P, QuadrotorState(position_ned_m=np.array([0.0, 0.0, -1.0]), velocity_ned_m_s=np.array([3.0, 1.0, 0.0])))
    q.specific_force_frd_m_s2  # read: reset the accumulator
    q.step(np.zeros(4), 0.002)
    v0 = q.state.velocity_ned_m_s
    speed = q.apply_contact([-1.0, 0.0, 0.0], 0.01, restitution=0.3, friction=0.1)
    v1 = q.state.velocity_ned_m_s
    # THEN the approach speed is returned, the normal speed reversed times 0.3, friction takes
    # 0.1 * (1.3 * 3) off the tangential speed, and the body moved 1 cm out
    assert speed == pytest.approx(v0[0])
    assert v1[0] == pytest.approx(-0.3 * v0[0])
    k = 1.0 - 0.1 * 1.3 * v0[0] / math.hypot(v0[1], v0[2])  # Coulomb: along the tangential velocity
    assert v1[1:] == pytest.approx(k * v0[1:])
    assert q.state.position_ned_m[0] == pytest.approx(0.5 * 0.002 * (3.0 + v0[0]) - 0.01, abs=1e-9)
    # the accelerometer saw the impulse: mean specific force over the step includes dv / dt
    sf = q.specific_force_frd_m_s2
    assert sf[0] == pytest.approx((v1[0] - 3.0) / 0.002, rel=0.02)
    # moving away from a surface: only the position changes
    assert q.apply_contact([-1.0, 0.0, 0.0], 0.0) == 0.0 and q.state.velocity_ned_m_s[0] == pytest.approx(v1[0])
    with pytest.raises(ValueError):
        q.apply_contact([0.0, 0.0, 0.0], 0.01)


def test_find_contacts_reads_the_normals_from_the_proximity():
    prox = Proximity(floor_below_m=0.05, ceiling_above_m=0.05, wall_dist_m=0.3, wall_dir_ned=np.array([0.0, 1.0, 0.0]),
                     clearance_m=0.05)
    cs = {c.kind: c for c in find_contacts(prox, 0.33, 0.08, 0.10)}
    assert np.allclose(cs[SurfaceKind.WALL].normal_ned, [0, -1, 0]) and cs[SurfaceKind.WALL].depth_m == pytest.approx(0.03)
    assert np.allclose(cs[SurfaceKind.CEILING].normal_ned, [0, 0, 1]) and cs[SurfaceKind.CEILING].depth_m == pytest.approx(0.03)
    assert np.allclose(cs[SurfaceKind.FLOOR].normal_ned, [0, 0, -1]) and cs[SurfaceKind.FLOOR].depth_m == pytest.approx(0.05)


def test_a_reported_crash_terminates_and_blocks_arming():
    fs = FailsafeMonitor(ParamStore())
    est = Estimate(1.0, np.zeros(3), np.zeros(3), np.array([1.0, 0, 0, 0]), np.zeros(3), True, True, True, True, True, True)
    assert [e for e in fs.update(1.0, est, True, True, "auto", math.inf) if e.condition == "crash"] == []
    fs.on_crash(1.0, "wall impact at 3.0 m/s")
    ev = [e for e in fs.update(1.01, est, True, True, "auto", math.inf) if e.condition == "crash"]
    assert [e.action for e in ev] == [Action.TERMINATE] and "Crash detected (wall impact at 3.0 m/s)" in ev[0].reason
    assert "crashed" in fs.blocks_arming()
    assert [e for e in fs.update(1.02, est, True, True, "auto", math.inf) if e.condition == "crash"] == []  # once


def test_into_a_corner_it_stays_out_of_both_walls(lab):
    # GIVEN the vehicle heading diagonally into the room's south-west corner (faces x = 0, y = 0)
    sim = make_sim(lab, (0.7, 0.6, -1.0), (-2.0, -2.0, 0.0))

    def check(s, prox):
        x, y, _ = s.position_ned_m
        assert x >= 0.33 - PEN_TOL_M and y >= 0.33 - PEN_TOL_M, s.position_ned_m
        assert prox.wall_dist_m >= 0.33 - PEN_TOL_M

    fly(sim, 3.0, check)
    walls = [c for c in sim.collisions.collisions if c.kind is SurfaceKind.WALL]
    assert walls and sim.crash is not None  # 2 m/s into each wall: above crash_speed_m_s
    assert sim.state.on_ground and np.abs(sim.state.velocity_ned_m_s).max() < 1e-6
