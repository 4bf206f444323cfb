"""Child processes of ``floorhop fly`` (adapter): each piece (simulator, companion) runs as its own
OS process, as on the vehicle, with its output in a log file; stopping is SIGINT, then SIGTERM,
then SIGKILL, so every process gets the chance to close its recordings. :class:`SimWatch` follows
the simulator's recordings during a flight (collisions, true position) so a crashed or flown-away
run is stopped instead of waiting for its timeout."""

from __future__ import annotations

import logging
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from floorhop.jsonl_file import JsonlTail

log = logging.getLogger(__name__)

CRASH_GRACE_S = 15.0  # wall seconds a vehicle may stay armed after a collision before the flight is abandoned
OUTSIDE_MARGIN_M = 2.0  # beyond the building's bounds by this much: flown away, the flight is abandoned


class Child:
    """``python -m floorhop <args>`` in its own process group, output to ``log_path``."""

    def __init__(self, name: str, args: list[str], log_path: Path, env: dict | None = None):
        self.name = name
        self.args = args
        self.log_path = log_path
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(log_path, "w", buffering=1)
        full_env = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1")
        full_env.setdefault("OPENBLAS_NUM_THREADS", "1")
        if env:
            full_env.update(env)
        self.proc = subprocess.Popen([sys.executable, "-m", "floorhop", *args], stdout=self._log,
                                     stderr=subprocess.STDOUT, env=full_env, start_new_session=True,
                                     preexec_fn=_default_sigint)
        log.info("started %s (pid %d): floorhop %s", name, self.proc.pid, " ".join(args))

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill_hard(self) -> None:
        """SIGKILL at once (a failure-injection test: the process dies without cleaning up)."""
        if self.alive():
            os.killpg(self.proc.pid, signal.SIGKILL)
            self.proc.wait()
        self._log.close()

    def stop(self, grace_s: float = 30.0) -> int:
        """SIGINT, then SIGTERM, then SIGKILL; returns the exit code. The grace is long: on a loaded
        2-core machine closing the Zenoh session and the recordings can take a while."""
        for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            if not self.alive():
                break
            try:
                os.killpg(self.proc.pid, sig)
            except ProcessLookupError:
                break
            try:
                self.proc.wait(wait_s)
            except subprocess.TimeoutExpired:
                log.warning("%s did not stop on %s", self.name, signal.Signals(sig).name)
        self._log.close()
        return self.proc.returncode if self.proc.returncode is not None else -9

    def tail(self, lines: int = 20) -> str:
        try:
            return "\n".join(self.log_path.read_text().splitlines()[-lines:])
        except OSError:
            return ""


def _default_sigint() -> None:
    """In the child before exec: SIGINT back to its default, so Python installs its handler and
    ``stop`` ends the child cleanly. A shell starts background jobs with SIGINT ignored, and an
    ignored SIGINT is inherited: a ``floorhop fly`` run from ``cmd &`` could not stop its children."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def wait_until(pred, timeout_s: float, poll_s: float = 0.1) -> bool:
    """Poll ``pred()`` until true or ``timeout_s`` of wall time passed."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if pred():
            return True
        time.sleep(poll_s)
    return bool(pred())


class SimWatch:
    """The simulator's recordings (``floorhop sim --out DIR``) as a safety pilot sees them while a
    flight runs: new collision events (``events.jsonl``) and the latest true position
    (``truth.csv``), both read incrementally and tolerant of a half-written last line. For the
    flight's supervision only (stop a crashed or flown-away run), never for flying."""

    def __init__(self, sim_dir: Path):
        self.dir = Path(sim_dir)
        self._events = JsonlTail(self.dir / "events.jsonl")

    def new_events(self) -> list[dict]:
        """Events appended since the last call (complete lines only)."""
        return self._events.read_new()

    def last_truth(self) -> tuple[float, tuple[float, float, float]] | None:
        """(t_s, (north, east, down) m) of the last complete line of ``truth.csv``, or None."""
        p = self.dir / "truth.csv"
        try:
            with open(p, "rb") as f:
                f.seek(0, os.SEEK_END)
                size = f.tell()
                f.seek(max(0, size - 600))
                tail = f.read().decode("ascii", "replace")
        except OSError:
            return None
        for line in reversed(tail.split("\n")[:-1]):  # the piece after the last newline is unfinished
            v = line.split(",")
            try:
                return float(v[0]), (float(v[1]), float(v[2]), float(v[3]))
            except (ValueError, IndexError):
                continue
        return None


class FlightSupervisor:
    """What a safety pilot watches (a :class:`SimWatch`, never used for flying): a collision after
    which the vehicle stays armed for CRASH_GRACE_S without reaching another mission item (a brush
    against a wall that the mission flies on from is not a crash), a vehicle that left the
    building's bounds by OUTSIDE_MARGIN_M, and the wall-clock timeout; :meth:`abandon_reason` says
    which ('' while none). Collisions are added to ``result["events"]`` as they are seen."""

    def __init__(self, watch, building, result: dict, t_start: float):
        self.watch, self.result, self.t_start = watch, result, t_start
        lo, hi = building.bounds()
        self.lo, self.hi = lo - OUTSIDE_MARGIN_M, hi + OUTSIDE_MARGIN_M
        self.first_collision_wall: float | None = None
        self.first_collision: dict | None = None
        self._progress = 0
        self._next_truth = 0.0

    def abandon_reason(self, armed: bool, timeout_s: float, progress: int = 0) -> str:
        """``progress``: a count that grows as the mission goes on (items reached so far)."""
        now = time.monotonic()
        if progress != self._progress:
            self._progress = progress
            if self.first_collision is not None:
                self.first_collision_wall = now  # flying on: the grace starts again
        for ev in self.watch.new_events():
            if ev.get("event") == "collision":
                self.result["events"].append({"t_wall_s": now - self.t_start, "t_sim_s": ev.get("t_s"), "event": "collision",
                                              "kind": ev.get("kind"), "detail": ev.get("detail")})
                if self.first_collision is None:
                    self.first_collision, self.first_collision_wall = ev, now
        if now - self.t_start > timeout_s:
            return f"the flight did not finish within {timeout_s:.0f} s of wall time"
        c = self.first_collision
        if c is not None and armed and now - self.first_collision_wall > CRASH_GRACE_S:
            return (f"collision ({c.get('kind', '?')}) at t={float(c.get('t_s', math.nan)):.2f} s, then still armed "
                    f"for {CRASH_GRACE_S:g} s without reaching a mission item")
        if now >= self._next_truth:
            self._next_truth = now + 1.0
            tr = self.watch.last_truth()
            if tr is not None:
                t, (n, e, d) = tr
                p = (n, e, -d)  # bounds are north, east, elevation
                if any(not (lo <= x <= hi) for x, lo, hi in zip(p, self.lo, self.hi)):
                    return (f"the vehicle left the building at t={t:.2f} s (truth {n:.1f}, {e:.1f}, {d:.1f} m NED): "
                            f"a fly-away")
        return ""
