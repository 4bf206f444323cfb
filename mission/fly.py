"""``floorhop fly SCENARIO``: the main job end to end, each piece in its own process as on the
vehicle: ``floorhop sim`` (lockstep) and ``floorhop companion`` are started, the scenario's
mission is uploaded through MAVSDK, the vehicle is armed and the mission started, the flight is
watched (mission progress, collisions, child processes), the vehicle lands, everything is
stopped cleanly, and a report is written in ``--out``: per-floor maps with the true and the
estimated trajectory, error plots, altitude and floor over time, CPU share per module, and
``metrics.json`` with a pass or fail for each expectation.

``--mocap`` flies on the simulator's motion capture without a companion (the paper's Vicon
baseline; a scenario's ``companion:`` overrides are then ignored, with a warning and a
``flight.json`` event). Otherwise the companion gets ``--set`` the start pose and the scenario's
``companion:`` overrides (:func:`companion_args`). ``--kill-companion-after-item K`` (mission
item K reached, as MISSION_ITEM_REACHED says) or ``--kill-companion-at S`` (S simulated seconds
after the mission started) SIGKILLs the companion to show the autopilot's failsafe: the run is
then judged by the failsafe expectations of :mod:`mission.scenario_failsafe` (vision loss
detected, hold, land as FH_VIS_LOSS_ACT / FH_VIS_HOLD_T say, landed and disarmed, no fly-away, no
collision, mission interrupted) instead of the mission's, and the report says what happened,
with simulated times.

``planner: companion`` in the scenario sets COM_OBS_AVOID = 1 through MAVSDK before the mission
starts (the autopilot then asks the companion for its path). Every report lists the autopilot's
STATUSTEXT lines with their simulated time (``flight.json`` has them all, with MISSION_ITEM_REACHED).
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import socket
import time
from pathlib import Path

from floorhop.errors import FloorhopError, LinkError

log = logging.getLogger(__name__)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="a shipped scenario name (see mission/scenarios/) or a scenario YAML path")
    p.add_argument("--out", help="report directory (default runs/<scenario>)")
    p.add_argument("--seed", type=int, default=1, help="seed of every random stream of the simulation (default 1)")
    p.add_argument("--speed", default="1", help="simulated seconds per wall second, or 'max' (default 1: MAVSDK is wall-clock based)")
    p.add_argument("--port-offset", type=int, default=None, help="offset of every MAVLink/Zenoh port (default: derived from the process id)")
    p.add_argument("--mocap", action="store_true", help="fly on motion capture, without the companion")
    p.add_argument("--no-camera", action="store_true", help="do not render the camera (faster; no visual loop closure, no visual velocity)")
    p.add_argument("--record-inputs", action="store_true",
                   help="the companion records its input stream into OUT/companion/inputs.bin (python -m tools.replay_inputs OUT)")
    p.add_argument("--record-images", action="store_true",
                   help="with --record-inputs: the camera frames too (about 55 MB per minute more), so that the replay has the visual velocity and visual loop closure")
    p.add_argument("--timeout", type=float, default=None, help="wall seconds before the flight is abandoned (default: from the scenario)")
    kill = p.add_mutually_exclusive_group()
    kill.add_argument("--kill-companion-at", type=float, default=None, metavar="S",
                      help="SIGKILL the companion S simulated seconds after the mission starts (a failsafe run)")
    kill.add_argument("--kill-companion-after-item", type=int, default=None, metavar="K",
                      help="SIGKILL the companion as soon as mission item K (0: take-off) is reached (a failsafe run)")


def _offset(args) -> int:
    if args.port_offset is not None:
        return args.port_offset
    return 10 * (os.getpid() % 500) + 100  # several flights on one machine do not collide


# the local ports a flight binds (port offset added): the simulator's GCS, API and onboard links,
# MAVSDK's listening port, and the Zenoh router of the simulator
FLIGHT_UDP_PORTS = {18570: "simulator GCS link", 14557: "simulator API link", 14580: "simulator onboard link",
                    14540: "MAVSDK (this ground station)"}
FLIGHT_TCP_PORTS = {7447: "Zenoh"}


def busy_ports(port_offset: int) -> list[str]:
    """The flight's local ports (``FLIGHT_UDP_PORTS``, ``FLIGHT_TCP_PORTS`` + the offset) that
    another process holds now, as "PORT (what)"."""
    out = []
    for kind, ports in ((socket.SOCK_DGRAM, FLIGHT_UDP_PORTS), (socket.SOCK_STREAM, FLIGHT_TCP_PORTS)):
        for base, what in ports.items():
            s = socket.socket(socket.AF_INET, kind)
            if kind == socket.SOCK_STREAM:  # a closed connection's TIME_WAIT does not hold the port
                s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            try:
                s.bind(("127.0.0.1", base + port_offset))
            except OSError:
                out.append(f"{base + port_offset} ({what}, {'udp' if kind == socket.SOCK_DGRAM else 'tcp'})")
            finally:
                s.close()
    return out


FAILSAFE_PARAMS = ("FH_VIS_LOSS_ACT", "FH_VIS_HOLD_T", "FH_CMP_LOSS_T", "FH_CMP_LOSS_ACT", "COM_DISARM_LAND", "EKF2_NOAID_TOUT")


def _failsafe_run(args) -> bool:
    return args.kill_companion_at is not None or args.kill_companion_after_item is not None


def companion_args(sc, port_offset: int, zenoh: str, out: Path, record_inputs: bool = False,
                   record_images: bool = False) -> list[str]:
    """``floorhop companion`` arguments: links on the flight's ports, lockstep, recordings in
    ``out/companion`` (with ``record_inputs``, its input stream in ``out/companion/inputs.bin``,
    with ``record_images`` the camera frames in it too), then ``--set`` the start pose and the
    scenario's ``companion:`` overrides."""
    a = ["companion", "--mavlink", f"udpout:127.0.0.1:{14580 + port_offset}", "--zenoh", zenoh, "--lockstep",
         "--out", str(out / "companion")]
    if record_inputs:
        a += ["--record-inputs", str(out / "companion" / "inputs.bin")]
        if record_images:
            a.append("--record-images")
    for ov in sc.companion_overrides():
        a += ["--set", ov]
    return a


