"""Go-to goals in offboard: the request format, the setpoint stream along the planned path (in
memory: the sent MAVLink messages are collected, a vehicle follows them), the optional OFFBOARD
switch, cancel, and the CLI's request."""

import argparse
import json
import math
import os

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as M  # noqa: E402

from companion.link.goto_io import GotoController, offboard_command, setpoint_message  # noqa: E402
from companion.planning import goto_cli  # noqa: E402
from companion.planning.goto import parse_goto  # noqa: E402
from companion.planning.map_cspace import build_cspace, snapshot_layers  # noqa: E402
from companion.planning.planning_config import PlanningConfig  # noqa: E402
from floorhop.errors import FloorhopError  # noqa: E402
from tests.unit.test_planner_node import room_map  # noqa: E402


def test_request_format():
    g = parse_goto({"north_m": 1.0, "east_m": 2.0, "up_m": 1.5, "yaw_deg": 90, "id": "a"}, [0.0])
    assert np.allclose(g.target_ned, [1.0, 2.0, -1.5]) and g.yaw_rad == pytest.approx(math.pi / 2) and g.id == "a"
    g = parse_goto({"north_m": 1.0, "east_m": 2.0, "floor": 1}, [0.0, 3.5], default_height_m=1.2)
    assert np.allclose(g.target_ned, [1.0, 2.0, -4.7]) and math.isnan(g.yaw_rad)
    assert np.allclose(parse_goto({"north_m": 0, "east_m": 0, "floor": 0, "height_m": 2.0}, [0.0]).target_ned, [0, 0, -2.0])
    assert parse_goto({"cancel": True}, [0.0]) is None
    for bad, why in [({"north_m": 1.0, "east_m": 2.0}, "exactly one"), ({"north_m": 1.0, "up_m": 1.0}, "east_m"),
                     ({"north_m": 1.0, "east_m": 2.0, "floor": 2}, "not mapped"),
                     ({"north_m": "x", "east_m": 2.0, "up_m": 1.0}, "finite number"),
                     ({"north_m": 1.0, "east_m": 2.0, "up_m": 1.0, "speed": 3}, "unknown field"),
                     ({"north_m": 1.0, "east_m": 2.0, "up_m": 1.0, "height_m": 1.0}, "height_m"), ([1, 2], "JSON object")]:
        with pytest.raises(ValueError, match=why):
            parse_goto(bad, [0.0, 3.5])


def test_setpoint_message_masks_what_is_not_given():
    row = np.full(11, np.nan)
    row[0:3] = [1.0, 2.0, -1.2]
    m = setpoint_message(12.345, row)
    assert m.coordinate_frame == M.MAV_FRAME_LOCAL_NED and m.time_boot_ms == 12345
    assert m.type_mask == 8 | 16 | 32 | 64 | 128 | 256 | 1024 | 2048 and (m.x, m.y, m.z) == pytest.approx((1.0, 2.0, -1.2))
    row[3:10] = [0.1, 0.2, 0.0, 0.0, 0.0, 0.0, 0.5]
    assert setpoint_message(1.0, row).type_mask == 2048
    with pytest.raises(ValueError):
        setpoint_message(1.0, np.full(11, np.nan))
    c = offboard_command()
    assert c.command == M.MAV_CMD_DO_SET_MODE and c.param1 == M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED and c.param2 == 6


class Heartbeat:
    def __init__(self, main_mode):
        self.custom_mode = main_mode << 16

    def get_srcComponent(self):
        return 1


