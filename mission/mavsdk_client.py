"""A small synchronous facade over MAVSDK 4.x for the ground side (adapter).

What a ground tool or a scenario runner needs, in the order a real flight needs it (as
MAVSDK-Python's ``offboard_position_ned.py``): connect with a timeout, wait for health / home /
local position, upload / download / clear a mission (MissionRaw, from a :class:`MissionPlan`),
start it, arm, take off, land, hold, fly offboard position targets (first setpoint, start, stream),
read mission progress, get/set parameters and take telemetry snapshots.

Every MAVSDK result is checked: a failure becomes :class:`floorhop.errors.LinkError` whose message
names the call, MAVSDK's result code and, when the autopilot explained itself in a STATUSTEXT
since the call began, that reason (``arm failed: COMMAND_DENIED (autopilot: Arming denied: ...)``).
MAVSDK's own log lines go to Python logging (logger ``mavsdk``) instead of stdout.

Frames and units: positions NED metres from the autopilot's local origin, yaw in degrees (0 north,
90 east) as MAVSDK uses them; mission items are converted with ``mission.plan`` (global x/y degE7,
local x/y metres * 1e4 on the wire, as MISSION_ITEM_INT).
"""

from __future__ import annotations

import json
import logging
import math
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from floorhop.errors import ConfigError, LinkError
from mission.plan import (FRAME_GLOBAL, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT,
                          FRAME_LOCAL_NED, MissionPlan, PlanError, PlanItem, check_plan, to_mission_int_fields)

log = logging.getLogger(__name__)
mavsdk_log = logging.getLogger("mavsdk")

DEFAULT_URL = "udpin://0.0.0.0:14540"
MISSION_STATE_COMPLETE = 5
MAV_MODE_FLAG_SAFETY_ARMED = 128
_MISSION_STATES = {0: "UNKNOWN", 1: "NO_MISSION", 2: "NOT_STARTED", 3: "ACTIVE", 4: "PAUSED", 5: "COMPLETE"}
_STATUSTEXT_KEEP = 50

_log_lock = threading.Lock()
_log_installed = False


def route_mavsdk_logging() -> None:
    """Send MAVSDK's log lines to the Python logger ``mavsdk`` (once per process; idempotent).

    MAVSDK prints to stdout unless a subscribed callback returns True, so the callback always
    returns True and never raises (an exception in it would print and fall back to stdout)."""
    global _log_installed
    with _log_lock:
        if _log_installed:
            return
        from mavsdk import LogLevel, log_subscribe

        levels = {LogLevel.DEBUG: logging.DEBUG, LogLevel.INFO: logging.INFO, LogLevel.WARN: logging.WARNING,
                  LogLevel.ERROR: logging.ERROR}

        def on_log(level, message, file, line) -> bool:
            try:
                mavsdk_log.log(levels.get(level, logging.INFO), "%s", message)
            except Exception:  # noqa: BLE001 - never let a log line reach stdout
                pass
            return True

        log_subscribe(on_log)
        _log_installed = True


@dataclass(frozen=True)
class Snapshot:
    """One look at the vehicle (MAVSDK's latest values; NaN where nothing arrived yet).

    ``position_ned_m``/``velocity_ned_m_s``: LOCAL_POSITION_NED (m, m/s); ``relative_altitude_m``:
    above home; ``mission_current``/``mission_total``: MISSION_CURRENT (current is -1 before any
    progress, equal to total when the mission is complete)."""

    mode: str
    armed: bool
    landed_state: str
    in_air: bool
    position_ned_m: np.ndarray
    velocity_ned_m_s: np.ndarray
    yaw_deg: float
    latitude_deg: float
    longitude_deg: float
    relative_altitude_m: float
    home_valid: bool
    local_position_ok: bool
    armable: bool
    battery_remaining_pct: float
    mission_current: int
    mission_total: int
    mission_state: str = "UNKNOWN"
    status_texts: list[str] = field(default_factory=list)

    def as_dict(self) -> dict:
        d = dict(vars(self))
        d["position_ned_m"] = [float(v) for v in self.position_ned_m]
        d["velocity_ned_m_s"] = [float(v) for v in self.velocity_ned_m_s]
        return d


