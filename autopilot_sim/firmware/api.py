"""The contract between the MAVLink server (``autopilot_sim/mavlink``) and the firmware.

The server turns MAVLink into calls on an :class:`AutopilotApi` and turns its state into
messages; the firmware (``firmware/autopilot.py``, class ``Autopilot``) implements it. Neither
side imports the other's internals. Everything here is plain Python/numpy: no MAVLink types
cross this line except the MAV_* integer enums (values as in the MAVLink common dialect), which
are just numbers.

Times are simulated seconds (``t_s``); positions NED metres relative to the local origin.

Changes since the first draft (additive except where said; owner: commander engineer):

- Events (STATUSTEXT lines) come from :meth:`AutopilotApi.pop_events` as ``(text, MAV_SEVERITY)``
  pairs; :meth:`AutopilotApi.status` has no side effects (it used to hand the events out in
  ``Status.events`` / ``Status.event_severities`` and forget them, so anything else reading the
  status, a test or the simulator's console line, stole them from the server). Those two fields
  are gone (not additive: a server must call ``pop_events``).
- ``types.Estimate`` (what :meth:`AutopilotApi.estimate` returns) has ``attitude_valid`` (False
  before the tilt alignment) and ``reset_delta_xy_m`` / ``reset_delta_z_m``, the jump of the last
  estimator reset counted by ``reset_counter_xy/z`` (PX4 ``delta_xy`` / ``delta_z``).
- :meth:`AutopilotApi.planner_request_commands` gives the ``command`` field (MAV_CMD per row) of
  the last block returned by :meth:`AutopilotApi.planner_request`; optional for a server
  (``getattr``): sending UINT16_MAX (65535) everywhere is what PX4 does for plain waypoints.
- The conventions of :meth:`AutopilotApi.command` parameters, mission item coordinates and offboard
  frames are now written down below (they are what ``mavlink/convert.py`` already does).
- The firmware answers every command at once (ACCEPTED, DENIED with a reason, UNSUPPORTED); it
  never returns IN_PROGRESS, so a server needs no ``command_progress`` hook for it. A refused
  command's reason is only in the :class:`CommandResult` (not repeated in the events).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from autopilot_sim.firmware.types import Estimate, ImuSample, BaroSample, MagSample, VisionSample

# PX4 custom_mode encoding: main mode << 16 | sub mode << 24 (px4_custom_mode.h)
PX4_MAIN_MANUAL, PX4_MAIN_ALTCTL, PX4_MAIN_POSCTL, PX4_MAIN_AUTO, PX4_MAIN_ACRO, PX4_MAIN_OFFBOARD = 1, 2, 3, 4, 5, 6
PX4_MAIN_STABILIZED = 7
PX4_AUTO_READY, PX4_AUTO_TAKEOFF, PX4_AUTO_LOITER, PX4_AUTO_MISSION, PX4_AUTO_RTL, PX4_AUTO_LAND = 1, 2, 3, 4, 5, 6


def px4_custom_mode(main: int, sub: int = 0) -> int:
    return (main << 16) | (sub << 24)


@dataclass
class MissionItem:
    """One MISSION_ITEM_INT as stored: ``x``/``y`` are lat/lon * 1e7 for global frames or metres
    (north/east) for MAV_FRAME_LOCAL_NED; ``z`` is metres (relative altitude up, or NED down for
    local frames, as the frame says).

    Whatever message carried it (MISSION_ITEM_INT, or the float MISSION_ITEM), global x/y are degE7
    and local x/y metres (the server scales MISSION_ITEM_INT's local metres*1e4). Supported: frames
    GLOBAL 0 / GLOBAL_INT 5 (AMSL), GLOBAL_RELATIVE_ALT 3 / _INT 6 (above home), LOCAL_NED 1, and
    MISSION 2 for DO commands; commands NAV_WAYPOINT 16, NAV_LOITER_TIME 19, NAV_RETURN_TO_LAUNCH 20,
    NAV_LAND 21, NAV_TAKEOFF 22, DO_CHANGE_SPEED 178 (``firmware/mission.py``)."""

    seq: int
    frame: int
    command: int
    current: int
    autocontinue: int
    param1: float
    param2: float
    param3: float
    param4: float
    x: int | float
    y: int | float
    z: float
    mission_type: int = 0


@dataclass
class CommandResult:
    """Answer to a command: MAV_RESULT value, an optional progress (0-100) for IN_PROGRESS, and a
    reason that the server sends as STATUSTEXT when the command is refused."""

    result: int
    reason: str = ""
    progress: int = 0


@dataclass
class Status:
    """Everything the server streams that is not the estimate itself (a snapshot: reading it changes nothing)."""

    armed: bool
    custom_mode: int
    system_status: int  # MAV_STATE
    landed_state: int  # MAV_LANDED_STATE
    sensors_present: int  # MAV_SYS_STATUS_SENSOR bits
    sensors_enabled: int
    sensors_health: int
    estimator_flags: int  # ESTIMATOR_STATUS_FLAGS bits
    battery_voltage_v: float = 16.0
    battery_remaining_pct: int = 100
    mission_current_seq: int = 0
    mission_total: int = 0
    mission_state: int = 0  # MISSION_STATE
    home_ned_m: np.ndarray = field(default_factory=lambda: np.zeros(3))
    home_valid: bool = False
    origin_lat_deg: float = float("nan")
    origin_lon_deg: float = float("nan")
    origin_alt_m: float = float("nan")
    origin_valid: bool = False
    vision_valid: bool = False


class AutopilotApi(Protocol):
    """What the firmware offers the MAVLink server. All methods are cheap and never block."""

    # --- sensors and external inputs -------------------------------------------------------
    def on_imu(self, s: ImuSample) -> None: ...
    def on_baro(self, s: BaroSample) -> None: ...
    def on_mag(self, s: MagSample) -> None: ...
    def on_vision(self, s: VisionSample) -> bool:
        """Queue an external pose; False if rejected (NaN, not finite, stale)."""
    def on_heartbeat(self, t_s: float, sysid: int, compid: int, mav_type: int) -> None:
        """A heartbeat from a peer (GCS, companion compid 191) for link-loss failsafes."""

    # --- commands (COMMAND_LONG / COMMAND_INT) ---------------------------------------------
    def command(self, t_s: float, command: int, params: list[float], frame: int = 0) -> CommandResult:
        """MAV_CMD_COMPONENT_ARM_DISARM, DO_SET_MODE, NAV_TAKEOFF, NAV_LAND, NAV_RETURN_TO_LAUNCH,
        DO_REPOSITION, MISSION_START, DO_SET_HOME, ... Unknown commands -> MAV_RESULT_UNSUPPORTED.

        ``params`` are the seven COMMAND_LONG parameters. COMMAND_LONG passes ``frame`` 0
        (MAV_FRAME_GLOBAL): params 5/6 latitude/longitude in degrees, param 7 altitude AMSL (m).
        COMMAND_INT passes its frame with x/y already scaled: degrees for global frames, metres
        (north/east) for local frames (z then NED down); frames 3/6 make param 7 relative to home.
        NaN means "not given" (current position/altitude, MIS_TAKEOFF_ALT...). Yaw in param 4 of
        NAV_TAKEOFF / NAV_LAND / DO_REPOSITION is in radians, as PX4 (and MAVSDK) use it.
        Handled: COMPONENT_ARM_DISARM 400 (param2 21196 forces), DO_SET_MODE 176 (base mode with
        MAV_MODE_FLAG_CUSTOM_MODE_ENABLED, param2 main, param3 sub), NAV_TAKEOFF 22, NAV_LAND 21,
        NAV_RETURN_TO_LAUNCH 20, DO_REPOSITION 192 (-> HOLD at the target), MISSION_START 300,
        DO_SET_MISSION_CURRENT 224, DO_SET_HOME 179, DO_CHANGE_SPEED 178, DO_PAUSE_CONTINUE 193,
        DO_FLIGHTTERMINATION 185."""

    # --- offboard --------------------------------------------------------------------------
    def set_position_target_local_ned(self, t_s: float, coordinate_frame: int, type_mask: int,
                                      pos: np.ndarray, vel: np.ndarray, acc: np.ndarray,
                                      yaw: float, yaw_rate: float) -> bool:
        """SET_POSITION_TARGET_LOCAL_NED; False (and counted) if malformed: NaN in an unmasked field,
        out of range, unsupported frame or mask. Frames MAV_FRAME_LOCAL_NED (1) and MAV_FRAME_BODY_NED
        (8, velocity/acceleration only, as PX4); the semantics are in ``firmware/offboard.py``."""

    # --- mission ---------------------------------------------------------------------------
    def mission_set(self, items: list[MissionItem], mission_type: int = 0) -> int:
        """Replace the stored mission; returns MAV_MISSION_RESULT (ACCEPTED or the reason refused)."""
    def mission_get(self, mission_type: int = 0) -> list[MissionItem]: ...
    def mission_clear(self, mission_type: int = 0) -> int: ...
    def mission_set_current(self, seq: int) -> bool:
        """MISSION_SET_CURRENT / DO_SET_MISSION_CURRENT: False if ``seq`` is not an item; flying
        AUTO.MISSION, the vehicle continues at ``seq`` at once, otherwise the next start does."""
    def mission_reached(self) -> list[int]:
        """Sequence numbers reached since the last call (MISSION_ITEM_REACHED)."""
    # mission_set returns MAV_MISSION_RESULT: ACCEPTED 0, UNSUPPORTED_FRAME 2, UNSUPPORTED 3,
    # NO_SPACE 4, INVALID_PARAM1..7 6..12, INVALID_SEQUENCE 13; fence/rally (types 1, 2): only empty.

    # --- path planner interface (TRAJECTORY_REPRESENTATION_WAYPOINTS, PX4 1.11-1.14) --------
    def planner_request(self, t_s: float) -> np.ndarray | None:
        """The 5x11 waypoint block to send to the planner (rows: current setpoint, current item,
        next item, or the current item again when the vehicle stops there; columns x y z vx vy vz ax ay az yaw yaw_rate; NaN unused), or None. Not None
        while armed in an auto mode with COM_OBS_AVOID = 1 and a companion (compid 191) heartbeat
        within FH_CMP_LOSS_T; the server should send it at >= 5 Hz."""
    def planner_request_commands(self) -> list[int]:
        """``command`` field for the block last returned by :meth:`planner_request`: MAV_CMD per row
        (NAV_TAKEOFF 22, NAV_LOITER_UNLIM 17, NAV_LAND 21, otherwise UINT16_MAX as PX4). Optional."""
    def planner_answer(self, t_s: float, waypoints: np.ndarray, valid_points: int) -> None:
        """The planner's TRAJECTORY_REPRESENTATION_WAYPOINTS (same layout). In AUTO.MISSION the
        vehicle flies its point 0 (position, velocity, yaw when finite); no usable answer for
        FH_PLN_TOUT (0.5 s) -> HOLD."""

    # --- origin / home ---------------------------------------------------------------------
    def set_origin(self, lat_deg: float, lon_deg: float, alt_m: float) -> None: ...

    # --- what the server streams -----------------------------------------------------------
    def estimate(self) -> Estimate: ...
    def status(self, t_s: float) -> Status:
        """The state at ``t_s``; no side effects (call it as often as you like)."""
    def pop_events(self) -> list[tuple[str, int]]:
        """``(text, MAV_SEVERITY)`` of every event (mode changes, failsafes, arming, ...) raised since
        the last call, oldest first, and forget them: the server sends each as STATUSTEXT once."""
    def imu(self) -> ImuSample | None:
        """The latest IMU sample (HIGHRES_IMU)."""
    def baro(self) -> BaroSample | None: ...

    # --- parameters ------------------------------------------------------------------------
    def params(self) -> "ParamStore":  # noqa: F821 - firmware/params.py
        ...
