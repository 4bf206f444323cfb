"""The learnt passages between floors saved with the map (companion/slam/map_file.py,
``passages.yaml``) and loaded back for a localisation-only flight: the same evidence, the same
holes, the same passage cells in the planner's configuration space; old map directories load
without passages, broken passage files are refused with file, line and reason."""

import math
import re

import numpy as np
import pytest
import yaml

from companion.planning.map_cspace import build_cspace, floor_maps, snapshot_layers
from companion.slam import map_file
from companion.slam.map_file import INDEX_NAME, PASSAGES_NAME, load_map, save_map
from companion.slam.multilayer_map import MultiLayerMap
from companion.slam.online_slam import OnlineSlam
from companion.slam.passage_map import MirrorSegments, PassageConfig, PassageMap, passage_map_of
from floorhop.errors import ConfigError

HOLE = (np.array([2.0, 1.0]), np.array([4.0, 2.5]))  # floor 1's slab (3.5 m) is open over north 2..4, east 1..2.5
ROOF_HOLE = (np.array([6.0, 0.5]), np.array([7.0, 1.5]))  # the slab over floor 1 (underside 6.5 m) is open here
CFG = PassageConfig(ceiling_min_beams=50, min_open_hits=2)
CLIMB_XY = np.array([3.0, 1.75])


def _inside(xy, box):
    return np.all((xy >= box[0]) & (xy <= box[1]), axis=1)


def _fan(z, xy, down):
    """A 5 x 5 fan of nearly vertical beams (level frame, from the body origin) at height ``z``
    over ``xy``: down beams end on the floor under them (floor 0 through the hole, else floor 1's
    surface at 3.5 m), up beams on the underside at 6.5 m (through its hole: 10 m)."""
    off = np.stack(np.meshgrid(np.linspace(-0.125, 0.125, 5), np.linspace(-0.125, 0.125, 5)), -1).reshape(-1, 2)
    at = xy + off  # yaw 0: level x, y = north, east
    if down:
        stop_up = np.where(_inside(at, HOLE), 0.0, 3.5)
    else:
        stop_up = np.where(_inside(at, ROOF_HOLE), 10.0, 6.5)
    end = np.column_stack([off, z - stop_up])  # z down in the level frame
    return MirrorSegments(np.zeros((len(off), 3)), end, np.full(len(off), down))


def _learn(pm, floors):
    """Fly over floor 1 (down and up fans), then climb from floor 0 through the hole."""
    for n in np.arange(1.0, 7.51, 0.125):
        for e in np.arange(0.0, 3.01, 0.125):
            for down in (True, False):
                pm.update(_fan(4.7, np.array([n, e]), down), np.array([n, e, 0.0]), 4.7, floors)
    none = MirrorSegments(np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0, bool))
    for z in np.arange(1.2, 4.71, 0.02):
        pm.update(none, np.array([*CLIMB_XY, 0.0]), z, floors)


@pytest.fixture(scope="module")
def learnt():
    """A live map whose layer ids are not the floor order (floor 1 opened first, id 0), free
    where flown, with its learnt passages attached as the pipeline's hook attaches them."""
    m = MultiLayerMap(0.05)
    for e in (3.5, 0.0):
        g = m.add_layer(e).grid
        g.ensure_contains(np.array([-1.0, -1.0]), np.array([9.0, 4.0]))
        g.log_odds[:] = -2.0  # observed free
    hook = type("Hook", (), {"map": m, "localise_only": False})()
    pm = passage_map_of(hook, CFG)
    assert pm is m.passages
    _learn(pm, [(1, 0.0), (0, 3.5)])
    return m, pm


def _loaded_id(loaded, elevation_m):
    return loaded.layers.layer_at_elevation(elevation_m).id