def plan_to_raw_items(plan: MissionPlan) -> list:
    """MAVSDK MissionRaw items (MISSION_ITEM_INT fields) of a plan; item 0 is current."""
    from mavsdk.plugins.mission_raw import MissionItem

    out = []
    for seq, it in enumerate(plan.items):
        f = to_mission_int_fields(it)
        out.append(MissionItem(seq=seq, current=1 if seq == 0 else 0, mission_type=0, **f))
    return out


# MISSION_ITEM_INT frames back to the frames a .plan file uses (QGroundControl writes 0/3)
_FROM_INT_FRAME = {FRAME_GLOBAL_INT: FRAME_GLOBAL, FRAME_GLOBAL_RELATIVE_ALT_INT: FRAME_GLOBAL_RELATIVE_ALT}


def raw_items_to_plan(items) -> MissionPlan:
    """The inverse of :func:`plan_to_raw_items` (global x/y degE7 -> deg, local metres*1e4 -> m)."""
    plan = MissionPlan()
    for it in items:
        frame = int(it.frame)
        if frame in (FRAME_GLOBAL, FRAME_GLOBAL_INT, FRAME_GLOBAL_RELATIVE_ALT, FRAME_GLOBAL_RELATIVE_ALT_INT):
            x, y = it.x * 1e-7, it.y * 1e-7
        elif frame == FRAME_LOCAL_NED:
            x, y = it.x * 1e-4, it.y * 1e-4
        else:
            x, y = float(it.x), float(it.y)
        params = [float(it.param1), float(it.param2), float(it.param3), float(it.param4), x, y, float(it.z)]
        plan.items.append(PlanItem(int(it.command), _FROM_INT_FRAME.get(frame, frame), params, bool(it.autocontinue)))
    return plan


