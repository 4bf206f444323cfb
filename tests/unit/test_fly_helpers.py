"""``floorhop fly``'s pieces that need no processes: the event timeline the MAVSDK client builds from
MAVLink messages (stamped with the autopilot's clock), the kill triggers of a failsafe run, the
scenario's parameters (``planner: companion`` -> COM_OBS_AVOID) set and read back, and the
refusals of impossible option combinations."""

import argparse
import json
import random
import socket
from types import SimpleNamespace

import pytest

from floorhop.errors import FloorhopError, LinkError
from mission import fly, processes
from mission.mavsdk_client import VehicleClient
from mission.processes import CRASH_GRACE_S, OUTSIDE_MARGIN_M, FlightSupervisor
from mission.scenario_file import parse_scenario

SCENARIO = """\
name: s
building: lab
start: {north_m: 4.0, east_m: 3.0}
flight: %s
%s
mission:
  waypoints:
    - {north_m: 4.0, east_m: 3.0, height_m: 1.2}
"""


def msg(comp=1, **fields):
    return SimpleNamespace(component_id=comp, fields_json=json.dumps(fields))


# --- the client's timeline ----------------------------------------------------------------------------
def test_events_are_stamped_with_the_newest_autopilot_time():
    v = VehicleClient("udpin://127.0.0.1:1")
    assert v.sim_time_s() != v.sim_time_s()  # NaN before any stream message
    v._on_statustext_direct(msg(severity=6, text="Home set", id=0, chunk_seq=0), None)
    v._on_timed(msg(time_boot_ms=12340, q1=1.0), None)
    v._on_timed(msg(time_boot_ms=12320), None)  # an older message of the other stream: ignored
    v._on_timed(msg(comp=191, time_boot_ms=99000), None)  # not the autopilot
    assert v.sim_time_s() == pytest.approx(12.34)
    v._on_statustext_direct(msg(severity=2, text="Vision lost: holding", id=0, chunk_seq=0), None)
    v._on_item_reached(msg(seq=3), None)
    v._on_timed(msg(time_boot_ms=12360), None)
    v._on_statustext_direct(msg(severity=6, text=[77, 111, 100, 101, 58, 32, 72, 111, 108, 100, 0, 0], id=0,
                                chunk_seq=0), None)
    tl = v.timeline()
    assert [(e["t_sim_s"], e["kind"], e.get("text", e.get("seq"))) for e in tl] == [
        (None, "statustext", "Home set"), (12.34, "statustext", "Vision lost: holding"), (12.34, "item_reached", 3),
        (12.36, "statustext", "Mode: Hold")]
    assert tl[1]["severity"] == 2 and all(e["t_wall_s"] >= 0 for e in tl)
    assert v.items_reached() == [3]
    tl[0]["text"] = "changed"  # a copy
    assert v.timeline()[0]["text"] == "Home set"


def test_a_chunked_statustext_is_joined_and_malformed_messages_change_nothing():
    v = VehicleClient("udpin://127.0.0.1:1")
    v._on_timed(msg(time_boot_ms=1000), None)
    v._on_statustext_direct(msg(severity=4, text="A" * 50, id=7, chunk_seq=0), None)
    v._on_statustext_direct(msg(severity=4, text="BC", id=7, chunk_seq=1), None)
    v._on_statustext_direct(SimpleNamespace(component_id=1, fields_json="{not json"), None)
    v._on_item_reached(msg(other=1), None)
    v._on_timed(msg(time_boot_ms="x"), None)
    assert [e["text"] for e in v.timeline()] == ["A" * 50 + "BC"] and v.items_reached() == []
    assert v.sim_time_s() == pytest.approx(1.0)


# --- kill triggers ------------------------------------------------------------------------------------
class FakeVehicle:
    def __init__(self, reached=(), t=float("nan")):
        self.reached, self.t = list(reached), t
        self.params: dict = {}
        self.sets: list = []

    def items_reached(self):
        return self.reached

    def sim_time_s(self):
        return self.t

    def set_param(self, name, value):
        self.sets.append((name, value))
        self.params[name] = value

    def get_param(self, name):
        return self.params[name]


