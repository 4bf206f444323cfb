"""Replay a flight's recorded companion inputs offline through the companion's ``Pipeline``
(issue 7: iterate on the estimator with a flight's exact inputs, with configuration overrides).

    .venv/bin/python -m tools.replay_inputs FLIGHT_DIR [--set key=value ...] [--config FILE] [--out poses.csv]

``FLIGHT_DIR`` is a ``floorhop fly --record-inputs`` output (``FLIGHT_DIR/companion/inputs.bin``,
``companion/companion_config.yaml``, ``sim/truth.csv``) or the path of an inputs file
(``floorhop companion --record-inputs FILE``). The configuration is the flight's own
(``companion_config.yaml``, or ``--config FILE`` instead) with the ``--set`` overrides on top;
the pipeline gets the SLAM hook the app builds for it (``companion.app.build_slam``), is fed
every recorded sample in recorded order and flushed where the app flushed
(:class:`companion.input_record_io.FlushMark`). No CPU clock is attached, so the replay is
deterministic (except with ``slam.loop_closure.worker=thread``: set ``...worker=inline``).

Printed: samples by type; the horizontal error of the replayed pose output against
``sim/truth.csv`` (truth interpolated at the output times: max, RMS, final, time of the max);
the same for the flight's own ``companion/odometry.csv`` when present, and how far the replay
is from it (0 when nothing was overridden). The pose output is what the app writes into
``odometry.csv`` (every ``OdometryOutput``; with lockstep the between-scan ones are not sent).

Not reproducible: visual loop closure and the visual velocity (``visual_velocity.enabled``, on
by default) when the recording has no images (the default: record with ``--record-images`` for
an exact replay, or compare with ``--set visual_velocity.enabled=false`` flights), and a
threaded loop closure's timing.
"""

from __future__ import annotations

import argparse
import logging
import math
import sys
import time
from collections import Counter
from pathlib import Path

import numpy as np

log = logging.getLogger("replay_inputs")


def resolve(target: str) -> tuple[Path, Path | None]:
    """(inputs file, flight directory or None) for a flight directory or an inputs file."""
    p = Path(target)
    if p.is_dir():
        if (p / "companion" / "inputs.bin").is_file():
            return p / "companion" / "inputs.bin", p
        if (p / "inputs.bin").is_file():
            return p / "inputs.bin", p.parent if p.name == "companion" else p
        raise SystemExit(f"{p}: no companion/inputs.bin (fly with --record-inputs)")
    if not p.is_file():
        raise SystemExit(f"{p}: no such file or directory")
    d = p.parent.parent if p.parent.name == "companion" else p.parent
    return p, d


def read_columns(path: Path, names: tuple[str, ...]) -> np.ndarray:
    """Named columns (N, len(names)) of a CSV file with a header line."""
    with open(path) as f:
        header = f.readline().strip().split(",")
    missing = [n for n in names if n not in header]
    if missing:
        raise SystemExit(f"{path}: no column(s) {missing} (has {header})")
    a = np.loadtxt(path, delimiter=",", skiprows=1, usecols=[header.index(n) for n in names], ndmin=2)
    return a


def horizontal_error(t_s: np.ndarray, ne_m: np.ndarray, truth: np.ndarray) -> dict | None:
    """Horizontal error of poses ``ne_m`` (N, 2) at ``t_s`` against ``truth`` (M, 3: t, north,
    east; interpolated at the pose times, those within the truth's span only)."""
    keep = (t_s >= truth[0, 0]) & (t_s <= truth[-1, 0])
    if not np.any(keep):
        return None
    t = t_s[keep]
    dn = ne_m[keep, 0] - np.interp(t, truth[:, 0], truth[:, 1])
    de = ne_m[keep, 1] - np.interp(t, truth[:, 0], truth[:, 2])
    e = np.hypot(dn, de)
    i = int(np.argmax(e))
    return {"n": int(len(e)), "max_m": float(e[i]), "t_max_s": float(t[i]), "rms_m": float(np.sqrt(np.mean(e * e))),
            "final_m": float(e[-1]), "t_final_s": float(t[-1])}


