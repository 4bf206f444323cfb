"""The simulated world in simulated time: building, airframe, aerodynamics, collisions, sensors,
and (optionally) the autopilot firmware wired to them in-process. Pure: no sockets, files or
clock; ``autopilot_sim/app.py`` adds MAVLink, Zenoh, lockstep and pacing around it.

One :meth:`Simulation.step` advances the physics by ``1 / physics_rate_hz`` and returns the
sensor outputs that fell due in that step, as ``(kind, payload)`` pairs:

- ``("imu", ImuSample)``, ``("baro", BaroSample)``, ``("mag", MagSample)``: fed to the firmware
  here when one is attached (and returned so the app can stream them);
- ``("laser", LaserScanData)``: a scan whose sweep ended in this step (stamped with its start);
- ``("camera", (t_s, image_uint8))``;
- ``("truth", QuadrotorState)`` at ``output.truth_rate_hz`` (for tools and tests only; the
  firmware and the companion never see it);
- ``("collision", Collision)`` when the airframe hits something;
- ``("crash", dict)`` once, when an impact is faster than ``vehicle.collision.crash_speed_m_s``.

Contacts are physical (``vehicle/contact.py``): after each step the airframe is pushed out of any
wall, ceiling, floor or obstacle its envelope entered and loses the velocity into it (restitution,
friction). The building-proximity query (about 0.5 ms) runs at ``proximity_rate_hz``, and also in
every physics step in which the distance moved since the last query could have closed the gap
to a wall, ceiling or obstacle seen then (distances change at most as fast as the vehicle moves),
so the envelope never enters a surface by more than a step's travel before it is pushed back, at
no cost away from walls. Where no surface is below (outside every slab) the ground plane at the
lowest floor's elevation is the floor: the vehicle never falls below the ground. A crash (see
``CollisionConfig.crash_speed_m_s``) stops the motors for the rest of the run (the firmware's
commands are ignored), so the vehicle falls and comes to rest on the floor below, and tells the
firmware (its ``on_crash(t_s, text)``, or its failsafe monitor's: PX4 then reports the crash
and terminates the flight).

The laser sweep reads the pose at each beam's time from a short history of physics states
(linear interpolation of position, normalised linear interpolation of the quaternion between
2 ms steps), so a moving, tilting vehicle skews its scan as a real one does.
"""

from __future__ import annotations

import logging
import math
from collections import deque
from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from autopilot_sim.config import SimConfig
from autopilot_sim.firmware.types import ActuatorCommand, VisionSample
from autopilot_sim.sensors.barometer import Barometer
from autopilot_sim.sensors.camera import Camera
from autopilot_sim.sensors.config import sensor_rngs
from autopilot_sim.sensors.imu import Imu
from autopilot_sim.sensors.laser import Laser
from autopilot_sim.sensors.magnetometer import Magnetometer
from autopilot_sim.vehicle.aerodynamics import AeroEffects
from autopilot_sim.vehicle.collisions import Collision, CollisionMonitor
from autopilot_sim.vehicle.contact import ContactSolver
from autopilot_sim.vehicle.quadrotor import Quadrotor, QuadrotorState, resting_state
from autopilot_sim.world.building import Building
from autopilot_sim.world.proximity import Proximity
from autopilot_sim.world.raycast import Raycaster
from autopilot_sim.world.textures import texture_intensity
from floorhop.geometry import quat_to_rot, rot_to_quat, euler_to_rot

log = logging.getLogger(__name__)


class Firmware(Protocol):
    """What the simulation needs of an in-process autopilot (``firmware.autopilot.Autopilot``)."""

    def on_imu(self, s) -> None: ...
    def on_baro(self, s) -> None: ...
    def on_mag(self, s) -> None: ...
    def on_vision(self, s: VisionSample) -> bool: ...
    def step(self, t_s: float) -> ActuatorCommand: ...


@dataclass
class _Schedule:
    """A sensor that fires at a fixed rate in simulated time (tick k at k / rate)."""

    rate_hz: float
    next_k: int = 0

    def due(self, t_s: float) -> list[float]:
        out = []
        while self.next_k / self.rate_hz <= t_s + 1e-9:
            out.append(self.next_k / self.rate_hz)
            self.next_k += 1
        return out


