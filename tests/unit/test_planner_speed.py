"""The planning server flies the mission's speed: the cruise (climb) speed the autopilot's point 0
runs its leg at, bounded by the trajectory's own limits; no speed in the request (NaN or zero, as a
PX4 point 0 for a position waypoint) falls back to the configured speed."""

import math
import os

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from companion.link.planner_io import MavlinkPlanner, PlannerNode, waypoints_message  # noqa: E402
from companion.planning.configuration_space import ConfigurationSpace  # noqa: E402
from companion.planning.planner_server import COLS, ROWS, MissionSpeed, PlannerServer, PlannerServerConfig  # noqa: E402
from companion.planning.planning_config import PlanningConfig  # noqa: E402
from companion.planning.trajectory_qp import TrajectoryConfig  # noqa: E402
from tests.support.floor_maps import two_floors  # noqa: E402

START = np.array([1.5, 5.0, -1.0])
TARGET = np.array([8.5, 5.0, -1.0])  # 7 m straight across floor 0's open west room


def leg_velocity(t_s: float, cruise_m_s, ramp_s: float = 1.3) -> np.ndarray:
    """Point 0's velocity as the autopilot's leg point runs north: a ramp, then the cruise speed
    (``cruise_m_s`` a number or a function of time; NaN: no velocity in the request)."""
    v = cruise_m_s(t_s) if callable(cruise_m_s) else cruise_m_s
    return np.array([v * min(1.0, t_s / ramp_s), 0.0, 0.0])


def fly(srv: PlannerServer, cruise_m_s, dt=0.2, steps=400):
    """Requests at 5 Hz; the vehicle is where the last answer put it (perfect tracking). Returns
    the answered positions, velocities and accelerations (N, 3) and the final position."""
    cs = ConfigurationSpace(two_floors())
    pos, t = START.copy(), 0.0
    xs, vs, acc = [], [], []
    for _ in range(steps):
        req = np.full((ROWS, COLS), np.nan)
        req[0, 0:3], req[0, 3:6], req[0, 9] = pos, leg_velocity(t, cruise_m_s), 0.0
        req[1, 0:3] = TARGET
        ans = srv.answer(t, req, cs)
        pos = ans[0, 0:3].copy()
        xs.append(pos)
        vs.append(ans[0, 3:6].copy())
        acc.append(ans[0, 6:9].copy())
        t += dt
        if np.linalg.norm(pos - TARGET) < 0.02:
            break
    return np.array(xs), np.array(vs), np.array(acc), pos


def speeds(vs):
    return np.linalg.norm(vs, axis=1)


def cruise_of(xs, vs, start=START, target=TARGET):
    """The cruise speed flown: the median speed over the middle 2 m of the straight path."""
    along = (xs - start) @ (target - start) / np.linalg.norm(target - start)
    mid = np.abs(along - 0.5 * np.linalg.norm(target - start)) <= 1.0
    assert mid.sum() >= 3
    return float(np.median(speeds(vs)[mid]))


def test_mission_speed_is_the_plateau_of_point_0s_velocity():
    ms = MissionSpeed()
    for t in np.arange(0.0, 1.2, 0.2):  # still ramping up: no cruise speed yet
        ms.update(leg_velocity(t, 0.8))
    assert math.isnan(ms.xy_m_s) and math.isnan(ms.z_m_s)
    for t in np.arange(1.4, 3.0, 0.2):
        ms.update(leg_velocity(t, 0.8))
    assert ms.xy_m_s == pytest.approx(0.8) and math.isnan(ms.z_m_s)
    for _ in range(3):  # a climb at 0.5 m/s: the vertical speed, the cruise speed stays
        ms.update(np.array([0.0, 0.0, -0.5]))
    assert ms.z_m_s == pytest.approx(0.5) and ms.xy_m_s == pytest.approx(0.8)
    for v in (np.full(3, np.nan), np.zeros(3), np.zeros(3)):  # PX4 point 0 (NaN), a hold (zero): no change
        ms.update(v)
    assert ms.xy_m_s == pytest.approx(0.8) and ms.z_m_s == pytest.approx(0.5)


@pytest.mark.parametrize("cruise", [0.5, 0.8])
def test_the_flown_cruise_speed_is_the_missions(cruise):
    xs, vs, acc, end = fly(PlannerServer(rng=np.random.default_rng(1)), cruise)
    assert np.linalg.norm(end - TARGET) < 0.02
    sp = speeds(vs)
    assert cruise_of(xs, vs) == pytest.approx(cruise, rel=0.05)
    assert sp.max() <= 1.06 * cruise
    # the answers' velocities are the positions' rate of change (time scaling kept consistent)
    step = np.linalg.norm(np.diff(xs, axis=0), axis=1) / 0.2
    assert step.max() <= 1.08 * cruise
    # most of the 7 m is flown at the cruise speed: the flight takes about length / speed
    assert len(xs) * 0.2 == pytest.approx(7.0 / cruise + 2.5, abs=2.5)


@pytest.mark.parametrize("velocity", [math.nan, 0.0])
def test_no_speed_in_the_request_flies_the_configured_speed(velocity):
    cfg = PlannerServerConfig()
    xs, vs, _, end = fly(PlannerServer(cfg, rng=np.random.default_rng(1)), velocity)
    assert np.linalg.norm(end - TARGET) < 0.02
    assert cruise_of(xs, vs) == pytest.approx(cfg.trajectory.max_speed_m_s, rel=0.05)
    assert speeds(vs).max() <= 1.03 * cfg.trajectory.max_speed_m_s


