"""The carried flight of the loop-closure evaluation (issue 6; paper Sect. IV-D: "the vehicle
carried at flight height"): a scripted route through ``two_floor_loops`` along its corridor centre
lines, validated against the building's geometry, turned into a smooth
:class:`companion.sources.sim_trajectory.Trajectory`, and a source that adds camera frames to
:class:`companion.sources.sim_trajectory.SimulatedFlight` (which renders laser, IMU, barometer and
attitude only).

Corridors (``docs/BUILDINGS.md``, the building file's header): per floor a 2.4 m ring whose centre
line is the rectangle x 1.4..62.6, y 1.4..42.6, a cross corridor along y at x = 32 and one along x
at y = 22; the stairwell shaft (x 2.8..5.8, y 2.8..5.3) opens west onto the ring (doorway x
3.2..5.6 in the block wall at y = 2.7). :func:`check_corridor_lines` checks from the walls that
every centre-line sample is a corridor middle (the walls on both sides at half the corridor width)
and :func:`check_clearance` that the whole trajectory keeps a clearance from every surface (walls,
slabs, ceilings) with the simulator's own proximity query.

Route legs are polylines at flight height; the speed along them is limited (cruise, slower round
corners, zero at stops, an acceleration bound), sampled in time, low-pass filtered and
interpolated by cubic splines, so the IMU's specific force and body rates (finite differences of
the trajectory) stay those of a smooth flight. Yaw follows the direction of travel, rate limited
(the vehicle turns on the spot where it stops, e.g. in the shaft), with a small wobble.

Tools only (evaluation); the companion never sees the route or the truth.
"""

from __future__ import annotations

import math
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d

from autopilot_sim.sensors.camera import Camera
from autopilot_sim.sensors.config import CameraConfig
from autopilot_sim.world.textures import texture_intensity
from companion.sources import ImageSample, ImuSample
from companion.sources.samples import AttitudeSample, BaroSample
from companion.sources.sim_trajectory import SimulatedFlight, Trajectory

BUILDING = "two_floor_loops"
CORRIDOR_WIDTH_M = 2.4
RING_X_M = (1.4, 62.6)  # south / north ring corridor centre lines (along y)
RING_Y_M = (1.4, 42.6)  # west / east ring corridor centre lines (along x)
CROSS_X_M = 32.0  # cross corridor along y
CROSS_Y_M = 22.0  # cross corridor along x
SHAFT_NE_M = (4.3, 4.05)  # the middle of the stairwell shaft
SHAFT_DOOR_X_M = 4.3  # middle of the shaft's doorway onto the west ring corridor
START_NE_M = (10.0, 1.4)  # the building's default take-off spot (west ring corridor), yaw 0
FLOOR_ELEVATIONS_M = (0.0, 3.6)
FLIGHT_HEIGHT_M = 1.2  # above each floor's surface


@dataclass
class Leg:
    """A polyline (plan points (N, 2), m) flown at ``height_m`` above floor ``floor`` (elevation
    ``FLOOR_ELEVATIONS_M[floor]``); the vehicle stops at its end (``dwell_s``) if ``stop``."""

    points_ne_m: list
    floor: int
    stop: bool = False
    dwell_s: float = 0.0


@dataclass
class Route:
    """3-D waypoints (N, 3) NED, m (a vertical segment is a climb, flown at the climb speed);
    ``stops``: waypoint index -> dwell (s)."""

    waypoints_ned_m: np.ndarray
    stops: dict[int, float]

    @property
    def length_m(self) -> float:
        return float(np.sum(np.linalg.norm(np.diff(self.waypoints_ned_m, axis=0), axis=1)))

    def floor_length_m(self, elevations=FLOOR_ELEVATIONS_M) -> list[float]:
        """Horizontal length flown at each floor's flight height (m)."""
        w = self.waypoints_ned_m
        out = [0.0] * len(elevations)
        for a, b in zip(w[:-1], w[1:]):
            if abs(a[2] - b[2]) < 1e-9:
                k = int(np.argmin([abs(-a[2] - e - FLIGHT_HEIGHT_M) for e in elevations]))
                out[k] += float(np.hypot(*(b[:2] - a[:2])))
        return out


