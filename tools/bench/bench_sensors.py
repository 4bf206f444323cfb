"""Benchmark: simulated laser and camera on a shipped building (real ray caster and textures), and
CDR encoding of LaserScan and Image, each beside a named baseline measured in the same run:

- laser: ``Laser.scan`` (one vectorised ``cast`` for the whole swept scan) vs ``per-beam loop``
  (the same model, one ``cast`` call per beam, pose interpolated per beam);
- camera: ``Camera.render`` of a still pose split into the cast (``Raycaster.cast_from``, the
  one-origin path) / texture lookup / the camera's own work, against the one-origin path without
  first-wall painting (``cast_one_origin(..., paint=False)``, the previous camera path; render and
  cast interleaved with the measured ones), the general ``cast``, the procedural textures
  evaluated per pixel and a ``naive render`` (pixel rays rebuilt each frame, float64 throughout,
  ``rays @ R.T`` on a transposed view); and ``Camera.render`` along a flight (1 m/s, 10 Hz),
  where texture tiles are met for the first time, against the same flight with the previous
  texture tiles (evaluated point by point, 64 samples a tile) and with the unpainted path (three
  cameras flown frame by frame, interleaved, each from an empty tile cache of its own; the frames
  of the grid and point tiles are checked identical);
- messages: ``floorhop.msgs`` (rosbags CDR) vs ``pickle`` and ``json`` of the same fields.

Prints median wall-clock and CPU times (ms or us) as a markdown table, with the load average.

    python -m tools.bench.bench_sensors [--building lab] [--repeats 20]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import pickle
import statistics
import time

import numpy as np

from autopilot_sim.sensors.camera import Camera, pinhole_intrinsics, pixel_rays_optical
from autopilot_sim.sensors.config import CameraConfig, LaserConfig
from autopilot_sim.sensors.laser import Laser
from autopilot_sim.world.building_file import load_building
from autopilot_sim.world.camera_cast import cast_one_origin
from autopilot_sim.world.ray_hits import Rays
from autopilot_sim.world.raycast import Raycaster, _directions
from autopilot_sim.world import textures
from autopilot_sim.world.texture_tiles import TILE, TextureTiles
from autopilot_sim.world.textures import procedural_intensity, texture_intensity
from floorhop import msgs
from floorhop.geometry import euler_to_rot


def median_s(fn, repeats: int, warmup: int = 2) -> tuple[float, float]:
    """(median wall-clock s, median process CPU s) of ``repeats`` calls after ``warmup`` calls."""
    for _ in range(warmup):
        fn()
    wall, cpu = [], []
    for _ in range(repeats):
        c, t = time.process_time(), time.perf_counter()
        fn()
        wall.append(time.perf_counter() - t)
        cpu.append(time.process_time() - c)
    return statistics.median(wall), statistics.median(cpu)


def medians_interleaved(fns, repeats: int, warmup: int = 2) -> list[tuple[float, float]]:
    """(median wall-clock s, median process CPU s) of each of ``fns``, called in turn
    ``repeats`` times (interleaved, so that a changing machine load hits them alike)."""
    for _ in range(warmup):
        for fn in fns:
            fn()
    wall, cpu = [[] for _ in fns], [[] for _ in fns]
    for _ in range(repeats):
        for k, fn in enumerate(fns):
            c, t = time.process_time(), time.perf_counter()
            fn()
            wall[k].append(time.perf_counter() - t)
            cpu[k].append(time.process_time() - c)
    return [(statistics.median(w), statistics.median(c)) for w, c in zip(wall, cpu)]


class UnpaintedCaster:
    """``Raycaster`` whose one-origin path resolves every ray through the candidate tests (no
    first-wall painting): the previous camera path, a baseline."""

    def __init__(self, caster: Raycaster):
        self.caster = caster
        self.building = caster.building

    def cast_from(self, origin_ned, dirs_ned, max_range_m: float = 30.0):
        o = np.asarray(origin_ned, dtype=float)
        dx, dy, de = _directions(dirs_ned)
        rays = Rays(float(o[0]), float(o[1]), -float(o[2]), dx, dy, de)
        return cast_one_origin(self.caster.scene, rays, float(max_range_m), paint=False)

    def cast(self, origins_ned, dirs_ned, max_range_m: float = 30.0):
        return self.caster.cast(origins_ned, dirs_ned, max_range_m)


def ms(x: tuple[float, float]) -> tuple[float, float]:
    return x[0] * 1e3, x[1] * 1e3


def moving_pose(t0: float):
    """A vehicle flying north at 1 m/s and turning at 1 rad/s (slightly rolled and pitched), 1.2 m
    up; vectorised as a simulator's state-history interpolation would be."""
    R_rp = euler_to_rot(0.02, -0.03, 0.0)

    def pose_at(t):
        dt = np.asarray(t) - t0
        pos = np.stack([3.0 + dt, np.full_like(dt, 3.0), np.full_like(dt, -1.2)], axis=1)
        c, s = np.cos(0.3 + dt), np.sin(0.3 + dt)
        Rz = np.zeros((len(dt), 3, 3))
        Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1.0
        return pos, Rz @ R_rp

    return pose_at


