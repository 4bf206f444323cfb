"""Loop-closure evaluation of issue 6 ("must show") on the carried flight through
``two_floor_loops`` (paper Sect. IV-D: the vehicle carried at flight height): about 500 m at
0.4-0.8 m/s with loops round two blocks on floor 0 (through the north ring corridor with
floor 0's repeated ``poster_5`` walls), the stairwell climb, and loops round the same blocks on
floor 1 (:mod:`tools.bench.loops_route`). The simulator's real laser (mirrors included), IMU,
barometer and attitude models (``companion.sources.sim_trajectory.SimulatedFlight``) and its
camera (rendered at ``--camera-hz``, enough for place recognition on keyframes every 0.5 m) feed
the real companion ``Pipeline`` with its ``OnlineSlam`` hook, one pipeline per mode, all fed the
same sample stream: ``off`` (no loop closure: the baseline, "without"), ``isam2`` and
``contraction`` (the paper's loop contraction, Sect. III-C) when the online loop closure exists.

Figures per mode (:mod:`tools.bench.loops_eval`, truth used only to measure): closures accepted
and false ones (relative pose off the truth by > 0.3 m or > 5 deg), ATE of the online pose and
of the final keyframe poses (RMS, max; no alignment beyond the known take-off pose), per-floor
map wall error, the stairwell's walls on the two floors (plan displacement between the floors'
fitted face lines, chamfer distance), the SLAM hook's wall time per update, and per closure (the
hook calls in which a closure was accepted, and the module's own timings when it reports them).

    .venv/bin/python tools/bench/bench_loops.py                 # full flight, writes runs/bench_loops.md
    .venv/bin/python tools/bench/bench_loops.py --short --no-write   # one loop on floor 0 (~2 min)
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from autopilot_sim.world.building_file import load_building
from companion.config import CompanionConfig
from floorhop.config import load_config
from companion.pipeline import OdometryOutput, Pipeline
from companion.slam.online_slam import OnlineSlam
from companion.sources.sim_trajectory import SimulatedFlight
from tools.bench import loops_eval as ev
from tools.bench import loops_route as lr

log = logging.getLogger("bench_loops")
ROOT = Path(__file__).resolve().parents[2]
FRAGMENT = ROOT / "runs" / "bench_loops.md"  # the figures, to fold into docs/BENCHMARKS.md
MODES = ("off", "isam2", "contraction")


# ----------------------------------------------------------------------------- loop-closure adapter
def loop_closure_available() -> bool:
    """Does the companion's online SLAM have a loop closure to switch on
    (``slam.loop_closure``, ``companion/slam/online_loop_closure.py``)?"""
    try:
        import companion.slam.loop_closure_io  # noqa: F401
        import companion.slam.online_loop_closure  # noqa: F401
    except ImportError:
        return False
    return "loop_closure" in type(CompanionConfig().slam).model_fields


def slam_config(mode: str, base=None):
    """The SLAM section (``base`` or the defaults) for ``mode``: ``off`` (no loop closure),
    ``isam2`` or ``contraction`` (loop closure with that optimiser, worked inline at each
    keyframe: deterministic)."""
    cfg = base if base is not None else CompanionConfig().slam
    if not loop_closure_available():
        if mode != "off":
            raise SystemExit(f"mode {mode!r}: the companion's online SLAM has no loop closure yet (slam.loop_closure)")
        return cfg
    lc = cfg.loop_closure
    if mode == "off":
        return cfg.model_copy(update={"loop_closure": lc.model_copy(update={"enabled": False})})
    if mode not in ("isam2", "contraction"):
        raise SystemExit(f"unknown mode {mode!r} (off, isam2, contraction)")
    return cfg.model_copy(update={"loop_closure": lc.model_copy(update={"enabled": True, "optimiser": mode, "worker": "inline"})})


def build_hook(slam_cfg, floor_elevation):
    """The companion's own SLAM hook for the configuration (with loop closure when enabled), its
    closures timed by the wall clock."""
    if loop_closure_available():
        from companion.slam.loop_closure_io import build_slam_hook
        return build_slam_hook(slam_cfg, floor_elevation=floor_elevation, clock=time.perf_counter)
    return OnlineSlam(slam_cfg, floor_elevation=floor_elevation)


def closures_of(slam) -> list:
    """The accepted closures (``ClosureRecord``) of a hook with loop closure, else []."""
    return list(getattr(slam, "closures", None) or [])


def closure_triples(slam) -> list:
    """(old id, new id, pose of the new keyframe in the old one's frame) of every closure."""
    return [(c.old_id, c.new_id, c.z_xy_psi) for c in closures_of(slam)]


# ----------------------------------------------------------------------------- runs
@dataclass
class Run:
    mode: str
    pipe: Pipeline
    slam: OnlineSlam
    rows: list = field(default_factory=list)
    call_s: list = field(default_factory=list)  # wall time of every SLAM hook call that updated
    closure_call_s: list = field(default_factory=list)  # ... of those in which a closure was accepted


def make_run(mode: str, start_ne_m, start_yaw_deg: float, sets: tuple[str, ...] = ()) -> Run:
    """A pipeline for ``mode`` started at the known take-off pose; ``sets``: further ``a.b=value``
    configuration overrides (as ``floorhop companion --set``)."""
    cfg = load_config(CompanionConfig, None, list(sets))
    cfg = cfg.model_copy(update={
        "pipeline": cfg.pipeline.model_copy(update={"start_north_m": float(start_ne_m[0]), "start_east_m": float(start_ne_m[1]),
                                                    "start_yaw_deg": float(start_yaw_deg)}),
        "slam": slam_config(mode, cfg.slam)})
    pipe = Pipeline(cfg)
    slam = build_hook(cfg.slam, lambda k: pipe.altitude.floors[k])
    run = Run(mode, pipe, slam)
    inner_scan, inner_image = slam.on_scan, slam.on_image

    def timed(inner):
        def call(*a):
            n_upd, n_cl = slam.counts["updates"], len(closures_of(slam))
            t0 = time.perf_counter()
            r = inner(*a)
            dt = time.perf_counter() - t0
            if slam.counts["updates"] > n_upd:
                run.call_s.append(dt)
            if len(closures_of(slam)) > n_cl:
                run.closure_call_s.append(dt)
            return r
        return call

    slam.on_scan, slam.on_image = timed(inner_scan), timed(inner_image)
    pipe.slam = slam
    return run


def fly(route: lr.Route, modes, camera_hz: float, seed: int, progress=None, duration_s: float | None = None,
        sets: tuple[str, ...] = ()):
    """Fly ``route`` once (its first ``duration_s`` if given), feeding every mode's pipeline the
    same samples. Returns the building, the flight (its ``truth``), the source, the runs, the wall
    time of the sensor simulation (s) and the duration flown (s)."""
    building = load_building(lr.BUILDING)
    traj, dur = lr.route_trajectory(route)
    if duration_s is not None:
        dur = min(dur, float(duration_s))
    flight = SimulatedFlight(traj, dur, building=lr.BUILDING, seed=seed)
    lr.check_clearance(traj, dur, flight.caster)
    src = lr.FlightWithCamera(flight, camera_hz=camera_hz, seed=seed + 1)
    p0, rpy0 = flight.truth(np.array([0.0]))
    runs = [make_run(m, p0[0, :2], math.degrees(rpy0[0, 2]), sets) for m in modes]
    sim_s = 0.0
    wall0 = time.perf_counter()
    t_next = 0.0
    it = iter(src)
    while True:
        t0 = time.perf_counter()
        s = next(it, None)
        sim_s += time.perf_counter() - t0
        if s is None:
            break
        for r in runs:
            for o in r.pipe.push(s):
                if isinstance(o, OdometryOutput) and o.from_scan:
                    e = o.estimate
                    r.rows.append((e.t_s, *e.pose_xy_psi, r.pipe.altitude.floor_index))
        if progress is not None and s.t_s >= t_next:
            progress(f"t={s.t_s:6.1f}/{dur:.0f} s data, wall {time.perf_counter() - wall0:6.1f} s, "
                     + ", ".join(f"{r.mode}: {len(closures_of(r.slam))} closures" for r in runs))
            t_next += 60.0
    for r in runs:
        for o in r.pipe.flush():
            if isinstance(o, OdometryOutput) and o.from_scan:
                r.rows.append((o.estimate.t_s, *o.estimate.pose_xy_psi, r.pipe.altitude.floor_index))
    return building, flight, src, runs, sim_s, dur


def truth_pose_grids(backend, truth_fn) -> dict:
    """Floor -> a grid of that floor's integrated keyframe scans (as the loop closure renders
    them) at the keyframes' TRUE poses: what the wall error would be with a perfect trajectory
    (evaluation only)."""
    out = {}
    for f in sorted({n.floor for n in backend.nodes}):
        nodes = [n for n in backend.nodes if n.floor == f and n.integrated and len(n.points_xy_m)]
        if not nodes:
            continue
        p, rpy = truth_fn(np.array([n.t_s for n in nodes]))
        g = backend.new_grid()
        for n, pp, e in zip(nodes, p, rpy):
            g.integrate_scan(np.array([pp[0], pp[1], e[2]]), backend._render_pts(n))
        out[f] = g
    return out


def evaluate(run: Run, building, truth_fn) -> dict:
    slam = run.slam
    rows = np.array(run.rows)
    kf_rows = ev.keyframe_rows(slam.keyframes)
    kf_t = {kf.id: kf.t_s for kf in slam.keyframes}
    recs = closures_of(slam)
    checks = ev.closure_errors(closure_triples(slam), kf_t, truth_fn)
    layers = ev.floor_of_layers(slam.map.layers, lr.FLOOR_ELEVATIONS_M)
    walls = {k: ev.wall_error(layers[k], building, k) for k in sorted(layers)}
    ms = 1e3 * np.array(run.call_s) if run.call_s else np.array([math.nan])
    own = [c.verify_s + c.optimise_s + c.rerender_s for c in recs]
    truth_walls = {}
    be = getattr(slam, "backend", None)
    if be is not None and be.nodes:  # the metric's floor: the same keyframe scans rendered at their TRUE poses
        truth_walls = {f: ev.wall_error(ev.RenderedLayer(g), building, f) for f, g in truth_pose_grids(be, truth_fn).items()}
    replay = {}
    graph = getattr(slam, "graph", None)
    if recs and graph is not None and slam.keyframes:
        replay = ev.replay_optimisers(graph, slam.keyframes[0].pose_xy_psi, kf_t, truth_fn, time.perf_counter)
    return {
        "replay": replay,
        "truth_walls": truth_walls,
        "mode": run.mode,
        "layers": [(round(l.elevation_m, 3), l.scans) for l in slam.map.layers],
        "keyframes": len(slam.keyframes),
        "closures": len(checks),
        "false": sum(c.false for c in checks),
        "closure_err_max": (max((c.err_xy_m for c in checks), default=math.nan), max((c.err_deg for c in checks), default=math.nan)),
        "checks": checks,
        "ate": ev.trajectory_error(rows, truth_fn, building),
        "ate_kf": ev.trajectory_error(kf_rows, truth_fn, building),
        "walls": walls,
        "shaft": ev.shaft_alignment(layers, building),
        "update_ms": (float(np.median(ms)), float(np.percentile(ms, 90)), float(np.max(ms))),
        "closure_call_ms": [1e3 * x for x in run.closure_call_s],
        "closure_own_ms": [1e3 * x for x in own if np.isfinite(x)],
        "optimise_ms": [1e3 * c.optimise_s for c in recs if np.isfinite(c.optimise_s)],
        "verify_ms": [1e3 * c.verify_s for c in recs if np.isfinite(c.verify_s)],
        "rerender_ms": [1e3 * c.rerender_s for c in recs if c.applied and np.isfinite(c.rerender_s)],
        "sources": {src: sum(c.source == src for c in recs) for src in sorted({c.source for c in recs})},
        "applied": sum(bool(c.applied) for c in recs),
        "false_list": [(c.i, c.j, round(c.err_xy_m, 3), round(c.err_deg, 2)) for c in checks if c.false],
        "closure_list": [(c.i, c.j, round(r.correction_m, 2), round(r.max_correction_m, 2),
                          round(math.degrees(r.correction_theta_rad), 2), round(c.err_xy_m, 2))
                         for r, c in zip(recs, checks)] if len(recs) == len(checks) else [],
        "stats": dict(getattr(slam, "stats", {}) or {}) if recs or hasattr(slam, "closures") else {},
        "frame_steps": len(getattr(slam, "frame_steps", []) or []),
        "reset_counter": int(run.pipe.ekf.reset_counter),
        "render_counts": dict(getattr(getattr(slam, "backend", None), "render_counts", {}) or {}),
        "corrections": slam.counts["corrections"],
        "updates": slam.counts["updates"],
    }


# ----------------------------------------------------------------------------- report
def _cm(x: float) -> str:
    return "n/a" if not np.isfinite(x) else f"{100 * x:.1f}"


def _ms(v: list) -> str:
    return "-" if not v else f"{np.median(v):.0f} / {np.max(v):.0f}"


def table(results: list[dict]) -> str:
    head = ("| mode | closures (false) | ATE online RMS / max (cm) | ATE keyframes RMS / max (cm) | wall error floor 0 / 1 (cm) "
            "| shaft: floors apart, worst / chamfer (cm) | SLAM update median / p90 (ms) | per closure median / max (ms) |")
    lines = [head, "|" + "---|" * 8]
    for r in results:
        a, k = r["ate"]["all"], r["ate_kf"]["all"]
        w = r["walls"]
        wtxt = " / ".join(_cm(w[f]["mean_m"]) if f in w else "n/a" for f in (0, 1))
        if r["truth_walls"]:
            wf = r["truth_walls"]
            wtxt += " (at true poses: " + " / ".join(_cm(wf[f]["mean_m"]) if f in wf else "n/a" for f in (0, 1)) + ")"
        per = r["closure_own_ms"] or r["closure_call_ms"]
        lines.append(f"| {r['mode']} | {r['closures']} ({r['false']}) | {_cm(a['rms_m'])} / {_cm(a['max_m'])} "
                     f"| {_cm(k['rms_m'])} / {_cm(k['max_m'])} | {wtxt} | {_cm(r['shaft']['worst_m'])} / {_cm(r['shaft']['chamfer_m'])} "
                     f"| {r['update_ms'][0]:.1f} / {r['update_ms'][1]:.1f} | {_ms(per)} |")
    return "\n".join(lines)


def details(r: dict) -> str:
    out = [f"### {r['mode']}",
           f"- layers (elevation m, scans): {r['layers']}; keyframes {r['keyframes']}; SLAM updates {r['updates']}, corrections {r['corrections']}"]
    for key, name in (("ate", "online pose"), ("ate_kf", "keyframe poses")):
        parts = [f"{f}: RMS {_cm(v['rms_m'])} / max {_cm(v['max_m'])} cm" for f, v in r[key].items() if isinstance(v, dict)]
        out.append(f"- ATE {name}: " + "; ".join(parts))
    for f, w in r["walls"].items():
        out.append(f"- floor {f} map: {w['cells']} occupied cells, wall error mean {_cm(w['mean_m'])} cm, "
                   f"p90 {_cm(w['p90_m'])} cm, {100 * w.get('over_10cm_share', math.nan):.1f} % beyond 10 cm")
    sh = r["shaft"]
    for fc in sh["faces"]:
        fits = ", ".join(f"floor {k}: " + ("not seen" if v is None else f"offset {100 * v['offset_m']:+.1f} cm, "
                                           f"{v['angle_deg']:+.2f} deg, {v['cells']} cells") for k, v in fc["fits"].items())
        extra = f" -> apart {100 * fc['displacement_m']:.1f} cm" if "displacement_m" in fc else ""
        out.append(f"- shaft face {fc['a']}->{fc['b']}: {fits}{extra}")
    out.append(f"- shaft, floors apart: worst face {_cm(sh['worst_m'])} cm over {sh['measured_faces']} faces seen on both floors, "
               f"chamfer of the face cells {_cm(sh['chamfer_m'])} cm; cells in the shaft's box {sh['box_cells']}, "
               f"their chamfer {_cm(sh['box_chamfer_m'])} cm")
    if r["truth_walls"]:
        out.append("- the metric's floor, the keyframes' scans as the layers hold them rendered at the TRUE poses: "
                   + "; ".join(f"floor {f} wall error mean {_cm(w['mean_m'])} cm, p90 {_cm(w['p90_m'])} cm ({w['cells']} cells)"
                               for f, w in r["truth_walls"].items()))
    if r["closures"]:
        ex = r["closure_err_max"]
        out.append(f"- closures: {r['closures']}, false {r['false']}; largest error against truth {100 * ex[0]:.1f} cm, {ex[1]:.2f} deg")
    if r["closure_call_ms"]:
        out.append(f"- hook calls with a closure: {len(r['closure_call_ms'])}, wall ms median {np.median(r['closure_call_ms']):.1f}, max {max(r['closure_call_ms']):.1f}")
    if r["closure_own_ms"]:
        out.append(f"- time per closure (verification + optimisation + re-render, wall): median {np.median(r['closure_own_ms']):.1f} ms, "
                   f"max {max(r['closure_own_ms']):.1f} ms; optimisation alone median {np.median(r['optimise_ms']):.2f} ms, "
                   f"max {max(r['optimise_ms']):.2f} ms; verification median {np.median(r['verify_ms']):.1f} ms"
                   + (f"; re-render median {np.median(r['rerender_ms']):.1f} ms" if r["rerender_ms"] else ""))
    if r["closures"]:
        out.append(f"- closure sources {r['sources']}; applied (map re-rendered, frame corrected) {r['applied']}; "
                   f"re-anchoring steps to EKF 1: {r['frame_steps']}, ODOMETRY reset_counter at the end {r['reset_counter']}")
    if r["false_list"]:
        out.append(f"- FALSE closures (i, j, m, deg): {r['false_list']}")
    if r["closure_list"]:
        out.append(f"- every closure (i, j, correction m, its bound m, heading correction deg, error against truth m): "
                   f"{r['closure_list']}")
    if r["stats"]:
        st = dict(r["stats"])
        if "verify_s" in st:
            vs = st.pop("verify_s")
            if st.get("verifications"):
                out.append(f"- verification (every candidate, accepted or not): {st['verifications']} in {vs:.1f} s wall, "
                           f"mean {1e3 * vs / st['verifications']:.0f} ms each")
        out.append(f"- loop-closure counters: {st}")
    if r.get("render_counts"):
        out.append(f"- re-render keyframe insertions: {r['render_counts']}")
    for name, v in r.get("replay", {}).items():
        a = v["ate"]["all"] if v["ate"] else None
        ts = 1e3 * np.array(v["closure_update_s"]) if v["closure_update_s"] else None
        out.append(f"- this run's graph replayed into {name}: keyframe ATE RMS {_cm(a['rms_m']) if a else 'n/a'} / max "
                   f"{_cm(a['max_m']) if a else 'n/a'} cm" + ("" if ts is None else
                   f"; per closure update median {np.median(ts):.2f} ms, max {ts.max():.2f} ms ({len(ts)} closures)"))
    return "\n".join(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--short", action="store_true", help="one loop on floor 0 instead of the full flight")
    ap.add_argument("--modes", default=None, help="comma-separated among off,isam2,contraction (default: all available)")
    ap.add_argument("--camera-hz", type=float, default=2.0, help="camera frames per second of data")
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--no-write", action="store_true", help=f"do not write {FRAGMENT.relative_to(ROOT)}")
    ap.add_argument("--duration", type=float, default=None, help="fly only the first DURATION s of the route (diagnosis)")
    ap.add_argument("--dump", type=Path, default=None, help="save per mode the online poses, keyframes and truth (.npz) here")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="companion configuration override (repeatable)")
    a = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING)
    modes = a.modes.split(",") if a.modes else (list(MODES) if loop_closure_available() else ["off"])
    route = lr.short_route() if a.short else lr.evaluation_route()
    wall0 = time.perf_counter()
    building, flight, src, runs, sim_s, dur = fly(route, modes, a.camera_hz, a.seed,
                                                  progress=lambda m: print(m, file=sys.stderr, flush=True), duration_s=a.duration,
                                                  sets=tuple(a.set))
    wall = time.perf_counter() - wall0
    if a.dump is not None:
        a.dump.mkdir(parents=True, exist_ok=True)
        for r in runs:
            rows = np.array(r.rows)
            kf = ev.keyframe_rows(r.slam.keyframes)
            p, rpy = flight.truth(rows[:, 0])
            pk, rk = flight.truth(kf[:, 0]) if len(kf) else (np.zeros((0, 3)), np.zeros((0, 3)))
            np.savez(a.dump / f"{r.mode}.npz", rows=rows, truth_p=p, truth_rpy=rpy, kf=kf, kf_truth_p=pk, kf_truth_rpy=rk,
                     closures=np.array([(c.old_id, c.new_id, *c.z_xy_psi) for c in closures_of(r.slam)]).reshape(-1, 5))
    results = [evaluate(r, building, flight.truth) for r in runs]
    stats = lr.speed_stats(flight.trajectory, dur)
    hdr = (f"route: {'short (one loop, floor 0)' if a.short else 'full'}{'' if a.duration is None else f' (first {dur:.0f} s only)'}: {route.length_m:.1f} m "
           f"(floor 0 {route.floor_length_m()[0]:.1f} m, floor 1 {route.floor_length_m()[1]:.1f} m), {dur:.0f} s of data, "
           f"speed max {stats['max_speed_m_s']:.2f} m/s (moving mean {stats['mean_moving_speed_m_s']:.2f}), "
           f"yaw rate max {stats['max_yaw_rate_deg_s']:.0f} deg/s, tilt max {stats['max_tilt_deg']:.1f} deg; "
           f"camera {a.camera_hz:g} Hz ({src.frames} frames); seed {a.seed}; config overrides {a.set or 'none'}; wall {wall:.0f} s "
           f"(sensor simulation {sim_s:.0f} s) for {len(runs)} pipeline(s)")
    text = "\n\n".join([hdr, table(results)] + [details(r) for r in results])
    if not loop_closure_available() or modes == ["off"]:
        text += ("\n\nLoop closure: only the 'off' column (without closure) was measured"
                 + ("" if loop_closure_available() else " (the companion's online SLAM has no `slam.loop_closure` yet)") + ".")
    print(text)
    if not a.no_write:
        FRAGMENT.parent.mkdir(parents=True, exist_ok=True)
        FRAGMENT.write_text(fragment(text, a))
        print(f"\nwritten {FRAGMENT.relative_to(ROOT)}", file=sys.stderr)
    return 0