def _z(floor: int) -> float:
    return -(FLOOR_ELEVATIONS_M[floor] + FLIGHT_HEIGHT_M)


def build_route(legs: list[Leg], start_dwell_s: float = 3.0) -> Route:
    """Join the legs: consecutive legs on different floors are linked by a vertical climb at the
    first point of the later leg (which must be in the shaft); every floor change stops before and
    after the climb."""
    pts: list[tuple[float, float, float]] = []
    stops: dict[int, float] = {}
    for leg in legs:
        z = _z(leg.floor)
        p = [(float(n), float(e), z) for n, e in leg.points_ne_m]
        if pts:
            if abs(pts[-1][2] - z) > 1e-9:  # a climb: vertical from the last point
                if math.hypot(pts[-1][0] - p[0][0], pts[-1][1] - p[0][1]) > 1e-6:
                    raise ValueError(f"a climb must start where the last leg ended, got {pts[-1]} then {p[0]}")
                stops.setdefault(len(pts) - 1, 2.0)
                stops[len(pts)] = max(leg.dwell_s, 4.0) if len(p) == 1 else 4.0  # the top: turn on the spot
            elif np.allclose(pts[-1], p[0]):
                p = p[1:]
        pts += p
        if leg.stop:
            stops[len(pts) - 1] = leg.dwell_s
    stops[0] = max(stops.get(0, 0.0), start_dwell_s)
    stops[len(pts) - 1] = max(stops.get(len(pts) - 1, 0.0), 2.0)
    w = np.array(pts, dtype=float)
    if np.any(np.linalg.norm(np.diff(w, axis=0), axis=1) < 1e-6):
        raise ValueError("route has a zero-length segment")
    return Route(w, stops)


# ---------------------------------------------------------------------------- the two routes
def _sw_loop(start, floor):
    """Round the SW block (west ring, cross corridor x = 32, cross corridor y = 22, south ring) from
    ``start`` on the west ring corridor, back to it: 102.4 m."""
    x0, y0 = RING_X_M[0], RING_Y_M[0]
    return [start, (CROSS_X_M, y0), (CROSS_X_M, CROSS_Y_M), (x0, CROSS_Y_M), (x0, y0), start]


def evaluation_route() -> Route:
    """The full evaluation flight (about 500 m). Floor 0: from the start round the SW block (west
    ring, cross corridor x = 32, cross corridor y = 22, south ring) back to the start; on along the
    west ring to the north ring corridor (floor 0's ``poster_5`` repeated on both walls), round the
    NW block through the cross corridor y = 22 and x = 32, back south along the west ring (the
    reverse direction) to the shaft. The climb. Floor 1: round the SW block, on past its start
    and round the NW block (the north ring corridor there repeats ``sign_6``/``sign_7``)."""
    x0, xn = RING_X_M
    y0 = RING_Y_M[0]
    xc, yc = CROSS_X_M, CROSS_Y_M
    s0 = START_NE_M
    door = (SHAFT_DOOR_X_M, y0)
    legs = [
        Leg(_sw_loop(s0, 0), 0),
        Leg([s0, (xc, y0), (xn, y0), (xn, yc), (xc, yc), (xc, y0), door], 0, stop=True, dwell_s=1.0),
        Leg([door, SHAFT_NE_M], 0, stop=True, dwell_s=3.0),
        Leg([SHAFT_NE_M, door], 1, stop=True, dwell_s=1.0),
        Leg([door, (xc, y0), (xc, yc), (x0, yc), (x0, y0), (xc, y0), (xn, y0), (xn, yc), (xc, yc), (xc, y0)], 1,
            stop=True, dwell_s=2.0),
    ]
    return build_route(legs)


