"""Flights on the companion's pose alone (no mocap), end to end, for the SITL tests and the benchmark.

Processes, as a user would start them (each its own OS process, stopped with SIGINT):

- ``python -m floorhop sim --world W --lockstep --speed 1 --port-offset N --zenoh tcp/127.0.0.1:(7447+N)
  --out DIR/sim`` (camera off unless asked for: it feeds loop closure and the visual velocity, so
  these flights test the laser and inertial estimate alone);
- ``python -m floorhop companion --mavlink udpout:127.0.0.1:(14580+N) --zenoh ... --lockstep --out DIR/companion``
  (not started for a ``mocap`` baseline, where the simulator feeds truth + sub-mm noise instead);
- MAVSDK 4.x in this process as the ground station on ``udpin://127.0.0.1:(14540+N)``: parameters
  (EKF2_HGT_REF = vision, EKF2_EV_CTRL = all vision aiding) through the param plugin, arm, take-off,
  offboard position + velocity setpoints along smooth paths, timed in the autopilot's clock.

Frames. The companion's odometry frame (the autopilot's local frame) has its origin where the first
scan was taken and its yaw from the autopilot's magnetometer heading at that moment (indoors, with
declination and distortion, some degrees off north). The ground station knows where it put the
vehicle in the building (the scenario's start pose) and reads the vehicle's heading and local
position on the ground: :class:`LocalFrame` maps building-frame routes into local setpoints with
that. The evaluation never uses that map: it aligns the estimate with truth at the first odometry
pose (the moment the companion fixed its frame, the vehicle at rest), as trajectory evaluation
tools do with ``--align_origin``; the estimate's own later drift is what is measured.

Time. The simulator stamps laser frames in simulated time, which is the autopilot's clock; the
companion runs in that clock (``mavlink.laser_stamp_clock = autopilot``), so ``odometry.csv``
(pose time = middle of the horizontal sweep) and ``truth.csv`` (state after the physics step) share
one time base; truth (100 Hz) is interpolated at each estimate's time. ATTITUDE's ``time_boot_ms``
read through MAVSDK gives the same clock to the ground station, which times its paths and marks
the phases of a flight with it. Truth is read only to evaluate.
"""

from __future__ import annotations

import json
import math
import os
import random
import signal
import subprocess
import sys
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from floorhop.jsonl_file import read_jsonl as _read_jsonl

REPO = Path(__file__).resolve().parents[2]

# Shen, Michael, Kumar, ICRA 2011, Sect. IV-B
PAPER_TRAJ_SIGMA_CM = (2.47, 3.23, 0.70)  # estimate vs Vicon while following a trajectory (x, y, z)
PAPER_TRAJ_SIGMA_YAW_DEG = 0.55
PAPER_HOVER_ONBOARD_CM = (8.49, 9.11, 5.54)  # hover on the onboard estimate, true position spread
PAPER_HOVER_VICON_CM = (4.16, 4.16, 4.54)  # hover on Vicon
TARGET_TRAJ_SIGMA_CM = (1.5, 1.5, 0.5)  # issue 4
TARGET_TRAJ_SIGMA_YAW_DEG = 0.3
TARGET_CPU_SHARE = 0.15

MPC_MAIN_OFFBOARD = 6


# ----------------------------------------------------------------------------------- processes
def free_port_offset() -> int:
    """A ``--port-offset`` whose flight ports (``mission.fly.busy_ports``: MAVLink UDP and Zenoh TCP
    7447 + offset) are free now (multiples of 50 from a random start, as ``tests/sitl/conftest.py``,
    offset by 25 so the two rarely collide)."""
    from mission.fly import busy_ports

    rng = random.Random(os.getpid() ^ time.monotonic_ns())
    for _ in range(300):
        off = 50 * rng.randrange(4, 600) + 25
        if not busy_ports(off):
            return off
    raise RuntimeError("no free port offset found")


