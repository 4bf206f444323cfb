"""The path-planning server for AUTO.MISSION (PX4 1.11-1.14 obstacle-avoidance interface), pure.

The autopilot sends, at >= 5 Hz, a TRAJECTORY_REPRESENTATION_WAYPOINTS block (rows: 0 the
current position/velocity setpoint, 1 the current mission item, 2 the next; columns
``x y z vx vy vz ax ay az yaw yaw_rate``, NED, NaN unused) and flies point 0 of our answer;
with no answer for 0.5 s it holds. For each new target (row 1) this server plans a
collision-free path through the configuration space of the companion's own map (RRT* across
floors, shortcut), smooths it into a minimum-snap trajectory, and then answers every request
with the trajectory's state a little ahead of the vehicle: the reference time advances with
simulated time but is held back while the vehicle lags more than ``max_lag_m`` behind it, so a
slowed vehicle is never dragged. When no path is found it answers with the vehicle's current
position (a hold) and flags ``failed``, which the companion reports.

Point 0 of a PX4 request is the autopilot's *desired* setpoint (in a mission: a point running
along the straight leg, through walls), not the vehicle: a caller with its own pose estimate
passes it as ``vehicle_ned``. A start just outside free space (the vehicle on the ground below
the flight band, or closer to a wall than the clearance) is joined by a straight segment to the
nearest free point within ``rescue_m``, a goal only straight above or below it (never into a
wall); only those segments may leave free space. The minimum-snap trajectory's box corridor
beside each segment is the room the free space leaves there (its least clearance beyond the hard
clearance, at most ``trajectory.corridor_m``): centimetres in a 1 m door, so the smooth
trajectory stays in the door's narrow free band instead of being split again and again. When the minimum-snap trajectory cannot be kept
in free space (tight corners, after ``qp_splits`` subdivisions) the path is flown stop-and-go
(:mod:`companion.planning.stop_and_go`: rest at each corner, exactly on the path).

Two ways to use it: :meth:`PlannerServer.answer` plans inline (tests, offline); an asynchronous
driver (``companion/link/planner_io.py``) calls :meth:`PlannerServer.plan_path` in a worker
thread, :meth:`PlannerServer.install` with the result, and :meth:`PlannerServer.follow` for
every request (no planning: microseconds).

Speed. PX4 1.11-1.14 puts no speed in the request (``ObstacleAvoidance::updateAvoidanceDesiredWaypoints``:
points 1 and 2 carry NaN velocities; point 0 is the type-adapted target, NaN velocity for a
position waypoint); PX4-Avoidance reads MPC_XY_CRUISE and the mission's DO_CHANGE_SPEED instead.
Our autopilot's point 0 is its leg setpoint, whose velocity runs the leg at the mission's cruise
speed (DO_CHANGE_SPEED, MPC_XY_CRUISE, climb and descent limits): :class:`MissionSpeed` takes the
plateau of that speed, horizontal and vertical. A plan is made at the cruise speed known then (at
most ``trajectory.max_speed_m_s``) and *followed* with a time scale ``rate`` (the reference time
advances ``rate`` times simulated time; velocities scale by ``rate``, accelerations by ``rate``^2)
so that each segment's peak speed is the requested one (a speed change, a climb, a first leg
planned before any speed was seen), within the trajectory's speed and acceleration limits;
``rate`` changes at most ``speed_slew_per_s``. No speed seen (NaN, zero: a PX4 point 0), or ``mission_speed`` off: rate 1,
the configured speed.

Frames: requests and answers NED; the configuration space is (north, east, up).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Callable

import numpy as np

from companion.planning.configuration_space import ConfigurationSpace
from companion.planning.rrt_star import PlanResult, RrtStar, RrtStarConfig
from companion.planning.stop_and_go import stop_and_go_trajectory
from companion.planning.trajectory_qp import Trajectory, TrajectoryConfig, safe_trajectory
from floorhop.config import Section, param

ROWS, COLS = 5, 11


class PlannerServerConfig(Section):
    target_change_m: float = param(0.05, "a mission target that moves more than this starts a new plan", "m", ge=0.0)
    max_lag_m: float = param(0.6, "hold the reference while the vehicle is farther than this behind it", "m", ge=0.05)
    lookahead_s: float = param(0.2, "answer with the reference this far ahead", "s", ge=0.0, le=5.0)
    replan_blocked: bool = param(True, "replan when the map shows the remaining path blocked")
    qp_splits: int = param(6, "subdivisions of a minimum-snap trajectory that leaves free space before the stop-and-go fallback", "", ge=0, le=20)
    rescue_m: float = param(0.8, "a start outside free space (on the ground, close to a wall) is joined straight to the nearest free point this close (a goal: only straight above or below)", "m", ge=0.0, le=3.0)
    min_corridor_m: float = param(0.05, "narrowest trajectory corridor beside a segment (the corridor is the segment's clearance beyond the hard clearance, capped by trajectory.corridor_m; narrower: OSQP stops converging)", "m", ge=0.0, le=1.0)
    mission_speed: bool = param(True, "fly the autopilot's cruise speed (read from point 0's velocity, see MissionSpeed), at most the trajectory's own limits; off: always trajectory.max_speed_m_s")
    speed_slew_per_s: float = param(1.0, "how fast the time scale of a followed trajectory (flown speed / planned speed) may change", "1/s", ge=0.01, le=10.0)
    max_segment_m: float = param(1.0, "straight path segments longer than this are divided (collinear points) so the trajectory can cruise between its rests", "m", ge=0.2, le=100.0)
    rrt: RrtStarConfig = RrtStarConfig()
    trajectory: TrajectoryConfig = TrajectoryConfig()


class MissionSpeed:
    """The speed the autopilot flies the mission at, from point 0's velocity (NED m/s) in its
    requests: a horizontal (vertical) speed of at least ``min_m_s`` that changed less than
    ``plateau_frac`` since the previous request, on a mostly horizontal (vertical) leg, is the
    cruise (climb or descent) speed; it holds until the next plateau. NaN: none seen yet. Until
    the first plateau, :attr:`xy_now_m_s` is the horizontal speed of the latest request (a leg
    point still speeding up), NaN when it was NaN or under ``min_m_s``."""

    def __init__(self, min_m_s: float = 0.05, plateau_frac: float = 0.03):
        self.min_m_s, self.plateau_frac = min_m_s, plateau_frac
        self.xy_m_s = math.nan
        self.z_m_s = math.nan
        self.xy_now_m_s = math.nan
        self._prev: tuple[float, float] | None = None

    @property
    def xy_or_now_m_s(self) -> float:
        """The cruise speed, or before it is known the leg point's current horizontal speed."""
        return self.xy_m_s if math.isfinite(self.xy_m_s) else self.xy_now_m_s

    def update(self, velocity_ned_m_s: np.ndarray) -> None:
        v = np.asarray(velocity_ned_m_s, float)
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            self._prev = None
            self.xy_now_m_s = math.nan
            return
        h, z = float(np.hypot(v[0], v[1])), abs(float(v[2]))
        horizontal = h >= self.min_m_s and z <= 0.15 * h
        self.xy_now_m_s = h if horizontal else math.nan
        prev, self._prev = self._prev, (h, z)
        if prev is None:
            return
        if horizontal and abs(h - prev[0]) <= max(self.plateau_frac * h, 0.005):
            self.xy_m_s = h
        if z >= self.min_m_s and h <= 0.15 * z and abs(z - prev[1]) <= max(self.plateau_frac * z, 0.005):
            self.z_m_s = z


