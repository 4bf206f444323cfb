"""Scenarios: the shipped ones load and fit their buildings; every kind of broken scenario is refused
with its line and reason; routes and plans come out as written; the expectations pass and fail on
synthetic recordings as they should."""

import math

import numpy as np
import pytest

from autopilot_sim.config import SimConfig
from autopilot_sim.firmware.mission import GeoOrigin
from floorhop.config import load_config
from floorhop.errors import ConfigError
from mission.evaluation import Recording, distance_to_polyline, evaluate, floor_indices
from mission.plan import (DO_CHANGE_SPEED, FRAME_GLOBAL_RELATIVE_ALT, FRAME_LOCAL_NED, NAV_LAND, NAV_RETURN_TO_LAUNCH,
                          NAV_TAKEOFF, NAV_WAYPOINT, MissionPlan, PlanItem, check_plan)
from mission.plan_files import load_plan, save_plan
from mission.scenario_check import scenario_problems
from mission.scenario_file import list_scenarios, load_scenario, load_scenario_building, parse_scenario

NAN = float("nan")
GEAR_M = 0.1  # the centre of mass stands this high when landed (autopilot_sim collision.bottom_m)


# ----------------------------------------------------------------------------------------------
# a synthetic flight along a route (also used by test_report.py)


def fly_route(route, speed_m_s=0.5, climb_m_s=0.5, rate_hz=100.0, rest_s=1.0, offset=None, stop_after=None,
              land=True):
    """Truth of a vehicle that flies ``route`` exactly: rest, vertical climb, straight legs at
    constant speed, holds, vertical descent at the last waypoint, rest. ``offset(t, p)`` may add a
    deviation; ``stop_after`` ends the flight (hovering) at that waypoint index."""
    dt = 1.0 / rate_hz
    start = route.start_ned_m + np.array([0.0, 0.0, -GEAR_M])
    pts, t = [start.copy()], [0.0]

    def go(target, v):
        p0 = pts[-1]
        d = np.asarray(target, float) - p0
        L = float(np.linalg.norm(d))
        if L < 1e-12:
            return
        n = max(1, int(math.ceil(L / (v * dt))))
        for k in range(1, n + 1):
            pts.append(p0 + d * k / n)
            t.append(t[-1] + L / v / n)

    def hold(s):
        for _ in range(int(round(s * rate_hz))):
            pts.append(pts[-1].copy())
            t.append(t[-1] + dt)

    hold(rest_s)
    go(route.takeoff.ned_m, climb_m_s)
    for i, w in enumerate(route.waypoints):
        go(w.ned_m, speed_m_s)
        hold(w.hold_s)
        if stop_after is not None and i == stop_after:
            land = False
            break
    if land:  # on the start floor
        last = pts[-1]
        go([last[0], last[1], route.start_ned_m[2] - GEAR_M], climb_m_s)
        hold(rest_s)
    p = np.array(pts)
    tt = np.array(t)
    if offset is not None:
        p = p + np.array([offset(ti, pi) for ti, pi in zip(tt, p)])
    return tt, p


LAB = """name: probe
description: a test
building: lab
start: {north_m: 4.0, east_m: 3.0, floor: 0, yaw_deg: 0}
mission:
  speed_m_s: 0.5
  acceptance_m: 0.2
  waypoints:
    - {north_m: 4.0, east_m: 3.0, height_m: 1.3}
    - {north_m: 6.0, east_m: 3.0, height_m: 1.3, hold_s: 2}
    - {north_m: 6.0, east_m: 4.0, height_m: 1.6}
    - {north_m: 4.0, east_m: 3.0, height_m: 1.3, hold_s: 1}
expect:
  max_position_error_m: 0.1
  max_estimate_error_m: 0.1
  return_to_start_within_m: 0.05
  all_items_reached: true
  no_collision: true
  max_duration_s: 40
  min_path_length_m: 7
"""


@pytest.fixture(scope="module")
def lab():
    sc = parse_scenario(LAB, "probe.yaml")
    return sc, load_scenario_building(sc)


# ----------------------------------------------------------------------------------------------
# shipped scenarios


