"""The companion lowers the altitude when the laser loses the floor (issue 4, paper Sect. III-B),
through its real MAVLink link and the real MAVLink server (``autopilot_sim/mavlink/server.py``) over
UDP, the server stepped in simulated time by this test. Behind the server, an honest fake autopilot
(``tests/support/fake_autopilot.py``) extended with DO_REPOSITION as PX4 handles it: only when
flying, NaN latitude/longitude = stay here, param7 = altitude AMSL, then hold (loiter) there,
moving vertically at 0.5 m/s. The companion (``CompanionNode``, no Zenoh) is fed laser scans of the
simulated lab from the simulated laser, whose scheduled faults (``sensors.laser.faults``) lose both
mirrors for 1.5 s, twice; the scans are stamped in the autopilot's clock as in SITL.

GIVEN a hover at 1 m (armed, in air, origin 22 m AMSL) and ``altitude.max_baro_gap_s`` 0.5 s
THEN each gap gives exactly one DO_REPOSITION (target 1, 1), CHANGE_MODE, NaN lat/lon, altitude
     origin + max(h - 0.3, 0.6): 22.7 m, then 22.6 m; a WARNING STATUSTEXT reaches the ground
     station; events.jsonl has the request and the ACCEPTED ack; and the vehicle ends at 0.6 m.
GIVEN an autopilot that refuses THEN the refusal is logged and recorded, and not resent.
"""

from __future__ import annotations

import contextlib
import math
import os
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as M  # noqa: E402

from autopilot_sim.firmware.api import CommandResult  # noqa: E402
from autopilot_sim.mavlink.links import LinkConfig  # noqa: E402
from autopilot_sim.mavlink.server import MavlinkServer, MavlinkServerConfig  # noqa: E402
from autopilot_sim.sensors.config import LaserConfig  # noqa: E402
from autopilot_sim.sensors.laser import Laser  # noqa: E402
from autopilot_sim.sensors.laser_faults import LaserFault  # noqa: E402
from autopilot_sim.world.building_file import load_building  # noqa: E402
from autopilot_sim.world.raycast import Raycaster  # noqa: E402
from companion.app import CompanionNode  # noqa: E402
from companion.config import CompanionConfig  # noqa: E402
from floorhop.geometry import euler_to_rot  # noqa: E402
from floorhop.jsonl_file import read_jsonl  # noqa: E402
from floorhop.msgs import encode_laser_scan  # noqa: E402
from tests.support.fake_autopilot import ACCEPTED, DENIED, IN_AIR, MODE_LOITER, FakeAutopilot  # noqa: E402
from tests.support.mavlink_peer import MavPeer, companion_running  # noqa: E402

ORIGIN_ALT_M = 22.0
DT_S = 0.005


class HoverAutopilot(FakeAutopilot):
    """The fake autopilot, hovering, plus MAV_CMD_DO_REPOSITION (see the module docstring)."""

    reposition_speed_m_s = 0.5

    def __init__(self, refuse: str = "") -> None:
        super().__init__()
        self.refuse = refuse
        self.target_down: float | None = None

    def command(self, t_s, command, params, frame=0) -> CommandResult:
        if command != M.MAV_CMD_DO_REPOSITION:
            return super().command(t_s, command, params, frame)
        self._advance(t_s)
        self.commands.append((command, list(params), frame))
        if self.refuse:
            return CommandResult(DENIED, self.refuse)
        if not self.armed or self.landed_state != IN_AIR:
            return CommandResult(DENIED, "Reposition: the vehicle must be flying")
        if frame != 0 or self.origin is None or not math.isfinite(params[6]):
            return CommandResult(DENIED, "Reposition: AMSL altitude needed")
        self.target_down = -(params[6] - self.origin[2])
        self.custom_mode = MODE_LOITER
        return CommandResult(ACCEPTED)

    def _advance(self, t_s: float) -> None:
        dt = max(0.0, t_s - self.t_s)
        super()._advance(t_s)
        if self.target_down is not None and dt > 0:
            step = float(np.clip(self.target_down - self.pos[2], -self.reposition_speed_m_s * dt, self.reposition_speed_m_s * dt))
            self.pos[2] += step
            self.vel[2] = step / dt


