"""The OpenCL T-Buffer against closed forms and an independent brute-force renderer."""
import subprocess
import sys

import numpy as np
import pytest

import tbuffer
from tbuffer.image import BACKGROUND_ID, read_exr
from tbuffer.pipeline.constants import TB_FEW_PIXELS, TB_ONE_PIXEL
from tbuffer.tools import reference

from conftest import boundary_mask, scene_from_toml
from scenes import build_scene, camera, plane, ship, sphere
from oracle import brute_force

TWO_OBJECTS = """
c = 1.0
[camera]
position = [0.3, 0.4, 0.0]
look_at = [0.0, 0.0, -8.0]
fov = 50.0
width = 64
height = 48
time = 8.0
[render]
shading = "lambert"
ambient = 0.1
[[frames]]
name = "ship"
beta = [{bx}, 0.0, {bz}]
[[objects]]
shape = "box"
frame = "ship"
center = [-1.2, 0.0, -8.0]
size = [1.5, 2.0, 1.0]
[[objects]]
shape = "sphere"
center = [1.3, 0.2, -7.0]
radius = 1.0
subdivisions = 2
[[lights]]
frame = "ship"
position = [0.0, 6.0, -2.0]
intensity = [40.0, 40.0, 40.0]
"""


def compare_with_oracle(img, scene):
    s_ref, tri_ref, g = brute_force(scene)
    covered_ref = tri_ref >= 0
    prim_ref = np.where(covered_ref, g.prim_id[np.maximum(tri_ref, 0)], BACKGROUND_ID)
    either = covered_ref | img.covered
    agree = (prim_ref == img.prim_id)[either].mean()
    same = covered_ref & (prim_ref == img.prim_id)
    return agree, same, s_ref


@pytest.mark.parametrize("bx, bz", [(0.0, 0.0), (0.9, 0.0), (0.0, 0.9), (-0.6, -0.6)])
def test_ids_and_distances_match_brute_force(renderer, tmp_path, save_on_failure, bx, bz):
    scene = scene_from_toml(TWO_OBJECTS.format(bx=bx, bz=bz), tmp_path)
    img = renderer.render(scene)
    save_on_failure(("tbuffer", img))
    agree, same, s_ref = compare_with_oracle(img, scene)
    assert img.covered.sum() > 100
    assert agree >= 0.995
    np.testing.assert_allclose(img.z[same], s_ref[same], rtol=2e-5)
    np.testing.assert_allclose(img.t[same], scene.camera.time - s_ref[same] / scene.c, atol=2e-4)
    assert np.all(np.isneginf(img.t[~img.covered])) and np.all(np.isposinf(img.z[~img.covered]))


def test_distances_at_an_odd_width_match_brute_force(renderer, tmp_path):
    """Resolve computes a run of 16 pixels' hit distances together; at a width that is not
    a multiple of 16 runs cross row ends, and a run's pixels may lie in two frames (the box
    moves, the sphere does not): T and Z still match the brute force pixel by pixel."""
    toml = TWO_OBJECTS.format(bx=0.9, bz=0.0).replace("width = 64\nheight = 48",
                                                       "width = 37\nheight = 29")
    scene = scene_from_toml(toml, tmp_path)
    img = renderer.render(scene)
    agree, same, s_ref = compare_with_oracle(img, scene)
    assert img.covered.sum() > 100 and same.sum() > 100
    assert agree >= 0.99
    np.testing.assert_allclose(img.z[same], s_ref[same], rtol=2e-5)
    np.testing.assert_allclose(img.t[same], scene.camera.time - s_ref[same] / scene.c, atol=2e-4)


def test_beta_zero_is_the_classical_image(renderer, tmp_path):
    """beta = 0 in a frame gives exactly the image of the same objects at rest in S."""
    moving = scene_from_toml(TWO_OBJECTS.format(bx=0.0, bz=0.0), tmp_path)
    at_rest = moving.copy()
    for o in at_rest.objects:
        o.frame = "camera"
    a, b = renderer.render(moving), renderer.render(at_rest)
    np.testing.assert_array_equal(a.prim_id, b.prim_id)
    np.testing.assert_array_equal(a.z, b.z)
    np.testing.assert_array_equal(a.rgb, b.rgb)
    # ... and it is the image of the classical pinhole camera (brute force, every pixel)
    agree, same, s_ref = compare_with_oracle(a, at_rest)
    assert agree >= 0.998
    np.testing.assert_allclose(a.z[same], s_ref[same], rtol=3e-6)   # float32 pixel directions
    # And the classical pinhole: the box's front face (z = -7.5 plane) at distance |p|*7.5/p_z.
    d = reference.camera_rays(moving.camera)
    s_plane = (-7.5 - moving.camera.position[2]) / d[..., 2]
    front = (a.obj_id == 0) & (np.abs(a.z - s_plane) < 1e-3)
    assert front.sum() > 100


def flat_ship_scene(tmp_path, beta, objects, **camera_keys):
    """Flat-shaded objects in frame "ship" moving at beta, seen by the camera of camera_keys."""
    return build_scene(tmp_path, camera=camera_keys, render={"shading": "flat"},
                       frames=[ship(beta)], objects=objects)


def predicted_cap(scene):
    """S-direction cap (axis, angular radius) of a sphere: the S' cap mapped by aberration."""
    frame = scene.frames[1]
    obj = scene.objects[0]
    x_from, _ = reference.boost(scene.camera.position, scene.camera.time, frame.beta, scene.c)
    to_center = obj.params["center"] - x_from
    dist = np.linalg.norm(to_center)
    axis_obj = to_center / dist
    radius_obj = np.arcsin(obj.params["radius"] / dist)
    # boundary points in the plane of axis and beta map to the ends of a diameter
    b = frame.beta / np.linalg.norm(frame.beta)
    perp = b - (b @ axis_obj) * axis_obj
    if np.linalg.norm(perp) < 1e-9:             # moving along the line of sight
        perp = np.cross(axis_obj, [0.0, 1.0, 0.0])
    perp /= np.linalg.norm(perp)
    ends = [np.cos(radius_obj) * axis_obj + sgn * np.sin(radius_obj) * perp for sgn in (1, -1)]
    d1, d2 = reference.camera_direction(np.array(ends), frame.beta, scene.c)
    axis = (d1 + d2) / np.linalg.norm(d1 + d2)
    return axis, np.arccos(np.clip(axis @ d1, -1, 1))