def short_route() -> Route:
    """One loop on floor 0 (the test's shortened flight): round the SW block from the start and
    on past it for 12 m, so the closing pass overlaps what was first seen (102.4 + 12 m)."""
    s0 = START_NE_M
    loop = _sw_loop(s0, 0) + [(s0[0] + 12.0, s0[1])]
    return build_route([Leg(loop, 0)])


# ---------------------------------------------------------------------------- time law
@dataclass
class SpeedLimits:
    cruise_m_s: float = 0.8
    corner_m_s: float = 0.4
    corner_zone_m: float = 1.2  # the corner speed applies this far either side of a turn
    climb_m_s: float = 0.3
    accel_m_s2: float = 0.3
    yaw_rate_deg_s: float = 45.0
    smooth_s: float = 0.35  # Gaussian low-pass of the position samples
    yaw_smooth_s: float = 0.4
    sample_hz: float = 20.0
    yaw_wobble_deg: float = 2.0
    tilt_wobble_deg: float = 0.5


def route_trajectory(route: Route, lim: SpeedLimits | None = None, ds_m: float = 0.02) -> tuple[Trajectory, float]:
    """A smooth trajectory along ``route`` (see the module docstring) and its duration (s)."""
    lim = lim or SpeedLimits()
    w = route.waypoints_ned_m
    seg = np.diff(w, axis=0)
    seg_len = np.linalg.norm(seg, axis=1)
    # dense samples along the route, with the speed limit at each
    s_knots = np.concatenate([[0.0], np.cumsum(seg_len)])
    n = int(math.ceil(s_knots[-1] / ds_m)) + 1
    s = np.linspace(0.0, s_knots[-1], n)
    vmax = np.full(n, lim.cruise_m_s)
    seg_of = np.clip(np.searchsorted(s_knots, s, side="right") - 1, 0, len(seg) - 1)
    vertical = np.abs(seg[:, 2]) > 1e-6
    vmax[vertical[seg_of]] = lim.climb_m_s
    for i in range(1, len(w) - 1):
        a, b = seg[i - 1], seg[i]
        cosang = float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))
        if cosang < math.cos(math.radians(20.0)) or vertical[i - 1] or vertical[i]:
            near = np.abs(s - s_knots[i]) <= lim.corner_zone_m
            vmax[near] = np.minimum(vmax[near], lim.corner_m_s)
    stop_idx = [int(np.argmin(np.abs(s - s_knots[i]))) for i in sorted(route.stops)]
    vmax[stop_idx] = 0.0
    v = vmax.copy()
    for i in range(1, n):  # acceleration bound, forward and backward
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2 * lim.accel_m_s2 * ds_m))
    for i in range(n - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * lim.accel_m_s2 * ds_m))
    dt = 2 * ds_m / np.maximum(v[:-1] + v[1:], 1e-9)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    # dwell at stops: the time jumps, the position stays
    dwell = np.zeros(n)
    for i, d in route.stops.items():
        dwell[int(np.argmin(np.abs(s - s_knots[i])))] += d
    t_in = t + np.concatenate([[0.0], np.cumsum(dwell)[:-1]])
    t_out = t + np.cumsum(dwell)
    tt = np.ravel(np.column_stack([t_in, t_out]))
    ss = np.repeat(s, 2)
    keep = np.concatenate([[True], np.diff(tt) > 1e-9])
    tt, ss = tt[keep], ss[keep]
    duration = float(tt[-1])
    tk = np.arange(0.0, duration + 1e-9, 1.0 / lim.sample_hz)
    sk = np.interp(tk, tt, ss)
    P = np.stack([np.interp(sk, s_knots, w[:, j]) for j in range(3)], axis=1)
    Ps = gaussian_filter1d(P, lim.smooth_s * lim.sample_hz, axis=0, mode="nearest")
    # yaw: direction of travel along the route (held on vertical segments), rate limited
    heading_seg = np.arctan2(seg[:, 1], seg[:, 0])
    for i in range(len(seg)):
        if vertical[i]:
            heading_seg[i] = heading_seg[i - 1] if i else 0.0
    seg_k = np.clip(np.searchsorted(s_knots, sk, side="right") - 1, 0, len(seg) - 1)
    at_end = sk >= s_knots[-1] - 1e-9
    seg_k[at_end] = len(seg) - 1
    target = heading_seg[seg_k]
    yaw = np.empty(len(tk))
    yaw[0] = target[0]
    step = math.radians(lim.yaw_rate_deg_s) / lim.sample_hz
    for k in range(1, len(tk)):
        d = math.remainder(target[k] - yaw[k - 1], 2 * math.pi)
        yaw[k] = yaw[k - 1] + max(-step, min(step, d))
    yaw = gaussian_filter1d(yaw, lim.yaw_smooth_s * lim.sample_hz, mode="nearest")
    wob = math.radians(lim.yaw_wobble_deg)
    yaw = yaw + wob * np.sin(2 * np.pi * 0.11 * tk) * np.clip(tk / 5.0, 0.0, 1.0)
    pos_spline = CubicSpline(tk, Ps, axis=0)
    yaw_spline = CubicSpline(tk, yaw)
    t_end = float(tk[-1])
    tw = math.radians(lim.tilt_wobble_deg)

    def position_ned(t):
        return pos_spline(np.clip(np.asarray(t, dtype=float), 0.0, t_end))

    def yaw_fn(t):
        return yaw_spline(np.clip(np.asarray(t, dtype=float), 0.0, t_end))

    def wobble(t):
        t = np.asarray(t, dtype=float)
        return tw * np.stack([np.sin(2 * np.pi * 1.1 * t), np.sin(2 * np.pi * 0.7 * t + 0.5)], axis=1)

    return Trajectory(position_ned, yaw_fn, wobble), t_end


