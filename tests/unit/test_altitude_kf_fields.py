"""The altitude filter's newer fields (paper Sect. III-B; ``companion/estimation/altitude_kf.py``):
``floor_snap_m``, ``storey_from_ceiling``, ``ceiling_confirm_s`` and the ``lower_setpoint`` flag.

Each test flies a short scripted sequence of IMU samples (200 Hz), mirror fans (40 Hz) and, where it
matters, barometer samples, once with the field at its default and once with it changed, and checks
the behaviour the field controls (so each would fail if the field stopped doing its job)."""

from __future__ import annotations

import numpy as np
import pytest

from companion.estimation.altitude_kf import AltitudeConfig, AltitudeKF

IMU_DT = 0.005
SCAN_EVERY = 5  # 40 Hz scans
FAN = 20
NAN_FAN = np.full(FAN, np.nan)


class Flight:
    """A scripted flight: ``run(seconds, ...)`` steps the filter at IMU rate with a scan every
    ``SCAN_EVERY`` steps; ``down(t)`` / ``up(t)`` give the fan's heights (m, NaN = invalid)."""

    def __init__(self, cfg: AltitudeConfig | None = None, seed: int = 0):
        self.kf = AltitudeKF(cfg or AltitudeConfig())
        self.t = 0.0
        self.k = 0
        self.rng = np.random.default_rng(seed)
        self.results: list[tuple[float, str]] = []

    def run(self, seconds: float, down, up=None, a_up=0.0, baro=None, noise_m: float = 0.003) -> None:
        n = int(round(seconds / IMU_DT))
        for _ in range(n):
            self.t += IMU_DT
            self.k += 1
            a = a_up(self.t) if callable(a_up) else a_up
            self.kf.predict(self.t, a)
            if baro is not None and self.k % 4 == 0:  # 50 Hz
                self.kf.update_baro(self.t, baro(self.t))
            if self.k % SCAN_EVERY == 0:
                d = np.asarray(down(self.t), float) + self.rng.normal(0.0, noise_m, FAN)
                u = None if up is None else np.asarray(up(self.t), float) + self.rng.normal(0.0, noise_m, FAN)
                self.results.append((self.t, self.kf.update_laser(self.t, d, u)))

    @property
    def z(self) -> float:
        return self.kf.state().z_m


def const(v):
    return lambda t: np.full(FAN, float(v))