def fly(tmp_path, api: HoverAutopilot, faults: list[LaserFault], run_s: float):
    """Hover the fake at (4, 3, -1) in the lab, the companion on its real link, for ``run_s`` simulated s."""
    api.set_origin(39.9519, -75.191, ORIGIN_ALT_M)
    api.armed, api.landed_state, api.custom_mode = True, IN_AIR, MODE_LOITER
    api.pos[:] = (4.0, 3.0, -1.0)
    gcs = MavPeer(255, 190)
    links = [LinkConfig(name="gcs", role="gcs", local_port=0, remote_port=gcs.port),
             LinkConfig(name="onboard", role="onboard", local_port=0, remote_host="", remote_port=0)]
    server = MavlinkServer(api, MavlinkServerConfig(links=links)).open()
    gcs.dest = server.link("gcs").local_address
    cfg = CompanionConfig()
    cfg.mavlink.url = f"udpout:127.0.0.1:{server.link('onboard').local_address[1]}"
    cfg.altitude.max_baro_gap_s = 0.5
    cfg.slam.enabled = False
    node = CompanionNode(cfg, out=tmp_path, use_zenoh=False)
    laser = Laser(LaserConfig(faults=faults), Raycaster(load_building("lab")), np.random.default_rng(3))
    R = euler_to_rot(0.0, 0.0, 0.0)
    sweep_s = float(laser.beam_times_s(0.0)[-1])
    t_s, next_scan, trace = 0.0, 1.0, []
    with contextlib.closing(server), contextlib.closing(gcs), companion_running(node, run_s + 30.0):
        wall0 = time.monotonic()
        while t_s < run_s:
            t_s += DT_S
            server.service(t_s)
            gcs.drain()
            if t_s >= next_scan + sweep_s + 0.015:  # the sweep is over and attitude covers it
                scan = laser.scan(next_scan, lambda t: (np.tile(api.pos, (len(t), 1)), np.tile(R, (len(t), 1, 1))))
                node.deliver(("laser", encode_laser_scan(scan)))
                next_scan += 1.0 / laser.cfg.rate_hz
            if round(t_s / DT_S) % 20 == 0:
                trace.append((t_s, float(api.pos[2])))
            lag = (wall0 + t_s) - time.monotonic()  # simulated time no faster than the wall clock
            if lag > 0:
                time.sleep(lag)
    events = [e for e in read_jsonl(tmp_path / "events.jsonl").records if e.get("event") == "lower_altitude"]
    return node, gcs, events, np.array(trace)


def _texts(gcs: MavPeer) -> list[tuple[int, str, int]]:
    return [(m.severity, m.text, m.get_srcComponent()) for m in gcs.of("STATUSTEXT")]


def test_each_laser_gap_lowers_the_vehicle_once_with_do_reposition(tmp_path):
    api = HoverAutopilot()
    faults = [LaserFault(start_s=3.0, duration_s=1.5, beams="mirror"), LaserFault(start_s=6.0, duration_s=1.5, beams="mirror")]
    node, gcs, events, trace = fly(tmp_path, api, faults, run_s=8.5)
    cmds = [c for c in api.commands if c[0] == M.MAV_CMD_DO_REPOSITION]
    assert len(cmds) == 2, events  # once per gap, none while the laser sees the floor
    for (_, p, frame), alt in zip(cmds, (ORIGIN_ALT_M + 0.7, ORIGIN_ALT_M + 0.6)):
        assert frame == 0 and p[1] == 1.0  # COMMAND_LONG (AMSL), MAV_DO_REPOSITION_FLAGS_CHANGE_MODE
        assert math.isnan(p[4]) and math.isnan(p[5])  # stay at the current position
        assert p[6] == pytest.approx(alt, abs=0.04)
    # the vehicle went down and held there; between the gaps it held 0.7 m
    assert -api.pos[2] == pytest.approx(0.6, abs=0.01)
    between = trace[(trace[:, 0] > 5.0) & (trace[:, 0] < 6.0), 1]
    assert np.allclose(-between, 0.7, atol=0.01)
    # the ground station saw why (from the companion, severity WARNING)
    texts = [t for t in _texts(gcs) if t[1].startswith("altitude:")]
    assert [t[1] for t in texts] == ["altitude: laser floor lost, lowering to 0.70 m",
                                     "altitude: laser floor lost, lowering to 0.60 m"]
    assert all(sev == M.MAV_SEVERITY_WARNING and comp == M.MAV_COMP_ID_ONBOARD_COMPUTER for sev, _, comp in texts)
    # recorded: two requests, each acknowledged ACCEPTED; the gaps start after max_baro_gap_s
    req = [e for e in events if e["what"] == "request"]
    acks = [e for e in events if e["what"] == "ack"]
    assert [round(e["target_height_m"], 2) for e in req] == [0.7, 0.6]
    # (max_baro_gap_s after the last fused fan, at most one scan period before the fault)
    assert 3.45 <= req[0]["t_s"] <= 3.7 and 6.45 <= req[1]["t_s"] <= 6.7
    assert [a["result"] for a in acks] == [ACCEPTED, ACCEPTED]
    c = node.counters
    assert c["lower_altitude_requests"] == 2 and c["lower_altitude_accepted"] == 2 and c["lower_altitude_refused"] == 0
    assert node.lower_altitude.guard.gaps == 2


def test_a_refused_request_is_logged_recorded_and_not_resent(tmp_path, caplog):
    api = HoverAutopilot(refuse="Reposition: not now")
    with caplog.at_level("WARNING", logger="companion.link.lower_altitude"):
        node, gcs, events, _ = fly(tmp_path, api, [LaserFault(start_s=2.0, duration_s=2.0, beams="mirror")], run_s=5.0)
    assert len([c for c in api.commands if c[0] == M.MAV_CMD_DO_REPOSITION]) == 1
    acks = [e for e in events if e["what"] == "ack"]
    assert len(acks) == 1 and acks[0]["result"] == DENIED and acks[0]["result_name"] == "DENIED"
    assert node.counters["lower_altitude_refused"] == 1 and node.counters["lower_altitude_sends"] == 1
    assert any("refused DO_REPOSITION" in r.getMessage() for r in caplog.records)
    assert -api.pos[2] == pytest.approx(1.0, abs=1e-9)
