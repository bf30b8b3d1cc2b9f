"""[render] spp = N in both renderers: N sub-pixel positions per imaging time (one pixel-grid
shift each, tbuffer.camera.subpixel_offsets), RGB their average, the other channels from
the pixel centres. Closed form: the coverage of a slanted square's edges against the
exact area of each pixel inside it; agreement of the two renderers at spp 4; bad input."""
from __future__ import annotations

import numpy as np
import pytest

import tbuffer
from tbuffer.camera import subpixel_offsets

from conftest import run_main, saved_on_failure, scene_from_toml

SLANTED_SQUARE = """
[camera]
fov = 40.0
width = 64
height = 48
[render]
shading = "flat"
spp = SPP
[[objects]]
shape = "plane"
center = [0.0, 0.0, -5.0]
normal = [0.0, 0.0, 1.0]
size = [2.4, 2.4]
color = [1.0, 1.0, 1.0]
transform = { rotate = [0.0, 0.0, 17.0] }
"""


def clip_area(square: np.ndarray, polygon: np.ndarray) -> float:
    """Area of the convex polygon (K, 2, counter-clockwise) inside the unit pixel square
    (4, 2): Sutherland-Hodgman clipping, then the shoelace formula."""
    pts = list(square)
    for a, b in zip(polygon, np.roll(polygon, -1, axis=0)):
        edge = b - a
        inside = [edge[0] * (p[1] - a[1]) - edge[1] * (p[0] - a[0]) >= 0 for p in pts]
        out = []
        for i, p in enumerate(pts):
            q, q_in = pts[i - 1], inside[i - 1]
            if inside[i] != q_in:
                d = p - q
                t = (edge[0] * (a[1] - q[1]) - edge[1] * (a[0] - q[0])) / (edge[0] * d[1] - edge[1] * d[0])
                out.append(q + t * d)
            if inside[i]:
                out.append(p)
        pts = out
        if not pts:
            return 0.0
    x, y = np.array(pts).T
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def exact_coverage(scene) -> np.ndarray:
    """(H, W): the area of each pixel inside the square's image (a quadrilateral: at rest a
    pinhole maps the square's straight edges to straight lines)."""
    half = 1.2
    a = np.radians(17.0)
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    corners = np.array([[-half, -half], [half, -half], [half, half], [-half, half]]) @ rot.T
    basis = scene.camera.basis()
    xy = basis.project(np.column_stack([corners, np.full(4, -5.0)]))   # pixel coordinates
    poly = xy[::-1]          # y grows downward: reverse to keep the polygon counter-clockwise
    H, W = scene.camera.height, scene.camera.width
    out = np.zeros((H, W))
    for y in range(H):
        for x in range(W):
            sq = np.array([[x, y], [x + 1, y], [x + 1, y + 1], [x, y + 1]], np.float64)
            out[y, x] = clip_area(sq, poly)
    return out


@pytest.mark.parametrize("which", ["tbuffer", "raytrace"])
def test_slanted_edge_coverage_matches_the_exact_pixel_areas(which, renderer, tracer, tmp_path):
    render = renderer.render if which == "tbuffer" else tracer.render
    errors = {}
    for spp in (1, 16):
        scene = scene_from_toml(SLANTED_SQUARE.replace("SPP", str(spp)), tmp_path)
        img = render(scene)
        exact = exact_coverage(scene)
        edge = (exact > 0.0) & (exact < 1.0)
        assert edge.sum() > 100
        # away from the edges the coverage is exact either way
        np.testing.assert_array_equal(img.rgb[..., 0][exact == 1.0], 1.0)
        np.testing.assert_array_equal(img.rgb[..., 0][exact == 0.0], 0.0)
        err = np.abs(img.rgb[..., 0].astype(np.float64) - exact)[edge]
        errors[spp] = (err.mean(), err.max(), np.mean(img.rgb[..., 0][edge] - exact[edge]))
    mean16, max16, bias16 = errors[16]
    # 16 stratified samples: coverage in steps of 1/16, unbiased on average
    assert mean16 < 0.045 and max16 < 0.2 and abs(bias16) < 0.01, errors
    assert errors[1][0] > 0.15, errors             # point sampling misses it: it can fail


MOVING_AT_09C = """
[camera]
position = [0.0, 0.0, 0.0]
fov = 50.0
width = 72
height = 56
[render]
shading = "lambert"
ambient = 0.1
spp = 4
[[frames]]
name = "ship"
beta = [0.9, 0.0, 0.0]
origin_time = -6.0
[[objects]]
shape = "sphere"
frame = "ship"
center = [-1.0, 0.0, -6.0]
subdivisions = 3
normals = "smooth"
color = [0.8, 0.3, 0.2]
[[objects]]
shape = "box"
frame = "ship"
center = [2.0, 0.5, -7.0]
size = [1.0, 2.0, 1.0]
[[objects]]
shape = "plane"
center = [0.0, -1.5, -6.0]
size = [12.0, 12.0]
color = [0.3, 0.4, 0.8]
[[lights]]
position = [2.0, 5.0, 0.0]
intensity = 40.0
"""


