"""``floorhop sim``: the simulated vehicle as one process (adapter around ``simulation.py``).

It runs the building, airframe, sensors and the autopilot firmware in simulated time; publishes
laser, camera, truth, clock and events on Zenoh (``floorhop/<vehicle>/...``, see DESIGN.md);
serves MAVLink on the GCS (14550), API (14540) and onboard (14580) links; paces simulated time
against the wall clock (``--speed``); and in ``--lockstep`` waits at every laser frame for each
peer that joined (``autopilot_sim/lockstep.py``). With ``--out DIR`` it writes the resolved
configuration, ``truth.csv`` and ``events.jsonl`` (both flushed line by line, readable after a kill).

``events.jsonl`` (one JSON object a line, each with the simulated time ``t_s``; the same records
go to ``sim/events``): collisions (``event: collision``), a crash (``event: crash``: an impact above
``vehicle.collision.crash_speed_m_s`` stopped the motors), lockstep timeouts, and every firmware
event and STATUSTEXT: the firmware's event texts (mode changes, arming, failsafe reactions,
landing, mission items), the state changes behind them (armed/disarmed, mode, landed state,
failsafe conditions, mission item reached), see ``autopilot_sim/firmware_events.py``; and the
STATUSTEXT the MAVLink server sends of its own (command and parameter refusals; ``source:
"server"``).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np

from autopilot_sim.config import SimConfig
from autopilot_sim.firmware_events import FirmwareEventTap, px4_mode_name, statustext_record
from autopilot_sim.lockstep import Lockstep
from autopilot_sim.pacing import Pacer, parse_speed
from floorhop.config import load_config, save_config
from floorhop.errors import ConfigError
from floorhop.geometry import quat_to_euler, quat_to_rot

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--world", help="building: lab, two_floor_office, courtyard, two_floor_loops, or a YAML path (default: config's world, lab)")
    p.add_argument("--seed", type=int, help="seed of every random stream (default 1)")
    p.add_argument("--speed", default="1", help="simulated seconds per wall second, or 'max' (default 1, as PX4 SITL)")
    p.add_argument("--lockstep", action="store_true", help="wait at each laser frame for every peer that joined the lockstep")
    p.add_argument("--lockstep-timeout", type=float, default=2.0, help="wall seconds to wait for a lockstep peer before reporting a timeout (default 2)")
    p.add_argument("--duration", type=float, default=math.inf, help="stop after this many simulated seconds (default: run until interrupted)")
    p.add_argument("--mocap", action="store_true", help="feed truth with motion-capture noise (sub-mm) to the autopilot as external vision")
    p.add_argument("--config", help="YAML file overlaid on the defaults (every key: --help-config)")
    p.add_argument("--help-config", action="store_true", help="list every configuration key with its default, unit, bounds and description, then exit")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one configuration value, e.g. sensors.laser.rate_hz=20 (repeatable)")
    p.add_argument("--zenoh", default="tcp/127.0.0.1:7447", help="Zenoh endpoint the simulator listens on (default tcp/127.0.0.1:7447)")
    p.add_argument("--vehicle", default="mav1", help="vehicle name in the Zenoh keys (default mav1)")
    p.add_argument("--no-zenoh", action="store_true", help="do not open a Zenoh session (physics and MAVLink only)")
    p.add_argument("--port-offset", type=int, default=0, help="add this to every MAVLink port (several instances on one machine, as PX4 SITL's -i)")
    p.add_argument("--gcs", default="127.0.0.1:14550", help="where the ground-station stream goes (default 127.0.0.1:14550, QGroundControl)")
    p.add_argument("--api", default="127.0.0.1:14540", help="where the API stream goes (default 127.0.0.1:14540, MAVSDK/MAVROS)")
    p.add_argument("--onboard-port", type=int, default=14580, help="local UDP port of the onboard link for the companion (default 14580)")
    p.add_argument("--params", help="parameter file: loaded at start, changed values saved (default: OUT/params.yaml, or none)")
    p.add_argument("--out", help="directory for the resolved config, truth.csv and events.jsonl")
    p.add_argument("--quiet", action="store_true", help="no status line each simulated second")


def build_config(args) -> SimConfig:
    overrides = list(args.set)
    if args.world:
        overrides.append(f"world={args.world}")
    if args.seed is not None:
        overrides.append(f"seed={args.seed}")
    if args.mocap:
        overrides.append("mocap.enabled=true")
    return load_config(SimConfig, args.config, overrides)


class Recorder:
    """truth.csv and events.jsonl, flushed as written so a killed run leaves them readable."""

    def __init__(self, out: Path | None):
        self.truth = self.events = self.estimate = None
        if out is None:
            return
        out.mkdir(parents=True, exist_ok=True)
        self.truth = open(out / "truth.csv", "w", buffering=1)
        self.truth.write("t_s,north_m,east_m,down_m,vn_m_s,ve_m_s,vd_m_s,qw,qx,qy,qz\n")
        self.events = open(out / "events.jsonl", "w", buffering=1)
        # what the autopilot believes (EKF2's output), beside the truth
        self.estimate = open(out / "estimate.csv", "w", buffering=1)
        self.estimate.write("t_s,north_m,east_m,down_m,vn_m_s,ve_m_s,vd_m_s,qw,qx,qy,qz,xy_valid,z_valid\n")

    def state(self, t_s: float, s, est=None) -> None:
        if self.truth is not None:
            v = np.concatenate([s.position_ned_m, s.velocity_ned_m_s, s.q])
            self.truth.write(f"{t_s:.4f}," + ",".join(f"{x:.5f}" for x in v) + "\n")
        if self.estimate is not None and est is not None:
            # an invalid estimate is written as NaN, not as the numbers the filter holds meanwhile
            pos = est.position_ned_m if (est.xy_valid and est.z_valid) else np.full(3, np.nan)
            v = np.concatenate([pos, est.velocity_ned_m_s, est.q])
            # stamped with the time the estimate is valid at (up to a control period before now)
            self.estimate.write(f"{est.t_s:.4f}," + ",".join(f"{x:.5f}" for x in v) + f",{int(est.xy_valid)},{int(est.z_valid)}\n")

    def event(self, ev: dict) -> None:
        if self.events is not None:
            self.events.write(json.dumps(ev) + "\n")
            self.events.flush()  # one whole line per event reaches the file: a killed run leaves it readable

    def close(self) -> None:
        for f in (self.truth, self.events, self.estimate):
            if f is not None:
                f.close()


class EventLog:
    """Every event record to ``events.jsonl`` (one flushed line each) and to ``sim/events``."""

    def __init__(self, rec: Recorder, zo: "ZenohOutputs | None"):
        self.rec, self.zo = rec, zo

    def write(self, ev: dict) -> None:
        self.rec.event(ev)
        if self.zo is not None:
            self.zo.put_event(ev)

    def write_all(self, evs: list[dict]) -> None:
        for ev in evs:
            self.write(ev)


def record_server_statustext(server, events: EventLog) -> None:
    """Record the STATUSTEXT the MAVLink server sends of its own (``source: "server"``; a text the
    server's rate limit holds back is not sent, so not recorded). The firmware's events reach the
    server's ``statustext`` with ``rate_limit=False`` from the tap, which has recorded them already."""
    send, broadcast = server.statustext, server.broadcast
    sent = [False]

    def broadcast_seen(msg, exclude=None):
        if msg.get_type() == "STATUSTEXT":
            sent[0] = True
        broadcast(msg, exclude)

    def statustext(text, severity=4, rate_limit=True):  # 4: MAV_SEVERITY_WARNING, the server's default
        sent[0] = False
        send(text, severity, rate_limit)
        if rate_limit and sent[0]:
            events.write(statustext_record(server.t_s, text, severity, "server"))

    server.broadcast = broadcast_seen
    server.statustext = statustext


class ZenohOutputs:
    """The simulator's Zenoh side: sensor/truth/clock/event publishers and lockstep acks."""

    def __init__(self, endpoint: str, vehicle: str, lossless: bool = False):
        from floorhop import msgs
        from floorhop.bus import JSON_TYPE, open_bus, simulator_bus_config

        self.msgs = msgs
        self.bus = open_bus(simulator_bus_config(endpoint, vehicle=vehicle))
        b = self.bus
        # in lockstep nothing may be lost (a lost frame is a lockstep timeout): block when full
        self.laser = b.publisher("sensor/laser", "sensor_msgs/msg/LaserScan", block=lossless)
        self.camera = b.publisher("sensor/camera", "sensor_msgs/msg/Image", block=lossless)
        self.truth = b.publisher("sim/truth", "nav_msgs/msg/Odometry")
        self.clock = b.publisher("sim/clock", "rosgraph_msgs/msg/Clock")
        self.events = b.publisher("sim/events", JSON_TYPE, block=True)
        self.acks = b.queue_subscriber("lockstep/ack")

    def publish(self, kind: str, payload, t_s: float) -> None:
        m = self.msgs
        if kind == "laser":
            self.laser.put(m.encode_laser_scan(payload))
        elif kind == "camera":
            self.camera.put(m.encode_image(payload[1], payload[0]))
        elif kind == "truth":
            s = payload
            zero6 = np.zeros((6, 6))
            self.truth.put(m.encode_odometry(m.OdometryData(
                stamp_s=t_s, position=s.position_ned_m, q=s.q,
                velocity_linear=_to_body(s.q, s.velocity_ned_m_s), velocity_angular=s.omega_frd_rad_s,
                pose_covariance=zero6, twist_covariance=zero6)))

    def put_clock(self, t_s: float) -> None:
        self.clock.put(self.msgs.encode_clock(t_s))

    def put_event(self, ev: dict) -> None:
        self.events.put(self.msgs.encode_json(ev))

    def close(self) -> None:
        self.bus.close()


def _to_body(q, v_ned):
    return quat_to_rot(q).T @ v_ned


def _host_port(text: str, what: str) -> tuple[str, int]:
    host, _, port = text.rpartition(":")
    try:
        return host or "127.0.0.1", int(port)
    except ValueError:
        raise ConfigError(f"{what}: expected HOST:PORT, got {text!r}") from None


def build_mavlink_config(args):
    from autopilot_sim.mavlink.server import MavlinkServerConfig, default_links

    off = args.port_offset
    links = default_links()
    gh, gp = _host_port(args.gcs, "--gcs")
    ah, ap = _host_port(args.api, "--api")
    for lc in links:
        if lc.name == "gcs":
            lc.local_port, lc.remote_host, lc.remote_port = lc.local_port + off, gh, gp + off
        elif lc.name == "api":
            lc.local_port, lc.remote_host, lc.remote_port = lc.local_port + off, ah, ap + off
        elif lc.name == "onboard":
            lc.local_port = args.onboard_port + off
    return MavlinkServerConfig(links=links)


def build_autopilot(cfg: SimConfig, params_path: Path | None):
    from autopilot_sim.firmware.autopilot import Autopilot
    from autopilot_sim.firmware.params import ParamStore, default_param_defs
    from autopilot_sim.firmware.params_file import attach_autosave, load_params

    store = ParamStore(default_param_defs(cfg.firmware.control.position, cfg.firmware.ekf))
    if params_path is not None and params_path.exists():
        load_params(params_path, store)
    if params_path is not None:
        attach_autosave(store, params_path)
    return Autopilot(cfg.vehicle.airframe, cfg.firmware.control, cfg.firmware.ekf, params=store)


def run(args) -> int:
    if args.help_config:
        from floorhop.config import describe

        print("\n".join(describe(SimConfig)))
        return 0
    from autopilot_sim.mavlink.server import MavlinkServer
    from autopilot_sim.simulation import Simulation
    from autopilot_sim.world.building_file import load_building

    try:
        speed = parse_speed(args.speed)
    except ValueError as e:
        raise ConfigError(str(e)) from None
    cfg = build_config(args)
    building = load_building(cfg.world)
    out = Path(args.out) if args.out else None
    if out is not None:
        save_config(cfg, out / "sim_config.yaml")
    params_path = Path(args.params) if args.params else (out / "params.yaml" if out is not None else None)
    autopilot = build_autopilot(cfg, params_path)
    tap = FirmwareEventTap(autopilot)  # the server reads the firmware's events through it
    o = building.origin
    autopilot.set_origin(o.lat_deg, o.lon_deg, o.alt_m)  # as an operator would with SET_GPS_GLOBAL_ORIGIN
    sim = Simulation(cfg, building, firmware=autopilot)
    server = MavlinkServer(tap, build_mavlink_config(args)).open()
    rec = Recorder(out)
    zo = None if args.no_zenoh else ZenohOutputs(args.zenoh, args.vehicle, lossless=args.lockstep)
    events = EventLog(rec, zo)
    record_server_statustext(server, events)
    events.write_all(tap.collect(sim.t_s))
    lockstep = Lockstep(timeout_s=args.lockstep_timeout) if args.lockstep else None
    pacer = Pacer(speed)
    clock_every = max(1, round(cfg.physics_rate_hz / cfg.output.clock_rate_hz))
    next_status = 1.0
    collisions = 0
    log.info("simulating %s (%d floors), seed %d, speed %s%s", building.name, len(building.floors), cfg.seed,
             args.speed, ", lockstep" if lockstep else "")
    try:
        while sim.t_s < args.duration - 1e-9:
            t_fw = sim.t_s  # the firmware runs at the start of the step
            outputs = sim.step()
            events.write_all(tap.collect(t_fw))
            t = sim.t_s
            laser_stamps = []
            for kind, payload in outputs:
                if kind == "truth":
                    rec.state(t, payload, autopilot.estimate())
                elif kind == "collision":
                    collisions += 1
                    ev = {"t_s": t, "event": "collision", **_collision_dict(payload)}
                    events.write(ev)
                    log.warning("collision at t=%.2f s: %s", t, ev)
                elif kind == "crash":
                    events.write({"t_s": t, "event": "crash", **payload})
                elif kind == "laser":
                    laser_stamps.append(payload.stamp_s)
                if zo is not None:
                    zo.publish(kind, payload, t)
            server.service(t)
            events.write_all(tap.collect(t))  # what commands changed at once
            if zo is not None and sim.steps % clock_every == 0:
                zo.put_clock(t)
            if lockstep is not None and zo is not None:
                for stamp in laser_stamps:
                    _wait_lockstep(lockstep, zo, server, stamp, events, tap)
            delay = pacer.sleep_needed(t, time.monotonic())
            if delay > 0.001:
                time.sleep(delay)
            if t >= next_status - 1e-9:
                next_status += 1.0
                if not args.quiet:
                    _status_line(sim, pacer, collisions)
    except KeyboardInterrupt:
        pass
    finally:
        server.close()
        if zo is not None:
            zo.close()
        rec.close()
    return 0


def _collision_dict(c) -> dict:
    return c.as_dict()


def _wait_lockstep(lockstep: Lockstep, zo: ZenohOutputs, server, stamp: float, events: EventLog,
                   tap: FirmwareEventTap) -> None:
    """Hold simulated time at ``stamp`` until every peer acknowledged it and its announced MAVLink
    message arrived; MAVLink is serviced meanwhile (at the same simulated time)."""
    deadline = time.monotonic() + lockstep.timeout_s
    while True:
        for s in zo.acks.drain():
            _apply_ack(lockstep, s.payload)
        server.service(server.t_s)
        events.write_all(tap.collect(server.t_s))
        waiting = lockstep.waiting_for(stamp, server.last_seq)
        if not waiting:
            return
        left = deadline - time.monotonic()
        if left <= 0:
            dropped = lockstep.timed_out(waiting)
            events.write({"t_s": stamp, "event": "lockstep_timeout", "peers": waiting, "dropped": dropped})
            log.warning("lockstep: no ack for frame %.3f s from %s%s", stamp, waiting,
                        f" (dropped {dropped})" if dropped else "")
            return
        s = zo.acks.get(timeout=min(left, 0.002))
        if s is not None:
            _apply_ack(lockstep, s.payload)


def _apply_ack(lockstep: Lockstep, payload: bytes) -> None:
    try:
        a = json.loads(payload)
        mid = a.get("mavlink_id")
        lockstep.on_ack(str(a["peer"]), float(a["stamp_s"]), a.get("mavlink_seq"), bool(a.get("leave", False)),
                        (int(mid[0]), int(mid[1])) if mid else None)
    except (ValueError, KeyError, TypeError):
        log.warning("malformed lockstep ack dropped: %r", payload[:80])


def _status_line(sim, pacer: Pacer, collisions: int) -> None:
    s = sim.state
    _, _, yaw = quat_to_euler(s.q)
    floor = sim.building.floor_index_at(-s.position_ned_m[2])
    rtf = pacer.real_time_factor()
    st = sim.firmware.status(sim.t_s)
    print(f"t={sim.t_s:7.1f}s  NED=({s.position_ned_m[0]:6.2f},{s.position_ned_m[1]:6.2f},{s.position_ned_m[2]:6.2f}) m  "
          f"yaw={math.degrees(yaw):6.1f}  floor={floor}  {'ARMED' if st.armed else 'disarmed'} {px4_mode_name(st.custom_mode)}  "
          f"rtf={rtf:5.2f}  collisions={collisions}", flush=True)


if __name__ == "__main__":
    from floorhop.cli import main

    sys.exit(main(["sim", *sys.argv[1:]]))
