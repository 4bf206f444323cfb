"""Flight scenarios (pure): what to fly, where, under which conditions, and what must hold after.

A scenario names a building, a start pose (north/east/floor/yaw), simulator overrides (wind,
pushes, aerodynamic effects: ``floorhop sim --set`` keys), companion overrides (e.g. online loop
closure: ``floorhop companion --set`` keys), the mission (inline waypoints, or a
``.plan`` file), the mode of flight (``mission``: uploaded and flown by the autopilot in
AUTO.MISSION; ``offboard``: the same route flown with offboard position targets) and
expectations checked against the recorded flight. The paper's experiments (Shen, Michael, Kumar,
ICRA 2011, Sect. IV-B to IV-D) ship as ``mission/scenarios/*.yaml`` (format: ``scenario_file.py``).

Frames and units: NED metres from the building origin (on the ground-floor surface); a waypoint's
height is given either as ``down_m`` (NED z), ``alt_m`` (above home) or ``height_m`` above the floor
surface of ``floor`` (default the start floor). Home is the start position on its floor surface
(a real autopilot's home is where it armed, the centre of mass about 0.1 m higher, so altitudes
above home fly that much higher; ``local_ned`` missions are exact).

This module is the model (and its conversions to a NED route and to a mission plan); the YAML
format and its loader are in :mod:`mission.scenario_file`, the geometric check of a scenario
against its building in :mod:`mission.scenario_check`, and the evaluation of the expectations
against a recorded flight in :mod:`mission.evaluation`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from autopilot_sim.firmware.mission import GeoOrigin
from floorhop.errors import ConfigError
from mission.plan import (DO_CHANGE_SPEED, FRAME_GLOBAL, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT,
                          FRAME_GLOBAL_RELATIVE_ALT_INT, FRAME_LOCAL_NED, FRAME_MISSION, NAV_LAND, NAV_LOITER_TIME,
                          NAV_RETURN_TO_LAUNCH, NAV_TAKEOFF, NAV_WAYPOINT, MissionPlan, PlanItem)

NAN = float("nan")
FLIGHT_MODES = ("mission", "offboard")
FRAMES = ("local_ned", "relative_alt")
ENDS = ("land", "hold", "rtl")
PLANNERS = ("autopilot", "companion")  # who plans the path between mission items (COM_OBS_AVOID 0 / 1)


@dataclass(frozen=True)
class StartPose:
    """Where the vehicle stands at the start: plan position (m), floor index, heading (deg)."""

    north_m: float
    east_m: float
    floor: int = 0
    yaw_deg: float = 0.0


@dataclass(frozen=True)
class Waypoint:
    """One inline waypoint: plan position (m) and exactly one of ``height_m`` (above the surface of
    ``floor``; None = the start floor), ``down_m`` (NED z) or ``alt_m`` (above home); ``hold_s``
    (s), ``yaw_deg`` (NaN: face along the leg), ``acceptance_m`` (None: the mission's).
    ``line`` is where it was written (for messages)."""

    north_m: float
    east_m: float
    height_m: float | None = None
    floor: int | None = None
    down_m: float | None = None
    alt_m: float | None = None
    hold_s: float = 0.0
    yaw_deg: float = NAN
    acceptance_m: float | None = None
    line: int = 0


@dataclass(frozen=True)
class MissionSpec:
    """The mission: inline ``waypoints`` or a loaded ``plan`` (from ``plan_path``), the frame inline
    waypoints are uploaded in, cruise speed (m/s, None: the autopilot's), default acceptance radius
    (m), take-off height above the start floor (m, None: the first waypoint's) and the end."""

    waypoints: tuple[Waypoint, ...] = ()
    plan: MissionPlan | None = None
    plan_path: str = ""
    frame: str = "local_ned"
    speed_m_s: float | None = None
    acceptance_m: float = 0.3
    takeoff_height_m: float | None = None
    end: str = "land"
    line: int = 0


@dataclass(frozen=True)
class Expectations:
    """What must hold after the flight (None / False / empty: not checked). See :func:`evaluate`."""

    max_position_error_m: float | None = None
    max_estimate_error_m: float | None = None
    return_to_start_within_m: float | None = None
    all_items_reached: bool = False
    no_collision: bool = False
    max_duration_s: float | None = None
    min_path_length_m: float | None = None
    floors_visited: tuple[int, ...] = ()
    lines: dict = field(default_factory=dict, compare=False)  # expectation name -> line


@dataclass(frozen=True)
class Scenario:
    name: str
    building: str
    start: StartPose
    mission: MissionSpec
    expect: Expectations = field(default_factory=Expectations)
    flight: str = "mission"
    description: str = ""
    sim: dict = field(default_factory=dict)  # dotted SimConfig key -> value
    companion: dict = field(default_factory=dict)  # dotted CompanionConfig key -> value
    planner: str = "autopilot"  # "companion": COM_OBS_AVOID = 1, the autopilot asks the companion for paths
    source: str = "<scenario>"
    lines: dict = field(default_factory=dict, compare=False)  # top-level key -> line

    def where(self, line: int) -> str:
        return f"{self.source}:{line}" if line else self.source

    def autopilot_params(self) -> dict[str, int | float]:
        """Parameters the ground station sets before the mission starts (``planner: companion`` ->
        COM_OBS_AVOID = 1: in AUTO.MISSION the autopilot flies the companion's
        TRAJECTORY_REPRESENTATION_WAYPOINTS while its heartbeat is present)."""
        return {"COM_OBS_AVOID": 1 if self.planner == "companion" else 0}

    def sim_overrides(self) -> list[str]:
        """``floorhop sim --set`` values: world, start pose, then the scenario's overrides."""
        s = self.start
        out = [f"world={self.building}", f"start.north_m={s.north_m!r}", f"start.east_m={s.east_m!r}",
               f"start.floor={s.floor}", f"start.yaw_deg={s.yaw_deg!r}"]
        out += [f"{k}={override_value(v)}" for k, v in self.sim.items()]
        return out

    def companion_overrides(self) -> list[str]:
        """``floorhop companion --set`` values: the known take-off spot (so the scenario's
        map-frame waypoints mean the same place to the estimate as to the building), then the
        scenario's ``companion:`` overrides."""
        s = self.start
        out = [f"pipeline.start_north_m={s.north_m!r}", f"pipeline.start_east_m={s.east_m!r}",
               f"pipeline.start_yaw_deg={s.yaw_deg!r}"]
        out += [f"{k}={override_value(v)}" for k, v in self.companion.items()]
        return out

    def route(self, building) -> "Route":
        """The route in NED (start, take-off point, waypoints, end) for a compiled ``building``."""
        return route_of(self, building)

    def to_plan(self, building) -> MissionPlan:
        """The mission as the autopilot gets it (a ``.plan`` reference is returned as loaded)."""
        return plan_of(self, building)


# ----------------------------------------------------------------------------------------------
# the route in NED


@dataclass(frozen=True)
class RoutePoint:
    """A point to fly to: NED position (m), hold (s), yaw (deg, NaN free), acceptance radius (m)."""

    ned_m: np.ndarray
    hold_s: float = 0.0
    yaw_deg: float = NAN
    acceptance_m: float = 0.3
    line: int = 0
    label: str = ""
    source: str = ""  # the file ``line`` is in, when not the scenario's own (a .plan)


@dataclass(frozen=True)
class Route:
    """``start_ned_m``: the start on its floor surface; ``takeoff``: the point above it the vehicle
    climbs to; ``waypoints`` in order; ``end`` one of land/hold/rtl; ``speed_m_s`` or None."""

    start_ned_m: np.ndarray
    takeoff: RoutePoint
    waypoints: tuple[RoutePoint, ...]
    end: str = "land"
    speed_m_s: float | None = None

    def polyline_ned_m(self) -> np.ndarray:
        """(K, 3): take-off point, then every waypoint (the path flown between them is straight)."""
        return np.array([self.takeoff.ned_m, *[w.ned_m for w in self.waypoints]], dtype=float)

    def length_m(self) -> float:
        p = self.polyline_ned_m()
        return float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())


def _floor_elevation(building, index: int, where: str) -> float:
    try:
        return float(building.floor(index).elevation_m)
    except KeyError:
        raise ConfigError(f"{where}: building {building.name!r} has no floor {index} "
                          f"(floors: {[f.index for f in building.floors]})") from None


def waypoint_down_m(wp: Waypoint, scenario: Scenario, building) -> float:
    """NED z (m) of an inline waypoint."""
    where = scenario.where(wp.line)
    if wp.down_m is not None:
        return float(wp.down_m)
    home_e = _floor_elevation(building, scenario.start.floor, where)
    if wp.alt_m is not None:
        return -(home_e + float(wp.alt_m))
    floor = scenario.start.floor if wp.floor is None else wp.floor
    return -(_floor_elevation(building, floor, where) + float(wp.height_m))


def route_of(scenario: Scenario, building) -> Route:
    s, m = scenario.start, scenario.mission
    start_e = _floor_elevation(building, s.floor, scenario.where(scenario.lines.get("start", 0)))
    start = np.array([s.north_m, s.east_m, -start_e])
    if m.plan is not None:
        return _route_of_plan(scenario, building, start)
    wps = tuple(RoutePoint(np.array([w.north_m, w.east_m, waypoint_down_m(w, scenario, building)]), w.hold_s, w.yaw_deg,
                           m.acceptance_m if w.acceptance_m is None else w.acceptance_m, w.line, f"waypoint {i}")
                for i, w in enumerate(m.waypoints))
    if not wps:
        raise ConfigError(f"{scenario.where(m.line)}: mission: no waypoints")
    h = m.takeoff_height_m
    z = -(start_e + h) if h is not None else float(wps[0].ned_m[2])
    takeoff = RoutePoint(np.array([s.north_m, s.east_m, z]), 0.0, s.yaw_deg, m.acceptance_m, m.line, "take-off")
    return Route(start, takeoff, wps, m.end, m.speed_m_s)


def _origin(building) -> GeoOrigin:
    o = building.origin
    return GeoOrigin(o.lat_deg, o.lon_deg, o.alt_m)


def _route_of_plan(scenario: Scenario, building, start: np.ndarray) -> Route:
    """Route of a loaded ``.plan``: NAV_TAKEOFF -> take-off, NAV_WAYPOINT/LOITER_TIME -> waypoints,
    NAV_LAND/RTL -> end (global items via the building origin, relative altitudes above home)."""
    m = scenario.mission
    origin = _origin(building)
    prev = start.copy()
    takeoff, wps, end, speed = None, [], "hold", None
    for i, it in enumerate(m.plan.items):
        where = f"{m.plan_path or scenario.source}:{it.source_line}" if it.source_line else f"{m.plan_path}: item {i}"
        if it.command == DO_CHANGE_SPEED:
            speed = float(it.params[1]) if it.params[1] > 0 else None
            continue
        if it.command == NAV_RETURN_TO_LAUNCH:
            end = "rtl"
            break
        p = _item_ned(it, origin, start, prev, where)
        if it.command == NAV_LAND:
            end = "land"
            if wps and np.hypot(*(p[:2] - wps[-1].ned_m[:2])) > 1e-3:
                wps.append(RoutePoint(np.array([p[0], p[1], prev[2]]), line=it.source_line, label=f"item {i} (land)",
                                      source=m.plan_path))
            break
        hold = float(it.params[0]) if it.command in (NAV_WAYPOINT, NAV_LOITER_TIME) and math.isfinite(it.params[0]) else 0.0
        acc = float(it.params[1]) if it.command == NAV_WAYPOINT and math.isfinite(it.params[1]) and it.params[1] > 0 else m.acceptance_m
        rp = RoutePoint(p, hold, float(it.params[3]), acc, it.source_line, f"item {i}", m.plan_path)
        if it.command == NAV_TAKEOFF and takeoff is None and not wps:
            takeoff = replace(rp, ned_m=np.array([start[0], start[1], p[2]]), label="take-off")
            if np.hypot(*(p[:2] - start[:2])) > 1e-3:
                wps.append(rp)
        else:
            wps.append(rp)
        prev = p
    if not wps and takeoff is None:
        raise ConfigError(f"{m.plan_path}: the plan has no position items")
    if takeoff is None:
        takeoff = RoutePoint(np.array([start[0], start[1], wps[0].ned_m[2]]), label="take-off")
    return Route(start, takeoff, tuple(wps), end, speed)


def _item_ned(it: PlanItem, origin: GeoOrigin, home: np.ndarray, prev: np.ndarray, where: str) -> np.ndarray:
    x, y, z = it.params[4:7]
    p = prev.copy()
    if it.frame == FRAME_LOCAL_NED:
        for k, v in enumerate((x, y, z)):
            if math.isfinite(v):
                p[k] = v
        return p
    if it.frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT):
        if math.isfinite(x) and math.isfinite(y):
            p[0], p[1] = origin.to_local(x, y)
        if math.isfinite(z) and it.command != NAV_LAND:
            p[2] = -(z - origin.alt_m) if it.frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT) else home[2] - z
        return p
    raise ConfigError(f"{where}: frame {it.frame} has no position")


