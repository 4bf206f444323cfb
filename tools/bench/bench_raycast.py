"""Benchmark of the world's ray caster (``autopilot_sim.world.raycast``) and textures.

Run: ``python -m tools.bench.bench_raycast [--world two_floor_loops] [--repeat N]``

Measures, on a building of about 500 wall segments (vertical panels; the count is printed):

- one 1081-beam laser revolution from a single origin (with 20 beams fanned up and 20 down as
  mirror-deflected beams are), ``Raycaster.cast`` (the few-ray path, :mod:`.scan_cast`) against a
  per-ray Python loop baseline (each ray tested against every primitive with numpy, no culling)
  and the general path (distance rounds, what scans took before) in the same run;
- the same scan swept from a moving vehicle (per-beam origins within 3 cm);
- a 376 x 240 camera frame (90,240 rays from one origin, in the column order the camera casts
  them): ``Raycaster.cast_from`` (the one-origin path), ``Raycaster.cast`` (the general path) and
  the per-ray loop baseline (timed on every 64th pixel and scaled to the frame);
- ``Raycaster.proximity`` (one point);
- ``texture_intensity`` on a camera frame of hits (texel tiles cached, and with an empty cache)
  against ``procedural_intensity`` (the per-pixel hash evaluation it replaces).

Figures are wall-clock milliseconds (median and 90th percentile) and the process CPU time
(median), which is less sensitive to other processes on a shared machine; the load average and a
reference operation's time are printed with them. The run checks that the fast paths agree with
the baselines.
"""

from __future__ import annotations

import argparse
import math
import os
import time

import numpy as np

from autopilot_sim.world.building import points_in_polygon, points_in_region
from autopilot_sim.world.building_file import load_building
from autopilot_sim.world import raycast
from autopilot_sim.world.raycast import Raycaster
from autopilot_sim.world import textures
from autopilot_sim.world.textures import procedural_intensity, texture_intensity

POSES = [  # (x, y, flight height above floor 0 (m), yaw rad): corridors, a crossing and a room
    (1.4, 10.0, 1.0, math.pi / 2),
    (32.0, 22.0, 1.0, 0.0),
    (20.0, 1.4, 1.2, 0.0),
    (6.0, 10.0, 1.0, math.pi / 2),
]


def scan_dirs(yaw: float) -> np.ndarray:
    a = np.radians(np.linspace(-135.0, 135.0, 1081)) + yaw
    d = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=1)
    fan = np.radians(np.linspace(-5, 5, 20))
    d[:20] = np.stack([np.sin(fan) * np.cos(yaw), np.sin(fan) * np.sin(yaw), np.cos(fan)], axis=1)  # down
    d[-20:] = np.stack([np.sin(fan) * np.cos(yaw), np.sin(fan) * np.sin(yaw), -np.cos(fan)], axis=1)  # up
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def camera_dirs(yaw: float, w: int = 376, h: int = 240, hfov_deg: float = 90.0) -> np.ndarray:
    """Unit pixel rays (N, 3) NED of a level camera, in the order ``Camera`` casts them (column
    by column, bottom to top), as an (N, 3) view of a (3, N) array (contiguous columns)."""
    f = (w / 2) / math.tan(math.radians(hfov_deg / 2))
    u, v = np.meshgrid(np.arange(w) - w / 2 + 0.5, np.arange(h)[::-1] - h / 2 + 0.5, indexing="ij")
    d = np.stack([np.full(u.shape, f), u, v], axis=-1).reshape(-1, 3)  # FRD, level camera
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    c, s = math.cos(yaw), math.sin(yaw)
    return (np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ np.ascontiguousarray(d.T)).T


