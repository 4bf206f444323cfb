"""The companion's MAVLink 2 link to the autopilot (adapter; DESIGN.md "MAVLink").

Transport: UDP as PX4 expects of an onboard computer. ``udpout:HOST:PORT`` (default
``udpout:127.0.0.1:14580``) sends to the autopilot's onboard port from a local port of our own,
and the autopilot answers that port; ``udpin:HOST:PORT`` listens and answers whoever wrote the
last valid frame. Every datagram is parsed on its own (a partial frame left at its end is
malformed, never glued to the next datagram); malformed frames (bad prefix, CRC, length) and
frames with unknown message ids are counted and dropped (pymavlink returns the latter before it
checks their CRC), as are frames from anyone but the autopilot (``target_sysid/compid``).

We are sysid 1, compid 191 (MAV_COMP_ID_ONBOARD_COMPUTER): HEARTBEAT at 1 Hz as
MAV_TYPE_ONBOARD_CONTROLLER / MAV_AUTOPILOT_INVALID; the rates of ATTITUDE, HIGHRES_IMU,
SCALED_PRESSURE and LOCAL_POSITION_NED are asked for with MAV_CMD_SET_MESSAGE_INTERVAL (one at a
time, resent until acknowledged); TIMESYNC requests are sent and the autopilot's are answered
(:mod:`companion.link.timesync`). The autopilot's state (armed, landed state, global origin, local
down) is kept in :attr:`MavlinkLink.autopilot` (:mod:`companion.link.autopilot_state`), and the
COMMAND_ACKs of other commands in :attr:`MavlinkLink.command_acks` for whoever sent them.

Conversions at the wire (the only place):

- in: ATTITUDE -> :class:`AttitudeSample`, HIGHRES_IMU -> :class:`ImuSample` (FRD),
  SCALED_PRESSURE -> :class:`BaroSample` (hPa -> Pa), LOCAL_POSITION_NED ->
  :class:`LocalPositionSample`; stamps (``time_boot_ms`` / ``time_usec``) are the autopilot's
  clock, which is the pipeline's time base.
- out: ODOMETRY (frame MAV_FRAME_LOCAL_NED, child MAV_FRAME_BODY_FRD, so the velocity and its
  covariance are rotated into the body frame; estimator MAV_ESTIMATOR_TYPE_VISION, as PX4 EKF2
  rejects LIDAR; covariances as 21-element row-major upper triangles), OBSTACLE_DISTANCE (72
  sectors of 5 deg, MAV_FRAME_BODY_FRD, cm).
"""

from __future__ import annotations

import logging
import math
import os
import select
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field
from typing import Callable

os.environ.setdefault("MAVLINK20", "1")

import numpy as np
from pymavlink.dialects.v20 import common as mavlink2

from companion.config import MavlinkConfig, TimesyncConfig
from companion.link.autopilot_state import AutopilotState
from companion.link.timesync import Timesync
from companion.pipeline import ObstacleOutput
from companion.estimation.pose_ekf import PoseEstimate
from companion.sources import ImuSample
from companion.sources.samples import AttitudeSample, BaroSample, LocalPositionSample
from floorhop.errors import ConfigError, LinkError
from floorhop.geometry import quat_to_rot

log = logging.getLogger(__name__)

M = mavlink2
ANGULAR_RATE_VAR = 0.05 ** 2  # (rad/s)^2 reported for the body rates (the autopilot's own gyro)


# ------------------------------------------------------------------------------------------ pure conversions
def parse_url(url: str) -> tuple[str, str, int]:
    """``udpout:HOST:PORT`` / ``udpin:HOST:PORT`` (also ``udp:`` = udpin, ``//`` tolerated) ->
    (kind, host, port)."""
    u = url.strip().replace("://", ":")
    try:
        kind, host, port_s = u.split(":")
        port = int(port_s)
    except ValueError:
        raise ConfigError(f"MAVLink URL {url!r}: expected udpout:HOST:PORT or udpin:HOST:PORT") from None
    kind = {"udp": "udpin"}.get(kind, kind)
    if kind not in ("udpout", "udpin") or not 0 < port < 65536 or not host:
        raise ConfigError(f"MAVLink URL {url!r}: expected udpout:HOST:PORT or udpin:HOST:PORT")
    return kind, host, port