def run(args) -> int:
    from mission.mavsdk_client import VehicleClient
    from mission.processes import Child, FlightSupervisor, SimWatch
    from mission.scenario_file import load_scenario_with_building

    if getattr(args, "record_images", False) and not getattr(args, "record_inputs", False):
        raise FloorhopError("--record-images needs --record-inputs")
    sc, building = load_scenario_with_building(args.scenario)
    if args.mocap and _failsafe_run(args):
        raise FloorhopError("--kill-companion-* needs the companion: not with --mocap")
    if args.mocap and sc.planner == "companion":
        raise FloorhopError(f"{sc.name}: planner: companion needs the companion: not with --mocap")
    if _failsafe_run(args) and sc.flight != "mission":
        raise FloorhopError("--kill-companion-* is for mission flights (flight: mission)")
    k = args.kill_companion_after_item
    if k is not None and sc.flight == "mission":
        last = len(sc.to_plan(building).items) - 1
        if not 0 <= k < last:
            raise FloorhopError(f"--kill-companion-after-item {k}: the mission has items 0..{last}; the companion must "
                                f"die before the last one")
    n = _offset(args)
    busy = busy_ports(n)
    if busy:
        raise LinkError(f"--port-offset {n}: in use by another process: {', '.join(busy)} "
                        f"(another simulator or flight?); choose another --port-offset")
    out = Path(args.out or f"runs/{sc.name}")
    out.mkdir(parents=True, exist_ok=True)
    zenoh = f"tcp/127.0.0.1:{7447 + n}"
    sim_args = ["sim", "--lockstep", "--speed", str(args.speed), "--seed", str(args.seed), "--port-offset", str(n),
                "--zenoh", zenoh, "--out", str(out / "sim"), "--quiet"]
    for ov in sc.sim_overrides():
        sim_args += ["--set", ov]
    if args.no_camera:
        sim_args += ["--set", "output.camera=false"]
    if args.mocap:
        sim_args.append("--mocap")
    timeout = args.timeout or (sc.expect.max_duration_s or 600.0) * 2.0 + 120.0
    children: list[Child] = []
    result: dict = {"scenario": sc.name, "events": [], "planner": sc.planner}
    if args.mocap and sc.companion:  # nothing to give them to: said in the log and in flight.json
        note = f"companion: {', '.join(sc.companion)} ignored with --mocap (there is no companion)"
        log.warning("%s: %s", sc.name, note)
        result["events"].append({"t_wall_s": 0.0, "event": note})
    t_start = time.monotonic()
    v = None
    try:
        sim = Child("sim", sim_args, out / "logs" / "sim.log")
        children.append(sim)
        companion = None
        if not args.mocap:
            # the operator tells the companion its known take-off spot, so the scenario's map-frame
            # waypoints mean the same place to the estimate as to the building
            companion = Child("companion", companion_args(sc, n, zenoh, out, getattr(args, "record_inputs", False),
                                                              getattr(args, "record_images", False)), out / "logs" / "companion.log")
            children.append(companion)
        try:
            client = VehicleClient(f"udpin://127.0.0.1:{14540 + n}", timeout_s=120.0).connect()
        except LinkError:
            for c in children:  # a process that died at start-up says why
                if not c.alive():
                    raise LinkError(f"the {c.name} exited ({c.proc.returncode}):\n{c.tail()}") from None
            raise
        with client as v:
            v.wait_health(timeout_s=180.0)
            _set_params(v, sc, result)
            if _failsafe_run(args):
                result["params"] = _read_params(v, FAILSAFE_PARAMS)
            if sc.flight == "offboard":
                _fly_offboard(v, sc, building, result, t_start)
                _collect(v, result)
                return _finish(args, sc, building, out, result, children, t_start)
            plan = sc.to_plan(building)
            v.upload_mission(plan)
            result["events"].append({"t_wall_s": time.monotonic() - t_start, "event": "mission uploaded", "items": len(plan.items)})
            result["mission_items"] = len(plan.items)
            v.arm()
            v.start_mission()
            t_mission = time.monotonic()
            t_mission_sim = v.sim_time_s()
            result["events"].append({"t_wall_s": t_mission - t_start, "t_sim_s": _num(t_mission_sim), "event": "mission started"})
            killed = False
            last_seen = (-1, -1)
            watch = FlightSupervisor(SimWatch(out / "sim"), building, result, t_start)
            while True:
                why = watch.abandon_reason(v.armed(), timeout, len(v.items_reached()))
                if why:
                    result["abandoned"] = why
                    result["events"].append({"t_wall_s": time.monotonic() - t_start, "event": f"flight abandoned: {why}"})
                    log.error("flight abandoned: %s", why)
                    break
                if not sim.alive():
                    raise LinkError(f"the simulator exited ({sim.proc.returncode}):\n{sim.tail()}")
                if companion is not None and not killed and not companion.alive():
                    raise LinkError(f"the companion exited ({companion.proc.returncode}):\n{companion.tail()}")
                trigger = "" if killed or companion is None else _kill_trigger(args, v, t_mission, t_mission_sim)
                if trigger:
                    t_sim = v.sim_time_s()
                    companion.kill_hard()
                    killed = True
                    result["kill"] = {"t_sim_s": _num(t_sim), "t_wall_s": time.monotonic() - t_start, "trigger": trigger}
                    result["events"].append({"t_wall_s": time.monotonic() - t_start, "t_sim_s": _num(t_sim),
                                             "event": f"companion killed (SIGKILL) {trigger}"})
                    log.info("companion killed at t=%.2f s (simulated), %s", t_sim, trigger)
                seq, total = v.mission_progress()
                if (seq, total) != last_seen:
                    last_seen = (seq, total)
                    result["events"].append({"t_wall_s": time.monotonic() - t_start, "t_sim_s": _num(v.sim_time_s()),
                                             "event": "mission progress", "current": seq, "total": total})
                    log.info("mission progress %d/%d", seq, total)
                if v.mission_finished() or killed:
                    if v.armed() is False:
                        break
                if not v.armed() and time.monotonic() - t_mission > 5.0:
                    break
                # poll fast while a kill is due, so it follows its trigger closely in simulated time
                time.sleep(0.02 if (_failsafe_run(args) and not killed) else 0.2)
            time.sleep(0.5)  # the STATUSTEXT of the disarm follows the HEARTBEAT that says it
            result["disarmed"] = not v.armed()
            result["progress"] = {"current": last_seen[0], "total": last_seen[1]}
            _collect(v, result)
    finally:
        if v is not None and "timeline" not in result:  # the flight failed: keep what the autopilot said
            _collect(v, result)
        _stop(children, result)
        if "wall_s" not in result:  # a failed flight still leaves what it saw
            result["wall_s"] = time.monotonic() - t_start
            (out / "flight.json").write_text(json.dumps(result, indent=2) + "\n")
    return _finish(args, sc, building, out, result, children, t_start)


