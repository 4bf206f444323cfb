"""Fixtures for the end-to-end checks of the simulated autopilot.

Two ways to fly, both with the REAL firmware (``autopilot_sim.firmware.autopilot.Autopilot``):

- ``sim_process``: ``python -m floorhop sim ...`` as a subprocess (what a PX4 user would start),
  with a unique ``--port-offset`` per test, ``--no-zenoh`` and ``--out tmp_path``; stopped with
  SIGINT (then killed if it hangs). MAVSDK 4.x connects to its API link (``udpin://`` on
  14540 + offset) through :func:`connect_mavsdk`; the result is judged against the run's
  ``truth.csv`` and ``events.jsonl`` (tests read ground truth to EVALUATE only).
- ``vehicle``: the same building/airframe/sensors/firmware stepped in the test's own thread
  (:class:`InProcessVehicle`), seeded and in simulated time, so it is reproducible on a busy
  machine; optionally with the real :class:`MavlinkServer` on free UDP ports and pymavlink peers
  (``tests/support/mavlink_peer.MavPeer``) drained after every step.

Both start the vehicle inside the lab (``start.north_m=4``, ``start.east_m=2.5``: the default
start (0, 0) is a wall corner), without the camera and with the laser at a low rate: neither is
read by the firmware, and the CPU they would take is what makes a busy 2-core machine miss real
time at ``--speed 1``.
"""

from __future__ import annotations

import math
import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from autopilot_sim.firmware.autopilot import CONTROL_PERIOD_S  # noqa: E402,F401 - the commander's period (100 Hz)
from floorhop.jsonl_file import read_jsonl  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
LAB_START = ["start.north_m=4", "start.east_m=2.5"]
LIGHT_SENSORS = ["output.camera=false", "sensors.laser.rate_hz=2"]

# PX4 custom_mode (main << 16 | sub << 24)
HOLD = (4 << 16) | (3 << 24)
TAKEOFF = (4 << 16) | (2 << 24)
LAND = (4 << 16) | (6 << 24)
MISSION = (4 << 16) | (4 << 24)
OFFBOARD = 6 << 16
POSCTL = 3 << 16

# MAV_CMD
CMD_ARM, CMD_TAKEOFF, CMD_LAND, CMD_SET_MODE = 400, 22, 21, 176
POSITION_ONLY_MASK = 8 | 16 | 32 | 64 | 128 | 256 | 2048  # ignore velocity, acceleration, yaw rate


# --- helpers shared by the subprocess tests ----------------------------------------------------------
def wait_for(predicate: Callable[[], object], timeout_s: float = 30.0, period_s: float = 0.1):
    """Poll ``predicate`` (wall clock: MAVSDK lives there) until truthy or ``timeout_s``; returns its
    last value. Exceptions count as 'not yet' (MAVSDK raises while a plugin has no data)."""
    t_end = time.monotonic() + timeout_s
    last = None
    while True:
        try:
            last = predicate()
        except Exception as e:  # noqa: BLE001 - MAVSDK errors mean "not ready yet"
            last = None
            error = e
        else:
            error = None
        if last or time.monotonic() >= t_end:
            if not last and error is not None:
                print(f"wait_for: gave up, last error {error!r}")
            return last
        time.sleep(period_s)


def free_port_offset() -> int:
    """A ``--port-offset`` whose flight ports (``mission.fly.busy_ports``: the simulator's links,
    MAVSDK's, Zenoh's) are all free now.

    Offsets are multiples of 50 from a per-process random start, so parallel test processes of
    other engineers on the same machine rarely pick the same one."""
    from mission.fly import busy_ports

    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(200):
        off = 50 * rng.randrange(4, 600)
        if not busy_ports(off):
            return off
    raise RuntimeError("no free MAVLink port offset found")


def read_truth(path: Path) -> np.ndarray:
    """``truth.csv`` as a structured array (t_s, north_m, ..., qz); tolerates a last partial line."""
    lines = path.read_text().splitlines()
    header = lines[0].split(",")
    rows = []
    for ln in lines[1:]:
        parts = ln.split(",")
        if len(parts) == len(header):
            try:
                rows.append(tuple(float(x) for x in parts))
            except ValueError:
                continue
    return np.array(rows, dtype=[(h, float) for h in header])


