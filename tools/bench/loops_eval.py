"""Evaluation of the companion's online SLAM with and without loop closure on the carried flight
of :mod:`tools.bench.loops_route` (issue 6, "must show"). The truth is used here only, after the
runs, to MEASURE; the companion gets nothing but the simulated sensors and the known take-off
pose (``pipeline.start_*``: the operator's take-off spot), so its map frame is the building's and
no alignment is applied beyond that.

Metrics:

- :func:`trajectory_error`: ATE of the online pose (every matched scan's EKF 1 estimate, horizontal)
  and of the final keyframe poses (after the last optimisation), RMS and max, overall and per floor.
- :func:`closure_errors`: each accepted loop constraint (pose of keyframe j in keyframe i's frame)
  against the true relative pose of the two keyframes' times; *false* when it is off by more than
  ``FALSE_XY_M`` or ``FALSE_DEG``.
- :func:`wall_error`: per floor, the distance of every occupied cell of the floor's layer to the
  nearest true wall face at flight height (``Building.true_wall_segments``; the metric of
  ``tests/unit/test_online_slam.py``), mean and 90th percentile.
- :func:`shaft_alignment`: floors aligned in plan view. For each face of the stairwell shaft (the
  edges of the upper floor's slab hole, which the shaft's walls line), the occupied cells of each
  floor's layer within ``band_m`` of it (its ends left out) and nearer to it than to any other
  true wall face (the shaft wall's far side, seen from a room, is 0.15-0.2 m behind: a map a few
  cm off would otherwise mix the wall's two faces in one fit) are fitted with a line (total least
  squares): its offset along the face normal and its angle. Between the floors: the offset and
  angle differences and the worst plan displacement over the face, ``|d_off| + L/2 |sin d_angle|``;
  and the mean nearest-cell distance between the two floors' shaft-wall cells (symmetric); without
  the faces (a map too far off them), the same distance between all the floors' cells in the
  shaft's box plus ``box_margin_m`` (``box_chamfer_m``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from floorhop.geometry import se2_between, wrap_angle
from tools.bench.loops_route import FLIGHT_HEIGHT_M, _point_segment_distance

FALSE_XY_M = 0.3
FALSE_DEG = 5.0


def floor_of_layers(layers, elevations_m) -> dict[int, object]:
    """Floor index -> the layer at that floor's elevation (the one with most scans if several)."""
    out: dict[int, object] = {}
    for layer in layers:
        k = int(np.argmin([abs(layer.elevation_m - e) for e in elevations_m]))
        if abs(layer.elevation_m - elevations_m[k]) > 1.0:
            continue
        if k not in out or layer.scans > out[k].scans:
            out[k] = layer
    return out


@dataclass
class RenderedLayer:
    """A bare grid where a layer is expected (``grid``)."""

    grid: object


def occupied_cells(layer) -> np.ndarray:
    """Centres (N, 2) of the layer's occupied cells (map frame = building frame, m)."""
    g = layer.grid
    if g.shape[0] == 0:
        return np.zeros((0, 2))
    return g.cell_center_m(np.argwhere(g.occupied_mask())[:, ::-1])


def _stats(e: np.ndarray) -> dict:
    if len(e) == 0:
        return {"n": 0, "rms_m": math.nan, "max_m": math.nan, "mean_m": math.nan}
    return {"n": int(len(e)), "rms_m": float(np.sqrt(np.mean(e * e))), "max_m": float(np.max(e)), "mean_m": float(np.mean(e))}


def trajectory_error(rows: np.ndarray, truth_fn, building=None) -> dict:
    """``rows`` (K, >= 3): t_s, x_m, y_m (... floor index as the 5th column if present) against
    ``truth_fn(t) -> (positions (K, 3) NED, rpy (K, 3))``: horizontal error, overall and per true
    floor (the storey of the true elevation, with ``building``)."""
    p, rpy = truth_fn(rows[:, 0])
    e = np.hypot(rows[:, 1] - p[:, 0], rows[:, 2] - p[:, 1])
    out = {"all": _stats(e)}
    if rows.shape[1] >= 4:
        out["yaw_max_deg"] = float(np.degrees(np.max(np.abs(wrap_angle(rows[:, 3] - rpy[:, 2])))))
    if building is not None:
        fl = np.array([building.floor_index_at(float(-z)) for z in p[:, 2]])
        for k in sorted(set(fl.tolist())):
            out[f"floor{k}"] = _stats(e[fl == k])
    return out


def keyframe_rows(keyframes) -> np.ndarray:
    """(K, 4) t_s, x, y, psi of the keyframes' current poses."""
    if not keyframes:
        return np.zeros((0, 4))
    return np.array([(kf.t_s, *np.asarray(kf.pose_xy_psi, float)[:3]) for kf in keyframes])


