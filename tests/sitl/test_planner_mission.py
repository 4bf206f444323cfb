"""Issue 7, end to end: AUTO.MISSION flown along the companion's planned path (PX4 1.11-1.14
obstacle avoidance over TRAJECTORY_REPRESENTATION_WAYPOINTS).

The REAL processes (``floorhop sim --lockstep --speed 1`` in the lab, ``floorhop companion
--lockstep`` with online SLAM and the planning server on, told its take-off spot) and MAVSDK 4.x
as the ground station (``mission/mavsdk_client.py``): EKF2 on vision, COM_OBS_AVOID = 1 through
the param plugin, a mission uploaded, armed, started.

GIVEN the lab's partition (north 3..5 m at east 4.5 m, 1.5 m high: a wall at the 1.2 m flight
      height) and a mission take-off at (4, 3) -> item A (4, 5.4) behind the partition -> back to
      (4, 3) -> land, whose straight legs both cut through the partition
WHEN  the autopilot asks the companion for the path of each leg and flies its answers
THEN  every item is reached (MISSION_ITEM_REACHED for each), the mission ends landed, the
      simulator records no collision, the true track passes the partition round one of its ends
      (never over its line between them), the autopilot never held for lack of an answer, and
      the companion's events and status report the plans (with their planning times), all in
      under 90 s of simulated time.

Part 2, go-to goals in offboard: after a MAVSDK take-off, ``floorhop goto 4.0 5.4 --floor 0`` (the
CLI, over Zenoh) with ``planning.goto.switch_to_offboard=true``
THEN the companion streams setpoints along its path, asks for OFFBOARD, the autopilot flies it
     round the partition without collision, and the CLI exits 0 when the companion reports the
     goal reached.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from tests.sitl import companion_harness as ch

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(600)]
pytest.importorskip("mavsdk")

START_NE = (4.0, 3.0)
ITEM_A = (4.0, 5.4)
HEIGHT_M = 1.2
PARTITION_N = (3.0, 5.0)  # its ends (north, m), at east 4.5 m, 0.1 m thick
PARTITION_E = 4.5


def mission_plan():
    from mission.plan import FRAME_LOCAL_NED, NAV_LAND, NAV_TAKEOFF, NAV_WAYPOINT, MissionPlan, PlanItem

    nan = math.nan
    plan = MissionPlan()
    plan.items = [
        PlanItem(NAV_TAKEOFF, FRAME_LOCAL_NED, [0.0, 0.0, 0.0, 0.0, *START_NE, -HEIGHT_M]),
        PlanItem(NAV_WAYPOINT, FRAME_LOCAL_NED, [1.0, 0.15, 0.0, nan, *ITEM_A, -HEIGHT_M]),
        PlanItem(NAV_WAYPOINT, FRAME_LOCAL_NED, [1.0, 0.15, 0.0, nan, *START_NE, -HEIGHT_M]),
        PlanItem(NAV_LAND, FRAME_LOCAL_NED, [0.0, 0.0, 0.0, nan, *START_NE, nan]),
    ]
    return plan


def start_processes(out, companion_sets=()):
    """The simulator (lab, lockstep, speed 1) and the companion (told its take-off spot)."""
    n = ch.free_port_offset()
    zenoh = f"tcp/127.0.0.1:{7447 + n}"
    sim = ch.Child("sim", ["sim", "--world", "lab", "--seed", "3", "--speed", "1", "--port-offset", str(n),
                           "--out", str(out / "sim"), "--duration", "900", "--quiet", "--lockstep",
                           "--lockstep-timeout", "10", "--zenoh", zenoh,
                           "--set", f"start.north_m={START_NE[0]}", "--set", f"start.east_m={START_NE[1]}",
                           "--set", "start.yaw_deg=0.0", "--set", "output.camera=false"], out / "sim.log")
    time.sleep(1.0)  # the simulator listens on the Zenoh endpoint the companion connects to
    args = ["companion", "--mavlink", f"udpout:127.0.0.1:{14580 + n}", "--zenoh", zenoh, "--lockstep",
            "--out", str(out / "companion"), "--set", f"pipeline.start_north_m={START_NE[0]}",
            "--set", f"pipeline.start_east_m={START_NE[1]}", "--set", "pipeline.start_yaw_deg=0.0"]
    for s in companion_sets:
        args += ["--set", s]
    comp = ch.Child("companion", args, out / "companion.log")
    return n, zenoh, sim, comp


def recordings(out, rec: dict) -> dict:
    rec["truth"] = ch.read_csv(out / "sim" / "truth.csv")
    rec["sim_events"] = ch.read_jsonl(out / "sim" / "events.jsonl")
    rec["events"] = ch.read_jsonl(out / "companion" / "events.jsonl")
    rec["status"] = ch.read_jsonl(out / "companion" / "status.jsonl")
    return rec


def round_the_partition(tr, t0_s: float) -> None:
    """The true track crossed the partition's line only beyond its ends, clear of them."""
    n, e, h, t = tr["north_m"], tr["east_m"], -tr["down_m"], tr["t_s"]
    crossing = (t >= t0_s) & (np.abs(e - PARTITION_E) < 0.1) & (h > 0.3)
    assert crossing.sum() > 0  # it went behind the partition
    gap = np.minimum(np.abs(n[crossing] - PARTITION_N[0]), np.abs(n[crossing] - PARTITION_N[1]))
    outside = (n[crossing] < PARTITION_N[0]) | (n[crossing] > PARTITION_N[1])
    print(f"\nat the partition's line: north {np.unique(np.round(n[crossing], 1)).tolist()} m, "
          f"closest to an end {gap.min():.2f} m")
    assert outside.all()
    assert gap.min() > 0.33  # the airframe's collision radius


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    from mission.mavsdk_client import VehicleClient

    out = tmp_path_factory.mktemp("planner_mission")
    n, zenoh, sim, comp = start_processes(out)
    rec: dict = {"out": out}
    try:
        with VehicleClient(f"udpin://127.0.0.1:{14540 + n}", timeout_s=120.0) as v:
            v.wait_health(timeout_s=180.0)
            params = {"EKF2_HGT_REF": 3, "EKF2_EV_CTRL": 15, "COM_OBS_AVOID": 1}
            for name, value in params.items():
                v.set_param(name, value)
            rec["params"] = {name: v.get_param(name) for name in params}
            plan = mission_plan()
            v.upload_mission(plan)
            v.arm()
            v.start_mission()
            rec["t_start_s"] = v.sim_time_s()
            t_end = time.monotonic() + 400.0
            while time.monotonic() < t_end:
                for c in (sim, comp):
                    assert c.alive(), f"{c.name} exited\n{c.tail()}"
                if v.items_reached() == list(range(len(plan.items))) and not v.armed():
                    break
                if v.sim_time_s() - rec["t_start_s"] > 150.0:
                    break
                time.sleep(0.2)
            rec["t_end_s"] = v.sim_time_s()
            rec["reached"] = v.items_reached()
            rec["armed"] = v.armed()
            rec["texts"] = v.status_texts()
            rec["items"] = len(plan.items)
    finally:
        comp.stop()
        sim.stop()
    return recordings(out, rec)


