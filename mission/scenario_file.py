"""Scenario files (YAML, adapter): load, validate, check against the building.

Every refusal is a :class:`floorhop.errors.ConfigError` naming the file, the line and the reason,
as the building files do (``scenarios/x.yaml:17: mission.waypoints[3]: give one of height_m,
down_m or alt_m``). Lines come from PyYAML's composer nodes. The format::

    name: two_floor_return                 # required
    description: free text
    building: two_floor_office             # a shipped building name or a building YAML path
    start: {north_m: 2.0, east_m: 10.0, floor: 0, yaw_deg: 0}
    flight: mission                        # mission (AUTO.MISSION) | offboard
    planner: autopilot                     # autopilot (default) | companion: fly sets COM_OBS_AVOID=1
                                           # before the mission, so the autopilot flies the companion's
                                           # path (TRAJECTORY_REPRESENTATION_WAYPOINTS); missions only
    sim:                                   # floorhop sim --set overrides, nested or dotted keys
      vehicle.aero.wind.mean_ned_m_s: [1.5, -1.0, 0.0]
    companion:                             # floorhop companion --set overrides (CompanionConfig keys),
      slam: {loop_closure: {enabled: true}}  # nested or dotted; ignored with fly --mocap
    mission:
      frame: local_ned                     # local_ned | relative_alt (inline waypoints)
      speed_m_s: 0.8                       # optional cruise speed (DO_CHANGE_SPEED)
      acceptance_m: 0.3                    # default acceptance radius
      takeoff_height_m: 1.3                # optional; default the first waypoint's height
      end: land                            # land | hold | rtl
      waypoints:                           # or  plan: some.plan  (relative to this file)
        - {north_m: 27.85, east_m: 10.0, height_m: 1.3}            # above the start floor
        - {north_m: 27.85, east_m: 12.55, floor: 1, height_m: 1.3, hold_s: 2}
        - {north_m: 5.0, east_m: 3.0, down_m: -1.3, yaw_deg: 90, acceptance_m: 0.15}
    expect:
      max_position_error_m: 0.3
      max_estimate_error_m: 0.2
      return_to_start_within_m: 0.05
      all_items_reached: true
      no_collision: true
      max_duration_s: 400
      min_path_length_m: 400
      floors_visited: [0, 1]

Shipped scenarios live in ``mission/scenarios/``; ``load_scenario("hover_lab")`` finds them.
"""

from __future__ import annotations

import logging
import math
from pathlib import Path

from yaml.constructor import SafeConstructor
from yaml.nodes import MappingNode, Node, ScalarNode, SequenceNode

from floorhop.errors import ConfigError
from floorhop.yaml_nodes import SchemaMap, compose, node_kind, shipped_names, shipped_path
from mission.scenario import (ENDS, FLIGHT_MODES, FRAMES, PLANNERS, Expectations, MissionSpec, Scenario, StartPose,
                              Waypoint, override_value)

log = logging.getLogger(__name__)

SCENARIOS_DIR = Path(__file__).resolve().parent / "scenarios"
_INT, _FLOAT, _STR, _BOOL, _NULL = (f"tag:yaml.org,2002:{t}" for t in ("int", "float", "str", "bool", "null"))
_RESERVED_SIM_KEYS = ("world", "start")  # a key equal to one of these or below it is refused
# set by ``floorhop fly`` itself (start pose, links, lockstep): the scenario cannot override them
_RESERVED_COMPANION_KEYS = ("pipeline.start_north_m", "pipeline.start_east_m", "pipeline.start_yaw_deg", "mavlink.url",
                            "zenoh.connect", "zenoh.vehicle", "lockstep")


def list_scenarios() -> list[str]:
    """Names of the shipped scenarios."""
    return shipped_names(SCENARIOS_DIR)


def scenario_path(name_or_path: str | Path) -> Path:
    """A bare name is a shipped scenario; anything else is a path."""
    return shipped_path(name_or_path, SCENARIOS_DIR, "scenario")


