"""The configuration space of the companion's own map (paper Sect. II-E: planning on the map SLAM
builds, one layer per floor), for the path-planning server.

:func:`snapshot_layers` copies the multi-layer map's log-odds grids (cheap: call it on the thread
that owns the map, then plan on the copy in any thread); :func:`floor_maps` turns a snapshot into
:class:`~companion.planning.configuration_space.FloorMap` layers and :func:`build_cspace` into a
:class:`~companion.planning.configuration_space.ConfigurationSpace`.

What the map does not know, configuration supplies:

- unknown cells (never observed, log-odds exactly 0) are free or occupied per
  ``cspace.unknown_is_free`` (default free: a mission into a part of the building not yet seen is
  planned optimistically and replanned when the map shows the path blocked);
- the grids are padded by ``pad_m`` of unknown cells around the map and around the points the
  caller must cover (the start and the goal), so a goal beyond the mapped area is a query in
  unknown space, not outside the configuration space;
- the ceiling height of a floor (``ceiling_height_m``, capped by the next layer's elevation);
  the slabs' holes, though, are measured: see below.

Passages between floors (the stairwell and atrium holes, the only ways from one floor's band
to the next): what the companion learnt from its own sensors, never from the world file. The
map's ``passages`` (:class:`companion.slam.passage_map.PassageMap`, attached by
:func:`~companion.slam.passage_map.passage_map_of` and fed by the pipeline with the mirror beams
that went through a floor's plane and with the vehicle's own track) gives each layer above
another its :attr:`FloorMap.passage` (the cells seen open: the vehicle keeps
``cspace.passage_margin_m`` from their edge) and :attr:`FloorMap.passage_centres` (where the
vehicle's centre itself crossed the floor's plane, or where the up beams saw through the slab
with no slab seen within the vehicle's radius: passable without that margin), at the layers'
current elevations. A layer with nothing learnt has no passage, so a cross-floor query before
the vehicle has been up or down (or seen through a hole) has no path; the lowest floor never
has one.

The floor above the top layer, before it has a layer (a first climb): the passage map keeps the
up beams that went through the slab over the top floor (:meth:`PassageMap.above_top`: the slab's
underside from the up beams' ceiling, the cells seen through). When a query must reach above
that underside, :func:`floor_maps` adds a *provisional* floor ``provisional_slab_m`` over it
(lowered to keep the goal in its flight band, never below the underside), all unknown (free per
``cspace.unknown_is_free``), its passage the cells seen through; the top layer's ceiling is
then the underside. Without that evidence (never under a hole) no floor is added: no path. One climb through a stairwell leaves a narrow learnt passage (about the
vehicle's width); on the companion's map it costs no more planning time than the true hole
would (docs/BENCHMARKS.md, "Cross-floor planning on the companion's own map": the unknown space counted free dominates).

Clearance (issue 7): the hard configuration space keeps ``cspace.radius_m + cspace.margin_m``
(0.35 + 0.05 m) from the map's obstacles, so a 1 m door (0.5 m half-width) stays open; the
clearance the vehicle should keep where there is room (up to ``+ cspace.preferred_margin_m``,
0.6 m) is a path cost (:meth:`ConfigurationSpace.segments_cost`) the planner minimises, not a
second, narrower search space (``planning_margin_m`` 0: a search space with the doors closed
found long detours round them).

Frames: the SLAM grids are (north, east) with columns along north and rows along east, as
:class:`FloorMap` expects; elevation up from the take-off floor. Pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from companion.planning.configuration_space import ConfigurationSpace, CSpaceConfig, FloorMap
from companion.slam.passage_map import PassageLayer
from floorhop.config import Section, param


class MapPlanningConfig(Section):
    """How the companion's map becomes the planner's configuration space."""

    ceiling_height_m: float = param(2.8, "ceiling height assumed above every floor (the map does not measure it)", "m", ge=1.0, le=20.0)
    pad_m: float = param(2.0, "unknown border added around the map and around the start and goal", "m", ge=0.0, le=50.0)
    planning_margin_m: float = param(0.0, "extra clearance of a first search space (a door narrower than it is closed there: a detour round it wins); 0: one search, clearance kept by cspace.preferred_margin_m's cost", "m", ge=0.0, le=2.0)
    vertical_slack_m: float = param(0.3, "a same-floor query flies within this of the start's and goal's heights (0: the whole flight band)", "m", ge=0.0, le=10.0)
    provisional_slab_m: float = param(0.5, "slab thickness assumed for a floor above the map seen only from below (its elevation over the slab's underside)", "m", ge=0.0, le=3.0)
    # hard clearance 0.35 + 0.05 m (a 1 m door, 0.5 m half-width, stays open), and up to 0.6 m kept where there is room
    cspace: CSpaceConfig = CSpaceConfig(unknown_is_free=True, margin_m=0.05, preferred_margin_m=0.2)


@dataclass(frozen=True)
class LayerSnapshot:
    """A copy of one map layer: ``log_odds`` (rows = east, cols = north), its cell (0, 0) corner
    ``origin_xy_m`` (north, east), cell size, and the floor's elevation (m, up); ``passage``: the
    holes learnt in its slab (own grid), if any."""

    layer_id: int
    elevation_m: float
    log_odds: np.ndarray
    origin_xy_m: np.ndarray
    resolution_m: float
    clamp_logodds: float
    passage: PassageLayer | None = None
    above: "SlabAbove | None" = None


@dataclass(frozen=True)
class SlabAbove:
    """The slab over the top layer while the floor above has no layer: its underside's elevation
    (m up, from the up beams) and the passage seen through it from below (None: none seen)."""

    underside_m: float
    passage: PassageLayer | None


def snapshot_layers(mlmap, passages=None) -> list[LayerSnapshot]:
    """Copies of every layer of a :class:`companion.slam.multilayer_map.MultiLayerMap`, with the
    passages of ``passages`` (default: the map's own ``passages`` attribute, see
    :func:`companion.slam.passage_map.passage_map_of`; None: no passage) at the layers'
    current elevations."""
    passages = passages if passages is not None else getattr(mlmap, "passages", None)
    learnt, above, top = {}, None, None
    floors = [(int(l.id), float(l.elevation_m)) for l in mlmap.layers]
    if passages is not None:
        learnt = passages.snapshot(floors)
        slab = passages.above_top(floors) if floors and hasattr(passages, "above_top") else None
        if slab is not None:
            above, top = SlabAbove(*slab), max(floors, key=lambda f: f[1])[0]
    out = []
    for layer in mlmap.layers:
        g = layer.grid
        out.append(LayerSnapshot(int(layer.id), float(layer.elevation_m), np.array(g.log_odds, np.float32, copy=True),
                                 np.array(g.origin_xy_m, float, copy=True), float(g.resolution_m), float(g.clamp_logodds),
                                 learnt.get(int(layer.id)), above if int(layer.id) == top else None))
    return out


def _passage_on(p: PassageLayer, mask: np.ndarray, lo: np.ndarray, res: float, shape: tuple[int, int]) -> np.ndarray:
    """A passage mask resampled (nearest cell) onto the common grid (corner ``lo``, ``shape``)."""
    out = np.zeros(shape, bool)
    if not mask.any():
        return out
    # only the window of the common grid the passage grid covers
    pr, pc = mask.shape
    c0, r0 = (max(0, int(np.floor(v))) for v in (p.origin_xy_m - lo) / res)
    c1, r1 = (int(np.ceil(v)) for v in (p.origin_xy_m + np.array([pc, pr]) * p.resolution_m - lo) / res)
    c1, r1 = min(c1, shape[1]), min(r1, shape[0])
    if c1 <= c0 or r1 <= r0:
        return out
    centres = lo + (np.stack(np.meshgrid(np.arange(c0, c1), np.arange(r0, r1)), axis=-1) + 0.5) * res
    c = np.floor((centres - p.origin_xy_m) / p.resolution_m).astype(np.int64)
    ok = (c[..., 0] >= 0) & (c[..., 0] < pc) & (c[..., 1] >= 0) & (c[..., 1] < pr)
    win = np.zeros(ok.shape, bool)
    win[ok] = mask[c[ok][:, 1], c[ok][:, 0]]
    out[r0:r1, c0:c1] = win
    return out


def occupancy_probability(log_odds: np.ndarray, clamp: float) -> np.ndarray:
    """Occupancy probability per cell, -1 where nothing was observed (log-odds exactly 0)."""
    l = np.clip(np.asarray(log_odds, np.float64), -clamp, clamp)
    p = 1.0 / (1.0 + np.exp(-l))
    p[l == 0.0] = -1.0
    return p


def floor_maps(snaps: list[LayerSnapshot], cfg: MapPlanningConfig | None = None,
               cover_xy_m: np.ndarray | None = None, goal_up_m: float | None = None) -> list[FloorMap]:
    """One :class:`FloorMap` per layer (sorted by elevation), all on one padded common extent that
    contains every layer and ``cover_xy_m`` (N, 2) (north, east) with ``pad_m`` to spare, with
    the layer's learnt passage (not the lowest floor's) resampled onto it. With no
    layer (or only empty grids) a single unknown floor at elevation 0 covering ``cover_xy_m``;
    an empty layer among others (opened during a climb, nothing integrated yet) is all unknown.
    With ``goal_up_m`` (m up) above the underside of the slab the top layer's up beams saw
    (:class:`SlabAbove`), a provisional unknown floor over it (see the module docstring)."""
    cfg = cfg or MapPlanningConfig()
    # an empty layer (just opened: nothing integrated while climbing) is a floor all unknown
    snaps = sorted(snaps, key=lambda s: s.elevation_m) if any(s.log_odds.size for s in snaps) else []
    res = min((s.resolution_m for s in snaps), default=0.05)
    pts = [] if cover_xy_m is None else [np.asarray(cover_xy_m, float).reshape(-1, 2)]
    for s in snaps:
        if not s.log_odds.size:
            continue
        rows, cols = s.log_odds.shape
        pts.append(np.array([s.origin_xy_m, s.origin_xy_m + np.array([cols, rows]) * s.resolution_m]))
    if not pts:
        raise ValueError("floor_maps: no map layer and nothing to cover")
    allp = np.concatenate(pts)
    lo = np.floor((allp.min(axis=0) - cfg.pad_m) / res) * res
    hi = np.ceil((allp.max(axis=0) + cfg.pad_m) / res) * res
    shape = tuple(int(round(v)) for v in ((hi - lo) / res)[::-1])  # (rows, cols)
    if not snaps:
        return [FloorMap(0.0, cfg.ceiling_height_m, np.full(shape, -1.0), lo, res)]
    out = []
    for k, s in enumerate(snaps):
        occ = np.full(shape, -1.0)
        p = occupancy_probability(s.log_odds, s.clamp_logodds)
        if not s.log_odds.size:
            pass
        elif abs(s.resolution_m - res) < 1e-9:
            c0, r0 = (int(round(v)) for v in (s.origin_xy_m - lo) / res)
            occ[r0:r0 + p.shape[0], c0:c0 + p.shape[1]] = p
        else:  # a coarser layer: nearest-cell resampling onto the common grid
            centres = lo + (np.stack(np.meshgrid(np.arange(shape[1]), np.arange(shape[0])), axis=-1) + 0.5) * res
            c = np.floor((centres - s.origin_xy_m) / s.resolution_m).astype(np.int64)
            ok = (c[..., 0] >= 0) & (c[..., 0] < p.shape[1]) & (c[..., 1] >= 0) & (c[..., 1] < p.shape[0])
            occ[ok] = p[c[ok][:, 1], c[ok][:, 0]]
        ceiling = cfg.ceiling_height_m
        if k + 1 < len(snaps):
            ceiling = min(ceiling, snaps[k + 1].elevation_m - s.elevation_m)
        hole = centres = None
        if s.passage is not None and k > 0:
            hole = _passage_on(s.passage, s.passage.hole, lo, res, shape)
            centres = _passage_on(s.passage, s.passage.centres, lo, res, shape)
        out.append(FloorMap(s.elevation_m, ceiling, occ, lo.copy(), res, hole, centres))
    top = snaps[-1]
    if goal_up_m is not None and top.above is not None and float(goal_up_m) > top.above.underside_m:
        out.append(_provisional_floor(top, out[-1], cfg, float(goal_up_m), lo, res, shape))
    return out


def _provisional_floor(top: LayerSnapshot, top_map: FloorMap, cfg: MapPlanningConfig, goal_up_m: float,
                       lo: np.ndarray, res: float, shape: tuple[int, int]) -> FloorMap:
    """The floor over ``top``'s slab (no layer yet), all unknown, with the passage seen from
    below; caps ``top_map``'s ceiling at the slab's underside."""
    c = top.above.underside_m
    cs = cfg.cspace
    elevation = max(c, min(c + cfg.provisional_slab_m, goal_up_m - cs.min_height_m - 0.05))
    ceiling = max(cfg.ceiling_height_m, goal_up_m - elevation + cs.ceiling_margin_m + 0.1)
    top_map.ceiling_height_m = min(top_map.ceiling_height_m, c - top.elevation_m)
    hole = centres = None
    p = top.above.passage
    if p is not None:
        hole = _passage_on(p, p.hole, lo, res, shape)
        centres = _passage_on(p, p.centres, lo, res, shape)
    return FloorMap(elevation, ceiling, np.full(shape, -1.0), lo.copy(), res, hole, centres)


def build_cspace(snaps: list[LayerSnapshot], cfg: MapPlanningConfig | None = None,
                 cover_xy_m: np.ndarray | None = None, heights_up_m: tuple[float, float] | None = None,
                 extra_margin_m: float = 0.0) -> ConfigurationSpace:
    """The configuration space of a map snapshot (see :func:`floor_maps`). With ``heights_up_m``
    (the lowest and highest height, m up, a query must reach) on one floor, only that floor, with
    its flight band narrowed to those heights -+ ``vertical_slack_m`` (never wider than the
    configured band): paths stay level instead of wandering through the whole band; above the
    top layer's slab, a provisional floor (:func:`floor_maps`).
    ``extra_margin_m`` is added to the obstacle clearance (``planning_margin_m``: the search space)."""
    cfg = cfg or MapPlanningConfig()
    floors = floor_maps(snaps, cfg, cover_xy_m, None if heights_up_m is None else max(heights_up_m))
    cs_cfg = cfg.cspace
    if extra_margin_m > 0:
        cs_cfg = cs_cfg.model_copy(update={"margin_m": cs_cfg.margin_m + float(extra_margin_m)})
    if heights_up_m is not None and cfg.vertical_slack_m > 0:
        lo, hi = float(min(heights_up_m)), float(max(heights_up_m))
        elev = np.array([f.elevation_m for f in floors])
        k_lo, k_hi = (int(max(0, np.searchsorted(elev, h + cs_cfg.min_height_m, side="right") - 1)) for h in (lo, hi))
        if k_lo == k_hi:
            f = floors[k_lo]
            band_lo = max(cs_cfg.min_height_m, lo - f.elevation_m - cfg.vertical_slack_m)
            band_hi = min(f.ceiling_height_m - cs_cfg.ceiling_margin_m, hi - f.elevation_m + cfg.vertical_slack_m)
            if band_hi > band_lo + 0.1:
                cs_cfg = cs_cfg.model_copy(update={"min_height_m": band_lo, "ceiling_margin_m": f.ceiling_height_m - band_hi})
                floors = [f]
    return ConfigurationSpace(floors, cs_cfg)
