"""Textures under `render.doppler = true` (docs/doppler.md, "Textures"): colour x texel is
quantised to a palette per textured object (tbuffer/textures.py), each palette colour a
material of the Doppler tables; the four bilinear texels' Doppler-shifted colours are blended
with the bilinear weights. Closed forms: a one-colour texture is the untextured object of
that colour; the inside of a checker cell is the untextured object of the cell's colour
(moving at 0.9c, and flat shading at rest). The renderers agree (the tolerance of
test_spectral's Doppler agreement); quantisation is deterministic and keeps few-colour
textures exactly."""
from __future__ import annotations

import numpy as np
import pytest
from PIL import Image as PILImage

import tbuffer
from tbuffer.textures import DOPPLER_PALETTE_SIZE, load_texture, quantise

from conftest import saved_on_failure, scene_from_toml

A, B = [230, 220, 40], [30, 60, 200]          # the checker's two sRGB codes


def checker(cells=4, texels=4) -> np.ndarray:
    """(cells * texels)^2 texels, cells x cells squares of texels x texels each."""
    i, j = np.mgrid[0:cells * texels, 0:cells * texels] // texels
    return np.where(((i + j) % 2)[..., None] == 0, A, B).astype(np.uint8)


def photo(size=48) -> np.ndarray:
    """A smooth, photo-like image with hundreds of distinct colours (deterministic), of
    moderate saturation: the cross-frame tables' error grows to ~4e-3 for the most saturated
    colours (docs/doppler.md, section 7), above the agreement tolerance's 99th percentile
    if a whole plane has them."""
    y, x = np.mgrid[0:size, 0:size] / size
    rgb = np.stack([0.5 + 0.3 * np.sin(6 * x + 2 * y), 0.5 + 0.3 * np.cos(5 * y - 3 * x * y),
                    0.5 + 0.3 * np.sin(4 * (x + y) ** 2)], axis=-1)
    return np.round(rgb * 255).astype(np.uint8)


MOVING = """
[camera]
fov = 55.0
width = 64
height = 48
[render]
shading = "SHADING"
ambient = 0.1
doppler = true
searchlight = SEARCHLIGHT
[[frames]]
name = "ship"
beta = [0.9, 0.0, 0.0]
origin_time = -6.0
[[objects]]
shape = "box"
frame = "ship"
center = [0.5, 0.0, -6.0]
size = [1.5, 1.5, 1.5]
OBJECT0
[[objects]]
shape = "plane"
frame = "ship"
center = [0.0, -1.5, -6.0]
size = [14.0, 14.0]
OBJECT1
[[lights]]
frame = "ship"
position = [2.0, 6.0, -4.0]
intensity = 40.0
[[lights]]
position = [-3.0, 4.0, 0.0]
blackbody = 4000.0
intensity = 30.0
"""


def moving(tmp_path, obj0, obj1, shading="lambert", searchlight=True, beta=0.9):
    return scene_from_toml(MOVING.replace("OBJECT0", obj0).replace("OBJECT1", obj1)
                           .replace("beta = [0.9,", f"beta = [{beta},")
                           .replace("SHADING", shading)
                           .replace("SEARCHLIGHT", str(searchlight).lower()), tmp_path)


def assert_agree(fast, ref):
    """test_spectral.test_both_renderers_agree_on_doppler_colour's criteria."""
    from tbuffer.tools.diff import compare
    same = (fast.obj_id == ref.obj_id) & fast.covered
    assert same.sum() >= 0.99 * (fast.covered | ref.covered).sum()
    np.testing.assert_allclose(fast.extra["D"][same], ref.extra["D"][same], rtol=1e-5)
    scale = np.abs(ref.rgb[same]).max(-1, keepdims=True) + 1e-30
    err = np.abs(fast.rgb[same] - ref.rgb[same]).max(-1, keepdims=True) / scale
    assert np.median(err) < 1e-4 and np.percentile(err, 99) < 2e-3
    k = 0.18 / float(np.median(ref.rgb[same] @ [0.2126, 0.7152, 0.0722]))
    a = tbuffer.Image(ref.rgb * k, ref.t, ref.z, ref.prim_id, ref.obj_id)
    b = tbuffer.Image(fast.rgb * k, fast.t, fast.z, fast.prim_id, fast.obj_id)
    metrics = compare(a, b)
    assert metrics["psnr"] > 60.0 and metrics["flip_mean"] < 0.01


# (cases on one xdist worker: they share the Doppler tables, built once a process)
@pytest.mark.xdist_group("doppler_textures_09c")
@pytest.mark.parametrize("shading, searchlight", [("lambert", True), ("lambert", False),
                                                  ("flat", True)])