class Child:
    """``python -m floorhop <args>`` in its own session with its output in ``log_path``."""

    def __init__(self, name: str, args: list[str], log_path: Path):
        self.name = name
        self.args = args
        self.log_path = log_path
        log_path.parent.mkdir(parents=True, exist_ok=True)
        self._log = open(log_path, "w", buffering=1)
        env = dict(os.environ, MAVLINK20="1", PYTHONUNBUFFERED="1",
                   PYTHONPATH=str(REPO) + os.pathsep + os.environ.get("PYTHONPATH", ""))
        env.setdefault("OPENBLAS_NUM_THREADS", "1")
        self.proc = subprocess.Popen([sys.executable, "-m", "floorhop", *args], cwd=REPO, stdout=self._log,
                                     stderr=subprocess.STDOUT, env=env, start_new_session=True)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def cpu_s(self) -> float:
        """User + system CPU seconds of the process so far (Linux /proc; NaN when unreadable)."""
        try:
            fields = Path(f"/proc/{self.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
            return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
        except (OSError, IndexError, ValueError):
            return math.nan

    def stop(self, grace_s: float = 15.0) -> int:
        """SIGINT (the process closes its recordings), then SIGTERM, then SIGKILL, to this child only."""
        for sig, wait_s in ((signal.SIGINT, grace_s), (signal.SIGTERM, 5.0), (signal.SIGKILL, 5.0)):
            if self.proc.poll() is not None:
                break
            try:
                self.proc.send_signal(sig)
                self.proc.wait(wait_s)
            except subprocess.TimeoutExpired:
                continue
            except ProcessLookupError:
                break
        if not self._log.closed:
            self._log.close()
        return self.proc.returncode if self.proc.returncode is not None else -9

    def tail(self, lines: int = 25) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


# ----------------------------------------------------------------------------------- frames and paths
@dataclass(frozen=True)
class LocalFrame:
    """The autopilot's local frame in the building: ``p_building = origin + R(dpsi) (p_local - local0)``
    in the horizontal plane, the vertical shared (both measured from the ground-floor surface)."""

    origin_ne_m: tuple[float, float]
    local0_ne_m: tuple[float, float]
    dpsi_rad: float

    def _r(self, a: float) -> np.ndarray:
        c, s = math.cos(a), math.sin(a)
        return np.array([[c, -s], [s, c]])

    def to_local(self, p_building_ned, v_building_ned=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(p_building_ned, float)
        v = np.asarray(v_building_ned, float)
        rt = self._r(-self.dpsi_rad)
        ne = rt @ (p[:2] - np.asarray(self.origin_ne_m)) + np.asarray(self.local0_ne_m)
        vne = rt @ v[:2]
        return np.array([ne[0], ne[1], p[2]]), np.array([vne[0], vne[1], v[2]])

    def yaw_to_local_deg(self, yaw_building_deg: float) -> float:
        return yaw_building_deg - math.degrees(self.dpsi_rad)


Path3 = Callable[[float], tuple[np.ndarray, np.ndarray]]  # tau (s) -> (position, velocity), NED m, m/s


def polyline_path(points_ned, speed_m_s: float, accel_m_s2: float = 0.5,
                  corner_radius_m: float = 0.0, samples_per_m: int = 200) -> tuple[Path3, float]:
    """A path through ``points_ned`` (K, 3) at ``speed_m_s`` with a trapezoidal speed profile
    (``accel_m_s2`` at both ends, at rest at both ends) along its arc length; with
    ``corner_radius_m`` > 0 each interior corner is cut by a circular arc of that radius (in the
    corner's plane), so the velocity is continuous. Returns ``(path, duration_s)``."""
    P = np.asarray(points_ned, float)
    if P.ndim != 2 or P.shape[1] != 3 or len(P) < 2:
        raise ValueError("polyline_path: points must be (K >= 2, 3)")
    pts = [P[0]]
    for k in range(1, len(P) - 1):
        a, b, c = P[k - 1], P[k], P[k + 1]
        u, w = a - b, c - b
        lu, lw = np.linalg.norm(u), np.linalg.norm(w)
        cosang = float(np.clip(u @ w / max(lu * lw, 1e-12), -1, 1))
        half = 0.5 * math.acos(cosang)
        if corner_radius_m <= 0 or half > math.radians(89.0) or lu < 1e-9 or lw < 1e-9:
            pts.append(b)
            continue
        d = min(corner_radius_m / math.tan(half), 0.45 * lu, 0.45 * lw)
        r = d * math.tan(half)
        u, w = u / lu, w / lw
        p1, p2 = b + u * d, b + w * d
        centre = b + (u + w) / np.linalg.norm(u + w) * (r / math.sin(half))
        e1, e2 = p1 - centre, p2 - centre
        ang = math.acos(float(np.clip(e1 @ e2 / (r * r), -1, 1)))
        n = max(4, int(ang * r * samples_per_m))
        for s in np.linspace(0.0, 1.0, n):
            pts.append(centre + (math.sin((1 - s) * ang) * e1 + math.sin(s * ang) * e2) / math.sin(ang))
    pts.append(P[-1])
    dense = [pts[0]]
    for q in pts[1:]:
        seg = float(np.linalg.norm(q - dense[-1]))
        if seg < 1e-9:
            continue
        n = max(1, int(math.ceil(seg * samples_per_m)))
        dense.extend(np.linspace(dense[-1], q, n + 1)[1:])
    D = np.array(dense)
    s_arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(D, axis=0), axis=1))])
    L = float(s_arc[-1])
    v, a = speed_m_s, accel_m_s2
    t_acc = v / a
    if a * t_acc * t_acc > L:  # never reaches cruise speed: triangular profile
        t_acc = math.sqrt(L / a)
        v = a * t_acc
    d_acc = 0.5 * a * t_acc * t_acc
    t_cruise = (L - 2 * d_acc) / v
    T = 2 * t_acc + t_cruise

    def s_of(tau: float) -> tuple[float, float]:
        tau = min(max(tau, 0.0), T)
        if tau < t_acc:
            return 0.5 * a * tau * tau, a * tau
        if tau < t_acc + t_cruise:
            return d_acc + v * (tau - t_acc), v
        r = T - tau
        return L - 0.5 * a * r * r, a * r

    def path(tau: float) -> tuple[np.ndarray, np.ndarray]:
        s, sd = s_of(tau)
        i = int(np.clip(np.searchsorted(s_arc, s) - 1, 0, len(D) - 2))
        seg = s_arc[i + 1] - s_arc[i]
        f = (s - s_arc[i]) / seg if seg > 0 else 0.0
        p = D[i] + f * (D[i + 1] - D[i])
        tangent = (D[i + 1] - D[i]) / seg if seg > 0 else np.zeros(3)
        return p, tangent * sd

    return path, T


# ----------------------------------------------------------------------------------- the flight
@dataclass
class FlightConfig:
    world: str = "lab"
    start_ne_m: tuple[float, float] = (4.0, 3.0)
    start_yaw_deg: float = 0.0
    seed: int = 1
    mocap: bool = False  # baseline: truth + sub-mm noise as external vision, no companion
    sim_sets: tuple[str, ...] = ("output.camera=false",)
    companion_sets: tuple[str, ...] = ()
    max_sim_s: float = 1800.0  # the simulator stops by itself after this (a safety net)