def _num(x: float):
    return None if not math.isfinite(x) else round(float(x), 3)


def _kill_trigger(args, v, t_mission_wall: float, t_mission_sim: float) -> str:
    """Why the companion must be killed now ('' while it must not)."""
    k = args.kill_companion_after_item
    if k is not None:
        if any(seq >= k for seq in v.items_reached()):
            return f"after mission item {k} was reached"
        return ""
    s = args.kill_companion_at
    if s is None:
        return ""
    t = v.sim_time_s()
    elapsed = t - t_mission_sim if math.isfinite(t) and math.isfinite(t_mission_sim) else time.monotonic() - t_mission_wall
    return f"{s:g} s into the mission" if elapsed >= s else ""


def _set_params(v, sc, result: dict) -> None:
    """The scenario's autopilot parameters (``planner`` -> COM_OBS_AVOID), set and read back."""
    done = {}
    for name, value in sc.autopilot_params().items():
        if value == 0 and name == "COM_OBS_AVOID":
            continue  # the default: leave the autopilot's own value alone
        v.set_param(name, value)
        back = v.get_param(name)
        if back != value:
            raise LinkError(f"parameter {name}: set {value}, the autopilot reports {back}")
        done[name] = back
        log.info("parameter %s = %s", name, back)
    if done:
        result["params_set"] = done
        result["events"].append({"event": "parameters set", "params": done})


