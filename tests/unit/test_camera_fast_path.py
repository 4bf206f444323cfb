"""The camera's fast path (``Raycaster.cast_from``: first walls painted per azimuth bin, the rest
through the candidate tests) against the general caster ``Raycaster.cast`` and against the
one-origin path with painting switched off, on two shipped buildings, level and tilted poses:
per-pixel hits (same surface and texture on >= 99.9 % of the pixels, ranges and texture
coordinates within 1 mm where the same surface is hit), and whole rendered frames (identical on
>= 99.9 % of the pixels, same seed); painting must resolve a large part of each frame."""

import math

import numpy as np
import pytest

from autopilot_sim.sensors.camera import Camera, R_BODY_OPTICAL, pinhole_intrinsics, pixel_rays_optical
from autopilot_sim.sensors.config import CameraConfig
from autopilot_sim.world.building_file import load_building
from autopilot_sim.world.camera_cast import cast_one_origin
from autopilot_sim.world.raycast import Raycaster, _directions
from autopilot_sim.world.ray_hits import Rays
from autopilot_sim.world.textures import texture_intensity
from floorhop.geometry import euler_to_rot


def poses(b):
    """(name, position NED, R body->world, camera pitch deg): level and tilted, at the building's
    start spot (the lab: mid-room)."""
    if b.name == "lab":
        p, yaw = np.array([3.0, 3.0, -1.2]), 0.3
    else:
        p, yaw = np.array([*b.start[:2], -1.2]), math.radians(b.start[3])
    return [
        ("level", p, euler_to_rot(0.0, 0.0, yaw), 0.0),
        ("flying", p, euler_to_rot(0.02, -0.03, yaw + 1.0), 0.0),
        ("tilted", p + [0.3, -0.2, 0.4], euler_to_rot(0.25, 0.3, yaw - 2.0), 20.0),
    ]


@pytest.fixture(scope="module", params=["lab", "two_floor_loops"])
def world(request):
    b = load_building(request.param)
    return b, Raycaster(b)


def frame_rays(cfg, p, R):
    R_bc = euler_to_rot(0.0, math.radians(cfg.pitch_deg), 0.0) @ R_BODY_OPTICAL
    return p, pixel_rays_optical(pinhole_intrinsics(cfg)) @ np.ascontiguousarray((R @ R_bc).T)


def test_fast_path_hits_match_the_general_cast(world):
    b, rc = world
    for name, p, R, pitch in poses(b):
        o, d = frame_rays(CameraConfig(pitch_deg=pitch), p, R)
        g, f = rc.cast(o, d, 40.0), rc.cast_from(o, d, 40.0)
        same = (g.surface == f.surface) & (g.texture == f.texture)
        # coincident faces (two walls in one plane) tie: either answer is right
        tie = ~same & np.isfinite(g.range_m) & np.isclose(g.range_m, f.range_m, rtol=0.0, atol=1e-9)
        assert (same | tie).mean() >= 0.999, (b.name, name, same.mean(), tie.mean())
        both = same & np.isfinite(g.range_m)
        assert both.mean() > 0.9, (b.name, name)  # the poses see the building
        assert np.array_equal(np.isfinite(g.range_m[same]), np.isfinite(f.range_m[same]))
        for a, c in ((g.range_m, f.range_m), (g.u_m, f.u_m), (g.v_m, f.v_m)):
            assert np.abs(a[both] - c[both]).max() <= 1e-3, (b.name, name)


def test_painting_resolves_most_wall_pixels_and_changes_no_hit(world):
    b, rc = world
    for name, p, R, pitch in poses(b):
        o, d = frame_rays(CameraConfig(pitch_deg=pitch), p, R)
        dx, dy, de = _directions(d)
        rays = Rays(float(o[0]), float(o[1]), -float(o[2]), dx, dy, de)
        stats = {}
        f = cast_one_origin(rc.scene, rays, 40.0, paint=True, stats=stats)
        s = cast_one_origin(rc.scene, rays, 40.0, paint=False)
        walls = int(np.count_nonzero(f.surface == 1))
        assert stats["painted"] >= 0.5 * walls, (b.name, name, stats, walls)
        same = (f.surface == s.surface) & (f.texture == s.texture)
        assert same.mean() >= 0.9999, (b.name, name, same.mean())
        fin = same & np.isfinite(s.range_m)
        assert np.array_equal(f.range_m[fin], s.range_m[fin])  # the same float64 recomputation
        assert np.array_equal(f.u_m[fin], s.u_m[fin]) and np.array_equal(f.v_m[fin], s.v_m[fin])


class GeneralOnly:
    """The same caster without its one-origin path: the camera then calls ``cast``."""

    def __init__(self, rc):
        self.building = rc.building
        self.cast = rc.cast


def test_rendered_frames_match_the_general_path(world):
    b, rc = world
    for name, p, R, pitch in poses(b):
        cfg = CameraConfig(pitch_deg=pitch)
        fast = Camera(cfg, rc, texture_intensity, np.random.default_rng(3))
        slow = Camera(cfg, GeneralOnly(rc), texture_intensity, np.random.default_rng(3))
        for k in range(2):
            a = fast.render(k / 10.0, p + [0.1 * k, 0.0, 0.0], R).astype(int)
            c = slow.render(k / 10.0, p + [0.1 * k, 0.0, 0.0], R).astype(int)
            assert a.std() > 10.0  # a textured scene
            assert np.mean(a == c) >= 0.999, (b.name, name, np.mean(a == c))


class CastFromOnly:
    """The caster's public one-origin path only (no scene): the camera calls ``cast_from``."""

    def __init__(self, rc):
        self.building = rc.building
        self.cast_from = rc.cast_from
        self.cast = rc.cast


def test_direct_scene_call_gives_the_cast_from_frames(world):
    """The camera calls the one-origin path on a Raycaster's scene directly (no direction
    checks): the same frames, bit for bit, as through ``cast_from``; a matrix that is not a
    rotation takes ``cast_from`` (which normalises the directions)."""
    b, rc = world
    for name, p, R, pitch in poses(b):
        cfg = CameraConfig(pitch_deg=pitch)
        direct = Camera(cfg, rc, texture_intensity, np.random.default_rng(4))
        public = Camera(cfg, CastFromOnly(rc), texture_intensity, np.random.default_rng(4))
        assert direct._scene is rc.scene and public._scene is None
        assert np.array_equal(direct.render(0.0, p, R), public.render(0.0, p, R)), (b.name, name)
        assert np.array_equal(direct.render(0.1, p, 1.001 * R), public.render(0.1, p, 1.001 * R)), (b.name, name)
