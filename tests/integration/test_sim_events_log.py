"""``events.jsonl`` of ``floorhop sim`` carries every firmware event and STATUSTEXT, stamped with
simulated time, one flushed line each.

- in-process: the real Autopilot + Simulation, the event tap and the app's recorder: a take-off
  and landing leave arming, mode, landed-state and text records at the times the firmware raised
  them, and the MAVLink server still gets every event (through the tap);
- the server's own STATUSTEXT (refusals) are recorded once, not when its rate limit holds them;
- subprocess: ``floorhop sim`` commanded by a pymavlink GCS (arm, take-off) and then SIGKILLed:
  every line of events.jsonl is whole JSON and the firmware's texts are there.
"""

from __future__ import annotations

import json
import math
import signal

import numpy as np
import pytest

from autopilot_sim.app import EventLog, Recorder, build_autopilot, record_server_statustext
from autopilot_sim.config import SimConfig
from autopilot_sim.firmware_events import FirmwareEventTap
from autopilot_sim.simulation import Simulation
from autopilot_sim.world.building_file import load_building
from floorhop.config import load_config
from tests.sitl.conftest import sim_process  # noqa: F401 - the fixture

LAB = ["world=lab", "mocap.enabled=true", "start.north_m=4", "start.east_m=2.5", "output.camera=false",
       "sensors.laser.rate_hz=2"]
AUTO_TAKEOFF, AUTO_LOITER, AUTO_LAND = (4 << 16) | (2 << 24), (4 << 16) | (3 << 24), (4 << 16) | (6 << 24)


def _read(path):
    return [json.loads(ln) for ln in path.read_text().splitlines()]


def test_takeoff_and_landing_events_are_recorded_with_simulated_time(tmp_path):
    cfg = load_config(SimConfig, None, LAB + ["seed=3"])
    building = load_building(cfg.world)
    ap = build_autopilot(cfg, None)
    ap.params().set("COM_DISARM_LAND", 1.0)
    tap = FirmwareEventTap(ap)
    ap.set_origin(building.origin.lat_deg, building.origin.lon_deg, building.origin.alt_m)
    sim = Simulation(cfg, building, firmware=ap)
    rec = Recorder(tmp_path)
    log = EventLog(rec, None)
    log.write_all(tap.collect(sim.t_s))
    server_texts: list[str] = []
    commands: dict[str, float] = {}
    mode_times: list[tuple[float, int]] = []

    def step():
        t_fw = sim.t_s
        sim.step()
        log.write_all(tap.collect(t_fw))
        if ap.commander.custom_mode != (mode_times[-1][1] if mode_times else None):
            mode_times.append((t_fw, ap.commander.custom_mode))
        if sim.steps % 10 == 0:  # the server's 50 Hz status poll
            server_texts.extend(text for text, _ in tap.pop_events())

    while sim.t_s < 3.0:
        step()
    commands["arm"] = sim.t_s
    assert ap.command(sim.t_s, 400, [1.0, 0, 0, 0, 0, 0, 0]).result == 0
    log.write_all(tap.collect(sim.t_s))
    assert ap.command(sim.t_s, 22, [0.0, 0, 0, math.nan, math.nan, math.nan, math.nan]).result == 0
    log.write_all(tap.collect(sim.t_s))
    while ap.commander.custom_mode != AUTO_LOITER and sim.t_s < 20.0:
        step()
    for _ in range(500):
        step()
    commands["land"] = sim.t_s
    assert ap.command(sim.t_s, 21, [0.0] * 4 + [math.nan] * 3).result == 0
    log.write_all(tap.collect(sim.t_s))
    while ap.commander.armed and sim.t_s < 40.0:
        step()
    server_texts.extend(text for text, _ in tap.pop_events())
    rec.close()

    ev = _read(tmp_path / "events.jsonl")
    texts = [e["text"] for e in ev if e["event"] == "statustext"]
    assert all(e["source"] == "firmware" for e in ev if e["event"] == "statustext")
    for t in ("Global origin set", "Home set", "Armed", "Mode: Takeoff", "Mode: Hold", "Mode: Land", "Landing detected",
              "Disarmed automatically after landing"):
        assert any(x.startswith(t) for x in texts), (t, texts)
    # the server got exactly the same texts, in the same order
    assert server_texts == texts
    # stamped with simulated time, in order
    ts = [e["t_s"] for e in ev]
    assert ts == sorted(ts) and ts[-1] <= sim.t_s
    by = {}
    for e in ev:
        key = e.get("text") or e["event"] + ":" + str(e.get("mode", e.get("name", "")))
        by.setdefault(key, e["t_s"])
    assert by["Armed"] == commands["arm"] and by["armed:"] == commands["arm"]
    assert by["Mode: Land"] == commands["land"] and by["mode:AUTO.LAND"] == commands["land"]
    # the mode records match the firmware's own mode changes, step for step
    recorded_modes = [(e["t_s"], e["custom_mode"]) for e in ev if e["event"] == "mode"]
    assert recorded_modes == mode_times[1:]  # [0] is the mode at the start (HOLD)
    assert [e["mode"] for e in ev if e["event"] == "mode"] == ["AUTO.TAKEOFF", "AUTO.LOITER", "AUTO.LAND"]
    landed = [e["name"] for e in ev if e["event"] == "landed_state"]
    assert landed[:2] == ["TAKEOFF", "IN_AIR"] and landed[-1] == "ON_GROUND"
    assert [e["event"] for e in ev if e["event"] in ("armed", "disarmed")] == ["armed", "disarmed"]
    t_disarm = next(e["t_s"] for e in ev if e["event"] == "disarmed")
    t_landed = next(e["t_s"] for e in ev if e.get("text") == "Landing detected")
    assert t_disarm - t_landed == pytest.approx(1.0, abs=0.011)  # COM_DISARM_LAND after the landing


