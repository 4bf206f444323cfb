"""Procedural grey-level textures of the simulated building (camera images, paper Sect. II-C / IV-D).

A texture is a function of its catalogue index, the building's seed and the texture coordinates
``(u_m, v_m)`` of a ray hit (``RayHits.u_m``/``v_m``: on a wall, distance along the wall and height
above the floor; on a horizontal surface, plan x north and y east; all in metres). Everything is
computed from integer hashes of (seed, index, cell) (:mod:`.texture_hash`), so the same index and
seed always give the same image, with no random state.

:func:`procedural_intensity` evaluates the families (:mod:`.texture_families`) at exact
coordinates. :func:`texture_intensity`, used for rendering, is the same texture on a 1 cm texel
lattice (each texel holds the procedural value at its centre), looked up in tiles computed on
demand and cached per (seed, index) (:mod:`.texture_tiles`): a camera frame costs one byte
lookup per pixel where the tiles it sees exist, and evaluates the rest (tiles are computed once
sampled often enough; far, grazing surfaces stay procedural). New tiles are evaluated as grids
(a tile's rows (T, 16, 1) against its columns (T, 1, 16), broadcast): the families are
elementwise, so every texel gets the value it gets alone, and what depends on ``u`` or ``v``
alone, and the hash chains of the value noise's lattice, are computed once per row, column or
lattice point (:func:`.texture_hash.value_noise`, :func:`.texture_hash.unit`).

The catalogue (:data:`TEXTURE_NAMES`) is fixed; building files name textures from it (or give the
index). Families:

- ``plain_k``: light, smooth wall paint (few corners).
- ``noise_k``: blotchy four-level noise, different everywhere (many corners, unique places).
- ``brick_k``: brick bond with mortar lines, each brick its own shade.
- ``poster_k``: one poster design repeated every 2-3 m along the wall (perceptual aliasing:
  two walls with the same ``poster_k``, or two stretches of one wall, look alike).
- ``gallery_k``: a different poster every 2-3 m (distinctive).
- ``door_k``: a closed door (frame, leaf, handle, room-number plate) every 1.5 m; the room
  numbers differ from door to door.
- ``sign_k``: high-contrast boards with two lines of glyphs, the same text repeated every 2.5 m,
  and a dado rail.
- ``floor_tile_k``, ``ceiling_panel_k``: floor tiles and suspended-ceiling panels with lights.
- ``concrete``, ``grass``, ``bark``, ``foliage``, ``roof``.

Feature density is tuned for ORB on a 376-px-wide, 90-degree image at 1-3 m (about 60-190 px per
metre): poster blocks are 8-17 cm, glyph strokes 5 cm.
"""

from __future__ import annotations

import numpy as np

from autopilot_sim.world.texture_families import FAMILY_FUNCS
from autopilot_sim.world.texture_hash import hash32
from autopilot_sim.world.texture_tiles import TextureTiles

_FAMILIES: tuple[tuple[str, int], ...] = (
    ("plain", 4),
    ("noise", 8),
    ("brick", 4),
    ("poster", 16),
    ("gallery", 8),
    ("door", 4),
    ("sign", 8),
    ("floor_tile", 4),
    ("ceiling_panel", 4),
    ("concrete", 1),
    ("grass", 1),
    ("bark", 1),
    ("foliage", 1),
    ("roof", 1),
)


def _catalogue() -> tuple[tuple[str, ...], np.ndarray, np.ndarray]:
    names, kinds, variants = [], [], []
    for kind_id, (family, n) in enumerate(_FAMILIES):
        for k in range(n):
            names.append(family if n == 1 else f"{family}_{k}")
            kinds.append(kind_id)
            variants.append(k)
    return tuple(names), np.array(kinds, dtype=np.int16), np.array(variants, dtype=np.int16)


TEXTURE_NAMES, _KIND, _VARIANT = _catalogue()
"""Texture names by catalogue index (``TEXTURE_NAMES[i]`` is the name of index ``i``)."""
TEXTURE_INDEX: dict[str, int] = {name: i for i, name in enumerate(TEXTURE_NAMES)}
FAMILY_NAMES: tuple[str, ...] = tuple(f for f, _ in _FAMILIES)


def texture_family(index: int) -> str:
    """Family name (``"poster"``, ``"door"``, ...) of a catalogue index."""
    return FAMILY_NAMES[int(_KIND[index])]


def resolve_texture(ref: str | int) -> int:
    """Catalogue index of a texture given by name or by index; ``KeyError`` if unknown."""
    if isinstance(ref, (int, np.integer)) and not isinstance(ref, bool):
        if 0 <= int(ref) < len(TEXTURE_NAMES):
            return int(ref)
        raise KeyError(ref)
    if isinstance(ref, str) and ref in TEXTURE_INDEX:
        return TEXTURE_INDEX[ref]
    raise KeyError(ref)


