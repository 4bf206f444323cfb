"""Go-to goals for offboard flight (the request a ground tool sends on Zenoh
``floorhop/<vehicle>/companion/goto``), pure: parsing and validation of the request, and the
planner request block that turns a goal into the same path-planning problem as a mission item.

Request (JSON object; units in the names, NED as everywhere):

- ``{"north_m": N, "east_m": E, "up_m": U}``: a point, U metres up from the take-off floor;
- ``{"north_m": N, "east_m": E, "floor": K}`` (``"height_m": H`` optional, default
  ``GotoConfig.default_height_m``): H metres above floor K, floors numbered by elevation from 0
  as the companion's map layers (the take-off floor is 0 until a lower one is found);
- optional ``"yaw_deg"`` (heading at the goal; default: along the path), ``"id"`` (echoed);
- ``{"cancel": true}``: stop (the companion stops streaming setpoints; see ``goto_io``).

Bad input raises :class:`ValueError` with a one-line reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from companion.planning.planner_server import COLS, ROWS

KEYS = {"north_m", "east_m", "up_m", "floor", "height_m", "yaw_deg", "id", "cancel"}


@dataclass(frozen=True)
class GotoGoal:
    """A goal: ``target_ned`` (m), heading at the goal (rad, NaN: along the path), the request id."""

    target_ned: np.ndarray
    yaw_rad: float = math.nan
    id: str = ""


def _number(obj: dict, key: str) -> float:
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError(f"goto: {key} must be a finite number, got {v!r}")
    return float(v)


def parse_goto(obj, floor_elevations_m: list[float], default_height_m: float = 1.2) -> GotoGoal | None:
    """A request object -> :class:`GotoGoal`, or None for a cancel. ``floor_elevations_m``: the
    elevation (m, up) of each floor number (sorted ascending)."""
    if not isinstance(obj, dict):
        raise ValueError(f"goto: the request must be a JSON object, got {type(obj).__name__}")
    unknown = set(obj) - KEYS
    if unknown:
        raise ValueError(f"goto: unknown field(s) {sorted(unknown)} (known: {sorted(KEYS)})")
    if obj.get("cancel"):
        return None
    for k in ("north_m", "east_m"):
        if k not in obj:
            raise ValueError(f"goto: {k} is missing")
    n, e = _number(obj, "north_m"), _number(obj, "east_m")
    if ("up_m" in obj) == ("floor" in obj):
        raise ValueError("goto: give exactly one of up_m or floor")
    if "up_m" in obj:
        if "height_m" in obj:
            raise ValueError("goto: height_m goes with floor, not with up_m")
        up = _number(obj, "up_m")
    else:
        k = obj["floor"]
        if isinstance(k, bool) or not isinstance(k, int):
            raise ValueError(f"goto: floor must be an integer, got {k!r}")
        if not 0 <= k < len(floor_elevations_m):
            raise ValueError(f"goto: floor {k} is not mapped (known floors 0..{len(floor_elevations_m) - 1})")
        h = _number(obj, "height_m") if "height_m" in obj else float(default_height_m)
        if h <= 0:
            raise ValueError(f"goto: height_m must be above the floor, got {h}")
        up = float(floor_elevations_m[k]) + h
    yaw = math.radians(_number(obj, "yaw_deg")) if "yaw_deg" in obj else math.nan
    return GotoGoal(np.array([n, e, -up]), yaw, str(obj.get("id", "")))


def goto_request(position_ned: np.ndarray, goal: GotoGoal, yaw_rad: float) -> np.ndarray:
    """The planner request block for a goal (as the autopilot would send for a mission item):
    point 0 the vehicle (``yaw_rad`` its heading), point 1 the goal."""
    r = np.full((ROWS, COLS), np.nan)
    r[0, 0:3] = position_ned
    r[0, 9] = yaw_rad
    r[1, 0:3] = goal.target_ned
    r[1, 9] = goal.yaw_rad
    return r
