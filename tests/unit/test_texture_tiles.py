"""Textures on the 1 cm texel lattice (cached tiles) against the procedural textures at texel
centres; the bounded cache gives the same values as an unbounded one; the 32-bit hash wraps
modulo 2^32 exactly as a pure-integer reference, without overflow warnings."""

import warnings

import numpy as np
import pytest

from autopilot_sim.world.texture_hash import hash32
from autopilot_sim.world.texture_tiles import TEXEL_M, TextureTiles
from autopilot_sim.world.textures import TEXTURE_INDEX as T, TEXTURE_NAMES, procedural_intensity, texture_intensity


def centres(x):
    return (np.floor(x / TEXEL_M) + 0.5) * TEXEL_M


def test_lattice_values_are_the_procedural_values_at_texel_centres():
    rng = np.random.default_rng(2)
    idx = rng.integers(-1, len(TEXTURE_NAMES), 6000)
    u, v = rng.uniform(-12.0, 30.0, 6000), rng.uniform(-1.0, 8.0, 6000)
    got = texture_intensity(idx, u, v, 11)
    assert got.dtype == np.uint8 and np.all(got[idx < 0] == 0)
    assert np.array_equal(got, procedural_intensity(idx, centres(u), centres(v), 11))
    # a texel is one value; the next texel along u is evaluated at its own centre
    idx1 = np.full(3, T["sign_2"])
    base = np.array([0.4231, 1.0001])
    a = texture_intensity(idx1, np.array([base[0], base[0] + 0.004, base[0] + 0.01]), np.full(3, base[1]), 3)
    assert a[0] == a[1] == procedural_intensity(idx1[:1], centres(base[:1]), centres(base[1:]), 3)[0]
    assert a[2] == procedural_intensity(idx1[:1], centres(base[:1] + 0.01), centres(base[1:]), 3)[0]


def test_a_small_cache_gives_the_same_values():
    def evaluate(index, u, v, seed):
        return procedural_intensity(np.full(len(u), index), u, v, seed)

    small, big = TextureTiles(evaluate, max_texels=256 * 40), TextureTiles(evaluate)
    rng = np.random.default_rng(5)
    for _ in range(25):
        k = int(rng.integers(len(TEXTURE_NAMES)))
        u0, v0 = rng.uniform(-50, 50, 2)
        u, v = u0 + rng.uniform(0, 0.4, 3000), v0 + rng.uniform(0, 0.4, 3000)  # enough samples to make tiles
        a, b = small.sample(k, 7, u, v), big.sample(k, 7, u, v)
        assert np.array_equal(a, b)
        assert np.array_equal(a, procedural_intensity(np.full(3000, k), centres(u), centres(v), 7))
        assert small.tiles_cached <= small.max_tiles
    assert big.tiles_cached > small.max_tiles  # the small cache had to start again


def _fmix_ref(h: int) -> int:
    h ^= h >> 16
    h = (h * 0x85EBCA6B) & 0xFFFFFFFF
    h ^= h >> 13
    h = (h * 0xC2B2AE35) & 0xFFFFFFFF
    return h ^ (h >> 16)


def _hash_ref(*keys: int) -> int:
    h = 0x6A09E667
    for k in keys:
        h = _fmix_ref((((h ^ (k & 0xFFFFFFFF)) * 0x9E3779B1) + 0x7F4A7C15) & 0xFFFFFFFF)
    return h


@pytest.mark.parametrize("keys", [(0,), (11, 3), (2**32 - 1, 5), (-7, 2**33 + 9, 123456789), (2**31, -1)])
def test_hash_wraps_modulo_2_32_without_warnings(keys):
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # numpy's "overflow encountered in scalar multiply" would raise
        h = hash32(*keys)
        arr = hash32(*(np.array([k, k]) if abs(k) < 2**62 else k for k in keys))
    assert isinstance(h, int) and h == _hash_ref(*keys)
    assert arr.dtype == np.uint32 and np.all(arr == _hash_ref(*keys))


def test_textures_raise_no_warnings():
    rng = np.random.default_rng(0)
    idx = rng.integers(0, len(TEXTURE_NAMES), 3000)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        texture_intensity(idx, rng.uniform(-5, 5, 3000), rng.uniform(0, 3, 3000), 2**31 + 17)
        procedural_intensity(idx, rng.uniform(-5, 5, 3000), rng.uniform(0, 3, 3000), 4)


# ---- grid evaluation (tiles as row x column grids): the same values as point by point --------

from autopilot_sim.world import textures  # noqa: E402
from autopilot_sim.world.texture_hash import unit, value_noise  # noqa: E402
from autopilot_sim.world.textures import _family_grey  # noqa: E402


def grid_pages(rng, n):
    """A page table over tiles around random places (negative and far coordinates too) and n of
    its pages."""
    from autopilot_sim.world.texture_tiles import _Pages
    tu0, tv0 = int(rng.integers(-4000, 4000)), int(rng.integers(-50, 300))
    pages = _Pages(tu0, tu0 + 40, tv0, tv0 + 12)
    return pages, np.sort(rng.choice(pages.table.size, n, replace=False))


