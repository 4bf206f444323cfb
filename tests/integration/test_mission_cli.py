"""``floorhop mission ...`` against a real ``floorhop sim`` (separate processes, real UDP, MAVSDK).

One simulator (the lab, motion-capture position, no Zenoh, camera off) runs for the module on a
port offset derived from this process's id (checked free first), so parallel runs do not collide.
Every mission command runs as its own process, as a user would run it; the test reads its output
and exit code. Waits are generous and nothing asserts on timing (a busy two-core machine).
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytest.importorskip("mavsdk")

from mission.plan import (FRAME_GLOBAL_RELATIVE_ALT, FRAME_LOCAL_NED, NAV_LAND, NAV_TAKEOFF, NAV_WAYPOINT,  # noqa: E402
                          MissionPlan, PlanItem)
from mission.fly import busy_ports  # noqa: E402
from mission.plan_files import load_plan, save_plan  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
NAN = float("nan")
LAB_ORIGIN = (39.95190, -75.19100, 22.0)  # autopilot_sim/world/buildings/lab.yaml
START = (4.0, 3.0)
CMD_TIMEOUT_S = 180.0  # wall seconds for one CLI process (MAVSDK connects, transfers, exits)


def _pick_offset() -> int:
    base = 20000 + (os.getpid() % 1500) * 10
    for k in range(50):
        off = 20000 + (base - 20000 + 10 * k) % 15000
        if not busy_ports(off):
            return off
    pytest.skip("no free port offset for the simulator")


def _mission_cmd() -> list[str]:
    from floorhop import cli

    if "mission" in cli.COMMANDS:
        return [sys.executable, "-m", "floorhop", "mission"]
    return [sys.executable, "-m", "mission.cli"]  # until floorhop/cli.py lists the command


def run_mission(*args: str, cwd: Path | None = None, timeout_s: float = CMD_TIMEOUT_S) -> subprocess.CompletedProcess:
    env = dict(os.environ, MAVLINK20="1", PYTHONPATH=str(REPO))
    return subprocess.run([*_mission_cmd(), *args], capture_output=True, text=True, timeout=timeout_s, cwd=cwd or REPO,
                          env=env)


@pytest.fixture(scope="module")
def sim(tmp_path_factory):
    offset = _pick_offset()
    out = tmp_path_factory.mktemp("mission_cli")
    log = open(out / "sim.log", "w")
    cmd = [sys.executable, "-m", "floorhop", "sim", "--world", "lab", "--mocap", "--no-zenoh", "--port-offset", str(offset),
           "--speed", "1", "--duration", "600", "--quiet", "--out", str(out / "sim"),
           "--set", f"start.north_m={START[0]}", "--set", f"start.east_m={START[1]}",
           "--set", "output.camera=false", "--set", "sensors.laser.rate_hz=2"]
    proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=REPO, start_new_session=True,
                            env=dict(os.environ, MAVLINK20="1", PYTHONPATH=str(REPO)))
    url = f"udpin://127.0.0.1:{14540 + offset}"
    try:
        # the first status waits for the autopilot (startup is slow on a busy machine)
        r = run_mission("status", "--url", url, "--timeout", "120")
        assert r.returncode == 0, f"status: {r.stderr}\n--- sim log:\n{(out / 'sim.log').read_text()[-3000:]}"
        yield dict(url=url, out=out, proc=proc, offset=offset)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGINT)
            try:
                proc.wait(15)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(10)
        log.close()


def _plan() -> MissionPlan:
    lat0, lon0, _ = LAB_ORIGIN
    dlat = math.degrees(1.0 / 6371000.0)  # 1 m north of the origin
    return MissionPlan(home_lat_deg=lat0, home_lon_deg=lon0, home_alt_m=22.0, items=[
        PlanItem(NAV_TAKEOFF, FRAME_LOCAL_NED, [0, 0, 0, NAN, START[0], START[1], -1.2]),
        PlanItem(NAV_WAYPOINT, FRAME_LOCAL_NED, [2.0, 0.2, 0, 90.0, 5.5, 3.5, -1.4]),
        PlanItem(NAV_WAYPOINT, FRAME_GLOBAL_RELATIVE_ALT, [0, 0.3, 0, NAN, lat0 + 5 * dlat, lon0 + 0.00004, 1.3]),
        PlanItem(NAV_LAND, FRAME_LOCAL_NED, [0, 0, 0, NAN, START[0], START[1], NAN]),
    ])


def _status(sim) -> dict:
    r = run_mission("status", "--json", "--url", sim["url"], "--timeout", "60")
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout)


def test_upload_download_status_clear(sim, tmp_path):
    save_plan(_plan(), tmp_path / "m.plan")
    r = run_mission("upload", str(tmp_path / "m.plan"), "--url", sim["url"], "--timeout", "60")
    assert r.returncode == 0, r.stderr
    assert "uploaded 4 mission items" in r.stdout

    r = run_mission("download", str(tmp_path / "back.plan"), "--url", sim["url"], "--timeout", "60")
    assert r.returncode == 0, r.stderr
    assert "downloaded 4 mission items" in r.stdout
    back, sent = load_plan(tmp_path / "back.plan"), _plan()
    assert [(i.command, i.frame) for i in back.items] == [(i.command, i.frame) for i in sent.items]
    for a, b in zip(back.items, sent.items):
        for k, (x, y) in enumerate(zip(a.params, b.params)):
            if k in (4, 5) and a.command == NAV_LAND:
                continue
            if math.isnan(y):
                assert math.isnan(x) or (k == 6 and x == 0.0), (a, b)  # NaN z travels as 0 in MISSION_ITEM_INT
            else:
                tol = 2e-7 if (a.frame == FRAME_GLOBAL_RELATIVE_ALT and k in (4, 5)) else 1e-4
                assert x == pytest.approx(y, abs=tol), (k, a, b)
    assert back.home_lat_deg == pytest.approx(LAB_ORIGIN[0] + math.degrees(START[0] / 6371000.0), abs=1e-6)

    r = run_mission("download", str(tmp_path / "back.waypoints"), "--url", sim["url"], "--timeout", "60")
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "back.waypoints").read_text().startswith("QGC WPL 110")
    assert len(load_plan(tmp_path / "back.waypoints").items) == 4

    r = run_mission("status", "--url", sim["url"], "--timeout", "60")
    assert r.returncode == 0, r.stderr
    assert "mode: HOLD" in r.stdout and "armed: no" in r.stdout and "landed state: ON_GROUND" in r.stdout
    m = re.search(r"position NED: (\S+) (\S+) (\S+) m", r.stdout)
    assert m is not None, r.stdout
    n, e, d = (float(x) for x in m.groups())
    assert (n, e) == pytest.approx(START, abs=0.05) and d == pytest.approx(-0.1, abs=0.05)
    assert "mission: 4 items, not started" in r.stdout
    st = _status(sim)
    assert st["mission_total"] == 4 and st["mode"] == "HOLD" and st["armed"] is False

    r = run_mission("clear", "--url", sim["url"], "--timeout", "60")
    assert r.returncode == 0 and "mission cleared" in r.stdout, r.stderr
    assert _status(sim)["mission_total"] == 0
    r = run_mission("download", str(tmp_path / "empty.plan"), "--url", sim["url"], "--timeout", "60")
    assert r.returncode == 0 and "downloaded 0 mission items" in r.stdout, r.stderr


def test_scenario_upload_and_a_short_mission_flown(sim, tmp_path):
    r = run_mission("upload", str(REPO / "mission" / "scenarios" / "hover_lab.yaml"), "--url", sim["url"], "--timeout", "60")
    assert r.returncode == 0, r.stderr
    assert "uploaded 3 mission items" in r.stdout  # take-off, hover waypoint, land
    # a short flight: take off to 1 m above the start, land there
    short = MissionPlan(items=[PlanItem(NAV_TAKEOFF, FRAME_LOCAL_NED, [0, 0, 0, NAN, START[0], START[1], -1.0]),
                               PlanItem(NAV_LAND, FRAME_LOCAL_NED, [0, 0, 0, NAN, START[0], START[1], NAN])])
    save_plan(short, tmp_path / "short.plan")
    assert run_mission("upload", str(tmp_path / "short.plan"), "--url", sim["url"]).returncode == 0
    r = run_mission("start", "--arm", "--url", sim["url"], "--timeout", "60")
    assert r.returncode == 0, r.stderr
    assert "mission started (2 items, armed)" in r.stdout
    seen, t_end = [], time.monotonic() + 240.0
    while time.monotonic() < t_end:
        st = _status(sim)
        seen.append((st["mode"], st["armed"], st["mission_state"], st["position_ned_m"][2]))
        if st["mission_state"] == "COMPLETE" and not st["armed"]:
            break
        time.sleep(2.0)
    modes = {s[0] for s in seen}
    assert "MISSION" in modes, seen
    assert seen[-1][2] == "COMPLETE" and seen[-1][1] is False, seen  # landed and disarmed itself
    assert seen[-1][3] == pytest.approx(-0.1, abs=0.1)
    truth = (sim["out"] / "sim" / "truth.csv").read_text().splitlines()[1:]
    top = min(float(row.split(",")[3]) for row in truth if row.count(",") == 10)
    assert top == pytest.approx(-1.0, abs=0.15)  # it really climbed to the take-off height


def test_client_turns_refusals_into_link_errors(sim):
    from floorhop.errors import LinkError
    from mission.mavsdk_client import VehicleClient
    from mission.plan import DO_CHANGE_SPEED, FRAME_MISSION

    with VehicleClient(sim["url"], timeout_s=60) as v:
        s = v.wait_telemetry()
        assert s.armed is False and s.landed_state == "ON_GROUND" and s.mode in ("HOLD", "MISSION")
        assert v.get_param("MIS_TAKEOFF_ALT") == pytest.approx(v.get_param("MIS_TAKEOFF_ALT"))
        old = v.get_param("MPC_XY_CRUISE")
        v.set_param("MPC_XY_CRUISE", 0.75)
        assert v.get_param("MPC_XY_CRUISE") == pytest.approx(0.75)
        v.set_param("MPC_XY_CRUISE", float(old))
        assert isinstance(v.get_param("COM_DL_LOSS_T"), int)
        # the autopilot refuses a speed of 0 m/s (DO_CHANGE_SPEED param2 must be > 0 or -1)
        bad = MissionPlan(items=[PlanItem(NAV_TAKEOFF, FRAME_LOCAL_NED, [0, 0, 0, NAN, START[0], START[1], -1.0]),
                                 PlanItem(DO_CHANGE_SPEED, FRAME_MISSION, [1.0, 0.0, -1.0, 0, NAN, NAN, NAN])])
        with pytest.raises(LinkError, match=r"mission upload failed: "):
            v.upload_mission(bad)
        with pytest.raises(LinkError, match=r"set parameter MPC_XY_CRUISE failed: .*\(autopilot: .*MPC_XY_CRUISE"):
            v.set_param("MPC_XY_CRUISE", 99.0)  # above its maximum; the autopilot says why in a STATUSTEXT
        assert v.get_param("MPC_XY_CRUISE") == pytest.approx(float(old))


def test_broken_plan_refused_with_its_line(tmp_path):
    bad = tmp_path / "bad.plan"
    bad.write_text('{"fileType": "Plan",\n "mission": {"items": [\n'
                   '  {"type": "SimpleItem", "command": 16, "frame": 1, "params": [0, 0, 0, 0, 1, 2, -1]},\n'
                   '  {"type": "SimpleItem", "command": 16, "frame": 1, "params": [0, 0, 0, 0, 1, 2]}\n ]}}\n')
    r = run_mission("upload", str(bad), "--timeout", "60")  # refused before any connection
    assert r.returncode == 2, (r.stdout, r.stderr)
    assert f"{bad}:4: item 1: params must be a list of 7 numbers" in r.stderr
    r = run_mission("upload", str(tmp_path / "nothing.plan"))
    assert r.returncode == 2 and "no such file" in r.stderr


def test_no_autopilot_is_a_link_error(sim):
    free = next(p for p in range(sim["offset"] + 14545, sim["offset"] + 14549) if _udp_free(p))
    r = run_mission("status", "--url", f"udpin://127.0.0.1:{free}", "--timeout", "3")
    assert r.returncode == 3, (r.stdout, r.stderr)
    assert "no autopilot heard" in r.stderr


def _udp_free(port: int) -> bool:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
        return True
    except OSError:
        return False
    finally:
        s.close()
