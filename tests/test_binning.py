"""Binning (cl/binning.cl, docs/ARCHITECTURE.md stage 3): every binned triangle goes into
exactly the tiles of its box whose edge test (tile_may_cover) passes, tile by tile. Boxes
of more than 64 tiles (the bars at 0.9c: long triangles, and those that take the whole
screen) are walked in blocks of TILE_BLOCK x TILE_BLOCK tiles, and only the tiles of the
blocks that pass are tested; this checks that the walk loses no tile and adds none, with
the blocks' mask kept (at most 64 blocks) and with the blocks tested again by fill (more).
The reference here is the tile-by-tile test in numpy float32, operation for operation
(binning.cl is built with FP_CONTRACT off, so the device rounds the same way)."""
import numpy as np
import pytest

import tbuffer
from tbuffer.pipeline.binning import block_table
from tbuffer.pipeline.constants import CHUNK, CLUSTER, TB_BINNED, TB_CLUSTER_BINNED, TILE_BLOCK, TILE_W
from tbuffer.pipeline.layouts import TRI_SETUP


def read(r, name, dtype, count):
    """The first `count` entries of the renderer's device buffer `name` (as it is: a larger
    request to buffers.get would make a new one)."""
    import pyopencl as cl
    buf = r.buffers.get(name, 16)
    out = np.empty(min(count, buf.size // np.dtype(dtype).itemsize), dtype)
    cl.enqueue_copy(r.queue, out, buf)
    return out


def tiles_may_cover(edges: np.ndarray, t: np.ndarray) -> np.ndarray:
    """binning.cl tile_may_cover for one triangle's edges (3, 4) on tiles t (n, 8), float32:
    maxf(a, b) is a > b ? a : b, the sums run left to right."""
    def maxf(a, b):
        return np.where(a > b, a, b)
    keep = np.ones(len(t), bool)
    for f in edges:
        hi = (maxf(f[0] * t[:, 0], f[0] * t[:, 1]) + maxf(f[1] * t[:, 2], f[1] * t[:, 3])
              + f[2] + maxf(f[3] * t[:, 4], f[3] * t[:, 5]))
        scale = abs(f[0]) * t[:, 1] + abs(f[1]) * t[:, 3] + abs(f[2]) + abs(f[3]) * t[:, 5]
        keep &= ~(hi < np.float32(-1e-5) * scale)
    return keep


def binned_candidates(r, triangles):
    """(slot, triangle) of the last pass's binned candidates."""
    clusters = -(-triangles // CLUSTER)
    counts = read(r, "cluster_candidates", np.int32, clusters)
    tri = read(r, "candidates", np.int32, triangles)
    state = read(r, "binned", np.uint8, triangles)
    slots = [c * CLUSTER + k for c in range(clusters)
             if counts[c] & TB_CLUSTER_BINNED for k in range(counts[c] & (TB_CLUSTER_BINNED - 1))]
    slots = np.array([k for k in slots if state[k] == TB_BINNED], np.int64)
    return slots, tri[slots]


def tile_lists(r, n_tiles):
    """Each tile's list of the last pass, from its chunks (tile, first entry, end): a tile's
    chunks follow one another, each at most CHUNK entries, and its lists lie end to end."""
    entries, n_chunks = read(r, "tile_totals", np.int64, 2)
    chunks = read(r, "chunks", np.int32, 4 * n_chunks).reshape(-1, 4)
    lists = read(r, "tile_list", np.uint32, entries)
    out = [[] for _ in range(n_tiles)]
    at = 0
    for k, (t, first, end, _) in enumerate(chunks):
        assert first == at and 0 < end - first <= CHUNK
        assert k == 0 or t >= chunks[k - 1][0]
        out[t] += lists[first:end].tolist()
        at = end
    assert at == entries
    return out


@pytest.mark.parametrize("width, height", [(512, 512), (1280, 720)])
def test_large_boxes_go_into_the_tiles_of_the_tile_by_tile_test(renderer, width, height):
    scene = tbuffer.load_scene("bars", width=width, height=height)
    prepared = renderer.scenes.prepare(scene)
    renderer.render(prepared)
    n = prepared.triangle_count
    tiles_x, tiles_y = -(-width // TILE_W), -(-height // renderer.tile_height)
    table_buf, *_ = renderer.binning.tile_table(renderer.queue, renderer.buffers, prepared.basis)
    import pyopencl as cl
    table = np.empty((tiles_y * tiles_x, 8), np.float32)
    cl.enqueue_copy(renderer.queue, table, table_buf)
    slots, tris = binned_candidates(renderer, n)
    boxes = read(renderer, "tile_box", np.int32, 4 * n).reshape(-1, 4)[slots]
    setup = read(renderer, "setup", TRI_SETUP, n)
    area = (boxes[:, 2] - boxes[:, 0] + 1) * (boxes[:, 3] - boxes[:, 1] + 1)
    blocks = ((boxes[:, 2] // TILE_BLOCK - boxes[:, 0] // TILE_BLOCK + 1)
              * (boxes[:, 3] // TILE_BLOCK - boxes[:, 1] // TILE_BLOCK + 1))
    assert (area > 64).sum() > 100                        # the block walk is under test
    if width == 512:
        assert blocks.max() <= 64                          # its mask kept for fill
    else:
        assert (blocks > 64).sum() > 100                   # its blocks tested again by fill
    expected = [set() for _ in range(tiles_x * tiles_y)]
    for (x0, y0, x1, y1), i in zip(boxes, tris):
        tiles = (np.arange(y0, y1 + 1)[:, None] * tiles_x + np.arange(x0, x1 + 1)[None]).ravel()
        keep = (tiles_may_cover(setup["edge"][i], table[tiles]) if len(tiles) > 1
                else np.ones(1, bool))                     # one tile: the box is conservative
        for t in tiles[keep]:
            expected[t].add(int(i))
    got = tile_lists(renderer, tiles_x * tiles_y)
    assert [len(g) for g in got] == [len(e) for e in expected]
    for t, e in enumerate(expected):
        assert len(set(got[t])) == len(got[t]) and set(got[t]) == e, t
    # the scan left the counts zeroed for the next pass's triangle stage to count into
    assert not read(renderer, "tile_count", np.int32, tiles_x * tiles_y).any()


def test_block_table_bounds_its_tiles():
    """Each block's entry: the least x_lo, y_lo, r_min and the largest x_hi, y_hi, r_max of
    its tiles, the partial blocks at the right and bottom edges included."""
    rng = np.random.default_rng(1)
    table = rng.random((7, 9, 8)).astype(np.float32)
    blocks = block_table(table)
    B = TILE_BLOCK
    assert blocks.shape == (-(-7 // B), -(-9 // B), 8) and blocks.dtype == np.float32
    for by in range(blocks.shape[0]):
        for bx in range(blocks.shape[1]):
            tiles = table[by * B:(by + 1) * B, bx * B:(bx + 1) * B].reshape(-1, 8)
            want = [tiles[:, 0].min(), tiles[:, 1].max(), tiles[:, 2].min(), tiles[:, 3].max(),
                    tiles[:, 4].min(), tiles[:, 5].max(), 0.0, 0.0]
            assert blocks[by, bx].tolist() == want
