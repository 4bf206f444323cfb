"""Scheduled laser faults (``autopilot_sim/sensors/laser_faults.py``): the chosen beams return
nothing (+inf, REP 117) while their own measurement time is in the window, the others are
untouched (same noise as a run without faults), and the fault is settable as a SimConfig override."""

from __future__ import annotations

import numpy as np
import pytest
from pydantic import ValidationError

from autopilot_sim.config import SimConfig
from autopilot_sim.sensors.config import LaserConfig
from autopilot_sim.sensors.laser import Laser
from autopilot_sim.sensors.laser_faults import LaserFault
from autopilot_sim.world.building_file import load_building
from autopilot_sim.world.raycast import Raycaster
from floorhop.config import load_config
from floorhop.errors import ConfigError

POS = np.array([4.0, 3.0, -1.0])


@pytest.fixture(scope="module")
def lab():
    return Raycaster(load_building("lab"))


def hover(t):
    return np.tile(POS, (len(t), 1)), np.tile(np.eye(3), (len(t), 1, 1))


def scans(lab, faults, t_starts):
    laser = Laser(LaserConfig(faults=faults, dropout_prob=0.0), lab, np.random.default_rng(5))
    return laser, [laser.scan(t, hover).ranges for t in t_starts]


@pytest.mark.parametrize("beams", ["down", "up", "mirror", "horizontal", "all"])
def test_the_chosen_beams_return_nothing_inside_the_window_only(lab, beams):
    t = [0.0, 1.0, 2.0]
    clean_laser, clean = scans(lab, [], t)
    laser, got = scans(lab, [LaserFault(start_s=0.9, duration_s=0.5, beams=beams)], t)
    h = laser.head
    want = np.zeros(h.beams, bool)
    if beams in ("down", "mirror", "all"):
        want[h.down_slice] = True
    if beams in ("up", "mirror", "all"):
        want[h.up_slice] = True
    if beams in ("horizontal", "all"):
        want[h.horizontal_slice] = True
    assert np.array_equal(got[0], clean[0]) and np.array_equal(got[2], clean[2])  # outside: identical
    assert np.all(np.isposinf(got[1][want]))  # no return, as the real laser reports it
    assert np.array_equal(got[1][~want], clean[1][~want])  # the rest untouched, same noise
    assert np.all(np.isfinite(clean[1][want]))  # (they did see something without the fault)


def test_a_window_can_cut_a_scan_at_a_beam_time(lab):
    laser, (r,) = scans(lab, [LaserFault(start_s=0.0, duration_s=10 * 0.025 / 1440, beams="down")], [0.0])
    assert np.all(np.isposinf(r[:10])) and np.all(np.isfinite(r[10:20]))  # beam i at i * time_increment


def test_faults_are_a_config_override_and_validated():
    cfg = load_config(SimConfig, None, ["sensors.laser.faults=[{start_s: 20, duration_s: 6, beams: mirror}]"])
    assert cfg.sensors.laser.faults == [LaserFault(start_s=20.0, duration_s=6.0, beams="mirror")]
    with pytest.raises((ConfigError, ValidationError)):
        load_config(SimConfig, None, ["sensors.laser.faults=[{start_s: 1, duration_s: 1, beams: left}]"])
    with pytest.raises((ConfigError, ValidationError)):
        load_config(SimConfig, None, ["sensors.laser.faults=[{start_s: -1, duration_s: 1}]"])
