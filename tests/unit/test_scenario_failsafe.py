"""The scenario's ``planner`` key (COM_OBS_AVOID) and the failsafe-run expectations of
``mission.scenario_failsafe`` on synthetic flights: a companion killed mid-mission, the autopilot's
STATUSTEXT sequence with simulated times, the truth of the descent. Each expectation is shown to
fail when its part of the sequence is missing, late or wrong."""

import numpy as np
import pytest

from floorhop.errors import ConfigError
from mission.evaluation import Recording, evaluate
from mission.scenario_failsafe import (MAX_DRIFT_M, TIMING_MARGIN_S, FailsafeSetup, KillRecord, evaluate_failsafe,
                                       events_markdown, failsafe_markdown)
from mission.scenario_file import list_scenarios, load_scenario, load_scenario_building, parse_scenario

SCENARIO = """\
name: kill_lab
building: lab
start: {north_m: 4.0, east_m: 3.0, floor: 0, yaw_deg: 0}
flight: mission
%s
mission:
  frame: local_ned
  acceptance_m: 0.15
  waypoints:
    - {north_m: 4.0, east_m: 3.0, height_m: 1.2, hold_s: 1}
    - {north_m: 6.0, east_m: 3.0, height_m: 1.2}
    - {north_m: 6.0, east_m: 4.5, height_m: 1.2}
expect:
  all_items_reached: true
  no_collision: true
  return_to_start_within_m: 0.1
"""


# --- planner ------------------------------------------------------------------------------------------
def test_planner_defaults_to_the_autopilot_and_companion_sets_com_obs_avoid():
    sc = parse_scenario(SCENARIO % "")
    assert sc.planner == "autopilot" and sc.autopilot_params() == {"COM_OBS_AVOID": 0}
    sc = parse_scenario(SCENARIO % "planner: companion")
    assert sc.planner == "companion" and sc.autopilot_params() == {"COM_OBS_AVOID": 1}
    assert parse_scenario(SCENARIO % "planner: autopilot").autopilot_params() == {"COM_OBS_AVOID": 0}


@pytest.mark.parametrize("line,why", [
    ("planner: px4", "planner must be one of autopilot, companion (got 'px4')"),
    ("planner: 1", "planner must be a non-empty text (got '1')"),
    ("planner: [companion]", "planner must be a non-empty text"),
])
def test_a_bad_planner_is_refused_with_its_line(line, why):
    with pytest.raises(ConfigError) as e:
        parse_scenario(SCENARIO % line, "kill_lab.yaml")
    assert str(e.value).startswith("kill_lab.yaml:5: scenario: ") and why in str(e.value), str(e.value)


def test_companion_planner_needs_a_mission_flight():
    text = (SCENARIO % "planner: companion").replace("flight: mission", "flight: offboard")
    with pytest.raises(ConfigError, match=r"kill_lab.yaml:5: scenario: planner: companion needs flight: mission"):
        parse_scenario(text, "kill_lab.yaml")


def test_no_shipped_scenario_uses_the_companion_planner_yet():
    assert list_scenarios()
    for name in list_scenarios():
        assert load_scenario(name, check=False).planner == "autopilot", name


# --- failsafe run -------------------------------------------------------------------------------------
T_KILL = 6.0  # s: the companion dies here, after item 2 (the first leg's end)


@pytest.fixture(scope="module")
def lab_case():
    sc = parse_scenario(SCENARIO % "")
    return sc, load_scenario_building(sc)


