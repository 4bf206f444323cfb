"""Conversions at the MAVLink wire boundary: frames, units, scalings, covariances (pure numpy).

Everything that turns a MAVLink field into a firmware value (or back) lives here, so the other
modules never scale or rotate by hand:

- Quaternions are ``[w, x, y, z]`` on the wire (ODOMETRY.q, ATTITUDE_QUATERNION.q1..q4) and in
  the firmware (``floorhop.geometry``): no reordering, only normalisation.
- Local frames: MAV_FRAME_LOCAL_NED positions are used as they are. MAV_FRAME_LOCAL_FRD (PX4's
  "arbitrary heading" frame) is accepted and passed on as if NED: the server cannot know the
  heading offset; the companion sends NED (DESIGN.md). Velocities in MAV_FRAME_BODY_FRD are
  rotated into NED with the message's own attitude.
- Covariances: ``pose_covariance`` is the row-major upper triangle of the 6x6 matrix over
  (x, y, z, roll, pitch, yaw): variances sit at indices 0, 6, 11, 15, 18, 20. A NaN first
  element means "unknown" (MAVLink ODOMETRY definition); negative variances are treated as
  unknown. ``velocity_covariance`` (same layout over vx vy vz and the rates) is rotated into NED
  with the message's attitude when the velocity is in MAV_FRAME_BODY_FRD.
- COMMAND_INT / MISSION_ITEM_INT: global x/y are degrees * 1e7, local x/y are metres * 1e4
  (MAVLink COMMAND_INT definition); the firmware's :class:`MissionItem` keeps lat/lon * 1e7 for
  global frames and metres for local ones.
- Global <-> local: flat-earth (equirectangular) projection about the origin,
  ``north = R (lat - lat0)``, ``east = R cos(lat0) (lon - lon0)``, R = 6 371 000 m, the same
  formula the firmware uses for global mission items (``firmware/mission.py``), so a position
  reported in GLOBAL_POSITION_INT and a mission item at that latitude/longitude agree exactly.
  Within a building it differs from PX4's azimuthal equidistant projection by under a millimetre.
"""

from __future__ import annotations

import math
import struct

import numpy as np

from autopilot_sim.firmware.api import MissionItem
from autopilot_sim.firmware.types import VisionSample
from floorhop.geometry import euler_to_quat, quat_to_rot

EARTH_RADIUS_M = 6_371_000.0

# MAV_FRAME values (MAVLink common)
FRAME_GLOBAL, FRAME_LOCAL_NED, FRAME_MISSION, FRAME_GLOBAL_RELATIVE_ALT = 0, 1, 2, 3
FRAME_LOCAL_ENU, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT_INT = 4, 5, 6
FRAME_LOCAL_OFFSET_NED, FRAME_BODY_NED, FRAME_BODY_OFFSET_NED = 7, 8, 9
FRAME_GLOBAL_TERRAIN_ALT, FRAME_GLOBAL_TERRAIN_ALT_INT, FRAME_BODY_FRD = 10, 11, 12
FRAME_LOCAL_FRD, FRAME_LOCAL_FLU = 20, 21
GLOBAL_FRAMES = frozenset({0, 3, 5, 6, 10, 11})
LOCAL_FRAMES = frozenset({1, 4, 7, 8, 9, 12, 20, 21})

# MAV_ESTIMATOR_TYPE values PX4 1.14 routes to EKF2's external vision input
EST_UNKNOWN, EST_NAIVE, EST_VISION, EST_VIO, EST_MOCAP, EST_LIDAR = 0, 1, 2, 3, 6, 7
VISION_ESTIMATORS = frozenset({EST_UNKNOWN, EST_NAIVE, EST_VISION, EST_VIO})

COV_X, COV_Y, COV_Z, COV_ROLL, COV_PITCH, COV_YAW = 0, 6, 11, 15, 18, 20


class ConversionError(ValueError):
    """A message that cannot be turned into a firmware value; the text says why (for STATUSTEXT)."""


# --- parameters ---------------------------------------------------------------------------
def int32_to_param_bytes(v: int) -> bytes:
    """PX4/MAVSDK byte-wise encoding: the 4 bytes that go into the float field (little endian)."""
    return struct.pack("<i", int(v))


def param_bytes_to_int32(raw: bytes) -> int:
    return struct.unpack("<i", bytes(raw[:4]).ljust(4, b"\x00"))[0]


