"""Benchmark: the visual velocity (camera flow with the laser's depth, issue #7) on frames and
scans of the simulator's own camera and laser along corridors of ``two_floor_loops``.

Accuracy: the measured velocity (level frame, each frame pair used) against the true mean
velocity over the same interval; baselines in the same run: the same measurement without the blur
(the point-sampled textures alias), and with fresh corners on every frame used
(``redetect_below`` 1, the session-6 method; the default tracks the last pair's inliers on).
Time: thread CPU per frame (``VisualVelocity.process``: blur, corners, two-way Lucas-Kanade,
depths, fit), for the default and the fresh-corner baseline, beside OpenCV's dense Farneback flow
on the same frames (the usual dense alternative, flow only).

    python -m tools.bench.bench_visual_velocity [--seconds 6] [--stride N]

CPU per frame counts every camera frame (the skipped ones of ``frame_stride`` cost nothing).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import cv2
import numpy as np

from autopilot_sim.sensors.camera import Camera
from autopilot_sim.sensors.config import CameraConfig, LaserConfig
from autopilot_sim.sensors.laser import Laser, laser_head
from autopilot_sim.world.building_file import load_building
from autopilot_sim.world.raycast import Raycaster
from autopilot_sim.world.textures import texture_intensity
from companion.estimation.scan_projection import ScanProjector
from companion.estimation.visual_velocity import VisualVelocity, VisualVelocityConfig
from companion.pipeline import finite_median
from floorhop.geometry import euler_to_rot, rot_to_euler


def trajectories():
    """name -> pose(t) (p_ned, R_world_body): level flight 1.3 m up with a little tilt."""
    def ring_east(t):  # south ring corridor x = 1.4, flying east at 1 m/s
        return np.array([1.45, 8.0 + 1.0 * t, -1.3]), euler_to_rot(0.01, -0.02, math.pi / 2)

    def ring_north(t):  # west ring corridor y = 1.4, flying north at 0.5 m/s, off the centre line
        return np.array([10.0 + 0.5 * t, 1.6, -1.3]), euler_to_rot(-0.01, -0.01, 0.0)

    def cross_west(t):  # cross corridor x = 32, flying west at 1 m/s
        return np.array([32.05, 40.0 - 1.0 * t, -1.3]), euler_to_rot(0.0, -0.02, -math.pi / 2)

    def turning(t):  # 0.6 m/s while yawing 0.4 rad/s in the ring corridor
        return np.array([1.45, 10.0 + 0.6 * t, -1.3]), euler_to_rot(0.0, 0.0, math.pi / 2 + 0.4 * (t - 1.0) * 0.25)
    return {"ring east 1 m/s": ring_east, "ring north 0.5 m/s": ring_north, "cross corridor 1 m/s": cross_west,
            "yawing 0.4 rad/s, 0.6 m/s": turning}


def frames(caster, pose, seconds):
    rng = np.random.default_rng(11)
    cam = Camera(CameraConfig(), caster, texture_intensity, rng)
    lc = LaserConfig()
    laser, proj = Laser(lc, caster, rng), ScanProjector(laser_head(lc))

    def pose_at(ts):
        ps, Rs = zip(*(pose(t) for t in ts))
        return np.array(ps), np.array(Rs)
    out = []
    for t in np.arange(0.0, seconds + 1e-9, 0.1):
        p, R = pose(t)
        roll, pitch, yaw = rot_to_euler(R)
        ps = proj.project(t, laser.scan(t - 0.0125, pose_at).ranges, roll, pitch)
        out.append((t, cam.render(t, p, R), roll, pitch, yaw, ps))
    return out


def planes(ps, use=True):
    """The floor's and ceiling's distances from the mirror beams (as the pipeline passes them)."""
    if not use:
        return math.nan, math.nan
    return finite_median(ps.down_m), finite_median(ps.up_m)


def run(fr, pose, cfg):
    vv = VisualVelocity(cfg)
    err, cpu = [], []
    for t, img, roll, pitch, yaw, ps in fr:
        c0 = time.thread_time()
        m = vv.process(t, img, roll, pitch, yaw, ps.points_xy_m, ps.beam_index, 0.0, *planes(ps))
        cpu.append(time.thread_time() - c0)
        if m is None:
            continue
        p0, _ = pose(m.t0_s)
        p1, R1 = pose(m.t1_s)
        v_true = euler_to_rot(0.0, 0.0, rot_to_euler(R1)[2]).T @ ((p1 - p0) / (m.t1_s - m.t0_s))
        err.append(m.velocity_m_s[:2] - v_true[:2])
    return np.array(err).reshape(-1, 2), cpu[1:], vv.counts


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=6.0)
    ap.add_argument("--stride", type=int, default=None, help="frame_stride (default: the configuration's)")
    args = ap.parse_args(argv)
    caster = Raycaster(load_building("two_floor_loops"))
    all_cpu, all_far, all_fresh = [], [], []
    print("| trajectory | pairs | along-track error mean / RMS (cm/s) | lateral RMS (cm/s) | unblurred (baseline): along mean / RMS | fresh corners (baseline): along mean / RMS | CPU per camera frame mean / p90 (ms) | fresh corners: CPU mean (ms) |")
    print("|---|---|---|---|---|---|---|---|")
    for name, pose in trajectories().items():
        fr = frames(caster, pose, args.seconds)
        base = VisualVelocityConfig() if args.stride is None else VisualVelocityConfig(frame_stride=args.stride)
        e, cpu, counts = run(fr, pose, base)
        e0, _, _ = run(fr, pose, base.model_copy(update={"blur_sigma_px": 0.0}))
        ef, cpu_f, _ = run(fr, pose, base.model_copy(update={"redetect_below": 1.0}))
        all_cpu += cpu
        all_fresh += cpu_f
        for (_, a, *_), (_, b, *_) in zip(fr[:-1], fr[1:]):
            c0 = time.thread_time()
            cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 3, 15, 3, 5, 1.2, 0)
            all_far.append(time.thread_time() - c0)
        cpu_ms = np.array(cpu) * 1e3
        print(f"| {name} | {len(e)} | {100 * e[:, 0].mean():+.2f} / {100 * math.sqrt(np.mean(e[:, 0] ** 2)):.2f} | "
              f"{100 * math.sqrt(np.mean(e[:, 1] ** 2)):.2f} | {100 * e0[:, 0].mean():+.2f} / {100 * math.sqrt(np.mean(e0[:, 0] ** 2)):.2f} | "
              f"{100 * ef[:, 0].mean():+.2f} / {100 * math.sqrt(np.mean(ef[:, 0] ** 2)):.2f} | "
              f"{np.mean(cpu_ms):.2f} / {np.percentile(cpu_ms, 90):.2f} | {1e3 * np.mean(cpu_f):.2f} |")
    print(f"\nCPU per camera frame, all: mean {1e3 * statistics.mean(all_cpu):.2f} ms (at 10 Hz: {statistics.mean(all_cpu) * 10 * 100:.1f} % of a core); "
          f"baselines: fresh corners every frame {1e3 * statistics.mean(all_fresh):.2f} ms; Farneback dense flow alone {1e3 * statistics.mean(all_far):.2f} ms")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
