"""The OpenGL back end (tbuffer/opengl, docs/opengl.md) against the OpenCL T-Buffer on every
built-in scene it supports, against the closed forms the OpenCL tests hold, its shared
formulas against the reference, and its errors for what it lacks. Skips where EGL or
moderngl is missing (the `gl` fixture of conftest.py); TBUFFER_REQUIRE_OPENGL=1 (.ci/run)
makes that a failure."""
from __future__ import annotations

import itertools
import subprocess
import sys

import numpy as np
import pytest
from scipy import ndimage

import tbuffer
from tbuffer.errors import SceneError
from tbuffer.image import BACKGROUND_ID, read_exr
from tbuffer.tools import reference

from conftest import engine_page, engine_script, run_main, saved_on_failure, scene_from_toml

BUILTIN_SUPPORTED = ("bars", "bars_approach", "bars_blur", "lattice", "spheres", "teapot",
                     "textured", "doppler_lamps", "doppler_lattice_05", "doppler_lattice_09",
                     "doppler_lattice_09_shift_only")
BUILTIN_UNSUPPORTED = {"shadow_box": "shadows", "shadow_sphere": "shadows"}


# The built-in scenes' geometries, built once a module: kept here, every renderer's
# SceneCache takes them (tbuffer/prepared.py: a part another cache of the process still
# holds under the same key), where each test's renderers would build them again (~1.5
# CPU-seconds of the quick tier: the same teapot, spheres and lamps in dozens of tests).
KEPT_GEOMETRY: dict = {}


def builtin(name: str, **overrides) -> tbuffer.Scene:
    """tbuffer.load_scene, its geometry kept in KEPT_GEOMETRY."""
    from tbuffer.geometry import geometry_key
    from tbuffer.prepared import SceneCache
    scene = tbuffer.load_scene(name, **overrides)
    key = geometry_key(scene)
    if key not in KEPT_GEOMETRY:
        KEPT_GEOMETRY[key] = SceneCache().geometry_of(scene)[0]
    return scene


@pytest.fixture(scope="module", autouse=True)
def geometry_kept_for_the_module():
    yield
    KEPT_GEOMETRY.clear()


def test_the_builtin_lists_name_every_builtin_scene():
    assert set(BUILTIN_SUPPORTED) | set(BUILTIN_UNSUPPORTED) == set(tbuffer.builtin_names())


def outlines(prim_id: np.ndarray) -> np.ndarray:
    """(H, W) bool: pixels next to (or on) a change of triangle id, 8-neighbourhood."""
    edge = np.zeros(prim_id.shape, bool)
    for axis in (0, 1):
        step = np.diff(prim_id, axis=axis) != 0
        lo = [slice(None)] * 2
        hi = [slice(None)] * 2
        lo[axis], hi[axis] = slice(None, -1), slice(1, None)
        edge[tuple(lo)] |= step
        edge[tuple(hi)] |= step
    return ndimage.binary_dilation(edge, iterations=1)


def assert_agrees(gl_img, cl_img, name: str):
    """Issue 28's agreement: >= 99.9% of covered pixels the same triangle and the rest on
    outlines; median |dT| <= 1e-4 of the time scale (the light time to what is seen, or the
    imaging time's size); RGB within 1% on >= 99.5% of the pixels."""
    with saved_on_failure(name, opengl=gl_img, opencl=cl_img):
        covered = gl_img.covered | cl_img.covered
        assert covered.sum() > 100, "the comparison needs something in view"
        differ = (gl_img.prim_id != cl_img.prim_id) & covered
        assert differ.sum() <= 1e-3 * covered.sum(), f"{differ.sum()} of {covered.sum()}"
        assert np.all(outlines(cl_img.prim_id)[differ]), "an id differs off the outlines"
        same = gl_img.covered & cl_img.covered & ~differ
        z = cl_img.z[same].astype(np.float64)
        scale = max(float(np.median(z)), 1.0)
        dt = np.abs(gl_img.t[same].astype(np.float64) - cl_img.t[same])
        assert np.median(dt) <= 1e-4 * scale
        np.testing.assert_array_equal(gl_img.t[~covered], cl_img.t[~covered])
        np.testing.assert_array_equal(gl_img.obj_id[~differ], cl_img.obj_id[~differ])
        ref = np.abs(cl_img.rgb).max(axis=2)
        err = np.abs(gl_img.rgb - cl_img.rgb).max(axis=2)
        close = err <= 0.01 * np.maximum(ref, 1e-3)
        assert close.mean() >= 0.995, f"RGB within 1% on {close.mean():.4%}"
        d_gl, d_cl = gl_img.extra["D"], cl_img.extra["D"]
        np.testing.assert_allclose(d_gl[same], d_cl[same], rtol=1e-4)


@pytest.mark.parametrize("name", BUILTIN_SUPPORTED)
def test_builtin_scenes_agree_with_the_opencl_tbuffer(gl, renderer, name):
    scene = builtin(name, width=160, height=120)
    assert_agrees(gl.render(scene), renderer.render(scene), f"opengl_{name}")


def test_preview_argument_is_made_on_the_host(gl):
    """GLRenderer.render takes Renderer.render's preview=...; Image.preview makes it from
    RGB (preview_rgb8's bytes)."""
    from tbuffer.image import preview_rgb8
    img = gl.render(tbuffer.load_scene("teapot", width=48, height=32), preview=(0.5, "clip"))
    assert img.previews == {}
    np.testing.assert_array_equal(img.preview(0.5), preview_rgb8(img.rgb, 0.5))


@pytest.mark.parametrize("beta", [(0.9, 0.0, 0.0), (0.99, 0.0, 0.0), (0.0, 0.0, -0.9),
                                  (-0.6, 0.3, -0.6)])
def test_the_teapot_agrees_at_speed(gl, renderer, beta):
    scene = builtin("teapot", width=200, height=150, beta=beta)
    img = gl.render(scene)
    assert img.info["visibility_path"] == "compacted"   # (desktop GL: compute shaders)
    assert_agrees(img, renderer.render(scene), f"opengl_teapot_{beta}")
    drawn = draw_paths(gl).render(scene)
    assert drawn.info["visibility_path"] == "points"    # every bound fits in a point
    assert_same_bits(drawn, img)


@pytest.mark.xdist_group("browser")            # (the page tests' worker: test_view.py)
def test_wide_triangles_take_the_quad_path_and_agree(gl, renderer, tmp_path, webgl2):
    """A wall of wide triangles (bounds wider than a point): the quad path, with the
    dilated-triangle bound for the bounded ones; the same image as the OpenCL T-Buffer.
    (96 x 72: every bound still wider than a point, and SwiftShader's quads, the page's
    cost, fill fewer pixels than at 120 x 90.)"""
    from scenes import build_scene, camera, plane, ship
    scene = build_scene(tmp_path, camera=camera([0.5, 0.0, 1.0], [0.5, 0.0, -1.0], fov=70.0,
                                                width=96, height=72, time=2.5),
                        render={"shading": "lambert", "ambient": 0.2},
                        frames=[ship([0.7, 0.2, 0.3], "wall")],
                        objects=[plane([0.0, 0.0, -6.0], [40.0, 40.0], frame="wall",
                                       normal=[0.2, 0.1, 1.0], divisions=6)])
    img, ref = draw_paths(gl).render(scene), renderer.render(scene)
    assert img.info["visibility_path"] == "quads"
    assert_agrees(img, ref, "opengl_quads")
    assert_same_bits(gl.render(scene), img)             # the compacted point path's tiles
    page = render_in_webgl2(webgl2, scene)          # the page's quad path too
    assert_agrees(page, ref, "webgl_page_quads")


