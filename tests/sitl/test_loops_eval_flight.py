"""The loop-closure evaluation (tools/bench/bench_loops.py) on its shortened flight: one loop
round the SW block of ``two_floor_loops``'s floor 0 (114 m, 165 s of data), the simulator's
laser, IMU, barometer, attitude and camera models into the real companion pipeline with online
SLAM, with loop closure (iSAM2; the mode without it is the same code with closures off, and
costs as much again, so the suite flies only this one). The evaluation must
run end to end and give sane figures; the bounds are generous, above what was measured (the
full figures are the benchmark's, docs/BENCHMARKS.md, "Loop closure on the carried two_floor_loops flight"). Slow (one to a few minutes),
hence ``sitl``."""

import math

import numpy as np
import pytest

from tools.bench import bench_loops as bl
from tools.bench import loops_route as lr

pytestmark = [pytest.mark.sitl, pytest.mark.timeout(3600)]

# measured on the short flight (seed 5), the front end changing under us: without loop closure
# ATE online RMS 15.9-51.3 cm / max 71-162 cm, floor 0 wall error 7.2-15.0 cm; with iSAM2
# closures 12.4 / 121 cm, 4.3 cm. The bounds only catch a broken evaluation (frames, times, maps
# off by metres), not the SLAM's accuracy (the benchmark's figures).
ATE_RMS_BOUND_M = 1.5
ATE_MAX_BOUND_M = 4.0
WALL_BOUND_M = 0.5


# one verification per place-recognition query (the default 3 makes the run 2x longer)
SETS = ("slam.loop_closure.place_recognition.max_candidates=1",)


@pytest.fixture(scope="module")
def evaluation():
    assert bl.loop_closure_available()
    modes = ["isam2"]
    building, flight, src, runs, _, dur = bl.fly(lr.short_route(), modes, camera_hz=2.0, seed=5, sets=SETS)
    return flight, src, dur, {r.mode: bl.evaluate(r, building, flight.truth) for r in runs}, runs


def test_the_estimate_starts_on_the_truth(evaluation):
    # the map frame is the building's through the known take-off pose only: while the vehicle
    # hovers at the start (3 s) and sets off, the estimate is on the truth within centimetres
    flight, _, _, _, runs = evaluation
    for r in runs:
        rows = np.array(r.rows)
        early = rows[rows[:, 0] < 5.0]
        p, rpy = flight.truth(early[:, 0])
        assert len(early) > 100
        assert np.max(np.hypot(early[:, 1] - p[:, 0], early[:, 2] - p[:, 1])) < 0.05, r.mode
        assert np.max(np.abs(np.angle(np.exp(1j * (early[:, 3] - rpy[:, 2]))))) < np.radians(1.0), r.mode


def test_the_flight_was_flown_with_camera_frames(evaluation):
    flight, src, dur, res, _ = evaluation
    assert dur > 150.0 and abs(src.frames - 2.0 * dur) <= 1.0
    for r in res.values():
        assert r["layers"][0][0] == 0.0 and r["layers"][0][1] > 500  # floor 0 mapped
        assert r["keyframes"] > 150 and r["corrections"] >= 0.8 * r["updates"]


def test_the_trajectory_error_is_measured_and_bounded(evaluation):
    _, _, _, res, _ = evaluation
    for mode, r in res.items():
        for key in ("ate", "ate_kf"):
            a = r[key]["all"]
            assert a["n"] > 100 and math.isfinite(a["rms_m"]) and math.isfinite(a["max_m"]), (mode, key)
            assert 0.0 < a["rms_m"] <= a["max_m"], (mode, key, a)
            assert a["rms_m"] < ATE_RMS_BOUND_M and a["max_m"] < ATE_MAX_BOUND_M, (mode, key, a)


def test_the_map_lies_on_the_true_walls(evaluation):
    _, _, _, res, _ = evaluation
    for mode, r in res.items():
        w = r["walls"][0]
        assert w["cells"] > 5000 and math.isfinite(w["mean_m"]), mode
        assert w["mean_m"] < WALL_BOUND_M and w["p90_m"] < 3 * WALL_BOUND_M, (mode, w)
        assert 1 not in r["walls"]  # floor 1 never flown


def test_the_shaft_faces_are_looked_for_on_the_one_floor(evaluation):
    # floor 0 only: the four faces are looked for (seen through the doorway when the map is near
    # the truth there), none compared (one floor)
    _, _, _, res, _ = evaluation
    for mode, r in res.items():
        fits = [f["fits"].get(0) for f in r["shaft"]["faces"]]
        assert len(fits) == 4, mode
        assert all(abs(f["offset_m"]) <= 0.2 and f["cells"] >= 8 for f in fits if f is not None), (mode, fits)
        assert r["shaft"]["measured_faces"] == 0 and not np.isfinite(r["shaft"]["worst_m"])


def test_no_false_closure(evaluation):
    _, _, _, res, _ = evaluation
    for mode, r in res.items():
        assert r["false"] == 0, (mode, r["false_list"])
    r = res["isam2"]
    # every closure compared with the truth, its timings recorded
    assert len(r["checks"]) == r["closures"] and len(r["closure_own_ms"]) == r["closures"]
    assert all(c.err_xy_m <= 0.3 and c.err_deg <= 5.0 for c in r["checks"])
    if r["closures"]:  # the same graph replayed into both optimisers, each closure timed
        for name in ("isam2", "contraction"):
            rep = r["replay"][name]
            assert len(rep["closure_update_s"]) >= 1 and np.isfinite(rep["ate"]["all"]["rms_m"])


def test_the_report_is_written(evaluation):
    _, _, _, res, _ = evaluation
    text = bl.table(list(res.values())) + "\n" + "\n".join(bl.details(r) for r in res.values())
    assert "| isam2 |" in text and "ATE online pose" in text and "floor 0 map" in text
