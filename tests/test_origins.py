"""Frame origins (docs/scenes.md: [[frames]] origin, origin_time) in both renderers, the
independent reference, and `tbuffer where` (issue 14)."""
from __future__ import annotations

import json

import numpy as np
import pytest

from conftest import run_main, scene_from_toml
from tbuffer.errors import SceneError
from tbuffer.tools import reference
from tbuffer.tools.diff import compare
from tbuffer.tools.where import where

BG = 0xFFFFFFFF

# A sphere at rest in a frame whose origin is at (0, 0, -10) at S time 0, moving at 0.9c
# across the view: the light that left its centre at t = 0 left (0, 0, -10), so at camera
# time 10 the camera (at the S origin) sees the centre straight ahead.
FAR = """
[camera]
position = [0.0, 0.0, 0.0]
look_at = [0.0, 0.0, -1.0]
fov = 40.0
width = {w}
height = {h}
time = {time}
[render]
shading = "flat"
[[frames]]
name = "ship"
beta = [0.9, 0.0, 0.0]
origin = [0.0, 0.0, -10.0]
origin_time = 0.0
[[objects]]
name = "ball"
shape = "sphere"
frame = "ship"
center = [0.0, 0.0, 0.0]
radius = 1.0
"""


def far(tmp_path, w=64, h=48, time=10.0):
    return scene_from_toml(FAR.format(w=w, h=h, time=time), tmp_path)


def centroid(obj_id):
    ys, xs = np.nonzero(obj_id != BG)
    return xs.mean() + 0.5, ys.mean() + 0.5


def test_origin_defaults_and_values_parse(tmp_path):
    s = far(tmp_path)
    np.testing.assert_array_equal(s.frames[1].origin, [0, 0, -10])
    assert s.frames[1].origin_time == 0.0 and s.frames[1].has_origin
    assert not s.frames[0].has_origin
    s2 = scene_from_toml(FAR.format(w=8, h=8, time=1.0).replace('origin = [0.0, 0.0, -10.0]\norigin_time = 0.0\n', ''),
                         tmp_path, "d.toml")
    np.testing.assert_array_equal(s2.frames[1].origin, [0, 0, 0])
    assert s2.frames[1].origin_time == 0.0 and not s2.frames[1].has_origin


@pytest.mark.parametrize("bad, words", [
    ('origin = [0.0, 0.0]', ["frames[0].origin", "3 numbers"]),
    ('origin = "here"', ["frames[0].origin"]),
    ('origin = [0.0, nan, 1.0]', ["frames[0].origin[1]", "finite"]),
    ('origin = [0.0, true, 1.0]', ["frames[0].origin[1]", "number"]),
    ('origin_time = inf', ["frames[0].origin_time", "finite"]),
    ('origin_time = "now"', ["frames[0].origin_time", "number"]),
    ('origin_tim = 1.0', ["origin_tim"]),
])
def test_bad_origins_are_scene_errors_naming_file_and_key(tmp_path, bad, words):
    text = FAR.format(w=8, h=8, time=10.0).replace('origin = [0.0, 0.0, -10.0]\norigin_time = 0.0',
                                                   bad)
    with pytest.raises(SceneError) as e:
        scene_from_toml(text, tmp_path, "bad.toml")
    msg = str(e.value)
    assert "bad.toml" in msg and all(w in msg for w in words), msg