@pytest.mark.parametrize("beta", [(0.9, 0.0, 0.0), (0.0, 0.0, -0.95), (0.55, 0.6, 0.3),
                                  (-0.7, 0.2, 0.6)])
def test_tiled_wide_boxes_give_the_same_image_bit_for_bit(gl, renderer, monkeypatch, beta):
    """The bars at 0.9c: their long triangles take the whole screen, and the quad path draws
    such boxes as a grid of tiles, collapsing those the conservative edge test rules out
    (glsl/tb_tiles.glsl: per tile the edge form's bound at its corners or its tangent plane
    at the centre); the compacted point path keeps the tiles the same test passes
    (glsl/wide_tiles.comp). The culling must drop no pixel the exact test keeps: on
    velocities in several directions, both paths' every channel equals the box-whole
    draw's bit for bit, and the image agrees with OpenCL."""
    from tbuffer.opengl import renderer as gl_renderer
    scene = builtin("bars", beta=beta, width=160, height=120)
    drawn = draw_paths(gl)
    monkeypatch.setattr(gl_renderer, "PIXELS_PER_VERTEX", 0)    # the tiles, whatever the cost
    tiled = drawn.render(scene)
    assert (drawn.last_path, drawn.last_tile_grid) == ("quads", gl_renderer.TILE_GRID)
    monkeypatch.setattr(gl_renderer, "TILE_GRID", 1)            # each box whole
    whole = drawn.render(scene)
    assert (drawn.last_path, drawn.last_tile_grid) == ("quads", 1)
    assert_same_bits(tiled, whole)
    assert_same_bits(gl.render(scene), whole)
    assert tiled.covered.mean() > 0.05
    assert_agrees(tiled, renderer.render(scene), "opengl_tiles")


RANDOM_WIDE = """
[camera]
position = [0.0, 0.0, 0.0]
look_at = [0.0, 0.0, -1.0]
up = [0.0, 1.0, 0.0]
fov = 70.0
width = 160
height = 120
[[frames]]
name = "ship"
beta = [BETA]
[[objects]]
shape = "mesh"
path = "wide.obj"
frame = "ship"
color = [0.7, 0.6, 0.5]
"""


@pytest.mark.parametrize("beta", ["0.0, 0.0, 0.0", "0.9, 0.0, 0.0", "0.3, -0.6, 0.6"])
def test_clipped_tiles_of_random_wide_triangles_keep_every_pixel(gl, tmp_path, beta):
    """The compacted path's quads (glsl/visibility_tiles.vert) clip each tile of a wide box
    to linear upper bounds of its edge forms: 400 random triangles, long and thin to large,
    many across the screen, near and far, at rest and moving, give the page's paths' image
    bit for bit, with the default 64-pixel tiles and with tiles of 2 pixels (a box wider
    than 3 pixels tiled), each tile drawn as its bounds' triangle within its scissor
    rectangle (TB_SCISSORED, where GL has it: a renderer's first frame, and none after it
    where scissored_pairs exceeds its pairs) and as the clipped quad."""
    rng = np.random.default_rng(17)
    n = 400
    centre = rng.normal(0.0, 2.0, (n, 1, 3)) + np.array([0.0, 0.0, -6.0])
    v = centre + rng.normal(0.0, 1.0, (n, 3, 3)) * rng.choice([0.3, 3.0, 12.0], (n, 1, 1))
    v[::3, 1] = v[::3, 0] + 0.02 * (v[::3, 2] - v[::3, 0])      # a thin sliver
    v[:, :, 2] = np.minimum(v[:, :, 2], -0.5)                  # (in front of the camera)
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v.reshape(-1, 3)]
    lines += [f"f {3 * i + 1} {3 * i + 2} {3 * i + 3}" for i in range(n)]
    (tmp_path / "wide.obj").write_text("\n".join(lines) + "\n")
    scene = scene_from_toml(RANDOM_WIDE.replace("BETA", beta), tmp_path)
    want = draw_paths(gl).render(scene)
    for tiles, scissored in itertools.product(POINT_LISTS, {gl.scissored_tiles, False}):
        compacted = tbuffer.GLRenderer(context=gl.ctx)
        if tiles:
            compacted.point_box, compacted.point_tile = tiles
        compacted.scissored_tiles, compacted.scissored_pairs = scissored, 2**62
        for frame in range(1 + scissored):
            img = compacted.render(scene)
            assert compacted.last_quads and compacted.last_points > 50
            assert compacted.last_scissored == (scissored and frame == 0)
            assert_same_bits(img, want)
    assert want.covered.mean() > 0.3


def draw_paths(gl) -> tbuffer.GLRenderer:
    """A renderer on gl's context with the page's visibility paths (points, or quads where
    a bound is wider than a point) instead of the desktop's compacted point path."""
    return tbuffer.GLRenderer(context=gl.ctx, compacted=False)


def assert_same_bits(a, b):
    """Every channel of two images equal bit for bit."""
    for name in ("rgb", "t", "z", "prim_id", "obj_id"):
        assert np.array_equal(getattr(a, name).view(np.uint32),
                              getattr(b, name).view(np.uint32)), name
    assert np.array_equal(a.extra["D"].view(np.uint32), b.extra["D"].view(np.uint32)), "D"


# (point_box, point_tile): the default, and tiny tiles, so that nearly every box is tiled
# and most grids end in part-filled rows
POINT_LISTS = [None, (3, 2)]


# Each scene's draw paths image, the reference of its 6 cases below (rendered once: the
# cases share one xdist worker), and its compacted point path renderer, shared by those
# cases (the scene uploaded once; each case sets every list parameter it draws with)
DRAWN: dict = {}
COMPACTED: dict = {}


def drawn_scene(name, beta, fov_scale=1.0) -> tbuffer.Scene:
    scene = builtin(name, width=160, height=120, beta=beta)
    scene.camera.fov *= fov_scale
    return scene


def drawn_image(gl, name, beta, fov_scale=1.0):
    if (name, beta, fov_scale) not in DRAWN:
        DRAWN[name, beta, fov_scale] = draw_paths(gl).render(drawn_scene(name, beta, fov_scale))
    return DRAWN[name, beta, fov_scale]


def compacted_renderer(gl, name, beta, tiles=None, trim=None) -> tbuffer.GLRenderer:
    """The scene's shared compacted point path renderer with these point lists (point_box,
    point_tile; None: the defaults) and trim_pixels (None: the default)."""
    if (name, beta) not in COMPACTED:
        r = tbuffer.GLRenderer(context=gl.ctx)
        COMPACTED[name, beta] = r, (r.point_box, r.point_tile, r.trim_pixels)
    r, defaults = COMPACTED[name, beta]
    r.point_box, r.point_tile = tiles or defaults[:2]
    r.trim_pixels = defaults[2] if trim is None else trim
    return r


@pytest.mark.xdist_group("compacted_point_path")
@pytest.mark.parametrize("trim", [None, 0, 1024], ids=["trimmed", "untrimmed", "all trimmed"])
@pytest.mark.parametrize("tiles", POINT_LISTS, ids=["default", "tiny tiles"])
@pytest.mark.parametrize("name, beta", [("teapot", (0.9, 0.0, 0.0)), ("bars", (0.9, 0.0, 0.0)),
                                        ("spheres", None), ("textured", None),
                                        ("doppler_lamps", None)])