@pytest.mark.parametrize("beta, center, time", [
    ([0.9, 0.0, 0.0], [0.0, 0.0, -10.0], 10.0),
    ([0.0, 0.0, 0.9], [0.0, 0.0, -30.0], 13.6),   # approaching
    ([0.6, 0.5, 0.0], [1.0, -1.0, -8.0], 6.0),
])
def test_penrose_sphere_outline_is_a_circle(renderer, tmp_path, save_on_failure, beta, center, time):
    scene = flat_ship_scene(tmp_path, beta, [sphere(center, frame="ship")],
                            **camera(fov=60.0, width=160, height=160, time=time))
    img = renderer.render(scene)
    save_on_failure(("sphere", img))
    axis, radius = predicted_cap(scene)
    cam = scene.camera
    ang = np.arccos(np.clip(reference.camera_rays(cam) @ axis, -1, 1))
    pixel_angle = 2 * np.tan(np.radians(cam.fov) / 2) / cam.height
    # Tessellation: subdivision 6 edges span ~0.017 rad of the sphere; the outline lies
    # within R(1 - cos) of the true one, far below a pixel here.
    tol = 1.5 * pixel_angle
    assert img.covered.sum() > 200
    edge = boundary_mask(img.covered)
    assert np.all(np.abs(ang[edge] - radius) < tol)
    assert np.all(img.covered[ang < radius - tol])
    assert not np.any(img.covered[ang > radius + tol])


def test_small_objects_appear_where_aberration_puts_them(renderer, tmp_path):
    """Tiny spheres at rest in a 0.8c frame: each centroid at the aberrated direction."""
    centers = [[-3.0, 1.0, -9.0], [0.0, 0.0, -12.0], [2.5, -1.5, -7.0], [4.0, 2.0, -10.0]]
    scene = flat_ship_scene(tmp_path, [0.8, 0.0, 0.1],
                            [sphere(c, radius=0.06, subdivisions=3, frame="ship") for c in centers],
                            fov=90.0, width=400, height=400, time=4.0)
    img = renderer.render(scene)
    cam = scene.camera
    beta = scene.frames[1].beta
    x_from, _ = reference.boost(cam.position, cam.time, beta, scene.c)
    for i, c in enumerate(centers):
        n_obj = (np.array(c) - x_from) / np.linalg.norm(np.array(c) - x_from)
        expected = reference.pixel_of(reference.camera_direction(n_obj, beta, scene.c),
                                      cam.position, cam.look_at, cam.up, cam.fov,
                                      cam.width, cam.height)
        ys, xs = np.nonzero(img.obj_id == i)
        assert len(xs) > 0, f"object {i} not visible"
        np.testing.assert_allclose([xs.mean() + 0.5, ys.mean() + 0.5], expected, atol=0.6)