def test_every_item_reached_and_landed_in_time(flight):
    dur = flight["t_end_s"] - flight["t_start_s"]
    print(f"\nmission with the companion's planner: items reached {flight['reached']} of {flight['items']}, "
          f"{dur:.1f} simulated s, armed at the end {flight['armed']}; params {flight['params']}")
    assert flight["params"]["COM_OBS_AVOID"] == 1
    assert flight["reached"] == list(range(flight["items"]))
    assert not flight["armed"]
    assert dur < 90.0
    assert not any("not answering" in t for t in flight["texts"]), flight["texts"]


def test_no_collision_and_round_the_partition(flight):
    tr = flight["truth"]
    assert [e for e in flight["sim_events"] if e.get("event") == "collision"] == []
    round_the_partition(tr, flight["t_start_s"])
    far = (tr["t_s"] >= flight["t_start_s"]) & (-tr["down_m"] > 0.9)
    assert np.hypot(tr["north_m"][far] - ITEM_A[0], tr["east_m"][far] - ITEM_A[1]).min() < 0.2  # item A itself was flown to


def test_companion_reports_its_plans(flight):
    plans = [ev for ev in flight["events"] if ev.get("event") == "planner_plan"]
    failed = [ev for ev in flight["events"] if ev.get("event") == "planner_plan_failed"]
    st = [s["planning"]["mission"] for s in flight["status"] if "planning" in s]
    ms = [p["plan_ms"] for p in plans]
    print(f"\ncompanion plans: {len(plans)} (failed {len(failed)}, replans {st[-1]['replans'] if st else '?'}), "
          f"planning times {np.round(ms, 1).tolist()} ms, configuration space {np.round([p['cspace_ms'] for p in plans], 1).tolist()} ms; "
          f"path lengths {np.round([p['path_length_m'] for p in plans], 2).tolist()} m")
    assert len(plans) >= 3  # take-off, A, back
    assert any(p["path_points"] >= 3 for p in plans)  # a leg that is not a straight line
    assert st and st[-1]["answers"] > 50 and st[-1]["plans"] + st[-1]["preplans_used"] >= 3  # a leg may be planned ahead
    assert sum(bool(p.get("planned_ahead")) for p in plans) == st[-1]["preplans_used"]


