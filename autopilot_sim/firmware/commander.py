"""The commander: arming, flight modes, failsafe reactions, and which setpoint is flown (PX4
``commander`` + the simple ``navigator``). Its parts:

- ``modes``: the modes, their PX4 custom_mode and the landed / system states reported;
- ``command_handler``: COMMAND_LONG / COMMAND_INT -> the actions below;
- ``arming_checks``: the pre-arm checks;
- ``land_detector``: landed / in air;
- ``navigator``: the setpoints of POSCTL, HOLD, TAKEOFF, LAND, RTL and DESCEND;
- ``mission_exec`` (AUTO.MISSION) and ``offboard`` (OFFBOARD) for the other two.

The output of :meth:`Commander.update` (every position-loop step, 100 Hz) is a
:class:`CommanderOutput`: a :class:`TrajectorySetpoint` for the position controller, or None with
``armed`` telling "motors idle" (armed on the ground, no climb asked) from "motors off".

Estimator resets: when the estimate's reset counters change (a vision re-anchor), the navigator,
the mission executor and the land detector move what they hold by the reset's delta before the
setpoint is made (see ``types.Estimate``); home and the mission items are map coordinates and stay.

The names the rest of the firmware and the tests import from here (modes, MAV_CMD / MAV_RESULT
values, the land detector, ...) are re-exported from those modules.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np

from autopilot_sim.firmware.api import CommandResult
from autopilot_sim.firmware.arming_checks import ARM_MAX_SPEED_M_S, ESTIMATE_MAX_AGE_S, arming_problem
from autopilot_sim.firmware.command_handler import (  # noqa: F401 - re-exported
    ACCEPTED, CMD_COMPONENT_ARM_DISARM, CMD_DO_CHANGE_SPEED, CMD_DO_FLIGHTTERMINATION, CMD_DO_PAUSE_CONTINUE,
    CMD_DO_REPOSITION, CMD_DO_SET_HOME, CMD_DO_SET_MISSION_CURRENT, CMD_DO_SET_MODE, CMD_MISSION_START,
    CMD_NAV_LAND, CMD_NAV_RETURN_TO_LAUNCH, CMD_NAV_TAKEOFF, DENIED, FAILED, FORCE_MAGIC,
    MAV_DO_REPOSITION_FLAGS_CHANGE_MODE, MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, TEMPORARILY_REJECTED, UNSUPPORTED,
    CommandHandler, refuse,
)
from autopilot_sim.firmware.failsafe import Action, FailsafeEvent, FailsafeMonitor, SEV_CRITICAL, SEV_INFO, SEV_WARNING
from autopilot_sim.firmware.land_detector import (  # noqa: F401 - re-exported
    LAND_SPINUP_S, TAKEOFF_DETECT_M, LandDetector, asks_climb, asks_descent,
)
from autopilot_sim.firmware.mission_exec import MissionExecutor
from autopilot_sim.firmware.mission_planner import PLANNER_COLS, PLANNER_ROWS, UINT16_MAX
from autopilot_sim.firmware.mission_store import (
    MISSION_STATE_ACTIVE, MISSION_STATE_COMPLETE, MISSION_STATE_NO_MISSION, MISSION_STATE_NOT_STARTED,
    MISSION_STATE_PAUSED, NAV_LAND, NAV_LOITER_UNLIM, NAV_TAKEOFF, GeoOrigin, MissionError, MissionStore,
    resolve_items,
)
from autopilot_sim.firmware.modes import (  # noqa: F401 - re-exported
    AUTO_SUB, CUSTOM_MODE, LANDED_IN_AIR, LANDED_LANDING, LANDED_ON_GROUND, LANDED_TAKEOFF, MAV_STATE_ACTIVE,
    MAV_STATE_CRITICAL, MAV_STATE_EMERGENCY, MAV_STATE_FLIGHT_TERMINATION, MAV_STATE_STANDBY, MODE_NAME, Mode,
    heading_rad, mode_from_px4, mode_group,
)
from autopilot_sim.firmware.navigator import NO_VZ_DESCENT_ACCEL_M_S2, Navigator  # noqa: F401 - re-exported
from autopilot_sim.firmware.offboard import OffboardInput
from autopilot_sim.firmware.params import ParamStore
from autopilot_sim.firmware.types import Estimate, TrajectorySetpoint

log = logging.getLogger(__name__)

__all__ = [
    "ACCEPTED", "ARM_MAX_SPEED_M_S", "AUTO_SUB", "CMD_COMPONENT_ARM_DISARM", "CMD_DO_CHANGE_SPEED",
    "CMD_DO_FLIGHTTERMINATION", "CMD_DO_PAUSE_CONTINUE", "CMD_DO_REPOSITION", "CMD_DO_SET_HOME",
    "CMD_DO_SET_MISSION_CURRENT", "CMD_DO_SET_MODE", "CMD_MISSION_START", "CMD_NAV_LAND", "CMD_NAV_RETURN_TO_LAUNCH",
    "CMD_NAV_TAKEOFF", "CUSTOM_MODE", "DENIED", "ESTIMATE_MAX_AGE_S", "FAILED", "FORCE_MAGIC", "LAND_SPINUP_S",
    "LANDED_IN_AIR", "LANDED_LANDING", "LANDED_ON_GROUND", "LANDED_TAKEOFF", "MAV_DO_REPOSITION_FLAGS_CHANGE_MODE",
    "MAV_MODE_FLAG_CUSTOM_MODE_ENABLED", "MAV_STATE_ACTIVE", "MAV_STATE_CRITICAL", "MAV_STATE_EMERGENCY",
    "MAV_STATE_FLIGHT_TERMINATION", "MAV_STATE_STANDBY", "MODE_NAME", "NO_VZ_DESCENT_ACCEL_M_S2", "TAKEOFF_DETECT_M",
    "TEMPORARILY_REJECTED", "UNSUPPORTED", "Commander", "CommanderOutput", "LandDetector", "Mode", "Navigator",
    "asks_climb", "asks_descent", "heading_rad", "mode_from_px4", "mode_group",
]


@dataclass
class CommanderOutput:
    """``setpoint`` for the position controller; None means motors idle (``armed``) or off."""

    setpoint: TrajectorySetpoint | None
    armed: bool


class Commander:
    """Arming, modes, commands and failsafe reactions; :meth:`update` returns the setpoint."""

    def __init__(self, params: ParamStore, mission: MissionStore, offboard: OffboardInput, failsafe: FailsafeMonitor):
        self.p = params
        self.mission = mission
        self.offboard = offboard
        self.failsafe = failsafe
        self.executor = MissionExecutor(params)
        self.land = LandDetector(params)
        self.nav = Navigator(params)
        self.commands = CommandHandler(self)
        self.mode = Mode.HOLD
        self.armed = False
        self.armed_t_s = math.nan
        self.has_flown = False
        self.landed_t_s = math.nan
        self.est: Estimate | None = None
        self.t_s = 0.0
        self.home_ned: np.ndarray | None = None
        self.home_yaw_rad = math.nan
        self.origin: GeoOrigin | None = None
        self.sensor_problem = ""  # set by the integration: why the sensors do not allow arming
        self.events: list[tuple[int, str]] = []
        self.reached: list[int] = []
        self.mission_state_started = False
        self._mission_version = -1
        self._mission_next: int | None = None  # where the next mission start begins (None: resume)
        self._last_sp: TrajectorySetpoint | None = None
        self._desired: TrajectorySetpoint | None = None
        self._reset_counters: tuple[int, int] | None = None

    # --- reporting --------------------------------------------------------------------------------
    def event(self, text: str, severity: int = SEV_INFO) -> None:
        log.log(logging.WARNING if severity <= SEV_WARNING else logging.INFO, "%s", text)
        self.events.append((severity, text))

    @property
    def custom_mode(self) -> int:
        return CUSTOM_MODE[self.mode]

    @property
    def landed(self) -> bool:
        return self.land.landed

    def landed_state(self) -> int:
        ex = self.executor
        if not self.armed or self.land.landed:
            return LANDED_ON_GROUND
        if self.mode == Mode.TAKEOFF or (self.mode == Mode.MISSION and ex.phase == ex.CLIMB):
            return LANDED_TAKEOFF
        if self.mode in (Mode.LAND, Mode.DESCEND) or (self.mode == Mode.RTL and self.nav.phase == "land") or \
                (self.mode == Mode.MISSION and ex.phase == ex.DESCEND):
            return LANDED_LANDING
        return LANDED_IN_AIR

    def system_status(self) -> int:
        if self.mode == Mode.TERMINATED:
            return MAV_STATE_FLIGHT_TERMINATION
        if not self.armed:
            return MAV_STATE_STANDBY
        if self.mode == Mode.DESCEND:
            return MAV_STATE_EMERGENCY
        critical = {"position_lost", "vision_lost", "offboard_lost", "gcs_lost", "companion_lost"}
        return MAV_STATE_CRITICAL if critical & set(self.failsafe.active) and not self.land.landed else MAV_STATE_ACTIVE

    def mission_state(self) -> int:
        if not self.mission.items:
            return MISSION_STATE_NO_MISSION
        if not self.mission_state_started:
            return MISSION_STATE_NOT_STARTED
        if self.executor.finished:
            return MISSION_STATE_COMPLETE
        return MISSION_STATE_ACTIVE if self.mode == Mode.MISSION else MISSION_STATE_PAUSED

    def mission_current_seq(self) -> int:
        return self.executor.current_seq if self.mission_state_started and self.executor.items else self.mission.current_seq

    # --- the control step ---------------------------------------------------------------------------
    def update(self, t_s: float, est: Estimate) -> CommanderOutput:
        dt = min(max(t_s - self.t_s, 0.0), 0.1)
        self.t_s, self.est = t_s, est
        self._check_estimator_reset(est)
        landed_before = self.land.landed
        landed = self.land.update(t_s, est, self.armed, self._last_sp)
        if self.armed and landed_before and not landed:
            self.has_flown = True
        if self.armed and landed and not landed_before:
            self.landed_t_s = t_s
            self.event("Landing detected")
        if not self.armed and landed and self.home_ned is None and self.position_ok(est):
            self.set_home(est.position_ned_m, heading_rad(est.q), announce=True)
        self._check_mission_change()
        in_air = self.armed and not landed
        for ev in self.failsafe.update(t_s, est, self.armed, in_air, mode_group(self.mode), self.offboard.age_s(t_s)):
            self._apply_failsafe(ev)
        if self.armed:
            self._auto_disarm(t_s)
        sp = None
        if self.armed and self.mode != Mode.TERMINATED:
            sp = self._mode_setpoint(t_s, dt, est)
        self._last_sp = sp
        if sp is not None and self.land.landed and not asks_climb(sp, est):
            return CommanderOutput(None, self.armed)  # spooled up on the ground, nothing asks to leave it
        return CommanderOutput(sp, self.armed)

    # --- commands and mode changes -------------------------------------------------------------------
    def command(self, t_s: float, command: int, params: list[float], frame: int = 0) -> CommandResult:
        """A COMMAND_LONG / COMMAND_INT (see ``command_handler``)."""
        return self.commands.handle(t_s, command, params, frame)

    def set_mode(self, t_s: float, mode: Mode, target: np.ndarray | None = None, yaw: float = math.nan) -> str:
        """Switch mode on request (command or failsafe); returns '' or the reason it is refused."""
        if self.mode == Mode.TERMINATED:
            return "flight terminated: restart the autopilot"
        est = self.est
        flying = self.armed and not self.land.landed
        if flying and "position_lost" in self.failsafe.active and mode not in (Mode.LAND, Mode.DESCEND):
            return "position estimate lost: only Land is possible"
        if flying and "vision_lost" in self.failsafe.active and mode not in (Mode.HOLD, Mode.POSCTL, Mode.LAND, Mode.DESCEND):
            return "vision lost: only Hold or Land are possible"
        if mode in (Mode.POSCTL, Mode.HOLD, Mode.TAKEOFF, Mode.RTL, Mode.MISSION) and not self.position_ok(est):
            return f"{MODE_NAME[mode]}: no valid local position estimate"
        if mode == Mode.OFFBOARD:
            ok, why = self.offboard.available(t_s, est)
            if not ok:
                return why
        if mode == Mode.RTL and self.home_ned is None:
            return "Return: no home position"
        if mode == Mode.MISSION:
            why = self._mission_ready()
            if why:
                return why
        self._enter_mode(t_s, mode, target, yaw)
        return ""

    def set_mission_current(self, t_s: float, seq: int) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: continue from ``seq`` (at once when flying the mission)."""
        if not self.mission.set_current(seq):
            return False
        self._mission_next = int(seq)
        if self.mode == Mode.MISSION and self.armed:
            self._enter_mode(t_s, Mode.MISSION, None, math.nan)
        return True

    def _enter_mode(self, t_s: float, mode: Mode, target: np.ndarray | None, yaw: float) -> None:
        if mode != self.mode:
            self.event(f"Mode: {MODE_NAME[mode]}")
        self.mode = mode
        if self.est is None:
            return
        self.nav.enter(t_s, mode, self.est, target, yaw, self.home_ned, self.armed and not self.land.landed)
        if mode == Mode.MISSION and self.armed:
            self._start_mission(t_s, self._mission_start_index())

    # --- origin / home --------------------------------------------------------------------------------
    def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None:
        if not all(math.isfinite(v) for v in (lat_deg, lon_deg, alt_m)) or abs(lat_deg) > 90 or abs(lon_deg) > 180:
            self.event(f"Global origin refused: {lat_deg}, {lon_deg}, {alt_m}", SEV_WARNING)
            return
        self.origin = GeoOrigin(float(lat_deg), float(lon_deg), float(alt_m))
        self.event(f"Global origin set: {lat_deg:.7f}, {lon_deg:.7f}, {alt_m:.2f} m")

    def set_home(self, pos, yaw: float, announce: bool) -> None:
        self.home_ned = np.asarray(pos, dtype=float).copy()
        self.home_yaw_rad = yaw
        if announce:
            self.event(f"Home set: {self.home_ned[0]:.2f}, {self.home_ned[1]:.2f}, {self.home_ned[2]:.2f} m NED")

    @staticmethod
    def position_ok(est: Estimate | None) -> bool:
        return est is not None and est.xy_valid and est.z_valid

    # --- arming ---------------------------------------------------------------------------------------
    def arming_problem(self, t_s: float) -> str:
        """Why arming would be refused now ('' when it would be accepted)."""
        return arming_problem(t_s, self.est, self.mode, self.sensor_problem, self.failsafe, self.offboard,
                              self._mission_ready, self.home_ned is not None)

    def arm(self, t_s: float, force: bool) -> CommandResult:
        if self.armed:
            return CommandResult(ACCEPTED)
        why = self.arming_problem(t_s) if not force else ("flight terminated: restart the autopilot" if self.mode == Mode.TERMINATED else "")
        if why:
            return refuse(DENIED, f"Arming denied: {why}")
        self.armed, self.armed_t_s, self.has_flown, self.landed_t_s = True, t_s, False, math.nan
        est = self.est
        if est is not None and self.position_ok(est):
            self.set_home(est.position_ned_m, heading_rad(est.q), announce=False)
            self.land.reset_on_ground(float(est.position_ned_m[2]))
        self.event("Armed" + (" (forced)" if force else ""))
        self._enter_mode(t_s, self.mode, None, math.nan)
        return CommandResult(ACCEPTED)

    def disarm(self, force: bool) -> CommandResult:
        if not self.armed:
            return CommandResult(ACCEPTED)
        if not self.land.landed and not force:
            return refuse(DENIED, "Disarming denied: not landed (force with param2 = 21196)")
        self._do_disarm("Disarmed" + (" (forced in air)" if force and not self.land.landed else ""))
        return CommandResult(ACCEPTED)

    def _do_disarm(self, text: str) -> None:
        self.armed = False
        self.event(text)

    def _auto_disarm(self, t_s: float) -> None:
        if not self.land.landed:
            return
        est = self.est
        if est is not None and math.isfinite(self.land.ground_z):
            # interlock: never cut the motors of a vehicle that is off its resting height or moving
            # vertically, whatever the land detector concluded (a hover just above the floor)
            if (self.land.ground_z - float(est.position_ned_m[2]) > 0.05
                    or (est.v_z_valid and abs(float(est.velocity_ned_m_s[2])) > 0.1)):
                return
        g = self.p.get
        if self.has_flown:
            delay, since = float(g("COM_DISARM_LAND")), self.landed_t_s
        else:
            delay, since = float(g("COM_DISARM_PRFLT")), self.armed_t_s
        if delay > 0.0 and math.isfinite(since) and t_s - since >= delay:
            self._do_disarm("Disarmed automatically after landing" if self.has_flown else "Disarmed: no takeoff after arming")

    def terminate(self, text: str) -> None:
        self.mode = Mode.TERMINATED
        self.armed = False
        self.event(text, SEV_CRITICAL)

    # --- failsafe -------------------------------------------------------------------------------------
    # the modes that already do what a failsafe action asks for (the action then changes nothing)
    _ALREADY = {Action.DESCEND: (Mode.LAND, Mode.DESCEND), Action.LAND: (Mode.LAND, Mode.DESCEND),
                Action.RTL: (Mode.RTL, Mode.LAND, Mode.DESCEND),
                Action.HOLD: (Mode.HOLD, Mode.POSCTL, Mode.LAND, Mode.DESCEND),
                Action.POSCTL: (Mode.HOLD, Mode.POSCTL, Mode.LAND, Mode.DESCEND)}
    _DOING = {Mode.LAND: "already landing", Mode.DESCEND: "already descending level", Mode.RTL: "already returning",
              Mode.HOLD: "already holding", Mode.POSCTL: "already holding position"}

    def _failsafe_text(self, ev: FailsafeEvent) -> str:
        """The STATUSTEXT of a failsafe event: its reason, unless the vehicle already does something
        that makes the action a no-op (e.g. "Vision lost: holding" while it descends level), then
        what it actually does ("Vision lost: already descending level")."""
        m = self.mode
        if (ev.reason and ev.cause and self.armed and m in self._ALREADY.get(ev.action, ())
                and not ev.reason.endswith(self._DOING[m].removeprefix("already "))):
            return f"{ev.cause}: {self._DOING[m]}"
        return ev.reason

    def _apply_failsafe(self, ev: FailsafeEvent) -> None:
        text = self._failsafe_text(ev)
        if text:
            self.event(text, ev.severity)
        a, m = ev.action, self.mode
        if a in (Action.NONE, Action.WARN) or not self.armed:
            return
        if a == Action.TERMINATE:
            self.terminate("Failsafe: flight terminated")
        elif a == Action.DISARM:
            self._do_disarm("Failsafe: disarmed")
        elif a == Action.DESCEND:
            if m not in (Mode.LAND, Mode.DESCEND):
                self._enter_mode(self.t_s, Mode.DESCEND, None, math.nan)
        elif a == Action.LAND:
            if m not in (Mode.LAND, Mode.DESCEND):
                self._enter_mode(self.t_s, Mode.LAND, None, math.nan)
        elif a == Action.RTL:
            if m not in (Mode.RTL, Mode.LAND, Mode.DESCEND):
                self._failsafe_mode(Mode.RTL)
        elif a in (Action.HOLD, Action.POSCTL):
            if m not in (Mode.HOLD, Mode.POSCTL, Mode.LAND, Mode.DESCEND):
                self._failsafe_mode(Mode.HOLD if a == Action.HOLD else Mode.POSCTL)

    def _failsafe_mode(self, mode: Mode) -> None:
        why = self.set_mode(self.t_s, mode)
        if why:  # e.g. no home for a return, no position for a hold: land instead (degrades to descend)
            self.event(f"Failsafe {MODE_NAME[mode]} not possible ({why}): landing", SEV_CRITICAL)
            self._enter_mode(self.t_s, Mode.LAND, None, math.nan)

    # --- mission --------------------------------------------------------------------------------------
    def _mission_start_index(self) -> int:
        """An explicit current item, else resume a paused mission, else start over."""
        if self._mission_next is not None:
            index, self._mission_next = self._mission_next, None
            return index
        if self.mission_state_started and not self.executor.finished and self.executor.items:
            return self.executor.index
        return 0

    def _start_mission(self, t_s: float, index: int) -> None:
        items = resolve_items(self.mission.items, self.origin, self.home_ned, float(self.p.get("NAV_ACC_RAD")))
        self._mission_version = self.mission.version
        last = self._last_sp
        sp_pos = last.position_ned_m if last is not None and np.all(np.isfinite(last.position_ned_m)) else None
        self.executor.start(t_s, items, index, self.est, self.land.landed, sp_pos, self.nav.yaw)
        self.mission_state_started = True

    def _mission_ready(self) -> str:
        if not self.mission.items:
            return "Mission: no mission uploaded"
        try:
            resolve_items(self.mission.items, self.origin, self.home_ned, float(self.p.get("NAV_ACC_RAD")))
        except MissionError as e:
            return f"Mission: {e}"
        return ""

    def _check_mission_change(self) -> None:
        if self.mission.version == self._mission_version:
            return
        self._mission_version = self.mission.version
        self.mission_state_started = False
        self.executor.finished = False
        self.executor.items = []
        self._mission_next = None
        if self.mode == Mode.MISSION and self.armed and not self.land.landed:
            self.event("Mission changed during flight: holding", SEV_WARNING)
            self._enter_mode(self.t_s, Mode.HOLD, None, math.nan)

    def _mission_step(self, t_s: float, dt: float, est: Estimate) -> TrajectorySetpoint | None:
        if not self.executor.items:
            self._start_mission(t_s, self._mission_start_index())
        active = int(self.p.get("COM_OBS_AVOID")) == 1 and self.failsafe.companion_present(t_s)
        self.executor.set_planner_active(t_s, active)
        out = self.executor.update(t_s, dt, est, self.land.landed)
        self._desired = out.desired
        self.reached.extend(out.reached)
        for seq in out.reached:
            self.event(f"Mission item {seq} reached")
        self.mission.current_seq = self.executor.current_seq
        if out.want_rtl:
            self.event("Mission: return to launch")
            self._failsafe_mode(Mode.RTL)
        elif out.planner_failed:
            self.event("Obstacle avoidance (path planner) not answering: holding", SEV_CRITICAL)
            self._enter_mode(t_s, Mode.HOLD, None, math.nan)
        return out.setpoint

    # --- the setpoint of the current mode ---------------------------------------------------------------
    def _mode_setpoint(self, t_s: float, dt: float, est: Estimate) -> TrajectorySetpoint | None:
        m, nav = self.mode, self.nav
        if m == Mode.DESCEND and self.position_ok(est) and "position_lost" not in self.failsafe.active:
            self._enter_mode(t_s, Mode.LAND, None, math.nan)  # position back: land where it is now
            m = self.mode
        if m == Mode.DESCEND or (m != Mode.LAND and not self.position_ok(est)):
            return nav.descend(est)
        if m == Mode.OFFBOARD:
            g = self.p.get
            return self.offboard.setpoint(float(g("MPC_XY_VEL_MAX")), float(g("MPC_Z_VEL_MAX_UP")), float(g("MPC_Z_VEL_MAX_DN")))
        if m == Mode.MISSION:
            return self._mission_step(t_s, dt, est)
        if m == Mode.LAND:
            return nav.land(dt, est)
        if m == Mode.RTL:
            return nav.rtl(t_s, dt, est, self.home_ned, self.home_yaw_rad)
        sp = nav.follow(dt, est)
        if m == Mode.TAKEOFF and nav.takeoff_reached(est):
            target, yaw = nav.hold.copy(), nav.yaw
            self._enter_mode(t_s, Mode.HOLD, None, yaw)
            nav.hold_here(target)  # hold the takeoff point itself: no braking leg
        return sp

    # --- estimator resets -------------------------------------------------------------------------------
    def _check_estimator_reset(self, est: Estimate) -> None:
        counters = (int(est.reset_counter_xy), int(est.reset_counter_z))
        previous, self._reset_counters = self._reset_counters, counters
        if previous is None or counters == previous:
            return
        delta = np.zeros(3)
        if counters[0] != previous[0]:
            delta[:2] = np.asarray(est.reset_delta_xy_m, dtype=float)
        if counters[1] != previous[1]:
            delta[2] = float(est.reset_delta_z_m)
        if np.any(delta):
            self._reanchor(delta)

    def _reanchor(self, delta: np.ndarray) -> None:
        """The estimate jumped by ``delta`` (NED, m) without the vehicle moving (a vision re-anchor):
        everything derived from the vehicle's position moves with it, so the setpoint does not jump
        and the vehicle does not fly the jump; map coordinates stay and are flown to smoothly
        (``Navigator.reanchor``, ``MissionExecutor.reanchor``). An offboard setpoint is moved by
        the position controller until the next one arrives."""
        log.info("estimator reset by %s m: setpoints re-anchored", np.round(delta, 3).tolist())
        if math.isfinite(self.land.ground_z):
            self.land.ground_z += float(delta[2])
        if self._last_sp is not None:
            self._last_sp.position_ned_m = self._last_sp.position_ned_m + delta
        if self.mode == Mode.MISSION:
            self.executor.reanchor(delta)
        self.nav.reanchor(delta, self.mode, self.armed)

    # --- path planner interface ---------------------------------------------------------------------------
    def planner_request(self, t_s: float) -> tuple[np.ndarray, list[int]] | None:
        """The TRAJECTORY_REPRESENTATION_WAYPOINTS block (5 x 11) and MAV_CMD per row, when the
        planner is in use: COM_OBS_AVOID = 1, companion heartbeat present, armed in an auto mode."""
        if (not self.armed or int(self.p.get("COM_OBS_AVOID")) != 1 or not self.failsafe.companion_present(t_s)
                or self.mode not in (Mode.HOLD, Mode.TAKEOFF, Mode.LAND, Mode.RTL, Mode.MISSION)):
            return None
        block = np.full((PLANNER_ROWS, PLANNER_COLS), np.nan)
        cmds = [UINT16_MAX] * PLANNER_ROWS
        sp = self._desired if self.mode == Mode.MISSION and self._desired is not None else self._last_sp
        if sp is not None:
            block[0, 0:3], block[0, 3:6] = sp.position_ned_m, sp.velocity_ned_m_s
        elif self.est is not None:
            block[0, 0:3] = self.est.position_ned_m
        if self.mode == Mode.MISSION:
            block[1], block[2], cmds[1], cmds[2] = self.executor.planner_rows()
        else:
            block[1, 0:3], block[1, 9] = self.nav.hold, self.nav.yaw
            cmds[1] = {Mode.TAKEOFF: NAV_TAKEOFF, Mode.LAND: NAV_LAND}.get(self.mode, NAV_LOITER_UNLIM)
        return block, cmds