def read_events(path: Path) -> list[dict]:
    """``events.jsonl`` as a list of dicts (collisions, lockstep timeouts)."""
    return read_jsonl(path, missing_ok=True).records


class SimProcess:
    """One ``floorhop sim`` subprocess with its port offset and output directory."""

    def __init__(self, out: Path, args: list[str], sets: list[str]):
        self.out = out
        self.offset = free_port_offset()
        self.api_port = 14540 + self.offset
        self.gcs_port = 14550 + self.offset
        self.onboard_port = 14580 + self.offset
        self.cmd = [sys.executable, "-m", "floorhop", "sim", "--no-zenoh", "--port-offset", str(self.offset),
                    "--out", str(out), *args]
        for s in LAB_START + LIGHT_SENSORS + sets:
            self.cmd += ["--set", s]
        self.log_path = out / "sim_stdout.txt"
        out.mkdir(parents=True, exist_ok=True)
        self._log = open(self.log_path, "w")
        env = dict(os.environ, MAVLINK20="1", PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        self.proc = subprocess.Popen(self.cmd, cwd=REPO, stdout=self._log, stderr=subprocess.STDOUT, env=env)

    @property
    def truth_path(self) -> Path:
        return self.out / "truth.csv"

    def truth(self) -> np.ndarray:
        return read_truth(self.truth_path)

    def events(self) -> list[dict]:
        return read_events(self.out / "events.jsonl")

    def collisions(self) -> list[dict]:
        return [e for e in self.events() if e.get("event") == "collision"]

    def output(self) -> str:
        if not self._log.closed:
            self._log.flush()
        return self.log_path.read_text()

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self, timeout_s: float = 15.0) -> int:
        """SIGINT (the sim closes its links and files), then SIGKILL if it does not exit."""
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(timeout_s)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        if not self._log.closed:
            self._log.close()
        return self.proc.returncode


@pytest.fixture
def sim_process(tmp_path):
    """Factory: ``sim_process(*args, sets=[...])`` starts ``floorhop sim`` (lab start, light sensors,
    ``--no-zenoh``, unique port offset, ``--out tmp_path/simN``); every one started is stopped at
    teardown and its tail printed when the test failed."""
    started: list[SimProcess] = []

    def start(*args: str, sets: list[str] | tuple[str, ...] = ()) -> SimProcess:
        sp = SimProcess(tmp_path / f"sim{len(started)}", list(args), list(sets))
        started.append(sp)
        return sp

    yield start
    for sp in started:
        rc = sp.stop()
        tail = "\n".join(sp.output().splitlines()[-15:])
        print(f"--- floorhop sim (offset {sp.offset}) exited {rc}; last lines:\n{tail}")


class UdpGcs:
    """A pymavlink ground station listening where the sim's GCS link sends (127.0.0.1:14550 + offset),
    drained by a background thread; every message gets ``rx_wall`` (time.monotonic at arrival)."""

    def __init__(self, port: int, gcs_link_port: int, sysid: int = 254, compid: int = 190):
        from tests.support.mavlink_peer import M

        self.M = M
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.bind(("127.0.0.1", port))
        self.sock.settimeout(0.05)
        self.dest = ("127.0.0.1", gcs_link_port)
        self.enc = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        self.dec = M.MAVLink(None)
        self.dec.robust_parsing = True
        self.msgs: list = []
        self._stop = False
        import threading

        self._thread = threading.Thread(target=self._run, daemon=True)

    def start(self) -> "UdpGcs":
        self._thread.start()
        return self

    def _run(self) -> None:
        while not self._stop:
            try:
                data, _ = self.sock.recvfrom(65536)
            except (socket.timeout, OSError):
                continue
            now = time.monotonic()
            for m in self.dec.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    m.rx_wall = now
                    self.msgs.append(m)

    def send(self, msg) -> None:
        self.sock.sendto(msg.pack(self.enc), self.dest)
        self.enc.seq = (self.enc.seq + 1) & 0xFF

    def set_heartbeat_rate(self, hz: float) -> None:
        M = self.M
        self.send(M.MAVLink_command_long_message(1, 1, M.MAV_CMD_SET_MESSAGE_INTERVAL, 0,
                                                 M.MAVLINK_MSG_ID_HEARTBEAT, 1e6 / hz, 0, 0, 0, 0, 0))

    def of(self, mtype: str) -> list:
        return [m for m in list(self.msgs) if m.get_type() == mtype]

    def latest(self, mtype: str):
        for m in reversed(list(self.msgs)):
            if m.get_type() == mtype:
                return m
        return None

    def first_after(self, t_wall: float, mtype: str, pred=lambda m: True):
        for m in list(self.msgs):
            if m.rx_wall >= t_wall and m.get_type() == mtype and pred(m):
                return m
        return None

    def close(self) -> None:
        self._stop = True
        self._thread.join(1.0)
        self.sock.close()


