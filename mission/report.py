"""Flight reports: read a recorded flight and write figures, ``metrics.json`` and ``report.md``.

Inputs (``load_recording``): ``truth.csv``, ``events.jsonl`` and the autopilot's own estimate
``estimate.csv`` (``xy_valid``/``z_valid`` columns; invalid rows are dropped) as ``floorhop sim
--out DIR`` writes them; optionally the companion's ``odometry.csv`` (columns ``t_s,north_m,
east_m,down_m`` first, a ``floor`` column if known), its ``status.jsonl`` (per-module CPU time and
share, floor) and ``events.jsonl``, and SLAM map layers as ROS map_server files (``map*.pgm`` +
``.yaml``, or the companion's ``maps/floor_<k>.pgm`` + ``.yaml``; the floor index is the number
in the name, ``map.pgm`` is floor 0). Files of a killed
run are fine: a torn last line is skipped.

Outputs (``write_report``) in DIR, drawn with matplotlib's Agg canvas (no pyplot state):

- ``floor_<k>.png``: the true (and estimated) trajectory over the building's drawing of floor k
  (``autopilot_sim.world.draw.draw_floor``), with the start and the waypoints of that floor;
  ``floor_<k>_map.png`` the same over the SLAM map layer of floor k when there is one;
- ``estimate_error.png``: estimate minus truth (horizontal, vertical, norm) over time, for the
  companion's and the autopilot's estimates;
- ``altitude.png``: elevation and floor index over time (truth, estimates);
- ``cpu.png``: CPU share of one core per companion module (as the paper's Fig. 6) when present;
- ``metrics.json``: every expectation's value, limit and pass/fail, and the flight statistics;
- ``report.md``: a summary with the figures.
"""

from __future__ import annotations

import json
import logging
import math
import re
from pathlib import Path

import numpy as np
import yaml
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from floorhop.errors import ConfigError
from floorhop.jsonl_file import read_jsonl
from mission.evaluation import GridMap, Metrics, Recording, estimate_deltas, evaluate, floor_indices
from mission.scenario import Scenario

log = logging.getLogger(__name__)

_TRUTH, _EST, _AP, _WP = "#d62728", "#1f77b4", "#2ca02c", "#ff7f0e"


# ----------------------------------------------------------------------------------------------
# reading


