"""Configuration of the companion's path planning (``planning`` section of the companion's
configuration): the map's configuration space, the planning server, its scheduling, and offboard
go-to goals. Used by ``companion/link/planner_io.py`` and ``companion/link/goto_io.py``."""

from __future__ import annotations

from companion.planning.map_cspace import MapPlanningConfig
from companion.planning.planner_server import PlannerServerConfig
from companion.planning.rrt_star import RrtStarConfig
from floorhop.config import Section, param


class GotoConfig(Section):
    """Go-to goals in offboard (request on Zenoh ``floorhop/<vehicle>/companion/goto``)."""

    enabled: bool = param(True, "accept go-to goals on companion/goto")
    rate_hz: float = param(20.0, "SET_POSITION_TARGET_LOCAL_NED rate while a goal is active", "Hz", ge=2.0, le=100.0)
    switch_to_offboard: bool = param(False, "request OFFBOARD (MAV_CMD_DO_SET_MODE) after streaming for offboard_after_s; off: the user switches")
    offboard_after_s: float = param(1.0, "stream this long before asking for OFFBOARD (PX4: >= 2 Hz before the switch)", "s", ge=0.5, le=10.0)
    arrive_m: float = param(0.2, "a goal this close (and the trajectory finished) is reached", "m", ge=0.02, le=5.0)
    default_height_m: float = param(1.2, "height above the floor of a goal given with a floor and no height", "m", ge=0.3, le=10.0)


class PlanningConfig(Section):
    """Path planning on the companion's map: AUTO.MISSION planner answers and go-to goals."""

    enabled: bool = param(True, "answer the autopilot's TRAJECTORY_REPRESENTATION_WAYPOINTS requests (COM_OBS_AVOID = 1)")
    budget_s: float = param(0.5, "wall-clock budget of one RRT* query (the worker thread; the answers keep flowing)", "s", ge=0.01, le=30.0)
    check_period_s: float = param(1.0, "check the rest of the followed path against the newest map this often (autopilot clock)", "s", ge=0.05, le=60.0)
    retry_s: float = param(1.0, "after a failed plan, try again (newer map) after this long (autopilot clock)", "s", ge=0.05, le=60.0)
    require_map: bool = param(True, "refuse to plan (answer a hold) while the map has no observed cell (SLAM off, or nothing seen yet); off: plan straight through unknown space")
    estimate_max_age_s: float = param(0.5, "an own pose estimate older than this is not used (point 0 of the request instead)", "s", ge=0.01, le=10.0)
    seed: int = param(0, "seed of the planner's random samples", "", ge=0)
    plan_ahead: bool = param(True, "plan the leg after the current item (point 1 -> point 2) while flying to it, followed at once when the autopilot moves on (no hold while planning)")
    plan_ahead_join_m: float = param(0.6, "a leg planned ahead is followed only when the vehicle is this close to its start (the item) as the autopilot moves on", "m", ge=0.05, le=5.0)
    map: MapPlanningConfig = MapPlanningConfig()
    server: PlannerServerConfig = PlannerServerConfig(rrt=RrtStarConfig(stop_after_solution=150))  # a few hundred ms: then answers
    goto: GotoConfig = GotoConfig()
