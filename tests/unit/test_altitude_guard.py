"""The pure decision behind lowering the altitude when the laser loses the floor
(``companion/altitude_guard.py``): rising edge, once per gap, target height and its floor limit,
and the DO_REPOSITION parameters with their AMSL altitude."""

from __future__ import annotations

import math

import pytest

from companion.altitude_guard import (
    MAV_CMD_DO_REPOSITION, AltitudeGuard, AltitudeGuardConfig, reposition_altitude_amsl_m, reposition_params,
    target_height_m,
)


def test_target_height_drops_by_lower_by_but_not_below_min_nor_above_now():
    assert target_height_m(1.2, 0.3, 0.6) == pytest.approx(0.9)
    assert target_height_m(0.8, 0.3, 0.6) == pytest.approx(0.6)  # the floor limit
    assert target_height_m(0.5, 0.3, 0.6) == pytest.approx(0.5)  # already below it: never a climb
    with pytest.raises(ValueError):
        target_height_m(math.nan, 0.3, 0.6)


def test_one_decision_per_gap_on_the_rising_edge_rearmed_when_the_laser_returns():
    g = AltitudeGuard(AltitudeGuardConfig(lower_by_m=0.3, min_height_m=0.6))
    assert g.update(0.0, False, 1.2, True) is None
    d = g.update(1.0, True, 1.2, True, floor_index=1, floor_elevation_m=3.5)
    assert d is not None and d.lower and d.target_height_m == pytest.approx(0.9) and d.drop_m == pytest.approx(0.3)
    assert (d.floor_index, d.floor_elevation_m) == (1, 3.5)
    # the gap goes on (and the vehicle descends): nothing more
    assert all(g.update(1.0 + 0.1 * k, True, 1.2 - 0.03 * k, True) is None for k in range(1, 10))
    assert g.update(3.0, False, 0.9, True) is None  # laser back: re-armed
    d2 = g.update(4.0, True, 0.9, True)
    assert d2 is not None and d2.lower and d2.target_height_m == pytest.approx(0.6)
    assert g.gaps == 2 and len(g.decisions) == 2


def test_no_request_on_the_ground_disabled_or_already_low():
    g = AltitudeGuard()
    d = g.update(1.0, True, 0.15, False)
    assert d is not None and not d.lower and d.reason == "not flying"
    assert g.update(1.5, True, 1.2, True) is None  # taking off in the same gap: it was decided at its start
    g.update(2.0, False, 1.2, True)
    low = g.update(3.0, True, 0.62, True)
    assert not low.lower and "already low" in low.reason
    off = AltitudeGuard(AltitudeGuardConfig(enabled=False))
    assert off.update(1.0, True, 1.2, True).reason == "disabled"


def test_reposition_altitude_is_the_autopilots_local_down_moved_by_the_drop():
    # origin at 22 m AMSL; the autopilot's local down -1.18 m (1.18 m up) while our height is 1.2 m
    # above the floor: lowering to 0.9 m is 0.3 m down in ITS frame, 22 + 0.88 m AMSL
    assert reposition_altitude_amsl_m(22.0, -1.18, 1.2, 0.9) == pytest.approx(22.88)


def test_reposition_params_follow_px4_do_reposition():
    p = reposition_params(22.88)
    assert MAV_CMD_DO_REPOSITION == 192 and len(p) == 7
    assert p[0] == -1.0  # default speed
    assert p[1] == 1.0  # MAV_DO_REPOSITION_FLAGS_CHANGE_MODE: switch to HOLD / loiter there
    assert math.isnan(p[3]) and math.isnan(p[4]) and math.isnan(p[5])  # keep yaw, stay at the current lat/lon
    assert p[6] == pytest.approx(22.88)
    with pytest.raises(ValueError):
        reposition_params(math.inf)