@dataclass
class PlanState:
    target_ned: np.ndarray
    path_ned: np.ndarray
    traj: Trajectory
    t0_s: float
    tau_s: float  # reference time along the trajectory
    last_t_s: float
    rate: float = 1.0  # time scale: d(tau)/dt (flown speed / planned speed), <= 1
    peaks_m_s: np.ndarray | None = None  # (segments, 4) planned peaks: see segment_peaks


def _to_up(p_ned: np.ndarray) -> np.ndarray:
    q = np.array(p_ned, float, copy=True)
    q[..., 2] = -q[..., 2]
    return q


def _to_ned(p_up: np.ndarray) -> np.ndarray:
    q = np.array(p_up, float, copy=True)
    q[..., 2] = -q[..., 2]
    return q


class PlannerServer:
    """``answer(t_s, request, cspace) -> (5, 11) block``; see the module docstring."""

    def __init__(self, cfg: PlannerServerConfig | None = None, rng: np.random.Generator | None = None):
        self.cfg = cfg or PlannerServerConfig()
        self.rng = rng or np.random.default_rng(0)
        self.plan: PlanState | None = None
        self.failed = False
        self.plans = 0
        self.replans = 0
        self.last_result: PlanResult | None = None
        self.speed = MissionSpeed()

    # ------------------------------------------------------------------ synchronous use
    def answer(self, t_s: float, request: np.ndarray, cspace: ConfigurationSpace,
               should_stop: Callable[[], bool] | None = None, vehicle_ned: np.ndarray | None = None) -> np.ndarray:
        req = check_request(request)
        pos = _position(req, vehicle_ned)
        target = req[1, 0:3]
        if pos is not None and np.all(np.isfinite(target)):
            if self.needs_plan(target):
                self.install(t_s, self.plan_path(t_s, pos, target, cspace, should_stop))
            elif self.cfg.replan_blocked and not self.remaining_free(cspace):
                self.replans += 1
                self.install(t_s, self.plan_path(t_s, pos, target, cspace, should_stop))
        return self.follow(t_s, req, vehicle_ned)

    # ------------------------------------------------------------------ building blocks
    def needs_plan(self, target_ned: np.ndarray, plan: "PlanState | None" = None) -> bool:
        """Is ``target_ned`` a new target for the installed plan (or ``plan``)?"""
        p = self.plan if plan is None else plan
        return p is None or float(np.linalg.norm(p.target_ned - np.asarray(target_ned, float))) > self.cfg.target_change_m

    def plan_path(self, t_s: float, start_ned, target_ned, cs: ConfigurationSpace,
                  should_stop: Callable[[], bool] | None = None, cs_plan: ConfigurationSpace | None = None) -> "PlanState | None":
        """Plan and smooth a path start -> target (NED) in ``cs``; None when there is none. Uses
        :attr:`rng`; touches no other state (safe in a worker thread while :meth:`follow` runs).
        With ``cs_plan`` (the same map with more clearance) the path is searched there first, so
        the smooth trajectory, checked against ``cs``, has room to deviate from it; where
        ``cs_plan`` has no path (a narrow door), ``cs`` is searched. Beware: a ``cs_plan`` with
        doors closed may still have a long detour round them; the map's configuration now keeps
        clearance with a cost in ``cs`` instead (``planning_margin_m = 0``: no ``cs_plan``)."""
        start_up, goal_up = _to_up(np.asarray(start_ned, float)), _to_up(np.asarray(target_ned, float))
        res = None
        self.last_result = None
        for space in ([cs_plan] if cs_plan is not None else []) + [cs]:
            a = nearest_free(space, start_up, self.cfg.rescue_m)
            b = nearest_free(space, goal_up, self.cfg.rescue_m, vertical_only=True)  # never into a wall
            if a is None or b is None:
                continue
            res = RrtStar(self.cfg.rrt).plan(space, a, b, self.rng, should_stop)
            self.last_result = res
            if res.ok:
                break
        if res is None or not res.ok:
            return None
        path = res.path
        if np.linalg.norm(a - start_up) > 1e-9:
            path = np.vstack([start_up, path])
        if np.linalg.norm(b - goal_up) > 1e-9:
            path = np.vstack([path, goal_up])
        extra = [(start_up, a), (b, goal_up)]

        def is_free(pts: np.ndarray) -> np.ndarray:
            ok = cs.is_free(pts)
            for p0, p1 in extra:
                if np.linalg.norm(p1 - p0) > 1e-9:
                    ok |= _near_segment(pts, p0, p1, 0.25)
            return ok

        hard, widest = cs.hard_clearance_m, self.cfg.trajectory.corridor_m

        def corridor_of(p_up: np.ndarray) -> np.ndarray:  # the room beside each segment (a door: cm)
            return np.clip(cs.min_clearance(p_up) - hard, self.cfg.min_corridor_m, widest)

        tcfg = self.trajectory_config()
        try:
            traj = safe_trajectory(densify(path, self.cfg.max_segment_m), is_free, tcfg, max_splits=self.cfg.qp_splits,
                                   corridor_of=corridor_of)
        except RuntimeError:  # overshoots at tight corners: stop at each corner instead (stays on the path)
            traj = stop_and_go_trajectory(path, tcfg)
        return PlanState(np.array(target_ned, float), _to_ned(path), traj, t_s, 0.0, t_s)

    def trajectory_config(self) -> TrajectoryConfig:
        """The trajectory configuration a plan is made with: the mission's cruise speed when known
        (:attr:`speed`), at most ``trajectory.max_speed_m_s``."""
        tc = self.cfg.trajectory
        v = self.speed.xy_m_s
        if not self.cfg.mission_speed or not math.isfinite(v) or v >= tc.max_speed_m_s:
            return tc
        return tc.model_copy(update={"max_speed_m_s": max(v, 0.05)})

    def install(self, t_s: float, plan: "PlanState | None", replan: bool = False) -> None:
        """Make ``plan`` (from :meth:`plan_path`, None: no path) the one followed from ``t_s``."""
        self.plans += 1
        self.replans += int(replan)
        self.failed = plan is None
        if plan is not None:
            plan.t0_s = plan.last_t_s = t_s
            plan.tau_s = 0.0
            plan.peaks_m_s = segment_peaks(plan.traj)
            plan.rate = self.rate_goal(plan)  # from rest: no velocity jump
        self.plan = plan

    def rate_goal(self, plan: PlanState) -> float:
        """The time scale that flies ``plan``'s current segment at the mission's speed (horizontal
        and vertical), never beyond the trajectory's limits (speed scales with the rate,
        acceleration with its square); 1 (as planned) without a known speed."""
        if not self.cfg.mission_speed:
            return 1.0
        n = len(plan.traj.durations)
        i = min(int(np.searchsorted(np.cumsum(plan.traj.durations), plan.tau_s, side="right")), n - 1)
        tc = self.cfg.trajectory
        r = math.inf
        for pk in plan.peaks_m_s[i:min(i + 2, n)]:  # this segment and the next: the slew is done before it
            wants = [w / p for w, p in ((self.speed.xy_or_now_m_s, pk[0]), (self.speed.z_m_s, pk[1])) if math.isfinite(w) and p > 1e-3]
            r = min(r, min(wants) if wants else 1.0, 1.02 * tc.max_speed_m_s / max(pk[2], 1e-3),
                    math.sqrt(1.02 * tc.max_accel_m_s2 / max(pk[3], 1e-3)))
        return float(max(r, 0.05))

    def follow(self, t_s: float, request: np.ndarray, vehicle_ned: np.ndarray | None = None,
               hold_ned: np.ndarray | None = None) -> np.ndarray:
        """The answer block for a request from the installed plan; without one (none yet, or
        none found) a hold at ``hold_ned`` (default: the vehicle)."""
        req = check_request(request)
        self.speed.update(req[0, 3:6])
        pos = _position(req, vehicle_ned)
        out = np.full((ROWS, COLS), np.nan)
        if pos is None:
            return out  # no valid current setpoint: no answer, the autopilot will hold
        p = self.plan
        if p is None or not np.all(np.isfinite(req[1, 0:3])) or self.needs_plan(req[1, 0:3]):
            out[0, 0:3] = pos if hold_ned is None else hold_ned
            out[0, 3:6] = 0.0
            out[0, 9] = req[0, 9]
            return out
        dt = max(0.0, t_s - p.last_t_s)
        p.last_t_s = t_s
        step = self.cfg.speed_slew_per_s * dt
        r_old = p.rate
        p.rate = r_old + float(np.clip(self.rate_goal(p) - r_old, -step, step))
        r_dot = (p.rate - r_old) / dt if dt > 0 else 0.0
        ref = p.traj.sample(p.tau_s)[0]
        if np.linalg.norm(_to_up(pos) - ref) < self.cfg.max_lag_m:
            p.tau_s = min(p.traj.duration_s, p.tau_s + dt * p.rate)
        tq = min(p.traj.duration_s, p.tau_s + self.cfg.lookahead_s * p.rate)
        # time scaling tau(t): dx/dt = r x', d2x/dt2 = r^2 x'' + r_dot x'
        x = _to_ned(p.traj.sample(tq)[0])
        v1 = _to_ned(p.traj.sample(tq, 1)[0])
        v = p.rate * v1
        a = p.rate ** 2 * _to_ned(p.traj.sample(tq, 2)[0]) + r_dot * v1
        out[0, 0:3], out[0, 3:6], out[0, 6:9] = x, v, a
        sp = np.hypot(v[0], v[1])
        out[0, 9] = np.arctan2(v[1], v[0]) if sp > 0.2 else (req[1, 9] if np.isfinite(req[1, 9]) else req[0, 9])
        return out

    def remaining_free(self, cs: ConfigurationSpace, plan: "PlanState | None" = None) -> bool:
        """Is the rest of the plan's trajectory (from its reference time) still free in ``cs``?
        The rescue segments at its ends are not checked."""
        p = self.plan if plan is None else plan
        if p is None:
            return True
        t = np.arange(p.tau_s, p.traj.duration_s, 0.1)
        if len(t) == 0:
            return True
        pts = p.traj.sample(t)
        ends = _to_up(p.path_ned[[0, -1]])
        far = (np.linalg.norm(pts - ends[0], axis=1) > self.cfg.rescue_m + 0.3) & \
              (np.linalg.norm(pts - ends[1], axis=1) > self.cfg.rescue_m + 0.3)
        return bool(cs.is_free(pts[far]).all()) if far.any() else True


