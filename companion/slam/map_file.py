"""Maps on disk (adapter): the multi-layer SLAM map in the ROS ``map_server`` convention.

Per floor ``floor_<k>.pgm`` (8-bit binary PGM, trinary: 0 occupied, 254 free, 205 unknown; top
row = largest map y) and ``floor_<k>.yaml`` (``image``, ``resolution``, ``origin: [x, y, yaw]``
of the bottom-left cell's corner, ``negate``, ``occupied_thresh``, ``free_thresh``, ``mode``),
``k`` the floor number: the layer's rank by elevation (the altitude filter's floor index). An
index ``map_index.yaml`` lists the floors (number, layer id, elevation, files, scans) and the
keyframes (id, time, layer, map pose). Every file is written atomically (a temporary file in
the same directory, then ``os.replace``), the index last, so a reader never sees a partial file
and a killed writer leaves the previous map intact.

The passages between floors the companion learnt (:class:`companion.slam.passage_map.PassageMap`,
the map's ``passages``) go into ``passages.yaml`` (format ``floorhop-passages-1``), written
before the index, which names it (``passages: passages.yaml``): the configuration they were
learnt with and their raw evidence (per layer id the beam counts per cell, the evidence for the
slab over the top layer, the ceiling histograms, the vehicle's track), arrays as little-endian
zlib+base64 blobs (``{dtype, shape, zlib_base64}``). :func:`load_map` loads them back (layer ids
mapped to the loaded layers through the index's floors) as a frozen map on the loaded layers'
``passages``, so the planner gets the same holes; an index without ``passages`` (an older map)
loads with none, a broken passages file is refused like the other files.

:func:`load_map` reads an index back into a :class:`MultiLayerMap` (occupied cells at
``+loaded_logodds``, free at ``-loaded_logodds``) for a localisation-only flight, refusing a
broken file with a :class:`floorhop.errors.ConfigError` naming the file, line and reason.
Map frame: x north, y east (the companion's), poses (x, y, psi).
"""

from __future__ import annotations

import base64
import binascii
import logging
import os
import tempfile
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pydantic
import yaml

from companion.slam.multilayer_map import MultiLayerMap
from companion.slam.occupancy_grid import OccupancyGrid
from companion.slam.passage_map import N_CHANNELS, PassageConfig, PassageEvidence, PassageMap
from floorhop.errors import ConfigError

log = logging.getLogger(__name__)

INDEX_NAME = "map_index.yaml"
FORMAT = "floorhop-map-1"
PASSAGES_NAME = "passages.yaml"
PASSAGES_FORMAT = "floorhop-passages-1"
CHANNELS = ["open", "closed", "foot", "up"]  # the count channels, passage_map.OPEN, CLOSED, FOOT, UP
_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)  # libyaml: the blobs are long strings
_LOADER = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
_DTYPES = {"uint8": "u1", "uint16": "<u2", "int32": "<i4", "int64": "<i8", "float64": "<f8"}
_COUNT_DTYPES = ("uint8", "uint16", "int32")  # counts: the narrowest that holds them (faster to compress)
OCCUPIED_THRESH = 0.65
FREE_THRESH = 0.196


