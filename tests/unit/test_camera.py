"""Camera model against the real ray caster and textures on the shipped ``lab`` building (room
x in [0, 8], y in [0, 6], ceiling at 3 m; north wall x = 8 textured ``gallery_0``): pinhole
geometry and shading against analytic answers, the wall texture where expected, exposure
process, determinism per seed."""

import math

import numpy as np
import pytest

from autopilot_sim.sensors.camera import Camera, pinhole_intrinsics
from autopilot_sim.sensors.config import CameraConfig
from autopilot_sim.world.building_file import load_building
from autopilot_sim.world.raycast import Raycaster
from autopilot_sim.world.textures import TEXTURE_INDEX, texture_intensity

POS = np.array([4.0, 3.0, -1.5])  # mid-room, 1.5 m up, facing north: the north wall is 4 m ahead
EXACT = dict(noise_sigma_dn=0.0, exposure_sigma=0.0, offset_frd_m=(0.0, 0.0, 0.0))


@pytest.fixture(scope="module")
def world():
    b = load_building("lab")
    return b, Raycaster(b)


def flat_texture(idx, u, v, seed):
    return np.full(np.shape(idx), 100, dtype=np.uint8)


def test_intrinsics():
    i = pinhole_intrinsics(CameraConfig())
    assert (i.width, i.height) == (376, 240)
    assert i.fx == pytest.approx(188.0) and i.fy == pytest.approx(188.0)  # 90 deg over 376 px
    assert (i.cx, i.cy) == (187.5, 119.5)
    np.testing.assert_allclose(i.K, [[188.0, 0, 187.5], [0, 188.0, 119.5], [0, 0, 1]])


@pytest.mark.parametrize("pitch_deg", [0.0, 20.0])
def test_centre_column_sees_ceiling_wall_floor_with_distance_falloff(world, pitch_deg):
    b, caster = world
    cfg = CameraConfig(**EXACT, pitch_deg=pitch_deg, falloff_m=4.0, shade_wall=1.0, shade_floor=0.5, shade_ceiling=1.5)
    img = Camera(cfg, caster, flat_texture, np.random.default_rng(0)).render(0.0, POS, np.eye(3))
    intr = pinhole_intrinsics(cfg)
    p = math.radians(pitch_deg)
    z_ax, y_ax = np.array([math.cos(p), 0.0, -math.sin(p)]), np.array([math.sin(p), 0.0, math.cos(p)])
    u = 187
    checked = 0
    for v in range(intr.height):
        ray = z_ax + (v - intr.cy) / intr.fy * y_ax + np.array([0.0, (u - intr.cx) / intr.fx, 0.0])
        ray /= np.linalg.norm(ray)
        elev = lambda t: 1.5 - t * ray[2]  # noqa: E731
        t_wall = 4.0 / ray[0]
        if 0.02 < elev(t_wall) < 2.98:
            t, shade = t_wall, 1.0
        elif elev(t_wall) >= 3.02:
            t, shade = 1.5 / -ray[2], 1.5
        elif elev(t_wall) <= -0.02:
            t, shade = 1.5 / ray[2], 0.5
        else:
            continue  # within 2 cm of an edge
        expected = 100.0 * shade / (1.0 + (t / 4.0) ** 2)
        assert abs(int(img[v, u]) - expected) <= 0.6, f"row {v}: {img[v, u]} != {expected:.2f}"
        checked += 1
    assert checked > 230


def test_wall_texture_where_expected(world):
    b, caster = world
    cfg = CameraConfig(**EXACT, falloff_m=1e6)
    img = Camera(cfg, caster, texture_intensity, np.random.default_rng(0), texture_seed=b.seed).render(0.0, POS, np.eye(3))
    intr = pinhole_intrinsics(cfg)
    # rows/columns that see the north wall (4 m ahead, elevations 0.2-2.8 m, y 2.5-5.3 m)
    us, vs = np.meshgrid(np.arange(155, 296), np.arange(60, 180))  # right of the shelf (y 0.5-2.5, x 6.3-6.7)
    rays = np.stack([np.ones(us.size), (us.ravel() - intr.cx) / intr.fx, (vs.ravel() - intr.cy) / intr.fy], axis=1)
    rays /= np.linalg.norm(rays, axis=1, keepdims=True)
    hits = caster.cast(POS, rays, 40.0)
    assert np.all(hits.texture == TEXTURE_INDEX["gallery_0"]) and np.all(hits.surface == 1)
    np.testing.assert_allclose(hits.range_m * rays[:, 0], 4.0, atol=1e-6)
    expected = texture_intensity(hits.texture, hits.u_m, hits.v_m, b.seed).astype(int)
    region = img[60:180, 155:296].astype(int)
    assert np.abs(region.ravel() - expected).max() <= 1
    assert region.std() > 10.0  # a textured wall (poster), not a flat shade
    assert np.abs(np.fliplr(region).ravel() - expected).mean() > 5.0  # and not mirrored