def test_round_trip_keeps_the_evidence_and_the_holes(tmp_path, learnt):
    m, pm = learnt
    paths = save_map(tmp_path, m, stamp_s=42.0)
    assert (tmp_path / PASSAGES_NAME) in paths and paths[-1] == tmp_path / INDEX_NAME
    assert yaml.safe_load((tmp_path / INDEX_NAME).read_text())["passages"] == PASSAGES_NAME
    loaded = load_map(tmp_path)
    lp = loaded.passages
    assert lp is loaded.layers.passages and lp.frozen and not pm.frozen
    # saved ids (1: 0 m, 0: 3.5 m) are renamed to the loaded layers' (0: 0 m, 1: 3.5 m)
    rename = {1: _loaded_id(loaded, 0.0), 0: _loaded_id(loaded, 3.5)}
    assert rename == {1: 0, 0: 1}
    a, b = pm.evidence(), lp.evidence()
    assert b.config == a.config and b.beams_used == a.beams_used and a.beams_used["open"] > 0
    assert a.track.shape[0] > 50 and np.array_equal(a.track, b.track)
    for name in ("counts", "pending"):
        ga, gb = getattr(a, name), getattr(b, name)
        assert ga and {rename[k] for k in ga} == set(gb)
        for k, (origin, n) in ga.items():
            assert np.array_equal(gb[rename[k]][0], origin) and np.array_equal(gb[rename[k]][1], n) and n.sum() > 0
    assert set(b.ceiling_hist) == {rename[k] for k in a.ceiling_hist}
    for k, h in a.ceiling_hist.items():
        assert np.array_equal(b.ceiling_hist[rename[k]], h)
    # the holes the planner is given, at the same elevations: cell for cell
    before = pm.snapshot([(1, 0.0), (0, 3.5)])
    after = lp.snapshot([(l.id, l.elevation_m) for l in loaded.layers.layers])
    assert set(before) == {0} and set(after) == {1}
    p, q = before[0], after[1]
    assert np.array_equal(p.origin_xy_m, q.origin_xy_m) and p.resolution_m == q.resolution_m
    for mask in ("hole", "centres", "foot"):
        assert np.array_equal(getattr(p, mask), getattr(q, mask))
    hole_xy = p.origin_xy_m + (np.argwhere(p.hole)[:, ::-1] + 0.5) * p.resolution_m
    assert _inside(hole_xy, (HOLE[0] - 0.15, HOLE[1] + 0.15)).all() and p.hole.sum() > 0.8 * (2.0 * 1.5 / 0.05 ** 2)
    assert p.centres.any()
    assert pm.ceiling(0, 3.5) == pytest.approx(lp.ceiling(1, 3.5)) == pytest.approx(6.5, abs=0.05)
    foot = lp.layer(0, 0.0)
    assert np.array_equal(foot.foot, pm.layer(1, 0.0).foot) and foot.foot.any()


def test_the_loaded_map_gives_the_planner_the_same_passage_cells(tmp_path, learnt):
    m, pm = learnt
    save_map(tmp_path, m)
    loaded = load_map(tmp_path)
    slam = OnlineSlam(layers=loaded.layers, localise_only=True)  # what the app builds for slam.map_file
    assert passage_map_of(slam) is loaded.passages  # the localisation-only hook gets the loaded passages
    cover = np.array([[3.0, 1.75], [6.5, 1.0]])
    fm_live, fm_loaded = floor_maps(snapshot_layers(m), cover_xy_m=cover), floor_maps(snapshot_layers(slam.map), cover_xy_m=cover)
    assert [f.elevation_m for f in fm_live] == [f.elevation_m for f in fm_loaded] == [0.0, 3.5]
    assert fm_loaded[0].passage is None
    for a, b in zip(fm_live[1:], fm_loaded[1:]):
        assert np.array_equal(a.origin_xy_m, b.origin_xy_m)
        assert b.passage is not None and b.passage.sum() > 1000 and np.array_equal(a.passage, b.passage)
        assert b.passage_centres.any() and np.array_equal(a.passage_centres, b.passage_centres)
    # the shaft the vehicle climbed is free inside the slab; the slab beside the hole is not
    shaft, slab = np.array([[*CLIMB_XY, 3.2]]), np.array([[3.0, 3.5, 3.2]])
    for mp in (m, slam.map):
        cs = build_cspace(snapshot_layers(mp), cover_xy_m=cover)
        assert cs.is_free(shaft)[0] and not cs.is_free(slab)[0]
    # and the provisional floor over the top layer, from the up beams through the roof's hole
    live = floor_maps(snapshot_layers(m), cover_xy_m=cover, goal_up_m=8.0)
    again = floor_maps(snapshot_layers(slam.map), cover_xy_m=cover, goal_up_m=8.0)
    assert len(live) == len(again) == 3 and live[2].elevation_m == pytest.approx(again[2].elevation_m)
    assert again[2].passage.any() and np.array_equal(live[2].passage, again[2].passage)