# ------------------------------------------------------------------------------ atomic writes
def write_atomic(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same directory and a rename."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise


def pgm_bytes(img: np.ndarray) -> bytes:
    img = np.asarray(img)
    if img.ndim != 2 or img.dtype != np.uint8:
        raise ValueError(f"pgm_bytes: need a 2-D uint8 image, got {img.dtype} {img.shape}")
    h, w = img.shape
    return f"P5\n# floorhop SLAM map layer\n{w} {h}\n255\n".encode() + np.ascontiguousarray(img).tobytes()


def read_pgm(path: Path) -> np.ndarray:
    """An 8-bit binary (P5) PGM as (H, W) uint8; ConfigError with the header line on a bad file."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the map image: {e.strerror or e}") from e
    tokens: list[tuple[bytes, int]] = []
    pos, line = 0, 1
    while len(tokens) < 4:
        while pos < len(data) and data[pos:pos + 1].isspace():
            line += data[pos:pos + 1] == b"\n"
            pos += 1
        if pos < len(data) and data[pos:pos + 1] == b"#":
            end = data.find(b"\n", pos)
            pos = len(data) if end < 0 else end
            continue
        start = pos
        while pos < len(data) and not data[pos:pos + 1].isspace() and data[pos:pos + 1] != b"#":
            pos += 1
        if start == pos:
            raise ConfigError(f"{path}: line {line}: truncated PGM header")
        tokens.append((data[start:pos], line))
    (magic, l0), (w, l1), (h, l2), (mx, l3) = tokens
    if magic != b"P5":
        raise ConfigError(f"{path}: line {l0}: not a binary PGM (magic {magic!r}, expected b'P5')")
    try:
        width, height, maxval = int(w), int(h), int(mx)
    except ValueError:
        raise ConfigError(f"{path}: line {l1}: PGM size/maximum must be integers, got {w!r} {h!r} {mx!r}") from None
    if width <= 0 or height <= 0:
        raise ConfigError(f"{path}: line {l1}: PGM size must be positive, got {width} x {height}")
    if maxval != 255:
        raise ConfigError(f"{path}: line {l3}: only 8-bit PGM maps (maximum 255) are supported, got {maxval}")
    body = data[pos + 1:pos + 1 + width * height]
    if len(body) != width * height:
        raise ConfigError(f"{path}: line {l3 + 1}: image data has {len(body)} bytes, {width} x {height} needs {width * height}")
    return np.frombuffer(body, dtype=np.uint8).reshape(height, width).copy()


# ------------------------------------------------------------------------------ saving
def floor_numbers(layers: MultiLayerMap) -> dict[int, int]:
    """Layer id -> floor number (rank by elevation, as the altitude filter's floor index)."""
    order = sorted(layers.layers, key=lambda l: l.elevation_m)
    return {l.id: k for k, l in enumerate(order)}


def save_map(directory: Path, layers: MultiLayerMap, keyframes=(), stamp_s: float | None = None,
             passages: PassageMap | None = None, write_passages: bool = True) -> list[Path]:
    """Write every non-empty layer, the passages (``passages``, default the map's own
    ``passages`` attribute; none: no file) and the index into ``directory`` (created). Returns
    the paths. ``write_passages`` False keeps the passages file written by an earlier save (the
    index names it if it exists): the passages are the slowest part, saved less often."""
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    nums = floor_numbers(layers)
    written, floors = [], []
    for layer in sorted(layers.layers, key=lambda l: nums[l.id]):
        g = layer.grid
        if g.shape[0] == 0:
            continue
        k = nums[layer.id]
        pgm, yml = d / f"floor_{k}.pgm", d / f"floor_{k}.yaml"
        write_atomic(pgm, pgm_bytes(g.to_pgm_array(OCCUPIED_THRESH, FREE_THRESH)))
        meta = {"image": pgm.name, "mode": "trinary", "resolution": float(g.resolution_m),
                "origin": [float(g.origin_xy_m[0]), float(g.origin_xy_m[1]), 0.0], "negate": 0,
                "occupied_thresh": OCCUPIED_THRESH, "free_thresh": FREE_THRESH}
        write_atomic(yml, yaml.safe_dump(meta, sort_keys=False).encode())
        written += [pgm, yml]
        floors.append({"floor": k, "layer": int(layer.id), "elevation_m": float(layer.elevation_m),
                       "yaml": yml.name, "scans": int(layer.scans)})
    index = {"format": FORMAT, "stamp_s": None if stamp_s is None else float(stamp_s),
             "resolution_m": float(layers.resolution_m), "floors": floors,
             "keyframes": [{"id": int(kf.id), "t_s": float(kf.t_s), "layer": int(kf.layer_id),
                            "pose": [float(v) for v in kf.pose_xy_psi]} for kf in keyframes]}
    passages = passages if passages is not None else getattr(layers, "passages", None)
    if passages is not None and write_passages:
        written.append(save_passages(d / PASSAGES_NAME, passages, layers, stamp_s))
        index["passages"] = PASSAGES_NAME
    elif passages is not None and (d / PASSAGES_NAME).exists():
        index["passages"] = PASSAGES_NAME
    write_atomic(d / INDEX_NAME, yaml.safe_dump(index, sort_keys=False).encode())
    written.append(d / INDEX_NAME)
    return written


# ------------------------------------------------------------------------------ passages
def _blob(a: np.ndarray, dtype: str) -> dict:
    a = np.ascontiguousarray(a, dtype=_DTYPES[dtype])
    return {"dtype": dtype, "shape": [int(v) for v in a.shape],
            "zlib_base64": base64.b64encode(zlib.compress(a.tobytes(), 1)).decode("ascii")}


def save_passages(path: Path, passages: PassageMap, layers: MultiLayerMap | None = None,
                  stamp_s: float | None = None) -> Path:
    """Write a passage map's evidence into ``path`` (atomic; format in the module docstring).
    ``layers``: the map, for each layer's floor number and elevation (informational; the loader
    checks the elevation against the index's)."""
    ev = passages.evidence()
    nums = floor_numbers(layers) if layers is not None else {}
    elev = {int(l.id): float(l.elevation_m) for l in layers.layers} if layers is not None else {}

    def grids(d):
        out = []
        for lid in sorted(d):
            origin, n = d[lid]
            e = {"layer": int(lid)}
            if lid in nums:
                e.update(floor=int(nums[lid]), elevation_m=elev[lid])
            top = int(n.max()) if n.size else 0
            dtype = "uint8" if top < 256 else "uint16" if top < 65536 else "int32"
            out.append({**e, "origin": [float(v) for v in origin], "counts": _blob(n, dtype)})
        return out

    doc = {"format": PASSAGES_FORMAT, "stamp_s": None if stamp_s is None else float(stamp_s),
           "config": ev.config.model_dump(), "beams_used": {k: int(v) for k, v in ev.beams_used.items()},
           "channels": CHANNELS, "layers": grids(ev.counts), "pending": grids(ev.pending),
           "ceilings": [{"layer": int(k), "hist": _blob(h, "int64")} for k, h in sorted(ev.ceiling_hist.items())],
           "track": _blob(ev.track.reshape(-1, 3), "float64")}
    path = Path(path)
    write_atomic(path, yaml.dump(doc, Dumper=_DUMPER, sort_keys=False).encode())
    return path


def _array(path, node, value: dict, key: str, dtypes: tuple[str, ...], ndim: int, *where) -> np.ndarray:
    """Decode one ``{dtype, shape, zlib_base64}`` blob (``dtype`` one of ``dtypes``); ConfigError
    with its line on a bad one."""
    b = value.get(key)
    if not isinstance(b, dict):
        raise ConfigError(f"{path}: line {_line(node, *where, key)}: '{key}' must be a mapping {{dtype, shape, zlib_base64}}, got {'missing' if b is None else type(b).__name__}")
    shape = b.get("shape")
    dtype = b.get("dtype")
    if dtype not in dtypes:
        raise ConfigError(f"{path}: line {_line(node, *where, key, 'dtype')}: '{key}': dtype must be one of {list(dtypes)}, got {dtype!r}")
    if not (isinstance(shape, list) and len(shape) == ndim and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in shape)):
        raise ConfigError(f"{path}: line {_line(node, *where, key, 'shape')}: '{key}': shape must be {ndim} non-negative integers, got {shape!r}")
    line = _line(node, *where, key, "zlib_base64")
    try:
        raw = zlib.decompress(base64.b64decode(str(b.get("zlib_base64", "")), validate=True))
    except (binascii.Error, zlib.error, ValueError) as e:
        raise ConfigError(f"{path}: line {line}: '{key}': data is not zlib+base64: {e}") from None
    want = int(np.prod(shape)) * np.dtype(_DTYPES[dtype]).itemsize
    if len(raw) != want:
        raise ConfigError(f"{path}: line {line}: '{key}': data has {len(raw)} bytes, shape {shape} {dtype} needs {want}")
    return np.frombuffer(raw, dtype=_DTYPES[dtype]).reshape(shape).astype(dtypes[-1])


def _layer_id(path, node, e, *where) -> int:
    lid = e.get("layer") if isinstance(e, dict) else None
    if isinstance(lid, bool) or not isinstance(lid, int):
        raise ConfigError(f"{path}: line {_line(node, *where)}: entry must be a mapping with an integer 'layer', got {e!r:.80}")
    return lid


def load_passages(path: Path, layer_map: dict[int, int] | None = None, elevations: dict[int, float] | None = None,
                  same_floor_m: float = 1.0) -> PassageMap:
    """A ``passages.yaml`` as a frozen :class:`PassageMap` (its saved configuration), layer ids
    renamed by ``layer_map`` (saved id -> the loaded layer's id; entries of other ids dropped,
    logged: a layer the index does not have, e.g. an empty one). ``elevations`` (saved id -> the
    index's elevation m): a layer saved more than ``same_floor_m`` away is refused (another map)."""
    path = Path(path)
    node, doc = _compose(path, _LOADER)
    if doc.get("format") != PASSAGES_FORMAT:
        raise ConfigError(f"{path}: line {_line(node, 'format')}: 'format' must be {PASSAGES_FORMAT!r}, got {doc.get('format')!r}")
    c = doc.get("config")
    if not isinstance(c, dict):
        raise ConfigError(f"{path}: line {_line(node, 'config')}: 'config' must be a mapping of the passage configuration")
    try:
        cfg = PassageConfig(**c)
    except pydantic.ValidationError as e:
        err = e.errors()[0]
        key = err["loc"][0] if err["loc"] else None
        raise ConfigError(f"{path}: line {_line(node, 'config', key)}: config.{key}: {err['msg']}") from None
    used = doc.get("beams_used")
    if not (isinstance(used, dict) and all(isinstance(v, int) and not isinstance(v, bool) and v >= 0 for v in used.values())):
        raise ConfigError(f"{path}: line {_line(node, 'beams_used')}: 'beams_used' must map open/closed/foot to counts")
    if doc.get("channels", CHANNELS) != CHANNELS:
        raise ConfigError(f"{path}: line {_line(node, 'channels')}: 'channels' must be {CHANNELS}, got {doc.get('channels')!r}")
    rename = (lambda lid: lid) if layer_map is None else layer_map.get

    def grids(key: str) -> dict:
        entries = doc.get(key) or []
        if not isinstance(entries, list):
            raise ConfigError(f"{path}: line {_line(node, key)}: '{key}' must be a list")
        out = {}
        for i, e in enumerate(entries):
            lid = _layer_id(path, node, e, key, i)
            o = e.get("origin")
            if not (isinstance(o, list) and len(o) == 2 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in o)):
                raise ConfigError(f"{path}: line {_line(node, key, i, 'origin')}: layer {lid}: 'origin' must be [north, east], got {o!r}")
            if max(abs(v / cfg.resolution_m - round(v / cfg.resolution_m)) for v in o) > 1e-6:
                raise ConfigError(f"{path}: line {_line(node, key, i, 'origin')}: layer {lid}: 'origin' {o} is not on the {cfg.resolution_m} m cells")
            n = _array(path, node, e, "counts", _COUNT_DTYPES, 3, key, i)
            if n.shape[0] != N_CHANNELS or (n.size and n.min() < 0):
                raise ConfigError(f"{path}: line {_line(node, key, i, 'counts')}: layer {lid}: counts must be {N_CHANNELS} channels of non-negative counts, got shape {list(n.shape)}")
            if elevations is not None and lid in elevations and "elevation_m" in e:
                el = _num(path, node, e, "elevation_m", key, i)
                if abs(el - elevations[lid]) >= same_floor_m:
                    raise ConfigError(f"{path}: line {_line(node, key, i, 'elevation_m')}: layer {lid} at {el} m, the index has it at {elevations[lid]} m: passages of another map")
            new = rename(lid)
            if new is None:
                log.warning("%s: %s of layer %d dropped: the map index has no such floor", path, key, lid)
                continue
            out[int(new)] = (np.array(o, float), n)
        return out

    counts, pending = grids("layers"), grids("pending")
    hists = {}
    ceilings = doc.get("ceilings") or []
    if not isinstance(ceilings, list):
        raise ConfigError(f"{path}: line {_line(node, 'ceilings')}: 'ceilings' must be a list")
    for i, e in enumerate(ceilings):
        lid = _layer_id(path, node, e, "ceilings", i)
        h = _array(path, node, e, "hist", ("int64",), 1, "ceilings", i)
        if rename(lid) is not None:
            hists[int(rename(lid))] = h
    track = _array(path, node, doc, "track", ("float64",), 2)
    try:
        return PassageMap.from_evidence(PassageEvidence(cfg, counts, pending, hists, track, dict(used)), frozen=True)
    except ValueError as e:
        raise ConfigError(f"{path}: line 1: inconsistent passage evidence: {e}") from None