def test_origin_event_is_the_rest_origin(tmp_path):
    from tbuffer.relativity import camera_from_frame, event_matrix, object_from_camera
    from tbuffer.pipeline.frame_setup import pack_scene_frames
    from tbuffer.camera import camera_basis
    s = far(tmp_path)
    f = s.frames[1]
    f.origin_time = 2.5

    def frame_from_camera(f, x, t):
        return object_from_camera(x, t, f.beta, 1.0, f.origin, f.origin_time)
    x, t = frame_from_camera(f, f.origin, f.origin_time)
    np.testing.assert_allclose(x, 0, atol=1e-12) and np.testing.assert_allclose(t, 0, atol=1e-12)
    e = np.array([0.3, -1.0, 4.0]), 7.0
    xb, tb = camera_from_frame(f, *frame_from_camera(f, *e))
    np.testing.assert_allclose(xb, e[0], atol=1e-12)
    assert abs(tb - e[1]) < 1e-12
    # independent reference, and the packed FrameView: rest = M e - offset
    xr, tr = reference.boost(*e, f.beta, 1.0, f.origin, f.origin_time)
    np.testing.assert_allclose(frame_from_camera(f, *e)[0], xr, atol=1e-12)
    cam = s.camera
    basis = camera_basis(cam.position, cam.look_at, cam.up, cam.fov, cam.width, cam.height)
    fv = pack_scene_frames(s, basis, cam.time)[1]
    xr, tr = reference.boost(cam.position, cam.time, f.beta, 1.0, f.origin, f.origin_time)
    np.testing.assert_allclose(fv["x_from"].astype(np.float64)
                               + fv["x_from_lo"].astype(np.float64), [*xr, tr], atol=1e-12)
    lin = event_matrix(f.beta) @ np.array([*cam.position, cam.time])
    np.testing.assert_allclose(lin - fv["offset"], [*xr, tr], atol=1e-5)


def test_where_closed_form(tmp_path):
    s = far(tmp_path)
    (row,) = where(s)
    np.testing.assert_allclose(row["direction"], [0, 0, -1], atol=1e-12)
    assert abs(row["emission_time"]) < 1e-12 and abs(row["distance"] - 10.0) < 1e-12
    assert row["in_view"] and row["status"] == "in view"
    assert abs(row["pixel"][0] - 32) <= 1 and row["pixel"][1] == 24
    # agrees with the independent reference elsewhere on the worldline, any origin
    f = s.frames[1]
    f.beta, f.origin, f.origin_time = np.array([0.3, -0.5, 0.6]), np.array([1.0, 2, -7]), 1.5
    s.camera.time = 4.0
    (row,) = where(s)
    d, t = reference.retarded_event(np.zeros(3), f.beta, s.camera.position, 4.0, 1.0,
                                    f.origin, f.origin_time)
    np.testing.assert_allclose(row["direction"], d, atol=1e-12)
    assert abs(row["emission_time"] - t) < 1e-12


def test_where_status_out_of_view_and_passed(tmp_path):
    (row,) = where(far(tmp_path, time=40.0))
    assert not row["in_view"] and row["status"] == "out of view"
    s = far(tmp_path, time=10.0)
    s.frames[1].beta = np.array([0.0, 0.0, 0.9])     # flies towards and past the camera
    s.camera.time = 60.0
    (row,) = where(s)
    assert row["status"] == "has already passed" and row["pixel"] is None


def test_tbuffer_sees_the_centre_straight_ahead(tmp_path, renderer):
    img = renderer.render(far(tmp_path))
    cx, cy = centroid(img.obj_id)
    assert abs(cx - 32) < 1 and abs(cy - 24) < 1, (cx, cy)


def test_raytracer_sees_the_centre_straight_ahead(tmp_path, tracer):
    img = tracer.render(far(tmp_path))
    cx, cy = centroid(img.obj_id)
    assert abs(cx - 32) < 1 and abs(cy - 24) < 1, (cx, cy)


LIT = """
[camera]
position = [0.0, 0.0, 0.0]
look_at = [0.0, 0.0, -1.0]
fov = 60.0
width = 64
height = 48
time = 6.0
[render]
shading = "lambert"
ambient = 0.05
[[frames]]
name = "ship"
beta = [0.5, 0.0, 0.3]
origin = [{ox}, 0.5, -7.0]
origin_time = {ot}
[[frames]]
name = "drone"
beta = [0.0, -0.4, 0.0]
origin = [-2.0, -1.0, -5.0]
origin_time = 3.0
[[objects]]
name = "ball"
shape = "sphere"
frame = "ship"
center = [0.0, 0.0, 0.0]
radius = 1.0
subdivisions = 3
[[objects]]
name = "deck"
shape = "box"
frame = "ship"
center = [0.0, -1.6, 0.0]
size = [4.0, 0.3, 4.0]
[[objects]]
name = "crate"
shape = "box"
frame = "drone"
center = [0.0, 0.0, 0.0]
size = [1.0, 1.0, 1.0]
[[lights]]
frame = "ship"
position = [0.0, 6.0, 1.0]
intensity = [40.0, 40.0, 40.0]
[[lights]]
frame = "camera"
position = [2.0, 3.0, 0.0]
intensity = [20.0, 20.0, 20.0]
"""


