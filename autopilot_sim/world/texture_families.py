"""The procedural texture families (see :mod:`.textures` for the catalogue): each is
``f(key, variant, u, v) -> float32 grey level`` (0-255, unclipped) of texture coordinates
``(u_m, v_m)`` in metres, with ``key`` the hash of (building seed, catalogue index).

Feature density is tuned for ORB on a 376-px-wide, 90-degree image at 1-3 m (about 60-190 px per
metre): poster blocks are 8-17 cm, glyph strokes 5 cm.
"""

from __future__ import annotations

import numpy as np

from autopilot_sim.world.texture_hash import hash32 as _hash, unit as _unit, value_noise as _value_noise


def _in_box(x, y, x0, x1, y0, y1) -> np.ndarray:
    return (x >= x0) & (x < x1) & (y >= y0) & (y < y1)


def _wall_paint(key, u, v, level: float = 182.0) -> np.ndarray:
    return level + 14.0 * (_value_noise(key, u / 0.35, v / 0.35) - 0.5)


# ----------------------------------------------------------------------------------------------
# families: f(key, variant, u, v) -> float32 grey level (0-255); key = (seed, index) hash


def _plain(key, var, u, v):
    return _wall_paint(key, u, v, level=(172.0, 192.0, 150.0, 206.0)[var])


def _noise(key, var, u, v):
    scale = 0.28 + 0.05 * var
    n = 0.65 * _value_noise(key, u / scale, v / scale) + 0.35 * _value_noise(key + 1, u / (scale * 0.35), v / (scale * 0.35))
    level = np.minimum(np.maximum(np.floor((n - 0.2) * 6.0), 0), 3)
    return 45.0 + 62.0 * level


def _brick(key, var, u, v):
    w, h, m = 0.24 + 0.02 * var, 0.075 + 0.005 * var, 0.012
    row = np.floor(v / h)
    uu = u + (row % 2) * (w / 2)
    col = np.floor(uu / w)
    fu, fv = uu - col * w, v - row * h
    brick = 105.0 + 95.0 * _unit(key, col, row)
    return np.where((fu < m) | (fv < m), 70.0, brick)


def _poster_field(key, pu, pv, width, height, nbx, nby):
    """A poster of width x height (m) at local coords (pu, pv): frame plus a block mosaic."""
    inside = _in_box(pu, pv, 0.0, width, 0.0, height)
    border = 0.03
    bx = np.floor((pu - border) / ((width - 2 * border) / nbx))
    by = np.floor((pv - border) / ((height - 2 * border) / nby))
    level = np.floor(_unit(key, bx, by) * 4.0)
    blocks = 20.0 + 72.0 * level
    frame = ~_in_box(pu, pv, border, width - border, border, height - border)
    return inside, np.where(frame, 30.0, blocks)


def _poster(key, var, u, v):
    period = 2.2 + 0.3 * (var % 4)
    width, height = 0.6 + 0.1 * (var % 3), 0.85
    pu, pv = u - np.floor(u / period) * period - 0.4, v - 1.0
    inside, img = _poster_field(key, pu, pv, width, height, 5, 7)
    return np.where(inside, img, _wall_paint(key + 7, u, v))


def _gallery(key, var, u, v):
    period = 2.4 + 0.2 * (var % 3)
    k = np.floor(u / period)
    r1, r2, r3 = _unit(key, k, 1), _unit(key, k, 2), _unit(key, k, 3)
    width, height, bottom = 0.55 + 0.45 * r1, 0.6 + 0.5 * r2, 0.9 + 0.4 * r3
    pu, pv = u - k * period - 0.3, v - bottom
    inside, img = _poster_field(_hash(key, k), pu, pv, width, height, 4 + (r1 * 4).astype(int), 5 + (r2 * 4).astype(int))
    return np.where(inside, img, _wall_paint(key + 7, u, v, level=175.0))