def args(**kw):
    base = dict(kill_companion_at=None, kill_companion_after_item=None)
    base.update(kw)
    return SimpleNamespace(**base)


def test_kill_after_item_fires_once_that_item_or_a_later_one_was_reached():
    a = args(kill_companion_after_item=3)
    assert fly._kill_trigger(a, FakeVehicle([0, 1, 2]), 0.0, 1.0) == ""
    assert fly._kill_trigger(a, FakeVehicle([0, 1, 2, 3]), 0.0, 1.0) == "after mission item 3 was reached"
    assert fly._kill_trigger(a, FakeVehicle([4]), 0.0, 1.0) == "after mission item 3 was reached"


def test_kill_at_counts_simulated_seconds_from_the_mission_start():
    a = args(kill_companion_at=5.0)
    assert fly._kill_trigger(a, FakeVehicle(t=105.9), 0.0, 101.0) == ""
    assert fly._kill_trigger(a, FakeVehicle(t=106.0), 0.0, 101.0) == "5 s into the mission"
    assert fly._kill_trigger(args(), FakeVehicle([7], t=1e6), 0.0, 0.0) == ""  # not a failsafe run


# --- parameters of the scenario -----------------------------------------------------------------------
def test_companion_planner_sets_and_checks_com_obs_avoid():
    v, result = FakeVehicle(), {"events": []}
    fly._set_params(v, parse_scenario(SCENARIO % ("mission", "planner: companion")), result)
    assert v.sets == [("COM_OBS_AVOID", 1)] and result["params_set"] == {"COM_OBS_AVOID": 1}
    v, result = FakeVehicle(), {"events": []}
    fly._set_params(v, parse_scenario(SCENARIO % ("mission", "")), result)
    assert v.sets == [] and "params_set" not in result  # the autopilot's own value is left alone


def test_a_parameter_the_autopilot_does_not_keep_is_an_error():
    class Stubborn(FakeVehicle):
        def get_param(self, name):
            return 0

    with pytest.raises(LinkError, match="COM_OBS_AVOID: set 1, the autopilot reports 0"):
        fly._set_params(Stubborn(), parse_scenario(SCENARIO % ("mission", "planner: companion")), {"events": []})


def parsed(*argv):
    p = argparse.ArgumentParser()
    fly.add_arguments(p)
    return p.parse_args(list(argv))


def test_option_combinations_that_cannot_fly_are_refused_before_anything_starts(tmp_path):
    sc = tmp_path / "s.yaml"
    sc.write_text(SCENARIO % ("mission", "planner: companion"))
    with pytest.raises(FloorhopError, match="planner: companion needs the companion"):
        fly.run(parsed(str(sc), "--mocap", "--out", str(tmp_path / "o")))
    with pytest.raises(FloorhopError, match="needs the companion: not with --mocap"):
        fly.run(parsed(str(sc), "--mocap", "--kill-companion-after-item", "2", "--out", str(tmp_path / "o")))
    off = tmp_path / "off.yaml"
    off.write_text(SCENARIO % ("offboard", ""))
    with pytest.raises(FloorhopError, match="for mission flights"):
        fly.run(parsed(str(off), "--kill-companion-at", "3", "--out", str(tmp_path / "o")))
    for k in ("-1", "2"):  # items 0 take-off, 1 the waypoint, 2 land
        with pytest.raises(FloorhopError, match=rf"--kill-companion-after-item {k}: the mission has items 0..2"):
            fly.run(parsed(str(sc), "--kill-companion-after-item", k, "--out", str(tmp_path / "o")))
    with pytest.raises(SystemExit):  # one way to kill at a time
        parsed(str(sc), "--kill-companion-at", "3", "--kill-companion-after-item", "2")
    assert not (tmp_path / "o").exists()


