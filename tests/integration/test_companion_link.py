"""The companion's MAVLink link over real UDP sockets. A pymavlink peer plays the autopilot's side
of the onboard link (a test peer, not a mock of our code): its clock is ours plus a known offset;
it streams ATTITUDE and HIGHRES_IMU stamped in its clock, answers TIMESYNC and
SET_MESSAGE_INTERVAL, and receives our HEARTBEAT, ODOMETRY and OBSTACLE_DISTANCE. Laser scans of
the simulated lab enter the companion as Zenoh payloads would (CDR LaserScan), stamped with the
companion's clock (``laser_stamp_clock=companion``, a driver on the companion computer), so the
ODOMETRY ``time_usec`` can only be right if TIMESYNC maps our clock into the peer's. Malformed
datagrams are thrown at the companion along the way: they must be counted and dropped.
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import time

import numpy as np
import pytest

os.environ.setdefault("MAVLINK20", "1")

from pymavlink.dialects.v20 import common as M  # noqa: E402

from autopilot_sim.sensors.config import LaserConfig  # noqa: E402
from autopilot_sim.sensors.laser import Laser  # noqa: E402
from autopilot_sim.world.building_file import load_building  # noqa: E402
from autopilot_sim.world.raycast import Raycaster  # noqa: E402
from companion.app import CompanionNode  # noqa: E402
from companion.config import CompanionConfig  # noqa: E402
from floorhop.geometry import euler_to_rot, quat_to_euler  # noqa: E402
from floorhop.msgs import encode_laser_scan  # noqa: E402
from tests.support.mavlink_peer import AutopilotPeer, companion_running  # noqa: E402

OFFSET_S = 4321.125  # the peer's clock runs this far ahead of ours
YAW0 = 0.3
RUN_S = 3.0


def malformed_datagrams(good_frame: bytes) -> list[bytes]:
    bad_crc = bytearray(good_frame)
    bad_crc[-1] ^= 0x5A
    unknown_id = bytes([0xFD, 0, 0, 0, 7, 1, 1, 0xFF, 0xFF, 0x00, 0x12, 0x34])  # msgid 65535: not in the dialect
    return [b"\x00\x01garbage, not MAVLink at all", bytes(bad_crc), good_frame[: len(good_frame) // 2], unknown_id]


@pytest.fixture()
def peer():
    with AutopilotPeer(OFFSET_S) as p:
        yield p


def test_companion_link_end_to_end(peer, tmp_path):
    cfg = CompanionConfig()
    cfg.mavlink.url = peer.url
    cfg.mavlink.laser_stamp_clock = "companion"
    cfg.mavlink.timesync_hz = 20.0
    cfg.pipeline.odometry_min_rate_hz = 0.0  # every ODOMETRY is a scan's pose (no extrapolation)
    node = CompanionNode(cfg, out=tmp_path, use_zenoh=False)

    laser = Laser(LaserConfig(), Raycaster(load_building("lab")), np.random.default_rng(0))
    R = euler_to_rot(0.01, -0.01, YAW0)

    def pose_at(t):
        return np.tile([4.0, 3.0, -1.0], (len(t), 1)), np.tile(R, (len(t), 1, 1))

    mid_beam_s = 540 * laser.time_increment_s
    expected_us: list[float] = []  # ODOMETRY stamps expected in the peer's clock (scan pose time)
    send = peer.send
    garbage_sent = False
    odom_before_garbage = 0
    with (peer.answering(collect=["ODOMETRY", "OBSTACLE_DISTANCE"], ack_commands=[M.MAV_CMD_SET_MESSAGE_INTERVAL]),
          companion_running(node, RUN_S + 2.0)):
        odom_rx = peer.received_at("ODOMETRY")
        t_start = time.monotonic()
        next_stream = next_scan = t_start
        while time.monotonic() - t_start < RUN_S:
            now = time.monotonic()
            if now >= next_stream and peer.heartbeats:  # the peer can write once it has heard us
                next_stream += 0.01
                tp = peer.now_s()
                send(M.MAVLink_attitude_message(int(tp * 1e3) & 0xFFFFFFFF, 0.01, -0.01, YAW0, 0.0, 0.0, 0.0))
                send(M.MAVLink_highres_imu_message(int(tp * 1e6), 0.0, 0.0, -9.80665, 0.0, 0.0, 0.0,
                                                   math.nan, math.nan, math.nan, math.nan, math.nan, math.nan,
                                                   math.nan, 0x3F, 0))
            if now >= next_scan and node.link.timesync.samples >= 5:
                next_scan += 0.025
                scan = laser.scan(0.0, pose_at)
                scan.stamp_s = time.monotonic() - laser.beam_times_s(0.0)[-1]  # sweep just ended, our clock
                expected_us.append((scan.stamp_s + OFFSET_S + mid_beam_s) * 1e6)
                node.deliver(("laser", encode_laser_scan(scan)))
            if not garbage_sent and len(odom_rx) >= 20:
                odom_before_garbage = len(odom_rx)
                good = M.MAVLink_heartbeat_message(2, 12, 0, 0, 4, 3).pack(M.MAVLink(None, 1, 1))
                raw = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                for d in malformed_datagrams(good):
                    raw.sendto(d, ("127.0.0.1", node.link.local_port))
                raw.close()
                garbage_sent = True
            time.sleep(0.002)

    # HEARTBEAT: an onboard computer, compid 191, MAVLink 2
    assert peer.heartbeats, "no HEARTBEAT from the companion"
    hb = peer.heartbeats[0]
    assert hb.type == M.MAV_TYPE_ONBOARD_CONTROLLER and hb.autopilot == M.MAV_AUTOPILOT_INVALID
    assert hb.get_srcSystem() == 1 and hb.get_srcComponent() == M.MAV_COMP_ID_ONBOARD_COMPUTER
    # the stream rates it asked for with MAV_CMD_SET_MESSAGE_INTERVAL
    assert peer.intervals.get(M.MAVLINK_MSG_ID_ATTITUDE) == pytest.approx(1e4)
    assert peer.intervals.get(M.MAVLINK_MSG_ID_HIGHRES_IMU) == pytest.approx(1e4)
    assert M.MAVLINK_MSG_ID_SCALED_PRESSURE in peer.intervals
    assert peer.timesync_answered >= 10
    # ODOMETRY: stamped in the PEER's clock, within a few ms of the scan's pose time
    odom = peer.received("ODOMETRY")
    assert len(odom) >= 40
    exp = np.array(expected_us)
    for m in odom:
        assert np.min(np.abs(exp - m.time_usec)) < 3000, "ODOMETRY time_usec not mapped into the autopilot clock"
    rate = (len(odom) - 1) / ((odom[-1].time_usec - odom[0].time_usec) * 1e-6)
    assert rate > 30.0
    m = odom[-1]
    assert m.frame_id == M.MAV_FRAME_LOCAL_NED and m.child_frame_id == M.MAV_FRAME_BODY_FRD
    assert m.estimator_type == M.MAV_ESTIMATOR_TYPE_VISION and 0 < m.quality <= 100
    assert abs(m.x) < 0.01 and abs(m.y) < 0.01  # hovering where it started
    assert quat_to_euler(np.array(m.q))[2] == pytest.approx(YAW0, abs=math.radians(0.5))
    cov = np.array(m.pose_covariance)
    assert len(cov) == 21 and np.all(np.isfinite(cov)) and np.all(cov[[0, 6, 11, 15, 18, 20]] > 0)
    # OBSTACLE_DISTANCE: 72 sectors of 5 deg, body frame, cm
    obst = peer.received("OBSTACLE_DISTANCE")
    assert len(obst) >= 10
    o = obst[-1]
    assert len(o.distances) == 72 and o.increment == 5 and o.frame == M.MAV_FRAME_BODY_FRD
    assert o.distances[36] == 65535 and 100 < o.distances[0] < 500
    # malformed datagrams were counted and dropped, and the link kept working
    c = node.link.counters
    assert garbage_sent and c.malformed >= 3 and c.unknown_id >= 1
    assert len(odom) > odom_before_garbage + 10
    # the recording is on disk, line by line
    lines = (tmp_path / "odometry.csv").read_text().splitlines()
    assert lines[0].startswith("t_s,") and len(lines) >= len(odom)
    assert (tmp_path / "companion_config.yaml").exists()


def _free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_lockstep_acks_quote_the_last_mavlink_frame(peer):
    """Lockstep as the simulator runs it: a laser frame on Zenoh, then wait for the companion's
    ``lockstep/ack``; the ack must quote the sequence number of the last MAVLink frame the
    companion sent (its ODOMETRY burst), and ``companion/odometry`` carries the same pose."""
    from floorhop.bus import open_bus, simulator_bus_config
    from floorhop.msgs import LASER_SCAN, decode_json, decode_odometry

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    bus = open_bus(simulator_bus_config(endpoint, vehicle="locktest"))
    laser_pub = bus.publisher("sensor/laser", LASER_SCAN)
    acks = bus.queue_subscriber("lockstep/ack")
    odo = bus.queue_subscriber("companion/odometry")
    cfg = CompanionConfig()
    cfg.mavlink.url = peer.url
    cfg.zenoh.connect = [endpoint]
    cfg.zenoh.vehicle = "locktest"
    cfg.lockstep.enabled = True
    node = CompanionNode(cfg, use_zenoh=True)
    conn = peer.conn
    laser = Laser(LaserConfig(), Raycaster(load_building("lab")), np.random.default_rng(1))
    R = euler_to_rot(0.0, 0.0, YAW0)

    def pose_at(t):
        return np.tile([4.0, 3.0, -1.0], (len(t), 1)), np.tile(R, (len(t), 1, 1))

    last_seq = None
    checked = 0
    t_att = 0.0
    with contextlib.closing(bus), companion_running(node, 60.0):
        assert laser_pub.wait_for_subscribers(20.0), "the companion did not subscribe to sensor/laser"
        for k in range(30):
            t0 = 1.0 + 0.025 * k  # simulated time of the frame
            # the autopilot's streams up to the end of the sweep (once it knows where we are)
            if conn.mav.seq or conn.recv_match(blocking=False) is not None or last_seq is not None:
                while t_att <= t0 + 0.02:
                    conn.mav.send(M.MAVLink_attitude_message(int(round(t_att * 1e3)), 0.0, 0.0, YAW0, 0.0, 0.0, 0.0))
                    conn.mav.send(M.MAVLink_highres_imu_message(int(round(t_att * 1e6)), 0.0, 0.0, -9.80665, 0.0, 0.0, 0.0,
                                                                0, 0, 0, 0, 0, 0, 0, 0x3F, 0))
                    t_att += 0.01
            scan = laser.scan(t0, pose_at)
            laser_pub.put(encode_laser_scan(scan))
            deadline = time.monotonic() + 10.0
            ack = None
            while ack is None and time.monotonic() < deadline:
                s = acks.get(timeout=0.1)
                if s is not None:
                    a = decode_json(s.payload)
                    if a["stamp_s"] >= t0 - 1e-9:
                        ack = a
            assert ack is not None, f"no lockstep ack for frame {t0}"
            assert ack["peer"] == "companion" and ack["leave"] is False
            assert ack["stamp_s"] == pytest.approx(t0, abs=1e-9)
            # what the companion sent before acknowledging: the last one must be the quoted one
            odometry_seen = False
            deadline = time.monotonic() + 1.0
            while time.monotonic() < deadline and last_seq != ack["mavlink_seq"]:
                m = conn.recv_match(blocking=True, timeout=0.05)
                if m is None:
                    continue
                if m.get_srcComponent() == M.MAV_COMP_ID_ONBOARD_COMPUTER:
                    last_seq = m.get_seq()
                    odometry_seen |= m.get_type() == "ODOMETRY" and m.time_usec == int(round((t0 + 540 * laser.time_increment_s) * 1e6))
            assert ack["mavlink_seq"] == last_seq and ack["mavlink_id"] == [1, M.MAV_COMP_ID_ONBOARD_COMPUTER]
            if k >= 3:  # once attitude flows, every frame has its ODOMETRY before the ack
                assert odometry_seen, f"frame {t0}: no ODOMETRY before the ack"
                checked += 1
        assert checked >= 25
        od = [decode_odometry(s.payload) for s in odo.drain()]
        assert od and od[-1].frame_id == "map_ned" and od[-1].child_frame_id == "base_link_frd"
        assert abs(od[-1].position[0]) < 0.01 and abs(od[-1].position[1]) < 0.01