def test_the_compacted_point_path_gives_the_draw_paths_image(gl, name, beta, tiles, trim):
    """The desktop's compacted point path (compute setup, the small boxes trimmed to the
    pixel centres the exact test keeps, the wide boxes' tiles by the conservative edge
    test, only kept points drawn: renderer.py _compacted_points) gives the page's paths'
    image bit for bit, in every channel, whatever the tile sizes and the boxes trimmed
    (none, those of at most TRIM_PIXELS centres, every box drawn whole or tiled)."""
    img = compacted_renderer(gl, name, beta, tiles, trim).render(drawn_scene(name, beta))
    assert img.info["visibility_path"] == "compacted"
    assert_same_bits(img, drawn_image(gl, name, beta))
    assert img.covered.mean() > 0.01


def test_the_compacted_point_path_follows_the_view(gl):
    """The compacted point path's fragment stage fetches each pixel's r from a texture
    (glsl/pixel_r.comp), kept while the view's pixel grid is unchanged: frames alternating
    between sizes, fields of view and sub-pixel samples (render.spp) give the page's
    paths' images bit for bit."""
    compacted, drawn = tbuffer.GLRenderer(context=gl.ctx), draw_paths(gl)
    a = builtin("teapot", width=160, height=120, beta=(0.9, 0.0, 0.0))
    b = builtin("teapot", width=96, height=64, beta=(0.0, 0.0, -0.9))
    wide = builtin("teapot", width=160, height=120, beta=(0.9, 0.0, 0.0))
    wide.camera.fov *= 1.3
    spp = builtin("teapot", width=160, height=120, beta=(0.9, 0.0, 0.0))
    spp.render.spp = 4
    for scene in (a, b, a, wide, spp, a):
        assert_same_bits(compacted.render(scene), drawn.render(scene))


def test_only_kept_triangles_reach_the_rasterizer(gl):
    """The compacted list holds one point per triangle the setup keeps: as many as the
    setup pass of the quad path (setup.vert, transform feedback) gives non-empty boxes;
    the spheres' back faces and the triangles off screen are left out."""
    import moderngl
    scene = builtin("spheres", width=160, height=120)
    compacted = tbuffer.GLRenderer(context=gl.ctx)
    compacted.render(scene)
    drawn = draw_paths(gl)
    drawn.render(scene)
    p = drawn.scenes.prepare(scene)
    n = p.triangle_count
    setup = drawn._program("setup.vert", None, varyings=drawn.SETUP_VARYINGS)
    drawn._setup_uniforms(setup, p.basis, (0.5, 0.5), n, {"u_records": "records",
                                                          "u_frames": "frames"})
    rows = drawn._setup_rows(n)
    drawn._vao(setup).transform(rows, moderngl.POINTS, vertices=n)
    box = np.frombuffer(rows.read(), np.float32).reshape(n, -1)[:, drawn.SETUP_BOX]
    kept = int((box[:, 2] > box[:, 0]).sum())
    assert (box[:, 2:] - box[:, :2]).max() <= compacted.point_box     # no tiles here
    untrimmed = tbuffer.GLRenderer(context=gl.ctx)
    untrimmed.trim_pixels = 0
    untrimmed.render(scene)
    assert 0 < untrimmed.last_points == kept < n / 2
    # trimmed (setup.comp trimmed_box): the small boxes where no pixel centre passes the
    # exact test are dropped too, and those left with few centres are merged into the keys
    # (renderer.py _merge_hits), not drawn
    singles = len(np.unique(compacted._singles[0])) if compacted._singles is not None else 0
    assert singles > 0 and 0 < compacted.last_points + singles < 0.8 * kept
    unmerged = tbuffer.GLRenderer(context=gl.ctx)
    unmerged.merge_singles = False
    assert_same_bits(unmerged.render(scene), compacted.render(scene))
    assert unmerged.last_points == compacted.last_points + singles


def test_drawn_bounds_of_the_points_reach():
    """renderer.drawn_bounds: the union of the triangles' point reaches (setup.comp), a
    pixel more each side, clamped to the image; the empty reach of dropped triangles (and
    a reach wholly off the image) bounds nothing."""
    from tbuffer.opengl.renderer import drawn_bounds
    empty = [3.0e38, 3.0e38, -3.0e38, -3.0e38]
    reach = np.float32([[10.25, 20.75, 14.0, 22.25], empty, [30.5, 5.0, 31.0, 6.0]])
    assert drawn_bounds(reach, 100, 50) == (9, 4, 32, 24)
    assert drawn_bounds(np.float32([[-5.0, -5.0, 500.0, 70.0]]), 100, 50) == (0, 0, 100, 50)
    assert drawn_bounds(np.float32([empty, empty]), 100, 50) is None
    assert drawn_bounds(np.float32([[120.0, 10.0, 130.0, 20.0]]), 100, 50) is None


@pytest.mark.xdist_group("compacted_point_path")        # (the draw paths' images: DRAWN)
@pytest.mark.parametrize("tiles", POINT_LISTS, ids=["default", "tiny tiles"])
def test_the_resolve_keeps_to_the_drawn_bounds(gl, tiles):
    """The compacted path clears, shades and reads back only within the bounds of what its
    draw can write (renderer.py drawn_bounds; the rest of the image is the host's copy of
    the background): every pixel the page's paths cover lies inside, the teapot's bounds
    are a small part of the image, and with every attachment first filled with other values
    (a depth that no fragment passes, keys, merged hits, colours and channels of another
    frame) the image is still the page's paths' bit for bit, over frames whose bounds move
    and shrink."""
    compacted = tbuffer.GLRenderer(context=gl.ctx)
    if tiles:
        compacted.point_box, compacted.point_tile = tiles
    views = [("teapot", (0.9, 0.0, 0.0)), ("bars", (0.9, 0.0, 0.0)), ("spheres", None),
             ("teapot", (0.0, 0.0, -0.9), 0.5)]
    for view in views + views[::-1]:
        scene, ref = drawn_scene(*view), drawn_image(gl, *view)
        fbos = compacted._framebuffers(scene.camera.width, scene.camera.height)
        vis, res = fbos[4], fbos[5]
        vis.color_mask = (True, True, False, False)
        vis.clear(7.0, 7.0, 0.0, 0.0, depth=1.0)            # (keys 7: another triangle)
        fbos[6].write(np.full((scene.camera.height, scene.camera.width, 2), 7, np.uint32))
        res.depth_mask = False
        res.clear(0.5, 0.25, 0.125, 3.0)
        img = compacted.render(scene)
        assert_same_bits(img, ref)
        x0, y0, x1, y1 = compacted.drawn_bounds
        inside = np.zeros(ref.covered.shape, bool)
        inside[y0:y1, x0:x1] = True
        assert ref.covered.any() and not (ref.covered & ~inside).any()
        if view is views[0]:        # (the bars' conservatively kept tiles reach the edges)
            assert inside.mean() < 0.25


