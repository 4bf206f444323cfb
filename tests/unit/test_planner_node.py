"""The planning server's adapter: the companion's map layers become the configuration space, the
requests are answered at once while plans are made in a worker, a map that later shows the path
blocked makes it replan, and the MAVLink side round-trips the block (in-memory transport)."""

import os

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as M  # noqa: E402

from companion.link.planner_io import MavlinkPlanner, PlannerNode, waypoints_from_message, waypoints_message  # noqa: E402
from companion.planning.map_cspace import LayerSnapshot, build_cspace, floor_maps, snapshot_layers  # noqa: E402
from companion.planning.planner_server import COLS, ROWS  # noqa: E402
from companion.planning.planning_config import PlanningConfig  # noqa: E402
from companion.slam.multilayer_map import MultiLayerMap  # noqa: E402

RES = 0.05


def room_map(doors=((7.0, 9.0),), known=True) -> MultiLayerMap:
    """A 20 x 10 m room (outer walls), a wall across north = 10 m with ``doors`` (east ranges);
    every other cell observed free when ``known`` (else unknown)."""
    m = MultiLayerMap(RES)
    g = m.add_layer(0.0).grid
    g.ensure_contains(np.array([0.0, 0.0]), np.array([20.0, 10.0]))
    lo = g.log_odds
    lo[:] = 0.0
    ox, oy = g.origin_xy_m
    c = lambda x: int(round((x - ox) / RES))  # noqa: E731 - column of north x
    r = lambda y: int(round((y - oy) / RES))  # noqa: E731 - row of east y
    if known:
        lo[r(0):r(10), c(0):c(20)] = -2.0
    lo[r(0):r(10), [c(0), c(20) - 1]] = 3.0
    lo[[r(0), r(10) - 1], c(0):c(20)] = 3.0
    wall = np.ones(r(10) - r(0), bool)
    for a, b in doors:
        wall[r(a) - r(0):r(b) - r(0)] = False
    lo[r(0):r(10), c(10)][wall] = 3.0
    return m


def request(desired_ned, target_ned):
    r = np.full((ROWS, COLS), np.nan)
    r[0, 0:3] = desired_ned
    r[0, 3:6] = 0.0
    r[0, 9] = 0.0
    r[1, 0:3] = target_ned
    return r


def fly(node: PlannerNode, start, target, cs, steps=600, dt=0.2, gain=0.6, on_step=None):
    """A vehicle that reports its position and tracks each answer with a lag; the autopilot's
    point 0 runs the straight line to the target (through walls) as PX4's leg setpoint would."""
    pos = np.array(start, float)
    t = 0.0
    visited, answers = [pos.copy()], []
    for k in range(steps):
        node.on_estimate(t, pos)
        desired = pos + np.clip(np.asarray(target) - pos, -0.5, 0.5)
        ans = node.on_request(t, request(desired, target))
        answers.append(ans)
        assert np.all(np.isfinite(ans[0, 0:3]))
        pos = pos + gain * (ans[0, 0:3] - pos)
        visited.append(pos.copy())
        if on_step is not None:
            on_step(k, t, pos)
        t += dt
        if np.linalg.norm(pos - target) < 0.05:
            break
    return pos, np.array(visited), answers


