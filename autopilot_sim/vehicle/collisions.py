"""Collision detection against the building's walls, floors, ceilings and obstacles.

The vehicle's envelope is a cylinder around the centre of mass: horizontal radius ``radius_m``
(arms plus propellers), ``bottom_m`` down to the gear, ``top_m`` up to the top of the airframe.
Each call to :meth:`CollisionMonitor.check` compares it with a ``Proximity`` (distances from the
centre of mass, ``autopilot_sim.world.proximity``):

- floor: ``floor_below_m <= bottom_m + tol``. Touching down slower than ``max_landing_speed_m_s``
  (downwards) and tilted less than ``max_landing_tilt_deg`` is a landing, not a collision; faster
  or more tilted is a floor collision.
- ceiling: ``ceiling_above_m <= top_m + tol``: always a collision (propellers strike).
- wall: ``wall_dist_m <= radius_m + tol``: always a collision (any speed: the props hit).
- obstacle: ``clearance_m <= radius_m`` while clearance is smaller (by more than ``tol``) than each
  of the floor, ceiling and wall distances: something else is inside the envelope.

A contact is recorded once, when it starts (a kind must clear by ``2 tol`` before it can be
recorded again), so resting on a floor for minutes is one landing and no collision. The
floor contact model of ``Quadrotor`` zeroes the vertical velocity and levels the airframe in
the step that touches down, so the touchdown speed and tilt are taken as the larger of this
check's and the previous check's: call :meth:`check` after every physics step (or at a steady
rate of at least the control rate), before the contact response (``contact.py``) pushes the
vehicle back out, so that the record has the place and approach speed of the impact. Contacts are
physical (walls, ceilings and obstacles push back, see ``contact.py``), but every collision still
makes the flight fail
(:attr:`CollisionMonitor.failed`); the simulator reports ``monitor.collisions``.
"""

from __future__ import annotations

import enum
import logging
import math
from dataclasses import dataclass

import numpy as np

from autopilot_sim.vehicle.params import CollisionConfig
from autopilot_sim.vehicle.quadrotor import QuadrotorState
from autopilot_sim.world.proximity import Proximity

log = logging.getLogger(__name__)


class SurfaceKind(str, enum.Enum):
    """What the vehicle hit."""

    WALL = "wall"
    FLOOR = "floor"
    CEILING = "ceiling"
    OBSTACLE = "obstacle"


@dataclass(frozen=True)
class Collision:
    """One recorded collision: when (s, simulated), where (m, NED), how fast (m/s, NED), what.

    ``speed_m_s`` is the approach speed towards the surface (down for a floor, up for a ceiling,
    towards the wall, total speed for an obstacle); ``tilt_rad`` the angle between body z and
    the vertical.
    """

    t_s: float
    kind: SurfaceKind
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    speed_m_s: float
    tilt_rad: float
    detail: str = ""

    def as_dict(self) -> dict:
        """JSON-ready form (for the ``sim/events`` stream and flight reports)."""
        return {"type": "collision", "t_s": self.t_s, "kind": self.kind.value,
                "position_ned_m": [float(x) for x in self.position_ned_m],
                "velocity_ned_m_s": [float(x) for x in self.velocity_ned_m_s],
                "speed_m_s": self.speed_m_s, "tilt_deg": math.degrees(self.tilt_rad), "detail": self.detail}


def tilt_rad(q) -> float:
    """Angle between body z and world z (rad) for q = [w, x, y, z] body->world."""
    _, qx, qy, _ = (float(x) for x in q)
    return math.acos(max(-1.0, min(1.0, 1.0 - 2.0 * (qx * qx + qy * qy))))


