"""``floorhop companion``: the companion computer's process (adapter around ``pipeline.py``).

It talks MAVLink 2 to the autopilot's onboard link (``--mavlink``, default
``udpout:127.0.0.1:14580``: ATTITUDE, HIGHRES_IMU, SCALED_PRESSURE in; HEARTBEAT, TIMESYNC,
ODOMETRY, OBSTACLE_DISTANCE out; DO_REPOSITION + STATUSTEXT to lower the vehicle when the laser
loses the floor, ``companion/link/lower_altitude.py``), reads the laser and camera from Zenoh
(``--zenoh``, default ``tcp/127.0.0.1:7447``, keys ``floorhop/<vehicle>/sensor/...``), runs the estimation
:class:`~companion.pipeline.Pipeline` and publishes ``companion/odometry``, ``companion/pose`` and
``companion/status``. With ``--lockstep`` it acknowledges every laser frame on ``lockstep/ack``
once the frame has been consumed and its ODOMETRY sent, quoting the MAVLink sequence number (and
sysid/compid) of the last frame it sent: the simulator then waits for that frame too. The
simulator compares that number for equality, so nothing may follow the acknowledged frame until
the next one: housekeeping messages (HEARTBEAT, TIMESYNC, SET_MESSAGE_INTERVAL) are held back and
sent just before the next frame's ODOMETRY, and the pose is not extrapolated between frames. With ``--out DIR`` it writes the resolved
configuration, ``odometry.csv``, ``status.jsonl`` and ``events.jsonl``, flushed line by line so
a killed run leaves them readable. SIGINT/SIGTERM stop it cleanly (lockstep peers leave).
With ``--record-inputs FILE`` (``--record-images`` too) every sample pushed into the pipeline, and
each flush, is appended to FILE (:mod:`companion.input_record_io`) for an offline replay
(``python -m tools.replay_inputs``).

SLAM (``slam.enabled``, default on): the pipeline's SLAM hook is
:class:`companion.slam.online_slam.OnlineSlam` (a map layer per floor, scan-to-map corrections
into EKF 1); its layers are written into ``--out DIR/maps`` (``floor_<k>.pgm/.yaml`` and
``map_index.yaml``, :mod:`companion.slam.map_file`; with the passages between floors learnt so
far, ``passages.yaml``) every ``slam.save_interval_s`` and at exit,
and published on ``companion/map/<floor>`` (nav_msgs/OccupancyGrid) at ``slam.publish_rate_hz``.
With ``slam.map_file`` set, that saved map is loaded (with its passages, so the planner can
plan between floors) and the hook only localises in it.

One main thread does all the work: Zenoh callbacks and the MAVLink receiver thread only put raw
items into one inbox.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import queue
import signal
import sys
import threading
import time
from pathlib import Path

from companion.config import CompanionConfig
from floorhop.config import load_config, save_config
from floorhop.errors import ConfigError

log = logging.getLogger(__name__)
PASSAGES_EVERY = 6  # the passages (the slowest map file, 0.1-0.3 s in a large building) with every 6th map save


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--mavlink", metavar="URL", help="autopilot link: udpout:HOST:PORT or udpin:HOST:PORT (default udpout:127.0.0.1:14580)")
    p.add_argument("--zenoh", metavar="ENDPOINT", help="Zenoh endpoint to connect to (default tcp/127.0.0.1:7447)")
    p.add_argument("--no-zenoh", action="store_true", help="no Zenoh session (MAVLink only; no laser, so no odometry)")
    p.add_argument("--config", metavar="FILE", help="YAML file overlaid on the defaults")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override one configuration value, e.g. odometry.keyframe_distance_m=0.5 (repeatable)")
    p.add_argument("--lockstep", action="store_true", help="acknowledge every laser frame to the simulator's lockstep")
    p.add_argument("--vehicle", metavar="NAME", help="vehicle name in the Zenoh keys (default mav1)")
    p.add_argument("--out", metavar="DIR", help="directory for the resolved config, odometry.csv, status.jsonl, events.jsonl")
    p.add_argument("--duration", type=float, default=math.inf, help="stop after this many wall-clock seconds (default: until interrupted)")
    p.add_argument("--record-inputs", metavar="FILE", help="record every sample pushed into the pipeline (and its flushes) into FILE "
                   "for an offline replay (python -m tools.replay_inputs; companion/input_record_io.py)")
    p.add_argument("--record-images", action="store_true", help="with --record-inputs: record the camera images too (large)")


def build_config(args) -> CompanionConfig:
    ov = list(getattr(args, "set", []) or [])
    if getattr(args, "mavlink", None):
        ov.append(f"mavlink.url={args.mavlink}")
    if getattr(args, "zenoh", None):
        ov.append(f"zenoh.connect=[{json.dumps(args.zenoh)}]")
    if getattr(args, "vehicle", None):
        ov.append(f"zenoh.vehicle={args.vehicle}")
    if getattr(args, "lockstep", False):
        ov.append("lockstep.enabled=true")
    return load_config(CompanionConfig, getattr(args, "config", None), ov)


class Recorder:
    """odometry.csv, status.jsonl, events.jsonl, line-buffered (readable after a kill)."""

    HEADER = ("t_s,north_m,east_m,down_m,roll_rad,pitch_rad,yaw_rad,vn_m_s,ve_m_s,vd_m_s,"
              "sigma_n_m,sigma_e_m,sigma_d_m,sigma_yaw_rad,reset_counter,quality,floor,from_scan\n")

    def __init__(self, out: Path | None):
        self.odom = self.status = self.events = None
        if out is None:
            return
        out.mkdir(parents=True, exist_ok=True)
        self.odom = open(out / "odometry.csv", "w", buffering=1)
        self.odom.write(self.HEADER)
        self.status = open(out / "status.jsonl", "w", buffering=1)
        self.events = open(out / "events.jsonl", "w", buffering=1)

    def odometry(self, est, from_scan: bool) -> None:
        if self.odom is None:
            return
        C = est.pose_covariance
        v = [*est.position_ned_m, *est.rpy_rad, *est.velocity_ned_m_s,
             math.sqrt(C[0, 0]), math.sqrt(C[1, 1]), math.sqrt(C[2, 2]), math.sqrt(C[5, 5])]
        self.odom.write(f"{est.t_s:.6f}," + ",".join(f"{x:.6f}" for x in v)
                        + f",{est.reset_counter},{est.quality},{est.floor_index},{int(from_scan)}\n")

    def write(self, stream: str, obj: dict) -> None:
        f = getattr(self, stream)
        if f is not None:
            from companion.pipeline import json_ready

            f.write(json.dumps(json_ready(obj)) + "\n")

    def close(self) -> None:
        for f in (self.odom, self.status, self.events):
            if f is not None:
                f.close()


def build_slam(cfg: CompanionConfig, altitude):
    """The pipeline's SLAM hook for ``cfg`` (None with SLAM off): localisation only on
    ``slam.map_file``, else the online SLAM (with loop closure when enabled); ``altitude`` is the
    pipeline's altitude filter (its floors give each layer's elevation). Used by the app and by
    ``tools/replay_inputs.py``, so a replay runs the flight's own hook."""
    if not cfg.slam.enabled:
        return None
    from companion.slam.online_slam import OnlineSlam

    def floor_elevation(k: int) -> float:
        return float(altitude.floors[min(max(k, 0), len(altitude.floors) - 1)])

    if cfg.slam.map_file:
        from companion.slam.map_file import load_map

        loaded = load_map(Path(cfg.slam.map_file), cfg.slam.same_floor_m)
        log.info("SLAM: localisation only in %s (%d floors, %s)", cfg.slam.map_file, len(loaded.layers),
                 "no passages saved" if loaded.passages is None else f"passages of {len(loaded.passages.counts)} layers")
        return OnlineSlam(cfg.slam, loaded.layers, localise_only=True, floor_elevation=floor_elevation)
    from companion.slam.loop_closure_io import build_slam_hook  # with slam.loop_closure.enabled: loop closure

    return build_slam_hook(cfg.slam, floor_elevation=floor_elevation, clock=time.thread_time)


