"""The path-planning server on the onboard link (adapter): TRAJECTORY_REPRESENTATION_WAYPOINTS in,
answers out from compid 191, planning in a worker thread (PX4 1.11-1.14 obstacle-avoidance
interface; DESIGN.md "MAVLink", "Missions").

With COM_OBS_AVOID = 1 and our heartbeat, the autopilot sends a 5 x 11 waypoint block at 5 Hz in
AUTO.MISSION (point 0 its desired setpoint, point 1 the current item, point 2 the next) and flies
point 0 of our answer; no answer for FH_PLN_TOUT (0.5 s) means HOLD. Planning a new target
(RRT* + minimum-snap QP on the configuration space of the companion's map) takes tens to
hundreds of milliseconds, far more than the main loop may block, so:

1. The main thread (the one that owns the SLAM map) gets each request, takes a copy of the map
   layers when a plan or a check is due (:func:`companion.planning.map_cspace.snapshot_layers`),
   hands the job to the worker, and answers at once from the plan it has
   (:meth:`PlannerServer.follow`): the trajectory's reference, or a hold where the vehicle was
   when the target changed (no plan yet, or none found).
2. The worker builds the configuration space from the copy and plans from the vehicle's own
   pose estimate (not point 0, which runs along the straight leg, through walls) to point 1,
   within ``budget_s`` of wall time; the main thread installs the result with the next request.
   With ``require_map`` (default) and no observed cell in the map (SLAM off or not started), no
   plan is made: the answer is a hold, retried every ``retry_s``.
3. Every ``check_period_s`` (autopilot clock) the worker checks the rest of the followed
   trajectory against a newer map and, if the map now shows it blocked, plans again from where
   the vehicle is (``replans``); a failed plan is retried after ``retry_s``.
4. With ``plan_ahead`` and the worker idle, the leg after the current item (point 1 -> point 2)
   is planned while the vehicle flies to point 1 (``preplans``); when the autopilot moves on to
   that item and the vehicle is within ``plan_ahead_join_m`` of point 1, it is followed at once
   (``preplans_used``) instead of holding while a new plan is made. PX4 sends point 2 = point 1
   when the vehicle will pause at the item (a hold time, autocontinue 0, a loiter, a landing, the
   last item, a return to launch next): nothing is planned ahead.

:class:`PlannerNode` is that logic over plain arrays (``threaded=False`` runs the jobs inline, for
tests); :class:`MavlinkPlanner` adds the MAVLink conversion and sends the answer with
``time_usec`` in the autopilot's clock (TIMESYNC) when known; the application holds both through
:mod:`companion.link.planning_io`. Status (state, plans, replans,
failures, plan times) goes into the companion's status; plan events into its events.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections import deque
from dataclasses import dataclass
from typing import Callable

import numpy as np
from pymavlink.dialects.v20 import common as M

from companion.planning.map_cspace import LayerSnapshot, build_cspace
from companion.planning.planner_server import ROWS, PlannerServer, PlanState, check_request
from companion.planning.planning_config import PlanningConfig

log = logging.getLogger(__name__)

WAYPOINT_FIELDS = ("pos_x", "pos_y", "pos_z", "vel_x", "vel_y", "vel_z", "acc_x", "acc_y", "acc_z", "pos_yaw", "vel_yaw")
UINT16_MAX = 65535


# ------------------------------------------------------------------------------------------ wire conversion
def waypoints_from_message(msg) -> np.ndarray:
    """TRAJECTORY_REPRESENTATION_WAYPOINTS -> (5, 11) block (rows: points; columns x y z vx vy vz
    ax ay az yaw yaw_rate; NED, SI; NaN unused)."""
    return np.array([list(getattr(msg, f)) for f in WAYPOINT_FIELDS], dtype=float).T


def waypoints_message(block: np.ndarray, time_usec: int, commands=None) -> M.MAVLink_trajectory_representation_waypoints_message:
    """A (5, 11) block as TRAJECTORY_REPRESENTATION_WAYPOINTS; ``valid_points``: rows up to the
    last with a finite value."""
    b = check_request(block)
    rows = np.flatnonzero(np.isfinite(b).any(axis=1))
    valid = int(rows[-1]) + 1 if rows.size else 0
    fields = {f: [float(x) for x in b[:, k]] for k, f in enumerate(WAYPOINT_FIELDS)}
    cmds = [UINT16_MAX] * ROWS if commands is None else [int(c) & 0xFFFF for c in commands]
    return M.MAVLink_trajectory_representation_waypoints_message(int(time_usec), valid, command=cmds, **fields)


# ------------------------------------------------------------------------------------------ the node
@dataclass
class _Job:
    kind: str  # "plan", "check" or "next" (point 1 -> point 2, ahead)
    t_s: float
    start_ned: np.ndarray
    target_ned: np.ndarray
    snaps: list[LayerSnapshot]
    plan: PlanState | None = None  # the plan a check is about
    taken: bool = False  # the worker has it


@dataclass
class _Result:
    job: _Job
    plan: PlanState | None
    blocked: bool
    cspace_ms: float
    plan_ms: float
    error: str = ""


class PlannerNode:
    """Requests in, answers out, plans in a worker thread (see the module docstring).

    ``snapshot()`` returns the map layers to plan in (called on the caller's thread, the one
    that owns the map); ``wall_s`` is the clock of the planning budget."""

    def __init__(self, cfg: PlanningConfig | None = None, snapshot: Callable[[], list[LayerSnapshot]] = list,
                 threaded: bool = True, wall_s: Callable[[], float] = time.perf_counter):
        self.cfg = cfg = cfg or PlanningConfig()
        self.snapshot = snapshot
        self.wall_s = wall_s
        self.server = PlannerServer(cfg.server, np.random.default_rng(cfg.seed))
        self.vehicle_ned: np.ndarray | None = None
        self.vehicle_t_s = -math.inf
        self.autopilot_ned: np.ndarray | None = None
        self.autopilot_t_s = -math.inf
        self.hold_ned: np.ndarray | None = None
        self._job: _Job | None = None  # submitted, not yet installed
        self._result: _Result | None = None
        self._cv = threading.Condition()
        self._halt = False
        self._last_check_s = -math.inf
        self._failed_target: np.ndarray | None = None
        self._failed_t_s = -math.inf
        self._next: PlanState | None = None  # planned ahead: point 1 -> point 2
        self._next_ms = (float("nan"), float("nan"))  # plan and configuration-space ms of the plan made ahead
        self._next_key: np.ndarray | None = None  # (2, 3) the points it was asked for (also when it failed)
        self.counters = {"requests": 0, "answers": 0, "holds": 0, "plans": 0, "replans": 0, "failures": 0,
                         "checks": 0, "errors": 0, "preplans": 0, "preplans_used": 0}
        self.plan_ms: deque = deque(maxlen=200)
        self.cspace_ms: deque = deque(maxlen=200)
        self._events: list[dict] = []
        self.state = "idle"
        self._thread = None
        if threaded:
            self._thread = threading.Thread(target=self._work, name="planner", daemon=True)
            self._thread.start()

    # -------------------------------------------------------------------------- main thread
    def on_estimate(self, t_s: float, position_ned: np.ndarray) -> None:
        """The companion's pose estimate (autopilot clock, NED m)."""
        self.vehicle_t_s = float(t_s)
        self.vehicle_ned = np.asarray(position_ned, float).copy()

    def on_autopilot_position(self, t_s: float, position_ned: np.ndarray) -> None:
        """The autopilot's LOCAL_POSITION_NED (the same frame: EKF2 fuses our ODOMETRY); used
        only while no own estimate is fresh."""
        self.autopilot_t_s = float(t_s)
        self.autopilot_ned = np.asarray(position_ned, float).copy()

    def vehicle(self, t_s: float) -> np.ndarray | None:
        """Where the vehicle is: our own estimate, else the autopilot's, if fresh (else None)."""
        age = self.cfg.estimate_max_age_s
        if self.vehicle_ned is not None and abs(t_s - self.vehicle_t_s) <= age:
            return self.vehicle_ned
        if self.autopilot_ned is not None and abs(t_s - self.autopilot_t_s) <= age:
            return self.autopilot_ned
        return None

    def on_request(self, t_s: float, request: np.ndarray) -> np.ndarray:
        """One request block (autopilot clock ``t_s``) -> the answer block, at once."""
        req = check_request(request)
        self.counters["requests"] += 1
        srv = self.server
        self._install_result(t_s)
        veh = self.vehicle(t_s)
        pos = veh if veh is not None else (req[0, 0:3] if np.all(np.isfinite(req[0, 0:3])) else None)
        target = req[1, 0:3]
        if pos is not None and np.all(np.isfinite(target)):
            job = self._job
            pending = job is not None and job.kind == "plan" and not srv.needs_plan(target, _Probe(job.target_ned))
            if srv.needs_plan(target) and not pending and self._take_next(t_s, pos, target):
                pass  # the leg planned ahead is followed at once: no hold while planning
            elif srv.needs_plan(target) and not pending:
                if srv.plan is not None or self.hold_ned is None:
                    self.hold_ned = pos.copy()
                srv.plan = None  # stop following a path to another target
                retry = (self._failed_target is None or np.linalg.norm(self._failed_target - target) > srv.cfg.target_change_m
                         or t_s - self._failed_t_s >= self.cfg.retry_s)
                if job is None and retry:
                    self._submit(_Job("plan", t_s, pos.copy(), target.copy(), self.snapshot()))
            elif (srv.plan is not None and job is None and srv.cfg.replan_blocked
                  and t_s - self._last_check_s >= self.cfg.check_period_s):
                self._last_check_s = t_s
                self._submit(_Job("check", t_s, pos.copy(), target.copy(), self.snapshot(), plan=srv.plan))
            elif srv.plan is not None and job is None and self.cfg.plan_ahead:
                self._plan_ahead(t_s, target, req[2, 0:3])
        out = srv.follow(t_s, req, veh, self.hold_ned if srv.plan is None else None)
        if srv.plan is None:
            self.counters["holds"] += 1
            self.state = "planning" if self._job is not None and self._job.kind == "plan" else ("failed" if srv.failed else "holding")
        else:
            self.state = "following"
        if np.isfinite(out).any():
            self.counters["answers"] += 1
        return out

    def _plan_ahead(self, t_s: float, target: np.ndarray, next_ned: np.ndarray) -> None:
        """While following a plan to point 1, plan point 1 -> point 2 (the next item) once."""
        tol = self.server.cfg.target_change_m
        if not np.all(np.isfinite(next_ned)) or np.linalg.norm(next_ned - target) <= tol:
            return  # no next item, or the vehicle stops here (PX4: point 2 = point 1 when it will pause)
        key = np.array([target, next_ned])
        if self._next_key is not None and np.abs(self._next_key - key).max() <= tol:
            return  # done (or failed) already
        self._next_key, self._next = key, None
        self._submit(_Job("next", t_s, target.copy(), next_ned.copy(), self.snapshot()))

    def _take_next(self, t_s: float, pos: np.ndarray, target: np.ndarray) -> bool:
        """Install the plan made ahead for ``target`` if it starts where the vehicle is."""
        nxt, srv = self._next, self.server
        if nxt is None or srv.needs_plan(target, nxt) or np.linalg.norm(pos - nxt.path_ned[0]) > self.cfg.plan_ahead_join_m:
            return False
        self._next = None
        self.counters["preplans_used"] += 1
        srv.install(t_s, nxt)
        self._failed_target = None
        self._last_check_s = t_s
        self.hold_ned = None
        path = nxt.path_ned
        self._events.append({"t_s": t_s, "event": "planner_plan", "target_ned": nxt.target_ned, "start_ned": path[0],
                             "planned_ahead": True, "path_points": len(path),
                             "plan_ms": self._next_ms[0], "cspace_ms": self._next_ms[1],
                             "path_length_m": float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))),
                             "duration_s": nxt.traj.duration_s, "path_ned": np.round(path, 3)})
        return True

    def _submit(self, job: _Job) -> None:
        self._job = job
        if self._thread is None:
            self._result = self._run(job)
            return
        with self._cv:
            self._cv.notify_all()

    def _install_result(self, t_s: float) -> None:
        with self._cv:
            res, self._result = self._result, None
        if res is None:
            return
        self._job = None
        job, srv = res.job, self.server
        if res.error:
            self.counters["errors"] += 1
            log.warning("planner: %s", res.error)
        self.cspace_ms.append(res.cspace_ms)
        if job.kind == "next":
            self.counters["preplans"] += 1
            self.plan_ms.append(res.plan_ms)
            self._next = res.plan  # None: no path ahead; planned again when the target comes
            self._next_ms = (res.plan_ms, res.cspace_ms)
            return
        if job.kind == "check":
            self.counters["checks"] += 1
            if not res.blocked or srv.plan is not job.plan:
                return
            self.counters["replans"] += 1
            self._event(t_s, "replan", job, res)
        self.plan_ms.append(res.plan_ms)
        self.counters["plans"] += 1
        if res.plan is None:
            self.counters["failures"] += 1
            self._failed_target, self._failed_t_s = job.target_ned.copy(), t_s
            srv.install(t_s, None, replan=job.kind == "check")
            self.hold_ned = self.vehicle(t_s) if self.vehicle(t_s) is not None else job.start_ned
            self._event(t_s, "plan_failed", job, res)
            log.warning("planner: no path to %s", np.round(job.target_ned, 2).tolist())
            return
        self._failed_target = None
        srv.install(t_s, res.plan, replan=job.kind == "check")
        self._last_check_s = t_s
        self._event(t_s, "plan", job, res)

    def _event(self, t_s: float, name: str, job: _Job, res: _Result) -> None:
        ev = {"t_s": t_s, "event": f"planner_{name}", "target_ned": job.target_ned, "start_ned": job.start_ned,
              "plan_ms": res.plan_ms, "cspace_ms": res.cspace_ms}
        if res.plan is not None:
            path = res.plan.path_ned
            ev.update(path_points=len(path), path_length_m=float(np.sum(np.linalg.norm(np.diff(path, axis=0), axis=1))),
                      duration_s=res.plan.traj.duration_s, path_ned=np.round(path, 3))
        self._events.append(ev)

    def events(self) -> list[dict]:
        """The plan events since the last call (for the companion's events.jsonl)."""
        ev, self._events = self._events, []
        return ev

    def status(self) -> dict:
        pm, cm = np.array(self.plan_ms), np.array(self.cspace_ms)
        p = self.server.plan
        return {"state": self.state, **self.counters,
                "plan_ms_last": float(pm[-1]) if len(pm) else None, "plan_ms_mean": float(pm.mean()) if len(pm) else None,
                "plan_ms_max": float(pm.max()) if len(pm) else None,
                "cspace_ms_mean": float(cm.mean()) if len(cm) else None,
                "target_ned": None if p is None else p.target_ned,
                "progress": None if p is None else p.tau_s / max(p.traj.duration_s, 1e-9)}

    def wait_idle(self, timeout_s: float = 10.0) -> bool:
        """Wait (wall clock) until the submitted job is done; for tests and shutdown."""
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            with self._cv:
                if self._job is None or self._result is not None:
                    return True
                self._cv.wait(0.01)
        return False

    def close(self) -> None:
        with self._cv:
            self._halt = True
            self._cv.notify_all()
        if self._thread is not None:
            self._thread.join(timeout=5.0)

    # -------------------------------------------------------------------------- worker
    def _work(self) -> None:
        while True:
            with self._cv:
                while not self._halt and (self._job is None or self._result is not None or self._job.taken):
                    self._cv.wait(0.1)
                if self._halt:
                    return
                job = self._job
                job.taken = True
            res = self._run(job)
            with self._cv:
                self._result = res
                self._cv.notify_all()

    def _run(self, job: _Job) -> _Result:
        t0 = self.wall_s()
        cover = np.array([job.start_ned[:2], job.target_ned[:2]])
        h = -np.array([job.start_ned[2], job.target_ned[2]]) if job.plan is None else -job.plan.path_ned[:, 2]
        band = (float(h.min()), float(h.max()))
        if self.cfg.require_map and not any(np.any(sn.log_odds != 0.0) for sn in job.snaps):
            return _Result(job, None, True, 0.0, 0.0, "no map yet (nothing observed): holding")
        try:
            cs = build_cspace(job.snaps, self.cfg.map, cover, band)
            if job.kind == "check" and self.server.remaining_free(cs, job.plan):
                return _Result(job, None, False, (self.wall_s() - t0) * 1e3, 0.0)
            m = self.cfg.map.planning_margin_m
            cs_plan = build_cspace(job.snaps, self.cfg.map, cover, band, m) if m > 0 else None
        except ValueError as e:
            return _Result(job, None, True, (self.wall_s() - t0) * 1e3, 0.0, f"no configuration space: {e}")
        t1 = self.wall_s()
        cs_ms = (t1 - t0) * 1e3
        budget = self.cfg.budget_s
        plan = self.server.plan_path(job.t_s, job.start_ned, job.target_ned, cs,
                                     should_stop=lambda: self.wall_s() - t1 > budget, cs_plan=cs_plan)
        return _Result(job, plan, True, cs_ms, (self.wall_s() - t1) * 1e3)


