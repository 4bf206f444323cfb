"""The companion's path-planning server over real UDP: a pymavlink peer plays the autopilot's side
of the onboard link as PX4 1.11-1.14 with COM_OBS_AVOID = 1 (a test peer, not a mock of our
code). Its clock runs a known offset ahead of ours; it answers TIMESYNC, sends the 5 x 11
TRAJECTORY_REPRESENTATION_WAYPOINTS block at 5 Hz (point 0 its desired setpoint, running along
the straight leg through a wall; point 1 the mission item) and flies point 0 of each answer with a
first-order lag, reporting where it is with LOCAL_POSITION_NED (no laser here, so the companion
has no pose of its own and plans from the autopilot's). The companion's map holds a wall with a door (written into its SLAM layer before
the start, as SLAM would have mapped it).

THEN every request is answered, from sysid 1 / compid 191, stamped in the peer's clock; the vehicle
reaches the item through the door, never closer to the wall than the clearance; the companion's
status and events report the plan."""

from __future__ import annotations

import json
import math
import os
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as M  # noqa: E402

from companion.app import CompanionNode  # noqa: E402
from companion.config import CompanionConfig  # noqa: E402
from companion.link.planner_io import waypoints_from_message, waypoints_message  # noqa: E402
from companion.planning.map_cspace import build_cspace, snapshot_layers  # noqa: E402
from tests.support.mavlink_peer import AutopilotPeer, companion_running  # noqa: E402

OFFSET_S = 777.25
RES = 0.05


def draw_wall_with_door(grid) -> None:
    """A room of 12 x 8 m, known free inside; a wall across north = 5 m except a door at east 5.5..7.5 m."""
    grid.ensure_contains(np.array([0.0, 0.0]), np.array([12.0, 8.0]))
    lo, (ox, oy) = grid.log_odds, grid.origin_xy_m
    c = lambda x: int(round((x - ox) / RES))  # noqa: E731
    r = lambda y: int(round((y - oy) / RES))  # noqa: E731
    lo[r(0):r(8), c(0):c(12)] = -2.0
    lo[r(0):r(8), [c(0), c(12) - 1]] = 3.0  # the room's walls
    lo[[r(0), r(8) - 1], c(0):c(12)] = 3.0
    lo[r(0):r(5.5), c(5)] = 3.0
    lo[r(7.5):r(8), c(5)] = 3.0


@pytest.fixture()
def peer():
    with AutopilotPeer(OFFSET_S) as p:
        yield p


def test_planner_answers_over_udp_lead_the_vehicle_through_the_door(peer, tmp_path):
    cfg = CompanionConfig()
    cfg.mavlink.url = peer.url
    cfg.mavlink.timesync_hz = 20.0
    cfg.planning.server.trajectory.max_speed_m_s = 2.0  # a shorter test
    cfg.planning.server.trajectory.max_accel_m_s2 = 2.0
    node = CompanionNode(cfg, out=tmp_path, use_zenoh=False)
    draw_wall_with_door(node.slam.map.layers[0].grid)
    cs = build_cspace(snapshot_layers(node.slam.map))
    send = peer.send
    start, target = np.array([2.0, 2.0, -1.2]), np.array([9.0, 2.0, -1.2])
    pos = start.copy()
    visited = [pos.copy()]
    requests = 0
    with peer.answering(collect=["TRAJECTORY_REPRESENTATION_WAYPOINTS"]), companion_running(node, 60.0):
        got = peer.received_at("TRAJECTORY_REPRESENTATION_WAYPOINTS")  # (t_rx in the peer's clock, answer)
        t_end = time.monotonic() + 60.0
        while not peer.heartbeats or peer.timesync_answered < 5:  # the peer writes once it has heard us; clocks mapped
            assert time.monotonic() < t_end, "no HEARTBEAT/TIMESYNC from the companion"
            time.sleep(0.01)
        sent_at = time.monotonic()
        while np.linalg.norm(pos - target) > 0.05 and time.monotonic() < t_end:
            tp = peer.now_s()
            send(M.MAVLink_attitude_message(int(tp * 1e3) & 0xFFFFFFFF, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0))
            send(M.MAVLink_highres_imu_message(int(tp * 1e6), 0.0, 0.0, -9.80665, 0.0, 0.0, 0.0, math.nan, math.nan,
                                               math.nan, math.nan, math.nan, math.nan, math.nan, 0x3F, 0))
            send(M.MAVLink_local_position_ned_message(int(tp * 1e3) & 0xFFFFFFFF, *pos, 0.0, 0.0, 0.0))
            desired = pos + np.clip(target - pos, -0.5, 0.5)  # PX4's leg setpoint: the straight line
            block = np.full((5, 11), np.nan)
            block[0, 0:3], block[0, 3:6], block[0, 9] = desired, 0.0, 0.0
            block[1, 0:3], block[1, 9] = target, 0.0
            n_before = len(got)
            send(waypoints_message(block, int(tp * 1e6), [65535, 16, 65535, 65535, 65535]))
            requests += 1
            while len(got) == n_before and time.monotonic() - sent_at < 60.0:
                time.sleep(0.002)
            assert len(got) > n_before, f"request {requests} not answered"
            ans = waypoints_from_message(got[-1][1])
            pos = pos + 0.6 * (ans[0, 0:3] - pos)  # the vehicle follows point 0
            visited.append(pos.copy())
            time.sleep(0.2)  # 5 Hz

    answers = [m for _, m in got]
    assert len(answers) == requests and requests > 10
    assert all(m.get_srcSystem() == 1 and m.get_srcComponent() == M.MAV_COMP_ID_ONBOARD_COMPUTER for m in answers)
    # time_usec in the peer's clock (TIMESYNC), not ours (which is OFFSET_S behind)
    for t_rx, m in got:
        assert abs(m.time_usec * 1e-6 - t_rx) < 0.5
    assert all(m.valid_points == 1 and all(math.isfinite(v) for v in (m.pos_x[0], m.pos_y[0], m.pos_z[0])) for m in answers)
    assert np.linalg.norm(pos - target) <= 0.05
    up = np.array(visited) * [1, 1, -1]
    assert cs.is_free(up).all()  # never closer than radius + margin (0.5 m) to the wall
    crossing = up[np.argmin(np.abs(up[:, 0] - 5.0))]
    assert 5.5 < crossing[1] < 7.5  # through the door
    st = node.planner.status()["mission"]
    assert st["plans"] == 1 and st["failures"] == 0 and st["answers"] == requests
    events = [json.loads(x) for x in (tmp_path / "events.jsonl").read_text().splitlines()]
    plans = [e for e in events if e["event"] == "planner_plan"]
    statuses = [json.loads(x) for x in (tmp_path / "status.jsonl").read_text().splitlines()]
    assert statuses and statuses[-1]["planning"]["mission"]["plans"] == 1
    assert len(plans) == 1 and plans[0]["path_points"] >= 3 and plans[0]["plan_ms"] > 0