# ------------------------------------------------------------------------------ loading
@dataclass
class LoadedMap:
    layers: MultiLayerMap
    keyframes: list[dict]
    floors: list[dict]
    passages: PassageMap | None = None  # also ``layers.passages`` (None: saved without)


def _compose(path: Path, loader=yaml.SafeLoader):
    """YAML node tree of a file (for line numbers) and its plain value."""
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read: {e.strerror or e}") from e
    try:
        node = yaml.compose(text, Loader=loader)
        value = yaml.load(text, Loader=loader)
    except yaml.YAMLError as e:
        mark = getattr(e, "problem_mark", None)
        where = f"line {mark.line + 1}: " if mark is not None else ""
        raise ConfigError(f"{path}: {where}not valid YAML: {getattr(e, 'problem', None) or e}") from None
    if not isinstance(value, dict) or node is None:
        raise ConfigError(f"{path}: line 1: expected a mapping at the top level")
    return node, value


def _line(node, *keys) -> int:
    """1-based line of the value at ``keys`` in a composed node (the nearest existing ancestor)."""
    cur = node
    for k in keys:
        nxt = None
        if isinstance(cur, yaml.MappingNode):
            for kn, vn in cur.value:
                if kn.value == k:
                    nxt = vn
                    break
        elif isinstance(cur, yaml.SequenceNode) and isinstance(k, int) and k < len(cur.value):
            nxt = cur.value[k]
        if nxt is None:
            break
        cur = nxt
    return cur.start_mark.line + 1