@pytest.mark.parametrize("name", list_scenarios())
def test_shipped_scenarios_fit_their_buildings(name):
    sc = load_scenario(name, check=False)
    b = load_scenario_building(sc)
    assert scenario_problems(sc, b) == []
    plan = sc.to_plan(b)
    check_plan(plan, name)  # what an autopilot would refuse
    assert plan.items[0].command == NAV_TAKEOFF and plan.items[-1].command == NAV_LAND
    load_config(SimConfig, None, sc.sim_overrides())  # the simulator takes the overrides


def test_shipped_scenarios_are_the_papers_experiments():
    names = set(list_scenarios())
    assert {"hover_lab", "trajectory_lab", "two_floor_return", "office_courtyard_wind", "two_floor_loops_large"} <= names
    big = load_scenario("two_floor_loops_large", check=False)
    b = load_scenario_building(big)
    r = big.route(b)
    assert r.length_m() >= 400.0
    assert set(floor_indices(b, [-w.ned_m[2] for w in r.waypoints]).tolist()) == {0, 1}
    # the paper's vehicle closed loops there (issue 6); pass-through corners accepted 0.25 m out
    # (the turn cuts a corner by about its acceptance radius, against a 0.5 m position limit)
    assert "slam.loop_closure.enabled=true" in [x.lower() for x in big.companion_overrides()]
    assert big.mission.acceptance_m <= 0.25
    assert all(w.acceptance_m is None or w.acceptance_m <= 0.25 for w in big.mission.waypoints)
    hover = load_scenario("hover_lab", check=False)
    assert hover.mission.waypoints[0].hold_s == 60
    ret = load_scenario("two_floor_return", check=False)
    assert ret.expect.return_to_start_within_m == pytest.approx(0.05)


# ----------------------------------------------------------------------------------------------
# routes and plans


def test_route_heights_select_floors():
    text = LAB.replace("building: lab", "building: two_floor_office").replace(
        "start: {north_m: 4.0, east_m: 3.0, floor: 0, yaw_deg: 0}", "start: {north_m: 2.0, east_m: 10.0}")
    text = text.split("  waypoints:")[0] + """  waypoints:
    - {north_m: 2.0, east_m: 10.0, height_m: 1.3}
    - {north_m: 27.85, east_m: 12.55, floor: 1, height_m: 1.2}
    - {north_m: 27.0, east_m: 12.0, down_m: -2.0}
    - {north_m: 27.0, east_m: 12.0, alt_m: 4.1}
"""
    sc = parse_scenario(text, "t.yaml")
    b = load_scenario_building(sc)
    r = sc.route(b)
    assert [float(w.ned_m[2]) for w in r.waypoints] == pytest.approx([-1.3, -(3.5 + 1.2), -2.0, -4.1])
    assert r.takeoff.ned_m == pytest.approx([2.0, 10.0, -1.3])
    assert floor_indices(b, [-w.ned_m[2] for w in r.waypoints]).tolist() == [0, 1, 0, 1]


def test_plan_local_and_relative_frames(lab):
    sc, b = lab
    plan = sc.to_plan(b)
    cmds = [it.command for it in plan.items]
    assert cmds == [NAV_TAKEOFF, DO_CHANGE_SPEED, NAV_WAYPOINT, NAV_WAYPOINT, NAV_WAYPOINT, NAV_WAYPOINT, NAV_LAND]
    wp = plan.items[3]
    assert wp.frame == FRAME_LOCAL_NED and wp.params[4:7] == pytest.approx([6.0, 3.0, -1.3])
    assert wp.params[0] == 2.0 and wp.params[1] == pytest.approx(0.2)
    assert plan.items[1].params[1] == pytest.approx(0.5)
    assert plan.items[-1].params[4:6] == pytest.approx([4.0, 3.0])
    rel = parse_scenario(LAB.replace("  speed_m_s: 0.5", "  frame: relative_alt\n  end: rtl"), "rel.yaml")
    p2 = rel.to_plan(b)
    o = GeoOrigin(b.origin.lat_deg, b.origin.lon_deg, b.origin.alt_m)
    wp2 = p2.items[2]
    assert wp2.frame == FRAME_GLOBAL_RELATIVE_ALT
    assert o.to_local(wp2.params[4], wp2.params[5]) == pytest.approx((6.0, 3.0), abs=1e-6)
    assert wp2.params[6] == pytest.approx(1.3)  # above home (the lab floor)
    assert p2.items[-1].command == NAV_RETURN_TO_LAUNCH
    assert (p2.home_lat_deg, p2.home_lon_deg) == pytest.approx(o.to_global(4.0, 3.0))
    check_plan(p2)