class PoseHistory:
    """The last ``n`` physics states (time, position, quaternion) for sweep interpolation."""

    def __init__(self, n: int = 128):
        self.t = deque(maxlen=n)
        self.p = deque(maxlen=n)
        self.q = deque(maxlen=n)

    def append(self, t_s: float, s: QuadrotorState) -> None:
        self.t.append(t_s)
        self.p.append(s.position_ned_m.copy())
        self.q.append(s.q.copy())

    def pose_at(self, times_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Positions (N, 3) and R_world_body (N, 3, 3) at the given times (clamped to the history)."""
        t = np.fromiter(self.t, float)
        P = np.array(self.p)
        Q = np.array(self.q)
        ts = np.clip(times_s, t[0], t[-1])
        i = np.clip(np.searchsorted(t, ts, side="right") - 1, 0, len(t) - 2) if len(t) > 1 else np.zeros(len(ts), int)
        if len(t) == 1:
            return np.repeat(P, len(ts), 0), np.repeat(quat_to_rot(Q[0])[None], len(ts), 0)
        w = ((ts - t[i]) / np.maximum(t[i + 1] - t[i], 1e-12))[:, None]
        pos = P[i] * (1 - w) + P[i + 1] * w
        q1 = Q[i + 1] * np.sign(np.sum(Q[i] * Q[i + 1], axis=1, keepdims=True))
        q = Q[i] * (1 - w) + q1 * w
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        return pos, _quats_to_rots(q)


def _quats_to_rots(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q.T
    R = np.empty((len(q), 3, 3))
    R[:, 0, 0] = 1 - 2 * (y * y + z * z)
    R[:, 0, 1] = 2 * (x * y - w * z)
    R[:, 0, 2] = 2 * (x * z + w * y)
    R[:, 1, 0] = 2 * (x * y + w * z)
    R[:, 1, 1] = 1 - 2 * (x * x + z * z)
    R[:, 1, 2] = 2 * (y * z - w * x)
    R[:, 2, 0] = 2 * (x * z - w * y)
    R[:, 2, 1] = 2 * (y * z + w * x)
    R[:, 2, 2] = 1 - 2 * (x * x + y * y)
    return R


class Simulation:
    """Building + airframe + sensors (+ firmware) stepped in simulated time; see module docstring."""

    def __init__(self, cfg: SimConfig, building: Building, firmware: Firmware | None = None):
        self.cfg = cfg
        self.building = building
        self.firmware = firmware
        self.dt_s = 1.0 / cfg.physics_rate_hz
        self.t_s = 0.0
        self.steps = 0
        self.caster = Raycaster(building)
        rngs = sensor_rngs(cfg.seed)
        sc = cfg.sensors
        self.imu = Imu(sc.imu, rngs["imu"])
        self.baro = Barometer(sc.baro, rngs["baro"])
        self.mag = Magnetometer(sc.mag, rngs["mag"])
        self.laser = Laser(sc.laser, self.caster, rngs["laser"])
        self.camera = Camera(sc.camera, self.caster, texture_intensity, rngs["camera"]) if cfg.output.camera else None
        root = np.random.SeedSequence(cfg.seed).spawn(2)
        self.aero = AeroEffects(cfg.vehicle.aero, np.random.default_rng(root[0]), airframe=cfg.vehicle.airframe)
        self.mocap_rng = np.random.default_rng(root[1])
        self.collisions = CollisionMonitor(cfg.vehicle.collision)
        af, cc = cfg.vehicle.airframe, cfg.vehicle.collision
        self.contacts = ContactSolver(cc, af.gear_height_m, af.ground_friction)
        self.crash: dict | None = None  # the crash record, once crashed
        self._ground_z = -min(f.elevation_m for f in building.floors)  # NED z of the ground plane
        # distances a query must see for a contact to be impossible before the next one (m)
        self._reach_m = (cc.radius_m, cc.top_m)
        north, east, floor, yaw_deg = cfg.start.resolve(building)
        floor_z = -building.floors[floor].elevation_m
        self.quad = Quadrotor(cfg.vehicle.airframe,
                              resting_state(cfg.vehicle.airframe, north, east, floor_z, math.radians(yaw_deg)))
        self._state = self.quad.state
        self.history = PoseHistory()
        self.history.append(0.0, self._state)
        self.motor_cmd = np.zeros(4)
        self._sched = {
            "imu": _Schedule(sc.imu.rate_hz), "baro": _Schedule(sc.baro.rate_hz), "mag": _Schedule(sc.mag.rate_hz),
            "camera": _Schedule(sc.camera.rate_hz), "truth": _Schedule(cfg.output.truth_rate_hz),
            "mocap": _Schedule(cfg.mocap.rate_hz),
        }
        self._laser_sched = _Schedule(sc.laser.rate_hz)
        self._sweep_s = float(self.laser.beam_times_s(0.0)[-1])
        self._pending_laser: list[float] = []
        self._mocap_queue: deque = deque()
        # The proximity query (about 1 ms) runs at proximity_rate_hz; between queries the floor
        # surface under the vehicle is taken as unchanged (it moves a few cm at most).
        self._prox_every = max(1, round(cfg.physics_rate_hz / cfg.proximity_rate_hz))
        self._update_proximity(self._state)

    def query(self, p_ned) -> Proximity:
        """The building's proximity at ``p_ned`` (NED, m), with the ground plane under the building."""
        prox = self.caster.proximity(p_ned)
        ground_m = self._ground_z - float(p_ned[2])
        if not prox.floor_below_m <= ground_m:  # nothing (or something below the ground) beneath
            prox = replace(prox, floor_below_m=ground_m, clearance_m=min(prox.clearance_m, max(0.0, ground_m)))
        return prox

    def _set_proximity(self, p_ned, prox: Proximity) -> None:
        self.proximity = prox
        self._prox_p = [float(x) for x in p_ned]
        self._floor_z = min(float(p_ned[2]) + prox.floor_below_m, self._ground_z)
        r, top = self._reach_m
        explained = min(prox.floor_below_m, prox.ceiling_above_m, prox.wall_dist_m)
        obstacle = prox.clearance_m - r if prox.clearance_m < explained - self.cfg.vehicle.collision.contact_tolerance_m else math.inf
        self._gap_m = min(prox.wall_dist_m - r, prox.ceiling_above_m - top, obstacle)

    def _update_proximity(self, s: QuadrotorState) -> None:
        self._set_proximity(s.position_ned_m, self.query(s.position_ned_m))

    def _contact_possible(self, s: QuadrotorState) -> bool:
        """Could the vehicle have reached a wall, ceiling or obstacle since the last query?"""
        p, q = s.position_ned_m, self._prox_p
        moved = math.sqrt((p[0] - q[0]) ** 2 + (p[1] - q[1]) ** 2 + (p[2] - q[2]) ** 2)
        return self._gap_m - moved < 0.0  # a query now, before it can be inside anything

    @property
    def state(self) -> QuadrotorState:
        """The true airframe state after the last step (ground truth: tools and tests only)."""
        return self._state

    def reset_state(self, state: QuadrotorState) -> None:
        """Put the airframe in ``state`` now (tests and tools: a vehicle already moving somewhere)."""
        self.quad.reset(state)
        self._state = self.quad.state
        self.history = PoseHistory()
        self.history.append(self.t_s, self._state)
        self._update_proximity(self._state)

    def set_motor_command(self, motors) -> None:
        """Motor commands for the next steps when no firmware is attached (4 values in [0, 1])."""
        self.motor_cmd = np.asarray(motors, dtype=float)

    def step(self) -> list[tuple[str, object]]:
        """Advance one physics step; return the outputs due in it (see module docstring)."""
        out: list[tuple[str, object]] = []
        if self.firmware is not None:
            self.motor_cmd = np.asarray(self.firmware.step(self.t_s).motors, dtype=float)
        if self.crash is not None and self.cfg.vehicle.collision.crash_stops_motors:
            self.motor_cmd = np.zeros(4)  # broken propellers: nothing the firmware commands turns them
        prox = self.proximity
        s0 = self._state
        f_ext, tau_ext = self.aero.force_torque(self.t_s, s0, prox, self.quad.rotor_thrust_n)
        s = self._state = self.quad.step(self.motor_cmd, self.dt_s, f_ext, tau_ext, floor_z_ned_m=self._floor_z)
        self.steps += 1
        self.t_s = self.steps * self.dt_s
        if self.steps % self._prox_every == 0 or self._contact_possible(s):
            self._update_proximity(s)
            # recorded as it hit (place, approach speed), before the contact pushes it back
            hit = self.collisions.check(self.t_s, s, self.proximity)
            if hit is not None:
                out.append(("collision", hit))
            s = self._respond(s, hit, out)
        self.history.append(self.t_s, s)
        self._sensors(s, out)
        return out

    def _respond(self, s: QuadrotorState, hit: Collision | None, out: list) -> QuadrotorState:
        """Resolve the contacts at the new state; a fast enough impact is a crash."""
        prox, resolved = self.contacts.resolve(self.quad, self.query, self.proximity)
        speed, kind = 0.0, ""
        if resolved:
            s = self._state = self.quad.state
            self._set_proximity(s.position_ned_m, prox)
            k, speed = max(resolved, key=lambda c: c[1])
            kind = k.value
        if hit is not None and hit.speed_m_s > speed:
            speed, kind = hit.speed_m_s, hit.kind.value
        if self.crash is None and speed > self.cfg.vehicle.collision.crash_speed_m_s:
            self._crashed(kind, speed, s, out)
        return s

    def _crashed(self, kind: str, speed_m_s: float, s: QuadrotorState, out: list) -> None:
        cc = self.cfg.vehicle.collision
        text = f"{kind} impact at {speed_m_s:.1f} m/s"
        self.crash = {"type": "crash", "t_s": self.t_s, "kind": kind, "speed_m_s": float(speed_m_s),
                      "position_ned_m": [float(x) for x in s.position_ned_m],
                      "motors_stopped": bool(cc.crash_stops_motors), "detail": text}
        log.warning("crash at t=%.3f s: %s", self.t_s, text)
        out.append(("crash", self.crash))
        fw = self.firmware
        hook = getattr(fw, "on_crash", None) or getattr(getattr(fw, "failsafe", None), "on_crash", None)
        if hook is not None:
            hook(self.t_s, text)

    def _sensors(self, s: QuadrotorState, out: list) -> None:
        t = self.t_s
        fw = self.firmware
        R = None
        for _ in self._sched["imu"].due(t):
            sample = self.imu.update(t, self.quad.specific_force_frd_m_s2, s.omega_frd_rad_s)
            out.append(("imu", sample))
            if fw is not None:
                fw.on_imu(sample)
        for _ in self._sched["baro"].due(t):
            sample = self.baro.update(t, s.position_ned_m[2])
            out.append(("baro", sample))
            if fw is not None:
                fw.on_baro(sample)
        for _ in self._sched["mag"].due(t):
            R = quat_to_rot(s.q)
            sample = self.mag.update(t, s.position_ned_m, R)
            out.append(("mag", sample))
            if fw is not None:
                fw.on_mag(sample)
        for tk in self._laser_sched.due(t):
            self._pending_laser.append(tk)
        while self._pending_laser and self._pending_laser[0] + self._sweep_s <= t + 1e-9:
            tk = self._pending_laser.pop(0)
            out.append(("laser", self.laser.scan(tk, self.history.pose_at)))
        if self.camera is not None:
            for _ in self._sched["camera"].due(t):
                R = quat_to_rot(s.q) if R is None else R
                out.append(("camera", (t, self.camera.render(t, s.position_ned_m, R))))
        for _ in self._sched["truth"].due(t):
            out.append(("truth", s))
        if self.cfg.mocap.enabled and fw is not None:
            self._mocap(t, s, fw)

    def _mocap(self, t: float, s: QuadrotorState, fw: Firmware) -> None:
        mc = self.cfg.mocap
        for _ in self._sched["mocap"].due(t):
            noise_rot = euler_to_rot(*self.mocap_rng.normal(0.0, mc.yaw_sigma_rad, 3))
            q = rot_to_quat(quat_to_rot(s.q) @ noise_rot)
            p = s.position_ned_m + self.mocap_rng.normal(0.0, mc.position_sigma_m, 3)
            var = np.full(3, max(mc.position_sigma_m, 1e-4) ** 2)
            self._mocap_queue.append((t + mc.latency_s, VisionSample(t_s=t, position_ned_m=p, q=q,
                                                                     position_var_m2=var,
                                                                     yaw_var_rad2=max(mc.yaw_sigma_rad, 1e-3) ** 2)))
        while self._mocap_queue and self._mocap_queue[0][0] <= t + 1e-9:
            fw.on_vision(self._mocap_queue.popleft()[1])