def per_ray_loop(b, origin_ned, dirs_ned, max_range_m) -> np.ndarray:
    """Baseline: a Python loop over rays, each tested against every primitive (numpy over the
    primitives of each kind, no culling, no binning). Returns ranges (inf: no hit)."""
    p = b.panels
    e = p.b_xy - p.a_xy
    out = np.full(len(dirs_ned), np.inf)
    for i, dn in enumerate(dirs_ned):
        o = np.array([origin_ned[0], origin_ned[1], -origin_ned[2]])
        d = np.array([dn[0], dn[1], -dn[2]])
        best = math.inf
        rhs = p.a_xy - o[:2]
        det = -d[0] * e[:, 1] + d[1] * e[:, 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (-rhs[:, 0] * e[:, 1] + rhs[:, 1] * e[:, 0]) / det
            s = (d[0] * rhs[:, 1] - d[1] * rhs[:, 0]) / det
            z = o[2] + t * d[2]
            ok = (t > 1e-9) & (s >= 0) & (s <= 1) & (z >= p.z_lo_m) & (z <= p.z_hi_m)
        if ok.any() and t[ok].min() <= max_range_m:
            best = float(t[ok].min())
        if d[2] != 0:
            for surf in b.slabs:
                if surf.facing * d[2] < 0:
                    ts = (surf.z_m - o[2]) / d[2]
                    if 1e-9 < ts < best and ts <= max_range_m and points_in_region([o[0] + ts * d[0]], [o[1] + ts * d[1]], surf.outline, surf.holes)[0]:
                        best = ts
            q = b.hquads
            for k in range(len(q)):
                if q.facing[k] * d[2] < 0:
                    ts = (q.z_m[k] - o[2]) / d[2]
                    if 1e-9 < ts < best and ts <= max_range_m and points_in_polygon([o[0] + ts * d[0]], [o[1] + ts * d[1]], q.corners_xy[k])[0]:
                        best = ts
        out[i] = best
    return out


def timed(f, n: int) -> tuple[float, float, float]:
    """(median wall ms, p90 wall ms, median CPU ms) of n calls."""
    wall, cpu = [], []
    for _ in range(n):
        c0, t0 = time.process_time(), time.perf_counter()
        f()
        wall.append(time.perf_counter() - t0)
        cpu.append(time.process_time() - c0)
    return float(np.median(wall) * 1e3), float(np.percentile(wall, 90) * 1e3), float(np.median(cpu) * 1e3)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--world", default="two_floor_loops", help="building (name or path)")
    ap.add_argument("--repeat", type=int, default=100, help="timed calls per laser case")
    ap.add_argument("--camera-repeat", type=int, default=10, help="timed calls per camera case")
    args = ap.parse_args(argv)

    b = load_building(args.world)
    t0 = time.perf_counter()
    rc = Raycaster(b)
    print(f"building {b.name}: {len(b.panels)} wall segments (vertical panels), {len(b.hquads)} quads, "
          f"{len(b.slabs)} slabs; Raycaster built in {(time.perf_counter() - t0) * 1e3:.0f} ms")
    rng = np.random.default_rng(1)
    rows = []
    cases = [(np.array([x, y, -h]), yaw) for x, y, h, yaw in POSES]
    scans = [(o, scan_dirs(yaw)) for o, yaw in cases]
    cams = [(o, camera_dirs(yaw)) for o, yaw in cases]
    for o, d in scans + cams:  # warm up
        rc.cast(o, d, 30.0)

    def each(pairs, f):
        k = [0]

        def call():
            o, d = pairs[k[0] % len(pairs)]
            k[0] += 1
            f(o, d)
        return call

    rows.append(("1081-beam scan, one origin (vectorised cast)",) + timed(each(scans, lambda o, d: rc.cast(o, d, 30.0)), args.repeat))
    swept = [(o + rng.normal(0.0, 0.01, (1081, 3)), d) for o, d in scans]
    rows.append(("1081-beam scan, swept (per-beam origins)",) + timed(each(swept, lambda o, d: rc.cast(o, d, 30.0)), args.repeat))
    rows.append(("1081-beam scan, per-ray Python loop (baseline)",) + timed(each(scans, lambda o, d: per_ray_loop(b, o, d, 30.0)), 4))
    rows.append(("376x240 camera frame, `cast_from` (one-origin path)",) + timed(each(cams, lambda o, d: rc.cast_from(o, d, 40.0)), args.camera_repeat))
    rows.append(("376x240 camera frame, `cast` (general path)",) + timed(each(cams, lambda o, d: rc.cast(o, d, 40.0)), args.camera_repeat))
    sub = [(o, np.ascontiguousarray(d[::64])) for o, d in cams]
    k = 64.0 * len(cams[0][1]) / (64.0 * len(sub[0][1]))
    loop = timed(each(sub, lambda o, d: per_ray_loop(b, o, d, 40.0)), 4)
    rows.append(("376x240 camera frame, per-ray Python loop (baseline, 1/64 of the pixels x 64)",) + tuple(x * k for x in loop))
    pts = [o for o, _ in cases]
    rows.append(("proximity(p), one point",) + timed(each([(p, None) for p in pts], lambda o, d: rc.proximity(o)), 500))
    hits = [rc.cast_from(o, d, 40.0) for o, d in cams]
    tex_args = [(h, None) for h in hits]
    for _ in range(100):  # tiles are made once seen often enough: the cached case is a camera at rest
        for h, _ in tex_args:
            texture_intensity(h.texture, h.u_m, h.v_m, b.seed)
    rows.append(("texture_intensity on a camera frame of hits (tiles cached)",) + timed(
        each(tex_args, lambda h, _: texture_intensity(h.texture, h.u_m, h.v_m, b.seed)), args.camera_repeat))

    def cold(h, _):
        textures._TILES.clear()
        texture_intensity(h.texture, h.u_m, h.v_m, b.seed)
    rows.append(("texture_intensity, empty tile cache (first sight of the frame)",) + timed(each(tex_args, cold), 4))
    rows.append(("procedural_intensity on a camera frame of hits (baseline)",) + timed(
        each(tex_args, lambda h, _: procedural_intensity(h.texture, h.u_m, h.v_m, b.seed)), max(4, args.camera_repeat // 4)))

    # baseline: the general path (slab planes in order, clusters in distance rounds), which
    # scans took before the few-ray path; appended so that the rows above keep their places
    few = raycast.FEW_RAYS
    raycast.FEW_RAYS = 0
    try:
        rows.append(("1081-beam scan, one origin, general path (distance rounds; the path before)",) + timed(
            each(scans, lambda o, d: rc.cast(o, d, 30.0)), args.repeat))
        rows.append(("1081-beam scan, swept, general path (distance rounds; the path before)",) + timed(
            each(swept, lambda o, d: rc.cast(o, d, 30.0)), args.repeat))
        general_scans = [rc.cast(o, d, 30.0).range_m for o, d in scans + swept]
    finally:
        raycast.FEW_RAYS = few
    for (o, d), g in zip(scans + swept, general_scans):
        assert np.array_equal(rc.cast(o, d, 30.0).range_m, g)

    # the vectorised casts and the baselines agree
    for o, d in scans[:2]:
        a, r = rc.cast(o, d, 30.0).range_m, per_ray_loop(b, o, d, 30.0)
        both = np.isfinite(a) & np.isfinite(r)
        assert np.array_equal(np.isfinite(a), np.isfinite(r)) and np.allclose(a[both], r[both], atol=1e-7)
    for (o, d), (_, ds) in zip(cams, sub):
        f, g = rc.cast_from(o, d, 40.0), rc.cast(o, d, 40.0)
        same = (f.surface == g.surface) & (f.texture == g.texture)
        tie = ~same & np.isfinite(g.range_m) & np.isclose(f.range_m, g.range_m, rtol=0.0, atol=1e-9)
        assert (same | tie).mean() >= 0.995, (same | tie).mean()
        r = per_ray_loop(b, o, ds, 40.0)
        fs = f.range_m[::64]
        assert np.array_equal(np.isfinite(fs), np.isfinite(r)) and np.allclose(fs[np.isfinite(r)], r[np.isfinite(r)], atol=1e-7)

    a, c = rng.random(90_240), rng.random(90_240)
    ref = timed(lambda: a * c, 200)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"machine reference: a 90,240-element float64 multiply takes {ref[0] * 1e3:.0f} us (median), "
          f"load average {load:.1f} on {os.cpu_count()} CPUs")
    print(f"\n| case | median ms | p90 ms | median CPU ms |\n|---|---:|---:|---:|")
    for name, med, p90, cpu in rows:
        print(f"| {name} | {med:.3f} | {p90:.3f} | {cpu:.3f} |")
    print(f"\nvectorised scan vs per-ray loop: {rows[2][1] / rows[0][1]:.0f}x faster (wall-clock medians), "
          f"{rows[2][3] / rows[0][3]:.0f}x (CPU)")
    print(f"few-ray scan path vs the general path: {rows[10][3] / rows[0][3]:.2f}x faster (one origin, CPU medians), "
          f"{rows[11][3] / rows[1][3]:.2f}x (swept)")
    print(f"camera frame, cast_from vs cast: {rows[4][3] / rows[3][3]:.2f}x faster (CPU medians); vs the per-ray loop: "
          f"{rows[5][3] / rows[3][3]:.0f}x")
    print(f"textures, cached tiles vs procedural: {rows[9][3] / rows[7][3]:.1f}x faster (CPU medians)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
