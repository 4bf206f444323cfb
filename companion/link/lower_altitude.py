"""Acting on the altitude filter's ``lower_setpoint`` over MAVLink (adapter; the decision is
:mod:`companion.altitude_guard`).

Once per main-loop step (:meth:`LowerAltitude.service`): the guard sees the altitude filter's flag,
its height above the current floor and whether the autopilot is flying (HEARTBEAT armed +
EXTENDED_SYS_STATE in air, :mod:`companion.link.autopilot_state`). When it decides to lower, this
sends COMMAND_LONG MAV_CMD_DO_REPOSITION to the autopilot (``mavlink.target_sysid/compid``) with the
altitude AMSL from the autopilot's LOCAL_POSITION_NED z and GPS_GLOBAL_ORIGIN altitude (see the
guard's docstring), and a STATUSTEXT (severity WARNING) "altitude: laser floor lost, lowering to
X m" for the ground station. The command is resent (``confirmation`` counting up) when no
COMMAND_ACK comes within ``ack_timeout_s``, at most ``max_tries`` times; a refusal is logged. Every
gap start, command, acknowledgement and refusal goes into ``events`` (``events.jsonl``, as
``{"event": "lower_altitude", ...}``) and the node's counters (``lower_altitude_*``).

Both messages go out as housekeeping (held in lockstep until the next frame's release, so
nothing follows an acknowledged laser frame on the link).
"""

from __future__ import annotations

import logging
import math
import time
from typing import Callable

from pymavlink.dialects.v20 import common as M

from companion.altitude_guard import (
    MAV_CMD_DO_REPOSITION, AltitudeGuard, AltitudeGuardConfig, GapDecision, reposition_altitude_amsl_m,
    reposition_params,
)

log = logging.getLogger(__name__)

RESULT_NAMES = {0: "ACCEPTED", 1: "TEMPORARILY_REJECTED", 2: "DENIED", 3: "UNSUPPORTED", 4: "FAILED",
                5: "IN_PROGRESS", 6: "CANCELLED"}


def statustext_message(text: str, severity: int = M.MAV_SEVERITY_WARNING) -> M.MAVLink_statustext_message:
    """One STATUSTEXT (at most 50 characters: longer texts are cut)."""
    return M.MAVLink_statustext_message(severity, text.encode("utf-8")[:50], 0, 0)


class LowerAltitude:
    """See the module docstring. ``record(event_dict)`` writes an event; ``counters`` is a dict the
    node reports (keys ``lower_altitude_*`` are added)."""

    def __init__(self, cfg: AltitudeGuardConfig, link, altitude, record: Callable[[dict], None] | None = None,
                 counters: dict | None = None, wall_s: Callable[[], float] = time.monotonic):
        self.cfg = cfg
        self.link = link
        self.altitude = altitude  # companion.estimation.altitude_kf.AltitudeKF
        self.guard = AltitudeGuard(cfg)
        self._record = record or (lambda ev: None)
        self.counters = counters if counters is not None else {}
        for k in ("gaps", "requests", "sends", "accepted", "refused", "unanswered"):
            self.counters.setdefault(f"lower_altitude_{k}", 0)
        self._wall_s = wall_s
        self._pending: dict | None = None  # {"params", "tries", "sent_s", "t_s", "target_height_m"}

    # -------------------------------------------------------------------------- main loop
    def service(self) -> None:
        self._acks()
        kf = self.altitude
        if not kf.initialised:
            return
        st = kf.state()
        d = self.guard.update(st.t_s, bool(kf.lower_setpoint), st.z_m - st.floor_elevation_m, self.link.autopilot.flying,
                              st.floor_index, st.floor_elevation_m)
        if d is not None:
            self._on_gap(d)
        self._retry()

    def _event(self, what: str, t_s: float, **kw) -> None:
        ev = {"t_s": t_s, "event": "lower_altitude", "what": what, **kw}
        self._record(ev)

    def _on_gap(self, d: GapDecision) -> None:
        self.counters["lower_altitude_gaps"] += 1
        base = dict(height_m=d.height_m, target_height_m=d.target_height_m, floor=d.floor_index,
                    floor_elevation_m=d.floor_elevation_m)
        if not d.lower:
            log.info("altitude: laser floor lost at t=%.2f s, not lowering: %s", d.t_s, d.reason)
            self._event("gap", d.t_s, action="none", reason=d.reason, **base)
            return
        ap = self.link.autopilot
        origin = ap.origin_altitude_m
        if origin is None or ap.local_down_m is None:
            why = "no global origin (GPS_GLOBAL_ORIGIN / HOME_POSITION)" if origin is None else "no LOCAL_POSITION_NED"
            log.warning("altitude: laser floor lost at t=%.2f s, cannot ask for %.2f m: %s", d.t_s, d.target_height_m, why)
            self._event("gap", d.t_s, action="none", reason=why, **base)
            return
        alt = reposition_altitude_amsl_m(origin, ap.local_down_m, d.height_m, d.target_height_m)
        self.counters["lower_altitude_requests"] += 1
        text = f"altitude: laser floor lost, lowering to {d.target_height_m:.2f} m"
        log.warning("%s (DO_REPOSITION to %.2f m AMSL, local down %.2f -> %.2f m)", text, alt, ap.local_down_m,
                    ap.local_down_m + d.drop_m)
        self.link.send(statustext_message(text, M.MAV_SEVERITY_WARNING), housekeeping=True)
        self._pending = {"params": reposition_params(alt), "tries": 0, "sent_s": -math.inf, "t_s": d.t_s,
                         "target_height_m": d.target_height_m}
        self._event("request", d.t_s, action="reposition", alt_amsl_m=alt, local_down_m=ap.local_down_m,
                    target_down_m=ap.local_down_m + d.drop_m, **base)
        self._retry()

    def _retry(self) -> None:
        p = self._pending
        if p is None:
            return
        now = self._wall_s()
        if now - p["sent_s"] < self.cfg.ack_timeout_s:
            return
        if p["tries"] >= self.cfg.max_tries:
            log.warning("altitude: DO_REPOSITION not acknowledged after %d tries", p["tries"])
            self.counters["lower_altitude_unanswered"] += 1
            self._event("unanswered", self.altitude.t_s, tries=p["tries"])
            self._pending = None
            return
        mc = self.link.cfg
        self.link.send(M.MAVLink_command_long_message(mc.target_sysid, mc.target_compid, MAV_CMD_DO_REPOSITION,
                                                      p["tries"], *p["params"]), housekeeping=True)
        p["tries"] += 1
        p["sent_s"] = now
        self.counters["lower_altitude_sends"] += 1

    def _acks(self) -> None:
        acks = self.link.command_acks
        while acks:
            cmd, result = acks.popleft()
            if cmd != MAV_CMD_DO_REPOSITION:
                continue
            p = self._pending
            name = RESULT_NAMES.get(result, str(result))
            t = self.altitude.t_s
            if result == M.MAV_RESULT_IN_PROGRESS:
                continue
            if result == M.MAV_RESULT_ACCEPTED:
                self.counters["lower_altitude_accepted"] += 1
                log.info("altitude: the autopilot accepted the lower altitude (%s)", name)
            else:
                self.counters["lower_altitude_refused"] += 1
                log.warning("altitude: the autopilot refused DO_REPOSITION to the lower altitude: %s", name)
            self._event("ack", t, result=int(result), result_name=name,
                        target_height_m=None if p is None else p["target_height_m"])
            self._pending = None