# ------------------------------------------------------------------------------- floor_snap_m
def _table_then_coast(floor_snap_m: float) -> Flight:
    """Hover at 1 m; a 0.3 m table passes under; leaving it, the fan straddles the edge (deferred)
    for 0.3 s while the IMU is wrong (+-2 m/s^2, a 4.5 cm drift, no residual speed); then the floor."""
    f = Flight(AltitudeConfig(floor_snap_m=floor_snap_m))
    f.run(2.0, const(1.0))
    f.run(2.0, const(0.7))  # the table: a surface change, the height stays
    straddle = lambda t: np.r_[np.full(FAN // 2, 0.7), np.full(FAN // 2, 1.0)]
    t0 = f.t
    f.run(0.3, straddle, a_up=lambda t: 2.0 if t - t0 <= 0.15 else -2.0)
    f.run(2.0, const(1.0))  # the floor again
    return f


def test_floor_snap_m_returns_to_the_known_floor_after_coasting_over_a_table():
    f = _table_then_coast(0.08)
    kinds = [r for _, r in f.results]
    assert "deferred" in kinds and kinds.count("surface_change") == 2  # onto the table, off it
    # THEN back over floor 0 the surface is floor 0 itself, so the drift is corrected, not kept
    assert f.kf.surface_m == 0.0
    assert f.z == pytest.approx(1.0, abs=0.01)
    assert f.kf.floors == [0.0] and f.kf.events == []


def test_without_floor_snap_the_coasting_drift_becomes_a_permanent_offset():
    f = _table_then_coast(0.0)
    # the surface left the drift in (the same flight as above, only the field changed)
    assert f.kf.surface_m == pytest.approx(0.045, abs=0.015)
    assert f.z - 1.0 == pytest.approx(0.045, abs=0.015)


def test_floor_snap_m_does_not_snap_a_real_step():
    f = Flight(AltitudeConfig(floor_snap_m=0.08))
    f.run(2.0, const(1.0))
    f.run(2.0, const(0.85))  # a 0.15 m step: beyond floor_snap_m, it is a surface of its own
    assert f.kf.surface_m == pytest.approx(0.15, abs=0.01)
    assert f.z == pytest.approx(1.0, abs=0.01)


# ------------------------------------------------------------------------------- storey_from_ceiling
CEIL0 = 3.0  # underside of floor 1's slab
SLAB1 = 3.5  # floor 1's surface
ROOF = 7.0  # what the up beams see inside the shaft


def _smooth_climb(t0: float, z0: float, z1: float, T: float):
    """z(t), a(t) of a cosine climb from z0 to z1 in T seconds starting at t0."""
    A = 0.5 * (z1 - z0)
    w = np.pi / T

    def z(t):
        s = min(max(t - t0, 0.0), T)
        return z0 + A * (1 - np.cos(w * s))

    def a(t):
        s = t - t0
        return A * w * w * np.cos(w * s) if 0.0 <= s <= T else 0.0

    return z, a


def _stairwell(storey_from_ceiling: bool) -> tuple[Flight, dict]:
    """Over floor 0 (ceiling 3.0 m) at 1 m; into the shaft (the roof at 7 m above); climb to 4.5 m
    in the shaft (the down beams still see floor 0); out over floor 1's slab (surface 3.5 m)."""
    f = Flight(AltitudeConfig(storey_from_ceiling=storey_from_ceiling))
    marks = {}
    f.run(2.0, const(1.0), const(CEIL0 - 1.0))
    f.run(1.0, const(1.0), const(ROOF - 1.0))  # into the shaft
    marks["climb0"] = f.t
    z, a = _smooth_climb(f.t, 1.0, 4.5, 6.0)
    f.run(6.0, lambda t: np.full(FAN, z(t)), lambda t: np.full(FAN, ROOF - z(t)), a_up=a)
    marks["climb1"] = f.t
    marks["z_top"] = f.z
    marks["floor_at_top"] = f.kf.floor_index
    marks["events_at_top"] = list(f.kf.events)
    marks["t_cross"] = next(t for t in np.arange(marks["climb0"], marks["climb1"], 0.001) if z(t) > CEIL0 + 0.3)
    f.run(3.0, const(4.5 - SLAB1), const(ROOF - 4.5))  # out over floor 1's slab
    return f, marks


def test_storey_from_ceiling_enters_the_new_storey_inside_the_shaft():
    f, m = _stairwell(True)
    assert f.kf.storey_ceilings[0] == pytest.approx(CEIL0, abs=0.02)  # the lowest ceiling over floor 0's surface
    assert m["z_top"] == pytest.approx(4.5, abs=0.05)
    # THEN floor 1 exists and is the current floor before the vehicle has left the shaft
    assert m["floor_at_top"] == 1
    ev = m["events_at_top"]
    assert len(ev) == 1 and ev[0].new_floor and ev[0].floor_index == 1
    assert ev[0].floor_elevation_m == pytest.approx(CEIL0, abs=0.02)  # provisional: the slab's underside
    assert m["t_cross"] <= ev[0].t_s <= m["t_cross"] + 0.1  # as soon as it is hysteresis above the ceiling
    # AND over the slab its surface fixes the elevation, with no second event
    assert len(f.kf.events) == 1 and f.kf.provisional == set()
    assert f.kf.floors == [0.0, pytest.approx(SLAB1, abs=0.02)]
    assert f.kf.floor_index == 1 and f.z == pytest.approx(4.5, abs=0.03)


def test_without_storey_from_ceiling_the_floor_changes_only_over_the_slab():
    f, m = _stairwell(False)
    assert m["floor_at_top"] == 0 and m["events_at_top"] == []  # the shaft alone never changes the floor
    ev = f.kf.events
    assert len(ev) == 1 and ev[0].new_floor and ev[0].floor_elevation_m == pytest.approx(SLAB1, abs=0.02)
    assert ev[0].t_s >= m["climb1"] + 1.0  # seen over the slab, then floor_confirm_s
    assert f.kf.floors == [0.0, pytest.approx(SLAB1, abs=0.02)]


# ------------------------------------------------------------------------------- ceiling_confirm_s
def _duct_then_climb(ceiling_confirm_s: float) -> tuple[Flight, dict]:
    """Over floor 0 (ceiling 3.0 m) at 1 m; a duct at 2.0 m passes over for 0.3 s; climb to 2.5 m."""
    f = Flight(AltitudeConfig(ceiling_confirm_s=ceiling_confirm_s))
    f.run(2.0, const(1.0), const(CEIL0 - 1.0))
    f.run(0.3, const(1.0), const(2.0 - 1.0))  # the duct
    f.run(1.0, const(1.0), const(CEIL0 - 1.0))
    m = {"storey_ceiling": f.kf.storey_ceilings.get(0)}
    z, a = _smooth_climb(f.t, 1.0, 2.5, 3.0)
    f.run(3.0, lambda t: np.full(FAN, z(t)), lambda t: np.full(FAN, CEIL0 - z(t)), a_up=a)
    f.run(1.0, const(2.5), const(CEIL0 - 2.5))
    return f, m


def test_ceiling_confirm_s_ignores_a_ceiling_seen_briefly():
    f, m = _duct_then_climb(0.5)
    assert m["storey_ceiling"] == pytest.approx(CEIL0, abs=0.02)  # the 0.3 s duct is not the storey's ceiling
    assert f.z == pytest.approx(2.5, abs=0.03)
    assert f.kf.events == [] and f.kf.floor_index == 0  # climbing under the real ceiling is still floor 0


def test_a_short_ceiling_confirmation_takes_the_duct_for_the_slab_above():
    f, m = _duct_then_climb(0.2)
    assert m["storey_ceiling"] == pytest.approx(2.0, abs=0.02)
    # the consequence the field prevents: a spurious storey 0.3 m above the duct
    assert len(f.kf.events) == 1 and f.kf.events[0].new_floor and f.kf.floor_index == 1


def test_ceiling_confirm_s_needs_the_ceiling_stable_that_long():
    f = Flight(AltitudeConfig(ceiling_confirm_s=0.5))
    f.run(0.4, const(1.0), const(CEIL0 - 1.0))  # the first fan starts the candidate
    assert 0 not in f.kf.storey_ceilings
    f.run(0.2, const(1.0), const(CEIL0 - 1.0))
    assert f.kf.storey_ceilings[0] == pytest.approx(CEIL0, abs=0.02)


# ------------------------------------------------------------------------------- lower_setpoint
def _gap(max_baro_gap_s: float, up_during_gap=None) -> tuple[Flight, list[tuple[float, bool, str]], float]:
    f = Flight(AltitudeConfig(max_baro_gap_s=max_baro_gap_s))
    baro = lambda t: 120.0 + 1.0  # barometric height of the vehicle at 1 m (any datum)
    up = const(CEIL0 - 1.0)
    f.run(2.0, const(1.0), up, baro=baro)
    t_gap = f.t
    trace = []
    for _ in range(int(round((max_baro_gap_s + 1.0) / 0.05))):
        f.run(0.05, lambda t: NAN_FAN, up_during_gap, baro=baro)
        trace.append((f.t - t_gap, f.kf.lower_setpoint, f.kf.state().source))
    f.run(0.05, const(1.0), up, baro=baro)  # the laser is back
    trace.append((f.t - t_gap, f.kf.lower_setpoint, f.kf.state().source))
    return f, trace, t_gap


@pytest.mark.parametrize("gap_s", [2.0, 0.5])
def test_lower_setpoint_turns_on_after_max_baro_gap_s_and_off_when_the_laser_returns(gap_s):
    f, trace, _ = _gap(gap_s)
    before = [on for dt, on, _ in trace[:-1] if dt <= gap_s - 0.05]
    after = [on for dt, on, _ in trace[:-1] if dt >= gap_s + 0.05]
    assert before and not any(before)
    assert after and all(after)
    assert all(src == "baro" for dt, _, src in trace[:-1] if dt >= 0.2)  # the barometer bridges the gap
    assert abs(f.z - 1.0) < 0.1
    dt, on, src = trace[-1]
    assert not on and src == "down"


def test_the_ceiling_is_a_laser_altitude_too_no_lower_setpoint():
    # only the down mirror lost, the up mirror sees the known ceiling: the filter stays on the laser
    f, trace, _ = _gap(0.5, up_during_gap=const(CEIL0 - 1.0))
    assert not any(on for _, on, _ in trace)
    assert all(src == "up" for dt, _, src in trace[:-1] if dt >= 0.1)
    assert f.z == pytest.approx(1.0, abs=0.02)