def _check(name: str, texture_index, u_m, v_m) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    idx = np.asarray(texture_index, dtype=np.int64).ravel()
    u = np.asarray(u_m, dtype=np.float64).ravel()
    v = np.asarray(v_m, dtype=np.float64).ravel()
    if not (idx.shape == u.shape == v.shape):
        raise ValueError(f"{name}: shapes differ: {idx.shape}, {u.shape}, {v.shape}")
    if np.any(idx >= len(TEXTURE_NAMES)):
        raise ValueError(f"{name}: index beyond the catalogue ({len(TEXTURE_NAMES)} textures)")
    return idx, u, v


def _family_grey(index: int, u: np.ndarray, v: np.ndarray, seed: int) -> np.ndarray:
    """Procedural grey level (uint8, flat) of one catalogue index at coordinates (m): ``u`` and
    ``v`` (K,), or any two broadcastable arrays (e.g. a tile's rows (T, 16, 1) and columns
    (T, 1, 16); the families are elementwise, so each point gets the value it gets alone), the
    result raveled in C order of the broadcast shape."""
    key = hash32(int(seed), int(index))
    val = FAMILY_FUNCS[int(_KIND[index])](key, int(_VARIANT[index]), u, v)
    val = np.array(val, dtype=np.float32)  # a copy: clipped in place (np.clip's wrapper costs
    np.maximum(val, np.float32(0.0), out=val)  # as much as a few thousand points; the same values)
    np.minimum(val, np.float32(255.0), out=val)
    grey = val.astype(np.uint8)
    shape = np.broadcast_shapes(np.shape(u), np.shape(v))
    return (grey if grey.shape == shape else np.broadcast_to(grey, shape)).ravel()


def procedural_intensity(texture_index, u_m, v_m, seed: int) -> np.ndarray:
    """Grey level (uint8, 0-255) of textures evaluated at the exact texture coordinates.

    ``texture_index`` (N,) catalogue indices (values < 0, "no surface", give 0), ``u_m``/``v_m``
    (N,) texture coordinates in metres, ``seed`` the building's seed.
    """
    idx, u, v = _check("procedural_intensity", texture_index, u_m, v_m)
    out = np.zeros(idx.shape, dtype=np.uint8)
    for t in np.unique(idx[idx >= 0]):
        sel = np.flatnonzero(idx == t)
        out[sel] = _family_grey(int(t), u[sel], v[sel], seed)
    return out


_TILES = TextureTiles(_family_grey, grid=True)  # a cache only: the values do not depend on it


def texture_intensity(texture_index, u_m, v_m, seed: int) -> np.ndarray:
    """Grey level (uint8, 0-255) of textures at texture coordinates, vectorised: the procedural
    value at the centre of the 1 cm texel holding each point (see module docstring).

    ``texture_index`` (N,) catalogue indices (values < 0, "no surface", give 0), ``u_m``/``v_m``
    (N,) texture coordinates in metres, ``seed`` the building's seed. Same index, coordinates and
    seed always give the same value.
    """
    ti = np.asarray(texture_index)
    if ti.dtype == np.int16 and ti.ndim == 1:  # as ray hits give them: no int64 copy
        u = np.asarray(u_m, dtype=np.float64).ravel()
        v = np.asarray(v_m, dtype=np.float64).ravel()
        if not (ti.shape == u.shape == v.shape):
            raise ValueError(f"texture_intensity: shapes differ: {ti.shape}, {u.shape}, {v.shape}")
        out = np.zeros(ti.shape, dtype=np.uint8)
        if not len(ti):
            return out
        hi = int(ti.max())
        if hi >= len(TEXTURE_NAMES):
            raise ValueError(f"texture_intensity: index beyond the catalogue ({len(TEXTURE_NAMES)} textures)")
        if hi < 0:
            return out
        code = ti
        if int(ti.min()) < -1:
            code = np.maximum(ti, -1)  # every "no surface" value as -1
    else:
        idx, u, v = _check("texture_intensity", texture_index, u_m, v_m)
        out = np.zeros(idx.shape, dtype=np.uint8)
        if not len(idx) or int(idx.max()) < 0:
            return out
        code = idx.astype(np.int16)
        code[idx < 0] = -1
    # the points grouped by texture: one radix sort (int8 codes: a single pass), then slices
    order = np.argsort(code.astype(np.int8) if len(TEXTURE_NAMES) < 127 else code, kind="stable")
    bounds = np.searchsorted(code.take(order), np.arange(len(TEXTURE_NAMES) + 1) - 0.5)
    us, vs = u.take(order), v.take(order)
    grey = np.zeros(len(code), dtype=np.uint8)
    for t in np.flatnonzero(bounds[1:] > bounds[:-1]):
        a, b = bounds[t], bounds[t + 1]
        grey[a:b] = _TILES.sample(int(t), seed, us[a:b], vs[a:b])
    out[order] = grey
    return out
