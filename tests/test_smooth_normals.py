"""normals = "smooth": vertex normals interpolated at the hit, in both renderers.

Closed form: a coarse icosphere lit by a point light against the exact sphere's Lambert
shading; agreement of the two renderers on smooth shapes passing at 0.9c; bad input."""
from __future__ import annotations

import re

import numpy as np
import pytest

from tbuffer.errors import SceneError
from tbuffer.shapes import build_mesh

from conftest import run_main, saved_on_failure, scene_from_toml

CENTRE, RADIUS, LIGHT, POWER = np.array([0.0, 0.0, -4.0]), 1.0, np.array([3.0, 3.0, 0.0]), 20.0

COARSE_SPHERE = """
[camera]
fov = 40.0
width = 96
height = 96
[render]
shading = "lambert"
[[objects]]
shape = "sphere"
center = [0.0, 0.0, -4.0]
radius = 1.0
subdivisions = 3
normals = "NORMALS"
color = [0.5, 0.5, 0.5]
[[lights]]
position = [3.0, 3.0, 0.0]
intensity = 20.0
"""


def exact_sphere_lambert(scene):
    """Per pixel centre: 0.5 * I max(0, cos) / r^2 on the exact sphere, NaN off it."""
    d = scene.camera.basis().pixel_directions()            # (H, W, 3) unit, from the camera
    b = np.einsum("hwk,k->hw", d, -CENTRE)
    disc = b * b - (CENTRE @ CENTRE - RADIUS ** 2)
    s = -b - np.sqrt(np.where(disc > 0, disc, np.nan))
    p = s[..., None] * d
    n = (p - CENTRE) / RADIUS
    to_light = LIGHT - p
    r2 = np.einsum("hwk,hwk->hw", to_light, to_light)
    cos = np.einsum("hwk,hwk->hw", n, to_light) / np.sqrt(r2)
    return 0.5 * POWER * np.maximum(cos, 0.0) / r2


@pytest.mark.parametrize("which", ["tbuffer", "raytrace"])
def test_smooth_coarse_sphere_matches_the_exact_sphere(which, renderer, tracer, tmp_path):
    render = renderer.render if which == "tbuffer" else tracer.render
    errors = {}
    for normals in ("flat", "smooth"):
        scene = scene_from_toml(COARSE_SPHERE.replace("NORMALS", normals), tmp_path)
        assert build_mesh("sphere", scene.objects[0].params).faces.shape == (1280, 3)
        img = render(scene)
        expect = exact_sphere_lambert(scene)
        # lit pixels inside both outlines, away from the terminator
        lit = img.covered & np.isfinite(expect) & (expect > 0.1 * np.nanmax(expect))
        assert lit.sum() > 1500
        errors[normals] = np.median(np.abs(img.rgb[..., 0][lit] / expect[lit] - 1.0))
    assert errors["smooth"] < 0.01, errors
    assert errors["flat"] > 0.02, errors          # the facets miss it: the test can fail


SMOOTH_AT_09C = """
[camera]
position = [0.0, 0.5, 0.0]
look_at = [0.0, -0.3, -6.0]
fov = 55.0
width = 80
height = 64
time = 0.0
[render]
shading = "lambert"
ambient = 0.05
shadows = SHADOWS
[[frames]]
name = "ship"
beta = [0.9, 0.0, 0.0]
origin_time = -6.0
[[objects]]
shape = "sphere"
frame = "ship"
center = [-2.5, 0.0, -6.0]
subdivisions = 2
radius = 1.3
normals = "smooth"
color = [0.8, 0.3, 0.2]
[[objects]]
shape = "teapot"
frame = "ship"
center = [2.5, 0.0, -6.0]
scale = 0.7
tessellation = 6
normals = "smooth"
[[objects]]
shape = "cylinder"
center = [0.0, -1.0, -9.0]
radius = 0.8
height = 1.5
sides = 12
normals = "smooth"
color = [0.2, 0.7, 0.3]
[[objects]]
shape = "box"
center = [0.0, -2.2, -7.0]
size = [8.0, 0.4, 6.0]
[[lights]]
position = [2.0, 6.0, 2.0]
intensity = 60.0
[[lights]]
frame = "ship"
position = [0.0, 3.0, -4.0]
intensity = 10.0
"""