@dataclass
class Marks:
    """Named instants (simulated seconds) of a flight."""

    t: dict[str, float] = field(default_factory=dict)

    def __getitem__(self, k: str) -> float:
        return self.t[k]

    def __setitem__(self, k: str, v: float) -> None:
        self.t[k] = float(v)


class FlightError(AssertionError):
    pass


class Flight:
    """One flight: the processes, MAVSDK, and the helpers a test needs (see the module docstring).

    Use as a context manager; :meth:`stop` (also on exit) stops MAVSDK, the companion and the
    simulator, in that order, so the recordings are complete when it returns."""

    def __init__(self, out: Path, cfg: FlightConfig, log: Callable[[str], None] | None = None):
        self.out = Path(out)
        self.cfg = cfg
        self.offset = free_port_offset()
        self.log = log or (lambda s: None)
        self.sim: Child | None = None
        self.companion: Child | None = None
        self.drone = None
        self.marks = Marks()
        self.cpu_marks: dict[str, tuple[float, float, float]] = {}
        self.frame: LocalFrame | None = None
        self._lock = threading.Lock()
        self._t_boot_ms: int | None = None
        self._heartbeat: tuple[int, bool] | None = None  # custom_mode, armed
        self._local_pos: list[tuple[float, float, float, float]] = []  # LOCAL_POSITION_NED (t_s, x, y, z)
        self._texts: list[str] = []
        self._stopped = False
        self._in_offboard = False

    # --- life cycle ---------------------------------------------------------------------------
    def __enter__(self) -> "Flight":
        try:
            self.start()
        except BaseException:
            self.stop()
            raise
        return self

    def __exit__(self, *exc) -> None:
        self.stop()

    @property
    def sim_out(self) -> Path:
        return self.out / "sim"

    @property
    def companion_out(self) -> Path:
        return self.out / "companion"

    def start(self, connect_timeout_s: float = 60.0) -> None:
        c, n = self.cfg, self.offset
        zenoh = f"tcp/127.0.0.1:{7447 + n}"
        sets = [f"start.north_m={c.start_ne_m[0]}", f"start.east_m={c.start_ne_m[1]}",
                f"start.yaw_deg={c.start_yaw_deg}", *c.sim_sets]
        args = ["sim", "--world", c.world, "--seed", str(c.seed), "--speed", "1", "--port-offset", str(n),
                "--out", str(self.sim_out), "--duration", str(c.max_sim_s), "--quiet"]
        if c.mocap:
            args += ["--mocap", "--no-zenoh"]
        else:
            args += ["--lockstep", "--lockstep-timeout", "10", "--zenoh", zenoh]  # generous: a busy machine stalls
        for s in sets:
            args += ["--set", s]
        self.sim = Child("sim", args, self.out / "sim.log")
        if not c.mocap:
            cargs = ["companion", "--mavlink", f"udpout:127.0.0.1:{14580 + n}", "--zenoh", zenoh, "--lockstep",
                     "--out", str(self.companion_out)]
            for s in c.companion_sets:
                cargs += ["--set", s]
            time.sleep(1.0)  # the simulator listens on the Zenoh endpoint the companion connects to
            self.companion = Child("companion", cargs, self.out / "companion.log")
        self._connect(connect_timeout_s)

    def _connect(self, timeout_s: float) -> None:
        from mavsdk import ComponentType, Configuration, Mavsdk, log_subscribe
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.mavlink_direct import MavlinkDirect
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.param import Param
        from mavsdk.plugins.telemetry import Telemetry

        _route_mavsdk_log()
        self.drone = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        self.drone.add_any_connection(f"udpin://127.0.0.1:{14540 + self.offset}")
        t_end = time.monotonic() + timeout_s
        system = None
        while system is None and time.monotonic() < t_end and self.sim.alive():
            system = self.drone.first_autopilot(2.0)
        if system is None:
            raise FlightError(f"MAVSDK saw no autopilot on port {14540 + self.offset}\n{self.diagnostics()}")
        self.system = system
        self.telemetry, self.action, self.param = Telemetry(system), Action(system), Param(system)
        self.offboard = Offboard(system)
        self.direct = MavlinkDirect(system)
        self.direct.subscribe_message("ATTITUDE", self._on_attitude)
        self.direct.subscribe_message("HEARTBEAT", self._on_heartbeat)
        self.direct.subscribe_message("LOCAL_POSITION_NED", self._on_local_position)
        self.telemetry.subscribe_status_text(lambda st, _u: self._texts.append(st.text))
        # the ground station's view of the autopilot's clock and estimate at 50 Hz (API link defaults: 20, 30)
        self.wait("ATTITUDE at 50 Hz", lambda: self.telemetry.set_rate_attitude_euler(50.0) is None or True, 20.0)
        self.wait("LOCAL_POSITION_NED at 50 Hz", lambda: self.telemetry.set_rate_position_velocity_ned(50.0) is None or True, 20.0)

    def stop(self) -> None:
        if self._stopped:
            return
        self._stopped = True
        self._in_offboard = False
        try:
            if self.drone is not None:
                drone, self.drone = self.drone, None
                drone.destroy()
        except Exception:  # noqa: BLE001 - MAVSDK may already be gone
            pass
        finally:  # even on KeyboardInterrupt: never leave the processes behind
            # the simulator first: the flight is over, so the world stops with it (a companion slow
            # to stop on a loaded machine must not leave the vehicle flying on without it)
            if self.sim is not None:
                self.sim.stop()
            if self.companion is not None:
                self.companion.stop()

    # --- MAVLink taps (MAVSDK threads) --------------------------------------------------------
    def _on_attitude(self, msg, _user) -> None:
        try:
            t = int(json.loads(msg.fields_json)["time_boot_ms"])
        except (ValueError, KeyError, TypeError):
            return
        with self._lock:
            self._t_boot_ms = t if self._t_boot_ms is None else max(self._t_boot_ms, t)

    def _on_local_position(self, msg, _user) -> None:
        try:
            f = json.loads(msg.fields_json)
            row = (f["time_boot_ms"] * 1e-3, float(f["x"]), float(f["y"]), float(f["z"]))
        except (ValueError, KeyError, TypeError):
            return
        with self._lock:
            self._local_pos.append(row)

    def _on_heartbeat(self, msg, _user) -> None:
        try:
            if msg.component_id != 1:
                return
            f = json.loads(msg.fields_json)
            self._heartbeat = (int(f["custom_mode"]), bool(int(f["base_mode"]) & 128))
        except (ValueError, KeyError, TypeError):
            return

    # --- time and waiting ---------------------------------------------------------------------
    def sim_time_s(self) -> float:
        """The autopilot's clock (simulated seconds) from the newest ATTITUDE; NaN before one."""
        with self._lock:
            return math.nan if self._t_boot_ms is None else self._t_boot_ms * 1e-3

    def _check_alive(self) -> None:
        for ch in (self.sim, self.companion):
            if ch is not None and not ch.alive():
                raise FlightError(f"{ch.name} exited with {ch.proc.returncode}\n{self.diagnostics()}")
        hb = self._heartbeat
        if self._in_offboard and hb is not None and (hb[0] >> 16) & 0xFF != MPC_MAIN_OFFBOARD:
            raise FlightError(f"the autopilot left OFFBOARD (custom_mode {hb[0]:#x}, armed {hb[1]}) at "
                              f"t={self.sim_time_s():.2f} s: a failsafe?\n{self.diagnostics()}")

    def wait(self, what: str, predicate: Callable[[], object], timeout_s: float, period_s: float = 0.05):
        """Poll ``predicate`` (wall clock; MAVSDK errors count as 'not yet') until truthy."""
        t_end = time.monotonic() + timeout_s
        err = None
        while True:
            try:
                v = predicate()
            except Exception as e:  # noqa: BLE001 - a plugin without data yet
                v, err = None, e
            if v:
                return v
            self._check_alive()
            if time.monotonic() > t_end:
                raise FlightError(f"timed out ({timeout_s:g} s wall) waiting for {what} (last error {err!r})\n"
                                  f"{self.diagnostics()}")
            time.sleep(period_s)

    def wait_sim(self, seconds: float, timeout_s: float | None = None, tick: Callable[[float], None] | None = None,
                 period_s: float = 0.02) -> float:
        """Let ``seconds`` of simulated time pass (calling ``tick(t_s)`` every ``period_s`` wall);
        returns the simulated time at the end."""
        t0 = self.wait("the autopilot's clock", lambda: not math.isnan(self.sim_time_s()), 60.0)
        t0 = self.sim_time_s()
        timeout = timeout_s if timeout_s is not None else 60.0 + 10.0 * seconds
        t_end = time.monotonic() + timeout
        while (t := self.sim_time_s()) < t0 + seconds:
            if tick is not None:
                tick(t)
            self._check_alive()
            if time.monotonic() > t_end:
                raise FlightError(f"simulated time stalled at {t:.2f} s (wanted {t0 + seconds:.2f} s)\n{self.diagnostics()}")
            time.sleep(period_s)
        return t

    def mode(self) -> tuple[int, bool] | None:
        return self._heartbeat

    def mark(self, name: str) -> float:
        """Record the simulated time and the CPU seconds used so far by the companion and the
        simulator processes under ``name``; returns the simulated time."""
        t = self.sim_time_s()
        self.marks[name] = t
        self.cpu_marks[name] = (t, self.companion.cpu_s() if self.companion is not None else math.nan,
                                self.sim.cpu_s() if self.sim is not None else math.nan)
        return t

    def process_cpu_share(self, a: str, b: str) -> dict[str, float]:
        """CPU seconds per simulated second (share of one core at real time) of each process
        between two marks."""
        (t0, c0, s0), (t1, c1, s1) = self.cpu_marks[a], self.cpu_marks[b]
        return {"companion": (c1 - c0) / (t1 - t0), "sim": (s1 - s0) / (t1 - t0)}

    # --- ground-station steps -----------------------------------------------------------------
    def set_params(self, values: dict[str, int | float]) -> dict[str, int | float]:
        """Set parameters with MAVSDK's param plugin (ints as INT32, floats as REAL32) and read them
        back; returns what the autopilot holds."""
        got = {}
        for name, v in values.items():
            if isinstance(v, int):
                self.wait(f"set {name}", lambda: self.param.set_param_int(name, v) is None or True, 20.0)
                got[name] = self.param.get_param_int(name)
            else:
                self.wait(f"set {name}", lambda: self.param.set_param_float(name, float(v)) is None or True, 20.0)
                got[name] = self.param.get_param_float(name)
        return got

    def use_vision(self) -> dict[str, int | float]:
        """EKF2 on the companion's pose: vision as height reference, every vision aiding bit."""
        return self.set_params({"EKF2_HGT_REF": 3, "EKF2_EV_CTRL": 15})

    def wait_ready(self, timeout_s: float = 120.0) -> None:
        """Healthy and armable (local position valid: vision fused), then settled on the ground: the
        local frame for the ground station is fixed from the position and heading reported there."""
        self.wait("health (local position, home, armable)", lambda: (h := self.telemetry.health()) and
                  h.is_local_position_ok and h.is_home_position_ok and h.is_armable, timeout_s)
        self.wait_sim(1.0)
        pv = self.telemetry.position_velocity_ned().position
        yaw = self.telemetry.attitude_euler().yaw_deg
        c = self.cfg
        self.frame = LocalFrame(origin_ne_m=tuple(c.start_ne_m), local0_ne_m=(pv.north_m, pv.east_m),
                                dpsi_rad=math.radians(c.start_yaw_deg - yaw))
        self.marks["ready"] = self.sim_time_s()
        self.log(f"ready at t={self.marks['ready']:.2f} s: local ({pv.north_m:.3f}, {pv.east_m:.3f}, {pv.down_m:.3f}) m, "
                 f"heading {yaw:.2f} deg (frame rotated {math.degrees(self.frame.dpsi_rad):.2f} deg from the building)")

    def take_off(self, height_m: float, timeout_s: float = 120.0) -> None:
        """Arm and take off to ``height_m`` above the ground-floor surface (MIS_TAKEOFF_ALT is above
        home, the centre of mass on the ground), then hold."""
        from mavsdk.plugins.telemetry import FlightMode

        home_down = self.telemetry.position_velocity_ned().position.down_m
        self.set_params({"MIS_TAKEOFF_ALT": float(height_m + home_down)})
        self.wait("arm", lambda: self.action.arm() is None or True, 20.0)
        self.wait("armed", lambda: self._heartbeat is not None and self._heartbeat[1], 20.0)
        self.marks["armed"] = self.sim_time_s()
        self.action.takeoff()
        self.wait("take-off to HOLD", lambda: self.telemetry.flight_mode() == FlightMode.HOLD and self.telemetry.in_air()
                  and abs(self.telemetry.position_velocity_ned().position.down_m + height_m) < 0.05, timeout_s)
        self.marks["airborne"] = self.sim_time_s()

    def _yaw_local(self, yaw_building_deg: float | None) -> float:
        return self.frame.yaw_to_local_deg(self.cfg.start_yaw_deg if yaw_building_deg is None else yaw_building_deg)

    def _setpoint(self, p_building, v_building=(0.0, 0.0, 0.0), yaw_building_deg: float | None = None) -> None:
        from mavsdk.plugins.offboard import PositionNedYaw, VelocityNedYaw

        p, v = self.frame.to_local(p_building, v_building)
        yaw = self._yaw_local(yaw_building_deg)
        self.offboard.set_position_velocity_ned(PositionNedYaw(*map(float, p), yaw), VelocityNedYaw(*map(float, v), yaw))

    def start_offboard(self, p_building, yaw_building_deg: float | None = None) -> None:
        """A first setpoint, then OFFBOARD (MAVSDK streams the latest setpoint at 20 Hz)."""
        self._setpoint(p_building, yaw_building_deg=yaw_building_deg)
        self.wait("offboard start", lambda: self.offboard.start() is None or True, 20.0)
        self.wait("OFFBOARD", lambda: self._heartbeat is not None and (self._heartbeat[0] >> 16) & 0xFF == MPC_MAIN_OFFBOARD, 20.0)
        self._in_offboard = True  # from now on, leaving OFFBOARD fails the flight

    def hold(self, p_building, seconds: float, yaw_building_deg: float | None = None) -> tuple[float, float]:
        """Hold an offboard position for ``seconds`` of simulated time; returns (t0, t1)."""
        self._setpoint(p_building, yaw_building_deg=yaw_building_deg)
        t0 = self.sim_time_s()
        t1 = self.wait_sim(seconds)
        return t0, t1

    def follow(self, path: Path3, duration_s: float, yaw_building_deg: float | None = None) -> tuple[float, float]:
        """Stream ``path(tau)`` (building frame) as position + velocity setpoints, ``tau`` in simulated
        seconds since the call; returns (t0, t1)."""
        t0 = self.sim_time_s()
        self._setpoint(*path(0.0), yaw_building_deg=yaw_building_deg)
        t1 = self.wait_sim(duration_s, tick=lambda t: self._setpoint(*path(t - t0), yaw_building_deg=yaw_building_deg))
        self._setpoint(*path(duration_s), yaw_building_deg=yaw_building_deg)
        return t0, t1

    # --- records --------------------------------------------------------------------------------
    def local_positions(self) -> np.ndarray:
        """LOCAL_POSITION_NED received by the ground station: (K, 4) t_s, x, y, z (local frame)."""
        with self._lock:
            return np.array(self._local_pos) if self._local_pos else np.zeros((0, 4))

    def diagnostics(self) -> str:
        parts = []
        for ch in (self.sim, self.companion):
            if ch is not None:
                parts.append(f"--- {ch.name} (alive {ch.alive()}):\n{ch.tail()}")
        if self._texts:
            parts.append("--- STATUSTEXT: " + " | ".join(self._texts[-8:]))
        return "\n".join(parts)


