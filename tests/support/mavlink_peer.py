"""Test-side MAVLink peers (pymavlink over real UDP sockets) and a bench that steps the server.

The bench runs the server in the test's own thread: ``step(seconds)`` advances simulated time in
fixed steps, calls ``server.service`` and drains every peer after each step, so a test reads
exactly what was sent up to that simulated time.

:class:`AutopilotPeer` plays the autopilot's side of the companion's onboard link in wall time
(a test peer, not a mock of our code): from its own thread it answers TIMESYNC in its own clock,
acknowledges COMMAND_LONG and records what the companion sends; :func:`companion_running` runs a
``CompanionNode`` in a thread for the body of a ``with`` block.
"""

from __future__ import annotations

import contextlib
import os
import socket
import threading
import time
from collections.abc import Collection, Iterator

os.environ.setdefault("MAVLINK20", "1")

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import common as M  # noqa: E402

from autopilot_sim.mavlink.links import LinkConfig  # noqa: E402
from autopilot_sim.mavlink.server import MavlinkServer, MavlinkServerConfig  # noqa: E402
from tests.support.fake_autopilot import FakeAutopilot  # noqa: E402


class MavPeer:
    """A UDP MAVLink endpoint (a ground station or the companion) with its own sysid/compid."""

    def __init__(self, sysid: int = 255, compid: int = 190, key: bytes | None = None, link_id: int = 1) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 21)
        self.sock.bind(("127.0.0.1", 0))
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]
        self.enc = M.MAVLink(None, srcSystem=sysid, srcComponent=compid)
        if key is not None:
            self.enc.signing.secret_key = key
            self.enc.signing.link_id = link_id
            self.enc.signing.sign_outgoing = True
            import time

            self.enc.signing.timestamp = int((time.time() - 1420070400) * 100000)
        self.dec = M.MAVLink(None)
        self.dec.robust_parsing = True
        self.msgs: list = []
        self.raw: list[bytes] = []
        self.dest: tuple[str, int] | None = None

    def pack(self, msg) -> bytes:
        buf = msg.pack(self.enc)
        self.enc.seq = (self.enc.seq + 1) & 0xFF
        return buf

    def send(self, msg, dest=None) -> bytes:
        buf = self.pack(msg)
        self.sock.sendto(buf, dest or self.dest)
        return buf

    def send_raw(self, data: bytes, dest=None) -> None:
        self.sock.sendto(data, dest or self.dest)

    def drain(self) -> None:
        while True:
            try:
                data, _ = self.sock.recvfrom(65536)
            except BlockingIOError:
                return
            self.raw.append(data)
            for m in self.dec.parse_buffer(data) or []:
                if m.get_type() != "BAD_DATA":
                    self.msgs.append(m)

    def of(self, mtype: str) -> list:
        return [m for m in self.msgs if m.get_type() == mtype]

    def clear(self) -> None:
        self.msgs.clear()
        self.raw.clear()

    def close(self) -> None:
        self.sock.close()


class Bench:
    """A server on free ports with a fake autopilot, a GCS peer, an API peer and a companion."""

    def __init__(self, dt_s: float = 0.005, gcs_kw: dict | None = None, extra_links: list[LinkConfig] | None = None,
                 gcs_key: bytes | None = None, **server_kw) -> None:
        self.gcs = MavPeer(255, 190, key=gcs_key)
        self.api_peer = MavPeer(245, 190)
        self.companion = MavPeer(1, 191)
        links = [
            LinkConfig(name="gcs", role="gcs", local_port=0, remote_port=self.gcs.port, **(gcs_kw or {})),
            LinkConfig(name="api", role="api", local_port=0, remote_port=self.api_peer.port),
            LinkConfig(name="onboard", role="onboard", local_port=0, remote_host="", remote_port=0),
        ] + (extra_links or [])
        self.api = FakeAutopilot()
        self.server = MavlinkServer(self.api, MavlinkServerConfig(links=links, **server_kw)).open()
        self.gcs.dest = self.server.link("gcs").local_address
        self.api_peer.dest = self.server.link("api").local_address
        self.companion.dest = self.server.link("onboard").local_address
        self.peers = [self.gcs, self.api_peer, self.companion]
        self.t_s = 0.0
        self.dt_s = dt_s

    def step(self, seconds: float = 0.0) -> None:
        """Advance at least one step, then until ``seconds`` of simulated time have passed."""
        n = max(1, int(round(seconds / self.dt_s)))
        for _ in range(n):
            self.t_s += self.dt_s
            self.server.service(self.t_s)
            for p in self.peers:
                p.drain()

    def until(self, predicate, timeout_s: float = 10.0) -> bool:
        """Step until ``predicate()`` holds (True) or ``timeout_s`` of simulated time passed (False)."""
        t_end = self.t_s + timeout_s
        while self.t_s < t_end:
            self.step()
            if predicate():
                return True
        return False

    def connect_companion(self) -> None:
        self.companion.send(M.MAVLink_heartbeat_message(M.MAV_TYPE_ONBOARD_CONTROLLER, M.MAV_AUTOPILOT_INVALID, 0, 0, 4, 3))
        self.step()

    def close(self) -> None:
        self.server.close()
        for p in self.peers:
            p.close()