@pytest.mark.parametrize("shadows", ["false", "true"])     # true: the tracer's numpy path
def test_renderers_agree_on_smooth_shapes_at_09c(shadows, renderer, tracer, tmp_path):
    scene = scene_from_toml(SMOOTH_AT_09C.replace("SHADOWS", shadows), tmp_path)
    ref = renderer.render(scene)
    img = tracer.render(scene)
    with saved_on_failure(f"smooth_agree_{shadows}", raytrace=img, tbuffer=ref):
        covered = ref.covered | img.covered
        assert covered.sum() > 1500
        assert (ref.prim_id == img.prim_id)[covered].mean() >= 0.99
        same = (ref.prim_id == img.prim_id) & ref.covered
        if shadows == "true":
            # shadow edges: the T-Buffer's static map has a penumbra band (shadow_error_bound)
            close = np.all(np.abs(img.rgb - ref.rgb) <= 1e-3 * np.abs(ref.rgb) + 1e-6, axis=-1)
            assert close[same].mean() > 0.995
            same &= close
        np.testing.assert_allclose(img.rgb[same], ref.rgb[same], rtol=1e-3, atol=1e-6)
        # smooth really differs from flat here
        flat = scene.copy()
        for o in flat.objects:
            o.normals = "flat"
        assert np.abs(renderer.render(flat).rgb - ref.rgb)[same].max() > 0.02


def test_smooth_normals_follow_transforms_and_meshes_without_normals(tmp_path):
    """Exact normals survive a transform (inverse transpose); a mesh file without normals
    gets area-weighted ones, coincident vertices (an STL's) merged."""
    from tbuffer.geometry import build_geometry
    import trimesh
    ball = trimesh.creation.icosphere(2, 1.0)
    ball.export(tmp_path / "ball.stl")
    scene = scene_from_toml("""
[[objects]]
shape = "sphere"
subdivisions = 2
center = [0.0, 0.0, -5.0]
transform = { scale = [2.0, 1.0, 1.0] }
normals = "smooth"
[[objects]]
shape = "mesh"
path = "ball.stl"
transform = { translate = [0.0, 0.0, -9.0] }
normals = "smooth"
[[objects]]
shape = "box"
center = [0.0, 3.0, -5.0]
""", tmp_path)
    g = build_geometry(scene)
    assert np.all(g.shading_index[g.obj_index == 2] == -1)
    ellipsoid = g.obj_index == 0
    corners = g.corner_normals[g.shading_index[ellipsoid]]
    v = np.stack([g.v0, g.v1, g.v2], axis=1)[ellipsoid].astype(np.float64)
    # the ellipsoid x^2/4 + y^2 + (z + 5)^2 = 1 (sphere centre scaled too): normal ~ (x/4, y, z+5)
    q = v - [0.0, 0.0, -5.0]
    expect = q * [0.25, 1.0, 1.0]
    expect /= np.linalg.norm(expect, axis=-1, keepdims=True)
    np.testing.assert_allclose(corners, expect, atol=1e-5)
    stl = g.obj_index == 1
    corners = g.corner_normals[g.shading_index[stl]].astype(np.float64)
    radial = np.stack([g.v0, g.v1, g.v2], axis=1)[stl] - [0.0, 0.0, -9.0]
    radial /= np.linalg.norm(radial, axis=-1, keepdims=True)
    assert np.all(np.einsum("mkj,mkj->mk", corners, radial) > 0.99)   # merged: not flat


def test_mesh_file_normals_are_used(tmp_path):
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nvn 0 0 1\nvn 0 1 1\n"
                                      "vn 1 0 1\nf 1//1 2//2 3//3\n")
    from tbuffer.geometry import build_geometry
    scene = scene_from_toml('[[objects]]\nshape = "mesh"\npath = "tri.obj"\n'
                            'normals = "smooth"\n', tmp_path)
    g = build_geometry(scene)
    s = 2 ** -0.5
    np.testing.assert_allclose(g.corner_normals[0], [[0, 0, 1], [0, s, s], [s, 0, s]], atol=1e-6)


@pytest.mark.parametrize("value, message", [
    ('"bumpy"', "'objects[0].normals' = 'bumpy' is not one of flat, smooth"),
    ("true", "'objects[0].normals' must be a string"),
])
def test_bad_normals_are_one_line_errors(value, message, tmp_path, capsys):
    text = f'[[objects]]\nshape = "sphere"\ncenter = [0.0, 0.0, -5.0]\nnormals = {value}\n'
    with pytest.raises(SceneError, match=re.escape(message)):
        scene_from_toml(text, tmp_path)
    path = tmp_path / "bad.toml"
    path.write_text(text)
    assert run_main("render", path, "-o", tmp_path / "x.exr") == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error:") and "normals" in err[0]
    assert not (tmp_path / "x.exr").exists()


