"""What the companion knows of the autopilot's state from its MAVLink stream (adapter).

HEARTBEAT (armed: ``base_mode`` MAV_MODE_FLAG_SAFETY_ARMED; ``custom_mode``), EXTENDED_SYS_STATE
(``landed_state``), GPS_GLOBAL_ORIGIN (the AMSL altitude of the local frame's origin), HOME_POSITION
(home's AMSL altitude and local z: an origin altitude too, when GPS_GLOBAL_ORIGIN has not been
seen) and LOCAL_POSITION_NED (the autopilot's local down). Times are the autopilot's clock (s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

MAV_MODE_FLAG_SAFETY_ARMED = 128
MAV_LANDED_STATE_UNDEFINED, MAV_LANDED_STATE_ON_GROUND, MAV_LANDED_STATE_IN_AIR = 0, 1, 2
MAV_LANDED_STATE_TAKEOFF, MAV_LANDED_STATE_LANDING = 3, 4


@dataclass
class AutopilotState:
    armed: bool = False
    custom_mode: int = 0
    landed_state: int = MAV_LANDED_STATE_UNDEFINED
    origin_alt_m: float | None = None  # GPS_GLOBAL_ORIGIN altitude (m AMSL)
    home_origin_alt_m: float | None = None  # the same from HOME_POSITION (altitude + z)
    local_down_m: float | None = None  # LOCAL_POSITION_NED z (m, down)
    local_t_s: float | None = None

    def on_message(self, msg) -> None:
        t = msg.get_type()
        if t == "HEARTBEAT":
            self.armed = bool(msg.base_mode & MAV_MODE_FLAG_SAFETY_ARMED)
            self.custom_mode = int(msg.custom_mode)
        elif t == "EXTENDED_SYS_STATE":
            self.landed_state = int(msg.landed_state)
        elif t == "GPS_GLOBAL_ORIGIN":
            self.origin_alt_m = msg.altitude * 1e-3
        elif t == "HOME_POSITION":
            if math.isfinite(msg.z):
                self.home_origin_alt_m = msg.altitude * 1e-3 + float(msg.z)
        elif t == "LOCAL_POSITION_NED":
            if math.isfinite(msg.z):
                self.local_down_m = float(msg.z)
                self.local_t_s = msg.time_boot_ms * 1e-3

    @property
    def flying(self) -> bool:
        """Armed and in the air (EXTENDED_SYS_STATE IN_AIR; take-off and landing are not hover)."""
        return self.armed and self.landed_state == MAV_LANDED_STATE_IN_AIR

    @property
    def origin_altitude_m(self) -> float | None:
        """AMSL altitude of the autopilot's local origin (GPS_GLOBAL_ORIGIN, else HOME_POSITION)."""
        return self.origin_alt_m if self.origin_alt_m is not None else self.home_origin_alt_m
