"""The autopilot's parameters (PX4's ``param`` system without the C): one declaration per parameter
with MAVLink type, default, bounds, unit and description, and a store that validates every change.

Names are PX4's where PX4 has the parameter (``COM_OF_LOSS_T``, ``NAV_DLL_ACT``, ``MPC_XY_VEL_MAX``...);
our own start with ``FH_``. Defaults are for a small vehicle indoors, so some differ from PX4's
(``NAV_ACC_RAD`` 0.2 m instead of 10 m, ``MIS_TAKEOFF_ALT`` 1 m instead of 2.5 m, ``RTL_RETURN_ALT``
1 m above home instead of 60 m); the controller/EKF limits default to the values of
``control_config`` / ``ekf_config`` so that the two never disagree at start-up.

Types are MAV_PARAM_TYPE values: INT32 (6) and REAL32 (9). REAL32 values are stored rounded to
float32 (what MAVLink carries), so a value read back equals what a ground station sent. PX4 sends
INT32 values byte-wise inside the float field of PARAM_VALUE/PARAM_SET
(MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE); :func:`encode_bytewise` / :func:`decode_bytewise`
do that conversion for the MAVLink server.
"""

from __future__ import annotations

import logging
import math
import struct
from dataclasses import dataclass
from typing import Callable, Iterable, Mapping

import numpy as np

from autopilot_sim.firmware.control_config import DisturbanceKFConfig, PositionControlConfig
from autopilot_sim.firmware.ekf_config import EkfConfig
from floorhop.errors import FloorhopError

log = logging.getLogger(__name__)

MAV_PARAM_TYPE_INT32 = 6
MAV_PARAM_TYPE_REAL32 = 9
_TYPE_NAMES = {MAV_PARAM_TYPE_INT32: "INT32", MAV_PARAM_TYPE_REAL32: "REAL32"}
NAME_MAX_LEN = 16  # PARAM_VALUE.param_id is char[16]

Value = int | float
ChangeCallback = Callable[[str, Value, Value], None]


class ParamError(FloorhopError):
    """A parameter change or parameter file that is refused (unknown name, wrong type, out of range)."""


@dataclass(frozen=True)
class ParamDef:
    """Declaration of one parameter. ``values`` lists the allowed values of an enumeration (others are
    refused); ``bitmask`` marks an INT32 whose bits are independent flags (only min/max apply)."""

    name: str
    type: int
    default: Value
    min: float
    max: float
    unit: str
    description: str
    values: Mapping[int, str] | None = None
    bitmask: bool = False

    def __post_init__(self) -> None:
        if not (0 < len(self.name) <= NAME_MAX_LEN) or not self.name.isascii() or self.name != self.name.strip():
            raise ValueError(f"parameter name {self.name!r}: 1..{NAME_MAX_LEN} ASCII characters")
        if self.type not in _TYPE_NAMES:
            raise ValueError(f"{self.name}: type must be MAV_PARAM_TYPE_INT32 (6) or REAL32 (9)")
        if self.type == MAV_PARAM_TYPE_INT32 and not float(self.default).is_integer():
            raise ValueError(f"{self.name}: INT32 default {self.default} is not an integer")
        if not self.min <= self.default <= self.max:
            raise ValueError(f"{self.name}: default {self.default} outside [{self.min}, {self.max}]")
        if self.values is not None and int(self.default) not in self.values:
            raise ValueError(f"{self.name}: default {self.default} is not one of its values")

    @property
    def type_name(self) -> str:
        return _TYPE_NAMES[self.type]


@dataclass(frozen=True)
class SetResult:
    """Outcome of a change: ``ok``, the value now held (the old one when refused) and why it was refused."""

    ok: bool
    value: Value
    reason: str = ""


def _f32(x: float) -> float:
    return float(np.float32(x))