def _read_params(v, names) -> dict:
    out = {}
    for name in names:
        try:
            out[name] = v.get_param(name)
        except LinkError as e:
            log.warning("%s", e)
    return out


def _collect(v, result: dict) -> None:
    result["status_texts"] = v.status_texts()
    result["timeline"] = v.timeline()


def _stop(children, result: dict) -> None:
    for c in reversed(children):
        if c.proc.returncode is None:
            result.setdefault("exit_codes", {})[c.name] = c.stop()


def _fly_offboard(v, sc, building, result: dict, t_start: float) -> None:
    """Offboard flights (``flight: offboard``): take off, follow the route, land at its end."""
    route = sc.route(building)
    result["events"].append({"t_wall_s": time.monotonic() - t_start, "event": "offboard route started"})
    v.fly_route_offboard(route, speed_m_s=sc.mission.speed_m_s or 0.5)
    if route.end == "land":
        v.wait_disarmed(timeout_s=120.0)
    result["events"].append({"t_wall_s": time.monotonic() - t_start, "event": f"route flown, end: {route.end}"})


def _finish(args, sc, building, out: Path, result: dict, children, t_start: float) -> int:
    from mission.evaluation import evaluate
    from mission.report import load_recording, write_report
    from mission.scenario_failsafe import (FailsafeSetup, KillRecord, evaluate_failsafe, events_markdown,
                                           failsafe_markdown)

    _stop(children, result)
    result["wall_s"] = time.monotonic() - t_start
    (out / "flight.json").write_text(json.dumps(result, indent=2) + "\n")
    rec = load_recording(out / "sim", None if args.mocap else out / "companion")
    metrics = evaluate(sc, rec, building)
    timeline = result.get("timeline", [])
    sections = []
    if _failsafe_run(args):
        kill = result.get("kill") or {}
        setup = FailsafeSetup.from_params(result.get("params", {}), _sim_setting(out / "sim" / "sim_config.yaml", "ev_timeout_s"))
        metrics = evaluate_failsafe(sc, rec, building, metrics, KillRecord(kill.get("t_sim_s"), kill.get("trigger", "")),
                                    setup, timeline, result.get("mission_items", 0), bool(result.get("disarmed")))
        metrics.stats["run"] = "failsafe"
        sections.append(failsafe_markdown(metrics.stats))
    if result.get("abandoned"):
        metrics.stats["abandoned"] = result["abandoned"]
        sections.insert(0, f"## Flight abandoned\n\nThe flight was stopped before it ended: {result['abandoned']}.\n")
    ev = events_markdown(timeline)
    if ev:
        sections.append(ev)
    metrics.stats["wall_s"] = round(result["wall_s"], 1)
    write_report(out, sc, building, rec, metrics=metrics, sections=sections)
    print(f"report: {out / 'report.md'}")
    if result.get("abandoned"):
        print(f"  flight abandoned: {result['abandoned']}")
    for r in metrics.results:
        print(f"  {'PASS' if r.passed else 'FAIL'}  {r.name}: value {r.value}, limit {r.limit} {r.detail}")
    return 0 if metrics.passed else 1


def _sim_setting(path: Path, key: str):
    """The first ``key`` anywhere in the simulator's resolved configuration (None if absent)."""
    import yaml

    try:
        doc = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError):
        return None

    def find(d):
        if isinstance(d, dict):
            if key in d:
                return d[key]
            for x in d.values():
                r = find(x)
                if r is not None:
                    return r
        return None

    return find(doc)
