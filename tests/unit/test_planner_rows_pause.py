"""Points 1 and 2 of the path-planner request in AUTO.MISSION (``MissionExecutor.planner_rows``) as
PX4 1.11-1.14 sends them: point 2 is the next position item when the vehicle flies through the
current one, and repeats point 1 when it stops there (``Mission::set_mission_items`` leaves the
triplet's next invalid for a hold time or autocontinue 0, ``FlightTaskAuto`` then sends the current
target as the next one; also for a loiter, a landing, the last item and before a return to launch).
A planner that plans ahead (point 1 -> point 2) must never get a leg through an item that holds.

The executor is driven by an ideal vehicle sitting exactly on the position setpoint."""

import math

import numpy as np

from autopilot_sim.firmware.api import MissionItem
from autopilot_sim.firmware.mission import (
    DO_CHANGE_SPEED, FRAME_LOCAL_NED, FRAME_MISSION, NAV_LAND, NAV_LOITER_TIME, NAV_LOITER_UNLIM, NAV_RETURN_TO_LAUNCH,
    NAV_TAKEOFF, NAV_WAYPOINT, UINT16_MAX, MissionExecutor, resolve_items,
)
from autopilot_sim.firmware.params import ParamStore
from autopilot_sim.firmware.types import Estimate
from floorhop.geometry import euler_to_quat

DT = 0.01
A = (3.0, 0.0, -1.0)
B = (3.0, 2.0, -1.0)


def wp(cmd=NAV_WAYPOINT, xyz=A, hold_s=0.0, autocontinue=1, frame=FRAME_LOCAL_NED, p2=0.0):
    x, y, z = xyz
    return MissionItem(0, frame, cmd, 0, autocontinue, hold_s, p2, 0.0, math.nan, x, y, z)


class Vehicle:
    """Sits on the position setpoint; integrates a velocity setpoint (a descent); floor at z = 0."""

    def __init__(self, pos):
        self.p = np.array(pos, dtype=float)

    def estimate(self, t):
        return Estimate(t, self.p.copy(), np.zeros(3), euler_to_quat(0.0, 0.0, 0.0), np.zeros(3),
                        True, True, True, True, True, True)

    def follow(self, sp):
        for i in range(3):
            if np.isfinite(sp.position_ned_m[i]):
                self.p[i] = sp.position_ned_m[i]
            elif np.isfinite(sp.velocity_ned_m_s[i]):
                self.p[i] += sp.velocity_ned_m_s[i] * DT
        self.p[2] = min(self.p[2], 0.0)


def start(items, pos=(0.0, 0.0, -1.0), landed=False):
    for k, it in enumerate(items):
        it.seq = k
    params = ParamStore()
    veh = Vehicle(pos)
    ex = MissionExecutor(params)
    ex.start(0.0, resolve_items(items, None, None, float(params.get("NAV_ACC_RAD"))), 0, veh.estimate(0.0), landed)
    ex.set_planner_active(0.0, False)  # the straight leg is flown; the rows do not depend on it
    return ex, veh


def fly_until(ex, veh, cond, seconds=30.0):
    t = 0.0
    for _ in range(int(seconds / DT)):
        if cond():
            return t
        t += DT
        veh.follow(ex.update(t, DT, veh.estimate(t), False).setpoint)
    raise AssertionError("condition not reached")


def assert_paused(ex, cmd=UINT16_MAX):
    r1, r2, c1, c2 = ex.planner_rows()
    assert np.all(np.isfinite(r1[0:3])) and np.all(np.isfinite(r2[0:3]))  # point 2 valid, not NaN
    np.testing.assert_array_equal(r2[0:3], r1[0:3])
    assert (c1, c2) == (cmd, cmd)
    assert ex.stops_at_current()
    return r1


def test_pass_through_item_gets_the_next_item_as_point_2():
    ex, _ = start([wp(xyz=A), wp(xyz=B)])
    r1, r2, c1, c2 = ex.planner_rows()
    np.testing.assert_allclose(r1[0:3], A)
    np.testing.assert_allclose(r2[0:3], B)
    assert (c1, c2) == (UINT16_MAX, UINT16_MAX) and not ex.stops_at_current()


