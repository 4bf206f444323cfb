"""Issue 4, end to end: the laser loses the floor during a hover and the companion lowers the vehicle
(paper Sect. III-B: "the barometer for short gaps, after which the altitude setpoint is lowered").

The REAL processes as in ``test_companion_flight.py`` (``floorhop sim --lockstep`` with Zenoh,
``floorhop companion --lockstep`` with ``slam.enabled=false``, MAVSDK as the ground station; see
``tests/sitl/companion_harness.py``), in the lab with no mocap: EKF2 flies on the companion's pose.
The simulator's laser has a scheduled fault (``sensors.laser.faults``): both mirrors (the floor
and, as the lab has a ceiling the filter would otherwise fall back on, the ceiling) return nothing
for ``FAULT_S`` seconds while the vehicle hovers at 1.2 m in HOLD after its take-off.

GIVEN the hover at 1.2 m on the companion's estimate
WHEN both mirrors return nothing for 6 s
THEN the companion's altitude filter bridges the gap on the barometer, after ``max_baro_gap_s``
     (2 s) it sends DO_REPOSITION once (to max(1.2 - 0.3, 0.6) = 0.9 m above the floor), the
     autopilot accepts it and holds there (HOLD), and the ground station gets the WARNING;
     the vehicle (truth) descends to 0.9 m (within 10 cm), never below 0.6 m, never collides;
     the estimate's height error stays within 15 cm during the gap and 3 cm once the laser is back.

Ground truth (``truth.csv``) is read to evaluate only.
"""

from __future__ import annotations

import time

import numpy as np
import pytest

from tests.sitl import companion_harness as ch

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(600)]
pytest.importorskip("mavsdk")

HEIGHT_M = 1.2
FAULT_START_S = 18.0  # simulated time (the take-off is over by then: checked)
FAULT_S = 6.0
AFTER_S = 4.0  # hover after the laser is back
TARGET_M = HEIGHT_M - 0.3  # altitude_guard.lower_by_m (min_height_m 0.6 does not bind)
HOLD = (4 << 16) | (3 << 24)  # PX4 AUTO.LOITER


@pytest.fixture(scope="module")
def gap_flight(tmp_path_factory):
    out = tmp_path_factory.mktemp("altitude_gap")
    fault = f"sensors.laser.faults=[{{start_s: {FAULT_START_S}, duration_s: {FAULT_S}, beams: mirror}}]"
    cfg = ch.FlightConfig(world="lab", start_ne_m=ch.LAB_START_NE, seed=11, companion_sets=("slam.enabled=false",),
                          sim_sets=("output.camera=false", fault), max_sim_s=FAULT_START_S + FAULT_S + AFTER_S + 30.0)
    wall0 = time.monotonic()
    with ch.Flight(out, cfg, log=print) as f:
        params = f.use_vision()
        f.wait_ready()
        f.take_off(HEIGHT_M)
        t = f.sim_time_s()
        print(f"airborne at t={t:.2f} s (ready {f.marks['ready']:.2f} s); the mirrors fail at {FAULT_START_S} s")
        if t > FAULT_START_S - 3.0:
            raise ch.FlightError(f"airborne only at {t:.1f} s: the fault at {FAULT_START_S} s would not find a hover")
        f.wait_sim(FAULT_START_S + FAULT_S + AFTER_S - t)
        mode = f.mode()
        texts = list(f._texts)
        rec = ch._record(f, params, wall0, {})
    return rec, mode, texts


def _lower_events(rec):
    return [e for e in rec.companion_events if e.get("event") == "lower_altitude"]


def test_one_lower_request_accepted_and_the_autopilot_holds(gap_flight):
    rec, mode, texts = gap_flight
    ev = _lower_events(rec)
    req = [e for e in ev if e["what"] == "request"]
    acks = [e for e in ev if e["what"] == "ack"]
    assert len(req) == 1, ev
    r = req[0]
    print(f"request at t={r['t_s']:.2f} s: height {r['height_m']:.3f} -> {r['target_height_m']:.3f} m, "
          f"{r['alt_amsl_m']:.2f} m AMSL (local down {r['local_down_m']:.3f} -> {r['target_down_m']:.3f} m)")
    assert FAULT_START_S + 2.0 - 0.1 <= r["t_s"] <= FAULT_START_S + 2.3  # max_baro_gap_s after the last fan
    assert r["target_height_m"] == pytest.approx(r["height_m"] - 0.3, abs=1e-6)
    assert r["target_height_m"] == pytest.approx(TARGET_M, abs=0.1)
    assert [a["result"] for a in acks] == [0]  # MAV_RESULT_ACCEPTED
    assert mode is not None and mode[0] == HOLD and mode[1]  # still holding, armed
    assert any(t.startswith("altitude: laser floor lost, lowering to") for t in texts), texts
    assert rec.collisions() == [] and rec.lockstep_timeouts() == []


def test_the_vehicle_descends_to_the_lowered_altitude(gap_flight):
    rec, _, _ = gap_flight
    tr = rec.truth
    h = -tr["down_m"]
    t = tr["t_s"]
    r = [e for e in _lower_events(rec) if e["what"] == "request"][0]
    before = h[(t > FAULT_START_S - 3.0) & (t < FAULT_START_S)]
    settled = h[(t > r["t_s"] + 2.5) & (t < FAULT_START_S + FAULT_S)]  # still on the barometer
    after = h[t > FAULT_START_S + FAULT_S + 1.5]  # the laser back
    print(f"truth height: before {before.mean():.3f} m, lowered (on baro) {settled.mean():.3f} +- {settled.std():.3f} m, "
          f"laser back {after.mean():.3f} m; lowest after take-off {h[t > FAULT_START_S - 3.0].min():.3f} m")
    assert before.mean() == pytest.approx(HEIGHT_M, abs=0.03)
    assert settled.mean() == pytest.approx(r["target_height_m"] + (before.mean() - r["height_m"]), abs=0.1)
    assert after.mean() == pytest.approx(r["target_height_m"], abs=0.05)  # held at the lowered altitude
    assert h[t > FAULT_START_S - 3.0].min() > 0.6  # never below min_height_m


def test_the_altitude_error_stays_bounded_through_the_gap(gap_flight):
    rec, _, _ = gap_flight
    od = rec.odometry
    p, _ = ch.truth_at(rec.truth, od["t_s"])
    err = od["down_m"] - p[:, 2]
    t = od["t_s"]
    gap = (t >= FAULT_START_S) & (t <= FAULT_START_S + FAULT_S + 0.5)
    back = t > FAULT_START_S + FAULT_S + 1.0
    pre = (t > FAULT_START_S - 3.0) & (t < FAULT_START_S)
    print(f"height error: hover {np.abs(err[pre]).max() * 100:.1f} cm max, gap {np.abs(err[gap]).max() * 100:.1f} cm max "
          f"({err[gap].mean() * 100:+.1f} cm mean), laser back {np.abs(err[back]).max() * 100:.1f} cm max")
    assert gap.sum() > 100 and back.sum() > 50
    assert np.abs(err[pre]).max() < 0.03
    assert np.abs(err[gap]).max() < 0.15
    assert np.abs(err[back]).max() < 0.03