def _glyphs(key, gu, gv, n_chars, cell):
    """Glyph-like 3x5 bitmaps: True where a stroke is (local coords, ``cell`` m per bit)."""
    cu = np.floor(gu / cell).astype(np.int64)
    cv = np.floor(gv / cell).astype(np.int64)
    char, col = cu // 4, cu % 4  # 3 bit columns + 1 column of spacing
    inside = (gu >= 0) & (gv >= 0) & (char < n_chars) & (col < 3) & (cv < 5)
    bits = _hash(key, char)
    bit = (bits >> (np.minimum(np.maximum(cv, 0), 4) * 3 + np.minimum(col, 2)).astype(np.uint64)) & np.uint64(1)
    return inside & (bit == 1)


def _door(key, var, u, v):
    period = 1.5
    k = np.floor(u / period)
    du = u - k * period
    leaf = _in_box(du, v, 0.3, 1.2, 0.0, 2.05)
    frame = _in_box(du, v, 0.24, 1.26, 0.0, 2.11) & ~leaf
    grain = 18.0 * (_value_noise(key, du / 0.05, v / 0.6) - 0.5)
    out = np.where(leaf, (120.0, 95.0, 150.0, 78.0)[var] + grain, _wall_paint(key + 7, u, v))
    out = np.where(frame, 40.0, out)
    out = np.where(_in_box(du, v, 1.04, 1.14, 0.95, 1.03), 22.0, out)  # handle
    plate = _in_box(du, v, 0.55, 0.95, 1.45, 1.62)
    text = _glyphs(_hash(key, k), du - 0.6, v - 1.48, 3, 0.025)
    out = np.where(plate, np.where(text, 25.0, 232.0), out)
    return np.where(_in_box(du, v, 0.3, 1.2, 0.0, 0.2), 60.0, out)  # kick plate


def _sign(key, var, u, v):
    period = 2.5
    du = u - np.floor(u / period) * period
    board = _in_box(du, v, 0.35, 1.85, 1.68, 2.36)
    text = _glyphs(key, du - 0.45, v - 2.07, 8, 0.045) | _glyphs(key + 1, du - 0.45, v - 1.76, 8, 0.045)
    out = _wall_paint(key + 7, u, v, level=176.0)
    out = np.where(_in_box(du, v, -1.0, 9.0, 0.9, 0.95), 60.0, out)  # dado rail
    return np.where(board, np.where(text, 240.0, 15.0), out)


def _floor_tile(key, var, u, v):
    s = (0.5, 0.4, 0.6, 0.3)[var]
    i, j = np.floor(u / s), np.floor(v / s)
    fu, fv = u - i * s, v - j * s
    tile = 120.0 + 80.0 * _unit(key, i, j) + 16.0 * (_value_noise(key + 3, u / 0.05, v / 0.05) - 0.5)
    return np.where((fu < 0.012) | (fv < 0.012), 75.0, tile)


def _ceiling_panel(key, var, u, v):
    s = 0.6
    i, j = np.floor(u / s), np.floor(v / s)
    fu, fv = u - i * s, v - j * s
    light = ((i + var) % 4 == 0) & ((j + 2 * var) % 3 == 0)
    panel = np.where(light, np.where(_in_box(fu, fv, 0.08, 0.52, 0.08, 0.52), 252.0, 160.0),
                     212.0 + 10.0 * (_value_noise(key, u / 0.04, v / 0.04) - 0.5))
    return np.where((fu < 0.03) | (fv < 0.03), 110.0, panel)


def _concrete(key, var, u, v):
    return 140.0 + 40.0 * (_value_noise(key, u / 0.5, v / 0.5) - 0.5) + 18.0 * (_value_noise(key + 1, u / 0.08, v / 0.08) - 0.5)


def _grass(key, var, u, v):
    return 95.0 + 80.0 * (_value_noise(key, u / 0.06, v / 0.06) - 0.5)


def _bark(key, var, u, v):
    return 70.0 + 60.0 * (_value_noise(key, u / 0.03, v / 0.3) - 0.5)


def _foliage(key, var, u, v):
    return 35.0 + 40.0 * np.floor(_value_noise(key, u / 0.15, v / 0.15) * 3.0)


def _roof(key, var, u, v):
    return 120.0 + 50.0 * (_value_noise(key, u / 0.08, v / 0.08) - 0.5)


FAMILY_FUNCS = (_plain, _noise, _brick, _poster, _gallery, _door, _sign, _floor_tile, _ceiling_panel,
          _concrete, _grass, _bark, _foliage, _roof)
