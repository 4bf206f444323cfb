"""``floorhop fly`` end to end as a user runs it: separate simulator process, MAVSDK ground station,
mission upload and start, landing, clean shutdown, report with a pass/fail per expectation."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.sitl

SHORT_HOVER = """\
name: short_hover
description: take off, hold 5 s, land
building: lab
start: {north_m: 4.0, east_m: 3.0, floor: 0, yaw_deg: 0}
flight: mission
mission:
  frame: local_ned
  acceptance_m: 0.1
  end: land
  waypoints:
    - {north_m: 4.0, east_m: 3.0, height_m: 1.2, hold_s: 5}
    - {north_m: 5.0, east_m: 3.0, height_m: 1.2, hold_s: 1}
expect:
  max_position_error_m: 0.15
  return_to_start_within_m: 1.2
  all_items_reached: true
  no_collision: true
  max_duration_s: 60
"""


def run_fly(tmp_path: Path, *extra: str) -> tuple[subprocess.CompletedProcess, Path]:
    sc = tmp_path / "short_hover.yaml"
    sc.write_text(SHORT_HOVER)
    out = tmp_path / "report"
    offset = 20000 + 10 * (os.getpid() % 1000)
    env = dict(os.environ, MAVLINK20="1")
    p = subprocess.run([sys.executable, "-m", "floorhop", "fly", str(sc), "--out", str(out), "--port-offset", str(offset),
                        "--no-camera", *extra], capture_output=True, text=True, timeout=600, env=env)
    return p, out


def test_fly_on_mocap_writes_a_passing_report(tmp_path):
    p, out = run_fly(tmp_path, "--mocap")
    assert p.returncode == 0, p.stdout + p.stderr
    m = json.loads((out / "metrics.json").read_text())
    assert m["passed"] and m["expectations"]["all_items_reached"]["value"] == "2/2"
    assert (out / "report.md").exists() and (out / "floor_0.png").exists()
    flight = json.loads((out / "flight.json").read_text())
    assert flight["exit_codes"]["sim"] == 0  # stopped cleanly by SIGINT
    assert any(e["event"] == "mission progress" for e in flight["events"])  # MAVSDK saw the progress
    # every item's MISSION_ITEM_REACHED, in order, stamped with the autopilot's (simulated) clock
    reached = [e for e in flight["timeline"] if e["kind"] == "item_reached"]
    assert [e["seq"] for e in reached] == list(range(flight["mission_items"]))
    t_reached = [e["t_sim_s"] for e in reached]
    assert t_reached == sorted(t_reached) and t_reached[1] - t_reached[0] >= 5.0 - 0.04  # the 5 s hold at item 1 (stamps: 20 ms)
    assert t_reached[-1] <= m["stats"]["t_end_s"]
    md = (out / "report.md").read_text()
    assert "## Autopilot events (STATUSTEXT)" in md and "| Armed |" in md and "| Mission item 3 reached |" in md
    # the recordings are complete CSVs
    lines = (out / "sim" / "truth.csv").read_text().splitlines()
    assert len(lines) > 1000 and lines[-1].count(",") == 10