def upper_triangle(C: np.ndarray) -> list[float]:
    """Row-major upper triangle (21 values) of a 6x6 matrix (MAVLink covariance fields)."""
    C = np.asarray(C, dtype=float)
    if C.shape != (6, 6):
        raise ValueError(f"covariance must be 6x6, got {C.shape}")
    return [float(C[i, j]) for i in range(6) for j in range(i, 6)]


def odometry_message(est: PoseEstimate, time_usec: int) -> M.MAVLink_odometry_message:
    """ODOMETRY for a :class:`PoseEstimate` stamped ``time_usec`` (autopilot clock)."""
    R = quat_to_rot(est.q)
    v_body = R.T @ est.velocity_ned_m_s
    Cv = np.zeros((6, 6))
    Cv[:3, :3] = R.T @ est.velocity_covariance @ R
    Cv[3, 3] = Cv[4, 4] = Cv[5, 5] = ANGULAR_RATE_VAR
    w = np.asarray(est.angular_velocity_frd_rad_s, dtype=float)
    p = est.position_ned_m
    return M.MAVLink_odometry_message(
        int(time_usec), M.MAV_FRAME_LOCAL_NED, M.MAV_FRAME_BODY_FRD, float(p[0]), float(p[1]), float(p[2]),
        [float(x) for x in est.q], float(v_body[0]), float(v_body[1]), float(v_body[2]),
        float(w[0]), float(w[1]), float(w[2]), upper_triangle(est.pose_covariance), upper_triangle(Cv),
        reset_counter=int(est.reset_counter) % 256, estimator_type=M.MAV_ESTIMATOR_TYPE_VISION,
        quality=int(np.clip(est.quality, -1, 100)),
    )


def obstacle_message(obs: ObstacleOutput, time_usec: int) -> M.MAVLink_obstacle_distance_message:
    """OBSTACLE_DISTANCE (body FRD) from an :class:`ObstacleOutput`; sectors beyond 72 refused."""
    d = np.asarray(obs.distances_cm, dtype=np.uint16)
    if len(d) > 72:
        raise ValueError(f"OBSTACLE_DISTANCE carries at most 72 sectors, got {len(d)}")
    dist = [int(x) for x in d] + [65535] * (72 - len(d))
    return M.MAVLink_obstacle_distance_message(
        int(time_usec), M.MAV_DISTANCE_SENSOR_LASER, dist, int(round(obs.increment_deg)), int(obs.min_cm),
        int(obs.max_cm), increment_f=float(obs.increment_deg), angle_offset=float(obs.angle_offset_deg),
        frame=M.MAV_FRAME_BODY_FRD,
    )


def to_sample(msg):
    """A received autopilot message as a pipeline sample (or None if it is not one)."""
    t = msg.get_type()
    if t == "ATTITUDE":
        return AttitudeSample(msg.time_boot_ms * 1e-3, msg.roll, msg.pitch, msg.yaw,
                              np.array([msg.rollspeed, msg.pitchspeed, msg.yawspeed], dtype=float))
    if t == "HIGHRES_IMU":
        if (msg.fields_updated & 0x3F) != 0x3F and msg.fields_updated != 0:
            return None
        g = np.array([msg.xgyro, msg.ygyro, msg.zgyro], dtype=float)
        a = np.array([msg.xacc, msg.yacc, msg.zacc], dtype=float)
        if not (np.all(np.isfinite(g)) and np.all(np.isfinite(a))):
            return None
        return ImuSample(msg.time_usec * 1e-6, g, a, frame_id="base_link_frd")
    if t == "SCALED_PRESSURE":
        if not (math.isfinite(msg.press_abs) and msg.press_abs > 0):
            return None
        return BaroSample(msg.time_boot_ms * 1e-3, msg.press_abs * 100.0, msg.temperature / 100.0)
    if t == "LOCAL_POSITION_NED":
        return LocalPositionSample(msg.time_boot_ms * 1e-3, np.array([msg.x, msg.y, msg.z]), np.array([msg.vx, msg.vy, msg.vz]))
    return None