_log_routed = False


def _route_mavsdk_log() -> None:
    """MAVSDK prints to stdout unless a callback takes its log lines; keep the last ones."""
    global _log_routed
    if _log_routed:
        return
    from mavsdk import log_subscribe

    log_subscribe(lambda level, msg, file, line: MAVSDK_LOG.append(str(msg)) or len(MAVSDK_LOG) > 0)
    _log_routed = True


MAVSDK_LOG: list[str] = []


# ----------------------------------------------------------------------------------- records
def read_csv(path: Path) -> np.ndarray:
    """A numeric CSV with a header as a structured array; a last partial line is dropped."""
    lines = Path(path).read_text().splitlines()
    header = lines[0].split(",")
    rows = []
    for ln in lines[1:]:
        parts = ln.split(",")
        if len(parts) != len(header):
            continue
        try:
            rows.append(tuple(float(x) for x in parts))
        except ValueError:
            continue
    return np.array(rows, dtype=[(h, float) for h in header])


def read_jsonl(path: Path) -> list[dict]:
    """The JSON objects of a recording (none if it is missing; a torn last line skipped)."""
    return _read_jsonl(path, missing_ok=True).records


def truth_yaw_rad(truth: np.ndarray) -> np.ndarray:
    w, x, y, z = truth["qw"], truth["qx"], truth["qy"], truth["qz"]
    return np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))


