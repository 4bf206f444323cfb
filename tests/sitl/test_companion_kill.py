"""The companion killed in the middle of a mission (``floorhop fly --kill-companion-after-item K``):
the autopilot detects the vision loss, holds, lands as FH_VIS_LOSS_ACT / FH_VIS_HOLD_T say, hits
nothing, disarms, and the report says what happened, in simulated seconds.

One flight of the real processes (``floorhop sim`` in lockstep, ``floorhop companion``, MAVSDK): a
short lab mission whose companion is SIGKILLed as soon as mission item 3 (the end of the first leg)
is reached, while the vehicle turns onto the next leg. Judged from ``metrics.json``, ``report.md``,
``flight.json`` (the autopilot's STATUSTEXT with its clock) and the simulator's truth and events.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from mission.scenario_failsafe import MAX_DRIFT_M, TIMING_MARGIN_S

pytestmark = pytest.mark.sitl

KILL_AFTER_ITEM = 3  # 0 take-off, 1 DO_CHANGE_SPEED, 2 the hover over the start, 3 the end of the first leg
KILL_LAB = """\
name: kill_lab
description: a short lab mission whose companion dies on the way
building: lab
start: {north_m: 4.0, east_m: 3.0, floor: 0, yaw_deg: 0}
flight: mission
mission:
  frame: local_ned
  speed_m_s: 0.5
  acceptance_m: 0.15
  end: land
  waypoints:
    - {north_m: 4.0, east_m: 3.0, height_m: 1.2, hold_s: 1}
    - {north_m: 5.5, east_m: 2.6, height_m: 1.2}
    - {north_m: 7.0, east_m: 3.6, height_m: 1.2}
    - {north_m: 6.0, east_m: 5.2, height_m: 1.2}
expect:
  max_position_error_m: 0.25
  return_to_start_within_m: 0.2
  all_items_reached: true
  no_collision: true
  max_duration_s: 90