def int32_to_param_float(v: int) -> float:
    """The same encoding as a Python float. Lossy for the int32 whose bytes are a *signalling* NaN
    (-8388607..-4194305 and 2139095041..2143289343): a Python float (a double) quiets it. The
    server therefore moves those 4 bytes untouched (:func:`int32_to_param_bytes`)."""
    return struct.unpack("<f", struct.pack("<i", int(v)))[0]


def param_float_to_int32(f: float) -> int:
    """Inverse of :func:`int32_to_param_float` (same caveat)."""
    return struct.unpack("<i", struct.pack("<f", f))[0]


def param_id_str(raw) -> str:
    """PARAM_* ``param_id`` (16 bytes, NUL-terminated unless 16 long) as a str."""
    if isinstance(raw, (bytes, bytearray)):
        raw = raw.split(b"\x00", 1)[0].decode("ascii", errors="replace")
    return raw.split("\x00", 1)[0]


# --- global <-> local ----------------------------------------------------------------------
def ned_to_global(north_m, east_m, down_m, lat0_deg: float, lon0_deg: float, alt0_m: float):
    """Local NED about the origin to (lat_deg, lon_deg, alt_m AMSL); scalars or arrays."""
    lat = lat0_deg + np.degrees(np.asarray(north_m, dtype=float) / EARTH_RADIUS_M)
    lon = lon0_deg + np.degrees(np.asarray(east_m, dtype=float) / (EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))))
    lon = (lon + 180.0) % 360.0 - 180.0
    return _scalar(lat), _scalar(lon), _scalar(alt0_m - np.asarray(down_m, dtype=float))


def global_to_ned(lat_deg, lon_deg, alt_m, lat0_deg: float, lon0_deg: float, alt0_m: float):
    """(lat_deg, lon_deg, alt_m AMSL) to local NED metres about the origin; scalars or arrays."""
    dlon = (np.asarray(lon_deg, dtype=float) - lon0_deg + 180.0) % 360.0 - 180.0
    north = np.radians(np.asarray(lat_deg, dtype=float) - lat0_deg) * EARTH_RADIUS_M
    east = np.radians(dlon) * EARTH_RADIUS_M * math.cos(math.radians(lat0_deg))
    return _scalar(north), _scalar(east), _scalar(alt0_m - np.asarray(alt_m, dtype=float))


def _scalar(a):
    a = np.asarray(a)
    return float(a) if a.ndim == 0 else a


# --- attitude ------------------------------------------------------------------------------
def normalised_quat(q) -> np.ndarray:
    """[w, x, y, z] normalised; all NaN if not finite or (near) zero."""
    q = np.asarray(q, dtype=float)
    n = float(np.linalg.norm(q)) if q.shape == (4,) and np.all(np.isfinite(q)) else 0.0
    if n < 0.5 or n > 2.0:
        return np.full(4, np.nan)
    return q / n


def yaw_cdeg(yaw_rad: float) -> int:
    """Heading in centidegrees [0, 35999] for GLOBAL_POSITION_INT.hdg (65535 if unknown)."""
    if not math.isfinite(yaw_rad):
        return 65535
    return int(round(math.degrees(yaw_rad) * 100.0)) % 36000


# --- covariance ----------------------------------------------------------------------------
def pose_variances(cov) -> tuple[np.ndarray, float]:
    """(position variances [x y z] m^2, yaw variance rad^2) from a 21-element upper triangle."""
    c = np.asarray(cov, dtype=float)
    if c.shape != (21,) or not math.isfinite(c[0]):
        return np.full(3, np.nan), float("nan")
    pos = c[[COV_X, COV_Y, COV_Z]].copy()
    pos[~(pos >= 0.0)] = np.nan
    yaw = float(c[COV_YAW])
    return pos, (yaw if yaw >= 0.0 else float("nan"))


def velocity_variances(cov, R_body_to_ned: np.ndarray | None = None) -> np.ndarray:
    """NED velocity variances [vn ve vd] ((m/s)^2) from ODOMETRY.velocity_covariance (a 21-element
    upper triangle over vx vy vz and the body rates). ``R_body_to_ned``: the velocity is in
    MAV_FRAME_BODY_FRD, so its 3x3 block is rotated, ``R C R^T``, and the diagonal kept. All NaN
    (unknown) when the first element is NaN or a variance is negative or not finite."""
    c = np.asarray(cov, dtype=float)
    if c.shape != (21,) or not math.isfinite(c[0]):
        return np.full(3, np.nan)
    C = c[[[0, 1, 2], [1, 6, 7], [2, 7, 11]]]
    d = np.diag(C)
    if not np.all(np.isfinite(C)) or np.any(d < 0.0):
        return np.full(3, np.nan)
    if R_body_to_ned is None:
        return d.copy()
    R = np.asarray(R_body_to_ned, dtype=float)
    return np.einsum("ij,jk,ik->i", R, C, R)