def test_scenario_with_a_plan_file(tmp_path, lab):
    _, b = lab
    plan = MissionPlan(items=[PlanItem(NAV_TAKEOFF, FRAME_LOCAL_NED, [0, 0, 0, NAN, 4.0, 3.0, -1.2]),
                              PlanItem(NAV_WAYPOINT, FRAME_LOCAL_NED, [1.5, 0.25, 0, NAN, 5.0, 3.5, -1.4]),
                              PlanItem(NAV_LAND, FRAME_LOCAL_NED, [0, 0, 0, NAN, 5.0, 3.5, NAN])])
    save_plan(plan, tmp_path / "m.plan")
    (tmp_path / "s.yaml").write_text("name: p\nbuilding: lab\nstart: {north_m: 4.0, east_m: 3.0}\nmission:\n  plan: m.plan\n")
    sc = load_scenario(tmp_path / "s.yaml")  # checked against the lab
    r = sc.route(b)
    assert r.takeoff.ned_m == pytest.approx([4.0, 3.0, -1.2])
    assert len(r.waypoints) == 1 and r.waypoints[0].ned_m == pytest.approx([5.0, 3.5, -1.4])
    assert r.waypoints[0].hold_s == 1.5 and r.waypoints[0].acceptance_m == pytest.approx(0.25) and r.end == "land"
    assert [it.command for it in sc.to_plan(b).items] == [NAV_TAKEOFF, NAV_WAYPOINT, NAV_LAND]
    # a plan waypoint inside a wall is refused with the plan file's line
    plan.items[1].params[4] = 7.8
    save_plan(plan, tmp_path / "m.plan")
    with pytest.raises(ConfigError, match=r"m\.plan:\d+: item 1 .* from a wall"):
        load_scenario(tmp_path / "s.yaml")


def test_sim_overrides_reach_the_simulator_config():
    sc = load_scenario("office_courtyard_wind", check=False)
    cfg = load_config(SimConfig, None, sc.sim_overrides())
    assert cfg.world == "courtyard" and cfg.start.north_m == 11.25 and cfg.start.yaw_deg == 90.0
    assert cfg.vehicle.aero.wind.mean_ned_m_s == pytest.approx((1.5, -1.0, 0.0))
    assert cfg.vehicle.aero.wind.gust_std_m_s == pytest.approx(0.6)


def test_companion_overrides_reach_the_companion_config():
    from companion.config import CompanionConfig

    text = _replace("mission:\n", "companion:\n  slam: {loop_closure: {enabled: true, verify: {min_gap_keyframes: 25}}}\n"
                    "  odometry.keyframe_distance_m: 0.35\nmission:\n")
    sc = parse_scenario(text, "probe.yaml")
    assert sc.companion == {"slam.loop_closure.enabled": True, "slam.loop_closure.verify.min_gap_keyframes": 25,
                            "odometry.keyframe_distance_m": 0.35}
    ov = sc.companion_overrides()
    assert ov[:3] == ["pipeline.start_north_m=4.0", "pipeline.start_east_m=3.0", "pipeline.start_yaw_deg=0.0"]
    assert ov[3:] == ["slam.loop_closure.enabled=true", "slam.loop_closure.verify.min_gap_keyframes=25",
                      "odometry.keyframe_distance_m=0.35"]
    cfg = load_config(CompanionConfig, None, ov)
    assert cfg.slam.loop_closure.enabled is True and cfg.slam.loop_closure.verify.min_gap_keyframes == 25
    assert cfg.odometry.keyframe_distance_m == pytest.approx(0.35) and cfg.pipeline.start_north_m == 4.0
    # without the key: only the start pose, and the companion's defaults stand
    plain = parse_scenario(LAB, "probe.yaml")
    assert plain.companion == {} and len(plain.companion_overrides()) == 3
    assert load_config(CompanionConfig, None, plain.companion_overrides()).slam.loop_closure.enabled is False