def test_loaded_passages_learn_nothing(tmp_path, learnt):
    m, pm = learnt
    save_map(tmp_path, m)
    lp = load_map(tmp_path).passages
    before = lp.evidence()
    got = lp.update(_fan(4.7, np.array([2.5, 1.5]), True), np.array([2.5, 1.5, 0.0]), 4.7, [(0, 0.0), (1, 3.5)])
    assert got == {"open": 0, "closed": 0, "foot": 0}
    after = lp.evidence()
    assert np.array_equal(before.track, after.track) and after.beams_used == before.beams_used
    assert all(np.array_equal(before.counts[k][1], after.counts[k][1]) for k in before.counts)
    # a localising hook on a map whose passages were learnt, not loaded, gets none (as before)
    assert passage_map_of(type("Loc", (), {"map": m, "localise_only": True})()) is None


def test_an_old_map_directory_loads_without_passages(tmp_path, learnt):
    m, pm = learnt
    del m.passages  # a map saved before passages existed (or by a hook without them)
    try:
        paths = save_map(tmp_path, m)
    finally:
        m.passages = pm
    assert not (tmp_path / PASSAGES_NAME).exists() and len(paths) == 5
    assert "passages" not in yaml.safe_load((tmp_path / INDEX_NAME).read_text())
    loaded = load_map(tmp_path)
    assert loaded.passages is None and getattr(loaded.layers, "passages", None) is None
    assert len(loaded.layers) == 2 and all(s.passage is None for s in snapshot_layers(loaded.layers))
    assert passage_map_of(OnlineSlam(layers=loaded.layers, localise_only=True)) is None
    # an index without the key next to a stray passages file: the index decides
    save_map(tmp_path, m)
    idx = yaml.safe_load((tmp_path / INDEX_NAME).read_text())
    del idx["passages"]
    (tmp_path / INDEX_NAME).write_text(yaml.safe_dump(idx, sort_keys=False))
    assert load_map(tmp_path).passages is None


def test_a_save_without_the_passages_keeps_the_earlier_file(tmp_path, learnt):
    """The companion writes the passages with every 6th map save only: the saves between keep
    the file of the last one and the index still names it; before any, there is none."""
    m, pm = learnt
    save_map(tmp_path / "a", m, write_passages=False)
    assert not (tmp_path / "a" / PASSAGES_NAME).exists()
    assert "passages" not in yaml.safe_load((tmp_path / "a" / INDEX_NAME).read_text())
    save_map(tmp_path, m, stamp_s=1.0)
    before = (tmp_path / PASSAGES_NAME).read_bytes()
    paths = save_map(tmp_path, m, stamp_s=2.0, write_passages=False)
    assert (tmp_path / PASSAGES_NAME) not in paths and (tmp_path / PASSAGES_NAME).read_bytes() == before
    assert yaml.safe_load((tmp_path / INDEX_NAME).read_text())["passages"] == PASSAGES_NAME
    assert load_map(tmp_path).passages is not None


def _redump(text: str, edit) -> str:
    d = yaml.safe_load(text)
    edit(d)
    return yaml.safe_dump(d, sort_keys=False)


def _line_of(text: str, pattern: str) -> int:
    for i, line in enumerate(text.splitlines(), 1):
        if re.search(pattern, line):
            return i
    raise AssertionError(pattern)


def _refused(d, match):
    with pytest.raises(ConfigError, match=match) as e:
        load_map(d)
    return str(e.value)


