"""``floorhop <command>``: a thin dispatcher. Each command lives in the package that owns it as a
module with ``add_arguments(parser)`` and ``run(args) -> int``; it is imported only when chosen."""

from __future__ import annotations

import argparse
import importlib
import logging
import sys

from floorhop.errors import FloorhopError

# command -> (module, one-line help). A module listed here exists and is built.
COMMANDS: dict[str, tuple[str, str]] = {
    "sim": ("autopilot_sim.app", "run the simulated building, airframe, sensors and autopilot"),
    "companion": ("companion.app", "run the companion computer: laser odometry, altitude, EKF 1, MAVLink and Zenoh links"),
    "draw": ("autopilot_sim.world.draw_cli", "draw a building as one PNG per floor"),
    "fly": ("mission.fly", "fly a scenario end to end (sim + companion + MAVSDK) and write a report"),
    "goto": ("companion.planning.goto_cli", "send the companion a go-to goal (it plans through its map and streams offboard setpoints)"),
    "mission": ("mission.cli", "upload, download, start, clear a mission or show its status through MAVSDK"),
    "replay": ("companion.replay", "run the SLAM pipeline offline on a recorded log (CARMEN, ROS 1/2 bags)"),
    "vocabulary": ("tools.vocabulary_build", "build the visual vocabulary for loop closure from rendered images"),
}


def _top_help() -> str:
    width = max(len(c) for c in COMMANDS)
    rows = "\n".join(f"  {c:<{width}}  {h}" for c, (_, h) in COMMANDS.items())
    return f"usage: floorhop <command> [options]\n\ncommands:\n{rows}\n\n'floorhop <command> --help' documents each command's flags."


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_top_help())
        return 0
    if argv[0] in ("-V", "--version"):
        from floorhop import __version__

        print(f"floorhop {__version__}")
        return 0
    cmd = argv[0]
    if cmd not in COMMANDS:
        print(f"floorhop: unknown command {cmd!r}\n\n{_top_help()}", file=sys.stderr)
        return 2
    module = importlib.import_module(COMMANDS[cmd][0])
    parser = argparse.ArgumentParser(prog=f"floorhop {cmd}", description=COMMANDS[cmd][1])
    parser.add_argument("-v", "--verbose", action="count", default=0, help="more log output (-vv for debug)")
    module.add_arguments(parser)
    args = parser.parse_args(argv[1:])
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(name)s %(levelname)s: %(message)s")
    try:
        return int(module.run(args) or 0)
    except FloorhopError as e:
        print(f"floorhop {cmd}: error: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