def flight(t_kill=T_KILL, drift_m=0.0, descend_at=1.0, collide=False, total_s=14.0):
    """Truth at 100 Hz: climb 0-2 s to 1.2 m over (4, 3), fly north at 0.5 m/s from 3 s, the companion
    dies at ``t_kill``; the vehicle stops there, drifts east ``drift_m`` and descends at 0.5 m/s from
    ``t_kill + descend_at`` until on the floor (centre of mass 0.1 m up)."""
    t = np.arange(0.0, total_s, 0.01)
    p = np.zeros((len(t), 3))
    p[:, 0], p[:, 1] = 4.0, 3.0
    z = -0.1 - 1.1 * np.clip(t / 2.0, 0.0, 1.0)
    north = 4.0 + 0.5 * np.clip(t - 3.0, 0.0, t_kill - 3.0)
    p[:, 0] = north
    after = t > t_kill
    p[after, 1] += drift_m * np.clip((t[after] - t_kill) / 2.0, 0.0, 1.0)
    down = t > t_kill + descend_at
    z[down] = np.minimum(-0.1, -1.2 + 0.5 * (t[down] - t_kill - descend_at))
    p[:, 2] = z
    events = [{"t_s": t_kill + 3.0, "event": "collision", "kind": "wall"}] if collide else []
    est_t = np.arange(0.5, t_kill, 0.05)
    est = np.stack([np.interp(est_t, t, p[:, k]) for k in range(3)], 1)
    return Recording(t, p, est_t_s=est_t, est_pos_ned_m=est, events=events)


def timeline(t_kill=T_KILL, vision_after=0.41, hold=True, land_after_hold=0.6, land_mode="Descend", disarm=True,
             reached_late=False):
    tl = [{"t_sim_s": 2.3, "kind": "item_reached", "seq": 0}, {"t_sim_s": 2.3, "kind": "statustext", "text": "Mission item 0 reached"},
          {"t_sim_s": 5.9, "kind": "item_reached", "seq": 1}]
    tv = t_kill + vision_after
    tl.append({"t_sim_s": tv, "kind": "statustext", "text": "Vision lost: holding", "severity": 2})
    if hold:
        tl.append({"t_sim_s": tv, "kind": "statustext", "text": "Mode: Hold"})
    if land_mode:
        tl.append({"t_sim_s": tv + land_after_hold, "kind": "statustext", "text": f"Mode: {land_mode}"})
    tl.append({"t_sim_s": t_kill + 2.0, "kind": "statustext", "text": "Companion computer lost"})
    if reached_late:
        tl.append({"t_sim_s": tv + 0.5, "kind": "item_reached", "seq": 2})
    if disarm:
        tl.append({"t_sim_s": t_kill + 7.0, "kind": "statustext", "text": "Disarmed automatically after landing"})
    return tl


def judge(lab_case, rec, tl, setup=FailsafeSetup(), killed=True, disarmed=True):
    sc, b = lab_case
    base = evaluate(sc, rec, b)
    kill = KillRecord(T_KILL if killed else None, "after mission item 1 was reached")
    m = evaluate_failsafe(sc, rec, b, base, kill, setup, tl, 5, disarmed)
    return m, {r.name: r for r in m.results}


def test_a_correct_failsafe_sequence_passes_and_the_mission_expectations_are_not_checked(lab_case):
    rec = flight()
    m, r = judge(lab_case, rec, timeline())
    assert m.passed, [(x.name, x.value, x.detail) for x in m.results if not x.passed]
    assert set(r) == {"companion_killed", "vision_loss_detected", "failsafe_hold", "failsafe_land", "landed_and_disarmed",
                      "max_failsafe_drift_m", "mission_interrupted", "no_collision"}
    assert r["vision_loss_detected"].value == pytest.approx(0.41)
    assert r["failsafe_land"].value == pytest.approx(1.01) and "Descend 0.60 s after the hold" in r["failsafe_land"].detail
    assert r["landed_and_disarmed"].value == "(5.50, 3.00)"  # stopped where it was at the kill: 4 + 0.5 * 3 s
    assert r["mission_interrupted"].value == "2 of 5 items reached"
    fs = m.stats["failsafe"]
    assert fs["t_kill_s"] == T_KILL and fs["t_hold_s"] == pytest.approx(6.41) and fs["land_mode"] == "Descend"
    assert fs["t_companion_heartbeat_lost_s"] == pytest.approx(8.0)
    assert fs["t_landed_s"] == pytest.approx(T_KILL + 1.0 + 1.1 / 0.5, abs=0.02)  # 1.1 m down at 0.5 m/s
    assert sorted(m.stats["not_checked"]) == ["all_items_reached", "return_to_start_within_m"]
    md = failsafe_markdown(m.stats)
    for s in ("companion killed (SIGKILL) at t = 6.00 s, after mission item 1 was reached",
              "vision loss detected by the autopilot: t = 6.41 s (kill +0.41 s)", "failsafe HOLD: t = 6.41 s",
              "failsafe DESCEND: t = 7.01 s", "at (5.50, 3.00) m", "no collision after the kill",
              "mission not completed: 2 of 5 items reached", "disarmed: t = 13.00 s"):
        assert s in md, (s, md)
    ev = events_markdown(timeline())
    assert "| 6.41 | Vision lost: holding |" in ev and "item_reached" not in ev
    assert "Failsafes (severity critical): Vision lost: holding at t = 6.41 s." in ev  # the only critical one
    assert "Failsafes" not in events_markdown([{"t_sim_s": 1.0, "kind": "statustext", "text": "Armed", "severity": 6}])
    assert events_markdown([]) == ""