def _num(path, node, value: dict, key: str, *where, positive: bool = False) -> float:
    v = value.get(key)
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v) or (positive and v <= 0):
        what = "a positive number" if positive else "a finite number"
        got = "missing" if key not in value else repr(v)
        raise ConfigError(f"{path}: line {_line(node, *where, key)}: '{key}' must be {what}, got {got}")
    return float(v)


def load_floor_yaml(path: Path, loaded_logodds: float = 2.0) -> OccupancyGrid:
    """One ``floor_<k>.yaml`` (+ its image) as an OccupancyGrid."""
    path = Path(path)
    node, meta = _compose(path)
    res = _num(path, node, meta, "resolution", positive=True)
    o = meta.get("origin")
    if not (isinstance(o, list) and len(o) == 3 and all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in o)):
        raise ConfigError(f"{path}: line {_line(node, 'origin')}: 'origin' must be [x, y, yaw], got {o!r}")
    if abs(float(o[2])) > 1e-9:
        raise ConfigError(f"{path}: line {_line(node, 'origin')}: a rotated map origin (yaw {o[2]}) is not supported")
    occ = _num(path, node, meta, "occupied_thresh")
    free = _num(path, node, meta, "free_thresh")
    if not 0.0 <= free < occ <= 1.0:
        raise ConfigError(f"{path}: line {_line(node, 'free_thresh')}: need 0 <= free_thresh < occupied_thresh <= 1, got {free}, {occ}")
    neg = meta.get("negate", 0)
    if neg not in (0, 1) or isinstance(neg, bool):
        raise ConfigError(f"{path}: line {_line(node, 'negate')}: 'negate' must be 0 or 1, got {neg!r}")
    img_name = meta.get("image")
    if not isinstance(img_name, str) or not img_name:
        raise ConfigError(f"{path}: line {_line(node, 'image')}: 'image' must name the PGM file, got {img_name!r}")
    img = read_pgm(path.parent / img_name).astype(np.float64)
    p = img / 255.0 if neg else (255.0 - img) / 255.0  # map_server: occupancy from the pixel value
    g = OccupancyGrid(res)
    lo = np.zeros(img.shape, dtype=np.float32)
    lo[p > occ] = loaded_logodds
    lo[p < free] = -loaded_logodds
    g.log_odds = np.ascontiguousarray(np.flipud(lo))
    g.origin_xy_m = np.array([float(o[0]), float(o[1])])
    return g