"""
FAILSAFE_EXPECTATIONS = {"companion_killed", "vision_loss_detected", "failsafe_hold", "failsafe_land",
                         "landed_and_disarmed", "max_failsafe_drift_m", "mission_interrupted", "no_collision"}


@pytest.fixture(scope="module")
def killed_run(tmp_path_factory):
    d = tmp_path_factory.mktemp("kill")
    sc = d / "kill_lab.yaml"
    sc.write_text(KILL_LAB)
    out = d / "report"
    offset = 24000 + 10 * (os.getpid() % 500)
    env = dict(os.environ, MAVLINK20="1")
    p = subprocess.run([sys.executable, "-m", "floorhop", "fly", str(sc), "--out", str(out), "--port-offset", str(offset),
                        "--no-camera", "--kill-companion-after-item", str(KILL_AFTER_ITEM), "--record-inputs"],
                       capture_output=True, text=True, timeout=600, env=env)
    return p, out


def _truth(out: Path):
    a = np.loadtxt(out / "sim" / "truth.csv", delimiter=",", skiprows=1, usecols=(0, 1, 2, 3), ndmin=2)
    return a[:, 0], a[:, 1:4]


def test_the_failsafe_run_passes_its_expectations(killed_run):
    p, out = killed_run
    assert p.returncode == 0, p.stdout + p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["passed"] and m["stats"]["run"] == "failsafe"
    assert set(m["expectations"]) == FAILSAFE_EXPECTATIONS  # not the mission's: it was interrupted by design
    assert all(e["passed"] for e in m["expectations"].values()), m["expectations"]
    assert "all_items_reached" in m["stats"]["not_checked"]
    flight = json.loads((out / "flight.json").read_text())
    assert flight["exit_codes"]["sim"] == 0 and "companion" not in flight["exit_codes"]  # killed, not stopped
    assert flight["kill"]["trigger"] == f"after mission item {KILL_AFTER_ITEM} was reached"
    from companion.input_record_io import read_inputs  # the SIGKILLed companion's input recording reads back
    assert sum(1 for s in read_inputs(out / "companion" / "inputs.bin") if type(s).__name__ == "SweptScanSample") > 100


def test_the_autopilot_detects_the_loss_holds_then_lands_as_its_parameters_say(killed_run):
    _, out = killed_run
    m = json.loads((out / "metrics.json").read_text())
    fs = m["stats"]["failsafe"]
    setup = fs["setup"]
    assert setup["vis_loss_act"] == 1  # hold, then land after FH_VIS_HOLD_T
    flight = json.loads((out / "flight.json").read_text())
    tl = [e for e in flight["timeline"] if e["kind"] == "statustext" and e["t_sim_s"] is not None]
    reached = {e["seq"]: e["t_sim_s"] for e in flight["timeline"] if e["kind"] == "item_reached"}
    tk = fs["t_kill_s"]
    # the kill follows the MISSION_ITEM_REACHED it waited for closely in simulated time (polled every
    # 20 ms of wall time; room for a busy machine that does not schedule the ground station at once)
    assert 0.0 <= tk - reached[KILL_AFTER_ITEM] <= 0.5
    texts_after = [(e["t_sim_s"] - tk, e["text"]) for e in tl if e["t_sim_s"] >= tk - 0.05]
    vision = next(dt for dt, s in texts_after if s.startswith("Vision lost"))
    hold = next(dt for dt, s in texts_after if s == "Mode: Hold")
    land = next(dt for dt, s in texts_after if s in ("Mode: Land", "Mode: Descend"))
    disarm = next(dt for dt, s in texts_after if s.startswith("Disarmed"))
    print(f"\nkill t={tk:.2f} s: {texts_after}")
    # EKF vision timeout after the last pose arrived (the last pose is at most one companion period before the kill)
    assert setup["ev_timeout_s"] - 0.15 <= vision <= setup["ev_timeout_s"] + TIMING_MARGIN_S
    assert abs(hold - vision) <= 0.05  # HOLD is the reaction to the vision loss
    assert 0.0 < land - hold <= setup["vis_hold_s"] + TIMING_MARGIN_S  # then a landing, no later than FH_VIS_HOLD_T
    assert land < disarm
    assert fs["t_disarm_s"] == pytest.approx(tk + disarm, abs=1e-6)
    # no further mission item once vision was lost
    assert all(t <= tk + vision for seq, t in reached.items())
    assert max(reached) == KILL_AFTER_ITEM


def test_the_vehicle_lands_near_where_the_companion_died_and_hits_nothing(killed_run):
    _, out = killed_run
    m = json.loads((out / "metrics.json").read_text())
    fs = m["stats"]["failsafe"]
    t, p = _truth(out)
    k = int(np.searchsorted(t, fs["t_kill_s"]))
    drift = np.hypot(*(p[k:, :2] - p[k, :2]).T)
    assert drift.max() < MAX_DRIFT_M and drift.max() == pytest.approx(fs["drift_max_m"], abs=1e-6)
    assert p[k:, 2].min() > p[k, 2] - 0.15  # never climbs away
    assert p[-1, 2] == pytest.approx(-0.1, abs=0.03)  # on the floor (centre of mass at the gear height)
    assert np.hypot(*(p[-1, :2] - np.array(fs["landed_ned_m"][:2]))) < 1e-3
    events = [json.loads(s) for s in (out / "sim" / "events.jsonl").read_text().splitlines() if s.strip()]
    assert not [e for e in events if e.get("event") == "collision"], events
    # the mission was not completed: the truth never came near the next waypoints (7.0, 3.6), (6.0, 5.2)
    assert np.hypot(p[:, 0] - 7.0, p[:, 1] - 3.6).min() > 0.5 and np.hypot(p[:, 0] - 6.0, p[:, 1] - 5.2).min() > 0.5


def test_the_report_says_what_happened(killed_run):
    _, out = killed_run
    md = (out / "report.md").read_text()
    m = json.loads((out / "metrics.json").read_text())
    fs = m["stats"]["failsafe"]
    for s in (f"companion killed (SIGKILL) at t = {fs['t_kill_s']:.2f} s, after mission item {KILL_AFTER_ITEM} was reached",
              f"vision loss detected by the autopilot: t = {fs['t_vision_lost_s']:.2f} s",
              f"failsafe HOLD: t = {fs['t_hold_s']:.2f} s",
              f"failsafe {fs['land_mode'].upper()}: t = {fs['t_land_mode_s']:.2f} s",
              f"at ({fs['landed_ned_m'][0]:.2f}, {fs['landed_ned_m'][1]:.2f}) m",
              "no collision after the kill", "mission not completed", "disarmed: t = ",
              "## Autopilot events (STATUSTEXT)", "Vision lost: holding"):
        assert s in md, (s, md)
    assert "**PASS**" in md
