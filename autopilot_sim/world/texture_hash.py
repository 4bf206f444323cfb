"""Integer hashing and value noise for the procedural textures (:mod:`.textures`): everything is a
function of integer keys, so the same keys always give the same numbers, with no random state.

Hashes are 32-bit (murmur3's finaliser), chained over the keys, modulo 2^32 with the wrap-around
explicit: scalar keys are hashed with Python integers (masked to 32 bits), array keys with
uint32 arrays, whose arithmetic wraps modulo 2^32 by definition (numpy warns about overflow only
for its scalar types, which never occur here). All scalars give a Python int, anything with an
array a uint32 array.
"""

from __future__ import annotations

import numpy as np

_MASK = 0xFFFFFFFF
_M1, _M2, _GOLD = 0x85EBCA6B, 0xC2B2AE35, 0x9E3779B1
_SEED0, _ADD = 0x6A09E667, 0x7F4A7C15


def _fmix_int(h: int) -> int:
    h ^= h >> 16
    h = (h * _M1) & _MASK
    h ^= h >> 13
    h = (h * _M2) & _MASK
    return h ^ (h >> 16)


def fmix32(h):
    """murmur3's 32-bit finaliser (a bijection with good avalanche): Python int (below 2^32) or
    uint32 array, modulo 2^32."""
    if isinstance(h, int):
        return _fmix_int(h)
    h = h ^ (h >> 16)
    h *= np.uint32(_M1)
    h ^= h >> 13
    h *= np.uint32(_M2)
    h ^= h >> 16
    return h


def _as_key(k):
    """A key as a Python int (scalars, taken modulo 2^32) or a uint32 array (modulo 2^32)."""
    a = np.asarray(k)
    if a.ndim == 0:
        return int(a) & _MASK
    if a.dtype.kind == "f":
        a = a.astype(np.int64)  # (float -> unsigned is undefined for negative values)
    if a.dtype != np.uint32:
        a = a.astype(np.uint32)  # integer -> uint32 wraps modulo 2^32 (two's complement)
    return a


def hash_round(h, k):
    """One chaining step: ``fmix32((h ^ k) * GOLD + ADD)`` modulo 2^32 (``h`` a hash, ``k`` a key)."""
    k = _as_key(k)
    if isinstance(h, int) and isinstance(k, int):
        return _fmix_int((((h ^ k) * _GOLD) + _ADD) & _MASK)
    x = np.bitwise_xor(h, k, dtype=np.uint32)
    x *= np.uint32(_GOLD)
    x += np.uint32(_ADD)
    return fmix32(x)


def hash32(*keys):
    """Hash of integer arrays/scalars (broadcast; taken modulo 2^32): a value below 2^32."""
    h = _SEED0
    for k in keys:
        h = hash_round(h, k)
    return h


def _to_unit(h) -> np.ndarray:
    return np.asarray(h, dtype=np.uint32).astype(np.float32) * np.float32(2.0**-32)


def unit(*keys) -> np.ndarray:
    """Deterministic pseudo-random numbers in [0, 1) from integer keys. When the last two keys
    are the rows (T, R, 1) and columns (T, 1, C) of T grids and the others scalars, the values
    are gathered from each grid's small lattice (the same values)."""
    if len(keys) >= 2 and _is_grid(keys[-2], keys[-1]) and all(np.ndim(k) == 0 for k in keys[:-2]):
        h = hash32(*keys[:-2]) if len(keys) > 2 else _SEED0
        got = _grid_lattice(h, keys[-2], keys[-1], 1)
        if got is not None:
            return got[0]
    return _to_unit(hash32(*keys))


def _is_grid(x, y) -> bool:
    """``x`` (T, R, 1) and ``y`` (T, 1, C): rows and columns of T grids (texture tiles)."""
    return (isinstance(x, np.ndarray) and isinstance(y, np.ndarray) and x.ndim == 3 and y.ndim == 3
            and x.shape[2] == 1 and y.shape[1] == 1 and x.shape[0] == y.shape[0])


def _grid_lattice(h: int, xk: np.ndarray, yk: np.ndarray, corners: int):
    """``unit`` of (h-chained) keys ``xk`` (T, R, 1) and ``yk`` (T, 1, C) on T grids (integer
    arrays or floored floats), from a small lattice per grid: the lattice points each grid spans
    (and one more per axis when ``corners`` is 4), hashed once each and gathered, the same numbers
    as hashing every point: ``corners`` 1 gives ``(n,)``, 4 the value-noise corners ``(n00, n10,
    n01, n11)`` of (x, y), (x + 1, y), (x, y + 1), (x + 1, y + 1). None when the lattices would
    not be small."""
    # as _as_key converts them (floats through int64; integer -> uint32 is modulo 2^32 either way)
    xl, yl = xk.astype(np.int64), yk.astype(np.int64)
    x0, y0 = xl.min(axis=1, keepdims=True), yl.min(axis=2, keepdims=True)
    ox, oy = xl - x0, yl - y0
    extra = 1 if corners == 4 else 0
    nx, ny = int(ox.max()) + 1 + extra, int(oy.max()) + 1 + extra
    t, r, c = xk.shape[0], xk.shape[1], yk.shape[2]
    if nx * ny * 4 > r * c:
        return None
    lx = (x0 + np.arange(nx, dtype=np.int64)[None, :, None]).astype(np.uint32)  # (T, nx, 1)
    ly = (y0 + np.arange(ny, dtype=np.int64)[None, None, :]).astype(np.uint32)  # (T, 1, ny)
    lattice = _to_unit(hash_round(hash_round(h, lx), ly)).ravel()  # (T, nx, ny)
    at = (np.arange(t, dtype=np.int64)[:, None, None] * (nx * ny) + ox * ny) + oy  # (T, R, C)
    if corners == 1:
        return (lattice.take(at),)
    n00 = lattice.take(at)
    at += ny
    n10 = lattice.take(at)
    at += 1
    n11 = lattice.take(at)
    at -= ny
    n01 = lattice.take(at)
    return n00, n10, n01, n11


def value_noise(key, x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """Smooth value noise in [0, 1) on the unit lattice of (x, y): the corner values are
    ``unit(key, xi, yi)``, the four corners sharing their first chaining steps. On grids
    (``x`` (T, R, 1), ``y`` (T, 1, C)) the corner values are gathered from each grid's lattice
    (the same values)."""
    xf, yf = np.floor(x), np.floor(y)
    fx, fy = (x - xf).astype(np.float32), (y - yf).astype(np.float32)
    sx, sy = fx * fx * (3 - 2 * fx), fy * fy * (3 - 2 * fy)
    hk = hash_round(_SEED0, key)
    corners = _grid_lattice(hk, xf, yf, 4) if _is_grid(xf, yf) and isinstance(hk, int) else None
    if corners is not None:
        n00, n10, n01, n11 = corners
    else:
        xi, yi = _as_key(xf), _as_key(yf)  # uint32: xi + 1 wraps as the key would
        h0, h1 = hash_round(hk, xi), hash_round(hk, xi + np.uint32(1))
        yj = yi + np.uint32(1)
        n00, n10 = _to_unit(hash_round(h0, yi)), _to_unit(hash_round(h1, yi))
        n01, n11 = _to_unit(hash_round(h0, yj)), _to_unit(hash_round(h1, yj))
    a = n00 + (n10 - n00) * sx
    b = n01 + (n11 - n01) * sx
    return a + (b - a) * sy