@dataclass
class ClosureCheck:
    i: int
    j: int
    err_xy_m: float
    err_deg: float
    false: bool


def closure_errors(closures, keyframe_t_s: dict[int, float], truth_fn) -> list[ClosureCheck]:
    """Each closure ``(i, j, z_xy_psi)`` (pose of keyframe j in i's frame) against the true
    relative pose at the keyframes' times."""
    out = []
    for i, j, z in closures:
        p, rpy = truth_fn(np.array([keyframe_t_s[i], keyframe_t_s[j]]))
        ti = np.array([p[0, 0], p[0, 1], rpy[0, 2]])
        tj = np.array([p[1, 0], p[1, 1], rpy[1, 2]])
        zt = se2_between(ti, tj)
        d = se2_between(zt, np.asarray(z, float))
        exy, edeg = float(math.hypot(d[0], d[1])), float(abs(math.degrees(wrap_angle(d[2]))))
        out.append(ClosureCheck(int(i), int(j), exy, edeg, exy > FALSE_XY_M or edeg > FALSE_DEG))
    return out


def wall_error(layer, building, floor: int, height_m: float = FLIGHT_HEIGHT_M) -> dict:
    """Distance (m) of the layer's occupied cells to the nearest true wall face at ``height_m``."""
    cells = occupied_cells(layer)
    if len(cells) == 0:
        return {"cells": 0, "mean_m": math.nan, "p90_m": math.nan}
    d = _point_segment_distance(cells, building.true_wall_segments(floor, height_m=height_m))
    return {"cells": int(len(cells)), "mean_m": float(d.mean()), "p90_m": float(np.percentile(d, 90)),
            "over_10cm_share": float(np.mean(d > 0.10))}


def shaft_faces(building) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The plan edges (a, b) of every slab hole of the floors above the ground (the shaft walls),
    with the hole's centroid (a point inside the shaft)."""
    faces = []
    for f in building.floors:
        for h in f.holes:
            poly = np.asarray(h, float)
            c = poly.mean(0)
            for k in range(len(poly)):
                faces.append((poly[k], poly[(k + 1) % len(poly)], c))
    return faces


def _fit_face(cells: np.ndarray, a: np.ndarray, b: np.ndarray, inside: np.ndarray, band_m: float, behind_m: float,
              end_margin_m: float, min_cells: int, min_span: float, wall_segments: np.ndarray | None = None):
    """Fit of the cells lining the face a->b seen from the shaft (``inside``: a point of the
    shaft): within ``band_m`` in front of it or ``behind_m`` behind it, its ends left out, and
    (with ``wall_segments``, the floor's true wall faces) strictly nearer to this face than to any
    wall face off its line (so the wall's other face, seen from a corridor or a room, is not taken,
    nor a cell half-way between the two); None if fewer than ``min_cells`` or spanning less than
    ``min_span`` of the face."""
    u = (b - a) / np.linalg.norm(b - a)
    n = np.array([-u[1], u[0]])
    if (inside - a) @ n < 0:
        n = -n  # the normal points into the shaft
    L = float(np.linalg.norm(b - a))
    r = cells - a
    along, across = r @ u, r @ n
    sel = (across <= band_m) & (across >= -behind_m) & (along >= end_margin_m) & (along <= L - end_margin_m)
    if wall_segments is not None and len(wall_segments) and sel.any():
        ends = np.abs((wall_segments - a) @ n)  # (K, 2): the segments' ends off the face's line
        other = wall_segments[~np.all(ends < 0.01, axis=1)]
        if len(other):
            idx = np.flatnonzero(sel)
            sel[idx[np.abs(across[idx]) >= _point_segment_distance(cells[idx], other) - 1e-3]] = False
    if sel.sum() < min_cells or np.ptp(along[sel]) < min_span * (L - 2 * end_margin_m):
        return None, sel
    q = cells[sel]
    c = q.mean(0)
    _, _, vt = np.linalg.svd(q - c)
    d = vt[0] if vt[0] @ u >= 0 else -vt[0]
    ang = math.atan2(d @ n, d @ u)  # the fitted line's angle to the face
    mid = a + 0.5 * L * u
    # offset of the fitted line along the normal at the face's middle
    t = (mid - c) @ d
    off = float((c + t * d - a) @ n)
    return {"offset_m": off, "angle_deg": math.degrees(ang), "cells": int(sel.sum()), "length_m": L}, sel