def test_renderers_agree_on_doppler_textures_at_09c(renderer, tracer, tmp_path, shading,
                                                    searchlight):
    """A 2-colour checker on a box and a photo-like texture (more colours than the palette)
    on a plane, at 0.9c; a light with them and a blackbody in the camera frame."""
    PILImage.fromarray(checker()).save(tmp_path / "checker.png")
    PILImage.fromarray(photo()).save(tmp_path / "photo.png")
    scene = moving(tmp_path, 'texture = "checker.png"\ncolor = [0.9, 0.8, 0.7]',
                   'texture = "photo.png"', shading, searchlight)
    fast, ref = renderer.render(scene), tracer.render(scene)
    with saved_on_failure(f"doppler_texture_{shading}_{searchlight}", tbuffer=fast,
                          raytrace=ref):
        assert_agree(fast, ref)
        info = fast.info["doppler"]
        assert info["palettes"] == 2
        assert info["palette_colors"] == 2 + DOPPLER_PALETTE_SIZE
        assert set(np.unique(fast.obj_id[fast.covered])) == {0, 1}


@pytest.mark.parametrize("shading", ["lambert", "flat"])
def test_a_one_colour_texture_is_the_untextured_object_of_that_colour(renderer, tracer,
                                                                      tmp_path, shading):
    PILImage.fromarray(np.full((5, 7, 3), [200, 100, 50], np.uint8)).save(tmp_path / "one.png")
    texel = load_texture(tmp_path / "one.png")[0, 0].astype(np.float64)
    color = np.array([0.9, 0.8, 0.7])
    product = ", ".join(repr(float(v)) for v in color * texel)
    textured = moving(tmp_path, 'texture = "one.png"\ncolor = [0.9, 0.8, 0.7]',
                      'texture = "one.png"\ncolor = [0.9, 0.8, 0.7]', shading)
    plain = moving(tmp_path, f"color = [{product}]", f"color = [{product}]", shading)
    for name, r in (("tbuffer", renderer), ("raytrace", tracer)):
        a, b = r.render(textured), r.render(plain)
        with saved_on_failure(f"doppler_one_colour_{name}_{shading}", textured=a, plain=b):
            assert a.covered.sum() > 1000
            np.testing.assert_array_equal(a.prim_id, b.prim_id)
            if name == "tbuffer":       # the same table material, the same lookups
                np.testing.assert_array_equal(a.rgb, b.rgb)
            else:                       # its untextured colours are float32 (per triangle)
                scale = np.abs(b.rgb).max(-1, keepdims=True) + 1e-30
                assert np.abs(a.rgb - b.rgb).max() / scale.max() < 1e-6
                assert np.all(np.abs(a.rgb - b.rgb) <= 1e-6 * scale)
            if name == "tbuffer":       # one palette colour per object
                assert a.info["doppler"]["palette_colors"] == 2


@pytest.mark.parametrize("beta, shading", [(0.9, "lambert"), (0.0, "flat")])
def test_checker_cells_are_the_untextured_object_of_each_colour(renderer, tracer, tmp_path,
                                                               beta, shading):
    """Where all four bilinear texels lie in one cell of the checker (a texel centre and
    around it), the pixel equals the untextured object of that cell's colour: moving at
    0.9c (lambert), and at rest (flat: the colour itself)."""
    PILImage.fromarray(checker()).save(tmp_path / "checker.png")
    tex = load_texture(tmp_path / "checker.png").astype(np.float64)
    colors = [tex[0, 0], tex[0, 4]]
    scenes = []
    for obj in ['texture = "checker.png"\ncolor = [1.0, 1.0, 1.0]'] + [
            "color = [" + ", ".join(repr(float(v)) for v in c) + "]" for c in colors]:
        scenes.append(moving(tmp_path, obj, obj, shading, beta=beta))
    for name, r in (("tbuffer", renderer), ("raytrace", tracer)):
        tex_img, a_img, b_img = (r.render(s) for s in scenes)
        with saved_on_failure(f"doppler_checker_cells_{name}_{beta}", textured=tex_img,
                              a=a_img, b=b_img):
            cov = tex_img.covered
            assert cov.sum() > 1000
            close = [np.all(np.abs(tex_img.rgb - o.rgb)
                            <= 1e-6 * np.abs(o.rgb).max(-1, keepdims=True) + 1e-30, axis=-1)
                     & cov for o in (a_img, b_img)]
            # cell interiors: 9/16 of each cell's area; both colours show
            assert (close[0] | close[1]).sum() > 0.4 * cov.sum()
            assert close[0].sum() > 0.1 * cov.sum() and close[1].sum() > 0.1 * cov.sum()
            if beta == 0.0:             # flat at rest: the Doppler colour is the colour
                for c, m in zip(colors, close):
                    np.testing.assert_allclose(tex_img.rgb[m], np.broadcast_to(c, (m.sum(), 3)),
                                               rtol=2e-5, atol=1e-6)