def test_snapshot_becomes_a_configuration_space_with_unknown_space_padded():
    m = room_map(known=False)
    snaps = snapshot_layers(m)
    m.layers[0].grid.log_odds[:] = 9.0  # the snapshot is a copy
    cs = build_cspace(snaps, PlanningConfig().map, cover_xy_m=np.array([[30.0, 5.0]]))
    up = lambda n, e, h=1.2: np.array([[n, e, h]])  # noqa: E731
    assert not cs.is_free(up(10.0, 3.0))[0]  # the wall
    assert not cs.is_free(up(10.3, 3.0))[0]  # within radius + margin of it
    assert cs.is_free(up(10.0, 8.0))[0]  # the door
    assert cs.is_free(up(5.0, 5.0))[0]  # unknown: free by default
    assert cs.is_free(up(31.0, 5.0))[0]  # beyond the map, inside the padding around the goal
    assert not cs.is_free(up(5.0, 5.0, 0.3))[0] and not cs.is_free(up(5.0, 5.0, 2.5))[0]  # flight band 0.5..2.3 m
    strict = PlanningConfig().map.model_copy(deep=True)
    strict.cspace.unknown_is_free = False
    assert not build_cspace(snaps, strict).is_free(up(5.0, 5.0))[0]
    two = floor_maps(snaps + [LayerSnapshot(1, 3.5, snaps[0].log_odds, snaps[0].origin_xy_m, RES, 6.0)])
    assert [f.ceiling_height_m for f in two] == [2.8, 2.8] and two[0].occupancy.shape == two[1].occupancy.shape
    assert floor_maps([], cover_xy_m=np.zeros((1, 2)))[0].occupancy.min() == -1.0
    level = build_cspace(two_snaps := snaps + [LayerSnapshot(1, 3.5, snaps[0].log_odds, snaps[0].origin_xy_m, RES, 6.0)],
                         heights_up_m=(1.0, 1.2))
    assert len(level.floors) == 1 and level.is_free(up(5.0, 5.0, 1.45))[0] and level.is_free(up(5.0, 5.0, 0.75))[0]
    assert not level.is_free(up(5.0, 5.0, 1.55))[0] and not level.is_free(up(5.0, 5.0, 0.65))[0]  # within 0.3 m
    assert len(build_cspace(two_snaps, heights_up_m=(1.2, 4.7)).floors) == 2  # across floors: every band


def test_vehicle_led_through_the_door_not_along_the_straight_leg():
    m = room_map()
    node = PlannerNode(PlanningConfig(), lambda: snapshot_layers(m), threaded=False)
    cs = build_cspace(snapshot_layers(m))
    start, target = np.array([3.0, 3.0, -1.2]), np.array([17.0, 3.0, -1.2])
    pos, visited, answers = fly(node, start, target, cs)
    assert np.linalg.norm(pos - target) < 0.05
    up = visited * [1, 1, -1]
    assert cs.is_free(up).all()  # never closer than radius + margin to the map's walls
    crossing = up[np.argmin(np.abs(up[:, 0] - 10.0))]
    assert 7.0 < crossing[1] < 9.0  # through the door
    assert node.counters["plans"] == 1 and node.counters["failures"] == 0
    assert np.allclose(answers[0][0, 0:3], start)  # planning: hold where the vehicle is
    st = node.status()
    assert st["state"] == "following" and st["plan_ms_last"] > 0 and st["holds"] >= 1
    ev = node.events()
    assert ev[0]["event"] == "planner_plan" and ev[0]["path_points"] >= 3 and node.events() == []


def test_take_off_from_the_ground_below_the_flight_band():
    m = room_map()
    node = PlannerNode(PlanningConfig(), lambda: snapshot_layers(m), threaded=False)
    pos, visited, _ = fly(node, [3.0, 3.0, -0.05], [3.0, 3.0, -1.2], None)
    assert np.linalg.norm(pos - [3.0, 3.0, -1.2]) < 0.05
    assert np.abs(visited[:, :2] - [3.0, 3.0]).max() < 0.05  # straight up