MAVSDK_LOG: list[str] = []
_mavsdk_log_hooked = False


def connect_mavsdk(sp: SimProcess, timeout_s: float = 40.0):
    """A MAVSDK ground station on the sim's API link; returns ``(mavsdk, system)``. The caller
    destroys the ``Mavsdk`` (the ``mavsdk_session`` fixture does)."""
    global _mavsdk_log_hooked
    from mavsdk import ComponentType, Configuration, Mavsdk, log_subscribe

    if not _mavsdk_log_hooked:  # MAVSDK prints to stdout unless a callback takes its log
        log_subscribe(lambda level, msg, file, line: MAVSDK_LOG.append(str(msg)) or True)
        _mavsdk_log_hooked = True
    drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
    drone.add_any_connection(f"udpin://127.0.0.1:{sp.api_port}")
    system = drone.first_autopilot(timeout_s)
    if system is None:
        drone.destroy()
        raise AssertionError(f"MAVSDK saw no autopilot on udpin://127.0.0.1:{sp.api_port}; sim alive={sp.alive()}\n"
                             + sp.output()[-2000:])
    return drone, system


@pytest.fixture
def mavsdk_session():
    """Factory ``mavsdk_session(sim) -> system``; the Mavsdk instances are destroyed at teardown."""
    pytest.importorskip("mavsdk")
    drones = []

    def connect(sp: SimProcess, timeout_s: float = 40.0):
        drone, system = connect_mavsdk(sp, timeout_s)
        drones.append(drone)
        return system

    connect.drones = drones
    yield connect
    for d in drones:
        try:
            d.destroy()
        except Exception:  # noqa: BLE001 - already destroyed by the test
            pass


