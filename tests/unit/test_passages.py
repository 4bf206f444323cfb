"""Passages between floors learnt from the mirror beams and the vehicle's track
(companion/slam/passage_map.py), and how they reach the configuration space
(companion/planning/map_cspace.py, configuration_space.py): synthetic beams over a known slab
with a known hole."""

import math

import numpy as np
import pytest

from companion.planning.configuration_space import ConfigurationSpace, CSpaceConfig, FloorMap
from companion.planning.map_cspace import build_cspace, floor_maps, snapshot_layers
from companion.slam.multilayer_map import MultiLayerMap
from companion.slam.passage_map import MirrorBeams, MirrorSegments, PassageConfig, PassageMap, passage_map_of
from floorhop.laser_head import LaserHead

HEAD = LaserHead(beams=200, mirror_down=20, mirror_up=20)
CFG = PassageConfig(every_n_scans=1)  # every synthetic scan
FLOORS = [(0, 0.0), (1, 3.5)]
HOLE = (np.array([2.0, 1.0]), np.array([4.0, 2.5]))  # the slab of floor 1 is open over north 2..4, east 1..2.5
CEILING_0, CEILING_1 = 3.0, 6.5  # undersides: floor 0's ceiling (slab 0.5 m), floor 1's ceiling


def in_hole(xy, grow=0.0):
    xy = np.atleast_2d(xy)
    return np.all((xy >= HOLE[0] - grow) & (xy <= HOLE[1] + grow), axis=1)


def scan(pose, z, rng=None, noise_m=0.0, outliers=0.0, roll=0.0, pitch=0.0):
    """The ranges of HEAD in the building above: floor 0 at 0, floor 1's slab 3.0..3.5 m with
    the hole, ceilings at 3.0 and 6.5 m; the mirror beams ray-cast exactly (the few horizontal
    beams see nothing). ``outliers``: share of mirror beams replaced by a random range."""
    mb = MirrorBeams(HEAD)
    r = np.full(HEAD.beams, np.inf)
    idx = mb.idx
    # the level-frame direction of each mirror beam
    segs = mb.segments(np.where(np.isin(np.arange(HEAD.beams), idx), 1.0, np.inf), roll, pitch)
    d = segs.end_level_m - segs.start_level_m
    c, s = math.cos(pose[2]), math.sin(pose[2])
    dxy = d[:, :2] @ np.array([[c, s], [-s, c]])
    dz = -d[:, 2]  # up
    out = np.full(len(idx), np.inf)
    for h, faces_down in ((0.0, True), (3.5, True), (CEILING_0, False), (CEILING_1, False)):
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (h - z) / dz
        xy = np.asarray(pose[:2]) + t[:, None] * dxy
        hit = (t > 0) & ((dz < 0) == faces_down)
        if h in (3.5, CEILING_0):
            hit &= ~in_hole(xy)  # through the hole
        out = np.where(hit & (t < out), t, out)
    if rng is not None:
        out = out + rng.normal(0.0, noise_m, len(out))
        bad = rng.random(len(out)) < outliers
        out[bad] = rng.uniform(0.3, 9.0, bad.sum())
    r[idx] = out
    return r


def fly_lanes(pm, z, north_range, east_range, step=0.1, lanes=0.2, **kw):
    """Fly level at height ``z`` over a grid of lanes (along east), one scan every ``step``."""
    for n in np.arange(north_range[0], north_range[1] + 1e-9, lanes):
        for e in np.arange(east_range[0], east_range[1] + 1e-9, step):
            pose = np.array([n, e, 0.3])
            pm.update_scan(HEAD, scan(pose, z, **kw), 0.0, 0.0, pose, z, [_Layer(i, el) for i, el in FLOORS])


class _Layer:
    def __init__(self, i, e):
        self.id, self.elevation_m = i, e


def cells_xy(p, mask):
    return p.origin_xy_m + (np.argwhere(mask)[:, ::-1] + 0.5) * p.resolution_m