def test_threaded_answers_flow_while_the_worker_plans():
    m = room_map()
    node = PlannerNode(PlanningConfig(), lambda: snapshot_layers(m), threaded=True)
    try:
        start, target = np.array([3.0, 3.0, -1.2]), np.array([17.0, 3.0, -1.2])
        node.on_estimate(0.0, start)
        first = node.on_request(0.0, request(start, target))
        assert np.allclose(first[0, 0:3], start) and np.allclose(first[0, 3:6], 0.0)
        assert node.wait_idle(30.0)
        node.on_estimate(0.2, start)
        nxt = node.on_request(0.2, request(start, target))
        assert node.state == "following" and node.counters["plans"] == 1
        plan = node.server.plan
        ahead = plan.traj.sample(node.cfg.server.lookahead_s)[0] * [1, 1, -1]  # installed now: tau 0
        assert np.allclose(nxt[0, 0:3], ahead) and np.isfinite(nxt[0, 6:9]).all()  # along the trajectory
        assert np.allclose(plan.path_ned[0], start) and np.allclose(plan.path_ned[-1], target)
    finally:
        node.close()


def test_path_blocked_in_a_newer_map_replans_through_the_other_door():
    m = room_map(doors=((1.5, 3.5), (7.0, 9.0)))
    node = PlannerNode(PlanningConfig(), lambda: snapshot_layers(m), threaded=False)
    start, target = np.array([3.0, 2.5, -1.2]), np.array([17.0, 2.5, -1.2])
    closed = {}

    def close_south_door(k, t, pos):
        if "t" not in closed and pos[0] > 5.0:  # on the way to the south door: it turns out to be shut
            g = m.layers[0].grid
            r0 = int(round((1.5 - g.origin_xy_m[1]) / RES))
            r1 = int(round((3.5 - g.origin_xy_m[1]) / RES))
            g.log_odds[r0:r1, int(round((10.0 - g.origin_xy_m[0]) / RES))] = 3.0
            closed["t"] = t

    pos, visited, _ = fly(node, start, target, None, steps=900, on_step=close_south_door)
    assert "t" in closed and np.linalg.norm(pos - target) < 0.05
    cs_final = build_cspace(snapshot_layers(m))
    up = visited * [1, 1, -1]
    assert cs_final.is_free(up[up[:, 0] > 8.0]).all()
    crossing = up[np.argmin(np.abs(up[:, 0] - 10.0))]
    assert 7.0 < crossing[1] < 9.0  # went round by the north door
    assert node.counters["replans"] == 1 and node.counters["plans"] == 2


def test_no_path_holds_and_retries_with_a_newer_map():
    m = room_map(doors=())
    cfg = PlanningConfig(retry_s=1.0)
    node = PlannerNode(cfg, lambda: snapshot_layers(m), threaded=False)
    start, target = np.array([3.0, 3.0, -1.2]), np.array([17.0, 3.0, -1.2])
    for k in range(5):  # 1 s at 5 Hz: one plan, failed, held
        node.on_estimate(0.2 * k, start)
        ans = node.on_request(0.2 * k, request(start + [0.3 * k, 0, 0], target))
        assert np.allclose(ans[0, 0:3], start) and np.allclose(ans[0, 3:6], 0.0)
    assert node.counters["failures"] == 1 and node.state == "failed"
    g = m.layers[0].grid
    g.log_odds[int(round((7.0 - g.origin_xy_m[1]) / RES)):int(round((9.0 - g.origin_xy_m[1]) / RES)),
               int(round((10.0 - g.origin_xy_m[0]) / RES))] = -2.0  # a door after all
    pos, _, _ = fly(node, start, target, None)
    assert np.linalg.norm(pos - target) < 0.05 and node.counters["plans"] == 2