def segment_peaks(traj: Trajectory, samples: int = 16) -> np.ndarray:
    """(segments, 4): each segment's peak horizontal, vertical and total speed (m/s) and peak
    acceleration (m/s^2)."""
    T = traj.durations
    s = (np.arange(samples) + 0.5) / samples
    t = ((np.cumsum(T) - T)[:, None] + T[:, None] * s[None, :]).ravel()
    v = traj.sample(t, 1).reshape(len(T), samples, 3)
    a = traj.sample(t, 2).reshape(len(T), samples, 3)
    return np.stack([np.hypot(v[..., 0], v[..., 1]).max(axis=1), np.abs(v[..., 2]).max(axis=1),
                     np.linalg.norm(v, axis=2).max(axis=1), np.linalg.norm(a, axis=2).max(axis=1)], axis=1)


def densify(path: np.ndarray, max_segment_m: float) -> np.ndarray:
    """``path`` (K, 3) with each segment longer than ``max_segment_m`` divided evenly."""
    out = [path[0]]
    for p0, p1 in zip(path[:-1], path[1:]):
        n = max(1, int(math.ceil(float(np.linalg.norm(p1 - p0)) / max_segment_m)))
        out.extend(p0 + (p1 - p0) * (k / n) for k in range(1, n + 1))
    return np.array(out)