def test_renderers_agree_at_spp_4(renderer, tracer, tmp_path):
    scene = scene_from_toml(MOVING_AT_09C, tmp_path)
    tb_img = renderer.render(scene)           # the T-Buffer's image
    rt_img = tracer.render(scene)             # the ray tracer's
    centre = scene.copy()
    centre.render.spp = 1
    tb_centre = renderer.render(centre)
    with saved_on_failure("spp4_agree", raytrace=rt_img, tbuffer=tb_img):
        assert tb_img.info["spp"] == 4 and rt_img.info["spp"] == 4
        # the channels are the pixel centres' (T-Buffer: exactly its spp = 1 image)
        for k in ("prim_id", "obj_id", "t", "z"):
            np.testing.assert_array_equal(getattr(tb_img, k), getattr(tb_centre, k))
        np.testing.assert_array_equal(tb_img.extra["D"], tb_centre.extra["D"])
        covered = tb_img.covered | rt_img.covered
        assert (tb_img.prim_id == rt_img.prim_id)[covered].mean() >= 0.99
        # RGB: the same sub-pixel positions in both, so edges agree too
        partial = np.any(tb_img.rgb != tb_centre.rgb, axis=-1)
        assert partial.sum() > 200                       # antialiased outlines
        close = np.all(np.abs(rt_img.rgb - tb_img.rgb) <= 1e-3 * np.abs(tb_img.rgb) + 1e-5,
                       axis=-1)
        assert close.mean() > 0.995 and close[partial].mean() > 0.98
        np.testing.assert_allclose(rt_img.rgb, tb_img.rgb, atol=0.26)  # 1 sample of 4 at most


def test_passes_of_one_imaging_time_share_the_cluster_stage(tmp_path, monkeypatch):
    r = tbuffer.Renderer()
    calls = []
    run = r.clusters.run
    monkeypatch.setattr(r.clusters, "run", lambda *a, **k: calls.append(1) or run(*a, **k))
    scene = scene_from_toml(MOVING_AT_09C, tmp_path)
    scene.camera.shutter, scene.camera.samples = 1.0, 2
    img = r.render(scene)
    assert len(calls) == 2                          # 2 x 4 passes + the centre pass
    offsets = [subpixel_offsets(scene.camera, 4, ti) for ti in range(2)]
    assert not np.array_equal(*offsets)            # each imaging time its own rotation
    assert np.all((offsets[0] >= 0) & (offsets[0] < 1))
    assert img.info["samples"] == 2


@pytest.mark.parametrize("value, message", [
    ("0", "'render.spp' = 0 is out of range"),
    ("2.5", "'render.spp' must be an integer"),
    ('"four"', "'render.spp' must be a number"),
])
def test_bad_spp_is_a_one_line_error(value, message, tmp_path, capsys):
    path = tmp_path / "bad.toml"
    path.write_text(SLANTED_SQUARE.replace("SPP", value))
    for command in ("render", "raytrace"):
        assert run_main(command, path, "-o", tmp_path / "x.exr") == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith("error:") and message in err[0], err
    assert not (tmp_path / "x.exr").exists()


def test_tile_tables_are_kept_per_sample_position(renderer, tmp_path, monkeypatch):
    """The binning stage's tile tables (one per sub-pixel position) are uploaded once, not
    on every pass of every frame."""
    scene = scene_from_toml(MOVING_AT_09C, tmp_path)
    first = renderer.render(scene)
    uploads = []
    upload = renderer.buffers.upload
    monkeypatch.setattr(renderer.buffers, "upload", lambda q, name, a: (
        uploads.append(name) if name.startswith("tile_table") else None) or upload(q, name, a))
    again = renderer.render(scene)
    assert uploads == []
    np.testing.assert_array_equal(again.rgb, first.rgb)
    np.testing.assert_array_equal(again.prim_id, first.prim_id)


def test_the_centre_pass_of_spp_skips_the_shading(renderer, tmp_path, monkeypatch):
    """With spp > 1 the extra pixel-centre pass gives T, Z, ID, OBJ and D only: no shadow
    preparation, no lights (the channels equal the spp = 1 image's, a translucent box's
    fragment included)."""
    toml = (MOVING_AT_09C.replace("ambient = 0.1", "ambient = 0.1\nshadows = true")
            .replace("size = [1.0, 2.0, 1.0]", "size = [1.0, 2.0, 1.0]\nopacity = 0.5"))
    scene = scene_from_toml(toml, tmp_path)
    prepared, lights = [], []
    prepare, visibility = renderer.shadows.prepare, renderer.visibility
    monkeypatch.setattr(renderer.shadows, "prepare",
                        lambda *a, **k: prepared.append(1) or prepare(*a, **k))
    def camera_visibility(view_rows, frame_rows, basis, triangles, name="tbuffer", **k):
        if name == "tbuffer":                           # not the shadow maps' views
            lights.append(int(view_rows[0]["lights"]))
        return visibility(view_rows, frame_rows, basis, triangles, name, **k)
    monkeypatch.setattr(renderer, "visibility", camera_visibility)
    img = renderer.render(scene)
    assert len(prepared) == 4 and lights == [1, 1, 1, 1, 0]
    centre = scene.copy()
    centre.render.spp = 1
    one = renderer.render(centre)
    for k in ("prim_id", "obj_id", "t", "z"):
        np.testing.assert_array_equal(getattr(img, k), getattr(one, k))
    np.testing.assert_array_equal(img.extra["D"], one.extra["D"])
    assert (img.obj_id == 1).sum() > 50                  # the translucent box shows
