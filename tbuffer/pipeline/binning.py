"""Stage 3 host side: binning triangles into tiles (cl/binning.cl).

The per-tile counts come back to the host (a few KiB), which scans them into list offsets
and cuts every tile's list into chunks of at most CHUNK triangles: one raster work-group
each, so crowded tiles spread over the cores.
"""
from __future__ import annotations

import numpy as np

from .frame_setup import TILE_W, tiles
from .triangles import LOCAL_SIZE, round_up

CHUNK = 64


class BinningStage:
    def __init__(self, programs, tile_height: int):
        self.tile_height = tile_height
        self._table_key = self._table_buf = None
        defines = {"TILE_W": TILE_W, "TILE_H": tile_height}
        self.count = programs.kernel("binning.cl", "count_tiles", **defines)
        self.fill = programs.kernel("binning.cl", "fill_tiles", **defines)

    def tile_table(self, queue, buffers, basis):
        """Per tile (x_lo, x_hi, y_lo, y_hi, r_min, r_max, 0, 0) float32: its pixel-centre
        range and the range of r = |p| over it (uploaded once per camera lens and size)."""
        W, H, th = basis.width, basis.height, basis.tan_half_fov
        key = (W, H, th, self.tile_height)
        if key != self._table_key:
            x_lo = np.arange(0, W, TILE_W, dtype=np.float64)
            x_hi = np.minimum(x_lo + TILE_W - 1, W - 1)
            y_lo = np.arange(0, H, self.tile_height, dtype=np.float64)
            y_hi = np.minimum(y_lo + self.tile_height - 1, H - 1)

            def screen(lo, hi, n, scale, sign):
                a = sign * ((lo + 0.5) * 2 / n - 1) * scale
                b = sign * ((hi + 0.5) * 2 / n - 1) * scale
                near = np.where(a * b <= 0, 0.0, np.minimum(abs(a), abs(b)))
                return near, np.maximum(abs(a), abs(b))

            xn, xf = screen(x_lo, x_hi, W, th * W / H, 1)
            yn, yf = screen(y_lo, y_hi, H, th, -1)
            table = np.zeros((len(y_lo), len(x_lo), 8), np.float32)
            table[..., 0], table[..., 1] = x_lo[None], x_hi[None]
            table[..., 2], table[..., 3] = y_lo[:, None], y_hi[:, None]
            # rounded outwards so that the float32 bounds stay conservative
            table[..., 4] = np.sqrt(1 + xn[None] ** 2 + yn[:, None] ** 2) * (1 - 1e-6)
            table[..., 5] = np.sqrt(1 + xf[None] ** 2 + yf[:, None] ** 2) * (1 + 1e-6)
            self._table_buf = buffers.upload(queue, "tile_table", table)
            self._table_key = key
        return self._table_buf

    def run(self, queue, buffers, tile_box, setup_buf, view_buf, basis, triangles: int):
        """Returns (chunks buffer of int4 (tile, start, end, 0), chunk count, list entries)."""
        import pyopencl as cl
        tiles_x, tiles_y = tiles(basis.width, TILE_W), tiles(basis.height, self.tile_height)
        n_tiles = tiles_x * tiles_y
        table_buf = self.tile_table(queue, buffers, basis)
        masks_buf = buffers.get("tile_masks", triangles * 8)
        counts_buf = buffers.get("tile_count", n_tiles * 4)
        cl.enqueue_fill_buffer(queue, counts_buf, np.int32(0), 0, n_tiles * 4)
        gsize = (round_up(triangles, LOCAL_SIZE),)
        self.count(queue, gsize, (LOCAL_SIZE,), tile_box, setup_buf, view_buf, table_buf,
                   masks_buf, counts_buf)
        counts = np.empty(n_tiles, np.int32)
        cl.enqueue_copy(queue, counts, counts_buf)
        offsets = np.zeros(n_tiles, np.int64)
        np.cumsum(counts[:-1], out=offsets[1:])
        entries = int(offsets[-1] + counts[-1]) if n_tiles else 0
        if entries >= 2**31:
            from ..errors import DeviceError
            raise DeviceError(f"{entries} tile-list entries overflow 32-bit offsets: "
                              "reduce the resolution or the triangle count")

        per_tile = (counts + CHUNK - 1) // CHUNK
        tile_of_chunk = np.repeat(np.arange(n_tiles, dtype=np.int32), per_tile)
        first_chunk = np.cumsum(per_tile) - per_tile
        k = np.arange(len(tile_of_chunk)) - np.repeat(first_chunk, per_tile)
        chunks = np.zeros((len(tile_of_chunk), 4), np.int32)
        chunks[:, 0] = tile_of_chunk
        chunks[:, 1] = offsets[tile_of_chunk] + k * CHUNK
        chunks[:, 2] = np.minimum(chunks[:, 1] + CHUNK, offsets[tile_of_chunk] + counts[tile_of_chunk])

        offsets_buf = buffers.upload(queue, "tile_offset", offsets.astype(np.int32))
        cursor_buf = buffers.get("tile_cursor", n_tiles * 4)
        cl.enqueue_fill_buffer(queue, cursor_buf, np.int32(0), 0, n_tiles * 4)
        list_buf = buffers.get("tile_list", entries * 4)
        self.fill(queue, gsize, (LOCAL_SIZE,), tile_box, setup_buf, view_buf, table_buf,
                  masks_buf, offsets_buf, cursor_buf, list_buf)
        chunks_buf = buffers.upload(queue, "chunks", chunks)
        return chunks_buf, len(chunks), list_buf, entries