def test_mirror_segments_follow_the_tilt_analytically():
    mb = MirrorBeams(HEAD)
    r = np.full(HEAD.beams, np.inf)
    r[mb.idx] = 2.0
    level = mb.segments(r, 0.0, 0.0)
    assert level.down.sum() == 20 and (~level.down).sum() == 20
    assert np.allclose(level.end_level_m[level.down, 2], 2.0 * np.cos(np.radians(np.arange(20) - 9.5) * 0.25), atol=1e-9)
    assert np.all(np.hypot(*level.end_level_m[:, :2].T) < 2.0 * math.tan(math.radians(2.5)) + 1e-9)
    pitch = math.radians(10.0)
    tilted = mb.segments(r, 0.0, pitch)
    # a vertical beam (0, 0, r) under Ry(pitch) ends at (r sin(pitch), 0, r cos(pitch)) (mean over the fan)
    d = tilted.end_level_m[tilted.down]
    assert abs(d[:, 0].mean() - 2.0 * math.sin(pitch)) < 0.01 and abs(d[:, 2].mean() - 2.0 * math.cos(pitch)) < 0.01
    r[mb.idx[:5]] = np.nan
    assert len(mb.segments(r, 0.0, 0.0).down) == 35  # invalid beams are left out
    with pytest.raises(ValueError):
        mb.segments(np.ones(10), 0.0, 0.0)


def test_a_hole_seen_from_above_is_marked_and_its_foot_below():
    pm = PassageMap(CFG)
    fly_lanes(pm, 4.7, (1.0, 5.0), (0.0, 3.5))
    snap = pm.snapshot(FLOORS)
    assert set(snap) == {1}  # the lowest floor has no passage
    p = snap[1]
    xy = cells_xy(p, p.hole)
    assert in_hole(xy, grow=0.1).all()  # nothing marked outside the hole (but the fill)
    # the flown-over part of the hole is covered (lanes every 0.2 m, fans 0.4 m wide at 4.7 m)
    probe = np.stack(np.meshgrid(np.arange(2.2, 3.85, 0.1), np.arange(1.1, 2.45, 0.1)), axis=-1).reshape(-1, 2)
    assert p.at(p.hole, probe).mean() > 0.95
    assert not p.centres.any()  # the vehicle never crossed the floor's plane
    foot = pm.layer(0, 0.0)
    assert foot is not None and in_hole(cells_xy(foot, foot.foot), grow=0.1).all() and foot.foot.sum() > 0.8 * p.hole.sum()


def test_a_normal_floor_has_no_passage():
    pm = PassageMap(CFG)
    fly_lanes(pm, 4.7, (5.0, 8.0), (0.0, 3.0))  # over floor 1's slab, away from the hole
    fly_lanes(pm, 1.2, (5.0, 8.0), (0.0, 3.0))  # on floor 0 under the slab: the up beams see its underside
    assert pm.beams_used["open"] == 0 and pm.beams_used["closed"] > 1000
    assert pm.snapshot(FLOORS) == {}


def test_noise_and_stray_ranges_are_outvoted():
    rng = np.random.default_rng(3)
    pm = PassageMap(CFG)
    fly_lanes(pm, 4.7, (5.0, 8.0), (0.0, 3.0), rng=rng, noise_m=0.015, outliers=0.05)
    assert pm.beams_used["open"] > 0  # some stray long ranges looked like a hole
    p = pm.layer(1, 3.5)
    assert p is None or not p.hole.any()
    # the same noise over the hole: still found, still inside it
    fly_lanes(pm, 4.7, (1.0, 5.0), (0.0, 3.5), rng=rng, noise_m=0.015, outliers=0.05)
    p = pm.layer(1, 3.5)
    assert in_hole(cells_xy(p, p.hole), grow=0.1).all()
    probe = np.stack(np.meshgrid(np.arange(2.2, 3.85, 0.1), np.arange(1.1, 2.45, 0.1)), axis=-1).reshape(-1, 2)
    assert p.at(p.hole, probe).mean() > 0.9


def test_a_hole_seen_from_below_by_the_up_beams():
    pm = PassageMap(CFG)
    fly_lanes(pm, 1.2, (1.0, 5.0), (0.0, 3.5))
    p = pm.snapshot(FLOORS)[1]
    assert in_hole(cells_xy(p, p.hole), grow=0.1).all() and p.hole.sum() > 0.8 * (2.0 * 1.5 / 0.05 ** 2)