def check_request(request: np.ndarray) -> np.ndarray:
    req = np.asarray(request, float)
    if req.shape != (ROWS, COLS):
        raise ValueError(f"planner request must be {ROWS}x{COLS}, got {req.shape}")
    return req


def _position(req: np.ndarray, vehicle_ned: np.ndarray | None) -> np.ndarray | None:
    """The vehicle's position: ``vehicle_ned`` when given and finite, else point 0 of the request."""
    if vehicle_ned is not None and np.all(np.isfinite(vehicle_ned)):
        return np.asarray(vehicle_ned, float)
    pos = req[0, 0:3]
    return pos if np.all(np.isfinite(pos)) else None


def nearest_free(cs: ConfigurationSpace, p_up: np.ndarray, radius_m: float, vertical_only: bool = False) -> np.ndarray | None:
    """``p_up`` itself if free, else the nearest free point (north, east, up) of a grid of
    candidates within ``radius_m`` (steps of about a cell, at most 0.1 m; only straight above or
    below with ``vertical_only``); None if there is none."""
    p = np.asarray(p_up, float)
    if cs.is_free(p[None])[0]:
        return p
    if radius_m <= 0:
        return None
    step = min(0.1, max(cs.res, radius_m / 12))
    k = np.arange(-radius_m, radius_m + 1e-9, step)
    if vertical_only:
        d = np.stack([np.zeros_like(k), np.zeros_like(k), k], axis=1)
    else:
        d = np.stack(np.meshgrid(k, k, k, indexing="ij"), axis=-1).reshape(-1, 3)
    r = np.linalg.norm(d, axis=1)
    d, r = d[r <= radius_m], r[r <= radius_m]
    cand = p + d
    free = cs.is_free(cand)
    if not free.any():
        return None
    return cand[free][int(np.argmin(r[free]))]


def _near_segment(pts: np.ndarray, a: np.ndarray, b: np.ndarray, tol_m: float) -> np.ndarray:
    """(N, 3) points within ``tol_m`` of the segment a-b."""
    ab = b - a
    t = np.clip(((pts - a) @ ab) / float(ab @ ab), 0.0, 1.0)
    return np.linalg.norm(pts - (a + t[:, None] * ab), axis=1) <= tol_m
