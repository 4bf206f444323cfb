"""The main job, ``floorhop fly two_floor_return``, flown once (about 5 minutes at real-time pace)
and held to issues 5 and 7 (paper Sect. IV-C): the vehicle lands back at the start within the
scenario's ``return_to_start_within_m`` on the companion's estimate alone (laser odometry + online
SLAM), and the SLAM map has exactly two layers, the second at floor 1's elevation, each floor's
occupied cells lying on the true walls (``stats.maps`` of the report's ``metrics.json``, computed
by :func:`mission.evaluation.map_wall_error`: mean distance from the occupied cell centres of the
saved layer to the true wall faces at 1.3 m above that floor, in the map frame as flown).

The truth is read only by the evaluation (the report), never by the companion."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from companion.config import CompanionConfig
from mission.scenario_file import load_scenario_with_building

pytestmark = pytest.mark.sitl

WALL_ERROR_M = 0.05  # issue 5: per floor
ELEVATION_TOL_M = 0.05


@pytest.fixture(scope="module")
def flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("two_floor_return") / "report"
    offset = 30000 + 10 * (os.getpid() % 1000)
    env = dict(os.environ, MAVLINK20="1", OPENBLAS_NUM_THREADS="1")
    p = subprocess.run([sys.executable, "-m", "floorhop", "fly", "two_floor_return", "--out", str(out),
                        "--port-offset", str(offset)], capture_output=True, text=True, timeout=1500, env=env)
    mp = out / "metrics.json"
    assert mp.exists(), f"no report (exit {p.returncode}):\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}"
    sc, building = load_scenario_with_building("two_floor_return")
    return p, json.loads(mp.read_text()), sc, building


def test_flies_the_route_without_collision(flight):
    _, m, _, _ = flight
    ex = m["expectations"]
    assert ex["all_items_reached"]["passed"], ex["all_items_reached"]
    assert ex["no_collision"]["passed"], ex["no_collision"]
    assert ex["floors_visited"]["passed"], ex["floors_visited"]


def test_returns_to_the_start(flight):
    _, m, sc, _ = flight
    r = m["expectations"]["return_to_start_within_m"]
    assert r["limit"] == sc.expect.return_to_start_within_m
    assert r["passed"] and r["value"] <= sc.expect.return_to_start_within_m, r


def test_two_map_layers_the_second_at_floor_one(flight):
    _, m, _, building = flight
    maps = m["stats"]["maps"]
    assert sorted(maps) == ["0", "1"], maps
    for k, mp in maps.items():
        assert mp["elevation_m"] is not None
        assert abs(mp["elevation_m"] - building.floor(int(k)).elevation_m) <= ELEVATION_TOL_M, (k, mp)


def test_each_floors_map_lies_on_the_true_walls(flight):
    _, m, _, _ = flight
    for k, mp in m["stats"]["maps"].items():
        assert mp["cells"] > 500, (k, mp)  # a real map, not a few cells
        assert mp["wall_error_mean_m"] <= WALL_ERROR_M, (k, mp)


def test_the_camera_measured_the_velocity_throughout(flight):
    # the visual velocity (companion/estimation/visual_velocity.py) end to end: frames rendered by
    # the simulator, over Zenoh, tracked with the depth of the laser's scans and fused into the
    # inertial velocity filter; a broken measurement (wrong frame, sign, scale) fails its gate
    p = flight[0]
    status = Path(p.args[p.args.index("--out") + 1]) / "companion" / "status.jsonl"
    last = json.loads(status.read_text().splitlines()[-1])
    inertial = last["health"]["inertial"]
    vis = inertial["visual"]
    print(f"\nvisual velocity: {vis}, fused {inertial['visual_velocity_updates']}, rejected {inertial['visual_velocity_rejected']}, "
          f"CPU {100 * last['modules']['visual']['share']:.1f} % of a core")
    stride = CompanionConfig().visual_velocity.frame_stride  # the flight's configuration is the default
    assert vis["frames"] > 1000 and vis["wrong_size"] == 0
    assert vis["measurements"] >= 0.6 * vis["frames"] / stride
    assert inertial["visual_velocity_updates"] >= 0.95 * vis["measurements"] - 5  # the gate kept nearly all
    assert last["modules"]["visual"]["cpu_s"] > 0