def load_scenario(name_or_path: str | Path, check: bool = True) -> Scenario:
    """Load and validate a scenario; with ``check`` also load its building and check that the
    start, the waypoints and the legs fit it (``mission.scenario_check``)."""
    if check:
        return load_scenario_with_building(name_or_path)[0]
    path = scenario_path(name_or_path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror}") from None
    return parse_scenario(text, str(path), base_dir=path.parent)


def load_scenario_with_building(name_or_path: str | Path):
    """(scenario, compiled building), the scenario checked against the building."""
    from mission.scenario_check import check_scenario

    sc = load_scenario(name_or_path, check=False)
    building = load_scenario_building(sc)
    check_scenario(sc, building)
    return sc, building


def load_scenario_building(sc: Scenario):
    """The compiled building a scenario names (errors point at its ``building:`` line)."""
    from autopilot_sim.world.building_file import load_building

    try:
        return load_building(sc.building)
    except ConfigError as e:
        raise ConfigError(f"{sc.where(sc.lines.get('building', 0))}: building: {e}") from None


def parse_scenario(text: str, source: str = "<scenario>", base_dir: Path | None = None) -> Scenario:
    """Validate scenario YAML ``text``; ``source`` names it in messages, ``base_dir`` resolves a
    ``mission.plan`` path (default: the current directory)."""
    root = compose(text, source, "scenario")
    return _Parser(source, base_dir or Path(".")).scenario(root)


# ----------------------------------------------------------------------------------------------
class _Map(SchemaMap):
    """A YAML mapping node with its keys checked against a schema {key: required}."""

    def __init__(self, p: "_Parser", node: Node, where: str, schema: dict[str, bool]):
        super().__init__(p.fail, node, where, schema)


_kind = node_kind