def common_times(a_s: np.ndarray, b_s: np.ndarray, tol_s: float = 1.5e-6) -> tuple[np.ndarray, np.ndarray]:
    """Indices (i, j) of the times of ``a_s`` with a time of ``b_s`` (sorted) within ``tol_s``
    (odometry.csv's times are printed to the microsecond)."""
    j = np.clip(np.searchsorted(b_s, a_s), 1, max(len(b_s) - 1, 1))
    j = np.where(np.abs(b_s[j - 1] - a_s) <= np.abs(b_s[np.minimum(j, len(b_s) - 1)] - a_s), j - 1, j)
    j = np.minimum(j, len(b_s) - 1)
    ok = np.abs(b_s[j] - a_s) <= tol_s
    return np.nonzero(ok)[0], j[ok]


def build_pipeline(cfg):
    """The pipeline and the SLAM hook exactly as ``floorhop companion`` builds them, without a CPU clock."""
    from companion.app import build_slam
    from companion.pipeline import Pipeline

    pipe = Pipeline(cfg)
    # the app's own builder: the same hook, map file and loop closure included
    pipe.slam = build_slam(cfg, pipe.altitude)
    return pipe


def replay(inputs: Path, cfg, until_s: float = math.inf, pose_rows: list | None = None, on_estimate=None) -> Counter:
    """Feed ``inputs`` through a fresh pipeline for ``cfg``; append (t, north, east, down, yaw,
    from_scan, floor) of every pose output the app would send to ``pose_rows``; returns the
    counts of the recorded objects by type."""
    from companion.input_record_io import FlushMark, read_inputs
    from companion.pipeline import OdometryOutput

    pipe = build_pipeline(cfg)
    skip_between = cfg.lockstep.enabled
    counts: Counter = Counter()

    def take(outs):
        for o in outs:
            if isinstance(o, OdometryOutput) and not (skip_between and o.between_scans):
                e = o.estimate
                if pose_rows is not None:
                    pose_rows.append((e.t_s, *e.position_ned_m, e.rpy_rad[2], int(o.from_scan), e.floor_index))
                if on_estimate is not None:
                    on_estimate(e, o.from_scan)

    t_report = 60.0
    wall0 = time.perf_counter()
    try:
        for s in read_inputs(inputs):
            counts[type(s).__name__] += 1
            if getattr(s, "t_s", 0.0) >= t_report:
                log.info("t = %.0f s of data, %.0f s wall", s.t_s, time.perf_counter() - wall0)
                t_report += 60.0
            if isinstance(s, FlushMark):
                take(pipe.flush())
                continue
            if getattr(s, "t_s", -math.inf) > until_s:
                take(pipe.flush())
                break
            take(pipe.push(s))
    finally:
        if hasattr(pipe.slam, "close"):
            pipe.slam.close()
    return counts


