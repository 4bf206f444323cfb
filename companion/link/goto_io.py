"""Go-to goals in offboard (adapter): a goal from a ground tool over Zenoh, a path planned through
the companion's map, SET_POSITION_TARGET_LOCAL_NED streamed along it (DESIGN.md "MAVLink":
SET_POSITION_TARGET_LOCAL_NED in offboard; "Zenoh": keys under ``floorhop/<vehicle>/``).

Request: JSON on ``floorhop/<vehicle>/companion/goto`` (:mod:`companion.planning.goto`; the CLI
``floorhop goto N E [--floor K | --up U]`` publishes it). The goal becomes the same planning
problem as a mission item (:class:`companion.link.planner_io.PlannerNode`, its own worker thread):
a request block with the vehicle as point 0 and the goal as point 1 is answered at
``goto.rate_hz`` (autopilot clock, on every pose estimate that is due) and point 0 of the answer
(position, velocity, acceleration, yaw) is sent as SET_POSITION_TARGET_LOCAL_NED in
MAV_FRAME_LOCAL_NED (``time_boot_ms`` in the autopilot's clock, the estimate's). While the plan
is being made the setpoint holds where the vehicle was; once the goal is reached it holds there,
and the stream goes on until the goal is cancelled or replaced.

The mode switch (PX4 offboard rules: a setpoint stream of at least 2 Hz before the switch, loss
for COM_OF_LOSS_T triggers the failsafe):

- default (``goto.switch_to_offboard = false``): the companion streams, the user switches to
  OFFBOARD while the stream runs (QGroundControl's mode menu, or MAV_CMD_DO_SET_MODE from any
  ground station; not MAVSDK's offboard plugin, which streams setpoints of its own), and back
  out of it when done;
- ``goto.switch_to_offboard = true``: after ``offboard_after_s`` of streaming the companion sends
  MAV_CMD_DO_SET_MODE (custom main mode OFFBOARD) itself, again every second until the
  autopilot's HEARTBEAT shows OFFBOARD (at most 5 tries; the vehicle must be armed and flying).
  Once OFFBOARD was seen for a goal it is never asked for again for that goal: a later switch
  out of it (land, hold from the ground station) is the user's and stays.

A cancel stops the stream: in OFFBOARD the autopilot's offboard-loss failsafe then takes over
(hold, as configured), so switch out of OFFBOARD first. No goal is accepted before the companion
has a pose estimate.
"""

from __future__ import annotations

import json
import logging
import math
import queue
from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import common as M

from companion.link.planner_io import PlannerNode
from companion.planning.goto import GotoGoal, goto_request, parse_goto
from companion.planning.planning_config import PlanningConfig

log = logging.getLogger(__name__)

PX4_MAIN_OFFBOARD = 6
MASK_VEL, MASK_ACC, MASK_YAW, MASK_YAW_RATE = 8 | 16 | 32, 64 | 128 | 256, 1024, 2048


def setpoint_message(t_s: float, row: np.ndarray, target=(1, 1)) -> M.MAVLink_set_position_target_local_ned_message:
    """Point 0 of an answer block (x y z vx vy vz ax ay az yaw ..., NED) as a LOCAL_NED setpoint;
    NaN velocity, acceleration or yaw are masked out (POSITION_TARGET_TYPEMASK: set = ignore)."""
    r = np.asarray(row, float)
    if not np.all(np.isfinite(r[0:3])):
        raise ValueError("setpoint_message: the position must be finite")
    mask = MASK_YAW_RATE
    vel, acc, yaw = r[3:6], r[6:9], float(r[9])
    if not np.all(np.isfinite(vel)):
        mask |= MASK_VEL
        vel = np.zeros(3)
    if not np.all(np.isfinite(acc)):
        mask |= MASK_ACC
        acc = np.zeros(3)
    if not math.isfinite(yaw):
        mask |= MASK_YAW
        yaw = 0.0
    return M.MAVLink_set_position_target_local_ned_message(
        int(round(t_s * 1e3)) & 0xFFFFFFFF, target[0], target[1], M.MAV_FRAME_LOCAL_NED, mask,
        *(float(v) for v in r[0:3]), *(float(v) for v in vel), *(float(v) for v in acc), yaw, 0.0)


def offboard_command(target=(1, 1), confirmation: int = 0) -> M.MAVLink_command_long_message:
    """MAV_CMD_DO_SET_MODE to PX4's OFFBOARD (base mode: custom mode enabled)."""
    return M.MAVLink_command_long_message(target[0], target[1], M.MAV_CMD_DO_SET_MODE, confirmation,
                                          float(M.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED), float(PX4_MAIN_OFFBOARD), 0, 0, 0, 0, 0)