def encode_bytewise(value: Value, mav_type: int) -> float:
    """The float that carries ``value`` in PARAM_VALUE.param_value (INT32: the int's bytes, as PX4)."""
    if mav_type == MAV_PARAM_TYPE_INT32:
        return struct.unpack("<f", struct.pack("<i", int(value)))[0]
    return _f32(value)


def decode_bytewise(param_value: float, mav_type: int) -> Value:
    """Inverse of :func:`encode_bytewise` for a received PARAM_SET."""
    if mav_type == MAV_PARAM_TYPE_INT32:
        return struct.unpack("<i", struct.pack("<f", param_value))[0]
    return _f32(param_value)


class ParamStore:
    """Parameter values with validation and change callbacks. Indexes (PARAM_VALUE.param_index) follow
    the alphabetical order of the names, as PX4's, and never change while the store lives."""

    def __init__(self, defs: Iterable[ParamDef] | None = None):
        self._defs: dict[str, ParamDef] = {}
        for d in default_param_defs() if defs is None else defs:
            if d.name in self._defs:
                raise ValueError(f"parameter {d.name} declared twice")
            self._defs[d.name] = d
        self._names = sorted(self._defs)
        self._index = {n: i for i, n in enumerate(self._names)}
        self._values: dict[str, Value] = {n: self._normalise(d, d.default) for n, d in self._defs.items()}
        self._callbacks: list[tuple[str | None, ChangeCallback]] = []

    # --- lookup ----------------------------------------------------------------------------
    def __len__(self) -> int:
        return len(self._names)

    def __contains__(self, name: object) -> bool:
        return name in self._defs

    def names(self) -> list[str]:
        return list(self._names)

    def index(self, name: str) -> int:
        return self._index[self._def(name).name]

    def name_at(self, index: int) -> str:
        if not 0 <= index < len(self._names):
            raise ParamError(f"parameter index {index} outside 0..{len(self._names) - 1}")
        return self._names[index]

    def definition(self, name: str) -> ParamDef:
        return self._def(name)

    def get(self, name: str) -> Value:
        return self._values[self._def(name).name]

    def is_default(self, name: str) -> bool:
        d = self._def(name)
        return self._values[name] == self._normalise(d, d.default)

    # --- changes ---------------------------------------------------------------------------
    def validate(self, name: str, value: object, mav_type: int | None = None) -> SetResult:
        """Check a change without applying it."""
        d = self._defs.get(name)
        if d is None:
            return SetResult(False, float("nan"), f"unknown parameter {name!r}")
        old = self._values[name]
        if mav_type is not None and mav_type != d.type:
            got = _TYPE_NAMES.get(mav_type, f"type {mav_type}")
            return SetResult(False, old, f"{name} is {d.type_name}, got {got}")
        if isinstance(value, bool) and d.type == MAV_PARAM_TYPE_REAL32:
            return SetResult(False, old, f"{name}: a boolean is not a REAL32 value")
        if not isinstance(value, (int, float, np.integer, np.floating)):
            return SetResult(False, old, f"{name}: {value!r} is not a number")
        v = float(value)
        if not math.isfinite(v):
            return SetResult(False, old, f"{name}: {value} is not finite")
        if d.type == MAV_PARAM_TYPE_INT32:
            if not v.is_integer():
                return SetResult(False, old, f"{name} is INT32, {value} is not an integer")
            if not d.min <= v <= d.max:
                return SetResult(False, old, f"{name}: {int(v)} outside [{int(d.min)}, {int(d.max)}]")
            if d.values is not None and int(v) not in d.values:
                allowed = ", ".join(f"{k} {t}" for k, t in d.values.items())
                return SetResult(False, old, f"{name}: {int(v)} is not one of: {allowed}")
            return SetResult(True, int(v))
        if not _f32(d.min) <= _f32(v) <= _f32(d.max):
            return SetResult(False, old, f"{name}: {v:g} {d.unit} outside [{d.min:g}, {d.max:g}]".replace("  ", " "))
        return SetResult(True, _f32(v))

    def try_set(self, name: str, value: object, mav_type: int | None = None) -> SetResult:
        """Apply a change if valid; callbacks run after the value is stored. Never raises."""
        r = self.validate(name, value, mav_type)
        if not r.ok:
            log.info("parameter change refused: %s", r.reason)
            return r
        old = self._values[name]
        self._values[name] = r.value
        if r.value != old:
            self._notify(name, old, r.value)
        return r

    def set(self, name: str, value: object, mav_type: int | None = None) -> Value:
        """As :meth:`try_set`, but a refused change raises :class:`ParamError`."""
        r = self.try_set(name, value, mav_type)
        if not r.ok:
            raise ParamError(r.reason)
        return r.value

    def reset(self, name: str) -> None:
        d = self._def(name)
        self.set(name, d.default)

    def reset_all(self) -> None:
        for n in self._names:
            self.reset(n)

    def on_change(self, callback: ChangeCallback, name: str | None = None) -> Callable[[], None]:
        """Call ``callback(name, old, new)`` after each change of ``name`` (or of any parameter when
        None). Returns a function that unregisters it."""
        if name is not None:
            self._def(name)
        entry = (name, callback)
        self._callbacks.append(entry)

        def remove() -> None:
            if entry in self._callbacks:
                self._callbacks.remove(entry)

        return remove

    # --- bulk ------------------------------------------------------------------------------
    def to_dict(self) -> dict[str, Value]:
        return {n: self._values[n] for n in self._names}

    def non_default(self) -> dict[str, Value]:
        return {n: self._values[n] for n in self._names if not self.is_default(n)}

    def from_dict(self, values: Mapping[str, object]) -> None:
        """Apply many values atomically: all are validated first, and nothing changes if one is refused."""
        checked = {}
        for name, value in values.items():
            r = self.validate(name, value)
            if not r.ok:
                raise ParamError(r.reason)
            checked[name] = r.value
        for name, value in checked.items():
            self.try_set(name, value)

    # --- internals -------------------------------------------------------------------------
    def _def(self, name: str) -> ParamDef:
        d = self._defs.get(name)
        if d is None:
            raise ParamError(f"unknown parameter {name!r}")
        return d

    @staticmethod
    def _normalise(d: ParamDef, v: Value) -> Value:
        return int(v) if d.type == MAV_PARAM_TYPE_INT32 else _f32(v)

    def _notify(self, name: str, old: Value, new: Value) -> None:
        for only, cb in list(self._callbacks):
            if only is None or only == name:
                try:
                    cb(name, old, new)
                except Exception:  # a failing listener must not undo a change already acknowledged
                    log.exception("parameter %s change callback failed", name)