SMOOTH_ON_A_FLOOR = """
[camera]
position = [0.0, 0.5, 0.0]
look_at = [0.0, -0.5, -5.0]
fov = 40.0
width = 96
height = 72
[render]
shading = "lambert"
ambient = 0.05
shadows = true
[[objects]]
shape = "sphere"
center = [0.0, 0.0, -5.0]
radius = 1.0
subdivisions = 0
normals = "smooth"
color = [0.8, 0.3, 0.2]
[[objects]]
shape = "box"
center = [0.0, -1.2, -5.0]
size = [8.0, 0.4, 6.0]
[[lights]]
position = LIGHT
intensity = 60.0
"""


@pytest.mark.parametrize("light", ["[2.0, 0.0, -1.0]", "[-5.0, 1.0, -4.0]"])
def test_smooth_icosahedron_near_its_terminator_has_no_shadow_acne(light, renderer, tracer,
                                                                   tmp_path):
    """The shadow map holds the flat facets: its slope bias takes the facet's cosine, not
    the smooth normal's (which, near the terminator, may face the light much more and
    leave too small a bias: self-shadowed speckles the tracer has not)."""
    scene = scene_from_toml(SMOOTH_ON_A_FLOOR.replace("LIGHT", light), tmp_path)
    ref = renderer.render(scene)
    img = tracer.render(scene)
    with saved_on_failure("smooth_acne", raytrace=img, tbuffer=ref):
        sphere = (ref.prim_id == img.prim_id) & ref.covered & (ref.obj_id == 0)
        assert sphere.sum() > 800
        np.testing.assert_allclose(img.rgb[sphere], ref.rgb[sphere], rtol=1e-3, atol=1e-6)


# Closed-form checks of each builder's corner normals against docs/scenes.md
def test_builder_corner_normals_are_the_documented_ones():
    from tbuffer.shapes import build_mesh
    from test_textures import bezier, teapot_patches
    # sphere: radial
    centre = np.array([0.5, -1.0, 2.0])
    m = build_mesh("sphere", {"center": centre, "radius": 2.0, "subdivisions": 2})
    np.testing.assert_allclose(m.corner_normals, (m.vertices[m.faces] - centre) / 2.0, atol=1e-9)
    # cylinder: radial on the side, the axis on the caps
    centre, axis = np.array([0.0, 1.0, -2.0]), np.array([0.0, 1.0, 0.0])
    m = build_mesh("cylinder", {"center": centre, "radius": 0.7, "height": 1.6, "sides": 12})
    tri = m.vertices[m.faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    face_n /= np.linalg.norm(face_n, axis=1, keepdims=True)
    cap = np.abs(face_n[:, 1]) > 0.999
    radial = (tri - centre) * [1.0, 0.0, 1.0] / 0.7
    np.testing.assert_allclose(m.corner_normals[~cap], radial[~cap], atol=1e-9)
    np.testing.assert_allclose(m.corner_normals[cap],
                               np.sign(face_n[cap, 1])[:, None, None] * axis
                               * np.ones((1, 3, 1)), atol=1e-12)
    # teapot: the patch's dP/du x dP/dv (central differences), where it does not vanish
    n = 5
    m = build_mesh("teapot", {"tessellation": n})
    cp, h = teapot_patches(n), 1e-6
    for k in range(3):
        u, v = m.corner_uv[:, k, 0], m.corner_uv[:, k, 1]
        du = (bezier(cp, np.minimum(u + h, 1), v) - bezier(cp, np.maximum(u - h, 0), v))
        dv = (bezier(cp, u, np.minimum(v + h, 1)) - bezier(cp, u, np.maximum(v - h, 0)))
        normal = np.cross(du, dv)
        length = np.linalg.norm(normal, axis=1)
        ok = length > 1e-3 * length.max()
        assert ok.mean() > 0.9
        np.testing.assert_allclose(m.corner_normals[ok, k], normal[ok] / length[ok, None],
                                   atol=1e-5)
    # box: no exact normal, the area-weighted one: at a unit cube's corner the sum of the
    # face normals of the triangles meeting there (one or two per face)
    m = build_mesh("box", {"size": 1.0})
    assert m.corner_normals is None
    smooth = m.smooth_normals()
    tri = m.vertices[m.faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    for f, face in enumerate(m.faces):
        for k, vertex in enumerate(face):
            expect = face_n[np.any(m.faces == vertex, axis=1)].sum(0)
            np.testing.assert_allclose(smooth[f, k], expect / np.linalg.norm(expect), atol=1e-12)
            assert np.all(np.sign(smooth[f, k]) == np.sign(m.vertices[vertex]))