# ---------------------------------------------------------------------------- validation
def _point_segment_distance(p: np.ndarray, segs: np.ndarray, chunk: int = 4096) -> np.ndarray:
    """Distance (M,) from points (M, 2) to the nearest of segments (K, 2, 2)."""
    a, d = segs[:, 0], segs[:, 1] - segs[:, 0]
    dd = np.maximum((d * d).sum(1), 1e-12)
    out = np.empty(len(p))
    for i in range(0, len(p), chunk):
        q = p[i:i + chunk]
        r = q[:, None, :] - a[None]
        u = np.clip(np.einsum("nkj,kj->nk", r, d) / dd, 0.0, 1.0)
        out[i:i + chunk] = np.min(np.linalg.norm(r - u[..., None] * d[None], axis=2), axis=1)
    return out


def check_corridor_lines(building, floor: int, tol_m: float = 0.05, step_m: float = 0.5) -> None:
    """Every point of the corridor centre lines (away from junctions) has its nearest wall face at
    half the corridor width (within ``tol_m``) or further (open doorways, junctions): raises
    ``ValueError`` naming the first point that is nearer a wall."""
    segs = building.true_wall_segments(floor, height_m=FLIGHT_HEIGHT_M)
    lines = [((RING_X_M[0], RING_Y_M[0]), (RING_X_M[1], RING_Y_M[0])), ((RING_X_M[0], RING_Y_M[1]), (RING_X_M[1], RING_Y_M[1])),
             ((RING_X_M[0], RING_Y_M[0]), (RING_X_M[0], RING_Y_M[1])), ((RING_X_M[1], RING_Y_M[0]), (RING_X_M[1], RING_Y_M[1])),
             ((CROSS_X_M, RING_Y_M[0]), (CROSS_X_M, RING_Y_M[1])), ((RING_X_M[0], CROSS_Y_M), (RING_X_M[1], CROSS_Y_M))]
    for a, b in lines:
        a, b = np.asarray(a, float), np.asarray(b, float)
        k = int(np.linalg.norm(b - a) / step_m) + 1
        p = a + np.linspace(0, 1, k)[:, None] * (b - a)
        d = _point_segment_distance(p, segs)
        bad = np.flatnonzero(d < CORRIDOR_WIDTH_M / 2 - tol_m)
        if len(bad):
            raise ValueError(f"floor {floor}: corridor centre-line point {p[bad[0]].round(2).tolist()} is "
                             f"{d[bad[0]]:.2f} m from a wall (expected >= {CORRIDOR_WIDTH_M / 2 - tol_m:.2f} m)")