def test_palettes_are_deterministic_and_keep_few_colours_exactly():
    from tbuffer.textures import srgb_to_linear
    few = srgb_to_linear(checker() / 255.0)
    palette, index = quantise(few)
    assert len(palette) == 2
    np.testing.assert_array_equal(palette[index], few)          # exact: no quantisation
    img = srgb_to_linear(photo() / 255.0)
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 10 * DOPPLER_PALETTE_SIZE
    palette, index = quantise(img)
    assert len(palette) == DOPPLER_PALETTE_SIZE and index.shape == img.shape[:2]
    assert palette.min() >= 0.0 and palette.max() <= 1.0
    again = quantise(img.copy())
    np.testing.assert_array_equal(again[0], palette)
    np.testing.assert_array_equal(again[1], index)
    # each texel takes its nearest palette colour, and the palette is a fair fit
    d = ((img[..., None, :] - palette) ** 2).sum(-1)
    np.testing.assert_array_equal(np.argmin(d, axis=-1), index)
    assert np.sqrt(d.min(-1)).mean() < 0.2      # 16 colours for a 3D colour field


def test_a_gltf_at_rest_under_flat_doppler_shows_factor_times_texture(renderer, tracer,
                                                                      tmp_path):
    """test_gltf's closed form with doppler = true: at rest, flat Doppler shading of a
    colour is the colour (to the tables' float32), and the texture (12 colours: exact in
    the palette) blends linearly, so factor x texture is bilinear as without Doppler; the
    factor-only quad is its one colour."""
    from test_gltf import FACTOR_A, FACTOR_B, PARENT, SCENE, write_gltf
    from test_textures import CODES, bilinear, decoded
    write_gltf(tmp_path / "q.gltf")
    scene = scene_from_toml(SCENE.replace("PATH", "q.gltf").replace("SHADING", "flat")
                            .replace("BETA", "0.0")
                            .replace('shading = "flat"', 'shading = "flat"\ndoppler = true'),
                            tmp_path)
    assert scene.render.doppler
    d = scene.camera.basis().pixel_directions()
    p = d * (-3.0 / d[..., 2:3])
    in_a = (np.abs(p[..., 0]) < 0.97) & (np.abs(p[..., 1]) < 0.97)
    in_b = (np.abs(p[..., 0] - PARENT[0]) < 0.47) & (np.abs(p[..., 1]) < 0.47)
    expect_a = 0.8 * np.array(FACTOR_A) * bilinear(decoded(CODES), (p[..., 0] + 1) / 2,
                                                   (p[..., 1] + 1) / 2)
    for name, render in (("tbuffer", renderer.render), ("raytrace", tracer.render)):
        img = render(scene)
        with saved_on_failure(f"doppler_gltf_quad_{name}", image=img):
            np.testing.assert_allclose(img.rgb[in_a], expect_a[in_a], rtol=1e-4, atol=1e-5)
            np.testing.assert_allclose(img.rgb[in_b], np.broadcast_to(0.8 * np.array(FACTOR_B),
                                                                      (in_b.sum(), 3)),
                                       rtol=2e-5, atol=1e-6)


def test_renderers_agree_on_a_doppler_gltf_at_09c(renderer, tracer, tmp_path):
    from test_gltf import SCENE, write_glb
    write_glb(tmp_path / "q.glb")
    scene = scene_from_toml(SCENE.replace("PATH", "q.glb").replace("SHADING", "lambert")
                            .replace("BETA", "0.9")
                            .replace("ambient = 0.2", "ambient = 0.2\ndoppler = true"),
                            tmp_path)
    fast, ref = renderer.render(scene), tracer.render(scene)
    with saved_on_failure("doppler_gltf_agree", tbuffer=fast, raytrace=ref):
        assert fast.covered.sum() > 200
        assert_agree(fast, ref)


# (cases on one xdist worker: they share the Doppler tables, built once a process)
@pytest.mark.xdist_group("doppler_textured_builtin")
@pytest.mark.parametrize("translucent", [False, True])
def test_renderers_agree_on_the_builtin_textured_scene_with_doppler(renderer, tracer,
                                                                    translucent):
    """`textured` (a globe and a checker box at 0.9c, spp 4) with doppler = true; with a
    translucent floor (the A-Buffer build of the kernel), spp 1. At 64x48: ~2,000 covered
    pixels, each texel blend and Doppler shift its own check (the ray tracer's direct
    integration is most of the cost)."""
    scene = tbuffer.load_scene("textured", width=64, height=48)
    scene.render.doppler = scene.render.searchlight = True
    if translucent:
        scene.objects[2].material.opacity = 0.5
        scene.render.spp = 1
    fast, ref = renderer.render(scene), tracer.render(scene)
    with saved_on_failure(f"doppler_textured_builtin_{translucent}", tbuffer=fast,
                          raytrace=ref):
        assert set(np.unique(fast.obj_id[fast.covered])) == {0, 1, 2}
        assert_agree(fast, ref)