def test_do_items_are_skipped_to_the_next_position_item():
    ex, _ = start([wp(xyz=A), wp(DO_CHANGE_SPEED, xyz=(math.nan,) * 3, hold_s=1.0, p2=0.5, frame=FRAME_MISSION),
                   wp(xyz=B)])
    np.testing.assert_allclose(ex.planner_rows()[1][0:3], B)


def test_item_with_hold_time_repeats_point_1_before_and_during_the_hold():
    ex, veh = start([wp(xyz=A, hold_s=2.0), wp(xyz=B)])
    np.testing.assert_allclose(assert_paused(ex)[0:3], A)
    fly_until(ex, veh, lambda: ex.phase == ex.HOLD)
    np.testing.assert_allclose(assert_paused(ex)[0:3], A)  # still at A while holding
    fly_until(ex, veh, lambda: ex.current_seq == 1)
    np.testing.assert_allclose(assert_paused(ex)[0:3], B)  # B is the last item


def test_item_without_autocontinue_repeats_point_1():
    ex, _ = start([wp(xyz=A, autocontinue=0), wp(xyz=B)])
    np.testing.assert_allclose(assert_paused(ex)[0:3], A)


def test_last_item_repeats_point_1():
    ex, veh = start([wp(xyz=A), wp(xyz=B)])
    fly_until(ex, veh, lambda: ex.current_seq == 1)
    np.testing.assert_allclose(assert_paused(ex)[0:3], B)
    ex1, _ = start([wp(xyz=A)])
    np.testing.assert_allclose(assert_paused(ex1)[0:3], A)


def test_land_item_repeats_point_1_also_when_items_follow():
    ex, veh = start([wp(xyz=A), wp(NAV_LAND, xyz=(3.0, 2.0, math.nan)), wp(NAV_TAKEOFF, xyz=(3.0, 2.0, -1.0))])
    r1, r2, c1, c2 = ex.planner_rows()  # the waypoint before the landing: the landing is next
    np.testing.assert_allclose(r2[0:3], [3.0, 2.0, -1.0])
    assert c2 == NAV_LAND
    fly_until(ex, veh, lambda: ex.current_seq == 1)
    np.testing.assert_allclose(assert_paused(ex, NAV_LAND)[0:3], [3.0, 2.0, -1.0])  # moving over the landing point
    fly_until(ex, veh, lambda: ex.phase == ex.DESCEND)
    assert_paused(ex, NAV_LAND)


def test_loiter_item_repeats_point_1_even_without_a_hold_time():
    ex, _ = start([wp(NAV_LOITER_TIME, xyz=A, hold_s=0.0), wp(xyz=B)])
    np.testing.assert_allclose(assert_paused(ex, NAV_LOITER_UNLIM)[0:3], A)  # the row carries NAV_LOITER_UNLIM


def test_return_to_launch_ends_the_look_ahead():
    ex, _ = start([wp(xyz=A), wp(NAV_RETURN_TO_LAUNCH, xyz=(math.nan,) * 3), wp(xyz=B)])
    np.testing.assert_allclose(assert_paused(ex)[0:3], A)  # B is never flown


def test_implicit_takeoff_has_the_first_item_next():
    ex, veh = start([wp(xyz=A), wp(xyz=B)], pos=(0.0, 0.0, 0.0), landed=True)
    r1, r2, c1, c2 = ex.planner_rows()
    assert ex.phase == ex.CLIMB
    np.testing.assert_allclose(r1[0:2], [0.0, 0.0])  # climb straight up
    assert r1[2] < -0.5
    np.testing.assert_allclose(r2[0:3], A)  # the first item, not the one after it
    assert (c1, c2) == (NAV_TAKEOFF, UINT16_MAX)
    fly_until(ex, veh, lambda: ex.phase != ex.CLIMB)
    r1, r2, c1, c2 = ex.planner_rows()
    np.testing.assert_allclose(r1[0:3], A)
    np.testing.assert_allclose(r2[0:3], B)
    assert (c1, c2) == (UINT16_MAX, UINT16_MAX)