# --- go-to goal in offboard (issue 7, part 2) ----------------------------------------------------
@pytest.fixture(scope="module")
def goto_flight(tmp_path_factory):
    """Take off with MAVSDK (AUTO.TAKEOFF, then HOLD), then ``floorhop goto 4.0 5.4 --floor 0
    --height 1.2 --wait 150`` (the CLI, over Zenoh) with the companion set to ask for OFFBOARD
    itself; land with MAVSDK once the CLI reports the goal reached."""
    from mavsdk.plugins.telemetry import FlightMode

    from mission.mavsdk_client import VehicleClient

    out = tmp_path_factory.mktemp("planner_goto")
    n, zenoh, sim, comp = start_processes(out, ("planning.goto.switch_to_offboard=true",))
    rec: dict = {"modes": set()}
    try:
        with VehicleClient(f"udpin://127.0.0.1:{14540 + n}", timeout_s=120.0) as v:
            v.wait_health(timeout_s=180.0)
            for name, value in {"EKF2_HGT_REF": 3, "EKF2_EV_CTRL": 15}.items():
                v.set_param(name, value)
            home_down = float(v.position_ned()[2])
            v.arm()
            v.takeoff(HEIGHT_M + home_down)
            v.wait_until("take-off", lambda: abs(v.position_ned()[2] + HEIGHT_M) < 0.1
                         and v.telemetry.flight_mode() == FlightMode.HOLD, 120.0)
            rec["t_start_s"] = v.sim_time_s()
            cli = ch.Child("goto", ["goto", str(ITEM_A[0]), str(ITEM_A[1]), "--floor", "0", "--height", str(HEIGHT_M),
                                    "--id", "behind-partition", "--zenoh", zenoh, "--wait", "150"], out / "goto.log")
            while cli.alive():
                rec["modes"].add(v.telemetry.flight_mode())
                for c in (sim, comp):
                    assert c.alive(), f"{c.name} exited\n{c.tail()}"
                time.sleep(0.2)
            rec["cli_rc"] = cli.stop()
            rec["cli_out"] = cli.tail(10)
            rec["t_goal_s"] = v.sim_time_s()
            rec["position_ned"] = v.position_ned()
            rec["mode_at_goal"] = v.telemetry.flight_mode()
            v.land()  # out of OFFBOARD first, then cancel the goal (the stream stops)
            cancel = ch.Child("goto", ["goto", "--cancel", "--zenoh", zenoh], out / "goto_cancel.log")
            rec["cancel_rc"] = cancel.proc.wait(60.0)
            v.wait_landed(120.0)
    finally:
        comp.stop()
        sim.stop()
    return recordings(out, rec)


def test_goto_goal_flown_in_offboard_round_the_partition(goto_flight):
    from mavsdk.plugins.telemetry import FlightMode

    g = goto_flight
    print(f"\ngoto: CLI exit {g['cli_rc']}, {g['t_goal_s'] - g['t_start_s']:.1f} simulated s, at "
          f"{np.round(g['position_ned'], 2).tolist()}, mode {g['mode_at_goal']}\n{g['cli_out']}")
    assert g["cli_rc"] == 0, g["cli_out"]  # the companion reported the goal reached
    assert g["cancel_rc"] == 0
    assert g["mode_at_goal"] == FlightMode.OFFBOARD and FlightMode.OFFBOARD in g["modes"]
    assert np.linalg.norm(g["position_ned"] - [ITEM_A[0], ITEM_A[1], -HEIGHT_M]) < 0.25
    assert [e for e in g["sim_events"] if e.get("event") == "collision"] == []
    round_the_partition(g["truth"], g["t_start_s"])
    ev = [e["event"] for e in g["events"]]
    assert "goto" in ev and "goto_reached" in ev and "planner_plan" in ev and "goto_cancelled" in ev
    assert ev.count("goto_offboard_requested") == 1  # and not again when the ground station landed it
    st = [s["planning"]["goto"] for s in g["status"] if "goto" in s.get("planning", {})]
    assert any(x["in_offboard"] for x in st) and st[-1]["reached"] == 1 and st[-1]["setpoints"] > 100
    assert st[-1]["state"] == "cancelled"
