"""Mission execution in AUTO.MISSION (PX4 navigator ``Mission``/``MissionBlock``, reduced to what an
indoor vehicle needs): resolved items (``mission_store``) flown as legs, with acceptance radii,
hold times, take-off, landing, speed changes and the companion's path planner (``mission_planner``).

Without a planner, a point moves along each leg with a jerk-limited profile
(``trajectory.StraightLeg``: MPC_XY_CRUISE or DO_CHANGE_SPEED, MPC_Z_VEL_MAX_*, MPC_ACC_HOR,
MPC_ACC_UP_MAX/DOWN_MAX, MPC_JERK_AUTO) and is the position setpoint, its velocity and acceleration
the feed-forward; it waits for a lagging vehicle (no run-away carrot). An item is reached when the
vehicle is within its acceptance radius horizontally and NAV_MC_ALT_RAD vertically, then holds its
hold time (the leg point still finishes its stop at the item: the setpoint never jumps). With the
planner the same leg point is only the *desired* setpoint, sent as point 0 of
TRAJECTORY_REPRESENTATION_WAYPOINTS (point 1 the current item, point 2 the next one); the vehicle
flies the planner's point 0, and holds when no valid answer came for FH_PLN_TOUT. As PX4, point 2
repeats point 1 when the vehicle will stop at the current item (:meth:`MissionExecutor.planner_rows`),
so that a planner planning ahead never flies through it.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

import numpy as np

from autopilot_sim.firmware.mission_planner import PLANNER_COLS, UINT16_MAX, PlannerLink, planner_cmd
from autopilot_sim.firmware.mission_store import (
    DO_CHANGE_SPEED, NAV_COMMANDS, NAV_LAND, NAV_LOITER_TIME, NAV_RETURN_TO_LAUNCH, NAV_TAKEOFF, ResolvedItem,
)
from autopilot_sim.firmware.params import ParamStore
from autopilot_sim.firmware.trajectory import StraightLeg
from autopilot_sim.firmware.types import Estimate, TrajectorySetpoint

log = logging.getLogger(__name__)

LEG_LAG_MAX_M = 1.0  # the leg point waits when the vehicle is further behind than this


def leg_for(params: ParamStore, start_ned_m, end_ned_m, v_xy_m_s: float, v_up_m_s: float, v_down_m_s: float,
            v0_m_s: float = 0.0, a0_m_s2: float = 0.0) -> StraightLeg:
    """A jerk-limited leg with the trajectory limits of the parameters (MPC_ACC_HOR, MPC_ACC_UP_MAX,
    MPC_ACC_DOWN_MAX, MPC_JERK_AUTO) and the given speed limits."""
    g = params.get
    return StraightLeg(start_ned_m, end_ned_m, v_xy_m_s, v_up_m_s, v_down_m_s, float(g("MPC_ACC_HOR")),
                       float(g("MPC_ACC_UP_MAX")), float(g("MPC_ACC_DOWN_MAX")), float(g("MPC_JERK_AUTO")),
                       v0_m_s=v0_m_s, a0_m_s2=a0_m_s2)


@dataclass
class MissionOutput:
    """One step of the mission: the setpoint to fly (after the planner when it is used), the desired
    one (before), the items reached in this step and what the commander must do."""

    setpoint: TrajectorySetpoint
    desired: TrajectorySetpoint
    reached: list[int] = field(default_factory=list)
    finished: bool = False
    want_rtl: bool = False
    planner_failed: bool = False
    descending: bool = False


def _wrap(a: float) -> float:
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _yaw_toward(yaw: float, target: float, max_step: float) -> float:
    """``yaw`` moved towards ``target`` by at most ``max_step`` (rad), the short way round."""
    if not math.isfinite(target):
        return yaw
    if not math.isfinite(yaw):
        return target
    return _wrap(yaw + min(max(_wrap(target - yaw), -max_step), max_step))


class MissionExecutor:
    """Runs resolved items: legs, acceptance, hold times, takeoff, landing, speed changes, planner."""

    CLIMB, LEG, HOLD, DESCEND = "climb", "leg", "hold", "descend"

    def __init__(self, params: ParamStore):
        self.p = params
        self.items: list[ResolvedItem] = []
        self.index = 0
        self.finished = False
        self.started = False
        self.phase = self.LEG
        self.target = np.zeros(3)
        self._has_target = False
        self.leg: StraightLeg | None = None
        self.sp_pos = np.zeros(3)
        self.sp_vel = np.zeros(3)
        self.sp_acc = np.zeros(3)
        self.yaw_sp = math.nan
        self.yaw_target = math.nan
        self.hold_until = 0.0
        self.cruise_m_s = math.nan
        self.climb_m_s = math.nan
        self.descent_m_s = math.nan
        self.implicit_takeoff_z = math.nan
        self.planner = PlannerLink()

    # --- control -------------------------------------------------------------------------------
    def start(self, t_s: float, items: list[ResolvedItem], index: int, est: Estimate, landed: bool,
              sp_pos_ned_m: np.ndarray | None = None, yaw_sp_rad: float = math.nan) -> None:
        """Begin (or resume) at ``index``. On the ground, a first item that is not a takeoff gets an
        implicit climb to MIS_TAKEOFF_ALT above the current position first (as PX4's mission takeoff)."""
        self.items, self.index, self.finished, self.started = items, int(index), False, True
        self.sp_pos = np.array(est.position_ned_m if sp_pos_ned_m is None else sp_pos_ned_m, dtype=float)
        self.sp_vel = np.zeros(3)
        self.sp_acc = np.zeros(3)
        yaw = _heading(est.q)
        self.yaw_sp = yaw if not math.isfinite(yaw_sp_rad) else yaw_sp_rad
        self.yaw_target = self.yaw_sp
        self.cruise_m_s = self.climb_m_s = self.descent_m_s = math.nan
        self.planner.restart(t_s)
        first_nav = next((it for it in items[self.index:] if it.command in NAV_COMMANDS), None)
        self.implicit_takeoff_z = math.nan
        self._has_target = False
        if landed and first_nav is not None and first_nav.command != NAV_TAKEOFF:
            self.implicit_takeoff_z = float(est.position_ned_m[2]) - float(self.p.get("MIS_TAKEOFF_ALT"))
        self._enter(t_s, est)

    @property
    def planner_active(self) -> bool:
        return self.planner.active

    def set_planner_active(self, t_s: float, active: bool) -> None:
        self.planner.set_active(t_s, active)

    def planner_answer(self, t_s: float, waypoints: np.ndarray, valid_points: int) -> None:
        """The planner's TRAJECTORY_REPRESENTATION_WAYPOINTS (kept when its point 0 is usable)."""
        self.planner.on_answer(t_s, waypoints, valid_points)

    def planner_rows(self) -> tuple[np.ndarray, np.ndarray, int, int]:
        """Rows 1 and 2 of the planner request (current item, next item) and their MAV_CMD.

        As PX4 1.11-1.14 (navigator ``Mission::set_mission_items`` leaves the triplet's next invalid,
        "vehicle will be paused on current waypoint", and ``FlightTaskAuto`` then sends the current
        target as the next one), point 2 equals point 1 (same row, same command) when the vehicle
        stops at the current item: see :meth:`stops_at_current`. During the implicit take-off the
        current item is the climb (MAV_CMD_NAV_TAKEOFF) and the next one the first item (PX4 uses
        the mission item as the take-off's next position)."""
        r1 = np.full(PLANNER_COLS, np.nan)
        r2 = np.full(PLANNER_COLS, np.nan)
        c1 = c2 = UINT16_MAX
        if self.items and not self.finished:
            r1[0:3] = self.target
            r1[9] = self.yaw_target
            item = self.items[self.index]
            takeoff = self._implicit_takeoff()
            if takeoff:
                c1, nxt = NAV_TAKEOFF, self._next_nav(self.index)
            else:
                c1 = planner_cmd(item.command)
                nxt = None if self.stops_at_current() else self._next_nav(self.index + 1)
            if nxt is None:
                r2, c2 = r1.copy(), c1
            else:
                r2[0:3] = np.where(np.isnan(nxt.target_ned_m), self.target, nxt.target_ned_m)
                r2[9] = nxt.yaw_rad
                c2 = UINT16_MAX if takeoff else planner_cmd(nxt.command)  # after the climb: a plain waypoint
        return r1, r2, c1, c2

    def stops_at_current(self) -> bool:
        """Whether the vehicle stops at the current item, so the planner gets no next one (PX4): a
        hold time (param1 of NAV_WAYPOINT / NAV_LOITER_TIME; ``brake_for_hold``), autocontinue 0, a
        loiter (a LOITER setpoint: ``FlightTaskAuto`` sets next = current), a landing, or no next
        position item (the last one, or a return to launch comes first)."""
        if not self.items or self.finished:
            return True
        item = self.items[self.index]
        return (item.hold_s > 0.0 or not item.autocontinue or item.command in (NAV_LOITER_TIME, NAV_LAND)
                or self._next_nav(self.index + 1) is None)

    def _implicit_takeoff(self) -> bool:
        return self.phase == self.CLIMB and not math.isnan(self.implicit_takeoff_z)

    @property
    def current_seq(self) -> int:
        if not self.items:
            return 0
        return self.items[min(self.index, len(self.items) - 1)].seq

    # --- one step --------------------------------------------------------------------------------
    def update(self, t_s: float, dt_s: float, est: Estimate, landed: bool) -> MissionOutput:
        reached: list[int] = []
        out_flags = {}
        pos = np.asarray(est.position_ned_m, dtype=float)
        for _ in range(len(self.items) + 2):  # DO items and completed phases are passed in the same step
            if self.finished:
                break
            item = self.items[self.index]
            if item.command == DO_CHANGE_SPEED:
                self._change_speed(item)
                reached.append(item.seq)
                self._advance(t_s, est)
                continue
            if item.command == NAV_RETURN_TO_LAUNCH:
                reached.append(item.seq)
                self.finished = True
                out_flags["want_rtl"] = True
                break
            if not self._phase_done(t_s, pos, landed):
                break
            if self.phase == self.CLIMB and not math.isnan(self.implicit_takeoff_z):
                self.implicit_takeoff_z = math.nan  # the implicit takeoff is not an item
                self._enter(t_s, est)
                continue
            if self.phase == self.CLIMB and self._needs_leg(pos):
                self._start_leg(self.target)
                continue
            if self.phase == self.LEG and item.command == NAV_LAND:
                self.phase = self.DESCEND
                continue
            if self.phase == self.LEG and item.hold_s > 0.0:
                self.phase, self.hold_until = self.HOLD, t_s + item.hold_s
                continue
            reached.append(item.seq)
            if not item.autocontinue:
                self.finished = True
                break
            self._advance(t_s, est)
        desired = self._setpoint(dt_s, pos)
        out = MissionOutput(desired, desired, reached, finished=self.finished, **out_flags)
        out.descending = self.phase == self.DESCEND and not self.finished
        if self.planner.active and not self.finished and self.phase != self.DESCEND:
            flown, out.planner_failed = self.planner.flown(t_s, desired, float(self.p.get("FH_PLN_TOUT")))
            if flown is not None:
                out.setpoint = flown
        return out

    # --- internals -------------------------------------------------------------------------------
    def _phase_done(self, t_s: float, pos: np.ndarray, landed: bool) -> bool:
        if self.phase == self.CLIMB:
            return abs(pos[2] - self.leg.end[2]) <= float(self.p.get("NAV_MC_ALT_RAD"))
        if self.phase == self.LEG:
            item = self.items[self.index]
            horiz = float(np.hypot(*(pos[:2] - self.target[:2])))
            return horiz <= item.acceptance_radius_m and abs(pos[2] - self.target[2]) <= float(self.p.get("NAV_MC_ALT_RAD"))
        if self.phase == self.HOLD:
            return t_s >= self.hold_until
        return landed  # DESCEND

    def _needs_leg(self, pos: np.ndarray) -> bool:
        return float(np.hypot(*(pos[:2] - self.target[:2]))) > self.items[self.index].acceptance_radius_m

    def _next_nav(self, start: int) -> ResolvedItem | None:
        """The next position item from ``start``; None at a return to launch (the mission ends there)."""
        for it in self.items[start:]:
            if it.command == NAV_RETURN_TO_LAUNCH:
                return None
            if it.command in NAV_COMMANDS:
                return it
        return None

    def _advance(self, t_s: float, est: Estimate) -> None:
        self.index += 1
        if self.index >= len(self.items):
            self.index = len(self.items) - 1
            self.finished = True
            return
        self._enter(t_s, est)

    def _enter(self, t_s: float, est: Estimate) -> None:
        item = self.items[self.index]
        if item.command not in NAV_COMMANDS or item.command == NAV_RETURN_TO_LAUNCH:
            return
        if not math.isnan(self.implicit_takeoff_z):
            self.target = np.array([self.sp_pos[0], self.sp_pos[1], self.implicit_takeoff_z])
            self._has_target = True
            self._start_climb()
            return
        t = item.target_ned_m
        # NaN components: the previous item's target (land "here" means at the last waypoint, not
        # wherever the leg point was when that waypoint's acceptance radius was entered)
        base = self.target if self._has_target else self.sp_pos
        self.target = np.where(np.isnan(t), base, t)
        self._has_target = True
        if math.isfinite(item.yaw_rad):
            self.yaw_target = item.yaw_rad
        z = float(est.position_ned_m[2])
        if item.command == NAV_TAKEOFF and z - self.target[2] > float(self.p.get("NAV_MC_ALT_RAD")):
            self._start_climb()
        elif item.command == NAV_LAND:
            self.target[2] = self.sp_pos[2]
            self._start_leg(self.target)
        else:
            self._start_leg(self.target)

    def _limits(self) -> tuple[float, float, float]:
        """Speed limits of a leg (m/s): horizontal cruise, climb, descent (DO_CHANGE_SPEED or MPC_*)."""
        g = self.p.get
        xy = min(self.cruise_m_s if math.isfinite(self.cruise_m_s) else g("MPC_XY_CRUISE"), g("MPC_XY_VEL_MAX"))
        up = min(self.climb_m_s if math.isfinite(self.climb_m_s) else g("MPC_Z_VEL_MAX_UP"), g("MPC_Z_VEL_MAX_UP"))
        dn = min(self.descent_m_s if math.isfinite(self.descent_m_s) else g("MPC_Z_VEL_MAX_DN"), g("MPC_Z_VEL_MAX_DN"))
        return float(xy), float(up), float(dn)

    def _start_climb(self) -> None:
        _, _, dn = self._limits()
        end = np.array([self.sp_pos[0], self.sp_pos[1], self.target[2]])
        self.leg = leg_for(self.p, self.sp_pos, end, 0.0, float(self.p.get("MPC_TKO_SPEED")), dn)
        self.phase = self.CLIMB

    def _start_leg(self, end: np.ndarray) -> None:
        # keep the speed and acceleration along the new leg through a corner (their sideways parts are dropped)
        d = end - self.sp_pos
        n = float(np.linalg.norm(d))
        u = d / n if n > 1e-9 else np.zeros(3)
        leg = leg_for(self.p, self.sp_pos, end, *self._limits(), v0_m_s=float(self.sp_vel @ u), a0_m_s2=float(self.sp_acc @ u))
        self.leg, self.phase = leg, self.LEG
        if not math.isfinite(self.items[self.index].yaw_rad) and float(np.hypot(*(end[:2] - self.sp_pos[:2]))) > 0.5:
            self.yaw_target = math.atan2(end[1] - self.sp_pos[1], end[0] - self.sp_pos[0])

    def reanchor(self, delta_ned_m: np.ndarray) -> None:
        """The estimate jumped by ``delta_ned_m`` without the vehicle moving (see ``types.Estimate``):
        the leg point moves with it; the items are map coordinates and stay, so a leg from the moved
        point to the current target takes over, with the point's speed and acceleration. A climb
        stays vertical where it is; a descent lands where the vehicle is."""
        d = np.asarray(delta_ned_m, dtype=float)
        d_xy = d * np.array([1.0, 1.0, 0.0])
        self.sp_pos = self.sp_pos + d
        if not self.items:
            return
        if self.phase == self.DESCEND:
            self.target = self.target + d_xy
            return
        end = self.target
        if self.phase == self.CLIMB and self.leg is not None:
            end = self.leg.end + d_xy  # climb straight up from where it is
            if not math.isnan(self.implicit_takeoff_z):
                self.target = end.copy()  # the implicit take-off is not an item: its x/y are the vehicle's
            else:  # a take-off item without x/y took them from where the vehicle was
                free = np.isnan(self.items[self.index].target_ned_m) & np.array([True, True, False])
                self.target = np.where(free, self.target + d, self.target)
        old = self.leg
        u = end - self.sp_pos
        n = float(np.linalg.norm(u))
        u = u / n if n > 1e-9 else np.zeros(3)
        v0 = float(self.sp_vel @ u)
        a0 = float(self.sp_acc @ u)
        limits = old.limits[:3] if old is not None else self._limits()
        self.leg = leg_for(self.p, self.sp_pos, end, *limits, v0_m_s=v0, a0_m_s2=a0)

    def _change_speed(self, item: ResolvedItem) -> None:
        self.change_speed(item.speed_type, item.speed_m_s)

    def change_speed(self, speed_type: int, speed_m_s: float) -> None:
        """DO_CHANGE_SPEED: type 0/1 horizontal cruise, 2 climb, 3 descent; speed <= 0 restores the default."""
        v = speed_m_s if speed_m_s > 0 else math.nan
        if speed_type in (0, 1):
            self.cruise_m_s = v
        elif speed_type == 2:
            self.climb_m_s = v
        elif speed_type == 3:
            self.descent_m_s = v
        if self.leg is not None and self.phase == self.LEG:  # the running leg speeds up/down too
            self.leg = self.leg.with_limits(*self._limits())

    def _setpoint(self, dt_s: float, pos: np.ndarray) -> TrajectorySetpoint:
        max_yaw_step = math.radians(float(self.p.get("MPC_YAWRAUTO_MAX"))) * dt_s
        self.yaw_sp = _yaw_toward(self.yaw_sp, self.yaw_target, max_yaw_step)
        if self.phase == self.DESCEND:
            land_speed = float(self.p.get("MPC_LAND_SPEED"))
            self.sp_pos = np.array([self.target[0], self.target[1], pos[2]])
            self.sp_vel = np.array([0.0, 0.0, land_speed])
            self.sp_acc = np.zeros(3)
            return _descend_setpoint(self.target, land_speed, self.yaw_sp)
        if self.leg is None or (self.leg.done and (self.finished or self.phase == self.HOLD)):
            # holding at the target (a leg that is still running when its item is reached, inside
            # the acceptance radius, is flown to its end: the setpoint never jumps to the target)
            self.sp_pos, self.sp_vel, self.sp_acc = self.target.copy(), np.zeros(3), np.zeros(3)
        else:
            d = pos - self.sp_pos
            wait = (not self.planner.active) and math.sqrt(float(d @ d)) > LEG_LAG_MAX_M
            self.sp_pos, self.sp_vel, self.sp_acc = self.leg.update(dt_s, wait)
        return TrajectorySetpoint(self.sp_pos.copy(), self.sp_vel.copy(), self.sp_acc.copy(), yaw_rad=self.yaw_sp)


def _descend_setpoint(target: np.ndarray, speed_m_s: float, yaw: float) -> TrajectorySetpoint:
    """Hold x/y, descend at ``speed_m_s`` (z by velocity only), as PX4's land."""
    return TrajectorySetpoint(np.array([target[0], target[1], np.nan]), np.array([np.nan, np.nan, speed_m_s]), yaw_rad=yaw)


def _heading(q) -> float:
    w, x, y, z = (float(v) for v in q)
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