def bench_laser(caster, repeats: int) -> list[tuple[str, str, float]]:
    laser = Laser(LaserConfig(), caster, np.random.default_rng(0))
    pose_at = moving_pose(0.0)
    vec = median_s(lambda: laser.scan(0.0, pose_at), repeats)

    times = laser.beam_times_s(0.0)
    pos, R = pose_at(times)
    hits = caster.cast(pos + np.einsum("nij,nj->ni", R, laser.origins_frd), np.einsum("nij,nj->ni", R, laser.dirs_frd), 30.5)

    class Replay:  # the laser's own work: the same hits, no casting
        def cast(self, o, d, m):
            return hits

    own_laser = Laser(LaserConfig(), Replay(), np.random.default_rng(0))
    own = median_s(lambda: own_laser.scan(0.0, pose_at), repeats)

    def per_beam():
        out = np.empty(len(times), dtype=np.float32)
        for i, t in enumerate(times):
            p, r = pose_at(np.array([t]))
            h = caster.cast(p[0] + r[0] @ laser.origins_frd[i], (r[0] @ laser.dirs_frd[i])[None, :], 30.5)
            out[i] = h.range_m[0]
        return out

    loop = median_s(per_beam, max(2, repeats // 10), warmup=1)
    return [
        ("laser scan (1081 beams, swept, moving)", "Laser.scan, one cast", ms(vec)),
        ("", "  of which the laser's own work (pose, geometry, noise)", ms(own)),
        ("", "baseline: per-beam loop (1081 cast calls)", ms(loop)),
    ]


def naive_render(cfg: CameraConfig, caster, seed: int, rng, p, R):
    intr = pinhole_intrinsics(cfg)
    R_bc = euler_to_rot(0.0, math.radians(cfg.pitch_deg), 0.0) @ np.array([[0.0, 0, 1], [1, 0, 0], [0, 1, 0]])
    rays = pixel_rays_optical(intr) @ R_bc.T
    dirs = rays @ R.T
    hits = caster.cast(p + R @ np.asarray(cfg.offset_frd_m), dirs, cfg.max_range_m)
    tex = texture_intensity(hits.texture, hits.u_m, hits.v_m, seed).astype(float)
    shade = np.array([0.0, cfg.shade_wall, cfg.shade_floor, cfg.shade_ceiling, cfg.shade_obstacle])[hits.surface.astype(int)]
    d = np.where(np.isfinite(hits.range_m), hits.range_m, 0.0)
    img = np.where(np.isfinite(hits.range_m), tex * shade / (1 + (d / cfg.falloff_m) ** 2), 255 * cfg.background)
    img = img + cfg.noise_sigma_dn * rng.standard_normal(img.shape)
    return np.clip(np.round(img), 0, 255).astype(np.uint8).reshape(intr.height, intr.width)


def bench_camera(building, caster, repeats: int) -> list[tuple[str, str, tuple[float, float]]]:
    cfg = CameraConfig()
    cam = Camera(cfg, caster, texture_intensity, np.random.default_rng(0), texture_seed=building.seed)
    p = np.array([3.0, 3.0, -1.2]) if building.name == "lab" else np.array([*building.start[:2], -1.2])
    R = euler_to_rot(0.02, -0.03, 0.3 if building.name == "lab" else math.radians(building.start[3]))
    k = [0]

    def render():
        k[0] += 1
        cam.render(k[0] / 15.0, p, R)

    old_cam = Camera(cfg, UnpaintedCaster(caster), texture_intensity, np.random.default_rng(0),
                     texture_seed=building.seed)
    j = [0]

    def render_old():
        j[0] += 1
        old_cam.render(j[0] / 15.0, p, R)

    # a still camera's steady state: the texture tiles it keeps seeing are made (MIN_SAMPLES samples)
    for _ in range(100):
        render()
    total, total_old = medians_interleaved([render, render_old], repeats)
    o, dirs = p + R @ cam.offset_frd_m, (np.ascontiguousarray(R) @ cam._rays_cast).T  # as the camera casts
    unpainted = UnpaintedCaster(caster)
    fast, old, general = medians_interleaved([lambda: caster.cast_from(o, dirs, cfg.max_range_m),
                                              lambda: unpainted.cast_from(o, dirs, cfg.max_range_m),
                                              lambda: caster.cast(o, dirs, cfg.max_range_m)], repeats)
    hits = caster.cast_from(o, dirs, cfg.max_range_m)
    tex_t = median_s(lambda: texture_intensity(hits.texture, hits.u_m, hits.v_m, building.seed), repeats)
    proc_t = median_s(lambda: procedural_intensity(hits.texture, hits.u_m, hits.v_m, building.seed), max(2, repeats // 4))
    tex = texture_intensity(hits.texture, hits.u_m, hits.v_m, building.seed)

    class Replay:
        def cast(self, o, d, m):
            return hits

    own_cam = Camera(cfg, Replay(), lambda *a: tex, np.random.default_rng(0))
    own = median_s(lambda: own_cam.render(k[0], p, R), repeats)
    rng = np.random.default_rng(0)
    # the naive baseline calls the real texture function on replayed hits: its own work is the rest
    naive = median_s(lambda: naive_render(cfg, Replay(), building.seed, rng, p, R), repeats)
    naive_own = (naive[0] - tex_t[0], naive[1] - tex_t[1])
    grid_tiles = TextureTiles(textures._family_grey, grid=True)  # as textures._TILES
    point_tiles = TextureTiles(textures._family_grey)  # the tiles of before: points, 64 samples a tile
    (flight, flight_pt, flight_old), identical = bench_flight(
        building, [(caster, grid_tiles), (caster, point_tiles), (UnpaintedCaster(caster), TextureTiles(textures._family_grey, grid=True))], cfg)
    return [
        (f"camera frame ({cfg.width_px}x{cfg.height_px}, {cfg.width_px * cfg.height_px} rays), still pose",
         "Camera.render total", ms(total)),
        ("", "  of which Raycaster.cast_from (one-origin path)", ms(fast)),
        ("", "  of which texture_intensity (texel tiles cached)", ms(tex_t)),
        ("", "  of which the camera's own work (rays, shading, exposure, noise)", ms(own)),
        ("", "baseline: Camera.render, one-origin path without first-wall painting (interleaved)", ms(total_old)),
        ("", "baseline: one-origin path without first-wall painting (interleaved)", ms(old)),
        ("", "baseline: Raycaster.cast (general path, interleaved)", ms(general)),
        ("", "baseline: procedural_intensity (per-pixel hashes)", ms(proc_t)),
        ("", "baseline: naive render's own work (rays per frame, float64, transposed matmul)", ms(naive_own)),
        ("camera frames along a flight (turning 0.6 rad/s, 10 Hz, 150 frames, 3 cameras interleaved)",
         f"Camera.render (grid-evaluated tiles, {flight[3]} tiles made, {flight[3] * TILE * TILE / 2**20:.1f} MB)",
         ms(flight[0])),
        ("", "  of which texture_intensity (tiles met for the first time)", ms(flight[1])),
        ("", f"baseline: Camera.render, point-evaluated tiles (the previous lookup, {flight_pt[3]} tiles; "
             f"frames identical: {'yes' if identical else 'NO'})", ms(flight_pt[0])),
        ("", "  of which texture_intensity", ms(flight_pt[1])),
        ("", "baseline: procedural_intensity", ms(flight[2])),
        ("", "baseline: Camera.render, one-origin path without first-wall painting (grid tiles)",
         ms(flight_old[0])),
    ]


def bench_flight(building, configs, cfg: CameraConfig):
    """Median (wall, CPU) s of Camera.render, of its texture lookup and of the procedural textures
    on frames along a 15 s flight at the start spot (back and forth along the start heading, up to
    3 m away, at most 0.75 m/s, turning at 0.6 rad/s, swaying), for each of ``configs`` (caster,
    texture tile cache) flown together frame by frame (interleaved), each from an empty cache;
    also the tiles each cache made and whether the frames of the first two configs were identical."""
    x0, y0, _, yaw_deg = building.start
    yaw0 = math.radians(yaw_deg)
    saved = textures._TILES
    runs = []
    for caster, tiles in configs:
        tiles.clear()
        run = {"tiles": tiles, "renders": [], "lookups": [], "procs": [], "seen": {}}

        def tex_fn(idx, u, v, seed, run=run):
            c, t = time.process_time(), time.perf_counter()
            out = texture_intensity(idx, u, v, seed)
            run["lookups"].append((time.perf_counter() - t, time.process_time() - c))
            run["seen"]["hits"] = (idx, u, v, seed)
            return out

        run["cam"] = Camera(cfg, caster, tex_fn, np.random.default_rng(1), texture_seed=building.seed)
        runs.append(run)
    identical = True
    try:
        for k in range(150):
            t = k / 10.0
            yaw = yaw0 + 0.6 * t
            a = 1.5 * (1.0 - math.cos(0.5 * t))
            p = np.array([x0 + a * math.cos(yaw0), y0 + a * math.sin(yaw0), -1.2])
            R = euler_to_rot(0.02 * math.sin(t), 0.03 * math.cos(t), yaw)
            frames = {}
            for j in (range(len(runs)) if k % 2 else range(len(runs) - 1, -1, -1)):  # alternate the order
                run = runs[j]
                textures._TILES = run["tiles"]
                c, w = time.process_time(), time.perf_counter()
                frames[j] = run["cam"].render(t, p, R)
                run["renders"].append((time.perf_counter() - w, time.process_time() - c))
                if k % 10 == 0:
                    c, w = time.process_time(), time.perf_counter()
                    procedural_intensity(*run["seen"]["hits"])
                    run["procs"].append((time.perf_counter() - w, time.process_time() - c))
            identical &= bool(np.array_equal(frames[0], frames[1]))  # the same caster, two tile caches
    finally:
        textures._TILES = saved

    def med(xs):
        return statistics.median(x[0] for x in xs), statistics.median(x[1] for x in xs)

    return [(med(r["renders"]), med(r["lookups"]), med(r["procs"]), r["tiles"].tiles_cached) for r in runs], identical


def laser_fields(s):
    return dict(stamp_s=s.stamp_s, angle_min=s.angle_min, angle_max=s.angle_max, angle_increment=s.angle_increment,
                time_increment=s.time_increment, scan_time=s.scan_time, range_min=s.range_min, range_max=s.range_max,
                ranges=s.ranges)


def bench_msgs(caster, repeats: int) -> list[tuple[str, str, float]]:
    n = repeats * 100
    scan = Laser(LaserConfig(), caster, np.random.default_rng(0)).scan(0.0, moving_pose(0.0))
    scan.ranges[~np.isfinite(scan.ranges)] = 0.0  # json cannot carry inf
    b = msgs.encode_laser_scan(scan)
    f = laser_fields(scan)
    jf = {**f, "ranges": scan.ranges.tolist()}
    pk = pickle.dumps(f, protocol=pickle.HIGHEST_PROTOCOL)
    js = json.dumps(jf)
    img = np.random.default_rng(1).integers(0, 256, (240, 376), dtype=np.uint8)
    bi = msgs.encode_image(img, 1.0)
    pi = pickle.dumps({"stamp_s": 1.0, "image": img}, protocol=pickle.HIGHEST_PROTOCOL)

    def us(fn, k=n):
        return _per_call_us(fn, k)

    rows = [
        (f"LaserScan encode ({len(b)} B CDR)", "floorhop.msgs (rosbags CDR)", us(lambda: msgs.encode_laser_scan(scan))),
        ("", f"baseline: pickle ({len(pk)} B)", us(lambda: pickle.dumps(f, protocol=pickle.HIGHEST_PROTOCOL))),
        ("", f"baseline: json ({len(js)} B)", us(lambda: json.dumps({**f, "ranges": scan.ranges.tolist()}), n // 10)),
        ("LaserScan decode", "floorhop.msgs (rosbags CDR)", us(lambda: msgs.decode_laser_scan(b))),
        ("", "baseline: pickle", us(lambda: pickle.loads(pk))),
        ("", "baseline: json (+ np.asarray float32)", us(lambda: np.asarray(json.loads(js)["ranges"], np.float32), n // 10)),
        (f"Image mono8 376x240 encode ({len(bi)} B CDR)", "floorhop.msgs (rosbags CDR)", us(lambda: msgs.encode_image(img, 1.0))),
        ("", f"baseline: pickle ({len(pi)} B)", us(lambda: pickle.dumps({"stamp_s": 1.0, "image": img}, protocol=pickle.HIGHEST_PROTOCOL))),
        ("Image decode", "floorhop.msgs (rosbags CDR)", us(lambda: msgs.decode_image(bi))),
        ("", "baseline: pickle", us(lambda: pickle.loads(pi))),
    ]
    return rows


def _per_call_us(fn, k: int) -> float:
    """Median over 5 batches of k calls, per call, in microseconds."""
    fn()
    per = []
    for _ in range(5):
        t = time.perf_counter()
        for _ in range(k):
            fn()
        per.append((time.perf_counter() - t) / k)
    return statistics.median(per) * 1e6


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--building", default="lab", help="shipped building name or YAML path (default lab)")
    ap.add_argument("--repeats", type=int, default=20, help="timed repetitions per figure (default 20)")
    args = ap.parse_args(argv)
    building = load_building(args.building)
    caster = Raycaster(building)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"building {args.building}, median of {args.repeats} repetitions, load average {load:.1f} on "
          f"{os.cpu_count()} CPUs\n")
    print("| what | how | median wall | median CPU |\n|---|---|---:|---:|")
    for what, how, (wall, cpu) in bench_laser(caster, args.repeats) + bench_camera(building, caster, args.repeats):
        print(f"| {what} | {how} | {wall:.2f} ms | {cpu:.2f} ms |")
    for what, how, us in bench_msgs(caster, args.repeats):
        print(f"| {what} | {how} | {us:.1f} us | |")
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(f"\nload average at the end: {load:.1f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