def _read_csv(path: Path, need: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Columns of a CSV with a header line; rows that do not parse (a torn last line) are skipped."""
    lines = path.read_text().splitlines()
    if not lines:
        raise ConfigError(f"{path}: empty file (expected a header with {', '.join(need)})")
    header = [h.strip() for h in lines[0].split(",")]
    missing = [c for c in need if c not in header]
    if missing:
        raise ConfigError(f"{path}:1: missing column(s) {missing} (header: {header})")
    rows = []
    for ln in lines[1:]:
        f = ln.split(",")
        if len(f) != len(header):
            continue
        try:
            rows.append([float(x) for x in f])
        except ValueError:
            continue
    a = np.array(rows, dtype=float).reshape(-1, len(header))
    return {h: a[:, i] for i, h in enumerate(header)}


def read_pgm(path: Path) -> np.ndarray:
    """A binary (P5) or ASCII (P2) 8-bit PGM image as (H, W) uint8."""
    data = path.read_bytes()
    tokens, pos = [], 0
    while len(tokens) < 4:
        m = re.compile(rb"\s*(#[^\n]*\n\s*)*([^\s#]+)").match(data, pos)
        if m is None:
            raise ConfigError(f"{path}: not a PGM image (truncated header)")
        tokens.append(m.group(2))
        pos = m.end()
    magic, w, h, maxval = tokens[0], int(tokens[1]), int(tokens[2]), int(tokens[3])
    if magic not in (b"P5", b"P2") or maxval > 255:
        raise ConfigError(f"{path}: only 8-bit P5/P2 PGM images are supported (got {magic!r}, max {maxval})")
    if magic == b"P5":
        img = np.frombuffer(data[pos + 1: pos + 1 + w * h], dtype=np.uint8)
    else:
        img = np.array(data[pos:].split()[: w * h], dtype=np.uint8)
    if img.size != w * h:
        raise ConfigError(f"{path}: image data is shorter than {w} x {h}")
    return img.reshape(h, w)


def _read_maps(dirs: list[Path]) -> dict[int, GridMap]:
    maps: dict[int, GridMap] = {}
    for d in dirs:
        for y in sorted(set(d.glob("map*.yaml")) | set(d.glob("floor_*.yaml"))):
            if y.name == "map_index.yaml":  # the companion's index of its floor_<k> layers, not a layer
                continue
            try:
                meta = yaml.safe_load(y.read_text()) or {}
                img = read_pgm(y.parent / meta.get("image", y.with_suffix(".pgm").name))
                digits = re.findall(r"\d+", y.stem)
                floor = int(digits[-1]) if digits else 0
                o = meta.get("origin", [0.0, 0.0, 0.0])
                maps[floor] = GridMap(img, float(meta["resolution"]), np.array(o[:2], float), floor)
            except (OSError, KeyError, ValueError, TypeError, yaml.YAMLError, ConfigError) as e:
                log.warning("map %s skipped: %s", y, e)
        idx = d / "map_index.yaml"
        if idx.exists():  # the companion's index: each floor's layer elevation
            try:
                for f in (yaml.safe_load(idx.read_text()) or {}).get("floors", []):
                    gm = maps.get(int(f["floor"]))
                    if gm is not None and f.get("elevation_m") is not None:
                        gm.elevation_m = float(f["elevation_m"])
            except (OSError, KeyError, ValueError, TypeError, AttributeError, yaml.YAMLError) as e:
                log.warning("map index %s skipped: %s", idx, e)
    return maps


def load_recording(sim_dir: str | Path, companion_dir: str | Path | None = None) -> Recording:
    """Read a recorded flight (see the module docstring for the files)."""
    sd = Path(sim_dir)
    cd = Path(companion_dir) if companion_dir is not None else sd
    truth_p = sd / "truth.csv"
    if not truth_p.exists():
        raise ConfigError(f"{truth_p}: no ground truth (run floorhop sim with --out {sd})")
    tr = _read_csv(truth_p, ("t_s", "north_m", "east_m", "down_m"))
    if len(tr["t_s"]) < 2:
        raise ConfigError(f"{truth_p}: fewer than 2 samples")
    rec_kw: dict = {}
    p = cd / "odometry.csv"
    if p.exists():
        es = _read_csv(p, ("t_s", "north_m", "east_m", "down_m"))
        if len(es["t_s"]):
            rec_kw.update(est_t_s=es["t_s"], est_pos_ned_m=np.stack([es["north_m"], es["east_m"], es["down_m"]], 1),
                          est_floor=es["floor"].astype(int) if "floor" in es else None)
    p = sd / "estimate.csv"
    if p.exists():
        ap = _read_csv(p, ("t_s", "north_m", "east_m", "down_m"))
        pos = np.stack([ap["north_m"], ap["east_m"], ap["down_m"]], 1)
        for flag in ("xy_valid", "z_valid"):  # the filter's numbers mean nothing while invalid
            if flag in ap:
                pos[ap[flag] < 0.5] = np.nan
        if len(ap["t_s"]):
            rec_kw.update(ap_t_s=ap["t_s"], ap_pos_ned_m=pos)
    events = []
    for p in {sd / "events.jsonl", cd / "events.jsonl"}:
        if p.exists():
            events += read_jsonl(p).records
    events.sort(key=lambda e: e.get("t_s", 0.0) if isinstance(e.get("t_s"), (int, float)) else 0.0)
    status = read_jsonl(cd / "status.jsonl", missing_ok=True).records
    return Recording(tr["t_s"], np.stack([tr["north_m"], tr["east_m"], tr["down_m"]], 1), events=events, status=status,
                     maps=_read_maps(list(dict.fromkeys([cd, sd, cd / "maps"]))), **rec_kw)


# ----------------------------------------------------------------------------------------------
# figures


def _figure(w: float, h: float) -> tuple[Figure, object]:
    fig = Figure(figsize=(w, h), dpi=120)
    FigureCanvasAgg(fig)
    return fig, fig.add_subplot(1, 1, 1)


def _masked(xy: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Points outside ``mask`` become NaN so a line breaks there."""
    out = np.array(xy, dtype=float, copy=True)
    out[~mask] = np.nan
    return out


def _plot_tracks(ax, rec: Recording, building, floor: int, est_floor: np.ndarray | None) -> None:
    on = floor_indices(building, -rec.pos_ned_m[:, 2]) == floor
    p = _masked(rec.pos_ned_m[:, :2], on)
    ax.plot(p[:, 1], p[:, 0], color=_TRUTH, lw=1.2, label="truth", zorder=7)
    e = rec.estimate()
    if e is not None:
        t, pos, source = e
        ef = est_floor if (source == "companion" and est_floor is not None) else floor_indices(building, -pos[:, 2])
        q = _masked(pos[:, :2], ef == floor)
        ax.plot(q[:, 1], q[:, 0], color=_EST, lw=1.0, ls="--", label=f"estimate ({source})", zorder=8)


def _plot_route(ax, scenario: Scenario, building, floor: int) -> None:
    r = scenario.route(building)
    s = r.start_ned_m
    if scenario.start.floor == floor:
        ax.plot([s[1]], [s[0]], marker="^", ms=8, color="black", ls="none", label="start", zorder=9)
    wps = [w for w in r.waypoints if floor_indices(building, [-w.ned_m[2]])[0] == floor]
    labels: dict[tuple[int, int], list[str]] = {}  # waypoints at one plan spot share a label
    for i, w in enumerate(r.waypoints):
        if floor_indices(building, [-w.ned_m[2]])[0] == floor:
            labels.setdefault((round(w.ned_m[0] * 20), round(w.ned_m[1] * 20)), []).append(str(i))
    for (n, e), names in labels.items():
        ax.annotate(",".join(names), (e / 20, n / 20), fontsize=6, color=_WP, xytext=(3, 3),
                    textcoords="offset points", zorder=10)
    if wps:
        ax.plot([w.ned_m[1] for w in wps], [w.ned_m[0] for w in wps], marker="o", ms=4, color=_WP, ls="none",
                label="waypoints", zorder=9)


def floor_figures(out: Path, scenario: Scenario, building, rec: Recording) -> list[str]:
    from autopilot_sim.world.draw import draw_floor

    floors = set(floor_indices(building, -rec.pos_ned_m[:, 2]).tolist()) | {scenario.start.floor}
    names = []
    lo, hi = building.bounds()[:, :2]
    w, h = hi[1] - lo[1] + 2, hi[0] - lo[0] + 2
    size = (max(4.5, 8.0 * w / max(w, h) + 1.5), max(3.5, 8.0 * h / max(w, h) + 1.0))
    for k in sorted(floors):
        fig, ax = _figure(*size)
        draw_floor(ax, building, k)
        _plot_tracks(ax, rec, building, k, rec.est_floor)
        _plot_route(ax, scenario, building, k)
        ax.legend(fontsize=6, loc="upper right")
        fig.tight_layout()
        name = f"floor_{k}.png"
        fig.savefig(out / name)
        names.append(name)
        gm = rec.maps.get(k)
        if gm is not None:
            fig, ax = _figure(*size)
            G = np.flipud(gm.image).T  # [x (north) ascending, y (east) ascending]
            x0, y0 = gm.origin_xy_m
            ax.imshow(G, cmap="gray", vmin=0, vmax=255, origin="lower", interpolation="nearest",
                      extent=(y0, y0 + G.shape[1] * gm.resolution_m, x0, x0 + G.shape[0] * gm.resolution_m))
            _plot_tracks(ax, rec, building, k, rec.est_floor)
            _plot_route(ax, scenario, building, k)
            ax.set_aspect("equal")
            ax.set_xlabel("y east (m)", fontsize=7)
            ax.set_ylabel("x north (m)", fontsize=7)
            ax.tick_params(labelsize=6)
            ax.set_title(f"{building.name} — SLAM map of floor {k}", fontsize=8)
            ax.legend(fontsize=6, loc="upper right")
            fig.tight_layout()
            name = f"floor_{k}_map.png"
            fig.savefig(out / name)
            names.append(name)
    return names


def error_figure(out: Path, rec: Recording) -> str | None:
    series = []
    if rec.has_estimate:
        series.append(("companion", _EST, estimate_deltas(rec, rec.est_t_s, rec.est_pos_ned_m)))
    if rec.has_autopilot_estimate:
        series.append(("autopilot EKF", _AP, estimate_deltas(rec, rec.ap_t_s, rec.ap_pos_ned_m)))
    series = [s for s in series if len(s[2][0])]
    if not series:
        return None
    fig = Figure(figsize=(7.5, 5.0), dpi=120)
    FigureCanvasAgg(fig)
    axes = fig.subplots(3, 1, sharex=True)
    for name, color, (t, d) in series:
        for ax, y in zip(axes, (np.hypot(d[:, 0], d[:, 1]), -d[:, 2], np.linalg.norm(d, axis=1))):
            ax.plot(t, y, color=color, lw=0.8, label=name)
    for ax, lab in zip(axes, ("horizontal (m)", "elevation (m)", "|error| (m)")):
        ax.set_ylabel(lab, fontsize=7)
        ax.grid(True, lw=0.3)
        ax.tick_params(labelsize=6)
    axes[0].legend(fontsize=6, loc="upper right")
    axes[0].set_title("estimate minus truth", fontsize=8)
    axes[-1].set_xlabel("simulated time (s)", fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "estimate_error.png")
    return "estimate_error.png"


def altitude_figure(out: Path, scenario: Scenario, building, rec: Recording) -> str:
    fig = Figure(figsize=(7.5, 4.5), dpi=120)
    FigureCanvasAgg(fig)
    ax, axf = fig.subplots(2, 1, sharex=True, gridspec_kw={"height_ratios": [3, 1]})
    e = -rec.pos_ned_m[:, 2]
    ax.plot(rec.t_s, e, color=_TRUTH, lw=1.0, label="truth")
    axf.step(rec.t_s, floor_indices(building, e), color=_TRUTH, lw=1.0, where="post", label="truth")
    if rec.has_autopilot_estimate:
        ax.plot(rec.ap_t_s, -rec.ap_pos_ned_m[:, 2], color=_AP, lw=0.8, ls=":", label="autopilot EKF")
    if rec.has_estimate:
        ax.plot(rec.est_t_s, -rec.est_pos_ned_m[:, 2], color=_EST, lw=0.8, ls="--", label="companion")
        ef = rec.est_floor if rec.est_floor is not None else floor_indices(building, -rec.est_pos_ned_m[:, 2])
        axf.step(rec.est_t_s, ef, color=_EST, lw=0.8, ls="--", where="post", label="companion")
    for f in building.floors:
        ax.axhline(f.elevation_m, color="#888", lw=0.5)
        ax.axhline(f.ceiling_elevation_m, color="#bbb", lw=0.5, ls=":")
    ax.set_ylabel("elevation (m)", fontsize=7)
    axf.set_ylabel("floor", fontsize=7)
    axf.set_yticks([f.index for f in building.floors])
    axf.set_xlabel("simulated time (s)", fontsize=7)
    for a in (ax, axf):
        a.grid(True, lw=0.3)
        a.tick_params(labelsize=6)
        a.legend(fontsize=6, loc="upper right")
    ax.set_title(f"{scenario.name}: altitude and floor", fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "altitude.png")
    return "altitude.png"


def cpu_shares(status: list[dict]) -> dict[str, float]:
    """Final CPU share of one core per module (the last status line that has ``modules``)."""
    for st in reversed(status):
        mods = st.get("modules")
        if isinstance(mods, dict) and mods:
            return {k: float(v.get("share", 0.0)) if isinstance(v, dict) else float(v) for k, v in mods.items()}
    return {}


def cpu_figure(out: Path, rec: Recording) -> str | None:
    shares = cpu_shares(rec.status)
    if not shares:
        return None
    fig = Figure(figsize=(7.5, 4.0), dpi=120)
    FigureCanvasAgg(fig)
    ax, axt = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1, 1.4]})
    names = sorted(shares, key=lambda k: -shares[k])
    ax.barh(names[::-1], [100 * shares[k] for k in names[::-1]], color=_EST)
    ax.set_xlabel("% of one core", fontsize=7)
    ax.set_title("CPU share per module (cf. paper Fig. 6)", fontsize=8)
    rows = [s for s in rec.status if isinstance(s.get("modules"), dict) and isinstance(s.get("t_s"), (int, float))]
    for k in names:
        axt.plot([s["t_s"] for s in rows], [100 * float((s["modules"].get(k) or {}).get("share", math.nan))
                                             if isinstance(s["modules"].get(k), dict) else math.nan for s in rows],
                 lw=0.8, label=k)
    axt.set_xlabel("simulated time (s)", fontsize=7)
    axt.set_ylabel("% of one core (cumulative)", fontsize=7)
    axt.legend(fontsize=5)
    for a in (ax, axt):
        a.tick_params(labelsize=6)
        a.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(out / "cpu.png")
    return "cpu.png"