class VehicleClient:
    """One MAVSDK connection to one autopilot. Use as a context manager, or ``connect()``/``close()``.

    ``timeout_s`` bounds every wait of this client (connection, health, reaching a target) unless
    a call passes its own. MAVSDK's blocking calls (commands, mission transfer) have their own
    retries and time out by themselves; mission transfers here use MAVSDK's asynchronous calls
    so they also stop at ``timeout_s`` (and are cancelled)."""

    def __init__(self, url: str = DEFAULT_URL, timeout_s: float = 30.0):
        if not url or "://" not in url:
            raise LinkError(f"connection URL {url!r} is not valid (e.g. udpin://0.0.0.0:14540)")
        self.url = url
        self.timeout_s = float(timeout_s)
        self._mavsdk = None
        self.system = None
        self._texts: list[str] = []
        self._texts_lock = threading.Lock()
        self._text_count = 0
        self._mission_current: tuple[int, int, int] | None = None  # seq, total, MISSION_STATE
        self._armed_bit: bool | None = None
        self._sim_t_s = math.nan  # the autopilot's clock (time_boot_ms) of its latest stream message
        self._timeline: list[dict] = []  # STATUSTEXT and MISSION_ITEM_REACHED stamped with that clock
        self._reached: list[int] = []
        self._t0_wall = time.monotonic()

    # --- connection -----------------------------------------------------------------------
    def connect(self, timeout_s: float | None = None) -> "VehicleClient":
        """Open the connection and wait for an autopilot (compid 1) and its AUTOPILOT_VERSION."""
        from mavsdk import ComponentType, Configuration, Mavsdk

        route_mavsdk_logging()
        t = self._t(timeout_s)
        t_end = time.monotonic() + t
        self._mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.GROUND_STATION))
        try:
            self._open(t, t_end)
        except BaseException:
            self.close()  # __exit__ does not run when __enter__ fails
            raise
        log.debug("connected to an autopilot on %s", self.url)
        return self

    def _open(self, t: float, t_end: float) -> None:
        from mavsdk import ConnectionResult

        res = self._mavsdk.add_any_connection(self.url)
        if res != ConnectionResult.SUCCESS:
            raise LinkError(f"cannot open {self.url}: {ConnectionResult(res).name}")
        system = self._mavsdk.first_autopilot(t)
        if system is None:
            raise LinkError(f"no autopilot heard on {self.url} within {t:g} s (is the simulator running, "
                            f"with its API link sending to this port?)")
        self.system = system
        from mavsdk.plugins.action import Action
        from mavsdk.plugins.info import Info
        from mavsdk.plugins.mission_raw import MissionRaw
        from mavsdk.plugins.offboard import Offboard
        from mavsdk.plugins.param import Param
        from mavsdk.plugins.telemetry import Telemetry

        self.telemetry, self.action, self.mission = Telemetry(system), Action(system), MissionRaw(system)
        self.offboard, self.param, self.info = Offboard(system), Param(system), Info(system)
        self.telemetry.subscribe_status_text(self._on_status_text)
        # MAVSDK's MissionRaw progress learns the item count only from a transfer: read
        # MISSION_CURRENT (seq, total, mission_state) itself
        from mavsdk.plugins.mavlink_direct import MavlinkDirect

        self.direct = MavlinkDirect(system)
        self.direct.subscribe_message("MISSION_CURRENT", self._on_mission_current)
        # MAVSDK's armed() lags the first HEARTBEAT by a second or more: read the armed bit too
        self.direct.subscribe_message("HEARTBEAT", self._on_heartbeat)
        # the autopilot's clock (simulated time in SITL) from its fastest stream, to stamp events:
        # STATUSTEXT and MISSION_ITEM_REACHED carry no time of their own
        for name in ("ATTITUDE_QUATERNION", "LOCAL_POSITION_NED"):
            self.direct.subscribe_message(name, self._on_timed)
        self.direct.subscribe_message("STATUSTEXT", self._on_statustext_direct)
        self.direct.subscribe_message("MISSION_ITEM_REACHED", self._on_item_reached)
        # MAVSDK refuses mission transfers until AUTOPILOT_VERSION told it MISSION_INT is supported
        self.wait_until("AUTOPILOT_VERSION", self._version_known, max(0.1, t_end - time.monotonic()))

    def close(self) -> None:
        if self._mavsdk is not None:
            self._mavsdk.destroy()
        self._mavsdk = None
        self.system = None

    def __enter__(self) -> "VehicleClient":
        return self.connect() if self.system is None else self

    def __exit__(self, *exc) -> None:
        self.close()

    def _t(self, timeout_s: float | None) -> float:
        return self.timeout_s if timeout_s is None else float(timeout_s)

    def _require(self) -> None:
        if self.system is None:
            raise LinkError("not connected (call connect() first)")

    def _version_known(self) -> bool:
        try:
            self.info.get_version()
            return True
        except Exception:  # noqa: BLE001 - InfoError until AUTOPILOT_VERSION arrived
            return False

    def _on_status_text(self, st, _user_data) -> None:
        with self._texts_lock:
            self._texts.append(st.text)
            self._text_count += 1
            del self._texts[:-_STATUSTEXT_KEEP]

    def _on_mission_current(self, msg, _user_data) -> None:
        try:
            f = json.loads(msg.fields_json)
            if msg.component_id in (0, 1):
                self._mission_current = (int(f["seq"]), int(f.get("total", -1)), int(f.get("mission_state", 0)))
        except (ValueError, KeyError, TypeError):
            pass  # a malformed message changes nothing

    def _on_heartbeat(self, msg, _user_data) -> None:
        try:
            if msg.component_id == 1:
                self._armed_bit = bool(int(json.loads(msg.fields_json)["base_mode"]) & MAV_MODE_FLAG_SAFETY_ARMED)
        except (ValueError, KeyError, TypeError):
            pass

    def _on_timed(self, msg, _user_data) -> None:
        try:
            if msg.component_id in (0, 1):
                t = int(json.loads(msg.fields_json)["time_boot_ms"]) * 1e-3
                if not t < self._sim_t_s:  # two streams: keep the newest
                    self._sim_t_s = t
        except (ValueError, KeyError, TypeError):
            pass

    def _stamp(self, kind: str, **fields) -> None:
        with self._texts_lock:
            self._timeline.append({"t_sim_s": None if math.isnan(self._sim_t_s) else round(self._sim_t_s, 3),
                                   "t_wall_s": round(time.monotonic() - self._t0_wall, 3), "kind": kind, **fields})

    def _on_statustext_direct(self, msg, _user_data) -> None:
        try:
            f = json.loads(msg.fields_json)
            text = f.get("text", "")
            if isinstance(text, list):  # a char array as numbers
                text = bytes(int(c) for c in text).decode("ascii", "replace")
            text = str(text).rstrip("\x00")
            if int(f.get("chunk_seq", 0) or 0) == 0 or not self._timeline:
                self._stamp("statustext", text=text, severity=int(f.get("severity", 6)))
            elif self._timeline[-1].get("kind") == "statustext":  # a continuation chunk
                self._timeline[-1]["text"] += text
        except (ValueError, KeyError, TypeError):
            pass

    def _on_item_reached(self, msg, _user_data) -> None:
        try:
            seq = int(json.loads(msg.fields_json)["seq"])
        except (ValueError, KeyError, TypeError):
            return
        self._reached.append(seq)
        self._stamp("item_reached", seq=seq)

    def sim_time_s(self) -> float:
        """The autopilot's clock (s since boot; simulated seconds in SITL) of its latest ATTITUDE_QUATERNION
        or LOCAL_POSITION_NED, NaN before one arrived."""
        return self._sim_t_s

    def timeline(self) -> list[dict]:
        """Every STATUSTEXT and MISSION_ITEM_REACHED since connecting, oldest first: ``{"t_sim_s", "t_wall_s",
        "kind": "statustext"|"item_reached", "text", "severity" | "seq"}``. ``t_sim_s`` is the autopilot's
        clock of the newest stream message before it (SITL: simulated time, up to one ATTITUDE_QUATERNION
        period, 20 ms, early); ``t_wall_s`` wall seconds since the client was made."""
        with self._texts_lock:
            return [dict(e) for e in self._timeline]

    def items_reached(self) -> list[int]:
        """Mission item sequence numbers reported reached (MISSION_ITEM_REACHED), in order."""
        return list(self._reached)

    def armed(self) -> bool:
        """Armed, from the autopilot's latest HEARTBEAT (MAVSDK's value until one arrived)."""
        self._require()
        return self._armed_bit if self._armed_bit is not None else bool(self.telemetry.armed())

    def status_texts(self) -> list[str]:
        """The autopilot's recent STATUSTEXT lines (oldest first)."""
        with self._texts_lock:
            return list(self._texts)

    # --- checked calls and waits ----------------------------------------------------------
    def _call(self, what: str, fn: Callable, *args):
        """Run a MAVSDK call; a failure result becomes LinkError with the autopilot's reason."""
        from mavsdk import MavsdkError

        self._require()
        with self._texts_lock:
            n0 = self._text_count
        try:
            return fn(*args)
        except MavsdkError as e:
            result = getattr(e, "result", None)
            name = getattr(result, "name", None) or str(e)
            time.sleep(0.05)  # the STATUSTEXT with the reason follows the refusal closely
            with self._texts_lock:
                new = self._texts[-(self._text_count - n0):] if self._text_count > n0 else []
            reason = f" (autopilot: {'; '.join(new)})" if new else ""
            raise LinkError(f"{what} failed: {name}{reason}") from None

    def wait_until(self, what: str, predicate: Callable[[], object], timeout_s: float | None = None,
                   period_s: float = 0.05):
        """Poll ``predicate`` until it returns something other than None/False (returned);
        LinkError on timeout."""
        t = self._t(timeout_s)
        t_end = time.monotonic() + t
        while True:
            v = predicate()
            if v is not None and not (isinstance(v, (bool, np.bool_)) and not v):
                return v
            if time.monotonic() >= t_end:
                raise LinkError(f"timed out after {t:g} s waiting for {what}")
            time.sleep(period_s)

    def wait_health(self, timeout_s: float | None = None, local_position: bool = True, home: bool = True,
                    armable: bool = False) -> None:
        """Wait until the autopilot reports the chosen health bits (HEARTBEAT/SYS_STATUS/HOME)."""
        self._require()

        def ok():
            h = self.telemetry.health()
            return ((h.is_local_position_ok or not local_position) and (h.is_home_position_ok or not home)
                    and (h.is_armable or not armable))

        self.wait_until("vehicle health (" + ", ".join(n for n, w in (("local position", local_position), ("home", home),
                                                                       ("armable", armable)) if w) + ")", ok, timeout_s)

    def wait_telemetry(self, timeout_s: float | None = None) -> "Snapshot":
        """Wait until heartbeat (mode, armed), attitude and local position have all arrived; returns a
        snapshot."""
        self._require()

        def ready():
            s = self.snapshot()
            ok = (s.mode != "UNKNOWN" and self._armed_bit is not None and math.isfinite(s.yaw_deg)
                  and bool(np.all(np.isfinite(s.position_ned_m))))
            return s if ok else None

        return self.wait_until("telemetry (mode, attitude, local position)", ready, timeout_s)

    def wait_home(self, timeout_s: float | None = None):
        """Wait for HOME_POSITION; returns MAVSDK's Position of home."""
        self._require()
        return self.wait_until("home position", lambda: _finite_or_none(self.telemetry.home()), timeout_s)

    def wait_local_position(self, timeout_s: float | None = None) -> np.ndarray:
        """Wait for a finite LOCAL_POSITION_NED; returns it (NED, m)."""
        self._require()
        return self.wait_until("local position", lambda: _finite_vec(self.position_ned()), timeout_s)

    # --- mission --------------------------------------------------------------------------
    def upload_mission(self, plan: MissionPlan, timeout_s: float | None = None) -> int:
        """Upload a plan (MissionRaw); returns the number of items. A plan that ``check_plan``
        refuses raises ConfigError before anything is sent."""
        try:
            check_plan(plan, "mission upload")
        except PlanError as e:
            raise ConfigError(str(e)) from None
        items = plan_to_raw_items(plan)
        self._transfer("mission upload", lambda cb: self.mission.upload_mission_async(items, cb),
                       self.mission.cancel_mission_upload, timeout_s)
        log.info("uploaded %d mission items", len(items))
        return len(items)

    def download_mission(self, timeout_s: float | None = None) -> MissionPlan:
        """Download the stored mission as a plan (home from HOME_POSITION when known)."""
        items = self._transfer("mission download", lambda cb: self.mission.download_mission_async(cb),
                               self.mission.cancel_mission_download, timeout_s)
        plan = raw_items_to_plan(items or [])
        home = _finite_or_none(self.telemetry.home())
        if home is not None:
            plan.home_lat_deg, plan.home_lon_deg, plan.home_alt_m = home.latitude_deg, home.longitude_deg, home.absolute_altitude_m
        return plan

    def _transfer(self, what: str, start: Callable, cancel: Callable, timeout_s: float | None):
        from mavsdk.plugins.mission_raw import MissionRawResult

        self._require()
        done = threading.Event()
        box: dict = {}

        def cb(result, *rest):  # upload: (result, user_data); download: (result, items, user_data)
            box["result"] = result
            box["items"] = rest[0] if len(rest) == 2 else None
            done.set()

        start(cb)
        t = self._t(timeout_s)
        if not done.wait(t):
            try:
                cancel()
            except Exception:  # noqa: BLE001 - best effort; the timeout is what we report
                pass
            raise LinkError(f"{what} timed out after {t:g} s")
        result = box["result"]
        if result != MissionRawResult.SUCCESS:
            hint = " (the autopilot did not advertise MISSION_INT)" if result == MissionRawResult.INT_MESSAGES_NOT_SUPPORTED else ""
            texts = self.status_texts()[-1:]
            reason = f" (autopilot: {texts[0]})" if texts and result in (MissionRawResult.ERROR, MissionRawResult.DENIED) else ""
            raise LinkError(f"{what} failed: {MissionRawResult(result).name}{hint}{reason}")
        return box["items"]

    def clear_mission(self) -> None:
        self._call("mission clear", self.mission.clear_mission)

    def start_mission(self) -> None:
        """Switch to AUTO.MISSION (MAVSDK sends DO_SET_MODE; PX4 starts flying once armed)."""
        self._call("mission start", self.mission.start_mission)

    def pause_mission(self) -> None:
        self._call("mission pause", self.mission.pause_mission)

    def set_current_mission_item(self, index: int) -> None:
        self._call("set current mission item", self.mission.set_current_mission_item, int(index))

    def mission_progress(self, wait_s: float = 0.0) -> tuple[int, int]:
        """(current, total) from the autopilot's MISSION_CURRENT (current equals total once the
        mission is complete; total 0: no mission). Waits up to ``wait_s`` for a first
        MISSION_CURRENT (streamed at 1 Hz); without one, MAVSDK's own progress (total known only
        after a transfer in this connection)."""
        self._require()
        if self._mission_current is None and wait_s > 0:
            try:
                self.wait_until("MISSION_CURRENT", lambda: self._mission_current is not None, wait_s)
            except LinkError:
                pass
        mc = self._mission_current
        if mc is not None and mc[1] >= 0:
            seq, total, state = mc
            return (total if state == MISSION_STATE_COMPLETE and total > 0 else seq), total
        p = self.mission.mission_progress()
        return int(p.current), int(p.total)

    def mission_state(self) -> str:
        """MISSION_STATE of the last MISSION_CURRENT (NO_MISSION, NOT_STARTED, ACTIVE, PAUSED,
        COMPLETE), or UNKNOWN."""
        mc = self._mission_current
        return _MISSION_STATES.get(mc[2], "UNKNOWN") if mc is not None else "UNKNOWN"

    def mission_finished(self) -> bool:
        return bool(self._call("mission finished?", self.mission.is_mission_finished))

    # --- actions --------------------------------------------------------------------------
    def arm(self) -> None:
        self._call("arm", self.action.arm)

    def disarm(self, force: bool = False) -> None:
        self._call("disarm (forced)" if force else "disarm", self.action.kill if force else self.action.disarm)

    def set_takeoff_altitude(self, altitude_m: float) -> None:
        self._call("set takeoff altitude", self.action.set_takeoff_altitude, float(altitude_m))

    def takeoff(self, altitude_m: float | None = None) -> None:
        """AUTO.TAKEOFF to ``altitude_m`` above home (MIS_TAKEOFF_ALT when None)."""
        if altitude_m is not None:
            self.set_takeoff_altitude(altitude_m)
        self._call("takeoff", self.action.takeoff)

    def land(self) -> None:
        self._call("land", self.action.land)

    def hold(self) -> None:
        self._call("hold", self.action.hold)

    def return_to_launch(self) -> None:
        self._call("return to launch", self.action.return_to_launch)

    def wait_landed(self, timeout_s: float | None = None) -> None:
        from mavsdk.plugins.telemetry import LandedState

        self._require()
        self.wait_until("landing", lambda: self.telemetry.landed_state() == LandedState.ON_GROUND, timeout_s)

    def wait_disarmed(self, timeout_s: float | None = None) -> None:
        self._require()
        self.wait_until("disarm", lambda: not self.armed(), timeout_s)

    # --- offboard -------------------------------------------------------------------------
    def set_position_target(self, north_m: float, east_m: float, down_m: float, yaw_deg: float) -> None:
        """The offboard position setpoint (MAVSDK resends it at 20 Hz until changed)."""
        from mavsdk.plugins.offboard import PositionNedYaw

        vals = (north_m, east_m, down_m, yaw_deg)
        if not all(math.isfinite(float(v)) for v in vals):
            raise LinkError(f"offboard setpoint must be finite, got {vals}")
        self._call("offboard setpoint", self.offboard.set_position_ned, PositionNedYaw(*map(float, vals)))

    def start_offboard(self, north_m: float, east_m: float, down_m: float, yaw_deg: float) -> None:
        """Send a first setpoint, then switch to OFFBOARD (PX4 needs the stream before the switch)."""
        self.set_position_target(north_m, east_m, down_m, yaw_deg)
        self._call("offboard start", self.offboard.start)

    def stop_offboard(self) -> None:
        """Leave OFFBOARD (PX4 then holds)."""
        self._call("offboard stop", self.offboard.stop)

    def offboard_active(self) -> bool:
        self._require()
        return bool(self.offboard.is_active())

    def goto_ned(self, target_ned_m, yaw_deg: float, tolerance_m: float = 0.15, timeout_s: float | None = None,
                 settle_s: float = 0.0) -> np.ndarray:
        """Fly offboard to a NED target (starting offboard when needed) and return the position once
        within ``tolerance_m`` for ``settle_s`` (wall seconds); LinkError if it takes longer than
        ``timeout_s``."""
        n, e, d = (float(v) for v in np.asarray(target_ned_m, float).reshape(3))
        if self.offboard_active():
            self.set_position_target(n, e, d, yaw_deg)
        else:
            self.start_offboard(n, e, d, yaw_deg)
        target = np.array([n, e, d])
        inside_since = [math.inf]  # wall time the vehicle entered the tolerance ball

        def there():
            p = self.position_ned()
            if not (np.all(np.isfinite(p)) and float(np.linalg.norm(p - target)) <= tolerance_m):
                inside_since[0] = math.inf
                return None
            now = time.monotonic()
            inside_since[0] = min(inside_since[0], now)
            return p if now - inside_since[0] >= settle_s else None

        return self.wait_until(f"offboard target ({n:.2f}, {e:.2f}, {d:.2f}) within {tolerance_m:g} m", there, timeout_s)

    def fly_leg_offboard(self, start_ned_m, end_ned_m, speed_m_s: float, yaw_deg: float, tolerance_m: float = 0.15,
                         timeout_s: float | None = None, lag_max_m: float = 1.0, rate_hz: float = 20.0) -> np.ndarray:
        """Fly a straight leg in OFFBOARD: a carrot moves from start to end at ``speed_m_s`` (with
        velocity feed-forward) and waits while the vehicle lags more than ``lag_max_m`` behind
        (the simulator may run slower than the wall clock); returns the position once within
        ``tolerance_m`` of the end. ``yaw_deg`` NaN faces along the leg."""
        from mavsdk.plugins.offboard import PositionNedYaw, VelocityNedYaw

        a, b = (np.asarray(v, float).reshape(3) for v in (start_ned_m, end_ned_m))
        d = b - a
        L = float(np.linalg.norm(d))
        u = d / L if L > 1e-9 else np.zeros(3)
        if not math.isfinite(yaw_deg):
            yaw_deg = math.degrees(math.atan2(u[1], u[0])) if np.hypot(u[0], u[1]) > 1e-6 else self.snapshot().yaw_deg
        yaw_deg = float(yaw_deg) if math.isfinite(yaw_deg) else 0.0
        if not self.offboard_active():
            p = self.position_ned()
            self.start_offboard(*(p if np.all(np.isfinite(p)) else a), yaw_deg)
        t_end = time.monotonic() + self._t(timeout_s)
        s, t_prev = 0.0, time.monotonic()
        while True:
            now = time.monotonic()
            p = self.position_ned()
            carrot = a + u * s
            if np.all(np.isfinite(p)) and np.linalg.norm(p - carrot) <= lag_max_m:
                s = min(L, s + speed_m_s * (now - t_prev))
            t_prev = now
            carrot = a + u * s
            v = u * speed_m_s if s < L else np.zeros(3)
            self._call("offboard setpoint", self.offboard.set_position_velocity_ned,
                       PositionNedYaw(*map(float, carrot), yaw_deg), VelocityNedYaw(*map(float, v), yaw_deg))
            if s >= L and np.all(np.isfinite(p)) and np.linalg.norm(p - b) <= tolerance_m:
                return p
            if now > t_end:
                raise LinkError(f"offboard leg to ({b[0]:.2f}, {b[1]:.2f}, {b[2]:.2f}) not finished within "
                                f"{self._t(timeout_s):g} s (vehicle at {np.round(p, 2).tolist()})")
            time.sleep(1.0 / rate_hz)

    def fly_route_offboard(self, route, speed_m_s: float = 0.5, tolerance_m: float = 0.15,
                           leg_timeout_s: float | None = None, on_reached: Callable[[int], None] | None = None) -> None:
        """Fly a :class:`mission.scenario.Route` in OFFBOARD: arm, climb from the current position to
        the take-off point, each waypoint in turn (holding ``hold_s`` wall seconds), then land (or
        RTL / hold, as the route ends). ``on_reached(i)`` is called as waypoint i is reached."""
        self.wait_health()
        self.arm()
        p0 = self.position_ned()
        here = p0 if np.all(np.isfinite(p0)) else route.start_ned_m
        self.fly_leg_offboard(here, route.takeoff.ned_m, min(speed_m_s, 0.7), route.takeoff.yaw_deg, tolerance_m, leg_timeout_s)
        prev = route.takeoff.ned_m
        speed = route.speed_m_s or speed_m_s
        for i, w in enumerate(route.waypoints):
            self.fly_leg_offboard(prev, w.ned_m, speed, w.yaw_deg, max(tolerance_m, min(w.acceptance_m, 0.5)), leg_timeout_s)
            if w.hold_s > 0:
                time.sleep(w.hold_s)
            if on_reached is not None:
                on_reached(i)
            prev = w.ned_m
        self.stop_offboard()  # stop MAVSDK's setpoint stream (PX4 holds)
        if route.end == "land":
            self.land()
            self.wait_landed(leg_timeout_s)
        elif route.end == "rtl":
            self.return_to_launch()

    # --- parameters -----------------------------------------------------------------------
    def get_param(self, name: str) -> float | int:
        """A parameter's value: tried as float, then as int (MAVSDK needs the right type)."""
        from mavsdk.plugins.param import ParamError, ParamResult

        self._require()
        try:
            return float(self.param.get_param_float(name))
        except ParamError as e:
            if e.result not in (ParamResult.WRONG_TYPE, ParamResult.TYPE_MISMATCH):
                raise LinkError(f"get parameter {name} failed: {e.result.name}") from None
        return int(self._call(f"get parameter {name}", self.param.get_param_int, name))

    def set_param(self, name: str, value: float | int) -> None:
        """Set an int parameter from an ``int`` value, a float parameter from a ``float``."""
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise LinkError(f"set parameter {name}: value must be a number, got {value!r}")
        if isinstance(value, int):
            self._call(f"set parameter {name}", self.param.set_param_int, name, int(value))
        else:
            self._call(f"set parameter {name}", self.param.set_param_float, name, float(value))

    # --- telemetry ------------------------------------------------------------------------
    def position_ned(self) -> np.ndarray:
        self._require()
        p = self.telemetry.position_velocity_ned().position
        return np.array([p.north_m, p.east_m, p.down_m], dtype=float)

    def snapshot(self) -> Snapshot:
        """The latest telemetry (never blocks for new data)."""
        self._require()
        t = self.telemetry
        pv = t.position_velocity_ned()
        pos, h, home = t.position(), t.health(), t.home()
        cur, total = self.mission_progress()
        return Snapshot(
            mode=t.flight_mode().name, armed=self.armed(), landed_state=t.landed_state().name, in_air=bool(t.in_air()),
            position_ned_m=np.array([pv.position.north_m, pv.position.east_m, pv.position.down_m], float),
            velocity_ned_m_s=np.array([pv.velocity.north_m_s, pv.velocity.east_m_s, pv.velocity.down_m_s], float),
            yaw_deg=float(t.attitude_euler().yaw_deg), latitude_deg=float(pos.latitude_deg),
            longitude_deg=float(pos.longitude_deg), relative_altitude_m=float(pos.relative_altitude_m),
            home_valid=_finite_or_none(home) is not None and bool(h.is_home_position_ok),
            local_position_ok=bool(h.is_local_position_ok), armable=bool(h.is_armable),
            battery_remaining_pct=float(t.battery().remaining_percent), mission_current=cur, mission_total=total,
            mission_state=self.mission_state(), status_texts=self.status_texts()[-5:])


def _finite_or_none(position):
    """MAVSDK Position if its latitude/longitude are known (not NaN), else None."""
    return position if math.isfinite(position.latitude_deg) and math.isfinite(position.longitude_deg) else None


def _finite_vec(v: np.ndarray):
    return v if np.all(np.isfinite(v)) else None