def test_both_renderers_agree_with_origins(tmp_path, renderer, tracer):
    s = scene_from_toml(LIT.format(ox=-1.0, ot=2.0), tmp_path)
    rows = where(s)
    assert all(r["in_view"] for r in rows), rows
    a, b = renderer.render(s), tracer.render(s)
    m = compare(a, b)
    assert m["covered_pixels"] > 150
    assert m["prim_agreement"] >= 0.99 and m["obj_agreement"] >= 0.99, m
    both = (a.prim_id == b.prim_id) & (a.prim_id != BG)
    assert np.abs(a.rgb[both] - b.rgb[both]).mean() < 0.02
    np.testing.assert_allclose(a.t[both], b.t[both], atol=1e-3)


def test_tbuffer_matches_the_independent_oracle_with_origins(tmp_path, renderer):
    from oracle import brute_force
    s = scene_from_toml(LIT.format(ox=-1.0, ot=2.0), tmp_path)
    img = renderer.render(s)
    _, tri, g = brute_force(s)
    want = np.where(tri >= 0, g.prim_id[np.maximum(tri, 0)], BG)
    covered = (want != BG) | (img.prim_id != BG)
    assert (img.prim_id == want)[covered].mean() >= 0.99


def test_origin_time_is_a_shift_of_the_rest_positions(tmp_path, renderer):
    """origin_time = T: rest coordinates x' = Boost(x, t - T) = Boost(x, t) + gamma V T, so an
    object at rest position p there is the object at p - gamma beta c T in the default frame
    (and so are lights at rest in it)."""
    T = 3.0
    beta = np.array([0.6, 0.0, 0.0])
    shift = -beta / np.sqrt(1 - beta @ beta) * T
    text = LIT.format(ox=0.0, ot=T).replace("0.5, -7.0", "0.0, -7.0") \
        .replace("beta = [0.5, 0.0, 0.3]", "beta = [0.6, 0.0, 0.0]")
    a_scene = scene_from_toml(text, tmp_path, "a.toml")
    a_scene.frames[1].origin = np.array([0.0, 0.0, 0.0])
    b_scene = a_scene.copy()
    b_scene.frames[1].origin_time = 0.0
    for o in b_scene.objects:
        if o.frame == "ship":
            o.params["center"] = (np.asarray(o.params["center"]) + shift).tolist()
    b_scene.lights[0].position = b_scene.lights[0].position + shift
    a, b = renderer.render(a_scene), renderer.render(b_scene)
    m = compare(a, b)
    assert m["covered_pixels"] > 100 and m["obj_agreement"] >= 0.995, m
    both = (a.obj_id == b.obj_id) & (a.obj_id != BG)
    np.testing.assert_allclose(a.t[both], b.t[both], atol=1e-3)
    assert np.abs(a.rgb[both] - b.rgb[both]).mean() < 0.01


def test_where_cli_table_and_json(tmp_path, capsys):
    path = tmp_path / "far.toml"
    path.write_text(FAR.format(w=64, h=48, time=10.0))
    assert run_main("where", path) == 0
    out = capsys.readouterr().out
    assert "ball" in out and "ship" in out and "yes" in out
    assert run_main("where", path, "--time", "40", "--json") == 0
    data = json.loads(capsys.readouterr().out)
    assert data["objects"][0]["name"] == "ball" and data["objects"][0]["in_view"] is False
    assert run_main("where", path, "--beta", "0,0,0", "--time", "10") == 0
    assert "ball" in capsys.readouterr().out


def test_empty_render_says_why(tmp_path, capsys):
    path = tmp_path / "far.toml"
    path.write_text(FAR.format(w=32, h=24, time=40.0))
    out = tmp_path / "e.exr"
    assert run_main("render", path, "-o", out, "--time", "40") == 0
    assert out.exists()
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if x.startswith("nothing visible")]
    assert len(lines) == 1 and "'ball'" in lines[0] and "out of view" in lines[0]
    assert run_main("render", path, "-o", tmp_path / "v.exr", "--time", "10") == 0
    assert "nothing visible" not in capsys.readouterr().err