def test_the_vehicle_crossing_a_floor_plane_proves_a_passage_at_the_current_elevation():
    cfg = PassageConfig(vehicle_radius_m=0.35, centre_radius_m=0.1)
    pm = PassageMap(cfg)
    no_beams = MirrorSegments(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, bool))
    q = np.array([3.0, 1.8])
    for z in np.arange(1.2, 4.71, 0.02):  # a climb, drifting 10 cm east
        pm.update(no_beams, np.array([q[0], q[1] + 0.1 * (z - 1.2) / 3.5, 0.0]), z, [(0, 0.0), (1, 3.0)])
    assert pm.n_track == len(np.arange(1.2, 4.71, 0.06))  # a point once it moved 5 cm: every 3rd step of 2 cm
    # the floor was provisional (3.0, the ceiling) while climbing; its surface is at 3.5
    for elev in (3.0, 3.5):
        x = pm.crossings(elev)
        assert len(x) == 1 and np.allclose(x[0], [q[0], q[1] + 0.1 * (elev - 1.2) / 3.5], atol=0.01)
    p = pm.snapshot([(0, 0.0), (1, 3.5)])[1]
    c = pm.crossings(3.5)[0]
    d = np.hypot(*(cells_xy(p, p.hole) - c).T)
    assert d.max() <= 0.35 + 0.04 and p.hole.sum() == pytest.approx(math.pi * 0.35 ** 2 / 0.05 ** 2, rel=0.1)
    assert np.hypot(*(cells_xy(p, p.centres) - c).T).max() <= 0.1 + 0.04
    with pytest.raises(ValueError):
        pm.update(no_beams, np.array([np.nan, 0.0, 0.0]), 1.0, FLOORS)


def test_passage_centres_open_the_shaft_without_the_margin():
    res = 0.05
    occ = np.zeros((100, 100))  # 5 x 5 m, all free
    hole = np.zeros_like(occ, bool)
    hole[42:52, 42:52] = True  # 0.5 m square: too small for the 0.35 m passage margin ...
    centres = np.zeros_like(hole)
    centres[46:49, 46:49] = True  # ... but the vehicle's centre went through here
    cfg = CSpaceConfig(unknown_is_free=True)
    f0 = FloorMap(0.0, 3.0, occ, np.zeros(2), res)
    shaft = np.array([[2.4, 2.4, 3.2]])
    assert not ConfigurationSpace([f0, FloorMap(3.5, 3.0, occ, np.zeros(2), res, hole)], cfg).is_free(shaft)[0]
    cs = ConfigurationSpace([f0, FloorMap(3.5, 3.0, occ, np.zeros(2), res, hole, centres)], cfg)
    assert cs.is_free(shaft)[0] and not cs.is_free(np.array([[2.0, 2.0, 3.2]]))[0]
    assert cs.is_free(np.array([[2.0, 2.0, 1.2]]))[0]  # the flight bands are untouched


def test_snapshot_layers_carry_the_passages_into_the_common_grid():
    m = MultiLayerMap(0.05)
    for e in (0.0, 3.5):
        g = m.add_layer(e).grid
        g.ensure_contains(np.array([-1.0, -1.0]), np.array([7.0, 5.0]))
        g.log_odds[:] = -2.0  # observed free
    assert snapshot_layers(m)[1].passage is None  # nothing learnt: no passage

    class Hook:  # a SLAM hook with its map
        map = m
        localise_only = False

    pm = passage_map_of(Hook())
    assert pm is m.passages and passage_map_of(Hook()) is pm
    assert passage_map_of(type("Loc", (), {"map": m, "localise_only": True})()) is None
    fly_lanes(pm, 4.7, (1.0, 5.0), (0.0, 3.5))
    snaps = snapshot_layers(m)
    assert snaps[0].passage is None and snaps[1].passage is not None
    fm = floor_maps(snaps)
    assert fm[0].passage is None and fm[1].passage.shape == fm[1].occupancy.shape
    xy = fm[1].origin_xy_m + (np.argwhere(fm[1].passage)[:, ::-1] + 0.5) * fm[1].resolution_m
    assert in_hole(xy, grow=0.1).all() and fm[1].passage.sum() == snaps[1].passage.hole.sum()
    cs = build_cspace(snaps, cover_xy_m=np.array([[3.0, 1.75]]))
    assert cs.is_free(np.array([[3.0, 1.75, 3.2]]))[0]  # the shaft above the hole's middle
    assert not cs.is_free(np.array([[6.0, 1.75, 3.2]]))[0]  # the slab elsewhere