def check_clearance(traj: Trajectory, duration_s: float, caster, min_clearance_m: float = 0.5,
                    dt_s: float = 0.25) -> float:
    """Smallest clearance (m) from the trajectory to any surface of the building (the simulator's
    ``Raycaster.proximity``: walls, floors, ceilings, slab edges of the shaft), sampled every
    ``dt_s``; raises ``ValueError`` with the time and place if it falls below ``min_clearance_m``."""
    t = np.arange(0.0, duration_s + 1e-9, dt_s)
    p = traj.position_ned(t)
    worst = math.inf
    for ti, pi in zip(t, p):
        c = float(caster.proximity(pi).clearance_m)
        worst = min(worst, c)
        if c < min_clearance_m:
            raise ValueError(f"route passes {c:.2f} m from a surface at t={ti:.1f} s, NED {pi.round(2).tolist()}"
                             f" (need >= {min_clearance_m} m)")
    return worst


def speed_stats(traj: Trajectory, duration_s: float, dt_s: float = 0.05) -> dict:
    """Horizontal speed (m/s), yaw rate (deg/s) and tilt (deg) of the trajectory."""
    t = np.arange(0.0, duration_s, dt_s)
    p = traj.position_ned(t)
    v = np.hypot(*np.diff(p[:, :2], axis=0).T) / dt_s
    yaw = traj.yaw(t)
    rpy = traj.rpy(t)
    moving = v > 0.05
    return {"max_speed_m_s": float(v.max()), "mean_moving_speed_m_s": float(v[moving].mean()),
            "max_yaw_rate_deg_s": float(np.degrees(np.abs(np.diff(yaw)).max() / dt_s)),
            "max_tilt_deg": float(np.degrees(np.abs(rpy[:, :2]).max()))}


# ---------------------------------------------------------------------------- camera source
class FlightWithCamera:
    """:class:`SimulatedFlight`'s samples with camera frames (``ImageSample``, mono8) rendered by
    the simulator's :class:`autopilot_sim.sensors.camera.Camera` at ``camera_hz`` from the true
    pose, each yielded when the flight's IMU/attitude stream has reached its time."""

    def __init__(self, flight: SimulatedFlight, camera_hz: float = 2.0, seed: int = 0,
                 camera_cfg: CameraConfig | None = None):
        self.flight = flight
        cfg = (camera_cfg or CameraConfig()).model_copy(update={"rate_hz": float(camera_hz)})
        self.camera = Camera(cfg, flight.caster, texture_intensity, np.random.default_rng(seed))
        self.period_s = 1.0 / float(camera_hz)
        self.frames = 0

    def _image(self, t: float) -> ImageSample:
        p, R = self.flight.trajectory.pose_at(np.array([t]))
        self.frames += 1
        return ImageSample(t, self.camera.render(t, p[0], R[0]))

    def __iter__(self) -> Iterator:
        t0 = self.flight.t0_s
        t_next = t0 + 0.5 * self.period_s
        t_end = t0 + self.flight.duration_s
        for s in self.flight:
            if isinstance(s, (ImuSample, AttitudeSample, BaroSample)):
                while t_next <= s.t_s and t_next <= t_end:
                    yield self._image(t_next)
                    t_next += self.period_s
            yield s