def wrap(a):
    return (np.asarray(a) + np.pi) % (2 * np.pi) - np.pi


@dataclass
class Track:
    """Estimate and truth at the estimate's times (building frame after origin alignment)."""

    t_s: np.ndarray
    est_ned_m: np.ndarray
    true_ned_m: np.ndarray
    est_yaw_rad: np.ndarray
    true_yaw_rad: np.ndarray
    floor: np.ndarray | None = None

    def window(self, t0: float, t1: float) -> "Track":
        s = (self.t_s >= t0) & (self.t_s <= t1)
        return Track(self.t_s[s], self.est_ned_m[s], self.true_ned_m[s], self.est_yaw_rad[s], self.true_yaw_rad[s],
                     None if self.floor is None else self.floor[s])

    @property
    def err_ned_m(self) -> np.ndarray:
        return self.est_ned_m - self.true_ned_m

    @property
    def err_yaw_rad(self) -> np.ndarray:
        return wrap(self.est_yaw_rad - self.true_yaw_rad)

    def sigma_cm(self) -> np.ndarray:
        return self.err_ned_m.std(axis=0) * 100.0

    def sigma_yaw_deg(self) -> float:
        return float(np.degrees(self.err_yaw_rad.std()))

    def mean_cm(self) -> np.ndarray:
        return self.err_ned_m.mean(axis=0) * 100.0

    def max_abs_cm(self) -> np.ndarray:
        return np.abs(self.err_ned_m).max(axis=0) * 100.0