# ----------------------------------------------------------------------------------------------
# metrics and summary


def _jsonable(v):
    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, (np.integer,)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(float(v)) else None
    if isinstance(v, np.bool_):
        return bool(v)
    return v


def _markdown(scenario: Scenario, building, m: Metrics, figures: list[str], rec: Recording,
              sections: list[str] | tuple[str, ...] = ()) -> str:
    s = m.stats
    lines = [f"# Flight report: {scenario.name}", "", scenario.description or "", "",
             f"- building: `{building.name}`, start ({scenario.start.north_m:g}, {scenario.start.east_m:g}) on floor "
             f"{scenario.start.floor}, flight mode `{scenario.flight}`",
             f"- scenario file: `{scenario.source}`",
             f"- result: **{'PASS' if m.passed else 'FAIL'}** "
             f"({sum(r.passed for r in m.results)}/{len(m.results)} expectations met)", "",
             "| expectation | value | limit | result | detail |", "|---|---|---|---|---|"]
    for r in m.results:
        lines.append(f"| {r.name} | {r.value} | {r.limit} | {'pass' if r.passed else '**FAIL**'} | {r.detail} |")
    lines += ["", "## Flight", ""]
    keys = [("duration_s", "flight time (s)"), ("path_length_m", "path length (m)"), ("floors_visited", "floors flown"),
            ("waypoints_reached", "waypoints reached"), ("final_offset_m", "final offset from start (m)"),
            ("position_error_max_m", "max position error (m)"), ("position_error_rms_m", "RMS position error (m)"),
            ("estimate_source", "estimate evaluated"), ("estimate_error_max_m", "max estimate error (m)"),
            ("estimate_error_rms_m", "RMS estimate error (m)"),
            ("autopilot_estimate_error_max_m", "max error of the autopilot's EKF (m)"),
            ("collisions", "collisions")]
    for k, text in keys:
        if k in s:
            v = s[k]
            lines.append(f"- {text}: {v:.3f}" if isinstance(v, float) else f"- {text}: {v}")
    for k, mp in (s.get("maps") or {}).items():
        el = "" if mp.get("elevation_m") is None else f" (layer at {mp['elevation_m']:.3f} m)"
        if mp.get("wall_error_mean_m") is not None:
            lines.append(f"- SLAM map of floor {k}{el}: wall error mean {100 * mp['wall_error_mean_m']:.2f} cm, "
                         f"p90 {100 * mp['wall_error_p90_m']:.2f} cm over {mp['cells']} occupied cells")
    shares = cpu_shares(rec.status)
    if shares:
        lines += ["", "## CPU share per module (% of one core)", ""]
        lines += [f"- {k}: {100 * v:.1f}" for k, v in sorted(shares.items(), key=lambda kv: -kv[1])]
    for sec in sections:
        lines += ["", sec.rstrip("\n")]
    lines += ["", "## Figures", ""] + [f"![{f}]({f})" for f in figures]
    return "\n".join(lines) + "\n"


def write_report(out_dir: str | Path, scenario: Scenario, building, recording: Recording,
                 metrics: Metrics | None = None, sections: list[str] | tuple[str, ...] = ()) -> Metrics:
    """Write figures, ``metrics.json`` and ``report.md`` into ``out_dir``; returns the metrics.
    ``sections``: extra markdown sections (e.g. ``floorhop fly``'s failsafe run and autopilot
    events), placed before the figures."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    m = metrics if metrics is not None else evaluate(scenario, recording, building)
    figures = floor_figures(out, scenario, building, recording)
    figures += [f for f in (error_figure(out, recording), altitude_figure(out, scenario, building, recording),
                            cpu_figure(out, recording)) if f]
    doc = m.to_dict()
    doc.update(building=building.name, scenario_file=scenario.source, flight=scenario.flight, figures=figures,
               cpu_share=cpu_shares(recording.status))
    _atomic_write(out / "metrics.json", json.dumps(_jsonable(doc), indent=2) + "\n")
    _atomic_write(out / "report.md", _markdown(scenario, building, m, figures, recording, sections))
    log.info("report of %s in %s: %s", scenario.name, out, "PASS" if m.passed else "FAIL")
    return m


def _atomic_write(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)