def test_read_back_arrays_are_used_again_only_once_free(gl):
    """The read-backs' arrays (renderer.py ReadBackArrays) are used again only once no
    Image holds them, with the background restored where their last frame was read back:
    Images kept by the caller stay as they were while later frames render, and frames
    whose bounds move, grow and shrink, change size or background or draw nothing give the
    images of a renderer that never used an array again, bit for bit."""
    views = [("teapot", (0.9, 0.0, 0.0)), ("spheres", None), ("teapot", (0.0, 0.0, -0.9), 0.5),
             ("bars", (0.9, 0.0, 0.0)), ("teapot", (0.9, 0.0, 0.0))]
    scenes = [drawn_scene(*view) for view in views]
    other = builtin("teapot", width=96, height=64, beta=(0.0, 0.0, -0.9))
    dark = drawn_scene("teapot", (0.9, 0.0, 0.0))
    dark.render.background = np.array([0.25, 0.5, 0.75])
    empty = drawn_scene("teapot", (0.9, 0.0, 0.0))
    cam = empty.camera                                      # turned around: nothing in view
    cam.look_at = 2 * np.asarray(cam.position) - np.asarray(cam.look_at)
    sequence = scenes + [other, scenes[0], dark, empty, scenes[1], dark] + scenes[::-1]
    reused = tbuffer.GLRenderer(context=gl.ctx)
    fresh = [tbuffer.GLRenderer(context=gl.ctx).render(s) for s in sequence]
    kept = [reused.render(s) for s in scenes[:3]]       # held: none of them used again
    for img, ref in zip(kept, fresh):
        assert_same_bits(img, ref)
    for scene, ref in zip(sequence, fresh):
        assert_same_bits(reused.render(scene), ref)
    for img, ref in zip(kept, fresh):
        assert_same_bits(img, ref)
    assert not fresh[len(scenes) + 3].covered.any()         # (the empty view)


def test_best_hits_as_the_depth_test_would_keep_them():
    """renderer.best_hits: of the merged hits at a pixel, the one the draw's inverted
    compare would have kept: the smaller s (clamped to [2^-62, 2^62], as the depth) wins,
    of equal ones the larger triangle; s beyond the clamp ties; a pixel without a hit has
    no key. (resolve.frag takes the drawn key or this hit by the same rule, which
    test_merged_hits_of_coplanar_duplicates_keep_the_larger_index holds to the draw's.)"""
    from tbuffer.opengl.renderer import S_HI, S_LO, best_hits

    def bits(s):
        return np.float32(s).view(np.uint32)

    tri = np.array([5, 9, 3, 4, 6, 0, 1])
    s = np.array([1.0, 2.0, 2.0, 5.0, 3.0, 2.0**70, 2.0**62], np.float32).view(np.uint32)
    pixel = np.array([0, 1, 1, 3, 3, 4, 4])
    keys = best_hits(tri.astype(np.uint32), s, pixel, np.full(6, 7, np.uint64))
    keys = keys.view(np.uint32).reshape(6, 2)                       # (little-endian)
    assert keys.tolist() == [[6, bits(1.0)], [10, bits(2.0)], [0, 0], [7, bits(3.0)],
                             [2, bits(2.0**62)], [0, 0]]
    assert (S_LO, S_HI) == (bits(2.0**-62), bits(2.0**62))  # (read from tb_common.glsl)
    # a merged hit's pixel gets a depth above the clear's 0, a normal float (llvmpipe
    # flushes denormals), below every depth the compacted draw writes (TB_DEPTH_LEAST)
    from tbuffer.opengl.renderer import HIT_PIXEL_DEPTH
    assert np.uint32(HIT_PIXEL_DEPTH).view(np.float32) == np.finfo(np.float32).tiny


@pytest.mark.parametrize("name, beta", [("teapot", (0.9, 0.0, 0.0)), ("textured", None),
                                        ("doppler_lamps", None)])
def test_row_textures_as_images_or_samplers_give_the_same_image(gl, name, beta):
    """The desktop's row textures read as images (TB_IMAGES: llvmpipe's choice) or through
    samplers (a GPU's) in the resolve pass and setup.comp: the same image bit for bit."""
    scene = builtin(name, width=160, height=120, beta=beta)
    images, samplers = tbuffer.GLRenderer(context=gl.ctx), tbuffer.GLRenderer(context=gl.ctx)
    images.row_images, samplers.row_images = True, False
    assert_same_bits(images.render(scene), samplers.render(scene))


def test_compute_passes_wider_than_one_dispatch_row(gl, monkeypatch):
    """A compute pass over more work groups than a dispatch takes a side runs in two
    dimensions (renderer.py dispatch, tb_compact.glsl invocation_index): the same image."""
    from tbuffer.opengl import renderer as gl_renderer
    scene = builtin("bars", width=160, height=120, beta=(0.9, 0.0, 0.0))
    one_row = tbuffer.GLRenderer(context=gl.ctx).render(scene)
    monkeypatch.setattr(gl_renderer, "MAX_GROUPS", 3)
    runs = []

    class Recording:
        def __init__(self, prog):
            self.prog = prog

        def run(self, group_x, group_y):
            runs.append((group_x, group_y))
            self.prog.run(group_x=group_x, group_y=group_y)

    dispatch = gl_renderer.dispatch
    monkeypatch.setattr(gl_renderer, "dispatch",
                        lambda prog, *args: dispatch(Recording(prog), *args))
    assert_same_bits(tbuffer.GLRenderer(context=gl.ctx).render(scene), one_row)
    assert runs and all(x <= 3 for x, _ in runs) and max(y for _, y in runs) > 1


@pytest.mark.parametrize("name, beta", [("teapot", (0.9, 0.0, 0.0)), ("doppler_lamps", None),
                                        ("textured", None)])
def test_the_webgl2_subset_renders_the_same_image(gl, renderer, name, beta):
    """Every shader built as GLSL ES 3.00 with the float hit distance (what a WebGL2 page
    runs) agrees with the OpenCL T-Buffer as well: ids and colours as above, T and Z to
    float32 accuracy."""
    webgl = tbuffer.GLRenderer(context=gl.ctx, webgl_subset=True)
    scene = builtin(name, width=160, height=120, beta=beta)
    img, ref = webgl.render(scene), renderer.render(scene)
    assert_agrees(img, ref, f"webgl_{name}")
    same = img.covered & ref.covered & (img.prim_id == ref.prim_id)
    np.testing.assert_allclose(img.z[same], ref.z[same], rtol=2e-5)


# The closed forms of tests/test_tbuffer.py, run on the OpenGL renderer as they are.
def test_penrose_outline_is_a_circle(gl, tmp_path, save_on_failure):
    import test_tbuffer
    for beta, center, time in ([0.9, 0.0, 0.0], [0.0, 0.0, -10.0], 10.0), \
            ([0.0, 0.0, 0.9], [0.0, 0.0, -30.0], 13.6), ([0.6, 0.5, 0.0], [1.0, -1.0, -8.0], 6.0):
        test_tbuffer.test_penrose_sphere_outline_is_a_circle(gl, tmp_path, save_on_failure,
                                                             beta, center, time)


def test_small_objects_appear_where_aberration_puts_them(gl, tmp_path):
    import test_tbuffer
    test_tbuffer.test_small_objects_appear_where_aberration_puts_them(gl, tmp_path)


def test_t_channel_on_a_moving_plane_is_analytic(gl, tmp_path):
    import test_tbuffer
    test_tbuffer.test_t_channel_on_a_moving_plane_is_analytic(gl, tmp_path)


def test_beta_zero_is_the_classical_image(gl, tmp_path):
    import test_tbuffer
    test_tbuffer.test_beta_zero_is_the_classical_image(gl, tmp_path)