class _Parser:
    def __init__(self, source: str, base_dir: Path):
        self.src, self.base = source, base_dir
        self._c = SafeConstructor()

    def fail(self, node: Node, where: str, reason: str):
        raise ConfigError(f"{self.src}:{node.start_mark.line + 1}: {where}: {reason}")

    def number(self, m: _Map, key: str, where: str, default=None, gt=None, ge=None, le=None):
        if key not in m:
            return default
        node = m[key]
        if not (isinstance(node, ScalarNode) and node.tag in (_INT, _FLOAT)):
            self.fail(node, where, f"{key} must be a number (got {_kind(node)})")
        x = float(self._c.construct_object(node))
        if not math.isfinite(x):
            self.fail(node, where, f"{key} must be finite (got {node.value})")
        for bound, ok, text in ((gt, lambda: x > gt, ">"), (ge, lambda: x >= ge, ">="), (le, lambda: x <= le, "<=")):
            if bound is not None and not ok():
                self.fail(node, where, f"{key} must be {text} {bound:g} (got {x:g})")
        return x

    def integer(self, m: _Map, key: str, where: str, default=None, ge=None) -> int:
        if key not in m:
            return default
        node = m[key]
        if not (isinstance(node, ScalarNode) and node.tag == _INT):
            self.fail(node, where, f"{key} must be an integer (got {_kind(node)})")
        v = int(self._c.construct_object(node))
        if ge is not None and v < ge:
            self.fail(node, where, f"{key} must be >= {ge} (got {v})")
        return v

    def string(self, m: _Map, key: str, where: str, default=None, choices=None) -> str:
        if key not in m:
            return default
        node = m[key]
        if not (isinstance(node, ScalarNode) and node.tag == _STR and str(node.value).strip()):
            self.fail(node, where, f"{key} must be a non-empty text (got {_kind(node)})")
        v = str(node.value)
        if choices is not None and v not in choices:
            self.fail(node, where, f"{key} must be one of {', '.join(choices)} (got {v!r})")
        return v

    def boolean(self, m: _Map, key: str, where: str, default=False) -> bool:
        if key not in m:
            return default
        node = m[key]
        if not (isinstance(node, ScalarNode) and node.tag == _BOOL):
            self.fail(node, where, f"{key} must be true or false (got {_kind(node)})")
        return bool(self._c.construct_object(node))

    # -- sections ----------------------------------------------------------------------------
    def scenario(self, root: Node) -> Scenario:
        m = _Map(self, root, "scenario", {"name": True, "description": False, "building": True, "start": True,
                                          "flight": False, "planner": False, "sim": False, "companion": False,
                                          "mission": True, "expect": False})
        lines = {k: m.line(k) for k in m.items}
        start = self.start(m["start"])
        sim = self.sim(m["sim"]) if "sim" in m else {}
        companion = self.companion(m["companion"]) if "companion" in m else {}
        sc = Scenario(name=self.string(m, "name", "scenario"), building=self.string(m, "building", "scenario"),
                      start=start, mission=self.mission(m["mission"]),
                      expect=self.expect(m["expect"]) if "expect" in m else Expectations(),
                      flight=self.string(m, "flight", "scenario", "mission", FLIGHT_MODES),
                      planner=self.string(m, "planner", "scenario", "autopilot", PLANNERS),
                      description=self.string(m, "description", "scenario", ""), sim=sim, companion=companion,
                      source=self.src, lines=lines)
        if sc.planner == "companion" and sc.flight != "mission":
            self.fail(m["planner"], "scenario", "planner: companion needs flight: mission (the autopilot asks the "
                      "companion for paths only in AUTO.MISSION)")
        return sc

    def start(self, node: Node) -> StartPose:
        w = "start"
        m = _Map(self, node, w, {"north_m": True, "east_m": True, "floor": False, "yaw_deg": False})
        return StartPose(self.number(m, "north_m", w), self.number(m, "east_m", w), self.integer(m, "floor", w, 0, ge=0),
                         self.number(m, "yaw_deg", w, 0.0, ge=-360.0, le=360.0))

    def mission(self, node: Node) -> MissionSpec:
        w = "mission"
        m = _Map(self, node, w, {"waypoints": False, "plan": False, "frame": False, "speed_m_s": False,
                                 "acceptance_m": False, "takeoff_height_m": False, "end": False})
        if "waypoints" in m and "plan" in m:
            self.fail(m.items["plan"][0], w, "give either waypoints (a list) or plan (a .plan / WPL file), not both")
        if "waypoints" not in m and "plan" not in m:
            self.fail(node, w, "give either waypoints (a list) or plan (a .plan / WPL file)")
        acc = self.number(m, "acceptance_m", w, 0.3, gt=0.0, le=10.0)
        spec = dict(frame=self.string(m, "frame", w, "local_ned", FRAMES), speed_m_s=self.number(m, "speed_m_s", w, None, gt=0.0, le=20.0),
                    acceptance_m=acc, takeoff_height_m=self.number(m, "takeoff_height_m", w, None, gt=0.0),
                    end=self.string(m, "end", w, "land", ENDS), line=node.start_mark.line + 1)
        if "plan" in m:
            from mission.plan_files import load_plan

            rel = self.string(m, "plan", w)
            p = Path(rel) if Path(rel).is_absolute() else self.base / rel
            if not p.exists():
                self.fail(m["plan"], w, f"plan file {str(p)!r} does not exist")
            return MissionSpec(plan=load_plan(p), plan_path=str(p), **spec)
        seq = m["waypoints"]
        if not isinstance(seq, SequenceNode) or not seq.value:
            self.fail(seq, w, f"waypoints must be a non-empty list (got {_kind(seq)})")
        return MissionSpec(waypoints=tuple(self.waypoint(n, f"mission.waypoints[{i}]") for i, n in enumerate(seq.value)), **spec)

    def waypoint(self, node: Node, w: str) -> Waypoint:
        m = _Map(self, node, w, {"north_m": True, "east_m": True, "height_m": False, "floor": False, "down_m": False,
                                 "alt_m": False, "hold_s": False, "yaw_deg": False, "acceptance_m": False})
        given = [k for k in ("height_m", "down_m", "alt_m") if k in m]
        if len(given) != 1:
            self.fail(node, w, "give one of height_m (above a floor), down_m (NED z) or alt_m (above home)"
                      + (f", not {' and '.join(given)}" if given else ""))
        if "floor" in m and "height_m" not in m:
            self.fail(m.items["floor"][0], w, "floor goes with height_m (the height above that floor)")
        return Waypoint(north_m=self.number(m, "north_m", w), east_m=self.number(m, "east_m", w),
                        height_m=self.number(m, "height_m", w, None, gt=0.0), floor=self.integer(m, "floor", w, None, ge=0),
                        down_m=self.number(m, "down_m", w, None), alt_m=self.number(m, "alt_m", w, None),
                        hold_s=self.number(m, "hold_s", w, 0.0, ge=0.0), yaw_deg=self.number(m, "yaw_deg", w, math.nan, ge=-360.0, le=360.0),
                        acceptance_m=self.number(m, "acceptance_m", w, None, gt=0.0, le=10.0), line=node.start_mark.line + 1)

    def expect(self, node: Node) -> Expectations:
        w = "expect"
        m = _Map(self, node, w, {k: False for k in ("max_position_error_m", "max_estimate_error_m", "return_to_start_within_m",
                                                    "all_items_reached", "no_collision", "max_duration_s",
                                                    "min_path_length_m", "floors_visited")})
        floors = ()
        if "floors_visited" in m:
            seq = m["floors_visited"]
            if not isinstance(seq, SequenceNode) or not seq.value or not all(
                    isinstance(n, ScalarNode) and n.tag == _INT and int(n.value) >= 0 for n in seq.value):
                self.fail(seq, w, f"floors_visited must be a list of floor indices, e.g. [0, 1] (got {_kind(seq)})")
            floors = tuple(int(n.value) for n in seq.value)
        return Expectations(
            max_position_error_m=self.number(m, "max_position_error_m", w, None, gt=0.0),
            max_estimate_error_m=self.number(m, "max_estimate_error_m", w, None, gt=0.0),
            return_to_start_within_m=self.number(m, "return_to_start_within_m", w, None, gt=0.0),
            all_items_reached=self.boolean(m, "all_items_reached", w), no_collision=self.boolean(m, "no_collision", w),
            max_duration_s=self.number(m, "max_duration_s", w, None, gt=0.0),
            min_path_length_m=self.number(m, "min_path_length_m", w, None, gt=0.0), floors_visited=floors,
            lines={k: m.line(k) for k in m.items})

    def sim(self, node: Node) -> dict:
        """Nested or dotted keys -> {dotted key: value}, each checked against the simulator's configuration."""
        from autopilot_sim.config import SimConfig

        return self.overrides(node, "sim", SimConfig, _RESERVED_SIM_KEYS, "simulator",
                              "is set by the scenario's building/start, not under sim")

    def companion(self, node: Node) -> dict:
        """Nested or dotted keys -> {dotted key: value}, each checked against the companion's
        configuration (``companion.config.CompanionConfig``): a typo is refused at load."""
        from companion.config import CompanionConfig

        return self.overrides(node, "companion", CompanionConfig, _RESERVED_COMPANION_KEYS, "companion",
                              "is set by floorhop fly (start pose, links, lockstep), not under companion")

    def overrides(self, node: Node, w: str, model, reserved: tuple[str, ...], what: str, why: str) -> dict:
        """``--set`` overrides of ``model`` from a mapping (nested or dotted keys): {dotted key: value}."""
        from floorhop.config import load_config

        out: dict = {}

        def walk(n: Node, prefix: str) -> None:
            if not isinstance(n, MappingNode):
                self.fail(n, w, f"must be a mapping of {what} settings (got {_kind(n)})")
            for knode, vnode in n.value:
                if not (isinstance(knode, ScalarNode) and str(knode.value).strip()):
                    self.fail(knode, w, f"keys must be setting names (got {_kind(knode)})")
                key = prefix + str(knode.value)
                if any(key == r or key.startswith(r + ".") for r in reserved):
                    self.fail(knode, w, f"{key} {why}")
                if isinstance(vnode, MappingNode):
                    if not vnode.value:
                        self.fail(vnode, w, f"{key}: an empty mapping sets nothing")
                    walk(vnode, key + ".")
                    continue
                value = self._c.construct_object(vnode, deep=True)
                if key in out:
                    self.fail(knode, w, f"{key} is given twice")
                try:
                    load_config(model, None, [f"{key}={override_value(value)}"])
                except ConfigError as e:
                    reason = str(e).removeprefix(f"{key}: ")  # the config names the key too
                    self.fail(knode, w, f"{key}: {reason}")
                out[key] = value

        walk(node, "")
        return out
