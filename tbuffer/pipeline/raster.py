"""Stages 4-5 host side: tiled rasterization into the Time-Buffer (cl/raster.cl); the
one-pixel triangles' keys are stored by the triangle stage itself."""
from __future__ import annotations

import numpy as np

from .constants import TB_RESOLVE_RUN, TILE_W
from .frame_setup import pipeline_kernel
from .opencl import wait_idle


# Work-groups (of one work-item) of raster_tiles, each a contiguous share of the chunks (their
# number stays on the device): few enough that most of a tile's chunks lie in one share, whose
# work-item merges them once (without atomics where they are all of the tile's), enough to
# balance the cores (the teapot at 0.9c has 303 chunks in 101 tiles: raster took 0.61 ms
# at 32 or 64 shares, 0.71 at 128, 0.74 at 1,024, interleaved in one run).
RASTER_SHARES = 64


def tbuffer_bytes(pixels: int) -> int:
    """Bytes of a Time-Buffer of `pixels` pixels: a ulong key per pixel, then a byte per run
    of TB_RESOLVE_RUN pixels (cl/tb_types.h TB_RUN_MARKS), to a whole number of keys."""
    runs = -(-pixels // TB_RESOLVE_RUN)
    return pixels * 8 + -(-runs // 8) * 8


class RasterStage:
    def __init__(self, programs, tile_height: int):
        self.tile_height = tile_height
        self._cleared = {}                      # Time-Buffer name -> buffer known to be 0
        self.finished = None                    # the last run's kernel event
        self.kernel = pipeline_kernel(programs, "raster_tiles", tile_height)
        self.fragments_kernel = pipeline_kernel(programs, "raster_fragments", tile_height)

    def clear(self, queue, buffers, pixels, name="tbuffer"):
        """The Time-Buffer `name` (ulong per pixel, then its run marks: tbuffer_bytes),
        cleared to 0 = nothing: filled, unless the buffer's last reader left it cleared
        (`left_cleared`)."""
        import pyopencl as cl
        tbuf = buffers.get(name, tbuffer_bytes(pixels))
        if self._cleared.pop(name, None) is not tbuf:
            cl.enqueue_fill_buffer(queue, tbuf, np.uint64(0), 0, tbuf.size)
        return tbuf

    def left_cleared(self, name, tbuf):
        """Once enqueued, resolve (cl/resolve.cl) zeroes every key it reads: the next
        `clear` of `name` skips the fill (a frame's worth of memory traffic at 1080p)."""
        self._cleared[name] = tbuf

    def run(self, queue, tbuf, bins, view_buf, pixels):
        """Rasterizes every chunk of `bins` (BinningStage.run's buffers and list capacity,
        plus the triangle setup) into `tbuf`."""
        chunks_buf, totals_buf, list_buf, capacity, setup_buf = bins
        self.finished = self.kernel(queue, (RASTER_SHARES,), (1,), chunks_buf, totals_buf,
                                    np.int32(capacity), list_buf, setup_buf, view_buf, tbuf)
        return tbuf

    def _groups(self, pixels: int) -> int:
        """Work-groups of the A-Buffer pass; each takes every G-th chunk (the count stays on
        the device)."""
        return max(pixels // (TILE_W * self.tile_height), 64)

    def run_fragments(self, queue, buffers, bins, view_buf, tbuf, pixels, slots):
        """A-Buffer pass: the `slots` nearest translucent fragments in front of the opaque
        surface, per pixel (ulong keys, nearest first, 0 = none). Returns (buffer, count of
        fragments dropped because a pixel had more)."""
        import pyopencl as cl
        frags = buffers.get("fragments", pixels * slots * 8)
        cl.enqueue_fill_buffer(queue, frags, np.uint64(0), 0, pixels * slots * 8)
        dropped = buffers.get("fragments_dropped", 4)
        cl.enqueue_fill_buffer(queue, dropped, np.int32(0), 0, 4)
        if bins is not None:
            chunks_buf, totals_buf, list_buf, capacity, setup_buf = bins
            self.fragments_kernel(queue, (self._groups(pixels) * self.tile_height,),
                                  (self.tile_height,), chunks_buf, totals_buf, np.int32(capacity),
                                  list_buf, setup_buf, view_buf, tbuf, frags, np.int32(slots),
                                  dropped)
        count = np.zeros(1, np.int32)
        wait_idle(queue)                          # (the read then finds the queue idle)
        cl.enqueue_copy(queue, count, dropped)
        return frags, int(count[0])
