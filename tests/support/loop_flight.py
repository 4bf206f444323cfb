"""Scripted flights for the loop-closure tests: a tour of plan waypoints at one height (turn in
place towards the next point, then a straight leg, both with a quintic time law, so the camera
looks along the corridor), the real simulated laser, IMU, barometer and attitude of
:class:`companion.sources.sim_trajectory.SimulatedFlight` plus the real simulated camera
(:class:`autopilot_sim.sensors.camera.Camera`) rendering ``ImageSample`` at ``camera_hz``, and a
drift injected into the laser odometry (a yaw bias and a translation scale on each step's
increment) to make the loop worth closing. Truth is available for evaluation only."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator

import numpy as np

from autopilot_sim.sensors.camera import Camera
from autopilot_sim.sensors.config import CameraConfig
from autopilot_sim.world.textures import texture_intensity
from companion.sources import ImageSample
from companion.sources.sim_trajectory import SimulatedFlight, Trajectory
from floorhop.geometry import se2_between, se2_compose


def tour(points_xy_m, z_ned_m: float, speed_m_s: float = 1.5, turn_rate_rad_s: float = math.radians(60.0),
         pause_s: float = 0.5) -> tuple[Trajectory, float]:
    """Waypoints (N, 2) north/east at height ``z_ned_m``; returns the trajectory and its duration."""
    pts = np.asarray(points_xy_m, dtype=float)
    yaw = math.atan2(pts[1, 1] - pts[0, 1], pts[1, 0] - pts[0, 0])
    segs = []  # (t0, t1, p0, p1, yaw0, yaw1)
    t = 0.0
    segs.append((t, t + pause_s, pts[0], pts[0], yaw, yaw))
    t += pause_s
    for a, b in zip(pts[:-1], pts[1:]):
        y1 = math.atan2(b[1] - a[1], b[0] - a[0])
        dy = math.remainder(y1 - yaw, 2 * math.pi)
        if abs(dy) > 1e-6:
            d = max(1.875 * abs(dy) / turn_rate_rad_s, 0.5)  # quintic: peak rate 1.875 x mean
            segs.append((t, t + d, a, a, yaw, yaw + dy))
            t, yaw = t + d, yaw + dy
        d = max(1.5 * float(np.hypot(*(b - a))) / speed_m_s, 0.5)
        segs.append((t, t + d, a, b, yaw, yaw))
        t += d
    segs.append((t, t + pause_s, pts[-1], pts[-1], yaw, yaw))
    t += pause_s
    T0, T1 = np.array([s[0] for s in segs]), np.array([s[1] for s in segs])
    P0, P1 = np.array([s[2] for s in segs]), np.array([s[3] for s in segs])
    Y0, Y1 = np.array([s[4] for s in segs]), np.array([s[5] for s in segs])

    def law(tt):
        tt = np.asarray(tt, dtype=float)
        i = np.clip(np.searchsorted(T0, tt, side="right") - 1, 0, len(T0) - 1)
        s = np.clip((tt - T0[i]) / (T1[i] - T0[i]), 0.0, 1.0)
        return i, s ** 3 * (10.0 - 15.0 * s + 6.0 * s * s)

    def pos(tt):
        i, w = law(tt)
        xy = P0[i] + (P1[i] - P0[i]) * w[:, None]
        return np.column_stack([xy, np.full(len(xy), float(z_ned_m))])

    def yawf(tt):
        i, w = law(tt)
        return Y0[i] + (Y1[i] - Y0[i]) * w

    return Trajectory(pos, yawf), t


class CameraFlight:
    """``SimulatedFlight`` samples with camera images interleaved at ``camera_hz`` (simulated time)."""

    def __init__(self, flight: SimulatedFlight, camera_hz: float = 4.0, seed: int = 0):
        self.flight = flight
        b = flight.caster.building
        self.camera = Camera(CameraConfig(rate_hz=camera_hz), flight.caster, texture_intensity,
                             np.random.default_rng(seed), texture_seed=b.seed)
        self.camera_hz = camera_hz
        self.images = 0

    def truth(self, t):
        return self.flight.truth(t)

    def __iter__(self) -> Iterator:
        period = 1.0 / self.camera_hz
        t_next = self.flight.t0_s
        end = self.flight.t0_s + self.flight.duration_s
        traj = self.flight.trajectory
        for s in self.flight:
            while t_next <= min(s.t_s, end):
                p, R = traj.pose_at(np.array([t_next]))
                yield ImageSample(t_next, self.camera.render(t_next, p[0], R[0]))
                self.images += 1
                t_next += period
            yield s


def inject_odometry_drift(pipe, yaw_rate_rad_s: float = 0.0, scale: float = 1.0) -> None:
    """Make the pipeline's laser odometry drift: every step's increment scaled by ``scale`` and
    turned by ``yaw_rate_rad_s`` times its duration (the poses handed to EKF 1 only)."""
    process = pipe.odometry.process
    state = {"raw": None, "out": None, "t": None}

    def drifting(*args, **kwargs):
        step = process(*args, **kwargs)
        raw = np.asarray(step.pose, dtype=float)
        if state["raw"] is None:
            out = raw.copy()
        else:
            d = se2_between(state["raw"], raw)
            d = np.array([d[0] * scale, d[1] * scale, d[2] + yaw_rate_rad_s * (step.t_s - state["t"])])
            out = se2_compose(state["out"], d)
        state.update(raw=raw, out=out, t=step.t_s)
        return dataclasses.replace(step, pose=out)

    pipe.odometry.process = drifting
