"""Simulated mono camera: a pinhole image of the textured building, rendered by casting one ray
per pixel (paper Sect. II-C: the camera images feed the visual loop-closure vocabulary).

Camera model: OpenCV/ROS optical frame (x right, y down, z forward), square pixels,
``fx = fy = (W / 2) / tan(hfov / 2)``, principal point at the image centre
``((W - 1) / 2, (H - 1) / 2)``, no distortion; pixel (u, v) looks along
``((u - cx) / fx, (v - cy) / fy, 1)``. Mounted looking forward (optical z = body x, x = body y,
y = body z), pitched up by ``pitch_deg``, at ``offset_frd_m``.

Grey level of a pixel: ``texture(u, v) * shade(surface) / (1 + (d / falloff)^2) * exp(g(t))``
plus Gaussian read noise (std ``noise_sigma_dn``, drawn per pixel from a table of 65,536 normal
quantiles by a uniform 16-bit index), clipped to 0-255; ``background`` where nothing is hit within
``max_range_m`` (surface code 0, infinite range). ``g`` (log exposure gain) is a stationary Ornstein-Uhlenbeck process (std
``exposure_sigma``, correlation time ``exposure_time_constant_s``) stepped at each frame's time.
The per-pixel ray directions are computed once; a frame is one matrix product, one cast of all
pixel rays from the camera centre (``caster.cast_from`` when the caster has it, the one-origin fast
path of ``autopilot_sim.world.raycast.Raycaster``, called directly on the caster's scene for a
``Raycaster`` and a rotation matrix; else ``caster.cast``), one texture lookup and a few array
operations. The same generator seed gives the same frames. Making a camera warms the
process's allocator once (:func:`warm_allocator`), so that frames reuse heap memory.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from typing import Callable

import numpy as np
from scipy.special import ndtri

from autopilot_sim.sensors.config import CameraConfig
from autopilot_sim.sensors.laser import RayCaster
from autopilot_sim.world.camera_cast import cast_one_origin
from autopilot_sim.world.cast_scene import CastScene
from autopilot_sim.world.ray_hits import Rays
from floorhop.geometry import R_BODY_OPTICAL, euler_to_rot

log = logging.getLogger(__name__)

TextureFn = Callable[[np.ndarray, np.ndarray, np.ndarray, int], np.ndarray]

_NED_TO_XYE = np.array([[1.0], [1.0], [-1.0]])  # row factors: NED (x, y, z) -> plan x, y, elevation
NOISE_LEVELS = 1 << 16  # quantiles of the read-noise table (drawn with uint16)
# one allocation of this size, freed at once, when a camera is made (glibc adapts its thresholds
# to freed blocks up to 32 MB)
WARM_BYTES = (32 << 20) - (64 << 10)


def warm_allocator(nbytes: int = WARM_BYTES) -> None:
    """Allocate ``nbytes`` (untouched) and free them: with glibc's malloc, freeing a block that
    large raises its dynamic mmap and trim thresholds, so that the frame's arrays (0.1-1 MB each,
    a few tens of MB in all) are then carved from a heap that is kept between frames instead of
    fresh pages faulted in and handed back every frame (measured: a frame's cast 13.9 -> 8.3 ms
    CPU on a loaded 2-core machine). Process-wide, once; no effect on any result, and a no-op
    with other allocators."""
    np.empty(int(nbytes), dtype=np.uint8)


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics (px) for ROS CameraInfo (``K = [fx 0 cx; 0 fy cy; 0 0 1]``, no distortion)."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


def pinhole_intrinsics(cfg: CameraConfig) -> CameraIntrinsics:
    f = 0.5 * cfg.width_px / math.tan(math.radians(cfg.hfov_deg) / 2.0)
    return CameraIntrinsics(cfg.width_px, cfg.height_px, f, f, (cfg.width_px - 1) / 2.0, (cfg.height_px - 1) / 2.0)


def pixel_rays_optical(intr: CameraIntrinsics) -> np.ndarray:
    """Unit ray direction of every pixel, row-major (H * W, 3), in the optical frame."""
    u, v = np.meshgrid(np.arange(intr.width, dtype=float), np.arange(intr.height, dtype=float))
    d = np.stack([(u - intr.cx) / intr.fx, (v - intr.cy) / intr.fy, np.ones_like(u)], axis=-1).reshape(-1, 3)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


class Camera:
    """``render(t_s, position_ned, R_world_body)`` -> uint8 (H, W) image at simulated time t_s.

    ``caster.cast_from(origin_ned (3,), dirs_ned (N, 3), max_range_m)`` (or ``caster.cast`` with
    the same arguments when it has no ``cast_from``) gives the hits;
    ``texture_fn(texture_index, u_m, v_m, seed)`` their grey levels (0-255), with
    ``texture_seed`` the building's texture seed (default: ``caster.building.seed`` when the
    caster has a building, else 0).
    """

    def __init__(self, cfg: CameraConfig, caster: RayCaster, texture_fn: TextureFn, rng: np.random.Generator,
                 texture_seed: int | None = None):
        self.cfg = cfg
        self.caster = caster
        self._cast = getattr(caster, "cast_from", None) or caster.cast  # rays share the camera centre
        # a Raycaster's scene: its one-origin path is called directly (the same hits as cast_from)
        scene = getattr(caster, "scene", None) if hasattr(caster, "cast_from") else None
        self._scene = scene if isinstance(scene, CastScene) else None
        self.texture_fn = texture_fn
        if texture_seed is None:
            texture_seed = getattr(getattr(caster, "building", None), "seed", 0)
        self.texture_seed = int(texture_seed)
        self._rng = rng
        self.period_s = 1.0 / cfg.rate_hz
        self.intrinsics = pinhole_intrinsics(cfg)
        self.R_body_cam = euler_to_rot(0.0, math.radians(cfg.pitch_deg), 0.0) @ R_BODY_OPTICAL
        self.offset_frd_m = np.asarray(cfg.offset_frd_m, dtype=float)
        # the per-pixel rays in the body frame, once: a frame only rotates them into the world
        self._rays_body = pixel_rays_optical(self.intrinsics) @ np.ascontiguousarray(self.R_body_cam.T)
        # cast in column order, bottom to top (for a level camera: azimuth, then elevation,
        # increasing: the one-origin caster's sort then finds its input nearly sorted), as (3, N)
        # rows so that R @ rays gives contiguous x, y, z columns; the image is put back in rows
        W, H = self.intrinsics.width, self.intrinsics.height
        order = (np.arange(H)[::-1][None, :] * W + np.arange(W)[:, None]).ravel()
        self._rays_cast = np.ascontiguousarray(self._rays_body[order].T)
        self._to_image = np.argsort(order)
        self._shade = np.array([0.0, cfg.shade_wall, cfg.shade_floor, cfg.shade_ceiling, cfg.shade_obstacle], dtype=np.float32)
        self._background = np.array([255.0 * cfg.background, 0.0, 0.0, 0.0, 0.0], dtype=np.float32)
        self._inv_falloff2 = np.float32(1.0 / cfg.falloff_m**2)
        # read noise: N(0, sigma^2) by inverse CDF, sigma times the 65,536 quantiles of the
        # standard normal at (k + 1/2) / 65,536 (|x| <= 4.3 sigma), picked by uniform 16-bit draws
        # (a fifth of the cost of standard_normal per pixel)
        q = (np.arange(NOISE_LEVELS) + 0.5) / NOISE_LEVELS
        self._noise_dn = (cfg.noise_sigma_dn * ndtri(q)).astype(np.float32)
        self.log_gain = cfg.exposure_sigma * float(rng.standard_normal())  # start in the stationary law
        self._t_last: float | None = None
        warm_allocator()

    def _step_exposure(self, t_s: float) -> float:
        if self._t_last is not None:
            if t_s < self._t_last:
                raise ValueError(f"Camera.render: time went backwards ({t_s} < {self._t_last})")
            phi = math.exp(-(t_s - self._t_last) / self.cfg.exposure_time_constant_s)
            self.log_gain = phi * self.log_gain + self.cfg.exposure_sigma * math.sqrt(1.0 - phi * phi) * float(self._rng.standard_normal())
        self._t_last = t_s
        return math.exp(self.log_gain)

    def render(self, t_s: float, position_ned, R_world_body) -> np.ndarray:
        """Grey image (H, W) uint8 seen from the body pose (position m NED, R body->world)."""
        p = np.asarray(position_ned, dtype=float)
        R = np.asarray(R_world_body, dtype=float)
        if p.shape != (3,) or R.shape != (3, 3):
            raise ValueError(f"Camera.render: expected position (3,) and R (3, 3), got {p.shape} and {R.shape}")
        cfg, intr = self.cfg, self.intrinsics
        gain = np.float32(self._step_exposure(float(t_s)))
        # (3, 3) @ (3, N), both C-contiguous: its transpose is an (N, 3) view whose columns are
        # contiguous (a transposed view as the right operand of a product is handed to
        # multithreaded OpenBLAS, measured 6x-500x slower here on a loaded 2-core machine)
        o = p + R @ self.offset_frd_m
        if self._scene is not None and np.abs(R.T @ R - np.eye(3)).max() <= 1e-13 and np.all(np.isfinite(o)):
            # a rotation: the rays stay unit vectors (what cast_from would check and find), so they
            # go to the one-origin path as they are, the elevation row negated in the product
            d = (_NED_TO_XYE * R) @ self._rays_cast
            rays = Rays(float(o[0]), float(o[1]), -float(o[2]), d[0], d[1], d[2])
            hits = cast_one_origin(self._scene, rays, float(cfg.max_range_m))
        else:
            dirs_ned = (np.ascontiguousarray(R) @ self._rays_cast).T
            hits = self._cast(o, dirs_ned, cfg.max_range_m)
        tex = np.asarray(self.texture_fn(hits.texture, hits.u_m, hits.v_m, self.texture_seed), dtype=np.float32)
        # no mask passes: where nothing is hit (surface 0) the range is inf and the shade 0, so the
        # shaded term is 0 / inf = 0 and the background comes from its own table
        d = np.asarray(hits.range_m).astype(np.float32)  # a copy: modified in place below
        d *= d
        d *= self._inv_falloff2
        d += np.float32(1.0)  # 1 + (d / falloff)^2
        surface = np.asarray(hits.surface, dtype=np.intp)
        img = self._shade.take(surface)
        img *= tex
        img /= d
        img += self._background.take(surface)
        img *= gain
        if cfg.noise_sigma_dn > 0:
            img += self._noise_dn.take(self._rng.integers(0, len(self._noise_dn), img.shape[0], dtype=np.uint16))
        img += np.float32(0.5)
        np.clip(img, 0.0, 255.0, out=img)
        return img.astype(np.uint8).take(self._to_image).reshape(intr.height, intr.width)