def run_goto(ctrl, sent, start, goal_req, seconds, dt=0.025, gain=0.15, heartbeat_after=None):
    """40 Hz pose estimates of a vehicle that tracks the newest position setpoint with a lag."""
    ctrl.on_request_bytes(json.dumps(goal_req).encode())
    pos, sp = np.array(start, float), None
    track = [pos.copy()]
    for k in range(int(seconds / dt)):
        t = k * dt
        ctrl.on_estimate(t, pos, 0.0)
        sps = [m for m in sent if m.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
        if sps:
            sp = np.array([sps[-1].x, sps[-1].y, sps[-1].z])
            pos = pos + gain * (sp - pos)
        if heartbeat_after is not None and any(m.get_type() == "COMMAND_LONG" for m in sent):
            if t >= heartbeat_after:
                ctrl.on_heartbeat(Heartbeat(6))
        track.append(pos.copy())
        if ctrl.state == "reached":
            break
    return pos, np.array(track)


def test_goal_is_flown_through_the_door_with_a_steady_setpoint_stream():
    m = room_map()
    sent = []
    ctrl = GotoController(PlanningConfig(), sent.append, lambda: snapshot_layers(m), lambda: [0.0], threaded=False)
    start, goal = [3.0, 3.0, -1.2], {"north_m": 17.0, "east_m": 3.0, "floor": 0, "id": "g1"}
    pos, track = run_goto(ctrl, sent, start, goal, 80.0)
    assert ctrl.state == "reached" and np.linalg.norm(pos - [17.0, 3.0, -1.2]) <= 0.2
    cs = build_cspace(snapshot_layers(m))
    up = track * [1, 1, -1]
    assert cs.is_free(up).all()
    assert 7.0 < up[np.argmin(np.abs(up[:, 0] - 10.0)), 1] < 9.0  # through the door
    sps = [x for x in sent if x.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    t = np.array([x.time_boot_ms for x in sps]) * 1e-3
    assert np.diff(t).max() <= 0.05 + 1e-9 and len(sps) == pytest.approx((t[-1] - t[0]) * 20 + 1, abs=2)  # 20 Hz
    assert all(x.coordinate_frame == M.MAV_FRAME_LOCAL_NED for x in sps)
    assert not any(x.get_type() == "COMMAND_LONG" for x in sent)  # default: the user switches mode
    ev = [e["event"] for e in ctrl.events()]
    assert ev[0] == "goto" and "planner_plan" in ev and "goto_reached" in ev
    st = ctrl.status()
    assert st["reached"] == 1 and st["setpoints"] == len(sps) and st["planner"]["plans"] == 1
    n = len(sps)  # reached: still streaming (holding at the goal) until cancelled
    for k in range(40):
        ctrl.on_estimate(80.0 + 0.025 * k, pos, 0.0)
    assert len([x for x in sent if x.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]) > n
    ctrl.on_request_bytes(b'{"cancel": true}')
    ctrl.on_estimate(82.0, pos, 0.0)
    n = len(sent)
    for k in range(40):
        ctrl.on_estimate(82.0 + 0.025 * k, pos, 0.0)
    assert len(sent) == n and ctrl.state == "cancelled"


def test_offboard_switch_requested_after_streaming_until_the_autopilot_is_in_offboard():
    m = room_map()
    sent = []
    cfg = PlanningConfig()
    cfg.goto.switch_to_offboard = True
    ctrl = GotoController(cfg, sent.append, lambda: snapshot_layers(m), lambda: [0.0], threaded=False)
    run_goto(ctrl, sent, [3.0, 3.0, -1.2], {"north_m": 5.0, "east_m": 3.0, "up_m": 1.2}, 5.0, heartbeat_after=2.5)
    cmds = [i for i, x in enumerate(sent) if x.get_type() == "COMMAND_LONG"]
    sps = [i for i, x in enumerate(sent) if x.get_type() == "SET_POSITION_TARGET_LOCAL_NED"]
    assert len(cmds) == 2 and ctrl.in_offboard  # at 1 s and 2 s of streaming; then the heartbeat said OFFBOARD
    first_sp_t = sent[sps[0]].time_boot_ms * 1e-3
    assert sum(1 for i in sps if i < cmds[0]) >= 20 and first_sp_t < 0.1  # >= 2 Hz (here 20 Hz) for 1 s before
    ctrl.on_heartbeat(Heartbeat(4))  # the user lands (AUTO): not taken back into OFFBOARD
    for k in range(200):
        ctrl.on_estimate(5.0 + 0.025 * k, np.array([5.0, 3.0, -1.2]), 0.0)
    assert len([x for x in sent if x.get_type() == "COMMAND_LONG"]) == 2


def test_bad_requests_are_refused_and_reported():
    sent = []
    ctrl = GotoController(PlanningConfig(), sent.append, list, lambda: [0.0], threaded=False)
    ctrl.on_request_bytes(b"not json")
    ctrl.on_request_bytes(b'{"north_m": 1, "east_m": 1, "floor": 3}')
    ctrl.on_estimate(0.0, np.zeros(3), 0.0)
    assert ctrl.counters["rejected"] == 2 and sent == [] and ctrl.goal is None
    assert [e["event"] for e in ctrl.events()] == ["goto_rejected", "goto_rejected"]


def test_cli_request():
    p = argparse.ArgumentParser()
    goto_cli.add_arguments(p)
    assert goto_cli.request_of(p.parse_args(["4", "-2.5", "--floor", "1", "--height", "1.0", "--id", "x"])) == \
        {"north_m": 4.0, "east_m": -2.5, "floor": 1, "height_m": 1.0, "id": "x"}
    assert goto_cli.request_of(p.parse_args(["1", "2", "--up", "1.5", "--yaw", "90"])) == \
        {"north_m": 1.0, "east_m": 2.0, "up_m": 1.5, "yaw_deg": 90.0}
    assert goto_cli.request_of(p.parse_args(["1", "2"]))["floor"] == 0
    assert goto_cli.request_of(p.parse_args(["--cancel"])) == {"cancel": True}
    with pytest.raises(FloorhopError):
        goto_cli.request_of(p.parse_args(["1"]))
    with pytest.raises(FloorhopError):
        goto_cli.request_of(p.parse_args(["1", "2", "--up", "1", "--height", "1"]))
