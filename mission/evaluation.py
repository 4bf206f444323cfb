"""Evaluate a recorded flight against a scenario's expectations (pure numpy).

Inputs are a :class:`Recording` (ground truth from ``floorhop sim --out``, optionally the
companion's estimate, events and status; read by ``mission.report.load_recording``), the
:class:`~mission.scenario.Scenario` and its compiled building. Definitions (all truth-based
unless named otherwise; positions NED m, times simulated s):

- *airborne*: more than ``AIRBORNE_HEIGHT_M`` above the surface of the storey the vehicle is in
  (``Building.floor_index_at``), or moving faster than ``AIRBORNE_SPEED_M_S`` (so a climb through a
  stairwell past the upper floor's level stays airborne). Take-off is the first airborne sample,
  landing the last one; ``duration_s`` is the time between them.
- a waypoint is *reached* when the vehicle comes within its acceptance radius plus
  ``REACH_MARGIN_M`` horizontally and ``REACH_VERTICAL_M`` vertically, the waypoints in order.
- ``max_position_error_m``: largest distance from the straight legs through the waypoints, from
  the end of the approach to the first waypoint (once within reach, the distance to it shrinks
  slower than ``ARRIVED_SPEED_M_S``) until the last one is reached and held (the paper's Sect. IV-B hover and trajectory-following
  error; a single waypoint is the hover point itself).
- ``max_estimate_error_m``: largest |estimate - truth| (truth interpolated to the estimate's times);
  the estimate is the companion's when recorded, else the autopilot's EKF (motion capture).
- ``return_to_start_within_m``: landed on the start floor, horizontally within this of the start.
- ``no_collision``: no ``collision`` event; ``min_path_length_m``: flown length while airborne;
  ``floors_visited``: each listed floor was flown in; ``max_duration_s``: take-off to landing.
- map statistics (no expectation; ``stats["maps"]``), per SLAM layer of floor k: the *wall error*,
  mean (and 90th percentile) distance from the centres of the occupied cells (as saved, ROS
  trinary 0) to the nearest true wall face of floor k spanning ``MAP_WALL_HEIGHT_M`` above the
  floor (``Building.true_wall_segments``: faces, caps, jambs; slab edges are not walls), in the map
  frame as flown (no fit to the truth); and the layer's elevation when the map index gives it.

An expectation that cannot be evaluated (no estimate recorded, never took off) fails, with the
reason in its ``detail``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from mission.scenario import Route, Scenario

AIRBORNE_HEIGHT_M = 0.2
AIRBORNE_SPEED_M_S = 0.15
REACH_MARGIN_M = 0.25
REACH_VERTICAL_M = 0.5
ARRIVED_SPEED_M_S = 0.05
MAP_WALL_HEIGHT_M = 1.3  # height above the floor of the wall faces a SLAM layer is measured against


@dataclass
class GridMap:
    """A SLAM map layer as ROS map_server stores it: ``image`` (H, W) uint8 (0 occupied, 254 free,
    205 unknown), top row = largest map y; ``origin_xy_m`` the map-frame corner of the bottom-left
    cell; map x north, y east (the companion's world frame)."""

    image: np.ndarray
    resolution_m: float
    origin_xy_m: np.ndarray
    floor: int = 0
    elevation_m: float | None = None  # the layer's floor elevation (m, up) when the map index gives it

    def occupied_xy_m(self) -> np.ndarray:
        """Map-frame centres (K, 2) of the occupied cells (image value 0)."""
        rows, cols = np.nonzero(self.image == 0)
        h = self.image.shape[0]
        return self.origin_xy_m + (np.stack([cols, h - 1 - rows], axis=1) + 0.5) * self.resolution_m


def distance_to_segments(points_xy: np.ndarray, segments: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Distance (m) from each of ``points_xy`` (N, 2) to the nearest of ``segments`` (K, 2, 2)."""
    p = np.asarray(points_xy, float).reshape(-1, 2)
    seg = np.asarray(segments, float).reshape(-1, 2, 2)
    if len(seg) == 0:
        return np.full(len(p), np.inf)
    a, d = seg[:, 0], seg[:, 1] - seg[:, 0]
    dd = np.maximum((d * d).sum(1), 1e-12)
    out = np.empty(len(p))
    for i in range(0, len(p), chunk):
        q = p[i:i + chunk, None, :] - a[None]
        s = np.clip(np.einsum("nkj,kj->nk", q, d) / dd, 0.0, 1.0)
        out[i:i + chunk] = np.sqrt(((q - s[..., None] * d[None]) ** 2).sum(2).min(1))
    return out


def map_wall_error(building, floor: int, occupied_xy_m: np.ndarray, height_m: float = MAP_WALL_HEIGHT_M) -> dict:
    """Wall error of a map layer of ``floor``: mean / p90 distance (m) from the occupied cell
    centres ``occupied_xy_m`` (K, 2; map x north, y east) to the floor's true wall faces at
    ``height_m`` above it, and the number of cells (see the module docstring)."""
    d = distance_to_segments(occupied_xy_m, building.true_wall_segments(int(floor), height_m))
    if len(d) == 0:
        return {"cells": 0, "wall_error_mean_m": None, "wall_error_p90_m": None}
    return {"cells": int(len(d)), "wall_error_mean_m": float(d.mean()), "wall_error_p90_m": float(np.percentile(d, 90))}


@dataclass
class Recording:
    """One recorded flight. ``t_s`` (N,), ``pos_ned_m`` (N, 3): truth; ``est_*``: the companion's
    estimate (M samples; ``est_floor`` its floor index when known); ``ap_*``: the autopilot's own
    (EKF) estimate, invalid samples NaN; ``events``/``status``: JSON lines; ``maps``: SLAM layers."""

    t_s: np.ndarray
    pos_ned_m: np.ndarray
    est_t_s: np.ndarray | None = None
    est_pos_ned_m: np.ndarray | None = None
    est_floor: np.ndarray | None = None
    events: list[dict] = field(default_factory=list)
    status: list[dict] = field(default_factory=list)
    maps: dict[int, GridMap] = field(default_factory=dict)
    ap_t_s: np.ndarray | None = None
    ap_pos_ned_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        self.t_s = np.asarray(self.t_s, dtype=float).reshape(-1)
        self.pos_ned_m = np.asarray(self.pos_ned_m, dtype=float).reshape(-1, 3)
        if len(self.t_s) != len(self.pos_ned_m) or len(self.t_s) < 2:
            raise ValueError(f"recording: truth needs >= 2 samples with one time each (got {len(self.t_s)} times, "
                             f"{len(self.pos_ned_m)} positions)")
        if np.any(np.diff(self.t_s) < 0):
            raise ValueError("recording: truth times must not decrease")
        for tn, pn in (("est_t_s", "est_pos_ned_m"), ("ap_t_s", "ap_pos_ned_m")):
            if getattr(self, tn) is not None:
                setattr(self, tn, np.asarray(getattr(self, tn), dtype=float).reshape(-1))
                setattr(self, pn, np.asarray(getattr(self, pn), dtype=float).reshape(-1, 3))
                if len(getattr(self, tn)) != len(getattr(self, pn)):
                    raise ValueError(f"recording: {tn} and {pn} differ in length")

    @property
    def has_estimate(self) -> bool:
        """The companion's estimate is there."""
        return self.est_t_s is not None and len(self.est_t_s) > 0

    @property
    def has_autopilot_estimate(self) -> bool:
        return self.ap_t_s is not None and len(self.ap_t_s) > 0

    def estimate(self) -> tuple[np.ndarray, np.ndarray, str] | None:
        """(times, positions, source) of the estimate the expectations use: the companion's when
        recorded, else the autopilot's (a motion-capture flight); None when neither is."""
        if self.has_estimate:
            return self.est_t_s, self.est_pos_ned_m, "companion"
        if self.has_autopilot_estimate:
            return self.ap_t_s, self.ap_pos_ned_m, "autopilot"
        return None


@dataclass(frozen=True)
class ExpectationResult:
    name: str
    passed: bool
    value: object
    limit: object
    detail: str = ""


@dataclass
class Metrics:
    scenario: str
    passed: bool
    results: list[ExpectationResult]
    stats: dict

    def to_dict(self) -> dict:
        return {"scenario": self.scenario, "passed": self.passed,
                "expectations": {r.name: {"passed": r.passed, "value": r.value, "limit": r.limit, "detail": r.detail}
                                 for r in self.results},
                "stats": self.stats}


# ----------------------------------------------------------------------------------------------
def floor_indices(building, elevation_m: np.ndarray) -> np.ndarray:
    """``Building.floor_index_at`` for an array of elevations (m, up)."""
    floors = sorted(building.floors, key=lambda f: f.elevation_m)
    elev = np.array([f.elevation_m for f in floors])
    idx = np.array([f.index for f in floors])
    k = np.searchsorted(elev - 0.05, np.asarray(elevation_m, float), side="right") - 1
    return idx[np.clip(k, 0, len(idx) - 1)]


def airborne_mask(rec: Recording, building) -> np.ndarray:
    e = -rec.pos_ned_m[:, 2]
    floors = floor_indices(building, e)
    surface = np.array([building.floor(int(k)).elevation_m for k in floors])
    # speed of each sample: the faster of its two adjacent steps (repeated time stamps tolerated)
    step = np.linalg.norm(np.diff(rec.pos_ned_m, axis=0), axis=1) / np.maximum(np.diff(rec.t_s), 1e-6)
    speed = np.maximum(np.concatenate([step, [0.0]]), np.concatenate([[0.0], step]))
    return (e - surface > AIRBORNE_HEIGHT_M) | (speed > AIRBORNE_SPEED_M_S)


def reach_indices(rec: Recording, route: Route) -> list[int | None]:
    """Index of the sample where each waypoint is reached (in order), None from the first miss."""
    out: list[int | None] = []
    i0 = 0
    p = rec.pos_ned_m
    for w in route.waypoints:
        if i0 is None:
            out.append(None)
            continue
        dh = np.hypot(p[i0:, 0] - w.ned_m[0], p[i0:, 1] - w.ned_m[1])
        dv = np.abs(p[i0:, 2] - w.ned_m[2])
        hit = np.flatnonzero((dh <= w.acceptance_m + REACH_MARGIN_M) & (dv <= REACH_VERTICAL_M))
        if len(hit) == 0:
            out.append(None)
            i0 = None
            continue
        i = i0 + int(hit[0])
        out.append(i)
        i0 = i
    return out


def distance_to_polyline(points: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance (m) from each of ``points`` (N, 3) to the polyline ``poly`` (K, 3), K >= 1."""
    points = np.asarray(points, float)
    poly = np.asarray(poly, float)
    if len(poly) == 1:
        return np.linalg.norm(points - poly[0], axis=1)
    best = np.full(len(points), np.inf)
    for a, b in zip(poly[:-1], poly[1:]):
        e = b - a
        L2 = float(e @ e)
        s = np.clip(((points - a) @ e) / L2, 0.0, 1.0) if L2 > 0 else np.zeros(len(points))
        best = np.minimum(best, np.linalg.norm(points - (a + s[:, None] * e), axis=1))
    return best


def estimate_deltas(rec: Recording, t_s: np.ndarray | None, pos_ned_m: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """(times, estimate - truth (K, 3) m) over the finite samples inside the truth's time span."""
    if t_s is None or len(t_s) == 0:
        return np.zeros(0), np.zeros((0, 3))
    keep = (t_s >= rec.t_s[0]) & (t_s <= rec.t_s[-1]) & np.all(np.isfinite(pos_ned_m), axis=1)
    t = t_s[keep]
    truth = np.stack([np.interp(t, rec.t_s, rec.pos_ned_m[:, k]) for k in range(3)], axis=1)
    return t, pos_ned_m[keep] - truth


def estimate_errors(rec: Recording) -> tuple[np.ndarray, np.ndarray]:
    """(times, |estimate - truth| m) of the estimate the expectations use (``Recording.estimate``)."""
    e = rec.estimate()
    if e is None:
        return np.zeros(0), np.zeros(0)
    t, d = estimate_deltas(rec, e[0], e[1])
    return t, np.linalg.norm(d, axis=1)


def collision_events(rec: Recording) -> list[dict]:
    return [e for e in rec.events if e.get("event") == "collision" or e.get("type") == "collision"]


def flight_stats(scenario: Scenario, rec: Recording, building) -> dict:
    """Numbers the expectations and the report use (JSON-ready)."""
    route = scenario.route(building)
    air = airborne_mask(rec, building)
    idx = np.flatnonzero(air)
    p, t = rec.pos_ned_m, rec.t_s
    st: dict = {"samples": int(len(t)), "t_start_s": float(t[0]), "t_end_s": float(t[-1]), "took_off": bool(len(idx))}
    if len(idx):
        i0, i1 = int(idx[0]), int(idx[-1])
        seg = np.linalg.norm(np.diff(p, axis=0), axis=1)
        st.update(takeoff_t_s=float(t[i0]), landing_t_s=float(t[i1]), landed=bool(not air[-1]),
                  duration_s=float(t[i1] - t[i0]), path_length_m=float(seg[(air[:-1] & air[1:])].sum()),
                  floors_visited=sorted({int(k) for k in floor_indices(building, -p[idx, 2])}))
    else:
        st.update(landed=True, duration_s=0.0, path_length_m=0.0, floors_visited=[])
    start_floor = int(floor_indices(building, [-p[0, 2]])[0])
    end_floor = int(floor_indices(building, [-p[-1, 2]])[0])
    st.update(start_ned_m=[float(v) for v in p[0]], final_ned_m=[float(v) for v in p[-1]],
              final_offset_m=float(np.hypot(*(p[-1, :2] - p[0, :2]))), start_floor=start_floor, final_floor=end_floor)
    reach = reach_indices(rec, route)
    st["waypoints_total"] = len(route.waypoints)
    st["waypoints_reached"] = sum(r is not None for r in reach)
    st["reach_t_s"] = [float(t[r]) if r is not None else None for r in reach]
    # position error: from the first waypoint until the last one is reached (and held)
    if reach and reach[0] is not None:
        # start once the approach to the first waypoint is over (the distance shrinks slower than
        # ARRIVED_SPEED_M_S), so the climb towards it is not counted as error
        stop = reach[1] if len(reach) > 1 and reach[1] is not None else len(t)
        d0 = np.linalg.norm(p[reach[0]:stop] - route.waypoints[0].ned_m, axis=1)
        closing = -np.diff(d0) / np.maximum(np.diff(t[reach[0]:stop]), 1e-6)
        slow = np.flatnonzero(closing < ARRIVED_SPEED_M_S)
        a = reach[0] + (int(slow[0]) if len(slow) else int(np.argmin(d0)))
        if reach[-1] is not None:
            t_end = t[reach[-1]] + route.waypoints[-1].hold_s
            b = int(np.searchsorted(t, t_end, side="right"))
        else:
            b = int(idx[-1]) + 1 if len(idx) else len(t)
        b = max(b, a + 1)
        err = distance_to_polyline(p[a:b], np.array([w.ned_m for w in route.waypoints]))
        st.update(position_error_max_m=float(err.max()), position_error_max_t_s=float(t[a + int(np.argmax(err))]),
                  position_error_rms_m=float(np.sqrt(np.mean(err ** 2))), position_error_window_s=[float(t[a]), float(t[b - 1])])
    te, ee = estimate_errors(rec)
    if len(ee):
        st.update(estimate_source=rec.estimate()[2], estimate_error_max_m=float(ee.max()),
                  estimate_error_max_t_s=float(te[int(np.argmax(ee))]),
                  estimate_error_rms_m=float(np.sqrt(np.mean(ee ** 2))), estimate_error_final_m=float(ee[-1]),
                  estimate_samples=int(len(ee)))
    if rec.has_estimate and rec.has_autopilot_estimate:
        _, d = estimate_deltas(rec, rec.ap_t_s, rec.ap_pos_ned_m)
        if len(d):
            st["autopilot_estimate_error_max_m"] = float(np.linalg.norm(d, axis=1).max())
    st["collisions"] = len(collision_events(rec))
    if rec.maps:
        floors = {f.index for f in building.floors}
        st["maps"] = {str(k): {"elevation_m": gm.elevation_m,
                               **(map_wall_error(building, k, gm.occupied_xy_m()) if k in floors else {"cells": None})}
                      for k, gm in sorted(rec.maps.items())}
    return st


def evaluate(scenario: Scenario, recording: Recording, building) -> Metrics:
    """Pass/fail of each expectation of ``scenario`` on ``recording`` (see the module docstring)."""
    x = scenario.expect
    st = flight_stats(scenario, recording, building)
    res: list[ExpectationResult] = []

    def upper(name: str, limit, key: str, missing: str) -> None:
        if limit is None:
            return
        v = st.get(key)
        if v is None:
            res.append(ExpectationResult(name, False, None, limit, missing))
        else:
            at = st.get(key.replace("_max_m", "_max_t_s"))
            res.append(ExpectationResult(name, bool(v <= limit), round(float(v), 4), limit,
                                         f"largest at t={at:.2f} s" if at is not None else ""))

    upper("max_position_error_m", x.max_position_error_m, "position_error_max_m", "the first waypoint was never reached")
    upper("max_estimate_error_m", x.max_estimate_error_m, "estimate_error_max_m", "no estimate was recorded")
    if x.return_to_start_within_m is not None:
        d, why = st["final_offset_m"], ""
        if not st["took_off"]:
            why = "the vehicle never took off"
        elif not st["landed"]:
            why = "still flying at the end of the recording"
        elif st["final_floor"] != st["start_floor"]:
            why = f"landed on floor {st['final_floor']}, started on floor {st['start_floor']}"
        ok = not why and d <= x.return_to_start_within_m
        res.append(ExpectationResult("return_to_start_within_m", ok, round(d, 4), x.return_to_start_within_m, why))
    if x.all_items_reached:
        n, total = st["waypoints_reached"], st["waypoints_total"]
        miss = "" if n == total else f"waypoint {n} ({_label(scenario, building, n)}) was never reached"
        res.append(ExpectationResult("all_items_reached", n == total, f"{n}/{total}", True, miss))
    if x.no_collision:
        ev = collision_events(recording)
        detail = "; ".join(f"t={e.get('t_s', float('nan')):.2f} s {e.get('kind', '')}" for e in ev[:5])
        res.append(ExpectationResult("no_collision", not ev, len(ev), 0, detail))
    if x.max_duration_s is not None:
        why = "" if st["took_off"] else "the vehicle never took off"
        res.append(ExpectationResult("max_duration_s", bool(st["took_off"] and st["duration_s"] <= x.max_duration_s),
                                     round(st["duration_s"], 2), x.max_duration_s, why))
    if x.min_path_length_m is not None:
        res.append(ExpectationResult("min_path_length_m", bool(st["path_length_m"] >= x.min_path_length_m),
                                     round(st["path_length_m"], 2), x.min_path_length_m))
    if x.floors_visited:
        missing = sorted(set(x.floors_visited) - set(st["floors_visited"]))
        res.append(ExpectationResult("floors_visited", not missing, st["floors_visited"], list(x.floors_visited),
                                     f"never flew on floor(s) {missing}" if missing else ""))
    return Metrics(scenario.name, all(r.passed for r in res), res, st)


def _label(scenario: Scenario, building, i: int) -> str:
    w = scenario.route(building).waypoints[i]
    where = scenario.where(w.line) if not w.source else f"{w.source}:{w.line}"
    return f"{w.label} at {where}"
