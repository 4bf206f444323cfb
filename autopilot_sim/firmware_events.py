"""The firmware's events as records for ``events.jsonl`` and ``sim/events`` (pure: no I/O).

:class:`FirmwareEventTap` stands between the :class:`~autopilot_sim.firmware.autopilot.Autopilot`
and the MAVLink server. The server reads events once (``pop_events``: each becomes a STATUSTEXT;
``mission_reached``: MISSION_ITEM_REACHED), so whatever else wants them must take them first and
hand them on: :meth:`FirmwareEventTap.collect` drains the autopilot after every firmware step and
every server tick, keeps what it drained for the server (which gets the same events, in the same
order, from the tap's ``pop_events`` / ``mission_reached``), and returns JSON-ready records, each
stamped with the simulated time ``t_s`` of the firmware step (or command) that raised it:

- ``{"event": "statustext", "source": "firmware", "text", "severity", "severity_name"}``: every
  event text of the firmware (mode changes, arming, failsafe reactions, landing, mission items...);
- ``{"event": "armed" | "disarmed"}``;
- ``{"event": "mode", "custom_mode", "mode", "previous"}``: the PX4 custom_mode changed
  (``mode`` as ``AUTO.LOITER``, ``OFFBOARD``...);
- ``{"event": "landed_state", "landed_state", "name"}``: MAV_LANDED_STATE changed;
- ``{"event": "failsafe", "condition", "active", "reason"}``: a failsafe condition rose or cleared;
- ``{"event": "mission_item_reached", "seq"}``.

Everything else (``status``, ``command``, parameters...) is passed through to the autopilot, so
the tap is an ``AutopilotApi`` for the server. STATUSTEXT the server itself sends (command or
parameter refusals) are recorded by the app around ``MavlinkServer.statustext``
(``source: "server"``).
"""

from __future__ import annotations

SEVERITY_NAME = {0: "EMERGENCY", 1: "ALERT", 2: "CRITICAL", 3: "ERROR", 4: "WARNING", 5: "NOTICE", 6: "INFO",
                 7: "DEBUG"}
SERVER_BACKLOG = 1000  # events kept for a server that never reads them (a tap without a server)
LANDED_STATE_NAME = {0: "UNDEFINED", 1: "ON_GROUND", 2: "IN_AIR", 3: "TAKEOFF", 4: "LANDING"}

_PX4_MAIN = {1: "MANUAL", 2: "ALTCTL", 3: "POSCTL", 4: "AUTO", 5: "ACRO", 6: "OFFBOARD", 7: "STABILIZED"}
_PX4_AUTO = {1: "READY", 2: "TAKEOFF", 3: "LOITER", 4: "MISSION", 5: "RTL", 6: "LAND"}


def px4_mode_name(custom_mode: int) -> str:
    """PX4 custom_mode (main << 16 | sub << 24) as a name such as AUTO.MISSION."""
    main, sub = (custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF
    name = _PX4_MAIN.get(main, f"MODE{main}")
    return f"{name}.{_PX4_AUTO.get(sub, sub)}" if main == 4 else name


def statustext_record(t_s: float, text: str, severity: int, source: str) -> dict:
    """One STATUSTEXT as an events.jsonl record."""
    return {"t_s": float(t_s), "event": "statustext", "source": source, "text": str(text), "severity": int(severity),
            "severity_name": SEVERITY_NAME.get(int(severity), str(severity))}


class FirmwareEventTap:
    """Drains the autopilot's events into records and replays them to the MAVLink server (see the
    module docstring). ``autopilot``: a ``firmware.autopilot.Autopilot`` (its ``commander`` and
    ``failsafe`` are read for the state changes)."""

    def __init__(self, autopilot):
        self._ap = autopilot
        self._texts: list[tuple[str, int]] = []  # for the server
        self._reached: list[int] = []
        self._new_texts: list[tuple[str, int]] = []  # not recorded yet
        self._new_reached: list[int] = []
        c = autopilot.commander
        self._armed = bool(c.armed)
        self._mode = int(c.custom_mode)
        self._landed = int(c.landed_state())
        self._failsafe = dict(autopilot.failsafe.active)

    def __getattr__(self, name):
        # only called for what the tap does not define: the rest of AutopilotApi
        return getattr(self._ap, name)

    # --- what the MAVLink server reads ---------------------------------------------------------
    def pop_events(self) -> list[tuple[str, int]]:
        """The firmware's ``(text, severity)`` events since the last call, oldest first (as
        ``Autopilot.pop_events``), including those :meth:`collect` has already recorded."""
        self._drain()
        out, self._texts = self._texts, []
        return out

    def mission_reached(self) -> list[int]:
        self._drain()
        out, self._reached = self._reached, []
        return out

    # --- what the app records ----------------------------------------------------------------
    def collect(self, t_s: float) -> list[dict]:
        """Records of everything the firmware raised since the last call, stamped ``t_s``: call
        it right after each firmware step (with that step's time) and after each server tick."""
        self._drain()
        texts, self._new_texts = self._new_texts, []
        reached, self._new_reached = self._new_reached, []
        t = float(t_s)
        out = [statustext_record(t, text, sev, "firmware") for text, sev in texts]
        c = self._ap.commander
        armed = bool(c.armed)
        if armed != self._armed:
            self._armed = armed
            out.append({"t_s": t, "event": "armed" if armed else "disarmed"})
        mode = int(c.custom_mode)
        if mode != self._mode:
            out.append({"t_s": t, "event": "mode", "custom_mode": mode, "mode": px4_mode_name(mode),
                        "previous": px4_mode_name(self._mode)})
            self._mode = mode
        landed = int(c.landed_state())
        if landed != self._landed:
            self._landed = landed
            out.append({"t_s": t, "event": "landed_state", "landed_state": landed,
                        "name": LANDED_STATE_NAME.get(landed, str(landed))})
        active = self._ap.failsafe.active
        if active != self._failsafe:
            for cond in sorted(set(active) | set(self._failsafe)):
                if (cond in active) != (cond in self._failsafe):
                    out.append({"t_s": t, "event": "failsafe", "condition": cond, "active": cond in active,
                                "reason": active.get(cond, self._failsafe.get(cond, ""))})
            self._failsafe = dict(active)
        out += [{"t_s": t, "event": "mission_item_reached", "seq": int(s)} for s in reached]
        return out

    def _drain(self) -> None:
        """Take the autopilot's new events and reached items, for the server and for the records."""
        texts = self._ap.pop_events()
        reached = self._ap.mission_reached()
        self._texts += texts
        self._new_texts += texts
        self._reached += reached
        self._new_reached += reached
        if len(self._texts) > SERVER_BACKLOG or len(self._reached) > SERVER_BACKLOG:  # no server reading them
            del self._texts[:-SERVER_BACKLOG], self._reached[:-SERVER_BACKLOG]