def test_same_seed_same_frames_other_seed_differs(world):
    b, caster = world
    cfg = CameraConfig()

    def frames(seed):
        cam = Camera(cfg, caster, texture_intensity, np.random.default_rng(seed), texture_seed=b.seed)
        return [cam.render(k / 15.0, POS + [0.05 * k, 0, 0], np.eye(3)) for k in range(2)]

    a, a2, c = frames(7), frames(7), frames(8)
    assert all(np.array_equal(x, y) for x, y in zip(a, a2))
    assert all(x.dtype == np.uint8 and x.shape == (240, 376) for x in a)
    assert not np.array_equal(a[0], c[0])
    assert np.corrcoef(a[0].ravel(), c[0].ravel())[0, 1] > 0.95  # the same scene, other noise and exposure


def test_exposure_is_a_slow_stationary_process(world):
    _, caster = world
    tau, sigma, rate = 0.25, 0.1, 15.0
    cfg = CameraConfig(width_px=8, height_px=8, noise_sigma_dn=0.0, exposure_sigma=sigma, exposure_time_constant_s=tau, rate_hz=rate)
    cam = Camera(cfg, caster, flat_texture, np.random.default_rng(1))
    g, means = [], []
    for k in range(1500):
        means.append(cam.render(k / rate, POS, np.eye(3)).astype(float).mean())
        g.append(cam.log_gain)
    g = np.array(g)
    assert g.std() == pytest.approx(sigma, rel=0.15)
    assert np.corrcoef(g[1:], g[:-1])[0, 1] == pytest.approx(math.exp(-1.0 / (rate * tau)), abs=0.05)
    # image brightness follows the gain
    assert np.corrcoef(np.log(means), g)[0, 1] > 0.99


def test_default_texture_seed_is_the_buildings_and_bad_input(world):
    b, caster = world
    cam = Camera(CameraConfig(), caster, texture_intensity, np.random.default_rng(0))
    assert cam.texture_seed == b.seed == 11
    with pytest.raises(ValueError, match="position"):
        cam.render(0.0, np.zeros(2), np.eye(3))
    cam.render(1.0, POS, np.eye(3))
    with pytest.raises(ValueError, match="backwards"):
        cam.render(0.5, POS, np.eye(3))


def test_read_noise_is_gaussian_with_the_configured_sigma(world):
    """Read noise (drawn from a table of normal quantiles): zero mean, the configured std,
    normal tails, independent from pixel to pixel; measured on a flat grey scene (frames with and
    without noise differ by the noise, rounded)."""
    _, caster = world
    sigma = 3.0
    quiet = Camera(CameraConfig(**{**EXACT, "noise_sigma_dn": 0.0}), caster, flat_texture, np.random.default_rng(2))
    noisy = Camera(CameraConfig(**{**EXACT, "noise_sigma_dn": sigma}), caster, flat_texture, np.random.default_rng(2))
    ref = quiet.render(0.0, POS, np.eye(3)).astype(float)
    n = np.concatenate([(noisy.render(k / 15.0, POS, np.eye(3)).astype(float) - ref).ravel() for k in range(3)])
    ok = (ref.ravel() > 20) & (ref.ravel() < 235)  # away from clipping
    n = n.reshape(3, -1)[:, ok].ravel()
    assert abs(n.mean()) < 0.03
    # rounding the noisy value adds about 1/12 of a grey level squared
    assert n.std() == pytest.approx(math.sqrt(sigma**2 + 1.0 / 12.0), rel=0.02)
    # normal tails: |rounded difference| >= 7 where |noise| > 6.5 on average over the pixels'
    # fractional grey levels
    assert np.mean(np.abs(n) > 2.0 * sigma + 0.5) == pytest.approx(math.erfc((2.0 * sigma + 0.5) / (sigma * math.sqrt(2.0))), abs=0.004)
    assert abs(np.corrcoef(n[1:], n[:-1])[0, 1]) < 0.02