def test_shipped_scenarios_companion_keys_are_valid_companion_settings():
    from companion.config import CompanionConfig

    for name in list_scenarios():
        sc = load_scenario(name, check=False)
        cfg = load_config(CompanionConfig, None, sc.companion_overrides())
        assert cfg.pipeline.start_east_m == sc.start.east_m


# ----------------------------------------------------------------------------------------------
# broken scenarios: each refused with its line and reason


def _replace(old, new):
    assert old in LAB
    return LAB.replace(old, new)


BROKEN = [
    ("name: probe\n", "nme: probe\n", 1, r"unknown key 'nme'; did you mean 'name'\?"),
    ("building: lab\n", "", 1, r"missing required key 'building'"),
    ("    - {north_m: 6.0, east_m: 3.0, height_m: 1.3, hold_s: 2}", "    - {north_m: 6.0, east_m: 3.0, hold_s: 2}", 10,
     r"mission.waypoints\[1\]: give one of height_m"),
    ("    - {north_m: 6.0, east_m: 3.0, height_m: 1.3, hold_s: 2}", "    - {north_m: 6.0, east_m: 3.0, height_m: 1.3, down_m: -1, hold_s: 2}",
     10, r"not height_m and down_m"),
    ("    - {north_m: 6.0, east_m: 3.0, height_m: 1.3, hold_s: 2}", "    - {north_m: 6.0, east_m: 3.0, down_m: -1.3, floor: 0}",
     10, r"floor goes with height_m"),
    ("hold_s: 2}", "hold_s: -2}", 10, r"hold_s must be >= 0 \(got -2\)"),
    ("    - {north_m: 6.0, east_m: 3.0, height_m: 1.3, hold_s: 2}", "    - {north_m: six, east_m: 3.0, height_m: 1.3}", 10,
     r"north_m must be a number \(got 'six'\)"),
    ("mission:\n", "flight: acrobatic\nmission:\n", 5, r"flight must be one of mission, offboard"),
    ("  acceptance_m: 0.2\n", "  acceptance_m: 0.2\n  end: crash\n", 8, r"end must be one of land, hold, rtl"),
    ("  acceptance_m: 0.2\n", "  acceptance_m: 0.2\n  plan: x.plan\n", 8, r"give either waypoints .* not both"),
    ("mission:\n", "sim:\n  vehicle.aero.wind.mean_ned_m_s: [1, 2]\nmission:\n", 6, r"sim: vehicle.aero.wind.mean_ned_m_s"),
    ("mission:\n", "sim:\n  vehicle:\n    aero:\n      windy: true\nmission:\n", 8, r"sim: vehicle.aero.windy"),
    ("mission:\n", "sim:\n  start.north_m: 3\nmission:\n", 6, r"start.north_m is set by the scenario"),
    ("mission:\n", "companion:\n  slam.loop_closure.enabeld: true\nmission:\n", 6,
     r"companion: slam.loop_closure.enabeld: .*[Ee]xtra inputs"),
    ("mission:\n", "companion:\n  slam:\n    loop_closure:\n      enabeld: true\nmission:\n", 8,
     r"companion: slam.loop_closure.enabeld: .*[Ee]xtra inputs"),
    ("mission:\n", "companion:\n  slam.loop_closure.enabled: maybe\nmission:\n", 6,
     r"companion: slam.loop_closure.enabled: .*valid boolean"),
    ("mission:\n", "companion:\n  slam: {keyframe_distance_m: -0.5}\nmission:\n", 6,
     r"companion: slam.keyframe_distance_m: .*greater than or equal to 0"),
    ("mission:\n", "companion:\n  pipeline:\n    start_north_m: 3\nmission:\n", 7,
     r"pipeline.start_north_m is set by floorhop fly"),
    ("mission:\n", "companion:\n  lockstep.enabled: false\nmission:\n", 6, r"lockstep.enabled is set by floorhop fly"),
    ("mission:\n", "companion: [slam]\nmission:\n", 5, r"companion: must be a mapping of companion settings"),
    ("mission:\n", "companion:\n  slam: {}\nmission:\n", 6, r"companion: slam: an empty mapping sets nothing"),
    ("  min_path_length_m: 7\n", "  min_path_length_m: 7\n  floors_visited: [zero]\n", 21, r"floors_visited must be a list"),
    ("  max_duration_s: 40\n", "  max_duration_s: 0\n", 19, r"max_duration_s must be > 0"),
    ("  max_duration_s: 40\n", "  max_duration_s: 40\n  max_fun: 1\n", 20, r"unknown key 'max_fun'"),
    ("start: {north_m: 4.0, east_m: 3.0, floor: 0, yaw_deg: 0}", "start: [4.0, 3.0]", 4, r"start: must be a mapping"),
    ("  waypoints:\n", "  waypoints: []\n  old:\n", 9, r"waypoints must be a non-empty list|unknown key 'old'"),
    ("description: a test\n", "description: a test\n  bad indent: [\n", 3, r"not valid YAML"),
]


