"""Save/load time of passages.yaml next to the map it belongs to (baseline: save_map without passages)."""
import tempfile, time, pathlib
import numpy as np
from companion.slam.multilayer_map import MultiLayerMap
from companion.slam.passage_map import PassageMap, _Counts
from companion.slam.map_file import save_map, load_map, PASSAGES_NAME

def best(f, n=3):
    ts = []
    for _ in range(n):
        t = time.perf_counter(); f(); ts.append(time.perf_counter() - t)
    return min(ts)

rng = np.random.default_rng(0)
m = MultiLayerMap(0.05)
for e in (0.0, 3.5, 7.0):  # three 40 x 40 m floors
    g = m.add_layer(e).grid
    g.ensure_contains(np.array([-20.0, -20.0]), np.array([19.99, 19.99]))
    g.log_odds[:] = np.where(rng.random(g.log_odds.shape) < 0.1, 2.0, -2.0)
pm = PassageMap()
for lid in range(3):  # counts over 60 % of each floor's cells, a 2 x 3 m hole
    c = _Counts(0.05); c.origin = np.array([-20.0, -20.0]); n = np.zeros((4, 800, 800), np.int32)
    mask = rng.random((800, 800)) < 0.6
    n[1][mask] = rng.poisson(3, mask.sum()); n[0, 300:340, 300:360] = rng.poisson(5, (40, 60))
    c.n = n; pm.counts[lid] = c
ang = np.cumsum(rng.normal(0, 0.05, 200000))  # 10 km of track, a point every 5 cm
xy = np.cumsum(0.05 * np.column_stack([np.cos(ang), np.sin(ang)]), axis=0)
pm.track = np.column_stack([xy, 1.0 + 0.01 * np.sin(np.arange(200000) / 50)]); pm.n_track = 200000
d = pathlib.Path(tempfile.mkdtemp())
print(f"baseline save_map without passages: {best(lambda: save_map(d, m, passages=None)):.3f} s")
print(f"baseline load_map without passages: {best(lambda: load_map(d)):.3f} s")
m.passages = pm
print(f"save_map with passages (200k track points): {best(lambda: save_map(d, m)):.3f} s, passages.yaml {(d / PASSAGES_NAME).stat().st_size / 1e6:.1f} MB")
print(f"load_map with passages: {best(lambda: load_map(d)):.3f} s")
pm.n_track = 2000  # 100 m of track
print(f"save_map with passages (2k track points): {best(lambda: save_map(d, m)):.3f} s, passages.yaml {(d / PASSAGES_NAME).stat().st_size / 1e6:.1f} MB")
print(f"load_map with passages (2k track points): {best(lambda: load_map(d)):.3f} s")
