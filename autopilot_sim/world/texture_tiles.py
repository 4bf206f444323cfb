"""Textures sampled on a texel lattice, from tiles computed on demand and kept (camera rendering,
paper Sect. II-C): where a frame has many pixels per tile, it looks up one byte per pixel instead
of evaluating the procedural texture (several hashes per pixel).

Texel size ``TEXEL_M`` (1 cm, about a camera pixel at 2 m); texel ``(i, j)`` covers
``u`` in ``[i, i + 1) * TEXEL_M`` and ``v`` likewise, and holds the procedural grey level at its
centre. Tiles are ``TILE`` x ``TILE`` texels, per (seed, texture index); each (seed, index) has a
dense page table (tile -> pool slot, -1 when not computed) over the tiles seen so far, grown as
needed. A tile is computed once it has been sampled ``MIN_SAMPLES`` times (``GRID_MIN_SAMPLES``
with grid evaluation, below; counted over calls, so computing it costs at most
``TILE**2 / MIN_SAMPLES`` evaluations per sample); until then its
samples are evaluated directly at their texel centres: a far, grazing surface (a pixel per tile)
is not worth a tile on first sight, only once a camera keeps seeing it. When the pool would
exceed ``max_texels`` it is emptied and refilled from scratch. The values do not depend on what
is cached: the same inputs always give the same output.

With ``grid=True`` the evaluation broadcasts: new tiles are evaluated in one call with ``u_m`` of
shape (T, TILE, 1) and ``v_m`` of shape (T, 1, TILE) (the texel centres of each tile's rows and
columns), so that whatever depends on ``u`` or ``v`` alone (and the hash chains' first rounds) is
computed on TILE values per tile instead of TILE**2; each texel's value is the same (elementwise
arithmetic on the same operands), 2-2.5 times cheaper for the catalogue's families.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

TEXEL_M = 0.01
TILE = 16  # texels per tile side (a power of two)
MIN_SAMPLES = 64  # samples (over calls) that make a tile worth computing: at most 4 evaluations per sample
# grid evaluation: a tile's texel costs 2.5-3 times less than a scattered point, and a call of a
# family costs as much as a few thousand texels of a grid on a loaded machine (met once per
# texture and frame whatever the number of new tiles): tiles are computed from GRID_MIN_SAMPLES
# samples, and when some are, up to PROMOTE_TILES other sampled tiles with them (instead of their
# samples evaluated in a call of their own). Measured on recorded flights (bench_sensors' flight,
# interleaved with the point cache of before, 64 samples a tile): the first-seen lookup 4.1-4.3 ->
# 3.0-3.2 ms per frame (two_floor_loops), 3.0 -> 2.6 (lab), for 1.0-1.8 times as many tiles
GRID_MIN_SAMPLES = 8
PROMOTE_TILES = 64
_SHIFT = TILE.bit_length() - 1
_MASK = TILE - 1

# evaluate(texture index, u_m (K,), v_m (K,), seed) -> uint8 grey levels (K,); with grid=True,
# also (texture index, u_m (T, TILE, 1), v_m (T, 1, TILE), seed) -> uint8 (T * TILE * TILE,)
# (or any shape of that size), tile by tile, row (u) major
Evaluate = Callable[[int, np.ndarray, np.ndarray, int], np.ndarray]


class _Pages:
    """Page table of one (seed, texture): tile (tu, tv) -> pool slot (-1: none), over tiles
    tu0.., tv0..; ``count``: samples so far of the tiles not computed yet."""

    def __init__(self, tu_lo: int, tu_hi: int, tv_lo: int, tv_hi: int):
        self.tu0, self.tv0 = tu_lo, tv_lo
        self.table = np.full((tu_hi - tu_lo + 1, tv_hi - tv_lo + 1), -1, dtype=np.int32)
        self.count = np.zeros(self.table.size, dtype=np.int32)

    def cover(self, tu_lo: int, tu_hi: int, tv_lo: int, tv_hi: int) -> None:
        """Grow the table (with a margin) so that it covers the given tile range."""
        nu, nv = self.table.shape
        if tu_lo >= self.tu0 and tv_lo >= self.tv0 and tu_hi < self.tu0 + nu and tv_hi < self.tv0 + nv:
            return
        mu, mv = max(8, nu // 2), max(8, nv // 2)
        u0 = min(self.tu0, tu_lo - mu) if tu_lo < self.tu0 else self.tu0
        v0 = min(self.tv0, tv_lo - mv) if tv_lo < self.tv0 else self.tv0
        u1 = max(self.tu0 + nu - 1, tu_hi + mu) if tu_hi >= self.tu0 + nu else self.tu0 + nu - 1
        v1 = max(self.tv0 + nv - 1, tv_hi + mv) if tv_hi >= self.tv0 + nv else self.tv0 + nv - 1
        table = np.full((u1 - u0 + 1, v1 - v0 + 1), -1, dtype=np.int32)
        count = np.zeros(table.shape, dtype=np.int32)
        table[self.tu0 - u0:self.tu0 - u0 + nu, self.tv0 - v0:self.tv0 - v0 + nv] = self.table
        count[self.tu0 - u0:self.tu0 - u0 + nu, self.tv0 - v0:self.tv0 - v0 + nv] = self.count.reshape(nu, nv)
        self.tu0, self.tv0, self.table, self.count = u0, v0, table, count.ravel()


class TextureTiles:
    """Texel-lattice sampler of ``evaluate`` with a bounded tile cache (see module docstring)."""

    def __init__(self, evaluate: Evaluate, max_texels: int = 64 * 2**20, grid: bool = False):
        self._evaluate = evaluate
        self.grid = bool(grid)  # evaluate broadcasts (see module docstring)
        self.promote_tiles = PROMOTE_TILES
        self.min_samples = GRID_MIN_SAMPLES if self.grid else MIN_SAMPLES
        self.max_tiles = max(1, int(max_texels) // (TILE * TILE))
        self.clear()

    def clear(self) -> None:
        """Forget every tile."""
        self._pages: dict[tuple[int, int], _Pages] = {}
        self._pool = np.zeros((64, TILE * TILE), dtype=np.uint8)
        self._used = 0

    @property
    def tiles_cached(self) -> int:
        return self._used

    def sample(self, index: int, seed: int, u_m: np.ndarray, v_m: np.ndarray) -> np.ndarray:
        """Grey levels (uint8) of texture ``index`` at texture coordinates (m, float arrays)."""
        texel = TEXEL_M
        # int32 arithmetic and take(): half the memory traffic of int64, no fancy-index overhead
        iu = np.floor(u_m * (1.0 / texel)).astype(np.int32)
        iv = np.floor(v_m * (1.0 / texel)).astype(np.int32)
        tu, tv = iu >> _SHIFT, iv >> _SHIFT
        lo_u, hi_u, lo_v, hi_v = int(tu.min()), int(tu.max()), int(tv.min()), int(tv.max())
        key = (int(seed), int(index))
        pages = self._pages.get(key)
        if pages is None:
            pages = self._pages[key] = _Pages(lo_u, hi_u, lo_v, hi_v)
        else:
            pages.cover(lo_u, hi_u, lo_v, hi_v)
        page = tu - pages.tu0
        page *= pages.table.shape[1]
        page += tv
        page -= pages.tv0
        slot = pages.table.take(page)
        direct = None
        if int(slot.min()) < 0:
            miss = np.flatnonzero(slot < 0)
            pm = page.take(miss).astype(np.intp)
            # count the samples per page (np.add.at is ten times slower than either way here);
            # hot: the pages sampled often enough, sorted
            size = len(pages.count)
            if size <= 4 * len(pm) + 4096:
                seen = np.bincount(pm, minlength=size)
                pages.count += seen.astype(np.int32)
                touched = np.flatnonzero(seen)
            else:
                touched, c = np.unique(pm, return_counts=True)
                pages.count[touched] += c.astype(np.int32)
            is_hot = pages.count.take(touched) >= self.min_samples
            hot = touched[is_hot]
            if self.grid and len(hot) and len(touched) - len(hot) <= self.promote_tiles:
                hot = touched  # a few cold tiles: computed too, cheaper than one more call
            if len(hot):
                if self._used + len(hot) > self.max_tiles:
                    if self._used:
                        self.clear()  # the values do not depend on the cache: start again
                        return self.sample(index, seed, u_m, v_m)
                    hot = hot[:self.max_tiles]
                # (hot is sorted) the misses in tiles that stay uncomputed
                at = np.minimum(np.searchsorted(hot, pm), len(hot) - 1)
                cold = hot.take(at) != pm
                direct = miss[cold]
                du_m, dv_m = (iu.take(direct) + 0.5) * texel, (iv.take(direct) + 0.5) * texel
                if self.grid:  # the new tiles on their row x column grids, the other misses apart
                    tu_m, tv_m = self._tile_axes(pages, hot, texel)
                    tile_grey = np.asarray(self._evaluate(index, tu_m, tv_m, seed), dtype=np.uint8)
                    if len(direct):
                        direct_grey = self._evaluate(index, du_m, dv_m, seed)
                    else:
                        direct_grey = np.zeros(0, dtype=np.uint8)
                else:  # the new tiles' texels and the other misses in one evaluation (a call
                    # costs as much as a few hundred points)
                    tu_m, tv_m = self._tile_coords(pages, hot, texel)
                    vals = self._evaluate(index, np.concatenate([tu_m, du_m]), np.concatenate([tv_m, dv_m]), seed)
                    vals = np.asarray(vals, dtype=np.uint8)
                    tile_grey, direct_grey = vals[:len(tu_m)], vals[len(tu_m):]
                pages.table.ravel()[hot] = self._store(tile_grey, len(hot))
                slot[miss] = pages.table.take(pm)
                slot[direct] = 0
            elif len(miss):  # tiles not worth computing: the procedural value at the texel centre
                direct = miss
                du_m, dv_m = (iu.take(direct) + 0.5) * texel, (iv.take(direct) + 0.5) * texel
                direct_grey = self._evaluate(index, du_m, dv_m, seed)
                slot[miss] = 0
        slot <<= 2 * _SHIFT  # the tile's first texel in the pool
        out_u = iu & _MASK
        out_u <<= _SHIFT
        slot += out_u
        slot += iv & _MASK
        grey = self._pool.take(slot)
        if direct is not None and len(direct):
            grey[direct] = direct_grey
        return grey

    @staticmethod
    def _tile_coords(pages: _Pages, missing: np.ndarray, texel: float) -> tuple[np.ndarray, np.ndarray]:
        """Texel centres (u, v m) of the tiles at flat page positions ``missing``, tile by tile."""
        nv = pages.table.shape[1]
        tu = (missing // nv + pages.tu0).astype(np.int64)
        tv = (missing % nv + pages.tv0).astype(np.int64)
        k = np.arange(TILE * TILE, dtype=np.int64)
        iu = (tu[:, None] << _SHIFT) + (k >> _SHIFT)[None, :]
        iv = (tv[:, None] << _SHIFT) + (k & _MASK)[None, :]
        return ((iu + 0.5) * texel).ravel(), ((iv + 0.5) * texel).ravel()

    @staticmethod
    def _tile_axes(pages: _Pages, missing: np.ndarray, texel: float) -> tuple[np.ndarray, np.ndarray]:
        """Texel centres of the tiles at flat page positions ``missing``: u (m) of each tile's rows
        (T, TILE, 1) and v (m) of its columns (T, 1, TILE); broadcast together, the values of
        :meth:`_tile_coords` (the same integer texel indices, the same float64 arithmetic)."""
        nv = pages.table.shape[1]
        tu = (missing // nv + pages.tu0).astype(np.int64)
        tv = (missing % nv + pages.tv0).astype(np.int64)
        k = np.arange(TILE, dtype=np.int64)
        iu = (tu[:, None] << _SHIFT) + k[None, :]
        iv = (tv[:, None] << _SHIFT) + k[None, :]
        return ((iu + 0.5) * texel)[:, :, None], ((iv + 0.5) * texel)[:, None, :]

    def _store(self, grey: np.ndarray, n: int) -> np.ndarray:
        """Keep ``n`` computed tiles (grey levels tile by tile); returns their pool slots."""
        if self._used + n > len(self._pool):
            pool = np.zeros((max(2 * len(self._pool), self._used + n), TILE * TILE), dtype=np.uint8)
            pool[:self._used] = self._pool[:self._used]
            self._pool = pool
        self._pool[self._used:self._used + n] = np.asarray(grey, dtype=np.uint8).reshape(n, TILE * TILE)
        slots = np.arange(self._used, self._used + n, dtype=np.int32)
        self._used += n
        return slots
