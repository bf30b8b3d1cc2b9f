"""Scene files, built-ins, shapes and their bad-input cases."""
import numpy as np
import pytest

import tbuffer
from tbuffer.errors import SceneError
from tbuffer.geometry import build_geometry

from conftest import scene_from_toml

BASE = """
[camera]
position = [0.0, 0.0, 0.0]
look_at = [0.0, 0.0, -1.0]
width = 32
height = 24
[[frames]]
name = "ship"
beta = [0.5, 0.0, 0.0]
"""


def test_contract_example_parses(tmp_path):
    scene = scene_from_toml(BASE + """
[render]
shading = "flat"
ambient = 0.2
[[objects]]
shape = "sphere"
frame = "ship"
center = [0.0, 0.0, -8.0]
radius = 1.0
subdivisions = 2
color = [0.8, 0.8, 0.8]
[[lights]]
frame = "ship"
position = [0.0, 10.0, 0.0]
intensity = 50.0
blackbody = 5800.0
""", tmp_path)
    assert scene.camera.width == 32 and scene.camera.height == 24
    assert [f.name for f in scene.frames] == ["camera", "ship"]
    assert scene.render.shading == "flat"
    assert scene.lights[0].blackbody == 5800.0
    g = build_geometry(scene)
    assert g.triangle_count == 320 and set(g.frame_index) == {1}


def test_builtins_listed_and_counts():
    names = tbuffer.builtin_names()
    for n in ("teapot", "bars", "lattice", "spheres"):
        assert n in names
    teapot = build_geometry(tbuffer.load_scene("teapot"))
    assert 9100 <= teapot.polygons <= 9300
    assert teapot.triangles_total == 2 * teapot.polygons
    assert teapot.degenerate > 0          # the lid's and bottom's collapsed patch edges
    bars = build_geometry(tbuffer.load_scene("bars"))
    assert bars.polygons == 678 and bars.triangle_count == 1356
    lat = tbuffer.load_scene("lattice")
    assert len(lat.lights) == 12
    g = build_geometry(lat)
    assert g.polygons == 1728 * 80 + 432 * 10


def test_numpy_numbers_are_accepted():
    s = tbuffer.load_scene("teapot", width=np.int64(40), height=np.int32(30),
                           beta=np.array([0.1, 0.0, 0.0]), time=np.float32(2.0))
    assert (s.camera.width, s.camera.height, s.camera.time) == (40, 30, 2.0)


def test_plane_size_takes_two_numbers(tmp_path):
    scene = scene_from_toml('[[objects]]\nshape = "plane"\ncenter = [0.0, -1.0, -5.0]\n'
                            'size = [4.0, 2.0]\n', tmp_path)
    g = build_geometry(scene)
    extent = np.ptp(np.concatenate([g.v0, g.v1, g.v2]), axis=0)
    np.testing.assert_allclose(sorted(extent), [0.0, 2.0, 4.0], atol=1e-6)


def test_overrides():
    s = tbuffer.load_scene("teapot", width=40, height=30, beta=[0.0, 0.5, 0.0], time=3.0)
    assert (s.camera.width, s.camera.height, s.camera.time) == (40, 30, 3.0)
    np.testing.assert_array_equal(s.frames[1].beta, [0.0, 0.5, 0.0])