# --- in-process vehicle -----------------------------------------------------------------------------
class InProcessVehicle:
    """Building + airframe + sensors + the real Autopilot, stepped by the test in simulated time.

    ``overrides``: ``key=value`` strings on the simulator's configuration (as ``floorhop sim --set``);
    ``params``: autopilot parameters set before the first step; ``mavlink``: also open the real
    ``MavlinkServer`` on free UDP ports with a GCS peer (sysid 255), an API peer (245) and a
    companion peer (1/191) that are drained after every step (each message received gets
    ``rx_t_s``, the simulated time it arrived). Records, per physics step: true
    state (at the truth rate), collisions, and every change of the PX4 ``custom_mode`` / armed
    state with the simulated time of the firmware step that made it (``mode_log``)."""

    def __init__(self, overrides: list[str] | tuple[str, ...] = (), params: dict | None = None, seed: int = 1,
                 mavlink: bool = False, mocap: bool = True):
        from autopilot_sim.app import build_autopilot
        from autopilot_sim.config import SimConfig
        from autopilot_sim.simulation import Simulation
        from autopilot_sim.world.building_file import load_building
        from floorhop.config import load_config

        sets = ["world=lab", f"seed={seed}", f"mocap.enabled={'true' if mocap else 'false'}", *LAB_START,
                *LIGHT_SENSORS, *overrides]
        self.cfg = load_config(SimConfig, None, sets)
        self.building = load_building(self.cfg.world)
        self.ap = build_autopilot(self.cfg, None)
        o = self.building.origin
        self.ap.set_origin(o.lat_deg, o.lon_deg, o.alt_m)
        for k, v in (params or {}).items():
            self.ap.params().set(k, v)
        self.sim = Simulation(self.cfg, self.building, firmware=self.ap)
        self._t: list[float] = []
        self._p: list[np.ndarray] = []
        self._v: list[np.ndarray] = []
        self.collisions: list = []
        self.mode_log: list[tuple[float, int, bool]] = [(0.0, self.ap.commander.custom_mode, self.ap.commander.armed)]
        self.hooks: list[Callable[["InProcessVehicle"], None]] = []
        self.server = None
        self.peers = []
        if mavlink:
            self._open_mavlink()

    def _open_mavlink(self) -> None:
        from autopilot_sim.mavlink.links import LinkConfig
        from autopilot_sim.mavlink.server import MavlinkServer, MavlinkServerConfig
        from tests.support.mavlink_peer import MavPeer

        self.gcs, self.api_peer, self.companion = MavPeer(255, 190), MavPeer(245, 190), MavPeer(1, 191)
        links = [LinkConfig(name="gcs", role="gcs", local_port=0, remote_port=self.gcs.port),
                 LinkConfig(name="api", role="api", local_port=0, remote_port=self.api_peer.port),
                 LinkConfig(name="onboard", role="onboard", local_port=0, remote_host="", remote_port=0)]
        self.server = MavlinkServer(self.ap, MavlinkServerConfig(links=links)).open()
        self.gcs.dest = self.server.link("gcs").local_address
        self.api_peer.dest = self.server.link("api").local_address
        self.companion.dest = self.server.link("onboard").local_address
        self.peers = [self.gcs, self.api_peer, self.companion]
        for p in self.peers:
            p.seen = 0

    # --- stepping ---------------------------------------------------------------------------------
    @property
    def t_s(self) -> float:
        return self.sim.t_s

    @property
    def mode(self) -> int:
        return self.ap.commander.custom_mode

    @property
    def armed(self) -> bool:
        return self.ap.commander.armed

    def step(self) -> None:
        for hook in self.hooks:
            hook(self)
        t_fw = self.sim.t_s  # the firmware runs at the start of the step
        for kind, payload in self.sim.step():
            if kind == "truth":
                self._t.append(self.sim.t_s)
                self._p.append(payload.position_ned_m.copy())
                self._v.append(payload.velocity_ned_m_s.copy())
            elif kind == "collision":
                self.collisions.append((self.sim.t_s, payload))
        self._log_mode(t_fw)
        if self.server is not None:
            self.server.service(self.sim.t_s)
            for p in self.peers:
                p.drain()
                if p.seen > len(p.msgs):  # the test cleared the peer
                    p.seen = 0
                for m in p.msgs[p.seen:]:
                    m.rx_t_s = self.sim.t_s  # the simulated time the peer got it
                p.seen = len(p.msgs)
            self._log_mode(self.sim.t_s)  # a command handled by the server changes the mode at once

    def _log_mode(self, t_s: float) -> None:
        m, a = self.ap.commander.custom_mode, self.ap.commander.armed
        if (m, a) != self.mode_log[-1][1:]:
            self.mode_log.append((t_s, m, a))

    def run(self, seconds: float, until: Callable[["InProcessVehicle"], bool] | None = None) -> bool:
        """Step ``seconds`` of simulated time, or until ``until(self)`` (checked every 10 ms): True
        if ``until`` was met (or none given)."""
        n = int(round(seconds / self.sim.dt_s))
        for k in range(n):
            self.step()
            if until is not None and k % 5 == 4 and until(self):
                return True
        return until is None

    # --- commands (as the MAVLink server would pass them) ----------------------------------------
    def command(self, cmd: int, *params: float):
        p = list(params) + [math.nan] * (7 - len(params))
        return self.ap.command(self.t_s, cmd, p, 0)

    def take_off(self, boot_s: float = 3.0, settle_s: float = 2.0) -> np.ndarray:
        """Boot (EKF alignment on vision), arm, NAV_TAKEOFF to MIS_TAKEOFF_ALT, wait for HOLD, settle;
        returns the take-off target (NED, m): MIS_TAKEOFF_ALT straight above home."""
        self.run(boot_s)
        r = self.command(CMD_ARM, 1.0, 0.0)
        assert r.result == 0, f"arming refused: {r.reason}"
        r = self.command(CMD_TAKEOFF, 0.0, 0.0, 0.0, math.nan, math.nan, math.nan, math.nan)
        assert r.result == 0, f"takeoff refused: {r.reason}"
        assert self.run(30.0, until=lambda v: v.mode == HOLD), "takeoff did not end in HOLD"
        self.run(settle_s)
        home = np.asarray(self.ap.commander.home_ned, dtype=float)
        return home - np.array([0.0, 0.0, float(self.ap.params().get("MIS_TAKEOFF_ALT"))])

    # --- recorded truth ---------------------------------------------------------------------------
    def truth(self, t0: float = -math.inf, t1: float = math.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """True (t, position, velocity) recorded in [t0, t1]."""
        t = np.array(self._t)
        sel = (t >= t0) & (t <= t1)
        return t[sel], np.array(self._p)[sel], np.array(self._v)[sel]

    def mode_changes(self, since_s: float = -math.inf) -> list[tuple[float, int, bool]]:
        return [m for m in self.mode_log if m[0] >= since_s]

    def close(self) -> None:
        if self.server is not None:
            self.server.close()
        for p in self.peers:
            p.close()


class OffboardStream:
    """A step hook streaming SET_POSITION_TARGET_LOCAL_NED (position + yaw, MAV_FRAME_LOCAL_NED) to
    ``target`` every ``period_s`` of simulated time (20 Hz, as MAVSDK), straight into the autopilot
    or, with ``peer``, over MAVLink from that peer. ``active = False`` stops it."""

    def __init__(self, target, peer=None, period_s: float = 0.05, yaw_rad: float = 0.0):
        self.target = np.asarray(target, dtype=float)
        self.peer = peer
        self.period_s = period_s
        self.yaw_rad = yaw_rad
        self.active = True
        self.sent = 0
        self.last_sent_s = math.nan
        self._next_s = -math.inf

    def __call__(self, v: "InProcessVehicle") -> None:
        if not self.active or v.t_s < self._next_s - 1e-9:
            return
        self._next_s = v.t_s + self.period_s
        x, y, z = (float(c) for c in self.target)
        if self.peer is not None:
            from tests.support.mavlink_peer import M

            self.peer.send(M.MAVLink_set_position_target_local_ned_message(
                int(v.t_s * 1000), 1, 1, 1, POSITION_ONLY_MASK, x, y, z, 0, 0, 0, 0, 0, 0, self.yaw_rad, 0))
        else:
            ok = v.ap.set_position_target_local_ned(v.t_s, 1, POSITION_ONLY_MASK, self.target, np.zeros(3),
                                                    np.zeros(3), self.yaw_rad, 0.0)
            assert ok, v.ap.offboard.last_reject_reason
        self.sent += 1
        self.last_sent_s = v.t_s


def mavlink_command(v: "InProcessVehicle", peer, cmd: int, *params: float, timeout_s: float = 2.0) -> int:
    """COMMAND_LONG from ``peer`` to the in-process server; steps until its COMMAND_ACK; MAV_RESULT."""
    from tests.support.mavlink_peer import M

    p = [float(x) for x in params] + [0.0] * (7 - len(params))
    n0 = len(peer.of("COMMAND_ACK"))
    peer.send(M.MAVLink_command_long_message(1, 1, cmd, 0, *p))
    ok = v.run(timeout_s, until=lambda _: any(a.command == cmd for a in peer.of("COMMAND_ACK")[n0:]))
    assert ok, f"no COMMAND_ACK for command {cmd}"
    return [a for a in peer.of("COMMAND_ACK")[n0:] if a.command == cmd][0].result


def _vehicle_factory():
    made: list[InProcessVehicle] = []

    def make(*args, **kw) -> InProcessVehicle:
        v = InProcessVehicle(*args, **kw)
        made.append(v)
        return v

    yield make
    for v in made:
        v.close()


@pytest.fixture
def vehicle():
    """Factory ``vehicle(overrides=..., params=..., seed=..., mavlink=...)``; closed at teardown."""
    yield from _vehicle_factory()


@pytest.fixture(scope="module")
def module_vehicle():
    """As ``vehicle``, for module-scoped flights shared by several checks."""
    yield from _vehicle_factory()
