"""Lowering the altitude setpoint when the laser loses the floor (paper Sect. III-B, issue 4).

The altitude filter (:mod:`companion.estimation.altitude_kf`) falls back on the barometer when the
mirror beams give no usable range and, after ``max_baro_gap_s`` on the barometer alone, raises
:attr:`AltitudeKF.lower_setpoint`: "the barometer for short gaps, after which the altitude setpoint
is lowered". This module is the pure decision; ``companion/link/lower_altitude.py`` acts on it.

Decision (:class:`AltitudeGuard`, one per vehicle): on the *rising edge* of ``lower_setpoint``
(a gap starts) while the vehicle is armed and in the air, ask for the height

    h_target = max(h - lower_by_m, min_height_m)

above the current floor (``h`` the estimated height above it), but never higher than ``h``: a
vehicle already at or below ``min_height_m`` (or within ``min_drop_m`` of the target) is left where
it is. One decision per gap: the guard re-arms when the laser altitude returns (the flag falls). A
gap that starts on the ground or while disarmed asks for nothing.

Command (PX4 semantics, what ``autopilot_sim/firmware/command_handler.py`` implements too):
COMMAND_LONG MAV_CMD_DO_REPOSITION (192), param1 -1 (default speed), param2
MAV_DO_REPOSITION_FLAGS_CHANGE_MODE (PX4 switches to AUTO.LOITER / HOLD and holds there), param3 0,
param4 NaN (keep the yaw), param5/6 NaN (latitude/longitude: stay at the current position), param7
the altitude AMSL. COMMAND_LONG carries frame 0, MAV_FRAME_GLOBAL: PX4's DO_REPOSITION takes an AMSL
altitude (a local frame is not accepted for it), so the height drop is converted with the
autopilot's own local position and its global origin:

    down_target = down_now + (h - h_target),   alt_amsl = origin_alt - down_target

(``down_now`` the autopilot's LOCAL_POSITION_NED z, ``origin_alt`` GPS_GLOBAL_ORIGIN's altitude, the
altitude of the local frame's origin; the drop is applied in the autopilot's own frame, so an
offset between its local frame and ours does not matter).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from floorhop.config import Section, param

MAV_CMD_DO_REPOSITION = 192
MAV_DO_REPOSITION_FLAGS_CHANGE_MODE = 1


class AltitudeGuardConfig(Section):
    """What the companion does when the laser loses the floor for longer than ``altitude.max_baro_gap_s``."""

    enabled: bool = param(True, "ask the autopilot (DO_REPOSITION) for a lower altitude when the altitude filter raises lower_setpoint")
    lower_by_m: float = param(0.3, "drop from the current height above the floor", "m", ge=0.0, le=10.0)
    min_height_m: float = param(0.6, "never ask for less than this height above the floor", "m", ge=0.0, le=50.0)
    min_drop_m: float = param(0.05, "a smaller drop is not asked for (already low enough)", "m", ge=0.0, le=5.0)
    ack_timeout_s: float = param(1.0, "resend the command when it is not acknowledged within this (wall clock)", "s", ge=0.05, le=30.0)
    max_tries: int = param(3, "sends of one command at most", "", ge=1, le=20)


@dataclass
class GapDecision:
    """What the guard decided when a gap started. ``lower``: send a request to ``target_height_m``
    above the floor; otherwise ``reason`` says why not. Heights in m above the current floor."""

    t_s: float
    lower: bool
    height_m: float
    target_height_m: float
    floor_index: int
    floor_elevation_m: float
    reason: str = ""

    @property
    def drop_m(self) -> float:
        return self.height_m - self.target_height_m


def target_height_m(height_m: float, lower_by_m: float, min_height_m: float) -> float:
    """``max(height - lower_by, min_height)``, never above ``height`` (m above the floor)."""
    if not math.isfinite(height_m):
        raise ValueError(f"target_height_m: height {height_m} is not finite")
    return min(height_m, max(height_m - lower_by_m, min_height_m))


class AltitudeGuard:
    """Step object: :meth:`update` once per altitude-filter step; returns a :class:`GapDecision`
    at the start of a gap (the rising edge of ``lower_setpoint``), else None."""

    def __init__(self, cfg: AltitudeGuardConfig | None = None):
        self.cfg = cfg or AltitudeGuardConfig()
        self.in_gap = False
        self.gaps = 0
        self.decisions: list[GapDecision] = []

    def update(self, t_s: float, lower_setpoint: bool, height_m: float, flying: bool,
               floor_index: int = 0, floor_elevation_m: float = 0.0) -> GapDecision | None:
        """``height_m``: estimated height above the current floor (m); ``flying``: armed and in the air."""
        if not lower_setpoint:
            self.in_gap = False  # the laser altitude is back: the next gap gets its own decision
            return None
        if self.in_gap:
            return None
        self.in_gap = True
        self.gaps += 1
        cfg = self.cfg
        target = target_height_m(height_m, cfg.lower_by_m, cfg.min_height_m)
        d = GapDecision(t_s, False, height_m, target, floor_index, floor_elevation_m)
        if not cfg.enabled:
            d.reason = "disabled"
        elif not flying:
            d.reason = "not flying"
        elif height_m - target < max(cfg.min_drop_m, 1e-6):
            d.reason = f"already low ({height_m:.2f} m, minimum {cfg.min_height_m:.2f} m)"
        else:
            d.lower = True
        self.decisions.append(d)
        return d


def reposition_altitude_amsl_m(origin_alt_m: float, local_down_m: float, height_m: float, target_height_m: float) -> float:
    """DO_REPOSITION's param7 (m AMSL): the autopilot's current local down ``local_down_m`` moved
    down by ``height_m - target_height_m``, with its local origin at ``origin_alt_m`` AMSL."""
    down_target = local_down_m + (height_m - target_height_m)
    return origin_alt_m - down_target


def reposition_params(alt_amsl_m: float) -> list[float]:
    """The seven COMMAND_LONG parameters of DO_REPOSITION to ``alt_amsl_m`` here (see the module docstring)."""
    if not math.isfinite(alt_amsl_m):
        raise ValueError(f"reposition_params: altitude {alt_amsl_m} is not finite")
    return [-1.0, float(MAV_DO_REPOSITION_FLAGS_CHANGE_MODE), 0.0, math.nan, math.nan, math.nan, float(alt_amsl_m)]
