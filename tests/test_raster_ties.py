"""Equal hit distances (docs/ARCHITECTURE.md, stages 4-5): the Time-Buffer key packs ~bits(s)
high and the triangle index low, so of two surfaces at exactly the same distance the larger
triangle index wins, whichever path stored each key (the triangle stage's one- and
few-pixel keys, cl/triangles.cl; raster's nearest hit per chunk, cl/raster.cl raster_chunk,
merged by atom_max) and however binning cut a tile's list into chunks of CHUNK triangles.
Raster's tie-break inside a chunk is its own comparison, so it is tested with duplicates
in one chunk as well as in different ones, at each tile height."""
import numpy as np
import pytest

import tbuffer
from tbuffer.pipeline.constants import (CHUNK, CLUSTER, TB_BINNED, TB_CLUSTER_BINNED,
                                        TB_FEW_PIXELS, TB_ONE_PIXEL, TILE_W)

from conftest import scene_from_toml

WIDTH, HEIGHT = 96, 64
TILE_HEIGHTS = (8, 16, 32)
CAMERA = f"""
[camera]
position = [0.0, 0.0, 0.0]
look_at = [0.0, 0.0, -1.0]
fov = 60.0
width = {WIDTH}
height = {HEIGHT}
[render]
shading = "flat"
"""


@pytest.fixture(scope="module")
def renderers(renderer):
    """One renderer per tile height, on the session renderer's context."""
    made = {h: renderer if h == renderer.tile_height else
            tbuffer.Renderer(context=renderer.context, tile_height=h) for h in TILE_HEIGHTS}
    return made


def plane_copies(copies: int, divisions: int) -> str:
    """`copies` identical planes (divisions^2 quads each) facing the camera at distance 10."""
    plane = f"""
[[objects]]
shape = "plane"
center = [0.0, 0.0, -10.0]
normal = [0.0, 0.0, 1.0]
size = [16.0, 12.0]
divisions = {divisions}
"""
    return CAMERA + plane * copies