class _Probe:
    """Stands in for a plan in :meth:`PlannerServer.needs_plan` (only its target is read)."""

    def __init__(self, target_ned: np.ndarray):
        self.target_ned = target_ned


# ------------------------------------------------------------------------------------------ MAVLink side
class MavlinkPlanner:
    """:class:`PlannerNode` on the onboard link: ``on_message(msg)`` for each received
    TRAJECTORY_REPRESENTATION_WAYPOINTS sends the answer with ``send(msg)``. ``autopilot_usec()``
    is now in the autopilot's clock (TIMESYNC), or None: the request's own ``time_usec`` is used."""

    def __init__(self, node: PlannerNode, send: Callable[[object], None],
                 autopilot_usec: Callable[[], int | None] = lambda: None):
        self.node = node
        self.send = send
        self.autopilot_usec = autopilot_usec

    MESSAGES = ("TRAJECTORY_REPRESENTATION_WAYPOINTS", "LOCAL_POSITION_NED")

    def on_message(self, msg) -> np.ndarray | None:
        """A received autopilot message of :attr:`MESSAGES`; returns the answer block sent (if any)."""
        typ = msg.get_type()
        if typ == "LOCAL_POSITION_NED":
            self.node.on_autopilot_position(msg.time_boot_ms * 1e-3, np.array([msg.x, msg.y, msg.z], float))
            return None
        if typ != "TRAJECTORY_REPRESENTATION_WAYPOINTS":
            return None
        t_s = msg.time_usec * 1e-6
        out = self.node.on_request(t_s, waypoints_from_message(msg))
        if not np.isfinite(out).any():
            return out  # nothing to say: the autopilot holds on its timeout
        now = self.autopilot_usec()
        self.send(waypoints_message(out, msg.time_usec if now is None else now, [UINT16_MAX] * ROWS))
        return out
