"""``floorhop goto N E [--floor K [--height H] | --up U]``: send the companion a go-to goal over
Zenoh (``floorhop/<vehicle>/companion/goto``, JSON: :mod:`companion.planning.goto`); the companion
plans a path through its map and streams SET_POSITION_TARGET_LOCAL_NED along it.

The vehicle flies it in OFFBOARD: switch the autopilot to OFFBOARD yourself while the companion
streams (QGroundControl's mode menu, or MAV_CMD_DO_SET_MODE from any ground station; not
MAVSDK's offboard plugin, which streams setpoints of its own), or run the companion with
``--set planning.goto.switch_to_offboard=true`` to let it ask for the switch. ``--cancel`` stops
the stream (the autopilot's offboard-loss failsafe then holds: leave OFFBOARD first).
``--wait S`` follows ``companion/status`` until the goal is reached (exit 0) or S seconds pass
(exit 1).
"""

from __future__ import annotations

import argparse
import json
import math
import time

from floorhop.errors import FloorhopError


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("north_m", type=float, nargs="?", help="goal north (m, the companion's map frame)")
    p.add_argument("east_m", type=float, nargs="?", help="goal east (m)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--floor", type=int, help="goal floor number (0: the take-off floor; by elevation)")
    g.add_argument("--up", type=float, metavar="U_M", help="goal height up from the take-off floor (m)")
    p.add_argument("--height", type=float, metavar="H_M", help="with --floor: height above that floor (m, default the companion's planning.goto.default_height_m)")
    p.add_argument("--yaw", type=float, metavar="DEG", help="heading at the goal (deg; default along the path)")
    p.add_argument("--id", default="", help="an id echoed in the companion's events")
    p.add_argument("--cancel", action="store_true", help="cancel the current goal (stops the setpoint stream)")
    p.add_argument("--vehicle", default="mav1", help="vehicle name in the keys (default mav1)")
    p.add_argument("--zenoh", default="tcp/127.0.0.1:7447", metavar="ENDPOINT", help="Zenoh endpoint to connect to (default tcp/127.0.0.1:7447)")
    p.add_argument("--wait", type=float, default=0.0, metavar="S", help="wait up to S wall seconds for the companion to report the goal reached")


def request_of(args) -> dict:
    """The JSON request for the parsed arguments (validated as the companion will)."""
    if args.cancel:
        return {"cancel": True}
    if args.north_m is None or args.east_m is None:
        raise FloorhopError("goto: give N and E (or --cancel)")
    for v in (args.north_m, args.east_m, args.up, args.height, args.yaw):
        if v is not None and not math.isfinite(v):
            raise FloorhopError("goto: coordinates must be finite numbers")
    req: dict = {"north_m": args.north_m, "east_m": args.east_m}
    if args.up is not None:
        if args.height is not None:
            raise FloorhopError("goto: --height goes with --floor, not with --up")
        req["up_m"] = args.up
    else:
        req["floor"] = 0 if args.floor is None else args.floor
        if args.height is not None:
            req["height_m"] = args.height
    if args.yaw is not None:
        req["yaw_deg"] = args.yaw
    if args.id:
        req["id"] = args.id
    return req


def run(args) -> int:
    from floorhop.bus import JSON_TYPE, BusConfig, open_bus

    req = request_of(args)
    with open_bus(BusConfig(connect=[args.zenoh], vehicle=args.vehicle)) as bus:
        status = bus.queue_subscriber("companion/status", maxsize=64) if args.wait > 0 else None
        pub = bus.publisher("companion/goto", JSON_TYPE, block=True)
        if not pub.wait_for_subscribers(5.0):
            raise FloorhopError(f"goto: no companion is listening on floorhop/{args.vehicle}/companion/goto via {args.zenoh}")
        pub.put(json.dumps(req).encode())
        print(f"goto: sent {json.dumps(req)}")
        if status is None:
            return 0
        t_end = time.monotonic() + args.wait
        last = None
        while time.monotonic() < t_end:
            s = status.get(timeout=0.5)
            if s is None:
                continue
            g = (json.loads(s.payload).get("planning") or {}).get("goto") or {}
            state = g.get("state")
            if state != last:
                print(f"goto: {state} (goal {g.get('goal_ned')}, offboard {g.get('in_offboard')})")
                last = state
            if state == "reached" or (args.cancel and state == "cancelled"):
                return 0
        print("goto: not reached in time")
        return 1
