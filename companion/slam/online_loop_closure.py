"""Loop closure in the online companion, during flight (paper Sect. II-C "SLAM", III-C).

:class:`LoopClosingSlam` wraps the pipeline's SLAM hook (:class:`companion.slam.online_slam.OnlineSlam`)
and is itself the hook (``on_scan`` / ``on_image`` / ``on_floor``). For every keyframe of the
front end (pose on its floor's layer, scan points, the camera image nearest in time, floor):

1. the keyframe becomes a node of the pose graph (:class:`companion.slam.pose_graph.PoseGraph`,
   Pose2 nodes of all floors in the shared plan frame; consecutive keyframes are linked by their
   relative SLAM pose, with a distance-proportional covariance, so the floors are linked through
   the stairwell by the front end's odometry while the altitude filter carries the height);
2. candidates: place recognition (:mod:`companion.slam.place_recognition`: bag of words, inverted
   index voting among earlier keyframes of the same floor, the recent ones left out) on its
   image, and pose-graph proximity (as ``floorhop replay``);
3. each candidate is verified by the correlative matcher over a wide window against the old
   keyframe's local map under the strict acceptance test of
   :class:`companion.slam.loop_closure.LoopClosureVerifier` (score, overlap, no second distinct
   peak, correction within the graph's uncertainty); the first accepted one becomes a loop edge
   (within a floor only);
4. the graph is optimised by the selected optimiser (``isam2`` or the paper's ``contraction``);
   if a keyframe moved more than ``min_shift_m``, the floors concerned are re-rendered from their
   keyframes (those whose scan was integrated) at the new poses.

Applying a result (on the estimation thread, at a scan) comes in two parts. First the optimised
poses: the keyframe poses are replaced and the SLAM frame is corrected — ``dT`` (the newest
optimised keyframe's pose change) is composed into ``T``, the transform from EKF 1's map frame to
the corrected SLAM frame. Then, once the worker has re-rendered them, the layers are swapped. In
between the layers are still in the old frame: the front end is ``suspended`` (no match, no
integration; keyframes go on), and EKF 1 already moves to the corrected frame. (When the poses
waited for the re-render, a closure's keyframe to its first re-anchoring step took 1.3-3.7 s in
SITL flights, up to 6.6 s with two floors of ~1,000 keyframes: BENCHMARKS "Seventh session".) The
front end works in the corrected frame (the prediction is taken into it by ``T``, its corrections
handed back through ``T^-1``); EKF 1 is moved towards it by
:class:`companion.pipeline.FrameCorrection` pieces that shift its map->odom offset, each moving
the current pose by at most ``max_jump_m`` / ``max_jump_deg``, one per ``jump_interval_s``; each
piece larger than EKF 1's ``reset_jump_*`` bumps ODOMETRY's ``reset_counter`` (the autopilot
re-anchors its frame and setpoints: no setpoint jump beyond the limit).

Heavy work (image features, voting, verification, optimisation, re-render) runs in
:class:`LoopClosureBackend`: ``worker="inline"`` runs it at the keyframe (deterministic, offline
runs, benchmarks), ``worker="thread"`` in a worker thread whose results are applied at the next
scan (online: the 40 Hz path only pays for taking a result in). A keyframe is handed over once its
image is attached or ``image_max_dt_s`` has passed.

Pure numpy/cv2/gtsam (the thread is the only concurrency); time is the samples' ``t_s``; the
optional ``clock`` (CPU or wall seconds) only measures the per-closure times reported.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import queue
import threading
from typing import Callable

import numpy as np

from companion.slam.correlative_matcher import voxel_filter
from companion.slam.loop_closure_backend import (  # noqa: F401 - re-exported: the config and records
    ClosureRecord, JobResult, KeyframeJob, LoopClosureBackend, OnlineLoopClosureConfig, RenderResult, _mono)
from floorhop.geometry import se2_between, se2_compose, se2_inverse, wrap_angle

log = logging.getLogger(__name__)


class LoopClosingSlam:
    """The pipeline's SLAM hook with loop closure (see the module docstring) around ``slam``
    (an :class:`~companion.slam.online_slam.OnlineSlam`); other attributes (``map``,
    ``keyframes``, ``counts``, ...) are the wrapped hook's.

    Read back: :attr:`closures` (:class:`ClosureRecord`), :attr:`frame_steps` (data time,
    jump m, jump deg of each re-anchoring step sent to EKF 1), :meth:`keyframe_poses`,
    :attr:`stats`, :attr:`graph` (the backend's pose graph), :attr:`pending_m` (re-anchoring
    still to be sent). ``wait_idle()`` waits for the worker thread, ``finish()`` also applies
    its last results, ``close()`` stops it."""

    def __init__(self, slam, cfg: OnlineLoopClosureConfig | None = None, vocabulary=None,
                 clock: Callable[[], float] | None = None) -> None:
        self.__dict__["inner"] = slam  # before anything: attribute lookups fall back to it
        self.cfg = cfg = cfg or OnlineLoopClosureConfig()
        self.backend = LoopClosureBackend(cfg, slam.cfg, slam.map.new_grid, vocabulary, clock)
        self.T = np.zeros(3)  # corrected SLAM frame <- EKF 1's map frame
        self.closures: list[ClosureRecord] = []
        self.frame_steps: list[tuple[float, float, float]] = []
        self._submitted = 0
        self._integrated: dict[int, bool] = {}
        self._cov_acc: list[np.ndarray] = []  # front-end correction covariances since the last keyframe
        self._front_cov: dict[int, np.ndarray | None] = {}
        self._images_seen = 0
        self._t_last_step = -math.inf
        self._t_now = -math.inf
        self._jobs: queue.Queue | None = None
        self._results: queue.Queue = queue.Queue()
        self._error: BaseException | None = None
        self._awaiting: dict[int, ClosureRecord] = {}  # applied closures whose re-render is still to come
        self._thread: threading.Thread | None = None
        if cfg.worker == "thread":
            self._jobs = queue.Queue()
            self._thread = threading.Thread(target=self._run, name="loop-closure", daemon=True)
            self._thread.start()

    # ------------------------------------------------------------------ delegation
    def __getattr__(self, name):
        return getattr(self.__dict__["inner"], name)

    @property
    def floor_elevation(self):
        return self.inner.floor_elevation

    @floor_elevation.setter
    def floor_elevation(self, f) -> None:
        self.inner.floor_elevation = f

    @property
    def graph(self):
        return self.backend.graph

    @property
    def stats(self) -> dict:
        return dict(self.backend.stats, frame_steps=len(self.frame_steps), closures=len(self.closures))

    @property
    def pending_m(self) -> float:
        return float(math.hypot(self.T[0], self.T[1]))

    def keyframe_poses(self, floor: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The front end's keyframes (current, corrected poses): ids (K,), t_s (K,), floor (K,),
        poses (K, 3: x, y, psi), those of ``floor`` only when given."""
        kfs = [k for k in self.inner.keyframes if floor is None or k.layer_id == floor]
        return (np.array([k.id for k in kfs], int), np.array([k.t_s for k in kfs], float),
                np.array([k.layer_id for k in kfs], int), np.array([k.pose_xy_psi for k in kfs], float).reshape(-1, 3))

    # ------------------------------------------------------------------ hook
    def on_floor(self, event) -> None:
        self.inner.on_floor(event)

    def on_image(self, sample) -> list:
        self._images_seen += 1
        return [self._to_ekf(c) for c in self.inner.on_image(sample) or []]

    def on_scan(self, step, estimate, floor_index: int) -> list:
        from companion.pipeline import FrameCorrection  # the hook's output types (late import: no cycle)

        t_s = float(step.t_s)
        self._t_now = t_s
        self._collect()
        inner = self.inner
        est = estimate
        if np.any(self.T):  # the prediction (and its covariance) in the corrected frame
            c, s = math.cos(self.T[2]), math.sin(self.T[2])
            J = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
            cov = getattr(estimate, "pose_cov_xy_psi", None)
            est = dataclasses.replace(estimate, pose_xy_psi=se2_compose(self.T, np.asarray(estimate.pose_xy_psi, float)),
                                      pose_cov_xy_psi=None if cov is None else J @ np.asarray(cov, float) @ J.T)
        n_kf, n_up = len(inner.keyframes), len(inner.updates)
        raw = inner.on_scan(step, est, floor_index) or []
        for c in raw:  # the front end's correction covariances (corrected frame), per keyframe interval
            cov = getattr(c, "covariance", None)
            if cov is not None:
                cov = np.asarray(cov, float)
                if cov.shape == (3, 3) and np.all(np.isfinite(cov[:2, :2])):
                    self._cov_acc.append(cov[:2, :2])
        out = [self._to_ekf(c) for c in raw]
        if len(inner.keyframes) > n_kf:
            integrated = len(inner.updates) > n_up and bool(inner.updates[-1].integrated)
            front = np.mean(self._cov_acc, axis=0) if self._cov_acc else None
            self._cov_acc = []
            for kf in inner.keyframes[n_kf:]:
                self._integrated[kf.id] = integrated
                self._front_cov[kf.id] = front
        self._submit(t_s)
        self._collect()
        piece = self._step(t_s, np.asarray(estimate.pose_xy_psi, float))
        if piece is not None:
            out.append(FrameCorrection(t_s, piece))
        return out

    # ------------------------------------------------------------------ internals
    def _to_ekf(self, c):
        """A front-end correction (corrected frame) into EKF 1's frame."""
        if not np.any(self.T):
            return c
        Ti = se2_inverse(self.T)
        ct, st = math.cos(Ti[2]), math.sin(Ti[2])
        J = np.array([[ct, -st, 0.0], [st, ct, 0.0], [0.0, 0.0, 1.0]])
        cov = None if c.covariance is None else J @ np.asarray(c.covariance, float) @ J.T
        return dataclasses.replace(c, pose=se2_compose(Ti, np.asarray(c.pose, float)), covariance=cov)

    def _submit(self, t_s: float) -> None:
        kfs = self.inner.keyframes
        wait = self.inner.cfg.image_max_dt_s if (self.cfg.visual and self._images_seen) else 0.0
        while self._submitted < len(kfs):
            kf = kfs[self._submitted]
            if kf.image is None and t_s - kf.t_s < wait and self._submitted == len(kfs) - 1:
                return  # its image may still come
            z = None if kf.id == 0 else se2_between(kfs[kf.id - 1].pose_xy_psi, kf.pose_xy_psi)
            v = self.inner.cfg.integrate_voxel_m
            pts = np.asarray(kf.points_xy_m, float)
            job = KeyframeJob(kf.id, kf.t_s, kf.layer_id, np.asarray(kf.pose_xy_psi, float).copy(), z,
                              voxel_filter(pts, v) if v > 0 else pts, self._integrated.get(kf.id, False),
                              _mono(kf.image) if (kf.image is not None and self.cfg.visual) else None,
                              self._front_cov.pop(kf.id, None))
            self._submitted += 1
            if self._jobs is None:
                self._work(job)
            else:
                self._jobs.put(job)

    def _work(self, job: KeyframeJob) -> None:
        """Process a keyframe; an applied closure's poses go out first, the re-render after them."""
        res = self.backend.process(job)
        self._results.put(res)
        if res.render_floors:
            self._results.put(self.backend.render_result(res))

    def _run(self) -> None:
        while True:
            job = self._jobs.get()
            if job is None:
                return
            try:
                self._work(job)
            except BaseException as e:  # noqa: BLE001 - reported on the estimation thread
                log.exception("loop closure worker failed on keyframe %d", job.id)
                self._error = e
                self._results.put(JobResult(job.id))
            self._jobs.task_done()

    def _collect(self) -> None:
        if self._error is not None:
            e, self._error = self._error, None
            raise RuntimeError("loop closure worker failed") from e
        while True:
            try:
                res = self._results.get_nowait()
            except queue.Empty:
                return
            if isinstance(res, RenderResult):
                self._apply_render(res)
            elif res.closure is not None:
                self._apply(res)

    def _apply(self, res: JobResult) -> None:
        """An accepted closure: the optimised keyframe poses and the frame correction now; the
        layers follow with the re-render (:meth:`_apply_render`). Until then the front end's
        layers are in the old frame, so it neither matches nor integrates (``suspended``)."""
        rec = res.closure
        self.closures.append(rec)
        if not rec.applied:
            return
        inner = self.inner
        kfs = inner.keyframes
        j = res.job_id
        before_j = np.asarray(kfs[j].pose_xy_psi, float).copy()
        for k, p in res.poses.items():
            kfs[k].pose_xy_psi = np.asarray(p, float).copy()
        dT = se2_compose(kfs[j].pose_xy_psi, se2_inverse(before_j))
        for kf in kfs[j + 1:]:
            kf.pose_xy_psi = se2_compose(dT, kf.pose_xy_psi)
        self.T = se2_compose(dT, self.T)
        self.T[2] = float(wrap_angle(self.T[2]))
        rec.t_applied_s = self._t_now
        self._awaiting[j] = rec
        inner.suspended = True

    def _apply_render(self, rr: RenderResult) -> None:
        """The re-rendered layers of the closure at keyframe ``rr.job_id``, with the scans the front
        end integrated after that keyframe added at their corrected poses."""
        inner = self.inner
        kfs = inner.keyframes
        j = rr.job_id
        v = inner.cfg.integrate_voxel_m
        rmax = float(getattr(inner.cfg, "integrate_max_range_m", 0.0) or 0.0)
        for floor, grid in rr.grids.items():
            for kf in kfs[j + 1:]:
                if kf.layer_id == floor and self._integrated.get(kf.id, False):
                    pts = np.asarray(kf.points_xy_m, float)
                    if rmax > 0:
                        pts = pts[np.hypot(pts[:, 0], pts[:, 1]) <= rmax]
                    grid.integrate_scan(kf.pose_xy_psi, voxel_filter(pts, v) if v > 0 else pts)
            if floor < len(inner.map.layers):
                inner.map.layers[floor].grid = grid
        inner.invalidate_cost_map()
        rec = self._awaiting.pop(j, None)
        if rec is not None:
            rec.rerender_s, rec.t_rendered_s = rr.rerender_s, self._t_now
        inner.suspended = bool(self._awaiting)

    def _step(self, t_s: float, pose_e: np.ndarray) -> np.ndarray | None:
        """The next re-anchoring step (a frame shift of EKF 1's map frame), or None."""
        cfg = self.cfg
        if not np.any(self.T) or t_s - self._t_last_step < cfg.jump_interval_s:
            return None
        target = se2_compose(self.T, pose_e)
        d = target - pose_e
        d[2] = float(wrap_angle(d[2]))
        dxy, dth = math.hypot(d[0], d[1]), abs(d[2])
        f = min(1.0, cfg.max_jump_m / max(dxy, 1e-12), math.radians(cfg.max_jump_deg) / max(dth, 1e-12))
        if f >= 1.0:
            piece, self.T = self.T.copy(), np.zeros(3)
        else:
            z = pose_e + f * d
            piece = se2_compose(z, se2_inverse(pose_e))
            self.T = se2_compose(self.T, se2_inverse(piece))
        self._t_last_step = t_s
        self.frame_steps.append((t_s, f * dxy if f < 1.0 else dxy, math.degrees(f * dth if f < 1.0 else dth)))
        return piece

    def wait_idle(self) -> None:
        """Thread worker: wait until every handed-over keyframe is processed (its result is then
        applied at the next scan)."""
        if self._jobs is not None:
            self._jobs.join()

    def finish(self) -> None:
        """End of a run: wait for the worker and apply its remaining results (the re-anchoring
        steps still due go out with the next scans, if any)."""
        self.wait_idle()
        self._collect()

    def close(self) -> None:
        if self._thread is not None and self._jobs is not None:
            self._jobs.put(None)
            self._thread.join(timeout=5.0)
            self._thread = None