@pytest.mark.parametrize("old,new,line,match", BROKEN, ids=[b[3][:30] for b in BROKEN])
def test_broken_scenario_refused_with_line(old, new, line, match):
    with pytest.raises(ConfigError, match=rf"^probe\.yaml:{line}: .*(?:{match})"):
        parse_scenario(_replace(old, new), "probe.yaml")


def test_empty_and_missing_files(tmp_path):
    with pytest.raises(ConfigError, match=r"e\.yaml:1: scenario: the file is empty"):
        parse_scenario("", "e.yaml")
    with pytest.raises(ConfigError, match=r"unknown scenario 'no_such'"):
        load_scenario("no_such")
    (tmp_path / "s.yaml").write_text(_replace("  waypoints:\n", "  plan: missing.plan\n  waypoints:\n"))
    with pytest.raises(ConfigError, match=r"s\.yaml:\d+: mission: give either"):
        load_scenario(tmp_path / "s.yaml")
    (tmp_path / "p.yaml").write_text("name: p\nbuilding: lab\nstart: {north_m: 4, east_m: 3}\nmission:\n  plan: missing.plan\n")
    with pytest.raises(ConfigError, match=r"p\.yaml:5: mission: plan file .*missing\.plan' does not exist"):
        load_scenario(tmp_path / "p.yaml")
    (tmp_path / "b.yaml").write_text(LAB.replace("building: lab", "building: castle"))
    with pytest.raises(ConfigError, match=r"b\.yaml:3: building: unknown building 'castle'"):
        load_scenario(tmp_path / "b.yaml")


