"""Stage 3 host side: binning triangles into tiles (cl/binning.cl).

Count, scan and fill run on the device; the scan also cuts every tile's list into chunks
of at most CHUNK triangles (one raster work-group each, so crowded tiles spread over the
cores). Only the two totals come back, at the end of the pass, to check the capacity.
"""
from __future__ import annotations

import numpy as np

from .constants import CHUNK, LANES, TILE_BLOCK, TILE_W
from .opencl import release_queue, wait_idle
from .frame_setup import pipeline_kernel, tiles
from .triangles import list_grid

# Tile tables kept on the device (each its own buffer), most recently used last: render.spp
# passes shift the sample position (another one per imaging time of a shutter), so a frame
# needs up to samples * spp + 1 of them; a few KiB each (64 KiB at 1080p).
TILE_TABLES_KEPT = 64

def block_table(table: np.ndarray) -> np.ndarray:
    """The tile table's entries (tiles_y, tiles_x, 8) per block of TILE_BLOCK x TILE_BLOCK
    tiles: the least x_lo, y_lo and r_min and the largest x_hi, y_hi and r_max of its tiles,
    the very floats, so that the block's edge test in cl/binning.cl rejects only where every
    one of its tiles' tests would."""
    ty, tx = table.shape[:2]
    by, bx = -(-ty // TILE_BLOCK), -(-tx // TILE_BLOCK)
    # the last row and column of tiles repeated into the blocks' spare places
    padded = np.pad(table, ((0, by * TILE_BLOCK - ty), (0, bx * TILE_BLOCK - tx), (0, 0)),
                    mode="edge").reshape(by, TILE_BLOCK, bx, TILE_BLOCK, 8)
    lo, hi = padded.min(axis=(1, 3)), padded.max(axis=(1, 3))
    blocks = np.zeros((by, bx, 8), np.float32)
    blocks[..., 0:6:2] = lo[..., 0:6:2]               # x_lo, y_lo, r_min
    blocks[..., 1:6:2] = hi[..., 1:6:2]               # x_hi, y_hi, r_max
    return blocks


def block_lanes(table: np.ndarray) -> np.ndarray:
    """The tile table's entries 0-5 (x_lo, x_hi, y_lo, y_hi, r_min, r_max) of each block's
    TILE_BLOCK x TILE_BLOCK tiles, transposed: (blocks, 6, 16) float32, entry e of the
    block's tile j (row-major) at [block, e, j], so that cl/binning.cl's block_tiles loads
    each as one float16 instead of gathering 16 entries (the last row and column of tiles
    repeated into the blocks' spare places, which it leaves out)."""
    ty, tx = table.shape[:2]
    by, bx = -(-ty // TILE_BLOCK), -(-tx // TILE_BLOCK)
    padded = np.pad(table, ((0, by * TILE_BLOCK - ty), (0, bx * TILE_BLOCK - tx), (0, 0)),
                    mode="edge").reshape(by, TILE_BLOCK, bx, TILE_BLOCK, 8)
    lanes = padded[..., :6].transpose(0, 2, 4, 1, 3).reshape(by * bx, 6, TILE_BLOCK ** 2)
    return np.ascontiguousarray(lanes, np.float32)


def block_planes(blocks: np.ndarray) -> np.ndarray:
    """The block table's entries 0-5 (block_table) as six planes of the blocks in row-major
    order, each padded with LANES zeros: (6, blocks + LANES) float32, so that cl/binning.cl's
    box_blocks loads 16 consecutive blocks' entries as one float16 each where a box spans
    the whole width of the grid (the padding's lanes are left out)."""
    flat = blocks.reshape(-1, 8)[:, :6].T
    return np.ascontiguousarray(np.pad(flat, ((0, 0), (0, LANES))), np.float32)


class BinningStage:
    def __init__(self, programs, tile_height: int):
        self.tile_height = tile_height
        self._tables = {}                       # key -> (buffer name, buffer), LRU order
        self.capacity = 1 << 16                 # tile-list entries; grows when a pass needs more
        self._zeroed_counts = None              # the tile counts buffer known to be zeroed
        self.finished = None                    # the last run's last kernel event
        self.count = pipeline_kernel(programs, "count_tiles", tile_height)
        self.scan = pipeline_kernel(programs, "scan_tiles", tile_height)
        self.fill = pipeline_kernel(programs, "fill_tiles", tile_height)

    def tile_table(self, queue, buffers, basis, sample=(0.5, 0.5)):
        """Per tile (x_lo, x_hi, y_lo, y_hi, r_min, r_max, 0, 0) float32: its pixel range
        and the range of r = |p| over its samples, at `sample` in each pixel (the centres
        unless a render.spp pass shifts them), and the same per block of TILE_BLOCK x
        TILE_BLOCK tiles (block_table, and as planes: block_planes), and the blocks' tiles'
        entries transposed (block_lanes). Returns the four buffers, uploaded once per camera
        lens, size and sample position, the last TILE_TABLES_KEPT kept."""
        W, H, th = basis.width, basis.height, basis.tan_half_fov
        ox, oy = float(sample[0]), float(sample[1])
        key = (W, H, th, self.tile_height, ox, oy)
        kept = self._tables.pop(key, None)
        if kept is None:
            x_lo = np.arange(0, W, TILE_W, dtype=np.float64)
            x_hi = np.minimum(x_lo + TILE_W - 1, W - 1)
            y_lo = np.arange(0, H, self.tile_height, dtype=np.float64)
            y_hi = np.minimum(y_lo + self.tile_height - 1, H - 1)

            def screen(lo, hi, n, scale, sign, o):
                a = sign * ((lo + o) * 2 / n - 1) * scale
                b = sign * ((hi + o) * 2 / n - 1) * scale
                near = np.where(a * b <= 0, 0.0, np.minimum(abs(a), abs(b)))
                return near, np.maximum(abs(a), abs(b))

            xn, xf = screen(x_lo, x_hi, W, th * W / H, 1, ox)
            yn, yf = screen(y_lo, y_hi, H, th, -1, oy)
            table = np.zeros((len(y_lo), len(x_lo), 8), np.float32)
            table[..., 0], table[..., 1] = x_lo[None], x_hi[None]
            table[..., 2], table[..., 3] = y_lo[:, None], y_hi[:, None]
            # rounded outwards so that the float32 bounds stay conservative
            table[..., 4] = np.sqrt(1 + xn[None] ** 2 + yn[:, None] ** 2) * (1 - 1e-6)
            table[..., 5] = np.sqrt(1 + xf[None] ** 2 + yf[:, None] ** 2) * (1 + 1e-6)
            if len(self._tables) >= TILE_TABLES_KEPT:     # the least recently used goes
                name = self._tables.pop(next(iter(self._tables)))[0]
            else:
                name = f"tile_table_{len(self._tables)}"
            blocks = block_table(table)
            kept = (name, buffers.upload(queue, name, table),
                    buffers.upload(queue, name + "_blocks", blocks),
                    buffers.upload(queue, name + "_planes", block_planes(blocks)),
                    buffers.upload(queue, name + "_lanes", block_lanes(table)))
        self._tables[key] = kept
        return kept[1:]

    def run(self, queue, buffers, candidates, view_buf, basis, triangles: int,
            sample=(0.5, 0.5)):
        """Enqueues count, scan and fill over the triangle stage's `candidates`
        (triangles.Candidates); nothing comes back to the host here. Returns (chunks buffer
        of int4 (tile, start, end, 0), totals buffer (entries, chunks) as two longs, tile
        list buffer, its capacity in entries). `overflowed(queue)` says whether the lists were
        longer than the capacity (then the capacity has grown: run the pass again).
        sample: the View's sub-pixel sample position (tile_table)."""
        import pyopencl as cl
        tiles_x, tiles_y = tiles(basis.width, TILE_W), tiles(basis.height, self.tile_height)
        n_tiles = tiles_x * tiles_y
        table_buf, blocks_buf, planes_buf, lanes_buf = self.tile_table(queue, buffers, basis,
                                                                       sample)
        masks_buf = candidates.tile_masks
        # the counts start zeroed: the last pass's scan left them so (cl/binning.cl
        # scan_tiles), and only a new buffer, or one whose last count was not scanned, is
        # filled
        counts_buf = buffers.get("tile_count", n_tiles * 4)
        if counts_buf is not self._zeroed_counts:
            cl.enqueue_fill_buffer(queue, counts_buf, np.int32(0), 0, counts_buf.size)
        self._zeroed_counts = None
        capacity = self.capacity = max(self.capacity, 4 * n_tiles)
        chunk_capacity = n_tiles + capacity // CHUNK + 1     # enough while entries fit
        cursor_buf = buffers.get("tile_cursor", n_tiles * 4)
        chunks_buf = buffers.get("chunks", chunk_capacity * 16)
        totals_buf = buffers.get("tile_totals", 16)
        list_buf = buffers.get("tile_list", capacity * 4)
        c = candidates
        grid = list_grid(triangles)
        self.count(queue, *grid, c.triangles, c.cluster_counts, c.tile_box, c.setup, c.binned,
                   view_buf, table_buf, blocks_buf, planes_buf, lanes_buf, masks_buf, counts_buf)
        # the pass's held first commands (opencl.hold_queue) run from here, while the host
        # enqueues the rest
        release_queue(queue)
        self.scan(queue, (1,), (1,), counts_buf, np.int32(n_tiles), cursor_buf, chunks_buf,
                  np.int32(chunk_capacity), totals_buf)
        self._zeroed_counts = counts_buf           # (scan_tiles zeroes what it read)
        self.finished = self.fill(queue, *grid, c.triangles, c.cluster_counts, c.tile_box,
                                  c.setup, c.binned, view_buf, table_buf, blocks_buf, planes_buf,
                                  lanes_buf, masks_buf, cursor_buf, list_buf, np.int32(capacity))
        self._totals_buf = totals_buf
        return chunks_buf, totals_buf, list_buf, capacity

    def map_totals(self, queue):
        """Maps the last pass's two totals without waiting (an enqueued map returns at once,
        a read into host memory waits for the queue): the array holds them once the queue
        has finished."""
        import pyopencl as cl
        totals, _ = cl.enqueue_map_buffer(queue, self._totals_buf, cl.map_flags.READ, 0, (2,),
                                          np.int64, is_blocking=False)
        return totals

    def overflowed(self, queue, totals=None, keep_map=False) -> bool:
        """Did the last pass's lists exceed their capacity? totals: map_totals' array once
        the queue has finished; None: mapped and waited for now (opencl.wait_idle). If so
        the capacity grows to fit them (a quarter more). keep_map: the caller releases
        totals' map (with its next commands)."""
        if totals is None:
            totals = self.map_totals(queue)
            wait_idle(queue)
        entries = int(totals[0])
        if not keep_map:
            totals.base.release()
        if entries <= self.capacity:
            return False
        if entries >= 2**31:
            from ..errors import DeviceError
            raise DeviceError(f"{entries} tile-list entries overflow 32-bit offsets: "
                              "reduce the resolution or the triangle count")
        self.capacity = min(entries + entries // 4, 2**31 - 1)
        return True