def load_map(index_path: Path, same_floor_m: float = 1.0, loaded_logodds: float = 2.0) -> LoadedMap:
    """A saved map (``map_index.yaml`` or its directory) as layers for localisation."""
    p = Path(index_path)
    if p.is_dir():
        p = p / INDEX_NAME
    node, idx = _compose(p)
    if idx.get("format") != FORMAT:
        raise ConfigError(f"{p}: line {_line(node, 'format')}: 'format' must be {FORMAT!r}, got {idx.get('format')!r}")
    res = _num(p, node, idx, "resolution_m", positive=True)
    floors = idx.get("floors")
    if not isinstance(floors, list) or not floors:
        raise ConfigError(f"{p}: line {_line(node, 'floors')}: 'floors' must be a non-empty list")
    layers = MultiLayerMap(res, same_floor_m=same_floor_m)
    for i, f in enumerate(floors):
        if not isinstance(f, dict):
            raise ConfigError(f"{p}: line {_line(node, 'floors', i)}: a floor must be a mapping, got {f!r}")
        elev = _num(p, node, f, "elevation_m", "floors", i)
        name = f.get("yaml")
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{p}: line {_line(node, 'floors', i, 'yaml')}: floor {i}: 'yaml' must name the floor's file")
        g = load_floor_yaml(p.parent / name, loaded_logodds)
        if abs(g.resolution_m - res) > 1e-9:
            raise ConfigError(f"{p.parent / name}: line {1}: resolution {g.resolution_m} differs from the index's {res}")
        if layers.layer_at_elevation(elev) is not None:
            raise ConfigError(f"{p}: line {_line(node, 'floors', i, 'elevation_m')}: floor {i} at {elev} m is within {same_floor_m} m of another floor")
        layer = layers.add_layer(elev, g)
        layer.scans = int(f.get("scans", 0) or 0)
    kfs = idx.get("keyframes") or []
    if not isinstance(kfs, list):
        raise ConfigError(f"{p}: line {_line(node, 'keyframes')}: 'keyframes' must be a list")
    for i, k in enumerate(kfs):
        pose = k.get("pose") if isinstance(k, dict) else None
        if not (isinstance(pose, list) and len(pose) == 3 and all(isinstance(v, (int, float)) for v in pose)):
            raise ConfigError(f"{p}: line {_line(node, 'keyframes', i, 'pose')}: keyframe {i}: 'pose' must be [x, y, psi]")
    passages = None
    if idx.get("passages") is not None:  # (an older map has none)
        name = idx["passages"]
        if not isinstance(name, str) or not name:
            raise ConfigError(f"{p}: line {_line(node, 'passages')}: 'passages' must name the passages file, got {name!r}")
        ids, elev = {}, {}
        for i, (f, layer) in enumerate(zip(floors, layers.layers)):
            lid = f.get("layer")
            if isinstance(lid, bool) or not isinstance(lid, int) or lid in ids:
                raise ConfigError(f"{p}: line {_line(node, 'floors', i, 'layer')}: floor {i}: 'layer' must be a unique integer id, got {lid!r}")
            ids[lid], elev[lid] = layer.id, float(f["elevation_m"])
        passages = load_passages(p.parent / name, ids, elev, same_floor_m)
        layers.passages = passages
    return LoadedMap(layers, kfs, floors, passages)