GEOMETRY = [
    # (building, start, waypoints, line of the problem, message)
    ("lab", "{north_m: 4.0, east_m: 3.0}", ["{north_m: 7.6, east_m: 3.0, height_m: 1.3}"], 6, r"waypoint 0 .* 0\.40 m from a wall"),
    ("lab", "{north_m: 4.0, east_m: 3.0}", ["{north_m: 4.0, east_m: 3.0, height_m: 1.3}", "{north_m: 4.0, east_m: 5.3, height_m: 1.3}"],
     7, r"leg from waypoint 0 to waypoint 1 is blocked at \(4\.00, 4\.45\)"),
    ("lab", "{north_m: 4.0, east_m: 3.0}", ["{north_m: 4.0, east_m: 3.0, height_m: 1.3}", "{north_m: 9.0, east_m: 3.0, height_m: 1.3}"],
     7, r"waypoint 1 .* outside the building"),
    ("lab", "{north_m: 4.0, east_m: 3.0}", ["{north_m: 4.0, east_m: 3.0, height_m: 2.8}"], 5, r"take-off .* flight band \(floor 0: elevation 0\.5 to 2\.5 m\)"),
    ("lab", "{north_m: 0.3, east_m: 3.0}", ["{north_m: 4.0, east_m: 3.0, height_m: 1.3}"], 3, r"start \(0\.3, 3\) is 0\.30 m from a wall"),
    ("lab", "{north_m: 4.0, east_m: 3.0, floor: 2}", ["{north_m: 4.0, east_m: 3.0, height_m: 1.3}"], 3, r"has no floor 2"),
    ("two_floor_office", "{north_m: 2.0, east_m: 10.0}",
     ["{north_m: 2.0, east_m: 10.0, height_m: 1.3}", "{north_m: 2.0, east_m: 10.0, floor: 1, height_m: 1.3}"], 7,
     r"leg from waypoint 0 to waypoint 1 is blocked at \(2\.00, 10\.00\) at elevation 3\.00 m"),
    ("two_floor_office", "{north_m: 2.0, east_m: 10.0}",  # a doorway passed 0.3 m off its centre line
     ["{north_m: 2.0, east_m: 10.0, height_m: 1.3}", "{north_m: 2.85, east_m: 10.0, height_m: 1.3}", "{north_m: 2.85, east_m: 6.0, height_m: 1.3}"],
     8, r"leg from waypoint 1 to waypoint 2 passes 0\.\d+ m from a surface"),
    ("courtyard", "{north_m: 11.25, east_m: 15.5}",
     ["{north_m: 11.25, east_m: 15.5, height_m: 1.3}", "{north_m: 11.25, east_m: 18.3, height_m: 1.3}",
      "{north_m: 11.25, east_m: 21.5, height_m: 1.3}", "{north_m: 15.0, east_m: 24.0, height_m: 1.3}"], 9,
     r"landing at \(15\.00, 24\.00\) comes down on something at elevation 0\.60 m"),
    ("courtyard", "{north_m: 11.25, east_m: 15.5}",
     ["{north_m: 11.25, east_m: 15.5, height_m: 1.3}", "{north_m: 11.25, east_m: 18.3, height_m: 1.3}",
      "{north_m: 11.25, east_m: 21.5, height_m: 1.3}", "{north_m: 9.0, east_m: 25.5, height_m: 1.3}"], 9,
     r"waypoint 3 .* 0\.32 m from a wall or trunk"),
]


@pytest.mark.parametrize("building,start,wps,line,match", GEOMETRY, ids=[g[4][:30] for g in GEOMETRY])
def test_scenario_that_does_not_fit_its_building(tmp_path, building, start, wps, line, match):
    text = f"name: g\nbuilding: {building}\nstart: {start}\nmission:\n  waypoints:\n" + "".join(f"    - {w}\n" for w in wps)
    f = tmp_path / "g.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=rf"g\.yaml:{line}: .*{match}"):
        load_scenario(f)


# ----------------------------------------------------------------------------------------------
# evaluation on synthetic recordings


def test_exact_flight_passes_with_analytic_numbers(lab):
    sc, b = lab
    r = sc.route(b)
    t, p = fly_route(r, speed_m_s=0.5, climb_m_s=0.5)
    est = p + np.array([0.03, -0.04, 0.0])  # 5 cm estimate error
    m = evaluate(sc, Recording(t, p, est_t_s=t[::10], est_pos_ned_m=est[::10]), b)
    assert m.passed, m.to_dict()
    s = m.stats
    climb = 1.3 - GEAR_M
    legs = r.length_m()
    assert s["path_length_m"] == pytest.approx(2 * climb + legs, abs=0.02)
    holds = sum(w.hold_s for w in r.waypoints)
    assert s["duration_s"] == pytest.approx(2 * climb / 0.5 + legs / 0.5 + holds, abs=0.05)
    assert s["position_error_max_m"] < 1e-6 and s["waypoints_reached"] == 4
    assert s["estimate_error_max_m"] == pytest.approx(0.05, abs=1e-9)
    assert s["final_offset_m"] == pytest.approx(0.0, abs=1e-9) and s["floors_visited"] == [0]


