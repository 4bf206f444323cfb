"""Expectations of a failsafe run (pure): the companion computer is killed in the middle of a mission
(``floorhop fly --kill-companion-after-item K`` / ``--kill-companion-at S``) and what must hold then
is not the mission's success but the autopilot's failsafe, as a PX4 user expects to read it:
"companion lost at t, vision loss detected 0.4 s later, HOLD, LAND 2 s later, landed at (x, y),
disarmed, no collision, mission not completed (3/9 items)".

The reference behaviour is the autopilot's (``autopilot_sim/firmware/failsafe.py``) with the
parameters it had at the start of the flight (:class:`FailsafeSetup`, read over MAVLink):

- the EKF stops fusing vision ``ev_timeout_s`` (0.4 s) after the last pose arrived: STATUSTEXT
  "Vision lost: holding|landing" and the FH_VIS_LOSS_ACT reaction (1: HOLD, then LAND after
  FH_VIS_HOLD_T; 2: LAND; 3: HOLD until vision returns);
- a landing mode (Land, or Descend: level descent once the dead-reckoned position times out after
  EKF2_NOAID_TOUT) follows no later than FH_VIS_HOLD_T after the hold (action 1);
- the vehicle lands (truth), disarms (COM_DISARM_LAND after landing), drifts at most
  ``MAX_DRIFT_M`` from where it was when the companion died, hits nothing, and reaches no
  further mission item after the vision loss.

Times are the autopilot's clock (simulated seconds): the kill is stamped with the autopilot time of
the newest stream message the ground station had (``VehicleClient.sim_time_s``), events with the
same clock (``VehicleClient.timeline``: up to 20 ms early). The expectations of the scenario that
presume a completed mission (items reached, return to start, path length, floors, errors, duration)
are not checked on such a run; ``no_collision`` always is.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from mission.evaluation import ExpectationResult, Metrics, Recording, airborne_mask, collision_events

TIMING_MARGIN_S = 0.3  # event stamps (20 ms), the vision delay and one control period, with room
MAX_DRIFT_M = 1.0  # horizontal distance from the kill position to anywhere flown until landed
LANDING_MODES = ("Mode: Land", "Mode: Descend")
VIS_LOSS_TEXT = {1: "hold, then land after FH_VIS_HOLD_T", 2: "land", 3: "hold until vision returns"}


@dataclass(frozen=True)
class FailsafeSetup:
    """The autopilot's failsafe parameters for the run (defaults: the firmware's)."""

    vis_loss_act: int = 1  # FH_VIS_LOSS_ACT
    vis_hold_s: float = 2.0  # FH_VIS_HOLD_T (s)
    ev_timeout_s: float = 0.4  # EKF vision timeout (s), sim_config firmware ekf ev_timeout_s
    cmp_loss_s: float = 2.0  # FH_CMP_LOSS_T (s)
    cmp_loss_act: int = 1  # FH_CMP_LOSS_ACT
    disarm_land_s: float = 2.0  # COM_DISARM_LAND (s)

    @classmethod
    def from_params(cls, params: dict, ev_timeout_s: float | None = None) -> "FailsafeSetup":
        d = cls()
        get = lambda k, default: params.get(k, default) if params.get(k) is not None else default  # noqa: E731
        return cls(int(get("FH_VIS_LOSS_ACT", d.vis_loss_act)), float(get("FH_VIS_HOLD_T", d.vis_hold_s)),
                   float(ev_timeout_s) if ev_timeout_s is not None else d.ev_timeout_s,
                   float(get("FH_CMP_LOSS_T", d.cmp_loss_s)), int(get("FH_CMP_LOSS_ACT", d.cmp_loss_act)),
                   float(get("COM_DISARM_LAND", d.disarm_land_s)))


@dataclass(frozen=True)
class KillRecord:
    """When and why the companion was killed: ``t_sim_s`` the autopilot's clock at the SIGKILL (None
    if it was never killed), ``trigger`` in words ("after mission item 3 was reached")."""

    t_sim_s: float | None
    trigger: str = ""


def _texts(timeline: list[dict], t0: float) -> list[tuple[float, str]]:
    return [(float(e["t_sim_s"]), str(e.get("text", ""))) for e in timeline
            if e.get("kind") == "statustext" and e.get("t_sim_s") is not None and float(e["t_sim_s"]) >= t0 - 0.05]


def _first(texts: list[tuple[float, str]], prefixes, after: float = -math.inf) -> tuple[float, str] | None:
    for t, s in texts:
        if t >= after and any(s.startswith(p) for p in ((prefixes,) if isinstance(prefixes, str) else prefixes)):
            return t, s
    return None


def failsafe_stats(rec: Recording, building, kill: KillRecord, setup: FailsafeSetup, timeline: list[dict],
                   items_total: int, disarmed: bool) -> dict:
    """The failsafe sequence in simulated seconds (JSON-ready; None where it did not happen)."""
    tk = kill.t_sim_s
    st: dict = {"companion_killed": tk is not None, "trigger": kill.trigger, "t_kill_s": tk,
                "setup": vars(setup) | {"vis_loss_act_text": VIS_LOSS_TEXT.get(setup.vis_loss_act, "?")}}
    if tk is None:
        return st
    texts = _texts(timeline, tk)
    st["autopilot_events"] = [{"t_s": t, "dt_s": round(t - tk, 3), "text": s} for t, s in texts]
    if rec.has_estimate:
        before = rec.est_t_s[rec.est_t_s <= tk + 0.5]
        st["t_last_pose_s"] = float(before[-1]) if len(before) else None
    vis = _first(texts, "Vision lost")
    st["t_vision_lost_s"] = vis[0] if vis else None
    hold = _first(texts, "Mode: Hold", tk - 0.05)
    st["t_hold_s"] = hold[0] if hold else None
    land = _first(texts, LANDING_MODES, hold[0] if hold else tk - 0.05)
    st["t_land_mode_s"], st["land_mode"] = (land[0], land[1].split(": ", 1)[1]) if land else (None, None)
    cmp_lost = _first(texts, "Companion computer lost")
    st["t_companion_heartbeat_lost_s"] = cmp_lost[0] if cmp_lost else None
    pos_lost = _first(texts, "Position estimate lost")
    st["t_position_lost_s"] = pos_lost[0] if pos_lost else None
    dis = _first(texts, ("Disarmed", "Failsafe: disarmed"))
    st["t_disarm_s"] = dis[0] if dis else None
    st["disarmed"] = bool(disarmed or dis)
    t, p = rec.t_s, rec.pos_ned_m
    air = airborne_mask(rec, building)
    k0 = int(min(np.searchsorted(t, tk), len(t) - 1))
    st["kill_ned_m"] = [round(float(v), 3) for v in p[k0]]
    after = np.flatnonzero(air[k0:])
    landed = not bool(air[-1])
    st["landed"] = landed
    if len(after):
        k1 = k0 + int(after[-1])
        st["t_landed_s"] = float(t[k1])
        st["landed_ned_m"] = [round(float(v), 3) for v in p[-1]]
        st["drift_max_m"] = float(np.hypot(*(p[k0:, :2] - p[k0, :2]).T).max())
        st["landing_offset_m"] = float(np.hypot(*(p[-1, :2] - p[k0, :2])))
    else:  # on the ground already
        st.update(t_landed_s=None, landed_ned_m=[round(float(v), 3) for v in p[-1]], drift_max_m=0.0, landing_offset_m=0.0)
    tv = st["t_vision_lost_s"]
    reached = [e for e in timeline if e.get("kind") == "item_reached" and e.get("t_sim_s") is not None]
    st["items_reached"] = sorted({int(e["seq"]) for e in reached})
    st["items_total"] = int(items_total)
    st["items_reached_after_vision_loss"] = sorted({int(e["seq"]) for e in reached if tv is not None and e["t_sim_s"] > tv + 0.05})
    st["collisions_after_kill"] = [e for e in collision_events(rec) if float(e.get("t_s", -1.0)) >= tk]
    return st


def evaluate_failsafe(scenario, rec: Recording, building, base: Metrics, kill: KillRecord, setup: FailsafeSetup,
                      timeline: list[dict], items_total: int, disarmed: bool) -> Metrics:
    """The failsafe expectations (see the module docstring) in place of the mission's; ``base`` is the
    ordinary evaluation, kept for its statistics and its ``no_collision``."""
    fs = failsafe_stats(rec, building, kill, setup, timeline, items_total, disarmed)
    res: list[ExpectationResult] = []
    tk = fs["t_kill_s"]
    res.append(ExpectationResult("companion_killed", tk is not None, None if tk is None else round(tk, 3), True,
                                 kill.trigger if tk is not None else "the companion was never killed (mission over first?)"))
    if tk is not None:
        tv = fs["t_vision_lost_s"]
        lim = setup.ev_timeout_s + TIMING_MARGIN_S
        if tv is None:
            res.append(ExpectationResult("vision_loss_detected", False, None, lim, "no 'Vision lost' STATUSTEXT after the kill"))
        else:
            d = tv - tk
            res.append(ExpectationResult("vision_loss_detected", -0.05 <= d <= lim, round(d, 3), lim,
                                         f"s after the kill (EKF vision timeout {setup.ev_timeout_s:g} s)"))
        if setup.vis_loss_act in (1, 3):
            th = fs["t_hold_s"]
            ok = th is not None and tv is not None and abs(th - tv) <= TIMING_MARGIN_S
            res.append(ExpectationResult("failsafe_hold", ok, None if th is None else round(th - tk, 3), "at the vision loss",
                                         "Hold" + (f" {th - tv:+.2f} s from the vision loss" if ok else " not entered at the vision loss")))
        tl = fs["t_land_mode_s"]
        ref = fs["t_hold_s"] if setup.vis_loss_act == 1 else tv
        if setup.vis_loss_act in (1, 2):
            lim_l = (setup.vis_hold_s if setup.vis_loss_act == 1 else 0.0) + TIMING_MARGIN_S
            ok = tl is not None and ref is not None and tl - ref <= lim_l
            why = (f"{fs['land_mode']} {tl - ref:.2f} s after the {'hold' if setup.vis_loss_act == 1 else 'vision loss'}"
                   + (" (position estimate timed out first: level descent)" if fs["land_mode"] == "Descend" else "")
                   if tl is not None and ref is not None else "no landing mode after the failsafe hold")
            res.append(ExpectationResult("failsafe_land", ok, None if tl is None else round(tl - tk, 3), round(lim_l, 3), why))
        landed = fs["landed"] and fs["disarmed"]
        where = fs.get("landed_ned_m")
        res.append(ExpectationResult("landed_and_disarmed", landed, None if not where else f"({where[0]:.2f}, {where[1]:.2f})", True,
                                     ("landed" if fs["landed"] else "still in the air") + ", "
                                     + ("disarmed" if fs["disarmed"] else "still armed")))
        res.append(ExpectationResult("max_failsafe_drift_m", fs["drift_max_m"] <= MAX_DRIFT_M, round(fs["drift_max_m"], 3),
                                     MAX_DRIFT_M, "horizontal, from the position at the kill until landed"))
        late = fs["items_reached_after_vision_loss"]
        n = len(fs["items_reached"])
        res.append(ExpectationResult("mission_interrupted", not late, f"{n} of {items_total} items reached", "no item after the vision loss",
                                     "mission not completed" + (f"; items {late} reached blind" if late else "")))
    coll = [r for r in base.results if r.name == "no_collision"]
    if coll:
        res.append(coll[0])
    else:
        ev = collision_events(rec)
        res.append(ExpectationResult("no_collision", not ev, len(ev), 0, "; ".join(f"t={e.get('t_s', math.nan):.2f} s "
                                                                                      f"{e.get('kind', '')}" for e in ev[:5])))
    stats = dict(base.stats)
    stats["failsafe"] = fs
    stats["not_checked"] = [r.name for r in base.results if r.name != "no_collision"]
    return Metrics(base.scenario, all(r.passed for r in res), res, stats)


def _t(v) -> str:
    return "-" if v is None else f"{v:.2f} s"


def failsafe_markdown(stats: dict) -> str:
    """The '## Failsafe' section of a failsafe run's report."""
    fs = stats.get("failsafe")
    if not fs:
        return ""
    if fs.get("t_kill_s") is None:
        return "## Failsafe run\n\nThe companion was never killed (the mission ended first).\n"
    tk = fs["t_kill_s"]
    s = fs["setup"]

    def rel(key: str) -> str:
        v = fs.get(key)
        return "did not happen" if v is None else f"t = {v:.2f} s (kill {v - tk:+.2f} s)"

    lines = ["## Failsafe run: companion killed", "",
             f"Failsafe parameters: FH_VIS_LOSS_ACT {s['vis_loss_act']} ({s['vis_loss_act_text']}), FH_VIS_HOLD_T "
             f"{s['vis_hold_s']:g} s, EKF vision timeout {s['ev_timeout_s']:g} s, FH_CMP_LOSS_T {s['cmp_loss_s']:g} s, "
             f"COM_DISARM_LAND {s['disarm_land_s']:g} s. Times are simulated seconds.", "",
             f"- companion killed (SIGKILL) at t = {tk:.2f} s, {fs['trigger']}, vehicle at "
             f"({fs['kill_ned_m'][0]:.2f}, {fs['kill_ned_m'][1]:.2f}, {fs['kill_ned_m'][2]:.2f}) m NED"]
    if fs.get("t_last_pose_s") is not None:
        lines.append(f"- last pose the companion sent: stamped t = {fs['t_last_pose_s']:.2f} s")
    lines += [f"- vision loss detected by the autopilot: {rel('t_vision_lost_s')}",
              f"- failsafe HOLD: {rel('t_hold_s')}",
              f"- position estimate lost (dead reckoning timed out): {rel('t_position_lost_s')}",
              f"- failsafe {(fs.get('land_mode') or 'LAND').upper()}: {rel('t_land_mode_s')}",
              f"- companion heartbeat lost: {rel('t_companion_heartbeat_lost_s')}"]
    ln = fs.get("landed_ned_m")
    lines.append(f"- landed: {rel('t_landed_s')} at ({ln[0]:.2f}, {ln[1]:.2f}) m, {fs['landing_offset_m']:.2f} m from the "
                 f"kill position (largest drift {fs['drift_max_m']:.2f} m)" if fs["landed"] and ln else "- landed: no")
    lines.append(f"- disarmed: {rel('t_disarm_s')}" if fs["disarmed"] else "- disarmed: no")
    nc = len(fs["collisions_after_kill"])
    lines.append("- no collision after the kill" if not nc else f"- **{nc} collision(s) after the kill**")
    lines.append(f"- mission not completed: {len(fs['items_reached'])} of {fs['items_total']} items reached "
                 f"(items {fs['items_reached']})")
    if stats.get("not_checked"):
        lines += ["", "Not checked on a failsafe run (they presume a completed mission): "
                  + ", ".join(stats["not_checked"]) + "."]
    return "\n".join(lines) + "\n"


def events_markdown(timeline: list[dict], limit: int = 60) -> str:
    """'## Autopilot events': the STATUSTEXT lines of the flight with their simulated time."""
    rows = [e for e in timeline if e.get("kind") == "statustext"]
    if not rows:
        return ""
    lines = ["## Autopilot events (STATUSTEXT)", ""]
    critical = [e for e in rows if int(e.get("severity", 6)) <= 3]  # MAV_SEVERITY_CRITICAL and worse: failsafes
    if critical:
        lines += ["Failsafes (severity critical): " + "; ".join(
            f"{e['text']} at t = {e['t_sim_s']:.2f} s" if e.get("t_sim_s") is not None else str(e["text"])
            for e in critical[:8]) + (f"; and {len(critical) - 8} more" if len(critical) > 8 else "") + ".", ""]
    lines += ["| t (s, simulated) | text |", "|---|---|"]
    for e in rows[:limit]:
        t = e.get("t_sim_s")
        lines.append(f"| {'-' if t is None else f'{t:.2f}'} | {str(e.get('text', '')).replace('|', '/')} |")
    if len(rows) > limit:
        lines.append(f"| ... | {len(rows) - limit} more in flight.json |")
    return "\n".join(lines) + "\n"