def tile_counts(r, tile_height: int) -> np.ndarray:
    """Entries of each tile's list in the last pass, from its chunks (tile, first entry,
    end) (cl/binning.cl scan_tiles)."""
    import pyopencl as cl
    n = -(-WIDTH // TILE_W) * -(-HEIGHT // tile_height)
    totals = np.zeros(2, np.int64)
    cl.enqueue_copy(r.queue, totals, r.buffers.get("tile_totals", 16))
    chunks = np.zeros((int(totals[1]), 4), np.int32)
    cl.enqueue_copy(r.queue, chunks, r.buffers.get("chunks", chunks.nbytes))
    return np.bincount(chunks[:, 0], weights=chunks[:, 2] - chunks[:, 1], minlength=n)


def candidate_states(r, triangles: int) -> dict:
    """triangle -> its state in the last pass (TB_BINNED, TB_ONE_PIXEL, TB_FEW_PIXELS...), for
    the candidates of every cluster (cl/triangles.cl setup_triangles)."""
    import pyopencl as cl
    clusters = -(-triangles // CLUSTER)
    counts = np.zeros(clusters, np.int32)
    cl.enqueue_copy(r.queue, counts, r.buffers.get("cluster_candidates", clusters * 4))
    tri = np.zeros(clusters * CLUSTER, np.int32)
    cl.enqueue_copy(r.queue, tri, r.buffers.get("candidates", tri.nbytes))
    states = np.zeros(clusters * CLUSTER, np.uint8)
    cl.enqueue_copy(r.queue, states, r.buffers.get("binned", states.nbytes))
    counts &= TB_CLUSTER_BINNED - 1     # (that bit: some are binned)
    return {int(tri[c * CLUSTER + k]): int(states[c * CLUSTER + k])
            for c in range(clusters) for k in range(counts[c])}


# (copies, divisions, what the case puts under test)
DUPLICATES = [
    (2, 2, "one chunk"),                 # 8 triangles a copy: a tile's list is one chunk
    (40, 1, "many chunks"),              # 80 entries in every tile: copies in 2 chunks
    (6, 12, "many chunks"),              # ~15-30 a copy per tile (boxes of over 32
                                         # samples, binned): copies split and not
    (2, 200, "one pixel"),               # sub-pixel triangles: the triangle stage's keys
    (2, 64, "few pixels"),               # ~1.5 px triangles: its keys of 2 to 16 samples
    (2, 24, "few pixels"),               # ~6 px triangles, boxes of up to 4 x 4 samples
]
STATES = {"one pixel": TB_ONE_PIXEL, "few pixels": TB_FEW_PIXELS}


@pytest.mark.parametrize("tile_height", TILE_HEIGHTS)
@pytest.mark.parametrize("copies, divisions, path", DUPLICATES)
def test_duplicate_triangles_resolve_to_the_larger_index(renderers, tmp_path, tile_height,
                                                         copies, divisions, path):
    """The same plane drawn `copies` times: every pixel shows the last copy's duplicate of
    the triangle that a single copy shows there (prim_id + (copies - 1) T, T = triangles
    per copy)."""
    r = renderers[tile_height]
    single = r.render(scene_from_toml(plane_copies(1, divisions), tmp_path, "one.toml"))
    img = r.render(scene_from_toml(plane_copies(copies, divisions), tmp_path, "copies.toml"))
    per_copy = 2 * divisions * divisions
    counts = tile_counts(r, tile_height)
    if path == "one chunk":
        assert 0 < counts.max() <= CHUNK
    elif path == "many chunks":
        assert counts.max() > CHUNK
    else:
        states = np.array(list(candidate_states(r, copies * per_copy).values()))
        assert (states == STATES[path]).mean() > 0.5
    assert single.covered.mean() > 0.5
    np.testing.assert_array_equal(img.covered, single.covered)
    covered = img.covered
    np.testing.assert_array_equal(img.obj_id[covered], copies - 1)
    np.testing.assert_array_equal(img.prim_id[covered],
                                  single.prim_id[covered] + (copies - 1) * per_copy)


# Coplanar triangles in z = -8 with twice their areas powers of two: their normals (unit
# after a power of two) scale the hit distance's numerator and denominator alike, so two
# of them give bit-identical hit distances s at a shared pixel (the tie under test).
BIG_A = [(-4.0, -4.0), (4.0, -4.0), (-4.0, 4.0)]          # binned (raster)
BIG_C = [(-4.0, -4.0), (4.0, -4.0), (4.0, 4.0)]           # binned, half over BIG_A
TINY = [(0.3125, -0.6875), (0.5625, -0.6875), (0.3125, -0.4375)]   # ~2 px: few-pixel
TRIANGLES = {"big_a": BIG_A, "big_c": BIG_C, "tiny": TINY}


def triangle_objects(tmp_path, names) -> str:
    """One mesh object per named triangle, in this order (object index = position)."""
    text = CAMERA
    for name in names:
        path = tmp_path / f"{name}.obj"
        path.write_text("".join(f"v {x} {y} -8.0\n" for x, y in TRIANGLES[name]) + "f 1 2 3\n")
        text += f'\n[[objects]]\nshape = "mesh"\npath = "{path}"\n'
    return text


@pytest.mark.parametrize("tile_height", TILE_HEIGHTS)
def test_coplanar_triangles_at_equal_distance_resolve_to_the_larger_index(
        renderers, tmp_path, tile_height):
    """Distinct coplanar triangles, two raster ones and a few-pixel one inside both, in
    both orders: each pixel shows the covering triangle that comes last in the scene."""
    r = renderers[tile_height]
    alone = {name: r.render(scene_from_toml(triangle_objects(tmp_path, [name]), tmp_path,
                                            f"{name}.toml")).covered
             for name in TRIANGLES}
    assert (alone["big_a"] & alone["big_c"]).sum() > 500
    assert 1 <= (alone["tiny"] & alone["big_a"] & alone["big_c"]).sum() <= 4
    for order in (["big_a", "big_c", "tiny"], ["tiny", "big_c", "big_a"]):
        img = r.render(scene_from_toml(triangle_objects(tmp_path, order), tmp_path))
        states = candidate_states(r, len(order))
        assert states[order.index("tiny")] in (TB_ONE_PIXEL, TB_FEW_PIXELS)
        assert states[order.index("big_a")] == states[order.index("big_c")] == TB_BINNED
        expected = np.full((HEIGHT, WIDTH), 0xFFFFFFFF, np.uint32)
        for i, name in enumerate(order):                      # later objects win
            expected[alone[name]] = i
        np.testing.assert_array_equal(img.obj_id, expected, err_msg=str(order))