def test_t_channel_on_a_moving_plane_is_analytic(renderer, tmp_path):
    scene = build_scene(tmp_path, camera=camera([0.5, 0.0, 1.0], [0.5, 0.0, -1.0], fov=70.0,
                                                width=80, height=60, time=2.5),
                        render={"shading": "flat"}, frames=[ship([0.7, 0.2, 0.3], "wall")],
                        objects=[plane([0.0, 0.0, -6.0], [400.0, 400.0], frame="wall",
                                       normal=[0.2, 0.1, 1.0], divisions=8)])
    img = renderer.render(scene)
    cam, beta = scene.camera, scene.frames[1].beta
    x_from, _, dp = reference.backward_ray(cam.position, cam.time, reference.camera_rays(cam),
                                           beta, scene.c)
    n = np.array([0.2, 0.1, 1.0]) / np.linalg.norm([0.2, 0.1, 1.0])
    center = np.array([0.0, 0.0, -6.0])
    s = n @ (center - x_from) / (dp @ n)
    # Where the backward ray meets the (finite, 400 x 400) plane in its frame.
    u = np.cross(n, [1.0, 0.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(u, n)
    rel = x_from + s[..., None] * dp - center
    expected = (s > 0) & (np.abs(rel @ u) < 199.0) & (np.abs(rel @ v) < 199.0)
    assert 0.3 < expected.mean() < 1.0       # part of the view sees the wall's far past
    assert np.array_equal(img.covered[expected], expected[expected])
    np.testing.assert_allclose(img.z[expected], s[expected], rtol=1e-5)
    np.testing.assert_allclose(img.t[expected], cam.time - s[expected] / scene.c, rtol=1e-5)


@pytest.mark.parametrize("shape, beta, time", [("sphere", [0.95, 0.0, 0.0], 6.0),
                                               ("box", [0.0, 0.7, -0.7], 6.0),
                                               ("sphere", [0.0, 0.0, 0.9], 26.9)])
def test_closed_meshes_are_watertight(renderer, tmp_path, save_on_failure, shape, beta, time):
    center = [0.3, 0.2, -60.0] if beta[2] == 0.9 else [0.3, 0.2, -6.0]
    mesh = (sphere(center, radius=2.0, subdivisions=4, frame="ship") if shape == "sphere"
            else {"shape": "box", "frame": "ship", "center": center, "size": [3.0, 2.0, 2.5]})
    scene = flat_ship_scene(tmp_path, beta, [mesh], fov=80.0, width=200, height=200, time=time)
    img = renderer.render(scene)
    save_on_failure((shape, img))
    assert 500 < img.covered.sum() < img.covered.size
    from scipy import ndimage          # (here: its import costs a test process ~0.2 s)
    filled = ndimage.binary_fill_holes(img.covered)
    assert np.array_equal(filled, img.covered), f"{(filled & ~img.covered).sum()} holes"


def test_several_frames_in_one_scene(renderer, save_on_failure):
    scene = tbuffer.load_scene("spheres", width=96, height=96)
    for o in scene.objects:
        o.params["subdivisions"] = 3          # keeps the brute-force oracle quick
    img = renderer.render(scene)
    save_on_failure(("spheres", img))
    assert set(np.unique(img.obj_id)) == {0, 1, 2, int(BACKGROUND_ID)}
    agree, same, s_ref = compare_with_oracle(img, scene)
    assert agree >= 0.995
    np.testing.assert_allclose(img.z[same], s_ref[same], rtol=2e-5)


def test_lambert_light_in_the_same_frame_is_static_lighting(renderer, tmp_path):
    """Light and receiver at rest together: the cosine law in their frame, whatever beta."""
    text = """
[camera]
fov = 40.0
width = 40
height = 40
time = 10.0
[render]
shading = "lambert"
ambient = 0.0
[[frames]]
name = "ship"
beta = [{b}, 0.0, 0.0]
[[objects]]
shape = "plane"
frame = "ship"
center = [0.0, 0.0, -10.0]
normal = [0.0, 0.0, 1.0]
size = [300.0, 300.0]
color = [0.5, 0.5, 0.5]
[[lights]]
frame = "ship"
position = [0.0, 0.0, -6.0]
intensity = [16.0, 16.0, 16.0]
"""
    img = renderer.render(scene_from_toml(text.format(b=0.8), tmp_path))
    scene = scene_from_toml(text.format(b=0.8), tmp_path)
    cam, beta = scene.camera, scene.frames[1].beta
    x_from, _, dp = reference.backward_ray(cam.position, cam.time, reference.camera_rays(cam),
                                           beta)
    x_hit = x_from + img.z[..., None] * dp
    to_light = np.array([0.0, 0.0, -6.0]) - x_hit
    r2 = (to_light ** 2).sum(-1)
    expected = 0.5 * 16.0 * (to_light[..., 2] / np.sqrt(r2)) / r2
    np.testing.assert_allclose(img.rgb[..., 1], expected, rtol=2e-4)


def test_lamp_in_camera_frame_uses_the_retarded_position(renderer, tmp_path):
    """A lamp at rest in S lights a fast wall: its light left the lamp before the wall got
    there. With beta along the wall the illumination peak moves to where the retarded
    photons land, not below the lamp's current position in the wall frame."""
    text = """
[camera]
position = [0.0, 0.0, 0.0]
look_at = [0.0, 0.0, -1.0]
fov = 90.0
width = 120
height = 120
time = 0.0
[render]
shading = "lambert"
[[frames]]
name = "wall"
beta = [{b}, 0.0, 0.0]
[[objects]]
shape = "plane"
frame = "wall"
center = [0.0, 0.0, -4.0]
normal = [0.0, 0.0, 1.0]
size = [400.0, 400.0]
divisions = 4
[[lights]]
position = [0.0, 0.0, -3.0]
intensity = [10.0, 10.0, 10.0]
"""
    # Reference in numpy: for each wall point, the S event, the retarded photon from the
    # lamp (at rest in S), transformed into the wall frame.
    peaks = []
    for b in (0.0, 0.6):
        scene = scene_from_toml(text.format(b=b), tmp_path)
        img = renderer.render(scene)
        cam = scene.camera
        d = reference.camera_rays(cam)
        x_p = cam.position + img.z[..., None] * d
        photon = x_p - np.array([0.0, 0.0, -3.0])                  # in S (lamp frame)
        length = np.linalg.norm(photon, axis=-1)
        beta = scene.frames[1].beta
        ph_obj, _ = reference.boost(photon, length, beta)        # displacement into S'
        r2 = (ph_obj ** 2).sum(-1)
        # the wall normal (0, 0, 1) faces the camera; cos = n . (-photon) / r
        expected = 0.8 * 10.0 * np.maximum(-ph_obj[..., 2], 0) / np.sqrt(r2) / r2
        assert img.covered.all()
        np.testing.assert_allclose(img.rgb[..., 0], expected, rtol=3e-4, atol=1e-6)
        peaks.append(np.unravel_index(np.argmax(img.rgb[..., 0]), img.rgb.shape[:2]))
    assert peaks[0] != peaks[1]          # the retarded lamp lights another spot


def test_nothing_visible_is_all_background(renderer, tmp_path):
    scene = scene_from_toml("""
[camera]
width = 16
height = 16
[render]
background = [0.1, 0.2, 0.3]
[[objects]]
shape = "sphere"
center = [0.0, 0.0, 5.0]
""", tmp_path)
    img = renderer.render(scene)
    assert not img.covered.any()
    np.testing.assert_allclose(img.rgb[3, 4], [0.1, 0.2, 0.3], rtol=1e-6)


def test_camera_inside_object_is_an_error(renderer, tmp_path):
    scene = scene_from_toml('[[objects]]\nshape = "sphere"\ncenter = [0.0, 0.0, -0.5]\n', tmp_path)
    with pytest.raises(tbuffer.SceneError, match="inside object 0"):
        renderer.render(scene)


def test_camera_moved_into_an_object_after_a_passing_frame_is_an_error(renderer, tmp_path):
    """The inside test remembers the camera events that passed; a camera moved into the
    sphere, or the sphere's frame set moving onto it, is tested again."""
    scene = scene_from_toml('[[frames]]\nname = "ship"\nbeta = [0.0, 0.0, 0.0]\n[[objects]]\nshape = "sphere"\n'
                            'frame = "ship"\ncenter = [0.0, 0.0, -5.0]\n', tmp_path)
    renderer.render(scene)
    renderer.render(scene)
    scene.camera.position = np.array([0.0, 0.0, -4.8])
    with pytest.raises(tbuffer.SceneError, match="inside object 0"):
        renderer.render(scene)
    scene.camera.position = np.array([0.0, 0.0, 0.0])
    renderer.render(scene)
    scene.camera.time = 10.0                       # the sphere comes to the camera at 0.5c
    scene.frames[scene.frame_index("ship")].beta = np.array([0.0, 0.0, 0.5])
    with pytest.raises(tbuffer.SceneError, match="inside object 0"):
        renderer.render(scene)


def test_exr_round_trip_and_png(renderer, tmp_path):
    img = renderer.render(tbuffer.load_scene("teapot", width=48, height=40))
    img.save(tmp_path / "a.exr")
    img.save(tmp_path / "a.png")
    back = read_exr(tmp_path / "a.exr")
    for k in ("rgb", "t", "z", "prim_id", "obj_id"):
        np.testing.assert_array_equal(getattr(back, k), getattr(img, k))
    assert back.prim_id.dtype == np.uint32
    assert set(back.info["channels"]) >= {"R", "G", "B", "T", "Z", "ID", "OBJ"}
    assert (tmp_path / "a.png").stat().st_size > 100
    assert not list(tmp_path.glob(".*part*"))


def test_device_memory_limit_gives_a_clear_error(renderer):
    with pytest.raises(tbuffer.DeviceError, match="MiB"):
        renderer.buffers.get("huge", renderer.device.max_mem_alloc_size + 1)


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "tbuffer.tools.cli", *args], capture_output=True,
                          text=True, cwd=cwd)