def test_ports_in_use_are_refused_before_anything_starts(tmp_path):
    # another process holds the flight's onboard port and its Zenoh port: the flight is refused at
    # once, naming them, instead of the simulator failing to bind and the client waiting 120 s
    sc = tmp_path / "s.yaml"
    sc.write_text(SCENARIO % ("mission", ""))
    for _ in range(50):
        n = 50 * random.randrange(100, 600)
        if not fly.busy_ports(n):
            break
    assert not fly.busy_ports(n)
    u = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    t = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    try:
        u.bind(("127.0.0.1", 14580 + n))
        t.bind(("127.0.0.1", 7447 + n))
        assert fly.busy_ports(n) == [f"{14580 + n} (simulator onboard link, udp)", f"{7447 + n} (Zenoh, tcp)"]
        with pytest.raises(LinkError, match=rf"--port-offset {n}: in use by another process: {14580 + n} .*choose another"):
            fly.run(parsed(str(sc), "--port-offset", str(n), "--out", str(tmp_path / "o")))
    finally:
        u.close()
        t.close()
    assert not (tmp_path / "o").exists() and not fly.busy_ports(n)


def test_companion_args_carry_the_start_pose_and_the_scenarios_companion_key(tmp_path):
    from companion import app

    sc = parse_scenario(SCENARIO % ("mission", "companion:\n  slam: {loop_closure: {enabled: true}}\n"
                                    "  odometry.keyframe_distance_m: 0.35"), "s.yaml")
    a = fly.companion_args(sc, 40, "tcp/127.0.0.1:7487", tmp_path)
    assert a[0] == "companion" and a[-8:] == ["--set", "pipeline.start_east_m=3.0", "--set", "pipeline.start_yaw_deg=0.0",
                                              "--set", "slam.loop_closure.enabled=true",
                                              "--set", "odometry.keyframe_distance_m=0.35"]
    # the companion's own command line takes them: what it will fly with
    p = argparse.ArgumentParser()
    app.add_arguments(p)
    cfg = app.build_config(p.parse_args(a[1:]))
    assert cfg.slam.loop_closure.enabled is True and cfg.odometry.keyframe_distance_m == pytest.approx(0.35)
    assert (cfg.pipeline.start_north_m, cfg.pipeline.start_east_m) == (4.0, 3.0)
    assert cfg.mavlink.url == "udpout:127.0.0.1:14620" and cfg.lockstep.enabled is True
    assert cfg.zenoh.connect == ["tcp/127.0.0.1:7487"]


def test_companion_key_is_ignored_with_mocap_and_says_so(tmp_path, monkeypatch, caplog):
    started = []

    class NoChild:
        def __init__(self, name, argv, log_path):
            started.append(name)
            raise RuntimeError("not started in a unit test")

    monkeypatch.setattr(processes, "Child", NoChild)
    sc = tmp_path / "s.yaml"
    sc.write_text(SCENARIO % ("mission", "companion: {slam.loop_closure.enabled: true}"))
    with caplog.at_level("WARNING", logger="mission.fly"), pytest.raises(RuntimeError, match="not started"):
        fly.run(parsed(str(sc), "--mocap", "--out", str(tmp_path / "o")))
    assert started == ["sim"]
    assert "slam.loop_closure.enabled ignored with --mocap" in caplog.text
    events = json.loads((tmp_path / "o" / "flight.json").read_text())["events"]
    assert any("slam.loop_closure.enabled ignored with --mocap" in e["event"] for e in events)


# --- supervision of a running flight ------------------------------------------------------------------
class FakeWatch:
    def __init__(self):
        self.events, self.truth = [], (1.0, (4.0, 3.0, -1.2))

    def new_events(self):
        out, self.events = self.events, []
        return out

    def last_truth(self):
        return self.truth


@pytest.fixture
def lab_building():
    from autopilot_sim.world.building_file import load_building

    return load_building("lab")  # bounds north -0.2..8.2, east -0.2..6.2, elevation -0.3..3.3


def supervised(monkeypatch, building, t_start: float):
    """A FlightSupervisor over a FakeWatch on a wall clock the test sets (``now[0]``, from ``t_start``)."""
    now = [t_start]
    monkeypatch.setattr(processes.time, "monotonic", lambda: now[0])
    w, result = FakeWatch(), {"events": []}
    return now, w, result, FlightSupervisor(w, building, result, t_start=t_start)


