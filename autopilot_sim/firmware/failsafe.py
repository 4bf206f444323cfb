"""Failsafe conditions and the actions they call for (PX4 commander ``failsafe/`` reduced to ours).

Conditions watched each control step, with the parameter that selects the action:

| condition | when | action |
|---|---|---|
| position lost | armed in air, local position (xy or z) invalid | DESCEND (level, velocity-only) until landed |
| vision lost | estimator no longer fusing vision | FH_VIS_LOSS_ACT: 1 hold, land after FH_VIS_HOLD_T; 2 land; 3 hold (see below) |
| offboard lost | in OFFBOARD, no valid setpoint for COM_OF_LOSS_T | COM_OBL_RC_ACT (0-2: position hold, no sticks here; 3 return; 4 land; 5 hold; 6 terminate; 7 disarm) |
| GCS lost | a GCS heartbeat was seen, then none for COM_DL_LOSS_T | NAV_DLL_ACT (0 warn; 1 hold; 2 return; 3 land; 5 terminate; 6 disarm), except in the modes of COM_DLL_EXCEPT |
| companion lost | a compid-191 heartbeat was seen, then none for FH_CMP_LOSS_T | FH_CMP_LOSS_ACT (same values as NAV_DLL_ACT) |
| crash | the simulator reports an impact that broke the vehicle (:meth:`FailsafeMonitor.on_crash`) | terminate (motors off; PX4's failure detector terminates a crashed vehicle) |

Vision loss and the dead-reckoning timeout (the order of events with the defaults): EKF2 stops
fusing vision ``ev_timeout_s`` (0.4 s) after the last pose arrived ("Vision lost: holding"), then
dead-reckons on the IMU; its horizontal position stays valid until EKF2_NOAID_TOUT (1 s) after the
last vision fusion, so with FH_VIS_HOLD_T = 2 s the hold ends after about 0.6 s, when the position
is lost: the vehicle descends level ("Position estimate lost: descending level"; Land needs a
position, and PX4 too degrades Land to Descend without one), and the pending "land after the
hold" is dropped, since it is already descending. This is PX4's rule for its failsafe hold
(COM_FAIL_ACT_T): the hold before an action is skipped as soon as the vehicle cannot hold
position. The hold runs its full FH_VIS_HOLD_T, then lands ("Vision still lost after the hold:
landing"), only when EKF2_NOAID_TOUT exceeds the vision timeout plus FH_VIS_HOLD_T (PX4's default
EKF2_NOAID_TOUT is 5 s; ours is 1 s: IMU dead reckoning indoors drifts quickly). A reaction that
finds the vehicle already landing or descending changes nothing, and its message says so (the
commander rewrites it from ``FailsafeEvent.cause``).

Actions are raised once, on the rising edge of their condition (PX4: the vehicle stays in the
failsafe mode after the condition clears until the user switches); position loss is re-asserted on
every step while it lasts. While position or vision is lost in the air the commander only accepts
a switch to Hold, Land (vision) or Land (position): never a fly-away. Conditions also block arming.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass
from enum import IntEnum

from autopilot_sim.firmware.params import ParamStore
from autopilot_sim.firmware.types import Estimate

log = logging.getLogger(__name__)

MAV_COMP_ID_ONBOARD_COMPUTER = 191
MAV_TYPE_GCS = 6
MAV_TYPE_ONBOARD_CONTROLLER = 18
# MAV_SEVERITY
SEV_CRITICAL, SEV_WARNING, SEV_NOTICE, SEV_INFO = 2, 4, 5, 6


class Action(IntEnum):
    """Failsafe actions, in increasing severity."""

    NONE = 0
    WARN = 1
    POSCTL = 2
    HOLD = 3
    RTL = 4
    LAND = 5
    DESCEND = 6
    DISARM = 7
    TERMINATE = 8


OBL_ACTION = {0: Action.POSCTL, 1: Action.POSCTL, 2: Action.POSCTL, 3: Action.RTL, 4: Action.LAND,
              5: Action.HOLD, 6: Action.TERMINATE, 7: Action.DISARM}
DLL_ACTION = {0: Action.WARN, 1: Action.HOLD, 2: Action.RTL, 3: Action.LAND, 5: Action.TERMINATE, 6: Action.DISARM}
VIS_ACTION = {1: Action.HOLD, 2: Action.LAND, 3: Action.HOLD}

# COM_DLL_EXCEPT bits by mode group
EXCEPT_BIT = {"mission": 1, "auto": 2, "offboard": 4}


@dataclass
class FailsafeEvent:
    """An action to apply now, why, and how loud (MAV_SEVERITY) the STATUSTEXT should be."""

    condition: str
    action: Action
    reason: str
    severity: int = SEV_CRITICAL
    cause: str = ""  # the reason's subject ("Vision lost"), for a message when the action changes nothing


class LinkMonitor:
    """Heartbeats of the ground station(s) and of the companion computer."""

    def __init__(self) -> None:
        self.gcs_t_s: float | None = None
        self.companion_t_s: float | None = None

    def on_heartbeat(self, t_s: float, sysid: int, compid: int, mav_type: int) -> None:
        if compid == MAV_COMP_ID_ONBOARD_COMPUTER or mav_type == MAV_TYPE_ONBOARD_CONTROLLER:
            self.companion_t_s = t_s
        elif mav_type == MAV_TYPE_GCS:
            self.gcs_t_s = t_s

    @staticmethod
    def _age(t_s: float, last: float | None) -> float:
        return math.inf if last is None else t_s - last

    def gcs_age_s(self, t_s: float) -> float:
        return self._age(t_s, self.gcs_t_s)

    def companion_age_s(self, t_s: float) -> float:
        return self._age(t_s, self.companion_t_s)


class FailsafeMonitor:
    """Turns conditions into edge-triggered :class:`FailsafeEvent` and keeps the active set."""

    def __init__(self, params: ParamStore):
        self.p = params
        self.links = LinkMonitor()
        self.active: dict[str, str] = {}  # condition -> reason
        self._vision_land_at_s = math.inf
        self._crash: str | None = None  # reported and not yet raised

    def update(self, t_s: float, est: Estimate | None, armed: bool, in_air: bool, mode_group: str,
               offboard_age_s: float) -> list[FailsafeEvent]:
        """Evaluate every condition; return the actions to apply now, least severe first.

        ``mode_group``: "mission", "auto" (hold, takeoff, land, return, descend), "offboard" or
        "position" (POSCTL); ``offboard_age_s``: age of the newest valid offboard setpoint."""
        g = self.p.get
        ev: list[FailsafeEvent] = []
        flying = armed and in_air
        pos_ok = est is not None and est.xy_valid and est.z_valid
        vis_ok = est is not None and est.vision_fusing

        edge = self._edge("position_lost", not pos_ok, "no valid local position")
        if not pos_ok and flying:  # re-asserted while it lasts: nothing else can be flown
            if edge == "rise" and math.isfinite(self._vision_land_at_s):
                # the vision-loss hold cannot go on without a position: it ends here, the level
                # descent is the landing it was waiting for (no "land after the hold" later)
                log.info("vision-loss hold cut short by the position loss (EKF2_NOAID_TOUT)")
                self._vision_land_at_s = math.inf
            ev.append(FailsafeEvent("position_lost", Action.DESCEND, "Position estimate lost: descending level" if edge == "rise" else "",
                                    cause="Position estimate lost"))
        elif edge == "fall":
            ev.append(FailsafeEvent("position_lost", Action.NONE, "Local position regained", SEV_INFO))

        edge = self._edge("vision_lost", not vis_ok, "vision not fused")
        if edge == "rise" and flying:
            code = int(g("FH_VIS_LOSS_ACT"))
            act = VIS_ACTION.get(code, Action.LAND)
            # no hold timer without a position: the vehicle is descending level already
            self._vision_land_at_s = t_s + float(g("FH_VIS_HOLD_T")) if code == 1 and pos_ok else math.inf
            ev.append(FailsafeEvent("vision_lost", act, f"Vision lost: {'holding' if act == Action.HOLD else 'landing'}",
                                    cause="Vision lost"))
        elif edge == "fall":
            self._vision_land_at_s = math.inf
            ev.append(FailsafeEvent("vision_lost", Action.NONE, "Vision regained", SEV_INFO))
        if not vis_ok and flying and t_s >= self._vision_land_at_s:
            self._vision_land_at_s = math.inf
            ev.append(FailsafeEvent("vision_lost", Action.LAND, "Vision still lost after the hold: landing",
                                    cause="Vision still lost after the hold"))

        of_lost = mode_group == "offboard" and offboard_age_s > float(g("COM_OF_LOSS_T"))
        if self._edge("offboard_lost", of_lost, "offboard setpoints lost") == "rise" and armed:
            act = OBL_ACTION[int(g("COM_OBL_RC_ACT"))]
            ev.append(FailsafeEvent("offboard_lost", act, f"Offboard setpoints lost: {act.name.lower()}",
                                    cause="Offboard setpoints lost"))

        for cond, age, timeout, act_param, what in (
            ("gcs_lost", self.links.gcs_age_s(t_s), float(g("COM_DL_LOSS_T")), "NAV_DLL_ACT", "GCS connection"),
            ("companion_lost", self.links.companion_age_s(t_s), float(g("FH_CMP_LOSS_T")), "FH_CMP_LOSS_ACT", "Companion computer"),
        ):
            edge = self._edge(cond, math.isfinite(age) and age > timeout, f"no {what.split()[0]} heartbeat for {timeout:g} s")
            if edge == "rise":
                act = DLL_ACTION[int(g(act_param))]
                excepted = cond == "gcs_lost" and int(g("COM_DLL_EXCEPT")) & EXCEPT_BIT.get(mode_group, 0)
                if not flying or excepted:
                    act = Action.WARN
                ev.append(FailsafeEvent(cond, act, f"{what} lost", SEV_CRITICAL if act > Action.WARN else SEV_WARNING))
            elif edge == "fall":
                ev.append(FailsafeEvent(cond, Action.NONE, f"{what} regained", SEV_INFO))
        if self._crash is not None:
            text, self._crash = self._crash, None
            self.active["crash"] = f"crashed ({text}): restart the autopilot"
            ev.append(FailsafeEvent("crash", Action.TERMINATE, f"Crash detected ({text}): motors stopped"))
        ev.sort(key=lambda e: e.action)
        return ev

    def on_crash(self, t_s: float, text: str) -> None:
        """The vehicle crashed at ``t_s`` (``text``: what it hit, how fast): raised at the next
        :meth:`update` as a TERMINATE; the condition stays (no arming until a restart)."""
        log.warning("crash reported at t=%.3f s: %s", t_s, text)
        self._crash = str(text)

    # --- queries for the commander ---------------------------------------------------------------
    def blocks_arming(self) -> str:
        """The reason arming must be refused, or ''."""
        for cond in ("crash", "position_lost", "vision_lost", "offboard_lost"):
            if cond in self.active:
                return self.active[cond]
        if "gcs_lost" in self.active and int(self.p.get("NAV_DLL_ACT")) != 0:
            return "no connection to the ground station (NAV_DLL_ACT set)"
        if "companion_lost" in self.active and int(self.p.get("FH_CMP_LOSS_ACT")) != 0:
            return "no connection to the companion computer (FH_CMP_LOSS_ACT set)"
        return ""

    def companion_present(self, t_s: float) -> bool:
        return self.links.companion_age_s(t_s) <= float(self.p.get("FH_CMP_LOSS_T"))

    # --- internals -------------------------------------------------------------------------------
    def _edge(self, cond: str, now: bool, reason: str) -> str:
        """Track ``cond``: "rise", "fall" or ""."""
        was = cond in self.active
        if now and not was:
            self.active[cond] = reason
            log.info("failsafe condition %s: %s", cond, reason)
            return "rise"
        if not now and was:
            del self.active[cond]
            log.info("failsafe condition %s cleared", cond)
            return "fall"
        return ""