def test_server_statustext_is_recorded_once_per_sent_message(tmp_path):
    from autopilot_sim.mavlink.links import LinkConfig
    from autopilot_sim.mavlink.server import MavlinkServer, MavlinkServerConfig
    from tests.support.fake_autopilot import FakeAutopilot

    links = [LinkConfig(name="gcs", role="gcs", local_port=0, remote_port=0)]
    server = MavlinkServer(FakeAutopilot(), MavlinkServerConfig(links=links)).open()
    try:
        rec = Recorder(tmp_path)
        record_server_statustext(server, EventLog(rec, None))
        server.service(1.0)
        server.statustext("unknown param: FOO")  # sent
        server.statustext("unknown param: FOO")  # held back by the 1 s rate limit
        server.service(2.5)
        server.statustext("unknown param: FOO", 6)  # sent again, as INFO
        rec.close()
    finally:
        server.close()
    ev = [e for e in _read(tmp_path / "events.jsonl") if e["event"] == "statustext"]
    assert [(e["t_s"], e["text"], e["severity"], e["source"]) for e in ev] == [
        (1.0, "unknown param: FOO", 4, "server"), (2.5, "unknown param: FOO", 6, "server")]


@pytest.mark.sitl
def test_killed_sim_leaves_readable_events_with_firmware_texts(sim_process):
    from tests.sitl.conftest import UdpGcs, wait_for
    from tests.support.mavlink_peer import M

    sp = sim_process("--speed", "1", "--mocap", "--quiet")
    gcs = UdpGcs(sp.gcs_port, 18570 + sp.offset).start()
    try:
        path = sp.out / "events.jsonl"
        assert wait_for(lambda: path.exists() and "Home set" in path.read_text(), 40.0), sp.output()[-2000:]

        def armed():
            gcs.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_GCS, M.MAV_AUTOPILOT_INVALID, 0, 0, 0, 3))
            gcs.send(M.MAVLink_command_long_message(1, 1, 400, 0, 1, 0, 0, 0, 0, 0, 0))
            return '"Armed"' in path.read_text()

        assert wait_for(armed, 20.0, 0.3), sp.output()[-2000:]
        gcs.send(M.MAVLink_command_long_message(1, 1, 22, 0, 0, 0, 0, math.nan, math.nan, math.nan, math.nan))
        assert wait_for(lambda: '"Mode: Hold"' in path.read_text(), 20.0), path.read_text()[-2000:]
        sp.proc.send_signal(signal.SIGKILL)
        sp.proc.wait(10.0)
    finally:
        gcs.close()
    lines = path.read_text().splitlines()
    ev = [json.loads(ln) for ln in lines]  # every line is whole JSON after the kill
    texts = [e["text"] for e in ev if e["event"] == "statustext"]
    assert {"Armed", "Mode: Takeoff", "Mode: Hold"} <= set(texts)
    assert all(isinstance(e["t_s"], float) and np.isfinite(e["t_s"]) for e in ev)
    assert [e["mode"] for e in ev if e["event"] == "mode"][:2] == ["AUTO.TAKEOFF", "AUTO.LOITER"]