def _fmt(name: str, e: dict | None) -> str:
    if e is None:
        return f"{name:<8} no output within the truth's time span"
    return (f"{name:<8} max {e['max_m']:.3f} m (t {e['t_max_s']:.1f} s)  RMS {e['rms_m']:.3f} m  "
            f"final {e['final_m']:.3f} m (t {e['t_final_s']:.1f} s)  [{e['n']} poses]")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tools.replay_inputs", description=__doc__.split("\n\n")[0])
    ap.add_argument("flight", metavar="FLIGHT_DIR", help="a flight output directory, or an inputs file")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="configuration override (repeatable)")
    ap.add_argument("--config", metavar="FILE", help="configuration file instead of the flight's companion_config.yaml")
    ap.add_argument("--truth", metavar="CSV", help="truth file (default FLIGHT_DIR/sim/truth.csv)")
    ap.add_argument("--until", type=float, default=math.inf, metavar="S", help="stop at this sample time (s)")
    ap.add_argument("--out", metavar="FILE.csv", help="write the replayed poses (odometry.csv columns)")
    ap.add_argument("-v", "--verbose", action="count", default=0)
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.WARNING - 10 * min(args.verbose, 2), format="%(name)s %(levelname)s: %(message)s")

    from companion.app import Recorder
    from companion.config import CompanionConfig
    from companion.input_record_io import read_header
    from floorhop.config import load_config
    from floorhop.errors import FloorhopError

    inputs, flight = resolve(args.flight)
    cfg_file = Path(args.config) if args.config else (flight / "companion" / "companion_config.yaml" if flight else None)
    if cfg_file is not None and not cfg_file.is_file():
        if args.config:
            raise SystemExit(f"{cfg_file}: no such file")
        log.warning("%s not found: replaying with the default configuration", cfg_file)
        cfg_file = None
    try:
        meta = read_header(inputs)
        cfg = load_config(CompanionConfig, cfg_file, args.set)
    except FloorhopError as e:
        print(f"replay_inputs: error: {e}", file=sys.stderr)
        return 2
    if not meta.get("images") and cfg.visual_velocity.enabled:
        print("note: the recording has no images: no visual velocity in this replay (the odometry differs from the flight's)")
    lc = getattr(cfg.slam, "loop_closure", None)
    if lc is not None and cfg.slam.enabled and lc.enabled:
        if lc.worker == "thread":
            log.warning("slam.loop_closure.worker=thread: the replay is not deterministic (--set slam.loop_closure.worker=inline)")
        if not meta.get("images") and getattr(lc, "visual", False):
            print("note: the recording has no images: no visual loop closure in this replay")

    rows: list = []
    rec = None
    if args.out:
        rec = Recorder(None)
        rec.odom = open(args.out, "w", buffering=1 << 16)
        rec.odom.write(rec.HEADER)
    wall0 = time.perf_counter()
    try:
        counts = replay(inputs, cfg, args.until, rows, rec.odometry if rec is not None else None)
    except FloorhopError as e:
        print(f"replay_inputs: error: {e}", file=sys.stderr)
        return 2
    finally:
        if rec is not None:
            rec.close()
    wall = time.perf_counter() - wall0
    poses = np.array(rows, dtype=float).reshape(-1, 7)
    span = f"{poses[0, 0]:.1f}-{poses[-1, 0]:.1f} s" if len(poses) else "no poses"
    mb = inputs.stat().st_size / 1e6
    whole = not math.isfinite(args.until)  # the file's rate only when the whole of it was replayed
    rate = (f", {mb / (poses[-1, 0] - poses[0, 0]) * 60:.1f} MB/min"
            if whole and len(poses) > 1 and poses[-1, 0] > poses[0, 0] else "")
    print(f"replayed {inputs} ({mb:.1f} MB{rate}, images {'on' if meta.get('images') else 'off'}, config {cfg_file or 'defaults'}"
          f"{', ' + str(len(args.set)) + ' override(s)' if args.set else ''}) in {wall:.1f} s wall: {len(poses)} poses, {span}")
    print("samples: " + ", ".join(f"{k} {v}" for k, v in sorted(counts.items())))
    truth_file = Path(args.truth) if args.truth else (flight / "sim" / "truth.csv" if flight else None)
    flown_file = flight / "companion" / "odometry.csv" if flight else None
    flown = read_columns(flown_file, ("t_s", "north_m", "east_m")) if flown_file is not None and flown_file.is_file() else None
    if flown is not None and math.isfinite(args.until):
        flown = flown[flown[:, 0] <= args.until]  # the same stretch as the replay
    if truth_file is not None and truth_file.is_file():
        truth = read_columns(truth_file, ("t_s", "north_m", "east_m"))
        print("horizontal error against", truth_file)
        print(_fmt("replay", horizontal_error(poses[:, 0], poses[:, 1:3], truth) if len(poses) else None))
        if flown is not None:
            print(_fmt("flight", horizontal_error(flown[:, 0], flown[:, 1:3], truth)))
    else:
        print(f"no truth ({truth_file}): no error figures")
    if flown is not None and len(poses):
        i_r, i_f = common_times(poses[:, 0], flown[:, 0])
        as_csv = np.vectorize(lambda v: float(f"{v:.6f}"))(poses[i_r, 1:3]) if len(i_r) else np.zeros((0, 2))  # as odometry.csv prints them
        d = np.hypot(*(as_csv - flown[i_f, 1:3]).T) if len(i_r) else np.array([np.nan])
        print(f"replay vs flight odometry.csv: {len(i_r)} of {len(poses)} / {len(flown)} pose times in common, "
              f"max horizontal difference {np.nanmax(d):.6f} m")
    return 0


if __name__ == "__main__":
    sys.exit(main())