def upper_triangle_index(i: int, j: int, n: int = 6) -> int:
    """Index of element (i, j) (i <= j) in a row-major upper triangle of an n x n matrix."""
    if i > j:
        i, j = j, i
    return i * n - i * (i - 1) // 2 + (j - i)


# --- external vision ----------------------------------------------------------------------
def odometry_to_vision(m, now_s: float) -> VisionSample:
    """ODOMETRY (a pymavlink message or anything with its fields) to a :class:`VisionSample`.

    ``time_usec`` is taken as autopilot time (the companion maps its clock with TIMESYNC);
    0 means "now" (``now_s``). Raises :class:`ConversionError` for frames or estimator types
    PX4 does not feed to EKF2 (LIDAR, MOCAP, GPS, ...) and for ``quality == -1`` (failed).
    """
    if m.frame_id not in (FRAME_LOCAL_NED, FRAME_LOCAL_FRD):
        raise ConversionError(f"ODOMETRY frame_id {m.frame_id} unsupported (LOCAL_NED or LOCAL_FRD)")
    est = getattr(m, "estimator_type", 0)
    if est not in VISION_ESTIMATORS:
        raise ConversionError(f"ODOMETRY estimator_type {est} unsupported")
    if getattr(m, "quality", 0) < 0:
        raise ConversionError("ODOMETRY quality -1: odometry failed")
    q = normalised_quat(m.q)
    v = np.array([m.vx, m.vy, m.vz], dtype=float)
    child = m.child_frame_id
    if child == FRAME_BODY_FRD:
        v = quat_to_rot(q) @ v if np.all(np.isfinite(q)) else np.full(3, np.nan)
    elif child not in (FRAME_LOCAL_NED, FRAME_LOCAL_FRD):
        v = np.full(3, np.nan)
    pos_var, yaw_var = pose_variances(m.pose_covariance)
    vel_var = velocity_variances(getattr(m, "velocity_covariance", [float("nan")] * 21),
                                 quat_to_rot(q) if child == FRAME_BODY_FRD and np.all(np.isfinite(q)) else None)
    return VisionSample(
        t_s=usec_to_s(m.time_usec, now_s),
        position_ned_m=np.array([m.x, m.y, m.z], dtype=float),
        q=q,
        velocity_ned_m_s=v,
        position_var_m2=pos_var,
        yaw_var_rad2=yaw_var,
        reset_counter=int(getattr(m, "reset_counter", 0)),
        velocity_var_m2_s2=vel_var,
        quality=int(getattr(m, "quality", 0)),
    )


def vision_position_estimate_to_vision(m, now_s: float) -> VisionSample:
    """VISION_POSITION_ESTIMATE (MAV_FRAME_LOCAL_NED, Euler ZYX in rad) to a :class:`VisionSample`."""
    eul = (m.roll, m.pitch, m.yaw)
    q = euler_to_quat(*eul) if all(math.isfinite(a) for a in eul) else np.full(4, np.nan)
    pos_var, yaw_var = pose_variances(getattr(m, "covariance", [float("nan")] * 21))
    return VisionSample(
        t_s=usec_to_s(m.usec, now_s),
        position_ned_m=np.array([m.x, m.y, m.z], dtype=float),
        q=q,
        position_var_m2=pos_var,
        yaw_var_rad2=yaw_var,
        reset_counter=int(getattr(m, "reset_counter", 0)),
    )


def usec_to_s(t_usec: int, now_s: float) -> float:
    """A message timestamp in autopilot microseconds to seconds; 0 means "now"."""
    return float(now_s) if t_usec == 0 else t_usec * 1e-6


# --- planner (TRAJECTORY_REPRESENTATION_WAYPOINTS) ----------------------------------------
WAYPOINT_FIELDS = ("pos_x", "pos_y", "pos_z", "vel_x", "vel_y", "vel_z", "acc_x", "acc_y", "acc_z", "pos_yaw", "vel_yaw")


