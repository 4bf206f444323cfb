"""The few-ray fast path of ``Raycaster.cast`` (``scan_cast.cast_few`` and
``slab_cast.cast_slabs_few``: batches below ``FEW_RAYS``, as a laser scan) against the general path
(slab planes in elevation order, clusters tested in distance rounds: what large batches use) on
random rays in every shipped building: laser scans from one origin and swept, random directions
from one origin and from scattered ones, and steep rays (many quad pairs: the fall-back); and the
merged slab rasters against each surface's own raster."""

import math

import numpy as np
import pytest

import autopilot_sim.world.raycast as raycast
from autopilot_sim.world.building_file import list_buildings, load_building
from autopilot_sim.world.region_grid import RegionGridSet
from autopilot_sim.world.raycast import Raycaster

SHIPPED = sorted(list_buildings())


def laser_dirs(yaw: float, tilt: float = 0.0) -> np.ndarray:
    """A 1081-beam revolution (NED) with 20 beams fanned down and 20 up, tilted by ``tilt``."""
    a = np.radians(np.linspace(-135.0, 135.0, 1081)) + yaw
    d = np.stack([np.cos(a), np.sin(a), np.full_like(a, math.sin(tilt))], axis=1)
    fan = np.radians(np.linspace(-5, 5, 20))
    d[:20] = np.stack([np.sin(fan) * np.cos(yaw), np.sin(fan) * np.sin(yaw), np.cos(fan)], axis=1)
    d[-20:] = np.stack([np.sin(fan) * np.cos(yaw), np.sin(fan) * np.sin(yaw), -np.cos(fan)], axis=1)
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def random_batches(b, rng):
    """(name, origins, directions, max range) batches of rays inside and around the building."""
    lo, hi = b.bounds()
    out = []
    for k in range(4):
        o = np.array([rng.uniform(lo[0], hi[0]), rng.uniform(lo[1], hi[1]), -rng.uniform(0.2, hi[2] + 1.0)])
        yaw = rng.uniform(-math.pi, math.pi)
        out.append(("scan", o, laser_dirs(yaw), 30.0))
        out.append(("swept scan", o + rng.normal(0.0, 0.02, (1081, 3)), laser_dirs(yaw, rng.normal(0.0, 0.05)), 30.0))
        d = rng.standard_normal((400, 3))
        d[:, 2] *= rng.uniform(0.05, 1.0)
        out.append(("random", o, d / np.linalg.norm(d, axis=1, keepdims=True), float(rng.choice([5.0, 40.0]))))
        scattered = o + rng.uniform(-3.0, 3.0, (400, 3))
        out.append(("scattered", scattered, d / np.linalg.norm(d, axis=1, keepdims=True), 30.0))
        steep = rng.standard_normal((1500, 3)) * [0.2, 0.2, 1.0]
        out.append(("steep", o, steep / np.linalg.norm(steep, axis=1, keepdims=True), 40.0))
    return out


@pytest.mark.parametrize("name", SHIPPED)
def test_few_ray_path_equals_the_general_path(name, monkeypatch):
    b = load_building(name)
    rc = Raycaster(b)
    rng = np.random.default_rng(sum(name.encode()) + 7)
    for kind, o, d, max_range in random_batches(b, rng):
        assert len(d) < raycast.FEW_RAYS
        fast = rc.cast(o, d, max_range)
        with monkeypatch.context() as m:
            m.setattr(raycast, "FEW_RAYS", 0)  # every batch through the general path
            gen = rc.cast(o, d, max_range)
        fin = np.isfinite(gen.range_m)
        assert np.array_equal(np.isfinite(fast.range_m), fin), (name, kind)
        assert np.abs(fast.range_m[fin] - gen.range_m[fin]).max(initial=0.0) <= 1e-12, (name, kind)
        # the same surface, but for coincident faces (then the range is the same, either is right)
        same = (fast.surface == gen.surface) & (fast.texture == gen.texture)
        assert same.mean() >= 0.995, (name, kind, same.mean())
        s = same & fin
        assert np.allclose(fast.u_m[s], gen.u_m[s], rtol=0.0, atol=1e-9), (name, kind)
        assert np.allclose(fast.v_m[s], gen.v_m[s], rtol=0.0, atol=1e-9), (name, kind)


@pytest.mark.parametrize("name", SHIPPED)
def test_merged_slab_rasters_equal_each_raster(name):
    b = load_building(name)
    rc = Raycaster(b)
    grids = rc.scene.grids
    gs = RegionGridSet(grids)
    rng = np.random.default_rng(3)
    lo, hi = b.bounds()
    k = rng.integers(0, len(grids), 20000)
    x = rng.uniform(lo[0] - 2.0, hi[0] + 2.0, len(k))
    y = rng.uniform(lo[1] - 2.0, hi[1] + 2.0, len(k))
    # points on the outlines' vertices and edges too (boundary cells, exact test)
    for j, g in enumerate(grids):
        v = g.outline
        x = np.concatenate([x, v[:, 0], 0.5 * (v[:, 0] + np.roll(v[:, 0], -1))])
        y = np.concatenate([y, v[:, 1], 0.5 * (v[:, 1] + np.roll(v[:, 1], -1))])
        k = np.concatenate([k, np.full(2 * len(v), j)])
    got = gs.contains(k, x, y)
    want = np.zeros(len(k), dtype=bool)
    for j, g in enumerate(grids):
        s = np.flatnonzero(k == j)
        want[s] = g.contains(x[s], y[s])
    assert np.array_equal(got, want)