def test_grid_evaluation_of_every_texture_equals_point_evaluation():
    rng = np.random.default_rng(21)
    for index in range(len(TEXTURE_NAMES)):
        pages, hot = grid_pages(rng, 5)
        u_flat, v_flat = TextureTiles._tile_coords(pages, hot, TEXEL_M)
        u_rows, v_cols = TextureTiles._tile_axes(pages, hot, TEXEL_M)
        assert u_rows.shape == (5, 16, 1) and v_cols.shape == (5, 1, 16)
        assert np.array_equal(np.broadcast_to(u_rows, (5, 16, 16)).ravel(), u_flat)
        assert np.array_equal(np.broadcast_to(v_cols, (5, 16, 16)).ravel(), v_flat)
        grid = _family_grey(index, u_rows, v_cols, 9)
        assert grid.shape == (5 * 256,) and grid.dtype == np.uint8
        ref = procedural_intensity(np.full(len(u_flat), index), u_flat, v_flat, 9)
        assert np.array_equal(grid, ref), TEXTURE_NAMES[index]
        assert np.array_equal(_family_grey(index, u_flat, v_flat, 9), ref)


@pytest.mark.parametrize("scale", [0.01, 0.03, 0.05, 0.16, 0.35, 2.0])
def test_grid_value_noise_and_unit_equal_point_values(scale):
    """The lattice-gathered corners (small lattices) and the fallback (fine scales) give the
    values of the point-by-point hashes, at negative and far coordinates too."""
    rng = np.random.default_rng(int(scale * 100))
    x = (rng.integers(-10**6, 10**6, 7)[:, None] + np.arange(16)[None, :] * 0.01 / scale)[:, :, None]
    y = (rng.integers(-10**3, 10**3, 7)[:, None] + np.arange(16)[None, :] * 0.01 / scale)[:, None, :]
    xf, yf = np.broadcast_to(x, (7, 16, 16)).ravel(), np.broadcast_to(y, (7, 16, 16)).ravel()
    assert np.array_equal(value_noise(12345, x, y).ravel(), value_noise(12345, xf, yf))
    got = unit(77, np.floor(x), np.floor(y))
    assert np.array_equal(np.broadcast_to(got, (7, 16, 16)).ravel(), unit(77, np.floor(xf), np.floor(yf)))


def test_grid_tiles_give_the_values_of_point_tiles_call_after_call():
    """A grid-evaluating cache (fewer samples make a tile, cold tiles promoted) and the point
    cache of before, over the same sequence of calls, small and big caches: the same values."""
    def evaluate(index, u, v, seed):
        return procedural_intensity(np.full(len(u), index), u, v, seed)

    grid, grid_small = TextureTiles(_family_grey, grid=True), TextureTiles(_family_grey, max_texels=256 * 30, grid=True)
    flat = TextureTiles(evaluate)
    assert grid.min_samples < flat.min_samples
    rng = np.random.default_rng(8)
    for _ in range(30):
        k = int(rng.integers(len(TEXTURE_NAMES)))
        u0, v0 = rng.uniform(-40, 40, 2)
        n = int(rng.integers(1, 2500))
        spread = rng.uniform(0.05, 3.0)
        u, v = u0 + rng.uniform(0, spread, n), v0 + rng.uniform(0, spread, n)
        a, b, c = grid.sample(k, 5, u, v), grid_small.sample(k, 5, u, v), flat.sample(k, 5, u, v)
        assert np.array_equal(a, c) and np.array_equal(b, c)
        assert grid_small.tiles_cached <= grid_small.max_tiles
    assert grid.tiles_cached > flat.tiles_cached  # grids made more tiles from the same samples


def test_camera_frames_are_those_of_point_tiles_and_of_the_texel_centres():
    """Frames along a short turning flight (tiles met for the first time, then again), rendered
    with the grid tiles, with the point tiles of before (64 samples a tile, one evaluation for
    tiles and misses) and with the procedural textures at the texel centres: identical."""
    import math

    from autopilot_sim.sensors.camera import Camera
    from autopilot_sim.sensors.config import CameraConfig
    from autopilot_sim.world.building_file import load_building
    from autopilot_sim.world.raycast import Raycaster
    from floorhop.geometry import euler_to_rot

    b = load_building("lab")
    caster, cfg = Raycaster(b), CameraConfig()
    point_tiles = TextureTiles(lambda i, u, v, s: procedural_intensity(np.full(len(u), i), u, v, s))
    assert not point_tiles.grid and textures._TILES.grid

    def point_fn(idx, u, v, seed):
        out = np.zeros(len(idx), dtype=np.uint8)
        for t in np.unique(idx[idx >= 0]):
            sel = np.flatnonzero(idx == t)
            out[sel] = point_tiles.sample(int(t), seed, u[sel], v[sel])
        return out

    def centre_fn(idx, u, v, seed):
        return procedural_intensity(idx, centres(u), centres(v), seed)

    textures._TILES.clear()
    cams = [Camera(cfg, caster, fn, np.random.default_rng(4), texture_seed=b.seed)
            for fn in (texture_intensity, point_fn, centre_fn)]
    for k in range(8):
        t = 0.1 * k
        p, R = np.array([3.0 + 0.4 * t, 3.0, -1.2]), euler_to_rot(0.02, -0.03, 0.3 + 3.0 * t)
        a, b_, c = (cam.render(t, p, R) for cam in cams)
        assert np.array_equal(a, b_) and np.array_equal(a, c), k
        assert a.std() > 10
    assert textures._TILES.tiles_cached > 0