# ------------------------------------------------------------------------------------------ counters
@dataclass
class LinkCounters:
    datagrams: int = 0
    frames: int = 0
    malformed: int = 0
    unknown_id: int = 0
    foreign: int = 0
    sent: int = 0
    send_errors: int = 0
    by_type: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return {k: v for k, v in self.__dict__.items()}


@dataclass
class _IntervalRequest:
    msg_id: int
    interval_us: int
    tries: int = 0
    last_sent_s: float = -math.inf


# ------------------------------------------------------------------------------------------ the link
class MavlinkLink:
    """One UDP MAVLink 2 link. ``recv`` is safe to call from a receiver thread; all sending goes
    through :meth:`send` (locked), so :attr:`last_seq` is the sequence number of the last frame
    on the wire. ``wall_s`` (s) and ``now_ns`` (TIMESYNC, ns) are our clocks, injectable."""

    def __init__(self, cfg: MavlinkConfig | None = None, ts_cfg: TimesyncConfig | None = None,
                 wall_s: Callable[[], float] = time.monotonic, now_ns: Callable[[], int] = time.monotonic_ns):
        self.cfg = cfg = cfg or MavlinkConfig()
        self.kind, host, port = parse_url(cfg.url)
        self._wall_s, self._now_ns = wall_s, now_ns
        self.mav = M.MAVLink(None, srcSystem=cfg.sysid, srcComponent=cfg.compid)
        self.mav.robust_parsing = True
        self._rx = M.MAVLink(None, srcSystem=cfg.sysid, srcComponent=cfg.compid)
        self._rx.robust_parsing = True
        self.timesync = Timesync(ts_cfg)
        self.counters = LinkCounters()
        self._lock = threading.Lock()
        self._held: deque = deque()
        self.hold_housekeeping = False
        self.last_seq: int | None = None
        self.autopilot_heartbeat_s: float | None = None
        self.autopilot_time_s: float | None = None  # the newest ATTITUDE / HIGHRES_IMU stamp (the autopilot's clock)
        self._heartbeat_autopilot_s: float | None = None
        self.autopilot_addr: tuple[str, int] | None = None
        self.autopilot = AutopilotState()  # armed, landed state, origin, local down (companion/link/autopilot_state.py)
        self.command_acks: deque = deque(maxlen=64)  # (command, result) of COMMAND_ACKs other than SET_MESSAGE_INTERVAL
        try:
            self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            if self.kind == "udpout":
                self.sock.bind(("0.0.0.0" if host not in ("127.0.0.1", "localhost") else "127.0.0.1", 0))
                self.remote: tuple[str, int] | None = (socket.gethostbyname(host), port)
            else:
                self.sock.bind((host, port))
                self.remote = None
        except OSError as e:
            raise LinkError(f"MAVLink {cfg.url}: {e.strerror}") from None
        self.sock.setblocking(False)
        self._next_heartbeat = 0.0
        self._next_timesync = 0.0
        rates = [(M.MAVLINK_MSG_ID_ATTITUDE, cfg.attitude_hz), (M.MAVLINK_MSG_ID_HIGHRES_IMU, cfg.imu_hz),
                 (M.MAVLINK_MSG_ID_SCALED_PRESSURE, cfg.baro_hz), (M.MAVLINK_MSG_ID_LOCAL_POSITION_NED, cfg.local_position_hz)]
        self._intervals = deque(_IntervalRequest(mid, int(round(1e6 / hz)) if hz > 0 else -1) for mid, hz in rates)
        self.intervals_acked: list[int] = []
        self.intervals_failed: list[int] = []
        self._closed = False

    @property
    def local_port(self) -> int:
        return self.sock.getsockname()[1]

    # -------------------------------------------------------------------------- receive
    def wait_readable(self, timeout_s: float) -> bool:
        try:
            r, _, _ = select.select([self.sock], [], [], timeout_s)
        except (OSError, ValueError):
            return False
        return bool(r)

    def recv(self) -> list[tuple[object, int]]:
        """Every datagram waiting: the valid autopilot messages with our receive time (ns)."""
        out = []
        while True:
            try:
                data, addr = self.sock.recvfrom(65535)
            except (BlockingIOError, InterruptedError):
                return out
            except OSError:
                return out
            t_ns = self._now_ns()
            self.counters.datagrams += 1
            out.extend((m, t_ns) for m in self._parse_datagram(data, addr))

    def _parse_datagram(self, data: bytes, addr) -> list:
        rx, c = self._rx, self.counters
        try:
            msgs = rx.parse_buffer(data) or []
        except Exception:  # pymavlink raises plain exceptions on some garbage; never let it kill the link
            msgs = []
            c.malformed += 1
        if rx.buf_len() > 0:  # a partial frame at the end of the datagram
            c.malformed += 1
        rx.buf, rx.buf_index, rx.expected_length = bytearray(), 0, M.HEADER_LEN_V1 + 2
        good = []
        for m in msgs:
            if isinstance(m, M.MAVLink_bad_data):
                c.malformed += 1
                continue
            if isinstance(m, M.MAVLink_unknown):
                c.unknown_id += 1
                continue
            if m.get_srcSystem() != self.cfg.target_sysid or m.get_srcComponent() != self.cfg.target_compid:
                c.foreign += 1
                continue
            c.frames += 1
            name = m.get_type()
            c.by_type[name] = c.by_type.get(name, 0) + 1
            good.append(m)
        if good and self.kind == "udpin":
            self.remote = addr
        if good:
            self.autopilot_addr = addr
        return good

    def handle(self, msg, t_recv_ns: int) -> object | None:
        """Protocol side effects of one received message (TIMESYNC, COMMAND_ACK, HEARTBEAT);
        returns the pipeline sample it carries, if any."""
        t = msg.get_type()
        self.autopilot.on_message(msg)
        if t == "TIMESYNC":
            ans = self.timesync.handle(msg.tc1, msg.ts1, t_recv_ns)
            if ans is not None:
                self.send(M.MAVLink_timesync_message(*ans), housekeeping=True)
            return None
        if t == "COMMAND_ACK":
            self._on_ack(msg)
            return None
        if t == "HEARTBEAT":
            self.autopilot_heartbeat_s = self._wall_s()
            return None
        if t == "ATTITUDE":
            self._autopilot_time(msg.time_boot_ms * 1e-3)
        elif t == "HIGHRES_IMU":
            self._autopilot_time(msg.time_usec * 1e-6)
        return to_sample(msg)

    def _autopilot_time(self, t_s: float) -> None:
        if self.autopilot_time_s is None or t_s > self.autopilot_time_s:
            self.autopilot_time_s = t_s

    def _on_ack(self, msg) -> None:
        if msg.command != M.MAV_CMD_SET_MESSAGE_INTERVAL:
            self.command_acks.append((int(msg.command), int(msg.result)))
            return
        if not self._intervals:
            return
        req = self._intervals[0]
        if msg.result == M.MAV_RESULT_ACCEPTED:
            self.intervals_acked.append(req.msg_id)
        else:
            log.warning("autopilot refused SET_MESSAGE_INTERVAL for message %d (result %d)", req.msg_id, msg.result)
            self.intervals_failed.append(req.msg_id)
        self._intervals.popleft()

    # -------------------------------------------------------------------------- send
    def send(self, msg, housekeeping: bool = False) -> None:
        """Pack and send one message (housekeeping messages are held while
        :attr:`hold_housekeeping` is set, and go out with the next :meth:`release`)."""
        with self._lock:
            if housekeeping and self.hold_housekeeping:
                self._held.append(msg)
                return
            self._send_locked(msg)

    def release(self) -> None:
        """Send the held housekeeping messages now."""
        with self._lock:
            while self._held:
                self._send_locked(self._held.popleft())

    def _send_locked(self, msg) -> None:
        if self.remote is None or self._closed:
            return
        buf = msg.pack(self.mav)
        self.mav.seq = (self.mav.seq + 1) % 256  # MAVLink.send would; pack alone does not
        try:
            self.sock.sendto(buf, self.remote)
            self.counters.sent += 1
            self.last_seq = buf[4] if buf[0] == M.PROTOCOL_MARKER_V2 else buf[2]
        except OSError as e:
            self.counters.send_errors += 1
            log.debug("MAVLink send failed: %s", e)

    def service(self) -> None:
        """Periodic sends (wall clock): HEARTBEAT, TIMESYNC requests, pending SET_MESSAGE_INTERVAL.

        The autopilot judges our HEARTBEAT in its own clock, which in SITL may run faster than the
        wall clock (a simulator catching up after a stall): a heartbeat also goes out whenever a
        heartbeat period has passed in the autopilot's clock (its ATTITUDE / HIGHRES_IMU stamps)."""
        now = self._wall_s()
        cfg = self.cfg
        period = 1.0 / cfg.heartbeat_hz
        t_ap = self.autopilot_time_s
        due_ap = t_ap is not None and (self._heartbeat_autopilot_s is None or t_ap - self._heartbeat_autopilot_s >= period)
        if now >= self._next_heartbeat or due_ap:
            self._next_heartbeat = now + period
            self._heartbeat_autopilot_s = t_ap
            self.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0,
                                                  M.MAV_STATE_ACTIVE, 3), housekeeping=True)
        if cfg.timesync_hz > 0 and now >= self._next_timesync:
            self._next_timesync = now + 1.0 / cfg.timesync_hz
            self.send(M.MAVLink_timesync_message(*self.timesync.request(self._now_ns())), housekeeping=True)
        if self._intervals and self.remote is not None:
            req = self._intervals[0]
            if now - req.last_sent_s >= cfg.interval_retry_s:
                if req.tries >= cfg.interval_max_tries:
                    log.warning("no answer to SET_MESSAGE_INTERVAL for message %d: giving up", req.msg_id)
                    self.intervals_failed.append(req.msg_id)
                    self._intervals.popleft()
                    return
                req.tries += 1
                req.last_sent_s = now
                self.send(M.MAVLink_command_long_message(cfg.target_sysid, cfg.target_compid, M.MAV_CMD_SET_MESSAGE_INTERVAL,
                                                         req.tries - 1, float(req.msg_id), float(req.interval_us), 0, 0, 0, 0, 0),
                          housekeeping=True)

    def send_odometry(self, est: PoseEstimate, time_usec: int) -> None:
        self.send(odometry_message(est, time_usec))

    def send_obstacles(self, obs: ObstacleOutput, time_usec: int) -> None:
        self.send(obstacle_message(obs, time_usec))

    def close(self) -> None:
        self._closed = True
        try:
            self.sock.close()
        except OSError:
            pass


class MavlinkReceiver(threading.Thread):
    """Receives on a :class:`MavlinkLink` and hands ``(msg, t_recv_ns)`` to ``deliver`` (e.g. a
    queue's ``put``), so the main loop can wait on one inbox for MAVLink and Zenoh alike."""

    def __init__(self, link: MavlinkLink, deliver: Callable[[tuple], None]):
        super().__init__(name="mavlink-rx", daemon=True)
        self.link = link
        self.deliver = deliver
        self._halt = threading.Event()

    def run(self) -> None:
        while not self._halt.is_set():
            if not self.link.wait_readable(0.1):
                continue
            for item in self.link.recv():
                self.deliver(("mavlink", item))

    def stop(self) -> None:
        self._halt.set()