# --- declarations ------------------------------------------------------------------------

_I, _R = MAV_PARAM_TYPE_INT32, MAV_PARAM_TYPE_REAL32

OBL_ACTIONS = {0: "Position mode", 1: "Altitude mode", 2: "Stabilized", 3: "Return mode", 4: "Land mode",
               5: "Hold mode", 6: "Terminate", 7: "Disarm"}
DLL_ACTIONS = {0: "Disabled", 1: "Hold mode", 2: "Return mode", 3: "Land mode", 5: "Terminate", 6: "Disarm"}
VIS_LOSS_ACTIONS = {1: "Hold, then land after FH_VIS_HOLD_T (descend level sooner if the position times out)", 2: "Land",
                    3: "Hold until vision returns (descend level once the position times out)"}
HGT_REF = {0: "Barometric pressure", 2: "Range sensor", 3: "Vision"}
_HGT_FROM_CFG = {"baro": 0, "range": 2, "vision": 3}
BOOLEAN = {0: "Disabled", 1: "Enabled"}
EV_NOISE_MODES = {0: "EV reported (bounded below by the parameters)", 1: "Parameters"}


def _b(name: str, default: int, description: str) -> ParamDef:
    return ParamDef(name, _I, default, 0, 1, "", description, BOOLEAN)