def fragment(text: str, a) -> str:
    cmd = ("tools/bench/bench_loops.py" + (" --short" if a.short else "") + (f" --modes {a.modes}" if a.modes else "")
           + "".join(f" --set {x}" for x in getattr(a, "set", []) or []))
    return f"""## Loop closure on the carried two_floor_loops flight (issue 6, must show)

What: the companion's real `Pipeline` + `OnlineSlam` on the simulator's real laser, IMU,
barometer, attitude and camera models along a scripted route at flight height (1.2 m above each
floor) through `two_floor_loops` (paper Sect. IV-D, the vehicle carried), validated against the
building (corridor centre lines from the walls, >= 0.5 m clearance from every surface). One
sensor stream feeds one pipeline per mode: `off` is the baseline (no loop closure). Truth is
used only to measure; the map frame is fixed by the known take-off pose, no other alignment.
A closure is false when its relative pose is off the truth by > {ev.FALSE_XY_M} m or > {ev.FALSE_DEG:g} deg.
Wall error: mean distance of occupied cells to the nearest true wall face at 1.2 m. Shaft: the
stairwell's faces fitted on each floor's map, largest plan displacement between the floors over
a face, and the mean nearest-cell distance between the floors' shaft-wall cells.

Reproduce: `.venv/bin/python {cmd}`

{text}
"""


if __name__ == "__main__":
    raise SystemExit(main())