def test_lights_in_other_frames_agree(gl, renderer, tmp_path):
    """A lamp at rest in the camera frame lights a moving box (retarded position,
    aberration into the box's frame), one in the box's frame the sphere at rest."""
    import test_tbuffer
    scene = scene_from_toml(test_tbuffer.TWO_OBJECTS.format(bx=0.8, bz=-0.3).replace(
        'frame = "ship"\nposition = [0.0, 6.0, -2.0]', 'frame = "camera"\nposition = [0.0, 6.0, -2.0]')
        + '[[lights]]\nframe = "ship"\nposition = [3.0, 2.0, -4.0]\nintensity = [20.0, 10.0, 5.0]\n',
        tmp_path)
    assert {scene.frame_index(l.frame) for l in scene.lights} == {0, 1}
    assert_agrees(gl.render(scene), renderer.render(scene), "opengl_lights")


DUPLICATES = """
[camera]
position = [0.0, 0.0, 0.0]
look_at = [0.0, 0.0, -1.0]
fov = 40.0
width = 64
height = 48
[render]
shading = "flat"
[[frames]]
name = "ship"
beta = [0.2, 0.0, 0.3]
""" + "".join(f"""
[[objects]]
shape = "plane"
frame = "ship"
center = [0.0, 0.0, -5.0]
normal = [0.0, 0.0, 1.0]
size = [3.0, 3.0]
divisions = 3
color = [{0.2 * k}, 0.5, 0.5]
""" for k in range(4))


def test_coplanar_duplicates_resolve_to_the_larger_index(gl, renderer, tmp_path):
    """Four copies of one plane: every covered pixel shows the last copy's triangle (equal
    keys: the larger index), as the OpenCL key's tie-break."""
    scene = scene_from_toml(DUPLICATES, tmp_path)
    ref = renderer.render(scene)
    tiny = tbuffer.GLRenderer(context=gl.ctx)           # the copies' boxes in many tiles
    tiny.point_box, tiny.point_tile = POINT_LISTS[1]
    for r in (gl, draw_paths(gl), tiny):
        img = r.render(scene)
        assert img.covered.sum() > 500
        assert np.all(img.obj_id[img.covered] == 3)
        np.testing.assert_array_equal(img.prim_id, ref.prim_id)


def test_exr_has_the_opencl_channels(gl, tmp_path):
    scene = builtin("spheres", width=64, height=48)
    out = gl.render(scene).save(tmp_path / "gl.exr")
    back = read_exr(out)
    assert set(back.channels()) == {"R", "G", "B", "T", "Z", "ID", "OBJ", "D"}
    assert back.prim_id.dtype == np.uint32 and (back.prim_id == BACKGROUND_ID).any()


def test_nothing_in_view_is_all_background(gl, renderer):
    """The camera turned around: no key is written, every channel is the background's."""
    scene = builtin("spheres", width=32, height=24)
    cam = scene.camera
    cam.look_at = 2 * np.asarray(cam.position) - np.asarray(cam.look_at)
    img, ref = gl.render(scene), renderer.render(scene)
    assert not img.covered.any() and not ref.covered.any()
    for a, b in ((img.rgb, ref.rgb), (img.t, ref.t), (img.z, ref.z), (img.obj_id, ref.obj_id),
                 (img.extra["D"], ref.extra["D"])):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("name", sorted(BUILTIN_UNSUPPORTED))
def test_unsupported_features_are_one_clear_error(gl, name):
    scene = tbuffer.load_scene(name, width=32, height=24)
    with pytest.raises(SceneError, match=f"opengl backend does not support .*{BUILTIN_UNSUPPORTED[name]}"):
        gl.render(scene)


def test_doppler_of_textured_objects_is_an_error(gl):
    scene = builtin("textured", width=32, height=24)
    scene.render.doppler = True
    with pytest.raises(SceneError, match="opengl backend does not support spectral Doppler "
                                         "colour of textured"):
        gl.render(scene)


# The Doppler closed forms and checks of tests/test_spectral.py on the OpenGL renderer.
# (cases on one xdist worker: they share the Doppler tables, built once a process)
@pytest.mark.xdist_group("gl_doppler_at_rest")
@pytest.mark.parametrize("name", ["teapot", "doppler_lamps"])
@pytest.mark.parametrize("searchlight", [True, False])
def test_doppler_at_rest_is_the_plain_image(gl, name, searchlight):
    import test_spectral
    test_spectral.test_beta_zero_gives_the_non_doppler_image(gl, name, searchlight)


def test_doppler_d_channel_and_example_scenes(gl, tmp_path):
    import test_spectral
    test_spectral.test_exr_has_the_d_channel(gl, tmp_path)
    test_spectral.test_doppler_example_scenes(gl)


def test_doppler_colour_agrees_with_the_ray_tracer(gl, tracer, tmp_path, save_on_failure):
    import test_spectral
    for name, searchlight in (("doppler_lattice_09", True), ("saturated", False)):
        test_spectral.test_both_renderers_agree_on_doppler_colour(gl, tracer, tmp_path,
                                                                  save_on_failure, name,
                                                                  searchlight)


def test_translucent_objects_are_an_error(gl, tmp_path):
    scene = scene_from_toml(DUPLICATES.replace("divisions = 3", "divisions = 3\nopacity = 0.5", 1),
                            tmp_path)
    with pytest.raises(SceneError, match="opengl backend does not support translucent"):
        gl.render(scene)


@pytest.mark.parametrize("background", [[0.0, 0.0, 0.0], [0.1, 0.2, 0.3]])
def test_empty_pixels_hold_the_background_after_a_covered_frame(gl, tmp_path, background):
    import test_tbuffer
    test_tbuffer.test_empty_pixels_hold_the_background_after_a_covered_frame(gl, tmp_path,
                                                                            background)


def test_objects_changed_in_place_are_rebuilt(gl):
    import test_tbuffer
    test_tbuffer.test_objects_changed_in_place_are_rebuilt(gl)


def test_images_kept_by_the_caller_are_never_overwritten(gl):
    import test_tbuffer
    test_tbuffer.test_images_kept_by_the_caller_are_never_overwritten(gl)


@pytest.mark.parametrize("name, beta", [("teapot", (0.9, 0.0, 0.0)), ("textured", None),
                                        ("doppler_lamps", None), ("bars", None)])
def test_the_resolve_features_compiled_in_give_the_runtime_branches_image(gl, name, beta):
    """resolve.frag with the scene's features as defines (what GLRenderer builds: no
    Lambert, TriShading rows, textures or lights in other frames where the scene has
    none) renders bit for bit what the runtime branches (the page's build) render."""
    from tbuffer.opengl.renderer import GLRenderer
    r = GLRenderer(context=gl.ctx)
    # (a PreparedScene: uploaded once, so the features set below are the ones drawn)
    p = r.scenes.prepare(builtin(name, width=96, height=72, beta=beta))
    compiled = r.render(p)
    features = r._resolve_features
    r._resolve_features = {}                    # every macro at its runtime default
    runtime = r.render(p)
    for channel in ("rgb", "t", "z", "prim_id", "obj_id"):
        assert np.array_equal(getattr(compiled, channel), getattr(runtime, channel)), channel
    assert np.array_equal(compiled.extra["D"], runtime.extra["D"])
    # the defines are honoured: the flat build of a Lambert scene is another image
    assert features["TB_LAMBERT"] == "true"
    r._resolve_features = dict(features, TB_LAMBERT="false")
    assert not np.array_equal(r.render(p).rgb, compiled.rgb)