# ----------------------------------------------------------------------------------------------
# the mission as uploaded


def plan_of(scenario: Scenario, building) -> MissionPlan:
    """Take-off above the start, DO_CHANGE_SPEED (if a speed is set), one NAV_WAYPOINT per
    waypoint (param1 hold, param2 acceptance, param4 yaw), then NAV_LAND at the last waypoint or
    NAV_RETURN_TO_LAUNCH (``end: hold`` adds nothing: the autopilot holds after the last item)."""
    m = scenario.mission
    if m.plan is not None:
        return m.plan
    r = route_of(scenario, building)
    origin = _origin(building)
    home_down = float(r.start_ned_m[2])
    plan = MissionPlan(cruise_speed_m_s=m.speed_m_s or 1.0, hover_speed_m_s=m.speed_m_s or 1.0)
    plan.home_lat_deg, plan.home_lon_deg = origin.to_global(r.start_ned_m[0], r.start_ned_m[1])
    plan.home_alt_m = origin.alt_m - home_down

    def item(cmd: int, p: RoutePoint | None, params4, line: int) -> PlanItem:
        if p is None:
            return PlanItem(cmd, FRAME_LOCAL_NED if m.frame == "local_ned" else FRAME_GLOBAL_RELATIVE_ALT,
                            [*params4, NAN, NAN, NAN], True, line)
        n, e, d = (float(v) for v in p.ned_m)
        if m.frame == "local_ned":
            return PlanItem(cmd, FRAME_LOCAL_NED, [*params4, n, e, d], True, line)
        lat, lon = origin.to_global(n, e)
        alt = home_down - d if math.isfinite(d) else NAN
        return PlanItem(cmd, FRAME_GLOBAL_RELATIVE_ALT, [*params4, lat, lon, alt], True, line)

    plan.items.append(item(NAV_TAKEOFF, r.takeoff, [0.0, 0.0, 0.0, r.takeoff.yaw_deg], m.line))
    if m.speed_m_s is not None:
        plan.items.append(PlanItem(DO_CHANGE_SPEED, FRAME_MISSION, [1.0, float(m.speed_m_s), -1.0, 0.0, NAN, NAN, NAN], True, m.line))
    for w in r.waypoints:
        plan.items.append(item(NAV_WAYPOINT, w, [float(w.hold_s), float(w.acceptance_m), 0.0, float(w.yaw_deg)], w.line))
    if m.end == "land":
        last = r.waypoints[-1]
        plan.items.append(item(NAV_LAND, replace(last, ned_m=np.array([*last.ned_m[:2], NAN])), [0.0, 0.0, 0.0, NAN], m.line))
    elif m.end == "rtl":
        plan.items.append(item(NAV_RETURN_TO_LAUNCH, None, [0.0, 0.0, 0.0, 0.0], m.line))
    return plan


def override_value(v) -> str:
    """A value written as ``floorhop sim/companion --set key=value`` parses it back (YAML flow style)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(override_value(x) for x in v) + "]"  # no spaces: one shell word
    if isinstance(v, float):
        return repr(v)
    return str(v)