@pytest.mark.parametrize("case,failing", [
    (dict(tl=dict(vision_after=0.4 + TIMING_MARGIN_S + 0.2)), {"vision_loss_detected"}),
    (dict(tl=dict(hold=False)), {"failsafe_hold", "failsafe_land"}),
    (dict(tl=dict(land_after_hold=2.0 + TIMING_MARGIN_S + 0.3, land_mode="Land")), {"failsafe_land"}),
    (dict(tl=dict(land_mode=None)), {"failsafe_land"}),
    (dict(tl=dict(reached_late=True)), {"mission_interrupted"}),
    (dict(tl=dict(disarm=False), disarmed=False), {"landed_and_disarmed"}),
    (dict(rec=dict(drift_m=MAX_DRIFT_M + 0.3)), {"max_failsafe_drift_m"}),
    (dict(rec=dict(collide=True)), {"no_collision"}),
    (dict(rec=dict(descend_at=30.0)), {"landed_and_disarmed"}),  # still hovering at the end
])
def test_each_failsafe_expectation_fails_on_its_own_fault(lab_case, case, failing):
    rec = flight(**case.get("rec", {}))
    m, r = judge(lab_case, rec, timeline(**case.get("tl", {})), disarmed=case.get("disarmed", True))
    assert {k for k, x in r.items() if not x.passed} == failing, [(x.name, x.value, x.detail) for x in m.results]
    assert not m.passed


def test_land_action_expects_land_at_the_vision_loss_and_no_hold(lab_case):
    setup = FailsafeSetup(vis_loss_act=2)
    m, r = judge(lab_case, flight(), timeline(hold=False, land_after_hold=0.0, land_mode="Land"), setup)
    assert m.passed and "failsafe_hold" not in r and r["failsafe_land"].limit == pytest.approx(TIMING_MARGIN_S)
    m, r = judge(lab_case, flight(), timeline(hold=True, land_after_hold=1.0, land_mode="Land"), setup)
    assert not r["failsafe_land"].passed  # landing 1 s after the loss is not "land at once"


def test_a_run_where_the_companion_was_never_killed_fails_and_says_so(lab_case):
    m, r = judge(lab_case, flight(), [], killed=False)
    assert not m.passed and not r["companion_killed"].passed and "never killed" in r["companion_killed"].detail
    assert "never killed" in failsafe_markdown(m.stats)


def test_setup_from_params_uses_defaults_for_missing_values():
    s = FailsafeSetup.from_params({"FH_VIS_LOSS_ACT": 3, "FH_VIS_HOLD_T": 5.0, "FH_CMP_LOSS_T": None}, 0.3)
    assert (s.vis_loss_act, s.vis_hold_s, s.ev_timeout_s, s.cmp_loss_s) == (3, 5.0, 0.3, 2.0)