class CollisionMonitor:
    """Records collisions (and counts landings) from successive (state, proximity) checks."""

    def __init__(self, radius_m: float | CollisionConfig = 0.33, bottom_m: float = 0.10, top_m: float = 0.08,
                 contact_tolerance_m: float = 0.02, max_landing_speed_m_s: float = 1.0,
                 max_landing_tilt_rad: float = math.radians(15.0)):
        """Envelope and limits in metres, m/s and rad; or pass a ``CollisionConfig`` as the only argument."""
        if isinstance(radius_m, CollisionConfig):
            c = radius_m
            radius_m, bottom_m, top_m = c.radius_m, c.bottom_m, c.top_m
            contact_tolerance_m, max_landing_speed_m_s = c.contact_tolerance_m, c.max_landing_speed_m_s
            max_landing_tilt_rad = math.radians(c.max_landing_tilt_deg)
        for name, v in (("radius_m", radius_m), ("max_landing_speed_m_s", max_landing_speed_m_s),
                        ("max_landing_tilt_rad", max_landing_tilt_rad)):
            if not (v > 0.0 and math.isfinite(v)):
                raise ValueError(f"{name} must be positive and finite, got {v!r}")
        for name, v in (("bottom_m", bottom_m), ("top_m", top_m), ("contact_tolerance_m", contact_tolerance_m)):
            if not (v >= 0.0 and math.isfinite(v)):
                raise ValueError(f"{name} must be >= 0 and finite, got {v!r}")
        self.radius_m, self.bottom_m, self.top_m = radius_m, bottom_m, top_m
        self.tol_m = contact_tolerance_m
        self.max_landing_speed_m_s = max_landing_speed_m_s
        self.max_landing_tilt_rad = max_landing_tilt_rad
        self.collisions: list[Collision] = []
        self.landings: list[float] = []  # times (s) of gentle touchdowns
        self._touching: set[SurfaceKind] = set()
        self._prev_down_speed = 0.0
        self._prev_tilt = 0.0

    @classmethod
    def from_config(cls, cfg: CollisionConfig) -> "CollisionMonitor":
        return cls(cfg)

    @property
    def failed(self) -> bool:
        """True once any collision has been recorded (the flight has failed)."""
        return bool(self.collisions)

    def _distances(self, prox: Proximity) -> dict[SurfaceKind, float]:
        """Signed gap between the envelope and each kind of surface (m; <= tol means touching)."""
        explained = min(prox.floor_below_m, prox.ceiling_above_m, prox.wall_dist_m)
        obstacle = prox.clearance_m - self.radius_m if prox.clearance_m < explained - self.tol_m else math.inf
        return {
            SurfaceKind.FLOOR: prox.floor_below_m - self.bottom_m,
            SurfaceKind.CEILING: prox.ceiling_above_m - self.top_m,
            SurfaceKind.WALL: prox.wall_dist_m - self.radius_m,
            SurfaceKind.OBSTACLE: obstacle,
        }

    def check(self, t_s: float, state: QuadrotorState, proximity: Proximity) -> Collision | None:
        """Compare the vehicle at ``t_s`` with the surfaces around it; returns the collision that
        started at this check (the first, if several), else None. All are in ``self.collisions``."""
        v = np.asarray(state.velocity_ned_m_s, dtype=float)
        tilt = tilt_rad(state.q)
        down = float(v[2])
        new: list[Collision] = []
        for kind, gap in self._distances(proximity).items():
            if gap > 2.0 * self.tol_m:
                self._touching.discard(kind)
                continue
            if gap > self.tol_m or kind in self._touching:
                continue
            self._touching.add(kind)
            if kind is SurfaceKind.FLOOR:
                speed = max(down, self._prev_down_speed)
                worst_tilt = max(tilt, self._prev_tilt)
                if speed <= self.max_landing_speed_m_s and worst_tilt <= self.max_landing_tilt_rad:
                    self.landings.append(t_s)
                    log.debug("landing at t=%.3f s, %.2f m/s, tilt %.1f deg", t_s, speed, math.degrees(worst_tilt))
                    continue
                detail = f"touchdown {speed:.2f} m/s, tilt {math.degrees(worst_tilt):.1f} deg"
            elif kind is SurfaceKind.CEILING:
                speed, worst_tilt, detail = -down, tilt, f"ceiling {proximity.ceiling_above_m:.2f} m above"
            elif kind is SurfaceKind.WALL:
                speed = float(v @ np.asarray(proximity.wall_dir_ned, dtype=float))
                worst_tilt, detail = tilt, f"wall {proximity.wall_dist_m:.2f} m away"
            else:
                speed, worst_tilt = float(np.linalg.norm(v)), tilt
                detail = f"clearance {proximity.clearance_m:.2f} m"
            c = Collision(float(t_s), kind, np.array(state.position_ned_m, dtype=float), v.copy(), speed,
                          worst_tilt, detail)
            new.append(c)
            log.warning("collision with %s at t=%.3f s: %s", kind.value, t_s, detail)
        self._prev_down_speed, self._prev_tilt = down, tilt
        self.collisions.extend(new)
        return new[0] if new else None
