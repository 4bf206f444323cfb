"""The companion's planning side as the application holds it (adapter): the AUTO.MISSION planning
server on the onboard link (:mod:`companion.link.planner_io`) and go-to goals in offboard
(:mod:`companion.link.goto_io`), fed from the application's main thread (the one that owns the
SLAM map); planned paths published on ``companion/path`` (nav_msgs/Path), state in the status
(``planning``: ``mission`` and ``goto``) and plan events in the events.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from companion.link.planner_io import MavlinkPlanner, PlannerNode
from companion.planning.map_cspace import LayerSnapshot
from companion.planning.planning_config import PlanningConfig

log = logging.getLogger(__name__)


class PlanningIO:
    """What the companion application holds: the mission planner on the onboard link and, with a
    Zenoh bus, go-to goals (``companion/link/goto_io.py``); planned paths are published on
    ``companion/path`` (nav_msgs/Path). Feed it the autopilot messages of :attr:`MESSAGES` and
    every pose estimate; read :meth:`status` and :meth:`events` for the recordings."""

    MESSAGES = ("TRAJECTORY_REPRESENTATION_WAYPOINTS", "LOCAL_POSITION_NED", "HEARTBEAT")

    def __init__(self, mission: MavlinkPlanner | None, goto=None, path_publisher=None):
        self.mission = mission
        self.goto = goto
        self.path_publisher = path_publisher

    def on_message(self, msg) -> None:
        if msg.get_type() == "HEARTBEAT":
            if self.goto is not None:
                self.goto.on_heartbeat(msg)
        elif self.mission is not None:
            self.mission.on_message(msg)

    def on_estimate(self, est) -> None:
        """A :class:`companion.estimation.pose_ekf.PoseEstimate` (autopilot clock)."""
        if self.mission is not None:
            self.mission.node.on_estimate(est.t_s, est.position_ned_m)
        if self.goto is not None:
            self.goto.on_estimate(est.t_s, est.position_ned_m, float(est.rpy_rad[2]))

    def status(self) -> dict:
        out = {}
        if self.mission is not None:
            out["mission"] = self.mission.node.status()
        if self.goto is not None:
            out["goto"] = self.goto.status()
        return out

    def events(self) -> list[dict]:
        ev = (self.mission.node.events() if self.mission is not None else []) + (self.goto.events() if self.goto is not None else [])
        if self.path_publisher is not None:
            from floorhop import msgs

            for e in ev:
                if e["event"] == "planner_plan" and "path_ned" in e:
                    try:
                        self.path_publisher.put(msgs.encode_path(float(e["t_s"]), np.asarray(e["path_ned"], float)))
                    except Exception as err:  # noqa: BLE001 - publishing must not stop the companion
                        log.debug("path not published: %s", err)
        return ev

    def close(self) -> None:
        for part in (self.mission, self.goto):
            if part is not None:
                (part.node if hasattr(part, "node") else part).close()


def planner_for_link(cfg: PlanningConfig, link, mlmap, bus=None) -> PlanningIO:
    """The planning side wired to a :class:`companion.link.mavlink_link.MavlinkLink`, a multi-layer
    map (or None: no map, unknown space only) and a :class:`floorhop.bus.Bus` (or None: no go-to
    goals, no published paths)."""
    from companion.planning.map_cspace import snapshot_layers

    def snapshot() -> list[LayerSnapshot]:
        return snapshot_layers(mlmap) if mlmap is not None else []

    def autopilot_usec() -> int | None:
        ts = link.timesync
        return int(round(ts.to_autopilot_s(time.monotonic_ns() * 1e-9) * 1e6)) if ts.valid else None

    mission = MavlinkPlanner(PlannerNode(cfg, snapshot), link.send, autopilot_usec) if cfg.enabled else None
    goto = path_pub = None
    if bus is not None:
        from floorhop import msgs

        path_pub = bus.publisher("companion/path", msgs.PATH)
        if cfg.goto.enabled:
            from companion.link.goto_io import GotoController

            def floors() -> list[float]:
                return sorted(l.elevation_m for l in mlmap.layers) if mlmap is not None and mlmap.layers else [0.0]

            goto = GotoController(cfg, link.send, snapshot, floors)
            bus.subscribe("companion/goto", lambda s: goto.on_request_bytes(s.payload))
    return PlanningIO(mission, goto, path_pub)