def test_camera_inside_an_object_is_an_error(gl, tmp_path):
    import test_tbuffer
    test_tbuffer.test_camera_inside_object_is_an_error(gl, tmp_path)


def run_cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "tbuffer.tools.cli", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.slow
def test_cli_backend_opengl_writes_the_channels(gl, tmp_path):
    r = run_cli("render", "teapot", "--backend", "opengl", "--width", "48", "--height", "32",
                "-o", "t.exr", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    assert set(read_exr(tmp_path / "t.exr").channels()) >= {"T", "Z", "ID", "OBJ", "D"}


@pytest.mark.slow
@pytest.mark.parametrize("args, message", [
    (["shadow_box", "--backend", "opengl"], "the opengl backend does not support shadows"),
    (["teapot", "--backend", "opengl", "--device", "0"], "--device picks an OpenCL device"),
    (["teapot", "--backend", "vulkan"], "Invalid value for '--backend'"),
])
def test_cli_errors_are_one_line_exit_2_no_file(gl, tmp_path, args, message, capsys):
    """In-process (run_main: the exit code the process would have; ~0.7-1.5 s a subprocess
    saved): the real process's exit of `tbuffer render --backend opengl` is
    test_cli_backend_opengl_writes_the_channels's."""
    out = tmp_path / "x.exr"
    code = run_main("render", *args, "-o", out)
    err = capsys.readouterr().err
    assert code == 2
    assert message in err and "Traceback" not in err
    assert not out.exists()


@pytest.mark.slow
def test_batch_job_renderer_opengl(gl, renderer, tmp_path):
    (tmp_path / "job.toml").write_text(
        'scene = "spheres"\nrenderer = "opengl"\noutput = "f_{index}.exr"\nwidth = 32\n'
        'height = 24\n[sweep]\ntime = [0.0, 1.0]\n')
    r = subprocess.run([sys.executable, "-m", "tbuffer.tools.cli", "batch", "job.toml", "-j", "1",
                        "-q"], cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    ref = renderer.render(tbuffer.load_scene("spheres", width=32, height=24, time=1.0))
    np.testing.assert_array_equal(read_exr(tmp_path / "f_1.exr").prim_id, ref.prim_id)


# Part 3 of issue 28: the GLSL takes cl/tb_formulas.h's macros as they are (one source);
# here each GLSL function runs on random inputs, through transform feedback, against the
# textbook reference, as tests/test_formulas.py runs the OpenCL variants.
N = 256
RNG = np.random.default_rng(28)
C = 1.7
BETAS = [np.array(b) for b in ([0.9, 0.0, 0.0], [0.3, -0.5, 0.6], [0.0, 0.0, -0.99],
                               [1e-4, 2e-4, 0.0], [0.0, 0.0, 0.0])]


def glsl_formulas(gl, beta, inputs, origin=None, origin_time=0.0):
    from tbuffer.opengl.renderer import FRAME_MEMBERS, frame_rows, make_current, set_uniform
    from tbuffer.opengl.shaders import program_source
    from tbuffer.pipeline.frame_setup import pack_frames
    make_current(gl.ctx)                    # (the llvmpipe anchor's context may be current)
    origins = None if origin is None else [(np.asarray(origin), origin_time)]
    frames = pack_frames([beta], np.zeros(3), 0.0, C, origins=origins)
    gl._texture("frames", (len(FRAME_MEMBERS), 1), frame_rows(frames))
    outs = ["o_ray_direction", "o_camera_ray", "o_object_event", "o_back"]
    prog = gl.ctx.program(vertex_shader=program_source("formula_check.vert",
                                                       {"TB_TEX_WIDTH": gl.tex_width}),
                          varyings=outs)
    gl._bind(prog, {"u_frames": "frames"})
    set_uniform(prog, "u_c", C)
    data = np.ascontiguousarray(inputs, np.float32)
    vbo = gl.ctx.buffer(data.tobytes())
    out = gl.ctx.buffer(reserve=len(data) * 14 * 4)
    vao = gl.ctx.vertex_array(prog, [(vbo, "4f", "a_in")])
    import moderngl
    vao.transform(out, moderngl.POINTS, vertices=len(data))
    rows = np.frombuffer(out.read(), np.float32).reshape(len(data), 14)
    for o in (vao, vbo, out, prog):
        o.release()
    return rows[:, 0:3], rows[:, 3:6], rows[:, 6:10], rows[:, 10:14]


def unit(n, rng=None):
    v = (RNG if rng is None else rng).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


@pytest.mark.parametrize("beta", BETAS, ids=["x 0.9", "oblique 0.84", "-z 0.99", "slow", "rest"])
def test_glsl_formulas_against_the_reference(gl, beta):
    # inputs of their own (not the module's RNG, whose draws depend on the tests' order)
    rng = np.random.default_rng(abs(hash(tuple(np.ravel(beta)))) % 2**32)
    d = unit(N, rng)
    inputs = np.zeros((N, 4))
    inputs[:, :3] = d
    ray, cam, _, _ = glsl_formulas(gl, beta, inputs)
    _, _, want = reference.backward_ray(np.zeros(3), 0.0, d, beta, 1.0)
    np.testing.assert_allclose(ray, want, rtol=2e-6, atol=2e-6, err_msg="ray_direction_in_frame")
    cam = cam / np.linalg.norm(cam, axis=1, keepdims=True)
    # float32 rounding, magnified by the aberration map's largest stretch (1 + beta) gamma
    stretch = (1 + np.linalg.norm(beta)) * reference.gamma(beta)
    np.testing.assert_allclose(cam, reference.camera_direction(d, beta), rtol=0,
                               atol=3e-6 * max(1.0, stretch / 4), err_msg="camera_ray")
    origin, origin_time = np.array([1.0, -2.0, 0.5]), 3.0
    e = np.zeros((N, 4))
    e[:, :3] = rng.uniform(-10, 10, (N, 3))
    e[:, 3] = rng.uniform(-10, 10, N)
    e = e.astype(np.float32)
    _, _, obj, back = glsl_formulas(gl, beta, e, origin, origin_time)
    x_want, t_want = reference.boost(e[:, :3].astype(np.float64), e[:, 3].astype(np.float64),
                                     beta, C, origin, origin_time)
    scale = 1e-5 * (1 + np.abs(e).max()) * reference.gamma(beta) ** 2
    np.testing.assert_allclose(obj[:, :3], x_want, atol=scale, err_msg="object_from_camera x")
    np.testing.assert_allclose(obj[:, 3], t_want, atol=scale, err_msg="object_from_camera t")
    np.testing.assert_allclose(back, e, atol=scale, err_msg="camera_from_object_vec")


def test_the_glsl_takes_the_formulas_from_the_opencl_header():
    """One source: the GLSL programs contain cl/tb_formulas.h's macros, and tb_common.glsl
    writes no formula of its own (it calls the macros)."""
    from tbuffer.opengl.shaders import glsl_file, program_source
    from tbuffer.pipeline.opencl import kernel_dir
    src = program_source("visibility.vert", {"TB_TEX_WIDTH": 16})
    header = (kernel_dir() / "tb_formulas.h").read_text()
    assert "#define TB_RAY_DIRECTION" in header and "#define TB_RAY_DIRECTION" in src
    common = glsl_file("tb_common.glsl")
    assert "TB_RAY_DIRECTION(" in common and "TB_CAMERA_RAY(" in common
    assert "gamma - 1" not in common and "(gamma) - 1" not in common


def test_gltf_factor_times_texture_and_agreement(gl, renderer, tracer, tmp_path):
    """glTF base colour factors and textures: the closed form of tests/test_gltf.py at rest
    (the OpenGL renderer in the OpenCL one's place), and agreement with OpenCL at 0.9c."""
    import test_gltf
    test_gltf.test_gltf_quad_at_rest_shows_factor_times_texture(gl, tracer, tmp_path)
    test_gltf.write_glb(tmp_path / "q.glb")
    scene = scene_from_toml(test_gltf.SCENE.replace("PATH", "q.glb").replace("SHADING", "lambert")
                            .replace("BETA", "0.9"), tmp_path)
    assert_agrees(gl.render(scene), renderer.render(scene), "opengl_gltf")


# More closed forms of the OpenCL suite, with the OpenGL renderer in the OpenCL one's place
# (their "tbuffer" variant).
def test_smooth_coarse_sphere_matches_the_exact_sphere(gl, tracer, tmp_path):
    import test_smooth_normals
    test_smooth_normals.test_smooth_coarse_sphere_matches_the_exact_sphere("tbuffer", gl, tracer,
                                                                           tmp_path)


@pytest.mark.parametrize("shape", ["plane", "obj"])
def test_a_quad_at_rest_shows_its_texture_at_the_analytic_uv(gl, tracer, tmp_path, shape):
    import test_textures
    test_textures.test_a_quad_at_rest_shows_its_texture_at_the_analytic_uv(shape, gl, tracer,
                                                                           tmp_path)


def test_slanted_edge_coverage_at_spp_matches_the_exact_pixel_areas(gl, tracer, tmp_path):
    import test_antialiasing
    test_antialiasing.test_slanted_edge_coverage_matches_the_exact_pixel_areas("tbuffer", gl,
                                                                               tracer, tmp_path)


def test_blur_streak_is_the_time_average_of_exact_masks(gl, tmp_path, save_on_failure):
    import test_motion_blur
    test_motion_blur.test_blur_streak_is_the_time_average_of_exact_masks(gl, tmp_path,
                                                                         save_on_failure)
    test_motion_blur.test_no_shutter_is_bit_identical_to_one_sample(gl, tmp_path)


def test_frame_origins(gl, tmp_path):
    import test_origins
    test_origins.test_tbuffer_sees_the_centre_straight_ahead(tmp_path, gl)
    test_origins.test_tbuffer_matches_the_independent_oracle_with_origins(tmp_path, gl)
    test_origins.test_origin_time_is_a_shift_of_the_rest_positions(tmp_path, gl)


LINK_PROGRAMS_JS = """
const g = document.createElement('canvas').getContext('webgl2');
if (!g) return {error: 'no WebGL2'};
const out = {};
for (const [name, [vs, fs, varyings]] of Object.entries(arguments[0])) {
    const p = g.createProgram(), logs = [];
    for (const [type, src] of [[g.VERTEX_SHADER, vs], [g.FRAGMENT_SHADER, fs]]) {
        const s = g.createShader(type);
        g.shaderSource(s, src);
        g.compileShader(s);
        if (!g.getShaderParameter(s, g.COMPILE_STATUS)) logs.push(g.getShaderInfoLog(s));
        g.attachShader(p, s);
    }
    if (varyings.length) g.transformFeedbackVaryings(p, varyings, g.INTERLEAVED_ATTRIBS);
    g.linkProgram(p);
    if (!g.getProgramParameter(p, g.LINK_STATUS)) logs.push(g.getProgramInfoLog(p));
    out[name] = logs.join('\\n');
}
return out;
"""


@pytest.mark.xdist_group("browser")            # (the page tests' worker: test_view.py)
def test_the_shaders_compile_and_link_in_webgl2(webgl2):
    """Issue 28 part 2's first step: every program, built as a WebGL2 page would build it
    (tbuffer.opengl.shaders.webgl_programs), compiles and links in headless Chromium's
    WebGL2 (SwiftShader), transform feedback included."""
    from tbuffer.opengl.shaders import webgl_programs
    logs = engine_page(webgl2).execute_script(LINK_PROGRAMS_JS, webgl_programs())
    assert "error" not in logs, logs
    assert set(logs) == set(webgl_programs())
    failed = {name: log for name, log in logs.items() if log}
    assert not failed, failed


@pytest.fixture
def webgl2(browser):
    """The session's headless Chromium (tests/conftest.py), whose WebGL2 is SwiftShader's."""
    return browser


RENDER_JS = """
const out = new TBufferGL(document.createElement('canvas')).render(arguments[0]);
if (out.error) return out;
return {colour: tbufferBase64(out.colour), channels: tbufferBase64(out.channels)};
"""


def render_in_webgl2(d, scene):
    """The frame of `scene` that tbuffer/opengl/tbuffer_webgl.js renders in headless
    Chromium `d` (SwiftShader's WebGL2), on the engine page (conftest.engine_script), from
    tbuffer.opengl.webgl.frame_payload, as an Image."""
    from tbuffer.opengl.webgl import frame_payload
    payload = frame_payload(scene)
    out = engine_script(d, RENDER_JS, payload)
    assert "error" not in out, out
    return page_image(scene, out)


def page_image(scene, out) -> tbuffer.Image:
    """An Image from the page's two read-backs (base64: rgb + D, ID OBJ T Z)."""
    import base64
    H, W = scene.camera.height, scene.camera.width
    colour = np.frombuffer(base64.b64decode(out["colour"]), np.float32).reshape(H, W, 4)
    channels = np.frombuffer(base64.b64decode(out["channels"]), np.uint32).reshape(H, W, 4)
    return tbuffer.Image(rgb=colour[..., :3], t=channels[..., 2].view(np.float32),
                         z=channels[..., 3].view(np.float32), prim_id=channels[..., 0],
                         obj_id=channels[..., 1], extra={"D": colour[..., 3]})


# the teapot in the quick tier; each other scene costs 7-9 s of SwiftShader (slow tier)
@pytest.mark.xdist_group("browser")            # (the page tests' worker: test_view.py)
@pytest.mark.parametrize("name, beta", [
    ("teapot", (0.9, 0.0, 0.0)),
    *(pytest.param(n, None, marks=pytest.mark.slow)
      for n in ("spheres", "textured", "doppler_lamps", "doppler_lattice_09_shift_only"))])
def test_the_page_engine_renders_the_backends_image_in_webgl2(gl, renderer, webgl2, name,
                                                              beta):
    """tbuffer/opengl/tbuffer_webgl.js in headless Chromium (SwiftShader's WebGL2), fed one
    frame by tbuffer.opengl.webgl.frame_payload, renders the image of the OpenGL back end
    (its WebGL2 subset) and so agrees with the OpenCL T-Buffer."""
    scene = builtin(name, width=96, height=72, beta=beta)
    if scene.render.spp > 1:
        scene.render.spp = 1                    # (the page has no sub-pixel passes yet)
    page = render_in_webgl2(webgl2, scene)
    assert_agrees(page, renderer.render(scene), f"webgl_page_{name}")
    local = tbuffer.GLRenderer(context=gl.ctx, webgl_subset=True).render(scene)
    assert (page.prim_id == local.prim_id).mean() >= 0.999


ORIGINS = """
c = 1.3
[camera]
position = [0.4, -0.2, 1.0]
look_at = [0.0, 0.3, -8.0]
up = [0.1, 1.0, 0.0]
fov = 55.0
width = 80
height = 64
time = 3.5
[render]
shading = "lambert"
ambient = 0.1
[[frames]]
name = "ship"
beta = [0.7, 0.2, -0.4]
origin = [1.0, -0.5, 2.0]
origin_time = -1.5
[[frames]]
name = "slow"
beta = [0.0, 0.0, 0.1]
[[objects]]
shape = "teapot"
frame = "ship"
center = [0.0, 0.0, -8.0]
scale = 1.2
[[objects]]
shape = "sphere"
frame = "slow"
center = [-2.0, 1.0, -7.0]
radius = 0.8
[[lights]]
frame = "camera"
position = [0.0, 6.0, -2.0]
intensity = [40.0, 40.0, 40.0]
"""

FRAME_SETUP_JS = """
const [payload, view] = arguments;
const setup = tbufferFrameSetup(view);
const out = {frames: tbufferBase64(setup.frames), uniforms: setup.uniforms};
payload.textures.frames = {width: 10, height: view.frames.length, kind: 'f32x4',
                           data: out.frames};
Object.assign(payload.uniforms, setup.uniforms);
const img = new TBufferGL(document.createElement('canvas')).render(payload);
if (img.error) return img;
out.colour = tbufferBase64(img.colour);
out.channels = tbufferBase64(img.channels);
return out;
"""


@pytest.mark.xdist_group("browser")            # (the page tests' worker: test_view.py)
def test_the_page_sets_up_its_own_frames(gl, renderer, tmp_path, webgl2):
    """tbufferFrameSetup (the page's per-frame setup: camera basis, each frame's boost and
    imaging event about its origin event) gives the host's rows and uniforms, and the page
    renders its own frame of a scene with two moving frames, origins and c = 1.3 as the
    OpenCL T-Buffer does."""
    import base64
    from tbuffer.opengl.renderer import frame_rows, view_uniform_values
    from tbuffer.opengl.webgl import frame_payload, view_of
    from tbuffer.pipeline.frame_setup import pack_scene_frames
    scene = scene_from_toml(ORIGINS, tmp_path)
    payload = frame_payload(scene)
    del payload["textures"]["frames"]               # the page makes its own
    out = engine_script(webgl2, FRAME_SETUP_JS, payload, view_of(scene))
    assert "error" not in out, out
    basis = scene.camera.basis()
    want = frame_rows(pack_scene_frames(scene, basis, scene.camera.time)).ravel()
    got = np.frombuffer(base64.b64decode(out["frames"]), np.float32)
    np.testing.assert_allclose(got, want, rtol=3e-7, atol=1e-12)
    for name, value in view_uniform_values(basis, (0.5, 0.5)).items():
        np.testing.assert_allclose(out["uniforms"][name][1], value, rtol=3e-7, atol=1e-12,
                                   err_msg=name)
    assert_agrees(page_image(scene, out), renderer.render(scene), "webgl_page_origins")


def test_a_prepared_scene_renders_at_any_imaging_time(gl):
    """render(prepared, imaging_time), the interface of Renderer.render: each frame is the
    image of the scene with its camera at that time."""
    scene = builtin("bars_approach", width=64, height=48)
    prepared = tbuffer.prepare(scene)
    for t in (scene.camera.time - 2.0, scene.camera.time + 1.5):
        frame = gl.render(prepared, t)
        at = scene.copy()
        at.camera.time = t
        np.testing.assert_array_equal(frame.prim_id, gl.render(at).prim_id)
        np.testing.assert_array_equal(frame.t, gl.render(at).t)
    with pytest.raises(TypeError, match="imaging_time is for a prepared scene"):
        gl.render(scene, 1.0)


@pytest.mark.parametrize("name, beta", [("teapot", (0.9, 0.0, 0.0)), ("spheres", None),
                                        ("doppler_lamps", None)])
def test_merged_hits_give_the_drawn_image(gl, name, beta):
    """setup.comp's merged hits (GLRenderer.merge_hits): a triangle whose trimmed box has
    at most that many pixel centres that pass the exact test is not drawn, its hits are
    merged on the host and taken in the resolve as the depth test would keep them
    (renderer.py _merge_hits, best_hits; resolve.frag TB_MERGED).
    With 1, the default and 36 (every trimmed triangle) the image is that of drawing every
    triangle, bit for bit; each merged triangle is one point less, and with more than one
    hit allowed some triangles merge several."""
    from tbuffer.opengl.renderer import MERGE_HITS
    scene = builtin(name, width=160, height=120, beta=beta)
    drawn = tbuffer.GLRenderer(context=gl.ctx)
    drawn.merge_singles = False
    ref = drawn.render(scene)
    points = []
    for hits in (1, MERGE_HITS, 36):
        merging = tbuffer.GLRenderer(context=gl.ctx)
        merging.merge_hits = hits
        assert_same_bits(merging.render(scene), ref)
        tri = merging._singles[0]                   # (each merged hit's triangle)
        merged, per_triangle = np.unique(tri, return_counts=True)
        assert merging.last_points + len(merged) == drawn.last_points
        assert per_triangle.max() <= hits
        assert len(tri) == len(merged) if hits == 1 else len(tri) >= len(merged)
        if name == "teapot" and hits > 1:   # (the others' small triangles: single hits here)
            assert len(tri) > len(merged)
        points.append(merging.last_points)
    assert points[0] >= points[1] >= points[2] and (name != "teapot" or points[0] > points[1])


def test_merged_hits_of_coplanar_duplicates_keep_the_larger_index(gl, renderer, tmp_path):
    """Four copies of one finely divided plane, its triangles so small in the image that
    every one's hits are merged (merge_hits 36): equal keys at a pixel from several merged
    triangles, and from merged and drawn ones (merge_hits 4), resolve to the last copy's
    triangle, as the OpenCL key's tie-break and the draw's."""
    path = tmp_path / "duplicates.toml"
    path.write_text(DUPLICATES.replace("divisions = 3", "divisions = 12"))
    scene = tbuffer.load_scene(path)
    ref = renderer.render(scene)
    drawn = tbuffer.GLRenderer(context=gl.ctx)
    drawn.merge_singles = False
    want = drawn.render(scene)
    for hits, every in ((36, True), (4, False)):
        merging = tbuffer.GLRenderer(context=gl.ctx)
        merging.merge_hits = hits
        img = merging.render(scene)
        assert img.covered.sum() > 100 and np.all(img.obj_id[img.covered] == 3)
        np.testing.assert_array_equal(img.prim_id, ref.prim_id)
        assert_same_bits(img, want)
        assert (merging.last_points == 0) == every and len(merging._singles[0]) > 0


@pytest.mark.slow
def test_opengl_speed_script_times_the_frames_parts(capsys, gl):
    """bench/opengl_speed.py --parts: each part of the OpenGL frame with glFinish around it,
    every part there, and the renderer's methods unwrapped afterwards."""
    import runpy
    from pathlib import Path
    bench = Path(__file__).resolve().parent.parent / "bench" / "opengl_speed.py"
    res = runpy.run_path(str(bench))["main"](["--frames", "2", "--size", "32", "--parts"])
    out = capsys.readouterr().out
    parts = res["opengl_parts_ms"]
    assert set(parts) == {"setup pass + index list", "merge", "resolve", "read-backs", "draw",
                          "rest (host)"}
    assert all(v["cpu"] >= 0 and v["wall"] > 0 for k, v in parts.items() if k != "rest (host)")
    assert "OpenGL frame parts" in out and "points drawn" in out
