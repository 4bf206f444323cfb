"""Contact response: the airframe's envelope does not enter walls, ceilings, floors or obstacles
(pure step object, as the rigid-body contacts of a Gazebo SITL world).

The envelope is the collision cylinder of ``collisions.py`` (``radius_m`` horizontally, ``top_m``
above the centre of mass; down to the gear, ``gear_height_m``, where ``Quadrotor``'s own floor
contact holds it). From a :class:`~autopilot_sim.world.proximity.Proximity` at the centre:

- wall: ``wall_dist_m < radius_m``: normal ``-wall_dir_ned`` (horizontal, away from the wall);
- ceiling: ``ceiling_above_m < top_m``: normal down (NED +z);
- floor: ``floor_below_m < gear_height_m`` by more than :data:`FLOOR_SLOP_M` (the floor under the
  vehicle changed between two queries, e.g. flying onto a raised floor): normal up;
- obstacle: ``clearance_m < radius_m`` and nearer (by more than the contact tolerance) than the
  floor, ceiling and wall: normal along the gradient of the clearance (central differences of
  the proximity query, :data:`GRADIENT_STEP_M`).

:meth:`ContactSolver.resolve` applies the deepest contact (``Quadrotor.apply_contact``: move out
along the normal, remove the velocity into the surface with ``restitution`` and ``wall_friction``;
the floor with no bounce and the gear's friction), queries the proximity again at the new
position, and repeats (a corner is two walls) up to :data:`MAX_PASSES` times. It returns the
proximity at the final position and each contact's approach speed, which the simulator compares
with ``crash_speed_m_s``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from autopilot_sim.vehicle.collisions import SurfaceKind
from autopilot_sim.vehicle.params import CollisionConfig
from autopilot_sim.vehicle.quadrotor import Quadrotor
from autopilot_sim.world.proximity import Proximity

MAX_PASSES = 4
SLOP_M = 5e-4  # pushed this far beyond the surface, so a body at rest against it is not re-solved each step
FLOOR_SLOP_M = 1e-3  # a floor penetration smaller than this is the quadrotor's floor contact's to handle
GRADIENT_STEP_M = 0.01

_DOWN = np.array([0.0, 0.0, 1.0])
_UP = np.array([0.0, 0.0, -1.0])


@dataclass(frozen=True)
class Contact:
    """The envelope inside a surface: ``depth_m`` (m, > 0) along ``normal_ned`` (unit, from the
    surface towards the vehicle)."""

    kind: SurfaceKind
    normal_ned: np.ndarray
    depth_m: float


def find_contacts(prox: Proximity, radius_m: float, top_m: float, gear_m: float) -> list[Contact]:
    """The wall, ceiling and floor contacts a proximity shows (see the module docstring)."""
    out = []
    wall_dir = np.asarray(prox.wall_dir_ned, dtype=float)
    if prox.wall_dist_m < radius_m and np.any(wall_dir):
        out.append(Contact(SurfaceKind.WALL, -wall_dir, radius_m - prox.wall_dist_m))
    if prox.ceiling_above_m < top_m:
        out.append(Contact(SurfaceKind.CEILING, _DOWN, top_m - prox.ceiling_above_m))
    if prox.floor_below_m < gear_m - FLOOR_SLOP_M:
        out.append(Contact(SurfaceKind.FLOOR, _UP, gear_m - prox.floor_below_m))
    return out


def obstacle_contact(query: Callable[[np.ndarray], Proximity], p_ned: np.ndarray, prox: Proximity,
                     radius_m: float, tol_m: float) -> Contact | None:
    """The contact with something that is not the floor, ceiling or wall at this height (a slab
    edge, the top of a low wall, a sphere), or None; its normal is the clearance's gradient."""
    explained = min(prox.floor_below_m, prox.ceiling_above_m, prox.wall_dist_m)
    if not (prox.clearance_m < radius_m and prox.clearance_m < explained - tol_m):
        return None
    h = GRADIENT_STEP_M
    grad = np.empty(3)
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        grad[i] = (query(p_ned + e).clearance_m - query(p_ned - e).clearance_m) / (2.0 * h)
    n = float(np.linalg.norm(grad))
    if not (n > 1e-6 and math.isfinite(n)):
        return None
    return Contact(SurfaceKind.OBSTACLE, grad / n, radius_m - prox.clearance_m)


class ContactSolver:
    """Keeps the envelope out of the building (see the module docstring)."""

    def __init__(self, cfg: CollisionConfig, gear_height_m: float, ground_friction: float):
        self.radius_m, self.top_m, self.tol_m = cfg.radius_m, cfg.top_m, cfg.contact_tolerance_m
        self.gear_m = gear_height_m
        self.restitution, self.friction = cfg.restitution, cfg.wall_friction
        self.ground_friction = ground_friction

    def contacts(self, query: Callable[[np.ndarray], Proximity], p_ned: np.ndarray, prox: Proximity) -> list[Contact]:
        """Every contact at ``p_ned`` (NED, m) given its proximity ``prox``."""
        out = find_contacts(prox, self.radius_m, self.top_m, self.gear_m)
        if not out:
            c = obstacle_contact(query, p_ned, prox, self.radius_m, self.tol_m)
            if c is not None:
                out.append(c)
        return out

    def resolve(self, quad: Quadrotor, query: Callable[[np.ndarray], Proximity],
                prox: Proximity) -> tuple[Proximity, list[tuple[SurfaceKind, float]]]:
        """Push ``quad`` out of every surface it is in; ``prox`` is the proximity at its current
        position, ``query(p_ned)`` the building's. Returns the proximity at the final position and
        the contacts resolved, in order, as (kind, approach speed into the surface in m/s)."""
        resolved = []
        for _ in range(MAX_PASSES):
            p = quad.state.position_ned_m
            cs = self.contacts(query, p, prox)
            if not cs:
                break
            c = max(cs, key=lambda k: k.depth_m)
            if c.kind is SurfaceKind.FLOOR:
                speed = quad.apply_contact(c.normal_ned, c.depth_m, 0.0, self.ground_friction)
            else:
                speed = quad.apply_contact(c.normal_ned, c.depth_m + SLOP_M, self.restitution, self.friction)
            resolved.append((c.kind, speed))
            prox = query(quad.state.position_ned_m)
        return prox, resolved
