"""Figures of docs/BENCHMARKS.md ("Online loop closure"): the loop flight of
tests/unit/test_online_loop_closure.py with loop closure off, with iSAM2 and with the paper's
contraction, and the repeated-texture corridor pass. Prints; asserts nothing. Run:
``cd /work/main && PYTHONPATH=. .venv/bin/python -m tests.support.loop_closure_figures``."""

import math
import sys
import time

import numpy as np

sys.path.insert(0, str(__import__("pathlib").Path(__file__).resolve().parents[1] / "unit"))
from test_online_loop_closure import CORRIDOR, LOOP, fly, true_pose, wall_error  # noqa: E402

BASE = ("slam.min_score=1.0", "slam.integrate_matched_only=false", "slam.loop_closure.place_recognition.max_candidates=1")
EAGER = ("slam.loop_closure.place_recognition.min_score=0.05", "slam.loop_closure.place_recognition.min_ratio_to_median=1.0",
         "slam.loop_closure.place_recognition.max_candidates=1", "slam.loop_closure.place_recognition.exclude_recent=20",
         "slam.loop_closure.verify.min_gap_keyframes=20")


def main() -> None:
    for name, extra in (("off", ("slam.loop_closure.visual=false", "slam.loop_closure.proximity=false")), ("isam2", ()),
                        ("contraction", ("slam.loop_closure.optimiser=contraction",))):
        t0 = time.perf_counter()
        f = fly(LOOP, 0.0, seed=3, sets=BASE + extra, drift=(math.radians(0.25), 1.02))
        wall = time.perf_counter() - t0
        src, hook, rows = f["src"], f["hook"], f["rows"]
        err = np.hypot(*(rows[:, 1:3] - true_pose(src, rows[:, 0])[:, :2]).T)
        _, t, _, poses = hook.keyframe_poses(0)
        kerr = np.hypot(*(poses[:, :2] - true_pose(src, t)[:, :2]).T)
        cl = hook.closures
        print(f"{name}: wall {wall:.0f} s; closures {len(cl)} (applied {sum(c.applied for c in cl)}, "
              f"sources {[c.source for c in cl]}), verifications {hook.stats['verifications']}; ODOMETRY error mean "
              f"{err.mean():.3f} max {err.max():.3f} end {err[-1]:.3f} m; keyframes mean {kerr.mean():.3f} m; map wall "
              f"error {wall_error(hook.map.layers[0].grid):.3f} m; reset_counter {int(rows[-1, 4])}; steps {hook.frame_steps[:4]}")
        if cl:
            a = np.array([[c.verify_s, c.optimise_s, c.rerender_s] for c in cl]) * 1e3
            print(f"   per accepted closure (thread CPU ms): verify {a[:, 0].mean():.0f}, optimise {a[:, 1].mean():.1f} "
                  f"(max {a[:, 1].max():.1f}), re-render {a[:, 2].mean():.0f}")
    f = fly(CORRIDOR, 90.0, seed=8, sets=EAGER)
    print("corridor:", f["hook"].stats)


if __name__ == "__main__":
    main()