class CompanionNode:
    """The running companion: links, pipeline, recorder; ``step`` is one main-loop iteration."""

    def __init__(self, cfg: CompanionConfig, out: Path | None = None, use_zenoh: bool = True,
                 record_inputs: Path | None = None, record_images: bool = False):
        from companion.link.mavlink_link import MavlinkLink, MavlinkReceiver
        from companion.pipeline import Pipeline

        self.cfg = cfg
        self.inputs = None  # the input recording (--record-inputs): every pushed sample and flush
        if record_inputs is not None:
            from companion.input_record_io import InputRecorder

            self.inputs = InputRecorder(record_inputs, images=record_images)
        self.inbox: queue.Queue = queue.Queue(maxsize=20000)
        self.pipeline = Pipeline(cfg, cpu_clock=time.thread_time)
        self.slam = build_slam(cfg, self.pipeline.altitude)
        self.pipeline.slam = self.slam
        self.map_dir = None if out is None else out / "maps"
        self._map_saves = 0
        self._closures_written = 0
        self._t_map_saved = self._t_map_published = time.monotonic()
        self.link = MavlinkLink(cfg.mavlink, cfg.timesync)
        self.link.hold_housekeeping = cfg.lockstep.enabled
        self.recorder = Recorder(out)
        if out is not None:
            save_config(cfg, out / "companion_config.yaml")
        self.counters = {"laser": 0, "camera": 0, "laser_bad": 0, "camera_bad": 0, "no_timesync": 0,
                         "inbox_dropped": 0, "odometry_sent": 0, "obstacles_sent": 0, "acks": 0,
                         "grace_flushes": 0}  # scans matched before the attitude covering their sweep came (lockstep.grace_s)
        self._stop = threading.Event()
        self._scan_wait_since: float | None = None
        self._last_release = time.monotonic()
        if cfg.lockstep.enabled and cfg.mavlink.laser_stamp_clock != "autopilot":
            log.warning("lockstep with laser_stamp_clock=companion: acknowledgements quote the raw laser stamps")
        self.zio = None
        if use_zenoh:
            from companion.link.zenoh_io import ZenohIO

            self.zio = ZenohIO(cfg.zenoh, self.deliver)
        from companion.link.lower_altitude import LowerAltitude

        self.lower_altitude = LowerAltitude(cfg.altitude_guard, self.link, self.pipeline.altitude,
                                            lambda ev: self.recorder.write("events", ev), self.counters)
        self.planner = None
        if cfg.planning.enabled or (cfg.planning.goto.enabled and self.zio is not None):  # companion/link/planner_io.py
            from companion.link.planning_io import planner_for_link

            self.planner = planner_for_link(cfg.planning, self.link, self.slam.map if self.slam is not None else None,
                                            self.zio.bus if self.zio is not None else None)
        self.rx = MavlinkReceiver(self.link, self.deliver)
        self.rx.start()
        log.info("companion: MAVLink %s (local port %d), Zenoh %s%s", cfg.mavlink.url, self.link.local_port,
                 cfg.zenoh.connect if use_zenoh else "off", ", lockstep" if cfg.lockstep.enabled else "")

    def save_maps(self, final: bool = False) -> None:
        """Write the SLAM layers into ``--out DIR/maps`` (atomic files; nothing without --out);
        the passages every ``PASSAGES_EVERY``-th save and at the end (``final``)."""
        if self.slam is None or self.map_dir is None or self.slam.localise_only:
            return
        from companion.slam.map_file import save_map

        self._map_saves += 1
        try:
            save_map(self.map_dir, self.slam.map, self.slam.keyframes, self.pipeline.ekf.t_s,
                     write_passages=final or self._map_saves % PASSAGES_EVERY == 1)
        except OSError as e:
            log.warning("could not write the maps into %s: %s", self.map_dir, e)

    def publish_maps(self) -> None:
        """Every SLAM layer on companion/map/<floor> (floor: rank by elevation)."""
        if self.slam is None or self.zio is None:
            return
        from companion.slam.map_file import floor_numbers
        from companion.slam.multilayer_map import occupancy_percent

        nums = floor_numbers(self.slam.map)
        stamp = self.pipeline.ekf.t_s or 0.0
        for layer in self.slam.map.layers:
            g = layer.grid
            if g.shape[0]:
                self.zio.publish_map(nums[layer.id], stamp, occupancy_percent(g), g.resolution_m, g.origin_xy_m,
                                     layer.elevation_m)

    def _maps_housekeeping(self, now: float) -> None:
        sc = self.cfg.slam
        if self.slam is None:
            return
        if self.map_dir is not None and now - self._t_map_saved >= sc.save_interval_s:
            self._t_map_saved = now
            self.save_maps()
        if sc.publish_rate_hz > 0 and now - self._t_map_published >= 1.0 / sc.publish_rate_hz:
            self._t_map_published = now
            self.publish_maps()

    # -------------------------------------------------------------------------- inputs
    def deliver(self, item: tuple) -> None:
        """Thread-safe entry for raw inputs: ("mavlink", (msg, t_ns)), ("laser", bytes), ("camera", bytes)."""
        try:
            self.inbox.put_nowait(item)
        except queue.Full:
            self.counters["inbox_dropped"] += 1

    def stop(self) -> None:
        self._stop.set()

    @property
    def stopped(self) -> bool:
        return self._stop.is_set()

    def step(self, timeout_s: float = 0.05) -> None:
        """Wait for input (at most ``timeout_s``), handle everything queued, do the housekeeping."""
        try:
            item = self.inbox.get(timeout=timeout_s)
        except queue.Empty:
            item = None
        while item is not None:
            self._handle(item)
            try:
                item = self.inbox.get_nowait()
            except queue.Empty:
                item = None
        now = time.monotonic()
        if self.pipeline.pending_scans:
            if self._scan_wait_since is None:
                self._scan_wait_since = now
            elif now - self._scan_wait_since > self.cfg.lockstep.grace_s:
                self.counters["grace_flushes"] += 1
                self._dispatch(self._flush())
        else:
            self._scan_wait_since = None
        self.lower_altitude.service()  # the altitude filter's lower_setpoint -> DO_REPOSITION (companion/link/lower_altitude.py)
        self.link.service()
        self._maps_housekeeping(now)
        if self.link.hold_housekeeping and now - self._last_release > 0.5:
            self.link.release()  # no laser frames for a while: do not starve the autopilot of heartbeats
            self._last_release = now

    def _handle(self, item: tuple) -> None:
        from companion.link.zenoh_io import image_sample, scan_sample

        kind, payload = item
        if kind == "mavlink":
            msg, t_ns = payload
            sample = self.link.handle(msg, t_ns)
            if self.planner is not None and msg.get_type() in self.planner.MESSAGES:
                self.planner.on_message(msg)
            if sample is not None:
                self._dispatch(self._push(sample))
            return
        try:
            s = scan_sample(payload) if kind == "laser" else image_sample(payload)
        except Exception as e:  # a malformed payload from the bus must not stop the companion
            self.counters[f"{kind}_bad"] += 1
            log.warning("undecodable %s payload dropped: %s", kind, e)
            return
        self.counters[kind] += 1
        if self.cfg.mavlink.laser_stamp_clock == "companion":
            if not self.link.timesync.valid:
                self.counters["no_timesync"] += 1
                return
            s.t_s = self.link.timesync.to_autopilot_s(s.t_s)
        self._dispatch(self._push(s))

    def _push(self, sample) -> list:
        if self.inputs is not None:
            self.inputs.write(sample)
        return self.pipeline.push(sample)

    def _flush(self) -> list:
        if self.inputs is not None:
            self.inputs.mark_flush()
        return self.pipeline.flush()

    # -------------------------------------------------------------------------- outputs
    def _dispatch(self, outs: list) -> None:
        from companion.pipeline import FloorOutput, ObstacleOutput, OdometryOutput, ScanDone, StatusOutput, closure_event

        if not outs:
            return
        lockstep = self.cfg.lockstep.enabled
        ack_stamp = None
        if lockstep and any(isinstance(o, ScanDone) for o in outs):
            self.link.release()
            self._last_release = time.monotonic()
        for o in outs:
            if isinstance(o, OdometryOutput):
                if lockstep and o.between_scans:
                    continue  # nothing may follow an acknowledged frame on the link (see module docstring)
                est = o.estimate
                self.link.send_odometry(est, int(round(est.t_s * 1e6)))
                self.counters["odometry_sent"] += 1
                self.recorder.odometry(est, o.from_scan)
                if self.planner is not None:
                    self.planner.on_estimate(est)
                if self.zio is not None:
                    self.zio.publish_odometry(est)
            elif isinstance(o, ObstacleOutput):
                self.link.send_obstacles(o, int(round(o.t_s * 1e6)))
                self.counters["obstacles_sent"] += 1
            elif isinstance(o, ScanDone):
                ack_stamp = o.stamp_raw_s if ack_stamp is None else max(ack_stamp, o.stamp_raw_s)
            elif isinstance(o, FloorOutput):
                ev = {"t_s": o.event.t_s, "event": "floor", "floor": o.event.floor_index,
                      "elevation_m": o.event.floor_elevation_m, "new_floor": o.event.new_floor}
                log.info("floor event: %s", ev)
                self.recorder.write("events", ev)
            elif isinstance(o, StatusOutput):
                st = dict(o.status)
                st["link"] = self.link_status()
                if self.planner is not None:
                    st["planning"] = self.planner.status()
                    for ev in self.planner.events():
                        self.recorder.write("events", ev)
                closures = getattr(self.slam, "closures", None) or []
                for c in closures[self._closures_written:]:  # each accepted loop closure, once
                    self.recorder.write("events", closure_event(c))
                self._closures_written = len(closures)
                self.recorder.write("status", st)
                if self.zio is not None:
                    self.zio.publish_status(st)
        if lockstep and ack_stamp is not None and self.zio is not None:
            self.zio.send_ack(self.cfg.lockstep.peer, ack_stamp, self.link.last_seq,
                              (self.cfg.mavlink.sysid, self.cfg.mavlink.compid))
            log.debug("lockstep ack %.3f s, MAVLink seq %s", ack_stamp, self.link.last_seq)
            self.counters["acks"] += 1

    def link_status(self) -> dict:
        ts = self.link.timesync
        return {"mavlink": self.link.counters.as_dict(), "node": dict(self.counters),
                "timesync": {"valid": ts.valid, "converged": ts.converged, "offset_s": ts.offset_ns * 1e-9,
                             "rtt_ms": None if ts.rtt_ns is None else ts.rtt_ns * 1e-6, "resets": ts.resets},
                "intervals_acked": list(self.link.intervals_acked), "intervals_failed": list(self.link.intervals_failed)}

    # -------------------------------------------------------------------------- life cycle
    def run(self, duration_s: float = math.inf) -> None:
        t_end = time.monotonic() + duration_s
        while not self._stop.is_set() and time.monotonic() < t_end:
            self.step(0.05)

    def close(self) -> None:
        try:
            self._dispatch(self._flush())
        except Exception:
            log.exception("final flush failed")
        if self.inputs is not None:
            self.inputs.close()
        self.save_maps(final=True)
        if self.cfg.lockstep.enabled and self.zio is not None:
            try:
                self.zio.send_ack(self.cfg.lockstep.peer, -1.0, None, leave=True)
            except Exception:
                log.exception("could not leave the lockstep")
        if self.planner is not None:
            self.planner.close()
        if hasattr(self.slam, "close"):
            self.slam.close()  # the loop-closure worker thread
        self.rx.stop()
        self.rx.join(timeout=1.0)
        self.link.close()
        if self.zio is not None:
            self.zio.close()
        self.recorder.close()


def run(args) -> int:
    cfg = build_config(args)
    out = Path(args.out) if getattr(args, "out", None) else None
    rec = getattr(args, "record_inputs", None)
    if getattr(args, "record_images", False) and not rec:
        raise ConfigError("--record-images needs --record-inputs FILE")
    node = CompanionNode(cfg, out, use_zenoh=not getattr(args, "no_zenoh", False),
                         record_inputs=Path(rec) if rec else None, record_images=getattr(args, "record_images", False))

    def on_signal(signum, frame):
        log.info("signal %d: stopping", signum)
        node.stop()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        node.run(getattr(args, "duration", math.inf))
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        node.close()
    st = node.link_status()
    log.info("companion stopped: %s", st["node"])
    return 0


if __name__ == "__main__":
    from floorhop.cli import main

    sys.exit(main(["companion", *sys.argv[1:]]))