def test_deviation_is_measured_and_fails(lab):
    sc, b = lab
    r = sc.route(b)

    def bump(t, p):  # 0.3 m east while flying the first leg north (x 4.5..5.5)
        return np.array([0.0, 0.3 if 4.5 < p[0] < 5.5 and abs(p[1] - 3.0) < 1e-9 else 0.0, 0.0])

    t, p = fly_route(r, offset=bump)
    m = evaluate(sc, Recording(t, p), b)
    res = {x.name: x for x in m.results}
    assert res["max_position_error_m"].value == pytest.approx(0.3, abs=1e-4) and not res["max_position_error_m"].passed
    assert not res["max_estimate_error_m"].passed and "no estimate" in res["max_estimate_error_m"].detail
    assert res["all_items_reached"].passed and res["return_to_start_within_m"].passed


def test_missed_waypoint_collision_and_no_return(lab):
    sc, b = lab
    r = sc.route(b)
    t, p = fly_route(r, stop_after=1)  # hovers at waypoint 1 until the recording ends
    events = [{"t_s": 5.0, "event": "collision", "type": "collision", "kind": "wall"}]
    m = evaluate(sc, Recording(t, p, events=events), b)
    res = {x.name: x for x in m.results}
    assert not m.passed
    assert not res["all_items_reached"].passed and res["all_items_reached"].value == "2/4"
    assert "waypoint 2" in res["all_items_reached"].detail and "probe.yaml:11" in res["all_items_reached"].detail
    assert not res["no_collision"].passed and res["no_collision"].value == 1 and "wall" in res["no_collision"].detail
    assert not res["return_to_start_within_m"].passed and "still flying" in res["return_to_start_within_m"].detail
    # landing 0.3 m beside the start: the distance is the offset
    t2, p2 = fly_route(r)
    p2[-150:, 1] += 0.3
    m2 = evaluate(sc, Recording(t2, p2), b)
    ret = {x.name: x for x in m2.results}["return_to_start_within_m"]
    assert ret.value == pytest.approx(0.3, abs=1e-4) and not ret.passed


def test_never_took_off(lab):
    sc, b = lab
    t = np.arange(0, 10, 0.01)
    p = np.tile([4.0, 3.0, -GEAR_M], (len(t), 1))
    m = evaluate(sc, Recording(t, p), b)
    res = {x.name: x for x in m.results}
    assert not any(x.passed for x in (res["max_duration_s"], res["return_to_start_within_m"], res["all_items_reached"]))
    assert "never took off" in res["max_duration_s"].detail
    assert m.stats["path_length_m"] == 0.0


def test_floors_visited_and_path_length_in_two_floors():
    sc = load_scenario("two_floor_return", check=False)
    b = load_scenario_building(sc)
    t, p = fly_route(sc.route(b), speed_m_s=1.0, rate_hz=20.0)
    m = evaluate(sc, Recording(t, p), b)
    assert m.stats["floors_visited"] == [0, 1]
    res = {x.name: x for x in m.results}
    assert res["floors_visited"].passed and res["all_items_reached"].passed and res["return_to_start_within_m"].passed
    climb = 1.3 - GEAR_M
    assert m.stats["path_length_m"] == pytest.approx(sc.route(b).length_m() + 2 * climb, abs=0.05)
    # the same flight without going up misses floor 1
    low = p.copy()
    low[:, 2] = np.maximum(low[:, 2], -1.3)
    m2 = evaluate(sc, Recording(t, low), b)
    fv = {x.name: x for x in m2.results}["floors_visited"]
    assert not fv.passed and "[1]" in fv.detail


def test_distance_to_polyline_analytic():
    poly = np.array([[0.0, 0, 0], [2, 0, 0], [2, 2, 0]])
    pts = np.array([[1.0, 0.5, 0], [3.0, 1.0, 0], [-1.0, 0, 0], [2.0, 3.0, 1.0]])
    assert distance_to_polyline(pts, poly) == pytest.approx([0.5, 1.0, 1.0, math.sqrt(2)])
    assert distance_to_polyline(pts[:1], poly[:1]) == pytest.approx([math.hypot(1.0, 0.5)])


def test_recording_refuses_bad_shapes():
    with pytest.raises(ValueError, match="truth needs"):
        Recording(np.zeros(3), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="must not decrease"):
        Recording(np.array([0.0, 1.0, 0.5]), np.zeros((3, 3)))