@pytest.mark.parametrize("snippet, message", [
    ("[camera]\nwidht = 3\n", "widht"),
    ("[camera]\nwidth = 0\n", "width"),
    ("[camera]\nwidth = 2.5\n", "integer"),
    ("[camera]\nfov = \"wide\"\n", "fov"),
    ("[[frames]]\nname = \"a\"\nbeta = [0.99, 0.2, 0.0]\n", ">= 1"),
    ("[[frames]]\nname = \"a\"\nbeta = [1.0, 0.0, 0.0]\n", ">= 1"),
    ("[[objects]]\nshape = \"sphere\"\ncenter = [nan, 0.0, -5.0]\n", "finite"),
    ("[[objects]]\nshape = \"sphere\"\nradius = inf\n", "finite"),
    ("[[objects]]\nshape = \"donut\"\n", "donut"),
    ("[[objects]]\nshape = \"sphere\"\nframe = \"nowhere\"\n", "nowhere"),
    ("[[objects]]\nshape = \"sphere\"\nsize = 2.0\n", "size"),
    ("[[objects]]\nshape = \"box\"\nsize = [1.0, 2.0]\n", "list of 3 numbers"),
    ("[[objects]]\nshape = \"bars\"\nbar_size = [1.0, 2.0]\n", "list of 3 numbers"),
    ("[camera]\nwidth = 99999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999999\n", "out of range"),
    ("[[objects]]\nshape = \"sphere\"\ncenter = [1e39, 0.0, -5.0]\n", "float32"),
    ("[render]\nsearchlight = true\n", "needs render.doppler"),
    ("[[objects]]\nshape = \"sphere\"\ncolor = [2.0, 0.0, 0.0]\n", "color"),
    ("[[objects]]\nshape = \"box\"\nreflectivity = 1.5\n", "reflectivity"),
    ("[[objects]]\nshape = \"mesh\"\npath = \"missing.obj\"\n", "not found"),
    ("[[lights]]\nintensity = [1.0, 1.0, 1.0]\n", "position"),
    ("[render]\nshading = \"phong\"\n", "phong"),
    ("c = 0.0\n", "'c'"),
    ("[camera]\nlook_at = [0.0, 0.0, 0.0]\n", "look_at"),
    ("[camera]\nup = [0.0, 0.0, -2.0]\n", "parallel"),
    ("this is not toml", "TOML"),
])
def test_bad_scene_files(tmp_path, snippet, message):
    path = tmp_path / "bad.toml"
    path.write_text(snippet)
    with pytest.raises(SceneError) as err:
        scene = tbuffer.load_scene(path)
        build_geometry(scene)
    assert message in str(err.value)
    if "TOML" not in message and "not found" not in message:
        assert "bad.toml" in str(err.value)


def test_beta_override_without_frames_is_an_error(tmp_path):
    path = tmp_path / "rest.toml"
    path.write_text("[[objects]]\nshape = \"sphere\"\ncenter = [0.0, 0.0, -5.0]\n")
    with pytest.raises(SceneError, match="no \\[\\[frames\\]\\]"):
        tbuffer.load_scene(path, beta=[0.5, 0, 0])


def test_degenerate_triangles_are_skipped_and_counted(tmp_path):
    obj = tmp_path / "tri.obj"
    obj.write_text("v 0 0 -5\nv 1 0 -5\nv 0 1 -5\nv 2 2 -5\nf 1 2 3\nf 1 2 2\nf 1 4 4\nf 2 3 1\n")
    scene = scene_from_toml(f'[[objects]]\nshape = "mesh"\npath = "{obj.name}"\n', tmp_path)
    g = build_geometry(scene)
    assert g.degenerate == 2 and g.triangle_count == 2
    np.testing.assert_array_equal(g.prim_id, [0, 3])     # IDs keep their slots


def test_mesh_with_nan_vertices(tmp_path):
    obj = tmp_path / "nan.obj"
    obj.write_text("v 0 0 -5\nv nan 0 -5\nv 0 1 -5\nf 1 2 3\n")
    scene = scene_from_toml(f'[[objects]]\nshape = "mesh"\npath = "{obj.name}"\n', tmp_path)
    with pytest.raises(SceneError, match="NaN"):
        build_geometry(scene)


def test_mesh_transform(tmp_path):
    obj = tmp_path / "t.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    scene = scene_from_toml(f'[[objects]]\nshape = "mesh"\npath = "{obj.name}"\n'
                            'transform = {translate = [1.0, 2.0, -5.0], scale = 2.0}\n', tmp_path)
    g = build_geometry(scene)
    np.testing.assert_allclose(g.v1[0], [3.0, 2.0, -5.0])


def test_indexed_mesh_gives_the_same_triangles():
    """geometry.vertices[faces] are the triangle list's vertices, in ID order, for every
    shape (the clusters' vertex lists come from the indexed form, resolve reads the triangle
    list)."""
    import tbuffer
    for name in ("spheres", "bars", "teapot", "lattice"):
        g = build_geometry(tbuffer.load_scene(name))
        for k, v in enumerate((g.v0, g.v1, g.v2)):
            np.testing.assert_array_equal(g.vertices[g.faces[:, k]], v)
        assert len(g.vertex_frame) == len(g.vertices)
        np.testing.assert_array_equal(g.vertex_frame[g.faces[:, 0]], g.frame_index)


def test_lattice_of_one_node_is_a_ball_without_rods():
    """count = 1: rods of length 0 would divide by zero (found by the long fuzz run)."""
    import warnings
    from tbuffer import shapes
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        one = shapes.lattice(count=1, node_radius=0.5)
        two = shapes.lattice(count=2)
    assert one.polygons == 80 and one.closed
    assert np.allclose(np.linalg.norm(one.vertices, axis=1), 0.5)
    assert two.polygons == 8 * 80 + 12 * 10