def truth_at(truth: np.ndarray, t_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """True position (K, 3) and yaw (K,) linearly interpolated at ``t_s`` (truth is at 100 Hz)."""
    tt = truth["t_s"]
    p = np.stack([np.interp(t_s, tt, truth[k]) for k in ("north_m", "east_m", "down_m")], axis=1)
    yaw = np.unwrap(truth_yaw_rad(truth))
    return p, wrap(np.interp(t_s, tt, yaw))


def estimate_track(odometry: np.ndarray, truth: np.ndarray, time_shift_s: float = 0.0) -> Track:
    """The companion's ``odometry.csv`` against ``truth.csv``, aligned at the first odometry pose:
    the rotation and translation that put the first estimate on the truth at that instant (the
    vehicle at rest where the companion fixed its frame) are applied to every estimate."""
    t = odometry["t_s"]
    p_true, yaw_true = truth_at(truth, t + time_shift_s)
    est = np.stack([odometry["north_m"], odometry["east_m"], odometry["down_m"]], axis=1)
    yaw = odometry["yaw_rad"]
    dpsi = float(wrap(yaw_true[0] - yaw[0]))
    c, s = math.cos(dpsi), math.sin(dpsi)
    R = np.array([[c, -s], [s, c]])
    ne = (est[:, :2] - est[0, :2]) @ R.T + p_true[0, :2]
    est_b = np.column_stack([ne, est[:, 2]])  # vertical: both from the ground-floor surface
    return Track(t, est_b, p_true, wrap(yaw + dpsi), yaw_true, odometry["floor"].astype(int))


def best_time_shift(odometry: np.ndarray, truth: np.ndarray, t0: float, t1: float,
                    shifts_s=np.arange(-0.02, 0.0201, 0.0025)) -> tuple[float, float]:
    """The shift of the estimate's stamps (s) that minimises the horizontal error spread in
    [t0, t1] (a check of the time alignment) and that spread (cm)."""
    best = (0.0, math.inf)
    for dt in shifts_s:
        tr = estimate_track(odometry, truth, float(dt)).window(t0, t1)
        v = float(np.linalg.norm(tr.sigma_cm()[:2]))
        if v < best[1]:
            best = (float(dt), v)
    return best


def truth_window(truth: np.ndarray, t0: float, t1: float) -> np.ndarray:
    s = (truth["t_s"] >= t0) & (truth["t_s"] <= t1)
    return np.stack([truth["north_m"][s], truth["east_m"][s], truth["down_m"][s]], axis=1)


def cpu_over(status: list[dict], t0: float, t1: float) -> dict:
    """The companion's estimation CPU share of one core between the status records nearest to
    ``t0`` and ``t1`` (CPU seconds of its main thread per simulated second), total and per module."""
    recs = [s for s in status if s.get("t_s") is not None and "modules" in s]
    if len(recs) < 2:
        raise FlightError("fewer than two companion status records")
    a = min(recs, key=lambda s: abs(s["t_s"] - t0))
    b = min(recs, key=lambda s: abs(s["t_s"] - t1))
    span = b["t_s"] - a["t_s"]
    if span <= 0:
        raise FlightError(f"no status span between {t0} and {t1}")
    mods = {m: (b["modules"][m]["cpu_s"] - a["modules"][m]["cpu_s"]) / span for m in b["modules"]}
    return {"t0_s": a["t_s"], "t1_s": b["t_s"], "total": sum(mods.values()), "modules": mods}


def local_track(local: np.ndarray, truth: np.ndarray, odometry: np.ndarray | None) -> Track:
    """The autopilot's LOCAL_POSITION_NED as the ground station received it ((K, 4): time the
    estimate is valid at, x, y, z) against truth: in the companion's frame aligned as
    :func:`estimate_track` (with the companion's first pose), or, on mocap (``odometry`` None), as
    it is (the mocap frame is the building's). Yaw is not compared (NaN)."""
    local = local[np.all(np.isfinite(local), axis=1)]
    t = local[:, 0]
    p_true, _ = truth_at(truth, t)
    est = local[:, 1:4].copy()
    if odometry is not None:
        p0, yaw0 = truth_at(truth, odometry["t_s"][:1])
        dpsi = float(wrap(yaw0[0] - odometry["yaw_rad"][0]))
        c, s = math.cos(dpsi), math.sin(dpsi)
        R = np.array([[c, -s], [s, c]])
        o0 = np.array([odometry["north_m"][0], odometry["east_m"][0]])
        est[:, :2] = (est[:, :2] - o0) @ R.T + p0[0, :2]
    nan = np.full(len(t), np.nan)
    return Track(t, est, p_true, nan, nan)


# ----------------------------------------------------------------------------------- the flights
LAB_START_NE = (4.0, 3.0)  # the open middle of the lab (interior x 0..8, y 0..6)
LAB_HEIGHT_M = 1.2
# a rounded rectangle through the start, 3 x 2 m, clear of the desk (x 1..2.6, y 1..1.8, 0.75 m
# high: flown over), the shelf (x 6.3..6.7) and the partition (y 4.45..4.55, x 3..5, 1.5 m high)
LAB_LOOP_NE = [(4.0, 3.0), (5.5, 3.0), (5.5, 1.0), (2.5, 1.0), (2.5, 3.0), (4.0, 3.0)]
LAB_CORNER_M = 0.5

OFFICE_X_M = 27.85  # the stairwell shaft's centre line (shaft x 26.0..29.7, y 11.2..13.925)
OFFICE_CORRIDOR_Y_M = 10.0  # corridor y 8.8..11.2 (on both floors)
OFFICE_SHAFT_Y_M = 12.55
OFFICE_HEIGHTS_M = (1.3, 3.5 + 1.3)  # 1.3 m above floor 0 and above floor 1 (surface at 3.5 m)


@dataclass
class FlightRecord:
    """What a flight leaves behind, read after the processes stopped."""

    out: Path
    cfg: FlightConfig
    marks: dict[str, float]
    frame: LocalFrame
    params: dict
    truth: np.ndarray
    odometry: np.ndarray | None
    status: list[dict]
    companion_events: list[dict]
    sim_events: list[dict]
    local: np.ndarray
    process_cpu: dict[str, float]
    wall_s: float
    setpoints: dict[str, tuple[float, float, float]] = field(default_factory=dict)

    def track(self) -> Track:
        if self.odometry is None:
            raise FlightError("a mocap flight has no companion odometry")
        return estimate_track(self.odometry, self.truth)

    def collisions(self) -> list[dict]:
        return [e for e in self.sim_events if e.get("event") == "collision"]

    def lockstep_timeouts(self) -> list[dict]:
        return [e for e in self.sim_events if e.get("event") == "lockstep_timeout"]


def _record(f: Flight, params: dict, wall0: float, cpu: dict) -> FlightRecord:
    f.stop()
    odo = read_csv(f.companion_out / "odometry.csv") if f.companion is not None else None
    return FlightRecord(
        out=f.out, cfg=f.cfg, marks=dict(f.marks.t), frame=f.frame, params=params,
        truth=read_csv(f.sim_out / "truth.csv"), odometry=odo,
        status=read_jsonl(f.companion_out / "status.jsonl"), companion_events=read_jsonl(f.companion_out / "events.jsonl"),
        sim_events=read_jsonl(f.sim_out / "events.jsonl"), local=f.local_positions(), process_cpu=cpu,
        wall_s=time.monotonic() - wall0)


def fly_lab(out: Path, hover_s: float, laps: int = 1, seed: int = 11, mocap: bool = False,
            speed_m_s: float = 0.5, log: Callable[[str], None] | None = None,
            companion_sets: tuple[str, ...] = (), camera: bool = False) -> FlightRecord:
    """The lab flight of issue 4 (paper Sect. IV-B): take off to 1.2 m, hover ``hover_s`` on an
    offboard setpoint over the start, then ``laps`` of the rounded rectangle at ``speed_m_s``
    (position + velocity setpoints, Fig. 5c-like), hold. Marks: hover0/hover1, traj0/traj1."""
    wall0 = time.monotonic()
    cfg = FlightConfig(world="lab", start_ne_m=LAB_START_NE, seed=seed, mocap=mocap, companion_sets=tuple(companion_sets),
                       sim_sets=() if camera else ("output.camera=false",))
    h = LAB_HEIGHT_M
    hover = (*LAB_START_NE, -h)
    with Flight(out, cfg, log=log) as f:
        params = f.use_vision()
        f.wait_ready()
        f.take_off(h)
        f.start_offboard(hover)
        f.hold(hover, 3.0)
        f.mark("hover0")
        f.hold(hover, hover_s)
        f.mark("hover1")
        pts = [(n, e, -h) for n, e in LAB_LOOP_NE]
        loop = pts[:1] + pts[1:] * laps
        path, T = polyline_path(loop, speed_m_s, 0.5, LAB_CORNER_M)
        f.mark("traj0")
        f.follow(path, T)
        f.mark("traj1")
        f.hold(hover, 2.0)
        cpu = f.process_cpu_share("hover0", "traj1")
        rec = _record(f, params, wall0, cpu)
    rec.setpoints["hover"] = hover
    return rec


def fly_office(out: Path, seed: int = 5, speed_m_s: float = 0.5, hold_s: float = 4.0,
               log: Callable[[str], None] | None = None, companion_sets: tuple[str, ...] = (),
               camera: bool = False) -> FlightRecord:
    """The two-floor office flight of issue 4 (paper Sect. IV-C): take off in the ground-floor
    corridor beside the stairwell to 1.3 m, fly into the shaft, climb to 1.3 m above floor 1, leave
    the shaft west over floor 1's corridor slab, hold; back into the shaft, down to 1.3 m, out into
    the ground-floor corridor, hold. Marks: fly0/fly1 (airborne part), up0/up1, down0/down1."""
    wall0 = time.monotonic()
    X, yc, ys = OFFICE_X_M, OFFICE_CORRIDOR_Y_M, OFFICE_SHAFT_Y_M
    h0, h1 = OFFICE_HEIGHTS_M
    cfg = FlightConfig(world="two_floor_office", start_ne_m=(X, yc), seed=seed, companion_sets=tuple(companion_sets),
                       sim_sets=() if camera else ("output.camera=false",))
    with Flight(out, cfg, log=log) as f:
        params = f.use_vision()
        f.wait_ready()
        f.take_off(h0)
        start = (X, yc, -h0)
        f.start_offboard(start)
        f.hold(start, 2.0)
        f.mark("fly0")
        for name, pts in (("up", [(X, yc, -h0), (X, ys, -h0), (X, ys, -h1), (X, yc, -h1)]),
                          ("down", [(X, yc, -h1), (X, ys, -h1), (X, ys, -h0), (X, yc, -h0)])):
            path, T = polyline_path(pts, speed_m_s, 0.5, 0.4)
            f.mark(f"{name}0")
            f.follow(path, T)
            f.mark(f"{name}1")
            f.hold(pts[-1], hold_s)
        f.mark("fly1")
        cpu = f.process_cpu_share("fly0", "fly1")
        return _record(f, params, wall0, cpu)


# ----------------------------------------------------------------------------------- floors
FLOOR_CONFIRM_S = 1.0  # allowed on each side of a slab crossing (the estimator's confirmation delay)
SLAB_MARGIN_M = 0.05  # the building's own slack in floor_index_at


def slab_levels(building) -> list[tuple[float, float]]:
    """(underside, surface) elevations (m) of every slab between two storeys."""
    fl = sorted(building.floors, key=lambda f: f.elevation_m)
    return [(a.elevation_m + a.ceiling_height_m, b.elevation_m) for a, b in zip(fl, fl[1:])]


def transition_windows(truth: np.ndarray, building, confirm_s: float = FLOOR_CONFIRM_S) -> list[tuple[float, float]]:
    """Time intervals in which either storey is an acceptable floor index: while the true elevation
    is within a slab's thickness (underside to surface, +-SLAB_MARGIN_M: the laser plane is inside
    the slab, neither storey's walls are seen) and ``confirm_s`` on both sides."""
    t = truth["t_s"]
    elev = -truth["down_m"]
    inside = np.zeros(len(t), bool)
    for lo, hi in slab_levels(building):
        inside |= (elev >= lo - SLAB_MARGIN_M) & (elev <= hi + SLAB_MARGIN_M)
    out: list[tuple[float, float]] = []
    edges = np.diff(inside.astype(int))
    starts = list(np.nonzero(edges == 1)[0] + 1) + ([0] if inside[0] else [])
    for i0 in sorted(starts):
        i1 = i0
        while i1 + 1 < len(t) and inside[i1 + 1]:
            i1 += 1
        w = (float(t[i0] - confirm_s), float(t[i1] + confirm_s))
        if out and w[0] <= out[-1][1]:
            out[-1] = (out[-1][0], w[1])
        else:
            out.append(w)
    return out


def transitions(t: np.ndarray, floors: np.ndarray) -> list[tuple[float, int, int]]:
    """(time, from, to) at every change of a floor-index series."""
    i = np.nonzero(np.diff(floors))[0]
    return [(float(t[k + 1]), int(floors[k]), int(floors[k + 1])) for k in i]


@dataclass
class FloorCheck:
    true_floor: np.ndarray
    est_floor: np.ndarray
    t_s: np.ndarray
    windows: list[tuple[float, float]]
    wrong_outside: np.ndarray  # times where the index is wrong outside every window
    true_transitions: list
    est_transitions: list

    def lags_s(self) -> list[float]:
        """Estimated minus true time of each transition (paired in order)."""
        return [e[0] - t[0] for e, t in zip(self.est_transitions, self.true_transitions)]


def floor_check(track: Track, truth: np.ndarray, building) -> FloorCheck:
    """The companion's floor index (per odometry frame) against the storey of the true elevation
    (``building.floor_index_at``), see :func:`transition_windows`."""
    elev = -track.true_ned_m[:, 2]
    tf = np.array([building.floor_index_at(float(z)) for z in elev])
    ef = track.floor.astype(int)
    win = transition_windows(truth, building)
    inside = np.zeros(len(track.t_s), bool)
    for a, b in win:
        inside |= (track.t_s >= a) & (track.t_s <= b)
    wrong = (tf != ef) & ~inside
    return FloorCheck(tf, ef, track.t_s, win, track.t_s[wrong], transitions(track.t_s, tf), transitions(track.t_s, ef))