def shaft_alignment(layers_by_floor: dict, building, band_m: float = 0.2, behind_m: float = 0.10,
                    end_margin_m: float = 0.15, min_cells: int = 8, min_span: float = 0.5, box_margin_m: float = 0.3) -> dict:
    """See the module docstring. Returns per face the fits on each floor and their differences,
    ``worst_m`` (largest plan displacement between the floors over the measured faces) and
    ``chamfer_m``."""
    floors = sorted(layers_by_floor)
    faces = shaft_faces(building)
    cells = {k: occupied_cells(layers_by_floor[k]) for k in floors}
    segs = {k: building.true_wall_segments(k, height_m=FLIGHT_HEIGHT_M) for k in floors}
    out = {"faces": [], "worst_m": math.nan, "chamfer_m": math.nan, "measured_faces": 0, "box_chamfer_m": math.nan,
           "box_cells": (0, 0)}
    shaft_cells = {k: [] for k in floors}
    worst = []
    for a, b, inside in faces:
        fits = {}
        for k in floors:
            fit, sel = _fit_face(cells[k], a, b, inside, band_m, behind_m, end_margin_m, min_cells, min_span, segs[k])
            fits[k] = fit
            shaft_cells[k].append(cells[k][sel])
        entry = {"a": a.tolist(), "b": b.tolist(), "fits": fits}
        if len(floors) >= 2 and all(fits[k] is not None for k in floors[:2]):
            f0, f1 = fits[floors[0]], fits[floors[1]]
            doff = f1["offset_m"] - f0["offset_m"]
            dang = f1["angle_deg"] - f0["angle_deg"]
            disp = abs(doff) + 0.5 * f0["length_m"] * abs(math.sin(math.radians(dang)))
            entry.update(d_offset_m=doff, d_angle_deg=dang, displacement_m=disp)
            worst.append(disp)
        out["faces"].append(entry)
    out["measured_faces"] = len(worst)
    if worst:
        out["worst_m"] = float(max(worst))
    if len(floors) >= 2 and faces:
        # truth-free fallback: the two floors' cells in the shaft's box (plus a margin), wherever
        # the faces were mapped
        pts = np.array([p for a, b, _ in faces for p in (a, b)])
        lo, hi = pts.min(0) - box_margin_m, pts.max(0) + box_margin_m
        box = [cells[k][np.all((cells[k] >= lo) & (cells[k] <= hi), axis=1)] for k in floors[:2]]
        if len(box[0]) and len(box[1]):
            out["box_chamfer_m"] = float(0.5 * (cKDTree(box[0]).query(box[1])[0].mean() + cKDTree(box[1]).query(box[0])[0].mean()))
            out["box_cells"] = (int(len(box[0])), int(len(box[1])))
    if len(floors) >= 2:
        c0 = np.concatenate(shaft_cells[floors[0]]) if shaft_cells[floors[0]] else np.zeros((0, 2))
        c1 = np.concatenate(shaft_cells[floors[1]]) if shaft_cells[floors[1]] else np.zeros((0, 2))
        if len(c0) and len(c1):
            d01 = cKDTree(c0).query(c1)[0]
            d10 = cKDTree(c1).query(c0)[0]
            out["chamfer_m"] = float(0.5 * (d01.mean() + d10.mean()))
    return out


def replay_optimisers(graph, first_pose, keyframe_t_s: dict[int, float], truth_fn, clock,
                      optimisers=("isam2", "contraction"), iterations: int = 3) -> dict:
    """The pose graph of one closure run (``graph``: a ``companion.slam.pose_graph.PoseGraph``
    with its ``order``, ``floor`` and ``edges``) rebuilt node by node into a fresh graph per
    optimiser, each loop edge added when its newer node arrives: the same keyframes and the
    same closures, so the optimisers are compared on equal terms. Per optimiser: the time of
    each update that took a closure (``clock`` seconds) and the keyframe ATE against truth after
    the last update (and with no closure at all, the odometry chain: ``chain``)."""
    from companion.slam.pose_graph import PoseGraph

    odo = {e.j: e for e in graph.edges if not e.loop}
    loops: dict[int, list] = {}
    for e in graph.edges:
        if e.loop:
            loops.setdefault(max(e.i, e.j), []).append(e)
    out = {}
    for name in (*optimisers, "chain"):
        g = PoseGraph(name if name != "chain" else "contraction")
        times = []
        for n, k in enumerate(graph.order):
            if n == 0:
                g.add_node(k, np.asarray(first_pose, float), graph.floor.get(k, 0))
            else:
                e = odo[k]
                g.extend_with_odometry(k, e.z, e.cov, graph.floor.get(k, 0))
            ls = loops.get(k, []) if name != "chain" else []
            if ls:
                t0 = clock()
                for e in ls:
                    g.add_loop(e.i, e.j, e.z, e.cov)
                g.update(iterations)
                times.append(clock() - t0)
            else:
                g.update()
        keys = [k for k in graph.order if k in keyframe_t_s]
        rows = np.array([(keyframe_t_s[k], *g.poses[k]) for k in keys]).reshape(-1, 4)
        out[name] = {"closure_update_s": times, "ate": trajectory_error(rows, truth_fn) if len(rows) else None}
    return out