@pytest.mark.parametrize("args, message", [
    (["render", "teapot", "-o", "OUT", "--beta", "1.0,0,0"], ">= 1"),
    (["render", "teapot", "-o", "OUT", "--beta", "0.5,0"], "three"),
    (["render", "nosuchscene", "-o", "OUT"], "no scene"),
    (["render", "teapot", "-o", "OUT", "--width", "0"], "width"),
    (["render", "BAD", "-o", "OUT"], "widht"),
    (["render", "teapot", "-o", "OUT.jpg", "--width", "8", "--height", "8"], ".jpg"),
    (["render", "teapot", "-o", "FILE/x.exr"], "is not a folder"),
    (["raytrace", "teapot", "-o", "MISSING/x.exr"], "does not exist"),
])
@pytest.mark.slow
def test_cli_bad_input_is_one_line_no_traceback_no_file(tmp_path, args, message):
    bad = tmp_path / "bad.toml"
    bad.write_text("[camera]\nwidht = 3\n")
    out = tmp_path / ("out.jpg" if "OUT.jpg" in args else "out.exr")
    args = [str(out) if a.startswith("OUT") else str(bad) if a == "BAD" else
            str(bad) + a[4:] if a.startswith("FILE") else str(tmp_path / a) if
            a.startswith("MISSING") else a for a in args]
    r = run_cli(*args)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and message in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1
    assert list(tmp_path.iterdir()) == [bad]


@pytest.mark.slow
def test_cli_checks_the_output_before_rendering(tmp_path):
    """The camera sits inside the sphere (a render-time error); the missing output folder
    must be reported first."""
    bad = tmp_path / "inside.toml"
    bad.write_text('[[objects]]\nshape = "sphere"\ncenter = [0.0, 0.0, -0.5]\n')
    for command in ("render", "raytrace"):
        r = run_cli(command, str(bad), "-o", str(tmp_path / "missing" / "x.exr"))
        assert r.returncode == 2 and "does not exist" in r.stderr, r.stderr


@pytest.mark.slow
def test_cli_render_writes_exr(tmp_path):
    r = run_cli("render", "bars", "-o", str(tmp_path / "b.exr"), "--width", "40", "--height", "30")
    assert r.returncode == 0, r.stderr
    img = read_exr(tmp_path / "b.exr")
    assert img.rgb.shape == (30, 40, 3) and img.covered.any()


def test_outputs_get_ordinary_permissions(renderer, tmp_path):
    import os
    img = renderer.render(tbuffer.load_scene("bars", width=8, height=8))
    img.save(tmp_path / "p.exr")
    umask = os.umask(0)
    os.umask(umask)
    assert (tmp_path / "p.exr").stat().st_mode & 0o777 == 0o666 & ~umask


def test_images_kept_by_the_caller_are_never_overwritten(renderer):
    """Resolve recycles host blocks only once no Image uses them."""
    import tbuffer
    a = tbuffer.load_scene("teapot", width=64, height=48, beta=(0.9, 0, 0))
    b = tbuffer.load_scene("teapot", width=64, height=48, beta=(0.0, 0, 0))
    first = renderer.render(a)
    kept = first.rgb.copy(), first.t.copy(), first.prim_id.copy()
    second = renderer.render(b)
    assert not np.array_equal(second.prim_id, first.prim_id)
    np.testing.assert_array_equal(first.rgb, kept[0])
    np.testing.assert_array_equal(first.t, kept[1])
    np.testing.assert_array_equal(first.prim_id, kept[2])
    del first
    third = renderer.render(a)                  # may reuse the first block: still right
    np.testing.assert_array_equal(third.prim_id, kept[2])
    np.testing.assert_array_equal(second.prim_id, renderer.render(b).prim_id)


def test_tile_lists_longer_than_their_capacity_rerun_the_pass(renderer):
    """Binning stays on the device; lists that overflow grow the capacity and the pass runs
    again, giving the same image."""
    import tbuffer
    scene = tbuffer.load_scene("teapot", width=96, height=64, beta=(0.9, 0, 0))
    expected = renderer.render(scene)
    renderer.binning.capacity = 16
    again = renderer.render(scene)
    assert renderer.binning.capacity > 16
    np.testing.assert_array_equal(again.prim_id, expected.prim_id)
    np.testing.assert_array_equal(again.rgb, expected.rgb)


def test_cluster_culling_drops_clusters_without_changing_the_image(renderer, monkeypatch, tmp_path):
    """Back-facing and off-screen clusters are skipped whole; the image is the one with
    every cluster drawn."""
    import pyopencl as cl

    from tbuffer.pipeline import clusters
    scene = scene_from_toml("""
[camera]
position = [0.0, 0.0, 0.0]
look_at = [0.0, 0.0, -1.0]
width = 96
height = 64
time = 10.0
[[frames]]
name = "ship"
beta = [0.9, 0.0, 0.0]
[[objects]]
shape = "sphere"
frame = "ship"
center = [-6.0, 0.0, -10.0]
radius = 1.5
subdivisions = 4
[[objects]]
shape = "sphere"
center = [40.0, 0.0, -10.0]
radius = 1.0
subdivisions = 3
[[lights]]
position = [0.0, 10.0, 0.0]
intensity = [100.0, 100.0, 100.0]
""", tmp_path)
    renderer.geometry_key = None
    culled = renderer.render(scene)
    k = renderer._geometry_buffers["clusters"]
    flags = np.empty(k, np.uint8)
    cl.enqueue_copy(renderer.queue, flags, renderer.buffers.get("cluster_visible", k))
    geometry = renderer._geometry
    on_screen = np.arange(k) * clusters.CLUSTER < (geometry.obj_index == 0).sum()
    assert 0.3 < 1 - flags[on_screen].mean() < 0.7         # about half of a sphere faces away
    assert not flags[~on_screen].any()                     # the sphere off to the side

    def no_culling(geometry, cull_back):
        sphere, cone, frame = original(geometry, cull_back)
        return sphere, cone, np.full_like(frame, -1)
    original = clusters.cluster_bounds
    monkeypatch.setattr(clusters, "cluster_bounds", no_culling)
    renderer.geometry_key = None
    drawn = renderer.render(scene)
    renderer.geometry_key = None
    for channel in ("prim_id", "rgb", "t", "z"):
        np.testing.assert_array_equal(getattr(culled, channel), getattr(drawn, channel))