@pytest.mark.parametrize("edit,line_pattern,reason", [
    (lambda t: t.replace("floorhop-passages-1", "floorhop-passages-9"), r"^format:", "'format' must be"),
    (lambda t: t.replace("min_open_hits: 2", "min_open_hits: 0"), r"^  min_open_hits:", "config.min_open_hits"),
    (lambda t: t.replace("  min_cells: 4\n", "  min_cells: 4\n  bogus: 1\n"), r"^  bogus:", "config.bogus"),
    (lambda t: re.sub(r"(zlib_base64: \S{20})", r"\1.-.", t, count=1), r"zlib_base64: \S{20}\.-\.", "not zlib\\+base64"),
    (lambda t: re.sub(r"shape:\n(\s*)- 4\n", r"shape:\n\1- 3\n", t, count=1), r"zlib_base64:", "bytes, shape \\[3, "),
    (lambda t: t.replace("elevation_m: 3.5", "elevation_m: 7.5", 1), r"elevation_m: 7.5", "another map"),
    (lambda t: t.replace("- layer: 0\n", "- layer: zero\n", 1), r"- layer: zero", "integer 'layer'"),
    (lambda t: t.replace("channels:", "channels: [", 1), None, "not valid YAML"),
    (lambda t: re.sub(r"dtype: u?int\d+", "dtype: float32", t, count=1), r"dtype: float32", "dtype must be one of"),
    (lambda t: _redump(t, lambda d: d["layers"][0].__setitem__("counts", map_file._blob(np.ones((3, 2, 2)), "int32"))),
     r"dtype: int32", "4 channels"),
    (lambda t: _redump(t, lambda d: d["layers"][0].__setitem__("origin", [0.012, 0.0])), r"^  - 0.012", "not on the 0.05 m cells"),
    (lambda t: t.replace("- foot\n- up", "- up\n- foot", 1), r"^- open", "'channels' must be"),
])
def test_a_broken_passages_file_is_refused_with_file_line_and_reason(tmp_path, learnt, edit, line_pattern, reason):
    m, _ = learnt
    save_map(tmp_path, m)
    f = tmp_path / PASSAGES_NAME
    text = edit(f.read_text())
    assert text != f.read_text()
    f.write_text(text)
    others = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.name != PASSAGES_NAME}
    msg = _refused(tmp_path, reason)
    assert msg.startswith(f"{f}: line ")
    if line_pattern is not None:
        want = _line_of(text, line_pattern)
        got = int(re.match(rf"{re.escape(str(f))}: line (\d+):", msg).group(1))
        assert got == want, (msg, want)
    assert {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.name != PASSAGES_NAME} == others  # nothing else touched


def test_a_missing_or_misnamed_passages_file_is_refused(tmp_path, learnt):
    m, _ = learnt
    save_map(tmp_path, m)
    (tmp_path / PASSAGES_NAME).unlink()
    _refused(tmp_path, f"{PASSAGES_NAME}: cannot read")
    idx_text = (tmp_path / INDEX_NAME).read_text().replace(f"passages: {PASSAGES_NAME}", "passages: 7")
    (tmp_path / INDEX_NAME).write_text(idx_text)
    msg = _refused(tmp_path, "'passages' must name the passages file")
    assert f"line {_line_of(idx_text, r'^passages:')}:" in msg


def test_a_failed_passages_write_leaves_the_previous_map_intact(tmp_path, learnt, monkeypatch):
    m, pm = learnt
    save_map(tmp_path, m, stamp_s=1.0)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    real = map_file.write_atomic

    def failing(path, data):
        if path.name == PASSAGES_NAME:
            raise OSError(28, "No space left on device")
        real(path, data)

    monkeypatch.setattr(map_file, "write_atomic", failing)
    with pytest.raises(OSError):
        save_map(tmp_path, m, stamp_s=2.0)
    after = {p.name: p.read_bytes() for p in tmp_path.iterdir()}
    assert after[INDEX_NAME] == before[INDEX_NAME] and after[PASSAGES_NAME] == before[PASSAGES_NAME]
    assert not [n for n in after if n.endswith(".tmp")]
    assert load_map(tmp_path).passages is not None


def test_evidence_with_inconsistent_arrays_is_refused(learnt):
    _, pm = learnt
    ev = pm.evidence()
    ok = PassageMap.from_evidence(ev)
    assert not ok.frozen and ok.n_track == pm.n_track
    lid = next(iter(ev.counts))
    for bad in (lambda e: e.counts.__setitem__(lid, (e.counts[lid][0] + 0.012, e.counts[lid][1])),
                lambda e: e.counts.__setitem__(lid, (e.counts[lid][0], e.counts[lid][1][:3])),
                lambda e: setattr(e, "track", e.track[:, :2]),
                lambda e: e.ceiling_hist.__setitem__(lid, np.zeros(7, np.int64))):
        e = pm.evidence()
        bad(e)
        with pytest.raises(ValueError):
            PassageMap.from_evidence(e)
    assert math.isfinite(ok.ceiling(0, 3.5))