class AutopilotPeer:
    """The autopilot's end of the companion's onboard link: a pymavlink ``udpin`` connection on a
    free port (``port``), sysid/compid ``source``, whose clock runs ``offset_s`` ahead of
    ``time.monotonic()`` (``now_s``).

    Without :meth:`answering` it is a plain connection (``conn``) the test reads itself. Inside
    ``with peer.answering(...)`` a thread receives everything: it answers a TIMESYNC request
    (``tc1 == 0``) at once, stamped in the peer's clock (``timesync_answered`` counts them); records
    HEARTBEATs (``heartbeats``); acknowledges a COMMAND_LONG (ACCEPTED) whose command is in
    ``ack_commands`` (None: every command), recording SET_MESSAGE_INTERVAL requests in
    ``intervals`` (message id -> interval, us); and keeps every message of the ``collect`` types
    with the peer's time of reception (:meth:`received`, :meth:`received_at`).
    """

    def __init__(self, offset_s: float = 0.0, source: tuple[int, int] = (1, 1)) -> None:
        self.offset_s = offset_s
        self.conn = mavutil.mavlink_connection("udpin:127.0.0.1:0", source_system=source[0],
                                               source_component=source[1], dialect="common")
        self.port: int = self.conn.port.getsockname()[1]
        self.heartbeats: list = []
        self.timesync_answered = 0
        self.intervals: dict[int, float] = {}
        self._got: dict[str, list[tuple[float, object]]] = {}
        self._send_lock = threading.Lock()

    @property
    def url(self) -> str:
        """Where the companion sends to (``mavlink.url``)."""
        return f"udpout:127.0.0.1:{self.port}"

    def now_s(self) -> float:
        """The peer's clock (s): ours plus ``offset_s``."""
        return time.monotonic() + self.offset_s

    def send(self, msg) -> None:
        """Send ``msg`` to the companion (safe from any thread)."""
        with self._send_lock:
            self.conn.mav.send(msg)

    def received_at(self, mtype: str) -> list[tuple[float, object]]:
        """(peer time of reception s, message) of every collected ``mtype`` message: the live list,
        which grows while :meth:`answering` runs (empty for a type not collected)."""
        return self._got.get(mtype, [])

    def received(self, mtype: str) -> list:
        """Every collected ``mtype`` message so far."""
        return [m for _, m in self.received_at(mtype)]

    @contextlib.contextmanager
    def answering(self, collect: Collection[str] = (), ack_commands: Collection[int] | None = None) -> Iterator["AutopilotPeer"]:
        """Answer and record from a receiving thread for the body of the block (see the class)."""
        for mtype in collect:
            self._got.setdefault(mtype, [])
        done = threading.Event()
        rx = threading.Thread(target=self._receive, args=(done, ack_commands), daemon=True)
        rx.start()
        try:
            yield self
        finally:
            done.set()
            rx.join(timeout=2.0)

    def _receive(self, done: threading.Event, ack_commands: Collection[int] | None) -> None:
        # the autopilot side answers at once, from its own thread (a prompt, symmetric TIMESYNC)
        while not done.is_set():
            m = self.conn.recv_match(blocking=True, timeout=0.05)
            if m is None:
                continue
            typ = m.get_type()
            if typ == "TIMESYNC" and m.tc1 == 0:
                self.send(M.MAVLink_timesync_message(int(self.now_s() * 1e9), m.ts1))
                self.timesync_answered += 1
            elif typ == "HEARTBEAT":
                self.heartbeats.append(m)
            elif typ == "COMMAND_LONG" and (ack_commands is None or m.command in ack_commands):
                if m.command == M.MAV_CMD_SET_MESSAGE_INTERVAL:
                    self.intervals[int(m.param1)] = m.param2
                self.send(M.MAVLink_command_ack_message(m.command, M.MAV_RESULT_ACCEPTED))
            if typ in self._got:
                self._got[typ].append((self.now_s(), m))

    def close(self) -> None:
        self.conn.close()

    def __enter__(self) -> "AutopilotPeer":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


@contextlib.contextmanager
def companion_running(node, run_s: float, join_s: float = 10.0) -> Iterator[threading.Thread]:
    """``node.run(run_s)`` (a ``CompanionNode``) in a daemon thread for the body of the block;
    then stop it, wait up to ``join_s`` for the thread and close the node."""
    worker = threading.Thread(target=node.run, args=(run_s,), daemon=True)
    worker.start()
    try:
        yield worker
    finally:
        node.stop()
        worker.join(timeout=join_s)
        node.close()