# A finely tessellated sphere at 0.9c, 12 units away in a 6-degree view: a quarter pixel
# per triangle at 96x96 (width, height).
TINY_TRIANGLES_SPHERE = """
[camera]
position = [0.0, 0.0, 0.0]
look_at = [0.0, 0.0, -12.0]
fov = 6.0
width = %d
height = %d
time = 12.0
[[frames]]
name = "grid"
beta = [0.9, 0.0, 0.0]
[[objects]]
shape = "sphere"
frame = "grid"
center = [0.0, 0.0, -12.0]
radius = 0.6
subdivisions = 6
"""


def read_candidates(renderer, triangles):
    """The last pass's candidates (cl/triangles.cl): cluster c's fill its slots c CLUSTER ..
    c CLUSTER + n_c - 1 (n_c in cluster_candidates). Returns their triangles and states, and
    checks that each cluster's slots hold its own triangles, each once."""
    import pyopencl as cl
    from tbuffer.pipeline.constants import CLUSTER, TB_CLUSTER_BINNED
    q, b = renderer.queue, renderer.buffers
    clusters = -(-triangles // CLUSTER)
    counts = np.zeros(clusters, np.int32)
    cl.enqueue_copy(q, counts, b.get("cluster_candidates", clusters * 4))
    tri = np.zeros(triangles, np.int32)
    cl.enqueue_copy(q, tri, b.get("candidates", triangles * 4))
    states = np.zeros(triangles, np.uint8)
    cl.enqueue_copy(q, states, b.get("binned", triangles))
    counts &= TB_CLUSTER_BINNED - 1     # (that bit: some are binned)
    assert ((counts >= 0) & (counts <= CLUSTER)).all()
    cluster, slot = np.nonzero(np.arange(CLUSTER)[None, :] < counts[:, None])
    at = cluster * CLUSTER + slot
    assert (tri[at] // CLUSTER == cluster).all()
    assert len(np.unique(tri[at])) == len(at)
    return tri[at], states[at]


@pytest.mark.parametrize("size, state", [(96, TB_ONE_PIXEL), (256, TB_FEW_PIXELS)])
def test_tiny_triangles_far_from_the_imaging_event_leave_no_holes(renderer, tmp_path, size, state):
    """A finely tessellated sphere at 0.9c, 25 units from x'_from, a quarter pixel per
    triangle at 96 x 96 (most take the one-pixel path) and about two pixels at 256 x 256
    (most take the few-pixel path, boxes of a few samples): every pixel covered in
    the exact image is covered in the T-Buffer (the fast paths and the tight boxes are
    conservative) and sees the same triangle."""
    from oracle import brute_force_rows
    scene = scene_from_toml(TINY_TRIANGLES_SPHERE % (size, size), tmp_path)
    img = renderer.render(scene)
    _, states = read_candidates(renderer, img.info["triangles"])
    assert (states == state).mean() > 0.4                 # the path under test
    rows = list(range(8, size, 11 * size // 96))
    expected, g = brute_force_rows(scene, rows)
    got = img.prim_id[rows]
    covered = expected >= 0
    assert covered.sum() > 300
    np.testing.assert_array_equal(got != 0xFFFFFFFF, covered)         # no holes, no extras
    agree = (got[covered] == g.prim_id[expected[covered]]).mean()
    assert agree >= 0.995


def test_only_triangles_whose_box_holds_a_pixel_centre_are_set_up(renderer, tmp_path):
    """The triangle stage's candidate list (cl/triangles.cl), which binning reads: every
    triangle seen in the image is on it, each at most once and in its cluster's slots, and
    most of a finely tessellated sphere's sub-pixel triangles are not."""
    scene = scene_from_toml(TINY_TRIANGLES_SPHERE % (64, 64), tmp_path)
    img = renderer.render(scene)
    g = renderer._geometry
    triangles, _ = read_candidates(renderer, g.triangle_count)
    n = len(triangles)
    seen = np.flatnonzero(np.isin(g.prim_id, np.unique(img.prim_id[img.covered])))
    assert img.covered.sum() > 1000 and np.isin(seen, triangles).all()
    assert n < 0.3 * g.triangle_count
    # every candidate's vertices, seen from the imaging event (the independent reference
    # projection), span a pixel centre (within a tenth of a pixel: the box's margins for the
    # curved edges and the rounding)
    cam, frame = scene.camera, scene.frames[g.frame_index[0]]
    x_from, _ = reference.boost(cam.position, cam.time, frame.beta, scene.c, frame.origin,
                                frame.origin_time)
    w = g.vertices[g.faces[triangles]].astype(np.float64) - x_from      # (n, 3 vertices, 3)
    d = reference.camera_direction(w / np.linalg.norm(w, axis=2, keepdims=True), frame.beta,
                                   scene.c)
    pix = reference.pixel_of(d, cam.position, cam.look_at, cam.up, cam.fov, cam.width,
                             cam.height) - 0.5
    x, y = pix[..., 0], pix[..., 1]
    spans = ((np.floor(x.max(1) + 0.1) >= np.ceil(x.min(1) - 0.1)) &
             (np.floor(y.max(1) + 0.1) >= np.ceil(y.min(1) - 0.1)))
    assert spans.all()


def renderer_with_triangle_defines(renderer, monkeypatch, **overrides):
    """A fresh Renderer (on `renderer`'s context) whose cl/triangles.cl is built with the
    `overrides` defines (the other kernels as usual)."""
    from tbuffer.pipeline.opencl import ProgramCache
    kernel = ProgramCache.kernel

    def with_overrides(self, file, name, flags=(), **defines):
        if "triangles.cl" in file:
            defines = dict(defines, **overrides)
        return kernel(self, file, name, flags, **defines)
    monkeypatch.setattr(ProgramCache, "kernel", with_overrides)
    r = tbuffer.Renderer(context=renderer.context)
    for key, value in overrides.items():
        assert any(f"{key}={value}" in k for k in r.programs.build_seconds)
    return r


@pytest.mark.parametrize("size", [96, 200])
def test_the_cell_test_drops_only_triangles_that_select_drops(renderer, tmp_path, monkeypatch,
                                                               size):
    """cl/triangles.cl cell_test, which rejects the triangles whose vertex images lie inside
    one pixel column or row before select_lanes: the candidates (triangles and states) are
    those of a build without it (TB_CELL_TEST=0), on a sphere of sub-pixel triangles."""
    scene = scene_from_toml(TINY_TRIANGLES_SPHERE % (size, size), tmp_path)
    img = renderer.render(scene)
    with_test = read_candidates(renderer, img.info["triangles"])
    r = renderer_with_triangle_defines(renderer, monkeypatch, TB_CELL_TEST=0)
    plain = r.render(scene)
    without = read_candidates(r, img.info["triangles"])
    assert len(with_test[0]) > 500
    np.testing.assert_array_equal(with_test[0], without[0])
    np.testing.assert_array_equal(with_test[1], without[1])
    np.testing.assert_array_equal(img.prim_id, plain.prim_id)


@pytest.mark.parametrize("size", [256, 512])
def test_few_pixel_keys_are_raster_keys(renderer, tmp_path, monkeypatch, size):
    """cl/triangles.cl stores the keys of boxes of 2 to FEW_SAMPLES pixel samples itself;
    a build with one-sample boxes only (FEW_SAMPLES=1) bins and rasterizes those triangles
    instead (cl/raster.cl): every channel is the same bit for bit, on a sphere at 0.9c of
    triangles of ~2 px (boxes of 2 x 2 samples) and ~8 px (up to 4 x 4)."""
    from tbuffer.pipeline.constants import TB_BINNED
    scene = scene_from_toml(TINY_TRIANGLES_SPHERE % (size, size), tmp_path)
    img = renderer.render(scene)
    _, states = read_candidates(renderer, img.info["triangles"])
    r = renderer_with_triangle_defines(renderer, monkeypatch, FEW_SAMPLES=1)
    binned = r.render(scene)
    _, states_binned = read_candidates(r, img.info["triangles"])
    assert (states == TB_FEW_PIXELS).mean() > 0.5               # the paths under test
    assert (states_binned == TB_BINNED).mean() > 0.5
    assert img.covered.mean() > 0.3
    for channel in ("prim_id", "obj_id", "t", "z", "rgb"):
        a, b = np.asarray(getattr(img, channel)), np.asarray(getattr(binned, channel))
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), channel


def test_cluster_vertices_index_each_clusters_own_copy_of_its_vertices(tmp_path):
    """cluster_vertices (tbuffer/pipeline/clusters.py): the triangle stage's per-cluster
    vertex lists give back every triangle's vertices and frame, a cluster's indices fit its
    8 bits and stay inside its own list, and the list holds only the vertices it uses."""
    from tbuffer.geometry import build_geometry
    from tbuffer.pipeline.clusters import CLUSTER, cluster_vertices
    small = '[[objects]]\nshape = "sphere"\ncenter = [2.0, 0.0, -12.0]\nsubdivisions = 1\n'
    # a sphere of 80 triangles at rest after the moving one: a cluster spans both frames
    scene = scene_from_toml(TINY_TRIANGLES_SPHERE % (16, 16) + small, tmp_path)
    g = build_geometry(scene)
    assert len(np.unique(g.frame_index)) == 2
    flags = (np.arange(g.triangle_count) >= 4000).astype(np.uint8) * 3  # clusters 0-61, 62, 63+
    lists, points, faces = cluster_vertices(g, flags)
    K = -(-g.triangle_count // CLUSTER)
    first, count = lists[:, 0], lists[:, 1]
    assert lists.shape == (K, 4) and (first % 16 == 0).all()          # aligned blocks
    assert (lists[:62, 2] == 0).all() and lists[62, 2] == -1 and (lists[63:, 2] == 3).all()
    assert (first[1:] >= first[:-1] + count[:-1]).all() and len(points) >= first[-1] + count[-1]
    local = np.stack([faces & 255, faces >> 8 & 255, faces >> 16 & 255], 1).astype(np.int64)
    cluster = np.arange(len(faces)) // CLUSTER
    assert (local < count[cluster][:, None]).all()
    at = first[cluster][:, None] + local                  # (K * CLUSTER, 3) into points
    T = g.triangle_count
    np.testing.assert_array_equal(points[at[:T], :3], g.vertices[g.faces])
    np.testing.assert_array_equal(points[at[:T], 3].view(np.int32), g.vertex_frame[g.faces])
    for k in range(K):                                    # no unused vertex in a list
        assert len(np.unique(at[k * CLUSTER:(k + 1) * CLUSTER])) == count[k]
    assert count.sum() < 3 * len(g.vertices)


@pytest.mark.parametrize("background", [[0.0, 0.0, 0.0], [0.25, 0.25, 0.25], [0.1, 0.2, 0.3]])
def test_empty_pixels_hold_the_background_after_a_covered_frame(renderer, tmp_path, background):
    """Empty pixels' T, Z, D, ID and OBJ (and a grey background's RGB) come from buffer
    fills, the rest from the kernel; the output blocks are recycled, so a frame whose pixels
    were covered in the frame before must still show the background there, in every channel."""
    toml = """
[camera]
position = [0.0, 0.0, 0.0]
look_at = [0.0, 0.0, -1.0]
fov = 60.0
width = 48
height = 32
[render]
background = %s
[[objects]]
shape = "sphere"
center = [%s, 0.0, -4.0]
radius = 1.2
color = [0.9, 0.5, 0.2]
"""
    near = scene_from_toml(toml % (background, "0.0"), tmp_path, "near.toml")
    away = scene_from_toml(toml % (background, "40.0"), tmp_path, "away.toml")
    covered = renderer.render(near).obj_id != BACKGROUND_ID
    assert covered.sum() > 100
    img = renderer.render(away)
    assert np.all(img.obj_id == BACKGROUND_ID) and np.all(img.prim_id == BACKGROUND_ID)
    assert np.all(img.t == -np.inf) and np.all(img.z == np.inf) and np.all(img.extra["D"] == 0)
    np.testing.assert_array_equal(img.rgb, np.broadcast_to(np.float32(background), img.rgb.shape))
    # and a covered frame after an empty one shows the sphere again
    again = renderer.render(near)
    assert np.array_equal(again.obj_id != BACKGROUND_ID, covered)
    np.testing.assert_array_equal(again.rgb[~covered],
                                  np.broadcast_to(np.float32(background), again.rgb[~covered].shape))


def test_resolve_leaves_the_time_buffer_cleared_for_the_next_frame(renderer, tmp_path,
                                                                   monkeypatch):
    """Resolve zeroes every key it reads, so the next frame skips clearing the Time-Buffer;
    frames of other sizes in between (the buffer is reused while large enough) and a fresh
    buffer still give the image of a renderer of their own."""
    import pyopencl as cl

    import tbuffer
    fills = []
    fill = cl.enqueue_fill_buffer
    monkeypatch.setattr(cl, "enqueue_fill_buffer",
                        lambda q, buf, *a, **k: fills.append(buf) or fill(q, buf, *a, **k))
    big = tbuffer.load_scene("teapot", width=64, height=48, beta=(0.9, 0, 0))
    small = tbuffer.load_scene("teapot", width=40, height=24, beta=(0.0, 0.6, 0))
    fresh = tbuffer.Renderer(context=renderer.context)
    expected = {id(s): fresh.render(s) for s in (big, small)}
    renderer.render(big)
    for scene in (big, small, big, small):
        fills.clear()
        img = renderer.render(scene)
        assert renderer.buffers.get("tbuffer", 8) not in fills    # the fill was skipped
        for channel in ("prim_id", "t", "z", "rgb"):
            np.testing.assert_array_equal(getattr(img, channel),
                                          getattr(expected[id(scene)], channel))


def test_objects_changed_in_place_are_rebuilt(renderer):
    """geometry_key: a material's colour or a shape's parameter changed in place (numpy
    arrays edited, dict values replaced) rebuilds the geometry; an unchanged scene does not."""
    import tbuffer
    from tbuffer.geometry import geometry_key
    scene = tbuffer.load_scene("spheres", width=48, height=32)
    key = geometry_key(scene)
    assert geometry_key(scene) == key
    first = renderer.render(scene)
    obj = scene.objects[0]
    obj.material.color[0] = 1.0 - obj.material.color[0]          # in place
    assert geometry_key(scene) != key
    recoloured = renderer.render(scene)
    assert not np.array_equal(first.rgb, recoloured.rgb)
    key = geometry_key(scene)
    obj.params["radius"] = float(obj.params["radius"]) * 1.5
    assert geometry_key(scene) != key
    grown = renderer.render(scene)
    assert grown.covered.sum() > recoloured.covered.sum()


def test_setup_rows_go_up_only_when_they_change(renderer, tmp_path, monkeypatch):
    """DeviceBuffers.upload_rows: a frame's View, FrameView and LightData rows are not
    uploaded again while their buffer holds the same bytes; a moved camera, another scene
    and a reallocated buffer upload them, and every frame is the image of a renderer of its
    own."""
    import tbuffer
    sent, sent_bytes = [], {}
    b = renderer.buffers
    upload, fill = b.upload, b._fill_bytes
    monkeypatch.setattr(b, "upload", lambda q, name, a: sent.append(name) or upload(q, name, a))

    def fill_bytes(q, buf, data, start, end):     # (a changed record's lines only)
        for name in (n for n, held in b._buffers.items() if held is buf):
            sent.append(name)
            sent_bytes[name] = sent_bytes.get(name, 0) + end - start
        return fill(q, buf, data, start, end)
    monkeypatch.setattr(b, "_fill_bytes", fill_bytes)
    scene = tbuffer.load_scene("teapot", width=48, height=40, beta=(0.9, 0, 0))
    moved = tbuffer.load_scene("teapot", width=48, height=40, beta=(0.9, 0, 0))
    moved.camera.time += 0.5
    fresh = tbuffer.Renderer(context=renderer.context)
    expected = {id(s): fresh.render(s) for s in (scene, moved)}
    renderer.render(scene)
    rows = {"tbuffer_view", "tbuffer_frames", "lights"}
    for s, uploads in ((scene, set()), (scene, set()), (moved, {"tbuffer_view", "tbuffer_frames"}),
                       (moved, set()), (scene, {"tbuffer_view", "tbuffer_frames"})):
        sent.clear()
        sent_bytes.clear()
        img = renderer.render(s)
        assert set(sent) & rows == uploads
        if uploads:        # another imaging time: the View's event lines alone (cl/tb_types.h)
            assert sent_bytes["tbuffer_view"] <= 32
        for channel in ("prim_id", "t", "rgb"):
            np.testing.assert_array_equal(getattr(img, channel), getattr(expected[id(s)], channel))
    # a buffer reallocated (larger) is filled again, even with the same bytes
    first = b.get("lights", 16)
    b.get("lights", first.size * 2)
    sent.clear()
    img = renderer.render(scene)
    assert "lights" in sent
    np.testing.assert_array_equal(img.rgb, expected[id(scene)].rgb)


PLAIN_RUN_SCENE = """
[camera]
position = [0.0, 0.0, 0.0]
look_at = [0.0, 0.0, -6.0]
fov = 40.0
width = 67
height = 45
time = 6.0
[render]
shading = "%s"
ambient = 0.1
[[frames]]
name = "moving"
beta = [0.8, 0.1, 0.0]
[[objects]]
shape = "sphere"
frame = "moving"
center = [0.0, 0.0, -6.0]
radius = 1.0
subdivisions = 3
color = [0.8, 0.6, 0.4]
[[objects]]
shape = "box"
frame = "moving"
center = [0.0, -1.5, -6.5]
size = [4.0, 0.6, 3.0]
[[lights]]
frame = "moving"
position = [3.0, 4.0, -2.0]
intensity = [30.0, 25.0, 20.0]
"""


@pytest.mark.parametrize("shading", ["lambert", "flat"])
def test_plain_runs_shade_like_the_general_path_bit_for_bit(renderer, tmp_path, shading):
    """resolve.cl shades a run of plain pixels (one frame, flat untextured triangles,
    unshadowed lights at rest in that frame) in its own vectorised loops; a second light
    of zero intensity at rest in another frame sends the same pixels through shade_hit,
    whose channels must be the same, bit for bit."""
    plain = renderer.render(scene_from_toml(PLAIN_RUN_SCENE % shading, tmp_path))
    general = renderer.render(scene_from_toml(PLAIN_RUN_SCENE % shading + """
[[lights]]
position = [0.0, 5.0, 0.0]
intensity = [0.0, 0.0, 0.0]
""", tmp_path, "general.toml"))
    assert plain.covered.mean() > 0.2 and np.ptp(plain.rgb[plain.covered]) > 0.1
    for a, b in [(plain.rgb, general.rgb), (plain.t, general.t), (plain.z, general.z),
                 (plain.prim_id, general.prim_id), (plain.obj_id, general.obj_id),
                 (plain.extra["D"], general.extra["D"])]:
        np.testing.assert_array_equal(a.view(np.uint8), b.view(np.uint8))


def test_wait_idle_returns_once_the_queue_has_run(renderer):
    """opencl.wait_idle (the frame's one wait, a clFinish): every command
    enqueued before it has completed when it returns."""
    import pyopencl as cl
    from tbuffer.pipeline.opencl import wait_idle
    q = renderer.queue
    buf = cl.Buffer(renderer.context, cl.mem_flags.READ_WRITE, 64 << 20)
    events = [cl.enqueue_fill_buffer(q, buf, np.uint32(k), 0, 64 << 20) for k in range(3)]
    wait_idle(q)
    assert all(e.command_execution_status == cl.command_execution_status.COMPLETE
               for e in events)
    out = np.zeros(4, np.uint32)
    cl.enqueue_copy(q, out, buf)
    assert (out == 2).all()


def test_held_commands_wait_for_the_release_and_no_wait_deadlocks(renderer):
    """opencl.hold_queue (a frame's first commands held until binning releases them): a
    command enqueued after the hold has not run before the release; an upload large
    enough to be a write and wait_idle both release first, instead of waiting forever;
    and a frame leaves nothing held."""
    import time
    import pyopencl as cl
    from tbuffer.pipeline.opencl import hold_queue, release_queue, wait_idle
    q, b = renderer.queue, renderer.buffers
    buf = cl.Buffer(renderer.context, cl.mem_flags.READ_WRITE, 4096)
    hold_queue(q)
    held = cl.enqueue_fill_buffer(q, buf, np.uint32(7), 0, 4096)
    time.sleep(0.05)
    assert held.command_execution_status != cl.command_execution_status.COMPLETE
    big = np.arange(1 << 21, dtype=np.uint32)            # 8 MiB: a blocking write
    b.upload(q, "test_held_upload", big)
    assert held.command_execution_status == cl.command_execution_status.COMPLETE
    hold_queue(q)
    after = cl.enqueue_fill_buffer(q, buf, np.uint32(9), 0, 4096)
    wait_idle(q)
    assert after.command_execution_status == cl.command_execution_status.COMPLETE
    out = np.zeros(4, np.uint32)
    cl.enqueue_copy(q, out, buf)
    assert (out == 9).all()
    release_queue(q)                                     # (nothing held: no-op)
    renderer.render(tbuffer.load_scene("teapot", width=64, height=48))
    assert getattr(q, "tbuffer_held", None) is None


SIGNAL_CHECK = """
import ctypes, signal, sys
import tbuffer

class Action(ctypes.Structure):        # glibc's struct sigaction (Linux)
    _fields_ = [("handler", ctypes.c_void_p), ("mask", ctypes.c_ulong * 16),
                ("flags", ctypes.c_int), ("restorer", ctypes.c_void_p)]

def handler_address(signum):
    action = Action()
    assert ctypes.CDLL(None).sigaction(signum, None, ctypes.byref(action)) == 0
    return action.handler

signal.signal(signal.SIGTERM, lambda *a: None)
before = {s: handler_address(s) for s in (signal.SIGINT, signal.SIGTERM)}
tbuffer.Renderer()
after = {s: handler_address(s) for s in (signal.SIGINT, signal.SIGTERM)}
print(before == after, before, after)
sys.exit(0 if before == after else 1)
"""


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads glibc's sigaction")
def test_making_a_renderer_leaves_pythons_signal_handlers_in_place():
    """PoCL's LLVM takes SIGINT and SIGTERM over with one-shot handlers when a process makes
    its first context (a second Ctrl-C during the first killed the process): create_context
    puts Python's back (opencl.python_signal_handlers). Checked in a fresh process, at the C
    level."""
    done = subprocess.run([sys.executable, "-c", SIGNAL_CHECK], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr


def test_portable_kernels_render_the_same_image(renderer, tmp_path, monkeypatch):
    """TBUFFER_PORTABLE_KERNELS=1 builds the kernels without their device-specific paths
    (the AVX-512 gathers: the code other devices run); both builds give the same image, bit
    for bit, on a scene whose triangles take every path of the triangle stage."""
    from tbuffer.pipeline.opencl import PORTABLE_ENV
    scene = scene_from_toml(TINY_TRIANGLES_SPHERE % (200, 200), tmp_path)   # all 3 paths
    assert not any("TB_PORTABLE=1" in k for k in renderer.programs.build_seconds)
    fast = renderer.render(scene)                     # the shared renderer's own build
    monkeypatch.setenv(PORTABLE_ENV, "1")
    r = tbuffer.Renderer(context=renderer.context)
    assert any("TB_PORTABLE=1" in k for k in r.programs.build_seconds)
    portable = r.render(scene)
    assert fast.covered.sum() > 1000
    for a, b in [(fast.rgb, portable.rgb), (fast.t, portable.t), (fast.z, portable.z),
                 (fast.prim_id, portable.prim_id)]:
        np.testing.assert_array_equal(a.view(np.uint8), b.view(np.uint8))