def test_mavlink_side_round_trips_the_block_and_stamps_in_the_autopilot_clock():
    m = room_map()
    sent = []
    mp = MavlinkPlanner(PlannerNode(PlanningConfig(), lambda: snapshot_layers(m), threaded=False), sent.append,
                        autopilot_usec=lambda: 123_456_789)
    enc = M.MAVLink(None, srcSystem=1, srcComponent=1)
    dec = M.MAVLink(None)
    block = request([3.0, 3.0, -1.2], [5.0, 3.0, -1.2])
    wire = waypoints_message(block, 5_000_000, [65535, 16, 16, 65535, 65535]).pack(enc)
    msg = dec.parse_char(wire)
    back = waypoints_from_message(msg)
    assert np.array_equal(np.isnan(back), np.isnan(block)) and np.allclose(back[np.isfinite(block)], block[np.isfinite(block)])
    assert msg.valid_points == 2
    mp.on_message(msg)
    assert len(sent) == 1 and sent[0].time_usec == 123_456_789 and sent[0].valid_points == 1
    ans = waypoints_from_message(sent[0])
    assert np.allclose(ans[0, 0:3], [3.0, 3.0, -1.2])  # planning done inline, installed with the next request
    msg2 = dec.parse_char(waypoints_message(block, 5_200_000).pack(enc))
    mp.on_message(msg2)
    assert mp.node.state == "following" and len(sent) == 2
    with pytest.raises(ValueError):
        waypoints_message(np.zeros((4, 11)), 0)


def test_no_map_means_hold_unless_told_to_plan_in_unknown_space():
    start, target = np.array([3.0, 3.0, -1.2]), np.array([6.0, 3.0, -1.2])
    node = PlannerNode(PlanningConfig(), list, threaded=False)  # SLAM off: no layer at all
    for k in range(3):
        node.on_estimate(0.2 * k, start)
        ans = node.on_request(0.2 * k, request(start, target))
        assert np.allclose(ans[0, 0:3], start) and np.allclose(ans[0, 3:6], 0.0)
    assert node.counters["failures"] == 1 and node.counters["errors"] == 1
    node = PlannerNode(PlanningConfig(require_map=False), list, threaded=False)
    pos, _, _ = fly(node, start, target, None)
    assert np.linalg.norm(pos - target) < 0.05  # straight through unknown space


def test_a_cross_floor_request_flies_up_where_the_vehicle_learnt_a_passage():
    from companion.slam.passage_map import MirrorSegments, passage_map_of

    m = room_map()
    g1 = m.add_layer(3.5).grid  # floor 1: the same room
    g1.ensure_contains(np.array([0.0, 0.0]), np.array([20.0, 10.0]))
    g1.log_odds[:] = m.layers[0].grid.log_odds
    start, target = np.array([3.0, 3.0, -1.2]), np.array([3.0, 3.0, -4.7])
    node = PlannerNode(PlanningConfig(budget_s=30.0), lambda: snapshot_layers(m), threaded=False)
    for k in range(2):  # planned inline, installed with the next request
        node.on_estimate(0.1 * k, start)
        node.on_request(0.1 * k, request(start, target))
    assert node.state == "failed"  # no passage learnt yet: floor 1 cannot be reached

    hook = type("Slam", (), {"map": m, "localise_only": False})()
    passages = passage_map_of(hook)
    none = MirrorSegments(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, bool))
    for z in np.arange(1.2, 4.71, 0.05):  # the vehicle climbed at (15, 5) (e.g. a stairwell beyond the door)
        passages.update(none, np.array([15.0, 5.0, 0.0]), float(z), [(l.id, l.elevation_m) for l in m.layers])
    for k in range(1, 15):  # retried after retry_s with the newer map
        node.on_estimate(0.2 * k, start)
        node.on_request(0.2 * k, request(start, target))
        if node.server.plan is not None:
            break
    assert node.state == "following" and node.counters["failures"] == 1
    up = node.server.plan.path_ned * [1, 1, -1]
    pts = np.concatenate([a + (b - a) * np.linspace(0, 1, 50)[:, None] for a, b in zip(up[:-1], up[1:])])
    between = pts[(pts[:, 2] > 2.4) & (pts[:, 2] < 3.9)]  # between floor 0's band and floor 1's
    assert len(between) and np.hypot(*(between[:, :2] - [15.0, 5.0]).T).max() <= 0.1 + 0.05  # up where it climbed
    crossing = pts[np.argmin(np.abs(pts[:, 0] - 10.0))]
    assert 7.0 < crossing[1] < 9.0  # through the door to get there