def default_param_defs(position: PositionControlConfig | None = None, ekf: EkfConfig | None = None) -> list[ParamDef]:
    """Every parameter of the simulated autopilot. The MPC_* limits, FH_DKF_EN and EKF2_* default to
    the given controller / EKF configuration (their defaults when None), so that a fresh store and
    the configuration the firmware was built with agree."""
    _POS = position if position is not None else PositionControlConfig()
    _DKF: DisturbanceKFConfig = _POS.disturbance_kf
    _EKF = ekf if ekf is not None else EkfConfig()
    ev_ctrl = (1 if _EKF.ev_fuse_pos else 0) | 2 | (4 if _EKF.ev_fuse_vel else 0) | (8 if _EKF.ev_fuse_yaw else 0)
    return [
        # --- commander: arming, offboard, links -----------------------------------------------
        ParamDef("COM_OF_LOSS_T", _R, 1.0, 0.0, 60.0, "s", "Offboard connection loss timeout: no valid setpoint for this long in OFFBOARD triggers COM_OBL_RC_ACT"),
        ParamDef("COM_OBL_RC_ACT", _I, 0, 0, 7, "", "Offboard loss failsafe action (Position/Altitude/Stabilized hold position here: no sticks)", OBL_ACTIONS),
        _b("COM_OBS_AVOID", 0, "Use the companion's path planner (TRAJECTORY_REPRESENTATION_WAYPOINTS) in missions when its heartbeat is present"),
        ParamDef("COM_DISARM_LAND", _R, 2.0, -1.0, 20.0, "s", "Auto-disarm this long after landing is detected (<= 0: never)"),
        ParamDef("COM_DISARM_PRFLT", _R, 10.0, -1.0, 60.0, "s", "Auto-disarm this long after arming if the vehicle has not taken off (<= 0: never)"),
        ParamDef("COM_DL_LOSS_T", _I, 10, 5, 300, "s", "GCS connection loss time: no GCS heartbeat for this long triggers NAV_DLL_ACT"),
        ParamDef("NAV_DLL_ACT", _I, 0, 0, 6, "", "GCS connection loss failsafe action", DLL_ACTIONS),
        ParamDef("COM_DLL_EXCEPT", _I, 0, 0, 7, "", "Modes in which GCS loss is ignored: bit 0 Mission, bit 1 Auto modes (hold, takeoff, land, return), bit 2 Offboard", bitmask=True),
        ParamDef("COM_RC_IN_MODE", _I, 4, 0, 8, "", "Manual control input source (informational: the simulator has no RC; 4 = disabled)"),
        ParamDef("MAV_SYS_ID", _I, 1, 1, 250, "", "MAVLink system id of the autopilot"),
        ParamDef("SYS_AUTOSTART", _I, 4001, 0, 9999999, "", "Airframe id (informational: 4001 generic quadrotor X)"),
        # --- navigator: mission, takeoff, return ----------------------------------------------
        ParamDef("NAV_ACC_RAD", _R, 0.2, 0.05, 200.0, "m", "Default horizontal acceptance radius of a mission item (when its param2 is 0)"),
        ParamDef("NAV_MC_ALT_RAD", _R, 0.2, 0.05, 200.0, "m", "Vertical acceptance radius of mission items and takeoff"),
        ParamDef("MIS_TAKEOFF_ALT", _R, 1.0, 0.0, 80.0, "m", "Takeoff altitude above home (NAV_TAKEOFF without altitude, AUTO.TAKEOFF, mission start on the ground)"),
        ParamDef("RTL_RETURN_ALT", _R, 1.0, 0.0, 150.0, "m", "Return altitude above home: climb to it (if lower) before flying home"),
        ParamDef("RTL_LAND_DELAY", _R, 0.0, -1.0, 300.0, "s", "Hover this long above home before landing (-1: hover, do not land)"),
        # --- multicopter position control limits --------------------------------------------
        ParamDef("MPC_XY_CRUISE", _R, 1.0, 0.05, 20.0, "m/s", "Horizontal speed of missions, returns and repositions (capped by MPC_XY_VEL_MAX)"),
        ParamDef("MPC_XY_VEL_MAX", _R, _POS.vel_xy_max_m_s, 0.0, 20.0, "m/s", "Maximum horizontal velocity setpoint"),
        ParamDef("MPC_Z_VEL_MAX_UP", _R, _POS.vel_up_max_m_s, 0.05, 10.0, "m/s", "Maximum upward velocity setpoint"),
        ParamDef("MPC_Z_VEL_MAX_DN", _R, _POS.vel_down_max_m_s, 0.05, 10.0, "m/s", "Maximum downward velocity setpoint"),
        ParamDef("MPC_TILTMAX_AIR", _R, float(np.float32(math.degrees(_POS.tilt_max_rad))), 1.0, 80.0, "deg", "Maximum tilt of the thrust vector"),
        ParamDef("MPC_ACC_HOR", _R, 2.0, 0.1, 15.0, "m/s^2", "Horizontal acceleration of the auto trajectories (missions, returns, repositions, braking)"),
        ParamDef("MPC_ACC_UP_MAX", _R, 2.0, 0.1, 15.0, "m/s^2", "Vertical acceleration of the auto trajectories while climbing (take-off, climbs), speeding up and slowing down"),
        ParamDef("MPC_ACC_DOWN_MAX", _R, 1.5, 0.1, 15.0, "m/s^2", "Vertical acceleration of the auto trajectories while descending"),
        ParamDef("MPC_JERK_AUTO", _R, 2.0, 0.5, 80.0, "m/s^3", "Jerk limit of the auto trajectories: the acceleration feed-forward ramps at this rate (PX4: 4; 2 suits this airframe's ~0.2 s attitude response, a 5 m go-to then stops within 2 cm)"),
        ParamDef("MPC_TKO_SPEED", _R, 0.5, 0.05, 5.0, "m/s", "Takeoff climb speed"),
        ParamDef("MPC_LAND_SPEED", _R, 0.4, 0.05, 3.0, "m/s", "Landing descent speed (also the descent of the no-position failsafe)"),
        ParamDef("MPC_YAWRAUTO_MAX", _R, 60.0, 5.0, 360.0, "deg/s", "Maximum yaw rate of the yaw setpoint in auto modes"),
        _b("FH_DKF_EN", 1 if _DKF.enabled else 0, "Disturbance Kalman filter and its compensation (paper Sect. III-D)"),
        # --- land detector --------------------------------------------------------------------
        ParamDef("LNDMC_Z_VEL_MAX", _R, 0.25, 0.05, 2.0, "m/s", "Landed: vertical speed below this while a descent is commanded"),
        ParamDef("LNDMC_XY_VEL_MAX", _R, 1.5, 0.1, 5.0, "m/s", "Landed: horizontal speed below this"),
        ParamDef("LNDMC_TRIG_TIME", _R, 1.0, 0.1, 10.0, "s", "Landed: the conditions must hold this long"),
        # --- EKF2 (external vision) ------------------------------------------------------------
        ParamDef("EKF2_EV_DELAY", _R, _EKF.ev_delay_ms, 0.0, 500.0, "ms", "Vision delay relative to the IMU"),
        ParamDef("EKF2_HGT_REF", _I, _HGT_FROM_CFG[_EKF.hgt_ref.value], 0, 3, "", "Height reference", HGT_REF),
        ParamDef("EKF2_EV_CTRL", _I, ev_ctrl, 0, 15, "", "Vision aiding: bit 0 horizontal position, bit 1 vertical position, bit 2 velocity, bit 3 yaw", bitmask=True),
        ParamDef("EKF2_EV_NOISE_MD", _I, _EKF.ev_noise_mode, 0, 1, "", "Vision noise source: 0 the message's covariance, each variance bounded below by EKF2_EVP_NOISE / EKF2_EVV_NOISE / EKF2_EVA_NOISE (those when the covariance is unknown); 1 the parameters only", EV_NOISE_MODES),
        ParamDef("EKF2_EVP_NOISE", _R, _EKF.ev_pos_noise_m, 0.0001, 10.0, "m", "Vision position noise: lower bound of the message's (EKF2_EV_NOISE_MD 0), the value without one or with EKF2_EV_NOISE_MD 1 (PX4 default 0.1)"),
        ParamDef("EKF2_EVV_NOISE", _R, _EKF.ev_vel_noise_m_s, 0.0001, 10.0, "m/s", "Vision velocity noise: lower bound of the message's (EKF2_EV_NOISE_MD 0), the value without one or with EKF2_EV_NOISE_MD 1"),
        ParamDef("EKF2_EVA_NOISE", _R, _EKF.ev_yaw_noise_rad, 0.0001, 1.0, "rad", "Vision yaw noise: lower bound of the message's (EKF2_EV_NOISE_MD 0), the value without one or with EKF2_EV_NOISE_MD 1"),
        ParamDef("EKF2_EVP_GATE", _R, _EKF.ev_pos_gate, 1.0, 100.0, "SD", "Vision position innovation gate"),
        ParamDef("EKF2_EVV_GATE", _R, _EKF.ev_vel_gate, 1.0, 100.0, "SD", "Vision velocity innovation gate"),
        ParamDef("EKF2_EV_QMIN", _I, _EKF.ev_quality_min, 0, 100, "", "Minimum vision quality (ODOMETRY.quality) for a sample to be used (0: quality ignored)"),
        ParamDef("EKF2_BARO_NOISE", _R, _EKF.baro_noise_m, 0.001, 20.0, "m", "Barometric height noise"),
        ParamDef("EKF2_NOAID_TOUT", _I, int(round(_EKF.noaid_timeout_s * 1e6)), 0, 30_000_000, "us", "Horizontal dead reckoning is valid this long after the last position fusion; then the position is lost and the vehicle descends level (PX4 default 5 s; 1 s here, IMU-only drift indoors). A vision-loss hold (FH_VIS_LOSS_ACT 1, 3) lasts at most this minus the EKF vision timeout (0.4 s)"),
        # --- floorhop failsafes --------------------------------------------------------------
        ParamDef("FH_VIS_LOSS_ACT", _I, 1, 1, 3, "", "Vision loss action, taken when EKF2 stops fusing vision (0.4 s after the last pose). Never a fly-away: once the dead-reckoned position times out (EKF2_NOAID_TOUT after the last fusion) the vehicle descends level whatever the action, as PX4 skips its failsafe hold when it cannot hold position", VIS_LOSS_ACTIONS),
        ParamDef("FH_VIS_HOLD_T", _R, 2.0, 0.0, 60.0, "s", "Vision loss with FH_VIS_LOSS_ACT 1: hold this long, then land. The hold ends sooner, with a level descent and no later landing action, when the position times out first: with the defaults (EKF2_NOAID_TOUT 1 s) after about 0.6 s; a full hold needs EKF2_NOAID_TOUT > 0.4 s + FH_VIS_HOLD_T"),
        ParamDef("FH_CMP_LOSS_T", _R, 2.0, 0.2, 60.0, "s", "Companion (compid 191) heartbeat loss time"),
        ParamDef("FH_CMP_LOSS_ACT", _I, 1, 0, 6, "", "Companion loss failsafe action", DLL_ACTIONS),
        ParamDef("FH_PLN_TOUT", _R, 0.5, 0.05, 5.0, "s", "Mission with path planner: hold when no planner answer came for this long (PX4: 0.5 s)"),
    ]