def waypoints_from_msg(m) -> np.ndarray:
    """The 5x11 block (rows: waypoints; columns x y z vx vy vz ax ay az yaw yaw_rate; NED, SI)."""
    return np.array([list(getattr(m, f)) for f in WAYPOINT_FIELDS], dtype=float).T


def waypoints_to_fields(block: np.ndarray) -> tuple[dict[str, list[float]], int]:
    """Message fields for a 5x11 block and ``valid_points`` (rows up to the last with a finite value)."""
    b = np.asarray(block, dtype=float)
    if b.shape != (5, 11):
        raise ConversionError(f"planner block must be 5x11, got {b.shape}")
    finite_rows = np.flatnonzero(np.isfinite(b).any(axis=1))
    valid = int(finite_rows[-1]) + 1 if finite_rows.size else 0
    return {f: [float(x) for x in b[:, k]] for k, f in enumerate(WAYPOINT_FIELDS)}, valid


# --- commands and mission items ------------------------------------------------------------
def xy_from_int(frame: int, x: int, y: int) -> tuple[float, float]:
    """COMMAND_INT x/y to COMMAND_LONG units: degrees (global) or metres (local); raw otherwise."""
    if frame in GLOBAL_FRAMES:
        return x * 1e-7, y * 1e-7
    if frame in LOCAL_FRAMES:
        return x * 1e-4, y * 1e-4
    return float(x), float(y)


def command_int_params(m) -> list[float]:
    """The seven COMMAND_LONG-style params of a COMMAND_INT (x/y scaled by frame)."""
    x, y = xy_from_int(m.frame, m.x, m.y)
    return [m.param1, m.param2, m.param3, m.param4, x, y, m.z]


def mission_item_from_int(m, mission_type: int = 0) -> MissionItem:
    """MISSION_ITEM_INT to a :class:`MissionItem` (local x/y from metres*1e4 to metres)."""
    if m.frame in LOCAL_FRAMES:
        x, y = m.x * 1e-4, m.y * 1e-4
    else:
        x, y = int(m.x), int(m.y)
    return MissionItem(m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2,
                       m.param3, m.param4, x, y, m.z, mission_type)


def mission_item_from_float(m, mission_type: int = 0) -> MissionItem:
    """Legacy MISSION_ITEM (float x/y: degrees or metres) to a :class:`MissionItem`."""
    if m.frame in GLOBAL_FRAMES:
        if not (math.isfinite(m.x) and math.isfinite(m.y)):
            raise ConversionError("MISSION_ITEM: non-finite latitude/longitude")
        x, y = int(round(m.x * 1e7)), int(round(m.y * 1e7))
    elif m.frame in LOCAL_FRAMES:
        x, y = float(m.x), float(m.y)
    else:
        x, y = _raw_int(m.x), _raw_int(m.y)
    return MissionItem(m.seq, m.frame, m.command, m.current, m.autocontinue, m.param1, m.param2,
                       m.param3, m.param4, x, y, m.z, mission_type)


def mission_item_int_xy(item: MissionItem) -> tuple[int, int]:
    """MISSION_ITEM_INT x/y (int32) for a stored item."""
    if item.frame in LOCAL_FRAMES:
        return _clamp_i32(round(float(item.x) * 1e4)), _clamp_i32(round(float(item.y) * 1e4))
    return _clamp_i32(_raw_int(item.x)), _clamp_i32(_raw_int(item.y))


def _raw_int(v) -> int:
    v = float(v)
    return int(round(v)) if math.isfinite(v) else 0


def _clamp_i32(v: int) -> int:
    return max(-(2**31), min(2**31 - 1, int(v)))


# --- PX4 version -----------------------------------------------------------------------------
def px4_sw_version(version: str, release_type: int = 255) -> int:
    """"1.14.0" -> 0x010E00FF: major<<24 | minor<<16 | patch<<8 | type (255 = FIRMWARE_VERSION_TYPE_OFFICIAL)."""
    parts = [int(p) for p in version.split(".")]
    if len(parts) != 3 or not all(0 <= p <= 255 for p in parts):
        raise ValueError(f"version {version!r}: expected major.minor.patch with parts 0..255")
    return (parts[0] << 24) | (parts[1] << 16) | (parts[2] << 8) | (release_type & 0xFF)