def test_a_faster_mission_is_bounded_by_the_trajectory_limits():
    cfg = PlannerServerConfig(trajectory=TrajectoryConfig(max_speed_m_s=1.5, max_accel_m_s2=1.0))
    xs, vs, _, _ = fly(PlannerServer(cfg, rng=np.random.default_rng(1)), 1.2)
    assert cruise_of(xs, vs) == pytest.approx(1.2, rel=0.05)  # above the 1 m/s default: the mission's
    assert speeds(vs).max() <= 1.06 * 1.2
    _, vs, _, _ = fly(PlannerServer(cfg, rng=np.random.default_rng(1)), 3.0)
    assert speeds(vs).max() <= 1.5 * 1.03  # the limit, not 3 m/s


def test_a_speed_change_mid_leg_slows_the_followed_trajectory_smoothly():
    cruise = lambda t: 0.9 if t < 4.0 else 0.4  # noqa: E731 - DO_CHANGE_SPEED at t = 4 s
    _, vs, acc, end = fly(PlannerServer(rng=np.random.default_rng(1)), cruise)
    assert np.linalg.norm(end - TARGET) < 0.02
    sp = speeds(vs)
    assert sp[:20].max() == pytest.approx(0.9, rel=0.06)
    assert sp[30:].max() <= 1.06 * 0.4  # after the slew (1 / s: half a second)
    assert np.median(sp[30:-10]) == pytest.approx(0.4, rel=0.08)
    assert np.abs(np.diff(sp)).max() < 0.25  # no velocity step
    assert np.linalg.norm(acc, axis=1).max() < 1.6


def test_the_speed_reaches_the_node_through_the_mavlink_message():
    """The same through the MAVLink side (PlannerNode inline): point 0's velocity fields carry it."""
    from tests.unit.test_planner_node import room_map
    from companion.planning.map_cspace import snapshot_layers

    m = room_map()
    for cruise, expect in ((0.6, 0.6), (math.nan, 1.0)):
        node = PlannerNode(PlanningConfig(), lambda: snapshot_layers(m), threaded=False)
        sent = []
        link = MavlinkPlanner(node, sent.append)
        pos, target, t = np.array([2.0, 5.0, -1.2]), np.array([8.0, 5.0, -1.2]), 0.0
        sp, xs = [], []
        for _ in range(300):
            node.on_estimate(t, pos)
            req = np.full((ROWS, COLS), np.nan)
            req[0, 0:3], req[0, 3:6], req[1, 0:3] = pos, leg_velocity(t, cruise), target
            out = link.on_message(waypoints_message(req, int(t * 1e6)))
            sp.append(math.sqrt(sent[-1].vel_x[0] ** 2 + sent[-1].vel_y[0] ** 2 + sent[-1].vel_z[0] ** 2))
            pos = out[0, 0:3].copy()
            xs.append(pos)
            t += 0.2
            if np.linalg.norm(pos - target) < 0.02:
                break
        node.close()
        assert np.linalg.norm(pos - target) < 0.02
        vs = np.array(sp)[:, None] * [1.0, 0.0, 0.0]
        assert cruise_of(np.array(xs), vs, np.array([2.0, 5.0, -1.2]), target) == pytest.approx(expect, rel=0.05)
        assert max(sp) <= 1.06 * expect


def _fly_two_items(plan_ahead: bool, same_next: bool = False):
    """A vehicle (perfect tracking) flies to item A then B of the room map; point 2 is the next
    item (or point 1 again, as PX4 sends it before a pause). Returns the node and the requests
    at which the answer was a hold after the first plan."""
    from tests.unit.test_planner_node import room_map
    from companion.planning.map_cspace import snapshot_layers

    m = room_map()
    node = PlannerNode(PlanningConfig(plan_ahead=plan_ahead), lambda: snapshot_layers(m), threaded=False)
    items = [np.array([6.0, 3.0, -1.2]), np.array([6.0, 7.0, -1.2])]
    pos, t, k, holds = np.array([2.0, 3.0, -1.2]), 0.0, 0, []
    for n in range(600):
        node.on_estimate(t, pos)
        req = np.full((ROWS, COLS), np.nan)
        req[0, 0:3], req[0, 3:6] = pos, leg_velocity(t, 0.8)
        req[1, 0:3] = items[k]
        req[2, 0:3] = items[k] if (same_next or k == len(items) - 1) else items[k + 1]
        out = node.on_request(t, req)
        if node.counters["plans"] >= 1 and node.state != "following":
            holds.append(n)
        pos = out[0, 0:3].copy()
        t += 0.2
        if np.linalg.norm(pos - items[k]) < 0.25:  # the acceptance radius: the autopilot moves on
            if k == len(items) - 1:
                break
            k += 1
    node.close()
    assert np.linalg.norm(pos - items[-1]) < 0.25
    return node, holds


def test_the_next_leg_is_planned_ahead_and_followed_without_a_hold():
    node, holds = _fly_two_items(plan_ahead=True)
    assert node.counters["preplans"] == 1 and node.counters["preplans_used"] == 1
    assert holds == []
    ev = [e for e in node.events() if e["event"] == "planner_plan"]
    assert len(ev) == 2 and ev[1]["planned_ahead"]
    node, holds = _fly_two_items(plan_ahead=False)  # the old way: hold while the next leg is planned
    assert node.counters["preplans"] == 0 and len(holds) >= 1


def test_nothing_is_planned_ahead_where_the_vehicle_will_pause():
    node, _ = _fly_two_items(plan_ahead=True, same_next=True)
    assert node.counters["preplans"] == 0