def test_a_collision_abandons_the_flight_only_if_the_vehicle_stays_armed(monkeypatch, lab_building):
    now, w, result, sup = supervised(monkeypatch, lab_building, 100.0)
    assert sup.abandon_reason(True, 600.0) == ""
    w.events = [{"t_s": 12.5, "event": "collision", "kind": "wall", "detail": "wall 0.3 m away"}, {"event": "lockstep_timeout"}]
    now[0] = 101.0
    assert sup.abandon_reason(True, 600.0) == ""
    assert [e["event"] for e in result["events"]] == ["collision"] and result["events"][0]["t_sim_s"] == 12.5
    now[0] = 101.0 + CRASH_GRACE_S - 0.1
    assert sup.abandon_reason(True, 600.0) == ""
    now[0] = 101.0 + CRASH_GRACE_S + 0.1
    assert sup.abandon_reason(False, 600.0) == ""  # landed and disarmed after its collision: the flight ends itself
    assert sup.abandon_reason(True, 600.0) == (f"collision (wall) at t=12.50 s, then still armed for {CRASH_GRACE_S:g} s "
                                               "without reaching a mission item")


def test_a_mission_that_flies_on_after_a_collision_is_not_abandoned(monkeypatch, lab_building):
    now, w, _, sup = supervised(monkeypatch, lab_building, 0.0)
    assert sup.abandon_reason(True, 600.0, 2) == ""
    w.events = [{"t_s": 5.0, "event": "collision", "kind": "wall"}]
    assert sup.abandon_reason(True, 600.0, 2) == ""
    now[0] = CRASH_GRACE_S - 1.0
    assert sup.abandon_reason(True, 600.0, 3) == ""  # item 3 reached after the brush: the grace starts again
    now[0] = CRASH_GRACE_S + 1.0
    assert sup.abandon_reason(True, 600.0, 3) == ""
    now[0] = 2 * CRASH_GRACE_S
    assert "without reaching a mission item" in sup.abandon_reason(True, 600.0, 3)


def test_a_fly_away_and_the_timeout_abandon_the_flight(monkeypatch, lab_building):
    now, w, _, sup = supervised(monkeypatch, lab_building, 0.0)
    w.truth = (30.0, (8.2 + OUTSIDE_MARGIN_M - 0.1, 3.0, -1.2))  # inside the margin
    assert sup.abandon_reason(True, 600.0) == ""
    w.truth = (31.0, (8.2 + OUTSIDE_MARGIN_M + 0.1, 3.0, -1.2))
    assert sup.abandon_reason(True, 600.0) == ""  # the truth is looked at once per wall second
    now[0] = 1.0
    assert "left the building at t=31.00 s" in sup.abandon_reason(True, 600.0)
    w.truth = (32.0, (4.0, 3.0, 0.3 + OUTSIDE_MARGIN_M + 0.5))  # fell through the floor
    now[0] = 2.0
    assert "left the building at t=32.00 s" in sup.abandon_reason(True, 600.0)
    w.truth = (33.0, (4.0, 3.0, -1.2))
    now[0] = 3.0
    assert sup.abandon_reason(True, 600.0) == ""
    now[0] = 601.0
    assert sup.abandon_reason(True, 600.0) == "the flight did not finish within 600 s of wall time"


def test_sim_watch_reads_appended_events_and_the_last_complete_truth_line(tmp_path):
    from mission.processes import SimWatch

    w = SimWatch(tmp_path)
    assert w.new_events() == [] and w.last_truth() is None  # nothing recorded yet
    ev = tmp_path / "events.jsonl"
    ev.write_text('{"t_s": 1.0, "event": "collision"}\n{"t_s": 2.0, "ev')
    assert w.new_events() == [{"t_s": 1.0, "event": "collision"}]
    with open(ev, "a") as f:
        f.write('ent": "lockstep_timeout"}\nnot json\n')
    assert w.new_events() == [{"t_s": 2.0, "event": "lockstep_timeout"}]
    assert w.new_events() == []
    (tmp_path / "truth.csv").write_text("t_s,north_m,east_m,down_m\n0.0100,4.0,3.0,-0.1\n0.0200,4.1,3.0,-0.2\n0.03,4.2")
    assert w.last_truth() == (0.02, (4.1, 3.0, -0.2))