class GotoController:
    """Goals in (any thread: :meth:`on_request_bytes`), setpoints out (``send``) on each due pose
    estimate (:meth:`on_estimate`, the thread that owns the map). ``floor_elevations()``: the
    elevation of each floor number; ``snapshot()``: the map layers (see ``PlannerNode``)."""

    def __init__(self, cfg: PlanningConfig, send: Callable[[object], None], snapshot: Callable[[], list],
                 floor_elevations: Callable[[], list[float]], threaded: bool = True):
        self.cfg = cfg
        self.send = send
        self.floor_elevations = floor_elevations
        self.node = PlannerNode(cfg, snapshot, threaded=threaded)
        self._inbox: queue.SimpleQueue = queue.SimpleQueue()
        self.goal: GotoGoal | None = None
        self.state = "idle"
        self.autopilot_mode: int | None = None  # PX4 main mode from the autopilot's HEARTBEAT
        self._t_last_s = -math.inf
        self._stream_since_s: float | None = None
        self._mode_tries = 0
        self._offboard_seen = False  # in OFFBOARD once for this goal: a later mode change is the user's
        self._t_mode_s = -math.inf
        self.counters = {"requests": 0, "rejected": 0, "setpoints": 0, "reached": 0, "mode_requests": 0}
        self._events: list[dict] = []

    # -------------------------------------------------------------------------- inputs
    def on_request_bytes(self, payload: bytes) -> None:
        """A raw request (Zenoh thread): queued, parsed on the next estimate."""
        self._inbox.put(bytes(payload))

    def on_heartbeat(self, msg) -> None:
        if msg.get_srcComponent() == 1:
            self.autopilot_mode = (int(msg.custom_mode) >> 16) & 0xFF
            if self.in_offboard and self.goal is not None:
                self._offboard_seen = True

    @property
    def in_offboard(self) -> bool:
        return self.autopilot_mode == PX4_MAIN_OFFBOARD

    def on_estimate(self, t_s: float, position_ned: np.ndarray, yaw_rad: float) -> None:
        pos = np.asarray(position_ned, float)
        self.node.on_estimate(t_s, pos)
        self._take_requests(t_s)
        if self.goal is None or t_s - self._t_last_s < 1.0 / self.cfg.goto.rate_hz - 1e-6:
            return
        self._t_last_s = t_s
        ans = self.node.on_request(t_s, goto_request(pos, self.goal, yaw_rad))
        if not np.all(np.isfinite(ans[0, 0:3])):
            return
        self.send(setpoint_message(t_s, ans[0]))
        self.counters["setpoints"] += 1
        if self._stream_since_s is None:
            self._stream_since_s = t_s
        p = self.node.server.plan
        done = p is not None and p.tau_s >= p.traj.duration_s - 1e-9
        if done and np.linalg.norm(pos - self.goal.target_ned) <= self.cfg.goto.arrive_m and self.state != "reached":
            self.state = "reached"
            self.counters["reached"] += 1
            self._events.append({"t_s": t_s, "event": "goto_reached", "id": self.goal.id, "target_ned": self.goal.target_ned})
        elif self.state != "reached":
            self.state = {"following": "flying"}.get(self.node.state, self.node.state)
        self._maybe_switch(t_s)

    def _take_requests(self, t_s: float) -> None:
        while True:
            try:
                raw = self._inbox.get_nowait()
            except queue.Empty:
                return
            self.counters["requests"] += 1
            try:
                goal = parse_goto(json.loads(raw), self.floor_elevations(), self.cfg.goto.default_height_m)
            except (ValueError, UnicodeDecodeError) as e:  # json.JSONDecodeError is a ValueError
                self.counters["rejected"] += 1
                log.warning("goto request refused: %s", e)
                self._events.append({"t_s": t_s, "event": "goto_rejected", "reason": str(e)})
                continue
            if goal is None:
                log.info("goto cancelled: setpoint stream stopped")
                self._events.append({"t_s": t_s, "event": "goto_cancelled", "id": self.goal.id if self.goal else ""})
                self.goal, self.state, self._stream_since_s, self._mode_tries, self._offboard_seen = None, "cancelled", None, 0, False
                continue
            log.info("goto %s: %s", goal.id or "-", np.round(goal.target_ned, 2).tolist())
            self._events.append({"t_s": t_s, "event": "goto", "id": goal.id, "target_ned": goal.target_ned})
            self.goal, self.state = goal, "planning"
            self._mode_tries, self._offboard_seen = 0, self.in_offboard

    def _maybe_switch(self, t_s: float) -> None:
        g = self.cfg.goto
        if (not g.switch_to_offboard or self.in_offboard or self._offboard_seen or self._stream_since_s is None
                or t_s - self._stream_since_s < g.offboard_after_s or self._mode_tries >= 5 or t_s - self._t_mode_s < 1.0):
            return
        self._mode_tries += 1
        self._t_mode_s = t_s
        self.counters["mode_requests"] += 1
        self.send(offboard_command(confirmation=self._mode_tries - 1))
        self._events.append({"t_s": t_s, "event": "goto_offboard_requested", "try": self._mode_tries})

    # -------------------------------------------------------------------------- outputs
    def status(self) -> dict:
        return {"state": self.state, "goal_ned": None if self.goal is None else self.goal.target_ned,
                "in_offboard": self.in_offboard, **self.counters, "planner": self.node.status()}

    def events(self) -> list[dict]:
        ev, self._events = self._events, []
        return ev + self.node.events()

    def close(self) -> None:
        self.node.close()
