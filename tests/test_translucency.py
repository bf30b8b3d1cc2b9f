"""A-Buffer translucency in the T-Buffer against the ray tracer and closed forms."""
import numpy as np
import pytest

from conftest import scene_from_toml

SCENE = """
[camera]
position = [0.0, 0.5, 0.0]
look_at = [0.0, 0.0, -8.0]
fov = 50.0
width = 80
height = 64
time = 8.0
[render]
shading = "{shading}"
ambient = 0.2
fragments = {fragments}
[[frames]]
name = "ship"
beta = [0.6, 0.0, 0.0]
[[objects]]
shape = "plane"
center = [0.0, 0.0, -12.0]
normal = [0.0, 0.0, 1.0]
size = [40.0, 40.0]
color = [0.9, 0.9, 0.2]
[[objects]]
shape = "sphere"
frame = "ship"
center = [0.0, 0.0, -8.0]
radius = 1.5
subdivisions = 3
color = [0.2, 0.4, 0.9]
opacity = 0.5
[[objects]]
shape = "box"
frame = "ship"
center = [0.8, 0.3, -6.0]
size = [1.0, 1.0, 1.0]
color = [0.9, 0.2, 0.2]
opacity = 0.3
[[lights]]
frame = "ship"
position = [2.0, 6.0, -3.0]
intensity = [30.0, 30.0, 30.0]
"""


@pytest.mark.parametrize("shading", ["flat", "lambert"])
def test_translucent_layers_match_the_ray_tracer(renderer, tracer, tmp_path, save_on_failure, shading):
    scene = scene_from_toml(SCENE.format(shading=shading, fragments=8), tmp_path)
    tb, rt = renderer.render(scene), tracer.render(scene)
    save_on_failure(("tbuffer", tb))
    save_on_failure(("raytrace", rt))
    assert tb.info["fragments_dropped"] == 0
    agree = tb.prim_id == rt.prim_id
    assert agree[tb.covered | rt.covered].mean() > 0.98
    # front and back faces of both translucent objects seen over the plane
    assert (tb.obj_id == 1).sum() > 300 and (tb.obj_id == 2).sum() > 50
    rel = np.abs(tb.rgb - rt.rgb) / np.maximum(np.abs(rt.rgb), 1e-3)
    assert np.median(rel[agree]) < 1e-4
    assert (rel[agree] < 1e-3).mean() > 0.97       # pixels where a deeper layer's ID differs
    np.testing.assert_allclose(tb.t[agree], rt.t[agree], atol=1e-4)


def test_flat_layers_composite_front_to_back(renderer, tmp_path):
    """Flat shading, a ray through the sphere alone: two layers of opacity 0.5 over the plane."""
    scene = scene_from_toml(SCENE.format(shading="flat", fragments=8), tmp_path)
    scene.objects = scene.objects[:2]
    img = renderer.render(scene)
    centre = img.rgb[32, 40]
    blue, yellow = np.array([0.2, 0.4, 0.9]), np.array([0.9, 0.9, 0.2])
    expected = 0.5 * blue + 0.25 * blue + 0.25 * yellow
    np.testing.assert_allclose(centre, expected, rtol=1e-5)
    assert img.obj_id[32, 40] == 1                    # channels of the nearest surface


def test_fragment_budget_overflow_keeps_the_nearest(renderer, tmp_path):
    scene = scene_from_toml(SCENE.format(shading="flat", fragments=1), tmp_path)
    scene.objects = scene.objects[:2]
    img = renderer.render(scene)
    assert img.info["fragments_dropped"] > 0          # the sphere's back faces
    blue, yellow = np.array([0.2, 0.4, 0.9]), np.array([0.9, 0.9, 0.2])
    np.testing.assert_allclose(img.rgb[32, 40], 0.5 * blue + 0.5 * yellow, rtol=1e-5)


def test_a_buffer_with_nothing_in_front_is_bit_identical(renderer, tmp_path):
    """Translucent objects hidden behind an opaque wall: the A-Buffer pass and compositing
    run, and change nothing against the same objects made opaque."""
    scene = scene_from_toml(SCENE.format(shading="lambert", fragments=8), tmp_path)
    scene.objects[0].params["center"] = np.array([0.0, 0.0, -3.0])     # wall in front
    hidden = renderer.render(scene)
    assert hidden.info["fragments_dropped"] == 0 and set(np.unique(hidden.obj_id)) == {0}
    for o in scene.objects:
        o.material.opacity = 1.0
    opaque = renderer.render(scene)
    assert "fragments_dropped" not in opaque.info
    for k in ("rgb", "t", "z", "prim_id", "obj_id"):
        np.testing.assert_array_equal(getattr(hidden, k), getattr(opaque, k))
