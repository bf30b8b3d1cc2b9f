"""`texture = "FILE"`: a texel (sRGB PNG/JPEG decoded to linear, EXR linear) multiplies the
object's colour, bilinear, wrap mode repeat. Closed form: a quad at rest read at its
analytic (u, v); the two renderers agree on textured shapes passing at 0.9c; bad input."""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image as PILImage

from tbuffer.errors import SceneError
from tbuffer.textures import load_texture

from conftest import run_main, saved_on_failure, scene_from_toml

# 4 x 3 texels, every one different (8-bit sRGB codes), row 0 the image's top row
CODES = np.array([[[255, 0, 0], [200, 40, 10], [90, 160, 30], [10, 20, 250]],
                  [[128, 128, 128], [0, 255, 0], [64, 32, 16], [250, 250, 5]],
                  [[0, 0, 255], [30, 200, 220], [180, 90, 140], [255, 255, 255]]], np.uint8)


def decoded(codes: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 sRGB decoding, written out here (the test's own)."""
    c = codes / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def bilinear(tex: np.ndarray, u: np.ndarray, v: np.ndarray) -> np.ndarray:
    """tex (H, W, 3) at (u, v), v = 0 the bottom row, texel centres at (i + 0.5) / W, repeat."""
    h, w, _ = tex.shape
    x, y = u * w - 0.5, (1.0 - v) * h - 0.5
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    ax, ay = (x - x0)[..., None], (y - y0)[..., None]
    t = lambda r, c: tex[r % h, c % w]
    return ((1 - ay) * ((1 - ax) * t(y0, x0) + ax * t(y0, x0 + 1))
            + ay * ((1 - ax) * t(y0 + 1, x0) + ax * t(y0 + 1, x0 + 1)))


QUAD_AT_REST = """
[camera]
fov = 60.0
width = 48
height = 40
[render]
shading = "flat"
[[objects]]
OBJECT
texture = "tex.png"
color = [0.5, 1.0, 0.8]
"""
PLANE = 'shape = "plane"\ncenter = [0.0, 0.0, -3.0]\nnormal = [0.0, 0.0, 1.0]\nsize = [2.0, 2.0]'
# the same quad as an OBJ, vt (0, 0) at its bottom-left corner (OBJ: v = 0 is the bottom row)
QUAD_OBJ = ("v -1 -1 -3\nv 1 -1 -3\nv 1 1 -3\nv -1 1 -3\nvt 0 0\nvt 1 0\nvt 1 1\nvt 0 1\n"
            "f 1/1 2/2 3/3\nf 1/1 3/3 4/4\n")


@pytest.mark.parametrize("shape", ["plane", "obj"])
def test_a_quad_at_rest_shows_its_texture_at_the_analytic_uv(shape, renderer, tracer, tmp_path):
    PILImage.fromarray(CODES).save(tmp_path / "tex.png")
    (tmp_path / "quad.obj").write_text(QUAD_OBJ)
    obj = PLANE if shape == "plane" else 'shape = "mesh"\npath = "quad.obj"'
    scene = scene_from_toml(QUAD_AT_REST.replace("OBJECT", obj), tmp_path)
    d = scene.camera.basis().pixel_directions()
    p = d * (-3.0 / d[..., 2:3])                        # pixel-centre rays on the plane z = -3
    inner = (np.abs(p[..., 0]) < 0.97) & (np.abs(p[..., 1]) < 0.97)
    assert inner.sum() > 300
    expect = np.array([0.5, 1.0, 0.8]) * bilinear(decoded(CODES), (p[..., 0] + 1) / 2,
                                                   (p[..., 1] + 1) / 2)
    for name, render in (("tbuffer", renderer.render), ("raytrace", tracer.render)):
        img = render(scene)
        with saved_on_failure(f"texture_quad_{shape}_{name}", image=img):
            np.testing.assert_allclose(img.rgb[inner], expect[inner], rtol=1e-4, atol=1e-5)
            # orientation: the top-left texel (pure red) around its centre, (u, v) = (1/8, 5/6)
            top_left = (np.abs(p[..., 0] + 0.75) < 0.1) & (np.abs(p[..., 1] - 2 / 3) < 0.1)
            assert top_left.sum() >= 2
            assert np.all(img.rgb[top_left][:, 0] > 2 * img.rgb[top_left][:, 1:].max(axis=1))


def test_exr_textures_are_linear_and_sixteen_bit_pngs_decode(tmp_path):
    from tbuffer.image import Image
    lin = np.random.default_rng(1).random((5, 7, 3)).astype(np.float32)
    Image(rgb=lin, t=np.zeros((5, 7), np.float32), z=np.zeros((5, 7), np.float32),
          prim_id=np.zeros((5, 7), np.uint32), obj_id=np.zeros((5, 7), np.uint32)
          ).save(tmp_path / "t.exr")
    np.testing.assert_array_equal(load_texture(tmp_path / "t.exr"), lin)
    grey = (np.arange(12, dtype=np.uint16).reshape(3, 4) * 5000)
    PILImage.fromarray(grey).save(tmp_path / "g16.png")
    tex = load_texture(tmp_path / "g16.png")
    np.testing.assert_allclose(tex[..., 1], decoded(grey / 65535.0 * 255.0), rtol=1e-6)


TEXTURED_AT_09C = """
[camera]
position = [0.0, 0.5, 0.0]
look_at = [0.0, -0.3, -6.0]
fov = 55.0
width = 80
height = 64
[render]
shading = "SHADING"
ambient = 0.1
spp = 4
[[frames]]
name = "ship"
beta = [0.9, 0.0, 0.0]
origin_time = -6.0
[[objects]]
shape = "sphere"
frame = "ship"
center = [-2.5, 0.0, -6.0]
radius = 1.3
subdivisions = 3
normals = "smooth"
texture = "checker.png"
[[objects]]
shape = "box"
frame = "ship"
center = [2.0, 0.0, -6.0]
size = [1.5, 1.5, 1.5]
texture = "tex.png"
color = [0.9, 0.8, 0.7]
[[objects]]
shape = "cylinder"
center = [0.0, -0.5, -9.0]
radius = 0.8
height = 1.5
texture = "checker.png"
[[objects]]
shape = "plane"
center = [0.0, -1.5, -6.0]
size = [14.0, 14.0]
texture = "tex.png"
[[lights]]
position = [2.0, 6.0, 2.0]
intensity = 60.0
"""


def checker(n=8, size=64) -> np.ndarray:
    i, j = np.mgrid[0:size, 0:size] * n // size
    c = np.where(((i + j) % 2)[..., None] == 0, [230, 220, 40], [30, 60, 200])
    return c.astype(np.uint8)


@pytest.mark.parametrize("shading", ["lambert", "flat"])
def test_renderers_agree_on_textured_shapes_at_09c(shading, renderer, tracer, tmp_path):
    PILImage.fromarray(CODES).save(tmp_path / "tex.png")
    PILImage.fromarray(checker()).save(tmp_path / "checker.png")
    scene = scene_from_toml(TEXTURED_AT_09C.replace("SHADING", shading), tmp_path)
    ref = renderer.render(scene)
    img = tracer.render(scene)
    with saved_on_failure(f"texture_agree_{shading}", raytrace=img, tbuffer=ref):
        assert ref.info["spp"] == 4      # the sub-pixel samples read the textures too
        covered = ref.covered | img.covered
        assert covered.sum() > 2000 and set(np.unique(ref.obj_id[ref.covered])) == {0, 1, 2, 3}
        assert (ref.prim_id == img.prim_id)[covered].mean() >= 0.99
        same = (ref.prim_id == img.prim_id) & ref.covered
        np.testing.assert_allclose(img.rgb[same], ref.rgb[same], rtol=1e-3, atol=1e-5)
        # the texture shows: the checker's two colours on the sphere differ a lot
        sphere = same & (ref.obj_id == 0)
        assert np.ptp(ref.rgb[sphere][:, 2] / ref.rgb[sphere].sum(axis=1).clip(1e-6)) > 0.3


@pytest.mark.parametrize("setup, message", [
    (lambda d: None, "texture file not found"),
    (lambda d: (d / "tex.png").write_text("not a picture"), "cannot read texture"),
    (lambda d: PILImage.fromarray(CODES).save(d / "tex.png", format="GIF"), "GIF image"),
    (lambda d: (d / "tex.png").mkdir(), "texture file not found"),
])
def test_bad_texture_files_are_one_line_errors(setup, message, tmp_path, capsys):
    setup(tmp_path)
    path = tmp_path / "scene.toml"
    path.write_text(QUAD_AT_REST.replace("OBJECT", PLANE))
    for command in ("render", "raytrace"):
        assert run_main(command, path, "-o", tmp_path / "x.exr") == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:") and message in err[0], err
    assert not (tmp_path / "x.exr").exists()


def test_bad_texture_keys_and_combinations_are_errors(renderer, tracer, tmp_path):
    PILImage.fromarray(CODES).save(tmp_path / "tex.png")
    with pytest.raises(SceneError, match="'objects\\[0\\].texture' must be a string"):
        scene_from_toml(QUAD_AT_REST.replace("OBJECT", PLANE).replace('"tex.png"', "3"),
                        tmp_path)
    from tbuffer.geometry import build_geometry
    (tmp_path / "bare.obj").write_text("v -1 -1 -3\nv 1 -1 -3\nv 1 1 -3\nf 1 2 3\n")
    scene = scene_from_toml(QUAD_AT_REST.replace("OBJECT", 'shape = "mesh"\npath = "bare.obj"'),
                            tmp_path)
    with pytest.raises(SceneError, match="has no texture coordinates"):
        build_geometry(scene)
    from tbuffer.image import Image
    bad = np.full((2, 2, 3), 2.0, np.float32)
    Image(rgb=bad, t=np.zeros((2, 2), np.float32), z=np.zeros((2, 2), np.float32),
          prim_id=np.zeros((2, 2), np.uint32), obj_id=np.zeros((2, 2), np.uint32)
          ).save(tmp_path / "bright.exr")
    with pytest.raises(SceneError, match=r"must lie in \[0, 1\]"):
        load_texture(tmp_path / "bright.exr")


def test_the_builtin_textured_scene_renders_alike_from_any_folder(renderer, tracer, tmp_path,
                                                                 monkeypatch):
    import tbuffer
    monkeypatch.chdir(tmp_path)                    # its textures ship beside the scene
    scene = tbuffer.load_scene("textured", width=64, height=48)
    assert scene.render.spp == 4 and {o.normals for o in scene.objects} == {"smooth", "flat"}
    assert all(o.texture is not None and o.texture.is_file() for o in scene.objects)
    ref = renderer.render(scene)
    img = tracer.render(scene)
    with saved_on_failure("builtin_textured", raytrace=img, tbuffer=ref):
        assert set(np.unique(ref.obj_id[ref.covered])) == {0, 1, 2}
        covered = ref.covered | img.covered
        assert (ref.prim_id == img.prim_id)[covered].mean() >= 0.99
        close = np.all(np.abs(img.rgb - ref.rgb) <= 1e-3 * np.abs(ref.rgb) + 1e-5, axis=-1)
        assert close.mean() > 0.99


def test_doppler_palettes_skip_smooth_untextured_rows(tmp_path):
    """A smooth untextured sphere (its triangles have shading rows too) before a textured box
    under doppler = true: only the box's rows get a palette map (the sphere keeps its own
    colour), and the scene is renderable (textured Doppler: tests/test_doppler_textures.py)."""
    from tbuffer.checks import check_renderable
    from tbuffer.geometry import build_geometry
    from tbuffer.textures import doppler_palettes
    PILImage.fromarray(CODES).save(tmp_path / "tex.png")
    scene = scene_from_toml("""
[camera]
width = 8
height = 8
[render]
doppler = true
[[objects]]
name = "plain ball"
shape = "sphere"
center = [-1.0, 0.0, -5.0]
normals = "smooth"
[[objects]]
name = "painted box"
shape = "box"
center = [1.0, 0.0, -5.0]
texture = "tex.png"
""", tmp_path)
    geometry = build_geometry(scene)
    check_renderable(scene, geometry)
    pal = doppler_palettes(scene, geometry)
    rows = geometry.shading_index
    ball = pal.row_map[rows[(rows >= 0) & (geometry.obj_index == 0)]]
    box = pal.row_map[rows[(rows >= 0) & (geometry.obj_index == 1)]]
    assert len(ball) and np.all(ball == -1) and len(box) and np.all(box == 0)
    assert len(pal) == 1 and pal.maps[0].shape == CODES.shape[:2]
    # 12 distinct texels: kept exactly, colour x texel
    np.testing.assert_array_equal(pal.colors[pal.maps[0]],
                                  0.8 * load_texture(tmp_path / "tex.png").astype(np.float64))


# 12 texels: over twice the limit (PIL's error), over the limit only (PIL's warning)
@pytest.mark.parametrize("limit", [4, 8])
def test_decompression_bombs_are_one_line_errors_naming_the_object(limit, tmp_path, capsys,
                                                                   monkeypatch):
    """PIL's DecompressionBombError (and its warning, over the limit but under twice it)."""
    monkeypatch.setattr(PILImage, "MAX_IMAGE_PIXELS", limit)
    PILImage.fromarray(CODES).save(tmp_path / "tex.png")
    path = tmp_path / "scene.toml"
    path.write_text(QUAD_AT_REST.replace("OBJECT", 'name = "poster"\n' + PLANE))
    for command in ("render", "raytrace"):
        assert run_main(command, path, "-o", tmp_path / "x.exr") == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:"), err
        assert "cannot read texture" in err[0] and "object 0 (poster)" in err[0], err
    assert not (tmp_path / "x.exr").exists()


def test_texture_read_errors_name_the_object(tmp_path):
    from tbuffer.geometry import build_geometry
    (tmp_path / "tex.png").write_text("not a picture")
    scene = scene_from_toml(QUAD_AT_REST.replace("OBJECT", 'name = "poster"\n' + PLANE),
                            tmp_path)
    with pytest.raises(SceneError, match=r"object 0 \(poster\).*cannot read texture"):
        build_geometry(scene)


# Closed-form checks of each builder's texture coordinates against docs/scenes.md's table
def _same_u(u, expect):
    """u equal modulo 1 (the seam's unwrapping adds 1 to some corners)."""
    np.testing.assert_allclose((u - expect + 0.5) % 1.0 - 0.5, 0.0, atol=1e-9)


def test_sphere_uv_is_equirectangular_about_y():
    from tbuffer.shapes import build_mesh
    centre = np.array([0.5, -1.0, 2.0])
    m = build_mesh("sphere", {"center": centre, "radius": 2.0, "subdivisions": 2})
    d = (m.vertices[m.faces] - centre) / 2.0                 # unit directions (M, 3, 3)
    x, y, z = d[..., 0], d[..., 1], d[..., 2]
    uv = m.corner_uv
    np.testing.assert_allclose(uv[..., 1], 0.5 + np.arcsin(np.clip(y, -1, 1)) / np.pi, atol=1e-9)
    pole = np.hypot(x, z) < 1e-9
    assert pole.sum() > 0
    _same_u(uv[..., 0][~pole], 0.5 + np.arctan2(x, z)[~pole] / (2 * np.pi))
    # 0.5 facing +z, growing towards +x
    front = np.all(z > 0.9, axis=1)
    assert front.sum() > 0 and np.all(np.abs(uv[front][..., 0] - 0.5) < 0.1)
    # seam unwrapped: no triangle's corners more than half a turn apart
    u_faces = np.where(pole, np.nan, uv[..., 0])
    assert np.nanmax(np.nanmax(u_faces, 1) - np.nanmin(u_faces, 1)) < 0.5
    # a pole corner takes the mean u of its triangle's other corners
    rows, cols = np.nonzero(pole)
    others = (uv[rows, :, 0].sum(1) - uv[rows, cols, 0]) / 2
    np.testing.assert_allclose(uv[rows, cols, 0], others, atol=1e-12)


# box faces: outward normal -> (u direction, v direction), from docs/scenes.md: v along +y
# on the sides, towards -z on top, +z on the bottom; u = v x normal
BOX_FACE_AXES = {(0, 0, 1): ((1, 0, 0), (0, 1, 0)), (0, 0, -1): ((-1, 0, 0), (0, 1, 0)),
                 (1, 0, 0): ((0, 0, -1), (0, 1, 0)), (-1, 0, 0): ((0, 0, 1), (0, 1, 0)),
                 (0, 1, 0): ((1, 0, 0), (0, 0, -1)), (0, -1, 0): ((1, 0, 0), (0, 0, 1))}


def test_box_uv_puts_the_whole_image_upright_on_each_face():
    from tbuffer.shapes import build_mesh
    centre, size = np.array([1.0, 2.0, -3.0]), np.array([2.0, 0.5, 4.0])
    m = build_mesh("box", {"center": centre, "size": size})
    tri = m.vertices[m.faces]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    rel = (tri - centre) / size                               # in [-0.5, 0.5]
    seen = set()
    for i, n in enumerate(normal):
        key = tuple(int(k) for k in np.sign(np.round(n, 9)))
        u_dir, v_dir = BOX_FACE_AXES[key]
        seen.add(key)
        np.testing.assert_allclose(m.corner_uv[i, :, 0], rel[i] @ u_dir + 0.5, atol=1e-12)
        np.testing.assert_allclose(m.corner_uv[i, :, 1], rel[i] @ v_dir + 0.5, atol=1e-12)
    assert len(seen) == 6


def test_cylinder_uv_wraps_the_side_and_maps_the_caps():
    from tbuffer.shapes import build_mesh
    centre, r, h = np.array([0.0, 1.0, -2.0]), 0.7, 1.6
    m = build_mesh("cylinder", {"center": centre, "radius": r, "height": h, "sides": 12})
    tri = m.vertices[m.faces]
    rel = tri - centre
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    top, bottom = normal[:, 1] > 0.999, normal[:, 1] < -0.999
    side = ~(top | bottom)
    assert top.sum() and bottom.sum() and side.sum()
    x, y, z = rel[..., 0], rel[..., 1], rel[..., 2]
    uv = m.corner_uv
    # side: as the sphere's about the axis (+y), v 0 at the base to 1 at the top
    _same_u(uv[side][..., 0], 0.5 + np.arctan2(x[side], z[side]) / (2 * np.pi))
    np.testing.assert_allclose(uv[side][..., 1], y[side] / h + 0.5, atol=1e-12)
    assert np.max(np.ptp(uv[side][..., 0], axis=1)) < 0.5
    # caps: the image across the diameter, upright from outside (as the box's top, bottom)
    for cap, (u_dir, v_dir) in ((top, BOX_FACE_AXES[(0, 1, 0)]),
                                (bottom, BOX_FACE_AXES[(0, -1, 0)])):
        np.testing.assert_allclose(uv[cap][..., 0], rel[cap] @ u_dir / (2 * r) + 0.5, atol=1e-12)
        np.testing.assert_allclose(uv[cap][..., 1], rel[cap] @ v_dir / (2 * r) + 0.5, atol=1e-12)


def bezier(cp, u, v):
    """Newell patch control points cp (4, 4, 3) at (u, v) (u along the first index)."""
    b = lambda t: np.stack([(1 - t) ** 3, 3 * t * (1 - t) ** 2, 3 * t ** 2 * (1 - t), t ** 3], -1)
    return np.einsum("ni,nj,nijk->nk", b(u), b(v), cp)


def teapot_patches(n):
    """The control points (M, 4, 4, 3) of each triangle's patch of a teapot tessellated n x n
    (faces: every quad's first triangle, then every second one, patch by patch)."""
    from tbuffer.shapes import _teapot_data
    control, patches = _teapot_data()
    cp = control[patches].reshape(len(patches), 4, 4, 3)
    per_patch = np.repeat(np.arange(len(patches)), n * n)
    return cp[np.concatenate([per_patch, per_patch])]


def test_teapot_uv_is_each_patch_parameters():
    from tbuffer.shapes import build_mesh
    n = 5
    m = build_mesh("teapot", {"tessellation": n, "scale": 1.0})
    cp = teapot_patches(n)
    assert len(cp) == len(m.faces)
    uv = m.corner_uv
    assert uv.min() == 0.0 and uv.max() == 1.0
    for k in range(3):
        p = bezier(cp, uv[:, k, 0], uv[:, k, 1])
        offset = m.vertices[m.faces[:, k]] - p                # the centring shift, one for all
        np.testing.assert_allclose(offset, np.broadcast_to(offset[0], offset.shape), atol=1e-9)
